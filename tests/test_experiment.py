"""The two simulations at population scale (docs/model.md, "The simulations").

* ``imagery experiment --quick`` (the real CLI, in-process, two local workers) writes
  every condition of both simulations: summary.csv with its exact columns, a PNG
  figure, one loadable checkpoint and one results file per simulated infant, and the
  config it ran (read back equal to :func:`~imagery.experiment.quick_config`).
* The results do not depend on how the work is spread: the reduced config of
  ``tests/_runs.py`` on one local worker, on two, and on a Dask cluster (loopback)
  give byte-identical summaries and results and identical checkpoint tensors.
* :func:`~imagery.experiment.wilson` and :func:`~imagery.experiment.summarise` on
  hand-made numbers.
"""

from __future__ import annotations

import csv
import json
import logging
import random
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import _runs
from imagery import experiment
from imagery.cli import main
from imagery.config import AGES
from imagery.events import EVENTS
from imagery.experiment import TRIALS_AGE, load_config, quick_config, summarise, wilson
from imagery.infant import Infant

COLUMNS = ["simulation", "age_months", "im_detectors", "training_trials", "child", "posture",
           "n_infants", "success_rate", "ci_low", "ci_high",
           "hook_share", "one_move_share", "one_move", "hook_then_pull", "other_sequence"]
CHILDREN = ("reactive", "planning")
POSTURES = (1, 4)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _rows(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames), list(reader)


def _expected_conditions(config) -> set[tuple]:
    """(simulation, age, detectors, training trials, child, posture) of every condition."""
    im = {("im", age, AGES[age], config.im_training_trials, c, p) for age in config.ages for c in CHILDREN for p in POSTURES}
    planning = {("planning", TRIALS_AGE[t], 6, t, c, p) for t in config.training_levels for c in CHILDREN for p in POSTURES}
    return im | planning


def _condition(row: dict) -> tuple:
    return (row["simulation"], int(row["age_months"]), int(row["im_detectors"]), int(row["training_trials"]), row["child"], int(row["posture"]))


# -- the real quick run ---------------------------------------------------------------


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """``imagery experiment --quick`` run once: (its output folder, its exit code)."""
    out = tmp_path_factory.mktemp("quick") / "run"
    code = main(["experiment", "--quick", "--out", str(out), "--workers", "2", "--no-progress"])
    return out, code


@pytest.mark.slow
def test_quick_run_succeeds_and_writes_its_files(quick):
    out, code = quick
    assert code == 0
    for name in ("summary.csv", "funnel.csv", "figure.png", "config.toml"):
        assert (out / name).is_file(), name
    assert (out / "checkpoints").is_dir() and (out / "results").is_dir()
    leftovers = [str(p.relative_to(out)) for p in out.rglob(".*")]
    assert leftovers == [], f"temporary files left behind: {leftovers}"


@pytest.mark.slow
def test_quick_summary_has_exactly_the_columns_and_every_condition(quick):
    out, _ = quick
    config = quick_config()
    header, rows = _rows(out / "summary.csv")
    assert header == COLUMNS
    conditions = [_condition(r) for r in rows]
    assert len(conditions) == len(set(conditions)), "a condition appears twice"
    assert set(conditions) == _expected_conditions(config)
    assert len(rows) == len(config.ages) * 4 + len(config.training_levels) * 4 == 44
    # Simulation 2: training trials 0, 2, ..., 10 standing for 12..22 months.
    planning = {(int(r["training_trials"]), int(r["age_months"])) for r in rows if r["simulation"] == "planning"}
    assert planning == {(t, 12 + t) for t in range(0, 11, 2)}


@pytest.mark.slow
def test_quick_summary_rates_and_intervals(quick):
    """Each row pools its condition's results as stored (results/*.json): the successes of its
    infants out of n_infants x tests, and the Wilson interval of those."""
    out, _ = quick
    config = quick_config()
    _, rows = _rows(out / "summary.csv")
    records = [json.loads(path.read_text()) for path in (out / "results").glob("*.json")]
    for row in rows:
        assert int(row["n_infants"]) == config.infants
        key = (int(row["training_trials"]), row["child"], int(row["posture"]))
        pooled = [
            result for record in records
            if record["simulation"] == row["simulation"] and (row["simulation"] == "planning" or record["age_months"] == int(row["age_months"]))
            for result in record["results"] if (result["training_trials"], result["child"], result["posture"]) == key
        ]
        assert len(pooled) == config.infants, row
        successes, n = sum(r["successes"] for r in pooled), sum(r["tests"] for r in pooled)
        assert n == config.infants * config.tests, row
        assert float(row["success_rate"]) == pytest.approx(successes / n, abs=5e-5), row  # written to 4 decimals
        assert (float(row["ci_low"]), float(row["ci_high"])) == pytest.approx(wilson(successes, n), abs=1e-4), row


