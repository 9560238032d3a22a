"""The estimation problem of one run: what the filter and the smoothers both consume, built once.

An ``EstimationProblem`` holds the accelerometer samples (restored, rotated into E/N by θ, eq. 1),
the fixed GNSS epochs (eq. 4), the grade's coupling of each sample to v_u, the bridges of the
road's grade across outages, the initial state and the order of events. Its process noise per
interval of the GNSS epochs is ``phasefusion.schedule.ProcessSchedule``.

θ, the angle from East to the accelerometer's x axis, is the course over ground (the epoch-wise
fixed baselines differentiated by a quadratic Savitzky-Golay filter over ``COURSE_SMOOTHING_S``)
plus the mounting yaw, held below ``min_speed_mps``; a run file's ``theta_deg`` replaces it. A
restored sample senses the road's grade through v_u where the vehicle moves and the grade is not
bridged (``accel_restore.grade_coupling``): in an outage v_u has no GNSS to hold it.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np

from .accel_restore import (
    GRADE_COUPLING_SPEEDS_MPS, Restoration, RestorationError, grade_coupling, restore, smoothed_velocity_enu_mps,
)
from .errors import PhasefusionError, PhasefusionWarning
from .gnss.preprocess import Preprocessed, run_options
from .lever_arm import first_order_highpass, lever_arm_force_mps2, yaw_motion
from .measurements import Linearization, accelerometer, rotate_accelerometer
from .model import N_STATES, POS, VEL, StateModel
from .run import Run
from .standstill import standstill_epochs, turning_epochs

MIN_SPEED_MPS = 1.0  # below it the course is undefined: at 2 cm/s of velocity noise it is good to 1° above
MAX_SPEED_MPS = 70.0  # bound of the vehicle's speed, for the prior before the first GNSS epoch
ACCEL, GNSS = 0, 1  # the kinds of event
COURSE_SMOOTHING_S = 0.5  # zero-phase, so no lag in turns
# the next epoch's velocity stands for the first's within this of the prior's time: a car braking
# or accelerating at 10 m/s² changes its velocity by 1.5 m/s, 1.5 init_sigma_vel_mps, in it
NEXT_VELOCITY_S = 0.15


@dataclass(frozen=True)
class GnssEpoch:
    """The fixed single differences of one epoch (L1 and L2 rows together).

    Attributes:
        t_rel_s: the rover's true time; sat_ref_enu_m, sat_rov_enu_m: (m, 3); z_m: (m,) corrected
        phase differences; fixed_baseline_enu_m: (3,) the preprocessing's epoch-wise baseline;
        velocity_enu_mps: (3,) its epoch-wise velocity (NaN where not known); freq: (m,) each
        row's frequency, 1 or 2 (None: all L1), for its noise (``measurements.phase_variance_scale``);
        correlated_m2: (m,) each row's time-correlated σ²_c, m² (``gnss.correlated``; None: none
        found), which weights it where the model asks (``measurements.phase_row_noise``).
    """

    t_rel_s: float
    sat_ref_enu_m: np.ndarray
    sat_rov_enu_m: np.ndarray
    z_m: np.ndarray
    fixed_baseline_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray
    freq: np.ndarray | None = None
    correlated_m2: np.ndarray | None = None


@dataclass(frozen=True)
class EstimationProblem:
    """Attributes:
        t0_s: whole GPS second the relative times count from.
        accel_t_rel_s: (n,) accelerometer sample times, or None for a GNSS-only run.
        accel_enu_mps2: (n, 2) T(θ)[a_x, a_y] (eq. 1), plus where the grade is coupled to v_u the
            removed grade force's first-order part (``accel_restore.grade_coupling``); theta_rad:
            (n,) the θ used.
        gnss: fixed GNSS epochs in time order; gnss_interval_s: their nominal interval.
        accel_xy_mps2: (n, 2) the samples in the sensor's axes as the filter takes them (restored
            or as recorded), before the rotation; restoration: what restoring found, or None.
        bridge_lf_sigma_mps2, bridge_lf_rate_per_s: (g + 1,) per interval of the GNSS epochs
            (``interval_of``), the Gauss-Markov error (σ, B) of the restored force where the road's
            grade is bridged over it (``accel_restore.Bridge``), else 0; None: no bridges.
        accel_grade_coupling_per_s: (n, 2) each sample's coefficient on v_u (East, North), the
            grade's gravity taken from the state (``measurements.accelerometer_h``); None: none.
    """

    t0_s: float
    accel_t_rel_s: np.ndarray | None
    accel_enu_mps2: np.ndarray | None
    theta_rad: np.ndarray | None
    gnss: tuple
    gnss_interval_s: float
    accel_xy_mps2: np.ndarray | None = None
    restoration: Restoration | None = None
    bridge_lf_sigma_mps2: np.ndarray | None = None
    bridge_lf_rate_per_s: np.ndarray | None = None
    accel_grade_coupling_per_s: np.ndarray | None = None

    @functools.cached_property
    def gnss_t_rel_s(self) -> np.ndarray:
        """(g,) the GNSS epochs' times, in order: computed once (a frozen dataclass keeps its __dict__),
        read-only, as every estimator shares it."""
        times = np.array([g.t_rel_s for g in self.gnss], dtype=float)
        times.setflags(write=False)
        return times

    def window(self, start_s: float, stop_s: float, outage_s: tuple[float, float] | None = None) -> "EstimationProblem":
        """The accelerometer samples and GNSS epochs in [start_s, stop_s) (relative times), without
        the epochs in [outage_s[0], outage_s[1]) when given (an outage made up): a short problem.

        The samples' rotation (θ and the samples before it, ``accel_xy_mps2``) and grade coupling
        are cut with them. The restoration and its bridges describe the whole run and are left out;
        bridges are per interval of the epochs, so a window that wants them takes them anew
        (``bridges_by_interval(window.gnss_t_rel_s, restoration.bridges)``).
        """
        def inside(t, span):
            return (t >= span[0]) & (t < span[1])

        gnss = tuple(g for g in self.gnss if inside(g.t_rel_s, (start_s, stop_s))
                     and not (outage_s is not None and inside(g.t_rel_s, outage_s)))
        if self.accel_t_rel_s is None:
            return EstimationProblem(self.t0_s, None, None, None, gnss, self.gnss_interval_s)
        keep = inside(self.accel_t_rel_s, (start_s, stop_s))

        def cut(array):
            return None if array is None else array[keep]

        return EstimationProblem(self.t0_s, self.accel_t_rel_s[keep], self.accel_enu_mps2[keep], cut(self.theta_rad),
                            gnss, self.gnss_interval_s, cut(self.accel_xy_mps2),
                            accel_grade_coupling_per_s=cut(self.accel_grade_coupling_per_s))

    @functools.cached_property
    def standstill(self) -> np.ndarray:
        """(g + 1,) per interval of the GNSS epochs (``interval_of``): the vehicle stands throughout,
        both its epochs standing (``standstill_epochs``); the open intervals before the first epoch
        and after the last count as driving. Read-only."""
        epochs = standstill_epochs(self.gnss_t_rel_s, np.array([g.fixed_baseline_enu_m for g in self.gnss]),
                                   self.gnss_interval_s)
        still = np.zeros(len(self.gnss) + 1, bool)
        still[1:-1] = epochs[:-1] & epochs[1:]
        still.setflags(write=False)
        return still

    @functools.cached_property
    def turning(self) -> np.ndarray:
        """(g + 1,) per interval of the GNSS epochs: the vehicle turns at either of its epochs
        (``turning_epochs``) and does not stand throughout; the open ends count as not turning.
        Read-only."""
        epochs = turning_epochs(self.gnss_t_rel_s, np.array([g.fixed_baseline_enu_m for g in self.gnss]))
        turning = np.zeros(len(self.gnss) + 1, bool)
        turning[1:-1] = (epochs[:-1] | epochs[1:]) & ~self.standstill[1:-1]
        turning.setflags(write=False)
        return turning

    def interval_of(self, t_rel_s) -> np.ndarray:
        """The interval of the GNSS epochs a propagation ending at t_rel_s crosses: j for t in
        (t_{j-1}, t_j], 0 up to the first epoch, g (the number of epochs) after the last."""
        return np.searchsorted(self.gnss_t_rel_s, t_rel_s, side="left")

    def events(self) -> list[tuple[float, int, int]]:
        """(time, kind, index) of every measurement, sorted by time, then kind (``ACCEL`` before
        ``GNSS`` at one time), then index: the order every estimator processes them in."""
        events = [(g.t_rel_s, GNSS, j) for j, g in enumerate(self.gnss)]
        if self.accel_t_rel_s is not None:
            events += [(t, ACCEL, i) for i, t in enumerate(self.accel_t_rel_s)]
        events.sort()
        return events

    def initial_state(self, model: StateModel, t_start: float) -> tuple[np.ndarray, np.ndarray]:
        """Prior (x0 (12,), P0 (12, 12)) at t_start: the first fixed epoch's baseline and velocity, the
        model's σ; where that epoch comes after t_start, the position σ grows by ``MAX_SPEED_MPS``
        times the gap (nothing is known of the motion before it). The first epoch has no central
        difference of its own: its velocity is the next epoch's where that follows within two
        intervals and ``NEXT_VELOCITY_S`` of t_start, else unknown (σ ``MAX_SPEED_MPS``). Both
        estimators start from it."""
        first = self.gnss[0]
        x0 = np.zeros(N_STATES)
        P0 = model.P0()
        x0[POS] = first.fixed_baseline_enu_m
        gap = max(first.t_rel_s - t_start, 0.0)
        P0[POS, POS] = (model.init_sigma_pos_m + MAX_SPEED_MPS * gap) ** 2 * np.eye(3)
        velocity = first.velocity_enu_mps
        if not np.all(np.isfinite(velocity)) and len(self.gnss) > 1:
            second = self.gnss[1]
            if (second.t_rel_s - first.t_rel_s <= 2.0 * self.gnss_interval_s
                    and second.t_rel_s - t_start <= NEXT_VELOCITY_S):
                velocity = second.velocity_enu_mps
        if np.all(np.isfinite(velocity)):
            x0[VEL] = velocity
        else:
            P0[VEL, VEL] = MAX_SPEED_MPS**2 * np.eye(3)
        return x0, P0

    def accelerometer(self, model: StateModel, x: np.ndarray, index: int) -> Linearization:
        """h(x), H (2, 12) and R (2, 2) of accelerometer sample ``index`` (its grade coupling on v_u
        included): ``measurements.accelerometer``, the one model every estimator's update takes."""
        coupling = self.accel_grade_coupling_per_s
        return accelerometer(model, x, None if coupling is None else coupling[index])

    def __post_init__(self):
        for name in ("bridge_lf_sigma_mps2", "bridge_lf_rate_per_s"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (len(self.gnss) + 1,):
                raise ValueError(f"{name} must hold one value per interval of the GNSS epochs "
                                 f"({len(self.gnss) + 1}), not {np.shape(value)}")
        coupling = self.accel_grade_coupling_per_s
        if coupling is not None and (self.accel_enu_mps2 is None or np.shape(coupling) != np.shape(self.accel_enu_mps2)):
            raise ValueError(f"accel_grade_coupling_per_s must be one row per accelerometer sample "
                             f"({np.shape(self.accel_enu_mps2)}), not {np.shape(coupling)}")


def bridges_by_interval(gnss_t_rel_s: np.ndarray, bridges) -> tuple[np.ndarray, np.ndarray]:
    """a_lf's (σ_b, B_b) (g + 1,) each: of the bridge with the largest σ_b each interval of the GNSS
    epochs overlaps (0, 0 for none)."""
    sigma, rate = np.zeros(gnss_t_rel_s.size + 1), np.zeros(gnss_t_rel_s.size + 1)
    for bridge in bridges:
        lo = np.searchsorted(gnss_t_rel_s, bridge.t_begin_s, side="right")
        hi = np.searchsorted(gnss_t_rel_s, bridge.t_end_s, side="left")
        larger = np.flatnonzero(sigma[lo:hi + 1] < bridge.lf_sigma_mps2) + lo
        sigma[larger], rate[larger] = bridge.lf_sigma_mps2, bridge.lf_rate_per_s
    return sigma, rate


def course_theta_rad(epoch_t_rel_s, velocity_enu_mps, t_rel_s, mounting_yaw_rad, min_speed_mps=MIN_SPEED_MPS):
    """θ at times t: the course over ground plus the mounting yaw, held while the vehicle is slow.

    The course (from East, CCW) is taken at every GNSS epoch whose speed is ≥ min_speed; a slow
    epoch takes the last good course (before the first good epoch, the first); then θ is
    interpolated linearly between epochs, unwrapped so that it never jumps by 2π.
    """
    speed = np.hypot(velocity_enu_mps[:, 0], velocity_enu_mps[:, 1])
    good = np.isfinite(speed) & (speed >= min_speed_mps)
    if not good.any():
        return np.full(np.shape(t_rel_s), float(mounting_yaw_rad))  # never moved: any θ senses alike
    index = np.where(good, np.arange(good.size), -1)
    index = np.maximum.accumulate(index)  # the last good epoch at or before each epoch
    index[index < 0] = np.argmax(good)
    course = np.arctan2(velocity_enu_mps[index, 1], velocity_enu_mps[index, 0])
    return np.interp(t_rel_s, epoch_t_rel_s, np.unwrap(course)) + mounting_yaw_rad


def estimation_problem(run: Run, pre: Preprocessed, min_speed_mps: float = MIN_SPEED_MPS) -> EstimationProblem:
    """Collect a run's accelerometer samples (restored, rotated) and fixed GNSS epochs for the estimators.

    They depend on the whole run (the restoration's offsets, like the ambiguities, the ionosphere fit
    and θ's interpolation): this is post-processing; the filter is causal in its own recursion.
    """
    m = pre.measurements
    fixed = m[m.fixed & (m.elevation_rad >= np.radians(run.model.elevation_mask_deg)) & np.isfinite(m.phase_m)]
    fixed = fixed.sort_values("epoch", kind="stable")  # the table's own order within an epoch is kept
    epochs = pre.epochs
    velocity = epochs[["ve_mps", "vn_mps", "vu_mps"]].to_numpy(float)
    baseline = epochs[["e_m", "n_m", "u_m"]].to_numpy(float)
    t_epoch = epochs.t_rel_s.to_numpy(float)
    good = epochs.fixed.to_numpy() & np.isfinite(baseline).all(axis=1)
    # arrays once, then one slice per epoch: a pandas group per epoch is far slower on long runs
    epoch = fixed.epoch.to_numpy()
    sat_ref = fixed[["sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m"]].to_numpy(float)
    sat_rov = fixed[["sat_rov_e_m", "sat_rov_n_m", "sat_rov_u_m"]].to_numpy(float)
    z = fixed.phase_m.to_numpy(float)
    freq = fixed.freq.to_numpy(np.int64)
    correlated = fixed.correlated_sd_m.to_numpy(float) ** 2 if "correlated_sd_m" in fixed else None
    if correlated is not None and not np.any(correlated > 0.0):
        correlated = None  # a run without correlated errors keeps the white R under any model's κ
    starts = np.flatnonzero(np.r_[True, np.diff(epoch) != 0])
    stops = np.r_[starts[1:], epoch.size]
    pairs = np.unique(np.column_stack([epoch, fixed.prn.to_numpy()]), axis=0)
    satellites = np.bincount(pairs[:, 0], minlength=len(epochs)) if pairs.size else np.zeros(len(epochs), int)
    gnss = [GnssEpoch(float(t_epoch[k]), sat_ref[a:b], sat_rov[a:b], z[a:b], baseline[k], velocity[k], freq[a:b],
                      None if correlated is None else correlated[a:b])
            for a, b, k in zip(starts, stops, epoch[starts]) if satellites[k] >= 4]
    if not gnss:
        raise PhasefusionError(run.path, "no GNSS epoch with fixed ambiguities: nothing to anchor the filter")
    accel_t = accel_enu = theta = accel_xy = restored = coupling = None
    if run.accel is not None:
        accel_t = run.accel.gps_time_s - pre.t0_s
        restoring = run.accel_highpass_hz is not None and run_options(run).accelerometer == "restore"
        if run.theta_deg is None or restoring:
            course_velocity = smoothed_velocity_enu_mps(t_epoch[good], baseline[good], COURSE_SMOOTHING_S)
        if run.theta_deg is not None:
            theta = np.full(accel_t.shape, np.radians(run.theta_deg))
        else:
            theta = course_theta_rad(t_epoch[good], course_velocity, accel_t,
                                     np.radians(run.mounting_yaw_deg), min_speed_mps)
        accel_xy = np.column_stack([run.accel.ax_mps2, run.accel.ay_mps2])
        lever = yaw = None
        if run.theta_deg is None:  # the vehicle's yaw is the course's: the lever arm acts through it
            epoch_velocity = np.gradient(baseline[good], t_epoch[good], axis=0)  # white: its noise is measurable
            yaw = yaw_motion(t_epoch[good], epoch_velocity, accel_t, min_speed_mps)
            if run.lever_arm_m is not None and any(run.lever_arm_m[:2]):
                lever = lever_arm_force_mps2(*yaw, run.lever_arm_m, np.radians(run.mounting_yaw_deg))
        if restoring:
            try:
                restored = restore(accel_t, accel_xy[:, 0], accel_xy[:, 1], theta, run.accel_highpass_hz,
                                   np.radians(run.mounting_yaw_deg), t_epoch[good], baseline[good], lever,
                                   gravity=run.accel_frame == "body", yaw=yaw)
            except RestorationError as error:
                raise PhasefusionError(run.path, f"{error}; or set [preprocessing] accelerometer = "
                                                 f"\"as-recorded\"") from None
            accel_xy = np.column_stack([restored.ax_mps2, restored.ay_mps2])
            found = () if restored.calibration is None else restored.calibration.findings(
                run.lever_arm_m is not None, run.accel_frame)
            for finding in found:
                warnings.warn(f"{run.path}: {finding}", PhasefusionWarning, stacklevel=2)
        elif lever is not None:  # as recorded: the lever arm's force as the coupling would pass it
            accel_xy = accel_xy + (lever if run.accel_highpass_hz is None
                                   else first_order_highpass(accel_t, lever, run.accel_highpass_hz))
        accel_enu = np.column_stack(rotate_accelerometer(accel_xy[:, 0], accel_xy[:, 1], theta))
        if restored is not None and run.accel_frame == "body":  # a level sensor senses no grade
            speed = np.interp(accel_t, t_epoch[good], np.hypot(course_velocity[:, 0], course_velocity[:, 1]))
            coupling, accel_enu = _grade_coupling(accel_t, speed, theta - np.radians(run.mounting_yaw_deg),
                                                  restored, accel_enu)
    bridge_sigma = bridge_rate = None
    if restored is not None:
        bridge_sigma, bridge_rate = bridges_by_interval(np.array([e.t_rel_s for e in gnss]), restored.bridges)
    return EstimationProblem(pre.t0_s, accel_t, accel_enu, theta, tuple(gnss), float(pre.facts.interval_s),
                        accel_xy, restored, bridge_sigma, bridge_rate, coupling)


def _grade_coupling(t_rel_s, speed_mps, forward_rad, restored: Restoration, accel_enu):
    """(coupling (n, 2), accel_enu (n, 2)) with the grade taken from the state where it can be
    (module docstring): zero in bridges, the removed force's first-order part added back."""
    bridged = np.zeros(t_rel_s.size, bool)
    for bridge in restored.bridges:
        bridged |= (t_rel_s >= bridge.t_begin_s) & (t_rel_s <= bridge.t_end_s)
    gain, offset = grade_coupling(restored.grade, np.where(bridged, 0.0, speed_mps), GRADE_COUPLING_SPEEDS_MPS)
    forward = np.column_stack([np.cos(forward_rad), np.sin(forward_rad)])
    return gain[:, None] * forward, accel_enu + offset[:, None] * forward
