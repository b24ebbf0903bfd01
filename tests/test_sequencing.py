"""Stage B (docs/model.md, "Stage B"): training and testing the reactive and planning child.

Every test works on its own copy of the developed reference infant (``_infants.fresh``: one whose
chain holds, whichever seed that is), or on one constructed from it where a test needs a situation
that a developed infant may or may not be in.  Stage B executes skills without execution noise, so
its physics is deterministic: what a sequence of skills does from a posture can be checked exactly.
"""

from __future__ import annotations

import functools
import itertools
import json

from dataclasses import replace

import pytest
import torch

import _infants
from imagery import tasks
from imagery import sequencing
from imagery.brain import ImagerySOM
from imagery.development import Skill
from imagery.events import PULL
from imagery.infant import Infant
from imagery.limits import MAX_BATCH, ConfigError
from imagery.sequencing import CHILDREN, PlanningChild

ATTEMPTS = 5


def run(infant, child: str, posture: int, trials: int, tests: int):
    sequencing.train(infant, child, posture, trials)
    return sequencing.evaluate(infant, child, posture, tests)


def maps(infant) -> dict[str, torch.Tensor]:
    state = {"theta": infant.theta.clone()}
    for name in ("affordance", "goals", "imagery", "q"):
        state |= {f"{name}.{k}": v.clone() for k, v in getattr(infant, name).state_dict().items()}
    return state


def by_trial(result) -> dict[int, list]:
    trials: dict[int, list] = {}
    for a in result.attempts:
        trials.setdefault(a.trial, []).append(a)
    return trials


def chain(infant, dmps, start_q, start_toy):
    """Perform skills ``dmps`` one after the other, exactly as stage B does; the outcomes."""
    pg, q, toy, outcomes = infant.playground, start_q, start_toy, []
    for d in dmps:
        outcome = pg.perform(infant.theta[d].expand(q.shape[0], -1), q, toy)
        q, toy = outcome.q_end, outcome.toy_end
        outcomes.append(outcome)
    return outcomes


# -- posture 1: the tool is behind the toy ---------------------------------------------------


@pytest.mark.parametrize("child", ["reactive", "planning"])
def test_an_infant_with_a_pull_skill_solves_posture_1(child):
    infant = _infants.fresh()
    assert infant.skill("pull") is not None
    result = run(infant, child, 1, 10, 10)
    assert result.successes >= 9, f"{child}: {result.successes}/10"


# -- posture 4: the tool is far from the toy -------------------------------------------------


def test_no_single_skill_of_the_developed_infant_solves_posture_4_but_two_do():
    """docs/model.md: situation 4 is not solvable by any single skill; an interaction skill
    makes the toy retrievable by a second movement (what Q-learning can find: see the
    constructed infant below, which isolates it)."""
    infant = _infants.fresh()
    pg = infant.playground
    q4, toy0 = pg.posture(4)[None], pg.toy_start[None]
    for s in infant.skills:
        assert not bool(tasks.retrieved(chain(infant, [s.dmp], q4, toy0)[-1].toy_end, pg.table.config)), s.event
    two_steps = [
        (a.event, b.event)
        for a, b in itertools.product(infant.skills, repeat=2)
        if a.event != "pull" and bool(tasks.retrieved(chain(infant, [a.dmp, b.dmp], q4, toy0)[-1].toy_end, pg.table.config))
    ]
    assert two_steps, f"the reference infant (seed {infant.seed}), whose chain holds, has no two-step solution from posture 4"


@functools.lru_cache(maxsize=None)
def _never_touching_dmps() -> tuple[int, ...]:
    """The DMPs of the reference infant's skills that never move the toy from posture 4, chained
    up to 5 times in any order (computed once, shared by both children's tests)."""
    return tuple(s.dmp for s in _never_touching(_infants.fresh()))


def _never_touching(infant) -> list:
    """The skills that, from posture 4, chained up to 5 times in any order, never move the toy."""
    kept = list(infant.skills)
    while (culprit := _first_mover(infant, [s.dmp for s in kept])) is not None:
        kept = [s for s in kept if s.dmp != culprit]
    return kept


