"""The live view's bookkeeping, without ROS.

Which topics become channels, what parameters are called, how many messages a relay lost.

The live node (:mod:`pms_ident.live_node`) serves the rig's topics to Foxglove over the
Foxglove WebSocket protocol; this module decides what it serves:

- :func:`rig_topics` names the topics of one rig (its namespace): the samples, commands,
  setpoints (plain and stamped, as the lab's lockstep sinusoids send them), the
  controllers' ``~/state``, the experiment's segment marks, and
  ``/diagnostics`` (absolute: the driver publishes it outside the namespace).
- :func:`plan_channels` compares the ROS graph with the channels open now: a topic gets a
  channel once it has publishers of one type, and loses it when they are gone.
- :func:`parameter_name` / :func:`split_parameter_name`: a node's parameter appears in
  Foxglove's Parameters panel as ``/ns/node.param``, as ``foxglove_bridge`` names them.
- :class:`GapCounter` counts the messages a subscriber never saw, from the publisher's
  sequence numbers: the drops of a relay that fell behind.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

from pms_ident.errors import PmsIdentError
from pms_ident.segment_marks import SEGMENTS_TOPIC

__all__ = ['RIG_TOPICS', 'RIG_NODES', 'LiveError', 'ChannelPlan', 'GapCounter', 'rig_topics',
           'resolve', 'plan_channels', 'parameter_name', 'split_parameter_name']

#: The rig's topics, relative to its namespace (SPEC section 3); absolute names stay as they are.
RIG_TOPICS = ('joint_states', 'voltage_command', 'velocity_setpoint', 'position_setpoint',
              'velocity_setpoint_stamped', 'position_setpoint_stamped',
              'velocity_controller/state', 'position_controller/state', SEGMENTS_TOPIC,
              '/diagnostics')
#: The nodes whose parameters the Parameters panel shows, relative to the rig's namespace.
RIG_NODES = ('pms_driver', 'velocity_controller', 'position_controller')
#: Separator of node and parameter in a Foxglove parameter name (as foxglove_bridge).
_SEPARATOR = '.'


class LiveError(PmsIdentError):
    """A request of a live-view client cannot be served; the message says why."""


def resolve(namespace: str, name: str) -> str:
    """Return the absolute name of ``name`` in ``namespace``.

    Parameters
    ----------
    namespace : str
        The rig's namespace, e.g. ``/rig2``; ``''`` or ``'/'`` is the root.
    name : str
        A relative name (``joint_states``) or an absolute one (``/diagnostics``).

    Returns
    -------
    str
        The absolute name.

    Examples
    --------
    >>> resolve('/rig2', 'joint_states'), resolve('/rig2', '/diagnostics')
    ('/rig2/joint_states', '/diagnostics')
    """
    if name.startswith('/'):
        return name
    return f'/{namespace.strip("/")}/{name}'.replace('//', '/')


def rig_topics(namespace: str, names: Iterable[str] = RIG_TOPICS) -> tuple[str, ...]:
    """Return the absolute topic names of one rig, in order, each once.

    Parameters
    ----------
    namespace : str
        The rig's namespace.
    names : iterable of str
        Topic names relative to it (absolute ones are kept).

    Returns
    -------
    tuple of str
        The absolute names.
    """
    return tuple(dict.fromkeys(resolve(namespace, name) for name in names if name))


@dataclasses.dataclass(frozen=True)
class ChannelPlan:
    """What to change so that the open channels match the graph.

    Attributes
    ----------
    add : dict of str to str
        Topics to open a channel for, with their message type.
    remove : tuple of str
        Topics whose channel is to be closed (no publisher left, or the type changed).
    ambiguous : dict of str to tuple of str
        Topics with publishers of several types: not served until one type is left.
    """

    add: dict[str, str]
    remove: tuple[str, ...]
    ambiguous: dict[str, tuple[str, ...]]


def plan_channels(wanted: Sequence[str], graph: Mapping[str, Sequence[str]],
                  open_channels: Mapping[str, str]) -> ChannelPlan:
    """Compare the graph with the open channels.

    Parameters
    ----------
    wanted : sequence of str
        The absolute topic names to serve.
    graph : mapping of str to sequence of str
        Topics with the types of their publishers (a topic with subscribers only has
        none).
    open_channels : mapping of str to str
        The topics that have a channel now, with its message type.

    Returns
    -------
    ChannelPlan
        The channels to open and to close.

    Examples
    --------
    >>> plan = plan_channels(['/joint_states', '/voltage_command'],
    ...                      {'/joint_states': ['sensor_msgs/msg/JointState']},
    ...                      {'/voltage_command': 'std_msgs/msg/Float64'})
    >>> plan.add, plan.remove
    ({'/joint_states': 'sensor_msgs/msg/JointState'}, ('/voltage_command',))
    """
    present: dict[str, str] = {}
    ambiguous: dict[str, tuple[str, ...]] = {}
    for topic in wanted:
        types = tuple(sorted(set(graph.get(topic, ()))))
        if len(types) == 1:
            present[topic] = types[0]
        elif types:
            ambiguous[topic] = types
    add = {topic: type_name for topic, type_name in present.items()
           if open_channels.get(topic) != type_name}
    remove = tuple(topic for topic, type_name in open_channels.items()
                   if present.get(topic) != type_name)
    return ChannelPlan(add=add, remove=remove, ambiguous=ambiguous)


def parameter_name(node: str, parameter: str) -> str:
    """Return the Foxglove name of a node's parameter: ``/ns/node.param``.

    Parameters
    ----------
    node : str
        The node's fully qualified name, e.g. ``/velocity_controller``.
    parameter : str
        The ROS parameter name (may contain dots itself, e.g. ``sim.noise``).

    Returns
    -------
    str
        The name the Parameters panel shows.
    """
    return f'{node}{_SEPARATOR}{parameter}'


def split_parameter_name(name: str) -> tuple[str, str]:
    """Split a Foxglove parameter name into (node, ROS parameter name).

    ROS names of nodes and namespaces have no dots, so the node part ends at the first one;
    the parameter name may have more (``sim.noise``).

    Parameters
    ----------
    name : str
        ``/ns/node.param``.

    Returns
    -------
    tuple of str
        The fully qualified node name and the parameter name.

    Raises
    ------
    LiveError
        The name has no node part or no parameter part.

    Examples
    --------
    >>> split_parameter_name('/rig2/pms_driver.sim.noise')
    ('/rig2/pms_driver', 'sim.noise')
    """
    node, separator, parameter = name.partition(_SEPARATOR)
    if not node.startswith('/') or node.endswith('/') or not separator or not parameter:
        raise LiveError(f'parameter name {name!r} is not of the form /node.parameter')
    return node, parameter


class GapCounter:
    """Counts the messages of one publisher that a subscriber never received.

    A DDS writer numbers its samples 1, 2, 3, ...; a reader that falls behind loses the
    oldest ones from its history, and the next sample it takes shows the gap. Exact for a
    topic with one publisher; the sequence numbers of several publishers interleave, so the
    node counts only single-publisher topics.
    """

    def __init__(self) -> None:
        """Start with nothing received."""
        self._last: int | None = None
        #: Messages received.
        self.received = 0
        #: Messages lost between received ones.
        self.dropped = 0

    def observe(self, sequence_number: int | None) -> int:
        """Record a received message; return how many were lost just before it.

        Parameters
        ----------
        sequence_number : int or None
            The publication sequence number of the message (None: the middleware does not
            report it, nothing is counted).

        Returns
        -------
        int
            Messages lost between the previous received one and this one.
        """
        self.received += 1
        if sequence_number is None:
            return 0
        last, self._last = self._last, sequence_number
        if last is None or sequence_number <= last:  # first message, or a restarted writer
            return 0
        lost = sequence_number - last - 1
        self.dropped += lost
        return lost
