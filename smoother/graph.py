"""The plain factor graph: one 12-state variable per event (accelerometer sample or GNSS epoch).

Factors, all on the shared model:
- prior on the first state: ``EstimationProblem.initial_state()`` (both estimators start alike);
- process model between consecutive states, x_{k+1} - Φ(Δt) x_k ~ N(0, Q(Δt)) (eq. 9-16), linear,
  so held as a ``JacobianFactor`` inside a ``LinearContainerFactor`` (no Python in the solver);
- accelerometer (eq. 1, 15), linear, likewise;
- carrier phase per GNSS epoch, the custom single- or double-difference factor (``factors``).

This shape has a state at every 1 kHz sample: right for short runs and for checking the interval
graph against, too large for whole drives. The batch solution iterates Gauss-Newton by hand
(linearise, eliminate in time order with QR, retract): far faster than ``GaussNewtonOptimizer``
with Python factors (docs/design.md#why-the-high-rate-factors-stay-out-of-python).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from phasefusion.model import N_STATES, POS, StateModel
from phasefusion.problem import ACCEL, EstimationProblem
from phasefusion.schedule import process_schedule

from .factors import PhaseMeasurement, double_difference_factor, single_difference_factor

X = gtsam.symbol_shorthand.X
STEP_TOL_M = 1e-7  # a baseline step that small: the linearisation moves the range by ~(1e-7 m)²/ρ


@dataclass
class EventGraph:
    """A built graph and what its variables are.

    Attributes:
        graph: the nonlinear factor graph; initial: initial values (every key).
        times: (K,) event times; kinds: (K,) ``problem.ACCEL`` or ``problem.GNSS``; output: (K,) output row or -1.
    """

    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    times: np.ndarray
    kinds: np.ndarray
    output: np.ndarray


def _linear(keys_blocks, b, cov):
    """A linear Gaussian factor Σ A_i x_i = b + v, v ~ N(0, cov), held for the nonlinear graph.

    Whitened here (W = L⁻¹ with cov = L Lᵀ): the Python JacobianFactor takes diagonal noise only.
    """
    W = np.linalg.inv(np.linalg.cholesky(cov))
    noise = gtsam.noiseModel.Unit.Create(cov.shape[0])
    if len(keys_blocks) == 1:
        (k1, A1), = keys_blocks
        factor = gtsam.JacobianFactor(k1, W @ A1, W @ b, noise)
    else:
        (k1, A1), (k2, A2) = keys_blocks
        factor = gtsam.JacobianFactor(k1, W @ A1, k2, W @ A2, W @ b, noise)
    zero = gtsam.Values()
    for key, _ in keys_blocks:
        zero.insert(key, np.zeros(N_STATES))  # linear in x itself: linearised about zero, exactly
    return gtsam.LinearContainerFactor(factor, zero)


def build_event_graph(model: StateModel, inputs: EstimationProblem, initial_states: np.ndarray | None = None,
                      differences: str = "single", robust_k: float | None = None) -> EventGraph:
    """The plain graph of a (short) run.

    Args:
        initial_states: (K, 12) initial values per event (e.g. the forward filter's); None: the
            prior mean everywhere (GNSS factors are then set at it).
    """
    events = inputs.events()
    times = np.array([e[0] for e in events])
    kinds = np.array([e[1] for e in events])
    schedule = process_schedule(model, inputs)
    interval = inputs.interval_of(times)
    x0, P0 = inputs.initial_state(model, times[0])
    graph = gtsam.NonlinearFactorGraph()
    initial = gtsam.Values()
    graph.add(gtsam.PriorFactorVector(X(0), x0, gtsam.noiseModel.Gaussian.Covariance(P0)))
    output = np.full(times.size, -1)
    gnss_only = inputs.accel_t_rel_s is None
    n_out = 0
    for k, (t, kind, index) in enumerate(events):
        x_init = x0 if initial_states is None else initial_states[k]
        initial.insert(X(k), np.asarray(x_init, float))
        if k > 0:
            Phi, Q = schedule.model_of(interval[k]).discretize(max(t - times[k - 1], 0.0))
            if np.any(np.diag(Q) > 0):
                graph.add(_linear([(X(k - 1), -Phi), (X(k), np.eye(N_STATES))], np.zeros(N_STATES), Q))
            else:  # the same instant: the states are equal (a very stiff constraint)
                graph.add(_linear([(X(k - 1), -np.eye(N_STATES)), (X(k), np.eye(N_STATES))], np.zeros(N_STATES),
                                  1e-18 * np.eye(N_STATES)))
        if kind == ACCEL:
            lin = inputs.accelerometer(model, np.zeros(N_STATES), index)  # linear: H and R at any x
            graph.add(_linear([(X(k), lin.H)], inputs.accel_enu_mps2[index], lin.R))
            output[k] = n_out
            n_out += 1
        else:
            epoch = inputs.gnss[index]
            measurement = PhaseMeasurement(epoch.sat_ref_enu_m, epoch.sat_rov_enu_m, epoch.z_m, freq=epoch.freq,
                                           correlated_m2=epoch.correlated_m2)
            make = single_difference_factor if differences == "single" else double_difference_factor
            graph.add(make(X(k), model, measurement, np.asarray(x_init, float), robust_k))
            if gnss_only:
                output[k] = n_out
                n_out += 1
    return EventGraph(graph, initial, times, kinds, output)


def gauss_newton(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int = 10,
                 step_tol_m: float = STEP_TOL_M) -> tuple[gtsam.Values, int]:
    """Gauss-Newton by hand: linearise, solve (sequential elimination), retract; returns (values, iterations).

    Converged when no baseline moves by more than ``step_tol_m`` in a step (that step is kept):
    the baseline is the only state the model is nonlinear in. (The error is no test: summed over
    the GNSS rows its rounding jitters by ~1e-9 relative, as much as a step of 1e-6 m changes it.)
    """
    for iteration in range(1, max_iterations + 1):
        # QR, not Cholesky: whitened by Q(Δt) of sub-millisecond steps the system's condition is
        # ~1e13, and normal equations would square it
        delta = eliminate_in_time_order(graph, values).optimize()
        values = values.retract(delta)
        if np.abs(delta.vector().reshape(-1, N_STATES)[:, POS]).max() <= step_tol_m:
            return values, iteration
    return values, max_iterations


def eliminate_in_time_order(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.GaussianBayesNet:
    """The Bayes net p(x_0 | x_1) p(x_1 | x_2) … p(x_N) of the graph linearised at ``values`` (QR)."""
    ordering = gtsam.Ordering()
    for key in _time_order(values):
        ordering.push_back(key)
    return graph.linearize(values).eliminateSequential(ordering, gtsam.EliminateQR)


def chain_marginals(bayes_net: gtsam.GaussianBayesNet, with_cross: bool = False):
    """Marginal covariances (N+1, n, n) of every state by one backward pass over the Bayes net, O(N).

    Each conditional reads R_k x_k + S_k x_{k+1} = d_k with unit noise, so x_k = G_k x_{k+1} + e_k,
    G_k = -R_k⁻¹ S_k, Cov(e_k) = R_k⁻¹ R_k⁻ᵀ, and backwards from Σ_N = R_N⁻¹ R_N⁻ᵀ:

        Σ_k = R_k⁻¹ R_k⁻ᵀ + G_k Σ_{k+1} G_kᵀ.

    With ``with_cross`` also the neighbours' cross-covariances Cov(x_k, x_{k+1}) = G_k Σ_{k+1}
    (the joint marginal of two neighbours, which the interval recovery needs).
    (GTSAM's ``Marginals`` answers the same per key, one key at a time: slow on long chains.)
    """
    conditionals = [bayes_net.at(i) for i in range(bayes_net.size())]
    n = conditionals[-1].R().shape[0]
    covariances = np.empty((len(conditionals), n, n))
    cross = np.zeros((max(len(conditionals) - 1, 0), n, n))
    sigma = None
    for i in range(len(conditionals) - 1, -1, -1):
        c = conditionals[i]
        R_inv = np.linalg.solve(c.R(), np.eye(n))  # R is upper triangular and small
        own = R_inv @ R_inv.T
        if sigma is None:
            sigma = own
        else:
            G = -R_inv @ c.S()
            cross[i] = G @ sigma
            sigma = own + G @ sigma @ G.T
        covariances[i] = 0.5 * (sigma + sigma.T)
    return (covariances, cross) if with_cross else covariances


def _time_order(values: gtsam.Values):
    """The state keys X(0), X(1), … in time order: elimination along the chain, no fill-in."""
    return sorted(values.keys(), key=lambda key: gtsam.Symbol(key).index())


def states(values: gtsam.Values, n: int) -> np.ndarray:
    """(n, 12) the values of X(0..n-1)."""
    return np.array([values.atVector(X(k)) for k in range(n)])
