"""The measured-record manoeuvre against a RunUp whose motion is known analytically.

A RunUp without fade-in is sampled at a jittered 3-8 kHz rate (as the
paper's variable-rate sensors were), written to CSV as angle, rad/s or rpm
and read back; the split into mean rotation and oscillation, and the
simulated gearbox-input acceleration, must reproduce the same RunUp with the
record's fade-in, which is computed here from its closed-form expressions.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import DRIVETRAIN_TOML

from pipeline.config import ConfigError, load_study
from pipeline.manoeuvres import EngineOrder, MeasuredRecord, RunUp
from pipeline.solvers import Simulator

DURATION_S = 2.5
FADE_S = 0.2
START_S = 7.5  # the record's clock does not start at 0
EDGE_S = 0.3  # "away from the ends"
ORDERS = (EngineOrder(1.5, 4000.0, 0.3), EngineOrder(3.0, 1500.0, 1.1))
RAD_S_PER_RPM = 2.0 * np.pi / 60.0
COLUMNS = ("flywheel_angle_rad", "flywheel_speed_rad_s", "flywheel_speed_rpm")


def run_up(fade_in_s: float) -> RunUp:
    return RunUp(
        "run_up",
        start_rpm=1000.0,
        end_rpm=2500.0,
        duration_s=DURATION_S,
        throttle=0.25,
        orders=ORDERS,
        fade_in_s=fade_in_s,
    )


def relative_l2(actual: np.ndarray, expected: np.ndarray) -> float:
    return float(np.linalg.norm(actual - expected) / np.linalg.norm(expected))


def sample_times(seed: int = 7) -> np.ndarray:
    """Jittered sampling, spacing uniform in [1/8 kHz, 1/3 kHz], spanning exactly [0, DURATION_S]."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(1 / 8000, 1 / 3000, int(DURATION_S * 6000)))])
    t = t[: np.searchsorted(t, DURATION_S) + 1]
    return t * (DURATION_S / t[-1])


def write_record(path, column: str, t: np.ndarray | None = None) -> None:
    """The fade-less RunUp's θ1 (or θ̇1) at jittered times, in ``column``'s unit."""
    t = sample_times() if t is None else t
    m = run_up(0.0).flywheel(t)
    values = {
        "flywheel_angle_rad": m.mean_angle_rad + m.oscillation_rad,
        "flywheel_speed_rad_s": m.mean_speed_rad_s + m.oscillation_rate_rad_s,
        "flywheel_speed_rpm": (m.mean_speed_rad_s + m.oscillation_rate_rad_s) / RAD_S_PER_RPM,
    }[column]
    pd.DataFrame({"time_s": t + START_S, column: values}).to_csv(path, index=False)


@pytest.fixture(scope="module")
def records(tmp_path_factory) -> dict[str, MeasuredRecord]:
    folder = tmp_path_factory.mktemp("records")
    out = {}
    for column in COLUMNS:
        path = folder / f"{column}.csv"
        write_record(path, column)
        out[column] = MeasuredRecord.from_csv(path, mean_cutoff_hz=5.0, fade_in_s=FADE_S)
    return out


@pytest.fixture(scope="module")
def check_times() -> np.ndarray:
    return np.linspace(0.0, DURATION_S, 50001)


@pytest.mark.parametrize("column", COLUMNS)
def test_record_spans_the_run_up(records, column):
    record = records[column]
    assert record.name == column
    assert record.time_s[0] == 0.0
    assert record.duration_s == pytest.approx(DURATION_S, abs=1e-9)


@pytest.mark.parametrize("column", COLUMNS)
def test_mean_speed_is_the_ramp(records, check_times, column):
    """φ̇ = ω0 + a·t and φ̈ = a of the linear ramp, closely away from the ends and well everywhere."""
    t = check_times
    w0 = 1000.0 * RAD_S_PER_RPM
    a = (2500.0 - 1000.0) * RAD_S_PER_RPM / DURATION_S
    got = records[column].flywheel(t)
    inner = (t > EDGE_S) & (t < DURATION_S - EDGE_S)
    np.testing.assert_allclose(got.mean_speed_rad_s[inner], w0 + a * t[inner], rtol=0, atol=1e-3)
    np.testing.assert_allclose(got.mean_accel_rad_s2[inner], a, rtol=0, atol=0.05)
    np.testing.assert_allclose(got.mean_speed_rad_s, w0 + a * t, rtol=0, atol=0.1)
    # the base class's order frequency follows from φ̇
    np.testing.assert_allclose(
        records[column].order_frequency_hz(t[inner], 1.5), 1.5 * (w0 + a * t[inner]) / (2 * np.pi), rtol=1e-5
    )


