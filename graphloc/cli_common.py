"""What every command of ``graphloc.cli`` shares: the typer app, the two consoles (progress
and errors on stderr, tables on stdout), the option types several commands take, and the
wrapper that turns our errors into one line and exit code 2.
"""

from __future__ import annotations

import functools
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import click
import typer
from rich.console import Console

from graphloc.errors import GraphlocError
from graphloc.estimator import ESTIMATORS

app = typer.Typer(
    add_completion=True,  # --install-completion / --show-completion (bash, zsh, fish, pwsh)
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Localize an Ackermann vehicle: factor-graph smoothing against a robot_localization EKF.",
)
console = Console(stderr=True)
out = Console(width=max(shutil.get_terminal_size().columns, 120))  # the tables' width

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
SpeedOpt = Annotated[float, typer.Option(help="replay speed-up: s of log per s of video")]
BagsOpt = Annotated[bool, typer.Option(
    "--bags/--no-bags", help="also write each run's <estimator>.mcap (nav_msgs/Odometry) and "
    "<estimator>.online.csv (with variances): the heavy outputs, at the IMU's rate")]
HorizontalOpt = Annotated[bool, typer.Option(
    "--horizontal", help="also measure ATE, RPE and NEES in x-y (always so when the "
    "configuration has two_d_mode, the height not estimated, or the reference is GNSS "
    "fixes, whose height is their worst axis)")]


def _version(value: bool) -> None:
    if value:
        from graphloc import __version__

        out.print(f"graphloc {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="print the version and exit")] = False,
) -> None:
    """Localize an Ackermann vehicle: factor-graph smoothing against a robot_localization EKF."""


def _cli_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn our errors and the file system's (an ``-o`` that is a file, no permission) into
    one line and exit code 2; unexpected ones, a bug of ours, into one line and exit code 1
    (``GRAPHLOC_TRACEBACK=1`` shows the traceback instead)."""

    def say(message: str) -> None:
        # soft_wrap: a path stays in one piece, to copy, whatever the terminal's width
        console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except GraphlocError as exc:
            say(str(exc))
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            console.print("[yellow]interrupted[/]")
            raise typer.Exit(130) from None
        except click.exceptions.Exit:
            raise
        except FileExistsError as exc:  # (mkdir of an output folder that is a file)
            say(f"{exc.filename}: exists and is not a folder")
            raise typer.Exit(2) from None
        except OSError as exc:
            say(f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else
                str(exc))
            raise typer.Exit(2) from None
        except Exception as exc:
            if os.environ.get("GRAPHLOC_TRACEBACK"):
                raise
            say(f"graphloc failed unexpectedly ({type(exc).__name__}: {exc}): a bug, please "
                "report it with the command; GRAPHLOC_TRACEBACK=1 shows where")
            raise typer.Exit(1) from None

    return wrapper
