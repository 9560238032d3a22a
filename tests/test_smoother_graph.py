"""The plain event graph solved in batch equals the filter's RTS pass (DESIGN.md invariant 1) and its
marginals equal the RTS covariances; it converges from a 1 m-wrong start."""

import gtsam
import numpy as np
import pytest

from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.model import POS
from phasefusion.smoother.graph import X, build_event_graph, chain_marginals, eliminate_in_time_order, gauss_newton, states

from .test_kalman_filter import _decimated, short_drive  # noqa: F401  (fixture)

ATOL_MEAN_M = 1e-6  # batch (iterated to convergence) vs RTS (the EKF's linearisation): both nonlinear
RTOL_COV = 1e-6


@pytest.fixture(scope="module", params=[(1.0, 5.0), (2.5, 5.0), (1.0, 22.0)],
                ids=["L2-as-L1", "L2-noisier", "moving-grade-coupled"])
def window(request, short_drive):  # noqa: F811
    """4 s at 20 Hz accelerometer and 5 Hz GNSS; L2's phase as noisy as L1's, or 2.5 times; standing,
    or moving at about 15 m/s with the road's grade coupled to v_u."""
    run, pre, inputs, folder = short_drive
    ratio, start_s = request.param
    return run.model.replace(phase_sigma_l2_ratio=ratio), _decimated(inputs.window(start_s, start_s + 4.0), 50)


def test_batch_equals_rts_and_marginals_equal_rts_covariances(window):
    model, inputs = window
    forward = forward_filter(model, inputs, keep_steps=True)
    xs, Ps = rts_smooth(forward, every_step=True)
    built = build_event_graph(model, inputs, initial_states=xs)
    values, iterations = gauss_newton(built.graph, built.initial)
    batch = states(values, xs.shape[0])
    assert np.abs(batch[:, POS] - xs[:, POS]).max() < ATOL_MEAN_M
    covariances = chain_marginals(eliminate_in_time_order(built.graph, values))
    for k in range(xs.shape[0]):
        cov = covariances[k][:9, :9]
        np.testing.assert_allclose(cov, Ps[k][:9, :9], rtol=RTOL_COV, atol=RTOL_COV * np.abs(Ps[k][:9, :9]).max())


def test_chain_marginals_equal_gtsam_marginals(real_run_dir):
    """On a GNSS-only run (30 s steps: well conditioned, where GTSAM's Cholesky-based Marginals works)."""
    from phasefusion.gnss.preprocess import preprocess
    from phasefusion.run import load_run
    from phasefusion.problem import estimation_problem

    run = load_run(real_run_dir / "run.toml")
    inputs = estimation_problem(run, preprocess(run))
    forward = forward_filter(run.model, inputs, keep_steps=True)
    xs, _ = rts_smooth(forward, every_step=True)
    built = build_event_graph(run.model, inputs, initial_states=xs)
    values, _ = gauss_newton(built.graph, built.initial)
    ours = chain_marginals(eliminate_in_time_order(built.graph, values))
    marginals = gtsam.Marginals(built.graph, values)
    for k in range(0, xs.shape[0], 7):
        theirs = marginals.marginalCovariance(X(k))
        scale = np.sqrt(np.outer(np.diag(theirs), np.diag(theirs)))
        assert (np.abs(ours[k] - theirs) / scale).max() < RTOL_COV


def test_batch_converges_from_a_wrong_baseline(window):
    model, inputs = window
    forward = forward_filter(model, inputs, keep_steps=True)
    xs, _ = rts_smooth(forward, every_step=True)
    start = xs.copy()
    start[:, POS] += np.array([0.6, -0.7, 0.4])  # about a metre off everywhere
    built = build_event_graph(model, inputs, initial_states=start)
    values, iterations = gauss_newton(built.graph, built.initial)
    assert iterations >= 2
    assert np.abs(states(values, xs.shape[0])[:, POS] - xs[:, POS]).max() < ATOL_MEAN_M
