"""``ros2 run pms_ident live``: the rig, live in Foxglove (SPEC section 3).

A Foxglove WebSocket server (the ``foxglove-sdk`` package) on 127.0.0.1:8765 that serves one
rig, as ``foxglove_bridge`` does for a whole ROS system:

Channels
    Every topic of :data:`pms_ident.live.RIG_TOPICS` in the rig's namespace (``namespace``
    parameter; this node's own by default) becomes a channel once it has publishers, and is
    removed when they are gone (the graph is polled every ``graph_period``). A channel's
    schema is the ``ros2msg`` definition of the installed interface, exactly as rosbag2
    stores it in MCAP (:func:`pms_ident.bag.definitions.message_definition`); its messages
    are the CDR bytes as they arrived (``raw=True``), so Foxglove decodes them as it decodes
    the lab's bags. A topic is subscribed only while a client subscribes to its channel.

Parameters
    The Parameters panel lists, gets and sets the parameters of the rig's driver and
    controllers (``parameter_nodes``) through their parameter services, named
    ``/ns/node.param``. A set goes through the node's own validation: a refused value keeps
    its old value in the answer, and the node's reason comes back as a warning status
    message. Changes made elsewhere reach subscribed clients through ``/parameter_events``.

Keeping up at 1 kHz
    The relay subscribes best effort, keep last ``queue_depth`` (reliable and transient
    local only where every publisher is, e.g. the segment marks): a live view that falls
    behind never holds a publisher back, neither a realtime driver nor the lockstep
    handshake, and loses the oldest samples instead. Those losses are counted per topic
    from the publisher's sequence numbers (``~/dropped`` on the node's /diagnostics status
    and in the log). A slow WebSocket client is the SDK's affair: it keeps at most
    ``client_backlog`` messages per client and drops the oldest beyond that.

Threads: the SDK calls the listener from its own threads; every ROS entity is created and
used on the executor's thread (requests are handed over through a queue drained by a timer,
as the EventsExecutor has no guard conditions), and the SDK thread waits for the answer.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import foxglove
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from foxglove.websocket import Capability
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterEvent, ParameterType
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter, parameter_value_to_python
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_parameter_events)

from pms_driver.node_tools import (MessageInfoCallback, Param, ParameterBinding, StartupError,
                                   run_node)
from pms_ident.bag.definitions import message_definition
from pms_ident.errors import BagError
from pms_ident.live import (RIG_NODES, RIG_TOPICS, GapCounter, LiveError, parameter_name,
                            plan_channels, resolve, rig_topics, split_parameter_name)
from pms_ident.recorder_node import message_class

__all__ = ['LiveNode', 'live_params', 'to_foxglove', 'to_ros', 'relay_qos', 'main']

#: How often requests of the SDK's threads are run on the executor's thread [s].
REQUEST_PERIOD = 0.02
#: A parameter service request is sent again after this long without an answer [s]
#: (Fast DDS may drop a response whose writer had not matched yet; node_tools.call_service).
RESEND_AFTER = 2.0
_LOCALHOST = ('127.0.0.1', 'localhost', '::1')


def live_params() -> tuple[Param, ...]:
    """Return the live node's parameters."""
    return (
        Param('host', '127.0.0.1', 'address to serve on; anything but localhost makes the '
              'rig visible (and its gains settable) from the network', read_only=True),
        Param('port', 8765, 'WebSocket port (0: any free port, logged)', limits=(0, 65535),
              read_only=True),
        Param('namespace', '', "the rig to serve, e.g. /rig2 (empty: this node's namespace)",
              read_only=True),
        Param('topics', list(RIG_TOPICS), "topics served, relative to the rig's namespace",
              read_only=True),
        Param('parameter_nodes', list(RIG_NODES), 'nodes whose parameters the Parameters '
              "panel shows, relative to the rig's namespace", read_only=True),
        Param('queue_depth', 100, 'relay subscription depth [messages]; older ones are dropped '
              '(and counted) when the relay falls behind', limits=(1, 100000), read_only=True),
        Param('client_backlog', 1024, 'messages kept per WebSocket client; the oldest are '
              'dropped beyond that', limits=(1, 1000000), read_only=True),
        Param('graph_period', 0.5, 'period of the ROS graph poll for topics that appear or '
              'go [s]', limits=(0.01, 60.0), read_only=True),
        Param('service_timeout', 5.0, "wait for a node's parameter service [s]",
              limits=(0.1, 60.0)),
    )


