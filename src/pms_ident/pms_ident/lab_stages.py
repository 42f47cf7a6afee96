"""The stages of the lab run and the report sections they produce (see :mod:`pms_ident.lab`).

Each ``*_stage`` function runs one experiment as processes and returns the bag it
recorded; each ``*_results`` function analyses bags with the ROS-free cores (the same
pipeline as ``pms_ident identify``, the design of ``pms_controllers design``) and returns
plain numbers; :func:`write_report` turns the numbers into the page.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from pms_ident.lab_runtime import LabError, LabOptions, Monitor, Progress, stage, \
    wait_for_exit, write_yaml
from pms_sim.first_order import RPM_PER_RAD_PER_S, load_model

__all__ = ['run_lab']

#: the setpoint steps of the closed-loop experiments
VELOCITY_STEP = 1000.0 / RPM_PER_RAD_PER_S   # [rad/s] (1000 rpm)
VELOCITY_SINE = {'offset': 1000.0 / RPM_PER_RAD_PER_S, 'amplitude': 300.0 / RPM_PER_RAD_PER_S,
                 'frequency': 10.0}         # [rad/s], [rad/s], [rad/s]
POSITION_STEP = math.pi / 2                  # [rad] (90 degrees)
RECORDED = ['joint_states', 'voltage_command', 'experiment/segments', 'velocity_setpoint',
            'position_setpoint', '/diagnostics']


def fresh(bag: Path) -> Path:
    """Remove a previous run's bag at ``bag`` (the lab owns its output directory)."""
    if bag.exists():
        shutil.rmtree(bag)
    return bag


def _share(package: str) -> Path:
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory(package))


def open_loop_program(options: LabOptions) -> Path:
    """Return the Q5/Q8 program: the installed one, or a shorter one with --quick."""
    installed = _share('pms_ident') / 'config' / 'lab_experiments.yaml'
    if not options.quick:
        return installed
    import yaml
    data = yaml.safe_load(installed.read_text())
    params = data['experiment']['ros__parameters']
    params['step'].update(amplitudes=[1.0, 2.5], both_signs=False, hold=0.2, rest=0.2)
    params['sine'].update(start_frequency=6.0, per_decade=3, stop_frequency=300.0,
                          settle_cycles=1, measured_cycles=1)
    return write_yaml(options.output / 'programs' / 'open_loop_quick.yaml', data)


def setpoint_program(options: LabOptions, name: str, *, sine: dict[str, float]) -> Path:
    """Return a program that drives a controller's setpoint with a sinusoid (its target)."""
    cycles = 2 if options.quick else 3
    data = {'experiment': {'ros__parameters': {
        'sequence': ['sine'], 'initial_rest': 0.0, 'final_rest': 0.0,
        'sine': {'amplitude': sine['amplitude'], 'offset': sine['offset'],
                 'start_frequency': sine['frequency'], 'stop_frequency': sine['frequency'],
                 'per_decade': 1, 'settle_cycles': 1, 'measured_cycles': cycles,
                 'min_settle_time': 0.0, 'min_measured_time': 0.0, 'rest': 0.0}}}}
    return write_yaml(options.output / 'programs' / f'{name}.yaml', data)


# ---- stages (processes) ------------------------------------------------------------------
def open_loop_stage(options: LabOptions, *, env: dict, monitor: Monitor) -> dict[str, Any]:
    """Q5–Q9: run the open-loop program with recorder and identifier; return what they did."""
    from pms_ident.excitation import load_program

    program = open_loop_program(options)
    bag = fresh(options.output / 'bags' / 'open_loop')
    identifier_dir = options.output / 'models' / 'identifier'
    monitor.restart()
    with stage('open_loop', env=env, logs=options.output / 'logs') as current:
        experiment, = current.start_all(options, monitor, observers=[
            ('pms_ident', 'recorder', {'parameters': {'output': str(bag), 'topics': RECORDED}}),
            ('pms_ident', 'identifier', {'parameters': {
                'output_dir': str(identifier_dir), 'validation_amplitude': 2.5}})],
            actors=[('pms_ident', 'experiment',
                     {'parameters': {'program_file': str(program)}})])
        progress = Progress('Q5-Q9 steps and sine sweep', load_program(program).duration)
        wait_for_exit(experiment, current, monitor, progress, timeout=1200.0)
        ok, summary = monitor.call_trigger('/identifier/identify', timeout=120.0)
        if not ok:
            raise LabError(f'identifier: {summary}')
    return {'bag': bag, 'program': program, 'identifier_summary': summary,
            'identifier_dir': identifier_dir}


