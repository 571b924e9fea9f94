"""The virtual robot's own plant (rx90.virtual.arm, .gms, .plant) against independent references.

The plant is MuJoCo; the model is Pinocchio. Only tests may import both: here MuJoCo's inverse
dynamics of the rigid arm is checked against Pinocchio's RNEA of the model built from the same
config (two independent implementations of one data sheet), and the frictionless, uncontrolled
plant (rotors, elastic transmissions, spring) against energy conservation.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from rx90.config import load_robot_config
from rx90.virtual.arm import ArmModel, ArmSpec, carried_link_parameters

from conftest import RX90B


@pytest.fixture(scope="module")
def config():
    return load_robot_config(RX90B)


def test_rigid_arm_inverse_dynamics_matches_pinocchio_rnea(config, rx90b):
    """mj_inverse of the rigid MuJoCo arm (no rotors, no spring) == the model's RNEA, to 1e-9 N·m."""
    arm = ArmModel.build(ArmSpec.from_config(config), rotors=False, spring=False)
    rng = np.random.default_rng(3)
    d = arm.data
    for _ in range(10):
        q, qd, qdd = rng.uniform(-2.5, 2.5, 6), rng.uniform(-3, 3, 6), rng.uniform(-10, 10, 6)
        d.qpos[arm.q_adr], d.qvel[arm.qd_adr], d.qacc[arm.qd_adr] = q, qd, qdd
        mujoco.mj_inverse(arm.model, d)
        expected = pin.rnea(rx90b.model, rx90b.data, q, qd, qdd)
        assert np.max(np.abs(d.qfrc_inverse[arm.qd_adr] - expected)) < 1e-9 * max(1.0, np.max(np.abs(expected)))
        mujoco.mj_kinematics(arm.model, d)
        assert np.allclose(arm.tcp_pose(), rx90b.fk(q), atol=1e-12)


def test_carried_parameters_give_the_plant_gravity(config, rx90b):
    """The true link parameters (bodies + head + carried rotors) reproduce the full plant's gravity torques.

    Pinocchio's generalised gravity with those 60 parameters == MuJoCo's bias force of the plant with
    rotors at rest and undeflected transmissions, minus the spring's torque (which the spring's own
    tendon gives): an independent check of the frames and of the rotors' carried mass.
    """
    spec = ArmSpec.from_config(config)
    arm = ArmModel.build(spec, spring=False)
    params = carried_link_parameters(spec)
    p = np.concatenate([params, rx90b.parameters[60:]])
    robot = rx90b.with_parameters(p)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q = rng.uniform(-2, 2, 6)
        arm.set_state(q)
        mujoco.mj_rne(arm.model, arm.data, 0, arm.data.qfrc_bias)
        bias = arm.data.qfrc_bias[arm.qd_adr]
        expected = pin.computeGeneralizedGravity(robot.model, robot.data, q)
        assert np.allclose(bias, expected, atol=1e-9)


def test_spring_tendon_is_the_configured_slider_truss(config, rx90b):
    """The spatial tendon's joint-2 torque equals (de_c/dq2) (sigma0 + k_c e_c) of thesis (4.14).

    The model writes it as a load on the left of tau = M q'' + ... + spring; MuJoCo's passive force
    acts on the arm: the same torque with the opposite sign."""
    spec = ArmSpec.from_config(config)
    arm = ArmModel.build(spec)
    for q2 in (-0.8, 0.0, 0.4, 1.1):
        q = np.array([0.3, q2, -0.2, 0.0, 0.5, 0.0])
        arm.set_state(q)
        mujoco.mj_passive(arm.model, arm.data)
        torque = arm.data.qfrc_passive[arm.qd_adr]
        assert -torque[1] == pytest.approx(rx90b.spring_torque(q)[1], rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("integrator,steps", [("RK4", (1e-4, 5e-5)), ("implicitfast", (5e-5, 2.5e-5))])
def test_frictionless_uncontrolled_plant_conserves_energy(config, integrator, steps):
    """Rotors + elastic transmissions + spring + gravity, no friction, no damping, no control: energy is
    conserved, and its drift shrinks with the step (RK4: 4th order; implicitfast: 1st order)."""
    spec = ArmSpec.from_config(config, stiffness=[6e5, 5e5, 2e5, 2e4, 1e4, 5e3], damping=np.zeros(6))
    drifts = []
    for h in steps:
        arm = ArmModel.build(spec, timestep=h, integrator=integrator, energy=True)
        arm.set_state(np.array([0.1, 0.5, -0.3, 0.2, 0.4, 0.1]), qd=np.array([0.5, -0.5, 0.8, 1.0, 1.0, 2.0]))
        e0 = arm.energy()
        worst = 0.0
        for _ in range(int(round(0.3 / h))):
            mujoco.mj_step(arm.model, arm.data)
            worst = max(worst, abs(arm.energy() - e0))
        drifts.append(worst / e0)
    limit = 1e-9 if integrator == "RK4" else 3e-5
    assert drifts[0] < limit
    assert drifts[1] < drifts[0] * (0.2 if integrator == "RK4" else 0.6)
