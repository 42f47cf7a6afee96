"""ComediBackend: its thin comedilib layer against a stand-in module, and a missing comedilib.

No comedilib and no card are needed: :class:`StandInComedi` is NOT comedilib. It offers the
handful of calls the backend makes, with the short names of python3-comedilib, over a
made-up card whose ADC and DAC are ideal and linear. It can show that the backend picks
the subdevices, channels, ranges and references it should and scales the codes it gets;
it cannot show that a real card or driver behaves so.
"""

import math
import sys

import pytest

from pms_driver.calibration import CalibrationError
from pms_driver.comedi_backend import ComediBackend
from pms_driver.errors import BackendError, BackendUnavailable

AI, AO, DIO, COUNTER = 1, 2, 5, 6  # comedilib's SUBD_* values
BIPOLAR = [(-10.0, 10.0), (-5.0, 5.0), (-1.0, 1.0), (-0.1, 0.1)]
K_IDEAL = 168.28  # rad/s per V


class Range:
    """comedilib's comedi_range: min, max, unit."""

    def __init__(self, low, high):
        self.min, self.max, self.unit = low, high, 0


class StandInComedi:
    """A stand-in for the ``comedi`` module of python3-comedilib (not the real thing).

    The card: subdevice 0 analog in (16 channels, 16 bits), 1 analog out (2 channels,
    16 bits), 2 digital I/O, 3 counters (3 channels, 24 bits). Set ``volts`` for analog
    inputs and ``counts`` for counters; ``written`` records each output's (code, range).
    """

    SUBD_AI, SUBD_AO, SUBD_DIO, SUBD_COUNTER = AI, AO, DIO, COUNTER
    AREF_GROUND, AREF_COMMON, AREF_DIFF, AREF_OTHER = 0, 1, 2, 3
    ENODEV = 19

    def __init__(self, *, counters=True):
        self.subdevices = [(AI, 16, 65535, BIPOLAR), (AO, 2, 65535, BIPOLAR[:2]),
                           (DIO, 24, 1, [(0.0, 5.0)])]
        if counters:
            self.subdevices.append((COUNTER, 3, 0xFFFFFF, [(0.0, 1.0)]))
        self.volts = {}
        self.counts = {}
        self.written = {}
        self.reads = []
        self.failing = set()  # (subdevice, channel) whose next access fails
        self.opened = []
        self._errno = 0

    # the calls ComediBackend makes -------------------------------------------------------

    def open(self, path):
        if path != '/dev/comedi0':
            self._errno = self.ENODEV
            return None
        self.opened.append(path)
        return object()

    def close(self, device):
        self.opened.pop()
        return 0

    def find_subdevice_by_type(self, device, kind, start):
        for index, (subdevice_kind, *_) in enumerate(self.subdevices):
            if index >= start and subdevice_kind == kind:
                return index
        return -1

    def get_subdevice_type(self, device, subdevice):
        return self.subdevices[subdevice][0]

    def get_n_channels(self, device, subdevice):
        return self.subdevices[subdevice][1]

    def get_maxdata(self, device, subdevice, channel):
        return self.subdevices[subdevice][2]

    def get_n_ranges(self, device, subdevice, channel):
        return len(self.subdevices[subdevice][3])

    def get_range(self, device, subdevice, channel, index):
        return Range(*self.subdevices[subdevice][3][index])

    def data_read(self, device, subdevice, channel, range_index, aref):
        if self._fails(subdevice, channel):
            return [-1, 0]
        self.reads.append((subdevice, channel, range_index, aref))
        kind, _, maxdata, ranges = self.subdevices[subdevice]
        if kind == COUNTER:
            return [1, self.counts.get((subdevice, channel), 0) % (maxdata + 1)]
        low, high = ranges[range_index]
        volts = self.volts.get((subdevice, channel), 0.0)
        return [1, min(max(round((volts - low) / (high - low) * maxdata), 0), maxdata)]

    def data_write(self, device, subdevice, channel, range_index, aref, code):
        if self._fails(subdevice, channel):
            return -1
        self.written[subdevice, channel] = (code, range_index)
        return 1

    def errno(self):
        return self._errno

    def strerror(self, number):
        return {self.ENODEV: 'No such device', 5: 'Input/output error'}.get(number, 'Success')

    # helpers -----------------------------------------------------------------------------

    def _fails(self, subdevice, channel):
        if (subdevice, channel) in self.failing:
            self.failing.discard((subdevice, channel))
            self._errno = 5
            return True
        return False

    def output_volts(self, subdevice, channel):
        code, range_index = self.written[subdevice, channel]
        low, high = self.subdevices[subdevice][3][range_index]
        return low + code * (high - low) / self.subdevices[subdevice][2]


