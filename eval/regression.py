"""Regression drives: a versioned set of short simulated drives with thresholds, in one file.

``eval/regression_drives.toml`` lists each drive (scenario, seed, duration, estimators) with the
figures it must reach: ``max`` bounds (RMS of a column, ``horizontal_rms_m``), ``min`` bounds
(``fix_ratio``), two-sided ``band`` bounds ``[low, high]`` (k=2 coverage of a column, the mean
NEES of a block: a σ grown or shrunk fails either way) and ``slips`` (every injected slip found,
no more). ``pytest -m regression`` runs them (tests/test_regression.py); a failing threshold says
the figure and the threshold. The thresholds are measured figures with a margin (the file says
which): tighten them when the estimators improve, never loosen them to make a change pass.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from phasefusion.eval.montecarlo import run_seed

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

DRIVES_FILE = Path(__file__).with_name("regression_drives.toml")
FORMAT_VERSION = 2  # 2: two-sided ``band`` bounds (a version-1 file has none and would check one side only)


@dataclass(frozen=True)
class Drive:
    """One regression drive and its thresholds: figure name → bound (``max``, ``min``) or
    → (low, high) (``band``, both inclusive)."""

    name: str
    scenario: str
    seed: int
    duration_s: float
    estimators: tuple
    max: dict = field(default_factory=dict)
    min: dict = field(default_factory=dict)
    slips: bool = False
    band: dict = field(default_factory=dict)


def _band(path, drive: str, figure: str, bound) -> tuple[float, float]:
    """A ``[low, high]`` bound of the file as a pair of floats, low ≤ high."""
    if not (isinstance(bound, list) and len(bound) == 2 and all(isinstance(b, (int, float)) for b in bound)
            and bound[0] <= bound[1]):
        raise ValueError(f"{path}: drive {drive}: band of {figure} must be [low, high] with low ≤ high, "
                         f"not {bound!r}")
    return float(bound[0]), float(bound[1])


def load_drives(path=DRIVES_FILE) -> list[Drive]:
    """The drives of a thresholds file (its ``version`` must be ``FORMAT_VERSION``)."""
    doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    if doc.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: version must be {FORMAT_VERSION}, not {doc.get('version')!r}")
    return [Drive(d["name"], d["scenario"], int(d["seed"]), float(d["duration_s"]), tuple(d["estimators"]),
                  dict(d.get("max", {})), dict(d.get("min", {})), bool(d.get("slips", False)),
                  {figure: _band(path, d["name"], figure, bound) for figure, bound in d.get("band", {}).items()})
            for d in doc["drive"]]


def figures(result: dict) -> dict:
    """Figure name → value from a Monte Carlo seed result (``phasefusion.eval.montecarlo.run_seed``'s file).

    Names: ``<estimator>.rms.<column>``, ``<estimator>.coverage_k2.<column>``,
    ``<estimator>.nees.<block>`` (the mean NEES of "position" or "velocity"),
    ``<estimator>.horizontal_rms_m``, ``fix_ratio``, ``slips_found``, ``slips_injected``.
    """
    out = {"fix_ratio": result["facts"]["fix_ratio"], "slips_found": result["facts"]["slips_found"],
           "slips_injected": result["facts"]["slips_injected"]}
    for name, metrics in result["estimators"].items():
        columns = metrics["columns"]
        for column, values in columns.items():
            out[f"{name}.rms.{column}"] = values["rms"]
            out[f"{name}.coverage_k2.{column}"] = values["coverage_k2"]
        for block, nees in metrics["nees"].items():
            out[f"{name}.nees.{block}"] = nees["mean"]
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
    for name, (low, high) in drive.band.items():
        value = values[name]
        if not low <= value <= high:
            side = "below" if value < low else "above" if value > high else "outside"
            lines.append(f"{drive.name}: {name} = {value:.6g}, {side} its band [{low:g}, {high:g}]")
    if drive.slips and values["slips_found"] != values["slips_injected"]:
        lines.append(f"{drive.name}: slips_found = {values['slips_found']}, threshold = the "
                     f"{values['slips_injected']} injected")
    return lines


def run_drive(drive: Drive) -> dict:
    """Simulate, preprocess, estimate and score one drive; its figures."""
    with tempfile.TemporaryDirectory(prefix=f"regression-{drive.name}-") as folder:
        path = run_seed(drive.scenario, drive.seed, drive.duration_s, folder, drive.estimators)
        return figures(json.loads(Path(path).read_text(encoding="utf-8")))


def main(argv=None) -> int:
    """``python -m phasefusion.eval.regression [drive ...]``: each drive's figures and missed
    thresholds as JSON (every drive of the file when none is named); 1 when a threshold is missed."""
    names = sys.argv[1:] if argv is None else list(argv)
    drives = load_drives()
    unknown = sorted(set(names) - {d.name for d in drives})
    if unknown:
        print(f"unknown drive {', '.join(unknown)}; known: {', '.join(d.name for d in drives)}", file=sys.stderr)
        return 2
    missed = False
    for drive in drives:
        if names and drive.name not in names:
            continue
        values = run_drive(drive)
        problems = failures(drive, values)
        missed = missed or bool(problems)
        print(json.dumps({"drive": drive.name, "figures": values, "failures": problems}, indent=1), flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
