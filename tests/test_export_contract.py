"""The export's JSON contract, written once in docs/optimisation.md ("Export format"), against real exports of a
robust and a nominal study: every field the documentation names is there, and nothing undocumented."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest
from conftest import DRIVETRAIN_TOML
from optimisation_helpers import FakeEvaluator, study_file
from test_stages import FAST_STAGES, MANOEUVRE

from pipeline.cli.main import main
from pipeline.optimisation import OptimisationStudy
from storage import StudyRepository

pytestmark = pytest.mark.slow  # whole studies

DOC = Path(__file__).resolve().parents[1] / "docs" / "optimisation.md"
ROBUST = "[robustness]\ndraws = 4\nconfirm_candidates = 2\nconfirm_draws = 8\ncheck_draws = 8\n"


def documented() -> dict[str, str]:
    """field -> its description, from the table of the "Export format" section."""
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## Export format") :]
    section = section[: section.index("\n## ", 3)]
    return dict(re.findall(r"^\| `(\w+)` \| (.*) \|$", section, re.M))


def check(export: dict, fields: dict[str, str]) -> None:
    assert set(export) == set(fields)
    for field, text in fields.items():
        value = export[field]
        if text.startswith("per manoeuvre"):
            assert set(value) == set(export["manoeuvres"]), field
        for name, keys in re.findall(r"(?:`(\w+)` )?`\{([^}]*)\}`", text):
            keys = [k.strip() for k in keys.split(",")]
            exact = "..." not in keys
            keys = [k for k in keys if k != "..."]
            if value is None:
                assert "null" in text, field
                continue
            for item in value if isinstance(value, list) else [value]:
                item = item[name] if name else item
                assert (set(item) == set(keys)) if exact else set(keys) <= set(item), (field, name, sorted(item))


@pytest.mark.parametrize("robust", [True, False])
def test_a_real_export_has_the_documented_fields(tmp_path, robust):
    fields = documented()
    assert len(fields) >= 15 and "robust" in fields
    config = study_file(
        tmp_path,
        n_trials=64,
        batch_size=32,
        name="contract",
        extra=FAST_STAGES.replace("max_iterations = 2", "max_iterations = 1") + (ROBUST if robust else ""),
    )
    url = f"sqlite:///{tmp_path}/c.db"
    OptimisationStudy.launch(config, url).run(FakeEvaluator())
    export = json.loads(StudyRepository(url).export("contract", "json").content)
    assert export["manoeuvres"] == [MANOEUVRE] and (export["robust"] is not None) == robust
    check(export, fields)


def test_the_supplier_sheet_gives_what_a_supplier_builds_from(tmp_path, capsys):
    """`nes export --format supplier` on a robust study: the NES table with the tolerances the study assumed, Jn in
    kg·m² from the drivetrain file's own J3, a built unit's mean and P10, the inertia and the study's identity."""
    config = study_file(tmp_path, n_trials=64, batch_size=32, name="sheet", extra=FAST_STAGES + ROBUST)
    url = f"sqlite:///{tmp_path}/s.db"
    OptimisationStudy.launch(config, url).run(FakeEvaluator())
    export = json.loads(StudyRepository(url).export("sheet", "json").content)
    assert main(["export", "sheet", "--storage", url, "--format", "supplier"]) == 0
    sheet = capsys.readouterr().out
    with open(DRIVETRAIN_TOML, "rb") as fh:
        J3 = tomllib.load(fh)["J3"]
    for i, nes in enumerate(export["nes"], start=1):
        kn, jn, cn, kg = nes["kn"], nes["Jn_percent"], nes["cn"], nes["Jn_percent"] / 100 * J3
        row = (
            f"| {i} | {kn:.4g} ({0.95 * kn:.4g}–{1.05 * kn:.4g}) | {jn:.3f} ({0.98 * jn:.3f}–{1.02 * jn:.3f}) | "
            f"{kg:.4g} ({0.98 * kg:.4g}–{1.02 * kg:.4g}) | {cn:.4g} ({0.95 * cn:.4g}–{1.05 * cn:.4g}) |"
        )
        assert row in sheet, sheet
    robust = export["robust"]
    assert f"mean AEAR {robust['mean'][MANOEUVRE]:.5g}" in sheet and f"P10 {robust['p10'][MANOEUVRE]:.5g}" in sheet
    assert f"total added inertia: {export['inertia_percent']:.3f} % of J3 (limit 15 %)" in sheet
    assert StudyRepository(url).study("sheet").config_hash in sheet
    assert "kn ±5 %, Jn ±2 %, cn ±5 %, with the engine's excitation ×0.8–1.2" in sheet
