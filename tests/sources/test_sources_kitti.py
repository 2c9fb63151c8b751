"""The KITTI drive shipped with GTSAM, counted and checked against its own files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from graphloc.config import Config, Sensor
from graphloc.errors import LogError
from graphloc.measurements import FixStatus, Gnss, Imu
from graphloc.sources import open_stream
from graphloc.sources.kitti import data_dir


def _rows(path: Path, sep: str | None) -> list[list[float]]:
    """The file's data rows, parsed here with plain Python (not the source's numpy)."""
    lines = path.read_text().splitlines()[1:]
    return [[float(x) for x in line.split(sep)] for line in lines if line.strip()]


@pytest.fixture(scope="module")
def kitti(kitti_config):
    stream = open_stream("kitti", kitti_config)
    return stream, list(stream)


def _on_a_line(rows: list[list[float]]) -> list[bool]:
    """Per row (plain Python): does it lie, stamp and all six channels, within 1e-6 of the
    straight line through the rows either side of it?"""
    cols = [0, 2, 3, 4, 5, 6, 7]
    return [False] + [all(abs(rows[i - 1][c] - 2 * rows[i][c] + rows[i + 1][c]) <= 1e-6
                          for c in cols) for i in range(1, len(rows) - 1)] + [False]


def _stretches(flags: list[bool], min_run: int = 10) -> list[tuple[int, int]]:
    runs, start = [], None
    for i, f in enumerate([*flags, False]):
        if f and start is None:
            start = i
        elif not f and start is not None:
            if i - start >= min_run:
                runs.append((start, i))
            start = None
    return runs


def test_interpolated_imu_stretches_are_dropped_and_reported(kitti):
    """Eight stretches of the IMU file are linear interpolations between the real rows at
    their ends, to the file's precision; no other row comes near a line (noise)."""
    stream, ms = kitti
    rows = _rows(data_dir() / "KittiEquivBiasedImu.txt", None)
    stretches = _stretches(_on_a_line(rows))
    print("\ninterpolated stretches (s after the first row):",
          [(round(rows[a - 1][0] - rows[0][0], 2), round(rows[b][0] - rows[0][0], 2))
           for a, b in stretches])
    assert len(stretches) == 8
    for a, b in stretches:
        t0, t1 = rows[a - 1][0], rows[b][0]
        assert 1.5 <= t1 - t0 <= 1.7
        for i in range(a, b):  # the line between the stretch's two real ends
            w = (rows[i][0] - t0) / (t1 - t0)
            for c in range(2, 8):
                assert rows[i][c] == pytest.approx(
                    rows[a - 1][c] + w * (rows[b][c] - rows[a - 1][c]), abs=1e-6)
    inside = {i for a, b in stretches for i in range(a, b)}
    cols = [2, 3, 4, 5, 6, 7]
    for i in range(1, len(rows) - 1):
        if i not in inside and i - 1 not in inside and i + 1 not in inside:
            assert max(abs(rows[i - 1][c] - 2 * rows[i][c] + rows[i + 1][c]) for c in cols) \
                > 1e-3
    counts = stream.report["imu"]
    assert counts.dropped == {"interpolated": len(inside)} == {"interpolated": 1257}
    assert counts.read == len(rows) and counts.passed == len(rows) - 1257
    assert len(stream.errors) == 1 and "8 stretches" in stream.errors[0]
    assert "KittiEquivBiasedImu.txt" in stream.errors[0]
    imus = [m.t for m in ms if isinstance(m, Imu)]
    assert imus == [r[0] for i, r in enumerate(rows) if i not in inside]


