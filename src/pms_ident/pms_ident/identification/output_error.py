"""Whole-record output-error identification of G(s) = k e^{-theta s} / (tau s + 1).

MATLAB's ``procest`` for a first-order-plus-dead-time model: any excitation (steps of any
length, staircases, sines, chirps, PRBS, real data) and irregular sample times.

The model is simulated exactly on the recorded input. u[n] is held over (t[n-1], t[n]]
(SPEC §3); before the record the plant rests at the fitted initial output. The undelayed
response z obeys, over each actual interval dt_n,

    z[n] = a_n z[n-1] + (1 - a_n) k u[n],   a_n = exp(-dt_n / tau),

and the dead time shifts the held input in continuous time: y(t) = z(t - theta), with z
between samples decaying from z[j-1] towards k u[j], so a fractional delay is exact, not
rounded to a sample. k, tau, theta and the initial output minimise the output error
sum (y - y_model)^2 by ``scipy.optimize.least_squares`` with the analytic Jacobian
(dz/dtau by its own recurrence, dy/dtheta = -(k u - y) / tau).

Starting values come from the data, never a hand guess: an ARX model
y[n] = a y[n-1] + b u[n-d] fitted for each delay d of up to a tenth of the record (at
most :data:`_MAX_ARX_LAG` samples), the best d giving theta, a giving tau = -dt / ln a and
b / (1 - a) giving k; one instrumental-variable pass (the ARX model's own simulated
output in place of the noisy y[n-1]) removes most of the bias output noise gives a.

Standard errors of k, tau and theta come from the Jacobian at the solution scaled by the
residual variance, (J^T J)^-1 RSS / (N - 4): right for white output noise, optimistic for
coloured noise (the residuals' lag-1 correlation is reported so that can be judged).

Fit figures are MATLAB ``compare``'s NRMSE fit [%] (:func:`.nrmse_fit`): over the whole
record, and over the held-out window the fit did not see (with its own initial output,
as ``compare`` estimates it).

Long records: the simulation is the first-order recurrence in compiled code
(:func:`.first_order_scan`), a few passes over the arrays per evaluation, and the
Jacobian is built from the same passes. A record with more than ``prefix_samples``
estimation samples (300 000: five minutes at 1 kHz) is first fitted on that prefix,
simulated exactly from the record's start, then the least squares continue from there on
every sample, which takes only one or two more iterations: the final estimate, its errors
and fits use the whole record.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal

from pms_ident.identification.errors import IdentificationError
from pms_ident.identification.segmentation import check_recording
from pms_ident.identification.validation import first_order_scan, nrmse_fit, validate_model
from pms_sim.first_order import FirstOrderModel

__all__ = ['TAU_DEFINITION_OUTPUT_ERROR', 'OutputErrorFit', 'fit_output_error']

TAU_DEFINITION_OUTPUT_ERROR = (
    'output-error fit of a first-order model with dead time to the whole record')

#: Longest delay the ARX start tries [samples].
_MAX_ARX_LAG = 200
#: ARX rows used for the starting values (a strided subset of a longer record).
_MAX_ARX_ROWS = 50_000


@dataclasses.dataclass(frozen=True, eq=False)
class OutputErrorFit:
    """The whole-record fit and how well it predicts.

    Attributes
    ----------
    k, k_stderr : float
        DC gain and its standard error [rad/s per V].
    tau, tau_stderr : float
        Time constant and its standard error [s].
    delay, delay_stderr : float
        Dead time theta and its standard error [s].
    initial : float
        Output at rest before the record (the undelayed state at t[0]) [rad/s].
    start : tuple of float
        The ARX starting values (k [rad/s per V], tau [s], theta [s]).
    rmse : float
        Root-mean-square output error over the estimation samples [rad/s].
    residual_correlation : float
        Lag-1 autocorrelation of the residuals (about 0 for white noise, where the
        standard errors hold).
    fit_percent : float
        NRMSE fit over the whole record [%].
    holdout : tuple of float or None
        The held-out window (start, end) [s], None when nothing was held out.
    holdout_fit_percent : float
        NRMSE fit over the held-out window, its initial output re-estimated [%]; NaN
        without one.
    samples : int
        Samples in the estimation.
    t, y, y_model : numpy.ndarray
        The record and the fitted model's output at every sample [s], [rad/s].
    """

    k: float
    k_stderr: float
    tau: float
    tau_stderr: float
    delay: float
    delay_stderr: float
    initial: float
    start: tuple[float, float, float]
    rmse: float
    residual_correlation: float
    fit_percent: float
    holdout: tuple[float, float] | None
    holdout_fit_percent: float
    samples: int
    t: np.ndarray
    y: np.ndarray
    y_model: np.ndarray

    def model(self, *, experiment: str = '') -> FirstOrderModel:
        """Return the fit as a FirstOrderModel whose method is ``output_error``."""
        fit: dict[str, Any] = {
            'k_stderr': self.k_stderr, 'tau_stderr': self.tau_stderr,
            'delay_stderr': self.delay_stderr, 'initial': self.initial,
            'rmse': self.rmse, 'residual_correlation': self.residual_correlation,
            'record_fit_percent': self.fit_percent, 'samples': self.samples,
            'start': {'k': self.start[0], 'tau': self.start[1], 'delay': self.start[2]}}
        if self.holdout is not None:
            fit['holdout'] = {'start': self.holdout[0], 'end': self.holdout[1],
                              'fit_percent': self.holdout_fit_percent}
        return FirstOrderModel(k=self.k, tau=self.tau, delay=self.delay,
                               method='output_error',
                               tau_definition=TAU_DEFINITION_OUTPUT_ERROR,
                               experiment=experiment, fit=fit)


def fit_output_error(*, t: np.ndarray, u: np.ndarray, y: np.ndarray,
                     holdout: tuple[float, float] | None = None,
                     input_before: float | None = None,
                     prefix_samples: int = 300_000) -> OutputErrorFit:
    """Fit k, tau, the dead time and the initial output to a whole record.

    Parameters
    ----------
    t, u, y : array_like
        The record: sample instants [s] (strictly increasing, need not be uniform), input
        [V] (u[n] held over (t[n-1], t[n]]), speed [rad/s].
    holdout : tuple of float, optional
        Window (start, end) [s] left out of the fit and used to validate it; its samples
        are still simulated, so it may lie inside the record.
    input_before : float, optional
        Input held before the first sample [V], for a record that starts at the instant
        the input changed (e.g. 0 V for a step logged from the step on). Without it u[0]
        is taken to have been held before the record.
    prefix_samples : int
        A record with more estimation samples is first fitted on its first
        ``prefix_samples`` (if the input changes there), then refined on every sample (see
        the module docstring).

    Returns
    -------
    OutputErrorFit

    Raises
    ------
    IdentificationError
        The record is invalid, the input never changes, the output does not respond, or
        the held-out window leaves too little to fit.

    Examples
    --------
    >>> from pms_ident.identification import simulate_first_order
    >>> t = np.arange(0.0, 1.0, 1e-3)
    >>> u = np.where(t > 0.2, 1.0, 0.0)
    >>> y = simulate_first_order(t=t, u=u, k=2.0, tau=0.05, delay=0.0063)
    >>> fit = fit_output_error(t=t, u=u, y=y)
    >>> round(fit.k, 4), round(fit.tau, 5), round(fit.delay, 5)
    (2.0, 0.05, 0.0063)
    """
    t, u, y = check_recording(t=t, u=u, y=y)
    if input_before is not None:
        if not math.isfinite(input_before):
            raise IdentificationError(f'the input before the record must be finite, got '
                                      f'{input_before!r} V')
        # the plant rests before t[0] - dt with the input before; that instant is simulated
        # but has no measurement
        t = np.concatenate(([t[0] - (t[1] - t[0])], t))
        u = np.concatenate(([input_before], u))
        y = np.concatenate(([y[0]], y))
    if np.ptp(u) == 0.0:
        raise IdentificationError(
            f'constant input: u stays at {u[0]:.4g} V for the whole record, so it holds no '
            'excitation; record a change of the input (if the record starts at a step, '
            'give the input before it: --input-before)')
    measured = np.ones(t.size, dtype=bool)
    if input_before is not None:
        measured[0] = False
    held = np.zeros(t.size, dtype=bool)
    if holdout is not None:
        held = (t >= holdout[0]) & (t <= holdout[1])
        measured &= ~held
    if np.count_nonzero(measured) < 10:
        raise IdentificationError(
            f'only {np.count_nonzero(measured)} samples are left to fit outside the held-out '
            'window; record longer or hold out less')
    spread = float(np.std(y[measured]))
    if spread == 0.0:
        raise IdentificationError('the output is constant over the record: it does not '
                                  'respond to the input; is the motor enabled?')
    start = _arx_start(t, u, y, measured)
    p = np.array([start[0], start[1], start[2], y[np.flatnonzero(measured)[0]]])
    duration = float(t[-1] - t[0])
    dt_min = float(np.min(np.diff(t)))
    lower = [-np.inf, 1e-3 * dt_min, 0.0, -np.inf]
    upper = [np.inf, 1e3 * duration, 0.5 * duration, np.inf]
    p = np.clip(p, lower, upper)
    first = _prefix(u, measured, prefix_samples)
    if first is not None:
        p = _solve(t[:first], u[:first], y[:first], measured[:first], p, lower, upper).x
    solution = _solve(t, u, y, measured, p, lower, upper)
    p = solution.x
    residual = solution.fun
    dof = max(residual.size - p.size, 1)
    variance = 2.0 * solution.cost / dof
    covariance = variance * np.linalg.pinv(solution.jac.T @ solution.jac)
    stderr = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    k, tau, delay, initial = (float(value) for value in p)
    if k == 0.0:
        raise IdentificationError('the output does not respond to the input (fitted gain 0)')
    y_model = _simulate(t, u, k=k, tau=tau, delay=delay, initial=initial)
    centred = residual - residual.mean()
    energy = max(float(np.dot(centred, centred)), np.finfo(float).tiny)
    correlation = float(np.dot(centred[1:], centred[:-1])) / energy
    keep = slice(1, None) if input_before is not None else slice(None)
    holdout_fit = math.nan
    if holdout is not None and np.count_nonzero(held) >= 10:
        holdout_fit = validate_model(
            model=FirstOrderModel(k=k, tau=tau, delay=delay), t=t, u=u, y=y,
            start=holdout[0], end=holdout[1]).fit_percent
    return OutputErrorFit(
        k=k, k_stderr=float(stderr[0]), tau=tau, tau_stderr=float(stderr[1]), delay=delay,
        delay_stderr=float(stderr[2]), initial=initial,
        start=tuple(float(value) for value in start),
        rmse=math.sqrt(2.0 * solution.cost / residual.size),
        residual_correlation=correlation,
        fit_percent=nrmse_fit(y=y[keep], y_hat=y_model[keep]),
        holdout=None if holdout is None else (float(holdout[0]), float(holdout[1])),
        holdout_fit_percent=holdout_fit, samples=int(residual.size),
        t=t[keep], y=y[keep],
        y_model=y_model[keep])


class _Model:
    """Output and Jacobian of the model at the measured samples of one stretch."""

    def __init__(self, t: np.ndarray, u: np.ndarray, measured: np.ndarray) -> None:
        self.t, self.u = t, u
        self.dt = np.diff(t)
        self.measured = np.flatnonzero(measured)
        self._cache: tuple[bytes, tuple[np.ndarray, np.ndarray]] | None = None

    def evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the output and the Jacobian (columns k, tau, theta, initial)."""
        key = p.tobytes()
        if self._cache is None or self._cache[0] != key:
            self._cache = key, self._evaluate(p)
        return self._cache[1]

    def _evaluate(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k, tau, delay, initial = (float(value) for value in p)
        t, u = self.t, self.u
        a = np.exp(-self.dt / tau)
        a_full = np.concatenate(([1.0], a))
        # unit-gain forced response F and its tau-derivative; z = k F + initial P
        forced, _ = first_order_scan(a_full, np.concatenate(([0.0], (1.0 - a) * u[1:])))
        da = a * self.dt / tau ** 2
        d_forced, _ = first_order_scan(
            a_full, np.concatenate(([0.0], da * (forced[:-1] - u[1:]))))
        elapsed = t - t[0]
        free = np.exp(-elapsed / tau)
        d_free = free * elapsed / tau ** 2
        # evaluate z at s = t - theta for the measured samples: decay from t[j-1]
        s = t[self.measured] - delay
        j = np.searchsorted(t, s, side='left')
        before = j == 0
        j = np.maximum(j, 1)
        lag = s - t[j - 1]
        decay = np.exp(-lag / tau)
        target = u[j]
        z_prev = k * forced[j - 1] + initial * free[j - 1]
        output = decay * z_prev + (1.0 - decay) * k * target
        jacobian = np.empty((s.size, 4))
        jacobian[:, 0] = decay * forced[j - 1] + (1.0 - decay) * target
        jacobian[:, 1] = (decay * (k * d_forced[j - 1] + initial * d_free[j - 1])
                          + decay * lag / tau ** 2 * (z_prev - k * target))
        jacobian[:, 2] = -(k * target - output) / tau
        jacobian[:, 3] = decay * free[j - 1]
        output[before] = initial
        jacobian[before] = (0.0, 0.0, 0.0, 1.0)
        return output, jacobian


def _simulate(t: np.ndarray, u: np.ndarray, *, k: float, tau: float, delay: float,
              initial: float) -> np.ndarray:
    """Return the model's output at every sample [rad/s]."""
    model = _Model(t, u, np.ones(t.size, dtype=bool))
    return model.evaluate(np.array([k, tau, delay, initial]))[0]


def _solve(t: np.ndarray, u: np.ndarray, y: np.ndarray, measured: np.ndarray,
           p: np.ndarray, lower: list[float], upper: list[float]
           ) -> scipy.optimize.OptimizeResult:
    """Run least squares of the output error over the measured samples."""
    model = _Model(t, u, measured)
    target = y[measured]
    return scipy.optimize.least_squares(
        lambda p: model.evaluate(p)[0] - target, p, jac=lambda p: model.evaluate(p)[1],
        bounds=(lower, upper), x_scale='jac', method='trf')


def _prefix(u: np.ndarray, measured: np.ndarray, samples: int) -> int | None:
    """Return the length of the prefix to fit first, None to fit the whole record at once."""
    if np.count_nonzero(measured) <= samples:
        return None
    stop = int(np.flatnonzero(measured)[samples])
    return stop if np.ptp(u[:stop]) > 0.0 else None


def _arx_start(t: np.ndarray, u: np.ndarray, y: np.ndarray,
               measured: np.ndarray) -> tuple[float, float, float]:
    """Return k, tau, theta from ARX fits y[n] = a y[n-1] + b u[n-d], best d."""
    dt = float(np.median(np.diff(t)))
    lags = int(min(_MAX_ARX_LAG, max(t.size // 10, 1)))
    rows = np.arange(lags + 1, t.size)
    rows = rows[measured[rows] & measured[rows - 1]]
    if rows.size < 10:
        raise IdentificationError(f'too short to fit: {rows.size} usable samples')
    rows = rows[::max(1, rows.size // _MAX_ARX_ROWS)]
    target, previous = y[rows], y[rows - 1]
    best = None
    for lag in range(lags + 1):
        delayed = u[rows - lag]
        # normal equations of the two-column regression, and its residual sum of squares
        gram = np.array([[previous @ previous, previous @ delayed],
                         [previous @ delayed, delayed @ delayed]])
        moment = np.array([previous @ target, delayed @ target])
        try:
            coefficients = np.linalg.solve(gram, moment)
        except np.linalg.LinAlgError:
            continue
        rss = float(target @ target - coefficients @ moment)
        if best is None or rss < best[0]:
            best = rss, lag, coefficients
    if best is None:
        raise IdentificationError('the input and output are collinear: no first-order '
                                  'model explains them')
    _, lag, (a, b) = best
    # instrumental variables: the ARX model's own output, free of the measurement noise
    instrument = _arx_simulate(u, a, b, lag, y[0])
    basis = np.column_stack((y[rows - 1], u[rows - lag]))
    instruments = np.column_stack((instrument[rows - 1], u[rows - lag]))
    try:
        a_iv, b_iv = np.linalg.solve(instruments.T @ basis, instruments.T @ y[rows])
    except np.linalg.LinAlgError:
        a_iv, b_iv = a, b
    if 0.0 < a_iv < 1.0:
        a, b = a_iv, b_iv
    if not 0.0 < a < 1.0:
        raise IdentificationError(
            f'the output does not follow the input like a stable first-order plant (ARX '
            f'pole {a:.3g}); check that y is the speed caused by u')
    return float(b / (1.0 - a)), float(-dt / math.log(a)), float(lag * dt)


def _arx_simulate(u: np.ndarray, a: float, b: float, lag: int, initial: float) -> np.ndarray:
    """Return the ARX model's simulated output on u."""
    delayed = np.concatenate((np.full(lag, u[0]), u[:u.size - lag]))
    return scipy.signal.lfilter([b], [1.0, -a], delayed,
                                zi=[a * initial])[0] if a else b * delayed
