"""The racing rule against the exact distribution of the Wilcoxon signed-rank statistic (no ties: P(W+ = 0) is
2^-n, P(W+ <= w) a count of subsets of the ranks 1..n), its safety rule, ties and the pairing by member index."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import random

import numpy as np
import pytest
from optimisation_helpers import FakeEvaluator, study_file
from scipy import stats
from test_stages import FAST_STAGES

from pipeline.model.nes import Design
from pipeline.objectives import RobustAEAR, Robustness, ScoreAttr
from pipeline.objectives.racing import P_THRESHOLD, raced_out
from pipeline.optimisation import OptimisationStudy
from pipeline.optimisation.runtime.explorer import WARMUP_BATCH, Explorer
from pipeline.optimisation.runtime.references import member_median, trial_numbers
from pipeline.scoring import DesignScore, ManoeuvreScore
from storage import ConfigChangedError
from storage.trial_batches import study_storage

REFERENCE = {k: 3000.0 + 10.0 * k for k in range(16)}  # 16 members of a reference design


def _p_at_most(w: int, n: int) -> float:
    """P(W+ <= w) for n paired differences without ties or zeros: the share of subsets of {1..n} summing to <= w."""
    ranks = range(1, n + 1)
    count = sum(1 for r in range(n + 1) for subset in itertools.combinations(ranks, r) if sum(subset) <= w)
    return count / 2**n


def test_a_design_below_on_every_member_is_stopped_once_the_test_can_be_sure():
    """All differences negative: p = 2^-n, below 0.1 from n = 4 on; 3 members (p = 0.125) are not enough."""
    assert _p_at_most(0, 3) == 1 / 8 > P_THRESHOLD > _p_at_most(0, 4) == 1 / 16
    worse = {k: REFERENCE[k] - 100.0 - k for k in range(16)}  # distinct differences: no ties
    assert not raced_out({k: worse[k] for k in range(3)}, REFERENCE)
    assert raced_out({k: worse[k] for k in range(4)}, REFERENCE)


def test_a_design_whose_mean_is_better_is_never_stopped():
    """Seven members below by 1..7 and one above by 100: W+ = 8, p = 25/256 < 0.1 says "worse", but its mean is
    higher than the reference's on the same 8 members (not on all 16 of the reference: the rule is paired), and
    the safety rule keeps it."""
    assert _p_at_most(8, 8) == 25 / 256 < P_THRESHOLD
    members = {k: REFERENCE[k] - (k + 1) for k in range(7)} | {7: REFERENCE[7] + 100.0}
    assert sum(members.values()) > sum(REFERENCE[k] for k in range(8))
    assert sum(members.values()) / 8 < sum(REFERENCE.values()) / 16  # below the reference's mean over all 16
    assert not raced_out(members, REFERENCE)
    # the same ranks with the large difference negative: p = 2^-8, mean lower: stopped
    assert raced_out({k: REFERENCE[k] - (k + 1) for k in range(7)} | {7: REFERENCE[7] - 100.0}, REFERENCE)


def test_a_design_equal_to_the_reference_and_a_better_one_are_never_stopped():
    assert not raced_out(dict(REFERENCE), REFERENCE)
    assert not raced_out({k: v + 50.0 for k, v in REFERENCE.items()}, REFERENCE)


def test_only_the_members_both_hold_are_paired_whatever_their_order():
    """The design's 4 members (indices 5..8) against the same indices of the reference; any order of the keys."""
    worse = [(k, REFERENCE[k] - 200.0 - k) for k in (5, 6, 7, 8)]
    for _ in range(5):
        random.shuffle(worse)
        assert raced_out(dict(worse), REFERENCE)
    # paired with the wrong members (the reference's lowest, 0..3, are above these by 50 - k): not "worse"
    shifted = {k: REFERENCE[k - 5] + 60.0 for k in (5, 6, 7, 8)}
    assert not raced_out(shifted, {k: REFERENCE[k] for k in range(4)})


def test_a_non_finite_member_leaves_the_design_to_finish():
    members = {k: REFERENCE[k] - 500.0 for k in range(8)}
    assert raced_out(members, REFERENCE)
    assert not raced_out(members | {3: math.nan}, REFERENCE)
    assert not raced_out(members, REFERENCE | {2: math.inf})


# -- the robust objective racing designs in rounds (a fake evaluator with known member values) -----------------


