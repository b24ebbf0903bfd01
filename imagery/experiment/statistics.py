"""The experiment's statistics: success per condition with Wilson intervals, and the step in
success from one age to the next with bootstrap intervals over infants."""

from __future__ import annotations

from ..chain import STAGES
from ..config import AGES
from ..events import EVENTS
from ..sequencing import PATHS
from ..validate import integer
from .design import CHILDREN, SIMULATIONS, TRIALS_AGE, ExperimentConfig

__all__ = ["SUMMARY_COLUMNS", "STEP_COLUMNS", "FUNNEL", "FUNNEL_COLUMNS", "FUNNEL_POSTURE", "bootstrap_mean", "funnel", "onset_steps", "summarise", "wilson"]

SUMMARY_COLUMNS = (
    "simulation", "age_months", "im_detectors", "training_trials", "child", "posture",
    "n_infants", "success_rate", "ci_low", "ci_high",
    "hook_share", "one_move_share", "one_move", "hook_then_pull", "other_sequence",
)


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (scipy's ``binomtest(...).proportion_ci``).

    No trials (``n == 0``) give the whole range (0, 1), which scipy refuses.
    """
    integer(n, "wilson: n", 0)
    integer(successes, "wilson: successes", 0, n)
    if n == 0:
        return 0.0, 1.0
    from scipy.stats import binomtest

    interval = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(interval.low), float(interval.high)


def bootstrap_mean(values: list[float], draws: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``values`` with its 95% percentile bootstrap interval
    (``draws`` resamples, a generator seeded with ``seed``: the same values give the same interval)."""
    import random

    if not values:
        raise ValueError("bootstrap_mean: no values")
    rng = random.Random(seed)
    boot = sorted(sum(rng.choices(values, k=len(values))) / len(values) for _ in range(draws))
    return round(sum(values) / len(values), 4), round(boot[int(0.025 * draws)], 4), round(boot[int(0.975 * draws) - 1], 4)


def summarise(config: ExperimentConfig, records: list[dict]) -> list[dict]:
    """One row per condition: success rate over all test trials of its infants, with a Wilson 95% CI.

    The interval pools the test trials of the condition's infants (n_infants x tests).
    ``hook_share`` and ``one_move_share`` are the shares of its infants that own a hook
    (a skill that leaves the toy, from posture 4, where their pull retrieves it) and
    a single skill that solves posture 4 (:class:`imagery.chain.Abilities`); ``one_move``,
    ``hook_then_pull`` and ``other_sequence`` count its successful test trials by the
    path that reached the toy (:meth:`imagery.sequencing.TrialResult.paths`).
    """
    from ..sequencing import PATHS

    rows: dict[tuple, dict] = {}
    for record in sorted(records, key=lambda r: r["job"]):
        for result in record["results"]:
            if record["simulation"] == "im":
                age, detectors = record["age_months"], record["im_detectors"]
            else:
                age, detectors = TRIALS_AGE[result["training_trials"]], 6
            key = (record["simulation"], age, result["training_trials"], result["child"], result["posture"])
            row = rows.setdefault(key, {"detectors": detectors, "infants": 0, "successes": 0, "tests": 0, "hooks": 0, "one_moves": 0, "paths": {}})
            row["infants"] += 1
            row["successes"] += result["successes"]
            row["tests"] += result["tests"]
            row["hooks"] += bool(record["abilities"]["has_hook"])
            row["one_moves"] += bool(record["abilities"]["one_move_posture4"])
            for path, n in result["paths"].items():
                row["paths"][path] = row["paths"].get(path, 0) + n
    table = []
    order = {s: i for i, s in enumerate(SIMULATIONS)}
    for key in sorted(rows, key=lambda k: (order[k[0]], k[1], k[3], k[4])):
        simulation, age, trials, child, posture = key
        row = rows[key]
        low, high = wilson(row["successes"], row["tests"])
        table.append({
            "simulation": simulation, "age_months": age, "im_detectors": AGES.get(age, len(EVENTS)) if simulation == "im" else len(EVENTS),
            "training_trials": trials, "child": child, "posture": posture, "n_infants": row["infants"],
            "success_rate": round(row["successes"] / row["tests"], 4), "ci_low": round(low, 4), "ci_high": round(high, 4),
            "hook_share": round(row["hooks"] / row["infants"], 4), "one_move_share": round(row["one_moves"] / row["infants"], 4),
            **{path.replace(" ", "_"): row["paths"].get(path, 0) for path in PATHS},
        })
    return table


STEP_COLUMNS = ("child", "posture", "from_months", "to_months", "step", "ci_low", "ci_high", "n_from", "n_to")


def onset_steps(records: list[dict], posture: int = 4, draws: int = 2000, seed: int = 0) -> list[dict]:
    """Simulation 1's step in success between consecutive ages, per child, with a 95% interval.

    The step is the difference of the two ages' success rates (every infant has the
    same number of tests, so the rate is the mean of its infants' rates).  The
    interval is a percentile bootstrap over infants, resampled within each age: test
    trials of one infant are not independent (they share its skills), so infants are
    the unit, not trials.  The records are taken in the order of their infants' names,
    so the interval does not depend on the order in which the infants finished.
    """
    import random

    by_age: dict[tuple[str, int], list[float]] = {}
    for record in sorted(records, key=lambda r: r["job"]):
        if record["simulation"] != "im":
            continue
        for result in record["results"]:
            if result["posture"] == posture:
                by_age.setdefault((result["child"], record["age_months"]), []).append(result["successes"] / result["tests"])
    rng = random.Random(seed)
    rows = []
    for child in CHILDREN:
        ages = sorted(age for c, age in by_age if c == child)
        for a, b in zip(ages, ages[1:]):
            x, y = by_age[child, a], by_age[child, b]
            boot = sorted(
                sum(rng.choices(y, k=len(y))) / len(y) - sum(rng.choices(x, k=len(x))) / len(x) for _ in range(draws)
            )
            rows.append({
                "child": child, "posture": posture, "from_months": a, "to_months": b,
                "step": round(sum(y) / len(y) - sum(x) / len(x), 4),
                "ci_low": round(boot[int(0.025 * draws)], 4), "ci_high": round(boot[int(0.975 * draws) - 1], 4),
                "n_from": len(x), "n_to": len(y),
            })
    return rows


#: The posture the funnel follows: the tool far from the toy (situation 4).
FUNNEL_POSTURE = 4


def _owners_path(path: str) -> str:
    return f"owners_{path.replace(' ', '_')}"


#: ``funnel.csv`` (:func:`funnel`), one row per simulation, age (training level) and child: each column and its meaning.
FUNNEL = {
    "simulation": "im (simulation 1) or planning (simulation 2)",
    "age_months": "the infants' age (simulation 2: the age its training level stands for)",
    "training_trials": "the condition's training trials (stage B)",
    "child": "reactive or planning",
    "n_infants": "infants in the row",
    **{stage: f"share of the infants at this stage of the chain: {meaning} (imagery.chain.STAGES)" for stage, meaning in STAGES.items()},
    "owners": "the infants owning a hook (hook true)",
    "owners_hook_first": "hook owners: share of their posture-4 test trials whose first move is one of their hooks' first moves",
    "owners_success": "hook owners: share of their posture-4 test trials that retrieved the toy",
    "owners_success_low": "hook owners: the 95% percentile bootstrap interval of owners_success over the owners (infants are the unit: "
                          "an infant's test trials share its skills), its low end",
    "owners_success_high": "the same interval's high end",
    "owners_always": "hook owners: share of them that retrieved the toy in every posture-4 test trial",
    "owners_never": "hook owners: share of them that retrieved the toy in none (with owners_always: success is mostly all or none per infant)",
    **{_owners_path(path): f"hook owners: share of their posture-4 test trials that retrieved the toy by the path '{path}' "
       "(imagery.sequencing.PATHS; these add up to owners_success)" for path in PATHS},
}
FUNNEL_COLUMNS = tuple(FUNNEL)


def funnel(entries: list[dict]) -> list[dict]:
    """The rows of ``funnel.csv`` (:data:`FUNNEL`) from one entry per infant and condition at
    :data:`FUNNEL_POSTURE`: {simulation, age_months, training_trials, child, abilities (the
    record's, with ``stages`` and ``hooks``), result (the condition's, with ``successes``,
    ``tests``, ``paths`` and ``first_moves``)}.  The hook owners' shares pool their test
    trials (every infant has as many), with a bootstrap interval over the owners
    (:func:`bootstrap_mean`); None where a row has no hook owner."""
    rows: dict[tuple, dict] = {}
    for e in entries:
        key = (e["simulation"], e["age_months"], e["training_trials"], e["child"])
        row = rows.setdefault(key, {"n": 0, "stages": dict.fromkeys(STAGES, 0), "owners": 0, "tests": 0, "first": 0, "successes": 0,
                                    "rates": [], "paths": dict.fromkeys(PATHS, 0)})
        can, result = e["abilities"], e["result"]
        row["n"] += 1
        for stage in STAGES:
            row["stages"][stage] += bool(can["stages"][stage])
        if can["stages"]["hook"]:
            row["owners"] += 1
            row["tests"] += result["tests"]
            row["first"] += sum(result["first_moves"].get(str(a), 0) for a in can["hooks"])
            row["successes"] += result["successes"]
            row["rates"].append(result["successes"] / result["tests"])
            for path in PATHS:
                row["paths"][path] += result["paths"].get(path, 0)
    order = {s: i for i, s in enumerate(SIMULATIONS)}
    table = []
    for key in sorted(rows, key=lambda k: (order[k[0]], k[1], k[2], CHILDREN.index(k[3]))):
        row = rows[key]

        def share(count: int) -> float | None:
            return round(count / row["tests"], 4) if row["tests"] else None

        # Sorted, so that the interval does not depend on the order in which the infants finished.
        rates = sorted(row["rates"])
        _, low, high = bootstrap_mean(rates) if rates else (None, None, None)
        table.append(dict(zip(FUNNEL_COLUMNS[:5], (*key, row["n"])))
                     | {stage: round(count / row["n"], 4) for stage, count in row["stages"].items()}
                     | {"owners": row["owners"], "owners_hook_first": share(row["first"]), "owners_success": share(row["successes"]),
                        "owners_success_low": low, "owners_success_high": high,
                        "owners_always": round(sum(r == 1 for r in rates) / len(rates), 4) if rates else None,
                        "owners_never": round(sum(r == 0 for r in rates) / len(rates), 4) if rates else None}
                     | {_owners_path(path): share(n) for path, n in row["paths"].items()})
    return table
