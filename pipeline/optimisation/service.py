"""A persisted study: its config checked against the storage, its Optuna study, and its stages.

``OptimisationStudy.launch(config_path, url, name)`` records a new study (or
checks that the stored one has the same config fingerprint) and opens the
Optuna study named after it; ``OptimisationStudy.attach(name, url)`` opens an
existing one for an extra worker, from the stored config file.

``OptimisationStudy.run()`` runs every stage, resuming where a previous
launch stopped: explore → (surrogate → genetic → verify → refine) ×
iterations → export.  Each stage's progress is recorded
(``StudyRepository.set_stage``) with its iteration; a stage recorded "done"
is never run again, an interrupted surrogate or genetic stage is rerun from
scratch (cheap; the surrogate is seeded, the GA seeded by iteration), an
interrupted verify skips the candidates already simulated, and an
interrupted refine goes on from its last recorded step (a step's designs
are recorded before they are simulated).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import optuna

from pipeline.config import ConfigError, Study, load_study
from pipeline.model.nes import Design
from pipeline.objectives import Objective, make_objective
from pipeline.optimisation.explore import STAGE, Explorer, ExploreResult, worker_id
from pipeline.optimisation.fingerprint import config_fingerprint
from pipeline.optimisation.samplers import make_sampler
from pipeline.optimisation import export as export_stage
from pipeline.optimisation.genetic import Candidate, GeneticSearch, compromise
from pipeline.optimisation import refine as refine_stage
from pipeline.optimisation.settings import Budget
from pipeline.optimisation.surrogate import AEARSurrogate, cross_validate
from pipeline.optimisation.verify import Verifier, prediction_error, simulated
from storage import StorageError, StudyRepository, optuna_storage, redact, resolve_url
from storage.optuna_storage import GRACE_PERIOD_S, HEARTBEAT_INTERVAL_S


class Reporter:
    """What a stage run tells its caller: per-stage progress and notes (the CLI draws tqdm bars)."""

    def explore(self, counts, total: int) -> None:
        pass

    def step(self, stage: str, iteration: int, done: int, total: int) -> None:
        pass

    def note(self, text: str) -> None:
        pass


class OptimisationStudy:
    """One study in one storage: config, repository (project tables) and the Optuna exploration study."""

    def __init__(self, config: Study, name: str, url: str, repository: StudyRepository, optuna_study: optuna.Study,
                 budget: Budget, worker: str):
        self.config, self.name, self.url = config, name, url
        self.repository, self.optuna_study, self.budget, self.worker = repository, optuna_study, budget, worker
        self.space = config.search_space()
        self.stages = config.stages
        self.manoeuvres = list(config.manoeuvre_names)
        self._objective: Objective | None = None

    def objective(self, evaluator=None) -> Objective:
        """The study's objective ([robustness]) around ``evaluator`` (default: pipeline.scoring.Evaluator,
        built once); an Objective is used as it is."""
        if isinstance(evaluator, Objective):
            objective = evaluator
        elif evaluator is not None:
            objective = make_objective(self.config, evaluator)
        else:
            self._objective = self._objective or make_objective(self.config)
            objective = self._objective
        if list(objective.manoeuvres) != self.manoeuvres:
            raise ValueError(f"study {self.name!r}: the objective scores {list(objective.manoeuvres)}, the study "
                             f"has the manoeuvres {self.manoeuvres}")
        return objective

    @classmethod
    def launch(cls, config_path, url: str | None = None, name: str | None = None, n_trials: int | None = None,
               heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S, grace_period_s: int = GRACE_PERIOD_S
               ) -> "OptimisationStudy":
        config = load_study(config_path)
        config.search_space()  # a study to optimise needs [search]: said before anything is stored
        budget = config.budget.with_trials(n_trials)
        name = name or config.name
        url = resolve_url(url)
        repository = StudyRepository(url)
        text = Path(config_path).read_text(encoding="utf-8")
        repository.create_or_check(name, text, config_fingerprint(config), str(Path(config_path).resolve()))
        return cls._open(config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create=True)

    @classmethod
    def attach(cls, name: str, url: str | None = None, heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S,
               grace_period_s: int = GRACE_PERIOD_S) -> "OptimisationStudy":
        """An existing study, for an extra worker: its config file must be where the launch read it, unchanged."""
        url = resolve_url(url)
        repository = StudyRepository(url)
        config = launch_config(repository.study(name))
        stage = repository.stage(name, STAGE)
        budget = config.budget.with_trials(stage.payload.get("n_trials") if stage else None)
        return cls._open(config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create=False)

    @classmethod
    def _open(cls, config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create):
        storage = optuna_storage(url, heartbeat_interval_s, grace_period_s)
        space = config.search_space()
        worker = worker_id()
        sampler = make_sampler(budget.sampler, [p.name for p in space.parameters], budget.seed, worker)
        directions = ["maximize"] * len(config.manoeuvres)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if create:
                study = optuna.create_study(storage=storage, study_name=name, directions=directions,
                                            sampler=sampler, load_if_exists=True)
            else:
                study = optuna.load_study(study_name=name, storage=storage, sampler=sampler)
        if len(study.directions) != len(directions):
            raise StorageError(f"Optuna study {name!r} has {len(study.directions)} objectives, the config "
                               f"{len(directions)}: launch it with another --name")
        return cls(config, name, url, repository, study, budget, worker)

    def explorer(self, evaluator=None) -> Explorer:
        """The Explore stage's worker, on the study's objective (see ``objective``)."""
        return Explorer(self.optuna_study, self.space, self.budget, self.objective(evaluator), self.worker)

    def explore(self, evaluator=None, progress=None, wait_for_others: bool = True) -> ExploreResult:
        """Run (or resume, or help) the Explore stage until its budget is met; records its progress."""
        payload = {"n_trials": self.budget.n_trials, "batch_size": self.budget.batch_size,
                   "sampler": self.budget.sampler, "seed": self.budget.seed}
        stage = self.repository.stage(self.name, STAGE)
        if stage is None or stage.state != "done" or stage.payload.get("n_trials") != self.budget.n_trials:
            self.repository.set_stage(self.name, STAGE, "running", payload)
        result = self.explorer(evaluator).run(progress, wait_for_others)
        if result.counts.done >= self.budget.n_trials:
            self.repository.set_stage(self.name, STAGE, "done", {**payload, "complete": result.counts.complete,
                                                                  "failed": result.counts.failed})
        return result


    # -- the stages after exploration ------------------------------------------

    def run(self, evaluator=None, reporter: Reporter | None = None, explore_only: bool = False) -> dict | None:
        """Run (or resume) every stage; returns the exported optimum table (see export.py), or None after
        the exploration with ``explore_only``."""
        reporter = reporter or Reporter()
        done = self.repository.stage(self.name, export_stage.STAGE)
        if done is not None and done.state == "done":
            stored = self.repository.export(self.name, "json")
            if stored is not None:
                return export_stage.from_json(stored.content)
        objective = self.objective(evaluator)
        self._explore_to_target(objective, reporter)
        if explore_only:
            return None
        last = refine_stage.STAGE if self.stages.refine_steps else "verify"  # records the iteration's stop
        iteration = 0
        while iteration < self.stages.max_iterations:
            ended = self.repository.stage(self.name, last, iteration)
            if ended is not None and ended.state == "done":
                if ended.payload.get("stop"):
                    break
                iteration += 1
                continue
            model, quality = self._surrogate(iteration, objective, reporter)
            candidates = self._genetic(iteration, model, reporter)
            outcome = self._verify(iteration, candidates, objective, reporter)
            if self.stages.refine_steps:
                outcome = self._refine(iteration, outcome["best_before"], objective, reporter)
            if outcome["stop"]:
                break
            iteration += 1
        return self.export(objective, reporter)

    def _explore_to_target(self, objective: Objective, reporter: Reporter) -> None:
        """The Explore stage up to its recorded target (an extension may have raised it), if not met."""
        stage = self.repository.stage(self.name, STAGE)
        target = max(self.budget.n_trials, int((stage.payload.get("n_trials") if stage else 0) or 0))
        if stage is not None and stage.state == "done" and target == stage.payload.get("n_trials"):
            return
        self.budget = dataclasses.replace(self.budget, n_trials=target)
        self.explore(objective, progress=lambda counts: reporter.explore(counts, target))

    def _training_data(self):
        trials = [t for t in self.optuna_study.get_trials(deepcopy=False)
                  if t.state.name == "COMPLETE" and all(n in t.params for n in self.space.names)]
        X = np.array([self.space.key(t.params) for t in trials], dtype=float).reshape(len(trials), -1)
        Y = np.array([t.values for t in trials], dtype=float).reshape(len(trials), -1)
        ok = np.all(np.isfinite(Y), axis=1)
        return X[ok], Y[ok], [t for t, k in zip(trials, ok) if k]

    def _estimator(self) -> AEARSurrogate:
        return AEARSurrogate([p.log for p in self.space.parameters], self.stages.hidden_layers,
                             random_state=self.stages.seed)

    def _surrogate(self, iteration: int, objective: Objective, reporter: Reporter):
        """Fit (or load) the iteration's surrogate; below the bar, explore more (up to max_extensions)."""
        stage = self.repository.stage(self.name, "surrogate", iteration)
        stored = self.repository.surrogate(self.name, iteration)
        if stage is not None and stage.state == "done" and stored is not None:
            return AEARSurrogate.from_bytes(stored.model), stage.payload
        s = self.stages
        while True:
            X, Y, _trials = self._training_data()
            if len(X) < max(s.cv_folds, 2) * 2:
                raise ValueError(f"study {self.name!r}: only {len(X)} completed trials to train the surrogate "
                                 f"on; raise [budget] n_trials")
            self.repository.set_stage(self.name, "surrogate", "running", {"n_train": len(X)}, iteration)
            y = Y[:, 0] if Y.shape[1] == 1 else Y
            cv = cross_validate(self._estimator(), X, y, s.cv_folds, s.seed,
                                progress=lambda k, n: reporter.step("surrogate", iteration, k, n + 1))
            model = self._estimator().fit(X, y)
            reporter.step("surrogate", iteration, cv.folds + 1, cv.folds + 1)
            settings = {"hidden_layers": list(s.hidden_layers), "cv_folds": cv.folds, "inputs": list(self.space.names),
                        "outputs": self.manoeuvres, "log10_inputs": [p.name for p in self.space.parameters if p.log]}
            self.repository.save_surrogate(self.name, iteration, ",".join(self.manoeuvres), len(X), cv.r2, cv.rmse,
                                           settings, model.to_bytes())
            accepted = cv.r2 >= s.surrogate_min_r2
            extensions = sum(int(st.payload.get("extensions", 0)) for st in self.repository.stages(self.name)
                             if st.stage == "surrogate")
            payload = {"n_train": len(X), "cv_r2": cv.r2, "cv_rmse": cv.rmse, "min_r2": s.surrogate_min_r2,
                       "accepted": accepted}
            if not accepted and extensions < s.max_extensions:
                counts = self.explorer(objective).counts()
                target = counts.done + s.extra_exploration_trials
                mine = int((stage.payload.get("extensions", 0) if stage else 0) or 0) + 1
                stage = self.repository.set_stage(self.name, "surrogate", "running",
                                                  {**payload, "extensions": mine, "extend_to": target}, iteration)
                reporter.note(f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} below "
                              f"{s.surrogate_min_r2:g}: exploring {s.extra_exploration_trials} more trials "
                              f"(extension {extensions + 1} of {s.max_extensions})")
                self.budget = dataclasses.replace(self.budget, n_trials=target)
                self.explore(objective, progress=lambda c: reporter.explore(c, target))
                continue
            if not accepted:
                reporter.note(f"surrogate iteration {iteration}: cross-validated R² {cv.r2:.3f} still below "
                              f"{s.surrogate_min_r2:g} after {extensions} extension(s) of the exploration: "
                              f"its candidates are simulated all the same, the export reports it")
            stage = self.repository.set_stage(self.name, "surrogate", "done", payload, iteration)
            return model, stage.payload

    def _reference(self) -> np.ndarray:
        """Best simulated AEAR per manoeuvre (the compromise's normalisation)."""
        _X, Y, _t = self._training_data()
        return Y.max(axis=0) if len(Y) else np.ones(len(self.manoeuvres))

    def _genetic(self, iteration: int, model: AEARSurrogate, reporter: Reporter) -> list[Candidate]:
        stage = self.repository.stage(self.name, "genetic", iteration)
        if stage is not None and stage.state == "done":
            return [Candidate(c["params"], c["predicted"], c["score"]) for c in stage.payload["candidates"]]
        s = self.stages
        self.repository.set_stage(self.name, "genetic", "running",
                                  {"population_size": s.population_size, "generations": s.generations}, iteration)
        X, Y, trials = self._training_data()
        reference = self._reference()
        order = np.argsort(-compromise(Y, reference))
        seeds = [trials[i].params for i in order[:max(s.population_size // 4, 1)]]
        exclude = [self.space.key(t.params) for t in self.optuna_study.get_trials(deepcopy=False)
                   if simulated(t) and t.params]

        def predict(X):
            return model.predict(X).reshape(len(X), -1)

        search = GeneticSearch(self.space, predict, len(self.manoeuvres), s, f"{self.name}:genetic:{iteration}",
                               reference)
        result = search.run(seeds, exclude, progress=lambda k, n: reporter.step("genetic", iteration, k, n),
                            seed=s.seed + iteration)
        payload = {"n_evaluated": result.n_evaluated, "n_feasible": result.n_feasible,
                   "front_size": result.front_size,
                   "candidates": [{"params": c.params, "predicted": c.predicted, "score": c.score}
                                  for c in result.candidates]}
        self.repository.set_stage(self.name, "genetic", "done", payload, iteration)
        return result.candidates

    def _best(self, trials) -> float:
        complete = [t for t in trials if t.state.name == "COMPLETE"]
        if not complete:
            return -np.inf
        Y = np.array([t.values for t in complete], dtype=float)
        return float(np.max(compromise(Y, self._reference())))

    def _best_split(self, numbers: set[int]) -> tuple[float, float]:
        """The best simulated score without the trials ``numbers``, and with them (one read of the trials)."""
        _X, Y, trials = self._training_data()
        if not len(Y):
            return -np.inf, -np.inf
        score = compromise(Y, Y.max(axis=0))
        others = np.array([t.number not in numbers for t in trials])
        return (float(score[others].max()) if others.any() else -np.inf), float(score.max())

    def _stop(self, iteration: int, before: float, after: float) -> tuple[bool, str, float]:
        """The loop's rule at the end of an iteration: (stop, reason, relative improvement over it)."""
        improvement = refine_stage.relative_improvement(before, after)
        last = iteration + 1 >= self.stages.max_iterations
        stop = bool(improvement < self.stages.min_improvement or last)
        reason = ("max_iterations reached" if last and improvement >= self.stages.min_improvement else
                  f"improvement {improvement:.3g} below min_improvement {self.stages.min_improvement:g}" if stop
                  else "")
        return stop, reason, improvement

    def _verify(self, iteration: int, candidates: list[Candidate], objective: Objective, reporter: Reporter) -> dict:
        stage = self.repository.stage(self.name, "verify", iteration)
        if stage is not None and stage.state == "done":
            return stage.payload
        trials = self.optuna_study.get_trials(deepcopy=False)
        before = self._best([t for t in trials if not (t.user_attrs.get("stage") == "verify"
                                                        and t.user_attrs.get("iteration") == iteration)])
        self.repository.set_stage(self.name, "verify", "running",
                                  {"best_before": before, "n_candidates": len(candidates)}, iteration)
        verifier = Verifier(self.optuna_study, self.space, objective, self.worker)
        result = verifier.run(candidates, iteration, lambda k, n: reporter.step("verify", iteration, k, n),
                              batch_size=self.budget.batch_size)
        after = self._best(self.optuna_study.get_trials(deepcopy=False))
        stop, reason, improvement = self._stop(iteration, before, after)
        if self.stages.refine_steps:  # the Refine stage ends the iteration and decides
            stop, reason = False, ""
        verified = [t for t in result.trials if t.state.name == "COMPLETE"]
        payload = {"best_before": before, "best_after": after,
                   "improvement": improvement if np.isfinite(improvement) else None,
                   "verified": len(result.trials), "failed": len(result.trials) - len(verified),
                   "skipped": result.skipped, "error": prediction_error(result.trials, self.manoeuvres),
                   "best_verified": self._best(result.trials) if verified else None, "stop": stop, "reason": reason}
        self.repository.set_stage(self.name, "verify", "done", payload, iteration)
        reporter.note(f"iteration {iteration}: {len(result.trials)} candidates verified "
                      f"({payload['failed']} failed); best {before:.6g} -> {after:.6g}"
                      + (f"; stopping: {reason}" if stop else ""))
        return payload

    def _refine(self, iteration: int, iteration_before: float, objective: Objective, reporter: Reporter) -> dict:
        """Trust-region steps around the best simulated design (see refine.py), then the loop's stop rule
        over the whole iteration (``iteration_before``: the best before its verify).  Resumable by step: a
        step's designs are recorded in the stage's payload before they are simulated, and a step recorded
        done is not run again."""
        name, s = refine_stage.STAGE, self.stages
        stage = self.repository.stage(self.name, name, iteration)
        if stage is not None and stage.state == "done":
            return stage.payload
        steps = list(stage.payload.get("steps", [])) if stage is not None else []
        region = refine_stage.TrustRegion(self.space, s)
        verifier = Verifier(self.optuna_study, self.space, objective, self.worker, stage=name)
        radius = s.trust_radius
        for k in range(s.refine_steps):
            if radius < s.trust_min_radius:  # the region has collapsed: start again around the best design
                radius = s.trust_radius
            reporter.step(name, iteration, k, s.refine_steps)
            if k < len(steps) and steps[k].get("done"):
                radius = steps[k]["next_radius"]
                continue
            if k == len(steps):
                steps.append(self._trust_region_step(region, iteration, k, radius))
                self.repository.set_stage(self.name, name, "running", {"steps": steps}, iteration)
            radius = steps[k]["radius"]
            candidates = [Candidate(c["params"], c["predicted"], c["score"]) for c in steps[k]["candidates"]]
            result = verifier.run(candidates, iteration, batch_size=self.budget.batch_size, step=k)
            mine = {t.number for t in result.trials}
            before, after = self._best_split(mine)
            success = refine_stage.improved(before, after, s.min_improvement)
            steps[k] = {**steps[k], "done": True, "simulated": len(mine), "best_before": before, "best_after": after,
                        "improved": success, "next_radius": refine_stage.next_radius(radius, success)}
            self.repository.set_stage(self.name, name, "running", {"steps": steps}, iteration)
            radius = steps[k]["next_radius"]
        reporter.step(name, iteration, s.refine_steps, s.refine_steps)
        refined = [t for t in self.optuna_study.get_trials(deepcopy=False)
                   if t.user_attrs.get("stage") == name and t.user_attrs.get("iteration") == iteration]
        before, after = self._best_split({t.number for t in refined})
        stop, reason, improvement = self._stop(iteration, iteration_before, after)
        restarts = sum(1 for a, b in zip(steps, steps[1:]) if b["radius"] > a["radius"])
        payload = {"steps": steps, "simulated": len(refined), "best_before": before, "best_after": after,
                   "iteration_best_before": iteration_before, "restarts": restarts,
                   "improvement": improvement if np.isfinite(improvement) else None,
                   "error": prediction_error(refined, self.manoeuvres), "stop": stop, "reason": reason}
        self.repository.set_stage(self.name, name, "done", payload, iteration)
        reporter.note(f"iteration {iteration}: {len(refined)} designs simulated in {len(steps)} trust-region steps "
                      f"({restarts} restart(s)); best {before:.6g} -> {after:.6g}"
                      + (f"; stopping: {reason}" if stop else ""))
        return payload

    def _trust_region_step(self, region: refine_stage.TrustRegion, iteration: int, k: int, radius: float) -> dict:
        """Step k's record: its region (centred on the best simulated design) and designs, before any is simulated."""
        X, Y, trials = self._training_data()
        reference = Y.max(axis=0)
        centre = int(np.argmax(compromise(Y, reference)))
        simulated_x = [self.space.key(t.params) for t in self.optuna_study.get_trials(deepcopy=False)
                       if simulated(t) and t.params]
        candidates = region.propose(X, Y, centre, radius, np.array(simulated_x), reference,
                                    seed=(self.stages.seed, iteration, k))
        return {"radius": radius, "centre": trials[centre].number,
                "candidates": [{"params": c.params, "predicted": c.predicted, "score": c.score} for c in candidates]}

    def optimum_table(self, objective: Objective | None = None) -> dict:
        """The optimum (best simulated design by the study's objective) as the Table 2 dict (see export.py);
        with a robust objective, its ensemble figures and their out-of-sample check (``objective.check``:
        fresh members, simulated here)."""
        objective = objective or self.objective()
        trials = self.optuna_study.get_trials(deepcopy=False)
        _X, Y, complete = self._training_data()
        if not complete:
            raise ValueError(f"study {self.name!r} has no completed trial to export")
        best_index = int(np.argmax(compromise(Y, Y.max(axis=0))))
        best = complete[best_index]
        params = best.params
        n = range(1, self.space.n_nes + 1)
        explored = [k for k, t in enumerate(complete) if t.user_attrs.get("stage") == "explore"]
        surrogate = self.repository.surrogate(self.name)
        verify = [t for t in trials if t.user_attrs.get("stage") == "verify"]
        robust = None
        check = objective.check(self.space.design(params, name=f"{self.name} optimum"))
        if check is not None:
            stats = best.user_attrs["robust"]
            robust = {"statistic": objective.label, **{k: stats[k] for k in ("mean", "std", "p10", "positive_share")},
                      **{k: v for k, v in objective.describe().items() if k in ("draws", "quantile", "seed")},
                      "value": dict(zip(self.manoeuvres, map(float, Y[best_index]))), "out_of_sample": check}
        return {
            "study": self.name, "manoeuvres": list(self.manoeuvres),
            "nes": [{"kn": params[f"kn{i}"], "Jn_percent": params[f"Jn{i}_percent"], "cn": params[f"cn{i}"]}
                    for i in n],
            "objective": objective.describe(),
            "value": dict(zip(self.manoeuvres, map(float, Y[best_index]))),
            "aear": {m: best.user_attrs["aear"][m] for m in self.manoeuvres},
            "aear_units": objective.units,
            "robust": robust,
            "inertia_percent": best.user_attrs.get("inertia_percent",
                                                   sum(params[f"Jn{i}_percent"] for i in n)),
            "inertia_limit_percent": self.space.inertia_limit_percent,
            "source": {"trial": best.number, "stage": best.user_attrs.get("stage", "explore"),
                       "iteration": best.user_attrs.get("iteration")},
            "predicted": best.user_attrs.get("predicted"),
            "best_explored": dict(zip(self.manoeuvres, map(float, Y[explored].max(axis=0)))) if explored else {},
            "surrogate": None if surrogate is None else {
                "cv_r2": surrogate.cv_r2, "cv_rmse": surrogate.cv_rmse, "n_train": surrogate.n_train,
                "iteration": surrogate.iteration, "min_r2": self.stages.surrogate_min_r2,
                "accepted": bool(surrogate.cv_r2 is not None and surrogate.cv_r2 >= self.stages.surrogate_min_r2),
                "hidden_layers": list(self.stages.hidden_layers)},
            "verify_error": prediction_error(verify, self.manoeuvres),
            "compromise": export_stage.COMPROMISE if len(self.manoeuvres) > 1 else None,
        }

    def export(self, objective: Objective | None = None, reporter: Reporter | None = None) -> dict:
        """Build the optimum table, store it in every format (nes_export) and record the export stage."""
        self.repository.set_stage(self.name, export_stage.STAGE, "running")
        objective = objective or self.objective()
        if objective.name != "nominal" and reporter is not None:
            reporter.note(f"export: checking the optimum out of sample ({self.config.robustness.check_draws} fresh "
                          f"members per manoeuvre) ...")
        table = self.optimum_table(objective)
        for fmt, render in export_stage.RENDER.items():
            self.repository.save_export(self.name, fmt, render(table))
        self.repository.set_stage(self.name, export_stage.STAGE, "done", {"trial": table["source"]["trial"]})
        return table


def launch_config(info) -> Study:
    """The configuration a stored study was launched with: its file, where and as it was then."""
    path = Path(info.config_path)
    if not path.is_file():
        raise ConfigError(f"study {info.name!r} was launched from {path}, which this machine does not have "
                          f"(the same study_configs are needed)")
    config = load_study(path)
    if config_fingerprint(config) != info.config_hash:
        raise StorageError(f"study {info.name!r}: {path} (or a file it names) has changed since the study was "
                           f"launched; use the launch's configuration")
    return config


def exported_optimum(name: str, url: str | None = None) -> tuple[Study, Design]:
    """A finished study's launch configuration and its exported optimal design (the Table 2 it printed)."""
    url = resolve_url(url)
    repository = StudyRepository(url)
    info = repository.study(name)
    stored = repository.export(name, "json")
    if stored is None:
        raise StorageError(f"study {name!r} in {redact(url)} has no export yet (stage: {info.status}); "
                           f"run `nes study launch` to finish its stages")
    table = export_stage.from_json(stored.content)
    nes = table["nes"]
    design = Design.from_arrays([n["kn"] for n in nes], [n["Jn_percent"] for n in nes], [n["cn"] for n in nes],
                                name=f"{name} optimum")
    return launch_config(info), design


def open_existing(name: str, url: str | None = None):
    """(repository, study info, Optuna study) of a stored study, read-only use (status, query)."""
    url = resolve_url(url)
    repository = StudyRepository(url)
    info = repository.study(name)
    storage = optuna_storage(url)
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        raise StorageError(f"study {name!r} has no Optuna study in {redact(url)} (its exploration never started)") \
            from None
    return repository, info, study


def manoeuvre_names(info) -> list[str]:
    """The manoeuvre names of a stored study, from its stored config text."""
    import tomllib

    raw = tomllib.loads(info.config_text)
    return [str(m.get("name")) for m in raw.get("manoeuvre", [])]


__all__ = ["OptimisationStudy", "Reporter", "config_fingerprint", "exported_optimum",
           "launch_config", "manoeuvre_names", "open_existing"]
