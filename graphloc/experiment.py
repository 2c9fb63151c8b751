"""One experiment: a log under a configuration, its dropout windows and its reference; the
estimators run on its stream and measured. ``graphloc run``, ``graphloc compare``, each
task of ``graphloc batch`` and the notebooks are this object, called with other options.

    exp = Experiment.from_files("kitti", drops=["gps:200-260"], reference="gnss")
    outcome = exp.compare(["ekf", "batch"], "out")     # read once, every estimator, report
    outcome = exp.run("ekf", "out")                    # stream once, one estimator
    outcome.measure()                                  # its ComparisonResult

As evo's ``ape()`` sits under its CLI: the caller parses options and prints, this sets up
the stream, the reference, the windows and the GNSS lever arm, runs, measures; the files it
writes are the pipeline's (each run's) and, for ``compare``, the report's.

Two ways to read a log, as before: ``compare`` holds every measurement in memory (several
estimators must see the same ones); ``run`` with an output folder streams the log and keeps
no state in memory (an hour-long log runs in flat memory with ekf and fixed_lag), keeping
only the GNSS fixes of a GNSS reference as they pass (5 Hz, small next to the IMU).

Above ``evaluation`` and ``pipeline``, below ``cli`` and ``distributed``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from graphloc.config import Config, load_config
from graphloc.config.models import Drop
from graphloc.errors import GraphlocError
from graphloc.estimator import ESTIMATORS, make_estimator
from graphloc.evaluation.compare import compare, evaluate_runs
from graphloc.evaluation.reference import (
    default_reference,
    dropout_windows,
    gnss_lever_arm,
    gnss_reference,
    load_reference,
)
from graphloc.evaluation.result import ComparisonResult
from graphloc.frames import Mounts
from graphloc.measurements import Gnss, Measurement
from graphloc.pipeline import RunResult, run_estimator
from graphloc.sources import KITTI, Stream, open_stream

CONFIG_USED = "config.used.yaml"  # written beside every run's outputs

__all__ = ["Experiment", "Outcome", "StreamedReference", "load_experiment_config"]


def load_experiment_config(log: str, config: str | Path | None = None,
                           static_transforms: str | Path | None = None,
                           node: str | None = None) -> Config:
    """The configuration of ``log``: ``config`` (graphloc YAML or a robot_localization
    parameter file, with ``static_transforms`` and ``node`` as ``load_config`` takes them);
    None only for ``kitti``, which has config/kitti.yaml."""
    if config is None:
        if log != KITTI:
            raise GraphlocError("a configuration is needed: --config FILE", key="--config")
        from graphloc.sources.kitti import kitti_config_path

        config = kitti_config_path()
    return load_config(config, static_transforms=static_transforms, node=node)


@dataclass
class Experiment:
    """A log, its configuration, the drops (``Drop`` or ``'SENSOR:START-END'``, added to the
    configuration's own) and the reference as ``--reference`` names it (None: ``compare``
    picks the ``default_reference``; ``run`` measures nothing). ``align``: SE(3)-align
    before measuring; ``horizontal``: ATE and RPE in x-y as well (always so when the
    configuration's ``two_d_mode`` holds the height, or the reference is GNSS fixes)."""

    log: str
    config: Config
    drops: Sequence[Drop | str] = ()
    reference: str | None = None
    align: bool = False
    horizontal: bool = False

    @classmethod
    def from_files(cls, log: str | Path, config: str | Path | None = None, *,
                   static_transforms: str | Path | None = None, node: str | None = None,
                   **options: Any) -> Experiment:
        """The experiment on ``log`` with its configuration read from ``config`` (see
        ``load_experiment_config``); ``options`` are the fields (drops, reference, ...)."""
        log = str(log)
        return cls(log, load_experiment_config(log, config, static_transforms, node),
                   **options)

    @property
    def frames(self) -> tuple[str, str]:
        """(world, base_link) frame names of the output odometry."""
        return (self.config.frames.world_frame, self.config.frames.base_link_frame)

    def horizontal_for(self, reference: str | None) -> bool:
        """Whether ATE and RPE are measured in x-y too against ``reference``: asked for, the
        height held (two_d_mode), or GNSS fixes, whose height is their worst axis
        (husky_bag1's /fix spans 41.8 m of height while the Husky drives about a 58 x 146 m
        parking lot)."""
        return (self.horizontal or self.config.two_d_mode
                or gnss_reference(reference)[0] is not None)

    def open_stream(self) -> Stream:
        return open_stream(self.log, self.config, drops=self.drops)

    def check_gnss_reference(self, drops: Sequence[Drop]) -> None:
        """A GNSS reference (``--reference withheld|gnss[:SENSOR]``) that can hold no fix
        fails before any run does: a receiver the configuration does not have, or withheld
        fixes with no drop (``drops``, the stream's) withholding any."""
        kind, sensor = gnss_reference(self.reference)
        if kind is None:
            return
        receivers = [s.name for s in self.config.sensors if s.kind == "gnss"]
        if sensor is not None and sensor not in receivers:
            raise GraphlocError(
                f"'{self.reference}': {sensor!r} is not a GNSS receiver of the configuration "
                f"(its receivers: {', '.join(receivers) or 'none'})", key="--reference")
        wanted = [sensor] if sensor is not None else receivers
        if kind == "withheld" and not any(d.sensor == "*" or d.sensor in wanted
                                          for d in drops):
            raise GraphlocError(
                f"'{self.reference}': no drop withholds {' or '.join(wanted) or 'a receiver'}"
                f"'s fixes; add --drop {wanted[0] if wanted else 'SENSOR'}:START-END",
                key="--reference")

    def save_config(self, out_dir: str | Path, drops: Sequence[Drop]) -> Path:
        """The configuration as used, beside the outputs: ``config.used.yaml``, graphloc's
        own form (a robot_localization file read, overrides applied), with ``drops``, the
        stream's (the configuration's and ``--drop``'s, checked), which ``--config`` takes
        back to repeat the run."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        used = self.config.model_copy(
            update={"stream": self.config.stream.model_copy(update={"drops": tuple(drops)})})
        doc = used.model_dump(mode="json", exclude_defaults=True, exclude={"source"})
        path = out / CONFIG_USED
        path.write_text(
            f"# The configuration graphloc ran {self.log} with, read from "
            f"{self.config.source or 'defaults'}\n"
            f"# (graphloc's own form; `--config {CONFIG_USED}` repeats the run).\n"
            + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
        return path

    def compare(
        self,
        names: Sequence[str],
        out_dir: str | Path | None = None,
        *,
        bags: bool = False,
        on_read: Callable[[float], None] | None = None,
        progress: Callable[[str, float], None] | None = None,
    ) -> Outcome:
        """What ``graphloc compare`` does: read the log once, run each estimator of
        ``names`` on that stream, measure against the reference, write the report into
        ``out_dir`` (None: no files).

        ``on_read(span)`` is called once the log is read (its span in s); ``progress(name,
        s)`` per measurement, with the seconds since the first. ``bags``: also write each
        run's MCAP and online CSV.
        """
        unknown = [n for n in names if n not in ESTIMATORS]
        if unknown:
            raise GraphlocError(f"unknown estimator(s) {unknown}; choose from "
                                f"{', '.join(ESTIMATORS)}", key="--estimators")
        stream = self.open_stream()
        self.check_gnss_reference(stream.drops)
        measurements = list(stream)
        t0 = measurements[0].t if measurements else 0.0
        if on_read is not None:
            on_read(max(measurements[-1].t - t0, 1e-9) if measurements else 1.0)
        reference, why = self.reference, None
        if reference is None:
            reference, why = default_reference(self.log, stream.withheld, measurements)
        ref = load_reference(reference, self.log, stream.withheld, measurements)
        if out_dir is not None:  # (a reference that cannot be had has failed first)
            self.save_config(out_dir, stream.drops)
        fixes, sensor = gnss_reference(reference)
        body = (_antenna(list(stream.withheld) + measurements, stream, self.config, sensor)
                if fixes is not None else None)
        result = compare(
            measurements,
            {n: (lambda n=n: make_estimator(n, self.config, stream.frames)) for n in names},
            ref, dropout_windows(stream.drops, stream.start_time), out_dir,
            progress=None if progress is None else (lambda n, t: progress(n, t - t0)),
            align=self.align, body_point=body, log_start=stream.start_time, bags=bags,
            horizontal=self.horizontal_for(reference), frames=self.frames,
            stream_report=lambda: stream.report.to_dict(),
        )
        result.reference_spec, result.reference_why = reference, why
        return Outcome(stream, result.runs, result)

    def run(
        self,
        name: str,
        out_dir: str | Path | None = None,
        *,
        bags: bool = True,
        on_start: Callable[[float | None], None] | None = None,
        progress: Callable[[float], None] | None = None,
    ) -> Outcome:
        """What ``graphloc run`` does: one estimator over the log, its files written into
        ``out_dir`` as the states come (the estimator keeps no history, the states are read
        back from the files when first used); ``out_dir=None``: in memory, no files.

        The reference, if any, is read before the run (a bad file or topic fails first) and
        measured by ``Outcome.measure``. ``on_start(span)`` is called when the run starts,
        with the log's span (s; None when the source does not know it); ``progress(s)`` per
        measurement, with the seconds since the log's start. ``bags``: also write the MCAP
        and the online CSV.
        """
        stream = self.open_stream()
        self.check_gnss_reference(stream.drops)
        ref = StreamedReference(self.reference, self.log)  # a file or topic is read now
        if out_dir is not None:
            self.save_config(out_dir, stream.drops)
        streaming = out_dir is not None
        est = make_estimator(name, self.config, stream.frames, keep_history=not streaming)
        t0 = stream.start_time
        if on_start is not None:
            on_start(max(stream.end_time - t0, 1e-9) if stream.end_time else None)
        run = run_estimator(
            ref.watch(stream), est, None if out_dir is None else Path(out_dir),
            progress=None if progress is None else (lambda t: progress(t - t0)),
            frames=self.frames, stream_report=lambda: stream.report.to_dict(),
            keep_states=not streaming, bags=bags,
        )
        return Outcome(stream, {run.name: run}, None, _measure=lambda: ref.measure(
            run, stream, self.config, align=self.align,
            horizontal=self.horizontal_for(self.reference)))


@dataclass
class Outcome:
    """An experiment's runs, the spent stream (its report, withheld fixes, what it could
    not read of a damaged log: ``errors``) and their measurement, a ``ComparisonResult``
    (``measure()``: ``compare`` measured already; ``run``'s is measured when asked)."""

    stream: Stream
    runs: dict[str, RunResult]
    comparison: ComparisonResult | None = None
    _measure: Callable[[], ComparisonResult] | None = field(default=None, repr=False)

    @property
    def run(self) -> RunResult:
        """The run of ``Experiment.run`` (the first, of a comparison)."""
        return next(iter(self.runs.values()))

    def measure(self) -> ComparisonResult:
        """The runs against the reference, in the stream's drop windows (measured once);
        without a reference, a result with no metrics."""
        if self.comparison is None:
            assert self._measure is not None
            self.comparison = self._measure()
        return self.comparison


class StreamedReference:
    """The reference of one run that streams its log instead of holding it: a file or a
    topic is read before the run, so that a bad one fails first; for a GNSS reference the
    fixes are kept as the estimator reads the stream (``watch``; 5 Hz, small next to the
    IMU). ``measure`` then measures the run.
    """

    def __init__(self, spec: str | None, log: str):
        self.spec, self.log = spec, log
        kind, self.sensor = gnss_reference(spec)
        self.gnss = kind is not None
        self.fixes: list[Gnss] = []
        self.trajectory = load_reference(spec, log) if spec and not self.gnss else None

    def watch(self, measurements: Iterable[Measurement]) -> Iterator[Measurement]:
        for m in measurements:
            if self.gnss and isinstance(m, Gnss):
                self.fixes.append(m)
            yield m

    def measure(self, run: RunResult, stream: Any, config: Config, *,
                align: bool = False, horizontal: bool = False) -> ComparisonResult:
        """``run`` (on ``stream``, now spent) against the reference, in the stream's drop
        windows; without a reference, a result with no metrics."""
        reference, body = self.trajectory, None
        if self.gnss:
            # (self.gnss: spec is 'withheld' or 'gnss', with its sensor)
            reference = load_reference(str(self.spec), self.log, stream.withheld, self.fixes)
            body = _antenna(list(stream.withheld) + self.fixes, stream, config, self.sensor)
        result = evaluate_runs({run.name: run}, reference,
                               dropout_windows(stream.drops, stream.start_time), align,
                               body_point=body, horizontal=horizontal)
        result.reference_spec = self.spec
        return result


def _antenna(fixes: Sequence[Measurement], stream: Stream, config: Config,
             sensor: str | None) -> np.ndarray | None:
    """The GNSS reference's point in base_link: the antenna, as the estimators mount it."""
    return gnss_lever_arm(fixes, Mounts(stream.frames, config.frames.base_link_frame),
                          {s.name: s for s in config.sensors}, sensor)
