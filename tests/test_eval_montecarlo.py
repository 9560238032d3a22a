"""Monte Carlo on Dask: one result file per seed, resume, a killed worker's runs re-run, coverage and NEES
of 20 seeds inside their bands."""

import argparse
import json
import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import dask
import numpy as np
import pandas as pd
import pytest
from distributed import Client, LocalCluster
from matplotlib import image

from phasefusion.eval import montecarlo as mc
from phasefusion.eval import montecarlo_summary as mc_summary
from phasefusion.eval.metrics import against_truth
from phasefusion.kalman_baseline.solve import filter_run
from phasefusion.errors import PhasefusionError
from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run, read_model_file, write_model_file
from phasefusion.tables import QUANTITY_COLUMNS
from phasefusion.tuning import identify_run

from .simruns import simulated

RTOL_METRICS = 1e-12  # the same seed simulates byte-identical files: only JSON's float round trip remains
SMALL_SEEDS, SMALL_DURATION_S = 4, 2.0  # the resume and CLI test: about a second of work per seed
KILL_SEEDS, KILL_DURATION_S = 5, 8.0  # filter + batch, ~2 s per seed: long enough to be caught running
KILL_WAIT_S = 240.0  # give up on the killed Monte Carlo after this long (a hang is a failure)
TWENTY = 20
# The shortest runs whose statistics still mean something: model 10 s pools 200 000 samples of ~2 500
# effective ones (k=2 coverage standard error ~0.5 %, NEES bands ±5-10 %); the paper drive stands
# still for its first 10 s, so 20 s is the shortest with driving in it (to 100 km/h, then braking).
TWENTY_DURATION_S = {"model": 10.0, "paper": 20.0}
ESTIMATORS = ("filter", "batch")
# paper runs each tuned on itself, as a user runs `phasefusion tune` on a drive before `filter` or `smooth`
# (eval/models/paper.toml, one model for all, is the README's --model example)
PAPER_MODEL = Path(mc.__file__).with_name("models") / "paper.toml"
# While the paper drive moves, the filter's vertical velocity was covered 0.897 within 2σ when one α_U
# served standstill and driving alike, and its speed 0.908 with one σ_lf (measured 2026-12-20, 20 seeds);
# with the standstill's own α and σ_lf (StateModel.standstill_rw_ratio, standstill_lf_ratio) 0.946 and
# 0.944, the smoothed 0.972 and 0.939. Held here: a regime is a figure, not a band
MIN_MOVING_COVERAGE = {"vu_mps": 0.93, "speed_kmh": 0.93}


def _result_text(out, seed):
    return mc.result_path(out, seed).read_text(encoding="utf-8")


def _without_timings(result):
    return {k: v for k, v in result.items() if k not in ("timings_s", "worker")}


@pytest.fixture
def submitted(monkeypatch):
    """The keys of every task this process submits to Dask."""
    keys = []
    original = Client.submit

    def counting(self, *args, **kwargs):
        keys.append(kwargs.get("key"))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Client, "submit", counting)
    return keys


def _seeds_of(keys):
    return sorted(int(key.split("-")[1]) for key in keys)


@pytest.fixture(scope="module")
def one_seed(tmp_path_factory):
    """run_seed in this process (no Dask), with the temporary folders watched."""
    out = tmp_path_factory.mktemp("one-seed")
    scratch = tmp_path_factory.mktemp("scratch")
    saved, tempfile.tempdir = tempfile.tempdir, str(scratch)
    try:
        path = mc.run_seed("model", 7, 5.0, out, estimators=("filter",))
    finally:
        tempfile.tempdir = saved
    return path, scratch


