"""Many logs x estimators x parameter sets, as Dask tasks: a fleet's day, or a noise sweep.

``run_batch`` turns every (log, parameter set, estimator) into one task, a plain function
of picklable arguments (paths, strings, a dict of overrides): the worker loads the log's
configuration itself, applies the overrides, reads its own log and writes its own outputs,
exactly the files ``graphloc run`` writes, into

    <out_dir>/<log stem>/<params id>/<estimator>.online.tum, .csv, .mcap, .summary.json, ...

The results gather into one table (``results.csv``; also ``results.parquet`` when pyarrow
is importable) and ``report.md`` (the table and the failures). A log that fails is reported
with its error and does not stop the others.

Where the work runs:

- ``scheduler=None``: a local cluster started here, one single-threaded worker process per
  core (GTSAM and numpy hold the GIL long enough that threads would not help), listening on
  127.0.0.1 only, dashboard included; closed when the batch is done;
- ``scheduler="tcp://HOST:PORT"``: an existing Dask cluster (the workers need graphloc and
  the logs at the same paths);
- ``workers=0``: no Dask at all, one task after the other in this process (debugging).

Parameter sets are a grid of overrides, ``{"sensors.gnss.covariance": [[1, 1, 4], [4, 4,
16]], "ekf.frequency": [30, 50]}``: every combination is one parameter set. A key is a
dotted path into the configuration (see ``apply_overrides``).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from graphloc.config import Config, load_config
from graphloc.errors import ConfigError, GraphlocError
from graphloc.estimator import ESTIMATORS

Overrides = Mapping[str, Any]
Grid = Mapping[str, Sequence[Any]]
ProgressCallback = Callable[["Task", "TaskResult"], None]

DEFAULT_PARAMS_ID = "default"


# --- overrides: "section.field" = value -----------------------------------------------------


def apply_overrides(config: Config, overrides: Overrides) -> Config:
    """``config`` with each dotted key set to its value, validated as a whole again.

    A key is a dotted path into the configuration as the YAML file spells it, after
    loading: ``ekf.frequency``, ``graph.lag``, ``stream.reorder_window``,
    ``vehicle.wheelbase``, ``datum.latitude``. Sensors are addressed by name:
    ``sensors.gnss.covariance`` (a list of variances), ``sensors.imu.imu_noise.
    accel_noise_density``. Other lists take an index: ``static_transforms.0.translation``.
    A key that names nothing, or a value the configuration rejects, is a ConfigError that
    names the key.
    """
    if not overrides:
        return config
    data = config.model_dump()
    for key, value in overrides.items():
        parent, last = _locate(data, key, config.source)
        parent[last] = value
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        key = _key_for(loc, data, overrides)
        raise ConfigError(f"{err['msg']} (override {key}={overrides.get(key)!r})",
                          config.source, key) from None


def _locate(data: dict[str, Any], key: str, source: Path | None) -> tuple[Any, Any]:
    """The container holding ``key``'s last part, and that part (a dict key or list index)."""
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        here = ".".join(parts[:depth + 1])
        if isinstance(node, dict):
            if part not in node:
                known = ", ".join(sorted(node))
                raise ConfigError(f"unknown configuration key '{here}' (known here: {known})",
                                  source, key)
            index: Any = part
        elif isinstance(node, list | tuple):
            index = _list_index(node, part, here, source, key)
        else:
            raise ConfigError(f"'{'.'.join(parts[:depth])}' is a value, it has no '{part}'",
                              source, key)
        if depth == len(parts) - 1:
            if isinstance(node, tuple):
                raise ConfigError("cannot set an item of a fixed tuple; set the whole value",
                                  source, key)
            return node, index
        child = node[index]
        if isinstance(child, tuple):  # model_dump gives tuples: make them settable
            child = list(child)
            node[index] = child
        node = child
    raise ConfigError("empty key", source, key)  # pragma: no cover - split never gives []


def _list_index(node: Sequence[Any], part: str, here: str, source: Path | None,
                key: str) -> int:
    # Sensors (and anything else with a name) are addressed by name, lists by index.
    named = [i for i, item in enumerate(node) if isinstance(item, dict)
             and item.get("name") == part]
    if named:
        return named[0]
    if part.lstrip("-").isdigit() and -len(node) <= int(part) < len(node):
        return int(part)
    names = [item["name"] for item in node if isinstance(item, dict) and "name" in item]
    what = f"names: {', '.join(names)}" if names else f"{len(node)} items"
    raise ConfigError(f"no '{part}' in '{here.rsplit('.', 1)[0]}' ({what})", source, key)


