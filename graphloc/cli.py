"""graphloc's command line: inspect, run, simulate, compare, animate, demo, batch, node.

Errors a user can cause print one line naming the file and the key, and exit with code 2;
nothing prints a traceback. Long commands show a progress bar on a terminal (stderr), and
nothing of it in a pipe or a file.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from graphloc.cli_common import (
    BagsOpt,
    ConfigOpt,
    DropOpt,
    EstimatorOpt,
    HorizontalOpt,
    LogArg,
    NodeOpt,
    OutOpt,
    SpeedOpt,
    TransformsOpt,
    _cli_errors,
    app,
    console,
    out,
)
from graphloc.errors import GraphlocError
from graphloc.estimator import ESTIMATORS
from graphloc.terminal import print_batch, print_comparison, print_run, progress_bar

__all__ = ["app", "main"]

def _experiment(log: str, config: Path | None, transforms: Path | None, node: str | None,
                drop: list[str] | None, **options: Any):
    """The experiment the options describe: the configuration read, then the drops."""
    from graphloc.experiment import Experiment

    exp = Experiment.from_files(log, config, static_transforms=transforms, node=node,
                                **options)
    exp.drops = _drops(drop)
    return exp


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
    bags: BagsOpt = True,
    reference: Annotated[
        str | None,
        typer.Option(help="measure the run against this reference, as compare does (a "
                          "TUM/CSV file, a topic of the log, 'withheld[:SENSOR]', "
                          "'gnss[:SENSOR]'), and write report.md beside it"),
    ] = None,
    horizontal: HorizontalOpt = False,
) -> None:
    """Run one estimator over a log and write its trajectories, odometry bag and summary."""
    if estimator not in ESTIMATORS:
        raise GraphlocError(f"unknown estimator; choose from {', '.join(ESTIMATORS)}",
                            key="--estimator")
    exp = _experiment(log, config, static_transforms, node, drop, reference=reference,
                      horizontal=horizontal)
    with progress_bar(console) as bar:
        task: list[Any] = []

        def started(span: float | None) -> None:
            task.append(bar.add_task(f"{estimator} on {Path(log).name}", total=span))

        # Streaming: no state is kept in memory, the files are written as states come.
        outcome = exp.run(estimator, output, bags=bags, on_start=started,
                          progress=lambda s: bar.update(task[0], completed=s))
    print_run(outcome.run, out)
    try:
        if reference is not None:
            from graphloc.evaluation.report import write_report

            measured = outcome.measure()
            write_report(measured, output)
            print_comparison(measured, output, out, notes=False)
    finally:  # (also before a reference's error: a warning may say why)
        _warn_damage(outcome.stream)


def _warn_damage(stream) -> None:
    """What the stream could not read of a damaged log (it went on with the rest), and per
    sensor what it dropped or repaired (sources.checks.input_notes)."""
    from graphloc.sources.checks import input_notes

    for line in input_notes(stream.report.to_dict()):
        console.print(f"[yellow]warning:[/] {line}", highlight=False, soft_wrap=True)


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
    if duration is not None and not (0 < duration < math.inf):
        raise GraphlocError(f"must be a positive number of seconds, not {duration}",
                            key="--duration")
    with progress_bar(console) as bar:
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


DEFAULT_COMPARE = "ekf,ekf_rts,ukf,isam2,fixed_lag,batch"


def _estimator_names(text: str) -> list[str]:
    """``--estimators``' comma-separated names (spaces trimmed); none is an error."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise GraphlocError(f"names no estimator; choose from {', '.join(ESTIMATORS)}",
                            key="--estimators")
    return names


def _compare(exp, names: list[str], output: Path, bags: bool):
    """Read the log once, run every estimator on it, measure and write the report."""
    with progress_bar(console) as bar:
        read = bar.add_task(f"read {Path(exp.log).name}", total=None)
        tasks: dict[str, Any] = {}

        def on_read(span: float) -> None:
            bar.update(read, total=1, completed=1)
            tasks.update({n: bar.add_task(n, total=span) for n in names})

        outcome = exp.compare(names, output, bags=bags, on_read=on_read,
                              progress=lambda name, s: bar.update(tasks[name], completed=s))
    result = outcome.comparison
    if result.reference_why:
        out.print(f"reference: {result.reference_why}; --reference to choose",
                  highlight=False)
    print_comparison(result, output, out)
    _warn_damage(outcome.stream)
    return result


def _check_speed(speed: float) -> None:
    if not (0 < speed < math.inf):
        raise GraphlocError(f"must be a positive speed-up, not {speed}", key="--speed")


