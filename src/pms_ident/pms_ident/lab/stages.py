"""The lab's experiments as stages of processes, each returning what it recorded.

See :mod:`pms_ident.lab` for the whole run; what each experiment does is in
:mod:`pms_ident.lab.experiments`.
"""

from __future__ import annotations

import contextlib
import shutil
import threading
import time
from pathlib import Path
from typing import Any

from pms_driver.processes import reserve_domain
from pms_ident.excitation import TARGETS, load_program
from pms_ident.lab.experiments import open_loop_program, RECORDED
from pms_ident.lab.options import LabError, LabOptions
from pms_ident.lab.runtime import LAB_DOMAINS, Monitor, Progress, stage, wait_for_exit

__all__ = ['fresh', 'open_loop_stage', 'ClosedLoopRun', 'closed_loop_stages']

#: Readers of what an experiment drives that it waits for: the driver or the controller,
#: and the recorder (a live view reads it too only while a client shows it).
TARGET_READERS = 2
#: Wall time a closed-loop experiment may take [s].
_TIMEOUT = 600.0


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
                'output_dir': str(identifier_dir), 'validation_amplitude': 2.5,
                'write_figures': False}})],  # the report draws the offline fit's
            actors=[('pms_ident', 'experiment', {'parameters': {
                'program_file': str(program), 'target_readers': TARGET_READERS,
                **options.loop_parameters()}})])
        progress = Progress('Q5-Q9 steps and sine sweep', load_program(program).duration)
        wait_for_exit(experiment, current, monitor, progress, timeout=1200.0)
        current.stop_driver()  # its last samples reach the identifier before it is asked
        ok, summary = monitor.call_trigger(options.qualified('identifier/identify'),
                                           timeout=120.0)
        if not ok:
            raise LabError(f'identifier: {summary}')
    return {'bag': bag, 'program': program, 'identifier_summary': summary,
            'identifier_dir': identifier_dir}


class ClosedLoopRun:
    """A closed-loop experiment while it runs (Q13, Q18): a controller against the driver.

    Starts its stage's processes; :meth:`poll` follows it until it has run ``duration`` [s]
    of experiment time (a step from the ``setpoint`` override) or its setpoint ``program``
    ended; :meth:`close` stops them. ``bag`` is what it recorded.
    """

    def __init__(self, options: LabOptions, name: str, *, env: dict, monitor: Monitor,
                 loop: str, params_file: Path, overrides: dict[str, Any],
                 duration: float = 0.0, program: Path | None = None,
                 lines: bool = False) -> None:
        self.name = name
        self.bag = fresh(options.output / 'bags' / name)
        self.monitor = monitor
        actors = [('pms_controllers', f'{loop}_controller', {
            'parameter_files': [params_file],
            'parameters': {'sample_period': 1.0 / options.rate_hz,
                           **options.loop_parameters(), **overrides}})]
        if program is not None:
            actors.append(('pms_ident', 'experiment', {'parameters': {
                'program_file': str(program), 'target': f'{loop}_setpoint',
                # paired with the samples in lockstep, so that the sine runs repeat exactly
                'stamped_target': options.lockstep, 'target_readers': TARGET_READERS,
                **options.loop_parameters()}}))
        self.duration = duration = _experiment_time(loop=loop, duration=duration,
                                                    program=program)
        self._stack = contextlib.ExitStack()
        monitor.restart()
        self._stage = self._stack.enter_context(
            stage(name, env=env, logs=options.output / 'logs'))
        try:
            started = self._stage.start_all(options, monitor, observers=[
                ('pms_ident', 'recorder', {'parameters': {'output': str(self.bag),
                                                          'topics': RECORDED}})],
                actors=actors)
        except BaseException:
            self.close()
            raise
        self._experiment = started[-1] if program is not None else None
        self._deadline = time.monotonic() + _TIMEOUT
        self.progress = Progress(name.replace('_', ' '), duration, lines=lines)

    def poll(self, timeout: float = 0.05) -> bool:
        """Spin the monitor up to ``timeout`` [s]; return True once the experiment is done.

        Raises
        ------
        LabError
            A process failed, or the experiment did not end within 600 s.
        """
        self._stage.check_alive()
        if self._experiment is not None:
            if self._experiment.poll() is not None:  # 0: check_alive saw no failure
                self.progress.close()
                return True
            done = self.monitor.elapsed
        else:
            done = self.monitor.active_elapsed
            if done >= self.duration:
                self.progress.close()
                return True
        if time.monotonic() > self._deadline:
            raise LabError(f'{self.name} did not finish within {_TIMEOUT:g} s')
        self.monitor.spin_once(timeout)
        self.progress.update(done)
        return False

    def close(self) -> None:
        """Stop the stage's processes."""
        self._stack.close()


def _experiment_time(*, loop: str, duration: float = 0.0, program: Path | None = None,
                     **_) -> float:
    """Return how long a closed-loop run's experiment lasts [s of experiment time]."""
    if program is None:
        return duration
    return load_program(program, limit=TARGETS[f'{loop}_setpoint'][0]).duration


def closed_loop_stages(options: LabOptions, runs: dict[str, dict[str, Any]], *, env: dict,
                       monitor: Monitor, jobs: int = 1) -> dict[str, Path]:
    """Run the closed-loop experiments ``runs`` (name: :class:`ClosedLoopRun` arguments).

    Up to ``jobs`` at once. One at a time, each runs in the lab's domain with its
    ``monitor``, in the order given; several at once (lockstep only: one rig runs one
    experiment), each runs in a ROS domain of its own, reserved like the lab's
    (:data:`LAB_DOMAINS`), with a monitor of its own, so their topics never meet and the
    results are those of one at a time; the longest experiments start first (the steps fill
    in beside them), and a run that is done stops in a thread of its own meanwhile.

    Returns
    -------
    dict
        The bag of each run, by name.
    """
    pending = list(runs.items())
    if jobs > 1:
        pending.sort(key=lambda item: -_experiment_time(**item[1]))
    running: list[tuple[ClosedLoopRun, contextlib.ExitStack]] = []
    stopping: list[threading.Thread] = []
    bags = {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                name, kwargs = pending.pop(0)
                own = contextlib.ExitStack()
                try:
                    run_env, run_monitor = env, monitor
                    if jobs > 1:
                        domain = own.enter_context(reserve_domain(first=LAB_DOMAINS[0],
                                                                  last=LAB_DOMAINS[1]))
                        run_env = {**env, 'ROS_DOMAIN_ID': str(domain)}
                        run_monitor = Monitor(domain, namespace=options.namespace,
                                              name=f'lab_monitor_{name}')
                        own.callback(run_monitor.close)
                    run = ClosedLoopRun(options, name, env=run_env, monitor=run_monitor,
                                        lines=jobs > 1, **kwargs)
                    own.callback(run.close)
                except BaseException:
                    own.close()
                    raise
                running.append((run, own))
            for run, own in list(running):
                if not run.poll(timeout=0.05 / len(running)):
                    continue
                running.remove((run, own))
                bags[run.name] = run.bag
                if jobs == 1:  # the next run takes this domain: stopped first
                    own.close()
                else:  # on a domain of its own: it stops while the others run on
                    stopping.append(threading.Thread(target=own.close, name=f'stop {run.name}'))
                    stopping[-1].start()
    finally:
        for thread in stopping:
            thread.join()
        for _, own in running:
            own.close()
    return {name: bags[name] for name in runs}
