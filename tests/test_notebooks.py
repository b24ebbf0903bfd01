"""The notebooks run top to bottom, headless, and show something.

Each notebook in ``notebooks/`` is executed with nbclient in a fresh kernel, in
the notebooks' folder, with
``IMAGERY_NOTEBOOK_QUICK=1`` (notebook 02 runs a tiny experiment) and one torch
thread; nothing is written back.  The notebooks are committed *executed*, with
their figures (so that they read on a repository browser), by the same function::

    python tests/test_notebooks.py          # re-executes notebooks/*.ipynb in place

The kernel is always this interpreter: its kernelspec is written by ipykernel
into a temporary folder and is the only one the kernel manager looks at, so a
``python3`` kernel registered by the user for another environment (which would
otherwise take precedence over the venv's own) cannot hijack the test.
"""

from __future__ import annotations

import os
from pathlib import Path

import nbclient
import nbformat
import pytest
from ipykernel.kernelspec import write_kernel_spec
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from traitlets import default

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS = ROOT / "notebooks"
NAMES = ("01_meet_an_infant.ipynb", "02_development_curves.ipynb", "03_mental_imagery.ipynb", "04_gradient_vs_pibb.ipynb")
CELL_TIMEOUT = 300


def _this_interpreter(specs: Path):
    """A kernel manager class that finds only a ``python3`` kernelspec (written into ``specs``) running ``sys.executable``."""
    write_kernel_spec(specs / "python3")  # argv: [sys.executable, "-m", "ipykernel_launcher", "-f", ...]

    class ThisInterpreter(AsyncKernelManager):
        @default("kernel_spec_manager")
        def _only_this_interpreter(self):
            return KernelSpecManager(kernel_dirs=[str(specs)], ensure_native_kernel=False)

    return ThisInterpreter


@pytest.fixture(scope="module")
def kernel_manager_class(tmp_path_factory):
    return _this_interpreter(tmp_path_factory.mktemp("kernels"))


def execute(name: str, kernel_manager_class):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        kernel_manager_class=kernel_manager_class,
        timeout=CELL_TIMEOUT,
        allow_errors=False,
        resources={"metadata": {"path": str(NOTEBOOKS)}},  # the kernel's working directory
    )
    env = dict(os.environ, IMAGERY_NOTEBOOK_QUICK="1", OMP_NUM_THREADS="1", MPLBACKEND="module://matplotlib_inline.backend_inline")
    client.execute(env=env)  # raises CellExecutionError on the first failing cell
    return nb


def outputs(nb):
    return [out for cell in nb.cells if cell.cell_type == "code" for out in cell.get("outputs", [])]


def text_of(nb) -> str:
    parts = []
    for out in outputs(nb):
        if out.output_type == "stream":
            parts.append(out.text)
        elif out.output_type in ("execute_result", "display_data"):
            parts.append(out.get("data", {}).get("text/plain", ""))
    return "\n".join(parts)


def test_notebooks_are_committed_executed():
    """Every code cell was run, in order, and every notebook shows a figure."""
    for name in NAMES:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        nbformat.validate(nb)
        code = [cell for cell in nb.cells if cell.cell_type == "code"]
        assert [cell.execution_count for cell in code] == list(range(1, len(code) + 1)), f"{name}: execute it (python tests/test_notebooks.py)"
        assert not [out for out in outputs(nb) if out.output_type == "error"], name
        assert any("image/png" in out.get("data", {}) for out in outputs(nb)), f"{name}: no figure in the committed outputs"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, kernel_manager_class):
    nb = execute(name, kernel_manager_class)
    everything = outputs(nb)
    errors = [out for out in everything if out.output_type == "error"]
    assert not errors, f"{name}: {errors[0].ename}: {errors[0].evalue}"
    images = [out for out in everything if out.output_type in ("display_data", "execute_result") and "image/png" in out.get("data", {})]
    assert images, f"{name} produced no image"
    if name.startswith("04"):
        text = text_of(nb)
        assert "gradient:" in text and "PI^BB seed 0:" in text
    if name.startswith("01"):
        from imagery import shipped
        from imagery.infant import Infant

        infant = Infant.load(shipped.path(22))
        text = text_of(nb)
        assert infant.skills
        for skill in infant.skills:
            assert skill.event in text, f"{name}: its outputs do not mention the skill {skill.event!r}"
        assert "competence" in text and "attempt 1" in text


if __name__ == "__main__":
    import sys

    import tempfile

    manager = _this_interpreter(Path(tempfile.mkdtemp(prefix="imagery-kernels-")))
    for name in sys.argv[1:] or NAMES:
        executed = execute(name, manager)
        executed.metadata.pop("widgets", None)
        nbformat.write(executed, NOTEBOOKS / name)
        print(f"executed {NOTEBOOKS / name}")
