"""Process plumbing of the lab run: stages of processes, progress, a monitor node.

See :mod:`pms_ident.lab` for what the lab does.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.experimental import EventsExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_driver.node_tools import call_service
from pms_driver.processes import NodeProcess, ros_arguments, stop_all
from pms_ident.lab.options import LabError, LabOptions

__all__ = ['LAB_DOMAINS', 'Progress', 'Monitor', 'Stage', 'stage', 'wait_for_exit',
           'on_interrupt']

#: The ROS_DOMAIN_IDs the lab reserves for itself when none is given (first, last).
LAB_DOMAINS = (71, 100)
#: The driver's process name (package/executable).
DRIVER = 'pms_driver/driver'
#: Spins in a row that handle no message before the monitor's queue counts as empty [1].
_IDLE_SPINS = 5
#: Set by :func:`on_interrupt`, the lab's SIGINT handler.
_interrupted = threading.Event()


def on_interrupt(signum, frame) -> None:
    """Handle SIGINT as Python does (KeyboardInterrupt), and note that it came.

    A KeyboardInterrupt raised while rclpy's EventsExecutor calls a Python callback comes
    out of ``spin_once`` as pybind11's RuntimeError "Unable to convert call argument";
    :func:`_interruptible` turns that back into the interrupt it was.
    """
    _interrupted.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def _interruptible() -> Iterator[None]:
    """Spin an EventsExecutor: a RuntimeError after SIGINT is the KeyboardInterrupt."""
    try:
        yield
    except RuntimeError:
        if _interrupted.is_set():
            raise KeyboardInterrupt from None
        raise


class Progress:
    """A one-line progress bar with the time left, fed with experiment time [s].

    On a terminal the bar is redrawn in place; elsewhere, or with ``lines`` (several
    experiments at once), it is a line at 0, 25, 50, 75 and 100 %.
    """

    def __init__(self, label: str, total: float, stream=sys.stdout, *,
                 lines: bool = False) -> None:
        self.label = label
        self.total = max(total, 1e-9)
        self.stream = stream
        self.started = time.monotonic()
        self.shown = -1
        self.tty = stream.isatty() and not lines

    def update(self, done: float) -> None:
        """Show ``done`` seconds of ``total``."""
        fraction = min(max(done / self.total, 0.0), 1.0)
        percent = int(fraction * 100)
        if percent == self.shown or (not self.tty and percent % 25 and percent != 100):
            return
        self.shown = percent
        elapsed = time.monotonic() - self.started
        left = elapsed * (1 - fraction) / fraction if fraction > 0 else float('nan')
        bar = '#' * (percent // 5) + '-' * (20 - percent // 5)
        text = (f'  {self.label:<28} [{bar}] {percent:3d} %  '
                f'{"" if math.isnan(left) else f"{left:4.0f} s left"}')
        self.stream.write(('\r' + text) if self.tty else text + '\n')
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        self.update(self.total)
        if self.tty:
            self.stream.write('\n')


class Monitor:
    """The lab's own rclpy node: follows joint_states for progress and calls services.

    One per domain the lab runs on, each with its own ``name`` (rosout tells them apart).
    """

    def __init__(self, domain: int, *, namespace: str = '', name: str = 'lab_monitor') -> None:
        self._driver_status = interface.diagnostic_name(f'{namespace}/pms_driver')
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, namespace=namespace or None, context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._handled = 0  # callbacks run, to tell when the queue is empty
        self.restart()
        self.node.create_subscription(JointState, interface.JOINT_STATES, self._on_sample,
                                      interface.SAMPLE_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      10)

    def _on_sample(self, msg) -> None:
        self._handled += 1
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.first_stamp is None:
            self.first_stamp = stamp
        if self.first_active_stamp is None and msg.effort and msg.effort[0] != 0.0:
            self.first_active_stamp = stamp
        self.last_stamp = stamp
        self.samples += 1

    def _on_diagnostics(self, msg) -> None:
        self._handled += 1
        for status in msg.status:
            if status.name == self._driver_status:
                values = {item.key: item.value for item in status.values}
                self.driver_commands = int(values.get('commands', 0))

    def restart(self, *, forget_queued: bool = True) -> None:
        """Forget the previous stage's samples and driver counts.

        Between stages (``forget_queued``, no driver running) also the samples still
        queued: a stopping driver lets every reader catch up, so this reader may hold up to
        the writer's history (2 s) of the last stage's samples, and taken as the new
        stage's they would end it at once. Not while a driver runs: its samples keep
        coming. Then (the experiment begins now) the experiment time restarts, but the
        first applied voltage is kept (:attr:`active_elapsed`): a closed-loop step starts
        with its controller, on a realtime rig before this restart, and may be over by now
        (at exactly 0 V on an ideal plant, where the lab waited for a voltage for ever).
        """
        idle = 0 if forget_queued else _IDLE_SPINS
        while idle < _IDLE_SPINS:  # a spin may also handle an internal event: a few idle
            handled = self._handled
            with _interruptible():
                self.executor.spin_once(timeout_sec=0.01)
            idle = idle + 1 if self._handled == handled else 0
        self.first_stamp = None
        if forget_queued:
            self.first_active_stamp = None
        self.last_stamp, self.samples = 0.0, 0
        self.driver_commands = 0

    @property
    def elapsed(self) -> float:
        """Experiment time seen so far [s]."""
        return 0.0 if self.first_stamp is None else self.last_stamp - self.first_stamp

    @property
    def active_elapsed(self) -> float:
        """Experiment time since the first non-zero applied voltage [s]."""
        start = self.first_active_stamp
        return 0.0 if start is None else self.last_stamp - start

    def wait_for_reader(self, topic: str, node_name: str, *, timeout: float = 30.0) -> None:
        """Wait until node ``node_name`` subscribes ``topic`` (a fully qualified name)."""
        self._spin_until(lambda: any(
            info.node_name == node_name
            for info in self.node.get_subscriptions_info_by_topic(topic)),
            timeout, f'{node_name} did not subscribe {topic}')

    def wait_for_driver_commands(self, *, timeout: float = 30.0) -> None:
        """Wait until the driver's /diagnostics count a received voltage_command.

        Then the link from a controller to the driver is up (its discovery can take seconds).
        """
        self._spin_until(lambda: self.driver_commands, timeout,
                         'the driver received no voltage_command')

    def _spin_until(self, done: Callable[[], Any], timeout: float, failure: str) -> None:
        """Spin until ``done()``; raise LabError '``failure`` within ``timeout`` [s]'."""
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise LabError(f'{failure} within {timeout:g} s')
            self.spin_once()

    def spin_once(self, timeout: float = 0.05) -> None:
        """Wait up to ``timeout`` [s] for a message, then process what is queued.

        One callback per call would let a lockstep driver run far ahead of the monitor: a
        step experiment would run on for seconds after its end, its bag many times longer.
        But the queue is drained for ``timeout`` at most: a realtime driver's samples keep
        coming, and a monitor that fell behind them (held off on a loaded machine) would
        otherwise never return, and the lab would never see its experiment end.
        """
        deadline = time.monotonic() + timeout
        handled = self._handled
        with _interruptible():
            self.executor.spin_once(timeout_sec=timeout)
            while self._handled != handled and time.monotonic() < deadline:
                handled = self._handled
                self.executor.spin_once(timeout_sec=0.0)

    def call_trigger(self, service: str, *, timeout: float = 60.0) -> tuple[bool, str]:
        """Call a std_srvs/Trigger service; return (success, message)."""
        client = self.node.create_client(Trigger, service)
        try:
            with _interruptible():
                response = call_service(self.executor, client, Trigger.Request(),
                                        timeout=timeout)
        except TimeoutError as error:
            raise LabError(str(error)) from None
        finally:
            self.node.destroy_client(client)
        return response.success, response.message

    def close(self) -> None:
        """Destroy the node and its context."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


