"""Where the samples of the interval graph lie, and the model's arrays its compiled algebra needs.

Anchors are the run's first sample, every GNSS epoch and its last sample. An accelerometer sample
at an anchor's time (within ``SAME_TIME_S``) belongs to that anchor; the others lie strictly
inside one interval, in time order, so interval j holds the contiguous samples
first[j] … first[j] + count[j] - 1 and is crossed in count[j] + 1 steps. The steps' Δt take
few distinct values (1 ms on the sample clock's grid, and each interval's two end gaps), so Φ(Δt),
Q(Δt) are formed once per distinct (Δt, process model of the step's interval in the
``ProcessSchedule``) by ``StateModel.discretize``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phasefusion.measurements import ACCEL_H, VU, accelerometer_r
from phasefusion.model import N_STATES, StateModel
from phasefusion.problem import EstimationProblem
from phasefusion.schedule import ProcessSchedule, process_schedule

SAME_TIME_S = 1e-9


@dataclass(frozen=True)
class IntervalLayout:
    """Attributes:
        anchor_times: (J,) increasing; anchor_sample: (J,) the sample at each anchor, or -1.
        first, count: (J-1,) each interval's first inner sample and number of them.
        step_offset: (J-1,) where interval j's count[j] + 1 steps start in the step arrays.
        step_dt_s: (S,) each step's Δt, s, interval after interval.
        gnss_interval: (J-1,) the interval of the GNSS epochs (``EstimationProblem.interval_of``)
            each anchor interval lies in: whose process noise its steps take.
    """

    anchor_times: np.ndarray
    anchor_sample: np.ndarray
    first: np.ndarray
    count: np.ndarray
    step_offset: np.ndarray
    step_dt_s: np.ndarray
    gnss_interval: np.ndarray

    def distinct_steps(self, schedule: ProcessSchedule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(step_u (S,), dt_unique_s (U,), model_u (U,)): each step's index into the distinct (Δt,
        process model) pairs, their Δt and their ``schedule.models`` entry."""
        if schedule.uniform:  # the common case: the Δt alone
            dt_unique_s, step_u = np.unique(self.step_dt_s, return_inverse=True)
            return step_u.ravel(), dt_unique_s, np.zeros(dt_unique_s.size, np.int64)
        step_model = np.repeat(schedule.model_index[self.gnss_interval], self.count + 1)
        unique, step_u = np.unique(np.column_stack([self.step_dt_s, step_model]), axis=0, return_inverse=True)
        return step_u.ravel(), unique[:, 0].copy(), unique[:, 1].astype(np.int64)


def interval_layout(inputs: EstimationProblem) -> IntervalLayout:
    """The anchors of a run and which samples and steps each interval holds (vectorised)."""
    gnss_t = inputs.gnss_t_rel_s
    t_acc = np.empty(0) if inputs.accel_t_rel_s is None else np.asarray(inputs.accel_t_rel_s, float)
    if t_acc.size:
        anchors = np.unique(np.concatenate([[min(t_acc[0], gnss_t[0])], gnss_t, [max(t_acc[-1], gnss_t[-1])]]))
    else:
        anchors = np.unique(gnss_t)
    right = np.clip(np.searchsorted(anchors, t_acc), 1, max(anchors.size - 1, 1)) if anchors.size > 1 \
        else np.zeros(t_acc.size, int)
    left = np.maximum(right - 1, 0)
    nearest = np.where(t_acc - anchors[left] < anchors[right] - t_acc, left, right)
    at_anchor = np.abs(t_acc - anchors[nearest]) < SAME_TIME_S
    anchor_sample = np.full(anchors.size, -1)
    hits = np.flatnonzero(at_anchor)[::-1]
    anchor_sample[nearest[hits]] = hits  # written last to first: the first sample wins a shared anchor
    inner = np.flatnonzero(~at_anchor)  # strictly inside an interval: contiguous per interval
    n_intervals = max(anchors.size - 1, 0)
    count = np.bincount(np.searchsorted(anchors, t_acc[inner], side="right") - 1, minlength=n_intervals)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(int)  # position in ``inner``
    first = inner[np.minimum(start, inner.size - 1)] if inner.size else np.zeros(n_intervals, int)
    dt_s = np.diff(np.sort(np.concatenate([anchors, t_acc[inner]])))  # a_j, its samples, a_j+1, …
    return IntervalLayout(anchors, anchor_sample, first, count, start + np.arange(n_intervals), dt_s,
                          inputs.interval_of(anchors[1:]))


