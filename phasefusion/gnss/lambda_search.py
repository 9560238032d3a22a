"""Integer least-squares ambiguity resolution: the LAMBDA method in its MLAMBDA form.

Given float ambiguities â (n,) in cycles with covariance Q (n, n), cycles², find the integer
vectors z with the smallest squared norms

    (L0)  ‖â − z‖²_Q = (â − z)ᵀ Q⁻¹ (â − z)                        (Teunissen 1995)

in steps (L1) Q = Lᵀ diag(d) L (``ldl_decompose``), (L2) the decorrelating reduction
(``decorrelate``), (L3) the shrinking-ellipsoid search (``search``), (L4) back to the original space
(``_to_original_space``); (L5) is the bootstrapped success rate (``bootstrap_success_rate``).
Indices are 1-based in the formulas, 0-based in the code. References: de Jonge & Tiberius (1996),
LGR Series 12, TU Delft; Chang, Yang & Zhou (2005) "MLAMBDA", J. Geodesy 79, 552-565; Teunissen
(1998) J. Geodesy 72, 606-612; Ghasemmehdi & Agrell (2011) IEEE Trans. Inf. Theory 57(6), 3530-3536.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import scipy.special

SYMMETRY_RTOL = 1e-8  # |Q − Qᵀ| beyond this, relative to max |Q|, is an error, not rounding
SWAP_RTOL = 1e-12  # swap only if d_{k+1} drops by more than this fraction: ends ties, no cycling


class IntegerLeastSquaresResult(NamedTuple):
    """The best integer candidates of (L0) and what to judge them by.

    candidates: (p, n) int64, the p best integer vectors in the original space, best first.
    squared_norms: (p,) float, (â − ǎ)ᵀ Q⁻¹ (â − ǎ) of each candidate, ascending (cycles²/cycles²).
    ratio: squared_norms[1] / squared_norms[0], the ratio-test statistic (≥ 1); inf if the first
        is 0; nan if p = 1.
    success_rate: P_B (L5) of the decorrelated problem, in [0, 1].
    Z: (n, n) int64 unimodular decorrelating transformation, ẑ = Zᵀ â.
    """

    candidates: np.ndarray
    squared_norms: np.ndarray
    ratio: float
    success_rate: float
    Z: np.ndarray


def _validated_covariance(Q) -> np.ndarray:
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[0] != Q.shape[1] or Q.shape[0] == 0:
        raise ValueError(f"Q must be a non-empty square matrix, got shape {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise ValueError("Q must be finite (no NaN or inf)")
    scale = np.abs(Q).max()
    if np.abs(Q - Q.T).max() > SYMMETRY_RTOL * scale:
        raise ValueError(
            f"Q is not symmetric: max |Q − Qᵀ| = {np.abs(Q - Q.T).max():.3g} > "
            f"{SYMMETRY_RTOL:g} · max |Q| = {SYMMETRY_RTOL * scale:.3g}"
        )
    return 0.5 * (Q + Q.T)


def ldl_decompose(Q) -> tuple[np.ndarray, np.ndarray]:
    """Q = Lᵀ diag(d) L with L unit lower triangular (L1), the LAMBDA convention.

    d_k is the variance of â_k conditioned on â_{k+1..n}; d_n = Q_nn: the search fixes the last
    ambiguity first.

    Computed as the Cholesky factor of Q with rows and columns reversed: J Q J = C Cᵀ (J the
    exchange matrix) gives Q = U Uᵀ with U = J C J upper triangular, and U = Lᵀ diag(√d).

    Args:
        Q: (n, n) symmetric positive-definite covariance (cycles²); symmetrised first.
    Returns:
        (L, d): L (n, n) unit lower triangular, d (n,) conditional variances, all > 0 (cycles²).
    Raises:
        ValueError: Q not square, not finite, not symmetric or not positive definite.
    """
    Q = _validated_covariance(Q)
    try:
        C = np.linalg.cholesky(Q[::-1, ::-1])  # J Q J = C Cᵀ
    except np.linalg.LinAlgError:
        eig_min = np.linalg.eigvalsh(Q)[0]
        raise ValueError(
            f"Q is not positive definite (smallest eigenvalue {eig_min:.3g})"
        ) from None
    U = C[::-1, ::-1]  # Q = U Uᵀ, U upper triangular
    sqrt_d = np.diag(U).copy()
    d = sqrt_d**2
    if not np.all(d > 0) or not np.all(np.isfinite(d)):
        raise ValueError(f"Q is not positive definite (conditional variances {d})")
    L = (U / sqrt_d[None, :]).T  # Lᵀ = U diag(1/√d)
    return L, d


def _size_reduce(L: np.ndarray, Z: np.ndarray, k: int) -> None:
    """Make |l_ik| ≤ 1/2 for all i > k in place, by integer Gauss transformations (L2).

    For i = k+1..n in turn: z_k ← z_k − μ z_i with μ = ⌊l_ik⌉, i.e. L ← L G, Z ← Z G with
    G = I − μ e_i e_kᵀ, which keeps L unit lower triangular. A transformation at row i changes
    only rows ≥ i of column k, so rows with μ = 0 are skipped a vector at a time.
    """
    i = k + 1
    while True:
        large = np.flatnonzero(np.abs(L[i:, k]) > 0.5)
        if large.size == 0:
            return
        i += int(large[0])
        mu = np.rint(L[i, k])
        L[i:, k] -= mu * L[i:, i]
        Z[:, k] -= int(mu) * Z[:, i]
        i += 1


def _permute(L: np.ndarray, d: np.ndarray, Z: np.ndarray, k: int, delta: float) -> None:
    """Swap ambiguities k and k+1 in place, updating the factors of (L1) (L2)."""
    ell = L[k + 1, k]  # l_{k+1,k}
    eta = d[k] / delta  # η = d_k / δ
    lam = d[k + 1] * ell / delta  # λ = d_{k+1} l_{k+1,k} / δ, the new l_{k+1,k}
    d[k], d[k + 1] = eta * d[k + 1], delta  # new conditional variances, d_k d_{k+1} unchanged
    L[k : k + 2, :k] = np.array([[-ell, 1.0], [eta, lam]]) @ L[k : k + 2, :k]
    L[k + 1, k] = lam
    L[k + 2 :, [k, k + 1]] = L[k + 2 :, [k + 1, k]]
    Z[:, [k, k + 1]] = Z[:, [k + 1, k]]


def decorrelate(Q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MLAMBDA reduction (L2): integer Gauss transformations and symmetric permutations.

    (L2): an integer unimodular Z (|det Z| = 1, so Zᵀ maps the integer lattice onto itself) such
    that Zᵀ Q Z = Lᵀ diag(d) L with every |l_ij| ≤ 1/2 (integer Gauss transformations) and no swap
    of neighbours k, k+1 that would lower d_{k+1}: d_{k+1} ≤ d_k + l²_{k+1,k} d_{k+1}
    (permutations). This orders d roughly descending, the large conditional variances first, and
    makes ẑ = Zᵀ â nearly uncorrelated.

    Column k is size-reduced only when it may have changed since last reduced (k ≤ k_last, the
    lowest column touched by a permutation); after a swap the sweep restarts at the last pair.

    Args:
        Q: (n, n) symmetric positive-definite covariance of â (cycles²).
    Returns:
        (Z, L, d): Z (n, n) int64 with |det Z| = 1; L (n, n) unit lower triangular with
        |l_ij| ≤ 1/2 below the diagonal; d (n,) conditional variances (cycles²); such that
        Zᵀ Q Z = Lᵀ diag(d) L and d_{k+1} ≤ d_k + l²_{k+1,k} d_{k+1} for every k.
    Raises:
        ValueError: as ldl_decompose.
    """
    L, d = ldl_decompose(Q)
    n = d.shape[0]
    Z = np.eye(n, dtype=np.int64)
    k = k_last = n - 2
    while k >= 0:
        if k <= k_last:
            _size_reduce(L, Z, k)
        delta = d[k] + L[k + 1, k] ** 2 * d[k + 1]  # δ = d_k + l²_{k+1,k} d_{k+1}: new d_{k+1}
        if delta < (1.0 - SWAP_RTOL) * d[k + 1]:
            _permute(L, d, Z, k, delta)
            k_last, k = k, n - 2
        else:
            k -= 1
    return Z, L, d


