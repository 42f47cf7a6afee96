"""Scaling between raw codes and SI units, range selection and channel mapping."""

import math

import pytest

from pms_driver.calibration import (AnalogRange, CalibrationError, ChannelMap, ChannelSpec,
                                    DacCalibration, EncoderCalibration, LinearCalibration,
                                    Unwrapper, select_range, tach_counts_per_rad_s)
from pms_driver.errors import DriverError


def test_encoder_counts_to_angle():
    encoder = EncoderCalibration(counts_per_rev=2048)
    assert encoder.angle(2048) == pytest.approx(2 * math.pi)
    assert encoder.angle(-1) == pytest.approx(-2 * math.pi / 2048)
    assert EncoderCalibration(counts_per_rev=-2048).angle(512) == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize('value', [0, 2048.0, True, None], ids=['zero', 'float', 'bool', 'none'])
def test_encoder_refuses_a_bad_count(value):
    with pytest.raises(CalibrationError, match='counts_per_rev'):
        EncoderCalibration(counts_per_rev=value)


def test_tachometer_scale_from_volts_and_adc_step():
    # 0.02 V per rad/s into an ADC of 0.4 mV per count: 50 counts per rad/s
    assert tach_counts_per_rad_s(volts_per_rad_s=0.02, adc_volts_per_count=4e-4) == \
        pytest.approx(50.0)
    tach = LinearCalibration(per_unit=50.0, offset=12.0)
    assert tach.to_physical(12.0 + 50.0 * 168.28) == pytest.approx(168.28)
    assert tach.to_raw(tach.to_physical(-3000.0)) == pytest.approx(-3000.0)
    with pytest.raises(CalibrationError, match='adc_volts_per_count'):
        tach_counts_per_rad_s(volts_per_rad_s=0.02, adc_volts_per_count=0.0)
    with pytest.raises(CalibrationError, match='per_unit'):
        LinearCalibration(per_unit=math.nan)


def test_bridge_dac_rounds_clamps_and_offsets():
    step = 2.5 / 2047
    dac = DacCalibration.symmetric(volts_per_code=step, code_limit=2047)
    assert dac.to_code(1.0) == 819 and dac.to_voltage(819) == pytest.approx(1.0, abs=step / 2)
    assert (dac.to_code(3.0), dac.to_code(-3.0)) == (2047, -2047)
    assert (dac.voltage_min, dac.voltage_max) == pytest.approx((-2.5, 2.5))
    shifted = DacCalibration.symmetric(volts_per_code=step, code_limit=2047, offset=0.01)
    assert shifted.to_voltage(shifted.to_code(0.0)) == pytest.approx(0.0, abs=step / 2)
    assert shifted.to_code(0.0) == -8  # 0.01 V / 1.22 mV


def test_comedi_dac_from_a_range_with_gain_and_offset_correction():
    ao = AnalogRange(low=-10.0, high=10.0, maxdata=65535)
    assert ao.to_code(0.0) == 32768 and ao.to_physical(65535) == 10.0
    nominal = DacCalibration.from_range(ao)
    assert nominal.to_code(2.5) == ao.to_code(2.5)
    # the card outputs 2 % more than nominal and 5 mV of offset: codes compensate both
    corrected = DacCalibration.from_range(ao, gain=1.02, offset=0.005)
    for voltage in (-2.5, 0.0, 1.0, 2.5):
        code = corrected.to_code(voltage)
        produced = 1.02 * ao.to_physical(code) + 0.005
        assert produced == pytest.approx(voltage, abs=1.02 * ao.step)


def test_analog_range_clamps_and_validates():
    ai = AnalogRange(low=-5.0, high=5.0, maxdata=4095)
    assert (ai.to_code(-9.0), ai.to_code(9.0)) == (0, 4095)
    assert ai.to_physical(ai.to_code(1.234)) == pytest.approx(1.234, abs=ai.step / 2)
    with pytest.raises(CalibrationError, match='high'):
        AnalogRange(low=1.0, high=1.0, maxdata=4095)
    with pytest.raises(CalibrationError, match='maxdata'):
        AnalogRange(low=0.0, high=1.0, maxdata=0)


def test_range_selection_takes_the_narrowest_covering_range():
    ranges = [(-10.0, 10.0), (-5.0, 5.0), (-0.5, 0.5), (0.0, 5.0)]
    assert select_range(ranges, low=-2.5, high=2.5) == 1
    assert select_range(ranges, low=-0.5, high=0.5) == 2  # the bounds may touch
    assert select_range(ranges, low=0.0, high=4.0) == 3  # unipolar beats a wider bipolar
    with pytest.raises(CalibrationError, match=r'no range covers \[-12, 12\].*\[-10, 10\]'):
        select_range(ranges, low=-12.0, high=12.0)


def test_unwrapper_extends_a_wrapping_counter():
    unwrap = Unwrapper(bits=32, signed=True)
    assert unwrap.update(0xFFFFFFFF) == -1  # first reading: two's complement
    assert unwrap.update(5) == 5
    assert unwrap.update(0x7FFFFFFF) == 0x7FFFFFFF
    assert unwrap.update(0x80000005) == 0x80000005  # past the signed wrap, still counting up
    unwrap.reset()
    assert unwrap.update(3) == 3
    counter = Unwrapper(bits=24, signed=False)
    values = [counter.update(raw) for raw in (0xFFFFF0, 0x000010, 0xFFFFF8)]
    assert values == [0xFFFFF0, 0x1000010, 0xFFFFF8]
    with pytest.raises(CalibrationError, match='bits'):
        Unwrapper(bits=1, signed=False)


def test_channel_map_needs_one_angle_source_and_distinct_channels():
    command = ChannelSpec(subdevice=1, channel=0)
    tach = ChannelSpec(subdevice=0, channel=2, aref='diff')
    encoder = ChannelSpec(subdevice=None, channel=0)
    assert ChannelMap(command=command, tach=tach, encoder=encoder).position_source == 'encoder'
    pot = ChannelSpec(subdevice=0, channel=3)
    assert ChannelMap(command=command, tach=tach,
                      potentiometer=pot).position_source == 'potentiometer'
    with pytest.raises(CalibrationError, match='exactly one source'):
        ChannelMap(command=command, tach=tach)
    with pytest.raises(CalibrationError, match='both on channel 2'):
        ChannelMap(command=command, tach=tach, potentiometer=ChannelSpec(subdevice=0, channel=2))


@pytest.mark.parametrize('changes, word', [
    ({'aref': 'floating'}, 'aref'), ({'channel': -1}, 'channel'), ({'range': 1.5}, 'range'),
    ({'subdevice': True}, 'subdevice')], ids=['aref', 'channel', 'range', 'subdevice'])
def test_channel_spec_refuses_bad_settings(changes, word):
    settings = {'subdevice': 0, 'channel': 0, **changes}
    with pytest.raises(CalibrationError, match=word):
        ChannelSpec(**settings)


def test_calibration_errors_are_driver_errors_and_value_errors():
    assert issubclass(CalibrationError, DriverError) and issubclass(CalibrationError, ValueError)
