"""The experiment's designs: how infants are followed over the ages, one registered class each.

:class:`~imagery.experiment.cross_sectional.CrossSectional` (``"cross-sectional"``, the
default) develops a fresh infant per age; :class:`~imagery.experiment.longitudinal.Longitudinal`
(``"longitudinal"``) follows one infant through the ages.  ``ExperimentConfig.design``
names the one a run uses; the runner, the run folder and ``--resume`` go through this
interface only, so a new design (a learning-progress hypothesis, say) is one subclass of
:class:`Design` decorated with :func:`register`, in a module imported before its config is made.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .design import ExperimentConfig, Job

__all__ = ["Design", "DESIGNS", "register", "design_of", "write_figure"]


class Design:
    """A design: its jobs, what a worker does with one, how a finished one is checked, its outputs."""

    #: Its name in ``ExperimentConfig.design`` (TOML ``design = "..."``, ``--design``).
    name: ClassVar[str] = ""

    def jobs(self, config: ExperimentConfig) -> list[Job]:
        """Every job (:class:`~imagery.experiment.Job`) of the experiment, in a fixed order."""
        raise NotImplementedError

    def run_job(self, config: ExperimentConfig, job: Job) -> tuple[dict, bytes]:
        """Run one job in a worker: (its results record, its checkpoint's bytes); touches no shared file."""
        raise NotImplementedError

    def check_results(self, path: Path, record: dict, config: ExperimentConfig, job: Job) -> dict:
        """``--resume``: a finished job's record, validated as if hostile (:class:`~imagery.experiment.ResumeError`)."""
        raise NotImplementedError

    def finish(self, config: ExperimentConfig, out: Path, records: list[dict]) -> dict:
        """Write the tables and the figure from every finished record; returns at least ``wrote`` (the paths)."""
        raise NotImplementedError

    def describe(self, outcome: dict) -> list[str]:
        """The lines ``imagery experiment`` prints about a finished run (``outcome``: :func:`~imagery.experiment.run`'s)."""
        return []

    def priority(self, job: Job) -> tuple:
        """Sort key of the jobs to run, longest first (the workers then finish together)."""
        return ()


#: The registered designs, by name.
DESIGNS: dict[str, Design] = {}


def register(cls: type[Design]) -> type[Design]:
    """Class decorator: make ``cls`` a design of ``ExperimentConfig.design``."""
    if not (isinstance(cls, type) and issubclass(cls, Design)) or not cls.name:
        raise TypeError(f"a design is a Design subclass with a name, got {cls!r}")
    DESIGNS[cls.name] = cls()
    return cls


def design_of(config: ExperimentConfig) -> Design:
    """The design an experiment config names."""
    return DESIGNS[config.design]


def write_figure(path: Path, fig: Figure) -> Path:
    """Save a figure as PNG, atomically."""
    from ..checkpoint import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path


from . import cross_sectional, longitudinal  # noqa: E402,F401  (registers the two designs)
