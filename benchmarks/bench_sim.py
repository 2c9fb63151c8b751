"""The one-hour scenario must simulate in under a minute: prints the time and the ratios,
writes benchmarks/results/sim.json.

    .venv/bin/python benchmarks/bench_sim.py [--scenario one_hour] [--fmt mcap] [--seed 0]

Phases are timed through simulate()'s progress callback: vehicle (0-0.2), sensors
(0.2-0.3), messages (0.3-0.95), truth file and configuration (0.95-1).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from graphloc.sim import simulate

TARGET_SECONDS = 60.0
RESULTS = Path(__file__).resolve().parent / "results" / "sim.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="one_hour")
    parser.add_argument("--fmt", default="mcap", choices=["mcap", "ros1", "sqlite3"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=None)
    args = parser.parse_args()

    marks: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        res = simulate(args.scenario, Path(tmp) / "run", seed=args.seed,
                       duration=args.duration, fmt=args.fmt,
                       progress=lambda f: marks.append((f, time.perf_counter())))
        seconds = time.perf_counter() - start
        size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())

    def at(fraction: float) -> float:
        return next(t for f, t in marks if f >= fraction - 1e-9) - start

    phases = {"vehicle": at(0.2), "sensors": at(0.3) - at(0.2),
              "messages": at(0.95) - at(0.3), "truth_and_config": seconds - at(0.95)}
    messages = sum(res.counts.values())
    result = {
        "scenario": args.scenario,
        "format": args.fmt,
        "simulated_seconds": res.duration,
        "wall_seconds": round(seconds, 3),
        "target_seconds": TARGET_SECONDS,
        "ratio_to_target": round(seconds / TARGET_SECONDS, 3),  # < 1 passes
        "real_time_factor": round(res.duration / seconds, 1),
        "messages": messages,
        "microseconds_per_message": round(phases["messages"] / messages * 1e6, 2),
        "phases_seconds": {k: round(v, 3) for k, v in phases.items()},
        "log_megabytes": round(size / 1e6, 1),
        "counts": res.counts,
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "node": platform.node()},
    }
    print(f"{args.scenario}: {res.duration:.0f} s simulated in {seconds:.1f} s "
          f"({result['ratio_to_target']:.2f} of the {TARGET_SECONDS:.0f} s target, "
          f"{result['real_time_factor']:.0f}x real time); {messages} messages, "
          f"{result['microseconds_per_message']} us each to build, serialize and write")
    print("phases:", ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
