"""The simulator: exactness of the ideal plant and each non-ideal effect acting."""

import dataclasses
import math

import control
import numpy as np
import pytest

from pms_sim import model
from pms_sim.errors import ParameterError
from pms_sim.parameters import Effects, SimulatorParameters, load_parameters, preset
from pms_sim.simulator import MotorSimulator, simulate

IDEAL = preset('ideal')
K = model.first_order_approximation().model.k  # 168.28 rad/s per V


def run(params, voltages, *, sample_time=1e-3, seed=0):
    sim = MotorSimulator(params, sample_time=sample_time, seed=seed)
    return [sim.last_sample] + [sim.step(u) for u in voltages]


def velocities(samples):
    return np.array([s.velocity for s in samples])


@pytest.mark.parametrize('sample_time', [1e-3, 1e-2], ids=['1kHz', '100Hz'])
def test_ideal_step_equals_python_control(sample_time):
    n = round(0.3 / sample_time)
    samples = run(IDEAL, [1.0] * n, sample_time=sample_time)
    t = np.arange(n + 1) * sample_time
    reference = control.step_response(model.state_space(), T=t).outputs
    assert np.max(np.abs(velocities(samples) - reference)) <= 1e-9 * K
    angle = control.step_response(model.state_space() / control.tf('s'), T=t).outputs
    assert np.allclose([s.position for s in samples], angle, rtol=1e-9, atol=1e-12)


def test_vectorised_simulate_equals_stepping():
    params = preset('virtual_pms').replace(coulomb_friction=0.0, stiction=0.0)
    u = np.sin(np.arange(2000) * 0.01) * 2.0
    stepped = run(params, u, seed=4)
    vectorised = simulate(params, u, sample_time=1e-3, seed=4)
    assert np.allclose(vectorised['velocity'], velocities(stepped), rtol=0, atol=1e-9 * K)
    assert np.allclose(vectorised['voltage'], [s.voltage for s in stepped])


def test_vectorised_simulate_with_friction_falls_back_to_stepping():
    params = preset('virtual_pms')
    u = np.full(300, 1.0)
    assert np.array_equal(simulate(params, u, sample_time=1e-3, seed=2)['velocity'],
                          velocities(run(params, u, seed=2)))


def test_dac_saturation_clips_applied_voltage():
    params = IDEAL.replace(dac_limit=2.5)
    samples = run(params, [5.0] * 300)
    assert samples[-1].voltage == 2.5
    assert samples[-1].velocity == pytest.approx(2.5 * K, rel=1e-6)


def test_amplifier_saturation_limits_speed():
    params = IDEAL.replace(amplifier_limit=12.0)
    samples = run(params, [2.5] * 300)
    assert samples[-1].velocity == pytest.approx(12.0 / 9.6 * K, rel=1e-6)


def test_dead_zone_stalls_a_small_input():
    params = IDEAL.replace(dead_zone=0.05)
    assert velocities(run(params, [0.04] * 200))[-1] == 0.0
    assert velocities(run(params, [1.05] * 300))[-1] == pytest.approx(K, rel=1e-6)


def test_stiction_holds_until_breakaway_and_coulomb_slows():
    params = IDEAL.replace(coulomb_friction=2e-3, stiction=4e-3)
    # 0.01 V -> 0.096 V armature -> 40 mA -> 2.1 mN m < stiction: stays put
    assert np.all(velocities(run(params, [0.01] * 300)) == 0.0)
    moving = velocities(run(params, [1.0] * 300))[-1]
    kt, kb, r, d = 0.052, 0.057, 2.4, 1e-6
    expected = (kt * 9.6 / r - 2e-3) / (d + kt * kb / r)
    assert moving == pytest.approx(expected, rel=1e-6)


def test_friction_stops_the_shaft_without_reversing_it():
    params = IDEAL.replace(coulomb_friction=2e-3, stiction=2e-3)
    samples = run(params, [1.0] * 100 + [0.0] * 400)
    assert velocities(samples)[-1] == 0.0
    assert np.all(velocities(samples) >= 0.0)


def test_load_torque_and_brake_reduce_speed():
    base = velocities(run(IDEAL, [1.0] * 400))[-1]
    loaded = velocities(run(IDEAL.replace(load_torque=5e-3), [1.0] * 400))[-1]
    braked = velocities(run(IDEAL.replace(brake_damping=2e-4), [1.0] * 400))[-1]
    assert loaded < base - 1.0 and braked < base - 1.0


def test_extra_inertia_slows_the_response():
    t_ideal = np.argmax(velocities(run(IDEAL, [1.0] * 400)) > 0.632 * K)
    t_disc = np.argmax(velocities(run(IDEAL.replace(extra_inertia=140e-7), [1.0] * 400))
                       > 0.632 * K)
    assert t_disc > 1.8 * t_ideal


