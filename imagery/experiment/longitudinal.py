"""The longitudinal design: one infant followed through the ages (Fagard, Rat-Fischer & O'Regan 2014).

IM maturation (``im``)
    An infant of the first of ``ages`` develops (stage A), then grows to each later age
    (:meth:`~imagery.infant.Infant.mature`): its detectors arrive one at a time, in its own
    order (``InfantConfig.detector_order``), and it plays only for what is new.
Planning maturation (``planning``)
    A 22-month infant (all six detectors) develops once; its practice accumulates:
    ``training_levels`` (0, 2, ..., 10 trials in all) stand for 12..22 months
    (:data:`~imagery.experiment.TRIALS_AGE`), each age adding the difference.

At every age each condition (child, posture) of the infant is trained and tested.  The
training is applied to the infant itself, condition by condition: under planning
maturation its practice goes on from the last age; under IM maturation it is
``im_training_trials`` afresh at each age, from the infant of that age (or going on from
the last age's practice: ``InfantConfig.keep_practice``).  Tests never teach: each runs
on a copy (:meth:`~imagery.infant.Infant.copy`).

One job is one infant through every age; it stores one checkpoint, the infant at its
last age, whose history records every age (its detectors, what it acquired, its
rollouts).  ``--resume`` keeps or redoes whole infants, so checkpoints of the earlier
ages would never be read; each is rebuilt exactly by ``Infant(first age, seed)``,
``develop()`` and ``mature()``.  An infant's seed is the cross-sectional infant's of its
hypothesis at its first age (``im-14m-<i>``, ``planning-22m-<i>``): at its first age
the IM infant *is* that infant, and under planning maturation, practice that goes on
is the same as practice from the start, so every level is the cross-sectional one.

Outputs: ``curves.csv`` (:data:`CURVE_COLUMNS`, one row per infant, age, posture and
child), ``infants.csv`` (per infant and child at posture 4: the onset month and the
suddenness), ``suddenness.csv`` (per hypothesis and child: the mean suddenness with a
bootstrap interval over infants, the onsets), ``means.csv`` (the population's success
per age, as ``summary.csv`` has it), ``funnel.csv`` (the chain's stages per age and child,
:data:`~imagery.experiment.statistics.FUNNEL`) and ``figure.png`` (the individual curves).
"""

from __future__ import annotations

import statistics as stats
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import AGES
from ..validate import is_integer, same
from .design import CHILDREN, POSTURES, SIMULATIONS, TRIALS_AGE, ExperimentConfig, Job, infant_seed
from .designs import Design, checkpoint_bytes, funnel_lines, register, train_and_test, write_figure
from .statistics import FUNNEL_COLUMNS, FUNNEL_POSTURE, bootstrap_mean, funnel, wilson

if TYPE_CHECKING:
    from ..infant import Infant

__all__ = [
    "Longitudinal", "LongitudinalJob", "CURVE_COLUMNS", "INFANT_COLUMNS", "SUDDENNESS_COLUMNS", "MEAN_COLUMNS",
    "ONSET_RATE", "ONSET_POSTURE", "onset_month", "suddenness", "curves", "per_infant", "summary", "means", "funnel_entries",
]

CURVE_COLUMNS = ("infant", "hypothesis", "age_months", "posture", "child", "successes", "tests")
INFANT_COLUMNS = ("infant", "hypothesis", "child", "onset_months", "rise", "largest_step", "suddenness")
SUDDENNESS_COLUMNS = ("hypothesis", "child", "n_infants", "n_rising", "suddenness", "ci_low", "ci_high", "n_onset", "median_onset_months")
MEAN_COLUMNS = ("hypothesis", "age_months", "training_trials", "child", "posture", "n_infants", "success_rate", "ci_low", "ci_high")
#: The onset: the first age at which an infant succeeds in at least this share of its tests ...
ONSET_RATE = 0.5
#: ... on the tool-far posture (the gap between rake and toy, Rat-Fischer et al. 2012).
ONSET_POSTURE = 4
#: Under planning maturation the infant develops once, at the age with every IM detector.
PLANNING_AGE = max(AGES)


@dataclass(frozen=True)
class LongitudinalJob(Job):
    """One infant through every age: ``age_months`` is the infant's last age (its detectors),
    ``first_months`` the design's first age (12 months for planning maturation's 0 trials)."""

    first_months: int
    last_months: int

    @property
    def name(self) -> str:
        return f"{self.simulation}-{self.first_months}to{self.last_months}m-{self.index:03d}"


