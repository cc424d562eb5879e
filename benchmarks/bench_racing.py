"""Racing against the unraced study of e7bca75: simulations, launch-to-table time and the quality of the answer,
in one run on this machine.

    .venv/bin/python benchmarks/bench_racing.py [--baseline e7bca75] [--fresh-draws 128] [--seeds 1] [--keep]
        [--json]

1. Each side — this working tree (the shipped study: racing on) and the baseline revision from a temporary git
   worktree (``bench_export_identity``'s sides: its own PYTHONPATH and NUMBA_CACHE_DIR) — compiles its kernels
   first with a small throw-away launch, then runs the README's main job on a fresh SQLite file: wall time from
   launch to the printed table.
2. Simulations: this side's export ``simulations`` (every design run, per stage), the baseline's counted from its
   database (each simulated trial draws + 1 runs, the Confirm stage's candidates confirm_draws + 1 each, the
   out-of-sample check check_draws + 1): counted, so independent of load.  Target ≤ 0.5×; time target ≤ 0.6×.
3. With ``--seeds N``, both sides run again with the [budget] and [stages] seeds 1..N-1 (alternating which side
   runs first): an export is one draw of a study's trajectory, so its quality is also given as the mean over the
   seeds, with each ratio's range.
4. Quality, on the SAME fresh members (another seed than either study used): both exports' mean AEAR with its
   standard error and their paired difference (target ≥ 0.98× or within one standard error), and the best design
   documented from the robust sweeps (docs/benchmarks.md "No better robust design in the space", its best-P10
   design; target ≥ 0.97× its mean).  From this side's export: out of sample against in sample (within 5 %),
   the surrogate's CV R² (≥ 0.9) and the verified GA candidates' relative bias (≤ 10 %), and the same two of the
   baseline's for comparison.
"""

from __future__ import annotations

import argparse
import json
import math
import re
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


def seeded(tree: Path, seed: int) -> Path:
    """The shipped study of ``tree`` with its [budget] and [stages] seeds set to ``seed`` (seed 0: the file
    itself), written beside it so that its relative paths hold."""
    if seed == 0:
        return tree / STUDY
    text = (tree / STUDY).read_text()
    for section in ("budget", "stages"):
        head, _, rest = text.partition(f"[{section}]")
        body, nxt, tail = rest.partition("\n[")
        body = re.sub(r"(?m)^seed = .*$", f"seed = {seed}", body)
        text = head + f"[{section}]" + body + nxt + tail
    path = tree / STUDY.with_name(f"_bench_racing_seed{seed}.toml")
    path.write_text(text)
    return path


def run_side(label: str, tree: Path, env: dict, tmp: Path, seed: int) -> dict:
    """One launch of a side's (seeded) study on a fresh SQLite file: its export, wall time and URL."""
    log = tmp / f"run-{label}.log"
    url = f"sqlite:///{tmp / f'study-{label}-{seed}.db'}"
    config = seeded(tree, seed)
    try:
        _, wall = nes(env, tmp, log, "study", "launch", str(config), "--storage", url)
        text, _ = nes(env, tmp, log, "export", NAME, "--storage", url, "--format", "json")
    finally:
        if seed:
            config.unlink()
    print(f"{label}, seed {seed}: launch to table {wall:.1f} s", flush=True)
    return {"wall_s": wall, "export": json.loads(text), "url": url}


def compare(racing: dict, baseline: dict, fresh_draws: int) -> dict:
    """The figures of one seed: simulations, time and quality on the same fresh members (module docstring)."""
    cost_b = baseline_simulations(baseline["url"])
    members = fresh_members(
        {
            "racing": _table_design(racing["export"]),
            "baseline": _table_design(baseline["export"]),
            "best known": BEST_KNOWN,
        },
        fresh_draws,
    )
    n = fresh_draws

    def summary(a):
        return {"mean": float(a.mean()), "stderr": float(a.std(ddof=1) / math.sqrt(n))}

    fresh = {label: summary(a) for label, a in members.items()}
    paired = members["racing"] - members["baseline"]
    e = racing["export"]
    r = e["robust"]
    return {
        "simulations": {"racing": e["simulations"], "baseline": cost_b},
        "simulation_ratio": e["simulations"]["total"] / cost_b["total"],
        "wall_s": {"racing": racing["wall_s"], "baseline": baseline["wall_s"]},
        "time_ratio": racing["wall_s"] / baseline["wall_s"],
        "fresh": fresh,
        "paired_difference": {"mean": float(paired.mean()), "stderr": float(paired.std(ddof=1) / math.sqrt(n))},
        "mean_ratio": fresh["racing"]["mean"] / fresh["baseline"]["mean"],
        "best_known_ratio": fresh["racing"]["mean"] / fresh["best known"]["mean"],
        "oos_vs_in_sample": r["out_of_sample"]["value"][NAME] / r["value"][NAME] - 1,
        "surrogate_cv_r2": (e["surrogate"] or {}).get("cv_r2"),
        "verified_relative_bias": verified_bias(racing["url"]),
        "baseline_surrogate_cv_r2": (baseline["export"].get("surrogate") or {}).get("cv_r2"),
        "baseline_verified_relative_bias": verified_bias(baseline["url"]),
        "at_bounds": [f"{b['parameter']} {b['bound']}" for b in e.get("at_bounds", [])],
        "optimum": {"racing": e["nes"], "baseline": baseline["export"]["nes"]},
    }


