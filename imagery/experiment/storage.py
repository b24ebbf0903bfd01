"""The run folder: one checkpoint and one results file per finished infant (each written
atomically), the checks that let ``--resume`` keep them, and the CSV files.

A run folder describes itself: ``config.toml`` (with the imagery version that
wrote it), and in every results file the whole config, the version and the
SHA-256 of the infant's checkpoint, and the SHA-256 of the record itself
(:func:`record_digest`: a hand-edited results file is refused).  ``--resume`` keeps a finished infant only if
all of it matches this run and its checkpoint is the infant its name says (loaded
and validated); anything else is refused, naming the file, before anything is
written.  Infant ``<name>`` is ``checkpoints/<name>.safetensors`` (for example
``im-14m-000``) and ``results/<name>.json``, written after it.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import re
from pathlib import Path
from typing import Any, Callable

from .. import limits
from ..files import FileRefused, atomic_bytes, is_temporary, probe_writable, read_file
from ..config import AGES, ConfigError, to_dict
from ..limits import show
from ..validate import integer, is_integer, same
from .design import ExperimentConfig, Job, conditions, dump_toml, load_config
from .statistics import STEP_COLUMNS, SUMMARY_COLUMNS

__all__ = ["ResumeError", "check_output_folder", "check_header", "check_record", "check_chain_abilities", "check_first_moves", "finished", "identify", "prepare", "record_digest",
           "store", "stored", "write_csv", "write_steps", "write_summary"]

#: The key of a results file's content hash (:func:`record_digest`).
DIGEST_KEY = "record_sha256"


def identify(config: ExperimentConfig, record: dict, data: bytes) -> dict:
    """``record`` with what makes the run folder self-describing: the config and the imagery
    version that produced the infant, its checkpoint's SHA-256 (added by the caller, so
    every backend records the same) and the build and CPU of the process that stores it
    (:func:`imagery.provenance.machine`; a Dask worker's own is in the checkpoint)."""
    from .. import __version__, provenance

    return record | {
        "config": to_dict(config), "imagery_version": __version__, "checkpoint_sha256": hashlib.sha256(data).hexdigest(),
        "machine": provenance.machine(),
    }


def record_digest(record: dict) -> str:
    """The SHA-256 of a results record as JSON (sorted keys), without its own :data:`DIGEST_KEY`.

    Like a checkpoint's hash, an integrity check, not authentication (anyone can recompute
    it): it catches a hand-edited or damaged file; :func:`check_record` still validates every
    field as if hostile.  Computed on the record as read back from JSON (tuples are lists).
    """
    plain = json.loads(json.dumps({k: v for k, v in record.items() if k != DIGEST_KEY}, allow_nan=False))
    return hashlib.sha256(json.dumps(plain, sort_keys=True, allow_nan=False).encode()).hexdigest()


def store(out: Path, record: dict, data: bytes) -> None:
    """Write one finished infant: its checkpoint, then its results with their content hash (each
    atomically; :class:`~imagery.files.WriteFailed` if the disk is full, nothing half-written)."""
    name = record["job"]
    atomic_bytes(out / "checkpoints" / f"{name}.safetensors", data)
    sealed = record | {DIGEST_KEY: record_digest(record)}
    atomic_bytes(out / "results" / f"{name}.json", json.dumps(sealed, sort_keys=True, allow_nan=False).encode())


def stored(out: Path) -> list[str]:
    """The infants with a results file in ``out`` (each stored whole: checkpoint first, then results)."""
    folder = Path(out) / "results"
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.iterdir() if p.suffix == ".json" and not p.name.startswith("."))


class ResumeError(ConfigError):
    """``--resume`` found a file it must not keep (another config, another version, damaged, not the
    infant its name says); nothing was written.  The message names the file and the reason."""


def _first_difference(theirs: object, ours: object, where: str = "") -> tuple[str, object, object]:
    """(dotted field, their value, our value) of the first difference between two plain configs."""
    if isinstance(theirs, dict) and isinstance(ours, dict):
        for key in sorted(set(theirs) | set(ours), key=str):
            a, b = theirs.get(key, "(absent)"), ours.get(key, "(absent)")
            if a != b:
                return _first_difference(a, b, f"{where}.{key}" if where else str(key))
    return where or "config", theirs, ours


def _bad(path: Path) -> Callable[[str], ResumeError]:
    return lambda why: ResumeError(f"--resume: {path}: {why}")


