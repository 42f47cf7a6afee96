"""The node shared by ``velocity_controller`` and ``position_controller`` (SPEC §3).

A :class:`ControllerNode` wraps one :class:`~pms_controllers.pid.Pid`. The two nodes differ
only in their :class:`Loop` (node name, setpoint topic, units) and in :meth:`measure`, the
measurement the law feeds back: the tachometer speed (velocity loop), or the encoder angle
with the tachometer speed as its rate (position loop, the handout's
``u = Kp (r - theta) - Kd w``).

Timing
------
The node computes once per received ``joint_states`` sample and publishes one
``voltage_command`` [V] answering it, so it runs unchanged with the driver in ``realtime``
and in ``lockstep`` (where the driver waits for exactly this answer), and with
``use_sim_time``: it never reads a clock, dt is the difference of consecutive sample stamps
(integer nanoseconds, so wall-clock stamps lose no resolution). The first sample has no
predecessor: its dt is the ``sample_period`` parameter (only the first integral increment
i e dt depends on it, so a wrong hint costs one sample's worth of integral).

Late and lost samples: the integral advances by at most ``max_integration_periods``
sample periods of error per sample, and an interval longer than ``max_gap_periods``
periods (the driver was descheduled, the bridge stalled, the link was lost) is a gap: the
integral does not advance over it, the output restarts bumplessly from the voltage the
sample reports as applied (its ``effort``: the held command, or 0 V once the driver's
watchdog tripped) and the derivative restarts (:class:`~pms_controllers.pid.GapLimits`);
``~/state`` counts the gaps. The period is the ``sample_period`` parameter, so set it to
the driver's (the launch files and the lab do); the node warns once when the samples come
at a clearly different rate.

A sample is never answered unless it is newer than the last one answered: a sample with
the previous sample's stamp is a duplicate (answering it again would, in lockstep, answer
the driver's next sample ahead of time and leave every later command one sample late), and
one older than it is out of order (a stale sample, or a second driver on the topic). Both
are refused and counted (``refused_samples``). Two samples in a row that are older than
the last answered one but in order among themselves are a new time base (the driver
restarted, a bag looped): the controller resets (integral and derivative history cleared,
as at start-up) and answers from the second on, with ``sample_period`` as its first dt. A
sample that does not carry a complete, finite reading is refused and NOT answered: holding
the last voltage without a measurement would be unsafe, and the driver's watchdog drives
0 V after its ``command_timeout`` (in lockstep the driver steps on its
``lockstep_timeout``).

Anti-windup from the applied voltage
------------------------------------
Every sample's ``effort`` (the voltage the driver applied over the interval that ended
at it) goes into the law as ``applied``: when the driver did not apply this controller's
command (disabled with ``~/enable false``, its watchdog, ``max_voltage``, a second
commander), the integral is conditioned on what it did apply instead of integrating
(:class:`~pms_controllers.pid.Pid`, Notes), so the integral never winds up behind a
driver that limits the plant, and when the driver takes commands again the output goes
on from the voltage the motor has been getting (bumpless).

Enable and disable
------------------
``enabled`` false answers the next sample with 0 V once and then stops commanding, so that
another node (the experiment node, a second controller) can drive the motor; the driver's
watchdog holds 0 V once nothing commands it. In lockstep the driver then steps on its
``lockstep_timeout`` each sample (slow, but what disabling asks for). The law keeps being
evaluated and ``~/state`` published (``enabled`` = 0) for plotting. ``enabled`` true starts
bumplessly at the next sample from the voltage that sample reports as applied (its
``effort``); starting the node enabled starts from a zero integral, so a ``setpoint``
given at launch is a clean step.

Setpoint
--------
One source of truth: the ``setpoint`` parameter *is* the active setpoint r. A message on
the setpoint topic (std_msgs/Float64, [rad/s] or [rad]) moves r at once, from the next
sample on, and the parameter follows it (set on the node itself, at most every
``SETPOINT_SYNC_PERIOD`` = 0.1 s of wall time: a setpoint streamed every sample, e.g. the
Q13 sine, costs no parameter event per sample), so ``ros2 param get`` / ``dump`` show the
current setpoint and loading a dump does not move the loop back. ``ros2 param set``
moves r too (and cancels a topic value not yet copied into the parameter). A non-finite
or out-of-range value is refused with a warning and r is kept. The subscription is
reliable and volatile (``interface.COMMAND_QOS``), compatible with every reliable
publisher, volatile or transient-local. It is deliberately not transient-local: a
transient-local reader does not match the volatile writers the contract's COMMAND_QOS (and
``ros2 topic pub`` by default) creates, and would silently receive nothing; a controller
that starts late starts from its ``setpoint`` parameter instead.

Stamped setpoints (lockstep runs that repeat): a source that answers every sample, as the
experiment node with ``stamped_target`` does, publishes on ``velocity_setpoint_stamped`` /
``position_setpoint_stamped`` (sensor_msgs/JointState, ``name: [pms_motor]``, r in
``velocity`` / ``position`` [rad/s or rad], stamped with the sample it answers). The
setpoint answering sample k acts from the next sample on, as a command does, and once the
source has shown itself (its link probe, a message without a value) the controller answers
a sample only when the source's answer to the sample before it has arrived, until the
source leaves (:mod:`pms_controllers.stamped_setpoints`). So the answer to the sine's
sample k never races the controller's answer to it: every lockstep run is the same. It is
meant for lockstep: a source that probes and then does not answer holds a realtime loop
(the driver's watchdog then drives 0 V).

Parameters
----------
Every field of :class:`~pms_controllers.pid.PidGains` under its own name (``p``, ``i``,
``d``, ``setpoint_weight``, ``derivative_setpoint_weight``,
``derivative_filter_time_constant``, ``u_clamp_min``, ``u_clamp_max``,
``antiwindup_strategy``, ``tracking_time_constant``, ``feedforward_gain``), and
``setpoint``, ``enabled``, ``sample_period``, ``max_integration_periods``,
``max_gap_periods``; all changeable at runtime, SI units, ranges in
the descriptors. A change is validated as a whole candidate ``PidGains`` in the on-set
callback (refused with the reason, e.g. u_clamp_min >= u_clamp_max) and swapped in at the
top of the next sample; the core keeps the output continuous (bumpless) when i > 0.
``realtime_priority`` (read-only): run as an executable, every thread of the process asks
for SCHED_FIFO at this priority, below the driver's timing thread, so that a loaded
machine does not hold the answer to a sample back (:mod:`pms_driver.scheduling`); where
the system does not permit it the node runs at normal priority and says so.
Parameter files written by ``ros2 run pms_controllers design`` (``/**:`` keys) load with
``--params-file``.

``~/state``
-----------
std_msgs/msg/Float64MultiArray, one per sample while someone subscribes (nobody reads it in
a lab run, and building it is a share of the controller's time per sample), reliable
(``interface.SAMPLE_QOS``, so a recorder gets every sample). ``layout.dim[0]`` has
``size`` = ``stride`` = ``len(STATE_FIELDS)`` and ``label`` = the field names joined by
commas; ``data[k]`` is ``STATE_FIELDS[k]``::

    0 stamp [s]          sample instant (the message has no header: lockstep time is
                         sample time, unrelated to the receive time)
    1 setpoint           r [rad/s or rad]
    2 measurement        y [rad/s or rad]
    3 error              r - y
    4 p_term, 5 i_term, 6 d_term, 7 feedforward_term [V]
    8 output [V]         clamped; the commanded voltage while enabled
    9 unsaturated_output [V]
    10 measurement_rate  tachometer speed in the position loop [rad/s], nan in the
                         velocity loop
    11 dt [s]
    12 enabled, 13 saturated, 14 integrating, 15 gap (dt over max_gap_periods)   1.0 or 0.0
    16 sample_gaps       gaps so far [1]
    17 refused_samples   samples refused so far (duplicate, out of order, no reading) [1]

Why this type: common_interfaces has no message for a controller's state (control_msgs'
JointControllerState belongs to ros2_control and is not a dependency here), and a custom
message would need an ament_cmake interface package. A labelled Float64MultiArray plots
directly (``rqt_plot /velocity_controller/state/data[2]``, PlotJuggler) and records to a
bag as is.
"""

