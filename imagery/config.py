"""Typed configuration: frozen dataclasses validated once, read from and written to plain dicts.

Every option of the model lives in one of these dataclasses (each room keeps its
own: :class:`~imagery.world.TableConfig`, :class:`~imagery.vision.CameraConfig`,
...); :class:`InfantConfig` gathers those an infant is made of.  :func:`from_dict`
builds any of them from a (TOML or JSON) mapping and refuses unknown or mistyped
fields by their dotted name, so a misspelt option is an error, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field

from .brain import DeltaRuleConfig, QConfig, SOMConfig
from .limits import MAX_SHOWN, show
from .events import EventConfig
from .motor import PIBBConfig
from .vision import CameraConfig
from .world import TableConfig

__all__ = ["DevelopmentConfig", "SequencingConfig", "InfantConfig", "ConfigError", "from_dict", "to_dict"]

AGES = {14: 2, 16: 3, 18: 4, 20: 5, 22: 6}  # months -> number of IM detectors (MODEL.md)
DETECTOR_CHOICES = ("pull-first", "random")


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the field."""


def _positive(owner: str, name: str, value, integer: bool = False, allow_zero: bool = False) -> None:
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        kind = "an integer" if integer else "a number"
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{owner}.{name} must be {kind} {bound}, got {show(value)}")


@dataclass(frozen=True)
class DevelopmentConfig:
    """Stage A (MODEL.md "Stage A"): exploration, PI^BB learning, competence."""

    #: Candidate movements rolled out together while exploring (one batch).
    exploration_batch: int = 40
    #: Exploration gives up after this many batches in all and reports the skills not found.
    max_exploration_batches: int = 40
    #: The "smart move" a free DMP starts from: a minimum-jerk reach of random joint
    #: offsets (std, rad) with a random per-joint over/undershoot (fraction of the offset).
    smart_move_std: float = 0.4
    smart_move_bend: float = 1.0
    #: Noise added to the goal offsets at each exploratory reinitialisation (rad).
    exploration_goal_std: float = 0.5
    epochs: int = 10
    min_competence_change: float = 0.05
    #: The early stop is checked from this epoch on (the seed's rule stops learning
    #: skills that stall for one epoch before PI^BB has found the other postures).
    min_epochs: int = 4
    #: PI^BB exploration of the goal offsets (rad) and shape weights (their own scale).
    goal_std: float = 0.25
    weight_std: float = 80.0
    pibb: PIBBConfig = field(default_factory=PIBBConfig)
    competence_rollouts: int = 10
    #: Motor-execution noise on the goal offsets of competence rollouts (rad; 0 allowed).
    execution_noise: float = 0.02
    c1_repeats: int = 10
    c2_repeats: int = 10
    som_repeats: int = 50
    #: HIP reads "this goal is reachable from here" above this activation (C2 learns a
    #: target of 1 on each success, so 0.5 is half-way to "known").
    hip_threshold: float = 0.5
    #: The seed's 4 extra DMPs: an enabled event already acquired whose HIP stays low
    #: at a posture may be learnt again, by a free DMP, from the postures where it is
    #: low.  False: an acquired event is never learnt again (the earlier reading).
    extra_dmps: bool = True
    #: MODEL.md's guard on the extra DMPs: they serve interaction goals only, never
    #: pull (pulling derives from grasping the tool-toy composite, the seed) and never
    #: a movement that brings the toy within reach from where it was learnt (that is
    #: retrieving, whatever the toy's direction): either would be a one-move solution
    #: of situation 4.  A guarded relearn is discarded and recorded (Infant.discarded).
    guard_extra_dmps: bool = True
    #: What C3 learns from a competence test: "all" its rollouts (what the skill really
    #: does from each posture, MODEL.md "C3 learns what really happened"), or only the
    #: "successes" (the seed's pseudocode, the earlier reading).
    c3_learns: str = "all"

    def __post_init__(self):
        for name in ("exploration_batch", "max_exploration_batches", "epochs", "min_epochs", "competence_rollouts", "c1_repeats", "c2_repeats", "som_repeats"):
            _positive("development", name, getattr(self, name), integer=True)
        for name in ("smart_move_std", "goal_std", "weight_std"):
            _positive("development", name, getattr(self, name))
        for name in ("smart_move_bend", "exploration_goal_std", "execution_noise", "min_competence_change"):
            _positive("development", name, getattr(self, name), allow_zero=True)
        if not (math.isfinite(self.hip_threshold) and 0.0 < self.hip_threshold < 1.0):
            raise ConfigError(f"development.hip_threshold must be in (0, 1), got {self.hip_threshold!r}")
        if self.c3_learns not in ("all", "successes"):
            raise ConfigError(f"development.c3_learns must be 'all' or 'successes', got {self.c3_learns!r}")
        if self.min_epochs > self.epochs:
            raise ConfigError(f"development.min_epochs ({self.min_epochs}) must be <= development.epochs ({self.epochs})")


