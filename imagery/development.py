"""Stage A, skill acquisition through play (the seed's Figure 7.5, docs/model.md, "Stage A").

Exploration
    A random free DMP (drawn afresh for each batch, :attr:`DevelopmentConfig.exploration_dmp`)
    is reinitialised again and again from a random posture with noisy goal offsets and
    rolled out (:attr:`DevelopmentConfig.exploration_batch`
    reinitialisations at once, examined in order, so the first interesting one
    wins exactly as in the sequential pseudocode).  When an enabled detector whose
    event is not yet acquired fires, those parameters are kept and learnt.
    Exploration is bounded (:attr:`DevelopmentConfig.max_exploration_batches`):
    events never found are reported as missing skills.
Learning
    Up to ``epochs`` epochs, stopping once competence changes by less than
    ``min_competence_change``; the skill keeps the epoch's mean that tested best
    (``keep_best``).  Each epoch draws 10 PI^BB samples around the mean
    for each of the 4 postures (40 samples, one batched rollout) and makes one
    PI^BB update over them (cost 0 if the skill's event happened, else 1); C1 is
    then trained 10 times per posture with the teaching signal successes / 10.
    When learning ends, C1 is trained once more (10 rounds, postures
    interleaved) on the success rates of the last competence test.
Competence
    The mean DMP is rolled out 10 times from each posture (40 rollouts) with
    motor-execution noise on its goal offsets; on each success C2 learns the goal
    (teaching signal 1, 10 times) and C3 the transition (50 times); competence is
    successes / 40.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import Callable

import torch

from .brain import AffordanceModel, GoalModel, ImageryModel
from .events import EVENTS, EventConfig, detect
from .limits import ConfigError, check_floats, check_positive
from .validate import check_choices, choice_field
from .motor import DMP, PIBB, PIBBConfig, fit_dmp, pack_parameters
from .playground import N_JOINTS, N_PARAMS, Outcome, Playground
from .tasks import EventTask, retrieved
from .world import POSTURES

__all__ = ["DevelopmentConfig", "DevelopmentReport", "Development", "Skill", "develop", "smart_moves", "DISCARD_REASONS"]

N_POSTURES = len(POSTURES)
#: Why a skill just learnt is discarded (:meth:`Development.discard_reason`, :attr:`Infant.discarded`).
NEVER_REACHES, SOLVES_ALONE = DISCARD_REASONS = ("never reaches its goal", "retrieves the toy from a tool-far posture")
#: The postures' numbers (1..4, :data:`~imagery.world.POSTURES`), in the order of a table's columns.
POSTURE_NUMBERS = tuple(sorted(POSTURES))
#: How far below :attr:`DevelopmentConfig.hip_threshold` HIP must read for a goal to be unknown.
#: A fitted C2 holds success rates of 10 rollouts exactly, 0.5 among them, and float32 put a
#: rate of 0.5 either side of the gate by 3e-8, infant by infant and machine by machine: a
#: rate at the gate reads as at it (known), as the gate means.
HIP_TOLERANCE = 1e-4


@dataclass(frozen=True)
class DevelopmentConfig:
    """Stage A (docs/model.md, "Stage A"): exploration, PI^BB learning, competence."""

    #: Candidate movements rolled out together while exploring (one batch).
    exploration_batch: int = 40
    #: Exploration gives up after this many batches in all and reports the skills not found.
    max_exploration_batches: int = 40
    #: Which free DMP an exploration batch varies: "redrawn", one drawn afresh for every batch,
    #: or "kept", the same one until it finds an event (the seed's pseudocode): a kept DMP
    #: whose smart move never reaches the toy spends the whole budget (docs/choices.md).
    exploration_dmp: str = choice_field("redrawn", ("redrawn", "kept"))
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
    #: docs/model.md's guard (named for the extra DMPs, which it first served; it applies to
    #: every skill): no skill keeps a movement that brings the toy within reach from a posture
    #: where the toy is not in the rake's pocket (:meth:`~imagery.world.RakeState.holds`), a
    #: one-move solution of a tool-far situation; it is discarded and recorded
    #: (Infant.discarded), what C1-C3 learnt from it is undone, its DMP stays free and play
    #: goes on.  False: no guard (the seed has none).  A skill that never reaches its goal
    #: from the postures it was learnt at is discarded either way.
    guard_extra_dmps: bool = True
    #: PI^BB's mean hops between postures' solutions (binary costs average the successes of
    #: every posture): True keeps the epoch's mean whose competence test was best (the
    #: movement that worked best), False the last one (the seed's PI^BB).
    keep_best: bool = True
    #: How an extra DMP starts (docs/model.md, "Extra DMPs"): "free", a free DMP's own random
    #: parameters; or "re-aimed", the infant's skill for the event with its goal offsets
    #: moved by the joint offset from the posture where it is unknown to the posture where
    #: it works best (the same movement, started by bringing the tool to where it is known
    #: to work; offset goals only: an absolute goal already ends in the same place from every
    #: posture): an alternative in the ablation, not the default (docs/choices.md).
    extra_dmp_start: str = choice_field("free", ("free", "re-aimed"))
    #: Share of an exploration batch's candidates, at a posture where an acquired event is
    #: unknown, that start re-aimed (the rest explore the free DMP, for new events).
    reaimed_share: float = 0.5
    #: What C3 learns from a competence test: "all" its rollouts (what the skill really
    #: does from each posture, docs/model.md, "C3 learns what really happened"), or only the
    #: "successes" (the seed's pseudocode).
    c3_learns: str = choice_field("all", ("all", "successes"))
    #: What C2 (HIP) learns from a competence test, per posture: "outcomes", every rollout's
    #: (a target of 1 for a success, 0 for a failure, so HIP estimates how reachable the goal
    #: is from there, and is low where the skill fails: the extra DMPs' gate), or only the
    #: "successes" (target 1, the seed's pseudocode: trained on positives alone, the linear
    #: read-out generalises to every similar situation).  With "outcomes", a skill's learning
    #: ends with C2 made to hold exactly, at each posture, the best that the goal's skills
    #: reach there (:meth:`~imagery.brain.DeltaRuleMap.fit`; HIP is read at the four postures only).
    c2_learns: str = choice_field("outcomes", ("outcomes", "successes"))

    def __post_init__(self) -> None:
        for name in ("exploration_batch", "max_exploration_batches", "epochs", "min_epochs", "competence_rollouts", "c1_repeats", "c2_repeats", "som_repeats"):
            check_positive("development", name, getattr(self, name), integer=True)
        check_floats(self)
        check_choices(self, "development")
        if self.min_epochs > self.epochs:
            raise ConfigError(f"development.min_epochs ({self.min_epochs}) must be <= development.epochs ({self.epochs})")


@dataclass(frozen=True)
class Skill:
    """One acquired skill: a DMP (PMC neuron) that makes an event happen."""

    dmp: int
    event: str
    competence: float
    epochs: int
    #: Rollouts spent on it: exploration until found, learning, competence.
    rollouts: int
    #: Success rate from each of the postures 1..4 in the last competence test.
    by_posture: tuple[float, ...] = (0.0,) * N_POSTURES
    #: The posture its event was discovered from, and the postures PI^BB sampled
    #: (all four for a new event; for an extra DMP, those its earlier skill missed).
    found_at: int = 0
    learnt_at: tuple[int, ...] = tuple(sorted(POSTURES))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"by_posture": list(self.by_posture), "learnt_at": list(self.learnt_at)}


def smart_moves(dmp: DMP, n: int, std: float, bend: float, generator: torch.Generator, home: torch.Tensor | None = None) -> torch.Tensor:
    """Initial skill parameters (n, N_PARAMS): the DMP imitating random minimum-jerk reaches.

    Each demonstration moves every joint by a random offset (std ``std`` rad) along a
    minimum-jerk profile bent by a random over- or undershoot (``bend`` times the
    offset at mid-movement); goals and weights are fitted by the DMP's locally
    weighted regression (the basic DMP's imitation, docs/model.md).  The reaches start
    at ``home`` (n, 7), so the goals are joint angles; without it they start at 0
    and the goals are offsets.
    """
    s = torch.linspace(0.0, 1.0, dmp.n_steps + 1)
    minimum_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    offset = std * torch.randn(n, N_JOINTS, generator=generator)
    overshoot = bend * torch.randn(n, N_JOINTS, generator=generator) * offset
    demonstration = minimum_jerk[None, :, None] * offset[:, None, :] + torch.sin(torch.pi * s)[None, :, None] * overshoot[:, None, :]
    goal, weights = fit_dmp(dmp, demonstration)  # starts at 0: goals are offsets
    return pack_parameters(goal if home is None else home + goal, weights)


@dataclass
class DevelopmentReport:
    """What stage A produced, for the infant to apply (:meth:`~imagery.infant.Infant.apply`).

    The maps C1, C2 and C3 learn in place while the infant plays (that is their
    learning); everything else stage A decides is here.
    """

    theta: torch.Tensor  # (n_dmps, N_PARAMS) the DMPs' parameters after play
    taken: torch.Tensor  # (n_dmps,) bool: DMPs that carry a skill
    skills: list[Skill]
    missing: list[str]  # enabled events for which no skill was found
    rollouts: int
    #: Movements rejected because their trajectory was not finite (see Playground.perform).
    rejected: int
    #: Skills learnt and then discarded, with the reason (:attr:`DevelopmentConfig.guard_extra_dmps`).
    discarded: list[dict]


@dataclass
class Competence:
    """One competence test of a DMP (docs/model.md, "Competence"): 40 rollouts, 10 per posture."""

    postures: torch.Tensor  # (40,) the posture of each rollout, 1..4
    success: torch.Tensor  # (40,) bool: the skill's event happened
    outcome: Outcome  # the rollouts'
    #: Success rate, and rate of rollouts that leave the toy within reach, from each posture 1..4.
    by_posture: tuple[float, ...]
    retrieving: tuple[float, ...]

    @property
    def rate(self) -> float:
        return float(self.success.float().mean())


class Development:
    """One infant's stage A: its playground, options and generator, and the maps it trains.

    ``affordance``, ``goals``, ``imagery`` are C1, C2, C3 (they learn in place);
    :meth:`run` returns a :class:`DevelopmentReport` and changes nothing else.
    """

    def __init__(self, playground: Playground, config: DevelopmentConfig, events: EventConfig, generator: torch.Generator,
                 affordance: AffordanceModel, goals: GoalModel, imagery: ImageryModel) -> None:
        self.playground = playground
        self.config = config
        self.events = events
        self.generator = generator
        self.affordance, self.goals, self.imagery = affordance, goals, imagery
        self.rollouts = 0
        self.rejected = 0
        #: (4,) bool: at which postures 1..4 the toy starts in the rake's pocket (the guard's tool-far postures are the others).
        self.pocketed = tuple(bool(x) for x in playground.table.rake_state(playground.posture(torch.tensor(POSTURE_NUMBERS))).holds(playground.toy_start, playground.table.config.toy_radius))
        # Goal offsets (rad) and shape weights live on different scales: a diagonal
        # exploration covariance with one std for each.
        self.covariance = torch.cat(
            [torch.full((N_JOINTS,), config.goal_std**2), torch.full((N_PARAMS - N_JOINTS,), config.weight_std**2)]
        )

    def perform(self, theta: torch.Tensor, postures: torch.Tensor) -> Outcome:
        self.rollouts += theta.shape[0]
        outcome = self.playground.perform(theta, self.playground.posture(postures))
        self.rejected += int(outcome.rejected.sum())
        return outcome

    def per_posture(self, n: int) -> torch.Tensor:
        return torch.tensor(POSTURE_NUMBERS).repeat_interleave(n)

    def novel(self, wanted: torch.Tensor, enabled: torch.Tensor) -> torch.Tensor:
        """(6, 4) bool: which event, seen from which posture, is worth learning now.

        An enabled event not yet acquired is new from everywhere.  An acquired one
        (its detector disabled) is new only where HIP says it is not known to be
        reachable (C2 below :attr:`DevelopmentConfig.hip_threshold`), where an extra
        DMP may learn it: the seed's "the case whereby only 1 DMP cannot meet the
        constraint of initial postures".
        """
        table = wanted[:, None].expand(-1, N_POSTURES).clone()
        with torch.no_grad():
            unknown = (self.goals(self.playground.posture_view(torch.tensor(POSTURE_NUMBERS))) < self.config.hip_threshold - HIP_TOLERANCE).T
        table |= (enabled & ~wanted)[:, None] & unknown
        return table

    def reaimed(self, skills: list[Skill], theta: torch.Tensor, novel: torch.Tensor, wanted: torch.Tensor) -> dict[int, torch.Tensor]:
        """Posture -> (k, N_PARAMS) starts of extra DMPs there: each acquired skill whose event is
        novel at that posture, its goal offsets moved by (best posture - that posture)."""
        c = self.config
        if c.extra_dmp_start != "re-aimed" or self.playground.goals != "offset":
            return {}
        out: dict[int, list[torch.Tensor]] = {}
        for skill in skills:
            e = EVENTS.index(skill.event)
            if bool(wanted[e]):
                continue
            best = POSTURE_NUMBERS[max(range(N_POSTURES), key=lambda i: skill.by_posture[i])]
            for p in POSTURE_NUMBERS:
                if bool(novel[e, p - 1]) and skill.by_posture[p - 1] < skill.by_posture[best - 1]:
                    start = theta[skill.dmp].clone()
                    start[:N_JOINTS] += self.playground.posture(best) - self.playground.posture(p)
                    out.setdefault(p, []).append(start)
        return {p: torch.stack(v) for p, v in out.items()}

    def explore(self, theta: torch.Tensor, novel: torch.Tensor, reaimed: dict[int, torch.Tensor] | None = None) -> tuple[torch.Tensor, int, int] | None:
        """One exploration batch around a DMP's parameters ``theta``: (parameters, event, posture) of the first novel event, or None.

        ``reaimed``: posture -> starts of extra DMPs (:meth:`reaimed`); a share
        (:attr:`DevelopmentConfig.reaimed_share`) of the candidates at those postures start from one of them."""
        c = self.config
        n = c.exploration_batch
        postures = torch.randint(1, N_POSTURES + 1, (n,), generator=self.generator)
        theta = theta.expand(n, -1).clone()
        if reaimed:
            coin = torch.rand(n, generator=self.generator) < c.reaimed_share
            for p, starts in reaimed.items():
                at = ((postures == p) & coin).nonzero().flatten()
                if len(at):
                    theta[at] = starts[torch.randint(len(starts), (len(at),), generator=self.generator)]
        theta[:, :N_JOINTS] += c.exploration_goal_std * torch.randn(n, N_JOINTS, generator=self.generator)
        events = detect(self.perform(theta, postures).rollout, self.events)
        hits = (events >= 0) & novel[events.clamp(min=0), postures - 1]
        if not bool(hits.any()):
            return None
        first = int(hits.nonzero()[0])
        return theta[first], int(events[first]), int(postures[first])

    def measure(self, task: EventTask, mean: torch.Tensor) -> Competence:
        """The competence test of parameters ``mean``: rolled out from each posture with motor-execution noise."""
        c = self.config
        postures = self.per_posture(c.competence_rollouts)
        theta = mean.expand(len(postures), -1).clone()
        theta[:, :N_JOINTS] += c.execution_noise * torch.randn(len(postures), N_JOINTS, generator=self.generator)
        outcome = self.perform(theta, postures)
        success = task.achieved(outcome.rollout)
        within = retrieved(outcome.toy_end, self.playground.table.config)
        by_posture, retrieving = (
            tuple(round(float(x[postures == p].float().mean()), 4) for p in POSTURE_NUMBERS) for x in (success, within)
        )
        return Competence(postures, success, outcome, by_posture, retrieving)

    def solves_alone(self, mean: torch.Tensor, test: Competence, where: tuple[int, ...]) -> bool:
        """The guard's one-move solution: from a posture of ``where`` the guard calls tool-far,
        the skill brings the toy within reach, as learnt (``mean``, no motor noise) or in half
        its competence rollouts (``test``)."""
        far = [p for p in where if not self.pocketed[p - 1]]
        if not far:
            return False
        if max(test.retrieving[p - 1] for p in far) >= 0.5:
            return True
        outcome = self.perform(mean.expand(len(far), -1), torch.tensor(far))
        return bool(retrieved(outcome.toy_end, self.playground.table.config).any())

    def discard_reason(self, mean: torch.Tensor, test: Competence, where: tuple[int, ...]) -> str | None:
        """Why a skill just learnt (its ``mean`` and competence ``test``, learnt at postures
        ``where``) is discarded, or None where it is kept."""
        if max(test.by_posture[p - 1] for p in where) == 0:
            return NEVER_REACHES  # is no skill, or adds nothing to the earlier one
        if self.config.guard_extra_dmps and self.solves_alone(mean, test, where):
            return SOLVES_ALONE
        return None

    def learn_from(self, dmp: int, task: EventTask, test: Competence, known: torch.Tensor) -> None:
        """C2 and C3 learn from a competence test of DMP ``dmp``: C2 the goal, C3 the outcomes.

        ``known`` (4,): HIP of the goal at each posture before this skill, which an
        ``"outcomes"`` C2 keeps where the skill does less well (the goal stays reachable
        from there by the skills that reached it)."""
        c = self.config
        view = self.playground.posture_view
        for p in POSTURE_NUMBERS:
            at = test.postures == p
            hits = test.success & at
            learnt = hits if c.c3_learns == "successes" else at
            before = view(p)
            # C2 learns the same sample for every success; C3 learns the rollouts'
            # outcomes interleaved, so that it imagines their average, not the last one.
            if c.c2_learns == "outcomes":
                rate = max(float(hits.sum()) / int(at.sum()), float(known[p - 1]))
                self.goals.learn(before, task.event, rate, repeats=c.c2_repeats * int(at.sum()))
            elif bool(hits.any()):
                self.goals.learn(before, task.event, 1.0, repeats=c.c2_repeats * int(hits.sum()))
            if bool(learnt.any()):
                self.imagery.learn_outcomes(before, dmp, test.outcome.seen_after[learnt], repeats=c.som_repeats)

    def learn(self, dmp: int, task: EventTask, theta: torch.Tensor, where: tuple[int, ...]) -> tuple[torch.Tensor, Competence, int]:
        """PI^BB on DMP ``dmp`` for ``task`` from ``theta``, sampling postures ``where``.

        Returns (the mean kept, its competence test, epochs run): the last epoch's, or with
        :attr:`DevelopmentConfig.keep_best` the best-tested epoch's.
        """
        c = self.config
        k = c.pibb.n_samples
        postures = torch.tensor(where).repeat_interleave(k)
        # One PI^BB update over the K samples of every posture (one batched rollout).
        pibb = PIBB(theta, dataclasses.replace(c.pibb, n_samples=len(postures)), self.covariance)
        views = self.playground.posture_view(torch.tensor(POSTURE_NUMBERS))
        with torch.no_grad():
            known = self.goals(views)[:, task.event].clamp(0.0, 1.0)
        previous = None
        best: tuple[torch.Tensor, Competence, int] | None = None
        for epoch in range(1, c.epochs + 1):
            samples = pibb.ask(self.generator)
            outcome = self.perform(samples, postures)
            costs = task.cost(outcome.rollout)
            mean = pibb.tell(samples, costs)
            for p in where:
                rate = float((costs[postures == p] == 0).float().mean())
                self.affordance.learn(self.playground.posture_view(p), dmp, rate, repeats=c.c1_repeats)
            test = self.measure(task, mean)
            self.learn_from(dmp, task, test, known)
            if best is None or test.rate > best[1].rate or not c.keep_best:
                best = (mean, test, epoch)
            if epoch >= c.min_epochs and previous is not None and abs(test.rate - previous) < c.min_competence_change:
                break
            previous = test.rate
        assert best is not None  # epochs >= 1 (DevelopmentConfig)
        mean, test, _ = best
        # C1 last learns what the final competence test measured, postures interleaved:
        # the per-epoch signals come from noisy exploratory samples, posture after
        # posture on strongly correlated inputs, and left skills mis-ranked.
        for _ in range(c.c1_repeats):
            for p in POSTURE_NUMBERS:
                self.affordance.learn(self.playground.posture_view(p), dmp, test.by_posture[p - 1])
        if c.c2_learns == "outcomes":  # and HIP what the kept skill (or an earlier one) reaches from each posture
            reached = torch.maximum(torch.tensor(test.by_posture, dtype=known.dtype), known)
            self.goals.fit(views, task.event, reached)
        return mean, test, epoch

    def run(self, theta: torch.Tensor, enabled: torch.Tensor, progress: Callable[[Skill], object] | None = None,
            discovered: Callable[[int, int, torch.Tensor], object] | None = None,
            before: DevelopmentReport | None = None) -> DevelopmentReport:
        """Play from DMP parameters ``theta`` (n_dmps, N_PARAMS) with the IM detectors ``enabled`` (6,).

        ``progress(skill)`` is called as each skill is acquired, ``discovered(dmp, event,
        parameters)`` as each event is found, before PI^BB learns it.  ``before``: play goes
        on from an earlier stage A (an infant that matures): its skills and DMPs are kept,
        the enabled events it has no skill for are wanted, and the report holds both.
        """
        c = self.config
        theta, taken = theta.clone(), torch.zeros(theta.shape[0], dtype=torch.bool)
        skills: list[Skill] = []
        discarded: list[dict] = []
        wanted = enabled.clone()
        if before is not None:
            taken, skills, discarded = before.taken.clone(), list(before.skills), list(before.discarded)
            for skill in skills:
                wanted[EVENTS.index(skill.event)] = False
        batches = 0
        current = None
        spent_exploring = 0
        while batches < c.max_exploration_batches:
            novel = self.novel(wanted, enabled)
            free = (~taken).nonzero().flatten()
            if len(free) <= int(wanted.sum()):
                novel &= wanted[:, None]  # the last free DMPs are the new events' (none taken by an extra DMP)
            if not bool(novel.any()) or len(free) == 0:  # play goes on while some event is new from some posture
                break
            if current is None:
                current = int(free[torch.randint(len(free), (1,), generator=self.generator)])
            start = self.rollouts
            found = self.explore(theta[current], novel, self.reaimed(skills, theta, novel, wanted))
            batches += 1
            spent_exploring += self.rollouts - start
            if found is None:
                if c.exploration_dmp == "redrawn":
                    current = None
                continue
            parameters, event, posture = found
            # A new event is learnt from every posture (the seed); an acquired one again
            # only from the postures its skill does not reach.
            where = tuple(p for p in POSTURE_NUMBERS if bool(novel[event, p - 1]))
            if discovered is not None:
                discovered(current, event, parameters)
            start = self.rollouts
            maps = (self.affordance, self.goals, self.imagery)
            # What the maps were, for a discarded skill to teach nothing.
            kept = [copy.deepcopy(m.state_dict()) for m in maps]
            mean, test, epochs = self.learn(current, EventTask(event, self.events), parameters, where)
            reason = self.discard_reason(mean, test, where)
            if reason is not None:
                # Discarded: the DMP stays free, the event stays wanted and play goes on.
                discarded.append({"event": EVENTS[event], "dmp": current, "learnt_at": list(where), "reason": reason})
                for m, state in zip(maps, kept):
                    m.load_state_dict(state)
                current, spent_exploring = None, 0
                continue
            theta[current] = mean
            taken[current] = True
            wanted[event] = False  # the detector of an acquired event is disabled
            skills.append(Skill(current, EVENTS[event], round(test.rate, 4), epochs, spent_exploring + self.rollouts - start,
                                test.by_posture, posture, where))
            if progress is not None:
                progress(skills[-1])
            current, spent_exploring = None, 0
        missing = [EVENTS[e] for e in wanted.nonzero().flatten().tolist()]
        return DevelopmentReport(theta, taken, skills, missing, self.rollouts, self.rejected, discarded)


def develop(playground: Playground, config: DevelopmentConfig, events: EventConfig, generator: torch.Generator,
            affordance: AffordanceModel, goals: GoalModel, imagery: ImageryModel, theta: torch.Tensor, enabled: torch.Tensor,
            progress: Callable[[Skill], object] | None = None, discovered: Callable[[int, int, torch.Tensor], object] | None = None,
            before: DevelopmentReport | None = None) -> DevelopmentReport:
    """Stage A from DMP parameters ``theta`` with the detectors ``enabled``: see :meth:`Development.run`."""
    return Development(playground, config, events, generator, affordance, goals, imagery).run(theta, enabled, progress, discovered, before)
