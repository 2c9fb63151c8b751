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

The parts: ``grid`` (overrides and parameter sets), ``tasks`` (one task, run through
``graphloc.experiment``, and its table rows), ``cluster`` (Dask), ``results`` (the table and
report.md); their names are importable from here.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from graphloc.distributed.cluster import LOCAL_WORKER_CONFIG, _Client, _run_on, local_cluster
from graphloc.distributed.grid import (
    Grid,
    Overrides,
    apply_overrides,
    expand_grid,
    parse_grid_option,
)
from graphloc.distributed.results import (
    FIRST_COLUMNS,
    BatchResult,
    report_markdown,
    write_results,
)
from graphloc.distributed.tasks import (
    DEFAULT_PARAMS_ID,
    ProgressCallback,
    Task,
    TaskResult,
    make_tasks,
    run_task,
)

__all__ = [
    "DEFAULT_PARAMS_ID",
    "FIRST_COLUMNS",
    "LOCAL_WORKER_CONFIG",
    "BatchResult",
    "Grid",
    "Overrides",
    "ProgressCallback",
    "Task",
    "TaskResult",
    "apply_overrides",
    "expand_grid",
    "local_cluster",
    "make_tasks",
    "parse_grid_option",
    "report_markdown",
    "run_batch",
    "run_task",
    "write_results",
]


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
    two_d_mode, or against GNSS fixes); NEES is in the table in 3-D and x-y either way.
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
