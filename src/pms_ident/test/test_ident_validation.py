"""Exact first-order simulation on a held input, and the NRMSE validation fit."""

import control
import numpy as np
import pytest

from pms_ident.identification import (
    IdentificationError, nrmse_fit, simulate_first_order, validate_model, validation)
from pms_sim.first_order import FirstOrderModel

K, TAU = 168.29, 0.01017  # rad/s per V, s: SPEC §1 first-order approximation
DT = 1e-3                 # s


def _loop(t, u, k, tau, initial):
    """Run the reference: the exact ZOH recurrence, one sample at a time."""
    x = [initial]
    for i in range(1, t.size):
        a = np.exp(-(t[i] - t[i - 1]) / tau)
        x.append(a * x[-1] + (1.0 - a) * k * u[i])
    return np.array(x)


def test_matches_python_control_zoh_discretisation():
    rng = np.random.default_rng(1)
    t = DT * np.arange(2000)
    u = rng.normal(size=t.size)
    plant = control.c2d(control.tf([K], [TAU, 1.0]), DT, 'zoh')
    # python-control holds U[k] over [t[k], t[k+1]); our u[k] is held over (t[k-1], t[k]]
    reference = control.forced_response(plant, T=t, U=np.append(u[1:], 0.0)).outputs
    assert simulate_first_order(t=t, u=u, k=K, tau=TAU) == pytest.approx(reference, abs=1e-9)


def test_uneven_sample_times_and_initial_state():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.5 * DT, 1.5 * DT, 3000))
    u = rng.normal(size=t.size)
    expected = _loop(t, u, K, TAU, initial=30.0)
    assert simulate_first_order(t=t, u=u, k=K, tau=TAU, initial=30.0) == pytest.approx(
        expected, abs=1e-9)


@pytest.mark.parametrize('delay', [0.0, DT, 3 * DT, 2.4 * DT, 0.3 * DT, 0.5, 10.0],
                         ids=['none', 'one-sample', 'whole-samples', 'fractional', 'sub-sample',
                              'long', 'beyond-record'])
@pytest.mark.parametrize('uneven', [False, True], ids=['even', 'uneven'])
def test_delayed_sample_interval_is_the_searched_one(delay, uneven):
    # the interval (t[j-1], t[j]] holding t - delay: j = i - lag when a lag is found
    rng = np.random.default_rng(4)
    t = (np.cumsum(rng.uniform(0.2 * DT, 1.8 * DT, 5000)) if uneven
         else 1.8e9 + DT * np.arange(5000))  # epoch-like stamps: rounded intervals
    lag = validation._constant_lag(t, t - delay)
    searched = np.searchsorted(t, t - delay, side='left')
    assert (lag is not None) == np.array_equal(
        searched, np.maximum(np.arange(t.size) - (lag or 0), 0))
    assert uneven or lag is not None or delay == DT  # even sampling: a lag (unless on edges)


@pytest.mark.parametrize('delay', [0.0, 3 * DT, 2.4 * DT, 0.3 * DT],
                         ids=['none', 'whole-samples', 'fractional', 'sub-sample'])
def test_delay_equals_a_delayed_held_input(delay):
    # the delayed staircase, held on a grid 10 times finer, simulated without delay
    rng = np.random.default_rng(3)
    fine = 10
    t = DT * np.arange(500)
    u = rng.normal(size=t.size)
    t_fine = DT / fine * np.arange((t.size - 1) * fine + 1)
    # fine sample j is held over (t_fine[j-1], t_fine[j]]: the delayed u in its middle,
    # and 0 V before the record (the model rests at its initial state there)
    held = np.searchsorted(t, t_fine - DT / fine / 2 - delay, side='left')
    u_fine = np.where(held > 0, u[np.clip(held, 0, t.size - 1)], 0.0)
    expected = simulate_first_order(t=t_fine, u=u_fine, k=K, tau=TAU)[::fine]
    assert simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=delay) == pytest.approx(
        expected, abs=1e-9)


def test_nrmse_fit_definition():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert nrmse_fit(y=y, y_hat=y) == 100.0
    assert nrmse_fit(y=y, y_hat=np.full(4, y.mean())) == pytest.approx(0.0)
    assert nrmse_fit(y=y, y_hat=y + 0.1) == pytest.approx(
        100.0 * (1.0 - 0.2 / np.linalg.norm(y - y.mean())))


def test_nrmse_fit_of_a_constant_output_is_undefined():
    with pytest.raises(IdentificationError, match='constant'):
        nrmse_fit(y=np.ones(5), y_hat=np.ones(5))


def test_validate_model_estimates_the_initial_state_and_cuts_the_window():
    t = DT * np.arange(600)
    u = np.where(t > 0.1, 2.5, 0.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, initial=-20.0)
    model = FirstOrderModel(k=K, tau=TAU)
    result = validate_model(model=model, t=t, u=u, y=y, start=0.05, end=0.4,
                            experiment='step 2.5 V')
    assert result.t[0] == pytest.approx(0.05) and result.t[-1] == pytest.approx(0.4)
    assert result.initial == pytest.approx(y[50], abs=1e-9)
    assert result.fit_percent == pytest.approx(100.0, abs=1e-6)
    assert result.experiment == 'step 2.5 V' and result.model is model


def test_validate_model_reports_a_worse_model_as_a_lower_fit():
    t = DT * np.arange(600)
    u = np.where(t > 0.1, 2.5, 0.0)
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU)
    good = validate_model(model=FirstOrderModel(k=K, tau=TAU), t=t, u=u, y=y)
    slow = validate_model(model=FirstOrderModel(k=K, tau=2 * TAU), t=t, u=u, y=y)
    assert slow.fit_percent < good.fit_percent - 5.0
    assert slow.rmse > 1.0


@pytest.mark.parametrize('t, u, message', [
    (np.arange(5.0), np.zeros(5), 'too short'),
    (np.arange(20.0), np.r_[np.zeros(19), np.nan], 'NaN or inf'),
    (np.r_[np.arange(10.0), np.arange(10.0)], np.zeros(20), 'increase strictly'),
    (np.arange(20.0), np.zeros(19), 'equally long'),
    (np.zeros((20, 2)), np.zeros(20), '1-D'),
], ids=['short', 'nan', 'time-goes-back', 'lengths', 'shape'])
def test_bad_recordings_are_refused(t, u, message):
    with pytest.raises(IdentificationError, match=message):
        simulate_first_order(t=t, u=u, k=K, tau=TAU)


@pytest.mark.parametrize('tau, delay', [(0.0, 0.0), (TAU, -1e-3), (np.nan, 0.0)],
                         ids=['tau-zero', 'negative-delay', 'nan'])
def test_bad_parameters_are_refused(tau, delay):
    with pytest.raises(IdentificationError, match='tau'):
        simulate_first_order(t=DT * np.arange(20), u=np.ones(20), k=K, tau=tau, delay=delay)


@pytest.mark.parametrize('tau_samples', [0.5, 10.0, 1e3, 1e9],
                         ids=['fast', 'lab', 'slow', 'almost-integrator'])
def test_free_response_equals_one_running_sum(tau_samples):
    # summed block by block and stopped at the underflow, yet the values of one cumsum
    rng = np.random.default_rng(5)
    a = np.exp(-rng.uniform(0.5, 1.5, 20000) / tau_samples)
    expected = np.exp(np.cumsum(np.log(a)))
    assert np.array_equal(validation.first_order_scan(a, np.zeros(a.size))[1], expected)
