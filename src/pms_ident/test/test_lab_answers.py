"""The lab's handout answers (Q1-Q4, Q16) against python-control on Table 1, to 4 figures.

The expected values are computed here from Table 1 independently of pms_sim.model.
"""

import json

import control
import numpy as np
import pytest

from pms_ident.lab import answers
from pms_ident.lab.html_page import fmt, HtmlPage
from pms_sim.first_order import FirstOrderModel

#: Table 1: J [kg m^2], Kt [N m/A], Kb [V s/rad], d [N m s/rad], R [ohm], L [H]
J, KT, KB, D, R, L = 140e-7, 0.052, 0.057, 1e-6, 2.4, 2.5e-3
KA, KW = 24 / 2.5, 60 / (2 * np.pi)
FOUR_FIGURES = 5e-4  # relative tolerance of 4 significant figures


@pytest.fixture(scope='module')
def modelling():
    results, _ = answers.modelling()
    return results


def test_q1_state_space_has_the_motor_voltage_as_input(modelling):
    a = np.array([[-D / J, KT / J], [-KB / L, -R / L]])
    assert np.array(modelling['Q1']['A']['value']) == pytest.approx(a, rel=FOUR_FIGURES)
    assert np.array(modelling['Q1']['B']['value']) == pytest.approx(np.array([[0.0], [1 / L]]))
    assert modelling['Q1']['B']['value'][1][0] == pytest.approx(400.0, rel=FOUR_FIGURES)


def test_q3_poles_and_dc_gain_from_table_1(modelling):
    g = control.tf([KW * KA * KT], [J * L, J * R + D * L, D * R + KT * KB])
    poles = sorted(np.real(control.poles(g)), reverse=True)
    assert poles == pytest.approx([-98.355, -861.716], rel=FOUR_FIGURES)
    assert modelling['Q3']['poles']['value'] == pytest.approx(poles, rel=FOUR_FIGURES)
    assert modelling['Q3']['dc_gain']['value'] == pytest.approx(1607.0, rel=FOUR_FIGURES)
    assert float(control.dcgain(g)) == pytest.approx(1607.0, rel=FOUR_FIGURES)


def test_q4_first_order_time_constant(modelling):
    assert modelling['Q4']['tau']['value'] == pytest.approx(10.17e-3, rel=FOUR_FIGURES)
    assert modelling['Q4']['k']['value'] == pytest.approx(1607.0, rel=FOUR_FIGURES)
    assert modelling['Q4']['justified'] is True


@pytest.mark.parametrize('model', [FirstOrderModel(k=168.29, tau=0.01017, delay=0.0015),
                                   FirstOrderModel(k=150.0, tau=0.02)],
                         ids=['table1-with-delay', 'other'])
def test_q16_kp_for_ten_percent_overshoot_on_the_model(model):
    results, _, p_gains, kd_gains = answers.position_design(model)
    expected = 1 / (4 * 0.5912 ** 2 * model.k * model.tau)  # the model's delay is not used
    assert results['Q16']['kp']['value'] == pytest.approx(expected, rel=FOUR_FIGURES)
    assert p_gains.p == kd_gains.p == results['Q17']['kp']['value']
    h = control.tf([model.k], [model.tau, 1.0, 0.0])
    info = control.step_info(control.feedback(expected * h), SettlingTimeThreshold=0.02)
    assert results['Q16']['metrics']['overshoot']['value'] == pytest.approx(
        info['Overshoot'], abs=0.05)


def test_q15_stepinfo_of_the_ramp_has_no_numbers():
    results, _, _, _ = answers.position_design(FirstOrderModel(k=168.29, tau=0.01017))
    assert all(item['value'] is None for item in results['Q15']['stepinfo_of_system'].values())


def test_page_numbers_have_four_figures_and_zero_is_zero():
    assert fmt(1.414e-14) == '0'
    assert fmt(0.0060221538) == '0.006022'
    assert fmt(float('nan')) == 'n/a'


def test_results_json_is_strict(tmp_path):
    page = HtmlPage(title='t', directory=tmp_path)
    page.section('Q1', 'x', results={'a': {'value': float('nan'), 'unit': 's'},
                                     'b': np.array([1.0, np.inf])})
    page.write()
    text = (tmp_path / 'results.json').read_text()
    assert 'NaN' not in text and 'Infinity' not in text
    assert json.loads(text)['Q1'] == {'a': {'value': None, 'unit': 's'}, 'b': [1.0, None]}
