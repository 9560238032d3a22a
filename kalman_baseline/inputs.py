"""What the filter consumes: the rotated accelerometer samples and the fixed GNSS epochs of one run.

θ in eq. (1), the angle from East to the accelerometer's x axis, is the vehicle's course over
ground (from the epoch-wise fixed GNSS baselines, differentiated by a quadratic Savitzky-Golay
filter over ``COURSE_SMOOTHING_S``: an eighth of the noise of central differences at 20 Hz; at
2 m/s² a 0.2° error in θ is 0.007 m/s² across track, as much as a restored accelerometer's whole
low-frequency error) plus the mounting yaw; below
``min_speed_mps`` (1 m/s by default: at 2 cm/s velocity noise the course is then good to 1°) the
course is undefined and the last good one is held (before the first, the first is used). A run
file's constant ``theta_deg`` replaces all of this.

An accelerometer whose run file declares its AC coupling (``highpass_hz``) has its low frequencies
restored first (``phasefusion.accel_restore``), unless [preprocessing] accelerometer = "as-recorded".
Given the model, the road's grade is then taken from the heights of one RTS pass over the
restored run (whose vertical is GNSS-only: no accelerometer in it) instead of the epoch-wise
baselines: half the grade error (1.4e-4 against 2.7e-4 on `city` seed 2), which on a 300 s city
drive moves the smoothed speed's k=2 coverage from 0.85 to 0.94, the filter's from 0.92 to 0.96.
So the inputs of every estimator, the forward filter's too, depend on the whole run — as the
ambiguities, the ionosphere fit and θ's interpolation already did: this is post-processing, and
the filter is causal in its own recursion, not in its inputs. (Tests and ``bench/kalman.py`` that
call ``filter_inputs`` without a model get the epoch-wise grade.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phasefusion.accel_restore import Restoration, RestorationError, restore, smoothed_velocity_enu_mps
from phasefusion.errors import PhasefusionError
from phasefusion.gnss.preprocess import Preprocessed, run_options
from phasefusion.measurements import rotate_accelerometer
from phasefusion.model import StateModel
from phasefusion.run import Run

MIN_SPEED_MPS = 1.0
COURSE_SMOOTHING_S = 0.5  # zero-phase, so no lag in turns


@dataclass(frozen=True)
class GnssEpoch:
    """The fixed single differences of one epoch (L1 and L2 rows together).

    Attributes:
        t_rel_s: the rover's true time; sat_ref_enu_m, sat_rov_enu_m: (m, 3); z_m: (m,) corrected
        phase differences; fixed_baseline_enu_m: (3,) the preprocessing's epoch-wise baseline;
        velocity_enu_mps: (3,) its epoch-wise velocity (NaN where not known).
    """

    t_rel_s: float
    sat_ref_enu_m: np.ndarray
    sat_rov_enu_m: np.ndarray
    z_m: np.ndarray
    fixed_baseline_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray


@dataclass(frozen=True)
class FilterInputs:
    """Attributes:
        t0_s: whole GPS second the relative times count from.
        accel_t_rel_s: (n,) accelerometer sample times, or None for a GNSS-only run.
        accel_enu_mps2: (n, 2) T(θ)[a_x, a_y] (eq. 1); theta_rad: (n,) the θ used.
        gnss: fixed GNSS epochs in time order; gnss_interval_s: their nominal interval.
        accel_xy_mps2: (n, 2) the samples in the sensor's axes as the filter takes them (restored
            or as recorded), before the rotation; restoration: what restoring found, or None.
    """

    t0_s: float
    accel_t_rel_s: np.ndarray | None
    accel_enu_mps2: np.ndarray | None
    theta_rad: np.ndarray | None
    gnss: tuple
    gnss_interval_s: float
    accel_xy_mps2: np.ndarray | None = None
    restoration: Restoration | None = None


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


def filter_inputs(run: Run, pre: Preprocessed, model: StateModel | None = None,
                  min_speed_mps: float = MIN_SPEED_MPS) -> FilterInputs:
    """Collect a run's accelerometer samples (restored, rotated) and fixed GNSS epochs for the estimators.

    ``model``, if given, runs the RTS pass whose heights give the road's grade (module docstring);
    without it the grade comes from the epoch-wise baselines.
    """
    m = pre.measurements
    fixed = m[m.fixed & (m.elevation_rad >= np.radians(run.model.elevation_mask_deg)) & np.isfinite(m.phase_m)]
    fixed = fixed.sort_values("epoch", kind="stable")  # the table's own order within an epoch is kept
    epochs = pre.epochs
    velocity = epochs[["ve_mps", "vn_mps", "vu_mps"]].to_numpy(float)
    baseline = epochs[["e_m", "n_m", "u_m"]].to_numpy(float)
    t_epoch = epochs.t_rel_s.to_numpy(float)
    good = epochs.fixed.to_numpy() & np.isfinite(baseline).all(axis=1)
    # arrays once, then one slice per epoch: a pandas group per epoch cost 1 ms (18 s for 15 minutes)
    epoch = fixed.epoch.to_numpy()
    sat_ref = fixed[["sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m"]].to_numpy(float)
    sat_rov = fixed[["sat_rov_e_m", "sat_rov_n_m", "sat_rov_u_m"]].to_numpy(float)
    z = fixed.phase_m.to_numpy(float)
    starts = np.flatnonzero(np.r_[True, np.diff(epoch) != 0])
    stops = np.r_[starts[1:], epoch.size]
    pairs = np.unique(np.column_stack([epoch, fixed.prn.to_numpy()]), axis=0)
    satellites = np.bincount(pairs[:, 0], minlength=len(epochs)) if pairs.size else np.zeros(len(epochs), int)
    gnss = [GnssEpoch(float(t_epoch[k]), sat_ref[a:b], sat_rov[a:b], z[a:b], baseline[k], velocity[k])
            for a, b, k in zip(starts, stops, epoch[starts]) if satellites[k] >= 4]
    if not gnss:
        raise PhasefusionError(run.path, "no GNSS epoch with fixed ambiguities: nothing to anchor the filter")
    accel_t = accel_enu = theta = accel_xy = restored = None
    if run.accel is not None:
        accel_t = run.accel.gps_time_s - pre.t0_s
        if run.theta_deg is not None:
            theta = np.full(accel_t.shape, np.radians(run.theta_deg))
        else:
            course_velocity = smoothed_velocity_enu_mps(t_epoch[good], baseline[good], COURSE_SMOOTHING_S)
            theta = course_theta_rad(t_epoch[good], course_velocity, accel_t,
                                     np.radians(run.mounting_yaw_deg), min_speed_mps)
        accel_xy = np.column_stack([run.accel.ax_mps2, run.accel.ay_mps2])
        if run.accel_highpass_hz is not None and run_options(run).accelerometer == "restore":
            def restored_inputs(track=None):
                try:
                    r = restore(accel_t, accel_xy[:, 0], accel_xy[:, 1], theta, run.accel_highpass_hz,
                                np.radians(run.mounting_yaw_deg), t_epoch[good], baseline[good], track)
                except RestorationError as error:
                    raise PhasefusionError(run.path, f"{error}; or set [preprocessing] accelerometer = "
                                                     f"\"as-recorded\"") from None
                xy = np.column_stack([r.ax_mps2, r.ay_mps2])
                return FilterInputs(pre.t0_s, accel_t, np.column_stack(rotate_accelerometer(xy[:, 0], xy[:, 1], theta)),
                                    theta, tuple(gnss), float(pre.facts["interval_s"]), xy, r)

            inputs = restored_inputs()
            return inputs if model is None else restored_inputs(smoothed_track(model, inputs))
        accel_enu = np.column_stack(rotate_accelerometer(accel_xy[:, 0], accel_xy[:, 1], theta))
    return FilterInputs(pre.t0_s, accel_t, accel_enu, theta, tuple(gnss), float(pre.facts["interval_s"]),
                        accel_xy, restored)


def smoothed_track(model: StateModel, inputs: FilterInputs):
    """(t_s, r_enu_m) at the fixed GNSS epochs from one compiled RTS pass over the inputs.

    Only where there was GNSS: through an outage the pass's heights are a random walk's guess,
    and ``road_grade`` bridges the gap itself.
    """
    from .fast_rts import rts_smooth_fast  # the estimator, for its heights: imported when used

    _, x, _ = rts_smooth_fast(model, inputs, covariance="marginal")
    t = np.array([epoch.t_rel_s for epoch in inputs.gnss])
    t = t[(t >= inputs.accel_t_rel_s[0]) & (t <= inputs.accel_t_rel_s[-1])]
    # one sample per epoch (an accelerometer dropout or a slow sensor can give two epochs one sample)
    nearest = np.unique(np.clip(np.searchsorted(inputs.accel_t_rel_s, t), 0, inputs.accel_t_rel_s.size - 1))
    return inputs.accel_t_rel_s[nearest], x[nearest, :3]
