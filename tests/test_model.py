"""The drivetrain model against the paper's printed equations (Eq. 1-17, Table 1-2).

Every expected value is built here by hand from the printed formulas and the
Drivetrain's own fields, never read back from the code under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import STUDY_TOML, TABLE1_DAMPING_RATIOS, TABLE1_FREQUENCIES_HZ
from scipy.linalg import eig, eigh

from pipeline.cli.main import main
from pipeline.model.drivetrain import DOF_NAMES
from pipeline.model.systems import active_system, locked_system
from pipeline.solvers import Simulator

# -- hand assembly of Eq. 5, 6 and 16 -----------------------------------------


def hand_inertia(d, extra: float = 0.0) -> np.ndarray:
    """Eq. 5 (Eq. 16 with the NES inertias added to J2)."""
    return np.diag([d.J2 + extra, d.J3 * d.eta1**2 + d.J4, d.J5 * d.eta2**2 + d.J6, d.J7, d.J8, d.Jl, d.Jr])


def hand_stiffness(d) -> np.ndarray:
    """Eq. 6, typed in from the paper row by row."""
    k1, k2, k3, k4, k5, k6, k7, n1, n2 = d.k1, d.k2, d.k3, d.k4, d.k5, d.k6, d.k7, d.eta1, d.eta2
    return np.array(
        [
            [k1 + k2, -k2 * n1, 0, 0, 0, 0, 0],
            [-k2 * n1, k2 * n1**2 + k3, -k3 * n2, 0, 0, 0, 0],
            [0, -k3 * n2, k3 * n2**2 + k4 + k5, -k4, -k5, 0, 0],
            [0, 0, -k4, k4 + k6, 0, -k6, 0],
            [0, 0, -k5, 0, k5 + k7, 0, -k7],
            [0, 0, 0, -k6, 0, k6, 0],
            [0, 0, 0, 0, -k7, 0, k7],
        ],
        dtype=float,
    )


def nes_inertia(design, J3: float) -> np.ndarray:
    """Table 2 gives each Jn as a percentage of the gearbox input shaft inertia J3."""
    return np.array([n.Jn_percent / 100.0 * J3 for n in design.nes])


def damped_eigenvalues(J: np.ndarray, C: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Eigenvalues of [[0, I], [-J⁻¹K, -J⁻¹C]] with Im λ > 0, sorted by |λ|."""
    n = J.shape[0]
    Jinv = np.linalg.inv(J)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Jinv @ K, -Jinv @ C]])
    lam = eig(A, right=False)
    lam = lam[lam.imag > 0]
    assert lam.size == n, "every mode must be underdamped (ζ < 1)"
    return lam[np.argsort(np.abs(lam))]


# -- Eq. 5, 6, 16 ---------------------------------------------------------------


def test_matrices_match_printed_equations(drivetrain, design):
    d = drivetrain
    np.testing.assert_array_equal(d.inertia_matrix(), hand_inertia(d))
    np.testing.assert_array_equal(d.stiffness_matrix(), hand_stiffness(d))
    extra = nes_inertia(design, d.J3).sum()
    np.testing.assert_allclose(d.inertia_matrix(design.total_inertia(d.J3)), hand_inertia(d, extra), rtol=1e-15)
    # Eq. 16: the locked system carries J2 + Jn1 + Jn2 on the clutch, nothing else changes.
    Jhat = np.diag(locked_system(d, design).mass)
    np.testing.assert_allclose(Jhat, hand_inertia(d, extra), rtol=1e-15)


def test_table2_design_is_the_papers(design, drivetrain):
    assert [(n.kn, n.Jn_percent, n.cn) for n in design.nes] == [(3.9e4, 6.0, 0.001), (9.5e5, 9.0, 0.001)]
    # Section 3: the two NESs together stay within 15 % of the input-shaft inertia.
    assert design.inertia_percent == pytest.approx(15.0)
    assert design.total_inertia(drivetrain.J3) == pytest.approx(0.15 * drivetrain.J3, rel=1e-12)


