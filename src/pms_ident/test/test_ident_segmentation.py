"""Segments from the experiment's marks and from the input alone, and refused recordings."""

import math

import numpy as np
import pytest

from pms_ident.errors import PmsIdentError
from pms_ident.identification import (
    IdentificationError, check_recording, detect_segments, find_segments, identify_frequency,
    identify_steps, segment_span, segmentation, simulate_first_order, validate_model)
from pms_ident.segment_marks import Segment

DT = 1e-3  # s, the lab's 1 kHz sample rate


def _plan(specs, *, start=0.0):
    """Back-to-back segments on the sample grid from (kind, duration [s], parameters).

    A sine's duration is its settle + measured cycles, rounded up to whole samples.
    """
    segments, sample = [], 0
    for kind, duration, parameters in specs:
        if kind == 'sine':
            cycles = parameters['settle_cycles'] + parameters['measured_cycles']
            duration = cycles * 2.0 * math.pi / parameters['frequency']
        samples = math.ceil(duration / DT - 1e-9)
        segments.append(Segment(index=len(segments), kind=kind, start=start + sample * DT,
                                end=start + (sample + samples) * DT, **parameters))
        sample += samples
    return segments


def _record(segments):
    """Sample instants and the held input of the experiment (command at t[k-1] in u[k])."""
    start = segments[0].start
    t = start + DT * np.arange(round((segments[-1].end - start) / DT) + 1)
    u = np.full(t.size, segments[0].command(start))
    for segment in segments:
        span = segment_span(t=t, start=segment.start, end=segment.end)
        u[span] = segment.command(t[span.start - 1:span.stop - 1])
    return t, u


def _sine(frequency, settle, measured, amplitude=0.5, offset=0.0):
    return ('sine', None, {'amplitude': amplitude, 'offset': offset, 'frequency': frequency,
                           'settle_cycles': settle, 'measured_cycles': measured})


REST = ('rest', 0.5, {})
STEPS = [REST] + [item for amplitude in (0.5, -0.5, 1.0, -1.0, 2.5, -2.5)
                  for item in (('step', 1.0, {'amplitude': amplitude}), REST)]
SWEEP = [REST] + [item for frequency in 2.0 * 10.0 ** (np.arange(13) / 5.0)
                  for item in (_sine(float(frequency), 1 + int(frequency * 0.1 / 6.28),
                                     2 + int(frequency * 0.5 / 6.28)), ('rest', 0.2, {}))]
EXPERIMENTS = {
    'steps': STEPS,
    'sweep': SWEEP,
    'staircase': [REST, ('step', 1.0, {'amplitude': 0.5}),
                  ('step', 1.0, {'offset': 0.5, 'amplitude': 0.5}), REST],
    # periods of whole samples, so each sine ends exactly where the next starts
    'back-to-back-sines': [REST, _sine(2 * math.pi / 0.1, 1, 3), _sine(2 * math.pi / 0.04, 2, 6),
                           REST],
    'sine-with-offset': [REST, _sine(31.4, 1, 3, offset=1.0), REST],
}


def _same(detected, marked):
    """Assert two segment lists agree to a sample in time and to 1e-6 in parameters."""
    assert [s.kind for s in detected] == [s.kind for s in marked]
    for found, mark in zip(detected, marked):
        assert found.start == pytest.approx(mark.start, abs=1e-9)
        assert found.end == pytest.approx(mark.end, abs=1e-9)
        for name in ('amplitude', 'offset'):
            assert getattr(found, name) == pytest.approx(getattr(mark, name), abs=1e-6)
        assert found.frequency == pytest.approx(mark.frequency, rel=1e-6)


@pytest.mark.parametrize('name', EXPERIMENTS, ids=list(EXPERIMENTS))
def test_input_alone_gives_the_marked_segments(name):
    marked = _plan(EXPERIMENTS[name], start=1700000000.25)
    t, u = _record(marked)
    _same(detect_segments(t=t, u=u), marked)
    assert find_segments(t=t, u=u, segments=marked) == tuple(marked)


