"""The interval graph: states only at anchors (the GNSS epochs, and the run's first and last sample),
each pair of neighbours joined by one exact linear "accelerometer interval" factor.

Between two anchors the process model and every accelerometer sample are linear-Gaussian, so the
intermediate 1 kHz states can be eliminated exactly, leaving one Gaussian factor on (a, b) and,
for later, the conditionals that give the 1 kHz states back once (a, b) are solved: the high-rate
factors stay out of Python inside the solver, only the 20 Hz GNSS factors remain custom
(docs/design.md#why-the-high-rate-factors-stay-out-of-python). Two ways, held equal by tests:

- ``"compiled"`` (the default): ``interval_kernels``, a filter conditioned on a per interval in
  numba, writing the factor as a ``JacobianFactor`` on (A(j), A(j+1)); no per-sample GTSAM object;
- ``"gtsam"`` (the reference): each interval's chain of ``JacobianFactor``s built and its samples
  eliminated by GTSAM with QR (``eliminatePartialSequential``), keeping the Bayes nets.
A GNSS-only run (no accelerometer): every interval empty, its factor the process model across the gap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from phasefusion.model import N_STATES, StateModel
from phasefusion.problem import EstimationProblem
from phasefusion.schedule import process_schedule

from .factors import PhaseMeasurement, double_difference_factor, single_difference_factor
from .interval_kernels import interval_factors
from .interval_layout import IntervalAlgebra, IntervalLayout, interval_algebra, interval_layout

A = gtsam.symbol_shorthand.A  # anchors
S = gtsam.symbol_shorthand.S  # eliminated accelerometer-rate states (reference elimination only)
ELIMINATIONS = ("compiled", "gtsam")


@dataclass(frozen=True)
class ReferenceInterval:
    """One interval eliminated by GTSAM (the reference elimination).

    Attributes:
        bayes_net: p(s_1 … s_M | A(j), A(j+1)), or None for an interval without inner samples.
        keys: the M keys S(i) of its samples; times_rel_s: (M,) their times; samples: (M,) their
            accelerometer sample indices; factor: what elimination left on (A(j), A(j+1)).
    """

    bayes_net: gtsam.GaussianBayesNet | None
    keys: list
    times_rel_s: np.ndarray
    samples: np.ndarray
    factor: gtsam.JacobianFactor


@dataclass
class IntervalGraph:
    """The anchor graph and how to recover each interval's eliminated states.

    Attributes:
        graph: nonlinear graph on the anchors A(j); initial: their initial values.
        anchor_times: (J,) anchor times; layout: which samples lie in which interval, and each
            anchor's own sample (``layout.anchor_sample``, -1 for none).
        algebra: the compiled elimination's inputs (its recovery reruns it), or None.
        intervals: with the reference elimination, per interval j (between A(j) and A(j+1)) its
            ``ReferenceInterval``.
    """

    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    anchor_times: np.ndarray
    layout: IntervalLayout
    algebra: IntervalAlgebra | None = None
    intervals: list = field(default_factory=list)


def _whitened(cov):
    return np.linalg.inv(np.linalg.cholesky(cov))


def _container(factor: gtsam.JacobianFactor, keys) -> gtsam.LinearContainerFactor:
    """A linear factor held in the nonlinear graph, linearised about zero (it is linear in x itself)."""
    zero = gtsam.Values()
    for key in keys:
        zero.insert(key, np.zeros(N_STATES))
    return gtsam.LinearContainerFactor(factor, zero)


def _accel(model, key, inputs: EstimationProblem, index: int):
    """Accelerometer sample ``index`` on state ``key`` (its grade coupling on v_u included)."""
    lin = inputs.accelerometer(model, np.zeros(N_STATES), index)  # linear: H and R at any x
    W = _whitened(lin.R)
    return gtsam.JacobianFactor(key, W @ lin.H, W @ inputs.accel_enu_mps2[index],
                                gtsam.noiseModel.Unit.Create(2))


def build_interval_graph(model: StateModel, inputs: EstimationProblem, anchor_initial: np.ndarray | None = None,
                         differences: str = "single", elimination: str = "compiled",
                         layout: IntervalLayout | None = None) -> IntervalGraph:
    """Anchors at the first sample, every GNSS epoch and the last sample; one interval factor each.

    Args:
        anchor_initial: (J, 12) initial anchor values (also where the GNSS noise is set); None:
            the prior mean everywhere.
        differences: "single" or "double" phase differences per epoch.
        elimination: "compiled" or "gtsam" (the reference, slow: GTSAM objects per sample).
        layout: ``interval_layout(inputs)`` when already at hand.
    """
    if elimination not in ELIMINATIONS:
        raise ValueError(f"elimination must be one of {ELIMINATIONS}, not {elimination!r}")
    layout = interval_layout(inputs) if layout is None else layout
    anchors = layout.anchor_times
    x0, P0 = inputs.initial_state(model, anchors[0])
    x_init = np.tile(x0, (anchors.size, 1)) if anchor_initial is None else np.asarray(anchor_initial, float)
    graph = gtsam.NonlinearFactorGraph()
    initial = gtsam.Values()
    graph.add(gtsam.PriorFactorVector(A(0), x0, gtsam.noiseModel.Gaussian.Covariance(P0)))
    make = single_difference_factor if differences == "single" else double_difference_factor
    gnss_of = {float(g.t_rel_s): g for g in inputs.gnss}
    algebra, intervals = None, []
    if elimination == "compiled":
        algebra = interval_algebra(model, inputs, layout)
        Aa, Ab, rhs = interval_factors(*algebra.kernel_arguments())
    else:
        schedule = process_schedule(model, inputs)
        intervals = [_gtsam_interval(model, inputs, layout, j, schedule) for j in range(anchors.size - 1)]
    unit = gtsam.noiseModel.Unit.Create(rhs.shape[1] if algebra is not None else N_STATES)
    for j, t in enumerate(anchors):
        initial.insert(A(j), x_init[j])
        if layout.anchor_sample[j] >= 0:
            graph.add(_container(_accel(model, A(j), inputs, int(layout.anchor_sample[j])), [A(j)]))
        epoch = gnss_of.get(float(t))
        if epoch is not None:
            phases = PhaseMeasurement(epoch.sat_ref_enu_m, epoch.sat_rov_enu_m, epoch.z_m, freq=epoch.freq,
                                      correlated_m2=epoch.correlated_m2)
            graph.add(make(A(j), model, phases, x_init[j]))
        if j == 0:
            continue
        if algebra is not None:
            factor = gtsam.JacobianFactor(A(j - 1), Aa[j - 1], A(j), Ab[j - 1], rhs[j - 1], unit)
        else:
            factor = intervals[j - 1].factor
        graph.add(_container(factor, [A(j - 1), A(j)]))
    return IntervalGraph(graph, initial, anchors, layout, algebra, intervals)


def _gtsam_interval(model, inputs, layout, j, schedule):
    """The reference elimination of interval j: its chain of factors, the samples eliminated by GTSAM (QR)."""
    begin, count = layout.first[j], layout.count[j]
    inside = np.arange(begin, begin + count)
    keys = [S(int(i)) for i in inside]
    chain = [A(j)] + keys + [A(j + 1)]
    times = np.concatenate([[layout.anchor_times[j]], inputs.accel_t_rel_s[inside] if count else [],
                            [layout.anchor_times[j + 1]]])
    linear = gtsam.GaussianFactorGraph()
    own = schedule.model_of(int(inputs.interval_of(layout.anchor_times[j + 1])))  # its process noise
    for i in range(len(chain) - 1):
        Phi, Q = own.discretize(times[i + 1] - times[i])
        W = _whitened(Q)
        linear.add(gtsam.JacobianFactor(chain[i], -W @ Phi, chain[i + 1], W, np.zeros(N_STATES),
                                        gtsam.noiseModel.Unit.Create(N_STATES)))
    for key, index in zip(keys, inside):
        linear.add(_accel(model, key, inputs, int(index)))
    if not keys:
        return ReferenceInterval(None, keys, times[1:-1], inside, gtsam.JacobianFactor(linear))
    ordering = gtsam.Ordering()
    for key in keys:
        ordering.push_back(key)
    bayes_net, remaining = linear.eliminatePartialSequential(ordering, gtsam.EliminateQR)
    return ReferenceInterval(bayes_net, keys, times[1:-1], inside, gtsam.JacobianFactor(remaining))


def recover_interval(bayes_net, keys, key_a, key_b, x_a, x_b, C_joint):
    """The reference recovery of one interval's states: means (M, 12) and covariances (M, 12, 12).

    Args:
        bayes_net: p(s_1 … s_M | a, b) from the reference elimination (order s_1..s_M).
        x_a, x_b: the solved anchors; C_joint: (24, 24) their joint covariance [[Σ_a, Σ_ab], [Σ_ba, Σ_b]].
    Each conditional reads R s_i + S_a a + S_n s_{i+1} = d (s_{M+1} = b), so backwards from b,
    carrying the joint covariance of (s_{i+1}, a):

        s_i = R⁻¹(d - S_a a - S_n s_{i+1}),   Cov(s_i) = J C Jᵀ + R⁻¹R⁻ᵀ,  J = -R⁻¹[S_n, S_a].
    """
    n = N_STATES
    given = gtsam.VectorValues()
    given.insert(key_a, x_a)
    given.insert(key_b, x_b)
    solution = bayes_net.optimize(given)
    means = np.array([solution.at(key) for key in keys])
    covariances = np.empty((len(keys), n, n))
    # C over (next, a): start with next = b
    C = np.block([[C_joint[n:, n:], C_joint[n:, :n]], [C_joint[:n, n:], C_joint[:n, :n]]])
    for i in range(len(keys) - 1, -1, -1):
        c = bayes_net.at(i)
        R_inv = np.linalg.solve(c.R(), np.eye(n))
        parents = list(c.keys())[1:]
        S_blocks = {key: c.S()[:, m * n:(m + 1) * n] for m, key in enumerate(parents)}
        nxt = keys[i + 1] if i + 1 < len(keys) else key_b
        J = -R_inv @ np.hstack([S_blocks.get(nxt, np.zeros((n, n))), S_blocks.get(key_a, np.zeros((n, n)))])
        cov = J @ C @ J.T + R_inv @ R_inv.T
        cov_sa = J @ C[:, n:]
        covariances[i] = 0.5 * (cov + cov.T)
        C = np.block([[covariances[i], cov_sa], [cov_sa.T, C[n:, n:]]])
    return means, covariances
