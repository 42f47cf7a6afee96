"""Core tests of the experiment program: parsing, expansion, command laws and the runner."""

import math
from pathlib import Path

import numpy as np
import pytest

from pms_ident.excitation import (
    MAX_VOLTAGE, PARAMETER_DESCRIPTIONS, Program, ProgramError, ProgramRunner, load_program)

LAB_FILE = Path(__file__).resolve().parents[1] / 'config' / 'lab_experiments.yaml'
DT = 1e-3  # s, the lab's sample period


def run(program, *, dt=DT, limit=10 ** 6):
    """Feed the runner sample instants k dt; return times, commands and marks."""
    runner = ProgramRunner(program)
    times, commands, marks = [], [], []
    for k in range(limit):
        step = runner.advance(k * dt)
        times.append(k * dt)
        commands.append(step.command)
        marks += step.marks
        if step.done:
            return np.array(times), np.array(commands), marks
    raise AssertionError('the program did not finish')


def test_defaults_are_the_lab_program_and_the_config_file_says_the_same():
    program = Program()
    assert load_program(LAB_FILE) == program
    assert set(program.to_parameters()) == set(PARAMETER_DESCRIPTIONS)
    kinds = [part.kind for part in program.parts()]
    steps = [part.amplitude for part in program.parts() if part.kind == 'step']
    assert steps == [0.5, -0.5, 1.0, -1.0, 2.5, -2.5]
    assert kinds.count('sine') == 13
    # the whole Q5 + Q8 program stays under a minute of experiment time
    assert 25.0 < program.duration < 60.0


def test_sine_frequencies_are_five_per_decade_from_2_rad_s_up_to_the_stop():
    frequencies = np.array(Program().sine.frequencies())
    assert frequencies[0] == 2.0 and frequencies[-1] <= 600.0 < frequencies[-1] * 10 ** 0.2
    assert np.allclose(np.diff(np.log10(frequencies)), 0.2)


def test_sines_hold_whole_settle_and_measured_cycles_of_at_least_the_minimum_times():
    block = Program().sine
    for part in Program().parts():
        if part.kind != 'sine':
            continue
        period = 2 * math.pi / part.frequency
        assert part.duration == pytest.approx((part.settle_cycles + part.measured_cycles)
                                              * period)
        assert part.settle_cycles >= block.settle_cycles
        assert part.measured_cycles * period >= block.min_measured_time - 1e-12
        assert part.settle_cycles * period >= block.min_settle_time - 1e-12


def test_command_at_follows_the_planned_segments():
    program = Program()
    segments = program.segments()
    for segment in segments:
        middle = 0.5 * (segment.start + segment.end)
        expected = segment.command(middle)
        assert program.command_at(middle) == pytest.approx(expected)
    assert program.command_at(-1.0) == 0.0 and program.command_at(program.duration + 1) == 0.0
    assert segments[-1].end == pytest.approx(program.duration)


def test_chirp_sweeps_its_instantaneous_frequency_exponentially():
    program = Program.from_parameters({'sequence': ['chirp'], 'initial_rest': 0.0,
                                       'chirp.start_frequency': 10.0,
                                       'chirp.stop_frequency': 1000.0, 'chirp.duration': 2.0})
    part, segment = program.parts()[0], program.segments()[0]
    assert part.kind == 'chirp' and segment.frequency == 10.0
    t = np.arange(0.0, 2.0, 1e-5)
    u = np.array([part.command(time, segment=segment) for time in t])
    assert np.max(np.abs(u)) <= part.amplitude + 1e-12
    # zero crossings every pi / w(t): w = 100 rad/s halfway through
    crossings = t[1:][np.diff(np.signbit(u)) != 0]
    near = crossings[np.abs(crossings - 1.0) < 0.05]
    assert np.mean(np.diff(near)) == pytest.approx(math.pi / 100.0, rel=0.02)


@pytest.mark.parametrize('order', [3, 5, 7, 10, 12])
def test_prbs_is_a_maximum_length_sequence(order):
    program = Program.from_parameters({'sequence': ['prbs'], 'initial_rest': 0.0,
                                       'prbs.order': order, 'prbs.periods': 1,
                                       'prbs.bit_time': 1.0, 'prbs.offset': 0.5,
                                       'prbs.amplitude': 1.0})
    part, segment = program.parts()[0], program.segments()[0]
    bits = [part.command(k + 0.5, segment=segment) for k in range(2 ** order - 1)]
    assert set(bits) == {1.5, -0.5}
    # a maximum-length sequence has 2^(n-1) ones and every non-zero n-bit window once
    ones = [int(b > 0.5) for b in bits]
    assert sum(ones) == 2 ** (order - 1)
    windows = {tuple((ones * 2)[k:k + order]) for k in range(len(ones))}
    assert len(windows) == 2 ** order - 1


