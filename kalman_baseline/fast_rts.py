"""The RTS pass over the compiled filter, for full-length runs: memory O(epochs + one piece).

``rts.rts_smooth`` needs every step's Φ, x⁻, P⁻, x, P (gigabytes at 1 kHz for 15 minutes). Here the
forward pass keeps only checkpoints (``fast.forward_filter_checkpointed``: the filtered state
entering each piece, a piece being the accelerometer samples up to a GNSS epoch and that epoch),
and the backward pass (``rts_backward``) re-runs each piece from its checkpoint, last to first,
with the same compiled kernel before smoothing through it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from phasefusion.model import N_MARGINAL, StateModel, marginal_layout

from phasefusion.problem import EstimationProblem
from phasefusion.small_linalg import cholesky_lower, solve_lower, solve_upper_t

from .fast import (_A0, _LFE, _LFN, _N, _R0, _V0, CHUNK_SAMPLES, Checkpoints, _accel_segment, _propagate,
                   _store_covariance, accel_coupling, filter_parameters, forward_filter_checkpointed)
from .filter import FilterResult, forward_filter
from .rts import rts_smooth


@njit(cache=True)
def _phi_times(A, dt, B):
    """A ← Φ(Δt) A in place: Φ's row operations (eq. 11 per axis, eq. 16 for a_lf)."""
    half = 0.5 * dt * dt
    decay = np.exp(-B * dt)
    for i in range(3):
        r, v, a = _R0 + i, _V0 + i, _A0 + i
        for j in range(_N):
            A[r, j] += dt * A[v, j] + half * A[a, j]
            A[v, j] += dt * A[a, j]
    for j in range(_N):
        A[_LFE, j] *= decay
        A[_LFN, j] *= decay


@njit(cache=True)
def _cholesky_solve(S, A, L, G):
    """G = S⁻¹ A for a symmetric positive definite S (12 × 12, its lower triangle); returns success."""
    if not cholesky_lower(S, L, _N):
        return False
    G[:, :] = A
    solve_lower(L, G, _N, _N)  # L Y = A
    solve_upper_t(L, G, _N, _N)  # Lᵀ G = Y
    return True


@njit(cache=True)
def _rts_step(x, P, dt_next, B, x_pred_next, P_pred_next, xs, Ps, A, L, G, D, DG):
    """One RTS step backwards: (xs, Ps) at k+1 in, at k out, in place (the module's recursion).

    G = (P⁻_{k+1})⁻¹ Φ P_k = C_kᵀ, so x^s = x + Gᵀ d and P^s = P + Gᵀ D G; A, L, G, D, DG are
    12 × 12 work arrays.
    """
    A[:, :] = P
    _phi_times(A, dt_next, B)  # Φ P_k
    if not _cholesky_solve(P_pred_next, A, L, G):
        G[:, :] = np.linalg.solve(P_pred_next, A)  # P⁻ not positive definite in floating point: LU
    for i in range(_N):
        for j in range(_N):
            D[i, j] = Ps[i, j] - P_pred_next[i, j]
    for i in range(_N):  # x^s_k = x_k + C_k (x^s_{k+1} - x⁻_{k+1}); column 0 of DG holds the difference
        DG[i, 0] = xs[i] - x_pred_next[i]
    for i in range(_N):
        value = x[i]
        for k in range(_N):
            value += G[k, i] * DG[k, 0]
        xs[i] = value
    for i in range(_N):  # D G
        for j in range(_N):
            DG[i, j] = 0.0
        for k in range(_N):
            d_ik = D[i, k]
            for j in range(_N):
                DG[i, j] += d_ik * G[k, j]
    for i in range(_N):  # P^s_k = P_k + Gᵀ (D G): the upper triangle, mirrored (symmetric by construction)
        for j in range(i, _N):
            Ps[i, j] = P[i, j]
    for k in range(_N):
        for i in range(_N):
            g = G[k, i]
            for j in range(i, _N):
                Ps[i, j] += g * DG[k, j]
    for i in range(_N):
        for j in range(i + 1, _N):
            Ps[j, i] = Ps[i, j]


