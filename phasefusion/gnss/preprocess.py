"""GNSS preprocessing (paper section 3): reference + rover RINEX → corrected phase differences.

read (RINEX obs, nav) → code solutions (clocks, preliminary positions, Δz) → epochs paired, single
differences with each receiver's geometry at its own true time → slips (time-differenced phase,
eq. (6) generalised, loss of lock, gaps) → integer ambiguities (float filter, LAMBDA, hold) →
tropospheric height correction eq. (5) with Δz from the fixed baseline → the measurement table
both estimators read:

    phase_m = λ(φ_rov - φ_ref) - λN - Δl + c(δt^s_rov - δt^s_ref) = |s_rov - r| - |s_ref| + τ + ε

one row per epoch × satellite × frequency, with its geometry, σ, ambiguity and flags.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.linalg

from ..errors import PhasefusionError, PhasefusionWarning
from ..frames import LocalFrame, ecef_to_geodetic
from ..measurements import shared_phase_variance_scale, undifferenced_variance_m2
from ..rules import gap_threshold_s, gaps_after
from ..run import Run
from .ambiguity import AmbiguityResult, resolve_ambiguities
from .correlated import CorrelatedPhase
from .correlated import identify as identify_correlated
from .differences import (WAVELENGTHS_M, PairedEpochs, SingleDifferences, pair_epochs, single_differences,
                          troposphere_difference_m)
from .ephemeris import MAX_TOE_DISTANCE_S
from ..constants import GAMMA_L1_L2
from .iono_estimate import IonosphereFit, apply_ionosphere, code_prior, fit_ionosphere, ionosphere_design
from .rinex_nav import read_navigation
from .rinex_obs import read_observations
from .slips import detect_slips, tdcp_slips
from .spp import code_solution
from .tropo_estimate import TroposphereFit, fit_troposphere, standard_zenith_m, troposphere_columns

MIN_SATELLITES = 4
HEADER_POSITION_WARNING_M = 100.0
CODE_POSITION_WARNING_M = 30.0
STAGES = ("read", "code solution", "single differences", "slips", "ambiguities", "corrections", "troposphere")


@dataclass(frozen=True)
class PreprocessOptions:
    """Options.

    Attributes:
        troposphere: "height" (eq. (5), the paper, with the elevation-difference term), "full"
            (Saastamoinen at each antenna) or "none" (data without a troposphere).
        dual_frequency_code: ionosphere-free code in the code solution instead of L1 + Klobuchar.
        ionosphere: "geometry-free" (a thin-shell ionosphere fitted to the run's fixed L1 - L2,
            removed from both phases; see ``iono_estimate``) or "none".
        accelerometer: "restore" (an AC-coupled accelerometer's low frequencies restored from its
            coupling, offsets and road grade fitted to the GNSS; see ``phasefusion.accel_restore``)
            or "as-recorded" (the paper: a_lf carries all of them). A sensor without a declared
            [accelerometer] highpass_hz is taken as recorded either way.
    """

    troposphere: str = "height"
    dual_frequency_code: bool = False
    ionosphere: str = "geometry-free"
    accelerometer: str = "restore"

    def __post_init__(self):
        if self.troposphere not in ("height", "full", "none"):
            raise ValueError(f"troposphere must be 'height', 'full' or 'none', not {self.troposphere!r}")
        if self.ionosphere not in ("geometry-free", "none"):
            raise ValueError(f"ionosphere must be 'geometry-free' or 'none', not {self.ionosphere!r}")
        if self.accelerometer not in ("restore", "as-recorded"):
            raise ValueError(f"accelerometer must be 'restore' or 'as-recorded', not {self.accelerometer!r}")
        if not isinstance(self.dual_frequency_code, bool):
            raise ValueError(f"dual_frequency_code must be true or false, not {self.dual_frequency_code!r}")


@dataclass(frozen=True)
class DetectedSlip:
    """A cycle slip found in a single difference (rover minus reference).

    Attributes:
        gps_time_s: the epoch of the jump, GPS s; sat: the satellite, "Gnn".
        l1_cycles, l2_cycles: the jump of the fixed ambiguities (or of the time-differenced phase
            where the arc is not fixed on both sides), cycles.
        cause: which test found it: "geometry check", "loss of lock", "geometry-free" (eq. 6) or
            "time-differenced phase".
    """

    gps_time_s: float
    sat: str
    l1_cycles: int
    l2_cycles: int
    cause: str


@dataclass(frozen=True)
class DataGap:
    """Rover epochs missing between two epochs (a step longer than ``rules.gap_threshold_s``), GPS s."""

    start_gps_s: float
    end_gps_s: float


@dataclass(frozen=True)
class PreprocessFacts:
    """The preprocessing's QC figures; ``to_json`` gives what ``phasefusion qc --json`` writes.

    Attributes:
        rover_epochs, reference_epochs: epochs read; epochs: paired; epochs_used: with at least
            four satellites; epochs_skipped_few_satellites: the others.
        satellites: "Gnn" used; satellites_without_ephemeris; skipped_other_systems: per file, the
            systems left out. interval_s: the rover's nominal interval; data_gaps: in it.
        slips: what was found (``DetectedSlip``); loss_of_lock_flags, restarts: counts.
        fix_ratio: share of epochs with fixed ambiguities.
        time_tag_offsets_ms: per receiver [min, max] of its clock's offset from GPS time.
        reference_code_solution_offset_m: the reference's code solution from its given position.
        phase_shifts: per receiver the RINEX phase shifts; first_gps_s, last_gps_s: the span.
        ionosphere, troposphere_fit: the atmosphere fits (``IonosphereFit``, ``TroposphereFit``) or None.
        correlated_phase: the fixed residuals' time-correlated part (``correlated.CorrelatedPhase``),
            whose consider term every epoch's baseline carries.
    """

    rover_epochs: int
    reference_epochs: int
    epochs: int
    epochs_used: int
    epochs_skipped_few_satellites: int
    satellites: tuple
    satellites_without_ephemeris: tuple
    skipped_other_systems: dict
    interval_s: float
    data_gaps: tuple
    slips: tuple
    loss_of_lock_flags: int
    restarts: int
    fix_ratio: float
    time_tag_offsets_ms: dict
    reference_code_solution_offset_m: float
    phase_shifts: dict
    first_gps_s: float
    last_gps_s: float
    ionosphere: IonosphereFit | None = None
    troposphere_fit: TroposphereFit | None = None
    correlated_phase: CorrelatedPhase | None = None

    def to_json(self) -> dict:
        """The facts as JSON-able values, in the file format's key order (``epochs`` last)."""
        out = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "slips":
                out["slips"] = [{k: getattr(s, k) for k in ("gps_time_s", "sat", "l1_cycles", "l2_cycles")}
                                for s in value]
                out["slip_causes"] = [s.cause for s in value]
            elif field.name == "data_gaps":
                out["data_gaps"] = [dataclasses.asdict(gap) for gap in value]
            elif field.name in ("ionosphere", "troposphere_fit", "correlated_phase"):
                out[field.name] = None if value is None else dataclasses.asdict(value)
            elif isinstance(value, tuple):
                out[field.name] = list(value)
            else:
                out[field.name] = value
        out["epochs"] = out.pop("epochs")
        return out