class Stage:
    """Processes of one experiment; every one is stopped when the stage ends."""

    def __init__(self, name: str, *, env: dict[str, str], logs: Path) -> None:
        self.name = name
        self.env = env
        self.logs = logs
        self.processes: list[NodeProcess] = []

    def start(self, package: str, executable: str, *, parameters: dict | None = None,
              remappings: dict | None = None, parameter_files=()) -> NodeProcess:
        """Start an installed executable with ROS arguments; its output goes to a log."""
        self.logs.mkdir(parents=True, exist_ok=True)
        args = ros_arguments(parameters=parameters, remappings=remappings,
                             parameter_files=parameter_files)
        process = NodeProcess(package, executable, args, env=self.env,
                              log_path=self.logs / f'{self.name}-{executable}.log')
        self.processes.append(process)
        return process

    def start_all(self, options: LabOptions, monitor: Monitor, *,
                  observers: list[tuple[str, str, dict]], actors: list[tuple[str, str, dict]]
                  ) -> list[NodeProcess]:
        """Start the driver, the observers and the actors; return the actors' processes.

        The observers (recorder, identifier) are keyword arguments of :meth:`start`, their
        node named as the executable; the actors are the controller and the experiment.

        In lockstep the driver waits for every joint_states reader (the observers, the
        actors and the monitor), so the order does not matter. In realtime the driver runs
        first, each observer is waited for until it reads joint_states, and only then do
        the actors start in order, so the bag holds the whole experiment: a controller is
        waited for until the driver counts its commands, before the experiment (which waits
        by itself for a reader of what it drives) starts.
        """
        readers = len(observers) + len(actors) + 1
        remap = options.remappings()  # every node in the rig's namespace
        observers, actors = ([(package, executable, {
                                  **kwargs, 'remappings': {**kwargs.get('remappings', {}),
                                                           **remap}})
                              for package, executable, kwargs in group]
                             for group in (observers, actors))
        driver = ('pms_driver', 'driver', {
            'parameters': options.driver_parameters(subscribers=readers), 'remappings': remap})
        if options.lockstep:
            for package, executable, kwargs in observers:
                self.start(package, executable, **kwargs)
            started = [self.start(package, executable, **kwargs)
                       for package, executable, kwargs in actors]
            self.start(driver[0], driver[1], **driver[2])
            return started
        self.start(driver[0], driver[1], **driver[2])
        for package, executable, kwargs in observers:
            self.start(package, executable, **kwargs)
            monitor.wait_for_reader(options.qualified('joint_states'), executable)
        started = []
        for package, executable, kwargs in actors:
            started.append(self.start(package, executable, **kwargs))
            monitor.wait_for_reader(options.qualified('joint_states'), executable)
            if executable.endswith('_controller'):
                monitor.wait_for_driver_commands()
        monitor.restart(forget_queued=False)  # the experiment begins now, not with the driver
        return started

    def check_alive(self) -> None:
        """Raise LabError naming a process that died (with the tail of its log)."""
        for process in self.processes:
            code = process.poll()
            if code is not None and code != 0:
                log = self.logs / f'{self.name}-{process.name.split("/")[1]}.log'
                tail = log.read_text().strip().splitlines()[-1:] if log.exists() else []
                raise LabError(f'{process.name} exited with code {code} during '
                               f'{self.name}: {" ".join(tail) or "see " + str(log)}')

    def stop_driver(self) -> None:
        """Stop the driver; it exits once every reader holds every sample (or after 3.5 s)."""
        for process in self.processes:
            if process.name == DRIVER:
                process.stop(timeout=10.0)

    def stop(self) -> None:
        """Stop every process, the driver first so no new samples arrive, then the rest at once."""
        self.stop_driver()
        stop_all(self.processes, timeout=10.0)


@contextlib.contextmanager
def stage(name: str, *, env: dict[str, str], logs: Path) -> Iterator[Stage]:
    """Run a stage; its processes are stopped on exit, on error and on Ctrl-C."""
    current = Stage(name, env=env, logs=logs)
    try:
        yield current
    finally:
        current.stop()


def wait_for_exit(process: NodeProcess, current: Stage, monitor: Monitor,
                  progress: Progress, *, timeout: float) -> None:
    """Spin the monitor until ``process`` exits 0, showing progress; LabError otherwise."""
    deadline = time.monotonic() + timeout
    while process.poll() is None:
        current.check_alive()
        if time.monotonic() > deadline:
            raise LabError(f'{process.name} did not finish within {timeout:g} s')
        monitor.spin_once()
        progress.update(monitor.elapsed)
    progress.close()
    if process.poll() != 0:
        current.check_alive()
        raise LabError(f'{process.name} failed with exit code {process.poll()}')
