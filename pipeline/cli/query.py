"""``nes query NAME``: a study's trials as a table, CSV or JSON, filtered safely (--where)."""

from __future__ import annotations

from pipeline.cli.common import add_storage_argument
from pipeline.optimisation.results.lookup import manoeuvre_names, open_existing
from pipeline.optimisation.results.query import TrialFilter, trials_frame


def register(sub) -> None:
    p = sub.add_parser(
        "query",
        help="a study's trials: params, AEAR, constraint, stage, worker",
        description="The study's trials.  --where filters on the columns with comparisons and "
        "and/or/not, e.g. \"state == 'COMPLETE' and Jn1_percent < 8\".",
    )
    p.add_argument("name", metavar="NAME")
    add_storage_argument(p)
    p.add_argument(
        "--top",
        type=int,
        metavar="N",
        help="only the N best by the study's ranking (the score column: the objective; with several manoeuvres "
        "the compromise of the export)",
    )
    p.add_argument("--where", metavar="EXPR", help="filter, e.g. \"aear > 1000 and worker == 'host:123'\"")
    p.add_argument("--format", choices=("table", "csv", "json"), default="table")
    p.set_defaults(func=run)


def run(args) -> int:
    _repository, info, study = open_existing(args.name, args.storage)
    frame = trials_frame(study, manoeuvre_names(info))
    if args.where:
        frame = frame[TrialFilter(args.where).mask(frame)]
    if args.top is not None:
        if args.top < 1:
            raise ValueError(f"--top must be positive, got {args.top}")
        frame = frame.sort_values("score", ascending=False, na_position="last", kind="stable").head(args.top)
    if args.format == "csv":
        print(frame.to_csv(index=False), end="")
    elif args.format == "json":
        print(frame.to_json(orient="records", indent=1))
    elif frame.empty:
        print("no trials match")
    else:
        print(frame.to_string(index=False, float_format=lambda x: f"{x:.5g}"))
    return 0


__all__ = ["register", "run"]
