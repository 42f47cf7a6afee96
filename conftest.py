"""Fixtures shared by every test tier: a private ROS domain, node processes, rclpy in-process.

Each test that touches DDS gets a ROS_DOMAIN_ID no other test on this machine holds at the
same time (a lock file per domain), and discovery stays on localhost.
"""

import os
from pathlib import Path

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')
REPO = Path(__file__).resolve().parent
SHARED = REPO.parent / 'shared'
if 'AMENT_PREFIX_PATH' not in os.environ:
    os.environ['AMENT_PREFIX_PATH'] = str(REPO / '.venv')


@pytest.fixture
def ros_domain():
    """A ROS_DOMAIN_ID (1..100) held exclusively by this test while it runs."""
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
    """Start installed executables (``launch('pms_driver', 'driver', params={...})``);
    every one still running is stopped at teardown (SIGINT, then SIGKILL)."""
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
    """An rclpy node in this test's domain, with its own context and executor.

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
