"""The lab's experiments as stages of processes, each returning what it recorded.

See :mod:`pms_ident.lab` for the whole run; what each experiment does is in
:mod:`pms_ident.lab.experiments`.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from pms_ident.excitation import TARGETS, load_program
from pms_ident.lab.experiments import open_loop_program, RECORDED
from pms_ident.lab.options import LabError, LabOptions
from pms_ident.lab.runtime import Monitor, Progress, stage, wait_for_exit

__all__ = ['fresh', 'open_loop_stage', 'closed_loop_stage']

#: Readers of what an experiment drives that it waits for: the driver or the controller,
#: and the recorder (a live view reads it too only while a client shows it).
TARGET_READERS = 2


def fresh(bag: Path) -> Path:
    """Remove a previous run's bag at ``bag`` (the lab owns its output directory)."""
    if bag.exists():
        shutil.rmtree(bag)
    return bag


def open_loop_stage(options: LabOptions, *, env: dict, monitor: Monitor) -> dict[str, Any]:
    """Q5–Q9: run the open-loop program with recorder and identifier; return what they did."""
    program = open_loop_program(options)
    bag = fresh(options.output / 'bags' / 'open_loop')
    identifier_dir = options.output / 'models' / 'identifier'
    monitor.restart()
    with stage('open_loop', env=env, logs=options.output / 'logs') as current:
        experiment, = current.start_all(options, monitor, observers=[
            ('pms_ident', 'recorder', {'parameters': {'output': str(bag), 'topics': RECORDED}}),
            ('pms_ident', 'identifier', {'parameters': {
                'output_dir': str(identifier_dir), 'validation_amplitude': 2.5}})],
            actors=[('pms_ident', 'experiment', {'parameters': {
                'program_file': str(program), 'target_readers': TARGET_READERS}})])
        progress = Progress('Q5-Q9 steps and sine sweep', load_program(program).duration)
        wait_for_exit(experiment, current, monitor, progress, timeout=1200.0)
        current.stop_driver()  # its last samples reach the identifier before it is asked
        ok, summary = monitor.call_trigger(options.qualified('identifier/identify'),
                                           timeout=120.0)
        if not ok:
            raise LabError(f'identifier: {summary}')
    return {'bag': bag, 'program': program, 'identifier_summary': summary,
            'identifier_dir': identifier_dir}


def closed_loop_stage(options: LabOptions, name: str, *, env: dict, monitor: Monitor,
                      loop: str, params_file: Path, overrides: dict[str, Any],
                      duration: float = 0.0, program: Path | None = None) -> Path:
    """Run a controller against the driver; return the bag.

    It runs for ``duration`` [s] of experiment time (a step from the ``setpoint`` override)
    or until a setpoint ``program`` ends.
    """
    bag = fresh(options.output / 'bags' / name)
    monitor.restart()
    actors = [('pms_controllers', f'{loop}_controller', {
        'parameter_files': [params_file],
        'parameters': {'sample_period': 1.0 / options.rate_hz, **overrides}})]
    if program is not None:
        actors.append(('pms_ident', 'experiment', {'parameters': {
            'program_file': str(program), 'target': f'{loop}_setpoint',
            'target_readers': TARGET_READERS}}))
        duration = load_program(program, limit=TARGETS[f'{loop}_setpoint'][0]).duration
    with stage(name, env=env, logs=options.output / 'logs') as current:
        started = current.start_all(options, monitor, observers=[
            ('pms_ident', 'recorder', {'parameters': {'output': str(bag),
                                                      'topics': RECORDED}})], actors=actors)
        progress = Progress(name.replace('_', ' '), duration)
        if program is not None:
            wait_for_exit(started[-1], current, monitor, progress, timeout=600.0)
        else:
            while monitor.active_elapsed < duration:
                current.check_alive()
                monitor.spin_once()
                progress.update(monitor.active_elapsed)
            progress.close()
    return bag
