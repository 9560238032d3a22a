"""Is σ the error's spread over noise? One fixed trajectory, many noise seeds, the RTS pass.

Run by hand: ``python bench/noise_seeds.py [--scenario city] [--seeds 8] [--duration 60]``.
The drive (trajectory, satellites, sensor parameters) comes from one fixed generator; each seed
draws only the noise (GNSS and accelerometer). The sky has no atmosphere and the GNSS noise is the
model's own elevation law, so the measurement model is exact. Printed per quantity: the error's
spread over the seeds against the estimator's σ (1 when σ is honest for this trajectory), the
RMS error against σ, and the spread of the mean error over seeds (the trajectory's own bias).
"""

import argparse
import dataclasses
import tempfile
import warnings
from pathlib import Path

import numpy as np

from phasefusion.eval.metrics import truth_at
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run
from phasefusion.sim import scenarios
from phasefusion.sim.observables import NoiseModel
from phasefusion.sim.simulate import SimulationOptions, simulate

PHASE_M = (0.0006, 0.0005)  # a, b of σ² = a² + b²/sin²(el), what tune finds on the simulated receivers
COLUMNS = ("e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps")
TRAJECTORY_SEED = 1234
MODEL = dict(accel_rw_psd_m2ps5=(0.10, 0.20, 0.0005), lf_rate_per_s=0.083, lf_sigma_mps2=0.0057,
             accel_sigma_mps2=0.02)  # tune's figures on city seed 1 (120 s), accelerometer restored


def _fixed_drive(scenario: str):
    """The scenario's plan from one fixed generator, with an exact noise model and no atmosphere."""
    make, duration = scenarios.SCENARIOS[scenario]

    def plan(rng, duration_s, rate_hz):
        p = make(np.random.default_rng(TRAJECTORY_SEED), duration_s, rate_hz)
        p.noise = NoiseModel(phase_elevation_model_m=PHASE_M)
        p.atmosphere = dataclasses.replace(p.atmosphere, enabled=False)
        return p

    scenarios.SCENARIOS[scenario] = (plan, duration)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="city")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--settle", type=float, default=10.0, help="seconds left out at each end [10]")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    _fixed_drive(args.scenario)
    errors, sigmas = [], []
    for seed in range(1, args.seeds + 1):
        with tempfile.TemporaryDirectory() as tmp:
            simulated = simulate(args.scenario, seed, Path(tmp) / "run",
                                 SimulationOptions(duration_s=args.duration), progress=False)
            run = load_run(simulated.run_toml)
            model = run.model.replace(phase_sigma_m=PHASE_M[0], phase_sigma_elev_m=PHASE_M[1], **MODEL)
            solution = filter_run(run, model, smooth_rts=True, pre=preprocess(run)).solution
            t = solution.gps_time_s.to_numpy()
            keep = (t >= t[0] + args.settle) & (t <= t[-1] - args.settle)
            truth = truth_at(run.truth, t[keep])
            errors.append(np.column_stack([solution[c].to_numpy()[keep] - truth[c].to_numpy() for c in COLUMNS]))
            sigmas.append(solution[[f"sd_{c}" for c in COLUMNS]].to_numpy()[keep])
    e, s = np.array(errors), np.array(sigmas)
    sigma_rms = np.sqrt(np.mean(s**2, axis=(0, 1)))
    spread = np.sqrt(np.mean(e.std(axis=0, ddof=1) ** 2, axis=0)) / sigma_rms
    rms = np.sqrt(np.mean(e**2, axis=(0, 1))) / sigma_rms
    bias = np.sqrt(np.mean(e.mean(axis=0) ** 2, axis=0)) / sigma_rms
    print(f"{args.scenario}, {args.seeds} noise seeds on one trajectory, {args.duration:g} s, RTS pass:")
    for j, column in enumerate(COLUMNS):
        print(f"  {column:<7} spread over seeds {spread[j]:.3f} σ, RMS error {rms[j]:.3f} σ, "
              f"mean over seeds {bias[j]:.3f} σ (its sampling level {spread[j] / np.sqrt(args.seeds):.3f})")


if __name__ == "__main__":
    main()
