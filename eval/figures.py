"""The report's figures as PNG files (matplotlib, Agg), each a function of data → path, written atomically.

The paper's figures as analogues: Fig. 1 (structure function, drawn by ``phasefusion.tuning``),
Fig. 2 (position and speed over time with ±2σ bands), Fig. 3 (the speed's expanded uncertainty over
time, and a 100 ms section with k = 2 error bars); plus normalised errors against N(0, 1), the
slips-and-fixes timeline of the preprocessing, and the sky plot (drawn by ``phasefusion.gnss.qc``).

Series of 1 kHz are decimated for plotting to at most ``MAX_POINTS`` points (every k-th sample,
``stride``); the report's captions say so. Histograms and the 100 ms section use every sample.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from phasefusion.atomic import atomic_path
from phasefusion.gnss.preprocess import Preprocessed
from phasefusion.gnss.qc import write_plots as qc_plots
from phasefusion.rules import PAPER_U95_SPEED_KMH, gaps_after
from phasefusion.tuning import write_plots as tuning_plots

from .metrics import truth_at

MAX_POINTS = 4_000  # per plotted series: enough to draw a 15 min drive's features on a 1200-pixel axis
DPI = 110
SECTION_S = 0.1  # the paper's Fig. 3 shows a 100 ms section
EXTENT_PERCENTILE = 98.0  # error panels are scaled to this percentile of max(|error|, 2σ)
Z_CLIP = 5.0  # normalised errors beyond ±5 are drawn in the outermost bins
STYLE = {"filter": dict(color="tab:orange", ls="-"), "batch": dict(color="tab:blue", ls="-"),
         "isam2": dict(color="tab:green", ls="--")}
_OTHER_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _style(name: str, i: int) -> dict:
    return STYLE.get(name, dict(color=_OTHER_COLORS[i % len(_OTHER_COLORS)], ls="-"))


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def stride(n_samples: int, max_points: int = MAX_POINTS) -> int:
    """Every how many samples a series of n is plotted (1 when it is short enough)."""
    return max(1, int(np.ceil(n_samples / max_points)))


def shown_rate_hz(table: pd.DataFrame, max_points: int = MAX_POINTS) -> float:
    """The rate a table's series are drawn at after decimation, Hz (for the caption)."""
    dt_s = float(np.median(np.diff(table.gps_time_s.to_numpy())))
    return 1.0 / (dt_s * stride(len(table), max_points))


def _start_s(solutions: dict[str, pd.DataFrame]) -> float:
    return min(float(t.gps_time_s.iloc[0]) for t in solutions.values())


def _reference_name(solutions: dict) -> str:
    return "batch" if "batch" in solutions else list(solutions)[-1]


