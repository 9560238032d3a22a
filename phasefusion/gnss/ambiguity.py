"""Integer ambiguities of the single differences: a float filter, LAMBDA, fix-and-hold, partial fixing.

State: the baseline r (ENU, m), re-initialised every epoch from the code solution with a 30 m σ
(kinematic: nothing is assumed of the motion), and one single-difference ambiguity per arc and
frequency (cycles). Each epoch updates it with the double differences against the highest satellite,

    λ_f(φ_i - φ_k) = (ρ_i - ρ_k)(r) + λ_f (N_i,f - N_k,f) + ε,   P_i - P_k = (ρ_i - ρ_k)(r) + ε,

with covariance D R Dᵀ (τ cancels; single-difference states let the reference satellite change).
The unfixed double differences then go to LAMBDA: a fix needs the ratio test (≥ 3) and a
bootstrapped success rate ≥ 0.999, else the worst-determined ambiguity is dropped and the rest
tried (partial fixing). Accepted integers are held as constraints (fix-and-hold); fixed arcs share
a datum (their values differ by integers) until none is left. A held satellite whose residual is
too large has slipped (``_slipped``): its arc is split and the epoch processed again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..measurements import shared_phase_variance_scale, undifferenced_variance_m2
from ..model import StateModel
from .differences import WAVELENGTHS_M
from .lambda_search import integer_least_squares

KINEMATIC_SIGMA_M = 30.0
HOLD_SIGMA_CYCLES = 1e-3
RATIO_THRESHOLD = 3.0
MIN_SUCCESS_RATE = 0.999
MIN_FIRST_FIX_SATS = 5  # the first fix of a datum needs five satellites on both frequencies
RESIDUAL_Z = 5.0
RESIDUAL_FLOOR_M = 0.05
AMBIGUITY_PRIOR_CYCLES = 10.0


@dataclass(frozen=True)
class AmbiguityResult:
    """What the filter found.

    Attributes:
        arc: (m,) arc of each row, after the geometry check's splits.
        split: (m,) rows where the geometry check started a new arc.
        arc_fixed: (a, 2) each arc's ambiguity was fixed (L1, L2); arc_value: (a, 2) its value
            (cycles; fixed arcs of one datum differ by integers); arc_datum: (a,) datum (-1: none).
        baseline_enu_m: (k, 3) epoch-wise baseline; baseline_sigma_m: (k, 3).
        fixed_epoch: (k,) the epoch's baseline came from fixed phase; ratio: (k,) last ratio test.
        n_used: (k,) satellites used.
    """

    arc: np.ndarray
    split: np.ndarray
    arc_fixed: np.ndarray
    arc_value: np.ndarray
    arc_datum: np.ndarray
    baseline_enu_m: np.ndarray
    baseline_sigma_m: np.ndarray
    fixed_epoch: np.ndarray
    ratio: np.ndarray
    n_used: np.ndarray


class _Filter:
    """Float state (baseline + single-difference ambiguities) and the bookkeeping of fixes."""

    def __init__(self):
        self.x = np.zeros(3)
        self.P = np.eye(3)
        self.slot: dict = {}  # (arc, f) → state index
        self.held: set = set()  # (arc, f) held at integers
        self.datum = -1
        self.n_datums = 0

    def add(self, key, value, sigma):
        self.slot[key] = self.x.size
        self.x = np.append(self.x, value)
        n = self.x.size
        P = np.zeros((n, n))
        P[:-1, :-1] = self.P
        P[-1, -1] = sigma**2
        self.P = P

    def drop(self, keys):
        keep = np.ones(self.x.size, bool)
        for key in keys:
            keep[self.slot.pop(key)] = False
            self.held.discard(key)
        if not keep.all():
            remap = np.cumsum(keep) - 1
            self.slot = {k: int(remap[i]) for k, i in self.slot.items()}
            self.x, self.P = self.x[keep], self.P[np.ix_(keep, keep)]
        if not self.held:
            self.datum = -1

    def update(self, H, y, R):
        """Kalman update with innovation y (Joseph form)."""
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S, H @ self.P).T  # K = P Hᵀ S⁻¹
        self.x = self.x + K @ y
        A = np.eye(self.x.size) - K @ H
        self.P = A @ self.P @ A.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)


def _variance(model, el_rov, el_ref, kind):
    """A single difference's variance; a phase's shared by L1 and L2 (``shared_phase_variance_scale``)."""
    scale = shared_phase_variance_scale(model) if kind == "phase" else 1.0
    return (undifferenced_variance_m2(model, el_rov, kind) + undifferenced_variance_m2(model, el_ref, kind)) * scale


def _observation(filt, rows, ref, phase_m, code_m, sat_ref, sat_rov, var_phase, var_code, arc):
    """Double-difference H, y (innovation) and R of one epoch's rows against row ``ref``."""
    r = filt.x[:3]
    los = sat_rov[rows] - r
    rng = np.linalg.norm(los, axis=1)
    h = rng - np.linalg.norm(sat_ref[rows], axis=1)
    u = los / rng[:, None]
    others = [i for i in range(rows.size) if i != ref]
    n = len(others)
    blocks_H, blocks_y, blocks_R = [], [], []
    for f in range(2):
        for kind in ("phase", "code"):
            H = np.zeros((n, filt.x.size))
            H[:, :3] = -(u[others] - u[ref])  # ∂(ρ_i - ρ_k)/∂r
            obs = phase_m if kind == "phase" else code_m
            y = (obs[rows[others], f] - obs[rows[ref], f]) - (h[others] - h[ref])
            if kind == "phase":
                lam = WAVELENGTHS_M[f]
                for j, i in enumerate(others):
                    H[j, filt.slot[(arc[rows[i]], f)]] = lam
                    H[j, filt.slot[(arc[rows[ref]], f)]] = -lam
                y -= H[:, 3:] @ filt.x[3:]
                var = var_phase
            else:
                var = var_code
            blocks_H.append(H)
            blocks_y.append(y)
            blocks_R.append(np.diag(var[rows[others]]) + var[rows[ref]])  # D R Dᵀ
    R = np.zeros((4 * n, 4 * n))
    for b, block in enumerate(blocks_R):
        R[b * n:(b + 1) * n, b * n:(b + 1) * n] = block
    return np.vstack(blocks_H), np.concatenate(blocks_y), R, others


