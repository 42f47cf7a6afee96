"""``ros2 run pms_ident experiment``: run an excitation program on the motor (handout Q5, Q8).

Subscribes ``joint_states`` and answers *every* sample with one ``voltage_command``
(std_msgs/Float64 [V]; or, with ``target``, a controller's ``velocity_setpoint`` [rad/s] or
``position_setpoint`` [rad], where the program's amplitudes are in that unit) computed from
the sample's stamp by :class:`pms_ident.excitation.ProgramRunner`, so it runs unchanged
against a realtime driver and a lockstep one (which waits for exactly one answer per
sample), and under ``use_sim_time``. Times count from the first sample of the program.
Publishes the segment marks on ``experiment/segments`` (:mod:`pms_ident.segment_marks`;
:data:`SEGMENTS_QOS`), logs each segment as it starts, and exits with code 0 once the
program is done, leaving 0 on the target (V, or a setpoint of 0).

The program starts at the first sample the node receives, and the node subscribes
``joint_states`` only once the link to its target is proven, so that first sample finds the
target's readers listening: a lockstep driver (which waits for its ``joint_states`` readers
before sample 0) then runs the program from sample 0, and two lockstep runs repeat exactly.
A subscriber count is the writer's side of discovery only: a reader the experiment has
matched may not have matched the experiment yet and drops what it is sent (it cost a
realtime lab's sine its first 90 ms). So a steady 10 ms timer waits for ``target_readers``
readers of the target (the node that takes it, and e.g. a recorder; one matched reader
alone may be the recorder), sends them 0 (the value the program also ends with; again every
0.1 s until acknowledged) and subscribes once every reader has acknowledged it
(``wait_for_all_acked``), which proves the match.

With ``stamped_target`` (setpoint targets only; for lockstep runs that repeat exactly) the
program goes to ``<target>_stamped`` instead: sensor_msgs/JointState, ``name: [pms_motor]``,
the setpoint in ``velocity`` or ``position``, stamped with the sample it answers, which the
controller pairs with its next sample (:mod:`pms_controllers.stamped_setpoints`). The link
probe is then a message without a value, and the node answers every sample (with 0 once the
program is done) until it exits, so that the controller never waits on it.

Ctrl-C / SIGTERM: the running segment gets an end mark with ``completed: false``, 0 is
published, and the node exits with code 0 after that clean stop, as every node does
(``ros2 launch`` reports "finished cleanly"; the log says where the program was
interrupted). :func:`pms_driver.node_tools.run_node` keeps the context valid until then.

Parameters (read-only: a program is fixed once it runs): ``program_file`` (a YAML file, see
:func:`pms_ident.excitation.load_program`; its values become the defaults of the program
parameters, which ``-p`` still overrides), ``target``, ``stamped_target``, ``target_readers``,
``realtime_priority`` (as a controller's: the program's answers are part of the loop) and
the program parameters of
:mod:`pms_ident.excitation` (``sequence``, ``initial_rest``, ``final_rest``, ``step.*``,
``sine.*``, ``chirp.*``, ``prbs.*``). The defaults are the lab program
(``config/lab_experiments.yaml``).
"""

from __future__ import annotations

import time

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from pms_driver import interface
from pms_driver.node_tools import (
    LOOP_PRIORITY, Param, ParameterBinding, StartupError, run_node, take_loop_priority)
from pms_ident.excitation import (
    PARAMETER_DESCRIPTIONS, TARGETS, Program, ProgramError, ProgramRunner, describe,
    load_program)
from pms_ident.segment_marks import SEGMENTS_TOPIC, SegmentMark, encode_mark

__all__ = ['SEGMENTS_QOS', 'ExperimentNode', 'main']

#: Segment marks: reliable, transient local, 1000 deep, so a recorder or identifier that
#: joins late still gets every mark of a program of up to 500 segments.
SEGMENTS_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL,
                          history=HistoryPolicy.KEEP_LAST)
#: Wall time to wait for the last command and marks to be acknowledged on exit [s].
_FLUSH_TIMEOUT = 5.0
#: Steady-clock period of the look for the target's readers and their acknowledgements [s].
_READER_POLL = 0.01
#: Wall time after which an unacknowledged 0 is sent again [s]: a reader matched after the
#: last one (volatile) never gets that one.
_RESEND_ZERO = 0.1
#: Wall time between warnings while the program waits for its readers [s].
_WAIT_WARNING = 5.0