from __future__ import annotations

import array
import dataclasses
import operator
from typing import ClassVar, Optional

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from pms_controllers.pid import ANTIWINDUP_STRATEGIES, GapLimits, Pid, PidGains, PidState
from pms_controllers.stamped_setpoints import StampedSetpoints
from pms_driver import interface
from pms_driver.node_tools import LOOP_PRIORITY, Param, ParameterBinding, take_loop_priority

__all__ = ['GAIN_PARAMETERS', 'STATE_FIELDS', 'SETPOINT_SYNC_PERIOD', 'Loop', 'ControllerNode',
           'controller_params', 'gains_from']

#: The PidGains fields, which are also the ROS parameter names.
GAIN_PARAMETERS = tuple(field.name for field in dataclasses.fields(PidGains))

#: Wall time between copies of a topic setpoint into the ``setpoint`` parameter [s].
SETPOINT_SYNC_PERIOD = 0.1
#: Wall time between looks whether a stamped setpoint source is still there [s].
_SOURCE_POLL = 0.01

#: Meaning of ``~/state`` ``data[k]`` (see the module docstring for units).
STATE_FIELDS = ('stamp', 'setpoint', 'measurement', 'error', 'p_term', 'i_term', 'd_term',
                'feedforward_term', 'output', 'unsaturated_output', 'measurement_rate', 'dt',
                'enabled', 'saturated', 'integrating', 'gap', 'sample_gaps', 'refused_samples')


