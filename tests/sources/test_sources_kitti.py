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


def test_every_imu_row_and_every_gps_position(kitti):
    stream, ms = kitti
    imu_rows = _rows(data_dir() / "KittiEquivBiasedImu.txt", None)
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
    assert stream.count_hint == len(imu_rows) + len(gps_rows)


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
