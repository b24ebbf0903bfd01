"""Issue 42: the red team's mishandled cases, one regression test each.

* The run-folder lock never follows, truncates or deletes what is not its own regular file,
  and a lock file deleted or replaced under a live run lets no second run in; an ablation
  holds its row folders.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import _runs
from imagery import experiment
from imagery.cli import main
from imagery.config import ConfigError
from imagery.experiment.lock import FolderInUse

ROOT = Path(__file__).resolve().parent.parent
# The tree under test first, whatever the working directory of a subprocess.
ENV = dict(os.environ, PYTHONWARNINGS="ignore", PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))


def _run(argv: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """``argv`` in a session of its own, its whole group killed if it outlives ``timeout`` (a hang
    fails the test and leaves nothing behind)."""
    kwargs.setdefault("env", ENV)
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, **kwargs)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
        pytest.fail(f"{argv[:4]} still running after {timeout} s: {stderr[-2000:]}")
    return subprocess.CompletedProcess(argv, process.returncode, stdout, stderr)


@pytest.fixture
def cheap_file(tmp_path):
    path = tmp_path / "cheap.toml"
    path.write_text(experiment.dump_toml(_runs.CHEAP))
    return path


def _holder(out: Path) -> subprocess.Popen:
    """Another process holding ``out``'s lock until its stdin closes."""
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from imagery import experiment\n"
                               "with experiment.locked(sys.argv[1]):\n print('locked', flush=True); sys.stdin.read()", str(out)],
                              env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "locked\n"
    return holder


# -- the lock -------------------------------------------------------------------------------------


