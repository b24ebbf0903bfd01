"""The table world: the four postures, real contact (pull, miss, bring-behind), a kinematic
rake that pushes, a raised rake that passes over, batching, determinism, bad input."""

import math

import pytest
import torch

from imagery import Infant, shipped
from imagery.body import RAKE
from imagery.config import AGES
from imagery.world import POSTURE_TARGETS, POSTURES, Table, TableConfig, place_rake, sweep
from imagery.world.frames import part_distances
from imagery.config import InfantConfig
from imagery.validate import ConfigError, from_dict

from _geometry import bar_distance

F64 = torch.float64
TOY = torch.tensor(TableConfig().toy_start, dtype=F64)


def _posture(k):
    return torch.tensor(POSTURES[k], dtype=F64)


def _still(n=7, basis=4):
    return torch.zeros(n, basis, dtype=F64)


# -- movements (module fixtures: inverse kinematics costs a second or two per call) ------


@pytest.fixture(scope="module")
def pull_dq(arm):
    """The joint change of a pull: from posture 1, the head 18 cm towards the body."""
    q1 = _posture(1)
    qp = place_rake(torch.tensor([[0.30, -0.15]], dtype=F64), q1[None, None], arm, anchor=q1[None], iterations=300)[0]
    return qp - q1


@pytest.fixture(scope="module")
def pull(table, dmp, pull_dq):
    """The same pull (same joint change) from each of the four postures."""
    starts = torch.stack([_posture(k) for k in (1, 2, 3, 4)])
    traj = dmp.rollout(starts, starts + pull_dq, torch.zeros(4, 7, 4, dtype=F64))
    return traj, table.rollout(traj, dmp.dt)


@pytest.fixture(scope="module")
def behind(arm, dmp):
    """From posture 4, a lateral sweep that ends with the head where posture 1 has it: behind the toy."""
    q4 = _posture(4)
    qb = place_rake(torch.tensor([POSTURE_TARGETS[1]], dtype=F64), q4[None, None], arm, anchor=q4[None], iterations=300)[0]
    return qb, dmp.rollout(q4, qb, _still())


@pytest.fixture(scope="module")
def raised_sweep(arm, dmp):
    """The pull's sweep from beyond the toy to near the body, with the head 10 cm up."""
    q1 = _posture(1)
    targets = torch.tensor([[0.48, -0.15], [0.30, -0.15]], dtype=F64)
    q = place_rake(targets, q1.expand(2, 1, 7).clone(), arm, anchor=q1.expand(2, 7), height=0.10, iterations=300)
    return dmp.rollout(q[0], q[1], _still())


# -- the four tool-use situations -------------------------------------------------------------


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_posture_puts_head_on_its_target_on_the_table(arm, table, k):
    q = _posture(k)
    lower, upper = arm.limits
    assert bool(((q >= lower) & (q <= upper)).all()), f"posture {k} outside the joint limits"
    state = table.rake_state(q)
    pose = state.pose
    target = torch.tensor(POSTURE_TARGETS[k], dtype=F64)
    # Posture 4's target lies past what the arm reaches at that depth: the IK's nearest.
    assert float((pose[:2] - target).norm()) < (0.04 if k == 4 else 0.02)
    # Low enough to touch the toy, above the solid table, and no part of the rake in the toy.
    assert 0.0 < float(state.head_height) < table.config.contact_height
    assert float(state.lowest) > 0.0
    c = table.config
    clear = c.toy_radius + min(RAKE.head_radius, RAKE.handle_radius)
    bar, handle = part_distances(pose.numpy(), state.handle_reach.numpy(), TOY.numpy())
    assert float(bar) > clear and float(handle) > clear
    # The head bar lies roughly across the forward direction (handle pointing forward).
    assert abs(float(pose[2])) < 0.5


# -- real contact ---------------------------------------------------------------------------------