@dataclasses.dataclass(frozen=True)
class Loop:
    """What distinguishes one controller node from the other, apart from :meth:`measure`.

    Parameters
    ----------
    node_name : str
        Default node name.
    setpoint_topic : str
        Relative topic of the std_msgs/Float64 setpoint.
    unit : str
        Unit of the setpoint and the measurement ('rad/s' or 'rad').
    setpoint_limit : float
        Largest accepted |setpoint| [unit].
    gain_units : dict of str to str
        Units of p, i, d and feedforward_gain in this loop, for the descriptors.
    """

    node_name: str
    setpoint_topic: str
    unit: str
    setpoint_limit: float
    gain_units: dict[str, str]


def controller_params(loop: Loop) -> tuple[Param, ...]:
    """Return the parameters of a controller node for ``loop`` (descriptions with units)."""
    defaults = PidGains()
    units = loop.gain_units
    return (
        Param('p', defaults.p, f'proportional gain p [{units["p"]}]', limits=(0.0, 1e4)),
        Param('i', defaults.i, f'integral gain i [{units["i"]}]', limits=(0.0, 1e6)),
        Param('d', defaults.d, f'derivative gain d [{units["d"]}]', limits=(0.0, 1e3)),
        Param('setpoint_weight', defaults.setpoint_weight,
              'setpoint weight b of the proportional term, P = p (b r - y) [1]',
              limits=(0.0, 1.0)),
        Param('derivative_setpoint_weight', defaults.derivative_setpoint_weight,
              'setpoint weight c of the derivative term, 0 = derivative on measurement [1]',
              limits=(0.0, 1.0)),
        Param('derivative_filter_time_constant', defaults.derivative_filter_time_constant,
              'time constant Tf of the first-order derivative filter, 0 = none [s]',
              limits=(0.0, 10.0)),
        Param('u_clamp_min', defaults.u_clamp_min, 'output lower limit, < u_clamp_max [V] '
              '(within the DAC range, so that anti-windup sees the real limit)',
              limits=(-2.5, 2.5)),
        Param('u_clamp_max', defaults.u_clamp_max, 'output upper limit, > u_clamp_min [V] '
              '(within the DAC range, so that anti-windup sees the real limit)',
              limits=(-2.5, 2.5)),
        Param('antiwindup_strategy', defaults.antiwindup_strategy,
              'how the integral is kept from winding up while the output is clamped',
              choices=ANTIWINDUP_STRATEGIES),
        Param('tracking_time_constant', defaults.tracking_time_constant,
              'back-calculation tracking time constant Tt, 0 = sqrt(d/i) if d > 0 else p/i '
              '[s]', limits=(0.0, 100.0)),
        Param('feedforward_gain', defaults.feedforward_gain,
              f'setpoint feedforward, u += feedforward_gain r [{units["feedforward_gain"]}]',
              limits=(-1e3, 1e3)),
        Param('setpoint', 0.0, f'setpoint r [{loop.unit}]; follows the {loop.setpoint_topic} '
              'topic (within 0.1 s)', limits=(-loop.setpoint_limit, loop.setpoint_limit)),
        Param('enabled', True, 'true: compute and command every sample; false: command 0 V '
              'once, then stop commanding'),
        Param('sample_period', 0.001, 'nominal sample period, the dt of the first sample '
              '(later dt come from the sample stamps) and the unit of the gap limits [s]',
              limits=(1e-5, 1.0)),
        Param('max_integration_periods', 2.0, 'the integral advances by at most this many '
              'sample periods of error per sample [sample periods]', limits=(1.0, 1000.0)),
        Param('max_gap_periods', 10.0, 'a sample interval longer than this is a gap: integral '
              'frozen, derivative restarted, counted [sample periods]', limits=(1.0, 1e6)),
        LOOP_PRIORITY,
    )


