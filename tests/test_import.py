"""rx90 import: controller logs -> measurement/1; round trip, layout files, bad input, option parsers."""

from __future__ import annotations

import json
import math
import re
import shlex
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rx90.artefacts import read_provenance
from rx90.cli import app
from rx90.errors import Rx90Error
from rx90.pipeline.import_log import parse_column_list, parse_columns, parse_joint_offsets, parse_sample_rate, run_import
from rx90.pipeline.measurements import load_measurement

from conftest import ROOT, RX90B
from synthetic import excitation_measurement

JOINT_COLUMNS = [f"Joint_{j}" for j in range(1, 7)]
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def measured(tmp_path_factory, rx90b):
    """A joint-side measurement/1 (one repeat, two periods of a Fourier excitation) and its q, tau."""
    path = excitation_measurement(tmp_path_factory.mktemp("source") / "excitation.parquet", rx90b, repeats=1, periods=2)
    return load_measurement(path, rx90b)


def _motor_side_logs(folder, robot, m):
    """The measurement as a controller writes it: motor angles and motor currents, two CSVs, no time column."""
    phi = m.q @ robot.gear_matrix.T  # thesis 2.3: phi = T q, with the 5-6 coupling
    current = robot.current_from_motor_torque(m.tau)  # inverse of thesis 2.6
    positions, currents = folder / "positions.csv", folder / "currents.csv"
    pd.DataFrame(phi, columns=JOINT_COLUMNS).to_csv(positions, index=False)
    pd.DataFrame(current, columns=JOINT_COLUMNS).to_csv(currents, index=False)
    return positions, currents


