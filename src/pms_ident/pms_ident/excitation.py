"""The experiment program (handout Q5 and Q8): what the experiment node commands, and when.

A :class:`Program` is read from flat ROS-parameter-style values (``step.amplitudes``,
``sine.start_frequency``, ...; :meth:`Program.from_parameters`) or from a YAML file
(:func:`load_program`), validated, and expanded into :class:`Part` s: rests, steps, sines,
chirps and PRBS stretches, each with its duration. :meth:`Program.segments` places them on
the planned time line as :class:`pms_ident.segment_marks.Segment` s and
:meth:`Program.command_at` gives the voltage planned at any time.

On a rig the samples decide the timing: :class:`ProgramRunner` is fed each sample instant
(the experiment node calls it on every ``joint_states`` message) and returns the command to
answer that sample with plus the segment marks to publish. Each part starts at the sample
instant where the previous one has lasted its duration, so a segment always lasts at least
its planned duration (a sine holds its whole cycles) and the marks carry the actual sample
instants, as :mod:`pms_ident.segment_marks` requires. Time is counted from the first sample.

Parameters (all voltages [V], times [s], frequencies [rad/s])
-------------------------------------------------------------
``sequence``: blocks to run in order, from ``step``, ``sine``, ``chirp``, ``prbs``;
``initial_rest``, ``final_rest``: 0 V before the first and after the last block.

- ``step.*``: ``amplitudes`` (each non-zero), ``hold`` and ``rest`` per step, ``repeats`` of
  the whole list, ``both_signs`` (each amplitude then its negative);
- ``sine.*``: ``amplitude``, ``offset``, ``start_frequency``, ``stop_frequency``,
  ``per_decade`` (frequencies start 10^(i / per_decade) up to stop), ``settle_cycles`` and
  ``measured_cycles`` per frequency, raised to last at least ``min_settle_time`` and
  ``min_measured_time`` (whole cycles; fast sines would otherwise be over in a few ms),
  ``rest`` between frequencies (0: back to back, each starting at phase 0);
- ``chirp.*``: ``amplitude``, ``offset``, ``start_frequency``, ``stop_frequency``,
  ``duration`` (exponential sweep), ``rest`` after it;
- ``prbs.*``: ``amplitude``, ``offset`` (levels offset +- amplitude), ``bit_time``,
  ``order`` (maximum-length sequence of 2^order - 1 bits), ``periods``, ``rest`` after it.

Example
-------
>>> program = Program.from_parameters({'sequence': ['step'], 'step.amplitudes': [1.0]})
>>> [(part.kind, part.duration) for part in program.parts()]
[('rest', 0.5), ('step', 0.3), ('rest', 0.3), ('step', 0.3), ('rest', 0.3), ('rest', 0.3)]
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any, Mapping

import yaml

from pms_ident.errors import PmsIdentError
from pms_ident.segment_marks import Segment, SegmentMark

__all__ = ['MAX_VOLTAGE', 'TARGETS',
           'BLOCKS', 'PARAMETER_DESCRIPTIONS', 'ProgramError', 'StepBlock',
           'SineBlock', 'ChirpBlock', 'PrbsBlock', 'Program', 'Part', 'RunnerStep',
           'ProgramRunner', 'load_program', 'describe']

#: The DAC range: no command may exceed +- this [V].
MAX_VOLTAGE = 2.5
#: What the experiment may drive: topic -> (largest |value|, unit). Setpoint programs run a
#: controller on the rig (handout Q13, Q18); 400 rad/s stays below the no-load speed.
TARGETS = {'voltage_command': (MAX_VOLTAGE, 'V'), 'velocity_setpoint': (400.0, 'rad/s'),
           'position_setpoint': (1000.0, 'rad')}
#: Blocks a program's ``sequence`` may name.
BLOCKS = ('step', 'sine', 'chirp', 'prbs')
#: A part ends at the first sample at least its duration minus this after its start [s];
#: far below any sample period, it only absorbs the rounding of stamps to float seconds.
_TIME_SLACK = 1e-9
#: Feedback taps (1-based, Fibonacci form) of maximum-length shift registers by order.
_PRBS_TAPS = {3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
              9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1)}


class ProgramError(PmsIdentError, ValueError):
    """An experiment program is invalid; the message names the parameter and the rule."""


@dataclasses.dataclass(frozen=True)
class StepBlock:
    """Steps from 0 V, each held then followed by a rest (handout Q5).

    Parameters
    ----------
    amplitudes : tuple of float
        Step sizes [V], each non-zero and within the DAC range.
    hold : float
        Time each step is held [s].
    rest : float
        Time at 0 V after each step [s].
    repeats : int
        How many times the whole list is run.
    both_signs : bool
        Follow each step by its negative.
    """

    amplitudes: tuple[float, ...] = (0.5, 1.0, 2.5)
    hold: float = 0.3
    rest: float = 0.3
    repeats: int = 1
    both_signs: bool = True

    def validate(self, limit: float = MAX_VOLTAGE) -> None:
        """Raise ProgramError for a value outside its range (``limit``: largest |value|)."""
        if not self.amplitudes:
            raise ProgramError('step.amplitudes must list at least one amplitude [V]')
        for amplitude in self.amplitudes:
            if amplitude == 0.0 or abs(amplitude) > limit:
                raise ProgramError(f'step.amplitudes must be non-zero and within +-{limit:g}'
                                   f', got {amplitude}')
        _positive('step.hold', self.hold)
        _positive('step.rest', self.rest)
        if self.repeats < 1:
            raise ProgramError(f'step.repeats must be >= 1, got {self.repeats}')

    def parts(self) -> list[Part]:
        """Return step, rest, step, rest, ..."""
        signs = (1.0, -1.0) if self.both_signs else (1.0,)
        parts = []
        for _ in range(self.repeats):
            for amplitude in self.amplitudes:
                for sign in signs:
                    parts += [Part(kind='step', duration=self.hold, amplitude=sign * amplitude),
                              Part(kind='rest', duration=self.rest)]
        return parts


@dataclasses.dataclass(frozen=True)
class SineBlock:
    """A stepped sine sweep, frequencies spaced evenly on a log scale (handout Q8).

    Parameters
    ----------
    amplitude : float
        Sine amplitude [V].
    offset : float
        Sine mean [V].
    start_frequency, stop_frequency : float
        First frequency, and the highest one allowed [rad/s].
    per_decade : int
        Frequencies per decade.
    settle_cycles, measured_cycles : int
        Whole cycles per frequency left to settle, and then measured (the fit's window).
    min_settle_time, min_measured_time : float
        The settling and the measured cycles last at least this long [s] (more whole cycles
        at high frequencies).
    rest : float
        Time at ``offset`` between frequencies [s] (0: back to back).
    """

    amplitude: float = 0.5
    offset: float = 0.0
    start_frequency: float = 2.0
    stop_frequency: float = 600.0
    per_decade: int = 5
    settle_cycles: int = 1
    measured_cycles: int = 2
    min_settle_time: float = 0.05
    min_measured_time: float = 0.2
    rest: float = 0.0

    def validate(self, limit: float = MAX_VOLTAGE) -> None:
        """Raise ProgramError for a value outside its range (``limit``: largest |value|)."""
        _in_range('sine', self.amplitude, self.offset, limit)
        _positive('sine.start_frequency', self.start_frequency)
        if self.stop_frequency < self.start_frequency:
            raise ProgramError(f'sine.stop_frequency ({self.stop_frequency} rad/s) must be at '
                               f'least sine.start_frequency ({self.start_frequency} rad/s)')
        if self.per_decade < 1:
            raise ProgramError(f'sine.per_decade must be >= 1, got {self.per_decade}')
        if self.settle_cycles < 0 or self.measured_cycles < 1:
            raise ProgramError('sine.settle_cycles must be >= 0 and sine.measured_cycles >= 1, '
                               f'got {self.settle_cycles} and {self.measured_cycles}')
        for name in ('min_settle_time', 'min_measured_time', 'rest'):
            _not_negative(f'sine.{name}', getattr(self, name))

    def frequencies(self) -> tuple[float, ...]:
        """Return start 10^(i / per_decade) for i = 0, 1, ... up to stop [rad/s]."""
        count = math.floor(self.per_decade * math.log10(self.stop_frequency
                                                        / self.start_frequency) + 1e-9) + 1
        return tuple(self.start_frequency * 10.0 ** (i / self.per_decade) for i in range(count))

    def parts(self) -> list[Part]:
        """Return one sine per frequency, with rests between them if ``rest`` > 0."""
        parts = []
        for frequency in self.frequencies():
            period = 2.0 * math.pi / frequency
            settle = max(self.settle_cycles, _cycles(self.min_settle_time, period))
            measured = max(self.measured_cycles, _cycles(self.min_measured_time, period))
            if parts and self.rest > 0.0:
                parts.append(Part(kind='rest', duration=self.rest, offset=self.offset))
            parts.append(Part(kind='sine', duration=(settle + measured) * period,
                              amplitude=self.amplitude, offset=self.offset, frequency=frequency,
                              settle_cycles=settle, measured_cycles=measured))
        return parts


@dataclasses.dataclass(frozen=True)
class ChirpBlock:
    """An exponential sine sweep from start to stop frequency, then a rest.

    Parameters
    ----------
    amplitude, offset : float
        Amplitude and mean [V].
    start_frequency, stop_frequency : float
        Instantaneous frequency at the start and at the end [rad/s].
    duration : float
        Sweep time [s].
    rest : float
        Time at 0 V after it [s].
    """

    amplitude: float = 0.5
    offset: float = 0.0
    start_frequency: float = 2.0
    stop_frequency: float = 600.0
    duration: float = 10.0
    rest: float = 0.3

    def validate(self, limit: float = MAX_VOLTAGE) -> None:
        """Raise ProgramError for a value outside its range (``limit``: largest |value|)."""
        _in_range('chirp', self.amplitude, self.offset, limit)
        _positive('chirp.start_frequency', self.start_frequency)
        if not self.stop_frequency > self.start_frequency:
            raise ProgramError(f'chirp.stop_frequency ({self.stop_frequency} rad/s) must be '
                               f'above chirp.start_frequency ({self.start_frequency} rad/s)')
        _positive('chirp.duration', self.duration)
        _not_negative('chirp.rest', self.rest)

    def parts(self) -> list[Part]:
        """Return the chirp and its rest."""
        return _with_rest(Part(kind='chirp', duration=self.duration, amplitude=self.amplitude,
                               offset=self.offset, frequency=self.start_frequency,
                               stop_frequency=self.stop_frequency), self.rest)


@dataclasses.dataclass(frozen=True)
class PrbsBlock:
    """A pseudo-random binary sequence (maximum length) between offset +- amplitude.

    Parameters
    ----------
    amplitude, offset : float
        Half the level difference, and the mean level [V].
    bit_time : float
        Time each bit is held [s].
    order : int
        Shift-register length n: the sequence repeats after 2^n - 1 bits (3 to 12).
    periods : int
        Whole sequences to run.
    rest : float
        Time at 0 V after it [s].
    """

    amplitude: float = 0.5
    offset: float = 0.0
    bit_time: float = 0.005
    order: int = 7
    periods: int = 2
    rest: float = 0.3

    def validate(self, limit: float = MAX_VOLTAGE) -> None:
        """Raise ProgramError for a value outside its range (``limit``: largest |value|)."""
        _in_range('prbs', self.amplitude, self.offset, limit)
        _positive('prbs.bit_time', self.bit_time)
        if self.order not in _PRBS_TAPS:
            raise ProgramError(f'prbs.order must be within {min(_PRBS_TAPS)} to '
                               f'{max(_PRBS_TAPS)}, got {self.order}')
        if self.periods < 1:
            raise ProgramError(f'prbs.periods must be >= 1, got {self.periods}')
        _not_negative('prbs.rest', self.rest)

    def parts(self) -> list[Part]:
        """Return the PRBS stretch and its rest."""
        bits = (2 ** self.order - 1) * self.periods
        return _with_rest(Part(kind='prbs', duration=bits * self.bit_time,
                               amplitude=self.amplitude, offset=self.offset,
                               bit_time=self.bit_time, order=self.order), self.rest)


@dataclasses.dataclass(frozen=True)
class Part:
    """One segment of a program before it is placed in time.

    Parameters
    ----------
    kind : {'rest', 'step', 'sine', 'chirp', 'prbs'}
        What the input does (see :mod:`pms_ident.segment_marks`).
    duration : float
        Planned length [s], > 0.
    amplitude, offset : float
        As in :class:`pms_ident.segment_marks.Segment` [V].
    frequency : float
        Sine frequency, or a chirp's start frequency [rad/s].
    settle_cycles, measured_cycles : int
        Sine cycles to settle and to measure.
    stop_frequency : float
        Chirp: the frequency at the end [rad/s].
    bit_time : float
        PRBS: time per bit [s].
    order : int
        PRBS: shift-register length.
    """

    kind: str
    duration: float
    amplitude: float = 0.0
    offset: float = 0.0
    frequency: float = 0.0
    settle_cycles: int = 0
    measured_cycles: int = 0
    stop_frequency: float = 0.0
    bit_time: float = 0.0
    order: int = 0

    def segment(self, *, index: int, start: float, end: float | None = None) -> Segment:
        """Return this part as a segment starting at ``start`` [s] (planned end by default).

        A chirp's mark carries its start frequency in ``frequency``.
        """
        sine = self.kind == 'sine'
        return Segment(index=index, kind=self.kind, start=start,
                       end=start + self.duration if end is None else end,
                       amplitude=self.amplitude, offset=self.offset,
                       frequency=self.frequency if self.kind in ('sine', 'chirp') else 0.0,
                       settle_cycles=self.settle_cycles if sine else 0,
                       measured_cycles=self.measured_cycles if sine else 0)

    def command(self, time: float, *, segment: Segment) -> float:
        """Return the voltage [V] commanded at ``time`` [s] within ``segment`` (this part).

        Rests, steps and sines follow :meth:`pms_ident.segment_marks.Segment.command`, the law
        identification assumes; chirps and PRBS follow this module's laws.
        """
        if self.kind == 'chirp':
            elapsed = time - segment.start
            ratio = self.stop_frequency / self.frequency
            # exponential sweep: w(t) = w0 ratio^(t / T), phase = integral of w
            phase = (self.frequency * self.duration / math.log(ratio)
                     * math.expm1(elapsed / self.duration * math.log(ratio)))
            return self.offset + self.amplitude * math.sin(phase)
        if self.kind == 'prbs':
            bits = _prbs_bits(self.order)
            bit = bits[int((time - segment.start) / self.bit_time + _TIME_SLACK) % len(bits)]
            return self.offset + (self.amplitude if bit else -self.amplitude)
        return float(segment.command(time))


@dataclasses.dataclass(frozen=True)
class Program:
    """A whole experiment program: blocks in order between two rests.

    Parameters
    ----------
    sequence : tuple of str
        Blocks to run in order (each of :data:`BLOCKS`, repeats allowed).
    initial_rest, final_rest : float
        Time at 0 V before the first and after the last block [s].
    step, sine, chirp, prbs : block
        The blocks' settings.
    limit : float
        Largest |command| of the target (2.5 V for voltage; see :data:`TARGETS`).
    """

    sequence: tuple[str, ...] = ('step', 'sine')
    initial_rest: float = 0.5
    final_rest: float = 0.3
    step: StepBlock = StepBlock()
    sine: SineBlock = SineBlock()
    chirp: ChirpBlock = ChirpBlock()
    prbs: PrbsBlock = PrbsBlock()
    limit: float = MAX_VOLTAGE

    def validate(self) -> None:
        """Raise ProgramError unless every block and the sequence are valid."""
        if not self.sequence:
            raise ProgramError(f'sequence must name at least one of {", ".join(BLOCKS)}')
        for name in self.sequence:
            if name not in BLOCKS:
                raise ProgramError(f'sequence entries must be one of {", ".join(BLOCKS)}, '
                                   f'got {name!r}')
        _not_negative('initial_rest', self.initial_rest)
        _not_negative('final_rest', self.final_rest)
        for name in BLOCKS:
            getattr(self, name).validate(self.limit)

    def parts(self) -> tuple[Part, ...]:
        """Return the program expanded into parts, in order."""
        parts = [Part(kind='rest', duration=self.initial_rest)] if self.initial_rest else []
        for name in self.sequence:
            parts += getattr(self, name).parts()
        if self.final_rest:
            parts.append(Part(kind='rest', duration=self.final_rest))
        return tuple(parts)

    @property
    def duration(self) -> float:
        """Planned length of the whole program [s] (a rig adds up to a sample per part)."""
        return math.fsum(part.duration for part in self.parts())

    def segments(self, *, start: float = 0.0) -> tuple[Segment, ...]:
        """Return the parts placed back to back from ``start`` [s], numbered from 0."""
        segments, time = [], start
        for index, part in enumerate(self.parts()):
            segments.append(part.segment(index=index, start=time))
            time = segments[-1].end
        return tuple(segments)

    def command_at(self, time: float) -> float:
        """Return the voltage [V] planned at ``time`` [s] after the start (0 V outside).

        Examples
        --------
        >>> program = Program()
        >>> program.command_at(0.6), program.command_at(1.2)
        (0.5, -0.5)
        """
        parts = self.parts()
        for part, segment in zip(parts, self.segments()):
            if segment.start <= time < segment.end:
                return part.command(time, segment=segment)
        return 0.0

    def to_parameters(self) -> dict[str, Any]:
        """Return the program as flat parameters (``step.hold``, ...), the node's names."""
        values: dict[str, Any] = {'sequence': list(self.sequence),
                                  'initial_rest': self.initial_rest,
                                  'final_rest': self.final_rest}
        for name in BLOCKS:
            for key, value in dataclasses.asdict(getattr(self, name)).items():
                values[f'{name}.{key}'] = list(value) if isinstance(value, tuple) else value
        return values

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any], *,
                        limit: float = MAX_VOLTAGE) -> 'Program':
        """Build and validate a program from flat parameters; missing ones take defaults.

        Parameters
        ----------
        values : mapping
            Names as :meth:`to_parameters` gives them. Integers are accepted for float
            parameters.
        limit : float
            Largest |command| of the target (:data:`TARGETS`).

        Raises
        ------
        ProgramError
            An unknown name, a value of the wrong type, or an invalid program.
        """
        defaults = cls().to_parameters()
        unknown = sorted(set(values) - set(defaults))
        if unknown:
            raise ProgramError(f'unknown program parameter(s): {", ".join(unknown)}; '
                               f'known: {", ".join(defaults)}')
        merged = {name: _typed(name, values[name], default) if name in values else default
                  for name, default in defaults.items()}
        blocks = {}
        for block, kind in (('step', StepBlock), ('sine', SineBlock), ('chirp', ChirpBlock),
                            ('prbs', PrbsBlock)):
            fields = {key.split('.', 1)[1]: value for key, value in merged.items()
                      if key.startswith(block + '.')}
            if block == 'step':
                fields['amplitudes'] = tuple(fields['amplitudes'])
            blocks[block] = kind(**fields)
        program = cls(sequence=tuple(merged['sequence']), initial_rest=merged['initial_rest'],
                      final_rest=merged['final_rest'], limit=limit, **blocks)
        program.validate()
        return program


