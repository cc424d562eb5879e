"""Scoring (pipeline.scoring): known answers of the order amplitude (Eq. 18, order tracking) and AEAR (Fig. 5).

Every expected value is independent of the code under test: an analytic
chirp or tone, the Welch formula evaluated by hand, scipy.signal.welch,
the locked drivetrain's frequency response, analytic curves.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import DESIGN_TOML, DRIVETRAIN_TOML, STUDY_TOML
from scipy.signal import get_window, welch

from pipeline.cli.main import main
from pipeline.config import ConfigError, ScoringSettings, load_study
from pipeline.manoeuvres import EngineOrder, RunUp
from pipeline.manoeuvres.base import FlywheelMotion
from pipeline.model.nes import NES, Design
from pipeline.model.systems import CLUTCH, GEARBOX, locked_system
from pipeline.scoring import (
    Eq18Welch,
    OrderTracking,
    aear,
    effective_bands,
    estimator_for,
    evaluate,
    first_passage,
    first_reached,
    score_simulation,
)
from pipeline.solvers import Simulator
from pipeline.solvers.simulator import ModelResponse, SimulationResult

FS_HZ = 2000.0
ORDER = 1.5


@pytest.fixture(scope="module")
def sweep() -> FlywheelMotion:
    """The paper's 8-s run-up, 1000 -> 6000 rpm: 1.5 EO from 25 to 150 Hz, sampled at 2 kHz."""
    run_up = RunUp("sweep", 1000.0, 6000.0, 8.0, 0.25, (EngineOrder(ORDER, 0.0),), fade_in_s=0.2)
    return run_up.flywheel(np.arange(int(8.0 * FS_HZ) + 1) / FS_HZ)


def constant_speed(frequency_hz: float, duration_s: float = 2.0) -> FlywheelMotion:
    """A flywheel turning steadily so that the 1.5 EO sits at frequency_hz."""
    t = np.arange(int(duration_s * FS_HZ) + 1) / FS_HZ
    speed = 2 * np.pi * frequency_hz / ORDER
    zero = np.zeros_like(t)
    return FlywheelMotion(t, speed * t, np.full_like(t, speed), zero, zero, zero)


def chirp(motion: FlywheelMotion, amplitude: float = 100.0, phase: float = 0.3) -> np.ndarray:
    return amplitude * np.cos(ORDER * motion.mean_angle_rad + phase)


# -- order tracking ------------------------------------------------------------


def test_order_tracking_is_exact_for_a_constant_amplitude_chirp(sweep):
    """The 1.5 EO of a chirp, among other half orders and the mean acceleration, within 1 %."""
    phi = sweep.mean_angle_rad
    others = (
        sweep.mean_accel_rad_s2
        + 300 * np.cos(3.0 * phi)
        + 80 * np.cos(2.0 * phi + 1.0)
        + 50 * np.cos(0.5 * phi - 0.4)
        + 120 * np.cos(1.0 * phi)
    )
    f, amp = OrderTracking(ORDER).curves(chirp(sweep) + others, sweep)
    assert f[0] >= 25.0 and f[-1] <= 150.0 and f[-1] - f[0] > 110.0  # the sweep, less half a window each end
    np.testing.assert_allclose(np.diff(f), 1.0)
    np.testing.assert_allclose(amp, 100.0, rtol=1e-2)
    assert np.max(np.abs(amp / 100.0 - 1)) < 1e-4  # measured 4e-7: only the sampling error is left


def test_order_tracking_any_order(sweep):
    """Order 3 tracked with the 1.5 EO (twice its amplitude) present."""
    phi = sweep.mean_angle_rad
    signal = 40 * np.cos(3.0 * phi + 2.0) + chirp(sweep, 80.0)
    f, amp = OrderTracking(3.0).curves(signal, sweep)
    assert f[-1] > 250.0  # order 3 sweeps 50-300 Hz
    np.testing.assert_allclose(amp, 40.0, rtol=1e-2)


