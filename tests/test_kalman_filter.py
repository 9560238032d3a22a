"""The paper's forward filter: the RTS pass equals a dense solve, the fast path equals the plain one,
and on simulated drives errors sit inside their σ."""

import re

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from phasefusion.kalman_baseline.fast import forward_filter_fast
from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.problem import EstimationProblem, course_theta_rad, estimation_problem
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.kalman_baseline.solve import filter_run, nis_summary, u95_context
from phasefusion import cli
from phasefusion.gnss.preprocess import preprocess
from phasefusion.model import N_STATES
from phasefusion.run import load_run, write_model_file

from .simruns import simulated

ATOL_DENSE_MEAN_M = 6e-8  # RTS vs dense least squares, position (m): 1.3-3.1e-8 measured at 1 kHz, the dense side losing digits
RTOL_DENSE_COV = 1e-6
ATOL_FAST_POS_M = 1e-7  # compiled vs plain filter after 30 000 steps (different operation order)
RTOL_FAST_COV = 1e-5  # of σ_i σ_j: τ collapses from 22 m to mm at every GNSS epoch (cancellation)
# -2 log L (≈ 3000 here), prediction errors against the measurements' joint density: 3.6e-5 / 1.3e-5
# measured, the dense side's S spanning τ's 1e6 m² to the phase's 1e-6 m²
ATOL_LIKELIHOOD = 1e-3
ATOL_FAST_LIKELIHOOD = 1e-4  # compiled vs plain over 30 s (-2 log L ≈ -2.5e5): 3.1e-5 measured
MAX_START_VELOCITY_ERROR_MPS = 0.3  # filter, first 0.5 s of a moving start (measured 0.11 m/s; with the
# velocity unknown, σ 70 m/s, a WLTC start erred by 8.4 m/s)
MIN_GAP_COVERAGE = 0.95  # k=2, e and n inside the outage (measured 1.000 / 1.000)
MAX_GAP_RMS_M = 0.10  # horizontal, inside the outage (measured 0.065)
COLUMNS = ["e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps", "ae_mps2", "an_mps2", "au_mps2"]


@pytest.fixture(scope="module")
def short_drive(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "paper", 41, duration_s=30.0)
    run = load_run(result.run_toml)
    pre = preprocess(run)
    return run, pre, estimation_problem(run, pre), folder


def _truth_at(folder, t0_s, t_rel_s):
    truth = pd.read_parquet(folder / "truth.parquet")
    t = truth.gps_time_s.to_numpy() - t0_s
    return np.column_stack([np.interp(t_rel_s, t, truth[c]) for c in COLUMNS])


def _rows(array, keep):
    return None if array is None else array[keep]


def _dense_system(result, x0, P0):
    """The whole problem as one whitened least-squares system A x ≈ b over every step's state."""
    steps = result.steps
    K = len(steps)
    rows, rhs = [], []

    def block(coeffs, value, cov):
        W = np.linalg.inv(np.linalg.cholesky(cov))  # whitening
        A = np.zeros((cov.shape[0], K * N_STATES))
        for k, M in coeffs:
            A[:, k * N_STATES:(k + 1) * N_STATES] = W @ M
        rows.append(A)
        rhs.append(W @ value)

    block([(0, np.eye(N_STATES))], x0, P0)  # the prior at the first step (its Φ is the identity)
    for k, step in enumerate(steps):
        if k > 0:
            block([(k, np.eye(N_STATES)), (k - 1, -step.Phi)], np.zeros(N_STATES), step.Q)
        block([(k, step.H)], step.z_lin, step.R)
    return np.vstack(rows), np.concatenate(rhs)


