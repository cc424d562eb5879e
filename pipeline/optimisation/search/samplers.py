"""Samplers of the exploration stage, safe for any number of workers sharing a study.

``IndexedSampler`` gives the n-th new design of the exploration the n-th
point of a fixed sequence (scrambled Sobol for "qmc", a counter-based random
stream for "random"), seeded by the study's [budget] seed.  On the fast path
(``TrialBatches.create``) n is the trial's number less the retry copies
numbered before it — assigned under the study's lock, so two workers can never
get the same point, a relaunch continues the sequence, and workers that died
do not shift it; on Optuna's own path (TPE, storages without SQL) n is the
trial number.  (Optuna's own
QMCSampler keeps its position in a study attribute that it reads and
rewrites without a transaction, so concurrent workers can draw the same
point, and it samples the first trial at random; hence this sampler.)

Each parameter takes its own coordinate of the point, mapped onto the
distribution the trial asks for (log or linear), so the dynamic Jn bounds of
SearchSpace are respected.  A trial retried after its worker died keeps its
parameters (Optuna's fixed parameters bypass the sampler).

"tpe" is Optuna's TPESampler with a constant liar (pending trials count as
bad) whose random state is a function of the study's seed and the trial's
number (``TrialSeededTPE``): trial n's proposal depends only on the seed, n
and the trials stored when it was asked, so one uninterrupted process
reproduces a TPE study bitwise, and workers (distinct trial numbers) do not
propose the same points.  A resume or several workers change which trials
were stored when a trial was asked, so a TPE study is reproducible only in
that one case (docs/reproducibility.md); "qmc" and "random" are in every case.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from functools import lru_cache

import numpy as np
from optuna.distributions import BaseDistribution, FloatDistribution
from optuna.samplers import BaseSampler, RandomSampler, TPESampler
from scipy.stats import qmc

from pipeline.optimisation.search.space import StandInTrial

BLOCK = 256  # Sobol points generated at a time (a power of 2 keeps scipy's balance)


class IndexedSampler(BaseSampler):
    """Design n gets point n of a seeded sequence over the named parameters (one coordinate each)."""

    def __init__(self, names, kind: str = "qmc", seed: int = 0):
        if kind not in ("qmc", "random"):
            raise ValueError(f"IndexedSampler kind must be 'qmc' or 'random', got {kind!r}")
        self.names = tuple(names)
        self.kind = kind
        self.seed = int(seed)
        self._fallback = RandomSampler(seed=seed)

    def point(self, number: int) -> np.ndarray:
        """The unit-cube point ``number`` (one coordinate per name, in [0, 1))."""
        if self.kind == "random":
            return np.random.default_rng([self.seed, int(number)]).random(len(self.names))
        block, offset = divmod(int(number), BLOCK)
        return _sobol_block(len(self.names), self.seed, block)[offset]

    def infer_relative_search_space(self, study, trial) -> dict[str, BaseDistribution]:
        return {}

    def sample_relative(self, study, trial, search_space) -> dict:
        return {}

    def sample_independent(self, study, trial, param_name: str, param_distribution: BaseDistribution):
        if param_name not in self.names or not isinstance(param_distribution, FloatDistribution):
            return self._fallback.sample_independent(study, trial, param_name, param_distribution)
        return self.value(
            trial.number, param_name, param_distribution.low, param_distribution.high, param_distribution.log
        )

    def value(self, number: int, name: str, low: float, high: float, log: bool) -> float:
        """Parameter ``name`` of point ``number`` mapped onto [low, high] (log or linear)."""
        u = float(self.point(number)[self.names.index(name)])
        if log:
            value = math.exp(math.log(low) + u * (math.log(high) - math.log(low)))
        else:
            value = low + u * (high - low)
        return min(max(value, low), high)


def point_trial(sampler: IndexedSampler, number: int) -> StandInTrial:
    """A stand-in trial answering from point ``number`` of ``sampler``: ``space.suggest(point_trial(sampler,
    n))`` gives exactly the parameters the exploration's n-th new design gets from that sampler, without a
    storage (``nes sweep`` and the Explore stage's batched trials use it)."""
    return StandInTrial(lambda name, low, high, log: sampler.value(number, name, low, high, log))


@lru_cache(maxsize=64)
def _sobol_block(dimension: int, seed: int, block: int) -> np.ndarray:
    engine = qmc.Sobol(dimension, scramble=True, seed=seed)
    if block:
        engine.fast_forward(block * BLOCK)
    points = engine.random(BLOCK)
    points.setflags(write=False)
    return points


class TrialSeededTPE(BaseSampler):
    """Optuna's TPESampler, with a random state seeded by (seed, trial number) for each trial.

    Each trial gets a TPESampler of its own (its options otherwise the same), so no process's history of draws
    enters a proposal.  Independent TPE: the Jn bounds vary from trial to trial (see SearchSpace).
    """

    KEPT = 4096  # trials whose sampler is kept between ask and tell

    def __init__(self, seed: int = 0):
        self.seed = int(seed)
        self._samplers: OrderedDict[int, TPESampler] = OrderedDict()

    def _sampler(self, trial) -> TPESampler:
        sampler = self._samplers.get(trial.number)
        if sampler is None:
            seed = int(np.random.SeedSequence([self.seed, int(trial.number)]).generate_state(1)[0])
            sampler = TPESampler(seed=seed, constant_liar=True, multivariate=False, n_startup_trials=20)
            self._samplers[trial.number] = sampler
            while len(self._samplers) > self.KEPT:
                self._samplers.popitem(last=False)
        return sampler

    def infer_relative_search_space(self, study, trial):
        return self._sampler(trial).infer_relative_search_space(study, trial)

    def sample_relative(self, study, trial, search_space):
        return self._sampler(trial).sample_relative(study, trial, search_space)

    def sample_independent(self, study, trial, param_name, param_distribution):
        return self._sampler(trial).sample_independent(study, trial, param_name, param_distribution)

    def before_trial(self, study, trial) -> None:
        self._sampler(trial).before_trial(study, trial)

    def after_trial(self, study, trial, state, values) -> None:
        self._sampler(trial).after_trial(study, trial, state, values)
        self._samplers.pop(trial.number, None)


def make_sampler(kind: str, names, seed: int) -> BaseSampler:
    """The exploration sampler a [budget] sampler names, seeded by the study's [budget] seed."""
    if kind in ("qmc", "random"):
        return IndexedSampler(names, kind, seed)
    if kind == "tpe":
        return TrialSeededTPE(seed)
    raise ValueError(f"unknown sampler {kind!r} (expected 'qmc', 'random' or 'tpe')")


__all__ = ["IndexedSampler", "TrialSeededTPE", "make_sampler", "point_trial"]
