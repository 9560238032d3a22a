"""The smoother from a run: preprocessing, the interval graph, batch or iSAM2, every sample's marginal.

Anchors enter at the forward filter's prediction for their epoch, the EKF's own linearisation point
(the GNSS factors' noise is set there, batch Gauss-Newton starts there, iSAM2 linearises there);
the smoothed anchors' marginals and neighbour cross-covariances come from the time-ordered Bayes
net at the solution, and every 1 kHz sample from its interval (``recovery``), in the marginal
(n, 13) layout. A GNSS-only run is smoothed at its epochs: the same graph, empty intervals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from phasefusion.accel_restore import Restoration
from phasefusion.gnss.preprocess import Preprocessed, preprocess
from phasefusion.kalman_baseline.fast import forward_filter_fast
from phasefusion.model import StateModel, marginal_layout
from phasefusion.problem import EstimationProblem, estimation_problem
from phasefusion.run import Run
from phasefusion.tables import solution_table

from .graph import gauss_newton
from .incremental import IncrementalResult, isam2_interval
from .interval import build_interval_graph
from .interval_layout import interval_layout
from .recovery import anchor_solution, sample_solution

SOLVERS = ("batch", "isam2")


@dataclass(frozen=True)
class SmoothRun:
    """A smoothed run.

    Attributes:
        solution: the solution table (docs/design.md#formats): every accelerometer sample, or every GNSS epoch
            of a GNSS-only run. iterations: Gauss-Newton iterations (1 for iSAM2).
        solver: "batch" or "isam2"; preprocessed: the GNSS preprocessing it used.
        incremental: with iSAM2, its newest-anchor estimate and covariance after every update.
        restoration: what restoring the accelerometer's low frequencies found, or None.
    """

    solution: pd.DataFrame
    iterations: int
    solver: str
    preprocessed: Preprocessed
    incremental: IncrementalResult | None = None
    restoration: Restoration | None = None


def _entry_values(model: StateModel, forward, anchor_times: np.ndarray) -> np.ndarray:
    """(J, 12) the forward filter's view of each anchor before its epoch: its last output at or
    before the anchor, propagated (eq. 9) to the anchor's time — the EKF's own linearisation point.

    (The filter's output 1 ms away is 2.5 cm away at 90 km/h: beyond iSAM2's relinearisation threshold.)
    """
    last = np.clip(np.searchsorted(forward.t_rel_s, anchor_times, side="right") - 1, 0, forward.t_rel_s.size - 1)
    dt_s = np.maximum(anchor_times - forward.t_rel_s[last], 0.0)
    Phi, _ = model.discretize(dt_s)
    return np.einsum("jab,jb->ja", Phi, forward.x[last])


def smooth_run(run: Run, model: StateModel | None = None, solver: str = "batch", differences: str = "single",
               pre: Preprocessed | None = None, progress: bool = False,
               problem: EstimationProblem | None = None) -> SmoothRun:
    """Smooth a run (with or without accelerometers): states at the GNSS epochs, 1 kHz recovered inside.

    ``pre`` and ``problem`` (``estimation_problem(run, pre)``) are built here unless given.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, not {solver!r}")
    model = run.model if model is None else model
    pre = preprocess(run) if pre is None else pre
    inputs = estimation_problem(run, pre) if problem is None else problem
    forward = forward_filter_fast(model, inputs, differences=differences, covariance="marginal")
    layout = interval_layout(inputs)
    stages = tqdm(total=4, desc="smooth", unit="stage", disable=not progress)
    built = build_interval_graph(model, inputs, anchor_initial=_entry_values(model, forward, layout.anchor_times),
                                 differences=differences, layout=layout)
    stages.update()
    incremental, graph = None, None
    if solver == "batch":
        values, iterations = gauss_newton(built.graph, built.initial)
    else:
        incremental = isam2_interval(built, progress=progress)
        values, iterations, graph = incremental.values, 1, incremental.graph
    stages.update()
    x_anchor, P_anchor, cross = anchor_solution(built, values, graph)
    stages.update()
    if inputs.accel_t_rel_s is None:  # GNSS-only: the anchors are the epochs, the output rate
        t_out, x_out, P_out = layout.anchor_times, x_anchor, marginal_layout(P_anchor)
    else:
        t_out = inputs.accel_t_rel_s
        x_out, P_out = sample_solution(built, x_anchor, P_anchor, cross, t_out.size)
    stages.update()
    stages.close()
    status = forward.status.copy()
    status[status == "init"] = "fixed"  # a smoother's early samples already know the first fix
    table = solution_table(pre.t0_s + t_out, x_out, P_out, status, pre.consider_variance_m2(t_out))
    return SmoothRun(table, iterations, solver, pre, incremental,
                     inputs.restoration)
