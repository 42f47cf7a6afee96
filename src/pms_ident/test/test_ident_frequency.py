"""Frequency method (handout Q8–Q9): sine fits, sampled-data Bode points, first-order fit."""

import dataclasses
import math

import control
import numpy as np
import pytest

from pms_ident.identification import (
    TAU_DEFINITION_FREQUENCY, IdentificationError, fit_sine, identify_frequency, segment_span)
from pms_ident.segment_marks import Segment
from pms_sim.first_order import load_model, save_model

from first_order_data import DT, K, TAU, record as _record

# the handout's sweep: 0.5 V from 2 rad/s, 5 frequencies per decade, up to ~500 rad/s
FREQUENCIES = 2.0 * 10.0 ** (np.arange(13) / 5.0)


def _plan(frequencies, *, amplitude=0.5, start=1700000000.0):
    """Rest, then per frequency a sine (settling >= 10 tau, >= 0.5 s measured) and a rest."""
    segments, sample = [], 0

    def add(kind, samples, **parameters):
        nonlocal sample
        segments.append(Segment(index=len(segments), kind=kind, start=start + sample * DT,
                                end=start + (sample + samples) * DT, **parameters))
        sample += samples

    add('rest', 200)
    for frequency in frequencies:
        cycles = 2.0 * math.pi / frequency
        settle, measured = math.ceil(10 * TAU / cycles), max(2, math.ceil(0.5 / cycles))
        add('sine', math.ceil((settle + measured) * cycles / DT - 1e-9), amplitude=amplitude,
            frequency=float(frequency), settle_cycles=settle, measured_cycles=measured)
        add('rest', 200)
    return segments


SEGMENTS = _plan(FREQUENCIES)


def test_fit_sine_recovers_amplitude_phase_and_offset_at_epoch_times():
    t = 1700000000.0 + DT * np.arange(3000)
    x = 2.0 * np.sin(20.0 * (t - t[0]) + 0.7) - 0.3
    fit = fit_sine(t=t, x=x, frequency=20.0, reference=t[0])
    assert (fit.amplitude, fit.phase, fit.offset) == pytest.approx((2.0, 0.7, -0.3), abs=1e-6)
    assert fit.fit_percent == pytest.approx(100.0) and fit.samples == 3000
    assert fit.phasor == pytest.approx(2.0 * np.exp(0.7j))


def test_fit_sine_standard_errors_are_honest():
    # sigma_A = sigma_phi A = noise sqrt(2 / n) for white noise over whole cycles
    t = DT * np.arange(1000)
    scores = []
    for seed in range(40):
        x = np.sin(2 * np.pi * 4 * t + 1.0) + np.random.default_rng(seed).normal(0, 0.1, t.size)
        fit = fit_sine(t=t, x=x, frequency=2 * np.pi * 4)
        assert fit.amplitude_stderr == pytest.approx(0.1 * math.sqrt(2 / t.size), rel=0.1)
        scores.append([(fit.amplitude - 1.0) / fit.amplitude_stderr,
                       (fit.phase - 1.0) / fit.phase_stderr])
    assert 0.7 < np.sqrt(np.mean(np.square(scores))) < 1.3


def test_points_are_the_exact_sampled_data_response():
    # the raw ratio A_out / A_in, phi_out - phi_in at the sample times is the ZOH-sampled
    # response; python-control's c2d holds U[k] over [t[k], t[k+1]), one sample before ours
    t, u, y = _record(SEGMENTS)
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    sampled = control.c2d(control.tf([K], [TAU, 1.0]), DT, 'zoh')
    expected = np.exp(1j * result.frequency * DT) * sampled(np.exp(1j * result.frequency * DT))
    assert result.gain == pytest.approx(np.abs(expected), rel=1e-6)
    assert result.phase == pytest.approx(np.unwrap(np.angle(expected)), abs=1e-6)
    # u[k] acted before t[k], so the plant's input leads the samples by half a sample
    # (14 deg at 500 rad/s): the points lag less than the continuous G(jw)
    continuous = np.angle(K / (1j * result.frequency * TAU + 1.0))
    assert result.phase - continuous == pytest.approx(result.frequency * DT / 2, abs=0.01)


@pytest.mark.parametrize('delay', [0.0, 2.4e-3], ids=['no-delay', 'delay-2.4ms'])
def test_exact_first_order_data_give_k_tau_and_delay(delay):
    t, u, y = _record(SEGMENTS, delay=delay)
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS, fit_delay=delay > 0.0)
    assert not result.skipped and len(result.points) == FREQUENCIES.size
    assert result.k == pytest.approx(K, rel=1e-3)
    assert result.tau == pytest.approx(TAU, rel=1e-3)
    assert result.delay == pytest.approx(delay, abs=1e-3 * TAU)
    assert result.relative_rms < 1e-4
    # the sampled model drawn on the dense grid passes through the points
    assert np.interp(result.frequency, result.model_frequency, result.sampled_gain) == (
        pytest.approx(result.gain, rel=1e-3))


