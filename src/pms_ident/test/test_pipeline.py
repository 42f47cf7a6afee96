"""Core tests of the identification pipeline on simulated experiments (no ROS).

The experiment is the program run sample by sample (as the experiment node does) on
:func:`pms_sim.simulator.simulate`, at 1 kHz. Tolerances: the Table-1 DC gain is
168.29 rad/s per V; a first-order fit of the second-order plant puts tau between its
dominant time constant 10.17 ms and the sum of both, 11.33 ms (test_ident_plant.py), hence
10.0 to 11.7 ms; the step method's k within 0.5 %, the Bode fit's within 2 %.
"""

import math

import numpy as np
import pytest

from pms_ident.excitation import Program, ProgramRunner
from pms_ident.identification import IdentificationError
from pms_ident.pipeline import METHODS, Recording, SampleBuffer, identify, write_outputs
from pms_sim.first_order import load_model
from pms_sim.parameters import preset
from pms_sim.simulator import simulate

K_TABLE_1 = 168.29               # rad/s per V
TAU_RANGE = (10.0e-3, 11.7e-3)   # s
PERIOD_NS = 1_000_000            # 1 kHz
SHORT = {'sine.start_frequency': 20.0}  # the lab program from 20 rad/s: 10 s shorter


def record(parameters, *, plant='ideal', seed=3, start_ns=0):
    """Run a program on the simulator; return the recording with its marks."""
    runner = ProgramRunner(Program.from_parameters(parameters))
    commands, marks = [], []
    while not runner.done:
        step = runner.advance((start_ns + len(commands) * PERIOD_NS) * 1e-9)
        commands.append(step.command)
        marks += step.marks
    data = simulate(preset(plant), commands, sample_time=PERIOD_NS * 1e-9, seed=seed)
    stamp_ns = start_ns + PERIOD_NS * np.arange(data['time'].size, dtype=np.int64)
    return Recording(stamp_ns=stamp_ns, u=data['voltage'], y=data['velocity'],
                     marks=tuple(marks), name=f'{plant} simulation')


@pytest.fixture(scope='module')
def ideal():
    return record(SHORT)


@pytest.fixture(scope='module')
def ideal_result(ideal):
    return identify([ideal])


def test_ideal_plant_gives_the_table_1_gain_and_time_constant(ideal_result):
    models = ideal_result.models
    assert set(models) == set(METHODS)
    assert models['step'].k == pytest.approx(K_TABLE_1, rel=5e-3)
    assert models['step_nonlinear'].k == pytest.approx(K_TABLE_1, rel=5e-3)
    assert models['frequency'].k == pytest.approx(K_TABLE_1, rel=0.02)
    for model in models.values():
        assert TAU_RANGE[0] < model.tau < TAU_RANGE[1]
    definitions = {model.tau_definition for model in models.values()}
    assert len(definitions) == len(METHODS) and all(definitions)
    assert models['output_error'].k == pytest.approx(K_TABLE_1, rel=5e-3)


def test_the_2v5_step_is_held_out_and_predicted(ideal_result):
    held_out = ideal_result.held_out
    assert held_out.kind == 'step' and held_out.amplitude == 2.5
    assert held_out.index not in [step.segment.index for step in ideal_result.steps.steps]
    for method in ideal_result.methods:
        assert method.validation.fit_percent > 90.0
        assert method.model.fit['validation']['fit_percent'] == method.validation.fit_percent
        # the window runs from the rest before the step to the step's end
        assert method.validation.t[0] < held_out.start and method.validation.t[-1] == \
            pytest.approx(held_out.end)


def test_summary_is_one_line_with_both_units_and_the_fits(ideal_result):
    summary = ideal_result.summary()
    assert '\n' not in summary
    for words in ('rad/s/V', 'rpm/V', 'ms', 'NRMSE fit', 'validated on step +2.5 V'):
        assert words in summary
    for method, message, values in ideal_result.summary_rows():
        assert values['k'] == ideal_result.models[method].k
        assert values['k_rpm_per_volt'] == pytest.approx(values['k'] * 60 / (2 * math.pi))
        assert 'rpm/V' in message


def test_detection_from_the_input_gives_the_same_models(ideal, ideal_result):
    unmarked = identify([Recording(stamp_ns=ideal.stamp_ns, u=ideal.u, y=ideal.y)])
    assert [s.kind for s in unmarked.segments] == [s.kind for s in ideal_result.segments]
    for method in METHODS:
        assert unmarked.models[method].k == pytest.approx(ideal_result.models[method].k,
                                                          rel=1e-3)
        assert unmarked.models[method].tau == pytest.approx(ideal_result.models[method].tau,
                                                            rel=1e-2)