def _ages(config: ExperimentConfig, hypothesis: str) -> list[tuple[int, int]]:
    """(age in months, training trials that age adds to a condition) of a hypothesis, in age order."""
    if hypothesis == "im":
        return [(age, config.im_training_trials) for age in sorted(config.ages)]
    levels = sorted(config.training_levels)
    return [(TRIALS_AGE[t], t - previous) for previous, t in zip([0] + levels, levels)]


def _trained(config: ExperimentConfig, hypothesis: str, step: int, trials: int) -> int:
    """A condition's training trials in all at the ``step``-th age."""
    if hypothesis == "planning" or config.infant.keep_practice:
        return sum(t for _, t in _ages(config, hypothesis)[: step + 1])
    return trials


def onset_month(curve: list[tuple[int, float]]) -> int | None:
    """The first age (months) of ``curve`` ((age, success rate) in age order) at which the
    success rate reaches :data:`ONSET_RATE`, or None if it never does."""
    return next((age for age, rate in curve if rate >= ONSET_RATE), None)


def suddenness(rates: list[float]) -> tuple[float, float, float | None]:
    """(rise, largest step, suddenness) of one infant's success rates in age order.

    The rise is the largest increase from one age to any later one (for a curve that
    only climbs, last minus first), the largest step the largest increase between
    neighbouring ages, the suddenness their ratio: 1.0 when the whole rise is one step,
    down to 1 / (ages - 1) for an even ramp.  A curve that never rises (flat or only
    falling) has no improvement to be sudden or gradual: its suddenness is None, and it
    is left out of the mean (and counted: ``n_rising``).
    """
    rise = max((later - rates[i] for i in range(len(rates)) for later in rates[i + 1:]), default=0.0)
    step = max((b - a for a, b in zip(rates, rates[1:])), default=0.0)
    if rise <= 0:
        return 0.0, max(step, 0.0), None
    return rise, step, step / rise


def curves(records: list[dict]) -> list[dict]:
    """The rows of ``curves.csv``: every infant's successes per age, posture and child."""
    order = {s: i for i, s in enumerate(SIMULATIONS)}
    rows = [
        {"infant": r["index"], "hypothesis": r["simulation"], "age_months": x["age_months"], "posture": x["posture"],
         "child": x["child"], "successes": x["successes"], "tests": x["tests"]}
        for r in records for x in r["results"]
    ]
    return sorted(rows, key=lambda x: (order[x["hypothesis"]], x["infant"], x["child"] != CHILDREN[0], x["posture"], x["age_months"]))


def _by_infant(rows: list[dict], posture: int) -> dict[tuple[str, int, str], list[tuple[int, float]]]:
    """(hypothesis, infant, child) -> its curve at ``posture``: (age, success rate) in age order."""
    out: dict = {}
    for x in rows:
        if int(x["posture"]) == posture:
            out.setdefault((x["hypothesis"], int(x["infant"]), x["child"]), []).append((int(x["age_months"]), int(x["successes"]) / int(x["tests"])))
    return {key: sorted(curve) for key, curve in out.items()}


def per_infant(rows: list[dict], posture: int = ONSET_POSTURE) -> list[dict]:
    """The rows of ``infants.csv``: each infant's onset month and suddenness at ``posture`` (None: none)."""
    table = []
    for (hypothesis, infant, child), curve in _by_infant(rows, posture).items():
        rise, step, sudden = suddenness([rate for _, rate in curve])
        table.append({"infant": infant, "hypothesis": hypothesis, "child": child, "onset_months": onset_month(curve),
                      "rise": round(rise, 4), "largest_step": round(step, 4), "suddenness": None if sudden is None else round(sudden, 4)})
    return table


def summary(infants: list[dict], draws: int = 2000, seed: int = 0) -> list[dict]:
    """The rows of ``suddenness.csv``: per hypothesis and child, the mean suddenness of the
    infants that rise, with a 95% percentile bootstrap interval over those infants (infants
    are the unit: an infant's tests share its skills), and how many reach an onset."""
    rows = []
    for hypothesis in SIMULATIONS:
        for child in CHILDREN:
            group = [x for x in infants if x["hypothesis"] == hypothesis and x["child"] == child]
            if not group:
                continue
            values = [x["suddenness"] for x in group if x["suddenness"] is not None]
            onsets = [x["onset_months"] for x in group if x["onset_months"] is not None]
            mean, low, high = bootstrap_mean(values, draws, seed) if values else (None, None, None)
            rows.append({"hypothesis": hypothesis, "child": child, "n_infants": len(group), "n_rising": len(values),
                         "suddenness": mean, "ci_low": low, "ci_high": high,
                         "n_onset": len(onsets), "median_onset_months": stats.median(onsets) if onsets else None})
    return rows


