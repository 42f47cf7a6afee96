r"""``ros2 run pms_controllers design``: controller design from a model file.

Reads a first-order model YAML file (as identification writes it), designs the velocity P,
velocity PI and position P / tachometer controllers, writes ``velocity_controller.yaml`` and
``position_controller.yaml`` (ROS 2 parameter files), ``design.yaml`` (every number),
``step_metrics.txt`` and ``figures/*.png`` under the output directory, and prints the table.

Example::

    ros2 run pms_controllers design --model model.yaml --output design/
    ros2 run pms_controllers velocity_controller \
        --ros-args --params-file design/velocity_controller.yaml
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from pms_controllers.design import design_controllers
from pms_controllers.design_output import metrics_table, write_design
from pms_controllers.errors import PmsControllersError
from pms_sim.errors import PmsSimError
from pms_sim.first_order import load_model, RPM_PER_RAD_PER_S

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='design', description='Design the PMS velocity and position controllers from a '
        'first-order model G(s) = k / (tau s + 1).')
    parser.add_argument('--model', required=True, help='model YAML file (model.k [rad/s per V], '
                        'model.tau [s])')
    parser.add_argument('--output', required=True, help='directory for parameter files, '
                        'figures, design.yaml and step_metrics.txt')
    parser.add_argument('--setpoint-rpm', type=float, default=1000.0,
                        help='velocity step of the clamped P simulation [rpm] (default 1000)')
    parser.add_argument('--sample-time', type=float, default=1e-3,
                        help='controller period of the clamped simulation [s] (default 0.001)')
    parser.add_argument('--speed-ratio', type=float, default=2.0,
                        help='velocity PI closed-loop double pole wn tau (default 2)')
    parser.add_argument('--loop-delay', type=float, default=0.0,
                        help="the loop's dead time beyond the model's delay [s]: half the "
                        'sample period (hold) plus the computation delay, up to a period in '
                        'realtime (default 0); slows the PI and adds to tau for the position '
                        'design')
    parser.add_argument('--position-overshoot', type=float, default=10.0,
                        help='position P overshoot [%%] (default 10)')
    parser.add_argument('--tachometer-overshoot', type=float, default=2.0,
                        help='overshoot with tachometer feedback at equal rise time [%%] '
                        '(default 2)')
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the design; return the exit code (0 done, 1 error reported on one stderr line).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.
    """
    args = _parser().parse_args(argv)
    try:
        model = load_model(args.model)
        design = design_controllers(
            model=model, setpoint=args.setpoint_rpm / RPM_PER_RAD_PER_S,
            sample_time=args.sample_time, speed_ratio=args.speed_ratio,
            position_overshoot=args.position_overshoot,
            tachometer_overshoot=args.tachometer_overshoot, loop_delay=args.loop_delay)
        write_design(design, output=args.output)
    except (PmsControllersError, PmsSimError, ValueError) as error:
        print(f'design: error: {" ".join(str(error).split())}', file=sys.stderr)
        return 1
    except OSError as error:
        print(f'design: error: cannot write {args.output}: {error.strerror}', file=sys.stderr)
        return 1
    print(metrics_table(design), end='')
    if not design.velocity_pi.meets_spec:
        pi = design.velocity_pi
        print(f'design: warning: the velocity PI misses overshoot < {pi.max_overshoot:g} % or '
              f'2 % settling < {pi.max_settling_time:g} s', file=sys.stderr)
    print(f'wrote {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
