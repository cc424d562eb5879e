"""The Genetic stage: NSGA-II on the surrogate under the inertia constraint, as CAMEO's GA does.

An in-memory Optuna study ``f"{name}:genetic:{iteration}"`` with an
``NSGAIISampler``; each trial records the constraint Σ Jn − L
(``trial.set_constraint``, Optuna 5's replacement of the deprecated
``constraints_func``), so selection uses Deb's constrained domination: a
feasible point beats every infeasible one.  Unlike the exploration, each
Jn_i is searched on its fixed [lo, hi] and the limit Σ Jn − L ≤ 0 is a real
constraint, so crossover and mutation act on all parameters.  A generation
is asked at once, predicted with ONE surrogate call and told.  The first
generation holds the best simulated designs (``seeds``) besides random ones.

Candidates: the distinct feasible points, best first by the study's score
(the AEAR; for several manoeuvres the non-dominated front, ranked by the
compromise of ``compromise``), excluding points already simulated.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import optuna
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.trial import TrialState

from pipeline.optimisation.search.ranking import compromise, non_dominated
from pipeline.optimisation.search.space import CONSTRAINT_KEY, SearchSpace
from pipeline.optimisation.settings import StageSettings

MIN_SEPARATION = 0.01  # candidates differ by at least this in some parameter (fraction of its range)


@dataclass
class Candidate:
    params: dict[str, float]
    predicted: list[float]  # the surrogate's objective value per manoeuvre
    score: float  # compromise of the prediction


@dataclass
class GeneticResult:
    candidates: list[Candidate]
    n_evaluated: int
    n_feasible: int
    front_size: int


class GeneticSearch:
    """NSGA-II over a SearchSpace, objective = ``predict(X (n, d)) -> (n, M)`` (a surrogate)."""

    def __init__(
        self,
        space: SearchSpace,
        predict: Callable[[np.ndarray], np.ndarray],
        n_objectives: int,
        settings: StageSettings,
        name: str = "genetic",
        reference: Sequence[float] | None = None,
    ):
        self.space = space
        self.predict = predict
        self.n_objectives = n_objectives
        self.settings = settings
        self.name = name
        self.reference = np.asarray(reference if reference is not None else np.ones(n_objectives), dtype=float)
        self.distributions: dict[str, BaseDistribution] = {
            p.name: FloatDistribution(p.low, p.high, log=p.log) for p in space.parameters
        }

    def run(
        self,
        seeds: Sequence[dict] = (),
        exclude: Sequence[Sequence[float]] = (),
        progress: Callable[[int, int], None] | None = None,
        seed: int | None = None,
    ) -> GeneticResult:
        s = self.settings
        seed = s.seed if seed is None else seed
        sampler = optuna.samplers.NSGAIISampler(population_size=s.population_size, seed=seed)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study = optuna.create_study(
                study_name=self.name, sampler=sampler, directions=["maximize"] * self.n_objectives
            )
        for params in list(seeds)[: s.population_size]:
            study.enqueue_trial({k: params[k] for k in self.space.names}, skip_if_exists=True)
        names = self.space.names
        all_x, all_y = [], []
        for generation in range(s.generations):
            trials = [study.ask(self.distributions) for _ in range(s.population_size)]
            X = np.array([[t.params[n] for n in names] for t in trials])
            Y = np.asarray(self.predict(X), dtype=float).reshape(len(X), -1)
            for trial, y in zip(trials, Y):
                trial.set_constraint(CONSTRAINT_KEY, self.space.constraint(trial.params))
                if np.all(np.isfinite(y)):
                    study.tell(trial, y.tolist() if self.n_objectives > 1 else float(y[0]))
                else:
                    study.tell(trial, state=TrialState.FAIL)
            all_x.append(X)
            all_y.append(Y)
            if progress:
                progress(generation + 1, s.generations)
        X, Y = np.concatenate(all_x), np.concatenate(all_y)
        return self._candidates(X, Y, exclude)

    def _candidates(self, X: np.ndarray, Y: np.ndarray, exclude) -> GeneticResult:
        names = self.space.names
        feasible = self.space.feasible(X) & np.all(np.isfinite(Y), axis=1)
        X, Y = X[feasible], Y[feasible]
        X, unique = np.unique(X, axis=0, return_index=True)
        Y = Y[unique]
        score = compromise(Y, self.reference)
        front = non_dominated(Y) if self.n_objectives > 1 else np.zeros(len(Y), dtype=bool)
        # the front first (several manoeuvres), then by the compromise score
        order = np.lexsort((-score, ~front))
        excluded = {tuple(np.round(e, 12)) for e in exclude}
        unit = self.space.to_unit(X)
        chosen: list[int] = []
        candidates = []
        for i in order:
            if tuple(np.round(X[i], 12)) in excluded:
                continue
            if chosen and np.min(np.max(np.abs(unit[chosen] - unit[i]), axis=1)) < MIN_SEPARATION:
                continue  # a near-copy of a better candidate (e.g. differing only in an inert parameter)
            chosen.append(i)
            candidates.append(Candidate({n: float(v) for n, v in zip(names, X[i])}, Y[i].tolist(), float(score[i])))
            if len(candidates) >= self.settings.n_candidates:
                break
        return GeneticResult(candidates, int(feasible.size), int(feasible.sum()), int(front.sum()))


__all__ = ["Candidate", "GeneticResult", "GeneticSearch"]