def _animate(replay, output: Path, speed: float, span: str | None, gif: bool = True) -> None:
    """The replay's MP4 (and GIF) into ``output``, with a progress bar."""
    from graphloc.evaluation.animate import write_video
    from graphloc.evaluation.replay import parse_span

    window = parse_span(span, replay.t0) if span else None
    with progress_bar(console) as bar:
        task = bar.add_task("replay", total=None)
        video = write_video(replay, output / "replay.mp4", output / "replay.gif" if gif else None,
                            speedup=speed, span=window,
                            progress=lambda k, n: bar.update(task, completed=k, total=n))
    a, b = (v - replay.t0 for v in video.span)
    out.print(f"replay: {video.mp4} ({video.frames} frames, {video.seconds:.1f} s at "
              f"{video.fps:g} fps, {video.size[0]}x{video.size[1]}; log {a:.0f}-{b:.0f} s "
              f"at {video.speedup:g}x)" + (f", {video.gif}" if video.gif else ""),
              highlight=False)


@app.command()
@_cli_errors
def compare(
    log: LogArg,
    config: ConfigOpt = None,
    estimators: Annotated[str, typer.Option(help="comma-separated names")] = DEFAULT_COMPARE,
    reference: Annotated[
        str | None,
        typer.Option(help="TUM/CSV file, a topic of the log, 'withheld[:SENSOR]' or "
                          "'gnss[:SENSOR]' (default: the log's ground-truth topic, else the "
                          "withheld fixes, else every fix)"),
    ] = None,
    output: OutOpt = Path("compare"),
    static_transforms: TransformsOpt = None,
    node: NodeOpt = None,
    drop: DropOpt = None,
    align: Annotated[bool, typer.Option(help="SE(3)-align before measuring")] = False,
    bags: BagsOpt = False,
    animate: Annotated[bool, typer.Option(help="also write the replay, replay.mp4 and "
                                               ".gif (see `graphloc animate`)")] = False,
    speed: SpeedOpt = 10.0,
    horizontal: HorizontalOpt = False,
) -> None:
    """Run several estimators on the same stream; metrics, plots and report.md."""
    exp = _experiment(log, config, static_transforms, node, None, reference=reference,
                      align=align, horizontal=horizontal)
    names = _estimator_names(estimators)
    if animate:
        from graphloc.evaluation.animate import ffmpeg_exe

        _check_speed(speed)
        ffmpeg_exe()  # missing: say so now, not after the runs
    exp.drops = _drops(drop)
    _compare(exp, names, output, bags)
    if animate:
        from graphloc.evaluation.replay import Replay

        _animate(Replay.load(output / "replay.npz"), output, speed, None)


@app.command(name="animate")
@_cli_errors
def animate_(
    folder: Annotated[Path, typer.Argument(help="a folder `graphloc compare` wrote")],
    speed: SpeedOpt = 10.0,
    span: Annotated[str | None, typer.Option(
        help="START-END s from the log's start (default: the dropouts +-30 s, or the whole "
             "log without any)")] = None,
    gif: Annotated[bool, typer.Option(help="also write replay.gif (640 px, 12.5 fps)")] = True,
) -> None:
    """Replay a comparison: every estimate moving over the reference with its 3-sigma
    ellipse, the error panel filling in, the dropouts on a time bar (MP4 and GIF)."""
    from graphloc.evaluation.replay import Replay

    _check_speed(speed)
    _animate(Replay.load(folder / "replay.npz"), folder, speed, span, gif)


DEMO_OUTAGE = "gps:200-260"
DEMO_SPEED = 5.0  # the replay of the outage +-30 s: 120 s of log in 24 s of video