def test_natural_frequencies_match_table1(drivetrain):
    w2, _ = eigh(hand_stiffness(drivetrain), hand_inertia(drivetrain))
    f_hz = np.sqrt(w2) / (2 * np.pi)
    np.testing.assert_allclose(f_hz, TABLE1_FREQUENCIES_HZ, rtol=0.05)
    # ... and the model's own modal solution agrees with the hand assembly.
    np.testing.assert_allclose(drivetrain.modes().frequency_hz, f_hz, rtol=1e-10)


@pytest.mark.parametrize("system", ["drivetrain", "locked"])
def test_caughey_damping_gives_table1_ratios(drivetrain, design, system):
    """Eq. 7-8 (Eq. 17 for the locked system): modal damping ratios ζ1..ζ7 exactly."""
    extra = 0.0 if system == "drivetrain" else float(nes_inertia(design, drivetrain.J3).sum())
    J, K = hand_inertia(drivetrain, extra), hand_stiffness(drivetrain)
    C = drivetrain.caughey_damping(design.total_inertia(drivetrain.J3) if extra else 0.0)
    np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12 * np.abs(C).max())

    # Damping ratios read off the complex eigenvalues of the first-order system.
    lam = damped_eigenvalues(J, C, K)
    zeta = -lam.real / np.abs(lam)
    np.testing.assert_allclose(zeta, TABLE1_DAMPING_RATIOS, rtol=0, atol=1e-8)
    w2, V = eigh(K, J)
    np.testing.assert_allclose(np.abs(lam), np.sqrt(w2), rtol=1e-8)  # classical damping: |λ| = ω

    # Caughey damping is diagonalised by the undamped, mass-normalised modes: VᵀCV = diag(2ζω).
    modal = V.T @ C @ V
    scale = np.abs(np.diag(modal)).max()
    np.testing.assert_allclose(modal - np.diag(np.diag(modal)), 0.0, atol=1e-10 * scale)
    np.testing.assert_allclose(np.diag(modal), 2 * np.asarray(TABLE1_DAMPING_RATIOS) * np.sqrt(w2), rtol=1e-9)


def test_rigid_body_rotation_strains_only_the_clutch_damper(drivetrain):
    """K·r = k1·e_clutch for the kinematic rotation r = (1, 1/η1, 1/(η1η2), ...)."""
    d = drivetrain
    r = np.array([1.0, 1 / d.eta1] + [1 / (d.eta1 * d.eta2)] * 5)
    np.testing.assert_allclose(d.rigid_body_vector(), r, rtol=1e-15)
    expected = np.zeros(7)
    expected[0] = d.k1
    np.testing.assert_allclose(hand_stiffness(d) @ r, expected, rtol=1e-12, atol=1e-12 * d.k2)
    np.testing.assert_allclose(d.stiffness_matrix() @ d.rigid_body_vector(), expected, rtol=1e-12, atol=1e-12 * d.k2)


# -- Eq. 1-3 ----------------------------------------------------------------------


