"""An infant: its age and detectors, its brain (ten DMPs and four maps); developing, saving, loading.

>>> infant = Infant(age_months=22, seed=0)
>>> infant.develop()                      # stage A: play
>>> infant.save("infant.safetensors")
>>> same = Infant.load("infant.safetensors")

Age sets how many of the six IM detectors are enabled (14, 16, 18, 20, 22 months
= 2, 3, 4, 5, 6 detectors, docs/model.md); which ones is drawn from the infant's own
generator, seeded by ``seed``, as is everything else it does.

Its learnt state is one ``nn.Module``, the :class:`Brain`, whose state_dict names
are stable: ``theta``, ``taken``, ``enabled`` (the DMPs' parameters, which carry a
skill, the enabled detectors) and ``c1.*`` to ``c4.*`` (the maps C1-C4).  A
checkpoint is that state_dict plus the generator's state, saved with safetensors
(no pickle), and JSON metadata: the format version, the whole
:class:`~imagery.config.InfantConfig`, the seed, the class of each map, the skills
with their event and competence, its history (the ages it developed at, :meth:`Infant.mature`,
and what it acquired at each), and a content hash.  Loading is strict: the
tensors must be exactly the brain's.  A config written by an earlier version is read through
:mod:`imagery.retired`: a retired field at the value this version has is dropped, one that asks
for a retired reading is refused, naming the version that reads it.

A map can be replaced by the user's own module (a C4 subclass, an MLP with the
same methods): ``Infant(22, 0, maps={"c4": MyQ})``.  It is built like the map it
replaces (``cls(n_pc, n_out, config)``, C3 also with the generator) and must have
its role's methods (the protocols of :mod:`imagery.brain.protocols`, checked when it
is built); it is saved under its import path, and loaded back as that class.
Loading never imports anything: the class must be an ``nn.Module`` subclass in a
module already imported (``imagery inspect --import MODULE``), and a map of its role:
the map it replaces or a subclass of it, or a class registered for the role
(:func:`register_map`, e.g. an MLP with C4's methods).  Any other class a file names
is refused before its ``__init__`` runs; saving refuses what loading would, and a
class that another process could not find again by name (defined in ``__main__`` or
a notebook, or inside a function).

An infant whose state becomes non-finite (or beyond :data:`MAX_ABS_VALUE`) has failed:
:meth:`Infant.develop`, stage B training and :meth:`Infant.save` raise
:class:`NonFiniteError` naming the tensor and its map, and nothing of it is stored.

Stage A never writes into an infant: it returns a report
(:class:`~imagery.development.DevelopmentReport`) that the infant applies (:meth:`Infant.apply`).
Stage B training does write into it, and only there: C4 learns by Q-learning and C3 from the
practice's real moves in the infant's own maps, in place, trial after trial (each trial acts
on what the last one learnt, so a report would have to carry every update of both maps), and
the infant then records the training (:class:`~imagery.sequencing.TrialResult`, :meth:`Infant.apply`).
Evaluation learns nothing; both draw from the infant's generator.  Train a copy
(:meth:`Infant.copy`) to keep the developed infant as it is.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Generic, Mapping, TypeVar, overload

import torch
from torch import nn

from . import checkpoint, limits, provenance
from .brain import AffordanceModel, GoalModel, ImageryModel, QModel
from .brain.registry import MAPS, Brain, _built, _map_classes, may_be, register_map, resolve_class, why_not
from .config import AGES, ConfigError, InfantConfig, check_age, from_dict, to_dict
from .development import DISCARD_REASONS, DevelopmentReport, Skill, develop, smart_moves
from .events import EVENTS, PULL, events_list
from .limits import MAX_ABS_VALUE, NonFiniteError, check_values, show
from .playground import Playground, shared_playground
from .sequencing import TrialResult
from .threads import one_thread
from .validate import boolean, choice, integer, number
from .world import POSTURES

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["Infant", "Brain", "MAPS", "AGES", "N_DMPS", "FORMAT_VERSION", "MAX_ABS_VALUE", "NonFiniteError", "check_age", "register_map", "Training", "Discarded", "Stage",
           "playground_for"]

N_DMPS = 10
#: 3: the metadata records each map's class (``maps``), so that a user's own map loads
#: back as its class; the tensors and their names are those of version 2.
#: 4: movements are timed to span their 2 s (0.4.0), so a version-3 checkpoint's DMP
#: parameters would move otherwise.
FORMAT_VERSION = 4
_MAX_SEED = 2**63 - 1
#: Largest count a checkpoint may hold (rollouts, epochs, C3's steps): far beyond any
#: run (a 22-month infant plays about 4,400 rollouts), small enough to stay exact in a float.
MAX_COUNT = 2**53
#: Stage B calls one infant may record (``training``).
MAX_TRAINING_ENTRIES = 10_000
_RATES = ("competence", "by_posture")  # Skill fields that are success rates, in [0, 1]
def check_seed(seed: object) -> int:
    """A seed of torch's generator: an integer in [0, 2**63 - 1]."""
    return integer(seed, "seed", 0, _MAX_SEED, note=" (2**63 - 1)")


