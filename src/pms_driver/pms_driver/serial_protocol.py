"""Wire protocol between the host and the serial bridge of the PMS (ROS-free codec).

Every frame, in either direction, is::

    0xA5 0x5A | LEN u8 | TYPE u8 | SEQ u16 | PAYLOAD (LEN bytes) | CRC u16

Multi-byte fields are little-endian. ``SEQ`` counts the frames of one sender (each
direction has its own counter, wrapping at 2**16); a gap tells the receiver how many frames
were lost. ``CRC`` is CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF, no
reflection, no final XOR; ``binascii.crc_hqx(data, 0xFFFF)``) over ``LEN`` to the end of
the payload. ``docs/serial_protocol.md`` is the specification; this module implements it.

The :class:`Decoder` is a streaming parser that never raises: it skips and counts garbage,
rejects and counts frames with a bad CRC or an impossible length, counts frames lost in
sequence gaps, and resynchronises on the next valid frame.
"""

from __future__ import annotations

import binascii
import dataclasses
import struct
from typing import NamedTuple, Union

__all__ = [
    'PROTOCOL_VERSION', 'SYNC', 'HEADER_SIZE', 'MAX_PAYLOAD', 'Status', 'crc16',
    'Hello', 'HelloAck', 'Request', 'Command', 'Zero', 'GetCounters', 'BridgeSample',
    'Counters', 'Message', 'Received', 'DecoderCounters', 'Decoder', 'encode',
]

#: version of this protocol, exchanged in HELLO / HELLO_ACK
PROTOCOL_VERSION = 1
#: the two bytes that start every frame
SYNC = b'\xa5\x5a'
#: sync, length, type and sequence number [bytes]
HEADER_SIZE = 6
#: longest payload a frame may carry [bytes]; a larger LEN is a framing error
MAX_PAYLOAD = 32
_CRC_SIZE = 2
_HEADER = struct.Struct('<BBH')  # LEN, TYPE, SEQ (after the sync bytes)
_CRC = struct.Struct('<H')


class Status:
    """Bits of :attr:`BridgeSample.status`."""

    #: the last COMMAND asked for a code beyond the DAC range; the bridge clamped it
    DAC_CLAMPED = 0x0001
    #: the bridge's watchdog drove the DAC to 0: no valid host frame for too long
    WATCHDOG = 0x0002
    #: the tachometer reading is at the end of the ADC range
    TACH_OVERRANGE = 0x0004
    #: the bridge received bad frames since the previous SAMPLE (see COUNTERS)
    RX_ERRORS = 0x0008
    #: the quadrature decoder saw an illegal transition (count may be off)
    ENCODER_ERROR = 0x0010

    #: name of each bit, for counters and messages
    NAMES = {DAC_CLAMPED: 'dac_clamped', WATCHDOG: 'watchdog',
             TACH_OVERRANGE: 'tach_overrange', RX_ERRORS: 'rx_errors',
             ENCODER_ERROR: 'encoder_error'}


def crc16(data: bytes) -> int:
    """Return the CRC-16/CCITT-FALSE of ``data`` (check value: 0x29B1 for b'123456789')."""
    return binascii.crc_hqx(data, 0xFFFF)


# Each message is a NamedTuple; TYPE is its frame type and FORMAT its payload layout.

class Hello(NamedTuple):
    """Host -> bridge: open a session; the bridge drives 0 V and answers HELLO_ACK."""

    version: int = PROTOCOL_VERSION
    TYPE = 0x01
    FORMAT = struct.Struct('<B')


class Request(NamedTuple):
    """Host -> bridge: latch encoder, tachometer and DAC now and answer SAMPLE."""

    TYPE = 0x02
    FORMAT = struct.Struct('<')


class Command(NamedTuple):
    """Host -> bridge: write ``dac_code`` (signed, 0 = 0 V) to the DAC now; no answer."""

    dac_code: int
    TYPE = 0x03
    FORMAT = struct.Struct('<h')


