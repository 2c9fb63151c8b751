"""graphloc as a ROS 1 node, a drop-in for robot_localization's ekf_node.

    graphloc node --config FILE [--estimator ekf|isam2|fixed_lag] [--node-name NAME]
    python -m graphloc.ros.node --config FILE ...   (rosrun/roslaunch friendly; takes
                                                      name:=value remappings and __name:=)

Same topics as ekf_node: subscribes to the configured sensor topics, publishes
nav_msgs/Odometry on ``odometry/filtered`` and the world -> base_link transform on /tf
(world_frame == odom_frame: odom -> base_link; == map_frame: map -> odom, through the
odom -> base_link another node publishes), and diagnostic_msgs/DiagnosticArray on
/diagnostics (per sensor: counts, drops and why, age and timeout; latency p50/p99). The EKF
fuses on its timer, as ekf_node; a smoother also as each message arrives. With
a node name, the parameters a robot_localization launch file loaded into /<node name>
configure it. /use_sim_time is honoured by rospy itself.

In a robot_localization launch file, keep the <rosparam> and start this in the node's place:

    <rosparam command="load" file="$(find my_robot)/ekf.yaml" ns="ekf_se"/>
    $ graphloc node --node-name ekf_se        (or, from a wrapper package's script:
                                               exec python -m graphloc.ros.node "$@")

The ROS 1 Python packages are Debian's (built for /usr/bin/python3, 3.11). graphloc's venv
runs 3.11 too, so ``ensure_ros`` appends their directory to sys.path, here and only here;
running /usr/bin/python3 with the venv's site-packages works as well and is no faster
(both import gtsam, rosbags and rospy in ~0.55 s), but would run graphloc on a Python it
was not installed for.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

from graphloc.counts import Reason
from graphloc.errors import GraphlocError
from graphloc.frames import Transform
from graphloc.ros import ensure_ros
from graphloc.ros.convert import (
    measurement_from_bytes,
    odometry_msg,
    ros1_type,
    transform_from_msg,
    transform_msg,
    world_transform,
)
from graphloc.ros.live import (
    NODE_ESTIMATORS,
    EstimatorFactory,
    LiveFilter,
    check_live_estimator,
    live_filter_for,
    print_node_summary,
    sensor_names,
)
from graphloc.ros.params import config_from_parameters

ensure_ros()
import rospy  # noqa: E402
import tf2_ros  # noqa: E402
from geometry_msgs.msg import TransformStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

try:  # diagnostic_msgs is a separate Debian package; fall back to JSON text without it
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
except ImportError:  # pragma: no cover - exercised only without python3-diagnostic-msgs
    DiagnosticArray = None
    from std_msgs.msg import String

DIAGNOSTICS_PERIOD = 1.0  # s of ROS time, as diagnostic_updater publishes


class GraphlocNode:
    """Subscriptions -> LiveFilter -> odometry/filtered, tf and diagnostics."""

    def __init__(self, live: LiveFilter, estimator_name: str, publish_tf: bool = True):
        self.live = live
        self.name = estimator_name
        self.config = live.config
        frames = self.config.frames
        self.world, self.base_link = frames.world_frame, frames.base_link_frame
        self.odom, self.map = frames.odom_frame, frames.map_frame
        self.publish_tf = publish_tf
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(30.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        live.lookup = self._lookup
        self.odom_pub = rospy.Publisher("odometry/filtered", Odometry, queue_size=10)
        self.tf_pub = tf2_ros.TransformBroadcaster()
        if DiagnosticArray is not None:
            self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=2)
        else:  # pragma: no cover
            self.diag_pub = rospy.Publisher("~status", String, queue_size=2)
        self._next_diag = -math.inf
        self.tf_failures = 0
        self.subscribers = []
        by_topic: dict[str, list[Any]] = {}
        for sensor in self.config.sensors:
            by_topic.setdefault(sensor.topic, []).append(sensor)
        for topic, sensors in by_topic.items():
            # AnyMsg: the bytes go through the offline reader's converters (convert.py).
            self.subscribers.append(rospy.Subscriber(
                topic, rospy.AnyMsg, self._callback, callback_args=sensors, queue_size=200))
        self._step_lock = threading.Lock()
        self._wake_at = -math.inf  # a smoother's pending one-shot tick (ROS time)
        period = rospy.Duration(1.0 / self.config.ekf.frequency)
        self.timer = rospy.Timer(period, self._tick)

    # -- callbacks -----------------------------------------------------------------------

    def _callback(self, msg: Any, sensors: list[Any]) -> None:
        arrival = time.perf_counter()
        arrival_ros = rospy.get_rostime().to_sec()
        msgtype = msg._connection_header.get("type", "")
        for sensor in sensors:
            want = ros1_type(sensor.kind)
            if msgtype != want:
                rospy.logerr_throttle(10.0, f"{sensor.topic} carries {msgtype}; sensor "
                                      f"'{sensor.name}' ({sensor.kind}) reads {want}")
                self.live.drop(sensor.name, Reason.WRONG_TYPE)
                continue
            try:
                m = measurement_from_bytes(msg._buff, sensor)
            except Exception as exc:  # noqa: BLE001 - a bad message must not stop the node
                rospy.logwarn_throttle(10.0, f"cannot read a {msgtype} on {sensor.topic}: "
                                       f"{exc}")
                self.live.drop(sensor.name, Reason.UNREADABLE)
                continue
            self.live.push(m, arrival, arrival_ros)
        if self.live.tick_on_arrival:  # the smoothers: fused as it lands, in stamp order
            self._step(arrival_ros)

    def _lookup(self, target: str, source: str) -> Transform | None:
        try:
            ts = self.tf_buffer.lookup_transform(target, source, rospy.Time(0))
        except (tf2_ros.LookupException, tf2_ros.ConnectivityException,
                tf2_ros.ExtrapolationException):
            return None
        return transform_from_msg(ts.transform)

    def _tick(self, event: Any) -> None:
        now = rospy.get_rostime().to_sec()
        self._step(now)
        if now >= self._next_diag:
            self._next_diag = now + DIAGNOSTICS_PERIOD
            self._publish_diagnostics(now)

    def _step(self, now: float) -> None:
        """Fuse what is due, publish the estimate; a smoother holding a message for stamp
        order ticks again when it comes due (a one-shot timer), not a timer period later.
        Callbacks and timers run on their own threads: one step at a time."""
        with self._step_lock:
            self._step_locked(now)

    def _step_locked(self, now: float) -> None:
        try:
            state = self.live.tick(now)
        except Exception as exc:  # noqa: BLE001 - report, keep the node alive
            rospy.logerr_throttle(5.0, f"graphloc {self.name}: {type(exc).__name__}: {exc}")
            state = None
        if self.live.errors:
            rospy.logerr_throttle(5.0, f"graphloc {self.name}: {self.live.errors[-1]}")
            self.live.errors.clear()
        if state is not None:
            self.odom_pub.publish(odometry_msg(Odometry, rospy.Time, state, self.world,
                                               self.base_link))
            if self.publish_tf:
                self._publish_tf(state)
            self.live.mark_published(state)
        due = self.live.next_due()
        if due is not None and due > now and not now < self._wake_at <= due:
            self._wake_at = due  # (one pending wake-up at a time: the earliest needed)
            rospy.Timer(rospy.Duration(due - now),
                        lambda _e: self._step(rospy.get_rostime().to_sec()), oneshot=True)

    def _publish_tf(self, state: Any) -> None:
        tf = world_transform(state, self.config.frames,
                             lambda: self._lookup(self.odom, self.base_link))
        if tf is None:
            self.tf_failures += 1
            rospy.logwarn_throttle(10.0, f"no {self.odom} -> {self.base_link} transform; "
                                   f"not publishing {self.map} -> {self.odom}")
            return
        parent, child, transform = tf
        self.tf_pub.sendTransform(transform_msg(TransformStamped, rospy.Time, state.t,
                                                parent, child, transform))

    def _publish_diagnostics(self, now: float) -> None:
        status = self.live.status(now)
        if DiagnosticArray is None:  # pragma: no cover
            self.diag_pub.publish(String(data=json.dumps(status, default=str)))
            return
        arr = DiagnosticArray()
        arr.header.stamp = rospy.Time.from_sec(now) if now > 0 else rospy.Time()
        node = rospy.get_name()
        lat = status["latency"]
        top = DiagnosticStatus(name=f"{node}: filter", hardware_id=self.name)
        top.level = DiagnosticStatus.OK if status["initialized"] else DiagnosticStatus.WARN
        top.message = "fusing" if status["initialized"] else "waiting for sensors / transforms"
        top.values = [KeyValue(k, str(v)) for k, v in (
            ("estimator", self.name), ("queued", status["queued"]),
            ("latency_p50_ms", lat["p50_ms"]), ("latency_p99_ms", lat["p99_ms"]),
            ("latency_samples", lat["count"]), ("tf_failures", self.tf_failures))]
        arr.status.append(top)
        for name, s in status["sensors"].items():
            d = DiagnosticStatus(name=f"{node}: {name}", hardware_id=s["topic"])
            d.level = DiagnosticStatus.WARN if s["timed_out"] else DiagnosticStatus.OK
            d.message = "timed out" if s["timed_out"] else "ok"
            d.values = [KeyValue(k, str(s.get(k))) for k in
                        ("topic", "read", "passed", "age_s", "timeout_s")]
            d.values += [KeyValue(f"dropped_{r}", str(n)) for r, n in s["dropped"].items()]
            d.values += [KeyValue(f"issue_{r}", str(n)) for r, n in s["issues"].items()]
            arr.status.append(d)
        self.diag_pub.publish(arr)

    def summary(self) -> dict[str, Any]:
        now = rospy.get_rostime().to_sec()
        return {
            "node": rospy.get_name(),
            "estimator": self.name,
            "ros_time": now,  # /clock's time under use_sim_time
            "sim_time": bool(rospy.get_param("/use_sim_time", False)),
            **self.live.summary(now),
        }


def _init_node(name: str, argv: list[str]) -> None:
    """rospy.init_node, or one clear error. Without a master rospy warns that it will keep
    trying, then raises from its clock set-up while its registration thread keeps the
    process alive: graphloc would print a traceback and hang. So the master is asked first."""
    import rosgraph

    try:
        online = rosgraph.is_master_online()
    except ValueError as exc:  # (rosgraph's word for a URI it cannot parse)
        raise GraphlocError(f"{exc}: give http://HOST:PORT/ (roscore's is "
                            "http://localhost:11311/)", key="ROS_MASTER_URI") from None
    if not online:
        raise GraphlocError(f"no ROS master at {rosgraph.get_master_uri()}: start roscore "
                            "(or the launch file), or point ROS_MASTER_URI at yours",
                            key="ROS_MASTER_URI")
    try:
        rospy.init_node(name, argv=argv, anonymous=False)
    except rospy.exceptions.ROSInitException as exc:  # the master went away meanwhile
        rospy.signal_shutdown(str(exc))
        raise GraphlocError(f"could not start the node: {exc}", key="ROS_MASTER_URI") from exc


def run_node(
    config_path: str | Path | None,
    estimator: str = "ekf",
    static_transforms: str | Path | None = None,
    node_name: str | None = None,
    publish_tf: bool = True,
    reorder_window: float | None = None,
    tf_wait: float = 1.0,
    argv: list[str] | None = None,
    factory: EstimatorFactory | None = None,
    no_wait_for: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run until ROS shuts down (Ctrl-C, rosnode kill); returns the summary it printed.

    ``node_name`` also says where on the parameter server robot_localization parameters
    are read from (/<node name>); without it the node is called ``graphloc`` and reads only
    ``config_path``. ``argv`` may hold ROS remappings (``odometry/filtered:=/other``).
    ``reorder_window`` (s of stamps) is the longest a measurement is held for stamp order
    (default: 0 for the EKF, which fuses a late one as ekf_node does; 0.3 for the smoothers,
    which hold each only until every sensor is past its stamp: graphloc.ros.live).
    ``no_wait_for``: sensors that stamp order does not wait for (the IMU's late samples
    complete the keyframes made before them, others are dropped: graphloc.ros.live).
    ``factory`` replaces
    ``make_estimator(estimator, ...)`` (tests).
    """
    if factory is None:
        check_live_estimator(estimator)
    _init_node(node_name or "graphloc", argv if argv is not None else sys.argv)
    params = rospy.get_param(rospy.get_name(), {}) if node_name else {}
    config = config_from_parameters(params, rospy.get_name(), config_path, static_transforms)
    if params.get("publish_tf") is False:
        publish_tf = False
    if params.get("use_sim_time") and not rospy.get_param("/use_sim_time", False):
        rospy.logwarn(f"{rospy.get_name()}/use_sim_time is set, but ROS 1 reads the global "
                      "/use_sim_time: this node runs on the wall clock")
    live = live_filter_for(config, estimator, reorder_window, tf_wait, factory, no_wait_for)
    node = GraphlocNode(live, estimator, publish_tf=publish_tf)
    rospy.loginfo(f"graphloc {estimator}: {len(config.sensors)} sensors "
                  f"({', '.join(s.topic for s in config.sensors)}), world frame "
                  f"{node.world}, {config.ekf.frequency:g} Hz, sim time "
                  f"{rospy.get_param('/use_sim_time', False)}")
    rospy.spin()
    return print_node_summary(estimator, node.summary())


