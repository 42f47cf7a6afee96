"""``ros2 run pms_ident lab``: the whole MEM01 lab (Q1–Q18) as ROS nodes, and its report.

Every experiment runs the installed executables as separate processes on one ROS domain —
driver, recorder, experiment, identifier, controllers — and is captured as a rosbag2 MCAP
bag; the analysis reads those bags. Stages:

1. Q1–Q4 modelling (pms_sim).
2. Q5–Q9 open-loop steps and sine sweep: driver + recorder + identifier + experiment; the
   identifier node answers ``~/identify``, and the bag is identified again offline.
3. Q10–Q12, Q14–Q17 design from the identified model (pms_controllers.design).
4. Q13 velocity PI on the rig: a setpoint step and a sinusoid (the experiment node drives
   ``velocity_setpoint``), compared with the design's simulation.
5. Q18 position control: P and P + tachometer feedback steps, compared likewise.

Ctrl-C stops every process the run started (SIGINT, then SIGKILL).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from pms_driver.processes import reserve_domain
from pms_ident.lab_runtime import LabError, LabOptions

__all__ = ['main']


def main(argv: list[str] | None = None) -> int:
    """Run the lab and write the report; exit 0 when the report is complete."""
    parser = argparse.ArgumentParser(prog='lab', description=__doc__.splitlines()[0])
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
    from pms_ident.lab_stages import run_lab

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


if __name__ == '__main__':
    sys.exit(main())
