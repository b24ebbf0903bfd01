"""The chain from play to a posture-4 success: which of its stages an infant owns, and where it breaks.

The seed's claim (Figure 7.8a): "if the outcome of action-S [from situation 4] is similar
to the tool use situation 1, the system should exhibit action-P after this".  For one
developed infant, its skills executed as learnt (:mod:`imagery.abilities`: mean
parameters, no motor noise), the chain's stages (:data:`STAGES`) are

- ``pull_from_1``: some pull skill retrieves the toy from posture 1 (the tool behind it);
- ``event_from_4``: some interaction (non-pull) skill causes its own event from posture 4;
- ``action_s``: some hook's first move causes its own event from posture 4: the seed's action-S;
- ``hook``: some hook (``abilities()["has_hook"]``): a non-pull skill that alone does not
  retrieve from posture 4, after which one of the infant's pull skills does;
- ``one_move``: some single skill retrieves from posture 4 (``one_move_posture4``).

:func:`why` names the first place the chain breaks (:data:`BREAKS`, in the order of the
chain): no pull; no skill reaches the toy from 4; for the event-causing skill closest
to working, the state it leaves (the rake lifted, the toy outside the pocket, the pull's
stroke too short from there); then stage B, on a copy: the hook never chosen by the
reactive child after the default training, or the second step not imagined by the
planning child's C3 after as much practice: no move of the infant's, a pull or another,
imagined retrieving the toy after the hook's first move.  The infant passed in is never changed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import torch

from .abilities import TOOL_FAR, abilities, after_pulls, perform
from .body import RAKE
from .events import PULL
from .playground import N_JOINTS
from .sequencing import TESTS, TRAINING_TRIALS
from .tasks import reach_gap
from .world import head_frame

if TYPE_CHECKING:
    from .infant import Infant
    from .sequencing import TrialResult

__all__ = ["STAGES", "BREAKS", "Break", "stages", "own_event_from_4", "why", "chain"]

#: The stages of the chain, by name: what an infant owns at each (its skills as learnt).
STAGES = {
    "pull_from_1": "some pull skill retrieves the toy from posture 1 (the tool behind the toy)",
    "event_from_4": "some interaction (non-pull) skill causes its own event from posture 4",
    "action_s": "some hook's first move causes its own event from posture 4 (the seed's action-S)",
    "hook": "some hook: a non-pull skill that alone does not retrieve from posture 4, after which one of its pull skills retrieves",
    "one_move": "some single skill retrieves the toy from posture 4",
}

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


def _dmps(found: list[int]) -> str:
    return ", ".join(f"DMP {d}" for d in found)


def own_event_from_4(can: dict) -> list[int]:
    """The interaction (non-pull) skills of ``can`` (:func:`imagery.abilities.abilities`) that
    cause their own event from posture 4, in the infant's skill order."""
    return [s["dmp"] for s in can["skills"] if s["event"] != PULL and s["postures"][str(TOOL_FAR)]["event"] == s["event"]]


def stages(can: dict) -> dict[str, bool]:
    """The stages (:data:`STAGES`) an infant owns, from its abilities ``can`` (:func:`imagery.abilities.abilities`)."""
    causing = set(own_event_from_4(can))
    return {
        "pull_from_1": any(s["event"] == PULL and s["postures"]["1"]["retrieved"] for s in can["skills"]),
        "event_from_4": bool(causing),
        "action_s": any(a in causing for a in can["hooks"]),
        "hook": bool(can["has_hook"]),
        "one_move": bool(can["one_move_posture4"]),
    }


def _defaults(trials: int | None, tests: int | None) -> tuple[int, int]:
    """Stage B's default training and tests (:data:`imagery.sequencing.TRAINING_TRIALS`, ``TESTS``: the experiment's)."""
    return (TRAINING_TRIALS if trials is None else trials), (TESTS if tests is None else tests)


