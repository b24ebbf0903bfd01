"""The compiled physics (``imagery/world/_stepping.c``) against the reference in numpy and
Python (:meth:`imagery.world.Table._simulate_reference`): the same paths, contacts and
sub-steps bit for bit, on scenes that push, turn, miss and pass over the toy; and bad
arguments refused, not read out of bounds."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from imagery.world import Table, physics

compiled = pytest.mark.skipif(
    not physics.COMPILED, reason="the compiled physics was not built (no C compiler) or IMAGERY_PHYSICS=reference: the reference runs"
)


def test_the_compiled_loop_is_built_where_required():
    """CI sets IMAGERY_PHYSICS=compiled: there the extension must have been built and match
    pymunk's cffi declarations (importing imagery.world fails otherwise)."""
    if os.environ.get("IMAGERY_PHYSICS") != "compiled":
        pytest.skip("IMAGERY_PHYSICS is not 'compiled'")
    assert physics._stepping is not None and physics.COMPILED


def _physics_in_a_fresh_process(value: str) -> subprocess.CompletedProcess:
    code = "import imagery.world.physics as p; print(p.COMPILED)"
    return subprocess.run([sys.executable, "-c", code], env=os.environ | {"IMAGERY_PHYSICS": value}, capture_output=True, text=True, timeout=120)


def test_the_environment_chooses_the_physics():
    """IMAGERY_PHYSICS=reference runs the reference even where the loop is built (to work on the
    physics in Python); a misspelt value is refused, not ignored."""
    reference = _physics_in_a_fresh_process("reference")
    assert reference.returncode == 0 and reference.stdout.strip() == "False", reference.stderr
    wrong = _physics_in_a_fresh_process("fast")
    assert wrong.returncode != 0 and "IMAGERY_PHYSICS must be 'compiled' or 'reference'" in wrong.stderr
    cli = subprocess.run(
        [sys.executable, "-m", "imagery.cli", "infant", "--age", "22"], env=os.environ | {"IMAGERY_PHYSICS": "fast"},
        capture_output=True, text=True, timeout=120,
    )
    assert cli.returncode == 2 and cli.stderr.strip().splitlines() == ["imagery: error: IMAGERY_PHYSICS must be 'compiled' or 'reference' (or unset), got 'fast'"]
    required = _physics_in_a_fresh_process("compiled")
    if physics._stepping is not None:
        assert required.returncode == 0 and required.stdout.strip() == "True", required.stderr
    else:
        assert required.returncode != 0 and "was not built" in required.stderr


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


@compiled
def test_the_compiled_physics_equals_the_reference_on_random_play(monkeypatch):
    """400 movements of play: around smart moves, from random postures, with goal noise of
    0.1 to 0.6 rad and the toy anywhere within 2 cm of its start (a wider run of 24,000
    such movements came out the same too)."""
    from imagery.development import smart_moves
    from imagery.motor import sample
    from imagery.playground import N_BASIS, N_JOINTS, shared_playground

    pg = shared_playground()
    generator = torch.Generator().manual_seed(123)
    batches = []
    for k in range(10):
        means = smart_moves(pg.dmp, 2, 0.5, 1.0, generator)
        std = (0.1, 0.3, 0.6)[k % 3]
        covariance = torch.cat([torch.full((N_JOINTS,), std**2), torch.full((N_JOINTS * N_BASIS,), 120.0**2)])
        theta = torch.cat([sample(mean, covariance, 20, generator) for mean in means])
        q = pg.trajectories(theta, pg.posture(torch.randint(1, 5, (40,), generator=generator)))
        toy = torch.tensor(pg.table.config.toy_start, dtype=torch.float64) + 0.04 * (torch.rand(40, 2, generator=generator, dtype=torch.float64) - 0.5)
        batches.append((q, toy))
    fast = [pg.table.rollout(q, pg.dmp.dt, toy_start=toy) for q, toy in batches]
    monkeypatch.setattr(physics, "_LOOP", None)
    reference = Table(pg.arm, pg.table.config)
    pushed = 0
    for k, ((q, toy), r) in enumerate(zip(batches, fast)):
        expected = reference.rollout(q, pg.dmp.dt, toy_start=toy)
        for name in ("toy", "contact", "substeps", "rake", "q"):
            assert torch.equal(getattr(r, name), getattr(expected, name)), (k, name)
        pushed += int((expected.displacement.norm(dim=1) > 0.01).sum())
    assert pushed >= 50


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
    inputs = [toy0, pose, low, reach, np.cos(pose[..., 2]), np.sin(pose[..., 2])]
    toy = np.repeat(toy0[:, None], steps, axis=1)
    return inputs, [toy, np.zeros((n, steps), dtype=bool), np.zeros((n, steps), dtype=np.int64)]


