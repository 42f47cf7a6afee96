"""The lab's analysis: the recorded bags through the ROS-free cores, plain numbers out.

The same identification pipeline as ``pms_ident identify`` and the same design as
``pms_controllers design``; the rig-versus-simulation comparisons of Q13 and Q18.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from pms_controllers.simulation import measured_step_metrics, simulate_linear
from pms_ident import pipeline
from pms_ident.bag import read_joint_states
from pms_ident.excitation import load_program
from pms_ident.identify_cli import read_recording
from pms_ident.lab.experiments import POSITION_STEP, VELOCITY_STEP
from pms_ident.lab.options import LabOptions
from pms_ident.segments import segments_from_marks
from pms_sim.first_order import load_model

__all__ = ['read_run', 'identification_results', 'program_steps', 'measured_step',
           'DESIGN_METHODS', 'design_model', 'loop_delay', 'closed_loop_comparison']


def read_run(bag: Path) -> dict[str, np.ndarray]:
    """t [s from the first sample], position, velocity, voltage of a recorded run."""
    states = read_joint_states(bag)
    t = (states.stamp_ns - states.stamp_ns[0]) * 1e-9
    return {'t': t, 'position': states.position, 'velocity': states.velocity,
            'voltage': states.effort}


def identification_results(options: LabOptions, run: dict[str, Any]):
    """Identify the open-loop bag offline (as ``pms_ident identify``) and compare the
    models with the ones the identifier node wrote from the live topics."""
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


def program_steps(program: Path):
    """The step part of the open-loop program that ran (amplitudes [V], both signs)."""
    return load_program(program).step


#: Moving average over one tachometer ripple period at 1000 rpm before step metrics [s]
TACH_WINDOW = 0.005


def measured_step(t: np.ndarray, y: np.ndarray, *, setpoint: float,
                  window: float = 0.0) -> dict[str, float]:
    """Step metrics of a response from rest, the lab's way for noisy measurements
    (:func:`pms_controllers.simulation.measured_step_metrics`), plus the steady-state error."""
    info = measured_step_metrics(t, y, initial=float(y[0]), window=window)
    final = float(y[0]) + float(info['SteadyStateValue'])
    return {'rise_time': float(info['RiseTime']), 'settling_time': float(info['SettlingTime']),
            'overshoot': float(info['Overshoot']), 'undershoot': float(info['Undershoot']),
            'final_value': final, 'steady_state_error': (setpoint - final) / setpoint,
            'peak_voltage': float('nan')}


#: identification methods by preference for the design: the step fit with a dead time first
#: (the plant's lags that the first-order model drops), then the handout's log-slope method
DESIGN_METHODS = ('step_nonlinear', 'step', 'frequency')


def design_model(models: dict[str, Any]):
    """The identified model the controllers are designed for (see DESIGN_METHODS)."""
    return next(models[method] for method in DESIGN_METHODS if method in models)


def loop_delay(options: LabOptions) -> float:
    """The loop's dead time beyond the identified model [s]: the hold's half period. The
    computation and transport delay of a realtime loop is in the model's fitted delay
    already: the experiment answered each sample by the same path as the controller."""
    return 0.5 / options.rate_hz


def closed_loop_comparison(*, design, runs: dict[str, Path]) -> dict[str, Any]:
    """Rig (bag) versus simulation (design tool, identified model with the loop's dead
    time) for each closed loop."""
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
        simulated = simulate_linear(model=design.model, gains=gains, loop=loop, t=grid,
                                    setpoint=setpoint, dead_time=design.velocity_pi.dead_time)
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
    """Cut a step run to start at the sample before the controller's first command (in
    realtime the driver samples before the controller is up)."""
    active = np.flatnonzero(data['voltage'] != 0.0)
    first = max(int(active[0]) - 1, 0) if active.size else 0
    cut = {key: value[first:] for key, value in data.items()}
    cut['t'] = cut['t'] - cut['t'][0]
    return cut


def _sine_setpoint(bag: Path, t: np.ndarray) -> np.ndarray:
    """The setpoint the experiment commanded, rebuilt from its recorded segment marks."""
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
