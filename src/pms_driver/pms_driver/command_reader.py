"""The realtime driver's command input: read by the timing thread, never by the executor.

A flood of ``voltage_command`` (any node on the domain can publish 50 k/s) must not cost the
1 kHz tick more than a bounded amount of work. So in realtime the commands are not
executor callbacks (one Python call per message, competing with the tick for the CPU and
the GIL): the timing thread waits on this reader's own wait set, which releases the GIL,
and takes what is there. The subscription keeps the newest message only (keep last 1), so
Fast DDS drops a flood below Python, and one take per wake-up is all the work a flood
causes; the dropped messages are still counted from the writers' sequence numbers.

The subscription lives on a node of its own (``<driver>_command_reader``, the driver's
namespace, no parameter services) that no executor spins, so that nothing else takes its
messages; it subscribes to the driver's resolved (remapped) topic name.
"""

from __future__ import annotations

from typing import Optional

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from std_msgs.msg import Float64

from pms_driver import interface

__all__ = ['COMMAND_READER_QOS', 'CommandReader']

#: COMMAND_QOS with a history of one: the newest command is the only one that matters.
COMMAND_READER_QOS = QoSProfile(depth=1, reliability=interface.COMMAND_QOS.reliability,
                                durability=interface.COMMAND_QOS.durability,
                                history=HistoryPolicy.KEEP_LAST)


class CommandReader:
    """Takes the newest voltage_command for the realtime timing thread.

    Parameters
    ----------
    driver : rclpy.node.Node
        The driver node: its context, name, namespace and resolved topic name are used.
    """

    def __init__(self, driver: Node) -> None:
        self._node = rclpy.create_node(
            f'{driver.get_name()}_command_reader', namespace=driver.get_namespace(),
            context=driver.context, use_global_arguments=False,
            start_parameter_services=False, enable_rosout=False)
        topic = driver.resolve_topic_name(interface.VOLTAGE_COMMAND)
        self._subscription = self._node.create_subscription(
            Float64, topic, lambda _msg: None, COMMAND_READER_QOS)
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, driver.context.handle)

    def take(self) -> Optional[tuple[float, int]]:
        """Return (voltage [V], publication sequence number) of the newest command, or None."""
        with self._subscription.handle:
            taken = self._subscription.handle.take_message(Float64, False)
        if taken is None:
            return None
        message, info = taken
        return message.data, info['publication_sequence_number']

    def wait(self, timeout_ns: int) -> Optional[tuple[float, int]]:
        """Wait up to ``timeout_ns`` [ns] (GIL released) for a command; take it, or None."""
        with self._subscription.handle:
            self._wait_set.clear_entities()
            self._wait_set.add_subscription(self._subscription.handle)
            self._wait_set.wait(max(0, int(timeout_ns)))
        return self.take()

    def close(self) -> None:
        """Destroy the subscription and its node."""
        self._node.destroy_node()
