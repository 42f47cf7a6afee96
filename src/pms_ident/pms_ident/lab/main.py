"""The lab's command line and its run in order: experiments, analysis, report page.

See :mod:`pms_ident.lab` for what the lab does.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from pms_controllers.design import design_controllers
from pms_controllers.design_output import design_numbers, write_design
from pms_driver.processes import reserve_domain
from pms_ident import lab
from pms_ident.lab.analysis import closed_loop_comparison, design_model, \
    identification_results, loop_delay, program_steps
from pms_ident.lab.experiments import POSITION_STEP, setpoint_program, VELOCITY_SINE, \
    VELOCITY_STEP
from pms_ident.lab.handout_page import write_handout_page
from pms_ident.lab.options import LabError, LabOptions
from pms_ident.lab.runtime import Monitor
from pms_ident.lab.stages import closed_loop_stage, open_loop_stage
from pms_sim import model_cli
from pms_sim.parameters import MotorParameters

__all__ = ['main', 'run_lab']


def main(argv: list[str] | None = None) -> int:
    """Run the lab and write the report; exit 0 when the report is complete."""
    parser = argparse.ArgumentParser(prog='lab', description=lab.__doc__.splitlines()[0])
    parser.add_argument('--output', default='lab_report', help='report directory')
    parser.add_argument('--backend', default='sim', choices=('sim', 'serial'),
                        help='sim: lockstep virtual PMS; serial: a bridge (or the emulator)')
    parser.add_argument('--preset', default='virtual_pms', choices=('virtual_pms', 'ideal'))
    parser.add_argument('--rate', type=float, default=1000.0, help='sample rate [Hz]')
    parser.add_argument('--serial-port', default='', help='bridge device for --backend serial')
    parser.add_argument('--quick', action='store_true', help='shorter experiments (CI)')
    parser.add_argument('--seed', type=int, default=1, help='simulator noise seed')
    args = parser.parse_args(argv)
    if args.backend == 'serial' and not args.serial_port:
        parser.error('--backend serial needs --serial-port')
    options = LabOptions(output=args.output, backend=args.backend, preset=args.preset,
                         rate_hz=args.rate, quick=args.quick, serial_port=args.serial_port,
                         seed=args.seed)
    started = time.monotonic()
    try:
        with reserve_domain(first=101 - 30, last=100) as domain:
            env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}
            print(f'lab: ROS domain {domain}, backend {options.backend}'
                  f'{" (" + options.preset + ", lockstep)" if options.lockstep else ""}, '
                  f'{options.rate_hz:g} Hz, report in {options.output}/', flush=True)
            page = run_lab(options, env=env, domain=domain)
    except KeyboardInterrupt:
        print('\nlab: interrupted; every process it started has been stopped', file=sys.stderr)
        return 130
    except LabError as error:
        print(f'lab: error: {error}', file=sys.stderr)
        return 1
    print(f'lab: done in {time.monotonic() - started:.0f} s; report: {page.resolve()}')
    return 0


def run_lab(options: LabOptions, *, env: dict, domain: int) -> Path:
    """Run every stage and write the report; return the page's path."""
    out = options.output
    out.mkdir(parents=True, exist_ok=True)
    if (out / 'logs').exists():
        shutil.rmtree(out / 'logs')
    figures = out / 'figures'
    print('Q1-Q4 modelling', flush=True)
    answers = model_cli.modelling_answers(MotorParameters())
    model_cli.plot_step_responses(MotorParameters(), figures / 'q4_step_responses.png')
    monitor = Monitor(domain)
    try:
        open_loop = open_loop_stage(options, env=env, monitor=monitor)
        identification, agreement = identification_results(options, open_loop)
        print(f'  identified: {identification.summary()}', flush=True)
        print('Q10-Q12, Q14-Q17 design', flush=True)
        design = design_controllers(model=design_model(identification.models),
                                    sample_time=1.0 / options.rate_hz,
                                    loop_delay=loop_delay(options))
        write_design(design, output=out / 'gains')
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
    return write_handout_page(
        options, answers=answers, open_loop=open_loop, steps=program_steps(open_loop['program']),
        identification=identification, agreement=agreement, design=design,
        design_numbers=design_numbers(design),
        comparison=closed_loop_comparison(design=design, runs=runs))


if __name__ == '__main__':
    sys.exit(main())
