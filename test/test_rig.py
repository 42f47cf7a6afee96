"""The nodes of one rig composed in one process (``ros2 run pms_ident rig``).

Composed, the lockstep driver, the velocity controller and the recorder record exactly the
samples the three executables record as separate processes; Ctrl-C stops the rig with exit
code 0 and a closed bag; a bad command line is a usage error.
"""

import numpy as np
import pytest
import yaml

from pms_ident.bag import read_joint_states

from ros_helpers import RECORDING_QOS, Listener

pytestmark = pytest.mark.system

#: Compared samples: 0.6 s of a 1 kHz velocity step.
SAMPLES = 600


def rig_parameters(tmp_path, name):
    """Write one parameter file for the three nodes; return it and the bag's path."""
    bag = tmp_path / f'{name}_bag'
    # the driver waits for the controller, the recorder and the test's listener: with 2 it
    # could start on the controller and the listener, before the recorder matched
    nodes = {'pms_driver': {'time_mode': 'lockstep', 'rate_hz': 1000.0,
                            'lockstep_subscribers': 3},
             'velocity_controller': {'sample_period': 0.001, 'setpoint': 50.0, 'p': 0.006,
                                     'i': 0.58, 'realtime_priority': 0},
             'recorder': {'output': str(bag)}}
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump({node: {'ros__parameters': values}
                                    for node, values in nodes.items()}))
    return path, bag


def record(ros_node, processes):
    """Wait for SAMPLES lockstep samples, then stop ``processes`` (all must exit 0)."""
    listener = Listener(ros_node, qos=RECORDING_QOS)
    listener.wait_for(SAMPLES + 100)
    listener.close()  # not a reader of the next run's driver
    for process in processes:
        assert process.stop() == 0, process.log_path.read_text()[-2000:]


def test_composed_nodes_record_what_separate_processes_record(launch, ros_node, tmp_path):
    params, composed_bag = rig_parameters(tmp_path, 'composed')
    rig = launch('pms_ident', 'rig', args=['driver', 'velocity_controller', 'recorder'],
                 param_files=[params])
    record(ros_node, [rig])
    assert 'closed' in rig.log_path.read_text()  # the recorder closed its bag on Ctrl-C

    params, separate_bag = rig_parameters(tmp_path, 'separate')
    recorder = launch('pms_ident', 'recorder', param_files=[params])
    controller = launch('pms_controllers', 'velocity_controller', param_files=[params])
    driver = launch('pms_driver', 'driver', param_files=[params])
    record(ros_node, [driver, controller, recorder])

    composed, separate = (read_joint_states(bag, topic='/joint_states')
                          for bag in (composed_bag, separate_bag))
    for field in ('stamp_ns', 'position', 'velocity', 'effort'):
        a, b = getattr(composed, field)[:SAMPLES], getattr(separate, field)[:SAMPLES]
        assert a.size == SAMPLES and np.array_equal(a, b), field
    assert np.count_nonzero(composed.effort[:SAMPLES]) > SAMPLES // 2  # the loop ran


@pytest.mark.parametrize('args, words', [
    (['driver', 'driver'], 'each node at most once'),
    (['driver', 'motor'], "invalid choice: 'motor'"),
])
def test_a_bad_rig_command_line_is_a_usage_error(launch, args, words):
    rig = launch('pms_ident', 'rig', args=args)
    assert rig.wait(timeout=60) == 2
    assert words in rig.log_path.read_text()
