"""``nes analyze``: energy analysis of a design (paper section 4) to report.html, figures and summary.json.

``nes analyze STUDY.toml [--design D.toml]`` analyses a design file;
``nes analyze NAME [--storage URL]`` the exported optimum of a stored study.

Simulates the design on one manoeuvre of the study, locked and active, keeps
every state, and writes into --out: report.html (self-contained), the PNG
figures (Fig. 8/10, 11-16, 17/18 and a spectrogram in the style of Fig. 2)
and summary.json (per mode energy ratio and normalised effective damping over
the window where the NESs are effective, per NES dissipation).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.analysis import analyze
from pipeline.cli.common import (
    DelayedProgress,
    UsageError,
    add_storage_argument,
    check_output_folder,
    load_study,
    simulator_for,
    study_design,
)
from pipeline.solvers import SimulationError


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="energy analysis (section 4): modal energies, effective damping, NES dissipation, to an HTML report",
        description="Modal energy redistribution (Eq. 20-22), normalised effective damping "
        "(Eq. 23) and NES dissipation (Eq. 24) of a design, locked and active, on one "
        "manoeuvre of the study.",
    )
    p.add_argument(
        "study",
        metavar="STUDY.toml|NAME",
        help="study configuration file, or the name of a stored study whose exported optimum to analyse",
    )
    add_storage_argument(p, when="with NAME: ")
    p.add_argument("--design", metavar="DESIGN.toml", help="with STUDY.toml: NES design (default: the study's)")
    p.add_argument("--manoeuvre", metavar="NAME", help="manoeuvre of the study (default: the first)")
    p.add_argument(
        "--window",
        metavar="T0,T1",
        help="window of the averages, s (default: the design's effective bands mapped to time)",
    )
    p.add_argument(
        "--zoom", metavar="T,T,...", help="instants of the zoomed speed panels, s (default: three inside the window)"
    )
    p.add_argument("--fs", type=float, metavar="HZ", help="output sampling rate, Hz (default: the study's)")
    p.add_argument(
        "--keep-windup", action="store_true", help="do not subtract the quasi-static windup from the modal coordinates"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder for report.html, the figures, summary.json")
    p.set_defaults(func=run)


def _times(option: str, text: str | None, count: int | None = None) -> list[float] | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{option} {text}: expected comma-separated times in s") from None
    if count is not None and len(values) != count:
        raise UsageError(f"{option} {text}: expected {count} comma-separated times in s")
    if count == 2 and not values[0] < values[1]:
        raise UsageError(f"{option} {text}: T0 must be less than T1")
    return values


def _study_and_design(args):
    """STUDY.toml with --design (or its default design), or a stored study NAME with its exported optimum."""
    if args.study.endswith(".toml"):
        if args.storage:
            raise UsageError("--storage goes with a stored study NAME, not with STUDY.toml")
        study = load_study(args.study)
        return study, study_design(study, args.design)
    if args.design:
        raise UsageError("--design goes with STUDY.toml; a stored study NAME is analysed at its exported optimum")
    from pipeline.optimisation.results.lookup import exported_optimum  # optuna only here

    return exported_optimum(args.study, args.storage)


def run(args) -> int:
    check_output_folder("--out", args.out)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a folder")
    window = _times("--window", args.window, 2)
    zoom = _times("--zoom", args.zoom)
    study, design = _study_and_design(args)
    spec = study.manoeuvre(args.manoeuvre)
    simulator = simulator_for(study, spec.drivetrain, args.fs)
    with DelayedProgress() as progress:
        progress(f"simulating {spec.manoeuvre.name} ({spec.manoeuvre.duration_s:g} s), locked and active ...")
        result = simulator.run(design, spec.manoeuvre, keep_states=True)
        for model, response in result.responses.items():
            if not response.ok[0]:
                raise SimulationError(f"{model} model of design {design.name!r}: {response.reason(0)}")
        progress("analysing ...")
        analysis = analyze(
            simulator,
            result,
            study.scoring,
            (window[0], window[1]) if window else None,
            remove_windup=not args.keep_windup,
            study=study.name,
        )
        progress("writing the figures and the report ...")
        from pipeline.analysis.report import write_report  # matplotlib only here

        paths = write_report(analysis, out, zoom)
    summary = analysis.summary()
    w = summary["window_s"]
    print(
        f"wrote {paths['report.html']} ({len(paths) - 2} figures, summary.json) for {spec.manoeuvre.name}, "
        f"design {design.name}; window {w[0]:.2f}-{w[1]:.2f} s"
    )
    _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    """Per mode the energy ratio and normalised effective damping; per NES the peak of Eq. 24 and its share."""
    print(f"{'mode':>4} {'f (Hz)':>8} {'E act/lock':>10} {'leff/l act':>10} {'leff/l lock':>11}")
    for m in summary["modes"]:
        ned = m["normalized_effective_damping"]
        nedl = m["normalized_effective_damping_locked"]
        print(
            f"{m['mode']:>4} {m['frequency_hz']:>8.1f} {m['energy_ratio']:>10.3f} "
            f"{ned if ned is None else format(ned, '.3g'):>10} {nedl if nedl is None else format(nedl, '.3g'):>11}"
        )
    for n in summary["nes"]:
        share = n["cumulative_dissipation_percent"]
        print(
            f"NES{n['nes']}: max Eq. 24 {n['max_dissipation_percent']:.3g} % at {n['max_dissipation_time_s']:.2f} s; "
            f"cumulative share of the entering energy {share if share is None else format(share, '.3g')} %"
        )
