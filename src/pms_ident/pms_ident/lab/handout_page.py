"""The lab report: the handout's sections Q1–Q18 laid out from the analysis (ROS-free).

Formatting only: every number comes computed from :mod:`pms_ident.lab.analysis`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from pms_ident.lab.experiments import POSITION_STEP, VELOCITY_SINE, VELOCITY_STEP
from pms_ident.lab.html_page import HtmlPage
from pms_ident.lab.options import LabOptions
from pms_sim.first_order import RPM_PER_RAD_PER_S

__all__ = ['write_handout_page']

KW = RPM_PER_RAD_PER_S


def _plot_comparison(entry: dict[str, Any], path: Path, *, title: str) -> Path:
    """Rig vs simulation: output on top, plant input below."""
    scale, unit = (KW, 'rpm') if entry['loop'] == 'velocity' else (180 / math.pi, 'deg')
    fig = Figure(figsize=(8, 5.5))
    top, bottom = fig.subplots(2, 1, sharex=True)
    t = entry['t'] * 1e3
    top.plot(t, entry['setpoint'] * scale, 'k:', label='setpoint')
    top.plot(t, entry['rig'] * scale, label='rig (driver, bag)')
    top.plot(t, entry['simulation'] * scale, '--', label='simulation (identified model)')
    top.set_ylabel(f'{entry["loop"]} [{unit}]')
    top.set_title(title)
    top.grid(True)
    top.legend(loc='best')
    bottom.plot(t, entry['rig_voltage'], label='rig: applied voltage')
    bottom.plot(t, entry['simulation_voltage'], '--', label='simulation: controller output')
    bottom.axhline(2.5, color='r', lw=0.6)
    bottom.axhline(-2.5, color='r', lw=0.6)
    bottom.set_ylabel('plant input u [V]')
    bottom.set_xlabel('time [ms]')
    bottom.grid(True)
    bottom.legend(loc='best')
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches='tight')
    return path


def _metrics_rows(metrics: dict[str, float], *, scale: float = 1.0) -> list[Any]:
    return [metrics['rise_time'] * 1e3, metrics['settling_time'] * 1e3, metrics['overshoot'],
            metrics['undershoot'], metrics['final_value'] * scale,
            100 * metrics['steady_state_error'], metrics.get('peak_voltage', math.nan)]


METRIC_HEADER = ['', 'rise 10-90 % [ms]', 'settling 2 % [ms]', 'overshoot [%]',
                 'undershoot [%]', 'final value', 'steady-state error [%]', 'peak |u| [V]']


def write_handout_page(options: LabOptions, *, answers: dict, open_loop: dict, steps,
                       identification, agreement: dict, design, design_numbers: dict,
                       comparison: dict[str, Any]) -> Path:
    """Write ``index.html`` and ``results.json`` into the output directory."""
    out = options.output
    figures = out / 'figures'
    report = HtmlPage(title='MEM01 DC-motor servomechanism: lab report', directory=out)
    rig = (f'the virtual PMS (preset {options.preset}, lockstep)' if options.lockstep
           else f'the {options.backend} backend ({options.serial_port}, realtime)')

    # ---- Q1-Q4 --------------------------------------------------------------------------
    report.section('Q1', 'state-space model', results={
        key: answers[key] for key in ('A', 'B', 'C', 'D', 'state', 'input', 'output')})
    report.text(f'Run on {rig} at {options.rate_hz:g} Hz; every experiment below ran as '
                'separate ROS 2 processes (driver, recorder, experiment, identifier, '
                'controllers) and was recorded as a rosbag2 MCAP bag in bags/.')
    report.text('x = [w, i] (speed rad/s, armature current A), u = DAC voltage (V, amplified '
                'by ka = 9.6), y = w. From J dw/dt = -d w + Kt i and L di/dt = -R i - Kb w '
                '+ ka u:')
    report.table(['', 'column 1', 'column 2'],
                 [['A row 1', *answers['A'][0]], ['A row 2', *answers['A'][1]],
                  ['B', answers['B'][0][0], answers['B'][1][0]], ['C', 1, 0]], digits=5)
    tf_rpm = answers['tf_dac_rpm']
    report.section('Q2', 'transfer function, order and units', results={
        key: answers[key] for key in ('tf_armature_si', 'tf_dac_si', 'tf_dac_rpm', 'order',
                                      'poles_rad_per_s')})
    report.text(f'G(s) = {tf_rpm["num"][0]:.4g} / (s^2 + {tf_rpm["den"][1]:.4g} s + '
                f'{tf_rpm["den"][2]:.4g}) rpm per V (kw = 60/(2 pi) rpm per rad/s); order '
                f'{answers["order"]}; poles {answers["poles_rad_per_s"][0]:.5g} and '
                f'{answers["poles_rad_per_s"][1]:.5g} rad/s.')
    report.section('Q3', 'first-order approximation', results={
        key: answers[key] for key in ('dc_gain_rad_per_s_per_volt', 'dc_gain_rpm_per_volt',
                                      'tau_dominant_s', 'tau_low_frequency_s', 'pole_ratio')})
    report.text(f'Keeping the dominant (mechanical) pole and the DC gain: k = '
                f'{answers["dc_gain_rpm_per_volt"]:.5g} rpm/V '
                f'({answers["dc_gain_rad_per_s_per_volt"]:.5g} rad/s per V), tau = '
                f'{answers["tau_dominant_s"] * 1e3:.4g} ms. It is valid because the electrical '
                f'pole is {answers["pole_ratio"]:.3g} times faster: the current settles before '
                'the speed has moved much.')
    report.section('Q4', 'step responses at 2.5 V', results={
        'steady_state_rpm': answers['steady_state_rpm']})
    report.figure(figures / 'q4_step_responses.png',
                  'second-order model and first-order approximation, 2.5 V step')

    # ---- Q5-Q9 --------------------------------------------------------------------------
    models = identification.models
    step_id = identification.steps
    rows = []
    for method in identification.methods:
        model = method.model
        if model is None:
            rows.append([method.method, 'not identified', '', '', '', method.error])
            continue
        rows.append([method.method, model.k, model.k_rpm_per_volt, model.tau * 1e3,
                     model.delay * 1e3,
                     method.validation.fit_percent if method.validation else math.nan])
    ident_results = {
        'bag': str(open_loop['bag']), 'samples': int(identification.t.size),
        'segments': len(identification.segments),
        'models': {name: model.to_dict() for name, model in models.items()},
        'identifier_node_summary': open_loop['identifier_summary'],
        'node_vs_offline_relative_difference': agreement}
    report.section('Q5', 'open-loop steps: k = y_ss / A and tau from the log slope',
                   results=ident_results)
    amplitudes = ', '.join(f'{amplitude:g}' for amplitude in steps.amplitudes)
    report.text(f'The experiment node ran steps of {amplitudes} V'
                f'{" (and their negatives)" if steps.both_signs else ""} on {rig}; the '
                f'recorder wrote bags/open_loop. Per step used in the fit (the validation '
                f'step of Q7 is held out):')
    if step_id is not None:
        report.table(['segment', 'A [V]', 'y_ss [rpm]', 'k [rpm/V]', 'tau [ms]',
                      'tau stderr [ms]', 'window [ms]'],
                     [[s.segment.index, s.amplitude, s.y_ss * KW, s.k * KW, s.tau * 1e3,
                       s.tau_stderr * 1e3,
                       f'{s.window[0] * 1e3:.3g}-{s.window[1] * 1e3:.3g}'] for s in step_id.steps])
        first = step_id.steps[0].segment.index
        report.figure(out / 'models' / 'figures' / f'step_segment{first}.png',
                      'a step response with the fitted first-order model')
        report.figure(out / 'models' / 'figures' / f'step_segment{first}_log.png',
                      'ln((y_ss - y)/y_ss) versus t and the least-squares line (Q6)')
    report.section('Q6', 'identified models by method')
    report.table(['method', 'k [rad/s/V]', 'k [rpm/V]', 'tau [ms]', 'delay [ms]',
                  'NRMSE fit on 2.5 V step [%]'], rows)
    for method in identification.methods:
        if method.model is not None:
            report.text(f'{method.method}: tau is the {method.model.tau_definition}.')
    report.text(f'Identifier node (live over DDS) said: {open_loop["identifier_summary"]}')
    report.text('Node versus offline identification of the same bag, largest relative '
                'difference of k and tau: ' + ', '.join(
                    f'{name} {value:.1e}' for name, value in agreement.items()))
    report.section('Q7', 'prediction of the 2.5 V step')
    report.text('The 2.5 V step was held out of the identification; each model is '
                'simulated on the measured input and compared (NRMSE fit as MATLAB compare).')
    report.table(['method', 'NRMSE fit [%]', 'RMSE [rad/s]'],
                 [[m.method, m.validation.fit_percent, m.validation.rmse]
                  for m in identification.methods if m.validation is not None])
    report.figure(out / 'models' / 'figures' / 'validation_step.png',
                  'step-method model versus the measured 2.5 V step')
    report.section('Q8', 'frequency response (sine sweep)')
    if identification.frequency is not None:
        freq = identification.frequency
        report.results['Q8'] = {'frequency_rad_per_s': freq.frequency, 'gain': freq.gain,
                                'phase_rad': freq.phase}
        report.text('0.5 V sines from 2 rad/s, 5 per decade; amplitude, phase and offset fitted '
                    'by linear least squares at the known frequency to the steady-state cycles '
                    'of input and output.')
        report.table(['w [rad/s]', 'gain [rpm/V]', 'phase [deg]'],
                     [[w, g * KW, math.degrees(p)] for w, g, p in
                      zip(freq.frequency, freq.gain, freq.phase)])
        report.figure(out / 'models' / 'figures' / 'bode.png',
                      'experimental Bode plot with the fitted first-order model')
    report.section('Q9', 'frequency-identified model and its step prediction')
    frequency_model = models.get('frequency')
    if frequency_model is not None:
        report.text(f'k = {frequency_model.k_rpm_per_volt:.5g} rpm/V, tau = '
                    f'{frequency_model.tau * 1e3:.4g} ms, delay '
                    f'{frequency_model.delay * 1e3:.3g} ms (the delay absorbs the fast '
                    'electrical pole and the sample-and-hold); compare with the step method '
                    'in Q6.')
    report.figure(out / 'models' / 'figures' / 'validation_frequency.png',
                  'frequency-method model versus the measured 2.5 V step')

    # ---- Q10-Q12 ------------------------------------------------------------------------
    gains_dir = out / 'gains' / 'figures'
    report.section('Q10', 'open-loop velocity step metrics (identified model)',
                   results=design_numbers['velocity_open_loop'])
    m = design_numbers['velocity_open_loop']
    report.text(f'Design model: k = {design.model.k:.5g} rad/s per V, tau = '
                f'{design.model.tau * 1e3:.4g} ms ({design.model.method}). Unit step: rise '
                f'{m["rise_time"] * 1e3:.3g} ms, settling {m["settling_time"] * 1e3:.3g} ms, '
                f'no overshoot.')
    vp = design_numbers['velocity_p']
    report.section('Q11', 'velocity P control', results=vp)
    report.text('Closed loop k Kp / (tau s + 1 + k Kp): one real pole at -(1 + Kp k)/tau, '
                'steady-state error 1/(1 + Kp k).')
    report.table(['Kp [V/rpm]', 'Kp [V s/rad]', 'closed-loop pole [rad/s]',
                  'steady-state error [%]', 'sampled loop: final error [%]',
                  'time saturated [%]'],
                 [[c['kp_rpm'], c['kp'], c['closed_loop_pole'], 100 * c['steady_state_error'],
                   100 * c['final_error'], 100 * c['saturated_fraction']] for c in vp['cases']])
    report.note(f'Sampled at {options.rate_hz:g} Hz the P loop is stable only for Kp < '
                f'{vp["stability_limit_rpm"]:.3g} V/rpm: Kp = 100 V/rpm becomes a +-2.5 V '
                'relay oscillation, unlike the continuous-time Simulink result.')
    report.figure(gains_dir / 'velocity_p_root_locus.png', 'root locus and error versus Kp')
    report.figure(gains_dir / 'velocity_p_saturation.png',
                  'Kp = 0.01 and 100 V/rpm with the +-2.5 V saturation: plant output and input')
    pi = design_numbers['velocity_pi']
    report.section('Q12', 'velocity PI design: overshoot < 3 %, settling < 0.5 s', results=pi)
    report.text(f'p = {pi["p"]:.4g} V s/rad, i = {pi["i"]:.4g} V/rad, setpoint weight b = '
                f'{pi["setpoint_weight"]:.3g}; meets the specification: {pi["meets_spec"]}.')
    report.text(f'Both closed-loop poles at -{pi["natural_frequency"]:.4g} rad/s, wn tau = '
                f'{pi["speed_ratio"]:.3g} (asked: {pi["requested_speed_ratio"]:.3g}): the '
                f"loop's dead time of {pi['dead_time'] * 1e3:.3g} ms (model delay, hold and "
                f'computation) leaves {pi["phase_margin_after_delay"]:.3g} deg of phase margin '
                f'at {pi["crossover_frequency"]:.4g} rad/s (at least '
                f'{pi["min_phase_margin"]:.3g} deg wanted).')
    report.table(['variant', 'rise [ms]', 'settling [ms]', 'overshoot [%]', 'undershoot [%]'],
                 [[name, v['rise_time'] * 1e3, v['settling_time'] * 1e3, v['overshoot'],
                   v['undershoot']] for name, v in pi['metrics'].items()])
    report.text(pi['undershoot'])
    report.figure(gains_dir / 'velocity_pi_step.png', 'PI step responses with and without b')

    # ---- Q13 ----------------------------------------------------------------------------
    step, sine = comparison['velocity_step'], comparison['velocity_sine']
    report.section('Q13', 'velocity PI on the rig versus simulation', results={
        'step_rig': step['rig_metrics'], 'step_simulation': step['simulation_metrics'],
        'step_setpoint_rad_per_s': VELOCITY_STEP, 'sine': VELOCITY_SINE,
        'sine_rms_difference_rad_per_s': sine['rms_difference']})
    report.table(METRIC_HEADER, [['rig', *_metrics_rows(step['rig_metrics'], scale=KW)],
                                 ['simulation',
                                  *_metrics_rows(step['simulation_metrics'], scale=KW)]])
    report.figure(_plot_comparison(step, figures / 'q13_velocity_step.png',
                                   title=f'velocity step to {VELOCITY_STEP * KW:.0f} rpm'),
                  'PI velocity step: rig and simulation')
    report.figure(_plot_comparison(sine, figures / 'q13_velocity_sine.png',
                                   title='velocity sinusoid'),
                  f'PI tracking a sinusoid (RMS rig - simulation '
                  f'{sine["rms_difference"] * KW:.3g} rpm)')

    # ---- Q14-Q18 ------------------------------------------------------------------------
    pos_p, pos_t = design_numbers['position_p'], design_numbers['position_tachometer']
    position_model = design.position.model
    report.section('Q14', 'position plant H(s) = G(s)/s', results={
        'k': design.model.k, 'tau': design.model.tau})
    report.text(f'H(s) = {design.model.k:.5g} / (s ({design.model.tau:.4g} s + 1)) rad per V: '
                'an integrator, so the open-loop step response is a ramp (no steady state).')
    report.section('Q15', 'position P control: root locus', results={
        'poles': pos_p['poles'], 'design_tau': position_model.tau,
        'dead_time': design.position.dead_time})
    k, tau = position_model.k, position_model.tau
    report.text(f"The design adds the loop's dead time ({design.position.dead_time * 1e3:.3g} "
                f'ms) to tau: tau = {tau * 1e3:.4g} ms, a lag of the same average residence '
                'time, so the rig overshoots by what the design says. Closed loop '
                f'k Kp / (tau s^2 + s + k Kp): the poles start at 0 and '
                f'{-1 / tau:.4g} rad/s, meet at {-0.5 / tau:.4g} rad/s for Kp = 1/(4 tau k) = '
                f'{1 / (4 * tau * k):.4g} V/rad and leave the real axis vertically: more gain '
                'gives a faster but less damped response, never instability (in continuous '
                'time).')
    report.figure(gains_dir / 'position_root_locus.png',
                  'root loci of P and P + tachometer feedback')
    report.section('Q16', 'Kp for 10 % overshoot', results=pos_p)
    report.text(f'zeta = {pos_p["damping"]:.4f} for 10 % overshoot; Kp = 1/(4 zeta^2 tau k) = '
                f'{pos_p["p"]:.4g} V/rad.')
    report.section('Q17', 'tachometer feedback Kd', results=pos_t)
    report.text(f'u = Kp (r - theta) - Kd w with Kp = {pos_t["p"]:.4g} V/rad, Kd = '
                f'{pos_t["d"]:.4g} V s/rad: same rise time, {pos_t["metrics"]["overshoot"]:.3g} '
                f'% overshoot instead of {pos_p["metrics"]["overshoot"]:.3g} %.')
    report.table(['design', 'rise [ms]', 'settling [ms]', 'overshoot [%]'],
                 [['P', pos_p['metrics']['rise_time'] * 1e3,
                   pos_p['metrics']['settling_time'] * 1e3, pos_p['metrics']['overshoot']],
                  ['P + tachometer', pos_t['metrics']['rise_time'] * 1e3,
                   pos_t['metrics']['settling_time'] * 1e3, pos_t['metrics']['overshoot']]])
    report.figure(gains_dir / 'position_step.png', 'designed position step responses')
    p_run, t_run = comparison['position_p'], comparison['position_tachometer']
    report.section('Q18', 'position control on the rig versus simulation', results={
        'step_rad': POSITION_STEP, 'p_rig': p_run['rig_metrics'],
        'p_simulation': p_run['simulation_metrics'], 'tachometer_rig': t_run['rig_metrics'],
        'tachometer_simulation': t_run['simulation_metrics']})
    deg = 180 / math.pi
    report.table(METRIC_HEADER, [
        ['P, rig', *_metrics_rows(p_run['rig_metrics'], scale=deg)],
        ['P, simulation', *_metrics_rows(p_run['simulation_metrics'], scale=deg)],
        ['P + Kd, rig', *_metrics_rows(t_run['rig_metrics'], scale=deg)],
        ['P + Kd, simulation', *_metrics_rows(t_run['simulation_metrics'], scale=deg)]])
    report.text('Friction and the dead zone leave a small steady-state position error on the '
                'rig that the linear simulation does not have, and damp the overshoot of a '
                'step this small (Coulomb friction is a fixed torque against the motion).')
    for name, entry, label in (('q18_position_p', p_run, 'P'),
                               ('q18_position_tachometer', t_run, 'P + tachometer feedback')):
        report.figure(_plot_comparison(entry, figures / f'{name}.png',
                                       title=f'position step {POSITION_STEP * deg:.0f} deg, '
                                             f'{label}'), f'{label}: rig and simulation')
    report.results['files'] = {
        'bags': sorted(str(p.relative_to(out)) for p in (out / 'bags').iterdir()),
        'models': sorted(str(p.relative_to(out)) for p in (out / 'models').glob('*.yaml')),
        'gains': sorted(str(p.relative_to(out)) for p in (out / 'gains').glob('*.yaml'))}
    report.results['run'] = {'backend': options.backend, 'preset': options.preset,
                             'rate_hz': options.rate_hz, 'quick': options.quick,
                             'lockstep': options.lockstep}
    return report.write()
