"""Monte Carlo on Dask: many seeds of a simulated scenario, each simulated, filtered, smoothed and scored.

One Dask task per seed (``run_seed``) writes ``<out>/runs/seed-<N>.json`` atomically as it finishes;
``montecarlo`` submits the seeds to a ``LocalCluster`` (processes, one thread each) or to an existing
scheduler, and at the end writes ``summary.json``, ``summary.csv`` and the plots of
``phasefusion.eval.montecarlo_plots``. With ``resume`` the seeds whose result file exists and parses are skipped.

Worker loss. A task lost with a dead worker is re-run by the scheduler, up to ``allowed-failures``
times (set to ``ALLOWED_FAILURES`` for a LocalCluster). A seed finished before the loss is not re-run:
its future is released as soon as its result is read, and a task started again for a seed whose
result file is already complete returns that file untouched (``overwrite=False``).

Against an existing scheduler the workers write the result files themselves, so ``out_dir`` must be
a folder the workers see under the same path (a shared file system).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import tempfile
import time
import warnings
from pathlib import Path

from phasefusion import __version__
from phasefusion.atomic import atomic_path
from phasefusion.errors import PhasefusionError, PhasefusionWarning
from phasefusion.gnss.preprocess import preprocess, run_options
from phasefusion.problem import estimation_problem
from phasefusion.run import load_run, model_from_table, model_to_table, read_model_file
from phasefusion.sim.scenarios import SCENARIOS
from phasefusion.sim.simulate import SimulationOptions, effects_from_list, simulate
from phasefusion.tuning import identify_run

from .compare import estimate
from .metrics import against_truth

# the verdicts and summary files live in their own module; these names stay importable from here
from .montecarlo_summary import (CHECKED_COLUMNS, COVERAGE_BAND, SUMMARY_CSV, SUMMARY_JSON,  # noqa: F401
                                 checks, write_summary)

ESTIMATORS = ("filter", "batch", "isam2")
DEFAULT_ESTIMATORS = ("filter", "batch")
RESULT_FORMAT = "phasefusion-montecarlo-run/1"
CONFIG_FORMAT = "phasefusion-montecarlo/1"
ALLOWED_FAILURES = 3  # worker deaths a task may suffer before it is given up (distributed's default)
CONNECT_TIMEOUT_S = 10.0  # an unreachable scheduler is reported after this long
CONFIG_FILE = "montecarlo.json"
SIMULATED_DURATION_S = (1.0, 4 * 3600.0)  # what phasefusion.sim.simulate accepts: checked before any task starts


def result_path(out_dir: str | os.PathLike, seed: int) -> Path:
    """Where the result of one seed lives: ``<out_dir>/runs/seed-<N>.json``."""
    return Path(out_dir) / "runs" / f"seed-{seed}.json"


def _identity(scenario: str, duration_s: float, estimators, model: dict | None = None, tune: bool = False,
              simulation: dict | None = None) -> dict:
    """What makes two results members of the same Monte Carlo (the number of runs does not)."""
    identity = {"scenario": scenario, "duration_s": float(duration_s), "estimators": list(estimators)}
    if model is not None:
        identity["model"] = model
    if tune:
        identity["tune"] = True
    if simulation:
        identity["simulation"] = simulation
    return identity


def simulation_changes(without=(), accelerometer: str = "restore") -> dict:
    """The ``SimulationOptions`` a Monte Carlo changes from the scenario's own, JSON-able: physics
    switched off (``phasefusion.sim.simulate.PHYSICS``) and the accelerometer mode; {} for none.

    Raises:
        PhasefusionError: an unknown effect or mode, by name.
    """
    changes = {}
    if without:
        changes["without"] = sorted(dict.fromkeys(without))
    if accelerometer != "restore":
        changes["accelerometer"] = accelerometer
    try:
        _options(None, changes)
    except ValueError as exc:
        raise PhasefusionError(None, str(exc)) from None
    return changes


def _options(duration_s, simulation: dict) -> SimulationOptions:
    return SimulationOptions(duration_s=duration_s, without=tuple(simulation.get("without", ())),
                             accelerometer=simulation.get("accelerometer", "restore"))


def model_table(path, accelerometer: str | None = None) -> dict:
    """A model file (as ``tune`` writes it) as a JSON-able table of every parameter; bad files name
    themselves, and so does one tuned on the other accelerometer mode than ``accelerometer``
    (``phasefusion.run.read_model_file``)."""
    return model_to_table(read_model_file(path, accelerometer=accelerometer))


def scenario_accelerometer_mode(scenario: str) -> str | None:
    """How a scenario's runs take their accelerometer (``preprocess.accelerometer_mode`` of its run
    files): restored where its sensor is AC-coupled (the simulator then writes highpass_hz and no
    [preprocessing] accelerometer), as recorded where not, None without one. Builds seed 0's plan."""
    import numpy as np

    plan = SCENARIOS[scenario][0](np.random.default_rng(0), 1.0, 1000.0)
    if plan.accelerometer is None:
        return None
    return "as-recorded" if plan.accelerometer.highpass_hz is None else "restore"