@dataclass(frozen=True)
class Preprocessed:
    """The preprocessed run.

    Attributes:
        measurements: one row per epoch × satellite × frequency (see ``MEASUREMENT_COLUMNS``).
        epochs: one row per paired epoch: times, clocks, the epoch-wise baseline, status, and the σ
            that the atmosphere fits' uncertainty and the phases' time-correlated errors give that
            baseline (``consider_sd_<e|n|u>_m``): what no averaging of epochs removes.
        facts: QC figures (``PreprocessFacts``).
        t0_s: whole GPS second all ``t_rel_s`` count from; frame: the ENU frame at the reference.
    """

    measurements: pd.DataFrame
    epochs: pd.DataFrame
    facts: PreprocessFacts
    t0_s: float
    frame: LocalFrame

    @property
    def slips(self) -> list[DetectedSlip]:
        """The slips found, in time order of detection: ``facts.slips``, the one record of them."""
        return list(self.facts.slips)

    def consider_variance_m2(self, t_rel_s) -> np.ndarray:
        """(n, 3) the variance the atmosphere fits leave in a position at times t_rel_s (ENU, m²):
        the fixed epochs' ``consider_sd_*`` squared, interpolated linearly (held beyond the ends).

        What the corrections of the run get wrong, within the fits' uncertainty, is one error for
        the whole run: the estimators cannot average it down, and their σ of position do not hold
        it. Every solution adds it (``tables.solution_table``).
        """
        t = np.asarray(t_rel_s, float)
        columns = [f"consider_sd_{axis}_m" for axis in "enu"]
        if not set(columns) <= set(self.epochs.columns):
            return np.zeros((t.size, 3))
        variance = self.epochs[columns].to_numpy(float) ** 2
        known = self.epochs.fixed.to_numpy(bool) & np.isfinite(variance).all(axis=1)
        if not known.any():
            return np.zeros((t.size, 3))
        t_known = self.epochs.t_rel_s.to_numpy(float)[known]
        return np.column_stack([np.interp(t, t_known, variance[known, i]) for i in range(3)])


