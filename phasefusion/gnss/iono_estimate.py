"""The differential ionosphere of each single difference, from a thin-shell model fitted to the
fixed geometry-free combination of the whole run.

The two antennas of a short baseline see the same ionosphere, but not through the same slant:
a satellite's elevation differs between them by up to baseline / R_earth (0.03° for 3 km), and
the slant factor of a thin shell changes fast at low elevations, so even a uniform 20 TECU
ionosphere leaves millimetres in an L1 single difference at 15°, and a horizontal gradient of
1 mm/km more. Eq. (5) corrects the troposphere for this; nothing corrected the ionosphere, and
its part that changes with time and differs between L1 and L2 moved the baseline (measured on
`paper`, 120 s: a bias of 0.6 and 0.9 mm east and north and k=2 coverage of position 0.87 and
0.80, where the same drive without ionosphere gives 0.96 and 0.97).

Once the ambiguities are fixed, the geometry-free combination measures it (phase advance: the L1
delay I enters L1 as -I and L2 as -γI, γ = (f1/f2)²):

    (L1 - L2) / (γ - 1) = I + c,    c a constant of the datum (the receivers' L1-L2 offsets),

but with 1/(γ - 1) = 1.5 times the noise of L1 and L2 together, too noisy to subtract epoch by
epoch. So the standard thin-shell model (the shell at ``SHELL_HEIGHT_M``, the vertical delay a
plane in the pierce point's horizontal position plus a drift in time),

    I = M(el_rov) V(p_rov, t) - M(el_ref) V(p_ref, t),   V(p, t) = V0 + g·p + V̇ t,

with M the shell's slant factor and p the pierce points, is linear in (V0, g_e, g_n, V̇) and is
fitted by weighted least squares to every fixed row of the run, c removed per datum. Four
numbers from the whole run carry next to no noise into the phases; what the plane does not
describe (travelling disturbances, scintillation) is left. The fit is applied only where the data
show an ionosphere — the F test of the four parameters against none at ``SIGNIFICANCE`` — so a
short run or a sky without one is not given the fit's noise (measured: on the atmosphere-free
`model` scenario, 10 s runs, an unconditional fit raised the position NEES from 2.9 to 5.5). The simulator's ionosphere is of this family,
so on simulated drives the fit is near exact; on real data it removes the large-scale part.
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
    F statistic of the fit against no ionosphere, and whether it was applied (F above its
    critical value at ``SIGNIFICANCE``)."""

    vertical_m: float
    gradient_e: float
    gradient_n: float
    drift_mps: float
    rows: int
    rms_m: float
    f_statistic: float
    applied: bool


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


def fit_ionosphere(corrected_m: np.ndarray, use: np.ndarray, datum: np.ndarray, var_m2: np.ndarray,
                   design: np.ndarray) -> tuple[IonosphereFit | None, np.ndarray]:
    """The shell fitted to the fixed rows and I of every row (m), or (None, zeros) with too few rows.

    Args:
        corrected_m: (m, 2) L1 and L2 single differences in metres, ambiguities removed.
        use: (m,) rows whose both ambiguities are fixed; datum: (m,) their datum.
        var_m2: (m,) a single difference's phase variance (the weights: 1/var).
        design: (m, 4) from ``ionosphere_design``.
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
    x, *_ = np.linalg.lstsq(Ad * sw[:, None] / scale, yd * sw, rcond=None)
    x /= scale
    post = yd - Ad @ x
    rss_fit, rss_none = float(np.sum(w * post**2)), float(np.sum(w * yd**2))
    dof = rows.size - groups.size - x.size
    f_statistic = (rss_none - rss_fit) / x.size / (rss_fit / dof)
    applied = bool(f_statistic > stats.f.isf(SIGNIFICANCE, x.size, dof))
    fit = IonosphereFit(*(float(v) for v in x), rows.size, float(np.sqrt(np.mean(post**2))), float(f_statistic),
                        applied)
    return fit, (design @ x if applied else np.zeros(corrected_m.shape[0]))


def apply_ionosphere(corrected_m: np.ndarray, iono_m: np.ndarray) -> np.ndarray:
    """L1 + I and L2 + γ I: the phases without their differential ionosphere. (m, 2) metres."""
    return corrected_m + iono_m[:, None] * np.array([1.0, GAMMA_L1_L2])
