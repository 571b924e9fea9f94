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


# --------------------------------------------------------------------------------------------
# generalised Maxwell-slip friction


def _site(**overrides):
    from rx90.virtual.gms import GmsSite

    settings = dict(stiffness=np.array([4e4, 2e4, 1e4, 5e3, 2e3]), limit=np.array([2.0, 2.0, 2.0, 1.5, 1.0]),
                    residual=0.08, stribeck_velocity=0.03, stribeck_power=1.6, lag_rate=300.0, viscous_kind=0,
                    viscous=(1.0, 3.0, 0.6), load_gain=0.1, max_torque=300.0)
    settings.update(overrides)
    return GmsSite(**settings)


def test_gms_steady_sliding_follows_its_stribeck_curve():
    """At constant velocity, once every element slips, F = W s(v) + f_v(v) (Al-Bender et al. 2005, eq. 6)."""
    from rx90.virtual.gms import simulate_displacement

    site = _site()
    dt = 2.5e-4
    for v in (-2.0, -0.01, 0.003, 0.05, 1.5):
        t = np.arange(int(0.6 / dt)) * dt
        torque = simulate_displacement(site, v * t, dt)
        assert torque[-1] == pytest.approx(float(site.steady_torque(v)), rel=1e-6)
    # the curve itself: static level at rest, Stribeck dip, viscous rise
    assert site.steady_torque(1e-6) == pytest.approx(site.static_torque, rel=1e-3)
    assert site.steady_torque(0.2) < site.steady_torque(1e-4) < site.steady_torque(5.0)


def test_gms_site_survives_its_truth_record():
    """from_dict(as_dict(site)) is the same site (the seam-ceiling study rebuilds the plant's curves from it)."""
    from rx90.virtual.gms import VISCOUS_BEARING, GmsSite

    for site in (_site(), _site(viscous_kind=VISCOUS_BEARING, viscous=(0.2, 0.3, 0.0), asperity_temperature=0.002)):
        back = GmsSite.from_dict(site.as_dict())
        v = np.geomspace(1e-4, 5.0, 30)
        assert np.array_equal(back.steady_torque(v), site.steady_torque(v))
        assert back.as_dict() == site.as_dict()


def test_gms_presliding_stiffness_and_return_point_memory():
    """Pre-sliding: dF/dx = sum k_i from rest; an inner loop closes on its reversal point (non-local memory):
    after 0 -> x1 -> x2 -> x1 the force equals that at the first x1, and further motion continues the
    virgin curve as if the inner loop had never happened."""
    from rx90.virtual.gms import simulate_displacement

    site = _site()
    dt = 2.5e-4
    v = 1e-4  # rad/s, far below the Stribeck velocity (s = 1)
    torque = simulate_displacement(site, np.arange(5) * 1e-7, dt)
    assert (torque[2] - torque[1]) / 1e-7 == pytest.approx(site.stiffness.sum(), rel=1e-9)

    def path(points):
        xs = [np.array([0.0])]
        for a, b in zip(points[:-1], points[1:]):
            n = max(2, int(abs(b - a) / (v * dt)))
            xs.append(np.linspace(a, b, n)[1:])
        return np.concatenate(xs)

    x1, x2, x3 = 4e-4, 1e-4, 8e-4
    with_loop = simulate_displacement(site, path([0.0, x1, x2, x1, x3]), dt)
    direct = simulate_displacement(site, path([0.0, x3]), dt)
    at_x1_first = simulate_displacement(site, path([0.0, x1]), dt)[-1]
    at_x1_again = simulate_displacement(site, path([0.0, x1, x2, x1]), dt)[-1]
    assert at_x1_again == pytest.approx(at_x1_first, rel=1e-3)
    assert with_loop[-1] == pytest.approx(direct[-1], rel=1e-3)
    # hysteresis: on the way back at x = (x1 + x2)/2 the force is lower than on the way out
    out = simulate_displacement(site, path([0.0, 0.5 * (x1 + x2)]), dt)[-1]
    back = simulate_displacement(site, path([0.0, x1, 0.5 * (x1 + x2)]), dt)[-1]
    assert back < out - 0.2


def test_gms_is_odd_and_load_and_temperature_laws_act():
    from rx90.virtual.gms import simulate_displacement

    site = _site()
    dt = 2.5e-4
    t = np.arange(2000) * dt
    plus = simulate_displacement(site, 0.02 * t, dt)
    minus = simulate_displacement(site, -0.02 * t, dt)
    assert np.allclose(plus, -minus, atol=1e-12)
    loaded = simulate_displacement(site, 0.02 * t, dt, load=150.0)
    assert loaded[-1] - plus[-1] == pytest.approx(site.static_torque * float(site.stribeck(0.02)) * 0.1 * 0.5**1.5,
                                                  rel=1e-6)
    warm = simulate_displacement(site, 1.0 * t, dt, temperature=40.0)
    cold = simulate_displacement(site, 1.0 * t, dt)
    assert warm[-1] < cold[-1]


# --------------------------------------------------------------------------------------------
# cabinet pieces and the closed loop