def relay_qos(offers: list[QoSProfile], depth: int) -> QoSProfile:
    """Return the relay's subscription QoS for a topic's publishers' offers.

    Best effort, keep last ``depth``, so the relay never slows a publisher; reliable and
    transient local only when every publisher offers transient local (latched, low-rate
    topics such as the segment marks: a client that joins late still gets them).
    """
    latched = bool(offers) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL
        and q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if latched else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def to_foxglove(name: str, value: Any) -> foxglove.Parameter:
    """Return the Foxglove parameter of a ROS ``rcl_interfaces/ParameterValue``.

    Doubles carry the Float64 type hint, so ``1.0`` is not shown (and sent back) as an
    integer; an unset parameter has no value.
    """
    python = parameter_value_to_python(value)
    if value.type == ParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=python, type=foxglove.ParameterType.Float64)
    if value.type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(v) for v in python],
                                  type=foxglove.ParameterType.Float64Array)
    if value.type == ParameterType.PARAMETER_BYTE_ARRAY:
        return foxglove.Parameter(name, value=bytes(b[0] if isinstance(b, bytes) else b
                                                    for b in python))
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return foxglove.Parameter(name)
    return foxglove.Parameter(name, value=list(python) if isinstance(python, list) else python)


def to_ros(name: str, parameter: foxglove.Parameter, ros_type: int | None) -> ParameterMsg:
    """Return the ROS parameter for a value a client sets.

    Parameters
    ----------
    name : str
        The ROS parameter name.
    parameter : foxglove.Parameter
        The value from the client.
    ros_type : int or None
        The parameter's current ``rcl_interfaces/ParameterType``, if known: a whole number
        typed into the panel for a double parameter is sent as a double.

    Raises
    ------
    LiveError
        No value (deleting a parameter is not supported), or a value ROS cannot hold.
    """
    value = parameter.get_value()
    if value is None:
        raise LiveError(f'{name}: deleting a parameter is not supported')
    hinted = parameter.type in (foxglove.ParameterType.Float64,
                                foxglove.ParameterType.Float64Array)
    if isinstance(value, int) and not isinstance(value, bool) and (
            hinted or ros_type == ParameterType.PARAMETER_DOUBLE):
        value = float(value)
    elif isinstance(value, list) and (hinted or ros_type == ParameterType.PARAMETER_DOUBLE_ARRAY):
        value = [float(v) for v in value]
    try:
        return RosParameter(name, value=value).to_parameter_msg()
    except (TypeError, ValueError) as error:
        raise LiveError(f'{name}: {value!r} is not a ROS parameter value ({error})') from None


@dataclasses.dataclass
class _Relay:
    """One channel: its topic's type, the ROS subscription while clients watch, counts."""

    channel: foxglove.Channel
    type_name: str
    clients: set[int] = dataclasses.field(default_factory=set)
    subscription: Any = None
    counter: GapCounter | None = None


