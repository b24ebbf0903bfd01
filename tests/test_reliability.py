"""Reliability: killed and interrupted runs, dying workers, determinism, bad numbers, tunnelling.

* SIGKILL at any moment loses nothing finished: every result on disk is whole and its
  checkpoint loads, and ``--resume`` keeps those infants (files untouched) and ends
  with the summary of an uninterrupted run, byte for byte.  SIGKILL of the run alone
  (the OOM killer) takes its workers, fork server and resource tracker along.
* Ctrl-C (SIGINT to the process group, as a terminal sends it), SIGINT or SIGTERM to
  the main process of ``imagery experiment`` or ``imagery ablation`` stop the workers
  at once (a stalled infant is not waited for; no process or semaphore left), keep what
  finished, exit 130 / 143 with the resume command, quoted.  An infant that fails is
  reported with the command that reruns it; the others are kept (``tests/_faulty.py``).
* A run folder is locked while a run uses it: a second run or ``--resume`` is refused.
* A worker process that dies costs only its own infant (``tests/_dying.py``).
* The same seed gives the same infant, tensor for tensor; another seed another one.
* Numbers: NaN parameters are refused by name; a sample whose integration overflows
  is rejected alone; joint limits hold; the rake cannot tunnel through the toy.
* Nothing non-finite is stored: the red team's configs are refused when read (the limit
  named); an infant that goes non-finite anyway fails as an infant (one line, nothing
  written; in an experiment reported with its rerun command and never counted).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import _disks
import _dying
import _runs
from _geometry import bar_distance
from imagery import experiment
from imagery.cli import main
from imagery.body import RAKE
from imagery.infant import Infant
from imagery.world import POSTURES, place_rake

ENV = dict(os.environ, PYTHONWARNINGS="ignore")
TIMEOUT = 240  # seconds: generous for a loaded 2-core machine


def _start(config_file: Path, out: Path, *extra: str) -> subprocess.Popen:
    """``imagery experiment`` on one worker, in its own session (so its whole group can be signalled)."""
    argv = [sys.executable, "-m", "imagery.cli", "experiment", "--config", str(config_file), "--workers", "1",
            "--no-progress", "--out", str(out), *extra]
    return subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _wait_until(process: subprocess.Popen, ready, what: str) -> None:
    """Poll ``ready()`` while ``process`` runs; fail (killing its group) if it ends first or after TIMEOUT."""
    deadline = time.monotonic() + TIMEOUT
    while not ready():
        if process.poll() is not None:
            raise AssertionError(f"the run ended (status {process.returncode}) before {what}: {process.communicate()}")
        if time.monotonic() > deadline:
            os.killpg(process.pid, signal.SIGKILL)
            raise AssertionError(f"no {what} in time")
        time.sleep(0.02)


def _wait_for_results(process: subprocess.Popen, out: Path, count: int = 1) -> None:
    _wait_until(process, lambda: len(list((out / "results").glob("*.json"))) >= count, f"{count} result(s)")


@pytest.fixture
def config_file(tmp_path):
    path = tmp_path / "reduced.toml"
    path.write_text(experiment.dump_toml(_runs.REDUCED))
    return path


# -- SIGKILL, then --resume -------------------------------------------------------------------


@pytest.mark.slow
def test_sigkill_loses_nothing_finished_and_resume_completes(tmp_path, config_file, capsys):
    reference = _runs.reference()
    out = tmp_path / "run"
    process = _start(config_file, out)
    _wait_for_results(process, out)
    os.killpg(process.pid, signal.SIGKILL)  # the parent and its worker, at once
    process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL

    results = sorted((out / "results").glob("*.json"))
    assert results, "the first result vanished"
    kept = {}
    for path in results:
        record = json.loads(path.read_text())  # whole, valid JSON
        assert record["job"] == path.stem
        checkpoint = out / "checkpoints" / f"{path.stem}.safetensors"
        infant = Infant.load(checkpoint)  # whole, valid checkpoint, written before its results
        assert infant.seed == record["seed"] and infant.developed
        assert path.read_bytes() == (reference / "results" / path.name).read_bytes()
        kept[path] = path.stat().st_mtime_ns
        kept[checkpoint] = checkpoint.stat().st_mtime_ns
    # No half-written file under a real name: whatever is not a dot-prefixed temporary is whole.
    for path in (out / "checkpoints").iterdir():
        if not path.name.startswith("."):
            Infant.load(path)
    for path in (out / "results").iterdir():
        if not path.name.startswith("."):
            json.loads(path.read_text())
    assert not (out / "summary.csv").exists() or (out / "summary.csv").read_text().startswith("simulation,")

    capsys.readouterr()
    code = main(["experiment", "--config", str(config_file), "--workers", "1", "--no-progress", "--out", str(out), "--resume"])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    finished = len(results)
    assert f"{3 - finished} infant{'s' if 3 - finished != 1 else ''} developed and tested in this run, {finished} reused from an earlier run" in stdout
    assert (out / "summary.csv").read_bytes() == (reference / "summary.csv").read_bytes()
    for path in sorted((reference / "results").iterdir()):
        assert (out / "results" / path.name).read_bytes() == path.read_bytes(), path.name
    for path in sorted((reference / "checkpoints").iterdir()):
        got, expected = load_file(out / "checkpoints" / path.name), load_file(path)
        assert all(torch.equal(got[k], expected[k]) for k in expected), path.name
    for path, mtime in kept.items():
        assert path.stat().st_mtime_ns == mtime, f"{path.name} was rewritten on resume"


# -- Ctrl-C, SIGTERM: the workers stop at once, what finished is kept ----------------------------

#: Deadlines (seconds), generous for a loaded machine; no test measures a time.  The interrupt tests
#: stall an infant for an hour (tests/_faulty.py), so a run that exits at all within STOP_DEADLINE
#: stopped its workers instead of waiting for them (before issue 15 it waited for the running infants).
STOP_DEADLINE = 60
#: How long what a run started (workers, fork server, resource tracker) may take to go after it.
LEFT_BEHIND_DEADLINE = 30


@pytest.fixture
def cheap_file(tmp_path):
    path = tmp_path / "cheap.toml"
    path.write_text(experiment.dump_toml(_runs.CHEAP))
    return path


def _interrupt(tmp_path, config_file, how: str):
    """Start a 2-worker run whose im infant never ends (tests/_faulty.py); once the planning infant
    is stored and the other is running, signal it.  (status, stdout, stderr, out)."""
    out = tmp_path / "run with spaces"  # the printed resume command must quote it
    stall = tmp_path / "stall"
    stall.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # a leaked semaphore would warn
    env |= {"IMAGERY_TEST_STALL": "im-14m-000", "IMAGERY_TEST_STALL_DIR": str(stall)}
    argv = [sys.executable, str(Path(_runs.__file__).with_name("_faulty.py")), "experiment", "--config", str(config_file),
            "--workers", "2", "--no-progress", "--out", str(out)]
    process = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    _wait_until(
        process,
        lambda: (out / "results" / "planning-22m-000.json").exists() and (stall / "started-im-14m-000").exists(),
        "the planning infant stored and the stalled one started",
    )
    return (*_signal(process, how), out)


def _signal(process: subprocess.Popen, how: str) -> tuple[int, str, str]:
    """Interrupt ``process`` (started in a session of its own) ``how``; once it exits, check that
    nothing it started is left: (status, stdout, stderr)."""
    sig = {"sigterm": signal.SIGTERM, "sighup": signal.SIGHUP}.get(how, signal.SIGINT)
    if how == "ctrl-c":
        os.killpg(process.pid, sig)  # what a terminal's Ctrl-C does: the whole foreground group
    else:
        os.kill(process.pid, sig)  # the main process only (kill -INT / kill -TERM PID)
    try:
        stdout, stderr = process.communicate(timeout=STOP_DEADLINE)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise AssertionError(f"still running {STOP_DEADLINE} s after {how}: it waited for its stalled worker") from None
    # No worker, resource tracker or anything else of the run is left behind.
    deadline = time.monotonic() + LEFT_BEHIND_DEADLINE
    while _runs.processes_in_group(process.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = _runs.processes_in_group(process.pid)
    assert left == [], f"processes of the run were left behind: {_describe(left)}"
    return process.returncode, stdout, stderr


@pytest.mark.parametrize("how", ["ctrl-c", "sigint-to-main", "sigterm", "sighup"])
def test_an_interrupt_stops_at_once_and_keeps_what_finished(tmp_path, cheap_file, how):
    """SIGHUP (a closed terminal) used to kill the run silently, leaving a .tmp, the lock file and
    a leaked semaphore; it is handled as SIGTERM is (issue 42)."""
    code, stdout, stderr, out = _interrupt(tmp_path, cheap_file, how)
    assert code == {"sigterm": 143, "sighup": 129}.get(how, 130), (stdout, stderr)
    assert "Traceback" not in stderr + stdout and "leaked" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert f"stopped by {how.upper() if how.startswith('sig') and how != 'sigint-to-main' else 'SIGINT'}" in lines[0]
    assert "1 finished infant kept" in lines[0]
    # The resume command is printed quoted: the shell gives back the very folder.
    command = shlex.split(lines[0].split("Continue with: ", 1)[1])
    assert command[:2] == ["imagery", "experiment"] and "--resume" in command
    assert command[command.index("--out") + 1] == str(out)
    # What finished is kept, whole; the infant that was running left nothing under a real name.
    assert experiment.finished(out, experiment.jobs(_runs.CHEAP)[1], _runs.CHEAP) is not None
    assert sorted(p.name for p in (out / "results").iterdir() if not p.name.startswith(".")) == ["planning-22m-000.json"]


def _describe(pids: list[int]) -> list[str]:
    """What each process is (its command line), for a failure message."""
    out = []
    for pid in pids:
        try:
            out.append(f"{pid}: {Path(f'/proc/{pid}/cmdline').read_bytes().replace(bytes(1), b' ').decode()[:200]}")
        except OSError:
            out.append(f"{pid}: (gone)")
    return out


def test_sigkill_of_the_run_takes_its_workers_fork_server_and_resource_tracker_along(tmp_path, cheap_file, capsys):
    """kill -9 of the run (what the OOM killer does) leaves nothing behind: the workers (forked from the
    fork server, so not the run's children), the fork server and multiprocessing's resource tracker all
    exit; and the killed run's lock does not block --resume."""
    out = tmp_path / "run"
    stall = tmp_path / "stall"
    stall.mkdir()
    names = [job.name for job in experiment.jobs(_runs.CHEAP)]
    env = ENV | {"IMAGERY_TEST_STALL": ",".join(names), "IMAGERY_TEST_STALL_DIR": str(stall)}
    argv = [sys.executable, str(Path(_runs.__file__).with_name("_faulty.py")), "experiment", "--config", str(cheap_file),
            "--workers", "2", "--no-progress", "--out", str(out)]
    process = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _wait_until(process, lambda: all((stall / f"started-{name}").exists() for name in names), "both workers running")
        workers = {int((stall / f"started-{name}").read_text()) for name in names}
        others = set(_runs.processes_in_group(process.pid)) - {process.pid}
        # The two workers, the fork server and the resource tracker, at least.
        assert workers <= others and len(others) >= 4, _describe(sorted(others))
        # The live run holds its folder: a --resume beside it is refused, naming it, and changes nothing.
        before = _runs.snapshot(out)
        capsys.readouterr()
        assert main(["experiment", "--config", str(cheap_file), "--workers", "1", "--no-progress", "--out", str(out), "--resume"]) == 2
        assert capsys.readouterr().err == f"imagery: error: --out {out}: in use by another imagery run (process {process.pid}); wait for it to end, or stop it, then --resume\n"
        assert _runs.snapshot(out) == before
        os.kill(process.pid, signal.SIGKILL)  # the run alone: nothing can clean up after it
        process.wait(timeout=60)  # (not communicate: what is left behind holds its stderr open)
        assert process.returncode == -signal.SIGKILL
        deadline = time.monotonic() + LEFT_BEHIND_DEADLINE
        while _runs.processes_in_group(process.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _runs.processes_in_group(process.pid)
        assert left == [], f"left behind after kill -9 of the run: {_describe(left)}"
    finally:
        if _runs.processes_in_group(process.pid):
            os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
    # The killed run's lock is stale: the kernel released it with the run, so --resume goes ahead.
    capsys.readouterr()
    assert main(["experiment", "--config", str(cheap_file), "--workers", "1", "--no-progress", "--out", str(out), "--resume"]) == 0
    assert "2 infants developed and tested in this run" in capsys.readouterr().out


def test_ctrl_c_stops_cleanly(tmp_path, cheap_file, capsys):
    """Ctrl-C in the middle of a run, then the printed command finishes it."""
    code, stdout, stderr, out = _interrupt(tmp_path, cheap_file, "ctrl-c")
    assert code == 130, stderr
    kept = out / "results" / "planning-22m-000.json"
    mtime = kept.stat().st_mtime_ns
    command = shlex.split(stderr.split("Continue with: ", 1)[1])
    capsys.readouterr()
    assert main(command[1:] + ["--no-progress"]) == 0
    assert "1 infant developed and tested in this run, 1 reused from an earlier run" in capsys.readouterr().out
    assert kept.stat().st_mtime_ns == mtime
    assert all(experiment.finished(out, job, _runs.CHEAP) is not None for job in experiment.jobs(_runs.CHEAP))


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_an_interrupted_ablation_stops_like_the_experiment(tmp_path, how):
    """It used to end in an ExperimentInterrupted traceback, status 1, no resume command."""
    from imagery import ablation

    out = tmp_path / "ablation run"
    stall = tmp_path / "stall"
    stall.mkdir()
    names = [job.name for job in experiment.jobs(ablation.ablation_config({}, infants=1))]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # a leaked semaphore would warn
    env |= {"IMAGERY_TEST_STALL": ",".join(names), "IMAGERY_TEST_STALL_DIR": str(stall)}
    argv = [sys.executable, str(Path(_runs.__file__).with_name("_faulty.py")), "ablation", "--out", str(out),
            "--infants", "1", "--workers", "2", "--rows", "all", "--no-progress"]
    process = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    _wait_until(process, lambda: len(list(stall.iterdir())) == 2, "both workers running")
    code, stdout, stderr = _signal(process, how)
    assert code == (143 if how == "sigterm" else 130), (stdout, stderr)
    assert "Traceback" not in stderr + stdout and "leaked" not in stderr, stderr
    name = "SIGTERM" if how == "sigterm" else "SIGINT"
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"imagery: stopped by {name}; 0 finished infants kept in "), stderr
    command = shlex.split(lines[0].split("Continue with: ", 1)[1])
    assert command == ["imagery", "ablation", "--out", str(out), "--infants", "1", "--workers", "2", "--resume", "--rows", "all"]
    assert not (out / experiment.LOCK_NAME).exists() and not (out / "all" / experiment.LOCK_NAME).exists()


def test_a_folder_in_use_is_refused_in_one_line(tmp_path, cheap_file, capsys):
    """A second run or --resume beside a live one used to redo its unfinished infants alongside it."""
    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from imagery import experiment\n"
                               "with experiment.locked(sys.argv[1]):\n print('locked', flush=True); sys.stdin.read()", str(out)],
                              env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        before = _runs.snapshot(out)
        refusal = f"--out {out}: in use by another imagery run (process {holder.pid}); wait for it to end, or stop it, then --resume"
        for argv in (["experiment", "--config", str(cheap_file), "--out", str(out), "--workers", "1", "--no-progress"],
                     ["experiment", "--config", str(cheap_file), "--out", str(out), "--workers", "1", "--no-progress", "--resume"],
                     ["ablation", "--out", str(out), "--rows", "all", "--infants", "1", "--no-progress"]):
            capsys.readouterr()
            assert main(argv) == 2, argv
            assert capsys.readouterr().err == f"imagery: error: {refusal}\n", argv
        assert _runs.snapshot(out) == before  # nothing written, nothing taken
    finally:
        holder.communicate("")  # its stdin closes: it releases the lock and ends
    assert holder.returncode == 0
    assert not (out / experiment.LOCK_NAME).exists()  # removed on release
    with experiment.locked(out):  # and free again
        assert (out / experiment.LOCK_NAME).read_text() == str(os.getpid())


