"""The six intrinsically motivated events: classification of displacements, and each
event triggered by real rake-toy contact on the table."""

import math

import pytest
import torch

from imagery.body import RAKE
from imagery.events import EVENTS, SECTOR_CENTRES, EventConfig, classify, detect
from imagery.world import POSTURES, place_rake

F64 = torch.float64
# Sector centres in degrees, counter-clockwise from "away" (+u), +v = the robot's left.
CENTRES_DEG = {"pull": 180, "towards-left": 120, "away-left": 60, "push": 0, "away-right": -60, "towards-right": -120}


def _direction(degrees, length=0.05):
    a = math.radians(degrees)
    return torch.tensor([length * math.cos(a), length * math.sin(a)], dtype=F64)


@pytest.mark.parametrize("offset", [0.0, -29.0, 29.0])
def test_classify_each_sector(offset):
    displacement = torch.stack([_direction(CENTRES_DEG[name] + offset) for name in EVENTS])
    touched = torch.ones(len(EVENTS), dtype=torch.bool)
    assert classify(displacement, touched).tolist() == list(range(len(EVENTS)))


def test_classify_batches_over_leading_shapes():
    displacement = torch.stack([_direction(CENTRES_DEG[name]) for name in EVENTS]).reshape(2, 3, 2)
    events = classify(displacement, torch.ones(2, 3, dtype=torch.bool))
    assert events.shape == (2, 3) and events.flatten().tolist() == list(range(6))


def test_classify_needs_a_large_enough_displacement_and_a_touch():
    config = EventConfig()
    small = _direction(180.0, 0.5 * config.min_displacement)
    just = _direction(180.0, 1.001 * config.min_displacement)
    big = _direction(180.0)
    displacement = torch.stack([small, just, big, big, torch.zeros(2, dtype=F64)])
    touched = torch.tensor([True, True, True, False, True])
    assert classify(displacement, touched, config).tolist() == [-1, 0, 0, -1, -1]
    # The threshold is the config's.
    assert classify(just[None], touched[:1], EventConfig(min_displacement=2 * config.min_displacement)).tolist() == [-1]


# -- events from real contact -------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweeps(arm, table, dmp):
    """Six head sweeps of ~10 cm, one along each sector centre, and a toy in each one's way.

    The head bar lies across the forward direction: the pull and the push drive the toy
    with its flat side (the pull's toy 5 cm left of the handle, in the pocket, since the
    low handle collides too); the four diagonal sectors with its end (the left end for
    the left sectors, the right end for the right ones), the toy placed just ahead of
    that end along the end's actual path.
    """
    q1 = torch.tensor(POSTURES[1], dtype=F64)
    centre = torch.tensor([0.40, -0.12], dtype=F64)
    directions = torch.stack([_direction(math.degrees(a), 1.0) for a in SECTOR_CENTRES])
    targets = torch.cat([centre - 0.05 * directions, centre + 0.05 * directions])
    q = place_rake(targets, q1.expand(12, 1, 7).clone(), arm, anchor=q1.expand(12, 7), iterations=300)
    traj = dmp.rollout(q[:6], q[6:], torch.zeros(6, 7, 4, dtype=F64))
    pose, _ = table.rake_pose(traj)
    across = torch.stack([-torch.sin(pose[..., 2]), torch.cos(pose[..., 2])], -1)
    gap = RAKE.head_radius + table.config.toy_radius + 0.003
    toys = []
    for b, name in enumerate(EVENTS):
        pusher = pose[b, :, :2]
        if name == "pull":
            pusher = pusher + 0.05 * across[b]
        elif name != "push":
            side = 1.0 if "left" in name else -1.0
            pusher = pusher + side * (RAKE.head_width / 2) * across[b]
        path = pusher[-1] - pusher[0]
        toys.append(pusher[0] + gap * path / path.norm())
    toys = torch.stack(toys)
    return traj, toys, table.rollout(traj, dmp.dt, toy_start=toys)


def test_sweeps_move_the_head_along_each_sector(sweeps):
    _, _, r = sweeps
    travel = r.rake[:, -1, :2] - r.rake[:, 0, :2]
    assert bool((travel.norm(dim=-1) > 0.08).all())
    angle = torch.rad2deg(torch.atan2(travel[:, 1], travel[:, 0]))
    centres = torch.tensor([CENTRES_DEG[name] for name in EVENTS], dtype=F64)
    gap = torch.remainder(angle - centres + 180, 360) - 180
    assert bool((gap.abs() < 20).all()), gap
    assert bool((r.head_height < r.head_height.new_tensor(0.03)).all()), "the head must stay low"


def test_real_contact_triggers_each_of_the_six_events(sweeps):
    _, toys, r = sweeps
    assert bool(r.touched.all())
    torch.testing.assert_close(r.toy[:, 0], toys)
    moved = r.displacement.norm(dim=-1)
    assert bool((moved > 1.5 * EventConfig().min_displacement).all()), moved
    assert detect(r).tolist() == list(range(len(EVENTS))), dict(zip(EVENTS, detect(r).tolist()))


def test_untouched_toy_gives_no_event(table, dmp, sweeps):
    traj, toys, _ = sweeps
    # The same sweeps with every toy 40 cm to the robot's right of where it was hit.
    far = toys + torch.tensor([0.0, -0.40], dtype=F64)
    r = table.rollout(traj, dmp.dt, toy_start=far)
    assert not bool(r.touched.any())
    assert detect(r).tolist() == [-1] * len(EVENTS)