@dataclass(frozen=True)
class Training:
    """One stage B training call, as :attr:`Infant.training` records it."""

    #: The child's name (:attr:`~imagery.sequencing.Child.name`): a custom child (a Child subclass,
    #: docs/extending.md) records its own, so any identifier.
    child: str
    posture: int
    trials: int

    def __post_init__(self) -> None:
        from .sequencing import CHILDREN, TEST_POSTURES

        if not self.child.isidentifier():
            raise ValueError(f"child must be a child's name (an identifier such as {' or '.join(CHILDREN)}), got {show(self.child)}")
        choice(self.posture, TEST_POSTURES, "posture")
        integer(self.trials, "trials", 0, limits.MAX_TRIALS, note=" (imagery.limits)")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Discarded:
    """A skill learnt and then discarded in stage A, as :attr:`Infant.discarded` records it: its
    event and DMP, the postures it was learnt at, and why (:data:`~imagery.development.DISCARD_REASONS`)."""

    event: str
    dmp: int
    learnt_at: tuple[int, ...]
    reason: str

    def __post_init__(self) -> None:
        choice(self.event, EVENTS, "event")
        integer(self.dmp, "dmp", 0, N_DMPS - 1)
        if not 1 <= len(self.learnt_at) <= len(POSTURES) or len(set(self.learnt_at)) != len(self.learnt_at):
            raise ValueError(f"learnt_at must list distinct postures, got {show(list(self.learnt_at))}")
        for posture in self.learnt_at:
            choice(posture, tuple(sorted(POSTURES)), "learnt_at[]")
        choice(self.reason, DISCARD_REASONS, "reason")

    def to_dict(self) -> dict:
        return {"event": self.event, "dmp": self.dmp, "learnt_at": list(self.learnt_at), "reason": self.reason}


@dataclass(frozen=True)
class Stage:
    """Stage A at one age, as :attr:`Infant.history` records it: the age, its detectors, the events it
    acquired a skill for (an extra DMP may acquire one twice), those it missed, the rollouts it played."""

    age_months: int
    detectors: tuple[str, ...]
    acquired: tuple[str, ...]
    missing: tuple[str, ...]
    rollouts: int

    def __post_init__(self) -> None:
        choice(self.age_months, tuple(AGES), "age_months")
        detectors = events_list(list(self.detectors), "detectors")
        if len(self.acquired) > N_DMPS or not set(self.acquired) <= set(detectors):
            raise ValueError(f"acquired must list at most {N_DMPS} events among its detectors, got {show(list(self.acquired))}")
        if not set(events_list(list(self.missing), "missing")) <= set(detectors):
            raise ValueError("missing lists events that are not among its detectors")
        integer(self.rollouts, "rollouts", 0, MAX_COUNT)

    def to_dict(self) -> dict:
        return {f.name: list(v) if isinstance(v, tuple) else v for f in dataclasses.fields(self) for v in [getattr(self, f.name)]}


def playground_for(config: InfantConfig) -> Playground:
    """The (shared, :func:`~imagery.playground.shared_playground`) playground an infant of ``config`` acts in:
    its table, camera, skill goals and events."""
    return shared_playground(config.table, config.camera, config.skill_goals, config.events)


def check_config(config: object) -> InfantConfig:
    """An :class:`~imagery.config.InfantConfig` within the documented sizes (:mod:`imagery.limits`)."""
    if not isinstance(config, InfantConfig):
        raise TypeError(f"config must be an imagery.config.InfantConfig, got {type(config).__name__} {show(config)}")
    try:
        limits.check_infant(config, len(POSTURES), "config")
    except limits.LimitError as error:
        raise ConfigError(str(error)) from None
    return config


M = TypeVar("M")
R = TypeVar("R", bound="DataclassInstance")  # a record of the metadata (:func:`_record`)
#: ``progress(skill)`` and ``discovered(dmp, event, parameters)`` of :meth:`Infant.develop`.
Progress = Callable[[Skill], object]
Discovered = Callable[[int, int, torch.Tensor], object]

