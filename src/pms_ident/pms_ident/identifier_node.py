"""``ros2 run pms_ident identifier``: identify the motor from ``joint_states`` (Q5–Q9).

Accumulates every ``joint_states`` sample (stamp, effort = u [V], velocity = y [rad/s]) in
growing numpy buffers and the segment marks of ``experiment/segments``, and runs
:func:`pms_ident.pipeline.identify` — the routine the ``identify`` command line tool runs
on bags — on ``~/identify`` (std_srvs/Trigger: the response's message is the one-line
summary, k [rad/s/V and rpm/V], tau [ms] per method and the NRMSE fits; asked again with no
new sample or mark it answers the same without identifying again; the whole-record fit,
``output_error``, runs on every recording) and, when
``identify_on_segment_end`` is true, after each step or sine segment ends. Works live
(realtime or lockstep), fed by the player, and with ``use_sim_time``. A sample stamped
no later than the previous one (a restarted player or driver) starts a new recording.

``~/model`` is a diagnostic_msgs/DiagnosticArray, reliable and transient local (depth 1, so
a late subscriber gets the latest model): one DiagnosticStatus per method (name
``identifier: <method>``, level OK or WARN when the method gave no model, message = the
method's line of the summary) whose KeyValues are k [rad/s per V], k_rpm_per_volt, tau [s],
delay [s], their standard errors, fit_percent [%], tau_definition, experiment and samples.
Chosen over a std_msgs/String of YAML because ``ros2 topic echo`` shows it key by key and
PlotJuggler's diagnostics parser turns every numeric KeyValue into a plottable series
(``/identifier/model/identifier: step/k``), so a model's evolution under
``identify_on_segment_end`` can be watched; the full model is in the YAML files.

Other drivers: ``joint`` names the joint of a multi-joint JointState (default the PMS
driver's ``pms_motor``, else the first); ``input_topic`` names a std_msgs/Float64 input
[V] when the JointState has no effort (each value held from its receive time on the
node's clock until the next, :func:`pms_ident.identification.recordings.hold_commands`;
that clock must be the one that stamps joint_states, e.g. both ROS time under
``use_sim_time``). A JointState with an empty ``velocity`` is identified from its
``position``, differentiated at identification time as the ``identify`` tool does
(:func:`pms_ident.identification.recordings.speed_from_position`).

Subscription QoS: ``joint_states`` reliable, keep last 100000 (25 s at the lockstep
driver's ~4000 samples/s), so nothing is lost while an identification blocks the executor
for a few seconds (the publisher's reliable keep-last 100 is compatible; DDS keeps
receiving into this reader's history meanwhile); the marks as published
(:data:`pms_ident.experiment_node.SEGMENTS_QOS`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_driver.node_tools import Param, ParameterBinding, run_node
from pms_ident import pipeline
from pms_ident.errors import PmsIdentError
from pms_ident.excitation import MAX_VOLTAGE
from pms_ident.experiment_node import SEGMENTS_QOS
from pms_ident.identification.recordings import hold_commands, speed_from_position
from pms_ident.segment_marks import SEGMENTS_TOPIC, SegmentFormatError, decode_mark
from pms_sim.errors import PmsSimError

__all__ = ['IDENTIFIER_SAMPLE_QOS', 'MODEL_QOS', 'IDENTIFIER_PARAMS', 'IdentifierNode', 'main']

IDENTIFIER_SAMPLE_QOS = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE,
                                   history=HistoryPolicy.KEEP_LAST)
MODEL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       history=HistoryPolicy.KEEP_LAST)

IDENTIFIER_PARAMS = (
    Param('output_dir', 'identification', 'directory for model_<method>.yaml, summary.txt '
          'and figures/ (empty: write no files)'),
    Param('validation_amplitude', 2.5, 'amplitude of the held-out validation step, signed; '
          '0: hold nothing out [V]', limits=(-MAX_VOLTAGE, MAX_VOLTAGE)),
    Param('identify_on_segment_end', False, 'also identify each time a step or sine segment '
          'ends'),
    Param('write_figures', True, 'write the figures (a second or two per identification)'),
    Param('joint', interface.JOINT_NAME, 'joint of the JointState to identify (when absent '
          'from a message: its first joint)', read_only=True),
    Param('input_topic', '', 'std_msgs/Float64 topic of the input [V] when the JointState has '
          'no effort (empty: the effort)', read_only=True),
)

#: Segment kinds whose end triggers an identification with ``identify_on_segment_end``.
_IDENTIFYING_KINDS = ('step', 'sine')


class IdentifierNode(Node):
    """Buffers joint_states and marks; identifies on request or at segment ends."""

    def __init__(self, **kwargs) -> None:
        super().__init__('identifier', **kwargs)
        self._params = ParameterBinding(self, IDENTIFIER_PARAMS)
        self._buffer = pipeline.SampleBuffer()
        self._marks = []
        self._request_answer: tuple[tuple, tuple[bool, str]] | None = None  # (data key, answer)
        self._pending_end: float | None = None
        self._rejected = 0
        self._from_position = False  # the recording's y is the position: no velocity sent
        self._samples = self.create_subscription(
            JointState, interface.JOINT_STATES, self._on_sample, IDENTIFIER_SAMPLE_QOS)
        self.create_subscription(String, SEGMENTS_TOPIC, self._on_mark, SEGMENTS_QOS)
        self._commands: tuple[list[int], list[float]] = ([], [])
        if self._params['input_topic']:
            self.create_subscription(Float64, self._params['input_topic'], self._on_command,
                                     IDENTIFIER_SAMPLE_QOS)
        self._model_pub = self.create_publisher(DiagnosticArray, '~/model', MODEL_QOS)
        self.create_service(Trigger, '~/identify', self._on_identify)
        self.get_logger().info(
            f'identifier up: {self._samples.topic_name}, output '
            f'{self._params["output_dir"] or "(none)"}, validation step '
            f'{self._params["validation_amplitude"]:g} V')

    # ---- inputs ------------------------------------------------------------------------
    def _on_command(self, msg: Float64) -> None:
        self._commands[0].append(self.get_clock().now().nanoseconds)
        self._commands[1].append(msg.data)

    def _read(self, msg: JointState) -> tuple[float, float] | None:
        """Return (u [V], y [rad/s, or rad without velocity]) of the joint, or None."""
        names = list(msg.name)
        joint = self._params['joint']
        index = names.index(joint) if joint in names else 0
        from_topic = bool(self._params['input_topic'])
        if len(self._buffer) == 0:
            self._from_position = len(msg.velocity) == 0 and len(msg.position) > index
        try:
            y = msg.position[index] if self._from_position else msg.velocity[index]
            u = math.nan if from_topic else msg.effort[index]
        except IndexError:
            return None
        return (u, y) if math.isfinite(y) and (from_topic or math.isfinite(u)) else None

    def _on_sample(self, msg: JointState) -> None:
        sample = self._read(msg)
        if sample is None:
            self._rejected += 1
            self.get_logger().warning(f'ignored {self._rejected} joint_states without a '
                                      f'finite {self._params["joint"]} sample',
                                      throttle_duration_sec=5.0)
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        last = self._buffer.last_stamp_ns
        if last is not None and stamp_ns <= last:
            self.get_logger().warning(
                f'joint_states time went back from {last * 1e-9:.6f} s to '
                f'{stamp_ns * 1e-9:.6f} s: starting a new recording')
            self._buffer.clear()
            self._marks = []
            self._commands = ([], [])
            self._pending_end = None
        self._buffer.append(stamp_ns, *sample)
        if self._pending_end is not None and stamp_ns * 1e-9 >= self._pending_end:
            self._pending_end = None
            self._identify('segment end')

    def _on_mark(self, msg: String) -> None:
        try:
            mark = decode_mark(msg.data)
        except SegmentFormatError as error:
            self.get_logger().warning(f'ignored a segment mark: {error}')
            return
        self._marks.append(mark)
        if (mark.event == 'end' and self._params['identify_on_segment_end']
                and mark.segment.kind in _IDENTIFYING_KINDS):
            # the segment owns the sample at its end: identify once that sample is here
            last = self._buffer.last_stamp_ns
            if last is not None and last * 1e-9 >= mark.segment.end:
                self._identify('segment end')
            else:
                self._pending_end = mark.segment.end

    def _on_identify(self, _request: Trigger.Request,
                     response: Trigger.Response) -> Trigger.Response:
        # a request resent for a lost response, with no new data, gets the same answer
        key = (len(self._buffer), self._buffer.last_stamp_ns, len(self._marks),
               len(self._commands[0]))
        if self._request_answer is None or self._request_answer[0] != key:
            self._request_answer = key, self._identify('request')
        response.success, response.message = self._request_answer[1]
        return response

    # ---- identification ----------------------------------------------------------------
    def _identify(self, trigger: str) -> tuple[bool, str]:
        """Run the pipeline on everything received; publish and write the result."""
        recording = self._buffer.recording(
            marks=self._marks, name=f'{self._samples.topic_name} received by '
            f'{self.get_fully_qualified_name()}')
        try:
            if self._from_position:
                recording = dataclasses.replace(recording, y=speed_from_position(
                    t=recording.t, position=recording.y))
            if self._params['input_topic']:
                covered, u = hold_commands(sample_ns=recording.stamp_ns,
                                           command_ns=np.array(self._commands[0]),
                                           values=np.array(self._commands[1]))
                recording = dataclasses.replace(
                    recording, stamp_ns=recording.stamp_ns[covered], u=u,
                    y=recording.y[covered])
            result = pipeline.identify([recording],
                                       validation_amplitude=self._params['validation_amplitude'])
        except (PmsIdentError, PmsSimError) as error:
            message = ' '.join(str(error).split())
            self.get_logger().warning(f'identification ({trigger}) failed: {message}')
            return False, message
        message = result.summary()
        output = self._params['output_dir']
        if output:
            try:
                pipeline.write_outputs(result, output, figures=self._params['write_figures'])
            except OSError as error:
                message += f'; cannot write {output}: {error.strerror}'
            else:
                message += f'; wrote {output}'
        self._publish_model(result)
        self.get_logger().info(f'identified ({trigger}): {message}')
        return True, message

    def _publish_model(self, result: pipeline.PipelineResult) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        for method, message, values in result.summary_rows():
            array.status.append(DiagnosticStatus(
                level=DiagnosticStatus.OK if values else DiagnosticStatus.WARN,
                name=f'{self.get_name()}: {method}', message=message, hardware_id='pms',
                values=[KeyValue(key=key, value=str(value)) for key, value in values.items()]))
        self._model_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Run the identifier node."""
    return run_node(IdentifierNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
