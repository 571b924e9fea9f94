"""Plausible or refused (issue 34): every bad input exits 2 with one line naming the file, field or row
and the likely fix; no traceback, nothing half-written, no nonsense accepted.

One test per case. The import's unit and time checks also have property-based tests in
``tests/test_refusals_properties.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from rx90 import options
from rx90.cli import DEFAULT_ROBOT, app
from rx90.errors import Rx90Error

from conftest import ROOT, RX90B

runner = CliRunner()
DEG = math.pi / 180.0
SEAMS = ROOT / "configs" / "seams"


def invoke(*args, **kwargs):
    return runner.invoke(app, [str(a) for a in args], **kwargs)


def refused(result, *words) -> str:
    """The one error line of a refused command (exit 2, no traceback), checked to hold ``words``."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("warning: ")]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def log_frame(n=500, rate=250.0, *, amplitude_deg=20.0, torque=5.0, t0=0.0):
    """A plausible RX90B log: t [s], q1..q6 [rad] slow sines within the limits, tau1..tau6 [N·m] within T_max."""
    t = t0 + np.arange(n) / rate
    joints = np.arange(1, 7)
    q = amplitude_deg * DEG * np.sin(0.5 * t[:, None] + joints)
    tau = torque * np.cos(0.3 * t[:, None] + joints) * np.array([10, 8, 4, 1.5, 1.2, 0.5])
    return pd.DataFrame({"t": t, **{f"q{j}": q[:, j - 1] for j in joints}, **{f"tau{j}": tau[:, j - 1] for j in joints}})


def write_csv(folder: Path, frame: pd.DataFrame, name="log.csv") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    frame.to_csv(path, index=False, float_format="%.17g")
    return path


def import_args(log, out, *extra):
    return ["import", "--robot", RX90B, "--positions", log, "--out", out, *extra]


def nothing_written(out: Path):
    assert not out.exists() or not any(p.suffix in (".parquet", ".json", ".png") for p in out.iterdir())


# --------------------------------------------------------------------------------------------
# import: units (wrong results before issue 34)
# --------------------------------------------------------------------------------------------


def test_degrees_read_as_radians_are_refused_naming_the_position_unit(tmp_path):
    frame = log_frame()
    for j in range(1, 7):
        frame[f"q{j}"] = np.rad2deg(frame[f"q{j}"])
    out = tmp_path / "o"
    refused(invoke(*import_args(write_csv(tmp_path, frame), out)), "log.csv", "column q", "--position-unit deg")
    nothing_written(out)
    assert invoke(*import_args(write_csv(tmp_path, frame), out, "--position-unit", "deg")).exit_code == 0


def test_joint_offsets_in_degrees_without_unit_are_refused(tmp_path):
    log = write_csv(tmp_path, log_frame())
    line = refused(invoke(*import_args(log, tmp_path / "o", "--joint-offsets", "0,-90,90,0,0,0")), "--joint-offsets look like degrees")
    assert "0,-90deg,90deg" in line
    ok = invoke(*import_args(log, tmp_path / "o", "--joint-offsets", "0,-90deg,90deg,0,0,0"))  # the same offsets with their unit
    assert ok.exit_code == 0, ok.output


def test_time_in_milliseconds_is_refused_naming_the_time_unit(tmp_path):
    frame = log_frame()
    frame["t"] = frame["t"] * 1e3
    log = write_csv(tmp_path, frame)
    refused(invoke(*import_args(log, tmp_path / "o")), "0.25 Hz", "--time-unit ms")
    result = invoke(*import_args(log, tmp_path / "o", "--time-unit", "ms", "--json"))
    assert result.exit_code == 0 and json.loads(result.stdout)["sample_rate_hz"] == pytest.approx(250.0)


def test_motor_side_angles_read_as_joint_side_are_refused_naming_the_side(tmp_path, rx90b):
    frame = log_frame(amplitude_deg=10.0)
    q = frame[[f"q{j}" for j in range(1, 7)]].to_numpy() @ rx90b.gear_matrix.T
    for j in range(6):
        frame[f"q{j + 1}"] = q[:, j]
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "--side motor")


