"""Playback timing (pms_ident.playback) on a simulated monotonic clock: no ROS, no sleeps.

The last tests are of the real timeline's wait (its margin, spin and timer slack).
"""

import ctypes
import sys
import threading
import time

import numpy as np
import pytest

from pms_ident.bag import BagMessage
from pms_ident.playback import (SPIN_NS, TIMER_SLACK_NS, MonotonicTimeline, Playback,
                                PlaybackClock, PlaybackOptions, WakeMargin, read_ahead)

MS = 1_000_000  # [ns]
# First log time of the simulated bag [ns since the epoch].
T0 = 1_700_000_000_000_000_000


class FakeTimeline:
    """Monotonic time that jumps straight to each deadline a wait asks for."""

    def __init__(self):
        self.now = 0
        self.when_blocked = None  # called when the playback would wait forever

    def now_ns(self):
        return self.now

    def wait(self, condition, timeout_ns):
        if timeout_ns is None:
            assert self.when_blocked is not None, 'playback would wait forever'
            hook, self.when_blocked = self.when_blocked, None
            hook()
        else:
            assert timeout_ns > 0
            self.now += timeout_ns


class RecordingSink:
    """Keeps (monotonic time, kind, value) of everything published."""

    def __init__(self, timeline, *, on_message=None, cost_ns=0):
        self.timeline = timeline
        self.events = []
        self._on_message = on_message
        self._cost_ns = cost_ns

    def publish(self, message):
        self.events.append((self.timeline.now, 'message', message))
        self.timeline.now += self._cost_ns
        if self._on_message is not None:
            self._on_message(len(self.messages))

    def publish_clock(self, bag_ns):
        self.events.append((self.timeline.now, 'clock', bag_ns))

    @property
    def messages(self):
        return [(t, m) for t, kind, m in self.events if kind == 'message']

    @property
    def clocks(self):
        return [(t, v) for t, kind, v in self.events if kind == 'clock']


def bag(offsets_ms, topic='/joint_states'):
    """Messages at T0 + offset [ms], with their index as payload."""
    return [BagMessage(topic, bytes([k]), T0 + round(dt * MS), T0 + round(dt * MS) - 1)
            for k, dt in enumerate(offsets_ms)]


def play(messages, timeline=None, **options):
    timeline = timeline or FakeTimeline()
    sink = RecordingSink(timeline)
    playback = Playback(lambda: iter(messages), start_ns=messages[0].log_time_ns, sink=sink,
                        options=PlaybackOptions(**options), timeline=timeline)
    return playback, sink


@pytest.mark.parametrize('rate', [1.0, 2.0, 0.25], ids=['rate1', 'rate2', 'rate0.25'])
def test_messages_keep_their_recorded_spacing_divided_by_the_rate(rate):
    messages = bag([0.0, 1.0, 2.5, 2.5, 10.0, 1000.0])
    playback, sink = play(messages, rate=rate)
    assert playback.run() is True
    assert [m for _, m in sink.messages] == messages
    expected = [round((m.log_time_ns - T0) / rate) for m in messages]
    assert [t for t, _ in sink.messages] == pytest.approx(expected, abs=1)
    assert sink.clocks == []


def test_start_offset_skips_the_start_and_starts_the_clock_there():
    messages = bag([0.0, 4.0, 5.0, 7.0])
    playback, sink = play(messages, start_offset_ns=5 * MS, clock_per_message=True)
    playback.run()
    assert [m for _, m in sink.messages] == messages[2:]
    assert [t for t, _ in sink.messages] == [0, 2 * MS]


def test_clock_per_message_reports_each_log_time_just_before_its_message():
    messages = bag([0.0, 1.0, 3.0])
    playback, sink = play(messages, clock_per_message=True)
    playback.run()
    kinds = [kind for _, kind, _ in sink.events]
    assert kinds == ['clock', 'message'] * 3
    assert [v for _, v in sink.clocks] == [m.log_time_ns for m in messages]