def test_catmull_rom_interpolator_reproduces_quadratics_and_set_points():
    from rx90.virtual.plant import catmull_rom

    period, sub = 0.004, 8
    t = np.arange(40) * period
    phi = np.column_stack([3.0 + 2.0 * t - 5.0 * t**2] * 6)
    table = catmull_rom(phi, period, sub, phid_ends=(np.full(6, 2.0), np.full(6, 2.0 - 10.0 * t[-1])))
    ts = np.arange(table.shape[0] - 1) / sub * period
    assert np.allclose(table[:-1, 0, 0], 3.0 + 2.0 * ts - 5.0 * ts**2, atol=1e-12)
    assert np.allclose(table[:-1, 1, 0], 2.0 - 10.0 * ts, atol=1e-9)
    assert np.allclose(table[:-1, 2, 0], -10.0, atol=1e-6)
    assert np.allclose(table[::sub, 0, 3], phi[:, 3])


def test_coloured_current_noise_has_the_configured_std_and_a_falling_spectrum():
    from rx90.virtual.plant import coloured_noise

    rate = 4000.0
    noise = coloured_noise(np.random.default_rng(5), 2**17, np.full(6, 0.003), rate)
    assert np.std(noise) == pytest.approx(0.003, rel=0.1)
    spectrum = np.abs(np.fft.rfft(noise[:, 0])) ** 2
    f = np.fft.rfftfreq(noise.shape[0], 1 / rate)
    low, high = spectrum[(f > 0.1) & (f < 2)].mean(), spectrum[(f > 500) & (f < 1500)].mean()
    assert low > 20 * high


@pytest.fixture(scope="module")
def this_robot(config):
    from rx90.virtual.robot import draw_robot

    return draw_robot(config)


def _drawn_spring_torque(arm, q2):
    """(de_c/dq2) sigma of this robot's spring, by its own geometry (finite difference of the length)."""
    from rx90.virtual.arm import dh_placement

    s = arm.spring

    def length(x):
        T12 = dh_placement(arm.alpha[1], arm.a[1], arm.theta_offset[1] + x, arm.d[1])
        return np.linalg.norm(T12[:3, :3] @ s["point_link2"] + T12[:3, 3] - s["point_link1"])

    h = 1e-6
    dl = (length(q2 + h) - length(q2 - h)) / (2 * h)
    return (s["sigma0"] + s["stiffness"] * (length(q2) - s["reference_length"])) * dl


def test_held_pose_current_carries_the_true_gravity(config, rx90b, this_robot):
    """Holding two poses, T^T K_true i equals Pinocchio's gravity with this robot's true link parameters
    (truth record, model order) plus its own spring: plant, rotors, controller and truth all agree.
    Tolerance 0.2 N·m + 1 %: the truth parameters are in this robot's frames, the model's kinematics
    differ by the drawn tenths of mm."""
    from rx90.virtual.plant import Plant

    plant = Plant(this_robot, {})
    truth = this_robot.truth_parameters()
    robot = rx90b.with_parameters(np.array([truth[n] for n in rx90b.parameter_names]))
    for q0 in (np.array([0.0, 0.3, -0.3, 0.0, 0.5, 0.0]), np.array([0.5, -0.6, 0.9, 1.0, -0.7, 0.3])):
        t = np.arange(126) / 250
        run = plant.run(t_ref=t, q_ref=np.repeat(q0[None], t.size, 0), seed=1, noise=False)
        assert run.emergency_stop is None
        torque = run.current[-200:].mean(0) @ (np.diag(this_robot.motor_constant) @ this_robot.gear_matrix)
        q = run.q[-200:].mean(0)
        expected = pin.computeGeneralizedGravity(robot.model, robot.data, q)
        expected[1] += _drawn_spring_torque(this_robot.arm, q[1])
        assert np.all(np.abs(torque - expected) < 0.2 + 0.01 * np.abs(expected)), (torque, expected)


def test_plant_tracks_and_is_deterministic(this_robot):
    """A slow multi-joint motion: tracked within a few mrad, no stop; same seed -> identical numbers."""
    from rx90.virtual.plant import Plant

    plant = Plant(this_robot, {})
    t = np.arange(int(1.5 * 250) + 1) / 250
    q0 = np.array([0.0, 0.3, -0.3, 0.0, 0.5, 0.0])
    shape = (0.5 * (1.0 - np.cos(2 * np.pi * 0.5 * t)))[:, None]  # from rest, smooth
    q_ref = q0 + shape * np.array([0.25, 0.15, 0.2, 0.3, 0.25, 0.4])
    a = plant.run(t_ref=t, q_ref=q_ref, seed=7)
    b = Plant(this_robot, {}).run(t_ref=t, q_ref=q_ref, seed=7)
    assert a.emergency_stop is None
    assert np.array_equal(a.current, b.current) and np.array_equal(a.phi, b.phi)
    reference = np.column_stack([np.interp(a.t, t, q_ref[:, j]) for j in range(6)])
    assert np.max(np.abs(a.q - reference)) < 5e-3
