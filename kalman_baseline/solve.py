"""The filter from a run: preprocessing, inputs, forward pass, optional RTS, solution table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from phasefusion.accel_restore import Restoration
from phasefusion.gnss.preprocess import Preprocessed, preprocess
from phasefusion.model import StateModel
from phasefusion.problem import EstimationProblem, estimation_problem
from phasefusion.rules import PAPER_U95_SPEED_KMH
from phasefusion.run import Run
from phasefusion.tables import solution_table

from .fast import forward_filter_fast
from .fast_rts import rts_smooth_fast
from .filter import FilterResult


@dataclass(frozen=True)
class FilterRun:
    """A filtered (and possibly smoothed) run: the solution table and what produced it."""

    solution: pd.DataFrame
    result: FilterResult
    preprocessed: Preprocessed
    smoothed: bool
    restoration: Restoration | None = None


def filter_run(run: Run, model: StateModel | None = None, smooth_rts: bool = False, differences: str = "single",
               pre: Preprocessed | None = None, problem: EstimationProblem | None = None) -> FilterRun:
    """Preprocess (unless given), filter and optionally RTS-smooth a run into a solution table.

    ``pre`` and ``problem`` (``estimation_problem(run, pre)``) are built here unless the caller, who
    runs several estimators on one run, has them already.

    Both keep only what the table needs (variances and cov(v_e, v_n)); the RTS pass is the compiled,
    checkpointed one (``fast_rts``), a GNSS-only run's the plain one over every kept step.
    """
    model = run.model if model is None else model
    pre = preprocess(run) if pre is None else pre
    inputs = estimation_problem(run, pre) if problem is None else problem
    if smooth_rts:
        result, x, P = rts_smooth_fast(model, inputs, differences=differences, covariance="marginal")
    else:
        result = forward_filter_fast(model, inputs, differences=differences, covariance="marginal")
        x, P = result.x, result.P
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        # a bug, not bad input: say so instead of letting the table's check blame the output file
        raise FloatingPointError(f"the filter produced non-finite states from sample {int(np.argmin(np.isfinite(x).all(1)))}")
    status = result.status.copy()
    if smooth_rts:  # a smoother's estimate at a sample before the first fix already knows that fix
        status[status == "init"] = "fixed"
    table = solution_table(pre.t0_s + result.t_rel_s, x, P, status, pre.consider_variance_m2(result.t_rel_s))
    return FilterRun(table, result, pre, smooth_rts, inputs.restoration)


def u95_context(untuned: bool) -> str:
    """What a printed U95 of speed is set beside: the paper's ±0.2 km/h for a model identified on a
    run (or given), a warning for the untuned defaults, whose σ are wide on purpose and say nothing
    of that figure (``StateModel.untuned``)."""
    if untuned:
        return "untuned defaults: conservative starting values; `phasefusion tune` identifies this run's"
    return f"the paper: ±{PAPER_U95_SPEED_KMH:.1f} km/h"


def summary_lines(fr: FilterRun, untuned: bool = False) -> list[str]:
    """A few lines for the terminal: what went in, what came out, the uncertainty of speed (set
    beside ``u95_context(untuned)``)."""
    table, result = fr.solution, fr.result
    counts = table["status"].value_counts()
    u95 = 2.0 * table["sd_speed_kmh"]
    kind = "RTS-smoothed" if fr.smoothed else "filtered"
    return [
        f"samples   {len(table)} {kind}, {table.gps_time_s.iloc[-1] - table.gps_time_s.iloc[0]:.3f} s",
        f"gnss      {len(result.gnss_t_rel_s)} fixed epochs used; {nis_summary(result.nis, result.nis_dof)}",
        "status    " + ", ".join(f"{k} {int(counts.get(k, 0))}" for k in ("fixed", "coast", "init")),
        f"speed     expanded uncertainty (k=2) median {np.median(u95):.3f} km/h, 95th percentile "
        f"{np.percentile(u95, 95):.3f} km/h ({u95_context(untuned)})",
        f"position  median σ east {1e3 * np.median(table.sd_e_m):.1f} mm, north {1e3 * np.median(table.sd_n_m):.1f} mm, "
        f"up {1e3 * np.median(table.sd_u_m):.1f} mm",
    ] + ([] if fr.restoration is None else restoration_lines(fr.restoration))


NIS_PERCENTILE = 95.0


def nis_summary(nis: np.ndarray, dof: np.ndarray) -> str:
    """The GNSS epochs' NIS per measurement, NIS/m for m rows, as a distribution: its median and
    95th percentile beside those of χ²_m/m, what an honest filter gives at the epochs' median m.

    A mean is what one start-up epoch (or one bad fix) dominates; the median is not.

    Args:
        nis: (g,) yᵀS⁻¹y per epoch; dof: (g,) its number of rows m.
    """
    nis, dof = np.asarray(nis, float), np.asarray(dof, float)
    if nis.size == 0:
        return "no NIS (no GNSS update)"
    per_row = nis / np.maximum(dof, 1.0)
    m = float(np.median(dof))
    honest = stats.chi2.ppf([0.5, NIS_PERCENTILE / 100.0], m) / m
    return (f"NIS per measurement median {np.median(per_row):.2f}, {NIS_PERCENTILE:.0f}th percentile "
            f"{np.percentile(per_row, NIS_PERCENTILE):.2f} (an honest filter: {honest[0]:.2f}, {honest[1]:.2f} "
            f"at {m:.0f} rows)")


def restoration_lines(r: Restoration) -> list[str]:
    """The restored accelerometer: its fitted offset and the fit's position residual (a wrong
    coupling corner in the run file raises the residual), then its calibration where it has one."""
    bridged = ""
    if r.bridges:
        worst = max(r.bridges, key=lambda b: b.velocity_sigma_mps)
        bridged = (f", grade bridged over {len(r.bridges)} outage(s) (at worst {worst.length_m:.0f} m, "
                   f"±{worst.velocity_sigma_mps:.3f} m/s of velocity)")
    restored = (f"accel     low frequencies restored: offset x {r.offset_mps2[0]:+.4f} y {r.offset_mps2[1]:+.4f} m/s², "
                f"fit residual {1e3 * r.residual_rms_m:.1f} mm, road grade up to {100 * r.grade_max:.1f} %, "
                f"{r.dropouts} dropout(s){bridged}")
    return [restored] + ([] if r.calibration is None else [r.calibration.line()])
