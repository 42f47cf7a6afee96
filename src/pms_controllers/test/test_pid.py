"""Tests of the discrete PI(D) core: clamp, dt guards, bumpless changes, anti-windup."""

import dataclasses
import math

import numpy as np
import pytest

from pms_controllers.simulation import FirstOrderPlant, simulate_discrete
from pms_controllers.errors import GainsError, InputError
from pms_controllers.pid import GapLimits, Pid, PidGains
from pms_sim.first_order import FirstOrderModel

#: Ideal first-order model of the PMS (SPEC section 1): k [rad/s per V], tau [s].
MODEL = FirstOrderModel(k=168.29, tau=0.01017)
#: Controller period [s] (1 kHz).
DT = 1e-3
#: Velocity PI placing a double pole at -2/tau: p [V s/rad], i [V/rad].
PI = PidGains(p=(4.0 - 1.0) / MODEL.k, i=MODEL.tau * (2.0 / MODEL.tau) ** 2 / MODEL.k)
#: Round-off allowance on a voltage [V]: far below a 12-bit DAC step (5 V / 4096).
VOLT_TOL = 1e-9


def run(pid, samples, setpoint, measurement):
    """Step ``pid`` with constant inputs; return the outputs [V]."""
    return np.array([pid.step(setpoint, measurement, DT) for _ in range(samples)])


@pytest.mark.parametrize('strategy', ['back_calculation', 'conditional_integration', 'none'])
@pytest.mark.parametrize('error, limit', [(1e4, 2.5), (-1e4, -2.5)], ids=['high', 'low'])
def test_output_is_clamped(strategy, error, limit):
    pid = Pid(dataclasses.replace(PI, antiwindup_strategy=strategy))
    outputs = run(pid, 50, error, 0.0)
    assert np.all(outputs == limit)
    assert pid.state.saturated
    assert pid.state.unsaturated_output != pid.state.output


@pytest.mark.parametrize('limits', [(-1.0, 0.5), (0.2, 2.0)], ids=['asymmetric', 'positive'])
def test_custom_clamp(limits):
    pid = Pid(dataclasses.replace(PI, u_clamp_min=limits[0], u_clamp_max=limits[1]))
    assert pid.step(1e4, 0.0, DT) == limits[1]
    pid.reset()
    assert pid.step(-1e4, 0.0, DT) == limits[0]


def test_dt_zero_returns_last_output_and_keeps_state():
    pid = Pid(PI)
    last = run(pid, 5, 100.0, 20.0)[-1]
    state = pid.state
    assert pid.step(500.0, -50.0, 0.0) == last
    assert pid.state == state


@pytest.mark.parametrize('dt', [-1e-3, -1e-9], ids=['sample', 'jitter'])
def test_negative_dt_raises_without_state_change(dt):
    pid, twin = Pid(PI), Pid(PI)
    run(pid, 5, 100.0, 20.0)
    run(twin, 5, 100.0, 20.0)
    with pytest.raises(InputError, match='dt'):
        pid.step(100.0, 20.0, dt)
    assert pid.state == twin.state
    assert pid.step(100.0, 25.0, DT) == twin.step(100.0, 25.0, DT)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf], ids=['nan', 'inf', '-inf'])
@pytest.mark.parametrize('name', ['setpoint', 'measurement', 'dt', 'measurement_rate'])
def test_non_finite_input_refused_without_state_change(name, bad):
    gains = dataclasses.replace(PI, d=1e-4, derivative_filter_time_constant=2e-3)
    pid, twin = Pid(gains), Pid(gains)
    for controller in (pid, twin):
        for k in range(5):
            controller.step(100.0, 10.0 * k, DT, measurement_rate=1.0)
    inputs = {'setpoint': 100.0, 'measurement': 50.0, 'dt': DT, 'measurement_rate': 1.0}
    inputs[name] = bad
    with pytest.raises(InputError, match=name):
        pid.step(inputs['setpoint'], inputs['measurement'], inputs['dt'],
                 measurement_rate=inputs['measurement_rate'])
    assert pid.state == twin.state
    assert (pid.step(100.0, 60.0, DT, measurement_rate=2.0)
            == twin.step(100.0, 60.0, DT, measurement_rate=2.0))


def test_integral_is_sum_of_i_e_dt():
    pid = Pid(PI)
    error = 3.0
    run(pid, 10, error, 0.0)
    assert pid.state.i_term == pytest.approx(10 * PI.i * error * DT, rel=1e-12)
    assert pid.state.p_term == pytest.approx(PI.p * error, rel=1e-12)


@pytest.mark.parametrize('factor', [0.25, 3.0], ids=['lower', 'higher'])
def test_changing_i_does_not_kick_the_output(factor):
    """With a constant error the output moves by exactly the new i * e * dt."""
    pid = Pid(PI)
    error = 5.0
    before = run(pid, 50, error, 0.0)[-1]
    pid.set_gains(dataclasses.replace(PI, i=PI.i * factor))
    after = pid.step(error, 0.0, DT)
    assert after - before == pytest.approx(factor * PI.i * error * DT, abs=VOLT_TOL)


def test_changing_p_with_integral_action_is_bumpless():
    pid = Pid(PI)
    error = 5.0
    before = run(pid, 50, error, 0.0)[-1]
    pid.set_gains(dataclasses.replace(PI, p=2.0 * PI.p, setpoint_weight=0.5))
    after = pid.step(error, 0.0, DT)
    assert after - before == pytest.approx(PI.i * error * DT, abs=VOLT_TOL)


def test_changing_p_without_integral_action_acts_at_once():
    gains = PidGains(p=0.01)
    pid = Pid(gains)
    error = 5.0
    run(pid, 5, error, 0.0)
    pid.set_gains(dataclasses.replace(gains, p=0.02))
    assert pid.step(error, 0.0, DT) == pytest.approx(0.02 * error, abs=VOLT_TOL)


def test_gains_swap_at_the_top_of_the_next_step():
    pid = Pid(PI)
    run(pid, 3, 10.0, 0.0)
    candidate = dataclasses.replace(PI, i=2.0 * PI.i)
    pid.set_gains(candidate)
    assert pid.gains == PI
    assert pid.pending_gains == candidate
    pid.step(10.0, 0.0, DT)
    assert pid.gains == candidate
    assert pid.pending_gains is None


def test_invalid_candidate_rejected_and_nothing_changes():
    pid = Pid(PI)
    pending = dataclasses.replace(PI, i=2.0 * PI.i)
    pid.set_gains(pending)
    with pytest.raises(GainsError) as caught:
        pid.set_gains(dataclasses.replace(PI, p=-1.0))
    assert caught.value.field == 'p'
    assert pid.gains == PI
    assert pid.pending_gains == pending


@pytest.mark.parametrize('field, value', [
    ('p', -0.1), ('i', -1.0), ('d', -1e-3), ('p', math.nan), ('i', math.inf),
    ('d', math.nan), ('p', '0.1'), ('i', True), ('setpoint_weight', 1.5),
    ('setpoint_weight', -0.1), ('derivative_setpoint_weight', 2.0),
    ('derivative_filter_time_constant', -1e-3), ('u_clamp_max', math.nan),
    ('u_clamp_min', math.nan), ('u_clamp_min', 2.5), ('u_clamp_min', 3.0),
    ('antiwindup_strategy', 'clamping'), ('tracking_time_constant', -0.01),
    ('tracking_time_constant', math.inf), ('feedforward_gain', math.nan),
], ids=lambda value: str(value))
def test_invalid_gains_name_the_field(field, value):
    gains = dataclasses.replace(PI, **{field: value})
    with pytest.raises(GainsError) as caught:
        gains.validate()
    assert caught.value.field == field
    assert str(caught.value).startswith(field)
    with pytest.raises(GainsError):
        Pid(gains)


def test_infinite_clamp_means_no_limit():
    gains = PidGains(p=1.0, u_clamp_min=-math.inf, u_clamp_max=math.inf)
    gains.validate()
    assert Pid(gains).step(1e6, 0.0, DT) == 1e6


@pytest.mark.parametrize('gains, expected', [
    (PidGains(p=0.02, i=2.0), 0.01),
    (PidGains(p=0.02, i=2.0, d=8e-4), math.sqrt(8e-4 / 2.0)),
    (PidGains(p=0.02, i=2.0, tracking_time_constant=0.05), 0.05),
    (PidGains(i=2.0), 0.0),
], ids=['Ti', 'sqrt-Ti-Td', 'explicit', 'pure-I'])
def test_tracking_time_constant_default(gains, expected):
    assert gains.effective_tracking_time_constant == pytest.approx(expected, rel=1e-12)


