"""The wire protocol codec: framing, CRC, resynchronisation and loss accounting."""

import random

import pytest

from pms_driver.serial_protocol import (HEADER_SIZE, MAX_PAYLOAD, SYNC, BridgeSample, Command,
                                        Counters, Decoder, GetCounters, Hello, HelloAck,
                                        Received, Request, Zero, crc16, encode)

MESSAGES = [
    Hello(version=1),
    Request(),
    Command(dac_code=-2047),
    Zero(),
    GetCounters(),
    HelloAck(version=1, board_id=0xE001, counts_per_rev=2048, tach_counts_per_rad_s=50.0,
             dac_volts_per_code=0.5, dac_code_limit=2047),
    BridgeSample(request_seq=65535, timestamp_us=0xFFFFFFFF, encoder_count=-2**31,
                 tach_adc=-32768, dac_code=32767, status=0x001F),
    Counters(request_seq=1, rx_frames=2, rx_crc_errors=3, rx_garbage_bytes=4, rx_dropped=5,
             rx_malformed=6, watchdog_trips=2**32 - 1),
]


def reference_crc(data):
    """Bit-by-bit CRC-16/CCITT-FALSE, as a firmware without a table computes it."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021 if crc & 0x8000 else crc << 1) & 0xFFFF
    return crc


def stream(count, *, start=0):
    """``count`` consecutive SAMPLE frames."""
    return [encode(BridgeSample(k, 1000 * k, k, -k, k, 0), seq=start + k) for k in range(count)]


def test_crc_is_ccitt_false():
    assert crc16(b'123456789') == 0x29B1
    rng = random.Random(1)
    for _ in range(50):
        data = rng.randbytes(rng.randrange(40))
        assert crc16(data) == reference_crc(data)


@pytest.mark.parametrize('message', MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(message):
    frame = encode(message, seq=513)
    assert frame[:2] == SYNC and frame[2] == len(frame) - HEADER_SIZE - 2 <= MAX_PAYLOAD
    assert frame[4:6] == b'\x01\x02'  # little-endian sequence number
    assert Decoder().feed(frame) == [Received(513, message)]


def test_frame_layout_of_a_command():
    frame = encode(Command(dac_code=-2), seq=0x1234)
    assert frame[:8] == bytes([0xA5, 0x5A, 2, 0x03, 0x34, 0x12, 0xFE, 0xFF])
    assert int.from_bytes(frame[8:], 'little') == reference_crc(frame[2:8])


def test_sequence_numbers_wrap():
    assert encode(Request(), seq=65536) == encode(Request(), seq=0)


def test_split_anywhere_decodes_the_same():
    data = b''.join(stream(5))
    decoder = Decoder()
    out = [received for byte in data for received in decoder.feed(bytes([byte]))]
    assert [r.seq for r in out] == [0, 1, 2, 3, 4]
    assert decoder.counters.garbage_bytes == 0 and decoder.counters.frames == 5


def test_resynchronises_after_garbage_with_sync_bytes_in_it():
    garbage = b'\x00\xa5\xa5\x5a\x01\xff' + bytes(range(200, 256)) + b'\xa5'
    decoder = Decoder()
    out = decoder.feed(garbage + b''.join(stream(2)))
    assert [r.seq for r in out] == [0, 1]
    assert decoder.counters.garbage_bytes == len(garbage)


def test_bad_crc_is_counted_and_skipped():
    first, second, third = stream(3)
    broken = bytearray(second)
    broken[HEADER_SIZE + 3] ^= 0x10
    decoder = Decoder()
    out = decoder.feed(first + bytes(broken) + third)
    assert [r.seq for r in out] == [0, 2]
    assert decoder.counters.crc_errors == 1
    assert decoder.counters.dropped == 1  # the rejected frame shows as a sequence gap


def test_impossible_length_is_a_framing_error():
    decoder = Decoder()
    out = decoder.feed(SYNC + bytes([MAX_PAYLOAD + 1, 0x82, 0, 0]) + stream(1)[0])
    assert [r.seq for r in out] == [0]
    assert decoder.counters.bad_lengths == 1


def test_a_false_header_does_not_hold_back_a_complete_frame():
    # garbage that looks like the start of a long frame, then one real frame, then silence
    fake = SYNC + bytes([MAX_PAYLOAD, 0x82, 9, 0])
    decoder = Decoder()
    assert [r.seq for r in decoder.feed(fake + stream(1)[0])] == [0]


def test_dropped_frames_are_counted_from_sequence_gaps():
    frames = stream(10)
    decoder = Decoder()
    out = decoder.feed(b''.join(frames[k] for k in (0, 1, 4, 5, 9)))
    assert len(out) == 5
    assert decoder.counters.dropped == 2 + 3


def test_sequence_wrap_is_not_a_drop_and_a_restart_is_not_counted():
    decoder = Decoder()
    decoder.feed(encode(Request(), seq=65535) + encode(Request(), seq=0))
    assert decoder.counters.dropped == 0
    decoder.feed(encode(Request(), seq=10) + encode(Request(), seq=3))
    assert decoder.counters.dropped == 9  # 1 .. 9 missing; 10 -> 3 is a restart


def test_reset_forgets_the_sequence_history():
    decoder = Decoder()
    decoder.feed(encode(Request(), seq=100))
    decoder.reset()
    decoder.feed(encode(Request(), seq=7))
    assert decoder.counters.dropped == 0


def test_unknown_type_and_wrong_payload_size_are_malformed():
    def raw_frame(kind, payload):
        body = bytes([len(payload), kind, 0, 0]) + payload
        return SYNC + body + crc16(body).to_bytes(2, 'little')

    decoder = Decoder()
    out = decoder.feed(raw_frame(0x42, b'') + raw_frame(Command.TYPE, b'\x01') + stream(1)[0])
    assert len(out) == 1
    assert decoder.counters.malformed == 2


@pytest.mark.parametrize('seed', range(5), ids=lambda seed: f'seed{seed}')
def test_never_raises_and_only_delivers_true_frames(seed):
    rng = random.Random(seed)
    frames = stream(200)
    data = bytearray()
    for frame in frames:
        data += rng.randbytes(rng.choice((0, 0, 0, 1, 7)))
        frame = bytearray(frame)
        if rng.random() < 0.1:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        data += frame
    decoder = Decoder()
    out = []
    while data:
        cut = rng.randrange(1, 40)
        out += decoder.feed(bytes(data[:cut]))
        del data[:cut]
    truth = {encode(BridgeSample(k, 1000 * k, k, -k, k, 0), seq=k) for k in range(200)}
    assert all(encode(r.message, seq=r.seq) in truth for r in out)
    assert 150 < len(out) <= 200
    assert decoder.counters.frames >= len(out)
    Decoder().feed(rng.randbytes(5000))  # pure noise: no exception