def _joint_density(result, x0, P0):
    """-2 log N(z; H m, H C Hᵀ + R) of every step's z_lin stacked, with m, C the states' joint prior
    (x at the first step ~ N(x0, P0), then x_k = Φ_k x_(k-1) + w_k, w_k ~ N(0, Q_k))."""
    steps = result.steps
    K = len(steps)
    mean = np.zeros((K, N_STATES))
    C = np.zeros((K * N_STATES, K * N_STATES))
    for k, step in enumerate(steps):
        here = slice(k * N_STATES, (k + 1) * N_STATES)
        if k == 0:
            mean[0], C[here, here] = x0, P0
            continue
        before = slice((k - 1) * N_STATES, k * N_STATES)
        mean[k] = step.Phi @ mean[k - 1]
        C[here, :k * N_STATES] = step.Phi @ C[before, :k * N_STATES]  # cov(x_k, x_j), j < k
        C[:k * N_STATES, here] = C[here, :k * N_STATES].T
        C[here, here] = step.Phi @ C[before, before] @ step.Phi.T + step.Q
    rows = [step.H.shape[0] for step in steps]
    H = np.zeros((sum(rows), K * N_STATES))
    R = np.zeros((sum(rows), sum(rows)))
    offsets = np.concatenate([[0], np.cumsum(rows)])
    for k, step in enumerate(steps):
        r = slice(offsets[k], offsets[k + 1])
        H[r, k * N_STATES:(k + 1) * N_STATES] = step.H
        R[r, r] = step.R
    residual = np.concatenate([step.z_lin for step in steps]) - H @ mean.reshape(-1)
    S = H @ C @ H.T + R
    return float(residual @ np.linalg.solve(S, residual) + np.linalg.slogdet(2.0 * np.pi * S)[1])


def _dense_correction(A, b, x):
    """δ with x + δ the least-squares solution: the solve on the residual keeps its precision.

    Solving A x ≈ b outright loses ~10 digits here (whitened by Q(1 ms) the position columns are
    1e8 times the clock's); the correction δ = argmin |A δ - (b - A x)| is small when x is already
    the solution, and its own error is relative to it. Columns are equilibrated first.
    """
    D = 1.0 / np.linalg.norm(A, axis=0)
    delta, *_ = np.linalg.lstsq(A * D, b - A @ x, rcond=None)
    R = np.linalg.qr(A * D, mode="r")
    R_inv = np.linalg.solve(R, np.eye(R.shape[0]))
    return delta * D, (D[:, None] * (R_inv @ R_inv.T)) * D[None, :]  # (AᵀA)⁻¹ = D R⁻¹R⁻ᵀ D


def _decimated(inputs: EstimationProblem, factor: int):
    return EstimationProblem(inputs.t0_s, inputs.accel_t_rel_s[::factor], inputs.accel_enu_mps2[::factor],
                        inputs.theta_rad[::factor], inputs.gnss[::4], inputs.gnss_interval_s * 4,
                        accel_grade_coupling_per_s=_rows(inputs.accel_grade_coupling_per_s, slice(None, None, factor)))


@pytest.mark.parametrize("start_s, stop_s, factor", [
    (5.0, 5.12, 1),  # 1 kHz: 120 accelerometer samples and 3 GNSS epochs
    (5.0, 7.0, 50),  # accelerometer at 20 Hz, GNSS at 5 Hz: larger steps, the same algebra
    (22.0, 22.12, 1),  # moving at about 15 m/s: the road's grade coupled to v_u (GRADE_COUPLING_SPEEDS_MPS)
    (22.0, 24.0, 50),
])
def test_rts_equals_the_dense_solve(short_drive, start_s, stop_s, factor):
    """DESIGN.md invariant 1 on the filter's own linearisation: RTS = dense least squares."""
    run, pre, inputs, folder = short_drive
    window = inputs.window(start_s, stop_s)
    if factor > 1:
        window = _decimated(window, factor)
    assert len(window.gnss) >= 2
    result = forward_filter(run.model, window, keep_steps=True)
    xs, Ps = rts_smooth(result, every_step=True)
    x0, P0 = window.initial_state(run.model, result.steps[0].t)
    A, b = _dense_system(result, x0, P0)
    delta, cov = _dense_correction(A, b, xs.reshape(-1))
    delta = delta.reshape(-1, N_STATES)
    assert np.abs(delta[:, :3]).max() < ATOL_DENSE_MEAN_M  # the RTS means are the dense solution
    for k in range(len(result.steps)):
        block = cov[k * N_STATES:(k + 1) * N_STATES, k * N_STATES:(k + 1) * N_STATES][:9, :9]
        np.testing.assert_allclose(Ps[k][:9, :9], block, rtol=RTOL_DENSE_COV, atol=RTOL_DENSE_COV * np.abs(block).max())
    np.testing.assert_array_equal(xs[-1], result.x[-1])  # the last smoothed state is the filtered one