def test_pull_from_posture_1_retrieves_the_toy(table, pull):
    _, r = pull
    c = table.config
    start, end = r.toy[0, 0], r.toy[0, -1]
    torch.testing.assert_close(start, TOY)
    assert float(start[0] - end[0]) > 0.10, f"toy only went from {start} to {end}"
    reach = torch.tensor(c.reach_centre, dtype=F64)
    assert float((end - reach).norm()) < c.reach_radius
    assert bool(r.touched[0]) and int(r.contact[0].sum()) > 10


def test_same_pull_from_posture_4_misses_the_toy(pull):
    _, r = pull
    assert not bool(r.contact[3].any())
    torch.testing.assert_close(r.toy[3], TOY.expand_as(r.toy[3]), rtol=0, atol=1e-12)


def test_posture_4_interaction_brings_the_rake_behind_the_toy(table, dmp, behind, pull_dq):
    qb, traj = behind
    r = table.rollout(traj[None], dmp.dt)
    c = table.config
    head, toy = r.rake[0, -1], r.toy[0, -1]
    # The head may drag the toy on its way, but it ends beyond the toy, covering it
    # laterally, and low enough to drag it: what posture 1 looks like.
    assert float(head[0]) > float(toy[0]) + c.toy_radius
    assert abs(float(head[1] - toy[1])) < RAKE.head_width / 2
    assert float(r.head_height[0, -1]) < c.contact_height
    # ... so that the pull now retrieves the toy (the two-step solution of situation 4).
    both = torch.cat([traj, dmp.rollout(qb, qb + pull_dq, _still())[1:]])[None]
    r2 = table.rollout(both, dmp.dt)
    end = r2.toy[0, -1]
    assert float(TOY[0] - end[0]) > 0.10
    assert float((end - torch.tensor(c.reach_centre, dtype=F64)).norm()) < c.reach_radius


def test_the_low_handle_pushes_the_toy(arm, dmp):
    """A lateral sweep from posture 4 that passes the head beyond the toy and ends with
    the handle on the toy's left: the low handle meets the toy and carries it left (docs/model.md)."""
    q4 = _posture(4)
    end = place_rake(torch.tensor([[0.49, -0.06]], dtype=F64), q4[None, None], arm, anchor=q4[None], iterations=300)[0]
    traj = dmp.rollout(q4, end, _still())[None]
    with_handle = Table(arm).rollout(traj, dmp.dt)
    assert float(with_handle.handle_reach[0].min()) > 0.015  # part of the handle is low all the way
    bar, _ = part_distances(with_handle.rake[0].numpy(), with_handle.handle_reach[0].numpy(), with_handle.toy[0].numpy())
    assert bool((bar > Table(arm).config.toy_radius + RAKE.head_radius).all())  # the head bar never reaches the toy: the handle pushes it
    assert bool(with_handle.touched[0])
    moved = with_handle.toy[0, -1] - TOY
    assert float(moved[1]) > 0.01 and abs(float(moved[0])) < float(moved[1])  # to the left


def _pressed(table: Table, pull: float = 0.0) -> torch.Tensor:
    """Joints that put the head 10 cm below the surface, from posture 1, and ``pull`` (m) nearer the body."""
    q1 = _posture(1)
    goal = table.rake_state(q1).pose[0] - pull
    down = q1.clone().requires_grad_()
    optimiser = torch.optim.Adam([down], lr=0.02)
    for _ in range(300):
        optimiser.zero_grad()
        state = table.rake_state(down)
        ((state.head_height + 0.10).square() + (pull > 0) * (state.pose[0] - goal).square()).backward()
        optimiser.step()
    return down.detach()


@pytest.fixture(scope="module")
def pressing_pull(arm, dmp):
    """A pull from posture 1 (T, 7) whose goal is 10 cm below the surface, 12 cm nearer the body."""
    return dmp.rollout(_posture(1), _pressed(Table(arm), pull=0.12), _still())


