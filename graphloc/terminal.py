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


def print_comparison(result: Any, output: Path, out: Console) -> None:
    """The comparison's table: accuracy and run time per trajectory."""
    table = Table(title="against the reference" if result.reference is not None else "runs")
    for col in ("estimate", "ATE RMSE (m)", "max (m)", "in dropouts (m)", "final (m)",
                "RTF", "p99 (ms)"):
        table.add_column(col, justify="right" if col != "estimate" else "left")
    for ev in result.evaluated:
        m = ev.metrics
        run = result.runs[ev.estimator]
        p99 = run.summary["timing"]["update_latency_ms_p99"]
        if m is None:
            table.add_row(ev.label, ev.error or "-", "", "", "", f"{run.real_time_factor:.0f}x",
                          "" if p99 is None else f"{p99:.2f}")
            continue
        inside = ((m.dropouts or {}).get("inside") or {}).get("rmse")
        table.add_row(
            ev.label, f"{m.ate['rmse']:.3f}", f"{m.ate['max']:.3f}",
            "-" if inside is None else f"{inside:.3f}", f"{m.final_drift:.3f}",
            f"{run.real_time_factor:.0f}x", "" if p99 is None else f"{p99:.2f}",
        )
    out.print(table)
    for name, run in result.runs.items():
        print_estimator_notes(name, run.summary, out)
    out.print(f"report: {output / 'report.md'}")


def print_estimator_notes(name: str, summary: dict, out: Console) -> None:
    """What the estimator found out about its sensors: the heading offsets it estimated
    and the warnings its innovations raised."""
    est = summary.get("estimator_summary", {})
    for sensor, a in est.get("alignment", {}).items():
        if "yaw_offset_deg" in a:
            out.print(f"{name}: {sensor}'s yaw reference is {a['yaw_offset_deg']:.1f} +/- "
                      f"{a['yaw_offset_sigma_deg']:.1f} deg from ENU (estimated)")
    for w in est.get("warnings", []):
        out.print(f"[yellow]warning[/]: {name}: {w}")


def print_batch(result: Any, out: Console) -> None:
    """One row per run of the batch that finished, then the files written."""
    table = Table(title=f"{len(result.results)} runs in {result.seconds:.1f} s "
                        f"on {result.scheduler}")
    for col in ("log", "params", "estimate", "ATE RMSE (m)", "final (m)", "RTF"):
        table.add_column(col, justify="left" if col in ("log", "params", "estimate")
                         else "right")
    for row in result.rows:
        if row["status"] != "ok":
            continue
        label = row["estimator"] + (" (smoothed)" if row["trajectory"] == "smoothed" else "")
        ate, drift = row.get("ate_rmse_m"), row.get("final_drift_m")
        table.add_row(Path(row["log"]).name, row["params_id"], label,
                      "-" if ate is None else f"{ate:.3f}",
                      "-" if drift is None else f"{drift:.3f}",
                      f"{row['real_time_factor']:.0f}x")
    out.print(table)
    if result.failures:
        out.print(f"[red]{len(result.failures)} failed[/] (listed in the report)")
    for key, path in result.files.items():
        out.print(f"  {key:8s} {path}")


def print_run(result: Any, out: Console) -> None:
    """One run's counts, final position and timing, then its files."""
    t = result.summary["timing"]
    table = Table(title=f"{result.name}: {result.summary['log_duration_s']:.1f} s of log")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("online states", str(result.summary["online_states"]))
    if result.summary["smoothed_states"] is not None:
        table.add_row("smoothed states", str(result.summary["smoothed_states"]))
    p = result.summary["final_position"]  # (the trajectories stay on disk, unread)
    if p is not None:
        table.add_row("final position (m)", f"{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}")
    rtf = t["real_time_factor"]
    table.add_row("real-time factor", "n/a" if rtf is None else f"{rtf:.0f}x")
    if t["update_latency_ms_p50"] is not None:
        table.add_row("update p50 / p99 (ms)",
                      f"{t['update_latency_ms_p50']:.3f} / {t['update_latency_ms_p99']:.3f}")
    out.print(table)
    print_estimator_notes(result.name, result.summary, out)
    for key, path in result.files.items():
        out.print(f"  {key:13s} {path}")
