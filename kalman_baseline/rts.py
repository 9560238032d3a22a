"""Rauch-Tung-Striebel pass over a stored forward run: the exact linear-Gaussian smoother.

On the forward filter's own linearisation (its steps' Φ, Q, H), backwards from the last step:

    C_k = P_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹
    x^s_k = x_k + C_k (x^s_{k+1} - x⁻_{k+1})
    P^s_k = P_k + C_k (P^s_{k+1} - P⁻_{k+1}) C_kᵀ

(Rauch, Tung & Striebel 1965). It is the reference the GTSAM smoother and the compiled pass
(``fast_rts``, which keeps checkpoints instead of every step: full-length runs) are checked against.
"""

from __future__ import annotations

import numpy as np

from .filter import FilterResult


def rts_smooth(result: FilterResult, every_step: bool = False):
    """Smoothed states (n, 12) and covariances (n, 12, 12) at the filter's output times.

    Args:
        result: a forward run with ``keep_steps=True``.
        every_step: return them at every step (GNSS epochs included) instead.
    """
    steps = result.steps
    if not steps:
        raise ValueError("the forward run kept no steps: run forward_filter(..., keep_steps=True)")
    xs, Ps = steps[-1].x, steps[-1].P
    n_out = len(steps) if every_step else result.x.shape[0]
    x_out = np.empty((n_out, xs.size))
    P_out = np.empty((n_out, xs.size, xs.size))
    row = (lambda k: k) if every_step else (lambda k: steps[k].output)
    if row(len(steps) - 1) >= 0:
        x_out[row(len(steps) - 1)], P_out[row(len(steps) - 1)] = xs, Ps
    for k in range(len(steps) - 2, -1, -1):
        step, nxt = steps[k], steps[k + 1]
        C = np.linalg.solve(nxt.P_pred, nxt.Phi @ step.P).T  # C = P Φᵀ (P⁻)⁻¹
        xs = step.x + C @ (xs - nxt.x_pred)
        Ps = step.P + C @ (Ps - nxt.P_pred) @ C.T
        Ps = 0.5 * (Ps + Ps.T)
        if row(k) >= 0:
            x_out[row(k)], P_out[row(k)] = xs, Ps
    return x_out, P_out
