"""``ros2 launch pms_controllers classroom.launch.py rigs:=N``: N simulated rigs on one domain.

Rig k (1..N) is ``velocity_control.launch.py`` (a simulated driver and the velocity PI) in
the namespace ``/rigk`` (under ``namespace``, if given: ``/lab/rig1``...), with noise seed
k, so every rig reports under its own /diagnostics name (``/rig2/pms_driver: motor``) and
``hardware_id`` (``sim seed 2``). Each rig is included in its own scoped group: the
arguments of one rig do not leak into the next. The other arguments (``preset``,
``rate_hz``, ``time_mode``, ``setpoint``, ``params_file``) apply to every rig. Move one
rig's setpoint with ``ros2 topic pub --once /rig2/velocity_setpoint std_msgs/msg/Float64
'{data: 50.0}'``. Example::

    ros2 launch pms_controllers classroom.launch.py rigs:=3 time_mode:=lockstep setpoint:=80.0
"""

from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, GroupAction, IncludeLaunchDescription,
                            OpaqueFunction)
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    """Return the launch arguments and the rigs, made once ``rigs`` is known."""
    arguments = [
        DeclareLaunchArgument('rigs', default_value='2',
                              description='number of simulated rigs, /rig1 ... /rigN'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace above the rigs (empty: none)'),
    ]
    rig = PathJoinSubstitution(
        [FindPackageShare('pms_controllers'), 'launch', 'velocity_control.launch.py'])

    def rigs(context):
        count = int(LaunchConfiguration('rigs').perform(context))
        if count < 1:
            raise ValueError(f'rigs:={count}: give at least 1 rig')
        above = LaunchConfiguration('namespace').perform(context).rstrip('/')
        return [GroupAction(scoped=True, actions=[IncludeLaunchDescription(
            PythonLaunchDescriptionSource(rig),
            launch_arguments={'namespace': f'{above}/rig{k}', 'seed': str(k)}.items())])
            for k in range(1, count + 1)]

    return LaunchDescription([*arguments, OpaqueFunction(function=rigs)])