def speed_profile_motion(knots_rpm, duration_s: float = 8.0) -> FlywheelMotion:
    """A flywheel whose mean speed follows straight lines through (time s, rpm) knots: steady, falling, rising."""
    t = np.arange(int(duration_s * FS_HZ) + 1) / FS_HZ
    times, rpm = zip(*knots_rpm)
    speed = np.interp(t, times, rpm) * 2 * np.pi / 60
    phi = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1])) / FS_HZ])
    zero = np.zeros_like(t)
    return FlywheelMotion(t, phi, speed, np.gradient(speed, t), zero, zero)


# an idle start, a run-up, a steady stretch, a dip, a run-up past the dip's start: 25 -> 75 -> 70 -> 125 Hz of 1.5 EO
DIPPING = ((0.0, 1000.0), (1.0, 1000.0), (3.5, 3000.0), (4.5, 3000.0), (5.0, 2800.0), (8.0, 5000.0))


def test_first_passage_keeps_where_the_frequency_is_first_reached():
    f = np.array([1.0, 1.0, 2.0, 3.0, 3.0, 2.5, 2.9, 3.1, 4.0])
    assert first_passage(f).tolist() == [True, False, True, True, False, False, False, True, True]
    assert first_passage(np.arange(5.0)).all()


def test_order_tracking_along_a_record_that_is_not_a_run_up_scores_each_frequency_once():
    """Idle start, steady stretch and dip: the constant 1.5 EO amplitude on a strictly rising grid that covers the
    record's climb from idle to its top speed once (less half a window at each end)."""
    motion = speed_profile_motion(DIPPING)
    f, amp = OrderTracking(ORDER).curves(chirp(motion) + motion.mean_accel_rad_s2, motion)
    assert np.all(np.diff(f) > 0) and f[0] <= 27.0 and f[-1] >= 120.0
    np.testing.assert_allclose(np.diff(f), 1.0)  # no frequency twice, none skipped
    np.testing.assert_allclose(amp, 100.0, rtol=2e-2)


def test_first_reached_is_the_time_the_profile_first_reaches_a_frequency():
    """On the dipping profile, piecewise linear in frequency: 25 -> 75 Hz over 1-3.5 s, back above 75 Hz from
    5.2727 s (70 Hz at 5 s, 125 Hz at 8 s); a frequency of the steady stretch's top is where it was reached."""
    motion = speed_profile_motion(DIPPING)
    f = ORDER * motion.mean_speed_rad_s / (2 * np.pi)
    values = np.array([30.0, 74.0, 75.0, 75.5, 100.0, 120.0])
    expected = [1.0 + (v - 25) / 50 * 2.5 if v <= 75 else 5.0 + (v - 70) / 55 * 3.0 for v in values]
    np.testing.assert_allclose(first_reached(motion.time_s, f, values), expected, atol=1e-9)


def test_eq18_scoring_along_a_record_that_is_not_a_run_up_keeps_the_first_passages():
    """score_simulation on the dipping profile (the locked signal a tone of 100 rad/s², the active one of 60):
    the scored grid is the Eq. 18 windows whose centre lies where the profile first reaches its frequency — the
    first window, the climb 1-3.5 s, the first window on the 75-Hz top and the climb back past 75 Hz after
    5.2727 s, computed here from the profile — and the AEAR is the tone formula's 40·sqrt(f·segment_s/3)
    integrated over that grid."""
    motion = speed_profile_motion(DIPPING)
    estimator = Eq18Welch(ORDER)
    window, step, _segment = estimator.samples(FS_HZ)
    centre = (np.arange(0, motion.time_s.size - window + 1, step) + (window - 1) / 2) / FS_HZ
    top = np.flatnonzero(centre >= 3.5)[0]  # the first centre on the steady top: 75 Hz, above its predecessor
    rises = (centre > 1.0) & (centre < 3.5) | (centre > 5.0 + 5.0 / 55.0 * 3.0)
    kept = np.r_[True, rises[1:]]
    kept[top] = True
    frequency = ORDER * np.interp(centre[kept], *zip(*DIPPING)) / 60.0
    result = SimulationResult([Design.from_arrays([1e5], [5.0], [1e-2], "d")], None, motion)
    for model, amplitude in (("locked", 100.0), ("active", 60.0)):
        accel = amplitude * np.cos(ORDER * motion.mean_angle_rad)[None]
        result.responses[model] = ModelResponse([], accel, np.zeros(1, dtype=int), np.zeros(1))
    result.manoeuvre = type("M", (), {"name": "dipping"})()
    (score,) = score_simulation(result, ScoringSettings(method="eq18_welch", order=ORDER))
    np.testing.assert_allclose(score.frequency_hz, frequency, rtol=1e-9)
    expected = np.trapezoid(40.0 * np.sqrt(frequency * estimator.segment_s / 3.0), frequency)
    assert score.aear == pytest.approx(expected, rel=0.03)


