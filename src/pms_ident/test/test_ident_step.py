"""Step method (handout Q5–Q7): log-slope and nonlinear fits on synthetic first-order data."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.signal

from pms_ident.identification import (
    TAU_DEFINITION_STEP, IdentificationError, identify_step, identify_steps, segment_span,
    simulate_first_order)
from pms_ident.segment_marks import Segment
from pms_sim.first_order import load_model, save_model

from first_order_data import DT, K, TAU, record as _record

AMPLITUDES = (0.5, -0.5, 1.0, -1.0, 2.5, -2.5)  # V, the handout's steps, both signs


def _plan(amplitudes, *, hold=1.0, rest=1.0, start=1700000000.0):
    """Rest, then each step followed by a rest, on the sample grid (durations in s)."""
    specs = [('rest', rest, 0.0)] + [item for a in amplitudes
                                     for item in (('step', hold, a), ('rest', rest, 0.0))]
    segments, sample = [], 0
    for kind, duration, amplitude in specs:
        samples = round(duration / DT)
        segments.append(Segment(index=len(segments), kind=kind, start=start + sample * DT,
                                end=start + (sample + samples) * DT, amplitude=amplitude))
        sample += samples
    return segments


SEGMENTS = _plan(AMPLITUDES)


@pytest.mark.parametrize('delay', [0.0, 2.5e-3], ids=['no-delay', 'delay-2.5ms'])
def test_exact_first_order_data_give_k_and_tau(delay):
    t, u, y = _record(SEGMENTS, delay=delay)
    result = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    assert not result.skipped and len(result.steps) == len(AMPLITUDES)
    for step, amplitude in zip(result.steps, AMPLITUDES):
        assert step.amplitude == pytest.approx(amplitude)
        assert step.k == pytest.approx(K, rel=1e-3)
        assert step.tau == pytest.approx(TAU, rel=1e-3)
        # dead time shows as the intercept, not in the slope
        assert step.apparent_delay == pytest.approx(delay, abs=1e-3 * TAU)
        assert step.nonlinear.k == pytest.approx(K, rel=1e-3)
        assert step.nonlinear.tau == pytest.approx(TAU, rel=1e-3)
        assert step.nonlinear.delay == pytest.approx(delay, abs=1e-3 * TAU)
    for estimate in (result.log_slope, result.nonlinear):
        assert estimate.k == pytest.approx(K, rel=1e-3)
        assert estimate.tau == pytest.approx(TAU, rel=1e-3)


def test_log_window_runs_from_the_step_to_the_floor():
    # noise-free, the window ends where y_ss - y falls below 2 % of the step: ln(1/0.02) tau
    t, u, y = _record(SEGMENTS)
    step = identify_step(t=t, u=u, y=y, segment=SEGMENTS[1])
    # (times near 1.7e9 s carry float64 rounding of 0.24 us)
    assert step.window[0] == pytest.approx(DT, abs=1e-6)
    assert step.window[1] == pytest.approx(TAU * math.log(50.0), abs=DT)
    assert step.log_line == pytest.approx(step.intercept - step.log_time / step.tau)
    assert step.log_value[:step.window_samples] == pytest.approx(
        -step.log_time[:step.window_samples] / TAU, abs=1e-9)
    assert step.y_model == pytest.approx(step.y, abs=1e-9)
    assert step.nonlinear.y_model == pytest.approx(step.y, abs=1e-6)
    assert step.tau_definition == TAU_DEFINITION_STEP


def _scores(result, delay):
    """(estimate - truth) / reported standard error of k, tau (and delay) of each method."""
    small = result.steps[0]
    fits = (small, small.nonlinear, result.log_slope, result.nonlinear)
    scores = [(fit.k - K) / fit.k_stderr for fit in fits]
    scores += [(fit.tau - TAU) / fit.tau_stderr for fit in fits]
    if delay:
        scores += [(fit.delay - delay) / fit.delay_stderr for fit in fits[1::2]]
    return scores


CASES = [(0.5, 0.0, False), (2.0, 0.0, False), (2.0, 1.5e-3, True)]
CASE_IDS = ['0.5rad/s', '2rad/s', '2rad/s-delay-1.5ms']


@pytest.mark.parametrize('noise, delay, fit_delay', CASES, ids=CASE_IDS)
def test_noisy_data_give_k_and_tau_within_three_sigma(noise, delay, fit_delay):
    t, u, y = _record(SEGMENTS, delay=delay, noise=noise, seed=0)
    result = identify_steps(t=t, u=u, y=y, segments=SEGMENTS, fit_delay=fit_delay)
    assert np.all(np.abs(_scores(result, delay)) < 3.0)


@pytest.mark.parametrize('noise, delay, fit_delay', CASES, ids=CASE_IDS)
def test_reported_standard_errors_are_honest(noise, delay, fit_delay):
    # over seeds the errors divided by the reported sigma must scatter like N(0, 1): an rms
    # near 1 (neither optimistic nor inflated), ~0.3 % beyond 3, none beyond 4. The delay
    # is kept away from its bound 0, where the one-sided fit would bias tau.
    scores = np.array([_scores(identify_steps(
        t=t, u=u, y=y, segments=SEGMENTS, fit_delay=fit_delay), delay)
        for t, u, y in (_record(SEGMENTS, delay=delay, noise=noise, seed=seed)
                        for seed in range(20))])
    rms = np.sqrt(np.mean(scores ** 2, axis=0))
    assert np.all((0.6 < rms) & (rms < 1.4)), rms
    assert np.mean(np.abs(scores) > 3.0) <= 0.02 and np.abs(scores).max() < 4.0


@pytest.mark.parametrize('correlation', [0.0, 0.8], ids=['white', 'lag-1-correlated'])
def test_standard_errors_follow_the_noise(correlation):
    # k from two tail means of n samples: sigma_k = sigma sqrt(2 / n_eff) / A, where
    # correlated noise has n_eff = n (1 - rho) / (1 + rho) independent samples
    segments = _plan([2.5], hold=4.0, rest=4.0)
    t, u, y = _record(segments)
    white = np.random.default_rng(0).normal(0.0, 1.0, t.size)
    noise = scipy.signal.lfilter([math.sqrt(1.0 - correlation ** 2)], [1.0, -correlation],
                                 white)
    step = identify_steps(t=t, u=u, y=y + noise, segments=segments).steps[0]
    effective = 0.25 * 4.0 / DT * (1.0 - correlation) / (1.0 + correlation)
    assert step.noise_std == pytest.approx(1.0, rel=0.15)
    assert step.k_stderr == pytest.approx(math.sqrt(2.0 / effective) / 2.5, rel=0.2)


def test_steps_found_from_the_input_alone_give_the_same_estimate():
    t, u, y = _record(SEGMENTS, noise=0.5)
    marked = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    detected = identify_steps(t=t, u=u, y=y)
    assert detected.log_slope == marked.log_slope
    assert [step.segment.start for step in detected.steps] == [
        step.segment.start for step in marked.steps]


def test_the_step_instant_comes_from_the_applied_input():
    # a driver with a computation delay applies the step one sample after the mark
    t, u, y = _record(SEGMENTS)
    late = [dataclasses.replace(segment, start=segment.start - DT, end=segment.end - DT)
            for segment in SEGMENTS]
    step = identify_step(t=t, u=u, y=y, segment=late[1])
    assert step.step_time == pytest.approx(SEGMENTS[1].start, abs=1e-9)
    assert step.tau == pytest.approx(TAU, rel=1e-3)


def test_disagreeing_steps_inflate_the_combined_error():
    # a 0.1 V dead zone makes k depend on the amplitude: (A - 0.1) / A of the true gain
    t, u, _ = _record(SEGMENTS)
    y = simulate_first_order(t=t, u=np.sign(u) * np.maximum(np.abs(u) - 0.1, 0.0), k=K,
                             tau=TAU) + np.random.default_rng(0).normal(0.0, 0.5, t.size)
    result = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    gains = np.array([step.k for step in result.steps])
    assert gains == pytest.approx(K * (1.0 - 0.1 / np.abs(AMPLITUDES)), rel=2e-3)
    assert result.log_slope.k_reduced_chi2 > 100.0
    assert result.log_slope.k_stderr > 0.5 * gains.std() / math.sqrt(gains.size)


@pytest.mark.parametrize('nonlinear', [False, True], ids=['log-slope', 'nonlinear'])
def test_the_result_builds_a_model_file(tmp_path, nonlinear):
    t, u, y = _record(SEGMENTS, noise=0.5)
    result = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    model = result.model(nonlinear=nonlinear, experiment='synthetic steps')
    estimate = result.nonlinear if nonlinear else result.log_slope
    assert (model.k, model.tau, model.delay) == (estimate.k, estimate.tau, estimate.delay)
    assert model.method == ('step_nonlinear' if nonlinear else 'step')
    assert len(model.fit['steps']) == len(AMPLITUDES)
    assert load_model(save_model(model, tmp_path / 'model.yaml')) == model


def _rest_before_each_step_removed():
    """Return steps back to back with a sine-like ramp between: no constant input precedes."""
    segments = _plan([1.0])
    t, u, y = _record(segments)
    ramp = segment_span(t=t, start=segments[0].start + 0.4, end=segments[1].start)
    u[ramp] = np.linspace(-0.5, 0.5, ramp.stop - ramp.start)
    return t, u, y, segments


@pytest.mark.parametrize('case, message', [
    ('sine-segment', 'is a rest, not a step'),
    ('no-rest-before', 'tail of the rest before the step starts only'),
    ('no-response', 'does not respond'),
    ('short-hold', 'tail of the step starts only .* hold steps and rests at least'),
    ('input-not-held', 'not held during the step'),
    ('disabled-driver', 'does not change at the step'),
], ids=['not-a-step', 'no-rest-before', 'no-response', 'short-hold', 'input-not-held',
        'disabled-driver'])
def test_unusable_steps_are_refused_with_the_reason(case, message):
    segments = _plan([1.0], hold=0.05 if case == 'short-hold' else 1.0)
    t, u, y = _record(segments)
    segment = segments[1]
    if case == 'sine-segment':
        segment = segments[0]
    elif case == 'no-rest-before':
        t, u, y, segments = _rest_before_each_step_removed()
    elif case == 'no-response':
        y = np.random.default_rng(0).normal(0.0, 0.1, t.size)
    elif case == 'input-not-held':
        u[segment_span(t=t, start=segment.start + 0.5, end=segment.end)] = 0.5
    elif case == 'disabled-driver':
        u[:] = 0.0
    with pytest.raises(IdentificationError, match=message):
        identify_step(t=t, u=u, y=y, segment=segment)


def test_a_recording_whose_steps_all_fail_names_the_first_reason():
    segments = _plan([1.0, -1.0], hold=0.05)
    t, u, y = _record(segments)
    with pytest.raises(IdentificationError, match='no step could be identified: step segment 1'):
        identify_steps(t=t, u=u, y=y, segments=segments)


def test_bad_steps_are_skipped_and_reported():
    segments = _plan([1.0, 2.5])
    t, u, y = _record(segments)
    u[segment_span(t=t, start=segments[1].start + 0.5, end=segments[1].end)] = 0.5
    result = identify_steps(t=t, u=u, y=y, segments=segments)
    assert [step.segment.index for step in result.steps] == [3]
    assert result.skipped[0][0] == 1 and 'not held' in result.skipped[0][1]
    assert math.isnan(result.log_slope.k_reduced_chi2)


def test_a_recording_without_steps_is_refused():
    sine = Segment(index=0, kind='sine', start=0.0, end=1.0, amplitude=0.5, frequency=31.4)
    t = DT * np.arange(1001)
    u = np.r_[0.0, sine.command(t[:-1])]
    with pytest.raises(IdentificationError, match='no excitation: .* no step segment'):
        identify_steps(t=t, u=u, y=u, segments=[sine])


@pytest.mark.parametrize('settings', [
    {'tail_fraction': 0.0}, {'tail_fraction': 0.8}, {'n_sigma': 0.0}, {'floor_fraction': 1.0},
], ids=['no-tail', 'tail-too-long', 'n-sigma', 'floor'])
def test_bad_settings_are_refused(settings):
    t, u, y = _record(SEGMENTS)
    with pytest.raises(IdentificationError, match='need 0 < tail_fraction'):
        identify_steps(t=t, u=u, y=y, segments=SEGMENTS, **settings)


def _step_from_rest(*, rest, tau=0.04, rate=500.0, noise=0.05, seed=4, transient=0.0):
    """Return a 0.8 V step after ``rest`` s of recording at rest (no input change before)."""
    t = np.arange(round((rest + 1.0) * rate) + 1) / rate
    u = np.where(t > rest + 0.5 / rate, 0.8, 0.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=tau, initial=transient)
    y += np.random.default_rng(seed).normal(0.0, noise, t.size)
    segment = Segment(index=1, kind='step', start=float(t[np.argmax(u > 0) - 1]),
                      end=float(t[-1]), amplitude=0.8)
    return t, u, y, segment


def test_a_flat_rest_that_starts_the_recording_is_settled_however_short():
    # 0.2 s = 5 tau of rest: its tail starts 3.75 tau into the recording
    t, u, y, segment = _step_from_rest(rest=0.2)
    result = identify_step(t=t, u=u, y=y, segment=segment)
    assert result.k == pytest.approx(K, rel=3 * result.k_stderr / K + 1e-3)
    assert result.tau == pytest.approx(0.04, abs=3 * result.tau_stderr + 1e-4)


def test_a_rest_that_starts_the_recording_while_the_motor_still_moves_is_refused():
    t, u, y, segment = _step_from_rest(rest=0.2, transient=20.0)
    with pytest.raises(IdentificationError, match='rest that starts the recording is not '
                       r'settled: its speed drifts by [\d.]+ rad/s'):
        identify_step(t=t, u=u, y=y, segment=segment)
