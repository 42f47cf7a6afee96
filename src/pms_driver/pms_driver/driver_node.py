"""``ros2 run pms_driver driver``: the PMS motor driver node (SPEC §3).

Publishes one ``joint_states`` message per sample (position rad, velocity rad/s, effort =
the DAC voltage V held over the interval that ended at the sample), ``/diagnostics`` at
1 Hz and, in lockstep, ``/clock`` (while someone subscribes it); takes ``voltage_command``
[V]. Services ``~/enable`` (std_srvs/SetBool) and ``~/reset`` (std_srvs/Trigger).

Time modes
----------
``realtime``: a dedicated thread ticks at ``rate_hz`` on absolute deadlines (no drift); a
tick that starts a whole period late is an overrun and is counted, the schedule skips
ahead. Only that thread touches the device, and it reads the commands itself
(:class:`~pms_driver.command_reader.CommandReader`: keep last 1, its own wait set, no
executor callback): it applies the first command of each period as soon as it arrives (a
hardware DAC changes then; the sim backend holds it over the whole interval that ends at
the next tick) and the newest one at the next tick. So a flood of commands from any node
on the domain costs the tick at most two takes per period; it is counted from the
writers' sequence numbers (``command_rate_hz``, ``commands_superseded``) and reported as
WARN above four commands per sample. The interpreter's thread switch interval is cut to
0.2 ms so that the executor thread (services, parameters, diagnostics) cannot hold the
timing thread off for the default 5 ms, and the timing thread asks for SCHED_FIFO at
``realtime_priority`` (as ros2_control's loop does) so that no other thread on the machine
(a flooding node's, the DDS receive threads) delays a tick, and the process's other threads
(the DDS receive threads a command comes in on) one below it; where the system does not
permit it (no CAP_SYS_NICE, rtprio limit 0) it runs at normal priority and says so. The
watchdog is checked at every tick. A sample the device misses (``SampleMissed``) is
counted and not published, and the command stays; any other device error is a fault:
0 V, the command forgotten until a new one, reconnection left to the backend.
``lockstep`` (sim only): publish sample k and /clock, wait for the command answering it
(or ``lockstep_timeout`` of wall time), integrate one period, repeat; runs as fast as the
answering node. Sample 0 goes out once ``voltage_command`` has a publisher and
``joint_states`` has ``lockstep_subscribers`` subscribers; sample 1 only once every
joint_states reader has acknowledged sample 0, so every node sees every sample. (Discovery
is asymmetric: a reader this writer has matched may not have matched the writer yet; it
gets the writer's history once it has, but a fast lockstep run would push early samples
out of the writer's history first. An acknowledgement proves the match.) Stamps are sample
time from 0 s; nodes with ``use_sim_time`` follow /clock. Until sample 0 goes out the driver
logs every 3 s what it waits for (with the counts it sees), and it warns (at most every
3 s) while samples go unanswered for ``lockstep_timeout``, so a lockstep driver without its
controller says why it publishes nothing, or only every ``lockstep_timeout``.

Diagnostics
-----------
The DiagnosticStatus ``name`` is the node's fully qualified name and the task
(``/rig2/pms_driver: motor``, :func:`pms_driver.interface.diagnostic_name`), its
``hardware_id`` the backend's device (``sim seed 0``, ``serial /dev/ttyACM0``,
``comedi /dev/comedi0``), so rigs that share a domain tell their faults apart.

One commander
-------------
With ``single_commander`` (the default) the driver tells the writers of voltage_command
apart by their DDS sequence numbers (:class:`~pms_driver.safety.CommanderMonitor`). When a
second one commands within ``commander_window`` of another (an experiment and a
controller, or a second student's controller on the same domain), it holds 0 V, reports
ERROR in /diagnostics naming the nodes that publish voltage_command, and takes commands
again once only one has been commanding for ``commander_window``, or after ``~/enable``.
In lockstep only the writer that commanded first steps the simulation meanwhile.
"""

