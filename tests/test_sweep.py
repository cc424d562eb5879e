"""nes sweep: rows, no duplicates, the inertia limit, exploration's points, interrupt and resume, a real run."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys

import optuna
import pytest
from optimisation_helpers import FakeEvaluator, study_file

from pipeline.cli.main import main
from pipeline.config import load_study
from pipeline.objectives import NominalAEAR
from pipeline.optimisation import IndexedSampler
from pipeline.optimisation.search.sweep import Sweep, SweepError, sweep_params

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANOEUVRE = "first_gear_25_throttle"
PARAMS = ("kn1", "Jn1_percent", "cn1", "kn2", "Jn2_percent", "cn2")


def _space(tmp_path):
    return load_study(study_file(tmp_path)).search


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


class _Interrupting(FakeEvaluator):
    """Raises KeyboardInterrupt on its n-th batch, as Ctrl-C during a simulation."""

    def __init__(self, on_batch):
        super().__init__()
        self.on_batch = on_batch

    def evaluate(self, designs, excitation=1.0):
        if self.batches + 1 == self.on_batch:
            self.batches += 1
            raise KeyboardInterrupt
        return super().evaluate(designs, excitation)


def test_rows_distinct_feasible_and_exploration_points(tmp_path):
    space = _space(tmp_path)
    out = tmp_path / "s.csv"
    evaluator = FakeEvaluator()
    result = Sweep(space, NominalAEAR(evaluator), seed=3, batch_size=16).run(100, out)
    rows = _rows(out)
    assert result.n == result.evaluated_here == len(rows) == 100 and evaluator.batches == 7  # 6 × 16 + 4
    assert list(rows[0]) == ["index", *PARAMS, "inertia_percent", "aear", "ok", "reason"]
    assert [r["index"] for r in rows] == [str(i) for i in range(100)]
    keys = {tuple(r[k] for k in PARAMS) for r in rows}
    assert len(keys) == 100
    for r in rows:
        total = float(r["Jn1_percent"]) + float(r["Jn2_percent"])
        assert total <= 15.0 + 1e-9 and float(r["inertia_percent"]) == pytest.approx(total)
        for p in space.parameters:
            assert p.low <= float(r[p.name]) <= p.high
        if float(r["cn1"]) < 3e-4:  # the fake evaluator's failing region
            assert r["ok"] == "false" and "travel limit" in r["reason"] and r["aear"] == ""
        else:
            assert r["ok"] == "true" and r["reason"] == "" and math.isfinite(float(r["aear"]))
    ok = [r for r in rows if r["ok"] == "true"]
    assert 0 < len(ok) < 100 and result.failed == 100 - len(ok)
    assert result.best["index"] == max(ok, key=lambda r: float(r["aear"]))["index"]
    # row i is exactly what exploration trial i gets from the study's qmc sampler
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    s = optuna.create_study(sampler=IndexedSampler(space.names, "qmc", 3), directions=["maximize"])
    for i in range(20):
        trial = s.ask()
        params = space.suggest(trial)
        assert [float(rows[i][k]) for k in PARAMS] == [params[k] for k in PARAMS]
        s.tell(trial, 0.0)
    # the Sobol points cover the unit cube evenly: each parameter's decile holds ~10 % of the rows
    p = space.parameter("kn1")
    u = [(math.log(float(r["kn1"])) - math.log(p.low)) / (math.log(p.high) - math.log(p.low)) for r in rows]
    assert all(abs(sum(d / 10 <= x < (d + 1) / 10 for x in u) - 10) <= 2 for d in range(10))


def test_interrupt_then_resume_continues_exactly(tmp_path):
    space = _space(tmp_path)
    whole, part = tmp_path / "whole.csv", tmp_path / "part.csv"
    Sweep(space, NominalAEAR(FakeEvaluator()), batch_size=8).run(50, whole)
    with pytest.raises(KeyboardInterrupt):
        Sweep(space, NominalAEAR(_Interrupting(on_batch=3)), batch_size=8).run(50, part)
    assert len(_rows(part)) == 16  # the two finished batches are on disk
    with open(part, "a") as fh:  # and a row torn by a kill while writing
        fh.write("16,123.4,5")
    with pytest.raises(SweepError, match="exists: pass --resume"):
        Sweep(space, NominalAEAR(FakeEvaluator()), batch_size=8).run(50, part)
    evaluator = FakeEvaluator()
    result = Sweep(space, NominalAEAR(evaluator), batch_size=8).run(50, part, resume=True)
    assert result.evaluated_here == 34 and evaluator.batches == 5
    assert part.read_text() == whole.read_text()  # identical to the uninterrupted sweep
    # resuming a finished file evaluates nothing; a larger N extends it
    assert Sweep(space, NominalAEAR(FakeEvaluator())).run(50, part, resume=True).evaluated_here == 0
    assert Sweep(space, NominalAEAR(FakeEvaluator())).run(60, part, resume=True).evaluated_here == 10
    assert _rows(part)[:50] == _rows(whole)
    # a file killed right after its header continues with one header
    head = tmp_path / "head.csv"
    head.write_text(whole.read_text().splitlines()[0] + "\n")
    Sweep(space, NominalAEAR(FakeEvaluator()), batch_size=8).run(50, head, resume=True)
    assert head.read_text() == whole.read_text()
    # another seed's file is not continued
    with pytest.raises(SweepError, match="row 1 is not design 0 .* seed 1"):
        Sweep(space, NominalAEAR(FakeEvaluator()), seed=1).run(70, part, resume=True)
    assert len(_rows(part)) == 60  # and not touched
    # nor is a file that is not a sweep's, with or without a last newline
    for text in ("some notes", "a,b\n1,2\n3,"):
        other = tmp_path / "other.csv"
        other.write_text(text)
        with pytest.raises(SweepError, match="not a sweep's|not this sweep's"):
            Sweep(space, NominalAEAR(FakeEvaluator())).run(8, other, resume=True)
        assert other.read_text() == text


def test_two_manoeuvres_get_one_column_each(tmp_path):
    space = _space(tmp_path)
    assert sweep_params(space, 0, 5, 7) == sweep_params(space, 0, 0, 7)[5:]

    class Two(FakeEvaluator):
        manoeuvre_names = (MANOEUVRE, "third gear")

        def evaluate(self, designs, excitation=1.0):
            scores = super().evaluate(designs, excitation)
            for s in scores:
                s.manoeuvres.append(type(s.manoeuvres[0])("third gear", aear=1.0))
            return scores

    out = tmp_path / "two.csv"
    Sweep(space, NominalAEAR(Two()), batch_size=4).run(6, out)
    row = _rows(out)[0]
    assert {"aear_first_gear_25_throttle", "aear_third_gear"} <= set(row) and "aear" not in row


def test_cli_errors_are_one_line(tmp_path, capsys):
    config = study_file(tmp_path)
    for args, words in (
        (["--n", "0", "--out", str(tmp_path / "a.csv")], "--n must be a positive"),
        (["--n", "4", "--out", str(tmp_path / "no" / "a.csv")], "does not exist"),
        (["--n", "4", "--out", str(tmp_path / "a.csv"), "--manoeuvre", "x"], "no manoeuvre named"),
    ):
        assert main(["sweep", str(config), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err


@pytest.mark.slow
def test_real_sweep_of_16_designs(tmp_path):
    out = tmp_path / "real.csv"
    nes = os.path.join(os.path.dirname(sys.executable), "nes")
    proc = subprocess.run(
        [
            nes,
            "sweep",
            f"{REPO}/study_configs/first_gear_25_throttle.toml",
            "--n",
            "16",
            "--out",
            str(out),
            "--batch-size",
            "8",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "16 designs" in proc.stdout and "designs/s" in proc.stdout and "best: design" in proc.stdout
    rows = _rows(out)
    assert len(rows) == 16 and sum(r["ok"] == "true" for r in rows) >= 8
    aear = [float(r["aear"]) for r in rows if r["ok"] == "true"]
    assert len(set(aear)) == len(aear) and max(aear) > 0  # real, distinct scores


@pytest.mark.slow
def test_batches_in_flight_write_the_rows_of_one_batch_at_a_time(tmp_path, monkeypatch):
    """Two batches evaluated at once (threads sharing the evaluator, its simulator and estimator caches) give the
    file that one batch at a time gives, byte for byte."""
    from pipeline.optimisation.search import sweep
    from pipeline.scoring import Evaluator

    study = load_study(f"{REPO}/study_configs/first_gear_25_throttle.toml")
    files = []
    for in_flight in (1, 2):
        monkeypatch.setattr(sweep, "IN_FLIGHT", in_flight)
        files.append(tmp_path / f"in_flight_{in_flight}.csv")
        Sweep(study.search, NominalAEAR(Evaluator(study)), batch_size=4).run(14, files[-1])
    assert len(_rows(files[0])) == 14
    assert files[0].read_bytes() == files[1].read_bytes()
