"""Code solution: single-receiver least squares for position and clock at every epoch.

By default L1 code, P1 - c·T_GD, with the broadcast (Klobuchar) ionosphere, as receivers and
RTKLIB do; with ``dual_frequency`` the ionosphere-free P_IF = (γ P1 - P2)/(γ - 1), γ = (f1/f2)²
(no T_GD: the broadcast clock refers to it; where C1 is paired with P2, the C1-P1 code bias goes
into the combination 2.5-fold). Saastamoinen troposphere; the model's code elevation weighting,
times 3 for the combination's noise, with half the Klobuchar delay added as its σ. All epochs are
solved at once by batched normal equations (each epoch has four unknowns), iterated from the
header position or the Earth's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import GAMMA_L1_L2 as GAMMA, SPEED_OF_LIGHT_MPS
from ..frames import ecef_to_geodetic, elevation_azimuth_rad, enu_rotation
from .ephemeris import BroadcastEphemeris, transmit_geometry
from .ionosphere import klobuchar_delay_m
from .troposphere import slant_delay_m

IF_NOISE_FACTOR = 3.0  # (γ²σ1² + σ2²)^½/(γ-1) ≈ 2.98 σ for equal code noise
KLOBUCHAR_UNCERTAINTY = 0.5  # the model removes about half the delay: its σ is taken as half of it
MAX_RESIDUAL_M = 30.0  # gross code outliers, dropped once the solution has converged
ITERATIONS = 8
NEAR_SURFACE_M = 6.0e6  # from here on elevations (mask, weights, troposphere) are meaningful


@dataclass(frozen=True)
class CodeSolution:
    """Per-epoch code solution of one receiver.

    Attributes:
        position_ecef_m: (k, 3) antenna positions (NaN where not solved).
        clock_s: (k,) receiver clock offsets: true time = tag - clock_s.
        sigma_position_m: (k,) √trace of the position covariance.
        n_used: (k,) satellites used; residual_rms_m: (k,) RMS of their residuals.
        valid: (k,) solved with at least 4 satellites.
        row_used: (m,) which observation rows entered the final solution.
    """

    position_ecef_m: np.ndarray
    clock_s: np.ndarray
    sigma_position_m: np.ndarray
    n_used: np.ndarray
    residual_rms_m: np.ndarray
    valid: np.ndarray
    row_used: np.ndarray


def code_observable(code_m: np.ndarray, tgd_s: np.ndarray, dual_frequency: bool):
    """(m,) code referred to the broadcast clock, and whether each is the ionosphere-free combination."""
    p1, p2 = code_m[:, 0], code_m[:, 1]
    both = np.isfinite(p1) & np.isfinite(p2) & dual_frequency
    value = np.where(both, (GAMMA * p1 - p2) / (GAMMA - 1.0), p1 - SPEED_OF_LIGHT_MPS * tgd_s)
    return value, both


def _normal_equations(epoch, n_epochs, H, w, v):
    N = np.zeros((n_epochs, 4, 4))
    b = np.zeros((n_epochs, 4))
    np.add.at(N, epoch, w[:, None, None] * H[:, :, None] * H[:, None, :])
    np.add.at(b, epoch, (w * v)[:, None] * H)
    return N, b


def _elevations(x, e, los):
    """Elevation (π/2 where the position is unknown) and azimuth of each row's line of sight."""
    known = np.linalg.norm(x[:, :3], axis=1) > NEAR_SURFACE_M
    lat, lon, h = ecef_to_geodetic(x[:, :3])
    R = enu_rotation(lat, lon)
    elevation, azimuth = elevation_azimuth_rad(np.einsum("rij,rj->ri", R[e], los))
    return np.where(known[e], elevation, np.pi / 2), azimuth, known, lat, lon, h


