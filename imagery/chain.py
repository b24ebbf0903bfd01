"""What an infant's skills do, and the chain from play to a posture-4 success they make or break.

The question of the seed's Figure 7.8: does the infant own an *interaction* skill
whose outcome from situation 4 is a tool-behind situation, from which pulling
retrieves the toy (a "hook"), and does any single skill solve situation 4 alone
(docs/model.md: none should)?  The seed's claim (Figure 7.8a): "if the outcome of
action-S [from situation 4] is similar to the tool use situation 1, the system should
exhibit action-P after this".  For one developed infant, each skill is executed as learnt
(its mean parameters, no motor noise: the physics is deterministic, so this is what the
skill *does*), and the data flow one way, each record from the one before:

- :func:`skill_outcomes`: per skill and posture (:class:`SkillOutcome`, :class:`PostureOutcome`),
  the event it causes, where the toy ends, whether that is within reach, and whether the
  infant's pull then retrieves it (the toy "ends where pull retrieves it").
- :func:`posture4_solutions`: every one-move and two-move (a then b) solution of situation 4
  among the infant's skills (:class:`Posture4Solutions`).
- :func:`abilities`: both (:class:`Abilities`), with the infant-level verdicts: its hooks, has
  a hook, has a one-move solution.
- :func:`stages`: the chain's stages it owns (:class:`Stages`, :data:`STAGES`):

  - ``pull_from_1``: some pull skill retrieves the toy from posture 1 (the tool behind it);
  - ``event_from_4``: some interaction (non-pull) skill causes its own event from posture 4;
  - ``action_s``: some hook's first move causes its own event from posture 4: the seed's action-S;
  - ``hook``: some hook (:attr:`Abilities.has_hook`): a non-pull skill that alone does not
    retrieve from posture 4, after which one of the infant's pull skills does;
  - ``one_move``: some single skill retrieves from posture 4 (:attr:`Abilities.one_move_posture4`).

- :func:`why`: the first place the chain breaks (:class:`Break`, :data:`BREAKS`, in the order
  of the chain): no pull; no skill reaches the toy from 4; for the event-causing skill closest
  to working, the state it leaves (the rake lifted, the toy outside the pocket, the pull's
  stroke too short from there); then stage B, on a copy: the hook never chosen by the
  reactive child after the default training, or the second step not imagined by the
  planning child's C3 after as much practice: no move of the infant's, a pull or another,
  imagined retrieving the toy after the hook's first move.  The infant passed in is never changed.
- :func:`chain`: its abilities and where its chain breaks (:class:`Chain`).

Each record's ``to_dict`` is its JSON, as ``imagery inspect --json`` shows it;
:meth:`Abilities.verdicts` is what the experiment's results records keep.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING

import torch

from .body import RAKE
from .events import EVENTS, NO_EVENT, PULL, detect
from .playground import N_JOINTS
from .sequencing import TESTS, TRAINING_TRIALS
from .tasks import reach_gap, retrieved
from .world import POSTURES, head_frame

if TYPE_CHECKING:
    from .infant import Infant
    from .playground import Outcome
    from .sequencing import TrialResult

__all__ = ["TOOL_FAR", "PostureOutcome", "SkillOutcome", "Posture4Solutions", "Abilities", "Stages", "STAGES", "BREAKS", "Break", "Chain",
           "perform", "pull_skills", "after_pulls", "skill_outcomes", "posture4_solutions", "abilities", "own_event_from_4", "stages", "why",
           "chain"]

TOOL_FAR = 4


@dataclass(frozen=True)
class PostureOutcome:
    """What one skill does from one posture, performed as learnt."""

    #: The event it causes (:data:`imagery.events.EVENTS`); None: none.
    event: str | None
    #: Where the toy ends (table frame, m); its JSON rounds it to 0.1 mm.
    toy: tuple[float, float]
    #: The toy ends within reach (:func:`imagery.tasks.retrieved`).
    retrieved: bool
    #: One of the infant's pull skills, performed next from where this left the arm and the
    #: toy, brings the toy within reach; None when the infant has no pull skill.
    then_pull_retrieves: bool | None

    def to_dict(self) -> dict:
        return asdict(self) | {"toy": [round(x, 4) for x in self.toy]}


@dataclass(frozen=True)
class SkillOutcome:
    """What one skill does from each posture."""

    #: The skill's DMP.
    dmp: int
    #: The event the skill was learnt for.
    event: str
    #: From postures 1..4, in order (:meth:`at`).
    postures: tuple[PostureOutcome, ...]

    def at(self, posture: int) -> PostureOutcome:
        """What it does from ``posture`` (1..4)."""
        return self.postures[posture - 1]

    def to_dict(self) -> dict:
        return {"dmp": self.dmp, "event": self.event, "postures": {str(p): self.at(p).to_dict() for p in sorted(POSTURES)}}


@dataclass(frozen=True)
class Posture4Solutions:
    """The solutions of situation 4 among an infant's skills, by DMP, in the infant's skill order."""

    #: The skills that alone retrieve the toy from posture 4.
    one_move: tuple[int, ...]
    #: The pairs (a, b): ``a`` does not retrieve alone from posture 4, then ``b``, performed
    #: from where ``a`` left the arm and the toy, retrieves it.
    two_moves: tuple[tuple[int, int], ...]

    def to_dict(self) -> dict:
        return {"one_move": list(self.one_move), "two_moves": [list(pair) for pair in self.two_moves]}


@dataclass(frozen=True)
class Abilities:
    """What an infant can do (:func:`abilities`): its skills' outcomes and the solutions of situation 4;
    its hooks and verdicts follow from them."""

    #: One per skill, in the infant's skill order.
    skills: tuple[SkillOutcome, ...]
    #: The one-move and two-move solutions of situation 4.
    posture4: Posture4Solutions

    @property
    def pulls(self) -> list[int]:
        """The DMPs of its pull skills, in skill order."""
        return [s.dmp for s in self.skills if s.event == PULL]

    @property
    def hooks(self) -> list[int]:
        """The first moves of its hooks, in DMP order: the non-pull skills that leave the toy, from
        posture 4, where one of its pull skills then retrieves it (the two-step "hook, then retrieve"
        of the thesis)."""
        pulls = set(self.pulls)
        return sorted({a for a, b in self.posture4.two_moves if b in pulls and a not in pulls})

    @property
    def has_hook(self) -> bool:
        """It has a hook (:attr:`hooks`)."""
        return bool(self.hooks)

    @property
    def one_move_posture4(self) -> bool:
        """Some single skill retrieves the toy from posture 4."""
        return bool(self.posture4.one_move)

    def to_dict(self) -> dict:
        return {"skills": [s.to_dict() for s in self.skills], "posture4": self.posture4.to_dict(), "hooks": self.hooks,
                "has_hook": self.has_hook, "one_move_posture4": self.one_move_posture4}

    def verdicts(self) -> dict:
        """What a results record of the experiment keeps (JSON): ``has_hook``, ``one_move_posture4``,
        the ``hooks``' first moves and the chain's ``stages`` (read back by
        :func:`imagery.experiment.storage.check_chain_abilities`)."""
        return {"has_hook": self.has_hook, "one_move_posture4": self.one_move_posture4, "hooks": self.hooks, "stages": stages(self).to_dict()}


def _stage(meaning: str) -> bool:
    # The meaning lives on the field, so that STAGES and Stages cannot disagree.
    return field(metadata={"meaning": meaning})


@dataclass(frozen=True)
class Stages:
    """The stages of the chain an infant owns (its skills as learnt), in the order of the chain (:data:`STAGES`)."""

    pull_from_1: bool = _stage("some pull skill retrieves the toy from posture 1 (the tool behind the toy)")
    event_from_4: bool = _stage("some interaction (non-pull) skill causes its own event from posture 4")
    action_s: bool = _stage("some hook's first move causes its own event from posture 4 (the seed's action-S)")
    hook: bool = _stage("some hook: a non-pull skill that alone does not retrieve from posture 4, after which one of its pull skills retrieves")
    one_move: bool = _stage("some single skill retrieves the toy from posture 4")

    def to_dict(self) -> dict[str, bool]:
        return asdict(self)


#: The stages of the chain, by name: what an infant owns at each (its skills as learnt).
STAGES = {f.name: f.metadata["meaning"] for f in fields(Stages)}

#: Where a chain breaks, by code: the issue's name of each break, in the order of the chain.
BREAKS = {
    "no-pull": "no pull",
    "no-event-from-4": "no skill reaches the toy from 4",
    "one-move-only": "the skills reaching the toy from 4 retrieve it alone",
    "rake-lifted": "the rake left lifted",
    "outside-pocket": "the toy left outside the pocket",
    "stroke-short": "the pull's stroke too short from there",
    "hook-not-chosen": "the hook never chosen",
    "not-imagined": "the second step not imagined",
    "holds": "the chain holds",
}


@dataclass(frozen=True)
class Break:
    """Where one infant's chain breaks: a code of :data:`BREAKS` and one sentence saying why."""

    code: str
    sentence: str

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Chain:
    """The chain of one infant (:func:`chain`): its abilities and where the chain breaks first."""

    abilities: Abilities
    #: Where it breaks first (:func:`why`).
    where: Break

    @property
    def stages(self) -> Stages:
        return stages(self.abilities)

    def to_dict(self) -> dict:
        return {"stages": self.stages.to_dict(), "hooks": self.abilities.hooks, "break": self.where.to_dict()}


