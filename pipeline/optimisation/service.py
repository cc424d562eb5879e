"""A persisted study: its config checked against the storage, the Optuna study of its Explore stage.

``OptimisationStudy.launch(config_path, url, name)`` records a new study (or
checks that the stored one has the same config fingerprint) and opens the
Optuna study named after it; ``OptimisationStudy.attach(name, url)`` opens an
existing one for an extra worker, from the stored config file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from pathlib import Path

import numpy as np
import optuna

from pipeline.config import ConfigError, Study, load_study
from pipeline.optimisation.explore import STAGE, Explorer, ExploreResult, worker_id
from pipeline.optimisation.samplers import make_sampler
from pipeline.optimisation.settings import Budget, budget_from_study, search_space_from_study
from storage import StorageError, StudyRepository, optuna_storage, redact, resolve_url
from storage.optuna_storage import GRACE_PERIOD_S, HEARTBEAT_INTERVAL_S

#: Stages after exploration; not implemented yet (see README "Optimisation studies").
LATER_STAGES = ("surrogate", "genetic", "verify", "export")
NOT_IMPLEMENTED = "surrogate/GA/verify/export stages: not yet implemented"


def _canonical(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return {"sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest(), "shape": value.shape}
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return value


def config_fingerprint(study: Study) -> str:
    """SHA-256 of what the study's results depend on: drivetrains and manoeuvres as resolved (the files
    they name included), [solver], [scoring], [search].  Not [study] (name, description, default design)
    nor [budget], which may change between launches (e.g. to extend a study)."""
    content = {
        "manoeuvres": [{"manoeuvre": _canonical(s.manoeuvre), "drivetrain": _canonical(s.drivetrain)}
                       for s in study.manoeuvres],
        "solver": _canonical(study.solver), "scoring": _canonical(study.scoring),
        "search": _canonical(study.raw.get("search")),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


class OptimisationStudy:
    """One study in one storage: config, repository (project tables) and the Optuna exploration study."""

    def __init__(self, config: Study, name: str, url: str, repository: StudyRepository, optuna_study: optuna.Study,
                 budget: Budget, worker: str):
        self.config, self.name, self.url = config, name, url
        self.repository, self.optuna_study, self.budget, self.worker = repository, optuna_study, budget, worker
        self.space = search_space_from_study(config)

    @classmethod
    def launch(cls, config_path, url: str | None = None, name: str | None = None, n_trials: int | None = None,
               heartbeat_interval_s: int = HEARTBEAT_INTERVAL_S, grace_period_s: int = GRACE_PERIOD_S
               ) -> "OptimisationStudy":
        config = load_study(config_path)
        search_space_from_study(config)  # strict parsing before anything is stored
        budget = budget_from_study(config, n_trials)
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
        info = repository.study(name)
        path = Path(info.config_path)
        if not path.is_file():
            raise ConfigError(f"study {name!r} was launched from {path}, which this machine does not have "
                              f"(a worker needs the same study_configs)")
        config = load_study(path)
        if config_fingerprint(config) != info.config_hash:
            raise StorageError(f"study {name!r}: {path} (or a file it names) has changed since the study was "
                               f"launched; a worker must use the launch's configuration")
        stage = repository.stage(name, STAGE)
        budget = budget_from_study(config, (stage.payload.get("n_trials") if stage else None))
        return cls._open(config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create=False)

    @classmethod
    def _open(cls, config, name, url, repository, budget, heartbeat_interval_s, grace_period_s, create):
        storage = optuna_storage(url, heartbeat_interval_s, grace_period_s)
        space = search_space_from_study(config)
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
        """The Explore stage's worker; ``evaluator`` defaults to pipeline.scoring.Evaluator(config)."""
        if evaluator is None:
            from pipeline.scoring import Evaluator
            evaluator = Evaluator(self.config)
        return Explorer(self.optuna_study, self.space, self.budget, evaluator,
                        [s.manoeuvre.name for s in self.config.manoeuvres], self.worker)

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
__all__ = ["LATER_STAGES", "NOT_IMPLEMENTED", "OptimisationStudy", "config_fingerprint", "manoeuvre_names", "open_existing"]