def test_run_seed_scores_the_filter_as_an_independent_run_does(one_seed, tmp_path_factory):
    path, scratch = one_seed
    result = json.loads(path.read_text(encoding="utf-8"))
    assert path == mc.result_path(path.parents[1], 7)
    assert list(scratch.iterdir()) == []  # the simulation's folder is gone
    simulation, meta, folder = simulated(tmp_path_factory, "model", 7, duration_s=5.0)
    run = load_run(simulation.run_toml)
    pre = preprocess(run)  # its run file: no atmosphere, so neither troposphere nor ionosphere corrected
    expected = against_truth(filter_run(run, pre=pre).solution, run.truth)
    got = result["estimators"]["filter"]
    for column, figures in expected["columns"].items():
        for name, value in figures.items():
            assert got["columns"][column][name] == pytest.approx(value, rel=RTOL_METRICS, abs=0.0), (column, name)
    for block, figures in expected["nees"].items():
        assert got["nees"][block]["mean"] == pytest.approx(figures["mean"], rel=RTOL_METRICS)
    assert result["facts"]["samples"] == expected["samples"] == 5001  # 5 s at 1 kHz, both ends
    assert result["facts"]["troposphere"] == result["facts"]["ionosphere"] == "none"
    assert result["timings_s"]["total"] >= result["timings_s"]["filter"] > 0.0


@pytest.mark.parametrize("how", ["tune", "model file"])
def test_run_seed_takes_a_model_file_or_tunes_each_seed_as_the_commands_do(tmp_path_factory, how):
    """--tune: the seed's own `tune` before the estimators (kept in its result); --model: one file for all."""
    out = tmp_path_factory.mktemp(f"one-seed-{how.replace(' ', '-')}")
    # paper.toml's numbers, as a file tuned as recorded: the model scenario's DC-coupled sensor takes it so
    recorded = write_model_file(read_model_file(PAPER_MODEL), out / "recorded.toml", accelerometer="as-recorded")
    table = mc.model_table(recorded, mc.scenario_accelerometer_mode("model")) if how == "model file" else None
    result = json.loads(mc.run_seed("model", 7, 5.0, out, estimators=("filter",), model=table,
                                    tune=how == "tune").read_text(encoding="utf-8"))
    simulation, meta, folder = simulated(tmp_path_factory, "model", 7, duration_s=5.0)
    run = load_run(simulation.run_toml)
    pre = preprocess(run)
    if how == "tune":
        tuning = identify_run(run, pre)
        model = tuning.apply(run.model)
        assert result["tuned"]["alpha_m2ps5"] == pytest.approx(list(tuning.alpha_m2ps5), rel=RTOL_METRICS)
        assert result["tuned"]["lf_sigma_mps2"] == pytest.approx(tuning.lf_sigma_mps2, rel=RTOL_METRICS)
    else:
        model = read_model_file(recorded)
        assert "tuned" not in result
    expected = against_truth(filter_run(run, model, pre=pre).solution, run.truth)
    untuned = against_truth(filter_run(run, pre=pre).solution, run.truth)
    got = result["estimators"]["filter"]["columns"]
    for column in ("e_m", "ve_mps", "speed_kmh"):
        assert got[column]["median_sd"] == pytest.approx(expected["columns"][column]["median_sd"], rel=RTOL_METRICS)
        assert got[column]["median_sd"] != pytest.approx(untuned["columns"][column]["median_sd"], rel=1e-3)
    assert mc.read_result(out / "runs" / "seed-7.json", "model", 7, 5.0, ["filter"], tune=how != "tune") is None


