"""``ros2 run pms_ident rig NODE [NODE ...]``: the nodes of one rig composed in one process.

Each node is still a node of its own, with its name, parameters, topics and services, as
rclcpp components are in a container; they share one process and one EventsExecutor
(:func:`pms_driver.node_tools.run_nodes`). A lockstep step then wakes no other process:
on the team's 2-core machine the driver, the velocity controller and the recorder made
5780 steps/s composed against 1615 as three processes, in one run of
``benchmarks/bench_driver.py --only lockstep``.

NODE is one of ``driver``, ``velocity_controller``, ``position_controller``,
``experiment``, ``recorder`` and ``identifier``, each at most once. Their parameters are
those of the executables, from ``--params-file`` entries under each node's name
(``pms_driver:``, ``velocity_controller:``, ``recorder:``, ...); ``-p name:=value`` sets the
parameter of every node that has one. The rig ends when the experiment is done, or on
Ctrl-C (exit code 0), every node stopping as its own executable does, the driver last.

In lockstep give the controllers and the experiment ``realtime_priority: 0``: their
SCHED_FIFO request applies to the whole process. For realtime, separate processes (the
driver's timing thread above the rest) remain the set-up to use.

Example::

    ros2 run pms_ident rig driver velocity_controller recorder --ros-args --params-file rig.yaml
"""

from __future__ import annotations

import argparse
import importlib
import sys

from pms_driver.node_tools import USAGE_EXIT, run_nodes

__all__ = ['NODES', 'main']

#: What each NODE argument builds: module and class.
NODES = {
    'driver': ('pms_driver.driver_node', 'DriverNode'),
    'velocity_controller': ('pms_controllers.velocity_node', 'VelocityControllerNode'),
    'position_controller': ('pms_controllers.position_node', 'PositionControllerNode'),
    'experiment': ('pms_ident.experiment_node', 'ExperimentNode'),
    'recorder': ('pms_ident.recorder_node', 'RecorderNode'),
    'identifier': ('pms_ident.identifier_node', 'IdentifierNode'),
}


def main(args: list[str] | None = None) -> int:
    """Compose the nodes named before ``--ros-args``; return the rig's exit code."""
    argv = list(sys.argv if args is None else args)
    ros = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    parser = argparse.ArgumentParser(prog='rig', description=__doc__.splitlines()[0],
                                     epilog="then --ros-args with the nodes' parameters")
    parser.add_argument('nodes', nargs='+', choices=tuple(NODES), metavar='NODE',
                        help=f'one of {", ".join(NODES)}')
    try:
        names = parser.parse_args(argv[1:ros]).nodes
    except SystemExit as usage:
        return usage.code
    if len(set(names)) != len(names):
        print('rig: error: each node at most once (two would share one name)',
              file=sys.stderr)
        return USAGE_EXIT
    factories = [getattr(importlib.import_module(NODES[name][0]), NODES[name][1])
                 for name in names]
    return run_nodes(factories, [argv[0], *argv[ros:]])


if __name__ == '__main__':
    raise SystemExit(main())