def test_order_tracking_refuses_a_record_that_never_rises():
    falling = speed_profile_motion(((0.0, 3000.0), (8.0, 1500.0)))
    with pytest.raises(ValueError, match="does not rise"):
        OrderTracking(ORDER).curves(np.zeros(falling.time_s.size), falling)


def test_order_tracking_refuses_a_record_that_is_not_a_run_up():
    with pytest.raises(ValueError, match="run-up"):
        OrderTracking(ORDER).curves(np.zeros(4001), constant_speed(100.0))


def test_batch_rows_equal_single_signals(sweep):
    rng = np.random.default_rng(3)
    signals = chirp(sweep) + rng.normal(0, 30, size=(4, sweep.time_s.size))
    for estimator in (OrderTracking(ORDER), Eq18Welch(ORDER)):
        f, batch = estimator.curves(signals, sweep)
        for d in range(signals.shape[0]):
            np.testing.assert_allclose(batch[d], estimator.curves(signals[d], sweep)[1], rtol=1e-12)


# -- Eq. 18 (Welch) --------------------------------------------------------------


def test_eq18_on_a_pure_tone_is_its_formula_evaluated_directly():
    """A_i = sqrt(P_i·f_i), P_i the Welch PSD at f_i, evaluated here by hand (and, on a bin, in closed form)."""
    estimator = Eq18Welch(ORDER, window_s=0.25, overlap=0.5, segment_s=0.125)
    step, segment = 250, 250
    w = get_window("hann", segment)
    for f0 in (96.0, 97.3):  # on an FFT bin (8 Hz spacing) and between bins
        motion = constant_speed(f0)
        x = 7.0 * np.cos(2 * np.pi * f0 * motion.time_s + 0.2)
        f, amp = estimator.curves(x, motion)
        np.testing.assert_allclose(f, f0)
        n = np.arange(segment)
        for i in (0, 3, f.size - 1):
            power = []
            for k in range(3):  # sub-segments of 250 samples overlapping by 125 in a 500-sample window
                seg = x[i * step + k * 125 : i * step + k * 125 + segment]
                seg = seg - seg.mean()
                dft = np.sum(w * seg * np.exp(-2j * np.pi * f0 * n / FS_HZ))
                power.append(2 * abs(dft) ** 2 / (FS_HZ * np.sum(w**2)))
            assert amp[i] == pytest.approx(np.sqrt(np.mean(power) * f0), rel=1e-10)
        if f0 == 96.0:  # on a bin: P = a²/2 · (Σw)²/(fs·Σw²) = a²/(2·ENBW)
            closed = np.sqrt(7.0**2 / 2 * np.sum(w) ** 2 / (FS_HZ * np.sum(w**2)) * f0)
            np.testing.assert_allclose(amp, closed, rtol=1e-9)


def test_eq18_psd_equals_scipy_welch():
    """The vectorised windows against scipy.signal.welch of each window, on and off its FFT bins."""
    rng = np.random.default_rng(7)
    estimator = Eq18Welch(ORDER)
    for f0, nfft in ((96.0, 250), (98.0, 1000)):  # 98 Hz is a bin of the 4x zero-padded FFT only
        motion = constant_speed(f0, duration_s=4.0)
        x = rng.normal(size=(3, motion.time_s.size))
        f, psd = estimator.psd(x, motion)
        for i in (0, 7, f.size - 1):
            freqs, ref = welch(x[:, 250 * i : 250 * i + 500], FS_HZ, window="hann", nperseg=250, nfft=nfft)
            j = int(np.argmin(np.abs(freqs - f0)))
            assert freqs[j] == pytest.approx(f0)
            np.testing.assert_allclose(psd[:, i], ref[:, j], rtol=1e-10)


