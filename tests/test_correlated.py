"""Time-correlated phase errors: found in the fixed residuals, carried into every position's σ as
what no averaging of epochs removes, and taken out of the white noise `tune` gives the filter."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from phasefusion.tuning import WHITE_FLOOR, phase_noise, phase_weight_level

AVERAGE_EPOCHS = 200  # 10 s at 20 Hz: white noise averages away, multipath (12-43 s moving) does not
# The consider σ against the RMS of 10 s means of the epoch-wise baseline's error, pooled over e, n, u:
# a 120 s drive holds a few independent multipath samples per axis, and the consider leans high (the
# realistic seeds 1-5 measured 1.0-2.0 pooled): honest or cautious, never the white noise's √N
CONSIDER_RATIO = (0.7, 2.5)
MAX_WHITE_SHARE = 0.6  # of the residuals' variance at 30°, white: multipath dominates (seed 2: 0.38)
MAX_WHITE_CONSIDER_M = 5e-4  # without multipath only the atmosphere fits' and thermal noise's residue
# the filter's horizontal RMS weighing rows by their whole error over weighing them by their white
# noise, on realistic seed 2 (measured 4.42 / 6.70 mm = 0.66 with the untuned process model)
MAX_WHOLE_ERROR_RMS_RATIO = 0.8


def _ten_second_error_rms_m(run, pre) -> float:
    epochs = pre.epochs[pre.epochs.fixed]
    t = run.truth.gps_time_s.to_numpy()
    error = np.column_stack([epochs[c].to_numpy() - np.interp(epochs.gps_time_s, t, run.truth[c])
                             for c in ("e_m", "n_m", "u_m")])
    means = pd.DataFrame(error).rolling(AVERAGE_EPOCHS, center=True).mean().dropna().to_numpy()
    return float(np.sqrt(np.mean(means**2)))


def _consider_m(pre) -> float:
    epochs = pre.epochs[pre.epochs.fixed]
    return float(np.sqrt(np.mean(epochs[["consider_sd_e_m", "consider_sd_n_m", "consider_sd_u_m"]].to_numpy() ** 2)))


def test_multipath_is_found_and_its_consider_term_is_the_error_averaging_leaves(realistic_preprocessed):
    run, pre, meta, _ = realistic_preprocessed
    assert "multipath" in meta
    correlated = pre.facts.correlated_phase
    assert correlated.lag_s == pytest.approx(1.0) and min(correlated.pairs) > 10_000
    assert min(correlated.blocks) >= 10  # satellite-minutes with their own σ_c
    assert min(correlated.rms_m) > 1e-3  # the rover's 1-3 mm at the zenith, 5-10 mm at 15°
    ratio = _consider_m(pre) / _ten_second_error_rms_m(run, pre)
    assert CONSIDER_RATIO[0] < ratio < CONSIDER_RATIO[1]


def test_without_multipath_the_consider_term_stays_at_the_noise(paper_clean):
    from phasefusion.gnss.preprocess import preprocess
    from phasefusion.run import load_run

    result, _, _ = paper_clean
    pre = preprocess(load_run(result.run_toml))
    assert _consider_m(pre) < MAX_WHITE_CONSIDER_M


def test_tunes_phase_noise_is_the_residuals_less_their_correlated_part(realistic_preprocessed):
    _, pre, _, _ = realistic_preprocessed
    white = pre.measurements.drop(columns="correlated_sd_m")
    a_total, b_total, _ = phase_noise(dataclasses.replace(pre, measurements=white))
    a_white, b_white, _ = phase_noise(pre)
    at_30 = [a**2 + 4 * b**2 for a, b in ((a_total, b_total), (a_white, b_white))]  # σ² at 30° elevation
    assert at_30[1] < MAX_WHITE_SHARE * at_30[0]  # the correlated share went to the consider term
    assert at_30[1] >= WHITE_FLOOR * at_30[0] * (1 - 1e-9)


def test_every_measurement_row_carries_its_correlated_sd(realistic_preprocessed):
    _, pre, _, _ = realistic_preprocessed
    m = pre.measurements
    fixed = m[m.fixed]
    assert np.all(np.isfinite(m.correlated_sd_m)) and np.all(m.correlated_sd_m >= 0)
    by_elevation = fixed.groupby(pd.cut(np.degrees(fixed.elevation_rad), [0, 25, 90]), observed=True).correlated_sd_m.median()
    assert by_elevation.iloc[0] > by_elevation.iloc[1]  # multipath grows towards the horizon


def test_weighing_rows_by_their_whole_error_shrinks_the_positions_slow_error(realistic_preprocessed):
    """Multipath, not the white noise, sets the position's slow error: weighing each row by σ²_w + σ²_c
    (at κ, ``phase_weight_level``) lowers the filter's horizontal RMS against the white weighting."""
    from phasefusion.eval.metrics import truth_at
    from phasefusion.kalman_baseline.solve import filter_run
    from phasefusion.problem import estimation_problem

    run, pre, _, _ = realistic_preprocessed
    noise = phase_noise(pre)
    kappa = phase_weight_level(pre, *noise)
    assert 0.0 < kappa < 1.0  # most rows carry multipath: the median row's whole error exceeds its white
    problem = estimation_problem(run, pre)
    rms = []
    for level in (0.0, kappa):
        model = run.model.replace(phase_sigma_m=noise[0], phase_sigma_elev_m=noise[1], phase_sigma_l2_ratio=noise[2],
                                  phase_weight_level=level)
        solution = filter_run(run, model, pre=pre, problem=problem).solution
        truth = truth_at(run.truth, solution.gps_time_s.to_numpy())
        rms.append(np.sqrt(np.mean((solution.e_m - truth.e_m) ** 2 + (solution.n_m - truth.n_m) ** 2)))
    assert rms[1] < MAX_WHOLE_ERROR_RMS_RATIO * rms[0]


def test_without_multipath_rows_keep_their_white_weights(paper_clean):
    from phasefusion.gnss.preprocess import preprocess
    from phasefusion.run import load_run

    from phasefusion.problem import estimation_problem

    result, _, _ = paper_clean
    run = load_run(result.run_toml)
    pre = preprocess(run)
    assert phase_weight_level(pre, *phase_noise(pre)) == 0.0
    # nor does a κ tuned on another run reach it: its epochs carry no σ²_c (measurements.phase_row_noise)
    assert all(epoch.correlated_m2 is None for epoch in estimation_problem(run, pre).gnss)
