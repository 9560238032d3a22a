"""``report.html``: one self-contained page (figures as base64 PNG data URIs, inline CSS, no network).

Sections: run facts; the speed's expanded uncertainty U95 beside the paper's ±0.2 km/h; against the
truth (when there is one) the k = 2 coverage table (``id="coverage"``) and the same per driving
regime (``id="coverage-regimes"``), the error table (``id="rms"``) and the NEES table with its χ²
bands (``id="nees"``); the estimators against each other (``id="differences"``), their σ and status;
then every figure with its caption. Plain HTML5 that any browser (headless Chromium included)
renders without scripts.
"""

from __future__ import annotations

import base64
import html
import os
from pathlib import Path

from phasefusion.atomic import atomic_path
from phasefusion.errors import PhasefusionError
from phasefusion.kalman_baseline.solve import u95_context
from phasefusion.eval.metrics import REGIMES, STANDING_SPEED_KMH
from phasefusion.rules import HONEST_COVERAGE, MANOEUVRE_ACCELERATION_MPS2, PAPER_U95_SPEED_KMH
from phasefusion.tables import QUANTITY_COLUMNS

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
COVERAGE_MARK = (0.90, 0.99)  # cells outside are marked: σ too small below, too large above
# column → (label, factor to the shown unit, shown unit)
UNITS = {"e_m": ("east", 1e3, "mm"), "n_m": ("north", 1e3, "mm"), "u_m": ("up", 1e3, "mm"),
         "ve_mps": ("v east", 1e3, "mm/s"), "vn_mps": ("v north", 1e3, "mm/s"), "vu_mps": ("v up", 1e3, "mm/s"),
         "ae_mps2": ("a east", 1.0, "m/s²"), "an_mps2": ("a north", 1.0, "m/s²"), "au_mps2": ("a up", 1.0, "m/s²"),
         "speed_kmh": ("speed", 1.0, "km/h")}

CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1300px; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td.name, th.name { text-align: left; }
td.low { background: #f8d0d0; } td.high { background: #fbeec0; } td.ok { background: #d8f0d8; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; margin-top: 0.3em; }
p.note { font-size: 0.9em; color: #444; }
"""


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _number(value, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.3f}" if abs(value) >= 1e5 else f"{value:.{digits}g}"
    return str(value)


def _table(table_id: str, header: list[str], rows: list[list[tuple[str, str]]]) -> str:
    """rows: lists of (text, css class) cells; the first cell of a row is its name."""
    name_class = ' class="name"'
    head = "".join(f"<th{name_class if i == 0 else ''}>{_e(h)}</th>" for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="{cls}">{_e(text)}</td>' if cls else f"<td>{_e(text)}</td>"
                                    for text, cls in row) + "</tr>\n" for row in rows)
    return f'<table id="{table_id}">\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}</tbody>\n</table>\n'


def _facts_section(facts: dict) -> str:
    rows = [[(str(k), "name"), (", ".join(map(str, v)) if isinstance(v, (list, tuple)) else _number(v, 6), "name")]
            for k, v in facts.items()]
    return "<h2>Run</h2>\n" + _table("facts", ["fact", "value"], rows)


def _u95_section(estimators: dict, untuned: bool) -> str:
    """U95 of speed per estimator beside the paper's figure; with the untuned defaults, a note that
    their σ are conservative starting values and the comparison says nothing (``u95_context``)."""
    rows = []
    for name, m in estimators.items():
        u95 = m["u95_speed_kmh"]
        rows.append([(name, "name"), (f"±{u95:.3f}", "ok" if u95 <= PAPER_U95_SPEED_KMH else "high"),
                     (f"±{PAPER_U95_SPEED_KMH:.1f}", "")])
    return ("<h2>Speed: expanded uncertainty</h2>\n"
            '<p class="note">U95 = median over the samples of 2σ(speed) (k = 2), km/h, beside the paper\'s '
            "figure for its own drive." + (f" This run used the {_e(u95_context(True))}." if untuned else "")
            + "</p>\n"
            + _table("u95", ["estimator", "U95 speed (km/h)", "the paper (km/h)"], rows))


def _coverage_class(value: float, band=None) -> str:
    """"low", "ok" or "high" against the band an honest estimator's coverage falls in on this run
    (``phasefusion.eval.metrics.coverage_band``), or COVERAGE_MARK where the figures carry none."""
    low, high = COVERAGE_MARK if band is None else band
    return "low" if value < low else "high" if value > high else "ok"


def _coverage_cell(figures: dict):
    value, band = figures["coverage_k2"], figures.get("coverage_k2_band")
    text = f"{100 * value:.1f} %" + ("" if band is None else f" [{100 * band[0]:.0f}–{100 * band[1]:.0f}]")
    return text, _coverage_class(value, band)


def _truth_sections(estimators: dict) -> str:
    names = list(estimators)
    coverage = [[(UNITS[c][0], "name")] + [_coverage_cell(estimators[n]["columns"][c]) for n in names]
                for c in QUANTITY_COLUMNS]
    errors = []
    for c in QUANTITY_COLUMNS:
        label, factor, unit = UNITS[c]
        for n in names:
            f = estimators[n]["columns"][c]
            errors.append([(f"{label} ({unit})", "name"), (n, "name")]
                          + [(_number(factor * f[k]), "") for k in ("rms", "max", "bias", "median_sd")])
    regimes = _regime_section(estimators)
    nees = []
    for n in names:
        for block, b in estimators[n]["nees"].items():
            inside = b["lower"] <= b["mean"] <= b["upper"]
            verdict = "inside" if inside else ("below: σ too large" if b["mean"] < b["lower"] else "above: σ too small")
            nees.append([(n, "name"), (block, "name"), (f"{b['mean']:.3f}", "ok" if inside else "low"),
                         (f"{b['lower']:.3f} … {b['upper']:.3f}", ""), (_number(b["dof"]), ""),
                         (_number(b["correlation_time_s"]), ""), (verdict, "name")])
    return (
        "<h2>k = 2 coverage against the truth</h2>\n"
        f'<p class="note">Share of samples with |error| ≤ 2σ; {100 * HONEST_COVERAGE:.2f} % for Gaussian errors of '
        f"the stated σ. In brackets, where an honest estimator's share falls on this run with 95 % "
        f"probability: errors persist for seconds, so a run holds fewer independent samples than it has "
        f"rows. Red below that band (σ too small), yellow above it (σ too large).</p>\n"
        + _table("coverage", ["quantity"] + names, coverage)
        + regimes
        + "<h2>Errors against the truth</h2>\n"
        + _table("rms", ["quantity", "estimator", "RMS", "max |error|", "bias", "median σ"], errors)
        + "<h2>NEES</h2>\n"
        '<p class="note">Diagonal NEES per block (Σ e²/σ² of the three components, marginal variances), its mean over '
        "the samples and the two-sided 95 % χ² band of that mean, computed on the effective number of independent "
        "samples (samples / integrated autocorrelation time of the NEES series; dof = 3 × that number). "
        "Expected mean: 3.</p>\n"
        + _table("nees", ["estimator", "block", "mean", "95 % band", "dof", "correlation time (s)", "verdict"], nees))


def _regime_section(estimators: dict) -> str:
    """The coverage per driving regime (``phasefusion.eval.metrics.REGIMES``) of the estimators that
    record them: one row per estimator and regime with samples, or nothing when no estimator's run
    holds two of the four disjoint regimes (standing, cruising, braking-accelerating, turning)."""
    split = {n: f["regimes"] for n, f in estimators.items() if "regimes" in f}
    disjoint = [r for r in REGIMES if r != "moving"]
    if not any(sum(bool(r.get(regime, {}).get("samples")) for regime in disjoint) >= 2 for r in split.values()):
        return ""
    header = ["estimator", "regime", "samples"] + [UNITS[c][0] for c in QUANTITY_COLUMNS]
    rows = []
    for name, regimes in split.items():
        for regime in REGIMES:
            figures = regimes.get(regime, {"samples": 0})
            if not figures["samples"]:
                continue
            rows.append([(name, "name"), (regime, "name"), (str(figures["samples"]), "")]
                        + [(f"{100 * figures['columns'][c]['coverage_k2']:.1f} %",
                            _coverage_class(figures["columns"][c]["coverage_k2"])) for c in QUANTITY_COLUMNS])
    return ("<h3>Per driving regime</h3>\n"
            f'<p class="note">The same share over the samples of each regime of the truth: standing below '
            f"{STANDING_SPEED_KMH:.2f} km/h; moving, and its three parts: turning where the horizontal acceleration "
            f"across the course reaches {MANOEUVRE_ACCELERATION_MPS2:g} m/s², braking-accelerating where the one "
            f"along it does, cruising otherwise. A coverage near 95 % can blend a σ too large at a standstill or "
            f"on the cruise with one too small in the manoeuvres. Marked outside "
            f"{100 * COVERAGE_MARK[0]:.0f}–{100 * COVERAGE_MARK[1]:.0f} %.</p>\n"
            + _table("coverage-regimes", header, rows))


def _comparison_sections(comparison: dict) -> str:
    rows = []
    for pair in comparison["differences"].values():
        for c in QUANTITY_COLUMNS:
            label, factor, unit = UNITS[c]
            f = pair["columns"][c]
            rows.append([(f"{pair['a']} − {pair['b']}", "name"), (f"{label} ({unit})", "name"),
                         (_number(factor * f["rms"]), ""), (_number(factor * f["max"]), ""),
                         (_number(f["rms_over_combined_sd"]), ""), (_number(f["max_over_combined_sd"]), "")])
    out = ""
    if rows:
        out += ("<h2>Estimators against each other</h2>\n"
                '<p class="note">Differences at common samples; normalised by the combined σ √(σa² + σb²), which '
                "assumes independent errors. A smoother uses all of the filter's data and more, so for that pair the "
                "difference's variance is σ_filter² − σ_smoother² and the normalised figures sit below one.</p>\n"
                + _table("differences", ["pair", "quantity", "RMS", "max", "RMS / combined σ", "max / combined σ"],
                         rows))
    sd_rows = []
    for name, summary in comparison["sd"].items():
        for c in QUANTITY_COLUMNS:
            label, factor, unit = UNITS[c]
            s = summary[f"sd_{c}"]
            sd_rows.append([(name, "name"), (f"{label} ({unit})", "name"), (_number(factor * s["median"]), ""),
                            (_number(factor * s["p95"]), "")])
    out += "<h2>Uncertainties</h2>\n" + _table("sd", ["estimator", "quantity", "median σ", "95th percentile σ"],
                                               sd_rows)
    words = list(next(iter(comparison["status"].values())))
    status_rows = [[(name, "name")] + [(str(counts[w]), "") for w in words]
                   for name, counts in comparison["status"].items()]
    return out + "<h2>Status of the samples</h2>\n" + _table("status", ["estimator"] + words, status_rows)


def _figure(path: Path, caption: str) -> str:
    data = Path(path).read_bytes()
    if not data.startswith(PNG_SIGNATURE):
        raise PhasefusionError(path, "not a PNG image: the report embeds PNG figures only")
    uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    return f'<figure>\n<img src="{uri}" alt="{_e(caption)}">\n<figcaption>{_e(caption)}</figcaption>\n</figure>\n'


def write_report(folder: str | os.PathLike, metrics: dict, figures, facts: dict) -> Path:
    """Write ``folder/report.html`` (atomically) and return its path.

    Args:
        folder: output folder (created if needed).
        metrics: {"estimators": {name: {"columns": {col: {"median_sd", and against the truth "rms",
            "max", "bias", "coverage_k2"}}, "u95_speed_kmh", and against the truth "nees"}},
            "truth": bool, "comparison": ``phasefusion.eval.metrics.without_truth`` output (optional)}.
        figures: (path, caption) pairs of PNG files, in the order shown.
        facts: run facts, name → value, shown as a table.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    estimators = metrics["estimators"]
    title = f"phasefusion compare: {facts.get('run', '')}"
    parts = [f"<h1>{_e(title)}</h1>\n", _facts_section(facts), _u95_section(estimators, facts.get("model_untuned", False))]
    if metrics.get("truth"):
        parts.append(_truth_sections(estimators))
    else:
        parts.append('<p class="note">This run has no [truth]: coverage, errors and NEES need one '
                     "(simulated drives have it).</p>\n")
    if metrics.get("comparison"):
        parts.append(_comparison_sections(metrics["comparison"]))
    parts.append("<h2>Figures</h2>\n")
    parts.extend(_figure(path, caption) for path, caption in figures)
    page = ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{_e(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n{''.join(parts)}</body>\n</html>\n")
    path = folder / "report.html"
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path