def check_header(path: Path, record: Any, config: ExperimentConfig, job: Job) -> dict:
    """What every design's results record holds, validated as if hostile: the keys, the version
    and config that produced it, the job it is (name, simulation, age, index, seed), the
    infant's detectors and skills at its last age and its checkpoint's SHA-256."""
    from .. import __version__
    from ..events import EVENTS
    from ..infant import N_DMPS

    bad = _bad(path)
    if not isinstance(record, dict):
        raise bad(f"not a results record (a JSON {type(record).__name__})")
    redo = f"delete it to have {job.name} redone"
    if not isinstance(record.get(DIGEST_KEY), str):
        raise bad(f"no '{DIGEST_KEY}' content hash (a run from before results carried one?); {redo}")
    try:
        intact = record_digest(record) == record[DIGEST_KEY]
    except (TypeError, ValueError, RecursionError):
        intact = False
    if not intact:
        raise bad(f"content hash mismatch (the file was edited or damaged); {redo}")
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
        if not same(record[key], value):
            raise bad(f"{key} is {show(record[key])}, but this file is for {job.name} ({key} {value!r})")
    if not same(record["im_detectors"], AGES[job.age_months]):
        raise bad(f"im_detectors is {show(record['im_detectors'])}, a {job.age_months}-month infant has {AGES[job.age_months]}")
    skills = record["skills"]
    if not isinstance(skills, list) or len(skills) > N_DMPS or not all(isinstance(e, str) and e in EVENTS for e in skills):
        raise bad(f"skills must be a list of at most {N_DMPS} events, got {show(skills)}")
    if not isinstance(record["checkpoint_sha256"], str) or not re.fullmatch(r"[0-9a-f]{64}", record["checkpoint_sha256"]):
        raise bad(f"checkpoint_sha256 is not a SHA-256, got {show(record['checkpoint_sha256'])}")
    return record


def check_chain_abilities(abilities: Any, where: str, bad: Callable[[str], ResumeError]) -> None:
    """An infant's abilities as a results record keeps them (:meth:`imagery.chain.Abilities.verdicts`),
    validated as if hostile: ``has_hook`` and ``one_move_posture4`` true or false, ``hooks`` distinct
    DMPs (some exactly when ``has_hook``), ``stages`` every stage of :data:`imagery.chain.STAGES`, true
    or false, agreeing with the rest (an action-S is a hook and an event from posture 4)."""
    from ..chain import STAGES
    from ..infant import N_DMPS

    if not isinstance(abilities, dict) or any(not isinstance(abilities.get(k), bool) for k in ("has_hook", "one_move_posture4")):
        raise bad(f"{where} must be an object whose has_hook and one_move_posture4 are true or false, got {show(abilities)}")
    hooks = abilities.get("hooks")
    if not (isinstance(hooks, list) and all(is_integer(a, 0, N_DMPS - 1) for a in hooks) and len(set(hooks)) == len(hooks)
            and bool(hooks) == abilities["has_hook"]):
        raise bad(f"{where}.hooks must list distinct DMPs 0..{N_DMPS - 1}, some exactly when has_hook is true, got {show(hooks)}")
    stages = abilities.get("stages")
    if not (isinstance(stages, dict) and set(stages) == set(STAGES) and all(isinstance(v, bool) for v in stages.values())):
        raise bad(f"{where}.stages must give each of {', '.join(STAGES)} as true or false, got {show(stages)}")
    if (stages["hook"], stages["one_move"]) != (abilities["has_hook"], abilities["one_move_posture4"]) \
            or (stages["action_s"] and not (stages["hook"] and stages["event_from_4"])):
        raise bad(f"{where}.stages disagree with has_hook, one_move_posture4 or each other (an action_s is a hook and an event_from_4), got {show(stages)}")


def check_first_moves(result: dict, where: str, bad: Callable[[str], ResumeError], has_skills: bool) -> None:
    """A condition's ``first_moves`` (:func:`~imagery.experiment.designs.train_and_test`), validated as if
    hostile: test trials counted by the DMP (as text) of their first move, one per test trial (none
    for an infant without skills, which is never tested)."""
    from ..infant import N_DMPS

    moves, tests = result.get("first_moves"), result["tests"] if has_skills else 0
    if not (isinstance(moves, dict) and all(isinstance(k, str) and k.isdecimal() and str(int(k)) == k and int(k) < N_DMPS
                                            and is_integer(n, 1, tests) for k, n in moves.items()) and sum(moves.values()) == tests):
        raise bad(f"{where}.first_moves must count its {tests} test trials by the DMP (0..{N_DMPS - 1}, as text) of their first move, got {show(moves)}")