def test_phase_is_unwrapped_across_frequency():
    # 15 ms of dead time takes the phase past -360 degrees within the sweep
    t, u, y = _record(SEGMENTS, delay=0.015)
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    assert np.all(np.diff(result.phase) < 0.0) and result.phase[-1] < -2 * math.pi
    assert result.delay == pytest.approx(0.015, abs=1e-3 * TAU)


CASES = [(1.0, 0.0, False), (3.0, 1.5e-3, True)]
CASE_IDS = ['1rad/s', '3rad/s-delay-1.5ms']


def _scores(result, delay):
    scores = [(result.k - K) / result.k_stderr, (result.tau - TAU) / result.tau_stderr]
    return scores + ([(result.delay - delay) / result.delay_stderr] if delay else [])


@pytest.mark.parametrize('noise, delay, fit_delay', CASES, ids=CASE_IDS)
def test_noisy_data_give_k_and_tau_within_three_sigma(noise, delay, fit_delay):
    t, u, y = _record(SEGMENTS, delay=delay, noise=noise)
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS, fit_delay=fit_delay)
    assert np.all(np.abs(_scores(result, delay)) < 3.0)


@pytest.mark.parametrize('noise, delay, fit_delay', CASES, ids=CASE_IDS)
def test_reported_standard_errors_are_honest(noise, delay, fit_delay):
    # points weighted by their own errors: over seeds the z-scores scatter like N(0, 1)
    scores = np.array([_scores(identify_frequency(
        t=t, u=u, y=y, segments=SEGMENTS, fit_delay=fit_delay), delay)
        for t, u, y in (_record(SEGMENTS, delay=delay, noise=noise, seed=seed)
                        for seed in range(20))])
    rms = np.sqrt(np.mean(scores ** 2, axis=0))
    assert np.all((0.6 < rms) & (rms < 1.4)), rms
    assert np.mean(np.abs(scores) > 3.0) <= 0.02 and np.abs(scores).max() < 4.0


def test_sines_found_from_the_input_alone_give_the_same_response():
    t, u, y = _record(SEGMENTS, noise=0.5)
    marked = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    detected = identify_frequency(t=t, u=u, y=y)
    assert detected.frequency == pytest.approx(marked.frequency, rel=1e-6)
    assert detected.gain == pytest.approx(marked.gain, rel=2e-3)
    assert detected.phase == pytest.approx(marked.phase, abs=2e-3)
    assert detected.k == pytest.approx(marked.k, rel=1e-3)
    assert detected.tau == pytest.approx(marked.tau, rel=1e-2)


def test_the_result_builds_a_model_file(tmp_path):
    t, u, y = _record(SEGMENTS, noise=0.5)
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    model = result.model(experiment='synthetic sweep')
    assert (model.k, model.tau, model.delay) == (result.k, result.tau, result.delay)
    assert model.method == 'frequency' and model.tau_definition == TAU_DEFINITION_FREQUENCY
    assert len(model.fit['points']) == FREQUENCIES.size
    assert load_model(save_model(model, tmp_path / 'model.yaml')) == model


def test_unusable_sines_are_skipped_with_the_reason():
    segments = list(SEGMENTS)
    # the 2 rad/s sine cut short, so its measured cycles do not fit
    segments[1] = dataclasses.replace(segments[1], end=segments[1].start + 1.0)
    t, u, y = _record(SEGMENTS)
    result = identify_frequency(t=t, u=u, y=y, segments=segments)
    assert [index for index, _ in result.skipped] == [1]
    assert 'fewer than 1 settling + 2 measured' in result.skipped[0][1]
    assert len(result.points) == FREQUENCIES.size - 1


def test_a_sine_the_driver_did_not_apply_is_skipped():
    t, u, y = _record(SEGMENTS)
    u[segment_span(t=t, start=SEGMENTS[3].start, end=SEGMENTS[3].end)] = 0.0
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    assert 'applied input is constant' in dict(result.skipped)[3]


def test_a_sine_above_nyquist_is_skipped():
    segments = _plan([20.0, 4000.0])
    t, u, y = _record(_plan([20.0, 50.0]))
    result = identify_frequency(t=t, u=u, y=y, segments=segments + _plan([50.0])[1:2])
    assert 'above the Nyquist frequency' in dict(result.skipped)[3]


def test_fewer_than_two_sines_are_refused():
    segments = _plan([20.0])
    t, u, y = _record(segments)
    with pytest.raises(IdentificationError, match='no excitation: 1 usable sine segments'):
        identify_frequency(t=t, u=u, y=y, segments=segments)
