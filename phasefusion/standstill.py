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
from .rules import STANDSTILL_SPEED_MPS, gaps_after

STANDSTILL_SMOOTHING_S = 1.0  # a second of epochs: the speed to a few mm/s
STANDSTILL_MARGIN_S = 1.0  # and a second from any motion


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
    unsure = np.sort(np.concatenate([t[~slow], t[:-1][gap], t[1:][gap]]))
    if unsure.size == 0:
        return slow
    after = np.clip(np.searchsorted(unsure, t), 0, unsure.size - 1)
    before = np.clip(after - 1, 0, unsure.size - 1)
    nearest = np.minimum(np.abs(unsure[after] - t), np.abs(unsure[before] - t))
    return slow & (nearest > STANDSTILL_MARGIN_S)
