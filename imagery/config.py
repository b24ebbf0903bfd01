"""Typed configuration: frozen dataclasses validated once, read from and written to plain dicts.

Every option of the model lives in one of these dataclasses, each beside the room
it configures (:class:`~imagery.world.TableConfig`, :class:`~imagery.vision.CameraConfig`,
:class:`~imagery.development.DevelopmentConfig` with stage A,
:class:`~imagery.sequencing.SequencingConfig` with stage B, ...);
:class:`InfantConfig` gathers those an infant is made of, and is re-exported here
with them.  :func:`from_dict`
builds any of them from a (TOML or JSON) mapping and refuses unknown or mistyped
fields by their dotted name, so a misspelt option is an error, never silently ignored.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from .brain import DeltaRuleConfig, QConfig, SOMConfig
from . import retired
from .development import DevelopmentConfig
from .events import EventConfig
from .limits import MAX_TD_STEP, ConfigError
from .playground import DEFAULT_SKILL_GOALS, SKILL_GOALS
from .sequencing import SequencingConfig
from .validate import check_choices, choice, choice_field, from_dict
from .vision import CameraConfig
from .world import TableConfig

__all__ = ["DevelopmentConfig", "SequencingConfig", "InfantConfig", "ConfigError", "AGES", "SIMULATIONS", "TRIALS_AGE",
           "INFANT_ONSET_MONTHS", "check_age", "from_dict", "to_dict"]

AGES = {14: 2, 16: 3, 18: 4, 20: 5, 22: 6}  # months -> number of IM detectors (docs/model.md)
#: The two hypotheses' simulations: IM maturation (1) and planning maturation (2).
SIMULATIONS = ("im", "planning")
#: Simulation 2: training trials standing for age (months).
TRIALS_AGE = {0: 12, 2: 14, 4: 16, 6: 18, 8: 20, 10: 22}
#: Rat-Fischer, O'Regan & Fagard (2012): with a spatial gap between toy and rake,
#: the first spontaneous successes appear at 18 months.
INFANT_ONSET_MONTHS = 18


def check_age(age_months: object) -> int:
    """An age of :data:`AGES` (an int, not a bool or a float), or ValueError."""
    return choice(age_months, tuple(AGES), "age", unit=" months")


@dataclass(frozen=True)
class InfantConfig:
    """Everything an infant is made of, saved in its checkpoint."""

    #: The order in which the detectors mature (an age has the first 2..6 of it;
    #: :meth:`~imagery.infant.Infant.mature` enables the next ones): "drawn" once per infant
    #: from its seed, pull first (the seed: pulling develops before the interaction actions)
    #: and the other five in a random order (the seed says nothing of their order; infants
    #: differ), or "fixed", the order of :data:`imagery.events.EVENTS` for every infant (a
    #: species-typical order).
    detector_order: str = choice_field("drawn", ("drawn", "fixed"))
    #: Longitudinal design, IM maturation: whether what stage B taught C4 at one age is
    #: kept at the next.  False (default): every age is trained afresh for
    #: ``im_training_trials``, as in the cross-sectional design, so that under IM maturation
    #: only the detectors change with age; planning maturation always keeps it (its
    #: practice is its age).
    keep_practice: bool = False
    #: How a skill's 7 goal parameters are read (:data:`imagery.playground.SKILL_GOALS`):
    #: "absolute" joint angles (the seed's words) or "offset"s from the start posture.
    #: Offsets by default: a pull repeated from where the last one ended pulls further
    #: (an absolute goal is already reached); the ablation compares them.
    skill_goals: str = choice_field(DEFAULT_SKILL_GOALS, SKILL_GOALS)
    table: TableConfig = field(default_factory=TableConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    events: EventConfig = field(default_factory=EventConfig)
    development: DevelopmentConfig = field(default_factory=DevelopmentConfig)
    sequencing: SequencingConfig = field(default_factory=SequencingConfig)
    affordance: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    goals: DeltaRuleConfig = field(default_factory=DeltaRuleConfig)
    imagery: SOMConfig = field(default_factory=SOMConfig)
    q: QConfig = field(default_factory=QConfig)

    @staticmethod
    def migrate(data: dict, where: str = "") -> dict:
        """An infant config mapping written by an earlier version, read as this one's (the retired
        readings, :mod:`imagery.retired`); :func:`from_dict` calls it."""
        return retired.migrate(data, where)

    def __post_init__(self) -> None:
        check_choices(self, "")
        gain = self.q.lr * self.camera.pc_norm**2  # the share of the TD error one update closes
        if not gain < MAX_TD_STEP:
            raise ConfigError(
                f"q.lr x camera.pc_norm**2 = {gain:.6g} must be < {MAX_TD_STEP:g} (imagery.limits.MAX_TD_STEP: Q-learning "
                f"diverges beyond it; at camera.pc_norm = {self.camera.pc_norm:.6g}, q.lr < {MAX_TD_STEP / self.camera.pc_norm**2:.3g})")


def to_dict(config: object) -> dict:
    """A dataclass config as plain nested dicts and lists (JSON / TOML ready)."""
    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)
