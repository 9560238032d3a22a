"""``phasefusion compare``: filter, batch smoother and iSAM2 on one run, their metrics, figures and report.

One preprocessing feeds every estimator (the same measurements, the same ``StateModel``). Solution
files can stand in for any estimator. Against the run's [truth] when it has one, else the
estimators against each other. Everything lands in one folder, each file written atomically:
``metrics.json``, ``metrics.csv``, the PNG figures and ``report.html``.
"""

from __future__ import annotations

import json
import re
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from phasefusion.atomic import atomic_path
from phasefusion.errors import PhasefusionError, PhasefusionWarning
from phasefusion.gnss.preprocess import Preprocessed, accelerometer_mode, preprocess
from phasefusion.kalman_baseline.solve import filter_run, u95_context
from phasefusion.model import StateModel
from phasefusion.problem import EstimationProblem, estimation_problem
from phasefusion.run import Run, load_run, read_model_file
from phasefusion.smoother.solve import smooth_run
from phasefusion.tables import QUANTITY_COLUMNS, read_table, write_table
from phasefusion.tuning import identify_run

from . import figures as F
from .metrics import against_truth, sd_summary, u95_speed_kmh, without_truth
from .report import write_report

ESTIMATORS = ("filter", "batch", "isam2")
_NAME = re.compile(r"^[A-Za-z0-9_]+$")
CSV_FIELDS = ("rms", "max", "bias", "coverage_k2", "median_sd", "sd_p95")


def parse_solutions(items) -> dict[str, Path]:
    """``["filter=a.parquet", "batch=b.csv"]`` → {"filter": Path("a.parquet"), ...}."""
    solutions = {}
    for item in items or ():
        name, sep, file = item.partition("=")
        if not sep or not _NAME.match(name) or not file:
            raise PhasefusionError(item, "a solution is given as NAME=FILE, e.g. filter=filtered.parquet")
        if name in solutions:
            raise PhasefusionError(item, f"solution {name!r} given twice")
        solutions[name] = Path(file)
    return solutions


def _model(run: Run, model) -> StateModel:
    if model is None:
        return run.model
    if isinstance(model, StateModel):
        return model
    return read_model_file(model, base=run.model, accelerometer=accelerometer_mode(run))


def estimate(name: str, run: Run, model: StateModel, pre: Preprocessed, problem: EstimationProblem) -> pd.DataFrame:
    """The solution table of one estimator of ``ESTIMATORS`` ("filter", "batch" or "isam2") on a
    preprocessed run and its estimation problem (built once for all of them)."""
    if name == "filter":
        return filter_run(run, model, pre=pre, problem=problem).solution
    return smooth_run(run, model, solver=name, pre=pre, problem=problem).solution


def _tuning(run: Run, pre: Preprocessed, problem: EstimationProblem):
    """The noise identification of ``phasefusion tune`` for the Fig. 1 analogue, or None without one."""
    if run.accel is None:
        return None
    try:
        return identify_run(run, pre, problem)
    except (ValueError, RuntimeError, np.linalg.LinAlgError) as exc:  # too short a run for the fits
        warnings.warn(f"{run.path}: no structure-function figure, the identification failed ({exc})",
                      PhasefusionWarning, stacklevel=3)
        return None


def _figures(out: Path, solutions: dict, truth, pre: Preprocessed, tuning) -> list[tuple[Path, str]]:
    first = next(iter(solutions.values()))
    rate_hz = 1.0 / float(np.median(np.diff(first.gps_time_s.to_numpy())))
    k = F.stride(len(first))
    decimated = ("every sample drawn" if k == 1 else f"series decimated for plotting to one sample in {k} "
                 f"({F.shown_rate_hz(first):.3g} Hz of the {rate_hz:.4g} Hz solution)")
    against = "errors against the truth" if truth is not None else "deviations from the batch smoother"
    made = [(F.position_speed(solutions, out / "fig2_position_speed.png", truth),
             f"Fig. 2 analogue: east, north and speed of each estimator over time (left) and their {against} "
             f"with each estimator's ±2σ band (right; positions in cm); {decimated}."),
            (F.speed_uncertainty(solutions, out / "fig3_speed_uncertainty.png", truth),
             "Fig. 3 analogue: the expanded uncertainty of speed (2σ, k = 2) of each estimator over time beside the "
             f"paper's ±0.2 km/h (top; {decimated}); below, a 100 ms section at the steepest change of speed, "
             "every sample, with k = 2 error bars.")]
    if truth is not None:
        made.append((F.error_over_sigma(solutions, truth, out / "error_over_sigma.png"),
                     "Normalised errors error/σ of every sample, per quantity and estimator, against the N(0, 1) "
                     f"density; values beyond ±{F.Z_CLIP:g} drawn in the outermost bins. Narrower than N(0, 1): "
                     "σ too large; wider: σ too small."))
    made.append((F.slips_and_fixes(pre, out / "slips_fixes.png"),
                 "Slips and fixes from the preprocessing: per satellite, epochs with fixed (green) or float (grey) "
                 "ambiguities and the slips found (red ×, L1/L2 cycles of the single difference); below, satellites "
                 "and fixed satellites per epoch, epochs without a fix shaded."))
    if tuning is not None:
        made.append((F.structure_function(tuning, out),
                     "Fig. 1 analogue: structure functions Q̂(τ) (eq. 14) of the GNSS-only acceleration (E, N, U) with "
                     "their random-walk fits (α) and of the accelerometers rotated to E/N (shown, not fitted), and "
                     "the Gauss–Markov fit (eq. 16), identified on this run as `phasefusion tune` does; the "
                     "estimators used the model named in the run facts."))
    sky, residuals = F.sky_plot(pre, out)
    made.append((sky, "Sky plot of the rover's satellites (elevation, azimuth); × where a slip was found."))
    made.append((residuals, "Per-satellite residuals of fixed L1 single differences against the epoch-wise "
                            "baseline, epoch mean removed."))
    return made


