"""The ``phasefusion`` command line: one entry point, one verb per job.

Bad input ends as one line on stderr, ``phasefusion: error: <file>: <what is wrong>``, and exit
status 2; a bug ends as ``phasefusion: internal error: ...`` and status 1 (set PHASEFUSION_DEBUG=1
for the traceback). Warnings print as ``phasefusion: warning: ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import warnings

import numpy as np

from . import __version__
from .errors import PhasefusionError, PhasefusionWarning
from .frames import LocalFrame

EXIT_OK, EXIT_BUG, EXIT_BAD_INPUT = 0, 1, 2


def _cmd_check(args) -> int:
    """Check a run file and everything it references, and summarise the run."""
    from .gnss.rinex_header import read_obs_header
    from .run import load_run

    run = load_run(args.run)
    frame = LocalFrame(run.reference_ecef_m)
    summary = {
        "run": str(run.path),
        "reference_obs": str(run.reference_obs),
        "reference_rinex_version": read_obs_header(run.reference_obs).version,
        "rover_obs": str(run.rover_obs),
        "rover_rinex_version": read_obs_header(run.rover_obs).version,
        "navigation": [str(p) for p in run.navigation],
        "reference_ecef_m": run.reference_ecef_m.tolist(),
        "reference_position_source": run.reference_position_source,
        "reference_lat_deg": float(np.degrees(frame.lat_rad)),
        "reference_lon_deg": float(np.degrees(frame.lon_rad)),
        "reference_h_m": frame.h_m,
        "accelerometer_samples": 0 if run.accel is None else len(run.accel),
        "truth_rows": 0 if run.truth is None else len(run.truth),
    }
    if run.accel is not None:
        t = run.accel.gps_time_s
        summary["accelerometer_span_s"] = float(t[-1] - t[0])
        summary["accelerometer_rate_hz"] = float(1.0 / np.median(np.diff(t)))
        summary["accelerometer_frame"] = run.accel_frame
        summary["lever_arm_m"] = None if run.lever_arm_m is None else list(run.lever_arm_m)
    if args.json:
        print(json.dumps(summary, indent=2))
        return EXIT_OK
    print(f"run        {summary['run']}")
    print(f"reference  {summary['reference_obs']} (RINEX {summary['reference_rinex_version']:.2f})")
    print(f"rover      {summary['rover_obs']} (RINEX {summary['rover_rinex_version']:.2f})")
    print(f"navigation {', '.join(summary['navigation'])}")
    print(
        f"reference position {summary['reference_lat_deg']:.8f}° {summary['reference_lon_deg']:.8f}° "
        f"{summary['reference_h_m']:.3f} m (from the {run.reference_position_source})"
    )
    if run.accel is None:
        print("accelerometer none: a GNSS-only run")
    else:
        print(
            f"accelerometer {summary['accelerometer_samples']} samples over "
            f"{summary['accelerometer_span_s']:.3f} s at {summary['accelerometer_rate_hz']:.1f} Hz"
        )
        if run.lever_arm_m is None:
            print(f"              frame {run.accel_frame}; no lever arm declared ([accelerometer] lever_arm_m): "
                  f"the antenna is taken at the sensor")
        else:
            print(f"              frame {run.accel_frame}; lever arm {run.lever_arm_m[0]:+.3f} forward, "
                  f"{run.lever_arm_m[1]:+.3f} left, {run.lever_arm_m[2]:+.3f} up m (antenna from sensor)")
    if run.truth is not None:
        print(f"truth      {summary['truth_rows']} rows")
    return EXIT_OK


def _cmd_simulate(args) -> int:
    """Simulate a run of a scenario into a folder."""
    from .sim.simulate import SimulationOptions, effects_from_list, simulate

    options = SimulationOptions(duration_s=args.duration, gnss_rate_hz=args.rate, base_rate_hz=args.base_rate,
                                atmosphere=not args.no_atmosphere, without=effects_from_list(args.without),
                                accelerometer=args.accelerometer)
    result = simulate(args.scenario, args.seed, args.out, options, progress=not args.quiet)
    print(f"wrote {result.run_toml}")
    return EXIT_OK


def _cmd_qc(args) -> int:
    """Preprocess a run's GNSS data and report its quality."""
    from tqdm.auto import tqdm

    from .gnss.preprocess import STAGES, preprocess, run_options
    from .gnss.qc import summary, write_plots
    from .run import load_run

    run = load_run(args.run)
    options = run_options(run)
    if args.troposphere is not None:
        options = dataclasses.replace(options, troposphere=args.troposphere)
    with tqdm(total=len(STAGES), desc="qc", unit="stage", disable=args.json or args.quiet, leave=False) as bar:
        pre = preprocess(run, options, progress=lambda s: bar.update())
    facts = summary(pre)
    plots = [str(p) for p in write_plots(pre, args.plots)] if args.plots else []
    if args.json:
        print(json.dumps(dict(facts, plots=plots), indent=2, default=str))
        return EXIT_OK
    offsets = facts["time_tag_offsets_ms"]
    print(f"epochs      {facts['epochs']} paired ({facts['rover_epochs']} rover, {facts['reference_epochs']} reference), "
          f"{facts['epochs_skipped_few_satellites']} skipped with < 4 satellites, interval {facts['interval_s']:g} s")
    print(f"satellites  {len(facts['satellites'])}: {' '.join(facts['satellites'])}")
    print(f"data gaps   {len(facts['data_gaps'])}")
    print(f"slips       {len(facts['slips'])} (L1/L2 cycles of the single difference):")
    for slip, cause in zip(facts["slips"], facts["slip_causes"]):
        print(f"            {slip['gps_time_s']:.3f}  {slip['sat']}  {slip['l1_cycles']:+d}/{slip['l2_cycles']:+d}  ({cause})")
    print(f"restarts    {facts['restarts']} arcs begun after gaps or at rising satellites")
    print(f"fix ratio   {100 * facts['fix_ratio']:.1f} % of epochs with fixed ambiguities")
    print(f"time tags   rover clock {offsets['rover'][0]:+.3f} … {offsets['rover'][1]:+.3f} ms, "
          f"reference {offsets['reference'][0]:+.3f} … {offsets['reference'][1]:+.3f} ms")
    for path in plots:
        print(f"plot        {path}")
    return EXIT_OK