def perform(infant: Infant, dmps: list[int], q: torch.Tensor, toy: torch.Tensor) -> Outcome:
    """Skills ``dmps`` executed as learnt (mean parameters, no motor noise) from arm
    configurations ``q`` (B, 7) with the toy at ``toy`` (B, 2)."""
    return infant.playground.perform(infant.theta[torch.tensor(dmps, dtype=torch.long)], q, toy)


def pull_skills(infant: Infant) -> list[int]:
    """The DMPs of the infant's pull skills."""
    return [s.dmp for s in infant.skills if s.event == PULL]


def after_pulls(infant: Infant, first: Outcome) -> torch.Tensor:
    """(P, B, 2): where each of the infant's P pull skills, performed next from where ``first``
    left the arm and the toy, leaves the toy (P = 0: no pull skill)."""
    pulls = pull_skills(infant)
    k = first.q_end.shape[0]
    if not pulls:
        return first.toy_end.new_zeros(0, k, 2)
    second = perform(infant, [p for p in pulls for _ in range(k)], first.q_end.repeat(len(pulls), 1), first.toy_end.repeat(len(pulls), 1))
    return second.toy_end.view(len(pulls), k, 2)


def skill_outcomes(infant: Infant) -> tuple[SkillOutcome, ...]:
    """What each of the infant's skills does from each posture, in its skill order."""
    pg = infant.playground
    skills = infant.skills
    if not skills:
        return ()
    n, postures = len(skills), sorted(POSTURES)
    dmps = [s.dmp for s in skills for _ in postures]  # skill-major: skill i, postures 1..4
    first = perform(infant, dmps, pg.posture(torch.tensor(postures).repeat(n)), pg.toy_start.expand(len(dmps), 2))
    events = detect(first.rollout, infant.config.events)
    within = retrieved(first.toy_end, pg.table.config)
    then = retrieved(after_pulls(infant, first), pg.table.config).any(dim=0) if pull_skills(infant) else None

    def outcome(b: int) -> PostureOutcome:
        e = int(events[b])
        x, y = (float(v) for v in first.toy_end[b])
        return PostureOutcome(None if e == NO_EVENT else EVENTS[e], (x, y), bool(within[b]), None if then is None else bool(then[b]))

    return tuple(SkillOutcome(s.dmp, s.event, tuple(outcome(len(postures) * i + j) for j in range(len(postures)))) for i, s in enumerate(skills))


