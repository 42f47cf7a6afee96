"""Validate an identified first-order model against a measured (held-out) experiment.

The model k e^{-delay s} / (tau s + 1) is simulated exactly on the measured input: u[k] is
a voltage held over (t[k-1], t[k]] (SPEC §3), the model's state is propagated over each
actual sample interval with the exact zero-order-hold solution

    x(t[k]) = a_k x(t[k-1]) + (1 - a_k) k u[k],   a_k = exp(-(t[k] - t[k-1]) / tau),

and the dead time is honoured exactly by evaluating that piecewise-exponential solution at
t - delay. The recurrence runs in compiled code (BLAS ``?tbsv``, see
:func:`first_order_scan`), so a one-hour 1 kHz recording takes a fraction of a second.

The fit figure is MATLAB ``compare``'s normalised root-mean-square error fit::

    fit = 100 (1 - ||y - yhat|| / ||y - mean(y)||)   [%]
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg.blas import dtbsv as _tbsv

from pms_ident.identification.errors import IdentificationError
from pms_ident.identification.segmentation import check_recording
from pms_sim.first_order import FirstOrderModel

__all__ = ['ValidationResult', 'first_order_scan', 'simulate_first_order', 'nrmse_fit',
           'validate_model']

#: Below this, exp() of a double is exactly 0.
_UNDERFLOW = -746.0


@dataclasses.dataclass(frozen=True, eq=False)
class ValidationResult:
    """A model's simulated output next to the measured one.

    Attributes
    ----------
    model : FirstOrderModel
        The model that was simulated.
    experiment : str
        What the measurement is (e.g. 'step 2.5 V, segment 5').
    t : numpy.ndarray
        Sample instants [s].
    u : numpy.ndarray
        Measured input [V].
    y : numpy.ndarray
        Measured speed [rad/s].
    y_hat : numpy.ndarray
        Simulated speed [rad/s].
    initial : float
        Estimated model state (speed) at t[0] [rad/s].
    fit_percent : float
        NRMSE fit [%] (100 is perfect, 0 is no better than the mean).
    rmse : float
        Root-mean-square error of y_hat [rad/s].
    """

    model: FirstOrderModel
    experiment: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_hat: np.ndarray
    initial: float
    fit_percent: float
    rmse: float


def first_order_scan(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve x[i] = a[i] x[i-1] + b[i] (x[-1] = 0) and the products P[i] = a[0] ... a[i].

    The recurrence runs in compiled code, one pass: it is the unit lower-bidiagonal system
    x[i] - a[i] x[i-1] = b[i], solved by forward substitution (BLAS ``?tbsv``) -- the
    recurrence itself, in its order. The products are ``exp(cumsum(log a))`` (a running
    product would crawl through subnormal numbers), summed only until they underflow to
    0: the rest are 0.

    Parameters
    ----------
    a : numpy.ndarray
        Decay factors in [0, 1].
    b : numpy.ndarray
        Inputs, as long as ``a``.

    Returns
    -------
    x, products : numpy.ndarray
        The solution and the prefix products of ``a``.

    Examples
    --------
    >>> x, products = first_order_scan(np.array([0.5, 0.5, 0.5]), np.array([1.0, 1.0, 1.0]))
    >>> x.tolist(), products.round(12).tolist()
    ([1.0, 1.5, 1.75], [0.5, 0.25, 0.125])
    """
    return _scan(np.asarray(a, dtype=float), np.array(b, dtype=float))


