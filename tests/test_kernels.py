"""Every compiled kernel equals the reference update built from the one model.

The models are written once: Φ(Δt), Q(Δt) in ``StateModel.discretize`` (eq. 9-16), h, H, R of the
accelerometer in ``measurements.accelerometer`` (eq. 1, 15) and of the single differences in
``measurements.single_difference`` (eq. 4). The compiled kernels exploit their structure; here each
is run on random states and covariances against the plain Joseph-form update with those (H, R),
as every GTSAM factor is tested against numerical derivatives.
"""

import numpy as np
import pytest
import scipy.linalg

from phasefusion import small_linalg
from phasefusion.kalman_baseline.fast import _accel_update, _propagate, _sd_update, filter_parameters
from phasefusion.kalman_baseline.fast_rts import _rts_step
from phasefusion.kalman_baseline.filter import _update
from phasefusion.measurements import (ACCEL_H, VU, accelerometer, accelerometer_r, phase_row_noise,
                                      single_difference)
from phasefusion.model import N_STATES, StateModel
from phasefusion.smoother import interval_kernels

SEEDS = range(5)
RTOL_KERNEL = 1e-10  # relative to the largest entry: the kernels reorder sums, nothing else
MODEL = StateModel(accel_rw_psd_m2ps5=(0.31, 0.47, 0.023), lf_rate_per_s=0.37, lf_sigma_mps2=0.013,
                   accel_sigma_mps2=0.041, phase_sigma_l2_ratio=1.7)


def _random_state(rng):
    """x (12,) and an SPD P (12, 12) of mixed scales, as a running filter holds them."""
    A = rng.normal(size=(N_STATES, N_STATES)) * rng.uniform(0.01, 1.0, size=N_STATES)
    return rng.normal(size=N_STATES), A @ A.T + 1e-4 * np.eye(N_STATES)


def _accelerometer_case(seed, coupled):
    """A state, a sample z (2,), its grade coupling c (zeros when not coupled), the model's
    linearisation and the plain Joseph update with it: (x, P, z, c, lin, (x⁺, P⁺, NIS, log det))."""
    rng = np.random.default_rng(seed)
    x, P = _random_state(rng)
    z = rng.normal(size=2)
    c = rng.normal(scale=0.3, size=2) if coupled else np.zeros(2)
    lin = accelerometer(MODEL, x, c if coupled else None)
    return x, P, z, c, lin, _update(x, P, lin.H, z - lin.prediction, lin.R)


def _close(actual, expected):
    scale = np.abs(expected).max()
    np.testing.assert_allclose(actual, expected, rtol=0, atol=RTOL_KERNEL * scale)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_compiled_propagation_is_the_models_phi_and_q(seed):
    rng = np.random.default_rng(seed)
    x, P = _random_state(rng)
    dt = float(rng.uniform(1e-4, 2.0))
    alpha, B, sigma_lf, q_tau, _ = filter_parameters(MODEL)
    x_k, P_k = x.copy(), P.copy()
    _propagate(x_k, P_k, dt, alpha, B, sigma_lf, q_tau)
    Phi, Q = MODEL.discretize(dt)
    _close(x_k, Phi @ x)
    _close(P_k, Phi @ P @ Phi.T + Q)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("coupled", [False, True], ids=["level", "grade-coupled"])
def test_the_compiled_accelerometer_update_is_the_models(seed, coupled):
    x, P, z, c, lin, (x_ref, P_ref, nis, logdet) = _accelerometer_case(seed, coupled)
    x_k, P_k = x.copy(), P.copy()
    neg2_log_l = _accel_update(x_k, P_k, z, np.ascontiguousarray(accelerometer_r(MODEL)), c)
    _close(x_k, x_ref)
    _close(P_k, P_ref)
    assert neg2_log_l == pytest.approx(nis + logdet, rel=RTOL_KERNEL)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("level", [0.0, 0.43], ids=["white", "whole-error"])
def test_the_compiled_single_difference_update_is_the_models(seed, level):
    model = MODEL.replace(phase_weight_level=level)
    rng = np.random.default_rng(seed)
    x, P = _random_state(rng)
    x[:3] = rng.normal(scale=100.0, size=3)  # a baseline of a few hundred metres
    m = 7
    direction = rng.normal(size=(m, 3))
    direction[:, 2] = np.abs(direction[:, 2]) + 0.1  # above the horizon
    sat_ref = 2.2e7 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    sat_rov = sat_ref + rng.normal(scale=50.0, size=(m, 3))
    freq = rng.integers(1, 3, size=m)
    z = np.linalg.norm(sat_rov - x[:3], axis=1) - np.linalg.norm(sat_ref, axis=1) + rng.normal(scale=0.01, size=m)
    correlated = rng.uniform(0.0, 3e-5, size=m) * (rng.random(m) < 0.7)  # σ_c up to 5.5 mm, some rows none
    lin = single_difference(model, x, sat_ref, sat_rov, freq=freq, correlated_m2=correlated)
    x_ref, P_ref, nis_ref, logdet_ref = _update(x, P, lin.H, z - lin.prediction, lin.R)
    x_k, P_k = x.copy(), P.copy()
    nis, logdet = _sd_update(x_k, P_k, sat_ref, sat_rov, z, model.phase_sigma_m**2, model.phase_sigma_elev_m**2,
                             *phase_row_noise(model, freq, correlated))
    _close(x_k, x_ref)
    _close(P_k, P_ref)
    assert nis == pytest.approx(nis_ref, rel=RTOL_KERNEL)
    assert logdet == pytest.approx(logdet_ref, rel=RTOL_KERNEL)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("coupled", [False, True], ids=["level", "grade-coupled"])
