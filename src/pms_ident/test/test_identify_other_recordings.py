"""``identify`` on recordings it did not design: bags of a third-party writer, tables.

Bags are written by rosbags' own ``rosbags.rosbag2.Writer`` (MCAP, no segment marks), as
another driver's recorder would; truth within 2 % (k), 5 % (tau), 1 ms (dead time).
"""

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from pms_ident import identify_cli
from pms_ident.identification import simulate_first_order
from pms_sim.first_order import load_model

STORE = get_typestore(Stores.ROS2_JAZZY)
EV3 = Path('/work/shared/data/ev3-large-motor')
REFERENCE = Path('/work/shared/data/rosbag2-jazzy-reference/rec_js')
K, TAU, DELAY = 40.0, 0.04, 3e-3  # rad/s per V, s, s
START_NS = 1_700_000_000 * 10**9


def step_from_rest(*, rate=500.0, rest=0.2, hold=1.0, amplitude=0.8, noise=0.05):
    """Return t [s], u [V], y [rad/s], position [rad] of a step after ``rest`` s at rest."""
    t = np.arange(round((rest + hold) * rate) + 1) / rate
    u = np.where(t > rest + 0.5 / rate, amplitude, 0.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=DELAY)
    position = np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))))
    return t, u, y + np.random.default_rng(2).normal(0.0, noise, t.size), position


def joint_state(stamp_ns, names, position, velocity, effort):
    header = STORE.types['std_msgs/msg/Header'](
        stamp=STORE.types['builtin_interfaces/msg/Time'](
            sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9)),
        frame_id='')
    message = STORE.types['sensor_msgs/msg/JointState'](
        header=header, name=names, position=np.array(position, dtype=float),
        velocity=np.array(velocity, dtype=float), effort=np.array(effort, dtype=float))
    return bytes(STORE.serialize_cdr(message, 'sensor_msgs/msg/JointState'))