def test_a_sliding_rake_goes_on_along_the_table(arm, dmp, pressing_pull):
    """A pull that presses the head 10 cm into the table: the arm gives way upwards and the rake
    slides on at the slide depth, never beyond the tolerance, and goes on nearer the body."""
    sliding = Table(arm)
    traj = pressing_pull[None]
    slid = sliding.rollout(traj, dmp.dt)
    c = sliding.config
    assert not bool(slid.met_table[0])
    lowest = sliding.rake_state(slid.q[0]).lowest
    assert float(lowest.min()) >= -c.table_tolerance
    # Riding on the table at the slide depth (the soft minimum of its parts' heights; the two
    # linearised steps lift it up to a centimetre higher, the soft minimum being curved), its
    # lowest part within the soft minimum's bound above that.
    height = float(sliding.slide_height(slid.q[0])[-1])
    assert -c.slide_depth - 0.002 < height < -c.slide_depth + 0.01
    assert height <= float(lowest[-1]) < height + c.slide_softness * math.log(4)
    clamped = arm.clamp(traj[0])
    pressed = sliding.rake_state(clamped).lowest < -c.table_tolerance
    first = int(pressed.int().argmax())
    torch.testing.assert_close(slid.q[0, ~pressed], clamped[~pressed], rtol=0, atol=0)  # only the pressed steps give way
    assert float(slid.rake[0, -1, 0]) < float(slid.rake[0, first, 0]) - 0.04  # on towards the body after it met the table
    torch.testing.assert_close(slid.rake, sliding.rake_pose(slid.q)[0], rtol=0, atol=1e-12)


def test_the_slide_height_is_a_soft_minimum_of_the_rakes_parts(arm, pressing_pull):
    """:meth:`Table.slide_height`: at most the lowest part's height and within tau log 4 of it
    (four parts, tau = slide_softness)."""
    q = pressing_pull
    soft = Table(arm)
    lowest = soft.rake_state(q).lowest
    height = soft.slide_height(q)
    assert bool((height <= lowest).all())
    assert bool((height >= lowest - soft.config.slide_softness * math.log(4) - 1e-9).all())
    assert bool((height < lowest - 1e-4).any())  # softer than the minimum where parts are near


def test_the_slides_closed_form_gradient_is_autograds(arm, pressing_pull):
    """The Gauss-Newton steps' height and gradient (closed form, FoldedChain.pose_row) equal what
    autograd computes through the forward kinematics, to double rounding, on pressed and random joints."""
    table = Table(arm)
    q = torch.cat([pressing_pull, arm.random_configurations(200, torch.Generator().manual_seed(3))])
    height, gradient = table._slide_gradient(q)
    x = q.clone().requires_grad_()
    (expected,) = torch.autograd.grad(table.slide_height(x).sum(), x)
    torch.testing.assert_close(height, table.slide_height(q), rtol=0, atol=1e-12)
    torch.testing.assert_close(gradient, expected, rtol=0, atol=1e-12)


def test_a_retired_table_reading_is_refused_naming_the_release_that_reads_it():
    with pytest.raises(ConfigError, match=r"table_contact = 'stops' is a retired reading.*imagery 0\.4\.0"):
        from_dict(InfantConfig, {"table": {"table_contact": "stops"}}, "infant")
    with pytest.raises(ValueError, match="slide_softness must be positive.*imagery 0.4.0"):
        TableConfig(slide_softness=0.0)
    kept = {"table": {"solid_table": True, "handle_contact": True, "table_contact": "slides"}}
    assert from_dict(InfantConfig, kept, "infant") == InfantConfig()


def test_rake_is_driven_kinematically_by_forward_kinematics(table, dmp, pull):
    traj, r = pull
    # The arm stops at its joint limits and where the rake meets the solid table: the
    # executed q is the clamped one up to there, then held; the rake follows its FK.
    clamped = table.arm.clamp(traj)
    for b in range(len(traj)):
        if not bool(r.met_table[b]):
            torch.testing.assert_close(r.q[b], clamped[b], rtol=0, atol=0)
            continue
        stop = int((r.q[b] != clamped[b]).any(-1).int().argmax())
        torch.testing.assert_close(r.q[b, :stop], clamped[b, :stop], rtol=0, atol=0)
        assert bool((r.q[b, stop:] == r.q[b, stop - 1]).all())
        assert float(table.rake_state(clamped[b, stop]).lowest) < -table.config.table_tolerance
    executed = r.q
    pose, lowest = table.rake_pose(executed)
    torch.testing.assert_close(r.rake, pose, rtol=0, atol=1e-12)
    torch.testing.assert_close(r.head_height, lowest, rtol=0, atol=1e-12)
    # The pull from posture 1 stays inside the limits: exactly the FK of the DMP's output.
    torch.testing.assert_close(r.rake[0], table.rake_pose(traj[0])[0], rtol=0, atol=1e-12)
    # Pushed all the way (not left behind as by a teleported body): the toy ends
    # against the head bar, on the body's side of it.
    c = table.config
    gap = float(bar_distance(r.rake[0, -1], r.toy[0, -1]))
    assert abs(gap - (c.toy_radius + RAKE.head_radius)) < 0.003
    assert float(r.toy[0, -1, 0]) < float(r.rake[0, -1, 0])


