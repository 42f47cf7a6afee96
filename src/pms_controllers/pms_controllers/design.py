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

:func:`design_controllers` runs all three. The loops' simulation and step metrics are in
:mod:`pms_controllers.simulation`; :func:`pms_controllers.design_output.write_design`
writes the ROS parameter files, figures, the metrics table and a YAML file of every number.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import control
import numpy as np
from scipy.optimize import brentq

from pms_controllers.errors import DesignError
from pms_controllers.pid import PidGains
from pms_controllers.simulation import check_delay, closed_loop, FirstOrderPlant, \
    LoopResponse, simulate_discrete, simulate_linear, step_metrics, StepMetrics, time_grid
from pms_sim.first_order import FirstOrderModel, RPM_PER_RAD_PER_S

__all__ = [
    'PCase', 'VelocityPDesign', 'VelocityPiDesign', 'PositionDesign', 'Design',
    'overshoot_damping', 'design_velocity_p', 'design_velocity_pi', 'design_position',
    'design_controllers',
]


def overshoot_damping(overshoot: float) -> float:
    """Return the damping ratio of a second-order system with ``overshoot`` [%] (0 -> 1)."""
    if not 0.0 <= overshoot < 100.0:
        raise DesignError(f'overshoot must be in [0, 100) %, got {overshoot!r}')
    if overshoot == 0.0:
        return 1.0
    log = math.log(overshoot / 100.0)
    return -log / math.sqrt(math.pi ** 2 + log ** 2)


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
    """All designs for one model.

    :func:`pms_controllers.design_output.design_numbers` gives every number.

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
    check_delay(loop_delay)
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


def _position_gain(model: FirstOrderModel, damping: float, kd: float = 0.0) -> float:
    """Return Kp [V/rad] = (1 + k Kd)^2 / (4 zeta^2 tau k) for the damping ``damping``.

    The damping of the loop k Kp / (tau s^2 + (1 + k Kd) s + k Kp) of the delay-free
    ``model`` with tachometer gain ``kd`` [V s/rad].
    """
    return (1.0 + model.k * kd) ** 2 / (4.0 * damping ** 2 * model.tau * model.k)


def _normalized_rise_time(damping: float) -> float:
    """Return wn times the 10-90 % rise time of wn^2 / (s^2 + 2 zeta wn s + wn^2), 0 < zeta <= 1.

    From the exact step response, x = wn t: 1 - exp(-zeta x) sin(sqrt(1 - zeta^2) x +
    acos zeta) / sqrt(1 - zeta^2), rising monotonically to its first peak at
    x = pi / sqrt(1 - zeta^2); 1 - exp(-x) (1 + x) when critically damped.
    """
    if damping >= 1.0:
        def response(x: float) -> float:
            return 1.0 - math.exp(-x) * (1.0 + x)
        end = 10.0  # response(10) = 1 - 5e-4
    else:
        root = math.sqrt(1.0 - damping ** 2)

        def response(x: float) -> float:
            return 1.0 - math.exp(-damping * x) * math.sin(root * x + math.acos(damping)) / root
        end = math.pi / root
    low, high = (brentq(lambda x: response(x) - level, 0.0, end, xtol=1e-14)
                 for level in (0.1, 0.9))
    return high - low


def design_position(*, model: FirstOrderModel, overshoot: float = 10.0,
                    tachometer_overshoot: float = 2.0,
                    u_clamp: tuple[float, float] = (-2.5, 2.5),
                    loop_delay: float = 0.0) -> PositionDesign:
    """Position P for an overshoot, then tachometer feedback for less at the same rise time.

    P: the closed loop k Kp / (tau s^2 + s + k Kp) of H(s) = G(s) / s has the damping
    zeta of ``overshoot`` at Kp = 1 / (4 zeta^2 tau k) (where the root locus crosses that
    damping). Tachometer: u = Kp (r - theta) - Kd w makes the loop
    k Kp / (tau s^2 + (1 + k Kd) s + k Kp), damping zeta_t of ``tachometer_overshoot`` at
    Kp = (1 + k Kd)^2 / (4 zeta_t^2 tau k); a second-order loop's 10-90 % rise time is
    r(zeta) / wn, so the P loop's rise time is kept by
    Kd = (zeta_t r(zeta_t) / (zeta r(zeta)) - 1) / k, r computed from the exact step
    response (no search over step responses).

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
    check_delay(loop_delay)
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
    p_gains = dataclasses.replace(base, p=_position_gain(model, zeta))
    p_loop = closed_loop(model=model, gains=p_gains, loop='position')
    grid = time_grid(p_loop)
    p_metrics = step_metrics(system=p_loop, t=grid)
    kd = (zeta_tacho * _normalized_rise_time(zeta_tacho)
          / (zeta * _normalized_rise_time(zeta)) - 1.0) / model.k
    tacho_gains = dataclasses.replace(base, p=_position_gain(model, zeta_tacho, kd), d=kd)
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
