"""Player timing and CPU against the recorded intervals, before and after in one run (not a test).

Writes two synthetic 1 kHz joint_states bags (``--seconds`` and ``3 x --seconds`` long) with
the project's writer in a temporary directory, then plays them with ``pms_ident player``
(the installed node, its own process) at rate 1, rate 10 and rate 1000 (its ceiling: every
message is late, so it publishes as fast as it can), interleaving two variants run for run:

- ``before``: the per-message hand-over between the read-ahead and the playback thread and
  a plain timed sleep to each deadline, as the player had them (rebuilt here only, by
  ``read_ahead(batch=1)`` and the old ``MonotonicTimeline.wait``; the product has neither);
- ``after``: the player as installed (batched hand-over, sleep then a short spin).

The probe (this process, EventsExecutor, raw subscription) takes each message's DDS
``received_timestamp``. Printed per variant and rate, medians of ``--runs`` runs:
p50/p99/max of |arrival interval - recorded interval / rate| [us], the player's CPU (user +
system, from ``/proc`` every 10 ms, interpolated to the first and last arrival) over the
playback as cores [1], messages per second, and the
messages received of those in the bag. Then after / before ratios.

The reference of issue 18 (``ros2 bag play`` on this machine, not installed here): p99
125 us at rate 1, 96 us at rate 10; our player then 240 / 208 us at 1.85x / 2.6x its CPU,
ceiling ~19 k msg/s.

Run: ``.venv/bin/python benchmarks/bench_player.py`` after ``make setup``.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PLAYER = r"""
import functools, sys
from pms_ident import player_node, playback
if sys.argv[1] == 'before':
    player_node.read_ahead = functools.partial(playback.read_ahead, batch=1)
    playback.MonotonicTimeline.wait = (
        lambda self, condition, timeout_ns: condition.wait(
            None if timeout_ns is None else timeout_ns * 1e-9))
raise SystemExit(player_node.main(sys.argv))
"""

VARIANTS = ('before', 'after')
RATES = (1.0, 10.0, 1000.0)


def _env(domain):
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE':
            'LOCALHOST', 'AMENT_PREFIX_PATH': os.environ.get('AMENT_PREFIX_PATH',
                                                             os.path.abspath('.venv'))}


def _cpu_seconds(pid):
    """Return the user + system CPU time [s] of process ``pid`` so far."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def build_bag(path, seconds):
    """Write a 1 kHz joint_states bag of ``seconds`` unless it exists; return its log times."""
    from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
    states = synthetic_joint_states(samples=round(seconds * 1000))
    if not path.exists():
        write_joint_state_bag(path, states)
    return states.log_time_ns


def play(domain, bag, log_time_ns, variant, rate):
    """Play ``bag`` once; return (p50, p99, max [us], CPU [cores], msg/s, received)."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState
    from pms_driver.node_tools import MessageInfoCallback
    from pms_driver.processes import ros_arguments
    from pms_ident.player_node import playback_qos
    from pms_ident.bag.metadata import make_qos_profile

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('bench_player_probe', context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    arrivals = []
    qos = playback_qos([make_qos_profile()])
    qos.depth = len(log_time_ns)  # the probe may fall behind; its queue keeps everything
    node.create_subscription(
        JointState, '/joint_states',
        MessageInfoCallback(lambda _data, info: arrivals.append(info['received_timestamp'])),
        qos, raw=True)
    player = subprocess.Popen(
        [sys.executable, '-c', PLAYER, variant,
         *ros_arguments(parameters={'bag': str(bag), 'rate': rate, 'wait_for_subscribers': 1},
                        log_level='warn')], env=_env(domain))
    samples = []  # (system time [ns], player CPU [s]), every 10 ms while it runs

    def poll():
        while player.poll() is None:
            try:
                samples.append((time.time_ns(), _cpu_seconds(player.pid)))
            except (OSError, IndexError):
                return
            time.sleep(0.01)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        deadline = None
        while len(arrivals) < len(log_time_ns):
            if player.poll() is not None:
                deadline = deadline or time.monotonic() + 2.0
                if time.monotonic() > deadline:
                    break
            executor.spin_once(timeout_sec=0.05)
        player.wait(timeout=30)
        poller.join()
    finally:
        if player.poll() is None:
            player.kill()
            player.wait()
        node.destroy_node()
        rclpy.shutdown(context=context)
    received = len(arrivals)
    arrival = np.array(arrivals, dtype=np.int64)
    expected = np.diff(log_time_ns[:received]) / rate
    error = np.abs(np.diff(arrival) - expected) * 1e-3
    span = (arrival[-1] - arrival[0]) * 1e-9
    times, cpu = (np.array(column, dtype=float) for column in zip(*samples))
    used = np.interp([arrival[0], arrival[-1]], times, cpu)
    cores = (used[1] - used[0]) / span
    return (np.percentile(error, 50), np.percentile(error, 99), error.max(), cores,
            (received - 1) / span, received)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=5.0,
                        help='bag length at rate 1 [s]; the others play a bag 3x as long')
    parser.add_argument('--domain', type=int, default=232)
    args = parser.parse_args()
    directory = Path(tempfile.gettempdir())
    short = directory / f'pms-bench-player-{args.seconds:g}s'
    long = directory / f'pms-bench-player-{3 * args.seconds:g}s'
    bags = {short: build_bag(short, args.seconds), long: build_bag(long, 3 * args.seconds)}
    results = {}
    for rate in RATES:
        bag = short if rate == 1.0 else long
        runs = {variant: [] for variant in VARIANTS}
        for _ in range(args.runs):
            for variant in VARIANTS:  # interleaved: both see the same machine load
                runs[variant].append(play(args.domain, bag, bags[bag], variant, rate))
        for variant in VARIANTS:
            results[variant, rate] = [statistics.median(r[i] for r in runs[variant])
                                      for i in range(6)]
            p50, p99, worst, cores, per_s, received = results[variant, rate]
            print(f'rate {rate:g} {variant:6}: |interval error| p50 {p50:.0f} us, p99 '
                  f'{p99:.0f} us, max {worst:.0f} us; CPU {cores:.2f} cores; {per_s:.0f} msg/s; '
                  f'received {received:.0f} of {len(bags[bag])} (median of {args.runs} runs)')
    for rate in RATES:
        before, after = results['before', rate], results['after', rate]
        print(f'rate {rate:g} after / before: p99 {after[1] / before[1]:.2f}, CPU '
              f'{after[3] / before[3]:.2f}, msg/s {after[4] / before[4]:.2f}')


if __name__ == '__main__':
    main()
