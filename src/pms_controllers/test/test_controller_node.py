"""Node-tier tests of the controller nodes, and static checks of the launch files.

Each node runs in-process with the probe's own rclpy Context (conftest ``ros_node``) on a
private domain; samples go in and commands come out through real topics. The launch files
are checked without importing launch (not installable here): parsed with ``ast``.
"""

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from pms_controllers.controller_node import (GAIN_PARAMETERS, STATE_FIELDS, _state_values,
                                             controller_params)
from pms_controllers.pid import Pid, PidGains, PidState
from pms_controllers.position_node import PositionControllerNode
from pms_controllers.velocity_node import VelocityControllerNode
from pms_driver import interface
from pms_driver.node_tools import StartupError

PACKAGE = Path(__file__).resolve().parents[1]
SRC = PACKAGE.parent
CONFIG = PACKAGE / 'config'
NODES = {'velocity': VelocityControllerNode, 'position': PositionControllerNode}
#: Sample period [ns] of the fake driver (1 kHz) and the node's first-sample hint.
PERIOD_NS = 1_000_000
DT = PERIOD_NS * 1e-9
COLUMN = {name: index for index, name in enumerate(STATE_FIELDS)}
#: The velocity PI of config/velocity_controller.yaml, rounded: p [V per rad/s], i [V per rad].
PI = {'p': 0.0178, 'i': 2.34, 'setpoint_weight': 0.667}


class Harness:
    """A controller node plus the probe's publishers and recorders around it."""

    def __init__(self, probe, node):
        self.probe, self.node = probe, node
        probe.executor.add_node(node)
        self.commands, self.states, self.labels = [], [], set()
        name = node.get_name()
        self._samples = probe.node.create_publisher(JointState, interface.JOINT_STATES,
                                                    interface.SAMPLE_QOS)
        self._setpoints = probe.node.create_publisher(Float64, node.loop.setpoint_topic,
                                                      interface.COMMAND_QOS)
        subs = [probe.node.create_subscription(
                    Float64, interface.VOLTAGE_COMMAND,
                    lambda msg: self.commands.append(msg.data), interface.COMMAND_QOS),
                probe.node.create_subscription(
                    Float64MultiArray, f'/{name}/state', self._on_state, interface.SAMPLE_QOS)]
        probe.spin_until(lambda: (self._samples.get_subscription_count() > 0
                                  and self._setpoints.get_subscription_count() > 0
                                  and all(sub.get_publisher_count() > 0 for sub in subs)),
                         timeout=10.0, message='the node and the probe to match')

    def _on_state(self, msg):
        self.states.append(np.array(msg.data))
        self.labels.add(tuple(dim.label for dim in msg.layout.dim))

    def close(self):
        self.probe.executor.remove_node(self.node)
        self.node.destroy_node()

    def publish(self, k, *, position=0.0, velocity=0.0, effort=None):
        """Publish sample k (stamp k periods) without waiting.

        ``effort`` [V] defaults to the last command (a driver that applied what it was told).
        """
        if effort is None:
            effort = self.commands[-1] if self.commands else 0.0
        msg = JointState(name=[interface.JOINT_NAME], position=[position], velocity=[velocity],
                         effort=[effort])
        msg.header.stamp = interface.time_message(k * PERIOD_NS)
        self._samples.publish(msg)

    def send(self, k, *, answered=True, **reading):
        """Publish sample k; wait for its state (and command); return the command or None."""
        states, commands = len(self.states) + 1, len(self.commands) + answered
        self.publish(k, **reading)
        self.probe.spin_until(lambda: len(self.states) >= states
                              and len(self.commands) >= commands, timeout=10.0,
                              message=f'the answer to sample {k}')
        return self.commands[-1] if answered else None

    def refuse(self, k, **reading):
        """Publish sample k and wait until the node has refused it."""
        refused = self.node.refused_samples + 1
        self.publish(k, **reading)
        self.probe.spin_until(lambda: self.node.refused_samples >= refused, timeout=10.0,
                              message=f'sample {k} to be refused')

    def set_setpoint(self, value):
        """Publish a setpoint and wait until the node holds it (or refused it)."""
        self._setpoints.publish(Float64(data=value))
        before = self.node.setpoint
        self.probe.spin_until(lambda: self.node.setpoint != before or not math.isfinite(value)
                              or abs(value) > self.node.loop.setpoint_limit, timeout=10.0,
                              message='the setpoint message')

    def set(self, **values):
        """Set parameters through the node's callbacks; return the SetParametersResults."""
        return self.node.set_parameters([Parameter(k, value=v) for k, v in values.items()])