def test_the_interval_kernels_accelerometer_rows_are_the_models_update(seed, coupled):
    """The smoother's sequential whitened rows (one group holding every state, the affine part
    zero) update the mean and covariance as the model's (H, R) does in one step."""
    x, P, z, c, lin, (x_ref, P_ref, _, _) = _accelerometer_case(seed, coupled)
    W = np.linalg.inv(np.linalg.cholesky(lin.R))  # whitening, as interval_layout does
    n = N_STATES
    m, K, P_k = x.copy(), np.zeros((n, n)), P.copy()
    work = [np.zeros((n, n)), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)]
    interval_kernels._accel_update(np.ascontiguousarray(W @ ACCEL_H), np.array([0, 1]), W @ z, W @ c,
                                   VU if coupled else -1, m, K, P_k, False, *work, n)
    _close(m, x_ref)
    _close(P_k, P_ref)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_compiled_rts_step_is_the_rts_recursion(seed):
    """x^s_k = x_k + C (x^s_{k+1} - x⁻_{k+1}), P^s_k = P_k + C (P^s_{k+1} - P⁻_{k+1}) Cᵀ,
    C = P_k Φᵀ (P⁻_{k+1})⁻¹ (Rauch, Tung & Striebel 1965), Φ of the model."""
    rng = np.random.default_rng(seed)
    x, P = _random_state(rng)
    dt = float(rng.uniform(1e-4, 0.05))
    Phi, Q = MODEL.discretize(dt)
    x_pred, P_pred = Phi @ x, Phi @ P @ Phi.T + Q
    xs_next, Ps_next = _random_state(rng)
    C = np.linalg.solve(P_pred, Phi @ P).T
    xs_ref, Ps_ref = x + C @ (xs_next - x_pred), P + C @ (Ps_next - P_pred) @ C.T
    xs, Ps = xs_next.copy(), Ps_next.copy()
    work = [np.zeros((N_STATES, N_STATES)) for _ in range(5)]
    _rts_step(x, P, dt, MODEL.lf_rate_per_s, x_pred, P_pred, xs, Ps, *work)
    _close(xs, xs_ref)
    _close(Ps, Ps_ref)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("n", [1, 5, N_STATES])
def test_the_small_linear_algebra_is_numpys(seed, n):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    S = A @ A.T + np.eye(n)
    L = np.full((n, n), np.nan)
    assert small_linalg.cholesky_lower(S, L, n)
    _close(L, np.linalg.cholesky(S))
    B = rng.normal(size=(n, 3))
    lower, upper_t = B.copy(), B.copy()
    small_linalg.solve_lower(L, lower, n, 3)
    small_linalg.solve_upper_t(L, upper_t, n, 3)
    _close(lower, scipy.linalg.solve_triangular(L, B, lower=True))
    _close(upper_t, scipy.linalg.solve_triangular(L.T, B, lower=False))
    out = np.empty((n, n))
    small_linalg.mul(A, S, out, n)
    _close(out, A @ S)
    small_linalg.mul_t(A, S, out, n)
    _close(out, A @ S.T)
    assert not small_linalg.cholesky_lower(-S, L, n)  # not positive definite: said, not hidden


@pytest.mark.parametrize("seed", SEEDS)
def test_givens_folding_keeps_the_least_squares_system(seed):
    """Folding rows (w, β) into (R, r) leaves RᵀR and Rᵀr those of the stacked system."""
    rng = np.random.default_rng(seed)
    n = 6
    R, r = np.triu(rng.normal(size=(n, n))) + 3 * np.eye(n), rng.normal(size=n)
    rows, betas = rng.normal(size=(4, n)), rng.normal(size=4)
    normal, moment = R.T @ R + rows.T @ rows, R.T @ r + rows.T @ betas
    for w, beta in zip(rows, betas):
        small_linalg.givens_fold(R, r, w.copy(), beta, n)
    assert np.allclose(np.tril(R, -1), 0.0)
    _close(R.T @ R, normal)
    _close(R.T @ r, moment)
