"""``ros2 launch pms_ident experiment_record.launch.py``: driver + experiment + recorder.

Runs an experiment program (default: the lab's Q5 steps and Q8 sine sweep,
``config/lab_experiments.yaml``) on the driver and records ``joint_states``,
``voltage_command`` and the segment marks into the bag directory ``bag`` (default: named
as ``ros2 bag record`` names bags, ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working
directory; an existing bag is never overwritten). A recorder that cannot record (the bag
exists, a full disk) stops the whole launch: no run goes unrecorded. The driver's
arguments (``backend``, ``preset``, ``rate_hz``, ``time_mode``, ``seed``) pass through the
include; ``namespace`` runs the three nodes in one rig's namespace (``/rig2``). In
lockstep the driver waits for both joint_states readers (experiment and recorder). The
experiment exits when the program is done; stop the rest with Ctrl-C. Example::

    ros2 launch pms_ident experiment_record.launch.py time_mode:=lockstep
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription, Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Return the driver include, the experiment and recorder nodes and the arguments."""
    arguments = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the rig, e.g. /rig2 (empty: none)'),
        DeclareLaunchArgument(
            'program_file', description='experiment program (YAML parameter file)',
            default_value=PathJoinSubstitution(
                [FindPackageShare('pms_ident'), 'config', 'lab_experiments.yaml'])),
        DeclareLaunchArgument('bag', default_value='',
                              description='bag directory to create (must not exist); empty: '
                              'rosbag2_YYYY_MM_DD-HH_MM_SS, as ros2 bag record'),
        DeclareLaunchArgument('lockstep_subscribers', default_value='2',
                              description='lockstep: joint_states readers the driver waits '
                              'for (experiment + recorder)'),
    ]
    driver = IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare('pms_driver'), 'launch', 'sim.launch.py'])))
    experiment = Node(
        package='pms_ident', executable='experiment', name='experiment', output='screen',
        namespace=LaunchConfiguration('namespace'),
        parameters=[{'program_file': LaunchConfiguration('program_file')}])
    recorder = Node(
        package='pms_ident', executable='recorder', name='recorder', output='screen',
        namespace=LaunchConfiguration('namespace'),
        parameters=[{'output': ParameterValue(LaunchConfiguration('bag'), value_type=str)}],
        # the recorder ends only on Ctrl-C or when it cannot record: then nothing may run on
        on_exit=Shutdown(reason='the recorder stopped: the run would go unrecorded'))
    return LaunchDescription([*arguments, driver, experiment, recorder])