@pytest.fixture
def card():
    return StandInComedi()


def test_missing_comedilib_is_unavailable_with_a_one_line_reason(monkeypatch):
    monkeypatch.setitem(sys.modules, 'comedi', None)  # makes `import comedi` fail
    with pytest.raises(BackendUnavailable) as caught:
        ComediBackend()
    message = str(caught.value)
    assert message == ("backend 'comedi' needs python3-comedilib (apt install "
                       'python3-comedilib); it is not installed')
    assert '\n' not in message


def test_maps_channels_and_scales_codes(card):
    backend = ComediBackend(tach_channel=3, ai_aref='diff', counter_channel=2,
                            ao_channel=1, max_speed=200.0, comedi_module=card)
    card.counts[3, 2] = 0xFFFFF0  # the counter is anywhere when the backend opens
    first = backend.open(sample_time=1e-3)
    lsb = 10.0 / 65535  # V, on the +-5 V ranges
    assert first == (0.0, 0.0, pytest.approx(0.0, abs=lsb / 0.02), pytest.approx(0.0, abs=lsb))
    # command: +-2.5 V fits the +-5 V range (index 1); 0 V written first
    assert card.written[1, 1] == (32768, 1)
    backend.apply(1.0)
    assert card.written[1, 1] == (round(6.0 / 10.0 * 65535), 1)
    assert card.output_volts(1, 1) == pytest.approx(1.0, abs=lsb)
    # tachometer: 200 rad/s * 0.02 V/(rad/s) = 4 V fits +-5 V; 168.28 rad/s reads 3.3656 V
    card.volts[0, 3] = K_IDEAL * 0.02
    card.counts[3, 2] = 0xFFFFF0 + 512  # a quarter turn on, across the 24-bit wrap
    sample = backend.sample()
    assert sample.velocity == pytest.approx(K_IDEAL, abs=lsb / 0.02)
    assert sample.position == pytest.approx(math.pi / 2)
    assert sample.voltage == pytest.approx(1.0, abs=lsb)
    assert sample.time > 0.0
    assert (0, 3, 1, StandInComedi.AREF_DIFF) in card.reads
    assert (3, 2, 0, StandInComedi.AREF_GROUND) in card.reads
    assert backend.counters()['samples'] == 2 and backend.state() == 'ok'


def test_explicit_ranges_and_calibration_are_used(card):
    backend = ComediBackend(ao_range=0, tach_range=2, tach_volts_per_rad_s=0.005,
                            tach_offset=0.01, dac_gain=0.98, dac_offset=0.02,
                            comedi_module=card)
    backend.open(sample_time=1e-3)
    backend.apply(2.0)
    code, range_index = card.written[1, 0]
    assert range_index == 0
    # the card makes 0.98 * nominal + 0.02 V: the code asked for gives 2.0 V
    assert 0.98 * card.output_volts(1, 0) + 0.02 == pytest.approx(2.0, abs=20.0 / 65535)
    card.volts[0, 0] = 0.01 + 0.005 * 100.0
    assert backend.sample().velocity == pytest.approx(100.0, abs=2.0 / 65535 / 0.005)
    assert card.reads[-2][2] == 2  # the tachometer read on the +-1 V range