@pytest.mark.parametrize("column", COLUMNS)
def test_oscillation_is_the_run_ups(records, check_times, column):
    """θ1 − φ and its rate, faded in like the RunUp's, match the closed form."""
    t = check_times
    expected = run_up(FADE_S).flywheel(t)
    got = records[column].flywheel(t)
    inner = (t > EDGE_S) & (t < DURATION_S - EDGE_S)
    for field in ("oscillation_rad", "oscillation_rate_rad_s"):
        e, g = getattr(expected, field), getattr(got, field)
        assert relative_l2(g[inner], e[inner]) < 2e-3, field
        assert relative_l2(g, e) < 1e-2, field
    assert np.all(got.oscillation_rad[t == 0.0] == 0.0)  # faded in from nothing


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def test_simulated_gearbox_acceleration_matches_run_up(records, drivetrain, design):
    """Driving the drivetrain with the record gives the RunUp's gearbox-input acceleration.

    The locked model is linear: its response must agree sample by sample.
    The active model is chaotic under this forcing (a 10⁻⁶ change of the
    RunUp's throttle changes its response by ~15 % relative L2 after 1.5 s),
    so no reproduction of the input short of bit-exact can match it sample
    by sample; its RMS level, and the NES's effect on it, must agree.
    """
    simulator = Simulator.from_options(drivetrain, dt_s=2.5e-4, fs_hz=2000.0)
    expected = simulator.run(design, run_up(FADE_S))
    got = simulator.run(design, records["flywheel_speed_rad_s"])
    assert got.time_s.size == expected.time_s.size
    keep = got.time_s > EDGE_S
    assert all(r.responses[m].ok.all() for r in (got, expected) for m in ("locked", "active"))
    locked_e, locked_g = expected.accel("locked")[0, keep], got.accel("locked")[0, keep]
    active_e, active_g = expected.accel("active")[0, keep], got.accel("active")[0, keep]
    assert relative_l2(locked_g, locked_e) < 2e-3
    assert rms(active_g) == pytest.approx(rms(active_e), rel=0.03)
    assert rms(active_g) / rms(locked_g) == pytest.approx(rms(active_e) / rms(locked_e), abs=0.02)


def test_mean_with_a_shuffle_oscillation(tmp_path):
    """A mean speed that is no polynomial (a 0.8-Hz, ±5 rad/s shuffle on a ramp) is still recovered."""
    t = sample_times(seed=11)
    phi = 150.0 * t + 20.0 * t**2 - 5.0 / (2 * np.pi * 0.8) * np.cos(2 * np.pi * 0.8 * t)
    phi_dot = 150.0 + 40.0 * t + 5.0 * np.sin(2 * np.pi * 0.8 * t)
    osc = 0.01 * np.sin(1.5 * phi + 0.4)
    path = tmp_path / "shuffle.csv"
    pd.DataFrame({"time_s": t, "flywheel_angle_rad": phi + osc}).to_csv(path, index=False)
    got = MeasuredRecord.from_csv(path, fade_in_s=0.0).flywheel(t)
    inner = (t > EDGE_S) & (t < DURATION_S - EDGE_S)
    np.testing.assert_allclose(got.mean_speed_rad_s[inner], phi_dot[inner], rtol=0, atol=0.01)
    np.testing.assert_allclose(got.mean_speed_rad_s, phi_dot, rtol=0, atol=0.5)
    assert relative_l2(got.oscillation_rad[inner], osc[inner]) < 5e-3


def test_flywheel_outside_the_record_is_refused(records):
    record = records["flywheel_angle_rad"]
    with pytest.raises(ValueError, match="spans"):
        record.flywheel(np.array([0.0, DURATION_S + 0.1]))


# -- bad files -------------------------------------------------------------------

GOOD_ROWS = [(0.001 * i, 100.0 + i) for i in range(20)]


def csv_text(header: str, rows) -> str:
    return header + "\n" + "\n".join(",".join(str(v) for v in row) for row in rows) + "\n"


