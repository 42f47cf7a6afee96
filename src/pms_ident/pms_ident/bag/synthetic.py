"""Synthetic JointState recordings for tests and benchmarks (no ROS needed).

Messages are serialized with rosbags' ``serialize_cdr``, the same CDR the driver's rclpy
publisher produces.
"""

from __future__ import annotations

import functools
import os

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from pms_ident.bag.joint_states import JOINT_STATE_TYPE, JointStates
from pms_ident.bag.metadata import make_qos_profile
from pms_ident.bag.writer import BagWriter

__all__ = ['JOINT_NAME', 'joint_state_cdr', 'synthetic_joint_states', 'write_joint_state_bag']

#: The joint the PMS driver publishes.
JOINT_NAME = 'pms_motor'


def joint_state_cdr(*, stamp_ns: int, position: float, velocity: float, effort: float,
                    name: str = JOINT_NAME, frame_id: str = '') -> bytes:
    """Serialize a one-joint sensor_msgs/msg/JointState to CDR.

    Parameters
    ----------
    stamp_ns : int
        ``header.stamp`` [ns].
    position, velocity, effort : float
        The joint's values [rad, rad/s, V].
    name, frame_id : str
        Joint name and header frame.

    Returns
    -------
    bytes
        The little-endian CDR payload with its encapsulation header.
    """
    store = _typestore()
    types = store.types
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    message = types[JOINT_STATE_TYPE](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
            frame_id=frame_id),
        name=[name],
        position=np.array([position]),
        velocity=np.array([velocity]),
        effort=np.array([effort]))
    return bytes(store.serialize_cdr(message, JOINT_STATE_TYPE))


def synthetic_joint_states(*, samples: int, period_ns: int = 1_000_000,
                           start_ns: int = 1_700_000_000_000_000_000,
                           latency_ns: int = 150_000) -> JointStates:
    """Return a deterministic recording: ramp position, sine velocity, stepped effort.

    Parameters
    ----------
    samples : int
        Number of messages.
    period_ns : int
        Sample period [ns].
    start_ns : int
        First stamp [ns since the epoch].
    latency_ns : int
        Receive time minus stamp [ns].

    Returns
    -------
    JointStates
        The values, with ``log_time_ns = stamp_ns + latency_ns``.
    """
    k = np.arange(samples)
    stamp_ns = start_ns + k * period_ns
    return JointStates(
        stamp_ns=stamp_ns,
        log_time_ns=stamp_ns + latency_ns,
        position=1e-3 * k,
        velocity=100.0 * np.sin(2 * np.pi * k / 1000),
        effort=0.5 * (k % 7 - 3),
        joint=JOINT_NAME if samples else '')


def write_joint_state_bag(path: str | os.PathLike, states: JointStates, *,
                          topic: str = '/joint_states', **writer_options) -> None:
    """Write JointState messages to a new bag.

    Parameters
    ----------
    path : str or os.PathLike
        The bag directory to create.
    states : JointStates
        The messages (e.g. from :func:`synthetic_joint_states`); publish time = stamp.
    topic : str
        The topic.
    **writer_options
        Passed to :class:`pms_ident.bag.writer.BagWriter` (``chunk_size``, ``custom_data``).
    """
    with BagWriter(path, **writer_options) as bag:
        bag.add_topic(topic, JOINT_STATE_TYPE, offered_qos_profiles=[make_qos_profile()])
        for stamp, log_time, position, velocity, effort in zip(
                states.stamp_ns.tolist(), states.log_time_ns.tolist(), states.position.tolist(),
                states.velocity.tolist(), states.effort.tolist()):
            payload = joint_state_cdr(
                stamp_ns=stamp, position=position, velocity=velocity, effort=effort,
                name=states.joint)
            bag.write(topic, payload, log_time_ns=log_time, publish_time_ns=stamp)


@functools.cache
def _typestore() -> Typestore:
    return get_typestore(Stores.ROS2_JAZZY)
