"""rx90 compensate: the exact static inverse, iterative learning on the closed loop, limits, and the program
running through simulate and measure seam; the verdict of an off-line program (start point located)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rx90.cli import app
from rx90.config import load_seam_config
from rx90.model.arm.robot import load_robot
from rx90.model.closed_loop import simulate
from rx90.model.seam.compensate import compensate_seam, static_program
from rx90.model.seam.geometry import seam_path
from rx90.model.seam.run import joint_path, run_one

from conftest import ROOT, RX90B

SEAMS = ROOT / "configs" / "seams"
runner = CliRunner()


def _short_line(tmp_path, name="line"):
    data = yaml.safe_load((SEAMS / "line.yaml").read_text())
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    data["name"] = name
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _ideal(robot):
    """Frictionless, unquantised: the model's closed loop with nothing but its rigid-body dynamics and cascade."""
    robot.fitted_presliding_law = "off"
    robot.controller_overrides = {"resolver_counts_per_rev": 0, "current_lsb": 0}
    return robot


def test_static_program_is_the_exact_inverse_of_the_static_deflection(rx90b):
    """Identity: the links rest at q behind elastic joints held at static_program(q) (every joint elastic, the
    coupled wrist as a 2x2 block), to the fixed point's convergence."""
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.0, 1.0, (5, 6)) * np.array([1.5, 1.0, 1.0, 2.0, 1.0, 2.0])
    stiffness = np.array([2.0e5, 1.2e5, 4.0e4, 1.5e4, 1.0e4, 8.0e3])
    theta = static_program(rx90b, q, stiffness)
    assert np.abs(theta - q).max() > 1e-4  # the sag is there to undo
    np.testing.assert_allclose(rx90b.static_deflection(theta, stiffness, iterations=12), q, atol=1e-11)
    np.testing.assert_array_equal(static_program(rx90b, q, np.zeros(6)), q)  # rigid joints: the program is the path


@pytest.mark.slow
def test_compensated_program_of_an_ideal_rigid_robot_lands_on_the_seam_to_the_integrators_accuracy(tmp_path):
    """A rigid, frictionless, perfectly known robot: the learning contracts the error every iteration, down to
    the integrator's own error in y and z (the focal point at step h against h/2 on the same program) and
    to a nanometre along the travel. (No arm mode to keep away from: the learning filter may pass 120 Hz.)"""
    robot = _ideal(load_robot(RX90B))
    seam = load_seam_config(_short_line(tmp_path))
    compensated = compensate_seam(robot, seam, flexibility=None, iterations=4, cutoff_hz=120.0)
    lateral = [max(s["max_abs_error_y_mm"], s["max_abs_error_z_mm"]) for s in compensated.steps]
    assert lateral[0] > 1e-3  # 7 µm of following error uncompensated
    assert lateral[1] == lateral[0]  # rigid joints: nothing static to correct
    assert lateral[2] < 0.05 * lateral[1] and lateral[3] < 0.1 * lateral[2]
    assert all(later <= earlier for earlier, later in zip(lateral[2:], lateral[3:]))
    t = seam_path(seam).path.t
    fine = simulate(robot=robot, q_ref=compensated.q, t_ref=t, qd_ref=compensated.qd)
    finer = simulate(robot=robot, q_ref=compensated.q, t_ref=t, qd_ref=compensated.qd, substeps=2)
    integrator_mm = np.abs(robot.fk(fine.q)[:, :3, 3] - robot.fk(finer.q)[:, :3, 3]).max() * 1e3
    assert 1e-9 < integrator_mm < 1e-6
    assert lateral[-1] < 5 * integrator_mm  # measured 1.1e-7 mm against 8e-8 mm
    assert compensated.steps[-1]["max_abs_error_x_mm"] < 1e-6


