"""Soak run, not a test: driver 1 kHz realtime + velocity PI + recorder for N minutes.

Starts the installed executables as processes on a private ROS domain (localhost only),
holds the velocity loop at a setpoint with the shipped gains, and prints every 30 s the
resident memory of each process, the driver's overruns and the sample gaps so far. At the
end it stops everything (SIGINT, then SIGKILL), reads the bag and prints:

- RSS growth of each process from the first report with samples flowing to the last [MB]
  (goal < 5 MB);
- sample gaps over 5 ms (count, largest) in what this listener received;
- the loop's excursion: the speed averaged over one tachometer ripple period, its largest
  distance above the setpoint after the start-up transient [%] (goal: within the PI
  specification, < 3 %), and whether it ever reversed;
- bag completeness: listener samples missing from the bag once it began (goal 0), and
  how many came before (the recorder discovers the driver after it started publishing).

Run: ``.venv/bin/python benchmarks/soak.py --minutes 15`` after ``make setup``.
"""

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SETPOINT = 100.0  # [rad/s]
REPORT_PERIOD = 30.0  # [s]


def rss_mb(pid):
    """Return the resident set size of process ``pid`` [MB]."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return math.nan


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=15.0)
    parser.add_argument('--rate', type=float, default=1000.0, help='driver rate [Hz]')
    args = parser.parse_args()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from ament_index_python.packages import get_package_share_directory
    from pms_driver import interface
    from pms_driver.processes import NodeProcess, reserve_domain, ros_arguments
    from pms_ident.bag.joint_states import read_joint_states
    from pms_sim.parameters import preset

    gains = Path(get_package_share_directory('pms_controllers')) / 'config' / \
        'velocity_controller.yaml'
    work = Path(tempfile.mkdtemp(prefix='pms-soak-'))
    bag = work / 'soak'
    with reserve_domain() as domain:
        env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        context = rclpy.context.Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node('soak_probe', context=context)
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        stamps, speeds, diagnostics = [], [], {}
        node.create_subscription(
            JointState, interface.JOINT_STATES,
            lambda msg: (stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec),
                         speeds.append(msg.velocity[0])), interface.SAMPLE_QOS)
        node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda msg: diagnostics.update({kv.key: kv.value for kv in msg.status[0].values}),
            10)
        processes = {
            'recorder': NodeProcess('pms_ident', 'recorder', ros_arguments(
                parameters={'output': str(bag),
                            'topics': ['joint_states', '/velocity_controller/state']}),
                env=env, log_path=work / 'recorder.log'),
            'velocity_controller': NodeProcess('pms_controllers', 'velocity_controller',
                                               ros_arguments(parameters={
                                                   'setpoint': SETPOINT,
                                                   'sample_period': 1.0 / args.rate},
                                                   parameter_files=[gains]),
                                               env=env, log_path=work / 'controller.log'),
            'driver': NodeProcess('pms_driver', 'driver', ros_arguments(
                parameters={'rate_hz': args.rate}), env=env, log_path=work / 'driver.log'),
        }
        memory = {name: [] for name in processes}
        print(f'soak {args.minutes:g} min at {args.rate:g} Hz, domain {domain}, logs in {work}',
              flush=True)
        try:
            start = time.monotonic()
            next_report = start
            end = start + args.minutes * 60.0
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                if time.monotonic() >= next_report:
                    next_report += REPORT_PERIOD
                    for name, process in processes.items():
                        if process.poll() is not None:
                            sys.exit(f'{name} exited with {process.poll()}: see {work}')
                        if stamps:  # start-up (imports) is over
                            memory[name].append(rss_mb(process.pid))
                    if not stamps:
                        continue
                    gaps = np.count_nonzero(np.diff(stamps) > 5_000_000) if stamps else 0
                    print(f'{time.monotonic() - start:6.0f} s: samples {len(stamps)}, gaps > 5 ms '
                          f'{gaps}, overruns {diagnostics.get("overruns", "?")}, RSS MB '
                          + ', '.join(f'{n} {m[-1]:.1f}' for n, m in memory.items()),
                          flush=True)
        finally:
            for name in ('driver', 'velocity_controller', 'recorder'):
                processes[name].stop(timeout=10.0)
            node.destroy_node()
            rclpy.shutdown(context=context)

    stamps = np.array(stamps)
    intervals = np.diff(stamps) * 1e-9
    print('\nRSS growth (first to last report) [MB]: ' + ', '.join(
        f'{name} {m[-1] - m[0]:+.2f}' for name, m in memory.items()))
    print(f'gaps over 5 ms: {np.count_nonzero(intervals > 0.005)}, largest '
          f'{intervals.max() * 1e3:.1f} ms; overruns {diagnostics.get("overruns", "?")}, '
          f'missed samples {diagnostics.get("missed_samples", "?")}')
    ripple = preset('virtual_pms').effects.tach_ripple_cycles
    noise = preset('virtual_pms').effects.tach_noise
    window = max(1, round(2.0 * math.pi / (ripple * SETPOINT) * args.rate))
    smooth = np.convolve(speeds, np.ones(window) / window, mode='valid')
    settled = smooth[round(2.0 * args.rate):]  # after 2 s of start-up
    print(f'loop: speed over one ripple period {settled.min():.2f} .. {settled.max():.2f} '
          f'rad/s, largest excursion above the setpoint '
          f'{100.0 * (settled.max() - SETPOINT) / SETPOINT:+.2f} %, reversed (below -3 x the '
          f'tachometer noise): {bool(np.any(settled < -3.0 * noise))}')
    recorded = read_joint_states(bag).stamp_ns
    # the realtime driver publishes before the recorder has discovered it (volatile QoS):
    # what the listener saw before the bag's first sample is start-up, not a loss
    before = np.count_nonzero(stamps < recorded[0])
    missing = np.setdiff1d(stamps[stamps >= recorded[0]], recorded)
    where = (f' (from {(missing[0] - stamps[0]) * 1e-9:.3f} s to '
             f'{(missing[-1] - stamps[0]) * 1e-9:.3f} s after the first sample)'
             if len(missing) else '')
    print(f'bag: {len(recorded)} samples, {len(stamps)} seen by the listener, '
          f'{before} before the bag began ({(recorded[0] - stamps[0]) * 1e-9:.3f} s: '
          f'discovery), {len(missing)} of the rest missing from the bag (goal 0){where}')


if __name__ == '__main__':
    main()
