"""The virtual robot's arm in MuJoCo: its own modified-DH -> MJCF builder, rotors, transmissions, spring.

Nothing here comes from :mod:`rx90.model`; the arm is built from the robot config (``rx90.config``)
alone, as a second, independent implementation of the same data sheet.

Bodies and coordinates (MJCF written by :func:`arm_mjcf`)
--------------------------------------------------------
* ``link1 .. link6``: one body per link, its frame the modified-DH (Khalil-Kleinfinger) joint frame j,
  placed in link j-1 by Rx(alpha_(j-1)) Tx(a_(j-1)) Rz(theta_offset_j) Tz(d_j) (thesis 2.1, the config's
  ``kinematics``); a hinge ``joint{j}`` about the body's z axis, angle q_j [rad]. Link inertia: mass
  [kg], centre of mass [m] and inertia about the centre of mass [kg m²] in that frame.
* ``head``: the laser head welded to link 6 (flange frame), its own mass, com and inertia; site ``tcp``
  at T_flange_tool (the focal point).
* ``rotor1 .. rotor6``: the motor rotors as bodies of their own, each with a hinge ``rotor{j}`` (motor
  angle phi_j [rad], motor side) and its axial inertia J_m,j [kg m²] (transverse 0.5 J_m, mass 0.05 kg,
  on the axis). Rotor j sits on the link that carries motor j, coaxial with the joint it drives:
  rotor 1 on the base (world), rotor 2 on link 1, rotor 3 on link 2, rotor 4 on link 3, rotors 5
  and 6 in the forearm (link 4), both parallel to joint 5's axis. Because they are carried, the
  rotors add their gyroscopic coupling J_m phi' (axis . omega_carrier) - which the model's
  T^T J^(m) T (thesis 2.5) does not have.
* Transmissions (thesis 2.3, the gear matrix T with the J5-J6 coupling n56): one fixed tendon per
  drive, its length the transmission deflection referred to the joint side,
  ``delta_j = phi_j / n_j - q_j`` (j = 1..5) and ``delta_6 = (phi_6 - n56 q_5) / n6 - q_6``, with a
  stiffness k_j [N·m/rad] and damping d_j [N·m·s/rad]: the gear's elasticity. Its tension
  k delta + d delta' is the joint torque; its reaction on the rotor is divided by the ratio. With
  k -> infinity this is the rigid gear phi = T q. Backlash (the ``backlash`` effect) replaces one
  tendon's spring by a dead-zone spring computed by the cabinet kernel.
* Gravity-compensation spring (thesis 4.14, 4.19-4.23): a spatial tendon between a site on link 1
  and a site on link 2 with stiffness k_c and rest length L0 - sigma0 / k_c, so that its tension is
  sigma = sigma0 + k_c e_c, e_c = L - L0 (L0 the length at q = 0 or the configured one).
* Actuators: a motor on each rotor hinge, ctrl = motor torque [N·m, motor side].

No contacts, no joint limits, no joint damping: every dissipative or nonlinear torque (friction,
backlash, cogging) is the cabinet kernel's (:mod:`rx90.virtual.plant`), applied as
``qfrc_applied``. Integrator: MuJoCo's ``implicitfast`` (implicit in the tendon damping), step
``timestep`` (default 62.5 µs).

Public API: ``ArmSpec`` (``from_config``), ``arm_mjcf(spec, *, timestep, rotors=True)``,
``ArmModel`` (``model``, ``data``, addresses, ``tcp_pose``, ``rigid_parameters``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from rx90.config import RobotConfig
from rx90.errors import Rx90Error

N_JOINTS = 6
ROTOR_MASS_KG = 0.05
ROTOR_TRANSVERSE_FRACTION = 0.5
#: Link that carries motor j (0: the base / world).
ROTOR_CARRIER = (0, 1, 2, 3, 4, 4)
#: Joint whose axis (fixed in the carrier) rotor j is parallel to, 1-based.
ROTOR_AXIS_JOINT = (1, 2, 3, 4, 5, 5)
DEFAULT_TIMESTEP_S = 6.25e-5  # 16 kHz: four steps per 4 kHz velocity-loop tick


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (the config's convention)."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ _rot_x(roll)


def _homogeneous(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def dh_placement(alpha: float, a: float, theta: float, d: float) -> np.ndarray:
    """Frame j in frame j-1 (modified DH, thesis 2.1): Rx(alpha) Tx(a) Rz(theta) Tz(d), 4x4."""
    T = _homogeneous(_rot_x(alpha), [a, 0.0, 0.0])
    return T @ _homogeneous(_rot_z(theta), [0.0, 0.0, d])


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).reshape(9))
    return q


def _check_inertia(J: np.ndarray, what: str) -> None:
    moments = np.linalg.eigvalsh(J)
    if moments[0] <= 0 or moments[0] + moments[1] < moments[2] * (1 - 1e-9):
        raise Rx90Error(f"{what}: inertia with principal moments {moments} is not that of a physical body")


@dataclass(frozen=True)
class ArmSpec:
    """The arm as the plant builds it (all SI): geometry, bodies, drives, transmissions, spring.

    ``alpha, a, d, theta_offset`` (6,) modified DH [rad, m]; ``T_world_base``, ``T_flange_tool``
    4x4; ``link_mass`` (6,) [kg], ``link_com`` (6, 3) [m], ``link_inertia`` (6, 3, 3) about the com
    [kg m²] (link frames); ``head`` (mass, com (3,), inertia (3, 3)) or None (flange frame);
    ``gear_ratio`` (6,), ``n56``; ``rotor_inertia`` (6,) axial [kg m²]; ``transmission_stiffness``,
    ``transmission_damping`` (6,) joint side [N·m/rad, N·m·s/rad]; ``spring`` None or dict
    (point_link1, point_link2 [m], sigma0 [N], stiffness [N/m], reference_length [m] or None);
    ``gravity`` (3,) [m/s²].
    """

    alpha: np.ndarray
    a: np.ndarray
    d: np.ndarray
    theta_offset: np.ndarray
    T_world_base: np.ndarray
    T_flange_tool: np.ndarray
    link_mass: np.ndarray
    link_com: np.ndarray
    link_inertia: np.ndarray
    head: tuple | None
    gear_ratio: np.ndarray
    n56: float
    rotor_inertia: np.ndarray
    transmission_stiffness: np.ndarray
    transmission_damping: np.ndarray
    spring: dict | None
    gravity: np.ndarray
    backlash_joint: int = -1  # 0-based joint whose tendon spring the kernel computes (dead zone); -1: none

    @classmethod
    def from_config(cls, config: RobotConfig, *, stiffness=None, damping=None) -> "ArmSpec":
        """The data-sheet arm: the config's values; transmissions stiff (60 Hz rule-free default below).

        ``stiffness``/``damping``: (6,) transmission values [N·m/rad, N·m·s/rad]; default 2e6 and
        2e3 on every joint (a locked-rotor frequency far above the arm's), see :mod:`rx90.virtual.robot`.
        """
        k = config.kinematics
        if k.convention != "modified" or len(config.links) != N_JOINTS:
            raise Rx90Error("the virtual robot needs a six-joint modified-DH kinematics table",
                            file=config.source, field="kinematics.convention")
        base = _homogeneous(_rpy(*k.base.rpy), k.base.xyz)
        tool = _homogeneous(_rpy(*config.tool.T_flange_tool.rpy), config.tool.T_flange_tool.xyz)
        inertia = [link.inertia.matrix() for link in config.links]
        head = None
        if config.tool.payload is not None:
            p = config.tool.payload
            head = (float(p.mass), np.asarray(p.com, float), p.inertia.matrix())
        spring = None
        if config.spring is not None and config.spring.kind != "slider_truss":
            raise Rx90Error(f"the virtual robot builds slider-truss springs only, this config's is a {config.spring.kind} "
                            "spring (a real robot's counterbalance: run its logs through rx90 import instead)",
                            file=config.source, field="spring.kind")
        if config.spring is not None:
            s = config.spring
            spring = {"point_link1": np.asarray(s.point_link1, float), "point_link2": np.asarray(s.point_link2, float),
                      "sigma0": float(s.sigma0), "stiffness": float(s.stiffness),
                      "reference_length": None if s.reference_length is None else float(s.reference_length)}
        drive = config.drive
        return cls(
            alpha=np.asarray(k.alpha, float), a=np.asarray(k.a, float), d=np.asarray(k.d, float),
            theta_offset=np.asarray(k.theta_offset, float), T_world_base=base, T_flange_tool=tool,
            link_mass=np.array([b.mass for b in config.links], float),
            link_com=np.array([b.com for b in config.links], float), link_inertia=np.array(inertia),
            head=head, gear_ratio=np.asarray(drive.gear_ratio, float), n56=float(drive.n56),
            rotor_inertia=np.asarray(drive.motor_inertia, float),
            transmission_stiffness=np.full(N_JOINTS, 2e6) if stiffness is None else np.asarray(stiffness, float),
            transmission_damping=np.full(N_JOINTS, 2e3) if damping is None else np.asarray(damping, float),
            spring=spring, gravity=np.asarray(config.gravity, float))

    def with_(self, **changes) -> "ArmSpec":
        return replace(self, **changes)

    def with_test_mass(self, mass: float, com, inertia_com) -> "ArmSpec":
        """This arm with a rigid test mass clamped to the flange (thesis 4.4.4's extra mass): ``mass``
        [kg] with its centre ``com`` [m] and inertia about it ``inertia_com`` (3, 3) [kg m²], flange
        frame; the head becomes the one rigid body of both (their inertial vectors add)."""
        p = inertial_vector(float(mass), com, inertia_com)
        if self.head is not None:
            p = p + inertial_vector(*self.head)
        m = float(p[0])
        c = p[1:4] / m
        J = np.array([[p[4], p[7], p[8]], [p[7], p[5], p[9]], [p[8], p[9], p[6]]])
        J_com = J - m * (c @ c * np.eye(3) - np.outer(c, c))
        _check_inertia(J_com, "head with its test mass")
        return replace(self, head=(m, c, J_com))

    def placements(self) -> np.ndarray:
        """(6, 4, 4): joint frame j in its parent at q_j = 0 (link 1 in the world, base included)."""
        out = np.array([dh_placement(self.alpha[j], self.a[j], self.theta_offset[j], self.d[j]) for j in range(N_JOINTS)])
        out[0] = self.T_world_base @ out[0]
        return out

    def spring_rest_length(self) -> float:
        """|B - A| at q = 0 [m] (or the configured reference length): where e_c = 0."""
        if self.spring["reference_length"] is not None:
            return self.spring["reference_length"]
        T12 = dh_placement(self.alpha[1], self.a[1], self.theta_offset[1], self.d[1])
        B = T12[:3, :3] @ self.spring["point_link2"] + T12[:3, 3]
        return float(np.linalg.norm(B - self.spring["point_link1"]))


def _vec(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(v))


def _inertial(mass: float, com, J: np.ndarray) -> str:
    full = (J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2])
    return f'<inertial pos="{_vec(com)}" mass="{mass:.17g}" fullinertia="{_vec(full)}"/>'


def _rotor_xml(spec: ArmSpec, j: int, placements: np.ndarray) -> str:
    """Rotor j as a body of its own, coaxial with its driven joint's axis in the carrier."""
    axis_joint = ROTOR_AXIS_JOINT[j] - 1
    T = placements[axis_joint] if axis_joint > 0 else placements[0]
    Ja = float(spec.rotor_inertia[j])
    Jt = ROTOR_TRANSVERSE_FRACTION * Ja
    offset = 0.02 if j == 5 else 0.0  # rotor 6 beside rotor 5 along the common axis
    pos = T[:3, 3] + offset * T[:3, 2]
    return (f'<body name="rotor{j + 1}" pos="{_vec(pos)}" quat="{_vec(_quat(T[:3, :3]))}">'
            f'<inertial pos="0 0 0" mass="{ROTOR_MASS_KG}" diaginertia="{_vec((Jt, Jt, Ja))}"/>'
            f'<joint name="rotor{j + 1}" type="hinge" axis="0 0 1" limited="false"/></body>')


def arm_mjcf(spec: ArmSpec, *, timestep: float = DEFAULT_TIMESTEP_S, rotors: bool = True, spring: bool = True,
             integrator: str = "implicitfast", energy: bool = False, accelerometer: bool = False) -> str:
    """The MJCF document of the arm (module docstring); ``rotors=False``: the rigid arm alone."""
    P = spec.placements()
    carried = {c: [j for j in range(N_JOINTS) if ROTOR_CARRIER[j] == c] for c in range(N_JOINTS + 1)} if rotors else {}
    closing = []
    body_xml = []
    for c in carried.get(0, []):
        body_xml.append(_rotor_xml(spec, c, P))
    for j in range(N_JOINTS):
        T = P[j]
        _check_inertia(spec.link_inertia[j], f"link {j + 1}")
        body_xml.append(f'<body name="link{j + 1}" pos="{_vec(T[:3, 3])}" quat="{_vec(_quat(T[:3, :3]))}">')
        body_xml.append(f'<joint name="joint{j + 1}" type="hinge" axis="0 0 1" limited="false"/>')
        body_xml.append(_inertial(spec.link_mass[j], spec.link_com[j], spec.link_inertia[j]))
        if j == 0 and spec.spring is not None and spring:
            body_xml.append(f'<site name="spring_a" pos="{_vec(spec.spring["point_link1"])}"/>')
        if j == 1 and spec.spring is not None and spring:
            body_xml.append(f'<site name="spring_b" pos="{_vec(spec.spring["point_link2"])}"/>')
        if j == N_JOINTS - 1:
            if spec.head is not None:
                mass, com, J = spec.head
                _check_inertia(J, "laser head")
                body_xml.append(f'<body name="head" pos="0 0 0">{_inertial(mass, com, J)}</body>')
            tool = spec.T_flange_tool
            body_xml.append(f'<site name="tcp" pos="{_vec(tool[:3, 3])}" quat="{_vec(_quat(tool[:3, :3]))}"/>')
        for c in carried.get(j + 1, []):
            # rotors carried by link j+1: placements relative to that link's frame
            body_xml.append(_rotor_xml_in_link(spec, c, j + 1))
        closing.append("</body>")
    body_xml.extend(reversed(closing))
    tendons = []
    if rotors:
        for j in range(N_JOINTS):
            n = spec.gear_ratio[j]
            coupling = ""
            if j == 5:
                coupling = f'<joint joint="joint5" coef="{-spec.n56 / n:.17g}"/>'
            k = 0.0 if j == spec.backlash_joint else spec.transmission_stiffness[j]
            tendons.append(f'<fixed name="gear{j + 1}" stiffness="{k:.17g}" damping="{spec.transmission_damping[j]:.17g}" '
                           f'springlength="0"><joint joint="rotor{j + 1}" coef="{1.0 / n:.17g}"/>'
                           f'<joint joint="joint{j + 1}" coef="-1"/>{coupling}</fixed>')
    if spec.spring is not None and spring:
        s = spec.spring
        rest = spec.spring_rest_length() - s["sigma0"] / s["stiffness"] if s["stiffness"] > 0 else 0.0
        if s["stiffness"] <= 0:
            raise Rx90Error("the virtual robot's spring needs a stiffness > 0", field="spring.stiffness")
        tendons.append(f'<spatial name="spring" stiffness="{s["stiffness"]:.17g}" springlength="{rest:.17g}">'
                       '<site site="spring_a"/><site site="spring_b"/></spatial>')
    sensors = '<sensor><accelerometer name="head_accelerometer" site="tcp"/></sensor>' if accelerometer else ""
    actuators = "".join(f'<motor name="motor{j + 1}" joint="rotor{j + 1}" gear="1"/>' for j in range(N_JOINTS)) if rotors else ""
    return (f'<mujoco model="rx90_virtual"><compiler angle="radian" autolimits="true"/>'
            f'<option timestep="{timestep:.17g}" integrator="{integrator}" gravity="{_vec(spec.gravity)}">'
            f'<flag contact="disable" constraint="disable" energy="{"enable" if energy else "disable"}"/></option>'
            f'<worldbody>{"".join(body_xml)}</worldbody>'
            f'<tendon>{"".join(tendons)}</tendon><actuator>{actuators}</actuator>{sensors}</mujoco>')


def _rotor_xml_in_link(spec: ArmSpec, j: int, carrier: int) -> str:
    """Rotor j inside link ``carrier`` (1-based): coaxial with joint ROTOR_AXIS_JOINT[j], whose axis is
    fixed in that link (its placement at q = 0 is the axis pose in the carrier frame)."""
    axis_joint = ROTOR_AXIS_JOINT[j] - 1
    T = dh_placement(spec.alpha[axis_joint], spec.a[axis_joint], spec.theta_offset[axis_joint], spec.d[axis_joint])
    if ROTOR_AXIS_JOINT[j] - 1 != carrier:
        raise Rx90Error(f"rotor {j + 1}: its axis joint {ROTOR_AXIS_JOINT[j]} is not the one after link {carrier}")
    Ja = float(spec.rotor_inertia[j])
    Jt = ROTOR_TRANSVERSE_FRACTION * Ja
    offset = 0.02 if j == 5 else 0.0
    pos = T[:3, 3] + offset * T[:3, 2]
    return (f'<body name="rotor{j + 1}" pos="{_vec(pos)}" quat="{_vec(_quat(T[:3, :3]))}">'
            f'<inertial pos="0 0 0" mass="{ROTOR_MASS_KG}" diaginertia="{_vec((Jt, Jt, Ja))}"/>'
            f'<joint name="rotor{j + 1}" type="hinge" axis="0 0 1" limited="false"/></body>')


@dataclass
class ArmModel:
    """A compiled arm: MuJoCo model and data, and where each coordinate lives.

    ``q_adr``/``qd_adr`` (6,) qpos/qvel addresses of the joints, ``phi_adr``/``phid_adr`` of the
    rotors (empty without rotors), ``gear_tendon`` (6,) tendon ids of the transmissions,
    ``tcp_site`` the focal point's site id.
    """

    spec: ArmSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    q_adr: np.ndarray
    qd_adr: np.ndarray
    phi_adr: np.ndarray
    phid_adr: np.ndarray
    gear_tendon: np.ndarray
    tcp_site: int
    spring_tendon: int = field(default=-1)

    @classmethod
    def build(cls, spec: ArmSpec, *, timestep: float = DEFAULT_TIMESTEP_S, rotors: bool = True, spring: bool = True,
              integrator: str = "implicitfast", energy: bool = False, accelerometer: bool = False) -> "ArmModel":
        xml = arm_mjcf(spec, timestep=timestep, rotors=rotors, spring=spring, integrator=integrator, energy=energy,
                       accelerometer=accelerometer)
        model = mujoco.MjModel.from_xml_string(xml)
        data = mujoco.MjData(model)
        q_adr = np.array([model.joint(f"joint{j + 1}").qposadr[0] for j in range(N_JOINTS)])
        qd_adr = np.array([model.joint(f"joint{j + 1}").dofadr[0] for j in range(N_JOINTS)])
        if rotors:
            phi_adr = np.array([model.joint(f"rotor{j + 1}").qposadr[0] for j in range(N_JOINTS)])
            phid_adr = np.array([model.joint(f"rotor{j + 1}").dofadr[0] for j in range(N_JOINTS)])
            gear = np.array([model.tendon(f"gear{j + 1}").id for j in range(N_JOINTS)])
        else:
            phi_adr = phid_adr = gear = np.zeros(0, np.int64)
        spring_id = model.tendon("spring").id if (spec.spring is not None and spring) else -1
        return cls(spec, model, data, q_adr, qd_adr, phi_adr, phid_adr, gear, model.site("tcp").id, spring_id)

    def gear_matrix(self) -> np.ndarray:
        T = np.diag(self.spec.gear_ratio)
        T[5, 4] = self.spec.n56
        return T

    def set_state(self, q, qd=None, phi=None, phid=None) -> None:
        """Joint angles/rates [rad, rad/s]; the rotors default to phi = T q (undeflected gear)."""
        d = self.data
        q = np.asarray(q, float)
        qd = np.zeros(N_JOINTS) if qd is None else np.asarray(qd, float)
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self.q_adr] = q
        d.qvel[self.qd_adr] = qd
        if self.phi_adr.size:
            T = self.gear_matrix()
            d.qpos[self.phi_adr] = T @ q if phi is None else phi
            d.qvel[self.phid_adr] = T @ qd if phid is None else phid
        d.qacc_warmstart[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(self.model, d)

    def tcp_pose(self) -> np.ndarray:
        """World pose of the focal point (4x4) at the present state (after mj_forward/mj_step)."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self.tcp_site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self.tcp_site]
        return T

    def energy(self) -> float:
        """Kinetic + potential (gravity, tendon springs) energy [J], MuJoCo's mj_energyPos/mj_energyVel."""
        m, d = self.model, self.data
        mujoco.mj_energyPos(m, d)
        mujoco.mj_energyVel(m, d)
        total = float(d.energy[0] + d.energy[1])
        return total


def inertial_vector(mass: float, com, J_com) -> np.ndarray:
    """[m, m c, J about the frame origin] in the DESIGN.md order (xx yy zz xy xz yz), Steiner."""
    c = np.asarray(com, float)
    J = np.asarray(J_com, float) + mass * (c @ c * np.eye(3) - np.outer(c, c))
    return np.array([mass, *(mass * c), J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])


def carried_link_parameters(spec: ArmSpec, *, rotors: bool = True) -> np.ndarray:
    """The 60 inertial parameters of links 1..6 in their own (this robot's) joint frames, DESIGN.md order.

    Each link's body, plus the laser head on link 6, plus the rotors it carries (mass and transverse
    and axial inertia: a spinning axisymmetric rotor's inertia tensor does not change with its angle,
    so its carried part is exactly a rigid part of the carrier). The rotors' spin about their axes
    is the model's T^T J^(m) T; their gyroscopic coupling to the carrier is not in this vector.
    """
    out = []
    for j in range(N_JOINTS):
        p = inertial_vector(spec.link_mass[j], spec.link_com[j], spec.link_inertia[j])
        if j == N_JOINTS - 1 and spec.head is not None:
            p = p + inertial_vector(*spec.head)
        if rotors:
            for r in range(N_JOINTS):
                if ROTOR_CARRIER[r] != j + 1:
                    continue
                axis_joint = ROTOR_AXIS_JOINT[r] - 1
                T = dh_placement(spec.alpha[axis_joint], spec.a[axis_joint], spec.theta_offset[axis_joint],
                                 spec.d[axis_joint])
                offset = 0.02 if r == 5 else 0.0
                pos = T[:3, 3] + offset * T[:3, 2]
                Ja = spec.rotor_inertia[r]
                J_local = np.diag([ROTOR_TRANSVERSE_FRACTION * Ja, ROTOR_TRANSVERSE_FRACTION * Ja, Ja])
                R = T[:3, :3]
                p = p + inertial_vector(ROTOR_MASS_KG, pos, R @ J_local @ R.T)
        out.append(p)
    return np.concatenate(out)
