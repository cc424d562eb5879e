"""The robust objective ([robustness]): statistics, common random numbers, one-line errors, and what it exports."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import CONFIGS
from optimisation_helpers import FakeEvaluator, study_file
from scipy import stats as scipy_stats

from pipeline.cli.main import main
from pipeline.config import ConfigError, load_study
from pipeline.model.nes import Design
from pipeline.objectives import OBJECTIVES, NominalAEAR, RobustAEAR, Robustness, make_objective, statistic, trial_record
from pipeline.optimisation import OptimisationStudy
from pipeline.scoring import DesignScore, Evaluator, ManoeuvreScore, excitation_factors
from storage import StudyRepository

MANOEUVRE = "first_gear_25_throttle"
DESIGN = Design.from_arrays([3.0e4, 2.0e6], [6.0, 5.0], [1.0e-3, 2.0e-3], "a design")


class MemberIndex(FakeEvaluator):
    """AEAR = the member's number (0 for the nominal design): member values 1..draws, known in advance."""

    def evaluate(self, designs, excitation=1.0):
        scores = []
        for d in designs:
            k = int(d.name.rsplit(" ", 1)[1]) if " member " in d.name else 0
            scores.append(DesignScore(d, d.inertia_percent, 15.0, [ManoeuvreScore(self.manoeuvre, aear=float(k))]))
        return scores


class Recording(FakeEvaluator):
    """Keeps every (design, excitation) it was asked to score."""

    def __init__(self):
        super().__init__()
        self.calls = []

    def evaluate(self, designs, excitation=1.0):
        self.calls += list(zip(designs, excitation_factors(excitation, len(designs))))
        return super().evaluate(designs, excitation)


def short_study(folder, draws: int):
    """The shipped 1st-gear study on a 1-s run-up (1000 -> 1800 rpm), with ``draws`` robust members."""
    text = (CONFIGS / "first_gear_25_throttle.toml").read_text().split("[robustness]")[0]
    path = folder / "short.toml"
    path.write_text(
        text.replace('file = "drivetrains/', f'file = "{CONFIGS}/drivetrains/')
        .replace('design = "designs/', f'design = "{CONFIGS}/designs/')
        .replace("duration_s = 8.0", "duration_s = 1.0")
        .replace("end_rpm = 6000.0", "end_rpm = 1800.0")
        + f"[robustness]\ndraws = {draws}\n"
    )
    return path


def test_statistics_known_answers():
    values = np.arange(1.0, 11.0)
    assert statistic(values, "mean") == 5.5
    assert statistic(values, "quantile", 0.1) == pytest.approx(1.9)  # 1 + 0.1·(10 − 1), linear interpolation
    assert statistic(values, "cvar", 0.2) == 1.5  # the worst 2 of 10
    assert statistic(values, "cvar", 0.25) == 2.0  # ceil(2.5) = 3 worst
    # the same, along the last axis of a batch
    np.testing.assert_array_equal(statistic(np.stack([values, 2 * values]), "mean"), [5.5, 11.0])


@pytest.mark.parametrize("kind, q, expected", [("mean", 0.1, 8.5), ("quantile", 0.1, 2.5), ("cvar", 0.25, 2.5)])
def test_objective_aggregates_members_not_the_nominal(kind, q, expected):
    objective = RobustAEAR(MemberIndex(), Robustness(draws=16, statistic=kind, quantile=q))
    score = objective.evaluate([DESIGN])[0]
    assert score.ok and score.values[MANOEUVRE] == pytest.approx(expected)
    assert score.aear[MANOEUVRE] == 0.0  # member 0: the design as specified
    np.testing.assert_array_equal(score.members[MANOEUVRE], np.arange(1.0, 17.0))
    robust = score.attrs["robust"]
    assert robust["mean"][MANOEUVRE] == 8.5 and robust["positive_share"][MANOEUVRE] == 1.0
    assert robust["std"][MANOEUVRE] == pytest.approx(np.std(np.arange(1, 17), ddof=1))
    assert robust["p10"][MANOEUVRE] == pytest.approx(2.5)


