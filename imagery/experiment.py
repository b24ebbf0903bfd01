"""The two simulations (the main job): populations of infants developed and tested per condition.

Simulation 1, IM maturation (``im``)
    Infants of 14, 16, 18, 20, 22 months (2..6 IM detectors), each developed (stage A),
    trained for :attr:`ExperimentConfig.im_training_trials` trials and tested on
    postures 1 and 4, as a reactive and as a planning child.
Simulation 2, planning maturation (``planning``)
    Infants with all six detectors; the number of training trials stands for age:
    0, 2, 4, 6, 8, 10 trials = 12, 14, 16, 18, 20, 22 months
    (:data:`TRIALS_AGE`).  The same developed infants are trained afresh for every
    level (a repeated-measures design: only the practice differs between levels).

The unit of work is one simulated infant (a :class:`Job`): developed once, saved as
``checkpoints/<simulation>-<age>m-<index>.safetensors``, then every condition it
takes part in starts from that developed state (train, then test).  Its results go
to ``results/<name>.json`` next to the checkpoint, written atomically after it.
Each infant's seed derives from the experiment's seed, its simulation, age and
index, so results are identical whatever the number of workers, their order or
the backend (local processes or a Dask cluster), and ``--resume`` can keep every
finished infant.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .checkpoint import atomic_path
from .config import AGES, ConfigError, InfantConfig, from_dict, to_dict

__all__ = ["ExperimentConfig", "ExperimentInterrupted", "Job", "jobs", "load_config", "quick_config", "run", "run_job", "summarise", "TRIALS_AGE"]

SIMULATIONS = ("im", "planning")
CHILDREN = ("reactive", "planning")
POSTURES = (1, 4)
#: Simulation 2: training trials standing for age (months).
TRIALS_AGE = {0: 12, 2: 14, 4: 16, 6: 18, 8: 20, 10: 22}
#: Rat-Fischer, O'Regan & Fagard (2012): with a spatial gap between toy and rake,
#: the first spontaneous successes appear at 18 months.
INFANT_ONSET_MONTHS = 18
SUMMARY_COLUMNS = (
    "simulation", "age_months", "im_detectors", "training_trials", "child", "posture",
    "n_infants", "success_rate", "ci_low", "ci_high",
    "hook_share", "one_move_share", "one_move", "hook_then_pull", "other_sequence",
)


@dataclass(frozen=True)
class ExperimentConfig:
    """The experiment: who is simulated, how often, and with what infant."""

    seed: int = 0
    #: Infants per condition (simulation 1: per age; simulation 2: the population).
    infants: int = 20
    ages: tuple[int, ...] = (14, 16, 18, 20, 22)
    im_training_trials: int = 10
    training_levels: tuple[int, ...] = (0, 2, 4, 6, 8, 10)
    #: Test trials per infant and condition.
    tests: int = 10
    infant: InfantConfig = field(default_factory=InfantConfig)

    def __post_init__(self):
        for name in ("seed", "im_training_trials", "tests"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"experiment.{name} must be an integer >= 0, got {value!r}")
        if isinstance(self.infants, bool) or not isinstance(self.infants, int) or self.infants < 1:
            raise ConfigError(f"experiment.infants must be an integer >= 1, got {self.infants!r}")
        if self.tests < 1:
            raise ConfigError("experiment.tests must be >= 1")
        if not self.ages or any(a not in AGES for a in self.ages) or len(set(self.ages)) != len(self.ages):
            raise ConfigError(f"experiment.ages must be distinct ages among {', '.join(map(str, AGES))}, got {list(self.ages)}")
        if not self.training_levels or any(t not in TRIALS_AGE for t in self.training_levels) or len(set(self.training_levels)) != len(self.training_levels):
            raise ConfigError(f"experiment.training_levels must be distinct values among {', '.join(map(str, TRIALS_AGE))}, got {list(self.training_levels)}")


def quick_config(seed: int = 0) -> ExperimentConfig:
    """A small experiment for tests and CI: every condition, few infants, short play."""
    from .config import DevelopmentConfig

    development = DevelopmentConfig(max_exploration_batches=12, epochs=4, min_epochs=2)
    return ExperimentConfig(seed=seed, infants=2, tests=4, infant=InfantConfig(development=development))


def load_config(path: str | Path) -> ExperimentConfig:
    """Read an experiment config from TOML (keys as :class:`ExperimentConfig`; ``[infant.development]`` etc.)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: cannot read config ({error})") from None
    try:
        return from_dict(ExperimentConfig, data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def dump_toml(config) -> str:
    """A config as TOML text (tables for nested dataclasses)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(v)

    lines: list[str] = []

    def table(data: dict, name: str):
        scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
        if name:
            lines.append(f"\n[{name}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in data.items():
            if isinstance(v, dict):
                table(v, f"{name}.{k}" if name else k)

    table(to_dict(config), "")
    return "\n".join(lines).lstrip() + "\n"


@dataclass(frozen=True)
class Job:
    """One simulated infant of the experiment."""

    simulation: str
    age_months: int
    index: int
    seed: int

    @property
    def name(self) -> str:
        return f"{self.simulation}-{self.age_months}m-{self.index:03d}"


def infant_seed(seed: int, simulation: str, age: int, index: int) -> int:
    digest = hashlib.sha256(f"imagery|{seed}|{simulation}|{age}|{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def jobs(config: ExperimentConfig) -> list[Job]:
    """Every simulated infant of the experiment, in a fixed order."""
    out = [Job("im", age, i, infant_seed(config.seed, "im", age, i)) for age in config.ages for i in range(config.infants)]
    out += [Job("planning", 22, i, infant_seed(config.seed, "planning", 22, i)) for i in range(config.infants)]
    return out


def conditions(config: ExperimentConfig, job: Job) -> list[tuple[int, str, int]]:
    """(training trials, child, posture) of every condition an infant takes part in."""
    levels = (config.im_training_trials,) if job.simulation == "im" else config.training_levels
    return [(t, child, posture) for t in levels for child in CHILDREN for posture in POSTURES]


def _atomic_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: never half a file."""
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def run_job(config: ExperimentConfig, job: Job) -> tuple[dict, bytes]:
    """Develop and test one infant: (its results, its checkpoint's bytes).  Runs in a worker.

    The worker touches no shared files: the caller writes what it returns, so a
    Dask worker needs no access to the output folder and a killed worker leaves
    nothing half-written.
    """
    import torch

    from . import sequencing
    from .abilities import abilities
    from .infant import Infant

    torch.set_num_threads(1)  # small tensors: one thread per worker process is fastest
    infant = Infant(job.age_months, job.seed, config.infant).develop()
    can = abilities(infant)
    with tempfile.TemporaryDirectory(prefix="imagery-") as scratch:
        checkpoint = infant.save(Path(scratch) / f"{job.name}.safetensors")
        results = []
        for trials, child, posture in conditions(config, job):
            subject = Infant.load(checkpoint)  # every condition starts from the developed infant
            sequencing.train(subject, child, posture, trials)
            outcome = sequencing.test(subject, child, posture, config.tests)
            results.append({
                "training_trials": trials, "child": child, "posture": posture, "successes": outcome.successes, "tests": outcome.trials,
                "paths": outcome.paths(),
            })
        data = checkpoint.read_bytes()
    record = {
        "job": job.name, "simulation": job.simulation, "age_months": job.age_months, "index": job.index, "seed": job.seed,
        "im_detectors": len(infant.im_detectors), "skills": [s.event for s in infant.skills], "results": results,
        "abilities": {
            "has_hook": can["has_hook"], "one_move_posture4": can["one_move_posture4"],
            "posture4": can["posture4"], "discarded": len(infant.discarded),
        },
    }
    return record, data


def store(out: Path, record: dict, data: bytes) -> None:
    """Write one finished infant: its checkpoint, then its results (each atomically)."""
    name = record["job"]
    _atomic_bytes(out / "checkpoints" / f"{name}.safetensors", data)
    _atomic_bytes(out / "results" / f"{name}.json", json.dumps(record, sort_keys=True).encode())


def finished(out: Path, job: Job) -> dict | None:
    """The saved results of ``job`` if it finished and its files are valid, else None."""
    from .checkpoint import CheckpointError
    from .infant import FORMAT_VERSION
    from . import checkpoint as ckpt

    path = out / "results" / f"{job.name}.json"
    try:
        record = json.loads(path.read_text())
        ckpt.read(out / "checkpoints" / f"{job.name}.safetensors", FORMAT_VERSION)
    except (OSError, ValueError, CheckpointError):
        return None
    if not isinstance(record, dict) or record.get("seed") != job.seed or record.get("job") != job.name:
        return None
    return record


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # The bounds are exactly 0 and 1 at the ends (rounding would leave 1e-16 off).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def summarise(config: ExperimentConfig, records: list[dict]) -> list[dict]:
    """One row per condition: success rate over all test trials of its infants, with a Wilson 95% CI.

    The interval pools the test trials of the condition's infants (n_infants x tests).
    ``hook_share`` and ``one_move_share`` are the shares of its infants that own a hook
    (a skill that leaves the toy, from posture 4, where their pull retrieves it) and
    a single skill that solves posture 4 (:mod:`imagery.abilities`); ``one_move``,
    ``hook_then_pull`` and ``other_sequence`` count its successful test trials by the
    path that reached the toy (:meth:`imagery.sequencing.TrialResult.paths`).
    """
    from .sequencing import PATHS

    rows: dict[tuple, dict] = {}
    for record in sorted(records, key=lambda r: r["job"]):
        for result in record["results"]:
            if record["simulation"] == "im":
                age, detectors = record["age_months"], record["im_detectors"]
            else:
                age, detectors = TRIALS_AGE[result["training_trials"]], 6
            key = (record["simulation"], age, result["training_trials"], result["child"], result["posture"])
            row = rows.setdefault(key, {"detectors": detectors, "infants": 0, "successes": 0, "tests": 0, "hooks": 0, "one_moves": 0, "paths": {}})
            row["infants"] += 1
            row["successes"] += result["successes"]
            row["tests"] += result["tests"]
            row["hooks"] += bool(record["abilities"]["has_hook"])
            row["one_moves"] += bool(record["abilities"]["one_move_posture4"])
            for path, n in result["paths"].items():
                row["paths"][path] = row["paths"].get(path, 0) + n
    table = []
    order = {s: i for i, s in enumerate(SIMULATIONS)}
    for key in sorted(rows, key=lambda k: (order[k[0]], k[1], k[3], k[4])):
        simulation, age, trials, child, posture = key
        row = rows[key]
        low, high = wilson(row["successes"], row["tests"])
        table.append({
            "simulation": simulation, "age_months": age, "im_detectors": AGES.get(age, 6) if simulation == "im" else 6,
            "training_trials": trials, "child": child, "posture": posture, "n_infants": row["infants"],
            "success_rate": round(row["successes"] / row["tests"], 4), "ci_low": round(low, 4), "ci_high": round(high, 4),
            "hook_share": round(row["hooks"] / row["infants"], 4), "one_move_share": round(row["one_moves"] / row["infants"], 4),
            **{path.replace(" ", "_"): row["paths"].get(path, 0) for path in PATHS},
        })
    return table


def write_summary(out: Path, table: list[dict]) -> Path:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(table)
    _atomic_bytes(out / "summary.csv", text.getvalue().encode())
    return out / "summary.csv"


STEP_COLUMNS = ("child", "posture", "from_months", "to_months", "step", "ci_low", "ci_high", "n_from", "n_to")


def onset_steps(records: list[dict], posture: int = 4, draws: int = 2000, seed: int = 0) -> list[dict]:
    """Simulation 1's step in success between consecutive ages, per child, with a 95% interval.

    The step is the difference of the two ages' success rates (every infant has the
    same number of tests, so the rate is the mean of its infants' rates).  The
    interval is a percentile bootstrap over infants, resampled within each age: test
    trials of one infant are not independent (they share its skills), so infants are
    the unit, not trials.
    """
    import random

    by_age: dict[tuple[str, int], list[float]] = {}
    for record in records:
        if record["simulation"] != "im":
            continue
        for result in record["results"]:
            if result["posture"] == posture:
                by_age.setdefault((result["child"], record["age_months"]), []).append(result["successes"] / result["tests"])
    rng = random.Random(seed)
    rows = []
    for child in CHILDREN:
        ages = sorted(age for c, age in by_age if c == child)
        for a, b in zip(ages, ages[1:]):
            x, y = by_age[child, a], by_age[child, b]
            boot = sorted(
                sum(rng.choices(y, k=len(y))) / len(y) - sum(rng.choices(x, k=len(x))) / len(x) for _ in range(draws)
            )
            rows.append({
                "child": child, "posture": posture, "from_months": a, "to_months": b,
                "step": round(sum(y) / len(y) - sum(x) / len(x), 4),
                "ci_low": round(boot[int(0.025 * draws)], 4), "ci_high": round(boot[int(0.975 * draws) - 1], 4),
                "n_from": len(x), "n_to": len(y),
            })
    return rows


def write_steps(out: Path, rows: list[dict]) -> Path:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=STEP_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    _atomic_bytes(out / "steps.csv", text.getvalue().encode())
    return out / "steps.csv"


def figure(table: list[dict]):
    """Success against age per hypothesis, child and posture, with the infants' onset marked."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2))
    axes = fig.subplots(1, 2, sharey=True)
    titles = {"im": "Simulation 1: IM maturation (detectors = age)", "planning": "Simulation 2: planning maturation (training = age)"}
    styles = {("reactive", 1): ("tab:blue", "--"), ("planning", 1): ("tab:orange", "--"), ("reactive", 4): ("tab:blue", "-"), ("planning", 4): ("tab:orange", "-")}
    for ax, simulation in zip(axes, SIMULATIONS):
        for (child, posture), (colour, line) in styles.items():
            rows = [r for r in table if r["simulation"] == simulation and r["child"] == child and r["posture"] == posture]
            if not rows:
                continue
            ages = [r["age_months"] for r in rows]
            ax.fill_between(ages, [r["ci_low"] for r in rows], [r["ci_high"] for r in rows], color=colour, alpha=0.12, linewidth=0)
            label = f"{child} child, posture {posture} ({'tool behind toy' if posture == 1 else 'tool far from toy'})"
            ax.plot(ages, [r["success_rate"] for r in rows], line, color=colour, marker="o", label=label)
        ax.axvline(INFANT_ONSET_MONTHS, color="k", linestyle=":", linewidth=1)
        ax.text(INFANT_ONSET_MONTHS + 0.1, 0.02, "infants: first successes\nwith a spatial gap (18 m)", fontsize=8, va="bottom")
        ax.set_title(titles[simulation], fontsize=10)
        ax.set_xlabel("age (months)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (95% CI)")
    handles, labels = next((ax.get_legend_handles_labels() for ax in axes if ax.get_legend_handles_labels()[0]), ([], []))
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    return fig


class ExperimentInterrupted(Exception):
    """Ctrl-C: the run stopped cleanly; every finished infant is kept."""


def prepare(config: ExperimentConfig, out: Path, resume: bool) -> list[Job]:
    """Check the output folder and the config before any work: the jobs still to do."""
    config_path = out / "config.toml"
    text = dump_toml(config)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if resume:
        if config_path.exists() and config_path.read_text() != text:
            raise ConfigError(f"--resume: {config_path} holds another configuration; resume with the same options or use another --out")
    elif config_path.exists() or (out / "results").exists():
        raise ConfigError(f"--out {out}: already holds an experiment; add --resume to continue it or choose another folder")
    try:
        for folder in (out, out / "checkpoints", out / "results"):
            folder.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise ConfigError(f"--out {out}: cannot write there ({error.strerror or error})") from None
    _atomic_bytes(config_path, text.encode())
    return jobs(config)


def _exit_with_parent() -> None:
    """Worker initializer: end this worker if the run that started it dies (SIGKILL, OOM).

    A killed parent cannot shut its pool down; without this its workers would go on
    computing infants nobody will store.
    """
    import threading

    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="imagery-exit-with-parent").start()


def _local(config, todo, workers, on_done, retries=1):
    """Run jobs on local worker processes; a worker that dies costs only its own infant.

    A dead worker breaks the whole pool, so every unfinished job comes back broken;
    those are rerun one at a time in a pool of their own, where a death can only be
    their own (retried ``retries`` times, then reported).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")  # fork is unsafe once torch has started threads

    def pool_run(jobs_, size):
        broken = []
        with ProcessPoolExecutor(max_workers=size, mp_context=context, initializer=_exit_with_parent) as pool:
            futures = {pool.submit(run_job, config, job): job for job in jobs_}
            try:
                for future in as_completed(futures):
                    try:
                        on_done(*future.result())
                    except BrokenProcessPool:
                        broken.append(futures[future])
            except KeyboardInterrupt:
                pool.shutdown(wait=False, cancel_futures=True)
                raise ExperimentInterrupted() from None
        return broken

    failed: dict[str, str] = {}
    for job in pool_run(todo, min(workers, len(todo))):
        for _ in range(retries + 1):
            if not pool_run([job], 1):
                break
        else:
            failed[job.name] = "its worker process died"
    return failed


def _dask(config, todo, scheduler, on_done, retries=1):
    from dask.distributed import Client, as_completed

    failed: dict[str, str] = {}
    with Client(scheduler, timeout="30s") as client:
        futures = {client.submit(run_job, config, job, key=f"imagery-{job.name}-{job.seed}", retries=retries, pure=False): job for job in todo}
        try:
            for future in as_completed(futures):
                job = futures[future]
                try:
                    on_done(*future.result())
                except Exception as error:  # a worker lost or a task error: only this infant is lost
                    failed[job.name] = f"{type(error).__name__}: {error}"
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise ExperimentInterrupted() from None
    return failed


def run(config: ExperimentConfig, out: str | Path, workers: int = 1, scheduler: str | None = None,
        resume: bool = False, progress: bool = True) -> dict:
    """Run (or resume) the experiment into ``out``; returns {"table", "failed", "done", "skipped"}."""
    from tqdm import tqdm

    out = Path(out)
    every = prepare(config, out, resume)
    records = {}
    for job in every:
        record = finished(out, job) if resume else None
        if record is not None:
            records[job.name] = record
    # Longest first (simulation 2's infants take part in 24 conditions): better load balance.
    todo = sorted((job for job in every if job.name not in records), key=lambda job: job.simulation != "planning")
    skipped = len(records)
    bar = tqdm(total=len(every), initial=skipped, unit="infant", desc="infants", disable=not progress, dynamic_ncols=True)

    def on_done(record, data):
        store(out, record, data)
        records[record["job"]] = record
        bar.update(1)

    try:
        if not todo:
            failed = {}
        elif scheduler:
            failed = _dask(config, todo, scheduler, on_done)
        else:
            failed = _local(config, todo, workers, on_done)
    finally:
        bar.close()
    if not records:  # nothing finished: no summary to write, say why instead
        return {"table": [], "failed": failed, "done": 0, "skipped": 0}
    table = summarise(config, list(records.values()))
    write_summary(out, table)
    write_steps(out, onset_steps(list(records.values())))
    fig = figure(table)
    with atomic_path(out / "figure.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return {"table": table, "failed": failed, "done": len(records) - skipped, "skipped": skipped, "records": list(records.values())}
