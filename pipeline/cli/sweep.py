"""``nes sweep STUDY.toml --n N --out FILE.csv``: a space-filling sweep of the study's [search] space (the
paper's DoE), written a batch at a time so it can be interrupted and continued (``--resume``)."""

from __future__ import annotations

from pipeline.cli.common import ProgressBar, add_study_argument, load_study
from pipeline.scoring import AEAR_UNITS


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="space-filling sweep (scrambled Sobol) of the study's [search] space to CSV",
        description="Evaluate N designs of the study's [search] space (row i = point i of the "
        "scrambled Sobol sequence, the design exploration trial i gets) and write "
        "params, AEAR, ok and reason per row, a batch at a time.",
    )
    add_study_argument(p)
    p.add_argument("--n", type=int, required=True, metavar="N", help="number of designs (rows)")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="output CSV")
    p.add_argument("--seed", type=int, metavar="S", help="Sobol scrambling seed (default: [budget] seed)")
    p.add_argument(
        "--manoeuvre",
        metavar="NAME",
        action="append",
        help="only this manoeuvre (repeatable; default: all of the study's)",
    )
    p.add_argument("--batch-size", type=int, metavar="B", help="designs per simulator call (default: [budget])")
    p.add_argument("--resume", action="store_true", help="continue an existing FILE.csv of the same sweep")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.objectives import make_objective
    from pipeline.optimisation.search.sweep import Sweep
    from pipeline.scoring import Evaluator

    study = load_study(args.study)
    space = study.search_space()
    budget = study.budget
    seed = budget.seed if args.seed is None else args.seed
    if seed < 0:
        raise ValueError(f"--seed must be non-negative, got {seed}")
    objective = make_objective(study, Evaluator(study, manoeuvres=args.manoeuvre))
    sweep = Sweep(space, objective, seed, args.batch_size if args.batch_size is not None else budget.batch_size)
    bar = ProgressBar(f"sweep {study.name}", "design")
    try:
        result = sweep.run(args.n, args.out, resume=args.resume, progress=bar.update)
    finally:
        bar.close()
    print(
        f"sweep of {study.name} by {objective.label} (seed {seed}): {result.n} designs in {result.path} "
        f"({result.failed} failed); "
        f"{result.evaluated_here} evaluated in {result.elapsed_s:.2f} s ({result.rate:.1f} designs/s)"
    )
    if result.best is not None:
        b = result.best
        figures = ", ".join(f"{c} = {float(b[c]):.6g}" for c in result.columns if c.startswith(("aear", "value")))
        params = ", ".join(f"{k}={float(b[k]):.4g}" for k in space.names)
        print(
            f"best: design {b['index']}: {figures} {AEAR_UNITS}; {params} "
            f"(Jn total {float(b['inertia_percent']):.3g} % of J3)"
        )
    elif result.n:
        print("best: none (every design failed)")
    return 0


__all__ = ["register", "run"]
