"""The two simulations (the main job): populations of infants developed and tested per condition.

One room per concept: :mod:`~imagery.experiment.design` (the config, the infants, their
conditions), :mod:`~imagery.experiment.designs` (how infants are followed over the ages:
the registered :mod:`~imagery.experiment.cross_sectional` design below, and
:mod:`~imagery.experiment.longitudinal`, one infant through every age), :mod:`~imagery.experiment.runner` (local worker processes or Dask, signals),
:mod:`~imagery.experiment.storage` (the run folder, ``--resume``'s checks, the CSV files),
:mod:`~imagery.experiment.statistics` also writes the funnel (``funnel.csv``: :data:`FUNNEL`, the
chain from play to a posture-4 success, :mod:`imagery.chain`, stage by stage),
:mod:`~imagery.experiment.lock` (one run at a time in a folder),
:mod:`~imagery.experiment.statistics` (Wilson and bootstrap intervals); the figure is
:func:`imagery.pictures.experiment_figure`.  Every public name is importable from here.

Simulation 1, IM maturation (``im``)
    Infants of 14, 16, 18, 20, 22 months (2..6 IM detectors), each developed (stage A),
    trained for :attr:`ExperimentConfig.im_training_trials` trials and tested on
    postures 1 and 4, as a reactive and as a planning child.
Simulation 2, planning maturation (``planning``)
    Infants with all six detectors; the number of training trials stands for age:
    0, 2, 4, 6, 8, 10 trials = 12, 14, 16, 18, 20, 22 months
    (:data:`TRIALS_AGE`).  The same developed infants are trained afresh for every
    level (a repeated-measures design: only the practice differs between levels).

The unit of work is one simulated infant (a :class:`Job`): developed once, saved as
``checkpoints/<simulation>-<age>m-<index>.safetensors``, then every condition it
takes part in starts from that developed state (train, then test).  Its results go
to ``results/<name>.json`` next to the checkpoint, written atomically after it.
Each infant's seed derives from the experiment's seed, its simulation, age and
index, so results are identical whatever the number of workers, their order or
the backend (local processes or a Dask cluster), and ``--resume`` can keep every
finished infant.

A run folder describes itself: ``config.toml`` (with the imagery version that
wrote it), and in every results file the whole config, the version and the
SHA-256 of the infant's checkpoint.  ``--resume`` keeps a finished infant only if
all of it matches this run and its checkpoint is the infant its name says (loaded
and validated); anything else is refused, naming the file, before anything is
written.  An infant that fails is reported (its error, the command that reruns
it) while the others go on; Ctrl-C or SIGTERM stops the workers at once and keeps
every infant that finished.
"""

from .design import (
    INFANT_ONSET_MONTHS,
    SIMULATIONS,
    TRIALS_AGE,
    ExperimentConfig,
    Job,
    conditions,
    dump_toml,
    infant_seed,
    jobs,
    load_config,
    quick_config,
)
from .designs import DESIGNS, Design, design_of, register
from .lock import LOCK_NAME, FolderInUse, locked
from .longitudinal import CURVE_COLUMNS, Longitudinal, LongitudinalJob, onset_month, suddenness
from .runner import SCHEDULER_TIMEOUT, ExperimentInterrupted, connect, run, run_job, worker_context
from .statistics import FUNNEL, FUNNEL_COLUMNS, STEP_COLUMNS, SUMMARY_COLUMNS, funnel, onset_steps, summarise, wilson
from .storage import (ResumeError, check_chain_abilities, check_first_moves, check_output_folder, check_record, finished, identify, prepare,
                      record_digest, store, stored, write_steps, write_summary)

__all__ = [
    "ExperimentConfig", "Job", "SIMULATIONS", "TRIALS_AGE", "INFANT_ONSET_MONTHS", "conditions", "dump_toml", "infant_seed", "jobs", "load_config", "quick_config",
    "Design", "DESIGNS", "design_of", "register", "Longitudinal", "LongitudinalJob", "CURVE_COLUMNS", "onset_month", "suddenness",
    "ExperimentInterrupted", "SCHEDULER_TIMEOUT", "connect", "run", "run_job", "worker_context",
    "LOCK_NAME", "FolderInUse", "locked",
    "SUMMARY_COLUMNS", "STEP_COLUMNS", "FUNNEL", "FUNNEL_COLUMNS", "funnel", "onset_steps", "summarise", "wilson",
    "ResumeError", "check_chain_abilities", "check_first_moves", "check_output_folder", "check_record", "finished", "identify", "prepare", "record_digest", "store", "stored",
    "write_steps", "write_summary",
]