class _Bookkeeping:
    """Arc values, fix flags and datums as the filter retires arcs."""

    def __init__(self, n_arcs):
        self.value = np.full((n_arcs, 2), np.nan)
        self.fixed = np.zeros((n_arcs, 2), bool)
        self.datum = np.full(n_arcs, -1)

    def grow(self, n_arcs):
        extra = n_arcs - self.value.shape[0]
        if extra > 0:
            self.value = np.vstack([self.value, np.full((extra, 2), np.nan)])
            self.fixed = np.vstack([self.fixed, np.zeros((extra, 2), bool)])
            self.datum = np.concatenate([self.datum, np.full(extra, -1)])

    def record(self, filt: _Filter, keys):
        for key in keys:
            arc, f = key
            self.value[arc, f] = filt.x[filt.slot[key]]
            if key in filt.held:
                self.fixed[arc, f] = True
                self.datum[arc] = filt.datum


def _try_fix(filt: _Filter, rows, elevation, arc):
    """LAMBDA on the unfixed double differences of this epoch, with partial fixing; returns the ratio."""
    keys = [(arc[i], f) for i in rows for f in range(2)]
    unfixed = [key for key in keys if key not in filt.held]
    if not unfixed:
        return np.nan
    held_rows = [i for i in rows if (arc[i], 0) in filt.held and (arc[i], 1) in filt.held]
    pool = held_rows if held_rows else list(rows)
    ref = pool[int(np.argmax(elevation[pool]))]
    targets = [(arc[i], f) for i in rows if i != ref for f in range(2) if (arc[i], f) not in filt.held]
    if not held_rows and len(rows) < MIN_FIRST_FIX_SATS:
        return np.nan
    min_count = 2 * (MIN_FIRST_FIX_SATS - 1) if not held_rows else 1
    D = np.zeros((len(targets), filt.x.size))
    for j, (a, f) in enumerate(targets):
        D[j, filt.slot[(a, f)]] = 1.0
        D[j, filt.slot[(arc[ref], f)]] = -1.0
    active = list(range(len(targets)))
    ratio = np.nan
    while len(active) >= min_count:
        Dn = D[active]
        a_hat = Dn @ filt.x
        Q = Dn @ filt.P @ Dn.T
        result = integer_least_squares(a_hat, Q)
        ratio = result.ratio
        if result.ratio >= RATIO_THRESHOLD and result.success_rate >= MIN_SUCCESS_RATE:
            if (arc[ref], 0) not in filt.held:
                # a new datum: pin the reference arc's single-difference values where they are, so
                # that later fixes cannot drag the (unobservable) common part of all arcs around
                pin = np.zeros((2, filt.x.size))
                pin[0, filt.slot[(arc[ref], 0)]] = pin[1, filt.slot[(arc[ref], 1)]] = 1.0
                filt.update(pin, np.zeros(2), HOLD_SIGMA_CYCLES**2 * np.eye(2))
                a_hat = Dn @ filt.x
            filt.update(Dn, result.candidates[0] - a_hat, HOLD_SIGMA_CYCLES**2 * np.eye(len(active)))
            if filt.datum < 0:
                filt.datum = filt.n_datums
                filt.n_datums += 1
            filt.held.update(targets[j] for j in active)
            filt.held.update({(arc[ref], 0), (arc[ref], 1)})
            return ratio
        active.pop(int(np.argmax(np.diag(Q))))  # partial fixing: without the worst determined
    return ratio


