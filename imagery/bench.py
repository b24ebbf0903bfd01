"""``imagery bench``: how fast the model runs, where the time goes, and the floor it cannot beat.

Every figure is measured in the same run (ratios hold on a noisy machine), on one
torch thread, and reported with its number of repeats and its spread (min, median, max):

``infant_seconds``, ``stage_a``
    Stage A of a 22-month infant (seed 0), and where its time goes, measured in one
    more run with a timer around each component: the physics (chipmunk, the stepping
    loop, setting up each scene, the sub-step counts and the tests that find the steps
    and scenes in which the rake can touch the toy), the forward kinematics of the rake
    (and what is projected on the table), the DMP, the camera, the Hebbian maps C1 and
    C2, the SOM C3, and the rest (events, PI^BB, the rollout's bookkeeping).
``stage_b_seconds``
    The same infant trained (10 trials) and tested (10 trials) by both children
    on postures 1 and 4: an infant's conditions in simulation 1.
``overhead_vs_floor``
    One PI^BB batch of 40 rollouts (DMP, forward kinematics, physics, events)
    divided by its floor, measured alongside:

    * the DMP of the batch (:meth:`imagery.motor.DMP.rollout`: a few matrix
      products, nothing to take away);
    * the forward kinematics as bare arithmetic: the folded chain's seven matrix
      products and rotations on the batch's 8,040 configurations, without the
      arm's checks, the table projection or the pose assembly;
    * chipmunk's own cost for the physics sub-steps the batch really simulated
      (:attr:`imagery.world.Rollout.substeps`): that many ``cpSpaceStep`` calls,
      each timed in a tight loop on a scene of the table (the rake pushing the
      toy for the steps with contact, passing beside it for the others).

    What the floor leaves out is what a faster implementation could remove: the
    rollout's bookkeeping in torch and numpy (clamping, the solid table, unwrapping
    the angle), the table projection, the events, and around chipmunk the stepping
    loop, the skip tests and building each scene (compiled, ``_stepping.c``, unless
    the package was installed without a C compiler: ``physics`` in the report says
    which ran).  It cannot be beaten by this model: the sub-steps are what keeps
    the rake from passing through the toy, and skipped steps are already free.
``dmp_speedup_vs_movement_primitives``
    The batched DMP (7 joints, 4 basis functions, 200 steps, 40 samples) against
    DFKI's movement_primitives DMP doing the same 40 samples in its own loop
    (the extra ``bench``, ``pip install -e ".[bench]"`` in a clone; null if it is not installed).
``experiment_infants_per_second_1_worker``, ``..._2_workers``, ``worker_peak_rss_mb``
    The quick experiment's infants with 1 and with 2 local worker processes, timed
    on warm workers, and the peak resident memory of a worker.
``worker_server_start_seconds``, ``worker_start_seconds``
    Local workers fork from a server that imports torch and the model once per run
    (:mod:`imagery.workers`): what starting that server costs,
    and what a worker costs after it.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import torch

from .files import atomic_bytes, output_target

if TYPE_CHECKING:
    from .infant import Infant
    from .playground import Playground
    from .world import Table, TableConfig

__all__ = ["main", "measure", "batch_floor", "stage_a_breakdown"]


def _timed(fn: Callable[[], object], repeats: int) -> dict:
    fn()  # warm up: chains, caches, allocators
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return _spread(times, "s")


def _spread(values: list[float], unit: str) -> dict:
    return {f"median_{unit}": statistics.median(values), f"min_{unit}": min(values), f"max_{unit}": max(values), "repeats": len(values)}


def _pibb_batch() -> tuple[Playground, torch.Tensor, torch.Tensor]:
    """One stage-A learning batch: 10 samples x 4 postures around a smart move."""
    from .development import smart_moves
    from .motor import sample
    from .playground import N_BASIS, N_JOINTS, shared_playground
    from .world import POSTURES

    pg = shared_playground()
    generator = torch.Generator().manual_seed(0)
    mean = smart_moves(pg.dmp, 1, 0.4, 1.0, generator)[0]
    covariance = torch.cat([torch.full((N_JOINTS,), 0.25**2), torch.full((N_JOINTS * N_BASIS,), 80.0**2)])
    samples = sample(mean, covariance, 40, generator)
    starts = pg.posture(torch.tensor(sorted(POSTURES)).repeat_interleave(10))
    return pg, samples, starts


def _step_cost(config: TableConfig, contact: bool, steps: int = 20000) -> float:
    """Seconds of one chipmunk step (``cpSpaceStep``, called as the stepping loop calls it) on a
    scene of the table: the rake's head bar pushing the toy, or moving beside it."""
    from .world.scene import World

    u, v = config.toy_start
    gap = 0.0 if contact else 0.2  # metres between the bar's edge and the toy's
    pose = np.array([u + config.toy_radius + 0.01 + gap, v, 0.0])  # the bar just beyond the toy, across the forward direction
    world = World(config)
    world.reset(pose, np.array([u, v]))
    world.rake.velocity = (-0.05, 0.0)  # towards the body, through the toy's place
    step, space = world.stepper()
    for _ in range(10):
        step(space, 0.0025)
    start = time.perf_counter()
    for _ in range(steps):
        step(space, 0.0025)
    return (time.perf_counter() - start) / steps


