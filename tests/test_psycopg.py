"""PostgreSQL drivers: a plain postgresql:// URL is psycopg (3) for nes and Optuna's own CLI alike; the explicit
postgresql+psycopg2:// URL still works."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import optuna
import psycopg
import pytest
from optimisation_helpers import FakeEvaluator, pg_url, study_file  # noqa: F401  (fixture)

from pipeline.cli.main import main
from pipeline.optimisation import OptimisationStudy
from storage import StorageError, create_engine, parse_url

pytestmark = pytest.mark.slow  # subprocesses, servers or whole studies: not in `pytest -m "not slow"`

NAME = "plain_url_study"


def test_plain_url_means_psycopg3_and_psycopg2_stays():
    assert parse_url("postgresql://u@h/db").drivername == "postgresql+psycopg"
    assert parse_url("postgresql+psycopg2://u@h/db").drivername == "postgresql+psycopg2"
    assert parse_url("postgresql+psycopg://u@h/db").drivername == "postgresql+psycopg"


def test_unreachable_server_through_psycopg3_is_one_line(monkeypatch):
    """psycopg (3) is given the short connect timeout too, and its error is one line without the password."""
    calls = []
    real_connect = psycopg.connect

    def connect(*args, **kwargs):
        calls.append(kwargs)
        return real_connect(*args, **kwargs)

    monkeypatch.setattr(psycopg, "connect", connect)
    with pytest.raises(StorageError) as info:
        create_engine("postgresql://postgres:topsecret@127.0.0.1:1/x")
    assert calls and all(0 < int(c["connect_timeout"]) <= 10 for c in calls), calls
    text = str(info.value)
    assert text.startswith("cannot reach database at postgresql+psycopg://postgres:***@127.0.0.1:1/x")
    assert "topsecret" not in text and "\n" not in text


def test_study_made_by_nes_on_a_plain_url_is_listed_by_optuna_cli(tmp_path, pg_url, capsys):  # noqa: F811
    """nes explores under postgresql://; `optuna studies` (SQLAlchemy's own reading of the URL) lists the study
    with the trial count that psycopg2 reads back; `nes studies` works under either URL."""
    config = study_file(tmp_path, n_trials=8, batch_size=8, name=NAME)
    OptimisationStudy.launch(config, pg_url, name=NAME).explore(FakeEvaluator())
    optuna_cli = Path(sys.executable).with_name("optuna")
    done = subprocess.run(
        [str(optuna_cli), "studies", "--storage", pg_url, "-f", "json"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert done.returncode == 0, done.stderr
    listed = {s["name"]: s for s in json.loads(done.stdout)}
    psycopg2_url = pg_url.replace("postgresql://", "postgresql+psycopg2://", 1)
    trials = optuna.load_study(study_name=NAME, storage=psycopg2_url).get_trials(deepcopy=False)
    assert len(trials) >= 8 and listed[NAME]["n_trials"] == len(trials)
    for url in (pg_url, psycopg2_url):
        capsys.readouterr()
        assert main(["studies", "--storage", url]) == 0
        assert NAME in capsys.readouterr().out
