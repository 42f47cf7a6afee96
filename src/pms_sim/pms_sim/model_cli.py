"""``ros2 run pms_sim model``: the handout's modelling answers (Q1–Q4) and the Q4 figure."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pms_sim import model
from pms_sim.errors import PmsSimError
from pms_sim.first_order import RPM_PER_RAD_PER_S
from pms_sim.parameters import MotorParameters, load_parameters

__all__ = ['modelling_answers', 'plot_step_responses', 'main']

STEP_VOLTAGE = 2.5


def modelling_answers(motor: MotorParameters) -> dict:
    """Return every number of Q1–Q4 as plain Python values (SI and lab units)."""
    a, b, c, d = model.state_matrices(motor)
    g_si = model.transfer_function(motor, units='si')
    g_armature = model.transfer_function(motor, units='si', amplifier=False)
    g_lab = model.transfer_function(motor, units='lab')
    approx = model.first_order_approximation(motor)
    poles = model.poles(motor)
    k = approx.model.k
    return {
        'A': a.tolist(), 'B': b.tolist(), 'C': c.tolist(), 'D': d.tolist(),
        'state': ['w [rad/s]', 'i [A]'], 'input': 'u, DAC voltage [V]', 'output': 'w [rad/s]',
        'order': int(len(poles)),
        'tf_armature_si': _tf_coefficients(g_armature),
        'tf_dac_si': _tf_coefficients(g_si),
        'tf_dac_rpm': _tf_coefficients(g_lab),
        'poles_rad_per_s': [float(p.real) for p in poles],
        'dc_gain_rad_per_s_per_volt': k,
        'dc_gain_rpm_per_volt': k * RPM_PER_RAD_PER_S,
        'tau_dominant_s': approx.model.tau,
        'tau_low_frequency_s': approx.tau_low_frequency,
        'pole_ratio': approx.pole_ratio,
        'step_voltage': STEP_VOLTAGE,
        'steady_state_rpm': STEP_VOLTAGE * k * RPM_PER_RAD_PER_S,
    }


def _tf_coefficients(tf) -> dict:
    num, den = (np.atleast_1d(np.squeeze(x)).tolist() for x in (tf.num[0][0], tf.den[0][0]))
    return {'num': num, 'den': den}


def _polynomial(coefficients: list[float]) -> str:
    order = len(coefficients) - 1
    terms = []
    for power, value in zip(range(order, -1, -1), coefficients):
        if value == 0.0:
            continue
        s = '' if power == 0 else ('s' if power == 1 else f's^{power}')
        terms.append(f'{value:.4g} {s}'.strip() if not (s and value == 1.0) else s)
    return ' + '.join(terms)


def format_answers(answers: dict) -> str:
    """Return the Q1–Q4 answers as text for a terminal."""
    def tf_line(tf):
        return f'{_polynomial(tf["num"])} / ({_polynomial(tf["den"])})'

    a = np.array(answers['A'])
    b = np.array(answers['B'])
    p_slow, p_fast = answers['poles_rad_per_s']
    return '\n'.join([
        'Q1 state space, x = [w (rad/s), i (A)], u = DAC voltage (V), y = w (rad/s):',
        f'   A = [[{a[0, 0]:.5g}, {a[0, 1]:.5g}], [{a[1, 0]:.5g}, {a[1, 1]:.5g}]]',
        f'   B = [[{b[0, 0]:.5g}], [{b[1, 0]:.5g}]]   (includes ka)',
        '   C = [[1, 0]],  D = [[0]]',
        'Q2 transfer functions:',
        f'   armature voltage -> w:  {tf_line(answers["tf_armature_si"])}  [rad/s per V]',
        f'   DAC voltage -> w:       {tf_line(answers["tf_dac_si"])}  [rad/s per V]',
        f'   DAC voltage -> speed:   {tf_line(answers["tf_dac_rpm"])}  [rpm per V]',
        f'   order {answers["order"]}; poles {p_slow:.5g} and {p_fast:.5g} rad/s',
        'Q3 first-order approximation (dominant pole):',
        f'   k = {answers["dc_gain_rad_per_s_per_volt"]:.5g} rad/s per V'
        f' = {answers["dc_gain_rpm_per_volt"]:.5g} rpm/V,'
        f' tau = {answers["tau_dominant_s"] * 1e3:.4g} ms',
        f'   valid because the electrical pole is {answers["pole_ratio"]:.3g} times faster'
        ' than the mechanical one: its transient is over before the speed has moved much.',
        f'   (low-frequency equivalent tau = sum of time constants ='
        f' {answers["tau_low_frequency_s"] * 1e3:.4g} ms)',
        f'Q4 {answers["step_voltage"]} V step: steady state'
        f' {answers["steady_state_rpm"]:.5g} rpm for both models',
    ])


def plot_step_responses(motor: MotorParameters, path: str | Path) -> Path:
    """Write the Q4 figure: second-order and first-order step responses at 2.5 V [rpm]."""
    import control
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    approx = model.first_order_approximation(motor)
    t = np.linspace(0.0, 8.0 * approx.model.tau, 800)
    full = control.step_response(model.state_space(motor, units='lab'), T=t).outputs
    first = control.step_response(approx.model.transfer_function(units='lab'), T=t).outputs
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t * 1e3, STEP_VOLTAGE * full, label='second-order model G(s)')
    ax.plot(t * 1e3, STEP_VOLTAGE * first, '--', label='first-order approximation')
    ax.set_xlabel('time [ms]')
    ax.set_ylabel('speed [rpm]')
    ax.set_title(f'Q4: step response to {STEP_VOLTAGE} V')
    ax.grid(True)
    ax.legend()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Print the Q1–Q4 answers and write the Q4 figure."""
    parser = argparse.ArgumentParser(prog='model', description=__doc__)
    parser.add_argument('--params', help='YAML file of motor parameters (preset + overrides)')
    parser.add_argument('--figure', default='q4_step_responses.png',
                        help='where to write the Q4 figure (PNG)')
    args = parser.parse_args(argv)
    try:
        motor = load_parameters(args.params).motor if args.params else MotorParameters()
    except PmsSimError as error:
        print(f'model: error: {error}', file=sys.stderr)
        return 1
    print(format_answers(modelling_answers(motor)))
    print(f'Q4 figure: {plot_step_responses(motor, args.figure)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
