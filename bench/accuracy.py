"""Accuracy and uncertainty of the filter, its RTS pass and the batch smoother on simulated drives.

Run by hand: ``python bench/accuracy.py [--scenarios paper city ...] [--seeds 1 2 3] [--duration S]
[--tune] [--no-smoother]``. Prints per scenario, seed and estimator: horizontal position RMS, speed
RMS, k=2 coverage of e, n, speed, and the speed's expanded uncertainty U95 (k=2, median over the
run) next to the paper's ±0.2 km/h; and whether the smoother's U95 is below the filter's. Each
coverage comes with the band an honest estimator's would fall in on that run (``phasefusion.eval.metrics.
coverage_band``: a smoother's position error stays put for seconds, so a 300 s run holds a few dozen
independent samples of it); at the end, per scenario and estimator, the coverage pooled over the
seeds (samples weighted alike) with the band of its n_eff, N² / Σ nᵢ²/n_effᵢ.
"""

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from phasefusion.eval.metrics import against_truth, coverage_band
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run
from phasefusion.sim.simulate import SimulationOptions, simulate
from phasefusion.tuning import identify_run
from phasefusion.smoother.solve import smooth_run


def evaluate(solution: pd.DataFrame, truth: pd.DataFrame, settle_s: float = 0.0) -> dict:
    """The figures printed, from ``phasefusion.eval.metrics.against_truth``, without the first ``settle_s`` seconds."""
    metrics = against_truth(solution[solution.gps_time_s >= solution.gps_time_s.iloc[0] + settle_s], truth)
    c = metrics["columns"]
    return {
        "horizontal_rms_m": float(np.hypot(c["e_m"]["rms"], c["n_m"]["rms"])),
        "speed_rms_kmh": c["speed_kmh"]["rms"],
        "coverage_e": c["e_m"]["coverage_k2"], "coverage_n": c["n_m"]["coverage_k2"],
        "coverage_speed": c["speed_kmh"]["coverage_k2"], "u95_speed_kmh": metrics["u95_speed_kmh"],
        "samples": metrics["samples"],
        **{f"n_eff_{k}": c[col]["coverage_k2_n_eff"] for k, col in (("e", "e_m"), ("n", "n_m"), ("speed", "speed_kmh"))},
    }


def _with_band(coverage: float, n_eff: float) -> str:
    low, high = coverage_band(n_eff)
    return f"{coverage:.3f} [{low:.2f}, {high:.2f}]"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["paper"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--duration", type=float, help="seconds (default: each scenario's own)")
    parser.add_argument("--tune", action="store_true", help="estimate with the parameters `tune` identifies")
    parser.add_argument("--no-smoother", action="store_true", help="leave the GTSAM batch smoother out")
    parser.add_argument("--settle", type=float, default=0.0, metavar="S",
                        help="leave the first S seconds out of the figures (the vague prior converging) [0]")
    args = parser.parse_args()
    pooled = {}
    for scenario in args.scenarios:
        for seed in args.seeds:
            for name, figures in _one(scenario, seed, args).items():
                pooled.setdefault((scenario, name), []).append(figures)
    print("pooled over seeds " + " ".join(map(str, args.seeds)) + ": k=2 coverage [band of an honest estimator]")
    for (scenario, name), runs in pooled.items():
        weights = np.array([f["samples"] for f in runs], float)
        parts = []
        for k in ("e", "n", "speed"):
            coverage = float(np.average([f[f"coverage_{k}"] for f in runs], weights=weights))
            # the samples-weighted mean's variance p(1-p) Σ nᵢ²/n_effᵢ / N²: its n_eff is N² / Σ nᵢ²/n_effᵢ
            n_eff = weights.sum() ** 2 / sum(w**2 / f[f"n_eff_{k}"] for w, f in zip(weights, runs))
            parts.append(f"{k} {_with_band(coverage, n_eff)}")
        print(f"{scenario} {name:<6}: " + ", ".join(parts), flush=True)


def _one(scenario, seed, args):
    with tempfile.TemporaryDirectory() as tmp:
        result = simulate(scenario, seed, Path(tmp) / "run", SimulationOptions(duration_s=args.duration),
                          progress=False)
        run = load_run(result.run_toml)
        pre = preprocess(run)
        model = run.model
        if args.tune:
            model = identify_run(run, pre).apply(model)
        truth = pd.read_parquet(Path(tmp) / "run" / "truth.parquet")
        solutions = {"filter": filter_run(run, model, pre=pre).solution,
                     "RTS": filter_run(run, model, smooth_rts=True, pre=pre).solution}
        if not args.no_smoother:
            solutions["batch"] = smooth_run(run, model, pre=pre).solution
        u95, per_estimator = {}, {}
        for name, solution in solutions.items():
            figures = evaluate(solution, truth, args.settle)
            u95[name] = figures["u95_speed_kmh"]
            print(f"{scenario} seed {seed} {name:<6}: horizontal RMS {1e3 * figures['horizontal_rms_m']:.2f} mm, "
                  f"speed RMS {figures['speed_rms_kmh']:.4f} km/h, k=2 coverage "
                  f"e {_with_band(figures['coverage_e'], figures['n_eff_e'])} "
                  f"n {_with_band(figures['coverage_n'], figures['n_eff_n'])} "
                  f"speed {_with_band(figures['coverage_speed'], figures['n_eff_speed'])}, "
                  f"U95(speed) {figures['u95_speed_kmh']:.4f} km/h (paper ±0.2)", flush=True)
            per_estimator[name] = figures
        if "batch" in u95:
            print(f"{scenario} seed {seed}: smoother U95 {u95['batch']:.4f} < filter U95 {u95['filter']:.4f} km/h: "
                  f"{u95['batch'] < u95['filter']}", flush=True)
    return per_estimator

if __name__ == "__main__":
    main()
