"""The installed distribution claims one import name, ``phasefusion``, and nothing else."""

import importlib.metadata
import site
import subprocess
import sys

import pytest

IMPORT_NAME = "phasefusion"
# the folders the repository keeps at its top, installed as subpackages of IMPORT_NAME
SUBPACKAGE_FOLDERS = ("kalman_baseline", "smoother", "eval")


def _top_level_names(dist: importlib.metadata.Distribution) -> set[str]:
    """Import names the distribution installs: its top_level.txt, its files, an editable finder's map."""
    names = set((dist.read_text("top_level.txt") or "").split())
    for path in dist.files or []:
        top = path.parts[0]
        if top.endswith((".dist-info", ".pth")) or top.startswith("__editable__") or top in ("..", "__pycache__"):
            continue
        names.add(top.removesuffix(".py"))
    for path in dist.files or []:  # an editable install maps import names to folders in a finder module
        if path.name.startswith("__editable__") and path.name.endswith("_finder.py"):
            namespace: dict = {}
            exec(compile(path.locate().read_text(), str(path), "exec"), namespace)
            names.update(name.split(".")[0] for name in namespace.get("MAPPING", {}))
    return names


def test_the_distribution_installs_exactly_one_import_name():
    # the installed record, not the checkout's phasefusion.egg-info that the current directory shows
    installed = [d for d in importlib.metadata.distributions(name="phasefusion", path=site.getsitepackages())]
    assert len(installed) == 1, "phasefusion is not installed (pip install -e .)"
    dist = installed[0]
    assert _top_level_names(dist) == {IMPORT_NAME}


@pytest.mark.parametrize("folder", SUBPACKAGE_FOLDERS)
def test_each_folder_imports_under_the_one_name_and_not_on_its_own(tmp_path, folder):
    # -I: no current directory, PYTHONPATH or user site on sys.path; only what is installed
    probe = (f"import importlib.util as u; import {IMPORT_NAME}.{folder}; "
             f"print(u.find_spec({folder!r}) is None)")
    done = subprocess.run([sys.executable, "-I", "-c", probe], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "True", f"`import {folder}` resolves outside {IMPORT_NAME}"
