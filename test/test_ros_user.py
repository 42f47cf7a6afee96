"""System tests of what a ROS 2 user expects (issue 16), through the installed executables.

``ros2 launch`` is not installable here, so what the launch files do is done with the
executables they start: Ctrl-C ends every executable with exit code 0 after a clean stop
(``ros2 launch`` reports "finished cleanly"); a lockstep driver alone says what it waits
for, and that it steps on its timeout once nothing answers; a recorder without a bag name
names its bag as ``ros2 bag record`` does; three rigs in ``/rig1`` .. ``/rig3``
(``-r __ns:=/rigK``, as ``classroom.launch.py`` starts them) on one domain track their own
setpoints and report under their own /diagnostics names. The launch files themselves are
checked statically in src/pms_controllers/test/test_controller_node.py.
"""

import re
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from pms_driver import interface
from pms_driver.node_tools import default_to_fast_heartbeat
from pms_driver.processes import NodeProcess, ros_arguments

from ros_helpers import RECORDING_QOS, Listener, TopicRecorder

pytestmark = pytest.mark.system

RATE = 500.0  # [Hz]
REFERENCE_BAG = Path(__file__).resolve().parents[2] / 'shared' / 'data' / \
    'rosbag2-jazzy-reference' / 'rec_js'
VELOCITY_GAINS = Path(get_package_share_directory('pms_controllers'), 'config',
                      'velocity_controller.yaml')
#: ros2 bag record's default bag name.
ROSBAG2_NAME = re.compile(r'rosbag2_\d{4}_\d{2}_\d{2}-\d{2}_\d{2}_\d{2}')


def running(listener, mid_run=None):
    """Return a predicate: samples flow (and ``mid_run(last sample)`` holds)."""
    return lambda: len(listener.samples) > 20 and (
        mid_run is None or mid_run(listener.samples[-1]))


def node_up(ros_node, name):
    """Return a predicate: a node called ``name`` is in the graph.

    Then its process has imported its modules and built it. Samples flowing from the
    driver do not show that: a SIGINT during the imports is Python's (a traceback), not
    the node's.
    """
    return lambda: name in ros_node.node.get_node_names()


def commanding(sample):
    """Tell whether the driver applies a command (a controller runs its loop)."""
    return sample[3] != 0.0


#: executable -> (package, its parameters, whether a realtime driver runs beside it, what
#: shows it is mid-run, from the last joint_states sample (None: samples flowing), its
#: node's name)
EXECUTABLES = {
    'driver': ('pms_driver', {'rate_hz': RATE}, False, None, 'pms_driver'),
    'velocity_controller': ('pms_controllers', {'setpoint': 50.0, 'p': 0.01, 'i': 0.0,
                                                'sample_period': 1.0 / RATE}, True, commanding,
                            'velocity_controller'),
    'position_controller': ('pms_controllers', {'setpoint': 1.0, 'p': 0.5,
                                                'sample_period': 1.0 / RATE}, True, commanding,
                            'position_controller'),
    'experiment': ('pms_ident', {'sequence': ['step'], 'initial_rest': 0.05,
                                 'step.amplitudes': [1.0], 'step.hold': 1000.0,
                                 'step.both_signs': False}, True,
                   lambda sample: sample[3] == 1.0, 'experiment'),  # in its 1 V step
    'identifier': ('pms_ident', {'write_figures': False}, True, None, 'identifier'),
    'player': ('pms_ident', {'bag': str(REFERENCE_BAG), 'loop': True}, False, None, 'player'),
    'live': ('pms_ident', {'port': 0}, True, None, 'live'),
}


@pytest.mark.parametrize('executable', list(EXECUTABLES))
def test_ctrl_c_mid_run_is_a_clean_stop_with_exit_code_0(launch, ros_node, tmp_path,
                                                         executable):
    package, params, with_driver, mid_run, node_name = EXECUTABLES[executable]
    listener = Listener(ros_node, qos=RECORDING_QOS)
    if executable == 'identifier':
        params = {**params, 'output_dir': str(tmp_path / 'identification')}
    process = launch(package, executable, params=params)
    if with_driver:
        launch('pms_driver', 'driver', params={'rate_hz': RATE, 'preset': 'ideal'})
    samples_flow, up = running(listener, mid_run), node_up(ros_node, node_name)
    ros_node.spin_until(lambda: samples_flow() and up(), message=f'{executable} mid-run')
    assert process.poll() is None, process.log_path.read_text()
    assert process.stop() == 0, process.log_path.read_text()


def test_a_recorder_without_a_bag_name_records_as_ros2_bag_and_stops_cleanly(
        launch, ros_node, ros_env, tmp_path):
    listener = Listener(ros_node)
    # an empty output, as a launch file without bag:= hands it over (a parameter file)
    params = tmp_path / 'recorder.yaml'
    params.write_text("/**:\n  ros__parameters:\n    output: ''\n")
    recorder = NodeProcess('pms_ident', 'recorder', ros_arguments(parameter_files=[params]),
                           env=ros_env, log_path=tmp_path / 'recorder.log', cwd=tmp_path)
    log = tmp_path / 'recorder.log'
    try:
        ros_node.spin_until(lambda: log.exists() and 'recording into' in log.read_text(),
                            message='the recorder to start')
        launch('pms_driver', 'driver', params={'rate_hz': RATE, 'preset': 'ideal'})
        ros_node.spin_until(lambda: 'recording /joint_states' in log.read_text(),
                            message='the recorder to subscribe joint_states')
        count = len(listener.samples)
        ros_node.spin_until(lambda: len(listener.samples) > count + 100, message='samples')
        bag, = (path for path in tmp_path.iterdir() if path.is_dir())
        assert ROSBAG2_NAME.fullmatch(bag.name), bag.name
    finally:
        code = recorder.stop()
    assert code == 0, log.read_text()
    assert 'name: /joint_states' in (bag / 'metadata.yaml').read_text()
    # a second recorder on the same name never overwrites it: one line, exit code 1
    again = launch('pms_ident', 'recorder', params={'output': str(bag)})
    assert again.wait(timeout=30.0) == 1
    assert 'exists' in again.log_path.read_text()


