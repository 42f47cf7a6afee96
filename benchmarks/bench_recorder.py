"""Recorder throughput: messages per second ``pms_ident recorder`` keeps without loss.

A publisher process sends one-joint JointState messages (pre-serialized, as the driver's)
on ``/bench`` with the driver's QoS (reliable, keep last 100) at increasing rates; for each
rate a fresh recorder records them, and the bag is counted after the recorder closed it.
Beside it, in the same run, the raw write speed of the storage library
(:func:`bench_bag_write.write_bag`, BagWriter in a loop) says how much of the recorder's
budget the middleware and the executor take. Run, after installing the packages::

    AMENT_PREFIX_PATH=$PWD/.venv .venv/bin/python benchmarks/bench_recorder.py

The nodes use a ROS domain of their own in 215-232, on localhost.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from bench_bag_write import DRIVER_RATE, best_rate, write_bag
from pms_driver.processes import NodeProcess, ros_arguments, reserve_domain
from pms_ident.bag import BagReader
from pms_ident.bag.synthetic import joint_state_cdr

TOPIC = '/bench'
#: Rates tried, in order [messages/s].
RATES = (1000, 2000, 5000, 10_000, 20_000, 30_000, 40_000, 60_000)
#: How long each rate is sent [s].
SECONDS = 3.0
#: How long the publisher waits for the recorder to acknowledge the last message [s].
ACK_TIMEOUT = 10.0


def payload() -> bytes:
    """Return the CDR bytes of a driver-like JointState sample."""
    return joint_state_cdr(stamp_ns=1_700_000_000_000_000_000, position=0.1, velocity=10.0,
                           effort=0.5)


def publish(rate: float, count: int) -> int:
    """Send ``count`` messages at ``rate`` [1/s] once the recorder listens (the publisher process).

    Prints ``published N achieved R`` (R in messages/s of the sending itself).
    """
    import rclpy
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState

    from pms_driver import interface

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    publisher = node.create_publisher(JointState, TOPIC, interface.SAMPLE_QOS)
    data = payload()
    try:
        while publisher.get_subscription_count() < 1:
            time.sleep(0.01)  # the recorder discovers the topic and subscribes
        period_ns = round(1e9 / rate)
        start = time.perf_counter_ns()
        for k in range(count):
            deadline = start + k * period_ns
            while (ahead := deadline - time.perf_counter_ns()) > 0:
                if ahead > 1_000_000:
                    time.sleep((ahead - 500_000) * 1e-9)
            publisher.publish(data)
        achieved = count / ((time.perf_counter_ns() - start) * 1e-9)
        publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
        print(f'published {count} achieved {achieved:.0f}', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def record_at(rate: int, directory: Path, env: dict) -> tuple[int, float, int]:
    """Record ``SECONDS`` of messages sent at ``rate``.

    Returns
    -------
    tuple
        Messages published, the rate achieved by the publisher [1/s], messages recorded.
    """
    bag = directory / f'rate_{rate}'
    recorder = NodeProcess('pms_ident', 'recorder', ros_arguments(
        parameters={'output': str(bag), 'topics': [TOPIC]}), env=env,
        log_path=directory / f'recorder_{rate}.log')
    try:
        sender = subprocess.run(
            [sys.executable, __file__, '--publish', str(rate), str(round(rate * SECONDS))],
            env=env, capture_output=True, text=True, check=True, timeout=120)
    finally:
        recorder.stop(timeout=30.0)
    _, published, _, achieved = sender.stdout.split()
    with BagReader(bag) as reader:
        recorded = reader.info.message_count
    return int(published), float(achieved), recorded


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print a table, the sustained rate and its ratio to BagWriter.

    Parameters
    ----------
    argv : sequence of str, optional
        ``--rates R1 R2 ...`` [messages/s] (default RATES); ``--publish RATE COUNT`` runs
        the publisher process instead.

    Returns
    -------
    int
        0.
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rates', type=int, nargs='+', default=list(RATES))
    parser.add_argument('--publish', nargs=2, type=float, metavar=('RATE', 'COUNT'),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.publish:
        return publish(args.publish[0], int(args.publish[1]))
    data = payload()
    storage = best_rate(write_bag, data, 200_000, 3)
    sustained = 0
    print(f'JointState messages of {len(data)} B on {TOPIC}, reliable keep last 100, '
          f'{SECONDS:g} s per rate')
    print(f'{"target/s":>9} {"sent/s":>9} {"published":>10} {"recorded":>9} {"lost":>6}')
    with reserve_domain(first=215, last=232) as domain, \
            tempfile.TemporaryDirectory() as directory:
        env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        for rate in args.rates:
            published, achieved, recorded = record_at(rate, Path(directory), env)
            lost = published - recorded
            print(f'{rate:9d} {achieved:9.0f} {published:10d} {recorded:9d} {lost:6d}',
                  flush=True)
            if lost:
                break
            sustained = min(rate, achieved)
    print(f'recorder sustains without loss: {sustained:,.0f} messages/s '
          f'({sustained / DRIVER_RATE:.0f}x the driver rate)')
    print(f'BagWriter alone (bench_bag_write.write_bag): {storage:,.0f} messages/s')
    print(f'ratio recorder / BagWriter: {sustained / storage:.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
