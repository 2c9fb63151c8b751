"""Fault injection helpers (the fixtures are in conftest.py).

The measurement sequences of a real log and a simulated one, edited before the Stream's
checks, and the harness that runs every estimator over the result.

A fault is a function (raw measurements in arrival order, first stamp) -> edited
measurements; the edited list is fed to a real ``Stream`` through ``ListSource`` (the
Source protocol), so the stream's reorder buffer and validation see exactly what a damaged
log would give them. File-level faults (truncated, corrupted, empty bags; unknown message
types) are written to disk and read by the real readers.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from graphloc.config import Config, load_config
from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.measurements import Gnss, Imu, Measurement
from graphloc.pipeline import RunResult, run_estimator
from graphloc.sources import Stream
from graphloc.sources.rosbag import RosbagSource
from graphloc.trajectory import read_csv, read_tum

ROOT = Path(__file__).resolve().parents[2]
HUSKY_BAG = ROOT / ".." / "shared" / "data" / "robot_localization" / "husky_bag1.bag"
HUSKY_YAML = ROOT / "config" / "husky.yaml"

WINDOW = 15.0  # s of each log for the short faults
JUMP_WINDOW = 20.0  # s for the GNSS jumps: the error is compared over the 12 s after one
LONG_WINDOW = 130.0  # s, for the 120 s silence
FAULT_AT = 8.0  # s after the first stamp: where faults start
# 3-dof chi-square at 99.99 %: a GNSS fix this many Mahalanobis sigmas off is an outlier.
GNSS_GATE = math.sqrt(chi2.ppf(0.9999, 3))


# ---------------------------------------------------------------------------- sources


class ListSource:
    """The Source protocol over a list of measurements in 'arrival' order."""

    def __init__(self, ms: Sequence[Measurement], static_transforms: Sequence = (),
                 name: str = "faulty"):
        self.ms = list(ms)
        self.name = name
        self.count_hint = len(self.ms)
        self.start_time = self.end_time = math.nan
        self.static_transforms = list(static_transforms)

    def messages(self):
        yield from self.ms


@dataclass
class Log:
    """One base log: its raw measurements (arrival order), configuration and transforms."""

    name: str
    config: Config
    raw: list[Measurement]
    static_transforms: list
    t0: float
    truth: Callable[[np.ndarray], np.ndarray] | None = None  # t -> (N, 3) true position
    path: Path | None = None

    def kinds(self) -> dict[str, str]:
        return {s.kind: s.name for s in self.config.sensors}

    def sensor(self, kind: str) -> str:
        return self.kinds()[kind]

    def window(self, seconds: float) -> list[Measurement]:
        return [m for m in self.raw if m.t < self.t0 + seconds]

    def stream(self, ms: Sequence[Measurement]) -> Stream:
        return Stream(ListSource(ms, self.static_transforms), self.config)


def fault_config(config: Config, imu_yaw: bool = True) -> Config:
    """The configuration the fault suite runs: GNSS gated (EKF) and with a Cauchy kernel
    (smoother); coarser keyframes and a shorter lag than the defaults to keep it fast.
    ``imu_yaw=False``: the IMU's absolute yaw is not fused (GNSS gives the heading)."""
    def edit(s):
        if s.kind == "gnss":
            return s.model_copy(update={"pose_rejection_threshold": GNSS_GATE,
                                        "robust_kernel": "cauchy", "robust_kernel_width": 1.5})
        if s.kind == "imu" and not imu_yaw:
            return s.model_copy(update={"fuse": s.fuse[:5] + (False,) + s.fuse[6:]})
        return s

    sensors = tuple(edit(s) for s in config.sensors)
    graph = config.graph.model_copy(update={"keyframe_period": 0.5, "lag": 2.0})
    return config.model_copy(update={"sensors": sensors, "graph": graph})


def _raw(path: Path, config: Config) -> tuple[list[Measurement], list]:
    src = RosbagSource(path, config)
    return list(src.messages()), list(src.static_transforms)


def husky_base() -> Log:
    assert HUSKY_BAG.is_file(), f"missing {HUSKY_BAG}"
    # The husky IMU's yaw is not aligned with ENU (GNSS positions drift ~60 deg away from
    # its heading): fused together with a gate, the gate locks GNSS out. GNSS gives the
    # heading here, so the error against the fixes means something.
    config = fault_config(load_config(HUSKY_YAML), imu_yaw=False)
    raw, st = _raw(HUSKY_BAG, config)
    t0 = min(m.t for m in raw)
    raw = [m for m in raw if m.t < t0 + LONG_WINDOW]
    return Log("husky", config, raw, st, t0, path=HUSKY_BAG)


