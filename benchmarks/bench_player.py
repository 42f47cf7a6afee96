"""Player timing and CPU against the recorded intervals, before and after in one run (not a test).

Writes two synthetic 1 kHz joint_states bags (``--seconds`` and ``3 x --seconds`` long) with
the project's writer in a temporary directory, then plays them with ``pms_ident player``
(its own process) at rate 1, rate 10 and rate 1000 (its ceiling: every message is late, so
it publishes as fast as it can), interleaving the variants run for run:

- ``before``: ``pms_ident`` as it was when issue 18 was filed (``--before``, a git
  revision, default ``78a6def~1``: the mcap library's log-time-ordered reader, one message
  at a time through a ``queue.Queue`` between the read-ahead and the playback thread, a
  plain timed sleep to each deadline, ``Publisher.publish``), taken from git into a
  temporary directory and put first on the player's ``PYTHONPATH``; the rest (rclpy,
  pms_driver) is the installed one;
- ``first``: the first pass of issue 18 (``--first``, default ``78a6def``: batched
  hand-over, sleep then a short spin), the same way;
- ``after``: the player as installed.

The probe (this process, EventsExecutor spun in its C++ loop, raw subscription) takes each
message's DDS ``received_timestamp``. Printed per variant and rate, medians of ``--runs``
runs: p50/p99/max of |arrival interval - recorded interval / rate| [us], the player's CPU
and the probe's (user + system, from ``/proc`` and ``time.process_time`` every 10 ms,
interpolated to the first and last arrival) over the playback as cores [1], messages per
second, and the messages received of those in the bag. Then after / before and after /
first ratios. At the ceiling the rate is that of player, DDS and probe together on the
machine's cores (the player alone is not saturated: 0.86 cores at 52 k msg/s).

The reference of issue 18 (``ros2 bag play`` on this machine, not installed here): p99
125 us at rate 1, 96 us at rate 10; our player then 240 / 208 us at 1.85x / 2.6x its CPU,
ceiling ~19 k msg/s.

Figures of the last run (2-core VM shared with two other engineers' loads, load average
1.5-3.2, ``--runs 3``; the lead re-measures on a quiet machine)::

    rate      variant  p50   p99 [us]  CPU [cores]  msg/s
    1         before    64   1197      0.15          1000
              first     31   1341      0.13          1000
              after     89   1475      0.12          1000
    10        before    73    616      0.70         10002
              first     50    646      0.56         10003
              after     28    832      0.61         10001
    1000      before     1    724      0.93         31509
              first      1    374      0.93         45122
              after      2    132      0.86         52538

after / before: p99 1.23 / 1.35 / 0.18, CPU 0.80 / 0.88 / 0.93, msg/s at the ceiling 1.67.
A second run ten minutes later: after / before p99 1.49 / 0.53 / 0.72, CPU 0.72 / 0.95 /
0.74; after p50 30 / 27 us at rates 1 / 10 (before 55 / 76); ceiling 29.5 k msg/s (before
32.1 k, every variant held back by the machine, the player at 0.51 cores). The p99s at
rates 1 and 10 and the ceiling are those of the machine's load (a message held up by a
millisecond of preemption), not of the player.

Run: ``.venv/bin/python benchmarks/bench_player.py`` after ``make setup``.
"""

import argparse
import io
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

PLAYER = 'from pms_ident import player_node; raise SystemExit(player_node.main())'
RATES = (1.0, 10.0, 1000.0)
REPOSITORY = Path(__file__).resolve().parent.parent


def _env(domain, source=None):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE':
           'LOCALHOST', 'AMENT_PREFIX_PATH': os.environ.get('AMENT_PREFIX_PATH',
                                                            os.path.abspath('.venv'))}
    if source is not None:
        env['PYTHONPATH'] = os.pathsep.join(filter(None, (str(source),
                                                          env.get('PYTHONPATH'))))
    return env


def checkout(revision, directory):
    """Extract ``src/pms_ident`` of git ``revision`` under ``directory``; return its path."""
    archive = subprocess.run(['git', '-C', str(REPOSITORY), 'archive', revision,
                              'src/pms_ident/pms_ident'], capture_output=True)
    if archive.returncode:
        raise SystemExit(f'git archive {revision}: {archive.stderr.decode().strip()}')
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(directory, filter='data')
    return Path(directory) / 'src' / 'pms_ident'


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


