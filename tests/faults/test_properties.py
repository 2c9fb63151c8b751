"""Property-based: random short streams through every estimator.

Hypothesis draws the sensors (among imu, gnss, odometry, ackermann, twist, pose), their
rates, gaps, noise and the fields each fuses (its kind's default, or any part of them, as a
robot_localization ``*_config`` mask picks), and the vehicle's motion (speed, yaw rate)
within physical ranges. Whatever it draws, every estimator runs without an exception and
without writing into the measurements (their arrays are made read-only: one list feeds
every estimator), its estimates are finite and its pose covariances symmetric positive
definite. ``EXAMPLES`` counts the examples run
(printed at the end of the session).
"""

from __future__ import annotations

import math

import numpy as np
from fault_helpers import EXAMPLES, ListSource, config_for, freeze
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from graphloc.config import Config, Sensor, StaticTransform
from graphloc.config.models import DEFAULT_FUSE
from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.measurements import Ackermann, FixStatus, Gnss, Imu, Odometry, Pose, Twist
from graphloc.pipeline import run_estimator
from graphloc.sources import Stream

KINDS = ("imu", "gnss", "odometry", "ackermann", "twist", "pose")
WHEELBASE = 2.7
G = 9.80665


def _quat_yaw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


sensor_spec = st.fixed_dictionaries({
    "rate": st.sampled_from([1.0, 2.5, 5.0, 10.0, 25.0, 50.0]),
    "gap": st.one_of(st.none(), st.tuples(st.floats(0.0, 4.0), st.floats(0.1, 3.0))),
    "sigma": st.floats(1e-3, 3.0),  # noise standard deviation (SI units)
})
# The fields each kind fuses: None for its default, or a part of them.
masks = st.fixed_dictionaries({
    kind: st.one_of(st.none(), st.lists(st.sampled_from(DEFAULT_FUSE[kind]), min_size=1,
                                        unique=True)) for kind in KINDS})

streams = st.fixed_dictionaries({
    "sensors": st.dictionaries(st.sampled_from(KINDS), sensor_spec, min_size=1, max_size=4),
    "duration": st.floats(2.0, 6.0),
    "speed": st.floats(-3.0, 15.0),
    "yaw_rate": st.floats(-0.6, 0.6),
    "imu_yaw": st.floats(-math.pi, math.pi),  # the IMU's mount
    "two_d": st.booleans(),
    "seed": st.integers(0, 2**32 - 1),
    "fuse": masks,
})


def _make(draw: dict) -> tuple[Config, list]:
    rng = np.random.default_rng(draw["seed"])
    v, w = draw["speed"], draw["yaw_rate"]
    mount = draw["imu_yaw"]
    sensors, ms = [], []
    for kind, spec in draw["sensors"].items():
        name = f"{kind}0"
        sensors.append(Sensor(name=name, kind=kind, topic=f"/{name}", fuse=draw["fuse"][kind]))
        sig = spec["sigma"]
        var = sig * sig
        for k in range(int(draw["duration"] * spec["rate"]) + 1):
            t = 100.0 + k / spec["rate"]
            if spec["gap"] is not None and spec["gap"][0] <= t - 100.0 < sum(spec["gap"]):
                continue
            s = t - 100.0
            yaw = w * s
            pos = (np.array([math.sin(yaw), 1 - math.cos(yaw), 0.0]) * v / w
                   if abs(w) > 1e-9 else np.array([v * s, 0.0, 0.0]))
            n3 = rng.normal(0.0, sig, 3)
            if kind == "imu":
                body_w = np.array([0.0, 0.0, w])
                body_a = np.array([0.0, v * w, G])
                c, sn = math.cos(-mount), math.sin(-mount)
                rz = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
                ms.append(Imu(t, name, "imu_link", _quat_yaw(yaw + mount), np.eye(3) * var,
                              rz @ body_w + n3 * 0.01, np.eye(3) * var * 1e-4,
                              rz @ body_a + n3, np.eye(3) * var))
            elif kind == "gnss":
                ms.append(Gnss(t, name, "base_link", math.nan, math.nan, math.nan,
                               np.eye(3) * var, FixStatus.FIX, pos + n3))
            elif kind == "odometry":
                ms.append(Odometry(t, name, "odom", "base_link", pos + n3, _quat_yaw(yaw),
                                   np.eye(6) * var, np.array([v, 0, 0]) + n3 * 0.1,
                                   np.array([0, 0, w]), np.eye(6) * var * 0.01))
            elif kind == "twist":
                ms.append(Twist(t, name, "base_link", np.array([v, 0, 0]) + n3 * 0.1,
                                np.array([0, 0, w]) + n3 * 0.01, np.eye(6) * var * 0.01))
            elif kind == "pose":
                ms.append(Pose(t, name, "odom", pos + n3, _quat_yaw(yaw + n3[2] * 0.01),
                               np.eye(6) * var))
            else:
                steer = math.atan(w * WHEELBASE / v) if abs(v) > 0.1 else 0.0
                ms.append(Ackermann(t, name, "base_link", v + n3[0] * 0.1, steer, var * 0.01,
                                    1e-4))
    config = Config(
        sensors=tuple(sensors), two_d_mode=draw["two_d"], vehicle={"wheelbase": WHEELBASE},
        static_transforms=(StaticTransform(parent="base_link", child="imu_link",
                                           rpy=(0.0, 0.0, mount)),),
        graph={"keyframe_period": 0.25, "lag": 2.0},
    )
    ms.sort(key=lambda m: m.t)
    return config, ms


