"""``nes modes``: natural frequencies, damping ratios and dominant DOFs."""

from __future__ import annotations

import json

from pipeline.cli.common import add_study_argument, check_output_folder, load_study, study_design
from pipeline.model.modal import modal_table


def register(sub) -> None:
    p = sub.add_parser("modes", help="natural frequencies and damping of the drivetrain and the locked system")
    add_study_argument(p)
    p.add_argument("--design", metavar="DESIGN.toml", help="NES design for the locked system (default: the study's)")
    p.add_argument("--manoeuvre", metavar="NAME", help="use the drivetrain (gear) of this manoeuvre")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument(
        "--campbell",
        metavar="FILE.png",
        help="also draw the Campbell diagram: the modes against engine speed, the study's engine-order "
        "lines, the manoeuvres' speed ranges shaded and the crossings marked",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_folder("--campbell", args.campbell)
    study = load_study(args.study)
    drivetrain = study.manoeuvre(args.manoeuvre).drivetrain
    design = study_design(study, args.design)
    extra = design.total_inertia(drivetrain.J3)
    J, K = drivetrain.inertia_matrix(), drivetrain.stiffness_matrix()
    Jhat = drivetrain.inertia_matrix(extra)
    modes = modal_table(J, drivetrain.caughey_damping(), K)
    locked = modal_table(Jhat, drivetrain.caughey_damping(extra), K)
    diagram = _campbell(study, drivetrain, design, args.campbell) if args.campbell else None
    if args.json:
        out = {
            "parameters": drivetrain.parameters(),
            "design": design.name,
            "locked_inertia_percent": design.inertia_percent,
            "modes": modes,
            "locked_modes": locked,
        }
        if diagram is not None:
            out["campbell"] = diagram.summary()
        print(json.dumps(out, indent=2))
        return 0
    print(
        f"{study.name}: drivetrain and locked system (design {design.name}, "
        f"NES inertia {design.inertia_percent:.1f} % of J3)"
    )
    print(
        f"{'mode':>4}  {'f (Hz)':>9}  {'zeta':>7}  {'dominant DOFs':<20}  "
        f"{'locked f (Hz)':>13}  {'zeta':>7}  dominant DOFs"
    )
    for i, (m, lm) in enumerate(zip(modes, locked), start=1):
        print(
            f"{i:>4}  {m['frequency_hz']:>9.2f}  {m['damping_ratio']:>7.4f}  {', '.join(m['dominant_dofs']):<20}  "
            f"{lm['frequency_hz']:>13.2f}  {lm['damping_ratio']:>7.4f}  {', '.join(lm['dominant_dofs'])}"
        )
    if diagram is not None:
        inside = [c for c in diagram.crossings if c.in_run_up and c.model == "locked"]
        print(
            f"Campbell diagram {args.campbell}: {len(inside)} crossing(s) of the locked modes in the run-up range"
            + "".join(
                f"; {c.order:g} EO x mode {c.mode} ({c.frequency_hz:.1f} Hz) at {c.speed_rpm:.0f} rpm" for c in inside
            )
        )
    return 0


def _campbell(study, drivetrain, design, path: str):
    """The Campbell data for the manoeuvres driven in ``drivetrain``, drawn to ``path``."""
    from pipeline.analysis.campbell import campbell, plot_campbell  # matplotlib only when drawn

    manoeuvres = [s.manoeuvre for s in study.manoeuvres if s.drivetrain == drivetrain]
    data = campbell(
        drivetrain,
        design,
        manoeuvres,
        study.scoring.order,
        title=f"{study.name}: Campbell diagram (design {design.name}, "
        f"NES inertia {design.inertia_percent:.1f} % of J3)",
    )
    plot_campbell(data, path)
    return data