def test_eq18_is_the_amplitude_scaled_by_sqrt_f_over_2_enbw(sweep):
    """What Eq. 18 measures: a·sqrt(f/(2·ENBW)) = a·sqrt(f·segment_s/3) for Hann; the sweep costs < 1 %."""
    estimator = Eq18Welch(ORDER, segment_s=0.125)
    f, amp = estimator.curves(chirp(sweep, 50.0), sweep)
    expected = 50.0 * np.sqrt(f * 0.125 / 3.0)
    sel = f > 30.0  # after the fade-in of the manoeuvre's input is irrelevant here; away from the first window
    np.testing.assert_allclose(amp[sel], expected[sel], rtol=1e-2)
    np.testing.assert_allclose(estimator.true_amplitude_factor(f, FS_HZ), np.sqrt(f * 0.125 / 3.0), rtol=1e-12)


def test_eq18_refuses_frequencies_above_nyquist(sweep):
    with pytest.raises(ValueError, match="Nyquist"):
        Eq18Welch(order=12.0).curves(np.zeros(sweep.time_s.size), sweep)


# -- AEAR (Fig. 5) ---------------------------------------------------------------


@pytest.mark.parametrize("method", ["eq18_welch", "order_tracking"])
def test_identical_signals_give_zero_aear(sweep, method):
    rng = np.random.default_rng(1)
    signal = chirp(sweep) + rng.normal(0, 20, sweep.time_s.size)
    f, amp = estimator_for(ScoringSettings(method=method)).curves(signal, sweep)
    assert aear(f, amp, amp) == 0.0
    assert effective_bands(f, amp, amp) == []


def test_halving_the_active_signal_gives_half_the_locked_area(sweep):
    """Order tracking is linear: AEAR = ½ ∫ A_locked df = ½·a·(f_hi − f_lo) for a constant-amplitude chirp."""
    f, locked = OrderTracking(ORDER).curves(chirp(sweep, 100.0), sweep)
    _, active = OrderTracking(ORDER).curves(chirp(sweep, 100.0) / 2, sweep)
    assert aear(f, locked, active) == pytest.approx(0.5 * 100.0 * (f[-1] - f[0]), rel=1e-3)
    assert aear(f, locked, active, band_hz=(60.0, 140.0)) == pytest.approx(0.5 * 100.0 * 80.0, rel=1e-3)
    assert effective_bands(f, locked, active) == [(f[0], f[-1])]


def test_effective_bands_of_analytic_curves():
    """Active = locked·(1 − ½·exp(−((f − 80)/10)²)): below 0.9·locked where |f − 80| < 10·sqrt(ln 5)."""
    f = np.arange(25.0, 150.5, 0.5)
    locked = np.full_like(f, 100.0)
    active = locked * (1 - 0.5 * np.exp(-(((f - 80) / 10) ** 2)))
    half_width = 10 * np.sqrt(np.log(5.0))
    [(lo, hi)] = effective_bands(f, locked, active, margin=0.1)
    assert lo == pytest.approx(80 - half_width, abs=0.02) and hi == pytest.approx(80 + half_width, abs=0.02)
    [(lo, hi)] = effective_bands(f, locked, active, margin=0.1, band_hz=(70.0, 200.0))
    assert lo == 70.0 and hi == pytest.approx(80 + half_width, abs=0.02)
    # a second dip, and a batch of two designs
    two = np.stack([active, active * (1 - 0.5 * np.exp(-(((f - 130) / 3) ** 2)))])
    bands = effective_bands(f, np.stack([locked, locked]), two, margin=0.1)
    second = (130 - 0.3 * half_width, 130 + 0.3 * half_width)  # |f − 130| < 3·sqrt(ln 5)
    assert len(bands[0]) == 1 and len(bands[1]) == 2 and bands[1][1] == pytest.approx(second, abs=0.05)
    # the exact area of the Gaussian dip: ½·100·10·sqrt(π)
    assert aear(f, locked, active) == pytest.approx(0.5 * 100 * 10 * np.sqrt(np.pi), rel=1e-6)


