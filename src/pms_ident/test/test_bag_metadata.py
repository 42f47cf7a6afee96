"""metadata.yaml, QoS and message definitions against Jazzy's reference bags."""

import io
import subprocess
from pathlib import Path

import pytest
import yaml
import zstandard
from mcap.reader import make_reader

from pms_ident.bag.definitions import message_definition, type_hash
from pms_ident.bag.metadata import (
    INFINITE_NS, QOS_KEYS, BagMetadata, FileInfo, check_qos_profile, dump_yaml,
    make_qos_profile, parse_metadata, qos_profiles_from_bag, read_metadata_file,
)
from pms_ident.bag.storage import McapStorage
from pms_ident.errors import BagError

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'
REC_JS = REFERENCE / 'rec_js'
REC_ZSTD = REFERENCE / 'rec_zstd'


def _mcap_reader(path):
    data = path.read_bytes()
    if path.suffix == '.zstd':
        data = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)).read()
    return make_reader(io.BytesIO(data))


def _reference_channel():
    (channel,) = _mcap_reader(REC_JS / 'rec_js_0.mcap').get_summary().channels.values()
    return channel


def _record_texts(path):
    records = _mcap_reader(path).iter_metadata()
    return [r.metadata['serialized_metadata'] for r in records if r.name == 'rosbag2']


@pytest.mark.parametrize('bag', [REC_JS, REC_ZSTD], ids=['rec_js', 'rec_zstd'])
def test_metadata_file_round_trips_byte_for_byte(bag):
    text = (bag / 'metadata.yaml').read_text()
    assert read_metadata_file(bag / 'metadata.yaml').to_file_text() == text


@pytest.mark.parametrize('bag', [REC_JS, REC_ZSTD], ids=['rec_js', 'rec_zstd'])
def test_mcap_record_texts_round_trip_byte_for_byte(bag):
    (path,) = [p for p in bag.iterdir() if '.mcap' in p.name]
    texts = _record_texts(path)
    assert len(texts) == 2
    for text in texts:
        assert parse_metadata(text, source='record').to_record_text() == text


def test_initial_record_is_what_rosbag2_writes_at_open():
    first = _record_texts(REC_JS / 'rec_js_0.mcap')[0]
    initial = BagMetadata(relative_file_paths=('rec_js_0.mcap',),
                          files=(FileInfo('rec_js_0.mcap'),))
    assert initial.to_record_text() == first


def test_default_qos_profile_is_the_reference_channel_qos():
    channel = _reference_channel()
    assert dump_yaml([make_qos_profile()]) == channel.metadata['offered_qos_profiles']


def test_qos_profile_durations_split_into_sec_and_nsec():
    profile = make_qos_profile(deadline_ns=2_500_000_001, history='keep_last', depth=10)
    assert profile['deadline'] == {'sec': 2, 'nsec': 500_000_001}
    assert list(profile) == list(QOS_KEYS)


@pytest.mark.parametrize('change, word', [
    ({'reliability': 'sometimes'}, 'reliability'),
    ({'depth': -1}, 'depth'),
    ({'deadline': 5}, 'deadline'),
    ({'colour': 'red'}, 'keys'),
], ids=['policy', 'depth', 'duration', 'key'])
def test_bad_qos_profiles_are_refused_with_the_field_named(change, word):
    with pytest.raises(BagError, match=word):
        check_qos_profile({**make_qos_profile(), **change})


def test_a_qos_object_instead_of_a_mapping_is_refused():
    with pytest.raises(BagError, match='must be a mapping'):
        check_qos_profile(object())


def test_v8_integer_qos_strings_are_normalised_to_v9_names():
    v8 = ('- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n'
          '  deadline: {sec: 0, nsec: 0}\n  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n'
          '  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
          '  avoid_ros_namespace_conventions: false\n')
    (profile,) = qos_profiles_from_bag(v8)
    assert profile == make_qos_profile(
        reliability='best_effort', durability='transient_local', deadline_ns=0,
        lifespan_ns=0, liveliness_lease_duration_ns=0)


@pytest.mark.parametrize('value', [
    'steps:\n  - {u: 0.5, t: 1.0}  # volts, seconds\n',
    'quote " backslash \\ tab \t',
    '9', 'true', '', ' leading space', 'ω = 2π·f [rad/s] 🙂', 'NEL\x85 LS\u2028 DEL\x7f',
], ids=['yaml', 'escapes', 'int', 'bool', 'empty', 'space', 'unicode', 'breaks'])
def test_custom_data_strings_survive_the_metadata_file(value):
    metadata = BagMetadata(relative_file_paths=('a_0.mcap',), files=(FileInfo('a_0.mcap'),),
                           custom_data={'program': value})
    parsed = yaml.safe_load(metadata.to_file_text())
    assert parsed['rosbag2_bagfile_information']['custom_data'] == {'program': value}


