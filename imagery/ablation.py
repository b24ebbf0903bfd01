"""What each departure from the seed does: the model with each kept choice switched back, and its alternatives.

Each :data:`INGREDIENTS` entry is one config switch where the model departs from the seed's
own reading (docs/choices.md, "Choices that stay switches"), with the seed's reading as an
infant-config override; each :data:`ALTERNATIVES` entry is another reading a researcher may
prefer where the seed is silent.  :func:`variants` gives the rows of the ablation: every
choice as the model makes it (the defaults), all but one ingredient, and each alternative.
The earlier readings that were defects, no-ops or superseded are retired (reproduced by
imagery 0.4.0, docs/choices.md).  Each row is a small experiment (:func:`ablation_config`:
simulation 1 at 14, 18 and 22 months, simulation 2 at 0 and 10 training trials) run with
:func:`imagery.experiment.run`; :func:`table` reads their summaries into one Markdown table.

    imagery ablation --out runs/ablation [--infants 12] [--workers 2]
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from .config import InfantConfig, from_dict, to_dict
from .sequencing import CHILDREN, TEST_POSTURES

if TYPE_CHECKING:
    from .experiment import ExperimentConfig

__all__ = ["INGREDIENTS", "ALTERNATIVES", "variants", "ablation_config", "run", "table"]

#: name -> (the model's departure from the seed, the seed's reading as an infant-config override).
INGREDIENTS: dict[str, tuple[str, dict]] = {
    "c3-all": ("C3 learns every competence rollout", {"development": {"c3_learns": "successes"}}),
    "keep-best": ("PI^BB keeps the best-tested mean", {"development": {"keep_best": False}}),
    "c2-outcomes": ("C2 learns every competence outcome", {"development": {"c2_learns": "successes"}}),
    "redrawn": ("exploration varies a freshly drawn DMP each batch", {"development": {"exploration_dmp": "kept"}}),
}
#: Alternative readings compared against the defaults.
ALTERNATIVES: dict[str, tuple[str, dict]] = {
    "absolute-goals": ("the seed's absolute joint goals", {"skill_goals": "absolute"}),
    "temperature-0.3": ("a softmax temperature of 0.3 (default 0.1)", {"sequencing": {"temperature": 0.3}}),
    "no-affordance": ("C1 left out of action selection (weight 0, default 1)", {"sequencing": {"affordance_weight": 0.0}}),
    "toy-2cm": ("a 2 cm toy (contact height 0.02, default 0.03)", {"table": {"contact_height": 0.02}}),
    "replay": ("reverse replay of a rewarded training trial (once; default none)", {"sequencing": {"reverse_replay": 1}}),
    "re-aimed": ("extra DMPs started from the skill, re-aimed", {"development": {"extra_dmp_start": "re-aimed"}}),
}
AGES = (14, 18, 22)
LEVELS = (0, 10)


def _merge(*overrides: dict) -> dict:
    out: dict = {}
    for override in overrides:
        for key, value in override.items():
            out[key] = _merge(out.get(key, {}), value) if isinstance(value, dict) else value
    return out


def variants() -> dict[str, tuple[str, dict]]:
    """Row name -> (description, infant-config override), in the table's order."""
    rows: dict[str, tuple[str, dict]] = {"all": ("every choice as the model makes it (the defaults)", {})}
    for name, (what, override) in INGREDIENTS.items():
        rows[f"all-{name}"] = (f"all but: {what}", override)
    for name, (what, override) in ALTERNATIVES.items():
        rows[f"all+{name}"] = (f"all, with {what}", override)
    return rows


def ablation_config(override: dict, infants: int = 12, seed: int = 0) -> ExperimentConfig:
    """The experiment of one row: both simulations at the ablation's ages and levels."""
    from .experiment import ExperimentConfig

    infant = from_dict(InfantConfig, _merge(to_dict(InfantConfig()), override))
    return replace(ExperimentConfig(), seed=seed, infants=infants, ages=AGES, training_levels=LEVELS, infant=infant)


def run(out: str | Path, infants: int = 12, workers: int = 1, resume: bool = False, progress: bool = True,
        rows: tuple[str, ...] | None = None) -> Path:
    """Run every row (or the named ``rows``) into ``out/<row>`` and write ``out/ablation.md``; returns its path.

    ``out`` is locked for the whole ablation (each row's folder also for its row), so a second
    ablation of it is refused, and so is another run in one of its row folders (before any row
    starts if that run came first).  SIGINT and SIGTERM raise
    :class:`~imagery.experiment.ExperimentInterrupted` as in :func:`imagery.experiment.run`,
    ``kept`` counting the finished infants of every row run so far.
    """
    from . import experiment
    from .checkpoint import atomic_path

    out = Path(out)
    every = variants()
    unknown = sorted(set(rows or ()) - set(every))
    if unknown:
        raise ValueError(f"unknown ablation row {unknown[0]!r}; rows are {', '.join(every)}")
    with experiment.locked(out):
        from .experiment.lock import check_free

        for name in every:  # a row folder another run uses is refused now, not when its row comes
            if rows is None or name in rows:
                check_free(out / _folder(name))
        kept = 0  # finished infants of the rows before this one
        for name, (_, override) in every.items():
            if rows is not None and name not in rows:
                continue
            try:
                outcome = experiment.run(ablation_config(override, infants), out / _folder(name), workers=workers, resume=resume, progress=progress)
            except experiment.ExperimentInterrupted as stop:
                raise experiment.ExperimentInterrupted(stop.signum, kept + stop.kept) from None
            kept += outcome["done"] + outcome["skipped"]
        text = table(out)
        with atomic_path(out / "ablation.md") as tmp:
            Path(tmp).write_text(text)
    return out / "ablation.md"


def _folder(name: str) -> str:
    """A row's run folder: "all+replay" -> "all-with-replay"."""
    return name.replace("+", "-with-")


def _rate(rows: list[dict], **key: object) -> str:
    row = next((r for r in rows if all(str(r[k]) == str(v) for k, v in key.items())), None)
    return "" if row is None else f"{float(row['success_rate']):.2f}"


def table(out: str | Path) -> str:
    """The ablation as a Markdown table, from the summaries under ``out``."""
    out = Path(out)
    head = ["row"]
    for posture in TEST_POSTURES:
        head += [f"sim 1 P{posture} {age}m r/p" for age in AGES]
        head += [f"sim 2 P{posture} {t} trials r/p" for t in LEVELS]
    head += [f"hook share {age}m" for age in AGES] + ["one-move P4 share (all infants)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name in variants():
        path = out / _folder(name) / "summary.csv"
        if not path.exists():
            continue
        rows = list(csv.DictReader(path.open()))
        cells = [name]
        for posture in TEST_POSTURES:
            for age in AGES:
                cells.append("/".join(_rate(rows, simulation="im", age_months=age, child=c, posture=posture) for c in CHILDREN))
            for t in LEVELS:
                cells.append("/".join(_rate(rows, simulation="planning", training_trials=t, child=c, posture=posture) for c in CHILDREN))
        records = [json.loads(f.read_text()) for f in sorted((out / _folder(name) / "results").glob("*.json"))]
        for age in AGES:
            group = [r for r in records if r["simulation"] == "im" and r["age_months"] == age]
            cells.append(f"{sum(r['abilities']['has_hook'] for r in group) / max(len(group), 1):.2f}")
        cells.append(f"{sum(r['abilities']['one_move_posture4'] for r in records) / max(len(records), 1):.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
