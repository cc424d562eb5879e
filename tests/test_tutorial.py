"""docs/tutorial.md, walked as a user walks it: its files written and its shell commands run, in order, in a
scratch folder, each command as the page writes it (``nes`` and ``python`` from this environment)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

PAGE = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"
BLOCK = re.compile(r"^```(\w+)(?: (\S+))?\n(.*?)^```$", re.M | re.S)

pytestmark = pytest.mark.slow  # a whole study on the simulator


def steps(text: str) -> list[tuple[str, str, str]]:
    """("file", name, content) for a ```toml NAME block, ("sh", command, "") per line of a ```sh block."""
    out = []
    for kind, name, body in BLOCK.findall(text):
        if kind == "sh":
            out += [("sh", line, "") for line in body.splitlines() if line.strip() and not line.startswith("#")]
        elif name:
            out.append(("file", name, body))
    return out


def test_the_tutorial_runs_as_written(tmp_path):
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "MPLBACKEND": "Agg"}
    env.pop("NES_STORAGE", None)
    cwd = tmp_path
    done, said = [], {}
    for kind, what, content in steps(PAGE.read_text(encoding="utf-8")):
        if kind == "file":
            (cwd / what).write_text(content, encoding="utf-8")
            continue
        words = shlex.split(what)
        if words[0] == "cd":
            cwd = cwd / words[1]
            continue
        run = subprocess.run(what, shell=True, cwd=cwd, env=env, capture_output=True, text=True)
        assert run.returncode == 0, f"{what}\n{run.stdout[-2000:]}\n{run.stderr[-2000:]}"
        done.append(words[:2])
        said[what] = run.stdout + run.stderr
    assert ["nes", "study"] in done and ["nes", "export"] in done
    # the page says that 64 designs leave the surrogate below its bar and the study explores 256 more
    assert "below 0.5: exploring 256 more trials" in said["nes study launch study.toml"]
    spec = (cwd / "nes-spec.md").read_text()
    assert spec.startswith("# NES specification: study my_car") and "kn ±5 %, Jn ±2 %, cn ±5 %" in spec
    assert (cwd / "report" / "report.html").exists() and (cwd / "campbell.png").stat().st_size > 10_000
    calibrated = (cwd / "drivetrain.toml").read_text()
    assert "nes calibrate" in calibrated and "k4 = 3000.0" not in calibrated
