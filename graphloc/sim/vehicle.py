"""An Ackermann vehicle driven by a script of manoeuvres: the simulator's ground truth.

The vehicle has a speed controller with acceleration limits and a steering actuator with
angle and rate limits. Over each simulation step (``1 / rate`` s) the steering angle is
held and the speed changes linearly; the bicycle model's path curvature, tan(delta) / L,
does not depend on the speed, so the rear axle moves on an exact circular arc whose length
is the mean speed times dt. ``graphloc.kinematics.integrate`` gives that arc: the ground
truth satisfies the Ackermann constraint (no lateral velocity at the rear axle) to
numerical precision, unless wheel slip is switched on.

Wheel slip (optional): the ground speed is ``speed_scale`` times the wheel speed the chassis
measures, and the rear axle side-slips at ``lateral_gain * v * yaw_rate`` (m/s, a tyre's
cornering compliance: proportional to the lateral acceleration).

Motion is planar at a constant height; roll and pitch are zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from graphloc import kinematics
from graphloc.config.base import Model


class Slip(Model):
    speed_scale: float = 1.0  # ground speed / wheel speed
    lateral_gain: float = 0.0  # s: side-slip velocity per unit lateral acceleration (m/s^2)


class VehicleSpec(Model):
    wheelbase: float = Field(2.7, gt=0)  # m, rear axle to front axle
    max_steering_deg: float = Field(35.0, gt=0, lt=90)
    max_steering_rate_deg: float = Field(60.0, gt=0)  # deg/s
    max_accel: float = Field(2.0, gt=0)  # m/s^2, speeding up
    max_decel: float = Field(4.0, gt=0)  # m/s^2, braking
    slip: Slip = Slip()

    @property
    def max_steering(self) -> float:
        return math.radians(self.max_steering_deg)

    @property
    def max_steering_rate(self) -> float:
        return math.radians(self.max_steering_rate_deg)


class Drive(Model):
    """Drive at ``speed`` (m/s) until ``distance`` (m of path), ``duration`` (s) or a heading
    change of ``angle_deg`` is reached, steering straight, to ``steering_deg`` or onto a
    circle of ``radius`` (m, centre to the left when positive).

    ``drive`` and ``turn`` take a signed speed (negative: backwards); ``reverse`` takes the
    speed's magnitude and drives backwards. ``accel`` overrides the vehicle's limits.
    """

    kind: Literal["drive", "turn", "reverse"]
    speed: float
    distance: float | None = Field(None, gt=0)
    duration: float | None = Field(None, gt=0)
    angle_deg: float | None = Field(None, gt=0)
    radius: float | None = None
    steering_deg: float | None = None
    accel: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _consistent(self) -> Drive:
        ends = [k for k in ("distance", "duration", "angle_deg") if getattr(self, k) is not None]
        if len(ends) != 1:
            raise ValueError("give exactly one of distance, duration, angle_deg")
        if self.radius is not None and self.steering_deg is not None:
            raise ValueError("give radius or steering_deg, not both")
        if self.radius == 0:
            raise ValueError("radius must not be 0")
        if self.kind == "turn" and self.radius is None and not self.steering_deg:
            raise ValueError("a turn needs a radius or a non-zero steering_deg")
        if self.kind == "reverse" and self.speed <= 0:
            raise ValueError("reverse takes the speed's magnitude (> 0)")
        if ends[0] in ("distance", "angle_deg") and self.speed == 0:
            raise ValueError(f"{ends[0]} is never reached at speed 0")
        if ends[0] == "angle_deg" and self.radius is None and not self.steering_deg:
            raise ValueError("angle_deg is never reached driving straight")
        return self

    def target_speed(self) -> float:
        return -abs(self.speed) if self.kind == "reverse" else self.speed

    def target_steering(self, wheelbase: float) -> float:
        if self.radius is not None:
            return kinematics.steering_for_radius(self.radius, wheelbase)
        return math.radians(self.steering_deg or 0.0)


class Stop(Model):
    """Brake to standstill (at ``decel`` m/s^2, default the vehicle's limit), then hold."""

    kind: Literal["stop"]
    decel: float | None = Field(None, gt=0)
    hold: float = Field(0.0, ge=0)  # s at standstill


class Wait(Model):
    """Stand still for ``duration`` s (braking first if moving); the steering may move."""

    kind: Literal["wait"]
    duration: float = Field(gt=0)
    steering_deg: float | None = None


Manoeuvre = Annotated[Drive | Stop | Wait, Field(discriminator="kind")]


@dataclass(frozen=True, slots=True)
class Truth:
    """The vehicle's state at every simulation step, t in s from the start.

    Over [t[k], t[k+1]) the steering is ``steering[k]`` and the speed changes at ``accel[k]``.
    ``speed`` and ``lateral_velocity`` are the body velocity of base_link (rear axle) over
    the ground; ``wheel_speed`` is what the wheels turn at (they differ only with slip).
    """

    t: np.ndarray  # (N,)
    position: np.ndarray  # (N, 3) local ENU, m
    yaw: np.ndarray  # (N,) rad, not wrapped
    speed: np.ndarray  # (N,) m/s, body x
    lateral_velocity: np.ndarray  # (N,) m/s, body y
    yaw_rate: np.ndarray  # (N,) rad/s
    accel: np.ndarray  # (N,) m/s^2, d(speed)/dt over the step
    steering: np.ndarray  # (N,) rad
    wheel_speed: np.ndarray  # (N,) m/s
    rate: float
    wheelbase: float

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def body_acceleration(self) -> np.ndarray:
        """(N, 3) inertial acceleration of base_link in base_link coordinates (no gravity).

        For planar motion with body velocity (vx, vy) and yaw rate w:
        a = (dvx/dt - w vy, dvy/dt + w vx, 0).
        """
        dt = 1.0 / self.rate
        vy_dot = np.gradient(self.lateral_velocity, dt) if len(self) > 1 else 0.0 * self.t
        w = self.yaw_rate
        return np.column_stack(
            [self.accel - w * self.lateral_velocity, vy_dot + w * self.speed, 0.0 * self.t]
        )

    def angular_acceleration(self) -> np.ndarray:
        """(N, 3) body angular acceleration; the steering steps are spread by differencing."""
        dt = 1.0 / self.rate
        wz_dot = np.gradient(self.yaw_rate, dt) if len(self) > 1 else 0.0 * self.t
        return np.column_stack([0.0 * self.t, 0.0 * self.t, wz_dot])


def _step_towards(value: float, target: float, max_step: float) -> float:
    return value + max(-max_step, min(max_step, target - value))


class _Progress:
    """How far the running manoeuvre has got: time, path length and heading change."""

    def __init__(self, t: float, yaw: float):
        self.t0, self.yaw0, self.path = t, yaw, 0.0
        self.still_since: float | None = None  # since when the vehicle has stood still

    def done(self, m: Drive | Stop | Wait, t: float, yaw: float, speed: float) -> bool:
        eps = 1e-9
        if isinstance(m, Drive):
            if m.distance is not None:
                return self.path >= m.distance - eps
            if m.duration is not None:
                return t - self.t0 >= m.duration - eps
            return abs(yaw - self.yaw0) >= math.radians(m.angle_deg or 0.0) - eps
        if isinstance(m, Wait):
            return t - self.t0 >= m.duration - eps
        if speed != 0.0:
            self.still_since = None
            return False
        if self.still_since is None:
            self.still_since = t
        return t - self.still_since >= m.hold - eps


def drive(
    script: Sequence[Drive | Stop | Wait],
    vehicle: VehicleSpec,
    rate: float,
    initial: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
) -> Truth:
    """Run ``script`` from ``initial`` (x, y, z, yaw) at rest; the ground truth at ``rate`` Hz.

    Without ``duration`` the script runs once. With it, the script is cut at ``duration`` s
    or, if it ends sooner, run again from where the vehicle stands until ``duration``.
    """
    if not script:
        raise ValueError("the script has no manoeuvres")
    dt = 1.0 / rate
    wheelbase = vehicle.wheelbase
    scale, lateral_gain = vehicle.slip.speed_scale, vehicle.slip.lateral_gain
    max_steer, max_steer_step = vehicle.max_steering, vehicle.max_steering_rate * dt
    last = None if duration is None else round(duration * rate)
    pose = np.array([initial[0], initial[1], initial[3]], dtype=float)
    z = float(initial[2])
    v = steer = 0.0  # wheel speed and steering angle
    rows: list[tuple[float, ...]] = []
    index, k = 0, 0
    m = script[0]
    prog = _Progress(0.0, pose[2])
    while True:
        t = k / rate
        # Finish manoeuvres whose goal is met (several, if some are already met).
        for _ in range(len(script) + 1):
            if not prog.done(m, t, pose[2], v):
                break
            index += 1
            if index == len(script) and last is None:
                break
            m = script[index % len(script)]
            prog = _Progress(t, pose[2])
        else:
            raise ValueError("every manoeuvre of the script is done at once: it never moves")
        finished = index == len(script) and last is None
        if last is not None and k > last:
            break

        # Controls over [t, t + dt): steering towards its target, speed towards its target.
        if isinstance(m, Drive):
            v_target, steer_target = m.target_speed(), m.target_steering(wheelbase)
            up = down = m.accel
        else:
            v_target, steer_target = 0.0, None
            up = down = m.decel if isinstance(m, Stop) else None
            if isinstance(m, Wait) and m.steering_deg is not None:
                steer_target = math.radians(m.steering_deg)
        if finished:
            v_target, steer_target = 0.0, None
        if steer_target is not None:
            steer = _step_towards(steer, max(-max_steer, min(max_steer, steer_target)),
                                  max_steer_step)
        speeding_up = abs(v_target) > abs(v) and v * v_target >= 0.0
        limit = (up or vehicle.max_accel) if speeding_up else (down or vehicle.max_decel)
        a = max(-limit, min(limit, (v_target - v) / dt))
        if v != 0.0 and (v + a * dt) * v < 0.0:
            a = -v / dt  # a gearbox stops before it reverses

        ground_v = scale * v
        w = kinematics.yaw_rate(ground_v, steer, wheelbase)
        vy = lateral_gain * ground_v * w
        rows.append((t, pose[0], pose[1], pose[2], ground_v, vy, w, scale * a, steer, v))
        if finished:
            break

        # The step: an exact arc at the mean speed (curvature is fixed by the steering).
        v_mean = v + 0.5 * a * dt
        yaw0 = pose[2]
        pose = kinematics.integrate(pose, scale * v_mean, steer, wheelbase, dt)
        if lateral_gain:
            w_mean = kinematics.yaw_rate(scale * v_mean, steer, wheelbase)
            side = lateral_gain * scale * v_mean * w_mean * dt
            mid = 0.5 * (yaw0 + pose[2])
            pose = pose + np.array([-math.sin(mid) * side, math.cos(mid) * side, 0.0])
        prog.path += abs(v_mean) * dt
        v = 0.0 if abs(v + a * dt) < 1e-12 else v + a * dt
        k += 1
        if progress is not None and last and k % 10000 == 0:
            progress(k / last)

    data = np.array(rows, dtype=float)
    return Truth(
        t=data[:, 0],
        position=np.column_stack([data[:, 1], data[:, 2], np.full(len(data), z)]),
        yaw=data[:, 3],
        speed=data[:, 4],
        lateral_velocity=data[:, 5],
        yaw_rate=data[:, 6],
        accel=data[:, 7],
        steering=data[:, 8],
        wheel_speed=data[:, 9],
        rate=rate,
        wheelbase=wheelbase,
    )
