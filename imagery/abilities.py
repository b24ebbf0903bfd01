"""What an infant's skills do: per posture, and chained from the tool-far posture.

The question of the seed's Figure 7.8: does the infant own an *interaction* skill
whose outcome from situation 4 is a tool-behind situation, from which pulling
retrieves the toy (a "hook"), and does any single skill solve situation 4 alone
(docs/model.md: none should)?  Each skill is executed as learnt (its mean parameters,
no motor noise: the physics is deterministic, so this is what the skill *does*).

- :func:`skill_outcomes`: per skill and posture, the event it causes, where the toy
  ends, whether that is within reach, and whether the infant's pull then retrieves
  it (the toy "ends where pull retrieves it").
- :func:`posture4_solutions`: every one-move and two-move (a then b) solution of
  situation 4 among the infant's skills.
- :func:`abilities`: both, and the infant-level verdicts (has a hook, has a
  one-move solution) recorded by the experiment.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .events import EVENTS, NO_EVENT, PULL, detect
from .playground import N_JOINTS
from .tasks import retrieved
from .world import POSTURES

if TYPE_CHECKING:
    from .infant import Infant
    from .playground import Outcome

__all__ = ["skill_outcomes", "posture4_solutions", "abilities", "perform", "pull_skills", "after_pulls", "TOOL_FAR"]

TOOL_FAR = 4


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


def skill_outcomes(infant: Infant) -> list[dict]:
    """One entry per skill: for each posture 1..4, {event, toy, retrieved, then_pull_retrieves}.

    ``then_pull_retrieves`` is None when the infant has no pull skill; otherwise
    True when one of its pull skills, performed next, brings the toy within reach.
    """
    pg = infant.playground
    skills = infant.skills
    if not skills:
        return []
    n = len(skills)
    postures = torch.tensor(sorted(POSTURES)).repeat(n)  # skill-major: skill i, postures 1..4
    dmps = [s.dmp for s in skills for _ in POSTURES]
    toy0 = pg.toy_start.expand(len(dmps), 2)
    first = perform(infant, dmps, pg.posture(postures), toy0)
    events = detect(first.rollout, infant.config.events)
    within = retrieved(first.toy_end, pg.table.config)
    then = retrieved(after_pulls(infant, first), pg.table.config).any(dim=0) if pull_skills(infant) else None
    out = []
    for i, skill in enumerate(skills):
        per = {}
        for j in range(4):
            b = 4 * i + j
            e = int(events[b])
            per[str(j + 1)] = {
                "event": None if e == NO_EVENT else EVENTS[e],
                "toy": [round(float(x), 4) for x in first.toy_end[b]],
                "retrieved": bool(within[b]),
                "then_pull_retrieves": None if then is None else bool(then[b]),
            }
        out.append({"dmp": skill.dmp, "event": skill.event, "postures": per})
    return out


def posture4_solutions(infant: Infant) -> dict:
    """Solutions of situation 4 by the infant's skills: {"one_move": [dmp], "two_moves": [[a, b]]}.

    A two-move solution is a skill ``a`` that does not retrieve the toy alone from
    posture 4, then a skill ``b`` that retrieves it from where ``a`` left the arm
    and the toy.
    """
    pg = infant.playground
    dmps = [s.dmp for s in infant.skills]
    if not dmps:
        return {"one_move": [], "two_moves": []}
    n = len(dmps)
    q4 = pg.posture(TOOL_FAR).expand(n, N_JOINTS)
    first = perform(infant, dmps, q4, pg.toy_start.expand(n, 2))
    alone = retrieved(first.toy_end, pg.table.config)
    second = perform(infant, [b for _ in dmps for b in dmps], first.q_end.repeat_interleave(n, 0), first.toy_end.repeat_interleave(n, 0))
    both = retrieved(second.toy_end, pg.table.config).view(n, n)
    pairs = [[a, b] for i, a in enumerate(dmps) for j, b in enumerate(dmps) if not bool(alone[i]) and bool(both[i, j])]
    return {"one_move": [a for i, a in enumerate(dmps) if bool(alone[i])], "two_moves": pairs}


def abilities(infant: Infant) -> dict:
    """What the infant can do (JSON-able): its skills' outcomes, the solutions of situation 4, and

    ``hooks``: the first moves of its hooks, the non-pull skills that leave the toy, from
    posture 4, where one of its pull skills then retrieves it (the two-step "hook, then
    retrieve" of the thesis), in DMP order; ``has_hook``: it has one;
    ``one_move_posture4``: some single skill retrieves the toy from posture 4.
    """
    solutions = posture4_solutions(infant)
    pulls = set(pull_skills(infant))
    hooks = sorted({a for a, b in solutions["two_moves"] if b in pulls and a not in pulls})
    return {
        "skills": skill_outcomes(infant),
        "posture4": solutions,
        "hooks": hooks,
        "has_hook": bool(hooks),
        "one_move_posture4": bool(solutions["one_move"]),
    }
