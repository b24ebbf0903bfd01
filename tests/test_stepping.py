"""The compiled physics (``imagery/world/_stepping.c``) against the reference in numpy and
Python (:func:`imagery.world.stepping.simulate_reference`): the same paths, contacts and
sub-steps bit for bit, on scenes that push, turn, miss and pass over the toy; and bad
arguments refused, not read out of bounds."""

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

from imagery.world import Table, scene, stepping, sweep

compiled = pytest.mark.skipif(
    not stepping.COMPILED, reason="the compiled physics was not built (no C compiler) or IMAGERY_PHYSICS=reference: the reference runs"
)


def test_the_compiled_loop_is_built_where_required():
    """CI sets IMAGERY_PHYSICS=compiled: there the extension must have been built and match
    pymunk's cffi declarations (importing imagery.world fails otherwise)."""
    if os.environ.get("IMAGERY_PHYSICS") != "compiled":
        pytest.skip("IMAGERY_PHYSICS is not 'compiled'")
    assert stepping._stepping is not None and stepping.COMPILED


def _physics_in_a_fresh_process(value: str) -> subprocess.CompletedProcess:
    code = "import imagery.world.stepping as p; print(p.COMPILED)"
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
    if stepping._stepping is not None:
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
    monkeypatch.setattr(stepping, "_LOOP", None)
    reference = Table(pg.arm, pg.table.config).rollout(q, pg.dmp.dt, toy_start=toy)
    assert int(reference.touched.sum()) >= 20 and not bool(reference.touched.all())
    moved = (reference.displacement.norm(dim=1) > 0.01).sum()
    assert moved >= 5, "the movements should push the toy"
    for name in ("toy", "contact", "substeps", "rake", "q"):
        assert torch.equal(getattr(fast, name), getattr(reference, name)), name


@compiled
@pytest.mark.parametrize("friction", [0.0, 100.0])
def test_the_compiled_loop_steps_as_the_reference_at_the_ends_of_table_friction(exploration, friction, monkeypatch):
    """``TableConfig.table_friction`` anywhere in its range [0, 100], a frictionless table
    included (the compiled loop refused 0 mid-development where the reference ran)."""
    from dataclasses import replace

    pg, q, toy = exploration
    table = Table(pg.arm, replace(pg.table.config, table_friction=friction))
    fast = table.rollout(q, pg.dmp.dt, toy_start=toy)
    monkeypatch.setattr(stepping, "_LOOP", None)
    reference = Table(pg.arm, table.config).rollout(q, pg.dmp.dt, toy_start=toy)
    assert int(reference.touched.sum()) >= 20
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
    monkeypatch.setattr(stepping, "_LOOP", None)
    reference = Table(pg.arm, pg.table.config)
    pushed = 0
    for k, ((q, toy), r) in enumerate(zip(batches, fast)):
        expected = reference.rollout(q, pg.dmp.dt, toy_start=toy)
        for name in ("toy", "contact", "substeps", "rake", "q"):
            assert torch.equal(getattr(r, name), getattr(expected, name)), (k, name)
        pushed += int((expected.displacement.norm(dim=1) > 0.01).sum())
    assert pushed >= 50


def _batch(table, q, toy, dt) -> dict:
    """The keyword arguments the compiled physics takes for the batch ``q`` (B, T, 7) with the
    toys at ``toy`` (B, 2), outputs cleared (as stepping._simulate_compiled passes them)."""
    r = table.rollout(q, dt)
    state = table.rake_state(r.q)
    pose = state.pose.double().numpy().copy()
    pose[..., 2] = np.unwrap(pose[..., 2], axis=1)
    reach = state.handle_reach.double().numpy()
    low = state.head_height.numpy() < table.config.contact_height
    n, steps = pose.shape[:2]
    toy0 = toy.numpy().copy()
    unit, by_time = sweep.substep_bounds(table.config, dt)
    from imagery.body import RAKE

    world = table._world()
    return stepping._loop_arguments(world) | dict(
        half_width=RAKE.head_width / 2, toy_radius=table.config.toy_radius, head_radius=RAKE.head_radius, handle_radius=RAKE.handle_radius,
        slack=sweep.CONTACT_SLACK, travel_unit=unit, by_time=by_time, dt=dt, hold=(0.0,) * 5, toy0=toy0, pose=pose, low=low, reach=reach,
        cos=np.cos(pose[..., 2]), sin=np.sin(pose[..., 2]), toy_out=np.repeat(toy0[:, None], steps, axis=1),
        contact_out=np.zeros((n, steps), dtype=bool), simulated_out=np.zeros((n, steps), dtype=np.int64),
        held_out=np.full(n, -1, dtype=np.int64),
    )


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


