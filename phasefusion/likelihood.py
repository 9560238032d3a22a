"""Noise parameters chosen by the filter's likelihood, where ``tuning``'s curve fits cannot tell them.

The forward filter's prediction errors give the likelihood of all a run's measurements under a
model (``phasefusion.kalman_baseline.filter.FilterResult.neg2_log_likelihood``, the prediction-error
decomposition). ``tune`` maximises it over one parameter at a time, in its logarithm, the others held:

- σ_lf where the autocorrelation of GNSS-only minus accelerometer acceleration cannot see a_lf
  (``lf_sigma_by_likelihood``): its detection limit is then only a bound;
- α_U always (``alpha_up_by_likelihood``), and the horizontal α without accelerometers: nothing
  else sets v's σ there, and the structure function misreads a smooth road;
- the standstill's α over the driving's (``standstill_ratio_by_likelihood``) where the run stands:
  its structure function is the GNSS noise's, flat; and a_lf's σ there over the driving's
  (``standstill_lf_ratio_by_likelihood``), then the driving's σ_lf anew (``driving_lf_sigma_by_likelihood``);
- a_lf's σ while turning (``turning_lf_ratio_by_likelihood``), then the rest's σ_lf anew.
Each is a bounded Brent search of ``LIKELIHOOD_XATOL``, its evaluations kept (``Profile``, plotted).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from .kalman_baseline import fast
from .model import StateModel

# a_lf below R̂'s detection limit: σ by the likelihood, from the limit down to a hundredth of it
LF_LIKELIHOOD_SPAN = 100.0
# α_U by the likelihood, from the structure function's down a thousandth (a standstill's is near zero)
# and up thirty times
ALPHA_UP_SPAN = (1000.0, 30.0)
# the standstill's α over the driving's, from 1 down to a hundred-millionth (a true standstill's is nil)
MIN_STANDSTILL_RATIO = 1e-8
# σ_lf standing over driving from 1, and then the driving's σ_lf from its value: a factor 30 either way
LF_REGIME_SPAN = 30.0
LIKELIHOOD_XATOL = 0.05  # in the logarithm: 5 %


@dataclass(frozen=True)
class Profile:
    """One likelihood search.

    Attributes:
        values: (k,) the values tried, sorted; neg2_log_likelihood: (k,) -2 log L at each (inf where
            the filter's likelihood was not finite); start: what the search started from (tried);
        chosen: the maximum; at_bound: the maximum lies within ``LIKELIHOOD_XATOL`` of the range's
            end, so the run could not resolve the value (it may lie beyond).
    """

    values: np.ndarray
    neg2_log_likelihood: np.ndarray
    start: float
    chosen: float
    at_bound: bool


def likelihood_search(model: StateModel, inputs, replace, start: float, down: float, up: float) -> Profile:
    """The value in [start / down, start · up] that maximises the filter's likelihood of all the
    run's measurements under ``replace(model, value)``.

    Raises:
        ValueError: the likelihood is not finite anywhere in the range.
    """
    tried = {}

    def neg2_log_likelihood(log_value):
        value = float(np.exp(log_value))
        result = fast.forward_filter_fast(replace(model, value), inputs, covariance="marginal")
        tried[value] = result.neg2_log_likelihood if np.isfinite(result.neg2_log_likelihood) else np.inf
        return tried[value]

    centre = np.log(start)
    lower, upper = centre - np.log(down), centre + np.log(up)
    at_start = neg2_log_likelihood(centre)  # the start itself: a bound is never tried by the bounded search
    with np.errstate(invalid="ignore"):  # Brent's parabola through an inf (a failed filter) is NaN: it bisects
        best = optimize.minimize_scalar(neg2_log_likelihood, bounds=(lower, upper), method="bounded",
                                        options=dict(xatol=LIKELIHOOD_XATOL))
    if not np.isfinite(min(tried.values())):
        raise ValueError(f"the filter's likelihood is not finite for any value from {np.exp(lower):.3g} "
                         f"to {np.exp(upper):.3g}")
    chosen = best.x if best.fun <= at_start else centre
    values = np.array(sorted(tried))
    return Profile(values, np.array([tried[v] for v in values]), float(np.exp(centre)), float(np.exp(chosen)),
                   bool(min(chosen - lower, upper - chosen) < LIKELIHOOD_XATOL))


def alpha_up_by_likelihood(model: StateModel, inputs) -> Profile:
    """α_U by the likelihood, searched from the structure function's (``model.accel_rw_psd_m2ps5[2]``)
    down a ``ALPHA_UP_SPAN[0]``-th and up ``ALPHA_UP_SPAN[1]`` times, the other parameters held.

    The vertical has no accelerometer: α_U alone sets how far the filter lets v_u and u move
    between GNSS epochs, and so their σ. The structure function of the GNSS-only acceleration,
    fitted over 0.5-8 s, reads a road's smooth height profile (waves of 80-120 m: Q̂ rises as τ²,
    not τ) as a rougher random walk than it is at the 50 ms the filter predicts over, and v_u's σ
    comes out too large. The standstill's α_U is held (its ratio to the driving's is renewed): the
    search is of the driving's. The horizontal α, which matter little where the accelerometers
    measure r̈, stay the structure function's (the paper's method).
    """
    return likelihood_search(model, inputs, lambda m, v: with_driving_alpha_up(model, inputs, v),
                             model.accel_rw_psd_m2ps5[2], *ALPHA_UP_SPAN)


def alpha_horizontal_by_likelihood(model: StateModel, inputs) -> Profile:
    """The horizontal α (E and N scaled alike, their ratio the structure function's) by the
    likelihood, on a run without an accelerometer: searched as the factor on the model's, from 1
    down a ``ALPHA_UP_SPAN[0]``-th and up ``ALPHA_UP_SPAN[1]`` times, the standstill's α held.

    Without the accelerometers the random walk alone sets how far v and r move between the GNSS
    epochs on every axis, as α_U does on the vertical of any run (``alpha_up_by_likelihood``)."""
    return likelihood_search(model, inputs, lambda m, v: with_driving_alpha_horizontal(model, inputs, v),
                             1.0, *ALPHA_UP_SPAN)


def with_driving_alpha_horizontal(model: StateModel, inputs, factor: float) -> StateModel:
    """The model with the driving's α_E, α_N times ``factor`` and the standstill's as they were (its
    ratios renewed); a run that never stands keeps its ratios."""
    alpha, ratio = model.accel_rw_psd_m2ps5, model.standstill_rw_ratio
    if inputs.standstill.any():
        ratio = (ratio[0] / factor, ratio[1] / factor, ratio[2])
    return model.replace(accel_rw_psd_m2ps5=(alpha[0] * factor, alpha[1] * factor, alpha[2]), standstill_rw_ratio=ratio)


def with_driving_alpha_up(model: StateModel, inputs, value: float) -> StateModel:
    """The model with the driving's α_U = value and the standstill's α_U as it was (its ratio renewed);
    a run that never stands keeps its ratio (1: one α)."""
    alpha = model.accel_rw_psd_m2ps5
    ratio = model.standstill_rw_ratio
    if inputs.standstill.any():
        ratio = (*ratio[:2], model.standstill_alpha_m2ps5[2] / value)
    return model.replace(accel_rw_psd_m2ps5=(alpha[0], alpha[1], value), standstill_rw_ratio=ratio)


def standstill_ratio_by_likelihood(model: StateModel, inputs, axes=(0, 1, 2)) -> Profile:
    """The standstill's α over the driving's (``StateModel.standstill_rw_ratio``) on the given axes,
    alike, by the likelihood: from the model's ratio (of the first axis) over [``MIN_STANDSTILL_RATIO``, 1],
    the driving's α held.

    While the vehicle stands its acceleration is nil, and the random walk of the driving lets v and r
    wander between GNSS epochs as if it drove, so one α for both regimes misstates v's σ in each.
    Only the intervals of GNSS epochs a standstill spans take the ratio (the Regime of
    ``phasefusion.schedule.process_schedule``).
    """
    axes = tuple(axes)
    start = model.standstill_rw_ratio[axes[0]]

    def replace(m, value):
        ratio = list(m.standstill_rw_ratio)
        for axis in axes:
            ratio[axis] = value
        return m.replace(standstill_rw_ratio=tuple(ratio))

    return likelihood_search(model, inputs, replace, start, start / MIN_STANDSTILL_RATIO, 1.0 / start)


def lf_sigma_by_likelihood(model: StateModel, inputs) -> Profile:
    """σ_lf below the detection limit (``model.lf_sigma_mps2``) by the likelihood, B held.

    Where R̂ cannot see a_lf its detection limit is only a bound, the largest a_lf the data could
    hide, and taken as the estimate it makes the filter's velocity σ too large on short runs. The
    likelihood sees what R̂ averages away: over the run,
    the GNSS positions against the twice-integrated accelerometer. It is flat along 2Bσ² (a_lf's
    driving noise, which is what the filter feels within 1/B), so B stays at the detection limit's
    and σ alone is searched, in ln σ from the limit down to a ``LF_LIKELIHOOD_SPAN``-th of it.
    """
    return likelihood_search(model, inputs, lambda m, v: m.replace(lf_sigma_mps2=v), model.lf_sigma_mps2,
                             LF_LIKELIHOOD_SPAN, 1.0)


def standstill_lf_ratio_by_likelihood(model: StateModel, inputs) -> Profile:
    """σ_lf while standing over σ_lf while driving (``StateModel.standstill_lf_ratio``) by the likelihood,
    from the model's ratio a ``LF_REGIME_SPAN`` either way, the driving's σ_lf held.

    a_lf is what the restored accelerometer gets wrong at low frequencies; the course θ, the road's
    grade and the manoeuvres make most of it, and at a standstill none of them acts, so one σ_lf
    for both regimes is too small while moving or too large standing.
    """
    return likelihood_search(model, inputs, lambda m, v: m.replace(standstill_lf_ratio=v),
                             model.standstill_lf_ratio, LF_REGIME_SPAN, LF_REGIME_SPAN)


def driving_lf_sigma_by_likelihood(model: StateModel, inputs) -> Profile:
    """σ_lf while driving by the likelihood, from the model's a ``LF_REGIME_SPAN`` either way, the
    standstill's σ_lf (σ_lf · ``standstill_lf_ratio``) and B held."""
    return likelihood_search(model, inputs, lambda m, v: with_driving_lf_sigma(model, v), model.lf_sigma_mps2,
                             LF_REGIME_SPAN, LF_REGIME_SPAN)


def turning_lf_ratio_by_likelihood(model: StateModel, inputs) -> Profile:
    """σ_lf while turning over σ_lf while driving otherwise (``StateModel.turning_lf_ratio``) by the
    likelihood, from the model's ratio a ``LF_REGIME_SPAN`` either way, the rest held.

    In a turn the body rolls on its suspension and tilts gravity into the lateral axis, the lever
    arm's ω×(ω×l) acts and the course lags the heading: what a calibration leaves of these is
    a_lf's, so one σ_lf fitted to a whole drive is too small in the turns and too large on the
    straights. Only the intervals a turn reaches take the ratio (``EstimationProblem.turning``).
    """
    return likelihood_search(model, inputs, lambda m, v: m.replace(turning_lf_ratio=v),
                             model.turning_lf_ratio, LF_REGIME_SPAN, LF_REGIME_SPAN)


def cruising_lf_sigma_by_likelihood(model: StateModel, inputs) -> Profile:
    """σ_lf while driving outside turns by the likelihood, from the model's a ``LF_REGIME_SPAN`` either
    way, the standstill's and the turns' σ_lf held (their ratios renewed)."""
    return likelihood_search(model, inputs, lambda m, v: with_cruising_lf_sigma(model, inputs, v),
                             model.lf_sigma_mps2, LF_REGIME_SPAN, LF_REGIME_SPAN)


def with_cruising_lf_sigma(model: StateModel, inputs, value: float) -> StateModel:
    """The model with σ_lf = value outside standstills and turns, theirs as they were (their ratios
    renewed); a run that never stands keeps its standstill ratio."""
    standing, turning = (model.lf_sigma_mps2 * r for r in (model.standstill_lf_ratio, model.turning_lf_ratio))
    standstill_ratio = standing / value if inputs.standstill.any() else model.standstill_lf_ratio
    return model.replace(lf_sigma_mps2=value, standstill_lf_ratio=standstill_ratio, turning_lf_ratio=turning / value)


def with_driving_lf_sigma(model: StateModel, value: float) -> StateModel:
    """The model with the driving's σ_lf = value and the standstill's as it was (its ratio renewed)."""
    return model.replace(lf_sigma_mps2=value, standstill_lf_ratio=model.lf_sigma_mps2 * model.standstill_lf_ratio / value)
