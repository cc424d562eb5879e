"""The optimum table's formats: a study's optimal NES table in the form of the paper's Table 2.

``stages.export.optimum`` builds the table as a dict (the JSON form; its fields, the export's contract, are
listed once, in docs/optimisation.md, "Export format").  kn in N·m/rad³, Jn in % of the gearbox input-shaft
inertia J3, cn in N·m·s/rad.  ``to_markdown``, ``to_csv`` (one row per NES, the study-level figures repeated
on each row) and ``to_json`` render it; ``from_csv`` and ``from_json`` read the last two back.
"""

from __future__ import annotations

import csv
import io
import json
import math

from pipeline.scoring.evaluate import AEAR_UNITS

FORMATS = ("md", "csv", "json")
_CSV_NES = ("nes", "kn_N_m_per_rad3", "Jn_percent_of_J3", "cn_N_m_s_per_rad")
_CSV_STUDY = (
    "objective",
    "inertia_percent",
    "inertia_limit_percent",
    "study",
    "trial",
    "stage",
    "surrogate_cv_r2",
    "surrogate_cv_rmse",
)


def _fmt(value, spec=".4g") -> str:
    return "—" if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def to_json(table: dict) -> str:
    return json.dumps(table, indent=1, allow_nan=False) + "\n"


def from_json(text: str) -> dict:
    return json.loads(text)


def _robust_lines(table: dict, units: str) -> list[str]:
    r = table["robust"]
    check = r["out_of_sample"]
    lines = [
        f"- robust objective: {r['statistic']} over common-random-number members (manufacturing tolerances "
        f"and excitation, see docs/robustness.md): {r['search_draws']} per design in the search"
        + (f", the best {r['confirmed']} re-scored on {r['draws']}" if r.get("confirmed") else "")
        + (f" ({r['confirm_raced_out']} more stopped early by racing)" if r.get("confirm_raced_out") else "")
    ]
    for m in table["manoeuvres"]:
        oos = check["value"].get(m)
        err = check["stderr"].get(m)
        shift = (
            f", {100 * (oos / r['value'][m] - 1):+.1f} % from in-sample" if oos is not None and r["value"][m] else ""
        )
        search = f" (search: {_fmt(r['search_value'][m], '.5g')} on {r['search_draws']})" if r.get("confirmed") else ""
        lines.append(
            f"- {m}: {r['statistic']} {_fmt(r['value'][m], '.5g')} {units} on {r['draws']} members{search}; "
            f"mean {_fmt(r['mean'][m], '.5g')}"
            f" ± {_fmt(r['std'][m], '.4g')} (std), P10 {_fmt(r['p10'][m], '.5g')}; nominal AEAR "
            f"{_fmt(table['aear'][m], '.5g')}; out of sample ({check['draws']} fresh members): "
            f"{_fmt(oos, '.5g')} ± {_fmt(err, '.3g')} (standard error){shift}"
        )
    if check.get("failure"):
        lines.append(f"- out-of-sample check FAILED: {check['failure']}")
    return lines


def edges_text(at_bounds: list[dict]) -> str:
    """The export's ``at_bounds`` as a sentence: which parameters sit at which [search] bound."""
    named = [
        f"{e['parameter']} at its {e['bound']} bound {e['limit']:.4g}"
        if e["parameter"] != "inertia"
        else f"the total inertia at its limit {e['limit']:g} % of J3"
        for e in at_bounds
    ]
    return (
        f"AT THE EDGE of the search space: {', '.join(named)} (within 1 % of the range): the optimum may lie "
        'beyond, widening [search] could pay (docs/optimisation.md, "Edges of the space")'
    )


def to_markdown(table: dict) -> str:
    units = table.get("aear_units", AEAR_UNITS)
    label = table["objective"]["label"]
    lines = [
        f"Optimal NES of study {table['study']} (Table 2 form), on {', '.join(table['manoeuvres'])}",
        "",
        "| NES | kn (N·m/rad³) | Jn (% of J3) | cn (N·m·s/rad) |",
        "| --- | --- | --- | --- |",
    ]
    for i, nes in enumerate(table["nes"], start=1):
        lines.append(f"| {i} | {nes['kn']:.4g} | {nes['Jn_percent']:.3f} | {nes['cn']:.4g} |")
    lines.append("")
    if table.get("robust"):
        lines += _robust_lines(table, units)
    lines += _value_lines(table, units, label)
    lines += _quality_lines(table, units)
    return "\n".join(lines) + "\n"


def _value_lines(table: dict, units: str, label: str) -> list[str]:
    """The optimum's values per manoeuvre, its inertia and where it comes from."""
    lines = []
    for m, v in table["value"].items():
        explored = table.get("best_explored", {}).get(m)
        predicted = (table.get("predicted") or {}).get(m)
        model = "trust-region model" if table["source"].get("stage") == "refine" else "surrogate"
        extra = f"; {model} predicted {_fmt(predicted, '.6g')}" if predicted is not None else ""
        lines.append(f"- {label} {m}: {_fmt(v, '.6g')} {units} (best explored {_fmt(explored, '.6g')}{extra})")
    lines.append(
        f"- total NES inertia: {table['inertia_percent']:.3f} % of J3 (limit {table['inertia_limit_percent']:g} %)"
    )
    if table.get("at_bounds"):
        lines.append(f"- {edges_text(table['at_bounds'])}")
    src = table["source"]
    lines.append(
        f"- design: trial {src['trial']}, {src['stage']}"
        + (f" iteration {src['iteration']}" if src.get("iteration") is not None else "")
        + " (a simulated design, not a prediction)"
    )
    return lines


