"""System tests of the live view: ``pms_ident live`` on a running lockstep velocity loop.

Driver (lockstep, ideal preset) and velocity PI (the shipped gains, setpoint 100 rad/s) run
as processes, and ``pms_ident live`` serves them. Two clients check the same things:

- the Foxglove client library from npm (``@foxglove/ws-protocol`` over ``ws``, run by
  node; ``test/js``, installed by ``npm ci`` here or by ``make node-deps``), skipped only
  where node or npm is missing;
- a Python client on the ``websockets`` library, written against the protocol spec, so a
  machine without node checks it too.

Each subscribes to joint_states, decodes the CDR with rosbags against the advertised
``ros2msg`` schema and finds the loop's velocity; sets the controller's ``p`` through the
Parameters capability and sees the node's parameter change; and sees a refused value
(``p`` < 0) answered with the old value and the node's reason.
"""

import asyncio
import base64
import json
import shutil
import socket
import struct
import subprocess
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from rosbags.typesys import Stores, get_typestore

from pms_ident.bag.definitions import message_definition

from ros_helpers import get_parameter

SETPOINT = 100.0  # [rad/s]
#: Samples to take: the PI (closed-loop double pole at -197 rad/s) has settled after 0.1 s.
SAMPLES = 300
SETTLED = 0.1  # [s] of sample time
GOOD_P = 0.02  # [V per rad/s]
BAD_P = -1.0  # out of the controller's range [0, 1e4]
JS = Path(__file__).resolve().parent / 'js'
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = 'sensor_msgs/msg/JointState'
#: The subprotocol foxglove-sdk servers speak: foxglove.websocket.v1's messages.
SUBPROTOCOL = 'foxglove.sdk.v1'


def free_port():
    """Return a TCP port nothing listens on now."""
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.fixture
def rig(launch, ros_node):
    """Run a lockstep velocity loop and the live node; yield the WebSocket URL."""
    gains = Path(get_package_share_directory('pms_controllers')) / 'config' / (
        'velocity_controller.yaml')
    launch('pms_controllers', 'velocity_controller', param_files=[gains],
           params={'setpoint': SETPOINT, 'sample_period': 0.001})
    ros_node.spin_until(lambda: ros_node.node.count_subscribers('/joint_states') >= 1,
                        message='the controller')
    launch('pms_driver', 'driver', params={'time_mode': 'lockstep', 'preset': 'ideal',
                                           'rate_hz': 1000.0})
    port = free_port()
    live = launch('pms_ident', 'live', params={'port': port})
    # it logs this once its server listens (a client that connects earlier is refused:
    # the JavaScript one does not retry, and a slow start-up failed it)
    ros_node.spin_until(lambda: f'serving ws://127.0.0.1:{port}' in live.log_path.read_text(),
                        timeout=60.0, message='the live view to listen')
    yield f'ws://127.0.0.1:{port}'
    assert live.poll() is None, live.log_path.read_text()


def settled_velocity(payloads):
    """Return the velocities of the joint_states payloads sampled after SETTLED."""
    messages = [TYPESTORE.deserialize_cdr(data, JOINT_STATE) for data in payloads]
    velocities = [m.velocity[0] for m in messages
                  if m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec > SETTLED]
    assert velocities, 'no sample after the loop settled'
    return velocities


def check_parameter_answers(answers, statuses, ros_node):
    """Check the good value was set and the bad one answered with the old and a reason."""
    name = '/velocity_controller.p'
    good = {p['name']: p for p in answers['good']}
    assert good[name]['value'] == pytest.approx(GOOD_P)
    assert good[name]['type'] == 'float64'
    assert {p['name']: p['value'] for p in answers['bad']}[name] == pytest.approx(GOOD_P)
    assert get_parameter(ros_node, 'velocity_controller', 'p') == pytest.approx(GOOD_P)
    refusals = [s for s in statuses if 'refused' in s['message']]
    assert refusals and 'out of range' in refusals[0]['message'], statuses
    assert refusals[0]['level'] == 1  # warning


@pytest.mark.skipif(shutil.which('node') is None or shutil.which('npm') is None,
                    reason='node and npm are needed for the Foxglove client library')