def test_the_same_arrays_give_bit_identical_models(ideal, ideal_result):
    copy = Recording(stamp_ns=ideal.stamp_ns.copy(), u=ideal.u.copy(), y=ideal.y.copy(),
                     marks=ideal.marks[::-1])
    again = identify([copy])
    for method in METHODS:
        assert again.models[method].k == ideal_result.models[method].k
        assert again.models[method].tau == ideal_result.models[method].tau


def test_virtual_pms_models_predict_the_held_out_step():
    result = identify([record(SHORT, plant='virtual_pms')])
    for method in result.methods:
        assert method.validation.fit_percent > 90.0, method.method


def test_outputs_are_model_files_summary_and_figures(ideal_result, tmp_path):
    written = write_outputs(ideal_result, tmp_path)
    for method in METHODS:
        model = load_model(tmp_path / f'model_{method}.yaml')
        assert model.k == ideal_result.models[method].k and model.method == method
        assert model.fit['validation']['fit_percent'] > 90.0
    assert (tmp_path / 'summary.txt').read_text() == ideal_result.summary() + '\n'
    names = {path.name for path in written}
    steps = len(ideal_result.steps.steps)
    assert len([n for n in names if n.startswith('step_segment')]) == 2 * steps
    assert {'bode.png', 'validation_step.png', 'validation_frequency.png'} <= names
    assert all(path.read_bytes()[:4] == b'\x89PNG' for path in written
               if path.suffix == '.png')


def test_a_method_that_cannot_run_is_reported_and_its_old_model_removed(tmp_path):
    steps_only = identify([record({'sequence': ['step']})])
    frequency = next(m for m in steps_only.methods if m.method == 'frequency')
    assert frequency.model is None and 'sine' in frequency.error
    assert 'frequency (Bode fit + delay): not identified' in steps_only.summary()
    (tmp_path / 'model_frequency.yaml').write_text('stale')
    write_outputs(steps_only, tmp_path, figures=False)
    assert not (tmp_path / 'model_frequency.yaml').exists()
    assert (tmp_path / 'model_step.yaml').exists() and not (tmp_path / 'figures').exists()


def test_validation_amplitude_zero_holds_nothing_out(ideal):
    result = identify([ideal], validation_amplitude=0.0)
    assert result.held_out is None and 'not validated' in result.summary()
    assert len(result.steps.steps) == 6 and all(m.validation is None for m in result.methods)


def test_only_held_out_steps_says_how_to_use_them():
    recording = record({'sequence': ['step'], 'step.amplitudes': [2.5],
                        'step.both_signs': False})
    result = identify([recording])
    step = next(m for m in result.methods if m.method == 'step')
    assert step.model is None and 'validation amplitude to 0' in step.error
    # the whole-record fit leaves the held-out step out and is validated on it
    whole = next(m for m in result.methods if m.method == 'output_error')
    assert whole.validation.fit_percent > 90.0 and result.recommended == 'output_error'


def test_two_recordings_are_joined_on_one_time_line():
    steps = record({'sequence': ['step']})
    sweep = record({'sequence': ['sine'], **SHORT}, start_ns=0)
    result = identify([steps, sweep])
    assert set(result.models) == set(METHODS)
    assert np.all(np.diff(result.t) > 0.0)
    assert [s.index for s in result.segments] == list(range(len(result.segments)))
    assert result.models['frequency'].k == pytest.approx(K_TABLE_1, rel=0.02)
    assert result.experiment == 'ideal simulation, ideal simulation'


@pytest.mark.parametrize('u, words', [
    (np.zeros(2000), 'constant input'),
    (np.random.default_rng(0).normal(0.0, 0.1, 2000), 'no excitation'),
], ids=['constant', 'noise'])
def test_a_recording_without_excitation_is_refused(u, words):
    recording = Recording(stamp_ns=PERIOD_NS * np.arange(u.size, dtype=np.int64), u=u,
                          y=np.zeros(u.size))
    with pytest.raises(IdentificationError, match=words):
        identify([recording])


def test_sample_buffer_grows_and_copies():
    buffer = SampleBuffer(capacity=3)
    assert len(buffer) == 0 and buffer.last_stamp_ns is None
    for k in range(10):
        buffer.append(k * PERIOD_NS, 0.1 * k, -float(k))
    recording = buffer.recording(name='x')
    assert recording.stamp_ns.dtype == np.int64 and recording.stamp_ns[-1] == 9 * PERIOD_NS
    assert np.array_equal(recording.y, -np.arange(10.0)) and recording.name == 'x'
    buffer.clear()
    buffer.append(5, 1.0, 2.0)
    assert len(buffer) == 1 and buffer.last_stamp_ns == 5 and recording.y.size == 10
