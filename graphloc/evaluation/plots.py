"""Comparison figures as PNG files (matplotlib's object API: no pyplot, no global backend).

- ``plot_trajectories``: every trajectory over the reference in the world (ENU) plane, with
  the reference's points inside dropout windows highlighted.
- ``plot_errors``: horizontal position error over time per estimator, dropout windows
  shaded, against each estimator's own 3-sigma bound ``3 sqrt(var_x + var_y)`` (3 DRMS).
- ``plot_ate_bars``: ATE RMSE per trajectory, overall and inside / outside the dropouts.
- ``plot_consistency``: one estimator's error on x, y and z over time inside its own +/- 3
  sigma envelope, a column per trajectory kind; the stamps outside it marked, each panel
  titled with the fraction inside (red when under 95 %, ideal 99.7 %).

A ``Figure`` made without pyplot renders with Agg when saved as PNG, and is not kept alive
by a global figure manager: nothing to close, safe inside a long CLI run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from graphloc.evaluation.metrics import ErrorSeries, Metrics, Window, inside_sigma, window_masks
from graphloc.trajectory import Trajectory

WINDOW_STYLE = {"color": "tab:red", "alpha": 0.12, "lw": 0}


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _xy_with_breaks(traj: Trajectory, max_gap: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """x and y with a NaN in each time gap longer than ``max_gap``: no line across a gap."""
    xy = traj.position[:, :2]
    gaps = np.flatnonzero(np.diff(traj.t) > max_gap) + 1
    xy = np.insert(xy, gaps, np.nan, axis=0)
    return xy[:, 0], xy[:, 1]


def _shade_windows(ax, windows: Sequence[Window], t0: float) -> None:
    for i, (start, end) in enumerate(windows):
        ax.axvspan(start - t0, end - t0, label="dropout" if i == 0 else None, **WINDOW_STYLE)


def plot_trajectories(
    path: str | Path,
    trajectories: Mapping[str, Trajectory],
    reference: Trajectory | None = None,
    windows: Sequence[Window] = (),
    title: str = "Trajectories",
) -> Path:
    """x (east) against y (north) of each trajectory, the reference underneath."""
    fig = Figure(figsize=(8, 7), layout="constrained")
    ax = fig.add_subplot()
    if reference is not None and len(reference):
        ax.plot(*reference.position[:, :2].T, color="0.2", lw=2.5, alpha=0.35, label="reference")
        if windows:
            inside = np.any(window_masks(reference.t, windows), axis=0)
            if np.any(inside):
                x, y = reference.position[inside, :2].T
                ax.scatter(
                    x, y, s=14, color="tab:red", zorder=5,
                    label="reference in dropout",
                )
    for color, (label, traj) in zip(_colors(len(trajectories)), trajectories.items(), strict=True):
        if not len(traj):
            continue
        ax.plot(*_xy_with_breaks(traj), color=color, lw=1.2, label=label)
        if windows and reference is None:  # no reference: mark the estimate's own stretch
            inside = np.any(window_masks(traj.t, windows), axis=0)
            ax.plot(*traj.position[inside, :2].T, ".", ms=3, color="tab:red")
        ax.plot(*traj.position[0, :2], "o", color=color, ms=5)
    ax.set_xlabel("x / east (m)")
    ax.set_ylabel("y / north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title)
    return _save(fig, path)


def plot_errors(
    path: str | Path,
    series: Mapping[str, Mapping[str, ErrorSeries]],
    windows: Sequence[Window] = (),
    t0: float | None = None,
) -> Path:
    """Horizontal error over time: one panel per estimator, one line per trajectory kind.

    ``series`` maps estimator -> {"online": ErrorSeries, "smoothed": ErrorSeries}. The shaded
    band under each line is [0, 3 sqrt(var_x + var_y)] from that trajectory's covariance: a
    consistent estimator's horizontal error stays inside it.
    """
    n = max(len(series), 1)
    fig = Figure(figsize=(10, 2.4 * n + 0.6), layout="constrained")
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    if t0 is None:
        starts = [s.t[0] for kinds in series.values() for s in kinds.values() if len(s.t)]
        t0 = min(starts) if starts else 0.0
    for ax, (name, kinds) in zip(axes, series.items(), strict=False):
        _shade_windows(ax, windows, t0)
        norms = []
        for (kind, s), style in zip(kinds.items(), ("-", "--", ":"), strict=False):
            color = "tab:blue" if kind == "online" else "tab:orange"
            t = s.t - t0
            e = np.linalg.norm(s.error[:, :2], axis=1)
            norms.append(e)
            ax.plot(t, e, style, color=color, lw=1.1, label=f"{kind} |e_xy|")
            if s.covariance is not None:
                bound = 3 * np.sqrt(np.clip(s.covariance[:, 0, 0] + s.covariance[:, 1, 1], 0, None))
                ax.fill_between(t, 0, bound, color=color, alpha=0.15, lw=0,
                                label=f"{kind} 3 sqrt(var_x+var_y)")
        e = np.concatenate(norms)
        e = e[np.isfinite(e) & (e > 0)]
        if e.size and e.max() > 20 * np.median(e):
            # Errors from centimetres to kilometres (an outage): a log axis shows both.
            ax.set_yscale("log")
            ax.set_ylim(max(e.min(), 1e-3 * e.max()) / 2, 2 * e.max())
        elif e.size:
            ax.set_ylim(0, 1.4 * e.max())  # the errors decide the scale, not a wide band
        ax.set_ylabel(f"{name}\nhoriz. error (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize="x-small", ncols=3)
    axes[-1].set_xlabel(f"time since {t0:.3f} (s)")
    fig.suptitle("Horizontal position error against each estimator's own 3-sigma (3 DRMS)")
    return _save(fig, path)


AXES = ("x", "y", "z")
INSIDE_3SIGMA = 0.9973  # a Gaussian error's chance to lie within 3 sigma on one axis
INSIDE_WARN = 0.95  # under this the panel's title is red: the band plainly does not hold


def plot_consistency(
    path: str | Path,
    name: str,
    kinds: Mapping[str, ErrorSeries],
    windows: Sequence[Window] = (),
    t0: float | None = None,
    horizontal: bool = False,
) -> Path:
    """Error per axis against the estimate's own +/- 3 sigma, one estimator per figure.

    Rows x, y, z; a column per trajectory kind (``kinds``: "online", "smoothed"): the
    band is each axis's 3 sqrt(var) from the trajectory's covariance, the line its error,
    red dots the stamps where the error leaves the band. ``horizontal``: the comparison's
    figures are in x-y as well (the height not estimated in two_d_mode, or a GNSS
    reference's the least accurate axis); the height's row is drawn all the same, labelled
    so, as it is what a 3-D NEES measures.
    """
    kinds = {k: s for k, s in kinds.items() if len(s.t)}
    cols = max(len(kinds), 1)
    fig = Figure(figsize=(5.2 * cols + 0.8, 7.2), layout="constrained")
    axes = fig.subplots(3, cols, sharex=True, squeeze=False)
    if t0 is None:
        t0 = min((s.t[0] for s in kinds.values()), default=0.0)
    for col, (kind, s) in enumerate(kinds.items()):
        t = s.t - t0
        frac = inside_sigma(s)
        sigma = (None if s.covariance is None
                 else np.sqrt(np.clip(np.diagonal(s.covariance, axis1=1, axis2=2), 0, None)))
        for row, axis in enumerate(AXES):
            ax = axes[row, col]
            _shade_windows(ax, windows, t0)
            e = s.error[:, row]
            scale = np.nanmax(np.abs(e)) if e.size else 1.0
            title = f"{kind}, {axis}"
            if sigma is not None:
                bound = 3 * sigma[:, row]
                ax.fill_between(t, -bound, bound, color="tab:blue", alpha=0.18, lw=0,
                                label="+/- 3 sigma")
                out = np.abs(e) > bound
                ax.plot(t[out], e[out], ".", ms=2.5, color="tab:red", label="outside")
                # The errors set the scale, unless the band is the wider: then a band far
                # wider than its errors (too cautious) shows as such.
                scale = max(scale, float(np.nanmedian(bound)))
                share = math.nan if frac is None else float(frac[row])  # inside 3 sigma
                ok = math.isfinite(share)
                title += (f": {100 * share:.1f} % inside (ideal {100 * INSIDE_3SIGMA:.1f})"
                          if ok else ": no variance")
                color = "tab:red" if ok and share < INSIDE_WARN else "black"
            else:
                title, color = title + ": no covariance", "black"
            ax.plot(t, e, color="0.15", lw=0.8, label="error")
            if horizontal and axis == "z":
                title += " (left out of the x-y figures)"
            if np.isfinite(scale) and scale > 0:
                ax.set_ylim(-1.25 * scale, 1.25 * scale)
            ax.set_title(title, fontsize="small", color=color)
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"{axis} error (m)")
        axes[0, col].legend(loc="upper left", fontsize="x-small", ncols=3)
        axes[-1, col].set_xlabel(f"time since {t0:.3f} (s)")
    fig.suptitle(f"{name}: position error (estimate - reference) against its own +/- 3 sigma")
    return _save(fig, path)


def plot_ate_bars(path: str | Path, metrics: Mapping[str, Metrics]) -> Path:
    """ATE RMSE per trajectory: overall, inside the dropouts, outside them."""
    labels = list(metrics)
    groups = {"all": [m.ate["rmse"] for m in metrics.values()]}
    if any(m.dropouts["windows"] for m in metrics.values()):
        for key, name in (("inside", "in dropouts"), ("outside", "outside dropouts")):
            groups[name] = [
                np.nan if m.dropouts[key] is None else m.dropouts[key]["rmse"]
                for m in metrics.values()
            ]
    fig = Figure(figsize=(max(6, 1.1 * len(labels) + 2), 4.5), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(len(labels))
    width = 0.8 / len(groups)
    for i, (name, values) in enumerate(groups.items()):
        bars = ax.bar(x + (i - (len(groups) - 1) / 2) * width, values, width, label=name)
        ax.bar_label(bars, fmt="%.2f", fontsize="x-small", padding=1)
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.set_ylabel("ATE RMSE (m)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title("Absolute trajectory error (translation)")
    return _save(fig, path)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
