"""graphloc as a ROS 2 node over DDS (Cyclone DDS's Python binding), without rclpy.

    graphloc node --ros2 [-c CONFIG] [--params-file FILE] [--node-name NAME] [-e ESTIMATOR]
                  [--ros-args -r FROM:=TO -p use_sim_time:=true ...]

Everything but the transport is the ROS 1 node's: LiveFilter (live.py) queues, validates
and fuses; convert.py reads messages with the offline converters and builds the outputs.
Here: the sensor topics, /tf_static and /tf, and /clock when ``use_sim_time`` is set, in;
``odometry/filtered``, the world -> base_link transform on /tf and /diagnostics out, at the
configured ``frequency`` of ROS time (sim time: /clock's, as rclcpp timers run on it).

Bad input gets one log line and a /diagnostics entry each, and the node keeps running: a
publisher of another type on a configured topic (seen in DDS discovery: it never matches),
a publisher whose QoS cannot match ours (incompatible QoS), and a sensor frame no
transform reaches (no /tf_static: its messages are dropped as ``no_transform``).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

from graphloc.config import Sensor
from graphloc.config.robot_localization import ros_bool
from graphloc.counts import Reason
from graphloc.errors import ConfigError
from graphloc.ros import dds
from graphloc.ros.convert import (
    odometry_msg,
    sensor_frames,
    stamp,
    transform_msg,
    world_transform,
)
from graphloc.ros.dds_types import dds_type, dds_type_name, deserialize, ros_type_name
from graphloc.ros.live import (
    NODE_ESTIMATORS,
    LiveFilter,
    check_live_estimator,
    live_filter_for,
    print_node_summary,
    sensor_names,
)
from graphloc.ros.params import config_from_parameters
from graphloc.ros.ros2_args import ROS_ARGS, RosArgs, node_parameters, parse_ros_args
from graphloc.ros.ros2_clock import RosClock, TfBuffer
from graphloc.sources.decode import CONVERTERS, MSGTYPES
from graphloc.sources.rosbag import TF_MSGTYPE

ODOMETRY, TF_STAMPED = "nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped"
TIME, CLOCK = "builtin_interfaces/msg/Time", "rosgraph_msgs/msg/Clock"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
STATUS, KEY_VALUE = "diagnostic_msgs/msg/DiagnosticStatus", "diagnostic_msgs/msg/KeyValue"
OK, WARN, ERROR = 0, 1, 2  # DiagnosticStatus levels
DIAGNOSTICS_PERIOD = 1.0  # s of ROS time, as diagnostic_updater publishes

log = logging.getLogger("graphloc.ros2")


class Ros2Node:
    """DDS readers -> LiveFilter -> odometry/filtered, /tf and /diagnostics."""

    def __init__(self, live: LiveFilter, estimator: str, args: RosArgs, sim_time: bool,
                 publish_tf: bool = True, localhost: bool = False):
        self.live, self.name, self.args = live, estimator, args
        self.config = live.config
        frames = self.config.frames
        self.world, self.base_link, self.odom = (frames.world_frame, frames.base_link_frame,
                                                 frames.odom_frame)
        self.publish_tf = publish_tf
        self.clock = RosClock(sim_time)
        self._arrived = threading.Event()  # a message a smoother fuses at once
        self.tf = TfBuffer()
        live.lookup = self.tf.lookup
        self.alerts: dict[str, str] = {}  # diagnostics entry -> what is wrong, for /diagnostics
        self._logged: set[Any] = set()
        self._log_lock = threading.Lock()
        self._frames: dict[str, tuple[str, ...]] = {}
        self._no_transform: dict[str, tuple[int, int]] = {}  # sensor -> (no_transform, passed)
        self.tf_failures = 0
        dp, self.dds_config = dds.participant(dds.domain_id(), localhost)
        self.dds = dds.Endpoints(dp)
        self._expected: dict[str, tuple[str, str, str]] = {}  # dds topic -> (topic, type, who)
        self._type_conflicts: dict[str, str] = {}  # topic -> who, from incompatible-QoS
        self._subscribe()
        self.odom_pub = self.dds.writer(args.resolve("odometry/filtered"), ODOMETRY, dds.DEFAULT)
        self.tf_pub = self.dds.writer(args.resolve("/tf"), TF_MSGTYPE, dds.TF)
        self.diag_pub = self.dds.writer(args.resolve("/diagnostics"), DIAGNOSTICS, dds.DEFAULT)
        self._publications = self.dds.publications()

    # -- in ------------------------------------------------------------------------------

    def _read(self, topic: str, ros_type: str, profile: dict, who: str, on_bytes: Any) -> None:
        self._expected[dds.dds_topic_name(topic)] = (topic, ros_type, who)
        self.dds.reader(topic, ros_type, profile, on_bytes,
                        lambda policy: self._incompatible(topic, who, policy, profile))

    def _subscribe(self) -> None:
        by_topic: dict[str, list[Sensor]] = {}
        for sensor in self.config.sensors:
            by_topic.setdefault(self.args.resolve(sensor.topic), []).append(sensor)
        for topic, sensors in by_topic.items():
            kinds = {MSGTYPES[s.kind] for s in sensors}
            if len(kinds) > 1:
                raise ConfigError(f"topic {topic} is read as {', '.join(sorted(kinds))} by "
                                  f"sensors {', '.join(s.name for s in sensors)}: one DDS "
                                  "topic has one type", self.config.source)
            self._read(topic, kinds.pop(), dds.SENSOR_DATA, sensors[0].name,
                       lambda raw, ss=sensors: self._on_sensor(raw, ss))
        self._read(self.args.resolve("/tf_static"), TF_MSGTYPE, dds.TF_STATIC, "tf", self._on_tf)
        # Our own odom -> base_link is not an input: ignore this participant's /tf.
        self._read(self.args.resolve("/tf"), TF_MSGTYPE, {**dds.TF, "ignore_local": True},
                   "tf", self._on_tf)
        if self.clock.sim:
            self._read("/clock", CLOCK, dds.CLOCK, "clock", self._on_clock)

    def _on_sensor(self, raw: bytes, sensors: list[Sensor]) -> None:
        arrival, arrival_ros = time.perf_counter(), self.clock.now()
        try:
            msg = deserialize(raw, MSGTYPES[sensors[0].kind])
        except Exception as exc:  # noqa: BLE001 - a bad message must not stop the node
            for sensor in sensors:
                self._once(("unreadable", sensor.name), logging.WARNING,
                           f"cannot read a message on {sensor.topic}: {exc}")
                self.live.drop(sensor.name, Reason.UNREADABLE)
            return
        for sensor in sensors:
            m = CONVERTERS[sensor.kind](msg, sensor)
            self._frames[sensor.name] = sensor_frames(m)
            self.live.push(m, arrival, arrival_ros)
        if self.live.tick_on_arrival:  # the smoothers: the timer loop fuses it at once
            self._arrived.set()
            self.clock.poke()

    def _on_tf(self, raw: bytes) -> None:
        try:
            self.tf.add(deserialize(raw, TF_MSGTYPE))
        except Exception as exc:  # noqa: BLE001
            self._once(("unreadable", "tf"), logging.WARNING, f"cannot read a tf message: {exc}")

    def _on_clock(self, raw: bytes) -> None:
        c = deserialize(raw, CLOCK).clock
        self.clock.set(c.sec + 1e-9 * c.nanosec)

    def _check_types(self) -> None:
        """Publishers of another type on our topics: by name from discovery; a type of our
        name whose layout differs only shows as a failed XTypes type match."""
        named = set()
        for dds_topic, dds_type_ in dds.new_publications(self._publications):
            if dds_topic not in self._expected:
                continue
            topic, want, who = self._expected[dds_topic]
            if dds_type_ == dds_type_name(want):
                continue
            named.add(topic)
            text = (f"{topic} has a publisher of {ros_type_name(dds_type_)}, but '{who}' "
                    f"reads {want}: its messages are not received")
            self.alerts[who] = text
            self._once(("type", dds_topic, dds_type_), logging.ERROR, text)
        for topic, who in list(self._type_conflicts.items()):
            del self._type_conflicts[topic]
            with self._log_lock:
                seen = {k[1] for k in self._logged if isinstance(k, tuple) and k[0] == "type"}
            if topic in named or dds.dds_topic_name(topic) in seen:
                continue
            text = (f"{topic} has a publisher whose type has our type's name but another "
                    f"layout (XTypes type match failed): its messages are not received")
            self.alerts[who] = text
            self._once(("layout", topic), logging.ERROR, text)

    def _incompatible(self, topic: str, who: str, policy: str, profile: dict) -> None:
        if policy == dds.TYPE_CONSISTENCY:  # another type: discovery names it (_check_types)
            self._type_conflicts[topic] = who
            return
        ours = (f"{'reliable' if profile['reliable'] else 'best effort'}, "
                f"{'transient local' if profile.get('transient_local') else 'volatile'}")
        text = (f"{topic} has a publisher with incompatible QoS ({policy}; this subscription "
                f"is {ours}, XCDR1): its messages are not received")
        self.alerts[who] = text
        self._once(("qos", topic, policy), logging.ERROR, text)

    def _once(self, key: Any, level: int, text: str) -> None:
        """Log a condition the first time it is seen: one line per cause, not per message
        (from the DDS threads and the timer alike)."""
        with self._log_lock:
            if key in self._logged:
                return
            self._logged.add(key)
        log.log(level, text)

    # -- out -----------------------------------------------------------------------------

    def spin(self, stop: threading.Event) -> None:
        """The timer: ``frequency`` Hz of ROS time until ``stop`` is set; a smoother also
        ticks when a message arrives and when a held one comes in stamp order
        (LiveFilter.next_due)."""
        period = 1.0 / self.config.ekf.frequency
        next_tick, next_diag, next_discovery = -math.inf, -math.inf, 0.0
        while not stop.is_set():
            if time.monotonic() >= next_discovery:  # twice a second of wall time
                next_discovery = time.monotonic() + 0.5
                self._check_types()
            now = self.clock.now()
            due = self.live.next_due()
            wake = next_tick if due is None else min(next_tick, due)
            if now < wake and not self._arrived.is_set():
                self.clock.wait(wake, 0.05)
                continue
            if self.clock.sim and now == 0.0:  # no /clock yet: ROS time stands still
                self.clock.wait(1e-9, 0.05)
                continue
            if now >= next_tick:
                next_tick = now + period if now - next_tick > period else next_tick + period
            self._arrived.clear()
            self._tick(now)
            if now >= next_diag:
                next_diag = now + DIAGNOSTICS_PERIOD
                self._publish_diagnostics(now)

    def _tick(self, now: float) -> None:
        try:
            state = self.live.tick(now)
        except Exception as exc:  # noqa: BLE001 - report, keep the node alive
            self._once(("tick", type(exc).__name__), logging.ERROR,
                       f"graphloc {self.name}: {type(exc).__name__}: {exc}")
            state = None
        for err in self.live.errors:
            self._once(("estimator", err.split(":")[0]), logging.ERROR, f"graphloc {err}")
        self.live.errors.clear()
        if state is not None:
            self.odom_pub.write(odometry_msg(dds_type(ODOMETRY), dds_type(TIME), state,
                                             self.world, self.base_link))
            if self.publish_tf:
                self._publish_tf(state)
            self.live.mark_published(state)

    def _publish_tf(self, state: Any) -> None:
        tf = world_transform(state, self.config.frames,
                             lambda: self.tf.lookup(self.odom, self.base_link))
        if tf is None:
            self.tf_failures += 1
            self._once("map_odom", logging.WARNING, f"no {self.odom} -> {self.base_link} "
                       "transform on /tf: not publishing map -> odom")
            return
        parent, child, transform = tf
        ts = transform_msg(dds_type(TF_STAMPED), dds_type(TIME), state.t, parent, child,
                           transform)
        self.tf_pub.write(dds_type(TF_MSGTYPE)(transforms=[ts]))

    def _log_drops(self, status: dict[str, Any]) -> None:
        """One line per sensor and drop reason, the first time it is seen; a sensor losing
        messages to a missing transform is an ERROR in /diagnostics until one is fused."""
        for name, counts in status["sensors"].items():
            frames = "', '".join(self._frames.get(name, ("?",)))
            no_tf = (f"sensor '{name}': no transform from '{frames}' to '{self.base_link}' "
                     "(nothing on /tf_static or /tf reaches it): its messages are dropped")
            for reason in counts.get("dropped", {}):
                text = no_tf if reason == "no_transform" else \
                    f"sensor '{name}': dropping messages ({reason})"
                self._once(("drop", name, reason), logging.WARNING, text)
            seen = (counts.get("dropped", {}).get("no_transform", 0), counts.get("passed", 0))
            before = self._no_transform.get(name, (0, 0))
            if seen[0] > before[0]:
                self.alerts.setdefault(name, no_tf)
            elif seen[1] > before[1] and self.alerts.get(name) == no_tf:
                del self.alerts[name]  # fused again: the transform has come
            self._no_transform[name] = seen

    def _publish_diagnostics(self, now: float) -> None:
        status = self.live.status(now)
        self._log_drops(status)
        S, KV = dds_type(STATUS), dds_type(KEY_VALUE)  # noqa: N806 - ROS message classes
        node, lat = self.args.fq_name, status["latency"]
        top = S(name=f"{node}: filter", hardware_id=self.name,
                level=OK if status["initialized"] else WARN,
                message="fusing" if status["initialized"] else
                "waiting for sensors / transforms")
        top.values = [KV(key=k, value=str(v)) for k, v in (
            ("estimator", self.name), ("queued", status["queued"]),
            ("latency_p50_ms", lat["p50_ms"]), ("latency_p99_ms", lat["p99_ms"]),
            ("latency_samples", lat["count"]), ("tf_failures", self.tf_failures),
            ("transport", "ROS 2 / DDS"))]
        statuses = [top]
        for name, s in status["sensors"].items():
            alert = self.alerts.get(name)
            level = ERROR if alert else WARN if s["timed_out"] else OK
            d = S(name=f"{node}: {name}", hardware_id=s["topic"], level=level,
                  message=alert or ("timed out" if s["timed_out"] else "ok"))
            d.values = [KV(key=k, value=str(s.get(k))) for k in
                        ("topic", "read", "passed", "age_s", "timeout_s")]
            d.values += [KV(key=f"dropped_{r}", value=str(n)) for r, n in s["dropped"].items()]
            d.values += [KV(key=f"issue_{r}", value=str(n)) for r, n in s["issues"].items()]
            statuses.append(d)
        for who in ("tf", "clock"):
            if who in self.alerts:
                statuses.append(S(name=f"{node}: {who}", level=ERROR, message=self.alerts[who]))
        msg = dds_type(DIAGNOSTICS)(status=statuses)
        msg.header.stamp = stamp(dds_type(TIME), now)
        self.diag_pub.write(msg)

    def summary(self) -> dict[str, Any]:
        now = self.clock.now()
        return {"node": self.args.fq_name, "estimator": self.name, "transport": "ros2",
                "dds_config": self.dds_config, "ros_time": now, "sim_time": self.clock.sim,
                "alerts": dict(self.alerts), **self.live.summary(now)}


def run_node2(
    config_path: str | Path | None,
    estimator: str = "ekf",
    static_transforms: str | Path | None = None,
    node_name: str | None = None,
    params_file: str | Path | None = None,
    publish_tf: bool = True,
    reorder_window: float | None = None,
    tf_wait: float = 1.0,
    ros_args: list[str] | None = None,
    localhost: bool | None = None,
    no_wait_for: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Run until SIGINT/SIGTERM; returns the summary it printed (as the ROS 1 node)."""
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(created).3f] "
                        "[graphloc]: %(message)s")
    check_live_estimator(estimator)
    args = parse_ros_args(ros_args or [], node_name)
    if params_file is not None:
        args.params_files.insert(0, Path(params_file))
    params = node_parameters(args)
    config = config_from_parameters(params, args.fq_name, config_path, static_transforms)
    sim_time = ros_bool(params.get("use_sim_time", False), ROS_ARGS, "use_sim_time")
    if not ros_bool(params.get("publish_tf", True), ROS_ARGS, "publish_tf"):
        publish_tf = False
    live = live_filter_for(config, estimator, reorder_window, tf_wait,
                           no_wait_for=no_wait_for)
    localhost = dds.localhost_requested() if localhost is None else localhost
    node = Ros2Node(live, estimator, args, sim_time, publish_tf=publish_tf,
                    localhost=localhost)
    log.info(f"{args.fq_name} ({estimator}): {len(config.sensors)} sensors "
             f"({', '.join(args.resolve(s.topic) for s in config.sensors)}), world frame "
             f"{node.world}, {config.ekf.frequency:g} Hz, sim time {sim_time}, "
             f"DDS domain {dds.domain_id()}, {node.dds_config}")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    reading = threading.Thread(target=node.dds.spin, args=(stop,), name="dds", daemon=True)
    reading.start()
    node.spin(stop)
    reading.join(1.0)
    return print_node_summary(estimator, node.summary())


