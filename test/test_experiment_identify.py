"""System tests: driver (lockstep, 1 kHz) + experiment + identifier as real processes.

The experiment runs the lab program (or a shorter one) against the simulated motor, the
identifier identifies it on ``~/identify``; a test listener records the same joint_states
and marks, writes them into a bag and runs the ``identify`` CLI on it, which must give the
node's numbers. (A node fed by ``pms_ident player`` against the CLI on the same bag is the
proper check; it needs the player.) Tolerances as in src/pms_ident/test/test_pipeline.py:
k within 0.5 % (step) and 2 % (frequency) of 168.29 rad/s per V, tau 10.0 to 11.7 ms.
"""

import math
import signal
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_ident import identify_cli
from pms_ident.bag import BagWriter, make_qos_profile
from pms_ident.excitation import Program, load_program
from pms_ident.experiment_node import SEGMENTS_QOS
from pms_ident.identifier_node import MODEL_QOS
from pms_ident.segment_marks import SEGMENTS_TOPIC, decode_mark
from pms_sim.first_order import load_model
from pms_sim.simulator import Sample

from emulator_process import Emulator

K_TABLE_1 = 168.29              # rad/s per V
TAU_RANGE = (10.0e-3, 11.7e-3)  # s
TAU_DOMINANT = 10.17e-3        # s, the dominant pole (SPEC section 1)
RATE = 1000.0                   # Hz
LAB_PROGRAM = Path(get_package_share_directory('pms_ident')) / 'config' / 'lab_experiments.yaml'
#: A listener must not lose a sample while the test is busy: as deep as the identifier's.
DEEP = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE,
                  history=HistoryPolicy.KEEP_LAST)


class Listener:
    """Records joint_states, segment marks and ~/model messages as they arrive."""

    def __init__(self, probe):
        self.probe = probe
        self.samples = []
        self.marks = []
        self.models = []
        node = probe.node
        node.create_subscription(JointState, interface.JOINT_STATES, self.samples.append, DEEP)
        node.create_subscription(String, SEGMENTS_TOPIC, self.marks.append, SEGMENTS_QOS)
        node.create_subscription(DiagnosticArray, '/identifier/model', self.models.append,
                                 MODEL_QOS)

    def decoded_marks(self):
        return [decode_mark(msg.data) for msg in self.marks]

    def last_time(self):
        stamp = self.samples[-1].header.stamp if self.samples else None
        return stamp.sec + stamp.nanosec * 1e-9 if stamp else -math.inf

    def wait_for_the_end(self, program):
        """Spin until the last segment's end mark and the sample after it have arrived."""
        last = len(program.parts()) - 1

        def ended():
            ends = [m for m in self.decoded_marks()
                    if m.event == 'end' and m.segment.index == last]
            return bool(ends) and self.last_time() > ends[0].segment.end

        self.probe.spin_until(ended, timeout=120.0, message='the end of the program')

    def write_bag(self, path):
        with BagWriter(path) as bag:
            bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
                          offered_qos_profiles=[make_qos_profile()])
            bag.add_topic('/' + SEGMENTS_TOPIC, 'std_msgs/msg/String',
                          offered_qos_profiles=[make_qos_profile(durability='transient_local')])
            for number, msg in enumerate(self.marks):
                bag.write('/' + SEGMENTS_TOPIC, serialize_message(msg), log_time_ns=number,
                          publish_time_ns=number)
            for msg in self.samples:
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                bag.write('/joint_states', serialize_message(msg),
                          log_time_ns=len(self.marks) + stamp, publish_time_ns=stamp)
        return str(path)


