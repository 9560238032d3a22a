"""Statistical consistency of the filter on the simulator's `model` scenario (truth from the model)."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from phasefusion.kalman_baseline.fast import forward_filter_fast
from phasefusion.problem import estimation_problem
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.gnss.preprocess import PreprocessOptions, preprocess
from phasefusion.run import load_run
from phasefusion.rules import COVERAGE_BAND  # k = 2: 95 ± 2 %
from phasefusion.sim.simulate import SimulationOptions, simulate

N_SEEDS = 20
SAMPLE_EVERY = 500  # NEES at every 0.5 s of each run (nearly independent across runs)
COLUMNS = ["e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps", "speed_kmh"]


def _one_run(seed, folder):
    """(|e| ≤ 2σ per column, NEES per block) of the filter on `model` seed 500 + seed, simulated into
    folder (in a worker process)."""
    result = simulate("model", 500 + seed, folder, SimulationOptions(), progress=False)
    run = load_run(result.run_toml)
    pre = preprocess(run, PreprocessOptions(troposphere="none"))  # the scenario has no atmosphere
    fr = filter_run(run, pre=pre)
    truth = pd.read_parquet(folder / "truth.parquet")
    solution = fr.solution
    t = truth.gps_time_s.to_numpy()
    expected = np.column_stack([np.interp(solution.gps_time_s, t, truth[c]) for c in COLUMNS])
    error = solution[COLUMNS].to_numpy() - expected
    sd = solution[[f"sd_{c}" for c in COLUMNS]].to_numpy()
    P = forward_filter_fast(run.model, estimation_problem(run, pre)).P  # full covariances for the NEES
    nees = []
    for block in (slice(0, 3), slice(3, 6)):
        e = error[:, block]
        nees.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(P[:, block, block]), e))
    return np.abs(error) <= 2 * sd, np.column_stack(nees)


@pytest.mark.slow
def test_nees_and_coverage_over_twenty_seeds(tmp_path_factory):
    folders = [tmp_path_factory.mktemp(f"model-{500 + seed}") for seed in range(N_SEEDS)]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        covered, nees = zip(*pool.map(_one_run, range(N_SEEDS), folders))  # one seed per core
    n = min(len(c) for c in covered)
    coverage = np.concatenate([c[:n] for c in covered]).mean(axis=0)
    assert np.all((coverage >= COVERAGE_BAND[0]) & (coverage <= COVERAGE_BAND[1])), dict(zip(COLUMNS, coverage))
    # ensemble NEES per state block at sampled times: N·ε̄ ~ χ²(3N) for a consistent filter
    sampled = np.stack([e[:n:SAMPLE_EVERY] for e in nees])  # (seeds, times, blocks)
    mean = sampled.mean(axis=0)
    low, high = stats.chi2.ppf([0.025, 0.975], 3 * N_SEEDS) / N_SEEDS
    inside = (mean >= low) & (mean <= high)
    assert inside.mean() >= 0.85, (low, high, mean)  # 95 % expected; allow for the few first seconds
    overall = mean.mean(axis=0)
    assert np.all((overall > low) & (overall < high)), overall


CRASH_SEEDS = (1, 2, 3)
ISSUE_BAND = (0.90, 0.98)  # k = 2 on the realistic drives, tuned (issues 5 and 6)


@pytest.mark.slow
def test_tuned_crash_drives_cover_speed_and_position_within_90_to_98_percent(tmp_path_factory):
    """Three `crash` drives (60 s), each tuned on itself: pooled k=2 coverage of e, n and speed, filter and
    batch. With σ_lf at the autocorrelation's detection limit (before the likelihood chose it) speed
    was covered 0.988 (filter) and 0.981 (batch); measured now 0.942 and 0.952."""
    import json

    from phasefusion.eval.montecarlo import run_seed
    from phasefusion.eval.montecarlo_summary import checks

    out = tmp_path_factory.mktemp("crash-tuned")
    results = [json.loads(run_seed("crash", seed, 60.0, out, ("filter", "batch"), tune=True).read_text())
               for seed in CRASH_SEEDS]
    verdicts = checks(results)  # the Monte Carlo's own pooling, samples-weighted
    for estimator in ("filter", "batch"):
        for column in ("e_m", "n_m", "speed_kmh"):
            pooled = verdicts[estimator]["coverage_k2"]["columns"][column]["pooled"]
            assert ISSUE_BAND[0] <= pooled <= ISSUE_BAND[1], (estimator, column, pooled)