class _Map(Generic[M]):
    """An infant's map by its docs/model.md role (``infant.imagery`` is ``infant.brain.c3``); assigning replaces it."""

    def __init__(self, name: str, doc: str) -> None:
        self.name, self.__doc__ = name, doc

    @overload
    def __get__(self, infant: None, owner: type | None = None) -> _Map[M]: ...
    @overload
    def __get__(self, infant: Infant, owner: type | None = None) -> M: ...
    def __get__(self, infant: Infant | None, owner: type | None = None) -> _Map[M] | M:
        return self if infant is None else getattr(infant.brain, self.name)

    def __set__(self, infant: Infant, module: M) -> None:
        setattr(infant.brain, self.name, module)


class Infant:
    """A simulated infant (docs/model.md): detectors, DMPs, C1 (affordance), C2 (goals), C3 (imagery), C4 (Q)."""

    def __init__(self, age_months: int, seed: int, config: InfantConfig = InfantConfig(), maps: dict[str, type] | None = None) -> None:
        self.age_months = check_age(age_months)
        check_config(config)  # before anything is allocated from it
        self.seed = check_seed(seed)
        self.config = config
        classes = _map_classes(maps)
        self.playground = playground_for(config)
        self.generator = torch.Generator().manual_seed(seed)
        n_pc = self.playground.n_pc
        pull = EVENTS.index(PULL)  # pull, then the interaction detectors
        others = [i for i in range(len(EVENTS)) if i != pull]
        order = [pull] + [others[i] for i in torch.randperm(len(others), generator=self.generator).tolist()]
        #: The order in which its detectors mature (event indices): an age has the first
        #: :data:`~imagery.config.AGES` of them (InfantConfig.detector_order; drawn even when
        #: fixed, so that the rest of the infant is the same either way).
        self.detector_order: list[int] = order if config.detector_order == "drawn" else list(range(len(EVENTS)))
        enabled = torch.zeros(len(EVENTS), dtype=torch.bool)
        enabled[self.detector_order[: AGES[age_months]]] = True
        dev = config.development
        # Absolute goals: each smart move is a reach from one of the postures.
        home = None
        if config.skill_goals == "absolute":
            home = self.playground.postures[torch.randint(len(self.playground.postures), (N_DMPS,), generator=self.generator)]
        theta = smart_moves(self.playground.dmp, N_DMPS, dev.smart_move_std, dev.smart_move_bend, self.generator, home)
        self.brain = Brain(
            theta, enabled,
            _built("c1", classes["c1"](n_pc, N_DMPS, config.affordance)),
            _built("c2", classes["c2"](n_pc, len(EVENTS), config.goals)),
            _built("c3", classes["c3"](n_pc, N_DMPS, config.imagery, self.generator)),
            _built("c4", classes["c4"](n_pc, N_DMPS, config.q)),
        )
        self.skills: list[Skill] = []
        self.missing: list[str] = []
        self.rollouts = 0
        #: Movements rejected because their trajectory was not finite (see Playground.perform).
        self.rejected = 0
        #: Skills learnt and then discarded in stage A, with the reason
        #: (:attr:`~imagery.development.DevelopmentConfig.guard_extra_dmps`).
        self.discarded: list[dict] = []
        self.developed = False
        #: Stage B training so far: one {"child", "posture", "trials"} entry per call.
        self.training: list[dict] = []
        #: The build and CPU that wrote the checkpoint this infant was loaded from
        #: (:func:`imagery.provenance.machine`); None for an infant made in this process.
        self.machine: dict[str, str] | None = None
        #: Its stage A, age by age (:meth:`develop`, then each :meth:`mature`): one
        #: {"age_months", "detectors", "acquired", "missing", "rollouts"} entry per age.
        self.history: list[dict] = []

    # -- its brain, by docs/model.md's names ---------------------------------------------
    theta = property(lambda self: self.brain.theta, doc="(10, N_PARAMS) the DMPs' parameters (M1).")
    taken = property(lambda self: self.brain.taken, doc="(10,) bool: DMPs that carry a skill.")
    enabled = property(lambda self: self.brain.enabled, doc="(6,) bool: the enabled IM detectors.")
    affordance: _Map[AffordanceModel] = _Map("c1", "C1, PC -> PMC (affordance).")
    goals: _Map[GoalModel] = _Map("c2", "C2, PC -> HIP (distal goals).")
    imagery: _Map[ImageryModel] = _Map("c3", "C3, the forward model of mental imagery.")
    q: _Map[QModel] = _Map("c4", "C4, PC -> PMC Q-values.")

    def to(self, device: str | torch.device) -> "Infant":
        """Move the brain to ``device`` (the playground's physics and camera stay on the CPU)."""
        self.brain.to(device)
        return self

    # -- what it is ------------------------------------------------------------------
    @property
    def im_detectors(self) -> list[str]:
        """Names of the enabled IM detectors."""
        return [EVENTS[i] for i in self.enabled.nonzero().flatten().tolist()]

    @property
    def skill_dmps(self) -> torch.Tensor:
        """(10,) bool: PMC neurons (DMPs) that carry an acquired skill: the candidates of action selection."""
        mask = torch.zeros(N_DMPS, dtype=torch.bool)
        for skill in self.skills:
            mask[skill.dmp] = True
        return mask

    def skill(self, event: str) -> Skill | None:
        return next((s for s in self.skills if s.event == event), None)

    def __repr__(self) -> str:
        skills = ", ".join(f"{s.event}@{s.dmp}:{s.competence:.2f}" for s in self.skills) or "none yet"
        return f"Infant(age_months={self.age_months}, seed={self.seed}, detectors={self.im_detectors}, skills=[{skills}])"

    # -- what it does ----------------------------------------------------------------
    @one_thread
    def develop(self, progress: Progress | None = None, discovered: Discovered | None = None) -> "Infant":
        """Stage A: play until every enabled event has a skill (or exploration gives up), on one
        torch thread (:mod:`imagery.threads`: the caller's setting is given back).

        ``progress(skill)`` is called as each skill is acquired; ``discovered(dmp, event,
        parameters)`` as each event is found, with the parameters PI^BB starts from.
        """
        if self.developed:
            raise RuntimeError("this infant has already developed (stage A runs once)")
        report = develop(self.playground, self.config.development, self.config.events, self.generator,
                         self.affordance, self.goals, self.imagery, self.theta, self.enabled, progress, discovered)
        self.check_state("stage A", {"theta": report.theta})
        return self.apply(report)

    def check_state(self, stage: str, extra: dict[str, torch.Tensor] | None = None) -> None:
        """:class:`NonFiniteError` if the brain (and ``extra``) holds a NaN, an infinity or a value
        beyond :data:`MAX_ABS_VALUE`: the infant has failed in ``stage``, and nothing of it may be
        stored or counted.  The message names the tensor and its map."""
        tensors = dict(self.brain.state_dict()) | (extra or {})
        named = {f"{k} ({k[:2].upper()}, {MAPS[k[:2]][0]})" if k[:2] in MAPS else k: t for k, t in tensors.items()}
        check_values(named, f"{self.age_months}-month infant, seed {self.seed}, failed in {stage}: ")

    def mature(self, age_months: int, progress: Progress | None = None, discovered: Discovered | None = None) -> "Infant":
        """Grow to an older age: enable its detectors (the next ones of :attr:`detector_order`)
        and play again, with ``progress`` and ``discovered`` as in :meth:`develop`.

        DMPs, skills and maps (C4 included) are kept and nothing played is replayed: stage A
        goes on for the enabled events without a skill (new, or missed at an earlier age)
        and, through the extra DMPs, where HIP now says an acquired one is unknown.  An age
        with no such event plays nothing.  The history records the age and what it acquired.
        """
        age = check_age(age_months)
        if not self.developed:
            raise RuntimeError("this infant has not developed yet: develop() it (stage A) before it matures")
        if age <= self.age_months:
            raise ValueError(f"an infant matures to an older age: this one is {self.age_months} months, got {age}")
        self.enabled[self.detector_order[: AGES[age]]] = True
        before = DevelopmentReport(self.theta, self.taken, list(self.skills), list(self.missing), 0, 0, list(self.discarded))
        report = develop(self.playground, self.config.development, self.config.events, self.generator,
                         self.affordance, self.goals, self.imagery, self.theta, self.enabled, progress, discovered, before)
        self.age_months = age
        self.check_state(f"stage A at {age} months", {"theta": report.theta})
        return self.apply(report)

    def apply(self, report: DevelopmentReport | TrialResult) -> "Infant":
        """Take in what a stage reports: stage A's skills and DMPs, or a stage B training run."""
        if isinstance(report, DevelopmentReport):
            acquired = [s.event for s in report.skills if s not in self.skills]
            self.history.append(self._stage(acquired, report.missing, report.rollouts))
            self.theta.copy_(report.theta)
            self.taken.copy_(report.taken)
            self.skills = list(report.skills)
            self.missing = list(report.missing)
            self.rollouts += report.rollouts
            self.rejected += report.rejected
            self.discarded = list(report.discarded)
            self.developed = True
        elif isinstance(report, TrialResult) and report.mode == "train":
            if report.trials:
                self.training.append({"child": report.child, "posture": report.posture, "trials": report.trials})
        else:
            raise TypeError(f"an infant applies a DevelopmentReport or a training TrialResult, got {show(report)}")
        return self

    def _stage(self, acquired: list[str], missing: list[str], rollouts: int) -> dict:
        """The history entry of a stage A at this age."""
        return Stage(self.age_months, tuple(self.im_detectors), tuple(acquired), tuple(missing), rollouts).to_dict()

    def summary(self) -> dict:
        """What it learnt, as JSON-able data (``imagery inspect --json``)."""
        views = self.playground.posture_view(torch.tensor(sorted(POSTURES)))
        with torch.no_grad():
            affordance = self.affordance(views)
            goals = self.goals(views)
        return {
            "age_months": self.age_months,
            "seed": self.seed,
            "im_detectors": self.im_detectors,
            "skills": [s.to_dict() for s in self.skills],
            "missing_skills": list(self.missing),
            "rollouts": self.rollouts,
            "rejected_movements": self.rejected,
            "discarded_skills": list(self.discarded),
            "training": list(self.training),
            "history": [dict(h) for h in self.history],
            "affordance": {str(p): [round(float(a), 4) for a in affordance[i]] for i, p in enumerate(sorted(POSTURES))},
            "goals": {str(p): dict(zip(EVENTS, (round(float(g), 4) for g in goals[i]))) for i, p in enumerate(sorted(POSTURES))},
        }

    def copy(self) -> "Infant":
        """An independent infant equal to this one saved and loaded again, without the file
        (what each stage-B condition of an experiment starts from): its own brain and
        generator state, the same playground (shared, stateless)."""
        twin = copy.copy(self)
        twin.brain = copy.deepcopy(self.brain)
        twin.generator = torch.Generator().set_state(self.generator.get_state())
        twin.skills, twin.missing, twin.training = list(self.skills), list(self.missing), [dict(t) for t in self.training]
        twin.discarded = [dict(d) for d in self.discarded]
        twin.history = copy.deepcopy(self.history)
        return twin

    # -- checkpoints -----------------------------------------------------------------
    def _tensors(self) -> dict[str, torch.Tensor]:
        return dict(self.brain.state_dict()) | {"generator": self.generator.get_state()}

    def _metadata(self) -> dict:
        return {
            "age_months": self.age_months,
            "seed": self.seed,
            "config": to_dict(self.config),
            "maps": self.brain.map_classes(),
            "skills": [s.to_dict() for s in self.skills],
            "missing": list(self.missing),
            "rollouts": self.rollouts,
            "rejected": self.rejected,
            "discarded": list(self.discarded),
            "developed": self.developed,
            "training": list(self.training),
            "machine": provenance.machine(),  # what wrote these bits (imagery.provenance)
            "history": list(self.history),
        }

    def save(self, path: str | Path, replace: bool = True) -> Path:
        """Write the infant to ``path`` (safetensors, atomically); ValueError for a map class that cannot be
        saved, :class:`NonFiniteError` (nothing written) for a state that :meth:`load` would refuse.

        A write that fails (disk full) raises :class:`~imagery.files.WriteFailed` (an OSError naming
        ``path``): nothing is left there and this infant is unchanged, so it can be saved elsewhere.
        A ``path`` that is (or links to) a folder, device, FIFO or socket is
        :class:`~imagery.files.FileRefused`, and so, with ``replace`` False, is anything at ``path``
        when the file is put in place (``imagery infant`` without ``--force``)."""
        self.check_state("saving (nothing written)")
        return checkpoint.write(path, self._tensors(), self._metadata(), FORMAT_VERSION, replace)

    @classmethod
    def load(cls, path: str | Path) -> "Infant":
        """Read an infant saved by :meth:`save`; a bad file raises :class:`~imagery.checkpoint.CheckpointError`.

        The hash only proves the file is whole (anyone can recompute it), so every
        value is validated as if hostile, naming the field: the metadata by type,
        range and consistency first (the config through its dataclasses and
        :mod:`imagery.limits`, so nothing is allocated from an absurd size; the map
        classes among those already imported), then the declared tensors against
        the ones this infant has (names, dtypes, shapes) before any is read, then
        their values; the brain loads them strictly.
        """
        found: dict = {}

        def expect(meta: dict) -> checkpoint.Expected:
            found["infant"] = infant = _from_metadata(path, cls, meta)
            found["history"] = meta.get("history")
            return {name: (t.dtype, tuple(t.shape)) for name, t in infant._tensors().items()}

        tensors, _ = checkpoint.read(path, FORMAT_VERSION, expect)
        infant = found["infant"]
        _check_tensors(path, infant, tensors)
        infant.generator.set_state(tensors.pop("generator"))
        infant.brain.load_state_dict(tensors, strict=True)
        if found["history"] is not None:  # checked last: it must agree with everything else
            infant.history = _history(path, found["history"], infant)
        elif infant.developed:  # written before infants recorded it: its one development
            infant.history = [infant._stage([s.event for s in infant.skills], infant.missing, infant.rollouts)]
        return infant


