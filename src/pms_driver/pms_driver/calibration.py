"""Calibration shared by the hardware backends: raw codes <-> SI units, ranges, channels.

Hardware independent (no pyserial, no comedilib), so every conversion is tested directly.
The conventions, for both the serial bridge and a Comedi card:

- encoder: angle [rad] = 2 pi count / counts_per_rev (a negative count per rev reverses);
- tachometer, potentiometer: raw = per_unit * value + offset, raw in ADC counts (bridge)
  or volts (Comedi, after the card's range);
- DAC: voltage [V] = volts_per_code * code + offset, code clamped to the DAC's codes;
- Comedi analog range: code 0 .. maxdata spans [low, high] linearly (as comedi_to_phys).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from pms_driver.errors import DriverError

__all__ = ['CalibrationError', 'AREFS', 'EncoderCalibration', 'LinearCalibration',
           'DacCalibration', 'AnalogRange', 'select_range', 'Unwrapper', 'ChannelSpec',
           'ChannelMap', 'tach_counts_per_rad_s']

#: analog references a Comedi channel may use (comedilib AREF_GROUND, ...)
AREFS = ('ground', 'common', 'diff', 'other')


class CalibrationError(DriverError, ValueError):
    """A calibration, range or channel setting is invalid; the message names it."""


def _check_finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CalibrationError(f'{name} must be a finite number, got {value!r}')


def _check_nonzero(name: str, value: float) -> None:
    _check_finite(name, value)
    if value == 0:
        raise CalibrationError(f'{name} must not be zero')


def _check_whole(name: str, value: int, *, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise CalibrationError(f'{name} must be a whole number >= {minimum}, got {value!r}')


@dataclasses.dataclass(frozen=True, kw_only=True)
class EncoderCalibration:
    """Encoder counts to shaft angle.

    Parameters
    ----------
    counts_per_rev : int
        Counts per revolution (x4 quadrature: 4 x lines); negative reverses the direction.
    """

    counts_per_rev: int

    def __post_init__(self) -> None:
        if isinstance(self.counts_per_rev, bool) or not isinstance(self.counts_per_rev, int) \
                or self.counts_per_rev == 0:
            raise CalibrationError(f'counts_per_rev must be a non-zero whole number, got '
                                   f'{self.counts_per_rev!r}')

    def angle(self, count: int) -> float:
        """Return the angle [rad] of ``count`` counts from zero.

        Examples
        --------
        >>> EncoderCalibration(counts_per_rev=2048).angle(512)
        1.5707963267948966
        """
        return count * (2.0 * math.pi) / self.counts_per_rev


@dataclasses.dataclass(frozen=True, kw_only=True)
class LinearCalibration:
    """A linear sensor: raw = per_unit * value + offset (tachometer, potentiometer).

    Parameters
    ----------
    per_unit : float
        Raw units per physical unit (e.g. ADC counts per rad/s, V per rad); non-zero,
        negative when the sensor is wired reversed.
    offset : float
        Raw reading at zero (counts or V).
    """

    per_unit: float
    offset: float = 0.0

    def __post_init__(self) -> None:
        _check_nonzero('per_unit', self.per_unit)
        _check_finite('offset', self.offset)

    def to_physical(self, raw: float) -> float:
        """Return the physical value of the reading ``raw``."""
        return (raw - self.offset) / self.per_unit

    def to_raw(self, value: float) -> float:
        """Return the reading expected for the physical ``value``."""
        return value * self.per_unit + self.offset


def tach_counts_per_rad_s(*, volts_per_rad_s: float, adc_volts_per_count: float) -> float:
    """Return ADC counts per rad/s from the tachometer constant and the ADC step.

    Parameters
    ----------
    volts_per_rad_s : float
        Tachometer output [V per rad/s] at the ADC input.
    adc_volts_per_count : float
        ADC step [V per count].

    Examples
    --------
    >>> tach_counts_per_rad_s(volts_per_rad_s=0.02, adc_volts_per_count=0.0004)
    50.0
    """
    _check_nonzero('volts_per_rad_s', volts_per_rad_s)
    _check_nonzero('adc_volts_per_count', adc_volts_per_count)
    return volts_per_rad_s / adc_volts_per_count


@dataclasses.dataclass(frozen=True, kw_only=True)
class AnalogRange:
    """A Comedi channel range: codes 0 .. maxdata span [low, high] linearly.

    Parameters
    ----------
    low, high : float
        Physical value at code 0 and at code ``maxdata`` (V for voltage ranges).
    maxdata : int
        Largest code (4095 for 12 bits, 65535 for 16 bits).
    """

    low: float
    high: float
    maxdata: int

    def __post_init__(self) -> None:
        _check_finite('low', self.low)
        _check_finite('high', self.high)
        if not self.high > self.low:
            raise CalibrationError(f'range high ({self.high}) must exceed low ({self.low})')
        _check_whole('maxdata', self.maxdata, minimum=1)

    @property
    def step(self) -> float:
        """Value of one code step."""
        return (self.high - self.low) / self.maxdata

    def to_physical(self, code: int) -> float:
        """Return the value of ``code``."""
        return self.low + code * self.step

    def to_code(self, value: float) -> int:
        """Return the nearest code to ``value``, clamped to 0 .. maxdata."""
        code = round((value - self.low) / self.step)
        return min(max(code, 0), self.maxdata)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DacCalibration:
    """DAC codes to output voltage: voltage = volts_per_code * code + offset.

    Parameters
    ----------
    volts_per_code : float
        Output per code step [V]; non-zero.
    code_min, code_max : int
        Codes the DAC accepts.
    offset : float
        Output at code 0 [V].
    """

    volts_per_code: float
    code_min: int
    code_max: int
    offset: float = 0.0

    def __post_init__(self) -> None:
        _check_nonzero('volts_per_code', self.volts_per_code)
        _check_finite('offset', self.offset)
        for name in ('code_min', 'code_max'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise CalibrationError(f'{name} must be a whole number, got {value!r}')
        if self.code_max <= self.code_min:
            raise CalibrationError(f'code_max ({self.code_max}) must exceed code_min '
                                   f'({self.code_min})')

    @classmethod
    def symmetric(cls, *, volts_per_code: float, code_limit: int,
                  offset: float = 0.0) -> DacCalibration:
        """Make a bipolar DAC with codes -code_limit .. +code_limit (the serial bridge's)."""
        _check_whole('code_limit', code_limit, minimum=1)
        return cls(volts_per_code=volts_per_code, code_min=-code_limit, code_max=code_limit,
                   offset=offset)

    @classmethod
    def from_range(cls, analog_range: AnalogRange, *, gain: float = 1.0,
                   offset: float = 0.0) -> DacCalibration:
        """Make the DAC of a Comedi output range, corrected by measured ``gain``, ``offset``.

        The card outputs ``gain * nominal + offset`` for a nominal range voltage; the
        returned calibration gives the code that produces a wanted voltage.
        """
        _check_nonzero('gain', gain)
        _check_finite('offset', offset)
        return cls(volts_per_code=analog_range.step * gain, code_min=0,
                   code_max=analog_range.maxdata, offset=analog_range.low * gain + offset)

    @property
    def voltage_min(self) -> float:
        """Lowest voltage the DAC can output [V]."""
        return min(self.to_voltage(self.code_min), self.to_voltage(self.code_max))

    @property
    def voltage_max(self) -> float:
        """Highest voltage the DAC can output [V]."""
        return max(self.to_voltage(self.code_min), self.to_voltage(self.code_max))

    def to_code(self, voltage: float) -> int:
        """Return the code nearest to ``voltage`` [V], clamped to the DAC's codes.

        Examples
        --------
        >>> dac = DacCalibration.symmetric(volts_per_code=2.5 / 2047, code_limit=2047)
        >>> dac.to_code(1.0), dac.to_code(-9.0)
        (819, -2047)
        """
        code = round((voltage - self.offset) / self.volts_per_code)
        return min(max(code, self.code_min), self.code_max)

    def to_voltage(self, code: int) -> float:
        """Return the output [V] at ``code``."""
        return code * self.volts_per_code + self.offset


def select_range(ranges: Sequence[tuple[float, float]], *, low: float, high: float) -> int:
    """Return the index of the narrowest range that covers [low, high].

    Parameters
    ----------
    ranges : sequence of (float, float)
        (min, max) of each range the channel offers, in its index order.
    low, high : float
        Span the signal must fit in (e.g. -2.5, 2.5 V).

    Raises
    ------
    CalibrationError
        No range covers the span; the message lists the ranges.

    Examples
    --------
    >>> select_range([(-10.0, 10.0), (-5.0, 5.0), (-1.0, 1.0)], low=-2.5, high=2.5)
    1
    """
    covering = [(hi - lo, index) for index, (lo, hi) in enumerate(ranges)
                if lo <= low and high <= hi]
    if not covering:
        offered = ', '.join(f'[{lo:g}, {hi:g}]' for lo, hi in ranges) or 'none'
        raise CalibrationError(f'no range covers [{low:g}, {high:g}]; the channel offers '
                               f'{offered}; choose a range index explicitly or reduce the span')
    return min(covering)[1]


class Unwrapper:
    """Extend a wrapping hardware counter (encoder, timestamp) to an unbounded integer.

    Each update adds the shortest signed step from the previous reading, so the counter
    must be read at least once per half wrap.

    Parameters
    ----------
    bits : int
        Counter width [bits].
    signed : bool
        Whether the first reading is two's complement (it sets the starting value).

    Examples
    --------
    >>> unwrap = Unwrapper(bits=8, signed=False)
    >>> [unwrap.update(raw) for raw in (250, 255, 3, 1)]
    [250, 255, 259, 257]
    """

    def __init__(self, *, bits: int, signed: bool) -> None:
        _check_whole('bits', bits, minimum=2)
        self._modulus = 1 << bits
        self._half = 1 << (bits - 1)
        self._signed = signed
        self._raw: int | None = None
        self._value = 0

    def reset(self) -> None:
        """Forget the history: the next reading starts afresh."""
        self._raw = None

    def update(self, raw: int) -> int:
        """Return the unwrapped value of the reading ``raw``."""
        raw %= self._modulus
        if self._raw is None:
            self._value = raw - self._modulus if self._signed and raw >= self._half else raw
        else:
            self._value += (raw - self._raw + self._half) % self._modulus - self._half
        self._raw = raw
        return self._value


@dataclasses.dataclass(frozen=True, kw_only=True)
class ChannelSpec:
    """Where one signal is wired on a Comedi card.

    Parameters
    ----------
    subdevice : int or None
        Subdevice index; None for the first subdevice of the right type.
    channel : int
        Channel on the subdevice.
    range : int or None
        Range index; None for the narrowest range that covers the signal.
    aref : str
        Analog reference, one of :data:`AREFS`.
    """

    subdevice: int | None
    channel: int
    range: int | None = None
    aref: str = 'ground'

    def __post_init__(self) -> None:
        if self.subdevice is not None:
            _check_whole('subdevice', self.subdevice, minimum=0)
        _check_whole('channel', self.channel, minimum=0)
        if self.range is not None:
            _check_whole('range', self.range, minimum=0)
        if self.aref not in AREFS:
            raise CalibrationError(f'aref must be one of {", ".join(AREFS)}, got {self.aref!r}')


@dataclasses.dataclass(frozen=True, kw_only=True)
class ChannelMap:
    """Which Comedi channel carries each PMS signal.

    Parameters
    ----------
    command : ChannelSpec
        Analog output driving the servo amplifier input.
    tach : ChannelSpec
        Analog input reading the tachometer.
    encoder : ChannelSpec or None
        Counter reading the encoder (quadrature); None when the angle comes from the
        potentiometer.
    potentiometer : ChannelSpec or None
        Analog input reading the output potentiometer; used for the angle without encoder.
    """

    command: ChannelSpec
    tach: ChannelSpec
    encoder: ChannelSpec | None = None
    potentiometer: ChannelSpec | None = None

    def __post_init__(self) -> None:
        if (self.encoder is None) == (self.potentiometer is None):
            raise CalibrationError('the angle needs exactly one source: an encoder counter '
                                   'channel or a potentiometer channel')
        pot = self.potentiometer
        tach = self.tach
        if pot is not None and (pot.subdevice, pot.channel) == (tach.subdevice, tach.channel):
            raise CalibrationError(f'tachometer and potentiometer are both on channel '
                                   f'{pot.channel}; give them different channels')

    @property
    def position_source(self) -> str:
        """'encoder' or 'potentiometer'."""
        return 'encoder' if self.encoder is not None else 'potentiometer'
