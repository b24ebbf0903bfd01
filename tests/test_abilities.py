"""What an infant's skills do (imagery.abilities): outcomes per posture, hooks, solutions of situation 4."""

from __future__ import annotations

import torch

import _infants
from imagery import tasks
from imagery.abilities import abilities, posture4_solutions, skill_outcomes


def test_a_hook_then_pull_is_found_and_named():
    infant, hook = _infants.with_constructed_hook()
    pull = infant.skill("pull").dmp
    found = abilities(infant)
    assert found["has_hook"] and not found["one_move_posture4"]
    assert found["posture4"] == {"one_move": [], "two_moves": [[hook, pull]]}
    by_dmp = {s["dmp"]: s for s in found["skills"]}
    # The hook moves no toy from posture 4 but leaves it where the pull retrieves it.
    four = by_dmp[hook]["postures"]["4"]
    assert four["event"] is None and not four["retrieved"] and four["then_pull_retrieves"]
    torch.testing.assert_close(torch.tensor(four["toy"]), infant.playground.toy_start, rtol=0, atol=1e-4)
    # The pull retrieves from posture 1 and misses from posture 4.
    assert by_dmp[pull]["postures"]["1"]["retrieved"] and by_dmp[pull]["postures"]["1"]["event"] == "pull"
    assert not by_dmp[pull]["postures"]["4"]["retrieved"]


def test_without_the_hook_nothing_solves_posture_4():
    infant, _ = _infants.with_constructed_hook()  # a developed infant's own pull may solve it twice over
    infant.skills = [infant.skill("pull")]
    assert posture4_solutions(infant) == {"one_move": [], "two_moves": []}
    assert not abilities(infant)["has_hook"]


def test_outcomes_match_the_physics_of_each_posture():
    infant = _infants.fresh()
    pg = infant.playground
    outcomes = skill_outcomes(infant)
    assert [o["dmp"] for o in outcomes] == [s.dmp for s in infant.skills]
    for o in outcomes:
        for p, seen in o["postures"].items():
            real = pg.perform(infant.theta[o["dmp"]][None], pg.posture(int(p))[None])
            assert seen["retrieved"] == bool(tasks.retrieved(real.toy_end, pg.table.config)[0])
            torch.testing.assert_close(torch.tensor(seen["toy"]), real.toy_end[0], rtol=0, atol=1e-4)


def test_an_infant_without_a_pull_has_no_then_pull_verdicts():
    infant = _infants.fresh()
    infant.skills = [s for s in infant.skills if s.event != "pull"]
    for o in skill_outcomes(infant):
        assert all(v["then_pull_retrieves"] is None for v in o["postures"].values())
    assert not abilities(infant)["has_hook"]
