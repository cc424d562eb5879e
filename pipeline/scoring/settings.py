"""[scoring]: how a design is scored (paper Eq. 18, Fig. 5)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from pipeline.validation import build, check_keys, number, pair, table_of, text

SCORING_METHODS = ("eq18_welch", "order_tracking")


@dataclass(frozen=True)
class ScoringSettings:
    """[scoring]: how a design is scored (pipeline.scoring; paper Eq. 18, Fig. 5).

    method: "eq18_welch" (the paper's A = sqrt(P·f) from Welch PSDs) or
    "order_tracking" (the true order amplitude, rad/s²); order: the engine
    order scored (1.5 EO for a 3-cylinder 4-stroke); window_s: Eq. 18's
    analysis window along the run-up (s), overlap: fraction by which
    consecutive windows overlap, segment_s: Welch sub-segment within a window
    (s, Hann, 50 % overlap); revolutions: order tracking's Hann window in
    crankshaft revolutions, resolution_hz: its frequency grid (Hz); band_hz:
    (lo, hi) band of AEAR (Hz; default the manoeuvre's whole order-frequency
    range); margin: fractional reduction the active amplitude must reach to
    count as effective; inertia_limit_percent: limit on the total NES inertia
    (% of J3, the paper's 15 %).
    """

    method: str = "eq18_welch"
    order: float = 1.5
    window_s: float = 0.25
    overlap: float = 0.5
    segment_s: float = 0.125
    revolutions: float = 8.0
    resolution_hz: float = 1.0
    band_hz: tuple[float, float] | None = None
    margin: float = 0.1
    inertia_limit_percent: float = 15.0

    def __post_init__(self):
        if self.method not in SCORING_METHODS:
            raise ValueError(
                f"key 'method' must be one of {', '.join(map(repr, SCORING_METHODS))}, got {self.method!r}"
            )
        for key in ("order", "window_s", "segment_s", "revolutions", "resolution_hz", "inertia_limit_percent"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"key {key!r} must be positive, got {value!r}")
        for key in ("overlap", "margin"):
            value = getattr(self, key)
            if not (math.isfinite(value) and 0 <= value < 1):
                raise ValueError(f"key {key!r} must lie in [0, 1), got {value!r}")
        if self.segment_s > self.window_s:
            raise ValueError(f"key 'segment_s' ({self.segment_s:g} s) must not exceed 'window_s' ({self.window_s:g} s)")
        if self.band_hz is not None:
            band = tuple(self.band_hz)
            if not (len(band) == 2 and all(math.isfinite(b) for b in band) and 0 <= band[0] < band[1]):
                raise ValueError(f"key 'band_hz' must be [lo, hi] with 0 <= lo < hi (Hz), got {list(band)!r}")
            object.__setattr__(self, "band_hz", (float(band[0]), float(band[1])))


def scoring_from_table(table, where: str) -> ScoringSettings:
    """A [scoring] table (every key optional, see ScoringSettings), validated strictly."""
    table = table_of(table, where)
    check_keys(table, [f.name for f in fields(ScoringSettings)], where)
    values: dict[str, object] = {}
    for key in table:
        if key == "method":
            values[key] = text(table, key, where)
        elif key == "band_hz":
            values[key] = pair(table, key, where, "in Hz")
        else:
            values[key] = number(table, key, where)
    return build(ScoringSettings, where, **values)


__all__ = ["SCORING_METHODS", "ScoringSettings", "scoring_from_table"]