def test_round_trip_motor_side_coupled_wrist_currents_csv_without_time(tmp_path, rx90b, measured):
    assert rx90b.gear_matrix[5, 4] != 0.0  # the coupled wrist is exercised
    positions, currents = _motor_side_logs(tmp_path, rx90b, measured)
    result = invoke("import", "--robot", RX90B, "--positions", positions, "--currents", currents, "--side", "motor",
                    "--sample-rate", "250 Hz", "--experiment", "excitation", "--out", tmp_path / "out", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["columns"]["positions"] == JOINT_COLUMNS and summary["torque_from"] == "currents"
    back = load_measurement(tmp_path / "out" / "excitation.parquet", rx90b)
    assert np.abs(back.q - measured.q).max() <= 1e-12
    assert np.abs(back.tau - measured.tau).max() <= 1e-12
    assert np.abs(back.t - measured.t).max() <= 1e-12 and back.sample_rate_hz == pytest.approx(250.0, rel=1e-12)
    provenance = read_provenance(tmp_path / "out" / "excitation.parquet")
    assert provenance.schema == "measurement/1" and provenance.command == "rx90 import"
    assert set(provenance.inputs) == {str(positions), str(currents)} and provenance.config_sha256
    assert provenance.extra["robot"] == "rx90b" and provenance.extra["import"]["side"] == "motor"
    assert (tmp_path / "out" / "excitation.png").is_file()
    again = invoke("import", "--robot", RX90B, "--positions", positions, "--currents", currents, "--side", "motor",
                   "--sample-rate", "250 Hz", "--experiment", "excitation", "--out", tmp_path / "out", "--json")
    assert json.loads(again.stdout)["skipped"] is True


def test_motor_torques_velocities_offsets_and_time_column(tmp_path, rx90b, measured):
    """One file with every signal: names chosen per signal, a time column, motor torques, offsets."""
    T = rx90b.gear_matrix
    qd = np.gradient(measured.q, 1 / 250.0, axis=0)
    offsets = np.array([0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.1])
    q_log = measured.q - offsets
    tau_m = np.linalg.solve(T.T, measured.tau.T).T  # tau = T^T tau_m
    frame = {"time_s": measured.t + 3.0}
    frame.update({f"pos{j + 1}": (q_log @ T.T)[:, j] for j in range(6)})
    frame.update({f"vel{j + 1}": (qd @ T.T)[:, j] for j in range(6)})
    frame.update({f"trq{j + 1}": tau_m[:, j] for j in range(6)})
    log = tmp_path / "log.csv"
    pd.DataFrame(frame).to_csv(log, index=False, sep=";")
    result = run_import(robot_path=RX90B, positions=log, torques=log, velocities=log, side="motor", time_column="time_s",
                        columns=["positions=pos1,pos2,pos3,pos4,pos5,pos6", "velocities=7-12", "torques=trq1,trq2,trq3,trq4,trq5,trq6"],
                        joint_offsets="0,-90deg,90 deg,0,0,0.1", out=tmp_path / "out")
    back = load_measurement(result.measurement_path, rx90b)
    assert np.abs(back.q - measured.q).max() <= 1e-12
    assert np.abs(back.tau - measured.tau).max() <= 1e-11
    assert np.abs(back.qd - qd).max() <= 1e-11
    assert back.t[0] == pytest.approx(3.0) and result.summary["experiment"] == "log"
    assert result.summary["columns"]["velocities"] == [f"vel{j}" for j in range(1, 7)]


def test_plain_parquet_in_the_readme_layout_imports(tmp_path, rx90b, measured):
    """The issue's file: README columns and plain key-value metadata, no rx90 provenance."""
    frame = pd.DataFrame({"t": measured.t, **{f"q{j + 1}": measured.q[:, j] for j in range(6)},
                          **{f"tau{j + 1}": measured.tau[:, j] for j in range(6)}})
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({"robot": "rx90b", "experiment": "excitation", "sample_rate_hz": "250"})
    plain = tmp_path / "plain.parquet"
    pq.write_table(table, plain)
    result = invoke("import", "--robot", RX90B, "--positions", plain, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    back = load_measurement(tmp_path / "out" / "excitation.parquet", rx90b)
    assert np.array_equal(back.q, measured.q) and np.array_equal(back.tau, measured.tau)
    assert back.meta["experiment"] == "excitation" and back.meta["sample_rate_hz"] == 250.0


def _headerless(tmp_path, rows, name="log.csv"):
    path = tmp_path / name
    path.write_text("\n".join(",".join(str(v) for v in row) for row in rows) + "\n")
    return path


def _good_rows(n=20, columns=6, rate=100.0):
    return [[k / rate] + [0.01 * k + j for j in range(columns)] for k in range(n)]


@pytest.mark.parametrize(
    "mutate, options, words",
    [
        (lambda r: r[5].__setitem__(3, "nan"), (), ["row 5 (line 6)", "column 3", "NaN"]),
        (lambda r: r[7].__setitem__(2, "abc"), (), ["row 7 (line 8)", "column 2", "'abc' is not a number"]),
        (lambda r: r[4].__setitem__(0, 0.01), (), ["row 4 (line 5)", "column 0", "does not increase"]),
        (lambda r: r[9].__setitem__(0, 0.0905), (), ["row 9 (line 10)", "not uniform"]),
        (lambda r: r[6].append(1.0), (), ["line 7 has 8 columns, expected 7"]),
        (lambda r: r[8].pop(), (), ["row 8 (line 9)", "the row has 6 columns, expected 7"]),
        (lambda r: [row.pop() for row in r], (), ["5 numeric column(s)", "expected 6"]),
        (lambda r: None, ("--columns", "1,2,3,4,5"), ["5 columns given", "expected 6"]),
        (lambda r: None, ("--columns", "1,2,3,4,5,9"), ["column index 9 is out of range"]),
        (lambda r: None, ("--columns", "J1,2,3,4,5,6"), ["no column 'J1'"]),
    ],
    ids=["nan", "text", "time-back", "time-jitter", "extra-field", "missing-field", "five-columns", "five-given",
         "index-range", "unknown-name"],
)
def test_bad_rows_name_the_row_and_column(tmp_path, mutate, options, words):
    rows = _good_rows()
    mutate(rows)
    log = _headerless(tmp_path, rows)
    torques = _headerless(tmp_path, _good_rows(), "torques.csv")
    result = invoke("import", "--robot", RX90B, "--positions", log, "--torques", torques, "--time-column", "0", *options,
                    "--out", tmp_path / "out")
    assert result.exit_code == 2, result.output
    message = result.stderr.strip()
    assert message.startswith("error: ") and "\n" not in message and "Traceback" not in result.output
    for word in words:
        assert word in message, message
    assert not (tmp_path / "out" / "log.parquet").exists()


def test_other_bad_inputs(tmp_path):
    log = _headerless(tmp_path, _good_rows())
    short = _headerless(tmp_path, _good_rows(n=15), "short.csv")
    cases = [
        (("--torques", short), ["short.csv", "15 rows", "20", "same samples"]),
        (("--torques", log, "--currents", log), ["not both"]),
        (("--torques", log, "--columns", "velocities=1-6"), ["no --velocities file"]),
        (("--torques", log, "--side", "sideways"), ["--side", "motor or joint"]),
        (("--torques", log, "--joint-offsets", "0,0,0"), ["--joint-offsets", "6 comma-separated"]),
        (("--torques", log, "--joint-offsets", "0,0,0,0,0,10 furlongs"), ["joint 6", "unknown unit"]),
        (("--torques", log, "--sample-rate", "-5"), ["--sample-rate", "positive"]),
        ((), ["no torques"]),
        (("--torques", log), ["positions and torques would both read column(s) 1, 2, 3, 4, 5, 6", "--columns positions="]),
    ]
    for options, words in cases:
        result = invoke("import", "--robot", RX90B, "--positions", log, "--time-column", "0", *options, "--out", tmp_path / "o")
        assert result.exit_code == 2, (options, result.output)
        for word in words:
            assert word in result.stderr, (options, result.stderr)
    no_time = invoke("import", "--robot", RX90B, "--positions", log, "--torques", log, "--out", tmp_path / "o")
    assert no_time.exit_code == 2 and "--time-column" in no_time.stderr and "--sample-rate" in no_time.stderr


def test_rows_longer_than_the_header(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("t,a,b,c,d,e,f\n" + "".join(f"{k / 100},1,2,3,4,5,6,7\n" for k in range(20)))
    result = invoke("import", "--robot", RX90B, "--positions", log, "--torques", log, "--out", tmp_path / "out")
    assert result.exit_code == 2 and "the header has 7 columns, the data rows 8" in result.stderr


def test_output_folder_is_checked_before_any_log_is_read(tmp_path):
    blocker = tmp_path / "out"
    blocker.write_text("a file where the folder should be")
    garbage = tmp_path / "huge.csv"
    garbage.write_bytes(b"\xff\xfe not text")
    result = invoke("import", "--robot", RX90B, "--positions", garbage, "--torques", garbage, "--sample-rate", "5000",
                    "--out", blocker)
    assert result.exit_code == 2 and "--out" in result.stderr and "not a folder" in result.stderr


def test_parquet_robot_mismatch_and_unknown_format(tmp_path, rx90b, measured):
    frame = pd.DataFrame({"t": measured.t, **{f"q{j + 1}": measured.q[:, j] for j in range(6)},
                          **{f"i{j + 1}": measured.tau[:, j] for j in range(6)}})
    table = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata({"robot": "puma560"})
    pq.write_table(table, tmp_path / "other.parquet")
    result = invoke("import", "--robot", RX90B, "--positions", tmp_path / "other.parquet", "--out", tmp_path / "o")
    assert result.exit_code == 2 and "puma560" in result.stderr and "rx90b" in result.stderr
    (tmp_path / "log.xlsx").write_text("x")
    result = invoke("import", "--robot", RX90B, "--positions", tmp_path / "log.xlsx", "--sample-rate", "250", "--out", tmp_path / "o")
    assert result.exit_code == 2 and "unknown log format" in result.stderr


# --------------------------------------------------------------------------------------------
# the option parsers (property-based)
# --------------------------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z_][A-Za-z0-9_ .]{0,8}[A-Za-z0-9_]", fullmatch=True).filter(lambda s: "-" not in s)
items = st.lists(st.one_of(st.integers(0, 400), names), min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(items=items, signal=st.sampled_from([None, "positions", "torques", "currents", "velocities"]))
def test_column_lists_round_trip(items, signal):
    text = ",".join(str(i) for i in items)
    spec = text if signal is None else f"{signal}={text}"
    assert parse_columns([spec]) == {signal: items}


@settings(max_examples=100, deadline=None)
@given(start=st.integers(0, 50), length=st.integers(0, 10))
def test_column_ranges_expand_inclusively(start, length):
    assert parse_column_list(f"{start}-{start + length}") == list(range(start, start + length + 1))


units = st.sampled_from([("", 1.0), ("rad", 1.0), (" rad", 1.0), ("deg", math.pi / 180), (" deg", math.pi / 180)])


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=6, max_size=6), unit=st.lists(units, min_size=6, max_size=6))
def test_joint_offsets_with_units(values, unit):
    text = ",".join(f"{v!r}{u}" for v, (u, _) in zip(values, unit))
    expected = np.array([v * f for v, (_, f) in zip(values, unit)])
    assert np.allclose(parse_joint_offsets(text), expected, rtol=1e-15, atol=0.0)


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=40))
def test_parsers_fail_only_with_a_one_line_error(text):
    for parse in (parse_joint_offsets, parse_column_list, lambda s: parse_columns([s])):
        try:
            parse(text)
        except Rx90Error as exc:
            assert "\n" not in exc.one_line()


