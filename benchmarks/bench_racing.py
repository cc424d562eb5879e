"""Racing against the unraced study of e7bca75: simulations, launch-to-table time and the quality of the answer,
in one run on this machine.

    .venv/bin/python benchmarks/bench_racing.py [--baseline e7bca75] [--fresh-draws 128] [--keep] [--json]

1. Each side — this working tree (the shipped study: racing on) and the baseline revision from a temporary git
   worktree (``bench_export_identity``'s sides: its own PYTHONPATH and NUMBA_CACHE_DIR) — compiles its kernels
   first with a small throw-away launch, then runs the README's main job on a fresh SQLite file: wall time from
   launch to the printed table.
2. Simulations: this side's export ``simulations`` (every design run, per stage), the baseline's counted from its
   database (each simulated trial draws + 1 runs, the Confirm stage's candidates confirm_draws + 1 each, the
   out-of-sample check check_draws + 1): counted, so independent of load.  Target ≤ 0.5×; time target ≤ 0.6×.
3. Quality, on the SAME fresh members (another seed than either study used): both exports' mean AEAR with its
   standard error and their paired difference (target ≥ 0.98× or within one standard error), and the best design
   documented from the robust sweeps (docs/benchmarks.md "No better robust design in the space", its best-P10
   design; target ≥ 0.97× its mean).  From this side's export: out of sample against in sample (within 5 %),
   the surrogate's CV R² (≥ 0.9) and the verified GA candidates' relative bias (≤ 10 %).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_export_identity import MODULES, NAME, ROOT, STUDY, git, imported_from, nes, side_env  # noqa: E402

FRESH_SEED = 20261221
#: docs/benchmarks.md, "No better robust design in the space": the sweeps' best-P10 design (mean 3749 ± 51 there)
BEST_KNOWN = {"kn": [5.49e5, 8.65e6], "Jn_percent": [8.74, 5.82], "cn": [2.96e-3, 1.79e-4]}


def baseline_simulations(url: str) -> dict:
    """What the unraced baseline ran: every simulated trial draws + 1, Confirm's and the check's runs."""
    import optuna

    from pipeline.config import load_study
    from storage import StudyRepository

    r = load_study(ROOT / STUDY).robustness
    study = optuna.load_study(study_name=NAME, storage=url)
    per_stage: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        if t.state.name == "COMPLETE" or (t.state.name == "FAIL" and "failure" in t.user_attrs):
            stage = t.user_attrs.get("stage", "explore")
            per_stage[stage] = per_stage.get(stage, 0) + r.draws + 1
    confirm = StudyRepository(url).stage(NAME, "confirm")
    per_stage["confirm"] = len(confirm.payload["candidates"]) * (r.confirm_draws + 1)
    per_stage["check"] = r.check_draws + 1
    return {"total": sum(per_stage.values()), "per_stage": per_stage}


def verified_bias(url: str) -> float:
    """|mean(predicted − simulated)| / mean simulated over the completed verify trials."""
    import optuna

    study = optuna.load_study(study_name=NAME, storage=url)
    pairs = [
        (t.user_attrs["predicted"][NAME], t.values[0])
        for t in study.get_trials(deepcopy=False)
        if t.state.name == "COMPLETE" and t.user_attrs.get("stage") == "verify"
    ]
    return abs(sum(p - v for p, v in pairs) / len(pairs)) / (sum(v for _p, v in pairs) / len(pairs))


def fresh_members(designs: dict[str, dict], draws: int) -> dict:
    """Each design's member AEARs on the same ``draws`` fresh members (seed FRESH_SEED), in one call."""
    import dataclasses

    from pipeline.config import load_study
    from pipeline.model.nes import Design
    from pipeline.objectives import RobustAEAR
    from pipeline.scoring import Evaluator

    study = load_study(ROOT / STUDY)
    settings = dataclasses.replace(study.robustness, draws=draws, seed=FRESH_SEED, racing=False)
    objective = RobustAEAR(Evaluator(study), settings)
    built = [Design.from_arrays(d["kn"], d["Jn_percent"], d["cn"], label) for label, d in designs.items()]
    return {label: score.members[NAME] for label, score in zip(designs, objective.evaluate(built))}


