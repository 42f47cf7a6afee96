"""Bulk JointState decoding: vectorised path, fallback path and generic decode."""

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from pms_ident.bag import BagWriter, joint_states, make_qos_profile
from pms_ident.bag.decode import decode
from pms_ident.bag.joint_states import (
    JOINT_STATE_TYPE, decode_joint_states, read_joint_states,
)
from pms_ident.bag.reader import BagMessage, BagReader
from pms_ident.bag.synthetic import joint_state_cdr, synthetic_joint_states, write_joint_state_bag
from pms_ident.errors import BagError

REFERENCE = Path(__file__).resolve().parents[4] / 'shared' / 'data' / 'rosbag2-jazzy-reference'
STORE = get_typestore(Stores.ROS2_JAZZY)
FIELDS = ('stamp_ns', 'log_time_ns', 'position', 'velocity', 'effort')


def _message(k, **fields):
    types = STORE.types
    message = types[JOINT_STATE_TYPE](
        header=types['std_msgs/msg/Header'](
            stamp=types['builtin_interfaces/msg/Time'](sec=100 + k, nanosec=k),
            frame_id=fields.pop('frame_id', '')),
        **{name: np.asarray(fields.get(name, [float(k)]), dtype=np.float64)
           for name in ('position', 'velocity', 'effort')},
        name=fields.get('name', ['pms_motor']))
    payload = bytes(STORE.serialize_cdr(message, JOINT_STATE_TYPE,
                                        little_endian=fields.get('little_endian', True)))
    return BagMessage('/joint_states', payload, 1_000 + k, 0)


@pytest.fixture(name='no_fallback')
def fixture_no_fallback(monkeypatch):
    def refuse(*_):
        raise AssertionError('decoded message by message')
    monkeypatch.setattr(joint_states, '_decode_each', refuse)


def test_driver_recording_decodes_vectorised_and_exactly(tmp_path, no_fallback):
    states = synthetic_joint_states(samples=5000)
    write_joint_state_bag(tmp_path / 'js', states)
    decoded = read_joint_states(tmp_path / 'js')
    for name in FIELDS:
        assert np.array_equal(getattr(decoded, name), getattr(states, name)), name
    assert decoded.joint == 'pms_motor'
    assert decoded.stamp == pytest.approx(states.stamp_ns * 1e-9, rel=0, abs=1e-6)


def test_chunks_shared_with_another_topic_decode_vectorised_and_exactly(tmp_path, no_fallback):
    # A String between joint_states messages: their records are not back to back in a chunk.
    states = synthetic_joint_states(samples=3000)
    with BagWriter(tmp_path / 'mixed', chunk_size=16384) as bag:
        for topic, type_name in (('/joint_states', JOINT_STATE_TYPE),
                                 ('/notes', 'std_msgs/msg/String')):
            bag.add_topic(topic, type_name, offered_qos_profiles=[make_qos_profile()])
        for k in range(len(states)):
            stamp, log_time = int(states.stamp_ns[k]), int(states.log_time_ns[k])
            bag.write('/joint_states', joint_state_cdr(
                stamp_ns=stamp, position=states.position[k], velocity=states.velocity[k],
                effort=states.effort[k]), log_time_ns=log_time, publish_time_ns=stamp)
            if k % 7 == 3:
                note = STORE.types['std_msgs/msg/String'](data='x' * (k % 5))
                bag.write('/notes', bytes(STORE.serialize_cdr(note, 'std_msgs/msg/String')),
                          log_time_ns=log_time, publish_time_ns=stamp)
    with BagReader(tmp_path / 'mixed') as bag:
        counted = bag.payload_columns('/joint_states', lambda rows: {'n': np.array([len(rows)])})
        assert counted is not None and counted[1]['n'].sum() == len(states)  # read in bulk
        decoded = read_joint_states(bag)
    for name in FIELDS:
        assert np.array_equal(getattr(decoded, name), getattr(states, name)), name


