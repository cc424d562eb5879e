"""One ranking rule: ``nes study status``, ``nes query --top 1``, the export and ``nes report`` name the same best
design of a two-manoeuvre study — the one the compromise, computed here from the stored trials, picks."""

from __future__ import annotations

import json
import re

import numpy as np
import optuna
import pytest
from optimisation_helpers import study_file
from test_stages import FAST_STAGES, _TwoManoeuvres, add_second_manoeuvre

from pipeline.cli.main import main
from pipeline.optimisation import OptimisationStudy

pytestmark = pytest.mark.slow  # a whole study


def test_status_query_export_and_report_name_the_same_best(tmp_path, capsys):
    config = study_file(
        tmp_path,
        n_trials=64,
        batch_size=32,
        name="multi",
        extra=FAST_STAGES.replace("max_iterations = 2", "max_iterations = 1"),
    )
    add_second_manoeuvre(config)
    url = f"sqlite:///{tmp_path}/m.db"
    table = OptimisationStudy.launch(config, url).run(_TwoManoeuvres())

    # the rule from its definition: max over designs of min over manoeuvres of value_m / best value_m
    complete = [
        t
        for t in optuna.load_study(study_name="multi", storage=url).get_trials()
        if t.state == optuna.trial.TrialState.COMPLETE
    ]
    values = np.array([t.values for t in complete])
    assert (values.max(axis=0) > 0).all()  # the normalisation by the best value per manoeuvre: a plain ratio
    expected = complete[int(np.argmax((values / values.max(axis=0)).min(axis=1)))].number
    # ... which is neither the best of either manoeuvre nor the best worst value: the test tells the rules apart
    assert expected not in {complete[int(np.argmax(values[:, k]))].number for k in range(2)}
    assert expected != complete[int(np.argmax(values.min(axis=1)))].number

    capsys.readouterr()
    assert main(["study", "status", "multi", "--storage", url]) == 0
    status = int(re.search(r"best simulated [^:]*: trial (\d+)", capsys.readouterr().out)[1])
    assert main(["query", "multi", "--storage", url, "--top", "1", "--format", "json"]) == 0
    queried = json.loads(capsys.readouterr().out)[0]["number"]
    out = tmp_path / "out"
    assert main(["report", "multi", "--storage", url, "--out", str(out), "--no-simulate"]) == 0
    reported = json.loads((out / "summary.json").read_text())["best"]["trial"]

    assert status == queried == table["source"]["trial"] == reported == expected
