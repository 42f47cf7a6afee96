"""SCHED_FIFO for the threads of the loop, where the system permits it (ROS-free).

On a loaded machine (a laptop compiling, a browser, two CPU-bound jobs on two cores) a
process at normal priority waits its turn for milliseconds, and in a realtime loop every
millisecond the controller or the device answers late holds the previous voltage for a
period longer: a velocity step overshoots by 14 % instead of 0.6 %. Every participant of
the loop therefore asks for SCHED_FIFO, as ros2_control's loop does: the driver's timing
thread and, one below it, its other threads (the DDS receive threads a command comes in
on), the controllers' processes (every thread), and, when asked, the serial emulator
standing in for the hardware.
"""
from __future__ import annotations

import os

__all__ = ['raise_priority']


def raise_priority(priority: int, *, whole_process: bool = False) -> str:
    """Put the calling thread (or every thread of the process) on SCHED_FIFO at ``priority``.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority [1], 1-99; 0 leaves the scheduling as it is.
    whole_process : bool
        Every thread the process has now, not only the calling one (threads started later
        inherit the policy of the thread that starts them); a thread already on SCHED_FIFO
        at this priority or above keeps its own (the driver's timing thread).

    Returns
    -------
    str
        How the thread(s) run, for the node's start-up line; where SCHED_FIFO is not
        permitted, why and how to permit it.
    """
    if priority == 0:
        return 'normal scheduling (realtime_priority 0)'
    if whole_process:
        threads = [thread for thread in sorted(map(int, os.listdir('/proc/self/task')))
                   if not _at_least(thread, priority)]
    else:
        threads = [0]
    try:
        for thread in threads:
            os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        return (f'normal scheduling: SCHED_FIFO {priority} not permitted ({error.strerror}; '
                'give the user an rtprio limit, e.g. in /etc/security/limits.conf)')
    answer = f'SCHED_FIFO priority {priority}'
    return f'{answer}, every thread ({len(threads)})' if whole_process else answer


def _at_least(thread: int, priority: int) -> bool:
    """Whether ``thread`` runs on SCHED_FIFO at ``priority`` or above (False if it ended)."""
    try:
        return (os.sched_getscheduler(thread) == os.SCHED_FIFO
                and os.sched_getparam(thread).sched_priority >= priority)
    except OSError:
        return False
