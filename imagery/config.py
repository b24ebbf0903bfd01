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

    def __post_init__(self):
        for name in ("exploration_batch", "max_exploration_batches", "epochs", "min_epochs", "competence_rollouts", "c1_repeats", "c2_repeats", "som_repeats"):
            _positive("development", name, getattr(self, name), integer=True)
        for name in ("smart_move_std", "goal_std", "weight_std"):
            _positive("development", name, getattr(self, name))
        for name in ("smart_move_bend", "exploration_goal_std", "execution_noise", "min_competence_change"):
            _positive("development", name, getattr(self, name), allow_zero=True)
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
    #: nothing, rather than to do what the action did in some other situation.
    familiarity: float = 0.6

    def __post_init__(self):
        for name in ("attempts", "planning_candidates", "planning_depth"):
            _positive("sequencing", name, getattr(self, name), integer=True)
        _positive("sequencing", "temperature", self.temperature)
        _positive("sequencing", "affordance_weight", self.affordance_weight, allow_zero=True)
        _positive("sequencing", "familiarity", self.familiarity)


@dataclass(frozen=True)
class InfantConfig:
    """Everything an infant is made of, saved in its checkpoint."""

    table: TableConfig = field(default_factory=TableConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    events: EventConfig = field(default_factory=EventConfig)
    development: DevelopmentConfig = field(default_factory=DevelopmentConfig)
    sequencing: SequencingConfig = field(default_factory=SequencingConfig)
    affordance: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    goals: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    imagery: SOMConfig = field(default_factory=SOMConfig)
    q: QConfig = field(default_factory=QConfig)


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
