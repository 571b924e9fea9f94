"""Identification on the real KUKA KR 300 (data/kuka_kr300), with the defaults and the CLI alone.

Fitted on run A, predicted on run B (never tuned to B). The issue-28 target, the identified model 2x
better than the config's priors on every joint of run B, is reached on joints 2 and 5 (raw and 10x
decimated) and 3 (decimated), not on joints 1, 4 and 6 (see ``REACHED``): what the test asserts is
what the defaults reach, less a margin, so that a regression fails.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rx90.cli import app
from rx90.model.arm.robot import load_robot
from rx90.model.identification.estimate import payload_estimate
from rx90.pipeline.identify import run_validate
from rx90.pipeline.import_log import run_import
from rx90.pipeline.measurements import records_of

ROOT = Path(__file__).resolve().parents[1]
KR300 = ROOT / "configs" / "robots" / "kr300.yaml"
DATA = ROOT / "data" / "kuka_kr300"

#: priors / identified relative rms on run B (raw, 10x decimated), measured with the defaults: the
#: floors asserted below are these less about 8 %. What is left on joints 1, 4 and 6: the torque
#: held by friction at standstill (13 % of the run; a third of joint 6's residual energy), the
#: breakaway bursts at reversals, and on joint 1 a 117 Hz servo oscillation (a fifth of its torque
#: above 12.5 Hz) that the band-limited motion does not carry.
REACHED = {"raw": [1.38, 2.60, 1.83, 1.44, 2.56, 1.19], "decimated": [1.77, 2.92, 2.04, 1.89, 2.60, 1.24]}
FLOOR = {"raw": [1.25, 2.35, 1.65, 1.3, 2.3, 1.08], "decimated": [1.6, 2.6, 1.85, 1.7, 2.35, 1.12]}


def _import(name: str, out: Path) -> Path:
    mat = DATA / f"{name}.mat"
    result = run_import(robot_path=KR300, time=f"{mat}:rec.time_cont", positions=f"{mat}:rec.act_pos_mot_deg",
                        position_unit="deg", joint_offsets="0,-90,90,0,0,0", torques=f"{mat}:rec.act_torque_abs_nm",
                        torque_side="motor", velocities=f"{mat}:rec.act_vel_mot_deg_per_s", velocity_unit="deg/s",
                        out=out)
    return Path(result.measurement_path)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("kr300")
    return {name: _import(name, base / name) for name in ("run_A", "run_B")}, base


def test_lowpass_and_decimation_change_only_the_comparison_not_the_derivatives(runs):
    """--lowpass/--decimate (cutoff_hz/decimation) choose how the residual is compared; q̇ and q̈ are
    the same whatever they are. Before the fix a cut-off of 100 Hz differentiated at 112 Hz."""
    files, _ = runs
    robot = load_robot(KR300)
    default, _ = records_of(robot, [files["run_A"]])
    wide, _ = records_of(robot, [files["run_A"]], cutoff_hz=100.0, decimation=1)
    assert wide[0].filter.cutoff_hz == 100.0 and default[0].filter.cutoff_hz < 20.0
    np.testing.assert_array_equal(wide[0].qd, default[0].qd)
    np.testing.assert_array_equal(wide[0].qdd, default[0].qdd)
    plain = run_validate(robot_path=KR300, params=None, data=files["run_A"]).summary
    lowpassed = run_validate(robot_path=KR300, params=None, data=files["run_A"], lowpass_hz=100.0).summary
    assert [r["rms_residual"] for r in lowpassed["joints"]] == [r["rms_residual"] for r in plain["joints"]]
    # a filter that passes (nearly) everything leaves (nearly) the raw residual, never a worse one
    for raw, filt in zip(plain["joints"], lowpassed["joints_filtered"]):
        assert filt["relative_rms"] <= raw["relative_rms"] * 1.001


def test_rows_are_balanced_by_the_measured_torques_not_the_drive_limits(runs):
    """Thesis 4.67: the KR 300's config balances each joint's rows by 1/rms of its measured torque, so
    every joint's scaled torque has unit rms; its drive limits (one 12-13 kN·m estimate on every
    axis) would weight joint 4 (rms 0.18 kN·m) 13 times below joint 2 (2.2 kN·m). The RX90B keeps
    the thesis's T_max (4.68)."""
    from rx90.model.identification.problem import row_scaling_of

    files, _ = runs
    robot = load_robot(KR300)
    assert robot.config.drive.identification_row_scaling == "measured"
    assert load_robot(ROOT / "configs" / "robots" / "rx90b.yaml").config.drive.identification_row_scaling == "max_joint_torque"
    records, _ = records_of(robot, [files["run_A"]])
    scale = row_scaling_of(robot, records, robot.config.drive.identification_row_scaling)
    np.testing.assert_allclose(np.sqrt(np.mean((records[0].tau * scale) ** 2, axis=0)), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(row_scaling_of(robot, records, "max_joint_torque"), 1.0 / robot.max_joint_torque)
    drive = np.sqrt(np.mean((records[0].tau / robot.max_joint_torque) ** 2, axis=0))
    assert drive[1] / drive[3] > 10.0


def test_payload_estimate_of_the_priors_is_the_configs_payload():
    """Identity: link 6's prior parameters give back the config's payload (mass, centre of mass), and
    the first-order std of the centre of mass follows from the covariance of (m6, ms6)."""
    robot = load_robot(KR300)
    n = robot.n_parameters
    cov = np.zeros((n, n))
    k = robot.parameter_names.index("m6")
    cov[k, k] = 4.0  # 2 kg
    cov[k + 3, k + 3] = 1.0  # 1 kg m on msz6
    est = payload_estimate(robot, robot.p_prior, cov, np.ones(n, bool))
    assert est.mass == pytest.approx(200.0, abs=1e-9)
    np.testing.assert_allclose(est.com, [0.0, 0.0, 0.1], atol=1e-12)
    assert est.mass_std == pytest.approx(2.0)
    # c_z = h_z / m: var = (h_z/m²)² var(m) + var(h_z)/m², h_z = 20 kg m
    assert est.com_std[2] == pytest.approx(np.sqrt((20.0 / 200.0**2) ** 2 * 4.0 + 1.0 / 200.0**2))


@pytest.mark.slow
def test_identified_on_run_a_predicts_run_b_better_than_the_priors(runs):
    """The CLI with its defaults: identify on run A (consistent estimator), validate on run B."""
    files, base = runs
    runner = CliRunner()
    out = base / "identify"
    result = runner.invoke(app, ["identify", "--robot", str(KR300), "--data", str(files["run_A"]), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    s = json.loads(result.stdout)
    assert s["method"] == "consistent" and s["realisable_links"] == [1, 2, 3, 4, 5, 6]
    # the payload (200 kg at an uncertain position) and the counterbalance scale, with their standard deviations
    payload = s["payload"]
    assert 50.0 < payload["mass_kg"] < 350.0 and np.isfinite(payload["mass_std_kg"])
    assert all(np.isfinite(payload["com_std_m"]))
    gas = s["spring"]["k_gas_scale"]
    assert 0.5 < gas["value"] < 3.0 and 0.0 < gas["std"] < 0.5
    val = base / "validate"
    result = runner.invoke(app, ["validate", "--robot", str(KR300), "--params", str(out / "params.parquet"),
                                 "--data", str(files["run_B"]), "--out", str(val)])
    assert result.exit_code == 0, result.output
    v = json.loads((val / "validation.json").read_text())["validation"]
    for kind in ("raw", "decimated"):
        ratio = np.asarray(v["priors"][kind]) / np.asarray(v["identified"][kind])
        np.testing.assert_allclose(ratio, v["improvement"][kind])
        assert np.all(ratio >= FLOOR[kind]), (kind, ratio.round(2).tolist(), REACHED[kind])
    # validate without --params is the priors' line of the same report
    priors = run_validate(robot_path=KR300, params=None, data=files["run_B"]).summary
    assert priors["model"] == "priors"
    np.testing.assert_allclose(priors["validation"]["priors"]["raw"], v["priors"]["raw"], rtol=1e-12)
    np.testing.assert_allclose(priors["validation"]["priors"]["decimated"], v["priors"]["decimated"], rtol=1e-12)


def test_an_unknown_row_scaling_is_a_one_line_error(runs):
    files, base = runs
    result = CliRunner().invoke(app, ["identify", "--robot", str(KR300), "--data", str(files["run_A"]), "--out",
                                      str(base / "bad"), "--row-scaling", "torque"])
    assert result.exit_code != 0
    assert "row scaling must be one of" in result.output and "Traceback" not in result.output