@pytest.mark.slow
def test_quick_funnel_agrees_with_the_records(quick):
    """funnel.csv: one row per simulation, age (level) and child, its shares recounted from the results files."""
    from imagery import chain
    from imagery.experiment import FUNNEL_COLUMNS
    from imagery.experiment.statistics import bootstrap_mean

    out, _ = quick
    columns, rows = _rows(out / "funnel.csv")
    assert tuple(columns) == FUNNEL_COLUMNS
    config = quick_config()
    expected = {("im", age, config.im_training_trials, c) for age in config.ages for c in CHILDREN}
    expected |= {("planning", TRIALS_AGE[t], t, c) for t in config.training_levels for c in CHILDREN}
    assert {(r["simulation"], int(r["age_months"]), int(r["training_trials"]), r["child"]) for r in rows} == expected
    records = [json.loads(p.read_text()) for p in sorted((out / "results").iterdir())]
    for row in rows:
        group = [(rec, x) for rec in records for x in rec["results"] if rec["simulation"] == row["simulation"] and x["posture"] == 4
                 and x["child"] == row["child"] and x["training_trials"] == int(row["training_trials"])
                 and (rec["simulation"] == "planning" or rec["age_months"] == int(row["age_months"]))]
        assert int(row["n_infants"]) == len(group) == config.infants
        for stage in chain.STAGES:
            assert float(row[stage]) == pytest.approx(sum(rec["abilities"]["stages"][stage] for rec, _ in group) / len(group))
        owners = [(rec, x) for rec, x in group if rec["abilities"]["has_hook"]]
        assert int(row["owners"]) == len(owners)
        if not owners:
            assert row["owners_hook_first"] == row["owners_success"] == row["owners_success_low"] == row["owners_always"] == ""
            continue
        tests = sum(x["tests"] for _, x in owners)
        first = sum(x["first_moves"].get(str(a), 0) for rec, x in owners for a in rec["abilities"]["hooks"])
        assert float(row["owners_hook_first"]) == pytest.approx(first / tests, abs=1e-4)
        assert float(row["owners_success"]) == pytest.approx(sum(x["successes"] for _, x in owners) / tests, abs=1e-4)
        # The interval is over owners, each owner's own success rate resampled, and holds the pooled share.
        rates = sorted(x["successes"] / x["tests"] for _, x in owners)
        low, high = float(row["owners_success_low"]), float(row["owners_success_high"])
        assert (low, high) == bootstrap_mean(rates)[1:]
        assert min(rates) <= low <= float(row["owners_success"]) <= high <= max(rates)
        assert float(row["owners_always"]) == pytest.approx(sum(r == 1 for r in rates) / len(owners), abs=1e-4)
        assert float(row["owners_never"]) == pytest.approx(sum(r == 0 for r in rates) / len(owners), abs=1e-4)
        by_path = sum(float(row[f"owners_{p.replace(' ', '_')}"]) for p in ("one move", "hook then pull", "other sequence"))
        assert by_path == pytest.approx(float(row["owners_success"]), abs=1e-3)
    # Each test trial has one first move; the stages are the chain's of the infant itself.
    for rec in records:
        for x in rec["results"]:
            assert sum(x["first_moves"].values()) == (x["tests"] if rec["skills"] else 0)
    first = records[0]
    infant = Infant.load(out / "checkpoints" / f"{first['job']}.safetensors")
    can = chain.abilities(infant)
    assert first["abilities"]["stages"] == chain.stages(can).to_dict() and first["abilities"]["hooks"] == can.hooks


@pytest.mark.slow
def test_quick_figure_is_a_png(quick):
    out, _ = quick
    data = (out / "figure.png").read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR" and data[-8:-4] == b"IEND"
    from PIL import Image

    with Image.open(out / "figure.png") as image:
        image.verify()
    with Image.open(out / "figure.png") as image:
        width, height = image.size
    assert width > 300 and height > 200


