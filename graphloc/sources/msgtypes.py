"""Message types graphloc reads and writes, on top of rosbags' own type stores.

ackermann_msgs is not in rosbags' stores, so it is registered here from its message
definitions (ackermann_msgs 1.0/2.0, identical in ROS 1 and ROS 2); so is tf2_msgs/TFMessage,
which rosbags' ROS 1 store lacks (needed to write /tf and /tf_static in ROS 1 bags).
"""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

ACKERMANN_DRIVE = """
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
"""

ACKERMANN_DRIVE_STAMPED = """
std_msgs/Header header
AckermannDrive drive
"""

TF_MESSAGE = """
geometry_msgs/TransformStamped[] transforms
"""

EXTRA_TYPES = {
    "ackermann_msgs/msg/AckermannDrive": ACKERMANN_DRIVE,
    "ackermann_msgs/msg/AckermannDriveStamped": ACKERMANN_DRIVE_STAMPED,
}


@cache
def typestore(ros_version: int = 2) -> Typestore:
    """rosbags' ROS 1 (noetic) or ROS 2 (humble) type store, with ackermann_msgs added."""
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in EXTRA_TYPES.items():
        types.update(get_types_from_msg(text, name))
    if "tf2_msgs/msg/TFMessage" not in store.types:
        types.update(get_types_from_msg(TF_MESSAGE, "tf2_msgs/msg/TFMessage"))
    store.register(types)
    return store
