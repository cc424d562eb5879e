"""The Genetic stage: NSGA-II on the surrogate under the inertia constraint (``search.genetic``), seeded by the best
simulated designs; its candidates are recorded for the Verify stage.  Rerun from scratch when interrupted (seeded
by iteration)."""

from __future__ import annotations

from pipeline.optimisation.names import StageName
from pipeline.optimisation.runtime.counts import simulated
from pipeline.optimisation.search import ranking
from pipeline.optimisation.search.genetic import GeneticSearch
from pipeline.optimisation.stages.base import IterationState, Stage, StudyContext, candidates_of, records_of
from storage import StageInfo


class Genetic(Stage):
    """NSGA-II on the surrogate under the inertia constraint: the candidates to verify."""

    name = StageName.GENETIC

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:
        state.candidates = candidates_of(record.payload["candidates"])

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        s = study.stage_settings
        study.repository.set_stage(
            study.name,
            self.name,
            "running",
            {"population_size": s.population_size, "generations": s.generations},
            iteration,
        )
        _X, Y, trials = study.training_data()
        reference = Y.max(axis=0)  # study.reference() without reading the trials again
        order = ranking.order(Y)
        seeds = [trials[i].params for i in order[: max(s.population_size // 4, 1)]]
        exclude = [
            study.space.key(t.params)
            for t in study.optuna_study.get_trials(deepcopy=False)
            if simulated(t) and t.params
        ]
        model = state.model
        assert model is not None, "the Genetic stage runs after the Surrogate stage"

        def predict(X):
            return model.predict(X).reshape(len(X), -1)

        search = GeneticSearch(
            study.space, predict, len(study.manoeuvres), s, f"{study.name}:genetic:{iteration}", reference
        )
        result = search.run(
            seeds, exclude, progress=lambda k, n: reporter.step(self.name, iteration, k, n), seed=s.seed + iteration
        )
        payload = {
            "n_evaluated": result.n_evaluated,
            "n_feasible": result.n_feasible,
            "front_size": result.front_size,
            "candidates": records_of(result.candidates),
        }
        study.repository.set_stage(study.name, self.name, "done", payload, iteration)
        state.candidates = result.candidates


__all__ = ["Genetic"]
