"""Edges of the space, said out loud: the export, the launch's table and the report mark the parameters of the
optimum within 1 % of a [search] bound (and the inertia limit when active); an optimum inside is not marked."""

from __future__ import annotations

import math

import pytest
from optimisation_helpers import FakeEvaluator, expected_aear, study_file
from test_stages import FAST_STAGES

from pipeline.config import load_study
from pipeline.optimisation import OptimisationStudy
from pipeline.optimisation.results.optimum_table import to_markdown
from pipeline.optimisation.results.report import slices
from pipeline.scoring import DesignScore, ManoeuvreScore, excitation_factors

MANOEUVRE = "first_gear_25_throttle"
#: the peak of PeakedEvaluator: per NES kn (N·m/rad³), Jn (% of J3), cn (N·m·s/rad); Σ Jn 9 % (limit 15 %)
PEAK = {"kn": (1e5, 2e5), "Jn": (4.0, 5.0), "cn": (1e-2, 3e-2)}


class PeakedEvaluator:
    """An analytic AEAR with one peak, 1000 at PEAK, falling quadratically in log10 kn, Jn and log10 cn."""

    manoeuvre_names = (MANOEUVRE,)

    def evaluate(self, designs, excitation=1.0):
        scores = []
        for d, factor in zip(designs, excitation_factors(excitation, len(designs))):
            miss = sum(
                (math.log10(n.kn / PEAK["kn"][i])) ** 2
                + ((n.Jn_percent - PEAK["Jn"][i]) / 4) ** 2
                + (math.log10(n.cn / PEAK["cn"][i])) ** 2
                for i, n in enumerate(d.nes)
            )
            aear = factor * (1000.0 - 100.0 * miss)
            scores.append(DesignScore(d, d.inertia_percent, 15.0, [ManoeuvreScore(MANOEUVRE, aear=aear)]))
        return scores


def _space(tmp_path, search: str):
    config = study_file(tmp_path, n_trials=64, batch_size=16, extra=FAST_STAGES)
    head, _, tail = config.read_text().partition("[search]")
    _old, _, rest = tail.partition("[budget]")
    config.write_text(f"{head}[search]\n{search}\n[budget]{rest}")
    return config


INSIDE = "kn1 = [1e3, 1e7]\nkn2 = [1e3, 1e7]\nJn1_percent = [0.5, 14.5]\nJn2_percent = [0.5, 14.5]\n"
INSIDE += "cn1 = [1e-4, 1.0]\ncn2 = [1e-4, 1.0]\n"


def test_edges_name_each_parameter_near_a_bound_and_the_active_inertia_limit(tmp_path):
    space = load_study(_space(tmp_path, INSIDE)).search_space()
    inside = {"kn1": 1e5, "kn2": 2e5, "Jn1_percent": 4.0, "Jn2_percent": 5.0, "cn1": 1e-2, "cn2": 3e-2}
    assert space.edges(inside) == []
    # kn1 0.5 % of its log range below 1e7 (10**(7 - 0.02)), cn2 at 1e-4, Σ Jn 14.9 % (within 0.14 of 15)
    edge = inside | {"kn1": 10**6.98, "cn2": 1e-4, "Jn1_percent": 9.9, "Jn2_percent": 5.0}
    assert [(e["parameter"], e["bound"], e["limit"]) for e in space.edges(edge)] == [
        ("kn1", "upper", 1e7),
        ("cn2", "lower", 1e-4),
        ("inertia", "limit", 15.0),
    ]
    assert space.edges(inside | {"kn1": 10**6.95}) == []  # 1.25 % of the range away: inside


@pytest.mark.slow  # whole studies
@pytest.mark.parametrize(
    "search, marked",
    [
        (INSIDE, []),
        (INSIDE.replace("kn1 = [1e3, 1e7]", "kn1 = [1e3, 1e4]"), [("kn1", "upper", 1e4)]),  # its peak is 1e5
    ],
)
def test_the_export_marks_an_optimum_at_a_bound_and_not_one_inside(tmp_path, search, marked):
    study = OptimisationStudy.launch(_space(tmp_path, search), f"sqlite:///{tmp_path}/edges.db")
    table = study.run(PeakedEvaluator())
    assert [(e["parameter"], e["bound"], e["limit"]) for e in table["at_bounds"]] == marked
    text = to_markdown(table)
    assert ("AT THE EDGE of the search space: kn1 at its upper bound 1e+04" in text) == bool(marked)


@pytest.mark.slow  # a whole study
def test_the_report_slices_are_the_objective_one_parameter_at_a_time(tmp_path):
    """Slices through a nominal study's optimum against FakeEvaluator's analytic AEAR at each changed design:
    kn and cn ×/÷ 3, Jn ± 2 points (cn changes nothing but cn1's failure below 3e-4), outside the space marked."""
    config = study_file(tmp_path, n_trials=32, batch_size=16, extra=FAST_STAGES)
    study = OptimisationStudy.launch(config, f"sqlite:///{tmp_path}/slices.db")
    table = study.run(FakeEvaluator())
    sliced = slices(study, table, FakeEvaluator())
    assert [(s["parameter"], s["change"]) for s in sliced] == [("optimum", "optimum")] + [
        (name, change)
        for name in study.space.names
        for change in (("−2", "+2") if name.startswith("Jn") else ("÷3", "×3"))
    ]
    best = sliced[0]["value"][MANOEUVRE]
    assert best == pytest.approx(expected_aear(sliced[0]["params"]), rel=1e-12) == table["value"][MANOEUVRE]
    for s in sliced[1:]:
        p = s["params"]
        if p["cn1"] < 3e-4:
            assert not s["ok"] and s["value"][MANOEUVRE] is None
            continue
        assert s["value"][MANOEUVRE] == pytest.approx(expected_aear(p), rel=1e-12)
        assert s["relative"][MANOEUVRE] == pytest.approx(expected_aear(p) / best - 1, rel=1e-9, abs=1e-12)
        assert s["over_limit"] == (p["Jn1_percent"] + p["Jn2_percent"] > 15.0)
        low, high = study.space.parameter(s["parameter"]).low, study.space.parameter(s["parameter"]).high
        assert s["beyond_bounds"] == (not low <= p[s["parameter"]] <= high)