from __future__ import annotations

import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from pms_driver import interface
from pms_driver.backend import Backend, Sample
from pms_driver.command_reader import CommandReader
from pms_driver.comedi_backend import ComediBackend
from pms_driver.errors import BackendError, DriverError, SampleMissed
from pms_driver.node_tools import (MessageInfoCallback, Param, ParameterBinding, StartupError,
                                   run_node)
from pms_driver.safety import CommandGate, CommanderMonitor, SafetyLimits
from pms_driver.scheduling import raise_priority
from pms_driver.serial_backend import SerialBackend
from pms_driver.sim_backend import SimBackend
from pms_sim.errors import ParameterError
from pms_sim.parameters import DESCRIPTIONS, PRESETS, preset

__all__ = ['DriverNode', 'main']

BACKENDS = {'sim': SimBackend, 'serial': SerialBackend, 'comedi': ComediBackend}

#: Wall time after which a missing acknowledgement of sample 0 is warned about [s].
_ACK_WARNING = 5.0
#: Wall time a stopping driver waits for every joint_states reader to acknowledge [s]:
#: a reader repairs the samples it missed from the writer's history at the writer's next
#: heartbeat (every 50 ms with node_tools' profile, 3 s in a Fast DDS default profile).
_DRAIN_TIMEOUT = 3.5
#: Wall time between the lockstep driver's reports of what it waits for [s].
_WAIT_REPORT = 3.0
#: Commands per sample above which /diagnostics reports a flood (WARN) [1].
_FLOOD_RATIO = 4.0
#: Thread switch interval of a realtime driver [s] (CPython's default is 5 ms).
_SWITCH_INTERVAL = 2e-4

DRIVER_PARAMS = (
    Param('backend', 'sim', 'motor backend: sim (virtual PMS), serial (bridge), comedi (DAQ)',
          choices=tuple(BACKENDS), read_only=True),
    Param('time_mode', 'realtime', 'realtime: wall-clock tick; lockstep: simulation only, '
          'each sample waits for its command', choices=('realtime', 'lockstep'),
          read_only=True),
    Param('rate_hz', 1000.0, 'sample rate [Hz]', limits=(1.0, 5000.0)),
    Param('max_voltage', 2.5, 'command saturation, +- [V]', limits=(0.0, 2.5)),
    Param('command_timeout', 0.1, 'watchdog: no command for this long drives 0 V [s]',
          limits=(0.001, 10.0)),
    Param('lockstep_timeout', 0.5, 'lockstep: wall time to wait for a command before '
          'stepping without one [s]', limits=(0.001, 60.0)),
    Param('lockstep_subscribers', 1, 'lockstep: joint_states subscribers to wait for '
          'before sample 0 [1]', limits=(0, 100), read_only=True),
    Param('preset', 'virtual_pms', 'sim: simulator preset (ideal = Table 1 exactly)',
          choices=tuple(sorted(PRESETS)), read_only=True),
    Param('seed', 0, 'sim: tachometer noise seed [1]', limits=(0, 2**31 - 1), read_only=True),
    Param('single_commander', True, 'hold 0 V while more than one node publishes '
          'voltage_command within commander_window'),
    Param('commander_window', 0.5, 'a writer that commanded within this time still counts '
          'as commanding [s]', limits=(0.01, 60.0)),
    Param('realtime_priority', 50, 'realtime: SCHED_FIFO priority of the timing thread where '
          "the system permits it (the process's other threads: one below), else normal "
          'scheduling; 0 = always normal [1]', limits=(0, 99), read_only=True),
    Param('inject_sample_gap', 0, 'fault injection: setting it to N at run time leaves the '
          'next N samples unpublished (the motor runs on with the held command and the '
          'watchdog), a gap of N periods in joint_states [samples]', limits=(0, 100_000)),
)


