"""Stage A (docs/model.md, "Stage A", "The maps"): what a developed infant has learnt.

Most tests read the reference 22-month infant developed once per process (``_infants``: the
first seed of a fixed sample whose chain holds; each test gets its own copy), and assert what
stage A gives any such infant, not facts of one seed.  Tests of the guard and the extra DMPs read
a fixed sample of infants (:data:`SAMPLE`), each developed once per process.  Tests that need
development itself (bounded exploration, reproducibility) develop small or bounded infants of
their own.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

import _infants
from imagery.config import DevelopmentConfig, InfantConfig
from imagery.development import POSTURE_NUMBERS, Development
from imagery.events import EVENTS, PULL, detect, event_index
from imagery.infant import Infant
from imagery.tasks import retrieved

#: A fixed sample of default 22-month infants, by seed (developed once per process: ``_infants.developed``).
SAMPLE = (100, 101, 102)
#: Competence protocol of docs/model.md: 10 rollouts from each of the 4 postures.
PER_POSTURE = 10
POSTURES = torch.arange(1, 5)


@pytest.fixture(scope="module")
def infant():
    """The developed reference infant (a copy private to this module; tests only read it)."""
    return _infants.fresh()


@pytest.fixture(scope="module")
def bounded():
    """A default-config 22-month infant whose exploration may make one batch only."""
    config = InfantConfig(development=DevelopmentConfig(max_exploration_batches=1))
    return Infant(22, 0, config).develop()


def skills_text(infant) -> str:
    return ", ".join(f"{s.event}@{s.dmp}:{s.competence:.3f} {s.by_posture}" for s in infant.skills)


def success_rate(infant, theta: torch.Tensor, event: int, generator: torch.Generator) -> tuple[float, list[float]]:
    """Success of parameters ``theta`` (35,) for ``event`` over the 40-rollout competence protocol."""
    pg = infant.playground
    postures = POSTURES.repeat_interleave(PER_POSTURE)
    noisy = theta.expand(len(postures), -1).clone()
    noisy[:, :7] += infant.config.development.execution_noise * torch.randn(len(postures), 7, generator=generator)
    success = detect(pg.perform(noisy, pg.posture(postures)).rollout, infant.config.events) == event
    return float(success.float().mean()), [float(success[postures == p].float().mean()) for p in POSTURES]


# -- acquisition ------------------------------------------------------------------------


def test_the_22_month_infant_acquires_most_skills_with_good_competence(infant):
    """Most events get a skill that works well from some posture.  A sweep's event
    happens from the postures that put the rake on the right side of the toy (one or
    two of the four), so competence over all four is 0.25-0.5 for most of them."""
    best = [max(s.by_posture) for s in infant.skills]
    text = f"skills [{skills_text(infant)}], missing {infant.missing}"
    first = [s for i, s in enumerate(infant.skills) if all(t.event != s.event for t in infant.skills[:i])]  # each event's first skill
    assert all(s.learnt_at == (1, 2, 3, 4) for s in first), text
    assert len(first) >= 4, text
    assert sum(b >= 0.8 for b in best) >= 4, text
    # Bookkeeping: one DMP per skill; each enabled detector has a skill or is reported
    # missing; an event is learnt again only by an extra DMP, from postures where the
    # first skill did not reach it.
    assert infant.developed
    assert len({s.dmp for s in infant.skills}) == len(infant.skills)
    assert len({s.event for s in first}) == len(first)
    assert all(s.event in infant.im_detectors for s in infant.skills)
    assert sorted(infant.missing + [s.event for s in first]) == sorted(infant.im_detectors)
    for extra in (s for s in infant.skills if s not in first):
        earlier = next(s for s in first if s.event == extra.event)
        assert all(earlier.by_posture[p - 1] < 0.8 for p in extra.learnt_at), text
        assert max(extra.by_posture[p - 1] for p in extra.learnt_at) > 0, text
    assert infant.taken.tolist() == infant.skill_dmps.tolist()
    assert all(0.0 <= s.competence <= 1.0 and 1 <= s.epochs <= 10 for s in infant.skills)


def test_events_come_from_real_contact(infant):
    """Each skill's mean DMP, re-rolled with execution noise from its best posture,
    really pushes the toy with the (lowered) rake and triggers its event."""
    pg, events = infant.playground, infant.config.events
    generator = torch.Generator().manual_seed(11)
    n = 40  # the competence protocol's rollouts: a skill kept at 0.1 shows its event in 40 at 98.5 %
    for skill in infant.skills:
        posture = 1 + max(range(4), key=lambda i: skill.by_posture[i])
        theta = infant.theta[skill.dmp].expand(n, -1).clone()
        theta[:, :7] += infant.config.development.execution_noise * torch.randn(n, 7, generator=generator)
        rollout = pg.perform(theta, pg.posture(posture).expand(n, 7)).rollout
        found = detect(rollout, events)
        hit = found == event_index(skill.event)
        where = f"{skill.event}@{skill.dmp} from posture {posture}: events {found.tolist()}"
        # "Most" for skills that work well there; a weak skill (an extra DMP's, say, kept at
        # 0.1 at best) must still show its event at least once.
        assert int(hit.sum()) > (n // 2 if max(skill.by_posture) >= 0.8 else 0), where
        assert bool(rollout.touched[hit].all()), where
        assert bool((rollout.displacement[hit].norm(dim=-1) >= events.min_displacement).all()), where
        # Contact starts only in a step that begins with the rake's head low enough
        # to touch the toy (contact[t] covers the step from t - 1 to t).
        for b in hit.nonzero().flatten().tolist():
            first = int(rollout.contact[b].nonzero()[0])
            assert first >= 1 and float(rollout.head_height[b, first - 1]) < infant.config.table.contact_height, where


def test_pibb_raises_the_success_of_the_skills_it_trains(infant):
    """Parameters at discovery vs the learnt mean, same 40-rollout protocol, fresh noise: PI^BB
    raises some skill's success by a quarter or more (not always the one it trains longest, which
    may be the one it could not improve), helps on average and makes none much worse.  A claim of
    stage A that the reference's chain does not imply: it holds for the reference infants of seeds
    0, 1, 2, 6, 9 and 127 (IMAGERY_TEST_REFERENCE_FROM), not for seed 12's (0.09 on average) nor seeds 100-102's."""
    reference = _infants.reference()
    rows, measured = [], {}
    for skill in infant.skills:
        event, discovered = reference.discovered[skill.dmp]
        assert EVENTS[event] == skill.event
        generator = torch.Generator().manual_seed(5)
        before, _ = success_rate(infant, discovered, event, generator)
        after, _ = success_rate(infant, infant.theta[skill.dmp], event, generator)
        measured[skill.dmp] = (before, after)
        rows.append(f"{skill.event}@{skill.dmp} epochs {skill.epochs}: {before:.3f} -> {after:.3f} (competence {skill.competence})")
    text = "; ".join(rows)
    most = max(infant.skills, key=lambda s: measured[s.dmp][1] - measured[s.dmp][0])  # the largest gain
    before, after = measured[most.dmp]
    assert most.competence >= before + 0.25, text
    assert after >= before + 0.25, text
    # Over all skills learning helps on average and never makes a skill much worse
    # (PI^BB keeps its last mean, not its best: small losses happen, see the report).
    gains = [a - b for b, a in measured.values()]
    assert sum(gains) / len(gains) > 0.1, text
    assert min(gains) >= -0.2 - 1e-6, text  # 8 of the 40 rollouts at most (a float32 mean's rounding aside)


def test_extra_dmps_learn_an_event_again_only_where_hip_says_it_is_unknown():
    """The seed's 4 extra DMPs: the 22-month infants of :data:`SAMPLE` learnt an acquired event again
    from the postures where C2 (HIP) did not know it reachable, and some of them owns such a skill."""
    extras = {}
    for seed in SAMPLE:
        infant = Infant.load(_infants.developed(seed).path)
        extras[seed] = [s for s in infant.skills if s.learnt_at != (1, 2, 3, 4)]
        for extra in extras[seed]:
            assert extra.found_at in extra.learnt_at, skills_text(infant)
            assert max(extra.by_posture[p - 1] for p in extra.learnt_at) > 0, skills_text(infant)
    assert any(extras.values()), f"no 22-month infant of seeds {SAMPLE} owns a skill of an extra DMP"


def test_a_goal_reached_half_the_time_is_known_there():
    """The extra DMPs' gate on a fitted C2: HIP holds rates of 10 rollouts exactly, and float32
    rounding leaves a rate of 0.5 a few 1e-8 either side of the gate; it reads as known
    (``HIP_TOLERANCE``), a rate below it as unknown, whatever the rounding."""
    infant = Infant(22, 0)
    stage_a = Development(infant.playground, infant.config.development, infant.config.events, torch.Generator(),
                          infant.affordance, infant.goals, infant.imagery)
    views = infant.playground.posture_view(torch.tensor(POSTURE_NUMBERS))
    gate = infant.config.development.hip_threshold
    infant.goals.fit(views, event_index(PULL), torch.tensor([gate - 3e-8, gate + 3e-8, gate - 0.05, 0.9]))
    wanted, enabled = torch.zeros(len(EVENTS), dtype=torch.bool), torch.ones(len(EVENTS), dtype=torch.bool)
    assert stage_a.novel(wanted, enabled)[event_index(PULL)].tolist() == [False, False, True, False]


@pytest.mark.parametrize("seed", SAMPLE)
def test_no_skill_keeps_a_one_move_solution_of_the_tool_far_posture(seed):
    """The guard (``guard_extra_dmps``, every skill): no skill of a 22-month infant retrieves the
    toy alone from posture 4, where the toy is not in the rake's pocket, and what the guard
    discarded is recorded.  The extra DMPs leave a DMP for each event not yet acquired: the
    infant ends with at least as many free DMPs as missing events."""
    infant = Infant.load(_infants.developed(seed).path)
    pg = infant.playground
    q4 = pg.posture(4).expand(len(infant.skills), -1)
    outcome = pg.perform(infant.theta[[s.dmp for s in infant.skills]], q4)
    assert not bool(retrieved(outcome.toy_end, pg.table.config).any()), skills_text(infant)
    assert all(d["reason"] in ("never reaches its goal", "retrieves the toy from a tool-far posture") for d in infant.discarded)
    assert int((~infant.taken).sum()) >= len(infant.missing), skills_text(infant)


class _GuardDiscardsAll(Development):
    """A stage A whose guard calls every skill a one-move solution: every skill is discarded."""

    def solves_alone(self, mean, test, where):
        return True


class _NeverReaches(Development):
    """A stage A whose every skill's competence test succeeds from no posture."""

    def learn(self, dmp, task, theta, where):
        mean, test, epochs = super().learn(dmp, task, theta, where)
        return mean, dataclasses.replace(test, by_posture=(0.0,) * len(test.by_posture)), epochs


