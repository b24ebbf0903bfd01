"""The longitudinal design (issue 22): an infant that grows up, tests that do not teach,
``imagery experiment --design longitudinal`` end to end, onset and suddenness.

* :meth:`Infant.mature` keeps the DMPs, skills and maps, enables the next detectors of
  the infant's own order and plays only for what is new; its history is saved and
  loaded, and an infant loaded at one age matures exactly as the one that was saved.
* A test on a copy leaves the infant as it was (a test on the infant itself does not).
* The CLI run writes ``curves.csv`` with its exact columns, resumes, and agrees with the
  cross-sectional design where the two must agree: the IM infant at its first age is the
  cross-sectional one, and under planning maturation practice that goes on equals
  practice from the start.
* :func:`suddenness` and :func:`onset_month` on constructed curves.
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import pytest
import torch

from imagery import checkpoint, sequencing
from imagery.checkpoint import CheckpointError
from imagery.cli import main
from imagery.config import AGES, ConfigError, DevelopmentConfig, InfantConfig
from imagery.events import EVENTS
from imagery.experiment import ExperimentConfig, dump_toml, onset_month, run, suddenness
from imagery.infant import FORMAT_VERSION, Infant

#: A quick stage A that still finds skills (a second or so per infant).
QUICK = InfantConfig(development=DevelopmentConfig(max_exploration_batches=6, epochs=2, min_epochs=1, competence_rollouts=3))
#: Two ages per hypothesis, one infant each, two tests per condition.
CONFIG = ExperimentConfig(infants=1, ages=(14, 18), training_levels=(0, 4), im_training_trials=3, tests=2, infant=QUICK, design="longitudinal")


@pytest.fixture(scope="module")
def young():
    """A developed 14-month infant (tests copy it, never change it)."""
    return Infant(14, 3, QUICK).develop()


def _matured(young):
    infant = young.copy()
    return infant.mature(18)


def test_mature_keeps_what_it_learnt_and_enables_the_next_detectors(young):
    before = young.copy()
    old = {name: value.clone() for name, value in before.brain.state_dict().items() if name.startswith(("c1.", "c2.", "c3.", "c4."))}
    infant = _matured(young)
    assert infant.age_months == 18 and len(infant.im_detectors) == AGES[18]
    # The next detectors of its own order, the earlier ones kept; the same as a fresh 18-month infant of that seed.
    assert infant.im_detectors == [EVENTS[i] for i in sorted(infant.detector_order[:4])] == Infant(18, 3, QUICK).im_detectors
    assert set(before.im_detectors) < set(infant.im_detectors)
    # Skills and their DMPs kept, new ones added on free DMPs.
    assert infant.skills[: len(before.skills)] == before.skills
    for skill in before.skills:
        assert torch.equal(infant.theta[skill.dmp], before.theta[skill.dmp])
    assert {s.event for s in infant.skills} - {s.event for s in before.skills}, "played for the new detectors"
    after = infant.brain.state_dict()
    assert all(torch.equal(after[k], v) for k, v in old.items() if k.startswith("c4.")), "stage A does not touch C4"
    assert any(not torch.equal(infant.brain.state_dict()[k], v) for k, v in old.items() if k.startswith("c2.")), "C2 went on learning"
    # History: both ages, what each acquired, rollouts adding up; nothing replayed.
    assert [h["age_months"] for h in infant.history] == [14, 18]
    assert infant.history[0] == before.history[0]
    assert sorted(e for h in infant.history for e in h["acquired"]) == sorted(s.event for s in infant.skills)
    assert infant.rollouts == before.rollouts + infant.history[1]["rollouts"]


def test_mature_refuses_an_age_that_is_not_older_and_an_undeveloped_infant(young):
    with pytest.raises(ValueError, match="older age"):
        young.copy().mature(14)
    with pytest.raises(ValueError, match="age must be one of"):
        young.copy().mature(15)
    with pytest.raises(RuntimeError, match="develop"):
        Infant(14, 3, QUICK).mature(16)


def test_the_history_is_saved_and_loaded_and_a_loaded_infant_matures_the_same(young, tmp_path):
    loaded = Infant.load(young.save(tmp_path / "14.safetensors"))
    assert loaded.history == young.history
    a, b = _matured(young), loaded.mature(18)
    assert a.skills == b.skills and a.history == b.history
    assert all(torch.equal(x, y) for x, y in zip(a.brain.state_dict().values(), b.brain.state_dict().values()))
    again = Infant.load(b.save(tmp_path / "18.safetensors"))
    assert again.history == b.history and again.age_months == 18
    # A history that does not add up is refused, naming the field.
    tensors, meta = checkpoint.read(tmp_path / "18.safetensors", FORMAT_VERSION)
    history = json.loads(json.dumps(meta["history"]))
    history[1]["rollouts"] += 1
    path = checkpoint.write(tmp_path / "bad.safetensors", tensors, meta | {"history": history}, FORMAT_VERSION)
    with pytest.raises(CheckpointError, match="history"):
        Infant.load(path)
    younger = json.loads(json.dumps(meta["history"]))
    younger[1]["age_months"] = 14
    with pytest.raises(CheckpointError, match=r"history\[1\].age_months"):
        Infant.load(checkpoint.write(tmp_path / "bad2.safetensors", tensors, meta | {"history": younger}, FORMAT_VERSION))


def test_a_test_on_a_copy_leaves_the_infant_as_it_was(young):
    infant = young.copy()
    sequencing.train(infant, "reactive", 1, 2)
    state = {k: v.clone() for k, v in infant.brain.state_dict().items()}
    generator, training = infant.generator.get_state(), list(infant.training)
    sequencing.evaluate(infant.copy(), "planning", 4, 3)
    assert torch.equal(infant.generator.get_state(), generator) and infant.training == training
    assert all(torch.equal(v, state[k]) for k, v in infant.brain.state_dict().items())
    sequencing.evaluate(infant, "planning", 4, 3)  # on the infant itself, a test would change what it does next
    assert not torch.equal(infant.generator.get_state(), generator)


def test_a_fixed_detector_order_is_the_same_for_every_infant():
    fixed = InfantConfig(detector_order="fixed")
    assert {tuple(Infant(22, seed, fixed).detector_order) for seed in range(4)} == {tuple(range(len(EVENTS)))}
    assert len({tuple(Infant(22, seed).detector_order) for seed in range(6)}) > 1
    assert all(Infant(22, seed).detector_order[0] == EVENTS.index("pull") for seed in range(6))
    with pytest.raises(ConfigError, match="detector_order"):
        InfantConfig(detector_order="alphabetical")


@pytest.mark.parametrize("rates, expected", [
    ([0.0, 0.0, 1.0, 1.0], (1.0, 1.0, 1.0)),  # one step: sudden
    ([0.0, 0.25, 0.5, 0.75, 1.0], (1.0, 0.25, 0.25)),  # an even ramp over four steps
    ([0.0, 0.6, 0.3, 0.9], (0.9, 0.6, 0.6 / 0.9)),  # a dip: the rise is from the lowest to the highest after it
    ([0.5, 0.5, 0.5], (0.0, 0.0, None)),  # flat: no rise, no suddenness
    ([0.8, 0.4, 0.0], (0.0, 0.0, None)),  # only falling
    ([0.3], (0.0, 0.0, None)),  # a single age
])
def test_suddenness_on_constructed_curves(rates, expected):
    rise, step, sudden = suddenness(rates)
    assert (rise, step) == pytest.approx(expected[:2])
    assert sudden == (None if expected[2] is None else pytest.approx(expected[2]))


def test_onset_is_the_first_age_at_half_success_or_none():
    assert onset_month([(14, 0.0), (16, 0.4), (18, 0.5), (20, 1.0)]) == 18
    assert onset_month([(14, 0.6), (16, 0.0)]) == 14
    assert onset_month([(14, 0.0), (16, 0.49)]) is None


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The longitudinal CLI run (its config from TOML, ``design = "longitudinal"``), and the
    cross-sectional run of the same config through the API."""
    folder = tmp_path_factory.mktemp("longitudinal")
    toml = folder / "config.toml"
    toml.write_text(dump_toml(CONFIG))
    code = main(["experiment", "--config", str(toml), "--out", str(folder / "long"), "--workers", "2", "--no-progress"])
    cross = run(replace(CONFIG, design="cross-sectional"), folder / "cross", workers=2, progress=False)
    return folder, code, cross


