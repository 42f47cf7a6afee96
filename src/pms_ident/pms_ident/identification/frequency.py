"""Frequency-response identification from sine segments (handout Q8–Q9).

For each sine segment at the known frequency w, the input and the output are fitted
separately over the measured (post-settling) whole cycles by *linear* least squares::

    x(t) ~ a sin(w (t - t_ref)) + b cos(w (t - t_ref)) + c
         = A sin(w (t - t_ref) + phi) + c,   A = hypot(a, b),  phi = atan2(b, a)

with t_ref the start of the measured cycles (both fits share it, so only phi_out - phi_in
matters and large absolute times lose no precision). gain = A_out / A_in and
phase = phi_out - phi_in, unwrapped across increasing frequency.

Zero-order hold and sampling. u[k] is held over (t[k-1], t[k]] (SPEC §3) while y[k] is the
speed at the instant t[k]. Both are fitted at their sample times, so the points are the
handout's raw ratio, which is the *sampled-data* response: the voltage the plant received
over (t[k-1], t[k]] leads the sine fitted to u[k] at t[k] by half a sample (14 degrees at
500 rad/s and 1 kHz), is attenuated by sinc(w T / 2), and the staircase's harmonics at
n 2 pi / T +- w fold back onto w in the samples (about 1 % of gain there). Rather than
correct the points approximately (shifting and scaling them still leaves the folding), the
model is compared with them through its exact ZOH-sampled response: for
x[k] = a x[k-1] + (1 - a) k u[k], a = exp(-T / tau), and a delay (m + e) T::

    G_T(w) = e^{-j w m T} (d e^{-j w T} G_0(w) + (1 - d) k),
    G_0(w) = (1 - a) k / (1 - a e^{-j w T}),   d = exp(-(1 - e) T / tau)

(the output sampled at t - delay, as :mod:`.validation` simulates it), with T each point's
median sample interval. The fitted k, tau and delay are then those of the continuous
plant, and exact for first-order data at any frequency below Nyquist.

The first-order model k e^{-j w delay} / (j w tau + 1) is fitted to the Bode points by
complex nonlinear least squares on the relative error G_T / G_measured - 1 (its real part
is a relative gain error, its imaginary part a phase error [rad]), each part weighted by
the point's standard error from the sine fits (floored at 0.01 %, so noise-free points
weigh equally); the delay is optional, and the fit starts from the tau and delay that
match the unwrapped phase. A second-order plant fitted with a delay has its fast pole
absorbed in the delay, which keeps k and tau close to the dominant pole's. Standard
errors come from the fit's Jacobian, scaled by the reduced chi^2 when the points scatter
more than their errors.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import scipy.optimize

from pms_ident.identification.errors import IdentificationError
from pms_ident.identification.segmentation import check_recording, find_segments, segment_span
from pms_ident.segment_marks import Segment, SegmentFormatError
from pms_sim.first_order import FirstOrderModel

__all__ = ['TAU_DEFINITION_FREQUENCY', 'SineFit', 'FrequencyPoint', 'FrequencyResult',
           'fit_sine', 'identify_frequency']

TAU_DEFINITION_FREQUENCY = 'first-order fit to the frequency response'

#: Fewest samples in a measured window.
_MIN_WINDOW = 8
#: Smallest relative gain / phase [rad] error a point is weighted with (0.01 %).
_ERROR_FLOOR = 1e-4


@dataclasses.dataclass(frozen=True)
class SineFit:
    """A sinusoid A sin(w (t - reference) + phase) + offset fitted by linear least squares.

    Attributes
    ----------
    frequency : float
        The known frequency w [rad/s].
    reference : float
        Time origin of the phase [s].
    amplitude, amplitude_stderr : float
        A and its standard error [unit of the signal].
    phase, phase_stderr : float
        phi and its standard error [rad], in (-pi, pi].
    offset : float
        c [unit of the signal].
    residual_rms : float
        Root-mean-square residual [unit of the signal].
    fit_percent : float
        100 (1 - ||residual|| / ||x - mean(x)||) [%]; NaN for a constant signal.
    samples : int
        Samples fitted.
    """

    frequency: float
    reference: float
    amplitude: float
    amplitude_stderr: float
    phase: float
    phase_stderr: float
    offset: float
    residual_rms: float
    fit_percent: float
    samples: int

    @property
    def phasor(self) -> complex:
        """A e^{j phi}: the complex amplitude."""
        return self.amplitude * complex(math.cos(self.phase), math.sin(self.phase))


@dataclasses.dataclass(frozen=True)
class FrequencyPoint:
    """One Bode point from one sine segment.

    Attributes
    ----------
    segment : Segment
        The sine segment.
    frequency : float
        w [rad/s].
    window : tuple of float
        Start and end of the measured cycles [s].
    input, output : SineFit
        Fits of u [V] and y [rad/s] at the sample times.
    sample_time : float
        Median sample interval T of the window [s].
    gain, gain_stderr : float
        A_out / A_in and its standard error [rad/s per V].
    phase, phase_stderr : float
        phi_out - phi_in, unwrapped across frequency, and its standard error [rad].
    """

    segment: Segment
    frequency: float
    window: tuple[float, float]
    input: SineFit
    output: SineFit
    sample_time: float
    gain: float
    gain_stderr: float
    phase: float
    phase_stderr: float


@dataclasses.dataclass(frozen=True, eq=False)
class FrequencyResult:
    """Frequency-response identification of a recording.

    Attributes
    ----------
    points : tuple of FrequencyPoint
        Bode points sorted by frequency.
    skipped : tuple of (int, str)
        Sine segments that gave no point: (segment index, reason).
    frequency : numpy.ndarray
        Point frequencies [rad/s].
    gain, gain_stderr : numpy.ndarray
        Measured gain and its standard error [rad/s per V].
    phase, phase_stderr : numpy.ndarray
        Measured phase (unwrapped) and its standard error [rad].
    k, k_stderr : float
        Fitted DC gain and its standard error [rad/s per V].
    tau, tau_stderr : float
        Fitted time constant and its standard error [s].
    delay, delay_stderr : float
        Fitted dead time and its standard error [s] (0 and 0 when not fitted).
    fit_delay : bool
        Whether the delay was fitted.
    relative_rms : float
        RMS of |G_model / G_measured - 1| over the points [-].
    tau_definition : str
        :data:`TAU_DEFINITION_FREQUENCY`.
    model_frequency : numpy.ndarray
        Dense frequency grid for plotting the model, below Nyquist [rad/s].
    model_gain, model_phase : numpy.ndarray
        The continuous model's |G| [rad/s per V] and phase [rad] on that grid.
    sampled_gain, sampled_phase : numpy.ndarray
        The model's ZOH-sampled response G_T (what the points measure) on that grid, at
        the median sample interval [rad/s per V], [rad].
    """

    points: tuple[FrequencyPoint, ...]
    skipped: tuple[tuple[int, str], ...]
    frequency: np.ndarray
    gain: np.ndarray
    gain_stderr: np.ndarray
    phase: np.ndarray
    phase_stderr: np.ndarray
    k: float
    k_stderr: float
    tau: float
    tau_stderr: float
    delay: float
    delay_stderr: float
    fit_delay: bool
    relative_rms: float
    tau_definition: str
    model_frequency: np.ndarray
    model_gain: np.ndarray
    model_phase: np.ndarray
    sampled_gain: np.ndarray
    sampled_phase: np.ndarray

    def model(self, *, experiment: str = '') -> FirstOrderModel:
        """Return the fitted first-order model, method 'frequency'.

        Parameters
        ----------
        experiment : str
            Where the data came from (bag, run), kept in the model file.
        """
        fit: dict[str, Any] = {
            'k_stderr': self.k_stderr, 'tau_stderr': self.tau_stderr,
            'delay_stderr': self.delay_stderr, 'fit_delay': self.fit_delay,
            'relative_rms': self.relative_rms,
            'points': [{'segment': p.segment.index, 'frequency': p.frequency,
                        'gain': p.gain, 'phase_deg': math.degrees(p.phase)}
                       for p in self.points],
            'skipped': [{'segment': index, 'reason': reason} for index, reason in self.skipped]}
        return FirstOrderModel(k=self.k, tau=self.tau, delay=self.delay, method='frequency',
                               tau_definition=self.tau_definition, experiment=experiment,
                               fit=fit)


def fit_sine(*, t: np.ndarray, x: np.ndarray, frequency: float,
             reference: float = 0.0) -> SineFit:
    """Fit A sin(w (t - reference) + phase) + offset at a known frequency (linear LS).

    Parameters
    ----------
    t : array_like
        Sample times [s].
    x : array_like
        Samples [any unit].
    frequency : float
        w [rad/s], > 0.
    reference : float
        Time origin of the phase [s]; keep it near t so the phase is accurate.

    Raises
    ------
    IdentificationError
        Fewer than 4 samples, mismatched lengths, or a non-positive frequency.

    Examples
    --------
    >>> t = np.linspace(0.0, 1.0, 101)
    >>> fit = fit_sine(t=t, x=2.0 * np.sin(2 * np.pi * t + 0.5) + 1.0, frequency=2 * np.pi)
    >>> round(fit.amplitude, 6), round(fit.phase, 6), round(fit.offset, 6)
    (2.0, 0.5, 1.0)
    """
    return _fit_sines(t, (x,), frequency=frequency, reference=reference)[0]


def _fit_sines(t: np.ndarray, signals: Sequence[np.ndarray], *, frequency: float,
               reference: float) -> tuple[SineFit, ...]:
    """Fit each signal as :func:`fit_sine` does, on one basis (computed once)."""
    t = np.asarray(t, dtype=float)
    signals = [np.asarray(x, dtype=float) for x in signals]
    for x in signals:
        if t.shape != x.shape or t.ndim != 1 or t.size < 4:
            raise IdentificationError(
                f'a sine fit needs equally long 1-D t and x of >= 4 samples, got {t.shape}, '
                f'{x.shape}')
    if not frequency > 0.0:
        raise IdentificationError(f'a sine fit needs frequency > 0 rad/s, got {frequency}')
    angle = frequency * (t - reference)
    basis = np.column_stack((np.sin(angle), np.cos(angle), np.ones_like(angle)))
    inverse = np.linalg.pinv(basis.T @ basis)
    return tuple(_fit_on_basis(basis, inverse, x, frequency=frequency, reference=reference)
                 for x in signals)


def _fit_on_basis(basis: np.ndarray, inverse: np.ndarray, x: np.ndarray, *,
                  frequency: float, reference: float) -> SineFit:
    coefficients, *_ = np.linalg.lstsq(basis, x, rcond=None)
    a, b, offset = (float(value) for value in coefficients)
    residual = x - basis @ coefficients
    rss = float(np.dot(residual, residual))
    covariance = rss / (x.size - 3) * inverse
    amplitude = math.hypot(a, b)
    if amplitude > 0.0:
        va, vb, cab = covariance[0, 0], covariance[1, 1], covariance[0, 1]
        amplitude_var = (a * a * va + b * b * vb + 2.0 * a * b * cab) / amplitude ** 2
        phase_var = (b * b * va + a * a * vb - 2.0 * a * b * cab) / amplitude ** 4
    else:
        amplitude_var, phase_var = covariance[0, 0], math.inf
    spread = float(np.linalg.norm(x - x.mean()))
    return SineFit(
        frequency=float(frequency), reference=float(reference), amplitude=amplitude,
        amplitude_stderr=math.sqrt(max(amplitude_var, 0.0)), phase=math.atan2(b, a),
        phase_stderr=math.sqrt(max(phase_var, 0.0)), offset=offset,
        residual_rms=math.sqrt(rss / x.size),
        fit_percent=100.0 * (1.0 - math.sqrt(rss) / spread) if spread > 0.0 else math.nan,
        samples=int(x.size))


def identify_frequency(*, t: np.ndarray, u: np.ndarray, y: np.ndarray,
                       segments: Sequence[Segment] | None = None,
                       fit_delay: bool = True) -> FrequencyResult:
    """Measure the frequency response at every sine segment and fit a first-order model.

    Parameters
    ----------
    t, u, y : array_like
        The recording: sample instants [s], input [V] (u[k] held over (t[k-1], t[k]]),
        speed [rad/s].
    segments : sequence of Segment, optional
        The experiment's marks; without them the segments are detected from u with the
        default settings (pass ``find_segments(...)`` for others).
    fit_delay : bool
        Fit a dead time along with k and tau.

    Raises
    ------
    IdentificationError
        The recording is invalid, or fewer than two sine segments give a Bode point.
    """
    t, u, y = check_recording(t=t, u=u, y=y)
    sines = [segment for segment in find_segments(t=t, u=u, segments=segments)
             if segment.kind == 'sine']
    points, skipped = [], []
    for segment in sines:
        try:
            points.append(_point(t, u, y, segment))
        except (IdentificationError, SegmentFormatError) as error:
            skipped.append((segment.index, str(error)))
    if len(points) < 2:
        reason = f'; {skipped[0][1]}' if skipped else ''
        raise IdentificationError(
            f'no excitation: {len(points)} usable sine segments, the frequency method needs '
            f'at least 2{reason}')
    points.sort(key=lambda point: point.frequency)
    phase = np.unwrap([point.phase for point in points])
    points = [dataclasses.replace(point, phase=float(value))
              for point, value in zip(points, phase)]
    frequency = np.array([point.frequency for point in points])
    sample_time = np.array([point.sample_time for point in points])
    gain = np.array([point.gain for point in points])
    measured = gain * np.exp(1j * phase)
    k, tau, delay, stderr, relative_rms = _fit_model(
        frequency, sample_time, measured, phase,
        np.array([point.gain_stderr for point in points]),
        np.array([point.phase_stderr for point in points]), fit_delay=fit_delay)
    period = float(np.median(sample_time))
    dense = np.geomspace(frequency[0] / 2.0, min(frequency[-1] * 2.0, 0.95 * math.pi / period),
                         200)
    continuous = k * np.exp(-1j * dense * delay) / (1j * dense * tau + 1.0)
    sampled = _sampled_response(dense, period, k=k, tau=tau, delay=delay)
    return FrequencyResult(
        points=tuple(points), skipped=tuple(skipped), frequency=frequency, gain=gain,
        gain_stderr=np.array([point.gain_stderr for point in points]), phase=phase,
        phase_stderr=np.array([point.phase_stderr for point in points]), k=k,
        k_stderr=stderr[0], tau=tau, tau_stderr=stderr[1], delay=delay,
        delay_stderr=stderr[2], fit_delay=fit_delay, relative_rms=relative_rms,
        tau_definition=TAU_DEFINITION_FREQUENCY, model_frequency=dense,
        model_gain=np.abs(continuous), model_phase=np.unwrap(np.angle(continuous)),
        sampled_gain=np.abs(sampled), sampled_phase=np.unwrap(np.angle(sampled)))


def _point(t: np.ndarray, u: np.ndarray, y: np.ndarray, segment: Segment) -> FrequencyPoint:
    """Fit input and output of one sine segment over its measured cycles."""
    begin, end = segment.measured_window()
    span = segment_span(t=t, start=max(begin, segment.start), end=min(end, segment.end))
    if span.stop - span.start < _MIN_WINDOW or span.start < 1:
        raise IdentificationError(
            f'sine segment {segment.index}: {span.stop - span.start} samples in its measured '
            f'cycles (or none before them), at least {_MIN_WINDOW} needed')
    sample_time = float(np.median(np.diff(t[span.start - 1:span.stop])))
    frequency = segment.frequency
    if not frequency * sample_time < math.pi:
        raise IdentificationError(
            f'sine segment {segment.index}: {frequency:.6g} rad/s is above the Nyquist '
            f'frequency {math.pi / sample_time:.6g} rad/s')
    if np.ptp(u[span]) == 0.0:
        raise IdentificationError(
            f'sine segment {segment.index}: the applied input is constant; was the driver '
            'disabled?')
    fit_in, fit_out = _fit_sines(t[span], (u[span], y[span]), frequency=frequency,
                                 reference=begin)
    ratio = fit_out.phasor / fit_in.phasor
    gain = abs(ratio)
    return FrequencyPoint(
        segment=segment, frequency=frequency, window=(begin, end), input=fit_in,
        output=fit_out, sample_time=sample_time, gain=gain,
        gain_stderr=gain * math.hypot(fit_out.amplitude_stderr / max(fit_out.amplitude, 1e-300),
                                      fit_in.amplitude_stderr / fit_in.amplitude),
        phase=math.atan2(ratio.imag, ratio.real),
        phase_stderr=math.hypot(fit_out.phase_stderr, fit_in.phase_stderr))


def _sampled_response(frequency: np.ndarray, sample_time: np.ndarray | float, *, k: float,
                      tau: float, delay: float) -> np.ndarray:
    """Return the exact ZOH-sampled response G_T of k e^{-delay s} / (tau s + 1)."""
    a = np.exp(-sample_time / tau)
    turn = np.exp(-1j * frequency * sample_time)
    undelayed = (1.0 - a) * k / (1.0 - a * turn)
    whole, part = np.divmod(delay / sample_time, 1.0)
    d = np.exp(-(1.0 - part) * sample_time / tau)
    return np.exp(-1j * frequency * whole * sample_time) * (d * turn * undelayed
                                                            + (1.0 - d) * k)


def _initial_guess(frequency: np.ndarray, sample_time: np.ndarray, measured: np.ndarray,
                   phase: np.ndarray, *, fit_delay: bool) -> tuple[float, float, float]:
    """Return k, tau, delay to start the fit from, matching the unwrapped phase.

    The complex fit alone cannot tell a delay from one a whole period longer, so a start at
    zero delay can stall in the wrong valley; the unwrapped phase, less the hold's
    half-sample lead, is -atan(w tau) - w delay, matched on a grid of tau.
    """
    sign = 1.0 if measured[0].real >= 0.0 else -1.0
    lag = phase - (0.0 if sign > 0.0 else math.pi) - 0.5 * frequency * sample_time
    lag -= 2.0 * math.pi * np.round(lag[0] / (2.0 * math.pi))
    taus = np.geomspace(0.01 / frequency[-1], 100.0 / frequency[0], 400)
    rest = lag[None, :] + np.arctan(frequency[None, :] * taus[:, None])
    delays = np.zeros(taus.size)
    if fit_delay:
        delays = np.maximum(-(rest @ frequency) / np.dot(frequency, frequency), 0.0)
    cost = np.sum((rest + delays[:, None] * frequency[None, :]) ** 2, axis=1)
    best = int(np.argmin(cost))
    tau0 = float(taus[best])
    k0 = sign * float(np.median(np.abs(measured) * np.hypot(1.0, frequency * tau0)))
    return k0, tau0, float(delays[best])


def _fit_model(frequency: np.ndarray, sample_time: np.ndarray, measured: np.ndarray,
               phase: np.ndarray, gain_error: np.ndarray, phase_error: np.ndarray, *,
               fit_delay: bool) -> tuple[float, float, float, tuple[float, float, float], float]:
    """Fit k, tau (and delay) so the sampled response G_T matches the points.

    The relative error's real part is a relative gain error, its imaginary part a phase
    error [rad]; each is divided by the point's standard error, floored at
    :data:`_ERROR_FLOOR` (below what a rig resolves, so noise-free points weigh equally
    instead of by their rounding), and the covariance is scaled by the reduced chi^2 when
    the points scatter more than their errors (a model that does not fit).
    """
    k0, tau0, delay0 = _initial_guess(frequency, sample_time, measured, phase,
                                      fit_delay=fit_delay)
    real_weight = 1.0 / np.maximum(gain_error / np.abs(measured), _ERROR_FLOOR)
    imag_weight = 1.0 / np.maximum(phase_error, _ERROR_FLOOR)

    def residuals(p: np.ndarray) -> np.ndarray:
        model = _sampled_response(frequency, sample_time, k=p[0], tau=p[1],
                                  delay=p[2] if fit_delay else 0.0)
        error = model / measured - 1.0
        return np.concatenate((error.real * real_weight, error.imag * imag_weight))

    initial = [k0, tau0] + ([delay0] if fit_delay else [])
    lower = [-np.inf, 1e-6 * tau0] + ([0.0] if fit_delay else [])
    solution = scipy.optimize.least_squares(
        residuals, initial, bounds=(lower, np.inf), x_scale='jac')
    p = solution.x
    chi2 = 2.0 * solution.cost / max(solution.fun.size - p.size, 1)
    covariance = max(chi2, 1.0) * np.linalg.pinv(solution.jac.T @ solution.jac)
    stderr = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    half = frequency.size
    relative = (solution.fun[:half] / real_weight) ** 2 + (solution.fun[half:] / imag_weight) ** 2
    return (float(p[0]), float(p[1]), float(p[2]) if fit_delay else 0.0,
            (float(stderr[0]), float(stderr[1]), float(stderr[2]) if fit_delay else 0.0),
            math.sqrt(float(relative.mean())))