@pytest.fixture(params=["compiled", "reference"])
def backend(request, monkeypatch):
    """Each test run on both physics: the compiled loop (where built) and the reference."""
    if request.param == "compiled" and not stepping.COMPILED:
        pytest.skip("the compiled physics was not built or IMAGERY_PHYSICS=reference")
    if request.param == "reference":
        monkeypatch.setattr(stepping, "_LOOP", None)
    return request.param


@pytest.fixture(scope="module")
def play():
    """30 movements of random play (as in the random-play test above), the toy anywhere within
    2 cm of its start: 14 touch the toy, some still push it as they end."""
    from imagery.development import smart_moves
    from imagery.motor import sample
    from imagery.playground import N_BASIS, N_JOINTS, shared_playground

    pg = shared_playground()
    generator = torch.Generator().manual_seed(5)
    covariance = torch.cat([torch.full((N_JOINTS,), 0.3**2), torch.full((N_JOINTS * N_BASIS,), 120.0**2)])
    theta = torch.cat([sample(mean, covariance, 10, generator) for mean in smart_moves(pg.dmp, 3, 0.5, 1.0, generator)])
    q = pg.trajectories(theta, pg.posture(torch.randint(1, 5, (len(theta),), generator=generator)))
    toy = torch.tensor(pg.table.config.toy_start, dtype=torch.float64) + 0.04 * (torch.rand(len(theta), 2, generator=generator, dtype=torch.float64) - 0.5)
    return pg, q, toy


def _same_outcome(r, b: int, alone, what: str) -> None:
    """Row ``b`` of rollout ``r`` is bit for bit the one-movement rollout ``alone``."""
    for name in ("toy", "contact", "substeps"):
        assert torch.equal(getattr(r, name)[b], getattr(alone, name)[0]), f"{what}: {name}"


def test_a_movement_does_not_depend_on_what_was_simulated_before(play, backend):
    """Against each movement rolled out alone in a new table (a new world): the same bits after
    another movement (in one batch, and one rollout after another in the same thread's world),
    in any order within a batch, and with a batch split over several threads."""
    from concurrent.futures import ThreadPoolExecutor

    pg, q, toy = play
    dt, n = pg.dmp.dt, len(q)

    def fresh(rows):
        return Table(pg.arm, pg.table.config).rollout(q[rows], dt, toy_start=toy[rows])

    alone = [fresh([j]) for j in range(n)]
    pushing = [j for j in range(n) if bool(alone[j].touched.any())]
    assert len(pushing) >= 12 and sum(float(alone[j].displacement.norm()) > 1e-3 for j in pushing) >= 8, "the movements should push the toy"
    rng = np.random.default_rng(0)
    # After every movement that touches the toy, three others (a movement that ends pushing the
    # toy is what left state behind: 23 of the 182 pairs of these came out differently).
    pairs = [(i, j) for i in pushing for j in rng.choice([j for j in pushing if j != i], 3, replace=False)]
    for i, j in pairs:  # j after i, in one batch
        _same_outcome(fresh([i, j]), 1, alone[j], f"{j} after {i}")
    table = Table(pg.arm, pg.table.config)
    for k, j in enumerate(rng.choice(pushing, 30)):  # one rollout after another, in one world
        _same_outcome(table.rollout(q[[j]], dt, toy_start=toy[[j]]), 0, alone[j], f"rollout {k}, movement {j}")
    for _ in range(2):  # any order
        order = rng.permutation(n)
        r = fresh(order)
        for b, j in enumerate(order):
            _same_outcome(r, b, alone[j], f"movement {j} at {b}")
    shared = Table(pg.arm, pg.table.config)  # one table, a world per thread
    parts = np.array_split(rng.permutation(n), 4)
    with ThreadPoolExecutor(4) as pool:
        outcomes = list(pool.map(lambda rows: shared.rollout(q[rows], dt, toy_start=toy[rows]), parts))
    for rows, r in zip(parts, outcomes):
        for b, j in enumerate(rows):
            _same_outcome(r, b, alone[j], f"movement {j} in a thread")


