"""The lab's figures, drawn in worker processes while the lab goes on (ROS-free).

Matplotlib took about a fifth of a lab's time (35 figures, 13 s of the lab process), all of
it while the experiments waited. A :class:`Renderer` draws them in two worker processes
(this machine's two cores; the lab process mostly waits on its experiments) meanwhile: the
identification figures during the design and the closed-loop runs, the design figures
during the closed-loop runs, the report's own at the end in parallel. The figures are the
same files; only when they are drawn changes. :class:`InlineRenderer` draws each one at
once, as a test or a one-off script wants.

A worker is a fresh interpreter (``python -m pms_ident.lab.rendering``; the lab process
holds DDS threads, so no fork), started at once so that it imports matplotlib during the
open-loop experiment, and fed pickled jobs on its stdin, one length-prefixed pickle each
way (plain subprocesses: multiprocessing's pool would leave its resource tracker behind the
lab). It ignores SIGINT: on Ctrl-C or an error the lab stops it (:meth:`Renderer.close`),
so the terminal shows the lab's one line, not a traceback per worker.
"""

from __future__ import annotations

import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
from typing import Any, BinaryIO, Callable

__all__ = ['Renderer', 'InlineRenderer']

#: Worker processes: two cores here, and the lab process mostly waits meanwhile.
WORKERS = 2
#: Wall time a worker gets to exit after its stdin closes, or after SIGTERM [s].
_EXIT_TIMEOUT = 5.0
_LENGTH = struct.Struct('!Q')


def _send(stream: BinaryIO, item: Any) -> None:
    data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LENGTH.pack(len(data)) + data)
    stream.flush()


def _receive(stream: BinaryIO) -> Any:
    """Return the next pickle on ``stream``; raise EOFError at its end."""
    header = stream.read(_LENGTH.size)
    if len(header) < _LENGTH.size:
        raise EOFError
    return pickle.loads(stream.read(_LENGTH.unpack(header)[0]))


class InlineRenderer:
    """Draw each figure when it is asked for."""

    def draw(self, function: Callable[..., Any], /, *args: Any, **kwargs: Any) -> None:
        """Call ``function(*args, **kwargs)``, a figure function that writes its file."""
        function(*args, **kwargs)

    def wait(self) -> None:
        """Nothing to wait for: every figure is on disk."""

    def close(self) -> None:
        """Nothing to stop."""


class Renderer:
    """Draw figures in worker processes; :meth:`wait` until every one is on disk.

    Parameters
    ----------
    workers : int
        Worker processes, started at once (their imports overlap what the lab does next).
    """

    def __init__(self, workers: int = WORKERS) -> None:
        self._jobs: queue.Queue = queue.Queue()
        self._errors: list[BaseException] = []
        self._workers = [subprocess.Popen(
            [sys.executable, '-m', __name__], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            for _ in range(workers)]
        self._threads = [threading.Thread(target=self._feed, args=(worker,), daemon=True,
                                          name=f'renderer {worker.pid}')
                         for worker in self._workers]
        for thread in self._threads:
            thread.start()

    @property
    def pids(self) -> tuple[int, ...]:
        """Process ids of the workers."""
        return tuple(worker.pid for worker in self._workers)

    def draw(self, function: Callable[..., Any], /, *args: Any, **kwargs: Any) -> None:
        """Queue ``function(*args, **kwargs)``; its arguments are pickled to a worker.

        ``function`` must be a module-level function (pickled by name).
        """
        self._jobs.put((function, args, kwargs))

    def wait(self) -> None:
        """Wait until every figure queued so far is written; re-raise a figure's error."""
        self._jobs.join()
        if self._errors:
            raise self._errors[0]

    def close(self) -> None:
        """Stop the workers: at once if figures are still queued (an error, Ctrl-C)."""
        unfinished = self._jobs.unfinished_tasks > 0
        for worker in self._workers:
            if unfinished:
                worker.terminate()
                continue
            try:
                worker.stdin.close()  # the worker exits at the end of its input
            except OSError:  # it has ended already (a job left unsent in the pipe)
                pass
        for _ in self._threads:
            self._jobs.put(None)
        for worker in self._workers:
            try:
                worker.wait(timeout=_EXIT_TIMEOUT)
            except subprocess.TimeoutExpired:
                worker.kill()
                worker.wait()
        for thread in self._threads:
            thread.join()

    def _feed(self, worker: subprocess.Popen) -> None:
        """Hand jobs to ``worker`` one at a time until None; keep what went wrong.

        Once the worker has ended (stopped, or died), every job this thread takes fails,
        so that :meth:`wait` always returns.
        """
        alive = True
        while (job := self._jobs.get()) is not None:
            try:
                failure = None
                if alive:
                    try:
                        _send(worker.stdin, job)
                        failure = _receive(worker.stdout)
                    except (OSError, EOFError, ValueError, pickle.UnpicklingError):
                        alive = False
                if not alive:
                    failure = RuntimeError(f'figure worker {worker.pid} ended before it drew '
                                           f'{job[0].__name__}')
                if failure is not None:
                    self._errors.append(failure)
            finally:
                self._jobs.task_done()
        self._jobs.task_done()


def _serve() -> None:
    """Worker: draw each job read from stdin, answer None or the exception on stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import matplotlib
    matplotlib.use('Agg')
    import pms_controllers.design_output  # noqa: F401 (what the jobs need, while the lab runs)
    import pms_ident.identification.figures  # noqa: F401
    import pms_ident.lab.handout_page  # noqa: F401
    jobs, answers = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # a figure function's print must not break the answers
    while True:
        try:
            function, args, kwargs = _receive(jobs)
        except EOFError:
            return
        try:
            function(*args, **kwargs)
            failure = None
        except Exception as error:  # any figure's failure goes to the lab
            failure = error
        try:
            _send(answers, failure)
        except (pickle.PicklingError, TypeError, AttributeError):
            _send(answers, RuntimeError(f'{type(failure).__name__}: {failure}'))


if __name__ == '__main__':
    _serve()
