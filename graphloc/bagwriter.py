"""Write ROS logs with rosbags: ROS 2 MCAP (default), ROS 2 sqlite3, or a ROS 1 bag.

``BagWriter`` holds one rosbags writer and its type store (graphloc's, so ackermann_msgs is
known) and builds the standard messages from plain values: ``w.msg.imu(...)``,
``w.msg.navsatfix(...)``, ``w.msg.odometry(...)``, ``w.msg.odometry_from_state(...)``,
``w.msg.ackermann(...)``, ``w.msg.tf(...)``. Stamps are float seconds, as everywhere in
graphloc; they become integer nanoseconds here.

Many messages of one layout (a sensor's whole log, a trajectory) serialize at once with
``w.serialize_many``: rosbags lays out one template, numpy fills in every row; this is
what makes an hour of simulated sensors take seconds rather than a minute.

A path ending in ``.mcap`` becomes one bare MCAP file (rosbags' readers open it directly);
any other ROS 2 path becomes a bag directory with its metadata.yaml. /tf_static is written
latched: TRANSIENT_LOCAL durability in ROS 2, ``latching=1`` in ROS 1.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer

from graphloc.config import StaticTransform
from graphloc.errors import LogError
from graphloc.frames import Transform, matrix_to_quat
from graphloc.sources.msgtypes import typestore
from graphloc.trajectory import State, Trajectory

Format = Literal["mcap", "ros1", "sqlite3"]
FORMATS: tuple[str, ...] = ("mcap", "ros1", "sqlite3")

# A vector or quaternion as the writers take it: a tuple or a numpy array.
Vector = Sequence[float] | np.ndarray

IMU = "sensor_msgs/msg/Imu"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
ODOMETRY = "nav_msgs/msg/Odometry"
ACKERMANN = "ackermann_msgs/msg/AckermannDriveStamped"
TF = "tf2_msgs/msg/TFMessage"

# What a ROS 2 static_transform_publisher offers on /tf_static: late joiners get the message.
LATCHED_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=1,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=QosTime(0, 0),
    lifespan=QosTime(0, 0),
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=QosTime(0, 0),
    avoid_ros_namespace_conventions=False,
)

_NO_ORIENTATION = np.array([-1.0, 0, 0, 0, 0, 0, 0, 0, 0])  # REP-145: "no orientation"


def to_nanoseconds(t: float) -> int:
    """Float seconds -> integer nanoseconds, exact for the float given.

    ``round(t * 1e9)`` is not: at epoch times the product needs 61 bits of mantissa and is
    off by up to ~128 ns. Splitting off the whole seconds first loses nothing.
    """
    sec = math.floor(t)
    return sec * 1_000_000_000 + round((t - sec) * 1e9)


def _flat(cov: np.ndarray | Sequence[float] | None, n: int) -> np.ndarray:
    if cov is None:
        return np.zeros(n * n)
    a = np.asarray(cov, dtype=np.float64).reshape(-1)
    if a.size != n * n:
        raise ValueError(f"a {n}x{n} covariance has {n * n} entries, got {a.size}")
    return a


def stamps_to_nanoseconds(t: np.ndarray) -> np.ndarray:
    """``to_nanoseconds`` over an array (int64), the same value for each element."""
    t = np.asarray(t, dtype=np.float64)
    sec = np.floor(t)
    return sec.astype(np.int64) * 1_000_000_000 + np.round((t - sec) * 1e9).astype(np.int64)


def _sentinels(first: int, n: int, dtype: np.dtype) -> np.ndarray:
    """n numbers whose bytes are unlikely anywhere else in a message: 1 + k 2^-40 (float64)
    or 1 + k 2^-20 (float32) for k = first + 1, ..., first + n."""
    k = np.arange(first + 1, first + 1 + n, dtype=np.float64)
    step = 2.0**-20 if dtype == np.float32 else 2.0**-40
    return (1.0 + k * step).astype(dtype)


def _find_once(data: bytes, pattern: bytes, what: str) -> int:
    at = data.find(pattern)
    if at < 0 or data.find(pattern, at + 1) >= 0:
        raise ValueError(f"{what} is not at one place in the serialized template")
    return at


class Messages:
    """Builders of standard messages for one ROS version's type store."""

    def __init__(self, ros_version: int):
        self.ros_version = ros_version
        self.store = typestore(ros_version)  # ackermann_msgs and tf2_msgs included
        t = self.store.types
        self._time = t["builtin_interfaces/msg/Time"]
        self._header = t["std_msgs/msg/Header"]
        self._vec = t["geometry_msgs/msg/Vector3"]
        self._point = t["geometry_msgs/msg/Point"]
        self._quat = t["geometry_msgs/msg/Quaternion"]
        self._pose = t["geometry_msgs/msg/Pose"]
        self._pose_cov = t["geometry_msgs/msg/PoseWithCovariance"]
        self._twist = t["geometry_msgs/msg/Twist"]
        self._twist_cov = t["geometry_msgs/msg/TwistWithCovariance"]
        self._transform = t["geometry_msgs/msg/Transform"]
        self._transform_stamped = t["geometry_msgs/msg/TransformStamped"]
        self._imu = t[IMU]
        self._fix = t[NAVSATFIX]
        self._fix_status = t["sensor_msgs/msg/NavSatStatus"]
        self._odom = t[ODOMETRY]
        self._drive = t["ackermann_msgs/msg/AckermannDrive"]
        self._drive_stamped = t[ACKERMANN]
        self._tf = t[TF]

    def header(self, t: float, frame_id: str) -> Any:
        sec, nanosec = divmod(to_nanoseconds(t), 1_000_000_000)
        stamp = self._time(sec=sec, nanosec=nanosec)
        if self.ros_version == 1:
            return self._header(seq=0, stamp=stamp, frame_id=frame_id)
        return self._header(stamp=stamp, frame_id=frame_id)

    def _vector(self, v: Vector) -> Any:
        return self._vec(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _quaternion(self, q: Vector) -> Any:
        return self._quat(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def imu(
        self,
        t: float,
        frame_id: str,
        angular_velocity: Vector,
        linear_acceleration: Vector,
        angular_velocity_covariance: np.ndarray | None = None,
        linear_acceleration_covariance: np.ndarray | None = None,
        orientation: Vector | None = None,
        orientation_covariance: np.ndarray | None = None,
    ) -> Any:
        """sensor_msgs/Imu; without ``orientation`` its covariance is marked -1 (not given)."""
        if orientation is None:
            q: Vector = (0.0, 0.0, 0.0, 1.0)
            q_cov = _NO_ORIENTATION
        else:
            q, q_cov = orientation, _flat(orientation_covariance, 3)
        return self._imu(
            header=self.header(t, frame_id),
            orientation=self._quaternion(q),
            orientation_covariance=q_cov,
            angular_velocity=self._vector(angular_velocity),
            angular_velocity_covariance=_flat(angular_velocity_covariance, 3),
            linear_acceleration=self._vector(linear_acceleration),
            linear_acceleration_covariance=_flat(linear_acceleration_covariance, 3),
        )

    def navsatfix(
        self,
        t: float,
        frame_id: str,
        latitude: float,
        longitude: float,
        altitude: float,
        covariance: np.ndarray | None,
        status: int = 0,
        service: int = 1,
    ) -> Any:
        """sensor_msgs/NavSatFix; a given covariance is COVARIANCE_TYPE_KNOWN (3)."""
        return self._fix(
            header=self.header(t, frame_id),
            status=self._fix_status(status=int(status), service=int(service)),
            latitude=float(latitude),
            longitude=float(longitude),
            altitude=float(altitude),
            position_covariance=_flat(covariance, 3),
            position_covariance_type=0 if covariance is None else 3,
        )

    def odometry(
        self,
        t: float,
        frame_id: str,
        child_frame_id: str,
        position: Vector,
        orientation: Vector,
        linear_velocity: Vector,
        angular_velocity: Vector,
        pose_covariance: np.ndarray | None = None,
        twist_covariance: np.ndarray | None = None,
    ) -> Any:
        """nav_msgs/Odometry: pose in ``frame_id``, twist in ``child_frame_id``."""
        pose = self._pose(
            position=self._point(x=float(position[0]), y=float(position[1]),
                                 z=float(position[2])),
            orientation=self._quaternion(orientation),
        )
        twist = self._twist(linear=self._vector(linear_velocity),
                            angular=self._vector(angular_velocity))
        return self._odom(
            header=self.header(t, frame_id),
            child_frame_id=child_frame_id,
            pose=self._pose_cov(pose=pose, covariance=_flat(pose_covariance, 6)),
            twist=self._twist_cov(twist=twist, covariance=_flat(twist_covariance, 6)),
        )

    def odometry_from_state(
        self, state: State, frame_id: str = "odom", child_frame_id: str = "base_link"
    ) -> Any:
        """An estimate as nav_msgs/Odometry (what robot_localization publishes as
        /odometry/filtered). Missing covariances are written as zeros."""
        return self.odometry(
            state.t, frame_id, child_frame_id, state.position, state.orientation,
            state.linear_velocity, state.angular_velocity,
            state.pose_covariance, state.twist_covariance,
        )

    def ackermann(
        self,
        t: float,
        frame_id: str,
        speed: float,
        steering_angle: float,
        steering_angle_velocity: float = 0.0,
        acceleration: float = 0.0,
        jerk: float = 0.0,
    ) -> Any:
        """ackermann_msgs/AckermannDriveStamped (float32 fields)."""
        drive = self._drive(
            steering_angle=float(steering_angle),
            steering_angle_velocity=float(steering_angle_velocity),
            speed=float(speed),
            acceleration=float(acceleration),
            jerk=float(jerk),
        )
        return self._drive_stamped(header=self.header(t, frame_id), drive=drive)

    def tf(self, t: float, transforms: Iterable[StaticTransform]) -> Any:
        """tf2_msgs/TFMessage with one TransformStamped (parent <- child) per transform."""
        items = []
        for st in transforms:
            tr = Transform.from_config(st)
            items.append(
                self._transform_stamped(
                    header=self.header(t, st.parent),
                    child_frame_id=st.child,
                    transform=self._transform(
                        translation=self._vector(tr.translation),
                        rotation=self._quaternion(matrix_to_quat(tr.rotation)),
                    ),
                )
            )
        return self._tf(transforms=items)


class BagWriter:
    """A ROS log being written: ``with BagWriter("run.mcap") as w: w.write(topic, ...)``."""

    def __init__(self, path: str | Path, fmt: Format = "mcap"):
        if fmt not in FORMATS:
            raise ValueError(f"unknown log format '{fmt}'; choose from {', '.join(FORMATS)}")
        self.path = Path(path)
        self.fmt = fmt
        if self.path.exists():
            raise LogError("exists already; rosbags writes new logs only", self.path)
        self.msg = Messages(1 if fmt == "ros1" else 2)
        self._connections: dict[str, Any] = {}
        self._tmpdir: Path | None = None
        self._writer: Ros1Writer | Ros2Writer
        if fmt == "ros1":
            self._writer = Ros1Writer(self.path)
        elif fmt == "mcap" and self.path.suffix == ".mcap":
            # rosbags writes <dir>/<dir>.mcap plus metadata.yaml; keep only the MCAP file.
            self._tmpdir = Path(tempfile.mkdtemp(prefix=".bagwriter-", dir=self.path.parent))
            bag_dir = self._tmpdir / self.path.stem
            self._writer = Ros2Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        else:
            plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
            self._writer = Ros2Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._serialize = (
            self.msg.store.serialize_ros1 if fmt == "ros1" else self.msg.store.serialize_cdr
        )

    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        if topic in self._connections:
            return
        store = self.msg.store
        if isinstance(self._writer, Ros1Writer):
            conn = self._writer.add_connection(
                topic, msgtype, typestore=store, latching=1 if latched else None
            )
        else:
            qos = (LATCHED_QOS,) if latched else ()
            conn = self._writer.add_connection(
                topic, msgtype, typestore=store, offered_qos_profiles=qos
            )
        self._connections[topic] = conn

    def write(self, topic: str, msgtype: str, msg: Any, t: float) -> None:
        """Serialize ``msg`` and record it on ``topic`` at log time ``t`` (float seconds)."""
        if topic not in self._connections:
            self.add_topic(topic, msgtype)
        self._writer.write(
            self._connections[topic], to_nanoseconds(t), self._serialize(msg, msgtype)
        )

    def serialize(self, msgtype: str, msg: Any) -> memoryview:
        return self._serialize(msg, msgtype)

    def serialize_many(
        self, msgtype: str, build: Callable[..., Any], t: np.ndarray, **columns: np.ndarray
    ) -> np.ndarray:
        """Serialize N messages of one fixed layout at once: an (N, size) uint8 array.

        ``build(t, **values)`` makes one message with ``self.msg`` from a stamp and one row
        of each column ((N,) or (N, k) arrays; float32 columns fill float32 fields). The
        layout must not depend on the values (fixed frame ids and array sizes), as with
        Imu, NavSatFix, Odometry and AckermannDriveStamped. rosbags serializes one template
        whose numbers are unique sentinels, which locates every number's bytes; numpy then
        writes all rows' numbers there. The first and last rows are checked against
        rosbags' own serialization of the same values.
        """
        t = np.asarray(t, dtype=np.float64)
        n = len(t)
        cols = {k: np.asarray(v) for k, v in columns.items()}
        cols = {k: v if v.dtype == np.float32 else v.astype(np.float64) for k, v in cols.items()}
        marks: dict[str, np.ndarray] = {}
        for k, v in cols.items():
            size = int(np.prod(v.shape[1:], dtype=int))
            marks[k] = _sentinels(sum(m.size for m in marks.values()), size,
                                  v.dtype).reshape(v.shape[1:])
        t_mark = 1_234_567_890.5
        template = bytes(self._serialize(build(t_mark, **marks), msgtype))
        out = np.empty((n, len(template)), dtype=np.uint8)
        out[:] = np.frombuffer(template, dtype=np.uint8)
        ns_mark = to_nanoseconds(t_mark)
        stamp_mark = np.array(divmod(ns_mark, 1_000_000_000), dtype="<u4").tobytes()
        at = _find_once(template, stamp_mark, "the header stamp")
        sec, nanosec = np.divmod(stamps_to_nanoseconds(t), 1_000_000_000)
        out[:, at:at + 8] = np.column_stack([sec, nanosec]).astype("<u4").view(np.uint8)
        for k, v in cols.items():
            flat = v.reshape(n, -1)
            le = flat.astype(flat.dtype.newbyteorder("<"))
            width = flat.dtype.itemsize
            for j, mark in enumerate(marks[k].reshape(-1)):
                at = _find_once(template, mark.astype(mark.dtype.newbyteorder("<")).tobytes(),
                                f"{k}[{j}]")
                out[:, at:at + width] = le[:, j:j + 1].view(np.uint8)
        for i in {0, n - 1} if n else ():
            row = {k: v[i] for k, v in cols.items()}
            if bytes(self._serialize(build(float(t[i]), **row), msgtype)) != out[i].tobytes():
                raise RuntimeError(f"bulk serialization of {msgtype} differs from rosbags'")
        return out

    def write_trajectory(self, topic: str, trajectory: Trajectory, frame_id: str = "odom",
                         child_frame_id: str = "base_link") -> None:
        """A whole trajectory as nav_msgs/Odometry, serialized in bulk (pose covariance
        when the trajectory has one, zeros otherwise; the twist covariance is zeros)."""
        m = self.msg
        n = len(trajectory)
        cov = (trajectory.pose_covariance if trajectory.pose_covariance is not None
               else np.zeros((n, 6, 6)))

        def build(t: float, p: Any, q: Any, v: Any, w: Any, c: Any) -> Any:
            return m.odometry(t, frame_id, child_frame_id, p, q, v, w, c)

        self.add_topic(topic, ODOMETRY)
        rows = self.serialize_many(
            ODOMETRY, build, trajectory.t, p=trajectory.position, q=trajectory.orientation,
            v=trajectory.linear_velocity, w=trajectory.angular_velocity, c=cov)
        for t_ns, row in zip(stamps_to_nanoseconds(trajectory.t).tolist(), rows, strict=True):
            self.write_serialized(topic, row.data, t_ns)

    def write_serialized(self, topic: str, data: bytes | memoryview, t_ns: int) -> None:
        """Record already serialized bytes (``add_topic`` first) at log time ``t_ns``."""
        self._writer.write(self._connections[topic], t_ns, data)

    def write_tf_static(self, transforms: Sequence[StaticTransform], t: float,
                        topic: str = "/tf_static") -> None:
        """All static transforms in one latched TFMessage, as static_transform_publisher."""
        self.add_topic(topic, TF, latched=True)
        self.write(topic, TF, self.msg.tf(t, transforms), t)

    def close(self) -> None:
        self._writer.close()
        if self._tmpdir is not None:
            mcap = self._tmpdir / self.path.stem / f"{self.path.stem}.mcap"
            shutil.move(mcap, self.path)
            shutil.rmtree(self._tmpdir)
            self._tmpdir = None

    def abort(self) -> None:
        """Close after an error and remove what was written."""
        try:
            self._writer.close()
        except Exception:  # noqa: BLE001 - the original error matters, not this one
            pass
        for p in (self._tmpdir, self.path):
            if p is not None and p.exists():
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        self._tmpdir = None

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
