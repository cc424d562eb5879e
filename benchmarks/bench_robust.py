"""The robust default study against its nominal twin, with their targets, in one run.

    .venv/bin/python benchmarks/bench_robust.py [--fresh-draws 64] [--json] [--keep DIR]

1. `nes study launch` of study_configs/first_gear_25_throttle.toml (robust, [robustness] draws = 16) on a
   fresh SQLite file: wall time from launch to the exported table, split by stage (target ≤ 5 min).
2. The same study with `draws = 0` (the paper's nominal AEAR), launched the same way.
3. Both exported designs re-evaluated on the SAME fresh draws (another seed than either study used, the
   shipped uncertainty): mean AEAR and P10 of each, and the ratios robust / nominal (targets ≥ 1.2x, ≥ 1.5x).
4. Honesty: the robust export's out-of-sample statistic against its in-sample one (target within 5 %);
   the nominal export's nominal AEAR against its own fresh-draw mean (what the nominal study over-states).
5. The surrogate: the robust study's cross-validated R² (target ≥ 0.9) and, over its verified GA
   candidates, |mean(predicted − simulated)| / mean simulated (target ≤ 10 %).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
NAME = "first_gear_25_throttle"
FRESH_SEED = 20261215


def launch(config: Path, url: str) -> tuple[dict, float, str]:
    """`nes study launch` as a user runs it: the exported JSON, the wall time (s) and stderr (stage notes)."""
    exe = os.path.join(os.path.dirname(sys.executable), "nes")
    t0 = time.perf_counter()
    proc = subprocess.run([exe, "study", "launch", str(config), "--storage", url], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"nes study launch {config} failed: {proc.stderr.strip()}")
    out = subprocess.run(
        [exe, "export", NAME, "--storage", url, "--format", "json"], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out), wall, proc.stderr


def verified_candidates(url: str) -> dict:
    """Over the verified GA candidates: mean (predicted − simulated) and the mean simulated score."""
    from pipeline.optimisation.results.lookup import open_existing

    _r, _i, study = open_existing(NAME, url)
    pairs = [
        (t.user_attrs["predicted"][NAME], t.values[0])
        for t in study.get_trials(deepcopy=False)
        if t.state.name == "COMPLETE" and t.user_attrs.get("stage") == "verify"
    ]
    bias = sum(p - v for p, v in pairs) / len(pairs)
    mean = sum(v for _p, v in pairs) / len(pairs)
    return {"n": len(pairs), "bias": bias, "mean_simulated": mean, "relative_bias": abs(bias) / abs(mean)}


def stage_split(url: str) -> dict:
    """Seconds between the first and last trial of each stage (explore, verify, refine)."""
    from pipeline.optimisation.results.lookup import open_existing

    _r, _i, study = open_existing(NAME, url)
    spans: dict[str, list] = {}
    for t in study.get_trials(deepcopy=False):
        if t.datetime_start is None or t.datetime_complete is None:
            continue
        stage = t.user_attrs.get("stage", "?")
        lo, hi = spans.get(stage, (t.datetime_start, t.datetime_complete))
        spans[stage] = (min(lo, t.datetime_start), max(hi, t.datetime_complete))
    counts: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        counts[t.user_attrs.get("stage", "?")] = counts.get(t.user_attrs.get("stage", "?"), 0) + 1
    return {k: {"trials": counts[k], "span_s": (hi - lo).total_seconds()} for k, (lo, hi) in spans.items()}


def nominal_config(folder: Path) -> Path:
    text = STUDY.read_text()
    text = re.sub(r'(file|design) = "(drivetrains|designs)/', lambda m: f'{m[1]} = "{STUDY.parent}/{m[2]}/', text)
    text = re.sub(r"^draws = \d+", "draws = 0", text, flags=re.M)
    path = folder / f"{NAME}.toml"
    path.write_text(text)
    return path


def fresh(design_table: dict, draws: int) -> dict:
    """The exported design on ``draws`` fresh members of the shipped uncertainty (seed FRESH_SEED)."""
    import numpy as np

    from pipeline.config import load_study
    from pipeline.model.nes import Design
    from pipeline.objectives import RobustAEAR
    from pipeline.scoring import Evaluator

    study = load_study(STUDY)
    nes = design_table["nes"]
    design = Design.from_arrays([n["kn"] for n in nes], [n["Jn_percent"] for n in nes], [n["cn"] for n in nes])
    objective = RobustAEAR(Evaluator(study), dataclasses.replace(study.robustness, draws=draws, seed=FRESH_SEED))
    score = objective.evaluate([design])[0]
    a = score.members[NAME]
    return {
        "mean": float(a.mean()),
        "p10": float(np.quantile(a, 0.1)),
        "std": float(a.std(ddof=1)),
        "min": float(a.min()),
        "max": float(a.max()),
        "nominal": score.aear[NAME],
        "ok": score.ok,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fresh-draws", type=int, default=64)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--keep",
        metavar="DIR",
        help="write the two study files (robust.db, nominal.db) into DIR "
        "(new or empty) and keep them, e.g. for `nes report`",
    )
    args = parser.parse_args()
    if args.keep and Path(args.keep).exists() and any(Path(args.keep).iterdir()):
        sys.exit(f"bench_robust: --keep {args.keep}: the folder is not empty")
    with contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        robust_url, nominal_url = f"sqlite:///{folder}/robust.db", f"sqlite:///{folder}/nominal.db"
        robust, robust_s, _ = launch(STUDY, robust_url)
        robust_split = stage_split(robust_url)
        candidates = verified_candidates(robust_url)
        nominal, nominal_s, _ = launch(nominal_config(folder), nominal_url)
        nominal_split = stage_split(nominal_url)
        fresh_robust, fresh_nominal = fresh(robust, args.fresh_draws), fresh(nominal, args.fresh_draws)
    r = robust["robust"]
    in_sample, oos = r["value"][NAME], r["out_of_sample"]["value"][NAME]
    figures = {
        "robust_launch_s": robust_s,
        "robust_stages": robust_split,
        "nominal_launch_s": nominal_s,
        "nominal_stages": nominal_split,
        "robust_export": {
            "nes": robust["nes"],
            "in_sample": in_sample,
            "out_of_sample": oos,
            "out_of_sample_stderr": r["out_of_sample"]["stderr"][NAME],
            "oos_vs_in_sample": oos / in_sample - 1,
            "nominal_aear": robust["aear"][NAME],
        },
        "nominal_export": {"nes": nominal["nes"], "aear": nominal["aear"][NAME]},
        "fresh_draws": args.fresh_draws,
        "fresh_robust": fresh_robust,
        "fresh_nominal": fresh_nominal,
        "mean_ratio": fresh_robust["mean"] / fresh_nominal["mean"],
        "p10_ratio": fresh_robust["p10"] / fresh_nominal["p10"],
        "nominal_overstatement": nominal["aear"][NAME] / fresh_nominal["mean"] - 1,
        "surrogate_cv_r2": (robust["surrogate"] or {}).get("cv_r2"),
        "verified_candidates": candidates,
    }
    if args.json:
        print(json.dumps(figures, indent=1))
        return
    print(
        f"robust launch: {robust_s:.0f} s (target ≤ 300 s); stages: "
        + ", ".join(f"{k} {v['trials']} trials in {v['span_s']:.0f} s" for k, v in robust_split.items())
    )
    print(f"nominal launch (draws = 0): {nominal_s:.0f} s")
    print(
        f"honest: out of sample {oos:.5g} vs in sample {in_sample:.5g}: {100 * (oos / in_sample - 1):+.1f} % "
        f"(target within ±5 %)"
    )
    print(
        f"nominal export: nominal AEAR {nominal['aear'][NAME]:.5g}, fresh-draw mean {fresh_nominal['mean']:.5g} "
        f"({100 * figures['nominal_overstatement']:+.1f} % over-stated)"
    )
    print(
        f"on {args.fresh_draws} fresh draws (seed {FRESH_SEED}): mean {fresh_robust['mean']:.5g} vs "
        f"{fresh_nominal['mean']:.5g} = {figures['mean_ratio']:.3f}x (target ≥ 1.2x); P10 {fresh_robust['p10']:.5g} "
        f"vs {fresh_nominal['p10']:.5g} = {figures['p10_ratio']:.3f}x (target ≥ 1.5x)"
    )
    print(
        f"surrogate: cross-validated R² {figures['surrogate_cv_r2']:.3f} (target ≥ 0.9); {candidates['n']} "
        f"verified candidates: mean (predicted − simulated) {candidates['bias']:.4g} on a mean simulated "
        f"{candidates['mean_simulated']:.5g}: {100 * candidates['relative_bias']:.1f} % (target ≤ 10 %)"
    )


if __name__ == "__main__":
    main()
