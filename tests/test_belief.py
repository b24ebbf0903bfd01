"""What the camera tells of the toy: where it locates it, and when it could vouch for a retrieval.

The model's rewards read the toy in hand (a real move) and the toy's located centre (an imagined
one, :func:`imagery.tasks.located_retrieved`); :func:`imagery.tasks.seen_retrieved`, which no
reward reads, says when the camera could vouch for a retrieval (within
:data:`imagery.vision.LOCALISATION_ERROR` of where it locates the toy, every place is within reach).
"""

from dataclasses import replace

import pytest
import torch

from imagery.tasks import located_retrieved, retrieved, seen_retrieved
from imagery.vision import LOCALISATION_ERROR


#: Toys at the centres of PC cells (the camera locates them there exactly, by symmetry): one
#: inside reach by 1.05 cm, one by 2.78 cm, both within the view, away from its edges.
CELL_CENTRES = torch.tensor([[0.36, 0.0], [0.36, -0.16]])


@pytest.mark.parametrize("error, believed", [(0.0, [True, True]), (0.022, [False, True]), (0.03, [False, False])])
def test_a_toy_is_believed_retrieved_only_inside_reach_by_more_than_the_error(playground, error, believed):
    """The bound is the error given: a toy seen inside reach by less than it is not believed
    retrieved; one inside by more is."""
    camera, table = playground.camera, playground.table.config
    seen = camera.see(playground.posture(4).expand(2, 7), CELL_CENTRES)
    assert torch.allclose(camera.locate_toy(seen), CELL_CENTRES, atol=1e-5)
    assert retrieved(CELL_CENTRES, table).tolist() == [True, True]
    assert seen_retrieved(seen, camera, table, error).tolist() == believed


def test_a_toy_well_inside_reach_is_believed_retrieved_wherever_it_lies(playground):
    """Inside reach by more than twice the error (the located toy may be the error nearer the edge),
    a toy is believed retrieved wherever it lies in view, away from the view's edges (within half a
    cell and the error of one, it may be cut by it: the last test): that arc, every degree."""
    camera, table = playground.camera, playground.table.config
    error = LOCALISATION_ERROR
    angles = torch.linspace(-1.25, 0.5, 101, dtype=torch.float64)  # v from -0.45 to 0.05 m
    distance = table.reach_radius - 2 * error - 1e-3
    cu, cv = table.reach_centre
    toys = torch.stack([cu + distance * angles.cos(), cv + distance * angles.sin()], -1).float()
    seen = camera.see(playground.posture(4).expand(len(toys), 7), toys)
    assert seen_retrieved(seen, camera, table).all()


def test_the_located_toy_is_within_the_error_wherever_it_lies_wholly_in_view(playground):
    """The reason for LOCALISATION_ERROR's value: a sweep every 5 mm of the view."""
    camera, r = playground.camera, playground.table.config.toy_radius
    u0, u1, v0, v1 = camera.config.view
    u, v = torch.arange(u0 + r, u1 - r, 0.005), torch.arange(v0 + r, v1 - r, 0.005)
    toys = torch.stack(torch.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)
    q = playground.posture(4).expand(2048, 7)
    error = torch.cat([
        (camera.locate_toy(camera.see(q[: len(t)], t)) - t).norm(dim=-1) for t in toys.split(2048)
    ])
    assert float(error.max()) <= LOCALISATION_ERROR
    # The bound is tight, not a licence: the worst error is most of it.
    assert float(error.max()) > 0.6 * LOCALISATION_ERROR


def test_a_toy_cut_by_the_edge_of_the_view_may_be_beyond_it(playground):
    """A toy pushed partly off the view's left edge, just out of reach, looks within reach by its
    located centre (it lies in the border cells), but it may be beyond the edge: not believed.
    A toy cut by the near edge (beside the body) is within reach wherever beyond it, and believed."""
    camera, table = playground.camera, playground.table.config
    q = playground.posture(4)[None]
    off_left = torch.tensor([[0.30, 0.14]])
    assert retrieved(off_left, table).tolist() == [False]
    seen = camera.see(q, off_left)
    located = camera.locate_toy(seen)
    assert retrieved(located, replace(table, reach_radius=table.reach_radius - LOCALISATION_ERROR)).tolist() == [True]
    assert seen_retrieved(seen, camera, table).tolist() == [False]
    off_near = torch.tensor([[-0.01, -0.12]])
    assert retrieved(off_near, table).tolist() == [True]
    assert seen_retrieved(camera.see(q, off_near), camera, table).tolist() == [True]
    # Out of view altogether: nothing is seen, nothing believed.
    assert seen_retrieved(camera.see(q, torch.tensor([[0.2, 0.3]])), camera, table).tolist() == [False]


def test_a_located_toy_is_judged_by_its_centre_without_the_cameras_certainty(playground):
    """located_retrieved (the reward of an imagined move) reads the located centre:
    the toy inside reach by 1.05 cm, which the camera does not vouch for, counts; so does a toy cut
    by the view's edge just out of reach (it claims no certainty); a toy out of reach, or unseen, does not."""
    camera, table = playground.camera, playground.table.config
    q = playground.posture(4)[None]
    seen = camera.see(q.expand(2, 7), CELL_CENTRES)
    assert located_retrieved(seen, camera, table).tolist() == [True, True]
    assert seen_retrieved(seen, camera, table).tolist() == [False, True]
    edge = camera.see(q, torch.tensor([[0.30, 0.14]]))
    assert located_retrieved(edge, camera, table).tolist() == [True] and seen_retrieved(edge, camera, table).tolist() == [False]
    out_of_reach = torch.tensor([[0.44, 0.0]])  # a cell centre, 6.6 cm outside reach
    assert located_retrieved(camera.see(q, out_of_reach), camera, table).tolist() == [False]
    assert located_retrieved(camera.see(q, torch.tensor([[0.2, 0.3]])), camera, table).tolist() == [False]
