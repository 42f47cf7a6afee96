"""Helpers for system tests that talk to node processes through a probe node (conftest).

``Listener`` collects (and optionally answers) joint_states samples, ``TopicRecorder``
collects any topic, ``CommandRelay`` puts the test in a lockstep loop between a controller
and the driver, ``set_parameters`` / ``get_parameter`` call a node's parameter services
(``ParameterSetter`` with one client kept for repeated calls).
Everything waits by spinning the probe until a condition holds, never by sleeping.
"""

import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from pms_driver import interface

__all__ = ['RECORDING_QOS', 'Listener', 'TopicRecorder', 'CommandRelay', 'set_parameters',
           'ParameterSetter', 'get_parameter']

#: For a test that records a lockstep run: the run goes as fast as the nodes in the loop
#: answer, and a reader queue of interface.SAMPLE_QOS's 2000 samples overflows while the
#: Python test is still taking the first ones (the DDS layer receives at full rate; only the
#: taking lags). 20000 samples hold 20 s of a 1 kHz run.
RECORDING_QOS = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE,
                           history=HistoryPolicy.KEEP_LAST)


class TopicRecorder:
    """Appends ``convert(msg)`` of every message on ``topic`` to ``values``."""

    def __init__(self, probe, msg_type, topic, qos, *, convert=lambda msg: msg):
        self.probe = probe
        self.values = []
        self._convert = convert
        self._sub = probe.node.create_subscription(msg_type, topic, self._on_message, qos)

    def _on_message(self, msg):
        self.values.append(self._convert(msg))

    def close(self):
        """Stop recording."""
        self.probe.node.destroy_subscription(self._sub)

    def wait_for_publisher(self, *, timeout=30.0):
        """Spin until the subscription is matched with a publisher.

        Call it before starting a lockstep driver: the driver waits only for its own
        subscribers, and messages published before the match are lost.
        """
        self.probe.spin_until(lambda: self._sub.get_publisher_count() > 0, timeout=timeout,
                              message=f'a publisher of {self._sub.topic_name}')

    def wait_for(self, count, *, timeout=60.0):
        """Spin until ``count`` messages arrived; return the first ``count`` as an array."""
        self.probe.spin_until(lambda: len(self.values) >= count, timeout=timeout,
                              message=f'{count} messages on {self._sub.topic_name}')
        return np.array(self.values[:count])


class Listener(TopicRecorder):
    """Collects joint_states samples as (stamp s, position rad, velocity rad/s, effort V).

    ``answer(k)``, if given, is published on voltage_command for sample k (a lockstep
    commander); None skips the answer. ``samples`` is the list of samples. ``qos``:
    RECORDING_QOS to record a lockstep run this listener does not answer.
    """

    def __init__(self, probe, *, answer=None, qos=interface.SAMPLE_QOS):
        self._answer = answer
        if answer is not None:
            self._pub = probe.node.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                                    interface.COMMAND_QOS)
        super().__init__(probe, JointState, interface.JOINT_STATES, qos,
                         convert=interface.read_joint_state)

    @property
    def samples(self):
        """The samples received so far."""
        return self.values

    def _on_message(self, msg):
        super()._on_message(msg)
        if self._answer is not None:
            value = self._answer(len(self.values) - 1)
            if value is not None:
                self._pub.publish(Float64(data=value))


class CommandRelay:
    """Forwards a controller's commands, remapped to ``TOPIC``, to voltage_command.

    Puts the test in a lockstep loop: ``hold`` keeps the answer to sample ``hold``
    (0-based) back until :meth:`release`, so nothing steps while the test changes
    parameters. Relaying is slow (the probe's executor adds milliseconds per sample):
    use it only where the test must stop the loop.
    """

    #: Remap the controller's ``voltage_command`` to this topic.
    TOPIC = 'controller_command'

    def __init__(self, probe, *, hold=None):
        self.probe = probe
        self.commands = []
        self._hold = hold
        self._held = None
        self._pub = probe.node.create_publisher(Float64, interface.VOLTAGE_COMMAND,
                                                interface.COMMAND_QOS)
        self._sub = probe.node.create_subscription(Float64, self.TOPIC, self._on_command,
                                                   interface.COMMAND_QOS)

    def _on_command(self, msg):
        self.commands.append(msg.data)
        if len(self.commands) - 1 == self._hold:
            self._held = msg
        else:
            self._pub.publish(msg)

    def wait_held(self, *, timeout=60.0):
        """Spin until the answer to sample ``hold`` arrived (and was kept back)."""
        self.probe.spin_until(lambda: self._held is not None, timeout=timeout,
                              message=f'the answer to sample {self._hold}')

    def release(self):
        """Forward the held answer: the driver steps on."""
        self._pub.publish(self._held)

    def close(self):
        """Stop relaying."""
        self.probe.node.destroy_subscription(self._sub)
        self.probe.node.destroy_publisher(self._pub)


def set_parameters(probe, node_name, **values):
    """Set parameters of ``/node_name`` with a client for this call; return the results."""
    setter = ParameterSetter(probe, node_name)
    try:
        return setter(**values)
    finally:
        setter.close()


class ParameterSetter:
    """Sets parameters of ``/node_name`` through one client kept for the test.

    A new client's first request may be answered into the void and sent again (see
    ``call_service``): harmless for a setting, not for a one-shot fault injection such as
    ``inject_sample_gap``. Make the first call a harmless one; once it is answered, the
    client is matched and later requests are served once.
    """

    def __init__(self, probe, node_name):
        self._probe = probe
        self._client = probe.node.create_client(SetParameters, f'/{node_name}/set_parameters')

    def __call__(self, **values):
        """Set ``values``; return the SetParametersResult list."""
        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()
                        for name, value in values.items()])
        return self._probe.call(self._client, request).results

    def close(self):
        """Destroy the client."""
        self._probe.node.destroy_client(self._client)


def get_parameter(probe, node_name, name):
    """Return the value of parameter ``name`` of ``/node_name``."""
    client = probe.node.create_client(GetParameters, f'/{node_name}/get_parameters')
    try:
        response = probe.call(client, GetParameters.Request(names=[name]))
    finally:
        probe.node.destroy_client(client)
    return Parameter.from_parameter_msg(ParameterMsg(name=name, value=response.values[0])).value
