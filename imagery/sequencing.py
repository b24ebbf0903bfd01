"""Stage B, action sequencing (the seed's Figure 7.6, MODEL.md "Stage B").

A trial puts the arm in posture 1 (tool behind toy) or 4 (tool far from toy) with
the toy at its start; the infant then has up to
:attr:`~imagery.config.SequencingConfig.attempts` attempts.  Each attempt: see
(x0); PMC activation = C1 affordance + C4 Q-values; a softmax over the acquired
skills picks one; perform it; see (x1); reward 1 if the toy looks retrieved.

Reward
    The infant judges from what it sees: the toy is retrieved when the red blob of
    x1 lies in the reach zone (:attr:`TableConfig.reach_centre`,
    :attr:`TableConfig.reach_radius`, the one definition of "within reach").  The
    same test applies to an imagined x1, which has no physics behind it.  A test
    trial's success is scored on the physics: the toy really within reach.
Reactive child
    Acts for real on its softmax choice, in training and in testing.
Planning child (MODEL.md's reading of "in mind")
    In training it practises on imagined transitions: x1 is C3's prediction of
    (x0, action) and nothing moves.  In testing, before each real attempt it
    imagines the outcome of its best softmax candidates
    (:attr:`~imagery.config.SequencingConfig.planning_candidates`, most probable
    first) and acts on the first whose imagined outcome is rewarding, or leads to
    a situation from which an imagined next action is rewarding (look-ahead of
    :attr:`~imagery.config.SequencingConfig.planning_depth`); if none, on its
    softmax choice.  C3 imagines only what it knows: an unfamiliar
    (situation, action) pair is imagined to change nothing
    (:attr:`~imagery.config.SequencingConfig.familiarity`).
Training
    C4 learns by Q-learning on every attempt (seed Eq. 7.1, TD form; a rewarded
    attempt and the trial's last attempt are terminal: no future value after them).  Testing never changes the infant's maps.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch

from . import limits
from .brain import softmax_probabilities
from .limits import show

__all__ = ["Attempt", "TrialResult", "train", "test", "CHILDREN", "PATHS", "TEST_POSTURES"]

CHILDREN = ("reactive", "planning")
TEST_POSTURES = (1, 4)
PATHS = ("one move", "hook then pull", "other sequence")


@dataclass
class Attempt:
    """One attempt of one trial (JSON-able with :meth:`to_dict`)."""

    mode: str  # "train" or "test"
    child: str
    posture: int
    trial: int
    attempt: int
    dmp: int
    event: str  # the event the chosen skill was acquired for
    performed: str  # "real" or "imagined"
    reward: float
    #: Physics: the toy really within reach after the attempt (None when imagined).
    retrieved: bool | None
    #: What the infant thought would happen, for the planning child at test:
    #: one {dmp, event, rewarding, via} entry per imagined candidate.
    imagined: list = field(default_factory=list)
    toy: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrialResult:
    """The outcome of a run of trials."""

    mode: str
    child: str
    posture: int
    trials: int
    successes: int
    attempts: list[Attempt]

    @property
    def success_rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0

    def paths(self) -> dict[str, int]:
        """How each successful trial got there (:data:`PATHS`): the retrieving attempt
        alone ("one move"), a non-pull skill then a pull ("hook then pull", the
        thesis's two-step solution), or any other sequence.  Scored on the physics."""
        counts = dict.fromkeys(PATHS, 0)
        trials: dict[int, list[Attempt]] = {}
        for a in self.attempts:
            trials.setdefault(a.trial, []).append(a)
        for attempts in trials.values():
            attempts.sort(key=lambda a: a.attempt)
            if not attempts[-1].retrieved:
                continue
            events = [a.event for a in attempts]
            if len(events) == 1:
                counts["one move"] += 1
            elif len(events) == 2 and events[0] != "pull" and events[1] == "pull":
                counts["hook then pull"] += 1
            else:
                counts["other sequence"] += 1
        return counts

    def to_dict(self) -> dict:
        return {
            "mode": self.mode, "child": self.child, "posture": self.posture, "trials": self.trials,
            "successes": self.successes, "success_rate": self.success_rate,
            "attempts": [a.to_dict() for a in self.attempts],
        }


def _check(infant, child: str, posture: int, n: int, what: str) -> None:
    if child not in CHILDREN:
        raise ValueError(f"child must be one of {', '.join(CHILDREN)}, got {child!r}")
    if isinstance(posture, bool) or not isinstance(posture, int) or posture not in TEST_POSTURES:
        raise ValueError(f"posture must be 1 (tool behind toy) or 4 (tool far from toy), got {show(posture)}")
    # Test trials run as one batch (memory), training trials one after the other (time): both bounded.
    low, high = (1, limits.MAX_TESTS) if what == "tests" else (0, limits.MAX_TRIALS)
    if isinstance(n, bool) or not isinstance(n, int) or not low <= n <= high:
        raise ValueError(f"{what} must be an integer >= {low} and <= {high} (imagery.limits), got {show(n)}")
    if what == "tests":
        limits.check_batch(what, n, infant.config.camera.resolution)
    if not infant.skills:
        raise ValueError("this infant has no skills: develop it first (stage A)")


class _Mind:
    """An infant's decision making in stage B: perception, selection, imagination, reward."""

    def __init__(self, infant):
        self.infant = infant
        self.config = infant.config.sequencing
        self.playground = infant.playground
        self.mask = infant.skill_dmps
        self.event_of = {s.dmp: s.event for s in infant.skills}
        table = infant.config.table
        self.reach_centre = torch.tensor(table.reach_centre)
        self.reach_radius = table.reach_radius

    def rewarding(self, x: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the toy looks within reach in situations ``x`` (B, n_pc), seen or imagined."""
        toy = self.playground.camera.locate_toy(x)
        near = (toy - self.reach_centre).norm(dim=-1) < self.reach_radius
        return near & torch.isfinite(toy).all(-1)

    def probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """Softmax over PMC activation (C1 affordance + C4 value), acquired skills only: (B, 10)."""
        with torch.no_grad():
            activation = self.config.affordance_weight * self.infant.affordance(x) + self.infant.q(x)
        return softmax_probabilities(activation, self.config.temperature, self.mask)

    def choose(self, x: torch.Tensor) -> torch.Tensor:
        return torch.multinomial(self.probabilities(x), 1, generator=self.infant.generator).flatten()

    def imagine(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """C3's predicted situations after ``action`` (B,) in ``x`` (B, n_pc); unfamiliar pairs change nothing."""
        som = self.infant.imagery
        with torch.no_grad():
            predicted = som.imagine(x, action)
            familiar = som.match_distance(x, action) <= self.config.familiarity
        return torch.where(familiar[:, None], predicted, x)

    def plan(self, x: torch.Tensor) -> tuple[torch.Tensor, list[list[dict]]]:
        """The planning child's choice at test for each situation of ``x`` (B, n_pc), with what it imagined."""
        c = self.config
        probabilities = self.probabilities(x)
        k = min(c.planning_candidates, int(self.mask.sum()))
        candidates = probabilities.topk(k, dim=-1).indices  # (B, k), most probable first
        fallback = torch.multinomial(probabilities, 1, generator=self.infant.generator).flatten()
        chosen = fallback.clone()
        thoughts: list[list[dict]] = [[] for _ in range(x.shape[0])]
        decided = torch.zeros(x.shape[0], dtype=torch.bool)
        for j in range(k):
            action = candidates[:, j]
            after = self.imagine(x, action)
            good = self.rewarding(after)
            via = torch.full_like(action, -1)
            frontier = after
            for _ in range(c.planning_depth - 1):
                nexts = self.probabilities(frontier).topk(k, dim=-1).indices
                for i in range(k):
                    follow = self.imagine(frontier, nexts[:, i])
                    hit = self.rewarding(follow) & ~good & (via < 0)
                    via = torch.where(hit, nexts[:, i], via)
                good = good | (via >= 0)
            for b in range(x.shape[0]):
                thoughts[b].append({
                    "dmp": int(action[b]), "event": self.event_of[int(action[b])],
                    "rewarding": bool(good[b]), "via": None if via[b] < 0 else int(via[b]),
                })
            take = good & ~decided
            chosen = torch.where(take, action, chosen)
            decided |= take
        return chosen, thoughts


def _run(infant, mode: str, child: str, posture: int, trials: int) -> TrialResult:
    """``trials`` trials in ``mode``; test trials are independent and run as one batch."""
    mind = _Mind(infant)
    pg = mind.playground
    c = mind.config
    training = mode == "train"
    in_mind = training and child == "planning"
    batch = 1 if training else max(trials, 1)
    records: list[Attempt] = []
    successes = 0
    for first in range(0, trials, batch):
        n = min(batch, trials - first)
        q = pg.posture(posture).expand(n, 7).clone()
        toy = pg.toy_start.expand(n, 2).clone()
        x = pg.posture_view(posture).expand(n, -1).clone()
        done = torch.zeros(n, dtype=torch.bool)
        won = torch.zeros(n, dtype=torch.bool)
        for attempt in range(1, c.attempts + 1):
            live = (~done).nonzero().flatten()
            if len(live) == 0:
                break
            x0 = x[live]
            thoughts = [[] for _ in live]
            if child == "planning" and not training:
                action, thoughts = mind.plan(x0)
            else:
                action = mind.choose(x0)
            if in_mind:
                x1 = mind.imagine(x0, action)
                retrieved = None
            else:
                outcome = pg.perform(infant.theta[action], q[live], toy[live])
                q[live], toy[live], x1 = outcome.q_end, outcome.toy_end, outcome.seen_after
                retrieved = pg.retrieved(outcome.toy_end)
            reward = mind.rewarding(x1).float()
            if training:
                # The trial ends with a reward or with its last attempt: no future after either.
                terminal = (reward > 0) | (attempt == c.attempts)
                infant.q.update(x0, action, reward, x1, terminal, mask=mind.mask)
            x[live] = x1
            finished = reward > 0 if retrieved is None else (reward > 0) | retrieved
            for i, b in enumerate(live.tolist()):
                records.append(Attempt(
                    mode, child, posture, first + b + 1, attempt, int(action[i]), mind.event_of[int(action[i])],
                    "imagined" if in_mind else "real", float(reward[i]),
                    None if retrieved is None else bool(retrieved[i]), thoughts[i],
                    None if in_mind else (round(float(toy[b, 0]), 4), round(float(toy[b, 1]), 4)),
                ))
            won[live] |= reward > 0 if retrieved is None else retrieved
            done[live] |= finished
        successes += int(won.sum())
    return TrialResult(mode, child, posture, trials, successes, records)


def train(infant, child: str, posture: int, trials: int) -> TrialResult:
    """Train ``infant``'s C4 for ``trials`` trials on ``posture`` as the ``child`` (in place)."""
    _check(infant, child, posture, trials, "trials")
    result = _run(infant, "train", child, posture, trials)
    if trials:
        infant.training.append({"child": child, "posture": posture, "trials": trials})
    return result


def test(infant, child: str, posture: int, tests: int) -> TrialResult:
    """Test ``infant`` on ``tests`` trials of ``posture`` as the ``child``; every attempt is real."""
    _check(infant, child, posture, tests, "tests")
    return _run(infant, "test", child, posture, tests)


test.__test__ = False  # a library function, not a pytest test