def _first_mover(infant, dmps: list[int]) -> int | None:
    """A DMP that moves the toy in some chain of up to 5 of ``dmps`` from posture 4, or None."""
    pg = infant.playground
    for length in range(1, ATTEMPTS + 1):
        every = list(itertools.product(dmps, repeat=length))
        for first in range(0, len(every), MAX_BATCH):  # a playground batch holds at most MAX_BATCH
            sequences = every[first : first + MAX_BATCH]
            q = pg.posture(4).expand(len(sequences), 7)
            toy = pg.toy_start.expand(len(sequences), 2)
            for step, outcome in enumerate(chain_batch(infant, sequences, q, toy)):
                moved = outcome.rollout.touched | (outcome.toy_end - pg.toy_start).norm(dim=-1).gt(1e-6)
                if bool(moved.any()):
                    return sequences[int(moved.nonzero()[0])][step]
    return None


def chain_batch(infant, sequences, q, toy):
    """Like :func:`chain` for many sequences of one length at once."""
    pg = infant.playground
    for step in range(len(sequences[0])):
        dmps = torch.tensor([s[step] for s in sequences])
        outcome = pg.perform(infant.theta[dmps], q, toy)
        q, toy = outcome.q_end, outcome.toy_end
        yield outcome


@pytest.mark.slow
@pytest.mark.parametrize("child", ["reactive", "planning"])
def test_an_infant_without_interaction_skills_never_solves_posture_4(child):
    """The infant's skills that never move the toy from posture 4, chained in any order (there may
    be none), and one constructed on a DMP made unused that holds still (labelled towards-left)."""
    infant = _infants.fresh()
    kept = [s for s in infant.skills if s.dmp in _never_touching_dmps()]
    (still,) = _infants.unused(infant, 1, keep=tuple(s.dmp for s in kept))
    infant.theta[still] = 0.0  # its goal its start, no shape: the arm holds still
    kept.append(Skill(still, "towards-left", 0.0, 1, 0, (0.0,) * 4))
    _infants.keep_skills(infant, kept)
    result = run(infant, child, 4, 10, 20)
    assert result.successes == 0
    assert all(not a.retrieved for a in result.attempts)
    assert {a.event for a in result.attempts} <= {s.event for s in kept}


# -- the planning child thinks with C3 -------------------------------------------------------


def _retrieved_view(infant) -> torch.Tensor:
    """A real situation with the toy retrieved: the pull that works from posture 1 performed there."""
    pg = infant.playground
    outcome = pg.perform(infant.theta[_infants.pull_from_1(infant).dmp][None], pg.posture(1)[None])
    assert bool(tasks.retrieved(outcome.toy_end, pg.table.config))
    return outcome.seen_after[0]


def _knowing_its_pull(infant, others: int = 0) -> tuple:
    """``infant`` reduced to its first pull that retrieves the toy from posture 1
    (:func:`_infants.pull_from_1`) and its first ``others`` non-pull skills (fewer than the
    planning child's candidates, so that all are candidates everywhere), C3 taught (50
    presentations) what each really does from posture 1 and from posture 4: the planning child
    then imagines from posture 1 the pull retrieving the toy, whatever a developed infant's C1
    ranks first there and whatever its C3 learnt of its moves.  Returns (infant, the pull's dmp)."""
    assert others < infant.config.sequencing.planning_candidates
    pull = _infants.pull_from_1(infant)
    kept = [pull] + [s for s in infant.skills if s.event != PULL][:others]
    assert len(kept) == others + 1, f"the infant has no {others} interaction skills"
    _infants.keep_skills(infant, kept)
    pg = infant.playground
    for skill in kept:
        for posture in (1, 4):
            outcome = pg.perform(infant.theta[skill.dmp][None], pg.posture(posture)[None])
            infant.imagery.learn(pg.posture_view(posture), skill.dmp, outcome.seen_after[0], repeats=50)
    return infant, pull.dmp


