"""Whole-record output-error fit on synthetic records with known truth, and real EV3 data.

Tolerances from the issue: k within 2 %, tau within 5 %, dead time within 1 ms.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from pms_ident.identification import IdentificationError, fit_output_error, simulate_first_order
from pms_ident.identification.recordings import read_table, speed_from_position

K, TAU = 2.0, 0.05       # rad/s per V, s
EV3 = Path('/work/shared/data/ev3-large-motor')


def staircase(*, rate=200.0, jitter=0.2, seconds=20.0, seed=1):
    """Random levels held for random durations, sampled with +-jitter of the interval."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate * (1.0 + rng.uniform(-jitter, jitter, round(seconds * rate)))
    t = np.concatenate(([0.0], np.cumsum(dt)))
    changes = np.cumsum(rng.uniform(0.05, 0.6, 100))
    levels = rng.uniform(-1.0, 1.0, changes.size + 1)
    # u[n] acts over (t[n-1], t[n]]: the level commanded at t[n-1]
    u = levels[np.searchsorted(changes, np.concatenate(([0.0], t[:-1])))]
    return t, u


def prbs(*, rate=500.0, seconds=10.0, bit=0.02, seed=2):
    t = np.arange(round(seconds * rate) + 1) / rate
    bits = np.random.default_rng(seed).integers(0, 2, round(seconds / bit) + 1)
    return t, np.r_[0.0, np.where(bits[(t[:-1] / bit).astype(int)] > 0, 1.0, -1.0)]


def chirp(*, rate=1000.0, seconds=10.0):
    t = np.arange(round(seconds * rate) + 1) / rate
    phase = 2.0 * math.pi * (0.2 * t + 0.5 * (20.0 - 0.2) / seconds * t ** 2)
    return t, np.r_[0.0, np.sin(phase[:-1])]


@pytest.mark.parametrize('excitation, delay', [
    (staircase, 6e-3), (prbs, 3.3e-3), (chirp, 2.0e-3),
], ids=['staircase-jitter', 'prbs', 'chirp'])
def test_any_excitation_gives_k_tau_and_the_dead_time(excitation, delay):
    t, u = excitation()
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=delay, initial=0.3)
    y = y + np.random.default_rng(5).normal(0.0, 0.02, t.size)
    fit = fit_output_error(t=t, u=u, y=y)
    assert fit.k == pytest.approx(K, rel=0.02)
    assert fit.tau == pytest.approx(TAU, rel=0.05)
    assert fit.delay == pytest.approx(delay, abs=1e-3)
    assert fit.holdout is None and fit.fit_percent > 90.0


def test_a_fractional_dead_time_is_found_exactly_not_rounded_to_a_sample():
    t, u = staircase(jitter=0.0, rate=1000.0, seconds=5.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=2.37e-3)
    fit = fit_output_error(t=t, u=u, y=y)
    assert fit.delay == pytest.approx(2.37e-3, abs=1e-7)
    assert fit.k == pytest.approx(K, rel=1e-6) and fit.tau == pytest.approx(TAU, rel=1e-6)


def test_the_starting_values_come_from_the_data():
    t, u = prbs()
    y = simulate_first_order(t=t, u=u, k=-40.0, tau=0.2, delay=0.01)
    k0, tau0, delay0 = fit_output_error(t=t, u=u, y=y).start
    assert k0 == pytest.approx(-40.0, rel=0.2) and tau0 == pytest.approx(0.2, rel=0.3)
    assert delay0 == pytest.approx(0.01, abs=2.0 / 500.0)


def test_the_held_out_window_is_left_out_and_validated():
    t, u = staircase()
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=6e-3)
    y = y + np.random.default_rng(7).normal(0.0, 0.02, t.size)
    y[t > 15.0] += 5.0  # the held-out part disagrees: the fit must not see it
    fit = fit_output_error(t=t, u=u, y=y, holdout=(15.0, float(t[-1])))
    assert fit.k == pytest.approx(K, rel=0.02) and fit.samples == np.count_nonzero(t < 15.0)
    assert fit.holdout_fit_percent < 50.0