def main(argv: list[str] | None = None) -> int:
    """``python -m graphloc.ros.node``: the same options as ``graphloc node``."""
    full = list(sys.argv if argv is None else argv)
    ours = rospy.myargv(full)[1:]  # without name:=value remappings
    ap = argparse.ArgumentParser(prog="graphloc.ros.node", description=__doc__.split("\n")[0])
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--estimator", default="ekf", choices=NODE_ESTIMATORS)
    ap.add_argument("--static-transforms", type=Path, default=None)
    ap.add_argument("--node-name", default=None)
    ap.add_argument("--no-publish-tf", action="store_true")
    ap.add_argument("--reorder-window", type=float, default=None,
                    help="longest hold for stamp order, s (default: 0 ekf, 0.3 smoothers)")
    ap.add_argument("--tf-wait", type=float, default=1.0)
    ap.add_argument("--no-wait-for", default="",
                    help="comma-separated sensors the smoothers' stamp order does not wait "
                         "for (late IMU samples complete their keyframes; others are "
                         "dropped)")
    args = ap.parse_args(ours)
    try:
        run_node(args.config, args.estimator, args.static_transforms, args.node_name,
                 publish_tf=not args.no_publish_tf, reorder_window=args.reorder_window,
                 tf_wait=args.tf_wait, argv=full,
                 no_wait_for=sensor_names(args.no_wait_for))
    except GraphlocError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
