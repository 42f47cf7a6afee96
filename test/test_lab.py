"""The whole lab as one command: report, results.json, bags, and no process left behind."""

import base64
import io
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pms_driver.processes import executable_path
from pms_ident import pipeline
from pms_ident.bag import read_joint_states
from pms_ident.identify_cli import read_recording

from emulator_process import Emulator

#: every test runs the lab executable (and the nodes it starts)
pytestmark = pytest.mark.system
QUESTIONS = [f'Q{n}' for n in range(1, 19)]


def run_lab(args, *, env, cwd):
    return subprocess.Popen([str(executable_path('pms_ident', 'lab')), *args], env=env,
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def assert_no_survivors(process):
    """Every process the lab started is in its session: none may be left."""
    with pytest.raises(ProcessLookupError):
        os.killpg(process.pid, 0)


def lab_output(process, *, timeout=600):
    """Wait for a lab to end and return its output; SIGKILL its session after ``timeout``."""
    try:
        return process.communicate(timeout=timeout)[0]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture(scope='module')
def quick_lab(tmp_path_factory):
    directory = tmp_path_factory.mktemp('lab')
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    process = run_lab(['--quick', '--output', str(directory / 'report')], env=env,
                      cwd=directory)
    return process, lab_output(process), directory / 'report'


def test_lab_writes_a_complete_report(quick_lab):
    process, output, report = quick_lab
    assert process.returncode == 0, output
    assert_no_survivors(process)
    page = (report / 'index.html').read_text()
    for question in QUESTIONS:
        section = re.search(rf'<section id="{question}"[^>]*>(.*?)</section>', page, re.S)
        assert section, f'{question} missing'
        assert re.search(r'\d', re.sub(r'<[^>]+>|Q\d+', '', section.group(1))), question
    assert 'figure missing' not in page
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(images) >= 15
    for data in images:  # every embedded figure decodes as a whole PNG
        Image.open(io.BytesIO(base64.b64decode(data))).verify()
    for name in ('open_loop', 'velocity_step', 'velocity_sine', 'position_p',
                 'position_tachometer'):
        assert (report / 'bags' / name / 'metadata.yaml').is_file()
    assert (report / 'gains' / 'velocity_controller.yaml').is_file()


def test_results_agree_with_the_report_and_the_bags(quick_lab):
    _, _, report = quick_lab
    results = json.loads((report / 'results.json').read_text())
    page = (report / 'index.html').read_text()
    models = results['Q6']['models']
    step = models['step']
    assert f'{step["k_rpm"]["value"]:.4g}' in page and f'{step["tau"]["value"]:.4g}' in page
    # re-identifying the recorded bag gives the reported numbers
    again = pipeline.identify([read_recording(str(report / 'bags' / 'open_loop'))],
                              validation_amplitude=2.5).models
    for method, model in models.items():
        assert again[method].k == pytest.approx(model['k']['value'], rel=1e-9)
        assert again[method].tau == pytest.approx(model['tau']['value'], rel=1e-9)
    differences = results['Q6']['node_vs_offline_relative_difference'].values()
    assert max(item['value'] for item in differences) < 1e-9
    # virtual PMS: k within 5 % of Table 1 (tach gain error +2 %, friction, saturation)
    assert 0.95 * 168.28 < step['k']['value'] < 1.05 * 168.28
    assert 0.009 < step['tau']['value'] < 0.012
    # on the real loop: the step fit with its dead time, plus the hold's half period
    fitted = models['step_nonlinear']
    design_tau = (fitted['tau']['value'] + fitted['delay']['value']
                  + 0.5 / results['run']['rate_hz'])
    real_loop = results['real_loop_design']
    assert real_loop['position_p']['design_tau'] == pytest.approx(design_tau, rel=1e-9)
    assert real_loop['velocity_pi']['speed_ratio'] <= real_loop['velocity_pi'][
        'requested_speed_ratio']
    assert real_loop['velocity_pi']['phase_margin_after_delay'] >= 65.0 - 1e-6


def _value(item):
    return item['value']


def _numbers_without_unit(value, path=''):
    """Numeric leaves of results.json that are not the 'value' of a {value, unit} pair."""
    if isinstance(value, dict):
        if 'value' in value and 'unit' in value:
            return []
        return [bad for key, item in value.items()
                for bad in _numbers_without_unit(item, f'{path}.{key}')]
    if isinstance(value, list):
        return [bad for index, item in enumerate(value)
                for bad in _numbers_without_unit(item, f'{path}[{index}]')]
    return [path] if isinstance(value, (int, float)) and not isinstance(value, bool) else []


def test_results_json_is_strict_and_every_number_has_a_unit(quick_lab):
    _, _, report = quick_lab

    def refuse(constant):
        raise ValueError(f'results.json holds {constant}, not strict JSON')

    results = json.loads((report / 'results.json').read_text(), parse_constant=refuse)
    assert sorted(key for key in results if key.startswith('Q')) == sorted(QUESTIONS)
    assert _numbers_without_unit({key: results[key] for key in QUESTIONS}) == []


def _q16_kp(results):
    model = results['Q14']['model']
    return 1 / (4 * 0.5912 ** 2 * _value(model['k']) * _value(model['tau']))


#: What each handout question asks, checked on results.json of the quick lab.
QUESTION_CHECKS = {
    'Q1': lambda q, r: (np.ravel(_value(q['B'])).tolist() == pytest.approx([0.0, 400.0])
                        and len(_value(q['A'])) == 2 and 'motor voltage' in q['input']),
    'Q2': lambda q, r: (_value(q['order']) == 2 and 'V' in q['input_unit']
                        and 'rad/s' in q['output_unit'] and len(_value(q['denominator'])) == 3),
    'Q3': lambda q, r: (_value(q['ka']) == 9.6 and len(_value(q['poles'])) == 2
                        and _value(q['dc_gain']) > 0),
    'Q4': lambda q, r: (isinstance(q['justified'], bool) and _value(q['tau']) > 0
                        and _value(q['step_amplitude']) == 2.5),
    'Q5': lambda q, r: 0 < _value(q['table1_fit']) <= 100 and '2.5' in q['experiment'],
    'Q6': lambda q, r: {'step', 'frequency'} <= set(q['models']),
    'Q7': lambda q, r: 0 < _value(q['step']['fit']) <= 100
    and 'steady_state_offset' in q['step'],
    'Q8': lambda q, r: (len(_value(q['frequency'])) == len(_value(q['gain']))
                        == len(_value(q['phase'])) > 0 and 'model' in q),
    'Q9': lambda q, r: 0 < _value(q['fit']) <= 100,
    'Q10': lambda q, r: (_value(q['horizon']) == 2.0
                         and _value(q['stepinfo']['RiseTime']) > 0
                         and _value(q['stepinfo']['SettlingTime']) > 0),
    'Q11': lambda q, r: ([_value(c['kp']) for c in q['cases']] == [0.01, 100.0]
                         and q['zero_steady_state_error'] is False and q['saturate'] is True
                         and q['destabilise'] is False and 'Kp k' in q['steady_state_error']),
    'Q12': lambda q, r: (_value(q['horizon']) == 4.0 and q['zero_steady_state_error'] is True
                         and q['meets_spec'] is True and isinstance(q['undershoots'], bool)
                         and _value(q['stepinfo']['Overshoot']) < 3.0
                         and _value(q['stepinfo']['SettlingTime']) < 0.5),
    'Q13': lambda q, r: ({'step_rig', 'step_simulation', 'step_rig_smoothed_5ms', 'sine'}
                         <= set(q) and _value(q['sine']['rms_difference']) > 0),
    'Q14': lambda q, r: _value(q['denominator'])[-1] == 0.0 and _value(q['poles'])[0] == 0.0,
    'Q15': lambda q, r: (_value(q['horizon']) == 2.0
                         and all(_value(item) is None
                                 for item in q['stepinfo_of_system'].values())
                         and _value(q['stepinfo_of_horizon']['PeakTime']) == 2.0),
    'Q16': lambda q, r: (_value(q['kp']) == pytest.approx(_q16_kp(r), rel=1e-3)
                         and q['zero_steady_state_error'] is True
                         and _value(q['metrics']['overshoot']) == pytest.approx(10.0, abs=0.05)),
    'Q17': lambda q, r: (_value(q['kp']) == _value(r['Q16']['kp']) and _value(q['kd']) > 0
                         and _value(q['metrics']['overshoot'])
                         < _value(q['metrics_p']['overshoot'])),
    'Q18': lambda q, r: ({'p_step_rig', 'p_step_simulation', 'kd_step_rig',
                          'kd_step_simulation', 'kd_sine', 'real_loop_step_rig'} <= set(q)
                         and _value(q['kd_gains']['p']) == _value(r['Q16']['kp'])
                         and _value(q['kd_gains']['d']) == _value(r['Q17']['kd'])),
}


@pytest.mark.parametrize('question', QUESTIONS)
def test_each_question_holds_what_the_handout_asks(quick_lab, question):
    _, _, report = quick_lab
    results = json.loads((report / 'results.json').read_text())
    assert QUESTION_CHECKS[question](results[question], results), results[question]


def test_closed_loop_metrics_are_against_the_setpoint(quick_lab):
    """Overshoot of the rig's position step is (peak - setpoint) / setpoint, from the bag."""
    _, _, report = quick_lab
    results = json.loads((report / 'results.json').read_text())
    states = read_joint_states(report / 'bags' / 'position_p')
    setpoint = _value(results['Q18']['p_step_setpoint'])
    expected = 100 * (states.position.max() - setpoint) / setpoint
    overshoot = _value(results['Q18']['p_step_rig']['overshoot'])
    assert overshoot == pytest.approx(expected, abs=1e-6)


def _numbers(tree, path=''):
    """Yield (path, value) of every leaf of a results.json tree."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            yield from _numbers(value, f'{path}/{key}')
    elif isinstance(tree, list):
        for index, value in enumerate(tree):
            yield from _numbers(value, f'{path}[{index}]')
    else:
        yield path, tree


def test_results_do_not_depend_on_how_many_experiments_run_at_once(quick_lab, tmp_path):
    """The quick lab again, its closed-loop experiments one at a time: the same numbers.

    The fixture's ran three at once, each on a domain of its own; lockstep makes every
    number repeat to 1e-9, the setpoint programs' (Q13 and Q18 sinusoids) too: their
    setpoints are stamped, so the controller pairs each with its next sample instead of
    racing the experiment for it.
    """
    process, output, report = quick_lab
    assert process.returncode == 0, output
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    again = run_lab(['--quick', '--jobs', '1', '--output', str(tmp_path / 'report')], env=env,
                    cwd=tmp_path)
    second = lab_output(again)
    assert again.returncode == 0, second
    assert '3 closed-loop experiments at once' in output
    first = dict(_numbers(json.loads((report / 'results.json').read_text())))
    repeated = dict(_numbers(json.loads((tmp_path / 'report' / 'results.json').read_text())))
    assert first.keys() == repeated.keys()
    compared = [key for key, value in first.items() if isinstance(value, (int, float))]
    assert any(key.startswith('/Q13/sine/') for key in compared)
    assert len(compared) > 400
    differ = {key: (first[key], repeated[key]) for key in compared
              if repeated[key] != pytest.approx(first[key], rel=1e-9, abs=1e-12, nan_ok=True)}
    assert not differ


@pytest.mark.parametrize('running', ['Q5-Q9', 'velocity step'])
def test_interrupted_lab_stops_every_process(tmp_path, running):
    """Ctrl-C while the open loop runs, and while closed-loop experiments run at once."""
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    process = run_lab(['--quick', '--output', str(tmp_path / 'report')], env=env,
                      cwd=tmp_path)
    try:
        for line in process.stdout:
            if running in line:  # that experiment's processes are running
                break
        process.send_signal(signal.SIGINT)
        output = process.communicate(timeout=120)[0]
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert process.returncode == 130, output
    assert 'interrupted' in output and 'Traceback' not in output
    assert_no_survivors(process)
    assert not Path(tmp_path / 'report' / 'index.html').exists()


def test_lab_runs_against_the_serial_bridge_emulator(tmp_path):
    """The same lab on the serial backend (realtime), the bridge emulated on a pty.

    On a busy machine: a process spins on one of the two cores meanwhile.
    """
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    emulator = Emulator(tmp_path)
    busy = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
    lab = None
    try:
        lab = run_lab(['--quick', '--backend', 'serial', '--serial-port', str(emulator.link),
                       '--rate', '500', '--output', str(tmp_path / 'report')],
                      env=env, cwd=tmp_path)
        output = lab.communicate(timeout=600)[0]
    finally:
        if lab is not None and lab.poll() is None:
            lab.send_signal(signal.SIGINT)
            try:
                lab.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(lab.pid, signal.SIGKILL)
                lab.wait()
        busy.kill()
        busy.wait()
        emulator.stop()
    assert lab.returncode == 0, output
    assert_no_survivors(lab)
    results = json.loads((tmp_path / 'report' / 'results.json').read_text())
    assert results['run']['backend'] == 'serial' and not results['run']['lockstep']
    # realtime on a loaded 2-core machine: a device timeout can spoil a step, so at least
    # one method (not each) must find the emulated motor
    models = results['Q6']['models'].values()
    assert any(0.95 * 168.28 < m['k']['value'] < 1.05 * 168.28
               and 0.009 < m['tau']['value'] < 0.012 for m in models), results['Q6']['models']
    page = (tmp_path / 'report' / 'index.html').read_text()
    assert all(re.search(f'<section id="{question}"[ >]', page) for question in QUESTIONS)
