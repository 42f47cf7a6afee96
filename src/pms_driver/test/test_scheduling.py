"""SCHED_FIFO for the loop's threads: asked for, and said what was got (ROS-free)."""
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import pms_driver
from pms_driver.scheduling import raise_priority


def test_the_calling_thread_asks_for_realtime_priority_and_says_what_it_got():
    got = []

    def timing_thread():
        got.append((raise_priority(0), os.sched_getscheduler(0)))
        got.append((raise_priority(50), os.sched_getscheduler(0)))

    thread = threading.Thread(target=timing_thread)  # not this thread: it stays as it is
    thread.start()
    thread.join()
    (off, policy_off), (asked, policy) = got
    assert off == 'normal scheduling (realtime_priority 0)' and policy_off == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    if policy == os.SCHED_FIFO:
        assert asked == 'SCHED_FIFO priority 50'
    else:  # refused (no CAP_SYS_NICE, rtprio limit below 50): it says why, and how to allow it
        assert asked.startswith('normal scheduling: SCHED_FIFO 50 not permitted (')
        assert 'rtprio' in asked


# A child interpreter (the whole process changes): a thread started before the call, one
# already at a higher priority (a timing thread) and one started after the call; prints
# the answer, then each thread's policy and the timing thread's priority.
_WHOLE_PROCESS = """
import os, threading
from pms_driver.scheduling import raise_priority
release = threading.Event()
ready = threading.Barrier(3)
policies = {}
def record(name, priority=0):
    raise_priority(priority)
    policies[name] = os.sched_getscheduler(0)
    if name != 'late':
        ready.wait()
    release.wait()
early = threading.Thread(target=record, args=('early',))
timing = threading.Thread(target=record, args=('timing', 60))
early.start(); timing.start(); ready.wait()
answer = raise_priority(40, whole_process=True)
early_policy = os.sched_getscheduler(early.native_id)
timing_priority = os.sched_getparam(timing.native_id).sched_priority
late = threading.Thread(target=record, args=('late',))
late.start()
release.set(); early.join(); timing.join(); late.join()
print(answer)
print(os.sched_getscheduler(0), early_policy, policies['late'], timing_priority)
"""


@pytest.mark.system
def test_the_whole_process_asks_for_realtime_priority_threads_started_later_too():
    source = str(Path(pms_driver.__file__).parents[1])
    result = subprocess.run([sys.executable, '-c', _WHOLE_PROCESS], capture_output=True,
                            text=True, timeout=60,
                            env=dict(os.environ, PYTHONPATH=source))
    assert result.returncode == 0, result.stderr
    answer, policies = result.stdout.splitlines()
    main, early, late, timing_priority = map(int, policies.split())
    if answer.startswith('SCHED_FIFO'):
        assert answer == 'SCHED_FIFO priority 40, every thread (2)'  # not the timing thread
        assert main == early == late == os.SCHED_FIFO
        assert timing_priority == 60  # kept: it was higher
    else:
        assert answer.startswith('normal scheduling: SCHED_FIFO 40 not permitted (')
        assert main == early == late == os.SCHED_OTHER
