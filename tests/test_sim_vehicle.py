"""A real car's physics in the simulator: re-derived independently, effect by effect, and switched off
everywhere else.

The re-derivation uses only truth.parquet and meta.json, and writes the physics again in its
plainest form: numerical derivatives of the truth, the suspension ODE integrated by solve_ivp,
rotations from scipy's Rotation, the lever arm's acceleration as the second difference of R·l.
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from phasefusion.sim.accelerometer import sensor_frame_force
from phasefusion.sim.trajectory import DriveBuilder
from phasefusion.sim.vehicle import (
    SensorErrors, Suspension, VehiclePhysics, gauss_markov_drift, sensed_force, suspension_response,
)

from .simruns import simulated

G_MPS2 = 9.80665
RATE_HZ = 1000.0
DT_S = 1.0 / RATE_HZ
DEG_PER_G = np.radians(1.0) / G_MPS2  # rad per m/s² of a 1°/g tilt gain
EDGE = 5  # samples at each end where one-sided differences are first order
# The re-derivation differs from the simulator only by numerical differentiation (O(Δt²) on smooth
# sin² manoeuvres, about 1e-4 m/s² at worst) and the ODE solver's tolerance; 1 s means of the
# residual then hold white noise only, whose 1 s mean has σ/√1000 ≈ 0.6 mm/s² for σ = 0.02: a
# bound of 3 mm/s² is ~5 of those σ, and below every effect's size (tens of mm/s² and more).
ATOL_SECOND_MEAN_MPS2 = 3e-3
RTOL_NOISE_SIGMA = 0.01  # 240 000 samples estimate σ to 0.15 %: 1 % is ~7 of its σ
ATOL_ATTITUDE_DEG = 1e-4  # the truth's pitch and roll against the test's own ODE and grade
RTOL_DRIFT_INCREMENT = 0.03  # 240 000 increments estimate their variance to 0.3 %
RTOL_QUASI_STATIC = 0.02  # at a slow manoeuvre's peak the suspension sits within 0.3 % of k·a
ATOL_EXACT_MPS2 = 1e-9  # algebraic identities (scale, misalignment, levelled frame)
ATOL_DIFFERENCED_MPS2 = 1e-6  # ψ̈ by central differences of a sin² yaw rate: O(Δt² ψ⁗)
RTOL_STEP_RESPONSE = 1e-3  # a step ramped over one sample, against the classical continuous step
RTOL_DOMINANT_TERM = 0.1  # φ̈ l_z against the whole term, ψ̇² φ l_z and the rest left out


# --- (a) the simulated samples re-derived from truth.parquet and meta.json -------------------------

@pytest.fixture(scope="module")
def realistic_run(tmp_path_factory):
    _, meta, folder = simulated(tmp_path_factory, "realistic", 7)
    return meta, pd.read_parquet(folder / "truth.parquet"), pd.read_parquet(folder / "accel.parquet")


def _suspension_ode(t_s, a_mps2, natural_hz, damping_ratio):
    """θ(t) of θ̈ + 2ζω θ̇ + ω² θ = ω² a(t), unit gain, settled on a(0) at t = 0 (a(t) a cubic spline).

    θ is linear in the gain k, so k·θ is the suspension's response.
    """
    w = 2 * np.pi * natural_hz
    a = CubicSpline(t_s, a_mps2)  # smooth, so the adaptive steps are not held at every sample

    def rhs(t, x):
        return [x[1], w**2 * (a(t) - x[0]) - 2 * damping_ratio * w * x[1]]

    sol = solve_ivp(rhs, (t_s[0], t_s[-1]), [a_mps2[0], 0.0], t_eval=t_s, method="DOP853", rtol=1e-8, atol=1e-9)
    return sol.y[0]


def _kinematics(meta, truth):
    """The antenna's acceleration (n, 3), heading (n,) and unit-gain pitch and roll responses (n,)."""
    t = truth["gps_time_s"].to_numpy() - truth["gps_time_s"].iloc[0]
    v = truth[["ve_mps", "vn_mps", "vu_mps"]].to_numpy()
    a = np.gradient(v, DT_S, axis=0)  # the antenna's acceleration
    psi = np.unwrap(np.radians(truth["heading_deg"].to_numpy()))
    forward = np.column_stack([np.cos(psi), np.sin(psi)])
    a_long = np.sum(a[:, :2] * forward, axis=1)
    a_lat = np.sum(a[:, :2] * np.column_stack([-forward[:, 1], forward[:, 0]]), axis=1)
    pitch, roll = (meta["vehicle"][mode] for mode in ("pitch", "roll"))
    return (a, psi, _suspension_ode(t, a_long, pitch["natural_hz"], pitch["damping_ratio"]),
            _suspension_ode(t, a_lat, roll["natural_hz"], roll["damping_ratio"]))


