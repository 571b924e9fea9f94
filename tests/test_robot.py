"""Robot model identities: regressor = inverse dynamics, Toolbox agreement, linearisation, spring, energy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rx90.model.arm.robot import frame_change_matrix, inertial_parameters


def random_states(robot, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(robot.config.limits.q_min), np.asarray(robot.config.limits.q_max)
    q = rng.uniform(lo, hi, size=(n, 6))
    qd = rng.uniform(-1.0, 1.0, size=(n, 6)) * np.asarray(robot.config.limits.qd_max) * 0.5
    qdd = rng.uniform(-1.0, 1.0, size=(n, 6)) * np.asarray(robot.config.limits.qdd_max)
    return q, qd, qdd


@pytest.mark.parametrize("name", ["rx90b", "puma560"])
@pytest.mark.parametrize("friction", [True, False])
def test_regressor_times_parameters_is_inverse_dynamics(name, friction, request):
    robot = request.getfixturevalue(name)
    q, qd, qdd = random_states(robot, 50, seed=1)
    Y = robot.regressor(q, qd, qdd)
    p = robot.p_prior.copy()
    if not friction:
        p[[g == "friction" for g in robot.parameter_groups]] = 0.0
    tau = robot.inverse_dynamics(q, qd, qdd, friction=friction)
    predicted = (Y @ p).reshape(-1, 6)
    scale = np.abs(tau).max()
    assert np.abs(predicted - tau).max() <= 1e-10 * scale
    assert Y.shape == (6 * 50, robot.n_parameters)


@pytest.mark.parametrize("name", ["rx90b", "puma560"])
def test_presliding_regressor_is_inverse_dynamics(name, request):
    """With the configured LuGre pre-sliding along a smooth motion: Y(φ) p == ID(φ); sliding -> switching."""
    robot = request.getfixturevalue(name)
    t = np.arange(1000) / 250.0
    w = 2 * np.pi * np.array([0.25, 0.5, 0.75, 0.5, 0.25, 0.75])  # whole periods in 4 s
    amplitude = np.array([0.6, 0.3, 0.4, 0.8, 0.6, 1.0])
    q = amplitude * np.sin(w * t[:, None])
    qd = amplitude * w * np.cos(w * t[:, None])
    qdd = -amplitude * w**2 * np.sin(w * t[:, None])
    phi = robot.presliding_factor(q, qd, qdd, 250.0, periodic=True)
    assert phi.shape == (t.size, len(robot.friction.model_keys))
    tau = robot.inverse_dynamics(q, qd, qdd, presliding=phi)
    predicted = (robot.regressor(q, qd, qdd, presliding=phi) @ robot.p_prior).reshape(-1, 6)
    assert np.abs(predicted - tau).max() <= 1e-10 * np.abs(tau).max()
    switching = robot.inverse_dynamics(q, qd, qdd)
    velocity = qd @ robot.friction.coupling_matrix.T
    sliding = np.all(np.abs(velocity) > 0.3, axis=1)
    reversal = np.any(np.abs(velocity) < 0.01, axis=1)
    difference = np.abs(tau - switching) / np.asarray(robot.max_joint_torque)
    assert difference[sliding].max() < 1e-3  # the same friction in sliding
    assert difference[reversal].max() > 1e-3  # and a different one at the reversals


def test_rx90b_parameter_vector_is_the_thesis_order(rx90b):
    names = rx90b.parameter_names
    assert len(names) == 82  # thesis (4.30)
    assert names[:10] == ["m1", "msx1", "msy1", "msz1", "Jxx1", "Jyy1", "Jzz1", "Jxy1", "Jxz1", "Jyz1"]
    assert names[60:66] == [f"Jm{k}" for k in range(1, 7)]
    assert names[66:68] == ["sigma0", "k_c"]
    assert names[68:] == [
        "T_aBL_1", "c_v_1", "T_aBL_2", "c_v_2", "T_aBL_3", "c_v_3", "T_aBL_4", "c_v_4",
        "T_aBL_5(a)", "c_v_5(a)", "T_aBL_6(b)", "T_vl_6(b)", "T_aBL_7(c)", "c_v_7(c)",
    ]  # thesis (4.28)
    # link 6 carries the 4.12 kg laser head
    assert rx90b.p_prior[50] == pytest.approx(0.30 + 4.12)


def test_with_parameters_round_trips(rx90b):
    p = rx90b.p_prior * np.linspace(0.9, 1.1, rx90b.n_parameters)
    other = rx90b.with_parameters(p)
    np.testing.assert_allclose(other.parameters, p, rtol=1e-12, atol=1e-12)
    q, qd, qdd = random_states(rx90b, 5, seed=2)
    np.testing.assert_allclose(
        (rx90b.regressor(q, qd, qdd) @ p).reshape(-1, 6), other.inverse_dynamics(q, qd, qdd), rtol=1e-10, atol=1e-9
    )


def test_frame_change_matches_steiner():
    rng = np.random.default_rng(3)
    mass, com = 2.5, rng.normal(size=3) * 0.1
    A = rng.normal(size=(3, 3))
    inertia_com = A @ A.T * 0.01
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=4).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 0.2
    p_b = inertial_parameters(mass, com, inertia_com)
    direct = inertial_parameters(mass, T[:3, :3] @ com + T[:3, 3], T[:3, :3] @ inertia_com @ T[:3, :3].T)
    np.testing.assert_allclose(frame_change_matrix(T) @ p_b, direct, atol=1e-12)


def test_puma560_agrees_with_robotics_toolbox(puma560):
    rtb = pytest.importorskip("roboticstoolbox", reason="Robotics Toolbox is the independent reference (test extra)")
    reference = rtb.models.DH.Puma560().nofriction(True, True)
    q, qd, qdd = random_states(puma560, 100, seed=5)
    ours_fk = puma560.fk(q)
    ours_tau = puma560.inverse_dynamics(q, qd, qdd, friction=False)
    for k in range(100):
        np.testing.assert_allclose(ours_fk[k], reference.fkine(q[k]).A, atol=1e-9)
        ref_tau = reference.rne(q[k], qd[k], qdd[k])
        np.testing.assert_allclose(ours_tau[k], ref_tau, atol=1e-9 * max(1.0, np.abs(ref_tau).max()))


def _central(f, x, h):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def _rel_err(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


@pytest.mark.parametrize("name", ["rx90b", "puma560"])
def test_linearise_matches_finite_differences(name, request):
    robot = request.getfixturevalue(name)
    q, qd, qdd = (x[0] for x in random_states(robot, 1, seed=6))
    lin = robot.linearise(q, qd, qdd)
    tau = lambda q_, qd_, qdd_: robot.inverse_dynamics(q_, qd_, qdd_, friction=False)
    assert _rel_err(lin.stiffness, _central(lambda x: tau(x, qd, qdd), q, 1e-6)) < 1e-6
    assert _rel_err(lin.damping, _central(lambda x: tau(q, x, qdd), qd, 1e-6)) < 1e-6
    assert _rel_err(lin.mass, _central(lambda x: tau(q, qd, x), qdd, 1e-3)) < 1e-6
    np.testing.assert_allclose(lin.tau0, tau(q, qd, qdd), rtol=1e-12, atol=1e-9)
    # tip: first derivative against the TCP position and orientation
    J_pos = _central(lambda x: robot.fk(x)[:3, 3], q, 1e-6)
    assert _rel_err(lin.tip_jacobian[:3], J_pos) < 1e-6
    R0 = robot.fk(q)[:3, :3]

    def rotation_vector(x):
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(robot.fk(x)[:3, :3] @ R0.T).as_rotvec()

    assert _rel_err(lin.tip_jacobian[3:], _central(rotation_vector, q, 1e-6)) < 1e-6
    # second derivative against the Jacobian
    H_fd = _central(lambda x: robot.jacobian(x), q, 1e-6)  # (6, 6, 6): [row, j, i]
    assert _rel_err(lin.tip_hessian, np.transpose(H_fd, (0, 2, 1))) < 1e-6


def test_spring_torque_is_gradient_of_its_energy(rx90b):
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = rng.uniform(rx90b.config.limits.q_min, rx90b.config.limits.q_max)
        grad = _central(lambda x: np.atleast_1d(rx90b.spring_energy(x)), q, 1e-6)[0]
        np.testing.assert_allclose(rx90b.spring_torque(q), grad, rtol=1e-7, atol=1e-7)
    # the spring balances gravity at least partly: it pushes the tilted arm back up
    tilted = np.array([0.0, 0.8, 0.0, 0.0, 0.0, 0.0])
    gravity = rx90b.rigid_inverse_dynamics(tilted, np.zeros(6), np.zeros(6))[0, 1]
    assert np.sign(rx90b.spring_torque(tilted)[1]) == -np.sign(gravity)


@pytest.mark.parametrize("name", ["rx90b", "puma560"])
def test_forward_dynamics_inverts_inverse_dynamics(name, request):
    robot = request.getfixturevalue(name)
    q, qd, qdd = random_states(robot, 10, seed=8)
    tau = robot.inverse_dynamics(q, qd, qdd, friction=False)
    np.testing.assert_allclose(robot.forward_dynamics(q, qd, tau), qdd, rtol=1e-8, atol=1e-8)


def test_frictionless_arm_conserves_energy(rx90b):
    """The uncontrolled, frictionless arm (rotors, spring, gravity) conserves energy over 2 s."""
    q0 = np.array([0.3, 0.5, -0.6, 0.4, 0.7, -0.2])

    def rhs(_, x):
        return np.concatenate([x[6:], rx90b.forward_dynamics(x[:6], x[6:], np.zeros(6))])

    sol = solve_ivp(rhs, (0.0, 2.0), np.concatenate([q0, np.zeros(6)]), method="DOP853", rtol=1e-11, atol=1e-12)
    energy = np.array([rx90b.kinetic_energy(x[:6], x[6:]) + rx90b.potential_energy(x[:6]) for x in sol.y.T])
    swing = np.abs(sol.y[:6] - q0[:, None]).max()
    assert swing > 0.1  # it really moved
    kinetic_peak = max(rx90b.kinetic_energy(x[:6], x[6:]) for x in sol.y.T)
    assert np.abs(energy - energy[0]).max() <= 1e-6 * kinetic_peak


def test_rotor_inertia_is_coupled(rx90b):
    R = rx90b.rotor_inertia()
    assert R[4, 5] != 0.0 and R[4, 5] == R[5, 4]  # the 5-6 coupling of thesis (2.3)
    np.testing.assert_allclose(np.diag(R)[:4], np.array(rx90b.config.drive.gear_ratio[:4]) ** 2 * rx90b.motor_inertia[:4])


@pytest.mark.parametrize("name", ["rx90b", "puma560"])
def test_ik_of_shipped_robots_reproduces_the_pose(name, request):
    """FK(IK(x)) = x with the configured tool and limits, and the generating q is among the solutions."""
    from rx90.model.arm.kinematics import pose_error

    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(9)
    lo, hi = np.asarray(robot.config.limits.q_min), np.asarray(robot.config.limits.q_max)
    for q in rng.uniform(lo, hi, size=(200, 6)):
        target = robot.fk(q)
        solutions = robot.ik(target)
        assert solutions
        for sol in solutions:
            dp, dr = pose_error(robot.fk(sol.q), target)
            assert dp < 1e-9 and dr < 1e-9
        wrapped = [np.angle(np.exp(1j * (sol.q - q))) for sol in solutions]
        assert min(np.abs(w).max() for w in wrapped) < 1e-8


def _structural_rank(robot, seed=0, n=300):
    q, qd, qdd = random_states(robot, n, seed)
    Y = robot.regressor(q, qd, qdd)
    norms = np.linalg.norm(Y, axis=0)
    zero = [name for name, v in zip(robot.parameter_names, norms) if v < 1e-9]
    s = np.linalg.svd(Y[:, norms >= 1e-9] / norms[norms >= 1e-9], compute_uv=False)
    return int((s > s[0] * 1e-9).sum()), zero


def test_rx90b_regressor_rank_is_the_thesis_55(rx90b):
    """Thesis 4.4.2: 55 of the 82 parameters are identifiable (in combinations)."""
    rank, zero = _structural_rank(rx90b)
    assert rank == 55
    # no column at all: link 1 only turns about the vertical axis, link 2's m and msz act along its axis
    assert zero == ["m1", "msx1", "msy1", "msz1", "Jxx1", "Jyy1", "Jxy1", "Jxz1", "Jyz1", "m2", "msz2"]


def test_puma560_regressor_rank(puma560):
    rank, zero = _structural_rank(puma560)
    assert rank == 58  # 36 inertial base parameters + 4 motor + 18 friction (classic, asymmetric)
    assert len(zero) == 9
