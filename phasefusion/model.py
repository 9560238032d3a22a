"""The 12-state model both estimators share (paper eq. 8-16), and its exact discretisation.

State x, SI units, ENU axes of the local frame at the reference antenna (docs/design.md#state-model):

    0-2   r_e, r_n, r_u        baseline reference→rover antenna, m
    3-5   v_e, v_n, v_u        rover velocity, m/s
    6-8   a_e, a_n, a_u        rover acceleration, m/s², random walk (eq. 12-13)
    9-10  a_lf_e, a_lf_n       low-frequency acceleration the AC-coupled accelerometers miss,
                               Gauss-Markov (eq. 15-16), m/s²
    11    tau                  receiver clock difference c·δt, m, random walk

Continuous time: ṙ = v, v̇ = a (eq. 11), ȧ = w_a, ȧ_lf = -B a_lf + w_lf, τ̇ = w_τ, with white
noises of power spectral densities α (per axis, m²/s⁵), 2Bσ_lf² and q_τ. Discretised exactly, so
Φ(Δt) and Q(Δt) hold for any Δt, and vectorised over many Δt.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg

N_STATES = 12
POS = slice(0, 3)
VEL = slice(3, 6)
ACC = slice(6, 9)
ACC_LF = slice(9, 11)
CLOCK = 11
AXIS_FIELDS = ("accel_rw_psd_m2ps5", "standstill_rw_ratio")  # parameters given per axis E, N, U
# the noise parameters ``phasefusion tune`` identifies (``Tuning.apply``): a model with all of them
# at their defaults has not been identified on any run (``StateModel.untuned``)
TUNED_FIELDS = ("accel_rw_psd_m2ps5", "standstill_rw_ratio", "standstill_lf_ratio", "turning_lf_ratio",
                "lf_rate_per_s", "lf_sigma_mps2",
                "accel_sigma_mps2", "phase_sigma_m", "phase_sigma_elev_m", "phase_sigma_l2_ratio",
                "phase_weight_level")

STATE_NAMES = (
    "r_e", "r_n", "r_u", "v_e", "v_n", "v_u", "a_e", "a_n", "a_u", "a_lf_e", "a_lf_n", "tau",
)
# The marginal layout of covariances, (n, N_MARGINAL): the 12 variances, then cov(v_e, v_n) in column
# COV_VE_VN: what a solution table needs (the speed's σ takes the horizontal velocity's cross term).
MARGINAL_PAIRS = np.array([(k, k) for k in range(N_STATES)] + [(VEL.start, VEL.start + 1)])
N_MARGINAL = len(MARGINAL_PAIRS)
COV_VE_VN = N_STATES


def marginal_layout(P: np.ndarray) -> np.ndarray:
    """Full covariances (n, 12, 12) → the marginal layout (n, ``N_MARGINAL``)."""
    return P[:, MARGINAL_PAIRS[:, 0], MARGINAL_PAIRS[:, 1]]


@dataclass(frozen=True)
class StateModel:
    """Parameters of the shared state and measurement model; immutable and hashable.

    Process (eq. 12-16):
        accel_rw_psd_m2ps5: α per axis (E, N, U): acceleration random walk, Q_a = α·Δt (eq. 13).
        standstill_rw_ratio: per axis, α while the vehicle stands over α while it drives: over the
            intervals of GNSS epochs a standstill spans (``phasefusion.schedule.process_schedule``) the random walk
            takes α·ratio. 1 (the default) is one α throughout, the paper's model.
        standstill_lf_ratio: σ_lf while the vehicle stands over σ_lf while it drives, over the same
            intervals (``phasefusion.schedule.process_schedule``); 1: one σ_lf throughout.
        turning_lf_ratio: σ_lf while the vehicle turns over σ_lf while it drives otherwise, over
            the intervals of epochs a turn reaches (``EstimationProblem.turning``): the body's roll,
            the lever arm and the course's lag act there, so a restored accelerometer errs more at
            low frequencies in a turn than on the straight; 1: one σ_lf throughout.
        lf_rate_per_s: B, the Gauss-Markov rate; Φ_lf = exp(-BΔt) (eq. 16); 1/B is the time constant.
        lf_sigma_mps2: stationary standard deviation of each low-frequency acceleration.
        clock_rw_psd_m2ps: q_τ, random-walk density of the receiver clock difference.
    Measurements:
        accel_sigma_mps2: white noise of each accelerometer axis (eq. 1, 15).
        phase_sigma_m, phase_sigma_elev_m: undifferenced carrier-phase noise per receiver on L1,
            σ²(el) = a² + b²/sin²(el) with a, b these two (RTKLIB's elevation weighting).
        phase_sigma_l2_ratio: L2's phase σ over L1's at the same elevation (a and b alike): a
            receiver tracks L2 several dB below L1 (semi-codeless P2): 2.5 times the σ on the simulator's drives.
        phase_weight_level: κ. 0 (the default, the paper's): a phase row's R is its white σ² alone.
            Positive: R = κ (σ²_white + σ²_c), σ²_c the row's time-correlated error (multipath) that
            the preprocessing found (``gnss.correlated``): the rows' relative weights are those of
            their whole error, which sets the position's slow error, at a level that keeps the
            median row's R at its white σ², which sets how GNSS and accelerometer share the fast
            part (``phasefusion.measurements.phase_row_noise``; tune sets it).
        code_sigma_m, code_sigma_elev_m: the same for code (pseudorange).
        elevation_mask_deg: satellites below it are not used.
    Prior of the first state (both estimators start from the same one):
        init_sigma_pos_m, init_sigma_vel_mps, init_sigma_acc_mps2, init_sigma_clock_m; the
        low-frequency accelerations start from their stationary σ.
    """

    accel_rw_psd_m2ps5: tuple[float, float, float] = (4.0, 4.0, 0.1)
    standstill_rw_ratio: tuple[float, float, float] = (1.0, 1.0, 1.0)
    standstill_lf_ratio: float = 1.0
    turning_lf_ratio: float = 1.0
    lf_rate_per_s: float = 0.2
    lf_sigma_mps2: float = 0.5
    clock_rw_psd_m2ps: float = 1.0e4
    accel_sigma_mps2: float = 0.05
    phase_sigma_m: float = 0.003
    phase_sigma_elev_m: float = 0.003
    phase_sigma_l2_ratio: float = 1.0
    phase_weight_level: float = 0.0
    code_sigma_m: float = 0.3
    code_sigma_elev_m: float = 0.3
    elevation_mask_deg: float = 10.0
    init_sigma_pos_m: float = 0.1
    init_sigma_vel_mps: float = 1.0
    init_sigma_acc_mps2: float = 3.0
    init_sigma_clock_m: float = 1.0e3

    def __post_init__(self):
        for name in AXIS_FIELDS:
            object.__setattr__(self, name, tuple(float(a) for a in np.broadcast_to(getattr(self, name), (3,))))
        for f in dataclasses.fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if not np.all(np.isfinite(value)):
                raise ValueError(f"model parameter {f.name} must be finite, got {value}")
            if f.name != "elevation_mask_deg" and np.any(value < 0):
                raise ValueError(f"model parameter {f.name} must not be negative, got {value}")
        if self.lf_rate_per_s <= 0:
            raise ValueError("model parameter lf_rate_per_s (B) must be positive")
        if min(self.standstill_rw_ratio) <= 0:
            raise ValueError("model parameter standstill_rw_ratio must be positive (a random walk of "
                             "zero density would make Q singular)")
        if self.standstill_lf_ratio <= 0:
            raise ValueError("model parameter standstill_lf_ratio must be positive")
        if self.turning_lf_ratio <= 0:
            raise ValueError("model parameter turning_lf_ratio must be positive")
        if self.phase_sigma_l2_ratio <= 0:
            raise ValueError("model parameter phase_sigma_l2_ratio must be positive")
        if not 0.0 <= self.elevation_mask_deg < 90.0:
            raise ValueError("model parameter elevation_mask_deg must lie in [0, 90)")

    def replace(self, **changes) -> "StateModel":
        """A copy with some parameters changed."""
        return dataclasses.replace(self, **changes)

    @property
    def untuned(self) -> bool:
        """Whether every ``TUNED_FIELDS`` parameter keeps its default: conservative starting values
        for a car with accelerometers, not an identification; its σ say nothing of the paper's."""
        default = StateModel()
        return all(getattr(self, name) == getattr(default, name) for name in TUNED_FIELDS)

    @property
    def standstill_alpha_m2ps5(self) -> tuple[float, float, float]:
        """α per axis while the vehicle stands: α · ``standstill_rw_ratio``."""
        return tuple(a * r for a, r in zip(self.accel_rw_psd_m2ps5, self.standstill_rw_ratio))

    # --- continuous time ------------------------------------------------------------------------

    def F(self) -> np.ndarray:
        """Continuous system matrix (12, 12): ẋ = F x + w."""
        F = np.zeros((N_STATES, N_STATES))
        F[POS, VEL] = np.eye(3)  # ṙ = v
        F[VEL, ACC] = np.eye(3)  # v̇ = a
        F[ACC_LF, ACC_LF] = -self.lf_rate_per_s * np.eye(2)  # ȧ_lf = -B a_lf, eq. (16)
        return F

    def Qc(self) -> np.ndarray:
        """Power spectral density (12, 12) of the continuous white noise w."""
        q = np.zeros(N_STATES)
        q[ACC] = self.accel_rw_psd_m2ps5
        q[ACC_LF] = 2.0 * self.lf_rate_per_s * self.lf_sigma_mps2**2  # stationary variance σ²
        q[CLOCK] = self.clock_rw_psd_m2ps
        return np.diag(q)

    def P0(self) -> np.ndarray:
        """Prior covariance (12, 12) of the first state."""
        sd = np.empty(N_STATES)
        sd[POS] = self.init_sigma_pos_m
        sd[VEL] = self.init_sigma_vel_mps
        sd[ACC] = self.init_sigma_acc_mps2
        sd[ACC_LF] = self.lf_sigma_mps2
        sd[CLOCK] = self.init_sigma_clock_m
        return np.diag(sd**2)

    # --- discrete time --------------------------------------------------------------------------

    def discretize(self, dt_s):
        """Exact Φ(Δt), Q(Δt) in closed form (eq. 9-16).

        Args:
            dt_s: a scalar Δt (s), or an array of them, each ≥ 0.
        Returns:
            (Phi, Q): (12, 12) each for a scalar, (n, 12, 12) for an array of n. Read-only arrays;
            scalar Δt are cached, so the 1 ms step of the filter is computed once.
        """
        if np.ndim(dt_s) == 0:
            return _discretize_cached(self, float(dt_s))
        return _discretize_closed_form(self, np.asarray(dt_s, dtype=float))

    def discretize_van_loan(self, dt_s: float):
        """Φ(Δt), Q(Δt) by Van Loan's matrix exponential (the general method; a check of the closed form).

        exp([[-F, Qc], [0, Fᵀ]] Δt) = [[·, Φ⁻¹Q], [0, Φᵀ]] (Van Loan 1978, eq. 1.4). The
        states are first scaled to unit time (r/Δt², v/Δt, a), a similarity transform that keeps
        every block of the exponent O(1) so that the tiny Δt⁵ terms of Q keep full relative precision.
        """
        dt = float(dt_s)
        if dt == 0.0:
            return np.eye(N_STATES), np.zeros((N_STATES, N_STATES))
        scale = np.ones(N_STATES)
        scale[POS] = dt**2
        scale[VEL] = dt
        S = np.diag(1.0 / scale)  # x' = S x
        F_s = S @ self.F() @ np.diag(scale) * dt  # dimensionless: unit time step
        Qc_s = S @ self.Qc() @ S * dt
        n = N_STATES
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -F_s
        M[:n, n:] = Qc_s
        M[n:, n:] = F_s.T
        E = scipy.linalg.expm(M)
        Phi_s = E[n:, n:].T
        Q_s = Phi_s @ E[:n, n:]
        Phi = np.diag(scale) @ Phi_s @ S
        Q = np.diag(scale) @ Q_s @ np.diag(scale)
        return Phi, 0.5 * (Q + Q.T)


@functools.lru_cache(maxsize=256)
def _discretize_cached(model: StateModel, dt: float):
    Phi, Q = _discretize_closed_form(model, np.array([dt]))
    Phi, Q = Phi[0], Q[0]
    Phi.setflags(write=False)
    Q.setflags(write=False)
    return Phi, Q


def _discretize_closed_form(model: StateModel, dt: np.ndarray):
    if np.any(dt < 0) or not np.all(np.isfinite(dt)):
        raise ValueError("Δt must be finite and non-negative")
    n = dt.shape[0]
    Phi = np.zeros((n, N_STATES, N_STATES))
    Q = np.zeros((n, N_STATES, N_STATES))
    eye = np.arange(N_STATES)
    Phi[:, eye, eye] = 1.0
    # eq. (11): r += v Δt + a Δt²/2, v += a Δt, per axis
    for axis in range(3):
        r, v, a = POS.start + axis, VEL.start + axis, ACC.start + axis
        Phi[:, r, v] = dt
        Phi[:, r, a] = 0.5 * dt**2
        Phi[:, v, a] = dt
        # integrated random walk of the acceleration: ∫ e^{Fs} Qc e^{Fᵀs} ds, eq. (13) on a
        alpha = model.accel_rw_psd_m2ps5[axis]
        Q[:, r, r] = alpha * dt**5 / 20.0
        Q[:, r, v] = Q[:, v, r] = alpha * dt**4 / 8.0
        Q[:, r, a] = Q[:, a, r] = alpha * dt**3 / 6.0
        Q[:, v, v] = alpha * dt**3 / 3.0
        Q[:, v, a] = Q[:, a, v] = alpha * dt**2 / 2.0
        Q[:, a, a] = alpha * dt
    # eq. (16): Gauss-Markov, Φ = exp(-BΔt), Q = σ²(1 - exp(-2BΔt))
    B = model.lf_rate_per_s
    for lf in range(ACC_LF.start, ACC_LF.stop):
        Phi[:, lf, lf] = np.exp(-B * dt)
        Q[:, lf, lf] = -model.lf_sigma_mps2**2 * np.expm1(-2.0 * B * dt)
    Q[:, CLOCK, CLOCK] = model.clock_rw_psd_m2ps * dt  # eq. (13) on τ
    return Phi, Q