def means(records: list[dict]) -> list[dict]:
    """The rows of ``means.csv``: the population's success per hypothesis, age, child and
    posture, pooled over its infants' tests with a Wilson 95% interval (as ``summary.csv``)."""
    pooled: dict[tuple, list[int]] = {}
    for r in records:
        for x in r["results"]:
            cell = pooled.setdefault((r["simulation"], x["age_months"], x["training_trials"], x["child"], x["posture"]), [0, 0, 0])
            cell[0] += 1
            cell[1] += x["successes"]
            cell[2] += x["tests"]
    order = {s: i for i, s in enumerate(SIMULATIONS)}
    rows = []
    for key in sorted(pooled, key=lambda k: (order[k[0]], k[1], k[3] != CHILDREN[0], k[4])):
        n, successes, tests = pooled[key]
        low, high = wilson(successes, tests)
        rows.append(dict(zip(MEAN_COLUMNS, (*key, n, round(successes / tests, 4), round(low, 4), round(high, 4)))))
    return rows


def funnel_entries(records: list[dict]) -> list[dict]:
    """:func:`~imagery.experiment.statistics.funnel`'s entries: each infant's abilities at each age with its posture-4 results there."""
    entries = []
    for r in records:
        able = {a["age_months"]: a for a in r["abilities"]}
        entries += [{"simulation": r["simulation"], "age_months": x["age_months"], "training_trials": x["training_trials"], "child": x["child"],
                     "abilities": able[x["age_months"]], "result": x} for x in r["results"] if x["posture"] == FUNNEL_POSTURE]
    return entries


