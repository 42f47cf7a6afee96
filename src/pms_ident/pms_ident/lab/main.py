"""The lab's command line and its run in order: experiments, analysis, report page.

See :mod:`pms_ident.lab` for what the lab does.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import sys
import time
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from pms_controllers.design import design_controllers
from pms_controllers.design_output import design_numbers, write_design, write_figures
from pms_driver.node_tools import default_to_fast_heartbeat, default_to_local_discovery
from pms_driver.processes import NodeProcess, reserve_domain, ros_arguments
from pms_ident import lab
from pms_ident.lab import answers
from pms_ident.lab.analysis import closed_loop_comparison, design_model, \
    identification_results, loop_delay, open_loop_program_run, table1_validation
from pms_ident.lab.experiments import POSITION_SINE, POSITION_STEP, setpoint_program, \
    VELOCITY_SINE, VELOCITY_STEP
from pms_ident.lab.handout_page import write_handout_page
from pms_ident.lab.options import LabError, LabOptions
from pms_ident.lab.rendering import Renderer
from pms_ident.lab.runtime import LAB_DOMAINS, Monitor, on_interrupt
from pms_ident.lab.stages import closed_loop_stages, open_loop_stage

__all__ = ['MAX_DOMAIN', 'PARALLEL_JOBS', 'environment_domain', 'main', 'run_lab']

#: Largest ROS_DOMAIN_ID that is safe on every platform (the ROS 2 documentation's 101).
MAX_DOMAIN = 101
#: Closed-loop experiments run at once by default (lockstep, domains of the lab's choosing):
#: each is mostly process start-up and discovery, which overlap well on 2 cores.
PARALLEL_JOBS = 3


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
    parser.add_argument('--live', action='store_true',
                        help='serve the live view (Foxglove WebSocket) of the running lab')
    parser.add_argument('--live-port', type=int, default=8765, help='port of the live view')
    parser.add_argument('--jobs', type=int, choices=range(1, 7), metavar='1-6',
                        help='closed-loop experiments run at once, each in a ROS domain of its '
                        f'own (lockstep only; default: {PARALLEL_JOBS} when the lab picks its '
                        'domains, 1 with --domain, ROS_DOMAIN_ID, --live or a serial rig)')
    parser.add_argument('--namespace', default='',
                        help="the rig's namespace, e.g. /rig2 (default: none)")
    parser.add_argument('--domain', type=int, choices=range(0, MAX_DOMAIN + 1),
                        metavar=f'0-{MAX_DOMAIN}',
                        help='ROS_DOMAIN_ID to run on (default: ROS_DOMAIN_ID if set, else a '
                        'free private one of 71-100)')
    args = parser.parse_args(argv)
    if args.backend == 'serial' and not args.serial_port:
        parser.error('--backend serial needs --serial-port')
    if (args.jobs or 1) > 1 and (args.backend == 'serial' or args.live):
        parser.error('--jobs: ' + ('a serial rig runs one experiment at a time'
                                   if args.backend == 'serial' else
                                   '--live follows one domain, and each job has its own'))
    try:
        options = LabOptions(output=args.output, backend=args.backend, preset=args.preset,
                             rate_hz=args.rate, quick=args.quick, serial_port=args.serial_port,
                             seed=args.seed, namespace=args.namespace)
        domain = args.domain if args.domain is not None else environment_domain(os.environ)
    except LabError as error:
        parser.error(str(error))
    jobs = args.jobs or (PARALLEL_JOBS if options.lockstep and domain is None and not args.live
                         else 1)
    started = time.monotonic()
    signal.signal(signal.SIGINT, on_interrupt)
    print(f'lab: {default_to_local_discovery()}', flush=True)  # the lab's own monitor node too
    heartbeat = default_to_fast_heartbeat()
    if heartbeat is not None:
        print(f'lab: {heartbeat}', flush=True)
    try:
        with (contextlib.nullcontext(domain) if domain is not None
              else reserve_domain(first=LAB_DOMAINS[0], last=LAB_DOMAINS[1])) as domain:
            # discovery and heartbeat as the defaults above left them
            env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'PYTHONUNBUFFERED': '1'}
            where = f', namespace {options.namespace}' if options.namespace else ''
            print(f'lab: ROS domain {domain}{where}, backend {options.backend}'
                  f'{" (" + options.preset + ", lockstep)" if options.lockstep else ""}, '
                  f'{options.rate_hz:g} Hz, report in {options.output}/'
                  f'{f"; {jobs} closed-loop experiments at once" if jobs > 1 else ""}',
                  flush=True)
            live = _start_live(options, env=env, port=args.live_port) if args.live else None
            try:
                page = run_lab(options, env=env, domain=domain, jobs=jobs)
            finally:
                if live is not None:
                    live.stop()
    except KeyboardInterrupt:
        print('\nlab: interrupted; every process it started has been stopped', file=sys.stderr)
        return 130
    except LabError as error:
        print(f'lab: error: {error}', file=sys.stderr)
        return 1
    print(f'lab: done in {time.monotonic() - started:.0f} s; report: {page.resolve()}')
    return 0


def _start_live(options: LabOptions, *, env: dict, port: int) -> NodeProcess:
    """Start ``pms_ident live`` in the lab's domain for the whole run (``--live``)."""
    options.output.mkdir(parents=True, exist_ok=True)
    live = NodeProcess('pms_ident', 'live', ros_arguments(parameters={
        'port': port, 'namespace': options.namespace}), env=env,
        log_path=options.output / 'live.log')
    layout = Path(get_package_share_directory('pms_ident')) / 'config' / 'pms_lab.json'
    print(f'lab: live view at ws://localhost:{port} (Foxglove: open connection, Foxglove '
          f'WebSocket; layout {layout}); its log is {options.output}/live.log', flush=True)
    return live