def test_empty_lists_and_maps_are_emitted_like_yaml_cpp():
    assert dump_yaml({'topics': [], 'custom_data': None}) == 'topics:\n  []\ncustom_data: ~'
    assert dump_yaml([]) == '[]'


def test_metadata_file_errors_name_the_file(tmp_path):
    path = tmp_path / 'metadata.yaml'
    path.write_text('rosbag2_bagfile_information:\n  version: 9\n')
    with pytest.raises(BagError, match='metadata.yaml: not rosbag2 metadata') as error:
        read_metadata_file(path)
    assert '\n' not in str(error.value)
    path.write_text('a: [unclosed\n')
    with pytest.raises(BagError, match='not YAML'):
        read_metadata_file(path)


@pytest.mark.parametrize('path, type_name', [
    (REC_JS / 'rec_js_0.mcap', 'sensor_msgs/msg/JointState'),
    (REC_ZSTD / 'rec_zstd_0.mcap.zstd', 'std_msgs/msg/String'),
], ids=['JointState', 'String'])
def test_schema_text_and_hash_equal_the_reference_bag(path, type_name):
    storage = McapStorage(path)
    (topic,) = storage.topics.values()
    storage.close()
    assert topic.type == type_name
    assert message_definition(type_name) == topic.definition
    assert type_hash(type_name) == topic.type_hash


def test_dependencies_are_appended_once_in_sorted_order():
    text = message_definition('diagnostic_msgs/msg/DiagnosticArray')
    headers = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert headers == ['MSG: diagnostic_msgs/DiagnosticStatus', 'MSG: diagnostic_msgs/KeyValue',
                       'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']


def test_unknown_type_raises_with_the_searched_prefixes(tmp_path):
    with pytest.raises(BagError, match='no pms_msgs/msg/Nothing.msg under'):
        message_definition('pms_msgs/msg/Nothing', prefixes=[tmp_path])
    with pytest.raises(BagError, match='not of the form'):
        type_hash('JointState')


def test_infinite_duration_is_int64_max():
    assert INFINITE_NS == 9223372036_854775807


def _reference_copy(tmp, name, metadata):
    bag = tmp / name
    bag.mkdir()
    (bag / 'rec_js_0.mcap').write_bytes((REC_JS / 'rec_js_0.mcap').read_bytes())
    (bag / 'metadata.yaml').write_bytes(metadata)
    return bag


_TEXT = (REC_JS / 'metadata.yaml').read_bytes()
UNREADABLE_METADATA = {
    'non-utf8': (_TEXT.replace(b'jazzy', b'jazz\xff'), 'not UTF-8 text'),
    'latin1-bom': (b'\xff\xfe' + _TEXT, 'not UTF-8 text'),
    'malformed-yaml': (_TEXT[:200] + b'\n  - [unclosed', 'not YAML'),
    'missing-field': (_TEXT.replace(b'  storage_identifier: mcap\n', b''),
                      "missing or bad 'storage_identifier'"),
    'not-an-integer': (_TEXT.replace(b'  message_count: 99', b'  message_count: lots'),
                       'message_count not an integer'),
    'a-list': (b'- 1\n- 2\n', 'not rosbag2 metadata'),
}


@pytest.mark.parametrize('case', list(UNREADABLE_METADATA), ids=list(UNREADABLE_METADATA))
def test_unreadable_metadata_is_one_bag_error_naming_the_file(tmp_path, case):
    text, words = UNREADABLE_METADATA[case]
    bag = _reference_copy(tmp_path, case, text)
    with pytest.raises(BagError) as error:
        read_metadata_file(bag / 'metadata.yaml')
    assert str(error.value).startswith(f'{bag / "metadata.yaml"}: ')
    assert words in str(error.value) and '\n' not in str(error.value)


@pytest.mark.system  # runs the installed executable / a child process
@pytest.mark.parametrize('executable', ['bag-info', 'identify'])
@pytest.mark.parametrize('case', list(UNREADABLE_METADATA), ids=list(UNREADABLE_METADATA))
def test_the_command_line_tools_print_one_line_and_exit_1(tmp_path, executable, case):
    from pms_driver.processes import executable_path

    bag = _reference_copy(tmp_path, case, UNREADABLE_METADATA[case][0])
    done = subprocess.run([str(executable_path('pms_ident', executable)), str(bag)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert done.stderr.count('\n') == 1, done.stderr
    assert done.stderr.startswith(f'{executable}: error: {bag / "metadata.yaml"}: ')