def _invalid(path: str | Path, field: str, why: str) -> checkpoint.CheckpointError:
    return checkpoint.CheckpointError(f"{path}: invalid infant metadata: {field} {why}")


def _refusal(path: str | Path) -> Callable[[str], checkpoint.CheckpointError]:
    """What the shared checks (:mod:`imagery.validate`) raise for a checkpoint: its one-line message, after the file's."""
    return lambda message: checkpoint.CheckpointError(f"{path}: invalid infant metadata: {message}")


def _record(path: str | Path, cls: type[R], data: object, where: str) -> R:
    """A record of the metadata by its dataclass (:func:`imagery.validate.from_dict`: every field, typed, then checked)."""
    try:
        return from_dict(cls, data, where, complete=True)
    except ConfigError as error:
        raise _refusal(path)(str(error)) from None


def _skill(path: str | Path, where: str, data: object, config: InfantConfig) -> Skill:
    """One skill, by the types of :class:`~imagery.development.Skill`'s fields, then their ranges."""
    skill = _record(path, Skill, data, where)
    bad = _refusal(path)
    for name in ("epochs", "rollouts", "found_at"):
        integer(getattr(skill, name), f"{where}.{name}", 0, MAX_COUNT, bad)
    integer(skill.dmp, f"{where}.dmp", 0, N_DMPS - 1, bad)
    choice(skill.event, EVENTS, f"{where}.event", bad)
    number(skill.competence, f"{where}.competence", 0.0, 1.0, bad, " (a rate)")
    if len(skill.by_posture) != len(POSTURES):
        raise bad(f"{where}.by_posture must have {len(POSTURES)} rates, one per posture, got {show(list(skill.by_posture))}")
    for i, rate in enumerate(skill.by_posture):
        number(rate, f"{where}.by_posture[{i}]", 0.0, 1.0, bad, " (a rate)")
    for i, posture in enumerate(skill.learnt_at):
        choice(posture, tuple(sorted(POSTURES)), f"{where}.learnt_at[{i}]", bad)
    if skill.epochs > config.development.epochs:
        raise _invalid(path, f"{where}.epochs", f"is {skill.epochs}, more than development.epochs ({config.development.epochs})")
    return skill


