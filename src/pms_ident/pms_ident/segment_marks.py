"""Segment marks of an experiment: what the input does when, in one shared format.

The experiment node publishes them and identification reads them (live or from a bag), so
neither has to guess the experiment from the data.

Topic
-----
``experiment/segments`` (relative, so it follows the rig's namespace), type
``std_msgs/msg/String``, QoS reliable + transient local with a depth of at least twice the
number of segments (1000 is plenty), so a recorder or identifier that joins late still gets
every mark. Each segment produces two messages whose ``data`` is one JSON object:

- at its start, ``event`` ``"start"`` with the full segment and its *planned* end;
- at its end, ``event`` ``"end"`` with the full segment again, its *actual* end, and
  ``completed`` (false when the experiment was aborted during the segment).

Either message alone describes the segment, so a bag that starts or stops mid-experiment
still yields its segments. Example (one line on the wire)::

    {"format": "pms_ident/segment", "version": 1, "event": "start", "completed": true,
     "segment": {"index": 4, "kind": "sine", "start": 12.0, "end": 21.42,
                 "amplitude": 0.5, "offset": 0.0, "frequency": 2.0,
                 "settle_cycles": 1, "measured_cycles": 2}}

Times
-----
Times are seconds on the clock that stamps ``joint_states`` (``header.stamp`` as float
seconds; sim time under ``use_sim_time``). ``start`` is the sample instant at which the
segment's first command is issued: it is held over the next sample interval, so it shows in
``joint_states.effort`` of the *next* sample (SPEC §3). A segment therefore owns the samples
with ``start < t <= end``, and ``end`` is the instant the next segment's first command is
issued.

Kinds and their parameters
--------------------------
- ``rest``: the input is held at ``offset`` [V] (normally 0 V) so the motor settles.
- ``step``: at ``start`` the input jumps from ``offset`` [V] to ``offset + amplitude`` [V]
  (``amplitude`` non-zero, either sign) and holds it until ``end``.
- ``sine``: ``offset + amplitude sin(frequency (t - start))`` [V] commanded at each sample
  instant t (:meth:`Segment.command`), ``frequency`` in rad/s;
  the first ``settle_cycles`` whole cycles let the transient die out, the next
  ``measured_cycles`` whole cycles are the ones to fit (0: every whole cycle left).
- ``chirp``, ``prbs``: broadband excitation around ``offset`` with peak ``amplitude``; format
  version 1 carries no further parameters for them (identification does not use them yet).

Decoding ignores unknown keys, so a newer sender may add fields within version 1.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Iterable

import numpy as np

from pms_ident.errors import PmsIdentError

__all__ = ['SEGMENTS_TOPIC', 'FORMAT', 'VERSION', 'KINDS', 'EVENTS', 'SegmentFormatError',
           'Segment', 'SegmentMark', 'encode_mark', 'decode_mark', 'segments_from_marks']

#: Topic of the segment marks (relative name).
SEGMENTS_TOPIC = 'experiment/segments'
#: Value of the ``format`` key of every mark.
FORMAT = 'pms_ident/segment'
#: Format version this module writes and the newest it reads.
VERSION = 1
#: Segment kinds.
KINDS = ('step', 'sine', 'chirp', 'prbs', 'rest')
#: Mark events.
EVENTS = ('start', 'end')

_FLOAT_FIELDS = ('start', 'end', 'amplitude', 'offset', 'frequency')
_INT_FIELDS = ('index', 'settle_cycles', 'measured_cycles')


class SegmentFormatError(PmsIdentError, ValueError):
    """A segment or a segment mark is malformed; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Segment:
    """One segment of an experiment.

    Parameters
    ----------
    index : int
        Position in the experiment, from 0; unique within it.
    kind : {'step', 'sine', 'chirp', 'prbs', 'rest'}
        What the input does (see the module docstring).
    start : float
        Instant the segment's first command is issued [s]; it owns samples with
        ``start < t <= end``.
    end : float
        Instant the next segment's first command is issued [s] (planned or actual).
    amplitude : float
        Step size, or sine / broadband peak amplitude [V].
    offset : float
        Level before the step, the rest level, or the sine's mean [V].
    frequency : float
        Sine frequency [rad/s]; 0 for the other kinds.
    settle_cycles : int
        Sine: whole cycles left out of the fit while the transient dies out.
    measured_cycles : int
        Sine: whole cycles fitted after the settling ones (0: all whole cycles left).
    """

    index: int
    kind: str
    start: float
    end: float
    amplitude: float = 0.0
    offset: float = 0.0
    frequency: float = 0.0
    settle_cycles: int = 0
    measured_cycles: int = 0

    def __post_init__(self) -> None:
        for name in _INT_FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise SegmentFormatError(
                    f'segment {name} must be an integer >= 0, got {value!r}')
        if self.kind not in KINDS:
            raise SegmentFormatError(
                f'segment {self.index}: kind must be one of {", ".join(KINDS)}, '
                f'got {self.kind!r}')
        for name in _FLOAT_FIELDS:
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not math.isfinite(value)):
                raise SegmentFormatError(
                    f'segment {self.index}: {name} must be a finite number, got {value!r}')
            object.__setattr__(self, name, float(value))
        if not self.end > self.start:
            raise SegmentFormatError(
                f'segment {self.index}: end {self.end!r} s must be after start '
                f'{self.start!r} s')
        if self.kind == 'step' and self.amplitude == 0.0:
            raise SegmentFormatError(f'segment {self.index}: a step needs a non-zero amplitude')
        if self.kind == 'sine' and not (self.amplitude > 0.0 and self.frequency > 0.0):
            raise SegmentFormatError(
                f'segment {self.index}: a sine needs amplitude > 0 V and frequency > 0 '
                f'rad/s, got {self.amplitude!r} V, {self.frequency!r} rad/s')

    @property
    def duration(self) -> float:
        """Length of the segment [s]."""
        return self.end - self.start

    @property
    def period(self) -> float:
        """Sine period 2 pi / frequency [s]; raises for other kinds."""
        if self.kind != 'sine':
            raise SegmentFormatError(f'segment {self.index} is a {self.kind}, not a sine')
        return 2.0 * math.pi / self.frequency

    def measured_window(self) -> tuple[float, float]:
        """Return the sine's measured whole cycles as (from, to) [s].

        Returns
        -------
        tuple of float
            ``start + settle_cycles period`` and ``measured_cycles`` periods later (with
            ``measured_cycles == 0``: every whole cycle that fits before ``end``).

        Raises
        ------
        SegmentFormatError
            Not a sine, or no whole measured cycle fits before ``end``.
        """
        period = self.period
        begin = self.start + self.settle_cycles * period
        # a millionth of a period of slack absorbs rounding of the times
        available = math.floor((self.end - begin) / period + 1e-6)
        cycles = self.measured_cycles or available
        if cycles < 1 or cycles > available:
            raise SegmentFormatError(
                f'segment {self.index}: {self.duration:.6g} s holds '
                f'{self.duration / period:.3g} cycles at {self.frequency:.6g} rad/s, fewer '
                f'than {self.settle_cycles} settling + {max(cycles, 1)} measured')
        return begin, begin + cycles * period

    def command(self, time: float | np.ndarray) -> float | np.ndarray:
        """Return the voltage [V] the experiment commands at ``time`` [s].

        The command issued at a sample instant is held until the next one, so it shows in
        the next sample's u. Defined for start <= time < end (not checked, so arrays work)
        and for the kinds identification uses: rest, step and sine (phase 0 at ``start``,
        which segment detection relies on to recover ``start``).

        Raises
        ------
        SegmentFormatError
            A chirp or prbs segment: format version 1 defines no command law for them.
        """
        if self.kind == 'sine':
            return self.offset + self.amplitude * np.sin(self.frequency * (time - self.start))
        if self.kind in ('chirp', 'prbs'):
            raise SegmentFormatError(
                f'segment {self.index}: format version {VERSION} defines no command law for '
                f'a {self.kind}')
        level = self.offset + (self.amplitude if self.kind == 'step' else 0.0)
        return level + np.zeros_like(time) if isinstance(time, np.ndarray) else level

    def to_dict(self) -> dict[str, Any]:
        """Return the segment as the JSON-ready mapping used in marks."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Any) -> 'Segment':
        """Build a segment from a mark's ``segment`` mapping (unknown keys ignored).

        Raises
        ------
        SegmentFormatError
            Not a mapping, a required key is missing, or a value is invalid.
        """
        if not isinstance(data, dict):
            raise SegmentFormatError(f'segment must be a JSON object, got {type(data).__name__}')
        missing = [key for key in ('index', 'kind', 'start', 'end') if key not in data]
        if missing:
            raise SegmentFormatError(f'segment lacks {", ".join(missing)}')
        fields = {field.name for field in dataclasses.fields(cls)}
        return cls(**{key: value for key, value in data.items() if key in fields})


@dataclasses.dataclass(frozen=True)
class SegmentMark:
    """One message on ``experiment/segments``.

    Parameters
    ----------
    event : {'start', 'end'}
        Published when the segment starts (planned end) or ends (actual end).
    segment : Segment
        The full segment description.
    completed : bool
        End marks: False when the experiment was aborted during the segment.
    """

    event: str
    segment: Segment
    completed: bool = True

    def __post_init__(self) -> None:
        if self.event not in EVENTS:
            raise SegmentFormatError(f"mark event must be 'start' or 'end', got {self.event!r}")
        if not isinstance(self.segment, Segment):
            raise SegmentFormatError('mark segment must be a Segment')
        if not isinstance(self.completed, bool):
            raise SegmentFormatError(f'mark completed must be true or false, got '
                                     f'{self.completed!r}')


def encode_mark(mark: SegmentMark) -> str:
    """Return the JSON text of ``mark`` for ``std_msgs/msg/String.data``.

    Examples
    --------
    >>> step = Segment(index=0, kind='step', start=1.0, end=2.0, amplitude=0.5)
    >>> decode_mark(encode_mark(SegmentMark('start', step))).segment == step
    True
    """
    return json.dumps({'format': FORMAT, 'version': VERSION, 'event': mark.event,
                       'completed': mark.completed, 'segment': mark.segment.to_dict()},
                      separators=(',', ':'), allow_nan=False)


def decode_mark(text: str) -> SegmentMark:
    """Parse one ``experiment/segments`` message.

    Parameters
    ----------
    text : str
        The message's ``data``.

    Raises
    ------
    SegmentFormatError
        The text is not a version-1 segment mark; the message says which part is wrong.
    """
    if not isinstance(text, str):
        raise SegmentFormatError(f'segment mark must be text, got {type(text).__name__}')
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise SegmentFormatError(f'segment mark is not JSON ({error.msg} at character '
                                 f'{error.pos}): {text[:60]!r}') from None
    if not isinstance(data, dict) or data.get('format') != FORMAT:
        raise SegmentFormatError(f'not a segment mark (no "format": "{FORMAT}"): {text[:60]!r}')
    version = data.get('version')
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= VERSION:
        raise SegmentFormatError(
            f'segment mark version {version!r} is not supported (this reader knows 1 to '
            f'{VERSION}); update pms_ident')
    return SegmentMark(event=data.get('event'), segment=Segment.from_dict(data.get('segment')),
                       completed=data.get('completed', True))


def segments_from_marks(marks: Iterable[SegmentMark]) -> tuple[Segment, ...]:
    """Merge start and end marks into one segment per index, sorted by start.

    An end mark's segment (actual end) wins over its start mark's (planned end). A segment
    with only a start mark (the recording stopped, or its end mark was lost) keeps its
    planned end, cut at the next segment's start. Repeated identical marks (transient-local
    re-delivery) are harmless.

    Raises
    ------
    SegmentFormatError
        Two marks of one index disagree on anything but the end, or segments overlap.
    """
    starts: dict[int, Segment] = {}
    ends: dict[int, Segment] = {}
    for mark in marks:
        table = starts if mark.event == 'start' else ends
        known = table.get(mark.segment.index)
        if known is not None and known != mark.segment:
            raise SegmentFormatError(
                f'two {mark.event} marks for segment {mark.segment.index} disagree')
        table[mark.segment.index] = mark.segment
    for index, ended in ends.items():
        started = starts.get(index)
        if started is not None and dataclasses.replace(started, end=ended.end) != ended:
            raise SegmentFormatError(f'start and end marks of segment {index} disagree')
    segments = sorted({**starts, **ends}.values(), key=lambda segment: segment.start)
    for position, (before, after) in enumerate(zip(segments, segments[1:])):
        if before.index not in ends and before.start < after.start < before.end:
            segments[position] = before = dataclasses.replace(before, end=after.start)
        if after.start < before.end:
            raise SegmentFormatError(
                f'segments {before.index} and {after.index} overlap: {before.end:.6f} s > '
                f'{after.start:.6f} s')
    return tuple(segments)
