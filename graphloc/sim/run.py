"""Simulate a scenario into a ROS log, with a graphloc configuration and the ground truth.

``simulate("tunnel", Path("runs/tunnel.mcap"), seed=3)`` writes

- ``runs/tunnel.mcap``: the sensors' messages, /tf_static (the sensor mounts) and
  /ground_truth (nav_msgs/Odometry of base_link in local ENU about the datum);
- ``runs/tunnel.yaml``: a graphloc configuration for that log (topics, kinds, fuse masks,
  noise as simulated, wheelbase, datum), so ``graphloc run runs/tunnel.mcap --config
  runs/tunnel.yaml`` needs no hand work;
- ``runs/tunnel.truth.tum``: the ground truth at its rate, for evo.

The same scenario and seed give the same messages, byte for byte.
"""

from __future__ import annotations

import math
import shutil
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from graphloc.bagwriter import (
    ACKERMANN,
    FORMATS,
    IMU,
    NAVSATFIX,
    ODOMETRY,
    BagWriter,
    stamps_to_nanoseconds,
)
from graphloc.config import STATE_FIELDS, StaticTransform, load_config
from graphloc.errors import LogError
from graphloc.sim.scenarios import Scenario, load_scenario
from graphloc.sim.sensors import (
    ChassisData,
    ChassisSpec,
    GnssData,
    ImuData,
    sample_indices,
    simulate_chassis,
    simulate_gnss,
    simulate_imu,
)
from graphloc.sim.vehicle import Truth, drive

_SUFFIX = {"mcap": ".mcap", "ros1": ".bag", "sqlite3": ""}


@dataclass
class SimResult:
    """What ``simulate`` wrote and the arrays it wrote them from (times: s from the start;
    add ``start_time`` for the stamps)."""

    log: Path
    config: Path
    truth_tum: Path
    scenario: Scenario
    seed: int
    fmt: str
    start_time: float
    duration: float
    truth: Truth
    chassis: ChassisData | None
    imus: dict[str, ImuData]
    gnss: GnssData | None
    counts: dict[str, int] = field(default_factory=dict)  # messages per topic
    seconds: float = 0.0  # wall-clock time of the simulation


