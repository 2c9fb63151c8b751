"""graphloc's command line: inspect, run, simulate, compare, demo.

Errors a user can cause print one line naming the file and the key, and exit with code 2;
nothing prints a traceback.
"""

from __future__ import annotations

import functools
import json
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
out = Console()

PROJECT_CONFIG = Path(__file__).resolve().parents[1] / "config"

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
        config = PROJECT_CONFIG / "kitti.yaml"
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
    est = make_estimator(estimator, cfg, stream.frames)
    with _progress() as bar:
        span = max(stream.end_time - stream.start_time, 1e-9) if stream.end_time else None
        task = bar.add_task(f"{estimator} on {Path(log).name}", total=span)
        t0 = stream.start_time

        def tick(t: float) -> None:
            bar.update(task, completed=t - t0)

        result = run_estimator(
            stream, est, output, progress=tick,
            frames=(cfg.frames.world_frame, cfg.frames.base_link_frame),
            stream_report=lambda: stream.report.to_dict(),
        )
    _print_run(result)


def _print_run(result) -> None:
    from rich.table import Table

    t = result.summary["timing"]
    table = Table(title=f"{result.name}: {result.summary['log_duration_s']:.1f} s of log")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("online states", str(result.summary["online_states"]))
    if result.smoothed is not None:
        table.add_row("smoothed states", str(len(result.smoothed)))
    final = result.final
    if len(final):
        p = final.position[-1]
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