def test_a_refused_ablation_leaves_no_folder_behind(tmp_path, capsys):
    """The ablation's lock creates its folder before its first row checks its options; a row that
    refuses them takes the folders the lock made away again."""
    out = tmp_path / "new" / "ablation"
    capsys.readouterr()
    assert main(["ablation", "--out", str(out), "--rows", "all", "--infants", "1", "--workers", "100000", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imagery: error: ") and "workers" in err and err.count("\n") == 1, err
    assert not (tmp_path / "new").exists()


# -- an infant that fails -------------------------------------------------------------------------


def test_a_failing_infant_is_reported_and_the_others_kept(tmp_path, cheap_file, monkeypatch, capsys):
    """It used to take the whole run down (traceback, exit 1, results/ empty) after the pool had
    run every queued infant."""
    import _faulty

    monkeypatch.setattr(experiment.runner, "run_job", _faulty.run_job)
    monkeypatch.setenv("IMAGERY_TEST_FAIL", "planning-22m-000")  # the first one started
    out = tmp_path / "run"
    capsys.readouterr()
    code = main(["experiment", "--config", str(cheap_file), "--out", str(out), "--workers", "1", "--no-progress"])
    stdout, stderr = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 2, stderr
    assert "infant planning-22m-000 failed: ValueError: injected failure of planning-22m-000" in lines[0]
    assert "1 infant failed, 1 finished and kept" in lines[1]
    assert experiment.finished(out, experiment.jobs(_runs.CHEAP)[0], _runs.CHEAP) is not None  # im-14m-000
    assert not (out / "results" / "planning-22m-000.json").exists()
    assert "1 infant developed and tested in this run, 0 reused from an earlier run" in stdout  # a summary of what finished
    # The printed command reruns just that infant.
    alone = shlex.split(lines[0].split("rerun it alone: ", 1)[1])
    assert alone[alone.index("--only") + 1] == "planning-22m-000"
    monkeypatch.setenv("IMAGERY_TEST_FAIL", "")
    assert main(alone[1:] + ["--no-progress"]) == 0
    assert "1 infant developed and tested in this run, 1 reused from an earlier run" in capsys.readouterr().out
    assert all(experiment.finished(out, job, _runs.CHEAP) is not None for job in experiment.jobs(_runs.CHEAP))


RED_TEAM = {"pc_norm": ("camera", 1e30), "weight_std": ("development", 1e12), "smart_move_std": ("development", 1e30),
            "temperature": ("sequencing", 1e-300)}


def _red_team_config(field: str, development: dict | None = None) -> str:
    """CHEAP as TOML with one of the red team's values (validation would refuse to build it),
    and the ``development`` fields given."""
    import tomli_w

    from imagery.config import to_dict

    section, value = RED_TEAM[field]
    data = to_dict(_runs.CHEAP)
    data["infant"][section][field] = value
    data["infant"]["development"].update(development or {})
    return tomli_w.dumps(data)


@pytest.mark.parametrize("field", RED_TEAM)
def test_values_that_make_the_model_non_finite_are_refused_before_anything_runs(tmp_path, capsys, field):
    """They used to be accepted: NaN maps stored as finished infants and counted, or a
    torch.multinomial traceback.  Now one line names the field and the limit, nothing is written."""
    path = tmp_path / "extreme.toml"
    path.write_text(_red_team_config(field))
    capsys.readouterr()
    for argv in (["experiment", "--config", str(path), "--out", str(tmp_path / "run"), "--workers", "1", "--no-progress"],
                 ["infant", "--age", "14", "--seed", "0", "--config", str(path), "--out", str(tmp_path / "infant.safetensors")]):
        assert main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and f".{field} must be in " in lines[0] and "imagery.limits.FLOAT_RANGES" in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["extreme.toml"]


@pytest.fixture
def looser_limit(monkeypatch, tmp_path):
    """development.weight_std = 1e12 let past its limit (as a value the bounds missed would be): the
    learnt DMP weights reach 8e11, beyond what any checkpoint may hold (MAX_ABS_VALUE).  Such
    skills never reach their goal, so stage A discards them; here stage A keeps every skill
    (``tests/_unguarded.py``, in this process and in the workers), as a defect the guard missed would."""
    from imagery import limits
    from imagery.development import Development

    import _unguarded

    monkeypatch.setitem(limits.FLOAT_RANGES["DevelopmentConfig"], "weight_std", limits.Range(0.0, 1e13, open_low=True))
    monkeypatch.setattr(Development, "discard_reason", _unguarded.keep_every_skill)
    monkeypatch.setattr(experiment.runner, "run_job", _unguarded.run_job)
    path = tmp_path / "loose.toml"
    path.write_text(_red_team_config("weight_std"))
    return path


def test_an_infant_that_becomes_non_finite_anyway_is_not_written(tmp_path, capsys, looser_limit):
    out = tmp_path / "infant.safetensors"
    capsys.readouterr()
    assert main(["infant", "--age", "14", "--seed", "0", "--config", str(looser_limit), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1] == ("imagery: error: 14-month infant, seed 0, failed in stage A: tensor theta holds values beyond "
                         "+-1e+09 (imagery.limits.MAX_ABS_VALUE)"), lines
    assert not out.exists() and not list(tmp_path.glob("*.tmp*"))


def test_an_infant_that_becomes_non_finite_anyway_fails_and_is_never_counted(tmp_path, capsys, looser_limit):
    out = tmp_path / "run"
    capsys.readouterr()
    code = main(["experiment", "--config", str(looser_limit), "--out", str(out), "--workers", "1", "--no-progress"])
    stderr = capsys.readouterr().err
    assert code == 1 and "Traceback" not in stderr
    for job in experiment.jobs(_runs.CHEAP):
        assert f"infant {job.name} failed: NonFiniteError: {job.age_months}-month infant, seed {job.seed}, failed in stage A: tensor theta" in stderr
        assert f"--only {job.name}" in stderr  # the command that reruns it
    assert "2 infants failed, 0 finished and kept" in stderr
    assert list((out / "results").glob("*")) == [] and not (out / "summary.csv").exists()


def test_a_map_gone_nan_fails_stage_b_by_name(small_infants):
    """Stage B checks what it reads (the PMC activation) and what it learnt (C4) rather than
    drawing from NaN probabilities (a torch.multinomial RuntimeError) or storing NaN values."""
    from imagery import sequencing
    from imagery.limits import NonFiniteError

    infant = next(i for i in small_infants if i.skills).copy()
    infant.q.weight[infant.skills[0].dmp] = float("nan")
    for child in sequencing.CHILDREN:
        with pytest.raises(NonFiniteError, match=rf"^the {child} child's choice is NaN: PMC activation \(C1 affordance \+ C4 Q-values\)"):
            sequencing.evaluate(infant.copy(), child, 4, 2)
    infant = next(i for i in small_infants if i.skills).copy()
    free = int((~infant.skill_dmps).nonzero()[0])
    infant.q.weight[free] = float("nan")  # masked out of every choice: training runs, but C4 is not finite
    with pytest.raises(NonFiniteError, match=r"failed in stage B training \(reactive child, posture 1\): tensor c4.weight \(C4, q\) holds NaN"):
        sequencing.train(infant, "reactive", 1, 2)
    assert infant.training == []  # not recorded


# -- a worker that dies -------------------------------------------------------------------------

#: Two infants (one per simulation), one condition level, one test: the cheapest experiment.
TINY = replace(_runs.REDUCED, ages=(14,), training_levels=(0,), tests=1)


def _dying_run(monkeypatch, tmp_path, once: bool, workers: int):
    """Run TINY with the first infant started killing its worker; (output folder, outcome, victim)."""
    monkeypatch.setattr(experiment.runner, "run_job", _dying.run_job)  # pickled by reference: workers import tests/_dying.py
    folder = tmp_path / "dying"
    folder.mkdir()
    monkeypatch.setenv("IMAGERY_TEST_DIE_DIR", str(folder))
    if once:
        monkeypatch.setenv("IMAGERY_TEST_DIE_ONCE", "1")
    out = tmp_path / "run"
    outcome = experiment.run(TINY, out, workers=workers, progress=False)
    victim = (folder / "victim").read_text()
    assert (folder / "died").read_text() == victim  # it really died
    return out, outcome, victim


def test_a_worker_that_dies_once_is_retried(monkeypatch, tmp_path):
    out, outcome, victim = _dying_run(monkeypatch, tmp_path, once=True, workers=2)
    assert outcome["failed"] == {}
    assert outcome["done"] == 2
    for job in experiment.jobs(TINY):
        assert experiment.finished(out, job, TINY) is not None, job.name


def test_a_worker_that_always_dies_costs_only_its_own_infant(monkeypatch, tmp_path):
    # One worker: the victim (the first infant started) dies while the other waits in the queue.
    # (With several workers the outcome is a race: CPython's pool notices the death of a worker
    # spawned after its manager thread started waiting only once another result arrives.)
    out, outcome, victim = _dying_run(monkeypatch, tmp_path, once=False, workers=1)
    assert set(outcome["failed"]) == {victim}
    assert "died" in outcome["failed"][victim]
    assert outcome["done"] == 1
    others = [job for job in experiment.jobs(TINY) if job.name != victim]
    assert len(others) == 1
    for job in others:
        assert experiment.finished(out, job, TINY) is not None, job.name
    assert {r["simulation"] for r in outcome["table"]} == {job.simulation for job in others}


# -- determinism ---------------------------------------------------------------------------------

def test_same_seed_same_tensors(small_infants):
    a, b, _ = small_infants
    assert torch.equal(a.theta, b.theta)
    assert torch.equal(a.imagery.prototypes, b.imagery.prototypes)
    ta, tb = a._tensors(), b._tensors()
    assert set(ta) == set(tb)
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key
    assert [s.to_dict() for s in a.skills] == [s.to_dict() for s in b.skills]
    assert a.rollouts == b.rollouts


def test_different_seeds_differ(small_infants):
    a, _, c = small_infants
    assert not torch.equal(a.theta, c.theta)
    assert not torch.equal(a.imagery.prototypes, c.imagery.prototypes)


# -- numbers ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def jumps(playground):
    """Low rake-head configurations by inverse kinematics: {name: (before, after)}."""
    targets = {"across": ((0.43, -0.25), (0.43, 0.05)), "pull": ((0.55, -0.10), (0.30, -0.10))}
    points = torch.tensor([p for pair in targets.values() for p in pair], dtype=torch.float64)
    starts = torch.tensor([POSTURES[k] for k in (1, 2, 3, 4)], dtype=torch.float64)[None].expand(len(points), 4, 7)
    q = place_rake(points, starts.clone(), playground.arm, iterations=300)
    pose, height = playground.table.rake_pose(q)
    # the premise: the head is where it was asked to be, low enough to touch the toy
    assert (pose[:, :2] - points).norm(dim=-1).max() < 0.03, pose
    assert (height < playground.table.config.contact_height).all(), height
    return {name: (q[2 * i], q[2 * i + 1]) for i, name in enumerate(targets)}


@pytest.mark.parametrize("name", ["across", "pull"])
def test_the_rake_cannot_tunnel_through_the_toy(playground, jumps, name):
    """The head jumps across the toy (0.43, -0.10) within ONE control step; it still pushes it."""
    before, after = jumps[name]
    hold = 8
    q = torch.cat([before.expand(hold, 7), after.expand(hold, 7)])[None].float()
    toy = playground.toy_start[None]
    rollout = playground.table.rollout(q, playground.dmp.dt, toy)
    pose_before, pose_after = rollout.rake[0, hold - 1], rollout.rake[0, hold]
    # nothing happens while the rake holds still, away from the toy
    assert not rollout.contact[0, :hold].any()
    assert torch.equal(rollout.toy[0, hold - 1], toy[0])
    # the jump itself touches and moves the toy, in the direction of the jump
    assert rollout.contact[0, hold], "the rake passed through the toy without touching it"
    jump = (pose_after[:2] - pose_before[:2]).double()
    moved = (rollout.toy[0, -1] - toy[0]).double()
    assert float(moved @ jump / jump.norm()) > 0.05, moved
    # and the toy does not end up inside the head bar
    gap = float(bar_distance(rollout.rake[0, -1], rollout.toy[0, -1]))
    assert gap > playground.table.config.toy_radius + RAKE.head_radius - 2e-3


# -- bounds on work: refused in one line, before anything is allocated or written -------------


def _refused_fast(function, error=ValueError, match=None, seconds=2.0):
    start = time.perf_counter()
    with pytest.raises(error, match=match):
        function()
    assert time.perf_counter() - start < seconds, "refused, but only after working on it"


def test_population_and_work_sizes_are_bounded(tmp_path):
    from imagery.config import ConfigError
    from imagery import limits

    # infants = 1e9 used to hang building the job list, then run out of memory.
    _refused_fast(lambda: replace(_runs.CHEAP, infants=10**9), ConfigError, "infants must be <= 10000")
    _refused_fast(lambda: replace(_runs.CHEAP, tests=10**9), ConfigError, "tests must be <= 1000")
    _refused_fast(lambda: replace(_runs.CHEAP, im_training_trials=10**9), ConfigError, "im_training_trials")
    dev = _runs.CHEAP.infant.development
    for change, words in (({"epochs": 10**6}, "epochs"), ({"exploration_batch": 10**8}, "exploration_batch"),
                          ({"max_exploration_batches": 10**9}, "max_exploration_batches"), ({"som_repeats": 10**9}, "som_repeats")):
        infant = replace(_runs.CHEAP.infant, development=replace(dev, **change))
        _refused_fast(lambda: replace(_runs.CHEAP, infant=infant), ConfigError, f"infant.development.{words}")
    # The memory estimate: a batch the default camera could take is too much at 4x the resolution.
    from imagery.vision import CameraConfig

    big = replace(_runs.CHEAP.infant, camera=CameraConfig(resolution=256), development=replace(dev, exploration_batch=2000))
    _refused_fast(lambda: replace(_runs.CHEAP, infant=big), ConfigError, "GB")
    assert limits.batch_bytes(2048, 64) == limits.MAX_BATCH_BYTES  # the default camera's 2,048 just fit
    # Workers: past the machine's bound, refused before the output folder exists.
    out = tmp_path / "run"
    _refused_fast(lambda: experiment.run(_runs.CHEAP, out, workers=limits.max_workers() + 1, progress=False), ConfigError, "--workers")
    assert not out.exists()


def test_model_sizes_are_bounded():
    from imagery import DMP
    from imagery.vision import CameraConfig

    _refused_fast(lambda: DMP(dt=1e-5), ValueError, "at most 2000")  # its rollout asked for 320 GB
    DMP(dt=0.001)  # the bound itself is fine
    _refused_fast(lambda: CameraConfig(resolution=65536), ValueError, "resolution")
    _refused_fast(lambda: CameraConfig(grid=0), ValueError, "grid")  # was ZeroDivisionError
    _refused_fast(lambda: Infant(22, 0, {}), TypeError, "InfantConfig")  # was AttributeError


def test_sequencing_arguments_are_refused(small_infants):
    from imagery import sequencing

    infant = small_infants[0]
    for posture in (1.0, True, "1"):
        with pytest.raises(ValueError, match="posture must be one of 1, 4"):
            sequencing.evaluate(infant, "reactive", posture, 1)
    with pytest.raises(ValueError, match="tests must be an integer >= 1"):
        sequencing.evaluate(infant, "reactive", 1, 0)
    _refused_fast(lambda: sequencing.evaluate(infant, "reactive", 1, 10**9), ValueError, "<= 1000")
    _refused_fast(lambda: sequencing.train(infant, "reactive", 1, 10**9), ValueError, "<= 1000")


# -- disk full during a run (issue 23) ---------------------------------------------------------


@_disks.needs_tmpfs
def test_a_full_disk_stops_the_run_keeping_what_was_stored(tmp_path, capsys):
    """A real full disk (a 200 kB tmpfs: the config and one infant fit, a second checkpoint of
    about 130 kB does not): "[Errno 28]" used to be all it said.  Now one line says what could not
    be written, how many infants were kept and the command that resumes; nothing half-written or
    temporary is left; and the run, moved to a disk with room, resumes keeping that infant."""
    mount, moved = tmp_path / "disk", tmp_path / "moved"
    mount.mkdir()
    config = tmp_path / "cheap.toml"
    config.write_text(experiment.dump_toml(_runs.CHEAP))
    out = mount / "run"
    argv = [sys.executable, "-m", "imagery.cli", "experiment", "--config", str(config), "--workers", "1", "--no-progress", "--out", str(out)]
    script = (f'{shlex.join(argv)}; echo "status $?"; cd {shlex.quote(str(out))} && find . -mindepth 1 -name ".*"; '
              f'cp -a {shlex.quote(str(out))} {shlex.quote(str(moved))}')
    done = _disks.tiny_disk_shell(str(mount), 200, script, ENV, timeout=TIMEOUT)
    assert "Traceback" not in done.stderr
    assert done.stdout.splitlines()[-1:] == ["status 1"], done  # and find listed no temporary
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, done.stderr
    assert "cannot write" in lines[0] and "No space left on device" in lines[0]
    assert "1 infant finished and kept" in lines[0] and "--resume" in lines[0] and str(out) in lines[0]
    assert sorted(p.name for p in (moved / "results").iterdir()) == ["planning-22m-000.json"]  # the first one stored
    code = main(["experiment", "--config", str(moved / "config.toml"), "--out", str(moved), "--workers", "1", "--no-progress", "--resume"])
    assert code == 0
    assert "1 infant developed and tested in this run, 1 reused from an earlier run (--resume)" in capsys.readouterr().out