def state_groups(model: StateModel, grade_coupled: bool = False) -> list[list[int]]:
    """The states split into groups that no process or accelerometer factor couples.

    Connected components of the sparsity of Φ, Q (at a generic Δt) and each accelerometer row:
    for the paper's model E with a_lf_e, N with a_lf_n, U, and τ; with the road's grade coupled
    (``grade_coupled``: rows with a coefficient on v_u) E, N and U are one group, and τ.
    """
    Phi, Q = model.discretize(0.37)
    linked = (Phi != 0) | (Q != 0)
    for row in ACCEL_H:
        on = np.flatnonzero(row)
        if grade_coupled:
            on = np.r_[on, VU]
        linked[np.ix_(on, on)] = True
    linked |= linked.T
    group = np.arange(N_STATES)
    for _ in range(N_STATES):  # label propagation to the smallest index reachable
        group = np.array([group[np.flatnonzero(linked[i])].min() for i in range(N_STATES)])
    return [list(np.flatnonzero(group == g)) for g in np.unique(group)]


@dataclass(frozen=True)
class IntervalAlgebra:
    """The inputs of ``interval_kernels`` for one run (see there for the shapes); step_u (S,): each
    step's index into the distinct Φ, Q (``IntervalLayout.distinct_steps``)."""

    Phi: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    rows: np.ndarray
    group_index: np.ndarray
    z: np.ndarray
    coupling: np.ndarray
    vu_pos: np.ndarray
    step_u: np.ndarray
    layout: IntervalLayout

    def kernel_arguments(self):
        lay = self.layout
        return (self.Phi, self.Q, self.H, self.rows, self.group_index, self.z, self.coupling, self.vu_pos,
                lay.first, lay.count, lay.step_offset, self.step_u)


def interval_algebra(model: StateModel, inputs: EstimationProblem, layout: IntervalLayout) -> IntervalAlgebra:
    """Per state group: Φ, Q at every distinct Δt, the whitened accelerometer rows (eq. 15), the samples
    and their whitened grade couplings (zeros where the inputs have none)."""
    coupled = inputs.accel_grade_coupling_per_s is not None and bool(np.any(inputs.accel_grade_coupling_per_s))
    groups = state_groups(model, coupled)
    p = max(len(g) for g in groups)
    schedule = process_schedule(model, inputs)
    step_u, dt_unique_s, model_u = layout.distinct_steps(schedule)
    G, U = len(groups), dt_unique_s.size
    W = np.linalg.inv(np.linalg.cholesky(accelerometer_r(model)))
    H_w = W @ ACCEL_H  # unit noise: sequential scalar updates are exact
    Phi_all, Q_all = np.empty((U, N_STATES, N_STATES)), np.empty((U, N_STATES, N_STATES))
    for m, own in enumerate(schedule.models):
        on = np.flatnonzero(model_u == m)
        if on.size:
            Phi_all[on], Q_all[on] = own.discretize(dt_unique_s[on])
    Phi = np.tile(np.eye(p), (G, U, 1, 1))  # pad states: Φ = I, Q = I, never measured
    Q = np.tile(np.eye(p), (G, U, 1, 1))
    H = np.zeros((G, H_w.shape[0], p))
    rows = np.full((G, H_w.shape[0]), -1)
    group_index = np.full((G, p), -1)
    vu_pos = np.full(G, -1)
    for g, states in enumerate(groups):
        k = len(states)
        group_index[g, :k] = states
        Phi[g, :, :k, :k] = Phi_all[:, states][:, :, states]
        Q[g, :, :k, :k] = Q_all[:, states][:, :, states]
        H[g, :, :k] = H_w[:, states]
        on = np.flatnonzero(np.any(H_w[:, states] != 0, axis=1))
        rows[g, :on.size] = on
        if coupled and VU in states:
            vu_pos[g] = states.index(VU)
    accel = inputs.accel_enu_mps2 if inputs.accel_enu_mps2 is not None else np.empty((0, 2))
    z = np.ascontiguousarray(accel @ W.T)
    coupling = np.ascontiguousarray(inputs.accel_grade_coupling_per_s @ W.T) if coupled else np.zeros_like(z)
    return IntervalAlgebra(np.ascontiguousarray(Phi), np.ascontiguousarray(Q), H, rows, group_index, z, coupling,
                           vu_pos, step_u, layout)
