"""Manoeuvres: how the flywheel turns during a run."""

from pipeline.manoeuvres.base import FlywheelMotion, Manoeuvre, ScaledExcitation
from pipeline.manoeuvres.measured import MeasuredRecord
from pipeline.manoeuvres.run_up import EngineOrder, RunUp

__all__ = ["FlywheelMotion", "Manoeuvre", "EngineOrder", "MeasuredRecord", "RunUp", "ScaledExcitation"]