def test_members_are_common_random_numbers_within_the_tolerances():
    settings = Robustness(draws=32, kn_tolerance=0.05, cn_tolerance=0.1, Jn_tolerance=0.02, excitation_range=(0.8, 1.2))
    recorder = Recording()
    other = Design.from_arrays([1.0e5, 5.0e3], [2.0, 9.0], [1.0e-1, 5.0e-4], "another design")
    RobustAEAR(recorder, settings).evaluate([DESIGN, other])
    by_design = {name: [(d, e) for d, e in recorder.calls if d.name.startswith(name)] for name in ("a ", "another")}
    assert [len(v) for v in by_design.values()] == [33, 33]
    ratios = {}
    for name, base in (("a ", DESIGN), ("another", other)):
        calls = sorted(by_design[name], key=lambda c: int(c[0].name.rsplit(" ", 1)[1]) if "member" in c[0].name else 0)
        assert calls[0] == (base, 1.0)  # the nominal run, unperturbed
        ratios[name] = np.array(
            [
                [m.kn / n.kn, m.Jn_percent / n.Jn_percent, m.cn / n.cn, e]
                for d, e in calls[1:]
                for m, n in zip(d.nes, base.nes)
            ]
        )
    np.testing.assert_allclose(ratios["a "], ratios["another"], rtol=1e-15)  # the same draws for every design
    r = ratios["a "]
    for column, tol in enumerate((0.05, 0.02, 0.1)):
        assert np.all(np.abs(r[:, column] - 1) <= tol)
        # scrambled Sobol: one point in each of the 32 equal strata of every coordinate (uniform, not clumped)
        strata = np.floor((r[:, column] - (1 - tol)) / (2 * tol) * 32).astype(int)
        assert sorted(strata[::2]) == list(range(32))
    assert np.all((0.8 <= r[:, 3]) & (r[:, 3] <= 1.2))
    assert scipy_stats.kstest((r[::2, 3] - 0.8) / 0.4, "uniform").pvalue > 0.5


def test_a_failed_member_fails_the_design():
    class FailsMember3(MemberIndex):
        def evaluate(self, designs, excitation=1.0):
            scores = super().evaluate(designs, excitation)
            for s in scores:
                if s.design.name.endswith("member 3"):
                    s.manoeuvres[0] = ManoeuvreScore(self.manoeuvre, ok=False, reason="NES travel limit exceeded")
            return scores

    score = RobustAEAR(FailsMember3(), Robustness(draws=8)).evaluate([DESIGN])[0]
    record = trial_record(score, [MANOEUVRE])
    assert not score.ok and not record.ok and record.values is None
    assert "member 3" in record.user_attrs["failure"] and "travel limit" in record.user_attrs["failure"]


@pytest.mark.slow
def test_robust_score_is_bitwise_the_same_in_any_batch_and_process(tmp_path):
    """The real simulator on a short run-up: a design's score does not depend on its batch or its process."""
    study_path = short_study(tmp_path, draws=4)
    study = load_study(study_path)
    objective = make_objective(study)
    assert isinstance(objective, RobustAEAR)
    others = [Design.from_arrays([1e4 * (k + 2), 1e6], [3.0, 4.0], [1e-3, 1e-2], f"other {k}") for k in range(3)]
    alone = objective.evaluate([DESIGN])[0].values[MANOEUVRE]
    batched = objective.evaluate([others[0], DESIGN, *others[1:]])[1].values[MANOEUVRE]
    script = (
        f"from pipeline.config import load_study\nfrom pipeline.objectives import make_objective\n"
        f"from pipeline.model.nes import Design\n"
        f"d = Design.from_arrays([3.0e4, 2.0e6], [6.0, 5.0], [1.0e-3, 2.0e-3], 'a design')\n"
        f"print(repr(make_objective(load_study({str(study_path)!r})).evaluate([d])[0].values[{MANOEUVRE!r}]))"
    )
    other_process = float(
        subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    )
    assert math.isfinite(alone)
    assert alone == batched == other_process, (
        f"alone {alone!r}, in a batch {batched!r}, other process {other_process!r}"
    )


def test_members_of_every_design_share_one_call_and_score_as_alone(tmp_path):
    """The robust objective sends every design's members to the evaluator in one call with one factor each;
    the real Evaluator scores a design at factor f in such a mixed batch bitwise as alone at f."""
    recorder = Recording()
    other = Design.from_arrays([1.0e5, 5.0e3], [2.0, 9.0], [1.0e-1, 5.0e-4], "another design")
    RobustAEAR(recorder, Robustness(draws=8)).evaluate([DESIGN, other])
    assert recorder.batches == 1 and len(recorder.calls) == 18
    assert len({f for _, f in recorder.calls}) == 9  # 1.0 and the 8 members' factors
    evaluator = Evaluator(load_study(short_study(tmp_path, draws=0)))
    designs = [DESIGN, other, DESIGN, other, DESIGN]
    factors = [1.15, 0.85, 1.0, 1.2, 0.9]
    mixed = evaluator.evaluate(designs, excitation=factors)
    for d, f, score in zip(designs, factors, mixed):
        alone = evaluator.evaluate([d], excitation=f)[0].manoeuvres[0]
        got = score.manoeuvres[0]
        assert got.ok and math.isfinite(got.aear)
        assert (got.aear, got.peak_locked, got.peak_active) == (alone.aear, alone.peak_locked, alone.peak_active)
    assert mixed[0].aear != mixed[2].aear  # the factor matters


