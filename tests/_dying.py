"""A job runner for the worker-death tests: it kills its own worker process for one infant.

``imagery.experiment._local`` submits ``imagery.experiment.run_job`` to spawned worker
processes.  A test replaces that name in the parent (``monkeypatch.setattr``) with
:func:`run_job` below.  Pickle sends a function by reference (its module and name), and
spawned workers get the parent's ``sys.path`` and environment, so the workers import
this module and run this function.  It runs the real runner for every infant but the
one named by ``IMAGERY_TEST_DIE``, whose worker SIGKILLs itself: always, or only on
its first try when ``IMAGERY_TEST_DIE_ONCE`` names a marker file (a transient crash).
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

from imagery import experiment

_real_run_job = experiment.run_job  # captured at import, before any test patches the name


def run_job(config, job):
    if job.name == os.environ.get("IMAGERY_TEST_DIE"):
        once = os.environ.get("IMAGERY_TEST_DIE_ONCE")
        if not once or not Path(once).exists():
            if once:
                Path(once).write_text(job.name)
            os.kill(os.getpid(), signal.SIGKILL)
    return _real_run_job(config, job)
