"""A GNSS receiver's error: white noise plus a slowly wandering bias (both families use it).

A code receiver's position error is mostly not white: satellite orbit and clock residuals
and the ionospheric and tropospheric delays change over minutes, and a fix at 1-10 Hz
repeats most of the last one's error. The covariance it reports is the error's total,
stationary variance. An estimator that takes every fix as independent averages many of
them, believes the average, and grows overconfident, the more so the longer it smooths.

Here that total splits into a white part and a first-order Gauss-Markov bias
b(t+dt) = phi b(t) + w, phi = exp(-dt / tau), whose stationary variance is the share
``bias_fraction`` of the reported one. The receiver classes and where their numbers come from:

- ``code``: standalone, SBAS or DGPS fixes (NavSatStatus FIX, SBAS_FIX). Three quarters of
  the reported variance in the bias, correlation time 60 s: the residual ionospheric,
  tropospheric and orbit errors of a single-frequency receiver, the SBAS corrections and
  multipath on a moving vehicle change over a minute or more, its noise from fix to fix.
  husky_bag1's SBAS fixes are of this kind: they scatter 0.12 m about a 2 s smooth path
  while reporting 0.8 m. These are round figures
  for a class, not a fit to any one receiver; set ``gnss_bias_fraction`` and
  ``gnss_bias_time_constant`` where a receiver's are known.
- ``rtk``: carrier-phase fixes (GBAS_FIX): centimetre errors, half of them correlated over
  about 30 s (multipath on the carrier and the reference station's residuals).
- ``white``: no bias; the reported covariance is white noise (robot_localization's view).

``auto`` takes ``rtk`` for a GBAS_FIX receiver and ``code`` otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

ErrorClass = Literal["auto", "white", "code", "rtk"]

GBAS_FIX = 2  # sensor_msgs/NavSatStatus


@dataclass(frozen=True)
class GnssErrorModel:
    """White + Gauss-Markov split of a receiver's reported covariance."""

    name: str
    bias_fraction: float  # share of the reported variance that is bias, 0..1
    time_constant: float  # s

    def split(self, reported: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(white, stationary bias) covariances of a fix reporting ``reported`` (3x3)."""
        reported = np.asarray(reported, dtype=float)
        return (1.0 - self.bias_fraction) * reported, self.bias_fraction * reported

    def phi(self, dt: float) -> float:
        """The bias's correlation over ``dt`` seconds."""
        return math.exp(-max(dt, 0.0) / self.time_constant)


CLASSES: dict[str, GnssErrorModel | None] = {
    "white": None,
    "code": GnssErrorModel("code", 0.75, 60.0),
    "rtk": GnssErrorModel("rtk", 0.5, 30.0),
}


def error_model(error_class: str, status: int, bias_fraction: float | None = None,
                time_constant: float | None = None) -> GnssErrorModel | None:
    """The model of a receiver of ``error_class`` (``auto``: from the first fix's
    ``status``), with the configuration's overrides. None: white errors (also a bias share
    of 0, which would leave a bias of zero variance)."""
    if error_class == "auto":
        error_class = "rtk" if status >= GBAS_FIX else "code"
    base = CLASSES[error_class]
    if base is None or bias_fraction == 0.0:
        return None
    return GnssErrorModel(
        base.name,
        base.bias_fraction if bias_fraction is None else bias_fraction,
        base.time_constant if time_constant is None else time_constant,
    )