def _facts(run: Run, pre: Preprocessed, solutions: dict, sources: dict, seconds: dict, model_source: str,
           untuned: bool) -> dict:
    first = next(iter(solutions.values()))
    t = first.gps_time_s.to_numpy()
    facts = {
        "run": str(run.path),
        "first_gps_s": float(t[0]), "duration_s": float(t[-1] - t[0]), "samples": int(t.size),
        "solution_rate_hz": float(1.0 / np.median(np.diff(t))) if t.size > 1 else 0.0,
        "gnss_epochs": int(pre.facts.epochs), "gnss_interval_s": float(pre.facts.interval_s),
        "satellites": len(pre.facts.satellites), "slips": len(pre.slips),
        "fix_ratio": float(pre.facts.fix_ratio),
        "accelerometer_samples": 0 if run.accel is None else len(run.accel),
        "truth": run.truth is not None, "model": model_source, "model_untuned": untuned,
        "reference_position": run.reference_position_source,
    }
    for name in solutions:
        facts[f"{name}_source"] = sources[name]
        if name in seconds:
            facts[f"{name}_seconds"] = round(seconds[name], 3)
    return facts


def _estimator_metrics(table: pd.DataFrame, truth, source) -> dict:
    """Against the truth when there is one, else only what needs none; plus the 95th percentile of σ."""
    if truth is not None:
        figures = against_truth(table, truth, source=source)
    else:
        figures = {"columns": {c: {"rms": None, "max": None, "bias": None, "coverage_k2": None,
                                   "median_sd": float(np.median(table[f"sd_{c}"]))} for c in QUANTITY_COLUMNS},
                   "u95_speed_kmh": u95_speed_kmh(table), "samples": int(len(table))}
    p95 = sd_summary(table)
    for c in QUANTITY_COLUMNS:
        figures["columns"][c]["sd_p95"] = p95[f"sd_{c}"]["p95"]
    return figures


def _write_json(obj: dict, path: Path) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _write_csv(estimators: dict, path: Path) -> Path:
    rows = [dict(estimator=name, column=c, **{k: m["columns"][c].get(k) for k in CSV_FIELDS})
            for name, m in estimators.items() for c in QUANTITY_COLUMNS]
    with atomic_path(path) as tmp:
        pd.DataFrame(rows).to_csv(tmp, index=False)
    return path