def test_enable_starts_from_the_applied_voltage():
    pid = Pid(PI, enabled=False)
    assert run(pid, 3, 100.0, 40.0)[-1] == 0.0
    assert not pid.state.enabled
    applied = 1.2
    pid.enable(output=applied)
    first = pid.step(100.0, 40.0, DT)
    assert first == pytest.approx(applied, abs=VOLT_TOL)
    assert pid.state.p_term == pytest.approx(PI.p * 60.0, rel=1e-12)
    assert pid.state.i_term == pytest.approx(applied - PI.p * 60.0, abs=VOLT_TOL)
    assert pid.step(100.0, 40.0, DT) - first == pytest.approx(PI.i * 60.0 * DT, abs=VOLT_TOL)


def test_enable_without_integral_action_starts_at_p():
    gains = PidGains(p=0.01)
    pid = Pid(gains, enabled=False)
    pid.enable(output=1.5)
    assert pid.step(100.0, 40.0, DT) == pytest.approx(0.01 * 60.0, abs=VOLT_TOL)


def test_disable_holds_the_given_voltage_and_the_integral():
    pid = Pid(PI)
    run(pid, 10, 50.0, 0.0)
    integral = pid.state.i_term
    pid.disable(output=0.3)
    assert np.all(run(pid, 5, 50.0, 0.0) == 0.3)
    assert pid.state.i_term == integral


def test_reset_clears_the_integral():
    pid = Pid(PI)
    run(pid, 10, 50.0, 0.0)
    pid.reset()
    assert pid.output == 0.0
    assert pid.step(50.0, 0.0, DT) == pytest.approx(PI.p * 50.0 + PI.i * 50.0 * DT,
                                                    abs=VOLT_TOL)


def test_position_law_uses_the_tachometer_speed():
    """Handout Figure 5: u = Kp (r - theta) - Kd w, no difference quotient of theta."""
    kp, kd = 0.418, 0.004
    pid = Pid(PidGains(p=kp, d=kd))
    for theta, w in [(0.0, 0.0), (0.1, 30.0), (0.5, 12.0), (0.9, -4.0)]:
        assert pid.step(1.0, theta, DT, measurement_rate=w) == pytest.approx(
            kp * (1.0 - theta) - kd * w, abs=VOLT_TOL)
    assert math.isfinite(pid.state.measurement_rate)


def test_derivative_on_measurement_has_no_setpoint_kick():
    pid = Pid(PidGains(d=1e-3))
    pid.step(0.0, 0.0, DT)
    assert pid.step(100.0, 0.0, DT) == 0.0
    assert math.isnan(pid.state.measurement_rate)
    assert pid.step(100.0, 1.0, DT) == pytest.approx(-1e-3 * 1.0 / DT, abs=VOLT_TOL)


def test_derivative_filter_is_first_order():
    tf = 4e-3
    pid = Pid(PidGains(d=1e-4, derivative_filter_time_constant=tf,
                       u_clamp_min=-math.inf, u_clamp_max=math.inf))
    pid.step(0.0, 0.0, DT)
    rates = [-pid.step(0.0, float(k), DT) / 1e-4 for k in range(1, 400)]
    alpha = DT / (tf + DT)
    assert rates[0] == pytest.approx(alpha / DT, rel=1e-12)
    assert rates[-1] == pytest.approx(1.0 / DT, rel=1e-9)


def test_state_record_for_the_state_topic():
    pid = Pid(PI)
    pid.step(10.0, 4.0, DT)
    record = pid.state.as_dict()
    assert record['error'] == 6.0
    assert record['output'] == pytest.approx(record['p_term'] + record['i_term'], abs=VOLT_TOL)
    assert set(record) >= {'p_term', 'i_term', 'd_term', 'feedforward_term', 'saturated',
                           'integrating', 'unsaturated_output', 'dt', 'enabled'}


def test_feedforward_adds_gain_times_setpoint():
    pid = Pid(PidGains(feedforward_gain=1.0 / MODEL.k))
    assert pid.step(100.0, 100.0, DT) == pytest.approx(100.0 / MODEL.k, abs=VOLT_TOL)


