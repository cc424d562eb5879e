"""Calibration of drivetrain stiffnesses/inertias to natural frequencies (library and CLI)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import eigh

from pipeline.calibration import INERTIA_KEYS, STIFFNESS_KEYS, calibrate
from pipeline.cli.main import main
from pipeline.config import DRIVETRAIN_REQUIRED, load_drivetrain
from pipeline.parameter_sets import PAPER_TABLE1_FREQUENCIES_HZ

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "study_configs/drivetrains/reference_fwd_3cyl_1st_gear.toml"
STUDY = ROOT / "study_configs/first_gear_25_throttle.toml"
PERTURBATION = (0.6, 1.6, 0.8, 1.4, 0.7, 1.2, 1.5)  # factors on k1..k7


@pytest.fixture(scope="module")
def reference():
    return load_drivetrain(REFERENCE)


def eigh_frequencies_hz(drivetrain) -> np.ndarray:
    """Natural frequencies recomputed independently of Drivetrain.modes()."""
    w2 = eigh(drivetrain.stiffness_matrix(), drivetrain.inertia_matrix(), eigvals_only=True)
    return np.sqrt(w2) / (2 * np.pi)


# -- (a) known answer ---------------------------------------------------------


def test_perturbed_stiffnesses_calibrate_back_to_the_reference_frequencies(reference):
    target = reference.modes().frequency_hz
    perturbed = replace(reference, **{k: getattr(reference, k) * s for k, s in zip(STIFFNESS_KEYS, PERTURBATION)})
    assert np.max(np.abs(perturbed.modes().frequency_hz / target - 1)) > 0.1  # the perturbation matters

    result = calibrate(perturbed, tuple(target), fit=STIFFNESS_KEYS, tolerance=1e-6)

    assert result.success, result.message
    np.testing.assert_allclose(result.frequency_hz, target, rtol=1e-6)
    np.testing.assert_allclose(eigh_frequencies_hz(result.drivetrain), target, rtol=1e-6)
    assert result.max_relative_error < 1e-6
    assert result.modes == tuple(range(1, 8))
    assert set(result.parameters) == set(STIFFNESS_KEYS)
    for key in INERTIA_KEYS + ("eta1", "eta2", "c1", "zeta", "road_load"):
        assert getattr(result.drivetrain, key) == getattr(perturbed, key)


def test_targets_in_any_order_are_sorted_and_matched_to_sorted_modes(reference):
    target = reference.modes().frequency_hz
    result = calibrate(reference, tuple(target[::-1]), starts=1)
    np.testing.assert_allclose(result.targets_hz, target)
    np.testing.assert_allclose(result.frequency_hz, target, rtol=1e-9)


# -- (b) the shipped reference vs Table 1 ---------------------------------------


def test_reference_drivetrain_matches_table1_within_5_percent(reference, capsys):
    f = reference.modes().frequency_hz
    err = f / np.array(PAPER_TABLE1_FREQUENCIES_HZ) - 1
    with capsys.disabled():
        print(
            f"\nreference vs Table 1: max |error| {100 * np.max(np.abs(err)):.2f} % "
            f"(per mode, %: {np.round(100 * err, 2).tolist()})"
        )
    assert np.max(np.abs(err)) < 0.05
    # it is about 1 %: mode 4 sits at 18.19 Hz for 18 Hz
    assert np.max(np.abs(err)) < 0.011


# -- (c) one stiffness, the mode it dominates -----------------------------------


def test_fitting_k1_alone_moves_its_mode_to_the_target_and_leaves_the_rest(reference):
    modes = reference.modes()
    K = reference.stiffness_matrix()
    dK = replace(reference, k1=2 * reference.k1).stiffness_matrix() - K  # k1 ∂K/∂k1
    share = np.einsum("ij,ik,kj->j", modes.shapes, dK, modes.shapes) / modes.omega**2  # k1 strain-energy share
    mode = int(np.argmax(share)) + 1
    assert share[mode - 1] > 0.4
    target = 1.02 * modes.frequency_hz[mode - 1]

    result = calibrate(reference, {mode: target}, fit=("k1",), tolerance=1e-8)

    assert result.success, result.message
    assert result.modes == (mode,)
    assert result.frequency_hz[0] == pytest.approx(target, rel=1e-8)
    assert eigh_frequencies_hz(result.drivetrain)[mode - 1] == pytest.approx(target, rel=1e-8)
    assert result.parameters["k1"] > reference.k1  # stiffer clutch damper raises the frequency
    for key in DRIVETRAIN_REQUIRED:
        if key != "k1":
            assert getattr(result.drivetrain, key) == getattr(reference, key), key


def test_inertias_can_be_fitted_within_bounds(reference):
    target = {1: 0.99 * reference.modes().frequency_hz[0]}
    result = calibrate(reference, target, fit=("Jl", "Jr"), bounds={"Jl": (50.0, 80.0)}, starts=4)
    assert result.success, result.message
    assert 50.0 <= result.parameters["Jl"] <= 80.0
    assert reference.Jr / 3 <= result.parameters["Jr"] <= reference.Jr * 3


# -- validation -----------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fit": ("eta1",)}, "eta1"),
        ({"fit": ("k1", "zeta")}, "zeta"),
        ({"fit": ("c1",)}, "c1"),
        ({"fit": ()}, "nothing to fit"),
        ({"fit": ("k1", "k1")}, "twice"),
        ({"targets_hz": (1.0, 2.0, 3.0)}, "7 target"),
        ({"targets_hz": (1.0, 2.0, 17.0, 18.0, 60.0, 700.0, 0.0)}, "positive"),
        ({"targets_hz": {8: 10.0}}, "1..7"),
        ({"targets_hz": {3: 20.0, 4: 18.0}}, "decrease"),
        ({"bounds": {"k1": (10.0, 1.0)}}, "lower < upper"),
        ({"bounds": {"k1": (-1.0, 1.0)}}, "lower bound of k1"),
        ({"bounds": {"J2": (0.01, 0.1)}}, "not being fitted"),
        ({"starts": 0}, "starts"),
    ],
)
def test_bad_arguments_raise_one_line_value_errors(reference, kwargs, match):
    with pytest.raises(ValueError, match=match) as info:
        calibrate(reference, **kwargs)
    assert "\n" not in str(info.value)


# -- (d) CLI ----------------------------------------------------------------------


def test_cli_json_and_out_round_trip(tmp_path, capsys, reference):
    out = tmp_path / "calibrated.toml"
    # the reference's own frequencies: an exact target, so the fit stops after one start
    targets = ",".join(repr(float(f)) for f in reference.modes().frequency_hz)
    code = main(["calibrate", str(STUDY), "--targets", targets, "--fit", "k1,k2,k3", "--json", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    data = json.loads(captured.out)
    assert data["success"] is True
    assert set(data["parameters"]) == {"k1", "k2", "k3"}
    assert [set(m) >= {"target_hz", "frequency_hz", "relative_error"} for m in data["modes"]] == [True] * 7
    assert max(abs(m["relative_error"]) for m in data["modes"]) < 1e-6

    text = out.read_text()
    assert text.startswith("# Drivetrain calibrated by `nes calibrate`")
    assert "[road_load]" in text and all(f"zeta{i} =" in text for i in range(1, 8))
    loaded = load_drivetrain(out)
    np.testing.assert_allclose(loaded.modes().frequency_hz, [m["frequency_hz"] for m in data["modes"]], rtol=1e-12)
    assert loaded.parameters() == {**reference.parameters(), **data["parameters"]}


def test_cli_table_for_a_subset_of_modes(capsys, reference):
    """The table's printed k1 puts mode 3 on its target, recomputed with eigh; its other columns agree."""
    target = 1.01 * reference.modes().frequency_hz[2]
    code = main(
        ["calibrate", str(STUDY), "--targets", f"3:{target}", "--fit", "k1", "--bounds", "k1=100:2000", "--starts", "2"]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    rows = {line.split()[0]: line.split()[1:] for line in captured.out.splitlines()[1:] if line.strip()}
    printed_target, achieved, error_percent = map(float, rows["3"])
    initial, fitted, change_percent = map(float, rows["k1"])
    assert printed_target == pytest.approx(target, abs=5e-5) and achieved == pytest.approx(target, abs=5e-5)
    assert abs(error_percent) < 1e-4
    assert initial == pytest.approx(reference.k1, rel=1e-6) and fitted > initial
    assert change_percent == pytest.approx(100 * (fitted / initial - 1), abs=0.01)
    # k1 is printed to 6 digits and mode 3's frequency goes at most as sqrt(k1): 1e-5 relative
    assert eigh_frequencies_hz(replace(reference, k1=fitted))[2] == pytest.approx(target, rel=1e-5)
    assert {"3", "k1"} <= set(rows) and not {"1", "2", "4", "5", "6", "7"} & set(rows)


def test_cli_missed_tolerance_exits_1_with_one_line(tmp_path, capsys):
    out = tmp_path / "never.toml"
    # k6 alone cannot put mode 1 at 10x its frequency within its default bounds
    code = main(["calibrate", str(STUDY), "--targets", "1:10", "--fit", "k6", "--starts", "1", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 1
    assert len(captured.err.strip().splitlines()) == 1 and "tolerance" in captured.err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--fit", "k1,eta1"], "eta1"),
        (["--fit", "k1,,k2"], "empty entry"),
        (["--bounds", "k1=300"], "KEY=LOWER:UPPER"),
        (["--bounds", "k1=3000:300"], "lower < upper"),
        (["--bounds", "k1=a:3"], "not a number"),
        (["--bounds", "J2=0.01:0.05"], "not being fitted"),
        (["--targets", "1,2,17,18,60,700,-1100"], "positive"),
        (["--targets", "1,2,17"], "7 target"),
        (["--targets", "3:17,4"], "not both"),
        (["--tolerance", "0"], "tolerance"),
        (["--manoeuvre", "nope"], "no manoeuvre"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(capsys, argv, match):
    code = main(["calibrate", str(STUDY), *argv])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("nes calibrate: error: ") and match in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_missing_study_exits_2(tmp_path, capsys):
    code = main(["calibrate", str(tmp_path / "missing.toml")])
    err = capsys.readouterr().err
    assert code == 2 and "file not found" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
