"""Stage A, skill acquisition through play (the seed's Figure 7.5, MODEL.md "Stage A").

Exploration
    A random free DMP is reinitialised again and again from a random posture with
    noisy goal offsets and rolled out (:attr:`DevelopmentConfig.exploration_batch`
    reinitialisations at once, examined in order, so the first interesting one
    wins exactly as in the sequential pseudocode).  When an enabled detector whose
    event is not yet acquired fires, those parameters are kept and learnt.
    Exploration is bounded (:attr:`DevelopmentConfig.max_exploration_batches`):
    events never found are reported as missing skills.
Learning
    Up to ``epochs`` epochs, stopping once competence changes by less than
    ``min_competence_change``.  Each epoch draws 10 PI^BB samples around the mean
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

import dataclasses
from dataclasses import dataclass

import torch

from .events import EVENTS, detect
from .motor import decay_covariance, fit_dmp, pack_parameters, sample, update, weights_from_costs

__all__ = ["Skill", "develop", "smart_moves"]

N_POSTURES = 4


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
    by_posture: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    #: The posture its event was discovered from, and the postures PI^BB sampled
    #: (all four for a new event; for an extra DMP, those its earlier skill missed).
    found_at: int = 0
    learnt_at: tuple[int, ...] = (1, 2, 3, 4)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"by_posture": list(self.by_posture), "learnt_at": list(self.learnt_at)}


def smart_moves(dmp, n: int, std: float, bend: float, generator: torch.Generator, home: torch.Tensor | None = None) -> torch.Tensor:
    """Initial skill parameters (n, 35): the DMP imitating random minimum-jerk reaches.

    Each demonstration moves every joint by a random offset (std ``std`` rad) along a
    minimum-jerk profile bent by a random over- or undershoot (``bend`` times the
    offset at mid-movement); goals and weights are fitted by the DMP's locally
    weighted regression (the basic DMP's imitation, MODEL.md).  The reaches start
    at ``home`` (n, 7), so the goals are joint angles; without it they start at 0
    and the goals are offsets.
    """
    s = torch.linspace(0.0, 1.0, dmp.n_steps + 1)
    minimum_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    offset = std * torch.randn(n, 7, generator=generator)
    overshoot = bend * torch.randn(n, 7, generator=generator) * offset
    demonstration = minimum_jerk[None, :, None] * offset[:, None, :] + torch.sin(torch.pi * s)[None, :, None] * overshoot[:, None, :]
    goal, weights = fit_dmp(dmp, demonstration)  # starts at 0: goals are offsets
    return pack_parameters(goal if home is None else home + goal, weights)


class _Stage:
    """The working state of one infant's stage A (kept out of :class:`~imagery.infant.Infant`)."""

    def __init__(self, infant, progress):
        self.infant = infant
        self.playground = infant.playground
        self.config = infant.config.development
        self.generator = infant.generator
        self.progress = progress
        self.rollouts = 0
        # Goal offsets (rad) and shape weights live on different scales: a diagonal
        # exploration covariance with one std for each.
        self.covariance = torch.cat(
            [torch.full((7,), self.config.goal_std**2), torch.full((28,), self.config.weight_std**2)]
        )

    def perform(self, theta, postures):
        self.rollouts += theta.shape[0]
        outcome = self.playground.perform(theta, self.playground.posture(postures))
        self.infant.rejected += int(outcome.rejected.sum())
        return outcome

    def per_posture(self, n: int) -> torch.Tensor:
        return torch.arange(1, N_POSTURES + 1).repeat_interleave(n)

    def novel(self, wanted: torch.Tensor) -> torch.Tensor:
        """(6, 4) bool: which event, seen from which posture, is worth learning now.

        An enabled event not yet acquired is new from everywhere.  An acquired one
        (its detector disabled) is new only where HIP says it is not known to be
        reachable (C2 below :attr:`DevelopmentConfig.hip_threshold`), when the extra
        DMPs are in use for it: the seed's "the case whereby only 1 DMP cannot meet
        the constraint of initial postures".
        """
        c = self.config
        table = wanted[:, None].expand(-1, N_POSTURES).clone()
        if c.extra_dmps:
            with torch.no_grad():
                unknown = (self.infant.goals(self.playground.posture_view(torch.arange(1, N_POSTURES + 1))) < c.hip_threshold).T
            again = self.infant.enabled & ~wanted
            if c.guard_extra_dmps:
                again[EVENTS.index("pull")] = False
            table |= again[:, None] & unknown
        return table

    def explore(self, dmp: int, novel: torch.Tensor) -> tuple[torch.Tensor, int, int] | None:
        """One exploration batch of DMP ``dmp``: (parameters, event, posture) of the first novel event, or None."""
        c = self.config
        n = c.exploration_batch
        postures = torch.randint(1, N_POSTURES + 1, (n,), generator=self.generator)
        theta = self.infant.theta[dmp].expand(n, -1).clone()
        theta[:, :7] += c.exploration_goal_std * torch.randn(n, 7, generator=self.generator)
        events = detect(self.perform(theta, postures).rollout, self.infant.config.events)
        hits = (events >= 0) & novel[events.clamp(min=0), postures - 1]
        if not bool(hits.any()):
            return None
        first = int(hits.nonzero()[0])
        return theta[first], int(events[first]), int(postures[first])

    def competence(self, dmp: int, event: int, mean: torch.Tensor) -> tuple[float, tuple, tuple]:
        """Competence, success rate by posture, and by posture the rate of rollouts that leave the toy within reach."""
        c = self.config
        postures = self.per_posture(c.competence_rollouts)
        theta = mean.expand(len(postures), -1).clone()
        theta[:, :7] += c.execution_noise * torch.randn(len(postures), 7, generator=self.generator)
        outcome = self.perform(theta, postures)
        success = detect(outcome.rollout, self.infant.config.events) == event
        infant, view = self.infant, self.playground.posture_view
        for p in range(1, N_POSTURES + 1):
            hits = success & (postures == p)
            learnt = hits if c.c3_learns == "successes" else postures == p
            before = view(p)
            # C2 learns the same sample for every success; C3 learns the rollouts'
            # outcomes interleaved, so that it imagines their average, not the last one.
            if bool(hits.any()):
                infant.goals.learn(before, event, 1.0, repeats=c.c2_repeats * int(hits.sum()))
            if bool(learnt.any()):
                infant.imagery.learn_outcomes(before, dmp, outcome.seen_after[learnt], repeats=c.som_repeats)
        within = self.playground.retrieved(outcome.toy_end)
        by_posture, retrieving = (
            tuple(round(float(x[postures == p].float().mean()), 4) for p in range(1, N_POSTURES + 1)) for x in (success, within)
        )
        return float(success.float().mean()), by_posture, retrieving

    def learn(self, dmp: int, event: int, theta: torch.Tensor, where: tuple[int, ...]) -> tuple[torch.Tensor, float, tuple, tuple, int]:
        """PI^BB on DMP ``dmp`` for ``event`` from ``theta``, sampling postures ``where``.

        Returns (mean, competence, success by posture, retrieval by posture, epochs)
        of the last competence test.
        """
        c = self.config
        k = c.pibb.n_samples
        postures = torch.tensor(where).repeat_interleave(k)
        mean, covariance = theta.clone(), self.covariance.clone()
        previous = None
        for epoch in range(1, c.epochs + 1):
            samples = sample(mean, covariance, len(postures), self.generator)
            outcome = self.perform(samples, postures)
            success = detect(outcome.rollout, self.infant.config.events) == event
            mean = update(samples, weights_from_costs((~success).float(), c.pibb.eliteness))
            covariance = decay_covariance(covariance, c.pibb.decay, c.pibb.min_std)
            for p in where:
                rate = float(success[postures == p].float().mean())
                self.infant.affordance.learn(self.playground.posture_view(p), dmp, rate, repeats=c.c1_repeats)
            competence, by_posture, retrieving = self.competence(dmp, event, mean)
            if epoch >= c.min_epochs and previous is not None and abs(competence - previous) < c.min_competence_change:
                break
            previous = competence
        # C1 last learns what the final competence test measured, postures interleaved:
        # the per-epoch signals come from noisy exploratory samples, posture after
        # posture on strongly correlated inputs, and left skills mis-ranked.
        for _ in range(c.c1_repeats):
            for p in range(1, N_POSTURES + 1):
                self.infant.affordance.train_step(self.playground.posture_view(p), dmp, by_posture[p - 1])
        return mean, competence, by_posture, retrieving, epoch

    def run(self) -> None:
        infant, c = self.infant, self.config
        wanted = infant.enabled.clone()
        desired = int(wanted.sum())
        batches = 0
        current = None
        spent_exploring = 0
        while int((infant.enabled & ~wanted).sum()) < desired and batches < c.max_exploration_batches:
            free = (~infant.taken).nonzero().flatten()
            if len(free) == 0:
                break
            if current is None:
                current = int(free[torch.randint(len(free), (1,), generator=self.generator)])
            novel = self.novel(wanted)
            start = self.rollouts
            found = self.explore(current, novel)
            batches += 1
            spent_exploring += self.rollouts - start
            if found is None:
                continue
            theta, event, posture = found
            # A new event is learnt from every posture (the seed); an acquired one again
            # only from the postures its skill does not reach.
            where = tuple(p for p in range(1, N_POSTURES + 1) if bool(novel[event, p - 1]))
            start = self.rollouts
            mean, competence, by_posture, retrieving, epochs = self.learn(current, event, theta, where)
            if not wanted[event]:  # an extra DMP
                reason = None
                if max(by_posture[p - 1] for p in where) == 0:
                    reason = "never reaches its goal"  # adds nothing to the earlier skill
                elif c.guard_extra_dmps and max(retrieving[p - 1] for p in where) >= 0.5:
                    reason = "retrieves the toy"
                if reason is not None:
                    # Discarded: the DMP stays free and play goes on.
                    infant.discarded.append({"event": EVENTS[event], "dmp": current, "learnt_at": list(where), "reason": reason})
                    current, spent_exploring = None, 0
                    continue
            infant.theta[current] = mean
            infant.taken[current] = True
            wanted[event] = False  # the detector of an acquired event is disabled
            infant.skills.append(
                Skill(current, EVENTS[event], round(competence, 4), epochs, spent_exploring + self.rollouts - start, by_posture, posture, where)
            )
            if self.progress is not None:
                self.progress(infant.skills[-1])
            current, spent_exploring = None, 0
        infant.missing = [EVENTS[e] for e in wanted.nonzero().flatten().tolist()]
        infant.rollouts += self.rollouts


def develop(infant, progress=None) -> None:
    """Run stage A on ``infant`` in place; ``progress(skill)`` is called as each skill is acquired."""
    _Stage(infant, progress).run()
