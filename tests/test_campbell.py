"""Campbell diagram: the crossings against n = 60·f/o of an independent eigen solve, and the figure drawn."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import STUDY_TOML, pixel_std
from scipy.linalg import eigh

from pipeline.analysis.campbell import campbell, plot_campbell
from pipeline.cli.main import main
from pipeline.manoeuvres import EngineOrder, RunUp


def _frequencies_hz(drivetrain, extra_kg_m2: float) -> np.ndarray:
    return np.sqrt(eigh(drivetrain.stiffness_matrix(), drivetrain.inertia_matrix(extra_kg_m2), eigvals_only=True)) / (
        2 * np.pi
    )


def test_crossings_are_at_60_f_over_o(drivetrain, design):
    """Two orders, two run-ups: every mode's crossing speed is 60·f/o of (Ĵ, K) (locked) and (J, K) (the active
    model linearised: the NES springs have no linear stiffness), flagged inside a run-up by its speed range."""
    runs = [
        RunUp("slow", 800.0, 2000.0, 2.0, 0.25, (EngineOrder(1.5, 6000.0), EngineOrder(3.0, 500.0))),
        RunUp("fast", 3000.0, 6000.0, 2.0, 0.25, (EngineOrder(1.5, 6000.0),)),
    ]
    data = campbell(drivetrain, design, runs, scored_order=1.5, max_speed_rpm=1e6)
    expected = {
        "locked": _frequencies_hz(drivetrain, design.total_inertia(drivetrain.J3)),
        "active": _frequencies_hz(drivetrain, 0.0),
    }
    assert data.orders == (1.5, 3.0)
    assert data.speed_ranges_rpm == {"slow": pytest.approx((800.0, 2000.0)), "fast": pytest.approx((3000.0, 6000.0))}
    assert len(data.crossings) == 2 * 7 * 2
    for c in data.crossings:
        f = expected[c.model][c.mode - 1]
        assert c.frequency_hz == pytest.approx(f, rel=1e-9)
        assert c.speed_rpm == pytest.approx(60.0 * f / c.order, rel=1e-9)
        assert c.in_run_up == (800.0 <= c.speed_rpm <= 2000.0 or 3000.0 <= c.speed_rpm <= 6000.0)
    # the 60 Hz mode under 1.5 EO at 2400 rpm lies between the two run-ups; under 3 EO (1200 rpm) inside "slow"
    [c5] = [c for c in data.crossings if c.model == "locked" and c.mode == 5 and c.order == 1.5]
    assert 2300 < c5.speed_rpm < 2500 and not c5.in_run_up
    assert [c.in_run_up for c in data.crossings if c.model == "locked" and c.mode == 5 and c.order == 3.0] == [True]
    # the linearised NESs: one free body each, 0 Hz
    assert data.nes_modes_hz.shape == (2,) and np.all(data.nes_modes_hz < 1e-3)


def test_plot_is_not_blank(tmp_path, drivetrain, design):
    run = RunUp("r", 1000.0, 6000.0, 8.0, 0.25, (EngineOrder(1.5, 6000.0), EngineOrder(3.0, 500.0)))
    png = plot_campbell(campbell(drivetrain, design, [run], 1.5, title="test"), tmp_path / "c.png")
    assert pixel_std(png) > 0.05


@pytest.mark.slow
def test_nes_modes_campbell(tmp_path, capsys, study):
    """The command draws the figure and names the locked crossing of 1.5 EO with the 60 Hz mode (n = 40·f)."""
    png = tmp_path / "campbell.png"
    assert main(["modes", str(STUDY_TOML), "--campbell", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert pixel_std(png) > 0.05
    drivetrain = study.manoeuvre().drivetrain
    f = _frequencies_hz(drivetrain, study.design.total_inertia(drivetrain.J3))
    inside = [c for c in out["campbell"]["crossings"] if c["in_run_up"] and c["model"] == "locked"]
    assert [(c["mode"], c["speed_rpm"]) for c in inside] == [(5, pytest.approx(40.0 * f[4], rel=1e-9))]
    assert main(["modes", str(STUDY_TOML), "--campbell", str(png)]) == 0
    assert f"at {40.0 * f[4]:.0f} rpm" in capsys.readouterr().out


def test_campbell_into_a_missing_folder_is_one_line(tmp_path, capsys):
    assert main(["modes", str(STUDY_TOML), "--campbell", str(tmp_path / "no" / "c.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not exist" in err
