"""The experiment's design: its config, its simulated infants (:class:`Job`) and the conditions
each takes part in (simulations 1 and 2: :mod:`imagery.experiment`).

Each infant's seed derives from the experiment's seed, its simulation, age and index,
so results are identical whatever the number of workers, their order or the backend.
"""

from __future__ import annotations

import hashlib
import sys
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, before it joined the standard library
    import tomli as tomllib

from .. import limits, sequencing, world
from ..config import AGES, INFANT_ONSET_MONTHS, SIMULATIONS, TRIALS_AGE, ConfigError, InfantConfig, from_dict, to_dict
from ..limits import show
from ..validate import integer

__all__ = ["ExperimentConfig", "Job", "SIMULATIONS", "TRIALS_AGE", "INFANT_ONSET_MONTHS", "conditions", "dump_toml", "infant_seed", "jobs", "load_config", "quick_config"]

CHILDREN = sequencing.CHILDREN
POSTURES = sequencing.TEST_POSTURES


@dataclass(frozen=True)
class ExperimentConfig:
    """The experiment: who is simulated, how often, and with what infant."""

    seed: int = 0
    #: Infants per condition (simulation 1: per age; simulation 2: the population).
    infants: int = 20
    ages: tuple[int, ...] = (14, 16, 18, 20, 22)
    im_training_trials: int = sequencing.TRAINING_TRIALS
    training_levels: tuple[int, ...] = (0, 2, 4, 6, 8, 10)
    #: Test trials per infant and condition.
    tests: int = sequencing.TESTS
    infant: InfantConfig = field(default_factory=InfantConfig)
    #: How infants are followed over the ages (:mod:`imagery.experiment.designs`):
    #: "cross-sectional", a fresh infant per age, or "longitudinal", one infant through them.
    design: str = "cross-sectional"

    def __post_init__(self) -> None:
        for name in ("seed", "im_training_trials"):
            integer(getattr(self, name), f"experiment.{name}", 0, error=ConfigError)
        for name in ("infants", "tests"):
            integer(getattr(self, name), f"experiment.{name}", 1, error=ConfigError)
        for name in ("ages", "training_levels"):  # lists from Python callers (TOML gives tuples)
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        # The documented maxima (imagery.limits), before a job list or a folder exists.
        for name, bound in (("seed", 2**63 - 1), ("infants", limits.MAX_INFANTS), ("tests", limits.MAX_TESTS), ("im_training_trials", limits.MAX_TRIALS)):
            if getattr(self, name) > bound:
                raise ConfigError(f"experiment.{name} must be <= {bound} (imagery.limits), got {getattr(self, name)}")
        if not isinstance(self.ages, tuple) or not self.ages or any(a not in AGES for a in self.ages) or len(set(self.ages)) != len(self.ages):
            raise ConfigError(f"experiment.ages must be distinct ages among {', '.join(map(str, AGES))}, got {show(self.ages)}")
        if not isinstance(self.training_levels, tuple) or not self.training_levels or any(t not in TRIALS_AGE for t in self.training_levels) or len(set(self.training_levels)) != len(self.training_levels):
            raise ConfigError(f"experiment.training_levels must be distinct values among {', '.join(map(str, TRIALS_AGE))}, got {show(self.training_levels)}")
        from .designs import DESIGNS  # the registry imports this module

        if self.design not in DESIGNS:
            raise ConfigError(f"experiment.design must be one of {', '.join(DESIGNS)}, got {show(self.design)}")
        if not isinstance(self.infant, InfantConfig):
            raise ConfigError(f"experiment.infant must be an InfantConfig, got {show(self.infant)}")
        try:
            limits.check_infant(self.infant, len(world.POSTURES), "infant")
            limits.check_batch("tests (one batch per condition)", self.tests, self.infant.camera.resolution)
        except limits.LimitError as error:
            raise ConfigError(str(error)) from None


def quick_config(seed: int = 0) -> ExperimentConfig:
    """A small experiment for tests and CI: every condition, few infants, short play."""
    from ..config import DevelopmentConfig

    development = DevelopmentConfig(max_exploration_batches=12, epochs=4, min_epochs=2)
    return ExperimentConfig(seed=seed, infants=2, tests=4, infant=InfantConfig(development=development))


def load_config(path: str | Path) -> ExperimentConfig:
    """Read an experiment config from TOML (keys as :class:`ExperimentConfig`; ``[infant.development]`` etc.).

    Only a regular file of at most :data:`~imagery.limits.MAX_CONFIG_BYTES` is read (a FIFO
    would block, ``/dev/zero`` fill memory); UTF-8, as TOML requires, with or without the
    byte-order mark some editors write.
    """
    from ..files import FileRefused, read_file

    path = Path(path)
    try:
        data = tomllib.loads(read_file(path, limits.MAX_CONFIG_BYTES, "config").decode("utf-8-sig"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except FileRefused as error:
        raise ConfigError(str(error)) from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: cannot read config ({getattr(error, 'strerror', None) or error})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deep)") from None
    try:
        return from_dict(ExperimentConfig, data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def dump_toml(config: object) -> str:
    """A config as TOML text (tables for nested dataclasses), written by tomli-w."""
    import tomli_w

    return tomli_w.dumps(to_dict(config))


@dataclass(frozen=True)
class Job:
    """One simulated infant of the experiment."""

    simulation: str
    age_months: int
    index: int
    seed: int

    @property
    def name(self) -> str:
        return f"{self.simulation}-{self.age_months}m-{self.index:03d}"


def infant_seed(seed: int, simulation: str, age: int, index: int) -> int:
    digest = hashlib.sha256(f"imagery|{seed}|{simulation}|{age}|{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def jobs(config: ExperimentConfig) -> list[Job]:
    """Every simulated infant of the experiment, in a fixed order."""
    out = [Job("im", age, i, infant_seed(config.seed, "im", age, i)) for age in config.ages for i in range(config.infants)]
    out += [Job("planning", 22, i, infant_seed(config.seed, "planning", 22, i)) for i in range(config.infants)]
    return out


def conditions(config: ExperimentConfig, job: Job) -> list[tuple[int, str, int]]:
    """(training trials, child, posture) of every condition an infant takes part in."""
    levels = (config.im_training_trials,) if job.simulation == "im" else config.training_levels
    return [(t, child, posture) for t in levels for child in CHILDREN for posture in POSTURES]
