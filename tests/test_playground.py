"""The playground (a pure solver: what moves and what is seen) and the tasks that judge it (imagery.tasks)."""

from __future__ import annotations

import math

import pytest
import torch

from imagery import tasks
from imagery.events import EVENTS, EventConfig, detect
from imagery.infant import Infant
from imagery.playground import shared_playground
from imagery.world import TableConfig


@pytest.fixture(scope="module")
def skills(playground):
    """Three smart-move skills from postures 1, 1 and 4, and what they do alone."""
    theta = Infant(22, 0).theta[:3].clone()
    start = playground.posture(torch.tensor([1, 1, 4]))
    return theta, start, playground.perform(theta, start)


def test_nan_parameters_are_refused_by_name(playground, skills):
    theta, start, _ = skills
    for bad in (float("nan"), float("inf")):
        broken = theta.clone()
        broken[0, 3] = bad
        with pytest.raises(ValueError, match="NaN or infinite"):
            playground.perform(broken, start)


def _same_as_alone(outcome, alone, keep):
    assert torch.equal(outcome.q_end[keep], alone.q_end[keep])
    assert torch.equal(outcome.toy_end[keep], alone.toy_end[keep])
    assert torch.equal(outcome.seen_after[keep], alone.seen_after[keep])
    assert torch.equal(outcome.rollout.q[keep], alone.rollout.q[keep])


def test_an_overflowing_sample_is_rejected_alone(playground, skills):
    """Finite parameters whose integration overflows float32 (huge goal offset x huge weights)."""
    theta, start, alone = skills
    wild = theta.clone()
    wild[1, :7] = 1e20
    wild[1, 7:] = 1e20
    assert not torch.isfinite(playground.trajectories(wild, start)[1]).all()  # the premise
    outcome = playground.perform(wild, start)
    assert outcome.rejected.tolist() == [False, True, False]
    # the rejected one holds still: the arm and the toy stay where they were
    assert torch.equal(outcome.q_end[1], start[1])
    assert torch.equal(outcome.toy_end[1], playground.toy_start)
    assert torch.isfinite(outcome.rollout.q).all() and torch.isfinite(outcome.seen_after).all()
    _same_as_alone(outcome, alone, [0, 2])


def test_absurd_but_finite_weights_are_rejected(playground, skills):
    theta, start, alone = skills
    wild = theta.clone()
    wild[1, 7:] = 1e30
    outcome = playground.perform(wild, start)
    _same_as_alone(outcome, alone, [0, 2])
    assert outcome.rejected.tolist() == [False, True, False]


def test_trajectories_are_clamped_to_the_joint_limits(skills):
    playground = shared_playground()
    theta, start, _ = skills
    far = theta.clone()
    far[0, :7] = 2.5  # goal offsets beyond every limit, both ways (but within pi of them:
    far[2, :7] = -2.5  # farther is rejected, see test_absurd_but_finite_weights_are_rejected)
    far[[0, 2], 7:] = 0.0  # plain reaches: no shape weights to overshoot further
    lower, upper = (x.float() for x in playground.arm.limits)
    raw = playground.trajectories(far, start)
    assert (raw[0] > upper).any() and (raw[2] < lower).any()  # the premise: the DMP itself goes beyond
    outcome = playground.perform(far, start)
    lower, upper = (x.to(outcome.rollout.q.dtype) for x in playground.arm.limits)
    q = outcome.rollout.q
    assert torch.isfinite(q).all()
    assert ((q >= lower) & (q <= upper)).all()
    assert ((outcome.q_end >= lower) & (outcome.q_end <= upper)).all()
    # and they are executed at the limits (clamped, not rejected) until the rake meets the table
    assert not outcome.rejected.any()
    assert bool((q[0] == upper).any()) and bool((q[2] == lower).any())


def test_a_playground_reads_goals_as_the_infants_do():
    """One default for the goal reading: a skill taken from a default infant does in a
    default playground what it does in the infant's own (the demo's pull once failed
    because the two defaults differed)."""
    from imagery.config import InfantConfig
    from imagery.playground import Playground

    infant = Infant(22, 0)
    assert Playground().goals == shared_playground().goals == InfantConfig().skill_goals == infant.playground.goals
    theta, start = infant.theta[:2], infant.playground.posture(torch.tensor([1, 4]))
    assert torch.equal(shared_playground().perform(theta, start).toy_end, infant.playground.perform(theta, start).toy_end)
    other = Infant(22, 0, InfantConfig(skill_goals="absolute" if InfantConfig().skill_goals == "offset" else "offset"))
    assert other.playground.goals != shared_playground().goals


