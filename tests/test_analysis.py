"""Energy analysis (paper section 4): known answers for Eq. 20-24 and a smoke test of the report."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from conftest import STUDY_TOML, pixel_std
from scipy.integrate import cumulative_trapezoid, solve_ivp
from scipy.linalg import eigvals

from pipeline.analysis import (
    analyze,
    clutch_input_power,
    cumulative_energy,
    damper_power,
    eq24_percent,
    locked_modes,
    modal_coordinates,
    modal_energy,
    nes_energy,
    normalized_effective_damping,
    physical_coordinates,
    window_mean,
)
from pipeline.cli.main import main
from pipeline.config import ScoringSettings, load_study
from pipeline.manoeuvres import EngineOrder, RunUp
from pipeline.model import Design, locked_system
from pipeline.solvers import Simulator


@pytest.fixture(scope="module")
def locked(drivetrain, design):
    return locked_system(drivetrain, design)


def test_modal_transform_round_trips_theta(locked):
    modes = locked_modes(locked)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 7))
    assert np.allclose(physical_coordinates(modal_coordinates(x, modes), modes), x, rtol=0, atol=1e-12)
    # a mode shape maps onto its unit modal coordinate, and the locked damping is Caughey's diag(2ζω)
    assert np.allclose(modal_coordinates(modes.shapes[:, 2], modes), np.eye(7)[2], atol=1e-12)
    assert np.allclose(modes.zeta, (0.0065, 0.0065, 0.055, 0.065, 0.75, 0.65, 0.75), rtol=1e-9)


def test_locked_modes_are_the_state_space_eigenvalues(locked):
    """ω and ζ equal |λ| and −Re λ/|λ| of the first-order system's eigenvalues; C is classical (Caughey)."""
    modes = locked_modes(locked)
    M, C, K = locked.mass, locked.damping, locked.stiffness
    n = len(M)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-K / M[:, None], -C / M[:, None]]])
    lam = eigvals(a)
    upper = lam[lam.imag > 0]  # every locked mode is underdamped (ζ < 1): n conjugate pairs
    assert len(upper) == n
    upper = upper[np.argsort(np.abs(upper))]
    np.testing.assert_allclose(np.abs(upper), modes.omega, rtol=1e-8)
    np.testing.assert_allclose(-upper.real / np.abs(upper), modes.zeta, rtol=1e-7)
    # classical damping: C M⁻¹ K = K M⁻¹ C, so the undamped modes diagonalise C
    lhs, rhs = C @ (K / M[:, None]), K @ (C / M[:, None])
    assert np.abs(lhs - rhs).max() < 1e-9 * np.abs(lhs).max()


@pytest.mark.parametrize("mode", [3, 5])
def test_free_decay_of_one_locked_mode(locked, mode):
    """Started in one mode and left free: λ_eff/λ = 1 for it, and no energy in the other modes."""
    modes = locked_modes(locked)
    i = mode - 1
    M, C, K = locked.mass, locked.damping, locked.stiffness

    def rhs(_, y):
        x, v = y[:7], y[7:]
        return np.concatenate([v, -(C @ v + K @ x) / M])

    period = 2 * np.pi / modes.omega[i]
    decay = 1.0 / (modes.zeta[i] * modes.omega[i])
    t_end = min(40 * period, 6 * decay)
    t = np.linspace(0.0, t_end, 20001)
    y0 = np.concatenate([1e-3 * modes.shapes[:, i], np.zeros(7)])
    sol = solve_ivp(rhs, (0, t_end), y0, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-16)
    q = modal_coordinates(sol.y[:7].T, modes)
    q_dot = modal_coordinates(sol.y[7:].T, modes)
    energy = modal_energy(q, q_dot, modes.omega)
    others = np.delete(energy, i, axis=1)
    assert np.max(others) < 1e-9 * np.max(energy[:, i])
    ratio = normalized_effective_damping(t, q_dot, modes.zeta, modes.omega)[:, i]
    inner = (np.isfinite(ratio)) & (t > 0.1 * t_end) & (t < 0.9 * t_end) & (np.abs(q_dot[:, i]).max() > 0)
    assert np.nanmean(ratio[inner]) == pytest.approx(1.0, rel=0.05)
    assert window_mean(t, ratio, (0.1 * t_end, 0.9 * t_end)) == pytest.approx(1.0, rel=0.05)


