"""rx90 import of logs as real controllers write them: the KUKA KR 300 .mat runs, MATLAB v7.3,
ROS 2 JointState bags, jittered time stamps, and their bad inputs (one line, exit status 2)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from typer.testing import CliRunner

from rx90.artefacts import read_provenance
from rx90.cli import app
from rx90.pipeline.measurements import load_measurement

from conftest import ROOT, RX90B

runner = CliRunner()
QS_DEG = np.array([0.0, -90.0, 90.0, 0.0, 0.0, 0.0])  # the KR 300 authors' controller zero -> DH zero


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(result) -> str:
    assert result.exit_code == 2, result.output
    message = result.stderr.strip()
    assert message.startswith("error: ") and "\n" not in message and "Traceback" not in result.output, result.output
    return message


@pytest.fixture(scope="module")
def kr300_dir() -> Path:
    """The KR 300 logs: the project's data/kuka_kr300/ if it is there, else the shared copy beside the repo."""
    for folder in (ROOT / "data" / "kuka_kr300", ROOT.parent / "shared" / "data" / "kuka_kr300"):
        if (folder / "run_A.mat").is_file():
            return folder
    pytest.skip("no KUKA KR 300 logs (data/kuka_kr300/ or ../shared/data/kuka_kr300/)")


def _read_mat(path: Path):
    return scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)


@pytest.fixture(scope="module")
def kr300_robot(tmp_path_factory, kr300_dir) -> Path:
    """A robot config with the KR 300's gear ratios (the .mat's para.u, no wrist coupling): the
    import converts motor torques with it, and the KR 300's drive limits (the import checks the torques
    against max_joint_torque). The arm itself is the RX90B's (kinematics do not enter the import)."""
    u = _read_mat(kr300_dir / "run_A.mat")["para"].u
    text = RX90B.read_text(encoding="utf-8").replace("name: rx90b", "name: kr300-import-test", 1)
    text = re.sub(r"gear_ratio: \[[^\]]*\]", "gear_ratio: [" + ", ".join(repr(float(v)) for v in u) + "]", text, count=1)
    text = re.sub(r"\n  n56: [0-9.eE+-]+", "\n  n56: 0.0", text, count=1)
    kr300_torque = re.search(r"max_joint_torque: \[[^\]]*\]", (RX90B.parent / "kr300.yaml").read_text(encoding="utf-8")).group(0)
    text = re.sub(r"max_joint_torque: \[[^\]]*\]", kr300_torque, text, count=1)
    path = tmp_path_factory.mktemp("kr300") / "kr300.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def _kr300_options(mat: Path):
    return ["--positions", f"{mat}:rec.act_pos_mot_deg", "--torques", f"{mat}:rec.act_torque_abs_nm", "--torque-side", "motor",
            "--velocities", f"{mat}:rec.act_vel_mot_deg_per_s", "--velocity-unit", "deg/s",
            "--link-positions", f"{mat}:rec.act_pos_se_deg", "--link-joints", "1,2,3",
            "--references", f"{mat}:rec.ref_pos_deg", "--position-errors", f"{mat}:rec.error_pos_deg",
            "--time", f"{mat}:rec.time_cont", "--position-unit", "deg", "--joint-offset", "0,-90,90,0,0,0"]


