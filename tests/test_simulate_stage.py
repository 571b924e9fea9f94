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


# --------------------------------------------------------------------------------------------
# a model with effects appended by rx90 diagnose is simulated unchanged


def _tau(table, prefix="tau"):
    return table[[f"{prefix}{j}" for j in range(1, 7)]].to_numpy()


def test_appended_effects_change_the_simulated_torques_and_path_error(tmp_path, rx90b):
    """Coulomb friction appended on joints 1 and 2: the motors supply it, the path error changes; a plain model is unchanged."""
    from rx90.model.closed_loop import simulate
    from rx90.model.effects.terms import CoulombFriction
    from rx90.model.seam.geometry import seam_path
    from rx90.pipeline.diagnose import append_effects, load_appended_effects
    from rx90.pipeline.models import save_params
    from rx90.pipeline.simulate import joint_path, seam_path_error
    from rx90.artefacts import Provenance

    seam_file = _short_line(tmp_path)
    plain = save_params(tmp_path / "plain.parquet", rx90b, rx90b.parameters, np.full(rx90b.n_parameters, np.nan),
                        np.ones(rx90b.n_parameters, bool), Provenance.new("params/1", "test", {}, extra={"robot": rx90b.name}))
    effects = [(CoulombFriction(1), [5.0]), (CoulombFriction(2), [3.0])]
    augmented = append_effects(tmp_path / "augmented.parquet", rx90b, effects, params=plain)
    assert [t.label for t, _ in load_appended_effects(augmented, rx90b)] == [t.label for t, _ in effects]
    without = run_simulate(seam_path_file=seam_file, robot_path=RX90B, out=tmp_path / "plain", params=plain).runs[0]
    with_effects = run_simulate(seam_path_file=seam_file, robot_path=RX90B, out=tmp_path / "aug", params=augmented).runs[0]
    # a model without effects: exactly the engine's result without any extra torque
    from rx90.config import load_seam_config

    seam = load_seam_config(seam_file)
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(rx90b, seam, sp)
    bare = simulate(robot=rx90b, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, seed=0)
    rows = np.arange(0, bare.t.size, 4)
    assert np.array_equal(without.table[["error_x", "error_y", "error_z"]].to_numpy(), seam_path_error(rx90b, sp, bare, rows))
    assert "extra_tau1" not in without.table and "effects" not in without.summary
    # with effects: Coulomb levels act natively (friction block rows), no disturbance table
    assert "extra_tau1" not in with_effects.table
    assert with_effects.summary["native_friction_change"]["level_pos"] == {"1": 5.0, "2": 3.0}
    # the motors supply the extra level while the joints slide (after the integrator's transient)
    extra_motor_torque = _tau(with_effects.table) - _tau(without.table)
    qd = np.gradient(with_effects.table[["q1", "q2"]].to_numpy(), with_effects.table["t"].to_numpy(), axis=0)
    for j, level in ((0, 5.0), (1, 3.0)):
        sliding = np.abs(qd[:, j]) > 0.5 * np.abs(qd[:, j]).max()
        assert np.median(extra_motor_torque[sliding, j] * np.sign(qd[sliding, j])) == pytest.approx(level, rel=0.1)
    assert np.abs(extra_motor_torque[:, 3]).max() < 0.05
    # ... and the path error changes by micrometres (joints 1, 2 lag more where the friction steps)
    change = np.abs(with_effects.table[["error_y", "error_z"]].to_numpy() - without.table[["error_y", "error_z"]].to_numpy())
    assert change.max() > 5e-6
    assert with_effects.summary["effects"] == ["coulomb(joint=1)", "coulomb(joint=2)"]
    assert "appended effects" in with_effects.summary["model"]


