"""Measured records as users bring them: the synthetic encoder record against its own specification, bad records
refused at launch in one line, and a record that is not a run-up (idle start, steady stretch, dip) launched and
exported."""

from __future__ import annotations

import json
import re

import numpy as np
import optuna
import pandas as pd
import pytest
from optimisation_helpers import CONFIGS
from test_stages import FAST_STAGES

from pipeline.cli.main import main
from pipeline.manoeuvres import MeasuredRecord
from pipeline.manoeuvres.synthetic import EXAMPLE_TRACE, THREE_CYLINDER_ORDERS, EncoderRecord
from pipeline.scoring import OrderTracking

EXAMPLE = CONFIGS / "synthetic_encoder_run_up.toml"
FS_HZ = 20000.0


def test_the_shipped_example_record_is_what_its_generator_makes(tmp_path):
    shipped = CONFIGS / "records" / "synthetic_3cyl_encoder_run_up.csv"
    made = EncoderRecord().write(tmp_path / "made.csv")
    assert made.read_text() == shipped.read_text()
    assert shipped.read_text().startswith("# SYNTHETIC")


def test_the_record_holds_the_model_orders_by_order_tracking(tmp_path):
    """Without cycle-to-cycle variation or jitter, order tracking of the record's flywheel acceleration (read back
    by the loader) gives each gas-torque order's amplitude a_h + b_h·throttle on the final run-up (throttle 0.25)."""
    path = EncoderRecord(cycle_cov=0.0, jitter_s=0.0).write(tmp_path / "clean.csv")
    record = MeasuredRecord.from_csv(path, fade_in_s=0.0)
    t = np.arange(int(record.duration_s * FS_HZ)) / FS_HZ
    motion = record.flywheel(t)
    accel = motion.mean_accel_rad_s2 + np.gradient(motion.oscillation_rate_rad_s, t)
    final = EXAMPLE_TRACE.speed_rad_s(np.array([5.0, 8.5])) / (2 * np.pi)  # rev/s of the final run-up
    for order, closed, per_throttle, _phase in THREE_CYLINDER_ORDERS:
        f, amplitude = OrderTracking(order).curves(accel, motion)
        inside = (f > order * final[0] * 1.08) & (f < order * final[1] * 0.95)  # first passages, throttle 0.25
        assert inside.sum() > 50
        np.testing.assert_allclose(amplitude[inside], closed + 0.25 * per_throttle, rtol=0.03)


def test_the_encoder_quantises_the_angle_and_jitters_the_time():
    times, angle = EncoderRecord(jitter_s=0.0).make()
    jittered, same = EncoderRecord(jitter_s=2e-6).make()
    np.testing.assert_array_equal(angle, same)
    np.testing.assert_array_equal(angle, np.arange(angle.size) * (2 * np.pi / 60))  # 60 teeth: tooth k at k·2π/60
    assert np.all(np.diff(times) > 0) and times[0] == 0.0
    assert np.std(jittered[1:] - times[1:]) == pytest.approx(2e-6, rel=0.03)


def _with_record(tmp_path, frame_or_text, extra: str = "") -> str:
    """The example study beside a record of its own (a DataFrame or CSV text)."""
    record = tmp_path / "record.csv"
    if isinstance(frame_or_text, str):
        record.write_text(frame_or_text)
    else:  # with the example's header line: the lines named in errors are the file's own
        record.write_text("# a record of the tests\n" + frame_or_text.to_csv(index=False))
    text = EXAMPLE.read_text().replace('file = "records/synthetic_3cyl_encoder_run_up.csv"', f'file = "{record}"')
    text = text.replace('file = "drivetrains/', f'file = "{CONFIGS}/drivetrains/')
    text = text.replace('design = "designs/', f'design = "{CONFIGS}/designs/')
    path = tmp_path / "study.toml"
    path.write_text(text + extra)
    return str(path)


def _example_frame() -> pd.DataFrame:
    return pd.read_csv(CONFIGS / "records" / "synthetic_3cyl_encoder_run_up.csv", comment="#")