#: A velocity step from rest that saturates the 2.5 V clamp with b = 1: 300 rad/s needs
#: 1.78 V in steady state, the P kick alone asks for 5.3 V.
BIG_STEP = 300.0


def overshoot(strategy):
    """Overshoot [%] of the clamped 1 kHz loop on the first-order plant, and the response."""
    gains = dataclasses.replace(PI, antiwindup_strategy=strategy)
    response = simulate_discrete(gains=gains, plant=FirstOrderPlant(MODEL),
                                 setpoint=np.full(400, BIG_STEP), sample_time=DT)
    assert response.voltage[0] == gains.u_clamp_max
    assert response.output[-1] == pytest.approx(BIG_STEP, rel=1e-6)
    return 100.0 * (response.output.max() - BIG_STEP) / BIG_STEP


@pytest.mark.parametrize('strategy', ['back_calculation', 'conditional_integration'])
def test_antiwindup_cuts_overshoot_after_a_saturated_start(strategy):
    windup = overshoot('none')
    assert windup > 3.0, 'the saturated start should wind up a plain integral'
    assert overshoot(strategy) < windup / 5.0


def test_conditional_integration_holds_the_integral_while_saturated():
    pid = Pid(dataclasses.replace(PI, antiwindup_strategy='conditional_integration'))
    run(pid, 20, 1e3, 0.0)
    held = pid.state.i_term
    assert pid.state.saturated and not pid.state.integrating
    run(pid, 20, 1e3, 0.0)
    assert pid.state.i_term == held
    pid.step(0.0, 50.0, DT)
    assert not pid.state.saturated and pid.state.integrating
    assert pid.state.i_term < held


def test_back_calculation_pulls_the_integral_to_the_limit():
    gains = dataclasses.replace(PI, tracking_time_constant=DT)
    pid = Pid(gains)
    run(pid, 20, 100.0, 0.0)
    assert pid.state.saturated
    assert pid.state.p_term + pid.state.i_term == pytest.approx(gains.u_clamp_max,
                                                                abs=VOLT_TOL)


def test_no_antiwindup_keeps_integrating_while_saturated():
    pid = Pid(dataclasses.replace(PI, antiwindup_strategy='none'))
    run(pid, 20, 1e3, 0.0)
    assert pid.state.i_term == pytest.approx(20 * PI.i * 1e3 * DT, rel=1e-12)


@pytest.mark.parametrize('value', [np.float32(0.1), np.int64(2), 3],
                         ids=['float32', 'int64', 'int'])
def test_numeric_types_are_accepted(value):
    PidGains(p=value, i=value).validate()


def test_integration_over_a_late_sample_is_bounded():
    pid = Pid(PidGains(p=0.0, i=2.0), gap_limits=GapLimits(max_integration_dt=0.002))
    pid.step(1.0, 0.0, 0.001)
    pid.step(1.0, 0.0, 0.050)  # 50 ms late: integrates 2 ms of error
    assert pid.state.i_term == pytest.approx(2.0 * (0.001 + 0.002))
    assert not pid.state.gap


def test_a_gap_freezes_the_integral_restarts_the_derivative_and_is_counted():
    pid = Pid(PidGains(p=0.0, i=2.0, d=0.01),
              gap_limits=GapLimits(max_integration_dt=0.002, max_sample_gap=0.01))
    pid.step(1.0, 0.0, 0.001)
    integral = pid.state.i_term
    pid.step(1.0, 0.5, 0.020)
    assert pid.state.gap and pid.state.sample_gaps == 1
    assert pid.state.i_term == integral and not pid.state.integrating
    assert pid.state.d_term == 0.0  # no difference quotient across the gap
    pid.step(1.0, 0.5, 0.001)
    assert pid.state.i_term == pytest.approx(integral + 2.0 * 0.5 * 0.001)
    assert pid.state.sample_gaps == 1


@pytest.mark.parametrize('field', ['max_integration_dt', 'max_sample_gap'])
@pytest.mark.parametrize('value', [0.0, -1.0, math.nan])
def test_invalid_gap_limits_name_the_field(field, value):
    with pytest.raises(GainsError, match=field):
        Pid(PidGains(), gap_limits=GapLimits(**{field: value}))