def read_result(path: str | os.PathLike, scenario: str, seed: int, duration_s: float, estimators,
                tune: bool = False, simulation: dict | None = None) -> dict | None:
    """The result of a finished seed, or None when the file is missing, partial, corrupt or of another run."""
    try:
        result = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(result, dict) or result.get("format") != RESULT_FORMAT or result.get("seed") != seed:
        return None
    if {k: result.get(k) for k in ("scenario", "duration_s")} != {"scenario": scenario, "duration_s": duration_s}:
        return None
    if ("tuned" in result) != tune or result.get("simulation", {}) != (simulation or {}):
        return None
    metrics = result.get("estimators")
    if not isinstance(metrics, dict) or sorted(metrics) != sorted(estimators):
        return None
    return result


def _scratch_root() -> str | None:
    """Inside a Dask worker its own folder (removed by Dask even if the worker is killed), else the temp dir."""
    try:
        from distributed import get_worker

        return get_worker().local_directory
    except (ImportError, ValueError):
        return None


def _facts(meta: dict, pre, samples: int, options) -> dict:
    facts = pre.facts
    return {"phasefusion_version": __version__, "samples": samples, "gnss_epochs": int(facts.epochs),
            "gnss_epochs_used": int(facts.epochs_used), "satellites": len(facts.satellites),
            "fix_ratio": float(facts.fix_ratio), "slips_found": len(facts.slips),
            "slips_injected": len(meta["slips"]), "troposphere": options.troposphere,
            "ionosphere": options.ionosphere,
            "gnss_rate_hz": float(meta["gnss_rate_hz"]), "t0_gps_s": float(meta["t0_gps_s"])}


