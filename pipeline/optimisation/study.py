"""A persisted study: its config checked against the storage, its Optuna study, and its stages.

``OptimisationStudy.launch(config_path, url, name)`` records a new study (or
checks that the stored one has the same config fingerprint) and opens the
Optuna study named after it; ``OptimisationStudy.attach(name, url)`` opens an
existing one for an extra worker, from the stored config file.

``OptimisationStudy.run()`` runs every stage (``pipeline.optimisation.stages``),
resuming where a previous launch stopped: explore → (surrogate → genetic →
verify → refine) × iterations → export.  The study holds what the stages
share: the configuration, the storage, the Optuna study, the objective and
the reads of its trials (``training_data``, ``best_score``, ``stop_rule``).
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from pathlib import Path

import numpy as np
import optuna

from pipeline.config import Study, load_study
from pipeline.environment import differences, environment_fingerprint, fingerprint_hash
from pipeline.objectives import Objective, make_objective, metric_names
from pipeline.optimisation.fingerprint import as_stored, config_fingerprint, unraced_fingerprint
from pipeline.optimisation.names import FINAL, ITERATION, StageName
from pipeline.optimisation.results import optimum_table
from pipeline.optimisation.results.lookup import launch_config, study_environments
from pipeline.optimisation.runtime.counts import is_raced_out, member_weights
from pipeline.optimisation.runtime.explorer import Explorer, ExploreResult, worker_id
from pipeline.optimisation.runtime.launcher import LauncherLock
from pipeline.optimisation.runtime.liveness import DeadWorkers, Presence
from pipeline.optimisation.runtime.worker import serve_study
from pipeline.optimisation.search.ranking import compromise, relative_improvement
from pipeline.optimisation.search.samplers import make_sampler
from pipeline.optimisation.settings import Budget
from pipeline.optimisation.stages import STAGES, IterationState, Reporter
from pipeline.scoring import check_scoring
from storage import StorageError, StudyRepository, is_done, optuna_storage, resolve_url
from storage.faults import Reconnect, Resume
from storage.optuna_storage import GRACE_PERIOD_S, HEARTBEAT_INTERVAL_S
from storage.trial_batches import study_storage

log = logging.getLogger(__name__)


class OptimisationStudy:
    """One study in one storage: config, repository (project tables) and the Optuna exploration study."""

    def __init__(
        self,
        config: Study,
        name: str,
        url: str,
        repository: StudyRepository,
        optuna_study: optuna.Study,
        budget: Budget,
        worker: str,
    ):
        self.config, self.name, self.url = config, name, url
        self.repository, self.optuna_study, self.budget, self.worker = repository, optuna_study, budget, worker
        self.space = config.search_space()
        self.stage_settings = config.stages
        self.manoeuvres = list(config.manoeuvre_names)
        self._objective: Objective | None = None
        # this process among the study's servers, and its failing of dead workers' trials: one each, shared by
        # every Explorer and Server it makes (runtime.liveness)
        self.presence = Presence(study_storage(optuna_study), worker)
        self.dead_workers = DeadWorkers(optuna_study)
        self.launcher = LauncherLock(optuna_study, worker, name)
        self.environment_hash, self.environment_note = self._record_environment()

    def _record_environment(self) -> tuple[str, str | None]:
        """Record this process's environment fingerprint with the study (study user attribute
        ``environment:<hash>``; ``environment`` names the creator's); returns its hash and, when it differs
        from the study's, a one-line note naming what differs."""
        env = environment_fingerprint()
        mine = fingerprint_hash(env)
        attrs = self.optuna_study.user_attrs
        if f"environment:{mine}" not in attrs:
            self.optuna_study.set_user_attr(f"environment:{mine}", env)
        first = attrs.get("environment")
        if first is None:
            self.optuna_study.set_user_attr("environment", mine)
            return mine, None
        if first == mine:
            return mine, None
        differ = differences(attrs.get(f"environment:{first}", {}), env)
        return mine, (
            f"this process's environment ({mine}) differs from the study's ({first}) in "
            f"{', '.join(differ) or 'its fingerprint'}: results may differ in the last bits"
        )

    def environments(self) -> dict:
        """The study's environment and those of every process that wrote to it (``study_environments``)."""
        return study_environments(self.optuna_study)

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
            raise ValueError(
                f"study {self.name!r}: the objective scores {list(objective.manoeuvres)}, the study "
                f"has the manoeuvres {self.manoeuvres}"
            )
        return objective

    @classmethod
    def launch(
        cls,
        config_path,
        url: str | None = None,
        name: str | None = None,
        n_trials: int | None = None,
        heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S,
        grace_period_s: int = GRACE_PERIOD_S,
    ) -> OptimisationStudy:
        config = load_study(config_path)
        config.search_space()  # a study to optimise needs [search]: said before anything is stored
        check_scoring(config)  # and manoeuvres it can score (a measured record that never rises is refused)
        budget = config.budget.with_trials(n_trials)
        name = name or config.name
        url = resolve_url(url)
        repository = StudyRepository(url)
        text = Path(config_path).read_text(encoding="utf-8")
        path = str(Path(config_path).resolve())
        info = repository.create_or_check(
            name, text, config_fingerprint(config), path, also=(unraced_fingerprint(config),)
        )
        stored = as_stored(config, info.config_hash)
        assert stored is not None  # create_or_check accepted one of the two
        if stored is not config:
            log.warning("study %r was stored without racing: it goes on without", name)
        return cls._open(stored, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create=True)

    @classmethod
    def attach(
        cls,
        name: str,
        url: str | None = None,
        heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S,
        grace_period_s: int = GRACE_PERIOD_S,
    ) -> OptimisationStudy:
        """An existing study, for an extra worker: its config file must be where the launch read it, unchanged."""
        url = resolve_url(url)
        repository = StudyRepository(url)
        config = launch_config(repository.study(name))
        stage = repository.stage(name, StageName.EXPLORE)
        budget = config.budget.with_trials(stage.payload.get("n_trials") if stage else None)
        return cls._open(config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create=False)

    @classmethod
    def _open(cls, config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create):
        storage = optuna_storage(url, heartbeat_interval_s, grace_period_s)
        space = config.search_space()
        worker = worker_id()
        sampler = make_sampler(budget.sampler, [p.name for p in space.parameters], budget.seed)
        directions = ["maximize"] * len(config.manoeuvres)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            if create:
                study = optuna.create_study(
                    storage=storage, study_name=name, directions=directions, sampler=sampler, load_if_exists=True
                )
                if study.metric_names is None and len(study.directions) == len(directions):
                    study.set_metric_names(metric_names(config))  # what optuna-dashboard calls the values
            else:
                study = optuna.load_study(study_name=name, storage=storage, sampler=sampler)
        if len(study.directions) != len(directions):
            raise StorageError(
                f"Optuna study {name!r} has {len(study.directions)} objectives, the config "
                f"{len(directions)}: launch it with another --name"
            )
        return cls(config, name, url, repository, study, budget, worker)

    def explorer(self, evaluator=None, first_batch: int | None = None) -> Explorer:
        """The Explore stage's worker, on the study's objective (see ``objective``)."""
        return Explorer(
            self.optuna_study,
            self.space,
            self.budget,
            self.objective(evaluator),
            self.worker,
            environment=self.environment_hash,
            presence=self.presence,
            dead_workers=self.dead_workers,
            first_batch=first_batch,
            racing_warmup=self.config.robustness.racing_warmup,
        )

    def explore(
        self,
        evaluator=None,
        progress=None,
        wait_for_others: bool = True,
        n_trials: int | None = None,
        first_batch: int | None = None,
    ) -> ExploreResult:
        """Run (or resume, or help) the Explore stage until its budget (``n_trials``: a raised one) is met;
        records its progress.  first_batch: at most this many trials in the first batch (Explorer)."""
        if n_trials is not None:
            self.budget = dataclasses.replace(self.budget, n_trials=n_trials)
        payload = {
            "n_trials": self.budget.n_trials,
            "batch_size": self.budget.batch_size,
            "sampler": self.budget.sampler,
            "seed": self.budget.seed,
        }
        stage = self.repository.stage(self.name, StageName.EXPLORE)
        recorded = stage is not None and stage.state == "running" and payload.items() <= stage.payload.items()
        if not recorded and (not is_done(stage) or stage.payload.get("n_trials") != self.budget.n_trials):
            self.repository.set_stage(
                self.name, StageName.EXPLORE, "running", payload
            )  # once: nes worker asks every poll
        result = self.explorer(evaluator, first_batch).run(progress, wait_for_others)
        if result.counts.done >= self.budget.n_trials:
            self.repository.set_stage(
                self.name,
                StageName.EXPLORE,
                "done",
                {**payload, "complete": result.counts.complete, "failed": result.counts.failed},
            )
        return result

    def explore_target(self) -> int:
        """The exploration's budget: [budget] n_trials, or the recorded one if an extension raised it."""
        stage = self.repository.stage(self.name, StageName.EXPLORE)
        return max(self.budget.n_trials, int((stage.payload.get("n_trials") if stage else 0) or 0))

    # -- the stages --------------------------------------------------------------

    def run(self, evaluator=None, reporter: Reporter | None = None, explore_only: bool = False) -> dict | None:
        """Run (or resume) every stage (``pipeline.optimisation.stages``); returns the exported optimum table
        (``results.optimum_table``), or None after the exploration with ``explore_only``.  A lost connection
        is ridden out in every stage: once the database answers again the stages resume from what is stored,
        as a new launch would."""
        reporter = reporter or Reporter()
        stored = self._stored_export()
        if stored is not None:
            return stored
        objective = self.objective(evaluator)
        resume = Resume(
            Reconnect(self.url, f"launcher {self.worker}"), lambda: self.repository.stage(self.name, StageName.EXPLORE)
        )
        return resume(self._run, objective, reporter, explore_only)

    def _run(self, objective: Objective, reporter: Reporter, explore_only: bool) -> dict | None:
        """``run``, once: a lost connection ends it (``Resume`` runs it again, resuming the stages; a study done
        meanwhile resumes every stage from its record, the export's table too)."""
        if explore_only:
            STAGES[StageName.EXPLORE]().run(self, None, IterationState(), objective, reporter)
            return None
        while (held := self.launcher.take()) is not None:
            reporter.note(
                f"study {self.name}: launcher {held[0]} runs its stages (last beat {held[1]:.0f} s ago); "
                f"running their trials as a worker until it ends, or its beat is "
                f"{self.launcher.grace_s:g} s old and this process takes over"
            )
            why, _server = serve_study(self, objective, reporter.note, take_over=self.launcher.is_free)
            if why == "done":
                return self._stored_export()
        with self.launcher.held():
            return self._run_stages(objective, reporter)

    def _run_stages(self, objective: Objective, reporter: Reporter) -> dict:
        STAGES[StageName.EXPLORE]().run(self, None, IterationState(), objective, reporter)
        loop = [stage for stage in (STAGES[name]() for name in ITERATION) if stage.enabled(self)]
        last = loop[-1].name  # the stage that ends an iteration and records its stop
        for iteration in range(self.stage_settings.max_iterations):
            ended = self.repository.stage(self.name, last, iteration)
            if is_done(ended):
                if ended.payload.get("stop"):
                    break
                continue
            state = IterationState(last=last)
            for stage in loop:
                self.launcher.check()
                stage.run(self, iteration, state, objective, reporter)
            if state.stop:
                break
        self.launcher.check()
        return self.export(objective, reporter)

    def _stored_export(self) -> dict | None:
        if is_done(self.repository.stage(self.name, StageName.EXPORT)):
            stored = self.repository.export(self.name, "json")
            if stored is not None:
                return optimum_table.from_json(stored.content)
        return None

    def export(self, objective: Objective | None = None, reporter: Reporter | None = None) -> dict:
        """The stages after the loop (confirm, export): the optimum table, stored in every format; returns it."""
        objective, reporter, state = objective or self.objective(), reporter or Reporter(), IterationState()
        for stage in (STAGES[name]() for name in FINAL):
            if stage.enabled(self):
                stage.run(self, None, state, objective, reporter)
        assert state.table is not None
        return state.table

    # -- what the stages read of the trials ----------------------------------------

    def training_data(self, raced: bool = False) -> tuple[np.ndarray, np.ndarray, list]:
        """Every completed design with a finite objective (``raced``: and every raced-out one, with its value over
        the members it has — what the models are fitted on; the ranking reads completed designs only): X (n,
        d) in the space's order, Y (n, manoeuvres), and the trials, sorted by the designs' parameters — not by
        trial number, which depends on how the study ran (retries of killed workers, several workers), so that
        what the stages fit and choose does not."""
        trials = [
            t
            for t in self.optuna_study.get_trials(deepcopy=False)
            if (t.state.name == "COMPLETE" or (raced and is_raced_out(t)))
            and all(n in t.params for n in self.space.names)
        ]
        trials.sort(key=lambda t: self.space.key(t.params))
        X = np.array([self.space.key(t.params) for t in trials], dtype=float).reshape(len(trials), -1)
        Y = np.array([t.values for t in trials], dtype=float).reshape(len(trials), -1)
        ok = np.all(np.isfinite(Y), axis=1)
        return X[ok], Y[ok], [t for t, k in zip(trials, ok) if k]

    def member_weights(self, trials: list) -> np.ndarray:
        """The weights of these trials' values in the surrogate's fit and cross-validation (runtime.counts)."""
        return member_weights(trials)

    def reference(self) -> np.ndarray:
        """Best simulated value per manoeuvre (the compromise's normalisation)."""
        _X, Y, _t = self.training_data()
        return Y.max(axis=0) if len(Y) else np.ones(len(self.manoeuvres))

    def best_score(self, trials) -> float:
        """The best compromise score among ``trials`` (-inf if none completed)."""
        complete = [t for t in trials if t.state.name == "COMPLETE"]
        if not complete:
            return -np.inf
        Y = np.array([t.values for t in complete], dtype=float)
        return float(np.max(compromise(Y, self.reference())))

    def best_split(self, numbers: set[int]) -> tuple[float, float]:
        """The best simulated score without the trials ``numbers``, and with them (one read of the trials)."""
        _X, Y, trials = self.training_data()
        if not len(Y):
            return -np.inf, -np.inf
        score = compromise(Y, Y.max(axis=0))
        others = np.array([t.number not in numbers for t in trials])
        return (float(score[others].max()) if others.any() else -np.inf), float(score.max())

    def stop_rule(self, iteration: int, before: float, after: float) -> tuple[bool, str, float]:
        """The loop's rule at the end of an iteration: (stop, reason, relative improvement over it)."""
        improvement = relative_improvement(before, after)
        last = iteration + 1 >= self.stage_settings.max_iterations
        stop = bool(improvement < self.stage_settings.min_improvement or last)
        reason = (
            "max_iterations reached"
            if last and improvement >= self.stage_settings.min_improvement
            else f"improvement {improvement:.3g} below min_improvement {self.stage_settings.min_improvement:g}"
            if stop
            else ""
        )
        return stop, reason, improvement


__all__ = ["OptimisationStudy", "Reporter"]
