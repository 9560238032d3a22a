"""`phasefusion compare` end to end on a short simulated drive: metrics.json and metrics.csv against an
independent computation from the solution files, the report's tables and embedded figures, bad input."""

import base64
import contextlib
import io
import json
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from matplotlib import image

from phasefusion.eval.metrics import STANDING_SPEED_KMH
from phasefusion.eval.report import UNITS
from phasefusion import cli

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from .simruns import simulated

DURATION_S = 20.0  # a short drive with slips: every figure has something to show, the suite stays fast
ESTIMATORS = ("filter", "batch", "isam2")
COLUMNS = ("e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps", "ae_mps2", "an_mps2", "au_mps2", "speed_kmh")
RTOL_METRIC = 1e-12  # the same float64 numbers through two codes: only the order of summation differs
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = ("fig2_position_speed.png", "fig3_speed_uncertainty.png", "error_over_sigma.png", "slips_fixes.png",
           "structure_function.png", "skyplot.png", "residuals.png")


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """A 20 s `slips` drive, compared once with all three estimators (their solutions saved)."""
    result, meta, folder = simulated(tmp_path_factory, "slips", 3, duration_s=DURATION_S)
    out = tmp_path_factory.mktemp("compare")
    status, stdout, stderr = _main(["compare", str(result.run_toml), "--out", str(out), "--save-solutions", "--quiet"])
    return result.run_toml, folder, out, status, stdout, stderr


def _independent(solution: pd.DataFrame, truth: pd.DataFrame, regime: str | None = None) -> dict:
    """RMS, k=2 coverage and median σ per column, written here without eval.metrics; with a regime,
    over the samples whose true speed is below (standing) or from (moving) STANDING_SPEED_KMH."""
    t = truth.gps_time_s.to_numpy()
    at = solution.gps_time_s.to_numpy()
    keep = np.ones(at.size, bool)
    if regime is not None:
        keep = (np.interp(at, t, truth.speed_kmh.to_numpy()) < STANDING_SPEED_KMH) == (regime == "standing")
    figures = {}
    for c in COLUMNS:
        error = (solution[c].to_numpy() - np.interp(at, t, truth[c].to_numpy()))[keep]
        sd = solution[f"sd_{c}"].to_numpy()[keep]
        figures[c] = {"rms": np.sqrt(np.mean(error**2)), "coverage_k2": np.mean(np.abs(error) <= 2 * sd),
                      "median_sd": np.median(sd)}
    return figures


def test_compare_writes_every_file_and_prints_the_headline(compared):
    run_toml, folder, out, status, stdout, stderr = compared
    assert status == 0, stderr
    metrics = json.loads((out / "metrics.json").read_text())
    expected = {"metrics.json", "metrics.csv", "report.html", *FIGURES, *(f"solution_{e}.parquet" for e in ESTIMATORS)}
    assert set(metrics["outputs"]) == expected
    assert expected <= {p.name for p in out.iterdir()}
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]  # atomic writes leave nothing behind
    for name in ESTIMATORS:
        u95 = metrics["estimators"][name]["u95_speed_kmh"]
        assert f"{name:<8} RMS e" in stdout and f"U95(speed) ±{u95:.3f} km/h" in stdout
    assert metrics["run"]["slips"] == 6 and metrics["run"]["truth"] is True  # the scenario's six slips