@register
class Longitudinal(Design):
    """IM and planning maturation, each infant followed through every age."""

    name = "longitudinal"

    def jobs(self, config: ExperimentConfig) -> list[Job]:
        out: list[Job] = []
        for hypothesis in SIMULATIONS:
            ages = _ages(config, hypothesis)
            own = max(config.ages) if hypothesis == "im" else PLANNING_AGE  # the infant's age at the end (its detectors)
            first = min(config.ages) if hypothesis == "im" else PLANNING_AGE  # the cross-sectional infant it starts as
            out += [LongitudinalJob(hypothesis, own, i, infant_seed(config.seed, hypothesis, first, i), ages[0][0], ages[-1][0])
                    for i in range(config.infants)]
        return out

    def priority(self, job: Job) -> tuple:
        return (job.simulation != "im",)  # stage A at every age: the longer ones

    def run_job(self, config: ExperimentConfig, job: Job) -> tuple[dict, bytes]:
        import torch

        from ..chain import abilities
        from ..infant import Infant

        torch.set_num_threads(1)
        ages = _ages(config, job.simulation)
        infant = Infant(min(config.ages) if job.simulation == "im" else PLANNING_AGE, job.seed, config.infant).develop()
        practised: dict[tuple[str, int], Infant] = {}  # each condition's infant, as trained so far
        keep = job.simulation == "planning" or config.infant.keep_practice
        results, able = [], []
        for step, (age, trials) in enumerate(ages):
            if job.simulation == "im" and step:
                infant.mature(age)
            able.append({"age_months": age, "skills": [s.event for s in infant.skills]} | abilities(infant).verdicts())
            for child in CHILDREN:
                for posture in POSTURES:
                    subject = self._practising(infant, practised.get((child, posture)) if keep else None, job.simulation)
                    practised[child, posture] = subject
                    results.append({"age_months": age, "training_trials": _trained(config, job.simulation, step, trials),
                                    "child": child, "posture": posture} | train_and_test(subject, child, posture, trials, config.tests))
        data = checkpoint_bytes(infant, job.name)
        record = {
            "job": job.name, "simulation": job.simulation, "age_months": infant.age_months, "index": job.index, "seed": job.seed,
            "im_detectors": len(infant.im_detectors), "skills": [s.event for s in infant.skills], "design": self.name,
            "ages": [age for age, _ in ages], "abilities": able, "results": results,
        }
        return record, data

    @staticmethod
    def _practising(infant: Infant, previous: Infant | None, hypothesis: str) -> Infant:
        """The infant a condition trains at this age: ``previous`` (its practice so far) goes on
        where nothing else changed (planning maturation); otherwise the infant of this age,
        with ``previous``'s C4 and training record where practice is kept."""
        if previous is not None and hypothesis == "planning":
            return previous
        subject = infant.copy()
        if previous is not None:
            subject.q.load_state_dict(previous.q.state_dict())
            subject.training = [dict(t) for t in previous.training]
        return subject

    def grown_through(self, config: ExperimentConfig, job: Job) -> list[int] | None:
        # Under IM maturation stage A runs at every age; under planning maturation once.
        return sorted(config.ages) if job.simulation == "im" else [PLANNING_AGE]

    def check_results(self, path: Path, record: dict, config: ExperimentConfig, job: Job) -> dict:
        from ..events import EVENTS
        from .storage import ResumeError, check_chain_abilities, check_first_moves, check_header, check_paths

        record = check_header(path, record, config, job)

        def bad(why: str) -> ResumeError:
            return ResumeError(f"--resume: {path}: {why}")

        ages = _ages(config, job.simulation)
        if record.get("design") != self.name or record.get("ages") != [a for a, _ in ages]:
            raise bad(f"not this longitudinal infant's record (design {record.get('design')!r}, ages {record.get('ages')!r})")
        wanted = {(age, _trained(config, job.simulation, step, trials), child, posture)
                  for step, (age, trials) in enumerate(ages) for child in CHILDREN for posture in POSTURES}
        results = record["results"]
        if not isinstance(results, list) or len(results) != len(wanted):
            raise bad(f"results must be a list of {len(wanted)} (age, child, posture) entries, got {len(results) if isinstance(results, list) else results!r}")
        seen = set()
        for i, x in enumerate(results):
            keys = ("age_months", "training_trials", "child", "posture", "successes", "tests")
            if not isinstance(x, dict) or any(k not in x for k in keys):
                raise bad(f"results[{i}] must be an object with {', '.join(keys)}")
            condition = (x["age_months"], x["training_trials"], x["child"], x["posture"])
            if not any(same(condition, w) for w in wanted) or condition in seen:
                raise bad(f"results[{i}] is {condition!r}, not one of this infant's (or twice)")
            seen.add(condition)
            if not same(x["tests"], config.tests) or not is_integer(x["successes"], 0, config.tests):
                raise bad(f"results[{i}]: successes {x['successes']!r} of tests {x['tests']!r}; this run tests {config.tests} times")
            check_paths(x, f"results[{i}]", bad)
        able = record.get("abilities")
        if not isinstance(able, list) or [a.get("age_months") if isinstance(a, dict) else None for a in able] != [a for a, _ in ages] \
                or any(not isinstance(a.get("skills"), list) or not all(e in EVENTS for e in a["skills"]) for a in able):
            raise bad("abilities must give, for each age, its skills and whether it has a hook")
        for i, a in enumerate(able):
            check_chain_abilities(a, f"abilities[{i}]", bad)
        skilled = {a["age_months"]: bool(a["skills"]) for a in able}
        for i, x in enumerate(results):
            check_first_moves(x, f"results[{i}]", bad, skilled[x["age_months"]])
        return record

    def finish(self, config: ExperimentConfig, out: Path, records: list[dict]) -> dict:
        from ..pictures import longitudinal_figure
        from .storage import write_csv

        rows = curves(records)
        infants = per_infant(rows)
        table = summary(infants)
        population = means(records)
        chain = funnel(funnel_entries(records))
        wrote = [
            write_csv(out / "curves.csv", CURVE_COLUMNS, rows),
            write_csv(out / "infants.csv", INFANT_COLUMNS, infants),
            write_csv(out / "suddenness.csv", SUDDENNESS_COLUMNS, table),
            write_csv(out / "means.csv", MEAN_COLUMNS, population),
            write_csv(out / "funnel.csv", FUNNEL_COLUMNS, chain),
            write_figure(out / "figure.png", longitudinal_figure(rows)),
        ]
        return {"table": table, "curves": rows, "infants": infants, "means": population, "funnel": chain, "wrote": wrote}

    def describe(self, outcome: dict) -> list[str]:
        def number(x: float | None, form: str) -> str:
            return "-" if x is None else format(x, form)

        lines = [f"posture {ONSET_POSTURE}, per infant: onset = first age with success >= {ONSET_RATE}; suddenness = largest step "
                 "between neighbouring ages / whole rise (1 = one step), mean over the infants that rise, 95% bootstrap interval over them",
                 f"{'hypothesis':10} {'child':9} {'n':>4} {'rising':>6} {'suddenness':>10}  95% CI         {'onset':>5} {'median':>6}"]
        for r in outcome["table"]:
            interval = f"[{number(r['ci_low'], '.2f')}, {number(r['ci_high'], '.2f')}]"
            lines.append(f"{r['hypothesis']:10} {r['child']:9} {r['n_infants']:>4} {r['n_rising']:>6} {number(r['suddenness'], '.2f'):>10}  "
                         f"{interval:13} {r['n_onset']:>5} {number(r['median_onset_months'], 'g'):>6}")
        return lines + funnel_lines(outcome["funnel"])
