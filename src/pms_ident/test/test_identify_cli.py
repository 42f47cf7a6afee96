"""Core tests of the ``identify`` command line tool on hand-made bags (no ROS)."""

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from pms_ident import identify_cli
from pms_ident.bag import BagWriter, make_qos_profile
from pms_ident.bag.synthetic import joint_state_cdr
from pms_ident.excitation import Program, ProgramRunner
from pms_ident.pipeline import METHODS, Recording, identify
from pms_ident.segment_marks import encode_mark
from pms_sim.first_order import load_model
from pms_sim.parameters import preset
from pms_sim.simulator import simulate

STORE = get_typestore(Stores.ROS2_JAZZY)
PERIOD_NS = 1_000_000  # 1 kHz


def record(parameters):
    """Run a program sample by sample on the ideal simulator; return it with its marks."""
    runner = ProgramRunner(Program.from_parameters(parameters))
    commands, marks = [], []
    while not runner.done:
        step = runner.advance(len(commands) * PERIOD_NS * 1e-9)
        commands.append(step.command)
        marks += step.marks
    data = simulate(preset('ideal'), commands, sample_time=PERIOD_NS * 1e-9)
    return Recording(stamp_ns=PERIOD_NS * np.arange(data['time'].size, dtype=np.int64),
                     u=data['voltage'], y=data['velocity'], marks=tuple(marks))


def string_cdr(text):
    message = STORE.types['std_msgs/msg/String'](data=text)
    return bytes(STORE.serialize_cdr(message, 'std_msgs/msg/String'))


def write_bag(path, recording, *, topic='/joint_states', marks=True):
    """Write a recording (and its marks, stamped at their segment start) as a bag."""
    with BagWriter(path) as bag:
        bag.add_topic(topic, 'sensor_msgs/msg/JointState',
                      offered_qos_profiles=[make_qos_profile()])
        for stamp, u, y in zip(recording.stamp_ns.tolist(), recording.u.tolist(),
                               recording.y.tolist()):
            bag.write(topic, joint_state_cdr(stamp_ns=stamp, position=0.0, velocity=y,
                                             effort=u), log_time_ns=stamp, publish_time_ns=stamp)
        if marks and recording.marks:
            bag.add_topic('/experiment/segments', 'std_msgs/msg/String',
                          offered_qos_profiles=[make_qos_profile(durability='transient_local')])
            for mark in recording.marks:
                stamp = round(mark.segment.start * 1e9)
                bag.write('/experiment/segments', string_cdr(encode_mark(mark)),
                          log_time_ns=stamp, publish_time_ns=stamp)
    return str(path)


@pytest.fixture(scope='module')
def lab(tmp_path_factory):
    recording = record({'sine.start_frequency': 20.0})
    return recording, write_bag(tmp_path_factory.mktemp('bags') / 'lab', recording)


def test_identify_prints_the_summary_and_writes_what_the_pipeline_gives(
        lab, tmp_path, capsys):
    recording, bag = lab
    code = identify_cli.main([bag, '--output', str(tmp_path / 'out')])
    out, err = capsys.readouterr()
    assert code == 0 and err == ''
    expected = identify([Recording(stamp_ns=recording.stamp_ns, u=recording.u,
                                   y=recording.y, marks=recording.marks, name=bag)])
    assert out.splitlines() == [expected.summary(), f'wrote {tmp_path / "out"}']
    for method in METHODS:
        model = load_model(tmp_path / 'out' / f'model_{method}.yaml')
        assert model.k == expected.models[method].k
        assert model.tau == expected.models[method].tau
        assert model.experiment == bag
    assert (tmp_path / 'out' / 'figures' / 'bode.png').exists()


def test_without_marks_the_segments_are_detected(lab, tmp_path, capsys):
    recording, _ = lab
    bag = write_bag(tmp_path / 'unmarked', recording, marks=False)
    assert identify_cli.main([bag, '--output', str(tmp_path / 'out'), '--no-figures']) == 0
    assert 'validated on step +2.5 V' in capsys.readouterr().out
    assert not (tmp_path / 'out' / 'figures').exists()


