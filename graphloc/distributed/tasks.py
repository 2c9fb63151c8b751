"""One batch task, a plain function of picklable arguments, and the tasks of a batch.

A ``Task`` is a log, its configuration with overrides and one estimator; ``run_task`` runs it
where it is called (a Dask worker, or here) as ``graphloc run --reference`` would, through
``Experiment.run``, into ``<out>/<log stem>/<params id>``, and gives back its table rows
(one per trajectory measured) or its error. ``make_tasks`` checks everything it can before
any work is sent out.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graphloc.config import load_config
from graphloc.distributed.grid import Grid, apply_overrides, expand_grid
from graphloc.errors import ConfigError, GraphlocError
from graphloc.estimator import ESTIMATORS
from graphloc.jsonfile import write_json

DEFAULT_PARAMS_ID = "default"
ProgressCallback = Callable[["Task", "TaskResult"], None]


@dataclass(frozen=True)
class Task:
    """One run: a log, its configuration with overrides, one estimator. Picklable."""

    log: str
    config: str
    estimator: str
    params_id: str
    params: dict[str, Any]
    out_dir: str  # <out>/<log stem>/<params id>
    reference: str | None = None
    drops: tuple[str, ...] = ()
    align: bool = False
    horizontal: bool = False  # x-y metrics too (always so in two_d_mode, or against fixes)

    @property
    def label(self) -> str:
        return f"{Path(self.log).name} {self.params_id} {self.estimator}"


@dataclass
class TaskResult:
    task: Task
    rows: list[dict[str, Any]]  # one per trajectory measured (online, smoothed)
    error: str | None = None  # the GraphlocError's message, or "Type: message"
    seconds: float = 0.0  # wall time of the whole task on its worker
    worker: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None


def run_task(task: Task) -> TaskResult:
    """Run one task where it is called (a Dask worker, or here); never raises: a failure
    comes back as the result's ``error``."""
    start = time.perf_counter()
    worker = _worker_name()
    try:
        rows = _run(task)
        return TaskResult(task, rows, None, time.perf_counter() - start, worker)
    except GraphlocError as exc:
        error = str(exc)
    except Exception as exc:  # a bug or a solver failure: keep the rest of the batch going
        error = f"{type(exc).__name__}: {exc}"
        tb = traceback.format_exc()
        Path(task.out_dir).mkdir(parents=True, exist_ok=True)
        (Path(task.out_dir) / f"{task.estimator}.error.txt").write_text(tb)
    if Path(task.log).name not in error:
        error = f"{task.log}: {error}"
    return TaskResult(task, [_error_row(task, error)], error, time.perf_counter() - start,
                      worker)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"

def _run(task: Task) -> list[dict[str, Any]]:
    from graphloc.experiment import Experiment
    from graphloc.sources.checks import input_notes

    config = apply_overrides(load_config(task.config), task.params)
    out = Path(task.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "params.json",
               {"log": task.log, "config": task.config, "params": task.params})
    # A worker's memory should not grow with its log: the states are written, not kept
    # (read back from the CSVs to be measured).
    outcome = Experiment(task.log, config, task.drops, task.reference, task.align,
                         task.horizontal).run(task.estimator, out)
    run, compared = outcome.run, outcome.measure()
    # The log's damage and what the stream dropped or repaired of it (a fleet's bad drivers
    # and broken recordings show here).
    notes = input_notes(outcome.stream.report.to_dict())
    rows = []
    for ev in compared.evaluated:
        row = _base_row(task)
        row.update(_run_columns(run, ev.kind))
        row.update(_metric_columns(ev.metrics))
        if ev.error:
            row["note"] = ev.error
        if notes:
            row["input"] = "; ".join(notes)
        rows.append(row)
        if ev.metrics is not None:
            path = out / f"{task.estimator}.{ev.kind}.metrics.json"
            write_json(path, ev.metrics.to_dict())
    return rows


def _base_row(task: Task) -> dict[str, Any]:
    row: dict[str, Any] = {
        "log": task.log,
        "params_id": task.params_id,
        "estimator": task.estimator,
    }
    for k, v in task.params.items():
        row[f"param:{k}"] = json.dumps(v) if isinstance(v, list | dict | tuple) else v
    return row


def _error_row(task: Task, error: str) -> dict[str, Any]:
    return {**_base_row(task), "trajectory": None, "status": "error", "error": error}


def _run_columns(run: Any, kind: str) -> dict[str, Any]:
    """The run's columns: its timing as ``Timing.to_row()`` names it (real_time_factor,
    None without time spent; wall_time_s, log_duration_s, finish_s, latency_p99_ms, ...)."""
    est = run.summary.get("estimator_summary") or {}
    return {
        "trajectory": kind,
        "status": "ok",
        "error": None,
        "states": len(run.online) if kind == "online" else len(run.smoothed),
        **run.timing.to_row(),
        "recoveries": est.get("recoveries"),
        "out_dir": str(Path(run.files.get("summary", "")).parent) if run.files else None,
    }