def _units(som, x: torch.Tensor, dmp: int) -> torch.Tensor:
    """The units of C3 (``som``) that are the best match of (``x`` (n_pc,), ``dmp``) within 0.05: a map
    often holds several units of the same cue (a distance of 0 or 1e-5), and which of them wins
    depends on the batch's rounding, so a test that overwrites what C3 recalls there overwrites them all."""
    cue = som.cue(x[None], torch.tensor([dmp]))
    distance = torch.cdist(cue.double(), som.prototypes[:, : som.n_cue].double())[0]
    distance[som.band != dmp] = float("inf")
    return (distance <= distance.min() + 0.05).nonzero().flatten()


def _first_attempts(result) -> list:
    return [t[0] for t in by_trial(result).values()]


def _nothing_in_mind_at_posture_4(infant) -> list[int]:
    """C3 made to imagine that each of the planner's candidates at posture 4 pushes the
    toy far away, a situation it knows nothing about; returns the candidates, most
    probable first."""
    pg = infant.playground
    x4 = pg.posture_view(4)[None]
    gone = pg.camera.see(pg.posture(4)[None], torch.tensor([[0.70, 0.35]]))[0]
    k = min(infant.config.sequencing.planning_candidates, len(infant.skills))
    candidates = PlanningChild(infant).probabilities(x4).topk(k, dim=-1).indices[0].tolist()
    som = infant.imagery
    for d in candidates:
        som.prototypes[_units(som, x4[0], d), som.n_cue :] = gone
    return candidates


@pytest.mark.parametrize("imagined_after", ["retrieved", "posture 1"])
def test_the_planning_childs_choices_follow_c3s_predictions(imagined_after, tmp_path):
    """Overwrite what C3 predicts for one skill at posture 4 and the planner acts on it:
    directly (the imagined outcome looks retrieved) or through its look-ahead (the imagined
    outcome looks like posture 1, from which pulling is imagined to retrieve the toy).  The infant is
    reduced to its pull and two interaction skills, C3 taught what each does from posture 1 and 4
    (:func:`_knowing_its_pull`): all three are candidates, familiar to C3 at posture 4."""
    infant, pull = _knowing_its_pull(_infants.fresh(), others=2)
    pg = infant.playground
    candidates = _nothing_in_mind_at_posture_4(infant)
    target = candidates[-1]  # the least probable: chosen only for what C3 says of it
    x4 = pg.posture_view(4)[None]
    assert float(infant.imagery.match_distance(x4, torch.tensor([target]))) <= infant.config.sequencing.familiarity

    before = _first_attempts(sequencing.evaluate(Infant.load(infant.save(tmp_path / "blank.safetensors")), "planning", 4, 20))
    for a in before:
        assert not any(e["rewarding"] for e in a.imagined)
    assert not all(a.dmp == target for a in before)

    som = infant.imagery
    som.prototypes[_units(som, x4[0], target), som.n_cue :] = _retrieved_view(infant) if imagined_after == "retrieved" else pg.posture_view(1)
    chosen, thoughts = PlanningChild(infant).plan(x4)
    assert int(chosen) == target
    after = _first_attempts(sequencing.evaluate(infant, "planning", 4, 20))
    for a in after:
        assert a.dmp == target and a.performed == "real"
        assert [e["dmp"] for e in a.imagined] == candidates
        entry = next(e for e in a.imagined if e["dmp"] == target)
        assert entry["rewarding"]
        assert entry["via"] == (None if imagined_after == "retrieved" else pull)
        # The more probable candidates were imagined first and found wanting.
        assert not any(e["rewarding"] for e in a.imagined[: candidates.index(target)])


