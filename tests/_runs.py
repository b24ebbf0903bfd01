"""One reduced experiment per test process, shared by test_cli, test_experiment and test_reliability.

:data:`REDUCED` keeps every kind of condition (both simulations, both children, both
postures, two ages, two training levels) with one infant each: three simulated
infants, a few seconds each.  :func:`reference` runs it once, uninterrupted, on one
local worker (``experiment.run(..., workers=1)``) into a temporary folder that lives
until the process exits; tests compare other runs against it and must not write to it
(copy it with :func:`copy` first).
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

from imagery import experiment
from imagery.config import DevelopmentConfig, InfantConfig
from imagery.motor import PIBBConfig

REDUCED = replace(experiment.quick_config(), infants=1, ages=(14, 22), training_levels=(0, 10), tests=2)

#: The cheapest real experiment (about a second per infant): two infants (one per simulation),
#: one condition level, one test, minimal play.  For the failure and interrupt tests, where
#: what matters is that infants finish, not what they learn.
CHEAP = experiment.ExperimentConfig(
    infants=1, ages=(14,), training_levels=(0,), im_training_trials=0, tests=1,
    infant=InfantConfig(development=DevelopmentConfig(
        exploration_batch=8, max_exploration_batches=2, epochs=1, min_epochs=1, competence_rollouts=1,
        c1_repeats=1, c2_repeats=1, som_repeats=1, pibb=PIBBConfig(n_samples=2))),
)


def scratch(prefix: str) -> Path:
    folder = Path(tempfile.mkdtemp(prefix=f"imagery-{prefix}-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


@lru_cache(maxsize=None)
def reference() -> Path:
    """The output folder of an uninterrupted run of :data:`REDUCED` (workers=1)."""
    out = scratch("reference") / "run"
    outcome = experiment.run(REDUCED, out, workers=1, progress=False)
    assert outcome["failed"] == {}, outcome["failed"]
    assert (outcome["done"], outcome["skipped"]) == (len(experiment.jobs(REDUCED)), 0)
    return out


def copy(to: Path) -> Path:
    """A private copy of the reference run (file times preserved)."""
    shutil.copytree(reference(), to)
    return to


def snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    """Every file under ``folder``: relative path -> (mtime_ns, bytes)."""
    folder = Path(folder)
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes()) for p in sorted(folder.rglob("*")) if p.is_file()}


def processes_in_group(group: int) -> list[int]:
    """Live (not zombie) processes of a process group."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == group and fields[0] != "Z":
                found.append(int(entry))
    return found
