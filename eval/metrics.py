"""Metrics of solutions: against the truth of a simulated drive, between estimators, across runs.

Pure functions on the solution and truth tables of ``phasefusion.tables``; they return plain
JSON-able dicts (floats, ints, strings), so a Monte Carlo worker can write them as they are.
Errors are ``e = x̂ − x_true``, the truth interpolated linearly to the solution's times.

Samples at 1 kHz are anything but independent (an error persists over many GNSS epochs), so each
band here — of a NEES mean (``nees_band``) and of a k = 2 coverage (``coverage_band``) — counts
the *effective* samples ``n_eff = n / τ_int``, τ_int the integrated autocorrelation time of the
series (``integrated_autocorrelation_time``). A drive shorter than a few correlation times has an
n_eff of a few and a correspondingly wide band. A pooled coverage can blend a σ too large at a
standstill with one too small in motion, and a σ honest on the cruise can be too small in the turns: coverage, RMS and
median σ are also given per driving regime (``REGIMES``, ``phasefusion.rules.driving_regimes``:
standing, moving, and moving's three parts cruising, braking-accelerating and turning).
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
from scipy import stats

from phasefusion.errors import PhasefusionError
# integrated_autocorrelation_time and SOKAL_WINDOW_C stay importable from here
from phasefusion.statistics import SOKAL_WINDOW_C, integrated_autocorrelation_time  # noqa: F401
# COVERAGE_FACTOR and HONEST_COVERAGE stay importable from here (the rules' own names)
from phasefusion.rules import (COVERAGE_FACTOR, DRIVING_REGIMES, HONEST_COVERAGE, STANDSTILL_SPEED_KMH,
                              driving_regimes)
from phasefusion.tables import QUANTITY_COLUMNS, STATUS_VALUES

BLOCKS = {"position": ("e_m", "n_m", "u_m"), "velocity": ("ve_mps", "vn_mps", "vu_mps")}
BAND_PROBABILITY = 0.95  # two-sided bands: of the NEES mean, and of an honest k = 2 coverage
MAX_CORRELATION_SAMPLES = 100_000  # longer series are thinned for τ_int (an FFT of 10⁶ samples is slow)
TIME_TOLERANCE_S = 1e-6  # a solution time this close to the truth's ends counts as inside (1 µs ≪ 1 ms)
SD_PERCENTILE = 95.0
# a sample whose true horizontal speed (the truth's speed_kmh column) is below this stands
STANDING_SPEED_KMH = STANDSTILL_SPEED_KMH
REGIMES = DRIVING_REGIMES


def _times(table: pd.DataFrame) -> np.ndarray:
    return table["gps_time_s"].to_numpy(float)


def truth_at(truth: pd.DataFrame, gps_time_s: np.ndarray, source=None) -> pd.DataFrame:
    """The truth's quantity columns interpolated linearly to the given times.

    Raises:
        PhasefusionError: when the times do not overlap the truth or reach outside its span.
    """
    t_truth = _times(truth)
    t = np.asarray(gps_time_s, float)
    first, last = t_truth[0] - TIME_TOLERANCE_S, t_truth[-1] + TIME_TOLERANCE_S
    if t[-1] < first or t[0] > last:
        raise PhasefusionError(source, f"solution {t[0]:.3f} … {t[-1]:.3f} s does not overlap the truth "
                                       f"{t_truth[0]:.3f} … {t_truth[-1]:.3f} s (GPS seconds)")
    outside = (t < first) | (t > last)
    if np.any(outside):
        raise PhasefusionError(source, f"{int(outside.sum())} solution samples lie outside the truth's span "
                                       f"{t_truth[0]:.3f} … {t_truth[-1]:.3f} s (first at {t[outside][0]:.3f} s): "
                                       "the truth would be extrapolated")
    t = np.clip(t, t_truth[0], t_truth[-1])
    return pd.DataFrame({c: np.interp(t, t_truth, truth[c].to_numpy(float)) for c in QUANTITY_COLUMNS})


def nees_band(mean_dim: int, dof: float, probability: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided band of a NEES mean of expectation ``mean_dim`` distributed as mean_dim·χ²(dof)/dof:
    ``mean_dim · χ²_{tail, 1−tail}(dof) / dof``, tail = (1 − probability)/2.

    n independent χ²(m) samples would have n·q̄ ~ χ²(m n); correlated ones are given
    ``dof = m · n_eff`` (Var(q̄) = Var(q) τ_int / n).
    """
    tail = (1.0 - probability) / 2.0
    lower, upper = stats.chi2.ppf([tail, 1.0 - tail], dof) * mean_dim / dof
    return float(lower), float(upper)