class Zero(NamedTuple):
    """Host -> bridge: set the encoder count to 0, then latch and answer SAMPLE."""

    TYPE = 0x04
    FORMAT = struct.Struct('<')


class GetCounters(NamedTuple):
    """Host -> bridge: answer COUNTERS."""

    TYPE = 0x05
    FORMAT = struct.Struct('<')


class HelloAck(NamedTuple):
    """Bridge -> host: the bridge's protocol version, identity and calibration defaults.

    Attributes
    ----------
    version : int
        Protocol version the bridge speaks.
    board_id : int
        Board identifier (see docs/serial_protocol.md).
    counts_per_rev : int
        Encoder counts per shaft revolution (x4 quadrature) [1].
    tach_counts_per_rad_s : float
        Tachometer ADC counts per rad/s of shaft speed [1/(rad/s)].
    dac_volts_per_code : float
        DAC output per code step [V].
    dac_code_limit : int
        The DAC accepts codes in [-limit, +limit] [1].
    """

    version: int
    board_id: int
    counts_per_rev: int
    tach_counts_per_rad_s: float
    dac_volts_per_code: float
    dac_code_limit: int
    TYPE = 0x81
    FORMAT = struct.Struct('<BHIffH')


class BridgeSample(NamedTuple):
    """Bridge -> host: one measurement, latched when REQUEST (or ZERO) arrived.

    Attributes
    ----------
    request_seq : int
        SEQ of the REQUEST or ZERO frame this answers.
    timestamp_us : int
        Bridge clock at the latch, wrapping at 2**32 [us].
    encoder_count : int
        Encoder count, signed 32-bit [1].
    tach_adc : int
        Tachometer ADC reading, signed (0 = 0 V) [1].
    dac_code : int
        DAC code held at the latch (the voltage applied over the interval ending here).
    status : int
        :class:`Status` bits.
    """

    request_seq: int
    timestamp_us: int
    encoder_count: int
    tach_adc: int
    dac_code: int
    status: int
    TYPE = 0x82
    FORMAT = struct.Struct('<HIihhH')


class Counters(NamedTuple):
    """Bridge -> host: the bridge's receive-error and watchdog counters (since power-up)."""

    request_seq: int
    rx_frames: int
    rx_crc_errors: int
    rx_garbage_bytes: int
    rx_dropped: int
    rx_malformed: int
    watchdog_trips: int
    TYPE = 0x83
    FORMAT = struct.Struct('<H6I')


Message = Union[Hello, Request, Command, Zero, GetCounters, HelloAck, BridgeSample, Counters]
_TYPES = {cls.TYPE: cls for cls in (Hello, Request, Command, Zero, GetCounters, HelloAck,
                                    BridgeSample, Counters)}


def encode(message: Message, *, seq: int) -> bytes:
    """Return the frame carrying ``message`` with sequence number ``seq`` (mod 2**16).

    Raises
    ------
    struct.error
        A field does not fit its wire type (a programming error, not bad input).

    Examples
    --------
    >>> encode(Command(dac_code=-1), seq=7).hex(' ')
    'a5 5a 02 03 07 00 ff ff a0 27'
    """
    payload = message.FORMAT.pack(*message)
    body = _HEADER.pack(len(payload), message.TYPE, seq & 0xFFFF) + payload
    return SYNC + body + _CRC.pack(crc16(body))


class Received(NamedTuple):
    """A decoded frame: the sender's sequence number and the message."""

    seq: int
    message: Message