def run_seed(scenario: str, seed: int, duration_s: float | None, out_dir: str | os.PathLike,
             estimators=DEFAULT_ESTIMATORS, overwrite: bool = True, model: dict | None = None,
             tune: bool = False, simulation: dict | None = None) -> Path:
    """Simulate one seed, preprocess once, run the estimators, score them against the truth.

    Args:
        scenario: a name of ``phasefusion.sim.scenarios.SCENARIOS``.
        seed: the simulator's seed.
        duration_s: seconds simulated; None for the scenario's default.
        out_dir: the Monte Carlo folder; the result goes to ``runs/seed-<seed>.json``.
        estimators: any of "filter", "batch", "isam2".
        overwrite: False returns an existing complete result untouched (a task re-run after its
            worker died, when the first run had already finished).
        model: every model parameter (``model_table``), e.g. tuned once on a calibration drive, for
            every seed; None: the simulated run's own.
        tune: each seed's noise parameters identified on itself (``phasefusion.tuning.identify_run``,
            what ``phasefusion tune`` writes) before the estimators run; they are kept in the result.
        simulation: ``simulation_changes`` to the scenario's options (kept in the result); None: none.

    Returns:
        The path of the result file: {"format", "scenario", "seed", "duration_s", "estimators":
        {name: eval.metrics.against_truth(...)}, "timings_s": {stage: s}, "facts": {...},
        "worker": {"host", "pid"}}, and with ``tune`` "tuned": the identified parameters.
    """
    duration_s = float(SCENARIOS[scenario][1] if duration_s is None else duration_s)
    estimators = list(estimators)
    target = result_path(out_dir, seed)
    simulation = simulation or {}
    if not overwrite and read_result(target, scenario, seed, duration_s, estimators, tune, simulation) is not None:
        return target
    timings, metrics = {}, {}
    start = clock = time.perf_counter()

    def lap(stage):
        nonlocal clock
        now = time.perf_counter()
        timings[stage], clock = now - clock, now

    with tempfile.TemporaryDirectory(prefix=f"montecarlo-seed-{seed}-", dir=_scratch_root()) as scratch:
        folder = Path(scratch) / "run"
        simulated = simulate(scenario, seed, folder, _options(duration_s, simulation), progress=False)
        meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
        lap("simulate")
        run = load_run(simulated.run_toml)
        # the run file says what to correct: a simulated sky without atmosphere asks for nothing
        options = run_options(run)
        pre = preprocess(run, options)
        problem = estimation_problem(run, pre)  # shared by tune and every estimator
        lap("preprocess")
        state_model = run.model if model is None else model_from_table("the Monte Carlo's model", model)
        tuned = None
        if tune:
            tuning = identify_run(run, pre, problem)
            state_model = tuning.apply(state_model)
            tuned = tuning.parameters()
            lap("tune")
        for name in estimators:
            solution = estimate(name, run, state_model, pre, problem)
            lap(name)
            metrics[name] = against_truth(solution, run.truth, source=f"{scenario} seed {seed} {name}")
            lap(f"{name}_metrics")
        samples = metrics[estimators[0]]["samples"]
    timings["total"] = time.perf_counter() - start
    result = {"format": RESULT_FORMAT, "scenario": scenario, "seed": seed, "duration_s": duration_s,
              "estimators": metrics, "timings_s": timings, "facts": _facts(meta, pre, samples, options),
              "worker": {"host": platform.node(), "pid": os.getpid()}}
    if tuned is not None:
        result["tuned"] = tuned
    if simulation:
        result["simulation"] = simulation
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return target


