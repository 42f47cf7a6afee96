"""The lab's figures, drawn in worker processes while the lab goes on (ROS-free).

Matplotlib took about a fifth of a lab's time (35 figures, 13 s of the lab process), all of
it while the experiments waited. A :class:`Renderer` draws them in two spawned worker
processes (this machine's two cores; the lab process mostly waits on its experiments)
meanwhile: the identification figures during the design and the closed-loop runs, the
design figures during the closed-loop runs, the report's own at the end in parallel. The
figures are the same files; only when they are drawn changes. :class:`InlineRenderer`
draws each one at once, as a test or a one-off script wants.

The workers are spawned, not forked (the lab process holds DDS threads), import matplotlib
and the figure modules as they start (during the open-loop experiment), and ignore SIGINT:
on Ctrl-C or an error the lab terminates them (:meth:`Renderer.close`), so the terminal
shows the lab's one line, not a traceback per worker.
"""

from __future__ import annotations

import multiprocessing
import signal
from typing import Any, Callable

__all__ = ['Renderer', 'InlineRenderer']

#: Worker processes: two cores here, and the lab process mostly waits meanwhile.
WORKERS = 2


def _prepare_worker() -> None:
    """Ignore Ctrl-C (the lab stops the workers) and import what every figure needs."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import matplotlib
    matplotlib.use('Agg')
    import pms_controllers.design_output  # noqa: F401
    import pms_ident.identification.figures  # noqa: F401
    import pms_ident.lab.handout_page  # noqa: F401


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
        Worker processes, spawned at once (their imports overlap what the lab does next).
    """

    def __init__(self, workers: int = WORKERS) -> None:
        self._pool = multiprocessing.get_context('spawn').Pool(
            workers, initializer=_prepare_worker)
        self._pending: list[multiprocessing.pool.AsyncResult] = []
        self._open = True

    def draw(self, function: Callable[..., Any], /, *args: Any, **kwargs: Any) -> None:
        """Queue ``function(*args, **kwargs)``; its arguments are pickled to a worker.

        ``function`` must be a module-level function (pickled by name).
        """
        self._pending.append(self._pool.apply_async(function, args, kwargs))

    def wait(self) -> None:
        """Wait until every figure queued so far is written; re-raise a figure's error."""
        pending, self._pending = self._pending, []
        for result in pending:
            result.get()

    def close(self) -> None:
        """Stop the workers: at once if figures are still queued (an error, Ctrl-C)."""
        if not self._open:
            return
        self._open = False
        if any(not result.ready() for result in self._pending):
            self._pool.terminate()
        else:
            self._pool.close()
        self._pool.join()