MANOEUVRE = "first_gear_25_throttle"
OFFSET = {"low": 0.0, "high": 20.0, "equal": 10.0}  # member k of design "name" scores OFFSET[name] + k
MEMBERS = {k: 10.0 + k for k in range(1, 17)}  # the reference: member k scores 10 + k


class KnownMembers(FakeEvaluator):
    """Member k of design "name" scores OFFSET[name] + k; the nominal run 1000; a member in ``failing`` fails.
    Keeps every run it was asked for, in order."""

    def __init__(self, failing=()):
        super().__init__(MANOEUVRE)
        self.failing = set(failing)
        self.runs: list[str] = []

    def evaluate(self, designs, excitation=1.0):
        out = []
        for d in designs:
            self.runs.append(d.name)
            base, _, k = d.name.partition(" member ")
            ok = d.name not in self.failing
            value = 1000.0 if not k else OFFSET[base] + int(k)
            score = ManoeuvreScore(MANOEUVRE, aear=value if ok else math.nan, ok=ok, reason="" if ok else "travel")
            out.append(DesignScore(d, d.inertia_percent, 15.0, [score]))
        return out


def _design(name: str) -> Design:
    return Design.from_arrays([3.0e4, 2.0e6], [6.0, 5.0], [1.0e-3, 2.0e-3], name)


def _objective(evaluator, racing: bool = True) -> RobustAEAR:
    settings = Robustness(draws=16, kn_tolerance=0.0, cn_tolerance=0.0, Jn_tolerance=0.0, racing=racing)
    return RobustAEAR(evaluator, settings)


def test_a_design_that_cannot_win_is_stopped_after_the_first_round_without_its_nominal_run():
    evaluator = KnownMembers()
    low, high = _objective(evaluator).evaluate([_design("low"), _design("high")], [MEMBERS, MEMBERS])
    # low: 4 members, each 10 below the reference's: p = 1/16 < 0.1, its mean lower — stopped
    assert low.raced_out and low.ok and low.simulations == 4
    assert low.values[MANOEUVRE] == (1 + 2 + 3 + 4) / 4
    assert low.attrs[ScoreAttr.RACED_OUT] == {"members": 4, "draws": 16}
    assert math.isnan(low.aear[MANOEUVRE])  # no nominal run: its nominal AEAR is unknown
    assert sorted(r for r in evaluator.runs if r.startswith("low")) == sorted(f"low member {k}" for k in range(1, 5))
    # high: better on every member — run to the end, nominal included
    assert not high.raced_out and high.simulations == 17
    assert high.values[MANOEUVRE] == sum(20 + k for k in range(1, 17)) / 16 and high.aear[MANOEUVRE] == 1000.0
    # round by round in lockstep: the first call held both designs' first four members
    assert evaluator.runs[:8] == [f"{d} member {k}" for d in ("low", "high") for k in range(1, 5)]


def test_a_design_that_runs_to_the_end_scores_as_without_racing():
    raced = _objective(KnownMembers()).evaluate([_design("equal"), _design("high")], [MEMBERS, None])
    plain = _objective(KnownMembers(), racing=False).evaluate([_design("equal"), _design("high")], [MEMBERS, None])
    for a, b in zip(raced, plain):
        assert not a.raced_out and a.simulations == b.simulations == 17
        assert a.values == b.values and a.aear == b.aear and a.attrs == b.attrs
        assert a.member_values() == b.member_values() == {k: OFFSET[a.design.name] + k for k in range(1, 17)}


def test_the_decision_does_not_depend_on_the_order_of_the_batch():
    names = ["low", "high", "equal", "low"]
    forward = _objective(KnownMembers()).evaluate([_design(n) for n in names], [MEMBERS] * 4)
    backward = _objective(KnownMembers()).evaluate([_design(n) for n in reversed(names)], [MEMBERS] * 4)
    for a, b in zip(forward, reversed(backward)):
        assert (a.raced_out, a.simulations, a.values) == (b.raced_out, b.simulations, b.values)


def test_a_design_with_a_failed_run_is_stopped_with_its_failure():
    evaluator = KnownMembers(failing={"high member 2"})
    (score,) = _objective(evaluator).evaluate([_design("high")], [MEMBERS])
    assert not score.ok and score.raced_out and score.simulations == 4
    assert "member 2" in score.reason
    unraced = _objective(KnownMembers(failing={"high member 2"})).evaluate([_design("high")])[0]
    assert not unraced.ok and unraced.simulations == 17  # without a reference every run is simulated