def _entries(path: str | Path, field: str, value: object, most: int) -> list:
    if not isinstance(value, list) or len(value) > most:
        raise _invalid(path, field, f"must be a list of at most {most} entries, got {show(value)}")
    return value


def _training(path: str | Path, value: object) -> list[dict]:
    return [_record(path, Training, entry, f"training[{i}]").to_dict()
            for i, entry in enumerate(_entries(path, "training", value, MAX_TRAINING_ENTRIES))]


def _machine(path: str | Path, value: object) -> dict[str, str]:
    """The build and CPU that wrote the file (:func:`imagery.provenance.machine`): short strings by name."""
    if not (isinstance(value, dict) and len(value) <= 32
            and all(isinstance(k, str) and isinstance(v, str) and len(k) <= 40 and len(v) <= 200 for k, v in value.items())):
        raise _invalid(path, "machine", f"must map names to short strings (imagery.provenance.machine()), got {show(value)}")
    return dict(value)


def _maps(path: str | Path, value: object) -> dict[str, type]:
    """The map classes a checkpoint names: each an ``nn.Module`` subclass of an already imported module,
    and a map of its role (:func:`may_be`), checked before any of them is built."""
    if not isinstance(value, dict) or set(value) != set(MAPS):
        raise _invalid(path, "maps", f"must name the class of each of {', '.join(MAPS)}, got {show(value)}")
    classes = {}
    for name in MAPS:
        where = value[name]
        if not isinstance(where, str) or len(where) > 300 or resolve_class(where) is None:
            raise _invalid(path, f"maps.{name}", f"must name an nn.Module subclass of an imported module (import it before loading; imagery inspect and sequence: --import MODULE), got {show(where)}")
        cls = resolve_class(where)
        assert cls is not None  # resolved just above
        if not may_be(name, cls):
            raise _invalid(path, f"maps.{name}", f"names a class that is not a map: {why_not(name, cls)}")
        classes[name] = cls
    return classes