def test_periodic_clock_reports_the_bag_time_at_its_wall_clock_rate():
    messages = bag([0.0, 25.0, 50.0])
    playback, sink = play(messages, rate=2.0, clock_rate_hz=1000.0)  # a tick every 1 ms
    playback.run()
    times = [t for t, _ in sink.clocks]
    assert times == [k * MS for k in range(26)]  # 50 ms of bag at rate 2: 25 ms of wall time
    assert [v for _, v in sink.clocks] == [T0 + 2 * t for t in times]


class LateTimeline(FakeTimeline):
    """Monotonic time whose every wait wakes ``late_ns`` after its deadline."""

    def __init__(self, late_ns):
        super().__init__()
        self.late_ns = late_ns

    def wait(self, condition, timeout_ns):
        super().wait(condition, timeout_ns)
        self.now += self.late_ns


def test_a_late_clock_tick_never_runs_ahead_of_the_message_still_to_come():
    # ticks due with the messages (200 Hz at rate 2: 10 ms of bag each), every wake-up
    # 0.3 ms late: the tick's bag time would be 0.6 ms past a message not yet published
    messages = bag([0.0, 10.0, 20.0, 30.0])
    playback, sink = play(messages, timeline=LateTimeline(300_000), rate=2.0,
                          clock_rate_hz=200.0)
    playback.run()
    order = [(kind, value if kind == 'clock' else value.log_time_ns)
             for _, kind, value in sink.events]
    for index, (kind, bag_ns) in enumerate(order):
        if kind == 'clock':
            upcoming = [ns for k, ns in order[index:] if k == 'message']
            assert not upcoming or bag_ns <= upcoming[0]
    assert max(v for _, v in sink.clocks) <= messages[-1].log_time_ns
    assert [v for _, v in sink.clocks] == sorted(v for _, v in sink.clocks)


def test_start_paused_waits_for_resume_and_the_clock_stands_still_meanwhile():
    timeline = FakeTimeline()
    messages = bag([0.0, 3.0])
    playback, sink = play(messages, timeline, start_paused=True, clock_rate_hz=1000.0)
    ticks = []

    def publish_clock(bag_ns):
        ticks.append((timeline.now, bag_ns))
        if len(ticks) == 5:
            playback.resume()

    sink.publish_clock = publish_clock
    playback.run()
    # four frozen ticks at 0..3 ms, resumed during the fifth (4 ms)
    assert [v for _, v in ticks[:5]] == [T0] * 5
    assert [t for t, _ in sink.messages] == [4 * MS, 7 * MS]
    assert all(v == T0 + t - 4 * MS for t, v in ticks[5:])


def test_pause_and_resume_shift_the_rest_by_the_pause():
    timeline = FakeTimeline()
    messages = bag([0.0, 1.0, 2.0, 3.0])
    sink = RecordingSink(timeline)
    playback = Playback(lambda: iter(messages), start_ns=T0, sink=sink,
                        options=PlaybackOptions(), timeline=timeline)

    def on_message(count):
        if count == 2:
            assert playback.pause() and not playback.pause()
            assert playback.paused

            def resume_later():
                timeline.now += 100 * MS
                assert playback.resume() and not playback.resume()

            timeline.when_blocked = resume_later

    sink._on_message = on_message
    playback.run()
    assert [t for t, _ in sink.messages] == [0, MS, 102 * MS, 103 * MS]


def test_toggle_paused_returns_the_new_state():
    playback, _ = play(bag([0.0]))
    assert playback.toggle_paused() is True
    assert playback.toggle_paused() is False


def test_rate_change_keeps_the_bag_time_continuous():
    timeline = FakeTimeline()
    messages = bag([0.0, 10.0, 20.0, 30.0])
    playback, sink = play(messages, timeline)
    sink._on_message = lambda count: playback.set_rate(2.0) if count == 2 else None
    playback.run()
    assert [t for t, _ in sink.messages] == [0, 10 * MS, 15 * MS, 20 * MS]