@pytest.mark.parametrize("held", [False, True])
def test_a_planted_link_as_lock_file_is_refused_and_its_target_untouched(tmp_path, cheap_file, capsys, held):
    """lock._acquire opened the link, truncated its target and wrote a pid into it, even when the
    run was then refused as in use."""
    out = tmp_path / "run"
    out.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    holder = _holder(out) if held else None
    try:
        if held:
            (out / experiment.LOCK_NAME).unlink()  # (the holder's own file, replaced by the link)
        (out / experiment.LOCK_NAME).symlink_to(victim)
        capsys.readouterr()
        assert main(["experiment", "--config", str(cheap_file), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert (("in use by another imagery run" in err) if held else ("is a symbolic link" in err)), err
    finally:
        if holder:
            holder.communicate("")
    assert victim.read_text() == "precious"
    assert (out / experiment.LOCK_NAME).is_symlink()  # not removed either: it is not imagery's


def test_a_dangling_link_creates_nothing_where_it_points(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / experiment.LOCK_NAME).symlink_to(tmp_path / "created")
    with pytest.raises(ConfigError, match="is a symbolic link; remove it"):
        with experiment.locked(out):
            pass
    assert not (tmp_path / "created").exists()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX")
def test_a_fifo_or_a_hard_link_as_lock_file_is_refused_untouched(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    os.mkfifo(out / experiment.LOCK_NAME)
    with pytest.raises(ConfigError, match="is not a regular file"):
        with experiment.locked(out):
            pass
    (out / experiment.LOCK_NAME).unlink()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    os.link(victim, out / experiment.LOCK_NAME)
    with pytest.raises(ConfigError, match="hard link"):
        with experiment.locked(out):
            pass
    assert victim.read_text() == "precious"


@pytest.mark.skipif(os.name == "nt", reason="POSIX: the folder itself is locked")
@pytest.mark.parametrize("how", ["deleted", "replaced"])
def test_a_lock_file_deleted_or_replaced_under_a_live_run_lets_no_second_run_in(tmp_path, how):
    """Deleting the lock file under a live run let a second --resume redo infants alongside it."""
    out = tmp_path / "run"
    holder = _holder(out)
    try:
        (out / experiment.LOCK_NAME).unlink()
        if how == "replaced":
            (out / experiment.LOCK_NAME).write_text("mine")
        with pytest.raises(FolderInUse, match="in use by another imagery run"):
            with experiment.locked(out):
                pass
    finally:
        holder.communicate("")
    assert holder.returncode == 0
    if how == "replaced":  # the holder removes only the file it locked
        assert (out / experiment.LOCK_NAME).read_text() == "mine"
    else:
        assert not (out / experiment.LOCK_NAME).exists()


@pytest.mark.skipif(os.name == "nt", reason="POSIX: the folder itself is locked")
def test_an_ablations_row_folders_are_held_by_the_ablation(tmp_path, capsys):
    """An experiment could start in a row folder not yet started; the ablation then died late on it."""
    out = tmp_path / "ablation"
    holder = _holder(out)  # as the ablation holds its folder
    try:
        with pytest.raises(FolderInUse, match="inside .*which is in use by another imagery run"):
            with experiment.locked(out / "all"):
                pass
        assert not (out / "all").exists()
    finally:
        holder.communicate("")
    with experiment.locked(out):  # the ablation's own rows are its own
        with experiment.locked(out / "all"):
            pass
    # A run already in a row folder: the ablation is refused before any row starts.
    holder = _holder(out / "all")
    try:
        capsys.readouterr()
        assert main(["ablation", "--out", str(out), "--rows", "all-c3-all", "all", "--infants", "1", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "in use by another imagery run" in err and err.count("\n") == 1, err
        assert not (out / "all-c3-all").exists()
    finally:
        holder.communicate("")


# -- every backend exits 0 ------------------------------------------------------------------------


def _cli(*argv: str, env: dict | None = None, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "imagery.cli", *argv], timeout, env=env or ENV, **kwargs)


@pytest.mark.parametrize("physics", ["reference", ""])
def test_every_backend_exits_0(tmp_path, physics):
    """With IMAGERY_PHYSICS=reference (an install without a C compiler) infant, inspect and sequence
    wrote their work and then crashed at exit (139): a pymunk space freed after cffi's callbacks."""
    env = dict(ENV, IMAGERY_PHYSICS=physics)
    path = tmp_path / "x.safetensors"
    for argv in (["infant", "--age", "14", "--seed", "0", "--out", str(path)], ["inspect", str(path)],
                 ["sequence", str(path), "--child", "planning", "--posture", "1", "--trials", "2", "--tests", "2"]):
        done = _cli(*argv, env=env)
        assert done.returncode == 0, (argv, done.stderr[-2000:])
        assert "extern" not in done.stderr and "Traceback" not in done.stderr, done.stderr[-2000:]


# -- vector environments --------------------------------------------------------------------------

VECTOR = """
import gymnasium as gym, torch, imagery.envs
torch.set_num_threads(2)
torch.sin(torch.rand(2_000_000))  # the parent's OpenMP pool is used before the fork
for name in ("imagery/RakeToy-v0", "imagery/RakeToyDMP-v0"):
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make(name, posture=4)] * 2)  # the default context: fork
    obs, info = envs.reset(seed=0)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    envs.close()
    print(name, obs.shape, flush=True)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="fork is the default context on Linux")
def test_both_environments_run_under_async_vector_env_with_the_default_context(tmp_path):
    """The env processes deadlocked in libgomp (gomp_team_barrier_wait_end <- vmsSin): the
    parent had used its pool, then forked."""
    done = _run([sys.executable, "-c", VECTOR], 180, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split("\n")[:2] == ["imagery/RakeToy-v0 (2, 128)", "imagery/RakeToyDMP-v0 (2, 128)"], done.stdout


# -- no orphan process ----------------------------------------------------------------------------


def _kill_and_count(process: subprocess.Popen, sig: int, ready, timeout: float = 240) -> list[int]:
    """Once ``ready(processes of its group)``, ``sig`` to ``process`` alone; the processes of its
    group still alive 30 s later (killed then, so that nothing outlives the test)."""
    import time

    deadline = time.monotonic() + timeout
    try:
        while not ready(_runs.processes_in_group(process.pid)):
            assert process.poll() is None, process.communicate()
            assert time.monotonic() < deadline, "never ready"
            time.sleep(0.2)
        os.kill(process.pid, sig)
        process.communicate(timeout=30)
        end = time.monotonic() + 30
        while _runs.processes_in_group(process.pid) and time.monotonic() < end:
            time.sleep(0.2)
        return _runs.processes_in_group(process.pid)
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.communicate()


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="Linux: counts a group's processes in /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_bench_pools_leave_no_process_when_bench_is_killed(sig):
    """bench's process pools had no run-alive pipe: its fork server, resource tracker and a worker
    lived on for minutes after kill -9 or SIGTERM (timeout's)."""
    code = "from imagery import bench; bench._experiment_throughput(1, 4)"
    process = subprocess.Popen([sys.executable, "-c", code], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    # bench, its fork server, the resource tracker and a worker
    assert _kill_and_count(process, sig, lambda group: len(group) >= 4) == []


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="Linux: counts a group's processes in /proc")
def test_imagery_bench_leaves_no_process_after_sigterm():
    """The command itself, as `timeout` stops it: SIGTERM while its experiment workers run."""
    process = subprocess.Popen([sys.executable, "-m", "imagery.cli", "bench", "--quick"], env=ENV, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = {"throughput": 0}

    def ready(group: list[int]) -> bool:  # past the worker start-up: a worker that lasts
        seen["throughput"] = seen["throughput"] + 1 if len(group) >= 4 else 0
        return seen["throughput"] >= 15  # 3 s
    assert _kill_and_count(process, signal.SIGTERM, ready, timeout=480) == []


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="Linux: counts a group's processes in /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
@pytest.mark.parametrize("command", ["ablation", "demo"])
def test_ablation_and_demo_leave_no_process_when_killed(command, sig, tmp_path):
    """Every command that may start processes leaves none 30 s after kill -9 or SIGTERM: the
    ablation's workers, fork server and resource tracker go with it; demo starts none of its own."""
    argv = {"ablation": ["ablation", "--out", str(tmp_path / "ablation"), "--rows", "all", "--infants", "1", "--workers", "2", "--no-progress"],
            "demo": ["demo", "--out", str(tmp_path / "demo")]}[command]
    process = subprocess.Popen([sys.executable, "-m", "imagery.cli", *argv], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True, cwd=tmp_path)
    # The ablation with its fork server, resource tracker and two workers; demo while it draws.
    seen = {"up": 0}

    def ready(group: list[int]) -> bool:
        seen["up"] = seen["up"] + 1 if len(group) >= (5 if command == "ablation" else 1) else 0
        return seen["up"] >= 15  # 3 s at work
    assert _kill_and_count(process, sig, ready, timeout=480) == []


# -- files ----------------------------------------------------------------------------------------


def test_a_link_that_appears_at_the_rename_is_not_replaced_without_force(tmp_path):
    from imagery.files import FileRefused, atomic_path

    victim, out = tmp_path / "victim", tmp_path / "x.safetensors"
    victim.write_text("precious")
    with pytest.raises(FileRefused, match="appeared while it was written; add --force"):
        with atomic_path(out, replace=False) as tmp:
            Path(tmp).write_bytes(b"new")
            out.symlink_to(victim)  # meanwhile
    assert victim.read_text() == "precious" and out.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["victim", "x.safetensors"]  # no temporary left
    out.unlink()
    out.write_text("theirs")  # a regular file appeared: not replaced either
    with pytest.raises(FileRefused, match="appeared"):
        with atomic_path(out, replace=False) as tmp:
            Path(tmp).write_bytes(b"new")
    assert out.read_text() == "theirs"


def test_infant_out_that_appears_during_development_is_not_replaced(tmp_path, monkeypatch, capsys):
    """--out was checked once at the start: a link planted during development had its target overwritten."""
    from imagery.infant import Infant

    victim, out = tmp_path / "victim", tmp_path / "x.safetensors"
    victim.write_text("precious")
    develop = Infant.develop

    def planted(self, *args, **kwargs):
        out.symlink_to(victim)
        return develop(self, *args, **kwargs)

    monkeypatch.setattr(Infant, "develop", planted)
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "spare"))
    (tmp_path / "spare").mkdir()
    capsys.readouterr()
    assert main(["infant", "--age", "14", "--seed", "0", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "appeared while it was written; add --force to replace it; the infant was saved to" in err, err
    assert victim.read_text() == "precious"
    assert len(list((tmp_path / "spare").glob("imagery-x-*.safetensors"))) == 1  # the infant is not lost


SLOW_SAVE = """
import os, sys, time
import imagery.files
def fsync(fd):
    print("saving", flush=True)
    time.sleep(60)
imagery.files.os = type(sys)("os_with_slow_fsync")
imagery.files.os.__dict__.update(os.__dict__, fsync=fsync)
from imagery.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP"])
def test_a_signal_during_a_save_removes_its_temporary_file(tmp_path, name):
    """SIGTERM during a save left .x.safetensors.XXXX.tmp that nothing removed; SIGHUP killed silently."""
    out = tmp_path / "x.safetensors"
    process = subprocess.Popen([sys.executable, "-c", SLOW_SAVE, "infant", "--age", "14", "--seed", "0", "--out", str(out)],
                               env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert process.stdout.readline() == "saving\n", process.communicate()
        assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # the temporary file is there
        os.kill(process.pid, getattr(signal, name))
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
    assert process.returncode == 128 + getattr(signal, name), stderr
    lines = [line for line in stderr.splitlines() if line.strip() and "skill" not in line]
    assert lines == [f"imagery: stopped by {name}; nothing was left half-written"], stderr
    assert list(tmp_path.iterdir()) == []  # no temporary, no checkpoint


def test_demo_checks_every_target_before_writing_any(tmp_path, capsys):
    """demo --out DIR with one bad target failed only after writing the other pictures."""
    out = tmp_path / "demo"
    (out / "skills.png").mkdir(parents=True)  # the third picture's name is a folder
    capsys.readouterr()
    assert main(["demo", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imagery: error: ") and "skills.png" in err and "a folder" in err and err.count("\n") == 1, err
    assert sorted(p.name for p in out.iterdir()) == ["skills.png"]  # nothing written


# -- signals and messages -------------------------------------------------------------------------

SLOW_SHUTDOWN = """
import atexit, sys, time
def slow():  # registered first, so run last: as torch's finalizers are slow
    print("shutting down", flush=True)
    time.sleep(30)
atexit.register(slow)
from imagery import shipped
from imagery.cli import main
sys.argv = ["imagery", "inspect", str(shipped.path(14))]
sys.exit(main())
"""


@pytest.mark.skipif(os.name == "nt", reason="POSIX signals")
def test_ctrl_c_during_the_shutdown_of_a_finished_command_prints_nothing_alarming():
    """Ctrl-C within 1.5 s after a completed run gave a KeyboardInterrupt traceback (torch's _del_library)."""
    process = subprocess.Popen([sys.executable, "-c", SLOW_SHUTDOWN], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    try:
        for line in process.stdout:
            if line == "shutting down\n":
                break
        os.killpg(process.pid, signal.SIGINT)
        stdout, stderr = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
    assert process.returncode == 0 and stderr == "", stderr


def test_the_seed_overflow_of_sequence_is_one_line(capsys):
    """seed 2**64 for imagery sequence printed "Overflow when unpacking long long"."""
    from imagery import shipped

    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # argparse's refusal
        main(["sequence", str(shipped.path(14)), "--child", "planning", "--posture", "1", "--seed", str(2**64)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seed: must be <= 9223372036854775807 (2**63 - 1), got 18446744073709551616" in err, err


def test_an_import_that_exits_is_reported(tmp_path, monkeypatch, capsys):
    """--import of a module that calls sys.exit(0) made inspect exit 0 having done nothing."""
    from imagery import shipped

    (tmp_path / "leaves.py").write_text("import sys\nsys.exit(0)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "leaves", raising=False)
    capsys.readouterr()
    assert main(["inspect", str(shipped.path(14)), "--import", "leaves"]) == 2
    err = capsys.readouterr().err
    assert err == "imagery: error: --import leaves: the module called sys.exit(0) while it was imported; nothing was done " \
                  "(a module for --import must not exit)\n", err


def test_workers_beside_scheduler_is_refused(tmp_path, capsys):
    """--workers was silently ignored beside --scheduler."""
    capsys.readouterr()
    assert main(["experiment", "--quick", "--scheduler", "tcp://127.0.0.1:1", "--workers", "3", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("imagery: error: --workers 3: not used with --scheduler") and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_bench_exits_1_when_its_json_cannot_be_written(tmp_path, monkeypatch, capsys):
    """A failed --json write exited 2 where docs/reliability.md says a failed write exits 1."""
    from imagery import bench
    from imagery.files import WriteFailed

    def full(path, data, *args):
        raise WriteFailed(path, OSError(28, "No space left on device"))

    monkeypatch.setattr(bench, "measure", lambda quick: {"figure": 1})
    monkeypatch.setattr(bench, "rows", lambda report: [("figure", "1")])
    monkeypatch.setattr(bench, "atomic_bytes", full)
    capsys.readouterr()
    assert main(["bench", "--quick", "--json", str(tmp_path / "bench.json")]) == 1
    out, err = capsys.readouterr()
    assert out.startswith("figure  1") and err.count("\n") == 1
    assert "No space left on device" in err and "the figures are printed above" in err, err


def test_a_format_3_checkpoint_is_refused_with_what_to_do(tmp_path, capsys):
    from imagery import checkpoint, shipped
    from imagery.infant import Infant

    infant = Infant.load(shipped.path(14))
    path = checkpoint.write(tmp_path / "old.safetensors", infant._tensors(), infant._metadata(), 3)
    capsys.readouterr()
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "format version 3, this imagery reads version 4" in err, err
    assert "pip install icub-imagery==0.3.0" in err and "imagery infant --age" in err, err


@pytest.mark.skipif(sys.platform != "linux", reason="an address-space limit (RLIMIT_AS) as ulimit -v sets it")
def test_a_low_memory_limit_is_one_line_not_a_spin(tmp_path):
    """Under ``ulimit -v 700000`` ``imagery infant`` spun forever in OpenBLAS's thread start-up
    (deaf to SIGTERM); now it ends at once with one line saying what to do."""
    import resource

    def limited():
        resource.setrlimit(resource.RLIMIT_AS, (700_000 * 1024, 700_000 * 1024))

    env = {k: v for k, v in ENV.items() if k != "OPENBLAS_NUM_THREADS"}  # as a user's shell has it
    command = [sys.executable, "-c", "import sys; from imagery.cli import main; sys.exit(main())"]
    done = _run(command + ["infant", "--age", "14", "--seed", "0", "--out", str(tmp_path / "i.safetensors")], 120,
                env=env, cwd=tmp_path, preexec_fn=limited)
    err = [line for line in done.stderr.splitlines() if line.startswith("imagery")]
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert len(err) == 1 and err[0].startswith("imagery: error: out of memory") and "ulimit -v" in err[0], done.stderr[-2000:]
    assert not (tmp_path / "i.safetensors").exists()
