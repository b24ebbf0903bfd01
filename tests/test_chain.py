"""What an infant's skills do and the chain from play to a posture-4 success (imagery.chain): the
outcomes per posture, the hooks and the solutions of situation 4, their records' JSON, and each
stage and each break on constructed infants.

Every infant here is the developed reference infant (``_infants.fresh``, its maps) given
constructed skills instead of its own: straight reaches solved by inverse kinematics from
the postures (``place_rake``), so that what each does is the table's real physics and does
not depend on what stage A happens to learn.  The pull moves the rake head 12 cm towards the
body from posture 1; the sweeps go from posture 4 to the left of the toy, the handle pushing
it (an interaction skill causing its own event), and leave it where the test needs it.
"""

from __future__ import annotations

import json
import re
from functools import lru_cache

import pytest
import torch

import _infants
from imagery import chain, tasks
from imagery.chain import TOOL_FAR, Posture4Solutions, Stages, abilities, posture4_solutions, skill_outcomes
from imagery.development import Skill
from imagery.events import EVENTS, PULL, detect, first_event
from imagery.motor.dmp import fit_dmp, pack_parameters
from imagery.tasks import retrieved
from imagery.world import POSTURES, place_rake

#: Where each constructed sweep puts the rake head's centre from posture 4 (table u, v).
SWEEPS = {
    "action_s": (0.42, -0.04),  # the toy pushed left into the pocket, within the pull's stroke
    "short": (0.42, 0.04),  # pushed further left, in the pocket (lifted after it: "lifted")
    "beyond": (0.52, 0.0),  # pushed left and away from the body, in the pocket, beyond the pull's stroke
    "outside": (0.39, -0.17),  # the head bar passes in front of the toy: it ends beyond the bar
    "one_move": (0.39, -0.12),  # pushed left and towards the body, into reach
}


def _reach(start: torch.Tensor, targets: list[tuple[float, float]], height: float | None = None) -> torch.Tensor:
    pg = _infants.fresh().playground
    q = start.double()
    n = len(targets)
    extra = {} if height is None else {"height": height}
    return place_rake(torch.tensor(targets, dtype=torch.float64), q[None, None].expand(n, 1, 7), pg.arm,
                      anchor=q[None].expand(n, 7), iterations=300, **extra).float()