MEASUREMENT_COLUMNS = (
    "gps_time_s", "t_rel_s", "epoch", "sat", "prn", "freq", "elevation_rad", "azimuth_rad",
    "los_e", "los_n", "los_u", "sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m", "sat_rov_e_m", "sat_rov_n_m",
    "sat_rov_u_m", "phase_m", "sigma_m", "ambiguity_cycles", "fixed", "slip", "arc", "correlated_sd_m",
)


def _check_navigation(nav, files, t_first_s, t_last_s):
    toe = nav.ephemeris.toe_s
    if not np.any((toe >= t_first_s - MAX_TOE_DISTANCE_S) & (toe <= t_last_s + MAX_TOE_DISTANCE_S)):
        names = ", ".join(str(f) for f in files)
        raise PhasefusionError(names, "no ephemeris within 2 h of the observations: a navigation file of another day?")


def _code_solutions(run, rover, reference, nav, model, options):
    klobuchar = None if nav.klobuchar_alpha is None else (nav.klobuchar_alpha, nav.klobuchar_beta)
    solutions = []
    for obs, approx, known in ((rover, rover.header.approx_position_ecef_m, False),
                               (reference, run.reference_ecef_m, False), (reference, run.reference_ecef_m, True)):
        record = nav.ephemeris.select(obs.prn, obs.t0_s + obs.epoch_rel_s[obs.epoch])
        solutions.append(code_solution(obs.epoch, obs.code_m, obs.epoch_rel_s, obs.t0_s, nav.ephemeris, record,
                                       (model.code_sigma_m, model.code_sigma_elev_m), model.elevation_mask_deg,
                                       approx, klobuchar, options.dual_frequency_code, known_position=known))
    return solutions  # rover; reference free (a check of its given position); reference clock at it


def _check_reference(run, reference, ref_solution):
    header = reference.header.approx_position_ecef_m
    if header is not None and run.reference_position_source == "run file":
        distance = float(np.linalg.norm(np.asarray(header) - run.reference_ecef_m))
        if distance > HEADER_POSITION_WARNING_M:
            warnings.warn(f"{run.path}: [reference] position_ecef_m is {distance:.0f} m from the APPROX POSITION XYZ "
                          f"of {reference.path.name}", PhasefusionWarning, stacklevel=3)
    mean = np.nanmedian(ref_solution.position_ecef_m, axis=0)
    distance = float(np.linalg.norm(mean - run.reference_ecef_m))
    if np.isfinite(distance) and distance > CODE_POSITION_WARNING_M:
        warnings.warn(f"{run.path}: the reference's code solution is {distance:.0f} m from its given position",
                      PhasefusionWarning, stacklevel=3)
    return distance


def _paired(rover, reference, rov_sol, ref_sol):
    rover_index, reference_index, interval = pair_epochs(rover, reference, rov_sol.valid, ref_sol.valid)
    if rover_index.size == 0:
        raise PhasefusionError(f"{reference.path} and {rover.path}", "no common epochs (within the pairing tolerance)")
    shift = reference.t0_s - rover.t0_s
    return PairedEpochs(
        rover.t0_s, rover_index, reference_index,
        rover.epoch_rel_s[rover_index] - rov_sol.clock_s[rover_index],
        reference.epoch_rel_s[reference_index] + shift - ref_sol.clock_s[reference_index],
        rov_sol.clock_s[rover_index], ref_sol.clock_s[reference_index], rov_sol.position_ecef_m[rover_index],
        interval)


def _enough_satellites(sd: SingleDifferences, n_epochs: int):
    counts = np.bincount(sd.epoch, minlength=n_epochs)
    return counts >= MIN_SATELLITES


def _take(sd: SingleDifferences, rows) -> SingleDifferences:
    return SingleDifferences(**{f.name: getattr(sd, f.name)[rows] for f in dataclasses.fields(sd)})


def snapped_values(amb: AmbiguityResult) -> np.ndarray:
    """Arc ambiguities (a, 2) with each datum's fixed values put exactly an integer apart.

    Held integers carry the hold constraint's 1e-3-cycle σ; here each datum's common fraction
    (circular mean per frequency) is taken and every fixed value is set to an integer plus it.
    """
    values = amb.arc_value.copy()
    for datum in np.unique(amb.arc_datum[amb.arc_datum >= 0]):
        for f in range(2):
            arcs = np.flatnonzero((amb.arc_datum == datum) & amb.arc_fixed[:, f])
            if arcs.size == 0:
                continue
            frac = np.angle(np.mean(np.exp(2j * np.pi * values[arcs, f]))) / (2 * np.pi)
            values[arcs, f] = np.round(values[arcs, f] - frac) + frac
    return values


