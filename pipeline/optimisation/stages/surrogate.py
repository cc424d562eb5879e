"""The Surrogate stage: the MLP of the objective on every simulated design (``search.surrogate``; a raced-out
design weighted by the share of its members it was scored on: ``member_weights``), stored with its
cross-validation; below the quality bar the exploration is extended (up to ``max_extensions``) and the
surrogate refitted.  Rerun from scratch when interrupted (cheap; seeded)."""

from __future__ import annotations

from pipeline.optimisation.names import StageName
from pipeline.optimisation.search.surrogate import (
    AEARSurrogate,
    CrossValidation,
    cross_validate,
    study_surrogate,
    validated,
)
from pipeline.optimisation.stages.base import IterationState, Stage, StudyContext
from storage import StageInfo, is_done


class Surrogate(Stage):
    """The MLP of the objective on every simulated design (module docstring)."""

    name = StageName.SURROGATE

    def finished(self, study: StudyContext, record: StageInfo | None) -> bool:
        # the stored model, read once: resume() decodes it
        self._stored = study.repository.surrogate(study.name, record.iteration) if is_done(record) else None
        return self._stored is not None

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:
        assert self._stored is not None  # finished() read it
        state.model = AEARSurrogate.from_bytes(self._stored.model)

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        repository, s = study.repository, study.stage_settings
        while True:
            model, cv, n_train = self._fit(study, iteration, objective, reporter)
            accepted = cv.r2 >= s.surrogate_min_r2
            extensions = sum(
                int(st.payload.get("extensions", 0)) for st in repository.stages(study.name) if st.stage == self.name
            )
            payload = {
                "n_train": n_train,
                "cv_r2": cv.r2,
                "cv_rmse": cv.rmse,
                "min_r2": s.surrogate_min_r2,
                "accepted": accepted,
            }
            if not accepted and extensions < s.max_extensions:
                target = study.explorer(objective).counts().done + s.extra_exploration_trials
                mine = int((record.payload.get("extensions", 0) if record else 0) or 0) + 1
                record = repository.set_stage(
                    study.name, self.name, "running", {**payload, "extensions": mine, "extend_to": target}, iteration
                )
                reporter.note(
                    f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} below "
                    f"{s.surrogate_min_r2:g}: exploring {s.extra_exploration_trials} more trials "
                    f"(extension {extensions + 1} of {s.max_extensions})"
                )
                study.explore(objective, progress=lambda c, t=target: reporter.explore(c, t), n_trials=target)
                continue
            if not accepted:
                reporter.note(
                    f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} still below "
                    f"{s.surrogate_min_r2:g} after {extensions} extension(s) of the exploration: "
                    f"its candidates are simulated all the same, the export reports it"
                )
            repository.set_stage(study.name, self.name, "done", payload, iteration)
            state.model = model
            return

    def _fit(
        self, study: StudyContext, iteration: int, objective, reporter
    ) -> tuple[AEARSurrogate, CrossValidation, int]:
        """The MLP on every simulated design, cross-validated and stored; returns it, its cross-validation and the
        number of designs it was trained on."""
        repository, s = study.repository, study.stage_settings
        X, Y, trials = study.training_data(raced=True)
        weight = study.member_weights(trials)
        if len(X) < max(s.cv_folds, 2) * 2:
            raise ValueError(
                f"study {study.name!r}: only {len(X)} completed trials to train the surrogate on; raise [budget] "
                f"n_trials"
            )
        repository.set_stage(study.name, self.name, "running", {"n_train": len(X)}, iteration)
        y = Y[:, 0] if Y.shape[1] == 1 else Y
        estimator = study_surrogate(study.space, s, objective.exchangeable_nes)
        if estimator.folds is not None:  # a committee: its cross-validation's networks are the model
            model = estimator.fit(X, y, lambda k, n: reporter.step(self.name, iteration, k, n), weight)
            cv = validated(model, y, weight)
        else:
            cv = cross_validate(
                estimator, X, y, s.cv_folds, s.seed, lambda k, n: reporter.step(self.name, iteration, k, n + 1), weight
            )
            model = study_surrogate(study.space, s, objective.exchangeable_nes).fit(X, y, sample_weight=weight)
            reporter.step(self.name, iteration, cv.folds + 1, cv.folds + 1)
        settings = {
            "hidden_layers": list(s.hidden_layers),
            "cv_folds": cv.folds,
            "inputs": list(study.space.names),
            "outputs": study.manoeuvres,
            "log10_inputs": [p.name for p in study.space.parameters if p.log],
        }
        repository.save_surrogate(
            study.name, iteration, ",".join(study.manoeuvres), len(X), cv.r2, cv.rmse, settings, model.to_bytes()
        )
        return model, cv, len(X)


__all__ = ["Surrogate"]
