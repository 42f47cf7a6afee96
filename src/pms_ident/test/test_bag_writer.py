"""BagWriter output against Jazzy's reference bag and three independent readers."""

import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from pms_ident.bag.joint_states import JOINT_STATE_TYPE
from pms_ident.bag.mcap_file import DEFAULT_CHUNK_SIZE
from pms_ident.bag.metadata import INFINITE_NS, make_qos_profile
from pms_ident.bag.reader import BagReader
from pms_ident.bag.synthetic import joint_state_cdr, synthetic_joint_states, write_joint_state_bag
from pms_ident.bag.writer import LIBRARY, BagWriter
from pms_ident.errors import BagError, BagRecoveryWarning

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'
REC_JS = REFERENCE / 'rec_js'
# The reference recording: 99 JointState messages in one chunk.
SAMPLES = 99
# Bytes of an MCAP Message record around its payload (opcode, length, fields).
MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


@pytest.fixture(name='states')
def fixture_states():
    return synthetic_joint_states(samples=SAMPLES)


@pytest.fixture(name='bag')
def fixture_bag(tmp_path, states):
    path = tmp_path / 'run1'
    write_joint_state_bag(path, states)
    return path


def _key_paths(node, prefix=()):
    """Every key path of a YAML tree in document order (lists: their first item)."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from _key_paths(value, prefix + (key,))
    elif isinstance(node, list) and node:
        yield from _key_paths(node[0], prefix + ('-',))


def _records(path):
    """Top-level record types, a chunk's content in brackets, runs of messages merged."""
    names = []
    with open(path, 'rb') as stream:
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk):
                inner = [type(r).__name__ for r in breakup_chunk(record)]
                names.append(('Chunk', tuple(dict.fromkeys(inner))))
            else:
                names.append(type(record).__name__)
    return names


def _summary_crc_ok(data):
    footer = len(data) - 8 - 29
    opcode, _, summary_start, _, crc = struct.unpack_from('<BQQQI', data, footer)
    assert opcode == 0x02
    return zlib.crc32(data[summary_start:footer + 25]) == crc


def test_metadata_file_has_the_reference_keys_in_order(bag):
    ours = yaml.safe_load((bag / 'metadata.yaml').read_text())
    reference = yaml.safe_load((REC_JS / 'metadata.yaml').read_text())
    assert list(_key_paths(ours)) == list(_key_paths(reference))


def test_metadata_file_values(bag, states):
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    start, end = int(states.log_time_ns[0]), int(states.log_time_ns[-1])
    assert info['message_count'] == SAMPLES
    assert info['starting_time']['nanoseconds_since_epoch'] == start
    assert info['duration']['nanoseconds'] == end - start
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['files'][0]['message_count'] == SAMPLES
    (topic,) = info['topics_with_message_count']
    assert topic['message_count'] == SAMPLES
    assert topic['topic_metadata']['offered_qos_profiles'] == [make_qos_profile()]
    assert info['ros_distro'] == 'jazzy'
    assert info['custom_data'] is None


def test_mcap_record_layout_equals_the_reference(bag):
    assert _records(bag / 'run1_0.mcap') == _records(REC_JS / 'rec_js_0.mcap')


def _header_and_summary(path):
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        return reader.get_header(), reader.get_summary()


def test_header_channel_and_schema_match_the_reference(bag):
    header, ours = _header_and_summary(bag / 'run1_0.mcap')
    ref_header, reference = _header_and_summary(REC_JS / 'rec_js_0.mcap')
    assert header.profile == ref_header.profile == 'ros2'
    assert header.library == LIBRARY
    (channel,), (ref_channel,) = ours.channels.values(), reference.channels.values()
    assert list(channel.metadata) == list(ref_channel.metadata)
    assert channel.metadata == ref_channel.metadata
    assert channel.message_encoding == ref_channel.message_encoding == 'cdr'
    (schema,), (ref_schema,) = ours.schemas.values(), reference.schemas.values()
    assert (schema.name, schema.encoding, schema.data) == (
        ref_schema.name, ref_schema.encoding, ref_schema.data)


