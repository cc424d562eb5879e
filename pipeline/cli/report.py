"""``nes report NAME [--storage URL] --out DIR``: a stored study as a self-contained HTML report."""

from __future__ import annotations

from pipeline.cli.common import DelayedProgress, add_storage_argument, check_output_folder


def register(sub) -> None:
    p = sub.add_parser(
        "report",
        help="a stored study as an HTML report: convergence, surrogate, importances, "
        "designs, Pareto front, robust figures, configuration, timings",
        description="Writes DIR/report.html (every figure embedded), the figures as PNG and "
        "summary.json for a study in the storage (finished or not).",
    )
    p.add_argument("name", metavar="NAME")
    add_storage_argument(p)
    p.add_argument("--out", metavar="DIR", required=True, help="folder to write (created if missing)")
    p.add_argument(
        "--no-simulate",
        action="store_true",
        help="read the storage only: neither simulate the exported design again (its spectra and "
        "members' histogram) nor cross-validate the surrogate again (its left panel); the "
        "launch's config files are not needed and nothing is written to the storage",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_folder("--out", args.out)
    from pipeline.optimisation.results.report import cross_validated, read_report, simulate_export, slices
    from pipeline.optimisation.results.report_page import write_report  # matplotlib only here
    from pipeline.optimisation.study import OptimisationStudy

    report = read_report(args.name, args.storage)
    simulated = again = sliced = None
    validate = len(report.complete) >= 4 and not args.no_simulate
    simulate = bool(report.export) and not args.no_simulate
    if validate or simulate:  # attaching needs the launch's config files and records this process's environment
        study = OptimisationStudy.attach(args.name, args.storage)
        with DelayedProgress() as progress:
            progress("cross-validating the surrogate again ...")
            again = cross_validated(study) if validate else None
            if simulate and report.export is not None:
                progress("simulating the exported design again ...")
                simulated = simulate_export(study, report.export)
                progress("slicing the objective through the optimum, one parameter at a time ...")
                sliced = slices(study, report.export)
    paths = write_report(report, args.out, simulated=simulated, cross_validated=again, slices=sliced)
    print(f"wrote {paths['report.html']} ({len(paths) - 2} figures, summary.json)")
    return 0


__all__ = ["register", "run"]
