"""A job runner for the failure and interrupt tests: chosen infants fail, or never finish.

Like ``tests/_dying.py``, a test (or this module run as a script, in a subprocess)
replaces ``imagery.experiment.runner.run_job`` with :func:`run_job`; the spawned workers
import this module by name (pickle sends functions by reference).

* The infants named in ``$IMAGERY_TEST_FAIL`` (comma-separated) raise
  ``ValueError("injected failure")``: an infant that fails with an error of its own.
* Those in ``$IMAGERY_TEST_STALL`` write ``$IMAGERY_TEST_STALL_DIR/started-<name>``
  and sleep for an hour: an interrupt then always arrives in the middle of a long
  infant, whatever the machine's load.

Every other infant runs the real :func:`imagery.experiment.run_job`.

``python tests/_faulty.py ARGS...`` runs ``imagery ARGS...`` with the patch.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from imagery import experiment

_real_run_job = experiment.run_job  # captured at import, before any test patches the name


def _named(variable: str, name: str) -> bool:
    return name in os.environ.get(variable, "").split(",")


def run_job(config, job):
    if _named("IMAGERY_TEST_FAIL", job.name):
        raise ValueError(f"injected failure of {job.name}")
    if _named("IMAGERY_TEST_STALL", job.name):
        folder = os.environ.get("IMAGERY_TEST_STALL_DIR")
        if folder:
            (Path(folder) / f"started-{job.name}").write_text(str(os.getpid()))
        time.sleep(3600)
    return _real_run_job(config, job)


if __name__ == "__main__":
    from imagery.cli import main

    experiment.runner.run_job = run_job
    sys.exit(main(sys.argv[1:]))