def _checked_arguments(scenario, runs, duration_s, workers, estimators) -> tuple[float, list[str]]:
    if scenario not in SCENARIOS:
        raise PhasefusionError(None, f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise PhasefusionError(None, f"runs must be a whole number ≥ 1, got {runs!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise PhasefusionError(None, f"workers must be a whole number ≥ 1, got {workers!r}")
    duration = float(SCENARIOS[scenario][1] if duration_s is None else duration_s)
    if not (math.isfinite(duration) and SIMULATED_DURATION_S[0] <= duration <= SIMULATED_DURATION_S[1]):
        raise PhasefusionError(None, f"duration {duration_s!r} s: must lie between {SIMULATED_DURATION_S[0]:g} s "
                                     f"and {SIMULATED_DURATION_S[1]:g} s")
    estimators = list(dict.fromkeys(estimators))
    unknown = [name for name in estimators if name not in ESTIMATORS]
    if unknown or not estimators:
        raise PhasefusionError(None, f"estimators {', '.join(unknown) or '(none)'}: choose from {', '.join(ESTIMATORS)}")
    return duration, estimators


@contextlib.contextmanager
def environment_kept():
    """os.environ as it was when the block began, whatever the block set or removed.

    A LocalCluster's nannies write their workers' environment (``distributed.nanny.pre-spawn-environ``:
    OMP_, MKL_ and OPENBLAS_NUM_THREADS = 1, MALLOC_TRIM_THRESHOLD_) into the calling process's own
    and leave it there. Everything the caller runs afterwards then has one BLAS thread and a malloc
    that hands memory back at every 64 kB, which slows every later computation in the process."""
    before = dict(os.environ)
    try:
        yield
    finally:
        for name in set(os.environ) - set(before):
            del os.environ[name]
        for name, value in before.items():
            if os.environ.get(name) != value:
                os.environ[name] = value


@contextlib.contextmanager
def _client(scheduler: str | None, workers: int | None, connect_timeout_s: float):
    """A Dask client: on a LocalCluster of ``workers`` processes, or on the scheduler at an address."""
    import dask
    from dask.system import CPU_COUNT
    from distributed import Client, LocalCluster

    if scheduler is None:
        n = CPU_COUNT if workers is None else workers
        with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}), environment_kept():
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
                with Client(cluster) as client:
                    yield client, {"scheduler": "LocalCluster", "workers": n, "allowed_failures": ALLOWED_FAILURES}
        return
    if workers is not None:
        warnings.warn(f"--workers {workers} ignored: the scheduler at {scheduler} has its own workers",
                      PhasefusionWarning, stacklevel=3)
    try:
        client = Client(scheduler, timeout=connect_timeout_s)
    except (OSError, TimeoutError) as exc:
        raise PhasefusionError(scheduler, f"no Dask scheduler reachable there within {connect_timeout_s:g} s "
                                          f"({type(exc).__name__}: {exc})") from None
    except (ValueError, TypeError) as exc:
        raise PhasefusionError(scheduler, f"not a Dask scheduler address ({exc})") from None
    with client:
        allowed = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures)
        if allowed < 1:
            warnings.warn(f"the scheduler at {scheduler} has allowed-failures = {allowed}: a run on a worker "
                          "that dies is given up, not re-run", PhasefusionWarning, stacklevel=3)
        yield client, {"scheduler": scheduler, "workers": len(client.scheduler_info()["workers"]),
                       "allowed_failures": int(allowed)}