def test_standard_errors_are_honest():
    """On 200 noise realisations the z-scores of k, tau, theta have std 0.7..1.5."""
    t, u = prbs(seconds=4.0)
    clean = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=4e-3)
    rng = np.random.default_rng(11)
    z = []
    for _ in range(200):
        fit = fit_output_error(t=t, u=u, y=clean + rng.normal(0.0, 0.05, t.size))
        z.append([(fit.k - K) / fit.k_stderr, (fit.tau - TAU) / fit.tau_stderr,
                  (fit.delay - 4e-3) / fit.delay_stderr])
    spread = np.std(z, axis=0)
    assert np.all((0.7 < spread) & (spread < 1.5)), spread


@pytest.mark.parametrize('case, message', [
    ('constant', 'constant input: u stays at 1 V'),
    ('short', 'too short: 3 samples'),
    ('backwards', 'sample times must increase strictly'),
    ('no-response', 'output is constant'),
], ids=['constant', 'short', 'backwards', 'no-response'])
def test_bad_records_are_refused_in_one_line(case, message):
    t, u = prbs(seconds=1.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU)
    if case == 'constant':
        u = np.ones_like(t)
    elif case == 'short':
        t, u, y = t[:3], u[:3], y[:3]
    elif case == 'backwards':
        t = t.copy()
        t[100] = t[98]
    elif case == 'no-response':
        y = np.zeros_like(t)
    with pytest.raises(IdentificationError, match=message) as error:
        fit_output_error(t=t, u=u, y=y)
    assert '\n' not in str(error.value)


def test_speed_from_position_is_central_and_does_not_lag():
    t = np.sort(np.random.default_rng(3).uniform(0.0, 1.0, 200))
    speed = speed_from_position(t=t, position=3.0 * t ** 2)
    # exact for a quadratic position inside (no half-sample lag), one-sided at the ends
    assert np.allclose(speed[1:-1], 6.0 * t[1:-1])


@pytest.mark.skipif(not EV3.is_dir(), reason='the shared EV3 data are not here')
def test_the_ev3_step_gives_the_readme_model():
    t, u, y = read_table(EV3 / 'clean.csv', columns=('t_s', 'u_V', 'omega_rad_s'))
    fit = fit_output_error(t=t, u=u, y=y, input_before=0.0)
    assert fit.k == pytest.approx(2.118, rel=0.02)
    assert 0.070 < fit.tau < 0.092


@pytest.mark.skipif(not EV3.is_dir(), reason='the shared EV3 data are not here')
@pytest.mark.parametrize('n, gain, phase', [(1, 1.95, -11.2), (2, 1.84, -23.1),
                                            (3, 1.69, -33.4)], ids=['0.5Hz', '1Hz', '1.5Hz'])
def test_the_ev3_sine_runs_agree_with_the_step_model(n, gain, phase):
    """Position in degrees, duty 100 sin(n 3.1419 t) % at 0.0738 V per %: README's table."""
    position, t = np.loadtxt(EV3 / 'raw' / 'RobotLab2_Data' / f'sin_log{n}pi.txt').T
    y = speed_from_position(t=t, position=np.deg2rad(position))
    u = np.r_[0.0, 7.38 * np.sin(n * 3.1419 * t[:-1])]
    fit = fit_output_error(t=t, u=u, y=y)
    response = fit.k * np.exp(-1j * n * 3.1419 * fit.delay) / (1j * n * 3.1419 * fit.tau + 1)
    # the README's own sine fits, within the friction-bound scatter of k (README: 10 %)
    assert abs(response) == pytest.approx(gain, rel=0.1)
    assert math.degrees(np.angle(response)) == pytest.approx(phase, abs=8.0)
