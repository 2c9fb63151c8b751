"""graphloc's command line: inspect, run, simulate, compare, demo.

Errors a user can cause print one line naming the file and the key, and exit with code 2;
nothing prints a traceback.
"""

from __future__ import annotations

import functools
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from graphloc.errors import GraphlocError
from graphloc.estimator import ESTIMATORS

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Localize an Ackermann vehicle: factor-graph smoothing against a robot_localization EKF.",
)
console = Console(stderr=True)
out = Console(width=max(shutil.get_terminal_size().columns, 110))

LogArg = Annotated[str, typer.Argument(help="ROS 1 .bag, ROS 2 bag folder, .mcap, or 'kitti'")]
ConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", "-c", help="graphloc YAML or robot_localization parameter file"),
]
TransformsOpt = Annotated[
    Path | None,
    typer.Option("--static-transforms", help="YAML with a static_transforms: list"),
]
NodeOpt = Annotated[
    str | None, typer.Option("--node", help="node name in a multi-node parameter file")
]
DropOpt = Annotated[
    list[str] | None,
    typer.Option("--drop", help="withhold SENSOR (or '*') from START to END s: SENSOR:START-END"),
]
EstimatorOpt = Annotated[str, typer.Option("--estimator", "-e", help=" | ".join(ESTIMATORS))]
OutOpt = Annotated[Path, typer.Option("--output", "-o", help="output folder")]


def _cli_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn our errors into one line and exit code 2; unexpected ones into one line too."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except GraphlocError as exc:
            console.print(f"[bold red]error:[/] {exc}", highlight=False)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None

    return wrapper


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f}%"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not console.is_terminal and not sys.stderr.isatty(),
    )


def _load(log: str, config: Path | None, transforms: Path | None, node: str | None):
    from graphloc.config import load_config

    if config is None:
        if log != "kitti":
            raise GraphlocError("a configuration is needed: --config FILE", key="--config")
        from graphloc.sources.kitti import kitti_config_path

        config = kitti_config_path()
    return load_config(config, static_transforms=transforms, node=node)


def _drops(drop: list[str] | None):
    from graphloc.sources import parse_drop

    return [parse_drop(d) for d in drop or []]


@app.command()
@_cli_errors
def inspect(
    log: LogArg,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON for scripts")] = False,
) -> None:
    """Topics, message types, counts, rates, time span and dropout gaps of a log."""
    from graphloc.sources.inspect import inspect_log, print_inspect

    info = inspect_log(log)
    if as_json:
        out.print_json(json.dumps(info, default=str))
    else:
        print_inspect(info, out)


@app.command()
@_cli_errors
def run(
    log: LogArg,
    config: ConfigOpt = None,
    estimator: EstimatorOpt = "ekf",
    output: OutOpt = Path("out"),
    static_transforms: TransformsOpt = None,
    node: NodeOpt = None,
    drop: DropOpt = None,
) -> None:
    """Run one estimator over a log and write its trajectories, odometry bag and summary."""
    from graphloc.estimator import make_estimator
    from graphloc.pipeline import run_estimator
    from graphloc.sources import open_stream

    if estimator not in ESTIMATORS:
        raise GraphlocError(f"unknown estimator; choose from {', '.join(ESTIMATORS)}",
                            key="--estimator")
    cfg = _load(log, config, static_transforms, node)
    stream = open_stream(log, cfg, drops=_drops(drop))
    # Streaming: no state is kept in memory, the files are written as states come (an
    # hour-long log runs in flat memory with ekf and fixed_lag).
    est = make_estimator(estimator, cfg, stream.frames, keep_history=False)
    with _progress() as bar:
        span = max(stream.end_time - stream.start_time, 1e-9) if stream.end_time else None
        task = bar.add_task(f"{estimator} on {Path(log).name}", total=span)
        t0 = stream.start_time

        def tick(t: float) -> None:
            bar.update(task, completed=t - t0)

        result = run_estimator(
            stream, est, output, progress=tick,
            frames=(cfg.frames.world_frame, cfg.frames.base_link_frame),
            stream_report=lambda: stream.report.to_dict(), keep_states=False,
        )
    _print_run(result)
    _warn_damage(stream)


def _warn_damage(stream) -> None:
    """What the stream could not read of a damaged log (it went on with the rest)."""
    for error in stream.errors:
        console.print(f"[yellow]warning:[/] {error}", highlight=False)