def _history(path: str | Path, value: object, infant: Infant) -> list[dict]:
    """Its stage A age by age (each entry a :class:`Stage`): ages rising, each age's detectors among
    the next one's, what it acquired adding up to its skills, and its rollouts to its own."""
    if not isinstance(value, list) or len(value) > len(AGES) or bool(value) != infant.developed:
        raise _invalid(path, "history", f"must list one entry per age it developed at (at most {len(AGES)}; none before it develops), got {show(value)}")
    stages = [_record(path, Stage, entry, f"history[{i}]") for i, entry in enumerate(value)]
    for i, stage in enumerate(stages):
        before = stages[i - 1] if i else Stage(min(AGES), (), (), (), 0)
        if i and stage.age_months <= before.age_months:
            raise _invalid(path, f"history[{i}].age_months", f"must be an age after the one before ({before.age_months}), got {stage.age_months}")
        if len(stage.detectors) != AGES[stage.age_months] or not set(before.detectors) <= set(stage.detectors):
            raise _invalid(path, f"history[{i}].detectors", f"must be {AGES[stage.age_months]} detectors, the earlier age's among them, got {show(list(stage.detectors))}")
    if stages:
        last = stages[-1]
        if set(last.detectors) != set(infant.im_detectors):
            raise _invalid(path, "history", "ends with other detectors than its IM detectors")
        if last.age_months != infant.age_months or list(last.missing) != infant.missing:
            raise _invalid(path, "history", f"ends at {last.age_months} months missing {list(last.missing)}, the infant is {infant.age_months} months missing {infant.missing}")
        if sorted(e for h in stages for e in h.acquired) != sorted(s.event for s in infant.skills):
            raise _invalid(path, "history", "acquired other skills than the infant has")
        if sum(h.rollouts for h in stages) != infant.rollouts:
            raise _invalid(path, "history", f"spent other rollouts than the infant played ({infant.rollouts})")
    return [stage.to_dict() for stage in stages]