@njit(cache=True)
def _backward(ck_x, ck_P, ck_t, start, stop, gnss, piece_sigma, piece_rate, piece_alpha, gnss_t, t_acc, z_acc, coupling,
              q_tau, R_acc, forward_x, out_x, out_P, bx, bP, bx_pred, bP_pred):
    """The backward pass over all pieces (the module's steps 1-3); returns max |re-run x - forward x|.

    piece_sigma, piece_rate, piece_alpha: (c,) a_lf's σ and B and (c, 3) α of each piece, as the
    forward pass used them.
    bx, bP, bx_pred, bP_pred: buffers of one piece, (m + 1, 12) and (m + 1, 12, 12) for the
    longest piece's m samples plus its GNSS epoch.
    """
    mismatch = 0.0
    x, P = np.empty(_N), np.empty((_N, _N))
    xs, Ps = np.empty(_N), np.empty((_N, _N))  # smoothed at the step after the current one
    x_pred_next, P_pred_next = np.empty(_N), np.empty((_N, _N))
    dt_next, B_next = 0.0, 0.0
    have_next = False
    dt = np.empty(bx.shape[0])
    A, L, G, D, DG = np.empty((_N, _N)), np.zeros((_N, _N)), np.empty((_N, _N)), np.empty((_N, _N)), np.empty((_N, _N))
    for p in range(start.shape[0] - 1, -1, -1):
        a, b, j = start[p], stop[p], gnss[p]
        sigma_lf, B, alpha = piece_sigma[p], piece_rate[p], piece_alpha[p]
        m = b - a
        x[:] = ck_x[p]
        P[:, :] = ck_P[p]
        t_prev, _ = _accel_segment(x, P, ck_t[p], t_acc[a:b], z_acc[a:b], coupling[a:b], alpha, B, sigma_lf, q_tau,
                                   R_acc, bx, bP, 0, bx_pred, bP_pred, 0.0)
        for k in range(m):
            dt[k] = t_acc[a + k] - (t_acc[a + k - 1] if k > 0 else ck_t[p])  # the Δt the kernel used
            for i in range(_N):
                mismatch = max(mismatch, abs(bx[k, i] - forward_x[a + k, i]))
        steps = m
        if j >= 0:  # the GNSS epoch: its prediction here, its filtered state the next checkpoint
            dt[m] = max(gnss_t[j] - t_prev, 0.0)
            _propagate(x, P, dt[m], alpha, B, sigma_lf, q_tau)
            bx_pred[m] = x
            bP_pred[m] = P
            bx[m] = ck_x[p + 1]
            bP[m] = ck_P[p + 1]
            steps = m + 1
        for s in range(steps - 1, -1, -1):
            if have_next:
                _rts_step(bx[s], bP[s], dt_next, B_next, x_pred_next, P_pred_next, xs, Ps, A, L, G, D, DG)
            else:  # the last step: smoothed = filtered
                xs[:] = bx[s]
                Ps[:, :] = bP[s]
                have_next = True
            if s < m:
                out_x[a + s] = xs
                _store_covariance(out_P, a + s, Ps)
            x_pred_next[:] = bx_pred[s]
            P_pred_next[:, :] = bP_pred[s]
            dt_next, B_next = dt[s], B  # Φ of the step into s, in its own piece
    return mismatch