def _failing_begin(monkeypatch) -> tuple[KeyboardInterrupt, list]:
    """The world's begin callback made to raise a KeyboardInterrupt once (as Ctrl+C or a signal
    handler would raise it there)."""
    interrupt = KeyboardInterrupt("while the rake pushed the toy")
    count = scene.World._begin.__wrapped__
    failures: list = []

    def failing_once(world, *args):
        count(world, *args)
        if not failures:
            failures.append(interrupt)
            raise interrupt

    monkeypatch.setattr(scene.World, "_begin", scene._guarded(failing_once))
    return interrupt, failures


def test_an_exception_in_a_collision_callback_is_raised_by_the_rollout(play, monkeypatch, capfd):
    """The reference loop counts the contacts by Python callbacks inside chipmunk's step.  cffi
    would print what one raises and go on; instead the scene stops and the rollout raises it.
    The table then rolls out as new."""
    monkeypatch.setattr(stepping, "_LOOP", None)
    pg, q, toy = play
    interrupt, failures = _failing_begin(monkeypatch)
    table = Table(pg.arm, pg.table.config)
    with pytest.raises(KeyboardInterrupt) as raised:
        table.rollout(q, pg.dmp.dt, toy_start=toy)
    assert raised.value is interrupt and failures == [interrupt]
    assert "cffi callback" not in capfd.readouterr().err  # not printed and passed over
    world = table._world()
    assert not any(_in_space(world)) and world.failure is None and not world.contacts[2]
    again = table.rollout(q, pg.dmp.dt, toy_start=toy)  # the same world, its callback now plain
    expected = Table(pg.arm, pg.table.config).rollout(q, pg.dmp.dt, toy_start=toy)
    assert bool(expected.touched.any())
    for name in ("toy", "contact", "substeps"):
        assert torch.equal(getattr(again, name), getattr(expected, name)), name


def test_the_compiled_loop_counts_contacts_itself_and_gives_the_callbacks_back(play, monkeypatch):
    """The compiled loop counts the contacts with C functions in the handler's place (the Python
    callbacks cost more than the physics): a failing Python callback is never called by it, and
    the same world's reference loop after it calls it again."""
    if not stepping.COMPILED:
        pytest.skip("the compiled physics was not built or IMAGERY_PHYSICS=reference")
    pg, q, toy = play
    expected = Table(pg.arm, pg.table.config).rollout(q, pg.dmp.dt, toy_start=toy)
    interrupt, failures = _failing_begin(monkeypatch)
    table = Table(pg.arm, pg.table.config)
    compiled = table.rollout(q, pg.dmp.dt, toy_start=toy)
    assert failures == [] and bool(compiled.touched.any())
    for name in ("toy", "contact", "substeps"):
        assert torch.equal(getattr(compiled, name), getattr(expected, name)), name
    monkeypatch.setattr(stepping, "_LOOP", None)
    with pytest.raises(KeyboardInterrupt):
        table.rollout(q, pg.dmp.dt, toy_start=toy)
    assert failures == [interrupt]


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
    world = table._world()
    world.reset(np.array([0.4, -0.1, 0.0]), np.array(table.config.toy_start))
    assert all(_in_space(world))
    again = table.rollout(q[:12], pg.dmp.dt, toy_start=toy[:12])
    assert bool(fresh.touched.any())
    assert torch.equal(fresh.toy, again.toy) and torch.equal(fresh.contact, again.contact)
    assert not any(_in_space(world)) and world.joints == ()


