"""Tests of the controller design (handout Q11-Q17) on the ideal first-order model."""

import math
from pathlib import Path

import control
import numpy as np
import pytest
import yaml

from pms_controllers.design import design_controllers, design_position, design_velocity_pi, \
    overshoot_damping
from pms_controllers.design_output import design_numbers, PARAMETER_NAMES, parameter_file, \
    parameter_text, write_design
from pms_controllers.errors import DesignError
from pms_controllers.pid import PidGains
from pms_controllers.simulation import closed_loop, FirstOrderPlant, measured_step_metrics, \
    simulate_discrete, simulate_linear, step_metrics
from pms_sim.first_order import FirstOrderModel, RPM_PER_RAD_PER_S

#: Ideal first-order model of the PMS (SPEC section 1): k [rad/s per V], tau [s].
MODEL = FirstOrderModel(k=168.29, tau=0.01017)
#: The package's default parameter files (installed to share/pms_controllers/config).
CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.fixture(scope='module')
def design():
    return design_controllers(model=MODEL)


def test_overshoot_damping_of_ten_percent():
    assert overshoot_damping(10.0) == pytest.approx(0.5912, abs=5e-5)
    assert overshoot_damping(0.0) == 1.0


def test_position_kp_for_ten_percent_overshoot(design):
    """Handout: Kp = 1 / (4 zeta^2 tau k) = 0.418 V/rad on the ideal model (+-1 %)."""
    position = design.position
    assert position.p_gains.p == pytest.approx(0.418, rel=0.01)
    assert position.p_metrics.overshoot == pytest.approx(10.0, abs=0.01)


@pytest.mark.parametrize('overshoot', [5.0, 10.0, 20.0], ids=['5%', '10%', '20%'])
def test_position_kp_matches_second_order_formula(overshoot):
    zeta = overshoot_damping(overshoot)
    result = design_position(model=MODEL, overshoot=overshoot, tachometer_overshoot=1.0)
    assert result.p_gains.p == pytest.approx(1.0 / (4.0 * zeta ** 2 * MODEL.tau * MODEL.k),
                                             rel=1e-6)
    # step_info reads the peak off a grid: the overshoot is exact to its resolution.
    assert result.p_metrics.overshoot == pytest.approx(overshoot, abs=0.01)


def test_tachometer_feedback_cuts_overshoot_at_no_longer_rise_time(design):
    position = design.position
    assert position.tachometer_gains.d > 0.0
    assert position.tachometer_metrics.overshoot < position.p_metrics.overshoot / 2.0
    assert position.tachometer_metrics.overshoot == pytest.approx(2.0, abs=0.01)
    assert (position.tachometer_metrics.rise_time
            <= position.p_metrics.rise_time + position.time_step)
    assert position.tachometer_metrics.settling_time < position.p_metrics.settling_time


def test_tachometer_design_matches_second_order_loop(design):
    """Closed loop k Kp / (tau s^2 + (1 + k Kd) s + k Kp): the damping must be the target."""
    gains = design.position.tachometer_gains
    wn = math.sqrt(MODEL.k * gains.p / MODEL.tau)
    zeta = (1.0 + MODEL.k * gains.d) / (2.0 * MODEL.tau * wn)
    assert zeta == pytest.approx(design.position.tachometer_damping, rel=1e-6)


def test_position_tachometer_loop_is_the_handout_law():
    """closed_loop(position, d) == feedback of Kp around G / (1 + Kd G) / s."""
    kp, kd = 0.7, 0.004
    plant = MODEL.transfer_function()
    expected = control.feedback(kp * control.feedback(plant, kd) * control.tf([1], [1, 0]))
    system = closed_loop(model=MODEL, gains=PidGains(p=kp, d=kd), loop='position')
    assert np.sort_complex(system.poles()) == pytest.approx(np.sort_complex(expected.poles()))
    assert control.dcgain(system[0, 0]) == pytest.approx(1.0)


def test_velocity_pi_meets_the_specification(design):
    pi = design.velocity_pi
    assert pi.meets_spec
    for metrics in pi.metrics.values():
        assert metrics.overshoot < 3.0
        assert metrics.settling_time < 0.5
        assert metrics.steady_state == pytest.approx(1.0)


def test_velocity_pi_places_a_double_pole():
    pi = design_velocity_pi(model=MODEL, speed_ratio=2.0)
    wn = 2.0 / MODEL.tau
    assert pi.gains.p == pytest.approx(3.0 / MODEL.k, rel=1e-12)
    assert pi.gains.i == pytest.approx(MODEL.tau * wn ** 2 / MODEL.k, rel=1e-12)
    # A double pole is ill-conditioned: round-off eps splits it by about wn sqrt(eps).
    assert pi.poles == pytest.approx(np.full(2, -wn), abs=wn * 1e-6)


