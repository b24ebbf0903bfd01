"""The ``imagery`` command line.

    imagery experiment [--quick] [--config FILE.toml] [--design NAME] [--infants N] [--workers K]
                       [--scheduler ADDRESS] [--out DIR] [--resume] [--only NAME]
    imagery infant --age 22 --seed 0 --out infant.safetensors [--force]
    imagery inspect infant.safetensors [--json] [--import MODULE]
    imagery sequence infant.safetensors --child planning --posture 4 --trials 6 --tests 10
                     [--seed N] [--out FILE [--force]] [--json] [--import MODULE]
    imagery demo --out DIR
    imagery --version
    imagery bench [--quick] [--json FILE] [--guard]

Every option is checked before any work starts (sizes against
:mod:`imagery.limits`, ``--scheduler`` by connecting, output paths by writing a
probe); a bad one gets a one-line ``imagery: error: ...`` and exit status 2, never
a traceback.  ``--import MODULE`` (repeatable) imports a module of one's own before an
infant is loaded, so that a checkpoint holding a map of its (``imagery.brain.register_map``)
opens: by name, as ``import MODULE`` would, the current folder first on the path; a module
that fails to import is one line, exit status 2.  ``experiment`` exits 1 when infants failed (the others are kept);
``experiment`` and ``ablation`` exit 130 / 143 / 129 on Ctrl-C / SIGTERM / SIGHUP after stopping
their workers and keeping what finished, and refuse (status 2) a folder that
another run is using; every other command stopped by SIGTERM or SIGHUP says so in one
line and exits 143 / 129, leaving no temporary file.  Ctrl-C once a command has
finished (while the interpreter shuts down) ends it quietly with its own status.

Outputs: an option named ``DIR`` is a folder (created if missing; ``DIR/`` is the
same folder); an option named ``FILE`` is a file, and ``FILE/`` (a name ending in
``/``) or an existing folder is refused.  Every output is written atomically and
only ever replaces a regular file: a device, FIFO, socket (``/dev/null``,
``/dev/stdout``) or a dangling symbolic link, as such or behind a link, is
refused.  A checkpoint is never replaced unless ``--force`` asks for it, as an
experiment's folder is never reused without ``--resume``.  A write that fails
(disk full) says what it could not write and what was kept, exit status 1:
``infant`` and ``sequence`` then save the infant to the temporary folder and
print its path (it exists only in memory and would be lost with this process);
``experiment`` keeps every infant stored so far and prints the command that
resumes the run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator, NoReturn

from . import limits

if TYPE_CHECKING:
    from .experiment import ExperimentInterrupted
    from .infant import Infant

__all__ = ["main"]


class UsageError(Exception):
    """A bad option or input, reported as one line."""


#: Longest error line printed (a 10 MB bad value is not echoed in full).
_MAX_MESSAGE = 400


def _int(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) <= 30 else None
        except ValueError:
            value = None
        if value is None:
            raise argparse.ArgumentTypeError(f"expected an integer, got {_cut(repr(text), 40)}")
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            bound = "2**63 - 1" if maximum == 2**63 - 1 else "imagery.limits"
            raise argparse.ArgumentTypeError(f"must be <= {maximum} ({bound}), got {value}")
        return value

    return parse


def _cut(text: str, length: int = _MAX_MESSAGE) -> str:
    return text if len(text) <= length else text[: length - 3] + "..."


def _path(text: str) -> str:
    """A path option: not empty (``--out ""`` would silently mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    return text


def _age(text: str) -> int:
    from .config import check_age

    try:
        value: object = int(text)
    except ValueError:
        value = text  # not a number: check_age refuses it, naming it
    try:
        return check_age(value)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _writable_file(text: str, flag: str = "--out", force: bool | None = None) -> Path:
    """An output file, checked before the work: a file name (one ending in ``/`` names a folder,
    refused), whose target after links is a regular file or nothing yet (imagery never replaces
    a device, FIFO or socket: :func:`imagery.files.output_target`), in a folder that exists and
    can be written to (a probe file is created and removed there, which also catches read-only
    mounts).  ``force`` False: an existing file is refused (``--force`` replaces it)."""
    from .files import FileRefused, output_target, probe_writable

    try:
        target = output_target(text)
    except FileRefused as error:
        raise UsageError(f"{flag} {error}") from None
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{flag} {text}: folder {folder} does not exist")
    if force is False and target.exists():
        raise UsageError(f"{flag} {text}: exists; add --force to replace it")
    try:
        probe_writable(folder)
    except OSError as error:
        raise UsageError(f"{flag} {text}: folder {folder} is not writable ({error.strerror or error})") from None
    return Path(text)


class _Parser(argparse.ArgumentParser):
    """argparse, but a mistake is one line (``imagery: error: ...``), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"imagery: error: {message} (see: {self.prog} --help)\n")


class _Choices:
    """The choices of an option (the children's names, the test postures), read from
    :mod:`imagery.sequencing`, where they are defined, only when argparse needs them: importing it
    imports torch, and ``imagery --help`` answers without (give the option a metavar)."""

    def __init__(self, name: str):
        self.name = name

    def _names(self) -> tuple:
        from . import sequencing

        return getattr(sequencing, self.name)

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


def _module(text: str) -> str:
    """An ``--import`` option: a dotted module name (a path or a relative name is refused)."""
    if not all(part.isidentifier() for part in text.split(".")):
        raise argparse.ArgumentTypeError(f"expected a module name such as mymaps or mypackage.maps, got {_cut(repr(text), 60)}")
    return text


def _import_modules(names: list[str]) -> None:
    """Import the ``--import`` modules, the current folder first on the path while they are imported
    (as ``python -c "import MODULE"`` would); any failure is a :class:`UsageError` naming the module."""
    import importlib

    folder = os.getcwd()
    sys.path.insert(0, folder)
    try:
        for name in names:
            try:
                importlib.import_module(name)
            except SystemExit as error:  # it would end imagery, having done nothing, with its own status
                raise UsageError(f"--import {name}: the module called sys.exit({_cut(repr(error.code), 40)}) while it was imported; "
                                 "nothing was done (a module for --import must not exit)") from None
            except Exception as error:  # whatever the module raises while it runs: one line
                raise UsageError(f"--import {name}: {type(error).__name__}: {error}") from None
    finally:
        sys.path.remove(folder)


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(prog="imagery", description="A simulated iCub infant learning, through play, to use a rake "
                     "(the model: docs/model.md; usage: docs/usage.md).")
    parser.add_argument("--version", action="version", version=f"imagery {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    def command(name: str, summary: str, description: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=summary, description=f"{summary[0].upper()}{summary[1:]}. {description}")

    def imports(p: argparse.ArgumentParser) -> None:
        """``--import``, on the commands that load an infant."""
        p.add_argument("--import", dest="imports", action="append", default=[], type=_module, metavar="MODULE",
                       help="import this module first (repeatable), e.g. the one defining the infant's own maps "
                            "(imagery.brain.register_map); found as import would, the current folder first")

    p = command("experiment", "run simulations 1 and 2 at population scale (the main job)",
                "Simulation 1 develops infants of 14-22 months (2-6 IM detectors) and trains each for 10 trials; "
                "simulation 2 trains 22-month infants for 0-10 trials. Every infant is tested as a reactive and a "
                "planning child on postures 1 and 4. Writes DIR/summary.csv (columns: docs/usage.md), steps.csv, figure.png, "
                "config.toml and one checkpoint per infant; a run interrupted or failed is finished with --resume.")
    p.add_argument("--config", metavar="FILE.toml", help="experiment configuration (default: the thesis-scale run)")
    p.add_argument("--quick", action="store_true", help="a small configuration for tests and CI (a minute or two)")
    p.add_argument("--design", metavar="NAME", help="cross-sectional (default: a fresh infant per age) or longitudinal "
                   "(one infant followed through the ages; writes curves.csv, infants.csv, suddenness.csv, means.csv); overrides the config")
    p.add_argument("--infants", type=_int(1, limits.MAX_INFANTS), metavar="N", help=f"infants per condition (longitudinal: per hypothesis; overrides the config; at most {limits.MAX_INFANTS})")
    p.add_argument("--workers", type=_int(1), metavar="K", help="local worker processes (default: the machine's cores; at most 4 per core, and what memory holds; not with --scheduler)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask distributed cluster (tcp://host:port); connected to before any work")
    p.add_argument("--out", type=_path, default="runs/experiment", metavar="DIR", help="output folder, created if missing (default: runs/experiment)")
    p.add_argument("--resume", action="store_true", help="keep the finished infants in DIR and do the rest")
    p.add_argument("--only", action="append", metavar="NAME", help="run only this infant (e.g. im-14m-000; repeatable): how a failed infant is rerun")
    p.add_argument("--seed", type=_int(0), metavar="N", help="experiment seed, from which every infant's seed derives (overrides the config; default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = command("ablation", "the experiment with each change of the model switched on and off (docs/ablation-study.md)",
                "One experiment per row (each ingredient of the model alone, all of them, all but one); writes "
                "DIR/ablation.md, the table of docs/ablation-study.md.")
    p.add_argument("--out", type=_path, default="runs/ablation", metavar="DIR", help="output folder, created if missing (default: runs/ablation)")
    p.add_argument("--infants", type=_int(1), default=12, metavar="N", help="infants per condition (default 12)")
    p.add_argument("--workers", type=_int(1), metavar="K", help="local worker processes (default: the machine's cores)")
    p.add_argument("--resume", action="store_true", help="keep the rows and infants already finished in DIR")
    p.add_argument("--rows", nargs="+", metavar="ROW", help="only these rows (all, all-c3-all, ..., all+absolute-goals, ...; default: every row)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = command("infant", "develop one infant (stage A) and save it",
                "The infant plays (exploration, PI^BB learning of one skill per event it finds interesting) and "
                "its maps C1-C3 learn; the checkpoint opens with imagery inspect, imagery sequence or Infant.load.")
    p.add_argument("--age", type=_age, required=True, metavar="MONTHS", help="14, 16, 18, 20 or 22 (2..6 IM detectors)")
    p.add_argument("--seed", type=_int(0), required=True, metavar="N", help="the infant's seed (the same seed and age give the same infant)")
    p.add_argument("--out", type=_path, required=True, metavar="FILE", help="checkpoint to write (.safetensors; a file name, not a folder)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists (refused otherwise)")
    p.add_argument("--config", metavar="FILE.toml", help="an experiment config whose [infant] tables to use")

    p = command("inspect", "print what an infant learnt",
                "Its IM detectors, skills and their competence, rejected movements, what each skill does from "
                "each posture, the stages of its chain to a posture-4 success and where that chain breaks (stage B "
                "judged on a trained copy: docs/usage.md), its C1 (affordance) and C2 (goal) maps and the training it had.")
    p.add_argument("checkpoint", help="an infant's checkpoint (.safetensors)")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    imports(p)

    p = command("sequence", "train and test an infant on a tool-use situation (stage B)",
                "Trains the infant's C4 (Q-learning) for --trials trials, then tests it for --tests trials of 5 "
                "attempts each. The checkpoint is not changed; --out saves the trained infant.")
    p.add_argument("checkpoint", help="an infant's checkpoint (.safetensors)")
    p.add_argument("--child", choices=_Choices("CHILDREN"), metavar="CHILD", required=True,
                   help="reactive: acts on its choice; planning: imagines outcomes with C3 before acting")
    p.add_argument("--posture", type=int, choices=_Choices("TEST_POSTURES"), metavar="POSTURE", required=True, help="1 tool behind toy, 4 tool far from toy")
    p.add_argument("--trials", type=_int(0, limits.MAX_TRIALS), default=10, help=f"training trials (default 10, at most {limits.MAX_TRIALS})")
    p.add_argument("--tests", type=_int(1, limits.MAX_TESTS), default=10, help=f"test trials (default 10, at most {limits.MAX_TESTS})")
    p.add_argument("--seed", type=_int(0, 2**63 - 1), metavar="N", help="seed of the choices in training and testing (default: the checkpoint's own generator state)")
    p.add_argument("--out", type=_path, metavar="FILE", help="save the trained infant (.safetensors; a file name, not a folder)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists (refused otherwise)")
    p.add_argument("--json", action="store_true", help="print the success rate and every attempt as JSON")
    imports(p)

    p = command("demo", "roll out movements and write pictures of the body, the camera and the postures",
                "Writes postures.png, camera.png, and, of the shipped 22-month infant, skills.png, affordances.png "
                "and rollout.gif, an animation of its pull from posture 1.")
    p.add_argument("--out", type=_path, default="runs/demo", metavar="DIR", help="output folder, created if missing (default: runs/demo)")

    p = command("bench", "benchmark the rollout and the infant (speed targets)",
                "Times the rollout, its floor (forward kinematics, the slide, physics), the DMP, an infant and the experiment.")
    p.add_argument("--quick", action="store_true", help="fewer repeats (under 5 minutes)")
    p.add_argument("--guard", action="store_true",
                   help="measure only the speed ratios CI guards (about 30 s) and exit 1 if one exceeds its committed bound (imagery.bench.GUARD_BOUNDS)")
    p.add_argument("--json", type=_path, metavar="FILE", help="also write the figures as JSON (a file name, not a folder; replaced if it exists)")
    return parser


def _experiment(args: argparse.Namespace) -> int:
    from .experiment import ExperimentInterrupted, load_config, quick_config, run, stored
    from .files import WriteFailed

    if args.quick and args.config:
        raise UsageError("--quick and --config are exclusive")
    if args.scheduler is not None and args.workers is not None:
        raise UsageError(f"--workers {args.workers}: not used with --scheduler, whose cluster's workers run the infants "
                         "(start as many there, e.g. dask worker --nworkers K); leave --workers out")
    config = quick_config() if args.quick else (load_config(args.config) if args.config else None)
    if config is None:
        from .experiment import ExperimentConfig

        config = ExperimentConfig()
    if args.infants is not None:
        config = replace(config, infants=args.infants)
    if args.design is not None:
        config = replace(config, design=args.design)
    if args.seed is not None:
        config = replace(config, seed=args.seed)
    workers = args.workers or os.cpu_count() or 1
    if args.scheduler is None:
        try:
            workers = limits.check_workers(workers) if args.workers else min(workers, limits.max_workers())
        except limits.LimitError as error:
            raise UsageError(str(error)) from None
    out = Path(args.out)
    # The commands printed on failure or interrupt: the run's own config.toml reproduces any of
    # --quick / --config / --infants / --seed.
    base = ["imagery", "experiment", "--config", str(out / "config.toml"), "--out", str(out), "--resume"]
    backend = ["--scheduler", args.scheduler] if args.scheduler else (["--workers", str(args.workers)] if args.workers else [])
    again = base + backend
    try:
        outcome = run(config, out, workers=workers, scheduler=args.scheduler, resume=args.resume,
                      progress=not args.no_progress, only=args.only)
    except ExperimentInterrupted as stop:
        return _stopped(stop, out, again)
    except WriteFailed as error:  # disk full while storing: what is stored is whole (atomic writes)
        kept = len(stored(out))
        print(f"imagery: error: {_cut(str(error), 200)}; the run stopped, {_infants(kept)} finished and kept in "
              f"{shlex.quote(str(out))} (the ones in progress are redone); free some space and continue with: "
              f"{shlex.join(again)}", file=sys.stderr)
        return 1
    if outcome["records"]:
        from .experiment import design_of

        print(f"wrote {', '.join(map(str, outcome['wrote']))}, {out / 'checkpoints'}")
        print(f"{_infants(outcome['done'])} developed and tested in this run, {outcome['skipped']} reused from an earlier run (--resume)")
        for line in design_of(config).describe(outcome):
            print(line)
    if outcome["failed"]:
        for name, why in sorted(outcome["failed"].items()):
            alone = shlex.join(base + ["--only", name] + (backend if args.scheduler else ["--workers", "1"]))
            print(f"imagery: infant {name} failed: {_cut(why, 300)}; rerun it alone: {alone}", file=sys.stderr)
        n = len(outcome["failed"])
        print(f"imagery: {n} infant{'s' if n != 1 else ''} failed, {outcome['done'] + outcome['skipped']} finished and kept; "
              f"rerun the failed ones with: {shlex.join(again)}", file=sys.stderr)
        return 1
    return 0


def _stopped(stop: ExperimentInterrupted, out: Path, again: list[str]) -> int:
    """A run stopped by SIGINT / SIGTERM / SIGHUP: one line (what was kept, the command that continues), 130 / 143 / 129."""
    name = signal.Signals(stop.signum).name
    kept = f"{stop.kept} finished infant{'s' if stop.kept != 1 else ''} kept in {shlex.quote(str(out))}"
    print(f"imagery: stopped by {name}; {kept}. Continue with: {shlex.join(again)}", file=sys.stderr)
    return 128 + stop.signum


def _ablation(args: argparse.Namespace) -> int:
    from . import ablation
    from .experiment import ExperimentInterrupted

    rows = tuple(args.rows) if args.rows else None
    again = ["imagery", "ablation", "--out", str(args.out), "--infants", str(args.infants)]
    again += (["--workers", str(args.workers)] if args.workers else []) + ["--resume"] + (["--rows", *rows] if rows else [])
    try:
        path = ablation.run(args.out, infants=args.infants, workers=args.workers or os.cpu_count() or 1, resume=args.resume,
                            progress=not args.no_progress, rows=rows)
    except ExperimentInterrupted as stop:
        return _stopped(stop, Path(args.out), again)
    print(path.read_text(), end="")
    print(f"wrote {path}")
    return 0


def _infants(n: int) -> str:
    return f"{n} infant{'s' if n != 1 else ''}"


def _infant(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .config import AGES, InfantConfig
    from .infant import Infant

    out = _writable_file(args.out, force=args.force)
    config = InfantConfig()
    if args.config:
        from .experiment import load_config

        config = load_config(args.config).infant
    infant = Infant(args.age, args.seed, config)
    with tqdm(total=AGES[args.age], unit="skill", desc=f"infant {args.age} months, seed {args.seed}") as bar:
        infant.develop(progress=lambda skill: (bar.set_postfix_str(f"{skill.event} {skill.competence:.2f}"), bar.update(1)))
    if not _save(infant, out, args.force):
        return 1
    print(f"wrote {out}: {len(infant.skills)} skills ({', '.join(s.event for s in infant.skills) or 'none'}), {infant.rollouts} rollouts")
    return 0


def _save(infant: Infant, out: Path, force: bool) -> bool:
    """Save ``infant`` to ``out``; True if it was.  When the write fails (disk full, ``ulimit -f``)
    the infant exists only in this process's memory, and would be lost with it: it is saved to
    the temporary folder instead (often another file system) and the one-line error says where
    it is and how to put it in place; False.  Without ``force`` a file or link that appeared at
    ``out`` since it was checked is not replaced (:class:`~imagery.files.FileRefused`)."""
    import tempfile

    from .files import FileRefused, WriteFailed

    try:
        infant.save(out, replace=force)
        return True
    except (WriteFailed, FileRefused) as error:
        failed = error
    spare = None
    try:
        fd, spare = tempfile.mkstemp(prefix=f"imagery-{out.stem}-", suffix=".safetensors")
        os.close(fd)
        infant.save(spare)
    except OSError as error:
        if spare is not None:
            Path(spare).unlink(missing_ok=True)
        print(f"imagery: error: {_cut(str(failed), 200)}, nor in the temporary folder ({error.strerror or error}): the infant "
              f"is lost; free some space and run this again", file=sys.stderr)
        return False
    when = "to replace it" if isinstance(failed, FileRefused) else "once there is space"
    print(f"imagery: error: {_cut(str(failed), 200)}; the infant was saved to {spare} instead: {when}, "
          f"mv {shlex.quote(spare)} {shlex.quote(str(out))}", file=sys.stderr)
    return False


def _inspect(args: argparse.Namespace) -> int:
    from .chain import STAGES, chain
    from .infant import Infant
    from .world import POSTURES

    _import_modules(args.imports)
    infant = Infant.load(args.checkpoint)
    chained = chain(infant)
    summary = infant.summary() | {"abilities": chained.abilities.to_dict(), "chain": chained.to_dict()}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{args.checkpoint}: {summary['age_months']}-month infant, seed {summary['seed']}")
    print(f"  IM detectors: {', '.join(summary['im_detectors'])}")
    print(f"  skills ({len(summary['skills'])}, {summary['rollouts']} rollouts of play, {summary['rejected_movements']} rejected movements):")
    for s in summary["skills"]:
        postures = " ".join(f"{p}:{r:.1f}" for p, r in zip(sorted(POSTURES), s["by_posture"]))
        where = "" if len(s["learnt_at"]) == len(POSTURES) else f", extra DMP learnt at posture {','.join(map(str, s['learnt_at']))}"
        print(f"    DMP {s['dmp']}: {s['event']:14} competence {s['competence']:.2f}  by posture {postures}  ({s['epochs']} epochs{where})")
    if summary["missing_skills"]:
        print(f"  not found: {', '.join(summary['missing_skills'])}")
    for d in summary["discarded_skills"]:
        print(f"  discarded: an extra DMP for {d['event']} (postures {','.join(map(str, d['learnt_at']))}): {d['reason']}")
    can = chained.abilities
    print("  what each skill does (event; R = toy within reach; P = a pull then retrieves it):")
    for s in can.skills:
        cells = []
        for p in sorted(POSTURES):
            o = s.at(p)
            marks = ("R" if o.retrieved else "") + ("P" if o.then_pull_retrieves else "")
            cells.append(f"{p}: {o.event or '-'}{' ' + marks if marks else ''}")
        print(f"    DMP {s.dmp} ({s.event}): " + "; ".join(cells))
    four = can.posture4
    print(f"  posture 4 in one move: {', '.join(f'DMP {d}' for d in four.one_move) or 'none'}")
    print(f"  posture 4 in two moves: {', '.join(f'DMP {a} then {b}' for a, b in four.two_moves) or 'none'}")
    print(f"  hook (then pull): {'yes' if can.has_hook else 'no'}")
    print("  the chain to a posture-4 success (imagery.chain):")
    for stage, owned in chained.stages.to_dict().items():
        print(f"    {'yes' if owned else 'no ':3} {stage:12} {STAGES[stage]}")
    print(f"  where it breaks ({chained.where.code}): {chained.where.sentence}")
    _print_map("C1, affordance: each DMP's estimated success rate at its event from each posture (delta rule on targets in [0, 1]; a linear read-out, so values can stray outside [0, 1])",
               [f"DMP {d}" for d in range(len(summary["affordance"]["1"]))], {p: row for p, row in summary["affordance"].items()})
    events = list(summary["goals"]["1"])
    _print_map("C2, goals: how well each event is known to be achievable from each posture (development.c2_learns 'outcomes': the best of its skills' success rates; 'successes': target 1 on success only; linear, can stray outside [0, 1])",
               events, {p: [row[e] for e in events] for p, row in summary["goals"].items()})
    for h in summary["history"]:
        print(f"  at {h['age_months']} months ({len(h['detectors'])} detectors, {h['rollouts']} rollouts): acquired {', '.join(h['acquired']) or 'nothing'}")
    for entry in summary["training"]:
        print(f"  trained: {entry['trials']} trials on posture {entry['posture']} as a {entry['child']} child")
    return 0


def _print_map(title: str, columns: list[str], rows: dict[str, list[float]]) -> None:
    """A small table: one row per posture, one column per unit."""
    width = max(7, *(len(c) for c in columns))
    print(f"  {title}:")
    print("    posture " + " ".join(f"{c:>{width}}" for c in columns))
    for posture, values in rows.items():
        print(f"    {posture:>7} " + " ".join(f"{v:>{width}.2f}" for v in values))


def _sequence(args: argparse.Namespace) -> int:
    from . import sequencing
    from .infant import Infant

    out = _writable_file(args.out, force=args.force) if args.out is not None else None
    _import_modules(args.imports)
    infant = Infant.load(args.checkpoint)
    if args.seed is not None:
        infant.generator.manual_seed(args.seed)
    training = sequencing.train(infant, args.child, args.posture, args.trials)
    result = sequencing.evaluate(infant, args.child, args.posture, args.tests)
    if out is not None and not _save(infant, out, args.force):
        return 1
    if args.json:
        print(json.dumps({"success_rate": result.success_rate, "training": training.to_dict(), "test": result.to_dict()}, indent=2))
    else:
        print(f"{args.child} child, posture {args.posture}, {args.trials} training trials: success {result.successes}/{result.trials} = {result.success_rate:.2f}")
        if out is not None:
            print(f"wrote {out}: the infant after {args.trials} training trials")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from .demo import demo
    from .experiment import check_output_folder

    check_output_folder(Path(args.out), "--out")  # before rendering anything
    for path in demo(Path(args.out)).paths:
        print(f"wrote {path}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from .bench import main as bench

    if args.guard and (args.quick or args.json is not None):
        raise ValueError("--guard measures only the guarded ratios: it takes neither --quick nor --json")
    from .files import WriteFailed

    if args.json is not None:
        _writable_file(args.json, "--json")  # before minutes of measuring
    try:
        return bench(quick=args.quick, json_path=args.json, check=args.guard)
    except WriteFailed as error:  # a write that fails is status 1, as the module's docstring says
        print(f"imagery: error: --json {_cut(str(error), 200)}; the figures are printed above", file=sys.stderr)
        return 1


def _physics_environment() -> str | None:
    """What is wrong with ``IMAGERY_PHYSICS`` (imagery.world.stepping), found before anything
    imports the physics: argparse would take the import's error for a bad flag value."""
    from importlib.machinery import EXTENSION_SUFFIXES

    from .environment import NOT_BUILT, physics_choice

    try:
        wanted = physics_choice()
    except ValueError as error:
        return str(error)
    # Looked for as a file: finding the module's spec would import imagery.world, and torch.
    built = any((Path(__file__).parent / "world" / f"_stepping{suffix}").is_file() for suffix in EXTENSION_SUFFIXES)
    return NOT_BUILT if wanted == "compiled" and not built else None


class _Terminated(BaseException):
    """SIGTERM or SIGHUP, raised where the command is, so that what it was writing is removed on the
    way out (:func:`imagery.files.atomic_path`); a BaseException, as KeyboardInterrupt is."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stopping_signals() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`_Terminated` in the main thread while the block runs
    (``experiment`` and ``ablation`` put their own in place while their workers run)."""
    import threading

    names = ("SIGTERM", "SIGHUP")
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, _frame: object) -> None:
        raise _Terminated(signum)

    previous = {sig: signal.signal(sig, stop) for sig in (getattr(signal, n) for n in names if hasattr(signal, n))}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _quiet_shutdown(code: int) -> None:
    """Once the work is done: a Ctrl-C while the interpreter shuts down (torch's finalizers can take
    a second) ends the process with ``code``, without a KeyboardInterrupt traceback."""

    def leave(_signum: int, _frame: object) -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)

    signal.signal(signal.SIGINT, leave)


