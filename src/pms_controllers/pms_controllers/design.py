"""Velocity and position controller design for the PMS servo (handout Q10-Q18).

Everything starts from the first-order model G(s) = k / (tau s + 1) [rad/s per V]
(:class:`pms_sim.first_order.FirstOrderModel`), as in the handout; a model dead time is not
part of the designs or of their step metrics (a Pade approximation would add
right-half-plane zeros, and an undershoot a real delay does not have); it is checked
against each loop's delay margin (``phase_margin_after_delay``). Every computation uses
python-control.

- Velocity P (Q11): closed-loop pole -(1 + Kp k) / tau versus Kp (root locus), steady-state
  error 1 / (1 + Kp k), and the handout's Kp = 0.01 and 100 V/rpm simulated in discrete
  time with the +-2.5 V clamp.
- Velocity PI (Q12): closed-loop double pole at s = -wn, wn = speed_ratio / tau; the PI zero
  at -i/p makes the setpoint response overshoot, setpoint weighting b = (i/p) / wn
  cancels one pole with it (first-order setpoint response); verified with step_info.
- Position (Q15-Q17): H(s) = G(s) / s [rad per V]; the Kp where the root locus crosses the
  damping of the wanted overshoot; then the tachometer gain Kd (u = Kp (r - theta) - Kd w)
  that reaches a smaller overshoot at the same rise time.

:func:`design_controllers` runs all three, :func:`write_design` writes the ROS parameter
files, figures, the metrics table and a YAML file of every number.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
import textwrap
from typing import Any, Callable, Optional, Sequence

import control
import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq
import yaml

from pms_controllers.errors import DesignError
from pms_controllers.pid import Pid, PidGains
from pms_sim.first_order import FirstOrderModel, RPM_PER_RAD_PER_S

__all__ = [
    'LOOPS', 'PARAMETER_NAMES', 'StepMetrics', 'LoopResponse', 'FirstOrderPlant', 'PCase',
    'VelocityPDesign', 'VelocityPiDesign', 'PositionDesign', 'Design', 'overshoot_damping',
    'closed_loop', 'step_metrics', 'measured_step_metrics', 'simulate_linear',
    'simulate_discrete', 'design_velocity_p', 'design_velocity_pi', 'design_position',
    'design_controllers', 'parameter_file', 'parameter_text', 'metrics_table', 'write_figures',
    'write_design',
]

#: The two loops: 'velocity' (y = tachometer speed [rad/s]) and 'position' (y = encoder
#: angle [rad], derivative from the tachometer speed).
LOOPS = ('velocity', 'position')

#: The parameters written to the ROS parameter files (all doubles except the strategy).
PARAMETER_NAMES = ('p', 'i', 'd', 'setpoint_weight', 'u_clamp_min', 'u_clamp_max',
                   'antiwindup_strategy', 'tracking_time_constant')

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


def overshoot_damping(overshoot: float) -> float:
    """Return the damping ratio of a second-order system with ``overshoot`` [%] (0 -> 1)."""
    if not 0.0 <= overshoot < 100.0:
        raise DesignError(f'overshoot must be in [0, 100) %, got {overshoot!r}')
    if overshoot == 0.0:
        return 1.0
    log = math.log(overshoot / 100.0)
    return -log / math.sqrt(math.pi ** 2 + log ** 2)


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
    _check_delay(dead_time, 'dead_time')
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


def _time_grid(system, *, periods: float = 12.0) -> np.ndarray:
    """Return a grid over ``periods`` of the slowest stable pole of ``system``."""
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
    grid = _time_grid(system) if t is None else np.asarray(t, dtype=float)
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
                          window: float = 0.0, final_window: float = 0.1) -> dict[str, float]:
    """Return step metrics (python-control ``step_info``) of a measured (noisy) step response.

    Noise handling: the final value is the mean of the raw samples over the last
    ``final_window`` [s], and the 2 % settling band and the overshoot are taken against
    it; before ``step_info`` the samples are smoothed by a centred moving average of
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
    return control.step_info(y, timepts=t, yfinal=final, SettlingTimeThreshold=0.02,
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
    return LoopResponse(t=times, setpoint=np.array(reference), output=response.outputs[0],
                        voltage=response.outputs[1])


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


def _margins(loop_gain, delay: float) -> dict[str, float]:
    """Return the stability margins of a loop gain, and what the dead time leaves.

    Keys: phase_margin [deg], crossover_frequency [rad/s], delay_margin [s] and
    phase_margin_after_delay [deg] (the phase margin minus crossover * ``delay`` [s]).
    """
    _, phase_margin, _, _, crossover, _ = control.stability_margins(loop_gain)
    margin = math.radians(phase_margin) / crossover if crossover > 0 else math.inf
    return {'phase_margin': float(phase_margin), 'crossover_frequency': float(crossover),
            'delay_margin': float(margin),
            'phase_margin_after_delay': float(phase_margin - math.degrees(crossover * delay))}


@dataclasses.dataclass(frozen=True)
class PCase:
    """One velocity P gain simulated with the clamp.

    Parameters
    ----------
    kp_rpm : float
        Gain in the handout's unit [V per rpm].
    kp : float
        The same gain [V per rad/s].
    steady_state_error : float
        Linear 1 / (1 + Kp k) [fraction of the setpoint].
    linear : StepMetrics
        Metrics of the linear continuous closed loop (clamp ignored); all nan when that
        loop is unstable (possible with a model dead time).
    discrete_pole : float
        Closed-loop pole of the sampled loop (zero-order hold, no computation delay)
        [z-plane]; negative means sign-alternating ringing, |z| > 1 unstable (the clamp
        then bounds it into a limit cycle).
    final_error : float
        Mean error over the last 20 % of the clamped simulation [fraction of setpoint].
    saturated_fraction : float
        Fraction of samples with the clamp active.
    response : LoopResponse
        The clamped discrete simulation.
    """

    kp_rpm: float
    kp: float
    steady_state_error: float
    linear: StepMetrics
    discrete_pole: float
    final_error: float
    saturated_fraction: float
    response: LoopResponse


@dataclasses.dataclass(frozen=True)
class VelocityPDesign:
    """Velocity P control (Q11): root-locus data and the handout's two gains.

    Parameters
    ----------
    gains : numpy.ndarray
        Kp grid [V per rad/s].
    poles : numpy.ndarray
        Closed-loop pole for each gain [rad/s] (real: the first-order locus).
    steady_state_error : numpy.ndarray
        1 / (1 + Kp k) for each gain.
    cases : tuple of PCase
        The handout's gains, simulated with the clamp.
    setpoint : float
        Step used in the simulation [rad/s].
    sample_time : float
        Simulation period [s].
    stability_limit : float
        Largest Kp [V per rad/s] for which the sampled loop (zero-order hold, no
        computation delay) is stable.
    u_clamp : tuple of float
        The clamp [V].
    """

    gains: np.ndarray
    poles: np.ndarray
    steady_state_error: np.ndarray
    cases: tuple[PCase, ...]
    setpoint: float
    sample_time: float
    stability_limit: float
    u_clamp: tuple[float, float]


@dataclasses.dataclass(frozen=True)
class VelocityPiDesign:
    """Velocity PI control (Q12) and the undershoot/setpoint-weighting answer.

    Parameters
    ----------
    gains : PidGains
        The design, with the recommended setpoint weight.
    natural_frequency : float
        wn of the closed-loop double pole [rad/s].
    zero : float
        |PI zero| i / p [rad/s].
    poles : numpy.ndarray
        Closed-loop poles [rad/s].
    metrics : dict of str to StepMetrics
        Linear unit-step metrics for b = 1, the chosen b and b = 0 (keys 'b=...').
    responses : dict of str to LoopResponse
        The corresponding unit-step responses.
    max_overshoot, max_settling_time : float
        The specification [%], [s].
    meets_spec : bool
        The chosen design meets both.
    margins : dict of str to float
        Phase margin [deg], crossover [rad/s], delay margin [s] of the loop, and the phase
        margin left after ``dead_time`` [deg].
    speed_ratio : float
        wn tau of the design: the requested one, or less where the dead time leaves less
        than ``min_phase_margin`` at it.
    requested_speed_ratio : float
        The speed ratio asked for.
    dead_time : float
        The loop's dead time the design allowed for: the model's delay plus the loop's
        sample-and-hold and computation delay [s].
    min_phase_margin : float
        Phase margin the dead time must leave [deg].
    linear_step_limit : float
        Largest setpoint step from rest that stays within the clamp [rad/s].
    undershoot : str
        What causes undershoot, if any, and how setpoint weighting or a prefilter helps.
    """

    gains: PidGains
    natural_frequency: float
    zero: float
    poles: np.ndarray
    metrics: dict[str, StepMetrics]
    responses: dict[str, LoopResponse]
    max_overshoot: float
    max_settling_time: float
    meets_spec: bool
    margins: dict[str, float]
    speed_ratio: float
    requested_speed_ratio: float
    dead_time: float
    min_phase_margin: float
    linear_step_limit: float
    undershoot: str


@dataclasses.dataclass(frozen=True)
class PositionDesign:
    """Position control (Q15-Q17): P for a given overshoot, then tachometer feedback.

    Parameters
    ----------
    model : FirstOrderModel
        The model of the root loci and gains: the plant, with the loop's dead time added to
        its time constant (``dead_time``).
    dead_time : float
        The plant model's delay plus the loop's sample-and-hold and computation delay [s].
    overshoot : float
        Target overshoot of the P loop [%].
    damping : float
        The corresponding damping ratio.
    p_gains : PidGains
        P design, p = Kp [V per rad].
    p_metrics : StepMetrics
        Its unit-step metrics.
    tachometer_overshoot : float
        Target overshoot with tachometer feedback [%] (at the P loop's rise time).
    tachometer_damping : float
        The corresponding damping ratio.
    tachometer_gains : PidGains
        p = Kp [V per rad], d = Kd [V per rad/s].
    tachometer_metrics : StepMetrics
        Its unit-step metrics.
    locus_gains : numpy.ndarray
        Multipliers of each design's Kp for the root loci.
    p_locus, tachometer_locus : numpy.ndarray
        Closed-loop poles (rows: gains) of the P loop H(s) and of the loop with the
        tachometer feedback G / (1 + Kd G) / s [rad/s].
    p_poles, tachometer_poles : numpy.ndarray
        The designs' closed-loop poles [rad/s].
    p_margins, tachometer_margins : dict of str to float
        Phase margin [deg], crossover [rad/s], delay margin [s] of the loops on the plant
        model, and the phase margin left after ``dead_time`` [deg].
    time_step : float
        Resolution of the metrics' time grid [s] (rise times are compared within it).
    responses : dict of str to LoopResponse
        Unit-step responses 'P' and 'P + tachometer'.
    """

    model: FirstOrderModel
    dead_time: float
    overshoot: float
    damping: float
    p_gains: PidGains
    p_metrics: StepMetrics
    tachometer_overshoot: float
    tachometer_damping: float
    tachometer_gains: PidGains
    tachometer_metrics: StepMetrics
    locus_gains: np.ndarray
    p_locus: np.ndarray
    tachometer_locus: np.ndarray
    p_poles: np.ndarray
    tachometer_poles: np.ndarray
    p_margins: dict[str, float]
    tachometer_margins: dict[str, float]
    time_step: float
    responses: dict[str, LoopResponse]


@dataclasses.dataclass(frozen=True)
class Design:
    """All designs for one model; :meth:`to_dict` gives every number.

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    open_loop : StepMetrics
        Unit-step metrics of G(s) (steady state = k) (Q10).
    velocity_p : VelocityPDesign
        Q11.
    velocity_pi : VelocityPiDesign
        Q12.
    position : PositionDesign
        Q15-Q17.
    """

    model: FirstOrderModel
    open_loop: StepMetrics
    velocity_p: VelocityPDesign
    velocity_pi: VelocityPiDesign
    position: PositionDesign

    def to_dict(self) -> dict[str, Any]:
        """Return every design number as plain Python values (SI units, lab units noted)."""
        vp, pi, pos = self.velocity_p, self.velocity_pi, self.position
        return {
            'model': {'k': self.model.k, 'k_rpm_per_volt': self.model.k_rpm_per_volt,
                      'tau': self.model.tau, 'delay': self.model.delay,
                      'method': self.model.method},
            'velocity_open_loop': self.open_loop.as_dict(),
            'velocity_p': {
                'setpoint': vp.setpoint, 'setpoint_rpm': vp.setpoint * RPM_PER_RAD_PER_S,
                'sample_time': vp.sample_time, 'u_clamp': list(vp.u_clamp),
                'stability_limit': vp.stability_limit,
                'stability_limit_rpm': vp.stability_limit / RPM_PER_RAD_PER_S,
                'cases': [{'kp_rpm': case.kp_rpm, 'kp': case.kp,
                           'closed_loop_pole': -(1.0 + case.kp * self.model.k) / self.model.tau,
                           'steady_state_error': case.steady_state_error,
                           'discrete_pole': case.discrete_pole,
                           'final_error': case.final_error,
                           'saturated_fraction': case.saturated_fraction,
                           'linear': case.linear.as_dict()} for case in vp.cases]},
            'velocity_pi': {
                **parameter_file(gains=pi.gains)['/**']['ros__parameters'],
                'natural_frequency': pi.natural_frequency, 'zero': pi.zero,
                'poles': _complex_list(pi.poles),
                'max_overshoot': pi.max_overshoot, 'max_settling_time': pi.max_settling_time,
                'meets_spec': pi.meets_spec, **pi.margins, 'speed_ratio': pi.speed_ratio,
                'requested_speed_ratio': pi.requested_speed_ratio, 'dead_time': pi.dead_time,
                'min_phase_margin': pi.min_phase_margin,
                'linear_step_limit': pi.linear_step_limit,
                'linear_step_limit_rpm': pi.linear_step_limit * RPM_PER_RAD_PER_S,
                'metrics': {key: value.as_dict() for key, value in pi.metrics.items()},
                'undershoot': pi.undershoot},
            'position_p': {
                'design_tau': pos.model.tau, 'dead_time': pos.dead_time,
                'overshoot_target': pos.overshoot, 'damping': pos.damping,
                'p': pos.p_gains.p, 'poles': _complex_list(pos.p_poles), **pos.p_margins,
                'metrics': pos.p_metrics.as_dict()},
            'position_tachometer': {
                'overshoot_target': pos.tachometer_overshoot,
                'damping': pos.tachometer_damping, 'p': pos.tachometer_gains.p,
                'd': pos.tachometer_gains.d, 'poles': _complex_list(pos.tachometer_poles),
                **pos.tachometer_margins, 'metrics': pos.tachometer_metrics.as_dict(),
                'time_step': pos.time_step},
        }


def _complex_list(values: np.ndarray) -> list[list[float]]:
    return [[float(value.real), float(value.imag)] for value in np.asarray(values, complex)]


def _check_delay(value: float, name: str = 'loop_delay') -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise DesignError(f'{name} must be finite and >= 0 [s], got {value!r}')


def _check_model(model: FirstOrderModel) -> None:
    if model.k <= 0.0:
        raise DesignError(f'the design assumes k > 0 [rad/s per V], got {model.k!r}: '
                          'swap the motor or tachometer leads, or negate the model')


def design_velocity_p(*, model: FirstOrderModel, kp_rpm: Sequence[float] = (0.01, 100.0),
                      setpoint: float = 1000.0 / RPM_PER_RAD_PER_S, sample_time: float = 1e-3,
                      duration: float = 0.1,
                      u_clamp: tuple[float, float] = (-2.5, 2.5)) -> VelocityPDesign:
    """Velocity P control: root locus, steady-state error, and gains simulated with the clamp.

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    kp_rpm : sequence of float
        Gains to simulate [V per rpm] (handout: 0.01 and 100); Kp_SI = Kp_rpm * 60 / (2 pi).
    setpoint : float
        Speed step [rad/s] (default 1000 rpm).
    sample_time : float
        Simulation period [s] (default 1 kHz).
    duration : float
        Simulated time [s].
    u_clamp : tuple of float
        The clamp [V].
    """
    _check_model(model)
    for name, value in (('sample_time', sample_time), ('duration', duration)):
        if not value > 0.0:
            raise DesignError(f'{name} must be > 0 [s], got {value!r}')
    if not (math.isfinite(setpoint) and setpoint != 0.0):
        raise DesignError(f'setpoint must be finite and non-zero [rad/s], got {setpoint!r}')
    plant = model.transfer_function()
    grid = np.unique(np.concatenate([np.logspace(-5, 3, 321),
                                     np.asarray(kp_rpm, float) * RPM_PER_RAD_PER_S]))
    locus = control.root_locus_map(plant, gains=grid)
    poles = np.asarray(locus.loci)
    dominant = poles[np.arange(len(grid)), np.argmax(poles.real, axis=1)].real
    sampled = control.c2d(plant, sample_time, method='zoh')

    def sampled_poles(gain: float) -> np.ndarray:
        return np.asarray(control.root_locus_map(sampled, gains=[gain]).loci)[0]

    def radius(gain: float) -> float:
        return float(np.max(np.abs(sampled_poles(gain)))) - 1.0

    high = 1.0 / abs(control.dcgain(sampled))
    while radius(high) < 0.0:
        high *= 2.0
    limit = brentq(radius, 0.0, high, xtol=1e-12)
    samples = int(round(duration / sample_time))
    cases = []
    for gain_rpm in kp_rpm:
        gain = gain_rpm * RPM_PER_RAD_PER_S
        gains = PidGains(p=gain, u_clamp_min=u_clamp[0], u_clamp_max=u_clamp[1],
                         antiwindup_strategy='none')
        response = simulate_discrete(gains=gains, plant=FirstOrderPlant(model),
                                     setpoint=np.full(samples, setpoint),
                                     sample_time=sample_time)
        tail = response.output[int(0.8 * samples):]
        discrete = sampled_poles(gain)
        system = closed_loop(model=model, gains=gains)
        stable = bool(np.all(np.asarray(system.poles()).real < 0.0))
        cases.append(PCase(
            kp_rpm=float(gain_rpm), kp=float(gain),
            steady_state_error=float(1.0 / (1.0 + gain * model.k)),
            linear=step_metrics(system=system) if stable else StepMetrics(*[math.nan] * 7),
            discrete_pole=float(discrete[np.argmax(np.abs(discrete))].real),
            final_error=float(np.mean(setpoint - tail) / setpoint),
            saturated_fraction=float(np.mean((response.voltage <= u_clamp[0])
                                             | (response.voltage >= u_clamp[1]))),
            response=response))
    return VelocityPDesign(
        gains=grid, poles=dominant, steady_state_error=1.0 / (1.0 + grid * model.k),
        cases=tuple(cases), setpoint=float(setpoint), sample_time=float(sample_time),
        stability_limit=float(limit), u_clamp=(float(u_clamp[0]), float(u_clamp[1])))


def design_velocity_pi(*, model: FirstOrderModel, speed_ratio: float = 2.0,
                       max_overshoot: float = 3.0, max_settling_time: float = 0.5,
                       u_clamp: tuple[float, float] = (-2.5, 2.5), loop_delay: float = 0.0,
                       min_phase_margin: float = 65.0) -> VelocityPiDesign:
    """Velocity PI by pole placement of a critically damped closed loop.

    With C = p + i / s the closed loop is k (p s + i) / (tau s^2 + (1 + k p) s + k i).
    Placing both poles at s = -wn, wn = speed_ratio / tau, gives
    p = (2 wn tau - 1) / k and i = tau wn^2 / k. The zero at -z = -i/p is slower than the
    poles when speed_ratio > 1 and makes the b = 1 response overshoot; setpoint weight
    b = z / wn moves the setpoint zero onto one pole, leaving the first-order setpoint
    response wn / (s + wn) (no overshoot, 2 % settling ln(50) / wn). b acts on the
    setpoint path only: the load-disturbance response keeps both poles.

    speed_ratio = 2 (closed loop twice as fast as the motor) keeps the control effort
    moderate; speed_ratio = 1 is the classic cancellation of the plant pole. The model
    neglects the loop's dead time (model delay + ``loop_delay``): where it would leave less
    than ``min_phase_margin`` at the crossover, the speed ratio is lowered until it leaves
    exactly that (a realtime loop at 500 Hz has some 4 ms, which takes 2 down to about 1).

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    speed_ratio : float
        wn tau, >= 0.5 (below, p would be negative).
    max_overshoot : float
        Specification [%].
    max_settling_time : float
        Specification, 2 % settling [s].
    u_clamp : tuple of float
        The clamp [V] written with the gains.
    loop_delay : float
        Dead time of the loop beyond the model's delay: sample-and-hold (half a period) and
        computation delay [s].
    min_phase_margin : float
        Phase margin the dead time must leave [deg].
    """
    _check_model(model)
    if not speed_ratio >= 0.5:
        raise DesignError(f'speed_ratio must be >= 0.5 (p >= 0), got {speed_ratio!r}')
    _check_delay(loop_delay)
    if not 0.0 < min_phase_margin < 90.0:
        raise DesignError(f'min_phase_margin must be in (0, 90) deg, got {min_phase_margin!r}')
    dead_time = model.delay + loop_delay
    plant = model.transfer_function()

    def pi_terms(ratio: float) -> tuple[float, float, float]:
        wn = ratio / model.tau
        return wn, (2.0 * wn * model.tau - 1.0) / model.k, model.tau * wn ** 2 / model.k

    def margins(ratio: float) -> dict[str, float]:
        _, p, i = pi_terms(ratio)
        return _margins(control.tf([p, i], [1.0, 0.0]) * plant, dead_time)

    def margin_excess(ratio: float) -> float:
        return margins(ratio)['phase_margin_after_delay'] - min_phase_margin

    ratio = speed_ratio
    if margin_excess(ratio) < 0.0:
        ratio = 0.5 if margin_excess(0.5) < 0.0 else float(
            brentq(margin_excess, 0.5, speed_ratio, xtol=1e-6))
    wn, p, i = pi_terms(ratio)
    zero = i / p if p > 0.0 else math.inf
    weight = min(1.0, zero / wn)
    base = PidGains(p=p, i=i, u_clamp_min=u_clamp[0], u_clamp_max=u_clamp[1],
                    antiwindup_strategy='back_calculation')
    metrics, responses, chosen = {}, {}, f'b={weight:.3g}'
    for b in (1.0, weight, 0.0):
        gains = dataclasses.replace(base, setpoint_weight=b)
        system = closed_loop(model=model, gains=gains)
        label = f'b={b:.3g}'
        metrics[label] = step_metrics(system=system)
        grid = np.linspace(0.0, 12.0 / wn, 2001)
        responses[label] = simulate_linear(model=model, gains=gains, loop='velocity',
                                           t=grid, setpoint=np.ones_like(grid))
    design = metrics[chosen]
    gains = dataclasses.replace(base, setpoint_weight=weight)
    poles = closed_loop(model=model, gains=gains).poles()
    meets = design.overshoot < max_overshoot and design.settling_time < max_settling_time
    return VelocityPiDesign(
        gains=gains, natural_frequency=wn, zero=zero, poles=np.asarray(poles),
        metrics=metrics, responses=responses, max_overshoot=max_overshoot,
        max_settling_time=max_settling_time, meets_spec=bool(meets), margins=margins(ratio),
        speed_ratio=ratio, requested_speed_ratio=float(speed_ratio), dead_time=dead_time,
        min_phase_margin=float(min_phase_margin),
        linear_step_limit=float(u_clamp[1] / design.peak_voltage),
        undershoot=_undershoot_text(metrics, chosen, zero, wn, weight))


def _undershoot_text(metrics: dict[str, StepMetrics], chosen: str, zero: float, wn: float,
                     weight: float) -> str:
    """Answer the handout's undershoot question from the computed metrics."""
    full, weighted, none = metrics['b=1'], metrics[chosen], metrics['b=0']
    cause = ('There is no undershoot (a start in the wrong direction; step_info '
             f'{full.undershoot:.2g} %): that needs a right-half-plane zero, and a PI loop on a '
             'first-order plant has none. ')
    if zero < wn:
        effect = (f'The PI zero at s = -i/p = {-zero:.4g} rad/s is slower than the '
                  f'closed-loop double pole at {-wn:.4g} rad/s, so with b = 1 the speed '
                  f'overshoots by {full.overshoot:.2f} %. Setpoint weighting b = {weight:.3g} '
                  f'moves the setpoint zero to -i/(b p) = {-wn:.4g} rad/s, cancelling one '
                  'pole: a first-order setpoint response with '
                  f'{weighted.overshoot:.2g} % overshoot and {weighted.settling_time:.3g} s '
                  '2 % settling. ')
    else:
        effect = (f'The PI zero at s = -i/p = {-zero:.4g} rad/s is not slower than the '
                  f'closed-loop poles (-{wn:.4g} rad/s): b = 1 already gives '
                  f'{full.overshoot:.2g} % overshoot. ')
    return (cause + effect + 'b = 0, equivalent to the prefilter F(s) = i / (p s + i), '
            f'removes the zero altogether but is slower ({none.settling_time:.3g} s). '
            'Weighting acts on the setpoint path only: load-disturbance rejection is the same. '
            'A large step that hits the 2.5 V clamp also winds up the integral (more '
            "overshoot): that is the anti-windup's job, not the weighting's.")


def _damping_gain(loop_gain, damping: float) -> float:
    """Return the root-locus gain where the dominant closed-loop poles have ``damping``."""

    def excess(gain: float) -> float:
        poles = np.asarray(control.root_locus_map(loop_gain, gains=[gain]).loci)[0]
        dominant = poles[np.argmax(poles.real)]
        return -dominant.real / abs(dominant) - damping

    low = 1e-9
    high = 1e-3
    while excess(high) > 0.0:
        high *= 2.0
        if high > 1e9:
            raise DesignError(f'no gain reaches damping {damping:.3g} on this root locus')
    return float(brentq(excess, low, high, xtol=1e-15, rtol=1e-12))


def design_position(*, model: FirstOrderModel, overshoot: float = 10.0,
                    tachometer_overshoot: float = 2.0,
                    u_clamp: tuple[float, float] = (-2.5, 2.5),
                    loop_delay: float = 0.0) -> PositionDesign:
    """Position P for an overshoot, then tachometer feedback for less at the same rise time.

    P: the closed loop k Kp / (tau s^2 + s + k Kp) of H(s) = G(s) / s; Kp is where the root
    locus crosses the damping of ``overshoot`` (for the delay-free model
    Kp = 1 / (4 zeta^2 tau k)). Tachometer: u = Kp (r - theta) - Kd w makes the loop
    k Kp / (tau s^2 + (1 + k Kd) s + k Kp); for each Kd, Kp is put at the damping of
    ``tachometer_overshoot`` on the locus of G / (1 + Kd G) / s, and Kd is chosen so the
    10-90 % rise time equals the P loop's.

    The loop's dead time (model delay + ``loop_delay``) is added to tau before the design
    (a lag of the same average residence time): the delay-free design overshoots by half as
    much again on a rig (15 % instead of 10 % at 1 kHz, 20 % in realtime at 500 Hz).

    Parameters
    ----------
    model : FirstOrderModel
        The plant.
    overshoot : float
        P-loop overshoot [%] (handout: 10).
    tachometer_overshoot : float
        Overshoot with tachometer feedback [%], below ``overshoot``.
    u_clamp : tuple of float
        The clamp [V] written with the gains.
    loop_delay : float
        Dead time of the loop beyond the model's delay: sample-and-hold (half a period) and
        computation delay [s].
    """
    _check_model(model)
    _check_delay(loop_delay)
    if not tachometer_overshoot < overshoot:
        raise DesignError(f'tachometer_overshoot ({tachometer_overshoot!r} %) must be below '
                          f'overshoot ({overshoot!r} %)')
    dead_time = model.delay + loop_delay
    true_plant = model.transfer_function()
    if dead_time > 0.0:
        model = dataclasses.replace(model, tau=model.tau + dead_time, delay=0.0,
                                    method=f'{model.method}, dead time added to tau')
    plant = model.transfer_function()
    encoder = control.tf([1.0], [1.0, 0.0])
    zeta = overshoot_damping(overshoot)
    zeta_tacho = overshoot_damping(tachometer_overshoot)
    base = PidGains(u_clamp_min=u_clamp[0], u_clamp_max=u_clamp[1],
                    antiwindup_strategy='back_calculation')
    p_gains = dataclasses.replace(base, p=_damping_gain(plant * encoder, zeta))
    p_loop = closed_loop(model=model, gains=p_gains, loop='position')
    grid = _time_grid(p_loop)
    p_metrics = step_metrics(system=p_loop, t=grid)

    def tachometer_gains(kd: float) -> PidGains:
        inner = control.feedback(plant, kd) * encoder
        return dataclasses.replace(base, p=_damping_gain(inner, zeta_tacho), d=kd)

    def rise_excess(kd: float) -> float:
        system = closed_loop(model=model, gains=tachometer_gains(kd), loop='position')
        return step_metrics(system=system, t=grid).rise_time - p_metrics.rise_time

    high = 1.0 / model.k
    while rise_excess(high) > 0.0:
        high *= 2.0
        if high > 1e3 / model.k:
            raise DesignError('no tachometer gain reaches the P loop rise time')
    kd = brentq(rise_excess, 0.0, high, xtol=1e-12, rtol=1e-5)
    tacho_gains = tachometer_gains(kd)
    tacho_loop = closed_loop(model=model, gains=tacho_gains, loop='position')
    multipliers = np.logspace(-3, 2, 301)
    loci = {}
    for name, loop_gain, gain in (
            ('p', plant * encoder, p_gains.p),
            ('tachometer', control.feedback(plant, kd) * encoder, tacho_gains.p)):
        loci[name] = np.asarray(control.root_locus_map(loop_gain,
                                                       gains=multipliers * gain).loci)
    responses = {}
    for label, gains in (('P', p_gains), ('P + tachometer', tacho_gains)):
        responses[label] = simulate_linear(model=model, gains=gains, loop='position',
                                           t=grid, setpoint=np.ones_like(grid))
    return PositionDesign(
        model=model, dead_time=dead_time, overshoot=float(overshoot), damping=zeta,
        p_gains=p_gains, p_metrics=p_metrics,
        tachometer_overshoot=float(tachometer_overshoot), tachometer_damping=zeta_tacho,
        tachometer_gains=tacho_gains,
        tachometer_metrics=step_metrics(system=tacho_loop, t=grid),
        locus_gains=multipliers, p_locus=loci['p'], tachometer_locus=loci['tachometer'],
        p_poles=np.asarray(p_loop.poles()), tachometer_poles=np.asarray(tacho_loop.poles()),
        p_margins=_margins(p_gains.p * true_plant * encoder, dead_time),
        tachometer_margins=_margins(control.tf([kd, tacho_gains.p], [1.0, 0.0]) * true_plant,
                                    dead_time),
        time_step=float(grid[1] - grid[0]), responses=responses)


def design_controllers(*, model: FirstOrderModel, setpoint: float = 1000.0 / RPM_PER_RAD_PER_S,
                       sample_time: float = 1e-3, speed_ratio: float = 2.0,
                       position_overshoot: float = 10.0,
                       tachometer_overshoot: float = 2.0, loop_delay: float = 0.0) -> Design:
    """Run the velocity P, velocity PI and position designs for ``model``.

    Parameters
    ----------
    model : FirstOrderModel
        The plant, k [rad/s per V], tau [s].
    setpoint : float
        Velocity step for the clamped P simulation [rad/s] (default 1000 rpm).
    sample_time : float
        Controller period of the clamped simulations [s].
    speed_ratio : float
        Velocity PI closed-loop double pole wn tau (see :func:`design_velocity_pi`).
    position_overshoot, tachometer_overshoot : float
        Position-loop overshoot targets [%] without and with tachometer feedback.
    loop_delay : float
        Dead time of the loop beyond the model's delay [s]: half a sample period for the
        sample-and-hold, plus the computation delay (up to a period in realtime).

    Examples
    --------
    >>> from pms_sim.first_order import FirstOrderModel
    >>> result = design_controllers(model=FirstOrderModel(k=168.29, tau=0.01017))
    >>> round(result.position.p_gains.p, 3)
    0.418
    """
    _check_model(model)
    return Design(
        model=model, open_loop=step_metrics(system=model.transfer_function()),
        velocity_p=design_velocity_p(model=model, setpoint=setpoint,
                                     sample_time=sample_time),
        velocity_pi=design_velocity_pi(model=model, speed_ratio=speed_ratio,
                                       loop_delay=loop_delay),
        position=design_position(model=model, overshoot=position_overshoot,
                                 tachometer_overshoot=tachometer_overshoot,
                                 loop_delay=loop_delay))


def parameter_file(*, gains: PidGains) -> dict[str, Any]:
    """Return the ROS 2 parameter-file mapping ``{'/**': {'ros__parameters': {...}}}``.

    Doubles are Python floats (YAML ``1.0``, never ``1``, which a double parameter
    refuses); the strategy is a string.
    """
    gains.validate()
    values: dict[str, Any] = {}
    for name in PARAMETER_NAMES:
        value = getattr(gains, name)
        values[name] = value if isinstance(value, str) else float(value)
    return {'/**': {'ros__parameters': values}}


#: Units of the parameters in each loop, for the comments of the parameter files.
_UNITS = {
    'velocity': {'p': 'V per rad/s', 'i': 'V per rad', 'd': 'V per rad/s^2'},
    'position': {'p': 'V per rad', 'i': 'V per rad s', 'd': 'V per rad/s (tachometer)'},
}
_COMMON_UNITS = {'setpoint_weight': 'b, 0..1', 'u_clamp_min': 'V', 'u_clamp_max': 'V',
                 'antiwindup_strategy': 'back_calculation | conditional_integration | none',
                 'tracking_time_constant': 's, 0 = sqrt(d/i), else p/i'}


def parameter_text(*, gains: PidGains, loop: str, comment: str) -> str:
    """Return a ROS 2 parameter file for ``gains`` with a unit comment on every parameter.

    Parameters
    ----------
    gains : PidGains
        The gains (validated).
    loop : {'velocity', 'position'}
        Chooses the units in the comments.
    comment : str
        First-line comment (what the gains are, where they come from).
    """
    if loop not in LOOPS:
        raise DesignError(f"loop must be 'velocity' or 'position', got {loop!r}")
    units = {**_UNITS[loop], **_COMMON_UNITS}
    lines = textwrap.wrap(comment, width=97, initial_indent='# ', subsequent_indent='# ')
    for line in yaml.safe_dump(parameter_file(gains=gains), sort_keys=False).splitlines():
        name = line.strip().split(':')[0]
        lines.append(f'{line}  # [{units[name]}]' if name in units else line)
    return '\n'.join(lines) + '\n'


def metrics_table(design: Design) -> str:
    """Return the step-metrics table (one row per loop and case) as text."""
    header = (f'{"loop / case":34s} {"p":>10s} {"i":>9s} {"d":>9s} {"b":>6s} {"OS %":>7s} '
              f'{"Tr [s]":>9s} {"Ts [s]":>9s} {"US %":>6s} {"e_ss %":>7s}')
    rows = [header, '-' * len(header)]

    def row(name: str, gains: Optional[PidGains], metrics: StepMetrics,
            error: float = 0.0) -> None:
        p, i, d, b = ((gains.p, gains.i, gains.d, gains.setpoint_weight) if gains
                      else (math.nan,) * 4)
        rows.append(f'{name:34s} {p:10.4g} {i:9.4g} {d:9.4g} {b:6.3g} '
                    f'{metrics.overshoot:7.3g} {metrics.rise_time:9.4g} '
                    f'{metrics.settling_time:9.4g} {metrics.undershoot:6.2g} '
                    f'{100.0 * error:7.3g}')

    row('velocity open loop G(s)', None, design.open_loop)
    for case in design.velocity_p.cases:
        row(f'velocity P Kp={case.kp_rpm:g} V/rpm (linear)', PidGains(p=case.kp),
            case.linear, case.steady_state_error)
    for label, metrics in design.velocity_pi.metrics.items():
        gains = dataclasses.replace(design.velocity_pi.gains,
                                    setpoint_weight=float(label[2:]))
        row(f'velocity PI {label}', gains, metrics)
    position = design.position
    row(f'position P ({position.overshoot:g} % OS)', position.p_gains, position.p_metrics)
    row('position P + tachometer', position.tachometer_gains, position.tachometer_metrics)
    notes = ['units: velocity p [V per rad/s], i [V per rad]; position p [V per rad], '
             'd [V per rad/s] on the tachometer speed; OS, US, e_ss in % of the step',
             f'velocity P with the clamp at {1.0 / design.velocity_p.sample_time:g} Hz, '
             f'step {design.velocity_p.setpoint * RPM_PER_RAD_PER_S:g} rpm:']
    for case in design.velocity_p.cases:
        notes.append(f'  Kp={case.kp_rpm:g} V/rpm: final error '
                     f'{100.0 * case.final_error:.3g} %, clamped '
                     f'{100.0 * case.saturated_fraction:.3g} % of samples, sampled-loop pole '
                     f'{case.discrete_pole:.3g}')
    notes.append(f'  sampled loop stable for Kp < '
                 f'{design.velocity_p.stability_limit / RPM_PER_RAD_PER_S:.4g} V/rpm')
    return '\n'.join(rows + notes) + '\n'


def write_figures(design: Design, *, directory: str | Path) -> list[Path]:
    """Draw the design figures as PNG files (matplotlib Agg, no display needed).

    Files: ``velocity_p_root_locus.png`` (pole and steady-state error versus Kp),
    ``velocity_p_saturation.png`` (plant output and input with the clamp),
    ``velocity_pi_step.png``, ``position_root_locus.png`` and ``position_step.png``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    from matplotlib.figure import Figure

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []

    def save(figure, name: str) -> None:
        figure.tight_layout()
        path = directory / name
        figure.savefig(path, dpi=120)
        written.append(path)

    vp = design.velocity_p
    figure = Figure(figsize=(9.0, 4.0))
    pole_axes, error_axes = figure.subplots(1, 2)
    gains_rpm = vp.gains / RPM_PER_RAD_PER_S
    pole_axes.loglog(gains_rpm, -vp.poles)
    pole_axes.set(xlabel='Kp [V/rpm]', ylabel='-closed-loop pole [rad/s]',
                  title='Velocity P root locus (real axis)')
    error_axes.loglog(gains_rpm, 100.0 * vp.steady_state_error)
    error_axes.set(xlabel='Kp [V/rpm]', ylabel='steady-state error 1/(1 + Kp k) [%]',
                   title='Velocity P steady-state error')
    for axes in (pole_axes, error_axes):
        for case in vp.cases:
            axes.axvline(case.kp_rpm, color='gray', linestyle=':')
        axes.axvline(vp.stability_limit / RPM_PER_RAD_PER_S, color='red', linestyle='--',
                     label=f'sampled-loop limit at {1.0 / vp.sample_time:g} Hz')
        axes.grid(True, which='both', alpha=0.3)
    error_axes.legend()
    save(figure, 'velocity_p_root_locus.png')

    figure = Figure(figsize=(4.5 * len(vp.cases), 6.0))
    axes = figure.subplots(2, len(vp.cases), squeeze=False)
    for column, case in enumerate(vp.cases):
        response = case.response
        milliseconds = 1e3 * response.t
        axes[0, column].plot(milliseconds, response.setpoint * RPM_PER_RAD_PER_S, 'k--',
                             label='setpoint')
        axes[0, column].plot(milliseconds, response.output * RPM_PER_RAD_PER_S,
                             label='speed')
        axes[0, column].set(ylabel='speed [rpm]',
                            title=f'Velocity P, Kp = {case.kp_rpm:g} V/rpm')
        axes[1, column].step(milliseconds, response.voltage, where='post', label='u')
        for limit in vp.u_clamp:
            axes[1, column].axhline(limit, color='red', linestyle=':')
        axes[1, column].set(xlabel='t [ms]', ylabel='plant input u [V]')
        for row in axes[:, column]:
            row.grid(True, alpha=0.3)
        axes[0, column].legend()
    save(figure, 'velocity_p_saturation.png')

    pi = design.velocity_pi
    figure = Figure(figsize=(7.0, 6.0))
    speed_axes, voltage_axes = figure.subplots(2, 1, sharex=True)
    amplitude = vp.setpoint
    for label, response in pi.responses.items():
        milliseconds = 1e3 * response.t
        speed_axes.plot(milliseconds, response.output * amplitude * RPM_PER_RAD_PER_S,
                        label=label)
        voltage_axes.plot(milliseconds, response.voltage * amplitude, label=label)
    final = amplitude * RPM_PER_RAD_PER_S
    speed_axes.axhline(final * (1.0 + pi.max_overshoot / 100.0), color='red', linestyle=':',
                       label=f'{pi.max_overshoot:g} % overshoot')
    for band in (0.98, 1.02):
        speed_axes.axhline(final * band, color='gray', linestyle=':')
    speed_axes.set(ylabel='speed [rpm]', title=f'Velocity PI: p = {pi.gains.p:.4g} V s/rad, '
                   f'i = {pi.gains.i:.4g} V/rad, step {final:g} rpm (linear)')
    voltage_axes.set(xlabel='t [ms]', ylabel='plant input u [V]')
    for axes in (speed_axes, voltage_axes):
        axes.grid(True, alpha=0.3)
        axes.legend()
    save(figure, 'velocity_pi_step.png')

    position = design.position
    figure = Figure(figsize=(7.0, 6.0))
    axes = figure.subplots()
    for name, color, locus, poles, zeta in (
            ('P', 'C0', position.p_locus, position.p_poles, position.damping),
            ('P + tachometer', 'C1', position.tachometer_locus, position.tachometer_poles,
             position.tachometer_damping)):
        axes.plot(locus.real.ravel(), locus.imag.ravel(), '.', markersize=2, color=color)
        axes.plot(poles.real, poles.imag, 'x', markersize=10, color=color,
                  label=f'{name}: poles at the design gain (zeta = {zeta:.3f})')
        reach = 1.5 * np.max(np.abs(poles))
        angle = math.acos(zeta)
        axes.plot([-reach * math.cos(angle), 0.0, -reach * math.cos(angle)],
                  [reach * math.sin(angle), 0.0, -reach * math.sin(angle)], ':', color=color)
    reach = 2.0 * max(np.max(np.abs(position.p_poles)),
                      np.max(np.abs(position.tachometer_poles)))
    axes.set(xlim=(-reach, 0.1 * reach), ylim=(-reach, reach), xlabel='Re s [rad/s]',
             ylabel='Im s [rad/s]', title='Position root loci (gain Kp), damping rays')
    axes.grid(True, alpha=0.3)
    axes.legend(loc='lower left')
    save(figure, 'position_root_locus.png')

    figure = Figure(figsize=(7.0, 6.0))
    angle_axes, voltage_axes = figure.subplots(2, 1, sharex=True)
    for (label, response), (gains, metrics) in zip(
            position.responses.items(),
            ((position.p_gains, position.p_metrics),
             (position.tachometer_gains, position.tachometer_metrics))):
        milliseconds = 1e3 * response.t
        angle_axes.plot(milliseconds, response.output,
                        label=f'{label}: Kp = {gains.p:.4g} V/rad, Kd = {gains.d:.3g} V s/rad,'
                        f' OS {metrics.overshoot:.3g} %, Tr {1e3 * metrics.rise_time:.3g} ms')
        voltage_axes.plot(milliseconds, response.voltage, label=label)
    angle_axes.set(ylabel='angle per unit step [rad/rad]', title='Position step (linear)')
    voltage_axes.set(xlabel='t [ms]', ylabel='u per unit step [V/rad]')
    for axes in (angle_axes, voltage_axes):
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize='small')
    save(figure, 'position_step.png')
    return written


def write_design(design: Design, *, output: str | Path) -> list[Path]:
    """Write parameter files, figures, the metrics table and every number under ``output``.

    Files: ``velocity_controller.yaml`` (PI with setpoint weight), ``position_controller.yaml``
    (P + tachometer), ``design.yaml`` (:meth:`Design.to_dict`), ``step_metrics.txt`` and
    ``figures/*.png``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    directory = Path(output)
    directory.mkdir(parents=True, exist_ok=True)
    model = design.model
    pi, position = design.velocity_pi, design.position
    origin = (f'designed by `ros2 run pms_controllers design` for k = {model.k:.5g} rad/s per '
              f'V, tau = {model.tau:.5g} s, loop dead time {pi.dead_time:.3g} s')
    files = (
        ('velocity_controller', pi.gains, 'velocity',
         f'velocity PI, closed-loop double pole at {-pi.natural_frequency:.4g} rad/s '
         f'(wn tau {pi.speed_ratio:.3g}), setpoint weight cancelling the PI zero; {origin}'),
        ('position_controller', position.tachometer_gains, 'position',
         f'position P + tachometer feedback (d acts on the tachometer speed), '
         f'{position.tachometer_overshoot:g} % overshoot at the rise time of P alone; '
         f'{origin}'))
    written = []
    for name, gains, loop, what in files:
        path = directory / f'{name}.yaml'
        path.write_text(parameter_text(gains=gains, loop=loop, comment=f'{name}: {what}'))
        written.append(path)
    path = directory / 'design.yaml'
    path.write_text(yaml.safe_dump(design.to_dict(), sort_keys=False))
    written.append(path)
    path = directory / 'step_metrics.txt'
    path.write_text(metrics_table(design))
    written.append(path)
    written += write_figures(design, directory=directory / 'figures')
    return written
