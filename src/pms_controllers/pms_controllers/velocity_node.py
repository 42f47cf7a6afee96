r"""``ros2 run pms_controllers velocity_controller``: velocity PI(D) on the tachometer speed.

Subscribes ``joint_states`` and ``velocity_setpoint`` (std_msgs/Float64, r [rad/s]; or
``velocity_setpoint_stamped``, sensor_msgs/JointState, paired with the samples); publishes
``voltage_command`` [V] once per sample and ``~/state``. Gains in SI: p [V per rad/s],
i [V per rad], d [V s^2 per rad]. Behaviour, parameters and the state layout:
:mod:`pms_controllers.controller_node`.

Example (gains from the design)::

    ros2 run pms_controllers velocity_controller --ros-args \\
        --params-file install/share/pms_controllers/config/velocity_controller.yaml \\
        -p setpoint:=104.72
"""

from __future__ import annotations

from typing import Optional

from pms_controllers.controller_node import ControllerNode, Loop
from pms_driver import interface
from pms_driver.node_tools import run_node

__all__ = ['VELOCITY_LOOP', 'VelocityControllerNode', 'main']

#: The velocity loop: |r| up to 1000 rad/s, well above the no-load speed (424 rad/s).
VELOCITY_LOOP = Loop(
    node_name='velocity_controller', setpoint_topic=interface.VELOCITY_SETPOINT,
    unit='rad/s', setpoint_limit=1000.0,
    gain_units={'p': 'V per rad/s', 'i': 'V per rad', 'd': 'V s^2 per rad',
                'feedforward_gain': 'V per rad/s'})


class VelocityControllerNode(ControllerNode):
    """Velocity loop: the measurement is the tachometer speed [rad/s]."""

    loop = VELOCITY_LOOP

    def measure(self, position: float, velocity: float) -> tuple[float, Optional[float]]:
        """Return (tachometer speed [rad/s], None): D is a difference quotient of it."""
        return velocity, None


def main(args: list[str] | None = None) -> int:
    """Run the velocity controller node."""
    return run_node(VelocityControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
