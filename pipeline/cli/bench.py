"""``nes bench``: speed and accuracy of the simulator against scipy."""

from __future__ import annotations

import json
import sys

from pipeline import benchmark


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark the simulator against scipy solve_ivp")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--repeats", type=int, default=5, help="repeats of each fast timing (best is kept)")
    p.add_argument("--no-reference", action="store_true", help="skip the DOP853 accuracy reference (about a minute)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.repeats < 1:
        raise ValueError("--repeats must be at least 1")
    figures = benchmark.run(
        repeats=args.repeats, reference=not args.no_reference, progress=lambda m: print(m, file=sys.stderr, flush=True)
    )
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    width = max(len(k) for k in figures)
    for key, value in figures.items():
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")
    return 0
