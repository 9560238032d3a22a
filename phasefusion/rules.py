"""Rules the whole product applies alike, each defined once: gaps, standstill, honest coverage.

A rule retyped in two places drifts; every module and test imports these names instead.
"""

import math

import numpy as np

KMH_PER_MPS = 3.6

# A step between consecutive samples or epochs longer than GAP_FACTOR times their normal interval
# is a gap: halfway between one missed sample (2×) and the jitter of a regular one (1×).
GAP_FACTOR = 1.5

# A vehicle whose horizontal speed is below this stands (the standstill's process noise and the
# standing/moving split of the metrics both use it).
STANDSTILL_SPEED_MPS = 0.1
STANDSTILL_SPEED_KMH = STANDSTILL_SPEED_MPS * KMH_PER_MPS

# A moving vehicle manoeuvres while its horizontal acceleration across (turning) or along
# (braking-accelerating) its course reaches this, 0.05 g: a body-fixed sensor's pitch and roll
# (1–6°/g) and a lever arm's ω×(ω×l) start to tilt or bias it at the level of its own noise.
# Below it in both, the vehicle cruises.
MANOEUVRE_ACCELERATION_MPS2 = 0.5
# Driving regimes in the order they are assigned: every sample falls in exactly one of the last
# four ("moving" is the union of the last three), turning before braking-accelerating.
DRIVING_REGIMES = ("standing", "moving", "cruising", "braking-accelerating", "turning")

# Expanded uncertainty k = 2, and the share of a Gaussian error inside ±kσ: P(|z| ≤ 2) = 0.9545.
COVERAGE_FACTOR = 2.0
HONEST_COVERAGE = math.erf(COVERAGE_FACTOR / math.sqrt(2.0))
# The pooled k = 2 coverage a Monte Carlo or a many-seed test accepts: 95 ± 2 %.
COVERAGE_BAND = (0.93, 0.97)
# The paper's own figure for its drive: the expanded uncertainty of speed, about ±0.2 km/h at k = 2.
PAPER_U95_SPEED_KMH = 0.2


def gap_threshold_s(interval_s):
    """The longest step that is not a gap, s: ``GAP_FACTOR · interval_s``."""
    return GAP_FACTOR * interval_s


def regular_stretches(x: np.ndarray, max_step: float) -> list:
    """(start, stop) index pairs of the runs of x whose steps are at most max_step (the gap rule's
    ``gap_threshold_s`` for times)."""
    breaks = np.flatnonzero(np.diff(x) > max_step) + 1
    return list(zip(np.r_[0, breaks], np.r_[breaks, x.size]))


def gaps_after(t_s: np.ndarray, interval_s) -> np.ndarray:
    """Whether each step ``t_s[i] → t_s[i+1]`` is a gap, shape (n-1,) bool.

    Args:
        t_s: sample or epoch times, shape (n,), s, non-decreasing.
        interval_s: the normal step, s (a scalar, or one per step).
    """
    return np.diff(np.asarray(t_s, float)) > gap_threshold_s(interval_s)


def driving_regimes(ve_mps, vn_mps, ae_mps2, an_mps2, standing=None) -> dict:
    """The samples of each of ``DRIVING_REGIMES``, from horizontal velocity and acceleration.

    Args:
        ve_mps, vn_mps, ae_mps2, an_mps2: (n,) east/north velocity (m/s) and acceleration (m/s²).
        standing: (n,) bool, the standstill when it is known otherwise (a truth's speed column);
            None: from the velocity.

    Returns:
        {regime: (n,) bool}: standing where the speed |v| < ``STANDSTILL_SPEED_MPS``; of the rest,
        turning where |a_lat| = |v_e a_n − v_n a_e| / |v| ≥ ``MANOEUVRE_ACCELERATION_MPS2``, else
        braking-accelerating where |a_long| = |v·a| / |v| reaches it, else cruising (also where
        |v| = 0 but ``standing`` says moving); moving is the union of the last three. One split serves the metrics (on the truth) and ``tune`` (on
        the run's own estimate), so a regime means the same in both.
    """
    ve, vn, ae, an = (np.asarray(x, float) for x in (ve_mps, vn_mps, ae_mps2, an_mps2))
    speed = np.hypot(ve, vn)
    standing = speed < STANDSTILL_SPEED_MPS if standing is None else np.asarray(standing, bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        along = np.abs(ve * ae + vn * an) / speed
        across = np.abs(ve * an - vn * ae) / speed
    turning = ~standing & (across >= MANOEUVRE_ACCELERATION_MPS2)
    longitudinal = ~standing & ~turning & (along >= MANOEUVRE_ACCELERATION_MPS2)
    cruising = ~standing & ~turning & ~longitudinal
    return {"standing": standing, "moving": ~standing, "cruising": cruising,
            "braking-accelerating": longitudinal, "turning": turning}
