"""``ros2 run pms_ident recorder``: record topics into an MCAP rosbag2 bag (SPEC section 3).

What ``ros2 bag record -s mcap`` does on Jazzy, for the lab's topics: every topic of the
``topics`` parameter is subscribed once it has a publisher (the graph is polled every
0.1 s), as its publishers' type, with ``raw=True`` so the serialized CDR bytes go into the
bag as they arrived. The bag stores, per topic, the publishers' offered QoS profiles and the
type hash they report, and per message the receive time as log time and the publisher's
source timestamp as publish time. Receive time is, as in rosbag2, the middleware's reception
timestamp (system time, unaffected by how late the executor runs the callback), or the node's
clock when the callback runs if the node has ``use_sim_time`` (decided at start-up).

QoS
---
As rosbag2's recorder: the subscription is reliable if every publisher offers reliable
(best effort otherwise), transient local if every publisher offers it (volatile otherwise);
keep last ``QUEUE_DEPTH`` messages, 1 s at 1 kHz, so a short stall of the recorder loses
nothing.

Crash safety
------------
A chunk is written to the file once it holds ``chunk_size`` bytes or spans
``chunk_duration`` of log time, and a steady timer writes the open chunk and rewrites
``metadata.yaml`` (atomically, with the true counts) every ``chunk_duration`` of wall time
as well, so a SIGKILL loses at most the last ``chunk_duration`` (0.2 s by default) of
messages written, plus those still in flight to the recorder; ``bag-repair`` turns what
is left into a complete bag. The bag directory is ``output``; without one (the parameter
unset or empty, as the launch files leave it) it is named as ``ros2 bag record`` names
bags, ``rosbag2_YYYY_MM_DD-HH_MM_SS`` (local start time, :func:`default_output`). An
existing directory is never overwritten: the recorder stops with one line and exit code 1
(a launch file stops the launch then). SIGINT: the messages already received are taken and
written, then the bag is closed (``metadata.yaml`` with the final counts). A write
error (full disk, file size limit, I/O error): recording stops, the bag is closed with
what is on disk, one ERROR line says so, and the node exits with code 1.
"""

from __future__ import annotations

import datetime
import importlib
from collections.abc import Callable
from typing import Any

import yaml
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.topic_endpoint_info import TopicEndpointInfo

from pms_driver.node_tools import (MessageInfoCallback, Param, ParameterBinding, StartupError,
                                   run_node)
from pms_ident.bag import BagWriter, make_qos_profile
from pms_ident.bag.mcap_file import DEFAULT_CHUNK_SIZE
from pms_ident.errors import BagError
from pms_ident.segment_marks import SEGMENTS_TOPIC

__all__ = ['DEFAULT_TOPICS', 'QUEUE_DEPTH', 'RecorderNode', 'default_output', 'recorder_params',
           'message_class', 'offered_profile', 'parse_custom_data', 'subscription_qos', 'main']

#: What a lab experiment needs: samples, commands and segment marks (relative names).
DEFAULT_TOPICS = ('joint_states', 'voltage_command', SEGMENTS_TOPIC)
#: Subscription history depth [messages].
QUEUE_DEPTH = 5000
#: How often the graph is polled for publishers of topics not yet recorded [s].
DISCOVERY_PERIOD = 0.1
#: Default longest span of an open chunk, and period of the flush timer [s]: 50 ms below
#: the 0.25 s a crash may lose, for the messages still in flight to the recorder.
CHUNK_DURATION = 0.2


