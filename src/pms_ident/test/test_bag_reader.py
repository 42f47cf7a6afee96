"""BagReader on Jazzy's reference bags, sqlite3 bags, split bags and broken paths."""

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from pms_ident.bag.decode import decode
from pms_ident.bag.mcap_file import McapFileWriter
from pms_ident.bag.metadata import make_qos_profile
from pms_ident.bag.reader import BagReader
from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
from pms_ident.errors import BagError, BagRecoveryWarning

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'
REC_JS = REFERENCE / 'rec_js'
REC_ZSTD = REFERENCE / 'rec_zstd'
# First and last log times and counts written in the reference metadata.yaml files.
REC_JS_START, REC_JS_DURATION = 1797159668281602218, 889577484
REC_ZSTD_START, REC_ZSTD_DURATION = 1797159694252696882, 951665840


@pytest.mark.parametrize('path', [REC_JS, REC_JS / 'rec_js_0.mcap'], ids=['dir', 'file'])
def test_reference_joint_state_bag(path):
    with BagReader(path) as bag:
        info = bag.info
        messages = list(bag.messages())
    assert (info.message_count, info.start_ns, info.duration_ns) == (
        99, REC_JS_START, REC_JS_DURATION)
    assert (info.storage_identifier, info.ros_distro, info.complete) == ('mcap', 'jazzy', True)
    (topic,) = info.topics
    assert (topic.name, topic.type, topic.message_count) == (
        '/joint_states', 'sensor_msgs/msg/JointState', 99)
    assert topic.offered_qos_profiles == (make_qos_profile(),)
    assert topic.type_hash.startswith('RIHS01_a13ee3a3')
    assert len(messages) == 99
    log_times = [m.log_time_ns for m in messages]
    assert log_times == sorted(log_times)
    assert all(m.publish_time_ns < m.log_time_ns for m in messages)
    assert decode(topic.type, messages[0].data).name == ['j1', 'j2']


@pytest.mark.parametrize('path', [REC_ZSTD, REC_ZSTD / 'rec_zstd_0.mcap.zstd'],
                         ids=['dir', 'file'])
def test_reference_zstd_file_compressed_bag(path):
    with BagReader(path) as bag:
        info = bag.info
        texts = [decode('std_msgs/msg/String', m.data).data for m in bag.messages()]
    assert (info.compression_format, info.compression_mode) == ('zstd', 'FILE')
    assert (info.message_count, info.start_ns, info.duration_ns) == (
        20, REC_ZSTD_START, REC_ZSTD_DURATION)
    assert info.files == (REC_ZSTD / 'rec_zstd_0.mcap.zstd',)
    assert len(texts) == 20


def _sqlite3_bag(path, count):
    store = get_typestore(Stores.ROS2_JAZZY)
    float64 = store.types['std_msgs/msg/Float64']
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        connection = writer.add_connection('/voltage_command', 'std_msgs/msg/Float64',
                                           typestore=store)
        for k in range(count):
            data = store.serialize_cdr(float64(data=0.25 * k), 'std_msgs/msg/Float64')
            writer.write(connection, 1_000 + 10 * k, data)


def test_sqlite3_bag_reads_with_receive_time_as_publish_time(tmp_path):
    _sqlite3_bag(tmp_path / 'sq', count=5)
    with BagReader(tmp_path / 'sq') as bag:
        info = bag.info
        messages = list(bag.messages(topics=['/voltage_command']))
    assert (info.storage_identifier, info.message_count) == ('sqlite3', 5)
    assert (info.start_ns, info.end_ns) == (1_000, 1_040)
    assert [m.log_time_ns for m in messages] == [m.publish_time_ns for m in messages]
    assert [decode('std_msgs/msg/Float64', m.data).data for m in messages] == [
        0.0, 0.25, 0.5, 0.75, 1.0]
    (topic,) = info.topics
    assert topic.type_hash.startswith('RIHS01_')


def test_split_bag_without_metadata_merges_files_in_log_time_order(tmp_path):
    # Two recordings interleaved in time, moved into one directory as split files _0, _1.
    odd = synthetic_joint_states(samples=50, period_ns=2_000_000)
    even = synthetic_joint_states(samples=50, period_ns=2_000_000,
                                  start_ns=int(odd.stamp_ns[0]) + 1_000_000)
    write_joint_state_bag(tmp_path / 'a', odd)
    write_joint_state_bag(tmp_path / 'b', even)
    bag = tmp_path / 'split'
    bag.mkdir()
    shutil.move(tmp_path / 'a' / 'a_0.mcap', bag / 'split_0.mcap')
    shutil.move(tmp_path / 'b' / 'b_0.mcap', bag / 'split_1.mcap')
    with pytest.warns(BagRecoveryWarning, match='no metadata.yaml'):
        reader = BagReader(bag)
    with reader:
        log_times = [m.log_time_ns for m in reader.messages()]
        assert reader.info.topics[0].message_count == 100
    expected = np.sort(np.concatenate([odd.log_time_ns, even.log_time_ns]))
    assert log_times == expected.tolist()


def test_topic_selection_and_unknown_topics(tmp_path):
    write_joint_state_bag(tmp_path / 'sel', synthetic_joint_states(samples=5))
    with BagReader(tmp_path / 'sel') as bag:
        assert len(list(bag.messages(topics=['/joint_states']))) == 5
        assert list(bag.messages(topics=[])) == []
        with pytest.raises(BagError, match=r"no topic \['/js'\]"):
            bag.messages(topics=['/js'])


