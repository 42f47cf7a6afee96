"""Core tests of the stamped setpoint pairing (no rclpy)."""

from pms_controllers.stamped_setpoints import StampedSetpoints

MS = 1_000_000  # [ns]


def test_without_a_source_every_sample_is_answered_at_once():
    pairing = StampedSetpoints()
    assert pairing.ready(previous_ns=5 * MS)
    assert pairing.take(6 * MS) is None


def test_a_probe_is_no_answer_to_the_sample_with_its_stamp():
    pairing = StampedSetpoints()
    pairing.probe()  # stamped 0, as lockstep's sample 0
    assert not pairing.ready(previous_ns=0)
    pairing.add(0, 1.5)
    assert pairing.ready(previous_ns=0)


def test_the_answer_to_a_sample_acts_from_the_next_sample():
    pairing = StampedSetpoints()
    pairing.add(0, 1.0)
    pairing.add(1 * MS, 2.0)
    assert pairing.take(1 * MS) == 1.0  # not 2.0, though it has arrived
    assert pairing.take(1 * MS) is None  # used up
    assert pairing.take(3 * MS) == 2.0


def test_a_refused_value_still_answers_its_sample():
    pairing = StampedSetpoints()
    pairing.add(0, 1.0)
    pairing.add(1 * MS, None)
    assert pairing.ready(previous_ns=1 * MS)
    assert pairing.take(2 * MS) == 1.0  # the setpoint stays


def test_a_sample_skipped_by_the_controller_takes_the_newest_setpoint_before_it():
    pairing = StampedSetpoints()
    for k, value in enumerate((1.0, 2.0, 3.0)):
        pairing.add(k * MS, value)
    assert pairing.take(3 * MS) == 3.0


def test_setpoints_from_two_writers_are_kept_in_stamp_order():
    pairing = StampedSetpoints()
    pairing.add(2 * MS, 3.0)
    pairing.add(1 * MS, 2.0)
    assert pairing.take(2 * MS) == 2.0
    assert pairing.take(3 * MS) == 3.0


def test_once_the_source_left_samples_no_longer_wait():
    pairing = StampedSetpoints()
    pairing.add(0, 1.0)
    assert not pairing.ready(previous_ns=1 * MS)
    pairing.source_left()
    assert pairing.ready(previous_ns=1 * MS)
    pairing.add(1 * MS, 2.0)  # it came back
    assert not pairing.ready(previous_ns=2 * MS)
