"""Measurement models of the shared state: accelerometer (eq. 1, 15) and carrier phase (eq. 2-5).

Each returns a ``Linearization``: the predicted measurement h(x), its Jacobian H = ∂h/∂x (eq. 7)
and the noise covariance R, so that z ≈ h(x̄) + H (x - x̄) + v, v ~ N(0, R).

Satellite positions come in the local ENU frame of the reference antenna (metres), one row per
satellite and one array per receiver: the position at that receiver's signal transmit time,
rotated for the Earth's rotation during the flight (GNSS preprocessing computes them). For the
reference receiver at the origin the range is |s_ref|; for the rover |s_rov - r|.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .frames import elevation_azimuth_rad
from .model import ACC, ACC_LF, CLOCK, N_STATES, POS, VEL, StateModel


class Linearization(NamedTuple):
    """h(x̄) (m,), H (m, 12) and R (m, m) of one measurement block."""

    prediction: np.ndarray
    H: np.ndarray
    R: np.ndarray


class DoubleDifference(NamedTuple):
    """A double-difference block: the linearisation plus how it was formed.

    ``D`` (m-1, m) maps the m single differences onto the double differences
    ``sd[targets] - sd[reference]``; ``reference`` indexes the reference satellite, ``targets``
    the others in their input order.
    """

    prediction: np.ndarray
    H: np.ndarray
    R: np.ndarray
    D: np.ndarray
    reference: int
    targets: np.ndarray


# --- accelerometer ------------------------------------------------------------------------------

ACCEL_H = np.zeros((2, N_STATES))
ACCEL_H[0, ACC.start] = ACCEL_H[1, ACC.start + 1] = 1.0  # a_e, a_n
ACCEL_H[0, ACC_LF.start] = ACCEL_H[1, ACC_LF.start + 1] = -1.0  # - a_lf, eq. (15)
ACCEL_H.setflags(write=False)
MIN_SIN_ELEVATION = 1e-3  # sin(el) is bounded below in the elevation weighting: a satellite at the horizon
VU = VEL.start + 2  # v_u: the road's grade is v_u / |v_h|, and tilts gravity into the forward axis


def rotate_accelerometer(ax_mps2, ay_mps2, theta_rad):
    """Eq. (1): (East, North) components of accelerometer (x, y) samples; vectorised.

    θ is the angle from East to the accelerometer x axis, counter-clockwise.
    """
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return c * ax_mps2 - s * ay_mps2, s * ax_mps2 + c * ay_mps2


def accelerometer_h(grade_coupling_per_s=None) -> np.ndarray:
    """H of the rotated accelerometer pair: (2, 12), or (n, 2, 12) for n samples' couplings (n, 2).

    ``grade_coupling_per_s`` is each sample's coefficient on v_u (East, North; 1/s): a restored
    accelerometer senses the gravity the road's grade tilts into its forward axis, and above a
    speed the grade is taken from the state itself, du/ds = v_u / |v_h|
    (``phasefusion.problem``, ``accel_restore.grade_coupling``). None: no such term.
    """
    if grade_coupling_per_s is None:
        return ACCEL_H.copy()
    c = np.asarray(grade_coupling_per_s, float)
    H = np.broadcast_to(ACCEL_H, c.shape[:-1] + ACCEL_H.shape).copy()
    H[..., VU] = c
    return H


def accelerometer_r(model: StateModel) -> np.ndarray:
    """R (2, 2) of the rotated accelerometer pair, (m/s²)²: σ²I (eq. 1, 15).

    The two axes carry independent white noise of equal σ, so the rotated noise T σ²I Tᵀ = σ²I
    does not depend on θ.
    """
    return model.accel_sigma_mps2**2 * np.eye(2)


def accelerometer(model: StateModel, x: np.ndarray, grade_coupling_per_s=None) -> Linearization:
    """Rotated accelerometer pair z = [a_e - a_lf_e, a_n - a_lf_n] + c v_u + v (eq. 1, 15).

    c: the sample's grade coupling (``accelerometer_h``), zero without one. Linear: H does not
    depend on x. The reference of every estimator's accelerometer update and of the compiled kernels.
    """
    H = accelerometer_h(grade_coupling_per_s)
    return Linearization(H @ x, H, accelerometer_r(model))


# --- carrier phase and code ---------------------------------------------------------------------


def undifferenced_variance_m2(model: StateModel, elevation_rad, kind: str = "phase", freq=None) -> np.ndarray:
    """σ²(el) = a² + b²/sin²(el) of one receiver's phase or code observation, m².

    freq: each row's frequency (1 or 2), or None for L1: an L2 phase takes phase_sigma_l2_ratio² of it.
    """
    if kind == "phase":
        a, b = model.phase_sigma_m, model.phase_sigma_elev_m
    elif kind == "code":
        a, b = model.code_sigma_m, model.code_sigma_elev_m
    else:
        raise ValueError(f"kind must be 'phase' or 'code', not {kind!r}")
    sin_el = np.sin(np.asarray(elevation_rad, float))
    variance = a**2 + b**2 / np.maximum(sin_el, MIN_SIN_ELEVATION) ** 2
    if kind == "phase" and freq is not None:
        variance = variance * phase_variance_scale(model, freq)
    return variance


def shared_phase_variance_scale(model: StateModel) -> float:
    """The scale of one variance shared by a satellite's L1 and L2 phases (the preprocessing weights
    them alike): their mean, (1 + ρ²) / 2, so that neither is weighted far from its own."""
    return 0.5 * (1.0 + model.phase_sigma_l2_ratio**2)


def phase_variance_scale(model: StateModel, freq) -> np.ndarray:
    """Each phase row's variance over an L1 row's at its elevation: 1 on L1, phase_sigma_l2_ratio² on L2."""
    return np.where(np.asarray(freq) == 2, model.phase_sigma_l2_ratio**2, 1.0)


def phase_row_noise(model: StateModel, freq, correlated_m2=None) -> tuple[np.ndarray, np.ndarray]:
    """(scale (m,), extra (m,) m²) of each single-difference phase row: R = scale · W + extra.

    W = σ²(el_ref) + σ²(el_rov) is the row's white L1 variance (``undifferenced_variance_m2``).
    With ``model.phase_weight_level`` κ = 0 (the paper's model), or no σ²_c (a run without
    correlated errors, whatever run the model was tuned on): scale = ρ_f², extra = 0. Else
    scale = κ ρ_f², extra = κ σ²_c, the row's whole error at the level κ (``StateModel``).

    Args:
        freq: (m,) each row's frequency, 1 or 2.
        correlated_m2: (m,) each row's σ²_c, m² (``GnssEpoch.correlated_m2``), or None: the run has none.
    """
    scale = phase_variance_scale(model, freq).astype(float)
    kappa = model.phase_weight_level
    if kappa <= 0.0 or correlated_m2 is None:
        return scale, np.zeros(scale.size)
    return kappa * scale, kappa * np.asarray(correlated_m2, float)


def _ranges(x, sat_ref_enu_m, sat_rov_enu_m):
    r = x[POS]
    sat_ref = np.atleast_2d(np.asarray(sat_ref_enu_m, float))
    sat_rov = np.atleast_2d(np.asarray(sat_rov_enu_m, float))
    los_rov = sat_rov - r
    range_rov = np.linalg.norm(los_rov, axis=1)
    range_ref = np.linalg.norm(sat_ref, axis=1)
    return sat_ref, los_rov, range_ref, range_rov


def single_difference(
    model: StateModel, x: np.ndarray, sat_ref_enu_m, sat_rov_enu_m, kind: str = "phase", freq=None,
    correlated_m2=None,
) -> Linearization:
    """Between-receiver single differences, eq. (4) after N and Δl are removed.

    h(x) = |s_rov - r| - |s_ref| + τ  per satellite, in metres.

    Args:
        model: the shared model (noise parameters).
        x: (12,) state.
        sat_ref_enu_m, sat_rov_enu_m: (m, 3) satellite positions for each receiver, ENU metres.
        kind: "phase" or "code" selects the noise.
        freq: (m,) each row's frequency (1, 2), or None for L1 (``undifferenced_variance_m2``).
        correlated_m2: (m,) each phase row's time-correlated σ²_c, or None (``phase_row_noise``).
    Returns:
        Linearization with R diagonal: σ²_ref(el_ref) + σ²_rov(el_rov) per satellite, for phase
        weighted by ``phase_row_noise``.
    """
    sat_ref, los_rov, range_ref, range_rov = _ranges(x, sat_ref_enu_m, sat_rov_enu_m)
    m = sat_ref.shape[0]
    prediction = range_rov - range_ref + x[CLOCK]
    H = np.zeros((m, N_STATES))
    H[:, POS] = -los_rov / range_rov[:, None]  # ∂|s - r|/∂r = -unit line of sight
    H[:, CLOCK] = 1.0
    el_ref, _ = elevation_azimuth_rad(sat_ref)
    el_rov, _ = elevation_azimuth_rad(los_rov)
    variance = undifferenced_variance_m2(model, el_ref, kind) + undifferenced_variance_m2(model, el_rov, kind)
    if kind == "phase":
        scale, extra = phase_row_noise(model, np.ones(m, int) if freq is None else freq, correlated_m2)
        variance = scale * variance + extra
    return Linearization(prediction, H, np.diag(variance))


def reference_satellite(sat_ref_enu_m) -> int:
    """Index of the highest-elevation satellite seen from the reference antenna."""
    el, _ = elevation_azimuth_rad(np.atleast_2d(sat_ref_enu_m))
    return int(np.argmax(el))


def difference_operator(m: int, reference: int) -> np.ndarray:
    """D (m-1, m): rows +1 at each other satellite and -1 at the reference."""
    targets = np.delete(np.arange(m), reference)
    D = np.zeros((m - 1, m))
    D[np.arange(m - 1), targets] = 1.0
    D[:, reference] = -1.0
    return D


def double_difference(
    model: StateModel,
    x: np.ndarray,
    sat_ref_enu_m,
    sat_rov_enu_m,
    kind: str = "phase",
    reference: int | None = None,
    freq=None,
    correlated_m2=None,
) -> DoubleDifference:
    """Double differences against a reference satellite: τ cancels, the noise is correlated.

    h(x) = D h_sd(x), H = D H_sd (the τ column is zero), R = D R_sd Dᵀ.

    Args:
        reference: index of the reference satellite; by default the highest elevation one.
        freq, correlated_m2: (m,) each row's frequency and σ²_c, as for ``single_difference``.
    """
    sd = single_difference(model, x, sat_ref_enu_m, sat_rov_enu_m, kind, freq, correlated_m2)
    m = sd.prediction.shape[0]
    if m < 2:
        raise ValueError("a double difference needs at least two satellites")
    if reference is None:
        reference = reference_satellite(sat_ref_enu_m)
    D = difference_operator(m, reference)
    H = D @ sd.H
    H[:, CLOCK] = 0.0  # exactly: the columns of ones cancel
    return DoubleDifference(
        D @ sd.prediction, H, D @ sd.R @ D.T, D, reference, np.delete(np.arange(m), reference)
    )