def test_static_correction_removes_the_models_sag_and_the_verdict_counts_it(tmp_path, rx90b):
    """Elastic joints: uncompensated, the verdict (start point located) holds the sag's variation along the
    seam; --taught leaves it out; the static program's static part is zero to the fixed point's accuracy."""
    seam = load_seam_config(_short_line(tmp_path))
    sp = seam_path(seam)
    q, qd = joint_path(rx90b, seam, sp)
    elastic = rx90b.flexibility()
    plain = run_one(rx90b, seam, flexibility=elastic, reference=(sp, q, qd))
    taught = run_one(rx90b, seam, flexibility=elastic, reference=(sp, q, qd), taught=True)
    s = plain.summary
    assert s["static_max_abs_y_mm"] > 0.3 and taught.summary["view"] == "taught"
    assert s["max_abs_error_y_mm"] > taught.summary["max_abs_error_y_mm"] + 0.05  # the sag's variation counts
    assert taught.summary["max_abs_error_y_mm"] == pytest.approx(s["dynamic_max_abs_y_mm"], rel=1e-9)
    table = plain.table
    total = table["static_error_y"] + table["dynamic_error_y"] - s["located_offset_mm"][1] * 1e-3
    np.testing.assert_allclose(table["error_y"], total, atol=1e-12)
    assert table["error_y"].iloc[0] == pytest.approx(0.0, abs=1e-12)  # located at the start point
    theta = static_program(rx90b, q, elastic[0])
    static = run_one(rx90b, seam, flexibility=elastic, reference=(sp, q, qd),
                     program=(theta, qd + np.gradient(theta - q, sp.path.t, axis=0)))
    assert static.summary["static_max_abs_y_mm"] < 1e-6 and static.summary["static_max_abs_z_mm"] < 1e-6


@pytest.mark.slow
def test_the_learning_stays_below_a_soft_models_lowest_mode_and_keeps_only_what_helps(tmp_path, rx90b):
    """Joints 4x softer halve the lowest locked-rotor mode (sqrt(k/M)); the learning filter's cut-off follows it
    (at most 0.7 of it), no kept step raises the predicted peak, and the program returned is the best one."""
    import scipy.linalg

    from rx90.model.seam.compensate import MODE_FRACTION, lowest_elastic_mode

    k, d = rx90b.flexibility()
    seam = load_seam_config(_short_line(tmp_path))
    sp = seam_path(seam)
    q, _ = joint_path(rx90b, seam, sp)
    elastic = np.flatnonzero(k > 0)
    M = rx90b.mass_matrix(q[0])[np.ix_(elastic, elastic)]
    w2 = scipy.linalg.eigh(np.diag(k[elastic]), M, eigvals_only=True).min()
    assert lowest_elastic_mode(rx90b, q[:1], k) == pytest.approx(np.sqrt(w2) / (2 * np.pi), rel=1e-9)
    soft = lowest_elastic_mode(rx90b, q, k / 4)
    assert soft == pytest.approx(0.5 * lowest_elastic_mode(rx90b, q, k), rel=1e-9)
    compensated = compensate_seam(rx90b, seam, flexibility=(k / 4, d / 2), iterations=3)
    assert compensated.cutoff_hz == pytest.approx(min(8.0, MODE_FRACTION * soft))
    peak = [max(s["max_abs_error_y_mm"], s["max_abs_error_z_mm"]) for s in compensated.steps]
    kept = [p for p, s in zip(peak[1:], compensated.steps[1:]) if s.get("kept", True)]
    assert all(later <= earlier for earlier, later in zip(kept, kept[1:]))
    assert peak[compensated.best] == min(peak[1:]) and peak[compensated.best] < 0.5 * peak[0]


def _config_with(tmp_path, **drive):
    data = yaml.safe_load(RX90B.read_text())
    data["drive"].update(drive)
    path = tmp_path / "rx90b_weak.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow
