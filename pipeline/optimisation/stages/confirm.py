"""The Confirm stage: the search's best designs re-scored on more members of the same common random numbers.

A study's search ranks hundreds of designs by one fixed set of ``draws``
members; the best of them is best partly because it suits those members (the
sample-average optimum is biased upward, the more so as the refine stage
samples many designs near the best).  This stage takes the
``confirm_candidates`` best distinct designs and re-scores each on
``confirm_draws`` members of the same scrambled Sobol sequence (its first
``draws`` members are the search's own, read from the trial rather than simulated again where the
study has one manoeuvre), so the export chooses among them on a larger sample and reports its
statistic there.  Raced (``objective.races``), the first candidate is
re-scored on every member and the others race against it (a candidate stopped early is recorded with
``raced_out`` and is not chosen).  The record
(the stage's payload) holds each candidate's trial, parameters, value and
ensemble figures; a killed stage is simply rerun (it is deterministic).
"""

from __future__ import annotations

from pipeline.objectives import ScoreAttr
from pipeline.optimisation.names import StageName
from pipeline.optimisation.search import ranking
from pipeline.optimisation.stages.base import IterationState, Stage, StudyContext
from storage import StageInfo


class Confirm(Stage):
    """Re-scores the best designs of a robust study on ``confirm_draws`` members (module docstring)."""

    name = StageName.CONFIRM

    def enabled(self, study: StudyContext) -> bool:
        r = study.config.robustness
        return r.enabled and r.confirm_candidates > 0

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:
        state.confirmed = record.payload["candidates"]

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        r = study.config.robustness
        _X, Y, trials = study.training_data()
        chosen = [trials[i] for i in ranking.order(Y)[: r.confirm_candidates]]
        study.repository.set_stage(
            study.name, self.name, "running", {"trials": [t.number for t in chosen], "draws": r.confirm_draws}
        )
        reporter.note(f"confirm: the {len(chosen)} best designs on {r.confirm_draws} members each ...")
        wider = objective.with_draws(r.confirm_draws, r.seed)
        records: list[dict] = []
        reference = None
        for k, trial in enumerate(chosen):
            reporter.step(self.name, 0, k, len(chosen))
            design = study.space.design(trial.params, name=f"trial {trial.number}")
            known = trial.intermediate_values if len(study.manoeuvres) == 1 else None  # the search's members
            score = wider.evaluate([design], [reference] if k else None, [known])[0]
            if k == 0 and score.ok and objective.races:  # Confirm races where the search does
                reference = score.member_values()
            records.append(
                {
                    "trial": trial.number,
                    "params": trial.params,
                    "ok": score.ok,
                    "reason": score.reason or None,
                    "search_value": dict(zip(study.manoeuvres, trial.values)),
                    "value": {m: (score.values[m] if score.ok else None) for m in study.manoeuvres},
                    "simulations": score.simulations,
                    "raced_out": score.attrs.get(ScoreAttr.RACED_OUT),
                    **score.attrs.get(ScoreAttr.ROBUST, {}),
                }
            )
        reporter.step(self.name, 0, len(chosen), len(chosen))
        study.repository.set_stage(study.name, self.name, "done", {"draws": r.confirm_draws, "candidates": records})
        state.confirmed = records


__all__ = ["Confirm"]
