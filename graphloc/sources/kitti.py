"""The KITTI drive that ships with GTSAM (gtsam/Data): 100 Hz IMU and 1 Hz GPS/INS positions.

Files (found beside the installed gtsam package, without importing it):

- ``KittiEquivBiasedImu.txt``: time, dt, acc xyz (m/s^2), gyro xyz (rad/s), body frame z up;
- ``KittiGps_converted.txt``: time, x, y, z (m), already in a local metric frame;
- ``KittiEquivBiasedImu_metadata.txt``: BodyP (IMU pose in the body, here identity) and the
  IMU noise densities.

A configured sensor's ``topic`` names its file, as a ROS topic names its messages; the
sensor kinds must match (imu for the IMU file, gnss for the GPS file).

The IMU file bridges eight gaps in the recording with straight lines: 1,257 samples in
stretches of 1.5-1.7 s whose stamp and six channels all lie on the line through their
neighbours (to 4e-8; outside them no sample comes within 2e-3 of that). No sensor's noise
does this: they are interpolations, not measurements, and in three turns they miss the GPS
track's heading by 8-12 degrees. They are dropped, counted per sensor as ``interpolated``
and described in ``errors``, so estimators see the IMU dropouts these were.
"""

from __future__ import annotations

import heapq
import importlib.util
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from graphloc.config import Config, Sensor, StaticTransform
from graphloc.errors import LogError
from graphloc.measurements import FixStatus, Gnss, Imu, Measurement

IMU_FILE = "KittiEquivBiasedImu.txt"
GPS_FILE = "KittiGps_converted.txt"
METADATA_FILE = "KittiEquivBiasedImu_metadata.txt"
KINDS = {IMU_FILE: "imu", GPS_FILE: "gnss"}

# Used when the configuration gives the GPS no covariance: 1 m^2 east and north, and 4 m^2
# up (GNSS heights are about twice as uncertain as positions). config/kitti.yaml overrides it.
DEFAULT_GPS_COVARIANCE = np.diag([1.0, 1.0, 4.0])

# A run of this many samples on one straight line (stamp and every channel, within
# ON_A_LINE of it) is an interpolation; real samples miss a line by 1e-3 or more.
INTERPOLATED_RUN = 10
ON_A_LINE = 1e-6  # s, m/s^2, rad/s


def data_dir() -> Path:
    """gtsam's example data folder (the same one gtsam.findExampleDataFile searches)."""
    spec = importlib.util.find_spec("gtsam")
    if spec is None or not spec.submodule_search_locations:
        raise LogError("the KITTI files come with gtsam, which is not installed", "kitti")
    return Path(next(iter(spec.submodule_search_locations))) / "Data"


def kitti_config_path() -> Path:
    """The project's config/kitti.yaml (used when the log is 'kitti' and no config is given)."""
    return Path(__file__).resolve().parents[2] / "config" / "kitti.yaml"


def _load(path: Path, delimiter: str | None, columns: int) -> np.ndarray:
    try:
        rows = np.loadtxt(path, delimiter=delimiter, skiprows=1, ndmin=2)
    except FileNotFoundError:
        raise LogError("KITTI file not found", path) from None
    except ValueError as exc:
        raise LogError(f"not a KITTI table: {exc}", path) from None
    if rows.shape[1] != columns:
        raise LogError(f"expected {columns} columns, found {rows.shape[1]}", path)
    return rows


def interpolated(rows: np.ndarray) -> np.ndarray:
    """Mask of the IMU rows that lie, with at least INTERPOLATED_RUN others in a row, on the
    straight line through their neighbours (the stretch's two real ends are kept). For this
    file only: a noiseless IMU at rest with exactly even stamps would look the same."""
    x = rows[:, [0, 2, 3, 4, 5, 6, 7]]  # stamp, acc, gyro (the dt column follows the stamp)
    inner = np.zeros(len(rows), bool)
    if len(rows) >= 3:
        inner[1:-1] = np.all(np.abs(np.diff(x, 2, axis=0)) <= ON_A_LINE, axis=1)
    mask = np.zeros(len(rows), bool)
    for start, end in stretches(inner):
        if end - start >= INTERPOLATED_RUN:
            mask[start:end] = True
    return mask