def test_band_outside_the_curves_is_refused():
    f = np.linspace(25.0, 150.0, 126)
    with pytest.raises(ValueError, match="outside"):
        aear(f, np.ones_like(f), np.ones_like(f), band_hz=(200.0, 300.0))


# -- on the simulated drivetrain -------------------------------------------------


def test_locked_amplitude_is_the_drivetrain_frequency_response(study):
    """The locked model is linear: its tracked 1.5 EO is |H(ω)|·(throttle·a_o), H from (K − ω²M + iωC)⁻¹."""
    spec = study.manoeuvre()
    result = Simulator(spec.drivetrain, study.solver).run(study.design, spec.manoeuvre, models=("locked",))
    f, amp = OrderTracking(ORDER).curves(result.accel("locked")[0], result.flywheel)
    system, dt, run_up = locked_system(spec.drivetrain, study.design), spec.drivetrain, spec.manoeuvre
    forcing = run_up.throttle * run_up.orders[0].accel_rad_s2  # flywheel oscillation's acceleration amplitude
    expected = []
    for w in 2 * np.pi * f:
        z = system.stiffness - w**2 * np.diag(system.mass) + 1j * w * system.damping
        load = np.zeros(system.n_dof, complex)
        load[CLUTCH] = (dt.k1 + 1j * w * dt.c1) * forcing / w**2
        expected.append(abs(system.eta1 * w**2 * np.linalg.solve(z, load)[GEARBOX]))
    sel = f > 40.0  # above the lightly damped 17-18 Hz modes, whose sweep response lags
    np.testing.assert_allclose(amp[sel], np.array(expected)[sel], rtol=1e-2)  # measured 2e-3


def test_failed_simulation_is_flagged_not_raised(tmp_path):
    """An absurd NES trips the travel limit: flagged with the reason; its batch-mate is scored."""
    study = load_study(write_study(tmp_path))
    absurd = Design((NES(1e14, 0.01, 0.001),) * 2, "absurd")
    good, bad = evaluate(study, [study.design, absurd])
    assert good.ok and np.isfinite(good.manoeuvres[0].aear)
    [score] = bad.manoeuvres
    assert not bad.ok and not score.ok and np.isnan(score.aear) and score.frequency_hz is None
    assert "active model" in score.reason and "t = " in score.reason
    assert score.to_dict()["aear"] is None


def test_score_simulation_needs_both_models(study):
    spec = study.manoeuvre()
    result = Simulator(spec.drivetrain, study.solver).run(study.design, spec.manoeuvre, models=("locked",))
    with pytest.raises(ValueError, match="active"):
        score_simulation(result, study.scoring)


# -- [scoring] configuration and `nes evaluate` ------------------------------------

SHORT_STUDY = f"""
[study]
name = "short"
design = "{DESIGN_TOML}"

[drivetrain]
file = "{DRIVETRAIN_TOML}"

[[manoeuvre]]
name = "short"
kind = "run_up"
start_rpm = 2000.0
end_rpm = 4000.0
duration_s = 1.0
throttle = 0.25
fade_in_s = 0.1

[[manoeuvre.orders]]
order = 1.5
accel_rad_s2 = 12000.0
"""


def write_study(tmp_path, scoring: str = "") -> str:
    path = tmp_path / "study.toml"
    path.write_text(SHORT_STUDY + ("\n[scoring]\n" + scoring if scoring else ""))
    return str(path)


def test_scoring_defaults_and_shipped_tables():
    assert ScoringSettings() == ScoringSettings(method="eq18_welch", order=1.5, margin=0.1, inertia_limit_percent=15.0)
    for name in ("first_gear_25_throttle", "third_gear_full_throttle"):
        assert load_study(STUDY_TOML.parent / f"{name}.toml").scoring == ScoringSettings()


