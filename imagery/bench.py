"""``imagery bench``: how fast the model runs, against the floor it cannot beat and a peer library.

Every figure is measured in the same run (ratios hold on a noisy machine) and
reported with its number of repeats and its spread (min, median, max):

``overhead_vs_bound``
    One PI^BB batch of 40 rollouts end to end (DMP, forward kinematics, physics,
    events) divided by its floor measured alongside (``pibb_batch_40_with_camera``
    adds the camera's view of each end state, as stage A does): the
    same number of configurations through the forward kinematics in one call plus the
    same number of pymunk steps on bare scenes (a toy and a rake, nothing touching).
``dmp_speedup_vs_movement_primitives``
    The batched DMP (7 joints, 4 basis functions, 200 steps, 40 samples) against
    DFKI's movement_primitives DMP doing the same 40 samples in its own loop
    (``pip install 'imagery[bench]'``; null if it is not installed).
``infant_seconds``, ``rollouts_per_second``
    Stage A of a 22-month infant (seed 0).
``experiment_infants_per_second_1_worker``, ``..._2_workers``, ``worker_peak_rss_mb``
    The quick experiment's infants with 1 and with 2 local worker processes, timed
    on warm workers (``worker_startup_seconds`` is reported apart: a long run pays
    it once per worker), and the peak resident memory of a worker.
"""

from __future__ import annotations

import json
import platform
import resource
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

__all__ = ["main", "measure"]


def _timed(fn, repeats: int) -> dict:
    fn()  # warm up: chains, caches, allocators
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": repeats}


def _spread(values: list[float], unit: str) -> dict:
    return {f"median_{unit}": statistics.median(values), f"min_{unit}": min(values), f"max_{unit}": max(values), "repeats": len(values)}


def _pibb_batch():
    """One stage-A learning batch: 10 samples x 4 postures around a smart move."""
    from .development import smart_moves
    from .events import detect
    from .motor import sample
    from .playground import shared_playground

    pg = shared_playground()
    generator = torch.Generator().manual_seed(0)
    mean = smart_moves(pg.dmp, 1, 0.4, 1.0, generator)[0]
    covariance = torch.cat([torch.full((7,), 0.25**2), torch.full((28,), 80.0**2)])
    samples = sample(mean, covariance, 40, generator)
    starts = pg.posture(torch.arange(1, 5).repeat_interleave(10))

    def batch():
        # The end to end: DMP, forward kinematics, physics, events.
        detect(pg.table.rollout(pg.trajectories(samples, starts), pg.dmp.dt))

    def seen():
        # What stage A adds on top: the camera's view of each end state.
        pg.perform(samples, starts)

    return pg, samples, starts, batch, seen


def _floor(pg, samples, starts):
    """The floor of one batch: its FK in one call plus as many bare pymunk steps."""
    import pymunk

    q = pg.trajectories(samples, starts)
    n, steps = q.shape[0], q.shape[1]
    flat = q.reshape(-1, 7)

    def fk():
        pg.arm.forward_kinematics(flat, link="rake_head")

    def physics():
        for _ in range(n):
            space = pymunk.Space()
            toy = pymunk.Body(0.05, 1e-5)
            toy.position = (0.43, -0.10)
            rake = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
            rake.position = (0.48, -0.30)
            space.add(toy, pymunk.Circle(toy, 0.03), rake, pymunk.Segment(rake, (0, -0.1), (0, 0.1), 0.01))
            for _ in range(steps - 1):
                rake.velocity = (0.0, 0.01)
                space.step(0.01)

    return fk, physics