@app.command()
@_cli_errors
def simulate(
    scenario: Annotated[str | None, typer.Argument(help="scenario name or YAML file")] = None,
    output: Annotated[Path, typer.Option("--output", "-o", help="log to write")] = Path(
        "run.mcap"
    ),
    seed: Annotated[int, typer.Option(help="random seed: the same seed gives the same log")] = 0,
    duration: Annotated[float | None, typer.Option(help="s; overrides the scenario's")] = None,
    fmt: Annotated[str, typer.Option("--format", help="mcap | ros1 | sqlite3")] = "mcap",
    overwrite: Annotated[bool, typer.Option(help="replace an existing log")] = False,
    list_: Annotated[bool, typer.Option("--list", help="list the scenarios and exit")] = False,
) -> None:
    """Simulate a scenario into a log, with its ground truth and a configuration to run it."""
    from graphloc.sim import list_scenarios
    from graphloc.sim import simulate as simulate_log

    if list_ or scenario is None:
        from rich.table import Table

        table = Table(title="scenarios (config/scenarios)")
        table.add_column("name")
        table.add_column("what")
        for name, description in list_scenarios():
            table.add_row(name, description)
        out.print(table)
        return
    if fmt not in ("mcap", "ros1", "sqlite3"):
        raise GraphlocError("choose mcap, ros1 or sqlite3", key="--format")
    with _progress() as bar:
        task = bar.add_task(f"simulate {scenario}", total=1.0)
        result = simulate_log(
            scenario, output, seed=seed, duration=duration, fmt=fmt, overwrite=overwrite,
            progress=lambda f: bar.update(task, completed=f),
        )
    out.print(f"{result.duration:.0f} s simulated in {result.seconds:.1f} s")
    for topic, n in sorted(result.counts.items()):
        out.print(f"  {topic:28s} {n:8d} messages")
    out.print(f"  log           {result.log}\n  configuration {result.config}\n"
              f"  ground truth  {result.truth_tum}")


DEFAULT_COMPARE = "ekf,ekf_rts,isam2,fixed_lag,batch"


def _compare(log: str, cfg, drops, names: list[str], reference: str | None, output: Path,
             align: bool) -> None:
    """Read the log once, run every estimator on it, measure and write the report."""
    from graphloc.estimator import make_estimator
    from graphloc.evaluation import compare as compare_runs
    from graphloc.evaluation import dropout_windows, gnss_lever_arm, load_reference
    from graphloc.sources import open_stream

    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise GraphlocError(f"unknown estimator(s) {unknown}; choose from {', '.join(ESTIMATORS)}",
                            key="--estimators")
    stream = open_stream(log, cfg, drops=drops)
    with _progress() as bar:
        read = bar.add_task(f"read {Path(log).name}", total=None)
        measurements = list(stream)
        bar.update(read, total=len(measurements), completed=len(measurements))
        t0 = measurements[0].t if measurements else 0.0
        span = max(measurements[-1].t - t0, 1e-9) if measurements else 1.0
        tasks = {n: bar.add_task(n, total=span) for n in names}
        windows = dropout_windows(stream.drops, stream.start_time)
        ref = (load_reference(reference, log, stream.withheld, measurements)
               if reference else None)
        kind, _, sensor = (reference or "").partition(":")
        body = (gnss_lever_arm(list(stream.withheld) + measurements, stream.frames,
                               cfg.frames.base_link_frame, sensor or None)
                if kind in ("withheld", "gnss") else None)
        result = compare_runs(
            measurements,
            {n: (lambda n=n: make_estimator(n, cfg, stream.frames)) for n in names},
            ref, windows, output,
            progress=lambda name, t: bar.update(tasks[name], completed=t - t0),
            align=align, body_point=body,
            frames=(cfg.frames.world_frame, cfg.frames.base_link_frame),
            stream_report=lambda: stream.report.to_dict(),
        )
    _print_comparison(result, output)
    _warn_damage(stream)


def _print_comparison(result, output: Path) -> None:
    from rich.table import Table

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
    out.print(f"report: {output / 'report.md'}")


@app.command()
@_cli_errors
def compare(
    log: LogArg,
    config: ConfigOpt = None,
    estimators: Annotated[str, typer.Option(help="comma-separated names")] = DEFAULT_COMPARE,
    reference: Annotated[
        str | None,
        typer.Option(help="TUM/CSV file, a topic of the log, 'withheld[:SENSOR]' or "
                          "'gnss[:SENSOR]'"),
    ] = None,
    output: OutOpt = Path("compare"),
    static_transforms: TransformsOpt = None,
    node: NodeOpt = None,
    drop: DropOpt = None,
    align: Annotated[bool, typer.Option(help="SE(3)-align before measuring")] = False,
) -> None:
    """Run several estimators on the same stream; metrics, plots and report.md."""
    cfg = _load(log, config, static_transforms, node)
    names = [n.strip() for n in estimators.split(",") if n.strip()]
    _compare(log, cfg, _drops(drop), names, reference, output, align)


