"""Figures of a Monte Carlo: coverage and RMS across the runs per estimator, and the NEES histogram.

Inputs are the per-seed result dicts of ``phasefusion.eval.montecarlo.run_seed`` and the verdicts of
``phasefusion.eval.montecarlo.checks``; each figure is written atomically as a PNG in the Monte Carlo folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phasefusion.atomic import atomic_path

COVERAGE_PNG, RMS_PNG, NEES_PNG = "coverage.png", "rms.png", "nees.png"
NOMINAL_COVERAGE = 0.95  # k = 2
RMS_UNITS = {"e_m": ("mm", 1e3), "n_m": ("mm", 1e3), "u_m": ("mm", 1e3), "ve_mps": ("mm/s", 1e3),
             "vn_mps": ("mm/s", 1e3), "vu_mps": ("mm/s", 1e3), "speed_kmh": ("km/h", 1.0)}


def _estimators(per_run: list[dict]) -> list[str]:
    return list(dict.fromkeys(name for run in per_run for name in run["estimators"]))


def _per_run(per_run: list[dict], name: str, get) -> np.ndarray:
    return np.array([get(run["estimators"][name]) for run in per_run if name in run["estimators"]], float)


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


def _coverage_figure(plt, per_run, verdicts, columns):
    names = _estimators(per_run)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.8 * len(names)), squeeze=False, sharex=True)
    for ax, name in zip(axes[:, 0], names):
        shares = [100 * _per_run(per_run, name, lambda m, c=c: m["columns"][c]["coverage_k2"]) for c in columns]
        ax.boxplot(shares, showfliers=True)
        band = verdicts[name]["coverage_k2"]["band"]
        ax.axhspan(100 * band[0], 100 * band[1], color="tab:green", alpha=0.15, label="pooled band")
        ax.axhline(100 * NOMINAL_COVERAGE, color="tab:green", lw=1)
        pooled = [100 * verdicts[name]["coverage_k2"]["columns"][c]["pooled"] for c in columns]
        ax.plot(np.arange(1, len(columns) + 1), pooled, "D", color="tab:red", label="pooled over runs")
        ax.set_ylabel(f"{name}\nk=2 coverage (%)")
        ax.legend(loc="lower left", fontsize=8)
    axes[-1, 0].set_xticks(np.arange(1, len(columns) + 1), columns)
    axes[0, 0].set_title(f"Share of samples with |error| ≤ 2σ, per run ({len(per_run)} runs)")
    fig.tight_layout()
    return fig


def _rms_figure(plt, per_run, columns):
    names = _estimators(per_run)
    fig, axes = plt.subplots(1, len(columns), figsize=(2.2 * len(columns), 3.6), squeeze=False)
    for ax, column in zip(axes[0], columns):
        unit, scale = RMS_UNITS[column]
        ax.boxplot([scale * _per_run(per_run, n, lambda m: m["columns"][column]["rms"]) for n in names])
        ax.set_xticks(np.arange(1, len(names) + 1), names, rotation=30)
        ax.set_title(column, fontsize=9)
        ax.set_ylabel(f"RMS error ({unit})", fontsize=8)
    fig.suptitle(f"RMS error per run ({len(per_run)} runs)")
    fig.tight_layout()
    return fig


def _nees_figure(plt, per_run, verdicts):
    names = _estimators(per_run)
    blocks = list(verdicts[names[0]]["nees"]["blocks"])
    fig, axes = plt.subplots(1, len(blocks), figsize=(5.5 * len(blocks), 3.8), squeeze=False)
    for ax, block in zip(axes[0], blocks):
        means = {n: _per_run(per_run, n, lambda m: m["nees"][block]["mean"]) for n in names}
        edges = np.histogram_bin_edges(np.concatenate(list(means.values())), bins=20)
        for k, name in enumerate(names):
            color = f"C{k}"
            ax.hist(means[name], bins=edges, histtype="step", lw=1.5, color=color, label=f"{name}: per run")
            across = verdicts[name]["nees"]["blocks"][block]
            ax.axvline(across["mean"], color=color, ls="--", label=f"{name}: mean {across['mean']:.2f}")
            ax.axvspan(across["lower"], across["upper"], color=color, alpha=0.12)
        lower = np.median(_per_run(per_run, names[0], lambda m: m["nees"][block]["lower"]))
        upper = np.median(_per_run(per_run, names[0], lambda m: m["nees"][block]["upper"]))
        ax.axvline(lower, color="k", lw=0.8, ls=":", label="one run's χ² band (median)")
        ax.axvline(upper, color="k", lw=0.8, ls=":")
        ax.set_xlabel(f"{block} NEES, mean over a run (diagonal, 3 dof expected)")
        ax.set_ylabel("runs")
        ax.set_title(f"{block}: shaded, the χ² band of the mean over the runs", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def write_plots(per_run: list[dict], verdicts: dict, folder: str | Path) -> list[Path]:
    """coverage.png, rms.png and nees.png in ``folder``; returns their paths.

    Args:
        per_run: the seeds' result dicts ({"estimators": {name: against_truth(...)}, ...}).
        verdicts: ``phasefusion.eval.montecarlo_summary.checks(per_run)`` (pooled coverage, NEES band per estimator).
        folder: where to write.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    columns = list(next(iter(verdicts.values()))["coverage_k2"]["columns"])
    written = []
    for figure, name in ((_coverage_figure(plt, per_run, verdicts, columns), COVERAGE_PNG),
                         (_rms_figure(plt, per_run, columns), RMS_PNG),
                         (_nees_figure(plt, per_run, verdicts), NEES_PNG)):
        written.append(_save(figure, folder / name))
        plt.close(figure)
    return written
