"""Measurement models: accelerometer (eq. 1, 15), single and double differences (eq. 4)."""

import numpy as np
import pytest

from phasefusion import measurements as meas
from phasefusion.frames import rotation_T
from phasefusion.model import ACC, ACC_LF, CLOCK, POS, StateModel

from .geometry import satellites_enu, state
from .numerical import numerical_jacobian

RTOL_JACOBIAN = 1e-7  # analytic vs central-difference Jacobian, relative to the largest entry
STEP_POS_M = 1.0  # ranges are ~2e7 m: a 1 m step keeps the rounding error of h near 2e-9
RTOL_INFORMATION = 1e-9  # SD (τ eliminated) vs DD position information
MODEL = StateModel()
SEEDS = range(5)


def _check_jacobian(f, H, x):
    steps = np.full(12, 1e-3)
    steps[POS] = STEP_POS_M
    H_num = numerical_jacobian(f, x, steps)
    scale = np.abs(H).max()
    assert np.abs(H - H_num).max() <= RTOL_JACOBIAN * scale


@pytest.mark.parametrize("seed", SEEDS)
def test_single_difference_jacobian(seed):
    rng = np.random.default_rng(seed)
    sats = satellites_enu(rng)
    sat_rov = sats + rng.normal(0, 50.0, sats.shape)  # transmit-time difference moves the satellite
    x = state(rng)
    sd = meas.single_difference(MODEL, x, sats, sat_rov)
    _check_jacobian(lambda y: meas.single_difference(MODEL, y, sats, sat_rov).prediction, sd.H, x)
    expected = np.linalg.norm(sat_rov - x[POS], axis=1) - np.linalg.norm(sats, axis=1) + x[CLOCK]
    np.testing.assert_allclose(sd.prediction, expected, rtol=0, atol=1e-8)


@pytest.mark.parametrize("seed", SEEDS)
def test_double_difference_jacobian_and_covariance(seed):
    rng = np.random.default_rng(100 + seed)
    sats = satellites_enu(rng)
    x = state(rng)
    dd = meas.double_difference(MODEL, x, sats, sats)
    _check_jacobian(lambda y: meas.double_difference(MODEL, y, sats, sats).prediction, dd.H, x)
    sd = meas.single_difference(MODEL, x, sats, sats)
    D = dd.D
    assert np.array_equal(dd.R, D @ sd.R @ D.T)
    # D R Dᵀ: the reference satellite's variance is on every element, its own on the diagonal
    var = np.diag(sd.R)
    expected = np.full((len(sats) - 1,) * 2, var[dd.reference]) + np.diag(var[dd.targets])
    np.testing.assert_allclose(dd.R, expected, rtol=1e-15)
    np.testing.assert_allclose(dd.prediction, sd.prediction[dd.targets] - sd.prediction[dd.reference], atol=1e-8)


def test_double_difference_cancels_the_clock():
    rng = np.random.default_rng(7)
    sats = satellites_enu(rng)
    x = state(rng)
    y = x.copy()
    y[CLOCK] += 1234.5
    a = meas.double_difference(MODEL, x, sats, sats)
    b = meas.double_difference(MODEL, y, sats, sats)
    np.testing.assert_allclose(a.prediction, b.prediction, rtol=0, atol=1e-7)
    assert not a.H[:, CLOCK].any()


def test_reference_satellite_is_highest():
    rng = np.random.default_rng(3)
    sats = satellites_enu(rng, n_sats=9)
    elevation = np.arcsin(sats[:, 2] / np.linalg.norm(sats, axis=1))
    dd = meas.double_difference(MODEL, np.zeros(12), sats, sats)
    assert dd.reference == int(np.argmax(elevation))
    assert list(dd.targets) == [i for i in range(9) if i != dd.reference]
    chosen = meas.double_difference(MODEL, np.zeros(12), sats, sats, reference=2)
    assert chosen.reference == 2 and 2 not in chosen.targets


@pytest.mark.parametrize("seed", SEEDS)
def test_sd_and_dd_carry_the_same_position_information(seed):
    """With τ unknown (flat prior), SD with τ eliminated ≡ DD: Schur complement = Hᵀ(DRDᵀ)⁻¹H."""
    rng = np.random.default_rng(200 + seed)
    sats = satellites_enu(rng, n_sats=7)
    x = state(rng)
    sd = meas.single_difference(MODEL, x, sats, sats)
    cols = [POS.start, POS.start + 1, POS.start + 2, CLOCK]
    Hs = sd.H[:, cols]
    info = Hs.T @ np.linalg.solve(sd.R, Hs)
    info_pos = info[:3, :3] - np.outer(info[:3, 3], info[3, :3]) / info[3, 3]
    dd = meas.double_difference(MODEL, x, sats, sats)
    Hd = dd.H[:, POS]
    info_dd = Hd.T @ np.linalg.solve(dd.R, Hd)
    np.testing.assert_allclose(info_pos, info_dd, rtol=RTOL_INFORMATION, atol=RTOL_INFORMATION * np.abs(info_dd).max())


