"""The low frequencies an AC-coupled accelerometer does not pass, restored before the estimators.

The paper's accelerometers do not capture frequencies below 0.2 Hz (section 3) and its model
leaves that part to a Gauss-Markov state a_lf (eq. 15-16) whose driving noise must cover
everything a drive's low-frequency acceleration can do. But a first-order coupling of known corner
ω_c is invertible: its output y obeys ẏ = ḟ - ω_c y, so the specific force is

    f(t) = y(t) + ω_c ∫₀ᵗ y dt' + f(0) - y(0),                                  (R1)

up to the integration constant f(0) - y(0). Integrated the same way, the output offset b that
follows the coupling becomes a ramp ω_c b t. Both constants, per axis, are fitted to the run's fixed GNSS
baselines (``fit_offsets``). The grade of the road tilts gravity into the forward axis,
g sin(atan(du/ds)), which an AC-coupled sensor mostly filtered away but the restored one passes in
full; the grade du/ds comes from the GNSS heights against the distance travelled (``road_grade``)
and its force is removed (``grade_force_mps2``). What remains for a_lf is the residual of these
fits: millimetres per second squared instead of the whole sub-0.2 Hz acceleration, which makes the
velocity several times more precise and its σ honest (see ``bench/noise_seeds.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import integrate, interpolate, signal

from .measurements import rotate_accelerometer

STANDARD_GRAVITY_MPS2 = 9.80665
GRADE_SPACING_M = 0.5  # the distance grid the heights are resampled onto
# Savitzky-Golay window along the road for du/ds, cubic. Grade error against the simulated road (an
# RTS pass's heights, 300 s): 20 m 1.66e-4 / 2.61e-4 (city seed 2 / paper seed 2), 40 m 1.04e-4 /
# 1.77e-4, 60 m 2.94e-4 / 7.05e-4: the noise falls until the road's shortest waves (80 m) bend.
# From the epoch-wise heights, which the restoration uses, 40 m gives 1.55e-4 / 1.97e-4.
GRADE_WINDOW_M = 40.0
MIN_GRADE_WINDOW_M = 10.0  # a shorter drive takes half its length (20 s of `paper` moves 40 m)
STOPPED_SPEED_MPS = 0.2  # below this the distance travelled stops growing (velocity noise is ~1 cm/s)
SPEED_SMOOTHING_S = 1.0
MIN_FIT_EPOCHS = 20  # the offsets have 8 unknowns with the start position and velocity
MIN_FIT_SPAN_S = 4.0  # and need time: over 1 s the offset's σ is 0.27 m/s², over 5 s 1e-3 (5 mm positions)


@dataclass(frozen=True)
class Restoration:
    """A run's accelerometer with its coupling inverted (sensor axes x, y).

    Attributes:
        ax_mps2, ay_mps2: (n,) restored specific force minus the road grade's gravity, per axis.
        offset_mps2: (2,) b, the output offset the fit found (x, y).
        initial_force_mps2: (2,) f(0), the force the coupling had settled on at the first sample.
        grade_max: largest |du/ds| of the road.
        residual_rms_m: RMS of the fit's horizontal position residual (what a_lf is left to carry).
        dropouts: gaps in the accelerometer's samples, each given its own constant.
    """

    ax_mps2: np.ndarray
    ay_mps2: np.ndarray
    offset_mps2: np.ndarray
    initial_force_mps2: np.ndarray
    grade_max: float
    residual_rms_m: float
    dropouts: int


def restore_dc(t_s: np.ndarray, y_mps2: np.ndarray, corner_hz: float) -> np.ndarray:
    """Invert a first-order high-pass of corner ``corner_hz``: eq. (R1) with f(0) - y(0) = 0.

    The trapezoid rule is the inverse of the bilinear-transform coupling (to (π f_c / f_s)²/3, 1e-7
    at 0.2 Hz and 1 kHz). Args: t_s (n,), y_mps2 (n,) or (n, k). Returns the same shape.
    """
    omega = 2.0 * np.pi * corner_hz
    return y_mps2 + omega * integrate.cumulative_trapezoid(y_mps2, t_s, axis=0, initial=0.0)  # eq. (R1)


def smoothed_velocity_enu_mps(t_s: np.ndarray, r_enu_m: np.ndarray, window_s: float) -> np.ndarray:
    """Velocity (k, 3) at the epochs: a quadratic Savitzky-Golay derivative over ``window_s``.

    Zero-phase, so it follows turns without lag, and within each stretch of regular epochs only (an
    outage is not smoothed across); a stretch shorter than the window takes central differences.
    """
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    window = max(int(round(window_s / dt)) | 1, 5)
    v = np.full(r_enu_m.shape, np.nan)
    for start, stop in regular_stretches(t_s, 1.5 * dt):
        if stop - start > window:
            v[start:stop] = signal.savgol_filter(r_enu_m[start:stop], window, 2, deriv=1, delta=dt, axis=0)
        elif stop - start > 1:
            v[start:stop] = np.gradient(r_enu_m[start:stop], t_s[start:stop], axis=0)
    return v


def travelled_distance_m(t_s: np.ndarray, r_enu_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along the path and speed (k,) each, from positions (k, 3).

    The speed is ``smoothed_velocity_enu_mps`` over a second (noise a few mm/s), cut to zero below
    STOPPED_SPEED_MPS so that a stop does not creep; across a gap in the epochs (an outage) the
    straight line from the last position to the next is what is known.
    """
    dt = float(np.median(np.diff(t_s))) if t_s.size > 1 else 1.0
    v = smoothed_velocity_enu_mps(t_s, r_enu_m, SPEED_SMOOTHING_S)
    speed = np.nan_to_num(np.hypot(v[:, 0], v[:, 1]))
    speed[speed < STOPPED_SPEED_MPS] = 0.0
    steps = np.zeros(t_s.size)
    steps[1:] = 0.5 * (speed[1:] + speed[:-1]) * np.diff(t_s)  # trapezoid
    gaps = np.flatnonzero(np.diff(t_s) > 1.5 * dt) + 1
    steps[gaps] = np.hypot(*(r_enu_m[gaps, :2] - r_enu_m[gaps - 1, :2]).T)  # across a gap: the chord
    return np.cumsum(steps), speed


