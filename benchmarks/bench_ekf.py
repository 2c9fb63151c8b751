"""Real-time factor of the EKF and the UKF (log seconds / wall seconds), the filter alone.

The stream is read into memory first and timed apart, so the figure is the filter's cost,
not the bag reader's. ekf, ekf_rts, ukf (robot_localization's letter, the default) and
ukf_textbook (``ekf.ukf_letter: false``) run in turn on the same measurements in the same
run, so ``ukf_time_ratio`` (UKF wall time / EKF wall time) holds on a loaded machine too.
Run: ``.venv/bin/python benchmarks/bench_ekf.py``; writes benchmarks/results/ekf.json.
``--out PATH`` writes elsewhere, ``--repeats N`` (default 3) sets the runs per estimator, of
which the best counts. The graphloc timed is whichever Python imports (``PYTHONPATH``): the
same script times another checkout, e.g. the tree before a refactor, for a comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import graphloc
from graphloc.config import load_config
from graphloc.ekf import Ekf, Ukf
from graphloc.sources import open_stream

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data" / "robot_localization"
TARGET_RTF = 300.0
TARGET_UKF_RTF = 100.0  # issue 17


def _builders(config):
    textbook = config.model_copy(update={"ekf": config.ekf.model_copy(
        update={"ukf_letter": False})})
    return {
        "ekf": lambda frames: Ekf(config, frames),
        "ekf_rts": lambda frames: Ekf(config, frames, rts=True),
        "ukf": lambda frames: Ukf(config, frames),
        "ukf_textbook": lambda frames: Ukf(textbook, frames),
    }


def bench(name: str, log: str | Path, config_path: Path, static: Path | None = None,
          repeats: int = 3) -> dict:
    config = load_config(config_path, static_transforms=static)
    t0 = time.perf_counter()
    stream = open_stream(log, config)
    measurements = list(stream)
    read_s = time.perf_counter() - t0
    log_s = measurements[-1].t - measurements[0].t
    out: dict = {"log": str(log), "measurements": len(measurements), "log_seconds": log_s,
                 "read_seconds": read_s}
    for key, build in _builders(config).items():
        walls, cpus = [], []
        for _ in range(repeats):  # best of a few: other processes share the machine
            est = build(stream.frames)
            w, c = time.perf_counter(), time.process_time()
            for m in measurements:
                est.process(m)
            est.finish()
            walls.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
        us = min(cpus) / len(measurements) * 1e6
        target = TARGET_UKF_RTF if key.startswith("ukf") else TARGET_RTF
        out[key] = {"wall_seconds": min(walls), "cpu_seconds": min(cpus),
                    "rtf": log_s / min(walls), "rtf_cpu": log_s / min(cpus),
                    "cpu_us_per_message": us, "published": est.summary()["published"]}
        if key.startswith("ukf"):
            out[key]["time_ratio_to_ekf"] = min(cpus) / out["ekf"]["cpu_seconds"]
            out[key]["covariance_repairs"] = est.summary()["unscented"]["covariance_repairs"]
        print(f"{name:6s} {key:12s} {len(measurements):6d} msgs  {log_s:7.1f} s of log  "
              f"wall {min(walls):6.3f} s  RTF {log_s / min(walls):6.0f}x  "
              f"(CPU {log_s / min(cpus):6.0f}x, {us:5.1f} us/msg; target {target:.0f}x)")
    for key in ("ukf", "ukf_textbook"):
        print(f"{name:6s} {key:12s} CPU time {out[key]['time_ratio_to_ekf']:.2f}x the EKF's")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "ekf.json")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"graphloc from {Path(graphloc.__file__).parent}")
    load_before = os.getloadavg()[0]
    results = {
        "graphloc": str(Path(graphloc.__file__).parent),
        "husky": bench("husky", DATA / "husky_bag1.bag", DATA / "husky_bag1_ekf.yaml",
                       DATA / "husky_bag1_expected.yaml", repeats=args.repeats),
        "kitti": bench("kitti", "kitti", ROOT / "config" / "kitti.yaml", repeats=args.repeats),
        "target_rtf": TARGET_RTF,
        "target_ukf_rtf": TARGET_UKF_RTF,
        "python": platform.python_version(),
        "machine": platform.machine(),
        # A shared machine inflates wall time; the CPU figure is the process's own time.
        "load_average_1min": [load_before, os.getloadavg()[0]],  # before, after
    }
    print(f"load average (1 min) {load_before:.2f} before, {os.getloadavg()[0]:.2f} after "
          f"on {os.cpu_count()} cores")
    path = args.out
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
