"""``phasefusion demo``: a simulated drive, tuned and compared, for a first look at what the tool does.

The bundled drive is the simulator's ``paper`` scenario (the paper's test: to ~100 km/h, lane
changes, hard braking at an exit), one minute of it with a fixed seed, so every machine makes the
same files. ``tune`` identifies the process and phase noise on it (eq. 13-16), and ``compare``
runs the filter, the batch smoother and iSAM2 with those parameters against the simulated truth
and writes the report.
"""

from __future__ import annotations

from pathlib import Path

from phasefusion.gnss.preprocess import accelerometer_mode, preprocess
from phasefusion.run import load_run, write_model_file
from phasefusion.sim.simulate import SimulationOptions, simulate
from phasefusion.tuning import identify_run

from .compare import compare_run

DEMO_SCENARIO = "paper"
DEMO_SEED = 7
DEMO_DURATION_S = 60.0


def run_demo(out_dir, progress: bool = True) -> dict:
    """Simulate, tune and compare into ``out_dir``; returns what ``compare_run`` returns.

    Writes ``out_dir/run/`` (the simulated run), ``out_dir/model.toml`` (the tuned model) and
    ``out_dir/report/`` (metrics, figures, report.html).
    """
    out = Path(out_dir)
    simulated = simulate(DEMO_SCENARIO, DEMO_SEED, out / "run", SimulationOptions(duration_s=DEMO_DURATION_S),
                         progress=progress)
    run = load_run(simulated.run_toml)
    pre = preprocess(run)
    tuning = identify_run(run, pre)
    model = tuning.apply(run.model)
    write_model_file(model, out / "model.toml", comment=f"phasefusion demo: tuned on {DEMO_SCENARIO} seed "
                                                        f"{DEMO_SEED}, {DEMO_DURATION_S:g} s",
                     accelerometer=accelerometer_mode(run))
    return compare_run(simulated.run_toml, out / "report", model=model, progress=progress, pre=pre, tuning=tuning)
