"""Benchmark: read + preprocess the 15-minute ``paper`` run; print the time of each stage.

Run by hand: ``python bench/gnss.py [--seed N]``. It simulates the run first (not timed).
"""

import argparse
import tempfile
import time
from pathlib import Path

from phasefusion.gnss.preprocess import STAGES, preprocess
from phasefusion.run import load_run
from phasefusion.sim.simulate import simulate


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = simulate("paper", args.seed, Path(tmp) / "paper", progress=False)
        run = load_run(result.run_toml)
        marks = []

        def stage(name):
            marks.append((name, time.perf_counter()))

        start = time.perf_counter()
        pre = preprocess(run, progress=stage)
        end = time.perf_counter()
        size = sum(p.stat().st_size for p in (run.rover_obs, run.reference_obs)) / 1e6
        print(f"paper, 900 s at 20 Hz, seed {args.seed}: {size:.1f} MB of RINEX observations")
        for (name, t), (_, t_next) in zip(marks, marks[1:] + [("end", end)]):
            print(f"  {name:<20} {t_next - t:6.2f} s")
        print(f"  {'total':<20} {end - start:6.2f} s; {len(pre.epochs)} epochs, fix ratio "
              f"{100 * pre.facts.fix_ratio:.1f} %, {len(pre.slips)} slips")
        assert [name for name, _ in marks] == list(STAGES)


if __name__ == "__main__":
    main()