def test_after_a_gap_the_output_restarts_from_the_applied_voltage():
    gaps = GapLimits(max_integration_dt=0.002, max_sample_gap=0.01)
    held, dropped = (Pid(PidGains(p=0.01, i=2.0, setpoint_weight=0.667), gap_limits=gaps)
                     for _ in range(2))
    for pid in (held, dropped):
        for _ in range(20):
            pid.step(100.0, 99.0, 0.001)
    # the driver held a command (here an older one, its answer was late): no jump from it,
    # although p (b r - y) alone would be -0.33 V
    assert held.step(100.0, 100.0, 0.2, applied=0.55) == pytest.approx(0.55)
    assert held.state.gap and not held.state.integrating
    # its watchdog drove 0 V over the gap: start from 0 V, then integrate up again
    assert dropped.step(100.0, 40.0, 0.2, applied=0.0) == pytest.approx(0.0)
    assert dropped.step(100.0, 40.0, 0.001, applied=0.0) > 0.0


def drive(pid, samples, *, setpoint, measurement, plant_gets):
    """Step ``pid`` with the voltage ``plant_gets(commanded)`` reported back as applied."""
    applied = 0.0
    for _ in range(samples):
        applied = plant_gets(pid.step(setpoint, measurement, DT, applied=applied))
    return applied


@pytest.mark.parametrize('strategy', ['back_calculation', 'conditional_integration'])
@pytest.mark.parametrize('plant_gets, limit', [
    (lambda u: 0.0, 0.0), (lambda u: min(max(u, -1.0), 1.0), 1.0)],
    ids=['disabled-driver', 'max_voltage-1V'])
def test_a_driver_that_limits_the_plant_does_not_wind_the_integral_up(
        strategy, plant_gets, limit):
    gains = dataclasses.replace(PI, antiwindup_strategy=strategy)
    pid, unaware = Pid(gains), Pid(gains)
    drive(pid, 1000, setpoint=100.0, measurement=0.0, plant_gets=plant_gets)
    run(unaware, 1000, 100.0, 0.0)
    step = PI.i * 100.0 * DT  # one sample's integral increment [V]
    # the output stays within two increments of what the plant gets (a late answer's
    # allowance); unaware of the driver, the controller sits at (or by) its 2.5 V clamp
    assert limit - VOLT_TOL <= pid.output <= limit + 2.0 * step + VOLT_TOL
    assert unaware.output > 2.4
    assert pid.state.i_term < unaware.state.i_term - 1.0


@pytest.mark.parametrize('late', [2, 5])
def test_late_answers_are_not_taken_for_a_limit(late):
    """On a loaded machine the plant may get an output of some intervals before.

    The integral advances as if the answers were on time: never conditioned on the stale
    voltage (which would freeze the output while the measurement moves on).
    """
    pid, unaware = Pid(PI), Pid(PI)
    outputs = [None] * late  # no applied voltage reported before the first answers
    for k in range(400):
        measurement = 100.0 * (1.0 - math.exp(-k / 60.0) * math.cos(k / 25.0))  # overshoots
        applied = outputs[-late]
        outputs.append(pid.step(100.0, measurement, DT, applied=applied))
        assert outputs[-1] == unaware.step(100.0, measurement, DT)


def test_when_the_driver_takes_commands_again_the_output_goes_on_from_the_applied_voltage():
    pid = Pid(PI)
    applied = drive(pid, 1000, setpoint=100.0, measurement=0.0, plant_gets=lambda u: 0.0)
    # re-enabled: the plant gets the commands again; the first ones continue from 0 V
    first = pid.step(100.0, 0.0, DT, applied=applied)
    assert abs(first - applied) <= 2.0 * PI.i * 100.0 * DT + VOLT_TOL


def test_the_applied_voltage_is_ignored_without_anti_windup_or_a_commanded_interval():
    none = dataclasses.replace(PI, antiwindup_strategy='none')
    pid, reference = Pid(none), Pid(none)
    drive(pid, 50, setpoint=1.0, measurement=0.0, plant_gets=lambda u: 0.0)
    run(reference, 50, 1.0, 0.0)
    assert pid.state.i_term == reference.state.i_term
    fresh = Pid(PI)  # its first sample: no interval it commanded, the plant got 0.8 V
    assert fresh.step(1.0, 0.0, DT, applied=0.8) == Pid(PI).step(1.0, 0.0, DT)
