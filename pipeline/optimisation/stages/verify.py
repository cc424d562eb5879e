"""The Verify stage: the genetic search's candidates simulated (``runtime.verifier``: waiting trials any process
serves); an interrupted verify skips the candidates already simulated and enqueues none twice.  When it is the
iteration's last stage (no refine) it applies the loop's stop rule."""

from __future__ import annotations

import numpy as np

from pipeline.optimisation.names import StageName
from pipeline.optimisation.runtime.counts import is_raced_out
from pipeline.optimisation.runtime.verifier import Verifier, of_iteration, prediction_error
from pipeline.optimisation.stages.base import IterationState, Stage, StudyContext
from storage import StageInfo


def end_of_iteration(state: IterationState, payload: dict) -> None:
    """The recorded stop decision of the stage that ended an iteration, into the iteration's state."""
    state.stop, state.reason = bool(payload.get("stop")), payload.get("reason", "")


class Verify(Stage):
    """The GA's candidates simulated; ends the iteration (stop rule) when it is the iteration's last stage."""

    name = StageName.VERIFY

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:
        state.best_before = record.payload["best_before"]
        end_of_iteration(state, record.payload)

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        candidates = state.candidates
        trials = study.optuna_study.get_trials(deepcopy=False)
        before = study.best_score([t for t in trials if not of_iteration(t, self.name, iteration)])
        study.repository.set_stage(
            study.name, self.name, "running", {"best_before": before, "n_candidates": len(candidates)}, iteration
        )
        verifier = Verifier(
            study.optuna_study, study.space, objective, study.worker, environment=study.environment_hash
        )
        result = verifier.run(
            candidates, iteration, lambda k, n: reporter.step(self.name, iteration, k, n), study.budget.batch_size
        )
        after = study.best_score(study.optuna_study.get_trials(deepcopy=False))
        stop, reason, improvement = study.stop_rule(iteration, before, after)
        if state.last != self.name:  # a later stage ends the iteration and decides
            stop, reason = False, ""
        verified = [t for t in result.trials if t.state.name == "COMPLETE"]
        raced = sum(map(is_raced_out, result.trials))
        payload = {
            "best_before": before,
            "best_after": after,
            "improvement": improvement if np.isfinite(improvement) else None,
            "verified": len(result.trials),
            "failed": len(result.trials) - len(verified) - raced,
            "raced_out": raced,
            "skipped": result.skipped,
            "error": prediction_error(result.trials, study.manoeuvres),
            "best_verified": study.best_score(result.trials) if verified else None,
            "stop": stop,
            "reason": reason,
        }
        study.repository.set_stage(study.name, self.name, "done", payload, iteration)
        reporter.note(
            f"iteration {iteration}: {len(result.trials)} candidates verified ({raced} raced out, {payload['failed']} "
            f"failed); best "
            f"{before:.6g} -> {after:.6g}" + (f"; stopping: {reason}" if stop else "")
        )
        state.best_before = before
        end_of_iteration(state, payload)


__all__ = ["Verify", "end_of_iteration"]
