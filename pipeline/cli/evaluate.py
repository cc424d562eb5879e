"""``nes evaluate``: score a design on a study's manoeuvres (order amplitude, AEAR, effective bands).

Per manoeuvre: AEAR (Fig. 5) over the band, the bands where the active
order amplitude is below the locked one by more than the margin, and the
peak amplitudes; the design's total NES inertia against the study's limit.
--each adds every NES alone (Fig. 6a, 6b) beside all of them (Fig. 7).
With [robustness], the distribution over the study's members too (the
statistic, mean ± std, P10, share above zero), and --plot draws it.
Exit status 1 if a simulation failed (the reason is reported), 2 on bad input.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import pandas as pd

from pipeline.cli.common import DelayedProgress, add_study_argument, check_output_folder, load_study, study_design
from pipeline.config import Study
from pipeline.model.nes import Design
from pipeline.objectives import Objective, ObjectiveScore, make_objective
from pipeline.objectives.robust import RobustAEAR
from pipeline.scoring import AEAR_UNITS, DesignScore, Evaluator, amplitude_units


def register(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a design: order amplitude locked vs active, AEAR, effective bands",
        description="Simulate a design on the study's manoeuvres, locked and active, and score "
        "it with the study's [scoring] settings (paper Eq. 18, Fig. 5).",
    )
    add_study_argument(p)
    p.add_argument("--design", metavar="DESIGN.toml", help="NES design (default: the study's)")
    p.add_argument(
        "--manoeuvre",
        metavar="NAME",
        action="append",
        help="score only this manoeuvre (repeatable; default: all of the study's)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", metavar="FILE.png", help="write the locked and active spectra, AEAR shaded")
    p.add_argument("--curves", metavar="FILE.csv", help="write the locked and active curves")
    p.add_argument("--each", action="store_true", help="also each NES alone (Fig. 6a, 6b) beside all together")
    p.set_defaults(func=run)


def _variant_label(score: DesignScore, whole: DesignScore) -> str:
    if score is whole:
        return "all" if len(whole.design.nes) > 1 else "NES1"
    return score.design.name.rsplit("[", 1)[-1].rstrip("]")


def _panel_title(label: str, n_nes: int, manoeuvre: str) -> str:
    text = {"all": "both NESs" if n_nes == 2 else "all NESs"}.get(label, f"{label} alone")
    return f"{manoeuvre}: {text}"


def _bands_text(bands) -> str:
    return ", ".join(f"{lo:.1f}-{hi:.1f}" for lo, hi in bands) or "none"


@dataclass
class _Scored:
    """What ``nes evaluate`` scored: the study, the design, the objective's results and the nominal scores in the
    paper's order (each NES alone, then all together: Fig. 6a, 6b, 7)."""

    study: Study
    design: Design
    evaluator: Evaluator
    objective: Objective
    results: list[ObjectiveScore]
    ordered: list[DesignScore]

    @property
    def whole(self) -> DesignScore:
        return self.ordered[-1]

    @property
    def robust(self) -> bool:
        return self.objective.name != "nominal"

    def label(self, score: DesignScore) -> str:
        return _variant_label(score, self.whole)


def run(args) -> int:
    check_output_folder("--plot", args.plot)
    check_output_folder("--curves", args.curves)
    study = load_study(args.study)
    design = study_design(study, args.design)
    evaluator = Evaluator(study, manoeuvres=args.manoeuvre)
    objective = make_objective(study, evaluator, keep_members=bool(args.plot))
    variants = [design.only(i) for i in range(len(design.nes))] if args.each and len(design.nes) > 1 else []
    with DelayedProgress() as progress:
        progress(
            f"simulating {len(variants) + 1} design(s) by {objective.label} on {', '.join(objective.manoeuvres)} ..."
        )
        results = objective.evaluate([*variants, design])
    ordered: list[DesignScore] = []
    for result in results:
        assert result.nominal is not None, "every objective keeps its nominal scores"
        ordered.append(result.nominal)
    scored = _Scored(study, design, evaluator, objective, results, ordered)
    if args.json:
        print(json.dumps(_json(scored, args.each), indent=2))
    else:
        _print_table(scored)
    if args.curves:
        _write_curves(scored, args.curves)
    if args.plot:
        _plot(scored, args.plot)
    return 0 if all(r.ok for r in results) else 1


def _json(scored: _Scored, each: bool) -> dict:
    settings, whole = scored.study.scoring, scored.whole
    out = {
        "study": scored.study.name,
        "design": scored.design.name,
        "method": settings.method,
        "order": settings.order,
        "amplitude_units": amplitude_units(settings),
        "aear_units": AEAR_UNITS,
        "margin": settings.margin,
        **whole.to_dict(),
    }
    if each:
        out["each"] = [{"nes": scored.label(s), **s.to_dict()} for s in scored.ordered]
    if scored.robust:
        result = scored.results[-1]
        out["robust"] = {
            **scored.objective.describe(),
            "value": result.values,
            **result.attrs.get("robust", {}),
            "ok": result.ok,
            "reason": result.reason or None,
        }
    return out


