"""The lab's rig options (namespace, domain): core tier, no process started."""

import pytest

from pms_ident.lab.main import environment_domain, main
from pms_ident.lab.options import LabError, LabOptions


@pytest.mark.parametrize('given, namespace', [('', ''), ('/', ''), ('rig2', '/rig2'),
                                              ('/lab/rig2/', '/lab/rig2')])
def test_the_namespace_is_made_absolute(given, namespace):
    options = LabOptions(output='out', namespace=given)
    assert options.namespace == namespace
    assert options.qualified('joint_states') == f'{namespace}/joint_states'
    assert options.remappings() == ({'__ns': namespace} if namespace else {})


@pytest.mark.parametrize('bad', ['2rig', '/rig 2', '/rig-2'])
def test_a_bad_namespace_is_refused_with_the_rule(bad):
    with pytest.raises(LabError, match='ROS namespace such as /rig2'):
        LabOptions(output='out', namespace=bad)


@pytest.mark.parametrize('environ, domain', [({}, None), ({'ROS_DOMAIN_ID': ''}, None),
                                             ({'ROS_DOMAIN_ID': '7'}, 7),
                                             ({'ROS_DOMAIN_ID': ' 0 '}, 0)])
def test_an_explicit_ros_domain_id_is_respected(environ, domain):
    assert environment_domain(environ) == domain


@pytest.mark.parametrize('value', ['seven', '-1', '102'])
def test_a_bad_ros_domain_id_is_refused(value):
    with pytest.raises(LabError, match='ROS_DOMAIN_ID'):
        environment_domain({'ROS_DOMAIN_ID': value})


@pytest.mark.parametrize('argv, words', [
    (['--domain', '102'], '--domain'), (['--namespace', '/rig-2'], 'namespace'),
    (['--jobs', '7'], '--jobs'), (['--jobs', '2', '--live'], 'one domain'),
    (['--jobs', '2', '--backend', 'serial', '--serial-port', '/dev/null'], 'one experiment')],
    ids=['domain-out-of-range', 'bad-namespace', 'jobs-out-of-range', 'jobs-with-live',
         'jobs-on-a-rig'])
def test_bad_rig_options_stop_the_lab_with_one_usage_line(capsys, argv, words):
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith('lab: error:') and words in error
