"""Command safety, ROS-free: refuse non-finite commands, clamp, watchdog, enable, one commander.

Times are in seconds on the driver's clock (sample time in lockstep, monotonic wall time in
realtime), so the watchdog means the same thing in both modes.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ['SafetyLimits', 'CommandGate', 'CommanderMonitor']


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Limits applied to every command.

    Parameters
    ----------
    max_voltage : float
        Commands are clamped to +- this [V].
    command_timeout : float
        No command for longer than this drives 0 V [s].
    """

    max_voltage: float = 2.5
    command_timeout: float = 0.1

    def validate(self) -> 'SafetyLimits':
        """Return self, or raise ValueError naming the bad field."""
        if not (math.isfinite(self.max_voltage) and 0.0 <= self.max_voltage):
            raise ValueError(f'max_voltage must be finite and >= 0 V, got {self.max_voltage}')
        if not (math.isfinite(self.command_timeout) and self.command_timeout > 0.0):
            raise ValueError(f'command_timeout must be positive [s], got {self.command_timeout}')
        return self


class CommandGate:
    """Holds the latest valid command and decides the voltage to apply at each tick.

    Counters (for /diagnostics): ``rejected`` non-finite commands, ``saturated`` ticks whose
    command was clamped, ``watchdog_trips`` (transitions into the timed-out state),
    ``commands`` accepted, ``superseded`` commands replaced by a newer one before any tick
    or apply took them (newest wins: a flood is absorbed here, not queued).

    :meth:`offer` (the command callback) and :meth:`select` (the realtime timing thread)
    may run in different threads: the command and its time are one tuple, replaced whole.
    """

    def __init__(self, limits: SafetyLimits, *, now: float) -> None:
        self.limits = limits.validate()
        self.enabled = True
        #: True while two nodes command at once (:class:`CommanderMonitor`): 0 V is held
        self.conflict = False
        self._latest: tuple[float, float] | None = None  # (voltage [V], received at [s])
        self._taken = True
        self._timed_out = False
        self.rejected = 0
        self.saturated = 0
        self.watchdog_trips = 0
        self.commands = 0
        self.superseded = 0

    def offer(self, voltage: float, *, now: float) -> bool:
        """Take a new command [V] received at ``now`` [s]; refuse (False) a non-finite one."""
        if not math.isfinite(voltage):
            self.rejected += 1
            return False
        if not self._taken:
            self.superseded += 1
        self._latest = (voltage, now)
        self._taken = False
        self.commands += 1
        return True

    @property
    def timed_out(self) -> bool:
        """True while the watchdog holds the output at 0 V."""
        return self._timed_out

    def select(self, *, now: float) -> float:
        """Return the voltage to hold from ``now`` [s] on.

        0 V when disabled, timed out or in a commander conflict, otherwise the latest
        command clamped to +-max_voltage.
        """
        latest = self._latest
        self._taken = True
        stale = latest is None or now - latest[1] > self.limits.command_timeout
        if stale and latest is not None and not self._timed_out:
            self.watchdog_trips += 1
        self._timed_out = stale and latest is not None
        if not self.enabled or stale or self.conflict:
            return 0.0
        voltage, limit = latest[0], self.limits.max_voltage
        if abs(voltage) > limit:
            self.saturated += 1
            return math.copysign(limit, voltage)
        return voltage

    def forget(self) -> None:
        """Drop the held command (after enable, reset or a device fault): 0 V until a new one."""
        self._latest = None
        self._taken = True
        self._timed_out = False


@dataclasses.dataclass
class _Stream:
    """The messages of one writer: its last sequence number and when it was active [s]."""

    sequence: int
    first: float
    last: float


class CommanderMonitor:
    """Tells whether more than one writer commands the motor, from DDS sequence numbers.

    Every DDS writer numbers its messages 1, 2, 3, ... (``publication_sequence_number`` of
    rclpy's message info; this rclpy gives no publisher GID). One commander's numbers only
    rise; two interleave. Each message is attributed to the stream whose last number is the
    largest below its own, or starts a new stream. Two streams whose active periods overlap
    within ``window`` are two commanders. A commander that restarts (numbers from 1 again)
    is not one: its old stream stopped before the new one began. The conflict ends once
    only one stream has been active for ``window``.

    Parameters
    ----------
    window : float
        How long a silent writer still counts as commanding [s], > 0.

    Examples
    --------
    >>> monitor = CommanderMonitor(window=0.5)
    >>> [monitor.observe(n, now=0.001 * n) for n in (1, 2, 3)]
    [False, False, False]
    >>> monitor.observe(1, now=0.004), monitor.observe(4, now=0.005)  # a second writer
    (False, True)
    >>> monitor.observe(5, now=1.0)  # the second one has been silent for the window
    False
    """

    def __init__(self, *, window: float) -> None:
        if not window > 0.0:
            raise ValueError(f'window must be > 0 [s], got {window!r}')
        self.window = window
        self._streams: list[_Stream] = []
        self._last_stream: _Stream | None = None
        #: messages a writer numbered that never arrived here (dropped by a keep-last reader)
        self.skipped = 0

    @property
    def from_first_writer(self) -> bool:
        """Whether the last message observed came from the writer active the longest."""
        return self._last_stream is not None and self._last_stream is min(
            self._streams, key=lambda s: s.first)

    @property
    def writers(self) -> int:
        """Streams active within the window at the last observation."""
        return len(self._streams)

    def observe(self, sequence: int, *, now: float) -> bool:
        """Record a message's sequence number received at ``now`` [s]; return the conflict."""
        self._streams = [s for s in self._streams if now - s.last <= self.window]
        below = [s for s in self._streams if s.sequence < sequence]
        if below:
            stream = max(below, key=lambda s: s.sequence)
            self.skipped += sequence - stream.sequence - 1
            stream.sequence, stream.last = sequence, now
        else:
            stream = _Stream(sequence, now, now)
            self._streams.append(stream)
        self._last_stream = stream
        return self.conflict

    @property
    def conflict(self) -> bool:
        """Whether two streams were active in overlapping periods."""
        return any(a.last > b.first and b.last > a.first
                   for index, a in enumerate(self._streams) for b in self._streams[index + 1:])

    def clear(self) -> None:
        """Forget every stream (``~/enable``: the user has sorted the commanders out)."""
        self._streams.clear()
        self._last_stream = None
