"""The package's layers point downward: a module imports only from its own layer or the layers below.

Bottom to top (``LAYERS``): the core model (constants, frames, time, rules, the state and measurement
models, the broadcast orbit) ← io (run files, tables, RINEX readers) ← GNSS and accelerometer
preprocessing ← simulation ← the estimation problem and its process schedule ← the estimators
(filter, smoothers) ← identification (likelihood, tune) ← evaluation ← the command line. An
import from a higher layer, or a function-local import across layers (an import cycle dodged), is a
defect; the command line alone imports inside its handlers, so that ``phasefusion --help`` starts
without loading the estimators.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "phasefusion"
# folder in the repository → the import name it is installed under (pyproject's package-dir)
FOLDERS = {"phasefusion": "phasefusion", "kalman_baseline": "phasefusion.kalman_baseline",
           "smoother": "phasefusion.smoother", "eval": "phasefusion.eval"}

LAYERS = (
    ("core", ("phasefusion", "phasefusion.constants", "phasefusion.errors", "phasefusion.atomic",
              "phasefusion.gpstime", "phasefusion.rules", "phasefusion.frames", "phasefusion.model",
              "phasefusion.measurements", "phasefusion.gnss.ephemeris", "phasefusion.statistics")),
    ("io", ("phasefusion.run", "phasefusion.tables", "phasefusion.gnss.rinex_header", "phasefusion.gnss.rinex_obs",
            "phasefusion.gnss.rinex_nav")),
    ("preprocessing", ("phasefusion.gnss", "phasefusion.accel_restore", "phasefusion.standstill",
                       "phasefusion.lever_arm", "phasefusion.accel_calibration")),
    ("simulation", ("phasefusion.sim",)),
    ("problem", ("phasefusion.problem", "phasefusion.schedule")),
    ("estimators", ("phasefusion.kalman_baseline", "phasefusion.smoother")),
    ("identification", ("phasefusion.likelihood", "phasefusion.tuning", "phasefusion.standstill_check")),
    ("eval", ("phasefusion.eval",)),
    ("cli", ("phasefusion.cli", "phasefusion.__main__")),
)
LAZY_LAYERS = ("cli",)  # may import inside functions (start-up time), downward only


def layer_of(module: str) -> int:
    """Index in ``LAYERS`` of a module: its longest listed prefix decides (``phasefusion.gnss.rinex_obs``
    is io although ``phasefusion.gnss`` is preprocessing)."""
    best, index = -1, None
    for i, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, index = len(prefix), i
    if index is None:
        raise KeyError(f"{module} belongs to no layer: add it to LAYERS")
    return index


def modules() -> dict[str, Path]:
    """Every module of the package, import name → file."""
    found = {}
    for folder, name in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join([name, *parts])] = path
    return found


def _imported(module: str, is_package: bool, node: ast.AST) -> list[str]:
    """The project modules an import statement names (relative imports resolved)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = module.split(".") if is_package else module.split(".")[:-1]
    if node.level:
        base = base[:len(base) - node.level + 1]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module
    # "from phasefusion.kalman_baseline import fast" names a module too
    return [target] + [f"{target}.{alias.name}" for alias in node.names]


def violations(module: str, source: str, is_package: bool = False) -> list[str]:
    """One line per import of ``module``'s source that breaks the layering."""
    own = layer_of(module)
    found = []

    def visit(node, local):
        for child in ast.iter_child_nodes(node):
            inside = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                names = [n for n in _imported(module, is_package, child) if n.split(".")[0] == PACKAGE]
                for target in names:
                    try:
                        other = layer_of(target)
                    except KeyError:
                        continue  # a name imported from a module, not a module
                    where = f"{module}:{child.lineno} imports {target}"
                    if other > own:
                        found.append(f"{where}: upward, {LAYERS[own][0]} → {LAYERS[other][0]}")
                    elif inside and other != own and LAYERS[own][0] not in LAZY_LAYERS:
                        found.append(f"{where}: inside a function, across layers ({LAYERS[own][0]} → "
                                     f"{LAYERS[other][0]})")
                    break  # the statement's module decides; its names are the same module's members
            visit(child, inside)

    visit(ast.parse(source), False)
    return found



def test_every_module_belongs_to_a_layer():
    found = modules()
    assert len(found) > 60  # the walk found the package, not an empty folder
    unplaced = []
    for module in found:
        try:
            layer_of(module)
        except KeyError as error:
            unplaced.append(str(error))
    assert not unplaced


def test_no_module_imports_upward_or_across_layers_inside_a_function():
    found = []
    for module, path in modules().items():
        found += violations(module, path.read_text(encoding="utf-8"), path.name == "__init__.py")
    assert not found, "\n".join(found)


@pytest.mark.parametrize("module, source, expected", [
    ("phasefusion.model", "from phasefusion.smoother.solve import smooth_run\n", "upward, core → estimators"),
    ("phasefusion.model", "from .schedule import process_schedule\n", "upward, core → problem"),
    ("phasefusion.kalman_baseline.fast", "from ..tuning import identify_run\n", "upward, estimators → identification"),
    ("phasefusion.tuning", "def f():\n    from phasefusion.kalman_baseline import fast\n",
     "inside a function, across layers (identification → estimators)"),
])
def test_a_planted_violation_is_found(module, source, expected):
    found = violations(module, source)
    assert len(found) == 1 and found[0].endswith(expected), found


@pytest.mark.parametrize("module, source", [
    ("phasefusion.smoother.graph", "from phasefusion.problem import EstimationProblem\n"),  # downward
    ("phasefusion.smoother.graph", "from .factors import PhaseMeasurement\n"),  # its own layer
    ("phasefusion.cli", "def main():\n    from phasefusion.smoother.solve import smooth_run\n"),  # lazy CLI
    ("phasefusion.eval.compare", "def f():\n    from .metrics import against_truth\n"),  # same layer
])
def test_allowed_imports_pass(module, source):
    assert violations(module, source) == []