def _out_of_memory(error: BaseException) -> bool:
    """Whether ``error`` is an allocation that failed (torch's, numpy's, a library's mapping)."""
    return isinstance(error, MemoryError) or "allocate memory" in str(error)


def main(argv: list[str] | None = None) -> int:
    # OpenBLAS (numpy's) starts a thread per core at import, and under a low memory limit
    # (ulimit -v) it spins there forever; the model's arrays are small, so one thread serves.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    problem = _physics_environment()
    if problem is not None:
        print(f"imagery: error: {problem}", file=sys.stderr)
        return 2
    args = _parser().parse_args(argv)  # before torch: --help and bad flags answer at once
    if args.command in ("experiment", "ablation") and getattr(args, "scheduler", None) is None:
        from .workers import start_server

        start_server()  # the workers' fork server imports torch while this process does
    import torch

    from .checkpoint import CheckpointError
    from .config import ConfigError

    torch.set_num_threads(1)  # tiny tensors: threads only contend; parallelism is by processes
    commands = {"experiment": _experiment, "ablation": _ablation, "infant": _infant, "inspect": _inspect, "sequence": _sequence, "demo": _demo, "bench": _bench}
    try:
        with _stopping_signals():
            code = commands[args.command](args)
        if argv is None:  # the program itself, not a caller's main([...]): its work is done
            _quiet_shutdown(code)
        return code
    except _Terminated as stop:
        print(f"imagery: stopped by {signal.Signals(stop.signum).name}; nothing was left half-written", file=sys.stderr)
        return 128 + stop.signum
    except BrokenPipeError:
        # The reader went away (``imagery inspect | head``): not an error of ours. Point stdout
        # at /dev/null so that the interpreter's final flush does not complain either.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return 128 + signal.SIGPIPE
    except (UsageError, ConfigError, CheckpointError, ValueError, OSError) as error:
        message = str(error).splitlines()[0] if str(error) else type(error).__name__
        print(f"imagery: error: {_cut(message)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("imagery: interrupted", file=sys.stderr)
        return 130
    except (MemoryError, RuntimeError, ImportError) as error:
        if not _out_of_memory(error):
            raise
        print(f"imagery: error: out of memory ({_cut(str(error).splitlines()[0] if str(error) else type(error).__name__, 160)}); "
              "imagery needs about 1 GB (a worker about 450 MB): raise the limit (ulimit -v) or use fewer --workers", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
