"""Identification speed on a 1-hour, 1 kHz joint_states bag (not a test).

Builds (once, cached in the temporary directory) a bag of the lab's open-loop program
repeated for ``--minutes`` on the virtual PMS (friction off, so the vectorised simulator
runs), then times in the same run:

- ``identify``: the offline pipeline of ``pms_ident identify`` (vectorised MCAP decode,
  segment detection from u, step, frequency and whole-record methods, validation),
  figures off, with the time of each stage (decode, segmentation, step fits, frequency
  fit, whole-record fit, validation: the pipeline's calls of these functions, timed by
  wrapping them here; the wall time they cover, as the validations run in two threads
  beside the fits, and how much of it lies within the whole-record fit's), and identify
  without the whole-record fit;
- ``output_error``: the whole-record fit alone on the decoded 3.6 M samples (fitted on the
  first 300 000, then refined on all; see :mod:`pms_ident.identification.output_error`);
- the floor: ``rosbags`` AnyReader merely deserialising the same messages one by one.

Run: ``.venv/bin/python benchmarks/bench_identify.py [--minutes 60] [--repeat 3]``.

Figures on the team's 2-core VM (shared with other engineers' loads, so ``--repeat 3``:
the fastest of three runs of each part): the code at a21ae20 and after issue 18's first
identification work, back to back in one session; then (a later session, same command)
with the validations simulating in place, in two threads, the step models' beside the
frequency fit (the stages' times overlap there: validation 0.87 s of wall time, none of
it within the whole-record fit's):

=================================== =========== ========= ===========
part                                 a21ae20     ded56cb   now
=================================== =========== ========= ===========
decode                               2.14 s      0.47 s    0.36 s
segmentation                         2.06 s      1.24 s    1.26 s
step fits                            0.77 s      0.70 s    0.66 s
frequency fit                        0.48 s      0.39 s    0.60 s
validation                           2.88 s      0.94 s    0.87 s
identify without the whole-record    8.4 s       3.8 s     3.23 s
rosbags deserialise (the floor)      34.4 s      34.3 s    32.7 s
ratio to the floor                   0.25        0.11      0.099
whole-record fit alone               11.1 s      7.0 s     6.9 s
=================================== =========== ========= ===========
"""

import argparse
import functools
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from pms_ident import pipeline
from pms_ident.identification import fit_output_error
from pms_ident.bag.joint_states import JointStates
from pms_ident.bag.synthetic import write_joint_state_bag
from pms_ident.excitation import Program
from pms_ident.identify_cli import read_recording
from pms_sim.parameters import preset
from pms_sim.simulator import simulate

RATE = 1000.0


def build_bag(path: Path, minutes: float) -> int:
    """Write the bag unless it exists; return its message count."""
    samples = round(minutes * 60 * RATE)
    if not path.exists():
        program = Program()  # the lab's Q5 steps and Q8 sweep, ~31 s
        one = np.array([program.command_at(t)
                        for t in np.arange(round(program.duration * RATE)) / RATE])
        commands = np.tile(one, int(np.ceil(samples / one.size)))[:samples]
        params = preset('virtual_pms').replace(coulomb_friction=0.0, stiction=0.0)
        run = simulate(params, commands, sample_time=1 / RATE, seed=1)
        stamp_ns = 1_800_000_000 * 10**9 + np.arange(run['time'].size) * round(1e9 / RATE)
        write_joint_state_bag(path, JointStates(
            stamp_ns=stamp_ns, log_time_ns=stamp_ns + 150_000, position=run['position'],
            velocity=run['velocity'], effort=run['voltage'], joint='pms_motor'))
    return samples + 1  # the simulation's initial sample too


#: The pipeline's stages, by the functions of :mod:`pms_ident.pipeline` that do them.
STAGES = {'segmentation': 'find_segments', 'step fits': 'identify_steps',
          'frequency fit': 'identify_frequency', 'whole-record fit': 'fit_output_error',
          'validation': 'validate_model'}


def _timed(function, intervals, stage):
    @functools.wraps(function)
    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            intervals.setdefault(stage, []).append((start, time.perf_counter()))
    return timed