# A short drive for the simulated log: chassis odometry, IMU and GNSS at modest rates.
SIM_SCENARIO = {
    "name": "faults",
    "description": "fault suite: a loop of straights and turns",
    "rate": 50.0,
    "duration": LONG_WINDOW,
    "chassis": {"rate": 10.0},
    "imus": [{"name": "imu", "rate": 25.0, "orientation": True,
              "mount": {"frame": "imu_link", "translation": [0.5, 0.0, 0.3]}}],
    "gnss": {"rate": 2.5, "mount": {"frame": "gps_link", "translation": [0.3, 0.0, 1.5]}},
    "script": [
        {"drive": {"speed": 5, "distance": 60}},
        {"turn": {"speed": 4, "radius": 15, "angle_deg": 90}},
        {"drive": {"speed": 5, "distance": 40}},
        {"turn": {"speed": 4, "radius": 15, "angle_deg": 90}},
    ],
}


def sim_base(folder: Path) -> Log:
    from graphloc.sim import simulate
    from graphloc.sim.scenarios import Scenario

    out = folder / "faults.mcap"
    res = simulate(Scenario.model_validate(SIM_SCENARIO), out, seed=8)
    config = fault_config(load_config(res.config))
    raw, st = _raw(res.log, config)
    return Log("sim", config, raw, st, min(m.t for m in raw), sim_truth(res), res.log)


def sim_truth(res) -> Callable[[np.ndarray], np.ndarray]:
    """t (stamps) -> (N, 3) true base_link positions of a simulation result."""
    t_truth = res.truth.t + res.start_time

    def true_position(t: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(t, t_truth, res.truth.position[:, i]) for i in range(3)], 1)

    return true_position


# ---------------------------------------------------------------------------- faults


def _replace(m: Measurement, **changes: Any) -> Measurement:
    return dataclasses.replace(m, **changes)


def in_window(m: Measurement, t0: float, start: float, end: float) -> bool:
    return t0 + start <= m.t < t0 + end


def float_fields(m: Measurement) -> list[str]:
    """The numeric fields of a record that a corrupt message can spoil (not t or status)."""
    out = []
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if f.name in ("t", "status") or isinstance(v, str) or v is None:
            continue
        out.append(f.name)
    return out