def test_metrics_json_and_csv_equal_an_independent_computation(compared):
    run_toml, folder, out, status, stdout, stderr = compared
    metrics = json.loads((out / "metrics.json").read_text())
    table = pd.read_csv(out / "metrics.csv")
    truth = pd.read_parquet(folder / "truth.parquet")
    assert len(table) == len(ESTIMATORS) * len(COLUMNS)
    for name in ESTIMATORS:
        solution = pd.read_parquet(out / f"solution_{name}.parquet")
        assert metrics["estimators"][name]["samples"] == len(solution) == DURATION_S * 1000 + 1
        for c, want in _independent(solution, truth).items():
            got = metrics["estimators"][name]["columns"][c]
            row = table[(table.estimator == name) & (table.column == c)].iloc[0]
            for key, value in want.items():
                assert got[key] == pytest.approx(value, rel=RTOL_METRIC, abs=1e-15), (name, c, key)
                assert row[key] == pytest.approx(value, rel=RTOL_METRIC, abs=1e-15), (name, c, key)
        for regime in ("standing", "moving"):  # the drive starts from rest: both hold samples
            got = metrics["estimators"][name]["regimes"][regime]
            assert got["samples"] > 1000, (name, regime)
            for c, want in _independent(solution, truth, regime).items():
                for key, value in want.items():
                    assert got["columns"][c][key] == pytest.approx(value, rel=RTOL_METRIC, abs=1e-15), (name, c, key)
    # the smoother knows more than the filter: its σ of speed is smaller at the median
    sd = {n: metrics["estimators"][n]["columns"]["speed_kmh"]["median_sd"] for n in ESTIMATORS}
    assert sd["batch"] < sd["filter"] and sd["isam2"] < sd["filter"]


VOID_ELEMENTS = {"meta", "img", "br", "hr", "link"}  # HTML elements without an end tag


class _Page(HTMLParser):
    """Tables (by id, rows of cell texts), image sources, and a check that elements nest."""

    def __init__(self):
        super().__init__()
        self.images, self.tables, self.open, self.cells = [], {}, [], {}
        self._table = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
        if tag == "table":
            self._table = attrs.get("id")
            self.tables[self._table] = []
        if tag == "tr" and self._table:
            self.tables[self._table].append([])
        if tag not in VOID_ELEMENTS:
            self.open.append(tag)

    def handle_endtag(self, tag):
        assert self.open and self.open[-1] == tag, (self.open[-3:], tag)  # well nested
        self.open.pop()
        if tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._table and self.open and self.open[-1] in ("td", "th"):
            self.tables[self._table][-1].append(data)


def test_report_has_the_coverage_table_and_every_figure_embedded_as_png(compared):
    run_toml, folder, out, status, stdout, stderr = compared
    text = (out / "report.html").read_text(encoding="utf-8")
    page = _Page()
    page.feed(text)
    page.close()
    assert text.startswith("<!DOCTYPE html>") and page.open == []
    assert "http://" not in text and "https://" not in text  # nothing to fetch: opens offline
    metrics = json.loads((out / "metrics.json").read_text())
    header, *rows = page.tables["coverage"]
    assert header == ["quantity", *ESTIMATORS] and len(rows) == len(COLUMNS)
    east = rows[0]
    figures = [metrics["estimators"][n]["columns"]["e_m"] for n in ESTIMATORS]
    assert east == ["east"] + [f"{100 * f['coverage_k2']:.1f} % [{100 * f['coverage_k2_band'][0]:.0f}–"
                               f"{100 * f['coverage_k2_band'][1]:.0f}]" for f in figures]
    assert {"rms", "nees", "u95", "differences"} <= set(page.tables)
    # per regime: the drive starts from rest, so standing and moving hold samples; each cell is metrics.json's
    header, *rows = page.tables["coverage-regimes"]
    assert header == ["estimator", "regime", "samples"] + [UNITS[c][0] for c in COLUMNS]
    expected = [[n, regime, str(figures["samples"])]
                + [f"{100 * figures['columns'][c]['coverage_k2']:.1f} %" for c in COLUMNS]
                for n in ESTIMATORS for regime, figures in metrics["estimators"][n]["regimes"].items()
                if figures["samples"]]
    assert rows == expected and {r[1] for r in rows} >= {"standing", "moving"}
    assert len(page.images) == len(FIGURES)
    prefix = "data:image/png;base64,"
    for src, name in zip(page.images, FIGURES):
        assert src.startswith(prefix)
        data = base64.b64decode(src[len(prefix):], validate=True)
        assert data[:8] == PNG_SIGNATURE
        assert data == (out / name).read_bytes()  # the figure written beside the report, in order
        pixels = image.imread(io.BytesIO(data), format="png")
        assert pixels.ndim == 3 and min(pixels.shape[:2]) > 200 and np.ptp(pixels) > 0.5  # a drawn figure


