"""``simulate``: one scenario and seed → a run folder with real-format files, truth and meta.

Written: ``run.toml``, ``base.obs`` and ``rover.obs`` (RINEX 3.04), ``brdc.nav`` (RINEX 3.04),
``accel.parquet``, ``truth.parquet`` (the solution format's truth columns plus ``heading_deg``,
the vehicle's forward axis from East CCW; ``grade``, the road's slope du/ds; for the model scenario
the true low-frequency accelerations ``alf_e_mps2 alf_n_mps2``; with vehicle physics the body's
``pitch_deg roll_deg`` and the sensor's whole output bias ``accel_bias_x_mps2 accel_bias_y_mps2``)
and ``meta.json`` (everything injected and every true parameter, with vehicle physics a "vehicle"
section, with multipath a "multipath" section). The same scenario, seed and options give
byte-identical files.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w
from scipy.interpolate import CubicHermiteSpline
from tqdm.auto import tqdm

from .. import __version__
from ..constants import DEG
from ..errors import PhasefusionError
from ..frames import LocalFrame, elevation_azimuth_rad, geodetic_to_ecef
from ..gnss.ephemeris import satellite_position_clock
from ..gpstime import gps_seconds
from ..rules import KMH_PER_MPS
from ..tables import TRUTH_COLUMNS, validate_table
from .accelerometer import accelerometer_samples
from .constellation import nominal_constellation
from .multipath import Multipath
from .observables import Clock, ReceiverSetup, simulate_receiver
from .rinex_write import ObsRecords, navigation_text, observation_text, quantize_ephemeris
from .scenarios import SCENARIOS, Plan
from .vehicle import SensorErrors, body_motion, gauss_markov_drift, sensed_force

# The paper's test site and day: SP, Borås, Sweden, 17 November 2008, 13:00 (GPS time)
REFERENCE_LAT_DEG, REFERENCE_LON_DEG, REFERENCE_H_M = 57.7210, 12.9401, 190.0
START = (2008, 11, 17, 13, 0, 0)
ACCEL_RATE_HZ = 1000.0
TRACKING_MASK_DEG = 5.0  # receivers track down to here; processing masks are higher
MAX_CLOCK_BIAS_S = 0.9e-3


@dataclass(frozen=True)
class SimulatedRun:
    """What ``simulate`` wrote, and the in-memory observables behind the files (for tests).

    Attributes:
        run_toml: path of the run file.
        observables: per receiver ("rover", "reference") the dict of ``simulate_receiver``.
        epoch_tags_rel_s: per receiver, the epoch tags written (relative to ``t0_s``).
        t0_s: whole GPS second of the run's start.
    """

    run_toml: Path
    observables: dict
    epoch_tags_rel_s: dict
    t0_s: float


@dataclass(frozen=True)
class SimulationOptions:
    """Options of one simulated run.

    Attributes:
        duration_s: None for the scenario's default.
        gnss_rate_hz: rover observation rate; base_rate_hz: reference rate (None: the same).
        atmosphere: False switches the troposphere and ionosphere off (clean geometry tests).
        multipath: the receivers' multipath environments, replacing the scenario's
            (``plan.noise.multipath``); None keeps the scenario's.
        without: effects of ``PHYSICS`` switched off after the plan is drawn, so the drive, the
            sky and every other effect stay those of the same seed (``without_physics``): what one
            effect costs is the difference of two runs.
        accelerometer: how the run file asks the estimators to take an AC-coupled sensor,
            "restore" (the default: the file says nothing) or "as-recorded" (the paper's input,
            ``[preprocessing] accelerometer``).
    """

    duration_s: float | None = None
    gnss_rate_hz: float = 20.0
    base_rate_hz: float | None = None
    atmosphere: bool = True
    multipath: Multipath | None = None
    without: tuple = ()
    accelerometer: str = "restore"

    def __post_init__(self):
        unknown = [name for name in self.without if name not in PHYSICS]
        if unknown:
            raise ValueError(f"unknown effect {', '.join(map(repr, unknown))}: choose from {', '.join(PHYSICS)}")
        if self.accelerometer not in ("restore", "as-recorded"):
            raise ValueError(f"accelerometer must be 'restore' or 'as-recorded', not {self.accelerometer!r}")


# Effects a realistic plan carries that ``SimulationOptions.without`` can switch off one at a time:
# tilt is the body's pitch and roll on its suspension (and so the gravity they tilt in), lever-arm
# puts the antenna at the sensor, sensor-errors zeroes scale factor, misalignment and bias drift.
PHYSICS = ("multipath", "atmosphere", "tilt", "lever-arm", "sensor-errors")


def effects_from_list(text: str | None) -> tuple:
    """A comma-separated list of ``PHYSICS`` names (``--without``) as a tuple; an unknown one is
    refused by name."""
    effects = tuple(e.strip() for e in (text or "").split(",") if e.strip())
    unknown = [e for e in effects if e not in PHYSICS]
    if unknown:
        raise PhasefusionError(None, f"--without {', '.join(unknown)}: choose from {', '.join(PHYSICS)}")
    return effects


def without_physics(plan, effects) -> None:
    """Switch the named ``PHYSICS`` off in a drawn plan, in place; a plan without vehicle physics
    has no tilt, lever arm or sensor errors to switch off."""
    effects = set(effects)
    if "multipath" in effects:
        plan.noise = dataclasses.replace(plan.noise, multipath=None)
    if "atmosphere" in effects:
        plan.atmosphere = dataclasses.replace(plan.atmosphere, enabled=False)
    vehicle = plan.vehicle
    if vehicle is None:
        return
    if "tilt" in effects:
        vehicle = dataclasses.replace(vehicle, pitch=dataclasses.replace(vehicle.pitch, gain_rad_per_mps2=0.0),
                                      roll=dataclasses.replace(vehicle.roll, gain_rad_per_mps2=0.0))
    if "lever-arm" in effects:
        vehicle = dataclasses.replace(vehicle, lever_arm_m=(0.0, 0.0, 0.0))
    if "sensor-errors" in effects:
        vehicle = dataclasses.replace(vehicle, sensor=SensorErrors())
    plan.vehicle = vehicle


def reference_position_ecef_m() -> np.ndarray:
    """The simulated reference antenna, rounded to the millimetre as its run.toml states it."""
    xyz = geodetic_to_ecef(REFERENCE_LAT_DEG * DEG, REFERENCE_LON_DEG * DEG, REFERENCE_H_M)
    return np.round(xyz, 3)


def _sky(eph, t0_s, t_rel_s, frame):
    """Elevation (rad) of every satellite from the reference at one time (no light time: a plan)."""
    pos, _ = satellite_position_clock(eph, np.arange(len(eph)), t0_s, np.full(len(eph), t_rel_s))
    elevation, _ = elevation_azimuth_rad(frame.enu_vector_from_ecef(pos - frame.origin_ecef_m))
    return elevation


def _resolve_satellites(plan: Plan, eph, t0_s, frame, rng):
    """Fill in the satellites of blockages ("choose:K") and of slips given as prn 0."""
    blocked = []
    for start, end, which in plan.rover_blocked:
        if isinstance(which, str) and which.startswith("choose:"):
            count = int(which.split(":")[1])
            el = np.minimum(_sky(eph, t0_s, start, frame), _sky(eph, t0_s, end, frame))
            visible = np.flatnonzero(el > 15 * DEG)
            visible = visible[np.argsort(-el[visible])][1:]  # never the highest (the DD reference)
            if visible.size - count < 4:
                count = max(visible.size - 4, 0)
            which = sorted(int(p) for p in eph.prn[rng.choice(visible, count, replace=False)])
        blocked.append((start, end, which))
    plan.rover_blocked = blocked
    used, slips = set(), []
    for receiver, slip in plan.slips:
        if slip.prn == 0:
            el = np.minimum(_sky(eph, t0_s, slip.t_rel_s - 30, frame), _sky(eph, t0_s, slip.t_rel_s + 30, frame))
            unused = [k for k in np.argsort(-el) if int(eph.prn[k]) not in used]
            candidates = [k for k in unused if el[k] > plan.min_slip_elevation_deg * DEG] or unused[:1]
            slip = dataclasses.replace(slip, prn=int(eph.prn[candidates[int(rng.integers(len(candidates)))]]))
        used.add(slip.prn)
        slips.append((receiver, slip))
    plan.slips = slips


def _obs_records(sim, t0_s, tags) -> ObsRecords:
    return ObsRecords(t0_s, tags, sim["epoch"], sim["prn"], sim["values"], sim["lli"], sim["ssi"])


def _truth_table(plan: Plan, t0_s: float) -> pd.DataFrame:
    traj = plan.trajectory
    t = t0_s + traj.t_rel_s
    table = pd.DataFrame({"gps_time_s": t})
    for j, axis in enumerate("enu"):
        table[f"{axis}_m"] = traj.r_enu_m[:, j]
    for j, axis in enumerate("enu"):
        table[f"v{axis}_mps"] = traj.v_enu_mps[:, j]
    for j, axis in enumerate("enu"):
        table[f"a{axis}_mps2"] = traj.a_enu_mps2[:, j]
    table["speed_kmh"] = KMH_PER_MPS * np.hypot(traj.v_enu_mps[:, 0], traj.v_enu_mps[:, 1])
    validate_table(table, "truth", "truth")
    table["heading_deg"] = np.degrees(traj.heading_rad)
    table["grade"] = traj.grade
    if plan.a_lf_enu_mps2 is not None:
        table["alf_e_mps2"], table["alf_n_mps2"] = plan.a_lf_enu_mps2[:, 0], plan.a_lf_enu_mps2[:, 1]
    return table[list(TRUTH_COLUMNS) + [c for c in table.columns if c not in TRUTH_COLUMNS]]


def _jsonable(value):
    if dataclasses.is_dataclass(value):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def simulate(scenario: str, seed: int, out_dir: str | os.PathLike, options: SimulationOptions = SimulationOptions(),
             progress: bool = True) -> SimulatedRun:
    """Simulate one run into ``out_dir`` (created if needed)."""
    if scenario not in SCENARIOS:
        raise PhasefusionError(None, f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    make_plan, default_duration = SCENARIOS[scenario]
    duration = float(default_duration if options.duration_s is None else options.duration_s)
    if not 1.0 <= duration <= 4 * 3600.0:
        raise PhasefusionError(None, f"duration {duration} s: must lie between 1 s and 4 h")
    if options.gnss_rate_hz <= 0 or (options.base_rate_hz is not None and options.base_rate_hz <= 0):
        raise PhasefusionError(None, "GNSS rates must be positive")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PhasefusionError(out, "exists and is not a folder")
    # children 6 and 7 draw only the multipath: spawn(8)'s first six are spawn(6)'s, so runs
    # without multipath draw exactly what they drew before it existed
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8)]
    rng_plan, rng_sky, rng_rover, rng_base, rng_accel, rng_events, rng_mp_rover, rng_mp_base = streams
    bar = tqdm(total=6, desc=f"simulate {scenario} seed {seed}", unit="stage", disable=not progress)

    t0_s = gps_seconds(*START)
    frame = LocalFrame(reference_position_ecef_m())
    plan = make_plan(rng_plan, duration, ACCEL_RATE_HZ)
    if not options.atmosphere:
        plan.atmosphere = dataclasses.replace(plan.atmosphere, enabled=False)
    if options.multipath is not None:
        plan.noise = dataclasses.replace(plan.noise, multipath=options.multipath)
    without_physics(plan, options.without)
    bar.update()

    toe = round((t0_s + duration / 2) / 7200.0) * 7200.0  # even hours, as the control segment uploads
    eph = quantize_ephemeris(nominal_constellation(toe, rng_sky, node_offset_rad=rng_sky.uniform(0, 2 * np.pi)))
    _resolve_satellites(plan, eph, t0_s, frame, rng_events)
    bar.update()

    traj = plan.trajectory
    spline = CubicHermiteSpline(traj.t_rel_s, traj.r_enu_m, traj.v_enu_mps, axis=0)
    rover_tags = np.arange(int(np.floor(duration * options.gnss_rate_hz + 1e-9)) + 1) / options.gnss_rate_hz
    base_rate = options.base_rate_hz or options.gnss_rate_hz
    base_tags = np.arange(int(np.floor(duration * base_rate + 1e-9)) + 1) / base_rate
    setups = {
        "rover": ReceiverSetup(
            "rover", rover_tags, lambda t: frame.ecef_from_enu(spline(t)),
            Clock(rng_rover.uniform(-MAX_CLOCK_BIAS_S, MAX_CLOCK_BIAS_S), rng_rover.normal(0.0, 2e-9)),
            rng_rover.uniform(0, 1, 2), [s for rx, s in plan.slips if rx == "rover"], plan.rover_blocked),
        "reference": ReceiverSetup(
            "reference", base_tags, lambda t: np.broadcast_to(frame.origin_ecef_m, (np.size(t), 3)),
            Clock(rng_base.uniform(-MAX_CLOCK_BIAS_S, MAX_CLOCK_BIAS_S), rng_base.normal(0.0, 2e-9)),
            rng_base.uniform(0, 1, 2), [s for rx, s in plan.slips if rx == "reference"], []),
    }
    sims = {}
    for name, rng, rng_mp in (("rover", rng_rover, rng_mp_rover), ("reference", rng_base, rng_mp_base)):
        sims[name] = simulate_receiver(setups[name], eph, t0_s, frame, plan.atmosphere, plan.noise,
                                       TRACKING_MASK_DEG, rng, multipath_rng=rng_mp)
    bar.update()

    accel, sensor_truth = None, {}
    if plan.accelerometer is not None:
        force = plan.sensor_force_mps2
        if plan.vehicle is not None:
            force = sensed_force(traj, plan.vehicle, plan.accelerometer.mounting_yaw_rad)
        accel = accelerometer_samples(traj, plan.accelerometer, rng_accel, force=force)
        if plan.vehicle is not None:
            accel, sensor_truth = _vehicle_errors(plan, accel, rng_accel)
    bar.update()

    out.mkdir(parents=True, exist_ok=True)
    staging = Path(out) / f".partial-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    try:
        names = _write_files(staging, plan, eph, sims, setups, accel, frame, t0_s, options, base_rate,
                             scenario, seed, duration, bar, sensor_truth)
        for name in names:  # meta.json last: its presence says the folder is complete
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        bar.close()
    return SimulatedRun(out / "run.toml", sims, {k: v.epoch_tags_rel_s for k, v in setups.items()}, t0_s)


def _vehicle_errors(plan: Plan, accel: np.ndarray, rng: np.random.Generator):
    """The drift added to the samples, and the truth columns of what the sensor and body did."""
    traj, vehicle = plan.trajectory, plan.vehicle
    drift = gauss_markov_drift(traj.n, traj.rate_hz, vehicle.sensor, rng)
    motion = body_motion(traj, vehicle)
    bias = drift + np.asarray(plan.accelerometer.bias_mps2)
    columns = {"pitch_deg": np.degrees(motion.pitch_rad), "roll_deg": np.degrees(motion.roll_rad),
               "accel_bias_x_mps2": bias[:, 0], "accel_bias_y_mps2": bias[:, 1]}
    return accel + drift, columns


def _write_files(folder, plan, eph, sims, setups, accel, frame, t0_s, options, base_rate, scenario, seed,
                 duration, bar, sensor_truth):
    klobuchar_alpha = (1.1176e-08, 7.4506e-09, -5.9605e-08, -5.9605e-08)
    klobuchar_beta = (9.0112e04, 0.0, -1.9661e05, -6.5536e04)
    (folder / "brdc.nav").write_text(navigation_text(eph, klobuchar_alpha, klobuchar_beta))
    rover_approx = frame.ecef_from_enu(plan.trajectory.r_enu_m[0])
    (folder / "rover.obs").write_text(observation_text(
        _obs_records(sims["rover"], t0_s, setups["rover"].epoch_tags_rel_s), "ROVER", rover_approx,
        1.0 / options.gnss_rate_hz))
    (folder / "base.obs").write_text(observation_text(
        _obs_records(sims["reference"], t0_s, setups["reference"].epoch_tags_rel_s), "REFERENCE",
        frame.origin_ecef_m, 1.0 / base_rate))
    bar.update()

    names = ["brdc.nav", "rover.obs", "base.obs", "truth.parquet"]
    truth = _truth_table(plan, t0_s)
    for name, column in sensor_truth.items():  # the sensor's true attitude and bias (vehicle physics only)
        truth[name] = column
    truth.to_parquet(folder / "truth.parquet", index=False)
    run = {
        "reference": {"obs": "base.obs", "position_ecef_m": frame.origin_ecef_m.tolist()},
        "rover": {"obs": "rover.obs"},
        "navigation": {"files": ["brdc.nav"]},
    }
    if accel is not None:
        pd.DataFrame({"gps_time_s": t0_s + plan.trajectory.t_rel_s, "ax_mps2": accel[:, 0],
                      "ay_mps2": accel[:, 1]}).to_parquet(folder / "accel.parquet", index=False)
        names.append("accel.parquet")
        run["accelerometer"] = {"file": "accel.parquet",
                                "mounting_yaw_deg": float(np.degrees(plan.accelerometer.mounting_yaw_rad))}
        if plan.accelerometer.highpass_hz is not None:
            run["accelerometer"]["highpass_hz"] = float(plan.accelerometer.highpass_hz)
        if plan.vehicle is not None:  # as a tester declares them: the frame, and the lever arm taped to a cm
            run["accelerometer"]["frame"] = plan.vehicle.frame
            run["accelerometer"]["lever_arm_m"] = [round(float(x), 2) for x in plan.vehicle.lever_arm_m]
        if plan.theta_deg is not None:
            run["accelerometer"]["theta_deg"] = plan.theta_deg
    run["truth"] = {"file": "truth.parquet"}
    if plan.model_overrides:
        run["model"] = plan.model_overrides
    if not plan.atmosphere.enabled:  # nothing to correct: a correction would only add its own error
        run["preprocessing"] = {"troposphere": "none", "ionosphere": "none"}
    if options.accelerometer != "restore" and accel is not None:
        run.setdefault("preprocessing", {})["accelerometer"] = options.accelerometer
    header = (f"# Simulated run: scenario {scenario}, seed {seed}, {duration:g} s (phasefusion {__version__}).\n"
              "# Truth in truth.parquet; injected slips, outages and true parameters in meta.json.\n")
    (folder / "run.toml").write_text(header + tomli_w.dumps(run))
    names.append("run.toml")

    slips = []
    for receiver, slip in plan.slips:
        slips.append({"gps_time_s": t0_s + slip.t_rel_s, "t_rel_s": slip.t_rel_s, "receiver": receiver,
                      "sat": f"G{slip.prn:02d}", "l1_cycles": slip.l1_cycles, "l2_cycles": slip.l2_cycles,
                      "flagged": slip.flagged})
    meta = {
        "phasefusion_version": __version__, "scenario": scenario, "seed": seed, "duration_s": duration,
        "t0_gps_s": t0_s, "accel_rate_hz": ACCEL_RATE_HZ, "gnss_rate_hz": options.gnss_rate_hz,
        "base_rate_hz": base_rate, "tracking_mask_deg": TRACKING_MASK_DEG,
        "reference_ecef_m": frame.origin_ecef_m, "slips": slips,
        "rover_blocked": [{"start_rel_s": a, "end_rel_s": b, "sats": None if w is None else [f"G{p:02d}" for p in w]}
                          for a, b, w in plan.rover_blocked],
        "clocks": {name: setups[name].clock for name in setups},
        "phase_offsets_cycles": {name: setups[name].phase_offset_cycles for name in setups},
        "ambiguity_arcs": sims["rover"]["arcs"] + sims["reference"]["arcs"],
        "gnss_noise": {k: v for k, v in _jsonable(plan.noise).items() if k != "multipath"},
        "atmosphere": plan.atmosphere,
        "accelerometer": plan.accelerometer, "theta_deg": plan.theta_deg,
        "model_parameters": plan.model_overrides, "notes": plan.notes,
    }
    if options.without:  # written only then: a run with every effect writes the files it always did
        meta["without"] = list(options.without)
    if plan.vehicle is not None:  # every drawn effect, so that what the sensor felt can be re-derived
        meta["vehicle"] = plan.vehicle
    if plan.noise.multipath is not None:  # each receiver's environment, named by its model
        meta["multipath"] = {name: None if env is None else {"model": type(env).__name__, **_jsonable(env)}
                             for name, env in (("reference", plan.noise.multipath.reference),
                                               ("rover", plan.noise.multipath.rover))}
    (folder / "meta.json").write_text(json.dumps(_jsonable(meta), indent=1, sort_keys=True) + "\n")
    names.append("meta.json")
    bar.update()
    return names