def spoil(m: Measurement, k: int, value: float) -> Measurement:
    """Measurement m with its k-th numeric field (cycling) spoiled by ``value``."""
    names = float_fields(m)
    name = names[k % len(names)]
    v = getattr(m, name)
    if isinstance(v, np.ndarray):
        v = v.copy()
        v.flat[(k // len(names)) % v.size] = value
    else:
        v = value
    return _replace(m, **{name: v})


def array_fields(m: Measurement) -> dict[str, np.ndarray]:
    """A record's array fields, by name."""
    return {f.name: v for f in dataclasses.fields(m)
            if isinstance(v := getattr(m, f.name), np.ndarray)}


def freeze(ms: Iterable[Measurement]) -> None:
    """Make every array of ``ms`` read-only: an estimator that writes into the list every
    estimator shares (Experiment.compare) then raises instead of passing unseen."""
    for m in ms:
        for v in array_fields(m).values():
            v.setflags(write=False)


def _covariance_fields(m: Measurement) -> list[str]:
    return [f.name for f in dataclasses.fields(m)
            if "covariance" in f.name and getattr(m, f.name) is not None]


def map_covariances(fn: Callable[[np.ndarray], np.ndarray]):
    def edit(m: Measurement) -> Measurement:
        changes: dict[str, Any] = {n: fn(np.array(getattr(m, n), float))
                                   for n in _covariance_fields(m)}
        if hasattr(m, "speed_variance"):
            changes["speed_variance"] = float(fn(np.array([[m.speed_variance]]))[0, 0])
            changes["steering_variance"] = float(fn(np.array([[m.steering_variance]]))[0, 0])
        return _replace(m, **changes)
    return edit


def _nonsym(c: np.ndarray) -> np.ndarray:
    c = c.copy()
    n = len(c)
    c[0, n - 1] += 0.1 * (abs(c[0, 0]) + 1e-3)  # one triangle only
    return c


def _not_psd(c: np.ndarray) -> np.ndarray:
    c = c.copy()
    n = len(c)
    if n < 2:
        return -np.ones_like(c) * 0  # 1x1: zero, floored
    big = 10 * (abs(c[0, 0]) + abs(c[1, 1]) + 1.0)
    c[0, 1] = c[1, 0] = big  # |c01| > sqrt(c00 c11): indefinite
    return c


def _absurd(c: np.ndarray) -> np.ndarray:
    return c * 0 + np.eye(len(c)) * 1e12


def edit_window(ms, t0, start, end, edit, kinds: tuple[type, ...] | None = None):
    return [edit(m) if in_window(m, t0, start, end) and (kinds is None or isinstance(m, kinds))
            else m for m in ms]


def nan_fields(ms, t0):
    """Each message in the window has one numeric field (cycling through all) NaN; some
    stamps NaN too."""
    out = []
    for k, m in enumerate(ms):
        if in_window(m, t0, FAULT_AT, FAULT_AT + 5):
            m = spoil(m, k, math.nan)
            if k % 17 == 0:
                m = _replace(m, t=math.nan)
        out.append(m)
    return out


def inf_fields(ms, t0):
    return [spoil(m, k, math.inf if k % 2 else -math.inf)
            if in_window(m, t0, FAULT_AT, FAULT_AT + 5) else m for k, m in enumerate(ms)]


def duplicates(ms, t0):
    out = []
    for m in ms:
        out.append(m)
        if in_window(m, t0, FAULT_AT, FAULT_AT + 5):
            out.append(m)
    return out


def jitter(ms, t0):
    """Stamps jittered by up to 40 ms either way (some go backwards), for every sensor."""
    rng = np.random.default_rng(1)
    return [_replace(m, t=m.t + rng.uniform(-0.04, 0.04))
            if in_window(m, t0, FAULT_AT, FAULT_AT + 5) else m for m in ms]


def jump_back_10s(ms, t0):
    """Every sensor's stamps jump back 10 s for 2 s (a clock reset), then recover."""
    return [_replace(m, t=m.t - 10.0) if in_window(m, t0, FAULT_AT + 4, FAULT_AT + 6) else m
            for m in ms]


def far_future_stamp(ms, t0):
    """One message of each sensor (the i-th sensor i s after the fault starts) stamped 1e6 s
    (11 days) late, and a burst of three in a row: corrupt stamps."""
    order = sorted({m.sensor for m in ms})
    seen: set[str] = set()
    out = []
    for m in ms:
        due = t0 + FAULT_AT + order.index(m.sensor)
        if m.sensor not in seen and m.t >= due:
            seen.add(m.sensor)
            m = _replace(m, t=m.t + 1e6)
        out.append(m)
    k = next(i for i, m in enumerate(out) if m.t > t0 + FAULT_AT + 4)
    return out[:k] + [_replace(m, t=m.t + 1e6) for m in out[k:k + 3]] + out[k + 3:]


def out_of_order(ms, t0):
    """Arrival order shuffled within blocks of 0.4 s (stamps unchanged)."""
    rng = np.random.default_rng(2)
    out, block = [], []
    for m in ms:
        if in_window(m, t0, FAULT_AT, FAULT_AT + 5):
            if block and m.t - block[0].t > 0.4:
                out += [block[i] for i in rng.permutation(len(block))]
                block = []
            block.append(m)
        else:
            if block:
                out += [block[i] for i in rng.permutation(len(block))]
                block = []
            out.append(m)
    return out + block


def imu_dt0(ms, t0):
    """IMU samples repeated at the same stamp with different values (dt = 0)."""
    out = []
    for m in ms:
        out.append(m)
        if isinstance(m, Imu) and in_window(m, t0, FAULT_AT, FAULT_AT + 5):
            w = None if m.angular_velocity is None else m.angular_velocity + 0.05
            out.append(_replace(m, angular_velocity=w))
    return out


def imu_gap_2s(ms, t0):
    return [m for m in ms if not (isinstance(m, Imu) and in_window(m, t0, FAULT_AT,
                                                                     FAULT_AT + 2))]


def gnss_no_fix(ms, t0):
    return edit_window(ms, t0, FAULT_AT, FAULT_AT + 5,
                       lambda m: _replace(m, status=-1, latitude=math.nan,
                                          longitude=math.nan, altitude=math.nan), (Gnss,))


def gnss_jump(metres: float, up: float = 0.0):
    """GNSS fixes offset ``metres`` north-east (and ``up``) for 3 s."""
    def fault(ms, t0):
        def edit(m: Gnss) -> Gnss:
            if m.position is not None:  # metric sources (KITTI)
                return _replace(m, position=m.position + [metres / 2**0.5, metres / 2**0.5, up])
            dlat = metres / 2**0.5 / 6.371e6 * 180 / math.pi
            dlon = dlat / math.cos(math.radians(m.latitude))
            return _replace(m, latitude=m.latitude + dlat, longitude=m.longitude + dlon,
                            altitude=m.altitude + up)
        return edit_window(ms, t0, FAULT_AT, FAULT_AT + 3, edit, (Gnss,))
    return fault


def silent(kinds: tuple[type, ...] | None, start: float, seconds: float):
    def fault(ms, t0):
        return [m for m in ms if not (in_window(m, t0, start, start + seconds)
                                      and (kinds is None or isinstance(m, kinds)))]
    return fault


def cov_fault(fn):
    def fault(ms, t0):
        return edit_window(ms, t0, FAULT_AT, FAULT_AT + 5, map_covariances(fn))
    return fault


@dataclass(frozen=True)
class Fault:
    name: str
    apply: Callable[[list[Measurement], float], list[Measurement]]
    # (sensor kind or '*', 'dropped' | 'issues', reason prefix): what the report must count
    expect: tuple[tuple[str, str, str], ...] = ()
    window: float = WINDOW
    jump: float | None = None  # GNSS jump size: the error after it is checked


FAULTS: tuple[Fault, ...] = (
    Fault("clean", lambda ms, t0: ms),
    Fault("nan_fields", nan_fields, (("*", "issues", "nan_"), ("*", "dropped", "nan_stamp"))),
    Fault("inf_fields", inf_fields, (("*", "issues", "nan_"),)),
    Fault("zero_covariance", cov_fault(lambda c: c * 0), (("*", "issues", "covariance_floored"),)),
    Fault("negative_covariance", cov_fault(lambda c: -np.abs(c)),
          (("*", "issues", "covariance_negative"),)),
    Fault("nonsymmetric_covariance", cov_fault(_nonsym),
          (("*", "issues", "covariance_symmetrized"),)),
    Fault("indefinite_covariance", cov_fault(_not_psd), (("*", "issues", "covariance_not_psd"),)),
    Fault("absurd_covariance", cov_fault(_absurd), (("*", "issues", "covariance_absurd"),)),
    Fault("duplicate_stamps", duplicates, (("*", "dropped", "duplicate"),)),
    Fault("stamp_jitter", jitter),
    Fault("stamps_back_10s", jump_back_10s, (("*", "dropped", "backwards"),)),
    Fault("stamp_far_future", far_future_stamp, (("*", "dropped", "future_stamp"),)),
    Fault("out_of_order", out_of_order),
    Fault("imu_dt0", imu_dt0, (("imu", "dropped", "duplicate"),)),
    Fault("imu_gap_2s", imu_gap_2s),
    Fault("gnss_no_fix", gnss_no_fix, (("gnss", "dropped", "no_fix"),)),
    Fault("gnss_jump_10m", gnss_jump(10.0), jump=10.0, window=JUMP_WINDOW),
    Fault("gnss_jump_100m", gnss_jump(100.0), jump=100.0, window=JUMP_WINDOW),
    Fault("gnss_jump_500m", gnss_jump(500.0), jump=500.0, window=JUMP_WINDOW),
    Fault("gnss_altitude_spike", gnss_jump(0.0, up=100.0), jump=100.0, window=JUMP_WINDOW),
    Fault("all_silent_30s", silent(None, FAULT_AT, 30.0), window=FAULT_AT + 36.0),
)
FAULT_NAMES = [f.name for f in FAULTS]


# ---------------------------------------------------------------------------- the harness


@dataclass
class Outcome:
    result: RunResult | None
    error: BaseException | None


# BatchFixedLagSmoother has no marginal covariance in this GTSAM wheel: graphloc solves its
# window's dense information matrix at every keyframe (graph/backends.py), which costs the
# cube of the window, and its update re-solves the window. Over the default 5 s window it
# ran the fault suite's simulated 130 s drive in 12.2 s against fixed_lag's 1.0 s, and in
# 6.5 s over 2 s (session 21); the suite gives it a 2 s window, as test_graph_husky does
# (its solver and recovery are what the cells test, not the window's length).
BATCH_FIXED_LAG_WINDOW = 2.0


def config_for(estimator: str, config: Config) -> Config:
    """``config`` as the suite runs ``estimator`` with it (see BATCH_FIXED_LAG_WINDOW)."""
    if estimator != "batch_fixed_lag":
        return config
    return config.model_copy(update={"graph": config.graph.model_copy(
        update={"lag": BATCH_FIXED_LAG_WINDOW})})


def run_all(stream: Stream, out_dir: Path, estimators: Iterable[str] = ESTIMATORS,
            ms: Sequence[Measurement] | None = None) -> dict[str, Outcome]:
    """Every estimator over ``stream`` (read once), its outputs written to ``out_dir``.
    An exception is caught and returned, so one estimator's failure does not hide another's."""
    if ms is None:
        ms = list(stream)
    out: dict[str, Outcome] = {}
    for name in estimators:
        try:
            est = make_estimator(name, config_for(name, stream.config), stream.frames)
            r = run_estimator(ms, est, out_dir, stream_report=stream.report.to_dict)
            out[name] = Outcome(r, None)
        except Exception as exc:  # noqa: BLE001 - reported by the test
            out[name] = Outcome(None, exc)
    return out


def check_finite(r: RunResult) -> list[str]:
    bad = []
    for label, tr in (("online", r.online), ("final", r.final)):
        for f in ("t", "position", "orientation", "linear_velocity", "angular_velocity"):
            if not np.all(np.isfinite(getattr(tr, f))):
                bad.append(f"{label}.{f} not finite")
        if tr.pose_covariance is not None and len(tr):
            c = tr.pose_covariance
            if not np.all(np.isfinite(c)):
                bad.append(f"{label}.pose_covariance not finite")
            elif np.abs(c - np.swapaxes(c, 1, 2)).max() > 1e-6 * max(1.0, np.abs(c).max()):
                bad.append(f"{label}.pose_covariance not symmetric")
            elif np.linalg.eigvalsh(0.5 * (c + np.swapaxes(c, 1, 2))).min() < -1e-9 * max(
                    1.0, np.abs(c).max()):
                bad.append(f"{label}.pose_covariance not PSD")
    return bad


def check_files(r: RunResult) -> list[str]:
    """The outputs are complete and readable: TUM/CSV by graphloc and evo, the MCAP by
    rosbags, each with every state the run produced."""
    from evo.tools import file_interface
    from rosbags.highlevel import AnyReader

    bad = []
    n = len(r.online)
    for key, reader in (("online_tum", read_tum), ("online_csv", read_csv)):
        tr = reader(r.files[key])
        if len(tr) != n:
            bad.append(f"{key}: {len(tr)} rows, expected {n}")
    if n:
        evo_traj = file_interface.read_tum_trajectory_file(r.files["online_tum"])
        if evo_traj.num_poses != n:
            bad.append(f"evo reads {evo_traj.num_poses} poses of {n}")
    if r.smoothed is not None:
        for key, reader in (("smoothed_tum", read_tum), ("smoothed_csv", read_csv)):
            if len(reader(r.files[key])) != len(r.smoothed):
                bad.append(f"{key}: incomplete")
    with AnyReader([Path(r.files["bag"])]) as reader:
        count = sum(1 for _ in reader.messages())
    if count != n:
        bad.append(f"mcap: {count} messages, expected {n}")
    summary = json.loads(Path(r.files["summary"]).read_text())
    if summary.get("estimator") != r.name or "stream" not in summary:
        bad.append("summary.json incomplete")
    return bad


def reference_error(logd: Log, tr, fixes: Sequence[Gnss], since: float) -> float:
    """RMS horizontal distance after ``since``: to the truth (simulation), else to the
    clean GNSS fixes (antenna at base_link on the husky)."""
    keep = (tr.t >= since) & (tr.t <= tr.t[-1])
    if not keep.any():
        return math.nan
    if logd.truth is not None:
        ref = logd.truth(tr.t[keep])
        d = tr.position[keep, :2] - ref[:, :2]
        return float(np.sqrt(np.mean(np.sum(d**2, 1))))
    ft = np.array([f.t for f in fixes if since <= f.t <= tr.t[-1]])
    fp = np.array([f.position for f in fixes if since <= f.t <= tr.t[-1]])
    est = np.stack([np.interp(ft, tr.t, tr.position[:, i]) for i in range(2)], 1)
    return float(np.sqrt(np.mean(np.sum((est - fp[:, :2]) ** 2, 1))))


MATRIX: dict[tuple[str, str, str], dict[str, Any]] = {}  # (log, fault, estimator) -> row
EXAMPLES: dict[str, int] = {}  # property test -> examples hypothesis ran


