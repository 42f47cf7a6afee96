"""Start installed ROS executables as processes and always stop them (ROS-free).

What ``ros2 run PKG EXE --ros-args ...`` does, for machines without the ros2 CLI: find
``<prefix>/lib/PKG/EXE`` through the ament index, run it, and stop it with SIGINT, then
SIGKILL after a timeout. Used by the lab orchestration (pms_ident.lab) and by the system
tests of every package (the root conftest.py and test/).

It stays in pms_driver, the package every other one already depends on: the driver's own
system tests start processes with it and must not depend on pms_ident; it has no ROS
dependency of its own (only the ament index).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

__all__ = ['executable_path', 'ros_arguments', 'reserve_domain', 'NodeProcess', 'stop_all']


def executable_path(package: str, executable: str) -> Path:
    """Return where ``ros2 run package executable`` would find the program.

    Raises
    ------
    FileNotFoundError
        The package is not in the ament index (AMENT_PREFIX_PATH) or lacks the executable.
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, OSError, EnvironmentError) as error:
        raise FileNotFoundError(f'package {package!r} not found in the ament index '
                                f'(is AMENT_PREFIX_PATH set? {error})') from None
    path = Path(prefix) / 'lib' / package / executable
    if not os.access(path, os.X_OK):
        raise FileNotFoundError(f'package {package!r} has no executable {executable!r} '
                                f'at {path}')
    return path


@contextlib.contextmanager
def reserve_domain(*, first: int = 1, last: int = 100):
    """Hold a ROS_DOMAIN_ID in [first, last] that no other holder on this machine has.

    Each domain has a lock file in the temporary directory; the lock is released when the
    context ends (or the process dies), so concurrent test runs and lab runs never share a
    domain.

    Yields
    ------
    int
        The domain id.
    """
    for domain in range(first, last + 1):
        handle = open(Path(tempfile.gettempdir()) / f'pms-ros-domain-{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            handle.close()
        return
    raise RuntimeError(f'no free ROS domain id between {first} and {last}')


def _parameter_text(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_parameter_text(v) for v in value) + ']'
    return str(value)


def ros_arguments(*, parameters: Mapping[str, Any] | None = None,
                  remappings: Mapping[str, str] | None = None,
                  parameter_files: Sequence[str | Path] = (),
                  log_level: str | None = None) -> list[str]:
    """Return ``--ros-args`` arguments: ``-p name:=value``, ``--params-file``, ``-r a:=b``.

    Floats keep their type (``1.0`` stays a double), so typed parameters are accepted.
    """
    args = ['--ros-args']
    for path in parameter_files:
        args += ['--params-file', str(path)]
    for name, value in (parameters or {}).items():
        args += ['-p', f'{name}:={_parameter_text(value)}']
    for source, target in (remappings or {}).items():
        args += ['-r', f'{source}:={target}']
    if log_level:
        args += ['--log-level', log_level]
    return args


class NodeProcess:
    """One running executable; stopping it is guaranteed by :meth:`stop` / the context manager.

    Parameters
    ----------
    package, executable : str
        What to run, as for ``ros2 run``.
    arguments : sequence of str
        Its command line (e.g. from :func:`ros_arguments`).
    env : mapping, optional
        Environment (default: this process's).
    log_path : path, optional
        File that receives stdout and stderr (default: inherited).
    cwd : path, optional
        Working directory (default: this process's).
    """

    def __init__(self, package: str, executable: str, arguments: Sequence[str] = (), *,
                 env: Mapping[str, str] | None = None, log_path: str | Path | None = None,
                 stdout: int | None = None, cwd: str | Path | None = None) -> None:
        self.name = f'{package}/{executable}'
        command = [str(executable_path(package, executable)), *arguments]
        self._log = open(log_path, 'ab') if log_path is not None else None
        out = self._log if self._log is not None else stdout
        self.process = subprocess.Popen(
            command, env=dict(env) if env is not None else None, stdout=out,
            stderr=subprocess.STDOUT if out is not None else None, stdin=subprocess.DEVNULL,
            cwd=cwd)
        self._interrupted = False

    @property
    def pid(self) -> int:
        """Process id."""
        return self.process.pid

    def poll(self) -> int | None:
        """Exit code, or None while running."""
        return self.process.poll()

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the process to end by itself; return its exit code."""
        return self.process.wait(timeout=timeout)

    def interrupt(self) -> None:
        """SIGINT now, once, without waiting (:meth:`stop` then waits for the exit)."""
        if self.process.poll() is None and not self._interrupted:
            self.process.send_signal(signal.SIGINT)
            self._interrupted = True

    def stop(self, *, timeout: float = 10.0) -> int:
        """SIGINT (unless :meth:`interrupt` sent it), then SIGKILL after ``timeout`` [s].

        Returns the exit code.
        """
        if self.process.poll() is None:
            self.interrupt()
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
        return self.process.returncode

    def kill(self) -> None:
        """SIGKILL now (to test what survives a crash)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def __enter__(self) -> 'NodeProcess':
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def stop_all(processes: Sequence[NodeProcess], *, timeout: float = 10.0) -> None:
    """Stop ``processes`` together: SIGINT to each at once, then SIGKILL after ``timeout`` [s].

    Their clean shutdowns (a bag closed, a last 0 acknowledged) then overlap.
    """
    for process in processes:
        process.interrupt()
    deadline = time.monotonic() + timeout
    for process in processes:
        process.stop(timeout=max(deadline - time.monotonic(), 0.0))