def _key_for(loc: str, data: dict[str, Any], overrides: Overrides) -> str:
    """The override a validation error at ``loc`` (pydantic's path: indices for sensors)
    comes from: the one whose resolved path is a prefix of it (or the reverse)."""
    for key in overrides:
        resolved = _resolved(data, key)
        if loc == resolved or loc.startswith(resolved + ".") or resolved.startswith(loc + "."):
            return key
    return next(iter(overrides))


def _resolved(data: dict[str, Any], key: str) -> str:
    out, node = [], data
    for part in key.split("."):
        if isinstance(node, list):
            named = [i for i, it in enumerate(node) if isinstance(it, dict)
                     and it.get("name") == part]
            index: Any = named[0] if named else int(part)
            out.append(str(index))
        else:
            index = part
            out.append(part)
        try:
            node = node[index]
        except (KeyError, IndexError, TypeError):
            break
    return ".".join(out)


def parse_grid_option(text: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,...`` (a ``--grid`` option) into the key and its values.

    Each value is read as YAML (``30``, ``0.5``, ``true``, ``[1, 1, 4]``); commas inside
    brackets belong to the value: ``sensors.gnss.covariance=[1,1,4],[4,4,16]``.
    """
    key, sep, rest = text.partition("=")
    key = key.strip()
    if not sep or not key or not rest.strip():
        raise ConfigError(f"'{text}' is not KEY=V1,V2,... (e.g. ekf.frequency=30,50)",
                          key="--grid")
    values, depth, start = [], 0, 0
    for i, ch in enumerate(rest + ","):
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            item = rest[start:i].strip()
            if not item:
                raise ConfigError(f"'{text}': an empty value", key="--grid")
            try:
                values.append(yaml.safe_load(item))
            except yaml.YAMLError:
                raise ConfigError(f"'{item}' is not a value", key=f"--grid {key}") from None
            start = i + 1
    if depth != 0:
        raise ConfigError(f"'{text}': unbalanced brackets", key="--grid")
    return key, values


def expand_grid(grid: Grid | None) -> list[dict[str, Any]]:
    """Every combination of the grid's values, in order (the last key varies fastest);
    ``[{}]`` (the configuration as it is) for no grid."""
    if not grid:
        return [{}]
    keys = list(grid)
    for k in keys:
        if isinstance(grid[k], str | bytes) or not isinstance(grid[k], Iterable):
            raise ConfigError("a grid key needs a list of values", key=k)
    combos = itertools.product(*(list(grid[k]) for k in keys))
    return [dict(zip(keys, c, strict=True)) for c in combos]


# --- tasks ----------------------------------------------------------------------------------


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
    horizontal: bool = False  # x-y metrics too (always so in two_d_mode)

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
    from graphloc.estimator import make_estimator
    from graphloc.evaluation.compare import StreamedReference
    from graphloc.pipeline import run_estimator
    from graphloc.sources import open_stream

    config = apply_overrides(load_config(task.config), task.params)
    out = Path(task.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "params.json").write_text(json.dumps(
        {"log": task.log, "config": task.config, "params": task.params}, indent=2,
        default=str) + "\n")
    stream = open_stream(task.log, config, drops=task.drops)
    reference = StreamedReference(task.reference, task.log)  # a file or topic: read now
    # A worker's memory should not grow with its log: the states are written, not kept
    # (read back from the CSVs to be measured).
    est = make_estimator(task.estimator, config, stream.frames, keep_history=False)
    run = run_estimator(reference.watch(stream), est, out,
                        frames=(config.frames.world_frame, config.frames.base_link_frame),
                        stream_report=lambda: stream.report.to_dict(), keep_states=False)
    compared = reference.measure(run, stream, config.frames.base_link_frame, align=task.align,
                                 horizontal=task.horizontal or config.two_d_mode)
    rows = []
    for ev in compared.evaluated:
        row = _base_row(task)
        row.update(_run_columns(run, ev.kind))
        row.update(_metric_columns(ev.metrics))
        if ev.error:
            row["note"] = ev.error
        rows.append(row)
        if ev.metrics is not None:
            path = out / f"{task.estimator}.{ev.kind}.metrics.json"
            path.write_text(json.dumps(ev.metrics.to_dict(), indent=2, default=_plain) + "\n")
    return rows


def _plain(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if hasattr(o, "item"):
        return o.item()
    return str(o)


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
    timing = run.summary["timing"]
    est = run.summary.get("estimator_summary") or {}
    return {
        "trajectory": kind,
        "status": "ok",
        "error": None,
        "log_duration_s": run.log_duration,
        "states": len(run.online) if kind == "online" else len(run.smoothed),
        "wall_time_s": run.wall_time,
        "real_time_factor": run.real_time_factor,
        "update_latency_ms_p99": timing["update_latency_ms_p99"],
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


# --- the batch ------------------------------------------------------------------------------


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
    out, seen = [], {}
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
            ref = ref.format(stem=stem, dir=str(Path(log).parent), log=log)
        for pid, p in zip(ids, params, strict=True):
            for est in estimators:
                tasks.append(Task(log, str(cfg_path), est, pid, dict(p),
                                  str(Path(out_dir) / stem / pid), ref, tuple(drops), align,
                                  horizontal))
    return tasks


# Dask settings for the workers of a local cluster, which run one CPU-bound task at a time.
# Each Nanny reads them when it is made and hands them to its worker process (a restarted
# one too). Dask's own pre-spawn settings (OMP/MKL/OPENBLAS_NUM_THREADS=1) are kept.
LOCAL_WORKER_CONFIG: dict[str, Any] = {
    # The statistical profiler samples every thread's stack each 10 ms, holding the GIL the
    # task needs; the dashboard keeps its other pages.
    "distributed.worker.profile.enabled": False,
    # Dask sets MALLOC_TRIM_THRESHOLD_ to give memory back to the OS sooner. Setting it at
    # all freezes glibc's mmap threshold, so every array over 128 KiB (a log's columns, the
    # metrics' trajectories) is mapped and faulted in afresh: a third more page faults and
    # slower tasks. A task streams its log, so its memory stays bounded without it.
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,  # None: not set
}


def local_cluster(workers: int | None = None):
    """A LocalCluster sized to this machine, on 127.0.0.1 only (scheduler and dashboard):
    one single-threaded worker process per core, set up by ``LOCAL_WORKER_CONFIG``."""
    import dask
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    with dask.config.set(LOCAL_WORKER_CONFIG):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address="127.0.0.1:0")


def run_batch(
    logs: Sequence[str | Path],
    config: str | Path | Mapping[str, str | Path] | None,
    estimators: Sequence[str],
    grid: Grid | None = None,
    out_dir: str | Path = "batch",
    scheduler: Any = None,
    workers: int | None = None,
    reference: str | Mapping[str, str] | None = None,
    drops: Sequence[str] = (),
    progress: ProgressCallback | None = None,
    align: bool = False,
    horizontal: bool = False,
) -> BatchResult:
    """Run every log x parameter set x estimator and gather the results (module doc).

    ``config``: one configuration file for every log, a mapping log (path, name or stem) ->
    file, or None for ``<log stem>.yaml`` beside each log (as the simulator writes it).
    ``grid``: key -> values (see ``apply_overrides``). ``scheduler``: None for a local
    cluster of ``workers`` processes (default: one per core), a ``tcp://HOST:PORT`` address,
    or a ``distributed.Client``; ``workers=0`` runs in this process without Dask.
    ``reference``: as ``graphloc compare --reference`` (a file, a topic such as
    ``/ground_truth``, ``withheld[:SENSOR]``, ``gnss[:SENSOR]``), the same for every log, or
    a mapping per log; ``{stem}`` and ``{dir}`` in it are replaced per log (e.g.
    ``{dir}/{stem}.truth.tum``). ``progress(task, result)`` is called as each task finishes.
    ``horizontal``: ATE and RPE in x-y as well (always so for a configuration in
    two_d_mode); NEES is in the table in 3-D and x-y either way.
    """
    wall = time.perf_counter()
    out = Path(out_dir)
    tasks = make_tasks(logs, config, estimators, grid, out, reference, drops, align, horizontal)
    out.mkdir(parents=True, exist_ok=True)
    done: dict[int, TaskResult] = {}

    def finished(i: int, result: TaskResult) -> None:
        done[i] = result
        if progress is not None:
            progress(tasks[i], result)

    address, dashboard = "local", None
    if workers == 0 and scheduler is None:
        for i, task in enumerate(tasks):
            finished(i, run_task(task))
    else:
        with _Client(scheduler, workers) as client:
            address = client.scheduler.address
            dashboard = client.dashboard_link
            _run_on(client, tasks, finished)
    result = BatchResult([done[i] for i in range(len(tasks))], out, scheduler=address,
                         dashboard=dashboard)
    result.seconds = time.perf_counter() - wall
    result.files = write_results(result)
    return result


class _Client:
    """A Client on the given scheduler (left running) or on a local cluster (closed after)."""

    def __init__(self, scheduler: Any, workers: int | None):
        self.scheduler, self.workers = scheduler, workers
        self.cluster = None
        self.own = True

    def __enter__(self):
        from distributed import Client

        if self.scheduler is None:
            self.cluster = local_cluster(self.workers)
            self.client = Client(self.cluster)
        elif isinstance(self.scheduler, str):
            if not self.scheduler.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
                raise ConfigError(f"'{self.scheduler}' is not a scheduler address "
                                  "(tcp://HOST:PORT)", key="--scheduler")
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except OSError as exc:
                raise ConfigError(f"cannot reach the Dask scheduler at {self.scheduler}: "
                                  f"{exc}", key="--scheduler") from None
        else:  # a Client the caller owns
            self.client, self.own = self.scheduler, False
        return self.client

    def __exit__(self, *exc: object) -> None:
        if self.own:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def _run_on(client: Any, tasks: list[Task], finished: Callable[[int, TaskResult], None]) -> None:
    from distributed import as_completed

    # Longest first, so that no worker starts a long log while the others sit idle at the
    # end; a log's size stands for its length. pure=False: two equal tasks (the same log
    # twice) are still two runs.
    order = sorted(range(len(tasks)), key=lambda i: -_log_bytes(tasks[i].log))
    futures, index = [], {}
    for rank, i in enumerate(order):
        t = tasks[i]
        future = client.submit(run_task, t, pure=False, priority=len(order) - rank,
                               key=f"graphloc-{i}-{t.estimator}-{os.urandom(4).hex()}")
        futures.append(future)
        index[future.key] = i
    try:
        for future in as_completed(futures):
            i = index[future.key]
            try:
                result = future.result()
            except Exception as exc:  # the worker died (killed, out of memory), not the run
                task = tasks[i]
                error = f"{task.log}: {type(exc).__name__}: {exc}"
                result = TaskResult(task, [_error_row(task, error)], error)
            finished(i, result)
    except BaseException:
        client.cancel(futures)
        raise


def _log_bytes(log: str) -> int:
    """A log's size on disk (a ROS 2 bag folder: its files); 0 where it cannot be read."""
    p = Path(log)
    try:
        if p.is_dir():
            return sum(f.stat().st_size for f in p.iterdir() if f.is_file())
        return p.stat().st_size
    except OSError:
        return 0


# --- gathering ------------------------------------------------------------------------------

FIRST_COLUMNS = ("log", "params_id", "estimator", "trajectory", "status", "ate_rmse_m",
                 "ate_max_m", "dropout_ate_rmse_m", "final_drift_m", "nees_mean", "nees_in_95",
                 "ate_xy_rmse_m", "nees_xy_mean", "nees_xy_in_95", "real_time_factor",
                 "wall_time_s", "log_duration_s", "states")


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
    (batch.out_dir / "tasks.json").write_text(json.dumps(
        [{**asdict(r.task), "error": r.error, "seconds": r.seconds, "worker": r.worker}
         for r in batch.results], indent=2, default=str) + "\n")
    return files


def _cell(v: Any) -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.3f}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v).replace("|", "\\|").replace("\n", " ")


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
    shown = [c for c in (columns or FIRST_COLUMNS) if c not in ("error", "status", "out_dir")
             and any(r.get(c) not in (None, "") for r in rows if r.get("status") == "ok")]
    if ok:
        lines += ["## Results", "", "| " + " | ".join(shown) + " |",
                  "|" + "---|" * len(shown)]
        for r in rows:
            if r.get("status") == "ok":
                cells = [_cell(Path(r[c]).name if c == "log" else r.get(c)) for c in shown]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if batch.failures:
        lines += ["## Failures", "", "| log | params | estimator | error |", "|---|---|---|---|"]
        for r in batch.failures:
            t = r.task
            lines.append(f"| {_cell(t.log)} | {t.params_id} | {t.estimator} | {_cell(r.error)} |")
        lines.append("")
    return "\n".join(lines)
