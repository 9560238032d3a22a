"""iSAM2 in time order, as a filter would see the run: over the plain event graph (one update per
event) or over the interval graph (one update per anchor, i.e. per GNSS epoch).

After every update the newest state's estimate and marginal covariance are recorded (the filter's
view: on the forward filter's own linearisation they are its filtered state and covariance,
invariant 2 of docs/design.md#invariants-the-tests-hold); after the last, the whole smoothed run.
QR factorisation, for the same conditioning reason as the batch solve (``graph.gauss_newton``).

On the interval graph every factor but the epochs' GNSS factors is linear, and those enter iSAM2
linearised at their anchor's entry value (``LinearContainerFactor``), so iSAM2 never calls Python
and holds only the last ``LAG_EPOCHS`` anchors, older ones marginalised out (exact: no factor
reaches them any more): a Python factor inside iSAM2 costs in proportion to the values it holds,
and every update walks the whole Bayes tree. Relinearisation is then ours (``isam2_interval``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from tqdm.auto import tqdm

from phasefusion.problem import EstimationProblem
from phasefusion.model import N_STATES, POS, StateModel

from .graph import X, build_event_graph, gauss_newton, states
from .interval import A, IntervalGraph

RELINEARIZE_POS_M = 1e-2
RELINEARIZE_SKIP = 10  # look for moved anchors every so many updates (GTSAM's default interval)
LAG_EPOCHS = 200  # anchors iSAM2 holds (10 s at 20 Hz): corrections further back stay sub-millimetre


@dataclass
class IncrementalResult:
    """newest_x (K, 12), newest_P (K, 12, 12) after each update; smoothed (K, 12) at the end.

    On the interval graph also ``values`` (the smoothed anchors) and ``graph``: every factor at
    the linearisation point it ended with (all linear), whose solution ``values`` is."""

    newest_x: np.ndarray
    newest_P: np.ndarray
    smoothed: np.ndarray
    times: np.ndarray
    values: gtsam.Values | None = None
    graph: gtsam.NonlinearFactorGraph | None = None


def isam2_run(model: StateModel, inputs: EstimationProblem, initial_states: np.ndarray, relinearize: bool = True,
              differences: str = "single") -> IncrementalResult:
    """Feed the run's factors to iSAM2 event by event.

    Args:
        initial_states: (K, 12) the value each new state enters with (e.g. the forward filter's
            prediction), also where its GNSS factor's noise is set.
        relinearize: let iSAM2 relinearise (threshold 1e-3 in every state); off keeps every factor
            at its entry linearisation, where the newest estimate is exactly the EKF's.
    """
    built = build_event_graph(model, inputs, initial_states=initial_states, differences=differences)
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    if relinearize:
        params.setRelinearizeThreshold(1e-3)
        params.relinearizeSkip = 1
    else:
        params.enableRelinearization = False
    isam = gtsam.ISAM2(params)
    factors_of = factors_by_newest_key(built.graph)
    K = built.times.size
    newest_x = np.empty((K, 12))
    newest_P = np.empty((K, 12, 12))
    for k in range(K):
        new_factors = gtsam.NonlinearFactorGraph()
        for factor in factors_of.get(k, []):
            new_factors.add(factor)
        new_values = gtsam.Values()
        new_values.insert(X(k), built.initial.atVector(X(k)))
        isam.update(new_factors, new_values)
        newest_x[k] = isam.calculateEstimateVector(X(k))
        newest_P[k] = isam.marginalCovariance(X(k))
    # the best estimate back-substitutes fully (calculateEstimate stops where changes fall below the
    # wildfire threshold, 1e-3 by default, and would leave the oldest states up to that far behind)
    return IncrementalResult(newest_x, newest_P, states(isam.calculateBestEstimate(), K), built.times)


def factors_by_newest_key(graph: gtsam.NonlinearFactorGraph) -> dict:
    """Each factor under the index of the latest state it touches (when iSAM2 can take it)."""
    by = {}
    for i in range(graph.size()):
        factor = graph.at(i)
        newest = max(gtsam.Symbol(key).index() for key in factor.keys())
        by.setdefault(newest, []).append(factor)
    return by


def _as_linear(factor, key, x: np.ndarray) -> gtsam.LinearContainerFactor:
    """A one-key nonlinear factor as the linear factor it is at x."""
    point = gtsam.Values()
    point.insert(key, x)
    return gtsam.LinearContainerFactor(factor.linearize(point), point)


def _moved_factors(isam: gtsam.ISAM2, gnss: dict, anchors) -> tuple[list, list]:
    """GNSS factors of ``anchors`` whose baseline moved beyond RELINEARIZE_POS_M, relinearised at the
    estimate: (replacements [(anchor, factor)], iSAM2 slots to remove). Updates ``gnss`` in place."""
    replacements, remove = [], []
    for k in anchors:
        if k in gnss:
            x_k = isam.calculateEstimateVector(A(k))
            if np.abs(x_k[POS] - gnss[k][1][POS]).max() > RELINEARIZE_POS_M:
                remove.append(gnss[k][2])
                gnss[k][1] = x_k
                replacements.append((k, _as_linear(gnss[k][0], A(k), x_k)))
    return replacements, remove


def _update(isam: gtsam.ISAM2, additions: list, new_values: gtsam.Values, remove: list, newest: int, gnss: dict):
    """One iSAM2 update with [(owning anchor or None, factor)]; records the GNSS factors' slots.

    Replacing factors re-eliminates the chain back to the oldest moved anchor: its order is then
    pinned to time order, which keeps the oldest anchor a leaf for ``marginalizeLeaves`` (left to
    itself the reordering broke that, and GTSAM 4.3.0 then crashes instead of raising).
    """
    new_factors = gtsam.NonlinearFactorGraph()
    for _, factor in additions:
        new_factors.add(factor)
    if remove:
        order = gtsam.KeyGroupMap()
        oldest = min(k for k, _ in additions if k is not None)  # the oldest moved anchor
        for k in range(oldest, newest + 1):  # exactly the part re-eliminated: moved anchors to the newest
            order.insert2(A(k), k - oldest)
        result = isam.update(new_factors, new_values, remove, order)
    else:
        result = isam.update(new_factors, new_values)
    for (k, _), slot in zip(additions, result.getNewFactorsIndices()):
        if k is not None:
            gnss[k][2] = slot


def isam2_interval(built: IntervalGraph, relinearize: bool = True, lag_epochs: int = LAG_EPOCHS,
                   progress: bool = False) -> IncrementalResult:
    """Feed the interval graph to iSAM2 anchor by anchor (each GNSS epoch with the interval before it).

    Args:
        built: the interval graph; its initial values are where each anchor enters and where its
            GNSS factor is first linearised.
        relinearize: every RELINEARIZE_SKIP updates and once after the last, each anchor in the
            lag whose baseline has moved more than RELINEARIZE_POS_M from its GNSS factor's
            linearisation point gets that factor replaced by one linearised at its estimate. Only
            the baseline is watched: every other state enters linearly, and the range model's
            curvature is 1/ρ ≤ 1/(2·10⁷ m), so a point 1 cm off moves the solution by
            (1 cm)²/ρ ≈ 5e-12 m. Without, every factor stays at its entry linearisation, where the
            newest estimate is exactly the EKF's (given its prediction as entry value).
        lag_epochs: anchors iSAM2 holds; older ones are marginalised and no longer relinearised.
    Returns:
        newest_x, newest_P: (J, 12), (J, 12, 12) of A(j) right after update j; smoothed (J, 12)
        (the whole graph with every factor at iSAM2's final linearisation point, solved once: the
        system iSAM2's full tree would back-substitute, whose Bayes net gives every marginal),
        values and graph: the smoothed run and the linear graph it solves; times: (J,) anchor times.
    """
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    params.enableRelinearization = False  # every factor iSAM2 sees is linear
    isam = gtsam.ISAM2(params)
    factors_of = factors_by_newest_key(built.graph)
    J = built.anchor_times.size
    newest_x = np.empty((J, N_STATES))
    newest_P = np.empty((J, N_STATES, N_STATES))
    gnss = {}  # anchor → [its GNSS factor, linearisation point, slot in iSAM2]
    for j in tqdm(range(J), desc="iSAM2", unit="epoch", disable=not progress):
        additions, remove = [], []
        if relinearize and j % RELINEARIZE_SKIP == 0:
            additions, remove = _moved_factors(isam, gnss, range(max(j - lag_epochs, 0), j))
        for factor in factors_of.get(j, []):
            if isinstance(factor, gtsam.CustomFactor):
                gnss[j] = [factor, built.initial.atVector(A(j)), None]
                additions.append((j, _as_linear(factor, A(j), gnss[j][1])))
            else:
                additions.append((None, factor))
        new_values = gtsam.Values()
        new_values.insert(A(j), built.initial.atVector(A(j)))
        _update(isam, additions, new_values, remove, j, gnss)
        newest_x[j] = isam.calculateEstimateVector(A(j))
        newest_P[j] = isam.marginalCovariance(A(j))
        if j >= lag_epochs:  # the oldest anchor held is a leaf of the chain's tree
            leaf = gtsam.KeyList()
            leaf.push_back(A(j - lag_epochs))
            isam.marginalizeLeaves(leaf)
    if relinearize:  # the anchors since the last look
        additions, remove = _moved_factors(isam, gnss, range(max(J - lag_epochs, 0), J))
        if remove:
            _update(isam, additions, gtsam.Values(), remove, J - 1, gnss)
    graph = gtsam.NonlinearFactorGraph()
    for j in range(J):
        for factor in factors_of.get(j, []):
            graph.add(_as_linear(factor, A(j), gnss[j][1]) if isinstance(factor, gtsam.CustomFactor) else factor)
    values, _ = gauss_newton(graph, built.initial)  # linear: the second step only confirms the first
    smoothed = np.array([values.atVector(A(j)) for j in range(J)])
    return IncrementalResult(newest_x, newest_P, smoothed, built.anchor_times, values, graph)