def test_a_forward_model_of_ones_own_plans_as_c3_does():
    """Any module with imagine and match_distance stands in for C3 (which answers both at once, recall)."""
    infant, _ = _knowing_its_pull(_infants.fresh(), others=2)

    class TwoQuestions:
        def imagine(self, before, action):
            return infant.imagery.imagine(before, action)

        def match_distance(self, before, action):
            return infant.imagery.match_distance(before, action)

    x = infant.playground.posture_view(torch.tensor([1, 4]))
    state = infant.generator.get_state()
    chosen, thoughts = PlanningChild(infant).plan(x)
    infant.generator.set_state(state)
    again, thought_again = PlanningChild(infant, TwoQuestions()).plan(x)
    assert torch.equal(again, chosen) and thought_again == thoughts
    assert any(e["rewarding"] for e in thoughts[0])  # from posture 1 it imagines the pull retrieving


def test_a_sharp_softmax_leaves_the_planning_childs_candidates_among_its_skills(monkeypatch):
    """At the ends of the documented ranges (temperature 1e-3, affordance weight 100) the softmax
    rounds all skills but one to probability 0, where the DMPs that are not skills lie: the
    candidates it imagines, and the moves after them, are still skills (a KeyError before).  Its last
    skill dropped, so that some DMP is not a skill (a developed infant may have taken all ten)."""
    infant = _infants.fresh()
    _infants.keep_skills(infant, infant.skills[:-1])
    child = PlanningChild(infant)
    skills = infant.skill_dmps
    assert int(skills.sum()) >= 3 and not bool(skills.all())
    sharp = torch.zeros(1, skills.numel())
    sharp[0, int(skills.nonzero()[-1])] = 1.0  # one skill certain, every other probability 0
    monkeypatch.setattr(child, "probabilities", lambda x: sharp.expand(x.shape[0], -1))
    x = infant.playground.posture_view(torch.tensor([1, 4]))
    chosen, thoughts = child.plan(x)
    for trial in thoughts:
        assert len(trial) == min(infant.config.sequencing.planning_candidates, int(skills.sum()))
        for entry in trial:
            assert bool(skills[entry["dmp"]]) and (entry["via"] is None or bool(skills[entry["via"]]))
    assert all(bool(skills[int(c)]) for c in chosen)


def test_a_planning_child_with_a_blank_c3_imagines_nothing_useful():
    infant, pull = _knowing_its_pull(_infants.fresh(), others=2)
    x1 = infant.playground.posture_view(1)[None]
    _, thoughts = PlanningChild(infant).plan(x1)
    assert any(e["dmp"] == pull and e["rewarding"] for e in thoughts[0])
    infant.imagery = ImagerySOM(infant.playground.n_pc, 10, infant.config.imagery, torch.Generator().manual_seed(0))
    _, thoughts = PlanningChild(infant).plan(x1)
    assert thoughts[0] and not any(e["rewarding"] for e in thoughts[0])


def test_practice_teaches_c3_what_the_planning_child_could_not_imagine():
    """Stage B's practice teaches C3: with a blank C3 the planning child cannot imagine its moves, so it
    makes them for real in training; C3 learns them, and then it imagines the pull retrieving
    the toy from posture 1.  A test never teaches.  The infant is reduced to the pull that works from
    posture 1, so that its practice makes it there."""
    infant = _infants.fresh()
    _infants.keep_skills(infant, [_infants.pull_from_1(infant)])
    infant.imagery = ImagerySOM(infant.playground.n_pc, 10, infant.config.imagery, torch.Generator().manual_seed(0))
    x1 = infant.playground.posture_view(1)[None]
    pull = infant.skills[0].dmp
    tested = infant.copy()
    before = tested.imagery.prototypes.clone()
    sequencing.evaluate(tested, "planning", 1, 10)
    assert torch.equal(tested.imagery.prototypes, before)
    result = sequencing.train(infant, "planning", 1, 10)
    assert "real" in {a.performed for a in result.attempts}
    _, thoughts = PlanningChild(infant).plan(x1)
    assert any(e["dmp"] == pull and e["rewarding"] for e in thoughts[0]), thoughts


# -- records ---------------------------------------------------------------------------------


