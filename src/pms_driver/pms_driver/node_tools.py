"""Node plumbing shared by every PMS node: parameters, main(), start-up checks, services.

Parameter declaration and validation (:class:`Param`, :class:`ParameterBinding`), the
main loop of every node (:func:`run_node`: local discovery by default, one-line start-up
errors, clean Ctrl-C), and a service call that survives a lost response
(:func:`call_service`).

Each node lists its parameters once as :class:`Param` records; :class:`ParameterBinding`
declares them with descriptors (description with unit, range, read-only), validates every
change in the on-set callback (types, finiteness, choices, then the node's own
cross-parameter rule) and hands accepted values to the node in the post-set callback, so a
rejected change keeps the old value and says why.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import rclpy
import yaml
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.client import Client
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from pms_driver.scheduling import raise_priority

__all__ = ['Param', 'LOOP_PRIORITY', 'take_loop_priority', 'ParameterBinding', 'StartupError',
           'UsageError', 'MessageInfoCallback', 'call_service', 'default_to_local_discovery',
           'FAST_HEARTBEAT_PROFILE', 'default_to_fast_heartbeat', 'parameter_files',
           'check_parameter_file', 'run_node', 'run_nodes']

#: Exit code of a node whose command line or parameter file is unusable (as argparse's).
USAGE_EXIT = 2


class StartupError(Exception):
    """A node cannot start (bad parameter, missing backend): one line for the user."""


class UsageError(StartupError):
    """The command line or a parameter file is unusable: one line, exit code 2."""


class MessageInfoCallback:
    """A subscription callback taking ``(message, message_info)`` under every executor.

    rclpy picks the two-argument form by the callback's signature. The Jazzy
    ``EventsExecutor`` then passes the ``(message, info)`` tuple as one argument (its
    ``HandleSubscriptionReady`` calls ``callback(msg_info)``) where the other executors pass
    two, so this callable declares two parameters and accepts both. ``info`` is rclpy's
    dict: ``source_timestamp``, ``received_timestamp`` [ns], ``publication_sequence_number``.

    Parameters
    ----------
    handler : callable
        ``handler(message, info)``.
    """

    __signature__ = inspect.Signature([
        inspect.Parameter('message', inspect.Parameter.POSITIONAL_ONLY),
        inspect.Parameter('info', inspect.Parameter.POSITIONAL_ONLY)])

    def __init__(self, handler: Callable[[Any, dict], None]) -> None:
        self._handler = handler

    def __call__(self, *args: Any) -> None:
        """Call the handler with the message and its info."""
        message, info = args if len(args) == 2 else args[0]
        self._handler(message, info)


def default_to_local_discovery(environ: dict = os.environ) -> str:
    """Keep DDS discovery on this machine unless the user chose a range; say which.

    A teaching lab runs many rigs and student PCs on one network, often all on domain 0:
    with the DDS default (subnet multicast) every rig's driver would hear every student's
    controller. So an unset ``ROS_AUTOMATIC_DISCOVERY_RANGE`` becomes ``LOCALHOST``
    (before ``rclpy.init``, which reads it); an explicit value (``SUBNET`` for a multi-PC
    rig, with ``ROS_STATIC_PEERS``) is respected.

    Returns
    -------
    str
        One line for the start-up log.
    """
    key = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
    if environ.get(key, '') == '':
        environ[key] = 'LOCALHOST'
        return (f'discovery: this machine only ({key} was unset, now LOCALHOST; set it to '
                'SUBNET to reach other machines)')
    return f'discovery: {key}={environ[key]}, ROS_DOMAIN_ID={environ.get("ROS_DOMAIN_ID", "0")}'


#: Fast DDS profile shipped with this package: reliable writers' heartbeat every 50 ms.
FAST_HEARTBEAT_PROFILE = Path(__file__).with_name('fastdds_heartbeat.xml')
#: What tells Fast DDS of a profile file: the variable (Jazzy's Fast DDS 2.x reads
#: FASTRTPS_DEFAULT_PROFILES_FILE, Fast DDS 3 renamed it FASTDDS_DEFAULT_PROFILES_FILE), and
#: the file it reads from the working directory when the variable is not set.
_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
_PROFILE_FILES = ('DEFAULT_FASTRTPS_PROFILES.xml', 'DEFAULT_FASTDDS_PROFILES.xml')


def default_to_fast_heartbeat(environ: dict = os.environ) -> str | None:
    """Let reliable writers repair a lost message within 50 ms, not Fast DDS's 3 s.

    A reliable writer resends what a reader missed, and learns that a reader has a sample,
    only after it sends a heartbeat: every 3 s by default. A lockstep loop then stalls
    for up to 3 s on a command lost on a loaded machine, a lockstep driver waits 3 s for
    sample 0's acknowledgement, and a stopping driver waits for its readers as long. So,
    before ``rclpy.init``, when the RMW is Fast DDS and no profile file of the user's is
    set (or in the working directory), :data:`FAST_HEARTBEAT_PROFILE` becomes the default,
    under both names of the variable (see :data:`_PROFILE_VARIABLES`).

    Returns
    -------
    str or None
        One line for the start-up log when the profile was chosen.
    """
    if environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp':
        return None
    if any(environ.get(key) for key in _PROFILE_VARIABLES) or any(
            Path(name).exists() for name in _PROFILE_FILES):
        return None
    for key in _PROFILE_VARIABLES:
        environ[key] = str(FAST_HEARTBEAT_PROFILE)
    return (f'reliable writers: heartbeat every 50 ms ({_PROFILE_VARIABLES[0]}='
            f'{FAST_HEARTBEAT_PROFILE}; set your own to override)')


def parameter_files(args: Sequence[str]) -> list[str]:
    """Return the ``--params-file`` paths among the ROS arguments of a command line."""
    files, ros = [], False
    for index, arg in enumerate(args):
        if arg == '--ros-args':
            ros = True
        elif arg == '--':
            ros = False
        elif ros and arg == '--params-file' and index + 1 < len(args):
            files.append(args[index + 1])
    return files


def check_parameter_file(path: str) -> dict:
    """Read a ROS parameter file; return its mapping of node keys to entries.

    rcl accepts an empty file, or one of comments only, silently, and the node would start
    on its defaults (a controller with p = i = 0): that is refused here, as is anything
    that is not a mapping of node names to ``ros__parameters`` mappings.

    Raises
    ------
    UsageError
        The file is missing, unreadable, not YAML, empty, or not a parameter file.
    """
    try:
        with open(path, 'rb') as stream:
            data = yaml.safe_load(stream)
    except OSError as error:
        raise UsageError(f'--params-file {path}: {error.strerror}') from None
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise UsageError(f'--params-file {path}: not valid YAML: '
                         f'{" ".join(str(error).split())}') from None
    if data is None:
        raise UsageError(f'--params-file {path}: the file is empty')
    if not isinstance(data, dict) or not all(
            isinstance(entry, dict) and isinstance(entry.get('ros__parameters'), dict)
            for entry in data.values()):
        raise UsageError(f'--params-file {path}: not a ROS parameter file (expected '
                         '"<node name>: {ros__parameters: {name: value}}")')
    return data


def _key_matches(key: str, fully_qualified_name: str) -> bool:
    """Return whether a parameter-file node key names the node.

    Keys are ``/**``, ``/ns/node``, ``node`` or have wildcards, with rcl's rules: ``*`` is
    one name token, ``/**`` any number of them.
    """
    key = key if key.startswith('/') else '/' + key
    pattern = ''
    for part in re.split(r'(/\*\*|\*)', key):
        if part == '/**':
            pattern += '(/[^/]+)*'
        elif part == '*':
            pattern += '[^/]+'
        else:
            pattern += re.escape(part)
    return re.fullmatch(pattern, fully_qualified_name) is not None


def _rcl_error_line(error: Exception) -> str:
    """Return the user's part of an rcl argument error, without rcl's source locations."""
    text = ' '.join(str(error).split())
    text = re.sub(r',? at /\S+:\d+', '', text).replace('failed to initialize rcl: ', '')
    return text.replace('Error: error not set', 'no value after :=').rstrip(' .,')


@dataclasses.dataclass(frozen=True)
class Param:
    """One ROS parameter of a node.

    Parameters
    ----------
    name : str
        Parameter name.
    default : bool, int, float or str
        Default value; its type is the parameter's type (write doubles as 1.0, not 1).
    description : str
        What it is, with its unit in brackets, e.g. 'sample rate [Hz]'.
    limits : tuple of float, optional
        Inclusive (low, high) range, enforced by rclpy and shown by rqt_reconfigure.
    choices : tuple of str, optional
        Allowed values of a string parameter.
    read_only : bool
        Fixed at start-up (``--ros-args -p`` or a parameter file only).
    """

    name: str
    default: Any
    description: str
    limits: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        """Return the ParameterDescriptor that declares this parameter."""
        descriptor = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices:
            descriptor.additional_constraints = 'one of: ' + ', '.join(self.choices)
        if self.limits is not None:
            low, high = self.limits
            if isinstance(self.default, float):
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=float(low), to_value=float(high))]
            elif isinstance(self.default, int) and not isinstance(self.default, bool):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
        return descriptor

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is not acceptable, or None."""
        if isinstance(value, float) and not math.isfinite(value):
            return f'{self.name} must be finite, got {value}'
        if self.limits is not None and not self.limits[0] <= value <= self.limits[1]:
            return f'{self.name} must be within [{self.limits[0]}, {self.limits[1]}], got {value}'
        if self.choices and value not in self.choices:
            return f'{self.name} must be one of {", ".join(self.choices)}, got {value!r}'
        return None


#: ``realtime_priority`` of the nodes that answer samples beside the driver (controllers,
#: experiment): see :func:`take_loop_priority`.
LOOP_PRIORITY = Param(
    'realtime_priority', 40, "SCHED_FIFO priority of every thread of the node's process (run "
    'as an executable) where the system permits it, else normal scheduling; below the '
    "driver's, 0 = always normal [1]", limits=(0, 99), read_only=True)


def take_loop_priority(node: Node, priority: int) -> None:
    """Raise every thread of the process to SCHED_FIFO ``priority`` (0: none) and log it.

    The ``on_run`` of a node that answers samples (called by :func:`run_node`, so not when a
    test builds the node in-process): a loaded machine then does not hold its answer back,
    nor let it fall behind the other nodes of the loop (:mod:`pms_driver.scheduling`).
    """
    node.get_logger().info(f'scheduling: {raise_priority(priority, whole_process=True)}')


class ParameterBinding:
    """Declares a node's parameters and routes validated changes to it.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    params : sequence of Param
        Its parameters.
    validate : callable, optional
        ``validate(candidate: dict) -> None`` raising ValueError with the reason for a
        candidate set of all values that breaks a cross-parameter rule (or that the core's
        own ``validate()`` refuses).
    apply : callable, optional
        ``apply(values: dict, changed: set)`` called after a change was accepted.
    """

    def __init__(self, node: Node, params: Sequence[Param], *,
                 validate: Callable[[dict], None] | None = None,
                 apply: Callable[[dict, set], None] | None = None) -> None:
        self._node = node
        self._specs = {p.name: p for p in params}
        self._validate = validate
        self._apply = apply
        self.values: dict[str, Any] = {}
        for spec in params:
            try:
                value = node.declare_parameter(spec.name, spec.default,
                                               spec.descriptor()).value
            except ParameterException as error:  # out of range, wrong type at start-up
                raise StartupError(f'parameter {spec.name}: {" ".join(str(error).split())}'
                                   ) from None
            reason = spec.check(value)
            if reason is not None:
                raise StartupError(f'parameter {reason}')
            self.values[spec.name] = value
        if validate is not None:
            try:
                validate(dict(self.values))
            except ValueError as error:
                raise StartupError(f'parameters: {error}') from None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _on_set(self, parameters) -> SetParametersResult:
        candidate = dict(self.values)
        for parameter in parameters:
            spec = self._specs.get(parameter.name)
            if spec is None:
                continue
            reason = spec.check(parameter.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
            candidate[parameter.name] = parameter.value
        if self._validate is not None:
            try:
                self._validate(candidate)
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _post_set(self, parameters) -> None:
        changed = {p.name for p in parameters if p.name in self._specs}
        for parameter in parameters:
            if parameter.name in changed:
                self.values[parameter.name] = parameter.value
        if changed and self._apply is not None:
            self._apply(dict(self.values), changed)


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *,
             events_executor: bool = True) -> int:
    """Create the node, spin it until it finishes, Ctrl-C or shutdown, and clean up.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``). A node that ends by itself sets its
        ``exit_code`` attribute (None while running). ``on_run()``, if the node has one, is
        called once before the spin starts (what a node does only as its own process, not
        when a test builds it in-process: the controllers take realtime priority there);
        ``on_exit()`` is called on the way out if it has one.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``); default ``sys.argv``.
    events_executor : bool
        Spin with ``rclpy.experimental.EventsExecutor`` (about 3x faster per message)
        instead of the SingleThreadedExecutor. It is spun with ``spin_once`` in a loop:
        its ``spin()`` does not return on SIGINT in this rclpy.

    Discovery stays on this machine unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` says
    otherwise (:func:`default_to_local_discovery`). Before anything starts, every
    ``--params-file`` is checked (:func:`check_parameter_file`), and after the node is
    built, that one of them has an entry for it; a malformed ``-p`` or parameter file is
    one line on stderr and exit code 2, never a traceback.

    SIGINT and SIGTERM end the spin loop; the context stays valid until ``on_exit()`` has
    run, so a node can still publish on the way out (the driver drives 0 V, the experiment
    closes its segment). rclpy's own handler would shut the context down first, and a
    callback in flight would fail with "publisher's context is invalid".

    Returns
    -------
    int
        The node's exit code, 0 after Ctrl-C, 2 for an unusable command line or parameter
        file, or 1 when it could not start (the reason is printed on one line).
    """
    return run_nodes([factory], args, events_executor=events_executor)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None, *,
              events_executor: bool = True) -> int:
    """Run several nodes composed in one process and one executor, as :func:`run_node` one.

    Each is still a node of its own (its name, parameters, topics), built in the order
    given, ``on_run()`` in that order, ``on_exit()`` in reverse (so a driver built first
    stops last, after the nodes that read it). The process ends when one node sets its
    ``exit_code`` (an experiment that is done), on Ctrl-C or shutdown. Every
    ``--params-file`` needs an entry for one of the nodes at least.

    Returns
    -------
    int
        The first non-zero exit code of a node, else 0; 2 and 1 as :func:`run_node`.
    """
    argv = list(sys.argv if args is None else args)
    discovery = default_to_local_discovery()
    heartbeat = default_to_fast_heartbeat()
    nodes: list[Node] = []
    code = 0
    try:
        files = {path: check_parameter_file(path) for path in parameter_files(argv)}
        try:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except _rclpy.RCLError as error:
            raise UsageError(_rcl_error_line(error)) from None
        stop = threading.Event()
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
        for factory in factories:
            nodes.append(factory())
            nodes[-1].get_logger().info(discovery)
            if heartbeat is not None:
                nodes[-1].get_logger().info(heartbeat)
        names = [node.get_fully_qualified_name() for node in nodes]
        for path, data in files.items():
            if not any(_key_matches(key, name) for key in data for name in names):
                raise UsageError(f'--params-file {path}: no entry for node {", ".join(names)} '
                                 f'(its keys: {", ".join(map(str, data))}; use '
                                 f'"{names[0]}:" or "/**:")')
        if events_executor:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        for node in nodes:
            on_run = getattr(node, 'on_run', None)
            if on_run is not None:
                on_run()
        while not stop.is_set() and rclpy.ok() and all(
                getattr(node, 'exit_code', None) is None for node in nodes):
            executor.spin_once(timeout_sec=0.1)
        code = _exit_code(nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as error:
        print(f'error: {error}', file=sys.stderr, flush=True)
        code = USAGE_EXIT if isinstance(error, UsageError) else 1
    finally:
        for node in reversed(nodes):
            on_exit = getattr(node, 'on_exit', None)
            if on_exit is not None:
                on_exit()  # may fail the exit (a recorder that cannot close its bag)
        code = code or _exit_code(nodes)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _exit_code(nodes: Sequence[Node]) -> int:
    """Return the first non-zero ``exit_code`` of ``nodes``, else 0."""
    return next((code for node in nodes if (code := getattr(node, 'exit_code', None))), 0)


def call_service(executor: Executor, client: Client, request: Any, *,
                 timeout: float = 30.0, resend_after: float = 5.0) -> Any:
    """Call a service, spinning ``executor``; resend the request until an answer comes.

    The request is sent again every ``resend_after``.

    A Fast DDS server whose response writer has not matched the client's reader within
    100 ms drops the response ("client will not receive response"), although
    ``wait_for_service`` said yes: on a loaded machine that happens. Only for requests
    that may be served twice (a trigger whose repetition changes nothing, parameters).

    Parameters
    ----------
    executor : rclpy.executors.Executor
        Spins the client's node.
    client : rclpy.client.Client
        The service client.
    request
        The request message.
    timeout : float
        For the service to appear and answer, in all [s].
    resend_after : float
        Wall time between sends of the request [s].

    Returns
    -------
    The first response.

    Raises
    ------
    TimeoutError
        The service did not appear, or did not answer, within ``timeout``.
    """
    deadline = time.monotonic() + timeout
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f'service {client.srv_name} did not appear within {timeout:g} s')
    futures = []
    try:
        while True:
            futures.append(client.call_async(request))
            resend = min(time.monotonic() + resend_after, deadline)
            while time.monotonic() < resend:
                for future in futures:
                    if future.done():
                        return future.result()
                executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= deadline:
                raise TimeoutError(f'service {client.srv_name} did not answer within '
                                   f'{timeout:g} s ({len(futures)} requests)')
    finally:
        for future in futures:
            client.remove_pending_request(future)
