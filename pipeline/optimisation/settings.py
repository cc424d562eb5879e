"""[search], [budget] and [stages]: the optimisation's sections of a study, validated strictly.

[search] gives, per NES i (the paper's symbols), ``kn{i} = [lo, hi]``
(N·m/rad³, sampled on a log scale), ``Jn{i}_percent = [lo, hi]`` (% of J3,
linear) and ``cn{i} = [lo, hi]`` (N·m·s/rad, log).  The total inertia limit is
[scoring] inertia_limit_percent (the paper's 15 %).

[budget] (may change between launches of a study: it is not part of the
study's fingerprint): ``n_trials`` (exploration trials), ``batch_size``
(designs per simulator call), ``sampler`` ("qmc", "random" or "tpe") and
``seed``.

[stages] (part of the fingerprint, like [search]): the surrogate → genetic
search → verify → refine loop after exploration, every key optional
(``Stages``).

The parsers are registered with ``pipeline.config``'s study loader.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, fields

from pipeline.optimisation.space import SYMBOLS, ParameterRange, SearchSpace, parameter_name
from pipeline.validation import (ConfigError, boolean, check_keys, number, pair, shown, table_of, text,
                                 whole_number)

SAMPLERS = ("qmc", "random", "tpe")
MAX_LAYERS, MAX_NEURONS = 32, 100_000  # [stages] hidden_layers: beyond them the MLP cannot be held in memory
_KEY = re.compile(r"^(kn|Jn|cn)([0-9]{1,6})(_percent)?$")


@dataclass(frozen=True)
class Budget:
    n_trials: int = 4096
    batch_size: int = 64
    sampler: str = "qmc"
    seed: int = 0

    def with_trials(self, n_trials: int | None) -> "Budget":
        """This budget with another exploration size (``--n-trials``); None keeps it."""
        if n_trials is None:
            return self
        if n_trials < 1:
            raise ConfigError(f"--n-trials must be a positive whole number, got {n_trials}")
        return dataclasses.replace(self, n_trials=int(n_trials))


@dataclass(frozen=True)
class Stages:
    """[stages]: surrogate (MLP), genetic search (NSGA-II on it), verification, trust-region refinement, and the
    loop's stopping rule."""

    hidden_layers: tuple[int, ...] = (64, 64)   # MLP hidden layer sizes
    cv_folds: int = 5                           # K-fold cross-validation of the surrogate
    committee: bool = True                      # the surrogate: the mean of its cv_folds networks (false: one refit)
    surrogate_min_r2: float = 0.8               # quality bar on the cross-validated R²
    extra_exploration_trials: int = 256         # explored more when the surrogate is below the bar
    max_extensions: int = 2                     # ... at most this many times per study, then reported
    population_size: int = 64                   # NSGA-II population
    generations: int = 40                       # NSGA-II generations per iteration
    n_candidates: int = 16                      # GA candidates simulated per iteration (verify)
    refine_steps: int = 8                       # trust-region steps per iteration after verify (0: none)
    refine_candidates: int = 16                 # designs simulated per trust-region step
    trust_radius: float = 0.1                   # the region's first half-width (fraction of each normalised range)
    trust_min_radius: float = 0.01              # below it, the region starts again from trust_radius
    trust_neighbours: int = 128                 # simulated designs nearest the centre the local model is fitted on
    max_iterations: int = 4                     # surrogate → GA → verify → refine iterations at most
    min_improvement: float = 0.005              # stop when an iteration improves the simulated best less (relative)
    seed: int = 0


_STAGE_INTS = {"cv_folds": 2, "extra_exploration_trials": 1, "max_extensions": 0, "population_size": 4,
               "generations": 1, "n_candidates": 1, "max_iterations": 1, "seed": 0, "refine_steps": 0,
               "refine_candidates": 1, "trust_neighbours": 8}
#: float keys: (low, high, low excluded)
_STAGE_FLOATS = {"surrogate_min_r2": (-math.inf, 1.0, False), "min_improvement": (0.0, math.inf, False),
                 "trust_radius": (0.0, 1.0, True), "trust_min_radius": (0.0, 1.0, True)}