def _random_bytes(size):
    return np.random.default_rng(7).integers(0, 256, size, dtype=np.uint8).tobytes()


@pytest.mark.parametrize('make, match', [
    (lambda p: p.mkdir(), 'not a bag'),
    (lambda p: p.write_bytes(_random_bytes(4096)), 'not a bag'),
    (lambda p: None, 'no such file or directory'),
    (lambda p: p.with_suffix('.mcap').write_bytes(_random_bytes(4096)), 'not an MCAP file'),
    (lambda p: p.with_suffix('.mcap').write_bytes(b''), 'empty file'),
    (lambda p: p.with_suffix('.mcap').write_bytes(b'\x89MCAP0\r\n\x01\x19'), 'truncated'),
    (lambda p: p.with_suffix('.mcap.zstd').write_bytes(_random_bytes(64)), 'not zstd'),
    (lambda p: p.with_suffix('.db3').write_bytes(_random_bytes(4096)), 'sqlite3'),
], ids=['empty-dir', 'random-file', 'missing', 'random-mcap', 'empty-mcap', 'cut-header',
        'random-zstd', 'random-db3'])
def test_bad_paths_raise_one_line_bag_errors(tmp_path, make, match):
    path = tmp_path / 'thing'
    make(path)
    target = next(tmp_path.iterdir(), path)
    with pytest.raises(BagError, match=match) as error:
        BagReader(target)
    assert '\n' not in str(error.value)
    assert str(target) in str(error.value)


def test_broken_metadata_file_and_missing_storage_file(tmp_path):
    write_joint_state_bag(tmp_path / 'm', synthetic_joint_states(samples=3))
    (tmp_path / 'm' / 'm_0.mcap').rename(tmp_path / 'm' / 'other.mcap')
    with pytest.raises(BagError, match=r"storage files \['m_0.mcap'\].*missing"):
        BagReader(tmp_path / 'm')
    (tmp_path / 'm' / 'metadata.yaml').write_text('- just\n- a list\n')
    with pytest.raises(BagError, match='not rosbag2 metadata'):
        BagReader(tmp_path / 'm')


def test_reading_our_bag_raises_no_warning(tmp_path):
    write_joint_state_bag(tmp_path / 'ok', synthetic_joint_states(samples=3))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        with BagReader(tmp_path / 'ok') as bag:
            assert bag.info.complete


def _mcap(path, messages, *, chunk_size):
    """Write ``(topic, log time [ns])`` messages in this order into chunks of ``chunk_size``."""
    with open(path, 'wb', buffering=0) as stream:
        writer = McapFileWriter(stream, profile='ros2', library='test', chunk_size=chunk_size)
        schema = writer.add_schema(name='std_msgs/msg/Float64', encoding='ros2msg',
                                   data=b'float64 data')
        channels = {topic: writer.add_channel(topic=topic, message_encoding='cdr',
                                              schema_id=schema, metadata={})
                    for topic in dict.fromkeys(topic for topic, _ in messages)}
        for k, (topic, log_time) in enumerate(messages):
            writer.write_message(channels[topic], bytes([k]), log_time, log_time - 1, k)
        writer.close()
    return path


def _mcap_library_order(path, topics=None):
    """Return the messages in log-time order as the mcap library reads them (the reference)."""
    with open(path, 'rb') as stream:
        return [(channel.topic, message.data, message.log_time)
                for _, channel, message in make_reader(stream).iter_messages(
                    topics=topics, log_time_order=True)]


@pytest.mark.parametrize('log_times, chunk_size', [
    ([10, 20, 30, 40, 50, 60], 100),   # in order, several chunks
    ([10, 30, 20, 40, 60, 50], 10**6),  # out of order inside the one chunk
    ([10, 40, 20, 50, 30, 60], 120),   # chunks that overlap in log time
], ids=['in-order', 'unordered-chunk', 'overlapping-chunks'])
def test_messages_come_in_log_time_order_as_the_mcap_library_reads_them(
        tmp_path, log_times, chunk_size):
    topics = ['/a', '/b'] * 3
    path = _mcap(tmp_path / 'order.mcap', list(zip(topics, log_times)), chunk_size=chunk_size)
    with BagReader(path) as bag:
        assert [(m.topic, m.data, m.log_time_ns) for m in bag.messages()] \
            == _mcap_library_order(path)
        assert [(m.topic, m.data, m.log_time_ns) for m in bag.messages(topics=['/b'])] \
            == _mcap_library_order(path, topics=['/b'])
        assert [m.log_time_ns for m in bag.messages()] == sorted(log_times)


def test_a_damaged_chunk_is_a_one_line_bag_error(tmp_path):
    path = _mcap(tmp_path / 'damaged.mcap', [('/a', 10), ('/a', 20)], chunk_size=10**6)
    with BagReader(path) as bag:
        chunk = bag._storages[0]._chunk_indexes[0].chunk_start_offset
    data = bytearray(path.read_bytes())
    data[chunk + 50:chunk + 58] = (2**40).to_bytes(8, 'little')  # first record's length
    path.write_bytes(bytes(data))
    with BagReader(path) as bag, pytest.raises(BagError, match=r'damaged chunk: [^\n]+$'):
        list(bag.messages())