def _slide_floor(table: Table, flat: torch.Tensor) -> Callable[[], object]:
    """The sliding rake's own arithmetic on a batch's configurations ``flat`` (N, 7): for the steps
    that press the rake into the table, the closed-form height and gradient of each Gauss-Newton
    step (:data:`~imagery.world.table.SLIDE_STEPS`, in double precision) and the forward kinematics
    of where they end, without the bookkeeping around them."""
    from .world.table import SLIDE_STEPS

    pressed = flat[table.rake_state(flat).lowest < -table.config.table_tolerance]
    wide = pressed.double()

    def slide() -> None:
        for _ in range(SLIDE_STEPS):
            table._slide_gradient(wide)
        table.arm.folded.poses(pressed, ("rake_head",))

    return slide


def batch_floor(repeats: int = 5) -> dict:
    """A 40-rollout PI^BB batch end to end and its floor (see the module doc), in seconds."""
    from .events import detect

    pg, samples, starts = _pibb_batch()
    q = pg.trajectories(samples, starts)
    flat = pg.arm.clamp(q).reshape(-1, q.shape[-1])
    chain = pg.arm.folded
    rollout = pg.table.rollout(q, pg.dmp.dt)
    contact_steps = int(rollout.substeps[rollout.contact].sum())
    free_steps = int(rollout.substeps.sum()) - contact_steps
    batch = _timed(lambda: detect(pg.table.rollout(pg.trajectories(samples, starts), pg.dmp.dt)), repeats)
    dmp = _timed(lambda: pg.trajectories(samples, starts), repeats)
    fk = _timed(lambda: chain.poses(flat, ("rake_head",)), repeats)
    slide = _timed(_slide_floor(pg.table, flat), repeats)
    contact_cost, free_cost = _step_cost(pg.table.config, True), _step_cost(pg.table.config, False)
    physics = contact_steps * contact_cost + free_steps * free_cost
    floor = dmp["median_s"] + fk["median_s"] + slide["median_s"] + physics
    return {
        "batch": batch,
        "floor_s": floor,
        "floor_dmp": dmp,
        "floor_fk": fk,
        "floor_slide": slide,
        "floor_physics_s": physics,
        "simulated_substeps": {"with_contact": contact_steps, "without": free_steps,
                               "control_steps_simulated": int((rollout.substeps > 0).sum()), "control_steps": int(rollout.substeps[:, 1:].numel())},
        "chipmunk_step_us": {"with_contact": contact_cost * 1e6, "without": free_cost * 1e6},
        "overhead_vs_floor": batch["median_s"] / floor,
    }


@contextmanager
def _stopwatches(totals: dict[str, float], table: Table) -> Iterator[dict[str, float]]:
    """Time every call of the model's components into ``totals`` (seconds by component): the
    stages of ``table``'s rollouts by its timer (:data:`imagery.world.table.STAGES`), the others
    by wrapping their public methods."""
    from .brain.hebbian import DeltaRuleMap
    from .brain.som import ImagerySOM
    from .playground import Playground
    from .vision import Camera

    inside: set[str] = set()

    @contextmanager
    def clock(component: str) -> Iterator[None]:
        if component in inside:  # a timed method called from another of its component counts once
            yield
            return
        inside.add(component)
        start = time.perf_counter()
        try:
            yield
        finally:
            totals[component] = totals.get(component, 0.0) + time.perf_counter() - start
            inside.discard(component)

    targets = [
        (Playground, "trajectories", "DMP"), (Camera, "see", "camera"),
        (DeltaRuleMap, "learn", "C1, C2"), (ImagerySOM, "learn", "C3"), (ImagerySOM, "learn_outcomes", "C3"),
    ]
    saved = []
    for owner, name, component in targets:
        function = getattr(owner, name)
        saved.append((owner, name, function))

        def timed(*args: Any, _function: Callable = function, _component: str = component, **kwargs: Any) -> Any:
            with clock(_component):
                return _function(*args, **kwargs)

        setattr(owner, name, timed)
    previous, table.timer = table.timer, clock
    try:
        yield totals
    finally:
        table.timer = previous
        for owner, name, function in saved:
            setattr(owner, name, function)