def _quality_lines(table: dict, units: str) -> list[str]:
    """The surrogate's quality, its error on the verified candidates, the compromise and the environment."""
    lines = []
    s = table.get("surrogate")
    if s:
        verdict = "accepted" if s["accepted"] else f"BELOW the quality bar R² ≥ {s['min_r2']:g}"
        lines.append(
            f"- surrogate (MLP, iteration {s['iteration']}): cross-validated R² {_fmt(s['cv_r2'], '.3f')}, "
            f"RMSE {_fmt(s['cv_rmse'], '.4g')} {units} on {s['n_train']} trials, {verdict}"
        )
    e = table.get("verify_error") or {}
    if e.get("n"):
        lines.append(
            f"- surrogate vs simulation on {e['n']} verified candidates: RMSE {_fmt(e['rmse'], '.4g')}, "
            f"mean (predicted − simulated) {_fmt(e['bias'], '.4g')} {units}"
        )
    if table.get("simulations"):
        lines.append(f"- {cost_text(table['simulations'])}")
    if table.get("compromise"):
        lines.append(f"- compromise: {table['compromise']}")
    env = table.get("environment") or {}
    if env.get("fingerprint"):
        processes = env.get("processes", [])
        others = f"; {len(processes)} environments wrote trials: {', '.join(processes)}" if len(processes) > 1 else ""
        lines.append(f"- environment: {environment_text(env['hash'], env['fingerprint'])}{others}")
    return lines


def cost_text(cost: dict) -> str:
    """A study's simulations (``runtime.counts.simulation_cost``) in one line: per stage, and what racing saved."""
    parts = ", ".join(f"{stage} {n}" for stage, n in cost["per_stage"].items())
    raced = (
        f"; racing stopped {cost['raced_out']} designs early and saved {100 * cost['saved_share']:.0f} % of "
        f"{cost['unraced']}"
        if cost["raced_out"]
        else ""
    )
    return f"simulations: {cost['total']} ({parts or 'none yet'}){raced}"


def environment_text(digest: str, env: dict) -> str:
    """An environment fingerprint in one line: its hash, the numerical packages, the CPU."""
    packages = ", ".join(
        f"{k} {env[k]}" for k in ("python", "numpy", "scipy", "numba", "scikit-learn", "optuna") if env.get(k)
    )
    return f"{digest} ({packages}; {env.get('cpu_model')}, {env.get('llvm_cpu')})"


def to_csv(table: dict) -> str:
    """One row per NES; the study-level figures (nominal AEAR and the objective's value per manoeuvre, with a
    robust objective its out-of-sample value) repeated on each row."""
    names = table["manoeuvres"]
    robust = table.get("robust")
    value_columns = [f"value_{m}" for m in names]
    robust_columns = (
        [f"{k}_{m}" for k in ("mean", "std", "p10", "out_of_sample", "out_of_sample_stderr") for m in names]
        if robust
        else []
    )
    s = table.get("surrogate") or {}
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*_CSV_NES, *[f"aear_{m}" for m in names], *value_columns, *robust_columns, *_CSV_STUDY])
    figures = [*[table["aear"][m] for m in names], *[table["value"][m] for m in names]]
    if robust:
        check = robust["out_of_sample"]
        figures += [robust[k][m] for k in ("mean", "std", "p10") for m in names]
        figures += [check[k][m] for k in ("value", "stderr") for m in names]
    study = [
        table["objective"]["name"],
        repr(table["inertia_percent"]),
        repr(table["inertia_limit_percent"]),
        table["study"],
        table["source"]["trial"],
        table["source"]["stage"],
        "" if s.get("cv_r2") is None else repr(s["cv_r2"]),
        "" if s.get("cv_rmse") is None else repr(s["cv_rmse"]),
    ]
    for i, nes in enumerate(table["nes"], start=1):
        writer.writerow(
            [
                i,
                repr(nes["kn"]),
                repr(nes["Jn_percent"]),
                repr(nes["cn"]),
                *["" if v is None else repr(v) for v in figures],
                *study,
            ]
        )
    return out.getvalue()