def _out_folder(out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PhasefusionError(out, "exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PhasefusionError(out, f"cannot create the output folder ({exc.strerror})") from None
    return out


def _names(estimators, solutions: dict, run: Run) -> list[str]:
    names = list(dict.fromkeys(list(estimators) + list(solutions)))
    unknown = [n for n in names if n not in solutions and n not in ESTIMATORS]
    if unknown:
        raise ValueError(f"unknown estimators {unknown}: computed are {ESTIMATORS}, others need a solution file")
    if not names:
        raise PhasefusionError(run.path, "nothing to compare: no estimator can run on it and no solution file given")
    return names


def compare_run(run_toml, out_dir, solutions: dict | None = None, model=None, estimators=ESTIMATORS,
                progress: bool = True, save_solutions: bool = False, pre: Preprocessed | None = None,
                tuning=None) -> dict:
    """Run (or read) the estimators on one run; write metrics.json, metrics.csv, figures and report.html.

    Args:
        run_toml: the run file.
        out_dir: output folder (created if needed).
        solutions: estimator name → solution file, read instead of running that estimator; names
            beyond ``estimators`` are compared too.
        model: a model file (as ``tune`` writes it), a ``StateModel``, or None for the run's own.
        estimators: which of "filter", "batch", "isam2" to compare.
        progress: a progress bar over the estimators.
        save_solutions: also write each computed solution as ``solution_<name>.parquet``.
        pre, tuning: the run's preprocessing and noise identification when the caller has them
            already (the demo tunes before it compares); None: done here.

    Returns:
        What metrics.json holds: {"run": facts, "truth": bool, "estimators": {name: {"columns":
        {col: {"rms", "max", "bias", "coverage_k2", "median_sd", "sd_p95"}}, "nees", "u95_speed_kmh",
        "samples", "regimes" (standing and moving, ``phasefusion.eval.metrics.against_truth``)}}, "comparison": ``without_truth`` output, "outputs": file names in out_dir}.

    Raises:
        PhasefusionError: bad input, naming the file.
    """
    run = load_run(run_toml)
    solutions = {name: Path(path) for name, path in (solutions or {}).items()}
    names = _names(estimators, solutions, run)
    state_model = _model(run, model)
    out = _out_folder(out_dir)
    tables = {name: read_table(solutions[name]) for name in names if name in solutions}  # bad files fail first
    sources = {name: str(solutions[name]) for name in tables}
    seconds, saved = {}, []
    pre = preprocess(run) if pre is None else pre
    problem = estimation_problem(run, pre)
    to_run = [n for n in names if n not in tables]
    for name in tqdm(to_run, desc="compare", unit="estimator", disable=not (progress and to_run), leave=False):
        start = time.perf_counter()
        tables[name], sources[name] = estimate(name, run, state_model, pre, problem), "computed"
        seconds[name] = time.perf_counter() - start
        if save_solutions:
            saved.append(write_table(tables[name], out / f"solution_{name}.parquet"))
    tables = {name: tables[name] for name in names}
    model_source = "the run's" if model is None else ("given" if isinstance(model, StateModel) else str(model))
    facts = _facts(run, pre, tables, sources, seconds, model_source, state_model.untuned)
    metrics = {"run": facts, "truth": run.truth is not None,
               "estimators": {name: _estimator_metrics(table, run.truth, solutions.get(name, name))
                              for name, table in tables.items()},
               "comparison": without_truth(tables)}
    made = _figures(out, tables, run.truth, pre, _tuning(run, pre, problem) if tuning is None else tuning)
    report = write_report(out, metrics, made, facts)
    metrics["outputs"] = (["metrics.json", "metrics.csv"] + [path.name for path, _ in made] + [report.name]
                          + [path.name for path in saved])
    _write_csv(metrics["estimators"], out / "metrics.csv")
    _write_json(metrics, out / "metrics.json")
    return metrics


def headline_lines(metrics: dict) -> list[str]:
    """A few lines for the terminal: per estimator its errors, coverage, NEES and the speed's U95."""
    lines = []
    for name, m in metrics["estimators"].items():
        u95 = f"U95(speed) ±{m['u95_speed_kmh']:.3f} km/h ({u95_context(metrics['run'].get('model_untuned', False))})"
        c = m["columns"]
        if metrics["truth"]:
            nees = m["nees"]["position"]
            lines.append(
                f"{name:<8} RMS e {1e3 * c['e_m']['rms']:.1f} n {1e3 * c['n_m']['rms']:.1f} "
                f"u {1e3 * c['u_m']['rms']:.1f} mm, "
                f"speed {c['speed_kmh']['rms']:.3f} km/h; k=2 coverage e {100 * c['e_m']['coverage_k2']:.1f} "
                f"n {100 * c['n_m']['coverage_k2']:.1f} u {100 * c['u_m']['coverage_k2']:.1f} "
                f"speed {100 * c['speed_kmh']['coverage_k2']:.1f} %; NEES position {nees['mean']:.2f} "
                f"[{nees['lower']:.2f}, {nees['upper']:.2f}]; {u95}")
        else:
            lines.append(f"{name:<8} median σ e {1e3 * c['e_m']['median_sd']:.1f} n {1e3 * c['n_m']['median_sd']:.1f} "
                         f"u {1e3 * c['u_m']['median_sd']:.1f} mm, speed {c['speed_kmh']['median_sd']:.3f} km/h; {u95}")
    for key, pair in metrics["comparison"]["differences"].items():
        d = pair["columns"]
        lines.append(f"{key:<8} RMS difference e {1e3 * d['e_m']['rms']:.2f} n {1e3 * d['n_m']['rms']:.2f} mm, "
                     f"speed {d['speed_kmh']['rms']:.4f} km/h")
    return lines
