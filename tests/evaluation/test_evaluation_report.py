"""Comparison, plots and report on synthetic runs; references from files and log topics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from graphloc.config.models import Drop, Sensor, StaticTransform
from graphloc.diagnostics import NisStats
from graphloc.errors import LogError
from graphloc.evaluation import (
    compare,
    dropout_windows,
    evaluate_runs,
    gnss_lever_arm,
    load_reference,
    write_report,
)
from graphloc.evaluation.metrics import mean_band
from graphloc.frames import FrameTree, Mounts
from graphloc.measurements import FixStatus, Gnss
from graphloc.pipeline import RunResult
from graphloc.sources.reference import reference_from_topic
from graphloc.timing import Timing
from graphloc.trajectory import State, Trajectory, read_tum, write_tum

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
HUSKY = DATA / "robot_localization" / "husky_bag1.bag"
PNG = b"\x89PNG\r\n\x1a\n"
WINDOW = (1030.0, 1050.0)


def circle(t: np.ndarray, radius: float = 50.0, period: float = 120.0) -> Trajectory:
    """Ground truth: a car on a circle, heading along the tangent."""
    w = 2 * np.pi / period
    pos = np.c_[radius * np.cos(w * t), radius * np.sin(w * t), np.zeros_like(t)]
    yaw = w * t + np.pi / 2
    q = np.c_[np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)]
    z3 = np.zeros((len(t), 3))
    return Trajectory(t, pos, q, z3, z3.copy(), None)


def noisy(truth: Trajectory, sigma: float, seed: int, drift_in: tuple[float, float] | None = None):
    """The truth plus Gaussian noise of ``sigma`` per axis (covariance to match), and a
    sideways drift growing 0.2 m/s inside ``drift_in``."""
    rng = np.random.default_rng(seed)
    err = rng.normal(scale=sigma, size=truth.position.shape)
    if drift_in is not None:
        a, b = drift_in
        err[:, 1] += 0.2 * (truth.t - a) * ((truth.t >= a) & (truth.t < b))
    cov = np.tile(np.diag([sigma**2] * 3 + [1e-3] * 3), (len(truth), 1, 1))
    return Trajectory(truth.t, truth.position + err, truth.orientation, truth.linear_velocity,
                      truth.angular_velocity, cov)


def fake_run(name: str, online: Trajectory, smoothed: Trajectory | None) -> RunResult:
    return RunResult(
        name=name, online=online, smoothed=smoothed, summary={"fused": {"gps": 12}},
        timing=Timing.of(np.full(len(online), 2e-3), wall_time=0.5, log_duration=100.0),
    )


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    t_ref = np.arange(1000.0, 1100.0, 1.0)  # ground truth at 1 Hz
    t_est = np.round(np.arange(1000.0, 1100.0, 0.05), 6)  # estimates at 20 Hz
    truth = circle(t_est)
    runs = {
        "ekf": fake_run("ekf", noisy(truth, 0.3, 1, WINDOW), None),
        "isam2": fake_run("isam2", noisy(truth, 0.5, 2, WINDOW), noisy(truth, 0.1, 3)),
    }
    result = evaluate_runs(runs, circle(t_ref), windows=[WINDOW])
    out = tmp_path_factory.mktemp("compare")
    files = write_report(result, out)
    return result, out, files


def test_every_trajectory_is_measured_online_and_smoothed(result_dir):
    result, _, _ = result_dir
    assert [e.label for e in result.evaluated] == ["ekf", "isam2", "isam2 (smoothed)"]
    m = result.metrics()
    # ATE of white noise of sigma per axis in 3D: RMSE ~ sqrt(3) sigma, outside the drift.
    assert m["isam2 (smoothed)"].ate["rmse"] == pytest.approx(np.sqrt(3) * 0.1, rel=0.2)
    assert m["ekf"].dropouts["outside"]["rmse"] == pytest.approx(np.sqrt(3) * 0.3, rel=0.25)
    # The drift reaches 0.2 m/s * 19 s = 3.8 m at the last reference stamp in the window.
    assert m["ekf"].dropouts["windows"][0]["ate"]["final"] == pytest.approx(3.8, abs=1.0)
    assert m["isam2 (smoothed)"].dropouts["inside"]["rmse"] < 0.5
    assert m["ekf"].matched == 100


def test_plots_are_png_files(result_dir):
    _, out, files = result_dir
    for name in ("trajectories.png", "errors.png", "ate.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, name
    assert files["errors_png"] == str(out / "errors.png")


def test_report_has_the_metrics_tables(result_dir):
    result, out, _ = result_dir
    text = (out / "report.md").read_text()
    m = result.metrics()
    for label, metrics in m.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {label} | 100 |"))
        assert f"| {metrics.ate['rmse']:.3f} |" in row
        assert f"| {metrics.final_drift:.3f} |" in row
    assert "## Dropouts" in text and "## Consistency" in text and "## Run time" in text
    assert "| ekf | 200.0 |" in text  # real-time factor 100 s / 0.5 s
    assert "![errors](errors.png)" in text


def test_metrics_json_holds_the_same_figures(result_dir):
    result, out, _ = result_dir
    doc = json.loads((out / "metrics.json").read_text())
    smoothed = doc["trajectories"]["isam2 (smoothed)"]["metrics"]
    expected = result.metrics()["isam2 (smoothed)"].ate["rmse"]
    assert smoothed["ate"]["rmse"] == pytest.approx(expected)
    timing = doc["runs"]["ekf"]["timing"]
    assert timing["latency"]["p50_ms"] == pytest.approx(2.0)
    assert timing["real_time_factor"] == pytest.approx(200.0)  # 100 s of log in 0.5 s
    assert doc["runs"]["ekf"]["summary"] == {"fused": {"gps": 12}}
    assert doc["windows"] == [list(WINDOW)]
    assert set(smoothed["rpe"]) == {"10m", "50m", "100m"}


def test_trajectories_are_written_as_graphloc_run_names_them(result_dir):
    result, out, _ = result_dir
    for name, kind, traj in (("ekf", "online", result.runs["ekf"].online),
                             ("isam2", "smoothed", result.runs["isam2"].smoothed)):
        back = read_tum(out / f"{name}.{kind}.tum")
        np.testing.assert_allclose(back.position, traj.position, atol=1e-6)
    assert not (out / "ekf.smoothed.tum").exists()
    assert len(read_tum(out / "reference.tum")) == 100


def test_each_estimator_has_its_error_against_three_sigma_plot(result_dir):
    _, out, files = result_dir
    for name in ("ekf", "isam2"):
        data = (out / f"consistency_{name}.png").read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
        assert files[f"consistency_{name}_png"] == str(out / f"consistency_{name}.png")
        assert f"(consistency_{name}.png)" in (out / "report.md").read_text()


def test_consistency_table_has_the_band_of_the_mean_and_the_bound(result_dir):
    result, out, _ = result_dir
    text = (out / "report.md").read_text()
    n = result.metrics()["isam2 (smoothed)"].nees
    lo, hi = mean_band(3, 100)  # 100 stamps of 3 dof
    row = next(line for line in text.splitlines()
               if line.startswith("| isam2 (smoothed) | 100 |") and "[" in line)
    assert f"| {n['mean']:.2f} | [{lo:.2f}, {hi:.2f}] |" in row
    assert f"| {n['in_95']:.3f} |" in row
    assert "In the horizontal plane" not in text  # not asked for


def with_nis(run: RunResult, summary: dict) -> RunResult:
    run.summary = {"estimator_summary": summary}
    return run


def test_report_has_nis_per_estimator_and_sensor_with_band_and_hint(tmp_path):
    t = np.arange(0.0, 20.0, 0.1)
    truth = circle(t)
    gps = NisStats(2)
    for v in [0.5, 0.5, 0.5, 8.0] * 25:  # mean 2.375 over 100 fixes, 3 of 4 in the bound
        gps.add(v)
    tight = NisStats(3, 50, 50 * 12.1)  # 4x too small a covariance
    runs = {
        "isam2": with_nis(fake_run("isam2", noisy(truth, 0.2, 1), None),
                          {"sensors": {"gps": {"innovations": gps.to_dict()},
                                       "rtk": {"innovations": tight.to_dict()}}}),
        "ekf": with_nis(fake_run("ekf", noisy(truth, 0.2, 2), None),
                        {"sensors": {"gps": {"innovations": gps.to_dict()}, "imu": {}}}),
    }
    write_report(evaluate_runs(runs, truth), tmp_path)
    lines = (tmp_path / "report.md").read_text().splitlines()
    lo, hi = mean_band(2, 100)
    for name in ("isam2", "ekf"):
        row = next(line for line in lines if line.startswith(f"| {name} | gps |"))
        assert row.startswith(f"| {name} | gps | 100 | 2.38 | 2 | [{lo:.2f}, {hi:.2f}] | ")
        assert "| 0.750 |" in row and row.endswith("| – |")  # within 2x: no hint
    row = next(line for line in lines if line.startswith("| isam2 | rtk |"))
    assert "| **no** |" in row and "~4.0x too small (multiply it by ~4.0)" in row


def test_horizontal_comparison_has_the_xy_table(tmp_path):
    t = np.arange(0.0, 50.0, 0.5)
    truth = circle(t)
    est = noisy(truth, 0.1, 4)
    est.position[:, 2] += 2.0  # held 2 m off in height
    result = evaluate_runs({"ekf": fake_run("ekf", est, None)}, truth, horizontal=True)
    write_report(result, tmp_path)
    text = (tmp_path / "report.md").read_text()
    m = result.metrics()["ekf"]
    assert "### In the horizontal plane (x, y)" in text
    row = next(line for line in text.splitlines()
               if line.startswith("| ekf |") and f"| {m.ate_xy['rmse']:.3f} |" in line)
    assert f"| {m.ate['rmse']:.3f} |" in row
    assert m.ate_xy["rmse"] < 0.3 < 2.0 < m.ate["rmse"]
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["trajectories"]["ekf"]["metrics"]["ate_xy"]["rmse"] == pytest.approx(
        m.ate_xy["rmse"])


def test_report_says_what_the_stream_did_not_pass_on(tmp_path):
    t = np.arange(0.0, 10.0, 0.1)
    run = fake_run("ekf", circle(t), None)
    run.summary["stream"] = {
        "imu": {"read": 120, "passed": 100, "dropped": {"interpolated": 15, "late": 5},
                "issues": {}},
        "gps": {"read": 10, "passed": 4, "dropped": {"withheld": 6},
                "issues": {"covariance_floored": 4}},
        "odom": {"read": 50, "passed": 50, "dropped": {}, "issues": {}},
        "(log)": {"read": 0, "passed": 0, "dropped": {},
                  "issues": {"imu.txt: 15 samples lie on straight lines": 1}},
    }
    write_report(evaluate_runs({"ekf": run}, circle(t)), tmp_path)
    text = (tmp_path / "report.md").read_text()
    # The interpolated samples are the log's own line; a clean sensor has none.
    assert "- imu.txt: 15 samples lie on straight lines\n" in text
    assert "- imu: of 120 messages, 5 dropped (late)\n" in text
    assert ("- gps: of 10 messages, 4 covariance_floored: variances below 1e-9 raised to it, "
            "as robot_localization does") in text
    assert "withheld" not in text  # the drop windows have their own line and table
    assert "odom:" not in text


def test_report_without_reference_still_has_trajectories_and_timing(tmp_path):
    t = np.arange(0.0, 10.0, 0.1)
    result = evaluate_runs({"ekf": fake_run("ekf", circle(t), None)}, None, windows=[(2.0, 4.0)])
    write_report(result, tmp_path)
    assert (tmp_path / "trajectories.png").read_bytes().startswith(PNG)
    assert not (tmp_path / "errors.png").exists()
    text = (tmp_path / "report.md").read_text()
    assert "No reference trajectory" in text and "| ekf |" in text


def test_a_run_without_time_spent_has_no_real_time_factor(tmp_path):
    t = np.arange(0.0, 10.0, 0.1)
    run = fake_run("ekf", circle(t), None)
    run.timing = Timing.of(np.array([]), wall_time=0.0, log_duration=0.0)
    write_report(evaluate_runs({"ekf": run}, None), tmp_path)
    assert "| ekf | – | 0.00 | – | – | 100 | – |" in (tmp_path / "report.md").read_text()
    timing = json.loads((tmp_path / "metrics.json").read_text())["runs"]["ekf"]["timing"]
    assert timing["real_time_factor"] is None and timing["latency"]["count"] == 0


# --- compare() through the real pipeline -------------------------------------------------


class GnssEcho:
    """A stand-in smoother: its online estimate is the newest fix, its smoothed trajectory
    the truth it was built with. Named isam2 so that the pipeline treats it as offline."""

    name = "isam2"

    def __init__(self, truth: Trajectory):
        self.truth = truth
        self.last: State | None = None

    def process(self, m):
        if not isinstance(m, Gnss):
            return None
        q = np.array([0.0, 0.0, 0.0, 1.0])
        self.last = State(m.t, m.position, q, np.zeros(3), np.zeros(3),
                          np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1]))
        return self.last

    def estimate(self):
        return self.last

    def finish(self):
        return self.truth

    def summary(self):
        return {"fused": {"gps": 1}}


def test_compare_runs_each_estimator_and_writes_the_report(tmp_path):
    t = np.arange(0.0, 60.0, 0.1)
    truth = circle(t)
    rng = np.random.default_rng(0)
    fixes = [
        Gnss(ti, "gps", "gps_link", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX,
             p + rng.normal(size=3))
        for ti, p in zip(t, truth.position, strict=True)
    ]
    seen = []
    result = compare(
        iter(fixes),  # a one-shot iterable: compare must keep it for every estimator
        {"isam2": lambda: GnssEcho(truth), "other": lambda: GnssEcho(truth)},
        reference=truth.slice(slice(None, None, 10)),
        windows=[(20.0, 30.0)],
        out_dir=tmp_path,
        progress=lambda name, stamp: seen.append(name),
        stream_report=lambda: {"gps": {"read": 601, "passed": len(fixes),
                                       "dropped": {"late": 1}, "issues": {}}},
    )
    assert seen.count("isam2") == seen.count("other") == len(fixes)
    m = result.metrics()
    assert m["isam2 (smoothed)"].ate["rmse"] == pytest.approx(0.0, abs=1e-9)
    assert m["isam2"].ate["rmse"] == pytest.approx(np.sqrt(3), rel=0.2)  # unit noise, 3 axes
    assert m["isam2"].nees["mean"] == pytest.approx(3.0, rel=0.25)
    assert (tmp_path / "isam2.online.tum").exists() and (tmp_path / "isam2.smoothed.tum").exists()
    assert "| isam2 (smoothed) |" in (tmp_path / "report.md").read_text()
    # The stream's counts reach each run's summary and the report.
    assert result.runs["other"].summary["stream"]["gps"]["dropped"] == {"late": 1}
    assert "- gps: of 601 messages, 1 dropped (late)\n" in (tmp_path / "report.md").read_text()


# --- references --------------------------------------------------------------------------


def test_load_reference_from_a_tum_file_and_from_withheld_fixes(tmp_path):
    truth = circle(np.arange(5.0))
    write_tum(tmp_path / "gt.tum", truth)
    back = load_reference(str(tmp_path / "gt.tum"))
    np.testing.assert_allclose(back.position, truth.position, atol=1e-6)
    fix = Gnss(1.0, "gps", "gps", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX, np.ones(3))
    fused = Gnss(0.5, "gps", "gps", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX, np.zeros(3))
    assert len(load_reference("withheld", withheld=[fix], measurements=[fused])) == 1
    both = load_reference("gnss", withheld=[fix], measurements=[fused, truth.state(0)])
    np.testing.assert_allclose(both.t, [0.5, 1.0])
    assert len(load_reference("gnss:gps", withheld=[fix])) == 1
    with pytest.raises(LogError):
        load_reference("gnss:other", withheld=[fix])
    with pytest.raises(LogError):
        load_reference("withheld", withheld=[])
    with pytest.raises(LogError, match="not found"):
        load_reference(str(tmp_path / "missing.tum"))
    with pytest.raises(LogError, match="is a folder"):
        load_reference(str(tmp_path))


def test_a_reference_file_out_of_order_is_sorted_and_a_stamp_of_two_poses_refused(tmp_path):
    # Rows shuffled and one written twice (files merged by hand): the same reference as the
    # file in order (its final error had changed with the order). Two poses at one stamp:
    # the file and the stamp named.
    truth = circle(np.arange(6.0))
    write_tum(tmp_path / "gt.tum", truth)
    rows = [r for r in (tmp_path / "gt.tum").read_text().splitlines() if not r.startswith("#")]
    (tmp_path / "mixed.tum").write_text("\n".join([rows[i] for i in (3, 0, 5, 1, 4, 2, 4)]))
    back, mixed = (load_reference(str(tmp_path / f)) for f in ("gt.tum", "mixed.tum"))
    np.testing.assert_array_equal(mixed.t, back.t)
    np.testing.assert_array_equal(mixed.position, back.position)
    np.testing.assert_array_equal(mixed.orientation, back.orientation)
    other = rows[2].split()
    other[1] = "99.0"
    (tmp_path / "two.tum").write_text("\n".join([*rows, " ".join(other)]))
    with pytest.raises(LogError) as exc:
        load_reference(str(tmp_path / "two.tum"))
    assert exc.value.path == str(tmp_path / "two.tum")
    assert exc.value.message.startswith("two different poses at one stamp, 1 times (the first "
                                        "at 2.0 s)")


def test_reference_from_a_log_topic():
    ref = reference_from_topic(HUSKY, "/husky_velocity_controller/odom")
    assert len(ref) == 3952  # the bag's message count for the topic
    assert np.all(np.diff(ref.t) >= 0)
    assert ref.t[0] == pytest.approx(1432235498.027976, abs=1e-6)  # header stamp, not receipt
    np.testing.assert_allclose(ref.position[0], [8.251563, -0.304893, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ref.orientation, axis=1), 1.0, atol=1e-6)
    assert ref.pose_covariance is not None and ref.pose_covariance.shape == (3952, 6, 6)


def test_reference_topic_errors_name_the_topic():
    with pytest.raises(LogError, match="no topic '/ground_truth'") as exc:
        reference_from_topic(HUSKY, "/ground_truth")
    assert exc.value.key == "/ground_truth"
    with pytest.raises(LogError, match="must be one of"):
        reference_from_topic(HUSKY, "/imu/data")


def test_dropout_windows_are_absolute_and_merged():
    drops = [Drop(sensor="gps", start=50, end=80), Drop(sensor="*", start=10, end=20),
             Drop(sensor="odom", start=50, end=80)]
    assert dropout_windows(drops, 1000.0) == [(1010.0, 1020.0), (1050.0, 1080.0)]


def test_gnss_lever_arm_from_the_static_transforms():
    tree = FrameTree([StaticTransform(parent="base_link", child="gps_link",
                                      translation=(0.3, 0.0, 1.2)),
                      StaticTransform(parent="base_link", child="mast",
                                      translation=(-0.5, 0.0, 2.0))])
    mounts = Mounts(tree, "base_link")
    fix = Gnss(1.0, "gps", "gps_link", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX, None)
    np.testing.assert_allclose(gnss_lever_arm([fix], mounts, {}), [0.3, 0.0, 1.2])
    # The sensor's configured frame wins over the message's, as in both estimators.
    configured = {"gps": Sensor(name="gps", kind="gnss", topic="/fix", frame="mast")}
    np.testing.assert_allclose(gnss_lever_arm([fix], mounts, configured), [-0.5, 0.0, 2.0])
    other = Gnss(1.0, "gps", "antenna", np.nan, np.nan, np.nan, np.eye(3), FixStatus.FIX, None)
    assert gnss_lever_arm([other], mounts, {}) is None
    assert gnss_lever_arm([], mounts, {}) is None


def test_withheld_kitti_fixes_are_a_reference_inside_the_drop_window():
    import gtsam

    from graphloc.evaluation.metrics import window_masks
    from graphloc.sources import open_stream

    stream = open_stream("kitti", None, drops=["gps:100-160"])
    measurements = list(stream)
    windows = dropout_windows(stream.drops, stream.start_time)
    rows = np.loadtxt(gtsam.findExampleDataFile("KittiGps_converted.txt"), delimiter=",",
                      skiprows=1)
    rel = rows[:, 0] - stream.start_time
    inside = (rel >= 100) & (rel < 160)

    withheld = load_reference("withheld", withheld=stream.withheld)
    assert len(withheld) == inside.sum() == 60
    assert window_masks(withheld.t, windows)[0].all()
    np.testing.assert_allclose(withheld.position, rows[inside, 1:4], atol=1e-9)
    assert np.all(np.isnan(withheld.orientation))
    full = load_reference("gnss", withheld=stream.withheld, measurements=measurements)
    np.testing.assert_allclose(full.t, rows[:, 0])


@pytest.mark.parametrize("name, fmt", [("gt.mcap", "mcap"), ("gt.bag", "ros1")])
def test_reference_from_a_ground_truth_topic_written_by_graphloc(tmp_path, name, fmt):
    from graphloc.bagwriter import BagWriter

    truth = circle(np.arange(100.0, 110.0, 0.5))
    truth.pose_covariance = np.tile(np.diag([0.01, 0.02, 0.03, 1e-4, 1e-4, 1e-4]),
                                    (len(truth), 1, 1))
    with BagWriter(tmp_path / name, fmt) as w:
        for i in range(len(truth)):
            s = truth.state(i)
            w.write("/ground_truth", "nav_msgs/msg/Odometry",
                    w.msg.odometry_from_state(s, "map", "base_link"), s.t)
    ref = reference_from_topic(tmp_path / name, "/ground_truth")
    np.testing.assert_allclose(ref.t, truth.t, atol=1e-9)
    np.testing.assert_allclose(ref.position, truth.position, atol=1e-9)
    np.testing.assert_allclose(ref.orientation, truth.orientation, atol=1e-9)
    np.testing.assert_allclose(ref.pose_covariance, truth.pose_covariance, atol=1e-12)
    assert load_reference("/ground_truth", log=tmp_path / name).t[0] == pytest.approx(100.0)