@pytest.mark.parametrize("stage", [_GuardDiscardsAll, _NeverReaches])
def test_a_discarded_skill_teaches_the_maps_nothing(stage):
    """A skill the guard discards (a one-move solution of a tool-far posture), or one that never
    reaches its goal, is recorded with its reason; its DMP stays free, its event stays wanted, and
    what C1-C3 learnt while PI^BB refined it is undone with it."""
    config = InfantConfig(development=DevelopmentConfig(max_exploration_batches=3))
    infant = Infant(22, 0, config)
    maps = {"c1": infant.affordance, "c2": infant.goals, "c3": infant.imagery}
    before = {name: {k: v.clone() for k, v in m.state_dict().items()} for name, m in maps.items()}
    report = stage(infant.playground, config.development, config.events, infant.generator,
                   infant.affordance, infant.goals, infant.imagery).run(infant.theta, infant.enabled)
    assert report.discarded and not report.skills and not bool(report.taken.any())
    reason = "retrieves the toy from a tool-far posture" if stage is _GuardDiscardsAll else "never reaches its goal"
    assert all(d["reason"] == reason for d in report.discarded)
    assert set(report.missing) == {EVENTS[e] for e in infant.enabled.nonzero().flatten().tolist()}
    unchanged = {name: all(torch.equal(v, before[name][k]) for k, v in m.state_dict().items()) for name, m in maps.items()}
    assert unchanged == {name: True for name in maps}, unchanged