def regular_stretches(x: np.ndarray, max_step: float) -> list:
    """(start, stop) index pairs of the runs of x whose steps are at most max_step."""
    breaks = np.flatnonzero(np.diff(x) > max_step) + 1
    return list(zip(np.r_[0, breaks], np.r_[breaks, x.size]))


def _grade_of_distance(s_m: np.ndarray, u_m: np.ndarray, gaps_s_m=(), window_m: float = GRADE_WINDOW_M):
    """du/ds as a function of s, from heights u at increasing distances s (unique).

    Each stretch of road between two outages (``gaps_s_m``: the distance where each outage
    begins) is resampled onto a 0.5 m grid and differentiated by a cubic Savitzky-Golay filter
    over ``window_m``; across an outage the road is a cubic Hermite between the heights and slopes at its
    two ends, so its grade is smooth through the gap instead of jumping to the chord's. A stretch
    of a single epoch has no slope of its own: the bridge passes over it.
    """
    knots_s, knots_slope = [], []
    window = int(round(window_m / GRADE_SPACING_M)) | 1
    ends = []  # (s, smoothed u, slope) at the first and last point of each stretch
    cuts = np.unique(np.searchsorted(s_m, np.asarray(gaps_s_m, float), side="right"))
    cuts = cuts[(cuts > 0) & (cuts < s_m.size)]
    for start, stop in zip(np.r_[0, cuts], np.r_[cuts, s_m.size]):
        if stop - start < 2:
            continue
        grid = np.arange(s_m[start], s_m[stop - 1] + 0.5 * GRADE_SPACING_M, GRADE_SPACING_M)
        u_grid = np.interp(grid, s_m[start:stop], u_m[start:stop])
        if grid.size >= window:
            u_smooth = signal.savgol_filter(u_grid, window, 3, delta=GRADE_SPACING_M)
            slope = signal.savgol_filter(u_grid, window, 3, deriv=1, delta=GRADE_SPACING_M)
        else:  # shorter than the window: one straight line through its heights
            line = np.polyfit(s_m[start:stop] - s_m[start], u_m[start:stop], 1)
            u_smooth, slope = np.polyval(line, grid - grid[0]), np.full(grid.size, line[0])
        knots_s.append(grid)
        knots_slope.append(slope)
        ends.append(((grid[0], u_smooth[0], slope[0]), (grid[-1], u_smooth[-1], slope[-1])))
    if not ends:
        return lambda s: np.zeros(np.shape(s))
    for (_, before), (after, _) in zip(ends[:-1], ends[1:]):
        hermite = interpolate.CubicHermiteSpline([before[0], after[0]], [before[1], after[1]],
                                                 [before[2], after[2]])
        inside = np.arange(before[0] + GRADE_SPACING_M, after[0], GRADE_SPACING_M)
        knots_s.append(inside)
        knots_slope.append(hermite(inside, 1))
    s_all, slope_all = np.concatenate(knots_s), np.concatenate(knots_slope)
    order = np.argsort(s_all, kind="stable")
    return lambda s: np.interp(s, s_all[order], slope_all[order])


