"""An identified robot written as URDF: the full inertial parameters per link, rotor inertias and friction.

:func:`urdf_from_robot` turns a :class:`~rx90.model.arm.robot.Robot` whose parameters are set (an
identified params/1 vector, thesis 4.30) into URDF text. The arm is
:func:`rx90.model.arm.urdf.urdf_from_config` of the robot's config with each link's body replaced by
the one the parameter vector describes (link 6 with the payload: the regressor's link 6 is the link
and the payload together, so the URDF has no separate payload and the YAML's ``tool.payload`` is
not needed by a URDF reader). A parameter vector [m, m s, J_O] in the config's link frame
(thesis 4.20, J about the link-frame origin) is a body of mass m, centre of mass s = m s / m and
inertia about the centre of mass J_c = J_O - m (|s|² 1 - s sᵀ) (Steiner); the URDF
``<inertial>`` is that body, placed in the URDF link (joint) frame by ``urdf_from_config``. A link
whose pseudo-inertia is not positive semidefinite (thesis 4.3, Wensing's condition) has no such
body: :class:`Rx90Error` naming the link. The base is placed in the world by a fixed joint
``world_to_base`` (``kinematics.base``), so a URDF reader's default gravity (0, 0, -9.81) is the
config's.

What URDF has no element for, in the documented extension namespace ``rx90``
(``xmlns:rx90="https://rx90.invalid/urdf-extension/1"``; URDF readers ignore unknown elements):

* ``<rx90:rotor joint= motor_inertia= [kg·m²] gear_ratios=>`` per joint: the motor inertias J^(m)
  and the row of the transmission matrix T (thesis 4.13: the joint-side rotor inertia is
  Tᵀ diag(J^(m)) T). ``armature=`` [kg·m²] is its diagonal (Tᵀ J T)_jj, what MuJoCo's
  ``joint/@armature`` and Pinocchio's ``model.armature`` hold; exact when T is diagonal, the
  off-diagonal coupling (e.g. the RX90's wrist, joints 5-6) is only in the T rows.
* ``<rx90:friction model= joints= coupling= .../>`` per friction model: its kind (gear 3.41,
  bearing 3.47), the joints it acts on with the coupling row, and every parameter (linear
  magnitudes as identified, the fixed nonlinear ones as configured).
* ``<rx90:spring .../>`` the counterbalance's identified parameters (gas scale, or sigma0 and k_c).

URDF's own ``<dynamics damping= friction=>`` (read by Pinocchio into ``model.damping``/``model.friction``
and by MuJoCo into ``damping``/``frictionloss``) on a joint that one friction model acts on alone:
``friction`` = T_aBL, the breakaway torque at standstill (3.41a; what a Coulomb ``frictionloss``
must overcome to start), ``damping`` = c_v [N·m·s/rad] where the viscous law is linear
(δv = 0), else c_v q̇_ref^(-δv) at q̇_ref = 1 rad/s, the secant slope at 1 rad/s (the exact law is
in ``rx90:friction``). No I/O: the caller writes the text.
"""

from __future__ import annotations

import dataclasses
import re
from xml.sax.saxutils import quoteattr

import numpy as np

from rx90.config import Body
from rx90.errors import Rx90Error
from rx90.model.arm.robot import N_JOINTS, Robot
from rx90.model.arm.urdf import _numbers, urdf_from_config

#: The extension namespace of the elements URDF has none for.
RX90_URDF_NAMESPACE = "https://rx90.invalid/urdf-extension/1"
#: MuJoCo's lower bound on principal inertias [kg·m²] (``<mujoco><compiler boundinertia>``, read by MuJoCo's
#: URDF importer only): MuJoCo refuses a body with a zero principal inertia (point masses on an axis, e.g. the
#: KR 300's link 6 with its payload), which is physical (pseudo-inertia PSD) and which Pinocchio takes as is.
MUJOCO_BOUND_INERTIA = 1e-9
#: Reference speed [rad/s] of the secant viscous slope written as URDF ``damping`` for a nonlinear law.
DAMPING_REFERENCE_SPEED = 1.0


def pseudo_inertia(p_link: np.ndarray) -> np.ndarray:
    """The 4x4 pseudo-inertia [[½tr(J)1 - J, h], [hᵀ, m]] of [m, h, J_O] (Wensing et al.; PSD <=> realisable)."""
    m, h = p_link[0], p_link[1:4]
    J = np.array([[p_link[4], p_link[7], p_link[8]], [p_link[7], p_link[5], p_link[9]], [p_link[8], p_link[9], p_link[6]]])
    P = np.zeros((4, 4))
    P[:3, :3] = 0.5 * np.trace(J) * np.eye(3) - J
    P[:3, 3] = P[3, :3] = h
    P[3, 3] = m
    return P


def body_from_parameters(p_link: np.ndarray, link: int) -> Body:
    """The body (mass, centre of mass, inertia about it) of one link's ten parameters; Rx90Error naming
    ``link`` when they describe none (pseudo-inertia not PSD to 1e-9 of its scale, or no mass with a first moment)."""
    p_link = np.asarray(p_link, float)
    P = pseudo_inertia(p_link)
    scale = max(float(np.abs(P).max()), 1e-12)
    lowest = float(np.linalg.eigvalsh(P).min())
    field = f"link {link}"
    if lowest < -1e-9 * scale:
        raise Rx90Error(f"link {link} is not physically realisable (pseudo-inertia eigenvalue {lowest:.3g}): no URDF "
                        "inertial describes it; identify with `rx90 identify --method consistent`", field=field)
    m, h = float(p_link[0]), p_link[1:4]
    if m <= 1e-12 * scale:
        if np.abs(h).max() > 1e-9 * scale:
            raise Rx90Error(f"link {link} has no mass but a first moment {h}: not a body", field=field)
        m, s = 0.0, np.zeros(3)
    else:
        s = h / m
    J = np.array([[p_link[4], p_link[7], p_link[8]], [p_link[7], p_link[5], p_link[9]], [p_link[8], p_link[9], p_link[6]]])
    Jc = J - m * (s @ s * np.eye(3) - np.outer(s, s))
    return Body.model_validate({"mass": m, "com": [float(v) for v in s],
                                "inertia": {"xx": Jc[0, 0], "yy": Jc[1, 1], "zz": Jc[2, 2],
                                            "xy": Jc[0, 1], "xz": Jc[0, 2], "yz": Jc[1, 2]}})


