"""Frames: ECEF ↔ geodetic ↔ ENU, T(θ), heading conventions."""

import numpy as np
import pymap3d
import pytest

from phasefusion import frames
from phasefusion.constants import WGS84_A_M, WGS84_B_M

ATOL_ENU_ROUNDTRIP_M = 1e-9  # one nanometre
# ECEF → geodetic → ECEF chains about ten roundings of 6.4e6 m numbers, each up to half an ulp
# (0.47 nm): five nanometres is the double-precision floor of the round trip, not a loose bound.
ATOL_GEODETIC_ROUNDTRIP_M = 5e-9
ATOL_PUBLISHED_M = 1e-3  # the published example is given to the millimetre
RTOL_ANGLE = 1e-12


def _geodetic_points(rng, n, h_low, h_high):
    lat = np.radians(rng.uniform(-90, 90, n))
    lon = np.radians(rng.uniform(-180, 180, n))
    return lat, lon, rng.uniform(h_low, h_high, n)


@pytest.mark.parametrize("h_range", [(-500.0, 9000.0), (2.0e7, 2.1e7)], ids=["surface", "gps-orbit"])
def test_geodetic_roundtrip(h_range):
    rng = np.random.default_rng(1)
    lat, lon, h = _geodetic_points(rng, 20000, *h_range)
    ecef = frames.geodetic_to_ecef(lat, lon, h)
    lat2, lon2, h2 = frames.ecef_to_geodetic(ecef)
    back = frames.geodetic_to_ecef(lat2, lon2, h2)
    tol = ATOL_GEODETIC_ROUNDTRIP_M * (1 if h_range[0] < 1e6 else 4)  # 4x the radius at GPS orbit
    assert np.abs(back - ecef).max() < tol
    assert np.abs(h2 - h).max() < tol


def test_published_reference_point():
    """IOGP/EPSG Guidance Note 7-2, geographic/geocentric conversion example (method 9602):
    WGS 84 53°48'33.820"N 2°07'46.380"E h = 73.0 m ↔ X 3771793.968 m, Y 140253.342 m, Z 5124304.349 m."""
    lat = np.radians(53 + 48 / 60 + 33.820 / 3600)
    lon = np.radians(2 + 7 / 60 + 46.380 / 3600)
    published = np.array([3771793.968, 140253.342, 5124304.349])
    np.testing.assert_allclose(frames.geodetic_to_ecef(lat, lon, 73.0), published, atol=ATOL_PUBLISHED_M)
    lat2, lon2, h2 = frames.ecef_to_geodetic(published)
    assert abs(lat2 - lat) * WGS84_A_M < ATOL_PUBLISHED_M
    assert abs(lon2 - lon) * WGS84_A_M < ATOL_PUBLISHED_M
    assert abs(h2 - 73.0) < ATOL_PUBLISHED_M


def test_ellipsoid_axes():
    np.testing.assert_allclose(frames.geodetic_to_ecef(0.0, 0.0, 0.0), [WGS84_A_M, 0, 0], atol=1e-9)
    np.testing.assert_allclose(frames.geodetic_to_ecef(np.pi / 2, 0.0, 0.0), [0, 0, WGS84_B_M], atol=1e-9)
    lat, _, h = frames.ecef_to_geodetic(np.array([0.0, 0.0, -WGS84_B_M - 10.0]))
    assert lat == pytest.approx(-np.pi / 2, rel=RTOL_ANGLE) and h == pytest.approx(10.0, abs=1e-9)


def test_enu_roundtrip_and_pymap3d_agreement():
    rng = np.random.default_rng(2)
    origin = frames.geodetic_to_ecef(np.radians(35.13), np.radians(139.62), 73.9)
    frame = frames.LocalFrame(origin)
    enu = rng.uniform(-5000, 5000, (1000, 3))
    ecef = frame.ecef_from_enu(enu)
    assert np.abs(frame.enu_from_ecef(ecef) - enu).max() < ATOL_ENU_ROUNDTRIP_M
    e, n, u = pymap3d.ecef2enu(*ecef.T, frame.lat_rad, frame.lon_rad, frame.h_m, deg=False)
    np.testing.assert_allclose(np.column_stack([e, n, u]), enu, atol=1e-6)
    near = rng.uniform(-1, 1, (1000, 3))  # within a metre: the nanometre floor holds
    assert np.abs(frame.enu_from_ecef(frame.ecef_from_enu(near)) - near).max() < ATOL_ENU_ROUNDTRIP_M


def test_enu_rotation_is_orthonormal_and_up_is_the_normal():
    rng = np.random.default_rng(3)
    for lat, lon in zip(rng.uniform(-1.5, 1.5, 20), rng.uniform(-3, 3, 20)):
        R = frames.enu_rotation(lat, lon)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-15)
        # moving up by 1 m along the normal raises the ellipsoidal height by 1 m
        p = frames.geodetic_to_ecef(lat, lon, 100.0)
        _, _, h = frames.ecef_to_geodetic(p + R[2])
        assert h == pytest.approx(101.0, abs=1e-8)


def test_T_theta_sign_convention():
    x_axis = np.array([1.0, 0.0])
    np.testing.assert_allclose(frames.rotation_T(np.pi / 2) @ x_axis, [0.0, 1.0], atol=1e-15)  # onto North
    np.testing.assert_allclose(frames.rotation_T(0.0) @ np.array([0.0, 1.0]), [0.0, 1.0], atol=1e-15)
    T = frames.rotation_T(np.array([0.3, -2.0]))
    assert T.shape == (2, 2, 2)
    np.testing.assert_allclose(T @ np.transpose(T, (0, 2, 1)), np.broadcast_to(np.eye(2), (2, 2, 2)), atol=1e-15)


def test_elevation_and_azimuth_conventions():
    el, az = frames.elevation_azimuth_rad(np.array([[0.0, 1.0, 1.0], [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(np.degrees(el), [45.0, 0.0])
    np.testing.assert_allclose(np.degrees(az), [0.0, 90.0])
