"""The compiled, checkpointed RTS pass equals the plain one, rts_smooth(forward_filter(..., keep_steps=True)):
single and double differences, full and marginal covariances, and through a GNSS outage cut into pieces."""

import dataclasses

import numpy as np
import pytest

from phasefusion.kalman_baseline.fast import _propagate, filter_parameters, forward_filter_checkpointed
from phasefusion.kalman_baseline.fast_rts import rts_backward, rts_smooth_fast
from phasefusion.model import marginal_layout
from phasefusion.kalman_baseline.filter import FilterResult, FilterStep, forward_filter
from phasefusion.problem import EstimationProblem, estimation_problem
from phasefusion.schedule import process_schedule
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run

# Against the plain path end to end the compiled forward filter's own rounding dominates: its
# single-difference update differs from the plain one by up to 1e-4 of σσ (τ collapses from metres
# to millimetres at every epoch, test_kalman_filter.RTOL_FAST_COV) and, coasting 6 s, by 2 µm.
# Measured on these windows (max over every sample): single differences 3.0e-8 m (9.5e-8 m through
# the outage), 7.2e-6 of σσ, 1.9e-6 σ over all 12 states; double differences 3.4e-9 m, 2.6e-8 of
# σσ, 9.0e-7 σ.
ATOL_MEAN_SD_M = 3e-7
RTOL_COV_SD = 2e-5  # of σ_i σ_j: near-zero cross terms carry no relative precision
ATOL_MEAN_DD_M = 1e-8
RTOL_COV_DD = 1e-7
RTOL_MEAN_SIGMA = 5e-6  # every state's difference in units of its smoothed σ
# The backward pass alone, against rts_smooth over the compiled filter's own steps (the same x, P,
# x⁻, P⁻; only the recursion's arithmetic differs, Cholesky against LU, each solve good to 1e-14):
# measured 2.5e-12 m, 7.5e-10 σ over all states, and 3.3e-8 of σσ in the first 0.2 s, where
# P^s = P + C (P^s - P⁻) Cᵀ takes the prior's decimetres down to centimetres (a cancellation of
# digits); 2e-13 of σσ after it.
ATOL_RECURSION_M = 1e-11
RTOL_RECURSION_MEAN_SIGMA = 3e-9
RTOL_RECURSION_COV = 1e-7
CHUNK_SAMPLES = 1000  # cuts the 6 s outage into six pieces
BRIDGE_LF_SIGMA_MPS2 = 0.1  # a bridge's own a_lf process, as on the `outage` drives (σ 0.008-0.22 m/s²,
BRIDGE_LF_RATE_PER_S = 0.7  # 1/B 1.2-1.9 s: bench/outage_gap.py)
STANDSTILL_SD_RATIO = 0.3  # v_u's σ at a standstill with a thousandth of the α, over the single α's: median 0.19


@pytest.fixture(scope="module")
def clean_inputs(paper_clean):
    result, meta, folder = paper_clean
    run = load_run(result.run_toml)
    return run.model, estimation_problem(run, preprocess(run))


def _bridged(inputs: EstimationProblem, gap_s, sigma_mps2, rate_per_s=None):
    """The inputs with the interval of GNSS epochs across gap_s bridged: a_lf's own (σ_b, B_b) there."""
    sigma, rate = np.zeros(len(inputs.gnss) + 1), np.zeros(len(inputs.gnss) + 1)
    sigma[inputs.interval_of(gap_s[1])] = sigma_mps2
    rate[inputs.interval_of(gap_s[1])] = BRIDGE_LF_RATE_PER_S if rate_per_s is None else rate_per_s
    return dataclasses.replace(inputs, bridge_lf_sigma_mps2=sigma, bridge_lf_rate_per_s=rate)


def _in_sigmas(x, x_ref, P_ref):
    """max |x - x_ref| / σ over all samples and states, σ from P_ref (n, 12, 12)."""
    return float((np.abs(x - x_ref) / np.sqrt(np.einsum("nii->ni", P_ref))).max())


def _relative_to_sigmas(P, P_ref):
    """max |P - P_ref| / (σ_i σ_j) over all samples, σ from P_ref (n, 12, 12)."""
    sd = np.sqrt(np.einsum("nii->ni", P_ref))
    return float((np.abs(P - P_ref) / (sd[:, :, None] * sd[:, None, :])).max())