@compiled
def test_bad_arguments_are_refused(exploration):
    """Every argument is named (a positional call is refused), and a swap of two is caught by
    the shapes, formats and signs the loop checks: nothing is read out of bounds."""
    pg, q, toy = exploration
    table = Table(pg.arm, pg.table.config)
    good = _batch(table, q[:12], toy[:12], pg.dmp.dt)
    world = table._world()

    def call(**changes):
        arguments = {k: (v.copy() if isinstance(v, np.ndarray) and k.endswith("_out") else v) for k, v in good.items()}
        stepping._stepping.simulate(**(arguments | changes))
        return arguments

    assert bool(call()["contact_out"].any()), "the batch should push the toy"  # well-formed: runs
    with pytest.raises(TypeError, match="keyword arguments only"):
        stepping._stepping.simulate(*good.values())
    with pytest.raises(TypeError, match="'dt'"):  # a misspelt name
        stepping._stepping.simulate(**{k: v for k, v in good.items() if k != "dt"}, time_step=good["dt"])
    with pytest.raises(TypeError, match="at most 28 keyword arguments"):
        call(speed=1.0)  # no such argument
    with pytest.raises(TypeError, match="simulated_out"):
        stepping._stepping.simulate(**{k: v for k, v in good.items() if k != "simulated_out"})
    # Swapped pairs: the same kind of value in the wrong place.
    with pytest.raises(ValueError, match="pose"):
        call(pose=good["toy_out"].copy(), toy_out=good["pose"].copy())
    with pytest.raises(ValueError, match="reach"):
        call(reach=good["simulated_out"].copy(), simulated_out=good["reach"].copy())
    with pytest.raises(ValueError, match="toy0"):
        call(toy0=good["pose"], pose=good["toy0"])
    with pytest.raises(ValueError, match="swapped"):
        call(collides=good["passes_over"], passes_over=good["collides"])
    with pytest.raises(ValueError, match="collision_types"):
        call(collision_types=(-1, 2))
    with pytest.raises(ValueError, match="hold"):
        call(hold=(0.05, 3.14, -0.5, 1e-6, 1e-5))
    with pytest.raises(ValueError, match="held_out"):
        call(held_out=np.full(len(good["toy0"]) + 1, -1, dtype=np.int64))
    with pytest.raises(TypeError):
        call(dt=good["by_time"], by_time=good["dt"])  # a float where an int is expected
    # Other bad values.
    low = good["low"]
    with pytest.raises(ValueError, match="low"):
        call(low=low.astype(np.int64))  # bool expected
    with pytest.raises(ValueError, match="reach"):
        call(reach=good["reach"][:, :-1].copy())  # one step short
    with pytest.raises(ValueError, match="toy_out"):
        call(toy_out=good["toy_out"].astype(np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        call(pose=good["pose"][:, ::-1])
    with pytest.raises(ValueError, match="toy0 .B, 2. and pose"):
        call(toy0=good["toy0"][:-1])  # a toy fewer than scenes
    with pytest.raises(ValueError, match="dt"):
        call(dt=float("nan"))
    with pytest.raises(ValueError, match="slack"):
        call(slack=float("nan"))
    with pytest.raises(ValueError, match="toy_moment"):
        call(toy_moment=-1.0)
    addresses = good["addresses"]
    with pytest.raises(ValueError, match="cpSpaceStep is null"):
        call(addresses=addresses | {"cpSpaceStep": 0})
    with pytest.raises(ValueError, match="no address for space"):
        call(addresses={k: v for k, v in addresses.items() if k != "space"} | {"spaces": addresses["space"]})
    with pytest.raises(ValueError, match="addresses"):
        call(addresses=tuple(addresses.values()))
    with pytest.raises(ValueError, match="contacts"):
        call(contacts=np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match="at least 1"):
        call(by_time=0)
    read_only = good["toy_out"].copy()
    read_only.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        call(toy_out=read_only)
    assert not any(_in_space(world))  # refused calls touch nothing


@compiled
def test_a_failed_allocation_is_an_exception_not_a_crash(exploration):
    """A chipmunk allocation that fails (here: made to) raises MemoryError; the space is left
    empty, what was allocated is freed, and the next call runs as if nothing happened."""
    import ctypes

    pg, q, toy = exploration
    table = Table(pg.arm, pg.table.config)
    good = _batch(table, q[:12], toy[:12], pg.dmp.dt)
    world = table._world()
    addresses = good["addresses"]
    allocate = ctypes.CFUNCTYPE(ctypes.c_void_p)
    release = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
    real_pivot, real_free = allocate(addresses["cpPivotJointAlloc"]), release(addresses["cpConstraintFree"])
    allocated, freed = [], []

    def pivot():
        allocated.append(real_pivot())
        return allocated[-1]

    def free(joint):
        freed.append(joint)
        real_free(joint)

    hooks = [allocate(lambda: None), allocate(pivot), release(free)]  # kept alive while the loop calls them
    address = [ctypes.cast(h, ctypes.c_void_p).value for h in hooks]
    for changed in ({"cpPivotJointAlloc": address[0]}, {"cpGearJointAlloc": address[0], "cpPivotJointAlloc": address[1], "cpConstraintFree": address[2]}):
        with pytest.raises(MemoryError, match="could not allocate"):
            stepping._stepping.simulate(**(good | {"addresses": addresses | changed}))
        assert not any(_in_space(world))
    assert len(allocated) == 1 and freed == allocated  # the pivot made before the gear failed is freed
    assert torch.equal(table.rollout(q[:12], pg.dmp.dt, toy_start=toy[:12]).toy, Table(pg.arm, pg.table.config).rollout(q[:12], pg.dmp.dt, toy_start=toy[:12]).toy)


def test_the_compiled_loop_is_used_only_if_it_matches_pymunk(monkeypatch):
    """A compiled loop declaring other struct layouts or function types than pymunk's cffi
    layer is not used: the reference runs instead (or, if IMAGERY_PHYSICS=compiled asks for
    it, importing the physics fails)."""
    if stepping._stepping is None:
        pytest.skip("not built")
    monkeypatch.delenv("IMAGERY_PHYSICS", raising=False)
    assert stepping._compiled_loop() is stepping._stepping
    signatures = list(stepping._stepping.SIGNATURES)
    signatures[0] = "void(*)(struct cpSpace *, float)"

    class Other:
        FUNCTIONS, SIGNATURES, OBJECTS, layout = stepping._stepping.FUNCTIONS, tuple(signatures), stepping._stepping.OBJECTS, stepping._stepping.layout

    monkeypatch.setattr(stepping, "_stepping", Other)
    with pytest.warns(RuntimeWarning, match="_stepping was built but is not used: it declares chipmunk unlike"):
        assert stepping._compiled_loop() is None
    Other.SIGNATURES = stepping._stepping.SIGNATURES
    Other.layout = staticmethod(lambda: {"cpVect": 8})
    with pytest.warns(RuntimeWarning, match="reference physics in Python runs instead"):
        assert stepping._compiled_loop() is None
    monkeypatch.setenv("IMAGERY_PHYSICS", "reference")  # asked for: no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stepping._compiled_loop() is None
    monkeypatch.setenv("IMAGERY_PHYSICS", "compiled")
    with pytest.raises(ValueError, match="declares chipmunk unlike"):
        stepping._compiled_loop()


def test_a_built_loop_that_does_not_import_is_warned_about(monkeypatch):
    """Built (for another Python, say) but not importable: a warning, and the reference runs;
    not built at all (no C compiler at install): no warning."""
    import importlib.util

    monkeypatch.delenv("IMAGERY_PHYSICS", raising=False)
    monkeypatch.setattr(stepping, "_stepping", None)
    monkeypatch.setattr(stepping, "_IMPORT_ERROR", ImportError("undefined symbol: PyFoo"), raising=False)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: object() if name == "imagery.world._stepping" else None)
    with pytest.warns(RuntimeWarning, match=r"built but is not used: it does not import \(undefined symbol: PyFoo\)"):
        assert stepping._compiled_loop() is None
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stepping._compiled_loop() is None
