"""GNSS preprocessing on simulated drives: slips found, ambiguities fixed and right."""

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from phasefusion.gnss.preprocess import PreprocessOptions, preprocess
from phasefusion.run import load_run
from phasefusion.sim.simulate import SimulationOptions, simulate

from .gnss_truth import true_sd_integers
from .simruns import simulated

MAX_ZENITH_SCALE_SIGMA = 0.02  # 300 s over 3 km tell T_z to 1.17 % (the prior alone: 2.5 %)
Z_SCALE = 3.0  # the fitted scale against the real one, in its σ (measured 0.02 σ)

MIN_FIX_RATIO_AFTER_10S = 0.98
DATUM_SPREAD_CYCLES = 1e-6  # fixed single differences minus truth: one common value per epoch
SLIP_TIME_TOLERANCE_S = 1e-3


def _check_run(result, meta, folder):
    """Assert every issue-4 property on one simulated run; returns the preprocessed result."""
    pre = preprocess(load_run(result.run_toml))
    t0 = meta["t0_gps_s"]
    found = {(s.sat, round(s.gps_time_s - t0, 2)): (s.l1_cycles, s.l2_cycles) for s in pre.slips}
    expected = {}
    for s in meta["slips"]:
        sign = 1 if s["receiver"] == "rover" else -1
        expected[(s["sat"], round(s["t_rel_s"], 2))] = (sign * s["l1_cycles"], sign * s["l2_cycles"])
    # rover true times are the tag minus a sub-millisecond clock offset: match on the tag
    assert found == expected, (found, expected)
    m = pre.measurements
    fixed = m[m.fixed]
    tags = np.round(fixed.t_rel_s.to_numpy() + meta["clocks"]["rover"]["bias_s"], 6)
    for freq in (1, 2):
        sel = (fixed.freq == freq).to_numpy()
        truth = true_sd_integers(meta, fixed.prn.to_numpy()[sel], tags[sel])[:, freq - 1]
        offset = fixed.ambiguity_cycles.to_numpy()[sel] - truth
        spread = fixed[sel].assign(offset=offset).groupby("epoch")["offset"].agg(lambda v: v.max() - v.min())
        assert spread.max() < DATUM_SPREAD_CYCLES, "an epoch has a wrongly fixed ambiguity"
    epochs = pre.epochs
    after = epochs[(epochs.t_rel_s > 10.0) & (epochs.n_sats >= 4)]
    assert after.fixed.mean() >= MIN_FIX_RATIO_AFTER_10S
    return pre


def test_slips_run_every_slip_found_and_sized(slips_run):
    pre = _check_run(*slips_run)
    assert len(pre.slips) == 6


def test_outage_run_recovers_without_false_slips(tmp_path_factory):
    result, meta, folder = simulated(tmp_path_factory, "outage", 12, duration_s=120.0)
    pre = _check_run(result, meta, folder)
    assert pre.slips == []
    full = meta["rover_blocked"][0]
    during = pre.epochs[(pre.epochs.t_rel_s > full["start_rel_s"] + 0.01) & (pre.epochs.t_rel_s < full["end_rel_s"] - 0.01)]
    assert during.empty  # no rover data, no epochs
    back = pre.epochs[pre.epochs.t_rel_s > full["end_rel_s"] + 2.0]
    assert back.fixed.iloc[: 20 * 5].all()  # fixed again within 2 s of the outage's end


def test_clean_drive_has_no_slips_and_fixes_the_first_epoch(paper_clean):
    result, meta, folder = paper_clean
    pre = _check_run(result, meta, folder)
    assert pre.slips == [] and bool(pre.epochs.fixed.iloc[0])


def test_measurement_table_matches_the_truth(paper_clean):
    """The corrected phases equal |s_rov - r| - |s_ref| + τ at the true baseline, to the noise."""
    import pandas as pd

    result, meta, folder = paper_clean
    # simulated without an atmosphere: nothing to correct (the ionosphere estimate would only add its noise)
    pre = preprocess(load_run(result.run_toml), PreprocessOptions(troposphere="none", ionosphere="none"))
    truth = pd.read_parquet(folder / "truth.parquet")
    m = pre.measurements[pre.measurements.fixed]
    t_truth = truth.gps_time_s.to_numpy() - meta["t0_gps_s"]
    r = np.column_stack([np.interp(m.t_rel_s, t_truth, truth[c]) for c in ("e_m", "n_m", "u_m")])
    sat_rov = m[["sat_rov_e_m", "sat_rov_n_m", "sat_rov_u_m"]].to_numpy()
    sat_ref = m[["sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m"]].to_numpy()
    residual = m.phase_m.to_numpy() - (np.linalg.norm(sat_rov - r, axis=1) - np.linalg.norm(sat_ref, axis=1))
    residual -= m.assign(r=residual).groupby(["epoch", "freq"])["r"].transform("mean").to_numpy()  # τ
    assert np.sqrt(np.mean(residual**2)) < 2.0e-3  # simulated noise ~1-2 mm (no atmosphere here)
    assert set(m.columns) >= {"los_e", "los_n", "los_u", "sigma_m", "ambiguity_cycles", "slip", "arc"}
    los = m[["los_e", "los_n", "los_u"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(los, axis=1), 1.0, atol=1e-12)


def _check_seed(scenario, seed, folder):
    """Simulate one seed into folder and assert every issue-4 property on it (in a worker process)."""
    result = simulate(scenario, seed, folder, SimulationOptions(duration_s=120.0), progress=False)
    pre = _check_run(result, json.loads((folder / "meta.json").read_text()), folder)
    if scenario == "outage":
        assert pre.slips == [], pre.slips
    return seed


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["slips", "outage"])
def test_twenty_seeds(tmp_path_factory, scenario):
    # one seed per core: the seeds are independent, and 20 of them took two minutes one after another
    seeds = range(100, 120)
    folders = [tmp_path_factory.mktemp(f"{scenario}-{seed}") for seed in seeds]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        checked = list(pool.map(_check_seed, [scenario] * len(folders), seeds, folders))
    assert checked == list(seeds)


def test_the_standard_atmospheres_zenith_delay_is_fitted_to_the_real_one(tmp_path_factory):
    """`outage` seed 1 (3 km, 300 s) under a troposphere 3.2 % off the standard one: the fitted scale
    of the elevation-difference term T_z (m(el_rov) - m(el_ref)) finds it (tropo_estimate)."""
    from phasefusion.gnss.troposphere import saastamoinen_zenith_m, standard_atmosphere

    result, meta, folder = simulated(tmp_path_factory, "outage", 1, duration_s=300.0)
    pre = preprocess(load_run(result.run_toml))
    fit = pre.facts.troposphere_fit
    air, frame = json.loads((folder / "meta.json").read_text())["atmosphere"], pre.frame
    standard = sum(saastamoinen_zenith_m(frame.lat_rad, frame.h_m, *standard_atmosphere(frame.h_m)))
    real = sum(saastamoinen_zenith_m(frame.lat_rad, frame.h_m, *standard_atmosphere(
        frame.h_m, air["relative_humidity"], air["pressure_offset_hpa"], air["temperature_offset_k"])))
    assert fit.zenith_sigma < MAX_ZENITH_SCALE_SIGMA
    assert abs(fit.zenith_scale - (real / standard - 1.0)) < Z_SCALE * fit.zenith_sigma