def _model_file(path, run):
    """The run's own model, or the model file's over it (refused if tuned on the other accelerometer mode)."""
    from .gnss.preprocess import accelerometer_mode
    from .run import read_model_file

    return read_model_file(path, base=run.model, accelerometer=accelerometer_mode(run)) if path else run.model


def _cmd_filter(args) -> int:
    """The paper's forward filter (optionally with its RTS pass) → a solution file."""
    from pathlib import Path

    from phasefusion.kalman_baseline.solve import filter_run, summary_lines

    from .run import load_run
    from .tables import write_table

    run = load_run(args.run)
    model = _model_file(args.model, run)
    fr = filter_run(run, model, smooth_rts=args.smooth_rts, differences=args.differences)
    path = write_table(fr.solution, Path(args.out))
    for line in summary_lines(fr, untuned=model.untuned):
        print(line)
    print(f"wrote     {path}")
    return EXIT_OK


def _cmd_smooth(args) -> int:
    """The GTSAM smoother (interval graph, batch or iSAM2) → a solution file."""
    from pathlib import Path

    from phasefusion.kalman_baseline.solve import restoration_lines, u95_context
    from phasefusion.smoother.solve import smooth_run

    from .run import load_run
    from .tables import write_table

    run = load_run(args.run)
    model = _model_file(args.model, run)
    sm = smooth_run(run, model, solver=args.solver, differences=args.differences, progress=not args.quiet)
    path = write_table(sm.solution, Path(args.out))
    table = sm.solution
    u95 = 2.0 * table["sd_speed_kmh"]
    print(f"samples   {len(table)} smoothed ({args.solver}, {sm.iterations} iteration(s)), "
          f"{table.gps_time_s.iloc[-1] - table.gps_time_s.iloc[0]:.3f} s")
    print(f"speed     expanded uncertainty (k=2) median {np.median(u95):.3f} km/h ({u95_context(model.untuned)})")
    print(f"position  median σ east {1e3 * np.median(table.sd_e_m):.1f} mm, north {1e3 * np.median(table.sd_n_m):.1f} mm, "
          f"up {1e3 * np.median(table.sd_u_m):.1f} mm")
    if sm.restoration is not None:
        print("\n".join(restoration_lines(sm.restoration)))
    print(f"wrote     {path}")
    return EXIT_OK


