"""`nes report`: a finished fake study's report against the storage read through Optuna directly."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import numpy as np
import optuna
import pytest
from conftest import pixel_std
from optimisation_helpers import FakeEvaluator, study_file
from optuna.trial import TrialState
from test_stages import FAST_STAGES, MANOEUVRE, _TwoManoeuvres, add_second_manoeuvre

from pipeline.cli.main import main
from pipeline.optimisation import OptimisationStudy
from storage import StudyRepository

pytestmark = pytest.mark.slow  # subprocesses, servers or whole studies: not in `pytest -m "not slow"`

NAME = "report_study"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A fake study run through every stage (explore, surrogate, GA, verify, refine, export)."""
    folder = tmp_path_factory.mktemp("report")
    url = f"sqlite:///{folder}/r.db"
    config = study_file(
        folder,
        n_trials=64,
        batch_size=32,
        name=NAME,
        extra=FAST_STAGES.replace("max_iterations = 2", "max_iterations = 1"),
    )
    table = OptimisationStudy.launch(config, url).run(FakeEvaluator())
    return folder, url, table


def test_report_numbers_equal_the_storage(finished, capsys):
    folder, url, table = finished
    out = folder / "out"
    assert main(["report", NAME, "--storage", url, "--out", str(out)]) == 0
    assert "report.html" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    trials = optuna.load_study(study_name=NAME, storage=url).get_trials()
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = max(complete, key=lambda t: t.value)
    assert summary["best"] == {"trial": best.number, "score": best.value}
    explored = [t for t in complete if t.user_attrs["stage"] == "explore"]
    assert summary["best_explore"]["score"] == max(t.value for t in explored)
    per_stage = Counter((t.user_attrs["stage"], t.state.name) for t in trials)
    assert {(s, state): n for s, states in summary["stage_counts"].items() for state, n in states.items()} == dict(
        per_stage
    )
    assert summary["trials"] == len(trials)
    # the surrogate cross-validated again on every completed design: the analytic AEAR is smooth, so it is learnt
    again = summary["cross_validation"]
    stored_r2 = StudyRepository(url).surrogate(NAME).cv_r2
    print(f"\ncross-validated again on {again['n']} designs: R² {again['r2']:.4f} (stored fit: {stored_r2:.4f})")
    assert again["n"] == len(complete) and again["r2"] > 0.9 and abs(again["r2"] - stored_r2) < 0.05
    stored = json.loads(StudyRepository(url).export(NAME, "json").content)
    assert summary["export"]["nes"] == stored["nes"] == table["nes"]
    assert summary["export"]["source"]["trial"] == best.number
    # the surrogate check: predicted (user attribute) against simulated of the completed verify trials
    verify = [t for t in complete if t.user_attrs["stage"] == "verify"]
    pred = np.array([t.user_attrs["predicted"][MANOEUVRE] for t in verify])
    sim = np.array([t.value for t in verify])
    check = summary["surrogate_check"]
    assert check["n"] == len(verify) > 1
    assert check["bias"] == pytest.approx(np.mean(pred - sim), rel=1e-12)
    assert check["r2"] == pytest.approx(1 - np.sum((sim - pred) ** 2) / np.sum((sim - sim.mean()) ** 2), rel=1e-12)
    # timings from the trials' own datetimes
    study_span = max(t.datetime_complete for t in trials) - min(t.datetime_start for t in trials)
    assert summary["timings"]["study"]["wall_s"] == pytest.approx(study_span.total_seconds())
    # fANOVA: the fake AEAR's largest term is in kn1 and kn2 (quadratic in their log10), none in cn2
    imp = summary["importances"][MANOEUVRE]
    # ranked: the parameters whose distribution is the same in every completed trial (Jn2's range depends on Jn1)
    fixed = {p for p in complete[0].params if len({t.distributions[p] for t in complete}) == 1}
    assert set(imp) == fixed and "Jn2_percent" not in fixed and "Jn2_percent" in summary["importance_note"]
    assert max(imp, key=imp.get) in ("kn1", "kn2")
    assert summary["environment"]["hash"] == stored["environment"]["hash"]
    pngs = sorted(out.glob("*.png"))
    assert {p.name for p in pngs} == {
        "convergence.png",
        "surrogate.png",
        "importances.png",
        "designs.png",
        "design.png",
        "slices.png",
    }
    # slices (simulated: their values against the fake's analytic AEAR in test_edges): the optimum and each
    # parameter ×/÷ 3 or ± 2 points, a Jn at or below 0 left out
    centre = summary["slices"][0]["params"]
    left_out = sum(centre[p] - 2.0 <= 0 for p in centre if p.startswith("Jn"))
    assert len(summary["slices"]) == 1 + 2 * len(centre) - left_out
    for png in pngs:
        assert pixel_std(png) > 0.05, png.name
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(pngs)
    assert f"{stored['nes'][0]['kn']:.4g}" in page


