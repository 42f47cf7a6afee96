"""System tests of ``pms_ident recorder`` and ``pms_ident player``: real processes.

On a private domain, checked through the bags they write and the topics they publish.
"""

import os
import runpy
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from conftest import SHARED
from pms_driver import interface
from pms_ident.bag import BagReader
from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
from pms_ident.errors import BagRecoveryWarning

COMMANDER = Path(__file__).with_name('commander.py')
REC_JS = SHARED / 'data' / 'rosbag2-jazzy-reference' / 'rec_js'
#: Driver sample rate of the lockstep runs [Hz].
LOCKSTEP_RATE = 500.0
#: Timing preservation the issue asks for, at rate 1 [ns].
TIMING_TOLERANCE_NS = 1_000_000
#: Reliable, keep last 10000: a probe subscription that may fall behind without losing any
#: message it was sent (the probe spins a Python executor on a machine others load too).
PROBE_QOS = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
#: Bytes of an MCAP Message record around its payload (opcode, length, fields).
MESSAGE_RECORD_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


class RawTopic:
    """The serialized messages a probe subscription receives, in arrival order."""

    def __init__(self, probe, msg_type, topic, qos):
        self.probe = probe
        self.messages = []
        self._sub = probe.node.create_subscription(msg_type, topic, self.messages.append, qos,
                                                   raw=True)

    def wait_for(self, count, *, timeout=60.0):
        self.probe.spin_until(lambda: len(self.messages) >= count, timeout=timeout,
                              message=f'{count} messages on {self._sub.topic_name}')

    def close(self):
        self.probe.node.destroy_subscription(self._sub)