def why(infant: Infant, can: dict | None = None, trials: int | None = None, tests: int | None = None) -> Break:
    """Where ``infant``'s chain breaks first (:data:`BREAKS`), and why, in one sentence.

    ``can``: its :func:`~imagery.abilities.abilities`, where already computed.  Stage B is
    judged on copies: trained for ``trials`` (default: the experiment's
    ``im_training_trials``) as a reactive child on posture 4, then tested ``tests`` times
    (default: the experiment's ``tests``); and trained as long as a planning child, whose
    practice teaches C3, then asked what it imagines.
    """
    can = abilities(infant) if can is None else can
    owns = stages(can)
    outcomes = {s["dmp"]: s for s in can["skills"]}
    pulls = [d for d, s in outcomes.items() if s["event"] == PULL]
    if not owns["pull_from_1"]:
        if not pulls:
            return Break("no-pull", "no pull: it has no pull skill, so nothing retrieves the toy even with the rake behind it (posture 1)")
        verb = "do not retrieve" if len(pulls) > 1 else "does not retrieve"
        return Break("no-pull", f"no pull: its pull skill{'s' if len(pulls) > 1 else ''} ({_dmps(pulls)}) {verb} the toy from posture 1")
    causing = own_event_from_4(can)
    if not causing:
        interactions = [s for s in can["skills"] if s["event"] != PULL]
        what = (f"none of its {len(interactions)} interaction skills ({', '.join(s['event'] for s in interactions)}) causes its own event there"
                if interactions else "it has no interaction skill")
        return Break("no-event-from-4", f"no skill reaches the toy from 4: {what}")
    if not owns["action_s"]:
        return _physical(infant, can, causing, pulls)
    return _stage_b(infant, can, pulls, *_defaults(trials, tests))


def _physical(infant: Infant, can: dict, causing: list[int], pulls: list[int]) -> Break:
    """The state the event-causing skill closest to working (its toy nearest the reach zone
    after one of its ``pulls``, in skill order as :func:`~imagery.abilities.after_pulls`
    performs them) leaves from posture 4: the rake lifted, the toy outside the pocket, or a
    pull that falls short."""
    pg = infant.playground
    table = pg.table.config
    first4 = set(can["posture4"]["one_move"])
    candidates = [d for d in causing if d not in first4]
    if not candidates:
        return Break("one-move-only", f"{BREAKS['one-move-only']}: {_dmps(causing)} cause their event from posture 4 and retrieve the "
                     "toy alone, a one-move solution; no skill leaves it for a pull")
    n = len(candidates)
    first = perform(infant, candidates, pg.posture(TOOL_FAR).expand(n, N_JOINTS), pg.toy_start.expand(n, 2))
    gaps = reach_gap(after_pulls(infant, first), table)  # (P, n): how far each pull leaves the toy outside reach
    best, pull = gaps.min(dim=0)
    i = int(best.argmin())
    event_of = {s["dmp"]: s["event"] for s in can["skills"]}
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


def _stage_b(infant: Infant, can: dict, pulls: list[int], trials: int, tests: int) -> Break:
    """Stage B of an infant that owns an action-S hook: is a hook chosen, is its second step imagined?"""
    from . import sequencing

    hooks = can["hooks"]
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
    seconds = pulls + [s["dmp"] for s in can["skills"] if s["dmp"] not in pulls]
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
    event = {s["dmp"]: s["event"] for s in can["skills"]}[b]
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


def chain(infant: Infant, can: dict | None = None, trials: int | None = None, tests: int | None = None) -> dict:
    """The chain of one infant (JSON-able): its ``stages`` (:data:`STAGES`), its ``hooks``' first
    moves and where it breaks (``break``: :func:`why`'s code and sentence)."""
    can = abilities(infant) if can is None else can
    return {"stages": stages(can), "hooks": list(can["hooks"]), "break": why(infant, can, trials, tests).to_dict()}