def _json(folder, name):
    return json.loads((folder / "results" / f"{name}.json").read_text())


@pytest.mark.slow
def test_the_longitudinal_run_writes_the_curves_and_agrees_with_the_cross_sectional_one(runs):
    folder, code, cross = runs
    out = folder / "long"
    assert code == 0 and cross["failed"] == {}
    with open(out / "curves.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == ["infant", "hypothesis", "age_months", "posture", "child", "successes", "tests"]
        rows = list(reader)
    cells = {(r["hypothesis"], int(r["age_months"]), r["child"], int(r["posture"])) for r in rows}
    assert cells == {(h, a, c, p) for h, ages in (("im", (14, 18)), ("planning", (12, 16))) for a in ages
                     for c in ("reactive", "planning") for p in (1, 4)}
    assert len(rows) == len(cells) and all(r["infant"] == "0" and r["tests"] == "2" for r in rows)
    for name in ("infants.csv", "suddenness.csv", "means.csv", "funnel.csv", "figure.png"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "funnel.csv", newline="") as f:  # posture 4 only: one row per hypothesis, age and child, one infant each
        funnel = list(csv.DictReader(f))
    assert {(r["simulation"], int(r["age_months"]), r["child"]) for r in funnel} == {(h, a, c) for h, a, c, p in cells if p == 4}
    assert all(r["n_infants"] == "1" for r in funnel)
    # The IM infant starts as the cross-sectional 14-month infant of its index ...
    im, planning = _json(out, "im-14to18m-000"), _json(out, "planning-12to16m-000")
    first = {(x["child"], x["posture"]): x["successes"] for x in im["results"] if x["age_months"] == 14}
    assert first == {(x["child"], x["posture"]): x["successes"] for x in _json(folder / "cross", "im-14m-000")["results"]}
    # ... and under planning maturation, 4 trials in all given as 0 then 4 are the cross-sectional 4 trials.
    assert {(x["training_trials"], x["child"], x["posture"]): x["successes"] for x in planning["results"]} == \
        {(x["training_trials"], x["child"], x["posture"]): x["successes"] for x in _json(folder / "cross", "planning-22m-000")["results"]}
    # One checkpoint per infant: the infant at its last age, with its history.
    grown = Infant.load(out / "checkpoints" / "im-14to18m-000.safetensors")
    assert [h["age_months"] for h in grown.history] == [14, 18] and grown.skills and [s.event for s in grown.skills] == im["skills"]


@pytest.mark.slow
def test_a_longitudinal_run_resumes_keeping_every_infant(runs, capsys):
    folder, _, _ = runs
    out = folder / "long"
    before = (out / "curves.csv").read_bytes()
    assert main(["experiment", "--config", str(out / "config.toml"), "--out", str(out), "--resume", "--workers", "1", "--no-progress"]) == 0
    assert "0 infants developed and tested in this run, 2 reused from an earlier run (--resume)" in capsys.readouterr().out
    assert (out / "curves.csv").read_bytes() == before


@pytest.mark.slow
def test_a_longitudinal_resume_refuses_corrupt_first_moves(runs, tmp_path, capsys):
    import shutil

    from imagery.experiment import record_digest

    folder, _, _ = runs
    out = shutil.copytree(folder / "long", tmp_path / "long")
    path = out / "results" / "im-14to18m-000.json"
    record = json.loads(path.read_text())
    record["results"][0]["first_moves"] = {"0": 99}
    record["abilities"][0].pop("stages")
    path.write_text(json.dumps(record | {"record_sha256": record_digest(record)}))
    capsys.readouterr()
    assert main(["experiment", "--config", str(out / "config.toml"), "--out", str(out), "--resume", "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "im-14to18m-000.json" in err and "abilities[0].stages" in err


def test_an_unknown_design_is_refused_in_one_line(tmp_path, capsys):
    assert main(["experiment", "--quick", "--design", "diary", "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "design must be one of cross-sectional, longitudinal" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
@pytest.mark.parametrize("paths", [None, [1, 2], "fewer"])
def test_a_longitudinal_resume_refuses_paths_that_do_not_count_the_successes(runs, tmp_path, capsys, paths):
    """A record without paths, with paths = [1, 2], or counting fewer paths than successes passed
    --resume, then crashed the final tables (or counted wrong)."""
    import shutil

    from imagery.experiment import record_digest

    folder, _, _ = runs
    out = shutil.copytree(folder / "long", tmp_path / "long")
    path = out / "results" / "im-14to18m-000.json"
    record = json.loads(path.read_text())
    entry = next(x for x in record["results"] if x["successes"] > 0)
    if paths is None:
        del entry["paths"]
    elif paths == "fewer":
        entry["paths"] = dict.fromkeys(entry["paths"], 0)
    else:
        entry["paths"] = paths
    path.write_text(json.dumps(record | {"record_sha256": record_digest(record)}))
    capsys.readouterr()
    assert main(["experiment", "--config", str(out / "config.toml"), "--out", str(out), "--resume", "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "im-14to18m-000.json" in err and ".paths must count its" in err, err


@pytest.mark.slow
def test_a_longitudinal_resume_refuses_an_infant_that_never_matured(runs, tmp_path, capsys):
    """The checkpoint of a longitudinal infant must have developed at every age it grew through:
    an 18-month infant developed at once (history [18]), its record made to agree, passed --resume."""
    import hashlib
    import shutil

    from imagery.experiment import record_digest

    folder, _, _ = runs
    out = shutil.copytree(folder / "long", tmp_path / "long")
    checkpoint = out / "checkpoints" / "im-14to18m-000.safetensors"
    grown = Infant.load(checkpoint)
    assert [h["age_months"] for h in grown.history] == [14, 18]
    at_once = Infant(18, grown.seed, grown.config).develop()
    at_once.save(checkpoint, replace=True)
    path = out / "results" / "im-14to18m-000.json"
    record = json.loads(path.read_text())
    record["skills"] = [s.event for s in at_once.skills]
    record["checkpoint_sha256"] = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    path.write_text(json.dumps(record | {"record_sha256": record_digest(record)}))
    capsys.readouterr()
    assert main(["experiment", "--config", str(out / "config.toml"), "--out", str(out), "--resume", "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did not develop at the ages im-14to18m-000 grew through ([18], not [14, 18])" in err, err