def _nearest_and_step(x: float) -> tuple[float, int]:
    """The integer nearest x and the direction of the next nearest (zig-zag start)."""
    z = float(round(x))
    return z, (1 if x >= z else -1)


def _keep(kept: list, dist: float, z: list, p: int) -> float:
    """Keep leaf z among the p best (replacing the worst); return χ², inf until p are kept."""
    if len(kept) < p:
        kept.append((dist, tuple(z)))
    else:
        kept[max(range(p), key=lambda i: kept[i][0])] = (dist, tuple(z))
    return max(norm for norm, _ in kept) if len(kept) == p else math.inf


def _validated_search_inputs(z_hat, L, d, n_candidates):
    z_hat, L, d = (np.asarray(v, dtype=float) for v in (z_hat, L, d))
    n = d.shape[0] if d.ndim == 1 else 0
    if n == 0 or z_hat.shape != (n,) or L.shape != (n, n):
        raise ValueError(f"shapes do not match: z_hat {z_hat.shape}, L {L.shape}, d {d.shape}")
    if not (np.all(d > 0) and np.all(np.isfinite(L)) and np.all(np.isfinite(z_hat))):
        raise ValueError("d must be positive, L and z_hat finite")
    if int(n_candidates) < 1:
        raise ValueError(f"n_candidates must be at least 1, got {n_candidates}")
    return z_hat, L, d, int(n_candidates)