@pytest.mark.parametrize('speed_ratio', [1.5, 2.0, 3.0], ids=['1.5', '2', '3'])
def test_setpoint_weighting_removes_the_pi_zero_overshoot(speed_ratio):
    pi = design_velocity_pi(model=MODEL, speed_ratio=speed_ratio)
    weight = pi.gains.setpoint_weight
    assert weight == pytest.approx(pi.zero / pi.natural_frequency)
    full, weighted = pi.metrics['b=1'], pi.metrics[f'b={weight:.3g}']
    # b = 1: wn^2 (s/z + 1) / (s + wn)^2 peaks at x = wn t = m / (m - 1), m = wn / z,
    # with overshoot (m - 1) exp(-x).
    m = pi.natural_frequency / pi.zero
    assert full.overshoot == pytest.approx(100.0 * (m - 1.0) * math.exp(-m / (m - 1.0)),
                                           abs=0.01)
    assert weighted.overshoot < 1e-3
    # First-order setpoint response: 2 % settling at ln(50) / wn, to the grid resolution.
    grid_step = 12.0 / pi.natural_frequency / 20000
    assert weighted.settling_time == pytest.approx(math.log(50.0) / pi.natural_frequency,
                                                   abs=2 * grid_step)


def test_plant_pole_cancellation_needs_no_weighting():
    pi = design_velocity_pi(model=MODEL, speed_ratio=1.0)
    assert pi.zero == pytest.approx(1.0 / MODEL.tau)
    assert pi.gains.setpoint_weight == 1.0
    assert pi.metrics['b=1'].overshoot < 1e-3


def test_velocity_pi_undershoot_answer(design):
    pi = design.velocity_pi
    assert pi.metrics['b=1'].undershoot == 0.0
    assert 'no undershoot' in pi.undershoot
    assert 'setpoint weighting' in pi.undershoot.lower()
    assert 'prefilter' in pi.undershoot


def test_velocity_pi_rejects_negative_proportional_gain():
    with pytest.raises(DesignError, match='speed_ratio'):
        design_velocity_pi(model=MODEL, speed_ratio=0.4)


@pytest.mark.parametrize('kp_rpm', [0.01, 100.0], ids=['0.01V/rpm', '100V/rpm'])
def test_velocity_p_steady_state_error_and_locus(design, kp_rpm):
    case = next(case for case in design.velocity_p.cases if case.kp_rpm == kp_rpm)
    assert case.kp == pytest.approx(kp_rpm * 60.0 / (2.0 * math.pi))
    assert case.steady_state_error == pytest.approx(1.0 / (1.0 + case.kp * MODEL.k))
    index = np.argmin(np.abs(design.velocity_p.gains - case.kp))
    assert design.velocity_p.poles[index] == pytest.approx(-(1.0 + case.kp * MODEL.k)
                                                           / MODEL.tau, rel=1e-9)


def test_velocity_p_small_gain_settles_to_the_linear_error(design):
    """Kp = 0.01 V/rpm: the clamp acts only at the start; the sampled loop is stable."""
    case = design.velocity_p.cases[0]
    assert abs(case.discrete_pole) < 1.0
    assert case.final_error == pytest.approx(case.steady_state_error, rel=1e-6)
    assert case.response.voltage[0] == 2.5
    assert 0.0 < case.saturated_fraction < 0.1


def test_velocity_p_large_gain_is_dominated_by_the_clamp(design):
    """Kp = 100 V/rpm at 1 kHz: the sampled loop is unstable, the clamp makes it a relay."""
    case = design.velocity_p.cases[1]
    assert abs(case.discrete_pole) > 1.0
    assert case.saturated_fraction > 0.9
    assert set(np.unique(case.response.voltage)) <= {-2.5, 2.5}
    assert np.all(np.abs(case.response.output) <= 2.5 * MODEL.k)


def test_sampled_loop_stability_limit(design):
    """Zero-order-hold pole a = exp(-dt/tau), gain b = k (1 - a): stable for Kp < (1+a)/b."""
    dt = design.velocity_p.sample_time
    a = math.exp(-dt / MODEL.tau)
    assert design.velocity_p.stability_limit == pytest.approx((1.0 + a) / (MODEL.k * (1.0 - a)),
                                                              rel=1e-6)


def test_simulate_linear_sinusoid_matches_frequency_response(design):
    """Simulation for rig comparison: steady-state sine amplitude is |T(j w)|."""
    gains = design.velocity_pi.gains
    frequency = 100.0
    t = np.arange(0.0, 0.5, 1e-4)
    response = simulate_linear(model=MODEL, gains=gains, loop='velocity', t=t,
                               setpoint=np.sin(frequency * t))
    system = closed_loop(model=MODEL, gains=gains)[0, 0]
    expected = abs(control.evalfr(system, 1j * frequency))
    steady = response.output[t > 0.25]
    assert 0.5 * (steady.max() - steady.min()) == pytest.approx(expected, rel=1e-3)