def _rederived(meta, truth, kinematics):
    """What the accelerometer should have written, less its white noise: (n, 2), and (pitch, roll)."""
    vehicle, sensor = meta["vehicle"], meta["vehicle"]["sensor"]
    a, psi, unit_pitch, unit_roll = kinematics
    pitch = np.arctan(truth["grade"].to_numpy()) + vehicle["pitch"]["gain_rad_per_mps2"] * unit_pitch
    roll = vehicle["roll"]["gain_rad_per_mps2"] * unit_roll
    # body → ENU: yaw about up, then pitch nose-up (a negative turn about the left axis), then roll
    R = Rotation.from_euler("ZYX", np.column_stack([psi, -pitch, roll]))
    lever_enu = R.apply(np.asarray(vehicle["lever_arm_m"]))
    a_sensor = a - np.gradient(np.gradient(lever_enu, DT_S, axis=0), DT_S, axis=0)  # r_s = r_a − R l
    f_body = R.inv().apply(a_sensor + [0.0, 0.0, G_MPS2])
    mounting = Rotation.from_euler("z", meta["accelerometer"]["mounting_yaw_rad"])
    f_sensor = mounting.inv().apply(f_body)
    s_x, s_y = sensor["scale_factor"]
    d_xy, d_xz, d_yx, d_yz = sensor["cross_axis_rad"]
    out = f_sensor @ np.array([[1 + s_x, d_xy, d_xz], [d_yx, 1 + s_y, d_yz]]).T
    # AC coupling s/(s + ω_c) by the bilinear transform, settled at the start (output 0 on a constant)
    wc, two_over_dt = 2 * np.pi * meta["accelerometer"]["highpass_hz"], 2.0 / DT_S
    K, p = two_over_dt / (two_over_dt + wc), (two_over_dt - wc) / (two_over_dt + wc)
    coupled = signal.lfilter([K, -K], [1.0, -p], out - out[0], axis=0)
    bias = truth[["accel_bias_x_mps2", "accel_bias_y_mps2"]].to_numpy()
    return coupled + bias, pitch, roll


@pytest.fixture(scope="module")
def kinematics(realistic_run):
    meta, truth, _ = realistic_run
    return _kinematics(meta, truth)


@pytest.fixture(scope="module")
def residual(realistic_run, kinematics):
    meta, truth, accel = realistic_run
    expected, pitch, roll = _rederived(meta, truth, kinematics)
    return accel[["ax_mps2", "ay_mps2"]].to_numpy() - expected, pitch, roll


def test_the_realistic_run_records_every_effect(realistic_run):
    meta, _, _ = realistic_run
    vehicle = meta["vehicle"]
    assert vehicle["frame"] == "body"
    assert 1.0 <= vehicle["pitch"]["gain_rad_per_mps2"] / DEG_PER_G <= 2.0
    assert 3.0 <= vehicle["roll"]["gain_rad_per_mps2"] / DEG_PER_G <= 6.0
    for mode in ("pitch", "roll"):
        assert 1.2 <= vehicle[mode]["natural_hz"] <= 1.8 and 0.3 <= vehicle[mode]["damping_ratio"] <= 0.5
    forward, left, up = vehicle["lever_arm_m"]
    assert 0.3 <= forward <= 1.5 and abs(left) <= 0.3 and 1.0 <= up <= 1.6
    assert all(0.003 <= abs(s) <= 0.01 for s in vehicle["sensor"]["scale_factor"])
    assert all(0.2 <= abs(np.degrees(d)) <= 0.5 for d in vehicle["sensor"]["cross_axis_rad"])
    assert vehicle["sensor"]["drift_sigma_mps2"] > 0


