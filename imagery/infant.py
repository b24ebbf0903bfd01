"""An infant: its age and detectors, its ten DMPs and its maps; developing, saving, loading.

>>> infant = Infant(age_months=22, seed=0)
>>> infant.develop()                      # stage A: play
>>> infant.save("infant.safetensors")
>>> same = Infant.load("infant.safetensors")

Age sets how many of the six IM detectors are enabled (14, 16, 18, 20, 22 months
= 2, 3, 4, 5, 6 detectors, MODEL.md); which ones is drawn from the infant's own
generator, seeded by ``seed``, as is everything else it does.  Its learnt state
is torch tensors and ``nn.Module`` state_dicts, saved with safetensors (no
pickle); the JSON metadata in the file's header holds the format version, the
whole :class:`~imagery.config.InfantConfig`, the seed, the skills with their
event and competence, and a content hash.
"""

from __future__ import annotations

from pathlib import Path

import torch

from . import checkpoint
from .brain import AffordanceMap, GoalMap, ImagerySOM, QMap
from .config import AGES, ConfigError, InfantConfig, from_dict, to_dict
from .development import Skill, develop, smart_moves
from .events import EVENTS
from .playground import shared_playground

__all__ = ["Infant", "AGES", "N_DMPS", "FORMAT_VERSION"]

N_DMPS = 10
FORMAT_VERSION = 2
_MAX_SEED = 2**63 - 1


def check_age(age_months) -> int:
    if isinstance(age_months, bool) or not isinstance(age_months, int) or age_months not in AGES:
        raise ValueError(f"age must be one of {', '.join(map(str, AGES))} months, got {age_months!r}")
    return age_months


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= _MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, 2**63 - 1], got {seed!r}")
    return seed


