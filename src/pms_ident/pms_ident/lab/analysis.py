"""The lab's analysis: the recorded bags through the ROS-free cores, plain numbers out.

The same identification pipeline as ``pms_ident identify`` and the same design as
``pms_controllers design``; the rig-versus-simulation comparisons of Q13 and Q18.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from pms_controllers.simulation import measured_step_metrics, simulate_linear
from pms_ident import pipeline
from pms_ident.bag import read_joint_states
from pms_ident.excitation import load_program
from pms_ident.identify_cli import read_recording
from pms_ident.lab.options import LabOptions
from pms_ident.lab.rendering import InlineRenderer, Renderer
from pms_ident.segment_marks import segments_from_marks
from pms_ident.identification.validation import validate_model
from pms_sim.first_order import load_model
from pms_sim.model import first_order_approximation
from pms_sim.parameters import MotorParameters

__all__ = ['read_run', 'identification_results', 'table1_validation', 'open_loop_program_run',
           'measured_step', 'DESIGN_METHODS', 'design_model', 'loop_delay',
           'closed_loop_comparison']


def read_run(bag: Path, *, topic: str = '/joint_states') -> dict[str, np.ndarray]:
    """Return t [s from the first sample], position, velocity, voltage of a recorded run."""
    states = read_joint_states(bag, topic=topic)
    t = (states.stamp_ns - states.stamp_ns[0]) * 1e-9
    return {'t': t, 'position': states.position, 'velocity': states.velocity,
            'voltage': states.effort}


def identification_results(options: LabOptions, run: dict[str, Any], *,
                           renderer: InlineRenderer | Renderer = InlineRenderer()):
    """Identify the open-loop bag offline (as ``pms_ident identify``).

    The models go into ``models/`` at once, the figures into ``models/figures/`` as
    ``renderer`` draws them.

    Returns the result and, per method, the largest relative difference of k and tau from
    the model the identifier node wrote from the live topics.
    """
    result = pipeline.identify([read_recording(str(run['bag']), **options.recorded_topics())],
                               validation_amplitude=2.5)
    models_dir = options.output / 'models'
    pipeline.write_outputs(result, models_dir, figures=False)
    for function, args in pipeline.figure_jobs(result, models_dir / 'figures'):
        renderer.draw(function, *args)
    agreement = {}
    for method, model in result.models.items():
        live_path = run['identifier_dir'] / f'model_{method}.yaml'
        if live_path.exists():
            live = load_model(live_path)
            agreement[method] = max(abs(live.k / model.k - 1), abs(live.tau / model.tau - 1))
    return result, agreement


def table1_validation(identification) -> dict[str, Any]:
    """Compare the held-out 2.5 V step with Table 1's first-order model and the fits (Q5, Q7, Q9).

    Returns the validations by model, the measured steady state [rad/s] and each model's
    steady-state offset [% of the measured value].
    """
    validations = {m.method: m.validation for m in identification.methods
                   if m.validation is not None}
    if not validations:
        return {}
    held = next(iter(validations.values()))
    table1 = first_order_approximation(MotorParameters()).model
    validations = {'table1': validate_model(model=table1, t=held.t, u=held.u, y=held.y,
                                            experiment=held.experiment), **validations}
    steady = held.t >= held.t[-1] - 0.2 * (held.t[-1] - held.t[0])
    measured = float(np.mean(held.y[steady]))
    offsets = {name: 100.0 * (float(np.mean(v.y_hat[steady])) - measured) / measured
               for name, v in validations.items()}
    return {'validations': validations, 'measured_steady_state': measured,
            'offsets': offsets, 'models': {'table1': table1, **{
                name: v.model for name, v in validations.items() if name != 'table1'}}}


def open_loop_program_run(program: Path):
    """Return the open-loop program that ran (its step and sine blocks: amplitudes [V])."""
    return load_program(program)


#: Moving average over one tachometer ripple period at 1000 rpm: the smoothed metrics shown
#: beside the raw ones for the velocity loop (stated on the page) [s]
TACH_WINDOW = 0.005


def measured_step(t: np.ndarray, y: np.ndarray, *, setpoint: float,
                  window: float = 0.0) -> dict[str, float]:
    """Step metrics of a closed-loop response from rest against its ``setpoint``.

    Rise (10-90 %), 2 % settling band and overshoot are of the setpoint step
    (:func:`pms_controllers.simulation.measured_step_metrics` with ``target``); the final
    value is the mean of the last 0.1 s of raw samples; ``window`` [s] smooths before the
    metrics (0: raw samples). Settling is nan when the band is never entered for good.
    """
    start = float(y[0])
    info = measured_step_metrics(t, y, initial=start, window=window, target=setpoint - start)
    final = start + float(np.mean(np.asarray(y)[t >= t[-1] - 0.1] - start))
    settled = float(info['SettlingTime'])
    tail = np.abs(np.asarray(y)[t >= t[-1] - 0.1] - setpoint) <= 0.02 * abs(setpoint - start)
    return {'rise_time': float(info['RiseTime']),
            'settling_time': settled if bool(np.all(tail)) or window else math.nan,
            'overshoot': _zero(float(info['Overshoot'])),
            'undershoot': _zero(float(info['Undershoot'])),
            'final_value': final, 'steady_state_error': _zero((setpoint - final) / setpoint),
            'peak_voltage': math.nan}


def _zero(value: float, *, tolerance: float = 1e-9) -> float:
    """Round float noise around zero (1e-14 % overshoot) to 0."""
    return 0.0 if abs(value) < tolerance else value


#: identification methods by preference for the design: the step fit with a dead time first
#: (the plant's lags that the first-order model drops), then the handout's log-slope method
DESIGN_METHODS = ('step_nonlinear', 'step', 'frequency')


def design_model(models: dict[str, Any]):
    """Return the identified model the controllers are designed for (DESIGN_METHODS)."""
    return next(models[method] for method in DESIGN_METHODS if method in models)


def loop_delay(options: LabOptions) -> float:
    """Return the loop's dead time beyond the identified model [s]: the hold's half period.

    The computation and transport delay of a realtime loop is in the model's fitted delay
    already: the experiment answered each sample by the same path as the controller.
    """
    return 0.5 / options.rate_hz


def closed_loop_comparison(*, model, dead_time: float,
                           cases: dict[str, tuple[str, Any, Path, float | dict, float]],
                           options: LabOptions) -> dict[str, Any]:
    """Rig (bag) versus simulation for each closed loop run.

    ``cases``: name -> (loop, gains, bag, what, duration): ``what`` is the setpoint step
    [rad/s or rad] or the sinusoid's parameters (offset, amplitude [rad/s or rad],
    frequency [rad/s]); a step is compared over its first ``duration`` [s] from the
    controller's first command (the bag holds more: the driver runs until the stage stops
    it, a moment that varies from run to run). The simulation is the handout's (``model``
    without delay, as MATLAB ``step``/``lsim`` of the identified model) and, on the real
    loop, the same with the loop's ``dead_time`` [s].
    """
    delay_free = dataclasses.replace(model, delay=0.0)
    comparison = {}
    topics = options.recorded_topics()
    for name, (loop, gains, bag, what, duration) in cases.items():
        step = None if isinstance(what, dict) else what
        data = read_run(bag, topic=topics['joint_states_topic'])
        if step is not None:
            data = _step_window(data, duration)
        y = data['velocity'] if loop == 'velocity' else data['position']
        t = data['t']
        if step is None:
            setpoint, inside = _sine_setpoint(bag, t, topics=topics)
            # the program's sinusoid only: from rest to the end of its last segment
            last = int(np.flatnonzero(inside)[-1]) + 1 if inside.any() else t.size
            t, y, setpoint = t[:last], y[:last], setpoint[:last]
            data = {key: value[:last] for key, value in data.items()}
        else:
            setpoint = np.full_like(t, step)
        # the simulation runs on the nominal sample grid (stamps carry float rounding)
        grid = np.arange(t.size) * float(np.median(np.diff(t)))
        simulated = simulate_linear(model=delay_free, gains=gains, loop=loop, t=grid,
                                    setpoint=setpoint)
        delayed = simulate_linear(model=delay_free, gains=gains, loop=loop, t=grid,
                                  setpoint=setpoint, dead_time=dead_time)
        entry = {'loop': loop, 't': t, 'setpoint': setpoint, 'rig': y,
                 'rig_voltage': data['voltage'], 'simulation': simulated.output,
                 'simulation_voltage': simulated.voltage, 'simulation_dead_time': delayed.output,
                 'gains': dataclasses.asdict(gains), 'dead_time': dead_time,
                 'rms_difference': float(np.sqrt(np.mean((y - simulated.output) ** 2))),
                 'rms_difference_dead_time': float(np.sqrt(np.mean((y - delayed.output) ** 2)))}
        if step is not None:
            entry['rig_metrics'] = measured_step(t, y, setpoint=step)
            entry['rig_metrics']['peak_voltage'] = float(np.max(np.abs(data['voltage'])))
            if loop == 'velocity':
                entry['rig_metrics_smoothed'] = measured_step(t, y, setpoint=step,
                                                              window=TACH_WINDOW)
            entry['simulation_metrics'] = measured_step(t, simulated.output, setpoint=step)
            entry['simulation_metrics']['peak_voltage'] = float(
                np.max(np.abs(simulated.voltage)))
            entry['simulation_dead_time_metrics'] = measured_step(t, delayed.output,
                                                                  setpoint=step)
        else:
            steady = t >= t[-1] - 2 * math.pi / what['frequency']  # the last period
            entry['rig_amplitude'] = float(np.ptp(y[steady]) / 2)
            entry['simulation_amplitude'] = float(np.ptp(simulated.output[steady]) / 2)
            entry['setpoint_amplitude'] = float(np.ptp(setpoint[steady]) / 2)
        comparison[name] = entry
    return comparison


def _step_window(data: dict[str, np.ndarray], duration: float) -> dict[str, np.ndarray]:
    """Cut a step run to ``duration`` [s] from the sample before the controller's first command.

    In realtime the driver samples before the controller is up.
    """
    active = np.flatnonzero(data['voltage'] != 0.0)
    first = max(int(active[0]) - 1, 0) if active.size else 0
    t = data['t'][first:] - data['t'][first]
    last = int(np.searchsorted(t, duration + 0.5 * float(np.median(np.diff(t))), side='right'))
    cut = {key: value[first:first + last] for key, value in data.items()}
    cut['t'] = t[:last]
    return cut


def _sine_setpoint(bag: Path, t: np.ndarray, *, topics: dict[str, str]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild the setpoint the experiment commanded from its recorded segment marks.

    Returns the setpoint at ``t`` and the mask of the samples inside its segments.
    """
    recording = read_recording(str(bag), **topics)
    segments = segments_from_marks(recording.marks)
    absolute = recording.stamp_ns[:t.size] * 1e-9
    setpoint = np.zeros_like(t)
    mask = np.zeros(t.size, dtype=bool)
    for segment in segments:
        inside = (absolute > segment.start) & (absolute <= segment.end)
        mask |= inside
        # the command issued at sample k acts from sample k + 1 (one-sample hold)
        setpoint[inside] = [segment.command(s) for s in absolute[inside] - _period(absolute)]
    return setpoint, mask


def _period(absolute: np.ndarray) -> float:
    return float(np.median(np.diff(absolute)))