def test_toy_stops_soon_after_the_rake_stops(table, dmp, pull):
    traj, _ = pull
    held = torch.cat([traj[0], traj[0, -1:].expand(50, 7)])[None]
    r = table.rollout(held, dmp.dt)
    assert float(r.toy[0, 0, 0] - r.toy[0, -1, 0]) > 0.10
    last = r.toy[0, -40:]
    assert float((last - last[-1]).norm(dim=-1).max()) < 1e-3


def test_raised_head_passes_over_the_toy(table, dmp, raised_sweep):
    r = table.rollout(raised_sweep[None], dmp.dt)
    c = table.config
    assert bool((r.head_height[0] > c.contact_height).all())
    # On the table plane the bar sweeps right through the toy ...
    overlap = bar_distance(r.rake[0], TOY) < c.toy_radius + RAKE.head_radius
    assert int(overlap.sum()) > 3
    # ... yet, raised, it never touches it (the same sweep lowered is the pull above).
    assert not bool(r.contact.any())
    torch.testing.assert_close(r.toy[0], TOY.expand_as(r.toy[0]), rtol=0, atol=1e-12)


# -- batching, determinism, arguments ----------------------------------------------------------


@pytest.fixture(scope="module")
def six(pull, behind, raised_sweep):
    """Six different trajectories (T = 201) and toy starts."""
    traj, _ = pull
    q = torch.cat([traj, behind[1][None], raised_sweep[None]])
    toys = torch.tensor(
        [[0.43, -0.10], [0.43, -0.12], [0.40, -0.10], [0.43, -0.10], [0.44, -0.09], [0.43, -0.10]], dtype=F64
    )
    return q, toys


def test_batched_rollout_equals_each_sample_alone(table, dmp, six):
    q, toys = six
    together = table.rollout(q, dmp.dt, toy_start=toys)
    for b in range(q.shape[0]):
        alone = table.rollout(q[b : b + 1], dmp.dt, toy_start=toys[b : b + 1])
        torch.testing.assert_close(together.toy[b], alone.toy[0], rtol=0, atol=1e-9, msg=f"sample {b}")
        assert torch.equal(together.contact[b], alone.contact[0])


def test_scenes_of_a_batch_do_not_interact(table, dmp, pull):
    """The same pull, six toy starts: each scene equals its run alone (same sub-steps)."""
    traj, _ = pull
    toys = torch.tensor(
        [[0.43, -0.10], [0.43, -0.12], [0.44, -0.09], [0.42, -0.08], [0.45, -0.14], [0.43, -0.05]], dtype=F64
    )
    together = table.rollout(traj[:1].expand(6, -1, -1), dmp.dt, toy_start=toys)
    assert bool(together.touched.all())
    for b in range(6):
        alone = table.rollout(traj[:1], dmp.dt, toy_start=toys[b : b + 1])
        torch.testing.assert_close(together.toy[b], alone.toy[0], rtol=0, atol=1e-9, msg=f"sample {b}")
        assert torch.equal(together.contact[b], alone.contact[0])


def test_rollout_is_deterministic(table, dmp, six):
    q, toys = six
    a = table.rollout(q, dmp.dt, toy_start=toys)
    b = table.rollout(q, dmp.dt, toy_start=toys)
    assert torch.equal(a.toy, b.toy) and torch.equal(a.contact, b.contact)
    assert torch.equal(a.rake, b.rake) and torch.equal(a.head_height, b.head_height)


