"""Driver speed, measured against the bare rclpy floor in the same run (not a test).

Prints, each as the median of ``--runs`` runs:
- the floor: round trips per second of a bare rclpy ping-pong between two processes
  (SingleThreadedExecutor and EventsExecutor);
- lockstep steps per second of the driver (1 kHz, ideal preset) answered by one process,
  its real-time factor, and its ratio to the floor;
- the same for the lab's closed loop: the driver and the velocity controller, with the
  recorder too, and with an experiment driving the controller's setpoint as well (the
  driver's own ``rate_hz_achieved`` from /diagnostics, median over the run, so the probe
  adds no joint_states reader); then the driver and the controller (and the recorder)
  composed in one process, ``ros2 run pms_ident rig``;
- realtime tick jitter at 500 Hz and 1 kHz from the joint_states stamps (p50/p99/max of
  |interval - period|) and the driver's overrun count;
- the same at 1 kHz while another process floods voltage_command at up to 50 k/s, and the
  ratio of overruns with the flood to without (the goal: within 2x);
- realtime 1 kHz sample -> command latency of the velocity controller (p50/p99/max), its
  ratio to a paced ping-pong's p99 in the same run, and the fraction of late commands.

Latency is measured at one probe process, on one clock: the probe subscribes to
joint_states, voltage_command and the controller's ``~/state``, and takes each message's
DDS ``received_timestamp`` (system clock, the clock the realtime driver stamps samples
with). A command is paired with the ``~/state`` message the controller publishes right
after it (both reliable, from one callback), whose ``stamp`` names the sample answered; the
latency is the command's arrival minus that stamp. It is late when it arrives after the
driver's next tick (the next joint_states stamp). The paced ping-pong has the same shape: a
pacer process publishes ``ping`` (its system time in ``data``) at 1 kHz on absolute
deadlines, the echo process answers on ``pong``, and the probe takes pong's arrival minus
that time.

Run: ``.venv/bin/python benchmarks/bench_driver.py`` after ``make setup``; ``--only
flood`` for the flood lines alone, ``--realtime-priority 0`` to run the realtime driver at
normal priority (its default asks for SCHED_FIFO 50).
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ECHO = r"""
import sys, rclpy
from rclpy.node import Node
from std_msgs.msg import Float64
from pms_driver import interface
rclpy.init()
node = Node('echo')
pub = node.create_publisher(Float64, 'pong', interface.COMMAND_QOS)
node.create_subscription(Float64, 'ping', pub.publish, interface.COMMAND_QOS)
print('ready', flush=True)
if sys.argv[1] == 'events':
    from rclpy.experimental import EventsExecutor
    executor = EventsExecutor()
else:
    executor = rclpy.executors.SingleThreadedExecutor()
executor.add_node(node)
try:
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
"""


FLOOD = r"""
import sys, time, rclpy
from std_msgs.msg import Float64
from pms_driver import interface
rclpy.init()
node = rclpy.create_node('flood')
pub = node.create_publisher(Float64, interface.VOLTAGE_COMMAND, interface.COMMAND_QOS)
rate, seconds, publish = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == 'flood'
msg, sent, start = Float64(data=0.0), 0, time.perf_counter()
print('ready', flush=True)
try:
    while (elapsed := time.perf_counter() - start) < seconds:
        if sent < rate * elapsed:
            if publish:  # a hog spins the same loop without publishing
                pub.publish(msg)
            sent += 1
    print(f'{sent / elapsed:.0f}', flush=True)
except KeyboardInterrupt:
    pass
"""


PACER = r"""
import sys, time, rclpy
from std_msgs.msg import Float64
from pms_driver import interface
rclpy.init()
node = rclpy.create_node('pacer')
pub = node.create_publisher(Float64, 'ping', interface.COMMAND_QOS)
period, count = round(1e9 / float(sys.argv[1])), int(sys.argv[2])
while pub.get_subscription_count() < 2:
    time.sleep(0.01)