def test_members_keeping_jn_share_the_locked_model(tmp_path):
    """[robustness] Jn_tolerance = 0: the members share their design's locked system, which the Evaluator then
    simulates once and scales; the robust score equals the one with every member's locked model simulated
    apart, to rounding."""
    path = short_study(tmp_path, draws=4)
    path.write_text(path.read_text() + "Jn_tolerance = 0.0\n")
    study = load_study(path)
    shared, apart = Evaluator(study), Evaluator(study, share_locked=False)
    assert shared.share_locked and not Evaluator(load_study(short_study(tmp_path, draws=4))).share_locked
    a = make_objective(study, shared, keep_members=True).evaluate([DESIGN])[0]
    b = make_objective(study, apart, keep_members=True).evaluate([DESIGN])[0]
    assert a.ok and b.ok
    assert a.aear == b.aear  # member 0, factor 1: the same run
    np.testing.assert_allclose(a.members[MANOEUVRE], b.members[MANOEUVRE], rtol=1e-9)
    peaks = [[m.manoeuvres[0].peak_locked for m in s.member_scores] for s in (a, b)]
    np.testing.assert_allclose(*peaks, rtol=1e-12)


PLATEAU = 1000.0
PEAK = 1500.0


class PeakBesidePlateau(FakeEvaluator):
    """AEAR over log10 kn1: a broad plateau (height 1000, σ 0.7 decades) at 4 and a narrow peak (1500 high,
    σ 0.04 decades) at 6.  Under a ±40 % kn tolerance the peak's members mostly miss it."""

    def evaluate(self, designs, excitation=1.0):
        scores = []
        for d in designs:
            x = math.log10(d.nes[0].kn)
            aear = PLATEAU * math.exp(-0.5 * ((x - 4) / 0.7) ** 2) + PEAK * math.exp(-0.5 * ((x - 6) / 0.04) ** 2)
            scores.append(DesignScore(d, d.inertia_percent, 15.0, [ManoeuvreScore(self.manoeuvre, aear=aear)]))
        return scores


STAGES = """[stages]
hidden_layers = [32, 32]
cv_folds = 3
surrogate_min_r2 = -10.0
population_size = 16
generations = 10
n_candidates = 4
refine_steps = 2
refine_candidates = 4
trust_neighbours = 32
max_iterations = 1
"""


@pytest.mark.slow
def test_robust_study_exports_the_plateau_nominal_the_peak(tmp_path):
    tables = {}
    for name, extra in (
        ("nominal", ""),
        ("robust", "[robustness]\ndraws = 16\nkn_tolerance = 0.4\nexcitation_range = [1.0, 1.0]\ncheck_draws = 64\n"),
    ):
        path = study_file(tmp_path, n_trials=256, batch_size=64, extra=STAGES + extra, name=name)
        tables[name] = OptimisationStudy.launch(path, f"sqlite:///{tmp_path}/{name}.db").run(PeakBesidePlateau())
    nominal, robust = tables["nominal"], tables["robust"]
    assert abs(math.log10(nominal["nes"][0]["kn"]) - 6) < 0.1 and nominal["aear"][MANOEUVRE] > PLATEAU
    assert nominal["robust"] is None and nominal["value"] == nominal["aear"]
    assert abs(math.log10(robust["nes"][0]["kn"]) - 4) < 0.5
    r = robust["robust"]
    assert r["statistic"] == "mean AEAR" and r["value"] == robust["value"]
    # the search's 16 members, then its 8 best designs re-scored on 64 members of the same sequence
    assert r["search_draws"] == 16 and r["draws"] == 64 and r["confirmed"] == 8
    check = r["out_of_sample"]
    assert check["draws"] == 64
    # the out-of-sample mean agrees with the in-sample one within a few standard errors (independent draws)
    assert abs(check["value"][MANOEUVRE] - r["value"][MANOEUVRE]) < 4 * check["stderr"][MANOEUVRE] + 1e-9
    assert check["value"][MANOEUVRE] > 0.9 * PLATEAU
    # the plateau's robust value beats what the peak delivers to built units, on the same draws
    objective = RobustAEAR(PeakBesidePlateau(), Robustness(draws=64, kn_tolerance=0.4, excitation_range=(1, 1), seed=7))
    at_peak, at_plateau = objective.evaluate(
        [Design.from_arrays([1e6, 1e5], [5, 5], [1e-2, 1e-2]), Design.from_arrays([1e4, 1e5], [5, 5], [1e-2, 1e-2])]
    )
    assert at_plateau.values[MANOEUVRE] > at_peak.values[MANOEUVRE]