def resolve_ambiguities(model: StateModel, epoch, arc, phase_m, code_m, sat_ref_enu_m, sat_rov_enu_m,
                        elevation_rad, elevation_ref_rad, prior_enu_m) -> AmbiguityResult:
    """Run the float filter, fixing and holding, over all epochs.

    Args:
        model: noise parameters and elevation mask.
        epoch, arc: (m,) rows (sorted by epoch) and their slip-free arcs.
        phase_m, code_m: (m, 2) corrected single differences (phase: λφ, ambiguity included).
        sat_ref_enu_m, sat_rov_enu_m: (m, 3) satellite positions for each receiver.
        elevation_rad, elevation_ref_rad: (m,) seen from the rover and from the reference.
        prior_enu_m: (k, 3) the code solution's baseline per epoch (the kinematic prior).
    """
    n_epochs = prior_enu_m.shape[0]
    arc = arc.copy()
    split = np.zeros(arc.size, bool)
    var_phase = _variance(model, elevation_rad, elevation_ref_rad, "phase")
    var_code = _variance(model, elevation_rad, elevation_ref_rad, "code")
    use = elevation_rad >= np.radians(model.elevation_mask_deg)
    starts = np.searchsorted(epoch, np.arange(n_epochs))
    stops = np.searchsorted(epoch, np.arange(n_epochs), side="right")
    last_epoch = {}
    for i in range(arc.size):
        last_epoch[arc[i]] = epoch[i]
    book = _Bookkeeping(int(arc.max()) + 1 if arc.size else 0)
    filt = _Filter()
    baseline = np.full((n_epochs, 3), np.nan)
    sigma = np.full((n_epochs, 3), np.nan)
    fixed_epoch = np.zeros(n_epochs, bool)
    ratios = np.full(n_epochs, np.nan)
    n_used = np.zeros(n_epochs, int)
    for k in range(n_epochs):
        ended = [key for key in filt.slot if last_epoch[key[0]] < k]
        book.record(filt, ended)
        filt.drop(ended)
        rows = np.arange(starts[k], stops[k])[use[starts[k]:stops[k]]]
        rows = rows[np.all(np.isfinite(phase_m[rows]), axis=1) & np.all(np.isfinite(code_m[rows]), axis=1)]
        if rows.size < 2 or not np.all(np.isfinite(prior_enu_m[k])):
            continue
        for _ in range(4):  # an epoch is redone at most three times for slips the geometry shows
            for i in rows:
                for f in range(2):
                    if (arc[i], f) not in filt.slot:
                        first = (phase_m[i, f] - code_m[i, f]) / WAVELENGTHS_M[f]
                        filt.add((arc[i], f), first, AMBIGUITY_PRIOR_CYCLES)
            filt.x[:3] = prior_enu_m[k]
            filt.P[:3, :] = 0.0
            filt.P[:, :3] = 0.0
            filt.P[:3, :3] = KINEMATIC_SIGMA_M**2 * np.eye(3)
            saved = (filt.x.copy(), filt.P.copy())
            held_rows = [j for j, i in enumerate(rows) if (arc[i], 0) in filt.held]
            pool = held_rows if held_rows else list(range(rows.size))
            ref = pool[int(np.argmax(elevation_rad[rows[pool]]))]
            H, y, R, others = _observation(filt, rows, ref, phase_m, code_m, sat_ref_enu_m, sat_rov_enu_m,
                                           var_phase, var_code, arc)
            filt.update(H, y, R)
            bad = _slipped(filt, rows, ref, others, phase_m, code_m, sat_ref_enu_m, sat_rov_enu_m,
                           var_phase, var_code, arc)
            if bad is None:
                break
            filt.x, filt.P = saved
            old = arc[bad]
            new = int(arc.max()) + 1
            same = (arc == old) & (epoch >= k)
            arc[same] = new
            split[bad] = True
            last_epoch[new] = last_epoch[old]
            last_epoch[old] = k - 1
            book.grow(new + 1)
            book.record(filt, [(old, 0), (old, 1)])
            filt.drop([(old, 0), (old, 1)])
        ratios[k] = _try_fix(filt, rows, elevation_rad, arc)
        n_used[k] = rows.size
        baseline[k] = filt.x[:3]
        sigma[k] = np.sqrt(np.diag(filt.P)[:3])
        fixed_epoch[k] = sum((arc[i], 0) in filt.held and (arc[i], 1) in filt.held for i in rows) >= 4
    book.record(filt, list(filt.slot))
    return AmbiguityResult(arc, split, book.fixed, book.value, book.datum, baseline, sigma, fixed_epoch,
                           ratios, n_used)