def test_the_realistic_drive_curves_changes_lanes_accelerates_and_brakes(realistic_run):
    _, truth, _ = realistic_run
    a = truth[["ae_mps2", "an_mps2"]].to_numpy()
    psi = np.radians(truth["heading_deg"].to_numpy())
    a_long = a[:, 0] * np.cos(psi) + a[:, 1] * np.sin(psi)
    a_lat = -a[:, 0] * np.sin(psi) + a[:, 1] * np.cos(psi)
    assert a_long.max() > 1.5 and a_long.min() < -2.5  # accelerating and braking
    assert np.abs(a_lat).max() > 2.0  # curves
    assert len(truth) == 120_001


def test_the_accelerometer_is_the_recorded_physics_plus_white_noise(realistic_run, residual):
    meta, _, _ = realistic_run
    r = residual[0][EDGE:-EDGE]
    sigma = meta["accelerometer"]["noise_sigma_mps2"]
    np.testing.assert_allclose(r.std(axis=0), sigma, rtol=RTOL_NOISE_SIGMA)
    seconds = r[: r.shape[0] // 1000 * 1000].reshape(-1, 1000, 2).mean(axis=1)
    assert np.abs(seconds).max() < ATOL_SECOND_MEAN_MPS2


def test_the_truth_attitude_is_the_suspension_on_the_road(realistic_run, residual):
    _, truth, _ = realistic_run
    _, pitch, roll = residual
    inner = slice(EDGE, -EDGE)
    for name, angle in (("pitch_deg", pitch), ("roll_deg", roll)):
        np.testing.assert_allclose(truth[name].to_numpy()[inner], np.degrees(angle[inner]), atol=ATOL_ATTITUDE_DEG)
    assert np.abs(truth["roll_deg"]).max() > 0.5  # the body does roll in the curves


def test_the_recorded_bias_drifts_as_meta_says(realistic_run):
    meta, truth, _ = realistic_run
    sensor = meta["vehicle"]["sensor"]
    drift = truth[["accel_bias_x_mps2", "accel_bias_y_mps2"]].to_numpy() - meta["accelerometer"]["bias_mps2"]
    phi = np.exp(-DT_S / sensor["drift_time_s"])
    innovation = drift[1:] - phi * drift[:-1]  # eq. b_{k+1} = φ b_k + σ √(1 − φ²) w_k
    np.testing.assert_allclose(innovation.var(axis=0), sensor["drift_sigma_mps2"] ** 2 * (1 - phi**2),
                               rtol=RTOL_DRIFT_INCREMENT)


@pytest.mark.parametrize("effect, key, factor", [
    ("roll", "gain_rad_per_mps2", 0.9), ("pitch", "gain_rad_per_mps2", 0.7), (None, "lever_arm_m", 0.8),
])
def test_a_wrong_parameter_breaks_the_re_derivation(realistic_run, kinematics, effect, key, factor):
    """The re-derivation is sharp enough that one effect's parameter, a little off, fails it."""
    meta, truth, accel = realistic_run
    wrong = json.loads(json.dumps(meta))
    section = wrong["vehicle"] if effect is None else wrong["vehicle"][effect]
    section[key] = (np.asarray(section[key]) * factor).tolist()
    expected, _, _ = _rederived(wrong, truth, kinematics)
    r = (accel[["ax_mps2", "ay_mps2"]].to_numpy() - expected)[EDGE:-EDGE]
    seconds = r[: r.shape[0] // 1000 * 1000].reshape(-1, 1000, 2).mean(axis=1)
    assert np.abs(seconds).max() > ATOL_SECOND_MEAN_MPS2


# --- (b) each effect alone, against its own expected size ------------------------------------------

OFF = VehiclePhysics()


def _braking():
    """Flat road, 20 m/s braked to a stop with a 3 m/s² peak (a 13 s sin² pulse)."""
    return DriveBuilder(RATE_HZ, speed_mps=20.0).hold(2.0).change_speed(0.0, 3.0).hold(2.0).build()


def _turn(speed_mps, peak_yaw_rate_radps, duration_s=10.0):
    """Flat road, a sin² yaw-rate pulse of the given peak at constant speed."""
    angle = peak_yaw_rate_radps * duration_s / 2.0  # ∫ A sin²(πt/T) dt = A T / 2
    return DriveBuilder(RATE_HZ, speed_mps=speed_mps).hold(2.0).turn(angle, duration_s).hold(2.0).build()


def test_pitch_tilts_gravity_into_the_forward_axis_when_braking():
    traj = _braking()
    gain = 1.5 * DEG_PER_G
    tilted = VehiclePhysics(pitch=Suspension(gain, 1.5, 0.4))
    delta = sensed_force(traj, tilted, 0.0) - sensed_force(traj, OFF, 0.0)
    peak = np.argmin(traj.a_long_mps2)
    theta = gain * traj.a_long_mps2[peak]  # nose down by k·a
    expected = G_MPS2 * np.sin(theta) + traj.a_long_mps2[peak] * (np.cos(theta) - 1)
    assert expected == pytest.approx(-0.0785, abs=5e-4)  # 1.5°/g at 3 m/s²: 0.46° of gravity
    assert delta[peak, 0] == pytest.approx(expected, rel=RTOL_QUASI_STATIC)
    assert np.abs(delta[:, 1]).max() < ATOL_EXACT_MPS2


def test_roll_tilts_gravity_into_the_lateral_axis_in_a_curve():
    traj = _turn(15.0, 0.2)  # 3 m/s² lateral at the peak
    gain = 4.5 * DEG_PER_G
    rolled = VehiclePhysics(roll=Suspension(gain, 1.5, 0.4))
    delta = sensed_force(traj, rolled, 0.0) - sensed_force(traj, OFF, 0.0)
    peak = np.argmax(traj.yaw_rate_radps)
    a_lat = traj.speed_mps[peak] * traj.yaw_rate_radps[peak]
    phi = gain * a_lat  # rolled out of the curve, the left axis tilted up
    expected = G_MPS2 * np.sin(phi) + a_lat * (np.cos(phi) - 1)
    assert expected == pytest.approx(0.235, abs=1e-3)
    assert delta[peak, 1] == pytest.approx(expected, rel=RTOL_QUASI_STATIC)
    assert np.abs(delta[:, 0]).max() < ATOL_EXACT_MPS2


def test_the_suspension_answers_as_a_damped_second_order_system():
    zeta, f_n, k, a0 = 0.4, 1.5, 1e-3, 3.0
    a = np.full(5001, a0)
    a[0] = 0.0  # a step over the first millisecond
    theta, _ = suspension_response(a, RATE_HZ, Suspension(k, f_n, zeta))
    w_d = 2 * np.pi * f_n * np.sqrt(1 - zeta**2)
    overshoot = np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2))  # the classical step response's peak
    assert theta.max() / (k * a0) == pytest.approx(1 + overshoot, rel=RTOL_STEP_RESPONSE)
    assert np.argmax(theta) * DT_S == pytest.approx(np.pi / w_d + DT_S / 2, abs=2 * DT_S)  # not at once
    assert theta[-1] == pytest.approx(k * a0, rel=RTOL_STEP_RESPONSE)