def test_foxglove_client_library_sees_the_loop_and_sets_a_gain(rig, ros_node):
    if not (JS / 'node_modules' / '@foxglove' / 'ws-protocol').is_dir():
        subprocess.run(['npm', 'ci', '--no-audit', '--no-fund'], cwd=JS, check=True,
                       capture_output=True, timeout=300)
    client = subprocess.run(
        ['node', 'live_client.js', rig, '/joint_states', str(SAMPLES),
         '/velocity_controller.p', str(GOOD_P), str(BAD_P)],
        cwd=JS, capture_output=True, text=True, timeout=120)
    events = [json.loads(line) for line in client.stdout.splitlines()]
    assert client.returncode == 0, client.stdout + client.stderr
    info = next(e['info'] for e in events if e['event'] == 'serverInfo')
    assert 'parameters' in info['capabilities']
    channel = next(e['channel'] for e in events if e['event'] == 'channel')
    assert (channel['encoding'], channel['schemaEncoding']) == ('cdr', 'ros2msg')
    assert channel['schema'] == message_definition(JOINT_STATE)
    payloads = [base64.b64decode(e['data']) for e in events if e['event'] == 'message']
    assert len(payloads) == SAMPLES
    assert settled_velocity(payloads)[-1] == pytest.approx(SETPOINT, rel=1e-3)
    answers = {e['id']: e['parameters'] for e in events if e['event'] == 'parameterValues'}
    statuses = [e for e in events if e['event'] == 'status']
    check_parameter_answers(answers, statuses, ros_node)


class Session:
    """A Foxglove WebSocket client written against the protocol spec (websockets)."""

    def __init__(self, connection):
        self.connection = connection
        self.channels = {}
        self.statuses = []
        self.removed = set()

    @classmethod
    async def open(cls, url):
        """Connect (the ``rig`` fixture yields once the server listens)."""
        import websockets
        return cls(await websockets.connect(url, subprotocols=[SUBPROTOCOL],
                                            compression=None))

    async def receive(self):
        """Return the next message; record advertisements and status messages."""
        message = await self.connection.recv()
        if isinstance(message, str):
            message = json.loads(message)
            if message['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in message['channels']})
            elif message['op'] == 'unadvertise':
                self.removed.update(message['channelIds'])
            elif message['op'] == 'status':
                self.statuses.append(message)
        return message

    async def until(self, predicate):
        """Receive until ``predicate(message)`` holds; return that message."""
        while True:
            message = await self.receive()
            if predicate(message):
                return message

    async def send(self, op, **fields):
        """Send a JSON message."""
        await self.connection.send(json.dumps({'op': op, **fields}))


async def python_session(url, ros_node):
    """Run the checks of the module docstring through :class:`Session`; return results."""
    session = await Session.open(url)
    info = await session.receive()
    assert info['op'] == 'serverInfo' and 'parameters' in info['capabilities']
    await session.until(lambda _: '/joint_states' in session.channels
                        and '/velocity_controller/state' in session.channels)
    subscribers = ros_node.node.count_subscribers
    assert subscribers('/joint_states') == 1  # the controller: nothing relayed unsubscribed
    channel = session.channels['/joint_states']
    await session.send('subscribe', subscriptions=[{'id': 7, 'channelId': channel['id']}])
    payloads = []
    while len(payloads) < SAMPLES:
        message = await session.receive()
        if isinstance(message, bytes) and message[0] == 1:  # Message Data
            subscription, _log_time = struct.unpack_from('<IQ', message, 1)
            assert subscription == 7
            payloads.append(message[13:])
    ros_node.spin_until(lambda: subscribers('/joint_states') == 2,
                        message='the live node to subscribe joint_states')
    await session.send('unsubscribe', subscriptionIds=[7])
    await session.send('setParameters', id='good',
                       parameters=[{'name': '/velocity_controller.p', 'value': GOOD_P}])
    answers = {}
    for request in ('good', 'bad'):
        answer = await session.until(lambda m: isinstance(m, dict)
                                     and m['op'] == 'parameterValues' and m['id'] == request)
        answers[request] = answer['parameters']
        if request == 'good':
            await session.send('setParameters', id='bad', parameters=[
                {'name': '/velocity_controller.p', 'value': BAD_P}])
    await session.connection.close()
    return channel, payloads, answers, session.statuses


def test_python_client_sees_the_loop_and_sets_a_gain(rig, ros_node):
    subscribers = ros_node.node.count_subscribers
    channel, payloads, answers, statuses = asyncio.run(
        asyncio.wait_for(python_session(rig, ros_node), 120.0))
    assert channel['schema'] == message_definition(JOINT_STATE)
    assert settled_velocity(payloads)[-1] == pytest.approx(SETPOINT, rel=1e-3)
    check_parameter_answers(answers, statuses, ros_node)
    # relayed only while subscribed: the live node's subscription is gone again
    ros_node.spin_until(lambda: subscribers('/joint_states') == 1,
                        message='the live node to unsubscribe joint_states')
