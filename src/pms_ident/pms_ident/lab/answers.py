"""The handout's answers Q1–Q4, Q10–Q12 and Q14–Q17 computed (ROS-free, python-control).

Every number comes with its unit (:func:`quantity`); the curves for the figures are kept
apart from the numbers (``curves``), so ``results.json`` holds numbers only. The answers
use what the handout says: Table 1 for Q1–Q5, the identified first-order model without
its dead time for Q10–Q17 (the dead-time-aware design is the lab's "on the real loop").
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import control
import numpy as np

from pms_controllers.design import design_velocity_p, design_velocity_pi, overshoot_damping
from pms_controllers.pid import PidGains
from pms_controllers.simulation import closed_loop, step_metrics
from pms_sim import model as motor_model
from pms_sim.first_order import FirstOrderModel, RPM_PER_RAD_PER_S
from pms_sim.model_cli import modelling_answers
from pms_sim.parameters import MotorParameters

__all__ = ['quantity', 'modelling', 'velocity_design', 'position_design']

#: The handout's step amplitude for Q4, Q5, Q7 and Q9 [V].
STEP_VOLTAGE = 2.5
#: Horizons the handout names [s]: Q10 and Q15 0-2 s, Q12 0-4 s.
OPEN_LOOP_HORIZON = 2.0
PI_HORIZON = 4.0
#: Q17: the overshoot tachometer feedback brings the Q16 loop down to [%].
TACHOMETER_OVERSHOOT = 2.0


def quantity(value: Any, unit: str) -> dict[str, Any]:
    """Return a number (or a list of numbers) with its unit, as results.json stores it."""
    return {'value': value, 'unit': unit}


def _metrics(info: dict[str, float], time_unit: str = 's') -> dict[str, Any]:
    """step_info's keys with units (python-control names, as MATLAB's stepinfo)."""
    units = {'RiseTime': time_unit, 'SettlingTime': time_unit, 'SettlingMin': 'output',
             'SettlingMax': 'output', 'Overshoot': '%', 'Undershoot': '%', 'Peak': 'output',
             'PeakTime': time_unit, 'SteadyStateValue': 'output'}
    return {key: quantity(_finite(info[key]), unit) for key, unit in units.items()}


def _step_outputs(system, t: np.ndarray, **options: Any) -> np.ndarray:
    """Return the step response's outputs on ``t`` [s] as a plain array.

    python-control's ``NamedSignal`` loses its labels in a pickle, and the figures are
    drawn from these curves in another process (:mod:`pms_ident.lab.rendering`).
    """
    return np.asarray(control.step_response(system, timepts=t, **options).outputs)


def _finite(value: float) -> float | None:
    """JSON has no NaN or infinity: None; float noise around zero (1e-14) -> 0."""
    value = float(value)
    if not math.isfinite(value):
        return None
    return 0.0 if abs(value) < 1e-12 else value


def modelling(motor: MotorParameters = MotorParameters()) -> tuple[dict, dict]:
    """Q1–Q4 from Table 1: (results by question, curves for the Q4 figure)."""
    a, b, c, d = motor_model.state_matrices(motor, amplifier=False)
    answers = modelling_answers(motor)
    g_lab = motor_model.transfer_function(motor, units='lab')
    approx = motor_model.first_order_approximation(motor)
    horizon = 8.0 * approx.model.tau
    t = np.linspace(0.0, horizon, 2001)
    full = STEP_VOLTAGE * _step_outputs(g_lab, t)
    first = STEP_VOLTAGE * _step_outputs(approx.model.transfer_function(units='lab'), t)
    final = STEP_VOLTAGE * answers['dc_gain_rpm_per_volt']
    difference = float(np.max(np.abs(full - first)) / final * 100.0)
    worst = float(t[np.argmax(np.abs(full - first))])
    # the time to 63.2 % of the final value: tau for the first-order model
    t63 = [float(np.interp(0.632 * final, y, t)) for y in (full, first)]
    results = {
        'Q1': {'state': ['omega [rad/s]', 'i [A]'], 'input': 'u, motor voltage [V]',
               'output': 'y = omega [rad/s]',
               'A': quantity(a.tolist(), '[[1/s, rad/(s^2 A)], [V s/(rad H), 1/s]]'),
               'B': quantity(b.tolist(), '[[rad/(s^2 V)], [A/(V s)]] = [0; 1/L]'),
               'C': quantity(c.tolist(), '1'), 'D': quantity(d.tolist(), 'rad/s per V')},
        'Q2': {'numerator': quantity(answers['tf_armature_si']['num'], 'rad/s per V s^k'),
               'denominator': quantity(answers['tf_armature_si']['den'], 's^k'),
               'order': quantity(2, 'poles'), 'input_unit': 'V (motor voltage u)',
               'output_unit': 'rad/s (angular velocity omega)'},
        'Q3': {'ka': quantity(motor.amplifier_gain, 'V/V'),
               'kw': quantity(RPM_PER_RAD_PER_S, 'rpm per rad/s'),
               'numerator': quantity(_coefficients(g_lab)[0], 'rpm/V s^k'),
               'denominator': quantity(_coefficients(g_lab)[1], 's^k'),
               'poles': quantity(answers['poles_rad_per_s'], 'rad/s'),
               'dc_gain': quantity(answers['dc_gain_rpm_per_volt'], 'rpm/V')},
        'Q4': {'k': quantity(answers['dc_gain_rpm_per_volt'], 'rpm/V'),
               'k_si': quantity(answers['dc_gain_rad_per_s_per_volt'], 'rad/s per V'),
               'tau': quantity(approx.model.tau, 's'),
               'pole_ratio': quantity(approx.pole_ratio, '1'),
               'step_amplitude': quantity(STEP_VOLTAGE, 'V'),
               'steady_state': quantity(answers['steady_state_rpm'], 'rpm'),
               'largest_difference': quantity(difference, '% of the steady state'),
               'largest_difference_time': quantity(worst, 's'),
               'time_to_63_percent': quantity(t63, 's (second order, first order)'),
               'justified': bool(abs(t63[0] - t63[1]) < 0.15 * approx.model.tau)},
    }
    curves = {'Q4': {'t': t, 'second_order': full, 'first_order': first}}
    return results, curves


def _coefficients(tf) -> tuple[list[float], list[float]]:
    num, den = (np.atleast_1d(np.squeeze(x)).tolist() for x in (tf.num[0][0], tf.den[0][0]))
    return num, den


def velocity_design(model: FirstOrderModel, *, sample_time: float) -> tuple[dict, dict, Any]:
    """Q10–Q12 on the identified G(s) = k / (tau s + 1) (no dead time).

    Returns (results by question, curves, the Q12 PI gains).
    """
    model = dataclasses.replace(model, delay=0.0)
    plant = model.transfer_function()
    t = np.linspace(0.0, OPEN_LOOP_HORIZON, 20001)
    open_loop = _step_outputs(plant, t)
    info = control.step_info(open_loop, timepts=t, yfinal=model.k)
    p_design = design_velocity_p(model=model, sample_time=sample_time)
    gains = dataclasses.replace(design_velocity_pi(model=model, speed_ratio=1.0).gains,
                                setpoint_weight=1.0)
    t4 = np.linspace(0.0, PI_HORIZON, 40001)
    pi_loop = closed_loop(model=model, gains=gains)
    response = _step_outputs(pi_loop, t4, squeeze=False)
    pi_info = control.step_info(response[0, 0], timepts=t4, yfinal=1.0)
    undershoot = _finite(pi_info['Undershoot'])
    results = {
        'Q10': {'model': _model_numbers(model), 'step_amplitude': quantity(1.0, 'V'),
                'horizon': quantity(OPEN_LOOP_HORIZON, 's'), 'stepinfo': _metrics(info)},
        'Q11': {
            'steady_state_error': 'e_ss = 1 / (1 + Kp k) of the setpoint',
            'zero_steady_state_error': False,
            'reduce_error_by': 'a larger Kp (e_ss falls as 1/(Kp k)), or integral action',
            'destabilise': False, 'saturate': True,
            'sampled_loop_stability_limit': quantity(
                p_design.stability_limit / RPM_PER_RAD_PER_S, 'V/rpm'),
            'setpoint': quantity(p_design.setpoint * RPM_PER_RAD_PER_S, 'rpm'),
            'cases': [{'kp': quantity(case.kp_rpm, 'V/rpm'),
                       'kp_si': quantity(case.kp, 'V s/rad'),
                       'closed_loop_pole': quantity(-(1.0 + case.kp * model.k) / model.tau,
                                                    'rad/s'),
                       'steady_state_error': quantity(100 * case.steady_state_error, '%'),
                       'clamped_final_error': quantity(100 * case.final_error, '%'),
                       'time_saturated': quantity(100 * case.saturated_fraction, '%')}
                      for case in p_design.cases]},
        'Q12': {'steady_state_error': 'e_ss = lim s->0 1/(1 + (Kp + Ki/s) G(s)) = 0',
                'zero_steady_state_error': True,
                'kp': quantity(gains.p, 'V s/rad'), 'ki': quantity(gains.i, 'V/rad'),
                'kp_rpm': quantity(gains.p / RPM_PER_RAD_PER_S, 'V/rpm'),
                'ki_rpm': quantity(gains.i / RPM_PER_RAD_PER_S, 'V/(rpm s)'),
                'pi_zero': quantity(-gains.i / gains.p, 'rad/s'),
                'closed_loop_poles': quantity([_finite(p.real) for p in pi_loop.poles()],
                                              'rad/s'),
                'max_overshoot': quantity(3.0, '%'), 'max_settling_time': quantity(0.5, 's'),
                'horizon': quantity(PI_HORIZON, 's'), 'stepinfo': _metrics(pi_info),
                'meets_spec': bool(pi_info['Overshoot'] < 3.0
                                   and pi_info['SettlingTime'] < 0.5),
                'undershoots': bool(undershoot and undershoot > 0.0),
                'undershoot_explanation': (
                    'No undershoot: going below zero at the start needs a right-half-plane '
                    'zero, and the closed loop k (Kp s + Ki) / (tau s^2 + (1 + k Kp) s + k Ki) '
                    f'has its only zero at -Ki/Kp = {-gains.i / gains.p:.4g} rad/s, in the '
                    'left half plane (here on the plant pole, which it cancels). A PI zero '
                    'slower than the closed-loop poles would make the response overshoot '
                    'instead; setpoint weighting (Kp acting on b r - y) or a prefilter '
                    'F(s) = Ki / (Kp s + Ki) removes the zero from the setpoint path and '
                    'with it any overshoot or undershoot it causes.')},
    }
    curves = {'Q10': {'t': t, 'y': open_loop},
              'Q11': p_design,
              'Q12': {'t': t4, 'y': response[0, 0], 'u': response[1, 0]}}
    return results, curves, gains


def _model_numbers(model: FirstOrderModel) -> dict[str, Any]:
    return {'k': quantity(model.k, 'rad/s per V'),
            'k_rpm': quantity(model.k_rpm_per_volt, 'rpm/V'),
            'tau': quantity(model.tau, 's'), 'method': model.method}


def position_design(model: FirstOrderModel) -> tuple[dict, dict, PidGains, PidGains]:
    """Q14–Q17 on H(s) = G(s)/s of the identified model (no dead time).

    Returns (results by question, curves, the Q16 P gains, the Q17 P + Kd gains).
    """
    model = dataclasses.replace(model, delay=0.0)
    k, tau = model.k, model.tau
    h = control.tf([k], [tau, 1.0, 0.0])
    t = np.linspace(0.0, OPEN_LOOP_HORIZON, 20001)
    ramp = _step_outputs(h, t)
    system_info = control.step_info(h, timepts=t)
    horizon_info = control.step_info(ramp, timepts=t, yfinal=float(ramp[-1]))
    zeta = overshoot_damping(10.0)
    kp = 1.0 / (4.0 * zeta ** 2 * k * tau)
    base = PidGains(u_clamp_min=-2.5, u_clamp_max=2.5, antiwindup_strategy='back_calculation')
    p_gains = dataclasses.replace(base, p=kp)
    p_loop = closed_loop(model=model, gains=p_gains, loop='position')
    p_metrics = step_metrics(system=p_loop)
    zeta_t = overshoot_damping(TACHOMETER_OVERSHOOT)
    kd = (2.0 * zeta_t * math.sqrt(tau * k * kp) - 1.0) / k
    t_gains = dataclasses.replace(base, p=kp, d=kd)
    t_loop = closed_loop(model=model, gains=t_gains, loop='position')
    grid = np.linspace(0.0, 12.0 / (-max(p.real for p in p_loop.poles())), 20001)
    p_metrics = step_metrics(system=p_loop, t=grid)
    t_metrics = step_metrics(system=t_loop, t=grid)
    kp_grid = kp * np.logspace(-2, 2, 401)
    p_locus = np.asarray(control.root_locus_map(h, gains=kp_grid).loci)
    # Kd enters as the gain of (k/tau) s / (s^2 + s/tau + k Kp/tau) at the Q16 Kp
    kd_loop = control.tf([k, 0.0], [tau, 1.0, k * kp])
    kd_grid = np.concatenate([[0.0], kd * np.logspace(-2, 1.5, 400)])
    kd_locus = np.asarray(control.root_locus_map(kd_loop, gains=kd_grid).loci)

    def metric_numbers(metrics) -> dict[str, Any]:
        return {'rise_time': quantity(metrics.rise_time, 's'),
                'settling_time': quantity(metrics.settling_time, 's'),
                'overshoot': quantity(_finite(metrics.overshoot), '%'),
                'peak_time': quantity(metrics.peak_time, 's'),
                'peak_voltage_per_rad': quantity(metrics.peak_voltage, 'V/rad')}

    results = {
        'Q14': {'model': _model_numbers(model),
                'numerator': quantity([k], 'rad/V'),
                'denominator': quantity([tau, 1.0, 0.0], 's^k'),
                'poles': quantity([0.0, -1.0 / tau], 'rad/s')},
        'Q15': {'step_amplitude': quantity(1.0, 'V'), 'horizon': quantity(OPEN_LOOP_HORIZON,
                                                                          's'),
                'final_slope': quantity(k, 'rad/s per V'),
                'angle_at_horizon': quantity(float(ramp[-1]), 'rad'),
                'stepinfo_of_system': _metrics(system_info),
                'stepinfo_of_horizon': _metrics(horizon_info)},
        'Q16': {'steady_state_error': 'e_ss = lim s->0 1/(1 + Kp H(s)) = 0 (H has a pole at 0)',
                'zero_steady_state_error': True,
                'overshoot': quantity(10.0, '%'), 'zeta': quantity(zeta, '1'),
                'kp': quantity(kp, 'V/rad'),
                'closed_loop_poles': quantity([[_finite(p.real), _finite(p.imag)]
                                               for p in p_loop.poles()], 'rad/s'),
                'metrics': metric_numbers(p_metrics)},
        'Q17': {'kp': quantity(kp, 'V/rad'), 'kp_from_Q16': True,
                'kd': quantity(kd, 'V s/rad'), 'zeta': quantity(zeta_t, '1'),
                'target_overshoot': quantity(TACHOMETER_OVERSHOOT, '%'),
                'closed_loop_poles': quantity([[_finite(p.real), _finite(p.imag)]
                                               for p in t_loop.poles()], 'rad/s'),
                'natural_frequency': quantity(math.sqrt(k * kp / tau), 'rad/s'),
                'metrics': metric_numbers(t_metrics),
                'metrics_p': metric_numbers(p_metrics)},
    }
    curves = {'Q15': {'t': t, 'y': ramp},
              'Q16': {'gains': kp_grid, 'locus': p_locus, 'poles': np.asarray(p_loop.poles()),
                      'zeta': zeta},
              'Q17': {'gains': kd_grid, 'locus': kd_locus, 'poles': np.asarray(t_loop.poles()),
                      'p_poles': np.asarray(p_loop.poles()), 'zeta': zeta_t,
                      'responses': {
                          'P (Q16)': _step_outputs(p_loop, grid, squeeze=False),
                          'P + Kd (Q17)': _step_outputs(t_loop, grid, squeeze=False)},
                      't': grid}}
    return results, curves, p_gains, t_gains
