"""The shipped study's export against the one commit e7bca75 produces, both run in one run on this machine:
they must be bitwise identical except for the `environment` field.

    .venv/bin/python benchmarks/bench_export_identity.py [--keep] [--json]

Each side runs the README's main job, `nes study launch study_configs/first_gear_25_throttle.toml` on a fresh
SQLite file in a temporary folder, with this venv's python as `python -m pipeline.cli.main`: this working tree
(the editable install), then e7bca75 from a temporary git worktree put first on PYTHONPATH (its `pipeline`,
`storage` and `nes_text` are checked to be the worktree's before the run).  Each side has its own fresh
NUMBA_CACHE_DIR, so each run compiles its kernels first and its wall time includes that.  Then each side's
`nes export NAME --format json`: `json.dumps(..., sort_keys=True)` of both without `environment` must be equal
strings; the differing fields are printed with both values.  A stored reference would not do: the numerics
differ in the last bit between CPU models.  Exit status 0 when identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = Path("study_configs") / "first_gear_25_throttle.toml"
NAME = "first_gear_25_throttle"
REFERENCE = "e7bca75"
MODULES = ("pipeline", "storage", "nes_text")
WHERE = "import importlib, json, sys; print(json.dumps({m: importlib.import_module(m).__file__ for m in sys.argv[1:]}))"


def git(*args: str) -> str:
    return subprocess.run(
        ["git", "--no-optional-locks", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout.strip()


def side_env(cache: Path, pythonpath: Path | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NES_STORAGE")}
    env["NUMBA_CACHE_DIR"] = str(cache)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return env


def imported_from(env: dict, cwd: Path) -> dict[str, str]:
    """Where `pipeline`, `storage` and `nes_text` are imported from in this environment."""
    out = subprocess.run(
        [sys.executable, "-c", WHERE, *MODULES], env=env, cwd=cwd, check=True, capture_output=True, text=True
    ).stdout
    return json.loads(out)


def nes(env: dict, cwd: Path, log: Path, *args: str) -> tuple[str, float]:
    """`python -m pipeline.cli.main ARGS` in this environment: its stdout and wall time (stderr to LOG)."""
    t0 = time.perf_counter()
    with log.open("a") as err:
        proc = subprocess.run(
            [sys.executable, "-m", "pipeline.cli.main", *args],
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-20:])
        sys.exit(f"nes {' '.join(args)} failed (exit {proc.returncode}), {log}:\n{tail}")
    return proc.stdout, wall


def differences(a, b, path: str = "") -> list[tuple[str, object, object]]:
    """(field path, value in a, value in b) of every leaf whose JSON text differs."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b), key=str):
            sub = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                out.append((sub, a.get(key, "<missing>"), b.get(key, "<missing>")))
            else:
                out.extend(differences(a[key], b[key], sub))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True) else [(path, a, b)]


def same_configs(a: Path, b: Path) -> bool:
    """Whether the two trees' study_configs/ hold the same files, byte for byte."""
    files = {p.relative_to(a) for p in (a / "study_configs").rglob("*") if p.is_file()}
    other = {p.relative_to(b) for p in (b / "study_configs").rglob("*") if p.is_file()}
    return files == other and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--keep",
        action="store_true",
        help="keep the temporary folder (databases, exports, logs, kernel caches; the worktree is "
        "removed all the same)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="nes-bench-export-"))
    worktree = tmp / REFERENCE
    git("worktree", "add", "--detach", str(worktree), REFERENCE)
    try:
        sides = {
            f"working tree ({git('rev-parse', '--short', 'HEAD')}"
            f"{', modified' if git('status', '--porcelain', '--untracked-files=no') else ''})": (ROOT, None),
            REFERENCE: (worktree, worktree),
        }
        configs_same = same_configs(ROOT, worktree)
        print(
            f"study_configs/: {'the same' if configs_same else 'DIFFERENT'} in both versions (each side runs its own)",
            flush=True,
        )
        runs: dict[str, dict] = {}
        for i, (label, (tree, pythonpath)) in enumerate(sides.items()):
            env = side_env(tmp / f"numba-cache-{i}", pythonpath)
            found = imported_from(env, tmp)
            for module, file in found.items():
                if not Path(file).resolve().is_relative_to(tree.resolve()):
                    sys.exit(f"{label}: {module} is imported from {file}, not from {tree}")
            print(f"{label}: pipeline from {found['pipeline']}", flush=True)
            print(
                f"{label}: launching the study (a fresh NUMBA_CACHE_DIR: the run compiles its kernels first) ...",
                flush=True,
            )
            url = f"sqlite:///{tmp / f'study-{i}.db'}"
            log = tmp / f"run-{i}.log"
            _, wall = nes(env, tmp, log, "study", "launch", str(tree / STUDY), "--storage", url)
            text, _ = nes(env, tmp, log, "export", NAME, "--storage", url, "--format", "json")
            (tmp / f"export-{i}.json").write_text(text)
            runs[label] = {"wall_s": wall, "export": json.loads(text), "pipeline": found["pipeline"]}
            print(f"{label}: {wall:.1f} s", flush=True)
        (label_a, a), (label_b, b) = runs.items()
        bare = [{k: v for k, v in r["export"].items() if k != "environment"} for r in (a, b)]
        identical = json.dumps(bare[0], sort_keys=True) == json.dumps(bare[1], sort_keys=True)
        diffs = differences(*bare)
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(worktree)],
            check=False,
            stdout=subprocess.DEVNULL,
        )
        if args.keep:
            print(f"kept {tmp}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    figures = {
        "wall_s": {label: r["wall_s"] for label, r in runs.items()},
        "identical": identical,
        "differences": [{"field": f, label_a: x, label_b: y} for f, x, y in diffs],
        "optimum": {
            label: {
                "source": r["export"].get("source"),
                "value": r["export"].get("value"),
                "aear": r["export"].get("aear"),
            }
            for label, r in runs.items()
        },
        "study_configs_same": configs_same,
    }
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for label, r in runs.items():
            e = r["export"]
            print(
                f"{label:<36} wall {r['wall_s']:7.1f} s (compiling included)  optimum: trial {e.get('source')}, "
                f"value {e.get('value')}, nominal AEAR {e.get('aear')}"
            )
        print(f"exports without `environment`: {'bitwise identical' if identical else 'DIFFERENT'}")
        for f, x, y in diffs:
            print(f"  {f}: {label_a} {x!r} / {label_b} {y!r}")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
