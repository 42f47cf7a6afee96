"""Timing of bag playback, without ROS: when each message and each /clock tick is due.

A bag is played on its *bag time*, the log (receive) time of its messages [ns since the
epoch]. :class:`PlaybackClock` maps bag time to a monotonic time at a rate, and can pause,
resume and change rate without a jump in bag time (like rosbag2's ``TimeControllerClock``).
:class:`Playback` walks the messages in log-time order and hands each one to a
:class:`Sink` when the monotonic clock reaches its instant: a message whose log time is
``dt`` after the first one goes out ``dt / rate`` after it, so the recorded spacing is
kept; the first goes out as soon as :meth:`Playback.run` has read it. A message that is late
(the sink was slow) goes out at once; none is skipped. The ``/clock`` it reports is the bag
time: at a fixed wall-clock rate (``clock_rate_hz``, also while paused, frozen; a late tick
never past the log time of the message still to come), and/or just before each message
with that message's log time.

The bag is read ahead by another thread (:func:`read_ahead`, handing messages over in
batches), so parsing a chunk does not hold the schedule up; a message is waited for by a
sleep to just before its instant, on a fine timer slack, and a spin as short as the recent
wake-ups allow (:meth:`MonotonicTimeline.wait`, :class:`WakeMargin`).
``pms_ident player`` runs :meth:`Playback.run` in its own thread and calls
:meth:`~Playback.pause`, :meth:`~Playback.resume` and :meth:`~Playback.set_rate` from its
service and parameter callbacks.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol, TypeVar

from pms_ident.bag import BagMessage

__all__ = ['MAX_RATE', 'MAX_CLOCK_RATE_HZ', 'SPIN_NS', 'TIMER_SLACK_NS', 'PlaybackOptions',
           'check_rate', 'PlaybackClock', 'read_ahead', 'Sink', 'Timeline', 'WakeMargin',
           'MonotonicTimeline', 'Playback']

#: Highest playback rate accepted [1].
MAX_RATE = 1000.0
#: Highest /clock publication rate accepted [Hz].
MAX_CLOCK_RATE_HZ = 10_000.0
#: The most of a wait to a deadline that is spun, not slept [ns] (see :class:`WakeMargin`).
SPIN_NS = 20_000
#: Timer slack of the thread that waits for the deadlines [ns] (Linux's default: 50 us).
TIMER_SLACK_NS = 1_000
_PR_SET_TIMERSLACK = 29
# How often a read-ahead thread blocked on a full buffer checks that it is still wanted [s].
_READ_AHEAD_POLL = 0.1

T = TypeVar('T')


@dataclasses.dataclass(frozen=True)
class PlaybackOptions:
    """How a bag is played.

    Parameters
    ----------
    rate : float
        Bag seconds per wall-clock second [1]; 2.0 plays twice as fast.
    start_offset_ns : int
        Bag time skipped at the start of each pass, from the bag's first log time [ns].
    loop : bool
        Play again from the start (and the offset) after the last message.
    clock_rate_hz : float
        Publish the bag time this often [Hz] of wall-clock time; 0 for none.
    clock_per_message : bool
        Publish each message's log time as the clock just before the message.
    start_paused : bool
        Wait for :meth:`Playback.resume` before the first message.
    """

    rate: float = 1.0
    start_offset_ns: int = 0
    loop: bool = False
    clock_rate_hz: float = 0.0
    clock_per_message: bool = False
    start_paused: bool = False

    def validate(self) -> None:
        """Refuse inconsistent options.

        Raises
        ------
        ValueError
            The rate is not in (0, MAX_RATE], the offset is negative, or the clock rate is
            not in [0, MAX_CLOCK_RATE_HZ]; the message names the option.
        """
        check_rate(self.rate)
        if not (isinstance(self.start_offset_ns, int) and self.start_offset_ns >= 0):
            raise ValueError(f'start_offset must be >= 0 s, got {self.start_offset_ns} ns')
        if not (math.isfinite(self.clock_rate_hz)
                and 0.0 <= self.clock_rate_hz <= MAX_CLOCK_RATE_HZ):
            raise ValueError(f'clock must be 0 (off) or a rate up to {MAX_CLOCK_RATE_HZ:g} Hz, '
                             f'got {self.clock_rate_hz}')


def check_rate(rate: float) -> None:
    """Raise ValueError unless ``rate`` is a playback rate in (0, MAX_RATE] [1]."""
    if not (math.isfinite(rate) and 0.0 < rate <= MAX_RATE):
        raise ValueError(f'rate must be > 0 and <= {MAX_RATE:g}, got {rate}')


class PlaybackClock:
    """Bag time as a function of monotonic time: ``bag = anchor + (now - since) * rate``.

    Parameters
    ----------
    start_ns : int
        Bag time at ``now_ns`` [ns since the epoch].
    now_ns : int
        The monotonic time it starts at [ns].
    rate : float
        Bag seconds per monotonic second [1].
    paused : bool
        Start with the bag time standing still.

    Examples
    --------
    >>> clock = PlaybackClock(start_ns=1_000, now_ns=0, rate=2.0)
    >>> clock.bag_time(500), clock.due(2_000)
    (2000, 500)
    """

    def __init__(self, *, start_ns: int, now_ns: int, rate: float = 1.0,
                 paused: bool = False) -> None:
        check_rate(rate)
        self._anchor = start_ns
        self._since = now_ns
        self._rate = rate
        self._paused = paused

    @property
    def rate(self) -> float:
        """Bag seconds per monotonic second [1]."""
        return self._rate

    @property
    def paused(self) -> bool:
        """True while the bag time stands still."""
        return self._paused

    def bag_time(self, now_ns: int) -> int:
        """Return the bag time [ns] at monotonic time ``now_ns`` [ns]."""
        if self._paused:
            return self._anchor
        return self._anchor + round((now_ns - self._since) * self._rate)

    def due(self, bag_ns: int) -> int | None:
        """Return the monotonic time [ns] at which the bag time reaches ``bag_ns``.

        Returns
        -------
        int or None
            None while paused (never, until resumed).
        """
        if self._paused:
            return None
        return self._since + math.ceil((bag_ns - self._anchor) / self._rate)

    def pause(self, now_ns: int) -> None:
        """Stop the bag time at its value at ``now_ns``; pausing twice does nothing."""
        if not self._paused:
            self._anchor = self.bag_time(now_ns)
            self._paused = True

    def resume(self, now_ns: int) -> None:
        """Let the bag time run on from where it stopped, from ``now_ns``."""
        if self._paused:
            self._since = now_ns
            self._paused = False

    def set_rate(self, rate: float, now_ns: int) -> None:
        """Change the rate from ``now_ns`` on, without a jump in bag time.

        Raises
        ------
        ValueError
            ``rate`` is not in (0, MAX_RATE].
        """
        check_rate(rate)
        self._anchor = self.bag_time(now_ns)
        self._since = now_ns
        self._rate = rate

    def jump(self, bag_ns: int, now_ns: int) -> None:
        """Set the bag time to ``bag_ns`` at ``now_ns`` (a new pass of a loop)."""
        self._anchor = bag_ns
        self._since = now_ns


def read_ahead(messages: Iterable[T], *, size: int, batch: int = 256) -> Iterator[T]:
    """Iterate over ``messages`` read by a background thread, up to ``size`` ahead.

    Reading a bag is bursty (a whole MCAP chunk is parsed at once, some 30 ms for 768 KiB);
    the buffer lets a player keep its schedule meanwhile, as rosbag2's read-ahead queue.
    The items cross between the threads in lists of ``batch``: one lock round per batch,
    not per item (per item, the queue's locking under the GIL was a third of a 1 kHz
    player's time).

    Parameters
    ----------
    messages : iterable
        The source; it is iterated in the background thread only.
    size : int
        Items buffered at most [1] (rounded up to whole batches).
    batch : int
        Items handed over at once [1]; the consumer gets the first item once the first
        batch is read.

    Returns
    -------
    iterator
        The items in order. An exception of the source is raised here, after the items
        before it. Closing the iterator (or dropping it) stops the thread.
    """
    buffer: queue.Queue = queue.Queue(maxsize=max(1, -(-size // batch)))
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                buffer.put(item, timeout=_READ_AHEAD_POLL)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        source = iter(messages)
        chunk: list = []
        try:
            for item in source:
                chunk.append(item)
                if len(chunk) == batch:
                    if not put(chunk):
                        return
                    chunk = []
            if not chunk or put(chunk):
                put(_End(None))
        except Exception as error:  # handed to the consumer after the items before it
            if not chunk or put(chunk):
                put(_End(error))
        finally:
            close = getattr(source, 'close', None)
            if close is not None:
                close()

    threading.Thread(target=produce, name='read-ahead', daemon=True).start()
    try:
        while not isinstance(chunk := buffer.get(), _End):
            yield from chunk
        if chunk.error is not None:
            raise chunk.error
    finally:
        stop.set()


@dataclasses.dataclass(frozen=True)
class _End:
    """End of a read-ahead source, with the exception that ended it if any."""

    error: Exception | None


class Sink(Protocol):
    """Where a playback sends messages and clock values."""

    def publish(self, message: BagMessage) -> None:
        """Send one message (its serialized data on its topic)."""

    def publish_clock(self, bag_ns: int) -> None:
        """Send the bag time [ns since the epoch] as the clock."""


class Timeline(Protocol):
    """Monotonic time and waiting, replaceable by a simulated one in tests."""

    def now_ns(self) -> int:
        """Return the monotonic time [ns]."""

    def wait(self, condition: threading.Condition, timeout_ns: int | None) -> None:
        """Wait on ``condition`` (held by the caller) for a notification or the timeout."""


class WakeMargin:
    """How long before a deadline a timed sleep ends: a running quantile of its lateness.

    A thread's timed wake-up is late by its timer slack and by the time it waits for a CPU
    and the GIL: a few tens of us on an idle machine, milliseconds under load. The margin
    follows the ``quantile`` of the lateness of recent wake-ups (a stochastic quantile
    estimate: up by ``quantile / (1 - quantile)`` steps after a wake-up later than it, down
    one step after one within it), bounded to [0, ``limit_ns``], so a wait spins about as
    long as the wake-ups need and no longer.

    Parameters
    ----------
    quantile : float
        Share of wake-ups that are to come before their deadline [1], in (0, 1).
    step_ns : int
        Down-step of the estimate [ns].
    limit_ns : int
        Largest margin [ns]: the most a wait spins.

    Examples
    --------
    >>> margin = WakeMargin(quantile=0.75, step_ns=1_000, limit_ns=50_000)
    >>> margin.update(10_000), margin.update(0)
    (3000, 2000)
    """

    def __init__(self, *, quantile: float = 0.9, step_ns: int = 1_000,
                 limit_ns: int = SPIN_NS) -> None:
        if not 0.0 < quantile < 1.0:
            raise ValueError(f'quantile must be in (0, 1), got {quantile}')
        self.margin_ns = 0
        self._down = step_ns
        self._up = round(step_ns * quantile / (1.0 - quantile))
        self._limit = limit_ns

    def update(self, late_ns: int) -> int:
        """Take the lateness [ns] of one timed wake-up; return the new margin [ns]."""
        if late_ns > self.margin_ns:
            self.margin_ns = min(self._limit, self.margin_ns + self._up)
        else:
            self.margin_ns = max(0, self.margin_ns - self._down)
        return self.margin_ns


class MonotonicTimeline:
    """The real :class:`Timeline`: ``time.monotonic_ns``, ``Condition.wait`` and a spin."""

    def __init__(self) -> None:
        self.margin = WakeMargin()
        self._fine_slack_thread: int | None = None

    def now_ns(self) -> int:
        """Return ``time.monotonic_ns()``."""
        return time.monotonic_ns()

    def wait(self, condition: threading.Condition, timeout_ns: int | None) -> None:
        """Wait on ``condition`` for at most ``timeout_ns`` [ns] (forever if None).

        A timed wait sleeps on the condition until :attr:`margin` before the deadline, on
        a timer slack of ``TIMER_SLACK_NS`` (Linux's default 50 us is the error of a plain
        timed sleep), then spins the rest on ``time.monotonic_ns`` with the condition
        released but the GIL kept (handing the GIL over at every turn would let a thread
        parsing a chunk keep it for a switch interval past the deadline); the caller
        re-checks its state (stop, pause, rate) after either.
        """
        if self._fine_slack_thread != threading.get_ident():  # the slack is per thread
            self._fine_slack_thread = threading.get_ident()
            _set_timer_slack(TIMER_SLACK_NS)
        if timeout_ns is None:
            condition.wait()
            return
        sleep_ns = timeout_ns - self.margin.margin_ns
        if sleep_ns > 0:
            wake_ns = time.monotonic_ns() + sleep_ns
            if not condition.wait(sleep_ns * 1e-9):  # timed out, not notified
                self.margin.update(time.monotonic_ns() - wake_ns)
            return
        deadline = time.monotonic_ns() + timeout_ns
        condition.release()
        try:
            while time.monotonic_ns() < deadline:
                pass
        finally:
            condition.acquire()


def _set_timer_slack(slack_ns: int) -> None:
    """Set the calling thread's timer slack [ns] where the system has one (Linux)."""
    if sys.platform.startswith('linux'):
        ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0)


