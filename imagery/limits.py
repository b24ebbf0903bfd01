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

import dataclasses
import os
import typing
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from .validate import ConfigError, integer, is_integer, is_number, number, show

__all__ = [
    "MAX_INFANTS", "MAX_TESTS", "MAX_TRIALS", "MAX_EPOCHS", "MAX_EXPLORATION_BATCHES", "MAX_BATCH",
    "MAX_BATCH_BYTES", "MAX_REPEATS", "MAX_ATTEMPTS", "MAX_PLANNING_DEPTH", "MAX_RESOLUTION", "MAX_GRID",
    "MAX_SOM_UNITS", "MAX_DMP_STEPS", "MAX_DMP_BASIS", "MAX_DMP_JOINTS", "MIN_SUBSTEP", "MIN_TRAVEL_FRACTION",
    "WORKER_BYTES", "MAX_HEADER_BYTES", "MAX_RESULTS_BYTES", "MAX_CONFIG_BYTES", "MAX_JSON_DEPTH",
    "batch_bytes", "check_batch", "check_count", "check_infant", "max_workers", "check_workers", "show",
    "ConfigError", "check_positive", "Range", "FLOAT_RANGES", "check_floats", "MAX_TD_STEP", "MAX_ABS_VALUE", "MAX_JOINT_STD",
    "NonFiniteError", "check_values",
]


def check_positive(owner: str, name: str, value: Any, integer: bool = False, allow_zero: bool = False) -> None:
    """``owner.name`` is a finite number (an integer if ``integer``) > 0, or >= 0 with ``allow_zero``."""
    if not (is_integer(value, 0) if integer else is_number(value, 0)) or (value == 0 and not allow_zero):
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
#: Repeated presentations per success (c1, c2, SOM repeats, stage B's reverse replays:
#: Python loops, time only).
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
class LimitError(ConfigError):
    """A size is past its documented maximum (the message names the field and the bound); a
    :class:`ConfigError`, as is every bad value of a config."""


def check_count(where: str, value: object, maximum: int, minimum: int = 0) -> int:
    """An integer in [minimum, maximum] (bools are not integers here)."""
    return integer(value, where, minimum, maximum, LimitError, " (imagery.limits)")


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


def check_infant(config: Any, postures: int, where: str = "infant") -> None:
    """The sizes of an :class:`~imagery.config.InfantConfig`, before anything is allocated from them;
    ``postures``: how many starting postures (:data:`imagery.world.POSTURES`) a batch draws for at once.

    Raises :class:`LimitError` (a ValueError) naming the dotted field.  Fields this
    function does not name are left to their dataclasses' own validation.
    """
    p = f"{where}." if where else ""
    dev, cam, som, seq = config.development, config.camera, config.imagery, config.sequencing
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
    check_count(f"{p}sequencing.reverse_replay", seq.reverse_replay, MAX_REPEATS, 0)
    check_count(f"{p}sequencing.planning_depth", seq.planning_depth, MAX_PLANNING_DEPTH, 1)
    # PI^BB samples and competence rollouts are drawn for each posture at once.
    for name, samples in (("development.exploration_batch", dev.exploration_batch),
                          (f"development.pibb.n_samples x {postures} postures", postures * dev.pibb.n_samples),
                          (f"development.competence_rollouts x {postures} postures", postures * dev.competence_rollouts)):
        check_batch(p + name, samples, cam.resolution)


@dataclass(frozen=True)
class Range:
    """An interval of a float option: [low, high], either end open if said so."""

    low: float
    high: float
    open_low: bool = False
    open_high: bool = False

    def __contains__(self, x: float) -> bool:
        above = x > self.low if self.open_low else x >= self.low
        below = x < self.high if self.open_high else x <= self.high
        return above and below

    def __str__(self) -> str:
        return f"{'(' if self.open_low else '['}{self.low:.6g}, {self.high:.6g}{')' if self.open_high else ']'}"


def _at_most(high: float, low: float = 0.0) -> Range:
    """(low, high]: a size or a rate that must not be 0."""
    return Range(low, high, open_low=True)


#: Largest magnitude of a learnt value (DMP parameters, map weights): the largest in the
#: shipped infants is 5.5e3 (a DMP shape weight); at 1e9 every map's output stays far from
#: float32's range.  An infant is not saved, and a checkpoint not loaded, beyond it.
MAX_ABS_VALUE = 1e9
#: Q-learning's gain on the seen situation, ``q.lr * camera.pc_norm**2`` (one update moves
#: Q(x) by that share of the TD error): at 2 or more each update overshoots by at least the
#: error it corrects and the values grow without bound.  The default is 0.5.
MAX_TD_STEP = 2.0
_REACH = Range(-1.0, 1.0)  # metres from the chest: the arm with the rake reaches about 0.8 m
#: A joint-angle std (rad): at 1.5 about 20 % of random movements go more than pi beyond a
#: joint limit and are rejected, at 2 45 %, at pi 85 % (400 smart moves from the 4 postures).
MAX_JOINT_STD = 1.5
_LEARNING_RATE = Range(1e-9, 1.0)  # below 1e-9 of the error a step is lost in float32's 7 digits

