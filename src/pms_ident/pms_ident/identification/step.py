"""Step-response identification of G(s) = k / (tau s + 1) (handout Q5–Q7).

For each step segment (input jumping by A volts at the step instant t0, then held):

- ``y0``: mean speed over the settled tail of the constant-input stretch before the step;
- ``y_ss``: mean speed over the settled tail of the hold (its last ``tail_fraction``);
- ``k = (y_ss - y0) / A``;
- ``tau`` from the least-squares line through ln((y_ss - y(t)) / (y_ss - y0)) against
  t - t0 over an automatic window: from the first sample that has left y0 until the line
  reaches the noise floor, where y_ss - y falls below ``n_sigma`` times the tail's noise
  standard deviation or ``floor_fraction`` of the step, whichever is larger. The slope is
  -1/tau; the intercept is free, so dead time and the plant's faster poles show as an
  intercept (``apparent_delay`` = intercept tau) instead of biasing the slope. Each log
  value is corrected for the bias noise gives a logarithm, var / (2 gap^2).

Standard errors: y0 and y_ss from their tails' scatter (with the effective sample count of
lag-1 correlated noise), k from both. The slope's from the noise model var(ln) =
sigma^2 / gap^2 of each sample (ln amplifies the noise as y nears y_ss), inflated by the
reduced chi^2 of a weighted line when the log curve is not straight, plus the propagated
error of y_ss, which tilts the curve. Each step is also fitted by nonlinear least squares
(``scipy.optimize.least_squares``) of y0 + k A (1 - exp(-(t - t0 - delay) / tau)) with
optional dead time over the same samples, reported side by side (its errors from the
Jacobian and the residual scatter). Several steps combine into one estimate weighted by
their inverse variances, the error inflated by the Birge ratio when the steps disagree
more than their errors allow (e.g. friction makes k depend on the amplitude).

Both tails must start at least 5 tau after the input last changed (else their means are
biased by the transient and the step is refused with the hold it needs), with one
exception judged from the data: a rest at the start of the recording, whose input never
changed within it, is settled when its output is flat: its drift (the slope of a line
through it times its length) within the noise floor of the window (``n_sigma`` noise
deviations or ``floor_fraction`` of the step) and its spread within twice the settled
tail's noise deviation (or that floor on noise-free data), however short it is in tau.

The input sample u[k] is held over (t[k-1], t[k]], so a jump between u[j-1] and u[j] acts
from t0 = t[j-1]; the step instant is taken from u itself, not from the mark, so a driver's
computation delay does not shift it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import scipy.optimize

from pms_ident.identification.errors import IdentificationError
from pms_ident.identification.segmentation import check_recording, find_segments, segment_span
from pms_ident.segment_marks import Segment
from pms_sim.first_order import FirstOrderModel

__all__ = ['TAU_DEFINITION_STEP', 'TAU_DEFINITION_STEP_NONLINEAR', 'StepNonlinearFit',
           'StepResult', 'StepEstimate', 'StepIdentification', 'identify_step',
           'identify_steps']

TAU_DEFINITION_STEP = 'log-slope of the step response: dominant time constant'
TAU_DEFINITION_STEP_NONLINEAR = (
    'nonlinear least-squares fit of a first-order step response with dead time')

#: Input deviation, relative to the step, still counted as the same level.
_LEVEL_TOLERANCE = 0.05
#: The hold's tail must start this many time constants after the step.
_SETTLED_TAUS = 5.0
#: Fewest samples in a settled tail (enough for a mean and a deviation).
_MIN_TAIL = 3
#: Smallest speed change, in noise deviations, that counts as a response.
_MIN_RESPONSE = 5.0


@dataclasses.dataclass(frozen=True, eq=False)
class StepNonlinearFit:
    """Nonlinear least-squares fit of one step segment.

    Attributes
    ----------
    k, k_stderr : float
        DC gain and its standard error [rad/s per V].
    tau, tau_stderr : float
        Time constant and its standard error [s].
    delay, delay_stderr : float
        Dead time and its standard error [s] (0 and 0 when not fitted).
    y0 : float
        Fitted speed before the step [rad/s].
    rmse : float
        Root-mean-square residual [rad/s].
    y_model : numpy.ndarray
        The fitted response at the step's samples (``StepResult.time``) [rad/s].
    """

    k: float
    k_stderr: float
    tau: float
    tau_stderr: float
    delay: float
    delay_stderr: float
    y0: float
    rmse: float
    y_model: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class StepResult:
    """Identification of one step segment.

    Attributes
    ----------
    segment : Segment
        The segment analysed.
    step_time : float
        Instant the new input level starts acting, t0 [s].
    amplitude : float
        Applied input change A (hold mean - level before) [V].
    u0 : float
        Input level before the step [V].
    y0, y0_stderr : float
        Speed before the step and its standard error [rad/s].
    y_ss, y_ss_stderr : float
        Settled speed and its standard error [rad/s].
    noise_std : float
        Standard deviation of y over the settled tail [rad/s].
    k, k_stderr : float
        (y_ss - y0) / A and its standard error [rad/s per V].
    tau, tau_stderr : float
        -1 / slope of the log line and its standard error [s].
    intercept, intercept_stderr : float
        The log line's value at t0 and its standard error [-].
    apparent_delay : float
        intercept tau: the dead time a pure delay would need to explain the intercept [s].
    window : tuple of float
        First and last sample time of the regression, relative to t0 [s].
    window_samples : int
        Samples in the regression.
    tau_definition : str
        :data:`TAU_DEFINITION_STEP`.
    time : numpy.ndarray
        Sample times relative to t0, from the settled tail before the step (the samples of
        y0) to the hold's end [s].
    y : numpy.ndarray
        Measured speed at ``time`` [rad/s].
    y_model : numpy.ndarray
        y0 + k A (1 - exp(-time / tau)) for time > 0, y0 before [rad/s].
    log_time : numpy.ndarray
        Hold sample times before the tail where y_ss - y has the step's sign [s].
    log_value : numpy.ndarray
        ln((y_ss - y) / (y_ss - y0)) at ``log_time`` [-].
    log_line : numpy.ndarray
        The regression line intercept - log_time / tau [-].
    nonlinear : StepNonlinearFit
        Nonlinear least-squares fit of the same samples.
    """

    segment: Segment
    step_time: float
    amplitude: float
    u0: float
    y0: float
    y0_stderr: float
    y_ss: float
    y_ss_stderr: float
    noise_std: float
    k: float
    k_stderr: float
    tau: float
    tau_stderr: float
    intercept: float
    intercept_stderr: float
    apparent_delay: float
    window: tuple[float, float]
    window_samples: int
    tau_definition: str
    time: np.ndarray
    y: np.ndarray
    y_model: np.ndarray
    log_time: np.ndarray
    log_value: np.ndarray
    log_line: np.ndarray
    nonlinear: StepNonlinearFit


@dataclasses.dataclass(frozen=True)
class StepEstimate:
    """Several steps combined by inverse-variance weighting.

    Attributes
    ----------
    k, k_stderr : float
        DC gain and its standard error [rad/s per V].
    tau, tau_stderr : float
        Time constant and its standard error [s].
    delay, delay_stderr : float
        Dead time and its standard error [s]; 0 for the log-slope method, whose model
        has none (each step reports its ``apparent_delay``).
    k_reduced_chi2, tau_reduced_chi2 : float
        Scatter of the steps about the mean relative to their errors (about 1 when they
        agree; the standard errors are inflated by its square root when it exceeds 1;
        NaN for a single step).
    """

    k: float
    k_stderr: float
    tau: float
    tau_stderr: float
    delay: float
    delay_stderr: float
    k_reduced_chi2: float
    tau_reduced_chi2: float


@dataclasses.dataclass(frozen=True, eq=False)
class StepIdentification:
    """Step identification of a whole recording.

    Attributes
    ----------
    steps : tuple of StepResult
        One result per identified step segment.
    skipped : tuple of (int, str)
        Step segments that could not be identified: (segment index, reason).
    log_slope : StepEstimate
        The combined log-slope (handout) estimate.
    nonlinear : StepEstimate
        The combined nonlinear least-squares estimate.
    """

    steps: tuple[StepResult, ...]
    skipped: tuple[tuple[int, str], ...]
    log_slope: StepEstimate
    nonlinear: StepEstimate

    def model(self, *, nonlinear: bool = False, experiment: str = '') -> FirstOrderModel:
        """Return the combined estimate as a model.

        Parameters
        ----------
        nonlinear : bool
            Use the nonlinear least-squares estimate (with its dead time) instead of the
            log-slope one.
        experiment : str
            Where the data came from (bag, run), kept in the model file.
        """
        estimate = self.nonlinear if nonlinear else self.log_slope
        per_step = []
        for step in self.steps:
            fit = step.nonlinear if nonlinear else step
            per_step.append({
                'segment': step.segment.index, 'amplitude': step.amplitude,
                'k': fit.k, 'k_stderr': fit.k_stderr, 'tau': fit.tau,
                'tau_stderr': fit.tau_stderr,
                **({'delay': fit.delay} if nonlinear else {'window': list(step.window)})})
        fit: dict[str, Any] = {
            'k_stderr': estimate.k_stderr, 'tau_stderr': estimate.tau_stderr,
            'k_reduced_chi2': estimate.k_reduced_chi2,
            'tau_reduced_chi2': estimate.tau_reduced_chi2, 'steps': per_step,
            'skipped': [{'segment': index, 'reason': reason} for index, reason in self.skipped]}
        if nonlinear:
            fit['delay_stderr'] = estimate.delay_stderr
        return FirstOrderModel(
            k=estimate.k, tau=estimate.tau, delay=estimate.delay,
            method='step_nonlinear' if nonlinear else 'step',
            tau_definition=TAU_DEFINITION_STEP_NONLINEAR if nonlinear else TAU_DEFINITION_STEP,
            experiment=experiment, fit=fit)


def identify_step(*, t: np.ndarray, u: np.ndarray, y: np.ndarray, segment: Segment,
                  tail_fraction: float = 0.25, n_sigma: float = 5.0,
                  floor_fraction: float = 0.02, fit_delay: bool = True) -> StepResult:
    """Identify k and tau from one step segment.

    Parameters
    ----------
    t, u, y : array_like
        The recording: sample instants [s], input [V] (u[k] held over (t[k-1], t[k]]),
        speed [rad/s].
    segment : Segment
        A ``step`` segment; the constant-input stretch before it gives the baseline.
    tail_fraction : float
        Part of the hold (and of the stretch before) averaged as settled, in (0, 0.5].
    n_sigma : float
        The log window ends where y_ss - y falls below ``n_sigma`` noise deviations of the
        tail or below ``floor_fraction`` of the step, whichever is larger.
    floor_fraction : float
        See ``n_sigma`` (it alone decides on noise-free data).
    fit_delay : bool
        Fit a dead time in the nonlinear refinement. Its bound at 0 makes the fit
        one-sided, which biases tau slightly low for a plant with no dead time at all;
        a real rig always has some (computation delay, the current loop's fast pole).

    Raises
    ------
    IdentificationError
        The segment is not a step, the input does not step or is not held, nothing
        constant precedes it, the output does not respond, the hold is too short to
        settle, or the window is too short to fit.
    """
    t, u, y = check_recording(t=t, u=u, y=y)
    _check_settings(tail_fraction=tail_fraction, n_sigma=n_sigma, floor_fraction=floor_fraction)
    return _identify_step(t, u, y, segment, tail_fraction=tail_fraction, n_sigma=n_sigma,
                          floor_fraction=floor_fraction, fit_delay=fit_delay)


def _check_settings(*, tail_fraction: float, n_sigma: float, floor_fraction: float) -> None:
    """Raise IdentificationError for settings outside their ranges."""
    if not (0.0 < tail_fraction <= 0.5 and n_sigma > 0.0 and 0.0 < floor_fraction < 1.0):
        raise IdentificationError(
            'need 0 < tail_fraction <= 0.5, n_sigma > 0 and 0 < floor_fraction < 1')


def _identify_step(t: np.ndarray, u: np.ndarray, y: np.ndarray, segment: Segment, *,
                   tail_fraction: float, n_sigma: float, floor_fraction: float,
                   fit_delay: bool) -> StepResult:
    """Identify one step segment of a checked recording."""
    if segment.kind != 'step':
        raise IdentificationError(f'segment {segment.index} is a {segment.kind}, not a step')
    name = f'step segment {segment.index}'
    span = segment_span(t=t, start=segment.start, end=segment.end)
    if span.start < 1 or span.stop - span.start < 2 * _MIN_TAIL:
        raise IdentificationError(f'{name}: too few samples in it or none before it')
    jump, change = _step_instant(u, span, name)
    stop = span.stop
    level_before = u[jump - 1]
    stretch = _stretch_start(u, jump, level_before, _LEVEL_TOLERANCE * abs(change),
                             lookback=stop - jump)
    if jump - stretch < _MIN_TAIL:
        raise IdentificationError(
            f'{name}: the input changes just before the step; rest before each step')
    amplitude = float(np.mean(u[jump:stop]) - np.mean(u[stretch:jump]))
    step_time = float(t[jump - 1])

    y0, y0_stderr, _ = _settled(y[stretch:jump], tail_fraction)
    first = jump - max(_MIN_TAIL, round(tail_fraction * (jump - stretch)))
    tail = stop - max(_MIN_TAIL, round(tail_fraction * (stop - jump)))
    y_ss, y_ss_stderr, noise_std = _settled(y[jump:stop], tail_fraction)
    rise = y_ss - y0
    if abs(rise) <= _MIN_RESPONSE * max(noise_std, math.hypot(y0_stderr, y_ss_stderr)):
        raise IdentificationError(
            f'{name}: the speed does not respond ({rise:.3g} rad/s change, noise '
            f'{noise_std:.3g} rad/s); is the motor enabled?')

    x = t[jump:tail] - step_time
    gap = np.sign(rise) * (y_ss - y[jump:tail])
    threshold = max(n_sigma * noise_std, floor_fraction * abs(rise))
    window = _log_window(x, gap, abs(rise), threshold, name)
    slope, intercept, slope_stderr, intercept_stderr = _log_line(
        x[window], gap[window], abs(rise), noise_std, y_ss_stderr, y0_stderr)
    if slope >= 0.0:
        raise IdentificationError(f'{name}: the response does not approach y_ss exponentially')
    tau = -1.0 / slope
    # both tails must start 5 tau after the input last changed, or their means are biased;
    # a rest that starts the recording has no known change: its flatness decides
    hold_settled = (t[tail] - step_time) / tau
    rest_settled = (t[first] - t[max(stretch - 1, 0)]) / tau
    if stretch == 0:
        _check_flat(t[:jump], y[:jump], drift_limit=threshold,
                    spread_limit=max(2.0 * noise_std, floor_fraction * abs(rise)), name=name)
        rest_settled = math.inf
    if min(hold_settled, rest_settled) < _SETTLED_TAUS:
        which, settled = (('step', hold_settled) if hold_settled < _SETTLED_TAUS
                          else ('rest before the step', rest_settled))
        raise IdentificationError(
            f'{name}: the settled tail of the {which} starts only {settled:.1f} tau after '
            f'the input changed, so it is not settled; hold steps and rests at least '
            f'{_SETTLED_TAUS / (1.0 - tail_fraction) * tau:.3g} s')

    time = t[first:stop] - step_time
    positive = gap > 0.0
    log_time = x[positive]
    nonlinear = _nonlinear_fit(time, y[first:stop], amplitude=amplitude,
                               start=(y0, rise / amplitude, tau, max(intercept * tau, 0.0)),
                               fit_delay=fit_delay)
    return StepResult(
        segment=segment, step_time=step_time, amplitude=amplitude, u0=float(level_before),
        y0=y0, y0_stderr=y0_stderr, y_ss=y_ss, y_ss_stderr=y_ss_stderr, noise_std=noise_std,
        k=rise / amplitude, k_stderr=math.hypot(y0_stderr, y_ss_stderr) / abs(amplitude),
        tau=tau, tau_stderr=slope_stderr / slope ** 2, intercept=intercept,
        intercept_stderr=intercept_stderr, apparent_delay=intercept * tau,
        window=(float(x[window.start]), float(x[window.stop - 1])),
        window_samples=window.stop - window.start,
        tau_definition=TAU_DEFINITION_STEP, time=time, y=y[first:stop],
        y_model=y0 + rise * -np.expm1(-np.maximum(time, 0.0) / tau),
        log_time=log_time, log_value=np.log(gap[positive] / abs(rise)),
        log_line=intercept + slope * log_time, nonlinear=nonlinear)


def identify_steps(*, t: np.ndarray, u: np.ndarray, y: np.ndarray,
                   segments: Sequence[Segment] | None = None, tail_fraction: float = 0.25,
                   n_sigma: float = 5.0, floor_fraction: float = 0.02,
                   fit_delay: bool = True) -> StepIdentification:
    """Identify every step segment of a recording and combine them.

    Parameters
    ----------
    t, u, y : array_like
        The recording: sample instants [s], input [V], speed [rad/s].
    segments : sequence of Segment, optional
        The experiment's marks; without them the segments are detected from u with the
        default settings (pass ``find_segments(...)`` for others).
    tail_fraction, n_sigma, floor_fraction, fit_delay
        See :func:`identify_step`.

    Returns
    -------
    StepIdentification
        Per-step results, skipped steps with reasons, and the combined estimates.

    Raises
    ------
    IdentificationError
        The recording is invalid, has no step segment, or no step could be identified
        (the message gives the first step's reason).
    """
    t, u, y = check_recording(t=t, u=u, y=y)
    _check_settings(tail_fraction=tail_fraction, n_sigma=n_sigma, floor_fraction=floor_fraction)
    steps = [segment for segment in find_segments(t=t, u=u, segments=segments)
             if segment.kind == 'step']
    if not steps:
        raise IdentificationError('no excitation: the recording has no step segment')
    results, skipped = [], []
    for segment in steps:
        try:
            results.append(_identify_step(
                t, u, y, segment, tail_fraction=tail_fraction, n_sigma=n_sigma,
                floor_fraction=floor_fraction, fit_delay=fit_delay))
        except IdentificationError as error:
            skipped.append((segment.index, str(error)))
    if not results:
        raise IdentificationError(f'no step could be identified: {skipped[0][1]}')
    fits = [result.nonlinear for result in results]
    return StepIdentification(
        steps=tuple(results), skipped=tuple(skipped),
        log_slope=_combine(results, with_delay=False),
        nonlinear=_combine(fits, with_delay=True))


def _step_instant(u: np.ndarray, span: slice, name: str) -> tuple[int, float]:
    """Return the first sample at the new level of the step in ``span`` and the change [V]."""
    before = u[span.start - 1]
    hold = u[span]
    level = np.median(hold[hold.size // 2:])
    change = level - before
    if change == 0.0:
        raise IdentificationError(
            f'{name}: the applied input does not change at the step (held at {before:.4g} V);'
            ' was the driver disabled?')
    moved = np.flatnonzero(np.abs(hold - before) > 0.5 * abs(change))
    jump = span.start + int(moved[0])
    if np.max(np.abs(u[jump:span.stop] - level)) > _LEVEL_TOLERANCE * abs(change):
        raise IdentificationError(
            f'{name}: the applied input is not held during the step (it varies by more than '
            f'{_LEVEL_TOLERANCE:.0%} of the step)')
    return jump, float(change)


def _log_window(x: np.ndarray, gap: np.ndarray, rise: float, threshold: float,
                name: str) -> slice:
    """Return the samples to regress: off the baseline and above the noise floor.

    The window starts at the first sample that has moved ``threshold`` off y0 (so a dead
    time's flat start is left out) and ends where a first line through the samples down to
    the first one below ``threshold`` reaches it: ending at that noisy sample itself would
    keep only samples whose noise happened to be high, and bias tau up.
    """
    moved = np.flatnonzero(gap < rise - threshold)
    begin = int(moved[0]) if moved.size else gap.size
    below = np.flatnonzero(gap[begin:] < threshold)
    stop = begin + (int(below[0]) if below.size else gap.size - begin)
    if stop - begin >= 3:
        centred = x[begin:stop] - x[begin:stop].mean()
        slope = np.dot(centred, np.log(gap[begin:stop] / rise)) / np.dot(centred, centred)
        intercept = np.log(gap[begin:stop] / rise).mean() - slope * x[begin:stop].mean()
        if slope < 0.0:
            end = (np.log(threshold / rise) - intercept) / slope
            stop = begin + int(np.searchsorted(x[begin:], end, side='right'))
            nonpositive = np.flatnonzero(gap[begin:stop] <= 0.0)
            stop = begin + int(nonpositive[0]) if nonpositive.size else stop
    if stop - begin < 3:
        raise IdentificationError(
            f'{name}: only {stop - begin} samples between the baseline and the noise floor; '
            'use a larger step or a faster sample rate')
    return slice(begin, stop)


def _check_flat(t: np.ndarray, y: np.ndarray, *, drift_limit: float, spread_limit: float,
                name: str) -> None:
    """Raise IdentificationError unless the rest's speed is flat within the limits [rad/s]."""
    slope = np.polyfit(t - t.mean(), y, 1)[0]
    drift = abs(slope) * (t[-1] - t[0])
    spread = float(np.std(y))
    if drift > drift_limit or spread > spread_limit:
        raise IdentificationError(
            f'{name}: the rest that starts the recording is not settled: its speed drifts by '
            f'{drift:.3g} rad/s (limit {drift_limit:.3g}) and spreads {spread:.3g} rad/s '
            f'(limit {spread_limit:.3g}); start recording with the motor at rest, or give '
            'the whole-record fit (method output_error) the record')


def _stretch_start(u: np.ndarray, jump: int, level: float, scale: float, *,
                   lookback: int) -> int:
    """Return the first sample of the constant-input stretch ending just before ``jump``."""
    lo = max(0, jump - lookback)
    off = np.flatnonzero(np.abs(u[lo:jump] - level) > scale)
    return lo + int(off[-1]) + 1 if off.size else lo


def _settled(y: np.ndarray, tail_fraction: float) -> tuple[float, float, float]:
    """Return mean, its standard error and the deviation of the tail of ``y``."""
    size = max(_MIN_TAIL, round(tail_fraction * y.size))
    tail = y[-size:]
    mean = float(tail.mean())
    deviation = float(tail.std(ddof=1))
    if deviation == 0.0:
        return mean, 0.0, 0.0
    centred = tail - mean
    # lag-1 correlated noise (ripple, filtering) has fewer independent samples, and
    # alternating noise more; the clip keeps a noisy estimate within a factor of 3
    correlation = float(np.dot(centred[1:], centred[:-1]) / np.dot(centred, centred))
    correlation = min(max(correlation, -0.5), 0.99)
    effective = size * (1.0 - correlation) / (1.0 + correlation)
    return mean, deviation / math.sqrt(effective), deviation


def _log_line(x: np.ndarray, gap: np.ndarray, rise: float, noise_std: float,
              y_ss_stderr: float, y0_stderr: float) -> tuple[float, float, float, float]:
    """Fit ln(gap / rise) = intercept + slope x; return slope, intercept and their errors.

    Noise e on the gap biases its logarithm by about -var(e) / (2 gap^2) (ln is concave),
    which would steepen the line where the gap nears the noise floor; each value is
    corrected by that amount, with the gap taken from a first fit.
    """
    value = np.log(gap / rise)
    centred = x - x.mean()
    slope_weights = centred / np.dot(centred, centred)
    intercept_weights = 1.0 / x.size - x.mean() * slope_weights
    for _ in range(2):
        slope = float(np.dot(slope_weights, value))
        intercept = float(np.dot(intercept_weights, value))
        fitted_gap = rise * np.exp(intercept + slope * x)
        value = np.log(gap / rise) + 0.5 * (noise_std / fitted_gap) ** 2
    slope = float(np.dot(slope_weights, value))
    intercept = float(np.dot(intercept_weights, value))
    # ln scatters more near the floor: its variance is noise^2 / gap^2, scaled up by the
    # reduced chi^2 of the weighted line when a line does not fit (a second-order plant
    # bends the log curve); noise-free data leave only the misfit, sample by sample (HC1)
    if noise_std > 0.0:
        variance = (noise_std / fitted_gap) ** 2
        basis = np.column_stack((np.ones_like(x), x)) / np.sqrt(variance)[:, None]
        _, chi2, *_ = np.linalg.lstsq(basis, value / np.sqrt(variance), rcond=None)
        chi2 = float(chi2[0]) / (x.size - 2) if chi2.size and x.size > 2 else 1.0
        variance = variance * max(chi2, 1.0)
    else:
        variance = (value - intercept - slope * x) ** 2 * x.size / max(x.size - 2, 1)
    slope_var = np.dot(slope_weights ** 2, variance)
    intercept_var = np.dot(intercept_weights ** 2, variance)
    # y_ss enters every ln term: d ln(y_ss - y_i) / d y_ss - d ln(y_ss - y0) / d y_ss,
    # with y_ss - y_i from the line so the sensitivity is not noisy; y0 only shifts it
    sensitivity = 1.0 / fitted_gap - 1.0 / rise
    slope_var += (np.dot(slope_weights, sensitivity) * y_ss_stderr) ** 2
    intercept_var += ((np.dot(intercept_weights, sensitivity) * y_ss_stderr) ** 2
                      + (y0_stderr / rise) ** 2)
    return slope, intercept, math.sqrt(slope_var), math.sqrt(intercept_var)


def _nonlinear_fit(time: np.ndarray, y: np.ndarray, *, amplitude: float,
                   start: tuple[float, float, float, float],
                   fit_delay: bool) -> StepNonlinearFit:
    """Fit y0 + k A (1 - exp(-(time - delay) / tau)) (0 before delay) by least squares."""
    y0, k, tau, delay = start

    def parts(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lag = np.maximum(time - (p[3] if fit_delay else 0.0), 0.0)
        return lag, np.exp(-lag / p[2])

    def residuals(p: np.ndarray) -> np.ndarray:
        _, decay = parts(p)
        return p[0] + p[1] * amplitude * (1.0 - decay) - y

    def jacobian(p: np.ndarray) -> np.ndarray:
        lag, decay = parts(p)
        columns = [np.ones_like(time), amplitude * (1.0 - decay),
                   -p[1] * amplitude * decay * lag / p[2] ** 2]
        if fit_delay:
            columns.append(np.where(lag > 0.0, -p[1] * amplitude * decay / p[2], 0.0))
        return np.column_stack(columns)

    initial = np.array([y0, k, tau, delay] if fit_delay else [y0, k, tau])
    lower = [-np.inf, -np.inf, 1e-3 * tau] + ([0.0] if fit_delay else [])
    upper = [np.inf, np.inf, 1e3 * tau] + ([0.5 * time[-1]] if fit_delay else [])
    initial = np.clip(initial, lower, upper)
    solution = scipy.optimize.least_squares(residuals, initial, jac=jacobian,
                                            bounds=(lower, upper), x_scale='jac')
    p = solution.x
    dof = max(time.size - p.size, 1)
    variance = 2.0 * solution.cost / dof
    covariance = variance * np.linalg.pinv(solution.jac.T @ solution.jac)
    stderr = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    return StepNonlinearFit(
        k=float(p[1]), k_stderr=float(stderr[1]), tau=float(p[2]), tau_stderr=float(stderr[2]),
        delay=float(p[3]) if fit_delay else 0.0,
        delay_stderr=float(stderr[3]) if fit_delay else 0.0, y0=float(p[0]),
        rmse=math.sqrt(variance * dof / time.size), y_model=y + solution.fun)


def _combine(fits: Sequence[Any], *, with_delay: bool) -> StepEstimate:
    """Combine per-step k, tau (and delay) by inverse-variance weighting."""
    k, k_stderr, k_chi2 = _weighted_mean([f.k for f in fits], [f.k_stderr for f in fits])
    tau, tau_stderr, tau_chi2 = _weighted_mean([f.tau for f in fits],
                                               [f.tau_stderr for f in fits])
    delay, delay_stderr = 0.0, 0.0
    if with_delay:
        delay, delay_stderr, _ = _weighted_mean([f.delay for f in fits],
                                                [f.delay_stderr for f in fits])
    return StepEstimate(k=k, k_stderr=k_stderr, tau=tau, tau_stderr=tau_stderr, delay=delay,
                        delay_stderr=delay_stderr, k_reduced_chi2=k_chi2,
                        tau_reduced_chi2=tau_chi2)


def _weighted_mean(values: Sequence[float],
                   stderrs: Sequence[float]) -> tuple[float, float, float]:
    """Return the inverse-variance mean, its Birge-inflated error and the reduced chi^2."""
    values = np.asarray(values, dtype=float)
    # noise-free data have zero errors: floor them so the weights stay finite
    stderrs = np.maximum(np.asarray(stderrs, dtype=float), 1e-9 * np.max(np.abs(values)))
    weights = 1.0 / stderrs ** 2 if np.all(stderrs > 0.0) else np.ones_like(values)
    mean = float(np.dot(weights, values) / weights.sum())
    stderr = 1.0 / math.sqrt(weights.sum())
    if values.size < 2:
        return mean, stderr, math.nan
    chi2 = float(np.dot(weights, (values - mean) ** 2) / (values.size - 1))
    return mean, stderr * math.sqrt(max(chi2, 1.0)), chi2