# --------------------------------------------------------------------------------------------
# the README's worked example, run as written
# --------------------------------------------------------------------------------------------


def _readme_commands():
    text = (ROOT / "docs" / "logs.md").read_text(encoding="utf-8")
    section = text.split("## Bringing your own robot's logs", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```console\n(.*?)```", section, re.S)
    assert block, "the README section has no console block"
    return [shlex.split(line) for line in block.group(1).splitlines() if line.strip()]


def _options(args):
    return {args[k]: args[k + 1] for k in range(len(args) - 1) if args[k].startswith("--") and not args[k + 1].startswith("--")}


@pytest.mark.slow
def test_readme_worked_example_runs_as_written(tmp_path, monkeypatch, rx90b):
    commands = _readme_commands()
    assert [c[:2] for c in commands][:2] == [["rx90", "config"], ["rx90", "import"]]
    options = _options(commands[1])
    rate, offsets = parse_sample_rate(options["--sample-rate"]), parse_joint_offsets(options["--joint-offsets"])
    assert options["--side"] == "motor" and "--currents" in options
    source = excitation_measurement(tmp_path / "source.parquet", rx90b, repeats=1, periods=1, rate=rate)
    m = load_measurement(source, rx90b)
    (tmp_path / Path(options["--positions"]).parent).mkdir(parents=True, exist_ok=True)
    phi = (m.q - offsets) @ rx90b.gear_matrix.T  # the controller's zero differs by the offsets
    pd.DataFrame(phi, columns=JOINT_COLUMNS).to_csv(tmp_path / options["--positions"], index=False)
    pd.DataFrame(rx90b.current_from_motor_torque(m.tau), columns=JOINT_COLUMNS).to_csv(tmp_path / options["--currents"], index=False)
    (tmp_path / "configs").symlink_to(ROOT / "configs", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    for command in commands:
        result = runner.invoke(app, command[1:])
        assert result.exit_code == 0, (command, result.output)
    imported = load_measurement(Path(options["--out"]) / f"{options['--experiment']}.parquet", rx90b)
    assert np.abs(imported.q - m.q).max() <= 1e-12 and np.abs(imported.tau - m.tau).max() <= 1e-12
    assert imported.sample_rate_hz == pytest.approx(rate)