def test_toy_start_places_the_toy(table, pull):
    traj, default = pull
    # In front of posture 4's head: the pull that missed the toy now drags it.
    pose = table.rake_pose(_posture(4))[0]
    start = torch.tensor([[float(pose[0]) - 0.05, float(pose[1])]], dtype=F64)
    r = table.rollout(traj[3:4], 0.01, toy_start=start)
    torch.testing.assert_close(r.toy[0, 0], start[0])
    assert bool(r.touched[0]) and not bool(default.touched[3])
    assert float(start[0, 0] - r.toy[0, -1, 0]) > 0.03


def test_bad_input_is_refused(table, pull):
    traj, _ = pull
    with pytest.raises(ValueError):
        table.rollout(traj[..., :6], 0.01)
    with pytest.raises(ValueError):
        table.rollout(traj[0], 0.01)  # (T, 7): no batch dimension
    for dt in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError):
            table.rollout(traj, dt)
    with pytest.raises(ValueError):
        TableConfig(toy_radius=-1)
    with pytest.raises(ValueError):
        TableConfig(contact_height=0)


def _every_step(table, q, dt, toy0):
    """One scene stepped at every control step through pymunk's public API: the reference
    for the rollout, which skips the steps that cannot touch the toy and steps chipmunk
    through pymunk's private cffi layer."""
    import numpy as np
    import pymunk

    state = table.rake_state(q[None])
    pose = state.pose[0].double().numpy()
    pose[:, 2] = np.unwrap(pose[:, 2])
    reach = state.handle_reach[0].double().numpy()
    low = state.head_height[0].numpy() < table.config.contact_height
    substeps = sweep.substeps(table.config, pose[None], reach[None], dt)[0]
    path, touched = [tuple(toy0)], [False]
    world = table._world()
    world.reset(pose[0], np.asarray(toy0))
    space, rake, toy, head, handle, contacts = world.space, world.rake, world.toy, world.head, world.handle, world.contacts
    for t in range(len(pose) - 1):
        head.filter = pymunk.ShapeFilter() if low[t] else pymunk.ShapeFilter(mask=0)
        handle.unsafe_set_endpoints((-float(reach[t]), 0.0), (0.0, 0.0))
        handle.filter = pymunk.ShapeFilter() if reach[t] > 0 else pymunk.ShapeFilter(mask=0)
        rake.position, rake.angle = tuple(pose[t, :2]), float(pose[t, 2])
        rake.velocity = tuple((pose[t + 1, :2] - pose[t, :2]) / dt)
        rake.angular_velocity = float(pose[t + 1, 2] - pose[t, 2]) / dt
        seen = contacts[0] > 0
        for _ in range(int(substeps[t])):
            space.step(dt / int(substeps[t]))
            seen |= contacts[0] > 0
        path.append(tuple(toy.position))
        touched.append(seen)
    return torch.tensor(path, dtype=F64), torch.tensor(touched)


def test_skipped_steps_and_chipmunk_layer_change_nothing(table, dmp, six, pull, behind):
    """Against every step simulated through pymunk's public API: the same paths and contacts."""
    q6, toys = six
    moves = [(q6[b], toys[b]) for b in range(len(q6))] + [(q, TOY) for q in pull[0]] + [(behind[1], TOY)]
    touched = skipped = 0
    for b, (q, toy0) in enumerate(moves):
        r = table.rollout(q[None], dmp.dt, toy_start=toy0[None])
        path, contact = _every_step(table, r.q[0], dmp.dt, toy0.tolist())
        torch.testing.assert_close(r.toy[0], path, rtol=0, atol=1e-6, msg=f"movement {b}")
        assert torch.equal(r.contact[0], contact), f"movement {b}"
        assert bool((r.substeps[0][contact] > 0).all()), f"movement {b}: a step with contact was not simulated"
        touched += bool(contact.any())
        skipped += int((r.substeps[0, 1:] == 0).sum())
    assert touched >= 4  # most of these movements push the toy
    assert skipped > 0