def stage_a_breakdown(age: int = 22, seed: int = 0) -> dict:
    """Seconds of stage A by component (one timed run; ``other`` is what the timers do not cover)."""
    from .infant import Infant

    infant = Infant(age, seed)
    totals: dict[str, float] = {}
    with _stopwatches(totals, infant.playground.table):
        start = time.perf_counter()
        infant.develop()
        total = time.perf_counter() - start
    # The timed components do not call one another (rollout calls both rake_state and the scenes): they add up.
    totals["other"] = total - sum(totals.values())
    return {"total_s": total, "components_s": totals}


def _dmp_comparison(repeats: int) -> dict:
    from .motor import DMP

    dmp = DMP()
    generator = torch.Generator().manual_seed(1)
    y0 = torch.zeros(40, dmp.n_joints)
    goal = torch.randn(40, dmp.n_joints, generator=generator) * 0.3
    weights = torch.randn(40, dmp.n_joints, dmp.n_basis, generator=generator) * 50
    ours = _timed(lambda: dmp.rollout(y0, goal, weights), repeats)
    result: dict[str, Any] = {"imagery_dmp": ours, "movement_primitives": None, "dmp_speedup_vs_movement_primitives": None}
    try:
        from movement_primitives.dmp import DMP as PeerDMP
    except ImportError:
        result["note"] = "movement_primitives not installed: pip install -e '.[bench]' in a clone, 'icub-imagery[bench]' otherwise"
        return result
    peer = PeerDMP(n_dims=dmp.n_joints, execution_time=dmp.duration, dt=dmp.dt, n_weights_per_dim=dmp.n_basis)
    g, w = goal.double().numpy(), weights.double().numpy()

    def theirs() -> None:
        for k in range(40):
            peer.configure(start_y=np.zeros(7), goal_y=g[k])
            peer.set_weights(w[k].reshape(-1))
            peer.open_loop()

    peer_time = _timed(theirs, max(1, repeats // 4))
    result["movement_primitives"] = peer_time
    result["dmp_speedup_vs_movement_primitives"] = peer_time["median_s"] / ours["median_s"]
    return result


def _stage_b(infant: Infant) -> float:
    """Seconds of simulation 1's conditions for ``infant``: both children, postures 1 and 4."""
    from . import sequencing
    from .infant import Infant

    with tempfile.TemporaryDirectory(prefix="imagery-bench-") as scratch:
        checkpoint = infant.save(Path(scratch) / "infant.safetensors")
        infant.playground.forget_end_states()  # an infant's first conditions: no movement made yet
        start = time.perf_counter()
        for child in sequencing.CHILDREN:
            for posture in (1, 4):
                subject = Infant.load(checkpoint)
                sequencing.train(subject, child, posture, 10)
                sequencing.evaluate(subject, child, posture, 10)
        return time.perf_counter() - start


def _warm_worker(_: int) -> int:
    """Start-up work of a worker: the arm's chains, the posture views."""
    from .playground import shared_playground

    shared_playground()
    return os.getpid()


def _experiment_throughput(workers: int, infants: int) -> dict:
    """Infants per second on the quick experiment with ``workers`` local workers, and what starting them cost."""
    from .experiment import jobs, quick_config, run_job
    from .workers import tied_pool

    config = quick_config()
    todo = jobs(replace(config, infants=max(1, infants // len(config.ages) + 1)))[:infants]
    start = time.perf_counter()
    with tied_pool(workers) as pool:  # its workers exit with this process, even killed
        list(pool.map(_warm_worker, range(workers)))
        warm = time.perf_counter()
        list(pool.map(run_job, [config] * len(todo), todo))
        elapsed = time.perf_counter() - warm
    return {"infants_per_second": len(todo) / elapsed, "start_s": warm - start,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}


def _worker_starts() -> tuple[float, float]:
    """(seconds to start the fork server, seconds to start one worker from it)."""
    from .workers import tied_pool

    times = []
    for _ in range(3):  # the first pays for the server (if this process has not started one yet)
        start = time.perf_counter()
        with tied_pool(1) as pool:
            pool.submit(os.getpid).result()
        times.append(time.perf_counter() - start)
    return times[0], min(times[1:])


def measure(quick: bool = False, progress: Callable[[str], object] = print) -> dict:
    """Run every benchmark; returns the JSON-able figures."""
    from .infant import Infant
    from .threads import one_thread

    from .world import COMPILED

    repeats = 3 if quick else 10
    report: dict = {
        "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "torch": torch.__version__},
        "quick": quick,
        # Which physics ran (imagery.world.COMPILED): the figures differ by about a third.
        "physics": "compiled" if COMPILED else "reference",
    }
    progress("worker start-up ...")
    # First, before this process has run torch: the fork server is started from here.
    report["worker_server_start_seconds"], report["worker_start_seconds"] = _worker_starts()
    progress("a 40-rollout PI^BB batch against its floor ...")
    report.update(one_thread(batch_floor)(repeats))
    progress("DMP against movement_primitives ...")
    report.update(one_thread(_dmp_comparison)(repeats * 3))
    progress("stage A of a 22-month infant ...")
    seconds, rates = [], []
    for _ in range(1 if quick else 3):
        infant = Infant(22, 0)
        start = time.perf_counter()
        infant.develop()
        elapsed = time.perf_counter() - start
        seconds.append(elapsed)
        rates.append(infant.rollouts / elapsed)
    report["infant_seconds"] = statistics.median(seconds)
    report["infant"] = _spread(seconds, "s") | {"rollouts": infant.rollouts, "skills": len(infant.skills)}
    report["rollouts_per_second"] = statistics.median(rates)
    report["stage_a"] = stage_a_breakdown()
    report["stage_a_vs_pytorch_kinematics"] = one_thread(stage_a_vs_pytorch_kinematics)(repeats=repeats)
    progress("stage B of the same infant ...")
    report["stage_b_seconds"] = _stage_b(infant)
    progress("experiment throughput with 1 and 2 workers ...")
    n = 4 if quick else 8
    one, two = _experiment_throughput(1, n), _experiment_throughput(2, n)
    report["experiment_infants_per_second_1_worker"] = one["infants_per_second"]
    report["experiment_infants_per_second_2_workers"] = two["infants_per_second"]
    report["experiment_speedup_2_workers"] = two["infants_per_second"] / one["infants_per_second"]
    report["experiment_infants_measured"] = n
    report["worker_peak_rss_mb"] = max(one["peak_rss_mb"], two["peak_rss_mb"])
    return report


#: The guard's bounds (``imagery bench --guard``, run by CI): ratios measured in one process, so
#: that the machine's speed and load mostly cancel, each about twice what docs/benchmarks.md
#: measured, so that noise never trips them and a 2-3x regression always does.  Update them with
#: the figures in docs/benchmarks.md when a change makes a rollout dearer on purpose.
GUARD_BOUNDS = {
    # A 40-rollout PI^BB batch against its floor (DMP, FK, the slide's arithmetic, chipmunk).
    "overhead_vs_floor": 2.5,
    # Stage A of the 22-month seed-0 infant against pytorch-kinematics' FK of its rollouts.
    "stage_a_vs_pytorch_kinematics": 1.5,
}


def stage_a_vs_pytorch_kinematics(age: int = 22, seed: int = 0, repeats: int = 5) -> float:
    """Stage A's seconds divided by those of pytorch-kinematics' forward kinematics of its rollouts
    alone (40 rollouts of 201 steps a batch, chest to hand, float32), on one thread."""
    import icub_models
    import pytorch_kinematics as pk

    from .infant import Infant

    urdf = Path(icub_models.get_model_file("iCubGazeboV2_7")).read_bytes()
    chain = pk.build_serial_chain_from_urdf(urdf, "r_hand", "chest").to(dtype=torch.float32)
    q = torch.rand(8040, len(chain.get_joint_parameter_names()), generator=torch.Generator().manual_seed(0)) - 0.5
    fk = _timed(lambda: chain.forward_kinematics(q), repeats)["median_s"]
    start = time.perf_counter()
    infant = Infant(age, seed).develop()
    seconds = time.perf_counter() - start
    return seconds / (infant.rollouts / 40 * fk)


def guard_ratios(repeats: int = 5) -> dict[str, float]:
    """The ratios :data:`GUARD_BOUNDS` bounds, measured now on one thread."""
    from .threads import one_thread

    return {"overhead_vs_floor": one_thread(batch_floor)(repeats)["overhead_vs_floor"],
            "stage_a_vs_pytorch_kinematics": one_thread(stage_a_vs_pytorch_kinematics)(repeats=repeats)}


def guard(ratios: dict[str, float], bounds: dict[str, float] = GUARD_BOUNDS) -> int:
    """Print each ratio against its bound; 1 if one exceeds it, else 0."""
    failed = 0
    for name, bound in bounds.items():
        over = ratios[name] > bound
        failed |= over
        print(f"{name}: {ratios[name]:.2f} (bound {bound:.2f}){'  exceeds its bound: a rollout became dearer (imagery.bench.GUARD_BOUNDS)' if over else ''}")
    return int(failed)


def rows(report: dict) -> list[tuple[str, str]]:
    """The report as (figure, value) lines, as ``imagery bench`` prints them."""
    batch = report["batch"]
    out = [
        ("infant_seconds (stage A, 22 months, seed 0)", f"{report['infant_seconds']:.2f} ({report['infant']['rollouts']} rollouts, {report['physics']} physics)"),
    ]
    out += [(f"  {name}", f"{seconds:.2f}") for name, seconds in sorted(report["stage_a"]["components_s"].items(), key=lambda kv: -kv[1])]
    out += [
        ("stage_a_vs_pytorch_kinematics (its rollouts' FK alone)", f"{report['stage_a_vs_pytorch_kinematics']:.2f}"),
        ("stage_b_seconds (4 conditions, 10 + 10 trials)", f"{report['stage_b_seconds']:.2f}"),
        ("overhead_vs_floor (40-rollout PI^BB batch / floor)", f"{report['overhead_vs_floor']:.2f}"),
        ("  batch, median [min, max] ms", f"{batch['median_s'] * 1e3:.1f} [{batch['min_s'] * 1e3:.1f}, {batch['max_s'] * 1e3:.1f}]"),
        ("  floor: DMP + FK + slide + chipmunk, ms", f"{report['floor_dmp']['median_s'] * 1e3:.1f} + {report['floor_fk']['median_s'] * 1e3:.1f} + "
         f"{report['floor_slide']['median_s'] * 1e3:.1f} + {report['floor_physics_s'] * 1e3:.1f}"),
        ("  sub-steps simulated (with / without contact)", f"{report['simulated_substeps']['with_contact']} / {report['simulated_substeps']['without']}"),
        ("dmp_speedup_vs_movement_primitives", "n/a (needs the bench extra: pip install -e \".[bench]\")" if report["dmp_speedup_vs_movement_primitives"] is None else f"{report['dmp_speedup_vs_movement_primitives']:.0f}x"),
        ("rollouts_per_second", f"{report['rollouts_per_second']:.0f}"),
        ("experiment infants/s, 1 worker", f"{report['experiment_infants_per_second_1_worker']:.2f}"),
        ("experiment infants/s, 2 workers", f"{report['experiment_infants_per_second_2_workers']:.2f} (x{report['experiment_speedup_2_workers']:.2f})"),
        ("worker start: fork server (once per run) / a worker, s", f"{report['worker_server_start_seconds']:.2f} / {report['worker_start_seconds']:.3f}"),
        ("worker peak RSS, MB", f"{report['worker_peak_rss_mb']:.0f}"),
    ]
    return out


def main(quick: bool = False, json_path: str | None = None, check: bool = False) -> int:
    if check:
        return guard(guard_ratios())
    if json_path is not None:
        target = output_target(json_path)  # a regular file or nothing yet, before minutes of measuring
        if not (target.parent if str(target.parent) else Path(".")).is_dir():
            raise ValueError(f"--json {json_path}: folder {target.parent} does not exist")
    report = measure(quick)
    lines = rows(report)
    width = max(len(k) for k, _ in lines)
    for key, value in lines:
        print(f"{key:<{width}}  {value}")
    if json_path is not None:
        atomic_bytes(json_path, json.dumps(report, indent=2).encode())
        print(f"wrote {json_path}")
    return 0
