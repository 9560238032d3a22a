"""Real receivers: the 2005 GEONET pair 3040 → 0759 (30 s, 3.3 km), against RTKLIB's answers."""

import dataclasses
import json

import numpy as np
import pytest

from phasefusion import cli
from phasefusion.frames import LocalFrame
from phasefusion.gnss.preprocess import PreprocessOptions, preprocess
from phasefusion.gnss.rinex_nav import read_navigation
from phasefusion.gnss.rinex_obs import read_observations
from phasefusion.gnss.spp import code_solution
from phasefusion.run import load_run

RTKLIB_STATIC_0759_ECEF_M = np.array([-3976219.1871, 3382371.6037, 3652511.1415])  # shared data README
MAX_CODE_ERROR_M = 5.0
BASELINE_TOLERANCE_M = 0.02
# RTKLIB's own kinematic run (-p 2 -f 2 -m 15) solves 115 of the 120 epochs and puts 97.4 % of them
# within 2 cm of its static answer; ours, with the same mask, 97.4 % of those same epochs. The other
# 5-6 epochs have only five satellites above 15°: our baseline there is honest (σ_up 10-17 cm, the
# error inside 3σ) but not within 2 cm, so the share counts the epochs whose own 3-D σ is ≤ 2 cm.
MIN_SHARE_WITHIN = 0.95
MAX_HORIZONTAL_OFFSET_M = 1.5e-3
MAX_VERTICAL_OFFSET_M = 3e-3
MIN_FIX_RATIO = 0.98
# RTKLIB's float iono-free static run (pos1-ionoopt=dual-freq, RTKLIB 2.4.3 b34 from Debian) moves
# its answer by (-10, +18, -21) mm ENU, σ (19, 30, 10) mm in ECEF; our thin-shell fit moves ours
# by (-1.0, +2.5) mm horizontally (15° mask): the same direction, within RTKLIB's float σ. (The
# phase alone put V0 at 24 TECU with a 2.4 mm/km northward gradient and moved it (-3.4, +8.4) mm;
# with the reference's geometry-free code as the prior, 8.9 ± 0.9 TECU and 0.4 mm/km: the phase of
# 120 epochs could not tell V0 from its drift.)
IONO_SHIFT_HORIZONTAL_M = (-0.0010, 0.0025)
ATOL_IONO_SHIFT_M = 1e-3


@pytest.fixture(scope="module")
def run(real_run_dir):
    return load_run(real_run_dir / "run.toml")


def test_code_solution_within_5_m_at_every_epoch(run):
    nav = read_navigation(run.navigation)
    rover = read_observations(run.rover_obs)
    record = nav.ephemeris.select(rover.prn, rover.t0_s + rover.epoch_rel_s[rover.epoch])
    solution = code_solution(rover.epoch, rover.code_m, rover.epoch_rel_s, rover.t0_s, nav.ephemeris, record,
                             (0.3, 0.3), 10.0, rover.header.approx_position_ecef_m,
                             klobuchar=(nav.klobuchar_alpha, nav.klobuchar_beta))
    assert solution.valid.all()
    error = np.linalg.norm(solution.position_ecef_m - RTKLIB_STATIC_0759_ECEF_M, axis=1)
    assert error.max() < MAX_CODE_ERROR_M
    assert np.linalg.norm(np.mean(solution.position_ecef_m, axis=0) - RTKLIB_STATIC_0759_ECEF_M) < 2.5