def _nees_block(error: np.ndarray, sd: np.ndarray, step_s: float, source) -> dict:
    """Diagonal NEES of one state block: ``q_k = Σ_i e_i² / σ_i²`` over its m components, (n, m) inputs.

    Only the marginal variances a solution table carries are used, not the within-block
    covariances: E[q_k] = m whatever the correlation between the components, so the mean is a fair
    test; its band (n_eff from the τ_int of q itself) is approximate where they are correlated.
    """
    if np.any(~(sd > 0)):
        raise PhasefusionError(source, "a standard deviation of zero: the NEES needs σ > 0 at every sample")
    q = np.sum((error / sd) ** 2, axis=1)  # diagonal NEES: Σ e_i² / σ_i²
    m = error.shape[1]
    tau = integrated_autocorrelation_time(q)
    n_eff = q.size / tau
    lower, upper = nees_band(m, m * n_eff)
    return {"mean": float(np.mean(q)), "lower": lower, "upper": upper, "dof": float(m * n_eff), "dim": m,
            "n_eff": float(n_eff), "correlation_time_s": float(tau * step_s)}


def against_truth(solution: pd.DataFrame, truth: pd.DataFrame, *, source=None) -> dict:
    """Errors of a solution against the truth, and how well its σ describe them.

    Args:
        solution: (n rows) a solution table (``gps_time_s``, quantities, ``sd_<quantity>``).
        truth: a truth table spanning the solution's times.
        source: what to name in an error message (e.g. the solution file).

    Returns:
        {"columns": {col: {"rms", "max" (of |e|), "bias" (mean e), "coverage_k2" (share of
        |e| ≤ 2σ), "coverage_k2_n_eff" and "coverage_k2_band" (``coverage_band``), "median_sd"}},
        "nees": {"position"|"velocity": {"mean", "lower", "upper", "dof", "dim", "n_eff",
        "correlation_time_s"}}, "u95_speed_kmh": median 2σ of speed, "samples": n,
        "regimes": {regime of ``REGIMES``: {"samples", "columns": {col: {"coverage_k2", "rms",
        "median_sd"}}}} (standing: the truth's speed_kmh below ``STANDING_SPEED_KMH``; the moving
        samples split by the truth's horizontal acceleration, ``phasefusion.rules.driving_regimes``;
        ``columns`` empty where the regime has no sample)}.

    Raises:
        PhasefusionError: the solution's times reach outside the truth, or do not overlap it.
    """
    t = _times(solution)
    expected = truth_at(truth, t, source)
    step_s = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    columns, errors, sds = {}, {}, {}
    for name in QUANTITY_COLUMNS:
        e = solution[name].to_numpy(float) - expected[name].to_numpy()
        sd = solution[f"sd_{name}"].to_numpy(float)
        errors[name], sds[name] = e, sd
        inside = np.abs(e) <= COVERAGE_FACTOR * sd
        n_eff = _coverage_samples(e, sd)
        columns[name] = {
            "rms": float(np.sqrt(np.mean(e**2))),
            "max": float(np.max(np.abs(e))),
            "bias": float(np.mean(e)),
            "coverage_k2": float(np.mean(inside)),
            "coverage_k2_n_eff": n_eff,
            "coverage_k2_band": list(coverage_band(n_eff)),
            "median_sd": float(np.median(sd)),
        }
    nees = {block: _nees_block(np.column_stack([errors[c] for c in cols]), np.column_stack([sds[c] for c in cols]),
                               step_s, source)
            for block, cols in BLOCKS.items()}
    return {"columns": columns, "nees": nees, "u95_speed_kmh": u95_speed_kmh(solution), "samples": int(t.size),
            "regimes": {name: _regime(errors, sds, mask) for name, mask in _truth_regimes(expected).items()}}


def _truth_regimes(expected: pd.DataFrame) -> dict:
    """``driving_regimes`` of the truth at the solution's times, standing by its speed_kmh column."""
    standing = expected["speed_kmh"].to_numpy() < STANDING_SPEED_KMH  # in the column's own unit
    return driving_regimes(*(expected[c].to_numpy() for c in ("ve_mps", "vn_mps", "ae_mps2", "an_mps2")),
                           standing=standing)