def _common_clock_on_both_frequencies(corrected, ambiguity, fixed, datum):
    """Ambiguities whose L2 rows carry the same τ as the L1 rows (one clock state serves both).

    A datum's single-difference values are integers plus a common part per frequency, and the two
    parts differ (receiver phase offsets per frequency, the pinned arc's float value), so λ1·N1 and
    λ2·N2 leave different constants in the corrected phases. Their difference, the median of
    (L2 - L1) over the datum's fixed rows (geometry and clocks cancel there), is moved into the
    L2 ambiguities.
    """
    ambiguity = ambiguity.copy()
    both = np.all(np.isfinite(corrected), axis=1)
    for d in np.unique(datum[fixed & both]):
        rows = fixed & both & (datum == d)
        offset_m = np.median(corrected[rows, 1] - corrected[rows, 0])
        ambiguity[datum == d, 1] += offset_m / WAVELENGTHS_M[1]
    return ambiguity


def _fixed_rows(sd, amb: AmbiguityResult, n_epochs):
    """(m,) rows whose both ambiguities are fixed, in the datum most fixed rows of the epoch share."""
    fixed = amb.arc_fixed[amb.arc].all(axis=1)
    datum = amb.arc_datum[amb.arc]
    for k in np.unique(sd.epoch[fixed]):
        rows = np.flatnonzero((sd.epoch == k) & fixed)
        values, counts = np.unique(datum[rows], return_counts=True)
        fixed[rows[datum[rows] != values[np.argmax(counts)]]] = False
    return fixed


def epoch_baselines(sd, phase_m, var_m2, use, n_epochs, consider=None):
    """Weighted least-squares baseline of each epoch from fixed phase double differences.

    Args:
        phase_m: (m, 2) corrected phases, ambiguities removed; var_m2: (m,) single-difference σ²;
        use: (m,) rows to use.
        consider: (D (m, 2, p), C (p, p)): the error of each row's correction on L1 and L2 per unit
            of p parameters the run's fits leave uncertain (``atmosphere_consider``), and their
            covariance; or None.
    Returns:
        (k, 3) baselines and (k, 3) σ (NaN where < 4 satellites); with ``consider`` also (k, 3) the σ
        its parameters alone give each baseline, S C Sᵀ with S the least squares' response to D
        (a consider covariance: the same error reaches every epoch, and no averaging over time
        removes it).
    """
    baseline = np.full((n_epochs, 3), np.nan)
    sigma = np.full((n_epochs, 3), np.nan)
    consider_sd = np.full((n_epochs, 3), np.nan)
    starts = np.searchsorted(sd.epoch, np.arange(n_epochs))
    stops = np.searchsorted(sd.epoch, np.arange(n_epochs), side="right")
    for k in range(n_epochs):
        rows = np.arange(starts[k], stops[k])[use[starts[k]:stops[k]]]
        if rows.size < MIN_SATELLITES:
            continue
        ref = int(np.argmax(sd.elevation_rad[rows]))
        others = np.delete(np.arange(rows.size), ref)
        r = np.zeros(3)
        for _ in range(3):  # Gauss-Newton on the range model; converges from anywhere within km
            los = sd.sat_rov_enu_m[rows] - r
            rng = np.linalg.norm(los, axis=1)
            u = los / rng[:, None]
            h = rng - np.linalg.norm(sd.sat_ref_enu_m[rows], axis=1)
            H = np.tile(-(u[others] - u[ref]), (2, 1))
            y = np.concatenate([(phase_m[rows[others], f] - phase_m[rows[ref], f]) - (h[others] - h[ref])
                                for f in range(2)])
            C = np.diag(var_m2[rows[others]]) + var_m2[rows[ref]]  # D R Dᵀ, the same on both frequencies
            W = np.kron(np.eye(2), np.linalg.inv(C))
            N = H.T @ W @ H
            r = r + np.linalg.solve(N, H.T @ W @ y)
        baseline[k] = r
        sigma[k] = np.sqrt(np.diag(np.linalg.inv(N)))
        if consider is not None:
            D, C = consider
            dd = np.concatenate([D[rows[others], f] - D[rows[ref], f] for f in range(2)])
            S = np.linalg.solve(N, H.T @ W @ dd)  # (3, p)
            consider_sd[k] = np.sqrt(np.einsum("ip,pq,iq->i", S, C, S))
    return (baseline, sigma) if consider is None else (baseline, sigma, consider_sd)


