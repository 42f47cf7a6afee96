"""ROS-free rosbag2 bag I/O: MCAP writer and reader, bag metadata, bulk JointState decode.

Bags are rosbag2 directories with ``metadata.yaml`` version 9 and MCAP storage, laid out
as ``ros2 bag record -s mcap`` on Jazzy writes them (SPEC section 3, "Bags"). Nothing here
imports rclpy.
"""

from pms_ident.bag.decode import decode
from pms_ident.bag.joint_states import JointStates, decode_joint_states, read_joint_states
from pms_ident.bag.metadata import INFINITE_NS, TopicInfo, make_qos_profile
from pms_ident.bag.reader import BagInfo, BagMessage, BagReader
from pms_ident.bag.writer import BagWriter

__all__ = [
    'BagInfo', 'BagMessage', 'BagReader', 'BagWriter', 'INFINITE_NS', 'JointStates',
    'TopicInfo', 'decode', 'decode_joint_states', 'make_qos_profile', 'read_joint_states',
]