@pytest.mark.parametrize("start_s, stop_s, differences, accelerometer", [
    (5.0, 5.12, "single", True), (22.0, 22.12, "single", True), (5.0, 5.12, "double", True),
    (5.0, 7.0, "single", False),  # GNSS-only: 40 epochs
], ids=["standing", "moving", "double-differences", "gnss-only"])
def test_log_likelihood_is_the_measurements_joint_density(short_drive, start_s, stop_s, differences, accelerometer):
    """The filter's -2 log L (prediction errors, every update) is the joint Gaussian density of all the
    measurements on its linearisation, what ``phasefusion.likelihood`` maximises."""
    run, pre, inputs, folder = short_drive
    window = inputs.window(start_s, stop_s)
    if not accelerometer:
        window = EstimationProblem(window.t0_s, None, None, None, window.gnss, window.gnss_interval_s)
    result = forward_filter(run.model, window, differences, keep_steps=True)
    x0, P0 = window.initial_state(run.model, result.steps[0].t)
    assert abs(result.neg2_log_likelihood - _joint_density(result, x0, P0)) < ATOL_LIKELIHOOD


# the drive stands for its first 10 s: a standstill's α a thousandth of the driving's (standstill_rw_ratio)
# and its a_lf σ 0.3 (standstill_lf_ratio)
@pytest.mark.parametrize("l2_ratio, standstill_ratio", [(1.0, 1.0), (2.5, 1.0), (1.0, 1e-3)],
                         ids=["L2-as-L1", "L2-noisier", "standstill"])
def test_fast_filter_equals_the_plain_one(short_drive, l2_ratio, standstill_ratio):
    run, pre, inputs, folder = short_drive
    model = run.model.replace(phase_sigma_l2_ratio=l2_ratio, standstill_rw_ratio=(standstill_ratio,) * 3,
                              standstill_lf_ratio=min(1.0, 300.0 * standstill_ratio))  # a_lf's σ there 0.3 of it
    plain = forward_filter(model, inputs)
    fast = forward_filter_fast(model, inputs)
    np.testing.assert_allclose(fast.x[:, :3], plain.x[:, :3], atol=ATOL_FAST_POS_M)
    scale = np.sqrt(np.einsum("nii->ni", plain.P))
    # covariances compared relative to σ_i σ_j: near-zero cross terms carry no relative precision
    assert (np.abs(fast.P - plain.P) / (scale[:, :, None] * scale[:, None, :])).max() < RTOL_FAST_COV
    np.testing.assert_array_equal(fast.status, plain.status)
    np.testing.assert_allclose(fast.nis, plain.nis, rtol=1e-5)
    assert abs(fast.neg2_log_likelihood - plain.neg2_log_likelihood) < ATOL_FAST_LIKELIHOOD


def test_accuracy_and_honest_uncertainty_on_a_drive(short_drive):
    run, pre, inputs, folder = short_drive
    result = forward_filter_fast(run.model, inputs)
    truth = _truth_at(folder, pre.t0_s, result.t_rel_s)
    error = result.x[:, :9] - truth
    sd = np.sqrt(np.einsum("nii->ni", result.P[:, :9, :9]))
    horizontal = np.sqrt(np.mean(error[:, 0] ** 2 + error[:, 1] ** 2))
    assert horizontal <= 0.01  # the issue: horizontal position RMS ≤ 1 cm
    speed = np.hypot(result.x[:, 3], result.x[:, 4])
    speed_error_kmh = 3.6 * (speed - np.hypot(truth[:, 3], truth[:, 4]))
    assert np.sqrt(np.mean(speed_error_kmh**2)) <= 0.1  # speed RMS ≤ 0.1 km/h
    coverage = np.mean(np.abs(error) <= 2 * sd, axis=0)
    # k = 2 covers at least 90 % horizontally with the default model (conservative phase σ); the
    # vertical needs the tuned α_u of the road's hills (issue 5's `tune`), not checked here
    assert np.all(coverage[[0, 1, 3, 4]] >= 0.90)