@dataclasses.dataclass
class DecoderCounters:
    """What a :class:`Decoder` has seen, since it was made or reset.

    Attributes
    ----------
    frames : int
        Frames with a valid CRC.
    crc_errors : int
        Frame candidates whose CRC did not match.
    bad_lengths : int
        Frame candidates with LEN above :data:`MAX_PAYLOAD`.
    garbage_bytes : int
        Bytes discarded while looking for a frame (including rejected candidates).
    dropped : int
        Frames missing from sequence gaps.
    malformed : int
        Valid frames of an unknown type or with a payload of the wrong size.
    """

    frames: int = 0
    crc_errors: int = 0
    bad_lengths: int = 0
    garbage_bytes: int = 0
    dropped: int = 0
    malformed: int = 0


class Decoder:
    """Streaming frame decoder: feed it bytes as they arrive, get messages back.

    It never raises on bad input. Garbage is skipped, a candidate frame with a bad CRC or
    length is rejected by dropping its first byte and scanning on (so a frame hidden inside
    a rejected one is still found), and a candidate that claims more bytes than have arrived
    is abandoned as soon as a complete valid frame starts inside it.

    Examples
    --------
    >>> decoder = Decoder()
    >>> decoder.feed(b'noise' + encode(Command(dac_code=5), seq=0))
    [Received(seq=0, message=Command(dac_code=5))]
    >>> decoder.counters.garbage_bytes
    5
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._last_seq: int | None = None
        self.counters = DecoderCounters()

    def reset(self) -> None:
        """Forget buffered bytes and the sequence history (for a new connection)."""
        self._buffer.clear()
        self._last_seq = None

    def feed(self, data: bytes) -> list[Received]:
        """Append ``data`` and return every message completed by it, in order."""
        buffer = self._buffer
        buffer.extend(data)
        counters = self.counters
        received = []
        while True:
            start = buffer.find(SYNC)
            if start < 0:
                keep = 1 if buffer[-1:] == SYNC[:1] else 0
                counters.garbage_bytes += len(buffer) - keep
                del buffer[:len(buffer) - keep]
                return received
            if start:
                counters.garbage_bytes += start
                del buffer[:start]
            if len(buffer) < HEADER_SIZE:
                return received
            length, kind, seq = _HEADER.unpack_from(buffer, 2)
            if length > MAX_PAYLOAD:
                counters.bad_lengths += 1
                self._reject(1)
                continue
            end = HEADER_SIZE + length
            if len(buffer) < end + _CRC_SIZE:
                later = self._next_valid_frame()
                if later is None:
                    return received
                self._reject(later)
                continue
            if crc16(bytes(buffer[2:end])) != _CRC.unpack_from(buffer, end)[0]:
                counters.crc_errors += 1
                self._reject(1)
                continue
            payload = bytes(buffer[HEADER_SIZE:end])
            del buffer[:end + _CRC_SIZE]
            counters.frames += 1
            self._track(seq)
            message = _parse(kind, payload)
            if message is None:
                counters.malformed += 1
            else:
                received.append(Received(seq, message))

    def _reject(self, count: int) -> None:
        self.counters.garbage_bytes += count
        del self._buffer[:count]

    def _track(self, seq: int) -> None:
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) & 0xFFFF
            if gap < 0x8000:  # a jump backwards is the peer restarting its numbering
                self.counters.dropped += gap
        self._last_seq = seq

    def _next_valid_frame(self) -> int | None:
        """Offset of the first complete frame with a valid CRC after offset 0, if any."""
        buffer = self._buffer
        start = buffer.find(SYNC, 1)
        while start >= 0:
            if len(buffer) >= start + HEADER_SIZE:
                length = buffer[start + 2]
                end = start + HEADER_SIZE + length
                if length <= MAX_PAYLOAD and len(buffer) >= end + _CRC_SIZE and \
                        crc16(bytes(buffer[start + 2:end])) == _CRC.unpack_from(buffer, end)[0]:
                    return start
            start = buffer.find(SYNC, start + 1)
        return None


def _parse(kind: int, payload: bytes) -> Message | None:
    cls = _TYPES.get(kind)
    if cls is None or len(payload) != cls.FORMAT.size:
        return None
    return cls._make(cls.FORMAT.unpack(payload))