def posture4_solutions(infant: Infant) -> Posture4Solutions:
    """The one-move and two-move solutions of situation 4 among the infant's skills."""
    pg = infant.playground
    dmps = [s.dmp for s in infant.skills]
    if not dmps:
        return Posture4Solutions((), ())
    n = len(dmps)
    q4 = pg.posture(TOOL_FAR).expand(n, N_JOINTS)
    first = perform(infant, dmps, q4, pg.toy_start.expand(n, 2))
    alone = retrieved(first.toy_end, pg.table.config)
    second = perform(infant, [b for _ in dmps for b in dmps], first.q_end.repeat_interleave(n, 0), first.toy_end.repeat_interleave(n, 0))
    both = retrieved(second.toy_end, pg.table.config).view(n, n)
    pairs = tuple((a, b) for i, a in enumerate(dmps) for j, b in enumerate(dmps) if not bool(alone[i]) and bool(both[i, j]))
    return Posture4Solutions(tuple(a for i, a in enumerate(dmps) if bool(alone[i])), pairs)


def abilities(infant: Infant) -> Abilities:
    """What the infant can do: its skills' outcomes and the solutions of situation 4."""
    return Abilities(skill_outcomes(infant), posture4_solutions(infant))


def _dmps(found: list[int]) -> str:
    return ", ".join(f"DMP {d}" for d in found)


def own_event_from_4(can: Abilities) -> list[int]:
    """The interaction (non-pull) skills of ``can`` that cause their own event from posture 4, in the infant's skill order."""
    return [s.dmp for s in can.skills if s.event != PULL and s.at(TOOL_FAR).event == s.event]


