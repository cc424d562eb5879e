"""The robust objective: a statistic of the AEAR over an ensemble of built units (common random numbers).

A manufactured NES has tolerances and an engine's excitation varies with
load and unit; near the best designs the NES response is chaotic, so one
simulation is a lucky draw.  Each design is simulated as ``draws`` members,
each the design with its kn, Jn and cn scaled by (1 + tolerance·(2u − 1)) and
its excitation scaled by lo + u·(hi − lo), for the points u of one scrambled
Sobol sequence fixed by [robustness] seed: the same members for every design
(common random numbers), so the score is a deterministic function of the
design and two designs are compared on the same draws.  Member 0 is the
nominal design at the configured excitation; it is simulated besides the
members and reported as the nominal AEAR, not counted in the statistic.

A design whose nominal run or any member's run fails (NES travel limit,
non-finite state) fails: a built unit that can hit the travel limit is not a
design to build.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from scipy.stats import qmc

from pipeline.model.nes import NES, Design
from pipeline.objectives.base import Objective, ObjectiveScore, ScoreAttr, failure_reason, register
from pipeline.objectives.settings import Robustness

MAX_CALL = 256  # members per evaluator call (bounds the memory of one batch's time series)
BOOTSTRAP = 2000  # resamples of the standard error of a quantile or CVaR


def statistic(values: np.ndarray, kind: str, quantile: float = 0.1) -> np.ndarray:
    """The statistic of the members along the last axis: "mean"; "quantile" (numpy's linear interpolation
    between order statistics); "cvar", the mean of the ceil(quantile·n) smallest members."""
    values = np.asarray(values, dtype=float)
    if kind == "mean":
        return values.mean(axis=-1)
    if kind == "quantile":
        return np.quantile(values, quantile, axis=-1)
    if kind == "cvar":
        k = max(int(math.ceil(quantile * values.shape[-1] - 1e-12)), 1)
        return np.sort(values, axis=-1)[..., :k].mean(axis=-1)
    raise ValueError(f"unknown statistic {kind!r}")


def standard_error(values: np.ndarray, kind: str, quantile: float = 0.1, seed: int = 0) -> float:
    """Standard error of the statistic of independent members: σ/√n for the mean, a seeded bootstrap for the
    quantile and the CVaR."""
    values = np.asarray(values, dtype=float)
    if kind == "mean":
        return float(values.std(ddof=1) / math.sqrt(len(values)))
    rng = np.random.default_rng(seed)
    resampled = values[rng.integers(0, len(values), size=(BOOTSTRAP, len(values)))]
    return float(statistic(resampled, kind, quantile).std(ddof=1))


@lru_cache(maxsize=16)
def unit_draws(n_members: int, n_nes: int, seed: int) -> np.ndarray:
    """(n_members, 1 + 3·n_nes) points of a scrambled Sobol sequence: column 0 the excitation, then kn, Jn, cn
    of each NES."""
    with warnings.catch_warnings():  # a member count that is not a power of 2 is fine here
        warnings.simplefilter("ignore", UserWarning)
        points = qmc.Sobol(1 + 3 * n_nes, scramble=True, seed=seed).random(n_members)
    points.setflags(write=False)
    return points


@register
class RobustAEAR(Objective):
    """A statistic ([robustness] statistic) of the AEAR per manoeuvre over ``draws`` CRN members."""

    name = "robust"

    def __init__(self, evaluator, settings: Robustness, keep_members: bool = False):
        super().__init__(evaluator)
        if settings.draws < 2:
            raise ValueError(f"a robust objective needs at least 2 draws, got {settings.draws}")
        self.settings = settings
        self.keep_members = keep_members

    @classmethod
    def asked_for(cls, study) -> bool:
        return study.robustness.enabled

    @classmethod
    def from_study(cls, study, evaluator, keep_members: bool = False, **options) -> RobustAEAR:
        """As Objective.from_study: options this objective does not use are ignored."""
        return cls(evaluator, study.robustness, keep_members)

    @property
    def label(self) -> str:
        return self.settings.label

    def describe(self) -> dict:
        return {
            **super().describe(),
            "statistic": self.settings.statistic,
            "draws": self.settings.draws,
            **({"quantile": self.settings.quantile} if self.settings.statistic != "mean" else {}),
            "seed": self.settings.seed,
        }

    def with_draws(self, draws: int, seed: int) -> RobustAEAR:
        """The same uncertainty with other members (the out-of-sample check)."""
        return RobustAEAR(self.evaluator, dataclasses.replace(self.settings, draws=draws, seed=seed), self.keep_members)

    def members(self, design: Design) -> list[tuple[Design, float]]:
        """(member design, excitation factor) of members 1..draws (member 0 is the design itself at 1)."""
        s = self.settings
        lo, hi = s.excitation_range
        out = []
        for k, u in enumerate(unit_draws(s.draws, len(design.nes), s.seed), start=1):
            nes = []
            for i, n in enumerate(design.nes):
                a, b, c = 2.0 * u[1 + 3 * i : 4 + 3 * i] - 1.0
                nes.append(
                    NES(
                        float(n.kn * (1.0 + s.kn_tolerance * a)),
                        float(n.Jn_percent * (1.0 + s.Jn_tolerance * b)),
                        float(n.cn * (1.0 + s.cn_tolerance * c)),
                    )
                )
            out.append((Design(tuple(nes), f"{design.name} member {k}"), float(lo + u[0] * (hi - lo))))
        return out

    def evaluate(self, designs: Design | Sequence[Design]) -> list[ObjectiveScore]:
        designs = [designs] if isinstance(designs, Design) else list(designs)
        rows = [[(d, 1.0), *self.members(d)] for d in designs]
        flat = [member for row in rows for member in row]
        scores = []
        for start in range(0, len(flat), MAX_CALL):  # every design's members together, in lockstep
            part = flat[start : start + MAX_CALL]
            scores += self.evaluator.evaluate([d for d, _ in part], excitation=[f for _, f in part])
        out, start = [], 0
        for design, row in zip(designs, rows):
            out.append(self._score(design, scores[start : start + len(row)]))
            start += len(row)
        return out

    def _score(self, design: Design, runs: list) -> ObjectiveScore:
        s = self.settings
        names = self.manoeuvres
        nominal = runs[0]
        aear = {m: float(nominal.aear.get(m, math.nan)) for m in names}
        reasons = [
            f"member {k}: {r}" if k else r for k, r in ((k, failure_reason(run)) for k, run in enumerate(runs)) if r
        ]
        A = {m: np.array([run.aear.get(m, math.nan) for run in runs[1:]], dtype=float) for m in names}
        kept = runs if self.keep_members else None
        if reasons:
            failed = len(reasons)
            return ObjectiveScore(
                design,
                nominal.inertia_percent,
                {m: math.nan for m in names},
                aear,
                ok=False,
                reason=f"{failed} of {len(runs)} runs failed, first {reasons[0]}",
                attrs={ScoreAttr.ROBUST: {"failed_runs": failed}},
                nominal=nominal,
                members=A,
                member_scores=kept,
                simulations=len(runs),
            )
        values = {m: float(statistic(a, s.statistic, s.quantile)) for m, a in A.items()}
        attrs = {
            ScoreAttr.ROBUST: {
                "mean": {m: float(a.mean()) for m, a in A.items()},
                "std": {m: float(a.std(ddof=1)) for m, a in A.items()},
                "p10": {m: float(statistic(a, "quantile", 0.1)) for m, a in A.items()},
                "positive_share": {m: float(np.mean(a > 0)) for m, a in A.items()},
            }
        }
        return ObjectiveScore(
            design,
            nominal.inertia_percent,
            values,
            aear,
            attrs=attrs,
            nominal=nominal,
            members=A,
            member_scores=kept,
            simulations=len(runs),
        )

    def check(self, design: Design, draws: int | None = None) -> dict:
        """The out-of-sample check of a design: the statistic on ``draws`` (default [robustness]
        check_draws) fresh members (seed + 1), with its standard error, per manoeuvre."""
        s = self.settings
        draws = draws or s.check_draws
        score = self.with_draws(draws, s.seed + 1).evaluate([design])[0]
        assert score.members is not None  # every score of this objective has its members
        if not score.ok:
            return {
                "draws": draws,
                "value": {m: None for m in self.manoeuvres},
                "stderr": {m: None for m in self.manoeuvres},
                "failure": score.reason,
            }
        return {
            "draws": draws,
            "value": {m: score.values[m] for m in self.manoeuvres},
            "stderr": {m: standard_error(score.members[m], s.statistic, s.quantile, s.seed) for m in self.manoeuvres},
        }


__all__ = ["RobustAEAR", "standard_error", "statistic", "unit_draws"]
