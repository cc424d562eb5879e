"""``nes report``'s page: a stored study's figures drawn, its summary.json and its self-contained report.html."""

from __future__ import annotations

import html
import json
from pathlib import Path

from pipeline.html_report import figure, head, table
from pipeline.optimisation.results.figures import (
    plot_convergence,
    plot_design,
    plot_designs,
    plot_importances,
    plot_pareto,
    plot_robust,
    plot_slices,
    plot_surrogate,
)
from pipeline.optimisation.results.optimum_table import environment_text, to_markdown
from pipeline.optimisation.results.report import StudyReport

FIGURES = {
    "convergence.png": "Convergence: every simulated design's score by trial number, coloured by stage",
    "surrogate.png": "Surrogate check: out-of-fold predictions against every simulated design (cross-validated "
    "again on what is stored now) and predicted against simulated on the verified GA candidates",
    "importances.png": "Parameter importances (fANOVA, Optuna)",
    "designs.png": "Explored designs in the (kn1, kn2) and (Jn1, Jn2) planes, coloured by score",
    "pareto.png": "Several manoeuvres: the objectives of every design and the Pareto front",
    "robust.png": "The exported design's robust figures: nominal, members' mean ± std and P10, out of sample",
    "slices.png": "Slices through the optimum: the objective on the study's members with one parameter changed "
    "(kn, cn ×/÷ 3; Jn ± 2 points of J3), against the optimum's; hatched: beyond a [search] bound or the inertia "
    "limit",
    "design.png": "The exported design simulated again: its order spectra, locked against active (with a robust "
    "objective the members' median and P10–P90 band), and the histogram of its members' AEAR",
}


def write_report(
    report: StudyReport, out_dir: str | Path, dpi: int = 100, simulated=None, cross_validated=None, slices=None
) -> dict[str, Path]:
    """DIR/report.html (figures embedded), the PNGs and summary.json; returns their paths.  ``simulated``: the
    (ObjectiveScore, Objective) of simulate_export, drawn as design.png and compared with the export;
    ``cross_validated``: report.cross_validated's arrays, the surrogate figure's left panel; ``slices``:
    report.slices' changes, slices.png and summary.json's ``slices``."""
    out = Path(out_dir)
    out.mkdir(exist_ok=True)
    figures = {
        "convergence.png": plot_convergence(report, out / "convergence.png", dpi),
        "surrogate.png": plot_surrogate(report, out / "surrogate.png", dpi, cross_validated),
        "importances.png": plot_importances(report, out / "importances.png", dpi),
        "designs.png": plot_designs(report, out / "designs.png", dpi),
    }
    if report.pareto and len(report.manoeuvres) > 1:
        figures["pareto.png"] = plot_pareto(report, out / "pareto.png", dpi)
    if report.export and report.export.get("robust"):
        figures["robust.png"] = plot_robust(report, out / "robust.png", dpi)
    summary = report.summary()
    if cross_validated is not None:
        summary["cross_validation"] = {"n": len(cross_validated[0]), "r2": cross_validated[2]}
    if simulated is not None:
        score, objective = simulated
        figures["design.png"] = plot_design(score, objective, out / "design.png", dpi)
        summary["simulated"] = {
            "value": score.values,
            "aear": score.aear,
            "ok": score.ok,
            "members": len(score.member_scores or [1]) - 1,
        }
    if slices:
        figures["slices.png"] = plot_slices(slices, report.manoeuvres, out / "slices.png", dpi)
        summary["slices"] = slices
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
    paths = {**figures, "summary.json": out / "summary.json"}
    paths["report.html"] = _write_html(report, summary, figures, out / "report.html")
    return paths


_TIMING_COLUMNS = [
    ("stage", "stage", ""),
    ("trials", "trials", "d"),
    ("first_start", "first start", ""),
    ("last_complete", "last complete", ""),
    ("wall_s", "wall (s)", ".1f"),
    ("trial_s", "summed trial durations (s; the designs of a batch each count its time)", ".1f"),
]


_SLICE_COLUMNS = [("design", "design", ""), ("value", "objective", ""), ("relative", "change", ""), ("note", "", "")]