@pytest.mark.parametrize(
    "table, words",
    [
        ("draws = 1", "'draws' must be 0 (nominal) or at least 2"),
        ("draws = -3", "'draws' must be a whole number >= 0"),
        ("draws = 2.5", "'draws' must be a whole number"),
        ("statistic = 'median'", "'statistic' must be one of"),
        ("statistic = 3", "'statistic' must be a string"),
        ("quantile = 1.5", "'quantile' must lie in (0, 1)"),
        ("draws = 8\nstatistic = 'cvar'\nquantile = 0.05", "must be at least 1"),
        ("excitation_range = [1.2, 0.8]", "'excitation_range' must be [lo, hi] with 0 < lo <= hi"),
        ("excitation_range = 1.0", "'excitation_range' must be [lo, hi]"),
        ("kn_tolerance = 1.0", "'kn_tolerance' must lie in [0, 1)"),
        ("Jn_tolerance = nan", "'Jn_tolerance' must be finite"),
        ("cn_tolerance = true", "'cn_tolerance' must be a number"),
        ("seeds = 3", "unknown key 'seeds'"),
    ],
)
def test_bad_robustness_is_one_line(tmp_path, capsys, table, words):
    path = study_file(tmp_path, extra=f"[robustness]\n{table}\n")
    with pytest.raises(ConfigError, match=f"\\[robustness\\]: .*{_escape(words)}"):
        load_study(path)
    assert main(["modes", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "[robustness]" in err and "Traceback" not in err


def _escape(text: str) -> str:
    import re

    return re.escape(text)


def test_nominal_objective_is_the_default_and_draws_zero():
    plain = load_study(CONFIGS / "third_gear_full_throttle.toml")
    objective = make_objective(
        dataclasses.replace(plain, robustness=Robustness(draws=0)), FakeEvaluator("third_gear_full_throttle")
    )
    assert isinstance(objective, NominalAEAR)
    shipped = load_study(CONFIGS / "first_gear_25_throttle.toml")
    assert shipped.robustness.draws >= 8 and isinstance(make_objective(shipped, FakeEvaluator()), RobustAEAR)


def test_a_registered_objective_is_chosen_by_its_own_rule(monkeypatch):
    """A new objective is one subclass plus its registration: make_objective picks it when it says the study
    asks for it, and the study's usual objective otherwise."""

    class Sentinel(NominalAEAR):
        name = "sentinel"

        @classmethod
        def asked_for(cls, study):
            return study.name == "asks for the sentinel"

    monkeypatch.setitem(OBJECTIVES, Sentinel.name, Sentinel)
    shipped = load_study(CONFIGS / "first_gear_25_throttle.toml")
    assert type(make_objective(shipped, FakeEvaluator())) is RobustAEAR
    asking = dataclasses.replace(shipped, name="asks for the sentinel", robustness=Robustness(draws=0))
    assert type(make_objective(asking, FakeEvaluator())) is Sentinel


def test_excitation_scales_the_oscillation_only():
    """A manoeuvre scaled by s: oscillation ×s, the mean rotation unchanged; the locked AEAR-free response
    scales linearly (the locked model is linear in its input)."""
    study = load_study(CONFIGS / "first_gear_25_throttle.toml")
    run_up = study.manoeuvre().manoeuvre
    t = np.linspace(0.0, 2.0, 501)
    base, scaled = run_up.flywheel(t), run_up.scaled(1.3).flywheel(t)
    np.testing.assert_array_equal(scaled.mean_speed_rad_s, base.mean_speed_rad_s)
    np.testing.assert_allclose(scaled.oscillation_rad, 1.3 * base.oscillation_rad, rtol=1e-15, atol=0)
    assert run_up.scaled(1.0) is run_up


@pytest.mark.slow
def test_nes_evaluate_shows_the_distribution(tmp_path, capsys):
    path = short_study(tmp_path, draws=4)
    assert main(["evaluate", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    robust = out["robust"]
    assert robust["draws"] == 4 and robust["statistic"] == "mean"
    assert robust["value"][MANOEUVRE] == pytest.approx(robust["mean"][MANOEUVRE])
    plot = tmp_path / "spectra.png"
    assert main(["evaluate", str(path), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "robust: 4 members" in text and "mean AEAR" in text
    import matplotlib.image

    image = matplotlib.image.imread(tmp_path / "spectra_robust.png")
    assert image.shape[0] > 100 and image[..., :3].std() > 0.05  # drawn, not blank


@pytest.mark.slow
def test_confirm_stage_extends_the_same_members(tmp_path):
    """Member k scores k: the search's value is the mean of 1..16, the confirmed one the mean of 1..64 (the
    same sequence, 48 members more), and the export reports the confirmed one."""
    path = study_file(
        tmp_path,
        n_trials=32,
        batch_size=16,
        extra=STAGES.replace("refine_steps = 2", "refine_steps = 0")
        + "[robustness]\ndraws = 16\nconfirm_candidates = 3\nconfirm_draws = 64\ncheck_draws = 8\n",
    )
    study = OptimisationStudy.launch(path, f"sqlite:///{tmp_path}/c.db")
    table = study.run(MemberIndex())
    r = table["robust"]
    assert r["search_value"][MANOEUVRE] == 8.5 and r["value"][MANOEUVRE] == 32.5 and r["confirmed"] == 3
    assert r["out_of_sample"]["value"][MANOEUVRE] == 4.5  # mean of 1..8
    confirm = StudyRepository(f"sqlite:///{tmp_path}/c.db").stage(study.name, "confirm")
    assert confirm.state == "done" and len(confirm.payload["candidates"]) == 3


def test_environment_recorded_with_the_study_and_its_trials(tmp_path, capsys):
    """The creating process's fingerprint is the study's; each trial names its process's; another environment
    is recorded beside it and warned about once, naming what differs."""
    from pipeline.environment import environment_fingerprint, fingerprint_hash

    url = f"sqlite:///{tmp_path}/e.db"
    path = study_file(tmp_path, n_trials=16, batch_size=8)
    study = OptimisationStudy.launch(path, url)
    mine = fingerprint_hash(environment_fingerprint())
    assert study.environment_hash == mine and study.environment_note is None
    study.explore(FakeEvaluator())
    assert {t.user_attrs["environment"] for t in study.optuna_study.get_trials()} == {mine}
    other = dict(environment_fingerprint(), numpy="0.0.0")
    study.optuna_study.set_user_attr("environment", fingerprint_hash(other))  # as if another machine made it
    study.optuna_study.set_user_attr(f"environment:{fingerprint_hash(other)}", other)
    again = OptimisationStudy.launch(path, url)
    assert again.environment_note is not None and "numpy" in again.environment_note
    assert again.environments()["processes"] == sorted([mine, fingerprint_hash(other)])
    assert main(["study", "status", "fake_study", "--storage", url]) == 0
    assert f"environment: {fingerprint_hash(other)}" in capsys.readouterr().out


@pytest.mark.slow
def test_status_counts_every_simulation_the_evaluator_ran(tmp_path, capsys):
    """`nes study status`'s simulations per stage against the evaluator's own log of every design it simulated
    (the designs, their members, the Confirm stage's re-scoring and the export's out-of-sample check)."""
    from test_stages import FAST_STAGES

    log = tmp_path / "evaluated.jsonl"
    robust = "[robustness]\ndraws = 4\nconfirm_candidates = 2\nconfirm_draws = 8\ncheck_draws = 6\n"
    config = study_file(tmp_path, n_trials=64, batch_size=32, extra=FAST_STAGES + robust)
    url = f"sqlite:///{tmp_path}/cost.db"
    study = OptimisationStudy.launch(config, url)
    study.run(FakeEvaluator(log=str(log)))
    capsys.readouterr()
    assert main(["study", "status", "fake_study", "--storage", url]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.strip().startswith("simulations:"))
    total, parts = line.split(":", 1)[1].split(" (", 1)
    spent = {stage: int(n) for stage, n in (p.split() for p in parts.split(")")[0].split(", "))}
    assert int(total) == sum(spent.values()) == len(log.read_text().splitlines())
    explored = [t for t in study.optuna_study.get_trials() if t.user_attrs.get("stage") == "explore"]
    # 4 members: too few to race, in the search and so in Confirm; Confirm reads each candidate's 4 search
    # members from its trial and simulates its other 4 and its nominal design
    assert spent["explore"] == 5 * len(explored) and spent["confirm"] == 2 * (8 - 4 + 1) and spent["check"] == 7
    assert {"verify", "refine"} <= set(spent)
