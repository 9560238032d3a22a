"""What the standard atmosphere gets wrong in the tropospheric correction, fitted to the run's fixed phases.

The correction of eq. (5) and its elevation-difference term (``differences.troposphere_difference_m``)
takes the troposphere from a standard atmosphere:

    Δl = -Δz χ0 m(el_rov) + T_z (m(el_rov) - m(el_ref)).

The real one differs by a few per cent (pressure, temperature, humidity), which at the 0.1 mm the
smoother resolves biases the position. So both terms get a scale, (1 + k_h) and (1 + k_z), fitted
once per run by weighted least squares on the fixed single differences, with each epoch's baseline
and one τ per frequency as nuisance parameters (eliminated epoch by epoch: a Schur complement), and
a prior k ~ N(0, TROPOSPHERE_SCALE_PRIOR²) so that a run which cannot tell them (a static one, a
short one) keeps the standard atmosphere. The troposphere is the same on L1 and L2: the correction
moves both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import SURFACE_REFRACTIVITY
from .differences import epoch_designs
from .troposphere import black_eisner_mapping, saastamoinen_zenith_m, standard_atmosphere

# σ of (k_h, k_z): the standard atmosphere's surface refractivity and zenith delay against the weather's.
# Over relative humidity 0.3-0.9, pressure σ 8 hPa and temperature σ 5 K around it (the simulator's
# weather) their RMS errors are 5.9 % and 2.2 % (correlated 0.92); the zenith delay's agrees with the
# 5 cm (2 %) RMS of the standard-atmosphere-like UNB3 against ray-traced radiosondes (Collins & Langley 1997)
TROPOSPHERE_SCALE_PRIOR = (0.06, 0.025)


@dataclass(frozen=True)
class TroposphereFit:
    """Attributes:
        height_scale, zenith_scale: k_h and k_z; height_sigma, zenith_sigma: their σ (prior included).
        zenith_m: T_z of the standard atmosphere at the reference; rows: single differences used.
        covariance: ((2, 2)) of (k_h, k_z), prior included: what the fit leaves unknown, and so
            what the estimators' positions inherit (``preprocess.epoch_baselines``' consider term).
    """

    height_scale: float
    zenith_scale: float
    height_sigma: float
    zenith_sigma: float
    zenith_m: float
    rows: int
    covariance: tuple = ((0.0, 0.0), (0.0, 0.0))


def standard_zenith_m(frame) -> float:
    """T_z, the standard atmosphere's zenith delay at the reference antenna (hydrostatic + wet), m."""
    p, t, e = standard_atmosphere(frame.h_m)
    return float(sum(saastamoinen_zenith_m(frame.lat_rad, frame.h_m, p, t, e)))


def troposphere_columns(height_difference_m, elevation_rad, elevation_ref_rad, zenith_m: float) -> np.ndarray:
    """(m, 2) the two terms of the correction per row, whose scales are fitted: -Δz χ0 m(el_rov) and
    T_z (m(el_rov) - m(el_ref))."""
    m_rov = black_eisner_mapping(elevation_rad)
    return np.column_stack([-np.asarray(height_difference_m) * SURFACE_REFRACTIVITY * m_rov,
                            zenith_m * (m_rov - black_eisner_mapping(elevation_ref_rad))])


def fit_troposphere(epoch, los_unit, freq, residual_m, var_m2, columns, zenith_m: float) -> TroposphereFit:
    """The scales of the two correction terms, from the phase residuals at the epoch-wise baselines.

    Args:
        epoch (r,), los_unit (r, 3) the rover's unit lines of sight, freq (r,) 1 or 2: the rows used
            (each L1 and L2 phase its own row); residual_m (r,): corrected phase minus the range
            difference at the epoch's baseline; var_m2 (r,): their variance; columns (r, 2):
            ``troposphere_columns`` of the rows; zenith_m: the T_z they were formed with.
    Returns:
        the fit; the correction to subtract from a row is its columns @ (k_h, k_z).
    """
    normal = np.diag(1.0 / np.square(TROPOSPHERE_SCALE_PRIOR))
    rhs = np.zeros(2)
    for rows, A in epoch_designs(epoch, los_unit, freq):  # [baseline, τ₁, τ₂] per epoch, eliminated
        w = 1.0 / var_m2[rows]
        X, y = columns[rows], residual_m[rows]
        N = np.einsum("eki,ek,ekj->eij", A, w, A) + 1e-12 * np.eye(5)  # an epoch of one frequency: τ₂ unused
        NX = np.einsum("eki,ek,ekj->eij", A, w, X)
        Ny = np.einsum("eki,ek,ek->ei", A, w, y)
        NX_solved = np.linalg.solve(N, NX)
        normal += np.einsum("eki,ek,ekj->ij", X, w, X) - np.einsum("eij,eik->jk", NX, NX_solved)
        rhs += np.einsum("eki,ek,ek->i", X, w, y) - np.einsum("eij,ei->j", NX_solved, Ny)
    scales = np.linalg.solve(normal, rhs)
    covariance = np.linalg.inv(normal)
    sigma = np.sqrt(np.diag(covariance))
    return TroposphereFit(float(scales[0]), float(scales[1]), float(sigma[0]), float(sigma[1]), zenith_m,
                          int(epoch.size), tuple(tuple(float(v) for v in row) for row in covariance))
