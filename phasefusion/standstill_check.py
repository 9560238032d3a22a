"""The standstill's α checked against the run itself: its smoothed velocity there is its own error.

Where the vehicle stands (``EstimationProblem.standstill``) its true velocity is nil, so the
smoothed velocity there is the error its σ must describe. A time-correlated error per satellite
(multipath at a still antenna) moves the position slowly; the likelihood, against the epochs'
white noise, cannot see it, and a standstill α at its search's floor gives a σ_v 2-4 times small.
The test, over the standstill samples k and the axes i checked (v̂, σ from the compiled RTS pass,
the batch smoother's own to rounding, under the standstill ratio r of those axes):

    q(r) = Σ_k Σ_i v̂_ik² / Σ_k Σ_i σ_ik²          (S1)

Where q exceeds 1 by ``SIGNIFICANCE`` standard errors √(2 / n_eff) (n_eff: samples over the τ_int
of z = v̂/σ), r is raised until q(r) = 1; on a GNSS-only run, where it falls as far below, lowered.
Only windows around the standstills are smoothed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from .kalman_baseline.fast_rts import rts_smooth_fast
from .model import VEL, StateModel
from .statistics import integrated_autocorrelation_time

SIGNIFICANCE = 3.0  # standard errors of q above 1 before r is raised (a white run keeps its r)
# smoothed either side of a standstill: many times the smoother's reach at a standstill's α (1-2 s)
CHECK_MARGIN_S = 10.0
RATIO_XTOL = 0.02  # in ln r: 2 %
# how far below the likelihood's ratio a GNSS-only run's may be lowered: epochs 30 s apart let
# v wander by α·τ³/3 between them, so a still antenna's α is many decades below any driving one's
LOWEST_FACTOR = 1e-12


@dataclass(frozen=True)
class StandstillCheck:
    """The check of one group of axes.

    Attributes:
        axes: the axes checked (0, 1: horizontal; 2: up).
        start_ratio, start_q: the standstill ratio before and q (S1) under it.
        n_eff: the effective independent samples of z = v̂/σ.
        ratio, q: the ratio chosen and q under it (the start's where not raised).
        raised: whether q was significantly above 1, and the ratio raised.
        lowered: whether q was significantly below 1 on a GNSS-only run, and the ratio lowered.
    """

    axes: tuple
    start_ratio: float
    start_q: float
    n_eff: float
    ratio: float
    q: float
    raised: bool
    lowered: bool = False

    @property
    def limit(self) -> float:
        """The q above which the ratio is raised: 1 + ``SIGNIFICANCE`` √(2 / n_eff)."""
        return 1.0 + SIGNIFICANCE * np.sqrt(2.0 / max(self.n_eff, 1.0))

    @property
    def lower_limit(self) -> float:
        """The q below which a GNSS-only run's ratio is lowered: 1 − ``SIGNIFICANCE`` √(2 / n_eff)."""
        return 1.0 - SIGNIFICANCE * np.sqrt(2.0 / max(self.n_eff, 1.0))


def standstill_windows(inputs) -> list[tuple[float, float]]:
    """[start, stop) of each window around the run's standstills, ``CHECK_MARGIN_S`` either side,
    overlapping ones merged (relative times)."""
    still = np.asarray(inputs.standstill, bool)
    t = inputs.gnss_t_rel_s
    windows = []
    j = 1
    while j < still.size - 1:
        if not still[j]:
            j += 1
            continue
        k = j
        while k + 1 < still.size - 1 and still[k + 1]:
            k += 1
        start, stop = t[j - 1] - CHECK_MARGIN_S, t[k] + CHECK_MARGIN_S
        if windows and start <= windows[-1][1]:
            windows[-1] = (windows[-1][0], stop)
        else:
            windows.append((start, stop))
        j = k + 1
    return windows


def _with_ratio(model: StateModel, axes, ratio: float) -> StateModel:
    r = list(model.standstill_rw_ratio)
    for axis in axes:
        r[axis] = ratio
    return model.replace(standstill_rw_ratio=tuple(r))


def standstill_velocity(model: StateModel, inputs, windows, axes) -> tuple[np.ndarray, np.ndarray, list]:
    """v̂ and σ² (k, len(axes)) at the standstill samples of the windows (the whole run's standstill
    intervals), and per window the (k_w, len(axes)) z = v̂/σ, from the compiled RTS pass."""
    values, variances, z = [], [], []
    columns = [VEL.start + i for i in axes]
    for start, stop in windows:
        window = inputs.window(start, stop)
        forward, x, P = rts_smooth_fast(model, window, covariance="marginal")
        still = inputs.standstill[inputs.interval_of(forward.t_rel_s)]
        if not still.any():
            continue
        v, var = x[still][:, columns], P[still][:, columns]
        values.append(v)
        variances.append(var)
        z.append(v / np.sqrt(var))
    if not values:
        return np.zeros((0, len(axes))), np.zeros((0, len(axes))), []
    return np.concatenate(values), np.concatenate(variances), z


def effective_samples(z: list) -> float:
    """Σ over windows and axes of n / τ_int of z: the independent samples behind q."""
    return float(sum(column.size / integrated_autocorrelation_time(column) for zw in z for column in zw.T))


def check_standstill_ratio(model: StateModel, inputs, axes=(0, 1)) -> StandstillCheck | None:
    """Test the model's standstill ratio of ``axes`` against the run's standstills (S1) and raise
    it, within [the model's, 1], to q = 1 where q is significantly above 1; on a GNSS-only run
    lower it, down to ``LOWEST_FACTOR`` times the model's, where q is significantly below 1. With
    1 kHz accelerometer steps an α below the likelihood's floor would make the smoother's Q⁻¹
    ill-conditioned, and there the accelerometers hold the standstill's velocity anyway.

    Returns:
        The check, or None where the run never stands.
    """
    axes = tuple(axes)
    windows = standstill_windows(inputs)
    if not windows:
        return None
    start = model.standstill_rw_ratio[axes[0]]

    tried = {}

    def q_of(ratio):  # one RTS pass per ratio tried
        if ratio not in tried:
            v, var, z = standstill_velocity(_with_ratio(model, axes, ratio), inputs, windows, axes)
            tried[ratio] = (float(np.sum(v**2) / np.sum(var)) if v.size else 1.0, z)
        return tried[ratio]

    start_q, z = q_of(start)
    n_eff = effective_samples(z)
    check = StandstillCheck(axes, start, start_q, n_eff, start, start_q, False)
    if start_q < check.lower_limit and inputs.accel_t_rel_s is None:
        lowest = start * LOWEST_FACTOR
        low_q, _ = q_of(lowest)
        if low_q < 1.0:
            return StandstillCheck(axes, start, start_q, n_eff, lowest, low_q, False, True)
        ratio = _root(q_of, lowest, start)
        return StandstillCheck(axes, start, start_q, n_eff, ratio, q_of(ratio)[0], False, True)
    if start_q <= check.limit or start >= 1.0:
        return check
    top_q, _ = q_of(1.0)
    if top_q > 1.0:  # even the driving's α leaves the standstill's σ too small: take it
        return StandstillCheck(axes, start, start_q, n_eff, 1.0, top_q, True)
    ratio = _root(q_of, start, 1.0)
    return StandstillCheck(axes, start, start_q, n_eff, ratio, q_of(ratio)[0], True)


def _root(q_of, low: float, high: float) -> float:
    """The ratio in [low, high] with q = 1 (q falls as the ratio grows), to ``RATIO_XTOL`` in ln r."""
    return float(np.exp(optimize.brentq(lambda x: np.log(q_of(float(np.exp(x)))[0]), np.log(low), np.log(high),
                                        xtol=RATIO_XTOL)))


def checked_model(model: StateModel, inputs) -> tuple[StateModel, tuple]:
    """The model with its standstill ratios checked, horizontal (E, N alike) then up; the checks."""
    checks = []
    for axes in ((0, 1), (2,)):
        check = check_standstill_ratio(model, inputs, axes)
        if check is None:
            return model, ()
        checks.append(check)
        model = _with_ratio(model, axes, check.ratio)
    return model, tuple(checks)
