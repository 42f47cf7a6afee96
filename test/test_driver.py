"""System tests of the driver: real processes on a private domain, lockstep simulation."""

import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_srvs.srv import SetBool

from pms_sim import model
from ros_helpers import Listener, get_parameter, set_parameters

K = model.first_order_approximation().model.k  # 168.28 rad/s per V
COMMANDER = Path(__file__).with_name('commander.py')


def driver_params(**overrides):
    params = {'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': 500.0,
              'lockstep_timeout': 5.0}
    params.update(overrides)
    return params


def start_commander(ros_env, *args):
    process = subprocess.Popen([sys.executable, str(COMMANDER), *args], env=ros_env,
                               stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == 'commander: ready'
    return process


def stop(process):
    if process.poll() is None:
        process.send_signal(2)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def test_lockstep_ideal_step_matches_zoh_model(launch, ros_node):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    launch('pms_driver', 'driver', params=driver_params())
    data = listener.wait_for(101)  # sample 0 .. 0.2 s
    t, velocity, effort = data[:, 0], data[:, 2], data[:, 3]
    assert np.allclose(np.diff(t), 1 / 500.0, atol=1e-9)
    assert effort[0] == 0.0 and np.all(effort[1:] == 1.0)
    assert velocity[-1] == pytest.approx(K, rel=5e-3)
    reference = control.step_response(model.state_space(), T=t - t[0]).outputs
    assert np.max(np.abs(velocity - reference)) <= 1e-9 * K


def record_run(launch, ros_env, ros_node, pattern):
    listener = Listener(ros_node)
    commander = start_commander(ros_env, '--pattern', pattern)
    try:
        driver = launch('pms_driver', 'driver',
                        params=driver_params(preset='virtual_pms', seed=7,
                                             lockstep_subscribers=2))
        data = listener.wait_for(600)
        driver.stop()
    finally:
        stop(commander)
        listener.close()
    # every reader has every sample from 0 on: the driver runs on only once they all
    # acknowledged sample 0 (this listener is not the one that answers)
    assert data[0, 0] == 0.0 and np.allclose(np.diff(data[:, 0]), 1 / 500.0, atol=1e-9)
    return data


def test_two_lockstep_runs_are_bit_identical_and_nan_is_refused(launch, ros_env, ros_node):
    first = record_run(launch, ros_env, ros_node, 'steps')
    second = record_run(launch, ros_env, ros_node, 'steps')
    assert np.array_equal(first, second)
    effort = first[:, 3]
    assert np.all(np.isfinite(effort))
    # the pattern's NaN block (answers 200..249) is refused: the 2.0 V before it is held
    # until the watchdog (0.1 s = 50 samples without a valid command) drives 0 V
    assert np.all(effort[201:250] == 2.0) and effort[250] == 0.0
    # 3.0 V is clamped to max_voltage
    assert np.max(effort) == 2.5


def test_killed_commander_trips_watchdog(launch, ros_env, ros_node):
    timeout, rate = 0.05, 500.0
    listener = Listener(ros_node)
    commander = start_commander(ros_env, '--voltage', '1.5')
    try:
        launch('pms_driver', 'driver', params=driver_params(
            command_timeout=timeout, lockstep_timeout=0.005, lockstep_subscribers=2))
        listener.wait_for(50)
        commander.kill()
        commander.wait()
        ros_node.spin_until(lambda: len(listener.samples) > 60 and listener.samples[-1][3] == 0.0,
                            message='effort back at 0 V')
    finally:
        stop(commander)
    data = np.array(listener.samples)
    last_commanded = data[data[:, 3] != 0.0][-1, 0]
    first_zero = data[(data[:, 0] > last_commanded) & (data[:, 3] == 0.0)][0, 0]
    assert first_zero - last_commanded <= timeout + 1 / rate + 1e-9


def test_runtime_parameters_take_effect_and_bad_ones_are_refused(launch, ros_node):
    voltage = [2.0]
    listener = Listener(ros_node, answer=lambda k: voltage[0])
    launch('pms_driver', 'driver', params=driver_params())
    listener.wait_for(10)
    result, = set_parameters(ros_node, 'pms_driver', max_voltage=1.0)
    assert result.successful
    start = len(listener.samples)
    data = listener.wait_for(start + 5)
    assert data[-1, 3] == 1.0
    for name, value, words in [('max_voltage', 3.0, 'max_voltage'),
                               ('command_timeout', -1.0, 'command_timeout'),
                               ('rate_hz', float('nan'), 'rate_hz')]:
        result, = set_parameters(ros_node, 'pms_driver', **{name: value})
        assert not result.successful and words in result.reason
    assert get_parameter(ros_node, 'pms_driver', 'max_voltage') == 1.0
    result, = set_parameters(ros_node, 'pms_driver', command_timeout=0.5)
    assert result.successful
    assert get_parameter(ros_node, 'pms_driver', 'command_timeout') == 0.5
    result, = set_parameters(ros_node, 'pms_driver', backend='serial')
    assert not result.successful  # read-only


def test_disable_holds_zero_volts_and_enable_resumes(launch, ros_node):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    launch('pms_driver', 'driver', params=driver_params())
    listener.wait_for(10)
    client = ros_node.node.create_client(SetBool, '/pms_driver/enable')
    assert ros_node.call(client, SetBool.Request(data=False)).success
    start = len(listener.samples)
    assert np.all(listener.wait_for(start + 20)[start + 1:, 3] == 0.0)
    assert ros_node.call(client, SetBool.Request(data=True)).success
    start = len(listener.samples)
    assert listener.wait_for(start + 5)[-1, 3] == 1.0


def test_realtime_publishes_diagnostics_and_watchdog_without_commander(launch, ros_node):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    listener = Listener(ros_node)
    launch('pms_driver', 'driver', params={'time_mode': 'realtime', 'rate_hz': 200.0})
    ros_node.spin_until(lambda: len(diagnostics) >= 2, message='two diagnostics messages')
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert values['backend'] == 'sim' and values['time_mode'] == 'realtime'
    assert float(values['rate_hz_achieved']) > 0.0
    assert {'overruns', 'watchdog_trips', 'saturated_commands', 'rejected_commands'} <= set(values)
    assert len(listener.samples) > 0
    assert all(sample[3] == 0.0 for sample in listener.samples)


@pytest.mark.parametrize('params, words', [
    ({'rate_hz': -5.0}, 'rate_hz'), ({'time_mode': 'warp'}, 'time_mode'),
    ({'sim.inertia': -1.0}, 'inertia')], ids=['out-of-range', 'bad-choice', 'bad-plant'])
def test_bad_start_up_parameters_give_one_line(launch, params, words):
    driver = launch('pms_driver', 'driver', params=params)
    assert driver.wait(timeout=30) == 1
    text = driver.log_path.read_text()
    assert words in text and 'Traceback' not in text


def test_lockstep_refused_for_a_realtime_only_backend(launch):
    driver = launch('pms_driver', 'driver',
                    params={'time_mode': 'lockstep', 'backend': 'serial'})
    assert driver.wait(timeout=30) == 1
    text = driver.log_path.read_text()
    assert 'lockstep' in text and 'Traceback' not in text
