"""The Refine stage: trust-region steps around the best simulated design (``search.trust_region``), then the loop's
stop rule over the whole iteration.  Resumable by step: a step's designs are recorded in the stage's record before
they are simulated, and a step recorded done is not run again."""

from __future__ import annotations

import numpy as np
from optuna.trial import TrialState

from pipeline.optimisation.names import StageName
from pipeline.optimisation.runtime.counts import simulated
from pipeline.optimisation.runtime.verifier import Verifier, of_iteration, prediction_error
from pipeline.optimisation.search import ranking
from pipeline.optimisation.search.trust_region import TrustRegion, improved, next_radius
from pipeline.optimisation.stages.base import IterationState, Stage, StudyContext, candidates_of, records_of
from pipeline.optimisation.stages.verify import end_of_iteration
from storage import StageInfo


class Refine(Stage):
    """Trust-region steps around the best simulated design, then the stop rule (module docstring)."""

    name = StageName.REFINE

    def enabled(self, study: StudyContext) -> bool:
        return study.stage_settings.refine_steps > 0

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:
        end_of_iteration(state, record.payload)

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        name, s, repository = self.name, study.stage_settings, study.repository
        iteration_before = state.best_before
        steps = list(record.payload.get("steps", [])) if record is not None else []
        region = TrustRegion(study.space, s)
        verifier = Verifier(
            study.optuna_study, study.space, objective, study.worker, stage=name, environment=study.environment_hash
        )
        radius = s.trust_radius
        for k in range(s.refine_steps):
            if radius < s.trust_min_radius:  # the region has collapsed: start again around the best design
                radius = s.trust_radius
            reporter.step(name, iteration, k, s.refine_steps)
            if k < len(steps) and steps[k].get("done"):
                radius = steps[k]["next_radius"]
                continue
            if k == len(steps):
                steps.append(self._step(study, region, iteration, k, radius))
                repository.set_stage(study.name, name, "running", {"steps": steps}, iteration)
            radius = steps[k]["radius"]
            result = verifier.run(
                candidates_of(steps[k]["candidates"]), iteration, batch_size=study.budget.batch_size, step=k
            )
            mine = {t.number for t in result.trials}
            before, after = study.best_split(mine)
            success = improved(before, after, s.min_improvement)
            steps[k] = {
                **steps[k],
                "done": True,
                "simulated": len(mine),
                "best_before": before,
                "best_after": after,
                "improved": success,
                "next_radius": next_radius(radius, success),
            }
            repository.set_stage(study.name, name, "running", {"steps": steps}, iteration)
            radius = steps[k]["next_radius"]
        reporter.step(name, iteration, s.refine_steps, s.refine_steps)
        self._finish(study, iteration, iteration_before, steps, state, reporter)

    def _finish(
        self, study, iteration: int, iteration_before: float, steps: list[dict], state: IterationState, reporter
    ) -> None:
        """The iteration's stop rule over its refined designs, recorded."""
        trials = study.optuna_study.get_trials(deepcopy=False)
        refined = [t for t in trials if simulated(t) and of_iteration(t, self.name, iteration)]
        before, after = study.best_split({t.number for t in refined})
        stop, reason, improvement = study.stop_rule(iteration, iteration_before, after)
        restarts = sum(1 for a, b in zip(steps, steps[1:]) if b["radius"] > a["radius"])
        payload = {
            "steps": steps,
            "simulated": len(refined),
            "best_before": before,
            "best_after": after,
            "iteration_best_before": iteration_before,
            "restarts": restarts,
            "improvement": improvement if np.isfinite(improvement) else None,
            "error": prediction_error(refined, study.manoeuvres),
            "stop": stop,
            "reason": reason,
        }
        study.repository.set_stage(study.name, self.name, "done", payload, iteration)
        reporter.note(
            f"iteration {iteration}: {len(refined)} designs simulated in {len(steps)} trust-region steps "
            f"({restarts} restart(s)); best {before:.6g} -> {after:.6g}" + (f"; stopping: {reason}" if stop else "")
        )
        end_of_iteration(state, payload)

    @staticmethod
    def _step(study, region: TrustRegion, iteration: int, k: int, radius: float) -> dict:
        """Step k's record: its region (centred on the best simulated design) and designs, before any is
        simulated."""
        X, Y, trials = study.training_data(raced=True)  # the local model learns from raced-out designs too
        complete = np.array([t.state == TrialState.COMPLETE for t in trials])
        centre = int(np.flatnonzero(complete)[ranking.best_index(Y[complete])])
        simulated_x = [
            study.space.key(t.params)
            for t in study.optuna_study.get_trials(deepcopy=False)
            if simulated(t) and t.params
        ]
        candidates = region.propose(
            X,
            Y,
            centre,
            radius,
            np.array(simulated_x),
            Y[complete].max(axis=0),
            seed=(study.stage_settings.seed, iteration, k),
        )
        return {"radius": radius, "centre": trials[centre].number, "candidates": records_of(candidates)}


__all__ = ["Refine"]
