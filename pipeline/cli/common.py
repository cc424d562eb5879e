"""Pieces shared by the subcommands: loading a study, its design, a simulator."""

from __future__ import annotations

from pipeline.config import ConfigError, Study, load_design, load_study
from pipeline.model.nes import Design
from pipeline.solvers import Simulator


class UsageError(Exception):
    """The command line asks for something that cannot be done."""


def add_study_argument(parser) -> None:
    parser.add_argument("study", metavar="STUDY.toml", help="study configuration file")


def study_design(study: Study, path: str | None) -> Design:
    """The design named on the command line, else the study's default design."""
    if path is not None:
        return load_design(path)
    if study.design is None:
        raise ConfigError(f"{study.path}: no design given: pass --design DESIGN.toml or set [study] design")
    return study.design


def simulator_for(study: Study, drivetrain, fs_hz: float | None = None) -> Simulator:
    solver = study.solver
    try:
        return Simulator(drivetrain, dt_s=solver.dt_s, fs_hz=fs_hz or solver.fs_hz,
                         nes_travel_limit_rad=solver.nes_travel_limit_rad, order=solver.order)
    except ValueError as exc:
        where = f"--fs {fs_hz:g} with {study.path} [solver]" if fs_hz else f"{study.path} [solver]"
        raise ConfigError(f"{where}: {exc}") from None


__all__ = ["UsageError", "add_study_argument", "load_study", "simulator_for", "study_design"]