def _straight(start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """A skill that goes straight (in joint space) from ``start`` to ``end``: offset goal, no shape weights."""
    theta = torch.zeros(35)
    theta[:7] = end - start
    return theta


@lru_cache(maxsize=None)
def moves() -> dict[str, torch.Tensor]:
    """The constructed skills' parameters, by name (solved once per process)."""
    pg = _infants.fresh().playground
    q1, q4 = pg.posture(1), pg.posture(TOOL_FAR)
    out = {"pull": _straight(q1, _reach(q1, [(0.36, -0.15)])[0]), "still": torch.zeros(35)}
    ends = _reach(q4, list(SWEEPS.values()))
    out |= {name: _straight(q4, end) for name, end in zip(SWEEPS, ends)}
    # Lifted: the "short" sweep in the first 30 % of the movement, then the head raised to 7 cm.
    high = _reach(ends[1], [SWEEPS["short"]], height=0.07)[0]
    t = torch.linspace(0, 1, pg.dmp.n_steps + 1)[:, None]

    def smooth(s: torch.Tensor) -> torch.Tensor:
        s = s.clamp(0, 1)
        return 10 * s**3 - 15 * s**4 + 6 * s**5

    demo = q4 + smooth(t / 0.3) * (ends[1] - q4) + smooth((t - 0.3) / 0.7) * (high - ends[1])
    goal, weights = fit_dmp(pg.dmp, demo)
    out["lifted"] = pack_parameters(goal - q4, weights)
    return out


def _event_from_4(infant, theta: torch.Tensor) -> str:
    pg = infant.playground
    outcome = pg.perform(theta[None], pg.posture(TOOL_FAR)[None])
    found = int(detect(outcome.rollout, infant.config.events)[0])
    assert found >= 0, "a constructed sweep no longer moves the toy 5 cm from posture 4"
    return EVENTS[found]


def constructed(*names: str, own_pull: bool = False, stopping: bool = True):
    """The reference infant with the constructed skills ``names`` (on DMPs made unused): "pull",
    "still" (holds still, labelled towards-left) and the sweeps, each labelled with the event it
    causes from posture 4; ``own_pull``: with its own pull skill (learnt in stage A) too.
    ``stopping=False``: movements run their whole 2 s (:func:`_infants.never_stopping`), for the
    sweeps that carry the toy on or lift the rake after their event, which the default
    stop after an interaction event forbids (tests/test_playground.py)."""
    infant = _infants.fresh() if stopping else _infants.never_stopping(_infants.fresh())
    skills = [infant.skill(PULL)] if own_pull else []
    dmps = _infants.unused(infant, len(names), keep=tuple(s.dmp for s in skills))
    for dmp, name in zip(dmps, names):
        theta = moves()[name]
        infant.theta[dmp] = theta
        event = PULL if name == "pull" else ("towards-left" if name == "still" else _event_from_4(infant, theta))
        assert name in ("pull", "still") or event != PULL, f"the {name} sweep pulls"
        skills.append(Skill(dmp, event, 0.0, 1, 0, (0.0,) * 4))
    _infants.keep_skills(infant, skills)
    return infant, {s.event if own_pull and i == 0 else names[i - own_pull]: s.dmp for i, s in enumerate(skills)}


def _teach_c1(infant, preferred: int, others: list[int]) -> None:
    """C1 affords ``preferred`` at posture 4, not ``others``: the reactive child's first choice there."""
    x4 = infant.playground.posture_view(TOOL_FAR)
    infant.affordance.learn(x4, preferred, 1.0, repeats=50)
    for dmp in others:
        infant.affordance.learn(x4, dmp, 0.0, repeats=50)


def _teach_c3(infant, hook: int, pull: int, pull_moves: bool = True) -> None:
    """C3 sees the hook's real outcome from posture 4, and the pull's from there and from each
    posture (as stage A teaches it), so that practice pulling from posture 4 does not overwrite
    what it knows of the pull after the hook.  ``pull_moves=False``: C3 is taught instead that
    the pull after the hook leaves everything where it is."""
    pg = infant.playground
    for posture in POSTURES:
        alone = pg.perform(infant.theta[pull][None], pg.posture(posture)[None])
        infant.imagery.learn(pg.posture_view(posture), pull, alone.seen_after[0], repeats=50)
    first = pg.perform(infant.theta[hook][None], pg.posture(TOOL_FAR)[None])
    second = pg.perform(infant.theta[pull][None], first.q_end, first.toy_end)
    infant.imagery.learn(pg.posture_view(TOOL_FAR), hook, first.seen_after[0], repeats=50)
    infant.imagery.learn(first.seen_after[0], pull, (second if pull_moves else first).seen_after[0], repeats=50)


def _why(infant, trials: int | None = None) -> chain.Break:
    found = chain.why(infant, trials=trials)
    assert found.code in chain.BREAKS and found.sentence.startswith(chain.BREAKS[found.code] + ":"), found
    return found


# -- what each skill does ----------------------------------------------------------------


def test_a_hook_then_pull_is_found_and_named():
    infant, hook = _infants.with_constructed_hook()
    pull = infant.skill("pull").dmp
    found = abilities(infant)
    assert found.has_hook and not found.one_move_posture4 and found.hooks == [hook] and found.pulls == [pull]
    assert found.posture4 == Posture4Solutions(one_move=(), two_moves=((hook, pull),))
    by_dmp = {s.dmp: s for s in found.skills}
    # The hook moves no toy from posture 4 but leaves it where the pull retrieves it.
    four = by_dmp[hook].at(TOOL_FAR)
    assert four.event is None and not four.retrieved and four.then_pull_retrieves
    torch.testing.assert_close(torch.tensor(four.toy), infant.playground.toy_start, rtol=0, atol=1e-4)
    # The pull retrieves from posture 1 and misses from posture 4.
    assert by_dmp[pull].at(1).retrieved and by_dmp[pull].at(1).event == "pull"
    assert not by_dmp[pull].at(TOOL_FAR).retrieved


def test_without_the_hook_nothing_solves_posture_4():
    infant, _ = _infants.with_constructed_hook()  # a developed infant's own pull may solve it twice over
    infant.skills = [infant.skill("pull")]
    assert posture4_solutions(infant) == Posture4Solutions((), ())
    assert not abilities(infant).has_hook


def test_outcomes_match_the_physics_of_each_posture():
    infant = _infants.fresh()
    pg = infant.playground
    outcomes = skill_outcomes(infant)
    assert [o.dmp for o in outcomes] == [s.dmp for s in infant.skills]
    for o in outcomes:
        for p in POSTURES:
            real = pg.perform(infant.theta[o.dmp][None], pg.posture(p)[None])
            assert o.at(p).retrieved == bool(tasks.retrieved(real.toy_end, pg.table.config)[0])
            torch.testing.assert_close(torch.tensor(o.at(p).toy), real.toy_end[0], rtol=0, atol=1e-4)


def test_an_infant_without_a_pull_has_no_then_pull_verdicts():
    infant = _infants.fresh()
    infant.skills = [s for s in infant.skills if s.event != "pull"]
    for o in skill_outcomes(infant):
        assert all(v.then_pull_retrieves is None for v in o.postures)
    assert not abilities(infant).has_hook


def test_the_records_json_keeps_the_keys_the_results_files_have():
    """``to_dict`` is what ``imagery inspect --json`` shows and :meth:`~imagery.chain.Abilities.verdicts`
    what a results record keeps, under the keys (and in the order) they had as dicts; the toy rounded to 0.1 mm."""
    infant, hook = _infants.with_constructed_hook()
    pull = infant.skill("pull").dmp
    can = abilities(infant)
    shown = can.to_dict()
    assert json.loads(json.dumps(shown)) == shown
    assert list(shown) == ["skills", "posture4", "hooks", "has_hook", "one_move_posture4"]
    assert shown["posture4"] == {"one_move": [], "two_moves": [[hook, pull]]}
    assert (shown["hooks"], shown["has_hook"], shown["one_move_posture4"]) == ([hook], True, False)
    assert [s["dmp"] for s in shown["skills"]] == [s.dmp for s in infant.skills]
    skill = shown["skills"][[s.dmp for s in infant.skills].index(hook)]
    assert list(skill) == ["dmp", "event", "postures"] and list(skill["postures"]) == ["1", "2", "3", "4"]
    four = skill["postures"]["4"]
    assert four == {"event": None, "toy": [round(x, 4) for x in can.skills[[s.dmp for s in can.skills].index(hook)].at(TOOL_FAR).toy],
                    "retrieved": False, "then_pull_retrieves": True}
    stages = {"pull_from_1": True, "event_from_4": False, "action_s": False, "hook": True, "one_move": False}
    assert list(stages) == list(chain.STAGES)
    assert can.verdicts() == {"has_hook": True, "one_move_posture4": False, "hooks": [hook], "stages": stages}


def test_abilities_stays_importable():
    """imagery.abilities, the module these records and functions came from, re-exports them."""
    import imagery.abilities

    assert set(imagery.abilities.__all__) <= set(chain.__all__)
    assert all(getattr(imagery.abilities, name) is getattr(chain, name) for name in imagery.abilities.__all__)


# -- the pocket --------------------------------------------------------------------------


def test_the_pocket_is_the_hand_side_of_the_head_bar():
    infant = _infants.fresh()
    pg = infant.playground
    table = pg.table.config
    toy = pg.toy_start
    state = pg.table.rake_state(torch.stack([pg.posture(1), pg.posture(TOOL_FAR)]))
    pose1 = state.pose[0]
    assert state.holds(toy.expand(2, 2), table.toy_radius).tolist() == [True, False]  # the toy between handle and head; the head far to its right
    one = pg.table.rake_state(pg.posture(1))
    assert not bool(one.holds(pose1[:2] + 0.05 * torch.stack([torch.cos(pose1[2]), torch.sin(pose1[2])]), table.toy_radius))  # beyond the bar


# -- a movement stops after its interaction event -----------------------------------------


def test_a_movement_stops_once_it_has_caused_an_interaction_event():
    """The lifted sweep (its event, then the head raised to 7 cm) stops where its event happens:
    the same movement up to that step, then the arm held, the rake low by the toy and the toy some
    5 cm from its start.  Run to its end (:func:`_infants.never_stopping`) it lifts the rake."""
    stopping = _infants.fresh().playground
    never = _infants.never_stopping(_infants.fresh()).playground
    theta, q4 = moves()["lifted"][None], stopping.posture(TOOL_FAR)[None]
    stopped, whole = stopping.perform(theta, q4), never.perform(theta, q4)
    step, event = (int(x) for x in first_event(stopped.rollout))
    assert EVENTS[event] != PULL and 0 < step < whole.rollout.q.shape[1] - 1
    assert (step, event) == tuple(int(x) for x in first_event(whole.rollout))
    assert torch.equal(stopped.rollout.q[0, : step + 1], whole.rollout.q[0, : step + 1])
    assert bool((stopped.rollout.q[0, step:] == stopped.rollout.q[0, step]).all())
    table = stopping.table.config
    heights = [float(pg.table.rake_state(o.q_end).head_height) for pg, o in ((stopping, stopped), (never, whole))]
    assert heights[0] < table.contact_height < heights[1]
    moved = float((stopped.toy_end - stopping.toy_start).norm())
    assert 0.05 <= moved < 0.07  # the event's 5 cm, and the short slide of a quasi-static toy


def test_a_pull_is_carried_through():
    """A pull's event does not stop it: from posture 1 it moves the toy as far as when nothing stops."""
    stopping = _infants.fresh().playground
    never = _infants.never_stopping(_infants.fresh()).playground
    theta, q1 = moves()["pull"][None], stopping.posture(1)[None]
    a, b = stopping.perform(theta, q1), never.perform(theta, q1)
    assert EVENTS[int(first_event(a.rollout)[1])] == PULL
    assert torch.equal(a.toy_end, b.toy_end) and float((a.toy_end - stopping.toy_start).norm()) > 0.07


# -- the stages --------------------------------------------------------------------------


def test_an_action_s_infant_owns_every_stage_but_one_move():
    infant, dmps = constructed("pull", "action_s")
    can = abilities(infant)
    assert chain.stages(can) == Stages(pull_from_1=True, event_from_4=True, action_s=True, hook=True, one_move=False)
    assert can.hooks == [dmps["action_s"]] and chain.own_event_from_4(can) == [dmps["action_s"]]


def test_a_hook_that_causes_no_event_is_a_hook_but_no_action_s():
    infant, hook = _infants.with_constructed_hook()
    can = abilities(infant)
    assert can.hooks == [hook]
    assert chain.stages(can) == Stages(pull_from_1=True, event_from_4=False, action_s=False, hook=True, one_move=False)


def test_a_sweep_into_reach_is_a_one_move_solution():
    infant, dmps = constructed("pull", "one_move", stopping=False)
    can = abilities(infant)
    owns = chain.stages(can)
    assert owns.one_move and owns.event_from_4 and not owns.action_s
    found = _why(infant)
    assert found.code == "one-move-only" and f"DMP {dmps['one_move']}" in found.sentence


# -- where the chain breaks ---------------------------------------------------------------


def test_no_pull_skill():
    infant, _ = constructed("action_s")
    assert not chain.stages(abilities(infant)).pull_from_1
    found = _why(infant)
    assert found.code == "no-pull" and "no pull skill" in found.sentence


def test_a_pull_that_holds_still_does_not_retrieve_from_posture_1():
    infant, dmps = constructed("still", "action_s")
    infant.skills = [Skill(dmps["still"], PULL, 0.0, 1, 0, (0.0,) * 4)] + [s for s in infant.skills if s.dmp != dmps["still"]]
    found = _why(infant)
    assert found.code == "no-pull" and f"(DMP {dmps['still']}) does not retrieve" in found.sentence


def test_no_interaction_skill_causes_its_event_from_posture_4():
    infant, _ = constructed("pull", "still")
    owns = chain.stages(abilities(infant))
    assert owns.pull_from_1 and not owns.event_from_4
    found = _why(infant)
    assert found.code == "no-event-from-4" and "towards-left" in found.sentence


def test_the_rake_left_lifted():
    """The sweep then a lift to 7 cm, judged as the state it leaves (``chain._physical``, what
    :func:`~imagery.chain.why` reports for an infant owning no action-S): the head bar is left
    above the toy's top."""
    infant, dmps = constructed("pull", "lifted", stopping=False)
    can = abilities(infant)
    assert chain.stages(can).event_from_4 and dmps["lifted"] in chain.own_event_from_4(can)
    found = chain._physical(infant, can, [dmps["lifted"]], [dmps["pull"]])
    assert found.code == "rake-lifted", found
    assert f"DMP {dmps['lifted']}" in found.sentence and "above the toy's top" in found.sentence


@pytest.mark.parametrize("sweep, code", [("outside", "outside-pocket"), ("beyond", "stroke-short")])
def test_the_state_an_event_causing_skill_leaves(sweep, code):
    infant, dmps = constructed("pull", sweep)
    owns = chain.stages(abilities(infant))
    assert owns.pull_from_1 and owns.event_from_4 and not owns.hook
    found = _why(infant)
    assert found.code == code, found
    assert f"DMP {dmps[sweep]}" in found.sentence and "cm outside reach" in found.sentence


def test_the_event_causing_skill_closest_to_working_is_judged():
    """Of a sweep left outside the pocket and one whose pull falls short, the nearer miss is named
    (the best pulls leave the toy 2.8 and 1.7 cm outside reach)."""
    infant, dmps = constructed("pull", "outside", "beyond")
    assert _why(infant).code == "stroke-short"


def test_the_hook_never_chosen():
    infant, dmps = constructed("pull", "action_s")
    _teach_c1(infant, dmps["pull"], [dmps["action_s"]])
    found = _why(infant)
    assert found.code == "hook-not-chosen", found
    assert f"they start with DMP {dmps['pull']} (10)" in found.sentence


def test_the_second_step_not_imagined():
    """C1 affords the hook at posture 4, and where the hook leaves the toy a skill that holds still,
    so the practice never makes the pull (nor the hook again, which retrieves there by 0.8 cm)
    after the hook, and C3 never learns what a move retrieving from there does."""
    infant, dmps = constructed("pull", "action_s", "still")
    _teach_c1(infant, dmps["action_s"], [dmps["pull"], dmps["still"]])
    pg = infant.playground
    left = pg.perform(infant.theta[dmps["action_s"]][None], pg.posture(TOOL_FAR)[None]).seen_after[0]
    infant.affordance.learn(left, dmps["still"], 1.0, repeats=50)
    for other in (dmps["action_s"], dmps["pull"]):
        infant.affordance.learn(left, other, 0.0, repeats=50)
    found = _why(infant)
    assert found.code == "not-imagined", found
    told = re.search(rf"C3 does not know what a pull does after the hook's first move \(DMP {dmps['action_s']}\) from posture 4: "
                     rf"its practice made a pull \(DMP {dmps['pull']}\) right after a hook in (\d+) of its 10 trials$", found.sentence)
    assert told is not None and int(told[1]) <= 10, found


def test_the_hook_itself_not_imagined():
    """Without practice C3 knows only stage A's movements, from the postures: not the constructed hook's."""
    infant, dmps = constructed("pull", "action_s")
    _teach_c1(infant, dmps["action_s"], [dmps["pull"]])
    found = _why(infant, trials=0)
    assert found.code == "not-imagined", found
    assert found.sentence.endswith(f"C3 does not know what the hook's first move (DMP {dmps['action_s']}) does from posture 4"), found


def test_the_second_step_imagined_short_of_reach():
    """C3 knows the hook, and that a pull after it leaves the toy where it is: it imagines no retrieval
    (judged before any practice, which here finds the sweep made twice and teaches C3 what it does)."""
    infant, dmps = constructed("pull", "action_s")
    _teach_c1(infant, dmps["action_s"], [dmps["pull"]])
    _teach_c3(infant, dmps["action_s"], dmps["pull"], pull_moves=False)
    found = _why(infant, trials=0)
    assert found.code == "not-imagined", found
    assert found.sentence.endswith("C3 knows what a pull does after the hook's first move from posture 4, but imagines the toy short "
                                   "of the reach zone"), found


def test_the_second_step_may_be_another_move():
    """The planning child's look-ahead tries every skill after the hook, so does the chain: C3 taught
    that the pull after the hook changes nothing, and that another skill ("still", labelled
    towards-left) leaves the toy there as the real pull does, imagines the chain through that skill."""
    infant, dmps = constructed("pull", "action_s", "still")
    _teach_c1(infant, dmps["action_s"], [dmps["pull"], dmps["still"]])
    _teach_c3(infant, dmps["action_s"], dmps["pull"], pull_moves=False)
    pg = infant.playground
    first = pg.perform(infant.theta[dmps["action_s"]][None], pg.posture(TOOL_FAR)[None])
    pulled = pg.perform(infant.theta[dmps["pull"]][None], first.q_end, first.toy_end)
    assert bool(retrieved(pulled.toy_end, pg.table.config)[0]), "the constructed hook then pull no longer retrieves"
    infant.imagery.learn(first.seen_after[0], dmps["still"], pulled.seen_after[0], repeats=50)
    found = _why(infant, trials=0)
    assert found.code == "holds", found
    assert f"imagines DMP {dmps['action_s']} then DMP {dmps['still']} (towards-left, not a pull)" in found.sentence, found


def test_the_chain_holds_and_why_changes_nothing():
    infant, dmps = constructed("pull", "action_s")
    _teach_c1(infant, dmps["action_s"], [dmps["pull"]])
    _teach_c3(infant, dmps["action_s"], dmps["pull"])
    before = (infant.q.state_dict(), infant.generator.get_state(), list(infant.training), infant.affordance.state_dict())
    report = chain.chain(infant)
    assert report.where.code == "holds", report
    assert report.abilities.hooks == [dmps["action_s"]] and report.stages.action_s
    assert report.to_dict() == {"stages": report.stages.to_dict(), "hooks": [dmps["action_s"]], "break": {"code": "holds", "sentence": report.where.sentence}}
    after = (infant.q.state_dict(), infant.generator.get_state(), list(infant.training), infant.affordance.state_dict())
    torch.testing.assert_close(after[0], before[0], rtol=0, atol=0)
    assert torch.equal(after[1], before[1]) and after[2] == before[2]
    torch.testing.assert_close(after[3], before[3], rtol=0, atol=0)
