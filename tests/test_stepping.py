"""The compiled physics (``imagery/world/_stepping.c``) against the reference in numpy and
Python (:meth:`imagery.world.Table._simulate_reference`): the same paths, contacts and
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


def _batch(table, q, toy, dt):
    """The arguments the compiled physics takes for the batch ``q`` (B, T, 7) with the toys at
    ``toy`` (B, 2), outputs cleared."""
    r = table.rollout(q, dt)
    state = table.rake_state(r.q)
    pose = state.pose.double().numpy().copy()
    pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
    reach = state.handle_reach.double().numpy()
    low = state.head_height.numpy() < table.config.contact_height
    n, steps = pose.shape[:2]
    toy0 = toy.numpy().copy()
    inputs = [toy0, pose, low, reach, table._substeps(pose, reach, dt), np.cos(pose[..., 2]), np.sin(pose[..., 2])]
    toy = np.repeat(toy0[:, None], steps, axis=1)
    return inputs, [toy, np.zeros((n, steps), dtype=bool), np.zeros((n, steps), dtype=np.int64)]


@compiled
def test_bad_arguments_are_refused(exploration):
    pg, q, toy = exploration
    table = Table(pg.arm, pg.table.config)
    inputs, outputs = _batch(table, q[:12], toy[:12], pg.dmp.dt)
    world = table._world()
    filters = physics._FILTERS[True], physics._FILTERS[False]
    geometry = (0.1, 0.03, 0.01, 0.008, 1e-4)
    scenes = []

    def reset(b):
        scenes.append(b)
        world.reset(inputs[1][b, 0], inputs[0][b])

    def call(inputs=inputs, outputs=outputs, dt=pg.dmp.dt, addresses=world.addresses, reset=reset, geometry=geometry):
        physics._stepping.simulate(addresses, *filters, world.contacts, reset, geometry, dt, *inputs, *outputs)

    call()  # well-formed: runs, and resets the world for each scene it builds
    assert len(scenes) >= 3 and scenes == sorted(set(scenes))
    toy0, pose, low, reach, substeps, cos, sin = inputs
    with pytest.raises(ValueError, match="substeps"):
        call(inputs=inputs[:4] + [substeps.astype(np.float64)] + inputs[5:])  # int64 expected
    with pytest.raises(ValueError, match="reach"):
        call(inputs=inputs[:3] + [reach[:, :-1].copy()] + inputs[4:])  # one step short
    with pytest.raises(ValueError, match="toy_out"):
        call(outputs=[outputs[0].astype(np.float32)] + outputs[1:])
    with pytest.raises(ValueError, match="contiguous"):
        call(inputs=inputs[:1] + [pose[:, ::-1]] + inputs[2:])
    with pytest.raises(ValueError, match="toy0 .B, 2. and pose"):
        call(inputs=[toy0[:-1]] + inputs[1:])  # a toy fewer than scenes
    with pytest.raises(ValueError, match="dt"):
        call(dt=float("nan"))
    with pytest.raises(ValueError, match="geometry"):
        call(geometry=geometry[:4] + (float("nan"),))
    with pytest.raises(ValueError, match="null"):
        call(addresses=(0,) + world.addresses[1:])
    with pytest.raises(TypeError, match="reset"):
        call(reset=None)
    zero = substeps.copy()
    zero[1, 5] = 0
    with pytest.raises(ValueError, match="at least 1"):
        call(inputs=inputs[:4] + [zero] + inputs[5:])
    with pytest.raises(TypeError):
        physics._stepping.simulate(world.addresses)
    read_only = outputs[0].copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        call(outputs=[read_only] + outputs[1:])

    def failing(b):
        raise RuntimeError(f"no scene {b}")

    with pytest.raises(RuntimeError, match="no scene"):  # an error in reset stops the batch and surfaces
        call(reset=failing)
