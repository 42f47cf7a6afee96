"""System tests of crash-proof recording: a SIGKILLed recorder, bag-repair, a write error.

Real processes on a private domain: the installed recorder, the lockstep driver and the
commander answering it, checked against what a listener (the probe) saw, and through
rosbags and mcap's seeking reader, which refuse a bag that was not closed.
"""

import resource
import subprocess

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from pms_driver.processes import executable_path
from pms_ident.bag import BagReader
from pms_ident.errors import BagRecoveryWarning
from test_record_play import (  # noqa: F401 (commander is a fixture)
    PROBE_QOS, RawTopic, commander, driver_params, read_bag, stop, wait_for_exit,
    wait_until_subscribed)

#: The most a crash may lose [s] (the recorder's default chunk duration is 0.2 s).
CHUNK_DURATION = 0.25
#: Driver sample rate [Hz] and period [ns].
RATE = 1000.0
PERIOD_NS = round(1e9 / RATE)
#: File size limit of the recorder process in the write-error test [bytes]; above the
#: Fast DDS shared-memory segment (about 540 KiB) the process also creates.
FILE_SIZE_LIMIT = 2 * 1024 * 1024
#: Payload of the messages that fill the bag in the write-error test [bytes].
FILLER = 50_000


def _stamp_ns(msg):
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _repair(bag):
    """Run the installed bag-repair on ``bag``; return its stdout."""
    done = subprocess.run([str(executable_path('pms_ident', 'bag-repair')), str(bag)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ''
    return done.stdout


def _rosbags_messages(bag):
    with RosbagsReader(bag) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def _seeking_messages(mcap):
    with open(mcap, 'rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        rows = [(c.topic, m.log_time, m.data) for _, c, m in
                reader.iter_messages(log_time_order=True)]
    assert summary.statistics.message_count == len(rows)
    return rows


@pytest.mark.usefixtures('commander')
def test_sigkilled_recorder_loses_at_most_a_chunk_duration_and_bag_repair_mends_it(
        launch, ros_node, tmp_path, request):
    bag = tmp_path / 'killed'
    states = RawTopic(ros_node, JointState, '/joint_states', PROBE_QOS)
    # use_sim_time: log time is the driver's sample time, so the chunk duration is in the
    # unit of the stamps compared below (lockstep runs as fast as the loop answers)
    recorder = launch('pms_ident', 'recorder', params={'output': str(bag),
                                                       'use_sim_time': True})
    wait_until_subscribed(ros_node, 'recorder', '/voltage_command')
    driver = launch('pms_driver', 'driver', params=driver_params(rate_hz=RATE))
    states.wait_for(3000)
    seen = list(states.messages)  # what the listener saw up to the kill
    recorder.kill()
    stop(request.getfixturevalue('commander'))
    assert driver.stop() == 0

    with pytest.warns(BagRecoveryWarning):
        with BagReader(bag) as reader:
            assert not reader.info.complete
            recovered = list(reader.messages())
    samples = [m for m in recovered if m.topic == '/joint_states']
    assert [m.data for m in samples] == [bytes(raw) for raw in seen[:len(samples)]]
    last_seen = _stamp_ns(deserialize_message(seen[-1], JointState))
    last_kept = _stamp_ns(deserialize_message(samples[-1].data, JointState))
    print(f'listener saw up to {last_seen / 1e9:.3f} s, the bag keeps up to '
          f'{last_kept / 1e9:.3f} s: {(last_seen - last_kept) / 1e6:.0f} ms lost')
    assert last_seen - last_kept <= CHUNK_DURATION * 1e9, (last_seen, last_kept)

    # metadata.yaml, rewritten as chunks are written: within one chunk of the truth
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    kept_end = recovered[-1].log_time_ns
    assert info['starting_time']['nanoseconds_since_epoch'] == recovered[0].log_time_ns
    meta_end = info['starting_time']['nanoseconds_since_epoch'] + info['duration']['nanoseconds']
    print(f'metadata.yaml: {info["message_count"]} messages, the file {len(recovered)}; '
          f'its end {(kept_end - meta_end) / 1e6:.0f} ms behind')
    assert 0 <= kept_end - meta_end <= CHUNK_DURATION * 1e9
    topic_counts = {t['topic_metadata']['name']: t['message_count']
                    for t in info['topics_with_message_count']}
    assert 0 < topic_counts['/joint_states'] <= len(samples)
    assert len(samples) - topic_counts['/joint_states'] <= CHUNK_DURATION * RATE
    assert info['message_count'] == sum(topic_counts.values())

    original = (bag / 'killed_0.mcap').read_bytes()
    assert 'repaired' in _repair(bag)
    assert (bag / 'killed_0.mcap.orig').read_bytes() == original
    expected = [(m.topic, m.log_time_ns, m.data) for m in recovered]
    assert _rosbags_messages(bag) == expected
    assert _seeking_messages(bag / 'killed_0.mcap') == expected
    repaired_info, _ = read_bag(bag)  # complete now: no recovery warning
    assert repaired_info.message_count == len(recovered)


def test_recorder_stops_on_a_write_error_with_one_line_and_a_complete_bag(
        launch, ros_node, tmp_path):
    bag = tmp_path / 'full'
    publisher = ros_node.node.create_publisher(String, '/filler', PROBE_QOS)
    recorder = launch('pms_ident', 'recorder', params={'output': str(bag),
                                                       'topics': ['/filler']})
    # the kernel refuses writes past the limit with EFBIG (Python ignores SIGXFSZ)
    resource.prlimit(recorder.pid, resource.RLIMIT_FSIZE, (FILE_SIZE_LIMIT, FILE_SIZE_LIMIT))
    wait_until_subscribed(ros_node, 'recorder', '/filler')
    sent = []

    def publish_until_exit():
        if recorder.poll() is None and len(sent) < 2 * FILE_SIZE_LIMIT // FILLER:
            sent.append(String(data=f'{len(sent):06d}' + 'x' * FILLER))
            publisher.publish(sent[-1])
        return recorder.poll() is not None

    ros_node.spin_until(publish_until_exit, timeout=120, message='the recorder to exit')
    assert recorder.stop() == 1
    log = recorder.log_path.read_text()
    errors = [line for line in log.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'File too large' in errors[0] and str(bag) in errors[0], log
    assert 'Traceback' not in log
    print(errors[0])

    info, by_topic = read_bag(bag)  # complete: no recovery warning
    kept = by_topic['/filler']
    assert 0 < len(kept) < len(sent)
    assert f'complete bag with {len(kept)} of the' in errors[0]
    assert [deserialize_message(m.data, String).data for m in kept] == [
        msg.data for msg in sent[:len(kept)]]
    assert len(_rosbags_messages(bag)) == len(kept)
    assert len(_seeking_messages(bag / 'full_0.mcap')) == len(kept)
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())
    assert metadata['rosbag2_bagfile_information']['message_count'] == len(kept)
    assert np.all(np.diff([m.log_time_ns for m in kept]) >= 0)