@pytest.mark.parametrize("speed_m_s", [10.0, 30.0])
def test_road_load_matches_eq_1_to_3(drivetrain, speed_m_s):
    """τ = ½(F_D r_w + T_R), F_D = ½ρV²C_D A_f, T_R = 4 P^α N^β (A + BV + CV²) r_w.

    Units: the paper states P = 250 kPa and the empirical rolling-resistance law
    takes P in kPa; the config key P is stored in Pa (250e3) and RoadLoad
    converts it to kPa before raising it to α.  The hand evaluation below uses
    250 kPa as printed.  (Using Pa instead would change T_R by ~2 %.)
    """
    road = drivetrain.road_load
    V = speed_m_s
    rho, CD, Af, rw = road.rho, road.CD, road.Af, road.rw  # not printed in the paper: the config's
    P_kPa, N, alpha, beta, A, B, C = 250.0, 3374.64, -0.003, 0.97, 84e-4, 6.2e-4, 1.6e-4  # Eq. 3 as printed
    assert (road.P, road.N, road.alpha, road.beta, road.A, road.B, road.C) == (250e3, N, alpha, beta, A, B, C)
    F_D = 0.5 * rho * V**2 * CD * Af
    T_R = 4.0 * (P_kPa**alpha) * (N**beta) * (A + B * V + C * V**2) * rw
    tau = 0.5 * (F_D * rw + T_R)
    assert road.drag_force(V) == pytest.approx(F_D, rel=1e-12)
    assert road.rolling_resistance_torque(V) == pytest.approx(T_R, rel=1e-12)
    # The torque the road applies opposes forward motion.
    assert road.tyre_torque(V) == pytest.approx(-tau, rel=1e-12)
    T_R_pascal = 4.0 * (250e3**alpha) * (N**beta) * (A + B * V + C * V**2) * rw
    assert abs(T_R_pascal / T_R - 1) > 0.01  # the unit of P matters


def test_simulator_applies_road_load_at_vehicle_speed(drivetrain, run_up):
    """The road torque input is τ(V) at V = φ̇ · r_w / (η1 η2), on each driven tyre."""
    sim = Simulator.from_options(drivetrain, dt_s=1.25e-4, fs_hz=2000.0)
    t = np.array([0.0, 0.5, 1.0])
    fly = run_up.flywheel(t)
    u = sim.inputs(fly)
    V = fly.mean_speed_rad_s * drivetrain.road_load.rw / (drivetrain.eta1 * drivetrain.eta2)
    np.testing.assert_allclose(u[:, 2], drivetrain.road_load.tyre_torque(V), rtol=1e-13)
    # f1 = k1 (θ1 − φ) + c1 (θ̇1 − φ̇) and the mean flywheel acceleration φ̈.
    d = drivetrain
    np.testing.assert_allclose(u[:, 0], d.k1 * fly.oscillation_rad + d.c1 * fly.oscillation_rate_rad_s, rtol=1e-13)
    np.testing.assert_allclose(u[:, 1], (2000 - 1000) * 2 * np.pi / 60 / 1.0, rtol=1e-13)


# -- Eq. 9-14: the active system ---------------------------------------------------


def test_active_system_matrices(drivetrain, design):
    d = drivetrain
    s = active_system(d, design)
    Jn = nes_inertia(design, d.J3)
    cn = np.array([n.cn for n in design.nes])
    assert s.n_dof == 9
    np.testing.assert_allclose(s.mass, np.concatenate([np.diag(hand_inertia(d)), Jn]), rtol=1e-15)  # Eq. 10
    K = np.zeros((9, 9))
    K[:7, :7] = hand_stiffness(d)  # Eq. 11: the NES rows of K_N are zero
    np.testing.assert_array_equal(s.stiffness, K)
    np.testing.assert_array_equal(s.kn, [3.9e4, 9.5e5])
    np.testing.assert_array_equal(s.nes_dofs, [7, 8])

    C = s.damping
    np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12 * np.abs(C).max())
    eig_c = np.linalg.eigvalsh(C)
    assert eig_c.min() >= -1e-10 * eig_c.max(), "C_N must be positive semi-definite (dissipative)"

    # Eq. 12-14 with the documented correction: the NES damper acts on the NES-clutch
    # relative velocity, so +cn sits on both diagonals and -cn on the off-diagonals.
    Cx = d.caughey_damping(design.total_inertia(d.J3))  # Eq. 17, the locked system's damping
    expected = np.zeros((9, 9))
    expected[:7, :7] = Cx
    for j, dof in enumerate((7, 8)):
        expected[0, 0] += cn[j]
        expected[0, dof] = expected[dof, 0] = -cn[j]
        expected[dof, dof] = cn[j]
    np.testing.assert_allclose(C, expected, rtol=1e-13, atol=1e-15)

    # Physical reading: NESs turning rigidly with the clutch dissipate nothing in the NES
    # dampers; an NES moving alone dissipates cn·v².
    rigid_clutch = np.zeros(9)
    rigid_clutch[[0, 7, 8]] = 1.0
    assert rigid_clutch @ C @ rigid_clutch == pytest.approx(Cx[0, 0], rel=1e-13)
    assert C[7, 7] == pytest.approx(cn[0]) and C[8, 8] == pytest.approx(cn[1])

    # Inputs: flywheel torque on the clutch, −M r φ̈ on every DOF (NESs turn with the clutch), τ on the tyres.
    r = np.concatenate([d.rigid_body_vector(), [1.0, 1.0]])
    np.testing.assert_allclose(s.rigid, r, rtol=1e-15)
    G = np.zeros((9, 3))
    G[0, 0] = 1.0
    G[:, 1] = -s.mass * r
    G[[5, 6], 2] = 1.0
    np.testing.assert_allclose(s.forcing, G, rtol=1e-15)


