"""Where the vehicle stands: the one regime in which its motion is known, nil.

A standstill is found in the GNSS epochs' own baselines, before any model: the preprocessing's
epoch-wise fixed positions. The estimators give the acceleration random walk its standstill α
over the intervals of epochs a standstill spans (``StateModel.standstill_rw_ratio``,
``phasefusion.problem.interval_alpha``), and the process-noise identification reads the
driving dynamics from the rest (``phasefusion.tuning``): a structure function averaged over a
run that stands half the time is half the driving's, and an α fitted to it makes a filter
overconfident while the vehicle moves.
"""

from __future__ import annotations

import numpy as np

from .accel_restore import smoothed_velocity_enu_mps
from .rules import STANDSTILL_SPEED_MPS, driving_regimes, gaps_after

STANDSTILL_SMOOTHING_S = 1.0  # a second of epochs: the speed to a few mm/s
STANDSTILL_MARGIN_S = 1.0  # and a second from any motion
# a turn's epochs reach a second beyond its lateral acceleration: the body's roll answers it on a
# suspension of 1.2-1.8 Hz, damped, and settles within about that
TURNING_MARGIN_S = 1.0


def standstill_epochs(t_rel_s: np.ndarray, baseline_enu_m: np.ndarray, interval_s: float) -> np.ndarray:
    """(g,) whether the vehicle stands at each GNSS epoch, from the epochs' own baselines.

    Standing: the speed (3-D, so a vertical motion counts; ``accel_restore.smoothed_velocity_enu_mps``
    over ``STANDSTILL_SMOOTHING_S``, a few mm/s of noise) is below ``STANDSTILL_SPEED_MPS`` at
    every epoch within ``STANDSTILL_MARGIN_S`` and no gap of the epochs lies that near: the
    epochs around a start or a stop count as driving, where a random walk too stiff for the
    motion would make the estimators overconfident.
    """
    t = np.asarray(t_rel_s, float)
    if t.size < 2:
        return np.zeros(t.size, bool)
    v = smoothed_velocity_enu_mps(t, np.asarray(baseline_enu_m, float), STANDSTILL_SMOOTHING_S)
    with np.errstate(invalid="ignore"):
        slow = np.linalg.norm(v, axis=1) < STANDSTILL_SPEED_MPS  # NaN (no velocity): not known to stand
    gap = gaps_after(t, interval_s)
    # the times at which the motion is not known to be nil: fast epochs and both ends of each gap
    unsure = np.concatenate([t[~slow], t[:-1][gap], t[1:][gap]])
    return slow & (_distance_to(t, unsure) > STANDSTILL_MARGIN_S)


def turning_epochs(t_rel_s: np.ndarray, baseline_enu_m: np.ndarray) -> np.ndarray:
    """(g,) whether the vehicle turns at each GNSS epoch, from the epochs' own baselines.

    Turning (``rules.driving_regimes``): within ``TURNING_MARGIN_S`` of an epoch whose horizontal
    acceleration across its course reaches ``rules.MANOEUVRE_ACCELERATION_MPS2``, velocity and
    acceleration the quadratic Savitzky-Golay derivatives over ``STANDSTILL_SMOOTHING_S`` (the
    acceleration as the velocity's derivative; a few cm/s² of noise at 20 Hz). An epoch without
    a velocity (an outage's edge) is not known to turn.
    """
    t = np.asarray(t_rel_s, float)
    if t.size < 3:
        return np.zeros(t.size, bool)
    v = smoothed_velocity_enu_mps(t, np.asarray(baseline_enu_m, float), STANDSTILL_SMOOTHING_S)
    a = np.full_like(v, np.nan)
    finite = np.isfinite(v).all(axis=1)
    if finite.sum() >= 3:
        a[finite] = smoothed_velocity_enu_mps(t[finite], v[finite], STANDSTILL_SMOOTHING_S)
    with np.errstate(invalid="ignore"):
        turning = driving_regimes(v[:, 0], v[:, 1], a[:, 0], a[:, 1])["turning"]
    return _distance_to(t, t[turning]) <= TURNING_MARGIN_S


def _distance_to(t: np.ndarray, marks: np.ndarray) -> np.ndarray:
    """(n,) the distance of each time in t to the nearest of ``marks`` (inf without marks)."""
    if marks.size == 0:
        return np.full(t.size, np.inf)
    marks = np.sort(marks)
    after = np.clip(np.searchsorted(marks, t), 0, marks.size - 1)
    before = np.clip(after - 1, 0, marks.size - 1)
    return np.minimum(np.abs(marks[after] - t), np.abs(marks[before] - t))
