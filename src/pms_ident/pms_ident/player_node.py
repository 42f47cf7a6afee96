"""``ros2 run pms_ident player``: play a bag with its recorded timing (SPEC section 3).

Like ``ros2 bag play``: each topic of the bag is published under its recorded (absolute)
name, so ``--ros-args -r /joint_states:=/replay`` remaps it, with the serialized messages as
they are in the bag (no deserialisation), at their log-time spacing divided by ``rate``
(:mod:`pms_ident.playback` does the timing, in a thread of its own). The ``/clock`` it
publishes is the bag time (the log time of the messages, advancing at ``rate``), so nodes
with ``use_sim_time`` follow the recording.

QoS of a played topic: reliable unless every recorded publisher offered best effort,
transient local if any recorded publisher offered it (both are what any subscriber of the
original topic accepts), keep last ``QUEUE_DEPTH``. ``/clock``: best effort, keep last 1.

Services ``~/pause``, ``~/resume`` and ``~/toggle_paused`` (std_srvs/Trigger); ``rate`` can be
changed while playing. With ``exit_when_done`` the node exits with code 0 once the last
message is acknowledged by every reliable subscriber (or after ``ACK_TIMEOUT``). A path that
is not a readable bag is a one-line error and exit code 1.
"""

from __future__ import annotations

import gc
import sys
import threading
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_driver.node_tools import Param, ParameterBinding, StartupError, run_node
from pms_ident.bag import BagMessage, BagReader, TopicInfo
from pms_ident.errors import BagError
from pms_ident.playback import (MAX_CLOCK_RATE_HZ, MAX_RATE, Playback, PlaybackOptions,
                                read_ahead)
from pms_ident.recorder_node import QUEUE_DEPTH, message_class

__all__ = ['PLAYER_PARAMS', 'ACK_TIMEOUT', 'PlayerNode', 'playback_qos', 'main']

#: How long the player waits, after the last message, for reliable subscribers to
#: acknowledge it before it exits [s].
ACK_TIMEOUT = 5.0
#: Messages read ahead of the playback [1] (rosbag2's read-ahead queue size).
READ_AHEAD = 1000
#: Python thread switch interval of the player process [s].
SWITCH_INTERVAL = 1e-4
#: How often the subscriber counts are checked while waiting for subscribers [s].
_SUBSCRIBER_POLL = 0.01

PLAYER_PARAMS = (
    Param('bag', '', 'bag to play: a bag directory or a .mcap, .mcap.zstd or .db3 file '
          '(required)', read_only=True),
    Param('rate', 1.0, 'playback rate: bag seconds per wall-clock second [1]',
          limits=(1e-3, MAX_RATE)),
    Param('clock', 0.0, 'publish /clock at this rate of wall-clock time [Hz]; 0: off',
          limits=(0.0, MAX_CLOCK_RATE_HZ), read_only=True),
    Param('clock_per_message', False, 'publish /clock with the log time of each message '
          'just before it', read_only=True),
    Param('topics', Parameter.Type.STRING_ARRAY, 'topics to play, as named in the bag '
          '(unset or empty: all)', read_only=True),
    Param('loop', False, 'play again from the start after the last message', read_only=True),
    Param('start_offset', 0.0, 'bag time skipped at the start of the bag [s]',
          limits=(0.0, 1e9), read_only=True),
    Param('start_paused', False, 'wait for ~/resume or ~/toggle_paused before playing',
          read_only=True),
    Param('exit_when_done', True, 'exit with code 0 after the last message; false: stay up '
          '(services, transient local data)', read_only=True),
    Param('wait_for_subscribers', 0, 'before the first message, wait until every played '
          'topic has this many subscribers [1]', limits=(0, 100), read_only=True),
)