# -- the maps ---------------------------------------------------------------------------


def test_c1_ranks_skills_that_work_at_a_posture_above_those_that_do_not(infant):
    """A claim of stage A that the reference's chain does not imply: it holds for the reference
    infants of seeds 0, 1, 2, 6, 9 and 127 (IMAGERY_TEST_REFERENCE_FROM), not for seed 12's (one
    pair 0.008 the wrong way) nor seed 102's."""
    views = infant.playground.posture_view(POSTURES)
    with torch.no_grad():
        c1 = infant.affordance(views)
    problems = []
    for p in range(4):
        works = [s for s in infant.skills if s.by_posture[p] >= 0.8]
        fails = [s for s in infant.skills if s.by_posture[p] <= 0.1]
        for good in works:
            for bad in fails:
                if not float(c1[p, good.dmp]) > float(c1[p, bad.dmp]):
                    problems.append(
                        f"posture {p + 1}: {good.event} (success {good.by_posture[p]}, C1 {float(c1[p, good.dmp]):.4f}) "
                        f"not above {bad.event} (success {bad.by_posture[p]}, C1 {float(c1[p, bad.dmp]):.4f})"
                    )
    assert not problems, "; ".join(problems)


def test_hip_knows_which_goals_are_reachable_where(infant, bounded):
    """C2 (``c2_learns = "outcomes"``): a goal's HIP at a posture is how well the best of its
    skills reaches it from there, so it is above the extra DMPs' gate (``hip_threshold``) where
    one works reliably and below it where all fail; goals never acquired stay 0.  Exactly,
    although the views of postures 1 and 2 differ only by a 6 cm shift of the rake."""
    views = infant.playground.posture_view(POSTURES)
    with torch.no_grad():
        hip = infant.goals(views)
    best: dict[int, list[float]] = {}
    for skill in infant.skills:
        g = event_index(skill.event)
        best[g] = [max(a, b) for a, b in zip(best.get(g, [0.0] * 4), skill.by_posture)]
    gate = infant.config.development.hip_threshold
    for g, rates in best.items():
        for p in range(4):
            text = f"{EVENTS[g]} at posture {p + 1}: HIP {float(hip[p, g]):.3f}, best skill {rates[p]}"
            assert float(hip[p, g]) == pytest.approx(rates[p], abs=1e-4), text
            if rates[p] >= 0.8:
                assert float(hip[p, g]) > gate, text
            elif rates[p] == 0:
                assert float(hip[p, g]) < gate, text
    assert any(r == 0 for rates in best.values() for r in rates)  # a goal unreachable from somewhere: the gate has work
    small = bounded
    assert small.missing, "the bounded infant should miss some goals"
    seen = torch.cat([views, small.playground.perform(small.theta, small.playground.posture(torch.arange(10) % 4 + 1)).seen_after])
    with torch.no_grad():
        hip = small.goals(seen)
    for event in small.missing:
        assert bool((hip[:, event_index(event)] == 0).all()), f"never-acquired goal {event} is active"
    for skill in small.skills:
        g = event_index(skill.event)
        for p in range(4):
            if skill.by_posture[p] >= 0.8:
                assert float(hip[p, g]) > 0.5


