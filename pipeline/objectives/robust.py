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

Racing ([robustness] racing, one manoeuvre): a design given a reference — the
member values of a design it must beat — is simulated in rounds ([robustness]
``rounds``: members 1–4, then up to 8, 16, ...; all
designs of a call in lockstep, round by round) and stopped after a round when
the paired test of ``racing.raced_out`` says it is worse than the reference, or
when one of its runs has failed; its nominal run comes with its last round, so a
stopped design has none (its nominal AEAR is unknown).  A stopped design's values are the statistic
over the members it has; every member's AEAR is the same in whatever round or
call it is simulated (the kernel is bitwise independent of its group), so a
design that runs to the end scores exactly as without racing.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np
from scipy.stats import qmc

from pipeline.model.nes import NES, Design
from pipeline.objectives.base import Objective, ObjectiveScore, Reference, ScoreAttr, failure_reason, register
from pipeline.objectives.racing import raced_out
from pipeline.objectives.settings import Robustness
from pipeline.scoring.evaluate import DesignScore, ManoeuvreScore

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

    @classmethod
    def label_of(cls, study) -> str:
        return study.robustness.label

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

    @property
    def races(self) -> bool:
        return self.settings.races and len(self.manoeuvres) == 1

    def evaluate(
        self,
        designs: Design | Sequence[Design],
        references: Sequence[Reference] | None = None,
        known: Sequence[Mapping[int, float] | None] | None = None,
    ) -> list[ObjectiveScore]:
        """As Objective.evaluate; ``known``: per design, member values {member index ≥ 1: AEAR} of one manoeuvre
        already simulated on these members (the search's members are the first ones of a larger sample of the
        same sequence), which are not simulated again (they carry no curves: not with ``keep_members``)."""
        designs = [designs] if isinstance(designs, Design) else list(designs)
        refs = list(references) if references is not None and self.races else [None] * len(designs)
        known = list(known) if known is not None else [None] * len(designs)
        if len(refs) != len(designs) or len(known) != len(designs):
            raise ValueError(f"{len(refs)} references and {len(known)} known members for {len(designs)} designs")
        if any(known) and (self.keep_members or len(self.manoeuvres) != 1):
            raise ValueError("known member values need one manoeuvre and no kept member scores")
        draws = self.settings.draws
        rows = [[(d, 1.0), *self.members(d)] for d in designs]
        runs: list[dict[int, DesignScore]] = [  # run index (0: nominal) -> score
            {k: self._known_run(rows[i][k][0], v) for k, v in (values or {}).items() if 1 <= k <= draws}
            for i, values in enumerate(known)
        ]
        reused = [len(r) for r in runs]
        stopped = [False] * len(designs)
        rounds = self.settings.rounds() if any(r is not None for r in refs) else (draws,)
        for members in rounds:
            todo = []
            for i, reference in enumerate(refs):
                if stopped[i]:
                    continue
                nominal = reference is None or members == draws  # a raced design's comes with its last round
                todo += [(i, k) for k in range(0 if nominal else 1, members + 1) if k not in runs[i]]
            self._simulate(rows, todo, runs)
            if members == draws:
                break
            for i, reference in enumerate(refs):
                if reference is None or stopped[i]:
                    continue
                failed = any(failure_reason(run) for run in runs[i].values())
                values = {k: float(run.aear.get(self.manoeuvres[0], math.nan)) for k, run in runs[i].items() if k}
                stopped[i] = failed or raced_out(values, reference, self.settings.racing_p)
        return [self._score(d, r, x, n) for d, r, x, n in zip(designs, runs, stopped, reused)]

    def _known_run(self, member: Design, aear: float) -> DesignScore:
        """A member run simulated before, as a score holding its AEAR only (no curves, no inertia limit)."""
        return DesignScore(member, member.inertia_percent, math.nan, [ManoeuvreScore(self.manoeuvres[0], aear=aear)])

    def _simulate(self, rows: list[list[tuple[Design, float]]], todo: list[tuple[int, int]], runs: list[dict]) -> None:
        """The runs ``todo`` (design index, run index into its ``rows``) in lockstep, into ``runs``."""
        for start in range(0, len(todo), MAX_CALL):
            part = todo[start : start + MAX_CALL]
            members = [rows[i][k] for i, k in part]
            scores = self.evaluator.evaluate([d for d, _ in members], excitation=[f for _, f in members])
            for (i, k), score in zip(part, scores):
                runs[i][k] = score

    def _score(
        self, design: Design, runs: dict[int, DesignScore], stopped: bool = False, reused: int = 0
    ) -> ObjectiveScore:
        """The score of a design from its runs (0: the nominal one, absent from a raced-out design's), ``reused``
        of them known before the call."""
        s = self.settings
        names = self.manoeuvres
        order = sorted(runs)
        nominal = runs.get(0)
        members = [runs[k] for k in order if k]
        aear = {m: float(nominal.aear.get(m, math.nan)) if nominal else math.nan for m in names}
        inertia = nominal.inertia_percent if nominal else design.inertia_percent
        reasons = [f"member {k}: {r}" if k else r for k, r in ((k, failure_reason(runs[k])) for k in order) if r]
        A = {m: np.array([run.aear.get(m, math.nan) for run in members], dtype=float) for m in names}
        kept = [runs[k] for k in order] if self.keep_members else None
        early = {ScoreAttr.RACED_OUT: {"members": len(members), "draws": s.draws}} if stopped else {}
        if reasons:
            failed = len(reasons)
            return ObjectiveScore(
                design,
                inertia,
                {m: math.nan for m in names},
                aear,
                ok=False,
                reason=f"{failed} of {len(runs)} runs failed, first {reasons[0]}",
                attrs={ScoreAttr.ROBUST: {"failed_runs": failed}, **early},
                nominal=nominal,
                members=A,
                member_scores=kept,
                simulations=len(runs) - reused,
                raced_out=stopped,
            )
        values = {m: float(statistic(a, s.statistic, s.quantile)) for m, a in A.items()}
        attrs = {
            ScoreAttr.ROBUST: {
                "mean": {m: float(a.mean()) for m, a in A.items()},
                "std": {m: float(a.std(ddof=1)) for m, a in A.items()},
                "p10": {m: float(statistic(a, "quantile", 0.1)) for m, a in A.items()},
                "positive_share": {m: float(np.mean(a > 0)) for m, a in A.items()},
            },
            **early,
        }
        return ObjectiveScore(
            design,
            inertia,
            values,
            aear,
            attrs=attrs,
            nominal=nominal,
            members=A,
            member_scores=kept,
            simulations=len(runs) - reused,
            raced_out=stopped,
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