def test_ltv_takes_the_appended_effects_as_an_input(tmp_path, rx90b):
    """--method ltv gets the same effects (Coulomb natively, ripple as a disturbance table): its path-error
    change matches the nonlinear model's."""
    from rx90.config import load_seam_config
    from rx90.model.effects.terms import CoulombFriction, TransmissionRipple
    from rx90.pipeline.simulate import run_one

    seam = load_seam_config(_short_line(tmp_path))
    effects = [(CoulombFriction(1), np.array([5.0])), (TransmissionRipple(3, 3, rx90b.gear_matrix), np.array([0.3, 0.2, 0, 0, 0, 0]))]
    runs = {(method, bool(e)): run_one(rx90b, seam, method=method, effects=e)
            for method in ("nonlinear", "ltv") for e in ((), effects)}
    columns = ["error_y", "error_z"]
    change = {m: runs[(m, True)].table[columns].to_numpy() - runs[(m, False)].table[columns].to_numpy() for m in ("nonlinear", "ltv")}
    assert np.abs(change["nonlinear"]).max() > 5e-6
    assert np.abs(change["ltv"] - change["nonlinear"]).max() < 0.05 * np.abs(change["nonlinear"]).max()
    assert np.allclose(_tau(runs[("ltv", True)].table, "extra_tau"), _tau(runs[("nonlinear", True)].table, "extra_tau"))


def test_current_limit_intervals_give_each_saturated_joint_where_and_how_long():
    from rx90.model.seam.run import current_limit_intervals

    t = np.arange(0.0, 1.0, 1e-3)
    current = np.zeros((t.size, 6))
    current[100:105, 3] = -1.55  # joint 4 at -i_max for 5 ms, then again for 2 ms
    current[300:302, 3] = 1.55
    current[:, 5] = 2.2899  # joint 6 just under its limit: not saturated
    out = current_limit_intervals(t, current, [5.25, 2.74, 1.57, 1.55, 1.55, 2.29], distance=0.1 * t)
    assert out == [{"joint": 4, "i_max_A": 1.55, "from_mm": pytest.approx(10.0), "to_mm": pytest.approx(30.1),
                    "duration_ms": pytest.approx(7.0), "intervals": 2,
                    "spans_s": [[pytest.approx(0.1), pytest.approx(0.104)], [pytest.approx(0.3), pytest.approx(0.301)]]}]
    assert current_limit_intervals(t, np.zeros((t.size, 6)), [1.0] * 6, distance=t) == []


def _short_corner(tmp_path, blend):
    data = yaml.safe_load((SEAMS / "corner_follow.yaml").read_text())
    data["points"] = [["0 mm", "0 mm", "0 mm"], ["0 mm", "150 mm", "0 mm"], ["150 mm", "150 mm", "0 mm"]]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    data.update(blend=blend, name=f"short_corner_{blend}")
    path = tmp_path / f"{data['name']}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_curvature_step_that_saturates_the_wrist_is_named_in_the_verdict(tmp_path):
    """The arc blend's curvature step at 100 mm/s (r = 100 mm, head following the seam) asks a step of the
    wrist's speed: joints 4 and 6 reach their current limit where the corner begins (50 mm) and the
    verdict says so; the curvature-continuous blend of the same corner saturates nothing."""
    arc = runner.invoke(app, ["simulate", "--seam", str(_short_corner(tmp_path, "arc")), "--robot", str(RX90B),
                              "--out", str(tmp_path / "arc"), "--json"])
    assert arc.exit_code == 0, arc.output
    limits = {c["joint"]: c for c in json.loads(arc.stdout)["current_limit"]}
    assert {4, 6} <= set(limits), limits
    assert all(48.0 < limits[j]["from_mm"] < 52.0 and limits[j]["duration_ms"] < 50.0 for j in (4, 6)), limits
    text = runner.invoke(app, ["simulate", "--seam", str(_short_corner(tmp_path, "arc")), "--robot", str(RX90B),
                               "--out", str(tmp_path / "arc")])
    assert "amplifier at its current limit (joint" in text.output and "blend: g2" in text.output, text.output
    g2 = run_simulate(seam_path_file=_short_corner(tmp_path, "g2"), robot_path=RX90B, out=tmp_path / "g2")
    assert g2.runs[0].summary["current_limit"] == [] and not g2.runs[0].summary["curvature_step"]