@pytest.fixture
def commander(ros_env):
    """test/commander.py answering every sample with the 'steps' pattern; stopped at the end."""
    process = subprocess.Popen([sys.executable, str(COMMANDER), '--pattern', 'steps'],
                               env=ros_env, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == 'commander: ready'
        yield process
    finally:
        stop(process)


def stop(process):
    """SIGINT a Popen and wait for it (SIGKILL after 10 s)."""
    if process.poll() is None:
        process.send_signal(2)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def wait_until_subscribed(probe, node_name, topic):
    """Spin until node ``node_name`` has a subscription on ``topic`` in the graph."""
    probe.spin_until(
        lambda: any(info.node_name == node_name
                    for info in probe.node.get_subscriptions_info_by_topic(topic)),
        message=f'{node_name} subscribed to {topic}')


def wait_for_exit(probe, process, *, timeout=60.0):
    """Spin the probe until ``process`` exits by itself; return its exit code."""
    probe.spin_until(lambda: process.poll() is not None, timeout=timeout,
                     message=f'{process.name} to exit')
    return process.stop()


def read_bag(path):
    """Return (info, {topic: [BagMessage, ...]}) of a bag that must read without repair."""
    with warnings.catch_warnings():
        warnings.simplefilter('error', BagRecoveryWarning)
        with BagReader(path) as bag:
            messages = list(bag.messages())
            info = bag.info
    by_topic = {topic.name: [m for m in messages if m.topic == topic.name]
                for topic in info.topics}
    return info, by_topic


def key_paths(node, prefix=()):
    """Every key path of a YAML tree in document order (lists: their first item)."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from key_paths(value, prefix + (key,))
    elif isinstance(node, list) and node:
        yield from key_paths(node[0], prefix + ('-',))


def driver_params(**overrides):
    params = {'time_mode': 'lockstep', 'preset': 'ideal', 'rate_hz': LOCKSTEP_RATE,
              'lockstep_timeout': 60.0, 'lockstep_subscribers': 3}
    params.update(overrides)
    return params


def run_lockstep(launch, probe, recorder_params, *, samples):
    """Record a lockstep run, the commander fixture answering.

    Start the recorder, then the driver once the recorder listens to voltage_command; the
    driver waits for its 3 joint_states subscribers (commander, recorder, probe). Returns
    the probe's joint_states and the running recorder and driver once ``samples`` of them
    arrived.
    """
    states = RawTopic(probe, JointState, '/joint_states', PROBE_QOS)
    recorder = launch('pms_ident', 'recorder', **recorder_params)
    wait_until_subscribed(probe, 'recorder', '/voltage_command')
    driver = launch('pms_driver', 'driver', params=driver_params())
    states.wait_for(samples)
    return states, recorder, driver


def test_recorded_lockstep_run_holds_every_message_as_jazzy_writes_it(
        launch, commander, ros_node, tmp_path):
    bag = tmp_path / 'run'
    param_file = tmp_path / 'recorder.yaml'
    param_file.write_text(yaml.safe_dump({'recorder': {'ros__parameters': {
        'output': str(bag), 'custom_data': 'program: steps\nrate_hz: 500.0\n'}}}))
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    states, recorder, driver = run_lockstep(
        launch, ros_node, {'param_files': [param_file]}, samples=1000)
    published = published_once_commander_stops(ros_node, commander, diagnostics)
    states.wait_for(published)
    assert driver.stop() == 0
    assert recorder.stop() == 0

    info, by_topic = read_bag(bag)
    assert sorted(by_topic) == ['/joint_states', '/voltage_command']
    assert [m.data for m in by_topic['/joint_states']] == states.messages
    assert len(states.messages) == published
    # sample k + 1 answers command k: the commander may have answered the last one too
    answered = len(by_topic['/voltage_command'])
    assert published - 1 <= answered <= published
    assert all(m.log_time_ns >= m.publish_time_ns > 0 for m in by_topic['/joint_states'])
    assert info.custom_data == {'program': 'steps', 'rate_hz': '500.0'}
    assert 'closed: ' in recorder.log_path.read_text()

    # metadata.yaml: every field of a Jazzy v9 bag, in Jazzy's order
    ours = yaml.safe_load((bag / 'metadata.yaml').read_text())
    reference = yaml.safe_load((REC_JS / 'metadata.yaml').read_text())
    # (the reference has no custom data: the keys inside ours are the program's)
    assert [path for path in key_paths(ours) if path[1:2] != ('custom_data',) or
            len(path) == 2] == list(key_paths(reference))
    topics = {entry['topic_metadata']['name']: entry['topic_metadata']
              for entry in ours['rosbag2_bagfile_information']['topics_with_message_count']}
    (ref_topic,) = reference['rosbag2_bagfile_information']['topics_with_message_count']
    for key in ('type', 'offered_qos_profiles', 'type_description_hash'):
        assert topics['/joint_states'][key] == ref_topic['topic_metadata'][key]

    # both independent readers decode every payload
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=typestore) as reader:
        decoded = [(c.topic, reader.deserialize(raw, c.msgtype))
                   for c, _, raw in reader.messages()]
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
              for topic, m in decoded if topic == '/joint_states']
    period_ns = round(1e9 / LOCKSTEP_RATE)
    assert stamps == [k * period_ns for k in range(published)]  # no sample missing
    with open(bag / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        rows = [(channel.topic, schema.encoding, channel.message_encoding, message)
                for schema, channel, _, message in reader.iter_decoded_messages()]
    assert {(topic, encoding, message) for topic, encoding, message, _ in rows} == {
        ('/joint_states', 'ros2msg', 'cdr'), ('/voltage_command', 'ros2msg', 'cdr')}
    volts = [m.data for topic, _, _, m in rows if topic == '/voltage_command']
    assert np.array_equal(volts, [m.data for topic, m in decoded if topic == '/voltage_command'],
                          equal_nan=True)
    script = runpy.run_path(str(COMMANDER))['scripted_voltage']  # what the commander sent
    assert np.array_equal(volts, [script(k, pattern='steps', voltage=1.0)
                                  for k in range(answered)], equal_nan=True)


#: Samples the driver publishes while the recorder is stopped: ten times the old writer
#: history (100), half the present one (2000).
HELD_OFF_SAMPLES = 1000


def test_a_recorder_the_machine_holds_off_loses_no_sample(launch, commander, ros_node,
                                                          tmp_path):
    """A recorder stopped (SIGSTOP) as a loaded laptop may: the writer's history repairs it."""
    bag = tmp_path / 'held_off'
    diagnostics = []
    ros_node.node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    states, recorder, driver = run_lockstep(launch, ros_node, {'params': {'output': str(bag)}},
                                            samples=200)
    os.kill(recorder.pid, signal.SIGSTOP)
    try:  # the lockstep loop does not wait for the recorder: it runs on without it
        states.wait_for(len(states.messages) + HELD_OFF_SAMPLES)
    finally:
        os.kill(recorder.pid, signal.SIGCONT)
    states.wait_for(len(states.messages) + 200)
    published = published_once_commander_stops(ros_node, commander, diagnostics)
    assert driver.stop() == 0
    assert recorder.stop() == 0
    _, by_topic = read_bag(bag)
    period_ns = round(1e9 / LOCKSTEP_RATE)
    stamps = [_stamp_ns(deserialize_message(m.data, JointState))
              for m in by_topic['/joint_states']]
    assert stamps == [k * period_ns for k in range(published)]


def published_once_commander_stops(probe, commander, diagnostics):
    """Stop the commander; return how many samples the lockstep driver published in all.

    Without commands the lockstep driver stands still (lockstep_timeout 60 s): the first
    diagnostics it publishes afterwards (into ``diagnostics``) give the count.
    """
    stop(commander)
    stopped_ns = time.time_ns()
    probe.spin_until(lambda: diagnostics and _stamp_ns(diagnostics[-1]) > stopped_ns,
                     message='driver diagnostics after the commander stopped')
    return int(_diagnostic_values(diagnostics[-1])['samples'])


def _stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _diagnostic_values(msg):
    return {kv.key: kv.value for kv in msg.status[0].values}


def test_record_play_record_keeps_payloads_order_and_timing(launch, ros_node, tmp_path):
    first, second = tmp_path / 'first', tmp_path / 'second'
    topics = ['joint_states', '/diagnostics']
    states = RawTopic(ros_node, JointState, '/joint_states', PROBE_QOS)
    recorder = launch('pms_ident', 'recorder', params={'output': str(first), 'topics': topics})
    driver = launch('pms_driver', 'driver', params={'time_mode': 'realtime', 'rate_hz': 1000.0,
                                                    'preset': 'ideal'})
    wait_until_subscribed(ros_node, 'recorder', '/joint_states')
    states.wait_for(len(states.messages) + 2000)  # 2 s recorded
    assert driver.stop() == 0
    assert recorder.stop() == 0
    states.close()  # the replay below waits for its one subscriber, the second recorder

    recorder = launch('pms_ident', 'recorder', params={'output': str(second), 'topics': topics})
    player = launch('pms_ident', 'player', params={'bag': str(first), 'wait_for_subscribers': 1})
    assert wait_for_exit(ros_node, player) == 0
    assert recorder.stop() == 0

    _, original = read_bag(first)
    _, replayed = read_bag(second)
    assert sorted(replayed) == sorted(original) == ['/diagnostics', '/joint_states']
    for topic, messages in original.items():  # DDS orders each topic, not across topics
        assert [m.data for m in replayed[topic]] == [m.data for m in messages], topic
    # Inter-arrival times of the second recording against the first, both as the recorders
    # logged them (reception times). Each interval holds the jitter of two recordings and
    # of the player; an occasional CPU stall on a loaded machine shows in the maximum.
    before = np.diff([m.log_time_ns for m in original['/joint_states']])
    after = np.diff([m.log_time_ns for m in replayed['/joint_states']])
    error = np.abs(after - before)
    drift = np.abs(np.cumsum(after - before))
    figures = (f'|interval error| median {np.median(error) / 1e3:.1f} us, 99th percentile '
               f'{np.percentile(error, 99) / 1e3:.1f} us, max {error.max() / 1e3:.1f} us; '
               f'drift median {np.median(drift) / 1e3:.1f} us, max {drift.max() / 1e3:.1f} us')
    print(figures)
    # the median is the player's timing; the tails are the machine's load (a full test
    # run on 2 cores stalls single intervals by up to 0.3 s), reported, not asserted
    assert np.median(error) < TIMING_TOLERANCE_NS, figures


@pytest.mark.parametrize('player_params', [
    {'clock_per_message': True},
    {'clock': 200.0, 'rate': 2.0},
], ids=['clock-per-message', 'clock-200Hz-rate2'])
def test_a_sim_time_node_follows_the_player_clock(launch, ros_node, tmp_path, player_params):
    import rclpy

    recording = synthetic_joint_states(samples=300)
    log_times = recording.log_time_ns.tolist()
    write_joint_state_bag(tmp_path / 'bag', recording)
    sim = rclpy.create_node('sim_time_probe', context=ros_node.node.context,
                            parameter_overrides=[Parameter('use_sim_time', value=True)])
    ros_node.executor.add_node(sim)
    readings = []  # the sim node's clock each time it gets a sample [ns]
    sim.create_subscription(JointState, '/joint_states',
                            lambda _: readings.append(sim.get_clock().now().nanoseconds),
                            PROBE_QOS)
    clocks = []
    ros_node.node.create_subscription(
        Clock, '/clock', lambda msg: clocks.append(msg.clock.sec * 10**9 + msg.clock.nanosec),
        interface.CLOCK_QOS)
    player = launch('pms_ident', 'player', params={
        'bag': str(tmp_path / 'bag'), 'wait_for_subscribers': 1, **player_params})
    assert wait_for_exit(ros_node, player) == 0
    ros_node.spin_until(lambda: len(readings) == len(log_times), message='every sample')
    try:
        assert sim.get_clock().ros_time_is_active
        assert clocks == sorted(clocks) and clocks
        assert readings == sorted(readings)
        assert log_times[0] <= min(clocks) and max(clocks) <= log_times[-1]
        if player_params.get('clock_per_message'):
            assert set(clocks) <= set(log_times)  # each message's own log time
            ros_node.spin_until(lambda: sim.get_clock().now().nanoseconds == log_times[-1],
                                message='the sim clock at the last log time')
        else:
            ros_node.spin_until(lambda: sim.get_clock().now().nanoseconds == clocks[-1],
                                message='the sim clock at the last /clock')
        # the first samples may come before any /clock (sim time 0); the last one not
        assert log_times[0] <= readings[-1] <= log_times[-1]
    finally:
        ros_node.executor.remove_node(sim)
        sim.destroy_node()


def test_killed_recorder_leaves_a_bag_read_up_to_its_last_chunk(
        launch, commander, ros_node, tmp_path):
    bag, chunk_size = tmp_path / 'killed', 4096
    states, recorder, driver = run_lockstep(
        launch, ros_node, {'params': {'output': str(bag), 'chunk_size': chunk_size}},
        samples=1)
    mcap = bag / 'killed_0.mcap'
    # The file grows by whole chunks (each flushed with its indexes): past 4 chunk sizes it
    # holds at least 3, the first with the schemas, two with messages only.
    ros_node.spin_until(lambda: mcap.stat().st_size > 4 * chunk_size,
                        message='three chunks written')
    recorder.kill()
    stop(commander)
    assert driver.stop() == 0
    with pytest.warns(BagRecoveryWarning):
        with BagReader(bag) as reader:
            assert not reader.info.complete
            recovered = [m.data for m in reader.messages(topics=['/joint_states'])]
    # a sample and its command take two message records, the command's the smaller
    pair_bytes = 2 * (MESSAGE_RECORD_OVERHEAD + len(states.messages[0]))
    assert len(recovered) >= 2 * chunk_size // pair_bytes
    # every sample up to the last complete chunk, in order, none missing
    states.wait_for(len(recovered))
    assert recovered == states.messages[:len(recovered)]


def _missing(tmp):
    return tmp / 'missing'


def _empty_directory(tmp):
    (tmp / 'empty').mkdir()
    return tmp / 'empty'


def _empty_mcap(tmp):
    (tmp / 'empty.mcap').write_bytes(b'')
    return tmp / 'empty.mcap'


def _text_file(tmp):
    (tmp / 'notes.txt').write_text('not a bag\n')
    return tmp / 'notes.txt'


def _truncated_header(tmp):
    """Return the reference bag's MCAP file cut inside its header record."""
    (tmp / 'cut.mcap').write_bytes((REC_JS / 'rec_js_0.mcap').read_bytes()[:20])
    return tmp / 'cut.mcap'


def _non_utf8_metadata(tmp):
    """Return the reference bag with a byte in its metadata.yaml that is not UTF-8."""
    (tmp / 'latin1').mkdir()
    (tmp / 'latin1' / 'rec_js_0.mcap').write_bytes((REC_JS / 'rec_js_0.mcap').read_bytes())
    (tmp / 'latin1' / 'metadata.yaml').write_bytes(
        (REC_JS / 'metadata.yaml').read_bytes().replace(b'jazzy', b'jazz\xff'))
    return tmp / 'latin1'


def _no_messages(tmp):
    write_joint_state_bag(tmp / 'silent', synthetic_joint_states(samples=0))
    return tmp / 'silent'


@pytest.mark.parametrize('make_path', [
    _missing, _empty_directory, _empty_mcap, _text_file, _truncated_header, _non_utf8_metadata,
    _no_messages,
], ids=['missing', 'empty-directory', 'empty-mcap', 'text-file', 'truncated-header',
        'non-utf8-metadata', 'no-messages'])
def test_player_refuses_a_bad_bag_with_one_line_and_exit_code_1(
        launch, ros_node, tmp_path, make_path):
    path = make_path(tmp_path)
    player = launch('pms_ident', 'player', params={'bag': str(path)})
    assert wait_for_exit(ros_node, player) == 1
    log = player.log_path.read_text()
    errors = [line for line in log.splitlines() if line.startswith('error: ')]
    assert len(errors) == 1 and path.name in errors[0], log
    assert 'Traceback' not in log


def test_player_plays_a_jazzy_bag_remapped_after_resume(launch, ros_node):
    with BagReader(REC_JS) as bag:
        expected = [m.data for m in bag.messages()]
    replayed = RawTopic(ros_node, JointState, '/replayed', PROBE_QOS)
    player = launch('pms_ident', 'player', params={
        'bag': str(REC_JS), 'start_paused': True, 'wait_for_subscribers': 1},
        remap={'/joint_states': '/replayed'})
    pause = ros_node.node.create_client(Trigger, '/player/pause')
    resume = ros_node.node.create_client(Trigger, '/player/resume')
    response = ros_node.call(pause, Trigger.Request())
    assert (response.success, response.message) == (False, 'already paused')
    assert ros_node.call(resume, Trigger.Request()).success
    assert wait_for_exit(ros_node, player) == 0
    replayed.wait_for(len(expected))
    assert len(expected) == 99
    assert replayed.messages == expected


def test_player_loops_a_selected_topic_from_an_offset(launch, ros_node):
    offset_ns = 500_000_000
    with BagReader(REC_JS) as bag:
        start = bag.info.start_ns
        expected = [m.data for m in bag.messages() if m.log_time_ns >= start + offset_ns]
    replayed = RawTopic(ros_node, JointState, '/joint_states', PROBE_QOS)
    player = launch('pms_ident', 'player', params={
        'bag': str(REC_JS), 'topics': ['joint_states'], 'start_offset': offset_ns * 1e-9,
        'loop': True, 'rate': 4.0, 'wait_for_subscribers': 1})
    replayed.wait_for(2 * len(expected))
    assert player.stop() == 0
    assert 0 < len(expected) < 99
    assert replayed.messages[:2 * len(expected)] == expected + expected