def test_threads_roll_out_at_once_as_one_thread_alone(exploration):
    """Each thread steps its own space (and the compiled physics lets go of the GIL while it
    does): batches rolled out by four threads at once come out as rolled out one by one."""
    from concurrent.futures import ThreadPoolExecutor

    pg, q, toy = exploration
    table = Table(pg.arm, pg.table.config)
    parts = [(q[i : i + 15], toy[i : i + 15]) for i in range(0, 60, 15)]
    alone = [table.rollout(part, pg.dmp.dt, toy_start=where) for part, where in parts]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(lambda p: table.rollout(p[0], pg.dmp.dt, toy_start=p[1]), parts * 3))
    for k, r in enumerate(together):
        expected = alone[k % 4]
        assert torch.equal(r.toy, expected.toy) and torch.equal(r.contact, expected.contact), k


def _in_space(world) -> list[bool]:
    """Whether each of the world's parts is in its space, as chipmunk sees it."""
    import pymunk._chipmunk_cffi as chipmunk

    cp, space = chipmunk.lib, world.space._space
    return [bool(cp.cpSpaceContainsBody(space, b._body)) for b in (world.toy, world.rake)] + [
        bool(cp.cpSpaceContainsShape(space, s._shape)) for s in (world.disc, world.head, world.handle)
    ]


@compiled
def test_the_compiled_physics_starts_and_leaves_the_space_empty(exploration):
    """Whatever the space held (a scene set up in Python, as imagery bench does), a batch
    comes out as in a new table, and leaves its space empty: no joint of its own is left."""
    pg, q, toy = exploration
    fresh = Table(pg.arm, pg.table.config).rollout(q[:12], pg.dmp.dt, toy_start=toy[:12])
    table = Table(pg.arm, pg.table.config)
    world = table._scene(np.array([0.4, -0.1, 0.0]), np.array(table.config.toy_start))
    assert all(_in_space(world))
    again = table.rollout(q[:12], pg.dmp.dt, toy_start=toy[:12])
    assert bool(fresh.touched.any())
    assert torch.equal(fresh.toy, again.toy) and torch.equal(fresh.contact, again.contact)
    assert not any(_in_space(world)) and world.joints == ()


@compiled
def test_bad_arguments_are_refused(exploration):
    pg, q, toy = exploration
    table = Table(pg.arm, pg.table.config)
    inputs, outputs = _batch(table, q[:12], toy[:12], pg.dmp.dt)
    world = table._world()
    filters = physics._FILTERS[True], physics._FILTERS[False]
    geometry = (0.1, 0.03, 0.01, 0.008, 1e-4, 0.004)

    def call(inputs=inputs, outputs=outputs, dt=pg.dmp.dt, by_time=1, addresses=world.addresses, forces=world.friction_forces, geometry=geometry):
        physics._stepping.simulate(addresses, *filters, world.contacts, forces, geometry, dt, by_time, *inputs, *outputs)

    call()  # well-formed: runs
    assert bool(outputs[1].any()), "the batch should push the toy"
    toy0, pose, low, reach, cos, sin = inputs
    with pytest.raises(ValueError, match="low"):
        call(inputs=inputs[:2] + [low.astype(np.int64)] + inputs[3:])  # bool expected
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
    with pytest.raises(ValueError, match="addresses"):
        call(addresses=world.addresses[:-1])
    with pytest.raises(TypeError):
        call(forces=(1.0,))
    with pytest.raises(ValueError, match="at least 1"):
        call(by_time=0)
    with pytest.raises(TypeError):
        physics._stepping.simulate(world.addresses)
    read_only = outputs[0].copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        call(outputs=[read_only] + outputs[1:])
    assert not any(_in_space(world))  # refused calls touch nothing


def test_the_compiled_loop_is_used_only_if_it_matches_pymunk(monkeypatch):
    """A compiled loop declaring other struct layouts or function types than pymunk's cffi
    layer is not used: the reference runs instead (or, if IMAGERY_PHYSICS=compiled asks for
    it, importing the physics fails)."""
    if physics._stepping is None:
        pytest.skip("not built")
    monkeypatch.delenv("IMAGERY_PHYSICS", raising=False)
    assert physics._compiled_loop() is physics._stepping
    signatures = list(physics._stepping.SIGNATURES)
    signatures[0] = "void(*)(struct cpSpace *, float)"

    class Other:
        FUNCTIONS, SIGNATURES, OBJECTS, layout = physics._stepping.FUNCTIONS, tuple(signatures), physics._stepping.OBJECTS, physics._stepping.layout

    monkeypatch.setattr(physics, "_stepping", Other)
    assert physics._compiled_loop() is None
    Other.SIGNATURES = physics._LOOP.SIGNATURES
    Other.layout = staticmethod(lambda: {"cpVect": 8})
    assert physics._compiled_loop() is None
    monkeypatch.setenv("IMAGERY_PHYSICS", "compiled")
    with pytest.raises(ValueError, match="declares chipmunk unlike"):
        physics._compiled_loop()
