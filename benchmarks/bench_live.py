"""What the live view costs the realtime driver at 1 kHz (not a test).

Runs the realtime driver (sim backend, 1 kHz) for ``--seconds`` in each of:

- ``no client``: ``pms_ident live`` running, no WebSocket client (nothing is relayed);
- ``client``: a WebSocket client subscribed to joint_states and the velocity channel
  reading everything (the relay runs at 1 kHz);
- ``slow client``: a client subscribed that never reads (its TCP window fills, the SDK
  drops for it).

and prints for each the driver's tick jitter (|stamp interval - period|, p50/p99/max from
the joint_states stamps), its overrun count (from its /diagnostics status), the messages the
client got and the relay's dropped count (the live node's /diagnostics status). The figures
to compare are the ratios of p99 and overruns to the ``no client`` run of the same call.

Run: ``.venv/bin/python benchmarks/bench_live.py`` after ``make setup``.
"""

import argparse
import asyncio
import json
import socket
import subprocess
import threading
import time

import numpy as np

from bench_driver import _driver, _env, _probe, _stop


def _free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _live(domain, port):
    from pms_driver.processes import executable_path, ros_arguments
    return subprocess.Popen([str(executable_path('pms_ident', 'live')),
                             *ros_arguments(parameters={'port': port})], env=_env(domain),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class Client(threading.Thread):
    """A WebSocket client subscribing to joint_states; ``read=False`` never reads data."""

    def __init__(self, port, *, read):
        super().__init__(daemon=True)
        self.port, self.read, self.received, self.stop = port, read, 0, threading.Event()

    def run(self):
        asyncio.run(self._session())

    async def _session(self):
        import websockets
        while not self.stop.is_set():
            try:
                ws = await websockets.connect(f'ws://127.0.0.1:{self.port}', compression=None,
                                              subprotocols=['foxglove.sdk.v1'], max_queue=4)
                break
            except OSError:
                await asyncio.sleep(0.1)
        subscribed = False
        while not self.stop.is_set():
            try:
                message = await asyncio.wait_for(ws.recv(), 0.2)
            except asyncio.TimeoutError:
                continue
            if isinstance(message, bytes):
                self.received += 1
                continue
            message = json.loads(message)
            if message['op'] == 'advertise' and not subscribed:
                ids = [c['id'] for c in message['channels'] if c['topic'] == '/joint_states']
                if ids:
                    await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                        {'id': 1, 'channelId': ids[0]}]}))
                    subscribed = True
                    if not self.read:
                        while not self.stop.is_set():
                            await asyncio.sleep(0.2)
        await ws.close()


def run(domain, mode, seconds):
    """Return jitter p50, p99, max [us], overruns, client messages, relay drops."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from pms_driver import interface
    port = _free_port()
    live = _live(domain, port)
    client = Client(port, read=mode == 'client') if mode != 'no client' else None
    if client:
        client.start()
    driver = _driver(domain, {'time_mode': 'realtime', 'rate_hz': 1000.0})
    try:
        rclpy, context, node, executor = _probe(domain, 'events')
        stamps, counts = [], {'overruns': '?', 'dropped': '0'}

        def on_sample(msg):
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

        def on_diagnostics(msg):
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name == interface.diagnostic_name():
                    counts['overruns'] = values.get('overruns', '?')
                elif status.name.endswith(': relay'):
                    counts['dropped'] = values.get('/joint_states dropped', '0')

        node.create_subscription(JointState, interface.JOINT_STATES, on_sample,
                                 interface.SAMPLE_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        needed = int(seconds * 1000) + 100
        while len(stamps) < needed:
            executor.spin_once(timeout_sec=1.0)
        deadline = time.monotonic() + 1.5  # one more diagnostics period
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        deviation = np.abs(np.diff(stamps[100:]) - 1e-3) * 1e6
        node.destroy_node()
        rclpy.shutdown(context=context)
        return (np.percentile(deviation, 50), np.percentile(deviation, 99), deviation.max(),
                counts['overruns'], client.received if client else 0, counts['dropped'])
    finally:
        _stop(driver)
        if client:
            client.stop.set()
            client.join(5)
        _stop(live)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--domain', type=int, default=231)
    args = parser.parse_args()
    results = {mode: run(args.domain, mode, args.seconds)
               for mode in ('no client', 'client', 'slow client')}
    floor = results['no client'][1]
    for mode, (p50, p99, worst, overruns, received, dropped) in results.items():
        print(f'{mode:12s}: |interval - period| p50 {p50:.0f} us, p99 {p99:.0f} us '
              f'(x{p99 / floor:.2f} of no client), max {worst:.0f} us; driver overruns '
              f'{overruns}; client got {received} messages; relay dropped {dropped}')


if __name__ == '__main__':
    main()