def test_vectorised_and_per_message_decoding_agree(tmp_path):
    states = synthetic_joint_states(samples=300)
    write_joint_state_bag(tmp_path / 'js', states)
    with BagReader(tmp_path / 'js') as bag:
        messages = list(bag.messages())
    fast = decode_joint_states(messages)
    slow = joint_states._decode_each([m.data for m in messages], fast.log_time_ns)
    for name in FIELDS:
        assert np.array_equal(getattr(fast, name), getattr(slow, name)), name
    assert fast.joint == slow.joint


@pytest.mark.parametrize('odd, same_length', [
    ({'position': [], 'effort': [3.0, 4.0]}, True),
    ({'frame_id': 'abcd', 'name': ['pms']}, True),
    ({'name': ['pms_rotor']}, True),
    ({'little_endian': False}, True),
    ({'frame_id': 'base_link'}, False),
], ids=['counts', 'strings', 'same-length-name', 'big-endian', 'longer'])
def test_differing_layouts_fall_back_and_stay_correct(monkeypatch, odd, same_length):
    calls = []
    each = joint_states._decode_each
    monkeypatch.setattr(joint_states, '_decode_each', lambda *a: calls.append(a) or each(*a))
    messages = [_message(0), _message(1, **odd), _message(2)]
    # Equal lengths: only the structural byte check can notice the difference.
    assert (len(messages[1].data) == len(messages[0].data)) == same_length
    decoded = decode_joint_states(messages)
    assert len(calls) == 1
    expected_position = [0.0, np.nan if odd.get('position') == [] else 1.0, 2.0]
    expected_effort = [0.0, odd.get('effort', [1.0])[0], 2.0]
    assert np.array_equal(decoded.position, expected_position, equal_nan=True)
    assert np.array_equal(decoded.effort, expected_effort)
    assert decoded.stamp_ns.tolist() == [100_000_000_000, 101_000_000_001, 102_000_000_002]
    assert decoded.joint == 'pms_motor'


def test_reference_bag_takes_the_first_of_two_joints(no_fallback):
    bag = REFERENCE / 'rec_js'
    decoded = read_joint_states(bag)
    with AnyReader([bag]) as reader:
        messages = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert decoded.joint == 'j1'
    assert np.array_equal(decoded.position, [m.position[0] for m in messages])
    assert np.array_equal(decoded.velocity, [m.velocity[0] for m in messages])
    assert np.isnan(decoded.effort).all()
    assert decoded.stamp_ns.tolist() == [
        m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in messages]


def test_no_messages_give_empty_arrays():
    decoded = decode_joint_states([])
    assert len(decoded) == 0
    assert all(getattr(decoded, name).shape == (0,) for name in FIELDS)


def test_wrong_or_missing_topic_raises(tmp_path):
    with pytest.raises(BagError, match='is not a sensor_msgs/msg/JointState'):
        read_joint_states(REFERENCE / 'rec_zstd', topic='/chatter')
    with pytest.raises(BagError, match='missing'):
        read_joint_states(REFERENCE / 'rec_js', topic='/rig2/joint_states')
    with pytest.raises(BagError, match='cannot decode'):
        decode_joint_states([BagMessage('/joint_states', b'\x00\x01\x00\x00\x01', 0, 0)])


def test_generic_decode_of_known_and_bag_defined_types():
    payload = joint_state_cdr(stamp_ns=5, position=0.5, velocity=-2.0, effort=1.25)
    assert decode(JOINT_STATE_TYPE, payload).velocity.tolist() == [-2.0]
    sample = b'\x00\x01\x00\x00' + np.array([1.5, -0.25]).tobytes()
    with pytest.raises(BagError, match='unknown message type pms_test_msgs/msg/Sample'):
        decode('pms_test_msgs/msg/Sample', sample)
    message = decode('pms_test_msgs/msg/Sample', sample, definition='float64 u\nfloat64 y\n')
    assert (message.u, message.y) == (1.5, -0.25)
