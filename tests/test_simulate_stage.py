"""Stage rx90 simulate: seam -> checks -> closed loop -> path error in the seam frame, events, sweeps."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rx90.artefacts import load_table
from rx90.cli import app
from rx90.pipeline.simulate import run_simulate

from conftest import ROOT, RX90B

SEAMS = ROOT / "configs" / "seams"
runner = CliRunner()


def _short_line(tmp_path, **changes):
    data = yaml.safe_load((SEAMS / "line.yaml").read_text())
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    data.update(changes)
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def line_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sim")
    seam = _short_line(tmp)
    return tmp, seam, run_simulate(seam_path_file=seam, robot_path=RX90B, out=tmp / "out", speeds_mm_s=[100, 400])


def test_path_error_grows_with_speed_and_is_reported(line_sweep):
    tmp, _, result = line_sweep
    slow, fast = (run.summary for run in result.runs)
    assert slow["within_tolerance"] and slow["max_abs_error_y_mm"] < 0.1
    assert fast["max_abs_error_y_mm"] > slow["max_abs_error_y_mm"]
    table, prov = load_table(result.runs[0].path, "simulation/1")
    assert {"t", "distance", "error_y", "error_z", "joint_error1", "tau6"} <= set(table.columns)
    assert prov.extra["summary"]["seam"] == "line"
    assert table["distance"].iloc[-1] == pytest.approx(0.3, abs=1e-6)
    assert (tmp / "out" / "line_sweep.parquet").exists()
    assert {p.name for p in result.figures} >= {"line_path_error.png", "line_joints.png", "line_torques.png"}


def test_out_of_tolerance_stretches_match_the_error(line_sweep):
    _, _, result = line_sweep
    run = result.runs[1]
    error = np.maximum(np.abs(run.table["error_y"]), np.abs(run.table["error_z"])).to_numpy()
    outside = error > 1e-4
    total = sum(to - fr for fr, to in run.summary["out_of_tolerance"])
    assert (total > 0) == bool(outside.any())
    assert run.summary["length_out_of_tolerance_mm"] == pytest.approx(total)


def test_unreachable_seam_fails_before_simulating(tmp_path):
    seam = _short_line(tmp_path, name="far", workpiece={"xyz": [1.4, -0.15, 0.3], "rpy": [0, 0, 0]})
    result = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert "far.yaml" in result.stderr and "not reachable" in result.stderr
    assert not (tmp_path / "o").exists()


def test_joint_limit_names_point_and_joint(tmp_path):
    data = yaml.safe_load((SEAMS / "line.yaml").read_text())
    data["name"] = "long"
    data["points"][1] = ["-900 mm", "400 mm", "0 mm"]  # swings joint 1 past -160 deg behind the robot
    data["workpiece"]["xyz"] = [0.3, -0.5, 0.3]
    path = tmp_path / "long.yaml"
    path.write_text(yaml.safe_dump(data))
    result = runner.invoke(app, ["simulate", "--seam", str(path), "--robot", str(RX90B), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert "long.yaml" in result.stderr and "seam point at" in result.stderr and "joint 1" in result.stderr, result.stderr


def test_cli_json_single_run(tmp_path):
    seam = _short_line(tmp_path)
    result = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "o"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    for key in ("max_abs_error_y_mm", "max_abs_error_z_mm", "length_out_of_tolerance_mm", "out_of_tolerance", "emergency_stop"):
        assert key in summary
    again = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "o")])
    assert "up to date" in again.stdout


def test_cli_ltv_with_check_and_stale_file(tmp_path):
    seam = _short_line(tmp_path)
    pre = runner.invoke(app, ["preprocess", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "ltv")])
    assert pre.exit_code == 0, pre.output
    ltv_file = tmp_path / "ltv" / "line.ltv.h5"
    result = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--method", "ltv", "--ltv", str(ltv_file),
                                 "--check", "--out", str(tmp_path / "o"), "--json"])
    assert result.exit_code == 0, result.output
    check = json.loads(result.stdout)["check"]
    assert check["path_error_difference_max_um"] < 10 and check["path_error_difference_median_um"] < 2
    # the LTV file belongs to the 100 mm/s nominal trajectory: another speed is refused as stale
    faster = _short_line(tmp_path, speed="150 mm/s")
    stale = runner.invoke(app, ["simulate", "--seam", str(faster), "--robot", str(RX90B), "--method", "ltv", "--ltv", str(ltv_file),
                                "--out", str(tmp_path / "o2")])
    assert stale.exit_code == 2 and "stale" in stale.stderr, stale.output


def test_compare_with_a_measured_seam_run(tmp_path):
    from rx90.pipeline.measure import run_measure_seam

    seam = _short_line(tmp_path)
    measured = run_measure_seam(robot=RX90B, seam=seam, out=tmp_path / "m", seed=5).measurement_path
    result = run_simulate(seam_path_file=seam, robot_path=RX90B, out=tmp_path / "o", compare=measured)
    comparison = result.summary["comparison"]
    assert len(comparison["max_abs_difference_mm"]) == 2
    # the prior model is not the truth plant, but both stay well inside a tenth of a millimetre
    assert max(comparison["max_abs_difference_mm"]) < 0.1
    assert (tmp_path / "o" / "line_predicted_vs_measured.png").exists()
