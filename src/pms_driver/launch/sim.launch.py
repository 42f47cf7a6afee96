"""``ros2 launch pms_driver sim.launch.py``: the PMS driver, by default on the virtual PMS.

Arguments (``ros2 launch pms_driver sim.launch.py --show-args``): ``backend`` (sim, serial,
comedi), ``preset`` (virtual_pms, ideal), ``rate_hz`` [Hz], ``time_mode`` (realtime,
lockstep; lockstep needs the sim backend), ``lockstep_subscribers``, ``seed`` (the
simulator's noise seed, also its /diagnostics ``hardware_id``) and ``namespace`` (the rig's
namespace, e.g. ``/rig2``; topics are relative, so the whole rig moves). Other driver
parameters keep their defaults (see ``pms_driver.driver_node``). Included by the
pms_controllers launch files; includes are not scoped, so these arguments can be given on
their command line too. A lockstep driver alone publishes nothing (it waits for a
controller, and says so every few seconds); ``velocity_control.launch.py`` starts both.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description():
    """Return the driver node and its launch arguments."""
    arguments = [
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the rig, e.g. /rig2 (empty: none)'),
        DeclareLaunchArgument('backend', default_value='sim',
                              choices=['sim', 'serial', 'comedi'],
                              description='motor backend: sim (virtual PMS), serial, comedi'),
        DeclareLaunchArgument('preset', default_value='virtual_pms',
                              choices=['virtual_pms', 'ideal'],
                              description='sim: simulator preset (ideal = Table 1 exactly)'),
        DeclareLaunchArgument('rate_hz', default_value='1000.0',
                              description='sample rate [Hz]'),
        DeclareLaunchArgument('time_mode', default_value='realtime',
                              choices=['realtime', 'lockstep'],
                              description='realtime: wall-clock tick; lockstep: sim only, '
                              'each sample waits for its command'),
        DeclareLaunchArgument('lockstep_subscribers', default_value='1',
                              description='lockstep: joint_states readers to wait for before '
                              'sample 0'),
        DeclareLaunchArgument('seed', default_value='0',
                              description='sim: tachometer noise seed'),
    ]
    driver = Node(
        package='pms_driver', executable='driver', name='pms_driver', output='screen',
        namespace=LaunchConfiguration('namespace'),
        parameters=[{
            'backend': LaunchConfiguration('backend'),
            'preset': LaunchConfiguration('preset'),
            # a double parameter refuses '1000' (an integer): force the type
            'rate_hz': ParameterValue(LaunchConfiguration('rate_hz'), value_type=float),
            'time_mode': LaunchConfiguration('time_mode'),
            'lockstep_subscribers': ParameterValue(LaunchConfiguration('lockstep_subscribers'),
                                                   value_type=int),
            'seed': ParameterValue(LaunchConfiguration('seed'), value_type=int),
        }])
    return LaunchDescription([*arguments, driver])