def road_grade(t_s: np.ndarray, r_enu_m: np.ndarray, t_query_s: np.ndarray | None = None) -> np.ndarray:
    """du/ds of the road under the vehicle at t_query_s (default: the epochs t_s).

    The height is a function of where the vehicle is on the road, so a stop keeps the grade of the
    place it stands on, and noise in time does not enter (``_grade_of_distance``). Between epochs,
    and through an outage, the distance travelled is a cubic Hermite in time through the epochs'
    distances and speeds: exact for constant acceleration. A run that moves less than 80 m takes half
    its distance as the window; one that moves less than 20 m has no measurable grade: zero.
    """
    t_query_s = t_s if t_query_s is None else t_query_s
    s, speed = travelled_distance_m(t_s, r_enu_m)
    window_m = min(GRADE_WINDOW_M, 0.5 * s[-1])  # a short drive: half of what it travelled
    if window_m < MIN_GRADE_WINDOW_M:
        return np.zeros(np.shape(t_query_s))
    s_unique, first = np.unique(s, return_index=True)
    counts = np.diff(np.r_[first, s.size])
    u_mean = np.add.reduceat(r_enu_m[:, 2], first) / counts  # a stop: its heights averaged
    dt = float(np.median(np.diff(t_s)))
    outages = np.flatnonzero(np.diff(t_s) > 1.5 * dt)  # the epoch before each gap in time
    grade_of = _grade_of_distance(s_unique, u_mean, s[outages], window_m)
    distance = interpolate.CubicHermiteSpline(t_s, s, speed)(np.clip(t_query_s, t_s[0], t_s[-1]))
    return grade_of(np.maximum.accumulate(distance))  # the spline can dip a hair between stopped epochs


def grade_force_mps2(grade, mounting_yaw_rad: float) -> np.ndarray:
    """Gravity along the tilted forward axis, g sin(atan(grade)), in the sensor's x, y (n, 2)."""
    forward = STANDARD_GRAVITY_MPS2 * grade / np.sqrt(1.0 + grade**2)
    c, s = np.cos(mounting_yaw_rad), np.sin(mounting_yaw_rad)
    return np.column_stack([c * forward, -s * forward])  # T(yaw)ᵀ [forward, 0]


def _double_integral(x, t):
    return integrate.cumulative_trapezoid(integrate.cumulative_trapezoid(x, t, axis=0, initial=0.0),
                                          t, axis=0, initial=0.0)


def fit_offsets(t_s, force_xy_mps2, theta_rad, gnss_t_s, gnss_en_m, extra_xy=(), step_times_s=()):
    """The restored force's error per sensor axis, from the GNSS horizontal positions.

    The restored force is f + y(0) - f(0) + ω_c b t (eq. R1 on y = HP(f) + b): a constant c0
    and a ramp c1 t per axis. Rotated by θ and integrated twice it must follow the GNSS positions
    up to a start position and velocity:

        r_gnss(t) - ∬ T(θ) f̂ = p0 + v0 t - ∬ T(θ) (c0 + c1 t' + Σ_j k_j x_j(t') + Σ_i d_i [t' ≥ t_i]),

    linear in all of them, solved by least squares. ``extra_xy`` are further error shapes x_j (n, 2)
    in sensor axes (each axis its own coefficient: ∫y for an error in the coupling's corner), and
    ``step_times_s`` the ends of accelerometer dropouts, after which the integral of eq. (R1) is off
    by a new constant d_i (it bridged the missing samples with a straight line).

    Args:
        t_s (n,), force_xy_mps2 (n, 2), theta_rad (n,): restored samples and their θ.
        gnss_t_s (k,), gnss_en_m (k, 2): fixed GNSS epochs inside [t_s[0], t_s[-1]].
    Returns:
        (coefficients (c, 2): c0, c1, each extra shape's k, each step's d, per sensor axis;
        the correction (n, 2) to subtract from the force; residual_rms_m).
    """
    fe, fn = rotate_accelerometer(force_xy_mps2[:, 0], force_xy_mps2[:, 1], theta_rad)
    measured = np.column_stack([np.interp(gnss_t_s, t_s, p) for p in _double_integral(np.column_stack([fe, fn]), t_s).T])
    y = (gnss_en_m - measured).T.ravel()  # east rows, then north rows
    ones, zeros = np.ones_like(gnss_t_s), np.zeros_like(gnss_t_s)
    columns = [np.r_[ones, zeros], np.r_[gnss_t_s, zeros], np.r_[zeros, ones], np.r_[zeros, gnss_t_s]]
    # every error shape as (n, 2), one coefficient per sensor axis
    shapes = ([np.ones((t_s.size, 2)), np.column_stack([t_s, t_s])] + list(extra_xy)
              + [np.repeat((t_s >= t).astype(float)[:, None], 2, axis=1) for t in step_times_s])
    correction_basis = []
    for shape in shapes:
        for axis in range(2):  # sensor axis x, then y
            unit = np.zeros((t_s.size, 2))
            unit[:, axis] = shape[:, axis]
            ue, un = rotate_accelerometer(unit[:, 0], unit[:, 1], theta_rad)
            integrated = _double_integral(np.column_stack([ue, un]), t_s)
            columns.append(-np.r_[np.interp(gnss_t_s, t_s, integrated[:, 0]), np.interp(gnss_t_s, t_s, integrated[:, 1])])
            correction_basis.append(unit)
    A = np.column_stack(columns)
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    x = np.linalg.lstsq(A / scale, y, rcond=None)[0] / scale
    residual = y - A @ x
    coefficients = x[4:].reshape(-1, 2)
    correction = sum(c * basis for c, basis in zip(x[4:], correction_basis))
    return coefficients, correction, float(np.sqrt(np.mean(residual**2)))