def run_lab(launch, ros_node, tmp_path, *, preset, experiment, identifier=None):
    """Start identifier, experiment and driver; wait for the experiment to finish."""
    listener = Listener(ros_node)
    output = tmp_path / 'identifier'
    launch('pms_ident', 'identifier', params={
        'output_dir': str(output), 'use_sim_time': True, **(identifier or {})})
    process = launch('pms_ident', 'experiment', params={'use_sim_time': True, **experiment})
    # lockstep_timeout: once the experiment has left, the driver waits instead of stepping
    launch('pms_driver', 'driver', params={
        'time_mode': 'lockstep', 'preset': preset, 'rate_hz': RATE, 'seed': 11,
        'lockstep_subscribers': 3, 'lockstep_timeout': 60.0})
    ros_node.spin_until(lambda: process.poll() is not None, timeout=120.0,
                        message='the experiment to finish')
    assert process.poll() == 0, process.log_path.read_text()[-2000:]
    program = (load_program(experiment['program_file']) if 'program_file' in experiment
               else Program.from_parameters(experiment))
    listener.wait_for_the_end(program)
    return listener, output


def identify(ros_node, listener):
    """Call ~/identify until it has seen every sample the listener has (normally once)."""
    client = ros_node.node.create_client(Trigger, '/identifier/identify')
    for _ in range(5):
        response = ros_node.call(client, Trigger.Request(), timeout=60.0)
        assert response.success, response.message
        if response.message.startswith(f'{len(listener.samples)} samples'):
            return response.message
    pytest.fail(f'the identifier has not seen {len(listener.samples)} samples: '
                f'{response.message}')


def models(directory):
    return {method: load_model(Path(directory) / f'model_{method}.yaml')
            for method in ('step', 'step_nonlinear', 'frequency')}


def test_lab_program_on_the_ideal_plant(launch, ros_node, tmp_path, capsys):
    listener, output = run_lab(launch, ros_node, tmp_path, preset='ideal',
                               experiment={'program_file': str(LAB_PROGRAM)})
    # in lockstep the program runs from sample 0 (t = 0 s), so two runs repeat exactly
    first = listener.decoded_marks()[0]
    assert first.event == 'start' and first.segment.index == 0 and first.segment.start == 0.0
    message = identify(ros_node, listener)
    for words in ('rad/s/V', 'rpm/V', 'ms', 'NRMSE fit', 'validated on step +2.5 V'):
        assert words in message
    found = models(output)
    assert found['step'].k == pytest.approx(K_TABLE_1, rel=5e-3)
    assert found['frequency'].k == pytest.approx(K_TABLE_1, rel=0.02)
    for method in ('step', 'frequency'):
        assert TAU_RANGE[0] < found[method].tau < TAU_RANGE[1], method
    assert len({model.tau_definition for model in found.values()}) == 3
    figures = {path.name for path in (output / 'figures').iterdir()}
    assert {'bode.png', 'validation_step.png', 'validation_frequency.png',
            'step_segment1.png', 'step_segment1_log.png'} <= figures

    # ~/model carries the same numbers, key by key
    ros_node.spin_until(lambda: listener.models, message='a ~/model message')
    statuses = {status.name: {kv.key: kv.value for kv in status.values}
                for status in listener.models[-1].status}
    for method, model in found.items():
        values = statuses[f'identifier: {method}']
        assert float(values['k']) == model.k and float(values['tau']) == model.tau
        assert values['tau_definition'] == model.tau_definition

    # the experiment answered every sample and left 0 V; the CLI on the same data agrees
    efforts = [msg.effort[0] for msg in listener.samples]
    assert efforts[-1] == 0.0 and max(map(abs, efforts)) <= 2.5
    bag = listener.write_bag(tmp_path / 'listened')
    assert identify_cli.main([bag, '--output', str(tmp_path / 'cli'), '--no-figures']) == 0
    assert capsys.readouterr().out.split(';')[1:4] == message.split(';')[1:4]
    for method, model in models(tmp_path / 'cli').items():
        assert model.k == pytest.approx(found[method].k, rel=1e-9, abs=0.0)
        assert model.tau == pytest.approx(found[method].tau, rel=1e-9, abs=0.0)


