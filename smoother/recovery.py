"""Every output sample's smoothed mean and covariance from the solved interval graph.

The anchors' marginals and their neighbours' cross-covariances come from one backward pass over the
time-ordered Bayes net (``graph.chain_marginals``); each interval's samples then follow from the
compiled conditioned RTS step (``interval_kernels.recover_samples``), no GTSAM object per sample.
Covariances come either whole, (n, 12, 12), or as the marginal layout (n, 13) — the 12 variances
and cov(v_e, v_n) — that ``phasefusion.tables.solution_table`` takes, so 900 000 × 12 × 12 floats
are never formed.
"""

from __future__ import annotations

import gtsam
import numpy as np

from phasefusion.model import MARGINAL_PAIRS, N_STATES, marginal_layout

from .graph import chain_marginals, eliminate_in_time_order
from .interval import A, IntervalGraph
from .interval_kernels import recover_samples

FULL_PAIRS = np.array([(k, l) for k in range(N_STATES) for l in range(N_STATES)])
COVARIANCES = ("marginal", "full")


def anchor_solution(built: IntervalGraph, values: gtsam.Values, graph: gtsam.NonlinearFactorGraph | None = None):
    """(x (J, 12), P (J, 12, 12), cross (J-1, 12, 12)) of the anchors at ``values``: means, marginals
    and Cov(A(j), A(j+1)), from the graph (default: the built one) linearised there."""
    x = np.array([values.atVector(A(j)) for j in range(built.anchor_times.size)])
    graph = built.graph if graph is None else graph
    P, cross = chain_marginals(eliminate_in_time_order(graph, values), with_cross=True)
    return x, P, cross


def sample_solution(built: IntervalGraph, x_anchor: np.ndarray, P_anchor: np.ndarray, cross: np.ndarray,
                    n_samples: int, covariance: str = "marginal"):
    """Means (n, 12) and covariances ((n, 13) marginal or (n, 12, 12) full) of every accelerometer sample.

    Args:
        built: an interval graph built with the compiled elimination.
        x_anchor, P_anchor, cross: from ``anchor_solution``; n_samples: accelerometer samples in the run.
    """
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}, not {covariance!r}")
    if built.algebra is None:
        raise ValueError("sample recovery needs the compiled elimination (build_interval_graph(..., 'compiled'))")
    pairs = MARGINAL_PAIRS if covariance == "marginal" else FULL_PAIRS
    x = np.full((n_samples, N_STATES), np.nan)
    cov = np.full((n_samples, pairs.shape[0]), np.nan)
    recover_samples(*built.algebra.kernel_arguments(), np.ascontiguousarray(x_anchor),
                    np.ascontiguousarray(P_anchor), np.ascontiguousarray(cross), pairs, x, cov)
    own = built.layout.anchor_sample
    has = own >= 0
    x[own[has]] = x_anchor[has]
    if covariance == "full":
        cov = cov.reshape(n_samples, N_STATES, N_STATES)
        cov = 0.5 * (cov + cov.transpose(0, 2, 1))
        cov[own[has]] = P_anchor[has]
    else:
        cov[own[has]] = marginal_layout(P_anchor[has])
    return x, cov