def _slice_rows(slices: list[dict]) -> list[dict]:
    def each(values: dict, spec: str, unit: str = "") -> str:
        return ", ".join("failed" if v is None else format(v, spec) + unit for v in values.values())

    return [
        {
            "design": "optimum" if s["change"] == "optimum" else f"{s['parameter']} {s['change']}",
            "value": each(s["value"], ".5g"),
            "relative": ""
            if s["change"] == "optimum"
            else each({m: None if v is None else 100 * v for m, v in s["relative"].items()}, "+.1f", " %"),
            "note": ", ".join(
                n
                for n, on in (
                    ("beyond a [search] bound", s["beyond_bounds"]),
                    ("over the inertia limit", s["over_limit"]),
                )
                if on
            ),
        }
        for s in slices
    ]


def _write_html(report: StudyReport, summary: dict, figures: dict[str, Path], path: Path) -> Path:
    esc = html.escape
    parts = [
        head(f"Study report: {report.name}"),
        f"<h1>Study report — {esc(report.name)}</h1>",
        _overview(report, summary),
    ]
    if report.export:
        parts += ["<h2>Exported optimum (Table 2 form)</h2>", f"<pre>{esc(to_markdown(report.export))}</pre>"]
    else:
        parts.append("<p>No export yet: the study's stages are not done (`nes study launch` finishes them).</p>")
    parts += [figure(figures[name], name, caption) for name, caption in FIGURES.items() if name in figures]
    if report.importance_note:
        parts.append(f"<p>{esc(report.importance_note)}</p>")
    if "simulated" in summary:
        again, exported = summary["simulated"], (report.export or {}).get("value", {})
        values = ", ".join(f"{esc(m)} {_num(v)} (exported {_num(exported.get(m))})" for m, v in again["value"].items())
        parts.append(f"<p>The exported design simulated again ({again['members']} members): {values}.</p>")
    if "slices" in summary:
        parts += ["<h2>Slices through the optimum</h2>", table(_slice_rows(summary["slices"]), _SLICE_COLUMNS)]
    env = summary["environment"]
    timing = [{"stage": stage, **t} for stage, t in summary["timings"]["stages"].items()]
    parts += [
        "<h2>Timings</h2>",
        table(timing, _TIMING_COLUMNS),
        "<h2>Environment</h2>",
        f"<p>{esc(environment_text(env['hash'], env['fingerprint']) if env.get('fingerprint') else 'not recorded')}"
        f"; environments that wrote trials: {esc(', '.join(env.get('processes', [])) or '–')}</p>",
        "<h2>Configuration</h2>",
        f"<p>{esc(report.config_path)} (fingerprint {esc(report.config_hash)})</p>",
        f"<pre>{esc(report.config_text)}</pre>",
        "</body></html>",
    ]
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


def _overview(report: StudyReport, summary: dict) -> str:
    """The report's first paragraph (stage, trials, best scores, the surrogate's check) and the trials per stage."""
    esc = html.escape
    best, explore, check = summary["best"], summary["best_explore"], summary["surrogate_check"]
    counts = [{"stage": stage, **states} for stage, states in summary["stage_counts"].items()]
    states = sorted({s for c in summary["stage_counts"].values() for s in c})
    return "\n".join(
        [
            f"<p>Storage {esc(report.storage)}; stage <b>{esc(report.status)}</b>; {summary['trials']} trials on "
            f"{esc(', '.join(report.manoeuvres))}. Best score {_num(best and best['score'])} (trial "
            f"{best['trial'] if best else '–'}); best of the exploration alone {_num(explore and explore['score'])}"
            f". Surrogate on {check['n']} verified candidates: R² {_num(check['r2'], '.3f')}, bias (predicted − "
            f"simulated) {_num(check['bias'])}, RMSE {_num(check['rmse'])}.</p>",
            "<h2>Trials per stage</h2>",
            table(counts, [("stage", "stage", "")] + [(s, s, "d") for s in states]),
        ]
    )


def _num(value, spec: str = ".5g") -> str:
    return "–" if value is None else format(value, spec)


__all__ = ["FIGURES", "write_report"]
