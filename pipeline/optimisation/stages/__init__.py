"""The study's stages, one module each, found by name in one registry (``STAGES``).

``OptimisationStudy.run`` runs ``explore``, then the ``ITERATION`` stages (surrogate → genetic → verify →
refine) until the stop rule, then the ``FINAL`` ones (confirm, for a robust study; export).  A new stage is a
``Stage`` subclass in a module of this package, listed in ``STAGES`` below, with its name in
``pipeline.optimisation.names`` (``StageName`` and ``ITERATION`` or ``FINAL``).
"""

from pipeline.optimisation.names import FINAL, ITERATION
from pipeline.optimisation.stages.base import IterationState, Reporter, Stage, StudyContext
from pipeline.optimisation.stages.confirm import Confirm
from pipeline.optimisation.stages.explore import Explore
from pipeline.optimisation.stages.export import Export
from pipeline.optimisation.stages.genetic import Genetic
from pipeline.optimisation.stages.refine import Refine
from pipeline.optimisation.stages.surrogate import Surrogate
from pipeline.optimisation.stages.verify import Verify

#: name -> Stage subclass
STAGES: dict[str, type[Stage]] = {
    cls.name: cls for cls in (Explore, Surrogate, Genetic, Verify, Refine, Confirm, Export)
}

__all__ = [
    "FINAL",
    "ITERATION",
    "STAGES",
    "Confirm",
    "Explore",
    "Export",
    "Genetic",
    "IterationState",
    "Refine",
    "Reporter",
    "Stage",
    "StudyContext",
    "Surrogate",
    "Verify",
]
