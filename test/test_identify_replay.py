"""The identifier node fed by the player gives the numbers `identify` gives on the same bag."""

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_ident import pipeline
from pms_ident.bag import BagWriter, make_qos_profile
from pms_ident.excitation import Program
from pms_ident.identify_cli import read_recording
from pms_sim.first_order import load_model
from pms_sim.parameters import preset
from pms_sim.simulator import Sample, simulate

RATE = 1000.0


def write_experiment_bag(path):
    """Write a bag of the lab's steps and three sines on the virtual PMS, without segment marks.

    As a hand-made ``ros2 bag record`` would be, so the identifier detects them from u.
    """
    program = Program.from_parameters({
        'sequence': ['step', 'sine'], 'step.amplitudes': [0.5, 1.0, 2.5],
        'sine.start_frequency': 20.0, 'sine.stop_frequency': 200.0, 'sine.per_decade': 2})
    times = np.arange(round(program.duration * RATE)) / RATE
    commands = [program.command_at(t) for t in times]
    run = simulate(preset('virtual_pms'), commands, sample_time=1 / RATE, seed=3)
    start_ns = 1_800_000_000 * 10**9
    with BagWriter(path) as bag:
        bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState',
                      offered_qos_profiles=[make_qos_profile(history='keep_last', depth=100)])
        for k in range(len(run['time'])):
            stamp = start_ns + round(k * 1e9 / RATE)
            sample = Sample(*(float(run[name][k]) for name in Sample._fields))
            payload = serialize_message(interface.joint_state_message(sample, stamp_ns=stamp))
            bag.write('/joint_states', payload, log_time_ns=stamp, publish_time_ns=stamp)
    return len(run['time'])


def test_identifier_fed_by_the_player_equals_offline_identify(launch, ros_node, tmp_path):
    bag = tmp_path / 'experiment'
    write_experiment_bag(bag)
    offline = pipeline.identify([read_recording(str(bag))], validation_amplitude=2.5).models
    assert {'step', 'frequency'} <= set(offline)
    launch('pms_ident', 'identifier', params={'output_dir': str(tmp_path / 'live'),
                                              'write_figures': False})
    player = launch('pms_ident', 'player', params={'bag': str(bag), 'rate': 2.0,
                                                   'wait_for_subscribers': 1})
    assert player.wait(timeout=120) == 0
    client = ros_node.node.create_client(Trigger, '/identifier/identify')
    response = ros_node.call(client, Trigger.Request())
    assert response.success, response.message
    for method, model in offline.items():
        live = load_model(tmp_path / 'live' / f'model_{method}.yaml')
        assert live.k == pytest.approx(model.k, rel=1e-9), method
        assert live.tau == pytest.approx(model.tau, rel=1e-9), method
    # asked again with nothing new (as a resend after a lost response is): the same answer,
    # the model files not written again
    written = (tmp_path / 'live' / 'model_step.yaml').stat().st_mtime_ns
    again = ros_node.call(client, Trigger.Request())
    assert (again.success, again.message) == (response.success, response.message)
    assert (tmp_path / 'live' / 'model_step.yaml').stat().st_mtime_ns == written