def test_chunks_use_the_reference_options_and_default_chunk_size(tmp_path):
    states = synthetic_joint_states(samples=3 * DEFAULT_CHUNK_SIZE // 100)
    write_joint_state_bag(tmp_path / 'long', states)
    with open(tmp_path / 'long' / 'long_0.mcap', 'rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    with open(REC_JS / 'rec_js_0.mcap', 'rb') as stream:
        (reference,) = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 3
    assert {c.compression for c in chunks} == {reference.compression} == {''}
    record = MESSAGE_OVERHEAD + len(joint_state_cdr(stamp_ns=0, position=0, velocity=0, effort=0))
    for chunk in chunks[:-1]:
        assert DEFAULT_CHUNK_SIZE <= chunk.uncompressed_size < DEFAULT_CHUNK_SIZE + record
    assert chunks[-1].uncompressed_size < DEFAULT_CHUNK_SIZE


def test_chunks_carry_no_crc_and_the_summary_crc_is_valid(bag):
    for path in (bag / 'run1_0.mcap', REC_JS / 'rec_js_0.mcap'):
        with open(path, 'rb') as stream:
            chunks = [r for r in StreamReader(stream, emit_chunks=True).records
                      if isinstance(r, Chunk)]
        assert [c.uncompressed_crc for c in chunks] == [0]
        assert _summary_crc_ok(path.read_bytes())


def test_summary_crc_check_detects_a_flipped_byte(bag):
    data = bytearray((bag / 'run1_0.mcap').read_bytes())
    data[-60] ^= 0x01
    assert not _summary_crc_ok(bytes(data))


def test_our_reader_returns_log_and_publish_times(bag, states):
    with BagReader(bag) as reader:
        messages = list(reader.messages())
    assert [m.log_time_ns for m in messages] == states.log_time_ns.tolist()
    assert [m.publish_time_ns for m in messages] == states.stamp_ns.tolist()
    assert {m.topic for m in messages} == {'/joint_states'}


def test_rosbags_anyreader_reads_the_bag(bag, states):
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        (connection,) = reader.connections
        assert (connection.topic, connection.msgtype, connection.msgcount) == (
            '/joint_states', JOINT_STATE_TYPE, SAMPLES)
        rows = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]
    assert [t for t, _ in rows] == states.log_time_ns.tolist()
    assert np.array_equal([m.velocity[0] for _, m in rows], states.velocity)
    assert {m.name[0] for _, m in rows} == {'pms_motor'}


def test_mcap_ros2_decoder_reads_the_bag(bag, states):
    with open(bag / 'run1_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        rows = [(m.publish_time, d) for _, _, m, d in reader.iter_decoded_messages()]
    assert [t for t, _ in rows] == states.stamp_ns.tolist()
    assert np.array_equal([d.position[0] for _, d in rows], states.position)
    assert np.array_equal([d.header.stamp.nanosec for _, d in rows], states.stamp_ns % 10**9)


def test_metadata_file_exists_from_the_start_for_recovery(tmp_path):
    with BagWriter(tmp_path / 'open') as writer:
        writer.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[make_qos_profile()])
        early = yaml.safe_load((tmp_path / 'open' / 'metadata.yaml').read_text())
        writer.write('/x', bytes(12), log_time_ns=5, publish_time_ns=4)
    info = early['rosbag2_bagfile_information']
    assert info['message_count'] == 0
    assert info['relative_file_paths'] == ['open_0.mcap']
    final = yaml.safe_load((tmp_path / 'open' / 'metadata.yaml').read_text())
    assert final['rosbag2_bagfile_information']['message_count'] == 1
    assert not (tmp_path / 'open' / 'metadata.yaml.partial').exists()


def test_topics_share_schemas_and_keep_zero_message_topics(tmp_path):
    qos = [make_qos_profile(reliability='best_effort')]
    with BagWriter(tmp_path / 'multi', custom_data={'program': 'a: 1\n'}) as writer:
        for name in ('/u', '/w', '/silent'):
            writer.add_topic(name, 'std_msgs/msg/Float64', offered_qos_profiles=qos)
        for k in range(10):
            writer.write('/u' if k % 3 else '/w', bytes(12), log_time_ns=k, publish_time_ns=k)
    with open(tmp_path / 'multi' / 'multi_0.mcap', 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert len(summary.schemas) == 1
    with BagReader(tmp_path / 'multi') as reader:
        counts = {t.name: t.message_count for t in reader.info.topics}
        assert reader.info.custom_data == {'program': 'a: 1\n'}
        assert reader.topics['/u'].offered_qos_profiles == tuple(qos)
    assert counts == {'/u': 6, '/w': 4, '/silent': 0}


def test_sequence_numbers_are_written(tmp_path):
    with BagWriter(tmp_path / 'seq') as writer:
        writer.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[make_qos_profile()])
        for k in range(3):
            writer.write('/x', bytes(12), log_time_ns=k, publish_time_ns=k, sequence=7 + k)
    with open(tmp_path / 'seq' / 'seq_0.mcap', 'rb') as stream:
        sequences = [m.sequence for _, _, m in make_reader(stream).iter_messages()]
    assert sequences == [7, 8, 9]


@pytest.mark.parametrize('action, match', [
    (lambda w: w.write('/nope', b'', log_time_ns=0, publish_time_ns=0), 'not added'),
    (lambda w: w.write('/x', b'', log_time_ns=-1, publish_time_ns=0), 'not written'),
    (lambda w: w.write('/x', 'text', log_time_ns=0, publish_time_ns=0), 'not written'),
    (lambda w: w.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[]), 'already'),
    (lambda w: w.add_topic('/y', 'std_msgs/msg/Float64', offered_qos_profiles=[{}]), 'QoS'),
    (lambda w: w.add_topic('/z', 'nope_msgs/msg/X', offered_qos_profiles=[]), 'nope_msgs'),
], ids=['unknown-topic', 'negative-time', 'not-bytes', 'duplicate', 'bad-qos', 'no-type'])
def test_writer_errors_are_one_line_bag_errors(tmp_path, action, match):
    with BagWriter(tmp_path / 'bad') as writer:
        writer.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[make_qos_profile()])
        with pytest.raises(BagError, match=match) as error:
            action(writer)
    assert '\n' not in str(error.value)
    with BagReader(tmp_path / 'bad') as reader:
        assert reader.info.message_count == 0


