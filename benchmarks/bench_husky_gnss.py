"""Real GNSS on a real robot: husky_bag1 with /fix (config/husky.yaml), every estimator.

Accuracy: horizontal RMSE (and p95) of the online and smoothed estimates, interpolated at
the fixes' stamps, against the fixes the estimator did not see and against those it fused,
in two experiments: GNSS withheld over 60-90, 200-230 and 300-330 s, and every other fix
withheld. The gate: every fix offered, the share each estimator's
``pose_rejection_threshold`` rejects at three thresholds. Speed: the real-time factor (log
seconds per estimator second) and the p99 keyframe update, beside the time to read the
stream (the reference timed in the same run).
Where isam2's and fixed_lag's time goes (solver update, reading the newest state,
marginals, the gate's joint marginal, finish(), the rest) is printed after the tables,
beside the same smoothers on the KITTI drive timed in the same run (bench_graph.py's 0.1 s
keyframes): real-time factors, factors a second of log and the time a factor; then both
logs alternated over three rounds, the ratio taken within each (this machine's speed drifts
by up to 2x within minutes, so a single pair lands anywhere in that range); then what a
GNSS fix costs on each log (its gate, factors, update and read) against what the rest
costs a second of log (fix_cost); and beside
the same smoothers without the IMU's yaw (no alignment variables: what those cost) and
with its orientation fused at every keyframe (``orientation_period`` 0: what that costs).
The IMU's estimated heading offset per 50 s, every estimator's (smoothed where it has it),
is printed beside the fixes' direction of travel minus the IMU's yaw, with how well the
fixes know that (a 95 % interval per stretch, graphloc.alignment). A reference
that needs no estimator is printed first: the gyro and odometry's dead reckoning through
each gap, pinned to the fixes at both ends, and placed on the withheld fixes themselves,
the best any estimate of that shape could do (pinned_dead_reckoning).

    .venv/bin/python benchmarks/bench_husky_gnss.py
        [--estimators ekf,ekf_rts,isam2,fixed_lag,batch] [--gaps 60-90,200-230,300-330]

Prints tables and writes benchmarks/results/husky_gnss.json (``--out PATH`` elsewhere; a
run of some of the estimators writes husky_gnss.<names>.json unless told, so the record of
the whole comparison is not replaced by a part of it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from evo.core.geometry import umeyama_alignment

from graphloc.alignment import stretch_median_intervals, stretch_medians, track_minus_yaw
from graphloc.config import load_config
from graphloc.distributed.grid import apply_overrides
from graphloc.estimator import OFFLINE, make_estimator
from graphloc.frames import Mounts
from graphloc.measurements import Gnss, Imu, Odometry
from graphloc.sources import open_stream

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT.parent / "shared" / "data" / "robot_localization" / "husky_bag1.bag"
GAPS = ((60.0, 90.0), (200.0, 230.0), (300.0, 330.0))
ALL = "ekf,ekf_rts,isam2,fixed_lag,batch"
# The GNSS gate's Mahalanobis distances: chi-square with 3 degrees of freedom at 95 % and
# 99 % (sqrt of 7.815 and 11.345), and the README's example.
GATES = {"chi2 95 %": 2.7955, "chi2 99 %": 3.3682, "5.0": 5.0}


def rmse(t: np.ndarray, xy: np.ndarray, fixes: list[Gnss]) -> tuple[float, float]:
    ft = np.array([f.t for f in fixes])
    fp = np.array([f.position[:2] for f in fixes])
    inside = (ft >= t[0]) & (ft <= t[-1])
    est = np.stack([np.interp(ft[inside], t, xy[:, k]) for k in range(2)], 1)
    e = np.linalg.norm(est - fp[inside], axis=1)
    return float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))


def experiment(name: str, config, frames, ms, withheld, fused, log_seconds: float,
               gaps: tuple[tuple[float, float], ...] = ()) -> dict:
    """One estimator over ``ms``: its RMSE against the withheld and the fused fixes,
    online and smoothed (and per gap, s after the first message, where ``gaps`` are
    given), its speed, and what its summary says of the fixes and the alignment."""
    est = make_estimator(name, config, frames)
    online = []
    start = time.perf_counter()
    for m in ms:
        s = est.process(m)
        if s is not None:
            online.append((s.t, s.position[0], s.position[1]))
    smoothed = est.finish()
    wall = time.perf_counter() - start
    on = np.array(online)
    row = {"wall_s": wall, "real_time_factor": log_seconds / wall,
           "online_withheld": rmse(on[:, 0], on[:, 1:], withheld),
           "online_fused": rmse(on[:, 0], on[:, 1:], fused)}
    if name in OFFLINE and len(smoothed):
        row["smoothed_withheld"] = rmse(smoothed.t, smoothed.position, withheld)
        row["smoothed_fused"] = rmse(smoothed.t, smoothed.position, fused)
    for a, b in gaps:
        inside = [f for f in withheld if a <= f.t - ms[0].t <= b]
        per = row.setdefault("per_gap", {})[f"{a:g}-{b:g}"] = {
            "online": rmse(on[:, 0], on[:, 1:], inside)[0]}
        if "smoothed_withheld" in row:
            per["smoothed"] = rmse(smoothed.t, smoothed.position, inside)[0]
    summary = est.summary()
    if "keyframe_update" in summary:  # the graph's: Latency.to_dict()
        update = summary["keyframe_update"]
        row["update_ms_p50"], row["update_ms_p99"] = update["p50_ms"], update["p99_ms"]
        row["keyframes"], row["factors"] = summary["keyframes"], sum(summary["factors"].values())
    row["gnss"] = summary["sensors"].get("gps")
    if summary.get("alignment"):
        row["alignment"] = summary["alignment"]
    return row


def timed(name: str, config, frames, ms) -> tuple[float, dict]:
    """One run of estimator ``name`` over ``ms``: its wall seconds and its summary."""
    est = make_estimator(name, config, frames)
    start = time.perf_counter()
    for m in ms:
        est.process(m)
    est.finish()
    return time.perf_counter() - start, est.summary()


def kitti_drive():
    """The KITTI drive as benchmarks/bench_graph.py runs it (0.1 s keyframes; the IMU and
    1 Hz fixes alone): (config, frames, measurements)."""
    config = apply_overrides(load_config(ROOT / "config" / "kitti.yaml"),
                             {"graph.keyframe_period": 0.1})
    stream = open_stream("kitti", config)
    return config, stream.frames, list(stream)


def kitti_reference(names: list[str], kitti) -> dict:
    """The same smoothers on the KITTI drive (kitti_drive()), timed in this run: real-time
    factor, keyframes and factors."""
    config, frames, ms = kitti
    log_seconds = ms[-1].t - ms[0].t
    out = {}
    for name in names:
        wall, summary = timed(name, config, frames, ms)
        out[name] = {"log_s": log_seconds, "wall_s": wall,
                     "real_time_factor": log_seconds / wall,
                     "keyframes": summary["keyframes"],
                     "factors": sum(summary["factors"].values())}
    return out


def alternated_speed(names: list[str], config, frames, ms, kitti, rounds: int = 3) -> dict:
    """Each smoother on husky_bag1 (``ms``) and then on KITTI, ``rounds`` times over: this
    machine's speed drifts by up to 2x within minutes, so the ratio of the two real-time
    factors is taken within each round (and its median), not between two runs minutes
    apart. ``kitti``: kitti_drive()."""
    k_config, k_frames, k_ms = kitti
    log_seconds, k_log = ms[-1].t - ms[0].t, k_ms[-1].t - k_ms[0].t
    out: dict = {name: {"husky": [], "kitti": []} for name in names}
    for _ in range(rounds):
        for name in names:
            out[name]["husky"].append(log_seconds / timed(name, config, frames, ms)[0])
            out[name]["kitti"].append(k_log / timed(name, k_config, k_frames, k_ms)[0])
    for row in out.values():
        row["ratio"] = [h / k for h, k in zip(row["husky"], row["kitti"], strict=True)]
        row["ratio_median"] = float(np.median(row["ratio"]))
    return out


# Where a smoother's time goes: its solver's calls, by what they are for.
_SOLVER_CALLS = {"update": "solver update", "pose": "reading the newest state",
                 "velocity": "reading the newest state", "bias": "reading the newest state",
                 "point": "reading the newest state", "covariance": "marginals",
                 "joint_covariance": "gate and NIS (joint marginal)",
                 "estimate": "finish: the whole graph re-solved"}


@contextmanager
def calls_timed(cls: type, purposes: dict[str, str], spent: dict[str, float],
                calls: dict[str, int] | None = None) -> Iterator[None]:
    """Inside the block, each method of ``cls`` named in ``purposes`` adds its seconds to
    ``spent[purpose]`` (and one to ``calls[purpose]``), wrapped on the class and put back
    after."""
    saved = {m: vars(cls).get(m) for m in purposes}  # None: inherited
    for method, purpose in purposes.items():
        original = getattr(cls, method)

        def counted(self, *a, _f=original, _p=purpose):
            t0 = time.perf_counter()
            try:
                return _f(self, *a)
            finally:
                spent[_p] = spent.get(_p, 0.0) + time.perf_counter() - t0
                if calls is not None:
                    calls[_p] = calls.get(_p, 0) + 1
        setattr(cls, method, counted)
    try:
        yield
    finally:
        for method, original in saved.items():
            if original is None:
                delattr(cls, method)
            else:
                setattr(cls, method, original)


def time_split(name: str, config, frames, ms) -> dict[str, float]:
    """One run of backend ``name`` with its solver's calls timed: seconds per purpose, and
    the rest (Python: inputs, prediction, factors, bookkeeping)."""
    spent: dict[str, float] = {}
    with calls_timed(type(make_estimator(name, config, frames).backend), _SOLVER_CALLS, spent):
        total, _ = timed(name, config, frames, ms)
    spent["the rest (Python)"] = total - sum(spent.values())
    spent["total"] = total
    return spent


def fix_cost(name: str, config, frames, ms) -> dict[str, float]:
    """One run of smoother ``name`` with its handling of each GNSS fix timed (the gate, the
    factors, the update and the read that follow, all in Smoother._gnss): fixes a second
    of log, ms a fix, and what the fixes and the rest cost a second of log (ms)."""
    spent: dict[str, float] = {}
    calls: dict[str, int] = {}
    with calls_timed(type(make_estimator(name, config, frames)), {"_gnss": "fixes"}, spent,
                     calls):
        total, _ = timed(name, config, frames, ms)
    log_s, fixes = ms[-1].t - ms[0].t, calls["fixes"]
    return {"fixes_a_second": fixes / log_s, "ms_a_fix": 1e3 * spent["fixes"] / fixes,
            "fixes_ms_a_second": 1e3 * spent["fixes"] / log_s,
            "rest_ms_a_second": 1e3 * (total - spent["fixes"]) / log_s}


def pinned_dead_reckoning(config, ms, frames, withheld, fixes, gaps, margin: float = 8.0
                          ) -> tuple[dict, dict]:
    """Estimator-free references for the gaps: the IMU's yaw rate (through its mount)
    integrated to a heading, the wheel odometry's body velocity turned by it and integrated,
    over each gap plus ``margin`` s either side, then rotated and shifted (no scale) onto
    the fused fixes of those margins (pinned), and, for a bound, onto the withheld fixes
    themselves (the best rigid placement: what no estimator that keeps this path's shape
    could beat). RMSE against the withheld fixes, per gap and all: what the gyro and the
    odometry alone say about the shape of the path inside the gaps."""
    imu = [m for m in ms if isinstance(m, Imu)]
    sensor = next(s for s in config.sensors if s.name == imu[0].sensor)
    rot = Mounts(frames, config.frames.base_link_frame).of(sensor, imu[0].frame_id).rotation
    it = np.array([m.t for m in imu])
    yaw_rate = np.array([m.angular_velocity for m in imu]) @ rot.T
    heading = np.concatenate([[0.0], np.cumsum(yaw_rate[:-1, 2] * np.diff(it))])
    odom = [m for m in ms if isinstance(m, Odometry) and m.linear_velocity is not None]
    ot = np.array([m.t for m in odom])
    ov = np.array([m.linear_velocity[:2] for m in odom])
    t0 = ms[0].t
    out: dict[str, dict] = {"pinned": {}, "best": {}}
    errors: dict[str, list] = {"pinned": [], "best": []}
    for a, b in gaps:
        t = np.arange(t0 + a - margin, t0 + b + margin, 0.01)
        h = np.interp(t, it, heading)
        v = np.stack([np.interp(t, ot, ov[:, k]) for k in range(2)], 1)
        vw = np.stack([np.cos(h) * v[:, 0] - np.sin(h) * v[:, 1],
                       np.sin(h) * v[:, 0] + np.cos(h) * v[:, 1]], 1)
        path = np.concatenate([[[0.0, 0.0]], np.cumsum(vw[:-1] * np.diff(t)[:, None], 0)])
        near = [f for f in fixes if t[0] <= f.t <= t[-1]]
        inside = [f for f in withheld if t0 + a <= f.t <= t0 + b]
        truth = np.array([f.position[:2] for f in inside])

        def at(fs, t=t, path=path):
            return np.stack([np.interp([f.t for f in fs], t, path[:, k]) for k in range(2)], 1)

        for placing, onto in (("pinned", near), ("best", inside)):
            # the rotation and shift (no scale) that put the path on those fixes
            r, shift, _ = umeyama_alignment(at(onto).T, np.array([f.position[:2]
                                                                  for f in onto]).T)
            e = np.linalg.norm(at(inside) @ r.T + shift - truth, axis=1)
            out[placing][f"{a:g}-{b:g}"] = float(np.sqrt(np.mean(e**2)))
            errors[placing].append(e)
    for placing, e in errors.items():
        out[placing]["all"] = float(np.sqrt(np.mean(np.concatenate(e) ** 2)))
    return out["pinned"], out["best"]


def gate_experiment(config, frames, ms, fixes, names) -> dict:
    """Every fix offered, the IMU's yaw fused (robot_localization's file), the GNSS gated
    by ``pose_rejection_threshold`` at the chi-square points of 3 degrees of freedom where a
    consistent estimator rejects 5 % and 1 % of the fixes, and at the README's 5.0: the
    share each estimator rejects, and its online RMSE against every fix."""
    out: dict = {}
    print("\nhusky_bag1 + /fix, every fix offered to the gate (pose_rejection_threshold): "
          "fixes rejected, online RMSE against all fixes")
    print(f"{'estimator':10}" + "".join(f"{f'gate {k}':>24}" for k in GATES))
    for name in (n for n in names if n != "ekf_rts"):  # (its forward pass is the EKF's)
        row = {}
        for label, threshold in GATES.items():
            gated = apply_overrides(config, {"sensors.gps.pose_rejection_threshold": threshold})
            est = make_estimator(name, gated, frames)
            online = [s for s in map(est.process, ms) if s is not None]
            est.finish()
            fix = est.summary()["sensors"]["gps"]
            on = np.array([(s.t, *s.position[:2]) for s in online])
            row[label] = {"threshold": threshold, "offered": fix["messages"],
                          "rejected": fix["rejected_by_gate"],
                          "rejected_share": fix["rejected_by_gate"] / fix["messages"],
                          "let_in_after_gate_rejected_all":
                              fix["let_in_after_gate_rejected_all"],
                          "online_all_fixes": rmse(on[:, 0], on[:, 1:], fixes)}
        out[name] = row
        print(f"{name:10}" + "".join(
            f"{r['rejected']:>7d} ({100 * r['rejected_share']:4.1f} %) "
            f"{r['online_all_fixes'][0]:5.2f} m" for r in row.values()), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--estimators", default=ALL)
    ap.add_argument("--out", type=Path, default=None,
                    help="the JSON file, or a folder for it (default: benchmarks/results)")
    ap.add_argument("--gaps", default=",".join(f"{a:g}-{b:g}" for a, b in GAPS),
                    help="the windows GNSS is withheld over, s after the first message")
    args = ap.parse_args()
    gaps = tuple(tuple(float(x) for x in g.split("-")) for g in args.gaps.split(","))
    # Where the results go, settled before minutes of runs rather than after them.
    part = "" if args.estimators == ALL else "." + args.estimators.replace(",", "_")
    if gaps != GAPS:
        part += ".gaps_" + args.gaps.replace(",", "_")
    out = args.out if args.out is not None else ROOT / "benchmarks" / "results"
    if out.is_dir():
        out = out / f"husky_gnss{part}.json"
    if not out.parent.is_dir():
        ap.error(f"--out {args.out}: no folder {out.parent}")
    config = load_config(ROOT / "config" / "husky.yaml")
    results: dict = {"machine": platform.machine(), "cpus": os.cpu_count(),
                     "load_avg": os.getloadavg()}
    start = time.perf_counter()
    stream = open_stream(BAG, config, drops=[f"gps:{a:g}-{b:g}" for a, b in gaps])
    gap_ms = list(stream)
    read_s = time.perf_counter() - start
    log_seconds = gap_ms[-1].t - gap_ms[0].t
    results["read_stream_s"] = read_s
    gap_withheld = [m for m in stream.withheld if isinstance(m, Gnss)]
    gap_fused = [m for m in gap_ms if isinstance(m, Gnss)]
    every = list(open_stream(BAG, config))
    fixes = [m for m in every if isinstance(m, Gnss)]
    odd = {id(m) for m in fixes[1::2]}
    experiments = {
        "gaps": (gap_ms, gap_withheld, gap_fused),
        "every_other_fix": ([m for m in every if id(m) not in odd],
                            [m for m in fixes if id(m) in odd],
                            [m for m in fixes if id(m) not in odd]),
    }
    reference, bound = pinned_dead_reckoning(config, gap_ms, stream.frames, gap_withheld,
                                             gap_fused, gaps)
    results["gaps_pinned_dead_reckoning"] = reference
    results["gaps_best_rigid_dead_reckoning"] = bound
    print("gyro + odometry dead reckoning through each gap, RMSE against the withheld fixes "
          "(m), pinned to the fixes at both ends: " + ", ".join(
              f"{k} {v:.2f}" for k, v in reference.items())
          + "; placed on the withheld fixes themselves (a bound): " + ", ".join(
              f"{k} {v:.2f}" for k, v in bound.items()))
    for label, (ms, withheld, fused) in experiments.items():
        print(f"\nhusky_bag1 + /fix, {label}: {len(withheld)} fixes withheld, {len(fused)} "
              f"fused; reading the stream {read_s:.2f} s")
        print(f"{'estimator':10} {'online/withheld':>16} {'online/fused':>13} "
              f"{'smoothed/withheld':>18} {'smoothed/fused':>15} {'x real time':>12} "
              f"{'/ read':>7} {'p99 ms':>7}")
        results[label] = {}
        for name in args.estimators.split(","):
            row = experiment(name, config, stream.frames, ms, withheld, fused, log_seconds,
                             gaps if label == "gaps" else ())
            results[label][name] = row

            def f(key: str, r=row) -> str:
                return f"{r[key][0]:.2f} ({r[key][1]:.1f})" if key in r else "-"

            p99 = row.get("update_ms_p99")  # None: no keyframe update (or not a graph)
            print(f"{name:10} {f('online_withheld'):>16} {f('online_fused'):>13} "
                  f"{f('smoothed_withheld'):>18} {f('smoothed_fused'):>15} "
                  f"{row['real_time_factor']:12.1f} {row['wall_s'] / read_s:7.1f} "
                  f"{float('nan') if p99 is None else p99:7.1f}", flush=True)
            if row.get("per_gap"):
                print(f"{'':10} per gap: " + ", ".join(
                    f"{k} {v['online']:.2f}" + (f" / {v['smoothed']:.2f}" if "smoothed" in v
                                                else "") for k, v in row["per_gap"].items())
                      + " (online" + (" / smoothed)" if name in OFFLINE else ")"))
    results["gate"] = gate_experiment(config, stream.frames, every, fixes,
                                      args.estimators.split(","))
    log_seconds = gap_ms[-1].t - gap_ms[0].t
    smoothers = [n for n in ("isam2", "fixed_lag") if n in args.estimators.split(",")]
    if smoothers:
        drive = kitti_drive()
        kitti = kitti_reference(smoothers, drive)
        results["kitti_reference"] = kitti
        print("\nper second of log, husky_bag1 (gaps) against KITTI (0.1 s keyframes), this run:")
        for name in smoothers:
            h, k = results["gaps"][name], kitti[name]
            h_fps, k_fps = h["factors"] / log_seconds, k["factors"] / k["log_s"]
            h_us, k_us = 1e6 * h["wall_s"] / h["factors"], 1e6 * k["wall_s"] / k["factors"]
            print(f"{name:10} {h['real_time_factor']:5.1f}x against {k['real_time_factor']:5.1f}x "
                  f"(ratio {h['real_time_factor'] / k['real_time_factor']:.2f}); factors a second "
                  f"{h_fps:.1f} against {k_fps:.1f} ({h_fps / k_fps:.2f}x); us a factor {h_us:.0f} "
                  f"against {k_us:.0f} ({h_us / k_us:.2f}x); keyframes a second "
                  f"{h['keyframes'] / log_seconds:.1f} against {k['keyframes'] / k['log_s']:.1f}")
        rounds = alternated_speed(smoothers, config, stream.frames, gap_ms, drive)
        results["alternated_speed"] = rounds
        print(f"alternated, {len(rounds[smoothers[0]]['ratio'])} rounds of husky_bag1 then "
              "KITTI (the ratio taken within each round):")
        for name, row in rounds.items():
            print(f"{name:10} husky {min(row['husky']):5.1f}-{max(row['husky']):5.1f}x, KITTI "
                  f"{min(row['kitti']):5.1f}-{max(row['kitti']):5.1f}x; ratio median "
                  f"{row['ratio_median']:.2f} ({min(row['ratio']):.2f}-{max(row['ratio']):.2f})")
        print("the GNSS fixes' share (their gate, factors, update and read), one run of each "
              "log:")
        for name in smoothers:
            h, k = fix_cost(name, config, stream.frames, gap_ms), fix_cost(name, *drive)
            results.setdefault("fix_cost", {})[name] = {"husky": h, "kitti": k}
            print(f"{name:10} fixes {h['fixes_a_second']:.2f} a second of log x "
                  f"{h['ms_a_fix']:.2f} ms = {h['fixes_ms_a_second']:.2f} ms, against KITTI's "
                  f"{k['fixes_a_second']:.2f} x {k['ms_a_fix']:.2f} = "
                  f"{k['fixes_ms_a_second']:.2f} ms; the rest {h['rest_ms_a_second']:.2f} "
                  f"against {k['rest_ms_a_second']:.2f} ms a second of log "
                  f"({h['rest_ms_a_second'] / k['rest_ms_a_second']:.2f}x)")
        # The IMU's aligned yaw ties the keyframes it is fused at to a 6-dof alignment
        # variable: its cost, and that of fusing it at every keyframe, timed in this run.
        imu = next(s for s in config.sensors if s.kind == "imu" and "yaw" in s.fused)
        variants = {
            f"without {imu.name}'s yaw (no alignment variables)": ("without_imu_yaw", {
                f"sensors.{imu.name}.fuse": [f for f in imu.fused if f != "yaw"]}),
            f"{imu.name}'s orientation at every keyframe (orientation_period 0)": (
                "orientation_every_keyframe", {"graph.orientation_period": 0.0}),
        }
        for label, (key, overrides) in variants.items():
            print(f"{label}, the same gaps:")
            variant = apply_overrides(config, overrides)
            for name in smoothers:
                row = experiment(name, variant, stream.frames, gap_ms, gap_withheld,
                                 gap_fused, log_seconds)
                default = results["gaps"][name]
                results.setdefault(key, {})[name] = row
                print(f"{name:10} {row['real_time_factor']:5.1f}x against "
                      f"{default['real_time_factor']:5.1f}x by default "
                      f"({row['real_time_factor'] / default['real_time_factor']:.2f}x; against "
                      f"KITTI {row['real_time_factor'] / kitti[name]['real_time_factor']:.2f}); "
                      f"online {row['online_withheld'][0]:.2f} m against "
                      f"{default['online_withheld'][0]:.2f} m, smoothed "
                      + (f"{row['smoothed_withheld'][0]:.2f} m against "
                         f"{default['smoothed_withheld'][0]:.2f} m"
                         if "smoothed_withheld" in row else "-"))
    for name in ("isam2", "fixed_lag"):
        if name in args.estimators.split(","):
            split = time_split(name, config, stream.frames, gap_ms)
            results.setdefault("time_split_s", {})[name] = split
            print(f"\n{name}, gaps: where the time goes (s of {split['total']:.1f} for "
                  f"{log_seconds:.0f} s of log): " + ", ".join(
                      f"{k} {v:.2f} ({100 * v / split['total']:.0f} %)"
                      for k, v in split.items() if k != "total"))
    # The IMU's yaw offset against what the data say it is (the fixes' direction of travel
    # minus the IMU's yaw), median per 50 s, every other fix fused (the gaps hide the drift).
    t0 = every[0].t
    imu_frame = next(m.frame_id for m in every if isinstance(m, Imu))
    rows = track_minus_yaw(every, stream.frames.lookup(
        config.frames.base_link_frame, imu_frame).rotation, t0)
    starts = np.arange(0.0, rows[-1, 0], 50.0)
    track = stretch_medians(rows[:, 0], rows[:, 1], starts)
    # How well the fixes know it: their errors persist for seconds (block bootstrap)
    interval = stretch_median_intervals(rows[:, 0], rows[:, 1], starts)
    results["yaw_offset_per_50s"] = {"gnss_track_minus_imu": track,
                                     "gnss_track_minus_imu_95": interval}
    print("\nthe IMU's yaw offset to ENU, median per 50 s (deg), every other fix fused; the "
          "worst difference from the reference, and outside its 95 % interval:\n"
          f"{'':22}" + "".join(f"{a:>7.0f}" for a in track) + "  worst |diff|  outside")
    print(f"{'GNSS track - IMU yaw':22}" + "".join(f"{v:7.1f}" for v in track.values()))
    print("  its 95 % interval: " + ", ".join(
        f"{a:.0f} s {lo:.0f}-{hi:.0f}" for a, (lo, hi) in interval.items()))
    for name, row in results["every_other_fix"].items():
        entry = row.get("alignment", {}).get("imu0", {})
        smoothed = entry.get("smoothed")
        if smoothed and smoothed[0][0] - t0 > 50.0:  # (fixed_lag's: its last window only)
            smoothed = None
        hist = smoothed or entry.get("history")
        if not hist or name == "ekf_rts" and not smoothed:  # (online, it is the EKF)
            continue
        h = np.array(hist)
        med = stretch_medians(h[:, 0] - t0, h[:, 1], track)
        worst = max(abs(med[a] - track[a]) for a in track)
        outside = max(max(interval[a][0] - med[a], med[a] - interval[a][1], 0.0)
                      for a in track)
        results["yaw_offset_per_50s"][name] = med
        label = f"{name} ({'smoothed' if smoothed else 'online'})"
        print(f"{label:22}" + "".join(f"{v:7.1f}" for v in med.values())
              + f"  {worst:6.1f}  {outside:11.1f}")
    out.write_text(json.dumps(results, indent=1, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