def test_options_choose_the_topic_and_the_validation_step(lab, tmp_path, capsys):
    recording, _ = lab
    bag = write_bag(tmp_path / 'renamed', recording, topic='/rig2/joint_states')
    code = identify_cli.main([bag, '--joint-states-topic', '/rig2/joint_states',
                              '--validation-amplitude', '-2.5', '--no-figures',
                              '--output', str(tmp_path / 'out')])
    assert code == 0
    assert 'validated on step -2.5 V' in capsys.readouterr().out


def assert_one_line_error(capsys, code, *words):
    out, err = capsys.readouterr()
    assert code == 1 and out == ''
    assert err.startswith('identify: error: ') and err.count('\n') == 1
    assert 'Traceback' not in err
    for word in words:
        assert word in err


def constant_recording(samples=3000, level=0.0):
    return Recording(stamp_ns=PERIOD_NS * np.arange(samples, dtype=np.int64),
                     u=np.full(samples, level), y=np.zeros(samples))


@pytest.mark.parametrize('recording, words', [
    (constant_recording(), ('constant input', 'no excitation')),
    (constant_recording(level=1.0), ('constant input',)),
    (Recording(stamp_ns=PERIOD_NS * np.arange(3000, dtype=np.int64),
               u=np.random.default_rng(1).uniform(-0.02, 0.02, 3000), y=np.zeros(3000)),
     ('no excitation',)),
    (constant_recording(samples=3), ('too short',)),
], ids=['zero-input', 'constant-input', 'no-excitation', 'three-samples'])
def test_unidentifiable_bags_fail_on_one_line(tmp_path, capsys, recording, words):
    bag = write_bag(tmp_path / 'bag', recording)
    assert_one_line_error(capsys, identify_cli.main([bag, '--output', str(tmp_path / 'o')]),
                          *words)
    assert not (tmp_path / 'o').exists()


def test_missing_joint_states_topic_fails_on_one_line(lab, tmp_path, capsys):
    recording, _ = lab
    bag = write_bag(tmp_path / 'other', recording, topic='/other')
    assert_one_line_error(capsys, identify_cli.main([bag]), 'no /joint_states topic',
                          '/other', '--joint-states-topic')


def test_a_bag_without_messages_on_the_topic_fails_on_one_line(tmp_path, capsys):
    with BagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
                      offered_qos_profiles=[make_qos_profile()])
    assert_one_line_error(capsys, identify_cli.main([str(tmp_path / 'empty')]), 'too short')


def test_a_missing_bag_and_bad_marks_fail_on_one_line(tmp_path, capsys):
    assert_one_line_error(capsys, identify_cli.main([str(tmp_path / 'nothing')]),
                          str(tmp_path / 'nothing'))
    broken = tmp_path / 'broken'
    with BagWriter(broken) as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
                      offered_qos_profiles=[make_qos_profile()])
        bag.add_topic('/experiment/segments', 'std_msgs/msg/String',
                      offered_qos_profiles=[make_qos_profile()])
        bag.write('/joint_states', joint_state_cdr(stamp_ns=0, position=0.0, velocity=0.0,
                                                   effort=0.0), log_time_ns=0, publish_time_ns=0)
        bag.write('/experiment/segments', string_cdr('{"not": "a mark"}'), log_time_ns=0,
                  publish_time_ns=0)
    assert_one_line_error(capsys, identify_cli.main([str(broken)]), 'not a segment mark')


def test_an_unwritable_output_fails_on_one_line(lab, tmp_path, capsys):
    _, bag = lab
    blocker = tmp_path / 'file'
    blocker.write_text('')
    assert_one_line_error(capsys, identify_cli.main([bag, '--output', str(blocker / 'x')]),
                          'cannot write')
