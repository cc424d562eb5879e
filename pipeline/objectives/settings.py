"""[robustness]: the uncertainty a built NES meets, and the statistic a robust study optimises."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from pipeline.validation import ConfigError, boolean, build, check_keys, number, pair, table_of, text, whole_number

STATISTICS = ("mean", "quantile", "cvar")
#: Members of a raced design's first round: the fewest with which the one-sided signed-rank test can reach
#: p < 0.1 (all four differences negative: p = 1/16).
FIRST_ROUND = 4
#: Each round's members: the last one's times this (rounded up), the last round every member.
ROUND_GROWTH = 2


@dataclass(frozen=True)
class Robustness:
    """Members per design and their uncertainty (see docs/robustness.md).

    draws: perturbed members per design (0: the paper's nominal AEAR, no
    ensemble); kn_tolerance, cn_tolerance, Jn_tolerance: relative half-widths
    of uniform manufacturing tolerances on each NES's kn, cn and Jn;
    excitation_range: (lo, hi), a uniform factor on the excitation (every
    engine order's amplitude, or a measured record's oscillation θ1 − φ);
    statistic: "mean", "quantile" (the AEAR that a share 1 − quantile of
    built units reach) or "cvar" (the mean of the worst ``quantile`` share of
    the members); seed: scrambles the common random numbers; check_draws:
    members of the export's out-of-sample check, drawn with another seed;
    racing: a design's members are simulated in rounds (4, 8, 16, ... members)
    and a design that a paired test says is worse than the reference design is
    stopped after a round (``pipeline.objectives.racing``); racing_warmup:
    designs of the exploration simulated in full before racing starts (its
    reference is the member-wise median of the best 3 of them); racing_p: the p-value below which the
    test stops a design (the larger, the sooner designs stop, and the more
    often one as good as the reference is stopped).
    """

    draws: int = 0
    kn_tolerance: float = 0.05
    cn_tolerance: float = 0.05
    Jn_tolerance: float = 0.02
    excitation_range: tuple[float, float] = (0.8, 1.2)
    statistic: str = "mean"
    quantile: float = 0.1
    seed: int = 0
    confirm_candidates: int = 8
    confirm_draws: int = 64
    check_draws: int = 64
    racing: bool = True
    racing_warmup: int = 64
    racing_p: float = 0.1

    def __post_init__(self):
        for key in ("kn_tolerance", "cn_tolerance", "Jn_tolerance"):
            if not 0 <= getattr(self, key) < 1:
                raise ValueError(f"key {key!r} must lie in [0, 1) (a relative half-width), got {getattr(self, key)!r}")
        lo, hi = self.excitation_range
        if not 0 < lo <= hi:
            raise ValueError(f"key 'excitation_range' must be [lo, hi] with 0 < lo <= hi, got {[lo, hi]!r}")
        if self.statistic not in STATISTICS:
            raise ValueError(
                f"key 'statistic' must be one of {', '.join(map(repr, STATISTICS))}, got {self.statistic!r}"
            )
        if not 0 < self.quantile < 1:
            raise ValueError(f"key 'quantile' must lie in (0, 1), got {self.quantile!r}")
        if not 0 < self.racing_p < 1:
            raise ValueError(f"key 'racing_p' must lie in (0, 1), got {self.racing_p!r}")
        if self.draws and self.confirm_candidates and self.confirm_draws < self.draws:
            raise ValueError(f"key 'confirm_draws' ({self.confirm_draws}) must be at least 'draws' ({self.draws})")
        if self.draws and self.statistic != "mean" and self.quantile * self.draws < 1:
            raise ValueError(
                f"key 'quantile' ({self.quantile:g}) times 'draws' ({self.draws}) must be at least 1: "
                f"the {self.statistic} needs one member in its tail"
            )

    @property
    def enabled(self) -> bool:
        return self.draws > 0

    @property
    def races(self) -> bool:
        """Whether designs are raced: racing on, and members to race (``draws`` beyond the first round)."""
        return self.racing and self.draws > FIRST_ROUND

    def rounds(self, draws: int | None = None) -> tuple[int, ...]:
        """The member counts after which a raced design may be stopped: 4, 8, 16, ... up to ``draws`` (default:
        [robustness] draws), its last round always ``draws``."""
        draws = self.draws if draws is None else draws
        out, n = [], FIRST_ROUND
        while n < draws:
            out.append(n)
            n = max(n + 1, math.ceil(n * ROUND_GROWTH))
        return (*out, draws)

    @property
    def label(self) -> str:
        """The statistic as people say it: "mean AEAR", "P10 AEAR", "CVaR10 AEAR"."""
        share = f"{100 * self.quantile:g}"
        return {"mean": "mean AEAR", "quantile": f"P{share} AEAR", "cvar": f"CVaR{share} AEAR"}[self.statistic]


def robustness_from_table(table, where: str) -> Robustness:
    """A [robustness] table (every key optional), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(Robustness)], where)
    values: dict = {}
    for key in table:
        if key in ("draws", "seed", "confirm_candidates", "racing_warmup"):
            values[key] = whole_number(table, key, where, 0)
        elif key in ("check_draws", "confirm_draws"):
            values[key] = whole_number(table, key, where, 2)
        elif key == "racing":
            values[key] = boolean(table, key, where)
        elif key == "statistic":
            values[key] = text(table, key, where)
        elif key == "excitation_range":
            values[key] = pair(table, key, where, "(a factor on the excitation)")
        else:
            values[key] = number(table, key, where)
    if values.get("draws") == 1:
        raise ConfigError(f"{where}: key 'draws' must be 0 (nominal) or at least 2, got 1")
    return build(Robustness, where, **values)


__all__ = ["Robustness", "STATISTICS", "robustness_from_table"]
