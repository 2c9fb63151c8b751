"""WGS84 <-> local ENU about a datum. pymap3d does the geodesy."""

from __future__ import annotations

import numpy as np
import pymap3d

from graphloc.config import Datum


class LocalTangentPlane:
    """East-north-up metres about a geodetic datum (REP-105's local ENU world frame)."""

    def __init__(self, datum: Datum):
        self.datum = datum

    def to_enu(self, latitude, longitude, altitude) -> np.ndarray:
        """ENU (m) of one point, shape (3,), or of arrays of points, shape (M, 3)."""
        d = self.datum
        e, n, u = pymap3d.geodetic2enu(
            latitude, longitude, altitude, d.latitude, d.longitude, d.altitude
        )
        return np.stack(np.broadcast_arrays(e, n, u), axis=-1).astype(float)

    def to_geodetic(self, enu: np.ndarray) -> np.ndarray:
        """(latitude, longitude, altitude) of ENU points: shape (3,) or (M, 3)."""
        d = self.datum
        enu = np.asarray(enu, dtype=float)
        lat, lon, alt = pymap3d.enu2geodetic(
            enu[..., 0], enu[..., 1], enu[..., 2], d.latitude, d.longitude, d.altitude
        )
        return np.stack(np.broadcast_arrays(lat, lon, alt), axis=-1).astype(float)
