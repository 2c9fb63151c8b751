"""A batch's results gathered: one table (results.csv, results.parquet), report.md and
tasks.json."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from graphloc.distributed.tasks import TaskResult
from graphloc.jsonfile import write_json


@dataclass
class BatchResult:
    results: list[TaskResult]  # in task order (log, params, estimator)
    out_dir: Path
    files: dict[str, str] = field(default_factory=dict)  # csv, parquet, report
    seconds: float = 0.0  # wall time, cluster start-up included
    scheduler: str = ""  # the scheduler's address, "local" for workers=0
    dashboard: str | None = None

    @property
    def rows(self) -> list[dict[str, Any]]:
        return [row for r in self.results for row in r.rows]

    @property
    def failures(self) -> list[TaskResult]:
        return [r for r in self.results if not r.ok]


FIRST_COLUMNS = ("log", "params_id", "estimator", "trajectory", "status", "ate_rmse_m",
                 "ate_max_m", "dropout_ate_rmse_m", "final_drift_m", "nees_mean", "nees_in_95",
                 "ate_xy_rmse_m", "nees_xy_mean", "nees_xy_in_95", "real_time_factor",
                 "latency_p99_ms", "wall_time_s", "log_duration_s", "states")


def write_results(batch: BatchResult) -> dict[str, str]:
    """results.csv (always), results.parquet (with pyarrow), report.md; their paths."""
    rows = batch.rows
    columns = [c for c in FIRST_COLUMNS if any(c in r for r in rows)]
    for r in rows:
        columns += [c for c in r if c not in columns]
    files = {"csv": str(batch.out_dir / "results.csv")}
    with open(files["csv"], "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=columns, restval="")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        pass
    else:
        records = [{c: r.get(c) for c in columns} for r in rows]
        try:
            table = pa.Table.from_pylist(records)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # a column of mixed types: as text
            table = pa.Table.from_pylist([{c: None if v is None else str(v)
                                           for c, v in rec.items()} for rec in records])
        files["parquet"] = str(batch.out_dir / "results.parquet")
        pq.write_table(table, files["parquet"])
    files["report"] = str(batch.out_dir / "report.md")
    Path(files["report"]).write_text(report_markdown(batch, columns), encoding="utf-8")
    write_json(batch.out_dir / "tasks.json",
               [{**asdict(r.task), "error": r.error, "seconds": r.seconds, "worker": r.worker}
                for r in batch.results])
    return files


def _cell(v: Any) -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def input_lines(batch: BatchResult) -> list[str]:
    """Each log's input notes (its rows' ``input``), once per log and parameter set."""
    seen: dict[tuple[str, str], str] = {}
    for r in batch.rows:
        if r.get("input"):
            seen.setdefault((Path(r["log"]).name, r["params_id"]), r["input"])
    return [f"{log} ({params}): {text}" for (log, params), text in seen.items()]


def report_markdown(batch: BatchResult, columns: Sequence[str] | None = None) -> str:
    rows = batch.rows
    ok = [r for r in batch.results if r.ok]
    logs = sorted({r.task.log for r in batch.results})
    lines = [
        "# graphloc batch",
        "",
        f"{len(batch.results)} runs ({len(logs)} logs), {len(ok)} done, "
        f"{len(batch.failures)} failed, in {batch.seconds:.1f} s on {batch.scheduler}.",
        "",
    ]
    shown = [c for c in (columns or FIRST_COLUMNS)
             if c not in ("error", "status", "out_dir", "input")
             and any(r.get(c) not in (None, "") for r in rows if r.get("status") == "ok")]
    if ok:
        lines += ["## Results", "", "| " + " | ".join(shown) + " |",
                  "|" + "---|" * len(shown)]
        for r in rows:
            if r.get("status") == "ok":
                cells = [_cell(Path(r[c]).name if c == "log" else r.get(c)) for c in shown]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    inputs = input_lines(batch)
    if inputs:
        lines += ["## Input dropped or repaired", "", *(f"- {line}" for line in inputs), ""]
    if batch.failures:
        lines += ["## Failures", "", "| log | params | estimator | error |", "|---|---|---|---|"]
        for f in batch.failures:
            t = f.task
            lines.append(f"| {_cell(t.log)} | {t.params_id} | {t.estimator} | {_cell(f.error)} |")
        lines.append("")
    return "\n".join(lines)
