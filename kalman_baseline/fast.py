"""The same filter, fast: the 1 kHz accelerometer steps compiled with numba.

Between two GNSS epochs every step is a propagation over Δt and a linear accelerometer update; the
kernels exploit the model's structure instead of multiplying 12 × 12 matrices:

- Φ couples only (r, v, a) of one axis, decays a_lf and keeps τ (eq. 11, 12, 16), so Φ P Φᵀ is a few
  row and column operations; Q is ``StateModel.discretize``'s closed form with the interval's α, B
  and σ_lf from ``phasefusion.schedule.process_schedule`` (``ProcessSchedule``);
- H of the accelerometer (eq. 15) picks a_e - a_lf_e and a_n - a_lf_n (plus the grade's coupling
  times v_u, ``phasefusion.problem``), so H P is a few row sums and the Joseph form costs O(12²);
- the single-difference update (eq. 4) builds h, H = [-u, …, 1] and the elevation weights row by
  row and solves with a Cholesky factor of the m × m innovation covariance.

Double differences take the Python update (``filter.gnss_linearization``). ``forward_filter_fast``
returns the reference ``forward_filter``'s ``FilterResult`` (without stored steps), tested against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from phasefusion.measurements import MIN_SIN_ELEVATION, VU, accelerometer_r, phase_row_noise
from phasefusion.model import ACC, ACC_LF, CLOCK, COV_VE_VN, N_MARGINAL, N_STATES, POS, VEL, StateModel

from phasefusion.problem import EstimationProblem
from phasefusion.rules import gap_threshold_s
from phasefusion.schedule import ProcessSchedule, process_schedule

from .filter import STATUS_COAST, STATUS_FIXED, STATUS_INIT, FilterResult, _update, forward_filter, gnss_linearization

CHUNK_SAMPLES = 4096  # longest piece between two checkpoints: the RTS pass's buffers stay at 10 MB
LOG_2PI = float(np.log(2.0 * np.pi))


# The state layout as the kernels index it (phasefusion.model): compile-time constants for numba.
_N = N_STATES
_R0, _V0, _A0, _LF0, _TAU = POS.start, VEL.start, ACC.start, ACC_LF.start, CLOCK
_AE, _AN, _LFE, _LFN, _VU = ACC.start, ACC.start + 1, ACC_LF.start, ACC_LF.start + 1, VU
_COV_VE_VN = COV_VE_VN


@njit(cache=True)
def _propagate(x, P, dt, alpha, B, sigma_lf, q_tau):
    """x ← Φx, P ← ΦPΦᵀ + Q in place, for the 12-state model (eq. 9-16): ``StateModel.discretize``'s
    Φ(Δt), Q(Δt) with α (3,), a_lf's rate B and σ_lf, the clock's PSD q_τ."""
    half = 0.5 * dt * dt
    decay = np.exp(-B * dt)
    for i in range(3):  # x: eq. (11)
        x[_R0 + i] += dt * x[_V0 + i] + half * x[_A0 + i]
        x[_V0 + i] += dt * x[_A0 + i]
    x[_LFE] *= decay
    x[_LFN] *= decay
    for side in range(2):  # rows (T = Φ P), then columns (T Φᵀ)
        for i in range(3):
            r, v, a = _R0 + i, _V0 + i, _A0 + i
            for j in range(_N):
                if side == 0:
                    P[r, j] += dt * P[v, j] + half * P[a, j]
                    P[v, j] += dt * P[a, j]
                else:
                    P[j, r] += dt * P[j, v] + half * P[j, a]
                    P[j, v] += dt * P[j, a]
        for j in range(_N):
            if side == 0:
                P[_LFE, j] *= decay
                P[_LFN, j] *= decay
            else:
                P[j, _LFE] *= decay
                P[j, _LFN] *= decay
    for i in range(3):  # + Q, the closed form
        r, v, a = _R0 + i, _V0 + i, _A0 + i
        al = alpha[i]
        P[r, r] += al * dt**5 / 20.0
        P[r, v] += al * dt**4 / 8.0
        P[v, r] += al * dt**4 / 8.0
        P[r, a] += al * dt**3 / 6.0
        P[a, r] += al * dt**3 / 6.0
        P[v, v] += al * dt**3 / 3.0
        P[v, a] += al * dt**2 / 2.0
        P[a, v] += al * dt**2 / 2.0
        P[a, a] += al * dt
    q_lf = -sigma_lf * sigma_lf * np.expm1(-2.0 * B * dt)
    P[_LFE, _LFE] += q_lf
    P[_LFN, _LFN] += q_lf
    P[_TAU, _TAU] += q_tau * dt


@njit(cache=True)
def _accel_update(x, P, z, R, c):
    """The update with one rotated accelerometer pair, ``measurements.accelerometer``:
    z = [a_e - a_lf_e, a_n - a_lf_n] + c v_u + v, v ~ N(0, R) (eq. 1, 15; c: the grade's coupling,
    2 numbers), Joseph form exploiting the sparse H; returns the sample's yᵀS⁻¹y + log det(2πS)."""
    HP = np.empty((2, _N))
    for j in range(_N):
        HP[0, j] = P[_AE, j] - P[_LFE, j] + c[0] * P[_VU, j]
        HP[1, j] = P[_AN, j] - P[_LFN, j] + c[1] * P[_VU, j]
    S = np.empty((2, 2))
    S[0, 0] = HP[0, _AE] - HP[0, _LFE] + c[0] * HP[0, _VU] + R[0, 0]
    S[0, 1] = HP[0, _AN] - HP[0, _LFN] + c[1] * HP[0, _VU] + R[0, 1]
    S[1, 0] = HP[1, _AE] - HP[1, _LFE] + c[0] * HP[1, _VU] + R[1, 0]
    S[1, 1] = HP[1, _AN] - HP[1, _LFN] + c[1] * HP[1, _VU] + R[1, 1]
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    Si = np.empty((2, 2))
    Si[0, 0], Si[0, 1], Si[1, 0], Si[1, 1] = S[1, 1] / det, -S[0, 1] / det, -S[1, 0] / det, S[0, 0] / det
    y0 = z[0] - (x[_AE] - x[_LFE] + c[0] * x[_VU])
    y1 = z[1] - (x[_AN] - x[_LFN] + c[1] * x[_VU])
    K = np.empty((_N, 2))
    for i in range(_N):  # K = (HP)ᵀ S⁻¹
        K[i, 0] = HP[0, i] * Si[0, 0] + HP[1, i] * Si[1, 0]
        K[i, 1] = HP[0, i] * Si[0, 1] + HP[1, i] * Si[1, 1]
    for i in range(_N):
        x[i] += K[i, 0] * y0 + K[i, 1] * y1
    KS = np.empty((_N, 2))
    for i in range(_N):
        KS[i, 0] = K[i, 0] * S[0, 0] + K[i, 1] * S[1, 0]
        KS[i, 1] = K[i, 0] * S[0, 1] + K[i, 1] * S[1, 1]
    for i in range(_N):  # Joseph: P - K HP - (K HP)ᵀ + K S Kᵀ
        for j in range(i, _N):
            value = (P[i, j] - K[i, 0] * HP[0, j] - K[i, 1] * HP[1, j] - K[j, 0] * HP[0, i] - K[j, 1] * HP[1, i]
                     + KS[i, 0] * K[j, 0] + KS[i, 1] * K[j, 1])
            P[i, j] = value
            P[j, i] = value
    quad = y0 * (Si[0, 0] * y0 + Si[0, 1] * y1) + y1 * (Si[1, 0] * y0 + Si[1, 1] * y1)
    return quad + np.log(det) + 2.0 * LOG_2PI


