"""The compiled dense linear algebra of small matrices that every kernel shares (numba).

The 1 kHz kernels work on 12 × 12 states or smaller state groups: per call the cost of a LAPACK
dispatch exceeds the arithmetic, and the kernels must not allocate per sample. Each function works
on the leading n × n block of caller-owned arrays, in place where it says so.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def mul(A, B, out, n):
    """out = A B over the leading n × n; out must not alias A or B."""
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True)
def mul_t(A, B, out, n):
    """out = A Bᵀ over the leading n × n; out must not alias A or B."""
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += A[i, k] * B[j, k]
            out[i, j] = acc


@njit(cache=True)
def cholesky_lower(S, L, n) -> bool:
    """L ← the lower Cholesky factor of S (S = L Lᵀ, S's lower triangle read); the upper triangle of
    L is zeroed. Returns False, L partly written, where S is not positive definite."""
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            value = S[i, j]
            for k in range(j):
                value -= L[i, k] * L[j, k]
            L[i, j] = value / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def solve_lower(L, B, n, columns):
    """B ← L⁻¹ B in place over B's first ``columns`` columns (L lower triangular, n × n), row by row."""
    for i in range(n):
        for k in range(i):
            l_ik = L[i, k]
            for c in range(columns):
                B[i, c] -= l_ik * B[k, c]
        inverse = 1.0 / L[i, i]
        for c in range(columns):
            B[i, c] *= inverse


@njit(cache=True)
def solve_upper_t(L, B, n, columns):
    """B ← L⁻ᵀ B in place over B's first ``columns`` columns (L lower triangular, n × n), row by row."""
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            l_ki = L[k, i]
            for c in range(columns):
                B[i, c] -= l_ki * B[k, c]
        inverse = 1.0 / L[i, i]
        for c in range(columns):
            B[i, c] *= inverse


@njit(cache=True)
def givens_fold(R, r, w, beta, n):
    """Fold one row (w, beta) of a least-squares system into its upper triangle (R, r) by Givens
    rotations; w is consumed."""
    for k in range(n):
        if w[k] == 0.0:
            continue
        rho = np.hypot(R[k, k], w[k])
        c, s = R[k, k] / rho, w[k] / rho
        for j in range(k, n):
            R_kj = R[k, j]
            R[k, j] = c * R_kj + s * w[j]
            w[j] = -s * R_kj + c * w[j]
        r_k = r[k]
        r[k] = c * r_k + s * beta
        beta = -s * r_k + c * beta