class Playback:
    """Play messages in log-time order with their recorded timing.

    Parameters
    ----------
    messages : callable
        Returns a fresh iterable of the messages in log-time order (called once per pass).
    start_ns : int
        The bag's first log time [ns since the epoch]; playback starts at
        ``start_ns + options.start_offset_ns``.
    sink : Sink
        Receives the messages and clock values.
    options : PlaybackOptions
        Rate, offset, loop, clock and pause options.
    timeline : Timeline, optional
        Monotonic time and waiting; :class:`MonotonicTimeline` if omitted.

    Raises
    ------
    ValueError
        The options are invalid.

    Examples
    --------
    >>> playback = Playback(lambda: bag.messages(), start_ns=bag.info.start_ns,
    ...                     sink=sink, options=PlaybackOptions(rate=2.0))  # doctest: +SKIP
    >>> threading.Thread(target=playback.run).start()                      # doctest: +SKIP
    """

    def __init__(self, messages: Callable[[], Iterable[BagMessage]], *, start_ns: int,
                 sink: Sink, options: PlaybackOptions,
                 timeline: Timeline | None = None) -> None:
        options.validate()
        self._messages = messages
        self._start_ns = start_ns + options.start_offset_ns
        self._sink = sink
        self._options = options
        self._timeline = timeline or MonotonicTimeline()
        # re-entrant (toggle_paused calls _set_paused); taken bare on the per-message path,
        # as Condition.__enter__ is Python code
        self._lock = threading.RLock()
        self._condition = threading.Condition(self._lock)
        self._stopped = False
        # anchored again when run() starts
        self._clock = PlaybackClock(start_ns=self._start_ns, now_ns=self._timeline.now_ns(),
                                    rate=options.rate, paused=options.start_paused)
        self._clock_period_ns = (round(1e9 / options.clock_rate_hz)
                                 if options.clock_rate_hz > 0.0 else 0)
        self._next_tick_ns = 0
        self.published = 0
        self.passes = 0

    @property
    def paused(self) -> bool:
        """True while paused."""
        with self._condition:
            return self._clock.paused

    def pause(self) -> bool:
        """Pause; return False if it was paused already."""
        return self._set_paused(True)

    def resume(self) -> bool:
        """Resume; return False if it was not paused."""
        return self._set_paused(False)

    def toggle_paused(self) -> bool:
        """Pause if playing, resume if paused; return True if now paused."""
        with self._condition:
            paused = not self._clock.paused
            self._set_paused(paused)
            return paused

    def set_rate(self, rate: float) -> None:
        """Play at ``rate`` [1] from now on.

        Raises
        ------
        ValueError
            ``rate`` is not in (0, MAX_RATE].
        """
        with self._condition:
            self._clock.set_rate(rate, self._timeline.now_ns())
            self._condition.notify_all()

    def stop(self) -> None:
        """Make :meth:`run` return as soon as possible (from any thread)."""
        with self._condition:
            self._stopped = True
            self._condition.notify_all()

    def run(self) -> bool:
        """Play until the last message (of the last pass, without loop) or :meth:`stop`.

        Each pass reads its first message before its start instant is fixed, so the time
        it takes to open the bag (or to skip ``start_offset``) does not delay the rest.

        Returns
        -------
        bool
            True if the playback ended by itself, False if it was stopped.
        """
        first_pass = True
        while True:
            self.passes += 1
            messages = iter(self._messages())
            try:
                message = next((m for m in messages if m.log_time_ns >= self._start_ns), None)
                with self._condition:
                    if self._stopped:
                        return False
                    now = self._timeline.now_ns()
                    self._clock.jump(self._start_ns, now)
                    if first_pass:
                        self._next_tick_ns = now
                first_pass = False
                while message is not None:
                    if not self._wait_until(message.log_time_ns):
                        return False
                    if self._options.clock_per_message:
                        self._sink.publish_clock(message.log_time_ns)
                    self._sink.publish(message)
                    self.published += 1
                    message = next(messages, None)
            finally:
                close = getattr(messages, 'close', None)
                if close is not None:
                    close()
            if not self._options.loop:
                return True

    def _set_paused(self, paused: bool) -> bool:
        with self._condition:
            if self._clock.paused == paused:
                return False
            now = self._timeline.now_ns()
            if paused:
                self._clock.pause(now)
            else:
                self._clock.resume(now)
            self._condition.notify_all()
            return True

    def _wait_until(self, bag_ns: int) -> bool:
        """Wait until the bag time reaches ``bag_ns``, ticking the clock; False if stopped."""
        with self._lock:
            while not self._stopped:
                now = self._timeline.now_ns()
                if self._clock_period_ns and now >= self._next_tick_ns:
                    # a late wake-up must not put the clock past the message still to come
                    self._sink.publish_clock(min(self._clock.bag_time(now), bag_ns))
                    self._next_tick_ns += self._clock_period_ns
                    if self._next_tick_ns <= now:  # late: skip the missed ticks, no burst
                        self._next_tick_ns = now + self._clock_period_ns
                    continue
                due = self._clock.due(bag_ns)
                if due is not None and now >= due:
                    return True
                deadlines = [t for t in (due, self._next_tick_ns if self._clock_period_ns
                                         else None) if t is not None]
                self._timeline.wait(self._condition,
                                    min(deadlines) - now if deadlines else None)
            return False
