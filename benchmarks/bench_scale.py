"""One long log: peak memory and real-time factor per estimator, ten minutes against an hour.

Each run is ``graphloc run`` in a fresh Python process (``--child``), so its peak resident
set (VmHWM) is its own: the stream read from disk, the estimator, the output files written
row by row. The child also samples its resident set (VmRSS) at each tenth of the log, which
shows whether memory is flat once the window is full or grows with the log.

The logs are the ``one_hour`` scenario (100 Hz IMU, 50 Hz chassis odometry, 5 Hz GNSS) cut
to ten minutes and in full, simulated once into ``--logs`` (default /tmp/graphloc-scale).

    .venv/bin/python benchmarks/bench_scale.py                    # ekf, fixed_lag, isam2
    .venv/bin/python benchmarks/bench_scale.py -e fixed_lag --tracemalloc 120,600

Target: the one-hour ``fixed_lag`` run's peak RSS within 1.2x the ten-minute run's.
Writes benchmarks/results/scale.json.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
TARGET_RATIO = 1.2
DURATIONS = {"10min": 600.0, "1h": 3600.0}


def _status_kib(field: str) -> int:
    """A field of /proc/self/status in KiB (VmRSS, VmHWM)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def make_logs(folder: Path, durations: dict[str, float], seed: int = 1) -> dict[str, Path]:
    """The one_hour scenario cut to each duration (simulated once, kept for re-runs)."""
    folder.mkdir(parents=True, exist_ok=True)
    logs = {}
    for label, seconds in durations.items():
        log = folder / f"one_hour_{label}.mcap"
        if not log.exists() or not log.with_suffix(".yaml").exists():
            # In a child process: the simulator holds the whole drive in memory.
            subprocess.run([sys.executable, "-c",
                            "import sys; from pathlib import Path; from graphloc.sim import "
                            "simulate; simulate('one_hour', Path(sys.argv[1]), seed=int("
                            "sys.argv[2]), duration=float(sys.argv[3]), overwrite=True)",
                            str(log), str(seed), str(seconds)], check=True)
        logs[label] = log
    return logs


def child(log: Path, config_path: Path, estimator: str, out_dir: Path,
          trace_at: list[float]) -> dict:
    """One run, in this (fresh) process; returns its figures."""
    import tracemalloc

    from graphloc.config import load_config
    from graphloc.estimator import make_estimator
    from graphloc.pipeline import run_estimator
    from graphloc.sources import open_stream

    rss_start = _status_kib("VmRSS")
    config = load_config(config_path)
    stream = open_stream(log, config)
    # keep_states=False / keep_history=False: graphloc run's streaming mode.
    est = make_estimator(estimator, config, stream.frames, keep_history=False)
    t0 = stream.start_time
    span = max(stream.end_time - t0, 1e-9)
    samples: list[tuple[float, float]] = []  # (fraction of the log, RSS MiB)
    traces: list[dict] = []
    pending = sorted(trace_at)
    if pending:
        tracemalloc.start(1)  # one frame: the allocating line, cheap enough
    state = {"next": 0.0}

    def tick(t: float) -> None:
        f = (t - t0) / span
        if f >= state["next"]:
            samples.append((round(f, 3), _status_kib("VmRSS") / 1024))
            state["next"] += 0.1
        if pending and t - t0 >= pending[0]:
            traces.append(_snapshot(t - t0))
            pending.pop(0)

    wall = time.perf_counter()
    result = run_estimator(stream, est, out_dir, progress=tick,
                           frames=(config.frames.world_frame, config.frames.base_link_frame),
                           stream_report=lambda: stream.report.to_dict(), keep_states=False)
    wall = time.perf_counter() - wall
    samples.append((1.0, _status_kib("VmRSS") / 1024))
    if trace_at:
        traces.append(_snapshot(result.timing.log_duration_s))
        tracemalloc.stop()
    summary = result.summary
    return {
        "estimator": estimator,
        "log": str(log),
        "log_seconds": result.timing.log_duration_s,
        "peak_rss_mib": _status_kib("VmHWM") / 1024,
        "ru_maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "rss_at_start_mib": rss_start / 1024,
        "rss_samples_mib": samples,
        "wall_seconds": wall,  # reading the log + estimator + writing the outputs
        "estimator_seconds": result.timing.wall_time_s,
        "rtf_end_to_end": result.timing.log_duration_s / wall,
        "rtf_estimator": result.timing.real_time_factor,  # None if no time was spent
        "online_states": summary["online_states"],
        "smoothed_states": summary["smoothed_states"],
        "streaming": True,
        "graphloc": str(Path(inspect.getfile(run_estimator)).parent),
        "tracemalloc": traces,
    }


