"""Stream -> estimator -> trajectory and output files, timed, with a progress bar.

This is the whole of ``graphloc run``: every estimator sees the same measurements, and
every estimator writes the same files into the output folder:

    <estimator>.online.tum / .online.csv      the filtered states, written as produced
    <estimator>.smoothed.tum / .smoothed.csv  after the stream, for offline estimators
    <estimator>.mcap (ROS 2 MCAP)             nav_msgs/Odometry on /odometry/filtered
    <estimator>.summary.json                  counts per sensor, drops and why, timing
                                              (``graphloc.timing.Timing.to_dict()``)

The MCAP and the online CSV are the heavy ones (at IMU rate: 35 MB and 13 MB for the KITTI
drive's smoothers against 4 MB of TUM); ``bags=False`` leaves both out, as ``compare`` and
``demo`` do unless asked (``--bags``).
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graphloc.bagwriter import ODOMETRY, BagWriter
from graphloc.estimator import OFFLINE, Estimator
from graphloc.jsonfile import write_json
from graphloc.measurements import Measurement
from graphloc.timing import Timing
from graphloc.trajectory import State, Trajectory, TrajectoryFile, TrajectoryWriter, read_tum

ODOMETRY_TOPIC = "/odometry/filtered"


@dataclass
class RunResult:
    name: str
    online: Trajectory
    smoothed: Trajectory | None
    summary: dict[str, Any]
    timing: Timing  # time inside the estimator, log covered, latency per state returned
    files: dict[str, str] = field(default_factory=dict)

    @property
    def final(self) -> Trajectory:
        """The best trajectory this estimator has: smoothed if it has one."""
        return self.smoothed if self.smoothed is not None else self.online

    @property
    def real_time_factor(self) -> float | None:
        """Log seconds per estimator second; None when no time was spent (an empty log)."""
        return self.timing.real_time_factor


class _Outputs:
    """The files one estimator writes while it runs; each state is written as it arrives."""

    def __init__(self, out_dir: Path, name: str, frames: tuple[str, str], bags: bool = True):
        out_dir.mkdir(parents=True, exist_ok=True)
        self.dir, self.name, self.frames = out_dir, name, frames
        self.files = {"online_tum": str(out_dir / f"{name}.online.tum")}
        # A re-run replaces its own outputs: a heavy file left out this time goes too, or
        # it would sit beside the new run's files as if it were one of them.
        for stale in (out_dir / f"{name}.online.csv", out_dir / f"{name}.mcap"):
            stale.unlink(missing_ok=True)
        if bags:
            self.files["online_csv"] = str(out_dir / f"{name}.online.csv")
        self.online = TrajectoryWriter(Path(self.files["online_tum"]),
                                       Path(self.files["online_csv"]) if bags else None)
        self.bag: BagWriter | None = None
        if bags:  # a single MCAP file: Foxglove opens it, `ros2 bag play` plays it for RViz
            self.files["bag"] = str(out_dir / f"{name}.mcap")
            self.bag = BagWriter(self.files["bag"], "mcap")
        self.smoothed: TrajectoryWriter | None = None  # opened by the first streamed state

    def _open_smoothed(self) -> TrajectoryWriter:
        if self.smoothed is None:
            tum = self.dir / f"{self.name}.smoothed.tum"
            csv = self.dir / f"{self.name}.smoothed.csv"
            self.files.update(smoothed_tum=str(tum), smoothed_csv=str(csv))
            self.smoothed = TrajectoryWriter(tum, csv)
        return self.smoothed

    def write_smoothed(self, state: State) -> None:
        """A smoothed state as the estimator produces it (fixed-lag, streaming)."""
        self._open_smoothed().write(state)

    def write(self, state: State) -> None:
        self.online.write(state)
        if self.bag is not None:
            msg = self.bag.msg.odometry_from_state(state, *self.frames)
            self.bag.write(ODOMETRY_TOPIC, ODOMETRY, msg, state.t)

    def read_back_online(self) -> Trajectory:
        """The online states from disk, read when first used: the CSV (with variances) or,
        without it, the TUM file (no covariances)."""
        if "online_csv" in self.files:
            return TrajectoryFile(self.files["online_csv"])
        return _TumFile(self.files["online_tum"])

    def close(self, smoothed: Trajectory | None, summary: dict[str, Any]) -> None:
        self.online.close()
        if self.bag is not None:
            self.bag.close()
        if self.smoothed is None and smoothed is not None:  # not streamed: written now
            w = self._open_smoothed()
            for i in range(len(smoothed)):
                w.write(smoothed.state(i))
        if self.smoothed is not None:
            self.smoothed.close()
        path = self.dir / f"{self.name}.summary.json"
        self.files["summary"] = str(path)
        write_json(path, summary)


class _TumFile(TrajectoryFile):
    """A TUM file read when first used (TrajectoryFile reads a CSV)."""

    __slots__ = ()

    def __getattr__(self, name: str) -> object:
        if name not in Trajectory.__slots__:
            raise AttributeError(name)
        loaded = read_tum(self.path)
        for f in Trajectory.__slots__:
            object.__setattr__(self, f, getattr(loaded, f))
        return getattr(self, name)


def run_estimator(
    measurements: Iterable[Measurement],
    estimator: Estimator,
    out_dir: Path | None = None,
    progress: Callable[[float], None] | None = None,
    frames: tuple[str, str] = ("odom", "base_link"),
    stream_report: Callable[[], dict[str, Any]] | None = None,
    keep_states: bool = True,
    bags: bool = True,
) -> RunResult:
    """Feed every measurement to ``estimator``; collect (and write) what it produces.

    ``progress`` is called with the stamp of each measurement; ``frames`` are the
    (world, base_link) frame names of the output odometry; ``stream_report`` returns the
    stream's counts (read, passed, dropped and why), asked for once the stream is spent.
    ``keep_states=False`` keeps no online state in memory (a long log: they come at IMU
    rate); the result's ``online`` is then the online CSV, read back when first used, and
    a fixed-lag smoother's smoothed states are written as they leave its window (the
    result's ``smoothed`` is then the smoothed CSV). ``bags=False`` writes no MCAP and no
    online CSV (then ``keep_states=False`` reads the online states back from the TUM file).
    """
    if not keep_states and out_dir is None:
        raise ValueError("keep_states=False needs out_dir: the states are read back from it")
    outputs = (_Outputs(out_dir, estimator.name, frames, bags) if out_dir is not None
               else None)
    states: list[State] = []
    produced = 0
    latencies = array("d")  # 8 bytes per update (a list holds a 24-byte float object each)
    streamed = (not keep_states and outputs is not None
                and hasattr(estimator, "stream_smoothed")
                and estimator.stream_smoothed(outputs.write_smoothed))
    t_first = t_last = None
    last: State | None = None  # the newest online state
    busy = 0.0
    try:
        for m in measurements:
            if t_first is None:
                t_first = m.t
            t_last = m.t if t_last is None else max(t_last, m.t)
            start = time.perf_counter()
            state = estimator.process(m)
            elapsed = time.perf_counter() - start
            busy += elapsed
            if state is not None:
                last = state
                latencies.append(elapsed)
                produced += 1
                if keep_states:
                    states.append(state)
                if outputs:
                    outputs.write(state)
            if progress is not None:
                progress(m.t)
        start = time.perf_counter()
        final = estimator.finish()
        finish_time = time.perf_counter() - start
        busy += finish_time
    except BaseException:
        if outputs:  # what was written so far stays complete and readable
            outputs.close(None, {"estimator": estimator.name, "error": "run interrupted"})
        raise
    smoothed = final if estimator.name in OFFLINE else None
    written = outputs.smoothed if streamed else None  # type: ignore[union-attr]
    if written is not None:  # on disk already; read back when first used
        smoothed = TrajectoryFile(outputs.files["smoothed_csv"])  # type: ignore[union-attr]
    # The best trajectory's last position (smoothed if any), without reading a file back.
    final_position = last.position if last is not None else None
    if written is not None:
        final_position = written.last.position  # type: ignore[union-attr]
    elif smoothed is not None and len(smoothed):
        final_position = smoothed.position[-1]
    duration = 0.0 if t_first is None or t_last is None else float(t_last - t_first)
    timing = Timing.of(latencies, busy, duration, finish_time)
    summary: dict[str, Any] = {
        "estimator": estimator.name,
        "log_duration_s": duration,  # the log's, not the machine's (also in "timing")
        "online_states": produced,
        "smoothed_states": (written.count if written is not None
                            else None if smoothed is None else len(smoothed)),
        "timing": timing.to_dict(),
        "final_position": None if final_position is None else final_position.tolist(),
        "stream": stream_report() if stream_report else {},
        "estimator_summary": estimator.summary(),
    }
    result = RunResult(
        name=estimator.name,
        online=(Trajectory.from_states(states) if keep_states
                else outputs.read_back_online()),  # type: ignore[union-attr]
        smoothed=smoothed,
        summary=summary,
        timing=timing,
    )
    if outputs:
        outputs.close(smoothed, summary)
        result.files = outputs.files
    return result


def run_many(
    measurements: Sequence[Measurement],
    estimators: Iterable[Estimator],
    out_dir: Path | None = None,
    **kwargs: Any,
) -> list[RunResult]:
    """The same measurements through several estimators, one after the other."""
    return [run_estimator(measurements, e, out_dir, **kwargs) for e in estimators]
