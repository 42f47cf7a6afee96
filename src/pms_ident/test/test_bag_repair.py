"""bag-repair: a bag that was not closed cleanly, made readable by rosbags and mcap in place."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader

from pms_ident.bag.metadata import INFINITE_NS
from pms_ident.bag.reader import BagReader
from pms_ident.bag.repair import repair_bag
from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
from pms_ident.bag_repair import main
from pms_ident.errors import BagError, BagRecoveryWarning

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'
REC_JS = REFERENCE / 'rec_js'


def _crashed_metadata(text):
    """metadata.yaml as a killed recorder leaves it: count 0, no start time."""
    node = yaml.safe_load(text)
    info = node['rosbag2_bagfile_information']
    info['message_count'] = 0
    info['starting_time']['nanoseconds_since_epoch'] = INFINITE_NS
    info['duration']['nanoseconds'] = 0
    for entry in info['topics_with_message_count'] + info['files']:
        entry['message_count'] = 0
    return yaml.safe_dump(node, sort_keys=False)


def _chunk_ends(mcap):
    with open(mcap, 'rb') as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    return [c.chunk_start_offset + c.chunk_length for c in chunks]


def _cut_copy(source, target, size):
    """``source`` with its MCAP file cut to ``size`` bytes and a crashed metadata.yaml."""
    target.mkdir()
    (mcap,) = source.glob('*.mcap')
    (target / mcap.name).write_bytes(mcap.read_bytes()[:size])
    (target / 'metadata.yaml').write_text(_crashed_metadata(
        (source / 'metadata.yaml').read_text()))
    return target / mcap.name


def _all_readers(bag):
    """(topic, log time, data) of every message, as rosbags and mcap's seeking reader see it."""
    with RosbagsReader(bag) as reader:
        rosbags = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    (mcap,) = bag.glob('*.mcap')
    with open(mcap, 'rb') as stream:
        seeking = make_reader(stream)
        assert seeking.get_summary().statistics.message_count == len(rosbags)
        ours = [(c.topic, m.log_time, m.data)
                for _, c, m in seeking.iter_messages(log_time_order=True)]
    assert ours == rosbags
    return rosbags


def _recovered(bag):
    with pytest.warns(BagRecoveryWarning):
        with BagReader(bag) as reader:
            return [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]


@pytest.mark.parametrize('cut', ['inside-summary', 'inside-the-chunk'])
def test_a_cut_jazzy_bag_is_repaired_in_place_with_every_recoverable_message(tmp_path, cut):
    end = _chunk_ends(REC_JS / 'rec_js_0.mcap')[0]
    size = end + 40 if cut == 'inside-summary' else end - 100
    mcap = _cut_copy(REC_JS, tmp_path / 'rec_js', size)
    original, original_metadata = mcap.read_bytes(), (mcap.parent / 'metadata.yaml').read_text()
    expected = _recovered(mcap.parent)
    assert len(expected) == (99 if cut == 'inside-summary' else 0)

    result = repair_bag(mcap.parent)
    assert result.repaired and result.info.complete
    assert _all_readers(mcap.parent) == expected
    assert (mcap.parent / 'rec_js_0.mcap.orig').read_bytes() == original
    assert (mcap.parent / 'metadata.yaml.orig').read_text() == original_metadata
    info = yaml.safe_load((mcap.parent / 'metadata.yaml').read_text())
    reference = yaml.safe_load((REC_JS / 'metadata.yaml').read_text())
    ours, ref = info['rosbag2_bagfile_information'], reference['rosbag2_bagfile_information']
    assert ours['version'] == 9 and ours['relative_file_paths'] == ['rec_js_0.mcap']
    assert ours['message_count'] == ours['files'][0]['message_count'] == len(expected)
    (topic,), (ref_topic,) = ours['topics_with_message_count'], ref['topics_with_message_count']
    assert topic['topic_metadata'] == ref_topic['topic_metadata']  # QoS, type hash
    assert topic['message_count'] == len(expected)
    if expected:
        assert ours == ref  # times, counts, every field: as Jazzy wrote it when closed
    assert not (mcap.parent / '.repair').exists()


def test_a_bag_cut_between_chunks_keeps_every_complete_chunk(tmp_path):
    write_joint_state_bag(tmp_path / 'full', synthetic_joint_states(samples=2000),
                          chunk_size=4096)
    ends = _chunk_ends(tmp_path / 'full' / 'full_0.mcap')
    mcap = _cut_copy(tmp_path / 'full', tmp_path / 'cut', ends[7] + 50)
    expected = _recovered(mcap.parent)
    assert 0 < len(expected) < 2000
    assert main([str(mcap.parent)]) == 0
    assert _all_readers(mcap.parent) == expected


def test_a_complete_bag_is_left_alone(tmp_path, capsys):
    write_joint_state_bag(tmp_path / 'done', synthetic_joint_states(samples=10))
    before = sorted(p.name for p in (tmp_path / 'done').iterdir())
    assert main([str(tmp_path / 'done')]) == 0
    assert 'complete, nothing to repair (10 messages)' in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / 'done').iterdir()) == before


def test_an_existing_backup_is_never_overwritten(tmp_path, capsys):
    mcap = _cut_copy(REC_JS, tmp_path / 'twice', 15_000)
    (mcap.parent / 'rec_js_0.mcap.orig').write_bytes(b'an earlier original')
    with pytest.raises(BagError, match='a backup is never overwritten'):
        repair_bag(mcap.parent)
    assert main([str(mcap.parent)]) == 1
    err = capsys.readouterr().err
    assert err.startswith('bag-repair: error:') and err.count('\n') == 1
    assert (mcap.parent / 'rec_js_0.mcap.orig').read_bytes() == b'an earlier original'
    assert mcap.stat().st_size == 15_000


@pytest.mark.system  # runs the installed executable / a child process
def test_console_entry_point_exit_codes(tmp_path):
    mcap = _cut_copy(REC_JS, tmp_path / 'cli', 21_000)
    runs = [subprocess.run([sys.executable, '-m', 'pms_ident.bag_repair', *args],
                           capture_output=True, text=True, timeout=60)
            for args in ([str(mcap.parent)], [str(tmp_path / 'nope')], [])]
    assert [run.returncode for run in runs] == [0, 1, 2]
    assert 'repaired: 99 messages' in runs[0].stdout
    assert runs[1].stderr.count('\n') == 1 and 'Traceback' not in runs[1].stderr