def _regime(errors: dict, sds: dict, mask: np.ndarray) -> dict:
    """Coverage, RMS and median σ of each column over the samples of one regime (``mask``).

    A true standstill is exactly still, so its errors come from the measurements alone and any σ
    the process noise adds there covers them: a coverage above its band while standing is the
    expected sign of that, not of a wrong σ in motion.
    """
    if not mask.any():
        return {"samples": 0, "columns": {}}
    columns = {}
    for name, e in errors.items():
        e, sd = e[mask], sds[name][mask]
        columns[name] = {"coverage_k2": float(np.mean(np.abs(e) <= COVERAGE_FACTOR * sd)),
                         "rms": float(np.sqrt(np.mean(e**2))), "median_sd": float(np.median(sd))}
    return {"samples": int(mask.sum()), "columns": columns}


def effective_samples(x: np.ndarray, most: int = MAX_CORRELATION_SAMPLES) -> float:
    """n / τ_int of a series, from every k-th sample when it is longer than ``most`` (at 1 kHz an
    error is correlated over far more than k ms; where it is not, n_eff comes out low, not high)."""
    step = max(1, int(np.ceil(x.size / most)))
    thinned = x[::step]
    return float(thinned.size / integrated_autocorrelation_time(thinned))


def _coverage_samples(e: np.ndarray, sd: np.ndarray) -> float:
    """n_eff of a run's k = 2 coverage, the mean of the indicator |z| ≤ 2: from the τ_int of z = e/σ.

    The indicator itself is less correlated than z, but a τ_int estimated from one run's indicator
    comes out too low (and a run inside ±2σ throughout has no correlation to measure): from z the
    band errs wide, not narrow.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        return effective_samples(np.nan_to_num(e / sd))


def coverage_band(n_eff: float, probability: float = BAND_PROBABILITY) -> tuple[float, float]:
    """Where an honest estimator's k=2 coverage falls over n_eff independent samples, (low, high):
    ``B⁻¹_{tail, 1−tail}(n_eff, HONEST_COVERAGE) / n_eff``, the binomial's two-sided quantiles.

    A short drive's band reaches 1: 16 such samples are all covered with probability 0.9545¹⁶ = 0.47.
    """
    n = max(int(round(n_eff)), 1)
    tail = (1.0 - probability) / 2.0
    low, high = stats.binom.ppf([tail, 1.0 - tail], n, HONEST_COVERAGE) / n
    return float(low), float(high)


def u95_speed_kmh(solution: pd.DataFrame) -> float:
    """The speed's expanded uncertainty (k = 2), the median over the samples, km/h (the paper: ±0.2)."""
    return float(np.median(COVERAGE_FACTOR * solution["sd_speed_kmh"].to_numpy(float)))


def _on_common_times(a: pd.DataFrame, b: pd.DataFrame, names) -> tuple[np.ndarray, dict, dict]:
    """Samples of a inside b's span, and b's values and σ interpolated there."""
    ta, tb = _times(a), _times(b)
    inside = (ta >= tb[0] - TIME_TOLERANCE_S) & (ta <= tb[-1] + TIME_TOLERANCE_S)
    if not np.any(inside):
        raise PhasefusionError(f"{names[0]} and {names[1]}", "the two solutions have no time in common")
    t = np.clip(ta[inside], tb[0], tb[-1])
    cols = list(QUANTITY_COLUMNS) + [f"sd_{c}" for c in QUANTITY_COLUMNS]
    va = {c: a[c].to_numpy(float)[inside] for c in cols}
    vb = {c: np.interp(t, tb, b[c].to_numpy(float)) for c in cols}
    return t, va, vb