@njit(cache=True)
def _sd_update(x, P, sat_ref, sat_rov, z, a2, b2, scale, extra):
    """Single-difference update (eq. 4, τ in the state) in Joseph form; returns the NIS and log det(2πS).

    ``measurements.single_difference``: h = |s_rov - r| - |s_ref| + τ, H = [-u, 0, …, 1], R diagonal:
    each row's ``scale`` times the elevation weighting σ² = a² + b²/sin²(el) at each receiver, plus
    its ``extra`` (``measurements.phase_row_noise``).
    """
    m = z.shape[0]
    HP = np.empty((m, _N))
    y = np.empty(m)
    var = np.empty(m)
    u = np.empty((m, 3))
    for i in range(m):
        le, ln, lu = sat_rov[i, 0] - x[_R0], sat_rov[i, 1] - x[_R0 + 1], sat_rov[i, 2] - x[_R0 + 2]
        rng = np.sqrt(le * le + ln * ln + lu * lu)
        ref = np.sqrt(sat_ref[i, 0] ** 2 + sat_ref[i, 1] ** 2 + sat_ref[i, 2] ** 2)
        u[i, 0], u[i, 1], u[i, 2] = le / rng, ln / rng, lu / rng
        y[i] = z[i] - (rng - ref + x[_TAU])
        sin_rov = max(np.sin(np.arctan2(lu, np.sqrt(le * le + ln * ln))), MIN_SIN_ELEVATION)
        sin_ref = max(np.sin(np.arctan2(sat_ref[i, 2], np.sqrt(sat_ref[i, 0] ** 2 + sat_ref[i, 1] ** 2))),
                      MIN_SIN_ELEVATION)
        var[i] = scale[i] * (2.0 * a2 + b2 / (sin_rov * sin_rov) + b2 / (sin_ref * sin_ref)) + extra[i]
        for j in range(_N):
            HP[i, j] = -u[i, 0] * P[_R0, j] - u[i, 1] * P[_R0 + 1, j] - u[i, 2] * P[_R0 + 2, j] + P[_TAU, j]
    S = np.empty((m, m))
    for i in range(m):
        for k in range(m):
            S[i, k] = -u[k, 0] * HP[i, _R0] - u[k, 1] * HP[i, _R0 + 1] - u[k, 2] * HP[i, _R0 + 2] + HP[i, _TAU]
        S[i, i] += var[i]
    S = 0.5 * (S + S.T)
    L = np.linalg.cholesky(S)
    # K = (HP)ᵀ S⁻¹ and S⁻¹ y, by two triangular solves each
    W = np.linalg.solve(L, HP)  # L⁻¹ HP
    w = np.linalg.solve(L, y)
    K = np.linalg.solve(L.T, W).T
    nis = float(np.sum(w * w))
    x += K @ y
    KS = K @ S
    KHP = K @ HP
    for i in range(_N):
        for j in range(i, _N):
            value = P[i, j] - KHP[i, j] - KHP[j, i] + np.dot(KS[i], K[j])
            P[i, j] = value
            P[j, i] = value
    return nis, 2.0 * np.sum(np.log(np.diag(L))) + m * LOG_2PI