def _held_out(infant, skill, posture, n, generator):
    pg = infant.playground
    theta = infant.theta[skill.dmp].expand(n, -1).clone()
    theta[:, :7] += infant.config.development.execution_noise * torch.randn(n, 7, generator=generator)
    after = pg.perform(theta, pg.posture(posture).expand(n, 7)).seen_after
    before = pg.posture_view(posture).expand(n, -1)
    with torch.no_grad():
        imagined = infant.imagery.imagine(before, torch.full((n,), skill.dmp))
    return before, imagined, after


def test_c3_imagines_outcomes_closer_to_reality_than_no_change(infant):
    generator = torch.Generator().manual_seed(2024)  # executions never seen in training
    rows, total_imagined, total_unchanged = [], 0.0, 0.0
    for skill in infant.skills:
        for p in range(1, 5):
            if skill.by_posture[p - 1] < 0.8:
                continue
            before, imagined, after = _held_out(infant, skill, p, 10, generator)
            e_imagined = float((imagined - after).norm(dim=-1).mean())
            e_unchanged = float((before - after).norm(dim=-1).mean())
            total_imagined += e_imagined
            total_unchanged += e_unchanged
            rows.append((skill.event, p, e_imagined, e_unchanged))
    text = "; ".join(f"{e}@p{p}: imagined {a:.1f} vs unchanged {b:.1f} ({a / b:.2f})" for e, p, a, b in rows)
    assert len(rows) >= 4, text
    assert total_imagined < 0.5 * total_unchanged, text
    # A sweep that flings the toy lands it in a wide area: its average may be no closer to
    # each landing than no change (an away-right from posture 3 has been at 1.08), but most are.
    assert sum(a < b for _, _, a, b in rows) >= 0.8 * len(rows), text


