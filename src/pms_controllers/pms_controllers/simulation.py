"""Closed-loop simulation and step metrics of the PMS loops, for designs and rig data.

The linear loop of :class:`~pms_controllers.pid.Pid`'s law around a first-order model
(:func:`closed_loop`, python-control), its step metrics (:func:`step_metrics`) and those of
a measured (noisy) step response (:func:`measured_step_metrics`, used on rig data too), a
linear simulation for any setpoint (:func:`simulate_linear`) and the discrete controller
against a plant step function (:func:`simulate_discrete`, :class:`FirstOrderPlant`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import control
import numpy as np
from numpy.typing import ArrayLike

from pms_controllers.errors import DesignError
from pms_controllers.pid import Pid, PidGains
from pms_sim.first_order import FirstOrderModel

__all__ = ['LOOPS', 'StepMetrics', 'LoopResponse', 'FirstOrderPlant', 'check_delay',
           'closed_loop', 'time_grid', 'step_metrics', 'measured_step_metrics',
           'simulate_linear', 'simulate_discrete']

#: The two loops: 'velocity' (y = tachometer speed [rad/s]) and 'position' (y = encoder
#: angle [rad], derivative from the tachometer speed).
LOOPS = ('velocity', 'position')
#: Points of the time grids for step metrics (rise-time resolution horizon / 20000).
_GRID_POINTS = 20001


@dataclasses.dataclass(frozen=True)
class StepMetrics:
    """Step-response metrics from ``control.step_info`` (2 % settling, 10-90 % rise).

    Parameters
    ----------
    rise_time, settling_time, peak_time : float
        [s]; nan when not reached.
    overshoot, undershoot : float
        [% of the final value].
    peak, steady_state : float
        [unit of the output per unit of the step].
    peak_voltage : float
        Largest |u| per unit step [V per unit], nan when not known.
    """

    rise_time: float
    settling_time: float
    overshoot: float
    undershoot: float
    peak: float
    peak_time: float
    steady_state: float
    peak_voltage: float = math.nan

    def as_dict(self) -> dict[str, float]:
        """Return the metrics as plain floats."""
        return {key: float(value) for key, value in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class LoopResponse:
    """A simulated loop response on a time grid.

    Parameters
    ----------
    t : numpy.ndarray
        Time [s].
    setpoint, output : numpy.ndarray
        r and y [rad/s for the velocity loop, rad for the position loop].
    voltage : numpy.ndarray
        Plant input u [V] (held over [t[k], t[k+1]) in a discrete simulation).
    """

    t: np.ndarray
    setpoint: np.ndarray
    output: np.ndarray
    voltage: np.ndarray


class FirstOrderPlant:
    """Exact zero-order-hold simulation of G(s) = k / (tau s + 1) with the angle.

    A plant step function for :func:`simulate_discrete`: ``plant(voltage, dt)`` holds the
    voltage for dt and returns (angle [rad], speed [rad/s]) at the end. The model's dead
    time is not simulated (pass the pms_sim simulator for rig effects).

    Parameters
    ----------
    model : FirstOrderModel
        k [rad/s per V], tau [s].
    position, velocity : float
        Initial angle [rad] and speed [rad/s].
    """

    def __init__(self, model: FirstOrderModel, *, position: float = 0.0,
                 velocity: float = 0.0) -> None:
        self._system = control.ss([[0.0, 1.0], [0.0, -1.0 / model.tau]],
                                  [[0.0], [model.k / model.tau]], np.eye(2), np.zeros((2, 1)))
        self._discrete: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._x = np.array([position, velocity], dtype=float)

    def __call__(self, voltage: float, dt: float) -> tuple[float, float]:
        """Hold ``voltage`` [V] for ``dt`` [s]; return (angle [rad], speed [rad/s])."""
        if dt not in self._discrete:
            sampled = control.c2d(self._system, dt, method='zoh')
            self._discrete[dt] = (np.asarray(sampled.A), np.asarray(sampled.B)[:, 0])
        a, b = self._discrete[dt]
        self._x = a @ self._x + b * voltage
        return float(self._x[0]), float(self._x[1])


def check_delay(value: float, name: str = 'loop_delay') -> None:
    """Raise DesignError unless ``value`` (a dead time [s]) is finite and >= 0."""
    if not (math.isfinite(value) and value >= 0.0):
        raise DesignError(f'{name} must be finite and >= 0 [s], got {value!r}')


def closed_loop(*, model: FirstOrderModel, gains: PidGains, loop: str = 'velocity',
                dead_time: float = 0.0):
    """Return the linear closed loop (no clamp) from r to [y, u] as a StateSpace.

    The controller is :class:`~pms_controllers.pid.Pid`'s law in continuous time:
    u = ff r + p (b r - y) + (i / s) (r - y) + d D. In the velocity loop D is the
    derivative of c r - w through 1 / (Tf s + 1) (d > 0 needs Tf > 0 to be proper); in
    the position loop D = c s r / (Tf s + 1) - w / (Tf s + 1) with the tachometer speed w.

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    gains : PidGains
        Controller gains (validated here).
    loop : {'velocity', 'position'}
        Which measurement is fed back.
    dead_time : float
        Dead time before the plant [s], as a third-order Pade approximant (for simulating a
        rig's loop; the designs' own step responses are of the delay-free loop).

    Returns
    -------
    control.StateSpace
        Input 'r', outputs 'y' [rad/s or rad] and 'u' [V].
    """
    gains.validate()
    if loop not in LOOPS:
        raise DesignError(f"loop must be 'velocity' or 'position', got {loop!r}")
    filter_tc = gains.derivative_filter_time_constant
    if gains.d > 0.0 and filter_tc == 0.0 and (
            loop == 'velocity' or gains.derivative_setpoint_weight > 0.0):
        raise DesignError('a linear model of this D term needs '
                          'derivative_filter_time_constant > 0 (a pure derivative)')
    check_delay(dead_time, 'dead_time')
    y = 'w' if loop == 'velocity' else 'theta'
    plant = model.transfer_function()
    if dead_time > 0.0:
        plant = plant * control.tf(*control.pade(dead_time, 3))
    blocks = [control.tf(plant, inputs='u', outputs='w', name='plant'),
              control.ss([], [], [], [[gains.p * gains.setpoint_weight
                                       + gains.feedforward_gain, -gains.p]],
                         inputs=['r', y], outputs='up', name='proportional')]
    terms = ['up']
    if loop == 'position':
        blocks.append(control.tf([1.0], [1.0, 0.0], inputs='w', outputs='theta',
                                 name='encoder'))
    if gains.i > 0.0:
        blocks += [control.summing_junction(inputs=['r', '-' + y], output='e', name='error'),
                   control.tf([gains.i], [1.0, 0.0], inputs='e', outputs='ui',
                              name='integral')]
        terms.append('ui')
    if gains.d > 0.0:
        measured = [1.0, 0.0] if loop == 'velocity' else [1.0]
        blocks.append(control.tf([-gains.d * value for value in measured],
                                 [filter_tc, 1.0], inputs='w', outputs='ud', name='rate'))
        terms.append('ud')
        if gains.derivative_setpoint_weight > 0.0:
            blocks.append(control.tf([gains.d * gains.derivative_setpoint_weight, 0.0],
                                     [filter_tc, 1.0], inputs='r', outputs='udr',
                                     name='setpoint_rate'))
            terms.append('udr')
    blocks.append(control.summing_junction(inputs=terms, output='u', name='sum'))
    return control.interconnect(blocks, inplist=['r'], inputs=['r'], outlist=[y, 'u'],
                                outputs=['y', 'u'])


def time_grid(system, *, periods: float = 12.0) -> np.ndarray:
    """Return a grid over ``periods`` of the slowest stable pole of ``system`` [s].

    Raises DesignError when ``system`` is not stable.
    """
    poles = np.asarray(system.poles())
    decay = -poles.real[poles.real < 0.0]
    if decay.size == 0 or np.any(poles.real >= 0.0):
        raise DesignError(f'the loop is not stable: poles {np.round(poles, 3)}')
    return np.linspace(0.0, periods / decay.min(), _GRID_POINTS)


def step_metrics(*, system, t: Optional[ArrayLike] = None) -> StepMetrics:
    """Return the unit-step metrics of a stable SISO system or of a closed loop r -> [y, u].

    Parameters
    ----------
    system : control.LTI
        One output, or the two outputs [y, u] of :func:`closed_loop` (u gives
        ``peak_voltage``).
    t : array_like, optional
        Evenly spaced time grid [s]; default 12 time constants of the slowest pole.
    """
    grid = time_grid(system) if t is None else np.asarray(t, dtype=float)
    outputs = control.step_response(system, timepts=grid, squeeze=False).outputs
    info = control.step_info(outputs[0, 0], timepts=grid,
                             final_output=control.dcgain(system[0, 0]),
                             SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    peak_voltage = float(np.max(np.abs(outputs[1, 0]))) if system.noutputs > 1 else math.nan
    return StepMetrics(
        rise_time=info['RiseTime'], settling_time=info['SettlingTime'],
        overshoot=info['Overshoot'], undershoot=info['Undershoot'], peak=info['Peak'],
        peak_time=info['PeakTime'], steady_state=info['SteadyStateValue'],
        peak_voltage=peak_voltage)


def measured_step_metrics(t: ArrayLike, y: ArrayLike, *, initial: float = 0.0,
                          window: float = 0.0, final_window: float = 0.1,
                          target: Optional[float] = None) -> dict[str, float]:
    """Return step metrics (python-control ``step_info``) of a measured (noisy) step response.

    Noise handling: the final value is the mean of the raw samples over the last
    ``final_window`` [s], and the 2 % settling band, the rise levels and the overshoot are
    taken against it, or against ``target`` (a closed loop's setpoint step) when given;
    before ``step_info`` the samples are smoothed by a centred moving average of
    ``window`` [s] (one tachometer ripple period removes the ripple and divides the white
    noise by the square root of the window length; 0 = no smoothing).

    Parameters
    ----------
    t : array_like
        Sample times [s]; the step is at ``t[0]``, samples evenly spaced.
    y : array_like
        Measured output [unit of the loop].
    initial : float
        Output before the step [unit of the loop].
    window : float
        Moving-average length [s] (rounded to an odd number of samples).
    final_window : float
        Span at the end of the record that defines the final value [s].
    target : float, optional
        The step's target relative to ``initial`` (the setpoint step) [unit of the loop].

    Returns
    -------
    dict
        ``step_info``'s keys: RiseTime (10-90 %), SettlingTime (2 %) [s], Overshoot,
        Undershoot [%], Peak, PeakTime, SteadyStateValue (relative to ``initial``) ...
    """
    t = np.asarray(t, dtype=float) - t[0]
    y = np.asarray(y, dtype=float) - initial
    dt = float(np.median(np.diff(t)))  # realtime stamps jitter
    final = float(np.mean(y[t >= t[-1] - final_window]))
    half = int(round(window / dt)) // 2
    if half > 0:
        y = np.convolve(y, np.ones(2 * half + 1) / (2 * half + 1), mode='valid')
        t = t[half:len(t) - half]
    return control.step_info(y, timepts=t, yfinal=final if target is None else target,
                             SettlingTimeThreshold=0.02,
                             RiseTimeLimits=(0.1, 0.9))


def simulate_linear(*, model: FirstOrderModel, gains: PidGains, loop: str,
                    t: ArrayLike, setpoint: ArrayLike, dead_time: float = 0.0) -> LoopResponse:
    """Simulate the linear closed loop (no clamp) for any setpoint signal.

    For comparing simulation with a rig run: pass the run's evenly spaced sample times
    and setpoint (step, sinusoid, ...).

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    gains : PidGains
        Controller gains.
    loop : {'velocity', 'position'}
        The loop.
    t : array_like
        Evenly spaced times [s].
    setpoint : array_like
        r at those times [rad/s or rad].
    dead_time : float
        Dead time of the loop [s] (see :func:`closed_loop`).
    """
    times = np.asarray(t, dtype=float)
    reference = np.broadcast_to(np.asarray(setpoint, dtype=float), times.shape)
    system = closed_loop(model=model, gains=gains, loop=loop, dead_time=dead_time)
    response = control.forced_response(system, timepts=times, inputs=reference)
    outputs = np.asarray(response.outputs)  # plain: a NamedSignal breaks in a pickle
    return LoopResponse(t=times, setpoint=np.array(reference), output=outputs[0],
                        voltage=outputs[1])


def simulate_discrete(*, gains: PidGains, plant: Callable[[float, float], tuple[float, float]],
                      setpoint: ArrayLike, sample_time: float, loop: str = 'velocity',
                      initial: tuple[float, float] = (0.0, 0.0)) -> LoopResponse:
    """Run :class:`~pms_controllers.pid.Pid` (clamp, anti-windup) against a plant step function.

    Each sample: measure, ``u = pid.step(...)``, then ``plant(u, sample_time)`` holds u
    over the interval (no computation delay).

    Parameters
    ----------
    gains : PidGains
        Controller gains and limits.
    plant : callable
        ``plant(voltage [V], dt [s]) -> (angle [rad], speed [rad/s])`` at the end of dt,
        e.g. :class:`FirstOrderPlant`.
    setpoint : array_like
        r for each sample [rad/s or rad]; its length sets the number of samples.
    sample_time : float
        Controller period [s].
    loop : {'velocity', 'position'}
        'velocity' feeds back the speed; 'position' the angle, with the speed as
        ``measurement_rate`` (the handout's tachometer feedback).
    initial : tuple of float
        (angle [rad], speed [rad/s]) at t = 0.
    """
    if loop not in LOOPS:
        raise DesignError(f"loop must be 'velocity' or 'position', got {loop!r}")
    if not sample_time > 0.0:
        raise DesignError(f'sample_time must be > 0 [s], got {sample_time!r}')
    reference = np.asarray(setpoint, dtype=float).ravel()
    pid = Pid(gains)
    output = np.empty_like(reference)
    voltage = np.empty_like(reference)
    position, velocity = initial
    for k, r in enumerate(reference):
        if loop == 'velocity':
            output[k] = velocity
            voltage[k] = pid.step(r, velocity, sample_time)
        else:
            output[k] = position
            voltage[k] = pid.step(r, position, sample_time, measurement_rate=velocity)
        position, velocity = plant(voltage[k], sample_time)
    return LoopResponse(t=np.arange(reference.size) * sample_time, setpoint=reference,
                        output=output, voltage=voltage)
