"""[budget] and [stages]: the optimisation's settings sections of a study, validated strictly ([search] is
``pipeline.optimisation.search.space``).

[budget] (may change between launches of a study: it is not part of the
study's fingerprint): ``n_trials`` (exploration trials), ``batch_size``
(designs per simulator call), ``sampler`` ("qmc", "random" or "tpe") and
``seed``.

[stages] (part of the fingerprint, like [search]): the surrogate → genetic
search → verify → refine loop after exploration, every key optional
(``StageSettings``).

The parsers are registered with ``pipeline.config``'s study loader.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

from pipeline.validation import ConfigError, boolean, check_keys, number, shown, table_of, text, whole_number

SAMPLERS = ("qmc", "random", "tpe")
MAX_LAYERS, MAX_NEURONS = 32, 100_000  # [stages] hidden_layers: beyond them the MLP cannot be held in memory


@dataclass(frozen=True)
class Budget:
    n_trials: int = 4096
    batch_size: int = 64
    sampler: str = "qmc"
    seed: int = 0

    def with_trials(self, n_trials: int | None) -> Budget:
        """This budget with another exploration size (``--n-trials``); None keeps it."""
        if n_trials is None:
            return self
        if n_trials < 1:
            raise ConfigError(f"--n-trials must be a positive whole number, got {n_trials}")
        return dataclasses.replace(self, n_trials=int(n_trials))


@dataclass(frozen=True)
class StageSettings:
    """[stages]: surrogate (MLP), genetic search (NSGA-II on it), verification, trust-region refinement, and the
    loop's stopping rule."""

    hidden_layers: tuple[int, ...] = (64, 64)  # MLP hidden layer sizes
    cv_folds: int = 5  # K-fold cross-validation of the surrogate
    committee: bool = True  # the surrogate: the mean of its cv_folds networks (false: one refit)
    surrogate_min_r2: float = 0.8  # quality bar on the cross-validated R²
    extra_exploration_trials: int = 256  # explored more when the surrogate is below the bar
    max_extensions: int = 2  # ... at most this many times per study, then reported
    population_size: int = 64  # NSGA-II population
    generations: int = 40  # NSGA-II generations per iteration
    n_candidates: int = 16  # GA candidates simulated per iteration (verify)
    refine_steps: int = 8  # trust-region steps per iteration after verify (0: none)
    refine_candidates: int = 16  # designs simulated per trust-region step
    trust_radius: float = 0.1  # the region's first half-width (fraction of each normalised range)
    trust_min_radius: float = 0.01  # below it, the region starts again from trust_radius
    trust_neighbours: int = 128  # simulated designs nearest the centre the local model is fitted on
    max_iterations: int = 4  # surrogate → GA → verify → refine iterations at most
    min_improvement: float = 0.005  # stop when an iteration improves the simulated best less (relative)
    seed: int = 0


_STAGE_INTS = {
    "cv_folds": 2,
    "extra_exploration_trials": 1,
    "max_extensions": 0,
    "population_size": 4,
    "generations": 1,
    "n_candidates": 1,
    "max_iterations": 1,
    "seed": 0,
    "refine_steps": 0,
    "refine_candidates": 1,
    "trust_neighbours": 8,
}
#: float keys: (low, high, low excluded)
_STAGE_FLOATS = {
    "surrogate_min_r2": (-math.inf, 1.0, False),
    "min_improvement": (0.0, math.inf, False),
    "trust_radius": (0.0, 1.0, True),
    "trust_min_radius": (0.0, 1.0, True),
}


def stages_from_table(table, where: str) -> StageSettings:
    """[stages] (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(StageSettings)], where)
    values: dict = {
        key: whole_number(table, key, where, minimum) for key, minimum in _STAGE_INTS.items() if key in table
    }
    for key, (low, high, open_low) in _STAGE_FLOATS.items():
        if key in table:
            value = number(table, key, where)
            if not (low < value <= high if open_low else low <= value <= high):
                interval = f"{'(' if open_low else '['}{low:g}, {high:g}]"
                raise ConfigError(f"{where}: key {key!r} must be in {interval}, got {shown(table[key])}")
            values[key] = value
    if "committee" in table:
        values["committee"] = boolean(table, "committee", where)
    radius = values.get("trust_radius", StageSettings.trust_radius)
    if values.get("trust_min_radius", StageSettings.trust_min_radius) > radius:
        raise ConfigError(f"{where}: key 'trust_min_radius' must not exceed trust_radius ({radius:g})")
    if "hidden_layers" in table:
        layers = table["hidden_layers"]
        if (
            not isinstance(layers, list)
            or not 1 <= len(layers) <= MAX_LAYERS
            or not all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_NEURONS for n in layers)
        ):
            raise ConfigError(
                f"{where}: key 'hidden_layers' must be a list of 1 to {MAX_LAYERS} whole numbers "
                f"from 1 to {MAX_NEURONS} (neurons per hidden layer), got {shown(layers)}"
            )
        values["hidden_layers"] = tuple(layers)
    return StageSettings(**values)


def budget_from_table(table, where: str) -> Budget:
    """[budget] (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(Budget)], where)
    values: dict = {
        key: whole_number(table, key, where, 0 if key == "seed" else 1)
        for key in ("n_trials", "batch_size", "seed")
        if key in table
    }
    if "sampler" in table:
        values["sampler"] = text(table, "sampler", where, SAMPLERS)
    return Budget(**values)


__all__ = ["SAMPLERS", "Budget", "StageSettings", "budget_from_table", "stages_from_table"]