def default_output(now: datetime.datetime | None = None) -> str:
    """Return ``rosbag2_YYYY_MM_DD-HH_MM_SS`` (local time), the name ros2 bag record uses."""
    return (now or datetime.datetime.now()).strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def recorder_params() -> tuple[Param, ...]:
    """Return the recorder's parameters (the output default is the start time)."""
    return (
        Param('topics', list(DEFAULT_TOPICS), 'topics to record; relative names are resolved '
              'in the node namespace (e.g. add /diagnostics)', read_only=True),
        Param('output', default_output(), 'bag directory to create (must not exist); empty: '
              'rosbag2_YYYY_MM_DD-HH_MM_SS of the start time, as ros2 bag record',
              read_only=True),
        Param('custom_data', '', 'YAML mapping stored as the bag metadata custom_data '
              '(e.g. the experiment program and node parameters)', read_only=True),
        Param('chunk_size', DEFAULT_CHUNK_SIZE, 'MCAP chunk size [bytes]; a crash loses at '
              'most the open chunk', limits=(1, 2**31 - 1), read_only=True),
        Param('chunk_duration', CHUNK_DURATION, 'longest log-time span of the open chunk, '
              'and period of writing it and metadata.yaml [s]: a crash loses at most this',
              limits=(0.001, 3600.0), read_only=True),
    )


def parse_custom_data(text: str) -> dict[str, str]:
    r"""Parse the ``custom_data`` parameter into the str-to-str map a bag stores.

    Parameters
    ----------
    text : str
        A YAML mapping, or empty for none. String values are kept as they are; other values
        (numbers, lists, nested mappings) are stored as their YAML text.

    Returns
    -------
    dict of str to str
        The custom data.

    Raises
    ------
    ValueError
        The text is not YAML or not a mapping.

    Examples
    --------
    >>> parse_custom_data('program: steps\nrate_hz: 1000.0')
    {'program': 'steps', 'rate_hz': '1000.0'}
    """
    if not text.strip():
        return {}
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f'custom_data is not YAML: {" ".join(str(error).split())}') from None
    if not isinstance(data, dict):
        raise ValueError(f'custom_data must be a YAML mapping, got {type(data).__name__}')
    return {str(key): value if isinstance(value, str)
            else yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('\n...')
            for key, value in data.items()}


def message_class(type_name: str) -> type:
    """Import the Python class of a message type.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``, e.g. ``sensor_msgs/msg/JointState``.

    Returns
    -------
    type
        The generated message class.

    Raises
    ------
    ValueError
        The name is malformed or the type is not installed.
    """
    package, _, name = type_name.rpartition('/')
    try:
        return getattr(importlib.import_module(package.replace('/', '.')), name)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f'message type {type_name!r} is not installed') from None


def offered_profile(qos: QoSProfile) -> dict[str, Any]:
    """Convert a publisher's QoS (from ``get_publishers_info_by_topic``) to a bag profile."""
    return make_qos_profile(
        history=qos.history.name.lower(),
        depth=qos.depth,
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        deadline_ns=qos.deadline.nanoseconds,
        lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def subscription_qos(offers: list[QoSProfile]) -> QoSProfile:
    """Return a QoS that matches every offer and is as strong as all of them allow.

    Reliable only if every publisher is reliable, transient local only if every publisher
    is (a stronger request would not match the others); keep last ``QUEUE_DEPTH``.
    """
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    transient = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                    else DurabilityPolicy.VOLATILE))


