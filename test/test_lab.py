"""The whole lab as one command: report, results.json, bags, and no process left behind."""

import base64
import io
import json
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
from PIL import Image

from pms_driver.processes import executable_path
from pms_ident import pipeline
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


@pytest.fixture(scope='module')
def quick_lab(tmp_path_factory):
    directory = tmp_path_factory.mktemp('lab')
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    process = run_lab(['--quick', '--output', str(directory / 'report')], env=env,
                      cwd=directory)
    try:
        output, _ = process.communicate(timeout=600)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    return process, output, directory / 'report'


def test_lab_writes_a_complete_report(quick_lab):
    process, output, report = quick_lab
    assert process.returncode == 0, output
    assert_no_survivors(process)
    page = (report / 'index.html').read_text()
    for question in QUESTIONS:
        section = re.search(rf'<section id="{question}">(.*?)</section>', page, re.S)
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
    models = results['Q5']['models']
    step = models['step']
    assert f'{step["k"]:.4g}' in page and f'{step["tau"] * 1e3:.4g}' in page
    # re-identifying the recorded bag gives the reported numbers
    again = pipeline.identify([read_recording(str(report / 'bags' / 'open_loop'))],
                              validation_amplitude=2.5).models
    for method, model in models.items():
        assert again[method].k == pytest.approx(model['k'], rel=1e-9)
        assert again[method].tau == pytest.approx(model['tau'], rel=1e-9)
    assert max(results['Q5']['node_vs_offline_relative_difference'].values()) < 1e-9
    # virtual PMS: k within 5 % of Table 1 (tach gain error +2 %, friction, saturation)
    assert 0.95 * 168.28 < step['k'] < 1.05 * 168.28
    assert 0.009 < step['tau'] < 0.012
    # the design: the step fit with its dead time, plus the hold's half period (lockstep)
    fitted = models['step_nonlinear']
    design_tau = fitted['tau'] + fitted['delay'] + 0.5 / results['run']['rate_hz']
    assert results['Q15']['design_tau'] == pytest.approx(design_tau, rel=1e-9)
    assert results['Q16']['p'] == pytest.approx(
        1 / (4 * 0.5912 ** 2 * design_tau * fitted['k']), rel=1e-3)
    assert results['Q12']['speed_ratio'] <= results['Q12']['requested_speed_ratio']
    assert results['Q12']['phase_margin_after_delay'] >= 65.0 - 1e-6


def test_interrupted_lab_stops_every_process(tmp_path):
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    process = run_lab(['--quick', '--output', str(tmp_path / 'report')], env=env,
                      cwd=tmp_path)
    try:
        for line in process.stdout:
            if 'Q5-Q9' in line:  # the open-loop experiment's processes are running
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
    """The same lab on the serial backend (realtime), the bridge emulated on a pty."""
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    emulator = Emulator(tmp_path)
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
        emulator.stop()
    assert lab.returncode == 0, output
    assert_no_survivors(lab)
    results = json.loads((tmp_path / 'report' / 'results.json').read_text())
    assert results['run']['backend'] == 'serial' and not results['run']['lockstep']
    # realtime on a loaded 2-core machine: a device timeout can spoil a step, so at least
    # one method (not each) must find the emulated motor
    models = results['Q5']['models'].values()
    assert any(0.95 * 168.28 < m['k'] < 1.05 * 168.28 and 0.009 < m['tau'] < 0.012
               for m in models), results['Q5']['models']
    page = (tmp_path / 'report' / 'index.html').read_text()
    assert all(f'<section id="{question}">' in page for question in QUESTIONS)
