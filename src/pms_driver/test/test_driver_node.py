"""Node-tier tests of the driver: DriverNode in-process, real topics and services, no process.

Each driver runs with the probe's own rclpy Context (conftest ``ros_node``) on a private
domain and is spun by the probe's executor: the probe's ``Listener`` answers its samples
(a lockstep commander), parameters are set through the node's callbacks, the services are
called over DDS. What needs the executable or a second process (exit codes, a killed
commander, two runs compared) stays in ``test/test_driver.py``.
"""

import math

import control
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

from pms_driver import interface
from pms_driver.backend import Backend
from pms_driver.driver_node import BACKENDS, DriverNode
from pms_driver.node_tools import StartupError
from pms_sim import model
from ros_helpers import Listener

K = model.first_order_approximation().model.k  # 168.28 rad/s per V
#: lockstep on the Table-1 plant at 500 Hz; the probe answers well within 5 s
LOCKSTEP = {'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': 500.0,
            'lockstep_timeout': 5.0}


def overrides(values):
    return [Parameter(name, value=value) for name, value in values.items()]


@pytest.fixture
def make_driver(ros_node):
    """Build DriverNodes (parameter overrides) spun by the probe; stopped at teardown."""
    drivers = []

    def make(namespace=None, **values):
        node = DriverNode(context=ros_node.node.context, parameter_overrides=overrides(values),
                          namespace=namespace)
        drivers.append(node)
        ros_node.executor.add_node(node)
        return node

    yield make
    for node in drivers:
        ros_node.executor.remove_node(node)
        node.on_exit()
        node.destroy_node()


def step_reference(t):
    """Velocity [rad/s] of the Table-1 plant for a 1 V step held from t = 0, at times t [s]."""
    return control.step_response(model.state_space(), T=t - t[0]).outputs


def test_every_backend_has_what_the_node_asks():
    members = [name for name in dir(Backend) if not name.startswith('_')]
    assert {'reconfigure', 'counters', 'open', 'sample', 'apply'} <= set(members)
    for name, backend in BACKENDS.items():
        assert backend.name == name
        missing = [member for member in members if not hasattr(backend, member)]
        assert not missing, f'{backend.__name__} lacks {missing}'


def test_lockstep_ideal_step_matches_zoh_model(make_driver, ros_node):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    make_driver(**LOCKSTEP)
    data = listener.wait_for(101)  # sample 0 .. 0.2 s
    t, velocity, effort = data[:, 0], data[:, 2], data[:, 3]
    assert np.allclose(np.diff(t), 1 / 500.0, atol=1e-9)
    assert effort[0] == 0.0 and np.all(effort[1:] == 1.0)
    assert velocity[-1] == pytest.approx(K, rel=5e-3)
    assert np.max(np.abs(velocity - step_reference(t))) <= 1e-9 * K


def test_a_rate_change_steps_the_plant_over_the_new_period(make_driver, ros_node):
    held = 5  # the probe keeps its answer to this sample back while the rate changes
    listener = Listener(ros_node, answer=lambda k: None if k == held else float(k > held))
    commands = ros_node.node.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                              interface.COMMAND_QOS)
    # a second writer answers the held sample: not a second commander for this test
    driver = make_driver(**{**LOCKSTEP, 'lockstep_timeout': 60.0, 'single_commander': False})
    listener.wait_for(held + 1)
    result, = driver.set_parameters([Parameter('rate_hz', value=250.0)])
    assert result.successful
    commands.publish(Float64(data=1.0))  # the answer to sample `held`: 1 V from rest
    data = listener.wait_for(held + 51)[held:]
    t, velocity = data[:, 0], data[:, 2]
    assert np.allclose(np.diff(t), 1 / 250.0, atol=1e-9)
    # the backend integrates 4 ms per sample now (at the old 2 ms it lags by ~40 %)
    assert np.max(np.abs(velocity - step_reference(t))) <= 1e-9 * K