def test_a_lockstep_driver_alone_says_what_it_waits_for(launch, ros_node):
    driver = launch('pms_driver', 'driver', params={'time_mode': 'lockstep',
                                                    'lockstep_subscribers': 2})
    waiting = 'waiting for a voltage_command publisher (0 now) and 2 joint_states reader(s)'
    # at start, and again a few seconds later while nothing answers
    ros_node.spin_until(lambda: driver.log_path.read_text().count(waiting) >= 2,
                        timeout=30.0, message='the driver to say twice what it waits for')
    Listener(ros_node)  # one reader: the report follows the count
    ros_node.spin_until(lambda: '(1 now) before sample 0' in driver.log_path.read_text(),
                        timeout=30.0, message='the report with one reader')


def test_fast_dds_reads_the_profile_where_the_nodes_put_it(ros_env, ros_node, tmp_path):
    # A profile file under a name this Fast DDS does not read is ignored without a word:
    # Jazzy's 2.x reads FASTRTPS_DEFAULT_PROFILES_FILE, not Fast DDS 3's FASTDDS_... So the
    # file is put where default_to_fast_heartbeat puts the heartbeat profile, with a
    # deadline no node asks for, and the driver's joint_states writer must have it.
    profile = tmp_path / 'deadline.xml'
    profile.write_text(
        '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">'
        '<data_writer profile_name="test" is_default_profile="true"><qos><deadline><period>'
        '<sec>1234</sec><nanosec>0</nanosec></period></deadline></qos></data_writer>'
        '</profiles>')
    chosen = {}
    assert default_to_fast_heartbeat(chosen) is not None
    env = {key: value for key, value in ros_env.items() if key not in chosen}
    env.update({key: str(profile) for key in chosen})
    driver = NodeProcess('pms_driver', 'driver', [], env=env,
                         log_path=tmp_path / 'driver.log')
    try:
        topic = '/' + interface.JOINT_STATES
        ros_node.spin_until(lambda: ros_node.node.get_publishers_info_by_topic(topic),
                            timeout=30.0, message="the driver's joint_states writer")
        info, = ros_node.node.get_publishers_info_by_topic(topic)
        assert info.qos_profile.deadline.nanoseconds == 1234 * 10**9
    finally:
        driver.stop(timeout=10.0)


def test_a_lockstep_driver_left_without_answers_says_it_steps_on_its_timeout(launch, ros_node):
    listener = Listener(ros_node, answer=lambda k: 0.0 if k < 5 else None)  # then silent
    driver = launch('pms_driver', 'driver', params={'time_mode': 'lockstep',
                                                    'lockstep_timeout': 0.05})
    warning = ('no voltage_command answered a sample within lockstep_timeout (0.05 s), '
               'stepping without one')
    # and it steps on without the answers (sample 5 is the first unanswered one)
    ros_node.spin_until(lambda: warning in driver.log_path.read_text()
                        and len(listener.samples) > 7, timeout=30.0,
                        message='the lockstep timeout warning and samples after it')


RIG_SETPOINTS = {1: 40.0, 2: 80.0, 3: 120.0}  # [rad/s]


def test_three_namespaced_lockstep_rigs_on_one_domain_stay_apart(launch, ros_node):
    diagnostics = {}

    def on_diagnostics(msg):
        diagnostics.update((status.name, status.hardware_id) for status in msg.status)

    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    rigs = {}
    for k, setpoint in RIG_SETPOINTS.items():
        namespace = ['--ros-args', '-r', f'__ns:=/rig{k}']
        rigs[k] = TopicRecorder(ros_node, JointState, f'/rig{k}/{interface.JOINT_STATES}',
                                RECORDING_QOS, convert=interface.read_joint_state)
        launch('pms_controllers', 'velocity_controller', args=namespace,
               params={'setpoint': setpoint, 'sample_period': 1.0 / RATE},
               param_files=[VELOCITY_GAINS])
        launch('pms_driver', 'driver', args=namespace, params={
            'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': RATE, 'seed': k,
            'lockstep_timeout': 5.0, 'lockstep_subscribers': 1})
    settled = round(1.0 * RATE)  # 1 s of sample time: the PI settles within 0.5 s
    for k, recorder in rigs.items():
        data = recorder.wait_for(settled)
        speed = np.mean(data[-round(0.1 * RATE):, 2])
        assert speed == pytest.approx(RIG_SETPOINTS[k], rel=1e-3), f'rig {k}'
    wanted = {f'/rig{k}/pms_driver: motor': f'sim seed {k}' for k in RIG_SETPOINTS}
    ros_node.spin_until(lambda: wanted.items() <= diagnostics.items(), timeout=30.0,
                        message=f'/diagnostics from {", ".join(wanted)}')
