"""Figures of the identification results (handout Q5–Q9), written as PNG files.

Each function takes a result object and a path and returns the path. Figures are built
on :class:`matplotlib.figure.Figure` with the Agg canvas, so no display and no global
pyplot state is involved (safe in nodes and threads). Speeds are plotted in rad/s with a
secondary rpm axis (the lab's unit); Bode magnitudes in dB of (rad/s)/V (20 log10 of the
gain in rad/s per V; add 19.6 dB for rpm/V) and phases in degrees.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pms_ident.identification.frequency import FrequencyResult
from pms_ident.identification.step import StepResult
from pms_ident.identification.validation import ValidationResult
from pms_sim.first_order import RPM_PER_RAD_PER_S

__all__ = ['plot_step', 'plot_step_log', 'plot_bode', 'plot_validation']

_SIZE = (7.0, 4.5)
_DPI = 120


def plot_step(result: StepResult, path: str | Path) -> Path:
    """Plot y(t) of one step with the log-slope and the nonlinear least-squares models.

    Parameters
    ----------
    result : StepResult
        One step's identification.
    path : str or pathlib.Path
        PNG file to write (parent directories are created).
    """
    figure = Figure(figsize=_SIZE)
    axes = figure.add_subplot()
    fit = result.nonlinear
    axes.plot(result.time, result.y, '.', markersize=2, color='0.5', label='measured')
    axes.plot(result.time, result.y_model, label=(
        f'log-slope: k = {result.k:.4g} rad/s/V, tau = {1e3 * result.tau:.4g} ms'))
    axes.plot(result.time, fit.y_model, '--', label=(
        f'least squares: k = {fit.k:.4g} rad/s/V, tau = {1e3 * fit.tau:.4g} ms, '
        f'delay = {1e3 * fit.delay:.3g} ms'))
    axes.axhline(result.y_ss, color='0.7', linewidth=0.8)
    # the transient lasts a few tau: show it, not the whole hold
    axes.set_xlim(-3.0 * result.tau, min(result.time[-1], 15.0 * result.tau))
    axes.set_xlabel('time since the step t - t0 [s]')
    axes.set_ylabel('speed y [rad/s]')
    _rpm_axis(axes)
    axes.set_title(f'Step of {result.amplitude:+.3g} V (segment {result.segment.index})')
    axes.legend(loc='best', fontsize='small')
    axes.grid(True, alpha=0.3)
    return _save(figure, path)


def plot_step_log(result: StepResult, path: str | Path) -> Path:
    """Plot ln((y_ss - y) / (y_ss - y0)) against t - t0 with the regression line and window.

    Parameters
    ----------
    result : StepResult
        One step's identification.
    path : str or pathlib.Path
        PNG file to write (parent directories are created).
    """
    figure = Figure(figsize=_SIZE)
    axes = figure.add_subplot()
    # up to twice the window: beyond it the curve is noise floor
    shown = result.log_time <= 2.0 * result.window[1]
    axes.axvspan(*result.window, color='tab:green', alpha=0.12,
                 label=f'window ({result.window_samples} samples)')
    axes.plot(result.log_time[shown], result.log_value[shown], '.', markersize=3, color='0.4',
              label='measured')
    axes.plot(result.log_time[shown], result.log_line[shown], color='tab:red', label=(
        f'slope -1/tau: tau = {1e3 * result.tau:.4g} +- {1e3 * result.tau_stderr:.2g} ms, '
        f'intercept {result.intercept:.3g}'))
    axes.set_xlim(0.0, 2.0 * result.window[1])
    axes.set_xlabel('time since the step t - t0 [s]')
    axes.set_ylabel('ln((y_ss - y) / (y_ss - y0)) [-]')
    axes.set_title(f'Log plot of the {result.amplitude:+.3g} V step '
                   f'(segment {result.segment.index})')
    axes.legend(loc='best', fontsize='small')
    axes.grid(True, alpha=0.3)
    return _save(figure, path)


def plot_bode(result: FrequencyResult, path: str | Path) -> Path:
    """Plot the measured Bode points with the fitted model (magnitude in dB of (rad/s)/V).

    The model is drawn both as the continuous G(jw) and as its ZOH-sampled response,
    which is what the points measure (they part near the Nyquist frequency).

    Parameters
    ----------
    result : FrequencyResult
        The frequency-response identification.
    path : str or pathlib.Path
        PNG file to write (parent directories are created).
    """
    figure = Figure(figsize=(7.0, 6.0))
    magnitude, phase = figure.subplots(2, 1, sharex=True)
    decibel = 20.0 * np.log10(result.gain)
    decibel_error = 20.0 / np.log(10.0) * result.gain_stderr / result.gain
    label = (f'k = {result.k:.4g} rad/s/V, tau = {1e3 * result.tau:.4g} ms'
             + (f', delay = {1e3 * result.delay:.3g} ms' if result.fit_delay else ''))
    magnitude.errorbar(result.frequency, decibel, yerr=decibel_error, fmt='o', markersize=4,
                       label='measured')
    magnitude.semilogx(result.model_frequency, 20.0 * np.log10(result.model_gain),
                       label=f'first order: {label}')
    magnitude.semilogx(result.model_frequency, 20.0 * np.log10(result.sampled_gain), '--',
                       label='first order, ZOH-sampled')
    magnitude.set_ylabel('|G| [dB re 1 (rad/s)/V]')
    magnitude.legend(loc='lower left', fontsize='small')
    phase.errorbar(result.frequency, np.degrees(result.phase),
                   yerr=np.degrees(result.phase_stderr), fmt='o', markersize=4)
    phase.semilogx(result.model_frequency, np.degrees(result.model_phase))
    phase.semilogx(result.model_frequency, np.degrees(result.sampled_phase), '--')
    phase.set_ylabel('phase [deg]')
    phase.set_xlabel('frequency w [rad/s]')
    for axes in (magnitude, phase):
        axes.grid(True, which='both', alpha=0.3)
    magnitude.set_title('Frequency response from u [V] to y [rad/s]')
    return _save(figure, path)


def plot_validation(result: ValidationResult, path: str | Path) -> Path:
    """Plot the model's prediction over the measurement, and the input below.

    Parameters
    ----------
    result : ValidationResult
        A model simulated on a held-out experiment.
    path : str or pathlib.Path
        PNG file to write (parent directories are created).
    """
    figure = Figure(figsize=(7.0, 6.0))
    output, voltage = figure.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    time = result.t - result.t[0]
    model = result.model
    output.plot(time, result.y, '.', markersize=2, color='0.5', label='measured')
    output.plot(time, result.y_hat, label=(
        f'{model.method}: k = {model.k:.4g} rad/s/V, tau = {1e3 * model.tau:.4g} ms'
        + (f', delay = {1e3 * model.delay:.3g} ms' if model.delay else '')))
    output.set_ylabel('speed y [rad/s]')
    _rpm_axis(output)
    output.set_title(f'{result.experiment or "validation"}: fit {result.fit_percent:.1f} % '
                     f'(NRMSE), rms error {result.rmse:.3g} rad/s')
    output.legend(loc='best', fontsize='small')
    voltage.step(time, result.u, where='pre')
    voltage.set_ylabel('input u [V]')
    voltage.set_xlabel(f'time since {result.t[0]:.3f} s [s]')
    for axes in (output, voltage):
        axes.grid(True, alpha=0.3)
    return _save(figure, path)


def _rpm_axis(axes) -> None:
    """Add a secondary speed axis in rpm on the right."""
    axes.secondary_yaxis('right', functions=(lambda w: w * RPM_PER_RAD_PER_S,
                                             lambda n: n / RPM_PER_RAD_PER_S)
                         ).set_ylabel('speed [rpm]')


def _save(figure: Figure, path: str | Path) -> Path:
    """Write ``figure`` as PNG to ``path`` and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure)
    figure.tight_layout()
    figure.savefig(path, format='png', dpi=_DPI)
    return path