def test_existing_path_closed_writer_and_bad_options_are_refused(tmp_path):
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path)
    with pytest.raises(BagError, match='str to str'):
        BagWriter(tmp_path / 'c', custom_data={'n': 1})
    with pytest.raises(BagError, match='chunk_size'):
        BagWriter(tmp_path / 'e', chunk_size=0)
    writer = BagWriter(tmp_path / 'd')
    writer.close()
    writer.close()
    with pytest.raises(BagError, match='closed'):
        writer.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[])


def test_writer_keeps_up_with_1_khz_with_a_large_margin(tmp_path):
    # 20x the driver's 1 kHz rate, on one core, including chunk writes and flushes.
    required_rate = 20_000
    payload = joint_state_cdr(stamp_ns=0, position=0.1, velocity=1.0, effort=0.5)
    count = 20_000
    with BagWriter(tmp_path / 'fast') as writer:
        writer.add_topic('/joint_states', JOINT_STATE_TYPE,
                         offered_qos_profiles=[make_qos_profile()])
        start = time.perf_counter()
        for k in range(count):
            writer.write('/joint_states', payload, log_time_ns=k, publish_time_ns=k)
        elapsed = time.perf_counter() - start
    assert count / elapsed > required_rate


# A 1 kHz recording and the recorder's chunk duration [ns].
PERIOD_NS = 1_000_000
CHUNK_DURATION_NS = 250_000_000


def _crash_copy(source, target):
    """Copy what a SIGKILL at this instant would leave: the bag directory as on disk."""
    target.mkdir()
    for name in ('metadata.yaml', f'{source.name}_0.mcap'):
        (target / name).write_bytes((source / name).read_bytes())
    return target