def test_smoother_is_more_certain_than_the_filter(short_drive):
    run, pre, inputs, folder = short_drive
    window = inputs.window(10.0, 11.0)
    result = forward_filter(run.model, window, keep_steps=True)
    _, Ps = rts_smooth(result)
    for P_f, P_s in zip(result.P, Ps):  # P_s ≤ P_f in the matrix order (DESIGN.md invariant 3)
        assert np.linalg.eigvalsh(P_f - P_s).min() >= -1e-12 * np.abs(P_f).max()


def test_course_over_ground_is_held_when_slow():
    t = np.arange(10.0)
    v = np.zeros((10, 3))
    v[:4, 1] = 5.0  # north at 5 m/s
    v[4:7, :2] = 0.1  # crawling: course undefined
    v[7:, 0] = 5.0  # east
    theta = course_theta_rad(t, v, np.array([2.0, 5.0, 6.5, 8.5]), np.radians(2.0))
    np.testing.assert_allclose(np.degrees(theta), [92.0, 92.0, 92.0 - 90.0 * 0.5, 2.0], atol=1e-9)


def test_filter_command_writes_a_solution(short_drive, tmp_path, capsys):
    run, pre, inputs, folder = short_drive
    out = tmp_path / "solution.parquet"
    assert cli.main(["filter", str(run.path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "expanded uncertainty (k=2)" in text and "wrote" in text
    # the run's own model is the untuned defaults: said so, not set beside the paper's ±0.2 km/h
    assert run.model.untuned and u95_context(True) in text and "the paper" not in text
    model_file = write_model_file(run.model.replace(accel_rw_psd_m2ps5=(1.0, 1.0, 0.1)), tmp_path / "model.toml")
    assert cli.main(["filter", str(run.path), "--model", str(model_file), "--out", str(tmp_path / "tuned.parquet")]) == 0
    text = capsys.readouterr().out
    assert u95_context(False) in text and "untuned" not in text
    table = pd.read_parquet(out)
    assert len(table) == len(inputs.accel_t_rel_s)
    assert set(table.status) <= {"fixed", "coast", "init"}
    fr = filter_run(run, smooth_rts=True, pre=pre)
    assert (fr.solution.sd_speed_kmh.median() < pd.read_parquet(out).sd_speed_kmh.median())


def test_marginal_covariances_give_the_same_solution(short_drive):
    """`filter` keeps only variances and cov(v_e, v_n): its table equals the one from full P."""
    from phasefusion.tables import solution_table

    run, pre, inputs, folder = short_drive
    full = forward_filter_fast(run.model, inputs)
    marginal = forward_filter_fast(run.model, inputs, covariance="marginal")
    a = solution_table(pre.t0_s + full.t_rel_s, full.x, full.P, full.status)
    b = solution_table(pre.t0_s + marginal.t_rel_s, marginal.x, marginal.P, marginal.status)
    numeric = [c for c in a.columns if c != "status"]
    np.testing.assert_allclose(b[numeric].to_numpy(), a[numeric].to_numpy(), rtol=1e-12, atol=0)


def test_outage_coasts_on_the_accelerometers_honestly(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "outage", 43, duration_s=60.0)
    run = load_run(result.run_toml)
    pre = preprocess(run)
    inputs = estimation_problem(run, pre)
    out = forward_filter_fast(run.model, inputs)
    full = meta["rover_blocked"][0]
    clock = meta["clocks"]["rover"]["bias_s"]
    inside = (out.t_rel_s > full["start_rel_s"] - clock + 0.1) & (out.t_rel_s < full["end_rel_s"] - clock)
    assert set(out.status[inside]) == {"coast"}
    truth = _truth_at(folder, pre.t0_s, out.t_rel_s[inside])
    error = out.x[inside, :6] - truth[:, :6]
    sd = np.sqrt(np.einsum("nii->ni", out.P[inside][:, :6, :6]))
    assert np.mean(np.abs(error[:, [0, 1, 3, 4]]) <= 2 * sd[:, [0, 1, 3, 4]]) >= 0.95  # inside ±2σ
    horizontal_sd = np.hypot(sd[:, 0], sd[:, 1])
    assert horizontal_sd[-1] > 10 * horizontal_sd[0]  # σ grows through the 8 s without GNSS
    assert np.all(np.diff(horizontal_sd) > -1e-12)


def test_double_differences_give_the_single_difference_answer(short_drive):
    """With τ free (its random walk is 1e4 m²/s), SD and DD carry the same position information."""
    run, pre, inputs, folder = short_drive
    window = inputs.window(5.0, 8.0)
    sd = forward_filter(run.model, window)
    dd = forward_filter(run.model, window, differences="double")
    difference = sd.x[:, :3] - dd.x[:, :3]
    assert np.sqrt(np.mean(difference**2)) < 2e-4  # 0.2 mm


def test_filter_inputs_equal_a_plain_group_per_epoch(short_drive):
    """The sliced epochs equal the obvious pandas groupby (the reference the fast path replaced)."""
    run, pre, inputs, folder = short_drive
    m = pre.measurements
    fixed = m[m.fixed & (m.elevation_rad >= np.radians(run.model.elevation_mask_deg)) & np.isfinite(m.phase_m)]
    expected = [(epoch, rows) for epoch, rows in fixed.groupby("epoch", sort=True) if rows.prn.nunique() >= 4]
    assert len(inputs.gnss) == len(expected) > 0
    for got, (epoch, rows) in zip(inputs.gnss, expected):
        assert got.t_rel_s == pre.epochs.t_rel_s.iloc[epoch]
        np.testing.assert_array_equal(got.z_m, rows.phase_m.to_numpy())
        np.testing.assert_array_equal(got.sat_rov_enu_m, rows[["sat_rov_e_m", "sat_rov_n_m", "sat_rov_u_m"]].to_numpy())
        np.testing.assert_array_equal(got.sat_ref_enu_m, rows[["sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m"]].to_numpy())
        np.testing.assert_array_equal(got.fixed_baseline_enu_m, pre.epochs[["e_m", "n_m", "u_m"]].iloc[epoch].to_numpy(float))


def test_the_smoother_is_honest_through_an_outage_whose_grade_is_bridged(tmp_path_factory):
    """8 s without GNSS at 90 km/h, tuned: the RTS pass (= the batch smoother) covers its error inside the
    outage, where with the bridged grade taken as known it covered 3 % of north and 2 % of speed
    (bench/outage_gap.py, seed 43); its error there falls from 17 to 7 cm."""
    import dataclasses

    from phasefusion.eval.metrics import truth_at
    from phasefusion.kalman_baseline.fast_rts import rts_smooth_fast
    from phasefusion.tuning import identify_run

    result, meta, folder = simulated(tmp_path_factory, "outage", 43, duration_s=60.0)
    run = load_run(result.run_toml)
    pre = preprocess(run)
    model = identify_run(run, pre).apply(run.model)
    inputs = estimation_problem(run, pre)
    (bridge,) = inputs.restoration.bridges
    t = inputs.accel_t_rel_s
    inside = (t > bridge.t_begin_s) & (t < bridge.t_end_s)
    truth = truth_at(run.truth, t[inside] + inputs.t0_s)
    for these, honest in ((inputs, True), (dataclasses.replace(inputs, bridge_lf_sigma_mps2=None), False)):
        _, x, P = rts_smooth_fast(model, these)
        error = x[inside, :2] - truth[["e_m", "n_m"]].to_numpy()
        covered = np.mean(np.abs(error) <= 2 * np.sqrt(P[inside, :2]), axis=0)
        assert np.all(covered >= MIN_GAP_COVERAGE) == honest
        if honest:
            assert np.sqrt(np.mean(np.sum(error**2, axis=1))) < MAX_GAP_RMS_M


def test_a_window_cuts_samples_epochs_and_couplings_alike(short_drive):
    run, pre, inputs, folder = short_drive
    window = inputs.window(10.0, 12.0, outage_s=(10.5, 11.0))
    t, t_gnss = inputs.accel_t_rel_s, inputs.gnss_t_rel_s
    keep = (t >= 10.0) & (t < 12.0)
    assert window.accel_t_rel_s.size == keep.sum() == 2000  # 1 kHz
    assert np.array_equal(window.accel_enu_mps2, inputs.accel_enu_mps2[keep])
    assert np.array_equal(window.theta_rad, inputs.theta_rad[keep])
    assert np.array_equal(window.accel_grade_coupling_per_s, inputs.accel_grade_coupling_per_s[keep])
    expected = t_gnss[(t_gnss >= 10.0) & (t_gnss < 12.0) & ~((t_gnss >= 10.5) & (t_gnss < 11.0))]
    assert np.array_equal(window.gnss_t_rel_s, expected) and expected.size == 30  # 40 epochs at 20 Hz, 10 cut
    assert window.restoration is None and window.bridge_lf_sigma_mps2 is None


NIS_EPOCHS = 4000  # χ² draws: the median's sampling error is then about 0.01 of a unit NIS
NIS_ROWS = 14
ATOL_NIS_MEDIAN = 0.03


def _nis_figures(line: str) -> tuple[float, float, float, float]:
    """(median, 95th percentile, honest median, honest 95th) read back from ``nis_summary``'s line."""
    numbers = [float(v) for v in re.findall(r"\d+\.\d+", line)]
    return numbers[0], numbers[1], numbers[2], numbers[3]


def test_the_nis_summary_is_a_distribution_that_one_startup_epoch_cannot_move():
    """NIS of an honest filter is χ²_m: its median and 95th percentile per row are those of χ²_m/m,
    and one epoch of NIS 10⁴ (the start-up) leaves them where they are, which the mean would not."""
    rng = np.random.default_rng(16)
    nis = rng.chisquare(NIS_ROWS, NIS_EPOCHS)
    dof = np.full(NIS_EPOCHS, NIS_ROWS)
    median, p95, honest_median, honest_p95 = _nis_figures(nis_summary(nis, dof))
    assert honest_median == pytest.approx(stats.chi2.median(NIS_ROWS) / NIS_ROWS, abs=0.005)
    assert honest_p95 == pytest.approx(stats.chi2.ppf(0.95, NIS_ROWS) / NIS_ROWS, abs=0.005)
    assert median == pytest.approx(honest_median, abs=ATOL_NIS_MEDIAN)
    assert p95 == pytest.approx(honest_p95, abs=3 * ATOL_NIS_MEDIAN)
    nis[0] = 1e4
    assert _nis_figures(nis_summary(nis, dof))[0] == pytest.approx(median, abs=0.01)
    assert np.mean(nis / dof) > honest_median + 0.1  # what the mean printed would have said
    assert nis_summary(np.empty(0), np.empty(0)) == "no NIS (no GNSS update)"


def test_a_moving_start_takes_the_next_epochs_velocity(short_drive):
    """The first epoch has no central difference: the prior's velocity is the next epoch's where it
    follows within two intervals, so a filter that starts moving does not begin metres per second off."""
    import dataclasses

    from phasefusion.problem import MAX_SPEED_MPS

    run, _, inputs, folder = short_drive
    window = inputs.window(22.0, 26.0)  # moving
    first = dataclasses.replace(window.gnss[0], velocity_enu_mps=np.full(3, np.nan))
    started = dataclasses.replace(window, gnss=(first,) + window.gnss[1:])
    x0, P0 = started.initial_state(run.model, first.t_rel_s)
    np.testing.assert_array_equal(x0[3:6], window.gnss[1].velocity_enu_mps)
    np.testing.assert_allclose(np.diag(P0)[3:6], run.model.init_sigma_vel_mps**2)
    result = forward_filter_fast(run.model, started)
    early = result.t_rel_s < first.t_rel_s + 0.5
    error = result.x[early, 3:5] - _truth_at(folder, inputs.t0_s, result.t_rel_s[early])[:, 3:5]
    assert np.abs(error).max() < MAX_START_VELOCITY_ERROR_MPS
    later = dataclasses.replace(window, gnss=(first,) + window.gnss[3:])  # the next epoch 3 intervals on
    _, P0 = later.initial_state(run.model, first.t_rel_s)
    np.testing.assert_allclose(np.diag(P0)[3:6], MAX_SPEED_MPS**2)