@pytest.fixture
def make_node(ros_node):
    """Build a Harness per call (loop name and parameter overrides); closed at teardown."""
    harnesses = []

    def make(loop, *, cli_args=None, **overrides):
        node = NODES[loop](context=ros_node.node.context, cli_args=cli_args,
                           parameter_overrides=[Parameter(k, value=v)
                                                for k, v in overrides.items()])
        harnesses.append(Harness(ros_node, node))
        return harnesses[-1]

    yield make
    for harness in harnesses:
        harness.close()


# ---- parameters ---------------------------------------------------------------------------
@pytest.mark.parametrize('loop, p_unit', [('velocity', '[V per rad/s]'),
                                          ('position', '[V per rad]')], ids=list(NODES))
def test_descriptors_give_units_ranges_and_choices(make_node, loop, p_unit):
    node = make_node(loop).node
    names = [*GAIN_PARAMETERS, 'setpoint', 'enabled', 'sample_period']
    descriptors = dict(zip(names, node.describe_parameters(names)))
    assert p_unit in descriptors['p'].description
    for name, descriptor in descriptors.items():
        assert '[' in descriptor.description or name in ('antiwindup_strategy', 'enabled')
        assert not descriptor.read_only
        if descriptor.type == ParameterType.PARAMETER_DOUBLE:
            assert len(descriptor.floating_point_range) == 1, name
    assert descriptors['p'].floating_point_range[0].from_value == 0.0
    assert descriptors['u_clamp_max'].floating_point_range[0].to_value == 2.5
    strategy = descriptors['antiwindup_strategy'].additional_constraints
    assert all(choice in strategy for choice in ('back_calculation', 'none'))


@pytest.mark.parametrize('values, words', [
    ({'p': -1.0}, 'p'), ({'i': math.nan}, 'i'), ({'d': math.inf}, 'd'),
    ({'p': 1}, 'type'), ({'u_clamp_min': 2.0, 'u_clamp_max': 1.0}, 'u_clamp_min'),
    ({'u_clamp_min': 2.5}, 'u_clamp_max'), ({'setpoint_weight': 1.5}, 'setpoint_weight'),
    ({'antiwindup_strategy': 'clamp'}, 'antiwindup_strategy'),
    ({'setpoint': math.nan}, 'setpoint'), ({'sample_period': 0.0}, 'sample_period'),
], ids=['negative', 'nan', 'inf', 'integer', 'empty-clamp', 'empty-clamp-one-side',
        'weight', 'strategy', 'setpoint-nan', 'period'])
def test_invalid_values_are_refused_with_a_reason(make_node, values, words):
    harness = make_node('velocity', **PI)
    before = {name: harness.node.get_parameter(name).value for name in values}
    results = harness.set(**values) if len(values) == 1 else [
        harness.node.set_parameters_atomically(
            [Parameter(k, value=v) for k, v in values.items()])]
    assert not any(result.successful for result in results)
    assert any(words in result.reason for result in results), results
    assert {name: harness.node.get_parameter(name).value for name in values} == before
    assert harness.node._pid.pending_gains is None


def test_invalid_start_up_parameters_stop_the_node_with_the_reason(ros_node):
    with pytest.raises(StartupError, match='u_clamp_min'):
        VelocityControllerNode(context=ros_node.node.context, parameter_overrides=[
            Parameter('u_clamp_min', value=1.0), Parameter('u_clamp_max', value=0.5)])


@pytest.mark.parametrize('loop', list(NODES))
def test_design_parameter_file_loads(make_node, loop):
    path = CONFIG / f'{loop}_controller.yaml'
    expected = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    node = make_node(loop, cli_args=['--ros-args', '--params-file', str(path)]).node
    assert node._pid.gains == PidGains(**expected)
    assert set(expected) <= {param.name for param in controller_params(node.loop)}


# ---- the law on samples -------------------------------------------------------------------
def test_every_sample_is_answered_with_the_core_law(make_node):
    harness = make_node('velocity', setpoint=100.0, **PI)
    reference = Pid(PidGains(**PI))
    speeds = [0.0, 12.0, 30.0, 55.0, 70.0, 84.0, 95.0]
    for k, speed in enumerate(speeds):
        # the first dt is the sample_period hint, later ones the stamp differences
        assert harness.send(k, velocity=speed) == pytest.approx(
            reference.step(100.0, speed, DT), rel=1e-12)
    state = harness.states[-1]
    assert state[COLUMN['stamp']] == pytest.approx((len(speeds) - 1) * DT)
    assert state[COLUMN['measurement']] == speeds[-1]
    assert state[COLUMN['dt']] == pytest.approx(DT)
    assert math.isnan(state[COLUMN['measurement_rate']])
    assert len(harness.commands) == len(speeds)
    assert harness.labels == {(','.join(STATE_FIELDS),)}


