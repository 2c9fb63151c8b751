"""Fingerprint every estimator's output on fixed inputs, to prove a refactor changes no result.

    python tools/fingerprint.py OUT.json [--quick]      # FP_REPO=DIR: the tree to fingerprint

Runs ekf, ekf_rts, ukf, isam2, fixed_lag, batch on: husky_bag1 + /fix with three GNSS gaps,
a simulated 04 scenario (seed 1), tunnel (seed 2), and KITTI with a gap (not in --quick).
Writes, per (log, estimator), sha256 of the online and smoothed arrays (t, position,
orientation, velocities, covariance) and of the summary minus timing. Compare two files with
    python tools/fingerprint.py --diff A.json B.json
Timing fields are left out of the summaries (they are the machine's). CONTRIBUTING.md says
how to fingerprint the tree before a change beside the one after it.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(os.environ.get("FP_REPO", Path(__file__).resolve().parents[1])).resolve()
# The simulated logs, made by the tree being fingerprinted (its simulator is under test too).
SIM = Path(tempfile.gettempdir()) / "graphloc-fingerprint" / hashlib.sha256(
    str(REPO).encode()).hexdigest()[:12]
ESTIMATORS = ["ekf", "ekf_rts", "ukf", "isam2", "fixed_lag", "batch"]


def _hash_traj(tr) -> str | None:
    if tr is None:
        return None
    h = hashlib.sha256()
    for name in ("t", "position", "orientation", "linear_velocity", "angular_velocity",
                 "pose_covariance"):
        a = getattr(tr, name)
        if a is not None:
            h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    return h.hexdigest()[:16]


# Substrings of the keys left out: the timing record (graphloc.timing: "timing", its
# "latency", a graph's "keyframe_update", their "p50_ms" / "p99_ms") and the names before it
# ("update_ms_p99", "update_latency_ms_p50", ...), for FP_REPO trees of either age.
_TIMING = ("timing", "latency", "keyframe_update", "p50_ms", "p99_ms", "real_time", "wall",
           "finish_s", "update_ms", "_ms_p", "files")


def _strip(o):
    """The summary without what the machine decides (timing, latencies, file paths)."""
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if not any(w in k for w in _TIMING)}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _show_summary_diff(a, b, path: str = "") -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            _show_summary_diff(a.get(k), b.get(k), f"{path}.{k}")
    elif a != b:
        print(f"    {path}: {a!r} -> {b!r}")


def _sim(name: str, seed: int) -> tuple[Path, Path]:
    out = SIM / f"{name}_s{seed}.mcap"
    if not out.exists():
        SIM.mkdir(parents=True, exist_ok=True)
        from graphloc.sim import simulate

        simulate(name, out, seed=seed)
    return out, out.with_suffix(".yaml")


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    if sys.argv[1] == "--diff":
        a, b = (json.loads(Path(p).read_text()) for p in sys.argv[2:4])
        bad = 0
        missing = sorted(set(a) ^ set(b))
        if missing:
            print("only in one file (not compared):", ", ".join(missing))
        for k in sorted(set(a) & set(b)):
            fields = sorted(f for f in set(a[k]) & set(b[k]) if a[k][f] != b[k][f])
            if fields:
                bad += 1
                print("DIFF", k, ", ".join(fields))
                if "summary_json" in fields:
                    _show_summary_diff(json.loads(a[k]["summary_json"]),
                                       json.loads(b[k]["summary_json"]))
        print(f"{len(set(a) & set(b))} entries compared, {bad} differ")
        sys.exit(1 if bad else 0)
    from graphloc.config import load_config
    from graphloc.estimator import make_estimator
    from graphloc.pipeline import run_estimator
    from graphloc.sources import open_stream, parse_drop
    from graphloc.sources.kitti import kitti_config_path

    quick = "--quick" in sys.argv
    logs = [
        ("husky", str(REPO / "../shared/data/robot_localization/husky_bag1.bag"),
         REPO / "config/husky.yaml", ["gps:60-90", "gps:200-230", "gps:300-330"]),
    ]
    for name, seed, drops in (("04_gnss_odometry_long", 1, []), ("tunnel", 2, [])):
        log, cfg = _sim(name, seed)
        logs.append((f"{name}_s{seed}", str(log), cfg, drops))
    if not quick:
        logs.append(("kitti", "kitti", kitti_config_path(), ["gps:200-260"]))
    out: dict[str, object] = {}
    for label, log, cfg_path, drops in logs:
        cfg = load_config(cfg_path)
        stream = open_stream(log, cfg, drops=[parse_drop(d) for d in drops])
        ms = list(stream)
        for est_name in ESTIMATORS:
            est = make_estimator(est_name, cfg, stream.frames)
            r = run_estimator(ms, est)
            summ = json.dumps(_strip(r.summary), sort_keys=True, default=str)
            out[f"{label}/{est_name}"] = {
                "online": _hash_traj(r.online),
                "smoothed": _hash_traj(r.smoothed),
                "summary": hashlib.sha256(summ.encode()).hexdigest()[:16],
                "summary_json": summ,
                "final": [round(float(x), 6) for x in r.final.position[-1]],
            }
            shown = {k: v for k, v in out[f"{label}/{est_name}"].items() if k != "summary_json"}
            print(label, est_name, shown, flush=True)
    Path(sys.argv[1]).write_text(json.dumps(out, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