def _print_table(scored: _Scored) -> None:
    settings, whole = scored.study.scoring, scored.whole
    verdict = "ok" if whole.inertia_ok else "EXCEEDS the limit"
    print(
        f"{scored.study.name}, design {scored.design.name}: NES inertia {whole.inertia_percent:.3g} % of J3 "
        f"(limit {settings.inertia_limit_percent:g} %: {verdict})"
    )
    print(
        f"order {settings.order:g} amplitude by {settings.method}, in {amplitude_units(settings)}; AEAR in "
        f"{AEAR_UNITS}; effective where active < {1 - settings.margin:.3g} x locked"
    )
    print(
        f"{'manoeuvre':<26} {'NESs':<5} {'AEAR':>10} {'band (Hz)':>13} {'peak locked @ Hz':>17} "
        f"{'peak active @ Hz':>17}  effective bands (Hz)"
    )
    for i, spec in enumerate(scored.evaluator.specs):
        for s in scored.ordered:
            m, label = s.manoeuvres[i], scored.label(s)
            if not m.ok or m.band_hz is None:
                print(f"{spec.manoeuvre.name:<26} {label:<5} simulation failed: {m.reason}")
                continue
            band = f"{m.band_hz[0]:.1f}-{m.band_hz[1]:.1f}"
            print(
                f"{spec.manoeuvre.name:<26} {label:<5} {m.aear:>10.4g} {band:>13} "
                f"{m.peak_locked:>8.4g} @ {m.peak_locked_hz:>5.1f} {m.peak_active:>8.4g} @ "
                f"{m.peak_active_hz:>5.1f}  {_bands_text(m.effective_bands_hz)}"
            )
    if scored.robust:
        assert isinstance(scored.objective, RobustAEAR)
        _print_robust(scored.objective, scored.results[-1])


def _write_curves(scored: _Scored, path: str) -> None:
    columns = ["design", "nes", "manoeuvre", "frequency_hz", "amplitude_locked_rad_s2", "amplitude_active_rad_s2"]
    frames = [
        pd.DataFrame(
            dict(zip(columns, (s.design.name, scored.label(s), m.manoeuvre, m.frequency_hz, m.locked, m.active)))
        )
        for s in scored.ordered
        for m in s.manoeuvres
        if m.ok
    ]
    (pd.concat(frames) if frames else pd.DataFrame(columns=columns)).to_csv(path, index=False, float_format="%.6g")


def _plot(scored: _Scored, path: str) -> None:
    from pipeline.scoring.plots import plot_scores  # matplotlib only when a plot is asked for

    settings, study, design = scored.study.scoring, scored.study, scored.design
    units = amplitude_units(settings)
    panels = [
        [(_panel_title(scored.label(s), len(design.nes), spec.manoeuvre.name), s.manoeuvres[i]) for s in scored.ordered]
        for i, spec in enumerate(scored.evaluator.specs)
    ]
    plot_scores(
        panels,
        path,
        f"order {settings.order:g} amplitude, {units}",
        f"order {settings.order:g} frequency (Hz)",
        title=f"{study.name}, design {design.name} ({settings.method})",
    )
    if scored.robust:
        from pipeline.objectives.plots import plot_ensemble

        objective = scored.objective
        assert isinstance(objective, RobustAEAR)
        robust_path = path.rsplit(".", 1)[0] + "_robust.png"
        plot_ensemble(
            scored.results[-1],
            robust_path,
            objective.label,
            f"order {settings.order:g} amplitude, {units}",
            title=f"{study.name}, design {design.name}: {objective.label} over {objective.settings.draws} members",
        )
        print(f"wrote {path} and {robust_path}")


def _print_robust(objective, result) -> None:
    """The ensemble's figures: the statistic, mean ± std, P10 and the share of members with AEAR > 0."""
    s = objective.settings
    print(
        f"robust: {s.draws} members (kn ±{100 * s.kn_tolerance:g} %, cn ±{100 * s.cn_tolerance:g} %, "
        f"Jn ±{100 * s.Jn_tolerance:g} %, excitation x{s.excitation_range[0]:g}-{s.excitation_range[1]:g}, "
        f"seed {s.seed}); design scored by {objective.label}"
    )
    if not result.ok:
        print(f"robust: failed: {result.reason}")
        return
    stats = result.attrs["robust"]
    for m in objective.manoeuvres:
        print(
            f"{m:<26} {objective.label} {result.values[m]:.5g} {AEAR_UNITS}; mean {stats['mean'][m]:.5g} ± "
            f"{stats['std'][m]:.4g}, P10 {stats['p10'][m]:.5g}, AEAR > 0 in {100 * stats['positive_share'][m]:.0f} %"
            f" of members; nominal {result.aear[m]:.5g}"
        )
