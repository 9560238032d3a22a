"""iSAM2 in time order, as a filter would see the run: over the plain event graph (one update per
event) or over the interval graph (one update per anchor, i.e. per GNSS epoch).

After every update the newest state's estimate and marginal covariance are recorded (the filter's
view: on the forward filter's own linearisation they are its filtered state and covariance,
DESIGN.md invariant 2); after the last, the whole smoothed run. QR factorisation, for the same
conditioning reason as the batch solve (``graph.gauss_newton``).

Relinearisation on the interval graph watches the baseline only: every other state enters every
factor linearly, and the range model's curvature is 1/ρ ≥ 1/(2·10⁷ m), so a linearisation point
``RELINEARIZE_POS_M`` = 1 cm off moves the solution by (1 cm)²/ρ ≈ 5e-12 m. Watching all twelve
states at 1e-3 (their units differ: τ in metres, a in m/s²) relinearised ~27 old GNSS factors
per update, each a Python call, and re-eliminated the chain back to them.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from tqdm.auto import tqdm

from kalman_baseline.inputs import FilterInputs
from phasefusion.model import N_STATES, POS, StateModel

from .graph import X, build_event_graph, states
from .interval import A, IntervalGraph

RELINEARIZE_POS_M = 1e-2
RELINEARIZE_SKIP = 10  # check for relinearisation every so many updates (GTSAM's default)


@dataclass
class IncrementalResult:
    """newest_x (K, 12), newest_P (K, 12, 12) after each update; smoothed (K, 12) at the end, and
    (interval graph) the same as ``values``."""

    newest_x: np.ndarray
    newest_P: np.ndarray
    smoothed: np.ndarray
    times: np.ndarray
    values: gtsam.Values | None = None


def isam2_run(model: StateModel, inputs: FilterInputs, initial_states: np.ndarray, relinearize: bool = True,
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


def _interval_params(relinearize: bool) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    if not relinearize:
        params.enableRelinearization = False
        return params
    threshold = np.full(N_STATES, np.inf)
    threshold[POS] = RELINEARIZE_POS_M
    thresholds = gtsam.ISAM2ThresholdMap()
    thresholds.insert((chr(gtsam.Symbol(A(0)).chr()), threshold))  # keyed by the symbol character of A(j)
    params.setRelinearizeThreshold(thresholds)
    params.relinearizeSkip = RELINEARIZE_SKIP
    return params


def isam2_interval(built: IntervalGraph, relinearize: bool = True, progress: bool = False) -> IncrementalResult:
    """Feed the interval graph to iSAM2 anchor by anchor (each GNSS epoch with the interval before it).

    Args:
        built: the interval graph; its initial values are where each anchor enters (and, without
            relinearisation, where its GNSS factor stays linearised).
        relinearize: relinearise when an anchor's baseline moves by RELINEARIZE_POS_M.
    Returns:
        newest_x, newest_P: (J, 12), (J, 12, 12) of A(j) right after update j; smoothed: (J, 12)
        the best estimate at the end; times: (J,) the anchor times.
    """
    isam = gtsam.ISAM2(_interval_params(relinearize))
    factors_of = factors_by_newest_key(built.graph)
    J = built.anchor_times.size
    newest_x = np.empty((J, N_STATES))
    newest_P = np.empty((J, N_STATES, N_STATES))
    for j in tqdm(range(J), desc="iSAM2", unit="epoch", disable=not progress):
        new_factors = gtsam.NonlinearFactorGraph()
        for factor in factors_of.get(j, []):
            new_factors.add(factor)
        new_values = gtsam.Values()
        new_values.insert(A(j), built.initial.atVector(A(j)))
        isam.update(new_factors, new_values)
        newest_x[j] = isam.calculateEstimateVector(A(j))
        newest_P[j] = isam.marginalCovariance(A(j))
    best = isam.calculateBestEstimate()
    smoothed = np.array([best.atVector(A(j)) for j in range(J)])
    return IncrementalResult(newest_x, newest_P, smoothed, built.anchor_times, best)