def test_a_lever_arm_feels_the_turn_relative_to_the_antenna():
    traj = _turn(10.0, 0.4)
    lever = (1.0, 0.2, 1.3)
    delta = sensed_force(traj, VehiclePhysics(lever_arm_m=lever), 0.0) - sensed_force(traj, OFF, 0.0)
    w, w_dot = traj.yaw_rate_radps, np.gradient(traj.yaw_rate_radps, DT_S)
    # yaw only: −(ω̇×l + ω×(ω×l)) = (ψ̇² l_x + ψ̈ l_y, ψ̇² l_y − ψ̈ l_x); l_z needs tilt rates
    inner = slice(EDGE, -EDGE)
    np.testing.assert_allclose(delta[inner, 0], (w**2 * lever[0] + w_dot * lever[1])[inner], atol=ATOL_DIFFERENCED_MPS2)
    np.testing.assert_allclose(delta[inner, 1], (w**2 * lever[1] - w_dot * lever[0])[inner], atol=ATOL_DIFFERENCED_MPS2)
    peak = np.argmax(w)
    assert delta[peak, 0] == pytest.approx(0.16, rel=1e-3)  # ψ̇² l_x at 0.4 rad/s, 1 m


def test_an_up_lever_arm_feels_the_roll_acceleration():
    traj = DriveBuilder(RATE_HZ, speed_mps=20.0).hold(1.0).lane_change(3.5, 3.0).hold(2.0).build()
    roll = Suspension(5.0 * DEG_PER_G, 1.5, 0.4)
    up = 1.3
    with_arm = sensed_force(traj, VehiclePhysics(roll=roll, lever_arm_m=(0.0, 0.0, up)), 0.0)
    delta = with_arm - sensed_force(traj, VehiclePhysics(roll=roll), 0.0)
    _, phi_dot = suspension_response(traj.speed_mps * traj.yaw_rate_radps, RATE_HZ, roll)
    expected = up * np.gradient(phi_dot, DT_S)  # −(ω̇ × l)_y = φ̈ l_z, the dominant term
    assert np.abs(expected).max() > 0.01  # a size worth modelling
    assert np.abs(delta[:, 1]).max() == pytest.approx(np.abs(expected).max(), rel=RTOL_DOMINANT_TERM)


