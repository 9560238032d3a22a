"""Metrics on synthetic tables whose errors are known: coverage, bias, NEES and its band, refusals."""

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from phasefusion.rules import MANOEUVRE_ACCELERATION_MPS2
from phasefusion.eval.metrics import (BAND_PROBABILITY, REGIMES, STANDING_SPEED_KMH, against_truth,
                                      integrated_autocorrelation_time, nees_band, summarise, truth_at, without_truth)
from phasefusion.errors import PhasefusionError
from phasefusion.rules import HONEST_COVERAGE
from phasefusion.tables import QUANTITY_COLUMNS, SD_COLUMNS

RATE_HZ = 1000.0
T0_S = 910_962_000.0
N_SAMPLES = 20_000
P_K2 = HONEST_COVERAGE  # share of N(0,1) inside ±2
Z_BINOMIAL = 4.0  # a binomial share is checked to 4 of its standard errors (false alarm 6e-5 per share)
ATOL_EXACT = 1e-12  # a constant error is its own mean and RMS, up to rounding of 20 000 additions
ATOL_INTERP_M = 1e-9  # linear truth interpolated to shifted times: exact up to rounding of 1e6 m values
RTOL_TAU = 0.2  # Sokal's estimate of τ_int over 200 000 samples: a few per cent of standard error, bias included
TAU_SAMPLES = 100.0  # correlation time of the synthetic errors, in samples (0.1 s at 1 kHz)
N_REPLICAS = 200  # replications for the band's own coverage
Z_95 = 1.959963984540054  # two-sided 95 % of the normal
MIN_FLAGGED = 0.9  # runs with σ 30 % too small whose coverage falls below its band (measured 1.00)
REPLICA_SAMPLES = 5_000


def _truth(n=N_SAMPLES, seed=0):
    rng = np.random.default_rng(seed)
    t = T0_S + np.arange(n) / RATE_HZ
    table = pd.DataFrame({"gps_time_s": t})
    for i, c in enumerate(QUANTITY_COLUMNS):
        table[c] = np.cumsum(rng.normal(0.0, 0.01, n)) + 10.0 * i
    return table


def _solution(truth, error, sd, status="fixed"):
    """truth + error (n, 10) with standard deviations sd (n, 10) or one per column (10,)."""
    table = truth.copy()
    values = truth[list(QUANTITY_COLUMNS)].to_numpy() + error
    sd = np.broadcast_to(sd, values.shape)
    for i, c in enumerate(QUANTITY_COLUMNS):
        table[c] = values[:, i]
        table[SD_COLUMNS[i]] = sd[:, i]
    table["status"] = status
    return table


def _ar1(rng, shape, tau_samples):
    """Unit-variance AR(1) noise of correlation time tau (samples) along axis 0."""
    phi = np.exp(-1.0 / tau_samples)
    w = rng.standard_normal(shape) * np.sqrt(1.0 - phi**2)
    w[0] = rng.standard_normal(shape[1:])  # stationary from the first sample
    return signal.lfilter([1.0], [1.0, -phi], w, axis=0)


def test_coverage_of_gaussian_errors_of_known_sigma_is_binomial():
    rng = np.random.default_rng(1)
    truth = _truth()
    sd = np.geomspace(1e-3, 1.0, len(QUANTITY_COLUMNS))
    metrics = against_truth(_solution(truth, rng.standard_normal((N_SAMPLES, sd.size)) * sd, sd), truth)
    tolerance = Z_BINOMIAL * np.sqrt(P_K2 * (1 - P_K2) / N_SAMPLES)  # independent samples: binomial
    for i, c in enumerate(QUANTITY_COLUMNS):
        figures = metrics["columns"][c]
        assert abs(figures["coverage_k2"] - P_K2) < tolerance, (c, figures)
        # RMS of n N(0, σ²) samples: σ (1 ± √(1/2n)), again to four standard errors
        assert abs(figures["rms"] / sd[i] - 1.0) < Z_BINOMIAL * np.sqrt(0.5 / N_SAMPLES), (c, figures)
        assert figures["median_sd"] == pytest.approx(sd[i], rel=1e-15)
    assert metrics["samples"] == N_SAMPLES
    assert metrics["u95_speed_kmh"] == pytest.approx(2.0 * sd[-1], rel=1e-15)


