"""GTSAM factors of the shared model: carrier-phase double and single differences on the 12-state.

Each epoch's factor is one Python ``gtsam.CustomFactor`` on that epoch's state (a 12-vector key),
its error the shared measurement model's prediction minus the corrected phases
(``phasefusion.measurements``, eq. 4), its Jacobian that model's analytic H:

    double differences  e = D h_sd(x) - D z,   noise D R Dᵀ (full; τ cancels)
    single differences  e = h_sd(x) - z,       noise R (diagonal; τ estimated)

with h_sd(x) = |s_rov - r| - |s_ref| + τ in the ENU frame of the reference antenna, each receiver's
satellite position at its own transmit time (the Earth's rotation applied to the satellite, no
separate Sagnac term). The noise is fixed when the factor is built, from the elevations at the
linearisation point given (they change by micro-radians with the baseline).
Following gtsam's CustomFactor examples, the measurement is bound with ``functools.partial``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import gtsam
import numpy as np

from phasefusion.measurements import double_difference, single_difference
from phasefusion.model import StateModel


@dataclass(frozen=True)
class PhaseMeasurement:
    """One epoch's corrected phase differences and what the model needs to predict them.

    Attributes:
        sat_ref_enu_m, sat_rov_enu_m: (m, 3) satellite positions for each receiver (ENU, m).
        z_m: (m,) corrected single differences (ambiguities, Δl and satellite clocks removed).
        reference: index of the double differences' reference satellite (None: highest).
        freq: (m,) each row's frequency, 1 or 2, for its noise (None: all L1).
        correlated_m2: (m,) each row's time-correlated σ²_c (``GnssEpoch.correlated_m2``), or None.
    """

    sat_ref_enu_m: np.ndarray
    sat_rov_enu_m: np.ndarray
    z_m: np.ndarray
    reference: int | None = None
    freq: np.ndarray | None = None
    correlated_m2: np.ndarray | None = None


def _dd_error(model: StateModel, measurement: PhaseMeasurement, this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list | None) -> np.ndarray:
    x = values.atVector(this.keys()[0])
    lin = double_difference(model, x, measurement.sat_ref_enu_m, measurement.sat_rov_enu_m,
                            reference=measurement.reference, freq=measurement.freq)
    if jacobians is not None:
        jacobians[0] = lin.H
    return lin.prediction - lin.D @ measurement.z_m  # h(x) - z


def _sd_error(model: StateModel, measurement: PhaseMeasurement, this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list | None) -> np.ndarray:
    x = values.atVector(this.keys()[0])
    lin = single_difference(model, x, measurement.sat_ref_enu_m, measurement.sat_rov_enu_m, freq=measurement.freq)
    if jacobians is not None:
        jacobians[0] = lin.H
    return lin.prediction - measurement.z_m


def double_difference_factor(key: int, model: StateModel, measurement: PhaseMeasurement,
                             x_lin: np.ndarray, robust_k: float | None = None) -> gtsam.CustomFactor:
    """The epoch's carrier-phase double differences as one factor with their full D R Dᵀ.

    Args:
        key: the epoch's state key; x_lin: (12,) state at which the noise (elevations) is set.
        robust_k: a Huber threshold (in σ) for outlier epochs; None for Gaussian (the default).
    """
    reference = measurement.reference
    if reference is None:
        reference = double_difference(model, x_lin, measurement.sat_ref_enu_m, measurement.sat_rov_enu_m).reference
        measurement = dataclasses.replace(measurement, reference=reference)
    R = double_difference(model, x_lin, measurement.sat_ref_enu_m, measurement.sat_rov_enu_m, reference=reference,
                          freq=measurement.freq, correlated_m2=measurement.correlated_m2).R
    noise = _noise(gtsam.noiseModel.Gaussian.Covariance(R), robust_k)
    return gtsam.CustomFactor(noise, [key], partial(_dd_error, model, measurement))


def single_difference_factor(key: int, model: StateModel, measurement: PhaseMeasurement,
                             x_lin: np.ndarray, robust_k: float | None = None) -> gtsam.CustomFactor:
    """The epoch's single differences (τ kept in the state) as one factor with diagonal R."""
    R = single_difference(model, x_lin, measurement.sat_ref_enu_m, measurement.sat_rov_enu_m, freq=measurement.freq,
                          correlated_m2=measurement.correlated_m2).R
    noise = _noise(gtsam.noiseModel.Diagonal.Variances(np.diag(R)), robust_k)
    return gtsam.CustomFactor(noise, [key], partial(_sd_error, model, measurement))


def _noise(base, robust_k):
    if robust_k is None:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(robust_k), base)