def test_jittered_sample_times_give_the_marked_segments():
    # a real-time driver samples with jitter; marks are still sample instants
    t = np.cumsum(np.random.default_rng(5).uniform(0.8 * DT, 1.2 * DT, 6000))
    sine_end = int(np.searchsorted(t, t[2500] + 4 * 2 * math.pi / 20.0))
    bounds = [0, 500, 1500, 2500, sine_end, sine_end + 500]
    kinds = [('rest', {}), ('step', {'amplitude': 1.0}), ('rest', {}),
             ('sine', {'amplitude': 0.5, 'frequency': 20.0, 'settle_cycles': 1,
                       'measured_cycles': 3}), ('rest', {})]
    marked = [Segment(index=index, kind=kind, start=t[bounds[index]],
                      end=t[bounds[index + 1]], **parameters)
              for index, (kind, parameters) in enumerate(kinds)]
    t = t[:bounds[-1] + 1]
    u = np.zeros(t.size)
    for segment in marked:
        span = segment_span(t=t, start=segment.start, end=segment.end)
        u[span] = segment.command(t[span.start - 1:span.stop - 1])
    detected = detect_segments(t=t, u=u)
    assert [(s.kind, s.start, s.end) for s in detected] == [
        (s.kind, s.start, s.end) for s in marked]
    assert detected[3].frequency == pytest.approx(20.0, rel=1e-4)


def test_detected_sines_count_their_whole_cycles():
    marked = _plan([REST, _sine(50.0, 2, 6), REST])
    t, u = _record(marked)
    sine = detect_segments(t=t, u=u)[1]
    assert (sine.settle_cycles, sine.measured_cycles) == (2, 6)
    assert sine.measured_window()[1] <= sine.end


def test_a_chirp_between_rests_is_not_taken_for_a_sine():
    t = DT * np.arange(4000)
    sweep = (t > 1.0) & (t <= 3.0)
    u = np.where(sweep, 0.5 * np.sin(2.0 * np.pi * (2.0 * (t - 1.0) + 4.0 * (t - 1.0) ** 2)),
                 0.0)
    u[(t > 3.0) & (t <= 3.5)] = 1.0
    kinds = [segment.kind for segment in detect_segments(t=t, u=u)]
    assert 'sine' not in kinds and 'step' in kinds


def test_marks_are_cut_to_the_recording():
    marked = _plan(STEPS)
    t, u = _record(marked)
    inside = slice(1200, 4200)
    found = find_segments(t=t[inside], u=u[inside], segments=marked)
    assert found[0].index == 1 and found[-1].end == pytest.approx(t[inside][-1])
    assert found[1:-1] == tuple(marked[2:len(found)])


def test_marks_from_another_clock_are_refused():
    marked = _plan(STEPS, start=100.0)
    t, u = _record(_plan(STEPS))
    with pytest.raises(IdentificationError, match='none of the 13 segment marks'):
        find_segments(t=t, u=u, segments=marked)


def test_segment_span_tolerates_rounded_mark_times():
    t = 1700000000.0 + DT * np.arange(100)
    span = segment_span(t=t, start=t[10] + 1e-7, end=t[20] - 1e-7)
    assert (span.start, span.stop) == (11, 21)


def test_identification_errors_are_package_errors_and_value_errors():
    assert issubclass(IdentificationError, PmsIdentError)
    assert issubclass(IdentificationError, ValueError)


@pytest.mark.parametrize('u, message', [
    (np.full(3000, 0.3), 'constant input: u stays at 0.3 V'),
    (np.random.default_rng(0).normal(0.0, 1.0, 3000), 'no excitation'),
    (np.where(np.arange(3000) % 40 < 20, 1.0, 0.0), 'no excitation'),
], ids=['constant', 'noise', 'short-holds'])
def test_input_without_excitation_is_refused(u, message):
    with pytest.raises(IdentificationError, match=message):
        detect_segments(t=DT * np.arange(u.size), u=u)


