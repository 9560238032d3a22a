"""Cycle slips in the single differences: loss-of-lock flags, gaps, and two step tests.

The paper's eq. (6) flags a satellite when the geometry-free combination λ1φ1 - λ2φ2 of its single
difference changes between adjacent epochs by Ψ = 3 mm or more, enough for the hardest small slip,
9 cycles on L1 with 7 on L2 (λ1·9 - λ2·7 = 3.17 mm), if the noise is far below 3 mm and the
ionosphere still. Post-processing can look both ways, so the jump J at each epoch boundary is the
difference of two straight lines fitted to W epochs on either side (they take the ionosphere's
rate), and it is a slip where

    |J| ≥ max(z σ_J, Ψ / 2)

with σ_J from the data's own noise and W chosen per arc so that σ_J ≤ 3.17 mm / (z + 2.5): a 9/7
slip then stands 7.5 σ out (W = 1 without lines is eq. (6) itself). Before it, time-differenced
carrier phase finds every slip of a cycle or more on L1 or L2 (``tdcp_slips``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import GPS_WAVELENGTHS, WAVELENGTH_L1_M, WAVELENGTH_L2_M
from ..rules import gap_threshold_s, gaps_after

WAVELENGTHS_M = np.array(GPS_WAVELENGTHS)
TDCP_Z = 6.0  # outlier threshold in σ of the time-differenced single difference
TDCP_FLOOR_M = 0.04  # and never below 4 cm (a fifth of an L1 cycle)
TDCP_MIN_SATS = 5

PSI_M = 3e-3  # the paper's test limit
SMALLEST_SLIP_M = abs(9 * WAVELENGTH_L1_M - 7 * WAVELENGTH_L2_M)  # 3.17 mm
Z_THRESHOLD = 5.0
MIN_WINDOW = 3
MAX_WINDOW = 400
BLOCK = 200  # epochs per block of the robust noise estimate


@dataclass(frozen=True)
class SlipDetection:
    """Arcs of continuous, slip-free single differences.

    Attributes:
        arc: (m,) arc number of each row (rows of one arc: one satellite, no slip or gap inside).
        slip: (m,) the row starts an arc because of a slip inside continuous tracking.
        restart: (m,) the row starts an arc after a gap or at the satellite's first epoch.
        cause: (m,) 0 none, 1 loss-of-lock flag, 2 geometry-free step test, 3 time-differenced phase.
        jump_m: (m,) the geometry-free jump found at a detected slip (NaN elsewhere).
    """

    arc: np.ndarray
    slip: np.ndarray
    restart: np.ndarray
    cause: np.ndarray
    jump_m: np.ndarray


def tdcp_slips(epoch, prn, phase_m, sat_ref_enu_m, sat_rov_enu_m, approx_enu_m, sigma_m, times_rel_s,
               interval_s):
    """Rows whose L1 or L2 single difference jumps against the other satellites between adjacent epochs.

    This geometric test finds every slip that moves L1 or L2 by a cycle or more, the 9/7 one
    included (1.7 m on L1), and sizes it. It needs TDCP_MIN_SATS clean satellites; the
    geometry-free test does not (and catches what moves the two frequencies alike, e.g. 77/60
    cycles, only if the ionosphere-free combination also changes: such a slip of both frequencies
    in the ratio of their wavelengths is invisible to both tests, as to any test without a
    trajectory).

    Per epoch pair (k-1, k), with the single-difference range h_j(r) = |s_rov - r| - |s_ref| of each
    epoch's satellite positions, the changes d_f = Δ(λ_f φ_f) - (h_k(r̂) - h_{k-1}(r̂)) (the
    satellites' own motion removed at the approximate position r̂ of epoch k) of every satellite
    present at both epochs satisfy d_f = -u·Δr + Δτ_f + ε: Δr the rover's displacement, Δτ_f a
    common term per frequency. Least squares with the largest normalised residual removed while
    it exceeds max(TDCP_Z σ, TDCP_FLOOR_M), with at least TDCP_MIN_SATS satellites left. An error
    δ of r̂ leaves (u_k - u_{k-1})·δ: 20 µm at 20 Hz, 1 cm at 30 s for δ = 2 m.

    Args:
        epoch, prn: (m,) rows sorted by epoch then satellite; phase_m: (m, 2) corrected single
            differences (metres, ambiguity not removed); sat_ref_enu_m, sat_rov_enu_m: (m, 3);
            approx_enu_m: (k, 3) approximate baselines; sigma_m: (m, 2) σ of one single
            difference; times_rel_s: (k,) epoch times.
    Returns:
        flagged (m,) bool at the later epoch of a jump, and cycles (m, 2) the jump in cycles (rounded).
    """
    m = epoch.size
    flagged = np.zeros(m, bool)
    cycles = np.zeros((m, 2), int)
    starts = np.searchsorted(epoch, np.arange(times_rel_s.size))
    stops = np.searchsorted(epoch, np.arange(times_rel_s.size), side="right")
    for k in range(1, times_rel_s.size):
        if times_rel_s[k] - times_rel_s[k - 1] > gap_threshold_s(interval_s):
            continue
        now, before = np.arange(starts[k], stops[k]), np.arange(starts[k - 1], stops[k - 1])
        _, i, j = np.intersect1d(prn[now], prn[before], return_indices=True)
        rows, prev = now[i], before[j]
        r_hat = approx_enu_m[k]
        if not np.all(np.isfinite(r_hat)):
            continue
        ref_range = np.linalg.norm(sat_ref_enu_m[rows], axis=1), np.linalg.norm(sat_ref_enu_m[prev], axis=1)
        los = sat_rov_enu_m[rows] - r_hat
        rng_now = np.linalg.norm(los, axis=1)
        motion = (rng_now - ref_range[0]) - (np.linalg.norm(sat_rov_enu_m[prev] - r_hat, axis=1) - ref_range[1])
        d = (phase_m[rows] - phase_m[prev] - motion[:, None]).T.reshape(-1)  # L1 of all, then L2
        sigma = np.sqrt(sigma_m[rows] ** 2 + sigma_m[prev] ** 2).T.reshape(-1)
        n = rows.size
        H = np.zeros((2 * n, 5))
        H[:, :3] = -np.tile(los / rng_now[:, None], (2, 1))
        H[:n, 3] = H[n:, 4] = 1.0
        keep = np.isfinite(d)
        removed = []
        x = None
        while keep.reshape(2, n).all(axis=0).sum() >= TDCP_MIN_SATS:
            w = 1.0 / sigma[keep]
            x, *_ = np.linalg.lstsq(H[keep] * w[:, None], d[keep] * w, rcond=None)
            residual = np.where(keep, d - H @ x, 0.0)
            score = np.abs(residual) / np.maximum(TDCP_Z * sigma, TDCP_FLOOR_M)
            worst = int(np.argmax(score))
            if score[worst] < 1.0:
                break
            sat = worst % n
            keep[[sat, sat + n]] = False
            removed.append(sat)
        if removed and x is not None:  # size each slip against the fit of the clean satellites
            residual = d - H @ x
            for sat in removed:
                flagged[rows[sat]] = True
                for f in range(2):
                    jump = residual[sat + f * n] / WAVELENGTHS_M[f]
                    cycles[rows[sat], f] = int(np.round(jump)) if np.isfinite(jump) else 0
    return flagged, cycles


def robust_sigma(g: np.ndarray) -> np.ndarray:
    """Per-sample white-noise σ of a series, from second differences (a line and slips barely bias it).

    For white noise of σ, g[k+1] - 2 g[k] + g[k-1] has σ√6; the MAD·1.4826 of blocks of BLOCK samples
    makes it robust to the few jumps a slip causes.
    """
    n = g.size
    if n < 4:
        return np.full(n, np.nan)
    dd = g[2:] - 2 * g[1:-1] + g[:-2]
    sigma = np.empty(n)
    for start in range(0, n, BLOCK):
        block = dd[max(start - 1, 0): min(start + BLOCK, dd.size)]
        if block.size < BLOCK // 2:  # a short last block: measure it with its predecessor's samples
            block = dd[-BLOCK:]
        mad = np.median(np.abs(block - np.median(block)))
        sigma[start: start + BLOCK] = 1.4826 * mad / np.sqrt(6.0)
    return sigma


def step_statistic(t: np.ndarray, g: np.ndarray, window: int):
    """Jump J_b and its unit-noise σ factor at each boundary b (between b-1 and b), lines on both sides.

    Lines, not means: they take the ionosphere's rate, so neither the sampling interval nor the
    ionospheric drift matters.

    Returns (J, factor) of length n (index b; b = 0 and boundaries with fewer than MIN_WINDOW
    points on a side are NaN): σ_J = σ · factor.
    """
    n = t.size
    tc = t - t[0]
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones(n), tc, tc * tc, g, tc * g)]
    J = np.full(n, np.nan)
    factor = np.full(n, np.nan)
    b = np.arange(1, n)
    t_b = 0.5 * (tc[b - 1] + tc[b])
    values, variances = [], []
    for lo, hi in ((np.maximum(b - window, 0), b), (b, np.minimum(b + window, n))):
        n_w, s_t, s_tt, s_g, s_tg = (ci[hi] - ci[lo] for ci in c)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_t, mean_g = s_t / n_w, s_g / n_w
            sxx = s_tt - n_w * mean_t**2
            slope = np.where(sxx > 0, (s_tg - n_w * mean_t * mean_g) / sxx, 0.0)
            values.append(mean_g + slope * (t_b - mean_t))
            variances.append(1.0 / n_w + np.where(sxx > 0, (t_b - mean_t) ** 2 / sxx, np.inf))
        enough = n_w >= MIN_WINDOW
        values[-1] = np.where(enough, values[-1], np.nan)
    J[b] = values[1] - values[0]
    factor[b] = np.sqrt(variances[0] + variances[1])
    return J, factor


def _window(sigma: float, max_epochs: int) -> int:
    # a line of W points, read half a step beyond its end, has variance σ²(1/W + 3W/(W²-1)) ≈ 4σ²/W;
    # two of them: σ_J² ≈ 8σ²/W, so W = 8σ²/target² makes σ_J the target
    target = SMALLEST_SLIP_M / (Z_THRESHOLD + 2.5)
    w = int(np.ceil(8.0 * sigma**2 / target**2)) if np.isfinite(sigma) else MIN_WINDOW
    return int(np.clip(w, MIN_WINDOW, min(MAX_WINDOW, max_epochs)))


def _find_steps(t, g, sigma, lo, hi, found, depth=0):
    """Recursively split [lo, hi) at the strongest significant geometry-free step."""
    n = hi - lo
    if n < 2 * MIN_WINDOW or depth > 50:
        return
    s = sigma[lo:hi]
    if not np.any(np.isfinite(s)):
        return
    window = _window(float(np.nanpercentile(s, 90)), n // 2)
    J, factor = step_statistic(t[lo:hi], g[lo:hi], window)
    with np.errstate(invalid="ignore"):
        threshold = np.maximum(Z_THRESHOLD * s * factor, PSI_M / 2)
    score = np.abs(J) / threshold
    if not np.any(score >= 1.0):
        return
    b = int(np.nanargmax(score))
    found.append((lo + b, float(J[b])))
    _find_steps(t, g, sigma, lo, lo + b, found, depth + 1)
    _find_steps(t, g, sigma, lo + b, hi, found, depth + 1)


def detect_slips(epoch: np.ndarray, prn: np.ndarray, geometry_free_m: np.ndarray, lli: np.ndarray,
                 times_rel_s: np.ndarray, interval_s: float, power_failure=None,
                 geometric=None) -> SlipDetection:
    """Find slips and arcs in single-difference rows (sorted by epoch, then satellite).

    A slip splits its arc and both parts are tested again, so one arc can hold several slips.

    Args:
        epoch, prn: (m,) rows; geometry_free_m: (m,) λ1φ1 - λ2φ2 of each single difference.
        lli: (m,) loss of lock flagged at either receiver.
        times_rel_s: (k,) epoch times; interval_s: nominal interval.
        power_failure: (k,) epochs after a receiver power failure (every satellite restarts).
        geometric: (m,) rows where the time-differenced phase test found a jump (``tdcp_slips``).
    """
    m = epoch.size
    arc = np.empty(m, int)
    slip = np.zeros(m, bool)
    restart = np.zeros(m, bool)
    cause = np.zeros(m, int)
    jump = np.full(m, np.nan)
    next_arc = 0
    for sat in np.unique(prn):
        rows = np.flatnonzero(prn == sat)
        t = times_rel_s[epoch[rows]]
        gap = np.concatenate([[True], gaps_after(t, interval_s)])  # missing for a gap: a new arc
        if power_failure is not None:
            gap |= power_failure[epoch[rows]]
        flagged = lli[rows] & ~gap
        jumped = (geometric[rows] if geometric is not None else np.zeros(rows.size, bool)) & ~gap & ~flagged
        starts = gap | flagged | jumped
        restart[rows[gap]] = True
        slip[rows[flagged | jumped]] = True
        cause[rows[flagged]] = 1
        cause[rows[jumped]] = 3
        g = geometry_free_m[rows]
        bounds = np.flatnonzero(starts).tolist() + [rows.size]
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            sigma = robust_sigma(g[lo:hi])
            found: list = []
            _find_steps(t[lo:hi], g[lo:hi], sigma, 0, hi - lo, found)
            for b, value in found:
                slip[rows[lo + b]] = True
                cause[rows[lo + b]] = 2
                jump[rows[lo + b]] = value
                starts[lo + b] = True
        ids = np.cumsum(starts) - 1 + next_arc
        arc[rows] = ids
        next_arc = int(ids[-1]) + 1
    return SlipDetection(arc, slip, restart, cause, jump)