def test_undamped_energy_equals_the_work_of_the_loads(drivetrain, design):
    """All damping zero: modal plus NES energy changes by the work of f1, the frame's inertial load and the road."""
    undamped = replace(drivetrain, zeta=(0.0,) * 7)
    nes = Design.from_arrays([s.kn for s in design.nes], [s.Jn_percent for s in design.nes], [0.0, 0.0])
    run = RunUp(
        "short",
        start_rpm=1500.0,
        end_rpm=2500.0,
        duration_s=0.5,
        throttle=0.25,
        orders=(EngineOrder(1.5, 12000.0),),
        fade_in_s=0.1,
    )
    sim = Simulator.from_options(undamped, dt_s=1 / 12000, fs_hz=12000.0)
    result = sim.run(nes, run, keep_states=True)
    u = sim.inputs(result.flywheel)
    t = result.time_s
    locked = result.responses["locked"].systems[0]
    modes = locked_modes(locked)
    for model in ("locked", "active"):
        system = result.responses[model].systems[0]
        states = result.responses[model].states[0]
        n = system.n_dof
        x, v = states[:, :n], states[:, n:]
        e = modal_energy(modal_coordinates(x[:, :7], modes), modal_coordinates(v[:, :7], modes), modes.omega)
        total = e.sum(axis=1)
        if model == "active":
            dofs = system.nes_dofs
            total = (
                total
                + nes_energy(system.mass[dofs], system.kn, x[:, 0], v[:, 0], x[:, dofs], v[:, dofs]).sum(1)
                - 0.5 * system.mass[dofs].sum() * v[:, 0] ** 2
            )
        # work of the loads in the frame turning with r·φ: ẋᵀ G u = ẋ2 f1 − φ̈ Σ J_j r_j ẋ_j + τ (ẋl + ẋr)
        power = np.einsum("ti,ij,tj->t", v, system.forcing, u)
        work = cumulative_trapezoid(power, t, initial=0.0)
        assert np.max(np.abs(total - total[0] - work)) < 2e-3 * np.max(np.abs(work))


def test_eq24_and_cumulative_share_by_hand():
    cn = np.array([0.001, 0.002])
    rel_rate = np.array([[10.0, 5.0], [2.0, 1.0]])
    spring = np.array([0.01, 0.02])
    clutch = np.array([3.0, 4.0])
    got = eq24_percent(cn, rel_rate, 500.0, spring, 0.035, clutch)
    den = 500 * spring**2 + 0.035 * clutch**2
    assert np.allclose(got, 100 * cn * rel_rate**2 / den[:, None])
    absolute = eq24_percent(cn, rel_rate, 500.0, spring, 0.035, clutch, mean_speed_rad_s=np.array([100.0, 100.0]))
    assert np.all(absolute < got)
    t = np.linspace(0.0, 2.0, 201)
    p = damper_power(np.array([0.5]), np.full((t.size, 1), 2.0))  # 2 W
    assert cumulative_energy(t, p, start_s=1.0)[-1, 0] == pytest.approx(2.0, rel=1e-9)
    assert np.allclose(clutch_input_power(2.0, 0.5, np.ones(3), np.ones(3), np.full(3, 2.0)), 5.0)