def atmosphere_consider(tropo_columns, tropo_fit, iono_design, iono_fit):
    """(D (m, 2, p), C (p, p)) of the atmosphere the fits leave uncertain (``epoch_baselines``), or None.

    The troposphere's two scales move L1 and L2 alike (``tropo_estimate.troposphere_columns``), the
    shell's four parameters L1 by I and L2 by γ I (``iono_estimate.ionosphere_design``); C is each
    fit's covariance, prior included. A shell fitted but not applied (not significant) is left in the
    phases whole: its C is then the fit's covariance plus the fitted shell's own outer product.
    """
    blocks, covariances = [], []
    if tropo_fit is not None:
        blocks.append(np.repeat(np.asarray(tropo_columns, float)[:, None, :], 2, axis=1))
        covariances.append(np.array(tropo_fit.covariance, float))
    if iono_fit is not None:
        blocks.append(np.asarray(iono_design, float)[:, None, :] * np.array([1.0, GAMMA_L1_L2])[None, :, None])
        covariance = np.array(iono_fit.covariance, float)
        if not iono_fit.applied:
            shell = np.array([iono_fit.vertical_m, iono_fit.gradient_e, iono_fit.gradient_n, iono_fit.drift_mps])
            covariance = covariance + np.outer(shell, shell)
        covariances.append(covariance)
    if not blocks:
        return None
    return np.concatenate(blocks, axis=2), scipy.linalg.block_diag(*covariances)


def _fit_troposphere(sd, corrected, var_phase, use, baseline, columns, zenith):
    """``tropo_estimate.fit_troposphere`` on the fixed rows (L1 and L2 each a row) at the epoch-wise
    baselines; None where no epoch has a baseline."""
    use = use & np.all(np.isfinite(baseline[sd.epoch]), axis=1)
    if not use.any():
        return None
    r = baseline[sd.epoch[use]]
    los = sd.sat_rov_enu_m[use] - r
    rng = np.linalg.norm(los, axis=1)
    difference = rng - np.linalg.norm(sd.sat_ref_enu_m[use], axis=1)
    freq = np.repeat([1, 2], use.sum())  # L1 rows, then L2 rows
    residual = np.concatenate([corrected[use, 0] - difference, corrected[use, 1] - difference])
    return fit_troposphere(np.tile(sd.epoch[use], 2), np.tile(los / rng[:, None], (2, 1)), freq, residual,
                           np.tile(var_phase[use], 2), np.tile(columns[use], (2, 1)), zenith)


def _velocity(times, baseline, interval):
    """Central differences of the epoch-wise baseline, where both neighbours are there and close."""
    velocity = np.full_like(baseline, np.nan)
    dt = times[2:] - times[:-2]
    ok = dt <= 2 * gap_threshold_s(interval)  # the two steps together span at most two gap thresholds
    velocity[1:-1][ok] = ((baseline[2:] - baseline[:-2]) / dt[:, None])[ok]
    return velocity


def _slip_list(sd, detection, amb, ambiguity, fixed, tdcp_cycles, times, t0_s):
    slips = []
    for i in np.flatnonzero(detection.slip | amb.split):
        sat = sd.prn[i]
        before = np.flatnonzero((sd.prn == sat) & (sd.epoch < sd.epoch[i]))
        cause = {0: "geometry check", 1: "loss of lock", 2: "geometry-free", 3: "time-differenced phase"}[
            int(detection.cause[i]) if not amb.split[i] else 0]
        cycles = tdcp_cycles[i].tolist()
        if before.size and fixed[i] and fixed[before[-1]]:
            jump = ambiguity[i] - ambiguity[before[-1]]
            cycles = [int(v) for v in np.round(jump)]
        if cycles == [0, 0]:
            continue  # a flag or an arc boundary that neither the fixed ambiguities nor the phase show as a jump
        slips.append(DetectedSlip(float(t0_s + times[sd.epoch[i]]), f"G{sat:02d}", int(cycles[0]), int(cycles[1]),
                                  cause))
    return slips


def run_options(run: Run) -> PreprocessOptions:
    """The run file's [preprocessing] options over the defaults; a bad value names the run file."""
    try:
        return PreprocessOptions(**run.preprocessing)
    except (TypeError, ValueError) as error:
        raise PhasefusionError(run.path, f"[preprocessing] {error}") from None


def accelerometer_mode(run: Run) -> str | None:
    """How the estimators take the run's accelerometer: "restore" (an AC-coupled sensor restored),
    "as-recorded" (asked for, or a sensor without a declared highpass_hz), None without one."""
    if run.accel is None:
        return None
    return run_options(run).accelerometer if run.accel_highpass_hz is not None else "as-recorded"