def play(domain, bag, log_time_ns, source, rate):
    """Play ``bag`` once with ``pms_ident`` from ``source`` (None: the installed one).

    Returns
    -------
    tuple
        p50, p99, max of the interval error [us], player and probe CPU [cores], msg/s,
        messages received.
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future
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
    everything = Future()

    def arrived(_data, info):
        arrivals.append(info['received_timestamp'])
        if len(arrivals) == len(log_time_ns):
            everything.set_result(True)

    qos = playback_qos([make_qos_profile()])
    qos.depth = len(log_time_ns)  # the probe may fall behind; its queue keeps everything
    node.create_subscription(JointState, '/joint_states', MessageInfoCallback(arrived), qos,
                             raw=True)
    player = subprocess.Popen(
        [sys.executable, '-c', PLAYER,
         *ros_arguments(parameters={'bag': str(bag), 'rate': rate, 'wait_for_subscribers': 1},
                        log_level='warn')], env=_env(domain, source))
    samples = []  # (system time [ns], player CPU, probe CPU [s]), every 10 ms while it runs

    def poll():
        while player.poll() is None:
            try:
                samples.append((time.time_ns(), _cpu_seconds(player.pid),
                                time.process_time()))
            except (OSError, IndexError):
                return
            time.sleep(0.01)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        deadline = None
        while not everything.done():  # spun in the executor's C++ loop, not spin_once
            if player.poll() is not None:
                deadline = deadline or time.monotonic() + 2.0
                if time.monotonic() > deadline:
                    break
            executor.spin_until_future_complete(everything, timeout_sec=0.1)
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
    times, *cpu = (np.array(column, dtype=float) for column in zip(*samples))
    cores = [np.diff(np.interp([arrival[0], arrival[-1]], times, used))[0] / span
             for used in cpu]
    return (np.percentile(error, 50), np.percentile(error, 99), error.max(), *cores,
            (received - 1) / span, received)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=5.0,
                        help='bag length at rate 1 [s]; the others play a bag 3x as long')
    parser.add_argument('--domain', type=int, default=232)
    parser.add_argument('--rates', type=float, nargs='+', default=RATES,
                        help='playback rates [1]; the highest is the ceiling')
    parser.add_argument('--before', default='78a6def~1',
                        help='git revision of the before variant (issue 18 filed)')
    parser.add_argument('--first', default='78a6def',
                        help="git revision of the first pass; '' to leave it out")
    args = parser.parse_args()
    checkouts = tempfile.TemporaryDirectory(prefix='pms-bench-player-')
    sources = {'before': checkout(args.before, Path(checkouts.name) / 'before')}
    if args.first:
        sources['first'] = checkout(args.first, Path(checkouts.name) / 'first')
    sources['after'] = None
    directory = Path(tempfile.gettempdir())
    short = directory / f'pms-bench-player-{args.seconds:g}s'
    long = directory / f'pms-bench-player-{3 * args.seconds:g}s'
    bags = {short: build_bag(short, args.seconds), long: build_bag(long, 3 * args.seconds)}
    results = {}
    for rate in args.rates:
        bag = short if rate == 1.0 else long
        runs = {variant: [] for variant in sources}
        for _ in range(args.runs):
            for variant, source in sources.items():  # interleaved: all see the same load
                runs[variant].append(play(args.domain, bag, bags[bag], source, rate))
        for variant in sources:
            results[variant, rate] = [statistics.median(r[i] for r in runs[variant])
                                      for i in range(7)]
            p50, p99, worst, cores, probe, per_s, received = results[variant, rate]
            print(f'rate {rate:g} {variant:6}: |interval error| p50 {p50:.0f} us, p99 '
                  f'{p99:.0f} us, max {worst:.0f} us; CPU {cores:.2f} cores (probe {probe:.2f}); '
                  f'{per_s:.0f} msg/s; received {received:.0f} of {len(bags[bag])} '
                  f'(median of {args.runs} runs)')
    for variant in sources:
        if variant == 'after':
            continue
        for rate in args.rates:
            before, after = results[variant, rate], results['after', rate]
            print(f'rate {rate:g} after / {variant}: p99 {after[1] / before[1]:.2f}, CPU '
                  f'{after[3] / before[3]:.2f}, msg/s {after[5] / before[5]:.2f}')
    checkouts.cleanup()


if __name__ == '__main__':
    main()