def check_paths(result: dict, where: str, bad: Callable[[str], ResumeError]) -> None:
    """A condition's ``paths`` (:meth:`~imagery.sequencing.TrialResult.paths`), validated as if hostile:
    its successes counted by how they got there, every path of :data:`imagery.sequencing.PATHS` once,
    summing to its successes (what summarise counts by path)."""
    from ..sequencing import PATHS

    paths = result.get("paths")
    if not (isinstance(paths, dict) and set(paths) == set(PATHS) and all(is_integer(v, 0, result["successes"]) for v in paths.values())
            and sum(paths.values()) == result["successes"]):
        raise bad(f"{where}.paths must count its {show(result['successes'])} successes by path ({', '.join(PATHS)}), got {show(paths)}")


def check_record(path: Path, record: Any, config: ExperimentConfig, job: Job) -> dict:
    """A cross-sectional results file's record, validated as if hostile: every key the experiment
    uses, by type, range and consistency with ``job`` and ``config``.  Extra keys are allowed
    (and kept).  Raises :class:`ResumeError` naming the file and the field."""
    record = check_header(path, record, config, job)
    bad = _bad(path)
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
        if not any(same(condition, w) for w in wanted) or condition in seen:
            raise bad(f"{where} is condition {show(condition)}, not one of this infant's (or twice)")
        seen.add(condition)
        if not same(result["tests"], config.tests):
            raise bad(f"{where}.tests is {show(result['tests'])}, this run tests {config.tests} times")
        integer(result["successes"], f"{where}.successes", 0, config.tests, bad, f" (tests = {config.tests})")
        # summarise counts successes by path and infants by ability: both are required.
        check_paths(result, where, bad)
        # funnel counts test trials by their first move, and infants by the chain's stages.
        check_first_moves(result, where, bad, bool(record["skills"]))
    check_chain_abilities(record.get("abilities"), "abilities", bad)
    return record


def _read_record(path: Path) -> Any:
    from ..checkpoint import parse_json

    try:
        return parse_json(read_file(path, limits.MAX_RESULTS_BYTES, "results file"), "it")
    except FileRefused as error:
        raise ResumeError(f"--resume: {error}") from None
    except OSError as error:
        raise ResumeError(f"--resume: {path}: cannot read it ({error.strerror or error})") from None
    except UnicodeDecodeError:
        raise ResumeError(f"--resume: {path}: not a results file (not UTF-8 JSON)") from None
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
    from ..checkpoint import MAX_FILE_BYTES, CheckpointError
    from ..infant import Infant

    path = out / "results" / f"{job.name}.json"
    if not path.exists() and not path.is_symlink():
        return None
    from .designs import design_of

    record = design_of(config).check_results(path, _read_record(path), config, job)
    checkpoint = out / "checkpoints" / f"{job.name}.safetensors"
    redo = f"delete {path} to have {job.name} redone"
    try:
        data = read_file(checkpoint, MAX_FILE_BYTES, "checkpoint")
    except FileRefused as error:
        raise ResumeError(f"--resume: {error}; {redo}") from None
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
    ages = design_of(config).grown_through(config, job)
    if ages is not None and [h["age_months"] for h in infant.history] != ages:
        raise ResumeError(f"--resume: {checkpoint} did not develop at the ages {job.name} grew through "
                          f"({[h['age_months'] for h in infant.history]}, not {ages}); {redo}")
    return record


def write_csv(path: Path, columns: tuple[str, ...], rows: list[dict]) -> Path:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_bytes(path, text.getvalue().encode())
    return path


def write_summary(out: Path, table: list[dict]) -> Path:
    return write_csv(out / "summary.csv", SUMMARY_COLUMNS, table)


def write_steps(out: Path, rows: list[dict]) -> Path:
    return write_csv(out / "steps.csv", STEP_COLUMNS, rows)


#: The names a run writes in each of its folders (their temporaries are its own to remove).
_WRITTEN = {"": re.compile(r"[\w.-]+\.(csv|toml|png)"), "checkpoints": re.compile(r"[\w.-]+\.safetensors"),
            "results": re.compile(r"[\w.-]+\.json")}


def _stale_temporaries(out: Path) -> list[Path]:
    """Temporaries a killed run left: exactly ``atomic_path``'s ``.<name>.<8 characters>.tmp`` for a
    name the run writes in that folder, and the write probe (:func:`imagery.files.is_temporary`);
    nothing else, whatever it is called (a user's ``.notes.tmp`` stays)."""
    found = []
    for sub, names in _WRITTEN.items():
        folder = out / sub
        if folder.is_dir():
            found += [p for p in folder.iterdir() if is_temporary(p, names)]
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
    from .. import __version__

    from .designs import design_of

    config_path = out / "config.toml"
    check_output_folder(out)
    every = design_of(config).jobs(config)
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
        atomic_bytes(config_path, f"# imagery {__version__}\n{dump_toml(config)}".encode())
    except OSError as error:
        raise ConfigError(f"--out {out}: cannot write there ({error.strerror or error})") from None
    return every, records