#: What each program parameter is, with its unit (the experiment node's descriptors).
PARAMETER_DESCRIPTIONS: dict[str, str] = {
    'sequence': f'blocks to run in order, each one of: {", ".join(BLOCKS)}',
    'initial_rest': 'time at 0 V before the first block [s]',
    'final_rest': 'time at 0 V after the last block [s]',
    'step.amplitudes': 'step sizes from 0, each non-zero, within the target range [V]',
    'step.hold': 'time each step is held [s]',
    'step.rest': 'time at 0 V after each step [s]',
    'step.repeats': 'times the whole list of steps is run [1]',
    'step.both_signs': 'follow each step by its negative',
    'sine.amplitude': 'sine amplitude [V]',
    'sine.offset': 'sine mean [V]',
    'sine.start_frequency': 'first sine frequency [rad/s]',
    'sine.stop_frequency': 'highest sine frequency allowed [rad/s]',
    'sine.per_decade': 'sine frequencies per decade [1]',
    'sine.settle_cycles': 'whole cycles per frequency left to settle [1]',
    'sine.measured_cycles': 'whole cycles per frequency measured after settling [1]',
    'sine.min_settle_time': 'settling lasts at least this long, in whole cycles [s]',
    'sine.min_measured_time': 'measured cycles last at least this long, in whole cycles [s]',
    'sine.rest': 'time at the offset between frequencies (0: back to back) [s]',
    'chirp.amplitude': 'chirp amplitude [V]',
    'chirp.offset': 'chirp mean [V]',
    'chirp.start_frequency': 'chirp frequency at its start [rad/s]',
    'chirp.stop_frequency': 'chirp frequency at its end [rad/s]',
    'chirp.duration': 'chirp sweep time [s]',
    'chirp.rest': 'time at 0 V after the chirp [s]',
    'prbs.amplitude': 'PRBS levels are offset +- amplitude [V]',
    'prbs.offset': 'PRBS mean level [V]',
    'prbs.bit_time': 'time each PRBS bit is held [s]',
    'prbs.order': f'PRBS shift-register length, {min(_PRBS_TAPS)} to {max(_PRBS_TAPS)} '
                  '(2^order - 1 bits) [1]',
    'prbs.periods': 'whole PRBS sequences to run [1]',
    'prbs.rest': 'time at 0 V after the PRBS [s]',
}


