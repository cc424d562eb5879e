"""The study's stages as parts: each a ``Stage`` with its run and resume logic, found by name in one registry.

``OptimisationStudy.run`` runs ``explore``, then the ``ITERATION`` stages
(surrogate → genetic → verify → refine) until the stop rule, then the
``FINAL`` ones (confirm, in confirm.py, for a robust study; export).
Each stage records its progress (``StudyRepository.set_stage``) with its
iteration: a stage recorded "done" is never run again; an interrupted
surrogate or genetic stage is rerun from scratch (cheap; the surrogate is
seeded, the GA seeded by iteration); an interrupted verify skips the
candidates already simulated and enqueues none twice; an interrupted refine
goes on from its last recorded step (a step's designs are recorded before
they are simulated).  Verify and refine hand their designs to the storage as
waiting trials that the launcher and any ``nes worker`` run (serve.py).

A stage's ``run(study, iteration, carry, objective, reporter)`` takes what the
stages before it in the iteration left in ``carry`` (the surrogate, the
candidates, the best score before the iteration) and returns it with its own
results; the last stage of an iteration sets ``carry["stop"]``.  A new stage is
a subclass with ``@register_stage`` and its name in ``ITERATION`` or ``FINAL``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from pipeline.objectives import Objective
from pipeline.optimisation import export as export_format
from pipeline.optimisation import refine as trust_region
from pipeline.optimisation.genetic import Candidate, GeneticSearch, compromise
from pipeline.optimisation.surrogate import AEARSurrogate, cross_validate, validated
from pipeline.optimisation.verify import Verifier, prediction_error, simulated
from storage import is_done

if TYPE_CHECKING:
    from pipeline.optimisation.service import OptimisationStudy, Reporter

#: The stages of one iteration of the loop, in order; then the stages after the loop.
ITERATION = ("surrogate", "genetic", "verify", "refine")
FINAL = ("confirm", "export")


class Stage(ABC):
    """One stage of a study: ``run`` does (or resumes) its work and records it."""

    name: ClassVar[str]

    def enabled(self, study: "OptimisationStudy") -> bool:
        """Whether the study's [stages] settings ask for this stage."""
        return True

    @abstractmethod
    def run(self, study: "OptimisationStudy", iteration: int | None, carry: dict, objective: Objective,
            reporter: "Reporter") -> dict:
        """Do (or resume) the stage; returns ``carry`` with its results."""


#: name -> Stage subclass
STAGES: dict[str, type[Stage]] = {}


def register_stage(cls: type[Stage]) -> type[Stage]:
    STAGES[cls.name] = cls
    return cls


def candidates_of(records: list[dict]) -> list[Candidate]:
    """Candidates as a stage payload records them."""
    return [Candidate(c["params"], c["predicted"], c["score"]) for c in records]


def records_of(candidates: list[Candidate]) -> list[dict]:
    return [{"params": c.params, "predicted": c.predicted, "score": c.score} for c in candidates]


@register_stage
class Explore(Stage):
    """Trials over the design space until the budget (raised by any extension) is met."""

    name = "explore"

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        target = study.explore_target()
        stage = study.repository.stage(study.name, self.name)
        if not (is_done(stage) and target == stage.payload.get("n_trials")):
            study.explore(objective, progress=lambda counts: reporter.explore(counts, target), n_trials=target)
        return carry


