"""Regression drives (eval/regression_drives.toml): each drive reaches every threshold of the file,
and the thresholds are two-sided: a σ doubled or halved fails."""

import json

import pytest

from phasefusion.eval import montecarlo, regression
from phasefusion.eval.metrics import BLOCKS, against_truth
from phasefusion.eval.regression import FORMAT_VERSION, Drive, failures, figures, load_drives, run_drive
from phasefusion.tables import SD_COLUMNS

DRIVES = load_drives()
SHORTEST = min(DRIVES, key=lambda d: d.duration_s)
FACTS = ("fix_ratio", "slips_found", "slips_injected")
COVERAGE_COLUMNS = ("e_m", "n_m", "vu_mps", "speed_kmh")  # every drive bands these, per estimator
SIGMA_SCALES = (2.0, 0.5)


@pytest.mark.regression
@pytest.mark.parametrize("drive", DRIVES, ids=[d.name for d in DRIVES])
def test_drive_reaches_its_thresholds(drive):
    problems = failures(drive, run_drive(drive))
    assert not problems, "\n".join(problems)


def test_a_missed_threshold_names_the_figure_and_the_threshold():
    drive = Drive("probe", "paper", 1, 10.0, ("filter",), max={"filter.rms.e_m": 0.001},
                  min={"fix_ratio": 0.99}, slips=True)
    values = {"filter.rms.e_m": 0.0025, "fix_ratio": 0.999, "slips_found": 5, "slips_injected": 6}
    assert failures(drive, values) == [
        "probe: filter.rms.e_m = 0.0025, threshold ≤ 0.001",
        "probe: slips_found = 5, threshold = the 6 injected",
    ]
    assert failures(drive, dict(values, **{"filter.rms.e_m": 0.0009, "slips_found": 6})) == []


def test_a_figure_above_or_below_its_band_names_the_figure_and_the_band():
    drive = Drive("probe", "paper", 1, 10.0, ("filter",),
                  band={"filter.coverage_k2.vu_mps": (0.95, 0.988), "filter.nees.position": (0.12, 0.5)})
    inside = {"filter.coverage_k2.vu_mps": 0.965, "filter.nees.position": 0.25}
    assert failures(drive, inside) == []
    assert failures(drive, {"filter.coverage_k2.vu_mps": 1.0, "filter.nees.position": 0.0625}) == [
        "probe: filter.coverage_k2.vu_mps = 1, above its band [0.95, 0.988]",
        "probe: filter.nees.position = 0.0625, below its band [0.12, 0.5]",
    ]
    assert failures(drive, {"filter.coverage_k2.vu_mps": 0.87, "filter.nees.position": 1.0}) == [
        "probe: filter.coverage_k2.vu_mps = 0.87, below its band [0.95, 0.988]",
        "probe: filter.nees.position = 1, above its band [0.12, 0.5]",
    ]
    # both ends belong to the band; a figure that is not a number is outside it
    assert failures(drive, {"filter.coverage_k2.vu_mps": 0.988, "filter.nees.position": 0.12}) == []
    assert failures(drive, dict(inside, **{"filter.nees.position": float("nan")})) == [
        "probe: filter.nees.position = nan, outside its band [0.12, 0.5]"]


def test_a_band_that_is_not_low_high_is_refused(tmp_path):
    path = tmp_path / "drives.toml"
    drive = '[[drive]]\nname = "d"\nscenario = "paper"\nseed = 1\nduration_s = 10.0\nestimators = ["filter"]\n'
    for band in ("[0.5, 0.1]", "[0.1]", '["a", "b"]'):
        path.write_text(f"version = {FORMAT_VERSION}\n{drive}band = {{ \"filter.nees.position\" = {band} }}\n",
                        encoding="utf-8")
        with pytest.raises(ValueError, match="drive d: band of filter.nees.position must be"):
            load_drives(path)
    path.write_text(f"version = 1\n{drive}", encoding="utf-8")  # a one-sided file of the old format
    with pytest.raises(ValueError, match=f"version must be {FORMAT_VERSION}"):
        load_drives(path)


