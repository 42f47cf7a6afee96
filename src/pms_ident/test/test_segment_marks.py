"""Segment marks: the JSON format on experiment/segments, merging, and robust decoding."""

import dataclasses
import json
import math

import numpy as np
import pytest

from pms_ident.errors import PmsIdentError
from pms_ident.segment_marks import (
    FORMAT, SEGMENTS_TOPIC, Segment, SegmentFormatError, SegmentMark, decode_mark,
    encode_mark, segments_from_marks)

SEGMENTS = [
    Segment(index=0, kind='rest', start=10.0, end=10.5),
    Segment(index=1, kind='step', start=10.5, end=11.5, amplitude=-2.5),
    Segment(index=2, kind='sine', start=11.5, end=11.5 + 3 * math.pi, amplitude=0.5,
            offset=0.1, frequency=2.0, settle_cycles=1, measured_cycles=2),
    Segment(index=3, kind='chirp', start=21.0, end=31.0, amplitude=0.5),
    Segment(index=4, kind='prbs', start=31.0, end=41.0, amplitude=1.0),
]


def _wire(**changes):
    """Return a valid start mark as a JSON object, with top-level or segment keys changed."""
    data = json.loads(encode_mark(SegmentMark('start', SEGMENTS[1])))
    for key, value in changes.items():
        if key in data:
            data[key] = value
        else:
            data['segment'][key] = value
    return json.dumps(data)


def test_topic_is_relative():
    assert not SEGMENTS_TOPIC.startswith('/')


@pytest.mark.parametrize('segment', SEGMENTS, ids=[s.kind for s in SEGMENTS])
@pytest.mark.parametrize('event', ['start', 'end'])
def test_round_trip(segment, event):
    mark = SegmentMark(event, segment, completed=event == 'start')
    text = encode_mark(mark)
    assert json.loads(text)['format'] == FORMAT
    assert decode_mark(text) == mark


def test_integer_times_become_floats():
    segment = Segment(index=0, kind='rest', start=1, end=2)
    assert isinstance(segment.start, float) and segment == decode_mark(
        encode_mark(SegmentMark('start', segment))).segment


def test_unknown_keys_are_ignored():
    assert decode_mark(_wire(label='added by a newer sender')).segment == SEGMENTS[1]


@pytest.mark.parametrize('text, message', [
    ('{"format": "pms_ident/segment", "version": 1,', 'not JSON'),
    ('[1, 2]', 'not a segment mark'),
    (json.dumps({'format': 'other'}), 'not a segment mark'),
    (_wire(version=2), 'version 2 is not supported'),
    (_wire(version=True), 'version True'),
    (_wire(event='middle'), "'start' or 'end'"),
    (_wire(completed='yes'), 'completed'),
    (_wire(segment=[]), 'JSON object'),
    (_wire(kind='ramp'), 'kind must be one of'),
    (_wire(start=None), 'start must be a finite number'),
    (_wire(amplitude=float('nan')), 'amplitude must be a finite number'),
    (_wire(amplitude=True), 'amplitude must be a finite number'),
    (_wire(end=10.5), 'must be after start'),
    (_wire(amplitude=0.0), 'non-zero amplitude'),
    (_wire(kind='sine', frequency=0.0), 'frequency > 0'),
    (_wire(index=-1), 'index must be an integer >= 0'),
    (_wire(settle_cycles=1.5), 'settle_cycles must be an integer'),
], ids=['truncated', 'array', 'other-format', 'newer-version', 'bool-version', 'event',
        'completed', 'segment-not-object', 'kind', 'missing-time', 'nan', 'bool-number',
        'empty', 'zero-step', 'sine-frequency', 'index', 'cycles'])
def test_decode_rejects_with_a_clear_message(text, message):
    with pytest.raises(SegmentFormatError, match=message):
        decode_mark(text)


def test_decode_rejects_missing_keys_by_name():
    data = json.loads(_wire())
    del data['segment']['kind'], data['segment']['end']
    with pytest.raises(SegmentFormatError, match='segment lacks kind, end'):
        decode_mark(json.dumps(data))