@pytest.mark.parametrize("run", ["run_A", "run_B"])
def test_kr300_runs_import_as_their_mat_fields(tmp_path, kr300_dir, kr300_robot, run):
    mat = kr300_dir / f"{run}.mat"
    result = invoke("import", "--robot", kr300_robot, *_kr300_options(mat), "--out", tmp_path, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["experiment"] == run and summary["link_joints"] == [1, 2, 3] and summary["resampled"] is None

    data = _read_mat(mat)
    rec, u = data["rec"], data["para"].u
    deg = np.pi / 180.0
    expected = {"t": rec.time_cont}
    expected.update({f"q{j + 1}": (rec.act_pos_mot_deg[j] + QS_DEG[j]) * deg for j in range(6)})
    expected.update({f"tau{j + 1}": rec.act_torque_abs_nm[j] * u[j] for j in range(6)})  # joint side = motor side × gear ratio
    expected.update({f"qd{j + 1}": rec.act_vel_mot_deg_per_s[j] * deg for j in range(6)})
    expected.update({f"q_link{j + 1}": (rec.act_pos_se_deg[j] + QS_DEG[j]) * deg for j in range(3)})
    expected.update({f"qr{j + 1}": (rec.ref_pos_deg[j] + QS_DEG[j]) * deg for j in range(6)})
    expected.update({f"e{j + 1}": rec.error_pos_deg[j] * deg for j in range(6)})
    frame = pd.read_parquet(tmp_path / f"{run}.parquet")
    assert not any(f"q_link{j}" in frame.columns for j in (4, 5, 6))  # those rows of act_pos_se_deg are no measurement
    assert set(frame.columns) == set(expected)
    for column, values in expected.items():
        assert np.abs(frame[column].to_numpy() - values).max() <= 1e-12 * max(1.0, np.abs(values).max()), column

    m = load_measurement(tmp_path / f"{run}.parquet")
    assert m.sample_rate_hz == pytest.approx(250.0, rel=1e-6) and m.meta["link_joints"] == [1, 2, 3]
    provenance = read_provenance(tmp_path / f"{run}.parquet")
    assert list(provenance.inputs) == [str(mat)] and provenance.extra["import"]["torque_side"] == "motor"
    assert "resampled" not in provenance.extra  # a uniform log passes unchanged
    again = invoke("import", "--robot", kr300_robot, *_kr300_options(mat), "--out", tmp_path, "--json")
    assert again.exit_code == 0 and json.loads(again.stdout)["skipped"] is True  # make-style: same inputs, same arguments


def _write_mat(path: Path, **fields) -> Path:
    scipy.io.savemat(path, {"rec": fields})
    return path


def _logged(n=200, rate=100.0):
    """A small log: time [s], positions [deg] 6 × n, torques [N·m] 6 × n (MATLAB's joints-as-rows layout),
    within the RX90B's limits."""
    t = np.arange(n) / rate
    joints = np.arange(1, 7)[:, None]
    return t, 10.0 * joints * np.sin(t[None, :] + joints), 0.5 * joints + t[None, :]


def test_mat_joints_as_columns_and_v73_read_like_rows(tmp_path, rx90b):
    t, q_deg, tau = _logged()
    rows = _write_mat(tmp_path / "rows.mat", time=t, q=q_deg, tau=tau)
    columns = _write_mat(tmp_path / "columns.mat", time=t, q=q_deg.T, tau=tau.T)
    import h5py

    v73 = tmp_path / "v73.mat"  # MATLAB v7.3: HDF5 behind a 512-byte header, arrays stored transposed
    with h5py.File(v73, "w", userblock_size=512) as handle:
        group = handle.create_group("rec")
        for key, values in (("time", t[:, None]), ("q", q_deg.T), ("tau", tau.T)):
            group.create_dataset(key, data=values).attrs["MATLAB_class"] = np.bytes_("double")
    with open(v73, "r+b") as handle:
        handle.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 .")
    frames = []
    for mat in (rows, columns, v73):
        result = invoke("import", "--robot", RX90B, "--positions", f"{mat}:rec.q", "--torques", f"{mat}:rec.tau",
                        "--time", f"{mat}:rec.time", "--position-unit", "deg", "--out", tmp_path / mat.stem)
        assert result.exit_code == 0, (mat, result.output)
        frames.append(pd.read_parquet(tmp_path / mat.stem / f"{mat.stem}.parquet"))
    for frame in frames:
        assert np.abs(frame[[f"q{j}" for j in range(1, 7)]].to_numpy() - np.deg2rad(q_deg.T)).max() <= 1e-12
        assert np.array_equal(frame[[f"tau{j}" for j in range(1, 7)]].to_numpy(), tau.T)
        assert np.array_equal(frame["t"].to_numpy(), t)
    # without a time vector the joints axis is the one with six entries
    result = invoke("import", "--robot", RX90B, "--positions", f"{columns}:rec.q", "--torques", f"{rows}:rec.tau",
                    "--sample-rate", "100", "--position-unit", "deg", "--out", tmp_path / "rate")
    assert result.exit_code == 0, result.output
    assert np.array_equal(pd.read_parquet(tmp_path / "rate" / "columns.parquet")["t"].to_numpy(), t)


def test_mat_bad_inputs_are_one_line(tmp_path):
    t, q_deg, tau = _logged()
    bad_t = t.copy()
    bad_t[50] = bad_t[49]
    nan_q = q_deg.copy()
    nan_q[2, 17] = np.nan
    mat = _write_mat(tmp_path / "log.mat", time=t, q=q_deg, tau=tau, five=q_deg[:5], square=np.zeros((6, 6)),
                     t6=np.arange(6) / 100.0, nan_q=nan_q, bad_t=bad_t, sub={"x": q_deg}, text="hello")
    base = ["--torques", f"{mat}:rec.tau", "--position-unit", "deg"]
    cases = [
        ([f"{mat}:rec.act_pos", "--time", f"{mat}:rec.time"],
         ["log.mat", "rec.act_pos", "no field 'act_pos' in rec; it has time, q, tau, five, square"]),
        ([f"{mat}:recc.q", "--time", f"{mat}:rec.time"], ["no field 'recc' in the file; the file has rec"]),
        ([f"{mat}:rec.five", "--time", f"{mat}:rec.time"], ["rec.five", "has shape 5 × 200", "5 joints (the time vector rec.time has 200 samples), expected 6"]),
        ([f"{mat}:rec.q", "--time", f"{mat}:rec.t6"], ["rec.q", "has shape 6 × 200", "200 joints (the time vector", "has 6 samples)"]),
        ([f"{mat}:rec.square", "--sample-rate", "100"], ["rec.square", "6 × 6", "either axis could be the joints"]),
        ([f"{mat}:rec.nan_q", "--time", f"{mat}:rec.time"], ["column rec.nan_q[3]", "sample 17", "NaN"]),
        ([f"{mat}:rec.q", "--time", f"{mat}:rec.bad_t"], ["column rec.bad_t", "sample 50", "does not increase"]),
        ([f"{mat}:rec.sub", "--time", f"{mat}:rec.time"], ["rec.sub", "is a struct (fields x)"]),
        ([f"{mat}:rec.text", "--time", f"{mat}:rec.time"], ["rec.text", "holds text, expected numbers"]),
        ([str(mat), "--time", f"{mat}:rec.time"], ["needs the field to read", "FILE.mat:STRUCT.FIELD", "its variables: rec"]),
        ([str(tmp_path / "absent.mat"), "--sample-rate", "100"], ["absent.mat", "file not found"]),
        ([f"{tmp_path / 'missing.mat'}:rec.q", "--sample-rate", "100"], ["missing.mat", "file not found"]),
    ]
    for positions, words in cases:
        message = one_line_error(invoke("import", "--robot", RX90B, "--positions", *positions, *base, "--out", tmp_path / "o"))
        for word in words:
            assert word in message, (positions, message)
    square_time = _write_mat(tmp_path / "square.mat", time=np.arange(6) / 100.0, q=np.zeros((6, 6)))
    message = one_line_error(invoke("import", "--robot", RX90B, "--positions", f"{square_time}:rec.q", "--torques",
                                    f"{square_time}:rec.q", "--time", f"{square_time}:rec.time", "--out", tmp_path / "o"))
    assert "joints and samples cannot be told apart" in message
    (tmp_path / "garbage.mat").write_bytes(b"\x00not a mat file at all" * 10)
    message = one_line_error(invoke("import", "--robot", RX90B, "--positions", f"{tmp_path / 'garbage.mat'}:rec.q",
                                    "--sample-rate", "100", *base, "--out", tmp_path / "o"))
    assert "not a readable MATLAB file" in message
    assert not (tmp_path / "o" / "log.parquet").exists()


def test_link_side_subset_from_a_csv_and_option_errors(tmp_path, rx90b):
    t, q_deg, tau = _logged()
    frame = {"time": t, **{f"pos{j + 1}": q_deg[j] for j in range(6)}, **{f"trq{j + 1}": tau[j] for j in range(6)},
             "se2": q_deg[1] + 0.01, "se3": q_deg[2] - 0.01, "se5": q_deg[4] + 0.02}
    log = tmp_path / "log.csv"
    pd.DataFrame(frame).to_csv(log, index=False)
    common = ["--robot", RX90B, "--positions", log, "--torques", log, "--time-column", "time", "--position-unit", "deg",
              "--columns", "positions=1-6", "--columns", "torques=7-12"]
    result = invoke("import", *common, "--link-positions", log, "--link-joints", "5,2,3", "--columns",
                    "link-positions=se2,se3,se5", "--joint-offsets", "0,-90,90,0,10,0", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    m = load_measurement(tmp_path / "out" / "log.parquet")
    assert m.meta["link_joints"] == [2, 3, 5] and not m.has(["q_link1"]) and not m.has(["q_link4"])
    link = m.read(["q_link2", "q_link3", "q_link5"])
    assert np.abs(link - np.deg2rad(np.column_stack([frame["se2"] - 90, frame["se3"] + 90, frame["se5"] + 10]))).max() <= 1e-12
    cases = [
        (["--link-joints", "1,2"], ["--link-joints", "--link-positions, which is not given"]),
        (["--link-positions", log, "--link-joints", "1,7"], ["--link-joints", "'7'"]),
        (["--link-positions", log, "--link-joints", "2,3", "--columns", "link-positions=se2"],
         ["link-positions: 1 columns given", "expected 6 (one per joint) or 2"]),
        (["--position-unit", "mm"], ["--position-unit", "length"]),
        (["--velocity-unit", "deg"], ["--velocity-unit", "angle"]),
        (["--torque-side", "left"], ["--torque-side", "motor or joint"]),
        (["--resample", "spline"], ["--resample", "none, linear, cubic"]),
        (["--max-gap", "0.5"], ["--max-gap", ">= 1"]),
        (["--joint-names", "a,b,c,d,e,f"], ["--joint-names", "no --rosbag"]),
        (["--time", f"{log}"], ["not both"]),
    ]
    for options, words in cases:
        message = one_line_error(invoke("import", *common, *options, "--out", tmp_path / "o"))
        for word in words:
            assert word in message, (options, message)


# --------------------------------------------------------------------------------------------
# jittered time stamps
# --------------------------------------------------------------------------------------------


def _polynomial_log(t, degree=3):
    """Per joint a polynomial in t [s] of ``degree`` 3 (a not-a-knot cubic spline reproduces it exactly)
    or 1 (so does linear interpolation): q [rad], tau [N·m]."""
    joints = np.arange(1, 7)
    q = 0.1 * joints + 0.02 * joints * t[:, None]
    if degree == 3:
        q = q + 0.003 * t[:, None] ** 2 - 0.001 * joints * t[:, None] ** 3
    tau = 1.0 * joints - 0.2 * t[:, None]  # within the RX90B's max_joint_torque
    return q, tau


def _jittered_times(n, seed=1, gap_at=None, gap_s=0.045):
    steps = np.random.default_rng(seed).uniform(0.008, 0.013, n - 1)  # a ROS driver's 8-13 ms for a nominal 10 ms
    if gap_at is not None:
        steps[gap_at] = gap_s
    return np.concatenate([[0.5], 0.5 + np.cumsum(steps)])


def _csv(path, t, q, tau):
    frame = {"t": t, **{f"q{j + 1}": q[:, j] for j in range(6)}, **{f"tau{j + 1}": tau[:, j] for j in range(6)}}
    pd.DataFrame(frame).to_csv(path, index=False)
    return path


@pytest.mark.parametrize("method", ["linear", "cubic"])
def test_jittered_csv_is_resampled_onto_a_uniform_grid(tmp_path, rx90b, method):
    t = _jittered_times(400)
    degree = 1 if method == "linear" else 3
    q, tau = _polynomial_log(t, degree)
    log = _csv(tmp_path / "jitter.csv", t, q, tau)
    refused = one_line_error(invoke("import", "--robot", RX90B, "--positions", log, "--out", tmp_path / "o"))
    assert "not uniform" in refused and "--resample linear or cubic" in refused
    result = invoke("import", "--robot", RX90B, "--positions", log, "--resample", method, "--out", tmp_path / "out", "--json")
    assert result.exit_code == 0, result.output
    m = load_measurement(tmp_path / "out" / "jitter.parquet", rx90b)
    steps = np.diff(t)
    step = float(np.median(steps))
    assert m.sample_rate_hz == pytest.approx(1.0 / step, rel=1e-12)
    assert np.abs(np.diff(m.t) - step).max() <= 1e-12 and m.t[0] == t[0] and m.t[-1] <= t[-1]
    assert len(m.t) == int(np.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    q_grid, tau_grid = _polynomial_log(m.t, degree)
    assert np.abs(m.q - q_grid).max() <= 1e-12 and np.abs(m.tau - tau_grid).max() <= 1e-10
    resampled = m.meta["resampled"]
    assert resampled["method"] == method and resampled["step_ms"] == pytest.approx(step * 1e3, rel=1e-12)
    assert resampled["from_steps_ms"] == pytest.approx({"min": steps.min() * 1e3, "median": step * 1e3, "max": steps.max() * 1e3})
    assert json.loads(result.stdout)["resampled"]["samples_in"] == 400


def test_a_gap_is_refused_naming_its_time_and_a_uniform_log_passes_unchanged(tmp_path, rx90b):
    t = _jittered_times(300, gap_at=120)
    q, tau = _polynomial_log(t)
    log = _csv(tmp_path / "gap.csv", t, q, tau)
    message = one_line_error(invoke("import", "--robot", RX90B, "--positions", log, "--resample", "linear", "--out", tmp_path / "o"))
    assert "gap.csv" in message and "row 121 (line 123)" in message and f"t = {t[120]:.9g} s" in message
    assert "more than --max-gap 3" in message
    accepted = invoke("import", "--robot", RX90B, "--positions", log, "--resample", "linear", "--max-gap", "6",
                      "--out", tmp_path / "wide")
    assert accepted.exit_code == 0, accepted.output
    uniform_t = 0.5 + np.arange(300) / 100.0
    q, tau = _polynomial_log(uniform_t)
    uniform = _csv(tmp_path / "uniform.csv", uniform_t, q, tau)
    result = invoke("import", "--robot", RX90B, "--positions", uniform, "--resample", "cubic", "--out", tmp_path / "u")
    assert result.exit_code == 0, result.output
    m = load_measurement(tmp_path / "u" / "uniform.parquet", rx90b)
    assert "resampled" not in m.meta and np.array_equal(m.t, pd.read_csv(uniform)["t"].to_numpy())
    assert np.array_equal(m.q, pd.read_csv(uniform)[[f"q{j}" for j in range(1, 7)]].to_numpy())


# --------------------------------------------------------------------------------------------
# ROS 2 bags
# --------------------------------------------------------------------------------------------


def _write_bag(folder: Path, t, q, qd, effort, names, *, shuffle_seed=3, topic="/joint_states", with_velocity=True):
    """A rosbag2 (SQLite) of JointState messages at times t [s] (header.stamp), each message's names in its own order."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    JointState = store.types["sensor_msgs/msg/JointState"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(shuffle_seed)
    origin = 1_700_000_000_000_000_000
    with Writer(folder, version=8) as writer:
        connection = writer.add_connection(topic, JointState.__msgtype__, typestore=store)
        for k in range(t.size):
            order = rng.permutation(len(names))
            ns = origin + int(round(t[k] * 1e9))
            msg = JointState(header=Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base"),
                             name=[names[i] for i in order], position=q[k, order],
                             velocity=qd[k, order] if with_velocity else np.zeros(0), effort=effort[k, order])
            writer.write(connection, ns + 250_000, store.serialize_cdr(msg, JointState.__msgtype__))
    return folder


def test_ros2_bag_with_jitter_and_names_out_of_order_imports(tmp_path, rx90b):
    t = np.round((_jittered_times(300, seed=7) - 0.5) * 1e9) * 1e-9  # whole nanoseconds, as header.stamp holds them
    joints = np.arange(1, 7)
    q = 0.1 * joints + 0.05 * joints * t[:, None]  # straight lines: linear resampling is exact
    qd = np.broadcast_to(0.05 * joints, q.shape).copy()
    effort = 3.0 * joints - 1.5 * t[:, None]
    names = [f"joint_a{j}" for j in (3, 1, 6, 2, 5, 4)]  # the natural order comes from the trailing numbers
    by_joint = [f"joint_a{j}" for j in range(1, 7)]
    q_bag, qd_bag, effort_bag = (v[:, [j - 1 for j in (3, 1, 6, 2, 5, 4)]] for v in (q, qd, effort))
    bag = _write_bag(tmp_path / "bag", t, q_bag, qd_bag, effort_bag, names)
    refused = one_line_error(invoke("import", "--robot", RX90B, "--rosbag", bag, "--out", tmp_path / "o"))
    assert "message" in refused and "--resample" in refused
    result = invoke("import", "--robot", RX90B, "--rosbag", bag, "--topic", "/joint_states", "--resample", "linear",
                    "--out", tmp_path / "out", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["experiment"] == "bag"
    m = load_measurement(tmp_path / "out" / "bag.parquet", rx90b)
    step = float(np.median(np.diff(t)))
    assert np.abs(np.diff(m.t) - step).max() <= 1e-12 and m.t[0] == 0.0
    assert np.abs(m.q - (0.1 * joints + 0.05 * joints * m.t[:, None])).max() <= 1e-12
    assert np.abs(m.qd - 0.05 * joints).max() <= 1e-12
    assert np.abs(m.tau - (3.0 * joints - 1.5 * m.t[:, None])).max() <= 1e-12
    notes = m.meta["import"]["source_notes"]
    assert notes["joint_names"] == by_joint and notes["time"] == "header.stamp" and notes["time_origin_ns"] == 1_700_000_000_000_000_000
    provenance = read_provenance(tmp_path / "out" / "bag.parquet")
    assert {Path(p).name for p in provenance.inputs} == {"bag.db3", "metadata.yaml"}

    # names that do not end in 1..6: by --joint-names, joint 1 first
    arm = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
    custom = _write_bag(tmp_path / "custom", t, q, qd, effort, arm, with_velocity=False)
    message = one_line_error(invoke("import", "--robot", RX90B, "--rosbag", custom, "--resample", "linear", "--out", tmp_path / "o"))
    assert "cannot tell joints 1..6" in message and "--joint-names" in message and "message 0" in message
    result = invoke("import", "--robot", RX90B, "--rosbag", custom, "--joint-names", ",".join(arm), "--resample", "linear",
                    "--out", tmp_path / "custom_out")
    assert result.exit_code == 0, result.output
    m = load_measurement(tmp_path / "custom_out" / "custom.parquet", rx90b)
    assert m.qd is None and np.abs(m.q - (0.1 * joints + 0.05 * joints * m.t[:, None])).max() <= 1e-12
    cases = [
        (["--rosbag", custom, "--joint-names", "shoulder_pan,shoulder_lift,elbow,wrist_1,wrist_2,tool0"],
         ["no joint 'tool0'", "the messages name"]),
        (["--rosbag", custom, "--topic", "/joint_state"], ["no topic '/joint_state'", "/joint_states (sensor_msgs/msg/JointState)"]),
        (["--rosbag", tmp_path / "nothing"], ["nothing", "not found"]),
        (["--rosbag", tmp_path / "out"], ["not a readable ROS 2 bag"]),
        (["--rosbag", custom, "--positions", tmp_path / "x.csv"], ["not both"]),
        ([], ["no positions", "--rosbag"]),
    ]
    for options, words in cases:
        message = one_line_error(invoke("import", "--robot", RX90B, *options, "--resample", "linear", "--out", tmp_path / "o"))
        for word in words:
            assert word in str(message), (options, message)


def test_ros2_bag_topic_type_and_a_message_missing_a_joint_are_refused(tmp_path):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    JointState, String = store.types["sensor_msgs/msg/JointState"], store.types["std_msgs/msg/String"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    names = [f"j{j}" for j in range(1, 7)]
    with Writer(tmp_path / "bag", version=8) as writer:
        joints = writer.add_connection("/joint_states", JointState.__msgtype__, typestore=store)
        chatter = writer.add_connection("/chatter", String.__msgtype__, typestore=store)
        for k in range(5):
            ns = 10_000_000 * (k + 1)
            present = names if k != 3 else names[:5]  # message 3 lost joint 6
            msg = JointState(header=Header(stamp=Time(sec=0, nanosec=ns), frame_id=""), name=present,
                             position=np.zeros(len(present)), velocity=np.zeros(0), effort=np.ones(len(present)))
            writer.write(joints, ns, store.serialize_cdr(msg, JointState.__msgtype__))
            writer.write(chatter, ns, store.serialize_cdr(String(data="hi"), String.__msgtype__))
    message = one_line_error(invoke("import", "--robot", RX90B, "--rosbag", tmp_path / "bag", "--topic", "/chatter",
                                    "--out", tmp_path / "o"))
    assert "topic /chatter carries std_msgs/msg/String, expected sensor_msgs/msg/JointState" in message
    message = one_line_error(invoke("import", "--robot", RX90B, "--rosbag", tmp_path / "bag", "--out", tmp_path / "o"))
    assert "topic /joint_states, message 3" in message and "cannot tell joints 1..6 from the names j1, j2, j3, j4, j5" in message
    message = one_line_error(invoke("import", "--robot", RX90B, "--rosbag", tmp_path / "bag", "--joint-names", ",".join(names),
                                    "--out", tmp_path / "o"))
    assert "message 3: no joint 'j6'" in message
