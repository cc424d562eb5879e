"""Figures, summary.json and report.html of ``nes report`` (Figure API: no pyplot, no backend chosen)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pipeline.optimisation.names import SIMULATING, StageName
from pipeline.optimisation.results.report import StudyReport

STAGE_COLOURS = {
    StageName.EXPLORE: "#9ecae1",
    StageName.VERIFY: "#e6550d",
    StageName.REFINE: "#31a354",
    StageName.CONFIRM: "#756bb1",
}


def plot_design(score, objective, path: Path, dpi: int = 100) -> Path:
    """The exported design's spectra (and, robust, its members' band and AEAR histogram) from simulate_export."""
    amplitude = "order amplitude"
    if score.member_scores:
        from pipeline.objectives.plots import plot_ensemble

        return plot_ensemble(
            score,
            path,
            objective.label,
            amplitude,
            dpi=dpi,
            title=f"exported optimum: {objective.label} over {len(score.member_scores) - 1} members",
        )
    from pipeline.scoring.plots import plot_scores

    return plot_scores(
        [[(m.manoeuvre, m)] for m in score.nominal.manoeuvres], path, amplitude, title="exported optimum", dpi=dpi
    )


def _save(fig: Figure, path: Path, dpi: int) -> Path:
    fig.savefig(path, dpi=dpi)
    return path


def plot_convergence(report: StudyReport, path: Path, dpi: int = 100) -> Path:
    """Score against trial number by stage, the best so far, and the best of the exploration alone."""
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.subplots()
    done = report.complete.sort_values("number")
    for stage in SIMULATING:
        rows = done[done["stage"] == stage]
        if not rows.empty:
            ax.scatter(rows["number"], rows["score"], s=10, color=STAGE_COLOURS[stage], label=stage, zorder=2)
    ax.step(
        done["number"],
        np.fmax.accumulate(done["score"].to_numpy(dtype=float)),
        where="post",
        color="black",
        lw=1.3,
        label="best so far",
    )
    explore = done[done["stage"] == StageName.EXPLORE]
    if not explore.empty:
        ax.axhline(explore["score"].max(), color="#3182bd", ls="--", lw=1.0, label="best of the exploration")
    if report.confirmed and len(report.manoeuvres) == 1:
        m = report.manoeuvres[0]
        x0 = done["number"].max() + 1 if not done.empty else 0
        pts = [
            (x0 + k, c["value"][m])
            for k, c in enumerate(report.confirmed)
            if c.get("value", {}).get(m) is not None and not c.get("raced_out")  # on every member
        ]
        if pts:
            xs, ys = zip(*pts)
            ax.scatter(
                xs,
                ys,
                marker="D",
                s=22,
                color=STAGE_COLOURS[StageName.CONFIRM],
                label="confirm (re-scored on more members)",
                zorder=3,
            )
    ax.set_xlabel("trial number (simulated designs)")
    ax.set_ylabel(_score_label(report))
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"{report.name}: convergence", fontsize=10)
    return _save(fig, path, dpi)


def _score_label(report: StudyReport) -> str:
    if len(report.manoeuvres) > 1:
        return "compromise: min over manoeuvres of value / best"
    label = (report.export or {}).get("objective", {}).get("label", "objective")
    units = (report.export or {}).get("aear_units", "")
    return f"{label} ({units})" if units else label


def plot_surrogate(report: StudyReport, path: Path, dpi: int = 100, cross_validated=None) -> Path:
    """Left (with ``cross_validated``, from report.cross_validated): the surrogate's out-of-fold predictions
    against every simulated design; right: predicted against simulated value of every verified GA candidate.
    Both with the y = x line, R² (and bias)."""
    check = report.surrogate_check()
    panels = 2 if cross_validated is not None else 1
    fig = Figure(figsize=(5.5 * panels, 5), layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    if cross_validated is not None:
        simulated, predicted, r2 = cross_validated
        ax = axes[0]
        for i, m in enumerate(report.manoeuvres[: simulated.shape[1]]):
            ax.scatter(simulated[:, i], predicted[:, i], s=6, alpha=0.5, color=f"C{i}", label=m)
        _diagonal(ax)
        ax.set_title(f"cross-validated on {len(simulated)} simulated designs: R² {r2:.3f}", fontsize=9)
        ax.set_xlabel("simulated")
        ax.set_ylabel("out-of-fold prediction")
        ax.legend(fontsize=8)
    ax = axes[-1]
    rows = report.complete[(report.complete["stage"] == StageName.VERIFY) & report.complete["predicted"].notna()]
    for i, m in enumerate(report.manoeuvres):
        column = report.value_columns()[i]
        pred = [p[m] for p in rows["predicted"]]
        ax.scatter(rows[column], pred, s=18, color=f"C{i}", label=m)
    if not rows.empty:
        _diagonal(ax)
        r2 = "–" if check["r2"] is None else f"{check['r2']:.3f}"
        ax.set_title(f"{check['n']} verified GA candidates: R² {r2}, bias {check['bias']:+.4g}", fontsize=9)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no verified candidates", ha="center", transform=ax.transAxes)
    ax.set_xlabel("simulated")
    ax.set_ylabel("surrogate prediction")
    return _save(fig, path, dpi)


def _diagonal(ax) -> None:
    lo, hi = ax.get_xlim()
    ax.plot([lo, hi], [lo, hi], color="0.4", lw=0.9, ls="--", label="predicted = simulated")


def plot_importances(report: StudyReport, path: Path, dpi: int = 100) -> Path:
    """Horizontal bars of the fANOVA importances per manoeuvre (or the note why there are none)."""
    fig = Figure(figsize=(7, 3.8), layout="constrained")
    ax = fig.subplots()
    if report.importances:
        names = sorted({p for imp in report.importances.values() for p in imp})
        width = 0.8 / len(report.importances)
        for i, (m, imp) in enumerate(report.importances.items()):
            ax.barh(
                np.arange(len(names)) + i * width,
                [imp.get(p, 0.0) for p in names],
                height=width,
                color=f"C{i}",
                label=m,
            )
        ax.set_yticks(np.arange(len(names)) + 0.4 - width / 2, names)
        ax.set_xlabel("importance (share of the variance, fANOVA)")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, report.importance_note, ha="center", va="center", wrap=True, transform=ax.transAxes)
        ax.set_axis_off()
    return _save(fig, path, dpi)


def plot_designs(report: StudyReport, path: Path, dpi: int = 100) -> Path:
    """The simulated designs in (kn1, kn2) (log) and (Jn1, Jn2) coloured by score, the exported optimum marked,
    the inertia limit Jn1 + Jn2 = limit drawn."""
    fig = Figure(figsize=(11, 4.8), layout="constrained")
    axes = fig.subplots(1, 2)
    done = report.complete.sort_values("score")
    export = report.export
    planes = (("kn1", "kn2", "kn (N·m/rad³)", "kn"), ("Jn1_percent", "Jn2_percent", "Jn (% of J3)", "Jn_percent"))
    for ax, (x, y, unit, key) in zip(axes, planes):
        points = ax.scatter(done[x], done[y], c=done["score"], s=12, cmap="viridis")
        if export:
            ax.scatter(
                [export["nes"][0][key]],
                [export["nes"][1][key]],
                marker="*",
                s=260,
                color="#cb181d",
                edgecolors="black",
                zorder=3,
                label="exported optimum",
            )
        ax.set_xlabel(f"{x} — {unit}")
        ax.set_ylabel(f"{y} — {unit}")
    axes[0].set_xscale("log")
    axes[0].set_yscale("log")
    limit = (export or {}).get("inertia_limit_percent", 15.0)
    axes[1].plot([0, limit], [limit, 0], color="black", ls="--", lw=1.0, label=f"Jn1 + Jn2 = {limit:g} %")
    axes[1].set_xlim(0, limit * 1.02)
    axes[1].set_ylim(0, limit * 1.02)
    axes[1].legend(fontsize=8, loc="upper right")
    if not done.empty:
        fig.colorbar(points, ax=axes, label=_score_label(report))
    return _save(fig, path, dpi)


def plot_pareto(report: StudyReport, path: Path, dpi: int = 100) -> Path:
    """The first two manoeuvres' values of every design, the Pareto front (Optuna's best_trials) joined."""
    fig = Figure(figsize=(6, 5), layout="constrained")
    ax = fig.subplots()
    a, b = report.value_columns()[:2]
    done = report.complete
    ax.scatter(done[a], done[b], s=10, color="0.6", label="simulated designs")
    front = done[done["number"].isin(report.pareto)].sort_values(a)
    ax.plot(front[a], front[b], "o-", color="#cb181d", ms=5, label="Pareto front")
    if report.export:
        m = report.manoeuvres
        ax.scatter(
            [report.export["value"][m[0]]],
            [report.export["value"][m[1]]],
            marker="*",
            s=260,
            color="#cb181d",
            edgecolors="black",
            zorder=3,
            label="exported (compromise)",
        )
    ax.set_xlabel(report.manoeuvres[0])
    ax.set_ylabel(report.manoeuvres[1])
    ax.legend(fontsize=8)
    return _save(fig, path, dpi)


def plot_robust(report: StudyReport, path: Path, dpi: int = 100) -> Path:
    """The export's robust figures per manoeuvre (the members' own values are not stored: ``nes evaluate``
    with the design draws their histogram)."""
    export = report.export
    assert export is not None and export["robust"] is not None, "drawn for a robust export only"
    r = export["robust"]
    fig = Figure(figsize=(7, 1.2 + 1.1 * len(export["manoeuvres"])), layout="constrained")
    ax = fig.subplots()
    for k, m in enumerate(export["manoeuvres"]):
        y = -k
        ax.errorbar(
            [r["mean"][m]],
            [y + 0.15],
            xerr=[r["std"][m]],
            fmt="o",
            color="#08519c",
            capsize=4,
            label="members' mean ± std" if k == 0 else None,
        )
        ax.plot([r["p10"][m]], [y], "v", color="#e6550d", label="P10" if k == 0 else None)
        ax.plot([export["aear"][m]], [y], "ks", label="nominal AEAR" if k == 0 else None)
        oos = r["out_of_sample"]["value"].get(m)
        if oos is not None:
            ax.errorbar(
                [oos],
                [y - 0.15],
                xerr=[r["out_of_sample"]["stderr"].get(m) or 0.0],
                fmt="D",
                color="#756bb1",
                capsize=4,
                label="out of sample ± stderr" if k == 0 else None,
            )
    ax.set_yticks([-k for k in range(len(export["manoeuvres"]))], export["manoeuvres"])
    ax.set_xlabel(f"AEAR ({export.get('aear_units', '')})")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{r['statistic']} on {r['draws']} members", fontsize=9)
    return _save(fig, path, dpi)


def plot_slices(slices: list[dict], manoeuvres: list[str], path: Path, dpi: int = 100) -> Path:
    """report.slices: per parameter, the objective's relative change (%) for each one-at-a-time change."""
    changes = [s for s in slices if s["change"] != "optimum"]
    fig = Figure(figsize=(7, 0.6 + 0.32 * len(changes) * len(manoeuvres)), layout="constrained")
    ax = fig.subplots()
    labels = []
    for k, s in enumerate(changes):
        for j, m in enumerate(manoeuvres):
            y = -(k * len(manoeuvres) + j)
            rel = s["relative"][m]
            outside = s["beyond_bounds"] or s["over_limit"]
            if rel is None:
                ax.plot([0.0], [y], "kx")
            else:
                colour = "#31a354" if rel > 0 else "#de2d26"
                ax.barh([y], [100 * rel], color=colour, hatch="//" if outside else None, edgecolor="k", linewidth=0.4)
            labels.append(f"{s['parameter']} {s['change']}" + (f" ({m})" if len(manoeuvres) > 1 else ""))
    ax.set_yticks([-i for i in range(len(labels))], labels, fontsize=8)
    ax.axvline(0.0, color="k", linewidth=0.8)
    ax.set_xlabel("change of the objective from the optimum's (%)")
    ax.set_title("one parameter at a time (× failed; hatched: outside the space)", fontsize=9)
    return _save(fig, path, dpi)


__all__ = [
    "STAGE_COLOURS",
    "plot_convergence",
    "plot_design",
    "plot_designs",
    "plot_importances",
    "plot_pareto",
    "plot_robust",
    "plot_slices",
    "plot_surrogate",
]