def _check_folder(out: Path, identity: dict, resume: bool) -> None:
    """Before anything is written: the output is a folder, and when resuming, one of this Monte Carlo."""
    if out.exists() and not out.is_dir():
        raise PhasefusionError(out, "exists and is not a folder")
    config = out / CONFIG_FILE
    if resume and config.is_file():
        try:
            stored = json.loads(config.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            stored = None
        stored = {k: v for k, v in stored.items() if k != "format"} if isinstance(stored, dict) else None
        if stored != identity:
            raise PhasefusionError(config, f"holds another Monte Carlo ({stored}), not {identity}: "
                                           "use another --out, or drop --resume to start this one afresh")


def _start_folder(out: Path, identity: dict, resume: bool) -> None:
    """The identity file written, and without resume no result of an earlier Monte Carlo left behind."""
    (out / "runs").mkdir(parents=True, exist_ok=True)
    if not resume:
        for old in (out / "runs").glob("seed-*.json"):
            old.unlink()
    with atomic_path(out / CONFIG_FILE) as tmp:
        tmp.write_text(json.dumps({"format": CONFIG_FORMAT, **identity}, indent=1) + "\n", encoding="utf-8")


def _run_all(client, todo, scenario, duration, out, estimators, progress, runs, done, model, tune, simulation) -> dict:
    """Submit one task per seed and read each result as it lands; returns {seed: error} of the failed."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    token = os.urandom(4).hex()  # two Monte Carlos on one scheduler must not share task keys
    futures = [client.submit(run_seed, scenario, seed, duration, str(out), estimators, overwrite=False,
                             model=model, tune=tune, simulation=simulation, pure=False,
                             key=f"seed-{seed}-{scenario}-{token}")
               for seed in todo]
    seed_of = {future.key: seed for future, seed in zip(futures, todo)}
    pending = as_completed(futures)
    del futures  # as_completed holds each future only until it is yielded
    failed = {}
    with tqdm(total=runs, initial=len(done), desc=f"montecarlo {scenario}", unit="run", disable=not progress) as bar:
        for future in pending:
            seed = seed_of[future.key]
            try:
                future.result()
                result = read_result(result_path(out, seed), scenario, seed, duration, estimators, tune, simulation)
                if result is None:
                    raise PhasefusionError(result_path(out, seed), "missing after its run finished: the workers "
                                                                   "must see the output folder under the same path")
                done[seed] = result
            except Exception as exc:  # a bug in one run (its inputs are simulated): the others still count
                failed[seed] = f"{type(exc).__name__}: {exc}"
            finally:
                future.release()  # a finished seed is not recomputed if its worker dies later
                del future
            if failed:
                bar.set_postfix(failed=len(failed), refresh=False)
            bar.update()
    return failed


def montecarlo(scenario: str, runs: int, out_dir: str | os.PathLike, duration_s: float | None = None,
               scheduler: str | None = None, workers: int | None = None, resume: bool = False,
               estimators=DEFAULT_ESTIMATORS, progress: bool = True,
               connect_timeout_s: float = CONNECT_TIMEOUT_S, model_file=None, tune: bool = False,
               without=(), accelerometer: str = "restore") -> dict:
    """Monte Carlo of seeds 0 … runs−1 of a scenario, as Dask tasks; the summary dict (also summary.json).

    Args:
        scenario: a simulator scenario.
        runs: number of seeds.
        out_dir: folder for ``runs/seed-<N>.json``, ``summary.json``, ``summary.csv`` and the plots.
        duration_s: seconds per run; None for the scenario's default.
        scheduler: address of an existing Dask scheduler; None starts a LocalCluster.
        workers: LocalCluster worker processes (default: the cores).
        resume: skip seeds whose result file exists and parses; without it every seed is run afresh.
        estimators: any of "filter", "batch", "isam2".
        progress: a progress bar over the runs.
        connect_timeout_s: how long to try reaching ``scheduler``.
        model_file: a model file for every seed (as ``tune`` writes it); None: each run's own model.
        tune: each seed tuned on itself (``run_seed``); not with ``model_file``.
        without: effects switched off in every seed (``phasefusion.sim.simulate.PHYSICS``), its
            other draws kept: the one-at-a-time comparison of what each effect costs.
        accelerometer: "restore" or "as-recorded", how every seed's run file asks for its
            AC-coupled sensor to be taken.

    Raises:
        PhasefusionError: bad arguments, an unreachable scheduler, or a folder of another Monte Carlo.
    """
    duration, estimators = _checked_arguments(scenario, runs, duration_s, workers, estimators)
    if tune and model_file is not None:
        raise PhasefusionError(model_file, "a model file for every seed and each seed tuned on itself exclude "
                                           "each other: give --model or --tune")
    simulation = simulation_changes(without, accelerometer)
    out = Path(out_dir).resolve()
    mode = scenario_accelerometer_mode(scenario)
    mode = accelerometer if mode == "restore" else mode
    model = None if model_file is None else model_table(model_file, mode)
    identity = _identity(scenario, duration, estimators, model, tune, simulation)
    _check_folder(out, identity, resume)
    done = {}
    if resume:
        for seed in range(runs):
            result = read_result(result_path(out, seed), scenario, seed, duration, estimators, tune, simulation)
            if result is not None:
                done[seed] = result
    todo = [seed for seed in range(runs) if seed not in done]
    skipped = len(done)
    start = time.perf_counter()
    where, failed = {"scheduler": None, "workers": 0, "allowed_failures": None}, {}
    if todo:  # nothing to run: no cluster started, no scheduler contacted
        with _client(scheduler, workers, connect_timeout_s) as (client, where):
            _start_folder(out, identity, resume)
            failed = _run_all(client, todo, scenario, duration, out, estimators, progress, runs, done, model, tune,
                              simulation)
    else:
        _start_folder(out, identity, resume)
    execution = dict(where, wall_s=time.perf_counter() - start, submitted=len(todo), skipped=skipped)
    return write_summary(out, identity, runs, done, failed, execution)


def add_montecarlo_parser(subparsers):
    """The ``montecarlo`` verb, added to the command line's subparsers (handler: ``cmd_montecarlo``)."""
    parser = subparsers.add_parser("montecarlo", help="many simulated seeds as Dask tasks → coverage and NEES")
    parser.add_argument("--scenario", required=True, choices=sorted(SCENARIOS), help="what is driven")
    parser.add_argument("--runs", required=True, type=int, metavar="N", help="seeds 0 … N−1")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for runs/, summary.json, .csv, plots")
    parser.add_argument("--duration", type=float, metavar="S", help="seconds per run (default: the scenario's own)")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler (default: a LocalCluster)")
    parser.add_argument("--workers", type=int, metavar="K", help="LocalCluster worker processes [the cores]")
    parser.add_argument("--resume", action="store_true", help="skip seeds whose result file is complete")
    parser.add_argument("--estimators", default=",".join(DEFAULT_ESTIMATORS), metavar="LIST",
                        help=f"comma-separated, of {','.join(ESTIMATORS)} [{','.join(DEFAULT_ESTIMATORS)}]")
    parser.add_argument("--model", metavar="FILE", help="model parameters for every seed (as `tune` writes them)")
    parser.add_argument("--tune", action="store_true",
                        help="each seed's noise parameters identified on itself first, as `phasefusion tune` would")
    parser.add_argument("--without", metavar="LIST",
                        help="comma-separated effects switched off in every seed, its other draws kept: "
                             "multipath, atmosphere, tilt, lever-arm, sensor-errors")
    parser.add_argument("--accelerometer", choices=("restore", "as-recorded"), default="restore",
                        help="how every seed's AC-coupled accelerometer is taken [restore]")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(handler=cmd_montecarlo)
    return parser


def cmd_montecarlo(args) -> int:
    """Run the Monte Carlo and print its headline figures; 0, or 1 when a seed failed (a bug)."""
    estimators = [name.strip() for name in args.estimators.split(",") if name.strip()]
    summary = montecarlo(args.scenario, args.runs, args.out, duration_s=args.duration, scheduler=args.scheduler,
                         workers=args.workers, resume=args.resume, estimators=estimators, progress=not args.quiet,
                         model_file=args.model, tune=args.tune, accelerometer=args.accelerometer,
                         without=effects_from_list(args.without))
    execution = summary["execution"]
    print(f"runs      {summary['completed']} of {summary['runs']} complete ({execution['skipped']} resumed, "
          f"{execution['submitted']} run on {execution['scheduler'] or 'no cluster'} in {execution['wall_s']:.1f} s)")
    for name, verdict in summary.get("checks", {}).items():
        coverage = verdict["coverage_k2"]
        worst = max(coverage["columns"].items(), key=lambda item: abs(item[1]["pooled"] - 0.95))
        nees = " ".join(f"{block} {b['mean']:.2f} [{b['lower']:.2f}, {b['upper']:.2f}]"
                        for block, b in verdict["nees"]["blocks"].items())
        print(f"{name:<9} k=2 coverage furthest from 95 %: {worst[0]} {100 * worst[1]['pooled']:.1f} % "
              f"(band {100 * coverage['band'][0]:.0f}-{100 * coverage['band'][1]:.0f} %); NEES {nees}; "
              f"{'pass' if verdict['pass'] else 'FAIL'}")
        split = [f"{regime} {100 * pooled['columns'][worst[0]]:.1f} %"
                 for regime, pooled in coverage.get("regimes", {}).items() if pooled["columns"]]
        if split:
            print(f"{'':<9} {worst[0]} " + ", ".join(split))
    for seed, error in summary["failed"].items():
        print(f"failed    seed {seed}: {error}")
    print(f"wrote     {Path(args.out).resolve() / SUMMARY_JSON}")
    return 1 if summary["failed"] else 0
