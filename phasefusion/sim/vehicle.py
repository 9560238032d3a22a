"""What a real car's accelerometer feels: body tilt on the suspension, the lever arm, sensor errors.

The trajectory is the antenna's. The body's attitude is yaw ψ (the heading), pitch θ = atan(grade)
+ θ_s (nose up positive) and roll φ_s (about the forward axis, left side up positive), with
R = Rz(ψ) Ry(−θ) Rx(φ) from body (x forward, y left, z up) to ENU. θ_s and φ_s are each a damped
second-order suspension answering the longitudinal and lateral acceleration. The sensor sits at
r_s = r_antenna − R l (l: the antenna relative to the sensor, body axes), so it feels
a_s = a_antenna − R (ω̇ × l + ω × (ω × l)). A "body" sensor senses f = Rᵀ (a_s + g ẑ) along its
own axes; a "level" one the kinematic acceleration in the yaw-only frame, Rz(ψ)ᵀ a_s. Then the
mounting yaw, per-axis scale factor and cross-axis misalignment (the small-angle error model
f̃ = (I + S + M) f), and after the AC coupling a Gauss–Markov drift on top of the offset. Every
effect is off by default; a plan without a ``VehiclePhysics`` keeps the simulator's older physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from .accelerometer import STANDARD_GRAVITY_MPS2
from .trajectory import Trajectory

FRAMES = ("body", "level")


@dataclass(frozen=True)
class Suspension:
    """The body angle's response to an acceleration: θ̈ + 2ζω_n θ̇ + ω_n² θ = ω_n² k a(t).

    Attributes:
        gain_rad_per_mps2: k, the steady-state angle per m/s² (0: no tilt).
        natural_hz: ω_n / 2π.
        damping_ratio: ζ.
    """

    gain_rad_per_mps2: float = 0.0
    natural_hz: float = 1.5
    damping_ratio: float = 0.4


@dataclass(frozen=True)
class SensorErrors:
    """The sensing element's errors and the output's in-run bias drift.

    Output before the AC coupling, rows x and y of (I + S + M) applied to the force (fx, fy, fz) in
    the sensor's axes: [[1 + s_x, δ_xy, δ_xz], [δ_yx, 1 + s_y, δ_yz]].

    Attributes:
        scale_factor: (s_x, s_y), dimensionless.
        cross_axis_rad: (δ_xy, δ_xz, δ_yx, δ_yz), the small-angle misalignment of each axis
            towards the others.
        drift_sigma_mps2: stationary σ of the first-order Gauss–Markov drift added after the
            coupling, per axis (0: none).
        drift_time_s: its correlation time τ.
    """

    scale_factor: tuple = (0.0, 0.0)
    cross_axis_rad: tuple = (0.0, 0.0, 0.0, 0.0)
    drift_sigma_mps2: float = 0.0
    drift_time_s: float = 300.0

    def matrix(self) -> np.ndarray:
        """(2, 3) (I + S + M), rows x and y of the sensor."""
        s_x, s_y = self.scale_factor
        d_xy, d_xz, d_yx, d_yz = self.cross_axis_rad
        return np.array([[1.0 + s_x, d_xy, d_xz], [d_yx, 1.0 + s_y, d_yz]])


@dataclass(frozen=True)
class VehiclePhysics:
    """Everything between the antenna's trajectory and the sensed force.

    Attributes:
        frame: "body" (fixed to the car: tilts, senses gravity) or "level" (levelled and
            gravity-compensated: the kinematic acceleration in the yaw-only frame).
        pitch: suspension answering the longitudinal acceleration (positive gain: nose down braking).
        roll: suspension answering the lateral acceleration v ψ̇ (positive gain: rolls out of a turn).
        lever_arm_m: (forward, left, up) of the antenna relative to the sensor, body axes.
        sensor: scale factor, misalignment, drift.
    """

    frame: str = "body"
    pitch: Suspension = field(default_factory=Suspension)
    roll: Suspension = field(default_factory=Suspension)
    lever_arm_m: tuple = (0.0, 0.0, 0.0)
    sensor: SensorErrors = field(default_factory=SensorErrors)

    def __post_init__(self):
        if self.frame not in FRAMES:
            raise ValueError(f"frame {self.frame!r}: one of {', '.join(FRAMES)}")


@dataclass(frozen=True)
class BodyMotion:
    """The body's attitude and rates at the trajectory's samples.

    Attributes:
        pitch_rad, roll_rad: (n,) θ (road grade plus suspension) and φ.
        omega_body_radps: (n, 3) angular velocity ω in body axes.
        omega_dot_body_radps2: (n, 3) its rate ω̇.
        R_enu_body: (n, 3, 3) rotation from body to ENU axes.
    """

    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    omega_body_radps: np.ndarray
    omega_dot_body_radps2: np.ndarray
    R_enu_body: np.ndarray


def suspension_response(a_mps2: np.ndarray, rate_hz: float, suspension: Suspension):
    """Angle (n,) and its rate (n,) of ``suspension`` driven by a_mps2 (n,), starting settled on a[0].

    Exact for an input linear between samples (first-order hold, ``scipy.signal.lsim``).
    """
    w = 2.0 * np.pi * suspension.natural_hz
    k, zeta = suspension.gain_rad_per_mps2, suspension.damping_ratio
    if k == 0.0:
        return np.zeros_like(a_mps2), np.zeros_like(a_mps2)
    A = np.array([[0.0, 1.0], [-w**2, -2.0 * zeta * w]])  # x = [θ, θ̇]
    B = np.array([[0.0], [w**2 * k]])
    t = np.arange(a_mps2.size) / rate_hz
    _, _, x = signal.lsim((A, B, np.eye(2), np.zeros((2, 1))), a_mps2, t, X0=[k * a_mps2[0], 0.0], interp=True)
    return x[:, 0], x[:, 1]


def _rotations(psi, theta, phi) -> np.ndarray:
    """(n, 3, 3) R = Rz(ψ) Ry(−θ) Rx(φ), body → ENU."""
    cps, sps, cth, sth, cph, sph = np.cos(psi), np.sin(psi), np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    R = np.empty(psi.shape + (3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cps * cth, -sps * cph - cps * sth * sph, sps * sph - cps * sth * cph
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sps * cth, cps * cph - sps * sth * sph, -cps * sph - sps * sth * cph
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = sth, cth * sph, cth * cph
    return R


def body_motion(traj: Trajectory, physics: VehiclePhysics) -> BodyMotion:
    """Attitude, body rates and their rates along a trajectory."""
    dt = 1.0 / traj.rate_hz
    theta_s, theta_s_dot = suspension_response(traj.a_long_mps2, traj.rate_hz, physics.pitch)
    phi, phi_dot = suspension_response(traj.speed_mps * traj.yaw_rate_radps, traj.rate_hz, physics.roll)
    road = np.arctan(traj.grade)
    theta = road + theta_s
    theta_dot = np.gradient(road, dt) + theta_s_dot
    psi_dot = traj.yaw_rate_radps
    # ZYX kinematics with the y-angle −θ:
    # ω_b = [φ̇ + ψ̇ sin θ, −θ̇ cos φ + ψ̇ sin φ cos θ, θ̇ sin φ + ψ̇ cos φ cos θ]
    omega = np.column_stack([
        phi_dot + psi_dot * np.sin(theta),
        -theta_dot * np.cos(phi) + psi_dot * np.sin(phi) * np.cos(theta),
        theta_dot * np.sin(phi) + psi_dot * np.cos(phi) * np.cos(theta),
    ])
    return BodyMotion(theta, phi, omega, np.gradient(omega, dt, axis=0), _rotations(traj.heading_rad, theta, phi))


def sensed_force(traj: Trajectory, physics: VehiclePhysics, mounting_yaw_rad: float) -> np.ndarray:
    """Sensor output (n, 2), x and y, before the AC coupling, offset, drift and noise, in m/s²."""
    motion = body_motion(traj, physics)
    lever = np.asarray(physics.lever_arm_m, float)
    w, w_dot = motion.omega_body_radps, motion.omega_dot_body_radps2
    a_lever_body = np.cross(w_dot, lever) + np.cross(w, np.cross(w, lever))  # rigid body, l fixed in the body
    if physics.frame == "body":
        up_g = np.array([0.0, 0.0, STANDARD_GRAVITY_MPS2])
        # Rᵀ (a_s + g ẑ), with R a_s = a_antenna − R a_lever
        f = np.einsum("nji,nj->ni", motion.R_enu_body, traj.a_enu_mps2 + up_g) - a_lever_body
    else:
        c, s = np.cos(traj.heading_rad), np.sin(traj.heading_rad)
        a_lever_enu = np.einsum("nij,nj->ni", motion.R_enu_body, a_lever_body)
        a_s = traj.a_enu_mps2 - a_lever_enu
        f = np.column_stack([c * a_s[:, 0] + s * a_s[:, 1], -s * a_s[:, 0] + c * a_s[:, 1], a_s[:, 2]])  # Rz(ψ)ᵀ a_s
    cm, sm = np.cos(mounting_yaw_rad), np.sin(mounting_yaw_rad)
    f_sensor = np.column_stack([cm * f[:, 0] + sm * f[:, 1], -sm * f[:, 0] + cm * f[:, 1], f[:, 2]])  # Rz(m)ᵀ f
    return f_sensor @ physics.sensor.matrix().T


def gauss_markov_drift(n: int, rate_hz: float, errors: SensorErrors, rng: np.random.Generator) -> np.ndarray:
    """(n, 2) drift b_{k+1} = e^(−Δt/τ) b_k + σ √(1 − e^(−2Δt/τ)) w_k, b_0 ~ N(0, σ²), in m/s².

    Draws (n, 2) standard normals from ``rng`` even when σ is zero, so the draws that follow do not
    depend on it.
    """
    w = rng.standard_normal((n, 2))
    phi = np.exp(-1.0 / (rate_hz * errors.drift_time_s))
    # b_k = φ b_{k−1} + c w_k, a first-order recursion: lfilter with zi = φ b_0 starts it on b_0
    c = errors.drift_sigma_mps2 * np.sqrt(1.0 - phi**2)
    b0 = errors.drift_sigma_mps2 * w[0]
    drift = np.empty((n, 2))
    drift[0] = b0
    if n > 1:
        for j in range(2):
            drift[1:, j], _ = signal.lfilter([c], [1.0, -phi], w[1:, j], zi=[phi * b0[j]])
    return drift