def test_constant_bias_is_exact():
    truth = _truth()
    bias = np.linspace(-0.03, 0.05, len(QUANTITY_COLUMNS))
    sd = np.full(bias.size, 0.02)  # |bias| ≤ 2σ for some columns and not for the others
    metrics = against_truth(_solution(truth, np.broadcast_to(bias, (N_SAMPLES, bias.size)), sd), truth)
    for i, c in enumerate(QUANTITY_COLUMNS):
        figures = metrics["columns"][c]
        assert abs(figures["bias"] - bias[i]) < ATOL_EXACT
        assert abs(figures["rms"] - abs(bias[i])) < ATOL_EXACT
        assert abs(figures["max"] - abs(bias[i])) < ATOL_EXACT
        assert figures["coverage_k2"] == (1.0 if abs(bias[i]) <= 2 * sd[i] - ATOL_EXACT else 0.0)


def test_truth_is_interpolated_to_the_solution_times():
    n = 2_000
    t = T0_S + np.arange(n) / RATE_HZ
    slope = np.arange(1, len(QUANTITY_COLUMNS) + 1, dtype=float)
    truth = pd.DataFrame({"gps_time_s": t, **{c: 1e3 + s * (t - T0_S) for c, s in zip(QUANTITY_COLUMNS, slope)}})
    t_solution = t[:-1] + 0.37e-3  # between the truth's samples
    expected = truth_at(truth, t_solution)
    for c, s in zip(QUANTITY_COLUMNS, slope):
        assert np.abs(expected[c].to_numpy() - (1e3 + s * (t_solution - T0_S))).max() < ATOL_INTERP_M


def test_truth_not_overlapping_or_too_short_is_refused():
    truth = _truth(n=1_000)
    solution = _solution(truth, np.zeros((1_000, 10)), np.ones(10))
    later = solution.assign(gps_time_s=solution.gps_time_s + 10.0)
    with pytest.raises(PhasefusionError, match="does not overlap the truth"):
        against_truth(later, truth, source="sol.parquet")
    longer = solution.assign(gps_time_s=solution.gps_time_s + 0.5)
    with pytest.raises(PhasefusionError, match="500 solution samples lie outside") as caught:
        against_truth(longer, truth, source="sol.parquet")
    assert str(caught.value).startswith("sol.parquet: ") and "\n" not in str(caught.value)


def test_integrated_autocorrelation_time_of_squared_ar1_noise():
    rng = np.random.default_rng(2)
    z = _ar1(rng, (200_000, 1), TAU_SAMPLES)[:, 0]
    phi2 = np.exp(-2.0 / TAU_SAMPLES)
    expected = (1 + phi2) / (1 - phi2)  # ρ(z²)(k) = φ^{2k} for Gaussian z: τ_int = (1 + φ²)/(1 − φ²)
    assert integrated_autocorrelation_time(z**2) == pytest.approx(expected, rel=RTOL_TAU)
    assert integrated_autocorrelation_time(rng.standard_normal(200_000)) == pytest.approx(1.0, abs=0.05)
    assert integrated_autocorrelation_time(np.ones(100)) == 1.0


def test_nees_of_correct_sigma_is_inside_its_band_and_of_twice_wrong_sigma_outside():
    rng = np.random.default_rng(3)
    truth = _truth()
    sd = np.full(len(QUANTITY_COLUMNS), 0.01)
    error = _ar1(rng, (N_SAMPLES, sd.size), TAU_SAMPLES) * sd  # strongly time-correlated, as at 1 kHz
    for scale, inside in ((1.0, True), (2.0, False), (0.5, False)):
        nees = against_truth(_solution(truth, error, scale * sd), truth)["nees"]
        for block in ("position", "velocity"):
            b = nees[block]
            assert (b["lower"] <= b["mean"] <= b["upper"]) == inside, (scale, block, b)
            assert b["dim"] == 3 and b["dof"] < 3 * N_SAMPLES / 50  # the band counts independent samples only
            assert b["correlation_time_s"] == pytest.approx(
                (1 + np.exp(-2 / TAU_SAMPLES)) / (1 - np.exp(-2 / TAU_SAMPLES)) / RATE_HZ, rel=0.5)


def test_nees_band_holds_its_probability_on_correlated_errors():
    """Over replications the band holds the mean ≈ 95 % of the time; one for independent samples would not."""
    rng = np.random.default_rng(4)
    truth = _truth(n=REPLICA_SAMPLES)
    sd = np.ones(len(QUANTITY_COLUMNS))
    inside = naive_inside = 0
    for _ in range(N_REPLICAS):
        error = _ar1(rng, (REPLICA_SAMPLES, sd.size), 20.0)
        b = against_truth(_solution(truth, error, sd), truth)["nees"]["position"]
        inside += b["lower"] <= b["mean"] <= b["upper"]
        low, high = nees_band(3, 3 * REPLICA_SAMPLES)
        naive_inside += low <= b["mean"] <= high
    share = inside / N_REPLICAS
    tolerance = Z_BINOMIAL * np.sqrt(BAND_PROBABILITY * (1 - BAND_PROBABILITY) / N_REPLICAS)  # binomial share
    assert abs(share - BAND_PROBABILITY) < tolerance, share
    assert naive_inside / N_REPLICAS < BAND_PROBABILITY - tolerance, naive_inside  # so the correlation matters


