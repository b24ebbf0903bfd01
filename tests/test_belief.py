"""What the infant believes: the camera never reports a retrieval that the table does not have.

The reward of stage B is judged from what the infant sees (:func:`imagery.tasks.seen_retrieved`),
its success on the physics (:func:`imagery.tasks.retrieved`).  A toy that only looks within reach
teaches C4 to value a movement that retrieves nothing (issue 21: a hook learnt as rewarded).
"""

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import pytest
import torch

from imagery import Infant
from imagery.config import AGES
from imagery.experiment.designs import train_and_test
from imagery.sequencing import CHILDREN, TEST_POSTURES
from imagery.tasks import located_retrieved, reach_gap, retrieved, seen_retrieved
from imagery.vision import Camera, CameraConfig
from imagery.workers import worker_context

#: 20 infants of every age, developed at the default config (what an experiment does).
INFANTS = [(list(AGES)[i % len(AGES)], 100 + i) for i in range(20)]


def _end_states_of(infants: list[tuple[int, int]]) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """stage -> (toys, seen) of every end state of stage A and stage B of ``infants``,
    recorded from the playground they share while they develop, and what the camera sees there."""
    torch.set_num_threads(1)  # one worker a core
    playground = Infant(*infants[0]).playground
    recorded = {"A": [], "B": []}
    stage = ["A"]
    perform = playground.perform

    def recording(theta, start, toy=None):
        outcome = perform(theta, start, toy)
        recorded[stage[0]].append((outcome.q_end, outcome.toy_end))
        return outcome

    playground.perform = recording
    try:
        for age, seed in infants:
            playground.forget_end_states()  # stage B remembers movements: each infant makes its own
            stage[0] = "A"
            infant = Infant(age, seed)
            assert infant.playground is playground
            infant.develop()
            stage[0] = "B"
            for child in CHILDREN:
                for posture in TEST_POSTURES:
                    train_and_test(infant.copy(), child, posture, 10, 10)
    finally:
        del playground.perform  # the class's method again
    states = {}
    for name, parts in recorded.items():
        q, toy = (torch.cat(x) for x in zip(*parts))
        # Rendered in small batches of similar arms (the renderer draws the block where any arm of
        # the batch is): 3 times faster than in the order they came, and the same pixels.
        order = torch.argsort(q[:, 0])
        q, toy = q[order], toy[order]
        states[name] = (toy, torch.cat([playground.camera.see(q[i : i + 64], toy[i : i + 64]) for i in range(0, len(q), 64)]))
    return states


@pytest.fixture(scope="module")
def end_states():
    """Every end state of stage A (exploration, PI^BB, competence) and of stage B (training and
    tests of both children at postures 1 and 4, 10 trials each) of :data:`INFANTS`, by stage:
    (retrieved on the table, seen retrieved, the toy).  Two workers, half the infants each."""
    with ProcessPoolExecutor(max_workers=2, mp_context=worker_context()) as pool:
        halves = list(pool.map(_end_states_of, [INFANTS[0::2], INFANTS[1::2]]))
    playground = Infant(*INFANTS[0]).playground
    states = {}
    for name in ("A", "B"):
        toy, seen = (torch.cat(x) for x in zip(*(half[name] for half in halves)))
        states[name] = (retrieved(toy, playground.table.config), seen_retrieved(seen, playground.camera, playground.table.config), toy)
    return states


@pytest.mark.parametrize("stage", ["A", "B"])
def test_no_end_state_of_twenty_infants_is_seen_retrieved_unless_retrieved(end_states, stage):
    real, believed, toy = end_states[stage]
    false = believed & ~real
    assert not bool(false.any()), (
        f"stage {stage}: {int(false.sum())} of {len(real)} end states look retrieved and are not, "
        f"e.g. the toy at {toy[false][0].tolist()}")
    # Not by never believing: a toy well within reach (by more than twice the camera's error, so
    # that where the camera locates it is within reach by more than its error) and away from the
    # view's edges is seen retrieved.  A toy retrieved by less is not, and there may be many
    # such; nor, rightly, is one located within half a cell and the error of an
    # edge, which Camera.toy_region widens to beyond that edge (it may be mostly out of view):
    # stage B's two such toys lay 6.7 and 7.9 cm to the left, 4 to 5 cm from the edge.  Measured:
    # every one of the others is seen retrieved (5,021 in stage A, 23 in stage B); the floor
    # leaves room for another CPU's kernels.
    camera = CameraConfig()
    table = Infant(*INFANTS[0]).playground.table.config
    u0, u1, v0, v1 = camera.view
    margin = torch.tensor([(u1 - u0) / camera.grid, (v1 - v0) / camera.grid]) / 2 + 2 * camera.localisation_error
    inside = ((toy >= torch.tensor([u0, v0]) + margin) & (toy <= torch.tensor([u1, v1]) - margin)).all(-1)
    deep = real & inside & (reach_gap(toy, table) < -2 * camera.localisation_error)
    missed = deep & ~believed
    assert int(deep.sum()) >= 10, f"stage {stage}: only {int(deep.sum())} end states well within reach"
    assert float(believed[deep].float().mean()) > 0.95, (
        f"stage {stage}: {int(missed.sum())} of {int(deep.sum())} toys well within reach not seen retrieved, e.g. at {toy[missed][:3].tolist()}")