def test_scale_factor_and_misalignment_are_the_small_angle_error_model():
    traj = _braking()
    base = sensed_force(traj, OFF, 0.0)
    scaled = sensed_force(traj, VehiclePhysics(sensor=SensorErrors(scale_factor=(0.006, -0.008))), 0.0)
    np.testing.assert_allclose(scaled - base, base * [0.006, -0.008], atol=ATOL_EXACT_MPS2)
    assert np.abs(scaled - base)[:, 0].max() == pytest.approx(0.018, rel=0.01)  # 0.6 % of 3 m/s²
    d_xz = np.radians(0.4)
    tilted = sensed_force(traj, VehiclePhysics(sensor=SensorErrors(cross_axis_rad=(0.0, d_xz, 0.0, 0.0))), 0.0)
    np.testing.assert_allclose((tilted - base)[:, 0], d_xz * G_MPS2, atol=ATOL_EXACT_MPS2)  # flat: f_z = g
    assert d_xz * G_MPS2 == pytest.approx(0.068, abs=1e-3)


def test_the_drift_is_a_gauss_markov_process_of_its_sigma_and_time():
    errors = SensorErrors(drift_sigma_mps2=3e-3, drift_time_s=0.5)
    drift = gauss_markov_drift(400_000, RATE_HZ, errors, np.random.default_rng(5))
    phi = np.exp(-DT_S / errors.drift_time_s)
    lag1 = np.sum(drift[1:] * drift[:-1], axis=0) / np.sum(drift[:-1] ** 2, axis=0)
    np.testing.assert_allclose(lag1, phi, atol=5e-4)  # its σ is √((1 − φ²)/n) = 1e-4: 5 of them
    innovation = drift[1:] - phi * drift[:-1]
    np.testing.assert_allclose(innovation.var(axis=0), 3e-3**2 * (1 - phi**2), rtol=RTOL_DRIFT_INCREMENT)
    np.testing.assert_allclose(drift.std(axis=0), 3e-3, rtol=0.2)  # 800 correlation times: σ to ~4 %
    none = gauss_markov_drift(10, RATE_HZ, SensorErrors(), np.random.default_rng(5))
    assert np.all(none == 0.0)


def test_a_levelled_sensor_senses_the_older_physics_less_the_grade():
    traj = DriveBuilder(RATE_HZ, speed_mps=15.0).hold(1.0).turn(0.8, 6.0, 1.0).change_speed(5.0, 3.0).build(
        height_waves=[(1.0, 150.0, 0.3)])
    mounting = np.radians(2.0)
    tilts = dict(pitch=Suspension(1.5 * DEG_PER_G), roll=Suspension(4.5 * DEG_PER_G))
    level = sensed_force(traj, VehiclePhysics(frame="level", **tilts), mounting)
    grade_force = G_MPS2 * traj.grade / np.sqrt(1 + traj.grade**2)
    older = sensor_frame_force(traj, mounting) - np.outer(grade_force, [np.cos(mounting), -np.sin(mounting)])
    np.testing.assert_allclose(level, older, atol=ATOL_EXACT_MPS2)
    assert np.abs(grade_force).max() > 0.3  # a grade worth seeing