def test_virtual_pms_models_predict_the_held_out_step(launch, ros_node, tmp_path):
    short = {'sine.start_frequency': 20.0}  # the lab program from 20 rad/s: 10 s shorter
    listener, output = run_lab(
        launch, ros_node, tmp_path, preset='virtual_pms', experiment=short,
        identifier={'identify_on_segment_end': True, 'write_figures': False})
    identify(ros_node, listener)
    for method, model in models(output).items():
        assert model.fit['validation']['fit_percent'] > 90.0, method
    # identified after each step and sine: the model was published during the run
    steps_and_sines = [p for p in Program.from_parameters(short).parts()
                       if p.kind in ('step', 'sine')]
    ros_node.spin_until(lambda: len(listener.models) >= len(steps_and_sines) // 2,
                        message='models published at segment ends')


def test_an_interrupted_experiment_closes_its_segment_and_leaves_zero_volts(launch, ros_node):
    listener = Listener(ros_node)
    process = launch('pms_ident', 'experiment', params={
        'sequence': ['step'], 'initial_rest': 0.05, 'step.amplitudes': [1.0],
        'step.hold': 1000.0, 'step.both_signs': False})
    # a watchdog that never trips and a driver that keeps stepping without an answer:
    # only the experiment's own last command can bring the input back to 0 V
    launch('pms_driver', 'driver', params={
        'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': RATE, 'command_timeout': 10.0,
        'lockstep_subscribers': 2, 'lockstep_timeout': 0.02})
    # two samples at 1 V: the second is the answer to a sample after the step began, so
    # the experiment has seen the segment running (an end mark needs a sample after start);
    # and the step's start mark here: the marks reader has matched the experiment's writer,
    # which is gone (with its transient-local history) once the experiment has exited
    ros_node.spin_until(lambda: len(listener.samples) > 100
                        and [m.effort[0] for m in listener.samples[-2:]] == [1.0, 1.0]
                        and any(m.event == 'start' and m.segment.index == 1
                                for m in listener.decoded_marks()),
                        message='the 1 V step and its start mark')
    process.process.send_signal(signal.SIGINT)
    assert process.wait(timeout=30.0) == 0  # a clean stop, as launch expects
    count = len(listener.samples)
    ros_node.spin_until(lambda: any(msg.effort[0] == 0.0 for msg in listener.samples[count:]),
                        message='0 V after the interruption')
    ros_node.spin_until(lambda: any(m.event == 'end' and m.segment.index == 1
                                    for m in listener.decoded_marks()),
                        message='the end mark of the interrupted step')
    (end,) = [m for m in listener.decoded_marks() if m.event == 'end' and m.segment.index == 1]
    assert end.segment.kind == 'step' and not end.completed
    assert 'interrupted in segment 2 of 4' in process.log_path.read_text()


@pytest.mark.parametrize('params, words', [
    ({'step.amplitudes': [0.5, 3.0]}, 'step.amplitudes'),
    ({'step.hold': 1}, 'step.hold'),
    ({'program_file': '/nonexistent/program.yaml'}, 'cannot read program file'),
], ids=['amplitude-beyond-the-dac', 'integer-for-a-double', 'missing-file'])
def test_a_bad_program_stops_the_experiment_with_one_line(launch, params, words):
    process = launch('pms_ident', 'experiment', params=params)
    assert process.wait(timeout=30.0) == 1
    text = process.log_path.read_text()
    assert words in text and 'Traceback' not in text