@pytest.mark.parametrize('values, words', [
    ({'step.amplitudes': [0.5, 3.0]}, 'step.amplitudes'),
    ({'step.amplitudes': [0.0]}, 'non-zero'),
    ({'step.amplitudes': []}, 'at least one'),
    ({'step.hold': 0.0}, 'step.hold'),
    ({'sine.stop_frequency': 1.0}, 'stop_frequency'),
    ({'sine.amplitude': 2.0, 'sine.offset': 1.0}, 'target range'),
    ({'sine.measured_cycles': 0}, 'measured_cycles'),
    ({'sequence': ['step', 'ramp']}, 'sequence'),
    ({'sequence': []}, 'sequence'),
    ({'prbs.order': 20}, 'prbs.order'),
    ({'step.hold': 'long'}, 'step.hold must be a number'),
    ({'step.repeats': 1.5}, 'step.repeats must be an integer'),
    ({'step.both_signs': 1}, 'true or false'),
    ({'step.amplitudes': ['a']}, 'list of numbers'),
    ({'sine.frequency': 2.0}, 'unknown program parameter'),
], ids=lambda value: value if isinstance(value, str) else None)
def test_invalid_programs_are_refused_with_the_parameter_named(values, words):
    with pytest.raises(ProgramError, match=words):
        Program.from_parameters(values)


def test_integers_are_accepted_for_float_parameters():
    program = Program.from_parameters({'step.hold': 1, 'step.amplitudes': [1, 2]})
    assert program.step.hold == 1.0 and program.step.amplitudes == (1.0, 2.0)


def test_program_files_may_be_plain_or_parameter_files(tmp_path):
    plain = tmp_path / 'plain.yaml'
    plain.write_text('sequence: [step]\nstep:\n  amplitudes: [1.0]\n  hold: 0.5\n')
    ros = tmp_path / 'ros.yaml'
    ros.write_text('/**:\n  ros__parameters:\n    sequence: [step]\n'
                   '    step.amplitudes: [1.0]\n    step.hold: 0.5\n')
    assert load_program(plain) == load_program(ros)
    assert load_program(plain).step.hold == 0.5


@pytest.mark.parametrize('text, words', [
    ('step: [unclosed', 'not valid YAML'),
    ('- a list', 'mapping'),
    ('step:\n  hold: -1.0\n', 'step.hold must be > 0'),
], ids=['yaml', 'not-a-mapping', 'invalid'])
def test_bad_program_files_are_refused(tmp_path, text, words):
    path = tmp_path / 'program.yaml'
    path.write_text(text)
    with pytest.raises(ProgramError, match=words):
        load_program(path)
    with pytest.raises(ProgramError, match='cannot read'):
        load_program(tmp_path / 'missing.yaml')


def test_runner_marks_tile_the_run_and_each_segment_lasts_its_duration():
    program = Program()
    times, commands, marks = run(program)
    starts = [m.segment for m in marks if m.event == 'start']
    ends = [m.segment for m in marks if m.event == 'end']
    parts = program.parts()
    assert len(starts) == len(ends) == len(parts)
    assert [m.event for m in marks[:3]] == ['start', 'end', 'start']
    assert starts[0].start == 0.0 and ends[-1].end == times[-1]
    for part, start, end in zip(parts, starts, ends):
        assert start.index == end.index and start.kind == part.kind
        assert end.start == start.start and all(m.completed for m in marks)
        # a part lasts at least its duration, by less than a sample more
        assert part.duration - 1e-9 <= end.end - end.start < part.duration + DT
        if part.kind == 'sine':
            begin, finish = end.measured_window()
            assert finish <= end.end
    for before, after in zip(ends, starts[1:]):
        assert before.end == after.start
    assert commands[-1] == 0.0
    assert np.max(np.abs(commands)) <= MAX_VOLTAGE


def test_runner_commands_follow_the_segment_command_law():
    _, commands, marks = run(Program())
    segments = [m.segment for m in marks if m.event == 'end']
    for segment in segments:
        k = np.arange(round(segment.start / DT), round(segment.end / DT))
        assert np.allclose(commands[k], segment.command(k * DT), atol=1e-12)


def test_runner_abort_closes_the_running_segment_as_not_completed():
    runner = ProgramRunner(Program())
    assert runner.abort() == ()  # nothing started
    runner = ProgramRunner(Program())
    for k in range(700):  # into the first step (0.5 .. 0.8 s)
        runner.advance(k * DT)
    (mark,) = runner.abort()
    assert mark.event == 'end' and not mark.completed
    assert mark.segment.kind == 'step' and mark.segment.end == pytest.approx(0.699)
    assert runner.done and runner.advance(1.0).command == 0.0


def test_runner_follows_a_slower_sample_clock_and_epoch_stamps():
    program = Program.from_parameters({'sequence': ['step'], 'step.amplitudes': [1.0]})
    start = 1_700_000_000.0
    _, commands, marks = run(program, dt=2e-3)
    assert commands.size == pytest.approx(program.duration / 2e-3, abs=len(program.parts()))
    runner = ProgramRunner(program)
    assert runner.start_time is None
    first = runner.advance(start)
    assert first.started.start == start and first.marks[0].event == 'start'
    assert runner.start_time == start