def test_elevation_weighting():
    model = StateModel(phase_sigma_m=0.002, phase_sigma_elev_m=0.004)
    var = meas.undifferenced_variance_m2(model, np.radians([90.0, 30.0]))
    np.testing.assert_allclose(var, [0.002**2 + 0.004**2, 0.002**2 + (0.004 / 0.5) ** 2], rtol=1e-14)
    code = meas.undifferenced_variance_m2(model, np.radians(90.0), kind="code")
    assert code == pytest.approx(model.code_sigma_m**2 + model.code_sigma_elev_m**2)
    with pytest.raises(ValueError):
        meas.undifferenced_variance_m2(model, 1.0, kind="doppler")


def test_l2_phase_rows_take_the_ratio_squared_in_single_and_double_differences():
    """An L2 row's phase variance is ρ² times an L1 row's at the same elevation; code is not scaled;
    the double differences' D R Dᵀ follows from the scaled R."""
    rng = np.random.default_rng(5)
    model = StateModel(phase_sigma_l2_ratio=2.5)
    x = state(rng)
    sats = satellites_enu(rng, 5)
    freq = np.array([1, 2, 1, 2, 2])
    el = np.radians([80.0, 80.0, 20.0, 20.0, 45.0])
    np.testing.assert_allclose(meas.undifferenced_variance_m2(model, el, freq=freq),
                               meas.undifferenced_variance_m2(model, el) * np.where(freq == 2, 6.25, 1.0), rtol=1e-15)
    np.testing.assert_array_equal(meas.undifferenced_variance_m2(model, el, "code", freq),
                                  meas.undifferenced_variance_m2(model, el, "code"))
    sd = meas.single_difference(model, x, sats, sats, freq=freq)
    plain = meas.single_difference(model, x, sats, sats)
    np.testing.assert_allclose(np.diag(sd.R), np.diag(plain.R) * np.where(freq == 2, 6.25, 1.0), rtol=1e-15)
    dd = meas.double_difference(model, x, sats, sats, freq=freq)
    np.testing.assert_allclose(dd.R, dd.D @ sd.R @ dd.D.T, rtol=1e-15)
    with pytest.raises(ValueError, match="phase_sigma_l2_ratio"):
        StateModel(phase_sigma_l2_ratio=0.0)


def test_a_rows_correlated_error_weighs_it_only_where_the_model_asks():
    """With phase_weight_level κ > 0 a phase row's R is κ (ρ_f² W + σ²_c); at κ = 0 (the paper's
    model) σ²_c changes nothing, nor κ where the run has no σ²_c; code rows never take it."""
    rng = np.random.default_rng(6)
    x = state(rng)
    sats = satellites_enu(rng, 5)
    freq = np.array([1, 2, 1, 2, 2])
    correlated = np.array([0.0, 1e-5, 4e-6, 0.0, 2.5e-5])
    white = StateModel(phase_sigma_l2_ratio=2.0)
    plain = meas.single_difference(white, x, sats, sats, freq=freq)
    np.testing.assert_array_equal(meas.single_difference(white, x, sats, sats, freq=freq, correlated_m2=correlated).R,
                                  plain.R)
    kappa = 0.4
    weighted = meas.single_difference(white.replace(phase_weight_level=kappa), x, sats, sats, freq=freq,
                                      correlated_m2=correlated)
    np.testing.assert_allclose(np.diag(weighted.R), kappa * (np.diag(plain.R) + correlated), rtol=1e-14)
    # a run without correlated errors keeps its white R under a model tuned with κ elsewhere
    np.testing.assert_array_equal(meas.single_difference(white.replace(phase_weight_level=kappa), x, sats, sats,
                                                         freq=freq).R, plain.R)
    code = meas.single_difference(white.replace(phase_weight_level=kappa), x, sats, sats, "code", freq, correlated)
    np.testing.assert_array_equal(code.R, meas.single_difference(white, x, sats, sats, "code", freq).R)
    dd = meas.double_difference(white.replace(phase_weight_level=kappa), x, sats, sats, freq=freq,
                                correlated_m2=correlated)
    np.testing.assert_allclose(dd.R, dd.D @ weighted.R @ dd.D.T, rtol=1e-15)


def test_accelerometer_model_eq_15():
    rng = np.random.default_rng(11)
    x = state(rng)
    acc = meas.accelerometer(MODEL, x)
    np.testing.assert_allclose(acc.prediction, x[ACC][:2] - x[ACC_LF], rtol=1e-15)
    _check_jacobian(lambda y: meas.accelerometer(MODEL, y).prediction, acc.H, x)
    np.testing.assert_allclose(acc.R, MODEL.accel_sigma_mps2**2 * np.eye(2))


def test_rotate_accelerometer_is_T_theta():
    rng = np.random.default_rng(12)
    theta = rng.uniform(-np.pi, np.pi, 50)
    ax, ay = rng.normal(size=50), rng.normal(size=50)
    ae, an = meas.rotate_accelerometer(ax, ay, theta)
    expected = np.einsum("nij,nj->ni", rotation_T(theta), np.column_stack([ax, ay]))
    np.testing.assert_allclose(np.column_stack([ae, an]), expected, atol=1e-15)