def test_discrete_simulation_converges_to_the_linear_one(design):
    """A small step at 100 kHz: the sampled loop is within O(wn dt) of the continuous one."""
    gains = design.velocity_pi.gains
    dt = 1e-5
    samples = 6000
    step = 50.0
    discrete = simulate_discrete(gains=gains, plant=FirstOrderPlant(MODEL),
                                 setpoint=np.full(samples, step), sample_time=dt)
    linear = simulate_linear(model=MODEL, gains=gains, loop='velocity', t=discrete.t,
                             setpoint=discrete.setpoint)
    tolerance = 2.0 * design.velocity_pi.natural_frequency * dt * step
    assert np.max(np.abs(discrete.output - linear.output)) < tolerance


def test_position_discrete_loop_uses_the_tachometer(design):
    gains = design.position.tachometer_gains
    response = simulate_discrete(gains=gains, plant=FirstOrderPlant(MODEL),
                                 setpoint=np.full(3000, 0.5), sample_time=1e-4,
                                 loop='position')
    overshoot = 100.0 * (response.output.max() - 0.5) / 0.5
    assert overshoot == pytest.approx(design.position.tachometer_metrics.overshoot, abs=0.5)
    assert response.output[-1] == pytest.approx(0.5, rel=1e-3)


def test_velocity_derivative_needs_a_filter():
    with pytest.raises(DesignError, match='derivative_filter_time_constant'):
        closed_loop(model=MODEL, gains=PidGains(p=0.01, d=1e-4))
    system = closed_loop(model=MODEL, gains=PidGains(p=0.01, d=1e-5,
                                                     derivative_filter_time_constant=1e-3))
    assert step_metrics(system=system).steady_state == pytest.approx(
        0.01 * MODEL.k / (1.0 + 0.01 * MODEL.k))


def test_parameter_file_has_floats(design):
    values = parameter_file(gains=design.velocity_pi.gains)['/**']['ros__parameters']
    assert tuple(values) == PARAMETER_NAMES
    for name, value in values.items():
        assert type(value) is (str if name == 'antiwindup_strategy' else float), name


@pytest.mark.parametrize('value', [1e-5, 2.0, 1e20, math.inf],
                         ids=['tiny', 'integral', 'huge', 'inf'])
def test_parameter_text_keeps_doubles_doubles(value):
    gains = PidGains(p=0.01, d=value if math.isfinite(value) else 0.0,
                     u_clamp_max=value if not math.isfinite(value) else 2.5)
    text = parameter_text(gains=gains, loop='position', comment='test ' * 40)
    assert all(len(line) <= 99 for line in text.splitlines() if line.startswith('#'))
    values = yaml.safe_load(text)['/**']['ros__parameters']
    for name in PARAMETER_NAMES:
        assert type(values[name]) is (str if name == 'antiwindup_strategy' else float), name
    assert values['d'] == gains.d and values['u_clamp_max'] == gains.u_clamp_max


@pytest.mark.parametrize('node, attribute', [
    ('velocity_controller', 'velocity_pi.gains'),
    ('position_controller', 'position.tachometer_gains'),
], ids=['velocity', 'position'])
def test_default_config_matches_the_ideal_model_design(design, node, attribute):
    """config/*.yaml come from `design` on the ideal model; regenerate them if this fails."""
    values = yaml.safe_load((CONFIG / f'{node}.yaml').read_text())['/**']['ros__parameters']
    gains = design
    for part in attribute.split('.'):
        gains = getattr(gains, part)
    expected = parameter_file(gains=gains)['/**']['ros__parameters']
    assert values.keys() == expected.keys()
    for name, value in expected.items():
        assert values[name] == (value if isinstance(value, str)
                                else pytest.approx(value, rel=1e-9)), name


def test_design_dict_is_plain_yaml(design):
    data = yaml.safe_load(yaml.safe_dump(design_numbers(design)))
    assert data['position_p']['p'] == pytest.approx(0.418, rel=0.01)
    assert data['velocity_pi']['meets_spec'] is True
    assert data['velocity_p']['setpoint_rpm'] == pytest.approx(1000.0)
    assert data['model']['k_rpm_per_volt'] == pytest.approx(168.29 * RPM_PER_RAD_PER_S)


