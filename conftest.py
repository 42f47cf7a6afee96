"""Fixtures shared by every test tier: a private ROS domain, node processes, rclpy in-process.

Each test that touches DDS gets a ROS_DOMAIN_ID no other test on this machine holds at the
same time (a lock file per domain), and discovery stays on localhost.

Tiers (STYLE): a test that starts a process (a node executable, the serial emulator, a
CLI, a child interpreter) is a ``system`` test: marked automatically when it uses a process
fixture (``SYSTEM_FIXTURES``), explicitly (``pytest.mark.system``) otherwise. Every other
test runs with process creation turned into a failure, so a test that starts a process
without the mark fails in ``make test-fast`` (``-m "not system"``) and in ``make test``
alike.
"""

import _posixsubprocess
import os
import subprocess
from pathlib import Path

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')
REPO = Path(__file__).resolve().parent
SHARED = REPO.parent / 'shared'
if 'AMENT_PREFIX_PATH' not in os.environ:
    os.environ['AMENT_PREFIX_PATH'] = str(REPO / '.venv')

from pms_driver.node_tools import default_to_fast_heartbeat  # noqa: E402 (after the env)

default_to_fast_heartbeat()  # the tests' own writers as every node's: 50 ms heartbeats

#: Fixtures that start processes, here or in a test module (``launch``, ``commander`` and the
#: like use ``ros_env``; test_serial_backend's ``start_emulator``): a test using any of them,
#: directly or through another fixture, is marked ``system``.
SYSTEM_FIXTURES = frozenset({'ros_env', 'launch', 'start_emulator'})


#: The test being set up, run or torn down (pytest_runtest_protocol), None in between.
_current_item = None
#: Where the processes refused to an unmarked test go (item.stash).
_REFUSED = pytest.StashKey[list]()


def pytest_configure(config):
    # matplotlib runs fc-list once to build its font cache: let it happen before any test
    # runs with process creation refused
    import matplotlib.font_manager  # noqa: F401

    # subprocess (Popen, run, ...) starts a process with _fork_exec or os.posix_spawn;
    # multiprocessing with _posixsubprocess.fork_exec or os.fork
    argv = (lambda args: list(args[0])), (lambda args: list(args[1]))
    subprocess._fork_exec = _refused_outside_system_tests(subprocess._fork_exec, argv[0])
    _posixsubprocess.fork_exec = _refused_outside_system_tests(_posixsubprocess.fork_exec,
                                                               argv[0])
    for name, what in (('posix_spawn', argv[1]), ('posix_spawnp', argv[1]),
                       ('system', argv[0]), ('fork', None), ('forkpty', None)):
        setattr(os, name, _refused_outside_system_tests(getattr(os, name), what))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SYSTEM_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.system)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    # fixtures of every scope are set up and torn down inside the protocol of some test:
    # a module fixture that starts a process is refused unless that test is marked system
    global _current_item
    _current_item = item
    try:
        return (yield)
    finally:
        _current_item = None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    result = yield
    refused = item.stash.get(_REFUSED, [])
    if refused:  # the code under test swallowed the refusal
        pytest.fail(f'started a process without the system mark: {refused}', pytrace=False)
    return result


class ProcessRefused(pytest.fail.Exception):
    """A test not marked ``system`` tried to start a process.

    A BaseException, as pytest's own failures: ``except Exception`` does not hide it.
    """


def _refused_outside_system_tests(start, describe):
    """Wrap ``start`` (a way of creating a process) to fail in tests not marked system."""
    def guarded(*args, **kwargs):
        item = _current_item
        if item is None or item.get_closest_marker('system') is not None:
            return start(*args, **kwargs)
        attempt = f'{start.__module__}.{start.__name__}'
        if describe is not None:
            attempt += f' {describe(args)}'
        item.stash.setdefault(_REFUSED, []).append(attempt)
        raise ProcessRefused(
            f'{item.nodeid} starts a process ({attempt}) but is not marked system: mark it '
            '(pytestmark = pytest.mark.system or @pytest.mark.system) or use a fixture of '
            'conftest.SYSTEM_FIXTURES')
    return guarded


@pytest.fixture
def ros_domain():
    """Hold a ROS_DOMAIN_ID (1..100) for this test alone while it runs."""
    from pms_driver.processes import reserve_domain

    with reserve_domain() as domain:
        yield domain


@pytest.fixture
def ros_env(ros_domain):
    """Environment for node processes in this test's domain."""
    return {**os.environ, 'ROS_DOMAIN_ID': str(ros_domain),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}


@pytest.fixture
def launch(ros_env, tmp_path):
    """Start installed executables; every one still running is stopped at teardown.

    ``launch('pms_driver', 'driver', params={...})`` starts one; teardown sends SIGINT,
    then SIGKILL.
    """
    from pms_driver.processes import NodeProcess, ros_arguments

    started = []

    def start(package, executable, *, params=None, remap=None, args=(), param_files=()):
        arguments = list(args) + ros_arguments(parameters=params, remappings=remap,
                                               parameter_files=param_files)
        log = tmp_path / f'{executable}-{len(started)}.log'
        process = NodeProcess(package, executable, arguments, env=ros_env, log_path=log)
        process.log_path = log
        started.append(process)
        return process

    yield start
    for process in reversed(started):
        process.stop(timeout=10.0)


@pytest.fixture
def ros_node(ros_domain):
    """Make an rclpy node in this test's domain, with its own context and executor.

    Yields a ``RosProbe`` with ``.node``, ``.executor`` and ``spin_until(predicate, timeout)``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = rclpy.create_node('test_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    probe = RosProbe(node, executor)
    try:
        yield probe
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


class RosProbe:
    """A test's own node: spin until a condition holds (an event, never a sleep)."""

    def __init__(self, node, executor):
        self.node = node
        self.executor = executor

    def spin_until(self, predicate, *, timeout=30.0, message='condition'):
        """Spin until ``predicate()`` is true; fail the test after ``timeout`` [s]."""
        import time
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                pytest.fail(f'timed out after {timeout} s waiting for {message}')
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, client, request, *, timeout=30.0):
        """Call a service and return its response (resent if the response is lost)."""
        from pms_driver.node_tools import call_service
        try:
            return call_service(self.executor, client, request, timeout=timeout)
        except TimeoutError as error:
            pytest.fail(str(error))