def test_without_racing_or_with_several_manoeuvres_references_are_ignored():
    (score,) = _objective(KnownMembers(), racing=False).evaluate([_design("low")], [MEMBERS])
    assert not score.raced_out and score.simulations == 17
    assert Robustness(draws=16).rounds() == (4, 8, 16) and Robustness(draws=16).rounds(128) == (4, 8, 16, 32, 64, 128)
    assert not Robustness(draws=4).races  # nothing to race: the first round is every member


def test_known_members_are_not_simulated_again_and_score_as_if_they_were():
    """The search's 16 members of a design, known, inside a 32-member sample of the same sequence: only members
    17..32 and the nominal run are simulated, and the score is that of all 33 runs simulated."""
    wide = dataclasses.replace(_objective(KnownMembers()).settings, draws=32)
    evaluator = KnownMembers()
    known = {k: OFFSET["high"] + k for k in range(1, 17)}  # what KnownMembers gives them: an independent answer
    (reused,) = RobustAEAR(evaluator, wide).evaluate([_design("high")], known=[known])
    assert sorted(evaluator.runs) == sorted(["high", *(f"high member {k}" for k in range(17, 33))])
    (full,) = RobustAEAR(KnownMembers(), wide).evaluate([_design("high")])
    assert reused.simulations == 17 and full.simulations == 33
    assert reused.values == full.values == {MANOEUVRE: 20.0 + 33 / 2} and reused.attrs == full.attrs
    # raced against a better reference, the known members alone stop it: no simulation but the ones it lacks
    evaluator = KnownMembers()
    better = {k: 100.0 + k for k in range(1, 33)}
    (stopped,) = RobustAEAR(evaluator, wide).evaluate([_design("high")], [better], [known])
    assert stopped.raced_out and stopped.simulations == 0 and evaluator.runs == []
    assert stopped.attrs[ScoreAttr.RACED_OUT] == {"members": 16, "draws": 32}


def test_the_reference_of_several_designs_is_their_member_wise_median():
    a, b, c = {1: 1.0, 2: 9.0, 3: 5.0}, {1: 2.0, 2: 3.0, 3: 7.0}, {1: -60.0, 2: 4.0, 3: 6.0, 4: 8.0}
    assert member_median([a, b, c]) == {1: 1.0, 2: 4.0, 3: 6.0}  # member 4: not held by all
    assert member_median([c]) == c and member_median([]) == {}


# -- a raced study (the analytic fake evaluator): references fixed before the batch, the budget, the cost ------


RACED = "[robustness]\ndraws = 8\nracing_warmup = 16\nconfirm_candidates = 2\nconfirm_draws = 16\ncheck_draws = 8\n"


def _raced_study(folder, batch_size: int, log=None):
    config = study_file(folder, n_trials=48, batch_size=batch_size, extra=FAST_STAGES + RACED)
    study = OptimisationStudy.launch(config, f"sqlite:///{folder}/raced.db")
    table = study.run(FakeEvaluator(log=str(log) if log else None))
    return study, table