def sensor_rng(seed: int, name: str) -> np.random.Generator:
    """One generator per sensor, so adding a sensor leaves the others' noise unchanged."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def _log_paths(out: Path, fmt: str) -> tuple[Path, Path, Path]:
    suffix = _SUFFIX[fmt]
    log = out if not suffix or out.suffix == suffix else out.with_name(out.name + suffix)
    stem = log.name[: -len(suffix)] if suffix else log.name
    return log, log.with_name(stem + ".yaml"), log.with_name(stem + ".truth.tum")


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def static_transforms(scenario: Scenario) -> list[StaticTransform]:
    """base_link -> each sensor frame that is not base_link itself."""
    base = scenario.base_link_frame
    mounts = [imu.mount for imu in scenario.imus]
    if scenario.gnss is not None:
        mounts.append(scenario.gnss.mount)
    return [m.static_transform(base) for m in mounts if m.frame != base]


def simulate(
    scenario: str | Path | Scenario,
    out: Path,
    seed: int = 0,
    duration: float | None = None,
    fmt: str = "mcap",
    progress: Callable[[float], None] | None = None,
    overwrite: bool = False,
) -> SimResult:
    """Simulate ``scenario`` (a name from config/scenarios, a path, or a Scenario) into
    ``out``.

    ``fmt`` is "mcap" (one ROS 2 .mcap file; the suffix is added when missing), "ros1" (a
    .bag) or "sqlite3" (a ROS 2 bag directory). ``duration`` (s) overrides the scenario's:
    shorter cuts the script, longer runs the script again from where the vehicle stands
    (dropout windows are not repeated). ``progress`` is called with the fraction done.
    """
    wall = time.perf_counter()
    if fmt not in FORMATS:
        raise ValueError(f"unknown log format '{fmt}'; choose from {', '.join(FORMATS)}")
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    log, config_path, truth_path = _log_paths(Path(out), fmt)
    if not isinstance(scenario, Scenario) and Path(scenario).is_file() and (
            Path(scenario).resolve() in (p.resolve() for p in (log, config_path, truth_path))):
        raise LogError(f"would write over the scenario {scenario} (the log's configuration "
                       f"goes to {config_path.name}); choose another path", out)
    for p in (log, config_path, truth_path):
        if p.exists():
            if not overwrite:
                raise LogError("exists already; remove it or choose another path", p)
            _remove(p)
    log.parent.mkdir(parents=True, exist_ok=True)
    report = progress or (lambda _f: None)

    ini = sc.initial
    truth = drive(
        sc.script, sc.vehicle, sc.rate, (ini.x, ini.y, ini.z, math.radians(ini.yaw_deg)),
        duration if duration is not None else sc.duration,
        progress=lambda f: report(0.2 * f),
    )
    report(0.2)
    chassis = (simulate_chassis(truth, sc.chassis, sensor_rng(seed, sc.chassis.name))
               if sc.chassis is not None else None)
    imus = {imu.name: simulate_imu(truth, imu, sensor_rng(seed, imu.name)) for imu in sc.imus}
    gnss = (simulate_gnss(truth, sc.gnss, sc.datum, sensor_rng(seed, sc.gnss.name))
            if sc.gnss is not None else None)
    report(0.3)

    counts = _write_log(log, fmt, sc, truth, chassis, imus, gnss,
                        lambda f: report(0.3 + 0.65 * f))
    report(0.95)
    write_truth_tum(truth_path, truth, sc.ground_truth.rate, sc.start_time)
    config_path.write_text(config_yaml(sc, log.name), encoding="utf-8")
    load_config(config_path)  # what we write must load
    report(1.0)
    return SimResult(
        log=log, config=config_path, truth_tum=truth_path, scenario=sc, seed=seed, fmt=fmt,
        start_time=sc.start_time, duration=truth.duration, truth=truth, chassis=chassis,
        imus=imus, gnss=gnss, counts=counts, seconds=time.perf_counter() - wall,
    )


def write_truth_tum(path: Path, truth: Truth, rate: float, start_time: float) -> None:
    """The ground truth at ``rate`` as a TUM file, in graphloc.trajectory's format (written
    in one go: TrajectoryWriter flushes every row)."""
    i = sample_indices(truth, rate)
    rows = np.column_stack([start_time + truth.t[i], truth.position[i], _yaw_quats(truth.yaw[i])])
    np.savetxt(path, rows, fmt=["%.9f"] + ["%.6f"] * 7, header="t x y z qx qy qz qw",
               comments="# ")


# --- the log -------------------------------------------------------------------------------


class _Channel:
    """One topic's messages: stamps (s from the start), a builder of one message from a
    stamp and one row of each column, and the columns (see BagWriter.serialize_many)."""

    def __init__(self, topic: str, msgtype: str, t: np.ndarray, build: Callable[..., Any],
                 **columns: np.ndarray):
        self.topic, self.msgtype, self.t, self.build = topic, msgtype, t, build
        self.columns = columns


def _yaw_quats(yaw: np.ndarray) -> np.ndarray:
    return np.column_stack([0.0 * yaw, 0.0 * yaw, np.sin(yaw / 2.0), np.cos(yaw / 2.0)])


def _channels(w: BagWriter, sc: Scenario, truth: Truth, chassis: ChassisData | None,
              imus: dict[str, ImuData], gnss: GnssData | None) -> list[_Channel]:
    m = w.msg
    base = sc.base_link_frame
    out: list[_Channel] = []

    gi = sample_indices(truth, sc.ground_truth.rate)
    zeros = np.zeros(len(gi))
    gt_frame = sc.ground_truth.frame
    out.append(_Channel(
        sc.ground_truth.topic, ODOMETRY, truth.t[gi],
        lambda t, p, q, v, w_: m.odometry(t, gt_frame, base, p, q, v, w_),
        p=truth.position[gi], q=_yaw_quats(truth.yaw[gi]),
        v=np.column_stack([truth.speed[gi], truth.lateral_velocity[gi], zeros]),
        w_=np.column_stack([zeros, zeros, truth.yaw_rate[gi]]),
    ))

    if chassis is not None and sc.chassis is not None:
        spec: ChassisSpec = sc.chassis
        c = chassis
        if spec.ackermann_topic:
            # float32 columns: AckermannDrive's fields are float32.
            out.append(_Channel(
                spec.ackermann_topic, ACKERMANN, c.t,
                lambda t, v, d: m.ackermann(t, base, float(v), float(d)),
                v=c.speed.astype(np.float32), d=c.steering.astype(np.float32),
            ))
        if spec.odom_topic:
            n = len(c.t)
            zeros = np.zeros(n)
            odom_frame, pose_cov = spec.odom_frame, c.pose_covariance
            out.append(_Channel(
                spec.odom_topic, ODOMETRY, c.t,
                lambda t, p, q, v, w_, cov: m.odometry(t, odom_frame, base, p, q, v, w_,
                                                       pose_cov, cov),
                p=c.position, q=_yaw_quats(c.yaw),
                v=np.column_stack([c.twist[:, 0], c.twist[:, 1], zeros]),
                w_=np.column_stack([zeros, zeros, c.twist[:, 2]]), cov=c.twist_covariance,
            ))

    for imu_spec in sc.imus:
        d = imus[imu_spec.name]
        frame_i = imu_spec.mount.frame
        gcov, acov, qcov = (d.angular_velocity_covariance, d.linear_acceleration_covariance,
                            d.orientation_covariance)
        if d.orientation is None:
            def build_imu(t: float, g: Any, a: Any, frame_i: str = frame_i, gcov: Any = gcov,
                          acov: Any = acov) -> Any:
                return m.imu(t, frame_i, g, a, gcov, acov)

            out.append(_Channel(imu_spec.topic, IMU, d.t, build_imu,
                                g=d.angular_velocity, a=d.linear_acceleration))
        else:
            def build_ahrs(t: float, g: Any, a: Any, q: Any, frame_i: str = frame_i,
                           gcov: Any = gcov, acov: Any = acov, qcov: Any = qcov) -> Any:
                return m.imu(t, frame_i, g, a, gcov, acov, q, qcov)

            out.append(_Channel(imu_spec.topic, IMU, d.t, build_ahrs, g=d.angular_velocity,
                                a=d.linear_acceleration, q=d.orientation))

    if gnss is not None and sc.gnss is not None:
        cov, status, gframe = gnss.covariance, sc.gnss.status, sc.gnss.mount.frame
        fix = gnss.fix
        out.append(_Channel(
            sc.gnss.topic, NAVSATFIX, gnss.t[fix],
            lambda t, lat, lon, alt: m.navsatfix(t, gframe, float(lat), float(lon),
                                                 float(alt), cov, status),
            lat=gnss.latitude[fix], lon=gnss.longitude[fix], alt=gnss.altitude[fix],
        ))
        if not fix.all():  # NO_FIX reports: another layout (covariance unknown), same topic
            nan = math.nan
            out.append(_Channel(
                sc.gnss.topic, NAVSATFIX, gnss.t[~fix],
                lambda t: m.navsatfix(t, gframe, nan, nan, nan, None, status=-1),
            ))
    return out


def _write_log(log: Path, fmt: str, sc: Scenario, truth: Truth, chassis: ChassisData | None,
               imus: dict[str, ImuData], gnss: GnssData | None,
               progress: Callable[[float], None]) -> dict[str, int]:
    with BagWriter(log, fmt) as w:  # type: ignore[arg-type]
        transforms = static_transforms(sc)
        if transforms:
            w.write_tf_static(transforms, sc.start_time)
        channels = _channels(w, sc, truth, chassis, imus, gnss)
        rows, views = [], []
        for ch in channels:
            w.add_topic(ch.topic, ch.msgtype)
            data = w.serialize_many(ch.msgtype, ch.build, sc.start_time + ch.t, **ch.columns)
            rows.append(data.shape[1])
            views.append(data.data.cast("B"))
        progress(0.3)
        # Every message in stamp order; ties in channel order.
        times = np.concatenate([ch.t for ch in channels])
        which = np.concatenate([np.full(len(ch.t), j) for j, ch in enumerate(channels)])
        index = np.concatenate([np.arange(len(ch.t)) for ch in channels])
        order = np.lexsort((index, which, times))
        stamps = stamps_to_nanoseconds(sc.start_time + times[order]).tolist()
        which_l, index_l = which[order].tolist(), index[order].tolist()
        topics = [ch.topic for ch in channels]
        n = len(order)
        write = w.write_serialized
        for k in range(n):
            j, i = which_l[k], index_l[k]
            size = rows[j]
            write(topics[j], views[j][i * size:(i + 1) * size], stamps[k])
            if k % 50000 == 0:
                progress(0.3 + 0.7 * k / n)
        counts: dict[str, int] = {}
        for ch in channels:
            counts[ch.topic] = counts.get(ch.topic, 0) + len(ch.t)
        if transforms:
            counts["/tf_static"] = 1
    return counts


# --- the configuration ----------------------------------------------------------------------


def _fuse(*names: str) -> list[str]:
    return [f for f in STATE_FIELDS if f in names]


# rad/sqrt(s): the random walk a configuration gives the simulated AHRS's heading offset, a
# twentieth of the magnetometer default (config.models.Sensor.yaw_offset_random_walk): over
# a minute 0.4 deg, room for what a real AHRS's reference does without steel nearby.
AHRS_YAW_OFFSET_RANDOM_WALK = 1e-3


def config_dict(sc: Scenario) -> dict[str, Any]:
    """A graphloc configuration (graphloc.config.Config) for the simulated log."""
    sensors: list[dict[str, Any]] = []
    if sc.chassis is not None:
        c = sc.chassis
        common = {
            "speed_stddev": math.sqrt(c.speed_variance),
            "steering_stddev": math.sqrt(c.steering_variance),
            "lateral_stddev": c.lateral_stddev,
        }
        if c.fuse_as == "odometry":
            # The twist only: the chassis's dead-reckoned pose drifts; vy = 0 is the
            # no-side-slip constraint, fused with the message's variance.
            sensors.append({"name": c.name, "kind": "odometry", "topic": c.odom_topic,
                            "fuse": _fuse("vx", "vy", "vyaw"), **common})
        else:
            sensors.append({"name": c.name, "kind": "ackermann", "topic": c.ackermann_topic,
                            "fuse": _fuse("vx", "vy", "vyaw"), **common})
    for imu in sc.imus:
        fused = ["vroll", "vpitch", "vyaw", "ax", "ay", "az"]
        if imu.orientation:
            fused += ["roll", "pitch", "yaw"]
        entry = {
            "name": imu.name, "kind": "imu", "topic": imu.topic, "fuse": _fuse(*fused),
            "remove_gravitational_acceleration": True, "gravity": imu.gravity,
            "imu_noise": {
                "accel_noise_density": imu.accel_noise_density,
                "gyro_noise_density": imu.gyro_noise_density,
                "accel_bias_random_walk": imu.accel_bias_random_walk,
                "gyro_bias_random_walk": imu.gyro_bias_random_walk,
            },
        }
        if imu.orientation:
            # What its datasheet tells the user: the simulated AHRS's heading reference
            # holds (orientation_yaw_offset_deg is constant); the default random walk of
            # the offset is a magnetometer's, which wanders by tens of degrees.
            entry["yaw_offset_random_walk"] = AHRS_YAW_OFFSET_RANDOM_WALK
        sensors.append(entry)
    if sc.gnss is not None:
        # The covariance comes with each NavSatFix.
        gnss = {"name": sc.gnss.name, "kind": "gnss", "topic": sc.gnss.topic,
                "fuse": _fuse("x", "y", "z"), "min_fix_status": 0,
                "robust_kernel": sc.gnss.robust_kernel}
        if sc.gnss.pose_rejection_threshold is not None:
            gnss["pose_rejection_threshold"] = sc.gnss.pose_rejection_threshold
        sensors.append(gnss)
    return {
        "sensors": sensors,
        "frames": {"base_link_frame": sc.base_link_frame},
        "static_transforms": [
            {"parent": st.parent, "child": st.child, "translation": list(st.translation),
             "rpy": list(st.rpy or (0.0, 0.0, 0.0))}
            for st in static_transforms(sc)
        ],
        "datum": sc.datum.model_dump(),
        "two_d_mode": True,  # the simulated ground is flat
        "vehicle": {"wheelbase": sc.vehicle.wheelbase},
        "ekf": {"frequency": 30.0},
        "graph": {"backend": "isam2", "keyframe_period": 0.1},
    }


def config_yaml(sc: Scenario, log_name: str = "") -> str:
    head = (f"# graphloc configuration for the simulated log {log_name}\n"
            f"# scenario '{sc.name}': {' '.join(sc.description.split())}\n")
    return head + yaml.safe_dump(config_dict(sc), sort_keys=False,
                                 default_flow_style=None)