def stages_from_table(table, where: str) -> Stages:
    """[stages] (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(Stages)], where)
    values: dict = {key: whole_number(table, key, where, minimum) for key, minimum in _STAGE_INTS.items()
                    if key in table}
    for key, (low, high, open_low) in _STAGE_FLOATS.items():
        if key in table:
            value = number(table, key, where)
            if not (low < value <= high if open_low else low <= value <= high):
                interval = f"{'(' if open_low else '['}{low:g}, {high:g}]"
                raise ConfigError(f"{where}: key {key!r} must be in {interval}, got {shown(table[key])}")
            values[key] = value
    if "committee" in table:
        values["committee"] = boolean(table, "committee", where)
    radius = values.get("trust_radius", Stages.trust_radius)
    if values.get("trust_min_radius", Stages.trust_min_radius) > radius:
        raise ConfigError(f"{where}: key 'trust_min_radius' must not exceed trust_radius ({radius:g})")
    if "hidden_layers" in table:
        layers = table["hidden_layers"]
        if (not isinstance(layers, list) or not 1 <= len(layers) <= MAX_LAYERS
                or not all(isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_NEURONS
                           for n in layers)):
            raise ConfigError(f"{where}: key 'hidden_layers' must be a list of 1 to {MAX_LAYERS} whole numbers "
                              f"from 1 to {MAX_NEURONS} (neurons per hidden layer), got {shown(layers)}")
        values["hidden_layers"] = tuple(layers)
    return Stages(**values)


def search_from_table(table, where: str, inertia_limit_percent: float) -> SearchSpace:
    """[search]: kn<i>, Jn<i>_percent, cn<i> = [lo, hi] for every NES i, validated strictly."""
    table = table_of(table, where)
    indices: set[int] = set()
    for key in table:
        match = _KEY.match(key)
        if not match or (match[1] == "Jn") != bool(match[3]) or int(match[2]) < 1:
            raise ConfigError(f"{where}: unknown key {key!r} (expected kn<i>, Jn<i>_percent, cn<i>)")
        indices.add(int(match[2]))
    if not indices:
        raise ConfigError(f"{where}: no parameter given (expected kn1, Jn1_percent, cn1, ...)")
    n_nes = max(indices)
    if 3 * n_nes > len(table):  # some NES below n_nes lacks a parameter: name the first (kn99999999 included)
        missing = next(name for i in range(1, n_nes + 1) for name in (parameter_name(s, i) for s in SYMBOLS)
                       if name not in table)
        raise ConfigError(f"{where}: missing key {missing!r}")
    required = [parameter_name(s, i) for i in range(1, n_nes + 1) for s in SYMBOLS]
    check_keys(table, required, where, required)
    parameters = []
    for name in required:
        unit, log = SYMBOLS[_KEY.match(name)[1]]
        low, high = pair(table, name, where, f"in {unit}")
        if not 0 < low < high:
            raise ConfigError(f"{where}: key {name!r} must be [lo, hi] with 0 < lo < hi ({unit}), "
                              f"got {shown(table[name])}")
        parameters.append(ParameterRange(name, low, high, log, unit))
    space = SearchSpace(n_nes, tuple(parameters), inertia_limit_percent)
    lows = sum(space.parameter(parameter_name("Jn", i)).low for i in range(1, n_nes + 1))
    if lows >= inertia_limit_percent:
        raise ConfigError(f"{where}: the lower bounds of Jn<i>_percent sum to {lows:g} %, not below the "
                          f"inertia limit ({inertia_limit_percent:g} % of J3, [scoring] inertia_limit_percent)")
    return space


def budget_from_table(table, where: str) -> Budget:
    """[budget] (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(Budget)], where)
    values: dict = {key: whole_number(table, key, where, 0 if key == "seed" else 1)
                    for key in ("n_trials", "batch_size", "seed") if key in table}
    if "sampler" in table:
        values["sampler"] = text(table, "sampler", where, SAMPLERS)
    return Budget(**values)


__all__ = ["Budget", "SAMPLERS", "Stages", "budget_from_table", "search_from_table", "stages_from_table"]