def test_an_untilted_body_sensor_is_the_older_physics_to_second_order_in_the_grade():
    traj = DriveBuilder(RATE_HZ, speed_mps=15.0).hold(1.0).turn(0.8, 6.0, 1.0).change_speed(5.0, 3.0).build(
        height_waves=[(1.0, 150.0, 0.3)])
    mounting = np.radians(2.0)
    body = sensed_force(traj, OFF, mounting)
    older = sensor_frame_force(traj, mounting)  # a_long + g sin θ forward, v ψ̇ left
    theta = np.arctan(traj.grade)
    # x_body = (cos θ cos ψ, cos θ sin ψ, sin θ): the older model drops (cos θ − 1) a_long + sin θ a_u
    extra = (np.cos(theta) - 1) * traj.a_long_mps2 + np.sin(theta) * traj.a_enu_mps2[:, 2]
    np.testing.assert_allclose(body - older, np.outer(extra, [np.cos(mounting), -np.sin(mounting)]),
                               atol=ATOL_EXACT_MPS2)
    assert np.abs(extra).max() > 1e-3  # the two do differ, on this steep and short road


def test_an_unknown_frame_is_refused():
    with pytest.raises(ValueError, match="frame"):
        VehiclePhysics(frame="ned")


# --- (c) every existing scenario writes what it wrote before the vehicle physics -------------------

# Digests of runs simulated by the commit before the vehicle physics (20 s each): RINEX files by
# their bytes, Parquet files by their columns and float64 values (independent of the writer's
# metadata), meta.json without the version, run.toml without its comment header.
BEFORE = {
    ("paper", 1): {"rover.obs": "d17cce2300c64378", "base.obs": "b983439886f46ab1", "brdc.nav": "2bac1afae9c041ec",
                   "accel.parquet": "16b271258b3309ea", "truth.parquet": "ca2211055ab8e721",
                   "meta.json": "ddab2b3b1402acd5", "run.toml": "d51d8acfb8f35fdf"},
    ("city", 2): {"rover.obs": "dfb9e69fe77025b0", "base.obs": "28fcc20df1994d14", "brdc.nav": "86252bd49877020e",
                  "accel.parquet": "965c668b4b760a00", "truth.parquet": "aa963103519418ee",
                  "meta.json": "7122e7699c0c76a6", "run.toml": "652ca669d24520cc"},
    ("outage", 13): {"rover.obs": "c524115a7339bf9f", "base.obs": "b4664509de010848", "brdc.nav": "e3dea8e3f2b9b148",
                     "accel.parquet": "3c60eee83fb0d9a2", "truth.parquet": "42ffdcf41037e707",
                     "meta.json": "4a195dacff3f6a80", "run.toml": "6095f94ca78cc9af"},
    ("model", 3): {"rover.obs": "4bde20678bf43559", "base.obs": "4d16db07e6911b94", "brdc.nav": "039db4ba7d1087c2",
                   "accel.parquet": "97e1858dcedffbff", "truth.parquet": "8e7f77a0841a544c",
                   "meta.json": "658a1c138e0ca6de", "run.toml": "31bc8c721715a9b0"},
}


def run_digest(folder: Path) -> dict:
    """Short SHA-256 digests of a simulated run's files (see ``BEFORE``)."""
    out = {}
    for name in ("rover.obs", "base.obs", "brdc.nav"):
        out[name] = hashlib.sha256((folder / name).read_bytes()).hexdigest()[:16]
    for name in ("accel.parquet", "truth.parquet"):
        table = pd.read_parquet(folder / name)
        h = hashlib.sha256(",".join(table.columns).encode())
        h.update(table.to_numpy(dtype="float64").tobytes())
        out[name] = h.hexdigest()[:16]
    meta = json.loads((folder / "meta.json").read_text())
    meta.pop("phasefusion_version")
    out["meta.json"] = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:16]
    body = "".join(line for line in (folder / "run.toml").read_text().splitlines(True) if not line.startswith("#"))
    out["run.toml"] = hashlib.sha256(body.encode()).hexdigest()[:16]
    return out


@pytest.mark.parametrize("scenario, seed", sorted(BEFORE))
def test_existing_scenarios_write_the_same_files(tmp_path_factory, scenario, seed):
    _, meta, folder = simulated(tmp_path_factory, scenario, seed, duration_s=20.0)
    assert "vehicle" not in meta
    assert run_digest(folder) == BEFORE[(scenario, seed)]
