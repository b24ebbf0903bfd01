"""A job runner for the worker-death tests: it kills its own worker process for one infant.

``imagery.experiment.runner._local`` submits ``imagery.experiment.runner.run_job`` to spawned worker
processes.  A test replaces that name in the parent (``monkeypatch.setattr``) with
:func:`run_job` below.  Pickle sends a function by reference (its module and name), and
spawned workers get the parent's ``sys.path`` and environment, so the workers import
this module and run this function.

The victim is the first infant any worker starts (whatever order ``_local`` submits
them in): it is recorded in ``$IMAGERY_TEST_DIE_DIR/victim`` and its worker SIGKILLs
itself, on every try, or only on the first when ``IMAGERY_TEST_DIE_ONCE`` is set (a
transient crash; ``$IMAGERY_TEST_DIE_DIR/died`` then marks that it happened).  Every
other infant runs the real :func:`imagery.experiment.run_job`.
"""

from __future__ import annotations

import os
import signal
import tempfile
from pathlib import Path

from imagery import experiment

_real_run_job = experiment.run_job  # captured at import, before any test patches the name


def _victim(folder: Path, name: str) -> str:
    """The first name offered becomes the victim (atomically, across processes)."""
    path = folder / "victim"
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".victim.")
    with os.fdopen(fd, "w") as f:
        f.write(name)
    try:
        os.link(tmp, path)  # fails if another worker got there first
    except FileExistsError:
        pass
    finally:
        os.unlink(tmp)
    return path.read_text()


def run_job(config, job):
    folder = os.environ.get("IMAGERY_TEST_DIE_DIR")
    if folder and _victim(Path(folder), job.name) == job.name:
        died = Path(folder) / "died"
        if not (os.environ.get("IMAGERY_TEST_DIE_ONCE") and died.exists()):
            died.write_text(job.name)
            os.kill(os.getpid(), signal.SIGKILL)
    return _real_run_job(config, job)