def test_a_playground_times_its_movements_to_span_their_duration():
    """The DMP's spring-damper is scaled to the movement's 2 s (Ijspeert et al. 2013): tau is the
    movement's duration, so without forcing it is the critically damped response at
    omega = alpha_y / (2 tau), 1 - (1 + omega t) exp(-omega t) of the way at time t."""
    dmp = shared_playground().dmp
    assert dmp.tau == dmp.duration == 2.0
    y0, goal = torch.zeros(1, 7, dtype=torch.float64), torch.full((1, 7), 0.5, dtype=torch.float64)
    y = dmp.rollout(y0, goal, torch.zeros(1, 7, 4, dtype=torch.float64))
    omega = dmp.alpha_y / (2 * dmp.tau)
    for t in (0.1, 0.3, 1.0):
        share = (y[0, round(t / dmp.dt), 0] - y0[0, 0]) / (goal[0, 0] - y0[0, 0])
        assert abs(float(share) - (1 - (1 + omega * t) * math.exp(-omega * t))) < 0.02, t


# -- tasks: what is rewarded, defined once ---------------------------------------------------


def test_the_event_task_costs_zero_exactly_where_its_event_happened(playground, skills):
    _, _, outcome = skills
    events = detect(outcome.rollout)
    for event in range(len(EVENTS)):
        task = tasks.EventTask(event, EventConfig())
        assert torch.equal(task.achieved(outcome.rollout), events == event)
        assert torch.equal(task.cost(outcome.rollout), (events != event).float())


def test_physical_retrieval_is_the_reach_zone(playground):
    table = playground.table.config
    centre = torch.tensor(table.reach_centre)
    inside = centre + torch.tensor([0.0, 0.99 * table.reach_radius])
    outside = centre + torch.tensor([1.01 * table.reach_radius, 0.0])
    assert tasks.retrieved(torch.stack([inside, outside, playground.toy_start]), table).tolist() == [True, False, False]


def test_seen_retrieval_reads_the_toy_off_the_situation(playground):
    """The toy at its start is out of reach, and looks it; a situation without a toy is never rewarding."""
    table = playground.table.config
    views = playground.posture_view(torch.arange(1, 5))
    assert not tasks.seen_retrieved(views, playground.camera, table).any()
    near = playground.camera.see(playground.posture(1)[None], torch.tensor([table.reach_centre]))
    assert tasks.seen_retrieved(near, playground.camera, table).tolist() == [True]
    assert tasks.seen_retrieved(torch.zeros_like(views), playground.camera, table).tolist() == [False] * 4


#: Both goal readings. The infants' ("offset") touches the toy more often: it is where a
#: physics world that carried state from one scene to the next showed it (each scene now
#: starts as a new world, imagery/world/scene.py).
READINGS = ["absolute", "offset"]


@pytest.fixture(params=READINGS)
def each_reading(request):
    return shared_playground(goals=request.param)


def test_a_sample_does_the_same_in_any_batch(each_reading):
    """What lets stage B remember end states: a sample's outcome, bit for bit, alone or in
    any batch (the DMP, forward kinematics, physics and camera are per sample)."""
    playground = each_reading
    infant = Infant(22, 3)
    generator = torch.Generator().manual_seed(1)
    theta = infant.theta[torch.randint(10, (12,), generator=generator)]
    start = playground.posture(torch.randint(1, 5, (12,), generator=generator))
    toy = playground.toy_start + 0.02 * torch.randn(12, 2, generator=generator)
    together = playground.perform(theta, start, toy)
    assert bool(together.rollout.touched.any())
    for b in range(12):
        _same_as_alone(together, playground.perform(theta, start, toy), b)
        alone = playground.perform(theta[b : b + 1], start[b : b + 1], toy[b : b + 1])
        for name in ("q_end", "toy_end", "seen_after"):
            assert torch.equal(getattr(together, name)[b], getattr(alone, name)[0]), (b, name)


def test_end_states_are_performs_remembered(each_reading, monkeypatch):
    import imagery.playground as module

    playground = each_reading
    infant = Infant(22, 4)
    theta = infant.theta[torch.tensor([0, 1, 0, 2, 1])]
    start = playground.posture(torch.tensor([1, 4, 1, 2, 4]))
    toy = playground.toy_start.expand(5, 2)
    made = playground.perform(theta, start, toy)
    for rows in ([0, 1, 2, 3, 4], [2], [4, 3, 0], [1, 1]):  # new, repeated within and across calls
        q_end, toy_end, seen = playground.end_states(theta[rows], start[rows], toy[rows])
        assert torch.equal(q_end, made.q_end[rows]) and torch.equal(toy_end, made.toy_end[rows])
        assert torch.equal(seen, made.seen_after[rows])
    seen[0] += 1.0  # what it returns is the caller's
    assert torch.equal(playground.end_states(theta[:1], start[:1], toy[:1])[2], made.seen_after[:1])
    # The same numbers in another dtype are another input (computed in that dtype), and the memory is bounded.
    monkeypatch.setattr(module, "END_STATES_KEPT", 3)
    wide = [x[:2].double() for x in (theta, start, toy)]
    assert torch.equal(playground.end_states(*wide)[0], playground.perform(*wide).q_end)
    assert not torch.equal(playground.perform(*wide).q_end, made.q_end[:2])
    assert len(playground._end_states) == 3