@pytest.mark.parametrize('written', [1, 249, 250, 251, 999, 1700])
def test_a_crash_loses_at_most_a_chunk_duration_and_metadata_counts_what_is_on_disk(
        tmp_path, written):
    path = tmp_path / 'live'
    payload = joint_state_cdr(stamp_ns=0, position=0.0, velocity=0.0, effort=0.0)
    writer = BagWriter(path, chunk_duration=CHUNK_DURATION_NS * 1e-9)
    writer.add_topic('/joint_states', JOINT_STATE_TYPE, offered_qos_profiles=[make_qos_profile()])
    start = 1_700_000_000_000_000_000
    for k in range(written):
        writer.write('/joint_states', payload, log_time_ns=start + k * PERIOD_NS,
                     publish_time_ns=start + k * PERIOD_NS)
    crashed = _crash_copy(path, tmp_path / 'crashed')
    writer.close()
    with pytest.warns(BagRecoveryWarning):
        with BagReader(crashed) as reader:
            kept = [m.log_time_ns for m in reader.messages()]
    last_written = start + (written - 1) * PERIOD_NS
    lost_ns = last_written - (kept[-1] if kept else start - PERIOD_NS)
    assert lost_ns <= CHUNK_DURATION_NS  # at most 250 samples of 1 ms
    info = yaml.safe_load((crashed / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == len(kept) == writer.message_count - (written - len(kept))
    if kept:
        assert info['starting_time']['nanoseconds_since_epoch'] == kept[0]
        assert info['duration']['nanoseconds'] == kept[-1] - kept[0]
    else:
        assert info['starting_time']['nanoseconds_since_epoch'] == INFINITE_NS


WRITE_UNTIL_REFUSED = """
import resource, sys
from pms_ident.bag.metadata import INFINITE_NS, make_qos_profile
from pms_ident.bag.writer import BagWriter
from pms_ident.errors import BagError, BagRecoveryWarning

limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # Python ignores SIGXFSZ
bag = BagWriter(sys.argv[1], chunk_size=int(sys.argv[3]))
bag.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[make_qos_profile()])
try:
    for k in range(10**6):
        bag.write('/x', k.to_bytes(8, 'little') + bytes(4), log_time_ns=k, publish_time_ns=k)
except BagError as error:
    print(error)
"""


def _chunk_ends(mcap):
    with open(mcap, 'rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    return [c.chunk_start_offset + c.chunk_length + c.message_index_length for c in chunks]


@pytest.mark.system  # runs the installed executable / a child process
@pytest.mark.parametrize('room', [5000, 10], ids=['summary-fits', 'last-chunk-dropped'])
def test_a_refused_write_closes_what_is_on_disk_into_a_complete_bag(tmp_path, room):
    chunk_size = 4096
    with BagWriter(tmp_path / 'free', chunk_size=chunk_size) as free:  # the same, no limit
        free.add_topic('/x', 'std_msgs/msg/Float64', offered_qos_profiles=[make_qos_profile()])
        for k in range(2000):
            free.write('/x', k.to_bytes(8, 'little') + bytes(4), log_time_ns=k, publish_time_ns=k)
    ends = _chunk_ends(tmp_path / 'free' / 'free_0.mcap')
    limit = ends[9] + room  # the 11th chunk is refused: EFBIG
    done = subprocess.run(
        [sys.executable, '-c', WRITE_UNTIL_REFUSED, str(tmp_path / 'full'), str(limit),
         str(chunk_size)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stderr == '', done.stderr
    with BagReader(tmp_path / 'full') as reader:  # complete: no recovery warning
        assert reader.info.complete
        values = [int.from_bytes(m.data[:8], 'little') for m in reader.messages()]
    # with room for the summary every whole chunk stays, else the newest goes
    chunks = 10 if room > 1000 else 9
    assert (tmp_path / 'full' / 'full_0.mcap').stat().st_size <= limit
    with open(tmp_path / 'full' / 'full_0.mcap', 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert len(summary.chunk_indexes) == chunks
    assert values == list(range(len(values)))
    assert f'File too large): the bag is closed as a complete bag with {len(values)} of' \
        in done.stdout
    info = yaml.safe_load((tmp_path / 'full' / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['message_count'] == len(values)
    with AnyReader([tmp_path / 'full'], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        assert sum(1 for _ in r.messages()) == len(values)
