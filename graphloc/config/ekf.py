"""Configuration of the robot_localization-style EKF (graphloc.ekf)."""

from __future__ import annotations

import numpy as np
from pydantic import field_validator

from graphloc.config.base import Duration, Model, Positive

# robot_localization's default process noise (ekf.yaml / filter_base defaults), diagonal.
DEFAULT_PROCESS_NOISE = (
    0.05, 0.05, 0.06, 0.03, 0.03, 0.06, 0.025, 0.025, 0.04, 0.01, 0.01, 0.02, 0.01, 0.01, 0.015,
)


def _square15(value: object, name: str) -> tuple[tuple[float, ...], ...]:
    a = np.asarray(value, dtype=float)
    if a.shape == (15,):
        a = np.diag(a)
    elif a.shape == (225,):
        a = a.reshape(15, 15)
    if a.shape != (15, 15):
        raise ValueError(f"{name} needs 15 diagonal values or 225 (15x15) values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite values")
    if (a.diagonal() < 0).any():
        raise ValueError(f"{name} has negative variances (its diagonal)")
    if np.abs(a - a.T).max() > 1e-9 * max(1.0, float(np.abs(a).max())):
        raise ValueError(f"{name} is not symmetric")
    return tuple(tuple(float(v) for v in row) for row in a)


class EkfConfig(Model):
    """robot_localization's filter parameters, under its names: frequency (Hz) of the timer,
    sensor_timeout (s), the 15x15 process noise and initial covariance, initial_state."""

    frequency: Positive = 30.0
    sensor_timeout: Positive | None = None  # None: 1 / frequency, as robot_localization
    process_noise_covariance: tuple[tuple[float, ...], ...] = _square15(
        DEFAULT_PROCESS_NOISE, "process_noise_covariance"
    )
    initial_estimate_covariance: tuple[tuple[float, ...], ...] = _square15(
        [1e-9] * 15, "initial_estimate_covariance"
    )
    dynamic_process_noise_covariance: bool = False
    initial_state: tuple[float, ...] | None = None  # 15 values; None: zeros
    # The node publishes its estimate carried to the current time at the estimate's twist
    # (trajectory.extrapolated), not at the newest stamp fused; every node, every estimator
    # (graphloc.ros.live). The estimator itself is not moved.
    predict_to_current_time: bool = False
    # graphloc, not ekf_node: a GNSS gate that has rejected every fix for this long (s)
    # lets the next one in, as the smoother's does (a drifted filter must not lock GNSS
    # out for good; ekf_node would). None: never.
    gnss_gate_reacquire: Duration | None = 10.0
    # ukf_node's sigma-point spread and weights (robot_localization's names and defaults;
    # the ekf ignores them): lambda = alpha^2 (15 + kappa) - 15, beta 2 for a Gaussian.
    alpha: float = 0.001
    kappa: float = 0.0
    beta: float = 2.0
    # graphloc, not a ukf_node parameter: True fuses as ukf.cpp does (the first update after
    # a prediction with the predicted sigma points, P shrunk by K P_zz K^T); False: the
    # textbook UKF (points regenerated at every update, P shrunk by K S K^T), the Kalman
    # filter on a linear model. See graphloc/ekf/ukf.py.
    ukf_letter: bool = True

    @field_validator("initial_state")
    @classmethod
    def _state15(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and len(v) != 15:  # (finite: the Model's rule)
            raise ValueError("initial_state needs 15 values (x y z roll pitch yaw vx "
                             "vy vz vroll vpitch vyaw ax ay az)")
        return v

    @field_validator("process_noise_covariance", "initial_estimate_covariance", mode="before")
    @classmethod
    def _matrix(cls, v: object, info) -> tuple[tuple[float, ...], ...]:  # noqa: ANN001
        return _square15(v, info.field_name)

    @field_validator("alpha")
    @classmethod
    def _alpha(cls, v: float) -> float:
        if not v > 0:
            raise ValueError("alpha must be > 0 (the sigma points' spread)")
        return v

    @field_validator("kappa")
    @classmethod
    def _kappa(cls, v: float) -> float:
        if not v > -15:
            raise ValueError("kappa must be > -15 (15 + kappa scales the covariance)")
        return v

    @property
    def Q(self) -> np.ndarray:  # noqa: N802 - the field's own symbol
        return np.array(self.process_noise_covariance)

    @property
    def P0(self) -> np.ndarray:  # noqa: N802
        return np.array(self.initial_estimate_covariance)

    @property
    def timeout(self) -> float:
        return self.sensor_timeout if self.sensor_timeout is not None else 1.0 / self.frequency
