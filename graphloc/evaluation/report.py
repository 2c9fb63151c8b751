"""The comparison written out: report.md, metrics.json, the plots, and the trajectories.

Files in the output folder:

    report.md                      tables (accuracy, dropouts, consistency, run time), plots
    metrics.json                   every figure of the report, and each run's summary
    trajectories.png, errors.png, ate.png
    consistency_<estimator>.png    its error per axis against its own +/- 3 sigma
    <estimator>.online.tum         as ``graphloc run`` names them (written by the pipeline
    <estimator>.smoothed.tum       when it ran with this folder; here otherwise)
    reference.tum                  the reference (identity orientation where it has none)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.diagnostics import NisStats, sensor_innovations
from graphloc.evaluation import plots
from graphloc.evaluation.metrics import Metrics, has_orientation, mean_band
from graphloc.evaluation.result import ComparisonResult
from graphloc.jsonfile import write_json
from graphloc.sources.checks import input_notes
from graphloc.trajectory import Trajectory, write_tum


def write_report(result: ComparisonResult, out_dir: str | Path) -> dict[str, str]:
    """Write everything into ``out_dir``; returns the files written (also in result.files)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = write_trajectories(result, out)

    named = {e.label: e.trajectory for e in result.evaluated if len(e.trajectory)}
    files["trajectories_png"] = str(
        plots.plot_trajectories(out / "trajectories.png", named, result.reference, result.windows)
    )
    measured = result.metrics()
    if measured:
        series: dict[str, dict] = {}
        for e in result.evaluated:
            if e.metrics is not None:
                series.setdefault(e.estimator, {})[e.kind] = e.metrics.series
        files["errors_png"] = str(
            plots.plot_errors(out / "errors.png", series, result.windows, result.t0)
        )
        files["ate_png"] = str(plots.plot_ate_bars(out / "ate.png", measured))
        for name, kinds in series.items():
            files[f"consistency_{name}_png"] = str(plots.plot_consistency(
                out / f"consistency_{name}.png", name, kinds, result.windows, result.t0,
                result.horizontal))

    files["metrics_json"] = str(out / "metrics.json")
    files["report_md"] = str(out / "report.md")
    result.files.update(files)
    doc = metrics_document(result)
    write_json(out / "metrics.json", doc)
    (out / "report.md").write_text(markdown(result))
    return files


def write_trajectories(result: ComparisonResult, out: Path) -> dict[str, str]:
    """TUM files of each run not already written into ``out``, and of the reference."""
    files: dict[str, str] = {}
    for name, run in result.runs.items():
        for kind, traj in (("online", run.online), ("smoothed", run.smoothed)):
            if traj is None:
                continue
            path = out / f"{name}.{kind}.tum"
            if run.files.get(f"{kind}_tum") != str(path):
                write_tum(path, traj)
            files[f"{name}.{kind}"] = str(path)
    if result.reference is not None and len(result.reference):
        ref = result.reference
        if not has_orientation(ref):  # evo reads no NaN; translation metrics ignore it
            q = np.tile([0.0, 0.0, 0.0, 1.0], (len(ref), 1))
            ref = Trajectory(ref.t, ref.position, q, ref.linear_velocity, ref.angular_velocity)
        write_tum(out / "reference.tum", ref)
        files["reference"] = str(out / "reference.tum")
    return files


def metrics_document(result: ComparisonResult) -> dict[str, Any]:
    """The content of metrics.json."""
    ref = result.reference
    return {
        "reference": None
        if ref is None
        else {
            "poses": len(ref),
            "has_orientation": has_orientation(ref),
            "start": float(ref.t[0]) if len(ref) else None,
            "end": float(ref.t[-1]) if len(ref) else None,
        },
        "windows": [list(w) for w in result.windows],
        "alignment": "se3" if result.align else "none",
        "t0": result.t0,
        "trajectories": {
            e.label: {
                "estimator": e.estimator,
                "kind": e.kind,
                "states": len(e.trajectory),
                "metrics": None if e.metrics is None else e.metrics.to_dict(),
                "error": e.error,
            }
            for e in result.evaluated
        },
        "runs": {
            name: {
                "timing": run.timing.to_dict(),
                "summary": run.summary,
            }
            for name, run in result.runs.items()
        },
        "files": result.files,
    }


# --- Markdown ----------------------------------------------------------------------------


def _rpe_pct(rpe: dict[str, float] | None) -> float | None:
    """An RPE entry's mean error in percent of the distance, None where there was none."""
    return None if rpe is None else rpe["mean_pct"]