def test_reset_zeroes_the_angle_and_the_time(card):
    backend = ComediBackend(comedi_module=card)
    backend.open(sample_time=1e-3)
    card.counts[3, 0] = 4096
    assert backend.sample().position == pytest.approx(4 * math.pi)
    backend.apply(1.0)
    zero = backend.reset()
    assert (zero.time, zero.position, zero.voltage) == (0.0, 0.0, pytest.approx(0.0, abs=2e-4))
    card.counts[3, 0] = 4096 - 1024
    assert backend.sample().position == pytest.approx(-math.pi)


def test_potentiometer_gives_the_angle_without_a_counter():
    card = StandInComedi(counters=False)
    with pytest.raises(BackendUnavailable, match='no subdevice for the encoder counter'):
        ComediBackend(comedi_module=card).open(sample_time=1e-3)
    assert card.opened == []  # closed again
    backend = ComediBackend(position_source='potentiometer', pot_channel=5,
                            pot_volts_per_rad=1.5, pot_offset=0.2, comedi_module=card)
    card.volts[0, 5] = 0.2 + 1.5 * 1.0
    assert backend.open(sample_time=1e-3).position == pytest.approx(1.0, abs=1e-3)
    assert card.reads[-1][:3] == (0, 5, 1)  # +-1.5 pi V needs the +-5 V range


@pytest.mark.parametrize('settings, match', [
    ({'ao_subdevice': 3}, 'subdevice 3 of /dev/comedi0 cannot serve as the command output'),
    ({'tach_channel': 16}, 'tachometer input channel 16 does not exist'),
    ({'voltage_limit': 20.0}, r'command output: no range covers \[-20, 20\]'),
    ({'tach_range': 7}, 'has no range 7'),
    ({'device': '/dev/comedi9'}, 'cannot open /dev/comedi9: No such device')],
    ids=['wrong-type', 'no-channel', 'no-range', 'bad-range', 'no-device'])
def test_impossible_channel_maps_are_unavailable(card, settings, match):
    backend = ComediBackend(comedi_module=card, **settings)
    with pytest.raises(BackendUnavailable, match=match):
        backend.open(sample_time=1e-3)
    assert card.opened == []


def test_read_and_write_failures_raise_from_sample_and_recover(card):
    backend = ComediBackend(comedi_module=card)
    backend.open(sample_time=1e-3)
    card.failing.add((0, 0))
    with pytest.raises(BackendError, match=r'reading the tachometer input \(subdevice 0, '
                                           r'channel 0\) failed: Input/output error'):
        backend.sample()
    assert backend.state().startswith('error: comedi: reading the tachometer')
    backend.sample()
    assert backend.state() == 'ok'
    card.failing.add((1, 0))
    backend.apply(1.0)  # fails; reported by the next sample
    with pytest.raises(BackendError, match='writing the command output'):
        backend.sample()
    assert backend.counters() == {'samples': 2, 'read_errors': 1, 'write_errors': 1,
                                  'dac_clamped': 0}


def test_close_drives_zero_and_releases_the_card(card):
    backend = ComediBackend(comedi_module=card)
    backend.open(sample_time=1e-3)
    backend.apply(2.0)
    backend.close()
    assert card.output_volts(1, 0) == pytest.approx(0.0, abs=10.0 / 65535)
    assert card.opened == [] and backend.state() == 'closed'
    with pytest.raises(BackendError, match='call open'):
        backend.sample()


@pytest.mark.parametrize('settings, match', [
    ({'position_source': 'laser'}, 'position_source'),
    ({'position_source': 'potentiometer'}, 'pot_volts_per_rad'),
    ({'dac_gain': 0.0}, 'dac_gain'), ({'ai_aref': 'floating'}, 'aref'),
    ({'tach_volts_per_rad_s': 0.0}, 'per_unit'), ({'counts_per_rev': 0}, 'counts_per_rev')],
    ids=['source', 'pot', 'gain', 'aref', 'tach', 'cpr'])
def test_bad_settings_are_refused(card, settings, match):
    with pytest.raises(CalibrationError, match=match):
        ComediBackend(comedi_module=card, **settings)
