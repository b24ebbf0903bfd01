"""Documented maxima: how much work and memory one config, one checkpoint or one option may ask for.

Every size that reaches an allocation or a loop is bounded here, once, with the
reason for its value, and checked where the value first enters (a config's
validation, an option's parsing, a checkpoint's header) before any output is
created or any memory is allocated.  The defaults are far inside every bound;
the bounds are there so that a typo (``infants = 1000000000``) or a hostile file
(``camera.resolution = 65536``) is refused in one line instead of running out of
memory or time.  docs/reliability.md ("Limits") lists them.

Nothing here imports the model: the checks read a config's fields by name.
"""

from __future__ import annotations

import math
import os

__all__ = [
    "MAX_INFANTS", "MAX_TESTS", "MAX_TRIALS", "MAX_EPOCHS", "MAX_EXPLORATION_BATCHES", "MAX_BATCH",
    "MAX_BATCH_BYTES", "MAX_REPEATS", "MAX_ATTEMPTS", "MAX_PLANNING_DEPTH", "MAX_RESOLUTION", "MAX_GRID",
    "MAX_SOM_UNITS", "MAX_DMP_STEPS", "MAX_DMP_BASIS", "MAX_DMP_JOINTS", "MIN_SUBSTEP", "MIN_TRAVEL_FRACTION",
    "WORKER_BYTES", "MAX_HEADER_BYTES", "MAX_RESULTS_BYTES", "MAX_CONFIG_BYTES", "MAX_JSON_DEPTH",
    "batch_bytes", "check_batch", "check_count", "check_infant", "max_workers", "check_workers", "show",
    "ConfigError", "check_positive",
]


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the field."""


def check_positive(owner: str, name: str, value, integer: bool = False, allow_zero: bool = False) -> None:
    """``owner.name`` is a finite number (an integer if ``integer``) > 0, or >= 0 with ``allow_zero``."""
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        kind = "an integer" if integer else "a number"
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{owner}.{name} must be {kind} {bound}, got {show(value)}")

#: Infants per condition.  Six populations (five ages and simulation 2) of 10,000
#: are 60,000 infants, 10-30 CPU-seconds each: a week of a 100-core cluster, the
#: most a run of this model can sensibly ask for (the thesis uses 20).
MAX_INFANTS = 10_000
#: Test trials per infant and condition.  A condition's test trials run as one
#: batch (memory: see :func:`batch_bytes`, about 0.5 GB for 1,000 at the default
#: camera); the experiment uses 10.
MAX_TESTS = 1_000
#: Training trials per infant and condition (sequential: time only, at most
#: ``attempts`` rollouts each); simulation 2 uses at most 10.
MAX_TRIALS = 1_000
#: PI^BB epochs per skill (each one is a batch of 4 x n_samples rollouts plus a
#: competence test); the default is 10.
MAX_EPOCHS = 1_000
#: Exploration batches per infant before it gives up: 10,000 x 40 rollouts is
#: about a quarter of an hour of one core (the default is 40).
MAX_EXPLORATION_BATCHES = 10_000
#: Movements rolled out together (exploration batch, 4 x PI^BB samples, 4 x
#: competence rollouts, a condition's test trials): 50 times the default 40.
MAX_BATCH = 2_048
#: Estimated memory of one such batch (:func:`batch_bytes`): the default camera's
#: 2,048 samples, a fifth of a worker's share of a 2-core, 8 GB machine more than
#: the 450 MB a worker needs anyway.
MAX_BATCH_BYTES = 1 << 30
#: Repeated presentations per success (c1, c2, SOM repeats: Python loops, time only).
MAX_REPEATS = 10_000
#: Attempts per stage B trial (default 5) and the planning child's look-ahead
#: depth (default 2; each level imagines candidates**2 more transitions).
MAX_ATTEMPTS = 100
MAX_PLANNING_DEPTH = 10
#: Camera image side (pixels) and PC grid side.  Rendering costs about
#: 64 bytes per pixel per sample (measured: 100 samples at 256 x 256 peak at
#: 430 MB above the baseline); the model uses 64 and 8.  A grid of 32 is a PC vector
#: of 2 x 32**2 = 2,048 rates.
MAX_RESOLUTION = 256
MAX_GRID = 32
#: C3's units (rows x cols; default 100): its prototypes are units x (2 n_pc + 10)
#: float32, 67 MB at the largest grid.
MAX_SOM_UNITS = 4_096
#: DMP integration steps (duration / dt; the default 2 s at 0.01 s is 200): the
#: exact integrator's impulse matrix is steps**2 float64, 32 MB at 2,000 (so
#: dt >= 1 ms for the 2 s movement); dt = 1e-5 asked for 320 GB.
MAX_DMP_STEPS = 2_000
#: Basis functions per joint (default 4) and joints of one DMP set (the iCub arm has 7).
MAX_DMP_BASIS = 100
MAX_DMP_JOINTS = 64
#: The table's physics sub-steps: at most 100 per 0.01 s control step by time, and
#: at most 50 times the default count by travel (max_travel_fraction 0.5).
MIN_SUBSTEP = 1e-4
MIN_TRAVEL_FRACTION = 0.01
#: A worker process's peak resident memory with margin (measured 448 MB, docs/benchmarks.md
#: lists today's), for the estimate of ``--workers``.
WORKER_BYTES = 600 << 20
#: A checkpoint's JSON header (ours is about 10 kB), a results file (about 5 kB) and
#: an experiment config (about 2 kB), read before anything else is done with them.
MAX_HEADER_BYTES = 1 << 20
MAX_RESULTS_BYTES = 1 << 20
MAX_CONFIG_BYTES = 1 << 20
#: Nesting of any JSON we read (ours is at most 5 deep): refused before Python's
#: recursion limit is anywhere near.
MAX_JSON_DEPTH = 32
#: Longest excerpt of a bad value echoed in an error message.
MAX_SHOWN = 80


class LimitError(ValueError):
    """A size is past its documented maximum (the message names the field and the bound)."""


def show(value) -> str:
    """``repr(value)``, cut to :data:`MAX_SHOWN` characters (a 10 MB bad key is not echoed in full)."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else text[: MAX_SHOWN - 3] + "..."


