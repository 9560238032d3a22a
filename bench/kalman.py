"""Benchmark: the forward filter and its RTS pass on the 15-minute ``paper`` run (900 000 samples).

Run by hand: ``python bench/kalman.py [--seed N] [--reference-seconds S]`` (filterpy comes with
``pip install -e ".[bench]"``). Prints the compiled
filter's time (target ≤ 3 s on 2 cores) next to the plain reference implementation and filterpy's
KalmanFilter running the same model on the same data; the two slow ones run on the first
``--reference-seconds`` of the run (default 60 s) and are scaled to the full run (they are linear
in the number of samples), so the ratios are the figure.

Then forward + RTS, compiled with checkpoints (``fast_rts.rts_smooth_fast``, marginal covariances,
what ``filter --smooth-rts`` runs; target ≤ 10 s and ≤ 2 GB), and the plain forward with every step
kept + ``rts_smooth`` on the reference seconds, its time and its memory above the process's
baseline scaled linearly. Each runs in a fresh process that only unpickles its inputs, so its peak
resident memory (ru_maxrss) is that of the smoothing, not of the simulation and preprocessing.
"""

import argparse
import multiprocessing
import pickle
import resource
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from phasefusion.kalman_baseline.fast import forward_filter_fast
from phasefusion.kalman_baseline.fast_rts import rts_smooth_fast
from phasefusion.kalman_baseline.filter import forward_filter, gnss_linearization
from phasefusion.problem import EstimationProblem, estimation_problem
from phasefusion.kalman_baseline.rts import rts_smooth
from phasefusion.gnss.preprocess import preprocess
from phasefusion.run import load_run
from phasefusion.sim.simulate import simulate


def _head(inputs: EstimationProblem, seconds: float) -> EstimationProblem:
    return inputs.window(-np.inf, inputs.accel_t_rel_s[0] + seconds)


def _filterpy(model, inputs: EstimationProblem):
    """The same events with filterpy's KalmanFilter (predict with F, Q; update with H, R)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=12, dim_z=2)
    t = min(inputs.accel_t_rel_s[0], inputs.gnss[0].t_rel_s)
    kf.x, kf.P = inputs.initial_state(model, t)
    events = sorted([(g.t_rel_s, 1, j) for j, g in enumerate(inputs.gnss)]
                    + [(s, 0, i) for i, s in enumerate(inputs.accel_t_rel_s)])
    for s, kind, index in events:
        kf.F, kf.Q = model.discretize(max(s - t, 0.0))
        kf.predict()
        if kind == 0:
            lin = inputs.accelerometer(model, kf.x, index)
            kf.update(inputs.accel_enu_mps2[index], R=lin.R, H=lin.H)
        else:
            H, z_lin, R = gnss_linearization(model, kf.x, inputs.gnss[index])
            kf.update(z_lin, R=R, H=H)
        t = s
    return kf.x


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # Linux: kilobytes


def _smooth_in_this_process(path: str, kind: str) -> dict:
    """Forward + RTS of the pickled (model, inputs): seconds, and peak memory before and after (GB)."""
    with open(path, "rb") as f:
        model, inputs = pickle.load(f)
    if kind == "compiled":
        rts_smooth_fast(model, _head(inputs, 1.0))  # compile (cached on disk after the first run)
    before = _peak_rss_gb()
    start = time.perf_counter()
    if kind == "compiled":
        forward, x_s, P_s = rts_smooth_fast(model, inputs, covariance="marginal")
    else:
        x_s, P_s = rts_smooth(forward_filter(model, inputs, keep_steps=True))
    seconds = time.perf_counter() - start
    assert np.all(np.isfinite(x_s)) and np.all(np.isfinite(P_s))
    return dict(seconds=seconds, before_gb=before, peak_gb=_peak_rss_gb(), samples=int(inputs.accel_t_rel_s.size))


def _filter_figures(seed: int, reference_seconds: float, inputs_path: str, head_path: str) -> list[str]:
    """Simulate and preprocess the run, pickle (model, inputs) and its head; the forward filters' lines."""
    with tempfile.TemporaryDirectory() as tmp:
        run = load_run(simulate("paper", seed, Path(tmp) / "paper", progress=False).run_toml)
        inputs = estimation_problem(run, preprocess(run))
    for path, what in ((inputs_path, inputs), (head_path, _head(inputs, reference_seconds))):
        with open(path, "wb") as f:
            pickle.dump((run.model, what), f)
    n = inputs.accel_t_rel_s.size
    forward_filter_fast(run.model, _head(inputs, 1.0))  # compile (cached on disk after the first run)
    start = time.perf_counter()
    fast = forward_filter_fast(run.model, inputs, covariance="marginal")  # what `filter` runs
    t_fast = time.perf_counter() - start
    start = time.perf_counter()
    forward_filter_fast(run.model, inputs)
    t_full = time.perf_counter() - start
    head = _head(inputs, reference_seconds)
    scale = n / head.accel_t_rel_s.size
    start = time.perf_counter()
    forward_filter(run.model, head)
    t_plain = (time.perf_counter() - start) * scale
    start = time.perf_counter()
    _filterpy(run.model, head)
    t_filterpy = (time.perf_counter() - start) * scale
    assert np.all(np.isfinite(fast.x))
    return [
        f"forward filter, paper 900 s: {n} accelerometer samples, {len(inputs.gnss)} GNSS epochs",
        f"  compiled (numba)        {t_fast:7.2f} s   (target ≤ 3 s; the variances kept, as `filter` does)",
        f"  compiled, full P kept   {t_full:7.2f} s   (900 000 × 12 × 12 covariances: 1 GB)",
        f"  plain reference         {t_plain:7.2f} s   ({t_plain / t_fast:.0f}x), scaled from {reference_seconds:g} s",
        f"  filterpy KalmanFilter   {t_filterpy:7.2f} s   ({t_filterpy / t_fast:.0f}x), scaled likewise",
    ]


def _in_fresh_process(function, *args):
    # Linux keeps a process's peak resident set across fork and exec: every child starts from this
    # (small) parent's, which is why the big work of simulating happens in a child too
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--reference-seconds", type=float, default=60.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path, head_path = str(Path(tmp) / "inputs.pickle"), str(Path(tmp) / "head.pickle")
        print("\n".join(_in_fresh_process(_filter_figures, args.seed, args.reference_seconds, path, head_path)),
              flush=True)
        compiled = _in_fresh_process(_smooth_in_this_process, path, "compiled")
        plain = _in_fresh_process(_smooth_in_this_process, head_path, "plain")
    plain_scale = compiled["samples"] / plain["samples"]
    plain_gb = plain["before_gb"] + (plain["peak_gb"] - plain["before_gb"]) * plain_scale
    print("forward + RTS (each in a fresh process; memory = its peak resident set)")
    print(f"  compiled, checkpoints, marginal P   {compiled['seconds']:7.2f} s   peak {compiled['peak_gb']:5.2f} GB "
          f"({compiled['before_gb']:.2f} GB before: interpreter, numba, inputs)   (target ≤ 10 s, ≤ 2 GB)")
    print(f"  plain, every step kept, full P      {plain['seconds'] * plain_scale:7.2f} s   peak {plain_gb:5.2f} GB   "
          f"scaled from {args.reference_seconds:g} s ({plain['seconds']:.2f} s, {plain['peak_gb']:.2f} GB)")
    print(f"  this process                        peak {_peak_rss_gb():5.2f} GB (what every child starts from)")


if __name__ == "__main__":
    main()
