"""Recovering truncated bags and bags whose writer was killed with SIGKILL."""

import os
import selectors
import signal
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import pms_ident
from pms_ident.bag.joint_states import read_joint_states
from pms_ident.bag.reader import BagReader
from pms_ident.bag.synthetic import synthetic_joint_states, write_joint_state_bag
from pms_ident.bag_info import main as bag_info
from pms_ident.errors import BagRecoveryWarning

# Small chunks so that a short recording has many of them [bytes].
CHUNK_SIZE = 4096
SAMPLES = 2000
# Position ramp of the synthetic recording and of the child process [rad per sample].
RAMP = 1e-3
# How long the child may take to report its first complete chunks [s].
STARTUP_TIMEOUT = 30.0

CHILD = f"""
import os, sys, time
from pms_ident.bag.metadata import make_qos_profile
from pms_ident.bag.synthetic import joint_state_cdr
from pms_ident.bag.writer import BagWriter

path = sys.argv[1]
bag = BagWriter(path, chunk_size={CHUNK_SIZE})
bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
              offered_qos_profiles=[make_qos_profile()])
mcap = os.path.join(path, os.path.basename(path) + '_0.mcap')
size, chunks, k = os.path.getsize(mcap), 0, 0
deadline = time.monotonic() + 60
while time.monotonic() < deadline:
    stamp = 1_700_000_000_000_000_000 + k * 1_000_000
    payload = joint_state_cdr(stamp_ns=stamp, position=k * {RAMP}, velocity=1.0, effort=0.5)
    bag.write('/joint_states', payload, log_time_ns=stamp + 1, publish_time_ns=stamp)
    k += 1
    if os.path.getsize(mcap) != size:
        # A chunk closed inside this write and was flushed: messages 0..k-1 are on disk.
        size, chunks = os.path.getsize(mcap), chunks + 1
        if chunks == 3:
            print(k, flush=True)
    time.sleep(0.0002)  # pace like a fast sensor, about 4 kHz
sys.exit('not killed within 60 s')
"""


def _messages_in_complete_chunks(data: bytes) -> int:
    """Count the messages in chunk records that lie wholly in ``data``.

    An independent walk of the MCAP layout (opcode, uint64 length, body) that uses
    neither the mcap library nor the bag reader.
    """
    position, count = 8, 0
    while position + 9 <= len(data):
        opcode, length = struct.unpack_from('<BQ', data, position)
        end = position + 9 + length
        if end > len(data):
            break
        if opcode == 0x06:
            body = position + 9 + 28
            (compression,) = struct.unpack_from('<I', data, body)
            body += 4 + compression
            (size,) = struct.unpack_from('<Q', data, body)
            count += _messages_in_records(data[body + 8:body + 8 + size])
        position = end
    return count


def _messages_in_records(records: bytes) -> int:
    position, count = 0, 0
    while position < len(records):
        opcode, length = struct.unpack_from('<BQ', records, position)
        count += opcode == 0x05
        position += 9 + length
    return count


@pytest.fixture(name='recording', scope='module')
def fixture_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp('recording') / 'full'
    states = synthetic_joint_states(samples=SAMPLES)
    write_joint_state_bag(path, states, chunk_size=CHUNK_SIZE)
    return path, states


def _chunk_ends(mcap: Path):
    with open(mcap, 'rb') as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes
    return [i.chunk_start_offset + i.chunk_length for i in indexes]


def _cut_points(mcap: Path):
    ends = _chunk_ends(mcap)
    size = mcap.stat().st_size
    return {
        'third': size // 3,
        'chunk-end': ends[5],
        'chunk-end-minus-1': ends[5] - 1,
        'last-chunk-minus-1': ends[-1] - 1,
        'inside-summary': size - 100,
    }


@pytest.mark.parametrize('cut', [
    'third', 'chunk-end', 'chunk-end-minus-1', 'last-chunk-minus-1', 'inside-summary'])
def test_cut_file_recovers_exactly_the_complete_chunks(tmp_path, recording, cut):
    source, states = recording
    mcap = source / 'full_0.mcap'
    data = mcap.read_bytes()[:_cut_points(mcap)[cut]]
    bag = tmp_path / 'full'
    bag.mkdir()
    (bag / 'metadata.yaml').write_bytes((source / 'metadata.yaml').read_bytes())
    (bag / 'full_0.mcap').write_bytes(data)
    expected = _messages_in_complete_chunks(data)
    assert 0 < expected <= SAMPLES
    with pytest.warns(BagRecoveryWarning, match=f'recovered {expected} messages'):
        reader = BagReader(bag)
    with reader:
        assert not reader.info.complete
        assert reader.info.message_count == expected
        recovered = read_joint_states(reader)
    assert np.array_equal(recovered.stamp_ns, states.stamp_ns[:expected])
    assert np.array_equal(recovered.position, states.position[:expected])


def test_file_without_trailing_magic_is_still_complete(tmp_path, recording):
    source, _ = recording
    data = (source / 'full_0.mcap').read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:-8])
    with BagReader(tmp_path / 'cut.mcap') as bag:
        assert (bag.info.message_count, bag.info.complete) == (SAMPLES, True)


def _read_line(process: subprocess.Popen, timeout: float) -> str:
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        if not selector.select(timeout):
            pytest.fail(f'writer process printed nothing within {timeout} s')
    line = process.stdout.readline()
    if not line:
        pytest.fail(f'writer process ended early: {process.stderr.read()}')
    return line


def _child_env() -> dict:
    package_root = str(Path(pms_ident.__file__).resolve().parents[1])
    path = os.pathsep.join(filter(None, [package_root, os.environ.get('PYTHONPATH')]))
    return {**os.environ, 'PYTHONPATH': path}


@pytest.mark.system
def test_sigkilled_writer_leaves_every_complete_chunk(tmp_path, capsys):
    bag = tmp_path / 'killed'
    process = subprocess.Popen(
        [sys.executable, '-c', CHILD, str(bag)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env=_child_env())
    try:
        flushed = int(_read_line(process, STARTUP_TIMEOUT))
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=STARTUP_TIMEOUT)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        process.stdout.close()
        process.stderr.close()
    assert process.returncode == -signal.SIGKILL
    data = (bag / 'killed_0.mcap').read_bytes()
    expected = _messages_in_complete_chunks(data)
    assert expected >= flushed > 0
    with pytest.warns(BagRecoveryWarning, match=f'recovered {expected} messages'):
        reader = BagReader(bag)
    with reader:
        states = read_joint_states(reader)
    assert len(states) == expected
    assert np.allclose(states.position, RAMP * np.arange(expected), rtol=0, atol=RAMP * 1e-9)
    assert np.array_equal(np.diff(states.stamp_ns), np.full(expected - 1, 1_000_000))
    assert bag_info([str(bag)]) == 0
    output = capsys.readouterr()
    assert f'Messages:          {expected}\n' in output.out
    assert 'Complete:          no' in output.out
    assert 'bag-info: warning:' in output.err
