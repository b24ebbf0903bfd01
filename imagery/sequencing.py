"""Stage B, action sequencing (the seed's Figure 7.6, docs/model.md, "Stage B").

A trial puts the arm in posture 1 (tool behind toy) or 4 (tool far from toy) with
the toy at its start; the infant then has up to
:attr:`~imagery.config.SequencingConfig.attempts` attempts.  Each attempt: see
(x0); PMC activation = C1 affordance + C4 Q-values; a softmax over the acquired
skills picks one; perform it; see (x1); reward 1 if the toy is retrieved.

Reward
    One criterion, the toy's centre within reach.  A real move is rewarded when the toy really
    comes within reach, the infant grasps it (:func:`imagery.tasks.retrieved`, the toy-related
    reward of the seed's Figure 7.6).  An imagined move, with no physics behind it, is judged on
    the picture C3 imagines: the toy's centre where the camera locates it within reach
    (:func:`imagery.tasks.located_retrieved`).  An evaluation trial's success is scored on the
    physics too.
Children (strategies)
    A child is a :class:`Child`: how it picks and performs an attempt in training
    (:meth:`Child.practise`) and in evaluation (:meth:`Child.attempt`).
:class:`ReactiveChild`
    Acts for real on its softmax choice, in training and in evaluation.
:class:`PlanningChild` (docs/model.md's reading of "in mind")
    In training it practises on imagined transitions: x1 is its forward model's
    (C3's, :class:`~imagery.brain.ForwardModel`) prediction of (x0, action) and
    nothing moves, except a move it cannot imagine, which it makes for real (after the
    trial's imagined moves) and C3 learns.  In evaluation, before each real attempt it
    imagines the outcome of its best softmax candidates
    (:attr:`~imagery.config.SequencingConfig.planning_candidates`, most probable
    first) and acts on the first whose imagined outcome is rewarding, or leads to
    a situation from which an imagined next action is rewarding (look-ahead of
    :attr:`~imagery.config.SequencingConfig.planning_depth`); if none, on its
    softmax choice.  It imagines only what its forward model knows: an unfamiliar
    (situation, action) pair is imagined to change nothing
    (:attr:`~imagery.config.SequencingConfig.familiarity`).
Training
    C4 learns by Q-learning on every attempt (seed Eq. 7.1, TD form; a rewarded
    attempt and the trial's last attempt are terminal: no future value after them),
    and C3 learns every real movement of training (the seed allows reading "train the SOM"
    for every real movement, not stage A's alone), ``DevelopmentConfig.som_repeats`` times.
Evaluation
    Every attempt is real, and evaluation never changes the infant's maps.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Callable, ClassVar

import torch

from . import limits
from .brain import ForwardModel, softmax_probabilities
from .events import PULL
from .limits import ConfigError, NonFiniteError, check_floats, check_positive, show
from .tasks import located_retrieved, retrieved
from .validate import choice, integer

if TYPE_CHECKING:
    from .infant import Infant
    from .playground import Playground

__all__ = [
    "SequencingConfig", "Attempt", "TrialResult", "Child", "ReactiveChild", "PlanningChild", "Step",
    "train", "evaluate", "CHILDREN", "PATHS", "TEST_POSTURES", "TRAINING_TRIALS", "TESTS",
]

TEST_POSTURES = (1, 4)
#: Training and test trials of a condition unless said otherwise (the seed: 10 of each);
#: the experiment's defaults (:class:`~imagery.experiment.ExperimentConfig`).
TRAINING_TRIALS, TESTS = 10, 10
PATHS = ("one move", "hook then pull", "other sequence")


@dataclass(frozen=True)
class SequencingConfig:
    """Stage B (docs/model.md, "Stage B"): trials of up to ``attempts`` movements."""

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
    #: its best-matching unit (:meth:`~imagery.brain.ForwardModel.match_distance`) is
    #: imagined to change nothing, rather than to do what the action did in some other
    #: situation.  Chosen by measurement (docs/notes/0.4.0.md, "Measurements behind the defaults").
    familiarity: float = 0.3
    #: Reverse replay after a success, an alternative reading (the ablation's ``all+replay``):
    #: a training trial that ends with a reward is learnt again this many times, its attempts
    #: last first, so that the first move of a two-move solution takes its value from the
    #: second's reward within the trial (as rats replay a rewarded path backwards, Foster &
    #: Wilson 2006).  0: Eq. 7.1 once per attempt, as the seed (docs/choices.md).
    reverse_replay: int = 0

    def __post_init__(self) -> None:
        for name in ("attempts", "planning_candidates", "planning_depth"):
            check_positive("sequencing", name, getattr(self, name), integer=True)
        check_positive("sequencing", "reverse_replay", self.reverse_replay, integer=True, allow_zero=True)
        check_floats(self)


@dataclass
class Attempt:
    """One attempt of one trial (JSON-able with :meth:`to_dict`)."""

    mode: str  # "train" or "evaluate"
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
    #: What the infant thought would happen, for the planning child in evaluation:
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
            elif len(events) == 2 and events[0] != PULL and events[1] == PULL:
                counts["hook then pull"] += 1
            else:
                counts["other sequence"] += 1
        return counts

    def first_moves(self) -> dict[int, int]:
        """How many trials began with each DMP: the skill chosen at the first attempt."""
        counts: dict[int, int] = {}
        for a in self.attempts:
            if a.attempt == 1:
                counts[a.dmp] = counts.get(a.dmp, 0) + 1
        return dict(sorted(counts.items()))

    def to_dict(self) -> dict:
        return {
            "mode": self.mode, "child": self.child, "posture": self.posture, "trials": self.trials,
            "successes": self.successes, "success_rate": self.success_rate,
            "attempts": [a.to_dict() for a in self.attempts],
        }


@dataclass
class Step:
    """One attempt of a batch of live trials, as a child made it."""

    action: torch.Tensor  # (B,) the chosen PMC neuron (DMP)
    after: torch.Tensor  # (B, n_pc) x1, seen or imagined
    #: Physics: the toy really within reach (None when imagined, nothing moved).
    retrieved: torch.Tensor | None
    thoughts: list[list[dict]]


class _Scene:
    """The physical state of a batch of trials: arm configurations, toy positions and what is seen.

    ``theta``: the DMPs' parameters of the infant acting.  ``teach``: an infant whose C3 learns
    every real movement made here (stage B's practice), ``repeats`` times each; None: nothing learns.
    ``pending`` holds, per trial, the moves imagined since the table last moved, for
    :meth:`replay`."""

    def __init__(self, playground: Playground, posture: int, n: int, theta: torch.Tensor, teach: Infant | None = None,
                 repeats: int = 1) -> None:
        self.playground = playground
        self.theta = theta
        self.q = playground.posture(posture).expand(n, playground.postures.shape[1]).clone()
        self.toy = playground.toy_start.expand(n, 2).clone()
        self.seen = playground.posture_view(posture).expand(n, -1).clone()
        self.teach, self.repeats = teach, repeats
        self.pending: list[list[int]] = [[] for _ in range(n)]

    def perform(self, action: torch.Tensor, live: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Perform the skills of DMPs ``action`` (B,) in the live trials: (x1, retrieved)."""
        q_end, toy_end, seen = self.playground.end_states(self.theta[action], self.q[live], self.toy[live])
        if self.teach is not None:
            for before, dmp, after in zip(self.seen[live], action.tolist(), seen):
                self.teach.imagery.learn_outcomes(before, dmp, after[None], repeats=self.repeats)
        self.q[live], self.toy[live], self.seen[live] = q_end, toy_end, seen
        for b in live.tolist():
            self.pending[b] = []
        return seen, retrieved(toy_end, self.playground.table.config)

    def imagined(self, live: torch.Tensor, action: torch.Tensor) -> None:
        """Remember that the live trials made ``action`` (B,) in mind: the table has not moved."""
        for b, dmp in zip(live.tolist(), action.tolist()):
            self.pending[b].append(dmp)

    def replay(self, live: torch.Tensor) -> None:
        """Perform for real, in order, the moves the live trials imagined since the table last moved, one at a time."""
        for b in live.tolist():
            for dmp in list(self.pending[b]):
                self.perform(torch.tensor([dmp]), torch.tensor([b]))


class Child:
    """An action-selection strategy of stage B over an infant's maps (read-only; C4 learns in :func:`train`).

    PMC activation = ``affordance_weight`` C1 + C4, softmax over the acquired skills.
    Subclass it and override :meth:`attempt` (evaluation) or :meth:`practise` (training).
    """

    #: How the child is recorded in an infant's training history and in results.
    name: ClassVar[str] = "child"

    def __init__(self, infant: Infant) -> None:
        self.infant = infant
        self.config: SequencingConfig = infant.config.sequencing
        self.playground = infant.playground
        self.generator = infant.generator
        self.mask = infant.skill_dmps
        self.event_of = {s.dmp: s.event for s in infant.skills}

    def rewarding(self, x: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the toy-related reward of imagined situations ``x`` (B, n_pc): the toy's
        centre located within reach in the picture (:func:`~imagery.tasks.located_retrieved`)."""
        return located_retrieved(x, self.playground.camera, self.playground.table.config)

    def reward(self, x1: torch.Tensor, in_reach: torch.Tensor | None) -> torch.Tensor:
        """(B,) float: the reward of an attempt that led to ``x1``; ``in_reach`` is the physics'
        (B,) bool (the toy really within reach, in hand) for a real move, None for an imagined one."""
        if in_reach is None:
            return self.rewarding(x1).float()
        return in_reach.float()

    def probabilities(self, x: torch.Tensor) -> torch.Tensor:
        """Softmax over PMC activation (C1 affordance + C4 value), acquired skills only: (B, 10)."""
        with torch.no_grad():
            activation = self.config.affordance_weight * self.infant.affordance(x) + self.infant.q(x)
        probabilities = softmax_probabilities(activation, self.config.temperature, self.mask)
        if not bool(probabilities.isfinite().all()):  # a map gone NaN or an overflowing softmax: the infant has failed
            raise NonFiniteError(
                f"the {self.name} child's choice is NaN: PMC activation (C1 affordance + C4 Q-values) of "
                f"{show(activation.flatten()[:4].tolist())}... at temperature {self.config.temperature:g}")
        return probabilities

    def choose(self, x: torch.Tensor) -> torch.Tensor:
        return torch.multinomial(self.probabilities(x), 1, generator=self.generator).flatten()

    def act(self, x: torch.Tensor, action: torch.Tensor, scene: _Scene, live: torch.Tensor, thoughts: list[list[dict]] | None = None) -> Step:
        """Perform ``action`` for real in the live trials of ``scene``."""
        after, got = scene.perform(action, live)
        return Step(action, after, got, thoughts if thoughts is not None else [[] for _ in range(len(action))])

    def attempt(self, x: torch.Tensor, scene: _Scene, live: torch.Tensor) -> Step:
        """An evaluation attempt (always real): here, the softmax choice."""
        return self.act(x, self.choose(x), scene, live)

    def practise(self, x: torch.Tensor, scene: _Scene, live: torch.Tensor) -> Step:
        """A training attempt: by default, as in evaluation."""
        return self.attempt(x, scene, live)


class ReactiveChild(Child):
    """Acts for real on its softmax choice, in training and in evaluation."""

    name = "reactive"


class PlanningChild(Child):
    """Performs movements in mind through a :class:`~imagery.brain.ForwardModel` (C3 by default)."""

    name = "planning"

    def __init__(self, infant: Infant, forward_model: ForwardModel | None = None) -> None:
        super().__init__(infant)
        self.forward_model = infant.imagery if forward_model is None else forward_model

    def recall(self, x: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(imagined situations (B, n_pc), familiar (B,) bool) after ``action`` (B,) in ``x`` (B, n_pc):
        an unfamiliar pair (:attr:`SequencingConfig.familiarity`) is imagined to change nothing."""
        model = self.forward_model
        with torch.no_grad():
            recall = getattr(model, "recall", None)  # both at once, where the model can
            predicted, distance = recall(x, action) if recall is not None else (model.imagine(x, action), model.match_distance(x, action))
        familiar = distance <= self.config.familiarity
        return torch.where(familiar[:, None], predicted, x), familiar

    def imagine(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Predicted situations after ``action`` (B,) in ``x`` (B, n_pc); unfamiliar pairs change nothing."""
        return self.recall(x, action)[0]

    def practise(self, x: torch.Tensor, scene: _Scene, live: torch.Tensor) -> Step:
        """In training the planning child practises on imagined transitions: nothing moves, except
        a move it cannot imagine (in any live trial: training runs one trial at a time), performed
        for real after the trial's imagined moves, so that the table is where it believes."""
        action = self.choose(x)
        after, familiar = self.recall(x, action)
        if not bool(familiar.all()):
            scene.replay(live)
            return self.act(x, action, scene, live)
        scene.imagined(live, action)
        return Step(action, after, None, [[] for _ in range(len(action))])

    def attempt(self, x: torch.Tensor, scene: _Scene, live: torch.Tensor) -> Step:
        action, thoughts = self.plan(x)
        return self.act(x, action, scene, live, thoughts)

    def _most_probable(self, probabilities: torch.Tensor, k: int) -> torch.Tensor:
        """The ``k`` most probable skills (B, k), most probable first: among skills only, since a
        sharp softmax (a low temperature, a large affordance weight) rounds some skills' probability
        to 0, where the DMPs that are not skills lie too."""
        return probabilities.masked_fill(~self.mask, -1.0).topk(k, dim=-1).indices

    def plan(self, x: torch.Tensor) -> tuple[torch.Tensor, list[list[dict]]]:
        """The choice before a real attempt for each situation of ``x`` (B, n_pc), with what it imagined."""
        c = self.config
        probabilities = self.probabilities(x)
        k = min(c.planning_candidates, int(self.mask.sum()))
        candidates = self._most_probable(probabilities, k)
        fallback = torch.multinomial(probabilities, 1, generator=self.generator).flatten()
        chosen = fallback.clone()
        thoughts: list[list[dict]] = [[] for _ in range(x.shape[0])]
        decided = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
        for j in range(k):
            action = candidates[:, j]
            after = self.imagine(x, action)
            good = self.rewarding(after)
            via = torch.full_like(action, -1)
            frontier = after
            for _ in range(c.planning_depth - 1):
                nexts = self._most_probable(self.probabilities(frontier), k)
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


#: The children of docs/model.md, by name.
STRATEGIES: dict[str, type[Child]] = {"reactive": ReactiveChild, "planning": PlanningChild}
CHILDREN = tuple(STRATEGIES)


def _child(infant: Infant, child: str | Child | type[Child]) -> Child:
    if isinstance(child, Child):
        return child
    if isinstance(child, type) and issubclass(child, Child):
        return child(infant)
    if not isinstance(child, str) or child not in STRATEGIES:
        raise ValueError(f"child must be one of {', '.join(CHILDREN)} or a Child, got {child!r}")
    return STRATEGIES[child](infant)


def _check(infant: Infant, child: str | Child | type[Child], posture: int, n: int, what: str) -> Child:
    strategy = _child(infant, child)
    choice(posture, TEST_POSTURES, "posture", unit=" (1 tool behind toy, 4 tool far from toy)")
    # Evaluation trials run as one batch (memory), training trials one after the other (time): both bounded.
    low, high = (1, limits.MAX_TESTS) if what == "tests" else (0, limits.MAX_TRIALS)
    integer(n, what, low, high, note=" (imagery.limits)")
    if what == "tests":
        limits.check_batch(what, n, infant.config.camera.resolution)
    if not infant.skills:
        raise ValueError("this infant has no skills: develop it first (stage A)")
    return strategy


def _learn_c4(child: Child, x0: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, x1: torch.Tensor, last: bool) -> None:
    """Training: C4 learns by Q-learning; the trial ends with a reward or with its last attempt (no future after either)."""
    child.infant.q.learn(x0, action, reward, x1, (reward > 0) | last, mask=child.mask)


#: C4's learning from one attempt: (child, x0, action, reward, x1, last attempt).
_Learn = Callable[[Child, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, bool], None]
#: One attempt as learnt, for the reverse replay: (live trials, x0, action, reward, x1, last attempt).
_Learnt = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, bool]


def _trials(child: Child, mode: str, posture: int, trials: int, batch: int, step: Callable[[torch.Tensor, _Scene, torch.Tensor], Step],
            learn: _Learn | None = None) -> TrialResult:
    """``trials`` trials, ``batch`` at a time: each attempt is ``step(x0, scene, live)``
    (:meth:`Child.practise` or :meth:`Child.attempt`), then ``learn`` if given."""
    pg, c = child.playground, child.config
    records: list[Attempt] = []
    successes = 0
    teach = child.infant if mode == "train" else None  # a test never teaches
    for first in range(0, trials, batch):
        n = min(batch, trials - first)
        scene = _Scene(pg, posture, n, child.infant.theta, teach, child.infant.config.development.som_repeats)
        x = pg.posture_view(posture).expand(n, -1).clone()
        done = torch.zeros(n, dtype=torch.bool)
        won = torch.zeros(n, dtype=torch.bool)
        learnt: list[_Learnt] = []  # kept for the reverse replay only
        for attempt in range(1, c.attempts + 1):
            live = (~done).nonzero().flatten()
            if len(live) == 0:
                break
            x0 = x[live]
            made = step(x0, scene, live)
            action, x1, got = made.action, made.after, made.retrieved
            reward = child.reward(x1, got)
            if learn is not None:
                learn(child, x0, action, reward, x1, attempt == c.attempts)
                if c.reverse_replay:
                    learnt.append((live, x0, action, reward, x1, attempt == c.attempts))
            x[live] = x1
            finished = reward > 0 if got is None else (reward > 0) | got
            for i, b in enumerate(live.tolist()):
                records.append(Attempt(
                    mode, child.name, posture, first + b + 1, attempt, int(action[i]), child.event_of[int(action[i])],
                    "imagined" if got is None else "real", float(reward[i]),
                    None if got is None else bool(got[i]), made.thoughts[i],
                    None if got is None else (round(float(scene.toy[b, 0]), 4), round(float(scene.toy[b, 1]), 4)),
                ))
            won[live] |= reward > 0 if got is None else got
            done[live] |= finished
        if learn is not None:
            _reverse_replay(child, learn, learnt, won)
        successes += int(won.sum())
    return TrialResult(mode, child.name, posture, trials, successes, records)


def _reverse_replay(child: Child, learn: _Learn, learnt: list[_Learnt], won: torch.Tensor) -> None:
    """:attr:`SequencingConfig.reverse_replay`: the attempts of the won trials learnt again, last first."""
    for _ in range(child.config.reverse_replay):
        for live, x0, action, reward, x1, last in reversed(learnt):
            keep = won[live]
            if bool(keep.any()):
                learn(child, x0[keep], action[keep], reward[keep], x1[keep], last)


def train(infant: Infant, child: str | Child | type[Child], posture: int, trials: int) -> TrialResult:
    """Train ``infant``'s C4 for ``trials`` trials on ``posture`` as ``child`` (a name of
    :data:`CHILDREN` or a :class:`Child`), one after the other; the infant records the
    training (:meth:`~imagery.infant.Infant.apply`)."""
    strategy = _check(infant, child, posture, trials, "trials")
    result = _trials(strategy, "train", posture, trials, 1, strategy.practise, _learn_c4)
    infant.check_state(f"stage B training ({strategy.name} child, posture {posture})")
    infant.apply(result)
    return result


def evaluate(infant: Infant, child: str | Child | type[Child], posture: int, tests: int) -> TrialResult:
    """Evaluate ``infant`` on ``tests`` trials of ``posture`` as ``child``, as one batch; every
    attempt is real and nothing is learnt."""
    strategy = _check(infant, child, posture, tests, "tests")
    return _trials(strategy, "evaluate", posture, tests, max(tests, 1), strategy.attempt)