@pytest.mark.slow  # whole studies
def test_a_raced_study_races_against_the_best_of_its_warmup_and_counts_every_run(tmp_path):
    log = tmp_path / "evaluated.jsonl"
    study, table = _raced_study(tmp_path, 16, log)
    trials = study.optuna_study.get_trials()
    explored = [t for t in trials if t.user_attrs.get("stage") == "explore"]
    warmup = [t for t in explored if t.user_attrs["index"] < 16]
    assert len(warmup) == 16 and not any("raced_against" in t.user_attrs for t in warmup)
    best = sorted((t for t in warmup if t.state.name == "COMPLETE"), key=lambda t: -t.values[0])[:3]
    later = [t for t in explored if t.user_attrs["index"] >= 16]
    assert len(explored) == 48 and {tuple(t.user_attrs["raced_against"]) for t in later} == {
        tuple(t.number for t in best)
    }
    raced = [t for t in trials if t.state.name == "PRUNED"]
    assert raced and all(t.user_attrs["raced_out"]["members"] == len(t.intermediate_values) == 4 for t in raced)
    assert {t.user_attrs["stage"] for t in raced} >= {"explore"}
    # a verify or refine step's designs race against the best 3 designs completed before the step
    steps: dict[tuple, list] = {}
    for t in trials:
        if t.user_attrs.get("stage") in ("verify", "refine"):
            key = (t.user_attrs["stage"], t.user_attrs["iteration"], t.user_attrs.get("step"))
            steps.setdefault(key, []).append(t)
    assert {stage for stage, _, _ in steps} == {"verify", "refine"}
    for group in steps.values():
        first = min(t.number for t in group)
        done = sorted(
            (t for t in trials if t.number < first and t.state.name == "COMPLETE"), key=lambda t: -t.values[0]
        )
        assert {tuple(t.user_attrs["raced_against"]) for t in group} == {tuple(t.number for t in done[:3])}
    for t in raced:  # the test's own answer: scipy's one-sided signed-rank test on the paired members, its mean
        refs = [trials[n] for n in t.user_attrs["raced_against"]]
        assert all(ref.state.name == "COMPLETE" and ref.number < t.number for ref in refs)
        reference = np.median([[ref.intermediate_values[k] for k in range(1, 5)] for ref in refs], axis=0)
        members = np.array([t.intermediate_values[k] for k in range(1, 5)])
        p = stats.wilcoxon(members - reference, alternative="less", zero_method="zsplit").pvalue
        assert p < 0.1 and members.mean() < reference.mean() and t.values[0] == members.mean()
        assert t.user_attrs["simulations"] == 4 and t.user_attrs["aear"]["first_gear_25_throttle"] is None
    complete = [t for t in explored if t.state.name == "COMPLETE"]
    assert all(len(t.intermediate_values) == 8 and t.user_attrs["simulations"] == 9 for t in complete)
    # every design run the evaluator made is counted, and the export says what racing saved
    cost = table["simulations"]
    assert cost["total"] == len(log.read_text().splitlines())
    confirmed = study.repository.stage("fake_study", "confirm").payload["candidates"]
    stopped = [t for t in trials if "raced_out" in t.user_attrs]  # raced out, or stopped by a failed run
    assert {t.state.name for t in stopped} <= {"PRUNED", "FAIL"} and len(stopped) >= len(raced)
    assert cost["raced_out"] == len(raced) + sum(bool(c["raced_out"]) and c["ok"] for c in confirmed)
    # in full: a stopped design's other members and its nominal run; Confirm reuses the search's 8 members
    saved = sum(9 - t.user_attrs["simulations"] for t in stopped) + sum(9 - c["simulations"] for c in confirmed)
    assert cost["unraced"] - cost["total"] == saved
    assert cost["saved_share"] == 1 - cost["total"] / cost["unraced"] > 0