def environment_domain(environ: dict) -> int | None:
    """Return the ROS_DOMAIN_ID ``environ`` sets explicitly, or None when it is unset or empty.

    Raises
    ------
    LabError
        It is set to something that is not a domain id (0-101).
    """
    text = environ.get('ROS_DOMAIN_ID', '').strip()
    if not text:
        return None
    if not text.isdigit() or int(text) > MAX_DOMAIN:
        raise LabError(f'ROS_DOMAIN_ID={text!r} is not a domain id 0-{MAX_DOMAIN}: fix or unset '
                       'it, or give --domain')
    return int(text)


def run_lab(options: LabOptions, *, env: dict, domain: int, jobs: int = 1) -> Path:
    """Run every stage, analyse, and write the report; return the page's path.

    ``jobs``: closed-loop experiments run at once (see
    :func:`~pms_ident.lab.stages.closed_loop_stages`).
    """
    out = options.output
    out.mkdir(parents=True, exist_ok=True)
    if (out / 'logs').exists():
        shutil.rmtree(out / 'logs')
    renderer = Renderer()  # its workers start now, and draw while the experiments run
    try:
        return _run_lab(options, env=env, domain=domain, jobs=jobs, renderer=renderer)
    finally:
        renderer.close()


def _run_lab(options: LabOptions, *, env: dict, domain: int, jobs: int,
             renderer: Renderer) -> Path:
    out = options.output
    print('Q1-Q4 modelling', flush=True)
    results, curves = answers.modelling()
    monitor = Monitor(domain, namespace=options.namespace)
    try:
        open_loop = open_loop_stage(options, env=env, monitor=monitor)
        identification, agreement = identification_results(options, open_loop,
                                                           renderer=renderer)
        print(f'  identified: {identification.summary()}', flush=True)
        print('Q10-Q12, Q14-Q17 design', flush=True)
        model = design_model(identification.models)
        velocity, velocity_curves, pi_gains = answers.velocity_design(
            model, sample_time=1.0 / options.rate_hz)
        position, position_curves, p_gains, kd_gains = answers.position_design(model)
        results.update(velocity, **position)
        curves.update(velocity_curves, **position_curves)
        design = design_controllers(model=model, sample_time=1.0 / options.rate_hz,
                                    loop_delay=loop_delay(options))
        write_design(design, output=out / 'gains', figures=False)
        renderer.draw(write_figures, design, directory=out / 'gains' / 'figures')
        velocity_file = out / 'gains' / 'velocity_controller.yaml'
        position_file = out / 'gains' / 'position_controller.yaml'
        pi = {'p': pi_gains.p, 'i': pi_gains.i, 'setpoint_weight': 1.0}
        handout_p = {'p': p_gains.p, 'd': 0.0}
        handout_kd = {'p': kd_gains.p, 'd': kd_gains.d}
        stages = {  # name: (loop, parameter file, overrides, step duration [s] or program)
            'velocity_step': ('velocity', velocity_file, {**pi, 'setpoint': VELOCITY_STEP},
                              0.4),
            'velocity_sine': ('velocity', velocity_file, pi, VELOCITY_SINE),
            'position_p': ('position', position_file, {**handout_p, 'setpoint': POSITION_STEP},
                           0.5),
            'position_tachometer': ('position', position_file,
                                    {**handout_kd, 'setpoint': POSITION_STEP}, 0.5),
            'position_sine': ('position', position_file, handout_kd, POSITION_SINE),
            'position_real_loop': ('position', position_file, {'setpoint': POSITION_STEP},
                                   0.5),
        }
        durations = {name: 0.0 if isinstance(what, dict) else what
                     for name, (_, _, _, what) in stages.items()}
        runs = closed_loop_stages(options, {
            name: {'loop': loop, 'params_file': params_file, 'overrides': overrides,
                   'duration': durations[name],
                   'program': (setpoint_program(options, name, sine=what)
                               if isinstance(what, dict) else None)}
            for name, (loop, params_file, overrides, what) in stages.items()},
            env=env, monitor=monitor, jobs=jobs)
    finally:
        monitor.close()
    real_loop = design.position.tachometer_gains
    gains = {'velocity_step': pi_gains, 'velocity_sine': pi_gains, 'position_p': p_gains,
             'position_tachometer': kd_gains, 'position_sine': kd_gains,
             'position_real_loop': real_loop}
    cases = {name: (loop, gains[name], runs[name],
                    what if isinstance(what, dict) else overrides['setpoint'], durations[name])
             for name, (loop, _, overrides, what) in stages.items()}
    comparison = closed_loop_comparison(model=model, dead_time=design.velocity_pi.dead_time,
                                        cases=cases, options=options)
    return write_handout_page(
        options, results=results, curves=curves, open_loop=open_loop,
        program=open_loop_program_run(open_loop['program']), identification=identification,
        agreement=agreement, table1=table1_validation(identification), design=design,
        design_numbers=design_numbers(design), comparison=comparison, renderer=renderer)


if __name__ == '__main__':
    sys.exit(main())