_VALIDATED = {"config", "age_months", "seed", "maps", "skills", "missing", "rollouts", "rejected", "developed", "training", "discarded",
              "history", "machine"}
#: Metadata a checkpoint may lack, having been written before infants recorded it.
_OPTIONAL = {"history", "machine"}


def _plain(path: str | Path, field: str, value: object, initial: object) -> Any:
    """A metadata value with no validator of its own: the type of ``initial``, plain JSON, bounded."""
    kind = type(initial)
    if type(value) is not kind:
        raise _invalid(path, field, f"must be a {kind.__name__}, got {show(value)}")
    if type(value) is int:
        integer(value, field, 0, MAX_COUNT, _refusal(path))
    if isinstance(value, (list, dict)) and len(value) > MAX_TRAINING_ENTRIES:
        raise _invalid(path, field, f"holds more than {MAX_TRAINING_ENTRIES} entries")
    return json.loads(json.dumps(value))  # a copy; the parser already refused NaN and deep nesting


def _from_metadata(path: str | Path, cls: type[Infant], meta: dict) -> "Infant":
    """An infant (its initial tensors) from validated checkpoint metadata; nothing read from its tensors yet."""
    for key in ("config", "age_months", "seed"):
        if key not in meta:
            raise _invalid(path, key, "is missing")
    if not isinstance(meta["config"], dict):
        raise _invalid(path, "config", f"must be an object, got {show(meta['config'])}")
    classes = _maps(path, meta.get("maps"))
    try:
        config = check_config(from_dict(InfantConfig, meta["config"], "config", complete=True))
        infant = cls(check_age(meta["age_months"]), check_seed(meta["seed"]), config, maps=classes)
    except (ConfigError, ValueError, TypeError) as error:
        raise checkpoint.CheckpointError(f"{path}: invalid infant metadata: {str(error)[:300]}") from None
    except (AttributeError, LookupError, RuntimeError) as error:  # a map of one's own whose __init__ fails
        names = ", ".join(f"{name} {cls.__qualname__}" for name, cls in classes.items())
        raise checkpoint.CheckpointError(f"{path}: its maps ({names}) could not be built: "
                                         f"{type(error).__name__}: {str(error)[:200]}") from None
    expected = set(infant._metadata())
    if not expected - _OPTIONAL <= set(meta) <= expected:
        missing, extra = sorted(expected - set(meta)), sorted(map(show, set(meta) - expected))[:3]
        raise _invalid(path, "fields", f"differ from an infant's (missing {missing}, unknown {extra})")
    bad = _refusal(path)
    infant.skills = [_skill(path, f"skills[{i}]", s, config) for i, s in enumerate(_entries(path, "skills", meta["skills"], N_DMPS))]
    infant.missing = events_list(meta["missing"], "missing", bad)
    infant.rollouts = integer(meta["rollouts"], "rollouts", 0, MAX_COUNT, bad)
    infant.rejected = integer(meta["rejected"], "rejected", 0, infant.rollouts, bad, " (its rollouts)")
    infant.developed = boolean(meta["developed"], "developed", bad)
    infant.training = _training(path, meta["training"])
    infant.discarded = [_record(path, Discarded, entry, f"discarded[{i}]").to_dict()
                        for i, entry in enumerate(_entries(path, "discarded", meta["discarded"], MAX_TRAINING_ENTRIES))]
    infant.machine = _machine(path, meta["machine"]) if "machine" in meta else None  # written before files recorded it
    # Fields this loader has no validator of its own for (added by a newer Infant): checked
    # against the type of their initial value, bounded, and copied.  Give a new field that is
    # read back into the model a validator above.
    for key in sorted(expected - _VALIDATED):
        if not hasattr(infant, key):
            raise _invalid(path, key, "is not an attribute of Infant (no validator for it)")
        setattr(infant, key, _plain(path, key, meta[key], getattr(infant, key)))
    # Consistency of what it did.
    dmps = [s.dmp for s in infant.skills]
    if len(set(dmps)) != len(dmps):
        raise _invalid(path, "skills", f"give one DMP two skills (DMPs {dmps})")
    if any(s.rollouts > infant.rollouts for s in infant.skills):
        raise _invalid(path, "skills", f"spent more rollouts than the infant played ({infant.rollouts})")
    if set(infant.missing) & {s.event for s in infant.skills}:
        raise _invalid(path, "missing", "lists an event the infant has a skill for")
    if not infant.developed and (infant.skills or infant.missing or infant.training or infant.rollouts):
        raise _invalid(path, "developed", "is false, but the infant has played, learnt or trained")
    if infant.training and not infant.skills:
        raise _invalid(path, "training", "is recorded for an infant without skills")
    return infant


