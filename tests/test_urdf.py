"""URDF robots: a DH config written as URDF gives the same arm; any 6R URDF; PUMA-type detection."""

from __future__ import annotations

import copy
import re

import numpy as np
import pinocchio as pin
import pytest
import yaml

from rx90.config import load_robot_config
from rx90.errors import ConfigError, Rx90Error
from rx90.model.arm import kinematics as kin
from rx90.model.arm.robot import frame_change_matrix, load_robot
from rx90.model.arm.urdf import urdf_from_config

from conftest import PUMA560, RX90B


def _states(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, (n, 6)), rng.uniform(-2.0, 2.0, (n, 6)), rng.uniform(-6.0, 6.0, (n, 6))


def urdf_config(tmp_path, source, urdf_text, *, edit=None):
    """A copy of the robot config ``source`` whose arm comes from ``urdf_text`` (written beside it)."""
    data = yaml.safe_load(source.read_text())
    (tmp_path / f"{data['name']}.urdf").write_text(urdf_text)
    data["kinematics"] = {"convention": "urdf", "urdf": f"{data['name']}.urdf", "base": data["kinematics"].get("base", {})}
    del data["links"]
    if edit is not None:
        edit(data)
    path = tmp_path / f"{data['name']}_urdf.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("source", [RX90B, PUMA560], ids=["rx90b", "puma560"])
def test_dh_config_written_as_urdf_is_the_same_robot(tmp_path, source):
    dh = load_robot(source)
    urdf = load_robot(urdf_config(tmp_path, source, urdf_from_config(dh.config)))
    q, qd, qdd = _states()
    assert np.abs(urdf.fk(q) - dh.fk(q)).max() <= 1e-12
    # the derived modified-DH table is the config's (standard DH regrouped for the PUMA)
    for name in ("alpha", "a", "d", "theta_offset"):
        assert np.allclose(getattr(urdf.chain, name), getattr(dh.chain, name), rtol=0, atol=1e-12), name
    assert urdf.parameter_names == dh.parameter_names
    # URDF link frames are the joint frames; the DH config's link frames differ by chain.T_joint_link
    Y_dh, Y_urdf = dh.regressor(q, qd, qdd), urdf.regressor(q, qd, qdd)
    moved = Y_urdf.copy()
    prior = dh.p_prior.copy()
    for j, T_joint_link in enumerate(dh.chain.T_joint_link):
        L = frame_change_matrix(T_joint_link)
        moved[:, 10 * j : 10 * j + 10] = Y_urdf[:, 10 * j : 10 * j + 10] @ L
        prior[10 * j : 10 * j + 10] = L @ dh.p_prior[10 * j : 10 * j + 10]
    scale = np.abs(Y_dh).max()
    assert np.abs(moved - Y_dh).max() <= 1e-10 * max(scale, 1.0)
    assert np.allclose(urdf.p_prior, prior, rtol=1e-12, atol=1e-14)
    if source == RX90B:  # a modified-DH config: the URDF link frames are its link frames
        assert np.abs(Y_urdf - Y_dh).max() <= 1e-10
    tau = dh.inverse_dynamics(q, qd, qdd)
    assert np.abs(urdf.inverse_dynamics(q, qd, qdd) - tau).max() <= 1e-10 * np.abs(tau).max()
    # PUMA-type detected: closed-form IK with the same branch labels
    for x in q[:5]:
        assert kin.arm_configuration(urdf.chain, x) == kin.arm_configuration(dh.chain, x)
        solutions = urdf.ik(urdf.fk(x), within_limits=False)
        assert len(solutions) == 8
        assert min(np.abs(kin._wrap_angle(s.q - x)).max() for s in solutions) <= 1e-9