def test_read_result_refuses_partial_corrupt_and_foreign_files(one_seed, tmp_path):
    path, _ = one_seed
    text = path.read_text(encoding="utf-8")
    args = ("model", 7, 5.0, ["filter"])
    copy = tmp_path / "seed-7.json"
    copy.write_text(text, encoding="utf-8")
    assert mc.read_result(copy, *args)["estimators"]["filter"]["samples"] == 5001
    for cut in (0, 1, len(text) // 2, len(text) - 3):  # a run killed while writing, without atomic rename
        copy.write_text(text[:cut], encoding="utf-8")
        assert mc.read_result(copy, *args) is None, cut
    copy.write_bytes(b"\xff\xfe garbage")
    assert mc.read_result(copy, *args) is None
    copy.write_text(text, encoding="utf-8")
    for other in (("paper", 7, 5.0, ["filter"]), ("model", 8, 5.0, ["filter"]), ("model", 7, 6.0, ["filter"]),
                  ("model", 7, 5.0, ["filter", "batch"])):
        assert mc.read_result(copy, *other) is None, other
    assert mc.read_result(tmp_path / "missing.json", *args) is None


def _cli_args(*argv):
    parser = argparse.ArgumentParser(prog="phasefusion")
    mc.add_montecarlo_parser(parser.add_subparsers(dest="verb"))
    return parser.parse_args(["montecarlo", *argv])


def test_resume_reruns_only_the_missing_and_the_corrupt_seeds(tmp_path, submitted, capsys):
    out = tmp_path / "mc"
    args = _cli_args("--scenario", "model", "--runs", str(SMALL_SEEDS), "--out", str(out), "--duration",
                     str(SMALL_DURATION_S), "--workers", "2", "--estimators", "filter", "--quiet")
    environment = dict(os.environ)
    assert args.handler(args) == 0
    # the LocalCluster's workers ran with one BLAS thread; this process is left with its own settings
    assert dict(os.environ) == environment
    assert f"wrote     {out / 'summary.json'}" in capsys.readouterr().out
    assert _seeds_of(submitted) == list(range(SMALL_SEEDS))
    first = {seed: json.loads(_result_text(out, seed)) for seed in range(SMALL_SEEDS)}
    summary = json.loads((out / "summary.json").read_text())
    # the CSV says what the JSON says
    table = pd.read_csv(out / "summary.csv")
    pooled = table[table.statistic == "coverage_k2_pooled"].set_index("quantity")["value"]
    for column, verdict in summary["checks"]["filter"]["coverage_k2"]["columns"].items():
        assert pooled[column] == pytest.approx(verdict["pooled"], rel=RTOL_METRICS)
    # the model scenario never stands: every sample is moving, and the CSV's moving rows are the pooled ones
    regimes = summary["checks"]["filter"]["coverage_k2"]["regimes"]
    assert regimes["standing"] == {"samples": 0, "columns": {}}
    moving = table[table.statistic == "coverage_k2_pooled_moving"].set_index("quantity")["value"]
    assert not (table.statistic == "coverage_k2_pooled_standing").any()
    for column, value in regimes["moving"]["columns"].items():
        assert moving[column] == pytest.approx(value, rel=RTOL_METRICS)
        assert value == pytest.approx(pooled[column], rel=RTOL_METRICS)
    for name in summary["plots"]:
        pixels = image.imread(out / name)
        assert pixels.shape[0] > 100 and np.std(pixels) > 0.01, name  # a drawn figure, not a blank canvas

    kept = {seed: mc.result_path(out, seed).stat().st_mtime_ns for seed in (0, 3)}
    text = _result_text(out, 1)
    mc.result_path(out, 1).write_text(text[: len(text) // 3])  # a partial file
    mc.result_path(out, 2).unlink()
    submitted.clear()
    again = mc.montecarlo("model", SMALL_SEEDS, out, duration_s=SMALL_DURATION_S, workers=2, resume=True,
                          estimators=("filter",), progress=False)
    assert _seeds_of(submitted) == [1, 2]
    assert (again["execution"]["submitted"], again["execution"]["skipped"]) == (2, 2)
    assert {seed: mc.result_path(out, seed).stat().st_mtime_ns for seed in (0, 3)} == kept
    for seed in (1, 2):  # a seed simulates the same drive again: the same figures
        assert _without_timings(json.loads(_result_text(out, seed))) == _without_timings(first[seed])
    assert again["metrics"] == summary["metrics"]

    submitted.clear()
    idle = mc.montecarlo("model", SMALL_SEEDS, out, duration_s=SMALL_DURATION_S, resume=True,
                         estimators=("filter",), progress=False)
    assert submitted == [] and idle["execution"]["scheduler"] is None  # no cluster was even started
    assert idle["metrics"] == summary["metrics"]


@pytest.mark.parametrize("kwargs, says", [
    (dict(scenario="highway"), "unknown scenario 'highway'"),
    (dict(runs=0), "runs must be a whole number ≥ 1, got 0"),
    (dict(runs=2.5), "runs must be a whole number ≥ 1, got 2.5"),
    (dict(workers=0), "workers must be a whole number ≥ 1"),
    (dict(estimators=("filter", "kalman")), "estimators kalman: choose from filter, batch, isam2"),
    (dict(duration_s=0.5), "duration 0.5 s: must lie between 1 s and 14400 s"),
    (dict(duration_s=float("nan")), "must lie between"),
    (dict(scheduler="tcp://127.0.0.1:1"), "tcp://127.0.0.1:1: no Dask scheduler reachable there within 1 s"),
    (dict(scheduler="no port"), "no port: not a Dask scheduler address"),
    (dict(model_file=PAPER_MODEL, tune=True), "give --model or --tune"),
    # the model scenario's sensor is DC-coupled, taken as recorded; paper.toml was tuned on restored samples
    (dict(model_file=PAPER_MODEL), "tuned with the accelerometer restored, but this run takes it as recorded"),
])
def test_bad_arguments_are_one_line_errors_before_anything_is_written(tmp_path, kwargs, says):
    arguments = dict(scenario="model", runs=2, duration_s=2.0, connect_timeout_s=1.0, progress=False)
    arguments.update(kwargs)
    with pytest.raises(PhasefusionError) as caught:
        mc.montecarlo(out_dir=tmp_path / "mc", **arguments)
    assert says in str(caught.value) and "\n" not in str(caught.value)
    assert not (tmp_path / "mc").exists()


def test_an_output_file_or_another_monte_carlo_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(PhasefusionError, match="exists and is not a folder"):
        mc.montecarlo("model", 1, tmp_path / "file", progress=False)
    other = tmp_path / "other"
    other.mkdir()
    (other / mc.CONFIG_FILE).write_text(json.dumps({"format": mc.CONFIG_FORMAT, "scenario": "paper",
                                                    "duration_s": 20.0, "estimators": ["filter"]}))
    with pytest.raises(PhasefusionError, match="holds another Monte Carlo") as caught:
        mc.montecarlo("model", 1, other, duration_s=20.0, estimators=("filter",), resume=True, progress=False)
    assert "\n" not in str(caught.value)


def _busy_worker(client):
    """(address, pid, keys executing) of a worker that is running a seed, or None."""
    state = client.run(lambda dask_worker: (os.getpid(), [ts.key for ts in dask_worker.state.executing]))
    for address, (pid, keys) in state.items():
        if keys:
            return address, pid, keys
    return None


@pytest.mark.timeout(3 * KILL_WAIT_S, method="thread")  # once (2026-12-14) it hung past 10 min, workers idle
def test_killing_a_worker_reruns_only_its_runs_and_leaves_finished_files_intact(tmp_path):
    out = tmp_path / "mc"
    box = {}

    def run():
        try:
            box["summary"] = mc.montecarlo("model", KILL_SEEDS, out, duration_s=KILL_DURATION_S,
                                           scheduler=cluster.scheduler_address, estimators=ESTIMATORS,
                                           progress=False)
        except BaseException as exc:  # noqa: BLE001  (reported by the main thread)
            box["error"] = exc

    with dask.config.set({"distributed.scheduler.allowed-failures": mc.ALLOWED_FAILURES}):
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
                Client(cluster) as observer:
            thread = threading.Thread(target=run)
            thread.start()
            deadline = time.monotonic() + KILL_WAIT_S
            busy, finished = None, {}
            while time.monotonic() < deadline and thread.is_alive():
                finished = {s: mc.result_path(out, s) for s in range(KILL_SEEDS) if mc.result_path(out, s).exists()}
                if len(finished) >= 2 and (busy := _busy_worker(observer)) is not None:
                    break
                time.sleep(0.05)
            assert busy is not None, "no worker was caught running a seed after two had finished"
            before = {s: (p.read_bytes(), p.stat().st_mtime_ns) for s, p in finished.items()}
            address, pid, keys = busy
            os.kill(pid, signal.SIGKILL)
            thread.join(KILL_WAIT_S)
            assert not thread.is_alive(), "the Monte Carlo did not finish after a worker was killed"
    assert "error" not in box, box.get("error")
    summary = box["summary"]
    assert (summary["completed"], summary["failed"]) == (KILL_SEEDS, {})
    for seed, (content, mtime_ns) in before.items():  # finished before the kill: neither run again nor touched
        path = mc.result_path(out, seed)
        assert (path.read_bytes(), path.stat().st_mtime_ns) == (content, mtime_ns), seed
    killed = _seeds_of(keys)
    assert killed and not set(killed) & set(before)
    for seed in killed:  # in flight on the killed worker: run again, by another process
        result = mc.read_result(mc.result_path(out, seed), "model", seed, KILL_DURATION_S, ESTIMATORS)
        assert result is not None and result["worker"]["pid"] != pid, seed
    for seed in range(KILL_SEEDS):
        assert mc.read_result(mc.result_path(out, seed), "model", seed, KILL_DURATION_S, ESTIMATORS) is not None


def _scored(stand, move, z_stand, z_move):
    """against_truth of a run standing ``stand`` samples then moving ``move``, every error z·σ (σ = 1)."""
    n = stand + move
    t = 1.0e9 + np.arange(n) / 1000.0
    truth = pd.DataFrame({"gps_time_s": t, **{c: np.zeros(n) for c in QUANTITY_COLUMNS}})
    truth["speed_kmh"] = np.r_[np.zeros(stand), np.full(move, 36.0)]
    solution = truth.copy()
    for c in truth.columns[1:]:
        solution[c] = truth[c] + np.r_[np.full(stand, z_stand), np.full(move, z_move)]
        solution[f"sd_{c}"] = 1.0
    return {"seed": n, "estimators": {"filter": against_truth(solution, truth)}}


@pytest.mark.parametrize("scenario", ["model", "paper"])
def test_a_scenarios_accelerometer_mode_is_its_run_files(tmp_path_factory, scenario):
    from phasefusion.gnss.preprocess import accelerometer_mode

    simulation, meta, folder = simulated(tmp_path_factory, scenario, 3, duration_s=2.0)
    assert mc.scenario_accelerometer_mode(scenario) == accelerometer_mode(load_run(simulation.run_toml))


def test_checks_pool_the_coverage_standing_and_moving_over_the_runs_samples():
    # run 1: 3 000 standing inside 2σ, 1 000 moving outside; run 2: 1 000 standing outside, 5 000 moving inside
    per_run = [_scored(3000, 1000, 0.5, 3.0), _scored(1000, 5000, 3.0, 0.5)]
    coverage = mc_summary.checks(per_run)["filter"]["coverage_k2"]
    regimes = coverage["regimes"]
    assert (regimes["standing"]["samples"], regimes["moving"]["samples"]) == (4000, 6000)
    for column in mc_summary.CHECKED_COLUMNS:
        assert regimes["standing"]["columns"][column] == pytest.approx(3000 / 4000, abs=1e-15)
        assert regimes["moving"]["columns"][column] == pytest.approx(5000 / 6000, abs=1e-15)
        assert coverage["columns"][column]["pooled"] == pytest.approx(8000 / 10000, abs=1e-15)
    older = [{**r, "estimators": {"filter": {k: v for k, v in r["estimators"]["filter"].items() if k != "regimes"}}}
             for r in per_run[:1]] + per_run[1:]  # a result scored before regimes were recorded is left out
    regimes = mc_summary.checks(older)["filter"]["coverage_k2"]["regimes"]
    assert (regimes["standing"]["samples"], regimes["standing"]["columns"]["e_m"]) == (1000, 0.0)


@pytest.fixture(scope="module", params=sorted(TWENTY_DURATION_S))
def twenty(request, tmp_path_factory):
    """20 seeds of a scenario on a LocalCluster of 2 workers, then the same call with resume."""
    scenario = request.param
    out = tmp_path_factory.mktemp(f"montecarlo-{scenario}")
    call = dict(duration_s=TWENTY_DURATION_S[scenario], workers=2, estimators=ESTIMATORS, progress=False,
                tune=scenario == "paper")
    summary = mc.montecarlo(scenario, TWENTY, out, **call)
    mtimes = {s: mc.result_path(out, s).stat().st_mtime_ns for s in range(TWENTY)}
    with pytest.MonkeyPatch.context() as patch:
        keys = []
        original = Client.submit
        patch.setattr(Client, "submit", lambda self, *a, **k: keys.append(k.get("key")) or original(self, *a, **k))
        resumed = mc.montecarlo(scenario, TWENTY, out, resume=True, **call)
    return scenario, out, summary, mtimes, resumed, keys


@pytest.mark.slow
def test_twenty_seeds_resume_does_no_work(twenty):
    scenario, out, summary, mtimes, resumed, keys = twenty
    assert summary["completed"] == TWENTY and summary["failed"] == {}
    assert keys == [] and resumed["execution"]["submitted"] == 0 and resumed["execution"]["skipped"] == TWENTY
    assert {s: mc.result_path(out, s).stat().st_mtime_ns for s in range(TWENTY)} == mtimes
    assert resumed["metrics"] == summary["metrics"] and resumed["checks"] == summary["checks"]
    assert json.loads((out / "summary.json").read_text())["checks"] == summary["checks"]
    if scenario == "paper":  # each seed tuned on itself: its own parameters are in its result
        tuned = [json.loads(mc.result_path(out, s).read_text())["tuned"] for s in range(TWENTY)]
        assert len({t["alpha_m2ps5"][2] for t in tuned}) == TWENTY
        assert all(0.0 < t["lf_sigma_mps2"] < 0.01 for t in tuned)
        # every run stands for its first 10 s: the vertical's standstill α is its own, far below the
        # driving's; the horizontal's smoothed velocity there was several times its σ (mean v² over
        # mean σ² 5.8-17.5), and the check raised that ratio (phasefusion.standstill_check)
        assert all(0.4 < t["standing_share"] < 0.7 and t["standstill_rw_ratio"][2] < 0.01 for t in tuned)
        horizontal = [t["standstill_checks"][0] for t in tuned]
        assert all(c["raised"] and c["q"] < c["start_q"] for c in horizontal)
        assert all(0.0 < t["standstill_lf_ratio"] < 1.0 for t in tuned)  # the restoration errs less standing
        for name in ESTIMATORS:
            moving = summary["checks"][name]["coverage_k2"]["regimes"]["moving"]["columns"]
            assert all(moving[column] >= least for column, least in MIN_MOVING_COVERAGE.items()), (name, moving)


def _verdict(twenty, estimator, check):
    scenario, out, summary, *_ = twenty
    written = json.loads((out / "summary.json").read_text())
    return written["checks"][estimator][check]


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_twenty_seeds_k2_coverage_inside_95_plus_minus_2_percent(twenty, estimator):
    verdict = _verdict(twenty, estimator, "coverage_k2")
    pooled = {column: c["pooled"] for column, c in verdict["columns"].items()}
    assert all(mc.COVERAGE_BAND[0] <= p <= mc.COVERAGE_BAND[1] for p in pooled.values()), pooled
    assert verdict["pass"] is True


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_twenty_seeds_nees_inside_its_chi2_band(twenty, estimator):
    verdict = _verdict(twenty, estimator, "nees")
    for block, b in verdict["blocks"].items():
        assert b["lower"] <= b["mean"] <= b["upper"], (block, b)
        assert b["upper"] - b["lower"] < 0.5 * 3.0, (block, b)  # a band narrow enough to mean something
    assert verdict["pass"] is True