def _check_tensors(path: str | Path, infant: Infant, tensors: dict[str, torch.Tensor]) -> None:
    """The values of the tensors (their names, dtypes and shapes were checked before they were read)."""
    bad = checkpoint.CheckpointError
    try:
        check_values(tensors, f"{path}: ")
    except NonFiniteError as error:
        raise bad(str(error)) from None
    for name, got in tensors.items():
        if got.dtype == torch.bool and got.numel() and int(got.view(torch.uint8).max()) > 1:
            raise bad(f"{path}: tensor {name} holds bytes that are not booleans")
        elif got.dtype == torch.int64 and got.numel() and not 0 <= int(got.min()) <= int(got.max()) <= MAX_COUNT:
            raise bad(f"{path}: tensor {name} must count in [0, {MAX_COUNT}]")
    enabled, taken = tensors["enabled"], tensors["taken"]
    if int(enabled.sum()) != AGES[infant.age_months]:
        raise bad(f"{path}: tensor enabled has {int(enabled.sum())} IM detectors, a {infant.age_months}-month infant has {AGES[infant.age_months]}")
    on = {EVENTS[i] for i in enabled.nonzero().flatten().tolist()}
    for i, skill in enumerate(infant.skills):
        if skill.event not in on:
            raise bad(f"{path}: invalid infant metadata: skills[{i}].event {skill.event} is not among its IM detectors ({', '.join(sorted(on))})")
    if not set(infant.missing) <= on:
        raise bad(f"{path}: invalid infant metadata: missing lists events that are not among its IM detectors")
    if sorted(taken.nonzero().flatten().tolist()) != sorted(s.dmp for s in infant.skills):
        raise bad(f"{path}: tensor taken does not mark exactly the DMPs of its skills")
    try:
        torch.Generator().set_state(tensors["generator"])
    except (RuntimeError, ValueError, TypeError) as error:
        raise bad(f"{path}: tensor generator is not a valid generator state ({str(error)[:80]})") from None
