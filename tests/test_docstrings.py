"""Docstrings are contracts: short module docstrings, and no measured figure or history in the code.

Measured figures, seeds and dates belong in docs/validation.md (with the command that regenerates
them) and docs/decisions.md; a docstring that quotes them goes stale the day the code improves.
"""

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_FOLDERS = ("phasefusion", "kalman_baseline", "smoother", "eval")
MAX_MODULE_DOCSTRING_LINES = 15
# a seed and a measured figure (a decimal, a percentage, an exponent) in one sentence, or a date
_FIGURE = r"(?:\d\.\d|\d\s*%|\de-?\d)"
_SEED = r"\bseeds?\s+\d"
MEASURED = re.compile(rf"{_SEED}[^.\n]*?{_FIGURE}|{_FIGURE}[^.\n]*?{_SEED}|\b20\d\d-\d\d-\d\d\b", re.IGNORECASE)


def _files():
    return sorted(p for folder in PACKAGE_FOLDERS for p in (ROOT / folder).rglob("*.py"))


def _texts(source: str):
    """(line, text) of every docstring and comment of a module."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "lineno", 1), doc
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            yield token.start[0], token.string


def measured_quotes(source: str) -> list[str]:
    """Each place a docstring or comment quotes a seed's measured figure or a date."""
    return [f"line {line}: …{text[max(0, m.start() - 20):m.end() + 20]}…".replace("\n", " ")
            for line, text in _texts(source) for m in MEASURED.finditer(text)]


def test_the_scan_sees_the_package():
    assert len(_files()) > 60


def test_no_module_docstring_is_longer_than_fifteen_lines():
    long = {}
    for path in _files():
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")), clean=False)
        if doc and len(doc.splitlines()) > MAX_MODULE_DOCSTRING_LINES:
            long[str(path.relative_to(ROOT))] = len(doc.splitlines())
    assert not long, long


def test_no_docstring_or_comment_quotes_a_measured_figure():
    found = []
    for path in _files():
        found += [f"{path.relative_to(ROOT)} {q}" for q in measured_quotes(path.read_text(encoding="utf-8"))]
    assert not found, "\n".join(found)


@pytest.mark.parametrize("source, quoted", [
    ('"""On paper seed 3 this gave 0.954."""\n', True),
    ("x = 1  # 0.3 % better on city seeds 1-3\n", True),
    ('"""Thresholds revised 2026-12-13."""\n', True),
    ('"""Builds seed 0\'s plan."""\n', False),
    ("x = 1  # Monte Carlo of seeds 0 … runs-1\n", False),
    ('"""A 9/7 slip changes the combination by 3.17 mm."""\n', False),
])
def test_the_scan_tells_a_measurement_from_a_fact(source, quoted):
    assert bool(measured_quotes(source)) is quoted