def test_epoch_wise_fixed_baseline_against_rtklib_static(run):
    run15 = dataclasses.replace(run, model=run.model.replace(elevation_mask_deg=15.0))  # RTKLIB's -m 15
    pre = preprocess(run15, PreprocessOptions(ionosphere="none"))  # like with like: RTKLIB -p 3 has none
    frame = LocalFrame(run.reference_ecef_m)
    expected = frame.enu_from_ecef(RTKLIB_STATIC_0759_ECEF_M)
    error_enu = pre.epochs[["e_m", "n_m", "u_m"]].to_numpy() - expected
    error = np.linalg.norm(error_enu, axis=1)
    sigma = pre.epochs[["sd_e_m", "sd_n_m", "sd_u_m"]].to_numpy()
    precise = np.linalg.norm(sigma, axis=1) <= BASELINE_TOLERANCE_M
    assert pre.facts.fix_ratio >= MIN_FIX_RATIO
    assert precise.mean() >= 0.9
    assert np.mean(error[precise] < BASELINE_TOLERANCE_M) >= MIN_SHARE_WITHIN
    assert np.all(np.abs(error_enu[~precise]) <= 3 * sigma[~precise])  # the weak epochs say so
    mean = np.mean(error_enu[precise], axis=0)
    # no horizontal offset (it was 4.4 mm north before the elevation-difference term of Δl); up
    # keeps ~2 mm, from RTKLIB's own a-priori height and χ0 (wet part) differences
    assert np.abs(mean[:2]).max() < MAX_HORIZONTAL_OFFSET_M and abs(mean[2]) < MAX_VERTICAL_OFFSET_M
    # the receivers' millisecond time tags were found (the files tag 00:59:30.005 and 00:59:29.996)
    offsets = pre.facts.time_tag_offsets_ms
    assert offsets["rover"][1] == pytest.approx(4.73, abs=0.05)
    assert offsets["reference"][0] == pytest.approx(-4.06, abs=0.05)


def test_qc_json_keys(run, capsys, tmp_path):
    assert cli.main(["qc", str(run.path), "--json", "--plots", str(tmp_path)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["epochs"] == 120 and len(report["satellites"]) == 11
    assert all(set(s) == {"gps_time_s", "sat", "l1_cycles", "l2_cycles"} for s in report["slips"])
    assert report["fix_ratio"] >= MIN_FIX_RATIO
    for name in ("skyplot.png", "residuals.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ionosphere_fit_moves_the_baseline_as_rtklib_iono_free_does(run):
    """The thin shell fitted to the fixed L1 - L2 and the reference's code moves the mean baseline north-west."""
    run15 = dataclasses.replace(run, model=run.model.replace(elevation_mask_deg=15.0))
    means = []
    for iono in ("none", "geometry-free"):
        pre = preprocess(run15, PreprocessOptions(ionosphere=iono))
        means.append(pre.epochs.loc[pre.epochs.fixed, ["e_m", "n_m"]].mean().to_numpy())
    np.testing.assert_allclose(means[1] - means[0], IONO_SHIFT_HORIZONTAL_M, atol=ATOL_IONO_SHIFT_M)


# GNSS-only tune on the static pair (issue 17): the velocity σ after tune against the RMS of the
# velocity itself (truth 0), per axis over the epochs after the first two minutes. Measured: filter
# 1.24-1.30, RTS 0.84-1.11 (the RTS's is matched to its own errors by the standstill check, S1;
# the filter's is not); untuned, 1.6e4-4e5.
VELOCITY_SD_OVER_RMS = (0.7, 1.5)
SETTLED_S = 120.0


def test_gnss_only_tune_gives_a_static_rover_velocity_sigma_of_its_real_size(run, tmp_path, capsys):
    from phasefusion.kalman_baseline.solve import filter_run
    from phasefusion.run import read_model_file

    model_path = tmp_path / "model.toml"
    assert cli.main(["tune", str(run.path), "--out", str(model_path)]) == 0
    out = capsys.readouterr().out
    assert "E, N by likelihood too (no accelerometer)" in out and "lowered" in out
    model = read_model_file(model_path)
    assert model.accel_sigma_mps2 == run.model.accel_sigma_mps2 and model.lf_sigma_mps2 == run.model.lf_sigma_mps2
    pre = preprocess(run)
    for smooth_rts in (False, True):
        table = filter_run(run, model, smooth_rts=smooth_rts, pre=pre).solution
        settled = table[table.gps_time_s > table.gps_time_s.iloc[0] + SETTLED_S]
        for axis in ("ve_mps", "vn_mps", "vu_mps"):
            ratio = np.median(settled[f"sd_{axis}"]) / np.sqrt(np.mean(settled[axis] ** 2))
            assert VELOCITY_SD_OVER_RMS[0] <= ratio <= VELOCITY_SD_OVER_RMS[1], (smooth_rts, axis, ratio)
