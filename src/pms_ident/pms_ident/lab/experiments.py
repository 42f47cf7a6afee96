"""What the lab's experiments do: setpoints, recorded topics and programs (ROS-free).

Read by the stages that run the experiments and by the analysis that compares them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ament_index_python.packages import get_package_share_directory
import yaml

from pms_ident.lab.options import LabOptions
from pms_sim.first_order import RPM_PER_RAD_PER_S

__all__ = ['VELOCITY_STEP', 'VELOCITY_SINE', 'POSITION_STEP', 'POSITION_SINE', 'RECORDED',
           'write_yaml', 'open_loop_program', 'setpoint_program']

#: the setpoint steps of the closed-loop experiments
VELOCITY_STEP = 1000.0 / RPM_PER_RAD_PER_S   # [rad/s] (1000 rpm)
VELOCITY_SINE = {'offset': 1000.0 / RPM_PER_RAD_PER_S, 'amplitude': 300.0 / RPM_PER_RAD_PER_S,
                 'frequency': 10.0}         # [rad/s], [rad/s], [rad/s]
POSITION_STEP = math.pi / 2                  # [rad] (90 degrees)
POSITION_SINE = {'offset': 0.0, 'amplitude': math.pi / 4, 'frequency': 10.0}  # rad, rad, rad/s
RECORDED = ['joint_states', 'voltage_command', 'experiment/segments', 'velocity_setpoint',
            'position_setpoint', 'velocity_setpoint_stamped', 'position_setpoint_stamped',
            '/diagnostics']


def write_yaml(path: Path, data: Any) -> Path:
    """Write ``data`` as YAML and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def open_loop_program(options: LabOptions) -> Path:
    """Return the Q5/Q8 program: the installed one, or a shorter one with --quick."""
    installed = (Path(get_package_share_directory('pms_ident')) / 'config'
                 / 'lab_experiments.yaml')
    if not options.quick:
        return installed
    data = yaml.safe_load(installed.read_text())
    params = data['experiment']['ros__parameters']
    params['step'].update(amplitudes=[1.0, 2.5], both_signs=False, hold=0.2, rest=0.2)
    params['sine'].update(start_frequency=6.0, per_decade=3, stop_frequency=300.0,
                          settle_cycles=1, measured_cycles=1)
    return write_yaml(options.output / 'programs' / 'open_loop_quick.yaml', data)


def setpoint_program(options: LabOptions, name: str, *, sine: dict[str, float]) -> Path:
    """Return a program that drives a controller's setpoint with a sinusoid."""
    cycles = 2 if options.quick else 3
    data = {'experiment': {'ros__parameters': {
        'sequence': ['sine'], 'initial_rest': 0.0, 'final_rest': 0.0,
        'sine': {'amplitude': sine['amplitude'], 'offset': sine['offset'],
                 'start_frequency': sine['frequency'], 'stop_frequency': sine['frequency'],
                 'per_decade': 1, 'settle_cycles': 1, 'measured_cycles': cycles,
                 'min_settle_time': 0.0, 'min_measured_time': 0.0, 'rest': 0.0}}}}
    return write_yaml(options.output / 'programs' / f'{name}.yaml', data)