def closed_loop_stage(options: LabOptions, name: str, *, env: dict, monitor: Monitor,
                      loop: str, params_file: Path, overrides: dict[str, Any],
                      duration: float = 0.0, program: Path | None = None) -> Path:
    """Run a controller against the driver; return the bag.

    For ``duration`` [s] of experiment time (a step from the ``setpoint`` override) or
    until a setpoint ``program`` ends.
    """
    from pms_ident.excitation import TARGETS, load_program

    bag = fresh(options.output / 'bags' / name)
    monitor.restart()
    actors = [('pms_controllers', f'{loop}_controller', {
        'parameter_files': [params_file],
        'parameters': {'sample_period': 1.0 / options.rate_hz, **overrides}})]
    if program is not None:
        actors.append(('pms_ident', 'experiment', {'parameters': {
            'program_file': str(program), 'target': f'{loop}_setpoint'}}))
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


# ---- analysis (ROS-free cores) -----------------------------------------------------------
def read_run(bag: Path) -> dict[str, np.ndarray]:
    """Return t [s from the first sample], position, velocity, voltage of a recorded run."""
    from pms_ident.bag import read_joint_states
    states = read_joint_states(bag)
    t = (states.stamp_ns - states.stamp_ns[0]) * 1e-9
    return {'t': t, 'position': states.position, 'velocity': states.velocity,
            'voltage': states.effort}


def identification_results(options: LabOptions, run: dict[str, Any]):
    """Identify the open-loop bag offline and compare with the identifier node's models.

    Offline as ``pms_ident identify``; the node wrote its models from the live topics.
    """
    from pms_ident import pipeline
    from pms_ident.identify_cli import read_recording

    result = pipeline.identify([read_recording(str(run['bag']))], validation_amplitude=2.5)
    models_dir = options.output / 'models'
    pipeline.write_outputs(result, models_dir)
    agreement = {}
    for method, model in result.models.items():
        live_path = run['identifier_dir'] / f'model_{method}.yaml'
        if live_path.exists():
            live = load_model(live_path)
            agreement[method] = max(abs(live.k / model.k - 1), abs(live.tau / model.tau - 1))
    return result, agreement


#: Moving average over one tachometer ripple period at 1000 rpm before step metrics [s]
TACH_WINDOW = 0.005


def measured_step(t: np.ndarray, y: np.ndarray, *, setpoint: float,
                  window: float = 0.0) -> dict[str, float]:
    """Return the step metrics of a response from rest, plus the steady-state error.

    The lab's way for noisy measurements (:func:`pms_controllers.design.measured_step_metrics`).
    """
    from pms_controllers.design import measured_step_metrics

    info = measured_step_metrics(t, y, initial=float(y[0]), window=window)
    final = float(y[0]) + float(info['SteadyStateValue'])
    return {'rise_time': float(info['RiseTime']), 'settling_time': float(info['SettlingTime']),
            'overshoot': float(info['Overshoot']), 'undershoot': float(info['Undershoot']),
            'final_value': final, 'steady_state_error': (setpoint - final) / setpoint,
            'peak_voltage': float('nan')}


# ---- the design ---------------------------------------------------------------------------
#: identification methods by preference for the design: the step fit with a dead time first
#: (the plant's lags that the first-order model drops), then the handout's log-slope method
DESIGN_METHODS = ('step_nonlinear', 'step', 'frequency')


def design_model(models: dict[str, Any]):
    """Return the identified model the controllers are designed for (see DESIGN_METHODS)."""
    return next(models[method] for method in DESIGN_METHODS if method in models)


def loop_delay(options: LabOptions) -> float:
    """Return the loop's dead time beyond the identified model [s]: the hold's half period.

    The computation and transport delay of a realtime loop is in the model's fitted delay
    already: the experiment answered each sample by the same path as the controller.
    """
    return 0.5 / options.rate_hz