def _speed_frame(rate_hz: float, column: str = "flywheel_speed_rad_s", factor: float = 1.0) -> pd.DataFrame:
    record = MeasuredRecord.from_csv(CONFIGS / "records" / "synthetic_3cyl_encoder_run_up.csv")
    t = np.arange(0.0, record.duration_s, 1.0 / rate_hz)
    m = record.flywheel(t)
    return pd.DataFrame({"time_s": t, column: factor * (m.mean_speed_rad_s + m.oscillation_rate_rad_s)})


def bad_records():
    frame = _example_frame()
    swapped = frame.copy()
    swapped.loc[[100, 101], "time_s"] = swapped.loc[[101, 100], "time_s"].to_numpy()
    holed = frame[(frame.time_s < 3.0) | (frame.time_s > 3.4)]
    with_nan = frame.astype({"flywheel_angle_rad": object})
    with_nan.loc[200, "flywheel_angle_rad"] = "nan"
    return {
        "too short": (frame[frame.time_s < 0.3], "too short"),
        "too coarse": (_speed_frame(300.0), "too coarse"),
        "a gap": (holed, "a step of 0.4 s at 3 s"),
        "time not increasing": (swapped, "not strictly increasing at line 104 \\(0.100686605 then 0.099687616\\)"),
        "NaN": (with_nan, "non-finite or non-numeric value nan at line 203"),
        "rpm given as rad/s": (_speed_frame(4000.0, factor=60 / (2 * np.pi)), "peaks at 5.253e\\+04 rpm"),
        "rad/s given as rpm": (
            _speed_frame(4000.0, "flywheel_speed_rpm"),
            "a speed in rad/s given as flywheel_speed_rpm",
        ),
        "revolutions given as rad": (
            frame.assign(flywheel_angle_rad=frame.flywheel_angle_rad / (2 * np.pi)),
            "in revolutions",
        ),
        "degrees given as rad": (
            frame.assign(flywheel_angle_rad=np.degrees(frame.flywheel_angle_rad)),
            "an angle in degrees",
        ),
        "turning backwards": (frame.assign(flywheel_angle_rad=-frame.flywheel_angle_rad), "backwards"),
    }


@pytest.mark.parametrize("case", list(bad_records()))
def test_a_bad_record_is_refused_at_launch_in_one_line_before_anything_is_stored(tmp_path, capsys, case):
    frame, problem = bad_records()[case]
    url = f"sqlite:///{tmp_path}/studies.db"
    code = main(["study", "launch", _with_record(tmp_path, frame), "--storage", url])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert re.search(problem, err), err
    assert not (tmp_path / "studies.db").exists() or not optuna.get_all_study_names(url)


@pytest.mark.slow  # a whole study on the simulator
def test_a_record_with_an_idle_start_a_steady_stretch_and_a_dip_launches_and_exports(tmp_path, capsys):
    """The example record (idle 0-0.5 s, steady 3.5-4.3 s, a dip to 2800 rpm) scored where it first reaches each
    frequency: a small robust study launches, and its export is a design with a positive AEAR."""
    robust = "[robustness]\ndraws = 4\nconfirm_candidates = 2\nconfirm_draws = 8\ncheck_draws = 4\n"
    text = _with_record(tmp_path, _example_frame())
    study = tmp_path / "study.toml"
    head, _, _ = study.read_text().partition("[budget]")
    study.write_text(
        head + '[budget]\nn_trials = 16\nbatch_size = 16\nsampler = "qmc"\nseed = 0\n' + FAST_STAGES + robust
    )
    url = f"sqlite:///{tmp_path}/studies.db"
    assert main(["study", "launch", text, "--storage", url]) == 0
    capsys.readouterr()
    assert main(["export", "synthetic_encoder_run_up", "--storage", url, "--format", "json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["value"]["synthetic_encoder_run_up"] > 0 and len(table["nes"]) == 2