@njit(cache=True)
def _store_covariance(out_P, row, P):
    """out_P[row] = P (n, 12, 12), or the 12 variances and cov(v_e, v_n) for a (n, 13) out_P."""
    if out_P.ndim == 3:
        out_P[row] = P
    else:
        for i in range(_N):
            out_P[row, i] = P[i, i]
        out_P[row, _COV_VE_VN] = P[_V0, _V0 + 1]


@njit(cache=True)
def _accel_segment(x, P, t_prev, times, z, coupling, alpha, B, sigma_lf, q_tau, R_acc, out_x, out_P, start,
                   pred_x, pred_P, neg2_log_likelihood):
    """Process accelerometer samples times[k], z[k] (grade couplings coupling[k]); write outputs
    from row ``start``; returns t and neg2_log_likelihood plus each sample's yᵀS⁻¹y + log det(2πS)
    (added in sample order, so however the samples are cut into pieces the sum is the same).

    out_P is (n, 12, 12) for full covariances, or (n, 13) for what a solution needs: the 12
    variances and the East-North velocity covariance (a gigabyte less for 900 000 samples).
    pred_x (n, 12), pred_P (n, 12, 12) receive each step's prediction x⁻, P⁻ (for the RTS pass);
    give them zero rows to keep none.
    """
    keep_pred = pred_x.shape[0] > 0
    for k in range(times.shape[0]):
        _propagate(x, P, times[k] - t_prev, alpha, B, sigma_lf, q_tau)
        if keep_pred:
            pred_x[start + k] = x
            pred_P[start + k] = P
        neg2_log_likelihood += _accel_update(x, P, z[k], R_acc, coupling[k])
        out_x[start + k] = x
        _store_covariance(out_P, start + k, P)
        t_prev = times[k]
    return t_prev, neg2_log_likelihood


