"""The bag-info command line tool: output and exit codes."""

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest

import pms_ident
from pms_ident.bag.reader import BagReader
from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
from pms_ident.bag_info import format_info, main

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'


def test_reference_bag_summary_lines(capsys):
    assert main([str(REFERENCE / 'rec_js')]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert err == ''
    assert lines[0] == 'Files:             rec_js_0.mcap'
    assert lines[1] == 'Bag size:          20.9 KiB'
    assert lines[2] == 'Storage id:        mcap'
    assert lines[3] == 'ROS Distro:        jazzy'
    assert lines[4] == 'Duration:          0.889577484s'
    assert lines[5].startswith('Start:             ')
    assert lines[5].endswith('.281602218 (1797159668.281602218)')
    assert lines[6].endswith('.171179702 (1797159669.171179702)')
    assert lines[7] == 'Messages:          99'
    assert lines[8] == ('Topic information: Topic: /joint_states | '
                        'Type: sensor_msgs/msg/JointState | Count: 99 | Serialization Format: cdr')
    assert len(lines) == 9


def test_compressed_bag_shows_its_compression(capsys):
    assert main([str(REFERENCE / 'rec_zstd')]) == 0
    assert 'Compression:       zstd (FILE)\n' in capsys.readouterr().out


def test_several_topics_are_indented_under_each_other(tmp_path):
    path = tmp_path / 'two'
    write_joint_state_bag(path, synthetic_joint_states(samples=3))
    with BagReader(path) as bag:
        info = bag.info
    two = format_info(dataclasses.replace(info, topics=info.topics * 2))
    topic_lines = [line for line in two.splitlines() if 'Topic: ' in line]
    assert topic_lines[1].startswith(' ' * 19 + 'Topic: /joint_states')


@pytest.mark.parametrize('name', ['missing', 'empty-dir', 'random'])
def test_bad_paths_print_one_error_line_and_exit_1(tmp_path, capsys, name):
    path = tmp_path / name
    if name == 'empty-dir':
        path.mkdir()
    elif name == 'random':
        path.write_bytes(bytes(range(256)) * 8)
    assert main([str(path)]) == 1
    out, err = capsys.readouterr()
    assert out == ''
    assert err.count('\n') == 1
    assert err.startswith(f'bag-info: error: {path}')


@pytest.mark.system
def test_console_entry_point_exit_codes(tmp_path):
    path = tmp_path / 'cli'
    write_joint_state_bag(path, synthetic_joint_states(samples=4))
    env_path = str(Path(pms_ident.__file__).resolve().parents[1])
    good, bad, usage = (
        subprocess.run([sys.executable, '-m', 'pms_ident.bag_info', *args],
                       capture_output=True, text=True, env={**os.environ, 'PYTHONPATH': env_path},
                       timeout=60)
        for args in ([str(path)], [str(tmp_path / 'nope')], []))
    assert good.returncode == 0
    assert 'Messages:          4' in good.stdout
    assert bad.returncode == 1
    assert bad.stderr.startswith('bag-info: error:') and 'Traceback' not in bad.stderr
    assert usage.returncode == 2
