"""Benchmark: Monte Carlo throughput on Dask, runs per minute of the short ``paper`` drive with 1 and 2 workers.

Run by hand: ``python bench/montecarlo.py [--runs 8] [--duration 20] [--estimators filter,batch]``.
Each worker count runs the same seeds afresh (``phasefusion.eval.montecarlo.montecarlo`` on its own LocalCluster);
printed per count: runs per minute end to end (cluster start and the summary included) and as the
task times alone would allow, the mean time of one run inside its task by stage, and the speed-up of
2 workers over 1. Two workers on two cores reach 2× only if nothing else is running.
"""

import argparse
import tempfile
import time
from pathlib import Path

from phasefusion.eval.montecarlo import montecarlo


def measure(workers: int, runs: int, duration_s: float, estimators: list[str]) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-montecarlo-") as tmp:
        start = time.perf_counter()
        summary = montecarlo("paper", runs, Path(tmp) / "mc", duration_s=duration_s, workers=workers,
                             estimators=estimators, progress=False)
        wall_s = time.perf_counter() - start
    if summary["failed"]:
        raise SystemExit(f"{len(summary['failed'])} run(s) failed: {summary['failed']}")
    return {"workers": workers, "wall_s": wall_s, "runs_per_minute": 60.0 * summary["completed"] / wall_s,
            "timings_s": summary["timings_s"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=8, help="seeds per worker count [8]")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of the paper drive per run [20]")
    parser.add_argument("--estimators", default="filter,batch")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    estimators = args.estimators.split(",")
    figures = [measure(k, args.runs, args.duration, estimators) for k in args.workers]
    for f in figures:
        stages = ", ".join(f"{stage} {s:.2f}" for stage, s in f["timings_s"].items() if stage != "total")
        busy = 60.0 * f["workers"] / f["timings_s"]["total"]  # were the workers never idle nor starting
        print(f"paper {args.duration:g} s × {args.runs}, {'+'.join(estimators)}, {f['workers']} worker(s): "
              f"{f['runs_per_minute']:.1f} runs/min ({f['wall_s']:.1f} s end to end), {busy:.1f} runs/min "
              f"from the task times; one run {f['timings_s']['total']:.2f} s in its task ({stages})")
    if len(figures) > 1:
        print(f"speed-up {figures[-1]['workers']} workers over {figures[0]['workers']}: "
              f"{figures[-1]['runs_per_minute'] / figures[0]['runs_per_minute']:.2f}×")


if __name__ == "__main__":  # Dask spawns its workers by re-importing this file: nothing may run on import
    main()
