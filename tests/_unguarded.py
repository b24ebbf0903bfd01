"""A job runner whose stage A keeps every skill it learns, for the tests of an infant that becomes
non-finite although its config was accepted (tests/test_reliability.py).

A test replaces ``imagery.experiment.runner.run_job`` with :func:`run_job`; the workers import
this module by name (pickle sends functions by reference) and patch their own stage A.
"""

from __future__ import annotations

from imagery import experiment
from imagery.development import Development

_real_run_job = experiment.run_job  # captured at import, before any test patches the name


def keep_every_skill(self, mean, test, where):
    """:meth:`Development.discard_reason` that discards nothing."""
    return None


def run_job(config, job):
    Development.discard_reason = keep_every_skill  # type: ignore[method-assign]
    return _real_run_job(config, job)