@pytest.mark.slow
def test_quick_checkpoints_one_loadable_infant_each(quick):
    out, _ = quick
    config = quick_config()
    jobs = {job.name: job for job in experiment.jobs(config)}
    assert len(jobs) == len(config.ages) * config.infants + config.infants
    files = {p.name for p in (out / "checkpoints").iterdir()}
    assert files == {f"{name}.safetensors" for name in jobs}
    assert {p.name for p in (out / "results").iterdir()} == {f"{name}.json" for name in jobs}
    for name, job in jobs.items():
        infant = Infant.load(out / "checkpoints" / f"{name}.safetensors")
        simulation, age, index = name.split("-")
        assert (simulation, f"{infant.age_months}m", int(index)) == (job.simulation, age, job.index)
        assert infant.age_months == job.age_months
        assert infant.seed == job.seed
        assert infant.developed
        assert len(infant.im_detectors) == AGES[job.age_months]
        record = json.loads((out / "results" / f"{name}.json").read_text())
        assert (record["job"], record["seed"], record["im_detectors"]) == (name, job.seed, len(infant.im_detectors))
        assert record["skills"] == [s.event for s in infant.skills]
        assert set(record["skills"]) <= set(EVENTS)
        levels = config.training_levels if simulation == "planning" else (config.im_training_trials,)
        assert sorted((r["training_trials"], r["child"], r["posture"]) for r in record["results"]) == sorted(
            (t, c, p) for t in levels for c in CHILDREN for p in POSTURES)
        assert all(r["tests"] == config.tests and 0 <= r["successes"] <= r["tests"] for r in record["results"])


@pytest.mark.slow
def test_quick_config_is_written_and_reads_back(quick):
    out, _ = quick
    assert load_config(out / "config.toml") == quick_config()


# -- the same results whatever the workers ----------------------------------------------


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    out = tmp_path_factory.mktemp("workers2") / "run"
    outcome = experiment.run(_runs.REDUCED, out, workers=2, progress=False)
    return out, outcome


@pytest.fixture(scope="module")
def on_dask(tmp_path_factory):
    from dask.distributed import LocalCluster

    out = tmp_path_factory.mktemp("dask") / "run"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        outcome = experiment.run(_runs.REDUCED, out, scheduler=cluster.scheduler_address, progress=False)
    return out, outcome


@pytest.fixture(scope="module", params=["workers=2", "dask"])
def other_run(request):
    return request.getfixturevalue({"workers=2": "two_workers", "dask": "on_dask"}[request.param])


@pytest.mark.slow
def test_reduced_run_completes(other_run):
    out, outcome = other_run
    jobs = experiment.jobs(_runs.REDUCED)
    assert outcome["failed"] == {}
    assert (outcome["done"], outcome["skipped"]) == (len(jobs), 0) == (3, 0)
    assert {_condition({k: str(v) for k, v in r.items()}) for r in outcome["table"]} == _expected_conditions(_runs.REDUCED)


@pytest.mark.slow
def test_same_summary_and_results_whatever_the_workers(other_run):
    out, _ = other_run
    reference = _runs.reference()
    assert (out / "summary.csv").read_bytes() == (reference / "summary.csv").read_bytes()
    assert (out / "config.toml").read_bytes() == (reference / "config.toml").read_bytes()
    names = sorted(p.name for p in (reference / "results").iterdir())
    assert sorted(p.name for p in (out / "results").iterdir()) == names
    for name in names:
        assert (out / "results" / name).read_bytes() == (reference / "results" / name).read_bytes(), name


@pytest.mark.slow
def test_same_checkpoint_tensors_whatever_the_workers(other_run):
    out, _ = other_run
    reference = _runs.reference()
    names = sorted(p.name for p in (reference / "checkpoints").iterdir())
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == names
    for name in names:
        expected = load_file(reference / "checkpoints" / name)
        got = load_file(out / "checkpoints" / name)
        assert set(got) == set(expected), name
        for key in expected:
            assert torch.equal(got[key], expected[key]), f"{name}: {key}"


# -- wilson and summarise -----------------------------------------------------------------


def test_wilson_is_exact_at_zero_and_all():
    for n in (1, 4, 10, 40):
        assert wilson(0, n)[0] == 0.0
        assert wilson(n, n)[1] == 1.0


