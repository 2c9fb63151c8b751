"""What a replay of a comparison draws, apart from the drawing (``animate``).

``Replay``: per trajectory of the comparison ("isam2", "isam2 (smoothed)") its states at
10 Hz with their horizontal covariance, and its horizontal error against the reference;
the reference; the dropout windows; the log's start. ``compare`` saves it as
``replay.npz`` beside the report, so ``graphloc animate DIR`` needs nothing else (the TUM
files have no covariance, and the online CSV that has is opt-in). The maths of the picture
(which state is shown at a time, the 3-sigma ellipse, the frame times) lives here too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.errors import ConfigError, LogError
from graphloc.evaluation.metrics import Window

REPLAY_RATE = 10.0  # Hz kept per trajectory: a frame at 10x and 25 fps spans 0.4 s of log
MAX_HOLD = 2.0  # s: a marker whose newest state is older than this is hidden (no estimate)
MIN_HALF_VIEW = 25.0  # m: the close-up's smallest half-height
SPAN_MARGIN = 30.0  # s before and after the dropouts: the default span of a replay


@dataclass
class Track:
    """One estimated trajectory, as the replay draws it."""

    label: str
    t: np.ndarray  # (N,) s, absolute stamps
    xy: np.ndarray  # (N, 2) m, world frame
    cov_xy: np.ndarray | None  # (N, 2, 2) m^2, the horizontal block of the pose covariance
    err_t: np.ndarray  # (M,) s: stamps at which it was measured against the reference
    err: np.ndarray  # (M,) m: horizontal error there

    def index_at(self, t: float) -> int | None:
        """The newest state at or before ``t``: what the estimator had said by then."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        if i < 0 or t - self.t[i] > MAX_HOLD:
            return None
        return i


@dataclass
class Replay:
    tracks: list[Track]
    reference: np.ndarray | None  # (K, 3): t, x, y
    windows: list[Window]  # absolute (start, end) stamps
    t0: float  # s: the log's start; times on screen and spans count from it

    def time_range(self) -> tuple[float, float]:
        stamps = [tr.t[[0, -1]] for tr in self.tracks if len(tr.t)]
        if not stamps:
            raise LogError("the replay has no estimated state to draw")
        both = np.concatenate(stamps)
        return float(both.min()), float(both.max())

    def default_span(self) -> tuple[float, float]:
        """The dropouts with SPAN_MARGIN either side (where the estimators differ), or
        everything when nothing was dropped; absolute stamps."""
        start, end = self.time_range()
        if self.windows:
            start = max(start, min(a for a, _ in self.windows) - SPAN_MARGIN)
            end = min(end, max(b for _, b in self.windows) + SPAN_MARGIN)
        return start, end

    def save(self, path: str | Path) -> Path:
        arrays: dict[str, Any] = {
            "labels": np.array([tr.label for tr in self.tracks]),
            "windows": np.array(self.windows, dtype=float).reshape(-1, 2),
            "log_start": np.array(self.t0),
        }
        if self.reference is not None:
            arrays["reference"] = self.reference
        for i, tr in enumerate(self.tracks):
            key = f"track{i}"  # track{i}.t, .xy, .cov, .err_t, .err
            arrays[f"{key}.t"], arrays[f"{key}.xy"] = tr.t, tr.xy
            arrays[f"{key}.err_t"], arrays[f"{key}.err"] = tr.err_t, tr.err.astype(np.float32)
            if tr.cov_xy is not None:
                arrays[f"{key}.cov"] = tr.cov_xy.astype(np.float32)
        path = Path(path)
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Replay:
        path = Path(path)
        if not path.is_file():
            raise LogError("no replay data here: a folder written by `graphloc compare` has "
                           "it", path)
        try:
            with np.load(path, allow_pickle=False) as z:
                tracks = [
                    Track(str(label), z[f"track{i}.t"], z[f"track{i}.xy"],
                          z[f"track{i}.cov"].astype(float) if f"track{i}.cov" in z else None,
                          z[f"track{i}.err_t"], z[f"track{i}.err"].astype(float))
                    for i, label in enumerate(z["labels"])
                ]
                reference = z["reference"] if "reference" in z else None
                windows = [(float(a), float(b)) for a, b in z["windows"]]
                return cls(tracks, reference, windows, float(z["log_start"]))
        except (OSError, ValueError, KeyError) as exc:
            raise LogError(f"cannot read the replay data: {exc}", path) from None


def decimate(t: np.ndarray, period: float) -> np.ndarray:
    """Indices of the first state in each ``period``-long bin, and of the last state: real
    states kept (none interpolated), at most one per period."""
    if not len(t):
        return np.zeros(0, dtype=int)
    bins = np.floor((t - t[0]) / period)
    idx = np.flatnonzero(np.r_[True, np.diff(bins) > 0])
    return idx if idx[-1] == len(t) - 1 else np.r_[idx, len(t) - 1]


def replay_from_comparison(result: Any, log_start: float | None = None,
                           rate: float = REPLAY_RATE) -> Replay:
    """A ``ComparisonResult`` as a Replay (``log_start``: the log's first stamp; else the
    result's t0)."""
    tracks = []
    for e in result.evaluated:
        traj = e.trajectory
        keep = decimate(np.asarray(traj.t, float), 1.0 / rate)
        cov = traj.pose_covariance
        series = e.metrics.series if e.metrics is not None else None
        tracks.append(Track(
            e.label, traj.t[keep], traj.position[keep, :2],
            None if cov is None else cov[keep, :2, :2],
            np.zeros(0) if series is None else series.t,
            np.zeros(0) if series is None else np.linalg.norm(series.error[:, :2], axis=1),
        ))
    ref = result.reference
    reference = (np.column_stack([ref.t, ref.position[:, :2]])
                 if ref is not None and len(ref) else None)
    return Replay(tracks, reference, list(result.windows),
                  result.t0 if log_start is None else log_start)


def ellipse_3sigma(cov_xy: np.ndarray) -> tuple[float, float, float]:
    """Width and height (m) and angle (degrees from x, counter-clockwise) of the 3-sigma
    ellipse of a 2x2 position covariance: full axes 2 * 3 sqrt(eigenvalue)."""
    values, vectors = np.linalg.eigh(cov_xy)  # ascending: the major axis is the last
    major = vectors[:, 1]
    width, height = 6.0 * np.sqrt(np.clip(values[::-1], 0.0, None))
    return float(width), float(height), float(np.degrees(np.arctan2(major[1], major[0])))


def frame_times(span: tuple[float, float], speedup: float, fps: float) -> np.ndarray:
    """Log times of the frames: from the span's start, ``speedup / fps`` s of log apart,
    the last one not after the span's end."""
    dt = speedup / fps
    n = int(np.floor((span[1] - span[0]) / dt + 1e-9)) + 1
    return span[0] + dt * np.arange(max(n, 1))


def parse_span(text: str, t0: float) -> tuple[float, float]:
    """``START-END`` in s from the log's start (as --drop counts) -> absolute stamps."""
    try:
        a, b = (float(v) for v in text.split("-", 1))
    except ValueError:
        raise ConfigError(f"'{text}' is not START-END in seconds", key="--span") from None
    if not b > a >= 0:
        raise ConfigError(f"'{text}': END must be after START, both >= 0", key="--span")
    return t0 + a, t0 + b


def nice_length(approx: float) -> float:
    """The 1, 2 or 5 x 10^k at or below ``approx`` (> 0): a scale bar's length."""
    k = np.floor(np.log10(approx))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= approx:
            return float(m * 10**k)
    return float(10**k)
