"""The live nodes' latency on a real robot's arrival times: husky_bag1 with /fix.

The nodes' core (graphloc.ros.live.LiveFilter, what the ROS 1 and ROS 2 nodes run) is fed
each message at the time the bag recorded it arriving (the IMU lands 21-36 ms after its
stamp, the wheel odometry and the fixes within a millisecond), and run as one node thread
would run it: a tick starts at its timer time, or (smoothers) when a message arrives or
the oldest held one comes in stamp order (LiveFilter.next_due), or when the previous tick
ends if that is later, and takes the compute time it measures here.
Latency is each message's arrival to the end of the tick whose published estimate includes
it, as the nodes report it; no sleeping, so the log runs as fast as the estimators do.

What a latency is made of: the wait for stamp order (the smoothers need it; the EKF fuses a
late message as ekf_node does) and the tick's compute. Both are printed, beside the EKF
replayed the same way (the reference). Each smoother also runs without waiting for the IMU
(``graphloc node --no-wait-for imu0``): its samples that land after a later-stamped
message was fused complete the IMU factors of the keyframes made before them
(GraphSmoother.complete_late). That run prints how many samples were completed late and
how many dropped, and how far its published positions, and its smoothed trajectory
(finish()), lie from the stamp-ordered run's at the same stamps (RMS, p99, max). Then each
publishes its estimate carried to the tick's time (ekf_node's ``predict_to_current_time``,
trajectory.extrapolated): the EKF, and the smoothers without waiting for the IMU, whose
late samples then reach a publication in their own tick; the same distances are printed.

    .venv/bin/python benchmarks/bench_live.py [--estimators ekf,fixed_lag,isam2]

Prints a table and writes benchmarks/results/live.json.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from graphloc.config import load_config
from graphloc.distributed.grid import apply_overrides
from graphloc.estimator import make_estimator
from graphloc.measurements import Measurement
from graphloc.ros.live import FUSES_LATE, LiveFilter, live_filter_for
from graphloc.sources.decode import CONVERTERS
from graphloc.timing import Latency

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT.parent / "shared" / "data" / "robot_localization" / "husky_bag1.bag"


def arrivals(config) -> list[tuple[float, Measurement]]:
    """(receive time s, measurement) of every configured topic, in the bag's order."""
    by_topic: dict[str, list] = {}
    for s in config.sensors:
        by_topic.setdefault(s.topic, []).append(s)
    out = []
    with AnyReader([BAG]) as reader:
        conns = [c for c in reader.connections if c.topic in by_topic]
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for sensor in by_topic[conn.topic]:
                out.append((stamp * 1e-9, CONVERTERS[sensor.kind](msg, sensor)))
    return out


class FixedWindow(LiveFilter):
    """The smoothers' node as it was (the reference for the stamp-order rule): it ticks on
    its timer alone and holds a fixed 0.05 s of stamps, whatever the sensors' delays."""

    def __init__(self, config, name: str):
        super().__init__(config, lambda c, f: make_estimator(name, c, f),
                         reorder_window=0.05, late="drop")
        self.tick_on_arrival = False

    def in_order_to(self, now_ros: float) -> float:
        return -math.inf