def test_format_errors_are_package_errors_and_value_errors():
    assert issubclass(SegmentFormatError, PmsIdentError)
    assert issubclass(SegmentFormatError, ValueError)


def test_decode_rejects_bytes():
    with pytest.raises(SegmentFormatError, match='must be text'):
        decode_mark(encode_mark(SegmentMark('start', SEGMENTS[0])).encode())


def test_end_mark_gives_the_actual_end():
    planned, actual = SEGMENTS[1], dataclasses.replace(SEGMENTS[1], end=11.2)
    merged = segments_from_marks([SegmentMark('start', planned),
                                  SegmentMark('end', actual, completed=False)])
    assert merged == (actual,)


def test_marks_merge_in_time_order_and_tolerate_repeats():
    marks = [SegmentMark(event, segment) for segment in reversed(SEGMENTS)
             for event in ('start', 'end', 'start')]
    assert segments_from_marks(marks) == tuple(SEGMENTS)


def test_either_mark_alone_describes_the_segment():
    marks = [SegmentMark('end', SEGMENTS[0]), SegmentMark('start', SEGMENTS[1])]
    assert segments_from_marks(marks) == tuple(SEGMENTS[:2])


def test_start_only_segment_is_cut_at_the_next_start():
    lost_end = dataclasses.replace(SEGMENTS[0], end=12.0)
    merged = segments_from_marks([SegmentMark('start', lost_end),
                                  SegmentMark('start', SEGMENTS[1])])
    assert merged == tuple(SEGMENTS[:2])


@pytest.mark.parametrize('marks, message', [
    ([SegmentMark('start', SEGMENTS[1]),
      SegmentMark('start', dataclasses.replace(SEGMENTS[1], amplitude=1.0))], 'disagree'),
    ([SegmentMark('start', SEGMENTS[1]),
      SegmentMark('end', dataclasses.replace(SEGMENTS[1], kind='rest'))], 'disagree'),
    ([SegmentMark('end', dataclasses.replace(SEGMENTS[0], end=11.0)),
      SegmentMark('end', SEGMENTS[1])], 'overlap'),
], ids=['two-starts', 'start-vs-end', 'overlap'])
def test_inconsistent_marks_are_refused(marks, message):
    with pytest.raises(SegmentFormatError, match=message):
        segments_from_marks(marks)


def test_measured_window_of_a_sine():
    sine = SEGMENTS[2]
    assert sine.measured_window() == pytest.approx((11.5 + math.pi, 11.5 + 3 * math.pi))
    every = dataclasses.replace(sine, settle_cycles=0, measured_cycles=0)
    assert every.measured_window() == pytest.approx((11.5, 11.5 + 3 * math.pi))


@pytest.mark.parametrize('segment, message', [
    (dataclasses.replace(SEGMENTS[2], measured_cycles=3), 'fewer than 1 settling'),
    (dataclasses.replace(SEGMENTS[2], end=11.5 + math.pi, measured_cycles=0), 'fewer than'),
    (SEGMENTS[1], 'not a sine'),
], ids=['too-many-cycles', 'no-measured-cycle', 'not-a-sine'])
def test_measured_window_refuses(segment, message):
    with pytest.raises(SegmentFormatError, match=message):
        segment.measured_window()


@pytest.mark.parametrize('segment, expected', [
    (SEGMENTS[0], [0.0, 0.0, 0.0]),
    (SEGMENTS[1], [-2.5, -2.5, -2.5]),
    (SEGMENTS[2], [0.1, 0.1 + 0.5 * math.sin(1.0), 0.1 + 0.5 * math.sin(2.0)]),
], ids=['rest', 'step', 'sine-phase-0-at-start'])
def test_command_law(segment, expected):
    times = segment.start + np.array([0.0, 0.5, 1.0])
    assert segment.command(times) == pytest.approx(expected, abs=1e-12)
    assert segment.command(float(times[1])) == pytest.approx(expected[1], abs=1e-12)


@pytest.mark.parametrize('segment', SEGMENTS[3:], ids=['chirp', 'prbs'])
def test_command_law_is_not_defined_for_broadband_kinds(segment):
    with pytest.raises(SegmentFormatError, match='no command law'):
        segment.command(segment.start)