@pytest.mark.slow  # whole studies
def test_a_raced_study_is_the_same_whatever_its_batches(tmp_path):
    """The racing decisions depend on the references fixed before each batch, not on how the designs were
    batched: with batches of 16 and of 5 every design ends the same and the export is the same."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, table_a = _raced_study(tmp_path / "a", 16)
    b, table_b = _raced_study(tmp_path / "b", 5)

    def outcomes(study):
        return sorted(
            (tuple(sorted(t.params.items())), t.state.name, t.values, dict(t.intermediate_values))
            for t in study.optuna_study.get_trials()
        )

    assert outcomes(a) == outcomes(b)
    for key in ("nes", "value", "robust", "simulations"):
        assert json.dumps(table_a[key], sort_keys=True) == json.dumps(table_b[key], sort_keys=True)


@pytest.mark.slow  # whole studies
def test_a_study_stored_without_racing_goes_on_without(tmp_path):
    """A study launched with racing off has the fingerprint of one stored before racing existed: launched again
    with racing at its default (on) it goes on unraced — never half raced — and its workers attach unraced;
    any other change of its configuration is still refused."""
    config = study_file(tmp_path, n_trials=48, batch_size=16, extra=FAST_STAGES + RACED + "racing = false\n")
    url = f"sqlite:///{tmp_path}/unraced.db"
    OptimisationStudy.launch(config, url).explore(FakeEvaluator(), n_trials=24)
    text = config.read_text().replace("racing = false\n", "")
    config.write_text(text)
    again = OptimisationStudy.launch(config, url)
    assert not again.config.robustness.racing
    assert not OptimisationStudy.attach("fake_study", url).config.robustness.racing
    again.run(FakeEvaluator())
    trials = again.optuna_study.get_trials()
    assert len(trials) > 48 and not any(t.state.name == "PRUNED" or "raced_against" in t.user_attrs for t in trials)
    config.write_text(text.replace("draws = 8", "draws = 10"))
    with pytest.raises(ConfigChangedError):
        OptimisationStudy.launch(config, url)


@pytest.mark.slow  # a whole exploration
def test_a_warmup_that_failed_whole_leaves_the_exploration_unraced(tmp_path):
    """Every warm-up design failed (the evaluator raised on the first batch): there is no reference, and the
    exploration goes on to its budget without racing instead of stopping."""
    config = study_file(tmp_path, n_trials=48, batch_size=16, extra=FAST_STAGES + RACED)
    study = OptimisationStudy.launch(config, f"sqlite:///{tmp_path}/failed.db")
    result = study.explore(FakeEvaluator(raise_on_batch=1))
    trials = study.optuna_study.get_trials()
    assert result.counts.done == 48 and result.counts.failed >= 16  # and the fake's own failing designs
    assert all("failure" in t.user_attrs for t in trials if t.user_attrs["index"] < 16)
    assert not any(t.state.name == "PRUNED" or "raced_against" in t.user_attrs for t in trials)


def test_members_known_from_the_search_are_those_a_wider_sample_simulates():
    """The robust objective with tolerances (the analytic fake, whose AEAR moves with each member's kn and
    excitation): a design's 16 search members, passed as known to the 48-member objective of the same seed,
    give bitwise the score of all 48 simulated; a legacy single-number reference reads as a list."""
    settings = Robustness(draws=16, racing=False)
    design = Design.from_arrays([2e4, 8e5], [6.0, 5.0], [1e-3, 2e-3], "design")
    search = RobustAEAR(FakeEvaluator(MANOEUVRE), settings).evaluate([design])[0]
    wide = RobustAEAR(FakeEvaluator(MANOEUVRE), dataclasses.replace(settings, draws=48))
    reused = wide.evaluate([design], known=[search.member_values()])[0]
    full = wide.evaluate([design])[0]
    assert (
        reused.values == full.values and reused.attrs == full.attrs and reused.member_values() == full.member_values()
    )
    assert reused.simulations == 48 - 16 + 1 and full.simulations == 49
    assert len(set(search.member_values().values())) == 16  # the members differ: the tolerances are drawn
    assert trial_numbers(7) == [7] and trial_numbers([3, 1]) == [3, 1] and trial_numbers(None) is None


@pytest.mark.parametrize("others", [0, 1])
def test_the_warmup_runs_in_batches_that_a_joining_worker_can_share(tmp_path, monkeypatch, others):
    """During the racing warm-up a batch holds at most WARMUP_BATCH designs and this process's share of what is
    left of the warm-up (not of the budget), so that a worker joining meanwhile finds some of it to simulate;
    then batches of the budget's size (or the share of what is left of it)."""
    sizes = []
    evaluate = Explorer._evaluate
    monkeypatch.setattr(Explorer, "_evaluate", lambda self, trials: evaluate(self, trials) or sizes.append(len(trials)))
    config = study_file(
        tmp_path,
        n_trials=60,
        batch_size=64,
        extra=FAST_STAGES + RACED.replace("racing_warmup = 16", "racing_warmup = 40"),
    )
    study = OptimisationStudy.launch(config, f"sqlite:///{tmp_path}/w.db")
    for n in range(others):  # another process beats among the study's servers (on another host: not checked)
        study_storage(study.optuna_study).batches.present(f"elsewhere:{n}", 3600.0)
    study.explore(FakeEvaluator())
    assert WARMUP_BATCH == 16 and study.config.robustness.racing_warmup == 40

    def halves(left: int, cap: int) -> list[int]:  # the ceiling of this process's share, one batch after another
        out = []
        while left:
            out.append(min(cap, -(-left // (others + 1))))
            left -= out[-1]
        return out

    assert sizes == halves(40, WARMUP_BATCH) + halves(20, 64)
    explored = [t for t in study.optuna_study.get_trials() if t.user_attrs.get("stage") == "explore"]
    assert len(explored) == 60 and {t.state.name for t in explored} <= {"COMPLETE", "PRUNED", "FAIL"}
