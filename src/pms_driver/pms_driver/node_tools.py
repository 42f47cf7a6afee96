"""Node plumbing shared by every PMS node: parameters, main(), a service call that resends.

Parameter declaration and validation, main(), and a service call that survives a lost
response (:func:`call_service`).

Each node lists its parameters once as :class:`Param` records; :class:`ParameterBinding`
declares them with descriptors (description with unit, range, read-only), validates every
change in the on-set callback (types, finiteness, choices, then the node's own
cross-parameter rule) and hands accepted values to the node in the post-set callback, so a
rejected change keeps the old value and says why.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import sys
import threading
import time
from typing import Any, Callable, Sequence

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.client import Client
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

__all__ = ['Param', 'ParameterBinding', 'StartupError', 'call_service', 'run_node']


class StartupError(Exception):
    """A node cannot start (bad parameter, missing backend): one line for the user."""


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
        ``exit_code`` attribute (None while running); ``on_exit()`` is called if it has one.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``).
    events_executor : bool
        Spin with ``rclpy.experimental.EventsExecutor`` (about 3x faster per message)
        instead of the SingleThreadedExecutor. It is spun with ``spin_once`` in a loop:
        its ``spin()`` does not return on SIGINT in this rclpy.

    SIGINT and SIGTERM end the spin loop; the context stays valid until ``on_exit()`` has
    run, so a node can still publish on the way out (the driver drives 0 V, the experiment
    closes its segment). rclpy's own handler would shut the context down first, and a
    callback in flight would fail with "publisher's context is invalid".

    Returns
    -------
    int
        The node's exit code, 0 after Ctrl-C, or 1 when it could not start (the reason is
        printed on one line).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    node = None
    code = 0
    try:
        node = factory()
        if events_executor:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok() and getattr(node, 'exit_code', None) is None:
            executor.spin_once(timeout_sec=0.1)
        code = getattr(node, 'exit_code', None) or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as error:
        print(f'error: {error}', file=sys.stderr, flush=True)
        code = 1
    finally:
        if node is not None:
            on_exit = getattr(node, 'on_exit', None)
            if on_exit is not None:
                on_exit()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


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
