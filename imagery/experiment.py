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

A run folder describes itself: ``config.toml`` (with the imagery version that
wrote it), and in every results file the whole config, the version and the
SHA-256 of the infant's checkpoint.  ``--resume`` keeps a finished infant only if
all of it matches this run and its checkpoint is the infant its name says (loaded
and validated); anything else is refused, naming the file, before anything is
written.  An infant that fails is reported (its error, the command that reruns
it) while the others go on; Ctrl-C or SIGTERM stops the workers at once and keeps
every infant that finished.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import signal
import tempfile
import threading
import time
import tomllib
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from . import limits, sequencing
from .checkpoint import atomic_path, probe_writable
from .config import AGES, ConfigError, InfantConfig, from_dict, to_dict
from .events import EVENTS
from .limits import show

__all__ = ["ExperimentConfig", "ExperimentInterrupted", "Job", "ResumeError", "jobs", "load_config", "quick_config", "run", "run_job", "summarise", "TRIALS_AGE"]

SIMULATIONS = ("im", "planning")
CHILDREN = sequencing.CHILDREN
POSTURES = sequencing.TEST_POSTURES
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
                raise ConfigError(f"experiment.{name} must be an integer >= 0, got {show(value)}")
        if isinstance(self.infants, bool) or not isinstance(self.infants, int) or self.infants < 1:
            raise ConfigError(f"experiment.infants must be an integer >= 1, got {show(self.infants)}")
        if self.tests < 1:
            raise ConfigError("experiment.tests must be >= 1")
        for name in ("ages", "training_levels"):  # lists from Python callers (TOML gives tuples)
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        # The documented maxima (imagery.limits), before a job list or a folder exists.
        for name, bound in (("seed", 2**63 - 1), ("infants", limits.MAX_INFANTS), ("tests", limits.MAX_TESTS), ("im_training_trials", limits.MAX_TRIALS)):
            if getattr(self, name) > bound:
                raise ConfigError(f"experiment.{name} must be <= {bound} (imagery.limits), got {getattr(self, name)}")
        if not isinstance(self.ages, tuple) or not self.ages or any(a not in AGES for a in self.ages) or len(set(self.ages)) != len(self.ages):
            raise ConfigError(f"experiment.ages must be distinct ages among {', '.join(map(str, AGES))}, got {show(self.ages)}")
        if not isinstance(self.training_levels, tuple) or not self.training_levels or any(t not in TRIALS_AGE for t in self.training_levels) or len(set(self.training_levels)) != len(self.training_levels):
            raise ConfigError(f"experiment.training_levels must be distinct values among {', '.join(map(str, TRIALS_AGE))}, got {show(self.training_levels)}")
        if not isinstance(self.infant, InfantConfig):
            raise ConfigError(f"experiment.infant must be an InfantConfig, got {show(self.infant)}")
        try:
            limits.check_infant(self.infant, "infant")
            limits.check_batch("tests (one batch per condition)", self.tests, self.infant.camera.resolution)
        except limits.LimitError as error:
            raise ConfigError(str(error)) from None


def quick_config(seed: int = 0) -> ExperimentConfig:
    """A small experiment for tests and CI: every condition, few infants, short play."""
    from .config import DevelopmentConfig

    development = DevelopmentConfig(max_exploration_batches=12, epochs=4, min_epochs=2)
    return ExperimentConfig(seed=seed, infants=2, tests=4, infant=InfantConfig(development=development))


