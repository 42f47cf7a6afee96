"""A serial bridge on a pseudo-terminal, backed by the virtual PMS.

Run it as ``ros2 run pms_driver serial_emulator``. It speaks docs/serial_protocol.md
exactly as the bridge firmware does, so the ``serial`` backend can be run, and its fault
handling tested, without hardware. Like a real rig the plant runs on its own real-time
clock: the simulator advances by the elapsed wall-clock time (in steps of
``--sample-time``), whether or not the host asks for samples; a REQUEST latches the state
at the instant it is read and a COMMAND changes the DAC at that instant.
The preset's ``computation_delay`` is left out: the host's delay is real here. Hardware
answers on time whatever the host's load; ``--realtime-priority 60`` (above the driver's
timing thread) puts the emulator on SCHED_FIFO to come close, where the system permits it.
It is off by default: simulating at 10 kHz takes some 40 % of a core, and at that priority
the rest of a 2-core machine (a lab's analysis, its recorder) slows down. The emulator
prints how it runs.

Faults are injected on the command line (``--inject``, ``--*-rate``) or at runtime through
a line-based UNIX socket (``--control``, printed at start), e.g.
``echo 'drop 3' | socat - UNIX-CONNECT:/tmp/pms.sock``. Commands:

    garbage N       send N random bytes before the next frame
    corrupt N       flip one bit in each of the next N frames (their CRC fails)
    drop N          do not send the next N frames (their sequence numbers are used up)
    stall MS        stop reading and answering for MS ms (the motor keeps turning)
    disconnect MS   close the pty (the port vanishes), open a new one after MS ms and
                    point ``--link`` at it
    rate KIND P     garbage, corrupt or drop each frame with probability P
    status          counters and the commands received since the last connection
    help            this list

Each command is answered by one line, 'ok ...' or 'error: ...', once it has taken effect.
The core (:class:`EmulatedRig`, :class:`Bridge`, :class:`FaultInjector`) is ROS-free and
I/O-free; :class:`PtyEmulator` adds the pty, the link, the control socket and signals.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import random
import select
import signal
import socket
import sys
import tempfile
import time
import tty
from pathlib import Path
from typing import TextIO

from pms_driver.scheduling import raise_priority
from pms_driver.serial_protocol import (HEADER_SIZE, PROTOCOL_VERSION, BridgeSample, Command,
                                        Counters, Decoder, GetCounters, Hello, HelloAck,
                                        Message, Request, Status, Zero, encode)
from pms_sim.errors import ParameterError
from pms_sim.parameters import PRESETS, SimulatorParameters, preset
from pms_sim.simulator import MotorSimulator

__all__ = ['EMULATOR_BOARD_ID', 'EmulatedRig', 'Bridge', 'FaultInjector', 'PtyEmulator',
           'send_control', 'main']

#: board id the emulator reports in HELLO_ACK
EMULATOR_BOARD_ID = 0xE001
_TWO_PI = 2.0 * math.pi
_TACH_LIMIT = 32767
#: the loop wakes at least this often to keep the plant's clock moving [s]
_HOUSEKEEPING = 0.005
#: most random bytes one ``rate garbage`` burst inserts
_GARBAGE_BURST = 16


class EmulatedRig:
    """The PMS as the bridge sees it: a MotorSimulator run by real elapsed time.

    Parameters
    ----------
    params : SimulatorParameters
        Plant and effects (``computation_delay`` is ignored: the host's delay is real).
    sample_time : float
        Simulation step [s]; the resolution of the plant's clock.
    seed : int
        Tachometer noise seed.
    counts_per_rev : int
        Emulated encoder, counts per revolution.
    tach_counts_per_rad_s : float
        Emulated tachometer ADC counts per rad/s.
    dac_volts_per_code : float
        Emulated DAC step [V].
    dac_code_limit : int
        The DAC accepts codes in [-limit, +limit].
    start : float
        Time (``time.monotonic()``) of the plant's t = 0 [s].
    """

    def __init__(self, params: SimulatorParameters, *, sample_time: float, seed: int,
                 counts_per_rev: int, tach_counts_per_rad_s: float, dac_volts_per_code: float,
                 dac_code_limit: int, start: float) -> None:
        for label, value in (('counts_per_rev', counts_per_rev),
                             ('dac_code_limit', dac_code_limit)):
            if not 0 < value <= 0xFFFF:
                raise ValueError(f'{label} must be in 1 .. 65535, got {value}')
        for label, value in (('tach_counts_per_rad_s', tach_counts_per_rad_s),
                             ('dac_volts_per_code', dac_volts_per_code)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{label} must be positive, got {value}')
        self._sim = MotorSimulator(params.replace(computation_delay=0.0),
                                   sample_time=sample_time, seed=seed)
        self.counts_per_rev = counts_per_rev
        self.tach_counts_per_rad_s = tach_counts_per_rad_s
        self.dac_volts_per_code = dac_volts_per_code
        self.dac_code_limit = dac_code_limit
        self._start = start
        self._steps = 0
        self._zero = 0
        self.dac_code = 0

    def advance_to(self, now: float) -> None:
        """Run the plant up to ``now`` [s, monotonic], holding the DAC."""
        target = int((now - self._start) / self._sim.sample_time + 1e-9)  # not 0.99999 steps
        voltage = self.dac_code * self.dac_volts_per_code
        step = self._sim.step
        for _ in range(target - self._steps):
            step(voltage)
        self._steps = max(self._steps, target)

    def write_dac(self, code: int, now: float) -> bool:
        """Hold ``code`` from ``now`` on; return True when it had to be clamped."""
        self.advance_to(now)
        limit = self.dac_code_limit
        self.dac_code = min(max(code, -limit), limit)
        return self.dac_code != code

    def zero(self, now: float) -> None:
        """Make the encoder count 0 at ``now``."""
        self.advance_to(now)
        self._zero = self._raw_count()

    def latch(self, now: float) -> tuple[int, int, int, bool]:
        """Return (timestamp [us], encoder count, tach ADC, tach over range) at ``now``."""
        self.advance_to(now)
        count = self._raw_count() - self._zero
        count = (count + 0x80000000) % 0x100000000 - 0x80000000
        tach = round(self._sim.last_sample.velocity * self.tach_counts_per_rad_s)
        clipped = min(max(tach, -_TACH_LIMIT), _TACH_LIMIT)
        stamp = round(self._steps * self._sim.sample_time * 1e6) & 0xFFFFFFFF
        return stamp, count, clipped, clipped != tach

    def _raw_count(self) -> int:
        theta = self._sim.true_state[0]
        return math.floor(theta * self.counts_per_rev / _TWO_PI)


class Bridge:
    """The bridge firmware's protocol logic: host bytes in, bridge frames out.

    Parameters
    ----------
    rig : EmulatedRig
        The hardware it reads and drives.
    board_id : int
        Reported in HELLO_ACK.
    watchdog : float
        Drive 0 V when no valid host frame came for this long [s]; 0 disables.
    """

    def __init__(self, rig: EmulatedRig, *, board_id: int = EMULATOR_BOARD_ID,
                 watchdog: float = 0.25) -> None:
        self.rig = rig
        self.board_id = board_id
        self.watchdog = watchdog
        self.decoder = Decoder()
        self.watchdog_trips = 0
        self._seq = 0
        self._status = 0
        self._errors_reported = 0
        self._last_host_frame = 0.0
        #: DAC codes commanded since the host connected (for tests and ``status``)
        self.commands: list[int] = []

    def connect(self, now: float) -> None:
        """Start a new host connection at ``now``: forget partial frames and statistics."""
        self.decoder.reset()
        self._last_host_frame = now
        self.commands = []

    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Handle host bytes that arrived at ``now``; return the frames to send back."""
        replies = []
        for received in self.decoder.feed(data):
            self._last_host_frame = now
            reply = self._handle(received.seq, received.message, now)
            if reply is not None:
                replies.append(encode(reply, seq=self._next_seq()))
        return replies

    def poll(self, now: float) -> None:
        """Run the watchdog at ``now``."""
        if self.watchdog and now - self._last_host_frame > self.watchdog and self.rig.dac_code:
            self.rig.write_dac(0, now)
            self._status |= Status.WATCHDOG
            self.watchdog_trips += 1

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (seq + 1) & 0xFFFF
        return seq

    def _handle(self, seq: int, message: Message, now: float) -> Message | None:
        rig = self.rig
        if isinstance(message, Command):
            self.commands.append(message.dac_code)
            self._status &= ~(Status.DAC_CLAMPED | Status.WATCHDOG)
            if rig.write_dac(message.dac_code, now):
                self._status |= Status.DAC_CLAMPED
            return None
        if isinstance(message, Request):
            return self._sample(seq, now)
        if isinstance(message, Zero):
            rig.zero(now)
            return self._sample(seq, now)
        if isinstance(message, Hello):
            rig.write_dac(0, now)  # a new session starts at rest
            self._status = 0
            return HelloAck(PROTOCOL_VERSION, self.board_id, rig.counts_per_rev,
                            rig.tach_counts_per_rad_s, rig.dac_volts_per_code,
                            rig.dac_code_limit)
        if isinstance(message, GetCounters):
            c = self.decoder.counters
            return Counters(seq, c.frames, c.crc_errors + c.bad_lengths, c.garbage_bytes,
                            c.dropped, c.malformed, self.watchdog_trips)
        self.decoder.counters.malformed += 1  # a bridge-to-host frame sent to the bridge
        return None

    def _sample(self, seq: int, now: float) -> BridgeSample:
        stamp, count, tach, over = self.rig.latch(now)
        c = self.decoder.counters
        errors = c.crc_errors + c.bad_lengths + c.garbage_bytes + c.dropped + c.malformed
        status = self._status | (Status.TACH_OVERRANGE if over else 0)
        if errors != self._errors_reported:
            status |= Status.RX_ERRORS
            self._errors_reported = errors
        return BridgeSample(seq, stamp, count, tach, self.rig.dac_code, status)


class FaultInjector:
    """Faults applied to the bridge's outgoing frames, armed by control commands.

    Parameters
    ----------
    seed : int
        Seed of the garbage bytes, corrupted bits and random faults.
    """

    KINDS = ('garbage', 'corrupt', 'drop')

    def __init__(self, *, seed: int = 0) -> None:
        self._rng = random.Random(seed)
        self.pending = dict.fromkeys(self.KINDS, 0)
        self.rates = dict.fromkeys(self.KINDS, 0.0)
        self.injected = {'garbage_bytes': 0, 'corrupted': 0, 'dropped': 0, 'stalls': 0}
        self.stall_until = 0.0

    def command(self, words: list[str], now: float) -> str:
        """Arm the fault ``words`` (e.g. ['drop', '3']) at ``now``; return the reply.

        Raises
        ------
        ValueError
            Unknown command or bad argument; the message says which.
        """
        verb, args = words[0], words[1:]
        if verb in self.KINDS:
            count = _argument(args, int, 'a count')
            if count < 0:
                raise ValueError(f'{verb} needs a count >= 0')
            self.pending[verb] += count
            return f'ok {verb} {self.pending[verb]} pending'
        if verb == 'stall':
            ms = _argument(args, float, 'a duration in ms')
            if not 0.0 <= ms <= 60e3:
                raise ValueError('stall needs a duration in 0 .. 60000 ms')
            self.stall_until = now + ms * 1e-3
            self.injected['stalls'] += 1
            return f'ok stalled for {ms:g} ms'
        if verb == 'rate':
            if len(args) != 2 or args[0] not in self.KINDS:
                raise ValueError(f'usage: rate {"|".join(self.KINDS)} P')
            probability = _argument(args[1:], float, 'a probability')
            if not 0.0 <= probability <= 1.0:
                raise ValueError('rate needs a probability in 0 .. 1')
            self.rates[args[0]] = probability
            return f'ok rate {args[0]} {probability:g}'
        raise ValueError(f'unknown command {verb!r}; try help')

    def stalled(self, now: float) -> bool:
        """Return True while a stall lasts."""
        return now < self.stall_until

    def outgoing(self, frame: bytes) -> bytes:
        """Return what goes on the wire for ``frame``: nothing, or a damaged frame."""
        if self._fires('drop'):
            self.injected['dropped'] += 1
            return b''
        data = bytearray(frame)
        if self._fires('corrupt'):
            data[self._rng.randrange(HEADER_SIZE, len(data))] ^= 1 << self._rng.randrange(8)
            self.injected['corrupted'] += 1
        garbage = b''
        if self.pending['garbage']:
            garbage, self.pending['garbage'] = self._rng.randbytes(self.pending['garbage']), 0
        elif self.rates['garbage'] and self._rng.random() < self.rates['garbage']:
            garbage = self._rng.randbytes(self._rng.randint(1, _GARBAGE_BURST))
        self.injected['garbage_bytes'] += len(garbage)
        return garbage + bytes(data)

    def _fires(self, kind: str) -> bool:
        if self.pending[kind]:
            self.pending[kind] -= 1
            return True
        return bool(self.rates[kind]) and self._rng.random() < self.rates[kind]


def _argument(args: list[str], kind: type, what: str) -> float:
    if len(args) != 1:
        raise ValueError(f'expected {what}')
    try:
        return kind(args[0])
    except ValueError:
        raise ValueError(f'expected {what}, got {args[0]!r}') from None


class PtyEmulator:
    """The I/O around a :class:`Bridge`: pty, stable link, control socket, clean exit.

    Parameters
    ----------
    bridge : Bridge
        The protocol logic.
    faults : FaultInjector
        Faults applied to outgoing frames.
    link : Path or None
        Symbolic link kept pointing at the current pty (the port the host opens).
    control : Path
        UNIX socket path for control commands.
    out : TextIO
        Where the status lines go (stdout).
    """

    def __init__(self, bridge: Bridge, faults: FaultInjector, *, link: Path | None,
                 control: Path, out: TextIO) -> None:
        self.bridge = bridge
        self.faults = faults
        self._link = link
        self._control_path = control
        self._out = out
        self._master: int | None = None
        self._slave: int | None = None
        self.device = ''
        self._reconnect_at: float | None = None
        self._listener: socket.socket | None = None
        self._clients: dict[socket.socket, bytearray] = {}
        self.connections = 0
        self.counters = {'tx_frames': 0, 'tx_overflows': 0}
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._stop = False

    def start(self) -> None:
        """Open the pty, the link and the control socket, then print where they are."""
        self._open_pty()
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._control_path.unlink()
        except FileNotFoundError:
            pass
        listener.bind(str(self._control_path))
        listener.listen()
        listener.setblocking(False)
        self._listener = listener
        self.say(f'listening on {self.device}')
        if self._link is not None:
            self.say(f'link {self._link} -> {self.device}')
        self.say(f'control socket {self._control_path}')

    def stop_on_signals(self) -> None:
        """Make SIGINT and SIGTERM end :meth:`run` cleanly."""
        signal.set_wakeup_fd(self._wake_w)
        for number in (signal.SIGINT, signal.SIGTERM):
            signal.signal(number, self._on_signal)

    def _on_signal(self, number: int, frame: object) -> None:
        self._stop = True

    def run(self) -> None:
        """Serve until a signal arrives."""
        while not self._stop:
            now = time.monotonic()
            stalled = self.faults.stalled(now)
            timeout = _HOUSEKEEPING
            if stalled:
                timeout = min(timeout, self.faults.stall_until - now)
            if self._reconnect_at is not None:
                timeout = min(timeout, self._reconnect_at - now)
            watched = [self._wake_r, self._listener, *self._clients]
            if self._master is not None and not stalled:
                watched.append(self._master)
            readable, _, _ = select.select(watched, [], [], max(timeout, 0.0))
            now = time.monotonic()
            self.bridge.rig.advance_to(now)
            if self._master in readable:
                self._serve_host(now)
            if not self.faults.stalled(now):
                self.bridge.poll(now)
            if self._wake_r in readable:
                os.read(self._wake_r, 64)
            if self._listener in readable:
                self._accept()
            for client in [c for c in self._clients if c in readable]:
                self._serve_client(client, now)
            if self._reconnect_at is not None and now >= self._reconnect_at:
                self._reconnect_at = None
                self._open_pty()
                self.say(f'listening on {self.device}')

    def close(self) -> None:
        """Release the pty, the link and the socket."""
        self._close_pty()
        for client in list(self._clients):
            client.close()
        self._clients.clear()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            try:
                self._control_path.unlink()
            except FileNotFoundError:
                pass
        signal.set_wakeup_fd(-1)
        os.close(self._wake_r)
        os.close(self._wake_w)

    # -- the host side ----------------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # raw from the start, before the host configures it
        os.set_blocking(master, False)
        # the emulator keeps the slave open too, so the master never reads EIO between hosts
        self._master, self._slave = master, slave
        self.device = os.ttyname(slave)
        self.connections += 1
        self.bridge.connect(time.monotonic())
        if self._link is not None:
            temporary = self._link.with_name(f'{self._link.name}.{os.getpid()}.tmp')
            temporary.unlink(missing_ok=True)
            temporary.symlink_to(self.device)
            temporary.replace(self._link)

    def _close_pty(self) -> None:
        if self._master is None:
            return
        if self._link is not None and self._link.is_symlink() and \
                os.readlink(self._link) == self.device:
            self._link.unlink()
        os.close(self._master)
        os.close(self._slave)
        self._master = self._slave = None

    def _serve_host(self, now: float) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        for frame in self.bridge.receive(data, now):
            self._transmit(self.faults.outgoing(frame))

    def _transmit(self, data: bytes) -> None:
        if not data:
            return
        self.counters['tx_frames'] += 1
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        if written < len(data):
            self.counters['tx_overflows'] += 1  # the host is not reading: bytes are lost

    # -- the control socket -----------------------------------------------------------------

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except BlockingIOError:
            return
        client.setblocking(False)
        self._clients[client] = bytearray()

    def _serve_client(self, client: socket.socket, now: float) -> None:
        try:
            data = client.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b''
        if not data:
            del self._clients[client]
            client.close()
            return
        buffer = self._clients[client]
        buffer.extend(data)
        while b'\n' in buffer:
            line, _, rest = bytes(buffer).partition(b'\n')
            buffer[:] = rest
            reply = self.control(line.decode('utf-8', 'replace'), now)
            try:
                client.sendall(reply.encode() + b'\n')
            except OSError:
                pass  # the client went away; the command has still been applied

    def control(self, line: str, now: float) -> str:
        """Execute one control command at ``now``; return the one-line reply."""
        words = line.split()
        if not words:
            return 'error: empty command; try help'
        verb = words[0]
        try:
            if verb == 'help':
                return 'ok commands: ' + '; '.join(_COMMANDS)
            if verb == 'status':
                return 'ok ' + ' '.join(f'{key}={value}' for key, value in self.status().items())
            if verb == 'disconnect':
                return self._disconnect(_argument(words[1:], float, 'a duration in ms'), now)
            return self.faults.command(words, now)
        except ValueError as error:
            return f'error: {error}'

    def _disconnect(self, ms: float, now: float) -> str:
        if self._master is None:
            raise ValueError('already disconnected')
        if not 0.0 <= ms <= 60e3:
            raise ValueError('disconnect needs a duration in 0 .. 60000 ms')
        self._close_pty()
        self._reconnect_at = now + ms * 1e-3
        self.say('disconnected')
        return f'ok disconnected for {ms:g} ms'

    def status(self) -> dict[str, object]:
        """Counters and the state of the current connection."""
        bridge, decoder = self.bridge, self.bridge.decoder.counters
        commands = bridge.commands
        return {
            'device': self.device if self._master is not None else '-',
            'connections': self.connections,
            'dac_code': bridge.rig.dac_code,
            'commands': len(commands),
            'nonzero_commands': sum(1 for code in commands if code),
            'first_command': commands[0] if commands else '-',
            'rx_frames': decoder.frames, 'rx_crc_errors': decoder.crc_errors,
            'rx_garbage_bytes': decoder.garbage_bytes, 'rx_dropped': decoder.dropped,
            'watchdog_trips': bridge.watchdog_trips,
            **self.counters, **self.faults.injected,
        }

    def say(self, text: str) -> None:
        """Print one line of the emulator's output (prefixed with its name)."""
        print(f'serial_emulator: {text}', file=self._out, flush=True)


_COMMANDS = ('garbage N', 'corrupt N', 'drop N', 'stall MS', 'disconnect MS',
             'rate garbage|corrupt|drop P', 'status', 'help')


def send_control(path: str | os.PathLike, line: str, *, timeout: float = 5.0) -> str:
    """Send one control command to a running emulator and return its reply line.

    Parameters
    ----------
    path : str or os.PathLike
        The emulator's control socket.
    line : str
        The command, e.g. 'drop 3'.
    timeout : float
        Longest wait for the reply [s].
    """
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as client:
        client.settimeout(timeout)
        client.connect(os.fspath(path))
        client.sendall(line.encode() + b'\n')
        reply = bytearray()
        while not reply.endswith(b'\n'):
            chunk = client.recv(4096)
            if not chunk:
                break
            reply.extend(chunk)
    return reply.decode().strip()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='serial_emulator', description=__doc__.split('\n\n')[0].replace('\n', ' '),
        epilog='Runtime commands on the control socket: ' + '; '.join(_COMMANDS))
    parser.add_argument('--preset', default='virtual_pms', choices=sorted(PRESETS),
                        help='simulated plant (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the tachometer noise and of random faults')
    parser.add_argument('--sample-time', type=float, default=1e-4, metavar='S',
                        help='simulation step of the plant [s] (default: %(default)s)')
    parser.add_argument('--cpr', type=int, default=2048,
                        help='encoder counts per revolution (default: %(default)s)')
    parser.add_argument('--tach-scale', type=float, default=50.0, metavar='COUNTS',
                        help='tachometer ADC counts per rad/s (default: %(default)s)')
    parser.add_argument('--dac-full-scale', type=float, default=2.5, metavar='V',
                        help='DAC output at the largest code [V] (default: %(default)s)')
    parser.add_argument('--dac-code-limit', type=int, default=2047, metavar='CODE',
                        help='DAC codes span -CODE .. +CODE (default: %(default)s, 12 bits)')
    parser.add_argument('--watchdog', type=float, default=0.25, metavar='S',
                        help='0 V after this long without a host frame [s]; 0: off '
                             '(default: %(default)s)')
    parser.add_argument('--realtime-priority', type=int, default=0, metavar='N',
                        help='SCHED_FIFO priority of the emulator where the system permits '
                        "it, e.g. 60 (above the driver's 50) to answer on time as hardware "
                        'does; it simulates at 10 kHz, some 40 %% of a core, so 0 = normal '
                        'scheduling by default (default: %(default)s)')
    parser.add_argument('--link', type=Path, metavar='PATH',
                        help='keep this symbolic link pointing at the current pty')
    parser.add_argument('--control', type=Path, metavar='PATH',
                        help='control socket (default: serial_emulator-PID.sock in the '
                             'temporary directory)')
    parser.add_argument('--inject', action='append', default=[], metavar='COMMAND',
                        help='a fault command (garbage, corrupt, drop, stall, rate) armed at '
                             "start, e.g. 'drop 2' (repeatable)")
    for kind in FaultInjector.KINDS:
        parser.add_argument(f'--{kind}-rate', type=float, default=0.0, metavar='P',
                            help=f'{kind} each frame with probability P')
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the emulator until SIGINT or SIGTERM; return the exit status."""
    args = _parser().parse_args(argv)
    start = time.monotonic()
    try:
        if not (math.isfinite(args.sample_time) and args.sample_time > 0.0):
            raise ValueError(f'--sample-time must be positive [s], got {args.sample_time}')
        if args.dac_code_limit <= 0:
            raise ValueError(f'--dac-code-limit must be positive, got {args.dac_code_limit}')
        if not 0 <= args.realtime_priority <= 99:
            raise ValueError(f'--realtime-priority must be 0-99, got {args.realtime_priority}')
        rig = EmulatedRig(preset(args.preset), sample_time=args.sample_time, seed=args.seed,
                          counts_per_rev=args.cpr, tach_counts_per_rad_s=args.tach_scale,
                          dac_volts_per_code=args.dac_full_scale / args.dac_code_limit,
                          dac_code_limit=args.dac_code_limit, start=start)
        faults = FaultInjector(seed=args.seed)
        for kind in FaultInjector.KINDS:
            rate = getattr(args, f'{kind}_rate')
            faults.command(['rate', kind, str(rate)], start)
        for line in args.inject:
            faults.command(line.split(), start)
    except (ValueError, ParameterError) as error:
        print(f'serial_emulator: error: {error}', file=sys.stderr)
        return 2
    control = args.control or Path(tempfile.gettempdir()) / f'serial_emulator-{os.getpid()}.sock'
    emulator = PtyEmulator(Bridge(rig, watchdog=args.watchdog), faults, link=args.link,
                           control=control, out=sys.stdout)
    emulator.stop_on_signals()
    scheduling = raise_priority(args.realtime_priority, whole_process=True)
    try:
        emulator.start()
        emulator.say(f'scheduling: {scheduling}')
        emulator.run()
    except OSError as error:
        if error.errno == errno.EPIPE:
            return 0  # stdout closed by whoever started us
        print(f'serial_emulator: error: {error}', file=sys.stderr)
        return 1
    finally:
        emulator.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