#: The range of every float option of the model's configs (every float field, and every
#: float of a tuple field, of the dataclasses :class:`~imagery.config.InfantConfig`
#: gathers), by class and field.  Outside them the model's numbers become non-finite
#: (NaN maps, an overflowing softmax) or degenerate (nothing seen, every movement
#: rejected, nothing learnt); each bound says why.  A float field without an entry here
#: is a TypeError when its class is built: every new option gets a range.
FLOAT_RANGES: dict[str, dict[str, Range]] = {
    "TableConfig": {
        "surface_height": _REACH,
        "toy_start": _REACH,
        "reach_centre": _REACH,
        # At least the 5 mm a physics sub-step may move the rake (half the head bar's 1 cm
        # radius), at most more than the rake head's 20 cm width.
        "toy_radius": Range(0.005, 0.3),
        # 1 g to 100 kg (the toy weighs 50 g): chipmunk's contact impulses stay well conditioned.
        "toy_mass": Range(1e-3, 100.0),
        # Coulomb coefficients: real materials are below 2, the model's toy 3 (quasi-static).
        "table_friction": Range(0.0, 100.0),
        "rake_friction": Range(0.0, 100.0),
        "contact_height": Range(1e-3, 1.0),
        # How far the rake may press into the table: more than 0.5 m is no table at all.
        "table_tolerance": Range(0.0, 0.5),
        # Where a sliding rake is kept: within the tolerance (TableConfig checks it).
        "slide_depth": Range(0.0, 0.5),
        # Metres, as the heights it softens: beyond 0.5 m the soft minimum is no part's height;
        # 0 (the hard minimum, the arm's jump) is retired.
        "slide_softness": _at_most(0.5),
        "reach_radius": Range(0.01, 2.0),
        # At most 100 sub-steps per 0.01 s control step; beyond 1 s, one per step anyway.
        "max_substep": Range(MIN_SUBSTEP, 1.0),
        # At most the head bar's radius per sub-step: more and the rake can pass through the toy.
        "max_travel_fraction": Range(MIN_TRAVEL_FRACTION, 1.0),
    },
    "CameraConfig": {
        "view": Range(-2.0, 2.0),  # metres: beyond 2 m the camera sees nothing the arm can reach
        # The PC vector's norm.  Its square enters the SOM's distances and Q's update: up to
        # 1e8, float32 holds it to 7 digits far from overflow (1e30 made C3 NaN); below 0.01
        # the rates of a 2,048-cell grid near the maps' 1e-12 "nothing seen" threshold.
        "pc_norm": Range(0.01, 1e4),
        # Each colour keeps at least 10 % of the norm (sqrt(0.01)): both stay visible.
        "toy_share": Range(0.01, 0.99),
        # A red (green) pixel beats both other channels by this: the table's red beats its
        # green by 0.12, the rake's green the others by 0.6 and the toy's red by 0.74, so
        # outside [0.15, 0.55] the table is seen as toy, or the rake not at all.
        "colour_margin": Range(0.15, 0.55),
        "arm_radius": Range(0.0, 0.2),  # metres; drawn only (grey, never detected)
    },
    "EventConfig": {
        # 1 mm (about what a sub-step may move the toy) to 1 m (more than the view is wide).
        "min_displacement": Range(1e-3, 1.0),
    },
    "DevelopmentConfig": {
        # Joint offsets (rad); smart_move_std = 1e30 made every movement rejected (0 skills).
        "smart_move_std": _at_most(MAX_JOINT_STD),
        # Over/undershoot, a multiple of the offset: at 5, 20 % of smart moves are rejected, at 10 67 %.
        "smart_move_bend": Range(0.0, 5.0),
        "exploration_goal_std": Range(0.0, MAX_JOINT_STD),
        "goal_std": _at_most(MAX_JOINT_STD),
        # Shape weights: at a std of 1,000, 6.5 % of random movements go more than pi beyond
        # a joint limit and are rejected, at 3,000 63 %, at 10,000 99 % (1e12 learnt weights
        # of 8e11, beyond MAX_ABS_VALUE: a checkpoint nobody can load).
        "weight_std": _at_most(1e3),
        "execution_noise": Range(0.0, MAX_JOINT_STD),
        "min_competence_change": Range(0.0, 1.0),  # competence is a rate
        "hip_threshold": Range(0.0, 1.0, open_low=True, open_high=True),  # C2 learns targets of 1
        "reaimed_share": Range(0.0, 1.0),  # a share of the candidates
    },
    "PIBBConfig": {
        # exp(-100) = 4e-44: a failed sample already weighs nothing beside a successful one.
        "eliteness": Range(0.0, 100.0),
        "initial_std": _at_most(1e3),  # the widest exploration the model uses (weight_std)
        # 0.1**40 = 1e-40 of the variance after 40 updates is below float32's smallest normal:
        # a smaller decay only collapses the exploration sooner.
        "decay": Range(0.1, 1.0),
        "min_std": Range(0.0, 1e3),  # and at most initial_std
    },
    "SequencingConfig": {
        # The PMC activations are O(1) (C1 a success rate, C4 a value): at 1e-3 the softmax is
        # already an argmax (a gap of 0.1 weighs exp(-100)), at 1e3 uniform to 1e-3; 1e-300
        # overflowed it (NaN, a torch.multinomial error).
        "temperature": Range(1e-3, 1e3),
        "affordance_weight": Range(0.0, 100.0),
        # A cue distance: two cues are at most sqrt(2 + 2 action_weight**2) <= 142 apart.
        "familiarity": _at_most(1e3),
    },
    "DeltaRuleConfig": {"lr": _LEARNING_RATE},
    "SOMConfig": {
        "lr_start": _LEARNING_RATE,
        "lr_end": _LEARNING_RATE,
        # Grid units: below 0.01 the Gaussian's 2 sigma**2 nears 0 (0 / 0 for the winner);
        # beyond 100 every unit of the largest grid learns alike.
        "sigma_start": Range(0.01, 100.0),
        "sigma_end": Range(0.01, 100.0),
        # The action code's length beside a unit situation (>= 1 keeps actions apart).
        "action_weight": Range(0.01, 100.0),
        "init_scale": Range(0.0, 1.0),  # beside a unit situation
    },
    "QConfig": {
        "lr": _LEARNING_RATE,  # and q.lr * camera.pc_norm**2 < MAX_TD_STEP (InfantConfig)
        "discount": Range(0.0, 1.0),
    },
}


