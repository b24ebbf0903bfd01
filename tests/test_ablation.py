"""The ablation (imagery.ablation): its rows are the switches of the model, and its table reads runs."""

from __future__ import annotations

import json

from imagery import ablation
from imagery.config import InfantConfig


def test_rows_switch_exactly_their_ingredients():
    rows = ablation.variants()
    default = InfantConfig()
    assert ablation.ablation_config(rows["all"][1]).infant == default
    assert len(ablation.INGREDIENTS) + len(ablation.ALTERNATIVES) <= 12
    assert list(rows) == ["all"] + [f"all-{n}" for n in ablation.INGREDIENTS] + [f"all+{n}" for n in ablation.ALTERNATIVES]
    for name in [*(f"all-{n}" for n in ablation.INGREDIENTS), *(f"all+{n}" for n in ablation.ALTERNATIVES)]:
        # each row differs from the defaults in its own field only
        assert len(_diff(ablation.ablation_config(rows[name][1]).infant, default)) == 1, name
    assert ablation.ablation_config(rows["all+absolute-goals"][1]).infant.skill_goals == "absolute"
    assert ablation.ablation_config(rows["all-c3-all"][1]).infant.development.c3_learns == "successes"
    config = ablation.ablation_config({}, infants=3)
    assert (config.infants, config.ages, config.training_levels) == (3, ablation.AGES, ablation.LEVELS)


def _diff(a, b, prefix="") -> set[str]:
    from dataclasses import fields, is_dataclass

    out = set()
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if is_dataclass(x):
            out |= _diff(x, y, f"{prefix}{f.name}.")
        elif x != y:
            out.add(prefix + f.name)
    return out


def test_table_reads_each_rows_summary_and_infants(tmp_path):
    folder = tmp_path / "all"
    (folder / "results").mkdir(parents=True)
    rows = ["simulation,age_months,training_trials,child,posture,success_rate"]
    for age in ablation.AGES:
        for child in ("reactive", "planning"):
            for posture in (1, 4):
                rows.append(f"im,{age},10,{child},{posture},{0.5 if posture == 1 else age / 100}")
    for trials, age in ((0, 12), (10, 22)):
        for child in ("reactive", "planning"):
            for posture in (1, 4):
                rows.append(f"planning,{age},{trials},{child},{posture},0.25")
    (folder / "summary.csv").write_text("\n".join(rows) + "\n")
    for i, (age, hook) in enumerate([(14, False), (18, True), (22, True), (22, False)]):
        record = {"simulation": "im", "age_months": age, "abilities": {"has_hook": hook, "one_move_posture4": i == 0}}
        (folder / "results" / f"im-{i}.json").write_text(json.dumps(record))
    text = ablation.table(tmp_path)
    lines = text.splitlines()
    assert len(lines) == 3 and lines[2].startswith("| all |")
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    row = dict(zip(header, cells))
    assert row["sim 1 P4 22m r/p"] == "0.22/0.22" and row["sim 1 P1 14m r/p"] == "0.50/0.50"
    assert row["sim 2 P4 10 trials r/p"] == "0.25/0.25"
    assert (row["hook share 14m"], row["hook share 18m"], row["hook share 22m"]) == ("0.00", "1.00", "0.50")
    assert row["one-move P4 share (all infants)"] == "0.25"