def test_tachometer_gain_error_and_ripple():
    gain = velocities(run(IDEAL.replace(tach_gain_error=0.02), [1.0] * 300))[-1]
    assert gain == pytest.approx(1.02 * K, rel=1e-6)
    rippled = velocities(run(IDEAL.replace(tach_ripple=0.01), [1.0] * 1000))[500:]
    assert np.max(rippled) == pytest.approx(1.01 * K, rel=2e-3)
    assert np.min(rippled) == pytest.approx(0.99 * K, rel=2e-3)


def test_tachometer_noise_has_configured_standard_deviation():
    noisy = velocities(run(IDEAL.replace(tach_noise=0.5), [0.0] * 20000, seed=7))
    # 20001 samples: the sample standard deviation is within 3 % of sigma at 4 sigma
    assert np.std(noisy) == pytest.approx(0.5, rel=0.03)


def test_encoder_quantises_to_counts():
    samples = run(IDEAL.replace(encoder_cpr=2048), [0.3] * 500)
    counts = np.array([s.position for s in samples]) / (2 * math.pi / 2048)
    assert np.allclose(counts, np.round(counts), atol=1e-9)
    assert len(np.unique(counts)) > 100


def test_computation_delay_shifts_the_input():
    delayed = run(IDEAL.replace(computation_delay=5e-4), [1.0] * 50)
    undelayed = run(IDEAL, [1.0] * 50)
    assert velocities(delayed)[1] < velocities(undelayed)[1]
    half = run(IDEAL, [1.0] * 100, sample_time=5e-4)
    assert velocities(delayed)[40] == pytest.approx(half[79].velocity, rel=1e-9)


def test_same_seed_is_bit_identical_and_other_seed_differs():
    params = preset('virtual_pms')
    u = [1.0] * 500
    assert run(params, u, seed=3) == run(params, u, seed=3)
    assert (velocities(run(params, u, seed=3)).tolist()
            != velocities(run(params, u, seed=4)).tolist())


def test_reset_restarts_the_noise_sequence():
    sim = MotorSimulator(preset('virtual_pms'), sample_time=1e-3, seed=5)
    first = [sim.step(1.0) for _ in range(50)]
    sim.reset()
    assert [sim.step(1.0) for _ in range(50)] == first


def test_virtual_pms_is_plausible():
    steady = velocities(run(preset('virtual_pms'), [1.0] * 400, seed=1))[-100:].mean()
    assert 0.95 * K < steady < 1.05 * K


@pytest.mark.parametrize('change, name', [
    ({'inertia': -1e-5}, 'inertia'),
    ({'resistance': float('nan')}, 'resistance'),
    ({'tach_noise': -0.1}, 'tach_noise'),
    ({'stiction': 1e-3, 'coulomb_friction': 2e-3}, 'stiction'),
    ({'dac_limit': 0.0}, 'dac_limit'),
    ({'encoder_cpr': 10.5}, 'encoder_cpr'),
    ({'warp_drive': 1.0}, 'warp_drive'),
], ids=['negative-inertia', 'nan-resistance', 'negative-noise', 'stiction-below-coulomb',
        'zero-dac-limit', 'fractional-cpr', 'unknown'])
def test_bad_parameters_name_the_parameter(change, name):
    with pytest.raises(ParameterError, match=name):
        IDEAL.replace(**change)


def test_unknown_preset_and_bad_delay():
    with pytest.raises(ParameterError, match='unknown preset'):
        preset('turbo')
    with pytest.raises(ParameterError, match='computation_delay'):
        MotorSimulator(IDEAL.replace(computation_delay=2e-3), sample_time=1e-3)


def test_reconfigure_keeps_state_and_rejects_atomically():
    sim = MotorSimulator(IDEAL, sample_time=1e-3)
    for _ in range(100):
        sim.step(1.0)
    state = sim.true_state
    with pytest.raises(ParameterError):
        sim.reconfigure(IDEAL.replace(computation_delay=2e-3))
    assert sim.params == IDEAL and sim.sample_time == 1e-3 and sim.true_state == state
    sim.reconfigure(sample_time=2e-3)
    assert sim.true_state == state


def test_parameter_file_preset_and_overrides(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text('preset: virtual_pms\nload_torque: 0.004\n')
    params = load_parameters(path)
    assert params.effects.load_torque == 0.004
    assert params.effects.tach_noise == preset('virtual_pms').effects.tach_noise
    assert isinstance(params, SimulatorParameters)
    assert dataclasses.asdict(preset('ideal').effects) == dataclasses.asdict(Effects())