#: Hardware backends: read-only parameters mapped onto the constructors' keyword arguments.
#: 0 (or -1 for a subdevice/range) means "use the bridge's / card's own value".
HARDWARE_PARAMS = {
    'serial': (
        Param('serial.port', '/dev/ttyACM0', 'serial: bridge device (or the emulator link)',
              read_only=True),
        Param('serial.baudrate', 1_000_000, 'serial: baud rate [bit/s]', limits=(9600, 12_000_000),
              read_only=True),
        Param('serial.counts_per_rev', 0, 'serial: encoder counts per revolution [1] '
              '(0: the bridge default)', limits=(0, 1_000_000), read_only=True),
        Param('serial.tach_counts_per_rad_s', 0.0, 'serial: tachometer ADC counts per rad/s '
              '[1/(rad/s)] (0: the bridge default)', limits=(0.0, 1e6), read_only=True),
        Param('serial.tach_offset', 0.0, 'serial: tachometer ADC counts at standstill [1]',
              read_only=True),
        Param('serial.dac_volts_per_code', 0.0, 'serial: DAC scale [V per code] '
              '(0: the bridge default)', limits=(0.0, 1.0), read_only=True),
        Param('serial.dac_offset', 0.0, 'serial: DAC output at code 0 [V]', read_only=True),
    ),
    'comedi': (
        Param('comedi.device', '/dev/comedi0', 'comedi: device file', read_only=True),
        Param('comedi.ao_subdevice', -1, 'comedi: analog-out subdevice [1] (-1: find)',
              limits=(-1, 64), read_only=True),
        Param('comedi.ao_channel', 0, 'comedi: analog-out channel of the command [1]',
              limits=(0, 64), read_only=True),
        Param('comedi.ai_subdevice', -1, 'comedi: analog-in subdevice [1] (-1: find)',
              limits=(-1, 64), read_only=True),
        Param('comedi.tach_channel', 0, 'comedi: analog-in channel of the tachometer [1]',
              limits=(0, 64), read_only=True),
        Param('comedi.position_source', 'encoder', 'comedi: angle from the encoder counter '
              'or the output potentiometer', choices=('encoder', 'potentiometer'),
              read_only=True),
        Param('comedi.counter_subdevice', -1, 'comedi: counter subdevice of the encoder [1] '
              '(-1: find)', limits=(-1, 64), read_only=True),
        Param('comedi.counter_channel', 0, 'comedi: counter channel [1]', limits=(0, 64),
              read_only=True),
        Param('comedi.pot_channel', 1, 'comedi: analog-in channel of the potentiometer [1]',
              limits=(0, 64), read_only=True),
        Param('comedi.counts_per_rev', 2048, 'comedi: encoder counts per revolution [1]',
              limits=(1, 1_000_000), read_only=True),
        Param('comedi.tach_volts_per_rad_s', 0.02, 'comedi: tachometer scale [V per rad/s]',
              limits=(1e-6, 10.0), read_only=True),
        Param('comedi.tach_offset', 0.0, 'comedi: tachometer output at standstill [V]',
              read_only=True),
        Param('comedi.dac_gain', 1.0, 'comedi: DAC gain correction [V/V]', limits=(0.5, 2.0),
              read_only=True),
        Param('comedi.dac_offset', 0.0, 'comedi: DAC offset correction [V]', read_only=True),
    ),
}


def _hardware_kwargs(values: dict, prefix: str) -> dict:
    """Return constructor keywords from ``prefix.*`` parameters; 0 / -1 sentinels become None."""
    kwargs = {}
    for name, value in values.items():
        if not name.startswith(prefix):
            continue
        key = name[len(prefix):]
        sentinel = (value == -1 and key.endswith('subdevice')) or (
            value == 0 and prefix == 'serial.' and key in (
                'counts_per_rev', 'tach_counts_per_rad_s', 'dac_volts_per_code'))
        kwargs[key] = None if sentinel else value
    return kwargs