def test_velocities_in_deg_per_s_read_as_rad_per_s_are_refused(tmp_path):
    frame = log_frame()
    for j in range(1, 7):
        frame[f"qd{j}"] = np.rad2deg(0.5 * 20 * DEG * np.cos(0.5 * frame["t"] + j)) * 30.0  # 30x: far past qd_max in rad/s
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "column qd", "--velocity-unit deg/s")


def test_a_position_of_1e12_is_refused_naming_row_and_column(tmp_path):
    frame = log_frame()
    frame.loc[123, "q3"] = 1e12
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "row 123", "column q3", "limits")


def test_a_torque_of_1e300_is_refused(tmp_path):
    frame = log_frame()
    frame.loc[7, "tau2"] = 1e300
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "row 7", "column tau2", "max_joint_torque")


def test_torques_in_milli_newton_metres_are_refused(tmp_path):
    frame = log_frame()
    for j in range(1, 7):
        frame[f"tau{j}"] *= 1e3
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "max_joint_torque", "mN·m")


def test_a_sample_rate_ten_times_too_high_shows_as_joint_speeds_past_qd_max(tmp_path):
    frame = log_frame(amplitude_deg=120.0).drop(columns="t")  # 1 rad/s per joint at the true 250 Hz
    log = write_csv(tmp_path, frame)
    assert invoke(*import_args(log, tmp_path / "ok", "--sample-rate", "250 Hz")).exit_code == 0
    refused(invoke(*import_args(log, tmp_path / "o", "--sample-rate", "5 kHz")), "qd_max", "--sample-rate")


def test_sample_rate_1e_9_is_refused(tmp_path):
    log = write_csv(tmp_path, log_frame().drop(columns="t"))
    refused(invoke(*import_args(log, tmp_path / "o", "--sample-rate", "1e-9")), "--sample-rate", "10 Hz to 20 kHz")


def test_time_unit_that_is_not_a_time_is_refused(tmp_path):
    log = write_csv(tmp_path, log_frame())
    refused(invoke(*import_args(log, tmp_path / "o", "--time-unit", "deg")), "--time-unit")


# --------------------------------------------------------------------------------------------
# import: time
# --------------------------------------------------------------------------------------------


def test_exactly_uniform_epoch_stamps_in_microseconds_are_accepted(tmp_path):
    frame = log_frame(rate=1000.0)
    frame["t"] = (1_700_000_000_000_000 + np.arange(len(frame)) * 1000).astype(np.int64)  # µs since 1970, 1 kHz
    result = invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o", "--time-unit", "us", "--json"))
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-12) and summary["duration_s"] == pytest.approx(0.499)


def test_epoch_seconds_with_microsecond_digits_are_accepted(tmp_path):
    frame = log_frame(rate=500.0)
    frame["t"] = np.round(1.7e9 + np.arange(len(frame)) / 500.0, 6)
    result = invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o", "--json"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["sample_rate_hz"] == pytest.approx(500.0, rel=1e-9)


def test_stamps_rounded_to_a_tenth_of_a_millisecond_are_accepted_at_4_khz(tmp_path):
    frame = log_frame(n=2000, rate=4000.0)
    frame["t"] = np.round(frame["t"] * 1e4) / 1e4  # 0.25 ms steps logged as 0.2 / 0.3 ms
    result = invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o", "--json"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["sample_rate_hz"] == pytest.approx(4000.0, rel=1e-6)
    written = pd.read_parquet(tmp_path / "o" / "log.parquet")["t"].to_numpy()
    assert np.ptp(np.diff(written)) < 1e-12  # written on the clock's grid


def test_float32_time_is_accepted(tmp_path):
    frame = log_frame(n=3000, rate=1000.0)
    frame["t"] = frame["t"].astype(np.float32)
    path = tmp_path / "log.parquet"
    frame.to_parquet(path)
    result = invoke(*import_args(path, tmp_path / "o", "--json"))
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["sample_rate_hz"] == pytest.approx(1000.0, rel=1e-5)