def load_program(path: str | Path, *, limit: float = MAX_VOLTAGE) -> Program:
    """Read a program from a YAML file (``limit``: largest |command|, see :data:`TARGETS`).

    The file is either a ROS 2 parameter file for the experiment node (``experiment:`` or
    ``/**:`` then ``ros__parameters:``), so it also works with ``--params-file``, or a plain
    mapping of the same parameters; nested mappings stand for dotted names
    (``step: {hold: 0.3}`` is ``step.hold``).

    Raises
    ------
    ProgramError
        The file cannot be read, is not YAML, or does not hold a valid program.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ProgramError(f'cannot read program file {path}: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ProgramError(f'program file {path} is not valid YAML: '
                           f'{" ".join(str(error).split())}') from None
    if isinstance(data, dict) and len(data) == 1:
        (node,) = data.values()
        if isinstance(node, dict) and isinstance(node.get('ros__parameters'), dict):
            data = node['ros__parameters']
    if not isinstance(data, dict):
        raise ProgramError(f'program file {path} must hold a mapping of program parameters')
    try:
        return Program.from_parameters(_flatten(data), limit=limit)
    except ProgramError as error:
        raise ProgramError(f'program file {path}: {error}') from None


def describe(part: Part, unit: str = 'V') -> str:
    """Return a short human description of a part, e.g. 'step +0.5 V for 0.3 s'.

    Parameters
    ----------
    part : Part
        The part.
    unit : str
        The target's unit: V for voltage_command, rad/s or rad for a setpoint.

    Examples
    --------
    >>> describe(Part(kind='sine', duration=9.42, amplitude=0.5, frequency=2.0,
    ...               settle_cycles=1, measured_cycles=2))
    'sine 0.5 V at 2 rad/s (0.318 Hz), 1 + 2 cycles, 9.42 s'
    >>> describe(Part(kind='rest', duration=0.1), 'rad/s')
    'rest at 0 rad/s for 0.1 s'
    """
    about = f' about {part.offset:g} {unit}' if part.offset else ''
    if part.kind == 'step':
        return f'step {part.amplitude:+g} {unit}{about} for {part.duration:.3g} s'
    if part.kind == 'sine':
        return (f'sine {part.amplitude:g} {unit}{about} at {part.frequency:.4g} rad/s '
                f'({part.frequency / (2.0 * math.pi):.3g} Hz), {part.settle_cycles} + '
                f'{part.measured_cycles} cycles, {part.duration:.3g} s')
    if part.kind == 'chirp':
        return (f'chirp {part.amplitude:g} {unit}{about} from {part.frequency:.4g} to '
                f'{part.stop_frequency:.4g} rad/s in {part.duration:.3g} s')
    if part.kind == 'prbs':
        return (f'prbs +-{part.amplitude:g} {unit}{about}, order {part.order}, bit '
                f'{part.bit_time:.3g} s, {part.duration:.3g} s')
    return f'rest at {part.offset:g} {unit} for {part.duration:.3g} s'


@dataclasses.dataclass(frozen=True)
class RunnerStep:
    """What to do on one sample.

    Attributes
    ----------
    command : float
        Voltage to answer the sample with [V] (0 V once the program is done).
    marks : tuple of SegmentMark
        Marks to publish, in order (an end mark before the next start mark).
    started : Segment or None
        The segment that starts at this sample, if any (for progress logs).
    done : bool
        The program has finished; ``command`` is 0 V.
    """

    command: float
    marks: tuple[SegmentMark, ...] = ()
    started: Segment | None = None
    done: bool = False


class ProgramRunner:
    """Run a program sample by sample: the command to answer each sample with, and marks.

    Parameters
    ----------
    program : Program
        A validated program.

    Examples
    --------
    >>> runner = ProgramRunner(Program.from_parameters({'sequence': ['step'],
    ...                                                 'step.amplitudes': [1.0]}))
    >>> first = runner.advance(0.0)
    >>> first.command, first.marks[0].event, first.started.kind
    (0.0, 'start', 'rest')
    """

    def __init__(self, program: Program) -> None:
        self._parts = program.parts()
        self._position = -1
        self._segment: Segment | None = None
        self._last_time: float | None = None
        self._start_time: float | None = None
        self._done = False

    @property
    def count(self) -> int:
        """Number of segments in the program."""
        return len(self._parts)

    @property
    def position(self) -> int:
        """Index of the running segment (-1 before the first sample)."""
        return self._position

    @property
    def part(self) -> Part | None:
        """The part running now: None before the first sample and when done."""
        return None if self._done or self._position < 0 else self._parts[self._position]

    @property
    def start_time(self) -> float | None:
        """Instant of the first sample, the program's time origin [s] (None before it)."""
        return self._start_time

    @property
    def done(self) -> bool:
        """Whether the program has finished."""
        return self._done

    def advance(self, time: float) -> RunnerStep:
        """Return what to do at the sample instant ``time`` [s] (non-decreasing).

        The first call starts the program. A part ends at the first sample at least its
        duration after its start; that sample starts the next part (or finishes the
        program: the last end mark and 0 V).
        """
        if self._done:
            return RunnerStep(command=0.0, done=True)
        self._last_time = time
        marks: list[SegmentMark] = []
        if self._segment is None:
            self._start_time = time
            return self._start(0, time, marks)
        if time - self._segment.start < self._parts[self._position].duration - _TIME_SLACK:
            return RunnerStep(command=self._command(time))
        marks.append(SegmentMark('end', dataclasses.replace(self._segment, end=time)))
        if self._position + 1 == len(self._parts):
            self._done = True
            return RunnerStep(command=0.0, marks=tuple(marks), done=True)
        return self._start(self._position + 1, time, marks)

    def abort(self) -> tuple[SegmentMark, ...]:
        """Stop the program; return the running segment's end mark (completed false).

        The segment ends at the last sample seen; nothing is returned when no sample came
        after its start (its start mark alone then describes it).
        """
        segment, time = self._segment, self._last_time
        self._done = True
        if segment is None or time is None or not time > segment.start:
            return ()
        return (SegmentMark('end', dataclasses.replace(segment, end=time), completed=False),)

    def _start(self, position: int, time: float, marks: list[SegmentMark]) -> RunnerStep:
        self._position = position
        self._segment = self._parts[position].segment(index=position, start=time)
        marks.append(SegmentMark('start', self._segment))
        return RunnerStep(command=self._command(time), marks=tuple(marks),
                          started=self._segment)

    def _command(self, time: float) -> float:
        return self._parts[self._position].command(time, segment=self._segment)