def test_wilson_bounds_and_symmetry():
    assert wilson(0, 10)[0] == 0.0
    assert wilson(10, 10)[1] == 1.0
    low, high = wilson(5, 10)
    assert low + high == pytest.approx(1.0, abs=1e-12)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)  # the textbook value
    assert wilson(0, 0) == (0.0, 1.0)
    for n in (1, 4, 10, 40):
        for k in range(n + 1):
            lo, hi = wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            # mirror image: k successes out of n <-> n - k failures
            assert (lo, hi) == pytest.approx(tuple(1 - x for x in reversed(wilson(n - k, n))), abs=1e-12)
    # more trials, narrower interval
    assert wilson(20, 40)[1] - wilson(20, 40)[0] < high - low


def _record(simulation, age, index, detectors, results):
    return {"job": f"{simulation}-{age}m-{index:03d}", "simulation": simulation, "age_months": age, "index": index,
            "seed": index, "im_detectors": detectors, "skills": [],
            "abilities": {"has_hook": index == 1, "one_move_posture4": False},
            "results": [{"training_trials": t, "child": c, "posture": p, "successes": s, "tests": n,
                         "paths": {"one move": s if p == 1 else 0, "hook then pull": 0 if p == 1 else s, "other sequence": 0}}
                        for t, c, p, s, n in results]}


def test_summarise_pools_successes_across_infants():
    config = _runs.REDUCED
    records = [
        _record("im", 14, 0, 2, [(10, "reactive", 1, 1, 2), (10, "planning", 4, 0, 2)]),
        _record("im", 14, 1, 2, [(10, "reactive", 1, 2, 2), (10, "planning", 4, 1, 2)]),
        _record("planning", 22, 0, 6, [(0, "reactive", 1, 0, 2), (10, "reactive", 1, 2, 2)]),
        _record("planning", 22, 1, 6, [(0, "reactive", 1, 1, 2), (10, "reactive", 1, 2, 2)]),
    ]
    table = summarise(config, records)
    rows = {(r["simulation"], r["age_months"], r["training_trials"], r["child"], r["posture"]): r for r in table}
    assert len(rows) == len(table) == 4
    pooled = rows["im", 14, 10, "reactive", 1]
    assert (pooled["n_infants"], pooled["success_rate"], pooled["im_detectors"]) == (2, 0.75, 2)
    assert (pooled["ci_low"], pooled["ci_high"]) == pytest.approx(wilson(3, 4), abs=1e-4)
    assert rows["im", 14, 10, "planning", 4]["success_rate"] == 0.25
    # one of the two infants has a hook; successes are counted by the path that got there
    assert (pooled["hook_share"], pooled["one_move_share"], pooled["one_move"], pooled["hook_then_pull"]) == (0.5, 0.0, 3, 0)
    assert rows["im", 14, 10, "planning", 4]["hook_then_pull"] == 1
    # simulation 2: training trials stand for age (0 -> 12 months, 10 -> 22), all six detectors
    assert rows["planning", 12, 0, "reactive", 1]["success_rate"] == 0.25
    assert rows["planning", 22, 10, "reactive", 1]["success_rate"] == 1.0
    assert {r["im_detectors"] for r in table if r["simulation"] == "planning"} == {6}
    assert set(table[0]) == set(COLUMNS)
    # the order of the records does not matter
    shuffled = records[:]
    random.Random(0).shuffle(shuffled)
    assert summarise(config, shuffled) == table


def test_onset_steps_do_not_depend_on_the_order_infants_finished():
    """The bootstrap's intervals are a function of the infants, not of their completion order."""
    import random

    rng = random.Random(3)
    records = [
        {"job": f"im-{age}m-{i:03d}", "simulation": "im", "age_months": age,
         "results": [{"child": child, "posture": 4, "successes": rng.randint(0, 10), "tests": 10} for child in ("reactive", "planning")]}
        for age in (14, 16, 18) for i in range(8)
    ]
    rows = experiment.onset_steps(records)
    assert [(r["child"], r["from_months"], r["to_months"]) for r in rows] == [
        (c, a, b) for c in ("reactive", "planning") for a, b in ((14, 16), (16, 18))
    ]
    for r in rows:
        assert r["ci_low"] <= r["step"] <= r["ci_high"] and r["n_from"] == r["n_to"] == 8
    shuffled = records[:]
    rng.shuffle(shuffled)
    assert experiment.onset_steps(shuffled) == rows
