"""The cross-sectional design (Rat-Fischer, O'Regan & Fagard 2012): a fresh infant per age
(simulation 1) or per population (simulation 2), every condition trained afresh from the
developed infant (:mod:`imagery.experiment`).  Writes ``summary.csv``, ``steps.csv``, ``funnel.csv``
(:data:`~imagery.experiment.statistics.FUNNEL`) and ``figure.png``."""

from __future__ import annotations

from pathlib import Path

from .design import TRIALS_AGE, ExperimentConfig, Job, conditions, jobs
from .designs import Design, checkpoint_bytes, funnel_lines, register, train_and_test, write_figure
from .statistics import FUNNEL_COLUMNS, FUNNEL_POSTURE, funnel, onset_steps, summarise

__all__ = ["CrossSectional", "funnel_entries"]


def funnel_entries(records: list[dict]) -> list[dict]:
    """:func:`~imagery.experiment.statistics.funnel`'s entries: each infant's abilities with each of its posture-4 results."""
    return [{"simulation": r["simulation"], "age_months": r["age_months"] if r["simulation"] == "im" else TRIALS_AGE[x["training_trials"]],
             "training_trials": x["training_trials"], "child": x["child"], "abilities": r["abilities"], "result": x}
            for r in records for x in r["results"] if x["posture"] == FUNNEL_POSTURE]


@register
class CrossSectional(Design):
    """Simulations 1 and 2 as in the seed: one job per infant, developed once, tested per condition."""

    name = "cross-sectional"

    def jobs(self, config: ExperimentConfig) -> list[Job]:
        return jobs(config)

    def run_job(self, config: ExperimentConfig, job: Job) -> tuple[dict, bytes]:
        """Develop one infant, then train and test a copy of it per condition."""
        import torch

        from ..chain import abilities
        from ..infant import Infant

        torch.set_num_threads(1)  # small tensors: one thread per worker process is fastest
        infant = Infant(job.age_months, job.seed, config.infant).develop()
        can = abilities(infant)
        results = [  # every condition starts from the developed infant
            {"training_trials": trials, "child": child, "posture": posture} | train_and_test(infant.copy(), child, posture, trials, config.tests)
            for trials, child, posture in conditions(config, job)
        ]
        data = checkpoint_bytes(infant, job.name)
        record = {
            "job": job.name, "simulation": job.simulation, "age_months": job.age_months, "index": job.index, "seed": job.seed,
            "im_detectors": len(infant.im_detectors), "skills": [s.event for s in infant.skills], "results": results,
            "abilities": can.verdicts() | {"posture4": can.posture4.to_dict(), "discarded": len(infant.discarded)},
        }
        return record, data

    def check_results(self, path: Path, record: dict, config: ExperimentConfig, job: Job) -> dict:
        from .storage import check_record

        return check_record(path, record, config, job)

    def priority(self, job: Job) -> tuple:
        # Simulation 2's infants take part in 24 conditions, older infants play longer.
        return (job.simulation != "planning", -job.age_months)

    def finish(self, config: ExperimentConfig, out: Path, records: list[dict]) -> dict:
        from ..pictures import experiment_figure
        from .storage import write_csv, write_steps, write_summary

        table = summarise(config, records)
        steps = onset_steps(records)
        chain = funnel(funnel_entries(records))
        wrote = [write_summary(out, table), write_steps(out, steps), write_csv(out / "funnel.csv", FUNNEL_COLUMNS, chain),
                 write_figure(out / "figure.png", experiment_figure(table, tests=config.tests))]
        return {"table": table, "steps": steps, "funnel": chain, "wrote": wrote}

    def describe(self, outcome: dict) -> list[str]:
        lines = ["success: share of the test trials that retrieved the toy, pooled over the n infants x their tests; "
                 "95% CI: Wilson interval over those trials",
                 f"{'simulation':10} {'age':>4} {'IMs':>3} {'trials':>6} {'child':9} {'posture':>7} {'n':>3} {'success':>7}  95% CI"]
        for r in outcome["table"]:
            lines.append(f"{r['simulation']:10} {r['age_months']:>4} {r['im_detectors']:>3} {r['training_trials']:>6} {r['child']:9} {r['posture']:>7} "
                         f"{r['n_infants']:>3} {r['success_rate']:>7.2f}  [{r['ci_low']:.2f}, {r['ci_high']:.2f}]")
        lines.append("simulation 1, posture 4: step in success from one age to the next (95% bootstrap interval over infants)")
        for r in outcome["steps"]:
            lines.append(f"  {r['child']:9} {r['from_months']}->{r['to_months']} months: {r['step']:+.2f}  [{r['ci_low']:+.2f}, {r['ci_high']:+.2f}]")
        return lines + funnel_lines(outcome["funnel"])