def test_c3_keeps_every_learnt_outcome_after_later_skills(infant):
    """Later skills never touch an earlier skill's units (learning stays in the action's band),
    and every (posture, skill) pair that works is still familiar to C3 at the end."""
    pg, som = infant.playground, infant.imagery
    for dmp, band in _infants.reference().band_when_acquired.items():
        assert torch.equal(som.prototypes[som.band == dmp], band), f"dmp {dmp}'s units changed after it was acquired"
    familiarity = infant.config.sequencing.familiarity
    for skill in infant.skills:
        for p in range(1, 5):
            if skill.by_posture[p - 1] >= 0.8:
                d = float(som.match_distance(pg.posture_view(p), torch.tensor(skill.dmp)))
                assert d < familiarity, f"{skill.event}@p{p}: match distance {d:.3f}"


# -- exploration is bounded, development is reproducible ---------------------------------


def test_exploration_is_bounded_and_reports_what_it_did_not_find(bounded):
    infant = bounded
    c = infant.config.development
    # One exploration batch finds at most one event; learning it takes at most
    # ``epochs`` epochs of 40 PI^BB samples and 40 competence rollouts.
    assert len(infant.skills) <= 1, infant
    assert infant.rollouts <= c.exploration_batch + c.epochs * 4 * (c.pibb.n_samples + c.competence_rollouts)
    assert infant.developed
    acquired = [s.event for s in infant.skills]
    assert infant.missing == [e for e in infant.im_detectors if e not in acquired]
    assert len(infant.missing) >= 5
    assert infant.summary()["missing_skills"] == infant.missing


def _state(infant) -> dict[str, torch.Tensor]:
    return infant.brain.state_dict()


def test_development_is_reproducible_from_the_seed(small_infants):
    a, b, c = small_infants  # seeds 5, 5 and 6, developed once per session (conftest)
    sa, sb = _state(a), _state(b)
    assert sa.keys() == sb.keys()
    for name in sa:
        assert torch.equal(sa[name], sb[name]), name
    assert a.skills == b.skills and a.missing == b.missing and a.rollouts == b.rollouts
    assert torch.equal(a.generator.get_state(), b.generator.get_state())
    assert not torch.equal(a.theta, c.theta)
    assert (a.im_detectors, a.skills) != (c.im_detectors, c.skills) or not torch.equal(_state(a)["c3.prototypes"], _state(c)["c3.prototypes"])