@dataclass(frozen=True)
class Checkpoints:
    """Where the forward pass can be re-run from, piece by piece (the RTS pass's memory).

    Piece p processes the accelerometer samples start[p]:stop[p], then the GNSS epoch gnss[p] if
    gnss[p] ≥ 0. x[p], P[p] is the filtered state entering piece p, at t_rel_s[p] (x[0]: the
    prior); x[c], P[c] is the state after the last piece.

    Attributes:
        x: (c + 1, 12); P: (c + 1, 12, 12); t_rel_s: (c + 1,); start, stop, gnss: (c,) int64;
        interval: (c,) int64, the interval of the GNSS epochs each piece lies in (a piece never
        crosses an epoch); schedule: the process noise of those intervals.
    """

    x: np.ndarray
    P: np.ndarray
    t_rel_s: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    gnss: np.ndarray
    interval: np.ndarray
    schedule: ProcessSchedule

    def piece_parameters(self):
        """(α (c, 3), B (c,), σ_lf (c,)) over each piece, contiguous, as the compiled kernels take them."""
        s, j = self.schedule, self.interval
        return (np.ascontiguousarray(s.alpha_m2ps5[j]), np.ascontiguousarray(s.lf_rate_per_s[j]),
                np.ascontiguousarray(s.lf_sigma_mps2[j]))


def _pieces(boundaries: np.ndarray, n: int, chunk: int):
    """(start, stop, gnss) of the pieces: the samples before each GNSS epoch and the epoch, cut at chunk."""
    pieces = []
    low = 0
    for j, high in enumerate([*boundaries.tolist(), n]):
        closing = j if j < boundaries.size else -1  # the samples after the last epoch close with none
        while high - low > chunk:
            pieces.append((low, low + chunk, -1))
            low += chunk
        if high > low or closing >= 0:
            pieces.append((low, high, closing))
        low = high
    start, stop, gnss = np.array(pieces, dtype=np.int64).reshape(-1, 3).T
    return np.ascontiguousarray(start), np.ascontiguousarray(stop), np.ascontiguousarray(gnss)


def forward_filter_fast(model: StateModel, inputs: EstimationProblem, differences: str = "single",
                        covariance: str = "full") -> FilterResult:
    """``forward_filter`` with the accelerometer steps compiled (same result, same order of events).

    Args:
        covariance: "full" keeps P (n, 12, 12); "marginal" keeps only P (n, 13): the 12 variances
            and cov(v_e, v_n), what a solution table needs (see ``tables.solution_table``).
    """
    if inputs.accel_t_rel_s is None:  # GNSS-only runs are short: the reference is fast enough
        return forward_filter(model, inputs, differences)
    return _forward(model, inputs, differences, covariance, None)[0]


def forward_filter_checkpointed(model: StateModel, inputs: EstimationProblem, differences: str = "single",
                                covariance: str = "marginal", chunk_samples: int = CHUNK_SAMPLES):
    """``forward_filter_fast`` of a run with accelerometers, keeping the checkpoints of the RTS pass.

    For the RTS pass (``fast_rts``) the forward pass keeps checkpoints instead of every step: the
    filtered (x, P) entering each piece of the run, a piece being the accelerometer samples up to a
    GNSS epoch and that epoch (split every ``chunk_samples`` samples where GNSS is missing for long).

    Returns:
        (FilterResult, Checkpoints): the result is ``forward_filter_fast``'s, bit for bit.
    """
    if inputs.accel_t_rel_s is None:
        raise ValueError("checkpoints cut the accelerometer samples: a GNSS-only run has none")
    if chunk_samples < 1:
        raise ValueError(f"chunk_samples must be at least 1, not {chunk_samples}")
    return _forward(model, inputs, differences, covariance, int(chunk_samples))


def accel_coupling(inputs: EstimationProblem) -> np.ndarray:
    """(n, 2) each sample's grade coupling on v_u as the kernels take it (zeros where the inputs have none)."""
    if inputs.accel_grade_coupling_per_s is None:
        return np.zeros((inputs.accel_t_rel_s.size, 2))
    return np.ascontiguousarray(inputs.accel_grade_coupling_per_s, dtype=float)


def filter_parameters(model: StateModel):
    """(α (3,), B, σ_lf, q_τ, R_acc (2, 2)): the model's numbers as the compiled kernels take them."""
    alpha = np.array(model.accel_rw_psd_m2ps5, dtype=float)
    R_acc = np.ascontiguousarray(accelerometer_r(model))
    return alpha, model.lf_rate_per_s, model.lf_sigma_mps2, model.clock_rw_psd_m2ps, R_acc