def preprocess(run: Run, options: PreprocessOptions | None = None, progress=None) -> Preprocessed:
    """Preprocess a run's GNSS data into the measurement table.

    Args:
        run: the loaded run (its model gives noise, mask and priors).
        options: troposphere model and code solution choice.
        progress: optional callable(stage_name) called as each stage starts.
    Raises:
        PhasefusionError: bad or insufficient input, naming the file(s).
    """
    say = progress or (lambda stage: None)
    options = run_options(run) if options is None else options
    model, frame = run.model, run.frame
    say("read")
    nav = read_navigation(run.navigation)
    rover, reference = read_observations(run.rover_obs), read_observations(run.reference_obs)
    _check_navigation(nav, run.navigation, rover.t0_s + rover.epoch_rel_s[0], rover.t0_s + rover.epoch_rel_s[-1])
    say("code solution")
    rov_sol, ref_free, ref_sol = _code_solutions(run, rover, reference, nav, model, options)
    if not rov_sol.valid.any():
        raise PhasefusionError(rover.path, "no epoch with a code solution (fewer than 4 satellites with ephemerides)")
    reference_code_offset = _check_reference(run, reference, ref_free)
    paired = _paired(rover, reference, rov_sol, ref_sol)
    say("single differences")
    sd = single_differences(rover, reference, paired, nav.ephemeris, frame)
    no_ephemeris = sorted(set(rover.prn) - set(nav.ephemeris.prn))
    if no_ephemeris:
        warnings.warn(f"{', '.join(str(f) for f in run.navigation)}: no ephemeris for "
                      f"{', '.join(f'G{p:02d}' for p in no_ephemeris)}: those satellites are not used",
                      PhasefusionWarning, stacklevel=2)
    enough = _enough_satellites(sd, paired.n)
    if not enough.any():
        raise PhasefusionError(f"{reference.path} and {rover.path}",
                               f"fewer than {MIN_SATELLITES} common satellites at every epoch")
    sd = _take(sd, enough[sd.epoch])
    var_phase = (undifferenced_variance_m2(model, sd.elevation_rad)
                 + undifferenced_variance_m2(model, sd.elevation_ref_rad)) * shared_phase_variance_scale(model)
    approx_enu = frame.enu_from_ecef(paired.rover_ecef_m)
    _, _, h_code = ecef_to_geodetic(paired.rover_ecef_m)
    dl = troposphere_difference_m(sd, (h_code - frame.h_m)[sd.epoch], options.troposphere, frame, h_code[sd.epoch])
    phase_m = sd.phase_cycles * WAVELENGTHS_M + (sd.sat_clock_m - dl)[:, None]
    code_m = sd.code_m + (sd.sat_clock_m - dl)[:, None]
    times = paired.rover_time_rel_s

    say("slips")
    jumped, tdcp_cycles = tdcp_slips(sd.epoch, sd.prn, phase_m, sd.sat_ref_enu_m, sd.sat_rov_enu_m, approx_enu,
                                     np.sqrt(np.column_stack([var_phase, var_phase])), times, paired.interval_s)
    detection = detect_slips(sd.epoch, sd.prn, sd.geometry_free_m, sd.lli, times, paired.interval_s,
                             geometric=jumped)
    say("ambiguities")
    amb = resolve_ambiguities(model, sd.epoch, detection.arc, phase_m, code_m, sd.sat_ref_enu_m, sd.sat_rov_enu_m,
                              sd.elevation_rad, sd.elevation_ref_rad, approx_enu)

    say("corrections")
    # a row whose phase is missing at this epoch (a blank L1 or L2 in the file) is not used, fixed or not
    fixed = _fixed_rows(sd, amb, paired.n) & np.all(np.isfinite(phase_m), axis=1)
    ambiguity = snapped_values(amb)[amb.arc]
    masked = sd.elevation_rad >= np.radians(model.elevation_mask_deg)
    baseline, _ = epoch_baselines(sd, phase_m - ambiguity * WAVELENGTHS_M, var_phase, fixed & masked, paired.n)
    # eq. (5) again, now with Δz from the fixed baseline instead of the code solution
    have = np.all(np.isfinite(baseline), axis=1)
    h_rover = h_code.copy()
    h_rover[have] = ecef_to_geodetic(frame.ecef_from_enu(baseline[have]))[2]
    dl = troposphere_difference_m(sd, (h_rover - frame.h_m)[sd.epoch], options.troposphere, frame, h_rover[sd.epoch])
    uncorrected = sd.phase_cycles * WAVELENGTHS_M + (sd.sat_clock_m - dl)[:, None]
    datum = amb.arc_datum[amb.arc]
    ambiguity = _common_clock_on_both_frequencies(uncorrected - ambiguity * WAVELENGTHS_M, ambiguity, fixed, datum)
    corrected = uncorrected - ambiguity * WAVELENGTHS_M
    iono_fit = design = columns = None
    if options.ionosphere == "geometry-free":
        ray_rov = sd.sat_rov_enu_m - approx_enu[sd.epoch]  # both rays in the frame's axes
        az_ref = np.arctan2(sd.sat_ref_enu_m[:, 0], sd.sat_ref_enu_m[:, 1])
        design = ionosphere_design(sd.elevation_rad, sd.elevation_ref_rad, np.arctan2(ray_rov[:, 0], ray_rov[:, 1]),
                                   az_ref, approx_enu[sd.epoch, :2], times[sd.epoch])
        prior = code_prior(np.where(masked[:, None], sd.code_ref_m, np.nan), sd.tgd_m, sd.elevation_ref_rad, az_ref,
                           times[sd.epoch], undifferenced_variance_m2(model, sd.elevation_ref_rad, "code"), sd.prn)
        iono_fit, iono = fit_ionosphere(corrected, fixed & masked, datum, var_phase, design, prior)
        if iono_fit is not None and iono_fit.applied:
            # L1 and L2 now differ by another constant per datum: share τ again
            ambiguity = _common_clock_on_both_frequencies(apply_ionosphere(corrected, iono), ambiguity, fixed, datum)
            corrected = apply_ionosphere(uncorrected - ambiguity * WAVELENGTHS_M, iono)
    tropo_fit = None
    say("troposphere")
    if options.troposphere == "height":
        baseline, _ = epoch_baselines(sd, corrected, var_phase, fixed & masked, paired.n)
        zenith = standard_zenith_m(frame)
        columns = troposphere_columns((h_rover - frame.h_m)[sd.epoch], sd.elevation_rad, sd.elevation_ref_rad, zenith)
        tropo_fit = _fit_troposphere(sd, corrected, var_phase, fixed & masked, baseline, columns, zenith)
        if tropo_fit is not None:
            corrected = corrected - (columns @ (tropo_fit.height_scale, tropo_fit.zenith_scale))[:, None]
    consider = atmosphere_consider(columns, tropo_fit, design, iono_fit)
    if consider is None:  # nothing corrected, nothing left uncertain by a fit
        baseline, baseline_sigma = epoch_baselines(sd, corrected, var_phase, fixed & masked, paired.n)
        consider_sd = np.where(np.isfinite(baseline), 0.0, np.nan)
    else:
        baseline, baseline_sigma, consider_sd = epoch_baselines(sd, corrected, var_phase, fixed & masked, paired.n,
                                                                consider)

    correlated, correlated_m2, multipath_sd = identify_correlated(sd, corrected, var_phase, fixed & masked, baseline,
                                                                  times, paired.interval_s)
    consider_sd = np.sqrt(consider_sd**2 + multipath_sd**2)  # independent of the atmosphere fits' errors

    slips = _slip_list(sd, detection, amb, ambiguity, fixed, tdcp_cycles, times, paired.t0_s)
    measurements = _measurement_table(sd, corrected, var_phase, ambiguity, fixed, detection, amb, times, paired,
                                      frame, correlated_m2)
    epochs = _epoch_table(paired, sd, baseline, baseline_sigma, amb, fixed & masked, consider_sd)
    facts = _facts(rover, reference, paired, sd, epochs, slips, detection, enough, no_ephemeris,
                   reference_code_offset, nav, iono_fit, tropo_fit, correlated)
    return Preprocessed(measurements, epochs, facts, paired.t0_s, frame)


