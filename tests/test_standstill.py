"""The standstill regime: found in the GNSS epochs alone, a second clear of any motion and of any gap,
and given its own α by every estimator over exactly the intervals of epochs it spans."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from phasefusion.schedule import Regime, process_schedule
from phasefusion.model import StateModel
from phasefusion.standstill import STANDSTILL_MARGIN_S, standstill_epochs
from phasefusion.tuning import MIN_DRIVING_S, driving_acceleration, gnss_acceleration

from .simruns import baselines_problem

RATE_HZ = 20.0
NOISE_M = 0.003  # white noise of an epoch-wise fixed baseline, per axis
START_S, STOP_S, END_S = 10.0, 25.0, 35.0  # stands, accelerates at 1 m/s² for 5 s, cruises, brakes, stands
# the smoothed speed (a 1 s quadratic Savitzky-Golay window) passes 0.1 m/s within a quarter second of
# the true start and stop, a tenth of the margin
SMOOTHING_REACH_S = 0.25


def _drive(seed=3):
    t = np.arange(0.0, END_S, 1.0 / RATE_HZ)
    speed = np.clip(t - START_S, 0.0, 5.0) - np.clip(t - (STOP_S - 5.0), 0.0, 5.0)
    east = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) / RATE_HZ)])
    baseline = np.column_stack([east, np.zeros_like(t), np.zeros_like(t)])
    return t, baseline + np.random.default_rng(seed).normal(0.0, NOISE_M, baseline.shape)


def test_a_standstill_is_a_second_clear_of_the_motion():
    t, baseline = _drive()
    standing = standstill_epochs(t, baseline, 1.0 / RATE_HZ)
    clear = (t < START_S - STANDSTILL_MARGIN_S - SMOOTHING_REACH_S) | (t > STOP_S + STANDSTILL_MARGIN_S + SMOOTHING_REACH_S)
    near = (t > START_S - STANDSTILL_MARGIN_S + SMOOTHING_REACH_S) & (t < STOP_S + STANDSTILL_MARGIN_S - SMOOTHING_REACH_S)
    assert standing[clear].all()
    assert not standing[near].any()


def test_a_gap_in_the_epochs_is_not_known_to_stand():
    t, baseline = _drive()
    keep = (t < 30.0) | (t >= 31.0)  # one second without epochs in the second standstill
    standing = standstill_epochs(t[keep], baseline[keep], 1.0 / RATE_HZ)
    t = t[keep]
    before, after = t[t < 30.0][-1], t[t >= 31.0][0]  # the gap's two ends
    within = (t >= before - STANDSTILL_MARGIN_S) & (t <= after + STANDSTILL_MARGIN_S)
    assert not standing[within].any()
    assert standing[(t > STOP_S + 2.0) & ~within].all()


def test_vertical_motion_alone_is_not_a_standstill():
    t, baseline = _drive()
    lifted = baseline.copy()
    lifted[:, 2] += np.clip(t - 2.0, 0.0, 2.0) * 0.5  # the first standstill rises 1 m at 0.5 m/s
    standing = standstill_epochs(t, lifted, 1.0 / RATE_HZ)
    assert not standing[(t > 2.0) & (t < 4.0)].any()
    assert standing[(t > 5.5) & (t < START_S - 1.5)].all()


def _inputs(t, baseline):
    return baselines_problem(t, baseline, 1.0 / RATE_HZ)


def test_only_intervals_between_two_standing_epochs_take_the_standstill_alpha():
    t, baseline = _drive()
    inputs = _inputs(t, baseline)
    epochs = standstill_epochs(t, baseline, 1.0 / RATE_HZ)
    still = inputs.standstill
    assert still.shape == (t.size + 1,)
    assert not still[0] and not still[-1]  # before the first epoch and after the last: not known
    np.testing.assert_array_equal(still[1:-1], epochs[:-1] & epochs[1:])
    model = StateModel(accel_rw_psd_m2ps5=(0.4, 0.5, 0.02), standstill_rw_ratio=(1e-3, 1e-2, 1e-4))
    schedule = process_schedule(model, inputs)
    alpha = schedule.alpha_m2ps5
    np.testing.assert_allclose(alpha[still], [[4e-4, 5e-3, 2e-6]] * int(still.sum()), rtol=1e-15)
    np.testing.assert_array_equal(alpha[~still], [[0.4, 0.5, 0.02]] * int((~still).sum()))
    np.testing.assert_array_equal(schedule.regime == Regime.STANDSTILL, still)
    models = [schedule.model_of(j) for j in range(still.size)]
    assert {id(m) for m, s in zip(models, still) if s} != {id(model)}
    assert all(m is model for m, s in zip(models, still) if not s)
    # a ratio of one is the paper's single α: no interval has a model of its own
    single = model.replace(standstill_rw_ratio=(1.0, 1.0, 1.0))
    single_schedule = process_schedule(single, inputs)
    assert single_schedule.uniform and single_schedule.models == (single,) and single_schedule.models[0] is single


def _preprocessed(t, baseline):
    """What ``tuning.driving_acceleration`` reads of a preprocessed run: the fixed epochs' baselines."""
    epochs = pd.DataFrame({"t_rel_s": t, "e_m": baseline[:, 0], "n_m": baseline[:, 1], "u_m": baseline[:, 2],
                           "fixed": np.ones(t.size, bool)})
    return SimpleNamespace(epochs=epochs, facts=SimpleNamespace(interval_s=1.0 / RATE_HZ))