def from_csv(text: str) -> dict:
    """The NES table, nominal AEAR and objective value per manoeuvre and inertia of a CSV export."""
    rows = list(csv.DictReader(io.StringIO(text)))
    if not rows:
        raise ValueError("CSV export holds no NES row")
    first = rows[0]
    manoeuvres = [c[len("aear_") :] for c in first if c.startswith("aear_")]
    return {
        "study": first["study"],
        "manoeuvres": manoeuvres,
        "nes": [
            {
                "kn": float(r["kn_N_m_per_rad3"]),
                "Jn_percent": float(r["Jn_percent_of_J3"]),
                "cn": float(r["cn_N_m_s_per_rad"]),
            }
            for r in rows
        ],
        "aear": {m: float(first[f"aear_{m}"]) for m in manoeuvres},
        "value": {m: float(first[f"value_{m}"]) for m in manoeuvres},
        "objective": first["objective"],
        "inertia_percent": float(first["inertia_percent"]),
        "inertia_limit_percent": float(first["inertia_limit_percent"]),
        "source": {"trial": int(first["trial"]), "stage": first["stage"]},
        "surrogate_cv_r2": float(first["surrogate_cv_r2"]) if first["surrogate_cv_r2"] else None,
    }


def to_supplier(table: dict) -> str:
    """The supplier sheet (Markdown): per NES the nominal values with the tolerances the study assumed, Jn in
    % of J3 and kg·m², what a built unit is expected to deliver, the added inertia against its limit and the
    study's identity.  From the stored JSON export (``build``: J3, tolerances, fingerprint)."""
    build, robust = table["build"], table.get("robust")
    tol = build["tolerances"] or {"kn": 0.0, "Jn": 0.0, "cn": 0.0}
    J3 = build["J3_kg_m2"]
    gears = sorted(set(J3.values()))
    lines = [
        f"# NES specification: study {table['study']}",
        "",
        f"{len(table['nes'])} cubic nonlinear energy sinks, each in parallel to the clutch (Targeted energy transfer "
        "and modal energy redistribution in automotive drivetrains, Eq. 9-14): a rotor of inertia Jn coupled to "
        "the clutch disc by a cubic spring, torque kn·Δθ³, and a linear damper, torque cn·Δθ̇.",
        "",
        "Nominal values, and in brackets the range the study assumed a built unit's value within:",
        "",
        "| NES | kn (N·m/rad³) | Jn (% of J3) | Jn (kg·m²) | cn (N·m·s/rad) |",
        "| --- | --- | --- | --- | --- |",
    ]

    def span(value: float, share: float, spec: str) -> str:
        return f"{value:{spec}}" + (f" ({value * (1 - share):{spec}}–{value * (1 + share):{spec}})" if share else "")

    for i, nes in enumerate(table["nes"], start=1):
        kg = " / ".join(span(nes["Jn_percent"] / 100 * j, tol["Jn"], ".4g") for j in gears)
        lines.append(
            f"| {i} | {span(nes['kn'], tol['kn'], '.4g')} | {span(nes['Jn_percent'], tol['Jn'], '.3f')} | {kg} | "
            f"{span(nes['cn'], tol['cn'], '.4g')} |"
        )
    lines += [
        "",
        f"- J3, the gearbox input-shaft inertia: {', '.join(f'{j:.4g} kg·m²' for j in gears)}"
        + (f" ({', '.join(f'{m}: {v:.4g}' for m, v in J3.items())})" if len(gears) > 1 else ""),
        f"- total added inertia: {table['inertia_percent']:.3f} % of J3 (limit {table['inertia_limit_percent']:g} %)",
    ]
    if build["tolerances"] is None:
        lines.append(
            "- tolerances: none assumed (a nominal study: the figures below are of the exact design, not of a "
            "built unit; a robust study, [robustness] draws > 0, gives them for tolerances)"
        )
    else:
        lo, hi = build["excitation_range"]
        lines.append(
            f"- tolerances assumed, uniform: kn ±{100 * tol['kn']:g} %, Jn ±{100 * tol['Jn']:g} %, cn "
            f"±{100 * tol['cn']:g} %, with the engine's excitation ×{lo:g}–{hi:g}"
        )
    units = table.get("aear_units", AEAR_UNITS)
    for m in table["manoeuvres"]:
        if robust:
            check = robust["out_of_sample"]
            lines.append(
                f"- expected of a built unit on {m}: mean AEAR {_fmt(robust['mean'][m], '.5g')} {units}, P10 "
                f"{_fmt(robust['p10'][m], '.5g')} (90 % of units do better) over {robust['draws']} members; on "
                f"{check['draws']} fresh members {robust['statistic']} {_fmt(check['value'].get(m), '.5g')} ± "
                f"{_fmt(check['stderr'].get(m), '.3g')}"
            )
        else:
            lines.append(f"- AEAR of the nominal design on {m}: {_fmt(table['aear'][m], '.5g')} {units}")
    if table.get("at_bounds"):
        lines.append(f"- {edges_text(table['at_bounds'])}")
    env = table.get("environment") or {}
    lines += [
        f"- study: {table['study']}, configuration fingerprint {build['config_hash']}, trial {table['source']['trial']}"
        + (f"; environment {env['hash']}" if env.get("hash") else ""),
    ]
    return "\n".join(lines) + "\n"


RENDER = {"md": to_markdown, "csv": to_csv, "json": to_json}

__all__ = [
    "FORMATS",
    "RENDER",
    "cost_text",
    "environment_text",
    "from_csv",
    "from_json",
    "to_csv",
    "to_json",
    "to_supplier",
    "to_markdown",
]
