"""rx90 export: the identified model as URDF, reloaded by Pinocchio and MuJoCo, equals rx90's prediction."""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from typer.testing import CliRunner

from rx90.artefacts import Provenance
from rx90.cli import app
from rx90.model.arm.robot import load_robot
from rx90.pipeline.export import run_export
from rx90.pipeline.identify import run_identify
from rx90.pipeline.models import params_vector, robot_from_params, save_params
from rx90.schemas import PARAMS

from conftest import ROOT, RX90B
from synthetic import excitation_measurement

KR300 = ROOT / "configs" / "robots" / "kr300.yaml"
runner = CliRunner()


def _trajectory(seed=3, n=25):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, (n, 6)), rng.uniform(-2.0, 2.0, (n, 6)), rng.uniform(-6.0, 6.0, (n, 6))


@pytest.fixture(scope="module")
def rx90b_identified(tmp_path_factory, rx90b):
    tmp = tmp_path_factory.mktemp("export")
    # a robot 10 % heavier than its priors: what is exported is the identified model, not the priors
    heavier = rx90b.with_parameters(np.where(np.array(rx90b.parameter_groups) == "link", 1.1, 1.0) * rx90b.p_prior)
    m1 = excitation_measurement(tmp / "m1.parquet", heavier, seed=1, robot_name=rx90b.name)
    return run_identify(robot_path=RX90B, data=[m1], out=tmp / "ident", figures=False).params_path


def _params_file(path, robot, values):
    prov = Provenance.new(PARAMS.id, "test", {}, extra=PARAMS.extra(robot=robot.name))
    return save_params(path, robot, values, np.full(values.size, np.nan), np.ones(values.size, bool), prov)


def _check(config, params, tmp_path):
    urdf = tmp_path / "robot.urdf"
    result = runner.invoke(app, ["export", "--urdf", str(urdf), "--robot", str(config)]
                           + ([] if params is None else ["--params", str(params)]))
    assert result.exit_code == 0, result.output
    text = urdf.read_text()
    robot = robot_from_params(config, params, realisable=False)
    p = robot.parameters if params is None else params_vector(params, robot)
    q, qd, qdd = _trajectory()
    # rx90's prediction of the rigid arm: the regressor's link columns x the parameters (thesis 4.29)
    Y = robot.regressor(q, qd, qdd).reshape(len(q), 6, -1)
    tau_rx90 = Y[:, :, :60] @ p[:60]
    model = pin.buildModelFromXML(text)
    data = model.createData()
    tau_pin = np.array([pin.rnea(model, data, *x) for x in zip(q, qd, qdd)])
    scale = max(np.abs(tau_rx90).max(), 1.0)
    assert np.abs(tau_pin - tau_rx90).max() <= 1e-9 * scale
    # rotor: armature = diag(T^T J T), the motor inertias as identified
    armature = np.array([float(a) for a in re.findall(r'armature="([^"]+)"', text)])
    assert np.allclose(armature, np.diag(robot.rotor_inertia()), rtol=1e-15, atol=0)
    assert np.allclose(armature[0] / robot.gear_matrix[0, 0] ** 2, p[60], rtol=1e-12)
    # Pinocchio reads <dynamics friction=> as model.friction: T_aBL of joint 1 as identified
    assert model.friction[0] == pytest.approx(p[robot.parameter_names.index("T_aBL_1")], rel=1e-15)
    # MuJoCo loads the URDF as it is; with the armature of the extension (MuJoCo's URDF importer reads none)
    # its inverse dynamics is rx90's rigid arm + the rotor's diagonal
    spec = mujoco.MjSpec.from_string(text)
    for joint, a in zip(spec.joints, armature):
        joint.armature = a
        joint.damping = np.zeros(3)
        joint.frictionloss = 0.0
    mj = spec.compile()
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # the random states pass the joint limits
    assert mj.nv == 6 and np.allclose(mj.opt.gravity, robot.config.gravity)
    d = mujoco.MjData(mj)
    worst = 0.0
    for k in range(len(q)):
        d.qpos[:], d.qvel[:], d.qacc[:] = q[k], qd[k], qdd[k]
        mujoco.mj_inverse(mj, d)
        worst = max(worst, np.abs(d.qfrc_inverse - tau_rx90[k] - armature * qdd[k]).max())
    # MuJoCo's boundinertia (1e-9 kg m^2) is the only difference: 1e-9 x |qdd| <= 6e-9 N m
    assert worst <= 1e-8 + 1e-11 * scale
    return text, robot, p


def test_identified_rx90b_exports_as_urdf(rx90b_identified, tmp_path):
    text, robot, p = _check(RX90B, rx90b_identified, tmp_path)
    assert not np.allclose(p, robot.p_prior)  # an identified model, not the priors
    assert 'xmlns:rx90=' in text and text.count("<rx90:friction ") == len(robot.friction.model_keys)


def test_kr300_standard_dh_priors_export_as_urdf(tmp_path):
    kr = load_robot(KR300)
    assert kr.config.kinematics.convention == "standard"
    text, robot, p = _check(KR300, _params_file(tmp_path / "priors.parquet", kr, kr.p_prior), tmp_path)
    assert '<rx90:spring kind="gas"' in text


def test_non_realisable_link_is_refused_naming_it(tmp_path, rx90b):
    p = rx90b.p_prior.copy()
    p[24] = -abs(p[24]) - 1.0  # link 3's Jzz negative: no body has it
    params = _params_file(tmp_path / "bad.parquet", rx90b, p)
    result = runner.invoke(app, ["export", "--urdf", str(tmp_path / "x.urdf"), "--robot", str(RX90B), "--params", str(params)])
    assert result.exit_code != 0
    assert "link 3" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "x.urdf").exists()