def gains_from(values: dict) -> PidGains:
    """Return the (unvalidated) PidGains held in a parameter mapping."""
    return PidGains(**{name: values[name] for name in GAIN_PARAMETERS})


def gap_limits_from(values: dict) -> GapLimits:
    """Return the GapLimits [s] held in a parameter mapping (periods of sample_period)."""
    period = values['sample_period']
    return GapLimits(max_integration_dt=values['max_integration_periods'] * period,
                     max_sample_gap=values['max_gap_periods'] * period)


#: The PidState attributes of ``~/state``: STATE_FIELDS between 'stamp' and 'refused_samples'.
_STATE_ATTRIBUTES = operator.attrgetter(*STATE_FIELDS[1:-1])


def _state_values(stamp: float, state: PidState, refused: int) -> array.array:
    """Return ``~/state``'s data in STATE_FIELDS order, as the message stores it.

    Read attribute by attribute, once per sample: ``dataclasses.asdict`` (deep copies, a
    dict) was a tenth of the controller's time per sample.
    """
    return array.array('d', (stamp, *_STATE_ATTRIBUTES(state), refused))


class ControllerNode(Node):
    """One PID loop on the driver's samples; subclasses set ``loop`` and :meth:`measure`.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    Raises
    ------
    pms_driver.node_tools.StartupError
        The start-up parameters do not make valid gains (the reason is in the message).
    """

    loop: ClassVar[Loop]

    def __init__(self, **kwargs) -> None:
        super().__init__(self.loop.node_name, **kwargs)
        params = controller_params(self.loop)
        self._setpoint_param = next(p for p in params if p.name == 'setpoint')
        self._params = ParameterBinding(self, params, validate=self._check,
                                        apply=self._apply)
        values = self._params.values
        self._pid = Pid(gains_from(values), enabled=values['enabled'],
                        gap_limits=gap_limits_from(values))
        self._setpoint = values['setpoint']
        self._unsynced_setpoint: Optional[float] = None  # from the topic, not yet a parameter
        self._last_stamp_ns: Optional[int] = None
        self._behind_stamp_ns: Optional[int] = None  # an out-of-order sample refused last
        self._refused = 0
        self._period_check = _PeriodCheck()
        self._enable_pending = False
        self._zero_pending = False
        self._layout = MultiArrayLayout(dim=[MultiArrayDimension(
            label=','.join(STATE_FIELDS), size=len(STATE_FIELDS), stride=len(STATE_FIELDS))])
        # built once and refilled per sample (publishing serialises at once)
        self._command = Float64()
        self._state = Float64MultiArray(layout=self._layout)
        self._command_pub = self.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                                  interface.COMMAND_QOS)
        self._state_pub = self.create_publisher(Float64MultiArray, '~/state',
                                                interface.SAMPLE_QOS)
        self.create_subscription(JointState, interface.JOINT_STATES, self._on_sample,
                                 interface.LATEST_SAMPLE_QOS)
        self.create_subscription(Float64, self.loop.setpoint_topic, self._on_setpoint,
                                 interface.COMMAND_QOS)
        stamped_topic, self._stamped_field = interface.STAMPED_SETPOINTS[
            self.loop.setpoint_topic]
        self._stamped = StampedSetpoints()
        self._held_sample: Optional[JointState] = None  # waits for its stamped setpoint
        self._stamped_sub = self.create_subscription(
            JointState, stamped_topic, self._on_stamped_setpoint, interface.COMMAND_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(SETPOINT_SYNC_PERIOD, self._sync_setpoint, clock=steady)
        self.create_timer(_SOURCE_POLL, self._check_stamped_source, clock=steady)
        gains = self._pid.gains
        self.get_logger().info(
            f'{self.loop.node_name} up: p {gains.p:g}, i {gains.i:g}, d {gains.d:g}, '
            f'setpoint {self._setpoint:g} {self.loop.unit}, '
            f'{"enabled" if values["enabled"] else "disabled"}')

    def measure(self, position: float, velocity: float) -> tuple[float, Optional[float]]:
        """Return (measurement, measurement_rate or None) of a sample for the law.

        Parameters
        ----------
        position : float
            Encoder angle [rad].
        velocity : float
            Tachometer speed [rad/s].
        """
        raise NotImplementedError

    @property
    def setpoint(self) -> float:
        """The active setpoint [rad/s or rad]."""
        return self._setpoint

    @property
    def follows_stamped_setpoints(self) -> bool:
        """Whether samples wait for a stamped setpoint source's answers."""
        return self._stamped.following

    @property
    def awaits_stamped_setpoint(self) -> bool:
        """Whether a sample is held until the stamped answer to the one before it arrives."""
        return self._held_sample is not None

    @property
    def refused_samples(self) -> int:
        """Samples refused so far (duplicate, out of order, no finite reading) [1]."""
        return self._refused

    def on_run(self) -> None:
        """Ask for realtime priority for the whole process (called by ``run_node``)."""
        take_loop_priority(self, self._params['realtime_priority'])

    # ---- parameters --------------------------------------------------------------------
    @staticmethod
    def _check(candidate: dict) -> None:
        gains_from(candidate).validate()  # GainsError is a ValueError: its text is the reason

    def _apply(self, values: dict, changed: set) -> None:
        if changed & set(GAIN_PARAMETERS):
            self._pid.set_gains(gains_from(values))
        if changed & {'sample_period', 'max_integration_periods', 'max_gap_periods'}:
            self._pid.gap_limits = gap_limits_from(values)
        if 'setpoint' in changed:
            self._setpoint = values['setpoint']
            self._unsynced_setpoint = None  # the parameter is the newest word
        if 'enabled' in changed:
            if values['enabled'] and not self._pid.enabled:
                self._enable_pending = True  # at the next sample, from its effort
                self.get_logger().info('enabled: starting from the applied voltage')
            elif not values['enabled']:
                self._enable_pending = False
                if self._pid.enabled:
                    self._pid.disable(output=0.0)
                    self._zero_pending = True
                    self.get_logger().info('disabled: commanding 0 V once, then silent')

    # ---- callbacks ---------------------------------------------------------------------
    def _on_setpoint(self, msg: Float64) -> None:
        reason = self._setpoint_param.check(msg.data)
        if reason is not None:
            self.get_logger().warning(f'refused {self.loop.setpoint_topic}: {reason}',
                                      throttle_duration_sec=1.0)
            return
        self._use_setpoint(msg.data)

    def _use_setpoint(self, value: float) -> None:
        self._setpoint = value
        if value != self._params['setpoint']:
            self._unsynced_setpoint = value

    def _on_stamped_setpoint(self, msg: JointState) -> None:
        stamp_ns, value = interface.read_stamped_setpoint(msg, self._stamped_field)
        if value is None:
            self._stamped.probe()
        else:
            reason = self._setpoint_param.check(value)
            if reason is not None:
                self.get_logger().warning(
                    f'refused {self._stamped_sub.topic_name}: {reason}',
                    throttle_duration_sec=1.0)
                value = None
            self._stamped.add(stamp_ns, value)
        self._answer_held_sample()

    def _check_stamped_source(self) -> None:
        """Stop waiting for a stamped setpoint source that has gone."""
        if self._stamped.following and not self._stamped_sub.get_publisher_count():
            self._stamped.source_left()
            self.get_logger().info(f'{self._stamped_sub.topic_name}: the source has gone; '
                                   'samples are answered at once again')
            self._answer_held_sample()

    def _answer_held_sample(self) -> None:
        if self._held_sample is not None and self._stamped.ready(
                previous_ns=self._last_stamp_ns):
            msg, self._held_sample = self._held_sample, None
            self._answer(msg)

    def _sync_setpoint(self) -> None:
        """Copy the topic's setpoint into the ``setpoint`` parameter (so a dump is current)."""
        value, self._unsynced_setpoint = self._unsynced_setpoint, None
        if value is not None:
            self.set_parameters([Parameter('setpoint', value=float(value))])

    def _on_sample(self, msg: JointState) -> None:
        if self._stamped.ready(previous_ns=self._last_stamp_ns):
            self._answer(msg)
        else:  # the newest only, as the subscription keeps
            self._held_sample = msg

    def _answer(self, msg: JointState) -> None:
        sample = interface.read_joint_state(msg)
        if sample is None:
            self._refused += 1
            self.get_logger().warning('refused a joint_states sample without a finite '
                                      'reading of the motor joint: not answered',
                                      throttle_duration_sec=1.0)
            return
        stamp, position, velocity, effort = sample
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        dt = self._interval(stamp_ns, stamp)
        if dt is None:
            self._refused += 1
            return
        if self._enable_pending:
            self._pid.enable(output=effort)
            self._enable_pending = self._zero_pending = False
        stamped = self._stamped.take(stamp_ns)
        if stamped is not None:
            self._use_setpoint(stamped)
        measurement, rate = self.measure(position, velocity)
        output = self._pid.step(self._setpoint, measurement, dt, measurement_rate=rate,
                                applied=effort)
        if self._pid.enabled:
            self._command.data = output
            self._command_pub.publish(self._command)
        elif self._zero_pending:
            self._command.data = 0.0
            self._command_pub.publish(self._command)
            self._zero_pending = False
        if self._state_pub.get_subscription_count():
            self._state.data = _state_values(stamp, self._pid.state, self._refused)
            self._state_pub.publish(self._state)

    def _interval(self, stamp_ns: int, stamp: float) -> Optional[float]:
        """Return dt [s] since the last answered sample, or None to refuse this one."""
        last = self._last_stamp_ns
        if last is None or stamp_ns > last:
            self._last_stamp_ns, self._behind_stamp_ns = stamp_ns, None
            if last is None:
                return self._params['sample_period']
            dt = (stamp_ns - last) * 1e-9
            warning = self._period_check.add(dt, self._params['sample_period'])
            if warning:
                self.get_logger().warning(warning)
            return dt
        if stamp_ns == last:
            self.get_logger().warning(f'duplicate sample at {stamp:.9f} s: already answered, '
                                      'not answered again', throttle_duration_sec=1.0)
            return None
        behind, self._behind_stamp_ns = self._behind_stamp_ns, stamp_ns
        if behind is not None and stamp_ns > behind:
            self.get_logger().warning(
                f'sample time went back by {(last - stamp_ns) * 1e-9:.6g} s for two samples in '
                'a row (driver restarted?): controller reset')
            self._pid.reset()
            self._last_stamp_ns, self._behind_stamp_ns = stamp_ns, None
            return self._params['sample_period']
        self.get_logger().warning(
            f'out-of-order sample at {stamp:.9f} s, {(last - stamp_ns) * 1e-9:.6g} s older than '
            'the last answered one: not answered', throttle_duration_sec=1.0)
        return None


class _PeriodCheck:
    """Warns once when the measured sample interval differs clearly from ``sample_period``."""

    SAMPLES = 200

    def __init__(self) -> None:
        self._intervals: list[float] = []

    def add(self, dt: float, period: float) -> Optional[str]:
        """Record one interval [s]; return the warning once, else None."""
        if len(self._intervals) >= self.SAMPLES:
            return None
        self._intervals.append(dt)
        if len(self._intervals) < self.SAMPLES:
            return None
        median = sorted(self._intervals)[self.SAMPLES // 2]
        if abs(median - period) <= 0.25 * period:
            return None
        return (f'samples arrive every {median:.6g} s but sample_period is {period:.6g} s: set '
                "sample_period to the driver's period (it scales the gap limits)")
