"""Kinematics: forward kinematics against independent references, closed-form IK identities,
branch-following along paths and the errors a user sees.

Physics identities, not snapshots (DESIGN.md "Tests"): FK(IK(x)) = x for every solution, the
generating joint vector is among the solutions, PUMA 560 FK equals Robotics Toolbox's, a chain
regrouped from standard DH equals the standard-DH product written out here.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from rx90.errors import Rx90Error
from rx90.model.arm.kinematics import (
    CONFIGURATIONS,
    DHChain,
    arm_configuration,
    fk,
    ik,
    ik_array,
    ik_path,
    joint_frames,
    link_frames,
    pose_error,
    wrist_centre,
)

DEG = math.pi / 180.0
POSE_TOL_M = 1e-9
POSE_TOL_RAD = 1e-9

# --------------------------------------------------------------------------------------------
# the two shipped robots (the configs supply the real tool; tests use a 0.25 m one on the RX90)

RX90_TOOL_OFFSET_M = 0.25
RX90_UPPER_ARM_M = 0.45
RX90_FOREARM_M = 0.45
RX90_BASE_HEIGHT_M = 0.42
RX90_FLANGE_M = 0.085


def translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def rx90_chain(T_flange_tool=None, **limits) -> DHChain:
    """Staubli RX90B, modified DH (SYMORO+ RX90 sample), q = 0 the upright candle."""
    return DHChain(
        alpha=[0.0, math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2],
        a=[0.0, 0.0, RX90_UPPER_ARM_M, 0.0, 0.0, 0.0],
        d=[RX90_BASE_HEIGHT_M, 0.0, 0.0, RX90_FOREARM_M, 0.0, RX90_FLANGE_M],
        theta_offset=[0.0, math.pi / 2, -math.pi / 2, 0.0, 0.0, 0.0],
        T_flange_tool=translation(0.0, 0.0, RX90_TOOL_OFFSET_M) if T_flange_tool is None else T_flange_tool,
        q_min=limits.get("q_min", np.array([-160.0, -137.5, -142.5, -270.0, -105.0, -270.0]) * DEG),
        q_max=limits.get("q_max", np.array([160.0, 137.5, 142.5, 270.0, 120.0, 270.0]) * DEG),
    )


# Robotics Toolbox for Python's DHRobot Puma560 (standard DH; d1 = 0.67183 m = 26.45 in)
PUMA_ALPHA = [math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0]
PUMA_A = [0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0]
PUMA_D = [0.67183, 0.0, 0.15005, 0.4318, 0.0, 0.0]
PUMA_QLIM_DEG = np.array([[-160.0, -45.0, -225.0, -110.0, -100.0, -266.0], [160.0, 225.0, 45.0, 170.0, 100.0, 266.0]])
PUMA_SHOULDER_OFFSET_M = 0.15005  # lateral offset of the wrist centre from axis 1 (d3)


def puma560_chain() -> DHChain:
    return DHChain.from_standard_dh(
        PUMA_ALPHA, PUMA_A, PUMA_D, np.zeros(6), q_min=PUMA_QLIM_DEG[0] * DEG, q_max=PUMA_QLIM_DEG[1] * DEG
    )


RX90 = rx90_chain()
PUMA = puma560_chain()
ROBOTS = {"rx90b": (RX90, 0.0), "puma560": (PUMA, PUMA_SHOULDER_OFFSET_M)}


def angle_difference(q_a, q_b) -> np.ndarray:
    """Elementwise difference wrapped into [-pi, pi)."""
    return np.remainder(np.asarray(q_a) - np.asarray(q_b) + math.pi, 2 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# forward kinematics


def test_rx90_zero_is_the_upright_candle():
    chain = rx90_chain(T_flange_tool=np.eye(4))
    T_world_flange = fk(chain, np.zeros(6))
    expected_height = RX90_BASE_HEIGHT_M + RX90_UPPER_ARM_M + RX90_FOREARM_M + RX90_FLANGE_M
    np.testing.assert_allclose(T_world_flange[:3, 3], [0.0, 0.0, expected_height], atol=1e-15)
    np.testing.assert_allclose(T_world_flange[:3, 2], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(wrist_centre(chain, np.zeros(6)), [0.0, 0.0, expected_height - RX90_FLANGE_M], atol=1e-15)
    # every joint origin on the z axis
    np.testing.assert_allclose(joint_frames(chain, np.zeros(6))[:, :2, 3], 0.0, atol=1e-15)
    # and the tool sits 0.25 m beyond the flange
    np.testing.assert_allclose(fk(RX90, np.zeros(6))[2, 3], expected_height + RX90_TOOL_OFFSET_M, atol=1e-15)


def test_puma_data_are_the_robotics_toolbox_data():
    rtb = pytest.importorskip("roboticstoolbox")
    puma = rtb.models.DH.Puma560()
    for j, link in enumerate(puma.links):
        assert not link.mdh
        assert link.alpha == pytest.approx(PUMA_ALPHA[j], abs=1e-15)
        assert link.a == pytest.approx(PUMA_A[j], abs=1e-12)
        assert link.d == pytest.approx(PUMA_D[j], abs=1e-12)
        assert link.offset == 0.0
    np.testing.assert_allclose(puma.qlim, PUMA_QLIM_DEG * DEG, atol=1e-12)
    np.testing.assert_array_equal(puma.base.A, np.eye(4))
    np.testing.assert_array_equal(puma.tool.A, np.eye(4))


def test_puma_fk_matches_robotics_toolbox():
    rtb = pytest.importorskip("roboticstoolbox")
    puma = rtb.models.DH.Puma560()
    rng = np.random.default_rng(560)
    q = rng.uniform(PUMA.q_min, PUMA.q_max, size=(100, 6))
    T_ours = fk(PUMA, q)  # identity tool, like the Toolbox's default
    for i in range(len(q)):
        np.testing.assert_allclose(T_ours[i], puma.fkine(q[i]).A, atol=1e-9, rtol=0)


def test_fk_is_vectorised_over_leading_axes():
    rng = np.random.default_rng(1)
    q = rng.uniform(RX90.q_min, RX90.q_max, size=(3, 4, 6))
    T = fk(RX90, q)
    assert T.shape == (3, 4, 4, 4)
    assert joint_frames(RX90, q).shape == (3, 4, 6, 4, 4)
    np.testing.assert_allclose(T[2, 1], fk(RX90, q[2, 1]), atol=0)


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _rot_x(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _standard_dh_frames(alpha, a, d, theta_offset, T_world_base, q):
    """Reference: world poses of standard-DH link frames, prod_j Rz(th_j) Tz(d_j) Tx(a_j) Rx(al_j)."""
    frames = []
    T = T_world_base.copy()
    for j in range(6):
        T = T @ _rot_z(q[j] + theta_offset[j]) @ translation(0, 0, d[j]) @ translation(a[j], 0, 0) @ _rot_x(alpha[j])
        frames.append(T)
    return np.array(frames)


def _random_transform(rng) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return T


def test_standard_dh_regrouping_equals_standard_product():
    rng = np.random.default_rng(7)
    for _ in range(5):
        alpha = rng.uniform(-math.pi, math.pi, 6)
        a = rng.uniform(-0.5, 0.5, 6)
        d = rng.uniform(-0.5, 0.5, 6)
        theta_offset = rng.uniform(-math.pi, math.pi, 6)
        T_world_base = _random_transform(rng)
        T_stdflange_tool = _random_transform(rng)
        chain = DHChain.from_standard_dh(
            alpha, a, d, theta_offset, T_world_base, T_stdflange_tool, require_closed_form_ik=False
        )
        assert chain.convention == "standard"
        for q in rng.uniform(-math.pi, math.pi, size=(20, 6)):
            reference = _standard_dh_frames(alpha, a, d, theta_offset, T_world_base, q)
            np.testing.assert_allclose(link_frames(chain, q), reference, atol=1e-12)
            np.testing.assert_allclose(fk(chain, q), reference[5] @ T_stdflange_tool, atol=1e-12)
            # joint frame j has its z on axis j: same origin-line and z axis as standard frame j-1 moved by d_j
            np.testing.assert_allclose(joint_frames(chain, q) @ chain.T_joint_link, reference, atol=1e-12)


def test_modified_chain_links_are_joint_frames():
    assert RX90.convention == "modified"
    np.testing.assert_array_equal(RX90.T_joint_link, np.broadcast_to(np.eye(4), (6, 4, 4)))
    q = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6])
    np.testing.assert_array_equal(link_frames(RX90, q), joint_frames(RX90, q))


def test_pose_error_resolves_tiny_rotations():
    T = _random_transform(np.random.default_rng(3))
    T_rotated = T @ _rot_z(1e-11) @ translation(3e-10, 4e-10, 0.0)
    position_error, angle_error = pose_error(T, T_rotated)
    assert position_error == pytest.approx(5e-10, rel=1e-5)
    assert angle_error == pytest.approx(1e-11, rel=1e-4)
    assert pose_error(T, T @ _rot_x(2.5))[1] == pytest.approx(2.5, abs=1e-14)


# --------------------------------------------------------------------------------------------
# structure checks


@pytest.mark.parametrize(
    ("change", "condition"),
    [
        (("alpha", 1, 0.3), "axis 1 perpendicular to axis 2"),
        (("alpha", 2, 0.3), "axes 2 and 3 parallel"),
        (("a", 4, 0.05), "axes 4 and 5 intersect"),
        (("a", 5, 0.05), "axes 5 and 6 intersect"),
        (("d", 4, 0.05), "axes 4, 5, 6 meet in one point"),
        (("alpha", 4, 1.0), "wrist axes 4 and 5 perpendicular"),
        (("alpha", 5, 1.0), "wrist axes 5 and 6 perpendicular"),
    ],
)
def test_non_puma_chain_is_refused_naming_the_condition(change, condition):
    name, index, value = change
    parameters = {"alpha": RX90.alpha.copy(), "a": RX90.a.copy(), "d": RX90.d.copy()}
    parameters[name][index] = value
    with pytest.raises(Rx90Error, match=re.escape(condition)):
        DHChain(theta_offset=RX90.theta_offset, **parameters)
    fk_only = DHChain(theta_offset=RX90.theta_offset, require_closed_form_ik=False, **parameters)
    assert fk(fk_only, np.zeros(6)).shape == (4, 4)
    with pytest.raises(Rx90Error, match=re.escape(condition)):
        ik(fk_only, np.eye(4))


def test_bad_shapes_are_refused():
    with pytest.raises(Rx90Error, match="6 entries"):
        DHChain(alpha=[0.0] * 5, a=[0.0] * 6, d=[0.0] * 6, theta_offset=[0.0] * 6, require_closed_form_ik=False)
    with pytest.raises(Rx90Error, match="rigid transform"):
        rx90_chain(T_flange_tool=np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(Rx90Error, match="q_min <= q_max"):
        rx90_chain(q_min=np.ones(6), q_max=np.zeros(6))


# --------------------------------------------------------------------------------------------
# inverse kinematics


def _singularity_clearances(chain: DHChain, shoulder_offset: float, q: np.ndarray):
    """Independent of the solver: |sin q5|, distance of the wrist centre from the shoulder-
    singular cylinder around axis 1 [m], |sin| of the elbow angle (upper arm vs forearm projected
    normal to axis 2)."""
    frames = joint_frames(chain, q)
    centre = frames[..., 4, :3, 3]
    radial = np.sqrt(np.maximum(centre[..., 0] ** 2 + centre[..., 1] ** 2 - shoulder_offset**2, 0.0))
    axis2 = frames[..., 1, :3, 2]
    upper_arm = frames[..., 2, :3, 3] - frames[..., 1, :3, 3]
    forearm = centre - frames[..., 2, :3, 3]
    upper_arm -= np.sum(upper_arm * axis2, -1, keepdims=True) * axis2
    forearm -= np.sum(forearm * axis2, -1, keepdims=True) * axis2
    cross = np.linalg.norm(np.cross(upper_arm, forearm), axis=-1)
    elbow_sin = cross / (np.linalg.norm(upper_arm, axis=-1) * np.linalg.norm(forearm, axis=-1))
    return np.abs(np.sin(q[..., 4])), radial, elbow_sin


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_ik_of_random_poses(robot):
    chain, shoulder_offset = ROBOTS[robot]
    rng = np.random.default_rng(2024)
    q_generating = rng.uniform(chain.q_min, chain.q_max, size=(1000, 6))
    T_world_tool = fk(chain, q_generating)
    solutions = ik_array(chain, T_world_tool)
    assert solutions.q.shape == (1000, 8, 6)
    assert np.all(solutions.reachable)

    # every solution reproduces the pose
    position_error, angle_error = pose_error(fk(chain, solutions.q), T_world_tool[:, None])
    assert position_error.max() < POSE_TOL_M
    assert angle_error.max() < POSE_TOL_RAD

    # the generating q is among the 8 (modulo 2 pi), with the label arm_configuration gives it
    distance = np.abs(angle_difference(solutions.q, q_generating[:, None])).max(axis=-1)  # (1000, 8)
    assert distance.min(axis=1).max() < 1e-8
    for i in range(0, 1000, 50):
        assert CONFIGURATIONS[int(np.argmin(distance[i]))] == arm_configuration(chain, q_generating[i])

    # away from singularities the 8 are distinct
    wrist_sin, radial, elbow_sin = _singularity_clearances(chain, shoulder_offset, q_generating)
    regular = (wrist_sin > 1e-3) & (radial > 1e-3) & (elbow_sin > 1e-3)
    assert regular.mean() > 0.9
    pairwise = np.abs(angle_difference(solutions.q[:, :, None], solutions.q[:, None, :])).max(axis=-1)
    pairwise[:, np.arange(8), np.arange(8)] = np.inf
    assert pairwise[regular].min() > 1e-6

    # limit flags agree with the limits, and the list API agrees with the arrays
    assert np.array_equal(solutions.within_limits, chain.within_limits(solutions.q))
    for i in range(0, 1000, 100):
        listed = ik(chain, T_world_tool[i], within_limits=False)
        assert [s.config_index for s in listed] == list(range(8))
        inside = ik(chain, T_world_tool[i])
        assert [s.config_index for s in inside] == list(np.flatnonzero(solutions.within_limits[i]))
        for solution in inside:
            assert chain.within_limits(solution.q)
            assert (solution.shoulder, solution.elbow, solution.wrist) == CONFIGURATIONS[solution.config_index]


def test_ik_labels_match_robotics_toolbox_ikine_a():
    rtb = pytest.importorskip("roboticstoolbox")
    puma = rtb.models.DH.Puma560()
    rng = np.random.default_rng(11)
    letters = {"right": "r", "left": "l", "up": "u", "down": "d", "noflip": "n", "flip": "f"}
    for q in rng.uniform(PUMA.q_min, PUMA.q_max, size=(15, 6)):
        T_world_tool = fk(PUMA, q)
        for solution in ik(PUMA, T_world_tool, within_limits=False):
            config = letters[solution.shoulder] + letters[solution.elbow] + letters[solution.wrist]
            reference = puma.ikine_a(T_world_tool, config)
            assert reference.success
            np.testing.assert_allclose(angle_difference(solution.q, reference.q), 0.0, atol=1e-9)


def test_fk_of_ik_is_identity_for_cartesian_poses():
    """Poses drawn in Cartesian space (not from FK): each solution found reproduces the pose."""
    rng = np.random.default_rng(5)
    solved = 0
    for _ in range(300):
        T_world_tool = _random_transform(rng)
        T_world_tool[:3, 3] = rng.uniform([-1.0, -1.0, 0.0], [1.0, 1.0, 1.6])
        try:
            solutions = ik(RX90, T_world_tool, within_limits=False)
        except Rx90Error as error:
            assert "unreachable" in str(error)
            continue
        solved += 1
        for solution in solutions:
            position_error, angle_error = pose_error(fk(RX90, solution.q), T_world_tool)
            assert position_error < POSE_TOL_M and angle_error < POSE_TOL_RAD
    assert solved > 100


def test_ik_at_the_wrist_singularity_uses_the_supplied_q4():
    q = np.array([0.4, -0.6, 1.1, 0.9, 0.0, -0.3])  # q5 = 0: axes 4 and 6 aligned
    T_world_tool = fk(RX90, q)
    q4_hint = 0.7
    solutions = ik(RX90, T_world_tool, within_limits=False, q4_singular=q4_hint)
    assert len(solutions) == 8
    generating_arm = arm_configuration(RX90, q)[:2]
    for solution in solutions:
        # the generating arm branch has q5 = 0 (and, with no shoulder offset, its shoulder mirror)
        if (solution.shoulder, solution.elbow) == generating_arm:
            assert solution.singular
        position_error, angle_error = pose_error(fk(RX90, solution.q), T_world_tool)
        assert position_error < POSE_TOL_M and angle_error < POSE_TOL_RAD
        if not solution.singular:
            continue
        expected_q4 = q4_hint if solution.wrist == "noflip" else q4_hint - math.pi
        assert solution.q[3] == pytest.approx(expected_q4, abs=1e-12)
    # the generating q's q4 + q6 (the determined combination on the RX90) is recovered
    matching = [s for s in solutions if (s.shoulder, s.elbow) == generating_arm and s.wrist == "noflip"]
    assert angle_difference(matching[0].q[3] + matching[0].q[5], q[3] + q[5]) == pytest.approx(0.0, abs=1e-12)
    assert not all(s.singular for s in solutions)
    assert not any(s.singular for s in ik(RX90, fk(RX90, q + [0, 0, 0, 0, 1e-3, 0]), within_limits=False))


def test_ik_returns_the_representative_closest_to_zero():
    q = np.array([0.2, -0.5, 1.2, 200 * DEG, 0.6, -250 * DEG])  # q4, q6 beyond +-180 deg
    solutions = ik(RX90, fk(RX90, q))
    same_branch = [s for s in solutions if (s.shoulder, s.elbow, s.wrist) == arm_configuration(RX90, q)]
    assert len(same_branch) == 1
    np.testing.assert_allclose(same_branch[0].q, q - [0, 0, 0, 2 * math.pi, 0, -2 * math.pi], atol=1e-9)


def test_ik_wraps_into_the_joint_range():
    """PUMA q3 range is [-225, 45] deg: angles outside [-180, 180) must come back inside it."""
    q = np.array([0.3, 2.0, -200 * DEG, 0.1, 0.5, 0.2])
    solutions = ik(PUMA, fk(PUMA, q))
    assert any(np.allclose(s.q, q, atol=1e-9) for s in solutions)
    assert all(PUMA.within_limits(s.q) for s in solutions)


def test_unreachable_pose_raises():
    with pytest.raises(Rx90Error, match=r"unreachable: wrist centre .* beyond the arm's reach of 0\.900000 m"):
        ik(RX90, translation(2.0, 0.0, 0.5))
    inside_cylinder = translation(0.05, 0.0, 0.8) @ _rot_x(math.pi)  # wrist centre 0.05 m from axis 1
    with pytest.raises(Rx90Error, match=r"closer than the shoulder offset 0\.150\d m"):
        ik(PUMA, inside_cylinder)


def test_pose_outside_every_joint_range_raises():
    narrow = rx90_chain(q_min=np.full(6, -0.1), q_max=np.full(6, 0.1))
    with pytest.raises(Rx90Error, match="every solution violates a joint limit"):
        ik(narrow, fk(RX90, np.array([1.0, 0.5, 0.5, 0.0, 0.5, 0.0])))


def _joint_vectors(chain: DHChain):
    return st.tuples(
        *[st.floats(float(low), float(high), allow_nan=False) for low, high in zip(chain.q_min, chain.q_max)]
    ).map(np.array)


@settings(max_examples=150, deadline=None)
@given(q=_joint_vectors(RX90))
def test_hypothesis_rx90_every_solution_reproduces_the_pose(q):
    T_world_tool = fk(RX90, q)
    solutions = ik(RX90, T_world_tool, within_limits=False)
    assert solutions
    for solution in solutions:
        position_error, angle_error = pose_error(fk(RX90, solution.q), T_world_tool)
        assert position_error < POSE_TOL_M and angle_error < POSE_TOL_RAD


@settings(max_examples=150, deadline=None)
@given(q=_joint_vectors(PUMA))
def test_hypothesis_puma_every_solution_reproduces_the_pose(q):
    T_world_tool = fk(PUMA, q)
    solutions = ik(PUMA, T_world_tool, within_limits=False)
    assert solutions
    for solution in solutions:
        position_error, angle_error = pose_error(fk(PUMA, solution.q), T_world_tool)
        assert position_error < POSE_TOL_M and angle_error < POSE_TOL_RAD


# --------------------------------------------------------------------------------------------
# paths


def _straight_line(T_start: np.ndarray, displacement_m, rotation_vector_rad, n_poses: int) -> np.ndarray:
    """Poses from T_start along a straight line, orientation slerped about a fixed axis."""
    fraction = np.linspace(0.0, 1.0, n_poses)
    R_start = T_start[:3, :3]
    R_end = R_start @ Rotation.from_rotvec(rotation_vector_rad).as_matrix()
    rotations = Slerp([0.0, 1.0], Rotation.from_matrix([R_start, R_end]))(fraction)
    poses = np.tile(np.eye(4), (n_poses, 1, 1))
    poses[:, :3, :3] = rotations.as_matrix()
    poses[:, :3, 3] = T_start[:3, 3] + fraction[:, None] * np.asarray(displacement_m)
    return poses


@pytest.mark.parametrize(
    ("robot", "q_start"),
    [("rx90b", [0.3, -0.4, 1.5, 0.5, 0.7, -0.2]), ("puma560", [0.3, 0.6, -0.3, 0.5, 0.7, -0.2])],
)
def test_ik_path_follows_a_straight_line(robot, q_start):
    chain, _ = ROBOTS[robot]
    q_start = np.array(q_start)
    poses = _straight_line(fk(chain, q_start), [0.12, -0.08, 0.05], [0.2, -0.3, 0.1], 3000)
    q_path = ik_path(chain, poses, q_start)
    assert q_path.shape == (3000, 6)
    position_error, angle_error = pose_error(fk(chain, q_path), poses)
    assert position_error.max() < POSE_TOL_M and angle_error.max() < POSE_TOL_RAD
    np.testing.assert_allclose(q_path[0], q_start, atol=1e-12)
    assert np.abs(np.diff(q_path, axis=0)).max() < 1e-3  # continuous: ~0.4 rad over 3000 steps
    assert all(arm_configuration(chain, q) == arm_configuration(chain, q_start) for q in q_path[::100])


@pytest.mark.parametrize("singular_run", [0, 41])
def test_ik_path_through_the_wrist_singularity_keeps_q4_continuous(singular_run):
    """q5 goes from +0.3 to -0.3 rad, passing exactly through 0 (for ``singular_run`` poses)."""
    n_side = 150
    q5_approach = np.linspace(0.3, 0.0, n_side, endpoint=False)
    q5 = np.concatenate([q5_approach, np.zeros(singular_run + 1), -q5_approach[::-1]])
    fraction = np.linspace(0.0, 1.0, q5.size)
    q_generating = np.column_stack(
        [
            0.2 + 0.1 * fraction,
            -0.5 + 0.2 * fraction,
            1.2 - 0.1 * fraction,
            0.2 + 0.6 * fraction,  # q4 moves steadily through the singular stretch
            q5,
            -0.5 + 1.0 * fraction,
        ]
    )
    poses = fk(RX90, q_generating)
    q_path = ik_path(RX90, poses, q_generating[0])
    position_error, angle_error = pose_error(fk(RX90, q_path), poses)
    assert position_error.max() < POSE_TOL_M and angle_error.max() < POSE_TOL_RAD
    # q4 interpolated over the singular poses: the generating (linear) path is recovered
    np.testing.assert_allclose(q_path, q_generating, atol=1e-9)
    assert np.abs(np.diff(q_path[:, 3])).max() < 1e-2
    assert np.any(q_path[:, 4] > 0) and np.any(q_path[:, 4] < 0)


def test_ik_path_holds_q4_through_a_singular_end():
    q_generating = np.tile([0.2, -0.5, 1.2, 0.4, 0.0, 0.0], (50, 1))
    q_generating[:, 4] = np.linspace(0.2, 0.0, 50)
    q_generating[-10:, 4] = 0.0
    q_generating[-10:, 5] = np.linspace(0.0, 0.5, 10)  # tool spins about the aligned axes 4/6
    poses = fk(RX90, q_generating)
    q_path = ik_path(RX90, poses, q_generating[0])
    np.testing.assert_allclose(q_path[-10:, 3], q_path[-11, 3], atol=1e-12)
    position_error, angle_error = pose_error(fk(RX90, q_path), poses)
    assert position_error.max() < POSE_TOL_M and angle_error.max() < POSE_TOL_RAD


def test_ik_path_is_unwrapped_beyond_180_degrees():
    q_generating = np.tile([0.1, -0.4, 1.3, 0.0, 0.8, 0.0], (200, 1))
    q_generating[:, 3] = np.linspace(150 * DEG, 260 * DEG, 200)
    q_generating[:, 5] = np.linspace(-100 * DEG, -250 * DEG, 200)
    q_path = ik_path(RX90, fk(RX90, q_generating), q_generating[0])
    np.testing.assert_allclose(q_path, q_generating, atol=1e-9)


def test_ik_path_raises_at_a_branch_change():
    """The wrist centre crosses axis 1 (r = 0 at q2 = -q3/2): the fixed shoulder branch must flip q1."""
    q3 = 0.8
    q2 = np.linspace(-q3 / 2 - 0.3, -q3 / 2 + 0.3, 100)  # no sample exactly on the crossing
    q_generating = np.tile([0.2, 0.0, q3, 0.3, 0.6, 0.0], (100, 1))
    q_generating[:, 1] = q2
    radial = -(np.sin(q2) + np.sin(q2 + q3))  # wrist-centre coordinate along x1, up to 0.45 m
    first_crossed = int(np.flatnonzero(np.sign(radial) != np.sign(radial[0]))[0])
    with pytest.raises(Rx90Error, match=rf"pose {first_crossed} of 100: joint 1 jumps by"):
        ik_path(RX90, fk(RX90, q_generating), q_generating[0])


def test_ik_path_raises_at_an_unreachable_pose():
    q_start = np.array([0.3, -0.4, 1.2, 0.5, 0.7, -0.2])
    T_start = fk(RX90, q_start)
    shoulder = np.array([0.0, 0.0, RX90_BASE_HEIGHT_M])
    direction = wrist_centre(RX90, q_start) - shoulder
    direction /= np.linalg.norm(direction)
    poses = _straight_line(T_start, 0.6 * direction, [0.0, 0.0, 0.0], 200)
    centres = wrist_centre(RX90, q_start) + np.linspace(0.0, 1.0, 200)[:, None] * 0.6 * direction
    first_out = int(np.flatnonzero(np.linalg.norm(centres - shoulder, axis=1) > RX90_UPPER_ARM_M + RX90_FOREARM_M)[0])
    with pytest.raises(Rx90Error, match=rf"pose {first_out} of 200 is unreachable"):
        ik_path(RX90, poses, q_start)


def test_ik_path_raises_at_a_joint_limit():
    q_generating = np.tile([0.1, -0.4, 1.3, 0.0, 0.8, 0.0], (200, 1))
    q_generating[:, 3] = np.linspace(200 * DEG, 300 * DEG, 200)
    first_outside = int(np.flatnonzero(q_generating[:, 3] > 270 * DEG)[0])
    expected_deg = q_generating[first_outside, 3] / DEG
    with pytest.raises(Rx90Error, match=rf"pose {first_outside} of 200: joint 4 at {expected_deg:.2f} deg is outside"):
        ik_path(RX90, fk(RX90, q_generating), q_generating[0])


def test_ik_path_refuses_q_start_outside_the_limits():
    with pytest.raises(Rx90Error, match="q_start joint 5 at -110.00 deg"):
        ik_path(RX90, fk(RX90, np.zeros((2, 6))), np.array([0, 0, 0, 0, -110 * DEG, 0]))
