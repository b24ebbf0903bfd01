"""The ``imagery`` command line: infant / inspect / sequence end to end, and bad input.

Every bad option or input must be refused before any work with exit status 2, one
line ``imagery: error: ...`` on stderr (cli.py's contract), no traceback, and nothing
written.  A couple of cases run the installed ``imagery`` script as a subprocess; the
rest call :func:`imagery.cli.main` in-process (argparse errors raise ``SystemExit(2)``
there, which counts as exit status 2).
"""

from __future__ import annotations

import json
import os
import pickle
import random
import re
import shlex
import shutil
import stat
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

import _disks
import _infants
import _runs
from imagery import experiment, sequencing
from imagery.cli import main
from imagery.config import AGES, to_dict
from imagery.events import EVENTS
from imagery.infant import Infant

SCRIPT = Path(sys.executable).with_name("imagery")
COMMAND = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "imagery.cli"]
ENV = dict(os.environ, PYTHONWARNINGS="ignore")


def cli(argv, capsys) -> tuple[int, str, str]:
    """Run ``main(argv)`` in-process: (exit status, stdout, stderr)."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as stop:  # argparse
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def shell(argv, cwd, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(COMMAND + [str(a) for a in argv], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.strip()]


def assert_one_line_error(err: str, *words: str) -> None:
    lines = error_lines(err)
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    assert lines[0].startswith("imagery: error: "), lines[0]
    for word in words:
        assert word in lines[0], (word, lines[0])


# -- a developed infant, made by the CLI ---------------------------------------------------


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """``imagery infant --age 22 --seed S --out F`` (a subprocess; S the reference infant's seed): (F, the finished process)."""
    folder = tmp_path_factory.mktemp("cli-infant")
    path = folder / "infant.safetensors"
    done = shell(["infant", "--age", str(_infants.AGE), "--seed", str(_infants.reference().seed), "--out", path], cwd=folder)
    return path, done


@pytest.fixture
def checkpoint(made, tmp_path):
    """A private copy of the CLI's infant."""
    path, done = made
    assert done.returncode == 0, done.stderr
    return Path(shutil.copy(path, tmp_path / "infant.safetensors"))


def test_infant_command_writes_a_checkpoint(made):
    path, done = made
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert f"wrote {path}" in done.stdout
    infant = Infant.load(path)
    assert (infant.age_months, infant.seed, infant.developed) == (_infants.AGE, _infants.reference().seed, True)
    assert len(infant.im_detectors) == AGES[22] == 6
    assert infant.skills
    assert [p.name for p in path.parent.iterdir()] == ["infant.safetensors"]  # no temporary file left


def test_infant_command_is_the_library_infant(made):
    """The CLI (its own process, its progress bar) develops exactly the reference ``Infant(22, seed).develop()`` (the seed its search found)."""
    path, _ = made
    got, expected = load_file(path), load_file(_infants.reference().path)
    assert set(got) == set(expected)
    for key in expected:
        assert torch.equal(got[key], expected[key]), key


def test_inspect_json(checkpoint, capsys):
    code, out, err = cli(["inspect", checkpoint, "--json"], capsys)
    assert code == 0, err
    summary = json.loads(out)
    infant = Infant.load(checkpoint)
    assert summary["age_months"] == _infants.AGE and summary["seed"] == _infants.reference().seed
    assert summary["im_detectors"] == infant.im_detectors
    assert set(summary["im_detectors"]) <= set(EVENTS) and len(summary["im_detectors"]) == 6
    assert isinstance(summary["skills"], list) and summary["skills"]
    for skill in summary["skills"]:
        assert {"dmp", "event", "competence"} <= set(skill)
        assert isinstance(skill["dmp"], int) and 0 <= skill["dmp"] < 10
        assert skill["event"] in summary["im_detectors"]
        assert 0.0 <= skill["competence"] <= 1.0
    assert [s["event"] for s in summary["skills"]] == [s.event for s in infant.skills]
    assert len({s["dmp"] for s in summary["skills"]}) == len(summary["skills"])  # one DMP per skill


def test_inspect_says_where_the_chain_breaks(checkpoint, capsys):
    """The stages of the chain and its break (imagery.chain), in JSON and in text, as the library has them."""
    from imagery import chain

    expected = chain.chain(Infant.load(checkpoint))
    code, out, err = cli(["inspect", checkpoint, "--json"], capsys)
    assert code == 0, err
    shown = json.loads(out)
    assert shown["chain"] == expected.to_dict() and shown["abilities"] == expected.abilities.to_dict()
    code, out, err = cli(["inspect", checkpoint], capsys)
    assert code == 0, err
    for stage, owned in expected.stages.to_dict().items():
        assert re.search(rf"{'yes' if owned else 'no'}\s+{stage}\s", out), stage
    assert f"where it breaks ({expected.where.code}): {expected.where.sentence}" in out


def test_inspect_text(checkpoint, capsys):
    code, out, err = cli(["inspect", checkpoint], capsys)
    assert code == 0, err
    infant = Infant.load(checkpoint)
    assert f"22-month infant, seed {_infants.reference().seed}" in out
    for skill in infant.skills:
        assert re.search(rf"DMP {skill.dmp}: {re.escape(skill.event)}\s+competence {skill.competence:.2f}", out), out


def test_inspect_text_shows_c1_c2_and_rejected(checkpoint, capsys):
    code, out, err = cli(["inspect", checkpoint], capsys)
    assert code == 0, err
    infant = Infant.load(checkpoint)
    summary = infant.summary()
    assert f"{summary['rejected_movements']} rejected movements" in out
    assert "C1, affordance" in out and "C2, goals" in out
    lines = out.splitlines()
    c1 = lines.index(next(line for line in lines if "C1, affordance" in line))
    assert lines[c1 + 1].split() == ["posture"] + [w for d in range(10) for w in ("DMP", str(d))]
    for p in range(4):  # one row per posture, the JSON's values to 2 decimals
        row = lines[c1 + 2 + p].split()
        assert row[0] == str(p + 1)
        assert [float(v) for v in row[1:]] == pytest.approx(summary["affordance"][str(p + 1)], abs=0.006)
    c2 = lines.index(next(line for line in lines if "C2, goals" in line))
    assert lines[c2 + 1].split() == ["posture"] + list(EVENTS)


def test_version_and_help(capsys):
    from imagery import __version__

    code, out, _ = cli(["--version"], capsys)
    assert code == 0 and out.strip() == f"imagery {__version__}"
    parser = __import__("imagery.cli", fromlist=["_parser"])._parser()
    commands = parser._subparsers._group_actions[0].choices
    assert set(commands) == {"experiment", "ablation", "infant", "inspect", "sequence", "demo", "bench"}
    for name, sub in commands.items():
        assert sub.description and len(sub.description) > 40, name
        for action in sub._actions:
            assert action.help, f"imagery {name} {action.option_strings or action.dest}: no help"


def test_help_and_bad_flags_answer_without_importing_torch():
    """``imagery --help`` (and a sub-command's, and a misspelt flag) answer before torch is imported."""
    probe = ("import sys\nfrom imagery.cli import main\n"
             "for argv in (['--help'], ['experiment', '--help'], ['experiment', '--bogus']):\n"
             "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
             "print('torch' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.stdout.strip().splitlines()[-1] == "False", done.stdout + done.stderr


def test_sequence_seed_and_out(checkpoint, tmp_path, capsys):
    out = tmp_path / "trained.safetensors"
    argv = ["sequence", checkpoint, "--child", "reactive", "--posture", "1", "--trials", "2", "--tests", "4", "--seed", "3"]
    code, first, err = cli(argv + ["--out", out], capsys)
    assert code == 0, err
    assert f"wrote {out}" in first
    trained = Infant.load(out)
    assert trained.training == [{"child": "reactive", "posture": 1, "trials": 2}]
    expected = Infant.load(checkpoint)  # what the library's training with that seed gives (C4 unchanged where no trial is won)
    expected.generator.manual_seed(3)
    sequencing.train(expected, "reactive", 1, 2)
    assert torch.equal(trained.q.state_dict()["weight"], expected.q.state_dict()["weight"])
    code, again, err = cli(argv, capsys)
    assert code == 0, err
    assert again.splitlines()[0] == first.splitlines()[0]  # the same seed, the same result
    code, _, err = cli(argv + ["--out", tmp_path / "missing" / "x.safetensors"], capsys)
    assert code == 2 and "does not exist" in err
    code, _, err = cli(argv[:-1] + ["-1"], capsys)
    assert code == 2


def test_sequence_text(checkpoint, capsys):
    before = checkpoint.read_bytes()
    code, out, err = cli(["sequence", checkpoint, "--child", "planning", "--posture", "4", "--trials", "6", "--tests", "10"], capsys)
    assert code == 0, err
    match = re.search(r"success (\d+)/10 = ([01]\.\d\d)", out)
    assert match, out
    assert int(match[1]) / 10 == pytest.approx(float(match[2]))
    assert checkpoint.read_bytes() == before  # training happens in memory; the file is not changed


def test_sequence_json(checkpoint, capsys):
    code, out, err = cli(["sequence", checkpoint, "--child", "planning", "--posture", "4", "--trials", "6", "--tests", "10", "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    test = result["test"]
    assert result["success_rate"] == pytest.approx(test["successes"] / test["trials"])
    assert (test["trials"], test["child"], test["posture"]) == (10, "planning", 4)
    attempts = test["attempts"]
    assert 10 <= len(attempts) <= 10 * 5
    assert {a["trial"] for a in attempts} == set(range(1, 11))
    for a in attempts:
        assert a["mode"] == "evaluate" and a["performed"] == "real"
        assert 1 <= a["attempt"] <= 5 and 0 <= a["dmp"] < 10 and a["event"] in EVENTS
    won = {a["trial"] for a in attempts if a["retrieved"]}
    assert len(won) == test["successes"]
    assert result["training"]["trials"] == 6 and result["training"]["mode"] == "train"


# -- bad input -------------------------------------------------------------------------------

# Each case: argv (with {tmp} and {ckpt} placeholders), words its error message must hold,
# and whether argparse itself refuses it (cli._Parser makes those one line too).
TOML = {
    "syntax.toml": "infants = [1, 2\n",
    "unknown.toml": "[infant.development]\nepoch = 3\n",
    "wrongtype.toml": 'infants = "many"\n',
    "nested-type.toml": '[infant.table]\ntoy_radius = "big"\n',
    "negative.toml": "[infant.table]\ntoy_radius = -1.0\n",
    "zero.toml": "infants = 0\n",
    "ages.toml": "ages = [13]\n",
    "huge-infants.toml": "infants = 1000000000\n",
    "huge-tests.toml": "tests = 1000000000\n",
    "huge-epochs.toml": "[infant.development]\nepochs = 1000000\n",
    "float-epochs.toml": "[infant.development]\nepochs = 1e6\n",
    "huge-batch.toml": "[infant.development]\nexploration_batch = 100000000\n",
    "huge-camera.toml": "[infant.camera]\nresolution = 65536\n",
    "zero-grid.toml": "[infant.camera]\ngrid = 0\n",
    "nan.toml": "[infant.q]\nlr = nan\n",
    "inf.toml": "[infant.q]\nlr = inf\n",
    "deep.toml": "infants = " + "[" * 5000 + "]" * 5000 + "\n",
}
EXP = ["experiment", "--out", "{tmp}/exp", "--workers", "1", "--no-progress"]
CLUSTER = ["experiment", "--out", "{tmp}/exp", "--no-progress"]  # --workers is refused beside --scheduler
INF = ["infant", "--age", "22", "--seed", "0"]
CASES = {
    # argparse
    "age-13": (["infant", "--age", "13", "--seed", "0", "--out", "{tmp}/i.safetensors"], ["age"], True),
    "age-23": (["infant", "--age", "23", "--seed", "0", "--out", "{tmp}/i.safetensors"], ["age"], True),
    "age-abc": (["infant", "--age", "abc", "--seed", "0", "--out", "{tmp}/i.safetensors"], ["age"], True),
    "seed-negative": (["infant", "--age", "22", "--seed", "-1", "--out", "{tmp}/i.safetensors"], ["seed"], True),
    "infants-0": (EXP + ["--infants", "0"], ["infants"], True),
    "workers-0": (EXP + ["--workers", "0"], ["workers"], True),
    "workers-negative": (EXP + ["--workers", "-2"], ["workers"], True),
    "unknown-command": (["frobnicate"], ["frobnicate"], True),
    "unknown-flag": (EXP + ["--frobnicate"], ["--frobnicate"], True),
    "posture-2": (["sequence", "{ckpt}", "--child", "planning", "--posture", "2"], ["posture"], True),
    "child-smart": (["sequence", "{ckpt}", "--child", "smart", "--posture", "4"], ["child"], True),
    "no-command": ([], ["COMMAND"], True),
    # the command's own checks
    "config-missing": (EXP + ["--config", "{tmp}/missing.toml"], ["missing.toml", "no such"], False),
    "config-syntax": (EXP + ["--config", "{tmp}/syntax.toml"], ["syntax.toml", "TOML"], False),
    "config-unknown-field": (EXP + ["--config", "{tmp}/unknown.toml"], ["development.epoch"], False),
    "config-wrong-type": (EXP + ["--config", "{tmp}/wrongtype.toml"], ["infants", "integer"], False),
    "config-nested-type": (EXP + ["--config", "{tmp}/nested-type.toml"], ["infant.table.toy_radius"], False),
    "config-invalid-value": (EXP + ["--config", "{tmp}/negative.toml"], ["toy_radius"], False),
    "config-infants-0": (EXP + ["--config", "{tmp}/zero.toml"], ["infants"], False),
    "config-bad-age": (EXP + ["--config", "{tmp}/ages.toml"], ["ages"], False),
    "infant-config-unknown-field": (INF + ["--out", "{tmp}/i.safetensors", "--config", "{tmp}/unknown.toml"], ["development.epoch"], False),
    "quick-and-config": (EXP + ["--quick", "--config", "{tmp}/zero.toml"], ["--quick", "--config"], False),
    "out-under-a-file": (EXP + ["--quick", "--out", "{tmp}/afile/x"], ["afile"], False),
    "out-is-a-file": (EXP + ["--quick", "--out", "{tmp}/afile"], ["afile", "not a folder"], False),
    "out-in-proc": (EXP + ["--quick", "--out", "/proc/nonexistent/x"], ["/proc/nonexistent/x"], False),
    "infant-out-under-a-file": (INF + ["--out", "{tmp}/afile/i.safetensors"], ["afile"], False),
    "infant-out-is-a-folder": (INF + ["--out", "{tmp}/adir"], ["adir", "folder"], False),
    "inspect-missing": (["inspect", "{tmp}/missing.safetensors"], ["missing.safetensors", "no such"], False),
    "inspect-folder": (["inspect", "{tmp}/adir"], ["adir"], False),
    "inspect-empty": (["inspect", "{tmp}/empty.safetensors"], ["empty.safetensors"], False),
    "inspect-pickle": (["inspect", "{tmp}/pickle.pkl"], ["pickle.pkl", "not a safetensors"], False),
    "inspect-torch-save": (["inspect", "{tmp}/torch.pt"], ["torch.pt", "not a safetensors"], False),
    "inspect-random-bytes": (["inspect", "{tmp}/random.safetensors"], ["random.safetensors"], False),
    "inspect-truncated-8": (["inspect", "{tmp}/cut-8.safetensors"], ["cut-8.safetensors"], False),
    "inspect-truncated-100": (["inspect", "{tmp}/cut-100.safetensors"], ["cut-100.safetensors"], False),
    "inspect-truncated-half": (["inspect", "{tmp}/cut-half.safetensors"], ["cut-half.safetensors"], False),
    "inspect-truncated-last-byte": (["inspect", "{tmp}/cut-last.safetensors"], ["cut-last.safetensors"], False),
    "inspect-tampered": (["inspect", "{tmp}/tampered.safetensors"], ["tampered.safetensors", "hash"], False),
    "inspect-foreign-safetensors": (["inspect", "{tmp}/foreign.safetensors"], ["foreign.safetensors", "not an imagery checkpoint"], False),
    "sequence-random-bytes": (["sequence", "{tmp}/random.safetensors", "--child", "reactive", "--posture", "1"], ["random.safetensors"], False),
    # issue 15: sizes bounded, every option checked before any work or output
    "infants-huge": (EXP + ["--infants", "1000000000"], ["infants", "10000"], True),
    "workers-huge": (EXP + ["--quick", "--workers", "100000"], ["--workers", "at most"], False),
    "out-empty": (EXP + ["--quick", "--out", ""], ["--out", "empty"], True),
    "infant-out-empty": (INF + ["--out", ""], ["--out", "empty"], True),
    "demo-out-empty": (["demo", "--out", ""], ["--out", "empty"], True),
    "bench-json-empty": (["bench", "--json", ""], ["--json", "empty"], True),
    "scheduler-malformed": (CLUSTER + ["--quick", "--scheduler", "not-an-address"], ["--scheduler", "not-an-address"], False),
    "scheduler-bad-scheme": (CLUSTER + ["--quick", "--scheduler", "xyz://host:1"], ["--scheduler", "xyz"], False),
    "only-unknown": (EXP + ["--quick", "--only", "im-99m-000"], ["--only", "im-99m-000"], False),
    "config-huge-infants": (EXP + ["--config", "{tmp}/huge-infants.toml"], ["infants", "10000"], False),
    "config-huge-tests": (EXP + ["--config", "{tmp}/huge-tests.toml"], ["tests", "1000"], False),
    "config-huge-epochs": (EXP + ["--config", "{tmp}/huge-epochs.toml"], ["infant.development.epochs"], False),
    "config-float-epochs": (EXP + ["--config", "{tmp}/float-epochs.toml"], ["infant.development.epochs", "integer"], False),
    "config-huge-batch": (EXP + ["--config", "{tmp}/huge-batch.toml"], ["infant.development.exploration_batch"], False),
    "config-huge-camera": (EXP + ["--config", "{tmp}/huge-camera.toml"], ["infant.camera", "resolution"], False),
    "config-zero-grid": (EXP + ["--config", "{tmp}/zero-grid.toml"], ["infant.camera", "grid"], False),
    "config-nan": (EXP + ["--config", "{tmp}/nan.toml"], ["infant.q.lr", "finite"], False),
    "config-inf": (EXP + ["--config", "{tmp}/inf.toml"], ["infant.q.lr", "finite"], False),
    "config-deep": (EXP + ["--config", "{tmp}/deep.toml"], ["deep.toml"], False),
    "sequence-tests-huge": (["sequence", "{ckpt}", "--child", "planning", "--posture", "4", "--tests", "1000000000"], ["--tests", "1000"], True),
    "sequence-trials-huge": (["sequence", "{ckpt}", "--child", "planning", "--posture", "4", "--trials", "1000000000"], ["--trials", "1000"], True),
    "sequence-tests-0": (["sequence", "{ckpt}", "--child", "planning", "--posture", "4", "--tests", "0"], ["--tests"], True),
    "bench-json-under-a-file": (["bench", "--json", "{tmp}/afile/bench.json"], ["afile"], False),
    "bench-json-read-only": (["bench", "--json", "/sys/imagery-bench.json"], ["/sys/imagery-bench.json", "not writable"], False),
    "demo-out-under-a-file": (["demo", "--out", "{tmp}/afile/demo"], ["afile"], False),
    "demo-out-read-only": (["demo", "--out", "/sys/imagery-demo"], ["/sys/imagery-demo", "cannot write"], False),
    "experiment-out-read-only": (EXP + ["--quick", "--out", "/sys/imagery-run"], ["/sys/imagery-run", "cannot write"], False),
    # issue 23: outputs replace only regular files (the check is on the link's target); FILE/ is refused;
    # a checkpoint is not replaced without --force; inputs must be regular files (a FIFO blocked, /dev/zero filled memory)
    "infant-out-dev-null": (INF + ["--out", "/dev/null"], ["--out /dev/null", "a character device, not a regular file"], False),
    "infant-out-link-to-dev-null": (INF + ["--out", "{tmp}/null-link"], ["null-link", "links to /dev/null, a character device"], False),
    "infant-out-fifo": (INF + ["--out", "{tmp}/fifo"], ["fifo", "a FIFO"], False),
    "infant-out-dangling-link": (INF + ["--out", "{tmp}/dangling"], ["dangling", "which does not exist"], False),
    "infant-out-trailing-slash": (INF + ["--out", "{tmp}/new/"], ["new/", "names a folder"], False),
    "infant-out-exists": (INF + ["--out", "{tmp}/good.safetensors"], ["good.safetensors", "exists", "--force"], False),
    "sequence-out-exists": (["sequence", "{ckpt}", "--child", "reactive", "--posture", "1", "--out", "{ckpt}"], ["good.safetensors", "--force"], False),
    "sequence-out-dev-null": (["sequence", "{ckpt}", "--child", "reactive", "--posture", "1", "--out", "/dev/null", "--force"], ["/dev/null", "character device"], False),
    "bench-json-dev-null": (["bench", "--json", "/dev/null"], ["--json /dev/null", "a character device"], False),
    "bench-json-fifo": (["bench", "--json", "{tmp}/fifo"], ["--json", "a FIFO"], False),
    "bench-json-trailing-slash": (["bench", "--json", "{tmp}/new/"], ["--json", "names a folder"], False),
    "config-fifo": (EXP + ["--config", "{tmp}/fifo"], ["fifo", "a FIFO (named pipe), not a regular file"], False),
    "config-dev-zero": (EXP + ["--config", "/dev/zero"], ["/dev/zero", "a character device"], False),
    "config-link-to-dev-zero": (EXP + ["--config", "{tmp}/zero-link"], ["zero-link", "links to /dev/zero"], False),
    "config-folder": (EXP + ["--config", "{tmp}/adir"], ["adir", "a folder"], False),
    "infant-config-fifo": (INF + ["--out", "{tmp}/i.safetensors", "--config", "{tmp}/fifo"], ["fifo", "a FIFO"], False),
    "inspect-fifo": (["inspect", "{tmp}/fifo"], ["fifo", "a FIFO"], False),
    "inspect-dev-zero": (["inspect", "/dev/zero"], ["/dev/zero", "a character device"], False),
    "inspect-folder-named": (["inspect", "{tmp}/adir"], ["adir", "a folder, not a regular file"], False),
    "infant-seed-2**64": (["infant", "--age", "22", "--seed", str(2**64), "--out", "{tmp}/i.safetensors"], ["seed", "2**63 - 1", str(2**64)], False),
    "experiment-seed-2**64": (EXP + ["--quick", "--seed", str(2**64)], ["experiment.seed", str(2**63 - 1)], False),
    "sequence-dangling-link": (["sequence", "{tmp}/dangling", "--child", "reactive", "--posture", "1"], ["dangling", "which does not exist"], False),
}


@pytest.fixture(scope="module")
def bad_files(made, tmp_path_factory):
    """A folder of bad inputs; its contents (and those of the copy each test gets) must not change."""
    path, done = made
    assert done.returncode == 0, done.stderr
    folder = tmp_path_factory.mktemp("bad-inputs")
    for name, text in TOML.items():
        (folder / name).write_text(text)
    (folder / "afile").write_text("a file, not a folder\n")
    (folder / "adir").mkdir()
    (folder / "empty.safetensors").write_bytes(b"")
    (folder / "pickle.pkl").write_bytes(pickle.dumps({"theta": [1.0, 2.0], "age_months": 22}))
    torch.save({"theta": torch.zeros(10, 35)}, folder / "torch.pt")
    (folder / "random.safetensors").write_bytes(random.Random(0).randbytes(4096))
    good = path.read_bytes()
    for tag, size in (("8", 8), ("100", 100), ("half", len(good) // 2), ("last", len(good) - 1)):
        (folder / f"cut-{tag}.safetensors").write_bytes(good[:size])
    tampered = bytearray(good)
    tampered[-5] ^= 0x40  # a bit of the last tensor's data
    (folder / "tampered.safetensors").write_bytes(bytes(tampered))
    save_file({"theta": torch.zeros(10, 35)}, folder / "foreign.safetensors")
    shutil.copy(path, folder / "good.safetensors")
    return folder


def _specials(folder: Path) -> None:
    """What copytree cannot copy: a FIFO, links to /dev/null and /dev/zero, a dangling link."""
    os.mkfifo(folder / "fifo")
    (folder / "null-link").symlink_to("/dev/null")
    (folder / "zero-link").symlink_to("/dev/zero")
    (folder / "dangling").symlink_to(folder / "missing")


@pytest.fixture
def bad_case(request, bad_files, tmp_path, monkeypatch):
    """(argv, words) of a case, run in a private copy of the bad inputs (also the cwd)."""
    folder = Path(shutil.copytree(bad_files, tmp_path / "in"))
    _specials(folder)
    monkeypatch.chdir(folder)
    argv, words, _ = CASES[request.param]
    fill = lambda s: s.replace("{tmp}", str(folder)).replace("{ckpt}", str(folder / "good.safetensors"))
    return [fill(a) for a in argv], words, folder


@pytest.mark.parametrize("bad_case", sorted(CASES), indirect=True)
def test_bad_input_is_refused(bad_case, capsys):
    """Status 2, one line naming the problem, no traceback, nothing written (nor any output folder)."""
    argv, words, folder = bad_case
    before = _runs.snapshot(folder)
    code, out, err = cli(argv, capsys)
    assert code == 2, (code, out, err)
    assert "Traceback" not in err + out
    assert_one_line_error(err, *words)
    assert _runs.snapshot(folder) == before, "something was written"
    assert not (folder / "exp").exists() and not (folder / "i.safetensors").exists()
    assert not Path("/proc/nonexistent").exists()
    assert not Path("/sys/imagery-demo").exists() and not Path("/sys/imagery-run").exists()
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode) and stat.S_ISFIFO(os.stat(folder / "fifo").st_mode)
    assert (folder / "null-link").is_symlink() and not (folder / "new").exists()
    assert len(err) < 600, "a bad value is echoed in full"


def test_a_huge_bad_key_is_not_echoed(tmp_path, capsys):
    """A 10 MB misspelt key used to be printed in full."""
    path = tmp_path / "key.toml"
    path.write_text("x" * 500_000 + " = 1\n")
    code, out, err = cli(["experiment", "--config", path, "--out", tmp_path / "exp", "--no-progress"], capsys)
    assert code == 2
    assert_one_line_error(err, "unknown option", "xxxx...")
    assert len(err) < 600 and not (tmp_path / "exp").exists()
    path.write_text("x" * 10_000_000 + " = 1\n")  # and a 10 MB config is not even parsed
    code, out, err = cli(["experiment", "--config", path, "--out", tmp_path / "exp", "--no-progress"], capsys)
    assert code == 2
    assert_one_line_error(err, "more than any config")


def test_an_unreachable_scheduler_is_refused_before_any_output(tmp_path, capsys, monkeypatch):
    """It used to create --out first, so that the rerun was refused without --resume."""
    monkeypatch.setattr(experiment.runner, "SCHEDULER_TIMEOUT", 1.0)
    out = tmp_path / "exp"
    code, _, err = cli(["experiment", "--quick", "--out", out, "--scheduler", "tcp://127.0.0.1:1", "--no-progress"], capsys)
    assert code == 2
    assert_one_line_error(err, "--scheduler", "cannot connect")
    assert not out.exists()


def test_inspect_into_a_closed_pipe_is_quiet(made):
    """``imagery inspect F | head`` used to report "Broken pipe" as an error."""
    path, _ = made
    process = subprocess.Popen(COMMAND + ["inspect", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV)
    process.stdout.close()  # the reader is gone before the first line is written
    _, err = process.communicate(timeout=120)
    assert err.decode() == "", err.decode()
    assert process.returncode == 141  # 128 + SIGPIPE, as if killed by it


def test_inspect_json_is_strict_json(checkpoint, capsys):
    """No bare NaN or Infinity (validated checkpoints cannot hold them)."""
    code, out, _ = cli(["inspect", checkpoint, "--json"], capsys)
    assert code == 0
    json.loads(out, parse_constant=lambda name: pytest.fail(f"{name} in inspect --json"))


@pytest.mark.parametrize("name", [
    "config-unknown-field",
    "inspect-random-bytes",
    "age-13",
])
def test_bad_input_end_to_end(name, bad_files, tmp_path):
    """The installed script in its own process: status 2, one line, no traceback, nothing written."""
    folder = Path(shutil.copytree(bad_files, tmp_path / "in"))
    argv, words, _ = CASES[name]
    argv = [a.replace("{tmp}", str(folder)).replace("{ckpt}", str(folder / "good.safetensors")) for a in argv]
    before = _runs.snapshot(folder)
    done = shell(argv, cwd=folder, timeout=120)
    assert done.returncode == 2, done
    assert "Traceback" not in done.stderr + done.stdout
    assert_one_line_error(done.stderr, *words)
    assert _runs.snapshot(folder) == before


# -- an output folder that already holds an experiment ----------------------------------------


@pytest.fixture
def existing(tmp_path):
    """A copy of a finished (reduced) experiment, and the config file it was run with."""
    out = _runs.copy(tmp_path / "exp")
    config = tmp_path / "reduced.toml"
    config.write_text(experiment.dump_toml(_runs.REDUCED))
    return out, config


def test_experiment_refuses_a_folder_holding_an_experiment(existing, capsys):
    out, config = existing
    before = _runs.snapshot(out)
    code, stdout, err = cli(["experiment", "--config", config, "--out", out, "--workers", "1", "--no-progress"], capsys)
    assert code == 2
    assert_one_line_error(err, "already holds an experiment", "--resume")
    assert _runs.snapshot(out) == before


def test_experiment_refuses_a_folder_holding_only_results(existing, capsys):
    """Even without its config.toml, a folder with results is somebody's experiment."""
    out, config = existing
    (out / "config.toml").unlink()
    before = _runs.snapshot(out)
    code, _, err = cli(["experiment", "--config", config, "--out", out, "--workers", "1", "--no-progress"], capsys)
    assert code == 2
    assert_one_line_error(err, "already holds an experiment")
    assert _runs.snapshot(out) == before


@pytest.mark.parametrize("change", [["--seed", "1"], ["--infants", "2"], ["--quick"]])
def test_resume_refuses_another_config(existing, capsys, change):
    out, config = existing
    before = _runs.snapshot(out)
    argv = ["experiment", "--out", out, "--workers", "1", "--no-progress", "--resume"] + change
    if change != ["--quick"]:
        argv += ["--config", config]
    code, _, err = cli(argv, capsys)
    assert code == 2
    assert_one_line_error(err, "--resume", "another configuration")
    assert _runs.snapshot(out) == before


def test_resume_of_a_finished_experiment_keeps_everything(existing, capsys):
    out, config = existing
    before = _runs.snapshot(out)
    code, stdout, err = cli(["experiment", "--config", config, "--out", out, "--workers", "1", "--no-progress", "--resume"], capsys)
    assert code == 0, err
    assert "0 infants developed and tested in this run, 3 reused from an earlier run (--resume)" in stdout
    after = _runs.snapshot(out)
    assert set(after) == set(before)
    for name, (mtime, data) in before.items():
        if name.startswith(("checkpoints/", "results/")):
            assert after[name] == (mtime, data), name  # not rewritten
    assert after["summary.csv"][1] == before["summary.csv"][1]


# -- resume is safe: nothing kept that this run did not produce (issue 15) ------------------------


def _resume(out, config, capsys, *extra):
    return cli(["experiment", "--config", config, "--out", out, "--workers", "1", "--no-progress", "--resume", *extra], capsys)


def _refused_untouched(out, config, capsys, *words):
    before = _runs.snapshot(out)
    code, _, err = _resume(out, config, capsys)
    assert code == 2, err
    assert "Traceback" not in err
    assert_one_line_error(err, "--resume", *words)
    assert _runs.snapshot(out) == before, "a refused resume wrote something"
    return err


def test_resume_without_config_toml_refuses_another_config(existing, capsys):
    """The issue's worst case: config.toml gone, resumed with other tests: it mixed 2-test and
    3-test infants in one summary and exited 0."""
    out, config = existing
    (out / "config.toml").unlink()
    other = config.with_name("other.toml")
    other.write_text(experiment.dump_toml(replace(_runs.REDUCED, tests=3)))
    _refused_untouched(out, other, capsys, "results/", "another configuration", "tests = 2 there, 3 here")
    other.write_text(experiment.dump_toml(replace(_runs.REDUCED, infant=replace(_runs.REDUCED.infant, q=replace(_runs.REDUCED.infant.q, lr=2e-4)))))
    _refused_untouched(out, other, capsys, "another configuration", "infant.q.lr")


def test_resume_without_config_toml_and_the_same_config_keeps_everything(existing, capsys):
    out, config = existing
    (out / "config.toml").unlink()
    before = _runs.snapshot(out / "results")
    code, stdout, err = _resume(out, config, capsys)
    assert code == 0, err
    assert "0 infants developed and tested in this run, 3 reused from an earlier run (--resume)" in stdout
    assert _runs.snapshot(out / "results") == before
    assert experiment.load_config(out / "config.toml") == _runs.REDUCED  # written back


def test_resume_refuses_a_swapped_checkpoint(existing, capsys):
    out, config = existing
    ckpt = out / "checkpoints"
    shutil.copy(ckpt / "im-22m-000.safetensors", ckpt / "im-14m-000.safetensors")  # another, valid infant
    _refused_untouched(out, config, capsys, "im-14m-000.safetensors", "not the checkpoint")


def test_resume_refuses_swapped_results_and_checkpoint(existing, capsys):
    """Both files of one infant put in the place of another's: the record says whose it is."""
    out, config = existing
    for folder, suffix in (("checkpoints", ".safetensors"), ("results", ".json")):
        shutil.copy(out / folder / f"im-22m-000{suffix}", out / folder / f"im-14m-000{suffix}")
    _refused_untouched(out, config, capsys, "im-14m-000.json", "this file is for im-14m-000")


def test_resume_refuses_a_checkpoint_of_another_config_with_its_hash_recorded(existing, capsys):
    """A consistent pair (record hash = file) whose checkpoint is another infant's config."""
    import hashlib

    from imagery.infant import Infant

    out, config = existing
    ckpt = out / "checkpoints" / "im-14m-000.safetensors"
    infant = Infant.load(ckpt)
    infant.config = replace(infant.config, q=replace(infant.config.q, lr=2e-4))
    infant.save(ckpt)
    path = out / "results" / "im-14m-000.json"
    record = json.loads(path.read_text())
    record["checkpoint_sha256"] = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    path.write_text(json.dumps(_sealed(record)))
    _refused_untouched(out, config, capsys, "im-14m-000.safetensors", "not the developed im-14m-000")


def _sealed(record: dict) -> dict:
    """``record`` with its content hash recomputed: the hash is an integrity check, not authentication,
    so a hostile editor can do this too, and every field is still validated."""
    return record | {"record_sha256": experiment.record_digest(record)}


def _edit_record(out, name, change, seal=True):
    path = out / "results" / f"{name}.json"
    record = json.loads(path.read_text())
    change(record)
    path.write_text(json.dumps(_sealed(record) if seal else record))


RECORD_DAMAGE = {
    # name: (change to im-14m-000's record, words)
    "no-results-key": (lambda r: r.pop("results"), "no 'results' field"),
    "successes-above-tests": (lambda r: r["results"][0].update(successes=3), "results[0].successes"),
    "negative-successes": (lambda r: r["results"][0].update(successes=-1), "results[0].successes"),
    "bool-successes": (lambda r: r["results"][0].update(successes=True), "results[0].successes"),
    "other-tests": (lambda r: r["results"][0].update(tests=5), "results[0].tests"),
    "duplicate-condition": (lambda r: r["results"].__setitem__(1, r["results"][0]), "results[1]"),
    "missing-condition": (lambda r: r["results"].pop(), "results must be a list of 4"),
    "results-a-string": (lambda r: r.update(results="str"), "results must be a list"),
    "other-seed": (lambda r: r.update(seed=r["seed"] + 1), "seed is"),
    "other-version": (lambda r: r.update(imagery_version="0.0.1"), "produced by imagery '0.0.1'"),
    "no-config": (lambda r: r.pop("config"), "no 'config' field"),
    "bad-detectors": (lambda r: r.update(im_detectors=6), "im_detectors"),
    "bad-skills": (lambda r: r.update(skills=["fly"]), "skills must be"),
    "bad-hash": (lambda r: r.update(checkpoint_sha256="0" * 64), "not the checkpoint"),
    # keys a newer run_job adds, checked when present
    "abilities-a-list": (lambda r: r.update(abilities=[1]), "abilities must be"),
    "hook-a-string": (lambda r: r.update(abilities={"has_hook": "yes"}), "abilities must be"),
    "paths-beyond-successes": (lambda r: r["results"][0].update(paths={"one move": r["results"][0]["successes"] + 1}), "results[0].paths"),
    # what funnel.csv reads
    "no-first-moves": (lambda r: r["results"][0].pop("first_moves"), "results[0].first_moves"),
    "first-moves-miscounted": (lambda r: r["results"][0].update(first_moves={"0": 99}), "results[0].first_moves"),
    "first-move-not-a-dmp": (lambda r: r["results"][0].update(first_moves={"x": 1}), "results[0].first_moves"),
    "no-stages": (lambda r: r["abilities"].pop("stages"), "abilities.stages"),
    "stage-not-a-bool": (lambda r: r["abilities"]["stages"].update(hook=1), "abilities.stages"),
    "stages-disagree": (lambda r: r["abilities"]["stages"].update(hook=not r["abilities"]["has_hook"]), "abilities.stages disagree"),
    "hooks-not-dmps": (lambda r: r["abilities"].update(hooks=["x"]), "abilities.hooks"),
}


@pytest.mark.parametrize("name", sorted(RECORD_DAMAGE))
def test_resume_refuses_an_invalid_results_file_naming_it(existing, capsys, name):
    out, config = existing
    change, words = RECORD_DAMAGE[name]
    _edit_record(out, "im-14m-000", change)
    _refused_untouched(out, config, capsys, "im-14m-000.json", words)


def test_resume_refuses_unreadable_or_foreign_results(existing, capsys):
    out, config = existing
    path = out / "results" / "im-14m-000.json"
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 2])  # truncated: not JSON
    _refused_untouched(out, config, capsys, "im-14m-000.json", "not valid JSON")
    path.write_bytes(b"[" * 10_000 + b"]" * 10_000)
    _refused_untouched(out, config, capsys, "im-14m-000.json", "nested")
    path.write_bytes(good)
    shutil.copy(path, out / "results" / "im-16m-000.json")  # an infant this config does not have
    _refused_untouched(out, config, capsys, "im-16m-000.json", "not an infant of this configuration")


def test_resume_keeps_extra_keys_and_cleans_stale_temporaries(existing, capsys):
    """Extra keys (another version of run_job may add some) are kept; temporaries of a killed run go."""
    out, config = existing
    def annotate(record):  # keys this version does not use, at the top and in a condition
        record["note"] = {"by": "a newer run_job"}
        record["results"][0]["note"] = 1

    _edit_record(out, "im-14m-000", annotate)
    stale = [out / "results" / ".im-14m-000.json.abc1_3de.tmp", out / "checkpoints" / ".im-22m-000.safetensors.x8k2m0qz.tmp",
             out / ".summary.csv.y0y0y0y0.tmp", out / ".imagery-probe-a1b2c3d4"]  # atomic_path's and the probe's names
    theirs = [out / ".my-notes.tmp", out / ".notes.abcdefgh.tmp", out / "results" / ".draft.txt.abcdefgh.tmp"]  # a user's
    for path in stale + theirs:
        path.write_bytes(b"half a file")
    kept = (out / "results" / "im-14m-000.json").read_bytes()
    code, stdout, err = _resume(out, config, capsys)
    assert code == 0, err
    assert "0 infants developed and tested in this run, 3 reused from an earlier run (--resume)" in stdout
    assert (out / "results" / "im-14m-000.json").read_bytes() == kept
    assert not any(path.exists() for path in stale)
    assert sorted(out.rglob(".*")) == sorted(theirs)  # only imagery's own temporaries are removed


def test_results_record_their_config_version_and_checkpoint():
    import hashlib

    import imagery

    reference = _runs.reference()
    for path in sorted((reference / "results").iterdir()):
        record = json.loads(path.read_text())
        assert record["config"] == to_dict(_runs.REDUCED)
        assert record["imagery_version"] == imagery.__version__
        assert record["checkpoint_sha256"] == hashlib.sha256((reference / "checkpoints" / f"{path.stem}.safetensors").read_bytes()).hexdigest()
    assert (reference / "config.toml").read_text().startswith(f"# imagery {imagery.__version__}\n")


# -- outputs and inputs are regular files; results carry a content hash; disk full (issue 23) ------


@pytest.fixture(scope="module")
def cheap_toml(tmp_path_factory) -> Path:
    """The cheapest real config (_runs.CHEAP): ``imagery infant --age 14 --config`` takes about a second."""
    path = tmp_path_factory.mktemp("cheap") / "cheap.toml"
    path.write_text(experiment.dump_toml(_runs.CHEAP))
    return path


def test_a_config_with_a_byte_order_mark_is_read(tmp_path):
    """Some editors start UTF-8 files with a BOM; tomllib refused it as "Invalid statement"."""
    plain, marked = tmp_path / "plain.toml", tmp_path / "bom.toml"
    plain.write_text(experiment.dump_toml(_runs.CHEAP))
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert experiment.load_config(marked) == experiment.load_config(plain) == _runs.CHEAP


def test_infant_replaces_an_existing_checkpoint_only_with_force(cheap_toml, tmp_path, capsys):
    out = tmp_path / "infant.safetensors"
    out.write_bytes(b"an earlier infant")
    argv = ["infant", "--age", "14", "--seed", "0", "--config", cheap_toml, "--out", out]
    code, _, err = cli(argv, capsys)
    assert code == 2
    assert_one_line_error(err, "infant.safetensors", "exists", "--force")
    assert out.read_bytes() == b"an earlier infant"
    code, stdout, err = cli(argv + ["--force"], capsys)
    assert code == 0, err
    assert f"wrote {out}" in stdout
    assert Infant.load(out).seed == 0 and [p.name for p in tmp_path.iterdir()] == [out.name]


def test_a_folder_option_means_the_same_folder_with_a_trailing_slash(existing, capsys):
    """``--out DIR/`` is DIR for the folder options (experiment, ablation, demo); a FILE option refuses it."""
    out, config = existing
    code, stdout, err = cli(["experiment", "--config", config, "--out", f"{out}/", "--workers", "1", "--no-progress", "--resume"], capsys)
    assert code == 0, err
    assert "3 reused from an earlier run" in stdout


def test_resume_refuses_a_hand_edited_results_file_in_one_line(existing, capsys):
    """Successes raised to the number of tests used to be kept (a summary rate went from 0.50 to 0.625)."""
    out, config = existing
    path = out / "results" / "im-14m-000.json"
    original = json.loads(path.read_text())
    def raised(record):  # to the number of tests, or down by one where it is already there: the record changes
        first = record["results"][0]
        first["successes"] = first["tests"] if first["successes"] < first["tests"] else first["tests"] - 1

    _edit_record(out, "im-14m-000", raised, seal=False)
    err = _refused_untouched(out, config, capsys, "im-14m-000.json", "content hash mismatch", "delete it to have im-14m-000 redone")
    _edit_record(out, "im-14m-000", lambda r: r.pop("record_sha256"), seal=False)
    _refused_untouched(out, config, capsys, "im-14m-000.json", "record_sha256", "redone")
    path.unlink()  # what the message says: the infant is redone, the same as before
    code, stdout, err = _resume(out, config, capsys)
    assert code == 0, err
    assert "1 infant developed and tested in this run, 2 reused" in stdout
    assert json.loads(path.read_text()) == original


def test_resume_refuses_results_and_checkpoints_that_are_not_regular_files(existing, capsys):
    """A FIFO blocked resume forever (its st_size is 0); a link to /dev/zero filled memory."""
    out, config = existing
    results, ckpt = out / "results" / "im-14m-000.json", out / "checkpoints" / "im-14m-000.safetensors"
    good = results.read_bytes()
    results.unlink()
    os.mkfifo(results)
    _refused_untouched(out, config, capsys, "im-14m-000.json", "a FIFO (named pipe), not a regular file")
    results.unlink()
    results.symlink_to("/dev/zero")
    _refused_untouched(out, config, capsys, "im-14m-000.json", "links to /dev/zero, a character device")
    results.unlink()
    results.write_bytes(good)
    ckpt.unlink()
    ckpt.symlink_to("/dev/zero")
    _refused_untouched(out, config, capsys, "im-14m-000.safetensors", "a character device", "redone")


def _without_progress(err: str) -> str:
    """stderr less the progress bar of ``imagery infant``."""
    return "\n".join(line for line in err.splitlines() if not line.startswith("infant 14 months"))


@_disks.needs_tmpfs
def test_infant_on_a_full_disk_is_saved_to_the_temporary_folder(cheap_toml, tmp_path):
    """Disk full while saving used to be a SafetensorError traceback, and the developed infant was
    lost.  A real full disk: a 64 kB tmpfs (the checkpoint is about 130 kB)."""
    mount, spare = tmp_path / "disk", tmp_path / "spare"
    mount.mkdir()
    spare.mkdir()
    out = mount / "infant.safetensors"
    argv = COMMAND + ["infant", "--age", "14", "--seed", "0", "--config", str(cheap_toml), "--out", str(out)]
    script = f'{shlex.join(argv)}; echo "status $?"; ls -A {shlex.quote(str(mount))}'
    done = _disks.tiny_disk_shell(str(mount), 64, script, dict(ENV, TMPDIR=str(spare)))
    assert "Traceback" not in done.stderr
    assert done.stdout.splitlines()[-1:] == ["status 1"], done  # and ls listed nothing: no temporary left
    assert_one_line_error(_without_progress(done.stderr), f"cannot write {out}", "No space left on device", "nothing was written there",
                          "saved to", str(spare), "mv ")
    kept = [p for p in spare.iterdir()]
    assert len(kept) == 1 and kept[0].suffix == ".safetensors" and str(kept[0]) in done.stderr
    got, expected = load_file(kept[0]), load_file(Infant(14, 0, _runs.CHEAP.infant).develop().save(tmp_path / "expected.safetensors"))
    assert set(got) == set(expected) and all(torch.equal(got[k], expected[k]) for k in expected)


def test_infant_that_can_be_saved_nowhere_says_it_is_lost(cheap_toml, tmp_path):
    """``ulimit -f`` (a real file-size limit, every file of the process): no file, no temporary, one line."""
    out, spare = tmp_path / "out", tmp_path / "spare"
    out.mkdir()
    spare.mkdir()
    done = subprocess.run(COMMAND + ["infant", "--age", "14", "--seed", "0", "--config", str(cheap_toml), "--out", str(out / "i.safetensors")],
                          env=dict(ENV, TMPDIR=str(spare)), capture_output=True, text=True, timeout=300,
                          preexec_fn=_disks.file_size_limit(64 << 10))
    assert done.returncode == 1, done
    assert "Traceback" not in done.stderr
    assert_one_line_error(_without_progress(done.stderr), f"cannot write {out / 'i.safetensors'}", "File too large", "nor in the temporary folder", "lost")
    assert list(out.iterdir()) == [] and list(spare.iterdir()) == []


# -- --import: an infant with a map of one's own -------------------------------------------------

OWN_MAPS = '''\
"""A user's module: a C4 of one's own, registered for its role."""
from imagery.brain import QMap
from imagery.brain import register_map


@register_map("c4")
class TwiceQ(QMap):
    def forward(self, x):
        return 2 * super().forward(x)
'''


@pytest.fixture(scope="module")
def own(tmp_path_factory):
    """(folder holding the module ownmaps.py, the checkpoint of a small developed infant whose C4 is ownmaps.TwiceQ)."""
    import importlib

    from conftest import SMALL

    folder = tmp_path_factory.mktemp("own-maps")
    (folder / "ownmaps.py").write_text(OWN_MAPS)
    sys.path.insert(0, str(folder))
    try:
        ownmaps = importlib.import_module("ownmaps")
    finally:
        sys.path.remove(str(folder))
    infant = Infant(22, 5, SMALL, maps={"c4": ownmaps.TwiceQ}).develop()
    return folder, infant.save(folder / "own.safetensors")


def _with_path(*folders) -> dict[str, str]:
    """ENV with ``folders`` first on PYTHONPATH (the tests' own PYTHONPATH, the worktree, kept after them)."""
    return dict(ENV, PYTHONPATH=os.pathsep.join([*map(str, folders), *filter(None, [ENV.get("PYTHONPATH")])]))


@pytest.mark.slow
def test_import_opens_an_infant_with_a_map_of_ones_own(own, tmp_path):
    folder, path = own
    run = lambda argv, env, cwd=tmp_path: subprocess.run(COMMAND + [str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)  # noqa: E731
    refused = run(["inspect", path], _with_path(folder))  # its module not imported: the file names a class loading cannot find
    assert refused.returncode == 2
    assert_one_line_error(refused.stderr, "maps.c4 must name an nn.Module subclass of an imported module", "--import MODULE", "ownmaps:TwiceQ")

    shown = run(["inspect", path, "--json", "--import", "ownmaps"], _with_path(folder))  # found on PYTHONPATH
    assert shown.returncode == 0, shown.stderr
    assert [s["event"] for s in json.loads(shown.stdout)["skills"]] == [s.event for s in Infant.load(path).skills]
    here = run(["inspect", path, "--import", "ownmaps"], ENV, cwd=folder)  # found in the current folder
    assert here.returncode == 0, here.stderr
    assert "22-month infant, seed 5" in here.stdout

    out = tmp_path / "trained.safetensors"
    trained = run(["sequence", path, "--import", "ownmaps", "--child", "reactive", "--posture", "4", "--trials", "2", "--tests", "2", "--out", out], _with_path(folder))
    assert trained.returncode == 0, trained.stderr
    infant = Infant.load(out)  # ownmaps is imported in this process (the fixture)
    assert type(infant.q).__qualname__ == "TwiceQ" and type(infant.q).__module__ == "ownmaps"
    assert infant.training == [{"child": "reactive", "posture": 4, "trials": 2}]


@pytest.mark.parametrize("module, words", [
    ("imagery_no_such_module", ["--import imagery_no_such_module: ModuleNotFoundError: No module named 'imagery_no_such_module'"]),
    ("brokenmaps", ["--import brokenmaps: RuntimeError: this module fails while it is imported"]),
    ("badsyntax", ["--import badsyntax: SyntaxError"]),
    ("../ownmaps.py", ["argument --import: expected a module name such as mymaps"]),
    ("", ["argument --import: expected a module name"]),
])
@pytest.mark.parametrize("command", ["inspect", "sequence"])
def test_a_module_that_cannot_be_imported_is_one_line(own, tmp_path, monkeypatch, capsys, command, module, words):
    folder, path = own
    (tmp_path / "brokenmaps.py").write_text('raise RuntimeError("this module fails while it is imported\\nsecond line")\n')
    (tmp_path / "badsyntax.py").write_text("class (:\n")
    monkeypatch.chdir(tmp_path)
    extra = ["--child", "reactive", "--posture", "4", "--out", tmp_path / "out.safetensors"] if command == "sequence" else []
    path_before = list(sys.path)
    code, out, err = cli([command, path, "--import", module, *extra], capsys)
    assert code == 2 and out == ""
    assert_one_line_error(err, *words)
    assert sys.path == path_before  # the current folder was on the path only while importing
    assert not (tmp_path / "out.safetensors").exists()
