"""The seam between the study and its stages: what a stage may ask of the study (``StudyContext``), what the
stages of one iteration hand each other (``IterationState``), what they tell the caller (``Reporter``), and the
``Stage`` base class with the resume logic every stage shares.

A stage records its progress with its iteration (``StudyRepository.set_stage``): a stage recorded "done" is
never run again — ``Stage.run`` restores its results from the record instead (``resume``); otherwise it does
(or goes on with) its work (``execute``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np
import optuna

from pipeline.config import Study
from pipeline.objectives import Objective
from pipeline.optimisation.names import StageName
from pipeline.optimisation.runtime.counts import ExploreCounts
from pipeline.optimisation.runtime.explorer import Explorer, ExploreResult
from pipeline.optimisation.search.genetic import Candidate
from pipeline.optimisation.search.space import SearchSpace
from pipeline.optimisation.search.surrogate import AEARSurrogate
from pipeline.optimisation.settings import Budget, StageSettings
from storage import StageInfo, StudyRepository, is_done


class Reporter:
    """What a stage run tells its caller: per-stage progress and notes (the CLI draws tqdm bars)."""

    def explore(self, counts: ExploreCounts, total: int) -> None:
        pass

    def step(self, stage: str, iteration: int, done: int, total: int) -> None:
        pass

    def note(self, text: str) -> None:
        pass


class StudyContext(Protocol):
    """What a stage may ask of its study (``OptimisationStudy`` is one)."""

    name: str
    config: Study
    space: SearchSpace
    stage_settings: StageSettings
    budget: Budget
    manoeuvres: list[str]
    repository: StudyRepository
    optuna_study: optuna.Study
    worker: str
    environment_hash: str

    def training_data(self, raced: bool = False) -> tuple[np.ndarray, np.ndarray, list[optuna.trial.FrozenTrial]]: ...

    def member_weights(self, trials: list[optuna.trial.FrozenTrial]) -> np.ndarray: ...

    def best_score(self, trials: list[optuna.trial.FrozenTrial]) -> float: ...

    def best_split(self, numbers: set[int]) -> tuple[float, float]: ...

    def stop_rule(self, iteration: int, before: float, after: float) -> tuple[bool, str, float]: ...

    def explore_target(self) -> int: ...

    def explorer(self, evaluator=None, first_batch: int | None = None) -> Explorer: ...

    def explore(
        self,
        evaluator=None,
        progress=None,
        wait_for_others: bool = True,
        n_trials: int | None = None,
        first_batch: int | None = None,
    ) -> ExploreResult: ...

    def environments(self) -> dict: ...


@dataclass
class IterationState:
    """What the stages of one iteration (or the final ones) hand each other."""

    last: StageName | None = None  # the stage that ends the iteration and decides the stop
    model: AEARSurrogate | None = None  # surrogate → genetic
    candidates: list[Candidate] = field(default_factory=list)  # genetic → verify
    best_before: float = -np.inf  # the best score before the iteration's verify (verify → refine)
    stop: bool = False  # the loop ends after this iteration
    reason: str = ""
    confirmed: list[dict] | None = None  # confirm → export: the re-scored candidates
    table: dict | None = None  # export: the optimum table


class Stage(ABC):
    """One stage of a study: ``run`` resumes it from its record when it is done, else executes it."""

    name: ClassVar[StageName]

    def enabled(self, study: StudyContext) -> bool:
        """Whether the study's settings ask for this stage."""
        return True

    def finished(self, study: StudyContext, record: StageInfo | None) -> bool:
        """Whether the record says the stage's work is done (then it is resumed, not executed)."""
        return is_done(record)

    def resume(self, study: StudyContext, record: StageInfo, state: IterationState) -> None:  # noqa: B027
        """Put the recorded results of a finished stage into ``state`` (none by default)."""

    @abstractmethod
    def execute(
        self,
        study: StudyContext,
        iteration: int | None,
        record: StageInfo | None,
        state: IterationState,
        objective: Objective,
        reporter: Reporter,
    ) -> None:
        """Do (or go on with, from ``record``) the stage's work, record it, and put its results into ``state``."""

    def run(
        self,
        study: StudyContext,
        iteration: int | None,
        state: IterationState,
        objective: Objective,
        reporter: Reporter,
    ) -> None:
        record = study.repository.stage(study.name, self.name, iteration)
        if self.finished(study, record):
            assert record is not None
            self.resume(study, record, state)
        else:
            self.execute(study, iteration, record, state, objective, reporter)


def candidates_of(records: list[dict]) -> list[Candidate]:
    """Candidates as a stage's record holds them."""
    return [Candidate(c["params"], c["predicted"], c["score"]) for c in records]


def records_of(candidates: list[Candidate]) -> list[dict]:
    return [{"params": c.params, "predicted": c.predicted, "score": c.score} for c in candidates]


__all__ = ["IterationState", "Reporter", "Stage", "StudyContext", "candidates_of", "records_of"]