def _check(name: str, traj) -> list[str]:
    bad = []
    for f in ("t", "position", "orientation", "linear_velocity", "angular_velocity"):
        if not np.all(np.isfinite(getattr(traj, f))):
            bad.append(f"{name}: {f} not finite")
    c = traj.pose_covariance
    if c is not None and len(traj):
        if not np.all(np.isfinite(c)):
            return bad + [f"{name}: covariance not finite"]
        scale = max(1.0, float(np.abs(c).max()))
        if np.abs(c - np.swapaxes(c, 1, 2)).max() > 1e-9 * scale:
            bad.append(f"{name}: covariance not symmetric")
        low = np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2))).min(axis=1)
        if not (low > 0).all():
            i = int(np.argmin(low))
            bad.append(f"{name}: covariance not positive definite at t={traj.t[i]:.2f} "
                       f"(smallest eigenvalue {low[i]:.3g})")
    return bad


# Found by this test in a CI clone (its examples differ from checkout to checkout): an IMU
# fusing its yaw alone, beside a GNSS receiver, left the filters an empty update while the
# yaw waited for its offset to ENU (ValueError from the EKF, its RTS and the UKF).
_SPEC = {"rate": 1.0, "gap": None, "sigma": 1.0}
YAW_ALONE = {"sensors": {k: _SPEC for k in ("imu", "gnss", "odometry", "ackermann")},
             "duration": 2.0, "speed": 0.0, "yaw_rate": 0.0, "imu_yaw": 0.0, "two_d": False,
             "seed": 0, "fuse": {k: ["yaw"] if k == "imu" else None for k in KINDS}}


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(draw=streams)
@example(draw=YAW_ALONE)
def test_random_streams_through_every_estimator(draw):
    EXAMPLES["random_streams"] = EXAMPLES.get("random_streams", 0) + 1
    config, ms = _make(draw)
    stream = Stream(ListSource(ms, config.static_transforms), config)
    passed = list(stream)
    freeze(passed)
    problems = []
    for name in ESTIMATORS:
        est = make_estimator(name, config_for(name, config), stream.frames)
        try:
            r = run_estimator(passed, est)
        except Exception as exc:  # noqa: BLE001 - every estimator is checked, then reported
            problems.append(f"{name}: raised {type(exc).__name__}: {exc}")
            continue
        problems += _check(f"{name} online", r.online) + _check(f"{name} final", r.final)
    assert not problems, f"{sorted(draw['sensors'])}: " + "\n".join(problems)
