"""A batch of logs on the local Dask cluster against a plain serial loop over the same logs.

Eight simulated drives (the ``one_hour`` scenario cut to ``--seconds``, 100 Hz IMU, 50 Hz
chassis odometry, 5 Hz GNSS; a different seed each) through one estimator (default ekf),
measured against each log's /ground_truth. Both ways run ``graphloc.distributed.run_batch``
in a fresh Python process, timed from the call to its return: the serial loop is
``workers=0`` (no Dask, one task after the other), the cluster is the default local one
(one worker process per core), **its start-up included**, and so are the imports each
worker makes on its first task.

    .venv/bin/python benchmarks/bench_batch.py            # target: speed-up >= 1.7 on 2 cores

Other processes share the machine: the load average before and after is recorded, and so is
the CPU time everything else on the machine used during each timed run (``others_cpu_s``:
the machine's busy time from /proc/stat less this benchmark's own processes). A speed-up
measured while others used a good part of a core says little: two workers on two cores
then share them with a third process. Writes benchmarks/results/batch.json.
"""

from __future__ import annotations

import argparse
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
TARGET = 1.7

CHILD = """
import json, sys, time
from graphloc.distributed import run_batch
logs, out, est, workers = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
t = time.perf_counter()
r = run_batch(logs, None, [est], out_dir=out, workers=workers, reference="/ground_truth")
wall = time.perf_counter() - t
print(json.dumps({"seconds": wall, "failures": [f.error for f in r.failures],
                  "task_seconds": [x.seconds for x in r.results],
                  "workers": sorted({x.worker for x in r.results}),
                  "ate_rmse_m": [row.get("ate_rmse_m") for row in r.rows]}))
"""


def make_logs(folder: Path, n: int, seconds: float) -> list[Path]:
    from graphloc.sim import simulate

    folder.mkdir(parents=True, exist_ok=True)
    logs = []
    for i in range(n):
        log = folder / f"drive{i}_{seconds:.0f}s.mcap"
        if not log.exists() or not log.with_suffix(".yaml").exists():
            simulate("one_hour", log, seed=100 + i, duration=seconds, overwrite=True)
        logs.append(log)
    return logs


def busy_cpu_seconds() -> float | None:
    """CPU seconds the whole machine has spent busy (all but idle and I/O wait), or None
    where there is no /proc/stat."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(x) for x in f.readline().split()[1:9]]
    except OSError:
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def children_cpu_seconds() -> float:
    # The child and, once it has waited for them, its workers and their nannies.
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def timed(logs: list[Path], out: Path, estimator: str, workers: int) -> dict:
    busy, own = busy_cpu_seconds(), children_cpu_seconds()
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps([str(p) for p in logs]),
                           str(out), estimator, str(workers)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-3000:])
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["process_seconds"] = time.perf_counter() - start  # interpreter start-up too
    result["cpu_seconds"] = children_cpu_seconds() - own
    after = busy_cpu_seconds()
    result["others_cpu_s"] = (None if busy is None or after is None
                              else after - busy - result["cpu_seconds"])
    if result["failures"]:
        raise RuntimeError(f"failures: {result['failures']}")
    return result


def others(run: dict) -> str:
    """How much of the machine other processes took during a run, as text."""
    if run["others_cpu_s"] is None:
        return ""
    share = run["others_cpu_s"] / run["process_seconds"]
    return f"; others used {run['others_cpu_s']:.1f} CPU s ({share:.2f} of a core)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-n", "--logs", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=300.0, help="of each log")
    ap.add_argument("-e", "--estimator", default="ekf")
    ap.add_argument("--folder", type=Path, default=Path("/tmp/graphloc-batch-bench"))
    ap.add_argument("--json", type=Path, default=RESULTS / "batch.json")
    args = ap.parse_args()

    logs = make_logs(args.folder, args.logs, args.seconds)
    cores = os.cpu_count() or 1
    load_before = os.getloadavg()
    serial = timed(logs, args.folder / "out-serial", args.estimator, workers=0)
    print(f"serial loop  {serial['seconds']:7.1f} s  ({args.logs} x {args.seconds:.0f} s logs, "
          f"{args.estimator}){others(serial)}", flush=True)
    cluster = timed(logs, args.folder / "out-cluster", args.estimator, workers=cores)
    load_after = os.getloadavg()
    speedup = serial["seconds"] / cluster["seconds"]
    print(f"local cluster {cluster['seconds']:6.1f} s  ({cores} workers, start-up included)"
          f"{others(cluster)}")
    print(f"speed-up {speedup:.2f}x (target >= {TARGET}); load average "
          f"{load_before[0]:.2f} before, {load_after[0]:.2f} after")
    same = serial["ate_rmse_m"] == cluster["ate_rmse_m"]
    print(f"same ATE on every log both ways: {same}")
    result = {
        "logs": len(logs),
        "log_seconds": args.seconds,
        "estimator": args.estimator,
        "serial": serial,
        "cluster": cluster,
        "cluster_start_up_included": True,
        "speedup": speedup,
        "target": TARGET,
        "same_results": same,
        "cores": cores,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "python": platform.python_version(),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
