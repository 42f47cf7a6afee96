"""System tests of the driver: real processes on a private domain, lockstep simulation.

Only what needs the executable or a second process: two runs compared bit for bit, a killed
commander, the exit code of a bad start, the serial backend behind the emulator. Parameters,
start-up, enable and the lockstep plant run in-process: src/pms_driver/test/test_driver_node.py.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from std_msgs.msg import Float64

from pms_driver import interface

from emulator_process import Emulator
from ros_helpers import Listener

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


def test_a_bad_start_up_parameter_exits_1_with_one_line(launch):
    driver = launch('pms_driver', 'driver', params={'rate_hz': -5.0})
    assert driver.wait(timeout=30) == 1
    lines = driver.log_path.read_text().strip().splitlines()
    assert lines == [lines[0]] and 'rate_hz' in lines[0]


def test_serial_backend_counters_reach_the_diagnostics(launch, ros_node, tmp_path):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    emulator = Emulator(tmp_path, '--preset', 'ideal')
    try:
        launch('pms_driver', 'driver', params={
            'backend': 'serial', 'serial.port': str(emulator.link), 'rate_hz': 200.0})
        ros_node.spin_until(lambda: len(diagnostics) >= 2, message='two diagnostics messages')
    finally:
        emulator.stop()
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert values['backend'] == 'serial'
    assert int(values['device_samples']) > 0 and values['device_crc_errors'] == '0'


def test_a_command_flood_is_absorbed_newest_wins_and_reported(launch, ros_node):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    listener = Listener(ros_node)
    flood = ros_node.node.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                           interface.COMMAND_QOS)
    launch('pms_driver', 'driver', params={'time_mode': 'realtime', 'rate_hz': 200.0})
    ros_node.spin_until(lambda: flood.get_subscription_count() > 0, message='a match')

    def reported():
        for _ in range(500):
            flood.publish(Float64(data=0.3))
        flood.publish(Float64(data=0.7))  # the newest: what the driver must apply
        return any('command flood' in d.status[0].message for d in diagnostics)

    ros_node.spin_until(reported, timeout=60.0, message='a command flood reported')
    report = next(d.status[0] for d in diagnostics if 'command flood' in d.status[0].message)
    values = {kv.key: kv.value for kv in report.values}
    assert report.level == DiagnosticStatus.WARN
    assert int(values['commands_superseded']) > 0
    assert float(values['command_rate_hz']) > 4 * 200.0
    ros_node.spin_until(lambda: listener.samples and listener.samples[-1][3] == 0.7,
                        message='the newest command applied')
