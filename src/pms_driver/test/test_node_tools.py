"""Node plumbing without a node: parameter-file checks, node-key matching, DDS defaults."""

import xml.etree.ElementTree as ElementTree

import pytest

from pms_driver.node_tools import (FAST_HEARTBEAT_PROFILE, UsageError, _key_matches,
                                   check_parameter_file, default_to_fast_heartbeat,
                                   default_to_local_discovery, parameter_files)


@pytest.mark.parametrize('key, name, matches', [
    ('/**', '/velocity_controller', True), ('/**', '/rig2/velocity_controller', True),
    ('velocity_controller', '/velocity_controller', True),
    ('/velocity_controller', '/rig2/velocity_controller', False),
    ('/rig2/velocity_controller', '/rig2/velocity_controller', True),
    ('/**/velocity_controller', '/rig2/velocity_controller', True),
    ('/*/velocity_controller', '/rig2/velocity_controller', True),
    ('/*/velocity_controller', '/velocity_controller', False),
    ('/rig*/velocity_controller', '/rig7/velocity_controller', True),
    ('/position_controller', '/velocity_controller', False)])
def test_node_keys_match_as_rcl_matches_them(key, name, matches):
    assert _key_matches(key, name) is matches


def test_parameter_files_are_found_among_the_ros_arguments():
    argv = ['node', '--params-file', 'not-ros.yaml', '--ros-args', '-p', 'a:=1',
            '--params-file', 'one.yaml', '--params-file', 'two.yaml', '--', 'x']
    assert parameter_files(argv) == ['one.yaml', 'two.yaml']


@pytest.mark.parametrize('text, words', [
    ('', 'empty'), ('# only a comment\n', 'empty'), ('a: [1\n', 'not valid YAML'),
    ('- 1\n', 'not a ROS parameter file'), ('node: {p: 1.0}\n', 'not a ROS parameter file'),
    (b'\xff\xfe: 1\n', 'not'),
], ids=['empty', 'comments', 'malformed', 'list', 'no-ros__parameters', 'not-utf8'])
def test_unusable_parameter_files_are_refused_in_one_line(tmp_path, text, words):
    path = tmp_path / 'params.yaml'
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(UsageError, match=words) as caught:
        check_parameter_file(str(path))
    assert str(path) in str(caught.value) and '\n' not in str(caught.value)


def test_a_missing_parameter_file_is_named():
    with pytest.raises(UsageError, match='/no/such.yaml: No such file'):
        check_parameter_file('/no/such.yaml')


def test_a_parameter_file_is_read(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    p: 0.5\n')
    assert check_parameter_file(str(path)) == {'/**': {'ros__parameters': {'p': 0.5}}}


def test_discovery_defaults_to_this_machine_and_respects_a_choice():
    environ = {}
    assert 'LOCALHOST' in default_to_local_discovery(environ)
    assert environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    environ = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': '7'}
    assert default_to_local_discovery(environ) == (
        'discovery: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, ROS_DOMAIN_ID=7')
    assert environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


def test_the_heartbeat_profile_is_the_default_only_where_nobody_chose_one(tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    environ = {}
    assert '50 ms' in default_to_fast_heartbeat(environ)
    # Fast DDS 2.x (Jazzy) reads the first, Fast DDS 3 the second
    assert environ == {'FASTRTPS_DEFAULT_PROFILES_FILE': str(FAST_HEARTBEAT_PROFILE),
                       'FASTDDS_DEFAULT_PROFILES_FILE': str(FAST_HEARTBEAT_PROFILE)}
    for chosen in ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/mine.xml'},
                   {'FASTDDS_DEFAULT_PROFILES_FILE': '/etc/mine.xml'},
                   {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}):
        environ = dict(chosen)
        assert default_to_fast_heartbeat(environ) is None and environ == chosen
    (tmp_path / 'DEFAULT_FASTRTPS_PROFILES.xml').write_text('<profiles/>')
    assert default_to_fast_heartbeat({}) is None  # Fast DDS reads that one by itself


def test_the_heartbeat_profile_is_installed_and_says_50_ms():
    namespace = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ElementTree.parse(FAST_HEARTBEAT_PROFILE).getroot()
    writer = root.find('p:data_writer', namespace)
    assert writer.get('is_default_profile') == 'true'
    period = writer.find('p:times/p:heartbeatPeriod', namespace)
    assert (period.findtext('p:sec', namespaces=namespace),
            period.findtext('p:nanosec', namespaces=namespace)) == ('0', '50000000')