def test_coverage_band_holds_honest_runs_and_flags_a_sigma_too_small():
    """AR(1) errors: with honest σ each run's k=2 coverage falls inside its own band (n_eff from z's
    τ_int: it errs wide, measured 1.00), where the band of independent samples holds 0.43 of them;
    with σ 30 % too small the band flags the run (measured 1.00 of them)."""
    rng = np.random.default_rng(6)
    truth = _truth(n=REPLICA_SAMPLES)
    sd = np.ones(len(QUANTITY_COLUMNS))
    inside = naive_inside = flagged = runs = 0
    naive = Z_95 * np.sqrt(P_K2 * (1 - P_K2) / REPLICA_SAMPLES)
    for _ in range(N_REPLICAS // 4):  # four columns a replication: 200 runs
        error = _ar1(rng, (REPLICA_SAMPLES, sd.size), 20.0)
        honest = against_truth(_solution(truth, error, sd), truth)["columns"]
        small = against_truth(_solution(truth, error, 0.7 * sd), truth)["columns"]
        for c in QUANTITY_COLUMNS[:4]:
            low, high = honest[c]["coverage_k2_band"]
            inside += low <= honest[c]["coverage_k2"] <= high
            naive_inside += abs(honest[c]["coverage_k2"] - P_K2) <= naive
            low, high = small[c]["coverage_k2_band"]
            flagged += small[c]["coverage_k2"] < low
            runs += 1
    tolerance = Z_BINOMIAL * np.sqrt(BAND_PROBABILITY * (1 - BAND_PROBABILITY) / runs)
    assert inside / runs > BAND_PROBABILITY - tolerance, inside / runs
    assert naive_inside / runs < BAND_PROBABILITY - tolerance, naive_inside / runs
    assert flagged / runs > MIN_FLAGGED, flagged / runs


def test_without_truth_differences_sigma_and_status():
    rng = np.random.default_rng(5)
    truth = _truth(n=1_000)
    offset = np.linspace(0.001, 0.01, len(QUANTITY_COLUMNS))
    sd_a, sd_b = np.full(10, 0.003), np.full(10, 0.004)
    noise = rng.normal(0.0, 1e-3, (1_000, 10))
    status = np.where(np.arange(1_000) < 10, "init", np.where(np.arange(1_000) < 900, "fixed", "coast"))
    a = _solution(truth, noise + offset, sd_a, status)
    b = _solution(truth, noise, sd_b, "fixed")
    figures = without_truth({"filter": a, "batch": b})
    pair = figures["differences"]["filter-batch"]
    assert (pair["a"], pair["b"], pair["samples"]) == ("filter", "batch", 1_000)
    for i, c in enumerate(QUANTITY_COLUMNS):
        assert abs(pair["columns"][c]["rms"] - offset[i]) < ATOL_EXACT
        assert abs(pair["columns"][c]["max"] - offset[i]) < ATOL_EXACT
        assert abs(pair["columns"][c]["rms_over_combined_sd"] - offset[i] / 0.005) < 1e-10  # √(3² + 4²) = 5 mm
    assert figures["status"]["filter"] == {"fixed": 890, "float": 0, "coast": 100, "init": 10}
    assert figures["sd"]["batch"]["sd_e_m"] == {"median": 0.004, "p95": 0.004}
    assert figures["u95_speed_kmh"]["filter"] == pytest.approx(0.006, rel=1e-15)


def test_summarise_across_runs():
    rng = np.random.default_rng(6)
    truth = _truth(n=REPLICA_SAMPLES)
    sd = np.ones(len(QUANTITY_COLUMNS))
    per_run = [{"seed": s, "estimators": {"filter": against_truth(
        _solution(truth, _ar1(rng, (REPLICA_SAMPLES, 10), 20.0), sd), truth)}} for s in range(20)]
    summary = summarise(per_run)
    assert summary["runs"] == 20 and summary["estimators"]["filter"]["runs"] == 20
    rms = [r["estimators"]["filter"]["columns"]["e_m"]["rms"] for r in per_run]
    assert summary["estimators"]["filter"]["columns"]["e_m"]["rms"] == {
        "median": float(np.median(rms)), "min": min(rms), "max": max(rms)}
    for block in ("position", "velocity"):
        b = summary["estimators"]["filter"]["nees"][block]
        dofs = [r["estimators"]["filter"]["nees"][block]["dof"] for r in per_run]
        assert b["dof"] == pytest.approx(20**2 / sum(1 / d for d in dofs), rel=1e-12)
        assert b["lower"] <= b["mean"] <= b["upper"], b  # twenty consistent runs stay inside the N-run band
        single = per_run[0]["estimators"]["filter"]["nees"][block]
        assert b["upper"] - b["lower"] < 0.5 * (single["upper"] - single["lower"])  # ≈ 1/√20 as wide


def test_coverage_standing_and_moving_is_split_by_the_true_speed():
    # the first 8 000 samples stand, the rest move; errors of exactly known |z|, so every share is exact
    truth = _truth()
    standing = np.arange(N_SAMPLES) < 8_000
    truth["speed_kmh"] = np.where(standing, 0.0, STANDING_SPEED_KMH + np.linspace(0.0, 72.0, N_SAMPLES))
    truth.loc[7_999, "speed_kmh"] = STANDING_SPEED_KMH * 0.999  # just below: still standing
    truth.loc[8_000, "speed_kmh"] = STANDING_SPEED_KMH  # exactly at it: moving
    sd = np.full(len(QUANTITY_COLUMNS), 0.01)
    z = np.where(standing, 0.5, np.where(np.arange(N_SAMPLES) % 4 == 0, 3.0, 1.0))  # moving: a quarter outside
    error = z[:, None] * sd
    metrics = against_truth(_solution(truth, error, sd), truth)
    regimes = metrics["regimes"]
    assert set(regimes) == set(REGIMES)
    assert (regimes["standing"]["samples"], regimes["moving"]["samples"]) == (8_000, N_SAMPLES - 8_000)
    for column in QUANTITY_COLUMNS:
        still, moving = regimes["standing"]["columns"][column], regimes["moving"]["columns"][column]
        assert (still["coverage_k2"], moving["coverage_k2"]) == (1.0, 0.75)
        assert still["rms"] == pytest.approx(0.005, abs=ATOL_EXACT)
        assert moving["rms"] == pytest.approx(0.01 * np.sqrt((9.0 + 3.0) / 4.0), abs=ATOL_EXACT)
        assert still["median_sd"] == moving["median_sd"] == 0.01
        overall = metrics["columns"][column]["coverage_k2"]  # the pooled share is their samples-weighted blend
        assert overall == pytest.approx((8_000 * 1.0 + 12_000 * 0.75) / N_SAMPLES, abs=ATOL_EXACT)
    never_standing = truth.assign(speed_kmh=36.0)
    regimes = against_truth(_solution(never_standing, error, sd), never_standing)["regimes"]
    assert regimes["standing"] == {"samples": 0, "columns": {}} and regimes["moving"]["samples"] == N_SAMPLES


def test_moving_samples_split_into_cruising_braking_and_turning_by_the_true_acceleration():
    # east at 10 m/s; four quarters: cruise (a = 0.2 along), brake (a = −0.8 along), turn (0.6 across
    # with 0.8 along: turning wins), and a standstill; z = 0.5, 3, 1, 0.5 so each share is exact
    truth = _truth()
    quarter = np.arange(N_SAMPLES) * 4 // N_SAMPLES
    truth["ve_mps"], truth["vn_mps"] = np.where(quarter == 3, 0.0, 10.0), 0.0
    truth["speed_kmh"] = np.hypot(truth.ve_mps, truth.vn_mps) * 3.6
    truth["ae_mps2"] = np.choose(quarter, [0.2, -0.8, 0.8, 0.0])
    truth["an_mps2"] = np.choose(quarter, [0.0, 0.0, 0.6, 0.0])
    boundary = N_SAMPLES // 4 - 1  # just below the threshold along: cruising
    truth.loc[boundary, "ae_mps2"] = MANOEUVRE_ACCELERATION_MPS2 * (1 - 1e-9)
    sd = np.full(len(QUANTITY_COLUMNS), 0.01)
    z = np.choose(quarter, [0.5, 3.0, 1.0, 0.5])
    regimes = against_truth(_solution(truth, z[:, None] * sd, sd), truth)["regimes"]
    q = N_SAMPLES // 4
    assert {r: regimes[r]["samples"] for r in REGIMES} == {
        "standing": q, "moving": 3 * q, "cruising": q, "braking-accelerating": q, "turning": q}
    for column in QUANTITY_COLUMNS:
        assert [regimes[r]["columns"][column]["coverage_k2"] for r in ("cruising", "braking-accelerating", "turning")] \
            == [1.0, 0.0, 1.0]
        assert regimes["braking-accelerating"]["columns"][column]["rms"] == pytest.approx(0.03, abs=ATOL_EXACT)
