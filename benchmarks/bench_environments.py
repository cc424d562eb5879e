"""What agrees across environments and what does not: a single trajectory against the robust statistic.

    .venv/bin/python benchmarks/bench_environments.py [--draws 64] [--json]

Another machine is stood in for by the switches that change the floating-point code a process runs on this
one, each in a fresh process:
- ``OPENBLAS_CORETYPE`` = Haswell / Prescott: numpy's OpenBLAS kernels for older CPUs (AVX2, SSE3), i.e.
  other last bits in the eigen-decompositions of every design's discretisation;
- ``NUMBA_CPU_NAME=generic`` with a fresh ``NUMBA_CACHE_DIR``: the simulation kernels compiled for baseline
  x86-64 instead of this CPU's vector width.
For two designs of the shipped 1st-gear study — a nominal optimum of a nominal study
(chaotic: its AEAR moves by a factor of three under a 1e-6 change) and the paper's Table 2 (regular) — it
prints the nominal AEAR (one trajectory) and the robust mean AEAR on ``--draws`` members with its standard
error, in each environment, and how far each is from the default environment's, in units of that standard
error.  docs/reproducibility.md quotes a run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "study_configs" / "first_gear_25_throttle.toml"
MANOEUVRE = "first_gear_25_throttle"
DESIGNS = {
    "chaotic nominal optimum": ([3.46e5, 9.25e6], [4.95, 6.51], [8.7e-4, 1.0e-4]),
    "paper Table 2": None,  # the study's [study] design
}
ENVIRONMENTS = {
    "this machine": {},
    "OpenBLAS Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "OpenBLAS Prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "numba generic x86-64": {"NUMBA_CPU_NAME": "generic"},
}

EVALUATE = """
import json, sys
from pipeline.config import load_study
from pipeline.model.nes import Design
from pipeline.objectives import make_objective
study = load_study({study!r})
objective = make_objective(study).with_draws({draws}, 20261215)
designs = {designs!r}
out = {{}}
for name, arrays in designs.items():
    design = Design.from_arrays(*arrays, name) if arrays else study.design
    score = objective.evaluate([design])[0]
    members = score.members[{manoeuvre!r}]
    out[name] = {{"nominal": score.aear[{manoeuvre!r}], "mean": float(members.mean()),
                  "stderr": float(members.std(ddof=1) / len(members) ** 0.5)}}
print(json.dumps(out))
"""


def run(env: dict, draws: int, cache: str) -> dict:
    script = EVALUATE.format(study=str(STUDY), draws=draws, designs=DESIGNS, manoeuvre=MANOEUVRE)
    extra = dict(env)
    if "NUMBA_CPU_NAME" in extra:
        extra["NUMBA_CACHE_DIR"] = cache
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, env={**os.environ, **extra}
    )
    if proc.returncode != 0:
        sys.exit(f"evaluation under {env} failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--draws", type=int, default=64, help="members of the robust mean (default 64)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        results = {name: run(env, args.draws, cache) for name, env in ENVIRONMENTS.items()}
    if args.json:
        print(json.dumps(results, indent=1))
        return
    base = results["this machine"]
    for design in DESIGNS:
        b = base[design]
        print(f"\n{design}: nominal AEAR and mean AEAR on {args.draws} members (rad/s²·Hz)")
        print(
            f"  {'environment':<22} {'nominal':>10} {'Δ nominal':>10} {'mean':>9} {'± stderr':>9} "
            f"{'Δ mean / stderr':>16}"
        )
        for env, r in results.items():
            d = r[design]
            shift = (d["mean"] - b["mean"]) / b["stderr"]
            print(
                f"  {env:<22} {d['nominal']:>10.2f} {100 * (d['nominal'] / b['nominal'] - 1):>+9.2f}% "
                f"{d['mean']:>9.2f} {d['stderr']:>9.2f} {shift:>+16.3f}"
            )


if __name__ == "__main__":
    main()
