"""``identify BAG|TABLE...``: identify the motor straight from recordings, without DDS (Q5–Q9).

Bags: reads each bag's ``joint_states`` (sample instant, effort = u [V], velocity =
y [rad/s]) and, when the bag has them, its segment marks (``/experiment/segments``;
without them the segments are detected from u). Recordings of other drivers:

- ``--input-topic TOPIC``: the input is a std_msgs/Float64 topic (JointState without
  effort, e.g. ros2_control's joint_state_broadcaster); each value is held from its log
  time until the next (:func:`pms_ident.identification.recordings.hold_commands`);
- ``--joint NAME``: the joint of a multi-joint JointState (default: the first);
- a JointState whose ``velocity`` is empty gives the speed from ``position`` by the
  central difference (:func:`pms_ident.identification.recordings.speed_from_position`);
- sample instants are the header stamps, or the log times when every stamp is zero.

Tables (any path that is not a bag: ``.csv``, ``.txt``): ``--columns t,u,y`` (header
names or indices from 0), ``--y-unit`` rad/s, rpm, deg/s, or a position in rad or deg.

Then :func:`pms_ident.pipeline.identify` — the routine the ``identifier`` node runs —
prints its one-line summary and writes the model files (``model_output_error.yaml``, the
whole-record fit, on every recording), ``summary.txt`` and the figures under
``--output``.

Usage::

    ros2 run pms_ident identify recordings/lab_run --output identification/
    ros2 run pms_ident identify steps_bag sweep_bag --validation-amplitude 2.5
    ros2 run pms_ident identify other_robot_bag --input-topic /voltage_command --joint wheel
    ros2 run pms_ident identify clean.csv --columns t_s,u_V,omega_rad_s --input-before 0

Exit codes: 0 identified, 1 the recordings cannot be read or identified (one line on
stderr), 2 bad usage.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pms_ident import pipeline
from pms_ident.bag import BagReader, decode, read_joint_states
from pms_ident.errors import BagError, PmsIdentError
from pms_ident.identification.recordings import (
    POSITION_UNITS, SPEED_UNITS, hold_commands, read_table, speed_from_position)
from pms_ident.segment_marks import SEGMENTS_TOPIC, decode_mark
from pms_sim.errors import PmsSimError

__all__ = ['main', 'read_recording', 'read_table_recording']

_PROG = 'identify'
_STRING_TYPE = 'std_msgs/msg/String'
_FLOAT64_TYPE = 'std_msgs/msg/Float64'
_BAG_SUFFIXES = ('.mcap', '.mcap.zstd', '.db3')


def read_recording(path: str, *, joint_states_topic: str = '/joint_states',
                   segments_topic: str = '/' + SEGMENTS_TOPIC, input_topic: str = '',
                   joint: str | None = None) -> pipeline.Recording:
    """Read one bag into a :class:`pms_ident.pipeline.Recording`.

    Parameters
    ----------
    path : str
        Bag directory or storage file.
    joint_states_topic : str
        The sensor_msgs/msg/JointState topic.
    segments_topic : str
        The std_msgs/msg/String topic of the segment marks; ignored when the bag lacks it.
    input_topic : str
        A std_msgs/msg/Float64 topic holding the input [V] ('' : the JointState effort).
    joint : str, optional
        The joint to read (default: the first of each message).

    Raises
    ------
    BagError
        The bag cannot be read, lacks a topic, or has no input or speed.
    SegmentFormatError
        A segment mark is malformed.
    IdentificationError
        The input topic has no command within the recording.
    """
    with BagReader(path) as bag:
        if joint_states_topic not in bag.topics:
            raise BagError(f'{path}: no {joint_states_topic} topic (it has '
                           f'{", ".join(sorted(bag.topics)) or "no topics"}); pass '
                           '--joint-states-topic')
        states = read_joint_states(bag, topic=joint_states_topic, joint=joint)
        if len(states) == 0:
            raise BagError(f'{path}: too short: {joint_states_topic} has no message')
        stamp_ns = states.stamp_ns
        if not stamp_ns.any():
            stamp_ns = states.log_time_ns  # a publisher that leaves the header unstamped
        y = states.velocity
        if 'velocity' in states.empty:
            if 'position' in states.empty:
                raise BagError(f'{path}: {joint_states_topic} carries neither velocity nor '
                               'position')
            y = speed_from_position(t=stamp_ns * 1e-9, position=states.position)
        u = states.effort
        if input_topic:
            u, keep = _held_input(bag, path, input_topic, stamp_ns)
            stamp_ns, y = stamp_ns[keep], y[keep]
        elif 'effort' in states.empty:
            raise BagError(f'{path}: {joint_states_topic} carries no effort, so the bag '
                           'holds no input; pass --input-topic TOPIC (a std_msgs/Float64 '
                           'of the applied voltage)')
        marks = ()
        info = bag.topics.get(segments_topic)
        if info is not None:
            if info.type != _STRING_TYPE:
                raise BagError(f'{path}: {segments_topic} is a {info.type}, not a '
                               f'{_STRING_TYPE} of segment marks')
            marks = tuple(decode_mark(decode(_STRING_TYPE, message.data).data)
                          for message in bag.messages(topics=[segments_topic]))
    return pipeline.Recording(stamp_ns=stamp_ns, u=u, y=y, marks=marks, name=str(path))


def _held_input(bag: BagReader, path: str, topic: str,
                stamp_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the held input at the samples it covers, and which samples those are."""
    info = bag.topics.get(topic)
    if info is None or info.type != _FLOAT64_TYPE:
        found = info.type if info else 'missing'
        raise BagError(f'{path}: input topic {topic} is not a {_FLOAT64_TYPE} ({found})')
    messages = list(bag.messages(topics=[topic]))
    values = np.array([decode(_FLOAT64_TYPE, m.data).data for m in messages])
    times = np.array([m.log_time_ns for m in messages], dtype=np.int64)
    keep, u = hold_commands(sample_ns=stamp_ns, command_ns=times, values=values)
    return u, keep