def _scan(a: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return :func:`first_order_scan` of float arrays ``a`` and ``x`` (x is overwritten)."""
    if x.size > 1:
        band = np.empty((2, x.size), order='F')  # the band: unit diagonal, then -a
        band[0] = 1.0
        np.negative(a[1:], out=band[1, :-1])
        band[1, -1] = 0.0
        x = _tbsv(1, band, x, lower=1, diag=1, overwrite_x=1)
    return x, _prefix_products(a)


def _prefix_products(a: np.ndarray) -> np.ndarray:
    """Return exp(cumsum(log a)) (a >= 1e-300 taken), stopping once it underflows to 0.

    The running sum is continued block by block (doubling blocks), in the order
    ``numpy.cumsum`` adds, so the values are those of one cumsum over all of ``a``.
    """
    products = np.zeros(a.size)
    start, total, size = 0, 0.0, 4096
    while start < a.size:
        stop = min(start + size, a.size)
        sums = np.cumsum(np.concatenate(([total], np.log(np.maximum(a[start:stop], 1e-300)))))
        np.exp(sums[1:], out=products[start:stop])
        total = float(sums[-1])
        start, size = stop, 2 * size
        if total < _UNDERFLOW and start < a.size and a[start:].max() <= 1.0:
            break  # later sums only fall: their exp is 0
    return products


def _responses(t: np.ndarray, u: np.ndarray, *, k: float, tau: float,
               delay: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the forced response (zero initial state) and the free response to a unit one."""
    # in place where the arithmetic allows (the same operations in the same order): each
    # temporary of a one-hour record is 29 MB of fresh pages
    a = np.empty(t.size)
    a[0] = 1.0
    decays = a[1:]
    np.subtract(t[1:], t[:-1], out=decays)
    decays /= -tau
    np.exp(decays, out=decays)
    b = np.empty(t.size)
    b[0] = 0.0
    inputs = b[1:]
    np.subtract(1.0, decays, out=inputs)
    inputs *= k
    inputs *= u[1:]
    # prefix compositions of x[i] = a[i] x[i-1] + b[i]: x[i] = free[i] x[0] + forced[i]
    forced, free = _scan(a, b)
    if delay == 0.0:
        return forced, free
    # the delayed output is the undelayed one at t - delay: find the sample interval
    # (t[j-1], t[j]] holding each t - delay and decay from t[j-1] with u[j] held;
    # before the record (j = 0) the output is the initial state
    shifted = t - delay
    lag = _constant_lag(t, shifted)
    delayed_forced = np.zeros(t.size)
    delayed_free = np.ones(t.size)
    if lag is None:
        j = np.searchsorted(t, shifted, side='left')
        after = np.flatnonzero(j)
        held_at = j[after]
        previous = held_at - 1
        decay = np.exp(-(shifted[after] - t[previous]) / tau)
        delayed_forced[after] = decay * forced[previous] + (1.0 - decay) * k * u[held_at]
        delayed_free[after] = decay * free[previous]
        return delayed_forced, delayed_free
    # j = i - lag: slices, so the results are written where they belong, in place;
    # -(x) / tau is x / -tau exactly
    size = t.size
    previous, held_at = slice(0, size - lag - 1), slice(1, size - lag)
    decay = shifted[lag + 1:]
    decay -= t[previous]
    decay /= -tau
    np.exp(decay, out=decay)
    after = delayed_forced[lag + 1:]
    np.multiply(decay, forced[previous], out=after)
    inputs = np.subtract(1.0, decay)
    inputs *= k
    inputs *= u[held_at]
    after += inputs
    np.multiply(decay, free[previous], out=delayed_free[lag + 1:])
    return delayed_forced, delayed_free


def _constant_lag(t: np.ndarray, shifted: np.ndarray) -> int | None:
    """Return L when ``numpy.searchsorted(t, shifted, side='left')`` is max(i - L, 0).

    That is so for (nearly) even sampling and ``shifted = t - delay``: each shifted[i]
    lies in (t[i-L-1], t[i-L]] (or at most t[0] for the first L + 1 samples), checked with
    slices of t. None when any does not.
    """
    size = t.size
    lag = size - 1 - int(np.searchsorted(t, shifted[-1], side='left'))
    later = shifted[lag + 1:]
    if (bool((shifted[:lag + 1] <= t[0]).all()) and bool((t[:size - lag - 1] < later).all())
            and bool((later <= t[1:size - lag]).all())):
        return lag
    return None


def simulate_first_order(*, t: np.ndarray, u: np.ndarray, k: float, tau: float,
                         delay: float = 0.0, initial: float = 0.0) -> np.ndarray:
    """Simulate k e^{-delay s} / (tau s + 1) exactly on a held input.

    Parameters
    ----------
    t : array_like
        Sample instants [s], strictly increasing (need not be uniform).
    u : array_like
        Input [V]; u[k] is held over (t[k-1], t[k]] (u[0] acted before the record).
    k : float
        DC gain [rad/s per V].
    tau : float
        Time constant [s], > 0.
    delay : float
        Dead time [s], >= 0. Before t[0] + delay the output stays at ``initial``.
    initial : float
        Model output (state) at t[0] [rad/s].

    Returns
    -------
    numpy.ndarray
        The output at every sample instant [rad/s].

    Examples
    --------
    >>> t = np.arange(0.0, 0.05, 1e-3)
    >>> y = simulate_first_order(t=t, u=np.ones_like(t), k=168.29, tau=0.01017)
    >>> round(float(y[-1]), 2)  # 49 ms = 4.8 tau after the step
    166.93
    """
    t, u, _ = check_recording(t=t, u=u)
    _check_parameters(k=k, tau=tau, delay=delay)
    forced, free = _responses(t, u, k=k, tau=tau, delay=delay)
    return forced + free * initial


def nrmse_fit(*, y: np.ndarray, y_hat: np.ndarray) -> float:
    """Return MATLAB ``compare``'s fit 100 (1 - ||y - y_hat|| / ||y - mean(y)||) [%].

    Raises
    ------
    IdentificationError
        The arrays differ in length or y is constant (the fit is undefined).
    """
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.shape != y_hat.shape:
        raise IdentificationError(f'y and y_hat differ in shape: {y.shape}, {y_hat.shape}')
    spread = np.linalg.norm(y - y.mean())
    if spread == 0.0:
        raise IdentificationError('the measured y is constant, so the NRMSE fit is undefined')
    return float(100.0 * (1.0 - np.linalg.norm(y - y_hat) / spread))


def validate_model(*, model: FirstOrderModel, t: np.ndarray, u: np.ndarray, y: np.ndarray,
                   start: float | None = None, end: float | None = None,
                   experiment: str = '', input_before: float | None = None
                   ) -> ValidationResult:
    """Simulate ``model`` on a measured input and compare it with the measured output.

    The model state at the first sample is estimated by least squares (it enters the
    prediction linearly), like ``compare``'s estimated initial condition, so noise on the
    first sample does not bias the fit.

    Parameters
    ----------
    model : FirstOrderModel
        The identified model (k, tau and delay are used).
    t, u, y : array_like
        The held-out recording: sample instants [s], input [V], speed [rad/s].
    start, end : float, optional
        Compare only samples with start <= t <= end [s] (default: all).
    experiment : str
        Label of the held-out experiment, kept in the result.
    input_before : float, optional
        Input held before the window's first sample [V] (a record that starts at the
        instant the input changed): the model starts from rest a sample interval
        earlier. Without it u at the first sample is taken to have been held before.

    Raises
    ------
    IdentificationError
        The recording is invalid, the window holds fewer than 10 samples, or y is constant
        in it.
    """
    t, u, y = check_recording(t=t, u=u, y=y)
    first = int(np.searchsorted(t, -np.inf if start is None else start, side='left'))
    stop = int(np.searchsorted(t, np.inf if end is None else end, side='right'))
    if first > 0 or stop < t.size:  # the whole record is checked already
        t, u, y = check_recording(t=t[first:stop], u=u[first:stop], y=y[first:stop])
    if input_before is None:
        forced, free = _responses(t, u, k=model.k, tau=model.tau, delay=model.delay)
    else:
        forced, free = (response[1:] for response in _responses(
            np.concatenate(([t[0] - (t[1] - t[0])], t)), np.concatenate(([input_before], u)),
            k=model.k, tau=model.tau, delay=model.delay))
    initial = float(np.dot(free, y - forced) / np.dot(free, free))
    y_hat = free
    y_hat *= initial
    y_hat += forced
    return ValidationResult(
        model=model, experiment=experiment, t=t, u=u, y=y, y_hat=y_hat, initial=initial,
        fit_percent=nrmse_fit(y=y, y_hat=y_hat),
        rmse=float(np.sqrt(np.mean((y - y_hat) ** 2))))


def _check_parameters(*, k: float, tau: float, delay: float) -> None:
    """Raise IdentificationError unless k, tau and delay make a valid model."""
    if not (np.isfinite(k) and np.isfinite(tau) and np.isfinite(delay)):
        raise IdentificationError(f'k, tau and delay must be finite, got {k}, {tau}, {delay}')
    if tau <= 0.0 or delay < 0.0:
        raise IdentificationError(f'need tau > 0 s and delay >= 0 s, got {tau}, {delay}')
