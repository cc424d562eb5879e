"""The Explore stage: trials over the design space until the budget (raised by any extension) is met
(``pipeline.optimisation.runtime.explorer``)."""

from __future__ import annotations

from pipeline.optimisation.names import StageName
from pipeline.optimisation.stages.base import Stage, StudyContext
from storage import StageInfo, is_done


class Explore(Stage):
    """Trials over the design space until the budget (raised by any extension) is met."""

    name = StageName.EXPLORE

    def finished(self, study: StudyContext, record: StageInfo | None) -> bool:
        return is_done(record) and study.explore_target() == record.payload.get("n_trials")

    def execute(self, study, iteration, record, state, objective, reporter) -> None:
        target = study.explore_target()
        study.explore(objective, progress=lambda counts: reporter.explore(counts, target), n_trials=target)


__all__ = ["Explore"]
