"""The ``comedi`` backend: a DAQ card through comedilib (Debian's ``python3-comedilib``).

An analog output drives the servo amplifier, an analog input reads the tachometer, and a
counter subdevice reads the encoder (or, on a card without one, an analog input reads the
output potentiometer). Every read and write is a synchronous instruction (``data_read``,
``data_write``), so :meth:`ComediBackend.sample` measures at the tick and
:meth:`ComediBackend.apply` changes the output at once: the timing contract of
:mod:`pms_driver.backend` holds with the card's conversion time as the only delay.

The module is imported lazily under its short names (``open``, ``data_read``,
``SUBD_AO``, ...), which every python3-comedilib since 2017 provides. All scaling, range
selection and channel checks are in :mod:`pms_driver.calibration`; this module is only the
thin comedilib layer. The counter must already count the encoder in quadrature (x4): how
to configure that is board-specific (e.g. ``INSN_CONFIG_SET_COUNTER_MODE`` on NI cards),
so it is left to the card's set-up; the backend reads and unwraps it.
"""

from __future__ import annotations

import math
import time
from types import ModuleType
from typing import NamedTuple

from pms_driver.calibration import (AnalogRange, CalibrationError, ChannelMap, ChannelSpec,
                                    DacCalibration, EncoderCalibration, LinearCalibration,
                                    Unwrapper, select_range)
from pms_driver.errors import BackendError, BackendUnavailable
from pms_sim.simulator import Sample

__all__ = ['ComediBackend', 'import_comedi']

_MISSING = ("backend 'comedi' needs python3-comedilib (apt install python3-comedilib); "
            'it is not installed')
_POSITION_SOURCES = ('encoder', 'potentiometer')


def import_comedi() -> ModuleType:
    """Return the ``comedi`` module.

    Raises
    ------
    BackendUnavailable
        python3-comedilib is not installed (the message says how to install it).
    """
    try:
        import comedi
    except ImportError:
        raise BackendUnavailable(_MISSING) from None
    return comedi


class _Channel(NamedTuple):
    """A resolved channel: where it is and how its codes scale."""

    what: str
    subdevice: int
    channel: int
    range: int
    aref: int
    maxdata: int
    scale: AnalogRange | None  # None for a counter