class RecorderNode(Node):
    """Subscribe to the configured topics as their publishers appear; write a bag."""

    def __init__(self) -> None:
        super().__init__('recorder')
        self._params = ParameterBinding(self, recorder_params())
        values = self._params.values
        topics = [self.resolve_topic_name(name) for name in values['topics'] or () if name]
        if not topics:
            raise StartupError('parameter topics is empty: nothing to record')
        try:
            custom_data = parse_custom_data(values['custom_data'])
        except ValueError as error:
            raise StartupError(f'parameter {error}') from None
        try:
            self._bag = BagWriter(values['output'] or default_output(), custom_data=custom_data,
                                  chunk_size=values['chunk_size'],
                                  chunk_duration=values['chunk_duration'])
        except BagError as error:
            raise StartupError(str(error)) from None
        self._pending = list(dict.fromkeys(topics))
        self._recorded: dict[str, Any] = {}
        self._counts: dict[str, int] = {}
        self._sim_time = self.get_parameter('use_sim_time').value
        #: None while recording; 1 once a write failed (ends run_node's spin loop).
        self.exit_code: int | None = None
        self.get_logger().info(
            f'recording into {self._bag.path} (log time: '
            f'{"sim time" if self._sim_time else "reception time"}): waiting for publishers '
            f'of {", ".join(self._pending)}')
        # a steady clock: discovery must go on under use_sim_time before any /clock arrives
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery = self.create_timer(DISCOVERY_PERIOD, self._discover, clock=steady)
        self._flusher = self.create_timer(values['chunk_duration'], self._flush, clock=steady)
        self._discover()

    def _flush(self) -> None:
        if self.exit_code is None:
            try:
                self._bag.flush()
            except BagError as error:
                self._stop_recording(error)

    def _stop_recording(self, error: BagError) -> None:
        """After a failed write (the bag closed itself): one ERROR line, then exit 1."""
        if self.exit_code is None:
            self.exit_code = 1
            self.get_logger().error(f'recording stopped: {error}')

    def _discover(self) -> None:
        for topic in list(self._pending):
            publishers = self.get_publishers_info_by_topic(topic)
            if publishers:
                self._pending.remove(topic)
                self._subscribe(topic, publishers)
        if not self._pending:
            self.destroy_timer(self._discovery)

    def _subscribe(self, topic: str, publishers: list[TopicEndpointInfo]) -> None:
        type_name = publishers[0].topic_type
        others = sorted({p.topic_type for p in publishers} - {type_name})
        if others:
            self.get_logger().warning(f'{topic}: publishers of several types; recording '
                                      f'{type_name}, not {", ".join(others)}')
        publishers = [p for p in publishers if p.topic_type == type_name]
        offers = [p.qos_profile for p in publishers]
        type_hash = str(publishers[0].topic_type_hash)
        try:
            msg_type = message_class(type_name)
            self._bag.add_topic(
                topic, type_name, offered_qos_profiles=[offered_profile(q) for q in offers],
                type_hash=type_hash if type_hash.startswith('RIHS') else None)
        except (ValueError, BagError) as error:
            self.get_logger().error(f'{topic}: not recorded: {error}')
            return
        qos = subscription_qos(offers)
        self._counts[topic] = 0
        self._recorded[topic] = self.create_subscription(
            msg_type, topic, MessageInfoCallback(self._writer(topic)), qos, raw=True)
        self.get_logger().info(
            f'recording {topic} [{type_name}] from {len(publishers)} publisher(s), '
            f'{qos.reliability.name.lower()}, {qos.durability.name.lower()}')

    def _writer(self, topic: str) -> Callable[[bytes, dict], None]:
        bag, clock, counts, sim_time = self._bag, self.get_clock(), self._counts, self._sim_time

        def write(data: bytes, info: dict) -> None:
            if self.exit_code is not None:
                return
            received = 0 if sim_time else info['received_timestamp']
            try:
                bag.write(topic, data, log_time_ns=received or clock.now().nanoseconds,
                          publish_time_ns=info['source_timestamp'])
            except BagError as error:
                self._stop_recording(error)
                return
            counts[topic] += 1
        return write

    def _drain(self) -> None:
        """Write what the subscriptions received but were not yet called back for."""
        for topic, subscription in self._recorded.items():
            write = self._writer(topic)
            with subscription.handle:
                while (taken := subscription.handle.take_message(
                        subscription.msg_type, True)) is not None:
                    write(*taken)

    def on_exit(self) -> None:
        """Write the messages still queued, close the bag and log what it holds."""
        if self.exit_code is not None:
            return  # the bag closed itself after the write error, which was logged
        try:
            self._drain()
        except Exception as error:  # the middleware may be gone already: close anyway
            self.get_logger().warning(f'messages still queued were not written: {error}')
        try:
            self._bag.close()
        except BagError as error:
            self._stop_recording(error)
            return
        counts = ', '.join(f'{topic} {count}' for topic, count in self._counts.items())
        self.get_logger().info(
            f'bag {self._bag.path} closed: {sum(self._counts.values())} messages'
            f'{" (" + counts + ")" if counts else ""}'
            f'{"; never published: " + ", ".join(self._pending) if self._pending else ""}')


def main(args: list[str] | None = None) -> int:
    """Run the recorder node."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
