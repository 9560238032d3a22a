"""Benchmark: the interval-graph smoother (batch and iSAM2) on the ``paper`` drive at several lengths.

Run by hand: ``python bench/smoother.py [--minutes 1 4 15] [--seed N] [--no-isam2]``. Prints, per
length and solver, the time of ``smooth_run`` (every 1 kHz sample's mean and marginal included) and
the peak memory of the process that ran it, then the growth exponent of each solver's time with
length (targets for 15 min: batch ≤ 60 s and ≤ 8 GB, iSAM2 ≤ 300 s, exponent ≤ 1.1).

Each (length, solver) runs in a fresh process, so its peak resident memory is its own; that process
first smooths a 5 s drive untimed (loading the compiled kernels from numba's cache). Simulation and
GNSS preprocessing are done once per length, before, and not timed.
"""

import argparse
import multiprocessing
import pickle
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run
from phasefusion.sim.simulate import SimulationOptions, simulate

WARM_UP_S = 5.0
SOLVERS = ("batch", "isam2")


def _prepared(folder: Path, seed: int, duration_s: float) -> Path:
    """Simulate the paper drive into folder, preprocess it, and pickle (run file, preprocessed)."""
    result = simulate("paper", seed, folder / "run", SimulationOptions(duration_s=duration_s), progress=False)
    run = load_run(result.run_toml)
    path = folder / "prepared.pkl"
    path.write_bytes(pickle.dumps((result.run_toml, preprocess(run))))
    return path


def _timed(prepared: Path, warm_up: Path, solver: str, queue) -> None:
    """In a fresh process: smooth the warm-up drive, then the prepared one, timed; report to queue."""
    from phasefusion.smoother.solve import smooth_run

    for path, timed in ((warm_up, False), (prepared, True)):
        run_toml, pre = pickle.loads(path.read_bytes())
        run = load_run(run_toml)
        start = time.perf_counter()
        result = smooth_run(run, pre=pre, solver=solver)
        seconds = time.perf_counter() - start
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9  # Linux: kilobytes
    queue.put((seconds, result.iterations, len(result.solution), peak_gb))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[1, 4, 15])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-isam2", action="store_true")
    args = parser.parse_args()
    solvers = SOLVERS[:1] if args.no_isam2 else SOLVERS
    spawn = multiprocessing.get_context("spawn")
    seconds = {solver: [] for solver in solvers}
    with tempfile.TemporaryDirectory() as tmp:
        warm_up = _prepared(Path(tmp) / "warm-up", args.seed, WARM_UP_S)
        for minutes in args.minutes:
            prepared = _prepared(Path(tmp) / f"{minutes:g}min", args.seed, 60 * minutes)
            for solver in solvers:
                queue = spawn.Queue()
                worker = spawn.Process(target=_timed, args=(prepared, warm_up, solver, queue))
                worker.start()
                t_s, iterations, samples, peak_gb = queue.get()
                worker.join()
                seconds[solver].append(t_s)
                print(f"{minutes:5g} min ({samples} samples): {solver:5s} {t_s:7.1f} s"
                      f"{f' ({iterations} GN)' if solver == 'batch' else ''}, peak memory {peak_gb:.2f} GB", flush=True)
    if len(args.minutes) > 1:
        for solver in solvers:
            exponent = np.polyfit(np.log(args.minutes), np.log(seconds[solver]), 1)[0]
            print(f"growth exponent of {solver} time with length: {exponent:.2f} (target ≤ 1.1)")


if __name__ == "__main__":
    main()
