"""rx90 validate --verdict and identify's parameter uncertainty (rx90.model.identification.verdict)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rx90.artefacts import load_json
from rx90.cli import app
from rx90.model.arm.robot import load_robot
from rx90.model.identification.verdict import (ESSENTIAL_RMS_INCREASE, NOISE_RATIO_MAX, joint_verdict, parameter_joints)
from rx90.pipeline.identify import run_identify, run_validate
from rx90.pipeline.report import run_report

from conftest import RX90B
from synthetic import excitation_measurement

runner = CliRunner()


@pytest.fixture(scope="module")
def setup(tmp_path_factory, rx90b):
    tmp = tmp_path_factory.mktemp("verdict")
    m1 = excitation_measurement(tmp / "m1.parquet", rx90b, seed=1)
    m2 = excitation_measurement(tmp / "m2.parquet", rx90b, seed=2)
    # the same motion on a robot whose payload is 40 % heavier than the model's: a gravity error
    data = yaml.safe_load(RX90B.read_text())
    data["tool"]["payload"]["mass"] = 4.12 * 1.4
    heavy_cfg = tmp / "heavy.yaml"
    heavy_cfg.write_text(yaml.safe_dump(data))
    m2_heavy = excitation_measurement(tmp / "m2_heavy.parquet", load_robot(heavy_cfg), seed=2)
    # the model's priors: link 2 30 % heavier than the truth (the CAD is off; identification corrects it)
    data = yaml.safe_load(RX90B.read_text())
    data["links"][1]["mass"] *= 1.3
    cad = tmp / "cad.yaml"
    cad.write_text(yaml.safe_dump(data))
    ident = run_identify(robot_path=cad, data=[m1], out=tmp / "ident", figures=False)
    return tmp, m2, m2_heavy, ident, cad


def test_uncertainty_in_identify_summary(setup, rx90b):
    _, _, _, ident, _ = setup
    u = ident.summary["uncertainty"]
    assert set(u["parameters"]) == set(ident.summary["identifiable"])
    for name, e in u["parameters"].items():
        if e["std"] is not None and e["value"] != 0:
            assert e["relative_std_percent"] == pytest.approx(100 * e["std"] / abs(e["value"]))
    assert u["essential"] and set(u["essential"]) <= set(u["parameters"])
    assert all(u["parameters"][n]["rms_increase"] > ESSENTIAL_RMS_INCREASE for n in u["essential"])
    # joint 1's rotor inertia carries most of its inertial torque: essential, well determined (0.6 % here);
    # the threshold separates: some identifiable parameters are not essential (e.g. the wrist's rotors)
    assert "Jm1" in u["essential"] and u["parameters"]["Jm1"]["relative_std_percent"] < 2.0
    assert u["parameters"]["Jm1"]["rms_increase_joint"] == 1
    assert set(u["parameters"]) - set(u["essential"])
    assert json.loads(json.dumps(load_json(ident.params_path.parent / "identify.summary.json")["uncertainty"])) == u


def test_verdict_passes_a_complete_model_and_fails_a_gravity_error(setup):
    tmp, m2, m2_heavy, ident, cad = setup
    result = runner.invoke(app, ["validate", "--robot", str(cad), "--params", str(ident.params_path), "--data", str(m2),
                                 "--verdict", "--out", str(tmp / "val"), "--json"])
    assert result.exit_code == 0, result.output
    v = json.loads(result.stdout)["verdict"]
    assert v["noise_assessed"] and v["constraints_assessed"]
    assert all(r["noise_ratio"] < NOISE_RATIO_MAX for r in v["joints"]), [r["noise_ratio"] for r in v["joints"]]
    held_out = v["essential_held_out"]  # on m2, not the identification data
    assert "Jm1" in held_out["essential"] and set(held_out["parameters"]) == set(ident.summary["identifiable"])
    assert held_out["parameters"]["Jm1"]["rms_increase_joint"] == 1
    # the complete model (identified from another motion of the same robot) passes every joint:
    # residual at the noise (ratio <= 1.4), no significant block mean or trend (<= 3 standard errors)
    assert v["pass"], [(r["joint"], r["reasons"]) for r in v["joints"]]
    written = load_json(tmp / "val" / "validation.json")
    assert written["verdict"]["joints"][0]["joint"] == 1
    page = run_report(run_dir=tmp / "val", out=tmp / "report.html").path.read_text()
    assert 'id="validation-verdict"' in page and "residual / noise" in page
    bad = run_validate(robot_path=cad, params=ident.params_path, data=m2_heavy, verdict=True).summary["verdict"]
    assert not bad["pass"]
    failed = {r["joint"] for r in bad["joints"] if not r["pass"]}
    assert 2 in failed  # the payload's weight on the shoulder
    assert any("noise floor" in reason for reason in bad["joints"][1]["reasons"])
    # the same residual without the verdict: no verdict key
    assert "verdict" not in run_validate(robot_path=cad, params=ident.params_path, data=m2).summary


def test_active_constraints_fail_the_joints_they_act_on(rx90b):
    joints = [{"joint": j + 1, "rms_residual": 1.0} for j in range(6)]
    t = np.linspace(0.0, 10.0, 400)
    rng = np.random.default_rng(0)
    residual = rng.normal(size=(400, 6))
    residual[:, 3] += 0.5 * t  # a drift on joint 4
    active = ["link 3: pseudo-inertia on its boundary (smallest scaled eigenvalue 0)",
              "link 1: massless like its prior (m = 0, first moment = 0)", "c_v_7(c): at 0 (friction)"]
    # 400 rows over 10 s of white noise: 40 independent samples per second, a cut-off of 20 Hz
    v = joint_verdict(joints, np.full(6, 0.9), t, residual, active, parameter_joints(rx90b), cutoff_hz=20.0, duration_s=10.0)
    verdicts = {r["joint"]: r for r in v["joints"]}
    assert not verdicts[3]["pass"] and "at a bound: link 3" in verdicts[3]["reasons"][0]
    assert verdicts[1]["pass"] and verdicts[2]["pass"]  # a massless link like its prior is no bound; noise ratio 1.1
    assert not verdicts[5]["pass"] and not verdicts[6]["pass"]  # model c acts on joints 5 and 6
    assert not verdicts[4]["pass"] and any(r.startswith("trend") for r in verdicts[4]["reasons"])
    v = joint_verdict(joints, None, t, residual, None, parameter_joints(rx90b), cutoff_hz=20.0, duration_s=10.0)
    assert not v["noise_assessed"] and v["joints"][0]["noise_ratio"] is None and v["joints"][0]["pass"]