def _sim_params(preset_name: str) -> tuple[Param, ...]:
    """Return the simulator's physical parameters as ``sim.<name>``, defaults from the preset."""
    defaults = preset(preset_name).as_flat_dict()
    specs = []
    for name, value in defaults.items():
        default = int(value) if name == 'encoder_cpr' else float(value)
        if default == float('inf'):
            default = 1e9  # ROS has no infinite default that every tool shows; 1e9 V is none
        specs.append(Param(f'sim.{name}', default, 'sim: ' + DESCRIPTIONS[name]))
    return tuple(specs)


def _flat(values: dict) -> dict:
    return {name[4:]: value for name, value in values.items() if name.startswith('sim.')}


class DriverNode(Node):
    """The driver: a backend, a command gate, and the realtime or lockstep engine.

    ``backend`` replaces the one the parameters choose; ``kwargs`` go to ``Node``
    (``context``, ``parameter_overrides``, ``cli_args``: a node-tier test runs it in-process).
    """

    def __init__(self, *, backend: Backend | None = None, **kwargs) -> None:
        super().__init__('pms_driver', **kwargs)
        self._params = ParameterBinding(self, DRIVER_PARAMS, validate=self._check_driver,
                                        apply=self._apply_driver)
        values = self._params.values
        self._lockstep = values['time_mode'] == 'lockstep'
        self._period_ns = round(1e9 / values['rate_hz'])
        self._lock = threading.Lock()  # backend calls: realtime thread vs executor
        if self._lockstep and not BACKENDS[values['backend']].supports_lockstep:
            raise StartupError(f"time_mode 'lockstep' needs a simulated backend; "
                               f"{values['backend']!r} runs in real time only")
        if values['backend'] == 'sim':
            self._sim_binding = ParameterBinding(
                self, _sim_params(values['preset']), validate=self._check_sim,
                apply=self._apply_sim)
        else:
            self._hardware_binding = ParameterBinding(self, HARDWARE_PARAMS[values['backend']])
        try:
            self._backend = backend or self._make_backend(values)
        except DriverError as error:
            raise StartupError(str(error)) from None
        self._gate = CommandGate(self._limits(values), now=0.0)
        self._commanders = CommanderMonitor(window=values['commander_window'])
        self._sample_message = JointState(name=[interface.JOINT_NAME])
        self._clock_message = Clock()
        self._sample_pub = self.create_publisher(JointState, interface.JOINT_STATES,
                                                 interface.SAMPLE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        if self._lockstep:
            self.create_subscription(Float64, interface.VOLTAGE_COMMAND,
                                     MessageInfoCallback(self._on_command), interface.COMMAND_QOS)
        else:
            self._commands = CommandReader(self)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._published = 0
        self._overruns = 0
        self._scheduling = 'no timing thread (lockstep)' if self._lockstep else 'starting'
        self._lockstep_timeouts = 0
        self._faults = 0
        self._last_fault = ''
        self._missed_samples = 0
        self._misses_reported = 0
        self._last_miss = ''
        self._faults_reported = 0
        self._time_ns = 0
        self._samples_to_skip = 0
        self._diag_mark = (time.monotonic(), 0, 0)
        self.create_timer(1.0, self._publish_diagnostics)
        try:
            self._sample = self._backend.open(sample_time=self._period_ns * 1e-9)
        except DriverError as error:
            raise StartupError(str(error)) from None
        self._running = True
        if self._lockstep:
            self._clock_pub = self.create_publisher(Clock, '/clock', interface.CLOCK_QOS)
            self._awaiting = False
            self._started = False
            self._sample_zero_sent = False
            self._sample_zero_answered = False
            self._published_at = 0.0  # monotonic time of the last sample published [s]
            self._timeout_reported = -math.inf  # monotonic time of the last timeout warning
            self._wait_timer = self.create_timer(values['lockstep_timeout'], self._on_wait_timeout)
            self._start_timer = self.create_timer(0.01, self._try_start_lockstep)
        else:
            sys.setswitchinterval(_SWITCH_INTERVAL)
            self._thread = threading.Thread(target=self._realtime_loop, daemon=True)
            self._thread.start()
        self.get_logger().info(
            f"driver up: backend {values['backend']}, {values['time_mode']}, "
            f"{values['rate_hz']:g} Hz, max {values['max_voltage']:g} V")

    # ---- parameters --------------------------------------------------------------------
    @staticmethod
    def _limits(values: dict) -> SafetyLimits:
        return SafetyLimits(max_voltage=values['max_voltage'],
                            command_timeout=values['command_timeout'])

    def _make_backend(self, values: dict) -> Backend:
        name = values['backend']
        if name == 'sim':
            return SimBackend(self._sim_parameters(_flat(self._sim_binding.values)),
                              seed=values['seed'])
        return BACKENDS[name](**_hardware_kwargs(self._hardware_binding.values, name + '.'))

    def _sim_parameters(self, flat: dict):
        plant = {name: (float('inf') if value >= 1e9 and name.endswith('_limit') else value)
                 for name, value in flat.items()}
        return preset(self._params['preset']).replace(**plant)

    def _check_driver(self, candidate: dict) -> None:
        self._limits(candidate).validate()
        if candidate['backend'] == 'sim' and hasattr(self, '_sim_binding'):
            delay = self._sim_binding['sim.computation_delay']
            if delay >= 1.0 / candidate['rate_hz']:
                raise ValueError(f'rate_hz {candidate["rate_hz"]:g} gives a sample period '
                                 f'shorter than sim.computation_delay ({delay} s)')

    def _apply_driver(self, values: dict, changed: set) -> None:
        self._gate.limits = self._limits(values)
        self._commanders.window = values['commander_window']
        if 'single_commander' in changed and not values['single_commander']:
            self._gate.conflict = False
        if 'inject_sample_gap' in changed:
            self._samples_to_skip = values['inject_sample_gap']
            self.get_logger().warning(f'fault injection: the next {self._samples_to_skip} '
                                      'samples are not published')
        if 'rate_hz' in changed:
            self._period_ns = round(1e9 / values['rate_hz'])
            with self._lock:
                self._backend.reconfigure(sample_time=self._period_ns * 1e-9)
        if 'lockstep_timeout' in changed and self._lockstep:
            self.destroy_timer(self._wait_timer)
            self._wait_timer = self.create_timer(values['lockstep_timeout'],
                                                 self._on_wait_timeout)

    def _check_sim(self, candidate: dict) -> None:
        try:
            params = self._sim_parameters(_flat(candidate))
        except ParameterError as error:
            raise ValueError(str(error)) from None
        if params.effects.computation_delay >= self._period_ns * 1e-9:
            raise ValueError('sim.computation_delay must be shorter than the sample period '
                             f'({self._period_ns * 1e-9} s)')

    def _apply_sim(self, values: dict, changed: set) -> None:
        with self._lock:
            self._backend.reconfigure(self._sim_parameters(_flat(values)))

    # ---- commands and services ---------------------------------------------------------
    def _now(self) -> float:
        """Return the gate's clock [s]: sample time in lockstep, monotonic time in realtime."""
        return self._time_ns * 1e-9 if self._lockstep else time.monotonic()

    def _on_command(self, msg: Float64, info: dict) -> None:
        """Take a lockstep command: the answer to the sample awaited."""
        first = self._receive(msg.data, info['publication_sequence_number'])
        # a refused command still answers the sample (the held one is kept); in a conflict
        # only the first writer's commands step (two answers to every sample would step
        # twice per sample and double the traffic every sample)
        if not first:
            return
        if self._awaiting:
            self._advance_lockstep()
        elif self._sample_zero_sent:
            self._sample_zero_answered = True

    def _receive(self, voltage: float, sequence: int) -> bool:
        """Offer a command to the gate; return False if it came from a second commander."""
        now = self._now()
        conflict = self._commanders.observe(sequence, now=now)
        if self._params['single_commander'] and conflict != self._gate.conflict:
            self._gate.conflict = conflict
            self._log_commanders(conflict)
        if not self._gate.offer(voltage, now=now):
            self.get_logger().warning(f'refused non-finite voltage_command {voltage}',
                                      throttle_duration_sec=1.0)
        return not self._gate.conflict or self._commanders.from_first_writer

    def _commander_names(self) -> str:
        infos = self.get_publishers_info_by_topic(
            self.resolve_topic_name(interface.VOLTAGE_COMMAND))
        names = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos})
        return ', '.join(names) or 'publishers unknown'

    def _log_commanders(self, conflict: bool) -> None:
        if conflict:
            self.get_logger().error(
                f'{self._commanders.writers} writers command voltage_command at once (nodes '
                f'publishing it: {self._commander_names()}): holding 0 V until only one '
                'commands, or ~/enable')
        else:
            self.get_logger().info('one commander again: taking voltage_command')

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response):
        self._gate.forget()
        self._gate.enabled = request.data
        self._commanders.clear()
        self._gate.conflict = False
        response.success = True
        response.message = 'enabled' if request.data else 'disabled: holding 0 V'
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self._gate.forget()
        try:
            with self._lock:
                self._sample = self._backend.reset()
        except BackendError as error:
            response.success, response.message = False, f'reset failed: {error}'
            return response
        response.success, response.message = True, 'motor reset: at rest, angle 0'
        return response

    # ---- lockstep engine ---------------------------------------------------------------
    def _try_start_lockstep(self) -> None:
        """Publish sample 0 once the endpoints match; start once every reader acknowledged it.

        Polled by the start timer.
        """
        if self._started:  # the EventsExecutor may deliver queued ticks of a destroyed timer
            return
        if not self._sample_zero_sent:
            readers = self._sample_pub.get_subscription_count()
            commanders = self.count_publishers(interface.VOLTAGE_COMMAND)
            wanted = self._params['lockstep_subscribers']
            if readers < wanted or commanders < 1:
                # repeated: a lockstep driver publishes nothing until its loop is there
                self.get_logger().info(
                    f'lockstep: waiting for a voltage_command publisher ({commanders} now) and '
                    f'{wanted} joint_states reader(s) ({readers} now) before sample 0, e.g. '
                    'a controller: ros2 run pms_controllers velocity_controller',
                    throttle_duration_sec=_WAIT_REPORT)
                return
            self._sample_zero_sent = True
            self._publish_sample(self._sample)
            return
        if not self._sample_pub.wait_for_all_acked(Duration(seconds=0)):
            waited = time.monotonic() - self._published_at
            if waited > _ACK_WARNING:  # a stopped reader stays matched until its lease ends
                self.get_logger().warning(
                    f'lockstep: a joint_states reader has not acknowledged sample 0 for '
                    f'{waited:.0f} s', throttle_duration_sec=_ACK_WARNING)
            else:
                self.get_logger().info('lockstep: waiting for every joint_states reader to '
                                       'acknowledge sample 0', once=True)
            return
        self._started = True
        self._start_timer.cancel()
        self.destroy_timer(self._start_timer)
        self.get_logger().info('lockstep: started')
        self._awaiting = True
        if self._sample_zero_answered:
            self._advance_lockstep()
        else:
            self._wait_timer.reset()

    def _on_wait_timeout(self) -> None:
        # a tick queued before the last publication (EventsExecutor) is not a timeout
        fresh = time.monotonic() - self._published_at < 0.5 * self._params['lockstep_timeout']
        if self._awaiting and not fresh:
            self._lockstep_timeouts += 1
            now = time.monotonic()
            if now - self._timeout_reported >= _WAIT_REPORT:  # the graph query only then
                self._timeout_reported = now
                self.get_logger().warning(
                    f'lockstep: no voltage_command answered a sample within lockstep_timeout '
                    f'({self._params["lockstep_timeout"]:g} s), stepping without one '
                    f'({self._lockstep_timeouts} so far; voltage_command publishers: '
                    f'{self._commander_names()})')
            self._advance_lockstep()

    def _advance_lockstep(self) -> None:
        self._awaiting = False
        self._step_lockstep()
        while self._samples_to_skip > 0:  # an injected gap: step on without publishing
            self._samples_to_skip -= 1
            self._step_lockstep()
        self._publish_sample(self._sample)
        self._awaiting = True
        self._wait_timer.reset()

    def _step_lockstep(self) -> None:
        self._backend.apply(self._gate.select(now=self._now()))
        self._sample = self._backend.sample()
        self._time_ns += self._period_ns

    # ---- realtime engine ---------------------------------------------------------------
    def _realtime_loop(self) -> None:
        self._scheduling = raise_priority(self._params['realtime_priority'])
        self.get_logger().info(f'timing thread: {self._scheduling}')
        deadline = time.monotonic_ns()
        self._publish_realtime(self._sample)
        while self._running:
            period = self._period_ns
            deadline += period
            now = time.monotonic_ns()
            if now - deadline >= period:
                missed = (now - deadline) // period
                self._overruns += missed
                deadline += missed * period
            else:
                self._apply_commands_until(deadline)
            try:
                with self._lock:
                    self._sample = self._backend.sample()
            except SampleMissed as error:
                self._missed_samples += 1
                self._last_miss = str(error)
                self._apply_realtime(self._gate.select(now=self._now()))
                continue
            except BackendError as error:
                self._on_fault(error)
                continue
            if self._samples_to_skip > 0:  # an injected gap
                self._samples_to_skip -= 1
            else:
                self._publish_realtime(self._sample)
            self._take_command()  # the newest command so far, held from this tick on
            self._apply_realtime(self._gate.select(now=self._now()))

    def _apply_commands_until(self, deadline: int) -> None:
        """Apply the first command that arrives before ``deadline`` [monotonic ns], then sleep.

        Later commands of the period wait for the tick (newest wins).
        """
        received = self._commands.wait(deadline - time.monotonic_ns())
        if received is not None:
            self._receive(*received)
            self._apply_realtime(self._gate.select(now=self._now()))
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining * 1e-9)

    def _take_command(self) -> None:
        received = self._commands.take()
        if received is not None:
            self._receive(*received)

    def _publish_realtime(self, sample: Sample) -> None:
        self._time_ns = self.get_clock().now().nanoseconds
        self._publish_sample(sample)

    def _apply_realtime(self, voltage: float) -> None:
        try:
            with self._lock:
                self._backend.apply(voltage)
        except BackendError as error:
            self._on_fault(error)

    def _on_fault(self, error: BackendError) -> None:
        self._faults += 1
        self._gate.forget()
        self._last_fault = str(error)
        self.get_logger().error(f'backend fault, holding 0 V: {error}',
                                throttle_duration_sec=1.0)
        try:
            self._backend.apply(0.0)
        except BackendError:
            pass

    # ---- publishing --------------------------------------------------------------------
    def _publish_sample(self, sample: Sample) -> None:
        # one message of each kind, refilled per sample (publishing serialises at once)
        if self._lockstep:
            self._published_at = time.monotonic()
            if self._clock_pub.get_subscription_count():  # nodes with use_sim_time
                interface.set_time(self._clock_message.clock, self._time_ns)
                self._clock_pub.publish(self._clock_message)
        self._sample_pub.publish(interface.joint_state_message(
            sample, stamp_ns=self._time_ns, message=self._sample_message))
        self._published += 1

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        gate = self._gate
        then, count, commands = self._diag_mark
        elapsed = now - then if now > then else math.inf
        rate = (self._published - count) / elapsed
        sent = gate.commands + gate.rejected + self._commanders.skipped
        command_rate = (sent - commands) / elapsed
        self._diag_mark = (now, self._published, sent)
        state = self._backend.state()
        new_faults = self._faults - self._faults_reported
        self._faults_reported = self._faults
        new_misses = self._missed_samples - self._misses_reported
        self._misses_reported = self._missed_samples
        level = DiagnosticStatus.OK
        message = 'ok'
        if gate.conflict:
            level, message = DiagnosticStatus.ERROR, (
                f'{self._commanders.writers} nodes command at once ({self._commander_names()}):'
                ' holding 0 V')
        elif new_faults:
            level, message = DiagnosticStatus.ERROR, f'{new_faults} fault(s): {self._last_fault}'
        elif new_misses:
            level, message = (DiagnosticStatus.WARN,
                              f'{new_misses} sample(s) missed: {self._last_miss}')
        elif not state.startswith('ok'):
            level, message = DiagnosticStatus.WARN, state
        elif gate.timed_out:
            level, message = DiagnosticStatus.WARN, 'watchdog: no command, holding 0 V'
        elif not gate.enabled:
            level, message = DiagnosticStatus.WARN, 'disabled: holding 0 V'
        elif command_rate > _FLOOD_RATIO * self._params['rate_hz']:
            level, message = DiagnosticStatus.WARN, (
                f'command flood: {command_rate:.0f} voltage_command/s at '
                f'{self._params["rate_hz"]:g} Hz; the newest per tick is applied')
        values = {
            'backend': self._params['backend'], 'time_mode': self._params['time_mode'],
            'backend_state': state, 'rate_hz_set': self._params['rate_hz'],
            'rate_hz_achieved': round(rate, 1), 'samples': self._published,
            'overruns': self._overruns, 'scheduling': self._scheduling,
            'watchdog_trips': gate.watchdog_trips,
            'saturated_commands': gate.saturated, 'rejected_commands': gate.rejected,
            'commands': gate.commands, 'command_rate_hz': round(command_rate, 1),
            'commands_superseded': gate.superseded + self._commanders.skipped,
            'commander_conflict': gate.conflict,
            'lockstep_timeouts': self._lockstep_timeouts,
            'faults': self._faults, 'last_fault': self._last_fault,
            'missed_samples': self._missed_samples, 'enabled': gate.enabled,
        }
        values.update({f'device_{key}': value for key, value in self._backend.counters().items()})
        status = DiagnosticStatus(level=level, message=message,
                                  name=interface.diagnostic_name(self.get_fully_qualified_name()),
                                  hardware_id=self._backend.device,
                                  values=[KeyValue(key=k, value=str(v))
                                          for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)

    def on_run(self) -> None:
        """Realtime: the process's other threads one priority below the timing thread.

        Called by ``run_node``. The DDS receive threads are on the command's path: at normal
        priority a loaded machine holds a command back for milliseconds.
        """
        priority = self._params['realtime_priority']
        if not self._lockstep and priority > 0:
            scheduling = raise_priority(max(priority - 1, 1), whole_process=True)
            self.get_logger().info(f'other threads: {scheduling}')

    def on_exit(self) -> None:
        """Clean shutdown: stop ticking, drive 0 V, let every reader catch up (bounded)."""
        self._running = False
        if hasattr(self, '_thread'):
            self._thread.join(timeout=1.0)
            self._commands.close()
        try:
            self._backend.apply(0.0)
            self._backend.close()
        except BackendError as error:
            self.get_logger().error(f'could not drive 0 V on shutdown: {error}')
        if not self._sample_pub.wait_for_all_acked(Duration(seconds=_DRAIN_TIMEOUT)):
            self.get_logger().warning(
                f'stopping before every joint_states reader acknowledged every sample '
                f'(waited {_DRAIN_TIMEOUT:g} s): a reader that stopped or hangs may miss the '
                'last ones')


def main(args: list[str] | None = None) -> int:
    """Run the driver node."""
    return run_node(DriverNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