def position_speed(solutions: dict[str, pd.DataFrame], path, truth: pd.DataFrame | None = None,
                   max_points: int = MAX_POINTS) -> Path:
    """Fig. 2 analogue: east, north and speed over time; beside each, the error (or the deviation
    from the batch smoother, without truth) with each estimator's ±2σ band.

    Args:
        solutions: estimator name → solution table (n rows each, docs/design.md#formats columns).
        path: PNG file to write.
        truth: truth table spanning the solutions, or None.
    """
    plt = _pyplot()
    t0 = _start_s(solutions)
    # (column, label, unit of the estimate, scale and unit of the error): position errors in cm
    rows = (("e_m", "east", "m", 100.0, "cm"), ("n_m", "north", "m", 100.0, "cm"),
            ("speed_kmh", "speed", "km/h", 1.0, "km/h"))
    against = "truth" if truth is not None else _reference_name(solutions)
    reference = None if truth is not None else solutions[against]
    fig, axes = plt.subplots(3, 2, figsize=(13, 9), sharex=True)
    extent = np.zeros(len(rows))  # of the error panels: the filter's first metres of σ would flatten the rest
    for i, (name, table) in enumerate(solutions.items()):
        shown = table.iloc[::stride(len(table), max_points)]
        t_s = shown.gps_time_s.to_numpy()
        expected = (truth_at(truth, t_s) if truth is not None
                    else {c: np.interp(t_s, reference.gps_time_s, reference[c]) for c, *_ in rows})
        style = _style(name, i)
        for r, (column, label, unit, scale, error_unit) in enumerate(rows):
            value = shown[column].to_numpy()
            band = 2.0 * scale * shown[f"sd_{column}"].to_numpy()
            axes[r, 0].plot(t_s - t0, value, lw=1, label=name, **style)
            deviation = scale * (value - np.asarray(expected[column]))
            axes[r, 1].plot(t_s - t0, deviation, lw=0.8, label=name, **style)
            extent[r] = max(extent[r], np.percentile(np.maximum(np.abs(deviation), band), EXTENT_PERCENTILE))
            axes[r, 1].fill_between(t_s - t0, -band, band, color=style["color"], alpha=0.15, lw=0, label=f"{name} ±2σ")
            axes[r, 0].set_ylabel(f"{label} ({unit})")
            axes[r, 1].set_ylabel(f"{label} − {against} ({error_unit})")
    if truth is not None:
        k = stride(len(truth), max_points)
        for r, (column, *_) in enumerate(rows):
            axes[r, 0].plot(truth.gps_time_s.to_numpy()[::k] - t0, truth[column].to_numpy()[::k], color="black",
                            lw=0.6, label="truth")
    for r, ax in enumerate(axes[:, 1]):
        if extent[r] > 0:
            ax.set_ylim(-1.3 * extent[r], 1.3 * extent[r])
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].legend(fontsize=7, ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel(f"time since {t0:.3f} GPS s (s)")
    axes[0, 0].set_title("estimates")
    axes[0, 1].set_title(f"estimate − {against}, with each estimator's ±2σ band")
    fig.tight_layout()
    return _save(fig, path)


def _steepest_section(table: pd.DataFrame, length_s: float = SECTION_S) -> np.ndarray:
    """Sample mask of the ``length_s`` window centred on the steepest change of speed."""
    t = table.gps_time_s.to_numpy()
    speed = table.speed_kmh.to_numpy()
    window = max(int(round(1.0 / np.median(np.diff(t)))), 1)  # a 1 s slope, robust to noise
    slope = np.abs(speed[window:] - speed[:-window]) if speed.size > window else np.zeros(1)
    centre = t[min(int(np.argmax(slope)) + window // 2, t.size - 1)]
    return np.abs(t - centre) <= length_s / 2


def speed_uncertainty(solutions: dict[str, pd.DataFrame], path, truth: pd.DataFrame | None = None,
                      max_points: int = MAX_POINTS) -> Path:
    """Fig. 3 analogue: 2σ of speed over time per estimator beside the paper's ±0.2 km/h, and a 100 ms
    section (every sample) at the steepest change of speed with k = 2 error bars."""
    plt = _pyplot()
    t0 = _start_s(solutions)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 8))
    for i, (name, table) in enumerate(solutions.items()):
        k = stride(len(table), max_points)
        top.plot(table.gps_time_s.to_numpy()[::k] - t0, 2.0 * table.sd_speed_kmh.to_numpy()[::k], lw=1,
                 label=name, **_style(name, i))
    top.axhline(PAPER_U95_SPEED_KMH, color="black", ls=":", lw=1.2, label="the paper: ±0.2 km/h")
    top.set_yscale("log")
    top.set_xlabel(f"time since {t0:.3f} GPS s (s)")
    top.set_ylabel("expanded uncertainty of speed, k = 2 (km/h)")
    top.set_title("Speed uncertainty over time")
    top.grid(alpha=0.3, which="both")
    top.legend(fontsize=8)
    first = next(iter(solutions.values()))
    section = _steepest_section(first)
    t_mid = float(first.gps_time_s.to_numpy()[section].mean())
    for i, (name, table) in enumerate(solutions.items()):
        rows = np.abs(table.gps_time_s.to_numpy() - t_mid) <= SECTION_S / 2
        t_ms = 1e3 * (table.gps_time_s.to_numpy()[rows] - t_mid)
        style = _style(name, i)
        bottom.errorbar(t_ms + 0.1 * i, table.speed_kmh.to_numpy()[rows],  # offset 0.1 ms: bars side by side
                        yerr=2.0 * table.sd_speed_kmh.to_numpy()[rows], fmt=".", ms=3, lw=0.6, capsize=1.5,
                        color=style["color"], label=f"{name} ±2σ")
    if truth is not None:
        rows = np.abs(truth.gps_time_s.to_numpy() - t_mid) <= SECTION_S / 2
        bottom.plot(1e3 * (truth.gps_time_s.to_numpy()[rows] - t_mid), truth.speed_kmh.to_numpy()[rows], color="black",
                    lw=0.8, label="truth")
    bottom.set_xlabel(f"time from {t_mid - t0:.3f} s (ms)")
    bottom.set_ylabel("speed (km/h)")
    bottom.set_title("A 100 ms section at the steepest change of speed (every sample)")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


NORMALISED_COLUMNS = (("e_m", "east"), ("n_m", "north"), ("u_m", "up"), ("ve_mps", "v east"),
                      ("vn_mps", "v north"), ("speed_kmh", "speed"))


def error_over_sigma(solutions: dict[str, pd.DataFrame], truth: pd.DataFrame, path) -> Path:
    """Histograms of error/σ per column and estimator (every sample) against the N(0, 1) density."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    bins = np.linspace(-Z_CLIP, Z_CLIP, 51)
    for i, (name, table) in enumerate(solutions.items()):
        expected = truth_at(truth, table.gps_time_s.to_numpy())
        for ax, (column, label) in zip(axes.flat, NORMALISED_COLUMNS):
            z = (table[column].to_numpy() - expected[column].to_numpy()) / table[f"sd_{column}"].to_numpy()
            ax.hist(np.clip(z, -Z_CLIP, Z_CLIP), bins=bins, density=True, histtype="step", lw=1.2, label=name,
                    color=_style(name, i)["color"])
    grid = np.linspace(-Z_CLIP, Z_CLIP, 401)
    for ax, (column, label) in zip(axes.flat, NORMALISED_COLUMNS):
        ax.plot(grid, np.exp(-0.5 * grid**2) / np.sqrt(2 * np.pi), color="black", lw=1, label="N(0, 1)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("error / σ")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _runs(flags: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs of equal flags: (first index, last index, flag)."""
    edges = np.flatnonzero(np.diff(flags.astype(int))) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges - 1, [flags.size - 1]])
    return [(int(a), int(b), bool(flags[a])) for a, b in zip(starts, stops)]


