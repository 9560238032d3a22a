"""The differential ionosphere: a thin shell fitted to the fixed geometry-free combination (gnss/iono_estimate.py)."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.constants import FREQ_L1_HZ, GAMMA_L1_L2
from phasefusion.frames import LocalFrame
from phasefusion.gnss.iono_estimate import (MIN_ROWS, SIGNIFICANCE, apply_ionosphere, code_prior, fit_ionosphere,
                                            ionosphere_design, slant_factor)
from phasefusion.gnss.preprocess import PreprocessOptions, preprocess
from phasefusion.run import load_run
from phasefusion.sim.observables import IONO_K, Atmosphere, ionosphere_stec_tecu
from phasefusion.sim.simulate import reference_position_ecef_m

from .simruns import simulated

ATOL_FLOAT_M = 1e-8  # float64 spacing at 2.5e7 m is 3.7e-9 m
ATOL_SHELL_M = 1e-9  # the design against the simulator's own thin shell (same geometry, other code)
Z_FIT = 4.0  # every row's I within four of its σ from the fit's covariance (one draw of four parameters)
ATOL_BIAS_M = 0.3e-3  # the filter's mean position error once the ionosphere is removed
MIN_BIAS_WITHOUT_M = 0.5e-3  # ... and without: the effect the correction is for (0.63, 0.87 mm)
BASELINE_EN_M = np.array([2500.0, 1800.0])
ATOL_V0_SHORT_M = 0.1  # V0 on a 20 s paper drive with the code prior (measured 0.033 m = 0.2 TECU)
ATOL_GRADIENT_SHORT = 5e-8  # its gradient, m/m (measured 1.6e-8; the gradients are ~1e-6)
MIN_AZIMUTH_EFFECT_M = 0.2e-3  # one ray's azimuth off by 0.02° at a 1000 km reach, 1 mm/km of gradient


def _rows(rng, n):
    """Rows of a rover ~3 km from the reference: elevations at each antenna, azimuth, position, time."""
    el_ref = rng.uniform(np.radians(15), np.radians(85), n)
    az = rng.uniform(0, 2 * np.pi, n)
    rover = BASELINE_EN_M + rng.normal(0.0, 300.0, (n, 2))
    # the rover sees a satellite higher by its offset towards the satellite over the Earth's radius
    el_rov = el_ref + (rover[:, 0] * np.sin(az) + rover[:, 1] * np.cos(az)) / 6.371e6
    return el_rov, el_ref, az, rover, rng.uniform(0.0, 900.0, n)


def test_design_equals_the_simulators_thin_shell_ionosphere():
    el_rov, el_ref, az, rover, t = _rows(np.random.default_rng(3), 200)
    atmos = Atmosphere(vtec_tecu=15.0, vtec_gradient_tecu_per_km=(0.006, -0.004), vtec_rate_tecu_per_s=2e-4)
    frame = LocalFrame(reference_position_ecef_m())
    per_tecu_m = IONO_K / FREQ_L1_HZ**2
    az_rov = az + 3.7e-4  # the rover's ray, in the frame's axes, differs by parallax and convergence
    stec_rov = ionosphere_stec_tecu(atmos, frame, np.column_stack([rover, np.zeros(len(t))]), el_rov, az_rov, t)
    stec_ref = ionosphere_stec_tecu(atmos, frame, np.zeros((len(t), 3)), el_ref, az, t)
    x = per_tecu_m * np.array([15.0, 0.006e-3, -0.004e-3, 2e-4])
    np.testing.assert_allclose(ionosphere_design(el_rov, el_ref, az_rov, az, rover, t) @ x,
                               per_tecu_m * (stec_rov - stec_ref), atol=ATOL_SHELL_M)
    # the same azimuth for both rays (the rover's own, as before 2026-12-13) is a millimetre-class error
    same = ionosphere_design(el_rov, el_ref, az_rov, az_rov, rover, t) @ x
    assert np.max(np.abs(same - per_tecu_m * (stec_rov - stec_ref))) > MIN_AZIMUTH_EFFECT_M


def test_fit_recovers_the_ionosphere_of_every_row_under_noise_and_datum_constants():
    rng = np.random.default_rng(4)
    n = 20_000
    el_rov, el_ref, az, rover, t = _rows(rng, n)
    design = ionosphere_design(el_rov, el_ref, az, az, rover, t)
    x_true = np.array([2.4, 1.1e-6, -0.7e-6, 3e-5])  # 15 TECU, ~1 mm/km, a slow drift
    iono = design @ x_true
    datum = (t > 400.0).astype(int)  # two data, each with its own L1-L2 constant
    c = np.array([0.013, -0.021])[datum]
    var = 2 * (1e-3**2 + (1e-3 / np.sin(el_rov)) ** 2)
    rho = rng.uniform(2e7, 2.5e7, n)
    l1 = rho - iono + c + np.sqrt(var) * rng.standard_normal(n)
    l2 = rho - GAMMA_L1_L2 * iono + np.sqrt(var) * rng.standard_normal(n)
    use = rng.uniform(size=n) > 0.1
    fit, estimate = fit_ionosphere(np.column_stack([l1, l2]), use, datum, var, design)
    # σ of each row's I from the weighted least squares, the datum constants eliminated
    A, w = design[use], 1.0 / var[use]
    for d in (0, 1):
        rows = datum[use] == d
        A[rows] -= np.average(A[rows], axis=0, weights=w[rows])
    cov = np.linalg.inv((A * w[:, None]).T @ A) * 2 / (GAMMA_L1_L2 - 1.0) ** 2  # (L1 - L2)/(γ-1): 2 var/(γ-1)²
    sigma = np.sqrt(np.einsum("ij,jk,ik->i", design, cov, design))
    assert np.max(np.abs(estimate - iono) / sigma) < Z_FIT
    # and the fit is worth it: its σ is a twentieth of one row's geometry-free noise (measured: 1/30)
    single_rms = np.sqrt(np.mean(2 * var[use])) / (GAMMA_L1_L2 - 1.0)
    assert np.sqrt(np.mean(sigma**2)) < single_rms / 20
    assert fit.rows == use.sum() and fit.applied
    # the post-fit scatter is the noise of (L1 - L2)/(γ - 1): nothing systematic is left
    assert fit.rms_m == pytest.approx(single_rms, rel=0.02)


def test_too_few_fixed_rows_give_no_fit_and_no_correction():
    el_rov, el_ref, az, rover, t = _rows(np.random.default_rng(5), MIN_ROWS - 1)
    design = ionosphere_design(el_rov, el_ref, az, az, rover, t)
    fit, estimate = fit_ionosphere(np.ones((t.size, 2)), np.ones(t.size, bool), np.zeros(t.size, int),
                                   np.ones(t.size), design)
    assert fit is None and np.all(estimate == 0.0)


def test_applying_the_delay_removes_it_from_both_frequencies():
    rng = np.random.default_rng(6)
    rho = rng.uniform(2e7, 2.5e7, 10)
    iono = rng.uniform(-5e-3, 5e-3, 10)
    phases = np.column_stack([rho - iono, rho - GAMMA_L1_L2 * iono])
    np.testing.assert_allclose(apply_ionosphere(phases, iono) - rho[:, None], 0.0, atol=ATOL_FLOAT_M)


@pytest.mark.slow
def test_the_correction_removes_the_position_bias_of_the_differential_ionosphere(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "paper", 1, duration_s=120.0)
    run = load_run(result.run_toml)
    truth = pd.read_parquet(folder / "truth.parquet")
    bias = {}
    for iono in ("none", "geometry-free"):
        solution = filter_run(run, pre=preprocess(run, PreprocessOptions(ionosphere=iono))).solution
        bias[iono] = [np.mean(solution[c] - np.interp(solution.gps_time_s, truth.gps_time_s, truth[c]))
                      for c in ("e_m", "n_m")]
    assert max(abs(b) for b in bias["geometry-free"]) < ATOL_BIAS_M
    assert max(abs(b) for b in bias["none"]) > MIN_BIAS_WITHOUT_M


def test_without_an_ionosphere_the_fit_is_not_applied():
    rng = np.random.default_rng(8)
    n = 4_000  # 10 s of 20 Hz with 20 rows an epoch: what the model scenario's short runs hold
    el_rov, el_ref, az, rover, t = _rows(rng, n)
    design = ionosphere_design(el_rov, el_ref, az, az, rover, t)
    var = np.full(n, 2 * 3e-3**2)
    rho = rng.uniform(2e7, 2.5e7, n)
    phases = np.column_stack([rho, rho]) + np.sqrt(var)[:, None] * rng.standard_normal((n, 2))
    fit, estimate = fit_ionosphere(phases, np.ones(n, bool), np.zeros(n, int), var, design)
    assert not fit.applied and np.all(estimate == 0.0)
    assert fit.f_statistic < stats.f.isf(SIGNIFICANCE, 4, n - 5)


def test_code_prior_recovers_the_shell_and_its_covariance_is_honest():
    rng = np.random.default_rng(9)
    n = 4_000
    el_rov, el_ref, az, rover, t = _rows(rng, n)
    x_true = np.array([2.4, 1.1e-6, -0.7e-6, 3e-5])
    m_ref, reach = slant_factor(el_ref)
    ipp = reach[:, None] * np.column_stack([np.sin(az), np.cos(az)])
    slant = m_ref * (x_true[0] + ipp @ x_true[1:3] + x_true[3] * t)  # the reference's own L1 delay
    tgd = rng.normal(0.0, 2.0, n)  # c·T_GD, metres
    b_rx = 1.7  # the receiver's inter-frequency code bias
    var = (0.3 / np.sin(el_ref)) ** 2
    p1 = 2.2e7 + slant + tgd + np.sqrt(var) * rng.standard_normal(n)
    p2 = 2.2e7 + GAMMA_L1_L2 * (slant + tgd) + (GAMMA_L1_L2 - 1.0) * b_rx + np.sqrt(var) * rng.standard_normal(n)
    x, cov = code_prior(np.column_stack([p1, p2]), tgd, el_ref, az, t, var, rng.integers(1, 12, n))
    z = (x - x_true) / np.sqrt(np.diag(cov))
    assert np.max(np.abs(z)) < Z_FIT
    assert np.sqrt(cov[0, 0]) < 0.1  # metres of V0 from 4000 rows of metre-level code (measured 0.057)


def test_on_a_short_drive_the_code_prior_gives_the_shell_the_phase_alone_cannot(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "paper", 0, duration_s=20.0)
    run = load_run(result.run_toml)
    fit = preprocess(run).facts.ionosphere
    per_tecu_m = IONO_K / FREQ_L1_HZ**2
    atmos = meta["atmosphere"]
    assert fit.code_prior and fit.applied
    assert fit.f_statistic < 5.0  # the phase alone: nothing significant in 20 s
    assert abs(fit.vertical_m - per_tecu_m * atmos["vtec_tecu"]) < ATOL_V0_SHORT_M
    gradient = per_tecu_m * np.array(atmos["vtec_gradient_tecu_per_km"]) * 1e-3
    assert np.max(np.abs(np.array([fit.gradient_e, fit.gradient_n]) - gradient)) < ATOL_GRADIENT_SHORT