def load_config(path: str | Path) -> ExperimentConfig:
    """Read an experiment config from TOML (keys as :class:`ExperimentConfig`; ``[infant.development]`` etc.)."""
    path = Path(path)
    try:
        if path.stat().st_size > limits.MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: {path.stat().st_size} bytes, more than any config (at most {limits.MAX_CONFIG_BYTES})")
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: cannot read config ({getattr(error, 'strerror', None) or error})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deep)") from None
    try:
        return from_dict(ExperimentConfig, data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None


def dump_toml(config) -> str:
    """A config as TOML text (tables for nested dataclasses), written by tomli-w."""
    import tomli_w

    return tomli_w.dumps(to_dict(config))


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
            if not infant.skills:  # play found no event: nothing to do but fail every test
                results.append({
                    "training_trials": trials, "child": child, "posture": posture, "successes": 0, "tests": config.tests,
                    "paths": dict.fromkeys(sequencing.PATHS, 0),
                })
                continue
            subject = Infant.load(checkpoint)  # every condition starts from the developed infant
            sequencing.train(subject, child, posture, trials)
            outcome = sequencing.evaluate(subject, child, posture, config.tests)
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


def identify(config: ExperimentConfig, record: dict, data: bytes) -> dict:
    """``record`` with what makes the run folder self-describing: the config and the imagery
    version that produced the infant, and its checkpoint's SHA-256 (added by the caller, so
    every backend records the same)."""
    from . import __version__

    return record | {"config": to_dict(config), "imagery_version": __version__, "checkpoint_sha256": hashlib.sha256(data).hexdigest()}


def store(out: Path, record: dict, data: bytes) -> None:
    """Write one finished infant: its checkpoint, then its results (each atomically)."""
    name = record["job"]
    _atomic_bytes(out / "checkpoints" / f"{name}.safetensors", data)
    _atomic_bytes(out / "results" / f"{name}.json", json.dumps(record, sort_keys=True, allow_nan=False).encode())


class ResumeError(ConfigError):
    """``--resume`` found a file it must not keep (another config, another version, damaged, not the
    infant its name says); nothing was written.  The message names the file and the reason."""


def _first_difference(theirs, ours, where: str = ""):
    """(dotted field, their value, our value) of the first difference between two plain configs."""
    if isinstance(theirs, dict) and isinstance(ours, dict):
        for key in sorted(set(theirs) | set(ours), key=str):
            a, b = theirs.get(key, "(absent)"), ours.get(key, "(absent)")
            if a != b:
                return _first_difference(a, b, f"{where}.{key}" if where else str(key))
    return where or "config", theirs, ours


def _integer(value, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def check_record(path: Path, record, config: ExperimentConfig, job: Job) -> dict:
    """A results file's record, validated as if hostile: every key the experiment uses, by type,
    range and consistency with ``job`` and ``config``.  Extra keys are allowed (and kept).
    Raises :class:`ResumeError` naming the file and the field."""
    from . import __version__
    from .events import EVENTS
    from .infant import N_DMPS

    def bad(why: str) -> ResumeError:
        return ResumeError(f"--resume: {path}: {why}")

    if not isinstance(record, dict):
        raise bad(f"not a results record (a JSON {type(record).__name__})")
    for key in ("job", "simulation", "age_months", "index", "seed", "im_detectors", "skills", "results", "config", "imagery_version", "checkpoint_sha256"):
        if key not in record:
            hint = " (a run from before runs recorded their config and version?)" if key in ("config", "imagery_version", "checkpoint_sha256") else ""
            raise bad(f"no '{key}' field{hint}")
    if record["imagery_version"] != __version__:
        raise bad(f"produced by imagery {show(record['imagery_version'])}, this is imagery {__version__}; finish that run with that version, or use another --out")
    if record["config"] != to_dict(config):
        field, theirs, ours = _first_difference(record["config"], to_dict(config))
        raise bad(f"produced by another configuration ({field} = {show(theirs)} there, {show(ours)} here); resume with the same options, or use another --out")
    identity = {"job": job.name, "simulation": job.simulation, "age_months": job.age_months, "index": job.index, "seed": job.seed}
    for key, value in identity.items():
        if record[key] != value or isinstance(record[key], bool):
            raise bad(f"{key} is {show(record[key])}, but this file is for {job.name} ({key} {value!r})")
    if record["im_detectors"] != AGES[job.age_months] or isinstance(record["im_detectors"], bool):
        raise bad(f"im_detectors is {show(record['im_detectors'])}, a {job.age_months}-month infant has {AGES[job.age_months]}")
    skills = record["skills"]
    if not isinstance(skills, list) or len(skills) > N_DMPS or not all(isinstance(e, str) and e in EVENTS for e in skills):
        raise bad(f"skills must be a list of at most {N_DMPS} events, got {show(skills)}")
    if not isinstance(record["checkpoint_sha256"], str) or not re.fullmatch(r"[0-9a-f]{64}", record["checkpoint_sha256"]):
        raise bad(f"checkpoint_sha256 is not a SHA-256, got {show(record['checkpoint_sha256'])}")
    results = record["results"]
    wanted = conditions(config, job)
    if not isinstance(results, list) or len(results) != len(wanted):
        raise bad(f"results must be a list of {len(wanted)} conditions, got {show(results)}")
    seen = set()
    for i, result in enumerate(results):
        where = f"results[{i}]"
        if not isinstance(result, dict):
            raise bad(f"{where} must be an object, got {show(result)}")
        for key in ("training_trials", "child", "posture", "successes", "tests"):
            if key not in result:
                raise bad(f"{where} has no '{key}' field")
        condition = (result["training_trials"], result["child"], result["posture"])
        if condition not in wanted or any(isinstance(x, bool) for x in condition) or condition in seen:
            raise bad(f"{where} is condition {show(condition)}, not one of this infant's (or twice)")
        seen.add(condition)
        if result["tests"] != config.tests or isinstance(result["tests"], bool):
            raise bad(f"{where}.tests is {show(result['tests'])}, this run tests {config.tests} times")
        if not _integer(result["successes"], 0, config.tests):
            raise bad(f"{where}.successes must be an integer in [0, tests = {config.tests}], got {show(result['successes'])}")
        # summarise counts successes by path and infants by ability: both are required.
        paths = result.get("paths")
        if not (isinstance(paths, dict) and all(isinstance(k, str) and _integer(v, 0, config.tests) for k, v in paths.items())
                and sum(paths.values()) <= result["successes"]):
            raise bad(f"{where}.paths must count at most its {result['successes']} successes by path, got {show(paths)}")
    abilities = record.get("abilities")
    if not isinstance(abilities, dict) or any(not isinstance(abilities.get(k), bool) for k in ("has_hook", "one_move_posture4")):
        raise bad(f"abilities must be an object whose has_hook and one_move_posture4 are true or false, got {show(abilities)}")
    return record


def _read_record(path: Path):
    from .checkpoint import parse_json

    try:
        size = path.stat().st_size
        if size > limits.MAX_RESULTS_BYTES:
            raise ResumeError(f"--resume: {path}: {size} bytes, more than any results file (at most {limits.MAX_RESULTS_BYTES})")
        return parse_json(path.read_bytes(), "it")
    except OSError as error:
        raise ResumeError(f"--resume: {path}: cannot read it ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise ResumeError(f"--resume: {path}: not a results file (not UTF-8 JSON)") from None
    except ResumeError:
        raise
    except ValueError as error:
        raise ResumeError(f"--resume: {path}: {error} (damaged?)") from None


def finished(out: Path, job: Job, config: ExperimentConfig) -> dict | None:
    """The saved results of ``job`` if it finished (``results/<name>.json`` exists), else None.

    A results file that exists must be whole and this run's: see :func:`check_record`;
    its checkpoint must be the one it records (SHA-256), load and validate
    (:meth:`~imagery.infant.Infant.load`), and be that infant (age, seed, config,
    developed, skills).  Otherwise :class:`ResumeError`: delete the two files to
    have the infant redone.
    """
    from .checkpoint import CheckpointError
    from .infant import Infant

    path = out / "results" / f"{job.name}.json"
    if not path.exists() and not path.is_symlink():
        return None
    record = check_record(path, _read_record(path), config, job)
    checkpoint = out / "checkpoints" / f"{job.name}.safetensors"
    redo = f"delete {path} to have {job.name} redone"
    try:
        data = checkpoint.read_bytes()
    except OSError as error:
        raise ResumeError(f"--resume: {checkpoint}: cannot read the checkpoint of {path.name} ({error.strerror or error}); {redo}") from None
    if hashlib.sha256(data).hexdigest() != record["checkpoint_sha256"]:
        raise ResumeError(f"--resume: {checkpoint} is not the checkpoint {path.name} was written with (SHA-256 differs: replaced or damaged); {redo}")
    try:
        infant = Infant.load(checkpoint)
    except CheckpointError as error:
        raise ResumeError(f"--resume: {error}; {redo}") from None
    identity = (infant.age_months, infant.seed, infant.config, infant.developed, [s.event for s in infant.skills])
    if identity != (job.age_months, job.seed, config.infant, True, record["skills"]):
        raise ResumeError(f"--resume: {checkpoint} is not the developed {job.name} (age, seed, config or skills differ); {redo}")
    return record


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (scipy's ``binomtest(...).proportion_ci``).

    No trials (``n == 0``) give the whole range (0, 1), which scipy refuses.
    """
    if isinstance(successes, bool) or isinstance(n, bool) or not 0 <= successes <= n:
        raise ValueError(f"wilson: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    interval = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(interval.low), float(interval.high)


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
            "simulation": simulation, "age_months": age, "im_detectors": AGES.get(age, len(EVENTS)) if simulation == "im" else len(EVENTS),
            "training_trials": trials, "child": child, "posture": posture, "n_infants": row["infants"],
            "success_rate": round(row["successes"] / row["tests"], 4), "ci_low": round(low, 4), "ci_high": round(high, 4),
            "hook_share": round(row["hooks"] / row["infants"], 4), "one_move_share": round(row["one_moves"] / row["infants"], 4),
            **{path.replace(" ", "_"): row["paths"].get(path, 0) for path in PATHS},
        })
    return table


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[dict]) -> Path:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    _atomic_bytes(path, text.getvalue().encode())
    return path


def write_summary(out: Path, table: list[dict]) -> Path:
    return _write_csv(out / "summary.csv", SUMMARY_COLUMNS, table)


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
    return _write_csv(out / "steps.csv", STEP_COLUMNS, rows)


def figure(table: list[dict]):
    """Success against age, one panel per simulation (rows) and posture (columns), with error bars.

    Each panel has the reactive and the planning child, each point its condition's
    success rate with its 95% Wilson interval as an error bar (the two children side by
    side, a little apart), and what infants do (Rat-Fischer et al. 2012) written in.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 7))
    axes = fig.subplots(2, 2, sharey=True, squeeze=False)
    rows = {"im": "Simulation 1: IM maturation\n(IM detectors grow with age)", "planning": "Simulation 2: planning maturation\n(training trials grow with age)"}
    columns = {1: "posture 1: tool behind toy", 4: "posture 4: tool far from toy"}
    infants = {1: "infants: succeed from 14 months", 4: "infants: first spontaneous\nsuccesses at 18 months"}
    styles = {"reactive": ("tab:blue", "o", -0.15), "planning": ("tab:orange", "s", 0.15)}
    for i, simulation in enumerate(SIMULATIONS):
        for j, posture in enumerate((1, 4)):
            ax = axes[i][j]
            for child, (colour, marker, shift) in styles.items():
                chosen = [r for r in table if r["simulation"] == simulation and r["child"] == child and r["posture"] == posture]
                if not chosen:
                    continue
                ages = [r["age_months"] + shift for r in chosen]
                rate = [r["success_rate"] for r in chosen]
                below = [r["success_rate"] - r["ci_low"] for r in chosen]
                above = [r["ci_high"] - r["success_rate"] for r in chosen]
                ax.errorbar(ages, rate, yerr=[below, above], color=colour, marker=marker, capsize=3, lw=1.5, label=f"{child} child")
            if posture == 4:
                ax.axvline(INFANT_ONSET_MONTHS, color="k", linestyle=":", linewidth=1)
            ax.text(0.02, 0.97, infants[posture], transform=ax.transAxes, fontsize=8, va="top", color="0.25")
            if i == 0:
                ax.set_title(columns[posture], fontsize=10)
            if j == 0:
                ax.set_ylabel(f"{rows[simulation]}\nsuccess rate (95% CI)", fontsize=9)
            ax.set_xlabel("age (months)", fontsize=9)
            ax.set_xticks(sorted(AGES) if simulation == "im" else sorted(TRIALS_AGE.values()))
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    handles, labels = next((ax.get_legend_handles_labels() for row in axes for ax in row if ax.get_legend_handles_labels()[0]), ([], []))
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9, frameon=False)
    return fig


class ExperimentInterrupted(Exception):
    """Ctrl-C or SIGTERM: the run stopped its workers; every finished infant is kept.

    ``signum`` is the signal (``signal.SIGINT`` or ``signal.SIGTERM``), ``kept`` the
    number of finished infants in the output folder.
    """

    def __init__(self, signum: int = signal.SIGINT, kept: int = 0):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum, self.kept = signum, kept


#: How long ``--scheduler`` may take to answer before the run is refused (seconds).
SCHEDULER_TIMEOUT = 10.0
#: How long stopped workers get to exit on SIGTERM before they are killed (seconds).
STOP_GRACE = 1.0


def _stale_temporaries(out: Path) -> list[Path]:
    """Temporaries a killed run left (``atomic_path``'s ``.<name>.<random>.tmp`` and the write probe)."""
    found = []
    for folder in (out, out / "checkpoints", out / "results"):
        if folder.is_dir():
            found += [p for p in folder.iterdir() if p.name.startswith(".") and (p.name.endswith(".tmp") or p.name.startswith(".imagery-probe-"))]
    return found


def check_output_folder(out: Path, flag: str = "--out") -> None:
    """``out`` can be created (or is a folder) and written to; creates nothing that stays."""
    if str(out).strip() == "":
        raise ConfigError(f"{flag}: empty path")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{flag} {out}: exists and is not a folder")
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{flag} {out}: {existing} is not a folder")
    try:
        probe_writable(existing)
    except OSError as error:
        raise ConfigError(f"{flag} {out}: cannot write there ({error.strerror or error})") from None


def _check_config_file(config_path: Path, config: ExperimentConfig) -> None:
    if not config_path.exists():
        return
    try:
        theirs = load_config(config_path)
    except ConfigError as error:
        raise ResumeError(f"--resume: {config_path} holds a configuration this imagery cannot read ({str(error)[:200]}); use another --out") from None
    if theirs != config:
        field, a, b = _first_difference(to_dict(theirs), to_dict(config))
        raise ResumeError(f"--resume: {config_path} holds another configuration ({field} = {show(a)} there, {show(b)} here); resume with the same options or use another --out")


def prepare(config: ExperimentConfig, out: Path, resume: bool) -> tuple[list[Job], dict[str, dict]]:
    """Check the output folder, the config and (on resume) every finished infant, then create the
    folder: (every job, the records kept).  Nothing is written before every check has passed."""
    from . import __version__

    config_path = out / "config.toml"
    check_output_folder(out)
    every = jobs(config)
    records: dict[str, dict] = {}
    if resume:
        _check_config_file(config_path, config)
        names = {job.name for job in every}
        if (out / "results").is_dir():
            for path in sorted((out / "results").iterdir()):
                if path.suffix == ".json" and not path.name.startswith(".") and path.stem not in names:
                    raise ResumeError(f"--resume: {path} is not an infant of this configuration; resume with the same options, or use another --out")
        for job in every:
            record = finished(out, job, config)
            if record is not None:
                records[job.name] = record
    elif config_path.exists() or (out / "results").exists():
        raise ConfigError(f"--out {out}: already holds an experiment; add --resume to continue it or choose another folder")
    try:
        for folder in (out, out / "checkpoints", out / "results"):
            folder.mkdir(parents=True, exist_ok=True)
        for stale in _stale_temporaries(out) if resume else ():
            stale.unlink(missing_ok=True)
        _atomic_bytes(config_path, f"# imagery {__version__}\n{dump_toml(config)}".encode())
    except OSError as error:
        raise ConfigError(f"--out {out}: cannot write there ({error.strerror or error})") from None
    return every, records


# -- stopping: signals, workers -------------------------------------------------------------


class _Stop(BaseException):
    """Raised in the main thread by SIGINT / SIGTERM while a run is in progress (a BaseException,
    so that no ``except Exception`` on the way mistakes it for a failing infant)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class _Signals:
    """SIGINT and SIGTERM stop the run; while finished work is being written they wait until it is whole."""

    def __init__(self):
        self.deferring = 0
        self.pending: int | None = None
        self.previous = {}

    def handle(self, signum, frame):
        if self.deferring:
            self.pending = self.pending or signum
            return
        raise _Stop(signum)

    @contextmanager
    def installed(self):
        if threading.current_thread() is not threading.main_thread():
            yield self  # signals can only be handled in the main thread: leave them alone
            return
        for signum in (signal.SIGINT, signal.SIGTERM):
            self.previous[signum] = signal.signal(signum, self.handle)
        try:
            yield self
        finally:
            for signum, handler in self.previous.items():
                signal.signal(signum, handler)

    @contextmanager
    def deferred(self):
        """Signals that arrive inside are raised on the way out, once the block is done."""
        self.deferring += 1
        try:
            yield
        finally:
            self.deferring -= 1
            if not self.deferring and self.pending is not None:
                signum, self.pending = self.pending, None
                raise _Stop(signum)


#: What a worker needs, imported once by the fork server that local workers are forked from.
_PRELOAD = ("torch", "pytorch_kinematics", "imagery.infant", "imagery.sequencing", "imagery.abilities")


def worker_context():
    """The start method of local workers: forked from a server that has imported torch and
    the model once (a worker then starts in a fraction of a second instead of importing
    them anew, and the server has started no threads, so forking it is safe), or spawned
    where there is no fork server (Windows)."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(_PRELOAD))
    return context


def _worker_init(environment: dict[str, str] | None = None) -> None:
    """Worker initializer.  The run's environment, as a spawned worker would have it (a fork
    server keeps the one it started with).  Ctrl-C reaches the whole process group: the parent
    handles it (it stops the workers); a worker that took it would report it as the result of
    its infant and go on to the next one.  And: end this worker if the run that started it dies
    (SIGKILL, OOM): a killed parent cannot shut its pool down, and its workers would go on
    computing infants nobody will store."""
    if environment is not None:
        os.environ.clear()
        os.environ.update(environment)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="imagery-exit-with-parent").start()