def _unresolved(search) -> str:
    """What ``tune`` says of a likelihood search whose maximum is at the end of its range."""
    return "; at the end of its search: the run is too short to resolve it" if search.at_bound else ""


def _cmd_tune(args) -> int:
    """Identify the process noise (α per axis, Gauss-Markov B and σ) and write a model file."""
    from .gnss.preprocess import accelerometer_mode, preprocess
    from .run import load_run, write_model_file
    from .tuning import identify_run

    run = load_run(args.run)
    tuning = identify_run(run, preprocess(run))
    model = tuning.apply(run.model)
    if tuning.gnss_only:
        lf_how = "no accelerometer: B, sigma_lf and accel_sigma_mps2 the run's own"
    elif tuning.lf_detected:
        lf_how = "autocorrelation of GNSS-only minus accelerometer for B and sigma_lf"
    else:
        lf_how = ("a_lf below the detection limit of the autocorrelation of GNSS-only minus accelerometer:\nB from "
                  "the longest lag, sigma_lf by the filter's likelihood")
    if tuning.standstill_likelihood is not None:
        lf_how += (",\nthe filter's likelihood for standstill_rw_ratio and standstill_lf_ratio, then for the driving's "
                   "sigma_lf;\nstandstill_rw_ratio then checked against the smoothed velocity at the standstills")
    if tuning.turning_lf_likelihood is not None:
        lf_how += ",\nthe filter's likelihood for turning_lf_ratio, then the rest's sigma_lf"
    by_likelihood = "every axis's" if tuning.gnss_only else "the vertical's"
    comment = (f"identified by phasefusion tune from {run.path.name}: structure function (eq. 14) of the "
               f"GNSS-only acceleration while driving for alpha\n({by_likelihood} then by the filter's likelihood), "
               f"{lf_how}, "
               f"fixed phase residuals for phase_sigma_m, "
               f"phase_sigma_elev_m and phase_sigma_l2_ratio (and phase_weight_level)"
               + ("" if tuning.gnss_only else ",\nthe accelerometers' structure function at lag 0 for accel_sigma_mps2"))
    path = write_model_file(model, args.out, comment=comment, accelerometer=accelerometer_mode(run))
    a = tuning.alpha_m2ps5
    up = tuning.alpha_up_likelihood
    start = "the structure function's" if tuning.structure else "the run file's"
    why = "" if tuning.structure else " (epochs too far apart for eq. 14)"
    print(f"alpha      E {a[0]:.4g}, N {a[1]:.4g}, U {a[2]:.4g} m²/s⁵ (acceleration random walk, eq. 13; U by "
          f"likelihood, from {start}{why} {up.start:.3g}{_unresolved(up)})")
    if tuning.gnss_only:
        horizontal = tuning.alpha_horizontal_likelihood
        print(f"           E, N by likelihood too (no accelerometer): × {horizontal.chosen:.3g} "
              f"{start}{_unresolved(horizontal)}")
    ratio, still = tuning.standstill_rw_ratio, tuning.standstill_likelihood
    if still is None:
        print("standstill none found: one alpha throughout")
    else:
        up_still = tuning.standstill_up_likelihood
        share = (f"{100 * tuning.standing_share:.0f} % of the GNSS-only samples" if tuning.standing_share > 0
                 else "found (too little driving besides it to leave it out of eq. 14)")
        print(f"standstill {share}; alpha there E, N × {ratio[0]:.3g}, U × {ratio[2]:.3g} (by likelihood"
              + ("; U at the floor of its search: still, as far as the run can tell" if up_still.at_bound else "") + ")")
        if tuning.standstill_lf_likelihood is not None:
            print(f"           sigma_lf there × {tuning.standstill_lf_ratio:.3g}, driving's {tuning.lf_sigma_mps2:.4g} m/s² "
                  f"(by likelihood{_unresolved(tuning.standstill_lf_likelihood)})")
        for check in tuning.standstill_checks:
            axes = "E, N" if check.axes == (0, 1) else "U"
            if check.raised or check.lowered:
                verdict = (f"alpha ratio {'raised' if check.raised else 'lowered'} {check.start_ratio:.3g} → "
                           f"{check.ratio:.3g} (q {check.q:.2f})")
            else:
                verdict = ("kept (the driving's alpha already)" if check.start_q > check.limit else
                           f"kept (q within what {check.n_eff:.0f} independent samples tell)")
            print(f"           smoothed velocity {axes} at the standstills: mean v² / mean σ² = {check.start_q:.2f}; "
                  + verdict)
    if tuning.gnss_only:
        print("no accel   B, sigma_lf and accel σ are the run file's: nothing to identify them on")
        _print_phase_and_plots(tuning, args)
        print(f"wrote      {path}")
        return EXIT_OK
    if tuning.turning_lf_likelihood is None:
        print("turning    none found: one sigma_lf while driving")
    else:
        print(f"turning    sigma_lf there × {tuning.turning_lf_ratio:.3g} (by likelihood"
              f"{_unresolved(tuning.turning_lf_likelihood)}), the rest's then by likelihood")
    lf = tuning.lf_likelihood
    print(f"B          {tuning.lf_rate_per_s:.4g} 1/s (time constant {1 / tuning.lf_rate_per_s:.3g} s), "
          f"sigma_lf {tuning.lf_sigma_mps2:.4g} m/s² (eq. 16"
          + ("" if lf is None else f"; below the detection limit {lf.start:.3g} m/s² of the autocorrelation, "
                                   f"sigma by likelihood{_unresolved(lf)}")
          + ("" if tuning.lf_driving_likelihood is None else "; the driving's sigma then by likelihood") + ")")
    print(f"accel σ    {tuning.accel_sigma_mps2:.4g} m/s² (eq. 14 at lag 0: the accelerometers' white noise)")
    _print_phase_and_plots(tuning, args)
    print(f"wrote      {path}")
    return EXIT_OK