@pytest.mark.parametrize('change, message', [
    ({'u': np.r_[np.zeros(100), np.nan, np.ones(99)]}, 'u has 1 NaN or inf values'),
    ({'y': np.r_[np.zeros(199), np.inf]}, 'y has 1 NaN or inf values'),
    ({'t': DT * np.arange(5), 'u': np.ones(5), 'y': np.ones(5)}, 'too short: 5 samples'),
    ({'t': np.r_[DT * np.arange(100), np.nan, DT * np.arange(101, 200)]},
     't has 1 NaN or inf values, the first at sample 100'),
    ({'t': np.r_[DT * np.arange(199), np.inf]}, 't has 1 NaN or inf values'),
    ({'t': np.r_[-np.inf, DT * np.arange(1, 200)]}, 't has 1 NaN or inf values'),
    ({'t': np.r_[DT * np.arange(100), DT * np.arange(99, 199)]},
     'sample times must increase strictly; sample 100 '),
], ids=['nan-input', 'inf-output', 'short', 'nan-time', 'inf-last-time', 'inf-first-time',
        'repeated-time'])
def test_bad_recordings_are_refused(change, message):
    recording = {'t': DT * np.arange(200), 'u': np.ones(200), 'y': np.ones(200), **change}
    with pytest.raises(IdentificationError, match=message):
        check_recording(**recording)


def test_huge_finite_values_are_accepted():
    # their sum overflows to inf: the fast check must fall back, not refuse
    u = np.full(200, 1e308)
    t, checked_u, checked_y = check_recording(t=DT * np.arange(200), u=u, y=-u)
    assert checked_u is not None and np.array_equal(checked_y, -u)


def test_an_hour_at_1khz_segments_and_identifies():
    """3.6 M samples (how fast: benchmarks/bench_identify.py, a 1-hour bag)."""
    block = _plan([REST, ('step', 1.0, {'amplitude': 1.0}), REST, _sine(20.0, 1, 3),
                   ('rest', 0.2, {}), _sine(200.0, 4, 16)])
    t_block, u_block = _record(block)
    repeats = round(3600.0 / t_block[-1])
    u = np.concatenate([u_block[1:]] * repeats)
    t = DT * np.arange(u.size)
    y = simulate_first_order(t=t, u=u, k=168.29, tau=0.01017)
    y += np.random.default_rng(0).normal(0.0, 0.5, t.size)
    found = detect_segments(t=t, u=u)
    steps = identify_steps(t=t, u=u, y=y, segments=found)
    sweep = identify_frequency(t=t, u=u, y=y, segments=found)
    fit = validate_model(model=steps.model(), t=t, u=u, y=y).fit_percent
    assert [segment.kind for segment in found] == [segment.kind for segment in block] * repeats
    assert len(steps.steps) == repeats and len(sweep.points) == 2 * repeats
    assert steps.log_slope.k == pytest.approx(168.29, rel=1e-3) and fit > 99.0


@pytest.mark.parametrize('phase', [np.linspace(0.0, 2 * np.pi * 2.3, 3000),
                                   np.linspace(0.0, 2 * np.pi * 40.0, 3000),
                                   np.full(3000, 0.3)],
                         ids=['two-cycles', 'many-cycles', 'constant-phase'])
def test_sine_least_squares_equals_lstsq(phase):
    # closed-form normal equations, or lstsq itself when sin and cos are collinear
    rng = np.random.default_rng(6)
    values = 0.7 * np.sin(phase + 0.4) + 1.5 + rng.normal(0.0, 0.01, phase.size)
    basis = np.column_stack((np.sin(phase), np.cos(phase), np.ones_like(phase)))
    expected, *_ = np.linalg.lstsq(basis, values, rcond=None)
    a, b, offset, residual = segmentation._sine_least_squares(phase, values)
    assert [a, b, offset] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert residual == pytest.approx(values - basis @ expected, abs=1e-12)