def test_a_scene_does_not_remember_the_scenes_before_it(arm, dmp, six, pull, behind):
    """Bit for bit the same outcome whatever was simulated before in the same thread: after
    none, one, ... five other scenes with contacts in the thread's one space.  (The space
    also renumbers its shapes between scenes, as a new space would number them; no scene
    found so far comes out differently without that, so this test does not cover it.)"""
    q6, toys = six
    first = Table(arm).rollout(q6, dmp.dt, toy_start=toys)
    assert bool(first.touched.any())
    moves = [(q6[b : b + 1], toys[b : b + 1]) for b in range(len(q6))] + [(q[None], None) for q in pull[0]] + [(behind[1][None], None)]
    others = [(q, toy) for q, toy in moves if bool(Table(arm).rollout(q, dmp.dt, toy_start=toy).touched.all())]
    assert len(others) >= 5
    for k in range(6):
        table = Table(arm)
        for q, toy in others[:k]:
            table.rollout(q, dmp.dt, toy_start=toy)
        again = table.rollout(q6, dmp.dt, toy_start=toys)
        assert torch.equal(first.toy, again.toy) and torch.equal(first.contact, again.contact), f"after {k} scenes"


def test_a_timer_is_called_around_each_stage_of_a_rollout(arm, dmp, six):
    """What ``imagery bench`` times a rollout's parts by: the table's timer around each of
    STAGES, in order, once per rollout; the outcome is the untimed one, bit for bit."""
    from contextlib import contextmanager

    from imagery.world.table import STAGES

    q6, toys = six
    plain = Table(arm).rollout(q6, dmp.dt, toy_start=toys)
    assert bool(plain.touched.any())
    calls = []

    @contextmanager
    def timer(stage):
        calls.append(("enter", stage))
        yield
        calls.append(("leave", stage))

    table = Table(arm)
    table.timer = timer
    timed = table.rollout(q6, dmp.dt, toy_start=toys)
    assert calls == [(side, stage) for stage in STAGES for side in ("enter", "leave")]
    for name in ("toy", "contact", "substeps", "rake", "q"):
        assert torch.equal(getattr(timed, name), getattr(plain, name)), name
    assert Table(arm).timer is None  # set on one table only


@pytest.fixture(scope="module")
def shipped_movements():
    """age -> (the DMPs, planned and executed trajectories) of every skill of the shipped
    infant, performed as learnt from every posture."""
    out = {}
    for age in AGES:
        infant = Infant.load(shipped.path(age))
        playground = infant.playground
        dmps = torch.tensor([s.dmp for s in infant.skills]).repeat_interleave(len(POSTURES))
        start = playground.posture(torch.tensor(sorted(POSTURES)).repeat(len(infant.skills)))
        planned = playground.arm.clamp(playground.trajectories(infant.theta[dmps], start))
        out[age] = dmps, planned, playground.perform(infant.theta[dmps], start).rollout.q
    return out


def _largest_step(q: torch.Tensor) -> torch.Tensor:
    """(B,) the largest change of any joint between two steps of trajectories ``q`` (B, T, 7)."""
    return (q[:, 1:] - q[:, :-1]).abs().amax(-1).amax(-1)


def test_no_planned_movement_moves_a_joint_faster_than_20_rad_s(shipped_movements):
    """The DMPs' own movements: the shipped infants' largest step is 0.11 rad in 10 ms."""
    for age, (_, planned, _) in shipped_movements.items():
        assert float(_largest_step(planned).max()) <= 0.2, f"{age} months"


def test_a_sliding_arm_never_jumps(shipped_movements):
    """No joint of the executed arm moves more than 0.2 rad in one 10 ms step either (the slide's
    soft minimum: aimed at the hard minimum of the rake's parts, the arm jumped)."""
    for age, (dmps, _, executed) in shipped_movements.items():
        jump = _largest_step(executed)
        assert float(jump.max()) <= 0.2, f"{age} months: DMP {int(dmps[jump.argmax()])} jumps {float(jump.max()):.2f} rad in one step"