def check_records(infant, result, mode, child, posture, trials, performed):
    assert (result.mode, result.child, result.posture, result.trials) == (mode, child, posture, trials)
    events = {s.dmp: s.event for s in infant.skills}
    trial_list = by_trial(result)
    assert sorted(trial_list) == list(range(1, trials + 1))
    wins = 0
    for n, attempts in trial_list.items():
        assert [a.attempt for a in attempts] == list(range(1, len(attempts) + 1))
        assert len(attempts) <= ATTEMPTS
        for i, a in enumerate(attempts):
            assert (a.mode, a.child, a.posture, a.trial) == (mode, child, posture, n)
            assert a.performed == performed
            assert events[a.dmp] == a.event
            assert a.reward in (0.0, 1.0)
            if performed == "imagined":
                assert a.retrieved is None and a.toy is None
                finished = a.reward > 0
            else:
                assert isinstance(a.retrieved, bool) and len(a.toy) == 2
                assert a.retrieved == bool(tasks.retrieved(torch.tensor([a.toy]), infant.playground.table.config)[0])
                # A real move is rewarded by the toy in hand.
                assert a.reward == float(a.retrieved)
                finished = a.reward > 0 or a.retrieved
            # A trial stops at its first success, else after 5 attempts.
            if i < len(attempts) - 1:
                assert not finished
            else:
                assert finished or len(attempts) == ATTEMPTS
        if performed == "real":
            wins += any(a.retrieved for a in attempts)
        else:
            wins += any(a.reward > 0 for a in attempts)
    assert result.successes == wins
    assert result.success_rate == wins / trials
    json.dumps(result.to_dict())


def test_training_and_test_records_of_the_reactive_child():
    infant = _infants.fresh()
    before = maps(infant)
    trained = sequencing.train(infant, "reactive", 1, 10)  # posture 1: its pull is rewarded
    check_records(infant, trained, "train", "reactive", 1, 10, "real")
    assert not torch.equal(infant.q.weight, before["q.weight"]), "training must change C4"
    assert infant.training == [{"child": "reactive", "posture": 1, "trials": 10}]
    after_training = maps(infant)
    tested = sequencing.evaluate(infant, "reactive", 4, 8)
    check_records(infant, tested, "evaluate", "reactive", 4, 8, "real")
    for name, value in maps(infant).items():
        assert torch.equal(value, after_training[name]), f"testing changed {name}"
    assert infant.training == [{"child": "reactive", "posture": 1, "trials": 10}]


def test_an_imagined_move_is_rewarded_where_the_toys_located_centre_is_within_reach():
    """An imagined picture is rewarded wherever the toy's located centre is within reach, even by
    less than the camera's error; a real move is rewarded by the toy in hand."""
    infant = _infants.fresh()
    pg = infant.playground
    near = torch.tensor([[0.36, 0.0]])  # inside reach by 1.05 cm, less than the camera's error
    x = pg.camera.see(pg.posture(4)[None], near)
    child = PlanningChild(infant)
    assert (child.reward(x, None).tolist(), child.reward(x, torch.tensor([False])).tolist()) == ([1.0], [0.0])


def _replaying(infant, passes: int):
    infant.config = replace(infant.config, sequencing=replace(infant.config.sequencing, reverse_replay=passes))
    return infant


def test_reverse_replay_gives_a_two_move_solutions_first_move_its_value():
    """``reverse_replay``: a won training trial is learnt again, last attempt first, so the
    first move of a two-move success takes value from the second's reward in that trial.
    The same trial (same generator) without replay leaves that value lower."""
    base = _infants.fresh()  # owns an action-S hook: some trials on posture 4 are hook then pull
    x4 = base.playground.posture_view(4)[None]
    for _ in range(30):
        once, replayed = base.copy(), _replaying(base.copy(), 1)
        a = sequencing.train(once, "reactive", 4, 1)
        b = sequencing.train(replayed, "reactive", 4, 1)
        assert [t.dmp for t in a.attempts] == [t.dmp for t in b.attempts]  # replay comes after the trial
        if a.successes and len(a.attempts) >= 2:
            first = a.attempts[0].dmp
            with torch.no_grad():
                assert float(replayed.q(x4)[0, first]) > float(once.q(x4)[0, first])
            return
        base = once
    pytest.fail("no two-move success of posture 4 in 30 training trials")