def _print_phase_and_plots(tuning, args) -> None:
    from .tuning import write_plots

    print(f"phase      {1e3 * tuning.phase_sigma_m[0]:.2f} mm + {1e3 * tuning.phase_sigma_m[1]:.2f} mm/sin(el) "
          f"per receiver on L1, {tuning.phase_sigma_m[2]:.2f} times that on L2 (from the fixed residuals)")
    if tuning.phase_weight_level > 0:
        print(f"weights    each phase row by its white plus its correlated (multipath) variance, at level "
              f"{tuning.phase_weight_level:.3g} (phase_weight_level: the median row keeps its white variance)")
    if args.plots:
        for plot in write_plots(tuning, args.plots):
            print(f"plot       {plot}")


def _cmd_compare(args) -> int:
    """Filter, batch smoother and iSAM2 on one run (or given solution files) → metrics, figures, report."""
    from phasefusion.eval.compare import ESTIMATORS, compare_run, headline_lines, parse_solutions

    solutions = parse_solutions(args.solutions)
    estimators = tuple(solutions) if solutions else ESTIMATORS
    if args.no_isam2:
        estimators = tuple(e for e in estimators if e != "isam2")
        solutions.pop("isam2", None)
    metrics = compare_run(args.run, args.out, solutions=solutions, model=args.model, estimators=estimators,
                          progress=not args.quiet, save_solutions=args.save_solutions)
    for line in headline_lines(metrics):
        print(line)
    print(f"wrote     {os.path.join(args.out, 'report.html')} (and {len(metrics['outputs']) - 1} more files there)")
    return EXIT_OK


