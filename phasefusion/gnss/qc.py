"""Quality report of a preprocessed run: the figures `phasefusion qc` prints, and its plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from .preprocess import Preprocessed


def summary(pre: Preprocessed) -> dict:
    """The QC figures as JSON-able values (``PreprocessFacts.to_json``); the keys ``epochs``,
    ``satellites``, ``slips`` and ``fix_ratio`` are a contract."""
    return pre.facts.to_json()


def residuals_at_epoch_baselines(pre: Preprocessed, rows):
    """Phase minus |s_rov - r| - |s_ref| at each row's epoch-wise fixed baseline r (τ still in), m,
    and the unit line of sight (m, 3) from r: what a residual analysis of the measurement table needs."""
    base = pre.epochs[["e_m", "n_m", "u_m"]].to_numpy()[rows.epoch.to_numpy()]
    to_rover_sat = rows[["sat_rov_e_m", "sat_rov_n_m", "sat_rov_u_m"]].to_numpy() - base
    range_rov = np.linalg.norm(to_rover_sat, axis=1)
    range_ref = np.linalg.norm(rows[["sat_ref_e_m", "sat_ref_n_m", "sat_ref_u_m"]].to_numpy(), axis=1)
    return rows.phase_m.to_numpy() - (range_rov - range_ref), to_rover_sat / range_rov[:, None]


def phase_residuals_m(pre: Preprocessed):
    """Per fixed L1 row: the corrected phase minus the range at the epoch-wise baseline, τ removed.

    τ is removed as the epoch's mean over its fixed satellites, so these are residuals of the
    satellites against each other (what double differences see). Returns (table rows, residuals).
    """
    m = pre.measurements
    rows = m[(m.freq == 1) & m.fixed].copy()
    rows["residual_m"] = residuals_at_epoch_baselines(pre, rows)[0]
    rows["residual_m"] -= rows.groupby("epoch")["residual_m"].transform("mean")
    return rows


def write_plots(pre: Preprocessed, folder: str | Path) -> list[Path]:
    """Sky plot and per-satellite residual plot as PNG files in ``folder``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    m = pre.measurements[pre.measurements.freq == 1]
    written = []

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    for sat, track in m.groupby("sat"):
        ax.plot(track.azimuth_rad, 90 - np.degrees(track.elevation_rad), lw=1.5, label=sat)
        end = track.iloc[-1]
        ax.annotate(sat, (end.azimuth_rad, 90 - np.degrees(end.elevation_rad)), fontsize=7)
        slipped = track[track.slip]
        ax.plot(slipped.azimuth_rad, 90 - np.degrees(slipped.elevation_rad), "kx", ms=7)
    ax.set_rlim(0, 90)
    ax.set_yticks([0, 30, 60, 90], labels=["90°", "60°", "30°", "0°"])
    ax.set_title("Sky plot (rover); × where a slip was found")
    written.append(_save(fig, folder / "skyplot.png"))
    plt.close(fig)

    rows = phase_residuals_m(pre)
    fig, ax = plt.subplots(figsize=(10, 5))
    t0 = pre.epochs.gps_time_s.iloc[0]
    for sat, series in rows.groupby("sat"):
        ax.plot(series.gps_time_s - t0, 1e3 * series.residual_m, ".", ms=2, label=sat)
    ax.set_xlabel("time since first epoch (s)")
    ax.set_ylabel("L1 phase residual (mm)")
    ax.set_title("Per-satellite residuals of fixed L1 single differences (epoch mean removed)")
    ax.grid(alpha=0.3)
    ax.legend(ncol=6, fontsize=7, markerscale=4)
    written.append(_save(fig, folder / "residuals.png"))
    plt.close(fig)
    return written


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    return path