def test_loop_plays_again_from_the_offset_until_stopped():
    timeline = FakeTimeline()
    messages = bag([0.0, 1.0, 2.0])
    playback, sink = play(messages, timeline, loop=True, start_offset_ns=MS)
    sink._on_message = lambda count: playback.stop() if count == 5 else None
    assert playback.run() is False
    assert [m.data[0] for _, m in sink.messages] == [1, 2, 1, 2, 1]
    assert [t for t, _ in sink.messages] == [0, MS, MS, 2 * MS, 2 * MS]
    assert playback.passes == 3


def test_a_slow_sink_delays_but_never_drops_and_the_clock_does_not_burst():
    timeline = FakeTimeline()
    messages = bag([0.0, 0.1, 0.2, 0.3, 0.4])
    sink = RecordingSink(timeline, cost_ns=5 * MS)  # each publish takes 5 ms
    playback = Playback(lambda: iter(messages), start_ns=T0, sink=sink,
                        options=PlaybackOptions(clock_rate_hz=1000.0), timeline=timeline)
    playback.run()
    assert [m for _, m in sink.messages] == messages
    assert [t for t, _ in sink.messages] == [0, 5 * MS, 10 * MS, 15 * MS, 20 * MS]
    # one tick after each late publish, not the five a 1 kHz clock missed meanwhile
    assert len(sink.clocks) == len(messages)


def test_an_empty_bag_ends_at_once():
    timeline = FakeTimeline()
    sink = RecordingSink(timeline)
    playback = Playback(lambda: iter(()), start_ns=T0, sink=sink, options=PlaybackOptions(),
                        timeline=timeline)
    assert playback.run() is True
    assert sink.events == [] and playback.published == 0


def test_stop_from_another_thread_ends_a_paused_playback():
    messages = bag([0.0])
    sink = RecordingSink(FakeTimeline())
    playback = Playback(lambda: iter(messages), start_ns=T0, sink=sink,
                        options=PlaybackOptions(start_paused=True))
    result = []
    thread = threading.Thread(target=lambda: result.append(playback.run()))
    thread.start()
    playback.stop()
    thread.join(timeout=10.0)
    assert not thread.is_alive()
    assert result == [False] and sink.events == []


@pytest.mark.parametrize('options, words', [
    ({'rate': 0.0}, 'rate'),
    ({'rate': float('nan')}, 'rate'),
    ({'rate': 1e4}, 'rate'),
    ({'start_offset_ns': -1}, 'start_offset'),
    ({'clock_rate_hz': -1.0}, 'clock'),
    ({'clock_rate_hz': float('inf')}, 'clock'),
], ids=['rate0', 'rate-nan', 'rate-huge', 'offset-negative', 'clock-negative', 'clock-inf'])
def test_invalid_options_are_refused_with_the_option_named(options, words):
    with pytest.raises(ValueError, match=words):
        PlaybackOptions(**options).validate()


def test_playback_clock_pause_freezes_and_due_is_unknown_while_paused():
    clock = PlaybackClock(start_ns=T0, now_ns=0, rate=2.0)
    assert clock.bag_time(MS) == T0 + 2 * MS
    assert clock.due(T0 + 4 * MS) == 2 * MS
    clock.pause(MS)
    assert clock.paused and clock.bag_time(50 * MS) == T0 + 2 * MS
    assert clock.due(T0 + 4 * MS) is None
    clock.resume(10 * MS)
    assert clock.due(T0 + 4 * MS) == 11 * MS
    with pytest.raises(ValueError, match='rate'):
        clock.set_rate(-1.0, 10 * MS)


def test_timing_counts_from_run_not_from_construction():
    timeline = FakeTimeline()
    messages = bag([0.0, 2.0])
    playback, sink = play(messages, timeline)
    timeline.now = 50 * MS  # e.g. the player waited for subscribers
    playback.run()
    assert [t for t, _ in sink.messages] == [50 * MS, 52 * MS]