def _f(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _accuracy_table(measured: dict[str, Metrics]) -> str:
    deltas = list(next(iter(measured.values())).rpe)
    header = ["trajectory", "matched", "ATE RMSE (m)", "mean", "median", "max", "std",
              "final drift (m)"] + [f"RPE {d} (%)" for d in deltas]
    rows = []
    for label, m in measured.items():
        a = m.ate
        rows.append(
            [label, str(m.matched)]
            + [_f(a[k]) for k in ("rmse", "mean", "median", "max", "std")]
            + [_f(m.final_drift)]
            + [_f(_rpe_pct(m.rpe[d]), 2) for d in deltas]
        )
    return _table(header, rows)


def _dropout_table(measured: dict[str, Metrics], t0: float) -> str:
    windows = next(iter(measured.values())).dropouts["windows"]
    header = ["trajectory", "outside: RMSE (m)", "inside: RMSE (m)"] + [
        f"window {i + 1} [{w['start'] - t0:.1f}, {w['end'] - t0:.1f}] s: RMSE / max / end (m)"
        for i, w in enumerate(windows)
    ]
    rows = []
    for label, m in measured.items():
        d = m.dropouts
        row = [label, _f(d["outside"] and d["outside"]["rmse"]),
               _f(d["inside"] and d["inside"]["rmse"])]
        for w in d["windows"]:
            a = w["ate"]
            row.append("–" if a is None else f"{_f(a['rmse'])} / {_f(a['max'])} / {_f(a['final'])}")
        rows.append(row)
    return _table(header, rows)


def _horizontal_table(measured: dict[str, Metrics]) -> str:
    deltas = list(next(iter(measured.values())).rpe_xy or {})
    header = ["trajectory", "ATE xy RMSE (m)", "mean", "max", "ATE xyz RMSE (m)",
              "final drift xy (m)"] + [f"RPE xy {d} (%)" for d in deltas]
    rows = []
    for label, m in measured.items():
        a, rpe = m.ate_xy or {}, m.rpe_xy or {}
        rows.append(
            [label] + [_f(a.get(k)) for k in ("rmse", "mean", "max")]
            + [_f(m.ate["rmse"]), _f(m.final_drift_xy)]
            + [_f(_rpe_pct(rpe.get(d)), 2) for d in deltas]
        )
    return _table(header, rows)


def _band(lo: float, hi: float) -> str:
    return f"[{_f(lo, 2)}, {_f(hi, 2)}]"


def _nees_cells(n: dict | None) -> list[str]:
    """mean, its 95% band, in band?, fraction of stamps inside the one-stamp bound."""
    if not n or not n.get("count"):
        return ["–"] * 4
    lo, hi = n["band_95"]
    return [_f(n["mean"], 2), _band(lo, hi), "yes" if n["mean_in_band"] else "**no**",
            _f(n["in_95"], 3)]


def _consistency_table(measured: dict[str, Metrics]) -> str:
    header = ["trajectory", "stamps", "NEES xyz mean (ideal 3)", "95% band of the mean",
              "mean in band", "in 95% bound (ideal 0.95)", "NEES xy mean (ideal 2)",
              "95% band of the mean", "mean in band", "in 95% bound (ideal 0.95)"]
    rows = []
    for label, m in measured.items():
        count = (m.nees or {}).get("count")
        rows.append([label, "–" if not count else str(count)]
                    + _nees_cells(m.nees) + _nees_cells(m.nees_xy))
    return _table(header, rows)


def _nis_rows(result: ComparisonResult) -> list[list[str]]:
    """estimator, sensor, fixes, NIS mean, dof, band, in band, in bound, tune hint."""
    rows = []
    for name, run in result.runs.items():
        est = run.summary.get("estimator_summary") or {}
        for sensor, d in sensor_innovations(est).items():
            st = NisStats.from_dict(d)
            if not st.count or not st.dof:
                continue
            lo, hi = mean_band(st.dof, st.count)
            rows.append([name, sensor, str(st.count), _f(st.mean, 2), str(st.dof),
                         _band(lo, hi), "yes" if lo <= st.mean <= hi else "**no**",
                         _f(d.get("in_95"), 3), st.tune() or "–"])
    return rows


def _nis_table(rows: list[list[str]]) -> str:
    return _table(["estimator", "sensor", "fixes", "NIS mean", "expected (dof)",
                   "95% band of the mean", "mean in band", "in 95% bound (ideal 0.95)",
                   "tune"], rows)


def _timing_table(result: ComparisonResult) -> str:
    header = ["estimator", "real-time factor", "wall time (s)", "latency p50 (ms)",
              "latency p99 (ms)", "online states", "smoothed states"]
    rows = []
    for name, run in result.runs.items():
        t = run.timing
        rows.append([
            name, _f(t.real_time_factor, 1), _f(t.wall_time_s, 2),
            _f(t.latency.p50_ms, 3), _f(t.latency.p99_ms, 3), str(len(run.online)),
            "–" if run.smoothed is None else str(len(run.smoothed)),
        ])
    return _table(header, rows)


def _input_notes(result: ComparisonResult) -> list[str]:
    """What the stream did not pass on (besides the dropout windows), and why: the same for
    every run, which all read one stream."""
    stream: dict[str, Any] = next((r.summary["stream"] for r in result.runs.values()
                   if r.summary.get("stream")), {})
    return [f"- {line}\n" for line in input_notes(stream)]


def _alignment_section(result: ComparisonResult) -> list[str]:
    """Each run's estimated offsets (a yaw source's reference to ENU) and the warnings
    the estimators raised (the fixes' NIS is in the consistency section)."""
    rows: list[list[str]] = []
    notes: list[str] = []
    for name, run in result.runs.items():
        est = run.summary.get("estimator_summary", {})
        for sensor, a in est.get("alignment", {}).items():
            if "yaw_offset_deg" in a:
                pos, sig = a.get("position_offset_m"), a.get("position_offset_sigma_m")
                rows.append([name, sensor, _f(a["yaw_offset_deg"], 2),
                             _f(a.get("yaw_offset_sigma_deg"), 2),
                             "-" if pos is None else f"{pos[0]:.2f}, {pos[1]:.2f}",
                             "-" if sig is None else f"{sig[0]:.2f}, {sig[1]:.2f}"])
        notes.extend(f"- {name}: **{w}**" for w in est.get("warnings", []))
    if not rows and not notes:
        return []
    parts = ["\n## Alignment and warnings\n"]
    if rows:
        parts.append("Offsets of each source's reference to ENU estimated at the end of "
                     "each run (ENU yaw = source yaw + offset; a pose or odometry source's "
                     "origin in ENU, graph only); the history is in each run's "
                     "summary.json.\n")
        parts.append(_table(["estimator", "sensor", "yaw offset (deg)", "sigma (deg)",
                             "position offset (m)", "sigma (m)"], rows))
    if notes:
        parts.append("\n" + "\n".join(notes) + "\n")
    return parts


def markdown(result: ComparisonResult) -> str:
    """report.md: what was compared, the tables, the plots."""
    measured = result.metrics()
    parts = ["# graphloc comparison\n"]
    ref = result.reference
    if ref is None or not len(ref):
        parts.append("No reference trajectory: accuracy metrics are not available.\n")
    else:
        what = "poses" if has_orientation(ref) else "positions only (translation metrics)"
        parts.append(
            f"Reference: {len(ref)} {what}, {ref.t[-1] - ref.t[0]:.1f} s. Alignment: "
            f"{'SE(3) Umeyama' if result.align else 'none'}. The estimates are interpolated at "
            "the reference stamps. Times count from "
            f"{result.t0:.3f} s.\n"
        )
    if result.windows:
        t0 = result.t0
        spans = ", ".join(f"[{a - t0:.1f}, {b - t0:.1f}] s" for a, b in result.windows)
        parts.append(f"Dropout windows: {spans}.\n")
    parts.extend(_input_notes(result))
    for e in result.evaluated:
        if e.error:
            parts.append(f"- {e.label}: not measured: {e.error}\n")
    if measured:
        parts.append("## Accuracy\n")
        parts.append(
            "ATE: absolute translation error (evo APE, translation part). RPE: relative "
            "translation error over segments of the reference path, in % of their length.\n"
        )
        parts.append(_accuracy_table(measured))
        if any(m.horizontal for m in measured.values()):
            parts.append("\n### In the horizontal plane (x, y)\n")
            parts.append(
                "The height is not estimated (two_d_mode), the reference is GNSS fixes (whose "
                "height is their least accurate axis) or x-y was asked for: ATE and RPE of "
                "the trajectories projected onto the x-y plane (evo's projection: z = 0, "
                "yaw only), the 3-D ATE beside them.\n")
            parts.append(_horizontal_table(measured))
        if result.windows:
            parts.append("\n## Dropouts\n")
            parts.append(_dropout_table(measured, result.t0))
    nis = _nis_rows(result)
    if measured or nis:
        parts.append("\n## Consistency\n")
    if measured:
        parts.append(
            "NEES of the position against the estimate's covariance (plus the reference's, "
            "if it has one), over x y z (3 dof) and over x y (the 2x2 horizontal block, 2 "
            "dof). A consistent estimator's mean over N stamps lies in the 95% band of "
            "chi2(N dof) / N, and 95% of its stamps inside the one-stamp chi-square 95% "
            "bound. The band assumes independent stamps; an estimate's errors are "
            "correlated in time, so over a long run it is a strict test and the fraction "
            "inside the bound the robust one. Per axis, against +/- 3 sigma: "
            "consistency_<estimator>.png.\n"
        )
        parts.append(_consistency_table(measured))
    if nis:
        parts.append(
            "\nNIS of each sensor's innovations, from each run's summary (the same band "
            "over its fixes). tune: by how much its covariance looks off where the mean is "
            "more than 2x from its dof (scale R by the NIS mean / dof).\n")
        parts.append(_nis_table(nis))
    if measured:
        notes = [f"- {label}: {n}" for label, m in measured.items() for n in m.notes]
        if notes:
            parts.append("\nNotes:\n\n" + "\n".join(notes) + "\n")
    parts.extend(_alignment_section(result))
    parts.append("\n## Run time\n")
    parts.append("Real-time factor: log seconds per second spent in the estimator.\n")
    parts.append(_timing_table(result))
    parts.append("\n## Plots\n")
    parts.append("![trajectories](trajectories.png)\n")
    if measured:
        parts.append("\n![errors](errors.png)\n\n![ATE](ate.png)\n")
        for name in dict.fromkeys(e.estimator for e in result.evaluated if e.metrics):
            parts.append(f"\n![{name}: error against +/- 3 sigma](consistency_{name}.png)\n")
    return "\n".join(parts)
