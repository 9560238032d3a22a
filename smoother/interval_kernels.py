"""The exact algebra of the accelerometer intervals, compiled: each interval's factor on its two
anchors, and every eliminated 1 kHz state's mean and covariance given the anchors' joint marginal.

Between anchors a (time t_a) and b the chain a → s_1 → … → s_M → b carries process factors
s_{i+1} - Φ_i s_i ~ N(0, Q_i) (eq. 9-16) and whitened accelerometer rows h s_i = z_i + v, v ~ N(0, 1)
(eq. 1, 15). ``interval_factors`` eliminates s_1..s_M by a Kalman filter held affine in a (eq. 18);
``recover_samples`` gives them back by the RTS step conditioned on a. No normal equations are
formed (they would square the system's ~1e13 condition): rows are only whitened by a Cholesky
factor or folded by Givens rotations.

The state splits into groups no factor couples (E with a_lf_e, N with a_lf_n, U, τ; found from the
sparsity in ``interval_layout``); each group's chain runs alone at its own size n_g (arrays padded
to the largest). A grade coupling on v_u (``phasefusion.problem``) joins E, N and U into one group
of 11, each sample's row the group's constant row plus its own coefficient on v_u. The kernels
allocate nothing per sample: every helper writes into a workspace made once per call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from phasefusion.model import N_STATES
from phasefusion.small_linalg import cholesky_lower, givens_fold, mul, mul_t, solve_lower, solve_upper_t

N_STATE = N_STATES  # the layout of phasefusion.model; groups index into it


@njit(cache=True)
def _cholesky(P, L, n):
    """L ← the lower Cholesky factor of P; an interval whose covariance is not positive definite is a bug."""
    if not cholesky_lower(P, L, n):
        raise FloatingPointError("interval covariance not positive definite")


@njit(cache=True)
def _predict(Phi, Q, m, K, P, tmp, m_new, K_new, P_new, n):
    """m⁻ = Φ m, K⁻ = Φ K, P⁻ = Φ P Φᵀ + Q into the *_new buffers (eq. 18)."""
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += Phi[i, k] * m[k]
        m_new[i] = acc
    mul(Phi, K, K_new, n)
    mul(Phi, P, tmp, n)
    mul_t(tmp, Phi, P_new, n)
    for i in range(n):
        for j in range(n):
            P_new[i, j] += Q[i, j]


@njit(cache=True)
def _accel_update(H, rows, z, cw, vu, m, K, P, fold, Ra, ra, hP, hK, w, h, n):
    """Sequential unit-variance updates with the group's whitened accelerometer rows (eq. 15), each
    row H[q] plus the sample's whitened grade coupling cw[q] on v_u (group position vu, -1: none);
    with ``fold`` each innovation row on a, (h K⁻ a - ν)/√S, goes into (Ra, ra). h: a row buffer."""
    for q in rows:
        if q < 0:
            continue
        for j in range(n):
            h[j] = H[q, j]
        if vu >= 0:
            h[vu] += cw[q]
        S = 1.0
        nu = z[q]
        for j in range(n):
            acc_p = 0.0
            acc_k = 0.0
            for k in range(n):
                acc_p += h[k] * P[k, j]
                acc_k += h[k] * K[k, j]
            hP[j] = acc_p
            hK[j] = acc_k
            S += acc_p * h[j]
            nu -= h[j] * m[j]
        if fold:
            sq = np.sqrt(S)
            for j in range(n):
                w[j] = hK[j] / sq
            givens_fold(Ra, ra, w, nu / sq, n)
        for i in range(n):
            k_i = hP[i] / S
            m[i] += k_i * nu
            for j in range(n):
                K[i, j] -= k_i * hK[j]
                P[i, j] -= hP[i] * hP[j] / S  # P⁻ - k S kᵀ


@njit(cache=True)
def _forward(Phi, Q, H, rows, z, cw, vu, first, steps, M, n, fold, Ra, ra, store, m_all, K_all, P_all, vec, mat):
    """The filter conditioned on a over one interval's M samples; returns (m⁻, K⁻, P⁻) at b
    (views into the workspace vec, mat). With ``store`` each sample's filtered m_i, K_i, P_i go
    to m_all, K_all, P_all (recovery); with ``fold`` the innovation rows into (Ra, ra) (factors)."""
    m, m2, hP, hK, w, h = vec[0], vec[1], vec[2], vec[3], vec[4], vec[5]
    K, P, K2, P2, tmp = mat[0], mat[1], mat[2], mat[3], mat[4]
    m[:] = 0.0
    K[:, :] = 0.0
    P[:, :] = 0.0
    for i in range(n):
        K[i, i] = 1.0  # s_0 = a exactly: m = 0, K = I, P = 0
    for i in range(M):
        _predict(Phi[steps[i]], Q[steps[i]], m, K, P, tmp, m2, K2, P2, n)
        m, m2, K, K2, P, P2 = m2, m, K2, K, P2, P
        _accel_update(H, rows, z[first + i], cw[first + i], vu, m, K, P, fold, Ra, ra, hP, hK, w, h, n)
        if store:
            m_all[i, :] = m
            K_all[i, :, :] = K
            P_all[i, :, :] = P
    _predict(Phi[steps[M]], Q[steps[M]], m, K, P, tmp, m2, K2, P2, n)
    return m2, K2, P2


@njit(cache=True)
def interval_factors(Phi, Q, H, rows, group_index, z, cw, vu_pos, first, count, step_offset, step_u):
    """Every interval's factor rows on (a, b) in the 12-state layout.

    With a held as a parameter, a Kalman filter over s_1..s_M started at s_0 = a exactly (P_0 = 0)
    keeps the filtered state affine in a:

        s_i | a, z_1..i ~ N(m_i + K_i a, P_i),   m⁻ = Φ m,  K⁻ = Φ K,  P⁻ = Φ P Φᵀ + Q       (eq. 18)
        ν = z - h m⁻,  S = h P⁻ hᵀ + 1,  k = P⁻ hᵀ / S:
        m = m⁻ + k ν,  K = K⁻ - k h K⁻,  P = P⁻ - k S kᵀ

    and −log p(z_1..M, b | a) is exactly the interval factor (the chain's conditionals are its
    factors): per accelerometer row the innovation (h K⁻ a - ν)/√S, folded by Givens rotations into
    an upper triangle on a, and for b the prediction L⁻¹(b - K⁻ a - m⁻) with L Lᵀ = Φ P_M Φᵀ + Q.

    Args:
        Phi, Q: (G, U, p, p) per state group, per distinct step Δt (padded past the group's size).
        H: (G, h, p) the whitened accelerometer rows on each group's states (in group order);
            rows: (G, h) which of the h rows act on each group (-1: none).
        group_index: (G, p) the 12-state index of each group position (-1: pad).
        z: (N, h) whitened accelerometer samples; cw: (N, h) their whitened grade couplings on v_u,
            which sits at position vu_pos[g] of group g (-1: not in it); first, count: (I,) each interval's first sample
            and number of samples; step_offset: (I,) where its M+1 steps start in step_u (S,).
    Returns:
        (Aa, Ab, rhs): (I, 24, 12), (I, 24, 12), (I, 24): ‖Aa a + Ab b - rhs‖² is interval j's
        -2 log p(z, b | a) up to a constant; per state one row on a and one on (a, b).
    """
    G, _, p, _ = Phi.shape
    n_intervals = first.shape[0]
    Aa = np.zeros((n_intervals, 2 * N_STATE, N_STATE))
    Ab = np.zeros((n_intervals, 2 * N_STATE, N_STATE))
    rhs = np.zeros((n_intervals, 2 * N_STATE))
    vec, mat = np.zeros((6, p)), np.zeros((5, p, p))
    Ra, ra, L = np.zeros((p, p)), np.zeros(p), np.zeros((p, p))
    none_m, none_P = np.zeros((0, p)), np.zeros((0, p, p))
    sizes = (group_index >= 0).sum(axis=1)
    for j in range(n_intervals):
        row = 0
        steps = step_u[step_offset[j]:step_offset[j] + count[j] + 1]
        for g in range(G):
            n = sizes[g]
            Ra[:, :] = 0.0
            ra[:] = 0.0
            m_b, K_b, P_b = _forward(Phi[g], Q[g], H[g], rows[g], z, cw, vu_pos[g], first[j], steps, count[j], n, True,
                                     Ra, ra, False, none_m, none_P, none_P, vec, mat)
            _cholesky(P_b, L, n)
            W = mat[4]
            W[:, :] = 0.0
            for r in range(n):
                W[r, r] = 1.0
            solve_lower(L, W, n, n)  # L⁻¹
            for r in range(n):
                for c in range(n):
                    col = group_index[g, c]
                    Aa[j, row, col] = Ra[r, c]  # the accelerometer rows on a
                    Ab[j, row + 1, col] = W[r, c]  # L⁻¹ (b - K⁻ a - m⁻)
                    acc = 0.0
                    for k in range(n):
                        acc += W[r, k] * K_b[k, c]
                    Aa[j, row + 1, col] = -acc
                rhs[j, row] = ra[r]
                acc = 0.0
                for k in range(n):
                    acc += W[r, k] * m_b[k]
                rhs[j, row + 1] = acc
                row += 2
    return Aa, Ab, rhs


@njit(cache=True)
def _backward_step(Phi, Q, m, K, P, A_next, B_next, c_next, O_next, A, B, c, O, n, mat):
    """One conditioned RTS step: (A, B, c, Ω) of s_i from those of s_{i+1} (module docstring)."""
    X, P_pred, L, J, Gm, T1, T2 = mat[0], mat[1], mat[2], mat[3], mat[4], mat[5], mat[6]
    mul(Phi, P, X, n)  # Φ P_i
    mul_t(X, Phi, P_pred, n)
    for i in range(n):
        for k in range(n):
            P_pred[i, k] += Q[i, k]  # P⁻_{i+1}
    _cholesky(P_pred, L, n)
    solve_lower(L, X, n, n)
    solve_upper_t(L, X, n, n)  # X = (P⁻)⁻¹ Φ P_i = Jᵀ
    for i in range(n):
        for k in range(n):
            J[i, k] = X[k, i]
    mul(J, Phi, Gm, n)
    for i in range(n):
        for k in range(n):
            Gm[i, k] = (1.0 if i == k else 0.0) - Gm[i, k]  # G = I - J Φ
    mul(Gm, K, T1, n)
    mul(J, A_next, T2, n)
    for i in range(n):
        for k in range(n):
            A[i, k] = T1[i, k] + T2[i, k]
    mul(J, B_next, B, n)
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += Gm[i, k] * m[k] + J[i, k] * c_next[k]
        c[i] = acc
    mul(Gm, P, T1, n)
    mul_t(T1, Gm, O, n)  # G P Gᵀ
    for i in range(n):
        for k in range(n):
            T2[i, k] = Q[i, k] + O_next[i, k]
    mul(J, T2, T1, n)
    mul_t(T1, J, T2, n)  # J (Q + Ω_{i+1}) Jᵀ
    for i in range(n):
        for k in range(n):
            O[i, k] += T2[i, k]


@njit(cache=True)
def recover_samples(Phi, Q, H, rows, group_index, z, cw, vu_pos, first, count, step_offset, step_u,
                    x_anchor, P_anchor, cross, pairs, out_x, out_cov):
    """Means and chosen covariance entries of every eliminated sample, written in place.

    The RTS step conditioned on a (Rauch, Tung & Striebel 1965): with J_i = P_i Φᵀ (P⁻_{i+1})⁻¹,
    G_i = I - J_i Φ, each s_i = A_i a + B_i b + c_i + n_i (n_i independent of a, b; s_{M+1} = b):

        A_i = G_i K_i + J_i A_{i+1},  B_i = J_i B_{i+1},  c_i = G_i m_i + J_i c_{i+1},
        Ω_i = G_i P_i G_iᵀ + J_i (Q + Ω_{i+1}) J_iᵀ        (Joseph form: symmetric, never negative)

    so mean_i = A_i x_a + B_i x_b + c_i and Cov_i = [A_i B_i] C [A_i B_i]ᵀ + Ω_i for the anchors'
    joint C.

    Args:
        Phi … step_u: as for ``interval_factors``.
        x_anchor: (J, 12) the solved anchors; P_anchor: (J, 12, 12) their marginals; cross:
            (J-1, 12, 12) Cov(a_j, a_{j+1}) (interval j lies between anchors j and j+1).
        pairs: (c, 2) the covariance entries (k, l) wanted per sample.
        out_x: (N, 12), out_cov: (N, c); rows first[j] … first[j] + count[j] - 1 are written.
    """
    G, _, p, _ = Phi.shape
    M_max = max(count.max(), 1) if count.size else 1
    m_all, K_all, P_all = np.zeros((M_max, p)), np.zeros((M_max, p, p)), np.zeros((M_max, p, p))
    A_s, B_s, O_s = np.zeros((G, M_max, p, p)), np.zeros((G, M_max, p, p)), np.zeros((G, M_max, p, p))
    c_s = np.zeros((G, M_max, p))
    vec, mat = np.zeros((6, p)), np.zeros((7, p, p))
    zero_m, zero_v, eye = np.zeros((p, p)), np.zeros(p), np.eye(p)
    no_R, no_r = np.zeros((0, 0)), np.zeros(0)
    sizes = (group_index >= 0).sum(axis=1)
    group_of, pos_of = np.zeros(N_STATE, np.int64), np.zeros(N_STATE, np.int64)
    for g in range(G):
        for r in range(sizes[g]):
            group_of[group_index[g, r]] = g
            pos_of[group_index[g, r]] = r
    C = np.empty((2 * N_STATE, 2 * N_STATE))
    for j in range(first.shape[0]):
        M = count[j]
        if M == 0:
            continue
        C[:N_STATE, :N_STATE] = P_anchor[j]
        C[:N_STATE, N_STATE:] = cross[j]
        C[N_STATE:, :N_STATE] = cross[j].T
        C[N_STATE:, N_STATE:] = P_anchor[j + 1]
        steps = step_u[step_offset[j]:step_offset[j] + M + 1]
        for g in range(G):
            n = sizes[g]
            _forward(Phi[g], Q[g], H[g], rows[g], z, cw, vu_pos[g], first[j], steps, M, n, False, no_R, no_r, True,
                     m_all, K_all, P_all, vec, mat)
            for i in range(M - 1, -1, -1):  # s_{M+1} = b: A = 0, B = I, c = 0, Ω = 0
                last = i == M - 1
                _backward_step(Phi[g, steps[i + 1]], Q[g, steps[i + 1]], m_all[i], K_all[i], P_all[i],
                               zero_m if last else A_s[g, i + 1], eye if last else B_s[g, i + 1],
                               zero_v if last else c_s[g, i + 1], zero_m if last else O_s[g, i + 1],
                               A_s[g, i], B_s[g, i], c_s[g, i], O_s[g, i], n, mat)
        for i in range(M):
            _sample_moments(A_s[:, i], B_s[:, i], c_s[:, i], O_s[:, i], group_index, sizes, group_of, pos_of,
                            x_anchor[j], x_anchor[j + 1], C, pairs, out_x[first[j] + i], out_cov[first[j] + i])


@njit(cache=True)
def _sample_moments(A, B, c, O, group_index, sizes, group_of, pos_of, x_a, x_b, C, pairs, out_x, out_cov):
    """One sample's mean A x_a + B x_b + c and covariance entries ([A B] C [A B]ᵀ + Ω)_kl, each
    group's (A, B, c, Ω) acting on its own states of a and b only."""
    for k in range(N_STATE):
        g, r = group_of[k], pos_of[k]
        acc = c[g, r]
        for q in range(sizes[g]):
            acc += A[g, r, q] * x_a[group_index[g, q]] + B[g, r, q] * x_b[group_index[g, q]]
        out_x[k] = acc
    for e in range(pairs.shape[0]):
        k, l = pairs[e, 0], pairs[e, 1]
        g, r, h, t = group_of[k], pos_of[k], group_of[l], pos_of[l]
        acc = O[g, r, t] if g == h else 0.0
        for q in range(sizes[g]):
            a1, b1 = group_index[g, q], N_STATE + group_index[g, q]
            A_rq, B_rq = A[g, r, q], B[g, r, q]
            for v in range(sizes[h]):
                a2, b2 = group_index[h, v], N_STATE + group_index[h, v]
                A_tv, B_tv = A[h, t, v], B[h, t, v]
                acc += A_rq * (C[a1, a2] * A_tv + C[a1, b2] * B_tv) + B_rq * (C[b1, a2] * A_tv + C[b1, b2] * B_tv)
        out_cov[e] = acc