class ComediBackend:
    """The PMS on a Comedi DAQ card, behind the :class:`pms_driver.backend.Backend` Protocol.

    Subdevices left at None are the card's first of the right type; ranges left at None are
    the narrowest that cover the signal (the command within +-``voltage_limit``, the
    tachometer up to ``max_speed``, the potentiometer over +-pi rad).

    Parameters
    ----------
    device : str
        Comedi device file.
    ao_subdevice, ao_channel, ao_range, ao_aref
        Analog output of the command (aref: 'ground', 'common', 'diff' or 'other').
    ai_subdevice, tach_channel, tach_range, ai_aref
        Analog input of the tachometer.
    position_source : str
        'encoder' (a counter subdevice) or 'potentiometer' (an analog input).
    counter_subdevice, counter_channel
        Counter that counts the encoder in quadrature.
    pot_channel, pot_range
        Analog input (on ``ai_subdevice``) of the output potentiometer.
    counts_per_rev : int
        Encoder counts per revolution [1]; negative reverses.
    tach_volts_per_rad_s : float
        Tachometer constant at the card's input [V per rad/s]; the default is a placeholder
        to be replaced by the rig's calibration.
    tach_offset : float
        Tachometer reading at standstill [V].
    pot_volts_per_rad : float or None
        Potentiometer constant [V per rad] (needed for ``position_source='potentiometer'``).
    pot_offset : float
        Potentiometer reading at angle 0 [V].
    dac_gain, dac_offset : float
        Measured output of the card: ``dac_gain * nominal + dac_offset`` [1, V].
    voltage_limit : float
        Largest command the output range must reach [V].
    max_speed : float
        Largest speed the tachometer range must reach [rad/s].
    comedi_module : module or None
        The ``comedi`` module to use; None imports python3-comedilib. Tests pass a stand-in.

    Raises
    ------
    BackendUnavailable
        python3-comedilib is not installed.
    pms_driver.calibration.CalibrationError
        A channel or calibration argument is invalid.
    """

    name = 'comedi'
    supports_lockstep = False

    def __init__(self, *, device: str = '/dev/comedi0',
                 ao_subdevice: int | None = None, ao_channel: int = 0,
                 ao_range: int | None = None, ao_aref: str = 'ground',
                 ai_subdevice: int | None = None, tach_channel: int = 0,
                 tach_range: int | None = None, ai_aref: str = 'ground',
                 position_source: str = 'encoder',
                 counter_subdevice: int | None = None, counter_channel: int = 0,
                 pot_channel: int = 1, pot_range: int | None = None,
                 counts_per_rev: int = 2048,
                 tach_volts_per_rad_s: float = 0.02, tach_offset: float = 0.0,
                 pot_volts_per_rad: float | None = None, pot_offset: float = 0.0,
                 dac_gain: float = 1.0, dac_offset: float = 0.0,
                 voltage_limit: float = 2.5, max_speed: float = 500.0,
                 comedi_module: ModuleType | None = None) -> None:
        if position_source not in _POSITION_SOURCES:
            raise CalibrationError(f'position_source must be one of '
                                   f'{", ".join(_POSITION_SOURCES)}, got {position_source!r}')
        for label, value in (('voltage_limit', voltage_limit), ('max_speed', max_speed)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise CalibrationError(f'{label} must be positive, got {value!r}')
        encoder = potentiometer = None
        if position_source == 'encoder':
            encoder = ChannelSpec(subdevice=counter_subdevice, channel=counter_channel)
            self._encoder = EncoderCalibration(counts_per_rev=counts_per_rev)
        else:
            if pot_volts_per_rad is None:
                raise CalibrationError("position_source 'potentiometer' needs "
                                       'pot_volts_per_rad [V per rad]')
            potentiometer = ChannelSpec(subdevice=ai_subdevice, channel=pot_channel,
                                        range=pot_range, aref=ai_aref)
            self._pot = LinearCalibration(per_unit=pot_volts_per_rad, offset=pot_offset)
        self._map = ChannelMap(
            command=ChannelSpec(subdevice=ao_subdevice, channel=ao_channel, range=ao_range,
                                aref=ao_aref),
            tach=ChannelSpec(subdevice=ai_subdevice, channel=tach_channel, range=tach_range,
                             aref=ai_aref),
            encoder=encoder, potentiometer=potentiometer)
        self._tach = LinearCalibration(per_unit=tach_volts_per_rad_s, offset=tach_offset)
        for label, value in (('dac_gain', dac_gain), ('dac_offset', dac_offset)):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise CalibrationError(f'{label} must be a finite number, got {value!r}')
        if dac_gain == 0.0:
            raise CalibrationError('dac_gain must not be zero')
        self._dac_gain, self._dac_offset = dac_gain, dac_offset
        self._voltage_limit, self._max_speed = voltage_limit, max_speed
        self._comedi = comedi_module if comedi_module is not None else import_comedi()
        self._device_path = device
        self._device = None
        self._counts: Unwrapper | None = None
        self._zero = 0
        self._origin = 0.0
        self._code = 0
        self._held = 0.0
        self._pending_error: BackendError | None = None
        self._counters = {'samples': 0, 'read_errors': 0, 'write_errors': 0, 'dac_clamped': 0}
        self._state = 'closed'

    # -- the Backend Protocol ---------------------------------------------------------------

    @property
    def device(self) -> str:
        """The DAQ card's device file ('comedi /dev/comedi0')."""
        return f'comedi {self._device_path}'

    def open(self, *, sample_time: float) -> Sample:
        """Open the card, resolve the channels, drive 0 V; return the first sample.

        ``sample_time`` [s] is not needed: every conversion is synchronous.

        Raises
        ------
        BackendUnavailable
            The device cannot be opened, or a subdevice, channel or range does not exist.
        BackendError
            The first write or read failed.
        """
        self.close()
        comedi = self._comedi
        device = comedi.open(self._device_path)
        if not device:
            raise BackendUnavailable(
                f'comedi: cannot open {self._device_path}: {self._error()}; check that the '
                'card is configured (comedi_config) and that you may use it (group iocard)')
        self._device = device
        try:
            self._resolve_all()
        except BackendUnavailable:
            self.close()
            raise
        self._state = 'ok'
        try:
            return self.reset()
        except BackendError:
            self.close()
            raise

    def apply(self, voltage: float) -> None:
        """Write ``voltage`` [V] to the command output now (a failure raises at sample())."""
        if self._device is None:
            return
        try:
            self._write(voltage)
        except BackendError as error:
            self._pending_error = error

    def sample(self) -> Sample:
        """Read the tachometer and the angle now.

        Raises
        ------
        BackendError
            A read failed, or the last write did; the message names the channel.
        """
        self._require_open()
        error, self._pending_error = self._pending_error, None
        if error is not None:
            raise error
        return self._measure(time.monotonic() - self._origin)

    def reset(self) -> Sample:
        """Drive 0 V, zero the angle and restart the time; return the sample at zero."""
        self._require_open()
        self._write(0.0)
        if self._map.position_source == 'encoder':
            self._counts = Unwrapper(bits=max(2, self._counter.maxdata.bit_length()),
                                     signed=False)
            self._zero = self._counts.update(self._read(self._counter))
        self._origin = time.monotonic()
        return self._measure(0.0)

    def state(self) -> str:
        """'ok', 'closed', or 'error: ...' after a failed read or write."""
        return self._state

    def close(self) -> None:
        """Drive 0 V (best effort) and release the card."""
        if self._device is None:
            return
        if self._state != 'closed':
            try:
                self._write(0.0)
            except BackendError:
                pass  # closing anyway
        self._comedi.close(self._device)
        self._device = None
        self._state = 'closed'

    def reconfigure(self, *, sample_time: float) -> None:
        """Nothing to change for a new ``sample_time`` [s]: every conversion is synchronous."""

    def counters(self) -> dict[str, int]:
        """Return ``samples``, ``read_errors``, ``write_errors``, ``dac_clamped`` counts."""
        return dict(self._counters)

    # -- channels ---------------------------------------------------------------------------

    def _resolve_all(self) -> None:
        comedi, channels = self._comedi, self._map
        nominal = sorted(((-self._voltage_limit - self._dac_offset) / self._dac_gain,
                          (self._voltage_limit - self._dac_offset) / self._dac_gain))
        self._command = self._resolve('command output', channels.command, comedi.SUBD_AO,
                                      nominal)
        self._dac = DacCalibration.from_range(self._command.scale, gain=self._dac_gain,
                                              offset=self._dac_offset)
        tach = sorted(self._tach.to_raw(speed) for speed in (-self._max_speed, self._max_speed))
        self._tach_channel = self._resolve('tachometer input', channels.tach, comedi.SUBD_AI,
                                           tach)
        if channels.position_source == 'encoder':
            self._counter = self._resolve('encoder counter', channels.encoder,
                                          comedi.SUBD_COUNTER, None)
        else:
            pot = sorted(self._pot.to_raw(angle) for angle in (-math.pi, math.pi))
            self._pot_channel = self._resolve('potentiometer input', channels.potentiometer,
                                              comedi.SUBD_AI, pot)

    def _resolve(self, what: str, spec: ChannelSpec, kind: int,
                 span: list[float] | None) -> _Channel:
        """Find the subdevice, check the channel, choose the range (span None: a counter)."""
        comedi, device, path = self._comedi, self._device, self._device_path
        subdevice = spec.subdevice
        if subdevice is None:
            subdevice = comedi.find_subdevice_by_type(device, kind, 0)
            if subdevice < 0:
                raise BackendUnavailable(f'comedi: {path} has no subdevice for the {what}')
        elif comedi.get_subdevice_type(device, subdevice) != kind:
            raise BackendUnavailable(f'comedi: subdevice {subdevice} of {path} cannot serve as '
                                     f'the {what}; choose another subdevice')
        count = comedi.get_n_channels(device, subdevice)
        if spec.channel >= count:
            raise BackendUnavailable(f'comedi: the {what} channel {spec.channel} does not exist '
                                     f'(subdevice {subdevice} of {path} has {count})')
        maxdata = comedi.get_maxdata(device, subdevice, spec.channel)
        aref = getattr(comedi, f'AREF_{spec.aref.upper()}')
        if span is None:
            return _Channel(what, subdevice, spec.channel, 0, aref, maxdata, None)
        ranges = []
        for index in range(comedi.get_n_ranges(device, subdevice, spec.channel)):
            info = comedi.get_range(device, subdevice, spec.channel, index)
            ranges.append((info.min, info.max))
        try:
            index = spec.range if spec.range is not None else select_range(
                ranges, low=span[0], high=span[1])
        except CalibrationError as error:
            raise BackendUnavailable(f'comedi: {what}: {error}') from None
        if index >= len(ranges):
            raise BackendUnavailable(f'comedi: the {what} has no range {index} (it has '
                                     f'{len(ranges)})')
        low, high = ranges[index]
        return _Channel(what, subdevice, spec.channel, index, aref, maxdata,
                        AnalogRange(low=low, high=high, maxdata=maxdata))

    # -- I/O --------------------------------------------------------------------------------

    def _write(self, voltage: float) -> None:
        code = self._dac.to_code(voltage)
        if not self._dac.voltage_min <= voltage <= self._dac.voltage_max:
            self._counters['dac_clamped'] += 1
        c = self._command
        if self._comedi.data_write(self._device, c.subdevice, c.channel, c.range, c.aref,
                                   code) < 0:
            self._counters['write_errors'] += 1
            raise self._failure(f'writing the {c.what}', c)
        self._code = code
        self._held = self._dac.to_voltage(code)

    def _read(self, channel: _Channel) -> int:
        c = channel
        result, value = self._comedi.data_read(self._device, c.subdevice, c.channel, c.range,
                                               c.aref)
        if result < 0:
            self._counters['read_errors'] += 1
            raise self._failure(f'reading the {c.what}', c)
        return value

    def _measure(self, at: float) -> Sample:
        volts = self._tach_channel.scale.to_physical(self._read(self._tach_channel))
        if self._map.position_source == 'encoder':
            count = self._counts.update(self._read(self._counter)) - self._zero
            position = self._encoder.angle(count)
        else:
            pot = self._pot_channel
            position = self._pot.to_physical(pot.scale.to_physical(self._read(pot)))
        self._counters['samples'] += 1
        self._state = 'ok'
        return Sample(time=at, position=position, velocity=self._tach.to_physical(volts),
                      voltage=self._held)

    def _failure(self, doing: str, channel: _Channel) -> BackendError:
        message = (f'comedi: {doing} (subdevice {channel.subdevice}, channel '
                   f'{channel.channel}) failed: {self._error()}')
        self._state = f'error: {message}'
        return BackendError(message)

    def _error(self) -> str:
        return self._comedi.strerror(self._comedi.errno())

    def _require_open(self) -> None:
        if self._device is None:
            raise BackendError('comedi: the backend is closed; call open() first')
