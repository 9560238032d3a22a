"""The custom carrier-phase factors (DESIGN.md invariant 4): residual and Jacobian equal GTSAM's own
DoubleDifferenceCarrierPhaseFactor and a numerical derivative on the same inputs."""

import gtsam
import numpy as np
import pytest

from phasefusion.constants import GPS_OMEGA_E_DOT_RADPS, SPEED_OF_LIGHT_MPS, WAVELENGTH_L1_M
from phasefusion.frames import LocalFrame, geodetic_to_ecef
from phasefusion.gnss.ephemeris import rotate_earth
from phasefusion.measurements import single_difference
from phasefusion.model import POS, StateModel
from phasefusion.smoother.factors import PhaseMeasurement, double_difference_factor, single_difference_factor

from .geometry import satellites_enu, state
from .numerical import numerical_jacobian

MODEL = StateModel()
RTOL_JACOBIAN_NUMERICAL = 1e-7
# GTSAM's geodist adds the first-order Sagnac term to an unrotated satellite; we rotate the
# satellite by ω_e·(flight time) instead. The two agree to second order: ~1e-6 in the Jacobian,
# micrometres in double-differenced ranges over a few kilometres.
ATOL_RESIDUAL_VS_GTSAM_M = 5e-6
RTOL_JACOBIAN_VS_GTSAM = 1e-5


def _scene(seed, baseline_m=3000.0):
    rng = np.random.default_rng(seed)
    frame = LocalFrame(geodetic_to_ecef(np.radians(57.72), np.radians(12.94), 190.0))
    sat_enu = satellites_enu(rng, n_sats=8)
    x = state(rng, baseline_m)
    # transmit-time satellite positions (ECEF of their own epoch), per receiver
    sat_ecef_tx = frame.ecef_from_enu(sat_enu)
    rover_ecef = frame.ecef_from_enu(x[POS])

    def rotated(rx_ecef):
        flight = np.linalg.norm(sat_ecef_tx - rx_ecef, axis=1) / SPEED_OF_LIGHT_MPS
        for _ in range(3):
            sat = rotate_earth(sat_ecef_tx, GPS_OMEGA_E_DOT_RADPS * flight)
            flight = np.linalg.norm(sat - rx_ecef, axis=1) / SPEED_OF_LIGHT_MPS
        return rotate_earth(sat_ecef_tx, GPS_OMEGA_E_DOT_RADPS * flight)

    sat_ref_enu = frame.enu_from_ecef(rotated(frame.origin_ecef_m))
    sat_rov_enu = frame.enu_from_ecef(rotated(rover_ecef))
    truth = x.copy()
    truth[POS] += rng.normal(0, 0.02, 3)  # the phases come from a nearby true baseline
    z = single_difference(MODEL, truth, sat_ref_enu, sat_rov_enu).prediction + rng.normal(0, 0.003, 8)
    return frame, x, sat_ecef_tx, sat_ref_enu, sat_rov_enu, z


def _error_and_jacobian(factor, key, x):
    values = gtsam.Values()
    values.insert(key, x)
    J = factor.linearize(values)
    A, b = J.jacobian()  # whitened: A = W H, b = -W e
    return factor.unwhitenedError(values), A, b


@pytest.mark.parametrize("seed", range(4))
def test_dd_factor_equals_gtsam_double_difference_factor(seed):
    frame, x, sat_tx, sat_ref_enu, sat_rov_enu, z = _scene(seed)
    factor = double_difference_factor(0, MODEL, PhaseMeasurement(sat_ref_enu, sat_rov_enu, z), x)
    values = gtsam.Values()
    values.insert(0, x)
    ours = factor.unwhitenedError(values)
    jacobians = [np.zeros((7, 12))]
    reference = int(np.argmax(sat_ref_enu[:, 2] / np.linalg.norm(sat_ref_enu, axis=1)))
    from phasefusion.smoother.factors import _dd_error

    _dd_error(MODEL, PhaseMeasurement(sat_ref_enu, sat_rov_enu, z, reference), factor, values, jacobians)
    H_ours = jacobians[0]
    rover_ecef = frame.ecef_from_enu(x[POS])
    targets = [i for i in range(8) if i != reference]
    unit = gtsam.noiseModel.Unit.Create(1)
    for row, i in enumerate(targets):
        # GTSAM: rover/base "measurements" split so that their single differences are ours
        g = gtsam.DoubleDifferenceCarrierPhaseFactor(
            1, 2, 3, z[reference], 0.0, z[i], 0.0, sat_tx[reference], sat_tx[i], sat_tx[reference], sat_tx[i],
            frame.origin_ecef_m, WAVELENGTH_L1_M, unit)
        v = gtsam.Values()
        v.insert(1, rover_ecef)
        v.insert(2, 0.0)
        v.insert(3, 0.0)
        theirs = g.unwhitenedError(v)[0]
        # GTSAM's double difference is reference minus target, ours target minus reference
        assert ours[row] == pytest.approx(-theirs, abs=ATOL_RESIDUAL_VS_GTSAM_M)
        jac = g.linearize(v)
        A, _ = jac.jacobian()
        H_ecef = A[:, :3]  # unit noise: whitened = raw; the Point3 block comes first
        H_enu = -(H_ecef @ frame.enu_R_ecef.T)  # ∂/∂r_enu = ∂/∂r_ecef · ∂r_ecef/∂r_enu
        np.testing.assert_allclose(H_ours[row, POS], H_enu[0], rtol=0, atol=RTOL_JACOBIAN_VS_GTSAM)


@pytest.mark.parametrize("maker", [double_difference_factor, single_difference_factor])
def test_factor_jacobian_equals_numerical_derivative(maker):
    frame, x, sat_tx, sat_ref_enu, sat_rov_enu, z = _scene(9)
    factor = maker(0, MODEL, PhaseMeasurement(sat_ref_enu, sat_rov_enu, z), x)

    def error(y):
        values = gtsam.Values()
        values.insert(0, y)
        return factor.unwhitenedError(values)

    steps = np.full(12, 1e-3)
    steps[POS] = 1.0
    numeric = numerical_jacobian(error, x, steps)
    values = gtsam.Values()
    values.insert(0, x)
    A, b = factor.linearize(values).jacobian()
    noise = factor.noiseModel()
    H = np.linalg.lstsq(noise.Whiten(np.eye(A.shape[0])), A, rcond=None)[0]  # unwhiten A = W H
    assert np.abs(H - numeric).max() <= RTOL_JACOBIAN_NUMERICAL * np.abs(numeric).max()


def test_dd_noise_is_the_full_D_R_Dt():
    frame, x, sat_tx, sat_ref_enu, sat_rov_enu, z = _scene(5)
    factor = double_difference_factor(0, MODEL, PhaseMeasurement(sat_ref_enu, sat_rov_enu, z), x)
    from phasefusion.measurements import double_difference

    R = double_difference(MODEL, x, sat_ref_enu, sat_rov_enu).R
    np.testing.assert_allclose(np.linalg.inv(factor.noiseModel().information()), R, rtol=1e-10)
    assert np.count_nonzero(np.abs(R - np.diag(np.diag(R))) > 0) > 0  # correlated, not diagonal
