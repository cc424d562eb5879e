"""Pieces shared by the subcommands: loading a study, its design, a simulator; options, progress bars."""

from __future__ import annotations

import dataclasses
import sys
import threading
from pathlib import Path

from pipeline.config import ConfigError, Study, load_design, load_study
from pipeline.model.nes import Design
from pipeline.solvers import Simulator
from pipeline.validation import build
from storage import DEFAULT_URL, ENV_VAR


class UsageError(Exception):
    """The command line asks for something that cannot be done."""


def add_study_argument(parser) -> None:
    parser.add_argument("study", metavar="STUDY.toml", help="study configuration file")


def add_storage_argument(parser, when: str = "") -> None:
    """``--storage URL``; ``when`` opens its help (e.g. "with NAME: ")."""
    parser.add_argument(
        "--storage",
        metavar="URL",
        help=f"{when}SQLAlchemy URL of the study storage (default: ${ENV_VAR}, else {DEFAULT_URL})",
    )


def study_design(study: Study, path: str | None) -> Design:
    """The design named on the command line, else the study's default design."""
    if path is not None:
        return load_design(path)
    if study.design is None:
        raise ConfigError(f"{study.path}: no design given: pass --design DESIGN.toml or set [study] design")
    return study.design


def simulator_for(study: Study, drivetrain, fs_hz: float | None = None) -> Simulator:
    """The study's simulator, with the output rate of a command's --fs if given."""
    if not fs_hz:
        return Simulator(drivetrain, study.solver)
    settings = build(
        lambda: dataclasses.replace(study.solver, fs_hz=fs_hz), f"--fs {fs_hz:g} with {study.path} [solver]"
    )
    return Simulator(drivetrain, settings)


class DelayedProgress:
    """Progress messages on stderr, each shown only if its step lasts longer than ``delay_s``.

    Call it with a step's message when the step starts; the next call (or
    leaving the ``with`` block) ends the step.
    """

    def __init__(self, delay_s: float = 1.0, stream=None):
        self.delay_s = delay_s
        self.stream = stream
        self._timer: threading.Timer | None = None

    def __call__(self, message: str) -> None:
        self.done()
        self._timer = threading.Timer(self.delay_s, self._show, (message,))
        self._timer.daemon = True
        self._timer.start()

    def _show(self, message: str) -> None:
        print(message, file=self.stream or sys.stderr, flush=True)

    def done(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.done()


class ProgressBar:
    """A tqdm bar on stderr, hidden when stderr is not a terminal (tqdm is imported when a bar is made)."""

    def __init__(self, label: str, unit: str, total: int | None = None):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=label, unit=unit, file=sys.stderr, disable=None, dynamic_ncols=True)

    def update(self, done: int, total: int, **postfix) -> None:
        """Show ``done`` of ``total`` (at most total) and the ``postfix`` figures."""
        self.bar.total = total
        self.bar.n = min(done, total)
        if postfix:
            self.bar.set_postfix(refresh=False, **postfix)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def check_output_folder(option: str, path: str | None) -> None:
    """A file to be written must have an existing folder (checked before any work is done)."""
    if path is not None:
        folder = Path(path).resolve().parent
        if not folder.is_dir():
            raise UsageError(f"{option} {path}: folder {folder} does not exist")


__all__ = [
    "DelayedProgress",
    "ProgressBar",
    "UsageError",
    "add_storage_argument",
    "add_study_argument",
    "check_output_folder",
    "load_study",
    "simulator_for",
    "study_design",
]