class RestorationError(ValueError):
    """The run cannot be restored (too short, too few fixed epochs); the message says why."""


def restore(t_s, ax_mps2, ay_mps2, theta_rad, corner_hz: float, mounting_yaw_rad: float,
            gnss_t_s, gnss_enu_m) -> Restoration:
    """The accelerometer of a run with its coupling inverted, offsets fitted and grade removed.

    Args:
        t_s (n,), ax_mps2, ay_mps2 (n,): samples, times relative to the GNSS epochs' origin.
        theta_rad (n,): θ of eq. (1) at each sample; corner_hz: the coupling's corner (the
            datasheet's). It is not fitted: an error shape ∫y per axis (``fit_offsets``' extra
            shapes) lowered the position residual but raised the force's true low-frequency error
            from 0.005 to 0.009 m/s² on `city` seed 2 (it soaks up the grade's and θ's errors). A
            corner 5 % off leaves about 0.04 m/s²: it shows as a larger ``residual_rms_m``.
        mounting_yaw_rad: sensor x axis from the vehicle's forward axis, CCW.
        gnss_t_s (k,), gnss_enu_m (k, 3): the fixed epoch-wise baselines, in time order.
    Raises:
        RestorationError: fewer than MIN_FIT_EPOCHS fixed epochs, or less than MIN_FIT_SPAN_S of
        them, inside the accelerometer's span.
    """
    inside = (gnss_t_s >= t_s[0]) & (gnss_t_s <= t_s[-1])
    span = float(np.ptp(gnss_t_s[inside])) if inside.any() else 0.0
    if np.count_nonzero(inside) < MIN_FIT_EPOCHS or span < MIN_FIT_SPAN_S:
        raise RestorationError(f"{np.count_nonzero(inside)} fixed GNSS epochs over {span:.2f} s inside the "
                               f"accelerometer's span (need {MIN_FIT_EPOCHS} over {MIN_FIT_SPAN_S:g} s) to "
                               f"restore its low frequencies")
    grade = road_grade(gnss_t_s, gnss_enu_m, t_s)
    y = np.column_stack([ax_mps2, ay_mps2])
    since_s = t_s - t_s[0]  # the integral of eq. (R1) starts at the first sample
    force = restore_dc(since_s, y, corner_hz) - grade_force_mps2(grade, mounting_yaw_rad)
    dt = float(np.median(np.diff(t_s)))
    dropouts = since_s[1:][np.diff(t_s) > 1.5 * dt]  # the first sample after each gap in the samples
    coefficients, correction, rms = fit_offsets(since_s, force, theta_rad, gnss_t_s[inside] - t_s[0],
                                                gnss_enu_m[inside, :2], step_times_s=dropouts)
    force -= correction
    c0, c1 = coefficients[0], coefficients[1]
    offset = c1 / (2.0 * np.pi * corner_hz)  # c1 = ω_c b, c0 = y(0) - f(0)
    return Restoration(force[:, 0], force[:, 1], offset, y[0] - c0, float(np.max(np.abs(grade))), rms,
                       int(dropouts.size))