def test_runtime_parameters_take_effect_and_bad_ones_are_refused(make_driver, ros_node):
    listener = Listener(ros_node, answer=lambda k: 2.0)
    driver = make_driver(**LOCKSTEP)
    listener.wait_for(10)
    result, = driver.set_parameters([Parameter('max_voltage', value=1.0)])
    assert result.successful
    start = len(listener.samples)
    assert listener.wait_for(start + 5)[-1, 3] == 1.0
    for name, value, words in [('max_voltage', 3.0, 'max_voltage'),
                               ('command_timeout', -1.0, 'command_timeout'),
                               ('rate_hz', math.nan, 'rate_hz')]:
        result, = driver.set_parameters([Parameter(name, value=value)])
        assert not result.successful and words in result.reason
    assert driver.get_parameter('max_voltage').value == 1.0
    result, = driver.set_parameters([Parameter('command_timeout', value=0.5)])
    assert result.successful and driver.get_parameter('command_timeout').value == 0.5
    result, = driver.set_parameters([Parameter('backend', value='serial')])
    assert not result.successful and 'read-only' in result.reason


def test_disable_holds_zero_volts_and_enable_resumes(make_driver, ros_node):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    make_driver(**LOCKSTEP)
    listener.wait_for(10)
    client = ros_node.node.create_client(SetBool, '/pms_driver/enable')
    assert ros_node.call(client, SetBool.Request(data=False)).success
    start = len(listener.samples)
    assert np.all(listener.wait_for(start + 20)[start + 1:, 3] == 0.0)
    assert ros_node.call(client, SetBool.Request(data=True)).success
    start = len(listener.samples)
    assert listener.wait_for(start + 5)[-1, 3] == 1.0


def test_realtime_publishes_diagnostics_and_watchdog_without_commander(make_driver, ros_node):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    listener = Listener(ros_node)
    make_driver(time_mode='realtime', rate_hz=200.0)
    ros_node.spin_until(lambda: len(diagnostics) >= 2, message='two diagnostics messages')
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert values['backend'] == 'sim' and values['time_mode'] == 'realtime'
    assert float(values['rate_hz_achieved']) > 0.0
    assert {'overruns', 'watchdog_trips', 'saturated_commands', 'rejected_commands'} <= set(values)
    assert (values['scheduling'] == 'SCHED_FIFO priority 50'
            or values['scheduling'].startswith('normal scheduling: SCHED_FIFO 50 not permitted'))
    assert not any(key.startswith('device_') for key in values)  # the sim counts nothing
    assert len(listener.samples) > 0
    assert all(sample[3] == 0.0 for sample in listener.samples)


def test_diagnostics_name_the_rig_and_its_device(make_driver, ros_node):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    make_driver(namespace='/rig7', time_mode='realtime', rate_hz=200.0, seed=7)
    ros_node.spin_until(lambda: diagnostics, message='a diagnostics message')
    driver, = diagnostics[-1].status
    assert driver.name == '/rig7/pms_driver: motor'
    assert driver.name == interface.diagnostic_name('/rig7/pms_driver')
    assert driver.hardware_id == 'sim seed 7'


@pytest.mark.parametrize('values, words', [
    ({'rate_hz': -5.0}, 'rate_hz'), ({'time_mode': 'warp'}, 'time_mode'),
    ({'sim.inertia': -1.0}, 'inertia'),
    ({'time_mode': 'lockstep', 'backend': 'serial'}, 'lockstep')],
    ids=['out-of-range', 'bad-choice', 'bad-plant', 'lockstep-on-hardware'])
def test_bad_start_up_parameters_stop_the_node_with_one_line(ros_node, values, words):
    with pytest.raises(StartupError, match=words) as caught:
        DriverNode(context=ros_node.node.context, parameter_overrides=overrides(values))
    assert '\n' not in str(caught.value)


ERROR, WARN = DiagnosticStatus.ERROR, DiagnosticStatus.WARN