def test_a_gap_at_row_1000_is_named_at_row_1000(tmp_path):
    frame = log_frame(n=2000, rate=1000.0)
    frame.loc[1000:, "t"] += 0.002
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "row 1000 (line 1002)", "--resample")


def test_jitter_beyond_the_stamps_resolution_is_refused_naming_the_first_row(tmp_path):
    frame = log_frame(n=1000, rate=1000.0)
    frame.loc[437, "t"] += 3e-4
    refused(invoke(*import_args(write_csv(tmp_path, frame), tmp_path / "o")), "row 437", "not uniform")


def test_sample_rate_that_disagrees_with_the_time_column_is_refused(tmp_path):
    log = write_csv(tmp_path, log_frame())
    refused(invoke(*import_args(log, tmp_path / "o", "--sample-rate", "500")), "250 Hz", "--sample-rate says 500 Hz")
    assert invoke(*import_args(log, tmp_path / "o", "--sample-rate", "250")).exit_code == 0


def test_measurement_file_with_a_gap_names_its_first_row(tmp_path):
    from rx90.pipeline.measurements import _check_uniform

    t = np.arange(3000) / 1000.0
    t[2000:] += 0.005
    with pytest.raises(Rx90Error, match="at row 2000"):
        _check_uniform(tmp_path / "m.parquet", t, None, None)


# --------------------------------------------------------------------------------------------
# import: columns
# --------------------------------------------------------------------------------------------


def test_columns_that_take_the_time_column_are_refused(tmp_path):
    log = write_csv(tmp_path, log_frame())
    refused(invoke(*import_args(log, tmp_path / "o", "--columns", "positions=0-5", "--columns", "torques=7-12")),
            "'t' is the time column", "positions=1-6")


def test_one_column_six_times_is_refused(tmp_path):
    log = write_csv(tmp_path, log_frame())
    refused(invoke(*import_args(log, tmp_path / "o", "--columns", "positions=q1,q1,q1,q1,q1,q1", "--columns", "torques=7-12")),
            "q1", "more than one joint")


def test_a_missing_tau6_is_named(tmp_path):
    log = write_csv(tmp_path, log_frame().drop(columns="tau6"))
    refused(invoke(*import_args(log, tmp_path / "o")), "tau6", "column tau6")
    refused(invoke(*import_args(log, tmp_path / "o2", "--torques", log)), "tau6")


# --------------------------------------------------------------------------------------------
# options: one vocabulary, unit-aware
# --------------------------------------------------------------------------------------------


def test_validate_lowpass_0_is_refused_without_a_traceback_and_with_the_deprecation_line(tmp_path):
    result = invoke("validate", "--data", tmp_path / "none.parquet", "--lowpass", "0")
    refused(result, "--cutoff", "positive")
    assert "warning: validate --lowpass is deprecated, say --cutoff" in result.stderr


def test_identify_cutoff_0_is_refused(tmp_path):
    refused(invoke("identify", "--data", tmp_path / "none.parquet", "--cutoff", "0"), "--cutoff", "positive")


def test_the_parallel_filter_refuses_a_zero_cutoff_itself():
    from rx90.model.identification.parallel_filter import default_filter

    for cutoff in (0.0, -1.0, float("nan"), 600.0):
        with pytest.raises(Rx90Error, match="cut-off"):
            default_filter(1000.0, periodic=False, motion_band_hz=2.0, cutoff_hz=cutoff)
    with pytest.raises(Rx90Error, match="decimation"):
        default_filter(1000.0, periodic=False, motion_band_hz=2.0, cutoff_hz=10.0, decimation=0)


def test_validate_cutoff_above_nyquist_names_cutoff_not_an_internal_field():
    from rx90.model.identification.parallel_filter import ParallelFilter

    with pytest.raises(Rx90Error) as info:
        ParallelFilter(500.0, 1, 250.0, False)
    assert info.value.field == "--cutoff" and "125 Hz" in info.value.message