class HesitantChild(sequencing.Child):
    """README "Extending": a custom child, of two softmax draws the less probable."""

    name = "hesitant"

    def attempt(self, x, scene, live):
        a, b = self.choose(x), self.choose(x)
        p = self.probabilities(x)
        pick = torch.where(p.gather(1, a[:, None])[:, 0] <= p.gather(1, b[:, None])[:, 0], a, b)
        return self.act(x, pick, scene, live)


def test_a_custom_childs_training_is_saved_and_reloaded(tmp_path):
    infant = _infants.fresh()
    sequencing.train(infant, HesitantChild, 1, 2)
    assert infant.training == [{"child": "hesitant", "posture": 1, "trials": 2}]
    loaded = Infant.load(infant.save(tmp_path / "hesitant.safetensors"))
    assert loaded.training == infant.training
    assert torch.equal(loaded.q.weight, infant.q.weight)


def test_the_planning_child_trains_in_mind_and_tests_for_real(monkeypatch):
    """The planning child trains in mind and is tested for real.  The infant is reduced to its pull
    that works from posture 1, C3 taught what it does there and from posture 4
    (:func:`_knowing_its_pull`), so that every move it may try in training from posture 1 is imagined."""
    infant, _ = _knowing_its_pull(_infants.fresh())
    q = infant.q.weight.clone()

    def nothing_moves(*args, **kwargs):
        raise AssertionError("the planning child moved while training in mind")

    monkeypatch.setattr(infant.playground, "perform", nothing_moves)
    trained = sequencing.train(infant, "planning", 1, 10)
    monkeypatch.undo()
    check_records(infant, trained, "train", "planning", 1, 10, "imagined")
    assert all(a.imagined == [] for a in trained.attempts)
    assert not torch.equal(infant.q.weight, q), "imagined rewards train C4"
    sequencing.train(infant, "planning", 4, 3)
    state = maps(infant)
    for posture in (1, 4):
        tested = sequencing.evaluate(infant, "planning", posture, 6)
        check_records(infant, tested, "evaluate", "planning", posture, 6, "real")
        assert all(a.imagined and all(set(e) == {"dmp", "event", "rewarding", "via"} for e in a.imagined) for a in tested.attempts)
    for name, value in maps(infant).items():
        assert torch.equal(value, state[name]), f"testing changed {name}"
    assert [t["trials"] for t in infant.training] == [10, 3]


def test_zero_trials():
    infant = _infants.fresh()
    q = infant.q.weight.clone()
    result = sequencing.train(infant, "reactive", 1, 0)
    assert (result.trials, result.successes, result.attempts, result.success_rate) == (0, 0, [], 0.0)
    assert infant.training == [] and torch.equal(infant.q.weight, q)


@pytest.mark.parametrize("child", ["reactive", "planning"])
def test_zero_tests_are_refused(child):
    """A success rate of no test trials means nothing (it used to be 0.0)."""
    with pytest.raises(ValueError, match="tests must be an integer >= 1"):
        sequencing.evaluate(_infants.fresh(), child, 4, 0)


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "child, posture, n, match",
    [
        ("smart", 1, 2, "child must be one of"),
        ("Reactive", 1, 2, "child must be one of"),
        ("reactive", 2, 2, "posture must be one of 1, 4"),
        ("planning", 3, 2, "posture must be one of 1, 4"),
        ("reactive", "1", 2, "posture must be one of 1, 4"),
        ("reactive", 1, -1, "must be an integer >= "),
        ("reactive", 1, 2.0, "must be an integer >= "),
        ("planning", 4, True, "must be an integer >= "),
        ("reactive", 1.0, 2, "posture must be one of 1, 4"),
        ("reactive", True, 2, "posture must be one of 1, 4"),
        ("planning", 4, 10**9, r"must be an integer >= \d+ and <= 1000"),
    ],
)
def test_bad_input_is_refused(child, posture, n, match):
    infant = _infants.fresh()
    for function in (sequencing.train, sequencing.evaluate):
        with pytest.raises(ValueError, match=match):
            function(infant, child, posture, n)
    assert infant.training == []


