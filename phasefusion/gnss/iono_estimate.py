"""The differential ionosphere of each single difference, from a thin-shell model fitted to the
fixed geometry-free combination of the whole run.

The two antennas of a short baseline see a satellite through different slants (elevations differ
by up to baseline / R_earth, 0.03° for 3 km), and a thin shell's slant factor changes fast at low
elevations: even a uniform 20 TECU ionosphere leaves millimetres in an L1 single difference at 15°,
a horizontal gradient of 1 mm/km more, and eq. (5) corrects only the troposphere for this. The
standard thin-shell model (the shell at ``SHELL_HEIGHT_M``, the vertical delay a plane in the
pierce point's horizontal position plus a drift in time),

    I = M(el_rov) V(p_rov, t) - M(el_ref) V(p_ref, t),   V(p, t) = V0 + g·p + V̇ t,

with M the slant factor and p the pierce points, is linear in (V0, g_e, g_n, V̇) and is fitted to
every fixed row of the run (``fit_ionosphere``): four numbers carry next to no noise into the phases.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..constants import GAMMA_L1_L2

SHELL_HEIGHT_M = 350e3  # the usual single-layer height (Klobuchar's, IGS's)
EARTH_RADIUS_M = 6_371e3
MIN_ROWS = 50  # fewer fixed rows than this: no fit, the phases are left as they are
SIGNIFICANCE = 1e-3  # false-alarm rate of the F test that decides whether the fit is applied


@dataclass(frozen=True)
class IonosphereFit:
    """The fitted shell: L1 vertical delay V0 (m) at the reference's zenith pierce point, its
    gradient (m per m east, north), its drift (m/s), the post-fit RMS of (L1 - L2)/(γ - 1), the
    F statistic of the phase fit against no ionosphere, whether it was applied (F above its
    critical value at ``SIGNIFICANCE``, or always with a code prior), and whether the reference's
    geometry-free code gave a prior (``code_prior``), and the covariance (4, 4) of (V0, g_e, g_n, V̇)
    (the phase fit's, scaled by its post-fit variance factor, or with the prior combined)."""

    vertical_m: float
    gradient_e: float
    gradient_n: float
    drift_mps: float
    rows: int
    rms_m: float
    f_statistic: float
    applied: bool
    code_prior: bool = False
    covariance: tuple = ()


def slant_factor(elevation_rad):
    """M(el) of the thin shell and the horizontal distance (m) from the antenna to the pierce point."""
    ratio = EARTH_RADIUS_M / (EARTH_RADIUS_M + SHELL_HEIGHT_M) * np.cos(elevation_rad)
    return 1.0 / np.sqrt(1.0 - ratio**2), EARTH_RADIUS_M * (np.pi / 2 - elevation_rad - np.arcsin(ratio))


def ionosphere_design(elevation_rov_rad, elevation_ref_rad, azimuth_rov_rad, azimuth_ref_rad, rover_en_m,
                      t_rel_s) -> np.ndarray:
    """(m, 4) columns of I in (V0, g_e, g_n, V̇): the reference antenna at the origin of the plane.

    Elevations in each antenna's own horizon (the slant through the shell), azimuths of each ray in
    the reference's ENU axes (where the plane's pierce points lie: 1000 km out, the rover's own
    north, turned by the meridians' convergence, would put its pierce point 400 m astray).
    """
    m_rov, reach_rov = slant_factor(elevation_rov_rad)
    m_ref, reach_ref = slant_factor(elevation_ref_rad)
    ipp_rov = rover_en_m + reach_rov[:, None] * np.column_stack([np.sin(azimuth_rov_rad), np.cos(azimuth_rov_rad)])
    ipp_ref = reach_ref[:, None] * np.column_stack([np.sin(azimuth_ref_rad), np.cos(azimuth_ref_rad)])
    dm = m_rov - m_ref
    return np.column_stack([dm, m_rov * ipp_rov[:, 0] - m_ref * ipp_ref[:, 0],
                            m_rov * ipp_rov[:, 1] - m_ref * ipp_ref[:, 1], dm * t_rel_s])


def code_prior(code_ref_m, tgd_m, elevation_ref_rad, azimuth_ref_rad, t_rel_s, var_code_m2, prn):
    """(x (4,), covariance (4, 4)) of the shell's (V0, g_e, g_n, V̇) from the reference's own code, or None.

    Undifferenced, the geometry-free code measures the absolute slant delay: with the broadcast
    T_GD (P1 carries c·T_GD, P2 γ·c·T_GD)

        (P2 - P1) / (γ - 1) - c·T_GD = M(el) V(p, t) + b_rx,

    b_rx the receiver's own inter-frequency code bias, one constant. Its metre-level noise is
    beaten down by the whole sky of rows, while the phase sees V0 and V̇ only through the slant
    factors' small difference between the antennas and cannot tell them apart on a short run.
    Real code also carries a constant per satellite that T_GD does not hold (C1 against P1
    biases, a static antenna's multipath): their spread σ_b is measured from the per-satellite mean
    residuals (less what the noise puts there) and its effect on the shell added to the covariance
    (a consider term), so a sky with such biases gives a weak prior. The noise part is scaled by
    the within-satellite variance factor where that exceeds one.

    Args:
        code_ref_m: (m, 2) P1, P2 of the reference (NaN where absent); tgd_m: (m,) c·T_GD.
        elevation_ref_rad, azimuth_ref_rad: (m,) the reference's rays; t_rel_s: (m,).
        var_code_m2: (m,) one code observation's variance; prn: (m,) the satellite of each row.
    """
    p1, p2 = code_ref_m[:, 0], code_ref_m[:, 1]
    rows = np.flatnonzero(np.isfinite(p1) & np.isfinite(p2) & np.isfinite(tgd_m))
    if rows.size < MIN_ROWS:
        return None
    y = (p2[rows] - p1[rows]) / (GAMMA_L1_L2 - 1.0) - tgd_m[rows]
    m_ref, reach = slant_factor(elevation_ref_rad[rows])
    ipp = reach[:, None] * np.column_stack([np.sin(azimuth_ref_rad[rows]), np.cos(azimuth_ref_rad[rows])])
    A = np.column_stack([m_ref, m_ref * ipp[:, 0], m_ref * ipp[:, 1], m_ref * t_rel_s[rows], np.ones(rows.size)])
    w = (GAMMA_L1_L2 - 1.0) ** 2 / (2.0 * var_code_m2[rows])  # (P2 - P1)/(γ - 1): 2 var/(γ - 1)²
    scale = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    As = A * np.sqrt(w)[:, None] / scale
    u, *_ = np.linalg.lstsq(As, y * np.sqrt(w), rcond=None)
    residual = y - A @ (u / scale)
    sats, sat = np.unique(prn[rows], return_inverse=True)
    count = np.bincount(sat)
    mean = np.bincount(sat, weights=residual) / count
    within = residual - mean[sat]
    factor = max(float(np.sum(w * within**2)) / max(rows.size - sats.size - A.shape[1], 1), 1.0)
    noise_of_mean = np.bincount(sat, weights=factor / w) / count**2
    sigma_b_sq = max(float(np.mean(mean**2 - noise_of_mean)), 0.0)
    N_inv = np.linalg.inv(As.T @ As)
    cov = N_inv * factor
    gain = N_inv @ (As * np.sqrt(w)[:, None]).T  # u = gain @ y: each row's pull on the scaled unknowns
    per_satellite = np.stack([np.bincount(sat, weights=g) for g in gain])  # (5, satellites)
    cov += sigma_b_sq * per_satellite @ per_satellite.T  # a constant per satellite, consider term
    cov /= np.outer(scale, scale)
    return u[:4] / scale[:4], cov[:4, :4]


def fit_ionosphere(corrected_m: np.ndarray, use: np.ndarray, datum: np.ndarray, var_m2: np.ndarray,
                   design: np.ndarray, prior=None) -> tuple[IonosphereFit | None, np.ndarray]:
    """The shell fitted to the fixed rows and I of every row (m), or (None, zeros) with too few rows.

    With the ambiguities fixed the geometry-free combination measures the ionosphere (phase
    advance: the L1 delay I enters L1 as -I and L2 as -γI, γ = (f1/f2)²),

        (L1 - L2) / (γ - 1) = I + c,    c a constant of the datum (the receivers' L1-L2 offsets),

    but with 1/(γ - 1) = 1.5 times the noise of L1 and L2 together, too noisy to subtract epoch by
    epoch: the shell is fitted to it by weighted least squares, c removed per datum. What the plane
    does not describe (travelling disturbances, scintillation) is left; the simulator's ionosphere
    is of this family. Without a prior the fit is applied only where the F test of the four
    parameters against none at ``SIGNIFICANCE`` finds an ionosphere, so a sky without one is not
    given the fit's noise.

    Args:
        corrected_m: (m, 2) L1 and L2 single differences in metres, ambiguities removed.
        use: (m,) rows whose both ambiguities are fixed; datum: (m,) their datum.
        var_m2: (m,) a single difference's phase variance (the weights: 1/var).
        design: (m, 4) from ``ionosphere_design``.
        prior: (x, covariance) from ``code_prior``, or None. With it the estimate is the phase fit
            and the prior combined (the phase's weights scaled by its own post-fit variance
            factor), and it is always applied: where the phase sees nothing significant, the code
            still knows the shell.
    """
    rows = np.flatnonzero(use & np.all(np.isfinite(corrected_m), axis=1))
    if rows.size < MIN_ROWS:
        return None, np.zeros(corrected_m.shape[0])
    y = (corrected_m[rows, 0] - corrected_m[rows, 1]) / (GAMMA_L1_L2 - 1.0)
    A = design[rows]
    groups, inverse = np.unique(datum[rows], return_inverse=True)
    w = 1.0 / var_m2[rows]

    def demeaned(v):  # c of each datum removed (weighted means)
        sums = np.zeros((groups.size,) + v.shape[1:])
        np.add.at(sums, inverse, v * (w if v.ndim == 1 else w[:, None]))
        return v - (sums / np.bincount(inverse, weights=w).reshape((-1,) + (1,) * (v.ndim - 1)))[inverse]

    sw = np.sqrt(w)
    yd, Ad = demeaned(y), demeaned(A)
    scale = np.maximum(np.linalg.norm(Ad, axis=0), 1e-300)  # columns of very different size (m vs m/m)
    As = Ad * sw[:, None] / scale
    u, *_ = np.linalg.lstsq(As, yd * sw, rcond=None)
    x = u / scale
    post = yd - Ad @ x
    rss_fit, rss_none = float(np.sum(w * post**2)), float(np.sum(w * yd**2))
    dof = rows.size - groups.size - x.size
    cov_u = rss_fit / dof * np.linalg.pinv(As.T @ As)
    f_statistic = (rss_none - rss_fit) / x.size / (rss_fit / dof)
    applied = bool(f_statistic > stats.f.isf(SIGNIFICANCE, x.size, dof))
    if prior is not None:  # N = AᵀWA/σ0² + Σp⁻¹, in the scaled unknowns u = x·scale
        x_prior, cov_prior = prior
        information = np.linalg.inv(cov_prior * np.outer(scale, scale))
        sigma0_sq = rss_fit / dof
        N = As.T @ As / sigma0_sq + information
        u = np.linalg.solve(N, As.T @ (yd * sw) / sigma0_sq + information @ (x_prior * scale))
        x = u / scale
        post = yd - Ad @ x
        applied = True
        cov_u = np.linalg.inv(N)
    covariance = cov_u / np.outer(scale, scale)
    fit = IonosphereFit(*(float(v) for v in x), rows.size, float(np.sqrt(np.mean(post**2))), float(f_statistic),
                        applied, prior is not None, tuple(tuple(float(v) for v in row) for row in covariance))
    return fit, (design @ x if applied else np.zeros(corrected_m.shape[0]))


def apply_ionosphere(corrected_m: np.ndarray, iono_m: np.ndarray) -> np.ndarray:
    """L1 + I and L2 + γ I: the phases without their differential ionosphere. (m, 2) metres."""
    return corrected_m + iono_m[:, None] * np.array([1.0, GAMMA_L1_L2])