class SecondCommander:
    """A second writer of voltage_command: another node of the probe's context."""

    def __init__(self, probe):
        self.probe = probe
        self.node = rclpy.create_node('second_commander', context=probe.node.context)
        probe.executor.add_node(self.node)
        self.publisher = self.node.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                                    interface.COMMAND_QOS)

    def command_once(self, voltage):
        """Publish one command once the driver has matched."""
        self.probe.spin_until(lambda: self.publisher.get_subscription_count() > 0,
                              message='a match')
        self.publisher.publish(Float64(data=voltage))

    def close(self):
        """Stop commanding: the node and its writer go away."""
        if self.node is not None:
            self.probe.executor.remove_node(self.node)
            self.node.destroy_node()
            self.node = None


@pytest.fixture
def second_commander(ros_node):
    """Yield a SecondCommander, closed at teardown at the latest."""
    commander = SecondCommander(ros_node)
    yield commander
    commander.close()


def status(diagnostics):
    """Return (level, message, values) of the newest driver DiagnosticStatus."""
    last = diagnostics[-1].status[0]
    return last.level, last.message, {kv.key: kv.value for kv in last.values}


def test_a_second_commander_holds_zero_volts_until_it_stops(make_driver, ros_node,
                                                            second_commander):
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    listener = Listener(ros_node, answer=lambda k: 1.0)
    make_driver(**LOCKSTEP, commander_window=0.05)
    listener.wait_for(20)
    second_commander.node.create_subscription(  # answers every sample, as a controller
        JointState, interface.JOINT_STATES,
        lambda _msg: second_commander.publisher.publish(Float64(data=2.0)), interface.SAMPLE_QOS)
    ros_node.spin_until(lambda: listener.samples[-1][3] == 0.0, message='0 V in the conflict')
    ros_node.spin_until(lambda: diagnostics and diagnostics[-1].status[0].level == ERROR,
                        message='an ERROR diagnostic')
    level, message, values = status(diagnostics)
    assert '/second_commander' in message and '/test_probe' in message
    assert values['commander_conflict'] == 'True'
    second_commander.close()  # one commander again: after the window its commands act
    ros_node.spin_until(lambda: listener.samples[-1][3] == 1.0, message='commands accepted')


def test_enable_clears_a_commander_conflict(make_driver, ros_node, second_commander):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    make_driver(**LOCKSTEP, commander_window=60.0)
    listener.wait_for(20)
    second_commander.command_once(2.0)
    ros_node.spin_until(lambda: listener.samples[-1][3] == 0.0, message='0 V in the conflict')
    second_commander.close()
    client = ros_node.node.create_client(SetBool, '/pms_driver/enable')
    assert ros_node.call(client, SetBool.Request(data=True)).success
    ros_node.spin_until(lambda: listener.samples[-1][3] == 1.0, message='commands accepted')


def test_single_commander_can_be_turned_off(make_driver, ros_node, second_commander):
    listener = Listener(ros_node, answer=lambda k: 1.0)
    driver = make_driver(**LOCKSTEP, commander_window=60.0)
    listener.wait_for(20)
    second_commander.command_once(2.0)
    ros_node.spin_until(lambda: listener.samples[-1][3] == 0.0, message='0 V in the conflict')
    assert driver.set_parameters([Parameter('single_commander', value=False)])[0].successful
    ros_node.spin_until(lambda: listener.samples[-1][3] == 1.0, message='commands accepted')


def test_a_refilled_joint_state_message_equals_a_new_one():
    from pms_sim.simulator import Sample
    reused = interface.joint_state_message(Sample(0.0, 1.0, -2.0, 0.5), stamp_ns=3_000_000_007)
    for sample, stamp_ns in ((Sample(0.1, 0.25, 4.0, -1.5), 5_999_999_999),
                             (Sample(0.0, 0.0, 0.0, 0.0), 0)):
        refilled = interface.joint_state_message(sample, stamp_ns=stamp_ns, message=reused)
        assert refilled is reused
        # compared as messages: CDR padding bytes are not initialised by the serialiser
        assert refilled == interface.joint_state_message(sample, stamp_ns=stamp_ns)
        assert (refilled.header.stamp.sec, refilled.header.stamp.nanosec) == divmod(
            stamp_ns, 1_000_000_000)
        assert interface.read_joint_state(refilled)[1:] == sample[1:]