class LiveNode(Node):
    """Serve the rig's topics and parameters to Foxglove.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    pms_driver.node_tools.StartupError
        The server cannot listen (port in use, bad address).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('live', **kwargs)
        self._params = ParameterBinding(self, live_params())
        values = self._params.values
        namespace = values['namespace'] or self.get_namespace()
        self._topics = rig_topics(namespace, values['topics'] or ())
        self._nodes = tuple(resolve(namespace, name) for name in values['parameter_nodes'] or ())
        self._relays: dict[str, _Relay] = {}
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._service_clients: dict[tuple[str, type], Any] = {}
        self._ros_types: dict[str, int] = {}
        self._watched_parameters: set[str] = set()
        self._parameter_events = None
        self._sdk_context = foxglove.Context()
        host, port = values['host'], values['port']
        try:
            self._server = foxglove.start_server(
                name=f'pms_ident live {namespace}', host=host, port=port,
                capabilities=[Capability.Parameters], server_listener=self,
                supported_encodings=['cdr'], context=self._sdk_context,
                message_backlog_size=values['client_backlog'])
        except Exception as error:  # the SDK raises RuntimeError (bind) or others
            raise StartupError(f'cannot serve on {host}:{port}: '
                               f'{" ".join(str(error).split())}') from None
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # runs before any /clock arrives
        self.create_timer(REQUEST_PERIOD, self._run_requests, clock=steady)
        self.create_timer(values['graph_period'], self._poll_graph, clock=steady)
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        if host not in _LOCALHOST:
            self.get_logger().warning(f'serving on {host}: the rig and its parameters are '
                                      'reachable from the network')
        self.get_logger().info(
            f'serving ws://{host}:{self._server.port} (Foxglove: open connection) for '
            f'{namespace}: topics {", ".join(self._topics)}; parameters of '
            f'{", ".join(self._nodes)}')
        self._poll_graph()

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    # ---- executor thread ---------------------------------------------------------------
    def _run_requests(self) -> None:
        while True:
            try:
                request = self._requests.get_nowait()
            except queue.Empty:
                return
            request()

    def _poll_graph(self) -> None:
        graph = {topic: [p.topic_type for p in self.get_publishers_info_by_topic(topic)]
                 for topic in self._topics}
        plan = plan_channels(self._topics, graph,
                             {topic: relay.type_name for topic, relay in self._relays.items()})
        for topic in plan.remove:
            self._close(topic)
        for topic, type_name in plan.add.items():
            self._open(topic, type_name)
        for topic, types in plan.ambiguous.items():
            self.get_logger().warning(f'{topic}: publishers of several types '
                                      f'({", ".join(types)}): not served',
                                      throttle_duration_sec=60.0)

    def _open(self, topic: str, type_name: str) -> None:
        try:
            schema = message_definition(type_name)
            message_class(type_name)
        except (BagError, ValueError) as error:
            self.get_logger().error(f'{topic}: not served: {error}', throttle_duration_sec=60.0)
            return
        channel = foxglove.Channel(
            topic, message_encoding='cdr', context=self._sdk_context,
            schema=foxglove.Schema(name=type_name, encoding='ros2msg', data=schema.encode()))
        self._relays[topic] = _Relay(channel=channel, type_name=type_name)
        self.get_logger().info(f'channel {topic} [{type_name}]')

    def _close(self, topic: str) -> None:
        relay = self._relays.pop(topic)
        if relay.subscription is not None:
            self.destroy_subscription(relay.subscription)
        relay.channel.close()
        self.get_logger().info(f'channel {topic} removed')

    def _watch(self, topic: str, client: int) -> None:
        relay = self._relays.get(topic)
        if relay is None:  # removed meanwhile
            return
        relay.clients.add(client)
        if relay.subscription is not None:
            return
        publishers = self.get_publishers_info_by_topic(topic)
        relay.counter = GapCounter() if len(publishers) == 1 else None
        qos = relay_qos([p.qos_profile for p in publishers], self._params['queue_depth'])
        relay.subscription = self.create_subscription(
            message_class(relay.type_name), topic, MessageInfoCallback(self._forward(relay)),
            qos, raw=True)
        self.get_logger().info(f'relaying {topic} ({qos.reliability.name.lower()})')

    def _unwatch(self, topic: str, client: int) -> None:
        relay = self._relays.get(topic)
        if relay is None:
            return
        relay.clients.discard(client)
        if not relay.clients and relay.subscription is not None:
            self.destroy_subscription(relay.subscription)
            relay.subscription = None
            self.get_logger().info(f'{topic}: no client left, not relayed')

    def _forward(self, relay: _Relay) -> Callable[[bytes, dict], None]:
        log, counter = relay.channel.log, relay.counter

        def forward(data: bytes, info: dict) -> None:
            if counter is not None:
                counter.observe(info.get('publication_sequence_number'))
            log(data, log_time=info['received_timestamp'] or time.time_ns())
        return forward

    def _publish_diagnostics(self) -> None:
        values = {}
        for topic, relay in self._relays.items():
            if relay.counter is not None:
                values[f'{topic} relayed'] = relay.counter.received
                values[f'{topic} dropped'] = relay.counter.dropped
        dropped = sum(relay.counter.dropped for relay in self._relays.values()
                      if relay.counter is not None)
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if dropped else DiagnosticStatus.OK,
            name=f'{self.get_fully_qualified_name()}: relay',
            message=f'{dropped} message(s) dropped' if dropped else 'ok',
            hardware_id='foxglove-websocket',
            values=[KeyValue(key=key, value=str(value)) for key, value in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(msg)

    def _client(self, node: str, service_type: type) -> Any:
        key = (node, service_type)
        if key not in self._service_clients:
            suffix = {GetParameters: 'get_parameters', SetParameters: 'set_parameters',
                      ListParameters: 'list_parameters'}[service_type]
            self._service_clients[key] = self.create_client(service_type, f'{node}/{suffix}')
        return self._service_clients[key]

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        changed = [to_foxglove(parameter_name(event.node, p.name), p.value)
                   for p in list(event.new_parameters) + list(event.changed_parameters)
                   if parameter_name(event.node, p.name) in self._watched_parameters]
        if changed:
            self._server.publish_parameter_values(changed)

    # ---- SDK threads: ServerListener ---------------------------------------------------
    def on_subscribe(self, client, channel) -> None:
        """Subscribe to the channel's topic (if not yet): a client watches it."""
        self._requests.put(lambda: self._watch(channel.topic, client.id))

    def on_unsubscribe(self, client, channel) -> None:
        """Unsubscribe the channel's topic when no client watches it any more."""
        self._requests.put(lambda: self._unwatch(channel.topic, client.id))

    def on_get_parameters(self, client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        """Return the named parameters, or every parameter of the rig's nodes."""
        try:
            return self._get(param_names)
        except LiveError as error:
            self._status(str(error), foxglove.StatusLevel.Error)
            return []

    def on_set_parameters(self, client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        """Set parameters through each node's set_parameters service; return their values.

        A refused value keeps the node's current value in the answer; the node's reason is
        sent as a warning status message.
        """
        by_node: dict[str, list[tuple[str, foxglove.Parameter]]] = {}
        names = []
        for parameter in parameters:
            try:
                node, name = split_parameter_name(parameter.name)
            except LiveError as error:
                self._status(str(error), foxglove.StatusLevel.Error)
                continue
            by_node.setdefault(node, []).append((name, parameter))
            names.append(parameter.name)
        for node, items in by_node.items():
            try:
                self._set(node, items)
            except LiveError as error:
                self._status(str(error), foxglove.StatusLevel.Error)
        try:
            return self._get(names) if names else []
        except LiveError as error:
            self._status(str(error), foxglove.StatusLevel.Error)
            return []

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        """Send changes of these parameters to the clients (from /parameter_events)."""
        self._watched_parameters.update(param_names)
        if self._parameter_events is None:
            self._requests.put(self._subscribe_parameter_events)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        """Stop sending changes of these parameters."""
        self._watched_parameters.difference_update(param_names)

    def _subscribe_parameter_events(self) -> None:
        if self._parameter_events is None:
            self._parameter_events = self.create_subscription(
                ParameterEvent, '/parameter_events', self._on_parameter_event,
                qos_profile_parameter_events)

    # ---- parameter services, called from the SDK threads -------------------------------
    def _status(self, message: str, level: foxglove.StatusLevel) -> None:
        self.get_logger().warning(message)
        self._server.publish_status(message, level)

    def _on_executor(self, function: Callable[[], Any]) -> Any:
        done = threading.Event()
        result: list[Any] = []

        def run() -> None:
            try:
                result.append(function())
            finally:
                done.set()
        self._requests.put(run)
        if not done.wait(self._params['service_timeout']) or not result:
            raise LiveError('the live node is too busy to serve parameters')
        return result[0]

    def _call(self, node: str, service_type: type, request: Any) -> Any:
        timeout = self._params['service_timeout']
        client = self._on_executor(lambda: self._client(node, service_type))
        if not client.wait_for_service(timeout_sec=timeout):
            raise LiveError(f'{node} does not answer ({client.srv_name} not available)')
        deadline = time.monotonic() + timeout
        while True:
            done = threading.Event()
            future = self._on_executor(lambda: client.call_async(request))
            future.add_done_callback(lambda _: done.set())
            if done.wait(max(0.0, min(RESEND_AFTER, deadline - time.monotonic()))):
                return future.result()
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                raise LiveError(f'{client.srv_name} did not answer within {timeout:g} s')

    def _get(self, names: list[str]) -> list[foxglove.Parameter]:
        wanted: dict[str, list[str]] = {}
        if names:
            for full_name in names:
                node, name = split_parameter_name(full_name)
                wanted.setdefault(node, []).append(name)
        else:
            running = {resolve(ns, name) for name, ns in self.get_node_names_and_namespaces()}
            for node in self._nodes:
                if node in running:
                    listed = self._call(node, ListParameters, ListParameters.Request())
                    wanted[node] = sorted(listed.result.names)
        result = []
        for node, node_names in wanted.items():
            response = self._call(node, GetParameters, GetParameters.Request(names=node_names))
            for name, value in zip(node_names, response.values):
                full_name = parameter_name(node, name)
                self._ros_types[full_name] = value.type
                result.append(to_foxglove(full_name, value))
        return result

    def _set(self, node: str, items: list[tuple[str, foxglove.Parameter]]) -> None:
        messages = []
        for name, parameter in items:
            try:
                messages.append(to_ros(name, parameter, self._ros_types.get(parameter.name)))
            except LiveError as error:
                self._status(f'{node}: {error}', foxglove.StatusLevel.Warning)
        if not messages:
            return
        response = self._call(node, SetParameters, SetParameters.Request(parameters=messages))
        for message, result in zip(messages, response.results):
            full_name = parameter_name(node, message.name)
            if result.successful:
                self.get_logger().info(f'{full_name} set to '
                                       f'{parameter_value_to_python(message.value)!r}')
            else:
                self._status(f'{full_name} refused: {result.reason}',
                             foxglove.StatusLevel.Warning)

    def on_exit(self) -> None:
        """Stop the server (clients see the connection close)."""
        self._server.stop()


def main(args: list[str] | None = None) -> int:
    """Run the live node."""
    return run_node(LiveNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