def test_energy_balance_of_a_damped_run(drivetrain, design, run_up):
    """Energy entering through k1, c1 (plus the inertial and road work) = stored + structural + NES dissipation."""
    sim = Simulator.from_options(drivetrain, dt_s=1 / 6000, fs_hz=6000.0)
    result = sim.run(design, run_up, keep_states=True)
    analysis = analyze(sim, result, ScoringSettings(), window_s=(0.0, run_up.duration_s), remove_windup=False)
    system = result.responses["active"].systems[0]
    states = result.responses["active"].states[0]
    n = system.n_dof
    x, v = states[:, :n], states[:, n:]
    u = sim.inputs(result.flywheel)
    energy = system.kinetic_energy(v) + system.potential_energy(x)
    f1_work = analysis.entering_j[-1]
    other = np.trapezoid(np.einsum("ti,ij,tj->t", v, system.forcing[:, 1:], u[:, 1:]), result.time_s)
    dissipated = analysis.structural_j[-1] + sum(nes.dissipated_j[-1] for nes in analysis.nes)
    assert energy[-1] - energy[0] == pytest.approx(f1_work + other - dissipated, rel=2e-3, abs=2e-3 * f1_work)
    summary = analysis.summary()
    assert len(summary["modes"]) == 7 and len(summary["nes"]) == 2
    assert 0 < summary["nes_total_cumulative_dissipation_percent"] < 100


@pytest.mark.slow
def test_nes_analyze_writes_a_report_with_figures(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["analyze", str(STUDY_TOML), "--out", str(out), "--zoom", "3,5"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [m["mode"] for m in summary["modes"]] == list(range(1, 8))
    for m in summary["modes"]:
        assert {"frequency_hz", "energy_ratio", "normalized_effective_damping", "energy_flow"} <= set(m)
    # band-level properties only (the active model can be chaotic): the NESs take energy out of the 1.5 EO band
    assert summary["window_s"][0] < summary["window_s"][1]
    assert all(0 < m["energy_ratio"] < 1 for m in summary["modes"][2:5])
    assert all(n["max_dissipation_percent"] > 0 and n["cumulative_dissipation_percent"] > 0 for n in summary["nes"])
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 6
    for png in pngs:
        assert pixel_std(png) > 0.05, png.name
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 6
    assert "wrote" in capsys.readouterr().out


def test_nes_analyze_bad_window_is_one_line(tmp_path, capsys):
    assert main(["analyze", str(STUDY_TOML), "--out", str(tmp_path / "r"), "--window", "5,2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--window" in err[0]


@pytest.mark.slow
def test_nes_analyze_a_stored_study_at_its_exported_optimum(tmp_path, capsys):
    """`nes analyze NAME --storage URL` simulates the design the study exported, on the study's config."""
    from optimisation_helpers import FakeEvaluator, study_file
    from test_stages import FAST_STAGES

    from pipeline.optimisation import OptimisationStudy
    from pipeline.optimisation.results.optimum_table import from_json
    from storage import StudyRepository

    url = f"sqlite:///{tmp_path}/s.db"
    config = study_file(tmp_path, n_trials=64, batch_size=32, extra=FAST_STAGES)
    OptimisationStudy.launch(config, url).run(FakeEvaluator())
    exported = from_json(StudyRepository(url).export("fake_study", "json").content)
    out = tmp_path / "report"
    assert main(["analyze", "fake_study", "--storage", url, "--out", str(out), "--window", "1,6"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["study"] == "fake_study"
    J3 = load_study(config).drivetrain.J3
    for got, want in zip(summary["nes"], exported["nes"]):
        assert got["kn_n_m_rad3"] == pytest.approx(want["kn"], rel=1e-12)
        assert got["cn_n_m_s_rad"] == pytest.approx(want["cn"], rel=1e-12)
        assert got["inertia_kg_m2"] == pytest.approx(want["Jn_percent"] / 100 * J3, rel=1e-12)
    capsys.readouterr()
    # a design file goes with STUDY.toml only; an unknown name is one line
    assert main(["analyze", "fake_study", "--storage", url, "--design", "x.toml", "--out", str(out)]) == 2
    assert main(["analyze", "nope", "--storage", url, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("nes analyze: error:") for line in err)