def _stop_workers(pool) -> None:
    """Stop a ProcessPoolExecutor's workers now (SIGTERM, then SIGKILL after :data:`STOP_GRACE`)."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # CPython's pool keeps them there
    for process in processes:
        try:
            process.terminate()
        except (OSError, ValueError, AttributeError):
            pass
    deadline = time.monotonic() + STOP_GRACE
    for process in processes:
        try:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join(5.0)
        except (OSError, ValueError, AttributeError, AssertionError):
            pass


def _reason(error: BaseException) -> str:
    """An infant's error as one short line."""
    text = " ".join(str(error).split()) or "(no message)"
    text = text if len(text) <= 300 else text[:297] + "..."
    return f"{type(error).__name__}: {text}"


def _store_or_fail(on_done, result, job, failed: dict) -> None:
    """Store a finished infant; results that cannot be stored (not JSON-able, NaN) fail that infant
    alone.  A disk that cannot be written to (OSError) stops the run."""
    try:
        on_done(*result)
    except (TypeError, ValueError) as error:
        failed[job.name] = f"its results cannot be stored ({_reason(error)})"


def _local(config, todo, workers, on_done, signals, retries=1):
    """Run jobs on local worker processes; a failing infant or a dying worker costs only that infant.

    A job that raises is recorded in ``failed`` and the others go on.  A dead worker
    breaks the whole pool, so every unfinished job comes back broken; those are rerun
    one at a time in a pool of their own, where a death can only be their own
    (retried ``retries`` times, then reported).  On a signal the workers are stopped
    at once and whatever finished is stored.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    context = worker_context()
    failed: dict[str, str] = {}

    def pool_run(jobs_, size):
        broken = []
        handled = set()
        pool = ProcessPoolExecutor(max_workers=size, mp_context=context, initializer=_worker_init, initargs=(dict(os.environ),))
        futures = {}
        try:
            for job in jobs_:
                futures[pool.submit(run_job, config, job)] = job
            for future in as_completed(futures):
                job = futures[future]
                handled.add(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken.append(job)
                    continue
                except Exception as error:  # this infant failed; the others go on
                    failed[job.name] = _reason(error)
                    continue
                _store_or_fail(on_done, result, job, failed)
        except _Stop:
            with signals.deferred():  # a second Ctrl-C waits for this
                _stop_workers(pool)
                for future, job in futures.items():  # finished, but not yet stored: keep them
                    if future not in handled and future.done() and not future.cancelled() and future.exception() is None:
                        on_done(*future.result())
            raise
        except BaseException:
            _stop_workers(pool)
            raise
        finally:
            with signals.deferred():  # a pool shut down half way would leak its semaphores
                pool.shutdown(wait=True, cancel_futures=True)
        return broken

    for job in pool_run(todo, min(workers, len(todo))):
        for _ in range(retries + 1):
            if not pool_run([job], 1):  # finished, or failed with an error of its own
                break
        else:
            failed[job.name] = "its worker process died"
    return failed


def connect(scheduler: str):
    """A Dask client for ``scheduler``, or :class:`ConfigError` within :data:`SCHEDULER_TIMEOUT` seconds."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'imagery[cluster]'") from None
    try:
        return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT}s")
    except Exception as error:  # malformed, unreachable, refused, timed out: all one-line refusals
        raise ConfigError(f"--scheduler {show(scheduler)}: cannot connect ({_reason(error)[:200]})") from None