def test_every_drive_has_thresholds_and_a_fixed_seed():
    assert len(DRIVES) >= 4 and len({d.name for d in DRIVES}) == len(DRIVES)
    for drive in DRIVES:
        assert drive.max and drive.min and drive.band, drive.name
        assert all(0 < v <= 1 for k, v in drive.min.items() if "coverage" in k or k == "fix_ratio"), drive.name


def test_every_coverage_and_nees_of_a_drive_is_two_sided():
    for drive in DRIVES:
        assert not [k for k in drive.min if ".coverage_k2." in k or ".nees." in k], drive.name
        for estimator in drive.estimators:
            wanted = [f"{estimator}.coverage_k2.{c}" for c in COVERAGE_COLUMNS]
            wanted += [f"{estimator}.nees.{block}" for block in BLOCKS]
            assert set(wanted) <= set(drive.band), (drive.name, sorted(set(wanted) - set(drive.band)))
        for name, (low, high) in drive.band.items():
            assert 0 < low < high, (drive.name, name)
            assert ".coverage_k2." not in name or high <= 1, (drive.name, name)


def test_the_command_prints_each_named_drives_figures_and_failures(monkeypatch, capsys):
    """``python -m phasefusion.eval.regression [drive ...]`` (run_drive itself stubbed: no drive is simulated)."""
    drive = DRIVES[0]
    values = {name: 0.5 * (low + high) for name, (low, high) in drive.band.items()}
    values.update({name: 0.5 * bound for name, bound in drive.max.items()})
    values.update({name: 1.0 for name in drive.min}, slips_found=0, slips_injected=0)
    monkeypatch.setattr(regression, "run_drive", lambda d: values if d == drive else pytest.fail(d.name))
    assert regression.main([drive.name]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == {"drive": drive.name, "figures": values, "failures": []}
    first = next(iter(drive.band))
    values[first] = drive.band[first][1] + 1.0
    assert regression.main([drive.name]) == 1
    assert json.loads(capsys.readouterr().out)["failures"] == failures(drive, values) != []
    assert regression.main(["no-such-drive"]) == 2
    assert "unknown drive no-such-drive" in capsys.readouterr().err


def _with_sigma_scaled(solution, scale):
    """The solution with every σ (the ``sd_*`` columns) multiplied by ``scale``."""
    scaled = solution.copy()
    scaled[list(SD_COLUMNS)] = scaled[list(SD_COLUMNS)] * scale
    return scaled


@pytest.mark.regression
def test_every_sigma_doubled_or_halved_fails_the_shortest_drive(monkeypatch):
    """The drive's own solutions, scored as ``run_seed`` scores them, with every σ × 2 and × 0.5."""
    estimate, solved = montecarlo.estimate, {}

    def keep(name, run, model, pre, problem):
        solved[name] = (estimate(name, run, model, pre, problem), run.truth)
        return solved[name][0]

    monkeypatch.setattr(montecarlo, "estimate", keep)
    values = run_drive(SHORTEST)
    assert sorted(solved) == sorted(SHORTEST.estimators)

    def rescored(scale):
        estimators = {name: against_truth(_with_sigma_scaled(solution, scale), truth)
                      for name, (solution, truth) in solved.items()}
        return figures({"facts": {k: values[k] for k in FACTS}, "estimators": estimators})

    assert rescored(1.0) == values  # the kept solutions are the ones the drive's figures came from
    assert failures(SHORTEST, values) == []
    nees = [name for name in SHORTEST.band if ".nees." in name]
    for scale in SIGMA_SCALES:
        problems = failures(SHORTEST, rescored(scale))
        side = "below" if scale > 1 else "above"
        assert problems, scale
        # σ × k divides every NEES mean by k²: each one leaves its band, on the side σ moved it to
        assert all(any(f": {name} = " in p and side in p for p in problems) for name in nees), (scale, problems)