@app.command()
@_cli_errors
def demo(
    output: OutOpt = Path("demo-output"),
    bags: BagsOpt = False,
    animate: Annotated[bool, typer.Option(help="the replay of the outage, at 5x")] = True,
) -> None:
    """The KITTI drive shipped with gtsam, GPS withheld for 60 s: every estimator compared."""
    exp = _experiment("kitti", None, None, None, [DEMO_OUTAGE], reference="gnss")
    out.print(f"KITTI drive with GNSS withheld over {DEMO_OUTAGE} s; reference: every fix")
    _compare(exp, DEFAULT_COMPARE.split(","), output, bags)
    if animate:
        import importlib.util

        if importlib.util.find_spec("imageio_ffmpeg") is None:  # the report is the point
            console.print("[yellow]warning:[/] no replay: pip install 'graphloc[animate]'")
            return
        from graphloc.evaluation.replay import Replay

        _animate(Replay.load(output / "replay.npz"), output, DEMO_SPEED, None)


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
@_cli_errors
def node(
    ctx: typer.Context,
    config: ConfigOpt = None,
    estimator: Annotated[str, typer.Option("--estimator", "-e",
                                           help="ekf | ukf | isam2 | fixed_lag")]
    = "ekf",
    static_transforms: TransformsOpt = None,
    node_name: Annotated[
        str | None, typer.Option("--node-name", help="the node's name; ROS 1: read its "
                                 "parameters from the parameter server (a robot_localization "
                                 "launch file's); ROS 2: its block of --params-file")
    ] = None,
    publish_tf: Annotated[bool, typer.Option("--publish-tf/--no-publish-tf")] = True,
    reorder_window: Annotated[float | None, typer.Option(help="s to hold messages")] = None,
    no_wait_for: Annotated[str, typer.Option(
        "--no-wait-for", help="smoothers: comma-separated sensors stamp order does not wait "
        "for (the IMU's late samples complete the keyframes made before them; any other "
        "late message is dropped, counted)")] = "",
    ros2: Annotated[bool, typer.Option("--ros2", help="speak ROS 2 (DDS, Cyclone DDS; "
                                       "pip install graphloc[ros2]) instead of ROS 1")] = False,
    params_file: Annotated[
        Path | None, typer.Option("--params-file", help="ROS 2: a ros__parameters file "
                                  "(robot_localization's, as it is)")
    ] = None,
    localhost: Annotated[bool, typer.Option("--localhost", help="ROS 2: DDS on the loopback "
                                            "interface only (also ROS_LOCALHOST_ONLY=1)")] = False,
) -> None:
    """Run as a ROS 1 or ROS 2 node in place of robot_localization's ekf_node (ROS 1
    name:=value remappings and ROS 2 --ros-args -r/-p pass through)."""
    from graphloc.ros.live import sensor_names  # (no ROS import: the node's core)

    if ros2:
        import importlib.util

        if importlib.util.find_spec("cyclonedds") is None:  # the optional extra
            raise GraphlocError("ROS 2 support needs the cyclonedds package: pip install "
                                "'graphloc[ros2]'", key="--ros2")
        from graphloc.ros.ros2 import run_node2

        run_node2(config, estimator, static_transforms, node_name, params_file,
                  publish_tf=publish_tf, reorder_window=reorder_window, ros_args=ctx.args,
                  localhost=localhost or None, no_wait_for=sensor_names(no_wait_for))
        return
    ros2_only = [name for name, given in (("--params-file", params_file is not None),
                                          ("--localhost", localhost),
                                          ("--ros-args", "--ros-args" in ctx.args)) if given]
    if ros2_only:  # (a ROS 1 node would run on without them, the user's parameters unread)
        also = f" (also {', '.join(ros2_only[1:])})" if ros2_only[1:] else ""
        raise GraphlocError(f"ROS 2 only; add --ros2{also}", key=ros2_only[0])
    from graphloc.ros.node import run_node  # raises GraphlocError when ROS is missing

    run_node(config, estimator, static_transforms, node_name, publish_tf=publish_tf,
             reorder_window=reorder_window, argv=[sys.argv[0], *ctx.args],
             no_wait_for=sensor_names(no_wait_for))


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
    horizontal: HorizontalOpt = False,
) -> None:
    """Many logs x estimators x parameter sets as Dask tasks: one table and one report."""
    from graphloc.distributed import expand_grid, parse_grid_option, run_batch

    names = _estimator_names(estimators)
    if workers is not None and workers < 0:
        raise GraphlocError(f"must be 0 (serial) or more, not {workers}", key="--workers")
    grid_map = dict(parse_grid_option(g) for g in grid or [])
    total = len(logs) * len(expand_grid(grid_map)) * len(names)
    failed = 0
    with progress_bar(console) as bar:
        task = bar.add_task(f"{total} runs", total=total)

        def done(t, r) -> None:
            nonlocal failed
            if not r.ok:
                failed += 1
                console.print(f"[red]failed[/] {t.label}: {r.error}", highlight=False,
                              soft_wrap=True)
            bar.update(task, advance=1,
                       description=f"{total} runs" + (f", {failed} failed" if failed else ""))

        result = run_batch(logs, config, names, grid_map or None, output, scheduler=scheduler,
                           workers=workers, reference=reference, drops=drop or (),
                           progress=done, horizontal=horizontal)
    print_batch(result, out)
    if result.failures:
        raise typer.Exit(1)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