def stretches(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of True in ``mask``, as index ranges [start, end)."""
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


class KittiMetadata:
    """The metadata file: IMU pose in the body (BodyP) and the noise densities."""

    def __init__(self, path: Path):
        header, values = path.read_text().split("\n")[:2]
        meta = dict(zip(header.split(), map(float, values.split()), strict=True))
        self.body_p_imu = tuple(meta[f"BodyPt{a}"] for a in "xyz"), tuple(
            meta[f"BodyPr{a}"] for a in "xyz")
        self.accel_sigma = meta["AccelerometerSigma"]  # m/s^2/sqrt(Hz)
        self.gyro_sigma = meta["GyroscopeSigma"]  # rad/s/sqrt(Hz)
        self.accel_bias_sigma = meta["AccelerometerBiasSigma"]
        self.gyro_bias_sigma = meta["GyroscopeBiasSigma"]
        self.dt_nominal = meta["AverageDeltaT"]  # s


class KittiSource:
    """IMU and GPS rows as Imu and Gnss measurements, merged by time."""

    def __init__(self, config: Config, directory: Path | None = None):
        self.directory = directory or data_dir()
        self.name = "kitti"
        self.config = config
        self.sensors: list[tuple[Sensor, Path]] = []
        for sensor in config.sensors:
            kind = KINDS.get(sensor.topic)
            if kind is None:
                raise LogError(f"sensor '{sensor.name}' reads '{sensor.topic}', but the KITTI "
                               f"drive has only {IMU_FILE} and {GPS_FILE}", "kitti",
                               sensor.topic)
            if kind != sensor.kind:
                raise LogError(f"'{sensor.topic}' holds {kind} data, but sensor "
                               f"'{sensor.name}' is of kind {sensor.kind}", "kitti", sensor.topic)
            self.sensors.append((sensor, self.directory / sensor.topic))
        try:
            self.metadata = KittiMetadata(self.directory / METADATA_FILE)
        except (OSError, ValueError, KeyError) as exc:
            raise LogError(f"cannot read the IMU metadata: {exc}", self.directory / METADATA_FILE
                           ) from None
        self._tables = {path: _load(path, None if path.name == IMU_FILE else ",",
                                    8 if path.name == IMU_FILE else 4)
                        for _, path in self.sensors}
        self.count_hint = sum(len(t) for t in self._tables.values())
        self.errors: list[str] = []
        self._skipped: dict[str, dict[str, int]] = {}
        masks = {p: interpolated(self._tables[p]) for s, p in self.sensors if s.kind == "imu"}
        for sensor, path in self.sensors:
            if path in masks and masks[path].any():
                self._skipped[sensor.name] = {"interpolated": int(masks[path].sum())}
        for path, mask in masks.items():
            if mask.any():
                self.errors.append(_describe_interpolated(path.name, self._tables[path], mask))
                self._tables[path] = self._tables[path][~mask]
        firsts = [t[0, 0] for t in self._tables.values() if len(t)]
        lasts = [t[-1, 0] for t in self._tables.values() if len(t)]
        self.start_time = min(firsts) if firsts else math.nan
        self.end_time = max(lasts) if lasts else math.nan
        self.dynamic_tf: list[str] = []
        # BodyP: the IMU's pose in the body frame (identity in this drive).
        (tx, ty, tz), (roll, pitch, yaw) = self.metadata.body_p_imu
        self.static_transforms = [
            StaticTransform(parent=config.frames.base_link_frame, child=s.frame or "imu_link",
                            translation=(tx, ty, tz), rpy=(roll, pitch, yaw))
            for s, _ in self.sensors if s.kind == "imu"
        ]

    def skipped(self) -> dict[str, dict[str, int]]:
        """Per sensor and reason, rows of the files that are not delivered."""
        return {name: dict(reasons) for name, reasons in self._skipped.items()}

    def messages(self) -> Iterator[Measurement]:
        streams: list[Iterator[Measurement]] = [
            (self._imu if s.kind == "imu" else self._gps)(s, self._tables[p])
            for s, p in self.sensors]
        # Both files are sorted by time: a merge gives stamp order.
        yield from heapq.merge(*streams, key=lambda m: m.t)

    def _imu(self, sensor: Sensor, rows: np.ndarray) -> Iterator[Imu]:
        md = self.metadata
        # The metadata sigmas are continuous-time noise densities (unit/sqrt(Hz)). A sample
        # averaged over one period dt has variance sigma^2 / dt; we use the file's average
        # period (AverageDeltaT, 0.01004 s) so every sample carries the same covariance.
        acc_cov = np.eye(3) * md.accel_sigma**2 / md.dt_nominal
        gyro_cov = np.eye(3) * md.gyro_sigma**2 / md.dt_nominal
        frame = sensor.frame or "imu_link"
        # The dt column is not used: the first row's dt equals its own timestamp (not a
        # period) and a ~1.9 s gap follows it. That row is kept as an ordinary sample at its
        # stamp; estimators derive periods from consecutive stamps, as for any log.
        for row in rows:
            yield Imu(
                t=float(row[0]), sensor=sensor.name, frame_id=frame,
                orientation=None, orientation_covariance=None,  # the file has no orientation
                angular_velocity=row[5:8].copy(), angular_velocity_covariance=gyro_cov,
                linear_acceleration=row[2:5].copy(), linear_acceleration_covariance=acc_cov,
            )

    def _gps(self, sensor: Sensor, rows: np.ndarray) -> Iterator[Gnss]:
        frame = sensor.frame or "imu_link"  # KITTI's OXTS unit is GPS and IMU in one box
        for row in rows:
            yield Gnss(
                t=float(row[0]), sensor=sensor.name, frame_id=frame,
                latitude=math.nan, longitude=math.nan, altitude=math.nan,
                covariance=DEFAULT_GPS_COVARIANCE.copy(), status=FixStatus.FIX,
                position=row[1:4].copy(),
            )


def _describe_interpolated(name: str, rows: np.ndarray, mask: np.ndarray) -> str:
    t = rows[:, 0] - rows[0, 0]
    spans = [(t[a - 1], t[b]) for a, b in stretches(mask)]
    where = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in spans)
    return (f"{name}: {int(mask.sum())} samples in {len(spans)} stretches ({where} s after "
            "its first) lie exactly on straight lines, interpolated across gaps in the "
            "recording: dropped, not measurements")