def differences(a: pd.DataFrame, b: pd.DataFrame, names=("a", "b")) -> dict:
    """Per column: rms and max of a − b, and of (a − b) over the combined σ √(σ_a² + σ_b²).

    The combined σ is the spread of a − b when the two errors are independent. When one estimator
    uses all the other's data and more (smoother against filter), the difference's variance is
    σ_a² − σ_b² instead (the better estimate's error is orthogonal to the difference), so the
    normalised figures then come out below one for a consistent pair.

    b is interpolated linearly to a's samples inside b's span.
    """
    t, va, vb = _on_common_times(a, b, names)
    columns = {}
    for c in QUANTITY_COLUMNS:
        d = va[c] - vb[c]
        combined = np.sqrt(va[f"sd_{c}"] ** 2 + vb[f"sd_{c}"] ** 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(combined > 0, d / combined, 0.0)
        columns[c] = {"rms": float(np.sqrt(np.mean(d**2))), "max": float(np.max(np.abs(d))),
                      "rms_over_combined_sd": float(np.sqrt(np.mean(z**2))),
                      "max_over_combined_sd": float(np.max(np.abs(z)))}
    return {"a": names[0], "b": names[1], "samples": int(t.size), "columns": columns}


def sd_summary(solution: pd.DataFrame) -> dict:
    """Median and 95th percentile of each ``sd_<column>``."""
    return {f"sd_{c}": {"median": float(np.median(solution[f"sd_{c}"])),
                        "p95": float(np.percentile(solution[f"sd_{c}"], SD_PERCENTILE))}
            for c in QUANTITY_COLUMNS}


def status_counts(solution: pd.DataFrame) -> dict:
    """Samples per status word (all four words, zeros included)."""
    status = solution["status"].astype(str).to_numpy()
    return {word: int(np.sum(status == word)) for word in STATUS_VALUES}


def without_truth(solutions: dict[str, pd.DataFrame]) -> dict:
    """What can be said without truth: estimators against each other, and each one's σ and status.

    Args:
        solutions: estimator name → solution table, e.g. {"filter": ..., "batch": ..., "isam2": ...}.

    Returns:
        {"differences": {"<a>-<b>": differences(a, b) for every pair in the given order},
        "sd": {name: sd_summary}, "status": {name: status_counts}, "u95_speed_kmh": {name: ...}}.
    """
    names = list(solutions)
    return {
        "differences": {f"{a}-{b}": differences(solutions[a], solutions[b], (a, b))
                        for a, b in itertools.combinations(names, 2)},
        "sd": {name: sd_summary(table) for name, table in solutions.items()},
        "status": {name: status_counts(table) for name, table in solutions.items()},
        "u95_speed_kmh": {name: u95_speed_kmh(table) for name, table in solutions.items()},
    }


def _spread(values) -> dict:
    values = np.asarray(values, float)
    return {"median": float(np.median(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def _nees_across_runs(blocks: list[dict]) -> dict:
    """The mean of the runs' NEES means, and its band.

    Each run's mean is m χ²(dof_r)/dof_r (variance 2m²/dof_r); their average has variance
    (2m²/N²) Σ 1/dof_r, matched by m χ²(D)/D with D = N² / Σ 1/dof_r (= N·dof for equal runs).
    """
    N = len(blocks)
    m = blocks[0]["dim"]
    dof = N**2 / sum(1.0 / b["dof"] for b in blocks)
    lower, upper = nees_band(m, dof)
    inside = sum(b["lower"] <= b["mean"] <= b["upper"] for b in blocks)
    return {"mean": float(np.mean([b["mean"] for b in blocks])), "lower": lower, "upper": upper, "dof": float(dof),
            "dim": m, "runs": N, "runs_inside_own_band": int(inside)}


def summarise(per_run: list[dict]) -> dict:
    """Across runs (Monte Carlo): the spread of RMS and coverage, and the NEES mean with its band for N runs.

    Args:
        per_run: one item per run, {"estimators": {name: against_truth(...)}, ...} (other keys ignored).

    Returns:
        {"runs": N, "estimators": {name: {"runs": n, "columns": {col: {"rms": {median, min, max},
        "coverage_k2": {median, min, max}}}, "nees": {block: {"mean", "lower", "upper", "dof", "dim",
        "runs", "runs_inside_own_band"}}, "u95_speed_kmh": {median, min, max}}}}.
    """
    if not per_run:
        raise ValueError("summarise needs at least one run")
    names = list(dict.fromkeys(name for run in per_run for name in run["estimators"]))
    estimators = {}
    for name in names:
        runs = [run["estimators"][name] for run in per_run if name in run["estimators"]]
        estimators[name] = {
            "runs": len(runs),
            "columns": {c: {metric: _spread([r["columns"][c][metric] for r in runs])
                            for metric in ("rms", "coverage_k2")}
                        for c in runs[0]["columns"]},
            "nees": {block: _nees_across_runs([r["nees"][block] for r in runs]) for block in runs[0]["nees"]},
            "u95_speed_kmh": _spread([r["u95_speed_kmh"] for r in runs]),
        }
    return {"runs": len(per_run), "estimators": estimators}