def test_every_imu_row_and_every_gps_position(kitti):
    stream, ms = kitti
    imu_rows = _rows(data_dir() / "KittiEquivBiasedImu.txt", None)
    imu_rows = [r for r, f in zip(imu_rows, _interpolated_flags(imu_rows), strict=True)
                if not f]
    gps_rows = _rows(data_dir() / "KittiGps_converted.txt", ",")
    imus = [m for m in ms if isinstance(m, Imu)]
    fixes = [m for m in ms if isinstance(m, Gnss)]
    print("KITTI stream:", len(imus), "Imu,", len(fixes), "Gnss; report",
          stream.report.to_dict())
    assert len(imus) == len(imu_rows)
    assert len(fixes) == len(gps_rows) == 470
    assert [m.t for m in imus] == [r[0] for r in imu_rows]
    np.testing.assert_array_equal([m.linear_acceleration for m in imus],
                                  [r[2:5] for r in imu_rows])
    np.testing.assert_array_equal([m.angular_velocity for m in imus],
                                  [r[5:8] for r in imu_rows])
    np.testing.assert_array_equal([m.position for m in fixes], [r[1:4] for r in gps_rows])
    assert np.all(np.diff([m.t for m in ms]) >= 0)
    assert stream.count_hint == len(imu_rows) + 1257 + len(gps_rows)  # every row of the files


def _interpolated_flags(rows: list[list[float]]) -> list[bool]:
    flags = [False] * len(rows)
    for a, b in _stretches(_on_a_line(rows)):
        flags[a:b] = [True] * (b - a)
    return flags


def test_first_imu_row_kept_at_its_stamp(kitti):
    """Its dt column equals its stamp (not a period); the sample itself is kept."""
    stream, ms = kitti
    first = next(m for m in ms if isinstance(m, Imu))
    assert first.t == pytest.approx(46534.47837579)
    assert stream.start_time == first.t
    np.testing.assert_allclose(first.linear_acceleration,
                               [1.7114864219577, 0.1717911743144, 9.80533438749])


def test_imu_covariance_from_metadata(kitti):
    header, values = (data_dir() / "KittiEquivBiasedImu_metadata.txt").read_text().split("\n")[:2]
    meta = dict(zip(header.split(), map(float, values.split()), strict=True))
    _, ms = kitti
    m = next(m for m in ms if isinstance(m, Imu))
    dt = meta["AverageDeltaT"]
    np.testing.assert_allclose(m.linear_acceleration_covariance,
                               np.eye(3) * meta["AccelerometerSigma"] ** 2 / dt)
    np.testing.assert_allclose(m.angular_velocity_covariance,
                               np.eye(3) * meta["GyroscopeSigma"] ** 2 / dt)
    assert m.orientation is None and m.frame_id == "imu_link"


def test_gps_fields(kitti, kitti_config):
    _, ms = kitti
    g = next(m for m in ms if isinstance(m, Gnss))
    assert all(math.isnan(v) for v in (g.latitude, g.longitude, g.altitude))
    assert g.status == FixStatus.FIX and g.sensor == "gps"
    np.testing.assert_allclose(np.diag(g.covariance), kitti_config.sensor("gps").covariance)


def test_kitti_config_and_frames(kitti, kitti_config):
    stream, _ = kitti
    # config/kitti.yaml sets the IMU noise from the drive's residuals, above the metadata
    # file's sigmas (which leave out vibration, scale and misalignment): never below them.
    noise = kitti_config.sensor("imu").imu_noise
    md = stream.source.metadata
    assert noise.accel_noise_density >= md.accel_sigma
    assert noise.gyro_noise_density >= md.gyro_sigma
    assert noise.accel_bias_random_walk >= md.accel_bias_sigma
    assert noise.gyro_bias_random_walk >= md.gyro_bias_sigma
    assert stream.frames.lookup("base_link", "imu_link").is_identity
    assert stream.datum is None  # positions are already local metric


def test_kitti_without_config_uses_config_kitti_yaml():
    stream = open_stream("kitti")
    assert {s.name for s in stream.config.sensors} == {"imu", "gps"}


def test_kitti_unknown_file_or_wrong_kind():
    with pytest.raises(LogError) as exc:
        open_stream("kitti", Config(sensors=(Sensor(name="x", kind="imu", topic="imu.txt"),)))
    assert exc.value.key == "imu.txt"
    with pytest.raises(LogError):
        open_stream("kitti", Config(sensors=(
            Sensor(name="x", kind="imu", topic="KittiGps_converted.txt"),)))
