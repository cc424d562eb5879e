"""The optimisation service: persisted, resumable NES studies (see docs/optimisation.md; the rooms:
docs/architecture.md).

- ``OptimisationStudy``: a study in a storage (``launch`` / ``attach``), its
  Optuna study and stage progress; ``run`` runs every stage, resumable:
  explore, then surrogate (``AEARSurrogate``) → genetic search
  (``GeneticSearch``, NSGA-II) → verify (``Verifier``) → refine
  (``TrustRegion``), iterated, then confirm and export (Table 2 form).
- ``search``: the search's mathematics; ``runtime``: trials simulated in any
  number of processes; ``stages``: one module per stage and their registry;
  ``results``: the table, queries and the report of a stored study.
- ``SearchSpace``, ``Budget``, ``StageSettings``: the [search], [budget], [stages] settings.

Names are imported on first use, so that ``pipeline.config`` can register
this package's settings without loading Optuna or scikit-learn.
"""

import importlib

_EXPORTS = {
    "AEARSurrogate": "search.surrogate",
    "cross_validate": "search.surrogate",
    "Budget": "settings",
    "StageSettings": "settings",
    "CONSTRAINT_KEY": "search.space",
    "ParameterRange": "search.space",
    "SearchSpace": "search.space",
    "compromise": "search.ranking",
    "GeneticSearch": "search.genetic",
    "TrustRegion": "search.trust_region",
    "IndexedSampler": "search.samplers",
    "make_sampler": "search.samplers",
    "ExploreCounts": "runtime.counts",
    "ExploreError": "runtime.explorer",
    "ExploreResult": "runtime.explorer",
    "Explorer": "runtime.explorer",
    "count_trials": "runtime.counts",
    "worker_id": "runtime.explorer",
    "Verifier": "runtime.verifier",
    "StageName": "names",
    "TrialAttr": "names",
    "OptimisationStudy": "study",
    "Reporter": "stages.base",
    "config_fingerprint": "fingerprint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__():
    return __all__
