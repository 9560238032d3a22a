"""The Monte Carlo's verdicts and summary files: pooled k=2 coverage and the N-run NEES band per
estimator, ``summary.json``, ``summary.csv`` and the plots (``phasefusion.eval.montecarlo_plots``)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from phasefusion.atomic import atomic_path
from phasefusion.eval.metrics import REGIMES, summarise
from phasefusion.eval.montecarlo_plots import write_plots
# the pooled k=2 coverage's band; importable from here and from phasefusion.eval.montecarlo
from phasefusion.rules import COVERAGE_BAND

SUMMARY_FORMAT = "phasefusion-montecarlo-summary/1"
SUMMARY_JSON, SUMMARY_CSV = "summary.json", "summary.csv"
CHECKED_COLUMNS = ("e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps", "speed_kmh")


def checks(per_run: list[dict]) -> dict:
    """Per estimator: is the pooled k=2 coverage of each checked column in ``COVERAGE_BAND``, and the
    mean NEES of each block across the runs inside its χ² band (``phasefusion.eval.metrics.summarise``)?

    Beside the verdicts, ``coverage_k2["regimes"]`` pools the same columns over the samples standing
    and moving (``phasefusion.eval.metrics.REGIMES``): where a pooled coverage misses, which of the two it comes
    from. They are figures, not checks: a short run stands for seconds, far from a band's worth of samples.
    """
    summary = summarise(per_run)["estimators"]
    verdicts = {}
    for name, across in summary.items():
        scored = [run["estimators"][name] for run in per_run if name in run["estimators"]]
        samples = sum(r["samples"] for r in scored)
        coverage = {}
        for column in CHECKED_COLUMNS:
            pooled = sum(r["columns"][column]["coverage_k2"] * r["samples"] for r in scored) / samples
            coverage[column] = {"pooled": pooled, "pass": COVERAGE_BAND[0] <= pooled <= COVERAGE_BAND[1]}
        nees = {block: {"mean": b["mean"], "lower": b["lower"], "upper": b["upper"], "dof": b["dof"],
                        "pass": b["lower"] <= b["mean"] <= b["upper"]} for block, b in across["nees"].items()}
        coverage_ok = all(c["pass"] for c in coverage.values())
        regimes = _pooled_regimes(scored)
        nees_ok = all(b["pass"] for b in nees.values())
        verdicts[name] = {"coverage_k2": {"band": list(COVERAGE_BAND), "samples": samples, "columns": coverage,
                                          "regimes": regimes, "pass": coverage_ok},
                          "nees": {"blocks": nees, "pass": nees_ok}, "pass": coverage_ok and nees_ok}
    return verdicts


def _pooled_regimes(scored: list[dict]) -> dict:
    """{regime: {"samples", "columns": {column: pooled coverage}}} over the runs' samples of each regime
    (runs scored before regimes were recorded have none and are left out)."""
    pooled = {}
    for regime in REGIMES:
        parts = [r["regimes"][regime] for r in scored if r.get("regimes", {}).get(regime, {}).get("samples")]
        samples = sum(p["samples"] for p in parts)
        pooled[regime] = {"samples": samples, "columns": {
            column: sum(p["columns"][column]["coverage_k2"] * p["samples"] for p in parts) / samples
            for column in CHECKED_COLUMNS} if samples else {}}
    return pooled


def _csv_rows(metrics: dict, verdicts: dict) -> list[dict]:
    rows = []
    for name, across in metrics["estimators"].items():
        row = dict.fromkeys(("lower", "upper", "pass"))
        for column, figures in across["columns"].items():
            checked = verdicts[name]["coverage_k2"]["columns"].get(column)
            if checked is not None:
                rows.append(dict(row, estimator=name, quantity=column, statistic="coverage_k2_pooled",
                                 value=checked["pooled"], lower=COVERAGE_BAND[0], upper=COVERAGE_BAND[1],
                                 **{"pass": checked["pass"]}))
                for regime, pooled in verdicts[name]["coverage_k2"]["regimes"].items():
                    if column in pooled["columns"]:
                        rows.append(dict(row, estimator=name, quantity=column,
                                         statistic=f"coverage_k2_pooled_{regime}", value=pooled["columns"][column]))
            for metric, spread in figures.items():
                for statistic, value in spread.items():
                    rows.append(dict(row, estimator=name, quantity=column, statistic=f"{metric}_{statistic}",
                                     value=value))
        for block, b in verdicts[name]["nees"]["blocks"].items():
            rows.append(dict(estimator=name, quantity=block, statistic="nees_mean", value=b["mean"],
                             lower=b["lower"], upper=b["upper"], **{"pass": b["pass"]}))
        for statistic, value in across["u95_speed_kmh"].items():
            rows.append(dict(row, estimator=name, quantity="speed_kmh", statistic=f"u95_{statistic}", value=value))
    return rows


def write_summary(out: Path, identity: dict, runs: int, done: dict, failed: dict, execution: dict) -> dict:
    """summary.json, summary.csv and the plots from the finished seeds' results; returns the summary."""
    per_run = [done[seed] for seed in sorted(done)]
    finished_here = execution["submitted"] - len(failed)
    if execution["submitted"] and execution["wall_s"] > 0:
        execution["runs_per_minute"] = 60.0 * finished_here / execution["wall_s"]
    summary = {"format": SUMMARY_FORMAT, **identity, "runs": runs, "completed": len(per_run),
               "failed": {str(seed): error for seed, error in sorted(failed.items())}, "execution": execution}
    if per_run:
        stages = sorted({stage for r in per_run for stage in r["timings_s"]})
        summary["timings_s"] = {s: sum(r["timings_s"].get(s, 0.0) for r in per_run) / len(per_run) for s in stages}
        summary["metrics"] = summarise(per_run)
        summary["checks"] = checks(per_run)
        summary["pass"] = not failed and all(v["pass"] for v in summary["checks"].values())
        summary["plots"] = [p.name for p in write_plots(per_run, summary["checks"], out)]
        with atomic_path(out / SUMMARY_CSV) as tmp:
            pd.DataFrame(_csv_rows(summary["metrics"], summary["checks"]),
                         columns=["estimator", "quantity", "statistic", "value", "lower", "upper", "pass"]
                         ).to_csv(tmp, index=False)
    else:
        summary["pass"] = False
    with atomic_path(out / SUMMARY_JSON) as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary
