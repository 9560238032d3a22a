"""The smoother on a run: the interval graph's batch and iSAM2 answers equal the filter's RTS pass at
every 1 kHz sample (and at every epoch of a GNSS-only run), and `phasefusion smooth` writes the solution."""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from phasefusion.kalman_baseline.filter import forward_filter
from phasefusion.problem import estimation_problem
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion import cli
from phasefusion.smoother.solve import smooth_run

from .test_kalman_filter import short_drive  # noqa: F401  (fixture)

ATOL_POS_M = 1e-6  # batch iterates the GNSS model to convergence, RTS stays on the EKF's points
ATOL_SD_M = 1e-8
COLUMNS = ["e_m", "n_m", "u_m"]


@pytest.fixture(scope="module")
def solutions(short_drive):  # noqa: F811
    run, pre, inputs, folder = short_drive
    rts = filter_run(run, pre=pre, smooth_rts=True).solution
    batch = smooth_run(run, pre=pre).solution
    return run, rts, batch, folder


def test_batch_smoother_equals_the_rts_pass_at_every_sample(solutions):
    run, rts, batch, folder = solutions
    assert len(batch) == len(rts)
    assert np.abs(batch[COLUMNS].to_numpy() - rts[COLUMNS].to_numpy()).max() < ATOL_POS_M
    sd = [f"sd_{c}" for c in COLUMNS]
    assert np.abs(batch[sd].to_numpy() - rts[sd].to_numpy()).max() < ATOL_SD_M


def test_smoother_is_more_certain_than_the_filter(solutions, short_drive):  # noqa: F811
    run, rts, batch, folder = solutions
    filtered = filter_run(run, pre=short_drive[1]).solution
    assert np.all(batch.sd_speed_kmh.to_numpy() <= filtered.sd_speed_kmh.to_numpy() + 1e-12)
    assert batch.sd_speed_kmh.median() < 0.5 * filtered.sd_speed_kmh.median()


def test_smooth_command_with_isam2(short_drive, tmp_path, capsys, solutions):  # noqa: F811
    run, rts, batch, folder = solutions
    out = tmp_path / "smoothed.parquet"
    assert cli.main(["smooth", str(run.path), "--solver", "isam2", "--out", str(out), "--quiet"]) == 0
    assert "expanded uncertainty (k=2)" in capsys.readouterr().out
    isam2 = pd.read_parquet(out)
    assert np.abs(isam2[COLUMNS].to_numpy() - batch[COLUMNS].to_numpy()).max() < ATOL_POS_M


def test_gnss_only_run_equals_the_rts_pass_at_every_epoch(short_drive):  # noqa: F811
    """Without the accelerometer file the same graph has empty intervals (the process model across
    each 50 ms gap) and the solution lies at the GNSS epochs; it is the plain filter's RTS pass."""
    run, pre, inputs, folder = short_drive
    gnss_only = dataclasses.replace(run, accel=None)
    smoothed = smooth_run(gnss_only, pre=pre).solution
    forward = forward_filter(run.model, estimation_problem(gnss_only, pre), keep_steps=True)
    xs, Ps = rts_smooth(forward)
    assert len(smoothed) == len(inputs.gnss) == xs.shape[0] > 500
    np.testing.assert_array_equal(smoothed.gps_time_s.to_numpy(), pre.t0_s + forward.t_rel_s)
    assert np.abs(smoothed[COLUMNS].to_numpy() - xs[:, :3]).max() < ATOL_POS_M
    # and the position σ of both carry what the atmosphere fits leave uncertain (a consider term)
    sd_rts = np.sqrt(np.einsum("kii->ki", Ps[:, :3, :3]) + pre.consider_variance_m2(forward.t_rel_s))
    assert np.abs(smoothed[[f"sd_{c}" for c in COLUMNS]].to_numpy() - sd_rts).max() < ATOL_SD_M