def slips_and_fixes(pre: Preprocessed, path) -> Path:
    """Per satellite, when it was tracked with fixed or float ambiguities and where slips were found;
    below, satellites and fixed satellites per epoch."""
    plt = _pyplot()
    m = pre.measurements[pre.measurements.freq == 1]
    epochs = pre.epochs
    t0 = float(epochs.gps_time_s.iloc[0])
    interval = float(pre.facts.interval_s) if len(epochs) > 1 else 1.0
    sats = sorted(m.sat.unique())
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 3 + 0.3 * len(sats)), sharex=True,
                                      gridspec_kw=dict(height_ratios=[max(len(sats), 3), 3]))
    for row, sat in enumerate(sats):
        track = m[m.sat == sat]
        t = track.gps_time_s.to_numpy() - t0
        gap = np.concatenate([[False], gaps_after(t, interval)])
        segment = np.cumsum(gap)
        for s in np.unique(segment):
            inside = segment == s
            for a, b, fixed in _runs(track.fixed.to_numpy()[inside]):
                ts = t[inside]
                top.broken_barh([(ts[a], max(ts[b] - ts[a], interval))], (row - 0.35, 0.7),
                                color="tab:green" if fixed else "tab:gray")
    by_row = {sat: i for i, sat in enumerate(sats)}
    for slip in pre.slips:
        if slip.sat in by_row:
            top.plot(slip.gps_time_s - t0, by_row[slip.sat], "x", color="tab:red", ms=9, mew=2)
            top.annotate(f"{slip.l1_cycles:+d}/{slip.l2_cycles:+d}",
                         (slip.gps_time_s - t0, by_row[slip.sat]), xytext=(4, 5), textcoords="offset points",
                         fontsize=7, color="tab:red")
    top.set_yticks(range(len(sats)), labels=sats)
    top.set_ylim(-0.7, len(sats) - 0.3)
    top.set_title(f"Tracking: green fixed, grey float; red × a slip (L1/L2 cycles), {len(pre.slips)} in all")
    t = epochs.gps_time_s.to_numpy() - t0
    bottom.step(t, epochs.n_sats, where="post", color="tab:gray", label="satellites")
    bottom.step(t, epochs.n_fixed, where="post", color="tab:green", label="fixed satellites")
    for a, b, fixed in _runs(epochs.fixed.to_numpy()):
        if not fixed:
            bottom.axvspan(t[a], t[b] + interval, color="tab:red", alpha=0.15, lw=0)
    bottom.set_ylim(0, int(epochs.n_sats.max()) + 1)
    bottom.set_ylabel("per epoch")
    bottom.set_xlabel(f"time since {t0:.3f} GPS s (s); red shading: epochs without a fix")
    bottom.legend(fontsize=8, loc="lower left")
    for ax in (top, bottom):
        ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _save(fig, path)


def structure_function(tuning, folder) -> Path:
    """Fig. 1 analogue: ``phasefusion.tuning.write_plots`` (structure functions and the Gauss–Markov fit)."""
    return tuning_plots(tuning, folder)[0]


def sky_plot(pre: Preprocessed, folder) -> list[Path]:
    """The sky plot and the phase residuals of ``phasefusion.gnss.qc.write_plots``."""
    return qc_plots(pre, folder)