print('ready', flush=True)
deadline = time.monotonic_ns()
try:
    for _ in range(count):
        deadline += period
        remaining = deadline - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        pub.publish(Float64(data=time.time_ns() * 1e-9))
    time.sleep(0.5)
except KeyboardInterrupt:
    pass
"""


def _env(domain):
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE':
            'LOCALHOST', 'AMENT_PREFIX_PATH': os.environ.get('AMENT_PREFIX_PATH',
                                                             os.path.abspath('.venv'))}


def _stop(process):
    process.send_signal(2)
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _probe(domain, executor_kind):
    import rclpy
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node('bench_probe', context=context)
    if executor_kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=context)
    else:
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return rclpy, context, node, executor


def ping_pong(domain, executor_kind, count):
    """Round trips per second between this process and an echo process."""
    from std_msgs.msg import Float64
    from pms_driver import interface
    echo = subprocess.Popen([sys.executable, '-c', ECHO, executor_kind], env=_env(domain),
                            stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == 'ready'
        rclpy, context, node, executor = _probe(domain, executor_kind)
        pub = node.create_publisher(Float64, 'ping', interface.COMMAND_QOS)
        received = [0]

        def on_pong(_msg):
            received[0] += 1
            if received[0] < count:
                pub.publish(Float64(data=1.0))

        node.create_subscription(Float64, 'pong', on_pong, interface.COMMAND_QOS)
        while pub.get_subscription_count() < 1 or node.count_publishers('pong') < 1:
            executor.spin_once(timeout_sec=0.01)
        start = time.perf_counter()
        pub.publish(Float64(data=1.0))
        while received[0] < count:
            executor.spin_once(timeout_sec=1.0)
        rate = count / (time.perf_counter() - start)
        node.destroy_node()
        rclpy.shutdown(context=context)
        return rate
    finally:
        _stop(echo)


#: Parameters of every realtime driver the benchmark starts (``--realtime-priority``).
REALTIME_OVERRIDES = {}


#: The answering nodes at normal priority, as the lab runs them in lockstep
#: (:meth:`pms_ident.lab.options.LabOptions.loop_parameters`).
LOCKSTEP_PRIORITY = {'realtime_priority': 0}
#: The lockstep closed loop's driver (its joint_states readers to be added) and controller.
LOCKSTEP_DRIVER = {'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': 1000.0}
LOCKSTEP_CONTROLLER = {'sample_period': 0.001, 'setpoint': 20.0, **LOCKSTEP_PRIORITY}


def _driver(domain, params):
    from pms_driver.processes import executable_path, ros_arguments
    return subprocess.Popen([str(executable_path('pms_driver', 'driver')),
                             *ros_arguments(parameters=params)], env=_env(domain),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def lockstep_rate(domain, count):
    """Lockstep steps per second at 1 kHz with this process answering every sample."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from pms_driver import interface
    driver = _driver(domain, LOCKSTEP_DRIVER)
    try:
        rclpy, context, node, executor = _probe(domain, 'events')
        pub = node.create_publisher(Float64, interface.VOLTAGE_COMMAND, interface.COMMAND_QOS)
        stamps = []

        def on_sample(_msg):
            stamps.append(time.perf_counter())
            pub.publish(Float64(data=1.0))

        node.create_subscription(JointState, interface.JOINT_STATES, on_sample,
                                 interface.SAMPLE_QOS)
        while len(stamps) < count:
            executor.spin_once(timeout_sec=1.0)
        rate = (count - 101) / (stamps[-1] - stamps[100])
        node.destroy_node()
        rclpy.shutdown(context=context)
        return rate
    finally:
        _stop(driver)


#: The lab's setpoint sinusoid on the velocity controller (Q13), long enough for a run.
SETPOINT_SINE = {'target': 'velocity_setpoint', 'stamped_target': True, 'target_readers': 2,
                 'sequence': ['sine'],
                 'initial_rest': 0.0, 'final_rest': 0.0, 'sine.amplitude': 10.0,
                 'sine.offset': 20.0, 'sine.start_frequency': 10.0, 'sine.stop_frequency': 10.0,
                 'sine.per_decade': 1, 'sine.settle_cycles': 0, 'sine.measured_cycles': 500,
                 'sine.min_settle_time': 0.0, 'sine.min_measured_time': 0.0, 'sine.rest': 0.0}


