"""iSAM2's newest-state estimate and covariance equal the forward filter after every update (DESIGN.md
invariant 2), and its final smoothed run equals the batch / RTS solution."""

import numpy as np
import pytest

from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.model import POS
from phasefusion.smoother.incremental import isam2_run

from .test_kalman_filter import _decimated, short_drive  # noqa: F401  (fixture)

ATOL_MEAN_M = 1e-7
RTOL_COV = 1e-6
ATOL_RELINEARISED_M = 1e-5


@pytest.fixture(scope="module", params=[5.0, 22.0], ids=["standing", "moving-grade-coupled"])
def window(request, short_drive):  # noqa: F811
    """3 s at 20 Hz: standing, or moving at about 15 m/s with the road's grade coupled to v_u."""
    run, pre, inputs, folder = short_drive
    window = _decimated(inputs.window(request.param, request.param + 3.0), 50)
    assert np.any(window.accel_grade_coupling_per_s != 0) == (request.param > 10.0)
    return run.model, window


def test_newest_state_is_the_forward_filter(window):
    model, inputs = window
    forward = forward_filter(model, inputs, keep_steps=True)
    x_pred = np.array([s.x_pred for s in forward.steps])  # the EKF's linearisation points
    x_filt = np.array([s.x for s in forward.steps])
    P_filt = np.array([s.P for s in forward.steps])
    result = isam2_run(model, inputs, x_pred, relinearize=False)
    assert np.abs(result.newest_x[:, POS] - x_filt[:, POS]).max() < ATOL_MEAN_M
    scale = np.sqrt(np.einsum("kii->ki", P_filt))
    assert (np.abs(result.newest_P - P_filt) / (scale[:, :, None] * scale[:, None, :])).max() < RTOL_COV


def test_final_isam2_estimate_is_the_batch_solution(window):
    """Relinearising, iSAM2 ends where batch Gauss-Newton does (both beyond the EKF's linearisation:
    RTS on the filter's points differs from them by ~30 µm here)."""
    from phasefusion.smoother.graph import build_event_graph, gauss_newton, states

    model, inputs = window
    forward = forward_filter(model, inputs, keep_steps=True)
    xs, _ = rts_smooth(forward, every_step=True)
    built = build_event_graph(model, inputs, initial_states=xs)
    batch = states(gauss_newton(built.graph, built.initial)[0], xs.shape[0])
    result = isam2_run(model, inputs, np.array([s.x_pred for s in forward.steps]), relinearize=True)
    # states that moved less than the relinearisation threshold (1e-3) keep their linearisation
    assert np.abs(result.smoothed[:, POS] - batch[:, POS]).max() < ATOL_RELINEARISED_M


ATOL_INTERVAL_MEAN_M = 1e-7  # iSAM2 on the interval graph vs the EKF, after every update
RTOL_INTERVAL_COV = 1e-6  # of σ_i σ_j


@pytest.mark.parametrize("start_s", [5.0, 22.0], ids=["standing", "moving-grade-coupled"])
def test_interval_graph_newest_anchor_is_the_forward_filter(short_drive, start_s):  # noqa: F811
    """At the full 1 kHz: after each update (one GNSS epoch and the interval before it) the newest
    anchor's estimate and marginal are the filter's state right after that epoch (DESIGN.md
    invariant 2), the GNSS factors linearised where the EKF did, at its prediction."""
    from phasefusion.smoother.incremental import isam2_interval
    from phasefusion.smoother.interval import build_interval_graph
    from phasefusion.smoother.interval_layout import interval_layout

    run, pre, inputs, folder = short_drive
    model, window = run.model, inputs.window(start_s, start_s + 1.5)
    forward = forward_filter(model, window, keep_steps=True)
    times = np.array([s.t for s in forward.steps])
    anchor_times = interval_layout(window).anchor_times
    # the last step at each anchor's time: its GNSS update if it has one (the filter takes a sample
    # at the same instant first, as the interval graph holds it on the anchor)
    at = np.searchsorted(times, anchor_times + 1e-9, side="right") - 1
    assert np.abs(times[at] - anchor_times).max() < 1e-9
    built = build_interval_graph(model, window, anchor_initial=np.array([forward.steps[k].x_pred for k in at]))
    result = isam2_interval(built, relinearize=False)
    x_filt = np.array([forward.steps[k].x for k in at])
    P_filt = np.array([forward.steps[k].P for k in at])
    assert len(window.gnss) == 30 and anchor_times.size >= 30
    assert np.abs(result.newest_x[:, POS] - x_filt[:, POS]).max() < ATOL_INTERVAL_MEAN_M
    scale = np.sqrt(np.einsum("kii->ki", P_filt))
    assert (np.abs(result.newest_P - P_filt) / (scale[:, :, None] * scale[:, None, :])).max() < RTOL_INTERVAL_COV


ATOL_BATCH_M = 1e-6  # iSAM2's relinearised end against batch Gauss-Newton iterated to convergence
LAG_TEST_EPOCHS = 20  # iSAM2 holds 4 s of this 5 Hz run: most anchors are marginalised before the end
START_OFF_M = np.array([60.0, -70.0, 40.0])  # ~100 m: linearised there, the range is off by ~(100 m)²/2ρ


def test_isam2_relinearises_a_start_far_off_and_ends_at_the_batch_solution(short_drive):  # noqa: F811
    """From a baseline ~100 m wrong everywhere, over more epochs than iSAM2 holds (older anchors
    marginalised): the GNSS factors relinearised in the lag bring iSAM2's end to batch Gauss-Newton's;
    kept at the wrong start they leave it a fraction of a millimetre away."""
    from phasefusion.smoother.graph import gauss_newton
    from phasefusion.smoother.incremental import isam2_interval
    from phasefusion.smoother.interval import A, build_interval_graph
    from phasefusion.smoother.interval_layout import interval_layout

    run, pre, inputs, folder = short_drive
    model, window = run.model, _decimated(inputs.window(2.0, 14.5), 50)  # 20 Hz accelerometer, 12.5 s
    anchors = interval_layout(window).anchor_times
    assert anchors.size > 3 * LAG_TEST_EPOCHS
    forward = forward_filter(model, window, keep_steps=True)
    t_steps = np.array([s.t for s in forward.steps])
    start = np.array([forward.steps[k].x for k in np.searchsorted(t_steps, anchors)])
    start[:, POS] += START_OFF_M
    built = build_interval_graph(model, window, anchor_initial=start)
    batch_values, iterations = gauss_newton(built.graph, built.initial)
    batch = np.array([batch_values.atVector(A(j)) for j in range(anchors.size)])
    relinearised = isam2_interval(built, relinearize=True, lag_epochs=LAG_TEST_EPOCHS)
    kept = isam2_interval(built, relinearize=False, lag_epochs=LAG_TEST_EPOCHS)
    assert iterations >= 2
    assert np.abs(relinearised.smoothed[:, POS] - batch[:, POS]).max() < ATOL_BATCH_M
    assert np.abs(kept.smoothed[:, POS] - batch[:, POS]).max() > 20 * ATOL_BATCH_M
