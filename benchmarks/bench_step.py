"""Does a longer integration step move the robust statistic the study optimises by more than its standard error?

    .venv/bin/python benchmarks/bench_step.py [--draws 64] [--seed 20261215] [--steps 3000 4000 6000 12000 24000]
                                              [--designs table2 export regular chaotic] [--json]

For each design and each active-model step dt = 1/N s (``--steps`` N; the shipped study's, and SolverSettings',
default is 1/6000 s), the study's robust statistic ([robustness] statistic, the mean AEAR as shipped) on the SAME
``--draws`` members (``make_objective(study).with_draws(draws, seed)``: one scrambled Sobol sequence, so the
members' tolerances and excitation factors do not depend on dt — checked below), its standard error, and
(v_dt − v_ref) / se_ref against the shortest step (1/24000 s by default).  Also the paired standard error of the
members' differences (common random numbers: small for a regular design, ~√2·σ/√n once the trajectories
decorrelate), the nominal AEAR (member 0, one trajectory) and the wall time of one robust evaluation
(1 + draws simulations, both models, one design per call, two cores).

The locked model is stepped at the output interval 1/fs_hz, which must be a whole multiple of dt: a step
for which 1/(fs_hz·dt) is not whole (1/3000 s at the shipped 2000 Hz) is run at ``--fallback-fs`` (1000 Hz)
and compared with the reference step at that same output rate, so the comparison is of the step alone.

The designs: the study's [study] design (paper Table 2); the shipped robust study's exported optimum
(docs/figures/report/summary.json); a regular one (soft NESs, its AEAR unchanged to 0.01 under 1e-6 changes
of kn); a chaotic one (bench_environments.py's nominal optimum, in the corner kn → 1e7, cn → 1e-4 where
docs/benchmarks.md finds the AEAR chaotic: its nominal AEAR moves by 10 % under 1e-6 changes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
SEED = 20261215  # the fresh members of bench_robust.py and bench_environments.py
STEPS = (3000, 4000, 6000, 12000, 24000)  # dt = 1/N s
TOLERANCE = 0.25  # |v_dt − v_ref| / se_ref counted as unchanged
DESIGNS = {
    "table2": None,  # the study's [study] design (paper Table 2)
    "export": (  # the shipped robust study's exported optimum (docs/figures/report/summary.json)
        [1.0e7, 1.0e7],
        [8.644362508870582, 5.854507215999368],
        [0.0001952491887654463, 0.00015508407271937942],
    ),
    "regular": ([1.0e4, 3.0e4], [6.0, 6.0], [3.0e-3, 3.0e-3]),
    "chaotic": ([3.46e5, 9.25e6], [4.95, 6.51], [8.7e-4, 1.0e-4]),
}


def progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def output_rate(n: int, fs_hz: float, fallback_fs: float) -> float:
    """The study's output rate if 1/(fs_hz·dt) = n/fs_hz is whole, else ``fallback_fs`` (which must be)."""
    from pipeline.solvers.settings import SolverSettings

    for fs in (fs_hz, fallback_fs):
        try:
            SolverSettings(dt_s=1.0 / n, fs_hz=fs)  # 1/(fs·dt) must be whole
            return fs
        except ValueError:
            pass
    sys.exit(f"bench_step: dt = 1/{n} s is a whole fraction of neither 1/{fs_hz:g} nor 1/{fallback_fs:g} s")


def objective_at(study, n: int, fs_hz: float, draws: int, seed: int):
    from pipeline.objectives import make_objective

    solver = dataclasses.replace(study.solver, dt_s=1.0 / n, fs_hz=fs_hz)
    return make_objective(dataclasses.replace(study, solver=solver)).with_draws(draws, seed)