def test_active_nes_forces_are_cubic_and_equal_and_opposite(drivetrain, design):
    """Eq. 9: k_n(θ2 − θn)³ on the clutch, k_n(θn − θ2)³ on each NES."""
    s = active_system(drivetrain, design)
    x = np.zeros(9)
    x[0], x[7], x[8] = 0.01, -0.02, 0.005
    force = s.nonlinear_matrix() @ s.nes_forces(x)  # enters the equations on the right-hand side
    k1, k2 = 3.9e4, 9.5e5
    on_clutch = -(k1 * (x[0] - x[7]) ** 3 + k2 * (x[0] - x[8]) ** 3)
    expected = np.zeros(9)
    expected[0] = on_clutch
    expected[7] = -k1 * (x[7] - x[0]) ** 3
    expected[8] = -k2 * (x[8] - x[0]) ** 3
    np.testing.assert_allclose(force, expected, rtol=1e-13)
    assert force.sum() == pytest.approx(0.0, abs=1e-12 * np.abs(force).max())  # internal forces


# -- nes modes --json ----------------------------------------------------------------


def test_nes_modes_json(capsys, drivetrain, design):
    assert main(["modes", str(STUDY_TOML), "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert {"parameters", "modes", "locked_modes"} <= set(data)

    params = data["parameters"]
    for key in (
        "J2",
        "J3",
        "Jl",
        "Jr",
        "k1",
        "k7",
        "eta1",
        "eta2",
        "c1",
        "zeta1",
        "zeta7",
        "alpha",
        "beta",
        "rw",
        "P",
        "N",
        "A",
        "B",
        "C",
        "rho",
        "CD",
        "Af",
    ):
        assert key in params, key
    assert params["alpha"] == -0.003 and params["rw"] == drivetrain.road_load.rw and params["k2"] == drivetrain.k2

    for key, extra in (("modes", 0.0), ("locked_modes", float(nes_inertia(design, drivetrain.J3).sum()))):
        rows = data[key]
        assert len(rows) == 7
        J, K = hand_inertia(drivetrain, extra), hand_stiffness(drivetrain)
        w2, V = eigh(K, J)
        share = np.diag(J)[:, None] * V**2  # kinetic-energy share of each DOF in each mode
        for i, row in enumerate(rows):
            assert set(row) >= {"frequency_hz", "damping_ratio", "dominant_dofs"}
            assert row["frequency_hz"] == pytest.approx(np.sqrt(w2[i]) / (2 * np.pi), rel=1e-8)
            assert row["damping_ratio"] == pytest.approx(TABLE1_DAMPING_RATIOS[i], abs=1e-8)
            assert row["dominant_dofs"][0] == DOF_NAMES[int(np.argmax(share[:, i]))]
            assert set(row["dominant_dofs"]) <= set(DOF_NAMES)
    np.testing.assert_allclose([m["frequency_hz"] for m in data["modes"]], TABLE1_FREQUENCIES_HZ, rtol=0.05)
