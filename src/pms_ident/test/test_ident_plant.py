"""Acceptance on the Table-1 second-order plant (SPEC §1): the lab's Q5–Q9 numbers.

The plant has poles at -98.36 and -861.7 rad/s: its dominant time constant is
1 / 98.36 = 10.17 ms and the sum of both is 10.17 + 1.16 = 11.33 ms. A first-order fit
lands between them depending on how it weighs the fast pole's early curvature (step) or
phase lag (frequency), hence the accepted tau range of 10.0 to 11.7 ms; its DC gain is
168.28 rad/s per V exactly.
"""

import math

import control
import numpy as np
import pytest

from pms_ident.identification import (
    detect_segments, identify_frequency, identify_steps, validate_model)
from pms_ident.segment_marks import Segment

from first_order_data import DT, held_input

# SPEC §1 Table 1 and the amplifier gain
J, KT, KB, D, R, L, KA = 140e-7, 0.052, 0.057, 1e-6, 2.4, 2.5e-3, 9.6
K_TABLE_1 = 168.29           # rad/s per V, SPEC §1 DC gain
TAU_RANGE = (10.0e-3, 11.7e-3)  # s, see the module docstring
IDENTIFY = (0.5, -0.5, 1.0, -1.0)  # V; the 2.5 V step is held out for validation
HELD_OUT = 2.5                     # V
FREQUENCIES = 2.0 * 10.0 ** (np.arange(13) / 5.0)  # rad/s: 2 to 502, 5 per decade


def _plant():
    a = np.array([[-D / J, KT / J], [-KB / L, -R / L]])
    b = np.array([[0.0], [KA / L]])
    return control.c2d(control.ss(a, b, [[1.0, 0.0]], 0.0), DT, 'zoh')


def _experiment(start=1700000000.0):
    """Return steps (1 s hold, 1 s rest) then the 0.5 V sweep, each sine settled >= 0.1 s."""
    specs = [('rest', 1.0, {})]
    for amplitude in IDENTIFY + (HELD_OUT,):
        specs += [('step', 1.0, {'amplitude': amplitude}), ('rest', 1.0, {})]
    for frequency in FREQUENCIES:
        period = 2.0 * math.pi / frequency
        cycles = {'settle_cycles': math.ceil(0.1 / period),
                  'measured_cycles': max(2, math.ceil(0.5 / period))}
        duration = (cycles['settle_cycles'] + cycles['measured_cycles']) * period
        specs += [('sine', duration, {'amplitude': 0.5, 'frequency': float(frequency),
                                      **cycles}), ('rest', 0.2, {})]
    segments, sample = [], 0
    for kind, duration, parameters in specs:
        samples = math.ceil(duration / DT - 1e-9)
        segments.append(Segment(index=len(segments), kind=kind, start=start + sample * DT,
                                end=start + (sample + samples) * DT, **parameters))
        sample += samples
    return segments


def _record(segments, noise, seed=0):
    """t, u (command at t[k-1] held into u[k]) and the plant's speed y plus tach noise."""
    t, u = held_input(segments)
    # python-control holds U[k] over [t[k], t[k+1]): that is our u[k+1]
    y = control.forced_response(_plant(), T=DT * np.arange(t.size),
                                U=np.append(u[1:], 0.0)).outputs
    return t, u, y + np.random.default_rng(seed).normal(0.0, noise, t.size)


SEGMENTS = _experiment()
NOISES = [0.0, 1.0]  # rad/s: the ideal plant and a tachometer with 1 rad/s of noise
NOISE_IDS = ['ideal', 'tach-noise-1rad/s']


@pytest.fixture(scope='module', params=NOISES, ids=NOISE_IDS)
def recording(request):
    return _record(SEGMENTS, request.param)


def _held_out_step():
    return next(segment for segment in SEGMENTS
                if segment.kind == 'step' and segment.amplitude == HELD_OUT)


def test_table_1_plant_has_the_spec_dc_gain():
    assert control.dcgain(_plant()) == pytest.approx(K_TABLE_1, rel=1e-4)


