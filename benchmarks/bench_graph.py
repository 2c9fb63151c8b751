"""Factor-graph smoother speed on the KITTI drive: real-time factor and update latency.

Per backend: the whole drive (IMU 100 Hz, GPS 1 Hz, keyframes every 0.1 s: the targets'
setting, not config/kitti.yaml's 0.5 s) is read into memory first, then fed one measurement
at a time; only the estimator is timed (process() for every measurement, then finish()).
Latencies: one keyframe update (solver update, reading the newest state and its marginals)
and one process() call.

    .venv/bin/python benchmarks/bench_graph.py [--backends isam2,fixed_lag] [--noise config]

Targets: isam2 and fixed_lag >= 100x real time with p99 update <= 10 ms; batch over the
whole log < 10 s. batch_fixed_lag (no target; Levenberg-Marquardt over the window at every
update) takes minutes at 0.1 s keyframes: ask for it with --backends.
Prints a table and writes benchmarks/results/graph.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from graphloc.config import ImuNoise, load_config
from graphloc.graph import GraphSmoother
from graphloc.sources import open_stream

ROOT = Path(__file__).resolve().parents[1]
# config/kitti.yaml's IMU noise is what the KITTI tests use; "metadata" is the drive's
# metadata file's (far stiffer, see the YAML comment).
METADATA = ImuNoise(accel_noise_density=0.01, gyro_noise_density=0.000175,
                    accel_bias_random_walk=0.000167, gyro_bias_random_walk=2.91e-6)


def bench(backend: str, config, frames, measurements, label: str | None = None) -> dict:
    smoother = GraphSmoother(config, frames, backend)
    per_call = np.empty(len(measurements))
    start = time.perf_counter()
    for i, m in enumerate(measurements):
        t0 = time.perf_counter()
        smoother.process(m)
        per_call[i] = time.perf_counter() - t0
    online = time.perf_counter() - start
    t0 = time.perf_counter()
    trajectory = smoother.finish()
    finish = time.perf_counter() - t0
    total = online + finish
    duration = measurements[-1].t - measurements[0].t
    updates = np.array(smoother.latencies)
    summary = smoother.summary()
    return {
        "backend": label or backend,
        "log_seconds": round(duration, 2),
        "keyframes": summary["keyframes"],
        "states_out": len(trajectory),
        "online_s": round(online, 3),
        "finish_s": round(finish, 3),
        "total_s": round(total, 3),
        "real_time_factor": round(duration / total, 1),
        "online_real_time_factor": round(duration / online, 1),
        "update_ms_p50": round(float(np.percentile(updates, 50)) * 1e3, 3),
        "update_ms_p99": round(float(np.percentile(updates, 99)) * 1e3, 3),
        "update_ms_max": round(float(updates.max()) * 1e3, 3),
        "process_ms_p50": round(float(np.percentile(per_call, 50)) * 1e3, 4),
        "process_ms_p99": round(float(np.percentile(per_call, 99)) * 1e3, 3),
        "recoveries": summary["recoveries"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="isam2,fixed_lag,batch")
    parser.add_argument("--noise", choices=("config", "metadata"), default="config")
    parser.add_argument("--keyframe-period", type=float, default=0.1,
                        help="the project's 0.1 s by default; 0: config/kitti.yaml's")
    parser.add_argument("--no-covariances", action="store_true",
                        help="skip the marginal covariances (pose covariance of each State)")
    parser.add_argument("--marginals-cost", action="store_true",
                        help="also run isam2 and fixed_lag with the online covariances on the "
                             "smoothed states: what the smoothed marginals cost")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" /
                        "graph.json")
    args = parser.parse_args()

    config = load_config(ROOT / "config" / "kitti.yaml")
    if args.noise == "metadata":
        config = config.model_copy(update={"sensors": tuple(
            s.model_copy(update={"imu_noise": METADATA}) if s.kind == "imu" else s
            for s in config.sensors)})
    if not args.keyframe_period:
        args.keyframe_period = config.graph.keyframe_period
    config = config.model_copy(update={"graph": config.graph.model_copy(
        update={"keyframe_period": args.keyframe_period,
                "covariances": not args.no_covariances})})
    load_before = os.getloadavg()
    stream = open_stream("kitti", config)
    measurements = list(stream)

    rows = [bench(b, config, stream.frames, measurements) for b in args.backends.split(",")]
    if args.marginals_cost:
        online_cov = config.model_copy(update={"graph": config.graph.model_copy(
            update={"smoothed_covariances": False})})
        for b in ("isam2", "fixed_lag"):
            ref = next((r for r in rows if r["backend"] == b), None)
            row = bench(b, online_cov, stream.frames, measurements, f"{b} (online cov)")
            rows.append(row)
            if ref is not None:
                print(f"{b}: smoothed marginals cost {ref['total_s'] - row['total_s']:.2f} s, "
                      f"total time ratio {ref['total_s'] / row['total_s']:.2f}")
    header = (f"{'backend':16} {'RTF':>7} {'online RTF':>10} {'total s':>8} {'upd p50 ms':>10} "
              f"{'upd p99 ms':>10} {'proc p99 ms':>11} {'keyframes':>9} {'recov':>5}")
    load_after = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average (1 min) {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after")
    print(f"KITTI drive, {len(measurements)} measurements, keyframes every "
          f"{args.keyframe_period} s, IMU noise: {args.noise}, covariances: "
          f"{not args.no_covariances}")
    print(header)
    for r in rows:
        print(f"{r['backend']:16} {r['real_time_factor']:7.1f} "
              f"{r['online_real_time_factor']:10.1f} "
              f"{r['total_s']:8.2f} {r['update_ms_p50']:10.3f} {r['update_ms_p99']:10.3f} "
              f"{r['process_ms_p99']:11.3f} {r['keyframes']:9d} {r['recoveries']:5d}")
    def target(backends: tuple[str, ...], ok) -> bool | None:
        """Met by every run of ``backends``; None (JSON null) when none of them ran."""
        runs = [r for r in rows if r["backend"] in backends]
        return all(ok(r) for r in runs) if runs else None

    targets = {
        "isam2_and_fixed_lag_rtf_ge_100": target(("isam2", "fixed_lag"),
                                                 lambda r: r["real_time_factor"] >= 100),
        "isam2_and_fixed_lag_p99_update_le_10ms": target(("isam2", "fixed_lag"),
                                                         lambda r: r["update_ms_p99"] <= 10),
        "batch_total_lt_10s": target(("batch",), lambda r: r["total_s"] < 10),
    }
    for k, v in targets.items():
        print(f"  {k}: {'not run' if v is None else 'met' if v else 'NOT met'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "benchmark": "graph", "data": "kitti", "keyframe_period": args.keyframe_period,
        "imu_noise": args.noise, "covariances": not args.no_covariances,
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(), "cores": os.cpu_count(),
        "load_average_1min": [round(load_before[0], 2), round(load_after[0], 2)],
        "results": rows, "targets": targets,
    }, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
