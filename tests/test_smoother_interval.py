"""The interval graph (anchors at GNSS epochs, exact accelerometer-interval factors between them)
equals the plain per-sample graph: at every anchor and at every recovered sample, means and
covariances, for both eliminations (compiled, and GTSAM's QR as the reference)."""

import dataclasses

import numpy as np
import pytest

from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.model import POS
from phasefusion.smoother.graph import build_event_graph, chain_marginals, eliminate_in_time_order, gauss_newton, states
from phasefusion.smoother.interval import A, build_interval_graph, recover_interval
from phasefusion.model import marginal_layout
from phasefusion.smoother.recovery import anchor_solution, sample_solution

from .test_kalman_filter import _decimated, short_drive  # noqa: F401  (fixture)

ATOL_MEAN_M = 1e-6
RTOL_COV = 1e-6
# accelerometer at 20 Hz for 2 s, and at the full 1 kHz for 0.3 s; then 20 Hz with one interval of
# GNSS epochs given its own a_lf σ (a bridged road grade: inputs.interval_lf_parameters), σ_b as large as
# the model's σ_lf: the compiled path with the interval's own (σ, B) ignored is 7.4e-5 m off (measured);
# that case also weights L2 rows 2.5² lower (phase_sigma_l2_ratio); then both rates again from 17 s,
# moving at about 15 m/s, where the accelerometer takes the road's grade from v_u (one state group of 11);
# last, 20 Hz and 1 kHz within the first standstill with the standstill's α a thousandth of the driving's
# and its a_lf σ 0.3 (StateModel.standstill_rw_ratio, standstill_lf_ratio); with the α alone, the
# compiled path with the model's α throughout was off by 0.39 mm and 95 σσ at 20 Hz, 0.019 mm and
# 0.077 σσ at 1 kHz (measured)
CASES = [(50, 5.0, 7.0, 0.0, 1.0), (1, 5.0, 5.3, 0.0, 1.0), (50, 5.0, 7.0, 0.5, 1.0), (50, 22.0, 24.0, 0.0, 1.0),
         (1, 22.0, 22.3, 0.0, 1.0), (50, 5.0, 7.0, 0.0, 1e-3), (1, 5.0, 5.3, 0.0, 1e-3)]
ELIMINATIONS = ["compiled", "gtsam"]


@pytest.fixture(scope="module", params=CASES,
                ids=["20Hz-2s", "1kHz-0.3s", "20Hz-2s-bridged", "20Hz-2s-grade", "1kHz-0.3s-grade",
                     "20Hz-2s-standstill", "1kHz-0.3s-standstill"])
def plain(request, short_drive):  # noqa: F811
    """One window, and its plain graph's solution and marginals."""
    factor, start_s, stop_s, bridge_sigma_mps2, standstill_ratio = request.param
    run, pre, inputs, folder = short_drive
    window = inputs.window(start_s, stop_s)
    moving = start_s > 10.0  # the drive stands for its first 10 s, and passes 5 m/s at 17 s
    assert np.any(window.accel_grade_coupling_per_s != 0, axis=1).all() == moving
    if factor > 1:
        window = _decimated(window, factor)
    if bridge_sigma_mps2 > 0:
        sigma, rate = np.zeros(len(window.gnss) + 1), np.zeros(len(window.gnss) + 1)
        sigma[3], rate[3] = bridge_sigma_mps2, 0.7
        window = dataclasses.replace(window, bridge_lf_sigma_mps2=sigma, bridge_lf_rate_per_s=rate)
    model = run.model
    if bridge_sigma_mps2 > 0:  # and L2's phase noisier than L1's: each row's frequency reaches every factor
        model = model.replace(phase_sigma_l2_ratio=2.5)
    if standstill_ratio != 1.0:
        assert window.standstill[2:-2].all()  # the window's intervals of epochs stand, but for its ends
        model = model.replace(standstill_rw_ratio=(standstill_ratio,) * 3, standstill_lf_ratio=0.3)
    forward = forward_filter(model, window, keep_steps=True)
    xs, _ = rts_smooth(forward, every_step=True)
    graph = build_event_graph(model, window, initial_states=xs)
    values, _ = gauss_newton(graph.graph, graph.initial)
    plain_P = chain_marginals(eliminate_in_time_order(graph.graph, values))
    return model, window, xs, graph, states(values, xs.shape[0]), plain_P