# ---- the run -----------------------------------------------------------------------------
def run_lab(options: LabOptions, *, env: dict, domain: int) -> Path:
    """Run every stage and write the report; return the page's path."""
    from pms_controllers import design as design_tool
    from pms_sim import model_report
    from pms_sim.parameters import MotorParameters

    out = options.output
    out.mkdir(parents=True, exist_ok=True)
    if (out / 'logs').exists():
        shutil.rmtree(out / 'logs')
    figures = out / 'figures'
    print('Q1-Q4 modelling', flush=True)
    answers = model_report.modelling_answers(MotorParameters())
    model_report.plot_step_responses(MotorParameters(), figures / 'q4_step_responses.png')
    monitor = Monitor(domain)
    try:
        open_loop = open_loop_stage(options, env=env, monitor=monitor)
        identification, agreement = identification_results(options, open_loop)
        print(f'  identified: {identification.summary()}', flush=True)
        print('Q10-Q12, Q14-Q17 design', flush=True)
        design = design_tool.design_controllers(model=design_model(identification.models),
                                                sample_time=1.0 / options.rate_hz,
                                                loop_delay=loop_delay(options))
        design_tool.write_design(design, output=out / 'gains')
        velocity_file = out / 'gains' / 'velocity_controller.yaml'
        position_file = out / 'gains' / 'position_controller.yaml'
        runs = {
            'velocity_step': closed_loop_stage(
                options, 'velocity_step', env=env, monitor=monitor, loop='velocity',
                params_file=velocity_file, overrides={'setpoint': VELOCITY_STEP},
                duration=0.4),
            'velocity_sine': closed_loop_stage(
                options, 'velocity_sine', env=env, monitor=monitor, loop='velocity',
                params_file=velocity_file, overrides={},
                program=setpoint_program(options, 'velocity_sine', sine=VELOCITY_SINE)),
            'position_p': closed_loop_stage(
                options, 'position_p', env=env, monitor=monitor, loop='position',
                params_file=position_file, overrides={
                    'setpoint': POSITION_STEP, 'p': design.position.p_gains.p, 'd': 0.0},
                duration=0.5),
            'position_tachometer': closed_loop_stage(
                options, 'position_tachometer', env=env, monitor=monitor, loop='position',
                params_file=position_file, overrides={'setpoint': POSITION_STEP},
                duration=0.5),
        }
    finally:
        monitor.close()
    from pms_ident.lab_report import write_report
    return write_report(options, answers=answers, open_loop=open_loop,
                        identification=identification, agreement=agreement,
                        design=design, runs=runs)


def closed_loop_comparison(*, design, runs: dict[str, Path]) -> dict[str, Any]:
    """Compare rig (bag) and simulation for each closed loop.

    The simulation is the design tool's, on the identified model with the loop's dead time.
    """
    from pms_controllers import design as design_tool

    cases = {
        'velocity_step': ('velocity', design.velocity_pi.gains, VELOCITY_STEP),
        'velocity_sine': ('velocity', design.velocity_pi.gains, None),
        'position_p': ('position', design.position.p_gains, POSITION_STEP),
        'position_tachometer': ('position', design.position.tachometer_gains, POSITION_STEP),
    }
    comparison = {}
    for name, (loop, gains, step) in cases.items():
        data = read_run(runs[name])
        if step is not None:
            data = _from_first_command(data)
        y = data['velocity'] if loop == 'velocity' else data['position']
        t = data['t']
        if step is None:
            setpoint = _sine_setpoint(runs[name], t)
        else:
            setpoint = np.full_like(t, step)
        # the simulation runs on the nominal sample grid (stamps carry float rounding)
        grid = np.arange(t.size) * float(np.median(np.diff(t)))
        simulated = design_tool.simulate_linear(model=design.model, gains=gains, loop=loop,
                                                t=grid, setpoint=setpoint,
                                                dead_time=design.velocity_pi.dead_time)
        entry = {'loop': loop, 't': t, 'setpoint': setpoint, 'rig': y,
                 'rig_voltage': data['voltage'], 'simulation': simulated.output,
                 'simulation_voltage': simulated.voltage,
                 'gains': dataclasses.asdict(gains),
                 'rms_difference': float(np.sqrt(np.mean((y - simulated.output) ** 2)))}
        if step is not None:
            entry['rig_metrics'] = measured_step(
                t, y, setpoint=step, window=TACH_WINDOW if loop == 'velocity' else 0.0)
            entry['simulation_metrics'] = measured_step(t, simulated.output, setpoint=step)
            entry['rig_metrics']['peak_voltage'] = float(np.max(np.abs(data['voltage'])))
            entry['simulation_metrics']['peak_voltage'] = float(
                np.max(np.abs(simulated.voltage)))
        comparison[name] = entry
    return comparison


def _from_first_command(data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Cut a step run to start at the sample before the controller's first command.

    In realtime the driver samples before the controller is up.
    """
    active = np.flatnonzero(data['voltage'] != 0.0)
    first = max(int(active[0]) - 1, 0) if active.size else 0
    cut = {key: value[first:] for key, value in data.items()}
    cut['t'] = cut['t'] - cut['t'][0]
    return cut


def _sine_setpoint(bag: Path, t: np.ndarray) -> np.ndarray:
    """Return the setpoint the experiment commanded, rebuilt from its recorded segment marks."""
    from pms_ident.identify_cli import read_recording
    from pms_ident.segment_marks import segments_from_marks

    recording = read_recording(str(bag))
    segments = segments_from_marks(recording.marks)
    absolute = recording.stamp_ns * 1e-9
    setpoint = np.zeros_like(t)
    for segment in segments:
        inside = (absolute > segment.start) & (absolute <= segment.end)
        # the command issued at sample k acts from sample k + 1 (one-sample hold)
        setpoint[inside] = [segment.command(s) for s in absolute[inside] - _period(absolute)]
    return setpoint


def _period(absolute: np.ndarray) -> float:
    return float(np.median(np.diff(absolute)))