def joint_armature(robot: Robot) -> np.ndarray:
    """(6,) the diagonal of the joint-side rotor inertia Tᵀ diag(J^(m)) T [kg·m²] (thesis 4.13)."""
    return np.diag(robot.rotor_inertia()).copy()


def _attrs(values: dict) -> str:
    return " ".join(f"{k}={quoteattr(v if isinstance(v, str) else repr(float(v)))}" for k, v in values.items())


def urdf_from_robot(robot: Robot, p: np.ndarray | None = None) -> str:
    """URDF text of ``robot`` with the parameter vector ``p`` (default its current parameters).

    Links from :func:`body_from_parameters` (the payload folded into link 6), frames, limits and
    joint names of :func:`~rx90.model.arm.urdf.urdf_from_config`; a fixed ``world_to_base`` joint
    places the base; rotor, friction and spring as the module docstring says. Rx90Error for a
    non-realisable link (named) or a URDF-convention config.
    """
    p = robot.parameters if p is None else np.asarray(p, float)
    if p.shape != (robot.n_parameters,):
        raise Rx90Error(f"parameter vector has {p.shape} entries, {robot.name} has {robot.n_parameters}", field="parameters")
    if robot.config.kinematics.convention == "urdf":
        raise Rx90Error("export writes a DH config's arm; this config takes its arm from a URDF (its link frames are "
                        "that URDF's)", field="kinematics.convention")
    bodies = [body_from_parameters(p[10 * j : 10 * j + 10], j + 1) for j in range(N_JOINTS)]
    cfg = robot.config.model_copy(update={"links": bodies, "tool": robot.config.tool.model_copy(update={"payload": None})})
    text = urdf_from_config(cfg)
    robot = robot.with_parameters(p)
    # the base in the world: a fixed joint from a root link "world"
    T = robot.chain.T_world_base
    import pinocchio as pin

    rpy = pin.rpy.matrixToRpy(np.asarray(T[:3, :3], float))
    text = text.replace("<robot name=", f"<robot xmlns:rx90={quoteattr(RX90_URDF_NAMESPACE)} name=", 1)
    text = text.replace('  <link name="base"/>\n',
                        '  <link name="world"/>\n  <link name="base"/>\n  <joint name="world_to_base" type="fixed">\n'
                        '    <parent link="world"/>\n    <child link="base"/>\n'
                        f'    <origin xyz="{_numbers(T[:3, 3])}" rpy="{_numbers(rpy)}"/>\n  </joint>\n', 1)
    armature = joint_armature(robot)
    G = robot.gear_matrix
    C = robot.friction.coupling_matrix
    per_joint: dict[int, list[str]] = {j: [] for j in range(N_JOINTS)}
    extension: list[str] = []
    for m, key in enumerate(robot.friction.model_keys):
        model = robot.friction.models[key]
        row = np.asarray(C[m], float)
        joints = np.flatnonzero(row)
        fields = {f.name: getattr(model, f.name) for f in dataclasses.fields(model)}
        kind = type(model).__name__.removesuffix("Friction").lower()
        extension.append(f"  <rx90:friction {_attrs({'name': str(key), 'model': kind, 'joints': ' '.join(str(int(j) + 1) for j in joints), 'coupling': _numbers(row[joints]), **fields})}/>")
        if joints.size == 1 and row[joints[0]] == 1.0:
            damping = fields.get("c_v")
            if damping is not None:
                damping = float(damping) * DAMPING_REFERENCE_SPEED ** (-float(fields.get("delta_v", 0.0)))
            attrs = {"friction": float(fields["T_aBL"])} | ({} if damping is None else {"damping": damping})
            per_joint[int(joints[0])].append(f"    <dynamics {_attrs(attrs)}/>")
    for j in range(N_JOINTS):
        per_joint[j].append(f"    <rx90:rotor {_attrs({'motor_inertia': robot.motor_inertia[j], 'armature': armature[j], 'gear_ratios': _numbers(G[j])})}/>")
    if robot.spring_kind == "gas":
        extension.append(f"  <rx90:spring {_attrs({'kind': 'gas', 'joint': '2', 'scale': robot.spring_gas_scale})}/>")
    elif robot.has_spring:
        extension.append(f"  <rx90:spring {_attrs({'kind': 'slider_truss', 'joint': '2', 'sigma0': robot.spring_sigma0, 'stiffness': robot.spring_stiffness})}/>")
    parts = re.split(r"(?m)^  </joint>\n", text)
    # parts[0] ends before world_to_base's end; joints 1..6 follow
    out = parts[0] + "  </joint>\n"
    for j in range(N_JOINTS):
        out += parts[j + 1] + "".join(line + "\n" for line in per_joint[j]) + "  </joint>\n"
    tail = parts[N_JOINTS + 1]
    extension.append(f'  <mujoco>\n    <compiler boundinertia={quoteattr(repr(MUJOCO_BOUND_INERTIA))}/>\n  </mujoco>')
    return out + tail.replace("</robot>", "".join(line + "\n" for line in extension) + "</robot>")
