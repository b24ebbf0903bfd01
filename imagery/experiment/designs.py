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

    from ..infant import Infant
    from .design import ExperimentConfig, Job

__all__ = ["Design", "DESIGNS", "register", "design_of", "train_and_test", "funnel_lines", "checkpoint_bytes", "write_figure"]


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

    def grown_through(self, config: ExperimentConfig, job: Job) -> list[int] | None:
        """``--resume``: the ages a finished job's infant developed at, as its history must list
        them (:attr:`~imagery.infant.Infant.history`), or None where the design checks none."""
        return None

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


def train_and_test(subject: Infant, child: str, posture: int, trials: int, tests: int) -> dict:
    """One condition of a design: train ``subject`` (itself) for ``trials``, then test a copy of it
    ``tests`` times, so that a test never teaches: {"successes", "tests", "paths", "first_moves"}
    (``first_moves``: how many test trials began with each DMP, keyed by the DMP as text, as
    JSON has it).  An infant whose play found no event has nothing to train and fails every
    test, with no first moves."""
    from .. import sequencing

    if not subject.skills:
        return {"successes": 0, "tests": tests, "paths": dict.fromkeys(sequencing.PATHS, 0), "first_moves": {}}
    sequencing.train(subject, child, posture, trials)
    outcome = sequencing.evaluate(subject.copy(), child, posture, tests)
    return {"successes": outcome.successes, "tests": outcome.trials, "paths": outcome.paths(),
            "first_moves": {str(dmp): n for dmp, n in outcome.first_moves().items()}}


def funnel_lines(rows: list[dict]) -> list[str]:
    """The lines ``imagery experiment`` prints of ``funnel.csv``'s rows (:data:`~imagery.experiment.statistics.FUNNEL`)."""
    def share(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    lines = ["funnel, posture 4: share of the infants at each stage of the chain (imagery.chain); among hook owners, the share of "
             "their test trials starting with a hook and succeeding (95% bootstrap interval over owners), and the share of owners "
             "succeeding always / never (columns: docs/usage.md, funnel.csv)",
             f"{'simulation':10} {'age':>4} {'trials':>6} {'child':9} {'n':>3} {'pull@1':>6} {'event@4':>7} {'act-S':>5} {'hook':>5} "
             f"{'1-move':>6} {'owners':>6} {'first':>5} {'success':>18} {'always/never':>12}"]
    for r in rows:
        success = "-" if r["owners_success"] is None else \
            f"{r['owners_success']:.2f} [{r['owners_success_low']:.2f}, {r['owners_success_high']:.2f}]"
        always = "-" if r["owners_always"] is None else f"{r['owners_always']:.2f} / {r['owners_never']:.2f}"
        lines.append(f"{r['simulation']:10} {r['age_months']:>4} {r['training_trials']:>6} {r['child']:9} {r['n_infants']:>3} "
                     f"{r['pull_from_1']:>6.2f} {r['event_from_4']:>7.2f} {r['action_s']:>5.2f} {r['hook']:>5.2f} {r['one_move']:>6.2f} "
                     f"{r['owners']:>6} {share(r['owners_hook_first']):>5} {success:>18} {always:>12}")
    return lines


def checkpoint_bytes(infant: Infant, name: str) -> bytes:
    """``infant``'s checkpoint as bytes, for the runner to store (a worker writes no shared file)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="imagery-") as scratch:
        return infant.save(Path(scratch) / f"{name}.safetensors").read_bytes()


def write_figure(path: Path, fig: Figure) -> Path:
    """Save a figure as PNG, atomically."""
    from ..checkpoint import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return path


from . import cross_sectional, longitudinal  # noqa: E402,F401  (registers the two designs)
