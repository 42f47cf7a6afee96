"""``ros2 run pms_controllers position_controller``: position P(I)D with tachometer feedback.

The handout's law u = Kp (r - theta) - Kd w (Figure 5): the measurement is the encoder
angle theta [rad] and the derivative term uses the tachometer speed w [rad/s] as the rate
of theta, not a difference quotient of the quantised angle. Subscribes ``joint_states`` and
``position_setpoint`` (std_msgs/Float64, r [rad]; or ``position_setpoint_stamped``,
sensor_msgs/JointState, paired with the samples); publishes ``voltage_command`` [V] once
per sample and ``~/state``. Gains in SI: p [V per rad], i [V per rad s], d [V per rad/s].
Behaviour, parameters and the state layout: :mod:`pms_controllers.controller_node`.

Example (P only, the design's 10 % overshoot gain)::

    ros2 run pms_controllers position_controller --ros-args -p p:=0.418 -p setpoint:=3.0
"""

from __future__ import annotations

from typing import Optional

from pms_controllers.controller_node import ControllerNode, Loop
from pms_driver import interface
from pms_driver.node_tools import run_node

__all__ = ['POSITION_LOOP', 'PositionControllerNode', 'main']

#: The position loop: |r| up to 1e6 rad (the encoder angle is not wrapped).
POSITION_LOOP = Loop(
    node_name='position_controller', setpoint_topic=interface.POSITION_SETPOINT,
    unit='rad', setpoint_limit=1e6,
    gain_units={'p': 'V per rad', 'i': 'V per rad s',
                'd': 'V per rad/s, on the tachometer speed', 'feedforward_gain': 'V per rad'})


class PositionControllerNode(ControllerNode):
    """Position loop: the encoder angle [rad], with the tachometer speed as its rate."""

    loop = POSITION_LOOP

    def measure(self, position: float, velocity: float) -> tuple[float, Optional[float]]:
        """Return (encoder angle [rad], tachometer speed [rad/s])."""
        return position, velocity


def main(args: list[str] | None = None) -> int:
    """Run the position controller node."""
    return run_node(PositionControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