def _rotated_frames_urdf(cfg, rotations, shifts):
    """The arm with every link frame turned by rotations[j] and slid along its axis by shifts[j]:
    joint axes no longer along z (Pinocchio's unaligned revolute joints), inertials and origins moved."""
    chain = kin.DHChain(alpha=cfg.kinematics.alpha, a=cfg.kinematics.a, d=cfg.kinematics.d,
                        theta_offset=cfg.kinematics.theta_offset, require_closed_form_ik=False)
    placements = kin.modified_dh_transforms(chain.alpha, chain.a, chain.d, chain.theta_offset)
    frames, T = [], np.eye(4)
    for j in range(6):
        T = T @ placements[j]
        frames.append(T.copy())
    lines = ['<robot name="turned">', '<link name="root"/>']
    previous = np.eye(4)
    for j in range(6):
        turn = _turn(rotations[j], shifts[j])
        new_frame = frames[j] @ turn  # joint frame -> turned link frame
        origin = np.linalg.inv(previous) @ new_frame
        axis = rotations[j].T @ np.array([0.0, 0.0, 1.0])
        body = cfg.links[j]
        com = np.linalg.inv(turn) @ np.append(body.com, 1.0)
        rpy_inertia = pin.rpy.matrixToRpy(rotations[j].T)
        i = body.inertia
        lines += [
            f'<link name="l{j}"><inertial><origin xyz="{" ".join(repr(float(v)) for v in com[:3])}" rpy="{" ".join(repr(float(v)) for v in rpy_inertia)}"/>'
            f'<mass value="{body.mass!r}"/><inertia ixx="{i.xx!r}" ixy="{i.xy!r}" ixz="{i.xz!r}" iyy="{i.yy!r}" iyz="{i.yz!r}" '
            f'izz="{i.zz!r}"/></inertial></link>',
            f'<joint name="j{j}" type="revolute"><parent link="{"root" if j == 0 else f"l{j - 1}"}"/><child link="l{j}"/>'
            f'<origin xyz="{" ".join(repr(float(v)) for v in origin[:3, 3])}" rpy="{" ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(origin[:3, :3]))}"/>'
            f'<axis xyz="{" ".join(repr(float(v)) for v in axis)}"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>',
        ]
        previous = new_frame
    lines.append('<link name="tool0"/><joint name="flange" type="fixed"><parent link="l5"/><child link="tool0"/></joint>')
    return "\n".join(lines + ["</robot>"]), [np.linalg.inv(_turn(r, s)) for r, s in zip(rotations, shifts)]


def _turn(rotation, shift):
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = [0.0, 0.0, shift]
    return T


def test_any_6r_urdf_link_frames_off_the_dh_frames(tmp_path, rx90b):
    """Link frames turned off the DH frames (axes not along z): the same arm, link parameters in the URDF frames."""
    rng = np.random.default_rng(3)
    rotations = [pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3)) for _ in range(6)]
    shifts = rng.uniform(-0.1, 0.1, 6)
    text, inverse_turns = _rotated_frames_urdf(rx90b.config, rotations, shifts)
    tool = rx90b.config.tool.T_flange_tool

    def edit(data):
        # the flange is link 6's URDF frame, the spring points are in the URDF frames of links 1, 2
        T_dh_flange_tool = np.eye(4)
        T_dh_flange_tool[:3, :3] = pin.rpy.rpyToMatrix(*tool.rpy)
        T_dh_flange_tool[:3, 3] = tool.xyz
        T_flange_tool = inverse_turns[5] @ T_dh_flange_tool
        data["tool"]["T_flange_tool"] = {"xyz": T_flange_tool[:3, 3].tolist(), "rpy": pin.rpy.matrixToRpy(T_flange_tool[:3, :3]).tolist()}
        payload = data["tool"].pop("payload")
        assert payload is not None
        spring = data["spring"]
        for key, j in (("point_link1", 0), ("point_link2", 1)):
            spring[key] = (inverse_turns[j][:3, :3] @ np.asarray(spring[key], float) + inverse_turns[j][:3, 3]).tolist()

    urdf = load_robot(urdf_config(tmp_path, RX90B, text, edit=edit))
    dh_data = yaml.safe_load(RX90B.read_text())
    del dh_data["tool"]["payload"]
    (tmp_path / "dh.yaml").write_text(yaml.safe_dump(dh_data))
    dh = load_robot(tmp_path / "dh.yaml")
    read = pin.buildModelFromXML(text)
    assert {read.joints[j].shortname() for j in range(1, 7)} == {"JointModelRevoluteUnaligned"}
    q, qd, qdd = _states(seed=1)
    assert np.abs(urdf.fk(q) - dh.fk(q)).max() <= 1e-12
    # the table is the DH config's but for frame 6, placed from the (turned, slid) URDF frame of link 6
    for name, joints in (("alpha", 6), ("a", 6), ("d", 5), ("theta_offset", 5)):
        assert np.allclose(getattr(urdf.chain, name)[:joints], getattr(dh.chain, name)[:joints], atol=1e-12), name
    tau = dh.inverse_dynamics(q, qd, qdd)
    assert np.abs(urdf.inverse_dynamics(q, qd, qdd) - tau).max() <= 1e-10 * np.abs(tau).max()
    Y_dh, Y_urdf = dh.regressor(q, qd, qdd), urdf.regressor(q, qd, qdd)
    for j, turn in enumerate(inverse_turns):  # DH-frame parameters = L(turn) URDF-frame parameters
        L = frame_change_matrix(np.linalg.inv(turn))
        block = slice(10 * j, 10 * j + 10)
        assert np.abs(Y_urdf[:, block] - Y_dh[:, block] @ L).max() <= 1e-10 * np.abs(Y_dh).max()
    assert np.abs(Y_urdf[:, 60:] - Y_dh[:, 60:]).max() <= 1e-10 * np.abs(Y_dh).max()