def _table_design(export: dict) -> dict:
    return {k: [n[k] for n in export["nes"]] for k in ("kn", "Jn_percent", "cn")}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="e7bca75", help="the unraced revision (default e7bca75)")
    parser.add_argument("--fresh-draws", type=int, default=128)
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="nes-bench-racing-"))
    worktree = tmp / args.baseline
    git("worktree", "add", "--detach", str(worktree), args.baseline)
    runs: dict[str, dict] = {}
    try:
        sides = {"racing": (ROOT, None), "baseline": (worktree, worktree)}
        for i, (label, (tree, pythonpath)) in enumerate(sides.items()):
            env = side_env(tmp / f"numba-cache-{i}", pythonpath)
            found = imported_from(env, tmp)
            if not all(Path(found[m]).resolve().is_relative_to(tree.resolve()) for m in MODULES):
                sys.exit(f"{label}: the pipeline is not imported from {tree}: {found}")
            log = tmp / f"run-{i}.log"
            print(f"{label}: compiling its kernels (a 16-design launch) ...", flush=True)
            scratch = f"sqlite:///{tmp / f'scratch-{i}.db'}"
            nes(env, tmp, log, "study", "launch", str(tree / STUDY), "--storage", scratch, "--n-trials", "16",
                "--explore-only")  # fmt: skip
            url = f"sqlite:///{tmp / f'study-{i}.db'}"
            _, wall = nes(env, tmp, log, "study", "launch", str(tree / STUDY), "--storage", url)
            text, _ = nes(env, tmp, log, "export", NAME, "--storage", url, "--format", "json")
            runs[label] = {"wall_s": wall, "export": json.loads(text), "url": url}
            print(f"{label}: launch to table {wall:.1f} s", flush=True)
        racing, baseline = runs["racing"], runs["baseline"]
        cost_b = baseline_simulations(baseline["url"])
        bias = verified_bias(racing["url"])
        members = fresh_members(
            {
                "racing": _table_design(racing["export"]),
                "baseline": _table_design(baseline["export"]),
                "best known": BEST_KNOWN,
            },
            args.fresh_draws,
        )
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)], check=False)
        if args.keep:
            print(f"kept {tmp}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    n = args.fresh_draws

    def summary(a):
        return {"mean": float(a.mean()), "stderr": float(a.std(ddof=1) / math.sqrt(n))}

    fresh = {label: summary(a) for label, a in members.items()}
    paired = members["racing"] - members["baseline"]
    e = racing["export"]
    r = e["robust"]
    figures = {
        "simulations": {"racing": e["simulations"], "baseline": cost_b},
        "simulation_ratio": e["simulations"]["total"] / cost_b["total"],
        "wall_s": {k: v["wall_s"] for k, v in runs.items()},
        "time_ratio": racing["wall_s"] / baseline["wall_s"],
        "fresh_draws": n,
        "fresh": fresh,
        "paired_difference": {"mean": float(paired.mean()), "stderr": float(paired.std(ddof=1) / math.sqrt(n))},
        "mean_ratio": fresh["racing"]["mean"] / fresh["baseline"]["mean"],
        "best_known_ratio": fresh["racing"]["mean"] / fresh["best known"]["mean"],
        "oos_vs_in_sample": r["out_of_sample"]["value"][NAME] / r["value"][NAME] - 1,
        "surrogate_cv_r2": (e["surrogate"] or {}).get("cv_r2"),
        "verified_relative_bias": bias,
        "optimum": {k: v["export"]["nes"] for k, v in runs.items()},
    }
    if args.json:
        print(json.dumps(figures, indent=1))
        return 0
    s = figures["simulations"]
    print(
        f"simulations: racing {s['racing']['total']} {s['racing']['per_stage']} against {s['baseline']['total']} "
        f"{s['baseline']['per_stage']}: {figures['simulation_ratio']:.3f}x (target ≤ 0.5x); racing stopped "
        f"{s['racing']['raced_out']} designs"
    )
    print(
        f"launch to table (kernels compiled beforehand): {racing['wall_s']:.0f} s against {baseline['wall_s']:.0f} s"
        f": {figures['time_ratio']:.3f}x (target ≤ 0.6x)"
    )
    f, d = figures["fresh"], figures["paired_difference"]
    print(
        f"on {n} fresh members (seed {FRESH_SEED}): racing export {f['racing']['mean']:.5g} ± "
        f"{f['racing']['stderr']:.3g}, baseline export {f['baseline']['mean']:.5g} ± {f['baseline']['stderr']:.3g}"
        f": {figures['mean_ratio']:.3f}x, paired difference {d['mean']:+.4g} ± {d['stderr']:.3g} (target ≥ 0.98x "
        f"or within one standard error); best known design {f['best known']['mean']:.5g} ± "
        f"{f['best known']['stderr']:.3g}: {figures['best_known_ratio']:.3f}x (target ≥ 0.97x)"
    )
    print(
        f"racing export: out of sample {100 * figures['oos_vs_in_sample']:+.1f} % from in sample (target within "
        f"5 %); surrogate CV R² {figures['surrogate_cv_r2']:.3f} (≥ 0.9); verified candidates' bias "
        f"{100 * bias:.1f} % (≤ 10 %)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