def show(seed: int, f: dict, n: int) -> None:
    s, fr, d = f["simulations"], f["fresh"], f["paired_difference"]
    print(f"seed {seed}:")
    print(
        f"  simulations: racing {s['racing']['total']} {s['racing']['per_stage']} against {s['baseline']['total']} "
        f"{s['baseline']['per_stage']}: {f['simulation_ratio']:.3f}x (target ≤ 0.5x); racing stopped "
        f"{s['racing']['raced_out']} designs"
    )
    print(
        f"  launch to table (kernels compiled beforehand): {f['wall_s']['racing']:.0f} s against "
        f"{f['wall_s']['baseline']:.0f} s: {f['time_ratio']:.3f}x (target ≤ 0.6x)"
    )
    print(
        f"  on {n} fresh members (seed {FRESH_SEED}): racing export {fr['racing']['mean']:.5g} ± "
        f"{fr['racing']['stderr']:.3g}, baseline export {fr['baseline']['mean']:.5g} ± {fr['baseline']['stderr']:.3g}"
        f": {f['mean_ratio']:.3f}x, paired difference {d['mean']:+.4g} ± {d['stderr']:.3g} (target ≥ 0.98x "
        f"or within one standard error); best known design {fr['best known']['mean']:.5g} ± "
        f"{fr['best known']['stderr']:.3g}: {f['best_known_ratio']:.3f}x (target ≥ 0.97x)"
    )
    print(
        f"  racing export: out of sample {100 * f['oos_vs_in_sample']:+.1f} % from in sample (target within 5 %); "
        f"surrogate CV R² {f['surrogate_cv_r2']:.3f} (≥ 0.9); verified candidates' bias "
        f"{100 * f['verified_relative_bias']:.1f} % (≤ 10 %); at a bound: {', '.join(f['at_bounds']) or 'none'}"
    )
    r2 = f["baseline_surrogate_cv_r2"]
    print(
        f"  baseline export: surrogate CV R² {'n/a' if r2 is None else f'{r2:.3f}'}, verified candidates' bias "
        f"{100 * f['baseline_verified_relative_bias']:.1f} %"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="e7bca75", help="the unraced revision (default e7bca75)")
    parser.add_argument("--fresh-draws", type=int, default=128)
    parser.add_argument(
        "--seeds", type=int, default=1, help="run both sides with [budget] and [stages] seeds 0..N-1 (default 1)"
    )
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="nes-bench-racing-"))
    worktree = tmp / args.baseline
    git("worktree", "add", "--detach", str(worktree), args.baseline)
    per_seed: dict[int, dict] = {}
    try:
        sides = {"racing": (ROOT, None), "baseline": (worktree, worktree)}
        envs = {}
        for i, (label, (tree, pythonpath)) in enumerate(sides.items()):
            env = envs[label] = side_env(tmp / f"numba-cache-{i}", pythonpath)
            found = imported_from(env, tmp)
            if not all(Path(found[m]).resolve().is_relative_to(tree.resolve()) for m in MODULES):
                sys.exit(f"{label}: the pipeline is not imported from {tree}: {found}")
            print(f"{label}: compiling its kernels (a 16-design launch) ...", flush=True)
            scratch = f"sqlite:///{tmp / f'scratch-{i}.db'}"
            nes(env, tmp, tmp / f"run-{label}.log", "study", "launch", str(tree / STUDY), "--storage", scratch,
                "--n-trials", "16", "--explore-only")  # fmt: skip
        for seed in range(args.seeds):
            order = list(sides) if seed % 2 == 0 else list(reversed(sides))  # alternate which side runs first
            runs = {label: run_side(label, sides[label][0], envs[label], tmp, seed) for label in order}
            per_seed[seed] = compare(runs["racing"], runs["baseline"], args.fresh_draws)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)], check=False)
        if args.keep:
            print(f"kept {tmp}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    figures = {"fresh_draws": args.fresh_draws, "seeds": per_seed, "over_seeds": over_seeds(per_seed)}
    if args.json:
        print(json.dumps(figures, indent=1))
        return 0
    for seed, f in per_seed.items():
        show(seed, f, args.fresh_draws)
    if len(per_seed) > 1:
        o = figures["over_seeds"]
        print(
            f"over {len(per_seed)} seeds: simulations {o['simulations_racing']} against {o['simulations_baseline']}: "
            f"{o['simulation_ratio']:.3f}x (per seed {o['simulation_ratio_range'][0]:.3f}–"
            f"{o['simulation_ratio_range'][1]:.3f}); fresh mean {o['fresh_racing']:.5g} against "
            f"{o['fresh_baseline']:.5g}: {o['mean_ratio']:.3f}x (per seed {o['mean_ratio_range'][0]:.3f}–"
            f"{o['mean_ratio_range'][1]:.3f}); against the best known {o['best_known_ratio']:.3f}x"
        )
    return 0


def over_seeds(per_seed: dict[int, dict]) -> dict:
    """Totals and means over the seeds, with each ratio's range."""

    def total(side):
        return sum(f["simulations"][side]["total"] for f in per_seed.values())

    def mean(key):
        return sum(f["fresh"][key]["mean"] for f in per_seed.values()) / len(per_seed)

    def spread(key):
        values = [f[key] for f in per_seed.values()]
        return [min(values), max(values)]

    return {
        "simulations_racing": total("racing"),
        "simulations_baseline": total("baseline"),
        "simulation_ratio": total("racing") / total("baseline"),
        "simulation_ratio_range": spread("simulation_ratio"),
        "fresh_racing": mean("racing"),
        "fresh_baseline": mean("baseline"),
        "mean_ratio": mean("racing") / mean("baseline"),
        "mean_ratio_range": spread("mean_ratio"),
        "best_known_ratio": mean("racing") / mean("best known"),
    }


if __name__ == "__main__":
    sys.exit(main())