def stages(can: Abilities) -> Stages:
    """The stages (:data:`STAGES`) an infant owns, from its abilities ``can``."""
    causing = set(own_event_from_4(can))
    return Stages(
        pull_from_1=any(s.event == PULL and s.at(1).retrieved for s in can.skills),
        event_from_4=bool(causing),
        action_s=any(a in causing for a in can.hooks),
        hook=can.has_hook,
        one_move=can.one_move_posture4,
    )


def _defaults(trials: int | None, tests: int | None) -> tuple[int, int]:
    """Stage B's default training and tests (:data:`imagery.sequencing.TRAINING_TRIALS`, ``TESTS``: the experiment's)."""
    return (TRAINING_TRIALS if trials is None else trials), (TESTS if tests is None else tests)


def why(infant: Infant, can: Abilities | None = None, trials: int | None = None, tests: int | None = None) -> Break:
    """Where ``infant``'s chain breaks first (:data:`BREAKS`), and why, in one sentence.

    ``can``: its :func:`abilities`, where already computed.  Stage B is
    judged on copies: trained for ``trials`` (default: the experiment's
    ``im_training_trials``) as a reactive child on posture 4, then tested ``tests`` times
    (default: the experiment's ``tests``); and trained as long as a planning child, whose
    practice teaches C3, then asked what it imagines.
    """
    can = abilities(infant) if can is None else can
    owns = stages(can)
    pulls = can.pulls
    if not owns.pull_from_1:
        if not pulls:
            return Break("no-pull", "no pull: it has no pull skill, so nothing retrieves the toy even with the rake behind it (posture 1)")
        verb = "do not retrieve" if len(pulls) > 1 else "does not retrieve"
        return Break("no-pull", f"no pull: its pull skill{'s' if len(pulls) > 1 else ''} ({_dmps(pulls)}) {verb} the toy from posture 1")
    causing = own_event_from_4(can)
    if not causing:
        interactions = [s for s in can.skills if s.event != PULL]
        what = (f"none of its {len(interactions)} interaction skills ({', '.join(s.event for s in interactions)}) causes its own event there"
                if interactions else "it has no interaction skill")
        return Break("no-event-from-4", f"no skill reaches the toy from 4: {what}")
    if not owns.action_s:
        return _physical(infant, can, causing, pulls)
    return _stage_b(infant, can, pulls, *_defaults(trials, tests))


def _physical(infant: Infant, can: Abilities, causing: list[int], pulls: list[int]) -> Break:
    """The state the event-causing skill closest to working (its toy nearest the reach zone
    after one of its ``pulls``, in skill order as :func:`after_pulls`
    performs them) leaves from posture 4: the rake lifted, the toy outside the pocket, or a
    pull that falls short."""
    pg = infant.playground
    table = pg.table.config
    first4 = set(can.posture4.one_move)
    candidates = [d for d in causing if d not in first4]
    if not candidates:
        return Break("one-move-only", f"{BREAKS['one-move-only']}: {_dmps(causing)} cause their event from posture 4 and retrieve the "
                     "toy alone, a one-move solution; no skill leaves it for a pull")
    n = len(candidates)
    first = perform(infant, candidates, pg.posture(TOOL_FAR).expand(n, N_JOINTS), pg.toy_start.expand(n, 2))
    gaps = reach_gap(after_pulls(infant, first), table)  # (P, n): how far each pull leaves the toy outside reach
    best, pull = gaps.min(dim=0)
    i = int(best.argmin())
    event_of = {s.dmp: s.event for s in can.skills}
    dmp, gap = candidates[i], float(best[i])
    state = pg.table.rake_state(first.q_end[i])
    where = f"after DMP {dmp} ({event_of[dmp]}) from posture 4"
    ends = f"the best pull then leaves the toy {100 * gap:.1f} cm outside reach"
    if float(state.head_height) > table.contact_height:
        return Break("rake-lifted", f"the rake left lifted: {where} the head bar's lowest point is {100 * float(state.head_height):.1f} cm above "
                     f"the table, above the toy's top ({100 * table.contact_height:.1f} cm), so a pull passes over the toy; {ends}")
    if not bool(state.holds(first.toy_end[i], table.toy_radius)):
        along, across = (float(x) for x in head_frame(state.pose, first.toy_end[i]))
        side = "beyond the head bar" if along >= 0 else f"{100 * (abs(across) - RAKE.head_width / 2):.1f} cm past the head bar's end"
        return Break("outside-pocket", f"the toy left outside the pocket: {where} the toy is {side}, not on the hand side within the bar's "
                     f"half-width plus its radius, so a pull along the handle does not drag it; {ends}")
    return Break("stroke-short", f"the pull's stroke too short from there: {where} the toy is in the pocket and the rake low, but the "
                 f"best pull (DMP {pulls[int(pull[i])]}) leaves it {100 * gap:.1f} cm outside reach")