def _complex(t):
    return t.to(torch.complex64)


BAD_MOVEMENTS = {
    "theta not a tensor": (lambda th, s, y: (th.tolist(), s, y), TypeError, "Playground.perform: theta (skill parameters) must be a torch tensor, got list"),
    "theta float16": (lambda th, s, y: (th.half(), s, y), ValueError, "theta (skill parameters) must be float32 or float64, got torch.float16"),
    "theta one skill": (lambda th, s, y: (th[0], s, y), ValueError, "theta (skill parameters) must have shape (B, 35), got (35,)"),
    "start complex": (lambda th, s, y: (th, _complex(s), y), ValueError, "start must be float32 or float64, got torch.complex64"),
    "start 6 joints": (lambda th, s, y: (th, s[:, :6], y), ValueError, "start must have shape (B, 7), got (3, 6)"),
    "start 2 rows": (lambda th, s, y: (th, s[:2], y), ValueError, "start must have shape (3, 7) (one row per skill), got (2, 7)"),
    "start NaN": (lambda th, s, y: (th, s.clone().fill_(float("nan")), y), ValueError, "start holds NaN or infinite values"),
    "start float64": (lambda th, s, y: (th, s.double(), y), ValueError, "start (torch.float64) and theta (torch.float32) must share one dtype"),
    "toy (u, v, h)": (lambda th, s, y: (th, s, torch.zeros(3, 3)), ValueError, "toy must have shape (B, 2), got (3, 3)"),
    "toy complex": (lambda th, s, y: (th, s, _complex(y)), ValueError, "toy must be float32 or float64, got torch.complex64"),
    "toy integer": (lambda th, s, y: (th, s, y.long()), ValueError, "toy must be float32 or float64, got torch.int64"),
    "toy infinite": (lambda th, s, y: (th, s, y.clone().fill_(float("inf"))), ValueError, "toy holds NaN or infinite values"),
}


@pytest.mark.parametrize("case", BAD_MOVEMENTS)
def test_bad_movements_are_refused_in_one_line(playground, skills, case):
    """Raw torch errors (or a complex start silently made real) before; now one line naming the tensor."""
    theta, start, _ = skills
    change, kind, message = BAD_MOVEMENTS[case]
    toy = playground.toy_start.expand(3, 2).clone()
    with pytest.raises(kind) as error:
        playground.perform(*change(theta, start, toy))
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_batch_beyond_the_limit_is_refused_before_it_is_simulated(playground):
    """B = 4096 took 1.2 GB, B = 100,000 died allocating 2.9 GB.  Refused rather than chunked: the
    Outcome keeps every step of every rollout, so its own size grows with B however it is computed;
    2,048 (the model's own largest batch, imagery.limits.MAX_BATCH) peaks at about 0.4 GB."""
    from imagery.limits import MAX_BATCH, LimitError

    for n in (MAX_BATCH + 1, 100_000):
        theta, start = torch.zeros(n, 35), playground.posture(1).expand(n, 7)
        with pytest.raises(LimitError, match=rf"Playground.perform: {n} movements in one batch, at most {MAX_BATCH} \(imagery.limits.MAX_BATCH\)"):
            playground.perform(theta, start)


@pytest.mark.parametrize("physics", ["compiled", "reference"])
def test_the_physics_holds_the_arm_as_performing_it_again_would(physics, monkeypatch):
    """A movement stops after its first interaction event within its one rollout (the physics
    holds the arm, :class:`~imagery.world.Hold`), bit for bit what rolling it out whole and then
    performing each such sample again with the arm held from that step gives (the two passes of
    0.4.0); samples near a threshold are left to that second pass."""
    from imagery import bench
    from imagery.events import PULL, first_event
    from imagery.world import stepping

    if physics == "reference":
        monkeypatch.setattr(stepping, "_LOOP", None)
    elif not stepping.COMPILED:
        pytest.skip("the compiled physics was not built or IMAGERY_PHYSICS=reference")
    pg, samples, starts = bench._pibb_batch()
    toy = pg.toy_start.expand(len(samples), 2)
    one = pg.perform(samples, starts).rollout
    whole = pg.table.rollout(pg.arm.clamp(pg.trajectories(samples, starts)), pg.dmp.dt, toy)
    step, event = first_event(whole, pg.events)
    rows = ((event >= 0) & (event != EVENTS.index(PULL))).nonzero().flatten()
    assert len(rows) > 0
    two = whole.with_rows(rows, pg.table.held(whole, rows, step[rows], pg.dmp.dt, toy[rows]))
    for name in ("toy", "rake", "head_height", "handle_reach", "contact", "met_table", "q", "substeps", "held_from"):
        assert torch.equal(getattr(one, name), getattr(two, name)), name
    assert bool((one.held_from[rows] >= 0).all())
