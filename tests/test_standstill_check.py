"""The standstill's α checked against the run's own smoothed velocity at its standstills (S1): the
windows around the standstills give the whole run's smoothed estimate there; an honest σ keeps its
ratio; a σ made too small by the model is found, and the ratio raised until q = 1."""

import numpy as np
import pytest

from phasefusion.kalman_baseline.fast_rts import rts_smooth_fast
from phasefusion.model import VEL
from phasefusion.problem import estimation_problem
from phasefusion.standstill_check import (CHECK_MARGIN_S, SIGNIFICANCE, check_standstill_ratio, standstill_velocity,
                                          standstill_windows)

HORIZONTAL = (0, 1)
FLOOR_RATIO = 1e-8  # the likelihood search's floor, where the realistic drives' standstills end up
# the windows' smoothed velocity against the whole run's at the standstill samples: measured
# 1.6e-10 m/s and 2.7e-8 of σ² (the margin is many times the smoother's reach there)
ATOL_WINDOW_V_MPS = 1e-8
RTOL_WINDOW_VAR = 1e-5
Q_TOLERANCE = 0.05  # q at the raised ratio, against 1 (the root's ln r tolerance is 2 %; measured 0.9996)


@pytest.fixture(scope="module")
def realistic(realistic_preprocessed):
    run, pre, _, _ = realistic_preprocessed
    return run, estimation_problem(run, pre)


def test_the_windows_reach_the_margin_beyond_each_standstill_and_merge(realistic):
    _, problem = realistic
    windows = standstill_windows(problem)
    t, still = problem.gnss_t_rel_s, problem.standstill
    assert windows and all(b > a for a, b in windows)
    assert all(windows[i][1] < windows[i + 1][0] for i in range(len(windows) - 1))  # disjoint, in order
    for j in np.flatnonzero(still):  # interval j is (t_{j-1}, t_j]: inside one window, the margin either side
        assert sum(a <= t[j - 1] - CHECK_MARGIN_S + 1e-9 and t[j] + CHECK_MARGIN_S <= b + 1e-9 for a, b in windows) == 1


def test_the_windows_give_the_whole_runs_smoothed_velocity_at_the_standstills(realistic):
    run, problem = realistic
    model = run.model.replace(standstill_rw_ratio=(FLOOR_RATIO,) * 3)
    v, var, z = standstill_velocity(model, problem, standstill_windows(problem), HORIZONTAL)
    forward, x, P = rts_smooth_fast(model, problem, covariance="marginal")
    still = problem.standstill[problem.interval_of(forward.t_rel_s)]
    columns = [VEL.start + i for i in HORIZONTAL]
    assert v.shape == (int(still.sum()), 2)
    assert np.abs(x[still][:, columns] - v).max() < ATOL_WINDOW_V_MPS
    assert np.abs(P[still][:, columns] / var - 1.0).max() < RTOL_WINDOW_VAR
    np.testing.assert_allclose(np.concatenate(z), v / np.sqrt(var), rtol=1e-12)


def test_an_honest_standstill_keeps_its_ratio(realistic):
    # the untuned defaults' σ are wide: q far below 1, nothing to raise
    run, problem = realistic
    check = check_standstill_ratio(run.model.replace(standstill_rw_ratio=(FLOOR_RATIO,) * 3), problem, HORIZONTAL)
    assert check.start_q < 1.0 and not check.raised and check.ratio == FLOOR_RATIO and check.q == check.start_q


def test_a_standstill_sigma_too_small_is_found_and_its_ratio_raised_to_q_of_one(realistic):
    # a phase noise six times too small makes the smoothed σ_v at the standstills too small
    run, problem = realistic
    model = run.model.replace(standstill_rw_ratio=(FLOOR_RATIO,) * 3, phase_sigma_m=5e-4, phase_sigma_elev_m=5e-4)
    check = check_standstill_ratio(model, problem, HORIZONTAL)
    assert check.start_q > 1.0 + SIGNIFICANCE * np.sqrt(2.0 / check.n_eff) == check.limit
    assert check.raised and FLOOR_RATIO < check.ratio < 1.0
    assert abs(check.q - 1.0) < Q_TOLERANCE
    v, var, _ = standstill_velocity(model.replace(standstill_rw_ratio=(check.ratio, check.ratio, FLOOR_RATIO)), problem,
                                    standstill_windows(problem), HORIZONTAL)
    assert np.sum(v**2) / np.sum(var) == pytest.approx(check.q, rel=1e-9)  # q is S1 under the chosen ratio