def test_position_loop_uses_the_tachometer_as_the_rate(make_node):
    harness = make_node('position', p=0.4, d=0.004, setpoint=1.0)
    harness.send(0, position=0.0, velocity=0.0)
    output = harness.send(1, position=0.2, velocity=30.0)
    state = harness.states[-1]
    assert state[COLUMN['d_term']] == pytest.approx(-0.004 * 30.0)
    assert state[COLUMN['measurement_rate']] == 30.0
    assert output == pytest.approx(0.4 * (1.0 - 0.2) - 0.004 * 30.0)


def test_gain_change_applies_at_the_next_sample_without_a_jump(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    outputs = [harness.send(k, velocity=48.0) for k in range(20)]
    results = harness.set(p=2.0 * PI['p'])
    assert results[0].successful
    assert harness.node._pid.gains.p == PI['p']  # swapped at the top of the next step
    after = harness.send(20, velocity=48.0)
    state = harness.states[-1]
    weighted = PI['setpoint_weight'] * 50.0 - 48.0
    assert state[COLUMN['p_term']] == pytest.approx(2.0 * PI['p'] * weighted)
    # bumpless: only the integral's own increment i e dt separates the two outputs
    assert after - outputs[-1] == pytest.approx(PI['i'] * 2.0 * DT, rel=1e-9)


def test_setpoint_topic_sets_r_and_refuses_nan(make_node):
    harness = make_node('velocity', setpoint=10.0, **PI)
    harness.set_setpoint(20.0)
    assert harness.node.setpoint == 20.0
    for bad in (math.nan, math.inf, 5000.0):
        harness.set_setpoint(bad)
    harness.send(0, velocity=0.0)
    assert harness.states[-1][COLUMN['setpoint']] == 20.0
    assert harness.set(setpoint=-30.0)[0].successful
    harness.send(1, velocity=0.0)
    assert harness.states[-1][COLUMN['setpoint']] == -30.0


def test_the_setpoint_parameter_follows_the_topic(make_node):
    harness = make_node('velocity', setpoint=104.7, **PI)
    harness.set_setpoint(50.0)
    # one source of truth: a parameter dump shows what the loop tracks
    harness.probe.spin_until(lambda: harness.node.get_parameter('setpoint').value == 50.0,
                             timeout=10.0, message='the setpoint parameter to follow the topic')
    harness.send(0, velocity=0.0)
    assert harness.states[-1][COLUMN['setpoint']] == 50.0
    # a value streamed every sample reaches the parameter as the newest one, once per period
    for value in (51.0, 52.0, 53.0):
        harness.set_setpoint(value)
    harness.probe.spin_until(lambda: harness.node.get_parameter('setpoint').value == 53.0,
                             timeout=10.0, message='the newest setpoint in the parameter')
    assert harness.set(setpoint=20.0)[0].successful and harness.node.setpoint == 20.0


def test_a_stamped_setpoint_pairs_with_the_next_sample_and_holds_it_back(make_node):
    harness = make_node('velocity', setpoint=10.0, **PI)
    probe = harness.probe
    stamped = probe.node.create_publisher(
        JointState, interface.STAMPED_SETPOINTS[interface.VELOCITY_SETPOINT][0],
        interface.COMMAND_QOS)
    probe.spin_until(lambda: stamped.get_subscription_count() > 0, message='a match')

    def answer(k, value):
        stamped.publish(interface.stamped_setpoint_message(
            value, stamp_ns=k * PERIOD_NS, field='velocity'))

    answer(0, None)  # the source's link probe
    probe.spin_until(lambda: harness.node.follows_stamped_setpoints, message='the probe')
    harness.send(0)
    assert harness.states[-1][COLUMN['setpoint']] == 10.0
    # sample 1 waits for the answer to sample 0
    harness.publish(1)
    probe.spin_until(lambda: harness.node.awaits_stamped_setpoint, message='sample 1 held')
    assert len(harness.states) == 1
    answer(0, 20.0)
    answer(1, 30.0)  # already there: it must wait for sample 2
    probe.spin_until(lambda: len(harness.states) == 2, message='the answer to sample 1')
    assert harness.states[-1][COLUMN['setpoint']] == 20.0
    harness.send(2)
    assert harness.states[-1][COLUMN['setpoint']] == 30.0
    # the source leaves without answering sample 2: sample 3 is answered all the same
    harness.publish(3)
    probe.node.destroy_publisher(stamped)
    probe.spin_until(lambda: len(harness.states) == 4, message='the answer to sample 3')
    assert harness.states[-1][COLUMN['setpoint']] == 30.0


def test_disable_commands_zero_once_then_silent_and_enable_is_bumpless(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    for k in range(10):
        applied = harness.send(k, velocity=45.0)
    assert harness.set(enabled=False)[0].successful
    assert harness.send(10, velocity=45.0, effort=applied) == 0.0
    harness.send(11, velocity=44.0, answered=False)
    harness.send(12, velocity=43.0, answered=False)
    assert harness.states[-1][COLUMN['enabled']] == 0.0
    assert harness.set(enabled=True)[0].successful
    # another node drove 0.8 V meanwhile: the controller takes over from there
    assert harness.send(13, velocity=43.0, effort=0.8) == pytest.approx(0.8)
    assert harness.states[-1][COLUMN['enabled']] == 1.0
    assert len(harness.commands) == 10 + 1 + 1  # samples 11 and 12 were not answered


def test_disable_enable_disable_between_samples_still_commands_zero_once(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    harness.send(0, velocity=0.0)
    for enabled in (False, True, False):
        assert harness.set(enabled=enabled)[0].successful
    assert harness.send(1, velocity=0.0) == 0.0
    harness.send(2, velocity=0.0, answered=False)
    assert len(harness.commands) == 2


def test_sample_without_a_finite_reading_is_not_answered(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    harness.send(0, velocity=0.0)
    harness.refuse(1, velocity=math.nan)
    harness.send(2, velocity=0.0)  # in order after the refused one
    assert len(harness.commands) == 2 and len(harness.states) == 2
    assert harness.states[-1][COLUMN['dt']] == pytest.approx(2 * DT)


def test_a_duplicate_sample_is_answered_once(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    harness.send(0, velocity=0.0)
    harness.send(1, velocity=5.0)
    harness.refuse(1, velocity=5.0)
    harness.send(2, velocity=9.0)  # in order after the duplicate
    assert len(harness.commands) == 3 and len(harness.states) == 3
    assert harness.states[-1][COLUMN['dt']] == pytest.approx(DT)


def test_time_going_back_resets_the_controller(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    first = harness.send(0, velocity=0.0)
    for k in range(1, 30):
        harness.send(k, velocity=10.0)
    harness.refuse(0, velocity=0.0)  # older than sample 29: out of order
    # the second older sample in order after it: the driver restarted, a fresh start
    assert harness.send(1, velocity=0.0) == first
    assert len(harness.commands) == 31
    assert harness.states[-1][COLUMN['refused_samples']] == 1.0


def test_an_out_of_order_sample_is_not_answered(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    for k in range(10):
        harness.send(k, velocity=10.0)
    harness.refuse(5, velocity=80.0)  # stale: older than sample 9
    output = harness.send(10, velocity=10.0)
    assert len(harness.commands) == 11 and len(harness.states) == 11
    assert harness.states[-1][COLUMN['dt']] == pytest.approx(DT)
    assert harness.states[-1][COLUMN['refused_samples']] == 1.0
    assert harness.states[-1][COLUMN['measurement']] == 10.0  # built on sample 10
    assert output == harness.commands[-1]


def test_gap_limits_follow_the_sample_period(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    limits = harness.node._pid.gap_limits
    assert (limits.max_integration_dt, limits.max_sample_gap) == pytest.approx((2 * DT, 10 * DT))
    assert harness.set(sample_period=0.002, max_gap_periods=4.0)[0].successful
    limits = harness.node._pid.gap_limits
    assert (limits.max_integration_dt, limits.max_sample_gap) == pytest.approx((0.004, 0.008))
    result, = harness.set(max_integration_periods=0.5)
    assert not result.successful and 'max_integration_periods' in result.reason


def test_a_gap_restarts_from_the_applied_voltage_and_is_counted(make_node):
    harness = make_node('velocity', setpoint=50.0, **PI)
    for k in range(5):
        harness.send(k, velocity=40.0)
    # 51 periods later, a gap over which the driver held 0.3 V: a bumpless restart from it
    assert harness.send(5 + 50, velocity=45.0, effort=0.3) == pytest.approx(0.3)
    state = harness.states[-1]
    assert state[COLUMN['sample_gaps']] == 1.0 and not state[COLUMN['integrating']]
    before = state[COLUMN['i_term']]
    harness.send(5 + 50 + 3, velocity=45.0, effort=harness.commands[-1])  # 2 of 3 periods
    assert harness.states[-1][COLUMN['i_term']] - before == pytest.approx(
        PI['i'] * 5.0 * 2 * DT)


# ---- launch files -------------------------------------------------------------------------
SIM_LAUNCH = SRC / 'pms_driver' / 'launch' / 'sim.launch.py'
LAUNCH_FILES = [*sorted((PACKAGE / 'launch').glob('*.launch.py')), SIM_LAUNCH,
                *sorted((SRC / 'pms_ident' / 'launch').glob('*.launch.py'))]


def calls(tree, name):
    """Return the calls of ``name(...)`` in ``tree``."""
    return [node for node in ast.walk(tree) if isinstance(node, ast.Call)
            and getattr(node.func, 'id', getattr(node.func, 'attr', None)) == name]


def keyword(call, name):
    return next((kw.value for kw in call.keywords if kw.arg == name), None)


def share_path(call):
    """(package, relative path) of PathJoinSubstitution([FindPackageShare('pkg'), 'a', ...])."""
    first, *rest = call.args[0].elts
    assert calls(first, 'FindPackageShare'), ast.unparse(call)
    return first.args[0].value, Path(*[part.value for part in rest])


def console_scripts(package):
    setup = ast.parse((SRC / package / 'setup.py').read_text())
    entries = next(keyword(call, 'entry_points') for call in calls(setup, 'setup'))
    scripts = ast.literal_eval(entries)['console_scripts']
    return {entry.split('=')[0].strip() for entry in scripts}


def declared(tree):
    return {call.args[0].value for call in calls(tree, 'DeclareLaunchArgument')}


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=[path.name for path in LAUNCH_FILES])
def test_launch_file_is_thin_and_refers_to_what_exists(path):
    tree = ast.parse(path.read_text())
    functions = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
    assert functions == {'generate_launch_description'}
    modules = {node.module.split('.')[0] for node in tree.body
               if isinstance(node, ast.ImportFrom)}
    assert modules <= {'launch', 'launch_ros'}
    nodes = calls(tree, 'Node')
    assert nodes or calls(tree, 'IncludeLaunchDescription')
    for node in nodes:
        package, executable = (keyword(node, name).value for name in ('package', 'executable'))
        assert executable in console_scripts(package)
    arguments = declared(tree)
    for join in calls(tree, 'PathJoinSubstitution'):
        package, relative = share_path(join)
        assert (SRC / package / relative).is_file(), relative
        if relative.suffix == '.py':
            arguments |= declared(ast.parse((SRC / package / relative).read_text()))
    used = {call.args[0].value for call in calls(tree, 'LaunchConfiguration')}
    assert used <= arguments


def test_sim_launch_arguments_match_the_driver_parameters():
    from pms_driver.driver_node import DRIVER_PARAMS

    tree = ast.parse(SIM_LAUNCH.read_text())
    params = {param.name: param for param in DRIVER_PARAMS}
    for call in calls(tree, 'DeclareLaunchArgument'):
        name = call.args[0].value
        if name == 'namespace':
            continue  # the node's, not a parameter
        choices = keyword(call, 'choices')
        default = keyword(call, 'default_value').value
        if choices is not None:
            assert sorted(ast.literal_eval(choices)) == sorted(params[name].choices)
            assert default in params[name].choices
        else:
            assert type(params[name].default)(default) == params[name].default
    assert declared(tree) == {'namespace', 'backend', 'preset', 'rate_hz', 'time_mode',
                              'lockstep_subscribers', 'seed'}
    node, = calls(tree, 'Node')
    mapping, = keyword(node, 'parameters').elts
    assert {key.value for key in mapping.keys} <= set(params)


@pytest.mark.parametrize('loop', list(NODES))
def test_control_launch_sets_only_controller_parameters(loop):
    tree = ast.parse((PACKAGE / 'launch' / f'{loop}_control.launch.py').read_text())
    node, = calls(tree, 'Node')
    assert keyword(node, 'name').value == NODES[loop].loop.node_name
    names = {param.name for param in controller_params(NODES[loop].loop)}
    for mapping in ast.walk(keyword(node, 'parameters')):
        if isinstance(mapping, ast.Dict):
            assert {key.value for key in mapping.keys} <= names


def launch_configuration(value):
    """Return the name of ``LaunchConfiguration('name')`` in ``value``, else None."""
    if isinstance(value, ast.Call) and getattr(value.func, 'id', None) == 'LaunchConfiguration':
        return value.args[0].value
    return None


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=[path.name for path in LAUNCH_FILES])
def test_every_launch_file_takes_a_namespace_for_all_its_nodes(path):
    tree = ast.parse(path.read_text())
    namespace, = [call for call in calls(tree, 'DeclareLaunchArgument')
                  if call.args[0].value == 'namespace']
    assert keyword(namespace, 'default_value').value == ''
    for node in calls(tree, 'Node'):
        assert launch_configuration(keyword(node, 'namespace')) == 'namespace', \
            ast.unparse(node)
    for include in calls(tree, 'IncludeLaunchDescription'):
        # an include inherits the namespace configuration, or is handed its own
        arguments = keyword(include, 'launch_arguments')
        if arguments is not None:
            mapping, = [node for node in ast.walk(arguments) if isinstance(node, ast.Dict)]
            assert 'namespace' in {key.value for key in mapping.keys}


def test_experiment_record_names_bags_as_ros2_bag_and_stops_without_its_recorder():
    tree = ast.parse((SRC / 'pms_ident' / 'launch' / 'experiment_record.launch.py').read_text())
    bag, = [call for call in calls(tree, 'DeclareLaunchArgument') if call.args[0].value == 'bag']
    assert keyword(bag, 'default_value').value == ''  # the recorder's rosbag2_<time>
    recorder, = [node for node in calls(tree, 'Node')
                 if keyword(node, 'executable').value == 'recorder']
    on_exit = keyword(recorder, 'on_exit')
    assert on_exit is not None and calls(on_exit, 'Shutdown'), ast.unparse(recorder)
    output, = [value for mapping in ast.walk(keyword(recorder, 'parameters'))
               if isinstance(mapping, ast.Dict)
               for key, value in zip(mapping.keys, mapping.values) if key.value == 'output']
    # a string, also when empty (an untyped '' would reach the node as a YAML null)
    assert calls(output, 'ParameterValue') and keyword(output, 'value_type').id == 'str'


def test_classroom_launch_starts_each_rig_scoped_in_its_namespace():
    tree = ast.parse((PACKAGE / 'launch' / 'classroom.launch.py').read_text())
    assert declared(tree) == {'rigs', 'namespace'}
    group, = calls(tree, 'GroupAction')
    assert keyword(group, 'scoped').value is True
    include, = calls(group, 'IncludeLaunchDescription')
    join, = calls(tree, 'PathJoinSubstitution')
    assert share_path(join) == ('pms_controllers', Path('launch', 'velocity_control.launch.py'))
    mapping, = [node for node in ast.walk(keyword(include, 'launch_arguments'))
                if isinstance(node, ast.Dict)]
    rig = dict(zip((key.value for key in mapping.keys), mapping.values))
    assert set(rig) == {'namespace', 'seed'}
    # the included file and the driver it includes take these arguments
    rig_file = ast.parse((PACKAGE / 'launch' / 'velocity_control.launch.py').read_text())
    assert set(rig) <= declared(rig_file) | declared(ast.parse(SIM_LAUNCH.read_text()))
    # rig k of N: '/rigk' under the namespace argument
    function, = [node for node in ast.walk(tree)
                 if isinstance(node, ast.FunctionDef) and node.name == 'rigs']
    namespace = ast.unparse(rig['namespace'])
    assert namespace == "f'{above}/rig{k}'", namespace
    loop, = [node for node in ast.walk(function) if isinstance(node, ast.comprehension)]
    assert ast.unparse(loop.iter) == 'range(1, count + 1)'


def test_state_layout_labels_every_field():
    assert len(set(STATE_FIELDS)) == len(STATE_FIELDS)
    pid_fields = {field.name for field in dataclasses.fields(Pid(PidGains()).state)}
    assert set(STATE_FIELDS) - {'stamp', 'refused_samples'} == pid_fields


def test_state_values_put_every_field_at_its_index():
    fields = dataclasses.fields(PidState)
    state = PidState(**{field.name: index + 2 for index, field in enumerate(fields)})
    values = _state_values(0.5, state, 99)
    expected = {'stamp': 0.5, 'refused_samples': 99.0,
                **{name: float(value) for name, value in state.as_dict().items()}}
    assert list(values) == [expected[name] for name in STATE_FIELDS]
