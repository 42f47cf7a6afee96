"""``ros2 launch pms_controllers position_control.launch.py``: driver + position controller.

The driver comes from ``pms_driver/launch/sim.launch.py`` (its arguments ``backend``,
``preset``, ``rate_hz``, ``time_mode``, ``seed`` pass through: includes are not scoped);
``namespace`` puts driver and controller in one rig's namespace (``/rig2``). The
controller's gains come from ``params_file`` (default: the installed
``config/position_controller.yaml``, the ideal-model P + tachometer feedback design);
``setpoint`` [rad] is its start-up setpoint, and its first-sample dt is 1 / rate_hz.
Example::

    ros2 launch pms_controllers position_control.launch.py time_mode:=lockstep setpoint:=3.0
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Return the driver include, the position controller node and the launch arguments."""
    arguments = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the rig, e.g. /rig2 (empty: none)'),
        DeclareLaunchArgument(
            'params_file', description='position controller parameter file (gains)',
            default_value=PathJoinSubstitution(
                [FindPackageShare('pms_controllers'), 'config', 'position_controller.yaml'])),
        DeclareLaunchArgument('setpoint', default_value='0.0',
                              description='start-up setpoint [rad]'),
    ]
    driver = IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare('pms_driver'), 'launch', 'sim.launch.py'])))
    controller = Node(
        package='pms_controllers', executable='position_controller',
        name='position_controller', output='screen', namespace=LaunchConfiguration('namespace'),
        parameters=[LaunchConfiguration('params_file'), {
            'setpoint': ParameterValue(LaunchConfiguration('setpoint'), value_type=float),
            'sample_period': ParameterValue(
                PythonExpression(['1.0 / float(', LaunchConfiguration('rate_hz'), ')']),
                value_type=float),
        }])
    return LaunchDescription([*arguments, driver, controller])