def code_solution(epoch, code_m, tags_rel_s, t0_s: float, eph: BroadcastEphemeris, record,
                  sigma_m: tuple[float, float], mask_deg: float, approx_ecef_m=None,
                  klobuchar=None, dual_frequency: bool = False, known_position: bool = False) -> CodeSolution:
    """Solve every epoch's position and clock from code.

    Args:
        epoch: (m,) epoch index of each row; code_m: (m, 2) P1, P2 in metres.
        tags_rel_s: (k,) receiver-time epoch tags relative to t0_s.
        eph, record: ephemerides and each row's record index (-1: none; the row is not used).
        sigma_m: (a, b) of the code elevation weighting σ² = a² + b²/sin² el.
        mask_deg: elevation mask (applied once the position is known).
        approx_ecef_m: (3,) starting point; default the Earth's centre.
        klobuchar: (alpha, beta) broadcast ionosphere coefficients; without them (and without
            ``dual_frequency``) the L1 code carries its ionosphere uncorrected.
        dual_frequency: use the ionosphere-free combination where P2 is present.
        known_position: the antenna is at ``approx_ecef_m`` (a reference station): only the clock
            is solved, from one satellite up.
    """
    k = tags_rel_s.shape[0]
    value, dual = code_observable(code_m, eph.tgd_s[np.maximum(record, 0)], dual_frequency)
    used = np.isfinite(value) & (record >= 0)
    x = np.zeros((k, 4))
    if approx_ecef_m is not None:
        x[:, :3] = approx_ecef_m
    a, b = sigma_m
    for iteration in range(ITERATIONS):
        rows = np.flatnonzero(used)
        e = epoch[rows]
        t_rx = tags_rel_s[e] - x[e, 3] / SPEED_OF_LIGHT_MPS  # true receive time = tag - clock
        sat, rho, _, sat_clock = transmit_geometry(eph, record[rows], t0_s, t_rx, x[e, :3])
        los = (sat - x[e, :3]) / rho[:, None]
        elevation, azimuth, known, lat, lon, h = _elevations(x, e, los)
        tropo = np.where(known[e], slant_delay_m(lat[e], np.clip(h[e], -500.0, 9000.0),
                                                 np.maximum(elevation, 0.02)), 0.0)
        iono = np.zeros(rows.size)
        if klobuchar is not None:
            iono = np.where(known[e] & ~dual[rows], klobuchar_delay_m(
                *klobuchar, lat[e], lon[e], np.maximum(elevation, 0.0), azimuth, t0_s + t_rx), 0.0)
        v = value[rows] - (rho + x[e, 3] - SPEED_OF_LIGHT_MPS * sat_clock + tropo + iono)
        sin_el = np.maximum(np.sin(elevation), 0.1)
        noise = a**2 + b**2 / sin_el**2
        var = np.where(dual[rows], IF_NOISE_FACTOR**2 * noise, noise + (KLOBUCHAR_UNCERTAINTY * iono) ** 2)
        H = np.column_stack([np.zeros_like(los) if known_position else -los, np.ones(rows.size)])
        N, rhs = _normal_equations(e, k, H, 1.0 / var, v)
        if known_position:
            N[:, :3, :3] += np.eye(3)  # the position does not move: dx[:3] = 0
        needed = 1 if known_position else 4
        solvable = np.bincount(e, minlength=k) >= needed
        dx = np.zeros((k, 4))
        dx[solvable] = np.linalg.solve(N[solvable], rhs[solvable][..., None])[..., 0]
        x += dx
        if iteration >= 3:
            drop = (elevation < np.radians(mask_deg)) & known[e]
            if iteration >= 5:
                drop |= np.abs(v - (H * dx[e]).sum(axis=1)) > MAX_RESIDUAL_M
            used[rows[drop]] = False
    residual = v - (H * dx[e]).sum(axis=1)
    keep = used[rows]
    counts = np.bincount(e[keep], minlength=k)
    valid = (counts >= needed) & solvable
    sigma = np.full(k, np.nan)
    sigma[valid] = 0.0 if known_position else np.sqrt(np.einsum("kii->k", np.linalg.inv(N[valid])[:, :3, :3]))
    rms = np.sqrt(np.bincount(e[keep], residual[keep] ** 2, minlength=k) / np.maximum(counts, 1))
    return CodeSolution(np.where(valid[:, None], x[:, :3], np.nan), np.where(valid, x[:, 3] / SPEED_OF_LIGHT_MPS, np.nan),
                        sigma, counts, np.where(valid, rms, np.nan), valid, used)