def test_given_solution_files_give_the_same_metrics(compared, tmp_path):
    run_toml, folder, out, status, stdout, stderr = compared
    given = [f"{e}={out / f'solution_{e}.parquet'}" for e in ESTIMATORS]
    again = tmp_path / "again"
    status, stdout, stderr = _main(["compare", str(run_toml), "--out", str(again), "--solutions", *given, "--quiet"])
    assert status == 0, stderr
    first = json.loads((out / "metrics.json").read_text())["estimators"]
    second = json.loads((again / "metrics.json").read_text())["estimators"]
    assert second == first  # parquet keeps float64 exactly: the very same numbers


def test_without_truth_the_estimators_are_compared_with_each_other(compared, tmp_path):
    run_toml, folder, out, *_ = compared
    doc = tomllib.loads(Path(run_toml).read_text())
    del doc["truth"]
    no_truth = Path(run_toml).with_name("no_truth.toml")  # beside the run: its paths are relative to it
    no_truth.write_text(tomli_w.dumps(doc))
    given = [f"{e}={out / f'solution_{e}.parquet'}" for e in ("filter", "batch")]
    status, stdout, stderr = _main(["compare", str(no_truth), "--out", str(tmp_path), "--solutions", *given, "--quiet"])
    assert status == 0, stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    with_truth = json.loads((out / "metrics.json").read_text())["estimators"]
    assert metrics["truth"] is False and "error_over_sigma.png" not in metrics["outputs"]
    for name in ("filter", "batch"):
        for c in COLUMNS:
            got = metrics["estimators"][name]["columns"][c]
            assert got["rms"] is None and got["coverage_k2"] is None
            assert got["median_sd"] == with_truth[name]["columns"][c]["median_sd"]
    f, b = (pd.read_parquet(out / f"solution_{e}.parquet") for e in ("filter", "batch"))
    pair = metrics["comparison"]["differences"]["filter-batch"]["columns"]
    for c in COLUMNS:
        d = f[c].to_numpy() - b[c].to_numpy()  # the same sample times
        assert pair[c]["rms"] == pytest.approx(np.sqrt(np.mean(d**2)), rel=RTOL_METRIC)
        z = d / np.hypot(f[f"sd_{c}"].to_numpy(), b[f"sd_{c}"].to_numpy())
        assert pair[c]["max_over_combined_sd"] == pytest.approx(np.max(np.abs(z)), rel=RTOL_METRIC)
    page = _Page()
    page.feed((tmp_path / "report.html").read_text(encoding="utf-8"))
    assert "coverage" not in page.tables and "differences" in page.tables
    assert len(page.images) == len(FIGURES) - 1  # no error/σ histograms without truth


def test_missing_run_file_is_one_line_and_exit_2(tmp_path):
    missing = tmp_path / "nowhere" / "run.toml"
    status, stdout, stderr = _main(["compare", str(missing), "--out", str(tmp_path / "out")])
    assert status == 2
    assert stderr == f"phasefusion: error: {missing}: file not found\n"
    assert not (tmp_path / "out").exists()


def test_bad_solution_arguments_are_one_line_and_exit_2(compared, tmp_path):
    run_toml, folder, out, *_ = compared
    def compare(*solutions):
        return _main(["compare", str(run_toml), "--out", str(tmp_path / "out"), "--solutions", *solutions, "--quiet"])

    status, _, stderr = compare("filter")
    assert status == 2 and stderr.count("\n") == 1 and "NAME=FILE" in stderr
    missing = tmp_path / "gone.parquet"
    assert compare(f"filter={missing}") == (2, "", f"phasefusion: error: {missing}: file not found\n")
    shifted = pd.read_parquet(out / "solution_filter.parquet")
    shifted["gps_time_s"] += 5.0  # reaches 5 s past the truth
    path = tmp_path / "shifted.parquet"
    shifted.to_parquet(path)
    status, _, stderr = compare(f"filter={path}")
    assert status == 2 and stderr.count("\n") == 1
    assert stderr.startswith(f"phasefusion: error: {path}: 5000 solution samples lie outside the truth")