def _dask(config, todo, client, on_done, signals, retries=1):
    from dask.distributed import as_completed

    failed: dict[str, str] = {}
    futures = {client.submit(run_job, config, job, key=f"imagery-{job.name}-{job.seed}", retries=retries, pure=False): job for job in todo}
    handled = set()
    try:
        for future in as_completed(futures):
            job = futures[future]
            handled.add(future.key)
            try:
                result = future.result()
            except Exception as error:  # a worker lost or a task error: only this infant is lost
                failed[job.name] = _reason(error)
                continue
            _store_or_fail(on_done, result, job, failed)
    except _Stop:
        with signals.deferred():
            for future, job in futures.items():
                if future.key not in handled and future.status == "finished":
                    try:
                        on_done(*future.result(timeout=5))
                    except Exception:
                        pass
            client.cancel(list(futures))
        raise
    return failed


def run(config: ExperimentConfig, out: str | Path, workers: int = 1, scheduler: str | None = None,
        resume: bool = False, progress: bool = True, only: list[str] | None = None) -> dict:
    """Run (or resume) the experiment into ``out``; returns {"table", "failed", "done", "skipped"}.

    ``only``: names of the infants to run (the others are neither run nor required;
    those already finished in ``out`` still count in the summary).  Every check
    (config, workers, scheduler, output folder, the finished infants on resume)
    comes before anything is written.  SIGINT and SIGTERM stop the workers and raise
    :class:`ExperimentInterrupted` once every finished infant is stored.
    """
    from tqdm import tqdm

    out = Path(out)
    if not isinstance(config, ExperimentConfig):
        raise ConfigError(f"config must be an ExperimentConfig, got {show(config)}")
    if scheduler is None:
        try:
            limits.check_workers(workers)
        except limits.LimitError as error:
            raise ConfigError(str(error)) from None
    names = {job.name for job in jobs(config)}
    for name in only or ():
        if name not in names:
            raise ConfigError(f"--only {show(name)}: not an infant of this experiment (names look like {min(names)})")
    client = connect(scheduler) if scheduler else None  # reachable, before any output
    try:
        every, records = prepare(config, out, resume)
        selected = [job for job in every if only is None or job.name in only]
        # Longest first (simulation 2's infants take part in 24 conditions): better load balance.
        todo = sorted((job for job in selected if job.name not in records), key=lambda job: job.simulation != "planning")
        skipped = len(records)
        bar = tqdm(total=len(selected), initial=len(selected) - len(todo), unit="infant", desc="infants", disable=not progress, dynamic_ncols=True)
        signals = _Signals()

        def on_done(record, data):
            record = identify(config, record, data)
            with signals.deferred():  # a signal now waits until both files are whole
                store(out, record, data)
                records[record["job"]] = record
            bar.update(1)

        try:
            with signals.installed():
                try:
                    if not todo:
                        failed = {}
                    elif client is not None:
                        failed = _dask(config, todo, client, on_done, signals)
                    else:
                        failed = _local(config, todo, workers, on_done, signals)
                except _Stop as stop:
                    raise ExperimentInterrupted(stop.signum, len(records)) from None
        finally:
            bar.close()
    finally:
        if client is not None:
            client.close()
    if not records:  # nothing finished: no summary to write, say why instead
        return {"table": [], "failed": failed, "done": 0, "skipped": 0}
    table = summarise(config, list(records.values()))
    write_summary(out, table)
    write_steps(out, onset_steps(list(records.values())))
    fig = figure(table)
    with atomic_path(out / "figure.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    return {"table": table, "failed": failed, "done": len(records) - skipped, "skipped": skipped, "records": list(records.values())}