def main(argv: list[str] | None = None) -> int:
    """``python -m graphloc.ros.ros2``: ``graphloc node --ros2``'s options (for launch
    files and tests), then ``--ros-args ...``."""
    import argparse
    import sys

    from graphloc.errors import GraphlocError

    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    ap = argparse.ArgumentParser(prog="graphloc.ros.ros2", description=__doc__.split("\n")[0])
    ap.add_argument("-c", "--config", type=Path, default=None)
    ap.add_argument("-e", "--estimator", default="ekf", choices=NODE_ESTIMATORS)
    ap.add_argument("--static-transforms", type=Path, default=None)
    ap.add_argument("--node-name", default=None)
    ap.add_argument("--params-file", type=Path, default=None)
    ap.add_argument("--no-publish-tf", action="store_true")
    ap.add_argument("--reorder-window", type=float, default=None)
    ap.add_argument("--localhost", action="store_true", default=None)
    ap.add_argument("--no-wait-for", default="")
    args = ap.parse_args(argv[:cut])
    try:
        run_node2(args.config, args.estimator, args.static_transforms, args.node_name,
                  args.params_file, publish_tf=not args.no_publish_tf,
                  reorder_window=args.reorder_window, ros_args=argv[cut:],
                  localhost=args.localhost, no_wait_for=sensor_names(args.no_wait_for))
    except GraphlocError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