def member_key(objective, design) -> list:
    return [(tuple((n.kn, n.Jn_percent, n.cn) for n in d.nes), f) for d, f in objective.members(design)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--draws", type=int, default=64, help="members of the statistic (default 64)")
    parser.add_argument("--seed", type=int, default=SEED, help=f"their Sobol scrambling seed (default {SEED})")
    parser.add_argument("--steps", type=int, nargs="+", default=list(STEPS), help="dt = 1/N s for each N")
    parser.add_argument("--designs", nargs="+", choices=list(DESIGNS), default=list(DESIGNS))
    parser.add_argument("--fallback-fs", type=float, default=1000.0, help="output rate where 1/(fs·dt) is not whole")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    from pipeline.config import load_study
    from pipeline.model.nes import Design
    from pipeline.objectives.robust import standard_error
    from pipeline.solvers.settings import SolverSettings

    t_start = time.perf_counter()
    study = load_study(STUDY)
    manoeuvre = study.manoeuvre_names[0]
    steps = sorted(set(args.steps))  # longest first (smallest N)
    ref_n = steps[-1]
    designs = {
        name: study.design if DESIGNS[name] is None else Design.from_arrays(*DESIGNS[name], name)
        for name in args.designs
    }
    runs = {(n, output_rate(n, study.solver.fs_hz, args.fallback_fs)) for n in steps}
    runs |= {(ref_n, fs) for _n, fs in runs}  # the reference step at every output rate used
    runs_sorted = sorted(runs, key=lambda r: (r[1] != study.solver.fs_hz, r[0]))

    # The members must not depend on the step: the same (kn, Jn, cn, excitation) at every (dt, fs).
    objectives = {r: objective_at(study, r[0], r[1], args.draws, args.seed) for r in runs_sorted}
    first = objectives[runs_sorted[0]]
    same_members = all(
        member_key(o, d) == member_key(first, d) and o.settings == first.settings
        for o in objectives.values()
        for d in designs.values()
    )
    if not same_members:
        sys.exit("bench_step: the members differ between steps: no common random numbers")
    statistic, quantile, sseed = first.settings.statistic, first.settings.quantile, first.settings.seed

    progress(
        f"{len(designs)} designs × {len(runs_sorted)} (step, output rate) pairs × {1 + args.draws} simulations; "
        f"members identical at every step: {same_members}"
    )
    warm = objective_at(study, 6000, study.solver.fs_hz, 2, args.seed)
    warm.evaluate(list(designs.values()))  # load (or compile) the kernels, untimed
    progress(f"kernels loaded in {time.perf_counter() - t_start:.1f} s")

    results: dict[str, dict] = {name: {} for name in designs}
    for n, fs in runs_sorted:
        objective = objectives[(n, fs)]
        for name, design in designs.items():
            t0 = time.perf_counter()
            score = objective.evaluate([design])[0]
            seconds = time.perf_counter() - t0
            members = score.members[manoeuvre]
            row = {
                "dt_s": 1.0 / n,
                "fs_hz": fs,
                "ok": score.ok,
                "reason": score.reason,
                "value": score.values[manoeuvre],
                "stderr": standard_error(members, statistic, quantile, sseed) if score.ok else math.nan,
                "nominal": score.aear[manoeuvre],
                "seconds": seconds,
                "members": members,
            }
            results[name][f"1/{n}@{fs:g}"] = row
            progress(
                f"  dt 1/{n} s, fs {fs:g} Hz, {name}: {row['value']:.2f} ± {row['stderr']:.2f} "
                f"(nominal {row['nominal']:.2f}) in {seconds:.2f} s{'' if score.ok else ' FAILED: ' + score.reason}"
            )

    # Each step against the reference step at the same output rate.
    table: dict[str, list[dict]] = {}
    for name in designs:
        rows = []
        for n, fs in runs_sorted:  # each step at its output rate, then the reference at the fallback rate
            r, ref = results[name][f"1/{n}@{fs:g}"], results[name][f"1/{ref_n}@{fs:g}"]
            ok = r["ok"] and ref["ok"]
            diff = r["members"] - ref["members"]
            rows.append(
                {
                    "step": f"1/{n}",
                    "primary": fs == output_rate(n, study.solver.fs_hz, args.fallback_fs),
                    "dt_s": 1.0 / n,
                    "fs_hz": fs,
                    "ok": r["ok"],
                    "reason": r["reason"],
                    "value": r["value"],
                    "stderr": r["stderr"],
                    "nominal": r["nominal"],
                    "ref_value": ref["value"],
                    "ref_stderr": ref["stderr"],
                    "delta_over_se_ref": (r["value"] - ref["value"]) / ref["stderr"] if ok else math.nan,
                    "paired_se": float(diff.std(ddof=1) / math.sqrt(len(diff))) if ok else math.nan,
                    "seconds": r["seconds"],
                }
            )
        table[name] = rows
    within = [
        n
        for n in steps[:-1]
        if all(
            abs(r["delta_over_se_ref"]) <= TOLERANCE  # NaN (failed) is not within
            for d in designs
            for r in table[d]
            if r["primary"] and r["step"] == f"1/{n}"
        )
    ]
    longest = within[0] if within else None
    default_n = round(1.0 / SolverSettings().dt_s)
    total_s = time.perf_counter() - t_start
    figures = {
        "study": str(STUDY.relative_to(ROOT)),
        "statistic": first.label,
        "draws": args.draws,
        "seed": args.seed,
        "members_identical_across_steps": same_members,
        "default_dt_s": SolverSettings().dt_s,
        "study_dt_s": study.solver.dt_s,
        "reference_step": f"1/{ref_n}",
        "tolerance_se": TOLERANCE,
        "designs": {
            name: {"nes": [dataclasses.asdict(n) for n in designs[name].nes], "steps": rows}
            for name, rows in table.items()
        },
        "longest_step_within_tolerance": f"1/{longest}" if longest else None,
        "total_s": total_s,
    }
    if args.json:
        print(json.dumps(figures, indent=1))
        return
    print(
        f"{first.label} of {STUDY.name} on the same {args.draws} members (seed {args.seed}; identical at every step: "
        f"{same_members}); default step 1/{default_n} s (SolverSettings and the study's [solver]: "
        f"{study.solver.dt_s:.6g} s); reference 1/{ref_n} s"
    )
    for name, rows in table.items():
        nes = ", ".join(f"({n.kn:.3g}, {n.Jn_percent:.3g} %, {n.cn:.3g})" for n in designs[name].nes)
        print(f"\n{name}: kn, Jn, cn = {nes}")
        print(
            f"  {'step (s)':<9} {'fs (Hz)':>7} {'value':>9} {'± s.e.':>7} {'Δ/se_ref':>9} {'paired s.e.':>11} "
            f"{'nominal':>9} {'s/eval':>7}"
        )
        for r in rows:
            if not r["ok"]:
                print(f"  {r['step']:<9} {r['fs_hz']:>7g} FAILED: {r['reason']}  ({r['seconds']:.2f} s)")
                continue
            print(
                f"  {r['step']:<9} {r['fs_hz']:>7g} {r['value']:>9.2f} {r['stderr']:>7.2f} "
                f"{r['delta_over_se_ref']:>+9.3f} {r['paired_se']:>11.3g} {r['nominal']:>9.2f} {r['seconds']:>7.2f}"
            )
    print(
        f"\nlongest step within {TOLERANCE} s.e. of 1/{ref_n} s on every design: "
        + (f"1/{longest} s" if longest else "none but the reference")
        + (f" (default 1/{default_n} s)" if longest != default_n else " (the default)")
        + f"; total {total_s:.0f} s"
    )


if __name__ == "__main__":
    main()