def test_the_structure_functions_read_the_driving_only():
    """The GNSS-only acceleration's standing samples are left out of eq. (14), exactly those of the
    standing epochs; a run with too little driving keeps them all."""
    t, baseline = _drive()
    pre = _preprocessed(t, baseline)
    t_g, a_g, dt_g = gnss_acceleration(pre)
    driving, share = driving_acceleration(pre, t_g, a_g, dt_g)
    standing = standstill_epochs(t, baseline, 1.0 / RATE_HZ)
    on_grid = standing[np.round((t_g - t[0]) * RATE_HZ).astype(int)]  # the grid is the epochs' own
    finite = np.isfinite(a_g).all(axis=1)
    np.testing.assert_array_equal(np.isnan(driving).any(axis=1), on_grid | ~finite)
    assert share == pytest.approx(np.count_nonzero(on_grid & finite) / np.count_nonzero(finite), abs=1e-12)
    brief = t < START_S + 0.25 * MIN_DRIVING_S  # the run ends a second after the start: 2 s of driving
    pre = _preprocessed(t[brief], baseline[brief])
    t_g, a_g, dt_g = gnss_acceleration(pre)
    kept, share = driving_acceleration(pre, t_g, a_g, dt_g)
    np.testing.assert_array_equal(kept, a_g)
    assert share == 0.0


def test_a_standstill_takes_its_own_a_lf_sigma_bridges_on_top():
    t, baseline = _drive()
    inputs = _inputs(t, baseline)
    still = inputs.standstill
    model = StateModel(lf_sigma_mps2=0.01, lf_rate_per_s=0.1, standstill_lf_ratio=0.3)
    schedule = process_schedule(model, inputs)
    sigma, rate = schedule.lf_sigma_mps2, schedule.lf_rate_per_s
    np.testing.assert_allclose(sigma[still], 0.003, rtol=1e-15)
    np.testing.assert_array_equal(sigma[~still], 0.01)
    np.testing.assert_array_equal(rate, 0.1)
    bridge = np.zeros(t.size + 1)
    bridge[[5, 400]] = 0.004  # one interval standing, one driving: the bridge's error adds to either
    assert still[5] and not still[400]
    bridged = dataclasses.replace(inputs, bridge_lf_sigma_mps2=bridge, bridge_lf_rate_per_s=np.where(bridge > 0, 0.7, 0.0))
    schedule = process_schedule(model, bridged)
    sigma, rate = schedule.lf_sigma_mps2, schedule.lf_rate_per_s
    np.testing.assert_allclose(sigma[[5, 400]], [0.005, np.hypot(0.01, 0.004)], rtol=1e-15)
    assert schedule.regime[5] == Regime.STANDSTILL | Regime.BRIDGE and schedule.regime[400] == Regime.BRIDGE
    assert schedule.model_of(5).lf_sigma_mps2 == sigma[5] and schedule.model_of(5).lf_rate_per_s == 0.7
    assert schedule.model_of(6).lf_sigma_mps2 == 0.003
    assert schedule.model_of(6).accel_rw_psd_m2ps5 == model.accel_rw_psd_m2ps5