_TIME = (0.0, 3600.0)
_FREQUENCY = (1e-3, 1e5)


def _limits(limit: float) -> dict[str, tuple[float, float]]:
    """Return the ranges rqt_reconfigure shows and rclpy checks, for commands within +-``limit``.

    The program's own rules (cross-parameter ones too) are checked by Program.validate.
    """
    amplitude, offset = (0.0, limit), (-limit, limit)
    return {
        'initial_rest': _TIME, 'final_rest': _TIME, 'step.hold': _TIME, 'step.rest': _TIME,
        'step.repeats': (1, 1000), 'sine.amplitude': amplitude, 'sine.offset': offset,
        'sine.start_frequency': _FREQUENCY, 'sine.stop_frequency': _FREQUENCY,
        'sine.per_decade': (1, 100), 'sine.settle_cycles': (0, 1000),
        'sine.measured_cycles': (1, 1000), 'sine.min_settle_time': _TIME,
        'sine.min_measured_time': _TIME, 'sine.rest': _TIME, 'chirp.amplitude': amplitude,
        'chirp.offset': offset, 'chirp.start_frequency': _FREQUENCY,
        'chirp.stop_frequency': _FREQUENCY, 'chirp.duration': _TIME, 'chirp.rest': _TIME,
        'prbs.amplitude': amplitude, 'prbs.offset': offset, 'prbs.bit_time': _TIME,
        'prbs.order': (3, 12), 'prbs.periods': (1, 1000), 'prbs.rest': _TIME,
    }


def program_params(program: Program, *, unit: str = 'V') -> tuple[Param, ...]:
    """Return the program parameters, with ``program``'s values as defaults.

    Amplitudes and offsets in the target's ``unit``.
    """
    limits = _limits(program.limit)
    return tuple(Param(name, value, PARAMETER_DESCRIPTIONS[name].replace('[V]', f'[{unit}]'),
                       limits=limits.get(name), read_only=True)
                 for name, value in program.to_parameters().items())