@pytest.mark.parametrize(
    "args, words",
    [
        (["report", "no_such_study"], "no_such_study"),
        (["report", NAME, "--storage", "postgresql://postgres:pw@127.0.0.1:1/x"], "cannot reach database"),
    ],
)
def test_missing_study_or_storage_is_one_line(finished, args, words):
    folder, url, _ = finished
    full = args + ([] if "--storage" in args else ["--storage", url]) + ["--out", str(folder / "bad")]
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli.main", *full], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nes report: error:") and words in lines[0], proc.stderr
    assert not (folder / "bad").exists()


def test_two_manoeuvres_robust_report_has_pareto_and_robust_figures(tmp_path):
    """Several manoeuvres: the Pareto front is Optuna's best_trials; a robust export: its figures and the
    Confirm stage's re-scored candidates."""
    config = study_file(
        tmp_path,
        n_trials=64,
        batch_size=32,
        name="multi",
        extra=FAST_STAGES.replace("max_iterations = 2", "max_iterations = 1")
        + "[robustness]\ndraws = 4\nconfirm_candidates = 2\n"
        "confirm_draws = 8\ncheck_draws = 8\n",
    )
    add_second_manoeuvre(config)
    url = f"sqlite:///{tmp_path}/m.db"
    table = OptimisationStudy.launch(config, url).run(_TwoManoeuvres())
    out = tmp_path / "out"
    assert main(["report", "multi", "--storage", url, "--out", str(out), "--no-simulate"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    study = optuna.load_study(study_name="multi", storage=url)
    assert summary["pareto_trials"] == sorted(t.number for t in study.best_trials)
    assert len(summary["confirmed"]) == 2 and summary["stage_counts"]["confirm"] == {"RESCORED": 2}
    assert summary["export"]["robust"] == table["robust"]
    for name in ("pareto.png", "robust.png"):
        assert pixel_std(out / name) > 0.05, name
    assert (out / "report.html").read_text().count("data:image/png;base64,") == 6


def test_exported_design_simulated_again_is_the_export(tmp_path):
    """A real (tiny, robust) study: the report simulates the exported design again on the Confirm stage's
    members and gets the exported statistic and nominal AEAR bitwise; its spectra/histogram figure is drawn."""
    from test_reproducible import NAME as TINY
    from test_reproducible import tiny_study

    url = f"sqlite:///{tmp_path}/tiny.db"
    table = OptimisationStudy.launch(tiny_study(tmp_path), url).run()
    out = tmp_path / "out"
    assert main(["report", TINY, "--storage", url, "--out", str(out)]) == 0
    again = json.loads((out / "summary.json").read_text())["simulated"]
    assert again["members"] == table["robust"]["draws"] == 8
    assert again["value"] == table["value"] and again["aear"] == table["aear"]
    assert pixel_std(out / "design.png") > 0.05
    assert "simulated again (8 members)" in (out / "report.html").read_text()


def test_report_without_simulating_reads_the_storage_only(tmp_path):
    """--no-simulate: with the study's config file gone, the report is written from the storage alone, and
    every row of the storage is as before."""
    import sqlite3
    from contextlib import closing

    config = study_file(tmp_path, n_trials=16, batch_size=8, name="read_only")
    url = f"sqlite:///{tmp_path}/ro.db"
    OptimisationStudy.launch(config, url).explore(FakeEvaluator())
    config.unlink()

    def rows() -> list[str]:
        with closing(sqlite3.connect(tmp_path / "ro.db")) as c:
            return list(c.iterdump())

    before = rows()
    out = tmp_path / "out"
    assert main(["report", "read_only", "--storage", url, "--out", str(out), "--no-simulate"]) == 0
    assert rows() == before
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 16 and "cross_validation" not in summary and "simulated" not in summary
    assert sum(r.startswith('INSERT INTO "trials"') for r in before) == 16  # the dump holds the study
