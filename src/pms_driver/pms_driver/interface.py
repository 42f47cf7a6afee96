"""The ROS interface contract of SPEC §3 in one place: names, QoS and message layout.

QoS choices
-----------
``SAMPLE_QOS`` (joint_states): reliable, keep last 2000, volatile. Identification and the
lockstep handshake must not lose a sample: a reader the machine holds off gets what it
missed from the writer's history, 2 s at 1 kHz (100 samples lost everything past 0.1 s).
Best-effort subscribers (plotting tools) are still compatible.
``COMMAND_QOS`` (voltage_command, setpoints, stamped setpoints): reliable, keep last 10.
``LATEST_SAMPLE_QOS`` (joint_states as a controller reads it): reliable, keep last 1. A
controller must act on the newest sample only: behind in realtime, it skips old samples
instead of answering a backlog with stale measurements; in lockstep only one sample is
ever outstanding, so nothing is lost.
``CLOCK_QOS`` (/clock): best effort, keep last 1, as rclcpp's ClockQoS and ``ros2 bag play``:
only the newest time matters.
"""

from __future__ import annotations

import array
import math

from builtin_interfaces.msg import Time
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from pms_sim.simulator import Sample

__all__ = ['JOINT_NAME', 'JOINT_STATES', 'VOLTAGE_COMMAND', 'VELOCITY_SETPOINT',
           'POSITION_SETPOINT', 'STAMPED_SETPOINTS', 'DIAGNOSTIC_TASK', 'SAMPLE_QOS',
           'LATEST_SAMPLE_QOS', 'COMMAND_QOS', 'CLOCK_QOS',
           'diagnostic_name', 'joint_state_message', 'read_joint_state',
           'read_stamped_setpoint', 'set_time', 'stamped_setpoint_message', 'time_message']

JOINT_NAME = 'pms_motor'
JOINT_STATES = 'joint_states'
VOLTAGE_COMMAND = 'voltage_command'
VELOCITY_SETPOINT = 'velocity_setpoint'
POSITION_SETPOINT = 'position_setpoint'
#: Setpoint topic -> (its stamped topic, the JointState field that carries r). A stamped
#: setpoint is a sensor_msgs/JointState (``name: [pms_motor]``) stamped with the sample it
#: answers (:mod:`pms_controllers.stamped_setpoints`); one without a value is a link probe.
STAMPED_SETPOINTS = {VELOCITY_SETPOINT: ('velocity_setpoint_stamped', 'velocity'),
                     POSITION_SETPOINT: ('position_setpoint_stamped', 'position')}
#: the task part of the driver's DiagnosticStatus name (diagnostic_updater's "node: task")
DIAGNOSTIC_TASK = 'motor'

SAMPLE_QOS = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST)
LATEST_SAMPLE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               history=HistoryPolicy.KEEP_LAST)
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       history=HistoryPolicy.KEEP_LAST)


def diagnostic_name(driver: str = '/pms_driver') -> str:
    """Return the /diagnostics status name of the driver node ``driver`` (fully qualified).

    E.g. ``'/rig2/pms_driver: motor'``, so that each rig on a domain reports under its own
    name.
    """
    return f'{driver}: {DIAGNOSTIC_TASK}'


def time_message(nanoseconds: int) -> Time:
    """Return a builtin_interfaces/Time for ``nanoseconds`` since the epoch."""
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def set_time(stamp: Time, nanoseconds: int) -> None:
    """Set a builtin_interfaces/Time in place to ``nanoseconds`` since the epoch."""
    stamp.sec, stamp.nanosec = divmod(nanoseconds, 1_000_000_000)


def joint_state_message(sample: Sample, *, stamp_ns: int,
                        message: JointState | None = None) -> JointState:
    """Return the joint_states message of one sample, stamped at the sample instant ``stamp_ns``.

    Position rad, velocity rad/s, effort = the applied DAC voltage V.

    Parameters
    ----------
    sample : Sample
        The sample.
    stamp_ns : int
        Its instant [ns since the epoch].
    message : JointState, optional
        A message this function returned before, refilled in place (a publisher that
        publishes every sample builds one message once); a new one if omitted.
    """
    msg = message if message is not None else JointState(name=[JOINT_NAME])
    set_time(msg.header.stamp, stamp_ns)
    # array('d') is what the message stores: a list would be converted and checked per field
    msg.position = array.array('d', (sample.position,))
    msg.velocity = array.array('d', (sample.velocity,))
    msg.effort = array.array('d', (sample.voltage,))
    return msg


def read_joint_state(msg: JointState) -> tuple[float, float, float, float] | None:
    """Return (stamp [s], position [rad], velocity [rad/s], voltage [V]) of the motor joint.

    None when the message does not carry a complete, finite sample of it.
    """
    try:
        index = list(msg.name).index(JOINT_NAME) if msg.name else 0
        values = (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                  msg.position[index], msg.velocity[index], msg.effort[index])
    except (ValueError, IndexError):
        return None
    return values if all(math.isfinite(v) for v in values) else None


def stamped_setpoint_message(value: float | None, *, stamp_ns: int, field: str,
                             message: JointState | None = None) -> JointState:
    """Return a stamped setpoint: ``value`` [rad/s or rad] in ``field``, answering ``stamp_ns``.

    ``value`` None makes a link probe (no value). ``message``: one returned before, refilled.
    """
    msg = message if message is not None else JointState(name=[JOINT_NAME])
    set_time(msg.header.stamp, stamp_ns)
    setattr(msg, field, array.array('d', () if value is None else (value,)))
    return msg


def read_stamped_setpoint(msg: JointState, field: str) -> tuple[int, float | None]:
    """Return (stamp [ns], r [rad/s or rad], or None for a link probe) of a stamped setpoint."""
    stamp = msg.header.stamp
    values = getattr(msg, field)
    try:
        index = list(msg.name).index(JOINT_NAME) if msg.name else 0
    except ValueError:
        index = len(values)  # another joint's setpoint: no value for this one
    value = float(values[index]) if index < len(values) else None
    return stamp.sec * 1_000_000_000 + stamp.nanosec, value