def _stage_b(infant: Infant, can: Abilities, pulls: list[int], trials: int, tests: int) -> Break:
    """Stage B of an infant that owns an action-S hook: is a hook chosen, is its second step imagined?"""
    from . import sequencing

    hooks = can.hooks
    trained = infant.copy()
    sequencing.train(trained, "reactive", TOOL_FAR, trials)
    firsts = sequencing.evaluate(trained, "reactive", TOOL_FAR, tests).first_moves()
    chosen = sum(firsts.get(a, 0) for a in hooks)
    if chosen == 0:
        started = ", ".join(f"DMP {d} ({n})" for d, n in firsts.items())
        return Break("hook-not-chosen", f"the hook never chosen: after {trials} training trials as a reactive child on posture 4, none of its "
                     f"{tests} test trials starts with a hook's first move ({_dmps(hooks)}); they start with {started}")
    practised = infant.copy()  # what the planning child imagines after its default practice (which may teach C3)
    practice = sequencing.train(practised, "planning", TOOL_FAR, trials)
    planner = sequencing.PlanningChild(practised)
    pg = infant.playground
    # The second step may be any skill, as the planning child's look-ahead (PlanningChild.plan) tries
    # them all; the pulls first, so that the thesis's action-P is named wherever it is imagined.
    seconds = pulls + [s.dmp for s in can.skills if s.dmp not in pulls]
    pairs = torch.tensor([(a, b) for b in seconds for a in hooks], dtype=torch.long)
    x4 = pg.posture_view(TOOL_FAR).expand(len(pairs), -1)
    after_hook, hook_known = planner.recall(x4, pairs[:, 0])
    after_second, second_known = planner.recall(after_hook, pairs[:, 1])
    imagined = planner.rewarding(after_second)  # an unfamiliar pair is imagined to change nothing
    hooked = f"chosen first in {chosen} of {tests} test trials"
    if not bool(imagined.any()):
        pull_known = (second_known & hook_known)[torch.isin(pairs[:, 1], torch.tensor(pulls))]
        return Break("not-imagined", f"the second step not imagined: its hook is {hooked}, but after {trials} training trials as a "
                     f"planning child {_unimagined(practice, hooks, pulls, hook_known, pull_known)}")
    a, b = (int(x) for x in pairs[int(imagined.float().argmax())])  # the first imagined pair: a pull's where one is
    event = {s.dmp: s.event for s in can.skills}[b]
    second = f"the pull DMP {b}" if event == PULL else f"DMP {b} ({event}, not a pull)"
    return Break("holds", f"the chain holds: its hook is {hooked}, and the planning child imagines DMP {a} then {second} "
                 "retrieving the toy from posture 4")


def _unimagined(practice: TrialResult, hooks: list[int], pulls: list[int], hook_known: torch.Tensor, pull_known: torch.Tensor) -> str:
    """Why C3 imagines no move after a hook retrieving, told of the pull (the thesis's second step), the
    end of a "not-imagined" sentence: the hook's own outcome unknown; a pull after it known but imagined
    short of reach; or a pull after it unknown, with how many trials of the practice (``practice``) made
    a pull right after a hook."""
    if not bool(hook_known.any()):
        return f"C3 does not know what the hook's first move ({_dmps(hooks)}) does from posture 4"
    if bool(pull_known.any()):
        return ("C3 knows what a pull does after the hook's first move from posture 4, but imagines the toy short of the "
                "reach zone")
    attempts = practice.attempts
    followed = {b.trial for a, b in zip(attempts, attempts[1:]) if a.trial == b.trial and a.dmp in hooks and b.dmp in pulls}
    return (f"C3 does not know what a pull does after the hook's first move ({_dmps(hooks)}) from posture 4: its practice made a "
            f"pull ({_dmps(pulls)}) right after a hook in {len(followed)} of its {practice.trials} trials")


def chain(infant: Infant, can: Abilities | None = None, trials: int | None = None, tests: int | None = None) -> Chain:
    """The chain of one infant: its abilities ``can`` (computed where not given) and where its chain breaks (:func:`why`)."""
    can = abilities(infant) if can is None else can
    return Chain(can, why(infant, can, trials, tests))
