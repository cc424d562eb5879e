"""The optimisation service: persisted, resumable NES studies (see README "Optimisation studies").

- ``OptimisationStudy``: a study in a storage (``launch`` / ``attach``), its
  Optuna exploration study and stage progress.
- ``Explorer``: the Explore stage (batches of trials through one evaluator call).
- ``SearchSpace``/``Budget`` ([search], [budget]), ``DesignSpace``, ``IndexedSampler``.
- ``trials_frame``, ``TrialFilter``: the trials as a DataFrame, filtered safely.

- ``OptimisationStudy.run``: every stage, resumable: explore, then surrogate
  (``AEARSurrogate``) → genetic search (``GeneticSearch``, NSGA-II) → verify
  (``Verifier``) → refine (``TrustRegion``: trust-region steps around the
  best simulated design), iterated, then export (Table 2 form, ``export``).
"""

from pipeline.optimisation.explore import ExploreCounts, ExploreError, Explorer, ExploreResult, count_trials, worker_id
from pipeline.optimisation.samplers import IndexedSampler, make_sampler
from pipeline.optimisation.genetic import GeneticSearch, compromise
from pipeline.optimisation.service import OptimisationStudy, Reporter, config_fingerprint
from pipeline.optimisation.settings import (Budget, ParameterRange, SearchSpace, Stages, budget_from_study,
                                            search_space_from_study, stages_from_study)
from pipeline.optimisation.surrogate import AEARSurrogate, cross_validate
from pipeline.optimisation.verify import Verifier
from pipeline.optimisation.refine import TrustRegion
from pipeline.optimisation.space import CONSTRAINT_KEY, DesignSpace

__all__ = ["AEARSurrogate", "Budget", "CONSTRAINT_KEY", "DesignSpace", "ExploreCounts", "ExploreError",
           "ExploreResult", "Explorer", "GeneticSearch", "IndexedSampler", "OptimisationStudy", "ParameterRange",
           "Reporter", "SearchSpace", "Stages", "TrustRegion", "Verifier", "budget_from_study", "compromise",
           "config_fingerprint", "count_trials", "cross_validate", "make_sampler", "search_space_from_study",
           "stages_from_study", "worker_id"]