def _wall(intervals):
    """Return the time [s] covered by (start, end) intervals (the validations overlap)."""
    covered, reached = 0.0, -math.inf
    for start, end in sorted(intervals):
        covered += max(0.0, end - max(start, reached))
        reached = max(reached, end)
    return covered


def time_identify(path: Path) -> tuple[float, dict, str]:
    """Return the time of read + identify [s], of each stage [s], and the summary."""
    intervals = {}
    originals = {name: getattr(pipeline, name) for name in STAGES.values()}
    for stage, name in STAGES.items():
        setattr(pipeline, name, _timed(originals[name], intervals, stage))
    try:
        start = time.perf_counter()
        recording = read_recording(str(path))
        totals = {'decode': time.perf_counter() - start}
        result = pipeline.identify([recording], validation_amplitude=2.5)
        elapsed = time.perf_counter() - start
    finally:
        for name, original in originals.items():
            setattr(pipeline, name, original)
    totals.update((stage, _wall(spans)) for stage, spans in intervals.items())
    # validation time hidden in the whole-record fit's: the covered time of both minus each
    totals['validation beside the whole-record fit'] = (
        totals.get('validation', 0.0) + totals.get('whole-record fit', 0.0)
        - _wall(intervals.get('validation', []) + intervals.get('whole-record fit', [])))
    return elapsed, totals, result.summary()


def time_output_error(path: Path) -> tuple[float, str]:
    recording = read_recording(str(path))
    start = time.perf_counter()
    fit = fit_output_error(t=recording.t, u=recording.u, y=recording.y)
    return time.perf_counter() - start, (f'k {fit.k:.5g} rad/s/V, tau {1e3 * fit.tau:.4g} ms, '
                                         f'delay {1e3 * fit.delay:.3g} ms')


def time_rosbags(path: Path) -> tuple[float, int]:
    from rosbags.highlevel import AnyReader
    start = time.perf_counter()
    count = 0
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            count += 1
    return time.perf_counter() - start, count


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=60.0)
    parser.add_argument('--skip-floor', action='store_true',
                        help='skip the rosbags floor (38 s on the 1-hour bag): print times only')
    parser.add_argument('--repeat', type=int, default=1,
                        help='time each part this many times and keep the fastest (on a '
                        'shared machine other loads only add time)')
    args = parser.parse_args()
    path = Path(tempfile.gettempdir()) / f'pms-bench-identify-{args.minutes:g}min'
    start = time.perf_counter()
    count = build_bag(path, args.minutes)
    print(f'bag: {path} ({count} messages; ready in {time.perf_counter() - start:.0f} s)')
    repeat = max(args.repeat, 1)
    identify_s, stages, summary = min(
        (time_identify(path) for _ in range(repeat)),
        key=lambda run: run[0] - run[1].get('whole-record fit', 0.0))
    whole_s, fitted = min(time_output_error(path) for _ in range(repeat))
    rosbags_s, decoded = (math.nan, 0) if args.skip_floor else min(
        time_rosbags(path) for _ in range(repeat))
    if repeat > 1:
        print(f'fastest of {repeat} runs each')
    print(f'identify: {identify_s:.1f} s  ({summary[:160]}...)')
    for stage in ('decode', *STAGES, 'validation beside the whole-record fit'):
        print(f'  {stage}: {stages.get(stage, 0.0):.2f} s')
    rest = identify_s - stages.get('whole-record fit', 0.0)
    print(f'identify without the whole-record fit: {rest:.2f} s; ratio to rosbags-deserialise '
          f'{rest / rosbags_s:.3f} (goal <= 0.10)')
    print(f'output_error fit of the whole record alone: {whole_s:.1f} s ({fitted}; goal < 30 s);'
          f' ratio to rosbags-deserialise {whole_s / rosbags_s:.2f}')
    print(f'rosbags deserialise only: {rosbags_s:.1f} s for {decoded} messages')
    print(f'ratio identify / rosbags-deserialise = {identify_s / rosbags_s:.2f}')


if __name__ == '__main__':
    main()
