"""What the command line shows: progress bars and the result tables (rich).

A progress bar draws only on a terminal: in a pipe, a file or CI's log it is off, so the
output there is the tables and the warnings, nothing of the bar.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from graphloc.diagnostics import tune_hints


def progress_bar(console: Console) -> Progress:
    """A progress bar on ``console`` (stderr), disabled unless it is a terminal."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f}%"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not console.is_terminal,
    )


def _num(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _rtf(value: float | None) -> str:
    """A real-time factor, '-' without one (no time spent: an empty log)."""
    return "-" if value is None else f"{value:.0f}x"


def _nees(n: dict | None) -> str:
    """'mean (% of stamps inside the 95% bound)', '-' without one."""
    if not n or not n.get("count"):
        return "-"
    mean, inside = n["mean"], f"({100 * n['in_95']:.0f}%)"
    return f"{mean:.2f} {inside}" if abs(mean) < 1e4 else f"{mean:.1e} {inside}"


def print_comparison(result: Any, output: Path, out: Console, notes: bool = True) -> None:
    """The comparison's table: accuracy, consistency and run time per trajectory; in x-y
    too where the comparison is horizontal (two_d_mode, a GNSS reference, or --horizontal).
    ``notes``: each run's (``print_estimator_notes``; ``print_run`` has printed them
    already)."""
    horizontal = getattr(result, "horizontal", False)
    table = Table(title="against the reference" if result.reference is not None else "runs")
    # Narrow enough for 110 columns: no dropout column without dropouts.
    dropouts = bool(getattr(result, "windows", True))
    cols = ["estimate", "ATE RMSE (m)", "max (m)"] + (["in dropouts (m)"] if dropouts else [])
    cols += ["final (m)", "NEES (in 95%)"]
    if horizontal:
        cols += ["ATE xy (m)", "NEES xy (in 95%)"]
    for col in cols + ["RTF", "p99 (ms)"]:
        table.add_column(col, justify="right" if col != "estimate" else "left",
                         no_wrap=col in ("estimate", "NEES (in 95%)", "NEES xy (in 95%)"))
    for ev in result.evaluated:
        m = ev.metrics
        run = result.runs[ev.estimator]
        timing = [_rtf(run.timing.real_time_factor), _num(run.timing.latency.p99_ms, 2)]
        if m is None:
            table.add_row(ev.label, ev.error or "-", *[""] * (len(cols) - 2), *timing)
            continue
        inside = ((m.dropouts or {}).get("inside") or {}).get("rmse")
        cells = [f"{m.ate['rmse']:.3f}", f"{m.ate['max']:.3f}"]
        cells += ([_num(inside)] if dropouts else []) + [f"{m.final_drift:.3f}", _nees(m.nees)]
        if horizontal:
            cells += [_num((m.ate_xy or {}).get("rmse")), _nees(m.nees_xy)]
        table.add_row(ev.label, *cells, *timing)
    out.print(table)
    for name, run in result.runs.items():
        if notes:
            print_estimator_notes(name, run.summary, out)
    out.print(f"report: {output / 'report.md'}")


def print_estimator_notes(name: str, summary: dict, out: Console) -> None:
    """What the estimator found out about its sensors: the heading offsets it estimated,
    the warnings its innovations raised, and by how much a sensor's covariance looks off
    (``diagnostics.tune_hints``)."""
    est = summary.get("estimator_summary") or {}
    for sensor, a in est.get("alignment", {}).items():
        if "yaw_offset_deg" in a:
            out.print(f"{name}: {sensor}'s yaw reference is {a['yaw_offset_deg']:.1f} +/- "
                      f"{a['yaw_offset_sigma_deg']:.1f} deg from ENU (estimated)")
    for w in est.get("warnings", []):
        out.print(f"[yellow]warning[/]: {name}: {w}")
    for hint in tune_hints(est):
        out.print(f"[cyan]tune[/]: {name}: {hint}", highlight=False)


def print_batch(result: Any, out: Console) -> None:
    """One row per run of the batch that finished, then the files written."""
    table = Table(title=f"{len(result.results)} runs in {result.seconds:.1f} s "
                        f"on {result.scheduler}")
    ok = [row for row in result.rows if row["status"] == "ok"]
    # The x-y ATE where a run measured it (--horizontal, two_d_mode, against GNSS fixes,
    # whose height is their worst axis): beside the 3-D one, as compare's table has it.
    xy = any(row.get("ate_xy_rmse_m") is not None for row in ok)
    cols = ["log", "params", "estimate", "ATE RMSE (m)"] + (["ATE xy (m)"] if xy else []) \
        + ["final (m)", "NEES xyz", "in 95%", "RTF"]
    for col in cols:
        table.add_column(col, justify="left" if col in ("log", "params", "estimate")
                         else "right")
    for row in ok:
        label = row["estimator"] + (" (smoothed)" if row["trajectory"] == "smoothed" else "")
        nees = row.get("nees_mean")
        table.add_row(Path(row["log"]).name, row["params_id"], label,
                      _num(row.get("ate_rmse_m")),
                      *([_num(row.get("ate_xy_rmse_m"))] if xy else []),
                      _num(row.get("final_drift_m")),
                      "-" if nees is None else f"{nees:.3g}", _num(row.get("nees_in_95"), 2),
                      _rtf(row.get("real_time_factor")))
    out.print(table)
    from graphloc.distributed.results import input_lines

    for line in input_lines(result):
        out.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)
    if result.failures:
        out.print(f"[red]{len(result.failures)} failed[/] (listed in the report)")
    for key, path in result.files.items():
        out.print(f"  {key:8s} {path}")


def print_run(result: Any, out: Console) -> None:
    """One run's counts, final position and timing, then its files."""
    t = result.timing
    table = Table(title=f"{result.name}: {t.log_duration_s:.1f} s of log")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("online states", str(result.summary["online_states"]))
    if result.summary["smoothed_states"] is not None:
        table.add_row("smoothed states", str(result.summary["smoothed_states"]))
    p = result.summary["final_position"]  # (the trajectories stay on disk, unread)
    if p is not None:
        table.add_row("final position (m)", f"{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}")
    table.add_row("real-time factor", _rtf(t.real_time_factor))
    if t.latency.count:
        table.add_row("update p50 / p99 (ms)",
                      f"{_num(t.latency.p50_ms)} / {_num(t.latency.p99_ms)}")
    out.print(table)
    print_estimator_notes(result.name, result.summary, out)
    for key, path in result.files.items():
        out.print(f"  {key:13s} {path}")