def read_table_recording(path: str, *, columns: tuple[str, str, str],
                         y_unit: str) -> pipeline.Recording:
    """Read a CSV or text table into a :class:`pms_ident.pipeline.Recording`.

    See :func:`pms_ident.identification.recordings.read_table`.
    """
    t, u, y = read_table(path, columns=columns, y_unit=y_unit)
    return pipeline.Recording(stamp_ns=np.round(t * 1e9).astype(np.int64), u=u, y=y,
                              name=str(path))


def _is_table(path: str) -> bool:
    return Path(path).is_file() and not path.endswith(_BAG_SUFFIXES)


def _columns(text: str) -> tuple[str, str, str]:
    parts = tuple(part.strip() for part in text.split(','))
    if len(parts) != 3 or not all(parts):
        raise argparse.ArgumentTypeError(f'need three columns t,u,y, got {text!r}')
    return parts


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=_PROG, description='Identify the first-order model G(s) = k e^{-theta s} / '
        '(tau s + 1) from bags or tables (whole-record, step and frequency methods), '
        'validate it, and write model files and figures.')
    parser.add_argument('bags', nargs='+', metavar='BAG|TABLE',
                        help='bag directory or .mcap file, or a CSV/text table; several '
                        'are joined in order')
    parser.add_argument('--output', default='identification',
                        help='directory for model_<method>.yaml, summary.txt and figures/ '
                        '(default: identification)')
    parser.add_argument('--validation-amplitude', type=float, default=2.5,
                        help='amplitude of the held-out validation step [V], signed; 0 holds '
                        'nothing out (default 2.5)')
    parser.add_argument('--input-before', type=float, default=None, metavar='U0',
                        help='input held before the first sample [V], for a record that '
                        'starts at the instant the input changed (e.g. 0 for a step logged '
                        'from the step on)')
    parser.add_argument('--joint-states-topic', default='/joint_states',
                        help='sensor_msgs/JointState topic (default /joint_states)')
    parser.add_argument('--joint', default=None,
                        help='joint of a multi-joint JointState (default: the first)')
    parser.add_argument('--input-topic', default='',
                        help='std_msgs/Float64 topic of the input [V] when the JointState '
                        'has no effort; each value is held from its log time to the next')
    parser.add_argument('--segments-topic', default='/' + SEGMENTS_TOPIC,
                        help=f'segment marks topic (default /{SEGMENTS_TOPIC}); without it '
                        'the segments are detected from the input')
    parser.add_argument('--columns', type=_columns, default=('0', '1', '2'),
                        help='table columns t [s], u [V], y: header names or indices '
                        '(default 0,1,2)')
    parser.add_argument('--y-unit', default='rad/s', choices=[*SPEED_UNITS, *POSITION_UNITS],
                        help="unit of the table's y: a speed, or a position (rad, deg) "
                        'differentiated to a speed (default rad/s)')
    parser.add_argument('--no-figures', action='store_true', help='write no figures')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line tool.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; ``sys.argv[1:]`` if omitted.

    Returns
    -------
    int
        0 when identified, 1 when a bag cannot be read or identified.
    """
    args = _parser().parse_args(argv)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter('always')
            recordings = [
                read_table_recording(path, columns=args.columns, y_unit=args.y_unit)
                if _is_table(path) else
                read_recording(path, joint_states_topic=args.joint_states_topic,
                               segments_topic=args.segments_topic,
                               input_topic=args.input_topic, joint=args.joint)
                for path in args.bags]
        for warning in caught:
            print(f'{_PROG}: warning: {warning.message}', file=sys.stderr)
        result = pipeline.identify(recordings, validation_amplitude=args.validation_amplitude,
                                   input_before=args.input_before)
        pipeline.write_outputs(result, args.output, figures=not args.no_figures)
    except (PmsIdentError, PmsSimError) as error:
        print(f'{_PROG}: error: {" ".join(str(error).split())}', file=sys.stderr)
        return 1
    except OSError as error:
        print(f'{_PROG}: error: cannot write {args.output}: {error.strerror}', file=sys.stderr)
        return 1
    print(result.summary())
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