def test_non_puma_urdf_identifies_but_has_no_closed_form_ik(tmp_path):
    data = yaml.safe_load(RX90B.read_text())
    data["kinematics"]["a"][4] = 0.02  # wrist axes 4 and 5 no longer intersect
    (tmp_path / "offset.yaml").write_text(yaml.safe_dump(data))
    cfg = load_robot_config(tmp_path / "offset.yaml")
    robot = load_robot(urdf_config(tmp_path, tmp_path / "offset.yaml", urdf_from_config(cfg)))
    q, qd, qdd = _states(n=5)
    Y = robot.regressor(q, qd, qdd)
    assert np.allclose(Y @ robot.p_prior, robot.inverse_dynamics(q, qd, qdd).reshape(-1), rtol=1e-10, atol=1e-9)
    assert robot.chain.a[4] == pytest.approx(0.02, abs=1e-12)
    with pytest.raises(Rx90Error, match="closed-form IK needs a PUMA-type arm: spherical wrist"):
        robot.ik(robot.fk(q[0]))


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda t: t.replace('type="revolute"', 'type="prismatic"', 1), "expected a revolute joint"),
        (lambda t: t.replace('type="revolute"', 'type="continuous"', 1), "expected a revolute joint"),
        (lambda t: t.replace('type="revolute"', 'type="fixed"', 1), "exactly six revolute joints"),
        (lambda t: t[: len(t) // 2], "Pinocchio cannot read the URDF"),
        (lambda t: re.sub(r'ixx="[^"]+"', 'ixx="-1.0"', t, count=2), "not physical"),
    ],
    ids=["prismatic", "continuous", "five-joints", "truncated", "negative-inertia"],
)
def test_bad_urdf_is_a_one_line_config_error(tmp_path, rx90b, mutate, words):
    path = urdf_config(tmp_path, RX90B, mutate(urdf_from_config(rx90b.config)))
    with pytest.raises(Rx90Error) as info:
        load_robot(path)
    assert words in info.value.one_line() and "rx90b.urdf" in info.value.one_line()


def test_urdf_config_fields(tmp_path, rx90b):
    path = urdf_config(tmp_path, RX90B, urdf_from_config(rx90b.config))
    (tmp_path / "rx90b.urdf").unlink()
    with pytest.raises(ConfigError, match="URDF file .* not found"):
        load_robot_config(path)
    data = yaml.safe_load(path.read_text())
    data["links"] = copy.deepcopy(yaml.safe_load(RX90B.read_text())["links"])
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="remove the 'links' section"):
        load_robot_config(path)
    data = yaml.safe_load(RX90B.read_text())
    del data["links"]
    (tmp_path / "nolinks.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="'links'.*required with a DH table"):
        load_robot_config(tmp_path / "nolinks.yaml")
