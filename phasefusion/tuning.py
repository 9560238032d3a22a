"""Process-noise identification (paper eq. 13-16, Fig. 1), shared by both estimators.

α, the acceleration random walk's density per axis (eq. 13-15): the slope of a weighted line fitted
to the structure function Q̂(τ) = mean_i (a(i) - a(i + τ))² (eq. 14) of the GNSS-only acceleration
(the paper's red curve), over the driving only (``driving_acceleration``), from the Savitzky-Golay
window to the Gauss-Markov time constant 1/B (``identify``). The vertical's α, the
standstill's α and σ_lf are then chosen by the filter's likelihood (``phasefusion.likelihood``).
The accelerometers' own structure functions (eq. 1; the green curve) are kept for the plot.

B and σ_lf, the Gauss-Markov rate and standard deviation (eq. 15-16): R(τ) = σ_lf² e^{-Bτ} fitted to
the autocorrelation of GNSS-only minus accelerometer acceleration at lags τ > 0
(``gauss_markov_parameters``); where a_lf is too small for R̂ to see, R̂ gives only a bound and σ_lf
is chosen below it by the likelihood (``lf_sigma_by_likelihood``). The GNSS-only acceleration is the
second derivative of the preprocessing's fixed baseline (a Savitzky-Golay filter over
``SAVGOL_WINDOW_S``), which depends on no model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import integrate, optimize, signal

from .atomic import atomic_path
from .errors import PhasefusionError
from .gnss.preprocess import Preprocessed
from .gnss.differences import epoch_fit_residuals
from .gnss.qc import residuals_at_epoch_baselines
from .likelihood import (Profile, alpha_horizontal_by_likelihood, alpha_up_by_likelihood,
                         cruising_lf_sigma_by_likelihood, with_driving_alpha_horizontal,
                         driving_lf_sigma_by_likelihood, lf_sigma_by_likelihood, standstill_lf_ratio_by_likelihood,
                         standstill_ratio_by_likelihood, turning_lf_ratio_by_likelihood, with_cruising_lf_sigma,
                         with_driving_alpha_up, with_driving_lf_sigma)
from .measurements import rotate_accelerometer, undifferenced_variance_m2
from .model import StateModel
from .problem import EstimationProblem, estimation_problem
from .rules import gap_threshold_s, regular_stretches
from .standstill_check import checked_model
from .standstill import standstill_epochs

SAVGOL_WINDOW_S = 0.5
ACCEL_LAGS_S = (0.005, 0.5)  # the accelerometers' structure functions, for the plot
MAX_ALPHA_LAGS_WINDOWS = 8  # lags looked at: up to 1/B, within eight and sixteen Savitzky-Golay windows (4-8 s)
MIN_ALPHA_LAGS_WINDOWS = 4  # and fitted up to Q̂'s peak, at least four windows (2 s)
N_LAGS = 40
# fewer driving seconds than this (a run that barely moves): the structure function over all of it
MIN_DRIVING_S = 2 * MIN_ALPHA_LAGS_WINDOWS * SAVGOL_WINDOW_S
MIN_PAIRS_S = MIN_ALPHA_LAGS_WINDOWS * SAVGOL_WINDOW_S  # a lag of eq. (14) averages at least this many seconds
MAX_GM_LAG_FRACTION = 0.1  # autocorrelation lags up to a tenth of the run


@dataclass(frozen=True)
class Tuning:
    """Identified noise parameters and the curves behind them (for the Fig. 1 plot).

    Attributes:
        alpha_m2ps5: (3,) α per axis E, N, U (U by the likelihood after ``identify_run``);
            lf_rate_per_s: B; lf_sigma_mps2: σ_lf.
        structure: per axis name, (lags_s, Q̂, fitted line or None) of the structure function.
        autocorrelation: (lags_s, R̂, fitted exponential) of GNSS-only minus accelerometer.
        phase_sigma_m: (a, b, ρ) of σ² = ρ_f² (a² + b²/sin²(el)) per receiver, ρ_f = 1 on L1 and
            ρ on L2 (``phase_noise``); accel_sigma_mps2: the accelerometers' white noise.
        phase_weight_level: κ of the phase rows' weighting by their whole error (``StateModel``,
            ``phase_weight_level``); 0 where the preprocessing found no correlated error.
        lf_detected: False where R̂ could not see a_lf (``gauss_markov_parameters``' detection limit);
        lf_likelihood: then the search that chose σ_lf below that limit (its start;
            ``likelihood.lf_sigma_by_likelihood``); None where R̂'s fit gave σ_lf.
        alpha_up_likelihood: the search that chose α_U (its start the structure function's;
            ``likelihood.alpha_up_by_likelihood``); None from ``identify`` alone.
        standstill_rw_ratio: (3,) α while standing over α while driving (``StateModel``);
            standstill_likelihood, standstill_up_likelihood: the searches that chose it, all axes
            and then the vertical alone (``likelihood.standstill_ratio_by_likelihood``); None where
            the run never stands (the ratio stays 1) or from ``identify`` alone.
        standstill_lf_ratio: σ_lf while standing over σ_lf while driving; standstill_lf_likelihood:
            its search, lf_driving_likelihood: the driving σ_lf's after it (``likelihood``).
        standstill_checks: the standstill ratios checked against the smoothed velocity at the
            standstills, horizontal then up (``phasefusion.standstill_check``); () where the run
            never stands.
        turning_lf_ratio: σ_lf while turning over σ_lf while driving otherwise; turning_lf_likelihood
            and lf_cruising_likelihood: its search and the rest's σ_lf's after it (``likelihood``);
            None where the run never turns.
        standing_share: the share of the GNSS-only acceleration's samples the structure functions
            left out as standing (``phasefusion.standstill``).
        gnss_only: identified on a run without an accelerometer (``identify_gnss_only``): B, σ_lf
            and the accelerometer noise are the model's, and alpha_horizontal_likelihood is the
            search that chose the horizontal α (E, N scaled alike) from the structure function's.
    """

    alpha_m2ps5: tuple
    lf_rate_per_s: float
    lf_sigma_mps2: float
    structure: dict
    autocorrelation: tuple
    phase_sigma_m: tuple
    accel_sigma_mps2: float
    lf_detected: bool = True
    lf_likelihood: Profile | None = None
    alpha_up_likelihood: Profile | None = None
    standstill_rw_ratio: tuple = (1.0, 1.0, 1.0)
    standstill_likelihood: Profile | None = None
    standstill_up_likelihood: Profile | None = None
    standstill_lf_ratio: float = 1.0
    standstill_lf_likelihood: Profile | None = None
    lf_driving_likelihood: Profile | None = None
    standstill_checks: tuple = ()
    turning_lf_ratio: float = 1.0
    turning_lf_likelihood: Profile | None = None
    lf_cruising_likelihood: Profile | None = None
    standing_share: float = 0.0
    gnss_only: bool = False
    alpha_horizontal_likelihood: Profile | None = None
    phase_weight_level: float = 0.0

    def apply(self, model: StateModel) -> StateModel:
        return model.replace(accel_rw_psd_m2ps5=tuple(self.alpha_m2ps5), lf_rate_per_s=self.lf_rate_per_s,
                             lf_sigma_mps2=self.lf_sigma_mps2, phase_sigma_m=self.phase_sigma_m[0],
                             phase_sigma_elev_m=self.phase_sigma_m[1], phase_sigma_l2_ratio=self.phase_sigma_m[2],
                             accel_sigma_mps2=self.accel_sigma_mps2,
                             standstill_rw_ratio=tuple(self.standstill_rw_ratio),
                             standstill_lf_ratio=self.standstill_lf_ratio, turning_lf_ratio=self.turning_lf_ratio,
                             phase_weight_level=self.phase_weight_level)

    def parameters(self) -> dict:
        """The identified numbers (what ``apply`` sets, and whether a_lf was seen), JSON-able."""
        return {"alpha_m2ps5": list(self.alpha_m2ps5), "lf_rate_per_s": self.lf_rate_per_s,
                "lf_sigma_mps2": self.lf_sigma_mps2, "lf_detected": self.lf_detected,
                "phase_sigma_m": list(self.phase_sigma_m), "phase_weight_level": self.phase_weight_level,
                "accel_sigma_mps2": self.accel_sigma_mps2,
                "standstill_rw_ratio": list(self.standstill_rw_ratio), "standing_share": self.standing_share,
                "standstill_lf_ratio": self.standstill_lf_ratio, "turning_lf_ratio": self.turning_lf_ratio,
                "standstill_checks": [{"axes": list(c.axes), "start_q": c.start_q, "q": c.q, "n_eff": c.n_eff,
                                       "raised": c.raised, "lowered": c.lowered} for c in self.standstill_checks],
                "gnss_only": self.gnss_only}


def structure_function(a: np.ndarray, dt_s: float, lags_s) -> tuple[np.ndarray, np.ndarray]:
    """Q̂(τ) = mean (a(i) - a(i+k))², eq. (14), at the lags (rounded to whole samples) that have
    ``MIN_PAIRS_S`` of pairs of finite samples (NaN: an outage's, or a standstill's)."""
    ks = np.unique(np.maximum(np.round(np.asarray(lags_s) / dt_s).astype(int), 1))
    ks = ks[ks < a.size // 2]
    squares = [(a[k:] - a[:-k]) ** 2 for k in ks]
    enough = np.array([np.count_nonzero(np.isfinite(d)) * dt_s >= MIN_PAIRS_S for d in squares], bool)
    values = np.array([np.nanmean(d) for d, ok in zip(squares, enough) if ok])
    return ks[enough] * dt_s, values


def fit_random_walk(lags_s, q) -> tuple[float, float]:
    """α and the intercept c of Q̂(τ) = c + α τ, weighted by 1/Q̂ (relative errors)."""
    y = q
    w = 1.0 / np.maximum(q, 1e-30)
    A = np.column_stack([np.ones_like(lags_s), lags_s]) * w[:, None]
    (c, alpha), *_ = np.linalg.lstsq(A, y * w, rcond=None)
    return float(alpha), float(c)


def autocorrelation(d: np.ndarray, max_lag: int) -> np.ndarray:
    """Autocovariance R̂(k), k = 0..max_lag, of a zero-mean-ised series (FFT), NaN samples left out.

    Each lag's sum is divided by the number of samples n (the biased estimate) scaled by the share
    of pairs at that lag that are both present, so a series without gaps gets the usual Σ/n.
    """
    present = np.isfinite(d)
    x = np.where(present, d - np.mean(d[present]), 0.0)
    n = d.size

    def correlate(v):
        spectrum = np.fft.rfft(v, 2 * n)
        return np.fft.irfft(spectrum * np.conj(spectrum))[: max_lag + 1]

    pairs = np.maximum(np.round(correlate(present.astype(float))), 1.0)
    return correlate(x) / pairs * (n - np.arange(max_lag + 1)) / n


def fit_gauss_markov(lags_s, r, min_lag_s: float = 0.0, max_rate_per_s: float = 100.0) -> tuple[float, float]:
    """(B, σ²) of R(τ) = σ² e^{-Bτ} over τ ≥ min_lag (> 0): nonlinear least squares from a log-linear start.

    Lags shorter than the smoothing of the series are left out: there the smoothed noise is
    correlated too and would shorten the time constant.
    """
    use = (lags_s > 0) & (lags_s >= min_lag_s)
    keep = use & (r > 0)
    if np.count_nonzero(keep) < 2:
        return max_rate_per_s, 0.0  # nothing correlated past the smoothing
    slope, intercept = np.polyfit(lags_s[keep][:10], np.log(r[keep][:10]), 1)
    start = (float(np.clip(-slope, 2e-4, 0.5 * max_rate_per_s)), float(np.exp(intercept)))
    (B, var), _ = optimize.curve_fit(lambda t, b, s2: s2 * np.exp(-b * t), lags_s[use], r[use],
                                     p0=start, bounds=([1e-4, 0.0], [max_rate_per_s, np.inf]))
    return float(B), float(var)


def gauss_markov_parameters(lags_s, r, support: int, n: int) -> tuple[float, float, bool]:
    """(B, σ², detected) from R̂ of the smoothed difference, or its detection limit where a_lf is too
    small to see (detected False; ``lf_sigma_by_likelihood`` then chooses σ below that limit).

    The Savitzky-Golay noise is correlated over ``support`` samples, so the fit starts at that lag
    and B can be no faster than it. Past it R̂ of white-ish noise scatters with a standard error
    √(Σ_|j|<support R̂(j)² / n) (Bartlett); where the fitted R at the first lag used is below twice
    that (an accelerometer whose low frequencies were restored, ``phasefusion.accel_restore``),
    σ² is set to twice the standard error, the largest a_lf the data could hide, and 1/B to the
    longest lag looked at (a tenth of the run, ``MAX_GM_LAG_FRACTION``, not a fixed time constant:
    one too long leaves an outage's bridged grade overconfident); ``identify_run`` then takes σ from
    the likelihood below that bound.
    """
    min_lag_s = lags_s[support]
    B, var = fit_gauss_markov(lags_s, r, min_lag_s=min_lag_s, max_rate_per_s=1.0 / min_lag_s)
    for _ in range(3):  # refit over two time constants: the autocorrelation's tail is mostly noise
        keep = lags_s <= max(2.0 / B, 4 * min_lag_s)
        B, var = fit_gauss_markov(lags_s[keep], r[keep], min_lag_s=min_lag_s, max_rate_per_s=1.0 / min_lag_s)
    standard_error = np.sqrt((r[0] ** 2 + 2.0 * np.sum(r[1:support] ** 2)) / n)
    if var * np.exp(-B * min_lag_s) < 2.0 * standard_error:
        return 1.0 / lags_s[-1], 2.0 * standard_error, False
    return B, var, True


PHASE_NOISE_ITERATIONS = 4  # reweighting converges in two or three; one more for margin
WHITE_FLOOR = 0.05  # the white share of a residual's square kept where the correlated part takes it all


NOISE_LAGS = 4  # the accelerometer's structure function at 1-4 samples, extrapolated to lag 0


def accelerometer_noise(a: np.ndarray) -> float:
    """σ of an accelerometer axis's white noise: eq. (14) at lag → 0 is 2σ² (the motion adds nothing there).

    Q̂ at the first few lags is fitted by a straight line and read at lag 0, so what the motion
    adds within a few milliseconds does not count as noise.
    """
    k, q = structure_function(a, 1.0, np.arange(1, NOISE_LAGS + 1))  # eq. (14) in samples
    intercept = np.polyfit(k, q, 1)[1]
    return float(np.sqrt(max(intercept, 0.0) / 2.0))


def phase_noise(pre: Preprocessed) -> tuple[float, float, float]:
    """(a, b, ρ) of one receiver's phase noise σ²(el) = ρ_f² (a² + b²/sin²(el)), m, from the fixed residuals.

    ρ_f is 1 on L1 and ρ on L2 (tracked several dB lower). Each fixed epoch's L1 and L2 single
    differences (ambiguities removed) are fitted by weighted least squares with the baseline and one
    τ per frequency; a residual's expectation is E[r²] = σ²(1 - h) with h its leverage, so r²/(1 - h)
    is regressed on ρ_f² [1, 1/sin²(el)] without negative coefficients, ρ² is the L2 rows' mean
    r²/(1 - h) over their L1-shaped variance against the L1 rows', and the weights are renewed from
    the fit until it settles (a reweighted variance-component estimate). A single difference
    carries twice one receiver's variance. Each row's part that is correlated in time (its
    ``correlated_sd_m``: multipath, what is left of the atmosphere differently at each satellite)
    is taken out of its r²/(1 - h), down to ``WHITE_FLOOR`` of it: the positions carry it as a
    consider term that no averaging removes. What all satellites share moves the baseline and does
    not show here.
    """
    m = pre.measurements
    keep = (m.fixed & pre.epochs.fixed.to_numpy()[m.epoch.to_numpy()]).to_numpy()
    rows = m[keep]
    epoch = rows.epoch.to_numpy()
    enough = np.bincount(epoch)[epoch] > 8  # degrees of freedom left after five parameters
    rows, epoch = rows[enough], epoch[enough]
    # linearised at the epoch-wise baseline: y = phase - h(baseline) = los-projected correction + τ
    y, los = residuals_at_epoch_baselines(pre, rows)
    freq = rows.freq.to_numpy()
    l2 = freq == 2
    inv_sin2 = 1.0 / np.sin(rows.elevation_rad.to_numpy()) ** 2
    design = np.column_stack([np.ones_like(inv_sin2), inv_sin2])
    var = rows.sigma_m.to_numpy() ** 2
    ratio2 = 1.0
    correlated = rows.correlated_sd_m.to_numpy() ** 2 if "correlated_sd_m" in rows else np.zeros(len(rows))
    for _ in range(PHASE_NOISE_ITERATIONS):
        residual, h = epoch_fit_residuals(y, los, freq, var, epoch)
        total = residual**2 / np.maximum(1.0 - h, 1e-6)
        r2 = np.maximum(total - correlated, WHITE_FLOOR * total)  # the white rest: the positions carry the rest
        scale = np.where(l2, ratio2, 1.0)
        sw = 1.0 / var  # relative weights: the squared residual's spread grows with its variance
        (c0, c1), _ = optimize.nnls(design * (scale * sw)[:, None], r2 * sw)
        shape = np.maximum(design @ (c0, c1), 1e-12)
        if l2.any() and (~l2).any():
            ratio2 = float(np.mean(r2[l2] / shape[l2]) / np.mean(r2[~l2] / shape[~l2]))
        var = shape * np.where(l2, ratio2, 1.0)
    return float(np.sqrt(c0 / 2.0)), float(np.sqrt(c1 / 2.0)), float(np.sqrt(ratio2))


def phase_weight_level(pre: Preprocessed, a: float, b: float, ratio: float) -> float:
    """κ = 1 / median over the fixed rows of (σ²_w + σ²_c) / σ²_w: the level at which the median row's
    R = κ (σ²_w + σ²_c) is its white σ²_w (``StateModel.phase_weight_level``), σ²_w the single
    difference's white variance 2 ρ_f² (a² + b²/sin² el) and σ²_c its correlated part
    (``correlated_sd_m``). Why: the rows' slow errors, not their white noise, set the position's
    slow error, so they weigh the rows against each other; the level stays the white noise's, so
    the fast part is shared with the accelerometer as before. 0 where no row has a correlated part.
    """
    m = pre.measurements
    if "correlated_sd_m" not in m:
        return 0.0
    rows = m[(m.fixed & pre.epochs.fixed.to_numpy()[m.epoch.to_numpy()]).to_numpy()]
    correlated = rows.correlated_sd_m.to_numpy() ** 2
    if not np.any(correlated > 0.0):
        return 0.0
    noise = StateModel(phase_sigma_m=a, phase_sigma_elev_m=b, phase_sigma_l2_ratio=ratio)
    white = 2.0 * undifferenced_variance_m2(noise, rows.elevation_rad.to_numpy(), freq=rows.freq.to_numpy())
    return float(1.0 / np.median(1.0 + correlated / np.maximum(white, 1e-12)))


def savgol_on_grid(t_s: np.ndarray, x: np.ndarray, window_s: float, deriv: int):
    """A cubic Savitzky-Golay derivative of x (k, ...) within each stretch of regular epochs, on a
    regular grid with NaN where there is no epoch or a stretch is shorter than the window.

    Returns (t_grid, x_grid, dt): an outage leaves NaN instead of a derivative taken across its gap,
    which would be a spurious acceleration of metres per second squared.
    """
    dt = float(np.median(np.diff(t_s)))
    window = max(int(round(window_s / dt)) | 1, 5)
    index = np.round((t_s - t_s[0]) / dt).astype(int)
    out = np.full((index[-1] + 1,) + x.shape[1:], np.nan)
    for start, stop in regular_stretches(t_s, gap_threshold_s(dt)):
        if stop - start >= window:
            out[index[start:stop]] = signal.savgol_filter(x[start:stop], window, 3, deriv=deriv, delta=dt, axis=0)
    return t_s[0] + np.arange(out.shape[0]) * dt, out, dt


def gnss_acceleration(pre: Preprocessed):
    """Times (k,) and accelerations (k, 3) from the epoch-wise fixed baselines (Savitzky-Golay), on a
    regular grid, NaN in outages (``savgol_on_grid``)."""
    epochs = pre.epochs[pre.epochs.fixed]
    return savgol_on_grid(epochs.t_rel_s.to_numpy(), epochs[["e_m", "n_m", "u_m"]].to_numpy(), SAVGOL_WINDOW_S, 2)


def identify_run(run, pre: Preprocessed, problem: EstimationProblem | None = None) -> Tuning:
    """``identify`` on a run with an accelerometer, its samples and θ as the filter takes them
    (``estimation_problem``), or ``identify_gnss_only`` on one without; then what the filter's
    likelihood chooses (``phasefusion.likelihood``): α_U (and without an accelerometer the
    horizontal α too), the standstill's and the turns' ratios, σ_lf where the autocorrelation cannot
    see a_lf; last the standstill's α against its own smoothed velocity (``standstill_check``)."""

    inputs = estimation_problem(run, pre) if problem is None else problem
    if inputs.accel_t_rel_s is None:
        return _identify_gnss_only_run(run, pre, inputs)
    grade_offset = None
    if inputs.accel_grade_coupling_per_s is not None:  # what the filter adds back of the heights' grade
        grade_offset = inputs.accel_enu_mps2 - np.column_stack(rotate_accelerometer(
            inputs.accel_xy_mps2[:, 0], inputs.accel_xy_mps2[:, 1], inputs.theta_rad))
    tuning = identify(pre, inputs.accel_t_rel_s, inputs.accel_xy_mps2[:, 0], inputs.accel_xy_mps2[:, 1],
                      inputs.theta_rad, inputs.accel_grade_coupling_per_s, grade_offset)
    # σ_lf first (with the structure function's α_U), then α_U: the order barely matters
    if not tuning.lf_detected:
        profile = lf_sigma_by_likelihood(tuning.apply(run.model), inputs)
        lags, r, _ = tuning.autocorrelation
        fitted = profile.chosen**2 * np.exp(-tuning.lf_rate_per_s * lags)
        tuning = dataclasses.replace(tuning, lf_sigma_mps2=profile.chosen, lf_likelihood=profile,
                                     autocorrelation=(lags, r, fitted))
    tuning = _alpha_up(_standstill_ratio(tuning, run, inputs), run, inputs)  # the standstill's with the structure α first
    tuning = _standstill_up_ratio(tuning, run, inputs)  # the horizontal's carries what the accelerometers miss
    if inputs.standstill.any():
        # and a_lf's: the restoration errs less where nothing moves (θ, grade and manoeuvres have no effect)
        lf_still = standstill_lf_ratio_by_likelihood(tuning.apply(run.model), inputs)
        tuning = dataclasses.replace(tuning, standstill_lf_ratio=lf_still.chosen, standstill_lf_likelihood=lf_still)
        driving = driving_lf_sigma_by_likelihood(tuning.apply(run.model), inputs)
        chosen = with_driving_lf_sigma(tuning.apply(run.model), driving.chosen)
        lags, r, _ = tuning.autocorrelation  # the fitted curve drawn anew with the driving's σ_lf
        tuning = dataclasses.replace(tuning, lf_sigma_mps2=chosen.lf_sigma_mps2, lf_driving_likelihood=driving,
                                     standstill_lf_ratio=chosen.standstill_lf_ratio,
                                     autocorrelation=(lags, r, driving.chosen**2 * np.exp(-tuning.lf_rate_per_s * lags)))
    if inputs.turning.any():  # a_lf's in the turns, then the rest's anew
        turns = turning_lf_ratio_by_likelihood(tuning.apply(run.model), inputs)
        tuning = dataclasses.replace(tuning, turning_lf_ratio=turns.chosen, turning_lf_likelihood=turns)
        cruising = cruising_lf_sigma_by_likelihood(tuning.apply(run.model), inputs)
        chosen = with_cruising_lf_sigma(tuning.apply(run.model), inputs, cruising.chosen)
        tuning = dataclasses.replace(tuning, lf_sigma_mps2=chosen.lf_sigma_mps2, lf_cruising_likelihood=cruising,
                                     standstill_lf_ratio=chosen.standstill_lf_ratio,
                                     turning_lf_ratio=chosen.turning_lf_ratio)
    return _checked(tuning, run, inputs)


def _standstill_ratio(tuning: Tuning, run, inputs) -> Tuning:
    """The standstill's ratio on all axes by the likelihood, where the run stands."""
    if not inputs.standstill.any():
        return tuning
    still = standstill_ratio_by_likelihood(tuning.apply(run.model), inputs)
    return dataclasses.replace(tuning, standstill_rw_ratio=(still.chosen,) * 3, standstill_likelihood=still)


def _alpha_up(tuning: Tuning, run, inputs) -> Tuning:
    """α_U by the likelihood, the standstill's α_U held (``with_driving_alpha_up``)."""
    profile = alpha_up_by_likelihood(tuning.apply(run.model), inputs)
    chosen = with_driving_alpha_up(tuning.apply(run.model), inputs, profile.chosen)
    return dataclasses.replace(tuning, alpha_m2ps5=chosen.accel_rw_psd_m2ps5, alpha_up_likelihood=profile,
                               standstill_rw_ratio=chosen.standstill_rw_ratio)


def _standstill_up_ratio(tuning: Tuning, run, inputs) -> Tuning:
    """The vertical's standstill ratio alone by the likelihood, where the run stands."""
    if not inputs.standstill.any():
        return tuning
    up = standstill_ratio_by_likelihood(tuning.apply(run.model), inputs, axes=(2,))
    return dataclasses.replace(tuning, standstill_rw_ratio=(*tuning.standstill_rw_ratio[:2], up.chosen),
                               standstill_up_likelihood=up)


def _checked(tuning: Tuning, run, inputs) -> Tuning:
    """Last: the standstill's α against its own smoothed velocity, where the run stands."""
    if not inputs.standstill.any():
        return tuning
    checked, checks = checked_model(tuning.apply(run.model), inputs)
    return dataclasses.replace(tuning, standstill_rw_ratio=checked.standstill_rw_ratio, standstill_checks=checks)


def _identify_gnss_only_run(run, pre: Preprocessed, inputs) -> Tuning:
    """``identify_gnss_only``, then by the likelihood the standstill's ratio, the horizontal α and α_U
    (nothing but the random walk sets how far v and r move between epochs on any axis), and the
    vertical's standstill ratio; then the check."""
    tuning = _standstill_ratio(identify_gnss_only(pre, run.model), run, inputs)
    horizontal = alpha_horizontal_by_likelihood(tuning.apply(run.model), inputs)
    chosen = with_driving_alpha_horizontal(tuning.apply(run.model), inputs, horizontal.chosen)
    tuning = dataclasses.replace(tuning, alpha_m2ps5=chosen.accel_rw_psd_m2ps5, alpha_horizontal_likelihood=horizontal,
                                 standstill_rw_ratio=chosen.standstill_rw_ratio)
    return _checked(_standstill_up_ratio(_alpha_up(tuning, run, inputs), run, inputs), run, inputs)


def identify(pre: Preprocessed, accel_t_rel_s, ax_mps2, ay_mps2, theta_rad, grade_coupling_per_s=None,
             grade_offset_enu_mps2=None) -> Tuning:
    """Identify α (per axis), B, σ_lf, the phase noise and the accelerometer noise of a run.

    α is fitted to the GNSS-only acceleration, the model of r̈ itself (eq. 15), on every axis, over
    lags from the Savitzky-Golay window (below it that acceleration is smoothed) to 1/B (between
    ``MAX_ALPHA_LAGS_WINDOWS`` and twice that many windows): the time scale on which the filter
    splits what the accelerometer measures between r̈ and a_lf, so the one on which the random walk
    has to be honest. Vehicle motion is jerk-limited (Q̂ grows as τ² at short lags and levels off
    after a manoeuvre's length), so a fit at millisecond lags would give an α far too small and an
    overconfident filter, and a fit past the level a slope near zero: the fit ends at Q̂'s peak, but
    not before ``MIN_ALPHA_LAGS_WINDOWS`` windows.

    Args:
        pre: the preprocessed GNSS (its fixed epoch-wise baselines give the GNSS-only acceleration).
        accel_t_rel_s, ax_mps2, ay_mps2: the accelerometer samples (times relative to pre.t0_s).
        theta_rad: θ of eq. (1) at each sample.
        grade_coupling_per_s, grade_offset_enu_mps2: (n, 2) each, where the estimators take the
            road's grade from v_u (``phasefusion.problem``): the accelerometer is then compared
            as they model it, z - c v_u with v_u the GNSS-only one, so that a_lf is not also made
            to carry the heights' grade error that v_u now carries.
    """
    t_g, a_g, dt_g = gnss_acceleration(pre)
    driving, standing_share = driving_acceleration(pre, t_g, a_g, dt_g)
    a_e, a_n = rotate_accelerometer(ax_mps2, ay_mps2, theta_rad)
    if grade_coupling_per_s is not None:
        epochs = pre.epochs[pre.epochs.fixed]
        t_u, v_u, _ = savgol_on_grid(epochs.t_rel_s.to_numpy(), epochs.u_m.to_numpy(), SAVGOL_WINDOW_S, 1)
        v_u = np.interp(accel_t_rel_s, t_u, v_u)  # NaN in outages and stretches shorter than the window
        known = np.isfinite(v_u)  # elsewhere the heights' grade, as the restoration removed it
        a_e, a_n = (a + np.where(known, grade_offset_enu_mps2[:, j] - grade_coupling_per_s[:, j] * v_u, 0.0)
                    for j, a in enumerate((a_e, a_n)))
    dt_a = float(np.median(np.diff(accel_t_rel_s)))
    # GNSS-only minus accelerometer through the very same filter: the accelerometer is integrated
    # twice into a position-like signal, and the Savitzky-Golay second derivative is taken of
    # (GNSS position - that): the true acceleration, a random walk with most of its power at low
    # frequencies, then cancels exactly instead of leaking through two different smoothers.
    epochs = pre.epochs[pre.epochs.fixed]
    t_e = epochs.t_rel_s.to_numpy()
    inside = (t_e >= accel_t_rel_s[0]) & (t_e <= accel_t_rel_s[-1])  # no extrapolated accelerometer
    window = max(int(round(SAVGOL_WINDOW_S / dt_g)) | 1, 5)
    residual = []
    for j, a in enumerate((a_e, a_n)):
        p = integrate.cumulative_trapezoid(integrate.cumulative_trapezoid(a, accel_t_rel_s, initial=0.0),
                                           accel_t_rel_s, initial=0.0)
        residual.append(epochs[("e_m", "n_m")[j]].to_numpy()[inside] - np.interp(t_e[inside], accel_t_rel_s, p))
    _, d, _ = savgol_on_grid(t_e[inside], np.column_stack(residual), SAVGOL_WINDOW_S, 2)
    max_lag = max(int(MAX_GM_LAG_FRACTION * d.shape[0]), 2 * window)
    r = np.mean([autocorrelation(d[:, j], max_lag) for j in range(2)], axis=0)
    lags = np.arange(max_lag + 1) * dt_g
    B, var, detected = gauss_markov_parameters(lags, r, window, int(np.count_nonzero(np.isfinite(d[:, 0]))))
    sigma_lf = float(np.sqrt(var))

    alpha, structure = random_walk_alpha(driving, dt_g, 1.0 / B)
    for name, a in (("east", a_e), ("north", a_n)):
        tau, q = structure_function(a, dt_a, np.geomspace(*ACCEL_LAGS_S, N_LAGS))
        structure[f"{name} accelerometer"] = (tau, q, None)
    fitted = var * np.exp(-B * lags)
    accel_sigma = float(np.sqrt(np.mean([accelerometer_noise(a) ** 2 for a in (a_e, a_n)])))
    noise = phase_noise(pre)
    return Tuning(alpha, B, sigma_lf, structure, (lags, r, fitted), noise, accel_sigma, lf_detected=detected,
                  standing_share=standing_share, phase_weight_level=phase_weight_level(pre, *noise))


MIN_ALPHA_M2PS5 = 1e-6  # a structure function flat to its noise (a still antenna) gives α at this floor


def random_walk_alpha(driving: np.ndarray, dt_g: float, time_constant_s: float) -> tuple[tuple, dict]:
    """α per axis E, N, U (eq. 13) from the structure function (eq. 14) of the GNSS-only acceleration
    (k, 3), over lags from the Savitzky-Golay window to ``time_constant_s`` (held between
    ``MAX_ALPHA_LAGS_WINDOWS`` and twice that many windows), fitted up to Q̂'s peak but not before
    ``MIN_ALPHA_LAGS_WINDOWS`` windows; and per axis name (lags_s, Q̂, fitted line).

    E and N take one α, half the fit of Q̂_E + Q̂_N: that sum does not depend on the heading, and
    a vehicle's manoeuvres are not aligned with East and North. Fitted per axis (the paper's way)
    a drive along one direction leaves the axis across it at the floor, and a lane change then
    finds a filter that holds that axis's acceleration constant.

    Raises:
        PhasefusionError: too little acceleration for eq. (14) at the shortest lag.
    """
    longest = np.clip(time_constant_s, MAX_ALPHA_LAGS_WINDOWS * SAVGOL_WINDOW_S,
                      2 * MAX_ALPHA_LAGS_WINDOWS * SAVGOL_WINDOW_S)
    alpha_lags = np.geomspace(SAVGOL_WINDOW_S, longest, N_LAGS)
    curves = []
    for j in range(3):
        tau, q = structure_function(driving[:, j], dt_g, alpha_lags)  # eq. (14) on the GNSS-only r̈
        if tau.size < 2:
            raise PhasefusionError(None, f"too little GNSS-only acceleration to tune: eq. (14) wants "
                                         f"{MIN_PAIRS_S:g} s of pairs at a lag of {SAVGOL_WINDOW_S:g} s and more")
        curves.append((tau, q))
    (tau_h, q_e), (_, q_n) = curves[0], curves[1]  # the same lags: a standing or missing sample is so on every axis
    top_h = _fit_top(tau_h, q_e + q_n)
    horizontal, _ = fit_random_walk(tau_h[: top_h + 1], (q_e + q_n)[: top_h + 1])
    horizontal = max(horizontal / 2.0, MIN_ALPHA_M2PS5)
    tau_u, q_u = curves[2]
    top_u = _fit_top(tau_u, q_u)
    up, c_u = fit_random_walk(tau_u[: top_u + 1], q_u[: top_u + 1])
    structure = {}
    for name, q in (("east", q_e), ("north", q_n)):  # each axis's curve, the common slope through it
        t, y = tau_h[: top_h + 1], q[: top_h + 1]
        structure[name] = (t, y, np.mean(y - horizontal * t) + horizontal * t)
    structure["up"] = (tau_u[: top_u + 1], q_u[: top_u + 1], c_u + up * tau_u[: top_u + 1])
    return (horizontal, horizontal, max(up, MIN_ALPHA_M2PS5)), structure


def _fit_top(tau: np.ndarray, q: np.ndarray) -> int:
    """The last lag of the fit: a manoeuvre's acceleration decorrelates after its length and Q̂
    levels off there, so the random walk is fitted to the rise, up to Q̂'s peak, but not before
    ``MIN_ALPHA_LAGS_WINDOWS`` windows."""
    return max(int(np.argmax(q)), int(np.searchsorted(tau, MIN_ALPHA_LAGS_WINDOWS * SAVGOL_WINDOW_S)))


def identify_gnss_only(pre: Preprocessed, model: StateModel) -> Tuning:
    """α per axis (eq. 13-14 on the GNSS-only acceleration while driving, up to lags of
    ``MAX_ALPHA_LAGS_WINDOWS`` windows: there is no a_lf to bound them) and the phase noise from the
    fixed residuals, for a run without an accelerometer. B, σ_lf and the accelerometer noise have
    nothing to act on and keep the model's (``Tuning.gnss_only``). Epochs too far apart for eq.
    (14)'s lags (a 30 s reference-station log) keep the model's α, for the likelihood to start from."""
    t_g, a_g, dt_g = gnss_acceleration(pre)
    driving, standing_share = driving_acceleration(pre, t_g, a_g, dt_g)
    try:
        alpha, structure = random_walk_alpha(driving, dt_g, 0.0)
    except PhasefusionError:  # epochs too far apart for eq. (14)'s lags: the likelihood starts from the model's
        alpha, structure = model.accel_rw_psd_m2ps5, {}
    noise = phase_noise(pre)
    return Tuning(alpha, model.lf_rate_per_s, model.lf_sigma_mps2, structure, (np.zeros(0), np.zeros(0), np.zeros(0)),
                  noise, model.accel_sigma_mps2, lf_detected=False, standing_share=standing_share,
                  gnss_only=True, phase_weight_level=phase_weight_level(pre, *noise))


def driving_acceleration(pre: Preprocessed, t_g, a_g, dt_g) -> tuple[np.ndarray, float]:
    """The GNSS-only acceleration (k, 3) with its standing samples NaN, and their share of the finite ones.

    The random walk's α is that of the driving dynamics (the paper's section of driving, Fig. 1): a
    standstill's pairs in eq. (14) add zeros, and a run that stands half the time would halve α and
    leave the moving filter overconfident. A sample stands where its nearest epoch does (``standstill.standstill_epochs``,
    which counts a second around every motion as driving, more than the Savitzky-Golay window's
    reach). A run with fewer than ``MIN_DRIVING_S`` of driving keeps all its samples.
    """
    epochs = pre.epochs[pre.epochs.fixed]
    t_e = epochs.t_rel_s.to_numpy(float)
    if t_e.size < 2:
        return a_g, 0.0
    standing_e = standstill_epochs(t_e, epochs[["e_m", "n_m", "u_m"]].to_numpy(float), float(pre.facts.interval_s))
    nearest = np.clip(np.searchsorted(t_e, t_g), 1, max(t_e.size - 1, 1))
    nearest = np.where(np.abs(t_e[nearest - 1] - t_g) <= np.abs(t_e[nearest] - t_g), nearest - 1, nearest)
    finite = np.isfinite(a_g).all(axis=1)
    standing = standing_e[nearest] & finite
    if np.count_nonzero(finite & ~standing) * dt_g < MIN_DRIVING_S:
        return a_g, 0.0
    return np.where(standing[:, None], np.nan, a_g), float(np.count_nonzero(standing) / max(np.count_nonzero(finite), 1))


def write_plots(tuning: Tuning, folder) -> list:
    """The paper's Fig. 1 analogue (structure functions with their fits), the autocorrelation fit, and
    the likelihood profiles of what the filter's likelihood chose (``Tuning.lf_likelihood``,
    ``alpha_up_likelihood``, ``standstill_likelihood``, ``standstill_up_likelihood``,
    ``standstill_lf_likelihood``, ``lf_driving_likelihood``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    profiles = []  # (search, its start's name, x label, title)
    if tuning.lf_likelihood is not None:
        profiles.append((tuning.lf_likelihood, "detection limit of R̂", "σ_lf (m/s²)", "against σ_lf (B held)"))
    if tuning.alpha_up_likelihood is not None:
        profiles.append((tuning.alpha_up_likelihood, "structure function's α_U", "α_U (m²/s⁵)", "against α_U"))
    if tuning.standstill_likelihood is not None:
        profiles.append((tuning.standstill_likelihood, "one α throughout", "standstill α / driving α (all axes)",
                         "against the standstill's α"))
    if tuning.standstill_up_likelihood is not None:
        profiles.append((tuning.standstill_up_likelihood, "all axes' ratio", "standstill α_U / driving α_U",
                         "against the standstill's α_U"))
    if tuning.standstill_lf_likelihood is not None:
        profiles.append((tuning.standstill_lf_likelihood, "one σ_lf throughout", "standstill σ_lf / driving σ_lf",
                         "against the standstill's σ_lf"))
        profiles.append((tuning.lf_driving_likelihood, "one σ_lf's", "driving σ_lf (m/s²)",
                         "against the driving's σ_lf"))
    panels = 2 + len(profiles)
    columns = min(panels, 3)
    rows = -(-panels // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(6 * columns, 4.5 * rows), squeeze=False)
    axes = axes.ravel()
    for unused in axes[panels:]:
        unused.set_visible(False)
    colors = {"east": "tab:red", "north": "tab:orange", "up": "tab:purple"}
    for name, (tau, q, fit) in tuning.structure.items():
        axis = name.split()[0]
        if fit is None:  # an accelerometer's curve (the paper's green one): shown, not fitted
            axes[0].loglog(tau, q, "x", ms=3, color="tab:green" if axis == "east" else "tab:olive",
                           label=f"{name}: Q̂(τ)")
            continue
        axes[0].loglog(tau, q, ".", color=colors[axis], label=f"{name}, GNSS-only: Q̂(τ)")
        up = axis == "up" and tuning.alpha_up_likelihood is not None
        alpha = tuning.alpha_up_likelihood.start if up else tuning.alpha_m2ps5["enu".index(axis[0])]
        axes[0].loglog(tau, fit, "-", color=colors[axis], lw=1, label=f"{name}: fit, α = {alpha:.3g} m²/s⁵"
                       + (f" (by likelihood {tuning.alpha_m2ps5[2]:.3g})" if up else ""))
    axes[0].set_xlabel("lag τ (s)")
    axes[0].set_ylabel("Q̂(τ) = mean (a(i) − a(i+τ))²  (m²/s⁴)")
    axes[0].set_title("Structure functions, eq. (14): GNSS-only (fitted) and accelerometers", fontsize=10)
    axes[0].legend(fontsize=7)
    lags, r, fitted = tuning.autocorrelation
    axes[1].plot(lags, r, ".", label="R̂(τ), GNSS-only − accelerometer")
    how = "fitted" if tuning.lf_detected else "below the detection limit, σ by likelihood"
    axes[1].plot(lags, fitted, "-", label=f"σ² e^(−Bτ) ({how}): 1/B = {1 / tuning.lf_rate_per_s:.2f} s, "
                                          f"σ = {tuning.lf_sigma_mps2:.4f} m/s²")
    axes[1].set_xlabel("lag τ (s)")
    axes[1].set_ylabel("autocovariance (m²/s⁴)")
    axes[1].set_title("Gauss–Markov low-frequency acceleration, eq. (16)", fontsize=10)
    axes[1].legend(fontsize=7, loc="upper right")
    for ax, (search, start_name, xlabel, title) in zip(axes[2:], profiles):
        finite = np.isfinite(search.neg2_log_likelihood)
        ax.semilogx(search.values[finite], search.neg2_log_likelihood[finite] - search.neg2_log_likelihood.min(),
                    "o-", ms=4)
        ax.axvline(search.chosen, color="tab:green", lw=1,
                   label=f"chosen {search.chosen:.3g}" + (" (at the search's bound)" if search.at_bound else ""))
        ax.axvline(search.start, color="tab:red", ls="--", lw=1, label=f"{start_name} {search.start:.3g}")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # decades only: no overlapping labels
        ax.set_xlabel(xlabel)
        ax.set_ylabel("−2 log L − min")
        ax.set_title(f"The filter's likelihood of the run {title}", fontsize=10)
        ax.legend(fontsize=8)
    path = folder / "structure_function.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [path]