def _snapshot(at: float, top: int = 12) -> dict:
    """The biggest allocation sites now (by file:line), for finding what grows."""
    import tracemalloc

    snap = tracemalloc.take_snapshot().filter_traces(
        [tracemalloc.Filter(False, tracemalloc.__file__)])
    stats = snap.statistics("lineno")
    return {
        "log_second": round(at, 1),
        "traced_mib": sum(s.size for s in stats) / 2**20,
        "top": [{"where": f"{s.traceback[0].filename.split('site-packages/')[-1]}:"
                          f"{s.traceback[0].lineno}",
                 "mib": round(s.size / 2**20, 3), "blocks": s.count} for s in stats[:top]],
    }


def run_child(log: Path, estimator: str, out_root: Path, trace_at: list[float]) -> dict:
    out_dir = out_root / f"{log.stem}-{estimator}"
    cmd = [sys.executable, __file__, "--child", str(log), str(log.with_suffix(".yaml")),
           estimator, str(out_dir)]
    if trace_at:
        cmd += ["--tracemalloc", ",".join(str(a) for a in trace_at)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{estimator} on {log.name} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", nargs=4, metavar=("LOG", "CONFIG", "ESTIMATOR", "OUT"))
    ap.add_argument("-e", "--estimators", default="ekf,fixed_lag,isam2")
    ap.add_argument("--logs", type=Path, default=Path("/tmp/graphloc-scale"))
    ap.add_argument("--durations", default="10min,1h", help="of " + ",".join(DURATIONS))
    ap.add_argument("--tracemalloc", default="",
                    help="log seconds at which to take tracemalloc snapshots (slow)")
    ap.add_argument("--json", type=Path, default=RESULTS / "scale.json")
    ap.add_argument("--update", action="store_true",
                    help="keep the other estimators' runs already in --json")
    args = ap.parse_args()
    trace_at = [float(a) for a in args.tracemalloc.split(",") if a]
    if args.child:
        log, config, est, out = args.child
        print(json.dumps(child(Path(log), Path(config), est, Path(out), trace_at)))
        return

    labels = [d for d in args.durations.split(",") if d]
    logs = make_logs(args.logs, {k: DURATIONS[k] for k in labels})
    runs: dict[str, dict[str, dict]] = {}
    if args.update and args.json.exists():
        runs.update(json.loads(args.json.read_text())["runs"])
    result = {
        "scenario": "one_hour",
        "durations_s": {k: DURATIONS[k] for k in labels},
        "runs": runs,
        "target_fixed_lag_ratio": TARGET_RATIO,
        "load_average_at_start": os.getloadavg(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
    }
    for est in [e for e in args.estimators.split(",") if e]:
        runs[est] = {}
        for label in labels:
            r = run_child(logs[label], est, args.logs / "out", trace_at)
            r["load_average_after"] = os.getloadavg()
            runs[est][label] = r
            _write(args.json, result)  # after every run: a long one may be cut short
            curve = " ".join(f"{m:.0f}" for _, m in r["rss_samples_mib"])
            print(f"{est:10s} {label:6s} peak RSS {r['peak_rss_mib']:7.1f} MiB  "
                  f"RTF {r['rtf_end_to_end']:6.1f}x end-to-end ({r['rtf_estimator']:6.1f}x "
                  f"estimator)  {r['wall_seconds']:7.1f} s  RSS by tenths: {curve}", flush=True)
        if len(labels) == 2:
            a, b = (runs[est][k]["peak_rss_mib"] for k in labels)
            runs[est]["peak_rss_ratio"] = b / a
            print(f"{est:10s} peak RSS {labels[1]} / {labels[0]} = {b / a:.2f}"
                  + (f" (target <= {TARGET_RATIO})" if est == "fixed_lag" else ""), flush=True)
    result["load_average_at_end"] = os.getloadavg()
    _write(args.json, result)
    print(f"wrote {args.json}")


def _write(path: Path, result: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