def _cycles(duration: float, period: float) -> int:
    """Whole cycles of ``period`` that last at least ``duration`` [s]."""
    return math.ceil(duration / period - 1e-9)


def _with_rest(part: Part, rest: float) -> list[Part]:
    return [part, Part(kind='rest', duration=rest)] if rest > 0.0 else [part]


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ProgramError(f'{name} must be > 0, got {value}')


def _not_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ProgramError(f'{name} must be >= 0, got {value}')


def _in_range(block: str, amplitude: float, offset: float, limit: float) -> None:
    _positive(f'{block}.amplitude', amplitude)
    if not abs(offset) + amplitude <= limit:
        raise ProgramError(f'{block}: |offset| + amplitude must stay within {limit:g} '
                           f'(the target range), got {abs(offset) + amplitude:g}')


def _typed(name: str, value: Any, default: Any) -> Any:
    """Return ``value`` converted to the type of ``default``, or raise ProgramError."""
    def wrong() -> ProgramError:
        return ProgramError(f'{name} must be {_type_name(default)}, got {value!r}')

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise wrong()
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong()
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise wrong()
        return float(value)
    if isinstance(default, list):
        if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
            raise wrong()
        items = list(value)
        kind = type(default[0])
        if kind is float and all(isinstance(item, (int, float)) and not isinstance(item, bool)
                                 for item in items):
            return [float(item) for item in items]
        if kind is str and all(isinstance(item, str) for item in items):
            return items
        raise wrong()
    return value


def _type_name(default: Any) -> str:
    if isinstance(default, bool):
        return 'true or false'
    if isinstance(default, list):
        return 'a list of ' + ('numbers' if isinstance(default[0], float) else 'strings')
    return {int: 'an integer', float: 'a number'}.get(type(default), 'a string')


def _flatten(data: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    flat = {}
    for key, value in data.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(_flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


@functools.cache
def _prbs_bits(order: int) -> tuple[int, ...]:
    """Return one period (2^order - 1 bits) of the maximum-length sequence of ``order``."""
    taps = _PRBS_TAPS[order]
    state = [1] * order
    bits = []
    for _ in range(2 ** order - 1):
        bits.append(state[-1])
        feedback = 0
        for tap in taps:
            feedback ^= state[tap - 1]
        state = [feedback] + state[:-1]
    return tuple(bits)
