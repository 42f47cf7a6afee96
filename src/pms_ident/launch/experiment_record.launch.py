"""``ros2 launch pms_ident experiment_record.launch.py``: driver + experiment + recorder.

Runs an experiment program (default: the lab's Q5 steps and Q8 sine sweep,
``config/lab_experiments.yaml``) on the driver and records ``joint_states``,
``voltage_command`` and the segment marks into the bag directory ``bag``. The driver's
arguments (``backend``, ``preset``, ``rate_hz``, ``time_mode``) pass through the include; in
lockstep the driver waits for both joint_states readers (experiment and recorder). The
experiment exits when the program is done; stop the rest with Ctrl-C. Example::

    ros2 launch pms_ident experiment_record.launch.py time_mode:=lockstep bag:=steps_bag
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Return the driver include, the experiment and recorder nodes and the arguments."""
    arguments = [
        DeclareLaunchArgument(
            'program_file', description='experiment program (YAML parameter file)',
            default_value=PathJoinSubstitution(
                [FindPackageShare('pms_ident'), 'config', 'lab_experiments.yaml'])),
        DeclareLaunchArgument('bag', default_value='pms_experiment',
                              description='bag directory to create (must not exist)'),
        DeclareLaunchArgument('lockstep_subscribers', default_value='2',
                              description='lockstep: joint_states readers the driver waits '
                              'for (experiment + recorder)'),
    ]
    driver = IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare('pms_driver'), 'launch', 'sim.launch.py'])))
    experiment = Node(
        package='pms_ident', executable='experiment', name='experiment', output='screen',
        parameters=[{'program_file': LaunchConfiguration('program_file')}])
    recorder = Node(
        package='pms_ident', executable='recorder', name='recorder', output='screen',
        parameters=[{'output': LaunchConfiguration('bag')}])
    return LaunchDescription([*arguments, driver, experiment, recorder])