def test_scoring_table_is_read(tmp_path):
    study = load_study(
        write_study(
            tmp_path, 'method = "order_tracking"\norder = 3\nband_hz = [60, 140]\nmargin = 0.2\nrevolutions = 4\n'
        )
    )
    assert study.scoring == ScoringSettings(
        method="order_tracking", order=3.0, band_hz=(60.0, 140.0), margin=0.2, revolutions=4.0
    )


@pytest.mark.parametrize(
    "table, tokens",
    [
        ("windw_s = 0.5\n", ["unknown key 'windw_s'"]),
        ('method = "pwelch"\n', ["'method'", "eq18_welch"]),
        ("method = 3\n", ["'method'", "string"]),
        ('order = "1.5"\n', ["'order'", "number"]),
        ("order = -1.5\n", ["'order'", "positive"]),
        ("overlap = 1.0\n", ["'overlap'", "[0, 1)"]),
        ("margin = -0.1\n", ["'margin'"]),
        ("segment_s = 0.5\nwindow_s = 0.25\n", ["'segment_s'", "'window_s'"]),
        ("band_hz = [140, 60]\n", ["'band_hz'"]),
        ("band_hz = [60]\n", ["'band_hz'"]),
        ('band_hz = [60, "x"]\n', ["'band_hz'", "number"]),
    ],
)
def test_bad_scoring_table_is_one_line(tmp_path, capsys, table, tokens):
    path = write_study(tmp_path, table)
    with pytest.raises(ConfigError) as info:
        load_study(path)
    message = str(info.value)
    assert "\n" not in message and "[scoring]" in message and "study.toml" in message
    for token in tokens:
        assert token in message, (token, message)
    assert main(["evaluate", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nes evaluate: error: ") and tokens[0] in err[0]


@pytest.mark.parametrize(
    "table, tokens",
    [
        ("band_hz = [200, 300]\n", ["band_hz", "outside"]),
        ("order = 30\n", ["Nyquist"]),
        ("segment_s = 0.002\n", ["segment_s", "samples"]),
    ],
)
def test_scoring_that_does_not_fit_the_manoeuvre_is_one_line(tmp_path, capsys, table, tokens):
    assert main(["evaluate", write_study(tmp_path, table)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nes evaluate: error: ") and "[scoring]" in err[0], err
    for token in tokens:
        assert token in err[0], (token, err[0])


def test_evaluate_missing_plot_folder(tmp_path, capsys):
    assert main(["evaluate", write_study(tmp_path), "--plot", str(tmp_path / "nowhere" / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "--plot" in err and "does not exist" in err and "Traceback" not in err


@pytest.mark.slow
def test_evaluate_outputs(tmp_path, capsys):
    """--json, --curves, --plot and --each on the short run-up."""
    plot, curves = tmp_path / "fig.png", tmp_path / "curves.csv"
    assert (
        main(["evaluate", write_study(tmp_path), "--json", "--each", "--plot", str(plot), "--curves", str(curves)]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["inertia_percent"] == pytest.approx(15.0) and out["inertia_ok"] is True
    [m] = out["manoeuvres"]
    assert m["name"] == "short" and m["ok"] and isinstance(m["aear"], float)
    assert all(len(b) == 2 and b[0] < b[1] for b in m["effective_bands_hz"])
    assert m["band_hz"][0] >= 45.0 and m["band_hz"][1] <= 100.0  # 1.5 EO of 2000-4000 rpm: 50-100 Hz
    assert [e["nes"] for e in out["each"]] == ["NES1", "NES2", "all"]
    frame = pd.read_csv(curves)
    assert list(frame.columns) == [
        "design",
        "nes",
        "manoeuvre",
        "frequency_hz",
        "amplitude_locked_rad_s2",
        "amplitude_active_rad_s2",
    ]
    assert set(frame["nes"]) == {"NES1", "NES2", "all"}
    assert plot.stat().st_size > 20_000 and plot.read_bytes()[:4] == b"\x89PNG"
    assert main(["evaluate", write_study(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "AEAR" in table and "15 % of J3" in table and "short" in table
