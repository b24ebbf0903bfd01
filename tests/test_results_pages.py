"""The results the README and docs/results.md show are the docs' run files.

docs/summary.csv, steps.csv and funnel.csv are the default run's files, docs/hundred/ the
100-infant run's, docs/suddenness.csv and infants.csv the longitudinal run's (docs/results.md
says which command made each).  The pages' tables are
those files, rounded: a rerun that changes a file and not the page fails here.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
RUNS = {"default": DOCS, "hundred": DOCS / "hundred"}
SIMULATION = {"im": "1 (IM)", "planning": "2 (planning)"}
README_AGES = (14, 16, 18, 20, 22)


def rows(folder: Path, name: str) -> list[dict[str, str]]:
    with open(folder / name, newline="") as f:
        return list(csv.DictReader(f))


def f2(x: str) -> str:
    return f"{float(x):.2f}"


def _order(key: tuple) -> tuple:
    return key[0] != "im", key[1]


def summary_table(folder: Path) -> list[str]:
    """docs/results.md's table of success rates, from a run's summary.csv."""
    by: dict[tuple, dict] = defaultdict(dict)
    for r in rows(folder, "summary.csv"):
        by[(r["simulation"], int(r["age_months"]), r["im_detectors"], r["training_trials"])][(r["child"], int(r["posture"]))] = r

    def rate(r: dict) -> str:
        return f"{f2(r['success_rate'])} [{f2(r['ci_low'])}, {f2(r['ci_high'])}]"

    out = []
    for key in sorted(by, key=_order):
        d = by[key]
        r4, p4 = d[("reactive", 4)], d[("planning", 4)]
        paths = " / ".join(str(int(r4[c]) + int(p4[c])) for c in ("one_move", "hook_then_pull", "other_sequence"))
        out.append(f"| {SIMULATION[key[0]]} | {key[1]} | {key[2]} | {key[3]} | {rate(d[('reactive', 1)])} | {rate(d[('planning', 1)])} "
                   f"| {rate(r4)} | {rate(p4)} | {f2(r4['hook_share'])} | {f2(r4['one_move_share'])} | {paths} |")
    return out


def steps_table(folder: Path) -> list[str]:
    """docs/results.md's table of the steps between ages at posture 4, from a run's steps.csv."""
    return [f"| {r['child']} | {r['from_months']} -> {r['to_months']} months | {float(r['step']):+.2f} | [{float(r['ci_low']):+.2f}, {float(r['ci_high']):+.2f}] |"
            for r in rows(folder, "steps.csv") if r["posture"] == "4"]


def funnel_table(folder: Path) -> list[str]:
    """docs/results.md's funnel, from a run's funnel.csv."""
    by: dict[tuple, dict] = defaultdict(dict)
    for r in rows(folder, "funnel.csv"):
        by[(r["simulation"], int(r["age_months"]))][r["child"]] = r
    out = []
    for key in sorted(by, key=_order):
        r, p = by[key]["reactive"], by[key]["planning"]
        owners = int(r["owners"])

        def used(x: dict) -> str:
            return "- / -" if owners == 0 else f"{f2(x['owners_hook_first'])} / {f2(x['owners_success'])} [{f2(x['owners_success_low'])}, {f2(x['owners_success_high'])}]"

        split = "- / -" if owners == 0 else f"{f2(r['owners_always'])} / {f2(r['owners_never'])}"
        out.append(f"| {SIMULATION[key[0]]} | {key[1]} | {r['n_infants']} | {f2(r['pull_from_1'])} | {f2(r['event_from_4'])} | {f2(r['action_s'])} "
                   f"| {f2(r['hook'])} | {f2(r['one_move'])} | {owners} | {used(r)} | {split} | {used(p)} |")
    return out


@pytest.mark.parametrize("table", [summary_table, steps_table, funnel_table], ids=lambda t: t.__name__)
@pytest.mark.parametrize("run", list(RUNS))
def test_the_results_page_shows_the_run_files(run, table):
    page = (DOCS / "results.md").read_text()
    expected = table(RUNS[run])
    assert expected
    assert "\n".join(expected) in page, f"docs/results.md does not show {RUNS[run].relative_to(ROOT)}'s {table.__name__}"


HYPOTHESIS = {"im": "IM maturation", "planning": "planning maturation"}


def test_the_longitudinal_table_is_the_longitudinal_run():
    """Per hypothesis and child: the infants that rise, suddenness, onsets (suddenness.csv, infants.csv)."""
    onsets: dict[tuple, list[int]] = defaultdict(list)
    for r in rows(DOCS, "infants.csv"):
        if r["onset_months"]:
            onsets[(r["hypothesis"], r["child"])].append(int(r["onset_months"]))
    expected = []
    for r in rows(DOCS, "suddenness.csv"):
        ages = onsets[(r["hypothesis"], r["child"])]
        assert len(ages) == int(r["n_onset"])
        by_age = ", ".join(f"{age}: {ages.count(age)}" for age in sorted(set(ages)))
        expected.append(f"| {HYPOTHESIS[r['hypothesis']]} | {r['child']} | {r['n_rising']} of {r['n_infants']} | {f2(r['suddenness'])} [{f2(r['ci_low'])}, {f2(r['ci_high'])}] "
                        f"| {r['n_onset']} ({by_age}) | {float(r['median_onset_months']):g} |")
    assert len(expected) == 4
    assert "\n".join(expected) in (DOCS / "results.md").read_text(), "docs/results.md does not show docs/suddenness.csv and infants.csv"


README_HEADER = "| | 14 months | 16 | 18 | 20 | 22 |"


def readme_table(nth: int) -> dict[str, list[str]]:
    """The README's ``nth`` table by age (0: success on situation 4, 1: the funnel): row label -> cells."""
    lines = (ROOT / "README.md").read_text().splitlines()
    start = [i for i, line in enumerate(lines) if line == README_HEADER][nth]
    table = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        table[cells[0]] = cells[1:]
    return table


def test_the_readme_results_are_the_default_run():
    rate = {(r["simulation"], int(r["age_months"]), r["child"], int(r["posture"])): f2(r["success_rate"]) for r in rows(DOCS, "summary.csv")}
    shown = {label.split(" (")[0]: cells for label, cells in readme_table(0).items()}
    for label, simulation in (("simulation 1", "im"), ("simulation 2", "planning")):
        assert shown[label] == [f"{rate[(simulation, age, 'reactive', 4)]} / {rate[(simulation, age, 'planning', 4)]}" for age in README_AGES], label


def test_the_readme_funnel_is_the_default_run():
    stages = {"a pull that retrieves from posture 1": "pull_from_1", "an interaction skill causing its own event from posture 4": "event_from_4",
              "a hook whose first move is such a skill (the seed's action-S)": "action_s", "any hook": "hook",
              "a one-move solution of posture 4": "one_move"}
    funnel = {int(r["age_months"]): r for r in rows(DOCS, "funnel.csv") if r["simulation"] == "im" and r["child"] == "reactive"}
    shown = readme_table(1)
    assert set(shown) == set(stages)
    for label, column in stages.items():
        assert shown[label] == [f2(funnel[age][column]) for age in README_AGES], label
