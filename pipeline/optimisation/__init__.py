"""The optimisation service: persisted, resumable NES studies (see docs/optimisation.md).

- ``OptimisationStudy``: a study in a storage (``launch`` / ``attach``), its
  Optuna study and stage progress; ``run`` runs every stage, resumable:
  explore, then surrogate (``AEARSurrogate``) → genetic search
  (``GeneticSearch``, NSGA-II) → verify (``Verifier``) → refine
  (``TrustRegion``), iterated, then export (Table 2 form).
- ``Explorer``: the Explore stage (batches of trials through one objective call).
- ``SearchSpace``, ``Budget``, ``Stages``: the [search], [budget], [stages] settings.
- ``IndexedSampler``: the exploration's sampler, safe for many workers.

Names are imported on first use, so that ``pipeline.config`` can register
this package's settings without loading Optuna or scikit-learn.
"""

import importlib

_EXPORTS = {
    "AEARSurrogate": "surrogate", "cross_validate": "surrogate",
    "Budget": "settings", "Stages": "settings",
    "CONSTRAINT_KEY": "space", "ParameterRange": "space", "SearchSpace": "space",
    "ExploreCounts": "explore", "ExploreError": "explore", "ExploreResult": "explore", "Explorer": "explore",
    "count_trials": "explore", "worker_id": "explore",
    "GeneticSearch": "genetic", "compromise": "genetic",
    "IndexedSampler": "samplers", "make_sampler": "samplers",
    "OptimisationStudy": "service", "Reporter": "service",
    "config_fingerprint": "fingerprint",
    "TrustRegion": "refine",
    "Verifier": "verify",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__():
    return __all__
