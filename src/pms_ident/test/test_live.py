"""The live view's core (no ROS): rig topics, channel plans, parameter names, drop counts."""

import pytest

from pms_ident.live import (GapCounter, LiveError, plan_channels, parameter_name, rig_topics,
                            split_parameter_name)

JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'


@pytest.mark.parametrize('namespace', ['', '/', '/rig2', 'rig2/'], ids=str)
def test_rig_topics_are_in_the_namespace_except_absolute_ones(namespace):
    prefix = '/rig2' if 'rig2' in namespace else ''
    topics = rig_topics(namespace)
    assert topics[0] == f'{prefix}/joint_states'
    assert f'{prefix}/velocity_controller/state' in topics
    assert f'{prefix}/velocity_setpoint_stamped' in topics  # the lab's lockstep sinusoids
    assert f'{prefix}/experiment/segments' in topics
    assert '/diagnostics' in topics
    assert len(set(topics)) == len(topics)


def test_a_topic_gets_a_channel_when_it_has_publishers_of_one_type():
    wanted = ['/joint_states', '/voltage_command', '/velocity_setpoint']
    graph = {'/joint_states': [JOINT_STATE, JOINT_STATE], '/voltage_command': [FLOAT64],
             '/velocity_setpoint': [], '/other': [FLOAT64]}
    plan = plan_channels(wanted, graph, {})
    assert plan.add == {'/joint_states': JOINT_STATE, '/voltage_command': FLOAT64}
    assert plan.remove == ()


def test_a_channel_goes_with_its_publishers_or_when_its_type_changes():
    open_channels = {'/joint_states': JOINT_STATE, '/voltage_command': FLOAT64}
    plan = plan_channels(['/joint_states', '/voltage_command'],
                         {'/joint_states': ['std_msgs/msg/String']}, open_channels)
    assert plan.remove == ('/joint_states', '/voltage_command')
    assert plan.add == {'/joint_states': 'std_msgs/msg/String'}
    assert plan_channels(['/joint_states'], {'/joint_states': [JOINT_STATE]},
                         {'/joint_states': JOINT_STATE}) == plan_channels([], {}, {})


def test_a_topic_with_publishers_of_several_types_is_not_served():
    plan = plan_channels(['/x'], {'/x': [FLOAT64, JOINT_STATE]}, {'/x': FLOAT64})
    assert plan.ambiguous == {'/x': (JOINT_STATE, FLOAT64)}
    assert plan.remove == ('/x',) and plan.add == {}


@pytest.mark.parametrize('node, name', [('/velocity_controller', 'p'),
                                        ('/rig2/pms_driver', 'sim.noise_std')], ids=str)
def test_parameter_names_round_trip(node, name):
    assert split_parameter_name(parameter_name(node, name)) == (node, name)


@pytest.mark.parametrize('name', ['velocity_controller.p', '/velocity_controller',
                                  '/velocity_controller.', '/.p', '/rig2/.p'], ids=str)
def test_malformed_parameter_names_are_refused_with_the_form(name):
    with pytest.raises(LiveError, match='/node.parameter'):
        split_parameter_name(name)


def test_gap_counter_counts_the_sequence_numbers_never_seen():
    counter = GapCounter()
    assert [counter.observe(n) for n in (1, 2, 5, 6, 10)] == [0, 0, 2, 0, 3]
    assert (counter.received, counter.dropped) == (5, 5)
    assert counter.observe(1) == 0  # a restarted publisher counts from 1 again
    assert counter.observe(None) == 0 and counter.received == 7


def test_the_shipped_layout_is_the_one_built_and_shows_only_rig_topics():
    import json
    import re
    from pathlib import Path

    from pms_ident.live_layout import lab_layout
    shipped = Path(__file__).resolve().parents[1] / 'config' / 'pms_lab.json'
    text = lab_layout().to_json()
    assert json.loads(shipped.read_text()) == json.loads(text), \
        'regenerate: python -m pms_ident.live_layout src/pms_ident/config/pms_lab.json'
    topics = set(re.findall(r'"(?:value|topicPath|topicToRender)":"(/[a-z_/]+)', text))
    assert {t.partition('.')[0] for t in topics} <= set(rig_topics(''))
    assert '"panelType":"Parameters"' in text
