"""The drivetrain model: parameters, NES designs, locked and active systems."""

from pipeline.model.drivetrain import DOF_NAMES, Drivetrain, Modes
from pipeline.model.nes import NES, Design
from pipeline.model.road_load import RoadLoad
from pipeline.model.systems import VibrationSystem, active_system, locked_system

__all__ = [
    "DOF_NAMES",
    "Drivetrain",
    "Modes",
    "NES",
    "Design",
    "RoadLoad",
    "VibrationSystem",
    "active_system",
    "locked_system",
]
