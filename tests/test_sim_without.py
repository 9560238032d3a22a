"""The physics switched off one at a time: ``SimulationOptions.without`` keeps the seed's drive,
sky and every other effect, so what one effect costs is the difference of two runs. Each switch
changes exactly the files its effect reaches and leaves the others byte for byte; the accelerometer
mode is the run file's; the Monte Carlo keeps the changes in its results and tells them apart.
"""

import filecmp
import sys

import numpy as np
import pandas as pd
import pytest

from phasefusion import cli
from phasefusion.eval import montecarlo as mc
from phasefusion.gnss.preprocess import accelerometer_mode
from phasefusion.run import load_run
from phasefusion.sim.simulate import PHYSICS, SimulationOptions
from phasefusion.tables import QUANTITY_COLUMNS

from .simruns import simulated

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

SCENARIO, SEED, DURATION_S = "realistic", 4, 8.0
# which written files each effect reaches: the GNSS files, or the accelerometer's
REACHES = {"multipath": {"rover.obs", "base.obs"}, "atmosphere": {"rover.obs", "base.obs"},
           "tilt": {"accel.parquet"}, "lever-arm": {"accel.parquet"}, "sensor-errors": {"accel.parquet"}}
# the smallest change each switch makes in the file it reaches: a tilt of 1–6°/g in the
# manoeuvres' 1–3 m/s² moves the sensed force by mm/s² (g sin θ), a lever arm of 0.3–1.5 m
# by ψ̇² l ≈ 0.1 m/s² in the curve, sensor errors by 0.3 % of 3 m/s² and a 2 mm/s² drift
MIN_ACCEL_CHANGE_MPS2 = 1e-3


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    return simulated(tmp_path_factory, SCENARIO, SEED, duration_s=DURATION_S)


@pytest.mark.parametrize("effect", PHYSICS)
def test_each_switch_changes_only_the_files_its_effect_reaches(full, tmp_path_factory, effect):
    _, meta_full, folder_full = full
    _, meta, folder = simulated(tmp_path_factory, SCENARIO, SEED, duration_s=DURATION_S, without=(effect,))
    assert meta["without"] == [effect] and "without" not in meta_full
    truth, truth_full = (pd.read_parquet(f / "truth.parquet") for f in (folder, folder_full))
    for column in QUANTITY_COLUMNS:  # the same drive
        np.testing.assert_array_equal(truth[column].to_numpy(), truth_full[column].to_numpy(), err_msg=column)
    for name in ("rover.obs", "base.obs", "accel.parquet"):
        same = filecmp.cmp(folder / name, folder_full / name, shallow=False)
        assert same == (name not in REACHES[effect]), name
    if "accel.parquet" in REACHES[effect]:
        accel, accel_full = (pd.read_parquet(f / "accel.parquet") for f in (folder, folder_full))
        change = np.abs(accel[["ax_mps2", "ay_mps2"]].to_numpy() - accel_full[["ax_mps2", "ay_mps2"]].to_numpy())
        assert change.max() > MIN_ACCEL_CHANGE_MPS2
    run = tomllib.loads((folder / "run.toml").read_text())
    if effect == "lever-arm":  # the tester declares the antenna where it now is
        assert run["accelerometer"]["lever_arm_m"] == [0.0, 0.0, 0.0]
    if effect == "atmosphere":
        assert run["preprocessing"] == {"troposphere": "none", "ionosphere": "none"}


def test_the_accelerometer_mode_is_written_into_the_run_file(full, tmp_path_factory):
    simulation, _, folder = simulated(tmp_path_factory, SCENARIO, SEED, duration_s=DURATION_S,
                                      accelerometer="as-recorded")
    assert accelerometer_mode(load_run(simulation.run_toml)) == "as-recorded"
    assert accelerometer_mode(load_run(full[0].run_toml)) == "restore"
    assert filecmp.cmp(folder / "accel.parquet", full[2] / "accel.parquet", shallow=False)


def test_unknown_effects_and_modes_are_refused_by_name(tmp_path, capsys):
    with pytest.raises(ValueError, match="'suspension'"):
        SimulationOptions(without=("suspension",))
    with pytest.raises(ValueError, match="accelerometer"):
        SimulationOptions(accelerometer="levelled")
    status = cli.main(["simulate", "--scenario", SCENARIO, "--seed", "1", "--out", str(tmp_path / "r"),
                       "--without", "tilt,suspension", "--quiet"])
    assert status == 2 and "suspension" in capsys.readouterr().err and not (tmp_path / "r").exists()
    with pytest.raises(mc.PhasefusionError, match="suspension"):
        mc.simulation_changes(("suspension",))
    assert mc.simulation_changes() == {}
    assert mc.simulation_changes(("tilt", "multipath", "tilt"), "as-recorded") == {
        "without": ["multipath", "tilt"], "accelerometer": "as-recorded"}


def test_a_monte_carlo_keeps_its_changes_and_tells_them_apart(tmp_path):
    # the model scenario has no multipath: switching it off changes the label, not one figure
    changes = mc.simulation_changes(("multipath",))
    plain = mc.read_result(mc.run_seed("model", 7, 5.0, tmp_path / "a", estimators=("filter",)),
                           "model", 7, 5.0, ["filter"])
    path = mc.run_seed("model", 7, 5.0, tmp_path / "b", estimators=("filter",), simulation=changes)
    assert mc.read_result(path, "model", 7, 5.0, ["filter"]) is None  # another Monte Carlo's seed
    result = mc.read_result(path, "model", 7, 5.0, ["filter"], simulation=changes)
    assert result["simulation"] == changes and "simulation" not in plain
    assert result["estimators"]["filter"]["columns"] == plain["estimators"]["filter"]["columns"]
