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

from graphloc.bagwriter import ACKERMANN, FORMATS, IMU, NAVSATFIX, ODOMETRY, BagWriter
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
from graphloc.trajectory import State, write_tum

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
    gt = sample_indices(truth, sc.ground_truth.rate)
    write_tum(truth_path, [_truth_state(truth, i, sc.start_time) for i in gt])
    config_path.write_text(config_yaml(sc, log.name), encoding="utf-8")
    load_config(config_path)  # what we write must load
    report(1.0)
    return SimResult(
        log=log, config=config_path, truth_tum=truth_path, scenario=sc, seed=seed, fmt=fmt,
        start_time=sc.start_time, duration=truth.duration, truth=truth, chassis=chassis,
        imus=imus, gnss=gnss, counts=counts, seconds=time.perf_counter() - wall,
    )


def _yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def _truth_state(truth: Truth, i: int, start_time: float) -> State:
    return State(
        t=start_time + float(truth.t[i]),
        position=truth.position[i],
        orientation=np.array(_yaw_quat(float(truth.yaw[i]))),
        linear_velocity=np.array([truth.speed[i], truth.lateral_velocity[i], 0.0]),
        angular_velocity=np.array([0.0, 0.0, truth.yaw_rate[i]]),
    )


# --- the log -------------------------------------------------------------------------------


class _Channel:
    """One topic's messages: stamps (s from the start) and a builder of message i."""

    def __init__(self, topic: str, msgtype: str, t: np.ndarray, build: Callable[[float, int],
                 Any]):
        self.topic, self.msgtype, self.t, self.build = topic, msgtype, t, build


def _channels(w: BagWriter, sc: Scenario, truth: Truth, chassis: ChassisData | None,
              imus: dict[str, ImuData], gnss: GnssData | None) -> list[_Channel]:
    m = w.msg
    base = sc.base_link_frame
    out: list[_Channel] = []

    # Ground truth. tolist() first: indexing Python lists is much cheaper than numpy.
    gi = sample_indices(truth, sc.ground_truth.rate)
    pos, yaw = truth.position[gi].tolist(), truth.yaw[gi].tolist()
    vx, vy, wz = (truth.speed[gi].tolist(), truth.lateral_velocity[gi].tolist(),
                  truth.yaw_rate[gi].tolist())
    frame = sc.ground_truth.frame
    out.append(_Channel(sc.ground_truth.topic, ODOMETRY, truth.t[gi], lambda t, i: m.odometry(
        t, frame, base, pos[i], _yaw_quat(yaw[i]), (vx[i], vy[i], 0.0), (0.0, 0.0, wz[i]))))

    if chassis is not None and sc.chassis is not None:
        spec: ChassisSpec = sc.chassis
        speed, steer = chassis.speed.tolist(), chassis.steering.tolist()
        if spec.ackermann_topic:
            out.append(_Channel(spec.ackermann_topic, ACKERMANN, chassis.t,
                                lambda t, i: m.ackermann(t, base, speed[i], steer[i])))
        if spec.odom_topic:
            cpos, cyaw, tw = chassis.position.tolist(), chassis.yaw.tolist(), chassis.twist.tolist()
            tcov, pcov = chassis.twist_covariance, chassis.pose_covariance
            odom_frame = spec.odom_frame
            out.append(_Channel(spec.odom_topic, ODOMETRY, chassis.t, lambda t, i: m.odometry(
                t, odom_frame, base, cpos[i], _yaw_quat(cyaw[i]), (tw[i][0], tw[i][1], 0.0),
                (0.0, 0.0, tw[i][2]), pcov, tcov[i])))

    for imu_spec in sc.imus:
        d = imus[imu_spec.name]
        gyro, acc = d.angular_velocity.tolist(), d.linear_acceleration.tolist()
        quat = None if d.orientation is None else d.orientation.tolist()
        gcov, acov, qcov = (d.angular_velocity_covariance, d.linear_acceleration_covariance,
                            d.orientation_covariance)
        frame_i = imu_spec.mount.frame

        def build_imu(t: float, i: int, gyro=gyro, acc=acc, quat=quat, gcov=gcov, acov=acov,
                      qcov=qcov, frame_i=frame_i) -> Any:  # noqa: ANN001 - bound per IMU
            return m.imu(t, frame_i, gyro[i], acc[i], gcov, acov,
                         None if quat is None else quat[i], qcov)

        out.append(_Channel(imu_spec.topic, IMU, d.t, build_imu))

    if gnss is not None and sc.gnss is not None:
        lat, lon, alt = gnss.latitude.tolist(), gnss.longitude.tolist(), gnss.altitude.tolist()
        cov, status, gframe = gnss.covariance, sc.gnss.status, sc.gnss.mount.frame
        out.append(_Channel(sc.gnss.topic, NAVSATFIX, gnss.t, lambda t, i: m.navsatfix(
            t, gframe, lat[i], lon[i], alt[i], cov, status)))
    return out


def _write_log(log: Path, fmt: str, sc: Scenario, truth: Truth, chassis: ChassisData | None,
               imus: dict[str, ImuData], gnss: GnssData | None,
               progress: Callable[[float], None]) -> dict[str, int]:
    with BagWriter(log, fmt) as w:  # type: ignore[arg-type]
        transforms = static_transforms(sc)
        if transforms:
            w.write_tf_static(transforms, sc.start_time)
        channels = _channels(w, sc, truth, chassis, imus, gnss)
        for ch in channels:
            w.add_topic(ch.topic, ch.msgtype)
        # Every message in stamp order; ties in channel order.
        times = np.concatenate([ch.t for ch in channels])
        which = np.concatenate([np.full(len(ch.t), j) for j, ch in enumerate(channels)])
        index = np.concatenate([np.arange(len(ch.t)) for ch in channels])
        order = np.lexsort((index, which, times))
        stamps = (sc.start_time + times[order]).tolist()
        which_l, index_l = which[order].tolist(), index[order].tolist()
        n = len(order)
        for k in range(n):
            ch = channels[which_l[k]]
            t = stamps[k]
            w.write(ch.topic, ch.msgtype, ch.build(t, index_l[k]), t)
            if k % 20000 == 0:
                progress(k / n)
        counts = {ch.topic: len(ch.t) for ch in channels}
        if transforms:
            counts["/tf_static"] = 1
    return counts


# --- the configuration ----------------------------------------------------------------------


def _fuse(*names: str) -> list[str]:
    return [f for f in STATE_FIELDS if f in names]


def config_dict(sc: Scenario, log_name: str = "") -> dict[str, Any]:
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
        sensors.append({
            "name": imu.name, "kind": "imu", "topic": imu.topic, "fuse": _fuse(*fused),
            "remove_gravitational_acceleration": True, "gravity": imu.gravity,
            "imu_noise": {
                "accel_noise_density": imu.accel_noise_density,
                "gyro_noise_density": imu.gyro_noise_density,
                "accel_bias_random_walk": imu.accel_bias_random_walk,
                "gyro_bias_random_walk": imu.gyro_bias_random_walk,
            },
        })
    if sc.gnss is not None:
        # The covariance comes with each NavSatFix.
        sensors.append({"name": sc.gnss.name, "kind": "gnss", "topic": sc.gnss.topic,
                        "fuse": _fuse("x", "y", "z"), "min_fix_status": 0,
                        "robust_kernel": sc.gnss.robust_kernel})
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
    return head + yaml.safe_dump(config_dict(sc, log_name), sort_keys=False,
                                 default_flow_style=None)
