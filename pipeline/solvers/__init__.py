"""Time integration of the locked and active models."""

from pipeline.solvers.simulator import ModelResponse, SimulationError, SimulationResult, Simulator

__all__ = ["ModelResponse", "SimulationError", "SimulationResult", "Simulator"]
