"""The paper's objective: the AEAR (Fig. 5) of one simulation of the design as specified."""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.model.nes import Design
from pipeline.objectives.base import Objective, ObjectiveScore, Reference, failure_reason, register


@register
class NominalAEAR(Objective):
    """The AEAR per manoeuvre of the nominal design at the configured excitation (one run each)."""

    name = "nominal"

    def evaluate(
        self, designs: Design | Sequence[Design], references: Sequence[Reference] | None = None
    ) -> list[ObjectiveScore]:
        designs = [designs] if isinstance(designs, Design) else list(designs)
        scores = []
        for score in self.evaluator.evaluate(designs):
            reason = failure_reason(score)
            scores.append(
                ObjectiveScore(
                    score.design,
                    score.inertia_percent,
                    dict(score.aear),
                    dict(score.aear),
                    ok=not reason,
                    reason=reason,
                    nominal=score,
                )
            )
        return scores


__all__ = ["NominalAEAR"]