DEMO_OUTAGE = "gps:200-260"


@app.command()
@_cli_errors
def demo(output: OutOpt = Path("demo-output")) -> None:
    """The KITTI drive shipped with gtsam, GPS withheld for 60 s: every estimator compared."""
    cfg = _load("kitti", None, None, None)
    out.print(f"KITTI drive with GNSS withheld over {DEMO_OUTAGE} s; reference: every fix")
    _compare("kitti", cfg, _drops([DEMO_OUTAGE]), DEFAULT_COMPARE.split(","), "gnss", output,
             align=False)


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
@_cli_errors
def node(
    ctx: typer.Context,
    config: ConfigOpt = None,
    estimator: Annotated[str, typer.Option("--estimator", "-e", help="ekf | isam2 | fixed_lag")]
    = "ekf",
    static_transforms: TransformsOpt = None,
    node_name: Annotated[
        str | None, typer.Option("--node-name", help="read this node's parameters from the "
                                 "parameter server (a robot_localization launch file's)")
    ] = None,
    publish_tf: Annotated[bool, typer.Option("--publish-tf/--no-publish-tf")] = True,
    reorder_window: Annotated[float | None, typer.Option(help="s to hold messages")] = None,
) -> None:
    """Run as a ROS 1 node in place of robot_localization's ekf_node (ROS name:=value
    remappings pass through)."""
    from graphloc.ros.node import run_node  # raises GraphlocError when ROS is missing

    run_node(config, estimator, static_transforms, node_name, publish_tf=publish_tf,
             reorder_window=reorder_window, argv=[sys.argv[0], *ctx.args])


@app.command()
@_cli_errors
def batch(
    logs: Annotated[list[str], typer.Argument(help="logs: ROS 1 .bag, ROS 2 bag folders, .mcap")],
    config: Annotated[
        Path | None,
        typer.Option("--config", "-c",
                     help="one configuration for every log (default: <log stem>.yaml beside "
                          "each log, as `graphloc simulate` writes it)"),
    ] = None,
    estimators: Annotated[str, typer.Option(help="comma-separated names")] = "ekf",
    grid: Annotated[
        list[str] | None,
        typer.Option("--grid", help="KEY=V1,V2,...: each combination of the grid's values is "
                                    "one parameter set (ekf.frequency=30,50; "
                                    "sensors.gnss.covariance=[1,1,4],[4,4,16])"),
    ] = None,
    reference: Annotated[
        str | None,
        typer.Option(help="as for compare; {stem} and {dir} stand for each log's "
                          "(e.g. '{dir}/{stem}.truth.tum' or /ground_truth)"),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(help="tcp://HOST:PORT of a running Dask scheduler "
                          "(default: a local cluster on 127.0.0.1)"),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="local cluster workers (default: one per core; 0: no Dask, serial)"),
    ] = None,
    drop: DropOpt = None,
    output: OutOpt = Path("batch"),
) -> None:
    """Many logs x estimators x parameter sets as Dask tasks: one table and one report."""
    from graphloc.distributed import expand_grid, parse_grid_option, run_batch

    names = [n.strip() for n in estimators.split(",") if n.strip()]
    grid_map = dict(parse_grid_option(g) for g in grid or [])
    total = len(logs) * len(expand_grid(grid_map)) * len(names)
    failed = 0
    with _progress() as bar:
        task = bar.add_task(f"{total} runs", total=total)

        def done(t, r) -> None:
            nonlocal failed
            if not r.ok:
                failed += 1
                console.print(f"[red]failed[/] {t.label}: {r.error}", highlight=False)
            bar.update(task, advance=1,
                       description=f"{total} runs" + (f", {failed} failed" if failed else ""))

        result = run_batch(logs, config, names, grid_map or None, output, scheduler=scheduler,
                           workers=workers, reference=reference, drops=drop or (),
                           progress=done)
    _print_batch(result)
    if result.failures:
        raise typer.Exit(1)


def _print_batch(result) -> None:
    from rich.table import Table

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


def _print_run(result) -> None:
    from rich.table import Table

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
    for key, path in result.files.items():
        out.print(f"  {key:13s} {path}")


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