def test_max_speed_negative_radius_is_refused_as_simulate_refuses_it(tmp_path):
    refused(invoke("max-speed", "--seam", SEAMS / "corner_fixed.yaml", "--radius", "-5", "--out", tmp_path / "o"), "--radius", "positive")
    refused(invoke("simulate", "--seam", SEAMS / "corner_fixed.yaml", "--radius", "-5", "--out", tmp_path / "o"), "--radius")
    assert not (tmp_path / "o").exists()


def test_max_speed_bracket_upside_down_is_refused(tmp_path):
    refused(invoke("max-speed", "--seam", SEAMS / "line.yaml", "--min-speed", "200", "--max-speed", "100",
                   "--out", tmp_path / "o"), "--max-speed", "above --min-speed")


def test_speed_of_another_kind_is_refused_naming_the_units(tmp_path):
    line = refused(invoke("simulate", "--seam", SEAMS / "line.yaml", "--speed", "100 deg", "--out", tmp_path / "o"), "--speed")
    assert "mm/s" in line


def test_speeds_with_units_and_ranges_parse_alike():
    assert options.quantity_list("100,200", "speed", "--speed", unit="mm/s") == [100.0, 200.0]  # bare numbers exactly
    assert options.quantity_list("0.1 m/s,200 mm/s", "speed", "--speed", unit="mm/s") == pytest.approx([100.0, 200.0])
    assert options.quantity_list("100:300:100", "speed", "--speed", unit="mm/s") == [100.0, 200.0, 300.0]
    assert options.quantity_list("0.1:0.3:0.1 m/s", "speed", "--speed", unit="mm/s") == pytest.approx([100.0, 200.0, 300.0])
    assert options.speed_mm_s("0.2 m/s") == pytest.approx(200.0) and options.radius_mm("25") == 25.0
    assert options.quantity("20", "time", "--window", unit="s") == 20.0 and options.frequency("0.5 kHz", "--cutoff") == 500.0


@pytest.mark.parametrize("text, words", [("0", "positive"), ("100,100", "twice"), ("300:100:50", "empty"), ("100:200:0", "step"),
                                         ("100,,200", "empty item"), ("inf", "expected a number"), ("1 kg", "mass")])
def test_bad_speed_lists_are_refused(text, words):
    with pytest.raises(Rx90Error, match=words) as info:
        options.quantity_list(text, "speed", "--speed", unit="mm/s")
    assert info.value.field == "--speed"


def test_windows_take_units_and_refuse_overlaps():
    assert options.window("20 s:50 s") == (20.0, 50.0)
    assert options.window("500 ms:2") == pytest.approx((0.5, 2.0))
    with pytest.raises(Rx90Error, match="overlap"):
        options.windows(["0:10", "5:20"])
    assert options.windows(["0:10", "10:20"]) == [(0.0, 10.0), (10.0, 20.0)]


def test_overlapping_windows_are_refused_by_identify(tmp_path):
    refused(invoke("identify", "--data", tmp_path / "m.parquet", "--window", "0:10", "--window", "5:20"), "--window", "overlap")


@pytest.fixture(scope="module")
def ptp_log(tmp_path_factory, rx90b):
    from synthetic import point_to_point_measurement

    path = point_to_point_measurement(tmp_path_factory.mktemp("ptp") / "ptp.parquet", rx90b, moves=4, rate_hz=500.0)
    t = pd.read_parquet(path, columns=["t"])["t"].to_numpy()
    return path, float(t[-1])


def test_a_window_past_the_end_of_the_log_is_refused_not_cut(ptp_log, rx90b):
    from rx90.pipeline.measurements import records_of

    path, end = ptp_log
    with pytest.raises(Rx90Error, match="reaches beyond the log") as info:
        records_of(rx90b, [path], windows=[(0.5 * end, end + 18.0)])
    assert info.value.field == "--window" and f"{end:g}" in info.value.message


