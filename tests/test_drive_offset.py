"""The drive's current offset (issue #15, item 5): a constant torque per classic friction model,
identified linearly, in the regressor, the inverse dynamics and the closed loop alike; and the
warning for a coupled wrist (n56 != 0) with per-joint friction (thesis 3.49-3.50)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rx90.model.identification.consistent import constraint_layout
from rx90.model.arm.robot import config_report, load_robot
from rx90.pipeline.identify import run_identify
from rx90.pipeline.models import params_vector, robot_from_params

from conftest import PUMA560
from synthetic import excitation_measurement

OFFSETS = np.array([3.0, -2.0, 1.5, -0.3, 0.25, -0.2])  # [N·m], a few % of each joint's friction


def _config(tmp_path, name: str, *, offset="keep", symmetric=True, n56=None):
    """The PUMA 560 config with symmetric Coulomb friction (else the offset and the asymmetric pair
    coincide while sliding), optionally without the offset term or with a 5-6 coupling."""
    cfg = yaml.safe_load(PUMA560.read_text())
    for model in cfg["friction"]["models"].values():
        if symmetric:
            model.pop("coulomb_neg", None)
        if offset != "keep":
            model["offset"] = offset
    if n56 is not None:
        cfg["drive"]["n56"] = n56
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _offset_index(robot):
    return [i for i, n in enumerate(robot.parameter_names) if n.startswith("tau_off_")]


def test_classic_models_carry_an_offset_column_without_sign_constraint(puma560):
    names = puma560.parameter_names
    index = _offset_index(puma560)
    assert [names[i] for i in index] == [f"tau_off_{j}" for j in range(1, 7)]
    assert puma560.n_parameters == 66 + 6 * 4  # links, motors; per joint T_c_pos, T_c_neg, c_v, tau_off
    assert np.all(puma560.p_prior[index] == 0.0)
    layout = constraint_layout(names, puma560.parameter_groups)
    assert not set(index) & set(layout.nonnegative) and not set(index) & set(layout.nonpositive)


def test_regressor_times_parameters_is_the_inverse_dynamics_with_offsets(puma560):
    p = puma560.p_prior.copy()
    p[_offset_index(puma560)] = OFFSETS
    robot = puma560.with_parameters(p)
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1, 1, (3, 40, 6))
    qd[:5] = 0.0  # standstill: the offset alone remains of the friction
    assert np.allclose(robot.regressor(q, qd, qdd) @ p, robot.inverse_dynamics(q, qd, qdd).reshape(-1), atol=1e-10)
    phi = robot.presliding_factor(q, qd, qdd, 250.0)
    assert np.allclose(robot.regressor(q, qd, qdd, presliding=phi) @ p,
                       robot.inverse_dynamics(q, qd, qdd, presliding=phi).reshape(-1), atol=1e-10)
    at_rest = robot.inverse_dynamics(q[:5], qd[:5], np.zeros((5, 6))) - robot.inverse_dynamics(q[:5], qd[:5], np.zeros((5, 6)), friction=False)
    assert np.allclose(at_rest, OFFSETS[None, :], atol=1e-12)


def test_closed_loop_friction_carries_the_offset(puma560):
    from rx90.model.closed_loop.blocks import FR_OFFSET, friction_block

    p = puma560.p_prior.copy()
    p[_offset_index(puma560)] = OFFSETS
    robot = puma560.with_parameters(p)
    q0 = np.zeros(6)
    block = friction_block(robot, presliding="switching", q0=q0)
    assert np.allclose(block.params[FR_OFFSET, :6], OFFSETS)
    assert np.all(friction_block(robot, presliding="off", q0=q0).params[FR_OFFSET] == 0.0)  # the frictionless arm


def test_simulated_plant_feels_the_offset(puma560):
    """The closed loop on a constant-velocity ramp (every joint sliding one way): the friction torque
    of the plant with offsets exceeds the plain one by the offsets, and the motor torque carries them."""
    from rx90.model.closed_loop import simulate

    p = puma560.p_prior.copy()
    p[_offset_index(puma560)] = OFFSETS
    robot = puma560.with_parameters(p)
    t = np.arange(0, 1.2, 0.004)
    velocity = np.full(6, 0.2)
    q_ref = np.array([0.1, -0.3, 0.2, 0.1, 0.2, 0.1]) + np.outer(t, velocity)
    qd_ref = np.tile(velocity, (t.size, 1))
    base = simulate(robot=puma560, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, presliding="switching")
    run = simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, presliding="switching")
    late = run.t > 0.8
    tolerance = 0.05 * np.abs(OFFSETS).max()
    assert np.allclose((run.friction_torque - base.friction_torque)[late].mean(axis=0), OFFSETS, atol=tolerance)
    assert np.allclose((run.motor_torque - base.motor_torque)[late].mean(axis=0), OFFSETS, atol=tolerance)


def _identify(tmp_path, robot_path, data, name):
    result = run_identify(robot_path=robot_path, data=[data], out=tmp_path / name, presliding="config", force=True, figures=False)
    robot = robot_from_params(robot_path, result.params_path, realisable=False)
    return result, robot, params_vector(result.params_path, robot)


def _away_from_the_prior(robot):
    """The robot with each link scaled by 0.9-1.1 (a denser or lighter body stays realisable), the
    motor inertias x1.1 and the friction magnitudes x1.15: identification has something to find."""
    p = robot.p_prior.copy()
    factors = np.random.default_rng(11).uniform(0.9, 1.1, 6)
    for k in range(6):
        p[10 * k : 10 * k + 10] *= factors[k]
    p[60:66] *= 1.1
    friction = [i for i, g in enumerate(robot.parameter_groups) if g == "friction"]
    p[friction] *= 1.15
    return robot.with_parameters(p)


@pytest.fixture(scope="module")
def offset_runs(tmp_path_factory):
    """Identification with and without the offset term on data with and without offsets."""
    tmp = tmp_path_factory.mktemp("offsets")
    with_offset, without_offset = _config(tmp, "with"), _config(tmp, "without", offset=None)
    nominal = load_robot(with_offset)
    truth = _away_from_the_prior(nominal)
    p = truth.parameters
    p[_offset_index(truth)] = OFFSETS
    offset_data = excitation_measurement(tmp / "offset.parquet", truth.with_parameters(p), seed=4, harmonics=5)
    clean_data = excitation_measurement(tmp / "clean.parquet", truth, seed=4, harmonics=5)
    return {(model, data): _identify(tmp, path, measurement, f"{model}_{data}")
            for model, path in (("with", with_offset), ("without", without_offset))
            for data, measurement in (("offset", offset_data), ("clean", clean_data))}


def test_known_offsets_are_recovered_and_the_residual_falls(offset_runs):
    from rx90.pipeline.models import load_params

    result, robot, p = offset_runs[("with", "offset")]
    index = _offset_index(robot)
    recovered = p[index]
    std = load_params(result.params_path)[0]["std"].to_numpy(float)[index]
    identifiable = np.isfinite(std)
    # joints 2 and 3 carry gravity terms that a constant resembles over this trajectory's range: the
    # identification says so (std NaN) instead of reporting a number it cannot see
    assert identifiable.sum() >= 4, std
    error = np.abs(recovered - OFFSETS)
    assert np.all(error[identifiable] <= 4.0 * std[identifiable] + 1e-3 * robot.max_joint_torque[identifiable]), (recovered, std)
    baseline, _, _ = offset_runs[("without", "offset")]
    with_rms = np.array([row["relative_rms"] for row in result.summary["joints"]])
    without_rms = np.array([row["relative_rms"] for row in baseline.summary["joints"]])
    assert np.all(with_rms <= without_rms * 1.01) and np.mean(with_rms) < 0.8 * np.mean(without_rms), (with_rms, without_rms)


def test_without_offsets_in_the_data_they_come_out_near_zero_and_nothing_else_moves(offset_runs):
    from rx90.pipeline.models import load_params

    result, robot, p = offset_runs[("with", "clean")]
    index = _offset_index(robot)
    assert np.all(np.abs(p[index]) <= 1e-3 * robot.max_joint_torque), p[index]
    plain, robot_plain, p_plain = offset_runs[("without", "clean")]
    rest = [i for i in range(robot.n_parameters) if i not in index]
    assert [robot.parameter_names[i] for i in rest] == robot_plain.parameter_names
    a = np.array([row["relative_rms"] for row in result.summary["joints"]])
    b = np.array([row["relative_rms"] for row in plain.summary["joints"]])
    assert np.allclose(a, b, rtol=0.05, atol=1e-4), (a, b)  # the offsets explain nothing that is not there
    std = load_params(plain.params_path)[0]["std"].to_numpy(float)
    identifiable = np.isfinite(std)
    moved = np.abs(p[rest] - p_plain)
    assert np.all(moved[identifiable] <= 3.0 * std[identifiable] + 1e-6 * np.abs(p_plain[identifiable])), \
        [robot_plain.parameter_names[i] for i in np.flatnonzero(identifiable & (moved > 3.0 * np.nan_to_num(std)))]


def test_identify_warns_for_a_coupled_wrist_with_per_joint_friction(tmp_path, puma560):
    coupled = _config(tmp_path, "coupled", n56=1.0)
    from rx90.config import load_robot_config

    assert any("n56" in w for w in config_report(load_robot_config(coupled))["warnings"])
    data = excitation_measurement(tmp_path / "m.parquet", load_robot(coupled), seed=1, repeats=1, periods=3, harmonics=3)
    result = run_identify(robot_path=coupled, data=[data], out=tmp_path / "out", presliding="switching", method="svd",
                          figures=False)
    assert any("coupled wrist (drive.n56 = 1)" in w and "qd5 + qd6" in w for w in result.summary["warnings"])
    plain = run_identify(robot_path=_config(tmp_path, "plain"), data=[data], out=tmp_path / "plain", presliding="switching",
                         method="svd", figures=False)
    assert plain.summary["warnings"] == []
