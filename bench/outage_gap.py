"""Inside a GNSS outage: how wrong the bridged road grade is, and whether the estimators' σ know it.

Run by hand: ``python bench/outage_gap.py [--seeds 13 43 1 2] [--duration S] [--no-tune]``. For each
`outage` drive (an 8 s rover outage) prints the bridge's predicted error of force and of velocity
(``accel_restore.grade_bridges``, cross-validated on the run's own road) next to the true one (the
simulated road's), then the k=2 coverage of e, n and speed inside the outage and the RMS horizontal
error there, for the filter and its RTS pass (= the batch smoother), with a_lf's interval noise
(``inputs.interval_lf_parameters``) and without it (the grade treated as known).
"""

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import integrate

from phasefusion.eval.metrics import truth_at
from phasefusion.kalman_baseline.fast_rts import rts_smooth_fast
from phasefusion.problem import estimation_problem
from phasefusion.accel_restore import STANDARD_GRAVITY_MPS2, road_grade
from phasefusion.gnss.preprocess import preprocess
from phasefusion.rules import KMH_PER_MPS
from phasefusion.run import load_run
from phasefusion.sim.simulate import SimulationOptions, simulate
from phasefusion.tuning import identify_run


def gap_figures(x, P, truth, inside):
    """(coverage e, n, speed; horizontal RMS m; RMS of the horizontal σ, m) over the samples ``inside``."""
    error = x[inside, :2] - truth[["e_m", "n_m"]].to_numpy()[inside]
    sd = np.sqrt(P[inside, :2])
    v = x[inside, 3:5]
    speed = np.hypot(v[:, 0], v[:, 1])
    speed_error = speed - truth.speed_kmh.to_numpy()[inside] / KMH_PER_MPS
    # the speed's variance from the velocity block: (v/|v|)ᵀ Σ_v (v/|v|), with cov(v_e, v_n) in column 12
    u = v / np.maximum(speed, 1e-9)[:, None]
    speed_var = u[:, 0] ** 2 * P[inside, 3] + u[:, 1] ** 2 * P[inside, 4] + 2 * u[:, 0] * u[:, 1] * P[inside, 12]
    cover = np.mean(np.abs(error) <= 2 * sd, axis=0)
    return (*cover, float(np.mean(np.abs(speed_error) <= 2 * np.sqrt(speed_var))),
            float(np.sqrt(np.mean(np.sum(error**2, axis=1)))), float(np.sqrt(np.mean(np.sum(sd**2, axis=1)))))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[13, 43, 1, 2])
    parser.add_argument("--duration", type=float, default=None, help="s (default: 40 s for seed 13, 60 s for "
                                                                     "43, the scenario's 300 s otherwise)")
    parser.add_argument("--no-tune", action="store_true", help="the run file's model instead of tune's")
    args = parser.parse_args()
    default_duration = {13: 40.0, 43: 60.0}
    print("seed  bridge                       force σ / true   velocity σ / true   bridge's a_lf                 |  estimator  noise    "
          "coverage e / n / speed   RMS       σ (RMS)")
    for seed in args.seeds:
        duration = args.duration or default_duration.get(seed, 300.0)
        with tempfile.TemporaryDirectory() as tmp:
            sim = simulate("outage", seed, Path(tmp) / "run", SimulationOptions(duration_s=duration), progress=False)
            run = load_run(sim.run_toml)
            pre = preprocess(run)
            model = run.model if args.no_tune else identify_run(run, pre).apply(run.model)
            inputs = estimation_problem(run, pre)
            t = inputs.accel_t_rel_s
            truth = truth_at(run.truth, t + inputs.t0_s)
            epochs = pre.epochs[pre.epochs.fixed]
            grade = road_grade(epochs.t_rel_s.to_numpy(), epochs[["e_m", "n_m", "u_m"]].to_numpy(), t)
            road = pd.read_parquet(Path(tmp) / "run" / "truth.parquet")  # the run's truth keeps no grade
            true_grade = np.interp(t + inputs.t0_s, road.gps_time_s.to_numpy(), road.grade.to_numpy())
            for bridge in inputs.restoration.bridges:
                inside = (t > bridge.t_begin_s) & (t < bridge.t_end_s)
                force = STANDARD_GRAVITY_MPS2 * (grade - true_grade)[inside]
                velocity = integrate.cumulative_trapezoid(force, t[inside], initial=0.0)
                head = (f"{seed:4d}  {bridge.t_begin_s:6.1f}-{bridge.t_end_s:6.1f} s {bridge.length_m:6.1f} m   "
                        f"{bridge.sigma_mps2:.4f} / {np.sqrt(np.mean(force**2)):.4f}   "
                        f"{bridge.velocity_sigma_mps:.4f} / {np.sqrt(np.mean(velocity**2)):.4f}   "
                        f"a_lf {bridge.lf_sigma_mps2:.3f} m/s², 1/B {1 / bridge.lf_rate_per_s:.2f} s")
                for label, these in (("bridged", inputs),
                                     ("none", dataclasses.replace(inputs, bridge_lf_sigma_mps2=None))):
                    forward, x_s, P_s = rts_smooth_fast(model, these)
                    for name, x, P in (("filter", forward.x, forward.P), ("RTS", x_s, P_s)):
                        ce, cn, cs, rms, sd = gap_figures(x, P, truth, inside)
                        print(f"{head}   |  {name:9s}  {label:7s}  {ce:.3f} / {cn:.3f} / {cs:.3f}     "
                              f"{rms * 100:5.1f} cm  {sd * 100:5.1f} cm")
                        head = " " * len(head)


if __name__ == "__main__":
    main()