def _cmd_demo(args) -> int:
    """Simulate the bundled drive, tune, and compare filter, batch and iSAM2 on it; print where the report is."""
    from phasefusion.eval.compare import headline_lines
    from phasefusion.eval.demo import DEMO_DURATION_S, DEMO_SCENARIO, DEMO_SEED, run_demo

    print(f"demo      simulating {DEMO_DURATION_S:g} s of the {DEMO_SCENARIO!r} drive (seed {DEMO_SEED}), tuning, "
          f"then filter, batch smoother and iSAM2")
    metrics = run_demo(args.out, progress=not args.quiet)
    for line in headline_lines(metrics):
        print(line)
    print(f"report    {os.path.abspath(os.path.join(args.out, 'report', 'report.html'))}")
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in the one-line form of every other error."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"phasefusion: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    from .sim.scenarios import SCENARIOS

    parser = _Parser(
        prog="phasefusion",
        description="GPS carrier phase + accelerometers → 1 kHz position, velocity, acceleration "
        "with uncertainties (Kalman filter and GTSAM smoother on one state model).",
    )
    parser.add_argument("--version", action="version", version=f"phasefusion {__version__}")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    verbs.required = True

    check = verbs.add_parser("check", help="check a run file and the files it names; summarise the run")
    check.add_argument("run", metavar="RUN.toml")
    check.add_argument("--json", action="store_true", help="print the summary as JSON")
    check.set_defaults(handler=_cmd_check)

    qc = verbs.add_parser("qc", help="GNSS quality: epochs, satellites, gaps, slips, fixes, time tags")
    qc.add_argument("run", metavar="RUN.toml")
    qc.add_argument("--json", action="store_true", help="print the figures as JSON")
    qc.add_argument("--plots", metavar="DIR", help="write a sky plot and a residual plot (PNG) there")
    qc.add_argument("--troposphere", choices=("height", "full", "none"),
                    help="eq. (5) height correction (the paper) or Saastamoinen at each antenna "
                         "[the run file's [preprocessing], else height]")
    qc.add_argument("--quiet", action="store_true", help="no progress bar")
    qc.set_defaults(handler=_cmd_qc)

    filt = verbs.add_parser("filter", help="the paper's multi-rate Kalman filter → a solution file")
    filt.add_argument("run", metavar="RUN.toml")
    filt.add_argument("--out", required=True, metavar="FILE", help="solution file (.parquet or .csv)")
    filt.add_argument("--smooth-rts", action="store_true", help="add the RTS pass (the exact smoother)")
    filt.add_argument("--model", metavar="FILE", help="model parameters (as `tune` writes them)")
    filt.add_argument("--differences", choices=("single", "double"), default="single",
                      help="phase single differences with τ (the paper) or double differences")
    filt.set_defaults(handler=_cmd_filter)

    smooth = verbs.add_parser("smooth", help="the GTSAM factor-graph smoother (batch or iSAM2) → a solution file")
    smooth.add_argument("run", metavar="RUN.toml")
    smooth.add_argument("--out", required=True, metavar="FILE", help="solution file (.parquet or .csv)")
    smooth.add_argument("--solver", choices=("batch", "isam2"), default="batch")
    smooth.add_argument("--model", metavar="FILE", help="model parameters (as `tune` writes them)")
    smooth.add_argument("--differences", choices=("single", "double"), default="single")
    smooth.add_argument("--quiet", action="store_true", help="no progress bar")
    smooth.set_defaults(handler=_cmd_smooth)

    tune = verbs.add_parser("tune", help="identify the process noise (eq. 13-16) and the phase and accelerometer noise → a model file")
    tune.add_argument("run", metavar="RUN.toml")
    tune.add_argument("--out", required=True, metavar="model.toml")
    tune.add_argument("--plots", metavar="DIR", help="write the paper's Fig. 1 analogue there")
    tune.set_defaults(handler=_cmd_tune)

    compare = verbs.add_parser("compare", help="filter, batch smoother and iSAM2 on one run → metrics, figures, "
                               "report.html")
    compare.add_argument("run", metavar="RUN.toml")
    compare.add_argument("--out", required=True, metavar="DIR", help="folder for metrics.json, metrics.csv, the "
                         "figures and report.html (created if needed)")
    compare.add_argument("--solutions", nargs="+", metavar="NAME=FILE",
                         help="compare these solution files (e.g. filter=f.parquet batch=b.parquet) instead of "
                         "running the estimators")
    compare.add_argument("--model", metavar="FILE", help="model parameters (as `tune` writes them)")
    compare.add_argument("--no-isam2", action="store_true", help="leave iSAM2 out (it costs the most)")
    compare.add_argument("--save-solutions", action="store_true",
                         help="also write each computed solution there as solution_NAME.parquet")
    compare.add_argument("--quiet", action="store_true", help="no progress bar")
    compare.set_defaults(handler=_cmd_compare)

    sim = verbs.add_parser("simulate", help="simulate a test run (RINEX, accelerometer, truth) of a scenario")
    sim.add_argument("--scenario", required=True, choices=sorted(SCENARIOS), help="what is driven")
    sim.add_argument("--seed", type=int, required=True, help="random seed: the same seed gives the same files")
    sim.add_argument("--out", required=True, metavar="DIR", help="folder to write (created if needed)")
    sim.add_argument("--duration", type=float, metavar="S", help="seconds (default: the scenario's own)")
    sim.add_argument("--rate", type=float, default=20.0, metavar="HZ", help="rover GNSS rate [20]")
    sim.add_argument("--base-rate", type=float, metavar="HZ", help="reference GNSS rate [the rover's]")
    sim.add_argument("--no-atmosphere", action="store_true", help="no troposphere or ionosphere")
    sim.add_argument("--without", metavar="LIST", help="comma-separated effects switched off, the seed's draws kept: "
                                                       "multipath, atmosphere, tilt, lever-arm, sensor-errors")
    sim.add_argument("--accelerometer", choices=("restore", "as-recorded"), default="restore",
                     help="how the run file asks for an AC-coupled sensor to be taken [restore]")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(handler=_cmd_simulate)

    demo = verbs.add_parser("demo", help="simulate a short drive, tune, compare the estimators → report.html")
    demo.add_argument("--out", default="phasefusion-demo", metavar="DIR", help="folder to write [phasefusion-demo]")
    demo.add_argument("--quiet", action="store_true", help="no progress bars")
    demo.set_defaults(handler=_cmd_demo)

    from phasefusion.eval.montecarlo import add_montecarlo_parser  # its own verb, arguments and handler

    add_montecarlo_parser(verbs)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"phasefusion: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (also the process's, via the console script)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        warnings.simplefilter("ignore")  # numerical warnings are ours to handle, not the user's
        warnings.simplefilter("always", PhasefusionWarning)
        try:
            return args.handler(args)
        except PhasefusionError as exc:
            print(f"phasefusion: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        except KeyboardInterrupt:
            print("phasefusion: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:  # output piped into head and the like
            sys.stderr.close()
            return EXIT_OK
        except Exception as exc:  # a bug: one line for the user, the traceback on request
            if os.environ.get("PHASEFUSION_DEBUG"):
                raise
            print(
                f"phasefusion: internal error: {type(exc).__name__}: {exc} "
                "(set PHASEFUSION_DEBUG=1 for the traceback, and please report it)",
                file=sys.stderr,
            )
            return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
