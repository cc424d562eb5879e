"""Designs from Optuna trials: the paper's parameters, with the total-inertia limit built in.

``DesignSpace.suggest(trial)`` suggests, per NES i, kn_i and cn_i (log
scale) and Jn_i_percent with its upper bound lowered so that the NESs'
total can never exceed the limit: Jn_i ≤ L − Σ_{j<i} Jn_j − Σ_{j>i} lo_j.
Any sampler therefore stays feasible; the constraint Σ Jn − L ≤ 0 is also
recorded on the trial (``trial.set_constraint``) for the constrained
samplers of the later stages (NSGA-II).

``to_unit``/``from_unit`` map designs to the normalised space the later
stages measure distances in (each parameter's range as [0, 1], on the log
scale for kn and cn): the genetic search's candidate separation and the
trust region of the Refine stage.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from pipeline.model.nes import Design
from pipeline.optimisation.settings import SearchSpace, parameter_name

CONSTRAINT_KEY = "inertia"  # Optuna constraint: Σ Jn_percent − limit (feasible ≤ 0)


class DesignSpace:
    """Suggests NES designs in a SearchSpace and rebuilds them from trial parameters."""

    def __init__(self, space: SearchSpace):
        self.space = space

    def jn_high(self, i: int, previous_total: float) -> float:
        """Upper bound of Jn_i given the Jn of the NESs before it (all % of J3)."""
        later_lows = sum(self.space.parameter(parameter_name("Jn", j)).low for j in range(i + 1, self.space.n_nes + 1))
        return min(self.space.parameter(parameter_name("Jn", i)).high,
                   self.space.inertia_limit_percent - previous_total - later_lows)

    def suggest(self, trial) -> dict[str, float]:
        """Suggest every parameter on an Optuna trial; returns the parameters (Optuna names)."""
        params: dict[str, float] = {}
        total = 0.0
        for i in range(1, self.space.n_nes + 1):
            for symbol in ("kn", "Jn", "cn"):
                p = self.space.parameter(parameter_name(symbol, i))
                high = self.jn_high(i, total) if symbol == "Jn" else p.high
                params[p.name] = trial.suggest_float(p.name, p.low, max(high, p.low), log=p.log)
            total += params[parameter_name("Jn", i)]
        return params

    def design(self, params: Mapping[str, float], name: str = "design") -> Design:
        n = range(1, self.space.n_nes + 1)
        return Design.from_arrays([params[parameter_name("kn", i)] for i in n],
                                  [params[parameter_name("Jn", i)] for i in n],
                                  [params[parameter_name("cn", i)] for i in n], name)

    def constraint(self, params: Mapping[str, float]) -> float:
        """Σ Jn_percent − limit: feasible when ≤ 0."""
        total = sum(params[parameter_name("Jn", i)] for i in range(1, self.space.n_nes + 1))
        return total - self.space.inertia_limit_percent

    def _scale(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        log = np.array([p.log for p in self.space.parameters])
        low = np.array([np.log10(p.low) if p.log else p.low for p in self.space.parameters])
        high = np.array([np.log10(p.high) if p.log else p.high for p in self.space.parameters])
        return log, low, high

    def to_unit(self, X) -> np.ndarray:
        """Designs (n, d) in parameter order → the unit cube of the search ranges (log10 for kn and cn)."""
        log, low, high = self._scale()
        X = np.asarray(X, dtype=float)
        return (np.where(log, np.log10(np.where(log, X, 1.0)), X) - low) / (high - low)

    def from_unit(self, U) -> np.ndarray:
        """Points of the unit cube (clipped to it) → designs (n, d) in parameter order, inside the bounds."""
        log, low, high = self._scale()
        V = low + np.clip(np.asarray(U, dtype=float), 0.0, 1.0) * (high - low)
        return np.clip(np.where(log, 10.0 ** V, V), [p.low for p in self.space.parameters],
                       [p.high for p in self.space.parameters])

    def feasible(self, X) -> np.ndarray:
        """Mask of the designs (n, d) in parameter order within the total-inertia limit."""
        columns = [self.space.names.index(parameter_name("Jn", i)) for i in range(1, self.space.n_nes + 1)]
        return np.asarray(X, dtype=float)[:, columns].sum(axis=1) <= self.space.inertia_limit_percent


__all__ = ["CONSTRAINT_KEY", "DesignSpace"]
