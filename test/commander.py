"""A scripted lockstep commander, run as its own process by the system tests.

Answers every joint_states sample k with ``voltage(k)`` of a fixed script: ``--voltage V``
held, or ``--pattern`` 'steps' (a deterministic sequence of steps and a NaN, which the
driver must refuse). Prints 'commander: ready' once its endpoints exist.
"""

import argparse
import math

import rclpy
from rclpy.executors import ExternalShutdownException
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pms_driver import interface

PATTERN = [0.5, 1.0, -1.0, 2.0, float('nan'), 0.3, 3.0, -2.5]


def scripted_voltage(k: int, *, pattern: str, voltage: float) -> float:
    """Command [V] answering sample k."""
    if pattern == 'hold':
        return voltage
    return PATTERN[(k // 50) % len(PATTERN)]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--voltage', type=float, default=1.0)
    parser.add_argument('--pattern', choices=('hold', 'steps'), default='hold')
    args, ros_args = parser.parse_known_args()
    rclpy.init(args=ros_args)
    node = rclpy.create_node('commander')
    publisher = node.create_publisher(Float64, interface.VOLTAGE_COMMAND, interface.COMMAND_QOS)
    count = [0]

    def answer(_msg: JointState) -> None:
        value = scripted_voltage(count[0], pattern=args.pattern, voltage=args.voltage)
        count[0] += 1
        publisher.publish(Float64(data=value if not math.isnan(value) else math.nan))

    node.create_subscription(JointState, interface.JOINT_STATES, answer, interface.SAMPLE_QOS)
    print('commander: ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
