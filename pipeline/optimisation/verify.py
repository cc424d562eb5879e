"""The Verify stage: the genetic search's candidates simulated for real, recorded as trials of the study.

``Verifier(optuna_study, space, objective).run(candidates, iteration)``
skips every candidate whose parameters some trial of the study was already
simulated with (explored or verified; a failed simulation counts), scores
the rest with ``objective.evaluate`` a batch at a time and adds each as a
finished trial (``study.add_trial``: a trial appears only once its
simulation is done, so a worker killed mid-batch leaves nothing
half-recorded and its candidates are simulated on the relaunch).  User
attributes: ``stage`` ("verify"), ``iteration``, ``worker``, ``predicted``
(the surrogate's prediction of the objective, per manoeuvre) and those of
``pipeline.objectives.trial_record``; the inertia constraint as on explored
trials.

The Refine stage records its trust-region designs the same way, with
``stage`` "refine" and the user attribute ``step`` (``Verifier(...,
stage="refine").run(candidates, iteration, step=k)``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import optuna
from optuna.trial import TrialState

from nes_text import one_line
from pipeline.objectives import Objective, trial_record
from pipeline.optimisation.genetic import Candidate
from pipeline.optimisation.space import CONSTRAINT_KEY, SearchSpace, StandInTrial

STAGE = "verify"


class VerifyError(RuntimeError):
    """The evaluator raised on the candidates (nothing recorded; a relaunch tries again)."""


def simulated(trial: optuna.trial.FrozenTrial) -> bool:
    """The trial holds a finished simulation (complete, or failed by its simulation)."""
    return trial.state == TrialState.COMPLETE or (trial.state == TrialState.FAIL and "failure" in trial.user_attrs)


@dataclass
class VerifyResult:
    trials: list[optuna.trial.FrozenTrial] = field(default_factory=list)   # this iteration's verify trials
    evaluated_here: int = 0
    skipped: int = 0                                                       # already simulated


class Verifier:
    """Simulates candidates not simulated yet and records them as trials of ``stage`` (verify or refine)."""

    def __init__(self, study: optuna.Study, space: SearchSpace, objective: Objective, worker: str = "",
                 stage: str = STAGE, environment: str | None = None):
        self.study, self.space, self.objective = study, space, objective
        self.manoeuvres = objective.manoeuvres
        self.worker = worker
        self.environment = environment
        self.stage = stage

    def prepare(self, candidate: Candidate) -> StandInTrial:
        fixed = StandInTrial.fixed(candidate.params)
        self.space.suggest(fixed)
        return fixed

    def run(self, candidates: Sequence[Candidate], iteration: int,
            progress: Callable[[int, int], None] | None = None, batch_size: int = 64,
            step: int | None = None) -> VerifyResult:
        done = {self.space.key(t.params) for t in self.study.get_trials(deepcopy=False) if simulated(t)}
        todo, seen, skipped = [], set(), 0
        for c in candidates:
            fixed = self.prepare(c)
            key = self.space.key(fixed.params)
            if key in done or key in seen:
                skipped += 1
                continue
            seen.add(key)
            todo.append((c, fixed))
        if progress:
            progress(0, len(todo))
        for start in range(0, len(todo), batch_size):
            batch = todo[start:start + batch_size]
            designs = [self.space.design(f.params, name=f"{self.stage} {iteration}.{start + k}")
                       for k, (_c, f) in enumerate(batch)]
            try:
                scores = list(self.objective.evaluate(designs))
            except Exception as exc:
                reason = one_line(exc)
                raise VerifyError(f"{self.stage}: evaluator raised {type(exc).__name__}: {reason}") from exc
            if len(scores) != len(designs):
                raise VerifyError(f"{self.stage}: the objective returned {len(scores)} scores for "
                                  f"{len(designs)} designs")
            for (c, fixed), score in zip(batch, scores):
                self.study.add_trial(self._frozen(c, fixed, score, iteration, step))
            if progress:
                progress(min(start + batch_size, len(todo)), len(todo))
        mine = [t for t in self.study.get_trials(deepcopy=False)
                if t.user_attrs.get("stage") == self.stage and t.user_attrs.get("iteration") == iteration
                and t.user_attrs.get("step") == step]
        return VerifyResult(mine, len(todo), skipped)

    def _frozen(self, candidate: Candidate, fixed: StandInTrial, score, iteration: int,
                step: int | None = None) -> optuna.trial.FrozenTrial:
        record = trial_record(score, self.manoeuvres)
        user_attrs = {**record.user_attrs, "stage": self.stage, "iteration": int(iteration), "worker": self.worker,
                      "predicted": dict(zip(self.manoeuvres, map(float, candidate.predicted)))}
        if step is not None:
            user_attrs["step"] = int(step)
        if self.environment:
            user_attrs["environment"] = self.environment
        values = {} if not record.ok else (
            {"values": record.values} if len(record.values) > 1 else {"value": record.values[0]})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return optuna.trial.create_trial(
                state=TrialState.COMPLETE if record.ok else TrialState.FAIL, params=fixed.params,
                distributions=fixed.distributions, user_attrs=user_attrs,
                constraints={CONSTRAINT_KEY: self.space.constraint(fixed.params)}, **values)


def prediction_error(trials: Sequence[optuna.trial.FrozenTrial], manoeuvres: Sequence[str]) -> dict:
    """Prediction against simulation of the objective on verified trials: n, RMSE, mean (predicted −
    simulated)."""
    errors = [t.user_attrs["predicted"][m] - value
              for t in trials if t.state == TrialState.COMPLETE and "predicted" in t.user_attrs
              for m, value in zip(manoeuvres, t.values)]
    if not errors:
        return {"n": 0, "rmse": None, "bias": None}
    e = np.asarray(errors, dtype=float)
    return {"n": len(e) // max(len(manoeuvres), 1), "rmse": float(np.sqrt(np.mean(e ** 2))), "bias": float(e.mean())}


__all__ = ["STAGE", "VerifyError", "VerifyResult", "Verifier", "prediction_error", "simulated"]
