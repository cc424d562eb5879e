"""[solver]: the integrator's options (the solver owns them, as in PyBaMM)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from pipeline.validation import ConfigError, build, check_keys, number, table_of

MAX_DECIMATION = 10**6  # active-model steps per output sample: beyond it a run would never end


@dataclass(frozen=True)
class SolverSettings:
    """Integration step dt_s (s) of the active model, output rate fs_hz (Hz; the locked model is stepped at
    1/fs_hz, a whole multiple of dt_s), Adams order (predictor points, 1-16) and the NES travel limit (rad)
    beyond which a run is stopped and flagged."""

    dt_s: float = 1.0 / 6000.0
    fs_hz: float = 2000.0
    order: int = 12
    nes_travel_limit_rad: float = math.pi

    def __post_init__(self):
        if not (self.dt_s > 0 and self.fs_hz > 0):
            raise ValueError("dt_s and fs_hz must be positive")
        product = self.fs_hz * self.dt_s
        decimation = 1.0 / product if product > 0 else math.inf  # 0 when both are tiny
        if not decimation <= MAX_DECIMATION or abs(decimation - round(decimation)) > 1e-9 or round(decimation) < 1:
            raise ValueError(f"1/(fs_hz·dt_s) must be a whole number from 1 to {MAX_DECIMATION:,}, got {decimation:g}")
        if not self.nes_travel_limit_rad > 0:
            raise ValueError("nes_travel_limit_rad must be positive")
        if not (float(self.order).is_integer() and 1 <= self.order <= 16):
            raise ValueError(f"order must be a whole number from 1 to 16, got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))

    @property
    def decimation(self) -> int:
        """Active-model steps per output sample."""
        return int(round(1.0 / (self.fs_hz * self.dt_s)))


def solver_from_table(table, where: str) -> SolverSettings:
    """A [solver] table (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(SolverSettings)], where)
    values = {k: number(table, k, where) for k in table}
    if "order" in values and not values["order"].is_integer():
        raise ConfigError(f"{where}: key 'order' must be a whole number, got {table['order']!r}")
    return build(SolverSettings, where, **values)


__all__ = ["SolverSettings", "solver_from_table"]