def _dmp_comparison(repeats: int) -> dict:
    from .motor import DMP

    dmp = DMP()
    generator = torch.Generator().manual_seed(1)
    y0 = torch.zeros(40, 7)
    goal = torch.randn(40, 7, generator=generator) * 0.3
    weights = torch.randn(40, 7, 4, generator=generator) * 50
    ours = _timed(lambda: dmp.rollout(y0, goal, weights), repeats)
    result = {"imagery_dmp": ours, "movement_primitives": None, "dmp_speedup_vs_movement_primitives": None}
    try:
        from movement_primitives.dmp import DMP as PeerDMP
    except ImportError:
        result["note"] = "movement_primitives not installed: pip install 'imagery[bench]'"
        return result
    peer = PeerDMP(n_dims=7, execution_time=dmp.duration, dt=dmp.dt, n_weights_per_dim=4)
    g, w = goal.double().numpy(), weights.double().numpy()

    def theirs():
        for k in range(40):
            peer.configure(start_y=np.zeros(7), goal_y=g[k])
            peer.set_weights(w[k].reshape(-1))
            peer.open_loop()

    peer_time = _timed(theirs, max(1, repeats // 4))
    result["movement_primitives"] = peer_time
    result["dmp_speedup_vs_movement_primitives"] = peer_time["median_s"] / ours["median_s"]
    return result


def _warm_worker(_: int) -> int:
    """Start-up work of a worker: imports, the arm's chains, the posture views."""
    import os

    from .playground import shared_playground

    shared_playground()
    return os.getpid()


def _experiment_throughput(workers: int, infants: int) -> tuple[float, float, float]:
    """(infants per second, worker start-up seconds, peak worker RSS in MB) on the quick experiment.

    Throughput is timed on warm workers (start-up measured apart), as in a long run
    where it is paid once per worker.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from .experiment import jobs, quick_config, run_job

    config = quick_config()
    todo = jobs(replace(config, infants=max(1, infants // len(config.ages) + 1)))[:infants]
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_warm_worker, range(workers)))
        warm = time.perf_counter()
        list(pool.map(run_job, [config] * len(todo), todo))
        elapsed = time.perf_counter() - warm
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return len(todo) / elapsed, warm - start, peak_kb / 1024


def measure(quick: bool = False, progress=print) -> dict:
    """Run every benchmark; returns the JSON-able figures."""
    torch.set_num_threads(1)
    repeats = 3 if quick else 10
    report: dict = {
        "machine": {"cpus": __import__("os").cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version(), "torch": torch.__version__, "threads": torch.get_num_threads()},
        "quick": quick,
    }
    progress("rollout batch against its floor ...")
    pg, samples, starts, batch, seen = _pibb_batch()
    fk, physics = _floor(pg, samples, starts)
    end_to_end, fk_time, physics_time = _timed(batch, repeats), _timed(fk, repeats), _timed(physics, repeats)
    report["pibb_batch_40_with_camera"] = _timed(seen, repeats)
    floor = fk_time["median_s"] + physics_time["median_s"]
    report["pibb_batch_40"] = end_to_end
    report["floor_fk"] = fk_time
    report["floor_physics"] = physics_time
    report["overhead_vs_bound"] = end_to_end["median_s"] / floor
    progress("DMP against movement_primitives ...")
    report.update(_dmp_comparison(repeats * 3))
    progress("a 22-month infant ...")
    from .infant import Infant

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
    progress("experiment throughput with 1 and 2 workers ...")
    n = 4 if quick else 8
    one, start_one, rss_one = _experiment_throughput(1, n)
    two, start_two, rss_two = _experiment_throughput(2, n)
    report["experiment_infants_per_second_1_worker"] = one
    report["experiment_infants_per_second_2_workers"] = two
    report["experiment_speedup_2_workers"] = two / one
    report["experiment_infants_measured"] = n
    report["worker_startup_seconds"] = max(start_one, start_two)
    report["worker_peak_rss_mb"] = max(rss_one, rss_two)
    return report


def main(quick: bool = False, json_path: str | None = None) -> int:
    if json_path is not None:
        target = Path(json_path)
        if not (target.parent if str(target.parent) else Path(".")).is_dir():
            raise ValueError(f"--json {target}: folder {target.parent} does not exist")
    report = measure(quick)
    rows = [
        ("overhead_vs_bound (40-rollout PI^BB batch / floor)", f"{report['overhead_vs_bound']:.2f}"),
        ("  batch, median [min, max] s", f"{report['pibb_batch_40']['median_s']:.3f} [{report['pibb_batch_40']['min_s']:.3f}, {report['pibb_batch_40']['max_s']:.3f}]"),
        ("  floor: FK + bare pymunk, s", f"{report['floor_fk']['median_s']:.3f} + {report['floor_physics']['median_s']:.3f}"),
        ("  with the camera's views, s", f"{report['pibb_batch_40_with_camera']['median_s']:.3f}"),
        ("dmp_speedup_vs_movement_primitives", "n/a" if report["dmp_speedup_vs_movement_primitives"] is None else f"{report['dmp_speedup_vs_movement_primitives']:.0f}x"),
        ("infant_seconds (22 months, seed 0)", f"{report['infant_seconds']:.2f} ({report['infant']['rollouts']} rollouts)"),
        ("rollouts_per_second", f"{report['rollouts_per_second']:.0f}"),
        ("experiment infants/s, 1 worker", f"{report['experiment_infants_per_second_1_worker']:.2f}"),
        ("experiment infants/s, 2 workers", f"{report['experiment_infants_per_second_2_workers']:.2f} (x{report['experiment_speedup_2_workers']:.2f})"),
        ("worker start-up, s", f"{report['worker_startup_seconds']:.1f}"),
        ("worker peak RSS, MB", f"{report['worker_peak_rss_mb']:.0f}"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    if json_path is not None:
        with tempfile.NamedTemporaryFile("w", dir=Path(json_path).parent or ".", delete=False, suffix=".tmp") as f:
            json.dump(report, f, indent=2)
        Path(f.name).replace(json_path)
        print(f"wrote {json_path}")
    return 0