def check_count(where: str, value, maximum: int, minimum: int = 0) -> int:
    """An integer in [minimum, maximum] (bools are not integers here)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise LimitError(f"{where} must be an integer, got {show(value)}")
    if not minimum <= value <= maximum:
        raise LimitError(f"{where} must be in [{minimum}, {maximum}] (imagery.limits), got {show(value)}")
    return value


def batch_bytes(samples: int, resolution: int) -> int:
    """Estimated peak memory of rolling out ``samples`` movements at once and seeing their end states.

    Measured on the default world: about 256 kB per sample for the trajectories,
    forward kinematics and physics records, plus about 64 bytes per camera pixel
    per sample for rendering and colour detection (0.5 MB per sample at 64 x 64).
    """
    return samples * ((256 << 10) + 64 * resolution * resolution)


def check_batch(where: str, samples: int, resolution: int) -> None:
    """Refuse a batch of more than :data:`MAX_BATCH` samples or an estimated :data:`MAX_BATCH_BYTES`."""
    if samples > MAX_BATCH:
        raise LimitError(f"{where}: {samples} movements in one batch, at most {MAX_BATCH} (imagery.limits.MAX_BATCH)")
    need = batch_bytes(samples, resolution)
    if need > MAX_BATCH_BYTES:
        raise LimitError(
            f"{where}: {samples} movements at camera resolution {resolution} need about {need / 2**30:.1f} GB "
            f"in one batch, at most {MAX_BATCH_BYTES / 2**30:.1f} GB (imagery.limits.MAX_BATCH_BYTES)")


def check_infant(config, where: str = "infant") -> None:
    """The sizes of an :class:`~imagery.config.InfantConfig`, before anything is allocated from them.

    Raises :class:`LimitError` (a ValueError) naming the dotted field.  Fields this
    function does not name are left to their dataclasses' own validation.
    """
    p = f"{where}." if where else ""
    dev, cam, som, seq, table = config.development, config.camera, config.imagery, config.sequencing, config.table
    check_count(f"{p}development.epochs", dev.epochs, MAX_EPOCHS, 1)
    check_count(f"{p}development.max_exploration_batches", dev.max_exploration_batches, MAX_EXPLORATION_BATCHES, 1)
    for name in ("exploration_batch", "competence_rollouts"):
        check_count(f"{p}development.{name}", getattr(dev, name), MAX_BATCH, 1)
    check_count(f"{p}development.pibb.n_samples", dev.pibb.n_samples, MAX_BATCH, 1)
    for name in ("c1_repeats", "c2_repeats", "som_repeats"):
        check_count(f"{p}development.{name}", getattr(dev, name), MAX_REPEATS, 1)
    check_count(f"{p}camera.resolution", cam.resolution, MAX_RESOLUTION, 8)
    check_count(f"{p}camera.grid", cam.grid, MAX_GRID, 1)
    check_count(f"{p}imagery.rows", som.rows, MAX_SOM_UNITS, 1)
    check_count(f"{p}imagery.cols", som.cols, MAX_SOM_UNITS, 1)
    if som.rows * som.cols > MAX_SOM_UNITS:
        raise LimitError(f"{p}imagery: rows x cols = {som.rows * som.cols} units, at most {MAX_SOM_UNITS} (imagery.limits.MAX_SOM_UNITS)")
    check_count(f"{p}sequencing.attempts", seq.attempts, MAX_ATTEMPTS, 1)
    check_count(f"{p}sequencing.planning_depth", seq.planning_depth, MAX_PLANNING_DEPTH, 1)
    if not table.max_substep >= MIN_SUBSTEP:
        raise LimitError(f"{p}table.max_substep must be >= {MIN_SUBSTEP} s (imagery.limits.MIN_SUBSTEP), got {show(table.max_substep)}")
    if not table.max_travel_fraction >= MIN_TRAVEL_FRACTION:
        raise LimitError(f"{p}table.max_travel_fraction must be >= {MIN_TRAVEL_FRACTION} (imagery.limits.MIN_TRAVEL_FRACTION), got {show(table.max_travel_fraction)}")
    postures = 4  # PI^BB samples and competence rollouts are drawn for each of the 4 postures at once
    for name, samples in (("development.exploration_batch", dev.exploration_batch),
                          ("development.pibb.n_samples x 4 postures", postures * dev.pibb.n_samples),
                          ("development.competence_rollouts x 4 postures", postures * dev.competence_rollouts)):
        check_batch(p + name, samples, cam.resolution)


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def max_workers() -> int:
    """Local worker processes allowed: 4 per core (more only contend), and as many as memory holds at
    :data:`WORKER_BYTES` each."""
    cores = os.cpu_count() or 1
    bound = 4 * cores
    memory = _physical_memory()
    if memory:
        bound = min(bound, max(1, memory // WORKER_BYTES))
    return bound


def check_workers(workers, where: str = "--workers") -> int:
    bound = max_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise LimitError(f"{where} must be an integer >= 1, got {show(workers)}")
    if workers > bound:
        raise LimitError(
            f"{where} {workers}: at most {bound} on this machine ({os.cpu_count() or 1} cores x 4, "
            f"and about {WORKER_BYTES >> 20} MB of memory per worker)")
    return workers
