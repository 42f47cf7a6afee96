"""``identify BAG...``: identify the motor straight from bags, without DDS (Q5–Q9).

Reads each bag's ``joint_states`` (stamp, effort = u [V], velocity = y [rad/s]) and, when
the bag has them, its segment marks (``/experiment/segments``; without them the segments
are detected from u), runs :func:`pms_ident.pipeline.identify` — the routine the
``identifier`` node runs — prints its one-line summary and writes the model files,
``summary.txt`` and the figures under ``--output``.

Usage::

    ros2 run pms_ident identify recordings/lab_run --output identification/
    ros2 run pms_ident identify steps_bag sweep_bag --validation-amplitude 2.5

Exit codes: 0 identified, 1 the bags cannot be read or identified (one line on stderr),
2 bad usage.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from pms_ident import pipeline
from pms_ident.bag import BagReader, decode, read_joint_states
from pms_ident.errors import BagError, PmsIdentError
from pms_ident.segment_marks import SEGMENTS_TOPIC, decode_mark
from pms_sim.errors import PmsSimError

__all__ = ['main', 'read_recording']

_PROG = 'identify'
_STRING_TYPE = 'std_msgs/msg/String'


def read_recording(path: str, *, joint_states_topic: str = '/joint_states',
                   segments_topic: str = '/' + SEGMENTS_TOPIC) -> pipeline.Recording:
    """Read one bag into a :class:`pms_ident.pipeline.Recording`.

    Parameters
    ----------
    path : str
        Bag directory or storage file.
    joint_states_topic : str
        The sensor_msgs/msg/JointState topic.
    segments_topic : str
        The std_msgs/msg/String topic of the segment marks; ignored when the bag lacks it.

    Raises
    ------
    BagError
        The bag cannot be read, or lacks the joint_states topic.
    SegmentFormatError
        A segment mark is malformed.
    """
    with BagReader(path) as bag:
        if joint_states_topic not in bag.topics:
            raise BagError(f'{path}: no {joint_states_topic} topic (it has '
                           f'{", ".join(sorted(bag.topics)) or "no topics"}); pass '
                           '--joint-states-topic')
        states = read_joint_states(bag, topic=joint_states_topic)
        marks = ()
        info = bag.topics.get(segments_topic)
        if info is not None:
            if info.type != _STRING_TYPE:
                raise BagError(f'{path}: {segments_topic} is a {info.type}, not a '
                               f'{_STRING_TYPE} of segment marks')
            marks = tuple(decode_mark(decode(_STRING_TYPE, message.data).data)
                          for message in bag.messages(topics=[segments_topic]))
    return pipeline.Recording(stamp_ns=states.stamp_ns, u=states.effort, y=states.velocity,
                              marks=marks, name=str(path))


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=_PROG, description='Identify the PMS first-order model G(s) = k / (tau s + 1) '
        'from bags (step and frequency methods), validate it on a held-out step, and write '
        'model files and figures.')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='bag directory or .mcap file; several are joined in order')
    parser.add_argument('--output', default='identification',
                        help='directory for model_<method>.yaml, summary.txt and figures/ '
                        '(default: identification)')
    parser.add_argument('--validation-amplitude', type=float, default=2.5,
                        help='amplitude of the held-out validation step [V], signed; 0 holds '
                        'nothing out (default 2.5)')
    parser.add_argument('--joint-states-topic', default='/joint_states',
                        help='sensor_msgs/JointState topic (default /joint_states)')
    parser.add_argument('--segments-topic', default='/' + SEGMENTS_TOPIC,
                        help=f'segment marks topic (default /{SEGMENTS_TOPIC}); without it '
                        'the segments are detected from the input')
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
            recordings = [read_recording(path, joint_states_topic=args.joint_states_topic,
                                         segments_topic=args.segments_topic)
                          for path in args.bags]
        for warning in caught:
            print(f'{_PROG}: warning: {warning.message}', file=sys.stderr)
        result = pipeline.identify(recordings, validation_amplitude=args.validation_amplitude)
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