def write_bag(path, t, u, y, position, *, joints=('motor',), effort=True, velocity=True,
              input_topic='', stamps=True):
    """Write one JointState per sample (and the input on its own topic) with rosbags."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        states = writer.add_connection('/joint_states', 'sensor_msgs/msg/JointState',
                                       typestore=STORE)
        command = (writer.add_connection(input_topic, 'std_msgs/msg/Float64', typestore=STORE)
                   if input_topic else None)
        for n, stamp in enumerate(START_NS + np.round(t * 1e9).astype(np.int64)):
            if command is not None and n + 1 < t.size:
                # the driver logs the value it will hold over the next interval
                data = STORE.serialize_cdr(STORE.types['std_msgs/msg/Float64'](
                    data=float(u[n + 1])), 'std_msgs/msg/Float64')
                writer.write(command, int(stamp) + 1000, bytes(data))
            count = len(joints)
            pick = [joints.index('motor')] if 'motor' in joints else [0]
            values = [np.full(count, 0.5) for _ in range(3)]
            for array, value in zip(values, (position[n], y[n], u[n])):
                array[pick] = value
            writer.write(states, int(stamp) + 150_000, joint_state(
                stamp if stamps else 0, list(joints), values[0],
                values[1] if velocity else [], values[2] if effort else []))
    return str(path)


def identify(args, capsys):
    code = identify_cli.main([*args, '--no-figures', '--validation-amplitude', '0'])
    out, err = capsys.readouterr()
    return code, out, err


def check_model(directory, *, delay=True):
    model = load_model(Path(directory) / 'model_output_error.yaml')
    assert model.k == pytest.approx(K, rel=0.02)
    assert model.tau == pytest.approx(TAU, rel=0.05)
    if delay:
        assert model.delay == pytest.approx(DELAY, abs=1e-3)
    return model


def test_a_step_from_rest_with_a_short_baseline(tmp_path, capsys):
    bag = write_bag(tmp_path / 'bag', *step_from_rest())
    code, out, err = identify([bag, '--output', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    check_model(tmp_path / 'out')
    # 0.2 s = 5 tau of flat baseline is settled: the step method runs as well
    step = load_model(tmp_path / 'out' / 'model_step_nonlinear.yaml')
    assert step.k == pytest.approx(K, rel=0.02) and 'recommended: ' in out


def test_no_effort_and_the_input_on_its_own_topic(tmp_path, capsys):
    bag = write_bag(tmp_path / 'bag', *step_from_rest(), effort=False,
                    input_topic='/voltage_command')
    code, _, err = identify([bag, '--output', str(tmp_path / 'without')], capsys)
    assert code == 1 and 'pass --input-topic' in err and len(err.splitlines()) == 1
    code, _, err = identify([bag, '--input-topic', '/voltage_command',
                             '--output', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    check_model(tmp_path / 'out')


def test_a_multi_joint_joint_state(tmp_path, capsys):
    bag = write_bag(tmp_path / 'bag', *step_from_rest(), joints=('left', 'motor', 'right'))
    code, _, err = identify([bag, '--joint', 'motor', '--output', str(tmp_path / 'out')],
                            capsys)
    assert code == 0, err
    check_model(tmp_path / 'out')
    code, _, err = identify([bag, '--joint', 'elbow', '--output', str(tmp_path / 'x')],
                            capsys)
    assert code == 1 and "no joint 'elbow'" in err and len(err.splitlines()) == 1


def test_empty_velocity_comes_from_the_position_and_unstamped_from_log_times(
        tmp_path, capsys):
    t, u, y, position = step_from_rest(noise=0.0)
    bag = write_bag(tmp_path / 'bag', t, u, y, position, velocity=False, stamps=False)
    code, _, err = identify([bag, '--output', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    check_model(tmp_path / 'out')


@pytest.mark.parametrize('case, message', [
    ('constant', 'constant input'),
    ('nan-velocity', 'y has 601 NaN or inf values'),
    ('three-samples', 'too short: 3 samples'),
    ('time-backwards', 'sample times must increase strictly'),
], ids=['constant', 'nan-velocity', 'three-samples', 'time-backwards'])
def test_bad_data_give_one_line_and_exit_1(tmp_path, capsys, case, message):
    t, u, y, position = step_from_rest()
    if case == 'constant':
        u = np.full_like(u, 0.8)
    elif case == 'nan-velocity':
        y = np.full_like(y, np.nan)
    elif case == 'three-samples':
        t, u, y, position = t[:3], u[:3], y[:3], position[:3]
    elif case == 'time-backwards':
        t = t.copy()
        t[300] = t[290]
    bag = write_bag(tmp_path / 'bag', t, u, y, position)
    code, out, err = identify([bag, '--output', str(tmp_path / 'out')], capsys)
    assert code == 1 and out == ''
    assert len(err.splitlines()) == 1 and message in err and 'Traceback' not in err


@pytest.mark.skipif(not REFERENCE.is_dir(), reason='the shared reference bags are not here')
def test_the_jazzy_reference_bag_has_no_input_and_says_so(tmp_path, capsys):
    code, _, err = identify([str(REFERENCE), '--output', str(tmp_path / 'out')], capsys)
    assert code == 1 and 'carries no effort' in err and len(err.splitlines()) == 1


@pytest.mark.skipif(not EV3.is_dir(), reason='the shared EV3 data are not here')
def test_the_ev3_step_via_the_table_and_via_a_bag(tmp_path, capsys):
    csv = str(EV3 / 'clean.csv')
    code, _, err = identify([csv, '--columns', 't_s,u_V,omega_rad_s', '--input-before', '0',
                             '--output', str(tmp_path / 'csv')], capsys)
    assert code == 0, err
    t, u, y = np.loadtxt(csv, delimiter=',', skiprows=1).T
    bag = write_bag(tmp_path / 'bag', t, u, y, np.zeros_like(t))
    code, _, err = identify([bag, '--input-before', '0', '--output', str(tmp_path / 'bag_out')],
                            capsys)
    assert code == 0, err
    for directory in ('csv', 'bag_out'):
        model = load_model(tmp_path / directory / 'model_output_error.yaml')
        assert model.k == pytest.approx(2.118, rel=0.02) and 0.070 < model.tau < 0.092