@pytest.mark.parametrize(
    "text, problem",
    [
        (csv_text("time_s,engine_speed", GOOD_ROWS), "no flywheel column"),
        (csv_text("t,flywheel_speed_rad_s", GOOD_ROWS), "missing column 'time_s'"),
        (
            csv_text("time_s,flywheel_speed_rad_s,flywheel_speed_rpm", [(t, w, w) for t, w in GOOD_ROWS]),
            "ambiguous flywheel columns",
        ),
        (
            csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS[:5] + [(0.002, 1.0)] + GOOD_ROWS[6:]),
            "'time_s' is not strictly increasing at line 7",
        ),
        (
            csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS[:3] + [(0.003, "nan")] + GOOD_ROWS[4:]),
            "'flywheel_speed_rad_s' has a non-finite or non-numeric value .* at line 5",
        ),
        (
            csv_text("time_s,flywheel_angle_rad", GOOD_ROWS[:3] + [(0.003, "abc")] + GOOD_ROWS[4:]),
            "'flywheel_angle_rad' has a non-finite or non-numeric value 'abc'",
        ),
        (
            csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS[:3] + [("", 1.0)] + GOOD_ROWS[4:]),
            "'time_s' has a non-finite",
        ),
        (csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS[:4]), "'time_s' has 4 samples"),
        # fine samples and a long gap: 1e4 s at a 1-ms median step, a uniform grid of 1e7 samples (was 22 GB)
        (csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS + [(1e4, 120.0)]), "would need 1e\\+07 samples"),
        ("", "malformed CSV"),
    ],
)
def test_bad_csv_is_a_one_line_error_naming_file_and_problem(tmp_path, text, problem):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=problem) as info:
        MeasuredRecord.from_csv(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_file_and_bad_parameters(tmp_path):
    with pytest.raises(ValueError, match="file not found"):
        MeasuredRecord.from_csv(tmp_path / "none.csv")
    path = tmp_path / "ok.csv"
    path.write_text(csv_text("time_s,flywheel_speed_rad_s", GOOD_ROWS))
    with pytest.raises(ValueError, match="mean_cutoff_hz"):
        MeasuredRecord.from_csv(path, mean_cutoff_hz=0.0)
    with pytest.raises(ValueError, match="fade_in_s"):
        MeasuredRecord.from_csv(path, fade_in_s=1.0)  # longer than the 19-ms record
    with pytest.raises(ValueError, match="strictly increasing"):
        MeasuredRecord("direct", np.r_[0.0, 0.2, 0.1, np.arange(0.3, 1.0, 0.1)], np.zeros(10))
    # increasing as given, but 0.01-s steps after a first time of -2**47 s round to zero once measured from it
    with pytest.raises(ValueError, match="strictly increasing"):
        MeasuredRecord("direct", np.r_[-(2.0**47), np.arange(0.01, 0.4, 0.01)], np.zeros(40))


# -- study files -------------------------------------------------------------------


def study_text(manoeuvre_lines: str) -> str:
    return (
        f'[study]\nname = "measured"\n\n[drivetrain]\nfile = "{DRIVETRAIN_TOML}"\n\n'
        f'[[manoeuvre]]\nname = "track_run"\nkind = "measured"\n{manoeuvre_lines}\n'
    )


def test_study_with_measured_manoeuvre(tmp_path):
    (tmp_path / "data").mkdir()
    write_record(tmp_path / "data" / "track.csv", "flywheel_speed_rpm")
    path = tmp_path / "study.toml"
    path.write_text(study_text('file = "data/track.csv"\nmean_cutoff_hz = 4\nfade_in_s = 0.25'))
    record = load_study(path).manoeuvre("track_run").manoeuvre
    assert isinstance(record, MeasuredRecord)
    assert (record.name, record.mean_cutoff_hz, record.fade_in_s) == ("track_run", 4.0, 0.25)
    assert record.duration_s == pytest.approx(DURATION_S, abs=1e-9)


@pytest.mark.parametrize(
    "lines, problem",
    [
        ('file = "track.csv"\ncutoff_hz = 5.0', "unknown key 'cutoff_hz'"),
        ("mean_cutoff_hz = 5.0", "missing key 'file'"),
        ('file = "track.csv"\nmean_cutoff_hz = "high"', "key 'mean_cutoff_hz' must be a number"),
        ("file = 3", "key 'file' must be a file path"),
        ('file = "absent.csv"', "absent.csv: file not found"),
        ('file = "track.csv"\nfade_in_s = 99.0', "fade_in_s"),
    ],
)
def test_bad_measured_manoeuvre_is_a_config_error(tmp_path, lines, problem):
    write_record(tmp_path / "track.csv", "flywheel_angle_rad")
    path = tmp_path / "study.toml"
    path.write_text(study_text(lines))
    with pytest.raises(ConfigError, match=problem) as info:
        load_study(path)
    message = str(info.value)
    assert message.startswith(f"{path} [[manoeuvre]] #1") and "\n" not in message
