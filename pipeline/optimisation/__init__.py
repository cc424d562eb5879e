"""The optimisation service: persisted, resumable NES studies (see README "Optimisation studies").

- ``OptimisationStudy``: a study in a storage (``launch`` / ``attach``), its
  Optuna exploration study and stage progress.
- ``Explorer``: the Explore stage (batches of trials through one evaluator call).
- ``SearchSpace``/``Budget`` ([search], [budget]), ``DesignSpace``, ``IndexedSampler``.
- ``trials_frame``, ``TrialFilter``: the trials as a DataFrame, filtered safely.

Surrogate, genetic search, verification and export are later stages.
"""

from pipeline.optimisation.explore import ExploreCounts, ExploreError, Explorer, ExploreResult, count_trials, worker_id
from pipeline.optimisation.samplers import IndexedSampler, make_sampler
from pipeline.optimisation.service import NOT_IMPLEMENTED, OptimisationStudy, config_fingerprint
from pipeline.optimisation.settings import (Budget, ParameterRange, SearchSpace, budget_from_study,
                                            search_space_from_study)
from pipeline.optimisation.space import CONSTRAINT_KEY, DesignSpace

__all__ = ["Budget", "CONSTRAINT_KEY", "DesignSpace", "ExploreCounts", "ExploreError", "ExploreResult", "Explorer",
           "IndexedSampler", "NOT_IMPLEMENTED", "OptimisationStudy", "ParameterRange", "SearchSpace",
           "budget_from_study", "config_fingerprint", "count_trials", "make_sampler", "search_space_from_study",
           "worker_id"]