def lockstep_system_rate(domain, seconds, *, recorder, experiment=False):
    """Lockstep steps per second of driver + velocity controller (+ recorder, + experiment).

    At 1 kHz; the experiment drives the controller's setpoint (:data:`SETPOINT_SINE`), as in
    the lab's closed-loop sinusoids: stamped, so the controller answers each sample once the
    experiment's answer to the one before it has arrived.
    """
    from pms_driver.processes import executable_path, ros_arguments
    driver = _driver(domain, {**LOCKSTEP_DRIVER,
                              'lockstep_subscribers': 1 + recorder + experiment})
    nodes = [subprocess.Popen(
        [str(executable_path('pms_controllers', 'velocity_controller')),
         *ros_arguments(parameters=LOCKSTEP_CONTROLLER)],
        env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    if experiment:
        nodes.append(subprocess.Popen(
            [str(executable_path('pms_ident', 'experiment')),
             *ros_arguments(parameters={**SETPOINT_SINE, **LOCKSTEP_PRIORITY})],
            env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    with tempfile.TemporaryDirectory() as directory:
        if recorder:
            # with the experiment, what the lab records (its setpoints too)
            topics = {'topics': ['joint_states', 'voltage_command', 'experiment/segments',
                                 'velocity_setpoint_stamped']} if experiment else {}
            nodes.append(subprocess.Popen(
                [str(executable_path('pms_ident', 'recorder')),
                 *ros_arguments(parameters={'output': f'{directory}/bag', **topics})],
                env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        try:
            return _achieved_rate(domain, seconds)
        finally:
            for process in nodes:
                _stop(process)
            _stop(driver)


def realtime_jitter(domain, rate_hz, seconds, *, flood=0.0, load='flood'):
    """|stamp interval - period| percentiles [us] of the realtime driver at rate_hz.

    With ``flood`` > 0 another process publishes voltage_command at up to that rate [1/s]
    for the whole measurement (``load='flood'``), or spins the same loop on a core without
    publishing (``load='hog'``: the flood's CPU cost alone, for a fair comparison on a
    2-core machine). Returns p50, p99, max, overruns (and the flood's rate).
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from pms_driver import interface
    driver = _driver(domain, {'time_mode': 'realtime', 'rate_hz': float(rate_hz),
                              'single_commander': False, **REALTIME_OVERRIDES})
    flooder = None
    if flood:
        flooder = subprocess.Popen([sys.executable, '-c', FLOOD, str(flood), str(seconds + 3),
                                    load], env=_env(domain), stdout=subprocess.PIPE, text=True)
        assert flooder.stdout.readline().strip() == 'ready'
    try:
        rclpy, context, node, executor = _probe(domain, 'events')
        stamps, overruns = [], ['0']

        def on_sample(msg):
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

        def on_diagnostics(msg):
            values = {kv.key: kv.value for kv in msg.status[0].values}
            overruns[0] = values.get('overruns', '?')

        node.create_subscription(JointState, interface.JOINT_STATES, on_sample,
                                 interface.SAMPLE_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        needed = int(seconds * rate_hz)
        while len(stamps) < needed:
            executor.spin_once(timeout_sec=1.0)
        deviation = np.abs(np.diff(stamps[rate_hz // 10:]) - 1.0 / rate_hz) * 1e6
        node.destroy_node()
        rclpy.shutdown(context=context)
        flood_rate = flooder.stdout.readline().strip() if flooder else ''
        return np.percentile(deviation, 50), np.percentile(deviation, 99), deviation.max(), \
            overruns[0], flood_rate
    finally:
        _stop(driver)
        if flooder is not None:
            _stop(flooder)


def _percentiles(latency):
    """Return p50, p99, max of latencies [ns] in us."""
    return (np.percentile(latency, 50) * 1e-3, np.percentile(latency, 99) * 1e-3,
            latency.max() * 1e-3)


def paced_ping_pong_latency(domain, rate_hz, seconds):
    """Ping -> pong latency p50, p99, max [us] of a paced (``rate_hz``) ping-pong."""
    from std_msgs.msg import Float64
    from pms_driver import interface
    from pms_driver.node_tools import MessageInfoCallback
    echo = subprocess.Popen([sys.executable, '-c', ECHO, 'events'], env=_env(domain),
                            stdout=subprocess.PIPE, text=True)
    count = int(seconds * rate_hz)
    pacer = subprocess.Popen([sys.executable, '-c', PACER, str(rate_hz), str(count)],
                             env=_env(domain), stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout.readline().strip() == 'ready'
        rclpy, context, node, executor = _probe(domain, 'events')
        node.create_subscription(Float64, 'ping', lambda _msg: None, interface.COMMAND_QOS)
        arrivals = []

        def on_pong(msg, info):
            arrivals.append(info['received_timestamp'] - round(msg.data * 1e9))

        node.create_subscription(Float64, 'pong', MessageInfoCallback(on_pong),
                                 interface.COMMAND_QOS)
        while pacer.poll() is None and len(arrivals) < count:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_node()
        rclpy.shutdown(context=context)
        return _percentiles(np.array(arrivals[rate_hz // 10:], dtype=float))
    finally:
        _stop(pacer)
        _stop(echo)


def controller_latency(domain, rate_hz, seconds):
    """Sample -> command latency of the realtime velocity controller (see the module text).

    Returns p50, p99, max [us] and the late fraction [1].
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray
    from pms_driver import interface
    from pms_driver.node_tools import MessageInfoCallback
    from pms_driver.processes import executable_path, ros_arguments
    driver = _driver(domain, {'time_mode': 'realtime', 'rate_hz': float(rate_hz)})
    controller = subprocess.Popen(
        [str(executable_path('pms_controllers', 'velocity_controller')),
         *ros_arguments(parameters={'sample_period': 1.0 / rate_hz, 'setpoint': 20.0})],
        env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rclpy, context, node, executor = _probe(domain, 'events')
        ticks, commands, answered = [], [], []
        node.create_subscription(
            JointState, interface.JOINT_STATES,
            lambda msg: ticks.append(msg.header.stamp.sec * 1_000_000_000
                                     + msg.header.stamp.nanosec), interface.SAMPLE_QOS)
        node.create_subscription(
            Float64, interface.VOLTAGE_COMMAND,
            MessageInfoCallback(lambda _msg, info: commands.append(info['received_timestamp'])),
            interface.COMMAND_QOS)
        node.create_subscription(
            Float64MultiArray, '/velocity_controller/state',
            MessageInfoCallback(lambda msg, info: answered.append(
                (info['received_timestamp'], round(msg.data[0] * 1e9)))),
            interface.SAMPLE_QOS)
        needed = int(seconds * rate_hz)
        while len(answered) < needed:
            executor.spin_once(timeout_sec=1.0)
        node.destroy_node()
        rclpy.shutdown(context=context)
    finally:
        _stop(controller)
        _stop(driver)
    commands, ticks = np.array(commands), np.array(ticks)
    state_arrival, stamp = (np.array(column) for column in zip(*answered))
    # the command answering a sample is the last one to arrive before its ~/state message
    command = commands[np.searchsorted(commands, state_arrival, side='right') - 1]
    # the stamp is the wall time in s as a double (0.2 us resolution today): to the tick
    index = np.clip(np.searchsorted(ticks, stamp - 1000), 0, len(ticks) - 1)
    tick = ticks[index]
    following = ticks[np.minimum(index + 1, len(ticks) - 1)]
    next_tick = np.where(following > tick, following, tick + round(1e9 / rate_hz))
    keep = slice(rate_hz // 10, None)
    latency = (command - tick)[keep].astype(float)
    late = float(np.mean((command > next_tick)[keep]))
    return (*_percentiles(latency), late)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=3)
    parser.add_argument('--domain', type=int, default=230)
    parser.add_argument('--latency-seconds', type=float, default=10.0,
                        help='length of each latency run [s]')
    parser.add_argument('--lockstep-seconds', type=int, default=6,
                        help='diagnostics (1 per second) taken per closed-loop lockstep run')
    parser.add_argument('--only', choices=('latency', 'lockstep', 'flood'),
                        help='run only this part (lockstep: the floor and the lockstep lines)')
    parser.add_argument('--realtime-priority', type=int,
                        help="the realtime driver's realtime_priority (default: its default)")
    args = parser.parse_args()
    if args.realtime_priority is not None:
        REALTIME_OVERRIDES['realtime_priority'] = args.realtime_priority
    if args.only == 'latency':
        latency_report(args)
        return
    if args.only == 'flood':
        flood_report(args)
        return
    floors = {kind: statistics.median(ping_pong(args.domain, kind, 5000)
                                      for _ in range(args.runs))
              for kind in ('single', 'events')}
    lockstep = statistics.median(lockstep_rate(args.domain, 5000) for _ in range(args.runs))
    if args.only == 'lockstep':
        print(f'floor: EventsExecutor ping-pong {floors["events"]:.0f} round trips/s')
        print(f'lockstep 1 kHz driver + probe: {lockstep:.0f} steps/s; ratio to the floor '
              f'{lockstep / floors["events"]:.2f}')
        lockstep_report(args, floors['events'])
        return
    print(f'floor: bare ping-pong {floors["single"]:.0f} round trips/s (SingleThreaded), '
          f'{floors["events"]:.0f} /s (EventsExecutor); '
          f'events/single = {floors["events"] / floors["single"]:.2f}')
    print(f'lockstep 1 kHz: {lockstep:.0f} steps/s = real-time factor {lockstep / 1000:.2f}; '
          f'ratio to the EventsExecutor floor {lockstep / floors["events"]:.2f}')
    lockstep_report(args, floors['events'])
    for rate in (500, 1000):
        runs = [realtime_jitter(args.domain, rate, 5.0) for _ in range(args.runs)]
        p50, p99, worst = (statistics.median(r[i] for r in runs) for i in range(3))
        print(f'realtime {rate} Hz: |interval - period| p50 {p50:.0f} us, p99 {p99:.0f} us, '
              f'max {worst:.0f} us (median of {args.runs} runs); overruns per run: '
              f'{", ".join(r[3] for r in runs)}')
    flood_report(args)
    latency_report(args)


def flood_report(args):
    """Print the realtime 1 kHz jitter and overruns quiet, beside a CPU hog and flooded."""
    quiet = [realtime_jitter(args.domain, 1000, 5.0) for _ in range(args.runs)]
    hogged = [realtime_jitter(args.domain, 1000, 5.0, flood=50_000.0, load='hog')
              for _ in range(args.runs)]
    flooded = [realtime_jitter(args.domain, 1000, 5.0, flood=50_000.0)
               for _ in range(args.runs)]
    for name, runs in (('without flood', quiet), ('beside a CPU hog', hogged),
                       ('with flood', flooded)):
        p99, worst = (statistics.median(r[i] for r in runs) for i in (1, 2))
        rates = f' (flood achieved {", ".join(r[4] for r in runs)} /s)' if runs[0][4] else ''
        print(f'realtime 1 kHz {name}: p99 {p99:.0f} us, max {worst:.0f} us, overruns '
              f'{", ".join(r[3] for r in runs)}{rates}')

    def overruns(runs):
        return max(1.0, statistics.median(int(r[3]) for r in runs))

    print(f'overruns with / without flood (medians): {overruns(flooded) / overruns(quiet):.2f}'
          f' (goal <= 2); with flood / beside the same CPU hog: '
          f'{overruns(flooded) / overruns(hogged):.2f}')


def composed_rate(domain, seconds, *, recorder):
    """Lockstep steps per second of driver + velocity controller (+ recorder) as one ``rig``.

    The same nodes and parameters as :func:`lockstep_system_rate`, composed in one process
    (``ros2 run pms_ident rig``).
    """
    import yaml
    from pms_driver.processes import executable_path, ros_arguments
    with tempfile.TemporaryDirectory() as directory:
        nodes = {'pms_driver': {**LOCKSTEP_DRIVER, 'lockstep_subscribers': 1 + recorder},
                 'velocity_controller': LOCKSTEP_CONTROLLER}
        if recorder:
            nodes['recorder'] = {'output': f'{directory}/bag'}
        params = Path(directory, 'rig.yaml')
        params.write_text(yaml.safe_dump({name: {'ros__parameters': values}
                                          for name, values in nodes.items()}))
        names = ['driver', 'velocity_controller'] + ['recorder'] * recorder
        rig = subprocess.Popen(
            [str(executable_path('pms_ident', 'rig')), *names,
             *ros_arguments(parameter_files=[params])],
            env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            return _achieved_rate(domain, seconds)
        finally:
            _stop(rig)


def _achieved_rate(domain, seconds):
    """Return the median of the driver's rate_hz_achieved over ``seconds`` diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray
    rclpy, context, node, executor = _probe(domain, 'events')
    rates = []

    def on_diagnostics(msg):
        values = {kv.key: kv.value for kv in msg.status[0].values}
        if int(values.get('samples', '0')) > 1000:  # started, and 1 s in
            rates.append(float(values['rate_hz_achieved']))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    while len(rates) < seconds:
        executor.spin_once(timeout_sec=1.0)
    node.destroy_node()
    rclpy.shutdown(context=context)
    return statistics.median(rates[1:])


def lockstep_report(args, floor):
    """Print lockstep RTF of driver + controller (+ recorder, + experiment), ratio to ``floor``.

    Then the same nodes composed in one process (``rig``).
    """
    for recorder, experiment in ((False, False), (True, False), (True, True)):
        rate = statistics.median(lockstep_system_rate(args.domain, args.lockstep_seconds,
                                                      recorder=recorder, experiment=experiment)
                                 for _ in range(args.runs))
        parts = ' + recorder' * recorder + ' + experiment (setpoint sine)' * experiment
        print(f'lockstep 1 kHz driver + velocity controller{parts}: {rate:.0f} steps/s = '
              f'real-time factor {rate / 1000:.2f}; ratio to the EventsExecutor floor '
              f'{rate / floor:.2f} (median of {args.runs} runs)')
    for recorder in (False, True):
        rate = statistics.median(composed_rate(args.domain, args.lockstep_seconds,
                                               recorder=recorder) for _ in range(args.runs))
        parts = ' + recorder' * recorder
        print(f'lockstep 1 kHz driver + velocity controller{parts} composed in one process '
              f'(rig): {rate:.0f} steps/s = real-time factor {rate / 1000:.2f}; ratio to the '
              f'EventsExecutor floor {rate / floor:.2f} (median of {args.runs} runs)')


def latency_report(args):
    """Print the realtime 1 kHz sample -> command latency against the paced ping-pong."""
    pongs, answers = [], []
    for _ in range(args.runs):  # interleaved, so that both see the same machine load
        pongs.append(paced_ping_pong_latency(args.domain, 1000, args.latency_seconds))
        answers.append(controller_latency(args.domain, 1000, args.latency_seconds))
    pong = [statistics.median(r[i] for r in pongs) for i in range(3)]
    answer = [statistics.median(r[i] for r in answers) for i in range(4)]
    print(f'paced ping-pong 1 kHz: latency p50 {pong[0]:.0f} us, p99 {pong[1]:.0f} us, '
          f'max {pong[2]:.0f} us (median of {args.runs} runs)')
    print(f'realtime 1 kHz sample -> command (velocity controller): p50 {answer[0]:.0f} us, '
          f'p99 {answer[1]:.0f} us, max {answer[2]:.0f} us; p99 / ping-pong p99 '
          f'{answer[1] / pong[1]:.2f} (goal <= 1.5); late commands {answer[3] * 100:.3f} % '
          f'(goal < 0.1 %; per run: {", ".join(f"{r[3] * 100:.3f}" for r in answers)} %)')


if __name__ == '__main__':
    main()