@register_stage
class Surrogate(Stage):
    """The MLP of the objective on every simulated design; below the quality bar, the exploration is extended
    (up to ``max_extensions``) and the surrogate refitted."""

    name = "surrogate"

    @staticmethod
    def estimator(study, objective: Objective) -> AEARSurrogate:
        """The study's MLP, symmetric in the NESs where the objective's score is."""
        permutations = study.space.nes_permutations() if objective.exchangeable_nes else None
        s = study.stages
        return AEARSurrogate([p.log for p in study.space.parameters], s.hidden_layers, random_state=s.seed,
                             permutations=permutations, folds=s.cv_folds if s.committee else None)

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        repository, s = study.repository, study.stages
        stage = repository.stage(study.name, self.name, iteration)
        stored = repository.surrogate(study.name, iteration)
        if is_done(stage) and stored is not None:
            return {**carry, "model": AEARSurrogate.from_bytes(stored.model)}
        while True:
            X, Y, _trials = study.training_data()
            if len(X) < max(s.cv_folds, 2) * 2:
                raise ValueError(f"study {study.name!r}: only {len(X)} completed trials to train the surrogate "
                                 f"on; raise [budget] n_trials")
            repository.set_stage(study.name, self.name, "running", {"n_train": len(X)}, iteration)
            y = Y[:, 0] if Y.shape[1] == 1 else Y
            estimator = self.estimator(study, objective)
            if estimator.folds is not None:  # a committee: its cross-validation's networks are the model
                model = estimator.fit(X, y, progress=lambda k, n: reporter.step(self.name, iteration, k, n))
                cv = validated(model, y)
            else:
                cv = cross_validate(estimator, X, y, s.cv_folds, s.seed,
                                    progress=lambda k, n: reporter.step(self.name, iteration, k, n + 1))
                model = self.estimator(study, objective).fit(X, y)
                reporter.step(self.name, iteration, cv.folds + 1, cv.folds + 1)
            settings = {"hidden_layers": list(s.hidden_layers), "cv_folds": cv.folds,
                        "inputs": list(study.space.names), "outputs": study.manoeuvres,
                        "log10_inputs": [p.name for p in study.space.parameters if p.log]}
            repository.save_surrogate(study.name, iteration, ",".join(study.manoeuvres), len(X), cv.r2, cv.rmse,
                                      settings, model.to_bytes())
            accepted = cv.r2 >= s.surrogate_min_r2
            extensions = sum(int(st.payload.get("extensions", 0)) for st in repository.stages(study.name)
                             if st.stage == self.name)
            payload = {"n_train": len(X), "cv_r2": cv.r2, "cv_rmse": cv.rmse, "min_r2": s.surrogate_min_r2,
                       "accepted": accepted}
            if not accepted and extensions < s.max_extensions:
                target = study.explorer(objective).counts().done + s.extra_exploration_trials
                mine = int((stage.payload.get("extensions", 0) if stage else 0) or 0) + 1
                stage = repository.set_stage(study.name, self.name, "running",
                                             {**payload, "extensions": mine, "extend_to": target}, iteration)
                reporter.note(f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} below "
                              f"{s.surrogate_min_r2:g}: exploring {s.extra_exploration_trials} more trials "
                              f"(extension {extensions + 1} of {s.max_extensions})")
                study.explore(objective, progress=lambda c: reporter.explore(c, target), n_trials=target)
                continue
            if not accepted:
                reporter.note(f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} still below "
                              f"{s.surrogate_min_r2:g} after {extensions} extension(s) of the exploration: "
                              f"its candidates are simulated all the same, the export reports it")
            repository.set_stage(study.name, self.name, "done", payload, iteration)
            return {**carry, "model": model}