def _measurement_table(sd, corrected, var_phase, ambiguity, fixed, detection, amb, times, paired, frame,
                       correlated_m2):
    rover_enu = frame.enu_from_ecef(paired.rover_ecef_m[sd.epoch])
    los = sd.sat_rov_enu_m - rover_enu
    los /= np.linalg.norm(los, axis=1)[:, None]
    columns = {
        "gps_time_s": paired.t0_s + times[sd.epoch], "t_rel_s": times[sd.epoch], "epoch": sd.epoch,
        "sat": np.char.add("G", np.char.zfill(sd.prn.astype(str), 2)), "prn": sd.prn,
        "elevation_rad": sd.elevation_rad, "azimuth_rad": sd.azimuth_rad,
        "los_e": los[:, 0], "los_n": los[:, 1], "los_u": los[:, 2],
        "sat_ref_e_m": sd.sat_ref_enu_m[:, 0], "sat_ref_n_m": sd.sat_ref_enu_m[:, 1], "sat_ref_u_m": sd.sat_ref_enu_m[:, 2],
        "sat_rov_e_m": sd.sat_rov_enu_m[:, 0], "sat_rov_n_m": sd.sat_rov_enu_m[:, 1], "sat_rov_u_m": sd.sat_rov_enu_m[:, 2],
        "sigma_m": np.sqrt(var_phase), "fixed": fixed, "slip": detection.slip | amb.split, "arc": amb.arc,
    }
    tables = []
    for f in range(2):
        table = pd.DataFrame(columns)
        table["freq"] = f + 1
        table["phase_m"] = corrected[:, f]
        table["ambiguity_cycles"] = ambiguity[:, f]
        table["correlated_sd_m"] = np.sqrt(correlated_m2[:, f])
        tables.append(table)
    table = pd.concat(tables, ignore_index=True)
    return table.sort_values(["epoch", "prn", "freq"], kind="stable").reset_index(drop=True)[list(MEASUREMENT_COLUMNS)]


