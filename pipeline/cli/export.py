"""``nes export NAME --format md|csv|json [--out FILE]``: a study's optimal NES table (the paper's Table 2 form)."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli.common import UsageError, add_storage_argument, check_output_folder
from storage import StudyRepository, redact, resolve_url

_STORED = {"md": "md", "csv": "csv", "json": "json"}


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="a study's optimal NES table (Table 2 form) as Markdown, CSV or JSON",
        description="The exported optimum of a study whose stages are done (`nes study launch`): "
        "per NES kn (N·m/rad³), Jn (% of J3), cn (N·m·s/rad), with AEAR, total inertia, "
        "the manoeuvres and the surrogate's quality.",
    )
    p.add_argument("name", metavar="NAME")
    add_storage_argument(p)
    p.add_argument("--format", choices=tuple(_STORED), default="md")
    p.add_argument("--out", metavar="FILE", help="write to FILE instead of stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_folder("--out", args.out)
    url = resolve_url(args.storage)
    repository = StudyRepository(url)
    info = repository.study(args.name)  # UnknownStudyError: one line
    stored = repository.export(args.name, _STORED[args.format])
    if stored is None:
        raise UsageError(
            f"study {info.name!r} in {redact(url)} has no export yet (stage: {info.status}); "
            f"run `nes study launch` to finish its stages"
        )
    if args.out:
        Path(args.out).write_text(stored.content, encoding="utf-8")
    else:
        print(stored.content, end="")
    return 0


__all__ = ["register", "run"]
