"""Time windows through the CLI alone (issue #16): identify on two windows of one imported
controller log, validate on a third, raw and filtered figures in the JSON.

The log: point-to-point moves with standstills at 1 kHz (the motion of ``tests/synthetic.py``),
its inverse dynamics on a robot whose laser head is 10 % lighter than the config's prior, 0.5 %
noise, written as a CSV controller log (joint side, header ``Joint_1..Joint_6``, no time column)
and brought in with ``rx90 import``.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from rx90.cli import app
from rx90.model.arm.robot import load_robot
from rx90.options import window as parse_window
from rx90.errors import Rx90Error

from conftest import RX90B, cad_head_prior
from synthetic import point_to_point_motion

runner = CliRunner()
RATE_HZ = 1000.0


@pytest.fixture(scope="module")
def imported_log(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("windows")
    data = cad_head_prior(yaml.safe_load(RX90B.read_text()))  # the CAD prior; the robot's head weighs 4.12 kg
    cad = tmp / "rx90b_cad.yaml"
    cad.write_text(yaml.safe_dump(data))
    robot = load_robot(RX90B)
    _, q, qd, qdd = point_to_point_motion(robot, rate_hz=RATE_HZ, moves=18, seed=4)
    tau = robot.inverse_dynamics(q, qd, qdd)
    tau += 0.005 * robot.max_joint_torque * np.random.default_rng(9).standard_normal(tau.shape)
    names = [f"Joint_{j}" for j in range(1, 7)]
    pd.DataFrame(q, columns=names).to_csv(tmp / "positions.csv", index=False)
    pd.DataFrame(tau, columns=names).to_csv(tmp / "torques.csv", index=False)
    result = runner.invoke(app, ["import", "--robot", str(cad), "--positions", str(tmp / "positions.csv"),
                                 "--torques", str(tmp / "torques.csv"), "--sample-rate", "1 kHz", "--experiment", "log",
                                 "--out", str(tmp / "import")])
    assert result.exit_code == 0, result.output
    return tmp, cad, tmp / "import" / "log.parquet", q.shape[0] / RATE_HZ


@pytest.mark.slow
def test_identify_on_two_windows_validate_on_a_third(imported_log):
    tmp, cad, log, duration = imported_log
    a, b = round(duration / 3, 3), round(2 * duration / 3, 3)
    result = runner.invoke(app, ["identify", "--robot", str(cad), "--data", str(log), "--window", f"0:{a}",
                                 "--window", f"{a}:{b}", "--out", str(tmp / "id"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert len(summary["filter"]) == 2 and all(not f["periodic"] for f in summary["filter"])
    assert summary["payload_mass_kg"] == pytest.approx(4.12, rel=0.03)
    result = runner.invoke(app, ["validate", "--robot", str(cad), "--params", str(tmp / "id" / "params.parquet"),
                                 "--data", str(log), "--window", f"{b}:{duration}", "--json"])
    assert result.exit_code == 0, result.output
    validation = json.loads(result.stdout)
    raw = [row["relative_rms"] for row in validation["joints"]]
    filtered = [row["relative_rms"] for row in validation["joints_filtered"]]
    print(json.dumps({"raw": raw, "filtered": filtered, "filter": validation["filter"][0]["description"]}))
    assert all(f < r for f, r in zip(filtered, raw))  # the filter takes the noise out of both sides
    assert max(filtered) < 0.05
    result = runner.invoke(app, ["validate", "--robot", str(cad), "--params", str(tmp / "id" / "params.parquet"),
                                 "--data", str(log), "--window", f"{b}:{duration}", "--lowpass", "5", "--decimate", "20",
                                 "--json"])
    assert result.exit_code == 0, result.output
    assert "5 Hz, decimated by 20" in json.loads(result.stdout)["filter"][0]["description"]


def test_bad_windows_exit_2(imported_log):
    from rx90.pipeline.measurements import records_of

    tmp, cad, log, duration = imported_log
    for window, expected in [("5", "expected START:END"), ("7:3", "0 <= START < END"), ("a:b", "expected START:END")]:
        result = runner.invoke(app, ["identify", "--robot", str(cad), "--data", str(log), "--window", window,
                                     "--out", str(tmp / "bad")])
        assert result.exit_code == 2, result.output
        assert expected in result.output and "--window" in result.output
    with pytest.raises(Rx90Error, match="holds 0 samples"):
        records_of(load_robot(cad), [log], windows=[(duration + 10, duration + 20)])
    with pytest.raises(Rx90Error, match="START < END"):
        parse_window("7:3")


@pytest.mark.slow
def test_diagnose_on_a_window(imported_log):
    tmp, cad, log, duration = imported_log
    a, b = round(duration / 3, 3), round(2 * duration / 3, 3)
    result = runner.invoke(app, ["diagnose", "--robot", str(cad), "--data", str(log), "--window", f"{a}:{b}",
                                 "--max-effects", "1", "--out", str(tmp / "diag"), "--json"])
    assert result.exit_code == 0, result.output
    sources = json.loads(result.stdout)["sources"]
    assert len(sources) == 1 and a - 1e-6 <= sources[0]["t_start"] and sources[0]["t_end"] <= b + 1e-6
    result = runner.invoke(app, ["diagnose", "--robot", str(cad), "--data", str(log), "--window",
                                 f"{duration + 1}:{duration + 2}", "--out", str(tmp / "diag2")])
    assert result.exit_code == 2 and "holds no samples" in result.output