@pytest.mark.parametrize('batch', [1, 4, 50, 256], ids=['single', 'partial', 'exact', 'wide'])
def test_read_ahead_yields_everything_in_order_then_the_source_error(batch):
    def source():
        yield from range(50)
        raise ValueError('damaged chunk')

    items = []
    with pytest.raises(ValueError, match='damaged chunk'):
        for item in read_ahead(source(), size=4, batch=batch):
            items.append(item)
    assert items == list(range(50))


@pytest.mark.parametrize('batch', [1, 3, 256], ids=['single', 'partial', 'wide'])
def test_read_ahead_yields_every_item_of_a_source_that_ends(batch):
    assert list(read_ahead(iter(range(10)), size=2, batch=batch)) == list(range(10))


def test_closing_a_read_ahead_stops_its_thread_and_closes_the_source():
    closed = threading.Event()

    def endless():
        try:
            while True:
                yield 0
        finally:
            closed.set()

    iterator = read_ahead(endless(), size=2)
    assert next(iterator) == 0
    iterator.close()
    assert closed.wait(timeout=10.0)


def test_playback_reads_through_a_read_ahead_and_closes_it_when_stopped():
    timeline = FakeTimeline()
    messages = bag([0.0, 1.0, 2.0])
    sink = RecordingSink(timeline)
    closed = threading.Event()

    def source():
        try:
            yield from messages
        finally:
            closed.set()

    playback = Playback(lambda: read_ahead(source(), size=1), start_ns=T0, sink=sink,
                        options=PlaybackOptions(), timeline=timeline)
    sink._on_message = lambda count: playback.stop() if count == 2 else None
    assert playback.run() is False
    assert [m for _, m in sink.messages] == messages[:2]
    assert closed.wait(timeout=10.0)


US = 1_000  # [ns]


def test_wake_margin_follows_the_quantile_of_the_lateness():
    # exponential lateness, mean 10 us: its 0.9 quantile is 10 us * ln 10 = 23 us
    lateness = np.random.default_rng(18).exponential(10 * US, size=40_000)
    margin = WakeMargin(quantile=0.9, step_ns=US, limit_ns=100 * US)
    track = [margin.update(round(late)) for late in lateness]
    # within one up-step (9 us) of the quantile, on average over the second half
    assert np.mean(track[20_000:]) == pytest.approx(10 * US * np.log(10), abs=9 * US)


def test_wake_margin_stays_within_zero_and_its_limit():
    margin = WakeMargin(quantile=0.9, step_ns=US, limit_ns=20 * US)
    assert max(margin.update(5 * MS) for _ in range(100)) == 20 * US  # a loaded machine
    assert min(margin.update(0) for _ in range(100)) == 0
    with pytest.raises(ValueError, match='quantile'):
        WakeMargin(quantile=1.0)


def test_a_wait_within_the_margin_spins_to_its_deadline():
    timeline = MonotonicTimeline()
    timeline.margin.margin_ns = SPIN_NS
    condition = threading.Condition()
    with condition:
        timeline.wait(condition, 1)  # sets the timer slack (a first call takes ~0.1 ms)
        start = time.monotonic_ns()
        timeline.wait(condition, SPIN_NS // 2)
        assert time.monotonic_ns() - start >= SPIN_NS // 2


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='timer slack is Linux')
def test_the_waiting_thread_gets_a_fine_timer_slack():
    slack = []

    def wait():
        condition = threading.Condition()
        with condition:
            MonotonicTimeline().wait(condition, 1_000)
        slack.append(ctypes.CDLL(None).prctl(30, 0, 0, 0, 0))  # PR_GET_TIMERSLACK

    thread = threading.Thread(target=wait)
    thread.start()
    thread.join()
    assert slack == [TIMER_SLACK_NS]
