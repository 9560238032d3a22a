"""The paper's multi-rate Kalman filter (section 4), plainly written: the reference implementation.

Events in time order (``EstimationProblem.events()``): every accelerometer sample (eq. 1, 15; with
the road grade's coupling to v_u where the problem carries one) and every GNSS epoch with fixed
phase differences (eq. 4; single differences with τ in the state, the paper's choice, or double
differences). Between events the state is propagated with the exact Φ(Δt), Q(Δt) of the shared
model (eq. 9-16, 18) and the interval's α, B, σ_lf (``phasefusion.schedule.process_schedule``);
each measurement updates it in Joseph form (eq. 17),

    x⁻ = Φ x,  P⁻ = Φ P Φᵀ + Q;   K = P⁻Hᵀ(H P⁻ Hᵀ + R)⁻¹;   x = x⁻ + K(z - h(x⁻));
    P = (I - K H) P⁻ (I - K H)ᵀ + K R Kᵀ,

the GNSS model linearised at the prediction (an EKF: the range is nonlinear in the baseline).
The output is the filtered state at every accelerometer sample (every GNSS epoch without them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from phasefusion.measurements import double_difference, single_difference
from phasefusion.model import N_STATES, StateModel
from phasefusion.problem import ACCEL, GNSS, EstimationProblem
from phasefusion.rules import gap_threshold_s
from phasefusion.schedule import process_schedule

STATUS_INIT, STATUS_FIXED, STATUS_COAST = "init", "fixed", "coast"


@dataclass(frozen=True)
class FilterStep:
    """One event of the forward pass, kept for the RTS pass and the dense checks.

    Attributes:
        t: the event's time, s (relative); Phi, Q: (12, 12) the propagation to it (eq. 9-16, 18).
        x_pred (12,), P_pred (12, 12): the prediction; x, P: after the update (eq. 17).
        output: the event's row of the output, or -1.
        H (m, 12), z_lin (m,) = z - h(x̄) + H x̄, R (m, m): the measurement, linearised at x̄ = x_pred.
    """

    t: float
    Phi: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray
    x: np.ndarray
    P: np.ndarray
    output: int = -1
    Q: np.ndarray | None = None
    H: np.ndarray | None = None
    z_lin: np.ndarray | None = None
    R: np.ndarray | None = None


@dataclass
class FilterResult:
    """Forward-filter output.

    Attributes:
        t_rel_s: (n,) output times; x: (n, 12); P: (n, 12, 12); status: (n,) words.
        gnss_t_rel_s: (g,) GNSS epochs used; nis: (g,) normalised innovation squared; nis_dof: (g,).
        neg2_log_likelihood: -2 log p(all measurements | model) by the prediction-error
            decomposition, Σ yᵀS⁻¹y + log det(2πS) over every update, accelerometer and GNSS
            (``tuning`` chooses a_lf's σ by it where the autocorrelation cannot see a_lf).
        steps: when kept, one ``FilterStep`` per event in time order; t, Phi, Q, x_pred, P_pred, x, P, and
            for measurement events H, z_lin (z - h(x̄) + H x̄), R; output: index of the output row.
    """

    t_rel_s: np.ndarray
    x: np.ndarray
    P: np.ndarray
    status: np.ndarray
    gnss_t_rel_s: np.ndarray
    nis: np.ndarray
    nis_dof: np.ndarray
    steps: list[FilterStep] = field(default_factory=list)
    neg2_log_likelihood: float = float("nan")


def _update(x, P, H, y, R):
    """(x, P, NIS yᵀS⁻¹y, log det(2πS)) after the update with innovation y."""
    S = H @ P @ H.T + R
    factor = scipy.linalg.cho_factor(S)  # one factor of S for the gain, the NIS and log det (solve, don't invert)
    solved = scipy.linalg.cho_solve(factor, np.column_stack([H @ P, y]))  # S⁻¹ [H P, y]
    K = solved[:, :-1].T  # K = P Hᵀ S⁻¹
    x = x + K @ y
    A = np.eye(N_STATES) - K @ H
    P = A @ P @ A.T + K @ R @ K.T  # eq. (17) in Joseph form
    logdet = float(2.0 * np.sum(np.log(np.diag(factor[0]))) + S.shape[0] * np.log(2.0 * np.pi))
    return x, 0.5 * (P + P.T), float(y @ solved[:, -1]), logdet


def gnss_linearization(model: StateModel, x: np.ndarray, epoch, differences: str = "single"):
    """H, z_lin = z - h(x̄) + H x̄ and R of one GNSS epoch at the linearisation point x̄ = x."""
    if differences == "single":
        lin = single_difference(model, x, epoch.sat_ref_enu_m, epoch.sat_rov_enu_m, freq=epoch.freq,
                                correlated_m2=epoch.correlated_m2)
        z = epoch.z_m
    else:
        lin = double_difference(model, x, epoch.sat_ref_enu_m, epoch.sat_rov_enu_m, freq=epoch.freq,
                                correlated_m2=epoch.correlated_m2)
        z = lin.D @ epoch.z_m
    return lin.H, z - lin.prediction + lin.H @ x, lin.R


def forward_filter(model: StateModel, inputs: EstimationProblem, differences: str = "single",
                   keep_steps: bool = False) -> FilterResult:
    """Run the multi-rate filter over all events (the plain reference implementation).

    Args:
        model: the shared state model.
        inputs: rotated accelerometer samples and fixed GNSS epochs.
        differences: "single" (τ estimated, the paper) or "double".
        keep_steps: keep every step's prediction and linearisation (for the RTS pass and for
            checks against a dense solve).
    """
    events = inputs.events()
    schedule = process_schedule(model, inputs)
    interval = inputs.interval_of([t for t, _, _ in events])
    gnss_only = inputs.accel_t_rel_s is None
    t_prev = events[0][0]
    x, P = inputs.initial_state(model, t_prev)
    out_t, out_x, out_P, out_status, steps = [], [], [], [], []
    nis, nis_dof, gnss_t = [], [], []
    neg2_log_likelihood = 0.0
    last_fix = None
    for (t, kind, index), j in zip(events, interval):
        Phi, Q = schedule.model_of(j).discretize(max(t - t_prev, 0.0))
        x_pred = Phi @ x  # eq. (9), (11)
        P_pred = Phi @ P @ Phi.T + Q  # eq. (18)
        if kind == ACCEL:
            lin = inputs.accelerometer(model, x_pred, index)
            H, z_lin, R = lin.H, inputs.accel_enu_mps2[index], lin.R  # linear: z_lin = z - h(x̄) + H x̄ = z
        else:
            H, z_lin, R = gnss_linearization(model, x_pred, inputs.gnss[index], differences)
        x, P, s, logdet = _update(x_pred, P_pred, H, z_lin - H @ x_pred, R)
        neg2_log_likelihood += s + logdet
        if kind == GNSS:
            nis.append(s)
            nis_dof.append(H.shape[0])
            gnss_t.append(t)
            last_fix = t
        is_output = (kind == ACCEL) or gnss_only
        if is_output:
            out_t.append(t)
            out_x.append(x)
            out_P.append(P)
            if last_fix is None:
                out_status.append(STATUS_INIT)
            elif t - last_fix > gap_threshold_s(inputs.gnss_interval_s):
                out_status.append(STATUS_COAST)
            else:
                out_status.append(STATUS_FIXED)
        if keep_steps:
            steps.append(FilterStep(t=t, Phi=Phi, Q=Q, x_pred=x_pred, P_pred=P_pred, x=x, P=P, H=H, z_lin=z_lin, R=R,
                                    output=len(out_t) - 1 if is_output else -1))
        t_prev = t
    return FilterResult(np.array(out_t), np.array(out_x), np.array(out_P), np.array(out_status),
                        np.array(gnss_t), np.array(nis), np.array(nis_dof), steps, neg2_log_likelihood)
