"""The search's mathematics: the design space, the samplers, the ranking rule, the surrogate, the genetic search,
the trust region and the sweep — no storage, no processes, no stages (modules imported by their full path)."""