def test_a_window_too_short_for_the_filter_is_blamed_on_the_window(ptp_log, rx90b):
    from rx90.pipeline.measurements import records_of

    path, end = ptp_log
    with pytest.raises(Rx90Error, match="give a longer window") as info:
        records_of(rx90b, [path], windows=[(1.0, 1.05)])
    assert info.value.field == "--window"


def test_singular_values_0_is_refused_before_any_work(tmp_path):
    refused(invoke("identify", "--data", tmp_path / "none.parquet", "--singular-values", "0"), "--singular-values", "at least 1")


def test_singular_values_above_the_rank_are_refused_not_capped():
    from rx90.model.identification.estimate import given_rank

    assert given_rank(12, 40) == 12
    with pytest.raises(Rx90Error, match="numerical rank is 40") as info:
        given_rank(999, 40)
    assert info.value.field == "--singular-values"


def test_decimate_0_is_refused(tmp_path):
    refused(invoke("identify", "--data", tmp_path / "none.parquet", "--decimate", "0"), "--decimate")


def test_sweep_seams_as_its_help_shows_resolve_beside_the_first():
    paths = options.path_list(f"{SEAMS / 'line.yaml'},corner_fixed.yaml")
    assert paths == [SEAMS / "line.yaml", SEAMS / "corner_fixed.yaml"] and all(p.is_file() for p in paths)
    assert options.path_list("a.yaml, b.yaml") == [Path("a.yaml"), Path("b.yaml")]


def test_fit_tracking_window_is_the_reversal_window_with_a_deprecation_line():
    seen = []
    args = options.rewrite_deprecated("fit-tracking", ["--data", "x", "--window", "0.3", "--window=0.4"], warn=seen.append)
    assert args == ["--data", "x", "--reversal-window", "0.3", "--reversal-window", "0.4"] and len(seen) == 1
    assert options.rewrite_deprecated("identify", ["--window", "1:2"]) == ["--window", "1:2"]  # identify's is START:END


def test_repeatable_options_say_so_in_help():
    result = invoke("identify", "--help")
    assert result.exit_code == 0 and "repeatable" in result.stdout and "<path>..." not in result.stdout