def test_an_undeveloped_infant_is_refused():
    infant = Infant(22, 0)
    for function in (sequencing.train, sequencing.evaluate):
        with pytest.raises(ValueError, match="develop it first"):
            function(infant, "reactive", 1, 1)


GENERATOR_SEEDS = range(10)


def _success_over_seeds(path, child: str, trials: int) -> tuple[float, list]:
    """Mean success on 10 tests of posture 4 after ``trials`` training trials, over generator seeds."""
    rates, results = [], []
    for seed in GENERATOR_SEEDS:
        infant = Infant.load(path)
        infant.generator.manual_seed(seed)
        sequencing.train(infant, child, 4, trials)
        results.append(sequencing.evaluate(infant, child, 4, 10))
        rates.append(results[-1].success_rate)
    return sum(rates) / len(rates), results


def test_an_interaction_skill_that_looks_like_posture_1_then_a_pull_solves_posture_4(tmp_path):
    """docs/model.md's mechanism: from posture 4 an interaction skill brings the rake behind the toy
    (a situation that looks like posture 1), then the pull retrieves it.  Untrained, the
    reactive child has no reason to prefer the interaction skill (C1 affords it and the pull alike
    at posture 4: its first move a coin's toss, and about half the trials succeed); Q-learning teaches it."""
    infant, dmp = _infants.with_constructed_hook()
    pg = infant.playground
    outcome = pg.perform(infant.theta[dmp][None], pg.posture(4)[None])
    # It looks like posture 1: much nearer posture 1's view than posture 4's is, toy untouched.
    assert (outcome.seen_after[0] - pg.posture_view(1)).norm() < 0.3 * (pg.posture_view(4) - pg.posture_view(1)).norm()
    assert torch.equal(outcome.toy_end, pg.toy_start[None])
    path = infant.save(tmp_path / "pull-and-interaction.safetensors")
    first = sequencing.ReactiveChild(infant).probabilities(pg.posture_view(4)[None])[0]
    assert float(first[dmp]) == pytest.approx(float(first[infant.skill("pull").dmp]), abs=0.02), first

    after0, _ = _success_over_seeds(path, "reactive", 0)
    after10, results = _success_over_seeds(path, "reactive", 10)
    assert after10 >= after0 + 0.3, (after0, after10)
    for result in results:
        for attempts in by_trial(result).values():
            if any(a.retrieved for a in attempts):  # a retrieval is always the interaction skill, then the pull
                assert [a.dmp for a in attempts] == [dmp, infant.skill("pull").dmp]


def test_the_planning_child_sees_the_sequence_in_mind_without_training(tmp_path):
    """The planning hypothesis: imagining the interaction skill's outcome (posture 1, from which
    a pull is imagined to retrieve the toy), the planning child solves posture 4 untrained;
    without the interaction skill it never does, trained or not."""
    infant, dmp = _infants.with_constructed_hook()
    path = infant.save(tmp_path / "pull-and-interaction.safetensors")
    untrained, results = _success_over_seeds(path, "planning", 0)
    assert untrained >= 0.9
    for result in results:
        for a in result.attempts:
            if a.attempt == 1:
                assert a.dmp == dmp and any(e["dmp"] == dmp and e["via"] == infant.skill("pull").dmp for e in a.imagined)
    only_pull, _ = _infants.with_constructed_hook()  # its constructed pull (a developed infant's own may retrieve twice over)
    _infants.keep_skills(only_pull, [only_pull.skill("pull")])
    for child in CHILDREN:
        for trials in (0, 10):
            assert run(Infant.load(only_pull.save(tmp_path / f"only-pull-{child}-{trials}.safetensors")), child, 4, trials, 10).successes == 0
