"""The lab's monitor node: what a stage's progress counts (node tier, no processes)."""

import pytest
from rclpy.duration import Duration
from sensor_msgs.msg import JointState

from pms_driver import interface
from pms_ident.lab.runtime import Monitor


@pytest.fixture
def monitored(ros_node, ros_domain):
    """Yield the lab's monitor and ``publish(first, count, effort, period)`` of samples.

    ``publish`` sends samples ``first`` .. ``first + count - 1`` stamped k ``period`` [s],
    with the applied voltage ``effort`` [V], and waits until the monitor holds them.
    """
    monitor = Monitor(ros_domain)
    publisher = ros_node.node.create_publisher(JointState, interface.JOINT_STATES,
                                               interface.SAMPLE_QOS)
    ros_node.spin_until(lambda: publisher.get_subscription_count() == 1,
                        message='the monitor subscribed')

    def publish(first, count, effort, period):
        for k in range(first, first + count):
            sample = JointState(name=['motor'], position=[0.0], velocity=[0.0],
                                effort=[effort])
            sample.header.stamp.sec, sample.header.stamp.nanosec = divmod(
                round(k * period * 1e9), 1_000_000_000)
            publisher.publish(sample)
        assert publisher.wait_for_all_acked(Duration(seconds=10.0))

    try:
        yield monitor, publish
    finally:
        monitor.close()


def test_a_restart_forgets_the_samples_the_last_stage_left_queued(monitored):
    monitor, publish = monitored
    # the last stage's driver, stopping: 1.5 s of samples reach the monitor's queue while
    # the lab is between stages and does not spin it
    publish(0, 1500, 1.0, 0.001)
    monitor.restart()
    for _ in range(100):  # the new stage follows its own samples: there are none yet
        monitor.spin_once(timeout=0.0)
    assert (monitor.samples, monitor.first_stamp, monitor.active_elapsed) == (0, None, 0.0)


def test_a_step_over_before_the_experiment_restart_still_counts_its_time(monitored):
    # a realtime rig: the controller's step starts before the lab restarts the experiment
    # time, and on an ideal plant it can be over (exactly 0 V) by then
    monitor, publish = monitored
    publish(0, 10, 0.0, 0.002)  # the driver alone
    publish(10, 45, 1.5, 0.002)  # the step
    publish(55, 100, 0.0, 0.002)  # on the setpoint at exactly 0 V
    while monitor.samples < 155:
        monitor.spin_once(timeout=1.0)
    monitor.restart(forget_queued=False)  # the experiment begins now
    publish(155, 300, 0.0, 0.002)
    while monitor.samples < 300:
        monitor.spin_once(timeout=1.0)
    assert monitor.elapsed == pytest.approx(299 * 0.002)
    assert monitor.active_elapsed == pytest.approx((454 - 10) * 0.002)
