"""A job runner for the worker-death tests: it kills its own worker process for one infant.

``imagery.experiment._local`` submits ``imagery.experiment.run_job`` to spawned worker
processes.  A test replaces that name in the parent (``monkeypatch.setattr``) with
:func:`run_job` below.  Pickle sends a function by reference (its module and name), and
spawned workers get the parent's ``sys.path`` and environment, so the workers import
this module and run this function.  It runs the real runner for every infant but the
one named by ``IMAGERY_TEST_DIE``, whose worker SIGKILLs itself:

* always, or only on its first try when ``IMAGERY_TEST_DIE_ONCE`` names a marker file
  (a transient crash);
* when ``IMAGERY_TEST_STARTED`` names a folder, every job leaves ``<pid>-<job>`` there
  as it starts, and the dying job waits (up to a minute) until another job is running
  in a live worker before it dies, so that the death always hits a pool with
  innocent work in flight (no race on which job gets there first).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from imagery import experiment

_real_run_job = experiment.run_job  # captured at import, before any test patches the name


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_for_sibling(folder: Path, me: str) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        for marker in folder.iterdir():
            pid, _, job = marker.name.partition("-")
            if job != me and int(pid) != os.getpid() and _alive(int(pid)):
                time.sleep(0.5)  # let it get properly under way
                return
        time.sleep(0.05)


def run_job(config, job):
    started = os.environ.get("IMAGERY_TEST_STARTED")
    if started:
        (Path(started) / f"{os.getpid()}-{job.name}").touch()
    if job.name == os.environ.get("IMAGERY_TEST_DIE"):
        once = os.environ.get("IMAGERY_TEST_DIE_ONCE")
        if not once or not Path(once).exists():
            if once:
                Path(once).write_text(job.name)
            if started:
                _wait_for_sibling(Path(started), job.name)
            os.kill(os.getpid(), signal.SIGKILL)
    return _real_run_job(config, job)