def test_identification_through_the_serial_bridge_finds_the_emulated_motor(
        launch, ros_node, tmp_path):
    """Experiment and identifier in realtime against the serial backend at 500 Hz.

    The bridge emulated on a pty with the ideal plant: every method finds k within 2 % of
    Table 1, the step methods its dominant time constant within 2 % (log-slope) and 4 %
    (least squares with a delay; the fitted delays take the electrical pole and the
    realtime latency).
    """
    # the emulator stands in for the rig's microcontroller, which the host's SCHED_FIFO
    # driver and experiment cannot starve: at normal priority it missed samples in CI
    emulator = Emulator(tmp_path, '--preset', 'ideal', '--realtime-priority', '60')
    try:
        listener = Listener(ros_node)
        output = tmp_path / 'identifier'
        launch('pms_ident', 'identifier', params={'output_dir': str(output),
                                                  'write_figures': False})
        launch('pms_driver', 'driver', params={
            'backend': 'serial', 'serial.port': str(emulator.link), 'rate_hz': 500.0})
        experiment = {'program_file': str(LAB_PROGRAM), 'sine.start_frequency': 20.0}
        process = launch('pms_ident', 'experiment', params=experiment)
        ros_node.spin_until(lambda: process.poll() is not None, timeout=120.0,
                            message='the experiment to finish')
        assert process.poll() == 0, process.log_path.read_text()[-2000:]
        program = Program.from_parameters({**load_program(LAB_PROGRAM).to_parameters(),
                                           'sine.start_frequency': 20.0})
        listener.wait_for_the_end(program)
        # the identifier has seen every sample the listener has (and those before it joined)
        client = ros_node.node.create_client(Trigger, '/identifier/identify')
        response = ros_node.call(client, Trigger.Request(), timeout=60.0)
    finally:
        emulator.stop()
    assert response.success, response.message
    print(f'\nserial bridge, 500 Hz realtime, ideal plant: {response.message}')
    found = models(output)
    for method, model in found.items():
        assert model.k == pytest.approx(K_TABLE_1, rel=0.02), method
    assert found['step'].tau == pytest.approx(TAU_DOMINANT, rel=0.02)
    # the fitted delay and tau of step_nonlinear share the realtime latency between them:
    # 10.18-10.40 ms seen over 8 runs on our 2-core machine, and 10.48 ms (delay 1.44 ms) on
    # a day when its realtime commands came late 2-6 % of the time (bench_driver), so
    # within 4 %
    assert found['step_nonlinear'].tau == pytest.approx(TAU_DOMINANT, rel=0.04)
    # the Bode fit's tau varies more in realtime (10.16-10.41 ms seen): the lockstep range
    assert TAU_RANGE[0] < found['frequency'].tau < TAU_RANGE[1]


def test_the_program_waits_for_a_reader_of_what_it_drives(launch, ros_node):
    """No program runs into the void.

    Until something subscribes the experiment's target (here velocity_setpoint, no
    controller yet) the experiment does not even read the samples and no segment starts;
    once a reader appears it is sent 0 until it has acknowledged one, then the program
    starts from its first segment.
    """
    node = ros_node.node
    marks = []
    node.create_subscription(String, SEGMENTS_TOPIC, marks.append, SEGMENTS_QOS)
    samples = node.create_publisher(JointState, interface.JOINT_STATES, interface.SAMPLE_QOS)
    count = [0]

    def publish_sample():
        stamp_ns = count[0] * 2_000_000  # 500 Hz sample instants
        count[0] += 1
        samples.publish(interface.joint_state_message(
            Sample(stamp_ns * 1e-9, 0.0, 0.0, 0.0), stamp_ns=stamp_ns))

    process = launch('pms_ident', 'experiment', params={
        'target': interface.VELOCITY_SETPOINT, 'sequence': ['step'], 'initial_rest': 0.0,
        'step.amplitudes': [10.0], 'step.both_signs': False})
    node.create_timer(0.002, publish_sample)
    ros_node.spin_until(lambda: 'waiting for a subscriber of /velocity_setpoint'
                        in process.log_path.read_text(), message='the experiment waiting')
    # this probe is the only possible reader: nothing can have started yet
    assert not marks
    assert 'experiment' not in {info.node_name for info in
                                node.get_subscriptions_info_by_topic(interface.JOINT_STATES)}
    received = []
    node.create_subscription(Float64, interface.VELOCITY_SETPOINT,
                             lambda msg: received.append(msg.data), interface.COMMAND_QOS)
    ros_node.spin_until(lambda: marks, message='the first segment mark')
    first = decode_mark(marks[0].data)
    assert first.event == 'start' and first.segment.index == 0
    assert 'every reader of /velocity_setpoint is matched (1)' in process.log_path.read_text()
    # 0 until the probe had acknowledged one, then the step from the program's first sample
    ros_node.spin_until(lambda: 10.0 in received, message='the step on velocity_setpoint')
    assert received[0] == 0.0
    assert set(received[:received.index(10.0)]) == {0.0}
