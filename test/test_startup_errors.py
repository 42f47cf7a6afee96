"""System tests: an unusable command line or parameter file stops every node in one line.

The installed executables run as processes (what ``ros2 run`` starts); each must exit with
code 2 and one ``error:`` line on stderr that names the file or argument, never a
traceback, and never start on silent defaults.
"""

import subprocess

import pytest

from pms_driver.processes import executable_path

EXECUTABLES = [('pms_controllers', 'velocity_controller'), ('pms_driver', 'driver'),
               ('pms_ident', 'recorder')]
OTHER_NODE = '/other_node:\n  ros__parameters:\n    p: 1.0\n'


def run(package, executable, args, env, cwd):
    return subprocess.run([str(executable_path(package, executable)), '--ros-args', *args],
                          env=env, cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('package, executable', EXECUTABLES, ids=[e for _, e in EXECUTABLES])
@pytest.mark.parametrize('content, args, words', [
    (None, ['--params-file', '{missing}'], 'No such file'),
    ('a: [1\n', ['--params-file', '{file}'], 'not valid YAML'),
    ('', ['--params-file', '{file}'], 'empty'),
    ('- 1\n', ['--params-file', '{file}'], 'not a ROS parameter file'),
    (OTHER_NODE, ['--params-file', '{file}'], 'no entry for node'),
    (None, ['-p', 'p:='], "'-p p:='"),
    (None, ['-p', 'x:=[1'], "'-p x:=[1'"),
], ids=['missing', 'malformed', 'empty', 'not-a-mapping', 'other-node', 'no-value',
        'unclosed-list'])
def test_bad_start_up_input_is_one_line_and_exit_2(tmp_path, ros_env, package, executable,
                                                   content, args, words):
    path = tmp_path / 'params.yaml'
    if content is not None:
        path.write_text(content)
    args = [arg.format(file=path, missing=tmp_path / 'missing.yaml') for arg in args]
    result = run(package, executable, args, ros_env, tmp_path)
    errors = [line for line in result.stderr.splitlines() if line.startswith('error:')]
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr
    assert len(errors) == 1 and words in errors[0], result.stderr
    if '--params-file' in args:
        assert args[1] in errors[0]


def test_unset_discovery_range_defaults_to_this_machine(ros_env, tmp_path):
    env = {key: value for key, value in ros_env.items()
           if key != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    path = tmp_path / 'params.yaml'
    path.write_text(OTHER_NODE)  # stops the node right after it has started
    result = run('pms_controllers', 'velocity_controller', ['--params-file', str(path)], env,
                 tmp_path)
    assert result.returncode == 2
    assert 'discovery: this machine only' in result.stderr + result.stdout


def test_a_stamped_voltage_program_is_refused(ros_env, tmp_path):
    # the driver takes std_msgs/Float64 only: only a controller setpoint has a stamped form
    result = run('pms_ident', 'experiment', ['-p', 'stamped_target:=true'], ros_env, tmp_path)
    errors = [line for line in result.stderr.splitlines() if line.startswith('error:')]
    assert result.returncode == 1, result.stderr  # a node that cannot start, not a usage error
    assert len(errors) == 1 and "needs a setpoint target, not 'voltage_command'" in errors[0]