@pytest.mark.parametrize('nonlinear', [False, True], ids=['log-slope', 'nonlinear'])
def test_step_method_gives_the_dc_gain_and_dominant_time_constant(recording, nonlinear):
    t, u, y = recording
    steps = [segment for segment in SEGMENTS
             if segment.kind != 'step' or segment.amplitude != HELD_OUT]
    result = identify_steps(t=t, u=u, y=y, segments=steps)
    assert len(result.steps) == len(IDENTIFY) and not result.skipped
    estimate = result.nonlinear if nonlinear else result.log_slope
    assert estimate.k == pytest.approx(K_TABLE_1, rel=5e-3)
    assert TAU_RANGE[0] < estimate.tau < TAU_RANGE[1]
    for step in result.steps:
        fit = step.nonlinear if nonlinear else step
        assert fit.k == pytest.approx(K_TABLE_1, rel=5e-3)
        assert TAU_RANGE[0] < fit.tau < TAU_RANGE[1]
        # the fast pole shows as dead time of up to its time constant, 1.16 ms
        delay = fit.delay if nonlinear else step.apparent_delay
        assert 0.5 / 861.7 < delay < 1.2 / 861.7


def test_frequency_method_gives_the_dc_gain_and_time_constant(recording):
    t, u, y = recording
    result = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    assert len(result.points) == FREQUENCIES.size and not result.skipped
    assert result.k == pytest.approx(K_TABLE_1, rel=0.02)
    assert TAU_RANGE[0] < result.tau < TAU_RANGE[1]


@pytest.mark.parametrize('method', ['step', 'step_nonlinear', 'frequency'])
def test_identified_models_predict_the_held_out_step(recording, method):
    t, u, y = recording
    identify = [segment for segment in SEGMENTS if segment != _held_out_step()]
    if method == 'frequency':
        model = identify_frequency(t=t, u=u, y=y, segments=identify).model()
    else:
        model = identify_steps(t=t, u=u, y=y, segments=identify).model(
            nonlinear=method == 'step_nonlinear')
    held_out = _held_out_step()
    result = validate_model(model=model, t=t, u=u, y=y, start=held_out.start - 0.1,
                            end=held_out.end, experiment='step 2.5 V')
    assert result.fit_percent > 90.0


def test_segments_from_the_input_alone_match_the_marks(recording):
    t, u, y = recording
    detected = detect_segments(t=t, u=u)
    assert [s.kind for s in detected] == [s.kind for s in SEGMENTS]
    assert [(s.start, s.end) for s in detected] == [(s.start, s.end) for s in SEGMENTS]
    marked = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    unmarked = identify_steps(t=t, u=u, y=y)
    assert unmarked.log_slope == marked.log_slope
    swept = identify_frequency(t=t, u=u, y=y)
    assert swept.k == pytest.approx(identify_frequency(t=t, u=u, y=y, segments=SEGMENTS).k,
                                    rel=1e-3)


def test_the_lab_figures_are_written(recording, tmp_path):
    from matplotlib.image import imread

    from pms_ident.identification import figures

    t, u, y = recording
    steps = identify_steps(t=t, u=u, y=y, segments=SEGMENTS)
    sweep = identify_frequency(t=t, u=u, y=y, segments=SEGMENTS)
    held_out = _held_out_step()
    validation = validate_model(model=steps.model(), t=t, u=u, y=y,
                                start=held_out.start - 0.1, end=held_out.end,
                                experiment='step 2.5 V')
    written = [
        figures.plot_step(steps.steps[0], tmp_path / 'step.png'),
        figures.plot_step_log(steps.steps[0], tmp_path / 'log.png'),
        figures.plot_bode(sweep, tmp_path / 'figures' / 'bode.png'),
        figures.plot_validation(validation, tmp_path / 'validation.png'),
    ]
    for path in written:
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert imread(path).shape[0] >= 500  # 4.5 in at 120 dpi