def test_default_robot_works_outside_the_repository(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert not DEFAULT_ROBOT.exists()
    result = invoke("identify", "--data", tmp_path / "none.parquet", "--out", tmp_path / "o")
    line = refused(result)
    assert "none.parquet" in line and "robot" not in line.split(":")[0]


def test_a_missing_robot_file_names_robot(tmp_path):
    refused(invoke("identify", "--robot", tmp_path / "nope.yaml", "--data", tmp_path / "m.parquet"), "nope.yaml", "--robot",
            "file not found")


# --------------------------------------------------------------------------------------------
# config check
# --------------------------------------------------------------------------------------------


def _robot_data():
    return yaml.safe_load(RX90B.read_text(encoding="utf-8"))


def _write(tmp_path, data, name="robot.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def test_config_check_lists_every_error_on_its_line(tmp_path):
    data = _robot_data()
    data["links"][1]["mass"] = "heavy"
    data["links"][2]["mass"] = "heavier"
    data["tool"]["bogus"] = 1
    line = refused(invoke("config", "check", _write(tmp_path, data)), "and 2 more:")
    assert "links[2].mass" in line and "tool.bogus" in line


def test_config_check_refuses_a_setpoint_rate_of_250_khz(tmp_path):
    data = _robot_data()
    data["controller"]["setpoint_rate_hz"] = "250 kHz"
    refused(invoke("config", "check", _write(tmp_path, data)), "controller", "setpoint_rate_hz", "250000 Hz")


def test_config_check_refuses_loops_slower_than_the_loop_around_them(tmp_path):
    data = _robot_data()
    data["controller"]["velocity_rate_hz"] = "1 kHz"
    refused(invoke("config", "check", _write(tmp_path, data)), "velocity loop")


def test_config_check_warns_of_an_inertia_breaking_the_triangle_inequality(tmp_path):
    data = _robot_data()
    data["links"][3]["inertia"] = {"xx": 0.01, "yy": 0.01, "zz": 0.05}
    result = invoke("config", "check", _write(tmp_path, data), "--json")
    assert result.exit_code == 0, result.output
    warnings = json.loads(result.stdout)["warnings"]
    assert any("links[3].inertia" in w and "triangle inequality" in w for w in warnings)
    clean = json.loads(invoke("config", "check", RX90B, "--json").stdout)["warnings"]
    assert not any("triangle" in w for w in clean)


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------


def test_report_on_an_empty_folder_is_refused_and_writes_nothing(tmp_path):
    refused(invoke("report", tmp_path), "RUN_DIR", "no rx90 stage summary")
    assert list(tmp_path.iterdir()) == []


def test_report_readme_without_its_block_is_refused_before_the_page_is_written(tmp_path):
    run = tmp_path / "run"
    assert invoke("config", "check", RX90B, "--out", run).exit_code == 0
    readme = tmp_path / "README.md"
    readme.write_text("# no block here\n", encoding="utf-8")
    refused(invoke("report", run, "--readme", readme), "README.md", "--readme", "quotation block")
    assert not (run / "report.html").exists() and not (run / "summary.md").exists()
    assert readme.read_text(encoding="utf-8") == "# no block here\n"


# --------------------------------------------------------------------------------------------
# identify: its outputs are one set
# --------------------------------------------------------------------------------------------


@pytest.mark.slow  # one identification on a short synthetic excitation (about 15 s)
def test_an_interrupted_identify_leaves_no_parameters_without_their_summary(tmp_path, rx90b, monkeypatch):
    from synthetic import excitation_measurement

    import rx90.pipeline.identify as stage

    data = excitation_measurement(tmp_path / "m.parquet", rx90b, seed=1, repeats=1)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stage, "save_hdf5", interrupted)
    out = tmp_path / "id"
    result = invoke("identify", "--robot", RX90B, "--data", data, "--method", "svd", "--out", out)
    assert result.exit_code == 130 and "interrupted" in result.stderr
    assert not (out / "params.parquet").exists() and not (out / "svd.h5").exists()
    assert not (out / "identify.summary.json").exists()


def test_sweep_speeds_take_units_and_refuse_another_kind(tmp_path):
    refused(invoke("sweep", "--seams", SEAMS / "line.yaml", "--speeds", "100 deg", "--placements", tmp_path / "cell.yaml",
                   "--out", tmp_path / "o"), "--speeds", "mm/s")
    refused(invoke("sweep", "--seams", SEAMS / "line.yaml", "--speeds", "0.1 m/s,100", "--placements", tmp_path / "cell.yaml",
                   "--out", tmp_path / "o"), "--speeds", "twice")


def test_a_measurement_in_degrees_is_refused_where_identify_reads_it(tmp_path, rx90b):
    """A measurement/1 written by another tool with its angles in degrees: identify, validate and diagnose read
    it through load_measurement, which checks it against the robot config (it used to be identified, with
    residuals over 100 % and a negative payload)."""
    from synthetic import excitation_measurement

    from rx90.artefacts import Provenance, read_provenance, save_table
    from rx90.pipeline.measurements import load_measurement

    good = excitation_measurement(tmp_path / "m.parquet", rx90b, seed=1, repeats=1)
    load_measurement(good, rx90b)
    frame = pd.read_parquet(good)
    for j in range(1, 7):
        frame[f"q{j}"] = np.rad2deg(frame[f"q{j}"])
    prov = read_provenance(good)
    bad = tmp_path / "deg.parquet"
    save_table(bad, frame, Provenance.new(prov.schema, "test", {}, extra=prov.extra))
    with pytest.raises(Rx90Error, match="look like degrees") as info:
        load_measurement(bad, rx90b)
    assert info.value.field.startswith("q") and "deg.parquet" in info.value.one_line()
