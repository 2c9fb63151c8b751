"""Shared fixtures: the real data under ../shared/data, the project's configurations, and
husky_bag1.bag converted once per session to ROS 2 sqlite3 and MCAP."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import pytest

from graphloc.measurements import Gnss

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT / ".." / "shared" / "data"
RL_DATA = SHARED_DATA / "robot_localization"
HUSKY_BAG = RL_DATA / "husky_bag1.bag"
HUSKY_RL_YAML = RL_DATA / "husky_bag1_ekf.yaml"
HUSKY_EXPECTED_YAML = RL_DATA / "husky_bag1_expected.yaml"
CONFIG_DIR = ROOT / "config"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    assert SHARED_DATA.is_dir(), f"shared data missing: {SHARED_DATA}"
    return SHARED_DATA


@pytest.fixture(scope="session")
def husky_bag(shared_data: Path) -> Path:
    assert HUSKY_BAG.is_file(), f"missing {HUSKY_BAG}"
    return HUSKY_BAG


@pytest.fixture(scope="session")
def husky_rl_yaml(shared_data: Path) -> Path:
    return HUSKY_RL_YAML


@pytest.fixture(scope="session")
def husky_expected_yaml(shared_data: Path) -> Path:
    return HUSKY_EXPECTED_YAML


@pytest.fixture(scope="session")
def husky_config(shared_data: Path):
    """config/husky.yaml: robot_localization's EKF file + its static transform + /fix."""
    from graphloc.config import load_config

    return load_config(CONFIG_DIR / "husky.yaml")


@pytest.fixture(scope="session")
def kitti_config():
    from graphloc.config import load_config

    return load_config(CONFIG_DIR / "kitti.yaml")


@pytest.fixture(scope="session")
def husky_bags(husky_bag: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The husky bag as ROS 1 .bag, ROS 2 sqlite3 and ROS 2 MCAP (converted by rosbags)."""
    from rosbags.convert import convert

    out = tmp_path_factory.mktemp("husky_ros2")
    bags = {"ros1": husky_bag}
    for storage in ("sqlite3", "mcap"):
        dst = out / f"husky_{storage}"
        # srcs, dst, dst_storage, dst_version, compress, compress_mode, default_typestore,
        # typestore, exclude_topics, include_topics, exclude_msgtypes, include_msgtypes
        convert([husky_bag], dst, storage, 9, None, "file", None, None, [], [], [], [])
        bags[storage] = dst
    return bags


@pytest.fixture(scope="session")
def husky_stream(husky_bag: Path, husky_config):
    """(stream, measurements) of husky_bag1.bag under config/husky.yaml, read once."""
    from graphloc.sources import open_stream

    stream = open_stream(husky_bag, husky_config)
    return stream, list(stream)


@pytest.fixture(scope="session")
def husky_streams(husky_bags: dict[str, Path], husky_config, husky_stream):
    """format -> (stream, measurements), for ros1, sqlite3 and mcap."""
    from graphloc.sources import open_stream

    out = {"ros1": husky_stream}
    for fmt in ("sqlite3", "mcap"):
        stream = open_stream(husky_bags[fmt], husky_config)
        out[fmt] = (stream, list(stream))
    return out


class FaultyAtFixes:
    """A GraphSmoother whose next update after the given GNSS fix numbers (1 = the first
    fix) carries a degenerate factor (``inject_fault``); otherwise the smoother itself."""

    def __init__(self, smoother, at_fixes: set[int]):
        self.smoother, self.at, self.n = smoother, at_fixes, 0
        self.inject_fault = fault_hook(smoother)

    def process(self, m):
        if isinstance(m, Gnss):
            self.n += 1
            if self.n in self.at:
                self.inject_fault()
        return self.smoother.process(m)

    def __getattr__(self, name):
        return getattr(self.smoother, name)


def fault_hook(smoother):
    """The fault-injection hook, installed on ``smoother``'s solver: each call of the
    returned ``inject_fault()`` makes the next update carry a pose with no rotation
    constraint, which makes GTSAM raise 'Indeterminate linear system'. The factor belongs
    to no keyframe, so the smoother's recovery leaves it (and its value) out of its
    retries, and no rebuild keeps it."""
    import gtsam
    import numpy as np

    from graphloc.graph.records import NewFactor

    solver, pending = smoother.solver, [0]
    commit = solver.commit

    def faulty_commit(update):
        if pending[0]:
            pending[0] -= 1
            z = gtsam.symbol("z", len(smoother.history.keyframes) + solver.recoveries)
            update.new_values.insert(z, gtsam.Pose3())
            update.new_timestamps[z] = update.t
            update.new_factors.append(NewFactor(FaultKind.FAULT, gtsam.PoseTranslationPrior3D(
                z, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1.0)), None))
        commit(update)

    def inject_fault() -> None:
        pending[0] += 1

    solver.commit = faulty_commit
    return inject_fault


class FaultKind(Enum):
    FAULT = "fault"  # counted under summary()["factors"]["fault"]


@pytest.fixture(scope="session")
def faulty_at_fixes():
    """``faulty_at_fixes(smoother, {15, 28})``: the smoother, faulted at those fixes."""
    return FaultyAtFixes


@pytest.fixture(scope="session")
def solver_fault():
    """``inject = solver_fault(smoother)``: each ``inject()`` faults the next update."""
    return fault_hook


def _write_odometry_log(path: Path, n: int, twist_covariance=None) -> Path:
    from graphloc.bagwriter import BagWriter

    with BagWriter(path, "mcap") as w:
        for k in range(n):
            t = 100.0 + 0.1 * k
            w.write("/odom", "nav_msgs/msg/Odometry", w.msg.odometry(
                t, "odom", "base_link", [t - 100.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], twist_covariance=twist_covariance), t)
    config = path.with_suffix(".yaml")
    config.write_text("sensors:\n  - {name: odom0, kind: odometry, topic: /odom, "
                      "fuse: [vx, vyaw]}\n")
    return config


@pytest.fixture(scope="session")
def odometry_log():
    """``config = odometry_log(path, n, twist_covariance=None)``: ``n`` messages of wheel
    odometry (/odom, 10 Hz, 1 m/s straight ahead from t = 100 s) written to the MCAP
    ``path``, and its configuration (odom0 fusing vx and vyaw) beside it. No covariance:
    a driver that reports none (zeros)."""
    return _write_odometry_log
