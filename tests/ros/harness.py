"""The test's own ROS node, as robot_localization's bag test has one (run as a subprocess).

    python tests/ros/harness.py OUT.json STATIC_TRANSFORMS.yaml TOPIC [TOPIC ...]

Publishes the static transforms of the YAML file (graphloc's static_transforms list) with
tf2_ros's StaticTransformBroadcaster, as ``static_transform_publisher`` would (Debian
ships no such binary), records the last nav_msgs/Odometry and the message count of every
TOPIC and the last /diagnostics array, and writes them to OUT.json on shutdown (SIGINT).
"""

from __future__ import annotations

import json
import sys
import time

import yaml

from graphloc.frames import rpy_to_quat
from graphloc.ros import ensure_ros

ensure_ros()
import rospy  # noqa: E402
import tf2_ros  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402


def static_transforms(path: str) -> list[TransformStamped]:
    out = []
    for st in yaml.safe_load(open(path))["static_transforms"]:
        msg = TransformStamped()
        msg.header.frame_id, msg.child_frame_id = st["parent"], st["child"]
        t = msg.transform.translation
        t.x, t.y, t.z = st.get("translation", (0.0, 0.0, 0.0))
        q = st.get("quaternion") or rpy_to_quat(*st.get("rpy", (0.0, 0.0, 0.0)))
        r = msg.transform.rotation
        r.x, r.y, r.z, r.w = (float(v) for v in q)
        out.append(msg)
    return out


def main() -> None:
    out_path, transforms, topics = sys.argv[1], sys.argv[2], sys.argv[3:]
    rospy.init_node("graphloc_test_harness", argv=sys.argv[:1])
    broadcaster = tf2_ros.StaticTransformBroadcaster()
    broadcaster.sendTransform(static_transforms(transforms))
    record: dict = {topic: {"count": 0, "last": None, "first_wall": None, "last_wall": None}
                    for topic in topics}
    record["/diagnostics"] = {}

    def on_odometry(msg: Odometry, topic: str) -> None:
        r = record[topic]
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        r["count"] += 1
        r["last"] = {"t": msg.header.stamp.to_sec(), "frame_id": msg.header.frame_id,
                     "child_frame_id": msg.child_frame_id, "position": [p.x, p.y, p.z],
                     "orientation": [q.x, q.y, q.z, q.w]}
        r["last_wall"] = time.time()
        r["first_wall"] = r["first_wall"] or r["last_wall"]

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for s in msg.status:
            record["/diagnostics"][s.name] = {
                "level": int.from_bytes(s.level, "little") if isinstance(s.level, bytes)
                else int(s.level),
                "message": s.message, "values": {kv.key: kv.value for kv in s.values}}

    subs = [rospy.Subscriber(t, Odometry, on_odometry, callback_args=t, queue_size=50)
            for t in topics]
    subs.append(rospy.Subscriber("/diagnostics", DiagnosticArray, on_diagnostics))
    tf_buffer = tf2_ros.Buffer()
    tf2_ros.TransformListener(tf_buffer)

    def write() -> None:
        try:  # the node's odom -> base_link, as a tf user sees it
            ts = tf_buffer.lookup_transform("odom", "base_link", rospy.Time(0))
            record["tf_odom_base_link"] = [ts.transform.translation.x,
                                           ts.transform.translation.y,
                                           ts.transform.translation.z]
        except tf2_ros.TransformException as exc:
            record["tf_odom_base_link"] = str(exc)
        with open(out_path, "w") as f:
            json.dump(record, f)

    rospy.on_shutdown(write)
    rospy.spin()


if __name__ == "__main__":
    main()
