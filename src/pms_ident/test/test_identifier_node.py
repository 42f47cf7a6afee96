"""Node tier: the identifier in-process, fed JointState of another driver over real topics."""

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from pms_driver import interface
from pms_ident.identification import simulate_first_order
from pms_ident.identifier_node import IDENTIFIER_SAMPLE_QOS, IdentifierNode
from pms_sim.first_order import load_model

K, TAU, DT = 2.118, 0.080, 0.005  # an EV3-like motor [rad/s per V, s], sampled at 200 Hz


def test_a_driver_without_velocity_is_identified_from_its_position(ros_node, tmp_path):
    t = DT * np.arange(round(1.5 / DT) + 1)
    u = np.where(t > 0.3 + DT / 2, 6.0, 0.0)  # a 6 V step after 0.3 s at rest
    y = simulate_first_order(t=t, u=u, k=K, tau=TAU, delay=0.0)
    position = np.concatenate(([0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * DT)))
    node = IdentifierNode(context=ros_node.node.context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path)), Parameter('joint', value='wheel'),
        Parameter('write_figures', value=False)])
    ros_node.executor.add_node(node)
    try:
        samples = ros_node.node.create_publisher(JointState, interface.JOINT_STATES,
                                                 IDENTIFIER_SAMPLE_QOS)
        ros_node.spin_until(lambda: samples.get_subscription_count() > 0, message='a match')
        for k in range(t.size):  # two joints, the identified one second; no velocity at all
            msg = JointState(name=['arm', 'wheel'], position=[0.0, position[k]],
                             effort=[0.0, u[k]])
            msg.header.stamp = interface.time_message(round(t[k] * 1e9))
            samples.publish(msg)
        ros_node.spin_until(lambda: len(node._buffer) == t.size, message='every sample')
        client = ros_node.node.create_client(Trigger, '/identifier/identify')
        response = ros_node.call(client, Trigger.Request(), timeout=120.0)
        assert response.success, response.message
        model = load_model(tmp_path / 'model_output_error.yaml')
        assert model.k == pytest.approx(K, rel=0.02)
        assert model.tau == pytest.approx(TAU, rel=0.05)
    finally:
        ros_node.executor.remove_node(node)
        node.destroy_node()
