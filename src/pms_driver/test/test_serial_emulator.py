"""The emulator's ROS-free core: the real-time rig, the bridge logic and fault injection.

Time is passed in explicitly, so these tests run the plant faster than real time.
"""

import math

import pytest

from pms_driver.serial_emulator import EMULATOR_BOARD_ID, Bridge, EmulatedRig, FaultInjector
from pms_driver.serial_protocol import (BridgeSample, Command, Counters, Decoder, GetCounters,
                                        Hello, HelloAck, Request, Status, Zero, encode)
from pms_sim.parameters import preset

K_IDEAL = 168.28  # rad/s per V, SPEC §1
TAU = 10.17e-3  # s
STEP = 1e-4  # s, the emulator's simulation step
DAC_STEP = 2.5 / 2047  # V


def make_rig(name='ideal', **overrides):
    settings = dict(sample_time=STEP, seed=0, counts_per_rev=2048, tach_counts_per_rad_s=50.0,
                    dac_volts_per_code=DAC_STEP, dac_code_limit=2047, start=0.0)
    settings.update(overrides)
    return EmulatedRig(preset(name), **settings)


class Host:
    """A minimal host talking to a Bridge in-process."""

    def __init__(self, bridge):
        self.bridge = bridge
        self.decoder = Decoder()
        self.seq = 0

    def send(self, message, now, *, raw=b''):
        frame = raw + encode(message, seq=self.seq)
        self.seq += 1
        out = b''.join(self.bridge.receive(frame, now))
        return [received.message for received in self.decoder.feed(out)]


def test_rig_step_reaches_the_dc_gain_in_real_time_steps():
    rig = make_rig()
    rig.write_dac(819, 0.0)  # 1.0002 V
    stamp, count, tach, over = rig.latch(10 * TAU)
    volts = 819 * DAC_STEP
    assert tach / 50.0 == pytest.approx(K_IDEAL * volts, rel=1e-3)
    assert stamp == 101700 and not over
    theta = count * 2 * math.pi / 2048
    # angle of a first-order step: k u (t - tau (1 - e^(-t/tau))), within the second pole
    assert theta == pytest.approx(K_IDEAL * volts * (10 * TAU - TAU), rel=0.02)


def test_rig_zero_clamp_and_overrange():
    rig = make_rig(tach_counts_per_rad_s=100.0)
    assert rig.write_dac(5000, 0.0) is True and rig.dac_code == 2047
    rig.zero(0.5)
    stamp, count, tach, over = rig.latch(0.5)
    assert count == 0 and over and tach == 32767  # 2.5 V * 168 rad/s/V * 100 > 32767
    assert rig.latch(0.6)[1] > 0
    rig.zero(0.7)  # a second ZERO (a new session, a retried reset) zeroes again
    assert rig.latch(0.7)[1] == 0


def test_bridge_handshake_sample_and_command():
    rig = make_rig(counts_per_rev=1000, tach_counts_per_rad_s=40.0)
    host = Host(Bridge(rig))
    rig.write_dac(100, 0.0)
    [ack] = host.send(Hello(), 0.01)
    assert ack == HelloAck(1, EMULATOR_BOARD_ID, 1000, 40.0, pytest.approx(DAC_STEP), 2047)
    assert rig.dac_code == 0  # HELLO starts a session at rest
    assert host.send(Command(dac_code=-500), 0.02) == []
    [sample] = host.send(Request(), 0.1)
    assert isinstance(sample, BridgeSample)
    assert sample.request_seq == 2 and sample.dac_code == -500 and sample.status == 0
    assert sample.tach_adc < 0 and sample.encoder_count < 0
    [zeroed] = host.send(Zero(), 0.1)
    assert zeroed.request_seq == 3 and zeroed.encoder_count == 0


def test_bridge_reports_receive_errors_once_and_counts_them():
    host = Host(Bridge(make_rig()))
    host.send(Hello(), 0.0)
    [first] = host.send(Request(), 0.01, raw=b'\x00\x01\x02')
    assert first.status & Status.RX_ERRORS
    [second] = host.send(Request(), 0.02)
    assert not second.status & Status.RX_ERRORS
    [counters] = host.send(GetCounters(), 0.03)
    assert isinstance(counters, Counters)
    assert (counters.rx_frames, counters.rx_garbage_bytes, counters.rx_crc_errors) == (4, 3, 0)


def test_bridge_watchdog_drives_zero_and_flags_it():
    rig = make_rig()
    bridge = Bridge(rig, watchdog=0.1)
    host = Host(bridge)
    host.send(Command(dac_code=800), 0.0)
    bridge.poll(0.05)
    assert rig.dac_code == 800
    bridge.poll(0.2)
    assert rig.dac_code == 0 and bridge.watchdog_trips == 1
    [sample] = host.send(Request(), 0.21)
    assert sample.status & Status.WATCHDOG and sample.dac_code == 0
    host.send(Command(dac_code=800), 0.22)
    assert not host.send(Request(), 0.23)[0].status & Status.WATCHDOG


def test_bridge_counts_commands_since_the_host_connected():
    bridge = Bridge(make_rig())
    host = Host(bridge)
    host.send(Command(dac_code=7), 0.0)
    bridge.connect(0.1)
    host.send(Command(dac_code=0), 0.1)
    assert bridge.commands == [0]


def test_faults_drop_corrupt_and_garbage():
    faults = FaultInjector(seed=3)
    frames = [encode(Request(), seq=k) for k in range(6)]
    assert faults.command(['drop', '1'], 0.0) == 'ok drop 1 pending'
    faults.command(['corrupt', '1'], 0.0)
    faults.command(['garbage', '40'], 0.0)
    decoder = Decoder()
    received = decoder.feed(b''.join(faults.outgoing(frame) for frame in frames))
    assert [r.seq for r in received] == [2, 3, 4, 5]
    assert decoder.counters.crc_errors == 1 and decoder.counters.dropped == 0
    assert decoder.counters.garbage_bytes >= 40
    assert faults.injected == {'garbage_bytes': 40, 'corrupted': 1, 'dropped': 1, 'stalls': 0}


def test_fault_rates_and_stall():
    faults = FaultInjector(seed=1)
    faults.command(['rate', 'drop', '0.5'], 0.0)
    sent = [faults.outgoing(encode(Request(), seq=k)) for k in range(200)]
    assert 70 < sent.count(b'') < 130
    assert faults.command(['stall', '250'], 10.0) == 'ok stalled for 250 ms'
    assert faults.stalled(10.2) and not faults.stalled(10.25)


@pytest.mark.parametrize('words, match', [
    (['drop'], 'expected a count'), (['drop', 'x'], "got 'x'"), (['garbage', '-1'], '>= 0'),
    (['stall', '1e9'], '0 .. 60000'), (['rate', 'smoke', '1'], 'usage: rate'),
    (['rate', 'drop', '2'], 'probability'), (['explode'], 'unknown command')],
    ids=['no-count', 'not-a-number', 'negative', 'long-stall', 'bad-kind', 'bad-rate',
         'unknown'])
def test_bad_fault_commands_say_why(words, match):
    with pytest.raises(ValueError, match=match):
        FaultInjector().command(words, 0.0)
