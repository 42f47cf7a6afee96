"""The lab's monitor node: what a stage's progress counts (node tier, no processes)."""

from rclpy.duration import Duration
from sensor_msgs.msg import JointState

from pms_driver import interface
from pms_ident.lab.runtime import Monitor


def test_a_restart_forgets_the_samples_the_last_stage_left_queued(ros_node, ros_domain):
    monitor = Monitor(ros_domain)
    try:
        publisher = ros_node.node.create_publisher(JointState, interface.JOINT_STATES,
                                                   interface.SAMPLE_QOS)
        ros_node.spin_until(lambda: publisher.get_subscription_count() == 1,
                            message='the monitor subscribed')
        # the last stage's driver, stopping: 1.5 s of samples reach the monitor's queue
        # while the lab is between stages and does not spin it
        for k in range(1500):
            sample = JointState(name=['motor'], position=[0.0], velocity=[0.0], effort=[1.0])
            sample.header.stamp.sec, sample.header.stamp.nanosec = divmod(k * 1_000_000,
                                                                          1_000_000_000)
            publisher.publish(sample)
        assert publisher.wait_for_all_acked(Duration(seconds=10.0))
        monitor.restart()
        for _ in range(100):  # the new stage follows its own samples: there are none yet
            monitor.spin_once(timeout=0.0)
        assert (monitor.samples, monitor.first_stamp, monitor.active_elapsed) == (0, None, 0.0)
    finally:
        monitor.close()
