"""Check that the running environment holds exactly the versions in requirements.lock.

Run after installing with the lock: ``.venv/bin/python tools/check_lock.py``. Exit 1, naming each
package, on a version mismatch, a locked package missing, or an installed package the lock does not name
(the project itself and pip/setuptools/wheel are not counted, as in ``pip freeze``). ``--partial``
allows locked packages to be missing (an install without the test extra, as in the Docker image).
"""

from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata
from pathlib import Path

NOT_COUNTED = {"pip", "setuptools", "wheel", "distribute", "nes-pipeline"}


def normalise(name: str) -> str:
    """The PEP 503 form of a distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path) -> dict[str, str]:
    """{name: version} from the ``name==version`` lines of a pip-compile output."""
    pins = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].split(";", 1)[0].strip().rstrip("\\").strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        if not sep:
            raise SystemExit(f"{path}: not an exact pin: {line!r}")
        pins[normalise(name)] = version.strip()
    return pins


def installed() -> dict[str, str]:
    """{name: version} of the distributions on sys.path (the first found of a name wins, as for import)."""
    found: dict[str, str] = {}
    for dist in metadata.distributions():
        found.setdefault(normalise(dist.metadata["Name"]), dist.version)
    return found


def problems(locked: dict[str, str], present: dict[str, str], partial: bool = False) -> list[str]:
    """One line per difference between the lock and the installed distributions."""
    lines = []
    for name, version in sorted(locked.items()):
        if name not in present:
            if not partial:
                lines.append(f"{name}: locked {version}, not installed")
        elif present[name] != version:
            lines.append(f"{name}: installed {present[name]}, locked {version}")
    for name in sorted(set(present) - set(locked) - NOT_COUNTED):
        lines.append(f"{name}: installed {present[name]}, not in the lock")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "lock", nargs="?", type=Path, default=Path(__file__).resolve().parent.parent / "requirements.lock"
    )
    parser.add_argument("--partial", action="store_true", help="locked packages may be missing")
    args = parser.parse_args(argv)
    locked, present = read_lock(args.lock), installed()
    found = problems(locked, present, args.partial)
    if found:
        print(f"{args.lock.name}: the environment ({sys.prefix}) differs from the lock:", file=sys.stderr)
        for line in found:
            print(f"  {line}", file=sys.stderr)
        print(
            "install with `pip install -c requirements.lock ...`, or regenerate the lock after a dependency "
            "change (docs/environment.md)",
            file=sys.stderr,
        )
        return 1
    print(f"{args.lock.name}: {len(set(locked) & set(present))} installed packages equal the lock")
    return 0


if __name__ == "__main__":
    sys.exit(main())
