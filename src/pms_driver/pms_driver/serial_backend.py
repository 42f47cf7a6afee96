"""The ``serial`` backend: a microcontroller bridge on a serial port (docs/serial_protocol.md).

The bridge reads the encoder and the tachometer and drives the DAC; the host clocks it.
Each driver tick is one round trip plus one frame, which realises the timing contract of
:mod:`pms_driver.backend`::

    sample():  send REQUEST, wait (at most ``timeout``, well below a period) for the SAMPLE
               answering it: encoder, tachometer and DAC latched when REQUEST arrived
    apply(v):  send COMMAND; the bridge writes the DAC on receipt (no answer awaited)

A SAMPLE that does not come in time, a lost or vanished port, or a bridge that stops
answering makes :meth:`SerialBackend.sample` raise :class:`~pms_driver.errors.BackendError`;
later calls re-open the port and redo the handshake, each spending at most about one
``timeout``, never sleeping. A new session always starts by commanding 0 V, and commands
applied while disconnected are dropped, so nothing but 0 V reaches the motor after a
reconnect until the driver applies a new voltage.
"""

from __future__ import annotations

import math
import select
import time
from typing import Callable

from pms_driver import calibration
from pms_driver.calibration import (CalibrationError, DacCalibration, EncoderCalibration,
                                    LinearCalibration, Unwrapper)
from pms_driver.errors import BackendError, BackendUnavailable, SampleMissed
from pms_driver.serial_protocol import (PROTOCOL_VERSION, BridgeSample, Command, Counters,
                                        Decoder, GetCounters, Hello, HelloAck, Message,
                                        Received, Request, Status, Zero, encode)
from pms_sim.simulator import Sample

__all__ = ['SerialBackend']

#: how often the host repeats HELLO while a bridge boots (an Arduino resets on open) [s]
_HELLO_INTERVAL = 0.1
#: attempts of the ZERO round trip in reset() (it is idempotent)
_RESET_ATTEMPTS = 3
#: this many SAMPLE timeouts in a row are a fault (0 V); fewer are missed samples
_MISSES_BEFORE_FAULT = 3

_HOST_COUNTERS = ('samples', 'timeouts', 'stale_samples', 'unexpected_frames',
                  'write_timeouts', 'command_resends', 'dac_clamped', 'disconnects',
                  'reconnects', 'reconnect_failures',
                  *(f'status_{flag}' for flag in Status.NAMES.values()))
#: stands in for the bridge's defaults while the constructor validates its overrides
_PLACEHOLDER_ACK = HelloAck(PROTOCOL_VERSION, 0, 1, 1.0, 1.0, 1)
_DECODER_COUNTERS = {'frames_received': 'frames', 'crc_errors': 'crc_errors',
                     'bad_lengths': 'bad_lengths', 'garbage_bytes': 'garbage_bytes',
                     'dropped_frames': 'dropped', 'malformed_frames': 'malformed'}


class _PortLost(Exception):
    """The port failed (vanished, I/O error); internal, becomes a BackendError."""