def _forward(model: StateModel, inputs: EstimationProblem, differences: str, covariance: str, chunk: int | None):
    """The compiled forward pass; checkpoints kept when a chunk length is given (else None)."""
    if covariance not in ("full", "marginal"):
        raise ValueError(f"covariance must be 'full' or 'marginal', not {covariance!r}")
    t_acc = np.ascontiguousarray(inputs.accel_t_rel_s, dtype=float)
    z_acc = np.ascontiguousarray(inputs.accel_enu_mps2, dtype=float)
    coupling = accel_coupling(inputs)
    n = t_acc.size
    gnss_t = inputs.gnss_t_rel_s
    t_prev = float(min(t_acc[0], gnss_t[0]))
    x, P = inputs.initial_state(model, t_prev)
    out_x = np.empty((n, _N))
    out_P = np.empty((n, _N, _N)) if covariance == "full" else np.empty((n, N_MARGINAL))
    _, _, _, q_tau, R_acc = filter_parameters(model)
    weights = (model.phase_sigma_m**2, model.phase_sigma_elev_m**2)
    no_x, no_P = np.empty((0, _N)), np.empty((0, _N, _N))
    # an accelerometer sample at the very time of a GNSS epoch comes before it (as the sort does)
    boundaries = np.searchsorted(t_acc, gnss_t, side="right")
    keep = chunk is not None
    start, stop, gnss = _pieces(boundaries, n, chunk if keep else n)
    # the process noise per piece: a piece never crosses an epoch, so it lies in one interval of them
    piece_interval = gnss.copy()  # pieces of samples alone lie in the interval of their first sample
    piece_interval[gnss < 0] = inputs.interval_of(t_acc[start[gnss < 0]])
    schedule = process_schedule(model, inputs)
    piece_alpha = np.ascontiguousarray(schedule.alpha_m2ps5[piece_interval])
    piece_rate, piece_sigma = schedule.lf_rate_per_s[piece_interval], schedule.lf_sigma_mps2[piece_interval]
    c = start.size + 1 if keep else 0
    ck_x, ck_P, ck_t = np.empty((c, _N)), np.empty((c, _N, _N)), np.empty(c)
    nis, nis_dof = [], []
    neg2_log_likelihood = 0.0
    for p in range(start.size):
        if keep:
            ck_x[p], ck_P[p], ck_t[p] = x, P, t_prev
        a, b, j = start[p], stop[p], gnss[p]
        params = (piece_alpha[p], piece_rate[p], piece_sigma[p], q_tau)
        t_prev, neg2_log_likelihood = _accel_segment(x, P, t_prev, t_acc[a:b], z_acc[a:b], coupling[a:b], *params,
                                                     R_acc, out_x, out_P, a, no_x, no_P, neg2_log_likelihood)
        if j < 0:
            continue
        epoch = inputs.gnss[j]
        _propagate(x, P, max(gnss_t[j] - t_prev, 0.0), *params)  # x⁻, P⁻ at the epoch, eq. (18)
        if differences == "single":
            freq = np.ones(epoch.z_m.size, np.int64) if epoch.freq is None else epoch.freq
            scale, extra = phase_row_noise(model, freq, epoch.correlated_m2)
            s, logdet = _sd_update(x, P, epoch.sat_ref_enu_m, epoch.sat_rov_enu_m, epoch.z_m, *weights, scale, extra)
            rows = epoch.z_m.size
        else:
            H, z_lin, R = gnss_linearization(model, x, epoch, differences)
            x, P, s, logdet = _update(x, P, H, z_lin - H @ x, R)
            x, P = np.ascontiguousarray(x), np.ascontiguousarray(P)
            rows = H.shape[0]
        nis.append(s)
        nis_dof.append(rows)
        neg2_log_likelihood += s + logdet
        t_prev = gnss_t[j]
    checkpoints = None
    if keep:
        ck_x[-1], ck_P[-1], ck_t[-1] = x, P, t_prev
        checkpoints = Checkpoints(ck_x, ck_P, ck_t, start, stop, gnss, piece_interval, schedule)
    status = np.full(n, STATUS_FIXED, dtype=object)
    last = np.searchsorted(gnss_t, t_acc, side="right") - 1  # the last GNSS epoch at or before each sample
    status[last < 0] = STATUS_INIT
    age = t_acc - gnss_t[np.maximum(last, 0)]
    status[(last >= 0) & (age > gap_threshold_s(inputs.gnss_interval_s))] = STATUS_COAST
    result = FilterResult(t_acc, out_x, out_P, status.astype(str), gnss_t, np.array(nis), np.array(nis_dof),
                          neg2_log_likelihood=neg2_log_likelihood)
    return result, checkpoints
