"""Bad input for the node, with the test's own types (no graphloc code):

    python tests/ros2/badpub.py ODOM_TOPIC IMU_TOPIC --seconds 8 --good-after 4

- a publisher of sensor_msgs/msg/Imu on ODOM_TOPIC, which the node reads as
  nav_msgs/msg/Odometry (a topic whose type does not match the configuration);
- a best-effort, volatile publisher on /tf_static, where tf2 listens reliable and
  transient local (incompatible QoS); so no mount ever arrives:
- Imu messages on IMU_TOPIC in frame imu_link, which no transform reaches (no /tf_static);
- after ``--good-after`` s, from a second participant, valid Odometry on ODOM_TOPIC: the
  node, still running, fuses it and publishes odometry/filtered.
Stamps are wall-clock time (the node runs without sim time here).
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rmw import Participant, qos  # noqa: E402
from ros2_msgs import Imu, Odometry, TFMessage, TransformStamped, stamp  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("odom_topic")
    ap.add_argument("imu_topic")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--good-after", type=float, default=4.0)
    args = ap.parse_args()
    bad = Participant()
    wrong_type = bad.writer(args.odom_topic, Imu)
    tf_static = bad.writer("/tf_static", TFMessage, qos(reliable=False, depth=1))
    ts = TransformStamped(child_frame_id="imu_link")
    ts.header.frame_id = "base_link"
    imu = bad.writer(args.imu_topic, Imu)
    good = None
    start = time.monotonic()
    n = 0
    while (elapsed := time.monotonic() - start) < args.seconds:
        now = time.time()
        m = Imu(orientation_covariance=[1e-3, 0, 0, 0, 1e-3, 0, 0, 0, 1e-3],
                angular_velocity_covariance=[1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4],
                linear_acceleration_covariance=[1e-2, 0, 0, 0, 1e-2, 0, 0, 0, 1e-2])
        m.header.stamp, m.header.frame_id = stamp(now), "imu_link"
        m.linear_acceleration.z = 9.81
        imu.write(m)
        wrong_type.write(m)
        if n % 10 == 0:
            tf_static.write(TFMessage(transforms=[ts]))
        if elapsed >= args.good_after and n % 3 == 0:
            if good is None:
                good = Participant().writer(args.odom_topic, Odometry)
                print(f"badpub: valid odometry from {elapsed:.1f} s", flush=True)
            o = Odometry(child_frame_id="base_link")
            o.header.stamp, o.header.frame_id = stamp(now), "odom"
            o.twist.twist.linear.x = 0.5
            o.twist.covariance = [1e-3 if i % 7 == 0 else 0.0 for i in range(36)]
            good.write(o)
        n += 1
        time.sleep(1 / 30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
