"""URDF robots: the arm of a URDF as rx90's chain and link priors, and a DH config written as URDF.

A robot config with ``kinematics: {convention: urdf, urdf: FILE}`` takes from the URDF only the
arm: six revolute joints in one chain, the link frames and the ``<inertial>`` elements. Drives,
friction, spring, controller, limits and tool stay in the YAML (DESIGN.md "Layout").

Frames and parameters. Pinocchio reads the URDF (``pin.buildModelFromXML``, the text read by
:func:`rx90.config.parse_robot_config`); its joint frame j is the URDF child-link frame of joint j,
fixed links (flange, tool0) are merged into their parent body. The regressor's link parameters
``m, msx, msy, msz, Jxx, ..., Jyz`` of link j (thesis 4.20) are expressed in that **URDF link
frame**, about its origin, with the names unchanged; the flange of ``tool.T_flange_tool`` and
the payload's frame is the URDF frame of link 6; spring points are in the URDF frames of links 1
and 2. The joint angles keep the URDF's zero and sign (q = 0 is the URDF's zero pose).

The chain itself is the exact modified-DH description of the URDF's joint axes
(:meth:`rx90.model.arm.kinematics.DHChain.from_joint_frames`), so forward kinematics, the spring
geometry and the Pinocchio model are built exactly as for a DH config, and the closed-form
inverse kinematics is available when that table is of the PUMA type (axis 1 perpendicular to
axis 2, axes 2 and 3 parallel, three wrist axes meeting in one point); otherwise a seam exits with
the violated condition.

Public API: ``arm_from_urdf(xml, ...) -> (DHChain, [Body] * 6)``, ``urdf_from_config(cfg) -> str``.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin
from pydantic import ValidationError

from rx90.config import Body, RobotConfig
from rx90.errors import ConfigError
from rx90.model.arm import kinematics as kin
from rx90.model.arm.chain import dh_chain

N_JOINTS = 6
_REVOLUTE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


@contextmanager
def _captured_stderr():
    """Hold the C++ URDF parser's messages (file descriptor 2) back; yields a function returning their lines."""
    lines: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # no usable stderr: nothing to capture
        yield lambda: lines
        return
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(sink.read().decode(errors="replace").splitlines())


def _joint_axis(joint) -> np.ndarray:
    """Unit axis (3,) of a revolute Pinocchio joint in its own frame, or None for another joint type."""
    name = joint.shortname()
    if name in _REVOLUTE:
        return np.array(_REVOLUTE[name])
    if name == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, float)
    return None


def arm_from_urdf(
    xml: str,
    *,
    T_world_root: np.ndarray,
    T_flange_tool: np.ndarray,
    q_min,
    q_max,
    source: str | None = None,
) -> tuple[kin.DHChain, list[Body]]:
    """The chain and the six link bodies (URDF link frames) of a URDF arm's text ``xml``.

    ``T_world_root`` places the URDF's root link in the world, ``T_flange_tool`` is in the frame of
    link 6 (the child of the sixth joint). Raises :class:`ConfigError` (naming ``source`` and the
    URDF joint or link) for a URDF that is not one chain of six revolute joints or has a
    non-physical inertial element.
    """
    field = "kinematics.urdf"
    with _captured_stderr() as parser_messages:
        try:
            model = pin.buildModelFromXML(xml)
        except (RuntimeError, ValueError) as exc:
            model, failure = None, " ".join(str(exc).split())
    if model is None:
        detail = next((line.strip() for line in parser_messages() if line.strip().startswith("Error")), "")
        raise ConfigError(f"Pinocchio cannot read the URDF: {failure}" + (f" ({detail.removeprefix('Error:').strip()})" if detail else ""),
                          file=source, field=field)
    names = list(model.names)[1:]
    movable = [(i, model.joints[i]) for i in range(1, model.njoints)]
    kinds = [j.shortname() for _, j in movable]
    for (i, joint), name in zip(movable, names):
        if _joint_axis(joint) is None:
            kind = joint.shortname().removeprefix("JointModel")
            kind = {"RUBX": "continuous", "RUBY": "continuous", "RUBZ": "continuous", "RevoluteUnboundedUnaligned": "continuous",
                    "PX": "prismatic", "PY": "prismatic", "PZ": "prismatic", "PrismaticUnaligned": "prismatic"}.get(kind, kind)
            raise ConfigError(f"joint {name!r} is {kind}, expected a revolute joint (type revolute, with limits; the joint "
                              "limits used are the YAML's)", file=source, field=field)
    if len(movable) != N_JOINTS:
        listing = ", ".join(f"{n} ({k.removeprefix('JointModel')})" for n, k in zip(names, kinds))
        raise ConfigError(f"the URDF must have exactly six revolute joints (the arm; fixed joints are fine), got "
                          f"{len(movable)}: {listing or 'none'}", file=source, field=field)
    axes = []
    for (i, joint), name in zip(movable, names):
        axis = _joint_axis(joint)
        if model.parents[i] != i - 1:
            raise ConfigError(f"joint {name!r} does not follow joint {names[i - 2]!r}: the six joints must form one chain",
                              file=source, field=field)
        axes.append(axis / np.linalg.norm(axis))
    data = model.createData()
    pin.forwardKinematics(model, data, np.zeros(model.nq))
    T_root_link = np.stack([data.oMi[i].homogeneous for i in range(1, N_JOINTS + 1)])
    bodies = []
    for i, name in zip(range(1, N_JOINTS + 1), names):
        inertia = model.inertias[i]
        I = np.asarray(inertia.inertia, float)
        try:
            bodies.append(Body.model_validate({
                "mass": float(inertia.mass),
                "com": [float(v) for v in inertia.lever],
                "inertia": {"xx": I[0, 0], "yy": I[1, 1], "zz": I[2, 2], "xy": I[0, 1], "xz": I[0, 2], "yz": I[1, 2]},
            }))
        except ValidationError as exc:
            raise ConfigError(f"the inertial element of the child link of joint {name!r} is not physical: "
                              f"{exc.errors()[0]['msg']}", file=source, field=field) from None
    chain = kin.DHChain.from_joint_frames(T_root_link, np.array(axes), T_world_root=T_world_root,
                                          T_flange_tool=T_flange_tool, q_min=q_min, q_max=q_max)
    return chain, bodies