def playback_qos(profiles: Sequence[Mapping[str, Any]]) -> QoSProfile:
    """Return the QoS to play a topic with, from its recorded offered QoS profiles.

    Parameters
    ----------
    profiles : sequence of Mapping
        The topic's ``offered_qos_profiles`` (see :func:`pms_ident.bag.make_qos_profile`).

    Returns
    -------
    QoSProfile
        Reliable unless every profile is best effort, transient local if any profile is,
        keep last ``QUEUE_DEPTH``.
    """
    reliable = not profiles or any(p['reliability'] != 'best_effort' for p in profiles)
    transient = any(p['durability'] == 'transient_local' for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                    else DurabilityPolicy.VOLATILE))


class PlayerNode(Node):
    """Publish a bag's messages with their recorded timing, and the bag time on /clock."""

    def __init__(self) -> None:
        super().__init__('player')
        self.exit_code: int | None = None
        self._params = ParameterBinding(self, PLAYER_PARAMS, apply=self._apply)
        values = self._params.values
        if not values['bag']:
            raise StartupError('parameter bag is required: the bag directory or file to play')
        self._reader = self._open(values['bag'])
        try:
            topics = self._selected(values['topics'] or ())
            publishers = {topic.name: self._publisher(topic) for topic in topics}
            self._topic_pubs = {name: pub for name, pub in publishers.items() if pub}
            # the rcl publisher's own publish_raw: Publisher.publish(bytes) adds a use guard
            # and two isinstance checks, as long again as the raw publish (~1.3 us of 2.5 us
            # per message); on_exit stops this thread before the node is destroyed
            self._publish_raw = {name: pub.handle.publish_raw
                                 for name, pub in self._topic_pubs.items()}
            if not self._topic_pubs:
                raise StartupError(f'{values["bag"]}: none of its topics can be played')
            count = sum(t.message_count for t in topics if t.name in self._topic_pubs)
            if not count:
                raise StartupError(f'{values["bag"]}: no messages to play on '
                                   f'{", ".join(self._topic_pubs)}')
        except StartupError:
            self._reader.close()
            raise
        options = PlaybackOptions(
            rate=values['rate'], start_offset_ns=round(values['start_offset'] * 1e9),
            loop=values['loop'], clock_rate_hz=values['clock'],
            clock_per_message=values['clock_per_message'], start_paused=values['start_paused'])
        self._clock_pub = None
        self._clock = Clock()  # one message, its stamp set in place for every publication
        if options.clock_rate_hz or options.clock_per_message:
            self._clock_pub = self.create_publisher(Clock, '/clock', interface.CLOCK_QOS)
            if '/clock' in self._topic_pubs:
                self.get_logger().warning('the bag has /clock too: both are published')
        names = list(self._topic_pubs)
        self._playback = Playback(
            lambda: read_ahead(self._reader.messages(topics=names), size=READ_AHEAD),
            start_ns=self._reader.info.start_ns, sink=self, options=options)
        self.create_service(Trigger, '~/pause', self._on_pause)
        self.create_service(Trigger, '~/resume', self._on_resume)
        self.create_service(Trigger, '~/toggle_paused', self._on_toggle)
        self._stopping = threading.Event()
        info = self._reader.info
        self.get_logger().info(
            f'playing {info.path}: {count} messages on {", ".join(self._topic_names())}, '
            f'{info.duration_ns * 1e-9:.3f} s at rate {options.rate:g}'
            f'{" (paused)" if options.start_paused else ""}')
        # what start-up allocated (rclpy, the message modules, the bag index) is kept out of
        # the garbage collector: a full collection over it stalls the playback for ~50 ms
        gc.freeze()
        # the read-ahead thread parses whole chunks: hand the GIL back to the playback thread
        # within a tenth of a 1 kHz sample period, not the default 5 ms
        sys.setswitchinterval(SWITCH_INTERVAL)
        self._thread = threading.Thread(target=self._play, name='playback', daemon=True)
        self._thread.start()

    # ---- set-up ------------------------------------------------------------------------
    def _open(self, path: str) -> BagReader:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            try:
                reader = BagReader(path)
            except BagError as error:
                raise StartupError(str(error)) from None
        for warning in caught:
            self.get_logger().warning(str(warning.message))
        return reader

    def _selected(self, names: Sequence[str]) -> list[TopicInfo]:
        topics = self._reader.topics
        wanted = [name if name.startswith('/') else '/' + name for name in names if name]
        if unknown := [name for name in wanted if name not in topics]:
            raise StartupError(f'parameter topics: {", ".join(unknown)} not in the bag; it '
                               f'has {", ".join(topics)}')
        return [topics[name] for name in dict.fromkeys(wanted)] or list(topics.values())

    def _publisher(self, topic: TopicInfo):
        try:
            msg_type = message_class(topic.type)
        except ValueError as error:
            self.get_logger().warning(f'{topic.name} is not played: {error}')
            return None
        return self.create_publisher(msg_type, topic.name,
                                     playback_qos(topic.offered_qos_profiles))

    def _topic_names(self) -> list[str]:
        return [name if pub.topic_name == name else f'{name} as {pub.topic_name}'
                for name, pub in self._topic_pubs.items()]

    def _apply(self, values: dict, changed: set) -> None:
        if 'rate' in changed:
            self._playback.set_rate(values['rate'])

    # ---- Sink of the playback ----------------------------------------------------------
    def publish(self, message: BagMessage) -> None:
        """Publish one message of the bag as recorded."""
        self._publish_raw[message.topic](message.data)

    def publish_clock(self, bag_ns: int) -> None:
        """Publish the bag time [ns since the epoch] on /clock."""
        interface.set_time(self._clock.clock, bag_ns)
        self._clock_pub.publish(self._clock)

    # ---- playback thread ---------------------------------------------------------------
    def _play(self) -> None:
        try:
            if not self._wait_for_subscribers():
                return
            if not self._playback.run():
                return
            self._wait_for_acks()
        except Exception as error:  # a damaged bag, say: one line, and the node exits
            if rclpy.ok(context=self.context) and not self._stopping.is_set():
                self.get_logger().error(f'playback failed: {error}')
                self.exit_code = 1
            return
        self.get_logger().info(f'played {self._playback.published} messages')
        if self._params['exit_when_done']:
            self.exit_code = 0

    def _wait_for_subscribers(self) -> bool:
        wanted = self._params['wait_for_subscribers']
        if not wanted:
            return True
        self.get_logger().info(f'waiting for {wanted} subscriber(s) on every played topic')
        while not all(pub.get_subscription_count() >= wanted
                      for pub in self._topic_pubs.values()):
            if self._stopping.wait(_SUBSCRIBER_POLL):
                return False
        return True

    def _wait_for_acks(self) -> None:
        for name, pub in self._topic_pubs.items():
            if (pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                    and not pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))):
                self.get_logger().warning(f'{name}: not every subscriber acknowledged the '
                                          f'last message within {ACK_TIMEOUT:g} s')

    # ---- services ----------------------------------------------------------------------
    def _on_pause(self, request: Trigger.Request, response: Trigger.Response):
        response.success = self._playback.pause()
        response.message = 'paused' if response.success else 'already paused'
        return response

    def _on_resume(self, request: Trigger.Request, response: Trigger.Response):
        response.success = self._playback.resume()
        response.message = 'resumed' if response.success else 'not paused'
        return response

    def _on_toggle(self, request: Trigger.Request, response: Trigger.Response):
        response.success = True
        response.message = 'paused' if self._playback.toggle_paused() else 'resumed'
        return response

    def on_exit(self) -> None:
        """Stop the playback thread and close the bag."""
        self._stopping.set()
        self._playback.stop()
        self._thread.join(timeout=ACK_TIMEOUT + 1.0)
        self._reader.close()


def main(args: list[str] | None = None) -> int:
    """Run the player node."""
    return run_node(PlayerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