class ExperimentNode(Node):
    """Answers each joint_states sample with the program's command; publishes the marks."""

    def __init__(self) -> None:
        super().__init__('experiment')
        self.exit_code: int | None = None
        try:
            setup = ParameterBinding(self, (
                Param('program_file', '', 'YAML file of the program (a parameter file of this '
                      'node or a plain mapping); its values are the defaults of the program '
                      'parameters', read_only=True),
                Param('target', interface.VOLTAGE_COMMAND, 'what the program drives: the '
                      'voltage [V], or a controller setpoint [rad/s or rad] (Q13, Q18)',
                      choices=tuple(TARGETS), read_only=True),
                Param('stamped_target', False, 'publish the setpoint on <target>_stamped '
                      '(sensor_msgs/JointState stamped with the sample it answers), which the '
                      'controller pairs with its samples: lockstep runs repeat exactly',
                      read_only=True),
                Param('target_readers', 1, 'subscribers of the target to wait for before the '
                      'program starts, e.g. 2 for a controller and a recorder [1]',
                      limits=(1, 100), read_only=True),
                LOOP_PRIORITY))
            source, target = setup['program_file'], setup['target']
            limit, unit = TARGETS[target]
            stamped = setup['stamped_target']
            if stamped and target not in interface.STAMPED_SETPOINTS:
                raise StartupError(f"stamped_target needs a setpoint target, not '{target}'")
            defaults = load_program(source, limit=limit) if source else Program(limit=limit)
            self._params = ParameterBinding(
                self, program_params(defaults, unit=unit),
                validate=lambda values: Program.from_parameters(values, limit=limit))
            program = Program.from_parameters(self._params.values, limit=limit)
        except (ProgramError, ParameterException) as error:
            raise StartupError(' '.join(str(error).split())) from None
        self._runner = ProgramRunner(program)
        self._unit = unit
        if stamped:
            topic, self._stamped_field = interface.STAMPED_SETPOINTS[target]
            self._command_pub = self.create_publisher(JointState, topic, interface.COMMAND_QOS)
            self._stamped_command = JointState(name=[interface.JOINT_NAME])
        else:
            self._stamped_field = None
            self._command_pub = self.create_publisher(Float64, target, interface.COMMAND_QOS)
        self._sample_ns = 0  # the stamp of the sample answered last [ns]
        self._marks_pub = self.create_publisher(String, SEGMENTS_TOPIC, SEGMENTS_QOS)
        self._target_readers = setup['target_readers']
        self._priority = setup['realtime_priority']
        self._last_command: float | None = None
        self._zero_sent_at: float | None = None
        self._waiting_since = time.monotonic()
        self._reader_poll = self.create_timer(_READER_POLL, self._prove_target_link,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'program{" from " + source if source else ""}: {self._runner.count} segments, '
            f'{program.duration:.4g} s planned ({", ".join(program.sequence)}); waiting for '
            f'{self._target_readers} reader(s) of {self._command_pub.topic_name}')

    def on_run(self) -> None:
        """Ask for realtime priority for the whole process (called by ``run_node``)."""
        take_loop_priority(self, self._priority)

    def _on_sample(self, msg: JointState) -> None:
        stamp = msg.header.stamp
        self._sample_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        if self.exit_code is None:
            self._run(self._sample_ns)
        elif self._stamped_field is not None:  # a stamped source answers until it leaves
            self._publish_command(0.0)

    def _run(self, stamp_ns: int) -> None:
        """Answer the sample at ``stamp_ns`` [ns] with the program's command and its marks."""
        step = self._runner.advance(stamp_ns * 1e-9)
        self._publish_marks(step.marks)
        if step.started is not None:
            self.get_logger().info(
                f'segment {step.started.index + 1} of {self._runner.count} at '
                f'{step.started.start - self._runner.start_time:.4f} s: '
                f'{describe(self._runner.part, self._unit)}')
        self._publish_command(step.command)
        if step.done:
            self.get_logger().info(f'done: {self._runner.count} segments; holding 0 {self._unit}')
            self.exit_code = 0

    def _prove_target_link(self) -> None:
        """Send the target's readers 0 until each acknowledged it; then subscribe joint_states."""
        topic = self._command_pub.topic_name
        now = time.monotonic()
        readers = self._command_pub.get_subscription_count()
        if now - self._waiting_since > _WAIT_WARNING:
            self.get_logger().warning(
                f'still waiting for {self._target_readers} reader(s) of {topic} to acknowledge '
                f'a 0 after {now - self._waiting_since:.0f} s ({readers} matched)',
                throttle_duration_sec=_WAIT_WARNING)
        if readers < self._target_readers:
            # discovery can take seconds on a busy machine: nobody would take the program
            self.get_logger().info(f'waiting for a subscriber of {topic}', once=True)
            return
        if self._zero_sent_at is None or now - self._zero_sent_at > _RESEND_ZERO:
            self._publish_command(0.0 if self._stamped_field is None else None)
            self._zero_sent_at = now
            return
        if not self._command_pub.wait_for_all_acked(Duration(seconds=0)):
            return
        self._reader_poll.cancel()
        self.get_logger().info(f'every reader of {topic} is matched ({readers}): the program '
                               f'starts at the first {interface.JOINT_STATES} sample')
        self.create_subscription(JointState, interface.JOINT_STATES, self._on_sample,
                                 interface.SAMPLE_QOS)

    def _publish_marks(self, marks: tuple[SegmentMark, ...]) -> None:
        for mark in marks:
            self._marks_pub.publish(String(data=encode_mark(mark)))

    def _publish_command(self, value: float | None) -> None:
        """Publish ``value`` on the target; stamped, None is the link probe (no value)."""
        if self._stamped_field is None:
            self._command_pub.publish(Float64(data=value))
        else:
            self._command_pub.publish(interface.stamped_setpoint_message(
                value, stamp_ns=self._sample_ns, field=self._stamped_field,
                message=self._stamped_command))
        self._last_command = value

    def on_exit(self) -> None:
        """Leave 0: close an interrupted segment, send 0 unless that was the last command."""
        if not self._runner.done:
            position = self._runner.position
            self._publish_marks(self._runner.abort())
            where = (f'in segment {position + 1} of {self._runner.count}' if position >= 0
                     else 'before the program started')
            self.get_logger().warning(f'interrupted {where}; 0 {self._unit}')
        if self._last_command != 0.0:
            self._publish_command(0.0)
        for publisher in (self._command_pub, self._marks_pub):
            publisher.wait_for_all_acked(Duration(seconds=_FLUSH_TIMEOUT))


def main(args: list[str] | None = None) -> int:
    """Run the experiment node; return 0 when the program is done or after Ctrl-C."""
    return run_node(ExperimentNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