def test_a_program_beyond_the_current_limit_is_refused_in_one_line(tmp_path):
    """corner_follow's curvature step kicks the wrist: at 100 mm/s the drives saturate (the seam asks more than
    they give, so no program can follow it); the refusal names the step, the joint and the limit."""
    result = runner.invoke(app, ["compensate", "--seam", str(SEAMS / "corner_follow.yaml"), "--robot", str(RX90B),
                                 "--flexible", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "static: joint 3 current reaches its 1.57 A limit" in lines[0], lines
    assert "the uncompensated program saturates joints 3" in lines[0]
    assert not (tmp_path / "out" / "corner_follow.program.parquet").exists()


def test_a_seam_that_trips_the_following_error_limit_is_refused_in_one_line(tmp_path):
    weak = _config_with(tmp_path, max_current=[5.25, 2.74, 1.05, 1.55, 1.55, 2.29])  # joint 3 moves with 1.09 A
    result = runner.invoke(app, ["compensate", "--seam", str(_short_line(tmp_path)), "--robot", str(weak), "--flexible",
                                 "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "uncompensated: joint 3 trips its following-error limit at" in lines[0], lines
    assert not (tmp_path / "out" / "line.program.parquet").exists()


def test_a_program_beyond_a_joint_speed_limit_is_refused(tmp_path, rx90b):
    from rx90.errors import Rx90Error
    from rx90.model.seam.compensate import check_program

    seam = load_seam_config(_short_line(tmp_path))
    sp = seam_path(seam)
    q, qd = joint_path(rx90b, seam, sp)
    fast = qd.copy()
    fast[40, 2] = 1.01 * rx90b.config.limits.qd_max[2]
    with pytest.raises(Rx90Error, match=r"ilc 2: at .* mm .*joint 3 speed .* leaves its limit"):
        check_program(rx90b, seam, sp, q, fast, "ilc 2")
    high = q.copy()
    high[10, 4] = rx90b.config.limits.q_max[4] + 1e-3
    with pytest.raises(Rx90Error, match="joint 5 position"):
        check_program(rx90b, seam, sp, high, qd, "static")


@pytest.fixture(scope="module")
def compensated_line(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compensate")
    seam = _short_line(tmp)
    result = runner.invoke(app, ["compensate", "--seam", str(seam), "--robot", str(RX90B), "--flexible",
                                 "--iterations", "2", "--out", str(tmp / "out"), "--json"])
    assert result.exit_code == 0, result.output
    return tmp, seam, json.loads(result.output)


@pytest.mark.slow
def test_compensate_writes_a_program_that_simulate_runs_to_the_same_prediction(compensated_line):
    tmp, seam, summary = compensated_line
    assert [s["step"] for s in summary["steps"]] == ["uncompensated", "static", "ilc 1", "ilc 2"]
    assert summary["reduction"] > 3 and summary["within_tolerance"]
    assert (tmp / "out" / "line_compensation.png").exists()
    result = runner.invoke(app, ["simulate", "--seam", str(seam), "--robot", str(RX90B), "--flexible",
                                 "--program", summary["program"], "--out", str(tmp / "sim"), "--json"])
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    kept = next(step for step in summary["steps"] if step["step"] == summary["compensated_step"])
    assert s["compensated"] and s["max_abs_error_y_mm"] == pytest.approx(kept["max_abs_error_y_mm"], rel=1e-9)


@pytest.mark.slow
def test_a_program_for_another_seam_or_speed_is_refused(compensated_line):
    tmp, seam, summary = compensated_line
    other = _short_line(tmp, name="other")
    for args, words in ((["--seam", str(other)], "a program for seam 'line', not 'other'"),
                        (["--seam", str(seam), "--speed", "200"], "--program")):
        result = runner.invoke(app, ["simulate", *args, "--robot", str(RX90B), "--flexible", "--program", summary["program"],
                                     "--out", str(tmp / "sim2")])
        assert result.exit_code == 2 and words in result.output and len(result.output.strip().splitlines()) == 1, result.output
    (tmp / "faster").mkdir(exist_ok=True)
    faster = _short_line(tmp / "faster", name="line")
    data = yaml.safe_load(faster.read_text())
    data["speed"] = "150 mm/s"
    faster.write_text(yaml.safe_dump(data))
    result = runner.invoke(app, ["simulate", "--seam", str(faster), "--robot", str(RX90B), "--program", summary["program"],
                                 "--out", str(tmp / "sim3")])
    assert result.exit_code == 2 and "another speed or radius" in result.output, result.output


@pytest.mark.slow
def test_measure_seam_runs_a_program_and_reports_the_true_focal_point(compensated_line):
    """The virtual robot welds the program; its summary and truth sidecar give the tracker's located peaks."""
    tmp, seam, summary = compensated_line
    result = runner.invoke(app, ["measure", "seam", "--seam", str(seam), "--robot", str(RX90B), "--program",
                                 summary["program"], "--out", str(tmp / "meas"), "--json"])
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    assert s["program"] == summary["program"]
    assert s["true_max_abs_error_y_mm"] > 0 and s["true_max_abs_error_z_mm"] > 0
    truth = json.loads((tmp / "meas" / "seam_line.truth.json").read_text())
    assert truth["summary"]["true_max_abs_error_y_mm"] == s["true_max_abs_error_y_mm"]
