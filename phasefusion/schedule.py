"""The process noise of each interval of the GNSS epochs: one schedule every estimator reads.

Within an interval (t_{j-1}, t_j] of the GNSS epochs Φ(Δt) and Q(Δt) (eq. 9-16, 18) take one set of
parameters: the acceleration random walk's α per axis (eq. 13), a_lf's rate B and σ_lf (eq. 16).
They change between intervals for three reasons: the vehicle stands throughout (the standstill's α
and σ_lf, ``StateModel.standstill_rw_ratio`` and ``standstill_lf_ratio``), it turns (the turn's
σ_lf, ``StateModel.turning_lf_ratio``), or the road's grade is bridged across an outage (a_lf takes the bridge's B_b and σ² = σ_lf² + σ_b², ``accel_restore.Bridge``).
The compiled kernels and the plain estimators all take these numbers from one ``ProcessSchedule``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from .model import StateModel
from .problem import EstimationProblem


class Regime(enum.IntFlag):
    """Why an interval's process noise is what it is (flags: a bridged standstill is both)."""

    DRIVING = 0
    STANDSTILL = 1
    BRIDGE = 2
    TURNING = 4


@dataclass(frozen=True)
class ProcessSchedule:
    """Each interval's process parameters, j = 0 … g for g GNSS epochs (``EstimationProblem.interval_of``:
    0 before the first epoch, g after the last).

    Attributes:
        alpha_m2ps5: (g + 1, 3) α of the acceleration random walk per axis E, N, U, m²/s⁵.
        lf_rate_per_s: (g + 1,) a_lf's Gauss-Markov rate B, 1/s.
        lf_sigma_mps2: (g + 1,) a_lf's stationary σ, m/s².
        regime: (g + 1,) ``Regime`` flags, the reason.
        models: the distinct models (one per distinct (α, B, σ_lf)); their ``discretize`` is the one
            Φ, Q of the plain estimators and the reference of the compiled kernels.
        model_index: (g + 1,) each interval's entry of ``models``.
    """

    alpha_m2ps5: np.ndarray
    lf_rate_per_s: np.ndarray
    lf_sigma_mps2: np.ndarray
    regime: np.ndarray
    models: tuple[StateModel, ...]
    model_index: np.ndarray

    def model_of(self, interval: int) -> StateModel:
        """The model whose Φ(Δt), Q(Δt) hold over interval ``interval``."""
        return self.models[self.model_index[interval]]

    @property
    def uniform(self) -> bool:
        """Whether every interval takes the same parameters (then Φ, Q depend on Δt alone)."""
        return len(self.models) == 1


def standstill_model(model: StateModel) -> StateModel:
    """The model of an interval over which the vehicle stands: α is ``model.standstill_alpha_m2ps5``
    and σ_lf ``model.lf_sigma_mps2 · standstill_lf_ratio`` (the model itself when both ratios are 1)."""
    if model.standstill_rw_ratio == (1.0, 1.0, 1.0) and model.standstill_lf_ratio == 1.0:
        return model
    return model.replace(accel_rw_psd_m2ps5=model.standstill_alpha_m2ps5, standstill_rw_ratio=(1.0, 1.0, 1.0),
                         lf_sigma_mps2=model.lf_sigma_mps2 * model.standstill_lf_ratio, standstill_lf_ratio=1.0)


def process_schedule(model: StateModel, problem: EstimationProblem) -> ProcessSchedule:
    """The schedule of one (model, problem): the model's parameters while driving, the standstill's
    where the vehicle stands throughout an interval (``EstimationProblem.standstill``), σ_lf ·
    ``turning_lf_ratio`` where it turns (``EstimationProblem.turning``), and over a
    bridged interval a_lf's B = B_b and σ = hypot(σ_lf, σ_b) (eq. 16: the bridge's error is a
    Gauss-Markov process of its own, added to the one a_lf models).
    """
    g = len(problem.gnss)
    still_model = standstill_model(model)
    standing = problem.standstill & (still_model is not model)
    regime = np.where(problem.standstill, Regime.STANDSTILL, Regime.DRIVING).astype(np.int8)
    alpha = np.where(standing[:, None], still_model.accel_rw_psd_m2ps5, model.accel_rw_psd_m2ps5).astype(float)
    sigma = np.where(standing, still_model.lf_sigma_mps2, model.lf_sigma_mps2).astype(float)
    if model.turning_lf_ratio != 1.0:
        turning = problem.turning
        regime[turning] |= Regime.TURNING
        sigma[turning] = model.lf_sigma_mps2 * model.turning_lf_ratio
    rate = np.full(g + 1, model.lf_rate_per_s)
    if problem.bridge_lf_sigma_mps2 is not None:
        bridged = problem.bridge_lf_sigma_mps2 > 0
        regime[bridged] |= Regime.BRIDGE
        sigma[bridged] = np.hypot(sigma[bridged], problem.bridge_lf_sigma_mps2[bridged])
        rate[bridged] = problem.bridge_lf_rate_per_s[bridged]
    distinct: dict[tuple, int] = {}
    models: list[StateModel] = []
    index = np.empty(g + 1, np.int64)
    for j, (s, b, still) in enumerate(zip(sigma, rate, standing)):
        key = (float(s), float(b), bool(still))
        if key not in distinct:
            base = still_model if still else model
            same = (s, b) == (base.lf_sigma_mps2, base.lf_rate_per_s)
            distinct[key] = len(models)
            models.append(base if same else base.replace(lf_sigma_mps2=float(s), lf_rate_per_s=float(b)))
        index[j] = distinct[key]
    for array in (alpha, rate, sigma, regime, index):
        array.setflags(write=False)
    return ProcessSchedule(alpha, rate, sigma, regime, tuple(models), index)
