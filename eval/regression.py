"""Regression drives: a versioned set of short simulated drives with thresholds, in one file.

``eval/regression_drives.toml`` lists each drive (scenario, seed, duration, estimators) with the
figures it must reach: ``max`` bounds (RMS of a column, ``horizontal_rms_m``), ``min`` bounds
(k=2 coverage of a column, ``fix_ratio``) and ``slips`` (every injected slip found, no more).
``pytest -m regression`` runs them (tests/test_regression.py); a failing threshold says the figure
and the threshold. The thresholds were set from measured figures with a margin (the file says
which) — tighten them when the estimators improve, never loosen them to make a change pass.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

DRIVES_FILE = Path(__file__).with_name("regression_drives.toml")


@dataclass(frozen=True)
class Drive:
    """One regression drive and its thresholds (figure name → bound)."""

    name: str
    scenario: str
    seed: int
    duration_s: float
    estimators: tuple
    max: dict = field(default_factory=dict)
    min: dict = field(default_factory=dict)
    slips: bool = False


def load_drives(path=DRIVES_FILE) -> list[Drive]:
    """The drives of a thresholds file (its ``version`` must be 1)."""
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    if doc.get("version") != 1:
        raise ValueError(f"{path}: version must be 1, not {doc.get('version')!r}")
    return [Drive(d["name"], d["scenario"], int(d["seed"]), float(d["duration_s"]), tuple(d["estimators"]),
                  dict(d.get("max", {})), dict(d.get("min", {})), bool(d.get("slips", False)))
            for d in doc["drive"]]


def figures(result: dict) -> dict:
    """Figure name → value from a Monte Carlo seed result (``phasefusion.eval.montecarlo.run_seed``'s file).

    Names: ``<estimator>.rms.<column>``, ``<estimator>.coverage_k2.<column>``,
    ``<estimator>.horizontal_rms_m``, ``fix_ratio``, ``slips_found``, ``slips_injected``.
    """
    out = {"fix_ratio": result["facts"]["fix_ratio"], "slips_found": result["facts"]["slips_found"],
           "slips_injected": result["facts"]["slips_injected"]}
    for name, metrics in result["estimators"].items():
        columns = metrics["columns"]
        for column, values in columns.items():
            out[f"{name}.rms.{column}"] = values["rms"]
            out[f"{name}.coverage_k2.{column}"] = values["coverage_k2"]
        out[f"{name}.horizontal_rms_m"] = math.hypot(columns["e_m"]["rms"], columns["n_m"]["rms"])
    return out


def failures(drive: Drive, values: dict) -> list[str]:
    """One line per threshold the drive misses: the figure, its value and the threshold."""
    lines = []
    for name, bound in drive.max.items():
        if not values[name] <= bound:
            lines.append(f"{drive.name}: {name} = {values[name]:.6g}, threshold ≤ {bound:g}")
    for name, bound in drive.min.items():
        if not values[name] >= bound:
            lines.append(f"{drive.name}: {name} = {values[name]:.6g}, threshold ≥ {bound:g}")
    if drive.slips and values["slips_found"] != values["slips_injected"]:
        lines.append(f"{drive.name}: slips_found = {values['slips_found']}, threshold = the "
                     f"{values['slips_injected']} injected")
    return lines


def run_drive(drive: Drive) -> dict:
    """Simulate, preprocess, estimate and score one drive; its figures."""
    from .montecarlo import run_seed

    with tempfile.TemporaryDirectory(prefix=f"regression-{drive.name}-") as folder:
        path = run_seed(drive.scenario, drive.seed, drive.duration_s, folder, drive.estimators)
        return figures(json.loads(Path(path).read_text(encoding="utf-8")))
