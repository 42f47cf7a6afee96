"""A serial bridge emulator process for tests: started from the source tree, stopped by PID.

The emulator's first stdout lines say it is ready (device, link, control socket,
scheduling), and each control command is answered once it has taken effect, so nothing
waits by sleeping.
"""

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pms_driver
import pms_sim
from pms_driver.serial_emulator import send_control

__all__ = ['Emulator']


class Emulator:
    """A running emulator process: its link (the port), control socket and stdout."""

    def __init__(self, tmp_path, *args):
        self.link = tmp_path / 'bridge'
        self.control_path = tmp_path / 'control.sock'
        paths = [str(Path(module.__file__).parents[1]) for module in (pms_driver, pms_sim)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            paths + [p for p in [os.environ.get('PYTHONPATH')] if p]))
        self.stderr = open(tmp_path / 'emulator.stderr', 'w+')
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'pms_driver.serial_emulator', '--link', str(self.link),
             '--control', str(self.control_path), *args],
            stdout=subprocess.PIPE, stderr=self.stderr, env=env)
        self._output = b''
        try:
            first = self.readline(timeout=30.0)
            assert first.startswith('serial_emulator: listening on /dev/'), first + self.errors()
            self.device = first.rsplit(' ', 1)[1]
            assert self.readline(timeout=5.0) == \
                f'serial_emulator: link {self.link} -> {self.device}'
            assert self.readline(timeout=5.0).startswith('serial_emulator: control socket')
            assert self.readline(timeout=5.0).startswith('serial_emulator: scheduling: ')
        except BaseException:
            self.stop()  # never leave a half-started emulator running
            raise

    def readline(self, *, timeout):
        """Return the next stdout line, waiting at most ``timeout`` [s] for it."""
        deadline = time.monotonic() + timeout
        fd = self.process.stdout.fileno()
        while b'\n' not in self._output:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(fd, 4096) if ready else b''
            assert chunk, f'no line from the emulator within {timeout} s: {self.errors()}'
            self._output += chunk
        line, self._output = self._output.split(b'\n', 1)
        return line.decode()

    def errors(self):
        self.stderr.seek(0)
        return self.stderr.read()

    def control(self, line):
        reply = send_control(self.control_path, line)
        assert reply.startswith('ok'), reply
        return reply

    def status(self):
        reply = self.control('status')
        return dict(item.split('=', 1) for item in reply.split()[1:])

    def stop(self, sig=signal.SIGINT):
        """Stop by PID: the signal, then SIGKILL if it has not exited in 5 s."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process.stdout.close()
        self.stderr.close()
        return self.process.returncode
