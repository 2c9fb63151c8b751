"""WGS84 <-> local ENU about a datum. pymap3d does the geodesy."""

from __future__ import annotations

import numpy as np
import pymap3d

from graphloc.config import Datum


class LocalTangentPlane:
    """East-north-up metres about a geodetic datum (REP-105's local ENU world frame)."""

    def __init__(self, datum: Datum):
        self.datum = datum

    def to_enu(self, latitude: float, longitude: float, altitude: float) -> np.ndarray:
        d = self.datum
        e, n, u = pymap3d.geodetic2enu(
            latitude, longitude, altitude, d.latitude, d.longitude, d.altitude
        )
        return np.array([e, n, u], dtype=float)

    def to_geodetic(self, enu: np.ndarray) -> tuple[float, float, float]:
        d = self.datum
        lat, lon, alt = pymap3d.enu2geodetic(*enu, d.latitude, d.longitude, d.altitude)
        return float(lat), float(lon), float(alt)