class SerialBackend:
    """The PMS behind a serial bridge, behind the :class:`pms_driver.backend.Backend` Protocol.

    Calibration arguments left at None (or 0, which is never a valid scale) take the
    bridge's defaults from its HELLO_ACK.
    Call the I/O methods from one thread (the driver's tick); :meth:`state` and
    :meth:`counters` may be read from any thread.

    Parameters
    ----------
    port : str
        Serial device, e.g. '/dev/ttyACM0' or the emulator's ``--link`` path.
    baudrate : int
        Line rate [bit/s] (ignored by USB CDC-ACM boards and pseudo-terminals).
    counts_per_rev : int or None
        Encoder counts per revolution [1]; negative reverses.
    tach_counts_per_rad_s : float or None
        Tachometer ADC counts per rad/s; or give the next two instead.
    tach_volts_per_rad_s : float or None
        Tachometer constant [V per rad/s] (with ``adc_volts_per_count``).
    adc_volts_per_count : float or None
        The bridge's ADC step [V per count] (with ``tach_volts_per_rad_s``).
    tach_offset : float
        Tachometer ADC reading at standstill [counts].
    dac_volts_per_code : float or None
        DAC output per code [V].
    dac_offset : float
        DAC output at code 0 [V].
    timeout : float or None
        Longest wait for a SAMPLE in :meth:`sample` [s]; None for half the sample time.
    open_timeout : float
        Longest wait for the bridge's HELLO_ACK after opening the port [s] (boards that
        reset on open need about 2 s).
    reconnect_interval : float
        Pause between attempts to re-open a lost port [s].
    stall_timeout : float
        A connected bridge that sends no SAMPLE for this long is dropped and re-opened [s].

    Raises
    ------
    BackendUnavailable
        pyserial is not installed.
    pms_driver.calibration.CalibrationError
        A calibration or timing argument is invalid.
    """

    name = 'serial'
    supports_lockstep = False

    def __init__(self, *, port: str, baudrate: int = 1_000_000,
                 counts_per_rev: int | None = None,
                 tach_counts_per_rad_s: float | None = None,
                 tach_volts_per_rad_s: float | None = None,
                 adc_volts_per_count: float | None = None,
                 tach_offset: float = 0.0,
                 dac_volts_per_code: float | None = None,
                 dac_offset: float = 0.0,
                 timeout: float | None = None,
                 open_timeout: float = 2.0,
                 reconnect_interval: float = 0.5,
                 stall_timeout: float = 0.5) -> None:
        try:
            import serial
        except ImportError:
            raise BackendUnavailable("backend 'serial' needs pyserial (apt install python3-serial"
                                     '); it is not installed') from None
        self._serial = serial
        if not isinstance(port, str) or not port:
            raise CalibrationError(f'port must name a serial device, got {port!r}')
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise CalibrationError(f'baudrate must be a positive whole number, got {baudrate!r}')
        if tach_volts_per_rad_s is not None or adc_volts_per_count is not None:
            pair = (tach_volts_per_rad_s, adc_volts_per_count)
            if tach_counts_per_rad_s is not None or None in pair:
                raise CalibrationError(
                    'give the tachometer scale either as tach_counts_per_rad_s or as both '
                    'tach_volts_per_rad_s and adc_volts_per_count')
            tach_counts_per_rad_s = calibration.tach_counts_per_rad_s(
                volts_per_rad_s=tach_volts_per_rad_s, adc_volts_per_count=adc_volts_per_count)
        for label, value in (('timeout', timeout), ('open_timeout', open_timeout),
                             ('reconnect_interval', reconnect_interval),
                             ('stall_timeout', stall_timeout)):
            if value is not None and not (isinstance(value, (int, float)) and
                                          math.isfinite(value) and value > 0.0):
                raise CalibrationError(f'{label} must be positive [s], got {value!r}')
        # validate the overrides now, with the bridge's defaults standing in for the rest
        self._overrides = {'counts_per_rev': counts_per_rev, 'tach': tach_counts_per_rad_s,
                           'dac': dac_volts_per_code}
        self._tach_offset = tach_offset
        self._dac_offset = dac_offset
        self._calibrate(_PLACEHOLDER_ACK)
        self._port_name = port
        self._baudrate = baudrate
        self._timeout_setting = timeout
        self._timeout = timeout or 0.0
        self._open_timeout = open_timeout
        self._reconnect_interval = reconnect_interval
        self._stall_timeout = stall_timeout
        self._port = None
        self._bridge: HelloAck | None = None
        self._decoder = Decoder()
        self._seq = 0
        self._code = 0
        self._counts = Unwrapper(bits=32, signed=True)
        self._clock = Unwrapper(bits=32, signed=False)
        self._origin = 0.0  # host monotonic time of open/reset [s]
        self._time_base: float | None = None  # Sample.time at the session's first sample [s]
        self._us_base = 0  # unwrapped bridge clock at that sample [us]
        self._last_good = 0.0
        self._next_attempt = 0.0
        self._handshake_deadline = 0.0
        self._hello_due = 0.0
        self._consecutive_timeouts = 0
        self._counters = dict.fromkeys(_HOST_COUNTERS, 0)
        self._bridge_counters: dict[str, int] = {}
        self._state = 'closed'

    # -- the Backend Protocol ---------------------------------------------------------------

    @property
    def device(self) -> str:
        """The bridge's serial port ('serial /dev/ttyACM0')."""
        return f'serial {self._port_name}'

    def open(self, *, sample_time: float) -> Sample:
        """Open the port, shake hands, drive 0 V, zero the encoder; return the first sample.

        Raises
        ------
        BackendUnavailable
            The port cannot be opened, or no compatible bridge answers within
            ``open_timeout``; the message says what to check.
        """
        self.reconfigure(sample_time=sample_time)
        self.close()
        self._origin = time.monotonic()
        deadline = self._origin + self._open_timeout
        try:
            self._open_port()
        except (self._serial.SerialException, OSError) as error:
            raise BackendUnavailable(f'serial: cannot open {self._port_name}: {error}; check '
                                     'the cable and the port parameter') from None
        try:
            ack = None
            while ack is None and time.monotonic() < deadline:
                self._send(Hello())
                ack = self._receive(min(deadline, time.monotonic() + _HELLO_INTERVAL),
                                    lambda message: isinstance(message, HelloAck))
            if ack is None:
                raise self._open_failed(
                    f'no HELLO_ACK from {self._port_name} within {self._open_timeout:g} s; is '
                    f'the bridge firmware running (at {self._baudrate} baud)?')
            self._start_session(ack)
            report = self._zero(deadline)
        except _PortLost as error:
            raise self._open_failed(f'{self._port_name} failed while opening: {error}') from None
        except BackendError as error:
            raise self._open_failed(str(error).removeprefix('serial: ')) from None
        if report is None:
            raise self._open_failed(f'{self._port_name} answered HELLO but no SAMPLE within '
                                    f'{self._open_timeout:g} s')
        return self._accept(report, at=0.0)

    def apply(self, voltage: float) -> None:
        """Send COMMAND for ``voltage`` [V]; dropped while disconnected (0 V is held then)."""
        if self._bridge is None:
            return
        code = self._dac.to_code(voltage)
        if not self._dac.voltage_min <= voltage <= self._dac.voltage_max:
            self._counters['dac_clamped'] += 1
        self._code = code
        try:
            self._send(Command(code))
        except _PortLost as error:
            self._lose(f'port lost: {error}')

    def sample(self) -> Sample:
        """Request and return the measurement at this instant.

        Raises
        ------
        SampleMissed
            No SAMPLE within ``timeout``, fewer than three times in a row.
        BackendError
            No SAMPLE within ``timeout`` three times in a row, the port failed, or the
            bridge is being reconnected; the message says which.
        """
        self._require_open()
        if self._bridge is None:
            self._reconnect()
        deadline = time.monotonic() + self._timeout
        before = self._error_snapshot()
        try:
            report = self._exchange(Request(), deadline)
        except _PortLost as error:
            raise self._lose(f'port lost: {error}') from None
        if report is None:
            raise self._timed_out(before)
        return self._accept(report)

    def reset(self) -> Sample:
        """Drive 0 V, zero the encoder and restart the time; return the sample at zero.

        Raises
        ------
        BackendError
            The bridge is disconnected or did not answer ZERO.
        """
        self._require_open()
        if self._bridge is None:
            self._reconnect()
        try:
            self._code = 0
            self._send(Command(0))
            report = self._zero(None)
        except _PortLost as error:
            raise self._lose(f'port lost: {error}') from None
        if report is None:
            raise BackendError(f'serial: {self._port_name} did not answer ZERO '
                               f'({_RESET_ATTEMPTS} attempts of {self._timeout * 1e3:.3g} ms)')
        self._origin = time.monotonic()
        return self._accept(report, at=0.0)

    def reconfigure(self, *, sample_time: float) -> None:
        """Wait for each SAMPLE half the new period ``sample_time`` [s], unless ``timeout``.

        Raises
        ------
        pms_driver.calibration.CalibrationError
            ``sample_time`` is not a positive number.
        """
        if not (isinstance(sample_time, (int, float)) and math.isfinite(sample_time)
                and sample_time > 0.0):
            raise CalibrationError(f'sample_time must be positive [s], got {sample_time!r}')
        self._timeout = self._timeout_setting or 0.5 * sample_time

    def state(self) -> str:
        """'ok', 'closed', 'degraded: ...' after a failed sample, or 'reconnecting: ...'."""
        return self._state

    def close(self) -> None:
        """Drive 0 V (best effort) and release the port."""
        if self._port is not None and self._bridge is not None:
            try:
                self._send(Command(0))
            except _PortLost:
                pass
        self._drop_port()
        self._state = 'closed'

    # -- extras for /diagnostics ------------------------------------------------------------

    @property
    def bridge(self) -> HelloAck | None:
        """The connected bridge's HELLO_ACK (version, board id, defaults), None if none."""
        return self._bridge

    def counters(self) -> dict[str, int]:
        """Fault and traffic counters since construction, for /diagnostics.

        Host side: ``samples``, ``timeouts``, ``stale_samples`` (answers that came too late),
        ``frames_received``, ``crc_errors``, ``bad_lengths``, ``garbage_bytes``,
        ``dropped_frames`` (sequence gaps), ``malformed_frames``, ``unexpected_frames``,
        ``write_timeouts``, ``command_resends`` (a SAMPLE showed a lost COMMAND),
        ``dac_clamped``, ``disconnects``, ``reconnects``, ``reconnect_failures``, and
        ``status_<flag>`` (samples carrying each status bit). Bridge side, as last reported
        in COUNTERS: ``bridge_rx_frames``, ``bridge_rx_crc_errors``, ...
        """
        decoder = self._decoder.counters
        result = dict(self._counters)
        result.update({key: getattr(decoder, field) for key, field in _DECODER_COUNTERS.items()})
        result.update(self._bridge_counters)
        return result

    # -- sessions ---------------------------------------------------------------------------

    def _calibrate(self, ack: HelloAck) -> None:
        """Build the conversions from the constructor's overrides and the bridge defaults."""
        try:
            self._encoder = EncoderCalibration(
                counts_per_rev=self._overrides['counts_per_rev'] or ack.counts_per_rev)
            self._tach = LinearCalibration(per_unit=self._overrides['tach']
                                           or ack.tach_counts_per_rad_s,
                                           offset=self._tach_offset)
            self._dac = DacCalibration.symmetric(
                volts_per_code=self._overrides['dac'] or ack.dac_volts_per_code,
                code_limit=ack.dac_code_limit, offset=self._dac_offset)
        except ValueError as error:
            raise CalibrationError(f'serial: {error}') from None

    def _start_session(self, ack: HelloAck) -> None:
        if ack.version != PROTOCOL_VERSION:
            raise BackendError(f'serial: the bridge on {self._port_name} speaks protocol '
                               f'version {ack.version}, this driver version {PROTOCOL_VERSION}; '
                               'update the bridge firmware or the driver')
        try:
            self._calibrate(ack)
        except ValueError as error:
            raise BackendError(f'{error} (in the HELLO_ACK of {self._port_name})') from None
        self._bridge = ack
        self._code = 0
        self._send(Command(0))  # a new session starts at 0 V, whatever was applied before
        self._send(GetCounters())
        self._counts.reset()
        self._clock.reset()
        self._time_base = None
        self._last_good = time.monotonic()
        self._consecutive_timeouts = 0
        self._state = 'ok'

    def _reconnect(self) -> None:
        """One non-blocking step of re-opening the port and shaking hands; raises unless done."""
        now = time.monotonic()
        if self._port is None:
            if now < self._next_attempt:
                raise BackendError(f'serial: {self._state}')
            try:
                self._open_port()
            except (self._serial.SerialException, OSError) as error:
                self._counters['reconnect_failures'] += 1
                self._next_attempt = now + self._reconnect_interval
                self._state = f'reconnecting: cannot open {self._port_name}: {error}'
                raise BackendError(f'serial: {self._state}') from None
            self._handshake_deadline = now + self._open_timeout
            self._hello_due = now
        try:
            if now >= self._hello_due:
                self._send(Hello())
                self._hello_due = now + _HELLO_INTERVAL
            ack = self._receive(now + self._timeout, lambda message: isinstance(message, HelloAck))
            if ack is not None:
                self._start_session(ack)
        except _PortLost as error:
            raise self._lose(f'port lost during the handshake: {error}') from None
        except BackendError as error:
            self._drop_port()
            self._next_attempt = now + self._reconnect_interval
            self._state = f'reconnecting: {error}'
            raise
        if ack is None:
            if now > self._handshake_deadline:
                self._drop_port()
                self._counters['reconnect_failures'] += 1
                self._next_attempt = now + self._reconnect_interval
                self._state = (f'reconnecting: no HELLO_ACK from {self._port_name} within '
                               f'{self._open_timeout:g} s')
                raise BackendError(f'serial: {self._state}')
            raise BackendError(f'serial: reconnecting to {self._port_name}: waiting for '
                               'HELLO_ACK')
        self._counters['reconnects'] += 1

    def _open_failed(self, reason: str) -> BackendUnavailable:
        self._drop_port()
        self._state = 'closed'
        return BackendUnavailable(f'serial: {reason}')

    def _lose(self, reason: str) -> BackendError:
        """Drop the connection after a failure; later calls reconnect. Returns the error."""
        if self._bridge is not None:
            self._counters['disconnects'] += 1
        self._drop_port()
        self._next_attempt = time.monotonic() + self._reconnect_interval
        self._state = f'reconnecting: {reason}'
        return BackendError(f'serial: {self._port_name}: {reason}; reconnecting')

    def _open_port(self) -> None:
        port = self._serial.Serial(self._port_name, self._baudrate, timeout=0,
                                   write_timeout=self._timeout, exclusive=True)
        try:
            port.set_low_latency_mode(True)  # FTDI adapters otherwise batch for 16 ms
        except (AttributeError, NotImplementedError, ValueError, OSError):
            pass  # not a UART with a latency setting (USB CDC-ACM, pseudo-terminal)
        port.reset_input_buffer()
        self._port = port
        self._decoder.reset()

    def _drop_port(self) -> None:
        port, self._port, self._bridge = self._port, None, None
        self._decoder.reset()
        if port is not None:
            try:
                port.close()
            except (self._serial.SerialException, OSError):
                pass  # the device is already gone

    def _require_open(self) -> None:
        if self._state == 'closed':
            raise BackendError('serial: the backend is closed; call open() first')

    # -- frames -----------------------------------------------------------------------------

    def _send(self, message: Message) -> int:
        """Send ``message``; return its sequence number. Raises _PortLost."""
        seq = self._seq
        self._seq = (seq + 1) & 0xFFFF
        try:
            self._port.write(encode(message, seq=seq))
        except self._serial.SerialTimeoutException:
            self._counters['write_timeouts'] += 1  # the bridge is not reading: a stall
        except (self._serial.SerialException, OSError) as error:
            raise _PortLost(str(error)) from None
        return seq

    def _receive(self, deadline: float, wanted: Callable[[Message], bool]) -> Message | None:
        """Read until a wanted message arrives or ``deadline`` passes; handle the others."""
        port = self._port
        found = None
        while found is None:
            remaining = deadline - time.monotonic()
            try:
                readable, _, _ = select.select([port.fileno()], [], [], max(remaining, 0.0))
                data = port.read(4096) if readable else b''
            except (self._serial.SerialException, OSError) as error:
                raise _PortLost(str(error)) from None
            for received in self._decoder.feed(data):
                if found is None and wanted(received.message):
                    found = received.message
                else:
                    self._dispatch(received)
            if remaining <= 0.0:
                break
        return found

    def _dispatch(self, received: Received) -> None:
        message = received.message
        if isinstance(message, BridgeSample):
            self._counters['stale_samples'] += 1
        elif isinstance(message, Counters):
            self._bridge_counters = {f'bridge_{name}': value for name, value
                                     in message._asdict().items() if name != 'request_seq'}
        else:
            self._counters['unexpected_frames'] += 1

    def _exchange(self, message: Request | Zero, deadline: float) -> BridgeSample | None:
        seq = self._send(message)
        return self._receive(deadline, lambda answer: isinstance(answer, BridgeSample)
                             and answer.request_seq == seq)

    def _zero(self, deadline: float | None) -> BridgeSample | None:
        """ZERO round trips until answered (until ``deadline``, or a few timeouts if None)."""
        for _ in range(_RESET_ATTEMPTS):
            step = time.monotonic() + max(self._timeout, _HELLO_INTERVAL)
            report = self._exchange(Zero(), step if deadline is None else min(step, deadline))
            if report is not None:
                self._counts.reset()
                return report
        return None

    # -- samples ----------------------------------------------------------------------------

    def _error_snapshot(self) -> tuple[int, int, int]:
        decoder = self._decoder.counters
        return decoder.crc_errors + decoder.bad_lengths, decoder.garbage_bytes, decoder.dropped

    def _timed_out(self, before: tuple[int, int, int]) -> BackendError:
        self._counters['timeouts'] += 1
        self._consecutive_timeouts += 1
        bad, garbage, dropped = (now - then for now, then in zip(self._error_snapshot(), before))
        seen = ', '.join(f'{count} {what}' for count, what in (
            (bad, 'bad frame(s)'), (garbage, 'garbage byte(s)'), (dropped, 'dropped frame(s)'))
            if count) or 'nothing'
        message = (f'no SAMPLE from {self._port_name} within {self._timeout * 1e3:.3g} ms '
                   f'({self._consecutive_timeouts} in a row; received {seen} meanwhile)')
        silent = time.monotonic() - self._last_good
        if silent > self._stall_timeout:
            return self._lose(f'bridge stalled: no SAMPLE for {silent:.3g} s')
        self._state = f'degraded: {message}'
        if self._consecutive_timeouts < _MISSES_BEFORE_FAULT:
            return SampleMissed(f'serial: {message}')
        return BackendError(f'serial: {message}')

    def _accept(self, report: BridgeSample, *, at: float | None = None) -> Sample:
        """Book-keep a SAMPLE and convert it; ``at`` [s] restarts the time (open, reset)."""
        self._counters['samples'] += 1
        self._consecutive_timeouts = 0
        self._last_good = time.monotonic()
        self._state = 'ok'
        status = report.status
        if status:
            for bit, flag in Status.NAMES.items():
                if status & bit:
                    self._counters[f'status_{flag}'] += 1
        try:
            if status & Status.RX_ERRORS:
                self._send(GetCounters())  # the answer is picked up by a later receive
            if report.dac_code != self._code:
                self._counters['command_resends'] += 1  # a COMMAND was lost on the way
                self._send(Command(self._code))
        except _PortLost as error:
            self._lose(f'port lost: {error}')
        clock = self._clock.update(report.timestamp_us)
        if at is not None or self._time_base is None:
            # a session's first sample continues the host's time; open/reset restart it
            self._time_base = time.monotonic() - self._origin if at is None else at
            self._us_base = clock
        return Sample(time=self._time_base + (clock - self._us_base) * 1e-6,
                      position=self._encoder.angle(self._counts.update(report.encoder_count)),
                      velocity=self._tach.to_physical(report.tach_adc),
                      voltage=self._dac.to_voltage(report.dac_code))
