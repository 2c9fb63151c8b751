"""Where a batch runs: a local Dask cluster made for CPU-bound tasks, or one given.

``local_cluster`` starts one single-threaded worker process per core on 127.0.0.1 only;
``_Client`` connects to it or to a ``tcp://HOST:PORT`` scheduler; ``_run_on`` submits the
tasks, longest log first, and hands each result over as it comes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from graphloc.distributed.tasks import Task, TaskResult, _error_row, run_task
from graphloc.errors import ConfigError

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