def _numbers(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def urdf_from_config(cfg: RobotConfig) -> str:
    """The arm of a DH robot config as URDF text (pure; write it with any file API).

    Root link ``base`` = the DH base frame (frame 0; keep ``kinematics.base`` in the YAML to place
    it). Link ``link{j}`` has the modified-DH joint frame j (a URDF link frame lies on its joint's
    axis), joint ``joint{j}`` rotates about its z with the config's limits. The inertial element
    is the config's link j, its ``origin`` placing the config's link frame at the centre of mass:
    for a modified-DH config the URDF link frames are the config's link frames and the regressor
    columns are equal; for a standard-DH config (whose link frame j lies on axis j+1) the URDF's
    link parameters are those of the joint frames, p_urdf = L p_config with L =
    :func:`rx90.model.arm.robot.frame_change_matrix` of ``chain.T_joint_link[j]``. The payload, tool,
    drives, friction and spring are not URDF data: they stay in the YAML. Floats are written with
    17 significant digits (the round trip is exact to rounding).
    """
    if cfg.kinematics.convention == "urdf":
        raise ConfigError("the config already takes its arm from a URDF", file=cfg.source, field="kinematics.convention")
    chain = dh_chain(cfg)
    placements = kin.modified_dh_transforms(chain.alpha, chain.a, chain.d, chain.theta_offset)
    T_joint_link = chain.T_joint_link
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(cfg.name)}>",
             f"  <!-- written by rx90 from {cfg.source or 'a DH config'} ({cfg.kinematics.convention} DH); drives, friction,"
             " spring, controller, limits and tool stay in the YAML -->",
             '  <link name="base"/>']
    parent = "base"
    for j in range(N_JOINTS):
        origin = placements[j]  # joint frame j in joint frame j-1 at q = 0 (frame 0 for joint 1)
        rpy = pin.rpy.matrixToRpy(origin[:3, :3])
        body = cfg.links[j]
        i = body.inertia
        # the config's link frame in the joint frame: the inertial frame's pose (at the centre of mass)
        com = T_joint_link[j][:3, :3] @ np.asarray(body.com, float) + T_joint_link[j][:3, 3]
        inertial_rpy = pin.rpy.matrixToRpy(T_joint_link[j][:3, :3])
        velocity = cfg.limits.qd_max[j]
        effort = cfg.drive.max_joint_torque[j]
        lines += [
            f'  <link name="link{j + 1}">',
            "    <inertial>",
            f'      <origin xyz="{_numbers(com)}" rpy="{_numbers(inertial_rpy)}"/>',
            f'      <mass value="{float(body.mass)!r}"/>',
            f'      <inertia ixx="{i.xx!r}" ixy="{i.xy!r}" ixz="{i.xz!r}" iyy="{i.yy!r}" iyz="{i.yz!r}" izz="{i.zz!r}"/>',
            "    </inertial>",
            "  </link>",
            f'  <joint name="joint{j + 1}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="link{j + 1}"/>',
            f'    <origin xyz="{_numbers(origin[:3, 3])}" rpy="{_numbers(rpy)}"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{cfg.limits.q_min[j]!r}" upper="{cfg.limits.q_max[j]!r}" effort="{effort!r}" '
            f'velocity="{velocity!r}"/>',
            "  </joint>",
        ]
        parent = f"link{j + 1}"
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
