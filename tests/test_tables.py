"""Solution and truth tables: columns, σ of speed, atomic writes, validation."""

import numpy as np
import pandas as pd
import pytest

from phasefusion.errors import PhasefusionError
from phasefusion.rules import HONEST_COVERAGE
from phasefusion.tables import (
    SOLUTION_COLUMNS, SPEED_CROSS_GAIN, TRUTH_COLUMNS, horizontal_speed, read_table, solution_table, write_table,
)

RTOL_SPEED_SD_MC = 0.03  # Monte Carlo of 200 000 draws: σ of a σ estimate is 0.16 %, bias at 2 m/s small
COVERAGE_TOL_STANDSTILL = 0.006  # 100 000 draws: binomial σ of a coverage 0.0007; measured 0.948–0.955
MAX_COVERAGE_NEAR_STANDSTILL = 0.98  # the upper bound; measured 0.976–0.978 at 1 and 3 σ


def _solution(rng, n=500):
    t = 1.4e9 + np.arange(n) * 1e-3
    x = rng.normal(size=(n, 12))
    A = rng.normal(size=(n, 12, 12)) * 0.01
    P = A @ np.transpose(A, (0, 2, 1)) + 1e-6 * np.eye(12)
    status = np.array(["init", "float", "fixed", "coast"])[rng.integers(0, 4, n)]
    return t, x, P, status


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_solution_roundtrip(tmp_path, suffix):
    rng = np.random.default_rng(0)
    t, x, P, status = _solution(rng)
    table = solution_table(t, x, P, status)
    assert tuple(table.columns) == SOLUTION_COLUMNS
    path = write_table(table, tmp_path / f"sol{suffix}")
    back = read_table(path)
    numeric = [c for c in SOLUTION_COLUMNS if c != "status"]
    np.testing.assert_array_equal(back[numeric].to_numpy(), table[numeric].to_numpy())  # bit-exact
    assert list(back["status"].astype(str)) == list(status)
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind
    np.testing.assert_allclose(table["sd_e_m"], np.sqrt(P[:, 0, 0]), rtol=1e-15)
    np.testing.assert_allclose(table["speed_kmh"], 3.6 * np.hypot(x[:, 3], x[:, 4]), rtol=1e-15)


def test_speed_sigma_matches_monte_carlo():
    rng = np.random.default_rng(1)
    v = np.array([[1.6, -1.2, 0.3]])  # 2 m/s, far above its σ: linearisation is accurate
    L = np.array([[0.05, 0, 0], [0.02, 0.03, 0], [0, 0, 0.1]])
    P = (L @ L.T)[None]
    _, sd = horizontal_speed(v, P)
    draws = v + rng.normal(size=(200_000, 3)) @ L.T
    assert sd[0] == pytest.approx(np.hypot(draws[:, 0], draws[:, 1]).std(), rel=RTOL_SPEED_SD_MC)
    λ = np.linalg.eigvalsh(P[0, :2, :2])
    _, sd_still = horizontal_speed(np.zeros((1, 3)), P)  # exactly still: u along the minor axis
    assert sd_still[0] == pytest.approx(np.sqrt(λ[0] + SPEED_CROSS_GAIN * λ[1]), rel=1e-14)


@pytest.mark.parametrize("L", [np.eye(3), np.array([[1.3, 0, 0], [0.4, 0.6, 0], [0, 0, 1.0]])])
def test_speed_sigma_covers_a_standstill_and_fades_to_the_linearisation(L):
    """|v̂| at a true standstill is Rayleigh: σ along the motion alone covered 0.864 within 2σ."""
    rng = np.random.default_rng(7)
    n = 100_000
    P = np.broadcast_to(L @ L.T, (n, 3, 3))
    coverage = {}
    for s in (0.0, 1.0, 3.0, 40.0):  # true speed, in units of the velocity's σ
        v = np.array([s, 0.0, 0.0]) + rng.standard_normal((n, 3)) @ L.T
        speed, sd = horizontal_speed(v, P)
        coverage[s] = np.mean(np.abs(speed - s) <= 2 * sd)
    assert coverage[0.0] == pytest.approx(HONEST_COVERAGE, abs=COVERAGE_TOL_STANDSTILL)
    assert max(coverage[1.0], coverage[3.0]) <= MAX_COVERAGE_NEAR_STANDSTILL
    assert coverage[40.0] == pytest.approx(HONEST_COVERAGE, abs=COVERAGE_TOL_STANDSTILL)


def test_failed_write_leaves_nothing(tmp_path):
    rng = np.random.default_rng(2)
    table = solution_table(*_solution(rng))
    table.loc[3, "e_m"] = np.nan
    with pytest.raises(PhasefusionError, match="column e_m"):
        write_table(table, tmp_path / "sol.parquet")
    assert list(tmp_path.iterdir()) == []


def test_existing_file_survives_a_failed_write(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    table = solution_table(*_solution(rng))
    path = write_table(table, tmp_path / "sol.parquet")
    before = path.read_bytes()

    def broken(self, *args, **kwargs):
        with open(args[0], "wb") as handle:
            handle.write(b"PAR1 half")
        raise OSError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", broken)
    with pytest.raises(OSError):
        write_table(table, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["sol.parquet"]


def test_validation_errors(tmp_path):
    rng = np.random.default_rng(4)
    table = solution_table(*_solution(rng))
    with pytest.raises(PhasefusionError, match="lacks columns sd_speed_kmh"):
        write_table(table.drop(columns="sd_speed_kmh"), tmp_path / "a.csv")
    bad = table.copy()
    bad.loc[10, "gps_time_s"] = bad.loc[9, "gps_time_s"]
    with pytest.raises(PhasefusionError, match="not strictly increasing at row 11"):
        write_table(bad, tmp_path / "b.csv")
    bad = table.copy()
    bad["sd_u_m"] = -1.0
    with pytest.raises(PhasefusionError, match="negative standard deviation"):
        write_table(bad, tmp_path / "c.csv")
    with pytest.raises(PhasefusionError, match="unknown table format"):
        write_table(table, tmp_path / "d.xlsx")
    (tmp_path / "e.parquet").write_bytes(b"not parquet")
    with pytest.raises(PhasefusionError, match="unreadable parquet file"):
        read_table(tmp_path / "e.parquet")
    truth = table[list(TRUTH_COLUMNS)]
    write_table(truth, tmp_path / "truth.csv", kind="truth")
    assert read_table(tmp_path / "truth.csv", kind="truth").shape == (len(table), len(TRUTH_COLUMNS))
    with pytest.raises(PhasefusionError, match="lacks columns sd_e_m"):
        read_table(tmp_path / "truth.csv", kind="solution")
