"""Configuration of the factor-graph smoother (graphloc.graph)."""

from __future__ import annotations

from typing import Literal

from graphloc.config.base import Model

Backend = Literal["isam2", "fixed_lag", "batch", "batch_fixed_lag"]


class GraphConfig(Model):
    backend: Backend = "isam2"
    keyframe_period: float = 0.1  # s between keyframes
    lag: float = 5.0  # s, fixed-lag window
    factorization: Literal["QR", "CHOLESKY"] = "QR"  # CHOLESKY fails on IMU graphs (notes)
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 1
