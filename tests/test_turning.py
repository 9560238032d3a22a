"""The turning regime: found in the GNSS epochs alone, a second either side of a lateral acceleration
of 0.5 m/s², and given its own a_lf σ (``StateModel.turning_lf_ratio``) by every estimator over
exactly the intervals it reaches; the compiled RTS takes it as the plain one does."""

import numpy as np
import pytest

from phasefusion.kalman_baseline.fast_rts import rts_smooth_fast
from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.model import StateModel
from phasefusion.rules import MANOEUVRE_ACCELERATION_MPS2
from phasefusion.schedule import Regime, process_schedule
from phasefusion.standstill import TURNING_MARGIN_S, turning_epochs

from .simruns import baselines_problem

RATE_HZ = 20.0
NOISE_M = 0.003  # white noise of an epoch-wise fixed baseline, per axis
SPEED_MPS, RADIUS_M = 10.0, 50.0  # 2 m/s² across the course in the turn, four times the threshold
TURN_START_S, TURN_END_S, END_S = 10.0, 20.0, 30.0
# the smoothed lateral acceleration (two 1 s quadratic Savitzky-Golay derivatives) crosses the
# threshold within half a second of the turn's ends, where it steps from 0 to 2 m/s²
SMOOTHING_REACH_S = 0.5


def _drive(seed=5, radius_m=RADIUS_M):
    """East at 10 m/s, a left turn of constant radius from 10 to 20 s, then straight on."""
    t = np.arange(0.0, END_S, 1.0 / RATE_HZ)
    omega = SPEED_MPS / radius_m
    in_turn = np.clip(t, TURN_START_S, TURN_END_S) - TURN_START_S
    heading = omega * in_turn
    before = np.minimum(t, TURN_START_S) * SPEED_MPS
    after = np.maximum(t - TURN_END_S, 0.0) * SPEED_MPS
    east = before + radius_m * np.sin(heading) + after * np.cos(heading)
    north = radius_m * (1.0 - np.cos(heading)) + after * np.sin(heading)
    baseline = np.column_stack([east, north, np.zeros_like(t)])
    return t, baseline + np.random.default_rng(seed).normal(0.0, NOISE_M, baseline.shape)


def _inputs(t, baseline):
    return baselines_problem(t, baseline, 1.0 / RATE_HZ)


def test_a_turn_reaches_a_second_beyond_its_lateral_acceleration():
    t, baseline = _drive()
    turning = turning_epochs(t, baseline)
    inside = (t > TURN_START_S - TURNING_MARGIN_S + SMOOTHING_REACH_S) & (t < TURN_END_S + TURNING_MARGIN_S - SMOOTHING_REACH_S)
    clear = (t < TURN_START_S - TURNING_MARGIN_S - SMOOTHING_REACH_S) | (t > TURN_END_S + TURNING_MARGIN_S + SMOOTHING_REACH_S)
    assert turning[inside].all()
    assert not turning[clear].any()


def test_a_wide_curve_below_the_threshold_is_no_turn():
    radius = SPEED_MPS**2 / (0.8 * MANOEUVRE_ACCELERATION_MPS2)  # 0.4 m/s² across
    t, baseline = _drive(radius_m=radius)
    assert not turning_epochs(t, baseline).any()


def test_turning_intervals_take_their_own_a_lf_sigma_and_nothing_else():
    t, baseline = _drive()
    inputs = _inputs(t, baseline)
    epochs = turning_epochs(t, baseline)
    turning = inputs.turning
    assert turning.shape == (t.size + 1,) and not turning[0] and not turning[-1]
    np.testing.assert_array_equal(turning[1:-1], epochs[:-1] | epochs[1:])
    model = StateModel(lf_sigma_mps2=0.01, lf_rate_per_s=0.1, turning_lf_ratio=2.5)
    schedule = process_schedule(model, inputs)
    np.testing.assert_allclose(schedule.lf_sigma_mps2[turning], 0.025, rtol=1e-15)
    np.testing.assert_array_equal(schedule.lf_sigma_mps2[~turning], 0.01)
    np.testing.assert_array_equal(schedule.regime == Regime.TURNING, turning)
    np.testing.assert_array_equal(schedule.alpha_m2ps5, [model.accel_rw_psd_m2ps5] * (t.size + 1))
    turn_model = schedule.model_of(int(np.flatnonzero(turning)[0]))
    assert turn_model.lf_sigma_mps2 == 0.025 and turn_model.lf_rate_per_s == 0.1
    assert process_schedule(model.replace(turning_lf_ratio=1.0), inputs).uniform  # one σ_lf: one model


ATOL_POS_M = 3e-7  # the compiled and the plain pass, same model: test_kalman_fast_rts's tolerances
RTOL_SD = 1e-5  # its RTOL_COV_SD of σ² (2e-5), on σ; measured 1.9e-6


def test_compiled_rts_through_a_turn_equals_the_plain_one(paper_clean):
    from phasefusion.gnss.preprocess import preprocess
    from phasefusion.problem import estimation_problem
    from phasefusion.run import load_run

    result, _, _ = paper_clean
    run = load_run(result.run_toml)
    inputs = estimation_problem(run, preprocess(run))
    turning = inputs.turning
    # the first stretch of 15 s whose intervals turn a fifth to four fifths of the time
    starts = np.arange(0.0, inputs.gnss_t_rel_s[-1] - 15.0, 1.0)
    share = [turning[inputs.interval_of(inputs.gnss_t_rel_s[(inputs.gnss_t_rel_s >= s) & (inputs.gnss_t_rel_s < s + 15.0)])].mean()
             for s in starts]
    start = starts[int(np.flatnonzero((np.array(share) > 0.2) & (np.array(share) < 0.8))[0])]
    window = inputs.window(start, start + 15.0)
    model = run.model.replace(lf_sigma_mps2=0.05, turning_lf_ratio=4.0)
    x_plain, P_plain = rts_smooth(forward_filter(model, window, keep_steps=True))
    forward, x_s, P_s = rts_smooth_fast(model, window, covariance="full")
    assert np.abs(x_s[:, :3] - x_plain[:, :3]).max() < ATOL_POS_M
    sd, sd_plain = (np.sqrt(np.einsum("nii->ni", P)) for P in (P_s, P_plain))
    assert np.max(np.abs(sd / sd_plain - 1.0)) < RTOL_SD
    # and the turn's σ_lf took: a_lf's smoothed σ in the turns exceeds the single σ_lf's
    _, _, P_one = rts_smooth_fast(model.replace(turning_lf_ratio=1.0), window, covariance="full")
    turns = window.turning[window.interval_of(forward.t_rel_s)]
    assert np.median(np.sqrt(P_s[turns, 9, 9] / P_one[turns, 9, 9])) > 1.5
