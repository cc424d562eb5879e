"""``nes export NAME --format md|csv|json|supplier [--out FILE]``: a study's optimal NES table (the paper's Table 2
form), or the supplier sheet made from it."""

from __future__ import annotations

from pathlib import Path

from pipeline.cli.common import UsageError, add_storage_argument, check_output_folder
from pipeline.optimisation.results import optimum_table
from pipeline.optimisation.results.lookup import launch_config
from pipeline.optimisation.stages.export import build_section
from storage import StudyRepository, redact, resolve_url

_STORED = {"md": "md", "csv": "csv", "json": "json", "supplier": "json"}  # the sheet: rendered from the JSON


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="a study's optimal NES table (Table 2 form) as Markdown, CSV or JSON, or the supplier sheet",
        description="The exported optimum of a study whose stages are done (`nes study launch`): "
        "per NES kn (N·m/rad³), Jn (% of J3), cn (N·m·s/rad), with AEAR, total inertia, "
        "the manoeuvres and the surrogate's quality; --format supplier: the sheet to build it from (nominal "
        "values with the tolerances the study assumed, Jn in kg·m², what a built unit delivers).",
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
    content = stored.content
    if args.format == "supplier":
        table = optimum_table.from_json(content)
        if "build" not in table:  # exported before the sheet existed: what it needs is in the stored config
            table["build"] = build_section(launch_config(info), info.config_hash)
        content = optimum_table.to_supplier(table)
    if args.out:
        Path(args.out).write_text(content, encoding="utf-8")
    else:
        print(content, end="")
    return 0


__all__ = ["register", "run"]