def _metric_columns(m: Any) -> dict[str, Any]:
    if m is None:
        return {}
    inside = ((m.dropouts or {}).get("inside") or {}).get("rmse")
    cols = {
        "ate_rmse_m": m.ate.get("rmse"),
        "ate_mean_m": m.ate.get("mean"),
        "ate_max_m": m.ate.get("max"),
        "dropout_ate_rmse_m": inside,
        "final_drift_m": m.final_drift,
        "final_drift_pct": m.final_drift_pct,
        "matched": m.matched,
    }
    # NEES mean (ideal 3, or 2 in x-y) and the fraction of stamps inside the 95% bound.
    for key, n in (("nees", m.nees), ("nees_xy", m.nees_xy)):
        ok = bool(n and n.get("count"))
        cols[f"{key}_mean"] = n["mean"] if ok else None
        cols[f"{key}_in_95"] = n["in_95"] if ok else None
    if m.horizontal:
        cols["ate_xy_rmse_m"] = m.ate_xy["rmse"]
    for name, stats in (m.rpe or {}).items():
        cols[f"rpe_{name}_rmse"] = None if stats is None else stats.get("rmse")
    for name, stats in (m.rpe_xy or {}).items():
        cols[f"rpe_xy_{name}_rmse"] = None if stats is None else stats.get("rmse")
    return cols


def _config_for(log: str, config: str | Path | Mapping[str, str | Path] | None) -> Path:
    if isinstance(config, Mapping):
        for key in (log, Path(log).name, Path(log).stem):
            if key in config:
                return Path(config[key])
        raise ConfigError(f"no configuration given for log '{log}'", key="config")
    if config is not None:
        return Path(config)
    # A simulated log has its configuration beside it: <stem>.yaml.
    p = Path(log)
    beside = p.with_suffix(".yaml") if p.suffix else p.with_name(p.name + ".yaml")
    if not beside.is_file():
        raise ConfigError(f"no configuration given and none beside the log ({beside})",
                          key="--config")
    return beside


def _stems(logs: Sequence[str]) -> list[str]:
    """One output folder name per log: its stem, numbered where stems repeat."""
    out: list[str] = []
    seen: dict[str, int] = {}
    for log in logs:
        p = Path(log.rstrip("/"))
        stem = p.stem if p.suffix in (".bag", ".mcap", ".db3") else p.name
        seen[stem] = seen.get(stem, 0) + 1
        out.append(stem if seen[stem] == 1 else f"{stem}-{seen[stem]}")
    return out


def make_tasks(
    logs: Sequence[str | Path],
    config: str | Path | Mapping[str, str | Path] | None,
    estimators: Sequence[str],
    grid: Grid | None,
    out_dir: str | Path,
    reference: str | Mapping[str, str] | None = None,
    drops: Sequence[str] = (),
    align: bool = False,
    horizontal: bool = False,
) -> list[Task]:
    """Every (log, parameter set, estimator), checked here first: unknown estimators, a
    missing configuration and bad grid keys fail before any work is sent out."""
    unknown = [e for e in estimators if e not in ESTIMATORS]
    if unknown or not estimators:
        raise ConfigError(f"unknown estimator(s) {unknown}; choose from {', '.join(ESTIMATORS)}",
                          key="--estimators")
    from graphloc.sources import parse_drop

    for d in drops:
        parse_drop(d)  # SENSOR:START-END, or a ConfigError now rather than in every task
    logs = [str(log) for log in logs]
    if not logs:
        raise ConfigError("no logs given", key="LOG")
    params = expand_grid(grid)
    width = max(3, len(str(len(params) - 1)))
    ids = ([DEFAULT_PARAMS_ID] if params == [{}]
           else [f"p{i:0{width}d}" for i in range(len(params))])
    checked: set[Path] = set()
    tasks = []
    for log, stem in zip(logs, _stems(logs), strict=True):
        cfg_path = _config_for(log, config).resolve()
        if cfg_path not in checked:  # the same check the worker will make, done once here
            cfg = load_config(cfg_path)
            for p in params:
                apply_overrides(cfg, p)
            checked.add(cfg_path)
        ref = reference.get(log, reference.get(Path(log).name)) if isinstance(
            reference, Mapping) else reference
        if ref is not None:
            try:
                ref = ref.format(stem=stem, dir=str(Path(log).parent), log=log)
            except (KeyError, IndexError, ValueError) as exc:
                raise ConfigError(f"'{ref}': {exc!r} is no placeholder of a log's "
                                  "reference (known: {stem}, {dir}, {log})",
                                  key="--reference") from None
        for pid, p in zip(ids, params, strict=True):
            for est in estimators:
                tasks.append(Task(log, str(cfg_path), est, pid, dict(p),
                                  str(Path(out_dir) / stem / pid), ref, tuple(drops), align,
                                  horizontal))
    return tasks