def test_write_design_outputs(design, tmp_path):
    written = write_design(design, output=tmp_path)
    names = {path.relative_to(tmp_path).as_posix() for path in written}
    assert {'velocity_controller.yaml', 'position_controller.yaml', 'design.yaml',
            'step_metrics.txt', 'figures/velocity_p_root_locus.png',
            'figures/velocity_p_saturation.png', 'figures/velocity_pi_step.png',
            'figures/position_root_locus.png', 'figures/position_step.png'} <= names
    for path in written:
        if path.suffix == '.png':
            assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.mark.parametrize('model', [FirstOrderModel(k=-168.29, tau=0.01017)], ids=['k<0'])
def test_design_refuses_negative_plant_gain(model):
    with pytest.raises(DesignError, match='k > 0'):
        design_controllers(model=model)


def test_measured_step_metrics_see_through_tachometer_noise():
    tau, dt = 0.01, 1e-3
    t = np.arange(0.0, 0.4, dt)
    clean = 100.0 * (1.0 - np.exp(-t / tau))
    noisy = clean + np.random.default_rng(1).normal(0.0, 1.0, t.size)  # band = 2 sigma
    exact = measured_step_metrics(t, clean)
    smoothed = measured_step_metrics(t, noisy, window=0.005)
    # first order: no overshoot, 2 % settling at tau ln 50, 10-90 % rise at tau ln 9
    assert exact['Overshoot'] == pytest.approx(0.0, abs=1e-9)
    assert exact['SettlingTime'] == pytest.approx(tau * np.log(50), abs=dt)
    assert smoothed['SettlingTime'] == pytest.approx(tau * np.log(50), abs=5 * dt)
    assert smoothed['RiseTime'] == pytest.approx(tau * np.log(9), abs=3 * dt)
    assert measured_step_metrics(t, noisy)['SettlingTime'] > smoothed['SettlingTime']


# ---- the loop's dead time ------------------------------------------------------------------
#: Table-1 lag beyond the dominant pole (1.16 ms) and a realtime loop at 500 Hz (hold T/2
#: plus a period of computation): the dead time a rig's loop has that MODEL leaves out.
LAGGED = FirstOrderModel(k=MODEL.k, tau=MODEL.tau, delay=1.16e-3)
REALTIME_LOOP = 3e-3


def delayed_overshoot(gains, loop, dead_time):
    t = np.linspace(0.0, 0.3, 6001)
    response = simulate_linear(model=MODEL, gains=gains, loop=loop, t=t,
                               setpoint=np.ones_like(t), dead_time=dead_time)
    return 100.0 * (response.output.max() - 1.0)


def test_dead_time_slows_the_pi_to_the_wanted_phase_margin():
    dead_time = LAGGED.delay + REALTIME_LOOP
    fast = design_velocity_pi(model=MODEL, speed_ratio=2.0)
    pi = design_velocity_pi(model=LAGGED, speed_ratio=2.0, loop_delay=REALTIME_LOOP)
    assert pi.requested_speed_ratio == 2.0 and 0.5 < pi.speed_ratio < 1.5
    assert pi.dead_time == pytest.approx(dead_time)
    assert pi.margins['phase_margin_after_delay'] == pytest.approx(65.0, abs=1e-3)
    assert pi.meets_spec
    # with that dead time the delay-free design overshoots; the slower one does not
    assert delayed_overshoot(fast.gains, 'velocity', dead_time) > 10.0
    assert delayed_overshoot(pi.gains, 'velocity', dead_time) < 3.0


def test_a_short_dead_time_keeps_the_requested_speed():
    pi = design_velocity_pi(model=MODEL, speed_ratio=2.0, loop_delay=0.5e-3)
    assert pi.speed_ratio == 2.0 and pi.margins['phase_margin_after_delay'] > 65.0


def test_position_design_adds_the_dead_time_to_tau():
    dead_time = LAGGED.delay + REALTIME_LOOP
    free = design_position(model=MODEL)
    aware = design_position(model=LAGGED, loop_delay=REALTIME_LOOP)
    assert aware.dead_time == pytest.approx(dead_time)
    assert aware.model.tau == pytest.approx(MODEL.tau + dead_time)
    zeta = overshoot_damping(10.0)
    assert aware.p_gains.p == pytest.approx(1.0 / (4 * zeta ** 2 * aware.model.tau * MODEL.k),
                                            rel=1e-6)
    # on the loop with the dead time the aware gain comes closer to the 10 % asked for
    errors = [abs(delayed_overshoot(d.p_gains, 'position', dead_time) - 10.0)
              for d in (free, aware)]
    assert errors[1] < errors[0] / 2


@pytest.mark.parametrize('bad', [-1e-3, math.nan, math.inf])
def test_bad_loop_delay_is_refused(bad):
    for design_function in (design_velocity_pi, design_position):
        with pytest.raises(DesignError, match='loop_delay'):
            design_function(model=MODEL, loop_delay=bad)
    with pytest.raises(DesignError, match='dead_time'):
        closed_loop(model=MODEL, gains=PidGains(p=0.01), dead_time=bad)