def rts_backward(model: StateModel, inputs: EstimationProblem, forward: FilterResult, checkpoints: Checkpoints,
                 covariance: str = "marginal"):
    """The RTS pass from a checkpointed forward run; smoothed states at every accelerometer sample.

    The pieces are taken from the last to the first; for each, the pass

    1. re-runs the forward filter from its checkpoint over its accelerometer samples with the same
       compiled kernel (``fast._accel_segment``), so bit for bit the first pass, keeping the piece's
       x, P, x⁻, P⁻ in buffers allocated once;
    2. predicts to the piece's GNSS epoch (Φ, Q from Δt); the filtered state after that epoch's
       update is the next checkpoint, so the update is not repeated and double differences need
       neither H nor a Python call here;
    3. runs the RTS recursion (Rauch, Tung & Striebel 1965) backwards through the piece,

        C_k = P_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹                      (a Cholesky solve, not an inverse)
        x^s_k = x_k + C_k (x^s_{k+1} - x⁻_{k+1})
        P^s_k = P_k + C_k (P^s_{k+1} - P⁻_{k+1}) C_kᵀ          (its upper triangle, mirrored)

    carrying (x^s, x⁻, P^s, P⁻, Δt) of a piece's first step into the piece before it.

    Args:
        model, inputs: those of the forward run (``fast.forward_filter_checkpointed``).
        forward: its result (only its x is read, to check that the re-run repeats it).
        checkpoints: its checkpoints.
        covariance: "full" gives P^s (n, 12, 12); "marginal" (n, 13): the 12 variances and cov(v_e, v_n).
    Returns:
        (x^s (n, 12), P^s).
    """
    if covariance not in ("full", "marginal"):
        raise ValueError(f"covariance must be 'full' or 'marginal', not {covariance!r}")
    t_acc = np.ascontiguousarray(inputs.accel_t_rel_s, dtype=float)
    z_acc = np.ascontiguousarray(inputs.accel_enu_mps2, dtype=float)
    n = t_acc.size
    rows = int((checkpoints.stop - checkpoints.start).max()) + 1  # the longest piece and its GNSS epoch
    buffers = (np.empty((rows, _N)), np.empty((rows, _N, _N)), np.empty((rows, _N)), np.empty((rows, _N, _N)))
    out_x = np.empty((n, _N))
    out_P = np.empty((n, _N, _N)) if covariance == "full" else np.empty((n, N_MARGINAL))
    ck = checkpoints
    _, _, _, q_tau, R_acc = filter_parameters(model)
    alpha, rate, sigma = ck.piece_parameters()
    mismatch = _backward(ck.x, ck.P, ck.t_rel_s, ck.start, ck.stop, ck.gnss, sigma, rate, alpha,
                         forward.gnss_t_rel_s, t_acc, z_acc, accel_coupling(inputs), q_tau, R_acc,
                         np.ascontiguousarray(forward.x),
                         out_x, out_P, *buffers)
    if mismatch != 0.0:  # a bug (the kernels are deterministic), not bad input
        raise RuntimeError(f"the RTS pass's re-run left the forward pass by {mismatch:g}: not bit for bit")
    return out_x, out_P


def rts_smooth_fast(model: StateModel, inputs: EstimationProblem, differences: str = "single",
                    covariance: str = "marginal", chunk_samples: int = CHUNK_SAMPLES):
    """Forward filter and RTS pass of a run, compiled and memory-lean.

    The plain ``rts_smooth(forward_filter(..., keep_steps=True))`` on the same inputs, to rounding,
    and tested against it. A GNSS-only run (short: no 1 kHz samples) takes that plain path.

    Args:
        model, inputs, differences: as ``forward_filter``.
        covariance: "full" or "marginal" (see ``rts_backward``); the forward result's P likewise.
        chunk_samples: longest stretch of samples between two checkpoints (bounds the buffers).
    Returns:
        (forward FilterResult without steps, x^s (n, 12), P^s (n, 12, 12) or (n, 13)).
    """
    if inputs.accel_t_rel_s is None:
        forward = forward_filter(model, inputs, differences, keep_steps=True)
        x_s, P_s = rts_smooth(forward)
        forward = dataclasses.replace(forward, steps=[])
        if covariance == "marginal":
            return dataclasses.replace(forward, P=marginal_layout(forward.P)), x_s, marginal_layout(P_s)
        return forward, x_s, P_s
    forward, checkpoints = forward_filter_checkpointed(model, inputs, differences, covariance, chunk_samples)
    x_s, P_s = rts_backward(model, inputs, forward, checkpoints, covariance)
    return forward, x_s, P_s