@lru_cache(maxsize=None)
def _float_fields(cls: type) -> tuple[str, ...]:
    """Fields of dataclass ``cls`` typed float, or a tuple of floats."""
    hints = typing.get_type_hints(cls)
    names = []
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        args = typing.get_args(tp) if typing.get_origin(tp) is tuple else (tp,)
        if args and all(a is float or a is Ellipsis for a in args):
            names.append(f.name)
    return tuple(names)


def check_floats(config: Any) -> None:
    """Every float option of dataclass ``config`` is a finite number within its :data:`FLOAT_RANGES`
    entry; :class:`LimitError` names the class, the field, the range and the value."""
    owner = type(config).__name__
    ranges = FLOAT_RANGES.get(owner, {})
    for name in _float_fields(type(config)):  # type: ignore[arg-type]  # a class is hashable
        if name not in ranges:
            raise TypeError(f"{owner}.{name} is a float option without a range: give it one in imagery.limits.FLOAT_RANGES")
        value = getattr(config, name)
        items = enumerate(value) if isinstance(value, tuple) else [(None, value)]
        for i, x in items:
            where = f"{owner}.{name}" + ("" if i is None else f"[{i}]")
            number(x, where, error=LimitError)
            if x not in ranges[name]:
                raise LimitError(f"{where} must be in {ranges[name]} (imagery.limits.FLOAT_RANGES), got {show(x)}")


class NonFiniteError(ValueError):
    """A learnt or computed tensor is NaN, infinite or beyond :data:`MAX_ABS_VALUE`: the infant
    it belongs to has failed (the message names the tensor); nothing of it is stored."""


def check_values(tensors: dict, where: str = "") -> None:
    """The float tensors of ``tensors`` (name -> tensor) are finite and within :data:`MAX_ABS_VALUE`,
    or :class:`NonFiniteError` naming the first that is not (``where`` prefixes the message)."""
    for name, t in tensors.items():
        if not t.is_floating_point():
            continue
        if not bool(t.isfinite().all()):
            raise NonFiniteError(f"{where}tensor {name} holds NaN or infinite values")
        if t.numel() and float(t.abs().max()) > MAX_ABS_VALUE:
            raise NonFiniteError(f"{where}tensor {name} holds values beyond +-{MAX_ABS_VALUE:g} (imagery.limits.MAX_ABS_VALUE)")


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


def check_workers(workers: object, where: str = "--workers") -> int:
    bound = max_workers()
    workers = integer(workers, where, 1, error=LimitError)
    if workers > bound:
        raise LimitError(
            f"{where} {workers}: at most {bound} on this machine ({os.cpu_count() or 1} cores x 4, "
            f"and about {WORKER_BYTES >> 20} MB of memory per worker)")
    return workers
