"""requirements.lock against pyproject.toml, and tools/check_lock.py on known differences."""

import importlib.util
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("check_lock", REPO / "tools" / "check_lock.py")
check_lock = importlib.util.module_from_spec(spec)
spec.loader.exec_module(check_lock)


def test_every_requirement_is_pinned_in_its_range():
    """Each dependency and extra (test, dashboard, lint) requirement has a pin that its range admits (else:
    tools/lock.sh)."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    pins = check_lock.read_lock(REPO / "requirements.lock")
    requirements = [
        Requirement(r)
        for r in project["dependencies"]
        + project["optional-dependencies"]["test"]
        + project["optional-dependencies"]["dashboard"]
        + project["optional-dependencies"]["lint"]
    ]
    assert len(requirements) >= 12
    for req in requirements:
        name = check_lock.normalise(req.name)
        assert name in pins, f"{req.name} is not in requirements.lock: run tools/lock.sh"
        assert req.specifier.contains(pins[name], prereleases=True), f"{req} excludes the lock's {pins[name]}"


def test_read_lock_parses_pip_compile_output(tmp_path):
    """Comments, 'via' lines, markers and name spellings."""
    lock = tmp_path / "x.lock"
    lock.write_text("# header\nScikit_Learn==1.9.1\n    # via x\ntzdata==2026.6 ; sys_platform == 'win32'\n")
    assert check_lock.read_lock(lock) == {"scikit-learn": "1.9.1", "tzdata": "2026.6"}
    lock.write_text("numpy>=2\n")
    with pytest.raises(SystemExit, match="not an exact pin"):
        check_lock.read_lock(lock)


def test_problems_names_each_difference():
    """A changed version, a missing and an extra package are reported; pip and the project are not."""
    locked = {"numpy": "2.4.6", "scipy": "1.17.1", "pytest": "9.2.0"}
    present = {"numpy": "2.4.5", "scipy": "1.17.1", "greenlet": "3.2", "pip": "26.3", "nes-pipeline": "0.1.0"}
    assert check_lock.problems(locked, present) == [
        "numpy: installed 2.4.5, locked 2.4.6",
        "pytest: locked 9.2.0, not installed",
        "greenlet: installed 3.2, not in the lock",
    ]
    assert check_lock.problems(locked, present, partial=True) == [
        "numpy: installed 2.4.5, locked 2.4.6",
        "greenlet: installed 3.2, not in the lock",
    ]
    assert check_lock.problems(locked, {**locked, "pip": "1"}) == []
