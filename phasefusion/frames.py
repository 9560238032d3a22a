"""Frames: WGS-84 ECEF, geodetic, and the local ENU frame at the reference antenna; eq. (1)'s T(θ).

Conventions (written once here and in the README):

- ECEF is WGS-84 Earth-centred, Earth-fixed, metres. Geodetic latitude/longitude in radians at the
  API unless a name says ``_deg``; ellipsoidal height in metres.
- ENU is East-North-Up at the reference antenna's geodetic position; the state's baseline
  ``r_enu_m`` is reference→rover antenna in that frame.
- Angles in the horizontal plane are measured from East, counter-clockwise seen from above
  (``theta_rad``, eq. (1)); course over ground is the navigator's convention, from North, clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pymap3d

from .constants import WGS84_A_M, WGS84_B_M, WGS84_E2, WGS84_F

_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


def geodetic_to_ecef(lat_rad, lon_rad, h_m) -> np.ndarray:
    """ECEF position (..., 3) in metres of geodetic coordinates (radians, metres)."""
    x, y, z = pymap3d.geodetic2ecef(
        np.asarray(lat_rad, float), np.asarray(lon_rad, float), np.asarray(h_m, float),
        ell=_WGS84, deg=False,
    )
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(ecef_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geodetic latitude, longitude (radians) and ellipsoidal height (m) of ECEF points (..., 3).

    Bowring's iteration on the reduced latitude (Bowring 1976, two steps reach double precision from
    the Earth's surface to GPS orbit), with the height taken along the normal from the foot point so
    that it does not cancel large terms. Written here rather than taken from pymap3d because
    pymap3d's ``ecef2geodetic`` loses accuracy far from the surface, at GPS orbital radius.
    """
    ecef = np.asarray(ecef_m, dtype=float)
    x, y, z = ecef[..., 0], ecef[..., 1], ecef[..., 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    for _ in range(2):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
        lat = np.arctan2(z + _EP2 * WGS84_B_M * np.sin(beta) ** 3,
                         p - WGS84_E2 * WGS84_A_M * np.cos(beta) ** 3)
    beta = np.arctan2((1.0 - WGS84_F) * np.sin(lat), np.cos(lat))
    h = (p - WGS84_A_M * np.cos(beta)) * np.cos(lat) + (z - WGS84_B_M * np.sin(beta)) * np.sin(lat)
    return lat, lon, h


def enu_rotation(lat_rad, lon_rad) -> np.ndarray:
    """Rotation R (3, 3), or (..., 3, 3) for arrays, with v_enu = R v_ecef at latitude, longitude."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    zero = np.zeros_like(sl)
    rows = [[-so, co, zero], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]]
    return np.moveaxis(np.array(rows, dtype=float), (0, 1), (-2, -1))


@dataclass(frozen=True)
class LocalFrame:
    """The ENU frame at a reference antenna.

    Attributes:
        origin_ecef_m: (3,) reference antenna ECEF position, metres.
        lat_rad, lon_rad, h_m: its geodetic coordinates.
        enu_R_ecef: (3, 3) rotation taking ECEF vectors into ENU.
    """

    origin_ecef_m: np.ndarray
    lat_rad: float = field(init=False)
    lon_rad: float = field(init=False)
    h_m: float = field(init=False)
    enu_R_ecef: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        origin = np.array(self.origin_ecef_m, dtype=float).reshape(3)
        origin.setflags(write=False)
        lat, lon, h = ecef_to_geodetic(origin)
        rot = enu_rotation(lat, lon)
        rot.setflags(write=False)
        object.__setattr__(self, "origin_ecef_m", origin)
        object.__setattr__(self, "lat_rad", float(lat))
        object.__setattr__(self, "lon_rad", float(lon))
        object.__setattr__(self, "h_m", float(h))
        object.__setattr__(self, "enu_R_ecef", rot)

    def enu_from_ecef(self, ecef_m) -> np.ndarray:
        """ENU positions (..., 3) relative to the origin of ECEF positions (..., 3)."""
        return (np.asarray(ecef_m, float) - self.origin_ecef_m) @ self.enu_R_ecef.T

    def ecef_from_enu(self, enu_m) -> np.ndarray:
        """ECEF positions (..., 3) of ENU positions (..., 3) relative to the origin."""
        return np.asarray(enu_m, float) @ self.enu_R_ecef + self.origin_ecef_m

    def enu_vector_from_ecef(self, vec_ecef) -> np.ndarray:
        """Rotate free vectors (velocities, lines of sight) from ECEF into ENU."""
        return np.asarray(vec_ecef, float) @ self.enu_R_ecef.T


def rotation_T(theta_rad) -> np.ndarray:
    """Eq. (1): T(θ) (..., 2, 2) taking accelerometer (x, y) into (East, North).

    θ is the angle from East to the accelerometer x axis, counter-clockwise seen from above, so
    θ = 90° maps x onto North.
    """
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def elevation_azimuth_rad(los_enu) -> tuple[np.ndarray, np.ndarray]:
    """Elevation and azimuth (from North, clockwise) of ENU line-of-sight vectors (..., 3)."""
    los = np.asarray(los_enu, float)
    horizontal = np.hypot(los[..., 0], los[..., 1])
    elevation = np.arctan2(los[..., 2], horizontal)
    azimuth = np.mod(np.arctan2(los[..., 0], los[..., 1]), 2.0 * np.pi)
    return elevation, azimuth