@register_stage
class Genetic(Stage):
    """NSGA-II on the surrogate under the inertia constraint: the candidates to verify."""

    name = "genetic"

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        stage = study.repository.stage(study.name, self.name, iteration)
        if is_done(stage):
            return {**carry, "candidates": candidates_of(stage.payload["candidates"])}
        s = study.stages
        study.repository.set_stage(study.name, self.name, "running",
                                   {"population_size": s.population_size, "generations": s.generations}, iteration)
        X, Y, trials = study.training_data()
        reference = Y.max(axis=0)  # study.reference() without reading the trials again
        order = np.argsort(-compromise(Y, reference))
        seeds = [trials[i].params for i in order[:max(s.population_size // 4, 1)]]
        exclude = [study.space.key(t.params) for t in study.optuna_study.get_trials(deepcopy=False)
                   if simulated(t) and t.params]
        model = carry["model"]

        def predict(X):
            return model.predict(X).reshape(len(X), -1)

        search = GeneticSearch(study.space, predict, len(study.manoeuvres), s, f"{study.name}:genetic:{iteration}",
                               reference)
        result = search.run(seeds, exclude, progress=lambda k, n: reporter.step(self.name, iteration, k, n),
                            seed=s.seed + iteration)
        payload = {"n_evaluated": result.n_evaluated, "n_feasible": result.n_feasible,
                   "front_size": result.front_size, "candidates": records_of(result.candidates)}
        study.repository.set_stage(study.name, self.name, "done", payload, iteration)
        return {**carry, "candidates": result.candidates}


@register_stage
class Verify(Stage):
    """The GA's candidates simulated; ends the iteration (stop rule) when it is the iteration's last stage."""

    name = "verify"

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        stage = study.repository.stage(study.name, self.name, iteration)
        if is_done(stage):
            return {**carry, **stage.payload}
        candidates = carry["candidates"]
        trials = study.optuna_study.get_trials(deepcopy=False)
        before = study.best_score([t for t in trials if not (t.user_attrs.get("stage") == self.name
                                                             and t.user_attrs.get("iteration") == iteration)])
        study.repository.set_stage(study.name, self.name, "running",
                                   {"best_before": before, "n_candidates": len(candidates)}, iteration)
        verifier = Verifier(study.optuna_study, study.space, objective, study.worker,
                            environment=study.environment_hash)
        result = verifier.run(candidates, iteration, lambda k, n: reporter.step(self.name, iteration, k, n),
                              batch_size=study.budget.batch_size)
        after = study.best_score(study.optuna_study.get_trials(deepcopy=False))
        stop, reason, improvement = study.stop_rule(iteration, before, after)
        if carry.get("last") != self.name:  # a later stage ends the iteration and decides
            stop, reason = False, ""
        verified = [t for t in result.trials if t.state.name == "COMPLETE"]
        payload = {"best_before": before, "best_after": after,
                   "improvement": improvement if np.isfinite(improvement) else None,
                   "verified": len(result.trials), "failed": len(result.trials) - len(verified),
                   "skipped": result.skipped, "error": prediction_error(result.trials, study.manoeuvres),
                   "best_verified": study.best_score(result.trials) if verified else None, "stop": stop,
                   "reason": reason}
        study.repository.set_stage(study.name, self.name, "done", payload, iteration)
        reporter.note(f"iteration {iteration}: {len(result.trials)} candidates verified "
                      f"({payload['failed']} failed); best {before:.6g} -> {after:.6g}"
                      + (f"; stopping: {reason}" if stop else ""))
        return {**carry, **payload}


@register_stage
class Refine(Stage):
    """Trust-region steps around the best simulated design (see refine.py), then the loop's stop rule over the
    whole iteration (``carry["best_before"]``: the best before its verify).  Resumable by step: a step's
    designs are recorded in the stage's payload before they are simulated, and a step recorded done is not
    run again."""

    name = trust_region.STAGE

    def enabled(self, study) -> bool:
        return study.stages.refine_steps > 0

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        name, s, repository = self.name, study.stages, study.repository
        stage = repository.stage(study.name, name, iteration)
        if is_done(stage):
            return {**carry, **stage.payload}
        iteration_before = carry["best_before"]
        steps = list(stage.payload.get("steps", [])) if stage is not None else []
        region = trust_region.TrustRegion(study.space, s)
        verifier = Verifier(study.optuna_study, study.space, objective, study.worker, stage=name,
                            environment=study.environment_hash)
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
            result = verifier.run(candidates_of(steps[k]["candidates"]), iteration,
                                  batch_size=study.budget.batch_size, step=k)
            mine = {t.number for t in result.trials}
            before, after = study.best_split(mine)
            success = trust_region.improved(before, after, s.min_improvement)
            steps[k] = {**steps[k], "done": True, "simulated": len(mine), "best_before": before, "best_after": after,
                        "improved": success, "next_radius": trust_region.next_radius(radius, success)}
            repository.set_stage(study.name, name, "running", {"steps": steps}, iteration)
            radius = steps[k]["next_radius"]
        reporter.step(name, iteration, s.refine_steps, s.refine_steps)
        refined = [t for t in study.optuna_study.get_trials(deepcopy=False) if simulated(t)
                   and t.user_attrs.get("stage") == name and t.user_attrs.get("iteration") == iteration]
        before, after = study.best_split({t.number for t in refined})
        stop, reason, improvement = study.stop_rule(iteration, iteration_before, after)
        restarts = sum(1 for a, b in zip(steps, steps[1:]) if b["radius"] > a["radius"])
        payload = {"steps": steps, "simulated": len(refined), "best_before": before, "best_after": after,
                   "iteration_best_before": iteration_before, "restarts": restarts,
                   "improvement": improvement if np.isfinite(improvement) else None,
                   "error": prediction_error(refined, study.manoeuvres), "stop": stop, "reason": reason}
        repository.set_stage(study.name, name, "done", payload, iteration)
        reporter.note(f"iteration {iteration}: {len(refined)} designs simulated in {len(steps)} trust-region steps "
                      f"({restarts} restart(s)); best {before:.6g} -> {after:.6g}"
                      + (f"; stopping: {reason}" if stop else ""))
        return {**carry, **payload}

    @staticmethod
    def _step(study, region: trust_region.TrustRegion, iteration: int, k: int, radius: float) -> dict:
        """Step k's record: its region (centred on the best simulated design) and designs, before any is
        simulated."""
        X, Y, trials = study.training_data()
        reference = Y.max(axis=0)
        centre = int(np.argmax(compromise(Y, reference)))
        simulated_x = [study.space.key(t.params) for t in study.optuna_study.get_trials(deepcopy=False)
                       if simulated(t) and t.params]
        candidates = region.propose(X, Y, centre, radius, np.array(simulated_x), reference,
                                    seed=(study.stages.seed, iteration, k))
        return {"radius": radius, "centre": trials[centre].number, "candidates": records_of(candidates)}


@register_stage
class Export(Stage):
    """The optimum (best simulated design by the study's objective) as the Table 2, stored in every format."""

    name = export_format.STAGE

    def run(self, study, iteration, carry, objective, reporter) -> dict:
        study.repository.set_stage(study.name, self.name, "running")
        if objective.name != "nominal":
            reporter.note(f"export: checking the optimum out of sample ({study.config.robustness.check_draws} "
                          f"fresh members per manoeuvre) ...")
        table = self.table(study, objective, carry.get("confirmed"))
        for fmt, render in export_format.RENDER.items():
            study.repository.save_export(study.name, fmt, render(table))
        study.repository.set_stage(study.name, self.name, "done", {"trial": table["source"]["trial"]})
        return {**carry, "table": table}

    @staticmethod
    def table(study, objective: Objective, confirmed: list[dict] | None = None) -> dict:
        """The Table 2 dict (see export.py): the best simulated design by the study's objective, or, when the
        Confirm stage re-scored the best ones (``confirmed``), the best of those on its larger sample; with a
        robust objective its ensemble figures and their out-of-sample check (``objective.check``: fresh
        members, simulated here)."""
        trials = study.optuna_study.get_trials(deepcopy=False)
        _X, Y, complete = study.training_data()
        if not complete:
            raise ValueError(f"study {study.name!r} has no completed trial to export")
        manoeuvres = study.manoeuvres
        ok = [c for c in confirmed or [] if c["ok"]]
        if ok:
            values = np.array([[c["value"][m] for m in manoeuvres] for c in ok])
            pick = ok[int(np.argmax(compromise(values, values.max(axis=0))))]
            best = next(t for t in complete if t.number == pick["trial"])
            value, stats = pick["value"], pick
        else:
            best_index = int(np.argmax(compromise(Y, Y.max(axis=0))))
            best = complete[best_index]
            value, stats = dict(zip(manoeuvres, map(float, Y[best_index]))), best.user_attrs.get("robust")
        params = best.params
        n = range(1, study.space.n_nes + 1)
        explored = [k for k, t in enumerate(complete) if t.user_attrs.get("stage") == "explore"]
        surrogate = study.repository.surrogate(study.name)
        verify = [t for t in trials if t.user_attrs.get("stage") == "verify"]
        robust = None
        check = objective.check(study.space.design(params, name=f"{study.name} optimum"))
        if check is not None:
            described = objective.describe()
            robust = {"statistic": objective.label, **{k: stats[k] for k in ("mean", "std", "p10", "positive_share")},
                      **{k: v for k, v in described.items() if k in ("quantile", "seed")},
                      "draws": study.config.robustness.confirm_draws if ok else described["draws"],
                      "search_draws": described["draws"], "search_value": dict(zip(manoeuvres, best.values)),
                      "confirmed": len(ok), "value": value, "out_of_sample": check}
        limit = study.stages.surrogate_min_r2
        return {
            "study": study.name, "manoeuvres": list(manoeuvres),
            "nes": [{"kn": params[f"kn{i}"], "Jn_percent": params[f"Jn{i}_percent"], "cn": params[f"cn{i}"]}
                    for i in n],
            "objective": objective.describe(), "value": value,
            "aear": {m: best.user_attrs["aear"][m] for m in manoeuvres}, "aear_units": objective.units,
            "robust": robust,
            "inertia_percent": best.user_attrs.get("inertia_percent", sum(params[f"Jn{i}_percent"] for i in n)),
            "inertia_limit_percent": study.space.inertia_limit_percent,
            "source": {"trial": best.number, "stage": best.user_attrs.get("stage", "explore"),
                       "iteration": best.user_attrs.get("iteration")},
            "predicted": best.user_attrs.get("predicted"),
            "best_explored": dict(zip(manoeuvres, map(float, Y[explored].max(axis=0)))) if explored else {},
            "surrogate": None if surrogate is None else {
                "cv_r2": surrogate.cv_r2, "cv_rmse": surrogate.cv_rmse, "n_train": surrogate.n_train,
                "iteration": surrogate.iteration, "min_r2": limit,
                "accepted": bool(surrogate.cv_r2 is not None and surrogate.cv_r2 >= limit),
                "hidden_layers": list(study.stages.hidden_layers)},
            "verify_error": prediction_error(verify, manoeuvres),
            "compromise": export_format.COMPROMISE if len(manoeuvres) > 1 else None,
            "environment": study.environments(),
        }


__all__ = ["FINAL", "ITERATION", "STAGES", "Stage", "register_stage"]
