"""The KUKA KR 300 (configs/robots/kr300.yaml, data/kuka_kr300/): its gas-spring counterbalance and
its priors against the two real excitation runs.

* The gas spring (rx90.model.arm.gas_spring): regressor x parameters = inverse dynamics with it; its
  torque is the gradient of its energy and its stiffness that of the torque; it equals the
  authors' torque curve, written out here independently from their published numbers; the closed
  loop's spring kernel gives the model's torque.
* The config's priors (the authors' CAD values, drives, friction, counterbalance) reproduce the
  measured joint torques of runs A and B to the order the authors' own model does, and joint 2
  cannot be fitted without the counterbalance.
* Broken gas-spring configs are refused with a specific message.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import scipy.io
import yaml
from scipy.signal import butter, filtfilt

from rx90.config import parse_robot_config
from rx90.errors import ConfigError
from rx90.model.closed_loop.blocks import spring_block
from rx90.model.closed_loop.kernels import _spring_torque_joint2
from rx90.model.arm.robot import Robot, load_robot

from conftest import ROOT

KR300 = ROOT / "configs" / "robots" / "kr300.yaml"
DATA = ROOT / "data" / "kuka_kr300"
#: The logs count from the KUKA home pose; the model's angle is q_log + this (the authors' qs).
CONTROLLER_ZERO = np.radians([0.0, -90.0, 90.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def kr300():
    return load_robot(KR300)


def _states(robot, n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.config.limits.q_min, robot.config.limits.q_max, size=(n, 6))
    qd = rng.uniform(-0.5, 0.5, size=(n, 6)) * np.asarray(robot.config.limits.qd_max)
    qdd = rng.uniform(-1.0, 1.0, size=(n, 6)) * np.asarray(robot.config.limits.qdd_max)
    return q, qd, qdd


def test_the_gas_spring_is_one_parameter_in_the_spring_group(kr300, rx90b):
    names, groups = kr300.parameter_names, kr300.parameter_groups
    assert [n for n, g in zip(names, groups) if g == "spring"] == ["k_gas_scale"]
    assert kr300.n_parameters == 79 and rx90b.n_parameters == 82
    assert kr300.p_prior[names.index("k_gas_scale")] == 1.0


@pytest.mark.parametrize("friction", [True, False])
def test_regressor_times_parameters_is_inverse_dynamics_with_the_gas_spring(kr300, friction):
    q, qd, qdd = _states(kr300, 40, seed=3)
    p = kr300.p_prior.copy()
    p[kr300.parameter_names.index("k_gas_scale")] = 1.3  # off the prior: the column must carry the scale
    robot = kr300.with_parameters(p)
    if not friction:
        p[[g == "friction" for g in robot.parameter_groups]] = 0.0
    tau = robot.inverse_dynamics(q, qd, qdd, friction=friction)
    predicted = (robot.regressor(q, qd, qdd) @ p).reshape(-1, 6)
    assert np.abs(predicted - tau).max() <= 1e-10 * np.abs(tau).max()
    assert np.abs(robot.spring_torque(q)[:, 1]).max() > 1e3  # the spring is really in there


def test_gas_torque_is_the_gradient_of_its_energy_and_its_stiffness_the_torque_gradient(kr300):
    q = np.zeros((25, 6))
    q[:, 1] = np.radians(np.linspace(-140.0, -5.0, 25))
    h = 1e-6
    up, down = q.copy(), q.copy()
    up[:, 1] += h
    down[:, 1] -= h
    energy_slope = (kr300.spring_energy(up) - kr300.spring_energy(down)) / (2 * h)
    torque = kr300.spring_torque(q)[:, 1]
    np.testing.assert_allclose(torque, energy_slope, rtol=1e-7, atol=1e-6)
    torque_slope = (kr300.spring_torque(up)[:, 1] - kr300.spring_torque(down)[:, 1]) / (2 * h)
    stiffness = np.array([kr300._spring_stiffness_matrix(x)[1, 1] for x in q])
    np.testing.assert_allclose(stiffness, torque_slope, rtol=1e-6, atol=1e-3)


def _authors_counterbalance(angle_ax_2):
    """The counterbalance torque of the authors' hydraulic_weight_counterbalance (JonasWeigand/
    Robot_Identification, 9e403c07) from their published numbers, written out independently."""
    D, k = 0.8, 0.2
    l = D - k
    area = math.pi * (0.055**2 - 0.030**2) / 4
    mass, v_max, Z, R, T = 2 * 0.0795, 2 * 0.00048, 1.01, 296.8, 328.0
    delta = angle_ax_2 + math.radians(95.0)
    dl = np.sqrt(D**2 + k**2 - 2 * D * k * np.cos(delta)) - l
    h = np.sin(delta) * D * k / (dl + l)
    pressure = Z * R * T * mass / (v_max - dl * area)
    return h * pressure * area, pressure


def test_gas_torque_is_the_authors_counterbalance_curve_thousands_of_newton_metres(kr300):
    angles = np.radians(np.linspace(-140.0, -5.0, 28))
    q = np.zeros((angles.size, 6))
    q[:, 1] = angles
    theirs, pressure = _authors_counterbalance(angles)
    np.testing.assert_allclose(kr300.spring_torque(q)[:, 1], theirs, rtol=1e-12, atol=1e-9)
    assert 160e5 < pressure.min() < 170e5 and pressure.max() < 300e5  # the 160-200 bar the authors measured
    assert np.abs(theirs).max() > 4000.0  # thousands of N·m at joint 2
    # it holds the arm up: against gravity where the arm leans forward of the vertical (A2 = -90 deg)
    forward = np.array([0.0, math.radians(-30.0), math.radians(90.0), 0.0, 0.0, 0.0])
    gravity = kr300.rigid_inverse_dynamics(forward, np.zeros(6), np.zeros(6))[0, 1]
    assert np.sign(kr300.spring_torque(forward)[1]) == -np.sign(gravity)


def test_closed_loop_spring_kernel_gives_the_models_gas_torque(kr300):
    p = kr300.p_prior.copy()
    p[kr300.parameter_names.index("k_gas_scale")] = 0.8
    robot = kr300.with_parameters(p)
    block = spring_block(robot)
    for q2 in np.radians([-140.0, -95.0, -60.0, -5.0]):
        q = np.zeros(6)
        q[1] = q2
        assert _spring_torque_joint2(block.params, q2) == pytest.approx(robot.spring_torque(q)[1], rel=1e-13, abs=1e-9)


# --------------------------------------------------------------------------------------------
# the priors against the measured runs


def _run(name):
    """(q, qd, qdd, tau) of a run in model angles [rad], joint-side torques `act_torque_abs_nm` x u [N·m]."""
    mat = scipy.io.loadmat(DATA / f"run_{name}.mat", squeeze_me=True, struct_as_record=False)
    rec, para = mat["rec"], mat["para"]
    dt = float(np.median(np.diff(rec.time_cont)))
    q = np.radians(np.asarray(rec.act_pos_mot_deg, float).T) + CONTROLLER_ZERO
    b, a = butter(4, 10.0 / (0.5 / dt))  # zero-phase 10 Hz, below the arm's modes
    q = filtfilt(b, a, q, axis=0)
    qd = np.gradient(q, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    tau = (np.asarray(rec.act_torque_abs_nm, float) * np.asarray(para.u, float)[:, None]).T
    return q, qd, qdd, tau


def _relative_rms(robot, run):
    q, qd, qdd, tau = run
    residual = tau - robot.inverse_dynamics(q, qd, qdd)
    return np.sqrt(np.mean(residual**2, axis=0)) / np.sqrt(np.mean(tau**2, axis=0))


@pytest.mark.parametrize("name", ["A", "B"])
def test_priors_reproduce_the_measured_torques_and_joint_2_needs_the_counterbalance(kr300, name):
    """The authors' CAD model with friction and counterbalance leaves relative rms about .65 .40 .33
    .51 .57 .64 on run B (issue 28); the config's priors must do as well, joint 2 below 0.6, and
    without the counterbalance joint 2 must be far worse."""
    run = _run(name)
    with_gas = _relative_rms(kr300, run)
    without = _relative_rms(Robot(kr300.config.model_copy(update={"spring": None})), run)
    assert with_gas[1] < 0.6, with_gas
    assert np.all(with_gas < 0.7), with_gas
    assert without[1] > 1.5 * with_gas[1] and without[1] > 0.7, (with_gas, without)
    np.testing.assert_allclose(np.delete(without, 1), np.delete(with_gas, 1), rtol=1e-12)  # the spring acts on joint 2 only


# --------------------------------------------------------------------------------------------
# broken gas springs


def _config_with_spring(**changes):
    data = yaml.safe_load(KR300.read_text())
    spring = copy.deepcopy(data["spring"])
    for key, value in changes.items():
        if value is None:
            spring.pop(key, None)
        else:
            spring[key] = value
    data["spring"] = spring
    return data


@pytest.mark.parametrize("changes, message", [
    ({"gas_mass": None}, "a gas spring needs gas_mass"),
    ({"sigma0": 1500.0}, "sigma0 belong to the other spring kind"),
    ({"rod_diameter": 0.06}, "rod_diameter 0.06 m must be below piston_diameter"),
    ({"gas_volume": 0.0005}, "gas_volume 0.0005 m^3 must exceed the volume the piston sweeps"),
    ({"anchor_distance_link2": 0.8}, "must differ"),
    ({"temperature": "300 deg"}, "temperature"),
    ({"kind": "leaf"}, "slider_truss"),
    ({"polytropic_exponent": 2.0}, "less than or equal to 1.7"),
])
def test_broken_gas_spring_is_refused_with_a_specific_message(changes, message):
    with pytest.raises(ConfigError) as err:
        parse_robot_config(_config_with_spring(**changes), "kr300-broken.yaml")
    assert message in str(err.value) and "spring" in str(err.value)


def test_a_slider_truss_spring_still_needs_its_own_fields():
    data = yaml.safe_load(KR300.read_text())
    data["spring"] = {"point_link1": [0.0, 0.0, 0.1], "point_link2": [0.3, 0.0, 0.0], "sigma0": 1500.0}
    with pytest.raises(ConfigError, match="a slider_truss spring needs stiffness"):
        parse_robot_config(data, "kr300-broken.yaml")


def test_ltv_parameter_tensors_carry_the_gas_spring(kr300):
    """LTV tensors (thesis 5.4, 5.5) contracted with p give the linearisation's torque and stiffness,
    the gas spring's k_gas_scale -> (tau_gas, dtau_gas/dq2) included."""
    from rx90.model.ltv import perturbation as ltv

    q, qd, qdd = _states(kr300, 3, seed=5)
    tensors = ltv.parameter_tensors(kr300, q, qd, qdd)
    p = kr300.parameters[: ltv.n_rigid_parameters(kr300)]
    for k in range(3):
        lin = kr300.linearise(q[k], qd[k], qdd[k])
        np.testing.assert_allclose(tensors["T0"][k] @ p, lin.tau0, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(tensors["stiffness"][k] @ p, lin.stiffness, rtol=1e-9, atol=1e-5)
