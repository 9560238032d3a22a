"""Horizontal accuracy against RTKLIB's rnx2rtkp on the same simulated files, per scenario and seed.

Run by hand: ``python bench/rtklib.py [--scenarios realistic wltc lane-change] [--seeds 1 2 3]
[--duration S] [--without multipath,...]`` (``--without`` as ``phasefusion simulate``'s). Per
run: rnx2rtkp kinematic, L1+L2, fix-and-hold, 10° mask, ENU baseline (``-p 2 -f 2 -h -m 10 -a``),
every epoch it solves; the filter and the batch smoother, each run tuned on itself, over every
1 kHz sample from the first GNSS epoch on. Prints each one's horizontal RMS against the truth,
the share of RTKLIB's epochs fixed, and the ratios to RTKLIB's (issue 17 asks ≤ 1 for every
estimator and ≤ 0.7 for the smoother); at the end the median ratios per scenario. Needs the
Debian package rtklib.
"""

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from phasefusion.eval.metrics import truth_at
from phasefusion.gnss.preprocess import preprocess
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.problem import estimation_problem
from phasefusion.run import load_run, tomllib
from phasefusion.sim.simulate import SimulationOptions, effects_from_list, simulate
from phasefusion.smoother.solve import smooth_run
from phasefusion.tuning import identify_run

SECONDS_PER_WEEK = 604_800.0
RTKLIB_OPTIONS = ("-p", "2", "-f", "2", "-h", "-m", "10", "-d", "6", "-a")


def rtklib_horizontal(folder: Path, meta: dict, truth) -> tuple[float, float]:
    """(horizontal RMS m over every epoch rnx2rtkp solves, share of them fixed)."""
    run = tomllib.loads((folder / "run.toml").read_text())
    out = folder / "rtk.pos"
    subprocess.run(["rnx2rtkp", *RTKLIB_OPTIONS, "-r", *map(str, run["reference"]["position_ecef_m"]),
                    "-o", str(out), str(folder / "rover.obs"), str(folder / "base.obs"), str(folder / "brdc.nav")],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    solution = np.loadtxt(out, comments="%", ndmin=2)
    tow0 = meta["t0_gps_s"] % SECONDS_PER_WEEK  # RTKLIB stamps the rover's true time, as GPS time of week
    t = meta["t0_gps_s"] + solution[:, 1] - tow0
    t_truth = truth.gps_time_s.to_numpy()
    inside = (t >= t_truth[0]) & (t <= t_truth[-1])  # the true times of the first and last tags may fall outside
    solution, t = solution[inside], t[inside]
    expected = truth_at(truth, t)
    error = solution[:, 2:4] - expected[["e_m", "n_m"]].to_numpy()
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1)))), float(np.mean(solution[:, 5] == 1))


def horizontal_rms(solution, truth) -> float:
    """Over the samples from the first GNSS epoch on, the span RTKLIB solves: before it the filter
    has only its prior (status "init", σ of metres), which no epoch-wise solver reports."""
    solution = solution[solution.status.astype(str) != "init"]
    expected = truth_at(truth, solution.gps_time_s.to_numpy())
    error = solution[["e_m", "n_m"]].to_numpy() - expected[["e_m", "n_m"]].to_numpy()
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def one_run(scenario: str, seed: int, duration_s, without=()) -> dict:
    with tempfile.TemporaryDirectory(prefix=f"rtklib-{scenario}-{seed}-") as scratch:
        folder = Path(scratch)
        options = SimulationOptions(duration_s=duration_s, without=without)
        simulated = simulate(scenario, seed, folder, options, progress=False)
        meta = json.loads((folder / "meta.json").read_text())
        run = load_run(simulated.run_toml)
        rtk, fixed = rtklib_horizontal(folder, meta, run.truth)
        pre = preprocess(run)
        problem = estimation_problem(run, pre)
        model = identify_run(run, pre, problem).apply(run.model)
        ours = {"filter": horizontal_rms(filter_run(run, model, pre=pre, problem=problem).solution, run.truth),
                "batch": horizontal_rms(smooth_run(run, model, pre=pre, problem=problem).solution, run.truth)}
    return {"scenario": scenario, "seed": seed, "rtklib": rtk, "rtklib_fixed": fixed, **ours}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["realistic", "wltc", "lane-change"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--duration", type=float, help="seconds per run (default: the scenario's own)")
    parser.add_argument("--without", default="", help="physics switched off, comma-separated (simulate's --without)")
    args = parser.parse_args(argv)
    without = effects_from_list(args.without)
    if shutil.which("rnx2rtkp") is None:
        print("bench/rtklib.py: rnx2rtkp not found (apt-get install rtklib)", file=sys.stderr)
        return 2
    rows = []
    print(f"{'scenario':<12} {'seed':>4} {'RTKLIB mm':>10} {'fixed':>6} {'filter mm':>10} {'batch mm':>9} "
          f"{'filter/RTK':>10} {'batch/RTK':>9}")
    for scenario in args.scenarios:
        for seed in tqdm(args.seeds, desc=scenario, leave=False):
            r = one_run(scenario, seed, args.duration, without)
            rows.append(r)
            tqdm.write(f"{scenario:<12} {seed:>4} {1e3 * r['rtklib']:>10.2f} {r['rtklib_fixed']:>6.2f} "
                       f"{1e3 * r['filter']:>10.2f} {1e3 * r['batch']:>9.2f} {r['filter'] / r['rtklib']:>10.2f} "
                       f"{r['batch'] / r['rtklib']:>9.2f}")
    for scenario in args.scenarios:
        mine = [r for r in rows if r["scenario"] == scenario]
        print(f"{scenario:<12} median ratio filter/RTKLIB {np.median([r['filter'] / r['rtklib'] for r in mine]):.2f} "
              f"(≤ 1 asked), batch/RTKLIB {np.median([r['batch'] / r['rtklib'] for r in mine]):.2f} (≤ 0.7 asked)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
