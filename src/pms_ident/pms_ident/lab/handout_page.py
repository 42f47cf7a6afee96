"""The lab report: the handout's sections Q1–Q18 laid out from the analysis (ROS-free).

Formatting only: every number comes computed from :mod:`pms_ident.lab.answers` and
:mod:`pms_ident.lab.analysis`; this module writes the text, tables and figures. Each
section answers its question as the handout asks it, in its order; where the project
goes further (the dead-time-aware design the rig needs, the other fits), that follows
under "On the real loop".
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure
import numpy as np

from pms_ident.identification.figures import plot_validation
from pms_ident.lab.experiments import POSITION_SINE, POSITION_STEP, VELOCITY_SINE, \
    VELOCITY_STEP
from pms_ident.lab.html_page import fmt, HtmlPage
from pms_ident.lab.options import LabOptions
from pms_ident.lab.rendering import InlineRenderer, Renderer
from pms_sim.first_order import RPM_PER_RAD_PER_S
from pms_sim.parameters import PRESETS

__all__ = ['write_handout_page']

KW = RPM_PER_RAD_PER_S
DEG = 180.0 / math.pi
LIMIT = 2.5  # the DAC range drawn on every plant-input plot [V]


def _save(figure: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    return path


def _limits(axes) -> None:
    for level in (LIMIT, -LIMIT):
        axes.axhline(level, color='r', lw=0.8, ls=':',
                     label='±2.5 V limit' if level > 0 else None)


def _plot_comparison(entry: dict[str, Any], path: Path, *, title: str,
                     zoom: float | None) -> Path:
    """Rig vs simulation: output on top, plant input below, over ``zoom`` [s] (None: all)."""
    scale, unit = (KW, 'rpm') if entry['loop'] == 'velocity' else (DEG, 'deg')
    figure = Figure(figsize=(8, 5.5))
    top, bottom = figure.subplots(2, 1, sharex=True)
    t = entry['t'] * 1e3
    top.plot(t, entry['setpoint'] * scale, 'k:', label='setpoint')
    top.plot(t, entry['rig'] * scale, label='rig (bag, raw samples)')
    top.plot(t, entry['simulation'] * scale, '--', label='simulation: identified model')
    top.plot(t, entry['simulation_dead_time'] * scale, '-.', lw=0.9,
             label=f"simulation with the loop's {entry['dead_time'] * 1e3:.3g} ms dead time")
    top.set(ylabel=f'{entry["loop"]} [{unit}]', title=title)
    bottom.plot(t, entry['rig_voltage'], label='rig: applied voltage')
    bottom.plot(t, entry['simulation_voltage'], '--', label='simulation: controller output')
    _limits(bottom)
    bottom.set(ylabel='plant input u [V]', xlabel='time [ms]', ylim=(-2.9, 2.9))
    if zoom is not None:
        bottom.set_xlim(0.0, zoom * 1e3)
    for axes in (top, bottom):
        axes.grid(True, alpha=0.4)
        axes.legend(loc='best', fontsize='small')
    return _save(figure, path)


def _fit_rows(identification, validations: dict) -> list[list[Any]]:
    """Return a row per identification method: k, τ, delay and its fits (Q7, Q9 tables)."""
    rows = []
    for method in identification.methods:
        model = method.model
        rows.append([method.method, model.k_rpm_per_volt if model else method.error,
                     model.tau * 1e3 if model else None, model.delay * 1e3 if model else None,
                     validations[method.method].fit_percent
                     if method.method in validations else None,
                     method.record.fit_percent if method.record is not None else None])
    return rows


def _plot_open_loop(curve: dict, path: Path, *, scale: float = 1.0, ylabel: str, title: str,
                    zoom: float) -> Path:
    """Plot a step response (``curve`` t, y; y times ``scale``) and its transient zoomed."""
    t, y = curve['t'], curve['y'] * scale
    figure = Figure(figsize=(9, 3.8))
    whole, detail = figure.subplots(1, 2)
    whole.plot(t, y, label='step response (1 V step)')
    whole.set(xlabel='time [s]', ylabel=ylabel, title=title, xlim=(0, t[-1]))
    inside = t <= zoom
    detail.plot(t[inside] * 1e3, y[inside], label='transient, zoomed')
    detail.set(xlabel='time [ms]', ylabel=ylabel, title=f'first {zoom * 1e3:g} ms')
    for axes in (whole, detail):
        axes.grid(True, alpha=0.4)
        axes.legend(loc='lower right')
    return _save(figure, path)


def _plot_q4(curves: dict, path: Path) -> Path:
    figure = Figure(figsize=(7, 4))
    axes = figure.subplots()
    t = curves['t'] * 1e3
    axes.plot(t, curves['second_order'], label='second-order model G(s) (Table 1)')
    axes.plot(t, curves['first_order'], '--', label='first-order approximation')
    axes.set(xlabel='time [ms]', ylabel='speed [rpm]', title='Q4: 2.5 V step',
             xlim=(0, t[-1]))
    axes.grid(True, alpha=0.4)
    axes.legend(loc='lower right')
    return _save(figure, path)


def _plot_q12(curves: dict, path: Path, *, setpoint_rpm: float) -> Path:
    t, y, u = curves['t'], curves['y'] * setpoint_rpm, curves['u'] * setpoint_rpm / KW
    figure = Figure(figsize=(9, 6))
    (whole, detail), (_, voltage) = figure.subplots(2, 2)
    figure.delaxes(_)
    whole.plot(t, y, label=f'speed, {setpoint_rpm:g} rpm setpoint step')
    whole.set(xlabel='time [s]', ylabel='speed [rpm]', title='Q12: PI step, 0-4 s',
              xlim=(0, t[-1]))
    inside = t <= 0.15
    detail.plot(t[inside] * 1e3, y[inside], label='speed (zoomed)')
    detail.axhline(setpoint_rpm * 1.03, color='r', ls=':', label='3 % overshoot')
    detail.axhspan(0.98 * setpoint_rpm, 1.02 * setpoint_rpm, color='g', alpha=0.15,
                   label='2 % band')
    detail.set(xlabel='time [ms]', ylabel='speed [rpm]', title='transient')
    voltage.plot(t[inside] * 1e3, u[inside], label='plant input u')
    _limits(voltage)
    voltage.set(xlabel='time [ms]', ylabel='plant input u [V]')
    for axes in (whole, detail, voltage):
        axes.grid(True, alpha=0.4)
        axes.legend(loc='best', fontsize='small')
    return _save(figure, path)


def _plot_locus(curves: dict, path: Path, *, gain_name: str, unit: str, title: str,
                start_label: str) -> Path:
    figure = Figure(figsize=(7, 5.5))
    axes = figure.subplots()
    locus = curves['locus']
    for branch in range(locus.shape[1]):
        axes.plot(locus[:, branch].real, locus[:, branch].imag, color='C0',
                  label=f'closed-loop poles as {gain_name} varies' if branch == 0 else None)
    axes.plot(locus[0].real, locus[0].imag, 'o', color='k', mfc='none', label=start_label)
    poles = curves['poles']
    axes.plot(poles.real, poles.imag, 'x', ms=11, mew=2, color='C3',
              label=f'design: zeta = {curves["zeta"]:.3f}')
    if 'p_poles' in curves:
        axes.plot(curves['p_poles'].real, curves['p_poles'].imag, '+', ms=11, mew=2,
                  color='C2', label='Q16 P poles (Kd = 0)')
    reach = 2.5 * float(np.max(np.abs(poles)))
    angle = math.acos(curves['zeta'])
    axes.plot([-reach * math.cos(angle), 0, -reach * math.cos(angle)],
              [reach * math.sin(angle), 0, -reach * math.sin(angle)], ':', color='gray',
              label='constant-damping rays')
    axes.set(xlim=(-reach, 0.15 * reach), ylim=(-reach, reach), xlabel='Re s [rad/s]',
             ylabel='Im s [rad/s]', title=title)
    axes.grid(True, alpha=0.4)
    axes.legend(loc='lower left', fontsize='small')
    return _save(figure, path)


def _plot_q17_steps(curves: dict, path: Path) -> Path:
    figure = Figure(figsize=(8, 5.5))
    top, bottom = figure.subplots(2, 1, sharex=True)
    t = curves['t'] * 1e3
    for label, outputs in curves['responses'].items():
        top.plot(t, outputs[0, 0] * POSITION_STEP * DEG, label=label)
        bottom.plot(t, outputs[1, 0] * POSITION_STEP, label=label)
    top.axhline(POSITION_STEP * DEG, color='k', ls=':', label='setpoint 90 deg')
    top.set(ylabel='angle [deg]', title='Q16 P and Q17 P + Kd: 90 deg step (identified model)')
    _limits(bottom)
    bottom.set(xlabel='time [ms]', ylabel='plant input u [V] (linear, unclamped)',
               xlim=(0, min(t[-1], 250.0)))
    for axes in (top, bottom):
        axes.grid(True, alpha=0.4)
        axes.legend(loc='best', fontsize='small')
    return _save(figure, path)


def _v(entry: dict[str, Any]) -> Any:
    return entry['value']


def _stepinfo_table(page: HtmlPage, info: dict[str, Any], *, output_unit: str,
                    scale: float = 1.0) -> None:
    rows = []
    for key, item in info.items():
        value, unit = item['value'], item['unit']
        if unit == 'output':
            value, unit = (None if value is None else value * scale), output_unit
        elif unit == 's' and value is not None:
            value, unit = value * 1e3, 'ms'
        rows.append([key, value, unit])
    page.table(['stepinfo', 'value', 'unit'], rows)


METRIC_HEADER = ['', 'rise 10-90 % [ms]', 'settling 2 % of setpoint [ms]',
                 'overshoot of setpoint [%]', 'final value', 'steady-state error [%]',
                 'peak |u| [V]']


def _metric_row(name: str, metrics: dict[str, float], scale: float) -> list[Any]:
    return [name, metrics['rise_time'] * 1e3, metrics['settling_time'] * 1e3,
            metrics['overshoot'], metrics['final_value'] * scale,
            100 * metrics['steady_state_error'], metrics.get('peak_voltage', math.nan)]


def _tf_text(num: list[float], den: list[float], variable: str = 's') -> str:
    def poly(coefficients: list[float]) -> str:
        order = len(coefficients) - 1
        terms = []
        for power, value in zip(range(order, -1, -1), coefficients):
            if value == 0.0:
                continue
            s = '' if power == 0 else (variable if power == 1 else f'{variable}²')
            terms.append(s if (s and value == 1.0) else f'{fmt(value)} {s}'.strip())
        return ' + '.join(terms)
    return f'{poly(num)} / ({poly(den)})'


def write_handout_page(options: LabOptions, *, results: dict[str, Any], curves: dict,
                       open_loop: dict, program, identification, agreement: dict,
                       table1: dict, design, design_numbers: dict,
                       comparison: dict[str, Any],
                       renderer: InlineRenderer | Renderer = InlineRenderer()) -> Path:
    """Write ``index.html`` and ``results.json`` into the output directory.

    The figures are drawn by ``renderer``, and the page is written once every figure it
    has queued (the lab's earlier ones too) is on disk.
    """
    def draw(function, subject, path: Path, **options) -> Path:
        renderer.draw(function, subject, path, **options)
        return path

    out = options.output
    figures = out / 'figures'
    ident_figures = out / 'models' / 'figures'
    gains_figures = out / 'gains' / 'figures'
    page = HtmlPage(title='MEM01 DC-motor servomechanism: lab report', directory=out)
    rig = (f'the virtual PMS (preset {options.preset}, lockstep)' if options.lockstep
           else f'the {options.backend} backend ({options.serial_port}, realtime)')
    effects = PRESETS[options.preset].effects  # what the simulated rig models
    models = identification.models
    steps = program.step

    # ---- Q1-Q4 modelling -------------------------------------------------------------------
    q = results['Q1']
    page.section('Q1', 'the motor model in state-space form, x = [ω i]ᵀ, y = ω', results=q,
                 group=True)
    page.text(f'Run on {rig} at {options.rate_hz:g} Hz; every experiment below ran as '
              'separate ROS 2 processes (driver, recorder, experiment, identifier, '
              'controllers) and was recorded as a rosbag2 MCAP bag in bags/.')
    page.text('From (3) J dω/dt = −d ω + Kt i and (5) u = L di/dt + R i + Kb ω, with the motor '
              'voltage u as input:')
    page.equation('dx/dt = A x + B u,   y = C x + D u,   x = [ω  i]ᵀ\n'
                  'A = [ −d/J    Kt/J ]      B = [  0  ]      C = [ 1  0 ],   D = 0\n'
                  '    [ −Kb/L   −R/L ]          [ 1/L ]')
    a, b = _v(q['A']), _v(q['B'])
    page.text('With Table 1 (SI units: ω in rad/s, i in A, u in V):')
    page.table(['', 'column 1', 'column 2', 'unit'],
               [['A row 1 (dω/dt)', a[0][0], a[0][1], '1/s, rad/(s² A)'],
                ['A row 2 (di/dt)', a[1][0], a[1][1], 'A/rad, 1/s'],
                ['B', b[0][0], b[1][0], 'rad/(s² V), A/(V s)'], ['C', 1, 0, '']])

    q = results['Q2']
    page.section('Q2', 'transfer function G(s) = Y(s)/U(s), its order, the units', results=q)
    page.equation('G(s) = Ω(s)/U(s) = Kt / ((J s + d)(L s + R) + Kt Kb)\n'
                  '     = Kt / (J L s² + (J R + d L) s + (d R + Kt Kb))\n'
                  f'     = {_tf_text(_v(q["numerator"]), _v(q["denominator"]))}   [rad/s per V]')
    page.answer('Order of the transfer function:', 'second order (two poles, no zeros).')
    page.answer('Units:', 'input u, the motor voltage, in V; output y = ω in rad/s.')

    q = results['Q3']
    page.section('Q3', 'G(s) with k_a and k_ω, with Table 1; its poles', results=q)
    page.text(f'k_a = 24/2.5 = {fmt(_v(q["ka"]))} multiplies the input (DAC voltage → motor '
              f'voltage), k_ω = 60/(2π) = {fmt(_v(q["kw"]))} rpm per rad/s the output:')
    page.equation('G_lab(s) = k_ω G(s) k_a = k_ω k_a Kt / (J L s² + (J R + d L) s + d R + Kt Kb)\n'
                  f'         = {_tf_text(_v(q["numerator"]), _v(q["denominator"]))}   '
                  '[rpm per V at the DAC]')
    poles = _v(q['poles'])
    page.answer('Poles:', f's = {fmt(poles[0])} rad/s and s = {fmt(poles[1])} rad/s (both real, '
                f'in the left half plane); DC gain {fmt(_v(q["dc_gain"]))} rpm/V.')

    q = results['Q4']
    page.section('Q4', 'first-order approximation: why, DC gain and time constant, 2.5 V step',
                 results=q)
    page.equation(f'G₁(s) = k / (τ s + 1),   k = G_lab(0) = {fmt(_v(q["k"]))} rpm/V '
                  f'({fmt(_v(q["k_si"]))} rad/s per V),   τ = −1/p_slow = '
                  f'{fmt(_v(q["tau"]) * 1e3)} ms')
    page.text(f'Why this is possible: the electrical pole is {fmt(_v(q["pole_ratio"]))} times '
              'faster than the mechanical one (L/R = 1.04 ms against J R/(Kt Kb) ≈ 11 ms), so '
              'the current settles before the speed has moved much; keeping the slow pole and '
              'the DC gain keeps the step response except its first millisecond.')
    page.figure(draw(_plot_q4, curves['Q4'], figures / 'q4_step_responses.png'),
                'Q4: step responses of G(s) and of its first-order approximation, 2.5 V '
                f'(steady state {fmt(_v(q["steady_state"]))} rpm for both)')
    t63 = _v(q['time_to_63_percent'])
    page.answer('Does the result justify the approximation?',
                f'{"Yes" if q["justified"] else "No"}: same steady state; 63.2 % of it is '
                f'reached at {fmt(t63[0] * 1e3)} ms (second order) and {fmt(t63[1] * 1e3)} ms '
                f'(first order); the largest difference, {fmt(_v(q["largest_difference"]))} % '
                f'of the steady state, is at t = {fmt(_v(q["largest_difference_time"]) * 1e3)} '
                'ms, where the second-order model starts with zero slope.')

    # ---- Q5-Q9 identification --------------------------------------------------------------
    validations = table1.get('validations', {})
    offsets = table1.get('offsets', {})
    q5 = {'measured_steady_state': {'value': table1.get('measured_steady_state'),
                                    'unit': 'rad/s'},
          'table1_fit': {'value': validations['table1'].fit_percent if validations else None,
                         'unit': '% (NRMSE)'},
          'table1_rmse': {'value': validations['table1'].rmse if validations else None,
                          'unit': 'rad/s'},
          'table1_steady_state_offset': {'value': offsets.get('table1'), 'unit': '%'},
          'experiment': validations['table1'].experiment if validations else '',
          'step_amplitudes': {'value': list(steps.amplitudes), 'unit': 'V'},
          'bag': str(open_loop['bag'])}
    page.section('Q5', 'measured 2.5 V step against the Table-1 first-order model', results=q5,
                 group=True)
    amplitudes = ', '.join(f'{amplitude:g}' for amplitude in steps.amplitudes)
    page.text(f'The experiment node ran steps of {amplitudes} V'
              f'{" (and their negatives)" if steps.both_signs else ""} on {rig}; the 2.5 V '
              'step is the one compared here (and held out of the identification below).')
    if validations:
        page.figure(draw(plot_validation, validations['table1'], figures / 'q5_table1_step.png'),
                    'Q5: measured 2.5 V step and the prediction of the Table-1 first-order '
                    'model (simulated on the measured input)')
        page.answer('How well does the model match?',
                    f'NRMSE fit {fmt(_v(q5["table1_fit"]))} % (RMSE '
                    f'{fmt(_v(q5["table1_rmse"]) * KW)} rpm): the shape (time constant) '
                    'matches, the steady state of the model is '
                    f'{fmt(offsets["table1"])} % above the measured one. The rig settles '
                    'lower than Table 1 says: at '
                    f'2.5 V the servo amplifier asks 2.5 × 9.6 = 24 V and clips at '
                    f'{fmt(effects.amplifier_limit)} V (−4 %), Coulomb friction '
                    f'({fmt(effects.coulomb_friction * 1e3)} mN m) and the '
                    f'{fmt(effects.dead_zone * 1e3)} mV dead zone take a little more, while '
                    f'the tachometer reads {fmt(effects.tach_gain_error * 100)} % high.')

    step_id = identification.steps
    q6 = {name: {'k': {'value': m.k, 'unit': 'rad/s per V'},
                 'k_rpm': {'value': m.k_rpm_per_volt, 'unit': 'rpm/V'},
                 'tau': {'value': m.tau, 'unit': 's'}, 'delay': {'value': m.delay, 'unit': 's'},
                 'method': m.tau_definition} for name, m in models.items()}
    page.section('Q6', 'y(t) and ln((y_ss − y)/y_ss) versus t; k, τ; the identified G(s)',
                 results={'models': q6,
                          'samples': {'value': int(identification.t.size), 'unit': 'samples'},
                          'segments': {'value': len(identification.segments),
                                       'unit': 'segments'},
                          'identifier_node_summary': open_loop['identifier_summary'],
                          'node_vs_offline_relative_difference': {
                              name: {'value': value, 'unit': '1 (relative)'}
                              for name, value in agreement.items()}})
    if step_id is not None:
        first = step_id.steps[0].segment.index
        page.figure(ident_figures / f'step_segment{first}.png',
                    'Q6: y(t) of a step with the fitted first-order response')
        page.figure(ident_figures / f'step_segment{first}_log.png',
                    'Q6: ln((y_ss − y(t))/y_ss) versus t and its least-squares line '
                    '(slope −1/τ)')
        page.text('k = y_ss / A and τ from the slope, per step (the 2.5 V step is held out):')
        page.table(['segment', 'A [V]', 'y_ss [rpm]', 'k [rpm/V]', 'τ [ms]', 'τ stderr [ms]'],
                   [[s.segment.index, s.amplitude, s.y_ss * KW, s.k * KW, s.tau * 1e3,
                     s.tau_stderr * 1e3] for s in step_id.steps])
    if 'step' in models:
        m = models['step']
        page.equation(f'G(s) = k / (τ s + 1) = {fmt(m.k_rpm_per_volt)} / ({fmt(m.tau)} s + 1) '
                      f'rpm/V  =  {fmt(m.k)} / ({fmt(m.tau)} s + 1) rad/s per V   '
                      '(log-slope method, all steps)')
    page.text(f'The identifier node (live, over DDS) said: {open_loop["identifier_summary"]}; '
              'offline identification of the same bag agrees to ' + ', '.join(
                  f'{name} {value:.1e}' for name, value in agreement.items()) + ' (relative).')

    page.section('Q7', 'identified model against the measured 2.5 V step',
                 results={name: {'fit': {'value': v.fit_percent, 'unit': '% (NRMSE)'},
                                 'rmse': {'value': v.rmse, 'unit': 'rad/s'},
                                 'steady_state_offset': {'value': offsets[name], 'unit': '%'}}
                          for name, v in validations.items() if name != 'table1'})
    page.figure(ident_figures / 'validation_step.png',
                'Q7: measured 2.5 V step and the prediction of the identified (log-slope) '
                'model')
    if 'step' in validations:
        page.answer('How well does the identified model match?',
                    f'NRMSE fit {fmt(validations["step"].fit_percent)} %; its steady state is '
                    f'{fmt(offsets["step"])} % above the measured one. The offset is the rig, '
                    'not the fit: k was identified on the '
                    f'{", ".join(f"{a:g}" for a in steps.amplitudes if abs(a) < 2.5)} V steps, '
                    'where the amplifier does not clip; at 2.5 V it clips at '
                    f'{fmt(effects.amplifier_limit)} V of the 24 V asked, so the 2.5 V step '
                    'settles lower than any linear model of the smaller steps predicts.')
    page.heading('On the real loop: the other fits', real_loop=True)
    page.text("Beside the handout's log-slope method: a least-squares step fit with dead time "
              '(step_nonlinear), the frequency fit, and output_error, which fits k, τ, the dead '
              'time and the initial output of k e^(−sθ)/(τ s + 1) to the whole recording by '
              'simulating the recorded input (any excitation: the same fit identifies a '
              'third-party recording with no segment marks).')
    page.table(['method', 'k [rpm/V]', 'τ [ms]', 'delay [ms]', 'fit on 2.5 V step [%]',
                'fit on the whole record [%]'], _fit_rows(identification, validations))
    if identification.recommended:
        page.note(f'Recommended: {identification.recommended} ({identification.recommendation}).')

    freq = identification.frequency
    q8 = ({'frequency': {'value': freq.frequency, 'unit': 'rad/s'},
           'gain': {'value': freq.gain * KW, 'unit': 'rpm/V'},
           'phase': {'value': np.degrees(freq.phase), 'unit': 'deg'}}
          if freq is not None else {})
    frequency_model = models.get('frequency')
    if frequency_model is not None:
        q8['model'] = q6['frequency']
    page.section('Q8', 'experimental Bode plot; the identified G(s)', results=q8)
    if freq is not None:
        sine = program.sine
        page.text(f'{fmt(sine.amplitude)} V sines from {fmt(sine.start_frequency)} rad/s, '
                  f'{sine.per_decade} per decade; amplitude, phase and offset fitted to the '
                  'steady-state cycles of input and output (eq. 12); gain = A_out/A_in, phase '
                  '= φ_out − φ_in (eq. 13).')
        page.figure(ident_figures / 'bode.png',
                    'Q8: experimental Bode plot with the fitted first-order model')
        page.table(['ω [rad/s]', 'gain [rpm/V]', 'phase [deg]'],
                   [[w, g * KW, math.degrees(p)]
                    for w, g, p in zip(freq.frequency, freq.gain, freq.phase)])
    if frequency_model is not None:
        m = frequency_model
        page.equation(f'G(s) = {fmt(m.k_rpm_per_volt)} / ({fmt(m.tau)} s + 1) rpm/V   '
                      f'(fit of the Bode points; with a dead time of {fmt(m.delay * 1e3)} ms '
                      'that absorbs the electrical pole and the sample-and-hold)')

    page.section('Q9', 'frequency-identified model against the measured 2.5 V step',
                 results=({'fit': {'value': validations['frequency'].fit_percent,
                                   'unit': '% (NRMSE)'},
                           'steady_state_offset': {'value': offsets['frequency'], 'unit': '%'}}
                          if 'frequency' in validations else {}))
    page.figure(ident_figures / 'validation_frequency.png',
                'Q9: measured 2.5 V step and the prediction of the frequency-identified model')
    if 'frequency' in validations and 'step' in models and frequency_model is not None:
        page.answer('How well does it match?',
                    f'NRMSE fit {fmt(validations["frequency"].fit_percent)} %, steady state '
                    f'{fmt(offsets["frequency"])} % off. Its k '
                    f'({fmt(frequency_model.k_rpm_per_volt)} '
                    f'rpm/V) is below the step k ({fmt(models["step"].k_rpm_per_volt)} rpm/V): '
                    f'a zero-offset {fmt(program.sine.amplitude)} V sine crosses zero every half '
                    'period, where the '
                    f'{fmt(effects.dead_zone * 1e3)} mV dead zone and the Coulomb friction (which '
                    'changes sign with the motion) take a larger share of the fundamental than '
                    'they take of a steady step.')

    if 'frequency' in validations:
        page.heading('On the real loop: every identified model on the same step', real_loop=True)
        page.table(['method', 'k [rpm/V]', 'τ [ms]', 'delay [ms]', 'fit on 2.5 V step [%]',
                    'fit on the whole record [%]'], _fit_rows(identification, validations))

    # ---- Q10-Q13 velocity control ----------------------------------------------------------
    q = results['Q10']
    page.section('Q10', 'open-loop step response 0 ≤ t ≤ 2 s and its stepinfo', results=q,
                 group=True)
    m = q['model']
    page.text(f'The identified model of Section 5.1 (least-squares step fit, {m["method"]}; its '
              f'dead time is left to "on the real loop"): G(s) = {fmt(_v(m["k_rpm"]))} / '
              f'({fmt(_v(m["tau"]))} s + 1) rpm/V. Unit (1 V) step:')
    page.figure(draw(_plot_open_loop, curves['Q10'], figures / 'q10_open_loop_step.png',
                     scale=KW, ylabel='speed [rpm]', title='Q10: open-loop step, 0-2 s',
                     zoom=0.1), 'Q10: open-loop speed step response, 0-2 s and '
                'its first 100 ms')
    _stepinfo_table(page, q['stepinfo'], output_unit='rpm', scale=KW)

    q = results['Q11']
    page.section('Q11', 'P control: root locus, steady-state error, Kp = 0.01 and 100',
                 results=q)
    page.figure(gains_figures / 'velocity_p_root_locus.png',
                'Q11: the closed-loop pole −(1 + Kp k)/τ as a function of Kp (it moves along '
                'the negative real axis) and the steady-state error')
    page.equation('closed loop: Kp k / (τ s + 1 + Kp k),   pole s = −(1 + Kp k)/τ\n'
                  'e_ss = lim s→0 s · 1/(1 + Kp G(s)) · 1/s = 1 / (1 + Kp k)   (of the setpoint)')
    page.answer('Zero steady-state error guaranteed?', 'No: e_ss = 1/(1 + Kp k) > 0 for every '
                'finite Kp.')
    page.answer('How to reduce it?', q['reduce_error_by'] + '.')
    page.answer('Could a smaller error destabilise the loop?',
                'No, not the continuous-time loop: its single pole only moves further left. '
                f'(The sampled loop at {options.rate_hz:g} Hz does go unstable above Kp = '
                f'{fmt(_v(q["sampled_loop_stability_limit"]))} V/rpm.)')
    page.answer('Could it drive the loop into saturation?',
                'Yes: u(0⁺) = Kp · r, so a large Kp asks more than ±2.5 V at the step.')
    page.figure(gains_figures / 'velocity_p_saturation.png',
                f'Q11: Kp = 0.01 and 100 V/rpm, {fmt(_v(q["setpoint"]))} rpm step, with the ±2.5 '
                'V limit: plant output (top) and plant input (bottom)')
    page.table(['Kp [V/rpm]', 'closed-loop pole [rad/s]', 'e_ss linear [%]',
                'clamped loop: final error [%]', 'time saturated [%]'],
               [[_v(c['kp']), _v(c['closed_loop_pole']), _v(c['steady_state_error']),
                 _v(c['clamped_final_error']), _v(c['time_saturated'])] for c in q['cases']])

    q = results['Q12']
    page.section('Q12', 'PI control: steady-state error; overshoot < 3 %, settling < 0.5 s; '
                 'step 0 ≤ t ≤ 4 s; undershoot', results=q)
    page.equation('e_ss = lim s→0 1 / (1 + (Kp + Ki/s) G(s)) = lim s→0 s (τ s + 1) / '
                  '(s (τ s + 1) + k (Kp s + Ki)) = 0')
    page.answer('Zero steady-state error guaranteed?', 'Yes (the integrator), for any stable '
                'Kp, Ki > 0.')
    page.text(f'Choice: Ki/Kp = 1/τ puts the PI zero on the plant pole, leaving the first-order '
              f'closed loop 1/(τ s/(k Kp) + 1); Kp = 1/k gives it the time constant τ: '
              f'Kp = {fmt(_v(q["kp"]))} V s/rad ({fmt(_v(q["kp_rpm"]))} V/rpm), '
              f'Ki = {fmt(_v(q["ki"]))} V/rad ({fmt(_v(q["ki_rpm"]))} V/(rpm s)).')
    page.figure(draw(_plot_q12, curves['Q12'], figures / 'q12_pi_step.png',
                     setpoint_rpm=VELOCITY_STEP * KW),
                'Q12: PI closed-loop step over 0-4 s, its transient, and the plant input')
    page.text('The plant input jumps to r/k and stays there: with the zero on the plant pole '
              'the PI exactly inverts the lag (u = (r/k)(e^(−t/τ) + 1 − e^(−t/τ))), far from '
              'the ±2.5 V limit for this step.')
    _stepinfo_table(page, q['stepinfo'], output_unit='per unit of the step')
    page.answer('Meets overshoot < 3 % and settling < 0.5 s?', 'yes' if q['meets_spec'] else 'no')
    page.answer('Does the step response undershoot?',
                ('Yes. ' if q['undershoots'] else 'No. ') + q['undershoot_explanation'])
    pi_real = design_numbers['velocity_pi']
    page.heading('On the real loop: the dead-time-aware PI', real_loop=True)
    page.text(f"The project's design for the rig (gains/velocity_controller.yaml) places a "
              f'double pole at −{fmt(pi_real["natural_frequency"])} rad/s (wn τ = '
              f'{fmt(pi_real["speed_ratio"])}, lowered from '
              f'{fmt(pi_real["requested_speed_ratio"])}'
              f' until the loop\'s {fmt(pi_real["dead_time"] * 1e3)} ms dead time leaves '
              f'{fmt(pi_real["phase_margin_after_delay"])}° of phase margin) and weights the '
              f'setpoint by b = {fmt(pi_real["setpoint_weight"])}: p = {fmt(pi_real["p"])} '
              'V s/rad, '
              f'i = {fmt(pi_real["i"])} V/rad.')
    page.figure(gains_figures / 'velocity_pi_step.png',
                'On the real loop: the dead-time-aware PI with b = 1, the chosen b and b = 0')

    step, sine = comparison['velocity_step'], comparison['velocity_sine']
    page.section('Q13', 'the PI on the rig: step (step) and sinusoid (lsim) against simulation',
                 results=_comparison_results(step, sine, VELOCITY_STEP, VELOCITY_SINE, 'rad/s'))
    page.text(f'The Q12 PI (Kp = {fmt(step["gains"]["p"])} V s/rad, Ki = '
              f'{fmt(step["gains"]["i"])} V/rad, b = 1) ran as the velocity_controller node on '
              f'{rig}. The simulation is the identified model in the same loop (MATLAB step / '
              'lsim); metrics are of the raw samples against the setpoint.')
    page.figure(draw(_plot_comparison, step, figures / 'q13_velocity_step.png',
                     title=f'Q13: velocity step to {VELOCITY_STEP * KW:.0f} rpm',
                     zoom=0.15),
                'Q13: PI velocity step, rig and simulation, first 150 ms')
    page.table(METRIC_HEADER, [
        _metric_row('rig (raw)', step['rig_metrics'], KW),
        _metric_row('rig, 5 ms moving average', step['rig_metrics_smoothed'], KW),
        _metric_row('simulation', step['simulation_metrics'], KW)])
    page.note('Raw rig settling is n/a when the tachometer noise (0.5 rad/s rms) and ripple '
              f'({fmt(effects.tach_ripple * 100)} %) keep leaving the ±2 % band; the second row, '
              'smoothed over one ripple period (5 ms), is shown beside it, not instead. The '
              f'rig settles about {fmt(effects.tach_gain_error * 100)} % low in true speed: the '
              'tachometer, which the loop regulates, reads high.')
    page.figure(draw(_plot_comparison, sine, figures / 'q13_velocity_sine.png',
                     title='Q13: velocity sinusoid (lsim)', zoom=None),
                f'Q13: PI tracking a {fmt(VELOCITY_SINE["frequency"])} rad/s sinusoid; '
                f'RMS rig − simulation {fmt(sine["rms_difference"] * KW)} rpm')
    page.text(f'Amplitude over the last period (half the peak-to-peak of raw samples, so the '
              "rig's includes its noise): setpoint "
              f'{fmt(sine["setpoint_amplitude"] * KW)} rpm, rig '
              f'{fmt(sine["rig_amplitude"] * KW)} rpm, simulation '
              f'{fmt(sine["simulation_amplitude"] * KW)} rpm.')

    # ---- Q14-Q18 position control ----------------------------------------------------------
    q = results['Q14']
    page.section('Q14', 'the position model H(s)', results=q, group=True)
    page.equation('θ = ω/s  ⇒  H(s) = Θ(s)/U(s) = G(s)/s = k / (s (τ s + 1))\n'
                  f'     = {fmt(_v(q["model"]["k"]))} / (s ({fmt(_v(q["model"]["tau"]))} s + 1)) '
                  'rad per V   (poles 0 and −1/τ = '
                  f'{fmt(_v(q["poles"])[1])} rad/s)')

    q = results['Q15']
    page.section('Q15', 'open-loop position step 0 ≤ t ≤ 2 s and its stepinfo', results=q)
    page.figure(draw(_plot_open_loop, curves['Q15'], figures / 'q15_open_loop_position.png',
                     ylabel='angle [rad]', title='Q15: open-loop position step', zoom=0.1),
                'Q15: angle after a 1 V step, 0-2 s: a ramp of '
                f'slope k = {fmt(_v(q["final_slope"]))} rad/s after the τ lag')
    page.text('stepinfo of H(s) itself (python-control step_info, as MATLAB stepinfo):')
    _stepinfo_table(page, q['stepinfo_of_system'], output_unit='rad')
    page.text('stepinfo of the 0-2 s record, taking y(2 s) as the "final value":')
    _stepinfo_table(page, q['stepinfo_of_horizon'], output_unit='rad')
    page.note('The response is a ramp: H(s) has a pole at s = 0, so there is no steady state '
              '(the final value theorem gives ∞). stepinfo of the system therefore returns no '
              'numbers (NaN: n/a). Forced onto the 2 s record, it only measures the horizon: '
              'rise time ≈ 0.8 × 2 s, settling near the end, peak at t = 2 s, none of which '
              'describes the plant.')

    q = results['Q16']
    page.section('Q16', 'P control: root locus, steady-state error, Kp for 10 % overshoot',
                 results=q)
    page.figure(draw(_plot_locus, curves['Q16'], figures / 'q16_root_locus.png', gain_name='Kp',
                     unit='V/rad', title='Q16: root locus of Kp H(s)',
                     start_label='open-loop poles (Kp → 0)'),
                'Q16: closed-loop poles of k Kp / (τ s² + s + k Kp) as Kp grows')
    page.equation('closed loop: k Kp / (τ s² + s + k Kp),   e_ss = lim s→0 1/(1 + Kp H(s)) '
                  '= lim s→0 s (τ s + 1) / (s (τ s + 1) + k Kp) = 0')
    page.answer('Zero steady-state error guaranteed?', 'Yes: H(s) has an integrator (type 1), '
                'for any Kp > 0 (on the rig, friction leaves a small error; see Q18).')
    page.equation(f'10 % overshoot ⇒ ζ = −ln 0.1 / √(π² + ln² 0.1) = {fmt(_v(q["zeta"]))};  '
                  f'2 ζ ωn = 1/τ, ωn² = k Kp/τ  ⇒  Kp = 1/(4 ζ² k τ) = {fmt(_v(q["kp"]))} V/rad')
    mt = q['metrics']
    page.text(f'Check (identified model): overshoot {fmt(_v(mt["overshoot"]))} %, rise '
              f'{fmt(_v(mt["rise_time"]) * 1e3)} ms, settling '
              f'{fmt(_v(mt["settling_time"]) * 1e3)} '
              'ms.')

    q = results['Q17']
    page.section('Q17', 'tachometer feedback Kd by root locus, keeping the Kp of Q16',
                 results=q)
    page.equation('u = Kp (r − θ) − Kd ω  ⇒  τ s² + (1 + k Kd) s + k Kp = 0\n'
                  '⇔  1 + Kd · (k/τ) s / (s² + s/τ + k Kp/τ) = 0   (root locus in Kd, Kp fixed)')
    page.figure(draw(_plot_locus, curves['Q17'], figures / 'q17_root_locus_kd.png', gain_name='Kd',
                     unit='V s/rad', title=f'Q17: root locus in Kd at Kp = '
                     f'{fmt(_v(q["kp"]))} V/rad', start_label='Kd = 0 (the Q16 poles)'),
                'Q17: the poles move on the circle |s| = ωn = √(k Kp/τ) toward the real axis '
                'as Kd grows: more damping at the same ωn')
    mp = q['metrics_p']
    page.text(f'Kd = (2 ζ √(τ k Kp) − 1)/k = {fmt(_v(q["kd"]))} V s/rad for ζ = '
              f'{fmt(_v(q["zeta"]))} ({fmt(_v(q["target_overshoot"]))} % overshoot), Kp = '
              f'{fmt(_v(q["kp"]))} V/rad as in Q16.')
    page.table(['', 'Kp [V/rad]', 'Kd [V s/rad]', 'rise [ms]', 'settling [ms]', 'overshoot [%]'],
               [['P (Q16)', _v(q['kp']), 0.0, _v(mp['rise_time']) * 1e3,
                 _v(mp['settling_time']) * 1e3, _v(mp['overshoot'])],
                ['P + Kd (Q17)', _v(q['kp']), _v(q['kd']), _v(q['metrics']['rise_time']) * 1e3,
                 _v(q['metrics']['settling_time']) * 1e3, _v(q['metrics']['overshoot'])]])
    page.figure(draw(_plot_q17_steps, curves['Q17'], figures / 'q17_steps.png'),
                'Q17: 90° steps of the P and P + Kd loops (identified model), plant input below')
    page.answer('Improved performance?',
                f'Overshoot {fmt(_v(mp["overshoot"]))} % → {fmt(_v(q["metrics"]["overshoot"]))} '
                f'% and settling {fmt(_v(mp["settling_time"]) * 1e3)} → '
                f'{fmt(_v(q["metrics"]["settling_time"]) * 1e3)} ms; with Kp fixed ωn is fixed, '
                f'so the rise time grows a little ({fmt(_v(mp["rise_time"]) * 1e3)} → '
                f'{fmt(_v(q["metrics"]["rise_time"]) * 1e3)} ms). The same rise time at the '
                'lower overshoot needs Kp raised with Kd (below).')
    pos = design_numbers['position_tachometer']
    page.heading('On the real loop: dead time added to τ, Kp raised with Kd', real_loop=True)
    page.text(f"The project's rig design (gains/position_controller.yaml) adds the loop's dead "
              f'time ({fmt(design.position.dead_time * 1e3)} ms) to τ and chooses Kd and a '
              f'larger Kp so that the rise time of P alone is kept at 2 % overshoot: Kp = '
              f'{fmt(pos["p"])} V/rad, Kd = {fmt(pos["d"])} V s/rad (P alone: Kp = '
              f'{fmt(design_numbers["position_p"]["p"])} V/rad).')
    page.figure(gains_figures / 'position_root_locus.png',
                'On the real loop: root loci (gain Kp) of P and P + tachometer feedback')

    p_run, t_run = comparison['position_p'], comparison['position_tachometer']
    s_run, r_run = comparison['position_sine'], comparison['position_real_loop']
    page.section('Q18', 'the position controllers on the rig: step and sinusoid against '
                 'simulation', results={
                     **_comparison_results(p_run, None, POSITION_STEP, None, 'rad', 'p_'),
                     **_comparison_results(t_run, s_run, POSITION_STEP, POSITION_SINE, 'rad',
                                           'kd_'),
                     **_comparison_results(r_run, None, POSITION_STEP, None, 'rad',
                                           'real_loop_')})
    page.text(f'The Q16 P and Q17 P + Kd controllers ran as the position_controller node on '
              f'{rig}: a {POSITION_STEP * DEG:.0f}° step each, and a '
              f'{fmt(POSITION_SINE["amplitude"] * DEG)}° '
              f'sinusoid at {fmt(POSITION_SINE["frequency"])} rad/s with P + Kd. Overshoot and '
              'settling are of the setpoint (raw encoder samples).')
    for name, entry, label in (('q18_position_p', p_run, 'P (Q16)'),
                               ('q18_position_kd', t_run, 'P + Kd (Q17)')):
        page.figure(draw(_plot_comparison, entry, figures / f'{name}.png', zoom=0.25,
                         title=f'Q18: {POSITION_STEP * DEG:.0f}° step, {label}'),
                    f'Q18: {label}, rig and simulation, first 250 ms')
    page.table(METRIC_HEADER, [
        _metric_row('P, rig', p_run['rig_metrics'], DEG),
        _metric_row('P, simulation', p_run['simulation_metrics'], DEG),
        _metric_row('P + Kd, rig', t_run['rig_metrics'], DEG),
        _metric_row('P + Kd, simulation', t_run['simulation_metrics'], DEG)])
    page.figure(draw(_plot_comparison, s_run, figures / 'q18_position_sine.png', zoom=None,
                     title='Q18: position sinusoid, P + Kd (lsim)'),
                f'Q18: P + Kd tracking the sinusoid; RMS rig − simulation '
                f'{fmt(s_run["rms_difference"] * DEG)}°')
    page.text('Amplitude over the last period: setpoint '
              f'{fmt(s_run["setpoint_amplitude"] * DEG)}°, '
              f'rig {fmt(s_run["rig_amplitude"] * DEG)}°, simulation '
              f'{fmt(s_run["simulation_amplitude"] * DEG)}°. The sinusoid needs only '
              f'{fmt(float(np.max(np.abs(s_run["rig_voltage"]))))} V at most, where the '
              f'{fmt(effects.dead_zone * 1e3)} mV dead zone and the friction take a large share: '
              'the rig lags the simulation and falls short of its amplitude.')
    page.text(f'Differences: the rig overshoots by {fmt(p_run["rig_metrics"]["overshoot"])} % '
              'with '
              f'P where the model says {fmt(p_run["simulation_metrics"]["overshoot"])} %: the '
              f"loop's {fmt(p_run['dead_time'] * 1e3)} ms dead time (sample-and-hold, "
              'computation, the electrical pole) costs damping (the dash-dot simulation has it). '
              'Coulomb friction and the dead zone stop the rig short of a perfect return: it '
              f'rests {fmt(-100 * p_run["rig_metrics"]["steady_state_error"])} % past the '
              'setpoint '
              'with P (negative: short of it), an error the linear model has not.')
    page.heading('On the real loop: the dead-time-aware P + Kd on the rig', real_loop=True)
    page.figure(draw(_plot_comparison, r_run, figures / 'q18_position_real_loop.png', zoom=0.25,
                     title='On the real loop: dead-time-aware P + Kd'),
                'On the real loop: the rig design, rig and simulation, first 250 ms')
    page.table(METRIC_HEADER, [
        _metric_row('rig', r_run['rig_metrics'], DEG),
        _metric_row('simulation (no dead time)', r_run['simulation_metrics'], DEG),
        _metric_row('simulation with dead time', r_run['simulation_dead_time_metrics'], DEG)])

    page.results['files'] = {
        'bags': sorted(str(p.relative_to(out)) for p in (out / 'bags').iterdir()),
        'models': sorted(str(p.relative_to(out)) for p in (out / 'models').glob('*.yaml')),
        'gains': sorted(str(p.relative_to(out)) for p in (out / 'gains').glob('*.yaml'))}
    page.results['run'] = {'backend': options.backend, 'preset': options.preset,
                           'rate_hz': options.rate_hz, 'quick': options.quick,
                           'lockstep': options.lockstep}
    page.results['real_loop_design'] = design_numbers
    renderer.wait()
    return page.write()


def _comparison_results(step: dict, sine: dict | None, setpoint: float, sine_setpoint,
                        unit: str, prefix: str = '') -> dict[str, Any]:
    """Return the numbers of a rig-versus-simulation comparison, each with its unit."""
    def metrics(values: dict[str, float]) -> dict[str, Any]:
        units = {'rise_time': 's', 'settling_time': 's', 'overshoot': '% of the setpoint',
                 'undershoot': '%', 'final_value': unit,
                 'steady_state_error': 'fraction of the setpoint', 'peak_voltage': 'V'}
        return {key: {'value': value, 'unit': units[key]} for key, value in values.items()}

    gain_units = ({'p': 'V s/rad', 'i': 'V/rad', 'd': 'V s^2/rad'} if unit == 'rad/s'
                  else {'p': 'V/rad', 'i': 'V/(rad s)', 'd': 'V s/rad'})
    result = {f'{prefix}step_setpoint': {'value': setpoint, 'unit': unit},
              f'{prefix}gains': {key: {'value': step['gains'][key], 'unit': gain_units[key]}
                                 for key in ('p', 'i', 'd')},
              f'{prefix}step_rig': metrics(step['rig_metrics']),
              f'{prefix}step_simulation': metrics(step['simulation_metrics']),
              f'{prefix}step_simulation_dead_time': metrics(
                  step['simulation_dead_time_metrics'])}
    if 'rig_metrics_smoothed' in step:
        result[f'{prefix}step_rig_smoothed_5ms'] = metrics(step['rig_metrics_smoothed'])
    if sine is not None:
        result[f'{prefix}sine'] = {
            'setpoint': {key: {'value': value, 'unit': unit if key != 'frequency'
                               else 'rad/s'} for key, value in sine_setpoint.items()},
            'rms_difference': {'value': sine['rms_difference'], 'unit': unit},
            'rig_amplitude': {'value': sine['rig_amplitude'], 'unit': unit},
            'simulation_amplitude': {'value': sine['simulation_amplitude'], 'unit': unit}}
    return result
