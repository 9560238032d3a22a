"""Simulated runs shared by the simulator tests (each simulated once per test session)."""

import json

import numpy as np
import pandas as pd
import pytest

from phasefusion.sim.simulate import SimulationOptions, simulate


def simulated(tmp_path_factory, scenario, seed, **options):
    """Simulate into a fresh folder; returns (SimulatedRun, meta dict, folder)."""
    name = f"{scenario}-{seed}-" + "-".join(f"{k}{v}" for k, v in sorted(options.items()))
    folder = tmp_path_factory.mktemp(name)
    result = simulate(scenario, seed, folder, SimulationOptions(**options), progress=False)
    meta = json.loads((folder / "meta.json").read_text())
    return result, meta, folder


def truth_table(folder):
    return pd.read_parquet(folder / "truth.parquet")


@pytest.fixture(scope="session")
def paper_clean(tmp_path_factory):
    """A minute of the paper drive at 5 Hz, atmosphere off: geometry and noise only."""
    return simulated(tmp_path_factory, "paper", 5, duration_s=60.0, gnss_rate_hz=5.0, atmosphere=False)


@pytest.fixture(scope="session")
def slips_run(tmp_path_factory):
    return simulated(tmp_path_factory, "slips", 3, duration_s=120.0)


@pytest.fixture(scope="session")
def city_run(tmp_path_factory):
    return simulated(tmp_path_factory, "city", 11, duration_s=120.0, gnss_rate_hz=5.0)


def rover_reference_epochs(result):
    """Tags (relative s) at which both receivers observed."""
    return np.intersect1d(result.epoch_tags_rel_s["rover"], result.epoch_tags_rel_s["reference"])


@pytest.fixture(scope="session")
def realistic_preprocessed(tmp_path_factory):
    """Two minutes of the realistic drive (body physics, lever arm, multipath), preprocessed:
    (run, Preprocessed, meta dict, truth table)."""
    from phasefusion.gnss.preprocess import preprocess
    from phasefusion.run import load_run

    _, meta, folder = simulated(tmp_path_factory, "realistic", 2)
    run = load_run(folder / "run.toml")
    return run, preprocess(run), meta, truth_table(folder)


def baselines_problem(t, baseline, interval_s):
    """An EstimationProblem of GNSS epochs with fixed baselines (g, 3) and no measurement rows: what
    the standstill and turning regimes read (``EstimationProblem.standstill``, ``turning``)."""
    from phasefusion.problem import EstimationProblem, GnssEpoch

    epochs = tuple(GnssEpoch(float(tk), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), b, np.full(3, np.nan))
                   for tk, b in zip(t, baseline))
    return EstimationProblem(0.0, None, None, None, epochs, interval_s)