@dataclass(frozen=True)
class SequencingConfig:
    """Stage B (MODEL.md "Stage B"): trials of up to ``attempts`` movements."""

    attempts: int = 5
    #: Softmax temperature over PMC activation (C1 + C4).
    temperature: float = 0.1
    #: Weight of C1's affordances in the PMC activation (C4's Q-values have weight 1).
    affordance_weight: float = 1.0
    #: Planning child at test: candidates imagined per attempt (best softmax choices
    #: first) and look-ahead depth (1 = the action's own outcome, 2 = one more step).
    planning_candidates: int = 3
    planning_depth: int = 2
    #: C3 imagines only what it knows: a (situation, action) cue farther than this from
    #: its best-matching unit (unit-normalised situation space) is imagined to change
    #: nothing, rather than to do what the action did in some other situation.  Measured
    #: on the seed-0 infant with a constructed hook: the hook's outcome is 0.16 from the
    #: pull's posture-1 unit (a true likeness: the pull retrieves from there), the
    #: outcome of a failed pull from posture 4 is 0.54 from it (a false one: pulling again
    #: does nothing), and distinct postures are 1.0-1.25 apart.  At 0.6 the planning
    #: child planned "pull, then pull" from posture 4 and never solved it; at 0.3 it
    #: imagines the hook, then the pull.
    familiarity: float = 0.3

    def __post_init__(self):
        for name in ("attempts", "planning_candidates", "planning_depth"):
            _positive("sequencing", name, getattr(self, name), integer=True)
        _positive("sequencing", "temperature", self.temperature)
        _positive("sequencing", "affordance_weight", self.affordance_weight, allow_zero=True)
        _positive("sequencing", "familiarity", self.familiarity)


@dataclass(frozen=True)
class InfantConfig:
    """Everything an infant is made of, saved in its checkpoint."""

    #: Which IM detectors an age enables: "pull-first" (MODEL.md: pull develops first,
    #: so it is always enabled, plus a random subset of the 5 interaction detectors) or
    #: "random" (a random subset of all 6, the earlier reading).
    detectors: str = "pull-first"
    #: How a skill's 7 goal parameters are read (:data:`imagery.playground.SKILL_GOALS`):
    #: "absolute" joint angles (the seed's words) or "offset"s from the start posture.
    #: Offsets by default: a pull repeated from where the last one ended pulls further
    #: (an absolute goal is already reached), and with the handle colliding, the solid
    #: table and the extra DMPs the two readings gave hooks in 0 and 1 of 4 22-month
    #: infants (seeds 0-3), too few to prefer the seed's; the ablation compares them.
    skill_goals: str = "offset"
    table: TableConfig = field(default_factory=TableConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    events: EventConfig = field(default_factory=EventConfig)
    development: DevelopmentConfig = field(default_factory=DevelopmentConfig)
    sequencing: SequencingConfig = field(default_factory=SequencingConfig)
    affordance: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    goals: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    imagery: SOMConfig = field(default_factory=SOMConfig)
    q: QConfig = field(default_factory=QConfig)

    def __post_init__(self):
        if self.detectors not in DETECTOR_CHOICES:
            raise ConfigError(f"detectors must be one of {', '.join(DETECTOR_CHOICES)}, got {self.detectors!r}")
        if self.skill_goals not in ("absolute", "offset"):
            raise ConfigError(f"skill_goals must be 'absolute' or 'offset', got {self.skill_goals!r}")


def to_dict(config) -> dict:
    """A dataclass config as plain nested dicts and lists (JSON / TOML ready)."""
    def plain(value):
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)


def _convert(tp, value, where: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table of options, got {show(value)}")
        return from_dict(tp, value, where)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in typing.get_args(tp):
            if option is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(option, value, where)
            except ConfigError as error:
                errors.append(str(error))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {show(value)}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {show(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer beyond float range
            raise ConfigError(f"{where} must be a finite number, got {show(value)}") from None
        if not math.isfinite(value):  # no option of the model means anything at NaN or infinity
            raise ConfigError(f"{where} must be a finite number, got {show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {show(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {show(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {show(value)}")
        return value
    return value


def from_dict(cls, data: dict, where: str = ""):
    """Build dataclass ``cls`` from ``data``; unknown, mistyped or invalid fields raise :class:`ConfigError`."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__} must be a table of options, got {show(data)}")
    unknown = sorted(set(data) - names, key=str)
    if unknown:
        name = str(unknown[0])
        name = name if len(name) <= MAX_SHOWN else name[: MAX_SHOWN - 3] + "..."  # never echo a huge key in full
        raise ConfigError(f"unknown option {prefix}{name} (valid: {', '.join(sorted(names))})")
    values = {name: _convert(hints[name], value, prefix + name) for name, value in data.items()}
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError, ArithmeticError) as error:
        raise ConfigError(f"{where or cls.__name__}: {error}") from None
