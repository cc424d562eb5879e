"""The Refine stage: trust-region steps around the best simulated design, ranked by a local model.

The genetic search takes the global surrogate where it is most optimistic,
at the edges of the search space where its training points are sparse (the
best designs sit on the kn and cn bounds), and the simulated AEAR is rugged
at scales the MLP does not resolve.  Each step of this stage simulates
designs close to the best simulated one instead (``TrustRegion.propose``):

1. the region: a box of half-width ``radius`` around the centre in the
   normalised space (``SearchSpace.to_unit``: each parameter's range as
   [0, 1], log10 for kn and cn), clipped to the search bounds, so that
   designs on a bound are proposed too;
2. a pool of ``POOL_SIZE`` scrambled Sobol points in it (seeded by the
   [stages] seed, the iteration and the step), those within the inertia
   limit kept;
3. a local model: a Gaussian process per manoeuvre (Matérn 5/2 with one
   length scale per parameter, plus white noise for the ruggedness), fitted
   on the ``trust_neighbours`` simulated designs nearest the centre;
4. the pool points with the highest upper confidence bound, the local
   model's mean plus ``EXPLORATION`` standard deviations (the compromise of
   those for several manoeuvres), at least ``SEPARATION`` × radius apart
   from each other and from every simulated design.  The AEAR is so rugged
   at these scales that ranking by the mean alone did worse than picking at
   random (docs/benchmarks.md, "The study against brute force and plain TPE",
   compares the three).

Each step is centred on the best simulated design then.  ``next_radius``:
kept after a step that improved the best simulated score by at least
``min_improvement`` (relative), halved otherwise; once it is below
``trust_min_radius`` the region has converged and the next step starts again
from ``trust_radius`` (the rugged AEAR rewards a fresh look around the best
design more than ever finer steps).  An iteration refines for
``refine_steps`` steps; the next one starts from ``trust_radius`` around the
best design then (its genetic search may have found another).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.stats import qmc
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from pipeline.optimisation.search.genetic import Candidate
from pipeline.optimisation.search.ranking import compromise, relative_improvement
from pipeline.optimisation.search.space import SearchSpace
from pipeline.optimisation.search.surrogate import one_blas_thread
from pipeline.optimisation.settings import StageSettings

POOL_SIZE = 1024  # Sobol points per step the local model ranks
SEPARATION = 0.1  # proposals are this fraction of the radius apart (max-norm in the normalised space)
SHRINK = 0.5  # radius factor after a step that did not improve
EXPLORATION = 2.0  # standard deviations of the local model added to its mean to rank the pool


def improved(before: float, after: float, min_improvement: float) -> bool:
    """The best score rose, by at least ``min_improvement`` (relative)."""
    gain = relative_improvement(before, after)
    return bool(after > before and gain >= min_improvement)


def next_radius(radius: float, success: bool) -> float:
    return radius if success else radius * SHRINK


def local_model(U: np.ndarray, y: np.ndarray) -> GaussianProcessRegressor:
    """A Gaussian process of one output on points U of the normalised space (deterministic: no restarts)."""
    kernel = ConstantKernel(1.0, (1e-2, 1e2)) * Matern(np.full(U.shape[1], 0.2), (1e-3, 1e2), nu=2.5) + WhiteKernel(
        0.1, (1e-6, 1.0)
    )
    with warnings.catch_warnings(), one_blas_thread():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=0).fit(U, y)


class TrustRegion:
    """Proposes a step's designs inside the trust region around a simulated design (module docstring)."""

    def __init__(self, space: SearchSpace, settings: StageSettings):
        self.space = space
        self.settings = settings

    def pool(self, centre: np.ndarray, radius: float, seed: Sequence[int]) -> np.ndarray:
        """Feasible Sobol points (designs, (n, d)) of the box of half-width ``radius`` around ``centre``
        (a design), clipped to the search bounds."""
        sobol = qmc.Sobol(len(self.space.names), scramble=True, seed=np.random.default_rng(list(seed)))
        c = self.space.to_unit(np.asarray(centre, dtype=float)[None])[0]
        X = self.space.from_unit(c + (2 * sobol.random(POOL_SIZE) - 1) * radius)
        return X[self.space.feasible(X)]

    def propose(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        centre: int,
        radius: float,
        simulated: np.ndarray,
        reference: Sequence[float],
        seed: Sequence[int],
    ) -> list[Candidate]:
        """Up to ``refine_candidates`` designs for one step.

        X (n, d), Y (n, M): the simulated designs with an AEAR per manoeuvre; centre: the row of X the region
        is centred on; simulated (k, d): every design simulated (failed ones too), never proposed again nor
        approached closer than the separation; reference: the compromise's best AEAR per manoeuvre.
        """
        s = self.settings
        P = self.pool(X[centre], radius, seed)
        if not len(P):
            return []
        U = self.space.to_unit(X)
        near = np.argsort(np.max(np.abs(U - U[centre]), axis=1), kind="stable")[: s.trust_neighbours]
        models = [local_model(U[near], Y[near, m]) for m in range(Y.shape[1])]
        Up = self.space.to_unit(P)
        with one_blas_thread():
            fits = [model.predict(Up, return_std=True) for model in models]
        predicted = np.column_stack([mean for mean, _std in fits])
        score = compromise(
            predicted + EXPLORATION * np.column_stack([std for _mean, std in fits]), np.asarray(reference, dtype=float)
        )
        taken = self.space.to_unit(np.asarray(simulated, dtype=float).reshape(-1, len(self.space.names)))
        separation = SEPARATION * radius
        chosen: list[int] = []
        for i in np.argsort(-score, kind="stable"):
            if len(taken) and np.min(np.max(np.abs(taken - Up[i]), axis=1)) < separation:
                continue
            chosen.append(int(i))
            taken = np.vstack([taken, Up[i]])
            if len(chosen) >= s.refine_candidates:
                break
        return [
            Candidate({n: float(v) for n, v in zip(self.space.names, P[i])}, predicted[i].tolist(), float(score[i]))
            for i in chosen
        ]


__all__ = ["EXPLORATION", "POOL_SIZE", "SEPARATION", "SHRINK", "TrustRegion", "improved", "local_model", "next_radius"]