def search(z_hat, L, d, n_candidates: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Shrinking-ellipsoid depth-first search (L3) for the p best integer vectors.

    (L3): ‖ẑ − z‖² = Σ_k (z̄_k − z_k)² / d_k with the conditional estimates z̄_n = ẑ_n and
    z̄_k = ẑ_k − Σ_{j>k} l_jk (z̄_j − z_j), searched depth first from k = n, the integers at each
    level enumerated around z̄_k in zig-zag order (nearest first), the ellipsoid radius χ² shrunk
    to the worst kept candidate once p are kept.

    ``acc[k][j]`` caches Σ_{i≥j} l_ik (z̄_i − z_i) for j > k and is brought up to date only from
    the highest level changed since it was last used (``stale[k]``), so a step down costs O(1)
    on average instead of O(n) (Ghasemmehdi & Agrell 2011's idea). Plain Python floats in the
    loop: numpy scalars would cost about three times as much per node.

    Cost: the nodes visited grow steeply with n when the second candidate is far from the first
    (a large ratio) and d spans a decade, as for single-epoch covariances with a code-level
    baseline: n = 40 then takes seconds; for n ≤ 20, or a better known baseline, milliseconds.

    Args:
        z_hat: (n,) float ambiguities in the space where Q_ẑ = Lᵀ diag(d) L (cycles).
        L: (n, n) unit lower triangular factor, as from decorrelate.
        d: (n,) conditional variances (cycles²), all > 0.
        n_candidates: p ≥ 1, how many integer vectors to return.
    Returns:
        (candidates, squared_norms): (p, n) int64 and (p,) float, ascending squared norm
        (ẑ − z)ᵀ Q_ẑ⁻¹ (ẑ − z).
    """
    z_hat, L, d, p = _validated_search_inputs(z_hat, L, d, n_candidates)
    n = d.shape[0]
    z_hat, d, L_col = z_hat.tolist(), d.tolist(), L.T.tolist()  # L_col[k][j] = l_jk
    acc = [[0.0] * (n + 1) for _ in range(n)]
    stale = [n - 1] * n  # stale[k]: highest level > k whose change column k has not seen
    z_bar, z, y, step = [0.0] * n, [0.0] * n, [0.0] * n, [0] * n  # y = z̄ − z
    partial = [0.0] * (n + 1)  # partial[k + 1] = Σ_{j>k} (z̄_j − z_j)² / d_j
    kept, chi2 = [], math.inf  # χ²: squared radius of the ellipsoid
    k = n - 1
    z_bar[k] = z_hat[k]  # z̄_n = ẑ_n
    z[k], step[k] = _nearest_and_step(z_bar[k])
    while True:
        y[k] = z_bar[k] - z[k]
        dist = partial[k + 1] + y[k] * y[k] / d[k]
        if dist < chi2:
            if k > 0:  # go down one level
                k -= 1
                partial[k + 1] = dist
                top, row, l_k = (stale[k] if stale[k] > k else k + 1), acc[k], L_col[k]
                for j in range(top, k, -1):
                    row[j] = row[j + 1] + l_k[j] * y[j]
                if k > 0 and stale[k - 1] < top:
                    stale[k - 1] = top
                stale[k] = k
                z_bar[k] = z_hat[k] - row[k + 1]  # z̄_k = ẑ_k − Σ_{j>k} l_jk (z̄_j − z_j), (L3)
                z[k], step[k] = _nearest_and_step(z_bar[k])
                continue
            chi2 = _keep(kept, dist, z, p)  # a leaf; the ellipsoid shrinks once p are kept
        elif k == n - 1:
            break
        else:
            k += 1  # no integer left inside at this level: go up
        z[k] += step[k]  # next integer at level k, zig-zag around z̄_k
        step[k] = -step[k] - (1 if step[k] > 0 else -1)
    kept.sort(key=lambda t: t[0])
    return np.array([zs for _, zs in kept], dtype=np.int64), np.array([norm for norm, _ in kept])


def _bootstrap_rate_of(d: np.ndarray) -> float:
    return float(np.prod(scipy.special.erf(1.0 / (2.0 * np.sqrt(2.0 * d)))))  # (L5)


def bootstrap_success_rate(Q) -> float:
    """Success rate P_B (L5) of integer bootstrapping after LAMBDA decorrelation of Q.

    (L5)  P_B = Π_k (2Φ(1/(2√d_k)) − 1) = Π_k erf(1/(2√(2 d_k)))   (Teunissen 1998),

    a lower bound of the integer least-squares success rate (Teunissen 1999).

    Args:
        Q: (n, n) symmetric positive-definite ambiguity covariance (cycles²).
    Returns:
        P_B in [0, 1]; a lower bound of the integer least-squares success rate.
    """
    _, _, d = decorrelate(Q)
    return _bootstrap_rate_of(d)


def _to_original_space(Z: np.ndarray, z: np.ndarray) -> np.ndarray:
    """ǎ = Z⁻ᵀ ž for each row of z (p, n) (L4), exact in integers and checked; the squared norms
    are unchanged (L0 is invariant)."""
    a = np.rint(np.linalg.solve(Z.T.astype(float), z.T.astype(float))).astype(np.int64)
    if not np.array_equal(Z.T @ a, z.T):
        raise ArithmeticError("Z⁻ᵀ ž is not integer to float precision: Z is too large")
    return a.T


def integer_least_squares(a, Q, n_candidates: int = 2) -> IntegerLeastSquaresResult:
    """LAMBDA (MLAMBDA) integer least-squares estimate of float ambiguities (L0)-(L5).

    Args:
        a: (n,) float ambiguities â (cycles).
        Q: (n, n) their covariance (cycles²); symmetrised first.
        n_candidates: p ≥ 1, how many best integer vectors to return (2 for the ratio test).
    Returns:
        IntegerLeastSquaresResult: candidates (p, n) int64, squared_norms (p,), ratio,
        success_rate and Z.
    Raises:
        ValueError: Q not square, symmetric, finite and positive definite; a not (n,) and finite;
            n_candidates < 1.
    """
    a = np.asarray(a, dtype=float)
    Q = _validated_covariance(Q)
    if a.shape != (Q.shape[0],):
        raise ValueError(f"a must have shape ({Q.shape[0]},) to match Q {Q.shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("a must be finite (no NaN or inf)")
    Z, L, d = decorrelate(Q)
    a_int = np.rint(a)  # search on the fractional part: ẑ stays small, no cancellation
    z_hat = Z.T @ (a - a_int)  # ẑ = Zᵀ (â − ⌊â⌉)
    z, squared_norms = search(z_hat, L, d, n_candidates)
    candidates = _to_original_space(Z, z) + a_int.astype(np.int64)
    if squared_norms.shape[0] < 2:
        ratio = np.nan
    elif squared_norms[0] == 0.0:
        ratio = np.inf
    else:
        ratio = squared_norms[1] / squared_norms[0]
    success_rate = _bootstrap_rate_of(d)
    return IntegerLeastSquaresResult(candidates, squared_norms, float(ratio), success_rate, Z)
