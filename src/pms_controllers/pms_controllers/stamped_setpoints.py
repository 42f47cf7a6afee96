"""Setpoints paired with the samples they answer, for lockstep runs that repeat (ROS-free).

A setpoint source that answers every ``joint_states`` sample (the experiment node with
``stamped_target``) stamps each setpoint with the sample it answers. Like a voltage
command, the setpoint answering sample k acts from the controller's next sample on, so the
controller answers sample k+1 with the setpoint stamped k, never with one stamped k+1
that may already have arrived. In lockstep the source and the controller answer the same
sample in parallel, so which setpoint a plain Float64 topic delivers first is a race
(Q13's sine repeated only to ~10 % of its rms error); paired by stamp, every run is the
same.

:class:`StampedSetpoints` holds what arrived and says whether a sample may be answered:
once the source has shown itself (its link probe, a message without a value, or a
setpoint), a sample waits until the source answered the sample before it, for as long as
the source is there.

Examples
--------
>>> pairing = StampedSetpoints()
>>> pairing.probe()                         # the source's link probe: no value
>>> pairing.ready(previous_ns=None)         # the first sample waits for nothing
True
>>> pairing.take(0) is None                 # nothing stamped before it
True
>>> pairing.ready(previous_ns=0)            # sample 1 waits for the answer to sample 0
False
>>> pairing.add(0, 2.0)                     # the answer to sample 0
>>> pairing.add(1_000_000, 3.0)             # the answer to sample 1, already there too
>>> pairing.ready(previous_ns=0), pairing.take(1_000_000)
(True, 2.0)
>>> pairing.take(2_000_000)
3.0
"""

from __future__ import annotations

import bisect
from typing import Optional

__all__ = ['StampedSetpoints']


class StampedSetpoints:
    """Stamped setpoints received and not yet in effect, and the source's progress."""

    def __init__(self) -> None:
        self._pending: list[tuple[int, float]] = []  # by stamp
        self._newest_ns: Optional[int] = None
        self.following = False

    def probe(self) -> None:
        """Note the source's link probe: it is there, and answers samples from now on."""
        self.following = True

    def add(self, stamp_ns: int, value: Optional[float]) -> None:
        """Take a setpoint [rad/s or rad] answering the sample at ``stamp_ns`` [ns].

        ``value`` None (a refused value) changes no setpoint but still answers that sample.
        """
        self.following = True
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns
        if value is not None:  # in stamp order (one source publishes in order anyway)
            bisect.insort(self._pending, (stamp_ns, value), key=lambda entry: entry[0])

    def ready(self, *, previous_ns: Optional[int]) -> bool:
        """Return whether a sample after the one answered at ``previous_ns`` [ns] may be answered.

        True when no source follows the samples, for the first sample (``previous_ns``
        None), and once the source's answer to the previous sample has arrived.
        """
        if not self.following or previous_ns is None:
            return True
        return self._newest_ns is not None and self._newest_ns >= previous_ns

    def take(self, stamp_ns: int) -> Optional[float]:
        """Return the newest setpoint stamped before the sample at ``stamp_ns`` [ns], or None.

        Setpoints stamped before it are used up; later ones wait for their sample.
        """
        due = bisect.bisect_left(self._pending, stamp_ns, key=lambda entry: entry[0])
        if not due:
            return None
        value = self._pending[due - 1][1]
        del self._pending[:due]
        return value

    def source_left(self) -> None:
        """Forget the source (it has gone): samples are answered at once again."""
        self.following = False