def _interval(plain, elimination):
    model, window, xs, graph, plain_x, plain_P = plain
    anchor_times = np.unique(np.concatenate([[graph.times[0]], [g.t_rel_s for g in window.gnss], [graph.times[-1]]]))
    anchors_in_plain = [int(np.argmin(np.abs(graph.times - t))) for t in anchor_times]
    built = build_interval_graph(model, window, anchor_initial=xs[anchors_in_plain], elimination=elimination)
    values, _ = gauss_newton(built.graph, built.initial)
    return built, values, anchors_in_plain


def _assert_same(mean, cov, plain_x, plain_P, k):
    assert np.abs(mean[POS] - plain_x[k, POS]).max() < ATOL_MEAN_M
    scale = np.sqrt(np.outer(np.diag(plain_P[k]), np.diag(plain_P[k])))
    assert (np.abs(cov - plain_P[k]) / scale)[:9, :9].max() < RTOL_COV


@pytest.mark.parametrize("elimination", ELIMINATIONS)
def test_interval_graph_equals_the_plain_graph(plain, elimination):
    model, window, xs, graph, plain_x, plain_P = plain
    built, values, anchors_in_plain = _interval(plain, elimination)
    anchor_P = chain_marginals(eliminate_in_time_order(built.graph, values))
    assert built.layout.count.size == built.anchor_times.size - 1
    np.testing.assert_allclose(built.anchor_times, graph.times[anchors_in_plain], atol=1e-12)
    for j, k in enumerate(anchors_in_plain):
        _assert_same(values.atVector(A(j)), anchor_P[j], plain_x, plain_P, k)


def test_reference_recovery_equals_the_plain_graph(plain):
    """Inside each interval GTSAM's Bayes nets give the eliminated states back exactly."""
    model, window, xs, graph, plain_x, plain_P = plain
    built, values, _ = _interval(plain, "gtsam")
    x_anchor, P_anchor, cross = anchor_solution(built, values)
    checked = 0
    for j, interval in enumerate(built.intervals):
        bayes_net, keys, times = interval.bayes_net, interval.keys, interval.times_rel_s
        if not keys:
            continue
        C = np.block([[P_anchor[j], cross[j]], [cross[j].T, P_anchor[j + 1]]])
        means, covs = recover_interval(bayes_net, keys, A(j), A(j + 1), x_anchor[j], x_anchor[j + 1], C)
        for t, m, P in zip(times, means, covs):
            _assert_same(m, P, plain_x, plain_P, int(np.argmin(np.abs(graph.times - t))))
            checked += 1
    assert checked > 20


def test_compiled_recovery_equals_the_plain_graph_at_every_sample(plain):
    """The compiled conditioned RTS step gives every sample (anchors' own samples included), and its
    marginal layout (12 variances, cov(v_e, v_n)) is the full covariance's."""
    model, window, xs, graph, plain_x, plain_P = plain
    built, values, _ = _interval(plain, "compiled")
    n = window.accel_t_rel_s.size
    x, P = sample_solution(built, *anchor_solution(built, values), n, covariance="full")
    _, P_marginal = sample_solution(built, *anchor_solution(built, values), n, covariance="marginal")
    rows = graph.output[graph.output >= 0]
    events = np.flatnonzero(graph.output >= 0)
    assert rows.size == n > 20
    for k, row in zip(events, rows):
        _assert_same(x[row], P[row], plain_x, plain_P, k)
    np.testing.assert_allclose(P_marginal, marginal_layout(P), rtol=0, atol=1e-15 * np.abs(P).max())
