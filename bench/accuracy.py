"""Accuracy and uncertainty of the filter, its RTS pass and the batch smoother on simulated drives.

Run by hand: ``python bench/accuracy.py [--scenarios paper city ...] [--seeds 1 2 3] [--duration S]
[--tune] [--no-smoother]``. Prints per scenario, seed and estimator: horizontal position RMS, speed
RMS, k=2 coverage of e, n, speed, and the speed's expanded uncertainty U95 (k=2, median over the
run) next to the paper's ±0.2 km/h; and whether the smoother's U95 is below the filter's.
"""

import argparse
import sys
import tempfile
from pathlib import Path

# bench/smoother.py is named like the package this measures: keep this folder off the import path
sys.path = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from eval.metrics import against_truth  # noqa: E402
from kalman_baseline.solve import filter_run  # noqa: E402
from phasefusion.gnss.preprocess import preprocess  # noqa: E402
from phasefusion.run import load_run  # noqa: E402
from phasefusion.sim.simulate import SimulationOptions, simulate  # noqa: E402
from phasefusion.tuning import identify_run  # noqa: E402
from smoother.solve import smooth_run  # noqa: E402


def evaluate(solution: pd.DataFrame, truth: pd.DataFrame, settle_s: float = 0.0) -> dict:
    """The figures printed, from ``eval.metrics.against_truth``, without the first ``settle_s`` seconds."""
    metrics = against_truth(solution[solution.gps_time_s >= solution.gps_time_s.iloc[0] + settle_s], truth)
    c = metrics["columns"]
    return {
        "horizontal_rms_m": float(np.hypot(c["e_m"]["rms"], c["n_m"]["rms"])),
        "speed_rms_kmh": c["speed_kmh"]["rms"],
        "coverage_e": c["e_m"]["coverage_k2"], "coverage_n": c["n_m"]["coverage_k2"],
        "coverage_speed": c["speed_kmh"]["coverage_k2"], "u95_speed_kmh": metrics["u95_speed_kmh"],
    }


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
    for scenario in args.scenarios:
        for seed in args.seeds:
            _one(scenario, seed, args)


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
        u95 = {}
        for name, solution in solutions.items():
            figures = evaluate(solution, truth, args.settle)
            u95[name] = figures["u95_speed_kmh"]
            print(f"{scenario} seed {seed} {name:<6}: horizontal RMS {1e3 * figures['horizontal_rms_m']:.1f} mm, "
                  f"speed RMS {figures['speed_rms_kmh']:.3f} km/h, k=2 coverage e {figures['coverage_e']:.3f} "
                  f"n {figures['coverage_n']:.3f} speed {figures['coverage_speed']:.3f}, "
                  f"U95(speed) {figures['u95_speed_kmh']:.3f} km/h (paper ±0.2)", flush=True)
        if "batch" in u95:
            print(f"{scenario} seed {seed}: smoother U95 {u95['batch']:.3f} < filter U95 {u95['filter']:.3f} km/h: "
                  f"{u95['batch'] < u95['filter']}", flush=True)

if __name__ == "__main__":
    main()