def _slipped(filt, rows, ref, others, phase_m, code_m, sat_ref, sat_rov, var_phase, var_code, arc):
    """The row of a held satellite whose post-fit phase residual is too large, or None.

    The geometry check that guards the held integers: a fixed satellite whose phase residual
    exceeds max(RESIDUAL_Z σ, RESIDUAL_FLOOR_M) has slipped (or was wrongly fixed); the caller splits
    its arc there and processes the epoch again without its old ambiguity (the paper: set the
    satellite aside, solve from the rest, find its new N from that solution). Where most held
    satellites disagree, the reference satellite itself moved: its row is returned.
    """
    H, y, R, _ = _observation(filt, rows, ref, phase_m, code_m, sat_ref, sat_rov, var_phase, var_code, arc)
    n = len(others)
    worst, worst_score, n_bad, n_held = None, 1.0, 0, 0
    for f in range(2):
        residual = y[2 * f * n: (2 * f + 1) * n]
        sd_sigma = np.sqrt(np.diag(R)[2 * f * n: (2 * f + 1) * n])
        for j, i in enumerate(others):
            if (arc[rows[i]], f) not in filt.held:
                continue
            n_held += 1
            score = abs(residual[j]) / max(RESIDUAL_Z * sd_sigma[j], RESIDUAL_FLOOR_M)
            n_bad += score > 1.0
            if score > worst_score:
                worst, worst_score = rows[i], score
    if worst is not None and n_bad > max(n_held // 2, 1):
        return rows[ref]  # most held satellites disagree: the reference itself moved
    return worst