def _compiled_steps(model, inputs, forward, checkpoints) -> FilterResult:
    """The compiled forward pass as rts_smooth's steps: its own x, P, its x⁻, P⁻ (by its kernel), Φ(Δt)."""
    params = filter_parameters(model)[:4]
    t_acc = inputs.accel_t_rel_s
    steps = []

    def step(t, dt, x_prev, P_prev, x, P, output):
        x_pred, P_pred = x_prev.copy(), P_prev.copy()
        _propagate(x_pred, P_pred, dt, *params)
        steps.append(FilterStep(t=t, Phi=model.discretize(dt)[0], x_pred=x_pred, P_pred=P_pred, x=x, P=P, output=output))

    ck = checkpoints
    x, P, t = ck.x[0], ck.P[0], ck.t_rel_s[0]
    for p in range(ck.start.size):
        for k in range(ck.start[p], ck.stop[p]):
            step(t_acc[k], t_acc[k] - t, x, P, forward.x[k], forward.P[k], k)
            x, P, t = forward.x[k], forward.P[k], t_acc[k]
        if ck.gnss[p] >= 0:
            t_gnss = forward.gnss_t_rel_s[ck.gnss[p]]
            step(t_gnss, max(t_gnss - t, 0.0), x, P, ck.x[p + 1], ck.P[p + 1], -1)
            x, P, t = ck.x[p + 1], ck.P[p + 1], t_gnss
    return FilterResult(forward.t_rel_s, forward.x, forward.P, forward.status, forward.gnss_t_rel_s, forward.nis,
                        forward.nis_dof, steps)


@pytest.fixture(scope="module", params=["single", "double"])
def smoothed(request, clean_inputs):
    """(differences, inputs, plain (x^s, P^s), compiled full (forward, x^s, P^s)) on 10-25 s of the drive."""
    model, inputs = clean_inputs
    window = inputs.window(10.0, 25.0)
    plain = rts_smooth(forward_filter(model, window, request.param, keep_steps=True))
    return request.param, model, window, plain, rts_smooth_fast(model, window, request.param, covariance="full")


def test_compiled_rts_equals_the_plain_one(smoothed):
    differences, model, window, (x_plain, P_plain), (forward, x_s, P_s) = smoothed
    atol_m, rtol = (ATOL_MEAN_SD_M, RTOL_COV_SD) if differences == "single" else (ATOL_MEAN_DD_M, RTOL_COV_DD)
    assert np.abs(x_s[:, :3] - x_plain[:, :3]).max() < atol_m
    assert _in_sigmas(x_s, x_plain, P_plain) < RTOL_MEAN_SIGMA
    assert _relative_to_sigmas(P_s, P_plain) < rtol
    # the smoothing did something: the mid-window speed σ is well below the filter's
    assert np.median(P_s[:, 4, 4] / forward.P[:, 4, 4]) < 0.5


def test_marginal_layout_is_the_full_one(smoothed):
    differences, model, window, plain, (forward, x_s, P_s) = smoothed
    _, x_m, P_m = rts_smooth_fast(model, window, differences, covariance="marginal")
    np.testing.assert_array_equal(x_m, x_s)  # the same arithmetic, only fewer numbers kept
    np.testing.assert_array_equal(P_m, marginal_layout(P_s))


def test_backward_pass_equals_rts_over_the_compiled_steps(smoothed):
    """Isolates the recursion: the same forward states in, only LU against Cholesky differs."""
    differences, model, window, plain, compiled = smoothed
    forward, checkpoints = forward_filter_checkpointed(model, window, differences, covariance="full")
    x_s, P_s = rts_backward(model, window, forward, checkpoints, covariance="full")
    x_ref, P_ref = rts_smooth(_compiled_steps(model, window, forward, checkpoints))
    assert np.abs(x_s[:, :3] - x_ref[:, :3]).max() < ATOL_RECURSION_M
    assert _in_sigmas(x_s, x_ref, P_ref) < RTOL_RECURSION_MEAN_SIGMA
    assert _relative_to_sigmas(P_s, P_ref) < RTOL_RECURSION_COV


@pytest.mark.parametrize("bridge_sigma_mps2", [0.0, BRIDGE_LF_SIGMA_MPS2], ids=["grade-known", "grade-bridged"])
def test_rts_through_an_outage_cut_into_pieces(clean_inputs, bridge_sigma_mps2):
    """6 s without GNSS (longer than a piece): the same answer as the plain pass and as uncut pieces,
    also where the outage's a_lf has its own σ (a bridged road grade)."""
    model, inputs = clean_inputs
    gap_s = (15.0, 21.0)
    window = _bridged(inputs.window(12.0, 24.0, gap_s), gap_s, bridge_sigma_mps2)
    x_plain, P_plain = rts_smooth(forward_filter(model, window, keep_steps=True))
    forward, x_s, P_s = rts_smooth_fast(model, window, covariance="full", chunk_samples=CHUNK_SAMPLES)
    uncut, x_uncut, P_uncut = rts_smooth_fast(model, window, covariance="full")
    np.testing.assert_array_equal(x_s, x_uncut)  # checkpoints inside the gap change no arithmetic
    np.testing.assert_array_equal(P_s, P_uncut)
    assert forward.neg2_log_likelihood == uncut.neg2_log_likelihood  # summed in the same order
    assert np.abs(x_s[:, :3] - x_plain[:, :3]).max() < ATOL_MEAN_SD_M
    assert _in_sigmas(x_s, x_plain, P_plain) < RTOL_MEAN_SIGMA
    assert _relative_to_sigmas(P_s, P_plain) < RTOL_COV_SD
    inside = (forward.t_rel_s > gap_s[0] + 0.5) & (forward.t_rel_s < gap_s[1] - 0.5)
    assert set(forward.status[inside]) == {"coast"}
    sd_filtered = np.sqrt(forward.P[inside, 0, 0] + forward.P[inside, 1, 1])
    sd_smoothed = np.sqrt(P_s[inside, 0, 0] + P_s[inside, 1, 1])
    # the filter's σ grows to the end of the gap; the smoother's, knowing the fix after it, peaks inside
    assert np.argmax(sd_filtered) == sd_filtered.size - 1
    assert sd_smoothed[-1] < 0.5 * sd_filtered[-1]
    assert 0.25 * sd_smoothed.size < np.argmax(sd_smoothed) < 0.75 * sd_smoothed.size
    if bridge_sigma_mps2 > 0:  # the bridge's error widens both, on the plain path as on the compiled
        known = inputs.window(12.0, 24.0, gap_s)
        P_known = forward_filter(model, known).P[inside]
        assert np.all(forward.P[inside, 0, 0] >= P_known[:, 0, 0])
        assert forward.P[inside, 0, 0][-1] > P_known[-1, 0, 0]  # (by 1 %: this model's own σ_lf is 0.5)


