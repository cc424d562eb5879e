"""Entry point of ``nes``: subcommands, and one-line errors instead of tracebacks."""

from __future__ import annotations

import argparse
import importlib
import logging
import multiprocessing
import os
import signal
import sys
import threading

from nes_text import one_line
from pipeline.cli.common import UsageError
from pipeline.config import ConfigError
from pipeline.solvers import SimulationError
from storage import StorageError, resolve_url  # ConfigChangedError, UnknownStudyError are StorageErrors
from storage.faults import DATABASE_ERRORS, fault_text

#: The module of pipeline.cli that defines each command, in the order of ``nes --help``.  A command imports
#: only its own module, not the others' imports (plots, the analysis: `nes evaluate --help` took 2.9 s, now 2.4).
COMMANDS = {
    "modes": "modes",
    "simulate": "simulate",
    "calibrate": "calibrate",
    "evaluate": "evaluate",
    "bench": "bench",
    "study": "study",
    "studies": "study",
    "worker": "study",
    "query": "query",
    "analyze": "analyze",
    "export": "export",
    "sweep": "sweep",
    "report": "report",
    "compile": "compile_kernels",
    "health": "health",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command, or only of ``command``'s module (the command ``nes`` runs)."""
    parser = argparse.ArgumentParser(prog="nes", description="Design Nonlinear Energy Sinks for drivetrains.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = [COMMANDS[command]] if command in COMMANDS else dict.fromkeys(COMMANDS.values())
    for module in modules:
        importlib.import_module(f"pipeline.cli.{module}").register(sub)
    return parser


class _Stderr(logging.StreamHandler):
    """A handler on the ``sys.stderr`` of the moment (``main`` may run again with another one: tests, capture)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def _log_to_stderr() -> None:
    """The packages' progress notes (compiling the simulation kernels on a first run, upgrading a database's
    tables) as "nes: ..." lines."""
    for name in ("pipeline", "storage"):
        log = logging.getLogger(name)
        if not log.handlers:
            handler = _Stderr()
            handler.setFormatter(logging.Formatter("nes: %(message)s"))
            log.addHandler(handler)
            log.setLevel(logging.INFO)


class Terminated(KeyboardInterrupt):
    """SIGTERM (``docker stop``, Kubernetes, ``kill``): ends ``nes`` as Ctrl-C does — a batch being simulated
    is given back (its trials queued again for another process), stored results stay."""


def _terminate(signum, frame) -> None:
    for interrupt in (signal.SIGTERM, signal.SIGINT):  # once: a second signal must not cut the giving back short
        signal.signal(interrupt, signal.SIG_IGN)
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    _log_to_stderr()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.func(args) or 0)
    except Terminated:
        print(
            f"nes {args.command}: terminated (SIGTERM); stored results are kept (a batch being simulated is "
            "queued again for another process)",
            file=sys.stderr,
        )
        sys.stderr.flush()
        sys.stdout.flush()
        for child in multiprocessing.active_children():  # kernels compiling in the background
            child.terminate()
        os._exit(143)  # not waiting for a batch's simulation threads to finish work nobody will record
    except (ConfigError, SimulationError, UsageError, StorageError, ValueError, OSError) as exc:
        print(f"nes {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except DATABASE_ERRORS as exc:  # a database fault outside the storage's guarded calls (a locked SQLite file)
        url = resolve_url(args.storage) if hasattr(args, "storage") else None
        print(f"nes {args.command}: error: {fault_text(exc, url)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"nes {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
