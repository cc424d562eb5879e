"""The Verify stage: the genetic search's candidates simulated for real, recorded as trials of the study.

``Verifier(optuna_study, space, objective).run(candidates, iteration)``
skips every candidate whose parameters some trial of the study was already
simulated with (explored or verified; a failed simulation counts), hands the
rest to the storage as WAITING trials in one transaction (user attributes
``stage`` "verify", ``iteration``, ``predicted`` — the surrogate's
prediction of the objective, per manoeuvre — and ``index``, the design's
place among them; the inertia constraint as on explored trials), and serves
them (``pipeline.optimisation.serve``) with whatever ``nes worker``
processes serve the study, until none is waiting or running.  Whoever runs
a trial adds ``worker``, ``environment`` and the attributes of
``pipeline.objectives.trial_record``.  Resumed (the launcher killed), the
stage recognises its trials by stage, iteration, step and parameters and
enqueues none twice; the killed launcher's running trials are failed after
the heartbeat grace and run again.

The Refine stage records its trust-region designs the same way, with
``stage`` "refine" and the user attribute ``step`` (``Verifier(...,
stage="refine").run(candidates, iteration, step=k)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import optuna
from optuna.trial import TrialState

from pipeline.objectives import Objective
from pipeline.optimisation.names import StageName, TrialAttr
from pipeline.optimisation.runtime.counts import simulated
from pipeline.optimisation.runtime.references import BEST_REFERENCES, best_references
from pipeline.optimisation.runtime.server import Server
from pipeline.optimisation.search.genetic import Candidate
from pipeline.optimisation.search.space import CONSTRAINT_KEY, SearchSpace, StandInTrial
from storage.trial_batches import NewTrial


def of_iteration(trial: optuna.trial.FrozenTrial, stage: str, iteration: int) -> bool:
    """The trial is one of ``stage``'s in the loop's ``iteration``."""
    return trial.user_attrs.get(TrialAttr.STAGE) == stage and trial.user_attrs.get(TrialAttr.ITERATION) == iteration


@dataclass
class VerifyResult:
    trials: list[optuna.trial.FrozenTrial] = field(default_factory=list)  # this iteration's verify trials
    evaluated_here: int = 0
    skipped: int = 0  # already simulated


class Verifier:
    """Simulates candidates not simulated yet and records them as trials of ``stage`` (verify or refine)."""

    def __init__(
        self,
        study: optuna.Study,
        space: SearchSpace,
        objective: Objective,
        worker: str = "",
        stage: str = StageName.VERIFY,
        environment: str | None = None,
    ):
        self.study, self.space, self.objective = study, space, objective
        self.manoeuvres = objective.manoeuvres
        self.worker = worker
        self.environment = environment
        self.stage = stage

    def prepare(self, candidate: Candidate) -> StandInTrial:
        fixed = StandInTrial.fixed(candidate.params)
        self.space.suggest(fixed)
        return fixed

    def mine(self, trial: optuna.trial.FrozenTrial, iteration: int, step: int | None) -> bool:
        """The trial is one of this stage's, iteration's and step's."""
        return of_iteration(trial, self.stage, iteration) and trial.user_attrs.get(TrialAttr.STEP) == step

    def run(
        self,
        candidates: Sequence[Candidate],
        iteration: int,
        progress: Callable[[int, int], None] | None = None,
        batch_size: int = 64,
        step: int | None = None,
    ) -> VerifyResult:
        trials = self.study.get_trials(deepcopy=False)
        queued = {self.space.key(t.params) for t in trials if self.mine(t, iteration, step)}
        done = {self.space.key(t.params) for t in trials if simulated(t) and not self.mine(t, iteration, step)}
        reference = (
            best_references((t for t in trials if not self.mine(t, iteration, step)), self.space, BEST_REFERENCES)
            if self.objective.races
            else None
        )
        new, seen, skipped, total = [], set(), 0, 0
        for c in candidates:
            fixed = self.prepare(c)
            key = self.space.key(fixed.params)
            if key in seen or (key in done and key not in queued):
                skipped += 1
                continue
            seen.add(key)
            if key not in queued:  # enqueued by an earlier, interrupted run otherwise
                new.append(self._waiting(c, fixed, iteration, step, total, reference))
            total += 1
        server = Server(self.study, self.space, self.objective, self.worker, self.environment)
        server.enqueue(
            new, once={TrialAttr.STAGE: self.stage, TrialAttr.ITERATION: int(iteration), TrialAttr.STEP: step}
        )
        server.serve_until_done((self.stage,), batch_size, progress and (lambda left: progress(total - left, total)))
        mine = [t for t in self.study.get_trials(deepcopy=False) if self.mine(t, iteration, step) and simulated(t)]
        return VerifyResult(mine, server.served.get(self.stage, 0), skipped)

    def _waiting(
        self,
        candidate: Candidate,
        fixed: StandInTrial,
        iteration: int,
        step: int | None,
        index: int,
        reference: list[int] | None,
    ) -> NewTrial:
        """The candidate's trial, waiting to be run (raced against the trials ``reference``, if any)."""
        user_attrs: dict[str, object] = {
            TrialAttr.STAGE: self.stage,
            TrialAttr.ITERATION: int(iteration),
            TrialAttr.INDEX: int(index),
            TrialAttr.PREDICTED: dict(zip(self.manoeuvres, map(float, candidate.predicted))),
        }
        if step is not None:
            user_attrs[TrialAttr.STEP] = int(step)
        if reference is not None:
            user_attrs[TrialAttr.RACED_AGAINST] = [int(n) for n in reference]
        return NewTrial(
            fixed.params,
            fixed.distributions,
            user_attrs,
            {f"constraints:{CONSTRAINT_KEY}": self.space.constraint(fixed.params)},
        )


def prediction_error(trials: Sequence[optuna.trial.FrozenTrial], manoeuvres: Sequence[str]) -> dict:
    """Prediction against simulation of the objective on verified trials: n, RMSE, mean (predicted −
    simulated); summed in the order the designs were proposed (not the trial numbers, which retries change),
    so that the figures are bitwise those of a single uninterrupted process."""
    order = sorted(
        trials,
        key=lambda t: tuple(t.user_attrs.get(k, -1) for k in (TrialAttr.ITERATION, TrialAttr.STEP, TrialAttr.INDEX)),
    )
    errors = [
        t.user_attrs[TrialAttr.PREDICTED][m] - value
        for t in order
        if t.state == TrialState.COMPLETE and TrialAttr.PREDICTED in t.user_attrs
        for m, value in zip(manoeuvres, t.values)
    ]
    if not errors:
        return {"n": 0, "rmse": None, "bias": None}
    e = np.asarray(errors, dtype=float)
    return {"n": len(e) // max(len(manoeuvres), 1), "rmse": float(np.sqrt(np.mean(e**2))), "bias": float(e.mean())}


__all__ = ["VerifyResult", "of_iteration", "Verifier", "prediction_error"]
