"""Core tests of the command safety: gate (newest wins, conflict) and the commander monitor."""

import pytest

from pms_driver.safety import CommandGate, CommanderMonitor, SafetyLimits

DT = 0.001  # [s] one sample at 1 kHz


def feed(monitor, sequences, *, start=0.0):
    """Observe ``sequences`` one sample apart; return the conflict after each."""
    return [monitor.observe(n, now=start + k * DT) for k, n in enumerate(sequences)]


def test_one_writer_never_conflicts_even_with_lost_messages():
    monitor = CommanderMonitor(window=0.5)
    assert not any(feed(monitor, [1, 2, 3, 7, 8, 20, 21]))
    assert monitor.writers == 1


def test_a_restarted_writer_is_not_a_second_commander():
    monitor = CommanderMonitor(window=0.5)
    feed(monitor, range(1, 1001))
    assert not any(feed(monitor, range(1, 100), start=1.2))  # numbers from 1 again


def test_two_interleaved_writers_conflict_until_one_is_silent_for_the_window():
    monitor = CommanderMonitor(window=0.1)
    feed(monitor, range(500, 600))
    both = [n for pair in zip(range(600, 650), range(1, 51)) for n in pair]
    assert feed(monitor, both, start=0.1)[-1]
    assert monitor.writers == 2
    alone = feed(monitor, range(650, 1000), start=0.2)  # the second one stopped
    assert alone[0] and not alone[-1]
    assert alone.index(False) * DT == pytest.approx(0.1, abs=2 * DT)


def test_the_first_writer_is_known_in_a_conflict():
    monitor = CommanderMonitor(window=0.5)
    feed(monitor, [10, 11])
    assert monitor.observe(1, now=0.01) is False and not monitor.from_first_writer
    assert monitor.observe(12, now=0.011) is True and monitor.from_first_writer
    assert monitor.observe(2, now=0.012) is True and not monitor.from_first_writer


def test_writers_with_equal_numbers_still_conflict():
    monitor = CommanderMonitor(window=0.5)
    assert feed(monitor, [1, 1, 2, 2, 3, 3])[-1]


def test_clear_forgets_the_writers():
    monitor = CommanderMonitor(window=60.0)
    feed(monitor, [5, 1, 6, 2])
    assert monitor.conflict
    monitor.clear()
    assert not monitor.observe(7, now=1.0)


def test_window_must_be_positive():
    with pytest.raises(ValueError, match='window'):
        CommanderMonitor(window=0.0)


def test_gate_holds_zero_volts_in_a_conflict_and_counts_superseded_commands():
    gate = CommandGate(SafetyLimits(), now=0.0)
    gate.offer(1.0, now=0.0)
    assert gate.select(now=0.0) == 1.0
    for value in (0.1, 0.2, 0.3):
        gate.offer(value, now=0.0005)
    assert gate.superseded == 2 and gate.select(now=0.001) == 0.3  # newest wins
    gate.conflict = True
    assert gate.select(now=0.001) == 0.0
    gate.conflict = False
    assert gate.select(now=0.001) == 0.3