#: Toys at the centres of PC cells (the camera locates them there exactly, by symmetry): one
#: inside reach by 1.05 cm, one by 2.78 cm, both within the view, away from its edges.
CELL_CENTRES = torch.tensor([[0.36, 0.0], [0.36, -0.16]])


@pytest.mark.parametrize("error, believed", [(0.0, [True, True]), (0.022, [False, True]), (0.03, [False, False])])
def test_a_toy_is_believed_retrieved_only_inside_reach_by_more_than_the_error(playground, error, believed):
    """The bound is what the config says: a toy seen inside reach by less than
    CameraConfig.localisation_error is not believed retrieved; one inside by more is."""
    table = playground.table.config
    camera = Camera(playground.arm, replace(playground.camera.config, localisation_error=error), table)
    seen = camera.see(playground.posture(4).expand(2, 7), CELL_CENTRES)
    assert torch.allclose(camera.locate_toy(seen), CELL_CENTRES, atol=1e-5)
    assert retrieved(CELL_CENTRES, table).tolist() == [True, True]
    assert seen_retrieved(seen, camera, table).tolist() == believed


def test_a_toy_well_inside_reach_is_believed_retrieved_wherever_it_lies(playground):
    """Inside reach by more than twice the error (the located toy may be the error nearer the edge),
    a toy is believed retrieved wherever it lies in view, away from the view's edges (within half a
    cell and the error of one, it may be cut by it: the last test): that arc, every degree."""
    camera, table = playground.camera, playground.table.config
    error = camera.config.localisation_error
    angles = torch.linspace(-1.25, 0.5, 101, dtype=torch.float64)  # v from -0.45 to 0.05 m
    distance = table.reach_radius - 2 * error - 1e-3
    cu, cv = table.reach_centre
    toys = torch.stack([cu + distance * angles.cos(), cv + distance * angles.sin()], -1).float()
    seen = camera.see(playground.posture(4).expand(len(toys), 7), toys)
    assert seen_retrieved(seen, camera, table).all()


def test_the_located_toy_is_within_the_error_wherever_it_lies_wholly_in_view(playground):
    """The reason for CameraConfig.localisation_error's value: a sweep every 5 mm of the view."""
    camera, r = playground.camera, playground.table.config.toy_radius
    u0, u1, v0, v1 = camera.config.view
    u, v = torch.arange(u0 + r, u1 - r, 0.005), torch.arange(v0 + r, v1 - r, 0.005)
    toys = torch.stack(torch.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)
    q = playground.posture(4).expand(2048, 7)
    error = torch.cat([
        (camera.locate_toy(camera.see(q[: len(t)], t)) - t).norm(dim=-1) for t in toys.split(2048)
    ])
    assert float(error.max()) <= camera.config.localisation_error
    # The bound is tight, not a licence: the worst error is most of it.
    assert float(error.max()) > 0.6 * camera.config.localisation_error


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
    assert retrieved(located, replace(table, reach_radius=table.reach_radius - camera.config.localisation_error)).tolist() == [True]
    assert seen_retrieved(seen, camera, table).tolist() == [False]
    off_near = torch.tensor([[-0.01, -0.12]])
    assert retrieved(off_near, table).tolist() == [True]
    assert seen_retrieved(camera.see(q, off_near), camera, table).tolist() == [True]
    # Out of view altogether: nothing is seen, nothing believed.
    assert seen_retrieved(camera.see(q, torch.tensor([[0.2, 0.3]])), camera, table).tolist() == [False]


def test_a_located_toy_is_judged_by_its_centre_without_the_cameras_certainty(playground):
    """located_retrieved (the alternative reward of an imagined move) reads the located centre:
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


def test_localisation_error_is_validated():
    with pytest.raises(ValueError, match="localisation_error"):
        CameraConfig(localisation_error=-0.01)
    with pytest.raises(ValueError, match="localisation_error"):
        CameraConfig(localisation_error=float("nan"))
