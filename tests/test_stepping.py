"""The compiled stepping loop (``imagery/world/_stepping.c``) against the reference loop in
Python (:meth:`imagery.world.Table._simulate_scene`): the same paths, contacts and
sub-steps bit for bit, on scenes that push, turn, miss and pass over the toy; and bad
arguments refused, not read out of bounds."""

import os

import numpy as np
import pytest
import torch

from imagery.world import Table, physics

compiled = pytest.mark.skipif(
    not physics.COMPILED and not os.environ.get("IMAGERY_REQUIRE_COMPILED"),
    reason="the package was installed without its compiled stepping loop (no C compiler): the reference loop runs",
)


def test_the_compiled_loop_is_built_where_required():
    """CI sets IMAGERY_REQUIRE_COMPILED: there the extension must have been built and its
    structs must match pymunk's cffi declarations (else the reference loop runs, slower)."""
    if not os.environ.get("IMAGERY_REQUIRE_COMPILED"):
        pytest.skip("IMAGERY_REQUIRE_COMPILED is not set")
    assert physics._stepping is not None, "imagery.world._stepping was not built"
    assert physics.COMPILED, "the compiled loop's struct layout differs from pymunk's"


@pytest.fixture(scope="module")
def exploration():
    """60 exploration-sized movements around smart moves from all four postures, with the
    toy at three places: most of them touch the toy, some push it far, some miss."""
    from imagery.development import smart_moves
    from imagery.motor import sample
    from imagery.playground import N_BASIS, N_JOINTS, shared_playground

    pg = shared_playground()
    generator = torch.Generator().manual_seed(7)
    means = smart_moves(pg.dmp, 3, 0.4, 1.0, generator)
    covariance = torch.cat([torch.full((N_JOINTS,), 0.3**2), torch.full((N_JOINTS * N_BASIS,), 100.0**2)])
    theta = torch.cat([sample(mean, covariance, 20, generator) for mean in means])
    starts = pg.posture(torch.arange(1, 5).repeat(15))
    toy = torch.tensor(pg.table.config.toy_start, dtype=torch.float64) + torch.tensor([[0.0, 0.0], [0.02, -0.01], [-0.01, 0.02]], dtype=torch.float64).repeat(20, 1)
    return pg, pg.trajectories(theta, starts), toy


@compiled
def test_the_compiled_loop_steps_as_the_reference_loop(exploration, monkeypatch):
    pg, q, toy = exploration
    fast = pg.table.rollout(q, pg.dmp.dt, toy_start=toy)
    monkeypatch.setattr(physics, "_LOOP", None)
    reference = Table(pg.arm, pg.table.config).rollout(q, pg.dmp.dt, toy_start=toy)
    assert int(reference.touched.sum()) >= 20 and not bool(reference.touched.all())
    moved = (reference.displacement.norm(dim=1) > 0.01).sum()
    assert moved >= 5, "the movements should push the toy"
    for name in ("toy", "contact", "substeps", "rake", "q"):
        assert torch.equal(getattr(fast, name), getattr(reference, name)), name


def _one_scene(table, q, dt):
    """The arguments the compiled loop takes for the first scene of ``q`` (1, T, 7)."""
    r = table.rollout(q, dt)
    state = table.rake_state(r.q)
    pose = state.pose.double().numpy().copy()
    pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
    reach = state.handle_reach.double().numpy()
    low = state.head_height.numpy() < table.config.contact_height
    margins = physics._touch_margins(pose, reach, table.config.toy_radius)
    cos, sin = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    scene = physics._SceneData(pose, low, reach, table._substeps(pose, reach, dt), *margins, np.diff(pose, axis=1) / dt, cos, sin).row(0)
    steps = pose.shape[1]
    outputs = np.zeros((steps, 2)), np.zeros(steps, dtype=bool), np.zeros(steps, dtype=np.int64)
    return scene, np.ones(steps - 1, dtype=bool), outputs


@compiled
def test_bad_arguments_are_refused(exploration):
    pg, q, _ = exploration
    table = Table(pg.arm, pg.table.config)
    scene, near, (toy_out, contact_out, simulated_out) = _one_scene(table, q[:1], pg.dmp.dt)
    world = table._scene(scene.pose[0], np.array(table.config.toy_start))
    filters = physics._FILTERS[True], physics._FILTERS[False]

    def call(arrays=scene.arrays(), near=near, toy_out=toy_out, dt=pg.dmp.dt, addresses=world.addresses):
        physics._stepping.simulate(addresses, *filters, world.contacts, *arrays, near, toy_out, contact_out, simulated_out, 0.43, -0.1, dt, 0.1)

    call()  # well-formed: runs
    arrays = list(scene.arrays())
    with pytest.raises(ValueError, match="substeps"):
        call(arrays=arrays[:3] + [arrays[3].astype(np.float64)] + arrays[4:])  # int64 expected
    with pytest.raises(ValueError, match="reach"):
        call(arrays=arrays[:2] + [arrays[2][:-1]] + arrays[3:])  # one step short
    with pytest.raises(ValueError, match="toy_out"):
        call(toy_out=toy_out.astype(np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        call(arrays=[arrays[0][::-1]] + arrays[1:])
    with pytest.raises((ValueError, TypeError)):
        call(toy_out=np.zeros_like(toy_out)[None].repeat(2, 0))  # more rows than the scene's steps
    with pytest.raises(ValueError, match="dt"):
        call(dt=float("nan"))
    with pytest.raises(ValueError, match="null"):
        call(addresses=(0,) + world.addresses[1:])
    zero = arrays[3].copy()
    zero[5] = 0
    with pytest.raises(ValueError, match="at least 1"):
        call(arrays=arrays[:3] + [zero] + arrays[4:])
    with pytest.raises(TypeError):
        physics._stepping.simulate(world.addresses)
    read_only = toy_out.copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        call(toy_out=read_only)
