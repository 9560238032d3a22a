"""Process-noise identification (eq. 13-16): on synthetic processes, and on the model scenario."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest

from phasefusion import cli
from phasefusion.gnss.preprocess import PreprocessOptions, preprocess
from phasefusion.run import load_run, read_model_file
from phasefusion.sim import scenarios
from phasefusion.sim.scenarios import MODEL_SCENARIO_PARAMETERS
from phasefusion.sim.simulate import SimulationOptions, simulate
from phasefusion.tuning import (accelerometer_noise, autocorrelation, fit_gauss_markov, fit_random_walk,
                                identify_run, phase_noise, structure_function)

from .simruns import paper_clean, simulated  # noqa: F401  (fixture)

RTOL_ALPHA_SYNTHETIC = 0.05
RTOL_B_SYNTHETIC = 0.10
RTOL_ALPHA = 0.20  # the bound, on the median over seeds
RTOL_TIME_CONSTANT = 0.30
RTOL_AGAINST_REALISATION = 0.15  # tune's time constant vs the same fit on the true a_lf
RTOL_NOISE = 0.02  # 60 000 samples: the variance's own scatter is 0.6 %
RTOL_L2_RATIO = 0.05  # 60 s at 5 Hz of thermal noise (measured 2.54; 2.47-2.57 on three other drives)
RTOL_PHASE_NOISE = 0.05  # 30 s of 20 Hz residuals; measured within 2.2 % on seeds 800-802
# a_lf below R̂'s detection limit, σ by the likelihood: the median over five 60 s runs (measured 1.5 % off;
# single runs 0.75-1.25 σ_true, a 60 s realisation of a 6 s process holds ten independent values)
RTOL_LF_BY_LIKELIHOOD = 0.20
# the turns' σ_lf ratio of a hidden a_lf, median of five 60 s seeds: each seed's is resolved to a
# factor of about two (measured 0.48-1.85, median 1.25), so the median to ±50 %
RTOL_TURNING_RATIO = 0.5
LIMIT_OVER_HIDDEN = 10.0  # the detection limit, taken as σ before, is far above the hidden σ (measured 20-55×)


def test_structure_function_of_a_random_walk():
    rng = np.random.default_rng(0)
    dt, alpha, sigma = 1e-3, 0.7, 0.02
    a = np.cumsum(np.sqrt(alpha * dt) * rng.standard_normal(2_000_000)) + sigma * rng.standard_normal(2_000_000)
    tau, q = structure_function(a, dt, np.geomspace(0.005, 0.5, 30))
    value, c = fit_random_walk(tau, q)
    assert value == pytest.approx(alpha, rel=RTOL_ALPHA_SYNTHETIC)
    assert c == pytest.approx(2 * sigma**2, rel=0.1)  # eq. (14) at lag 0+: twice the white noise


def test_gauss_markov_fit_of_an_ar1_process():
    rng = np.random.default_rng(1)
    dt, B, sigma, n = 0.05, 0.8, 0.3, 200_000
    phi = np.exp(-B * dt)
    x = np.zeros(n)
    w = sigma * np.sqrt(1 - phi**2) * rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + w[k]
    r = autocorrelation(x, 100)
    direct = np.array([np.mean((x[: n - k] - x.mean()) * (x[k:] - x.mean())) * (n - k) / n for k in range(3)])
    np.testing.assert_allclose(r[:3], direct, rtol=1e-9)
    fitted_B, var = fit_gauss_markov(np.arange(101) * dt, r)
    assert fitted_B == pytest.approx(B, rel=RTOL_B_SYNTHETIC)
    assert np.sqrt(var) == pytest.approx(sigma, rel=RTOL_B_SYNTHETIC)


def _tune_seed(seed, folder):
    """tune on `model` seed ``seed`` (120 s, simulated into folder), in a worker process: (α, 1/B, σ_acc,
    1/B of the same fit on the run's true a_lf)."""
    result = simulate("model", seed, folder, SimulationOptions(duration_s=120.0), progress=False)
    run = load_run(result.run_toml)
    tuning = identify_run(run, preprocess(run, PreprocessOptions(troposphere="none")))
    # the estimate follows the realised process: the same fit on the true a_lf
    truth = pd.read_parquet(folder / "truth.parquet")
    alf = truth[["alf_e_mps2", "alf_n_mps2"]].to_numpy()[::50]
    lags = np.arange(alf.shape[0] // 10) * 0.05
    r = np.mean([autocorrelation(alf[:, j], lags.size - 1) for j in range(2)], axis=0)
    B, _ = fit_gauss_markov(lags, r, min_lag_s=0.5)
    for _ in range(3):
        keep = lags <= max(2.0 / B, 2.0)
        B, _ = fit_gauss_markov(lags[keep], r[keep], min_lag_s=0.5)
    return tuning.alpha_m2ps5, 1 / tuning.lf_rate_per_s, tuning.accel_sigma_mps2, 1 / B


@pytest.mark.slow
def test_tune_recovers_the_model_scenario(tmp_path_factory):
    seeds = [700 + seed for seed in range(8)]
    folders = [tmp_path_factory.mktemp(f"model-{seed}") for seed in seeds]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        tuned = list(pool.map(_tune_seed, seeds, folders))  # one seed per core: they are independent
    alphas, time_constants, accel_sigmas, realised = (list(v) for v in zip(*tuned))
    for seed, tc, tc_realised in zip(seeds, time_constants, realised):
        assert tc == pytest.approx(tc_realised, rel=RTOL_AGAINST_REALISATION), seed
    true_alpha = np.array(MODEL_SCENARIO_PARAMETERS["accel_rw_psd_m2ps5"])
    np.testing.assert_allclose(np.median(alphas, axis=0), true_alpha, rtol=RTOL_ALPHA)
    true_tc = 1 / MODEL_SCENARIO_PARAMETERS["lf_rate_per_s"]
    assert np.median(time_constants) == pytest.approx(true_tc, rel=RTOL_TIME_CONSTANT)
    assert np.median(accel_sigmas) == pytest.approx(MODEL_SCENARIO_PARAMETERS["accel_sigma_mps2"], rel=RTOL_NOISE)


HIDDEN_LF = {"lf_sigma_mps2": 0.002, "lf_rate_per_s": 1.0 / 6.0}  # a_lf too small for the autocorrelation


def _tune_hidden_lf(seed, folder):
    """tune on `model` seed ``seed`` (60 s) with a_lf as HIDDEN_LF, in a worker process: (lf_detected,
    the σ_lf search's start, whether it ended at its range's end, its choice, tune's σ_lf)."""
    scenarios.MODEL_SCENARIO_PARAMETERS.update(HIDDEN_LF)  # this process's own copy of the module
    result = simulate("model", seed, folder, SimulationOptions(duration_s=60.0), progress=False)
    run = load_run(result.run_toml)
    tuning = identify_run(run, preprocess(run, PreprocessOptions(troposphere="none")))
    search = tuning.lf_likelihood
    cruising = tuning.lf_cruising_likelihood  # where the drive turns: the rest's σ_lf after the turns' ratio
    final = None if search is None else (search.chosen if cruising is None else cruising.chosen)
    return (tuning.lf_detected, None if search is None else search.start, None if search is None else search.at_bound,
            final, tuning.turning_lf_ratio, tuning.lf_sigma_mps2)


@pytest.mark.slow
def test_likelihood_finds_an_a_lf_too_small_for_the_autocorrelation(tmp_path_factory):
    """The model scenario with a_lf of σ 2 mm/s² and 1/B 6 s (a tenth of the run, as tune holds it):
    R̂ cannot see it, its detection limit is several times too large, and the likelihood recovers σ."""
    sigma_true = HIDDEN_LF["lf_sigma_mps2"]
    seeds = list(range(720, 725))
    folders = [tmp_path_factory.mktemp(f"model-hidden-{seed}") for seed in seeds]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        tuned = list(pool.map(_tune_hidden_lf, seeds, folders))  # one seed per core
    for seed, (detected, start, at_bound, chosen, turning_ratio, sigma) in zip(seeds, tuned):
        assert not detected, seed
        assert start > LIMIT_OVER_HIDDEN * sigma_true, seed  # the detection limit, where the search starts
        assert not at_bound, seed  # a maximum inside the range searched
        assert sigma == chosen, seed
    assert np.median([t[-1] for t in tuned]) == pytest.approx(sigma_true, rel=RTOL_LF_BY_LIKELIHOOD)
    # one σ_lf throughout in the model scenario: the turns' ratio is one, to what 60 s resolve
    assert np.median([t[-2] for t in tuned]) == pytest.approx(1.0, rel=RTOL_TURNING_RATIO)


def test_tune_command_writes_a_model_the_filter_takes(tmp_path_factory, tmp_path, capsys):
    result, meta, folder = simulated(tmp_path_factory, "model", 800)
    model_path = tmp_path / "model.toml"
    assert cli.main(["tune", str(result.run_toml), "--out", str(model_path), "--plots", str(tmp_path)]) == 0
    model = read_model_file(model_path)
    assert all(a > 0 for a in model.accel_rw_psd_m2ps5)
    # the model scenario never stands: one α throughout and no standstill σ_lf; it turns, so the
    # turns take a σ_lf of their own
    assert model.standstill_rw_ratio == (1.0, 1.0, 1.0) and model.standstill_lf_ratio == 1.0
    out = capsys.readouterr().out
    assert "standstill none found" in out and f"sigma_lf there × {model.turning_lf_ratio:.3g}" in out
    # the model scenario's sensor is DC-coupled: its samples are taken as recorded, and the file says so
    assert '[tuned]\naccelerometer = "as-recorded"' in model_path.read_text()
    assert (tmp_path / "structure_function.png").read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["filter", str(result.run_toml), "--out", str(tmp_path / "sol.csv"), "--model",
                     str(model_path)]) == 0
    assert "wrote" in capsys.readouterr().out


def test_phase_noise_from_the_residuals_recovers_the_simulated_elevation_model(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "model", 800)
    pre = preprocess(load_run(result.run_toml), PreprocessOptions(troposphere="none"))
    a, b, ratio = phase_noise(pre)
    # the model scenario's phases carry exactly the model's σ² = a² + b²/sin²(el) per receiver, on
    # L1 and L2 alike
    model = load_run(result.run_toml).model
    assert a == pytest.approx(model.phase_sigma_m, rel=RTOL_PHASE_NOISE)
    assert b == pytest.approx(model.phase_sigma_elev_m, rel=RTOL_PHASE_NOISE)
    assert ratio == pytest.approx(1.0, rel=RTOL_PHASE_NOISE)


def test_phase_noise_finds_l2_tracked_six_decibels_below_l1(paper_clean):
    """Thermal phase noise λ/2π √(B/CN0) with L2 6 dB below L1: L2's σ is λ2/λ1 · 10^(6/20) = 2.56
    times L1's at every elevation (what a semi-codeless receiver shows), and tune finds it."""
    from phasefusion.constants import GPS_WAVELENGTHS

    result, meta, folder = paper_clean
    pre = preprocess(load_run(result.run_toml))
    _, _, ratio = phase_noise(pre)
    loss = meta["gnss_noise"]["cn0_l2_loss_dbhz"]
    expected = GPS_WAVELENGTHS[1] / GPS_WAVELENGTHS[0] * 10.0 ** (loss / 20.0)
    assert ratio == pytest.approx(expected, rel=RTOL_L2_RATIO)


def test_accelerometer_noise_is_the_structure_functions_intercept():
    rng = np.random.default_rng(9)
    dt, sigma = 1e-3, 0.02
    t = np.arange(0.0, 60.0, dt)
    motion = 1.5 * np.sin(2 * np.pi * t / 7.0) + np.cumsum(np.sqrt(0.5 * dt) * rng.standard_normal(t.size))
    assert accelerometer_noise(motion + sigma * rng.standard_normal(t.size)) == pytest.approx(sigma, rel=RTOL_NOISE)


def test_tune_refuses_a_run_too_short_for_the_structure_function(tmp_path_factory, tmp_path, capsys):
    """2 s of GNSS epochs leave eq. (14) no lag with 2 s of pairs: a one-line error, no model file."""
    result, meta, folder = simulated(tmp_path_factory, "model", 3, duration_s=2.0)
    model_path = tmp_path / "model.toml"
    assert cli.main(["tune", str(result.run_toml), "--out", str(model_path)]) != 0
    err = capsys.readouterr().err.strip()
    assert "too little GNSS-only acceleration to tune" in err and len(err.splitlines()) == 1
    assert not model_path.exists()


RTOL_ROTATION = 1e-9  # Q̂_E + Q̂_N of a rotated acceleration: the same sums, to rounding


def test_one_horizontal_alpha_whatever_the_heading():
    """A random-walk acceleration along one direction: the horizontal α is the same (one value for
    E and N) whichever way that direction points, and a drive due north leaves east off the floor."""
    from phasefusion.tuning import MIN_ALPHA_M2PS5, random_walk_alpha

    rng = np.random.default_rng(17)
    dt, n = 0.05, 2400  # 120 s of 20 Hz GNSS-only acceleration
    along = np.cumsum(rng.normal(0.0, np.sqrt(0.4 * dt), n))  # α = 0.4 m²/s⁵ along the road
    up = np.cumsum(rng.normal(0.0, np.sqrt(0.01 * dt), n))
    alphas = []
    for heading in np.radians([0.0, 37.0, 90.0]):
        driving = np.column_stack([along * np.sin(heading), along * np.cos(heading), up])
        alpha, structure = random_walk_alpha(driving, dt, 8.0)
        assert alpha[0] == alpha[1] > 100 * MIN_ALPHA_M2PS5
        assert set(structure) == {"east", "north", "up"}
        alphas.append(alpha)
    np.testing.assert_allclose(alphas[1], alphas[0], rtol=RTOL_ROTATION)
    np.testing.assert_allclose(alphas[2], alphas[0], rtol=RTOL_ROTATION)