class Infant:
    """A simulated infant (MODEL.md): detectors, DMPs, C1 (affordance), C2 (goals), C3 (imagery), C4 (Q)."""

    def __init__(self, age_months: int, seed: int, config: InfantConfig = InfantConfig()):
        self.age_months = check_age(age_months)
        self.seed = check_seed(seed)
        self.config = config
        self.playground = shared_playground(config.table, config.camera, config.skill_goals)
        self.generator = torch.Generator().manual_seed(seed)
        n_pc = self.playground.n_pc
        n = AGES[age_months]
        if config.detectors == "pull-first":  # pull (event 0) plus n - 1 interaction detectors
            chosen = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(len(EVENTS) - 1, generator=self.generator)[: n - 1]])
        else:
            chosen = torch.randperm(len(EVENTS), generator=self.generator)[:n]
        self.enabled = torch.zeros(len(EVENTS), dtype=torch.bool)
        self.enabled[chosen] = True
        dev = config.development
        # Absolute goals: each smart move is a reach from one of the postures.
        home = None
        if config.skill_goals == "absolute":
            home = self.playground.postures[torch.randint(len(self.playground.postures), (N_DMPS,), generator=self.generator)]
        self.theta = smart_moves(self.playground.dmp, N_DMPS, dev.smart_move_std, dev.smart_move_bend, self.generator, home)
        self.taken = torch.zeros(N_DMPS, dtype=torch.bool)
        self.affordance = AffordanceMap(n_pc, N_DMPS, config.affordance)
        self.goals = GoalMap(n_pc, len(EVENTS), config.goals)
        self.imagery = ImagerySOM(n_pc, N_DMPS, config.imagery, self.generator)
        self.q = QMap(n_pc, N_DMPS, config.q)
        self.skills: list[Skill] = []
        self.missing: list[str] = []
        self.rollouts = 0
        #: Movements rejected because their trajectory was not finite (see Playground.perform).
        self.rejected = 0
        #: Extra-DMP skills learnt and then discarded in stage A, with the reason
        #: (:attr:`~imagery.config.DevelopmentConfig.guard_extra_dmps`).
        self.discarded: list[dict] = []
        self.developed = False
        #: Stage B training so far: one {"child", "posture", "trials"} entry per call.
        self.training: list[dict] = []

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
    def develop(self, progress=None) -> "Infant":
        """Stage A: play until every enabled event has a skill (or exploration gives up)."""
        if self.developed:
            raise RuntimeError("this infant has already developed (stage A runs once)")
        develop(self, progress)
        self.developed = True
        return self

    def summary(self) -> dict:
        """What it learnt, as JSON-able data (``imagery inspect --json``)."""
        views = self.playground.posture_view(torch.arange(1, 5))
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
            "affordance": {str(p + 1): [round(float(a), 4) for a in affordance[p]] for p in range(4)},
            "goals": {str(p + 1): {EVENTS[g]: round(float(goals[p, g]), 4) for g in range(len(EVENTS))} for p in range(4)},
        }

    # -- checkpoints -----------------------------------------------------------------
    def _tensors(self) -> dict[str, torch.Tensor]:
        tensors = {"theta": self.theta, "taken": self.taken, "enabled": self.enabled, "generator": self.generator.get_state()}
        for prefix, module in (("c1", self.affordance), ("c2", self.goals), ("c3", self.imagery), ("c4", self.q)):
            for name, value in module.state_dict().items():
                tensors[f"{prefix}.{name}"] = value
        return tensors

    def _metadata(self) -> dict:
        return {
            "age_months": self.age_months,
            "seed": self.seed,
            "config": to_dict(self.config),
            "skills": [s.to_dict() for s in self.skills],
            "missing": list(self.missing),
            "rollouts": self.rollouts,
            "rejected": self.rejected,
            "discarded": list(self.discarded),
            "developed": self.developed,
            "training": list(self.training),
        }

    def save(self, path: str | Path) -> Path:
        """Write the infant to ``path`` (safetensors, atomically)."""
        return checkpoint.write(path, self._tensors(), self._metadata(), FORMAT_VERSION)

    @classmethod
    def load(cls, path: str | Path) -> "Infant":
        """Read an infant saved by :meth:`save`; a bad file raises :class:`~imagery.checkpoint.CheckpointError`."""
        tensors, meta = checkpoint.read(path, FORMAT_VERSION)
        bad = checkpoint.CheckpointError
        try:
            config = from_dict(InfantConfig, meta["config"])
            infant = cls(meta["age_months"], meta["seed"], config)
            infant.skills = [Skill(**(s | {"by_posture": tuple(s["by_posture"]), "learnt_at": tuple(s["learnt_at"])})) for s in meta["skills"]]
            infant.missing = [str(e) for e in meta["missing"]]
            infant.rollouts = int(meta["rollouts"])
            infant.rejected = int(meta["rejected"])
            infant.discarded = [dict(d) for d in meta["discarded"]]
            infant.developed = bool(meta["developed"])
            infant.training = list(meta["training"])
        except (KeyError, TypeError, ValueError, ConfigError) as error:
            raise bad(f"{path}: invalid infant metadata ({error})") from None
        expected = infant._tensors()
        if set(tensors) != set(expected):
            missing = sorted(set(expected) - set(tensors))
            extra = sorted(set(tensors) - set(expected))
            raise bad(f"{path}: unexpected tensors (missing {missing}, unknown {extra})")
        for name, value in expected.items():
            got = tensors[name]
            if got.shape != value.shape or got.dtype != value.dtype:
                raise bad(f"{path}: tensor {name} is {got.dtype}{tuple(got.shape)}, expected {value.dtype}{tuple(value.shape)}")
            if got.is_floating_point() and not bool(torch.isfinite(got).all()):
                raise bad(f"{path}: tensor {name} holds NaN or infinite values")
        for skill in infant.skills:
            if skill.event not in EVENTS or not 0 <= skill.dmp < N_DMPS:
                raise bad(f"{path}: invalid skill {skill}")
        infant.theta.copy_(tensors["theta"])
        infant.taken.copy_(tensors["taken"])
        infant.enabled.copy_(tensors["enabled"])
        infant.generator.set_state(tensors["generator"])
        for prefix, module in (("c1", infant.affordance), ("c2", infant.goals), ("c3", infant.imagery), ("c4", infant.q)):
            module.load_state_dict({k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")})
        return infant
