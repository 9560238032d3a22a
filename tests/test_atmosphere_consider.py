"""The atmosphere the fits leave uncertain reaches every position's σ: a consider term, computed as the
epoch-wise baseline's exact response to it, added alike to the filter's and the smoother's."""

import dataclasses
from types import SimpleNamespace

import numpy as np

from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.gnss.preprocess import atmosphere_consider, epoch_baselines
from phasefusion.gnss.tropo_estimate import TroposphereFit
from phasefusion.smoother.solve import smooth_run

from .test_kalman_filter import short_drive  # noqa: F401  (fixture)

# the ranges of 20 000 km round to 3.7e-9 m (one ulp), and the epoch's baseline is good to 1-2e-8 m; the
# response to a millimetre's error is linear far below that (the lines of sight move by 1e-10)
ATOL_RESPONSE_M = 3e-8
EPS, ULPS = np.finfo(float).eps, 8  # the variance a solution adds is the consider term's, to rounding
CONSIDER_SD_U_M = (2e-5, 1e-3)  # 20 s-30 s of `paper`: 0.10-0.35 mm in height on 4 seeds (measured)
CONSIDER_COLUMNS = ["consider_sd_e_m", "consider_sd_n_m", "consider_sd_u_m"]


def _sky(seed=7, epochs=3, satellites=8):
    """Single differences of a few epochs to satellites 20 000 km up, and their exact phases at a baseline."""
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 2 * np.pi, satellites)
    el = rng.uniform(np.radians(15), np.radians(85), satellites)
    unit = np.column_stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)])
    sat = np.tile(2.0e7 * unit, (epochs, 1))
    epoch = np.repeat(np.arange(epochs), satellites)
    baseline = np.array([812.0, -403.0, 12.5])
    phase = np.linalg.norm(sat - baseline, axis=1) - np.linalg.norm(sat, axis=1)
    sd = SimpleNamespace(epoch=epoch, elevation_rad=np.tile(el, epochs), sat_rov_enu_m=sat, sat_ref_enu_m=sat)
    var = (0.003 / np.sin(np.tile(el, epochs))) ** 2
    return sd, np.column_stack([phase, phase]), var, epochs


def test_the_consider_sigma_is_the_baselines_response_to_the_fits_error():
    sd, phase, var, epochs = _sky()
    use = np.ones(sd.epoch.size, bool)
    rng = np.random.default_rng(11)
    D = rng.normal(0.0, 1e-3, (sd.epoch.size, 2, 3))  # three parameters' effects on L1 and L2, m per unit
    delta = np.array([0.7, -1.3, 0.4])
    baseline, _ = epoch_baselines(sd, phase, var, use, epochs)
    moved, _ = epoch_baselines(sd, phase + D @ delta, var, use, epochs)
    # with C = δ δᵀ the consider σ is |S δ|: how far that one error moves each baseline
    _, _, sd_consider = epoch_baselines(sd, phase, var, use, epochs, consider=(D, np.outer(delta, delta)))
    np.testing.assert_allclose(sd_consider, np.abs(moved - baseline), atol=ATOL_RESPONSE_M)
    assert np.abs(moved - baseline).min() > 5e3 * ATOL_RESPONSE_M  # the error did move them, by 0.24-3.5 mm


def test_tropo_and_shell_enter_l1_and_l2_as_the_corrections_do():
    """The troposphere moves L1 and L2 alike, the shell L2 by γ = (f1/f2)²; an insignificant shell, not
    applied, is left in the phases whole: its own size counts too."""
    from phasefusion.constants import GAMMA_L1_L2
    from phasefusion.gnss.iono_estimate import IonosphereFit

    m = 5
    columns = np.arange(2.0 * m).reshape(m, 2)
    design = np.arange(4.0 * m).reshape(m, 4) + 1.0
    tropo = TroposphereFit(0.0, 0.0, 0.06, 0.025, 2.4, m, ((0.06**2, 0.0), (0.0, 0.025**2)))
    shell = (2e-3, 1e-7, -2e-7, 1e-6)
    iono = IonosphereFit(*shell, m, 1e-3, 0.5, False, False, tuple(map(tuple, 1e-12 * np.eye(4))))
    D, C = atmosphere_consider(columns, tropo, design, iono)
    np.testing.assert_array_equal(D[:, 0, :2], columns)
    np.testing.assert_array_equal(D[:, 1, :2], columns)
    np.testing.assert_array_equal(D[:, 0, 2:], design)
    np.testing.assert_allclose(D[:, 1, 2:], GAMMA_L1_L2 * design, rtol=1e-15)
    np.testing.assert_allclose(C[2:, 2:], 1e-12 * np.eye(4) + np.outer(shell, shell), rtol=1e-15)
    assert np.all(C[:2, 2:] == 0.0)
    applied = dataclasses.replace(iono, applied=True)
    np.testing.assert_allclose(atmosphere_consider(columns, tropo, design, applied)[1][2:, 2:], 1e-12 * np.eye(4))
    assert atmosphere_consider(None, None, None, None) is None


def test_every_solution_adds_the_consider_variance_to_its_positions(short_drive):  # noqa: F811
    run, pre, inputs, folder = short_drive
    fixed = pre.epochs[pre.epochs.fixed]
    assert CONSIDER_SD_U_M[0] < fixed.consider_sd_u_m.median() < CONSIDER_SD_U_M[1]
    bare = dataclasses.replace(pre, epochs=pre.epochs.drop(columns=CONSIDER_COLUMNS))
    for solve in (lambda p: filter_run(run, pre=p).solution, lambda p: smooth_run(run, pre=p).solution):
        with_it, without = solve(pre), solve(bare)
        added = pre.consider_variance_m2(with_it.gps_time_s.to_numpy() - pre.t0_s)
        for i, column in enumerate(("sd_e_m", "sd_n_m", "sd_u_m")):
            total = with_it[column].to_numpy() ** 2
            # to the rounding of σ = √(P + c) and its square: a few ulps of the whole variance
            assert np.all(np.abs(total - without[column].to_numpy() ** 2 - added[:, i]) <= ULPS * EPS * total)
            assert added[:, i].min() > 0.0
        for column in ("e_m", "u_m", "vu_mps", "sd_vu_mps", "sd_speed_kmh"):  # estimates and the rest untouched
            np.testing.assert_array_equal(with_it[column], without[column])
