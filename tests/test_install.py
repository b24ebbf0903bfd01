"""A regular (non-editable) install is whole: the shipped infants, the URDF, py.typed.

``pip install --no-deps --no-build-isolation --target DIR`` builds a wheel of the
repository and unpacks it into DIR (the dependencies are this interpreter's); the
package is then imported from DIR alone, in a subprocess whose working directory is
elsewhere, so neither the repository nor an editable install can stand in for it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

CHECK = """
import sys
from pathlib import Path
import imagery
from imagery import shipped
from imagery.infant import Infant
target = Path(sys.argv[1]).resolve()
assert Path(imagery.__file__).resolve().is_relative_to(target), imagery.__file__
infant = Infant.load(shipped.path(22))
assert infant.age_months == 22 and infant.skills
assert (Path(imagery.__file__).parent / "py.typed").exists()
print("ok", shipped.path(22).relative_to(target), len(infant.skills))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if shutil.which("pip") is None and subprocess.run([sys.executable, "-m", "pip", "--version"], capture_output=True).returncode:
        pytest.skip("pip is not available")
    work = tmp_path_factory.mktemp("install")
    source = work / "source"
    # A copy without build leftovers (build/, *.egg-info) so the wheel is built from the tree.
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".git", "build", "*.egg-info", "runs", ".ci-venv", ".venv", "__pycache__", ".pytest_cache", "notebooks", "docs"))
    target = work / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target", str(target), str(source)],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    return target


def test_shipped_infants_load_after_a_plain_install(installed, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(installed), "PYTHONWARNINGS": "ignore"}
    done = subprocess.run([sys.executable, "-c", CHECK, str(installed)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("ok imagery/checkpoints/infant-22m.safetensors"), done.stdout
    for age in (14, 16, 18, 20, 22):
        assert (installed / "imagery" / "checkpoints" / f"infant-{age}m.safetensors").is_file()
    assert (installed / "imagery" / "urdf" / "icub_right_arm_rake.urdf").is_file()
