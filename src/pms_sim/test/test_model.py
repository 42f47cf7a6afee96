"""SPEC §1 reference values and the Q1–Q4 report."""

import math

import numpy as np
import pytest

from pms_sim import model
from pms_sim.first_order import FirstOrderModel, load_model, save_model
from pms_sim.errors import ModelFileError, ParameterError
from pms_sim.model_cli import main, modelling_answers
from pms_sim.parameters import MotorParameters


def sig4(value):
    """Round to 4 significant figures."""
    return float(f'{value:.4g}')


def test_transfer_function_matches_spec_reference():
    tf = model.transfer_function(units='lab')
    num, den = np.squeeze(tf.num[0][0]), np.squeeze(tf.den[0][0])
    assert sig4(float(num)) == 1.362e8
    assert [sig4(x) for x in den] == [1.0, 960.1, 8.475e4]


def test_poles_dc_gain_and_first_order_match_spec_reference():
    slow, fast = model.poles()
    assert (sig4(slow.real), sig4(fast.real)) == (-98.36, -861.7)
    approx = model.first_order_approximation()
    assert sig4(approx.model.k_rpm_per_volt) == 1607.0
    assert sig4(approx.model.k) == 168.3
    assert sig4(approx.model.tau * 1e3) == 10.17
    assert sig4(2.5 * approx.model.k_rpm_per_volt) == 4018.0  # 4017.5 rpm
    assert approx.pole_ratio == pytest.approx(861.716 / 98.355, rel=1e-4)
    assert approx.tau_low_frequency == pytest.approx(960.07 / 84754.3, rel=1e-4)


def test_state_space_and_transfer_function_agree():
    ss = model.state_space(units='lab')
    tf = model.transfer_function(units='lab')
    w = np.logspace(0, 4, 9)
    assert np.allclose(ss(1j * w), tf(1j * w), rtol=1e-12)


def test_report_answers_and_figure(tmp_path, capsys):
    answers = modelling_answers(MotorParameters())
    assert answers['order'] == 2
    assert answers['steady_state_rpm'] == pytest.approx(4017.5, abs=0.1)
    figure = tmp_path / 'q4.png'
    assert main(['--figure', str(figure)]) == 0
    out = capsys.readouterr().out
    assert '1.362e+08' in out and 'tau = 10.17 ms' in out
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_report_reads_another_motor(tmp_path, capsys):
    params = tmp_path / 'disc.yaml'
    params.write_text('extra_inertia: 0.0\ninertia: 2.8e-5\n')
    assert main(['--params', str(params), '--figure', str(tmp_path / 'f.png')]) == 0
    assert 'tau = 10.17 ms' not in capsys.readouterr().out


def test_report_bad_params_file_is_one_line(tmp_path, capsys):
    params = tmp_path / 'bad.yaml'
    params.write_text('inertia: -1.0\n')
    assert main(['--params', str(params), '--figure', str(tmp_path / 'f.png')]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'inertia' in err


def test_model_file_round_trip(tmp_path):
    original = FirstOrderModel(k=168.29, tau=0.01017, method='step', fit={'nrmse': 98.1})
    path = save_model(original, tmp_path / 'model.yaml')
    loaded = load_model(path)
    assert loaded == original
    assert loaded.k_rpm_per_volt == pytest.approx(168.29 * 60 / (2 * math.pi))


@pytest.mark.parametrize('text', ['', 'model: {tau: 0.01}', 'model: {k: 1.0, tau: -1}', '[1, 2'],
                         ids=['empty', 'no-k', 'negative-tau', 'not-yaml'])
def test_bad_model_file_raises_naming_file(tmp_path, text):
    path = tmp_path / 'model.yaml'
    path.write_text(text)
    with pytest.raises(ModelFileError, match='model.yaml'):
        load_model(path)


def test_first_order_model_rejects_nan():
    with pytest.raises(ParameterError, match='tau'):
        FirstOrderModel(k=1.0, tau=float('nan'))