class VirtualClock:
    """The node's wall clock in the replay: the log's receive time, plus compute."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def replay(live: LiveFilter, clock: VirtualClock, messages, period: float,
           on_arrival: bool) -> dict:
    """One node thread: ticks at ``period`` (and at each arrival when ``on_arrival``)."""
    times = [a for a, _ in messages]
    events = np.arange(times[0], times[-1] + 1.0, period).tolist()
    if on_arrival:
        events = events + times
    heapq.heapify(events)
    busy, i, compute, positions = -np.inf, 0, [], []
    while events:
        start = max(heapq.heappop(events), busy)
        while i < len(messages) and messages[i][0] <= start:
            arrival, m = messages[i]
            live.push(m, arrival=arrival, arrival_ros=arrival)
            i += 1
        clock.now = start
        c0 = time.perf_counter()
        state = live.tick(start)
        spent = time.perf_counter() - c0
        busy = start + spent
        if state is not None:
            compute.append(spent)
            live.mark_published(state, wall=busy)
            positions.append((state.t, *state.position[:2]))
        due = live.next_due() if on_arrival else None
        if due is not None and due > start:
            heapq.heappush(events, due)  # the node's one-shot timer
    lat = live.latency().to_dict()
    c = Latency.of(compute).to_dict()
    report = live.report.to_dict()
    dropped = {name: counts["dropped"] for name, counts in report.items() if counts["dropped"]}
    completed = {name: counts["issues"]["late_completed"] for name, counts in report.items()
                 if "late_completed" in counts["issues"]}
    per_sensor = {n: Latency.of(v).to_dict() for n, v in live.sensor_latencies.items()}
    smoothed = live.estimator.finish() if live.estimator is not None else None
    return {"latency": lat, "per_sensor": per_sensor, "publishing_tick": c, "dropped": dropped,
            "completed_late": completed, "published": lat["count"], "messages": len(messages),
            "positions": np.array(positions),
            "smoothed": None if smoothed is None or not len(smoothed) else np.column_stack(
                [smoothed.t, smoothed.position[:, :2]])}


def apart(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """How far published positions ``b`` (t, x, y rows) lie from ``a`` at a's stamps."""
    if len(a) == 0 or len(b) == 0:
        return {"rms_m": math.nan, "p99_m": math.nan, "max_m": math.nan}
    inside = (a[:, 0] >= b[0, 0]) & (a[:, 0] <= b[-1, 0])
    xy = np.stack([np.interp(a[inside, 0], b[:, 0], b[:, k]) for k in (1, 2)], 1)
    d = np.linalg.norm(xy - a[inside, 1:], axis=1)
    return {"rms_m": float(np.sqrt(np.mean(d**2))), "p99_m": float(np.percentile(d, 99)),
            "max_m": float(d.max())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--estimators", default="ekf,fixed_lag,isam2")
    args = ap.parse_args()
    config = load_config(ROOT / "config" / "husky.yaml")
    start = time.perf_counter()
    messages = arrivals(config)
    read_s = time.perf_counter() - start
    period = 1.0 / config.ekf.frequency
    delays = {}
    for arrival, m in messages:
        delays.setdefault(m.sensor, []).append(arrival - m.t)
    delays = {n: {"p50_ms": 1e3 * float(np.median(d)), "max_ms": 1e3 * float(np.max(d))}
              for n, d in delays.items()}
    results: dict = {"machine": platform.machine(), "cpus": os.cpu_count(),
                     "load_avg": os.getloadavg(), "read_bag_s": read_s,
                     "timer_hz": config.ekf.frequency, "delays": delays, "runs": {}}
    print(f"husky_bag1 + /fix: {len(messages)} messages, read in {read_s:.1f} s; timer "
          f"{config.ekf.frequency:g} Hz; arrival minus stamp: " + ", ".join(
              f"{n} {d['p50_ms']:.1f} ms (max {d['max_ms']:.1f})" for n, d in delays.items()))
    names = [s.name for s in config.sensors]
    print(f"{'estimator':<36}{'ticks':<17}{'p50 ms':>8}{'p99 ms':>8}{'tick p99 ms':>13}"
          f"{'dropped':>10}   p99 ms per sensor ({', '.join(names)})")
    names_run = args.estimators.split(",")
    runs = [(name, name) for name in names_run]
    imus = tuple(s.name for s in config.sensors if s.kind == "imu")
    if imus:
        runs += [(f"{name}, no wait for IMU", name) for name in names_run
                 if name not in FUSES_LATE]
    # Published carried to the tick's time (predict_to_current_time): the EKF, and the
    # smoothers not waiting for the IMU, whose late samples then reach a publication at once.
    runs += [(f"{name}, to now" if name in FUSES_LATE or not imus
              else f"{name}, no wait for IMU, to now", name) for name in names_run]
    predicting = apply_overrides(config, {"ekf.predict_to_current_time": True})
    if "fixed_lag" in args.estimators:
        runs.append(("fixed_lag, as before", "fixed_lag"))
    stamp_ordered: dict[str, tuple] = {}  # each smoother's published and smoothed (t, x, y)
    for label, name in runs:
        clock = VirtualClock()
        if label.endswith("as before"):
            live = FixedWindow(config, name)
        else:
            live = live_filter_for(predicting if label.endswith("to now") else config, name,
                                   no_wait_for=imus if "no wait" in label else ())
        live.clock = clock
        on_arrival = live.tick_on_arrival
        row = replay(live, clock, messages, period, on_arrival)
        row["ticks"] = "timer + arrival" if on_arrival else "timer"
        row["first_estimate_s"] = live.first_estimate_s
        positions, smoothed = row.pop("positions"), row.pop("smoothed")
        if label == name:
            stamp_ordered[name] = (positions, smoothed)
        elif name in stamp_ordered and ("no wait" in label or label.endswith("to now")):
            ref_positions, ref_smoothed = stamp_ordered[name]
            row["published_apart_from_stamp_order"] = apart(ref_positions, positions)
            if smoothed is not None and ref_smoothed is not None:
                row["smoothed_apart_from_stamp_order"] = apart(ref_smoothed, smoothed)
        results["runs"][label] = row
        lat, c = row["latency"], row["publishing_tick"]
        print(f"{label:<36}{row['ticks']:<17}{lat['p50_ms']:8.1f}{lat['p99_ms']:8.1f}"
              f"{c['p99_ms']:13.2f}{sum(sum(d.values()) for d in row['dropped'].values()):10d}"
              "   " + ", ".join(f"{row['per_sensor'].get(n, {}).get('p99_ms', math.nan):.1f}"
                            for n in names))
        moved = row.get("published_apart_from_stamp_order")
        if moved:
            lost = {n: sum(d.values()) for n, d in row["dropped"].items()}
            print(f"{'':<36}completed late {row['completed_late']}, dropped per sensor "
                  f"{lost}; from the stamp-ordered run's at its stamps: published positions "
                  f"{moved['rms_m']:.3f} m RMS (p99 {moved['p99_m']:.3f}, max "
                  f"{moved['max_m']:.3f})", end="")
            sm = row.get("smoothed_apart_from_stamp_order")
            print("" if sm is None else f", smoothed {sm['rms_m']:.4f} m RMS (p99 "
                  f"{sm['p99_m']:.4f}, max {sm['max_m']:.4f})")
    ref = results["runs"].get("ekf")
    if ref:
        for row in results["runs"].values():
            row["p99_ratio_to_ekf"] = row["latency"]["p99_ms"] / ref["latency"]["p99_ms"]
    out = ROOT / "benchmarks" / "results" / "live.json"
    out.write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