def test_a_bridged_interval_takes_the_bridges_own_gauss_markov(clean_inputs):
    """Over the outage a_lf takes the bridge's rate and σ² = σ_lf² + σ_b² (eq. 16); elsewhere the model's."""
    model, inputs = clean_inputs
    gap_s = (15.0, 21.0)
    window = _bridged(inputs.window(12.0, 24.0, gap_s), gap_s, BRIDGE_LF_SIGMA_MPS2, BRIDGE_LF_RATE_PER_S)
    j = window.interval_of(gap_s[1])
    schedule = process_schedule(model, window)
    sigma, rate = schedule.lf_sigma_mps2, schedule.lf_rate_per_s
    assert rate[j] == BRIDGE_LF_RATE_PER_S
    np.testing.assert_allclose(sigma[j] ** 2, model.lf_sigma_mps2**2 + BRIDGE_LF_SIGMA_MPS2**2, rtol=1e-14)
    np.testing.assert_array_equal(np.delete(sigma, j), model.lf_sigma_mps2)  # the grade is known elsewhere
    np.testing.assert_array_equal(np.delete(rate, j), model.lf_rate_per_s)


def test_gnss_epochs_after_the_last_accelerometer_sample(clean_inputs):
    """A log whose GNSS outlasts the accelerometer: the epochs after the last sample are pieces with
    no samples, and the compiled filter and RTS take them as the plain ones do."""
    model, inputs = clean_inputs
    window = inputs.window(12.0, 14.0)
    samples = inputs.window(12.0, 13.0)  # the accelerometer stops a second before the GNSS
    window = dataclasses.replace(samples, gnss=window.gnss)
    x_plain, P_plain = rts_smooth(forward_filter(model, window, keep_steps=True))
    _, x_s, P_s = rts_smooth_fast(model, window, covariance="full")
    assert np.abs(x_s[:, :3] - x_plain[:, :3]).max() < ATOL_MEAN_SD_M
    assert _relative_to_sigmas(P_s, P_plain) < RTOL_COV_SD


def test_compiled_rts_through_a_standstill_equals_the_plain_one(clean_inputs):
    """A standstill's α (a thousandth of the driving's) and a_lf σ (0.3 of it) over the intervals it
    spans, and the drive's start out of it: the compiled pass takes each piece's own α and σ_lf as the
    plain one takes each interval's."""
    model, inputs = clean_inputs
    model = model.replace(standstill_rw_ratio=(1e-3,) * 3, standstill_lf_ratio=0.3)
    window = inputs.window(4.0, 16.0)
    assert 0.2 < window.standstill.mean() < 0.8  # stands, then drives
    x_plain, P_plain = rts_smooth(forward_filter(model, window, keep_steps=True))
    forward, x_s, P_s = rts_smooth_fast(model, window, covariance="full", chunk_samples=CHUNK_SAMPLES)
    assert np.abs(x_s[:, :3] - x_plain[:, :3]).max() < ATOL_MEAN_SD_M
    assert _in_sigmas(x_s, x_plain, P_plain) < RTOL_MEAN_SIGMA
    assert _relative_to_sigmas(P_s, P_plain) < RTOL_COV_SD
    # and the standstill's α took: v_u's smoothed σ there is a fraction of the single α's
    _, _, P_single = rts_smooth_fast(model.replace(standstill_rw_ratio=(1.0,) * 3, standstill_lf_ratio=1.0), window,
                                     covariance="full")
    still = window.standstill[window.interval_of(forward.t_rel_s)]
    assert np.median(np.sqrt(P_s[still, 5, 5] / P_single[still, 5, 5])) < STANDSTILL_SD_RATIO