def _epoch_table(paired, sd, baseline, sigma, amb, fixed_used, consider_sd):
    counts = np.bincount(sd.epoch, minlength=paired.n)
    fixed_counts = np.bincount(sd.epoch[fixed_used], minlength=paired.n)
    times = paired.rover_time_rel_s
    velocity = _velocity(times, baseline, paired.interval_s)
    table = pd.DataFrame({
        "gps_time_s": paired.t0_s + times, "t_rel_s": times, "reference_t_rel_s": paired.reference_time_rel_s,
        "rover_clock_s": paired.rover_clock_s, "reference_clock_s": paired.reference_clock_s,
        "n_sats": counts, "n_fixed": fixed_counts, "ratio": amb.ratio,
        "e_m": baseline[:, 0], "n_m": baseline[:, 1], "u_m": baseline[:, 2],
        "sd_e_m": sigma[:, 0], "sd_n_m": sigma[:, 1], "sd_u_m": sigma[:, 2],
        "consider_sd_e_m": consider_sd[:, 0], "consider_sd_n_m": consider_sd[:, 1], "consider_sd_u_m": consider_sd[:, 2],
        "ve_mps": velocity[:, 0], "vn_mps": velocity[:, 1], "vu_mps": velocity[:, 2],
    })
    table["fixed"] = fixed_counts >= MIN_SATELLITES
    table["status"] = np.where(table["fixed"], "fixed", np.where(counts >= MIN_SATELLITES, "float", "none"))
    return table


def _facts(rover, reference, paired, sd, epochs, slips, detection, enough, no_ephemeris, ref_offset, nav,
           iono_fit, tropo_fit, correlated=None) -> PreprocessFacts:
    times = paired.rover_time_rel_s
    gaps = np.flatnonzero(gaps_after(rover.epoch_rel_s, paired.interval_s))
    return PreprocessFacts(
        rover_epochs=int(rover.n_epochs), reference_epochs=int(reference.n_epochs),
        epochs=int(paired.n), epochs_used=int(enough.sum()),
        epochs_skipped_few_satellites=int((~enough).sum()),
        satellites=tuple(sorted(f"G{p:02d}" for p in np.unique(sd.prn))),
        satellites_without_ephemeris=tuple(f"G{p:02d}" for p in no_ephemeris),
        skipped_other_systems={"rover": rover.skipped, "reference": reference.skipped, "navigation": nav.skipped},
        interval_s=float(paired.interval_s),
        data_gaps=tuple(DataGap(float(rover.t0_s + rover.epoch_rel_s[g]), float(rover.t0_s + rover.epoch_rel_s[g + 1]))
                        for g in gaps),
        slips=tuple(slips),
        loss_of_lock_flags=int((detection.cause == 1).sum()),
        restarts=int(detection.restart.sum()),
        fix_ratio=float(epochs["fixed"].mean()),
        time_tag_offsets_ms={
            "rover": [float(1e3 * np.nanmin(paired.rover_clock_s)), float(1e3 * np.nanmax(paired.rover_clock_s))],
            "reference": [float(1e3 * np.nanmin(paired.reference_clock_s)),
                          float(1e3 * np.nanmax(paired.reference_clock_s))]},
        reference_code_solution_offset_m=float(ref_offset),
        phase_shifts={"rover": list(rover.header.phase_shifts), "reference": list(reference.header.phase_shifts)},
        first_gps_s=float(paired.t0_s + times[0]), last_gps_s=float(paired.t0_s + times[-1]),
        ionosphere=iono_fit, troposphere_fit=tropo_fit, correlated_phase=correlated,
    )
