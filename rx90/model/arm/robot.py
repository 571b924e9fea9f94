"""The robot model: kinematics, Pinocchio rigid-body dynamics, drives, spring, friction, regressor.

Thesis chapters 2 and 4. Conventions (DESIGN.md "Physics conventions"): SI units; joint-side
motor torque T^(m) = T^T K^(m) i^(m) (2.6); rotor inertia T^T J^(m) T (2.5, 4.13), not diagonal with
the 5-6 coupling n56 of the gear matrix T (2.3); the gravity-compensation spring is a slider truss
between a point on link 1 and one on link 2 with internal force sigma = sigma0 + k_c e_c (4.14)
and joint torque (de_c/dq) sigma (4.12).

Equation of motion, thesis (4.12)-(4.13) with (2.5)::

    M^N(q) qdd + c(q, qd) + g(q) + (de_c/dq)^T sigma(q) + T^(f)(qd) = T^(m),
    M^N = M(q) + T^T J^(m) T.

(The thesis prints ``- T^(f)`` in (4.12); substituting (2.5) into (4.9) gives ``+ T^(f)`` on the
left, consistent with the parameter-linear form (4.24), which is what is implemented.)

Parameter vector, thesis (4.20)-(4.30), in this order: per link k = 1..6 the ten
``m, msx, msy, msz, Jxx, Jyy, Jzz, Jxy, Jxz, Jyz`` (link frame, inertia about its origin, products
as matrix elements); the six motor inertias ``Jm1..Jm6`` (motor side); spring ``sigma0, k_c`` (if the
robot has a slider-truss spring) or ``k_gas_scale`` (a gas spring, :mod:`rx90.model.arm.gas_spring`); then the friction magnitudes of the configured friction models (RX90B: the 14
of (4.28)). The payload (laser head) is fixed to link 6, so link 6's parameters include it.

Public API: ``load_robot(path) -> Robot``, ``Robot`` (fk, jacobian, ik, ik_path, inverse_dynamics,
forward_dynamics, mass_matrix, spring_torque, regressor, linearise, with_parameters, energies),
``Linearisation``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from rx90.config import Body, ClassicModel, Friction, RobotConfig, load_robot_config
from rx90.errors import Rx90Error
from rx90.model.arm import kinematics as kin
from rx90.model.arm.chain import dh_chain, transform_matrix
from rx90.model.arm.gas_spring import gas_spring_arrays
from rx90.model.arm.urdf import arm_from_urdf
from rx90.model.friction.models import JointFriction, lugre_damping_from_ratio, model_from_dict, presliding_factor

ZERO_PRIOR_SCALE = 1e-3  # thesis 4.73: zero priors are replaced by 1e-3 in the column scaling
LINK_PARAMETER_NAMES = ("m", "msx", "msy", "msz", "Jxx", "Jyy", "Jzz", "Jxy", "Jxz", "Jyz")
# Pinocchio's dynamic parameters are [m, mx, my, mz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]; this maps the
# DESIGN.md order onto Pinocchio's: design[i] = pin[_PIN_FROM_DESIGN[i]].
_PIN_FROM_DESIGN = np.array([0, 1, 2, 3, 4, 6, 9, 5, 7, 8])
N_JOINTS = 6
_REGRESSOR_CHUNK = 1024  # samples per block of the regressor (cache-sized)
_PIN_FROM_DESIGN_ALL = np.concatenate([10 * j + _PIN_FROM_DESIGN for j in range(N_JOINTS)])


def _se3(T: np.ndarray) -> pin.SE3:
    return pin.SE3(np.asarray(T[:3, :3], dtype=float), np.asarray(T[:3, 3], dtype=float))


def body_parameters(body: Body) -> np.ndarray:
    """The ten inertial parameters (DESIGN.md order) of a body given by mass, com, inertia about the com."""
    inertia_com = body.inertia.matrix()
    return inertial_parameters(body.mass, np.asarray(body.com, float), inertia_com)


#: density of a test mass [kg/m³]: a steel block (its inertia is that of a solid steel cube)
EXTRA_MASS_DENSITY = 7850.0


def extra_mass_body(mass: float, com) -> Body:
    """A known test mass clamped to the flange (thesis 4.4.4's extra mass on the arm): ``mass`` [kg]
    centred at ``com`` [m] (flange frame), a solid steel cube about its centre (side (m/ρ)^(1/3),
    J = m s²/6 about each axis; a 2 kg block: 6.4 cm, 1.4e-3 kg·m²). Rx90Error for a mass that is
    not positive and finite or a position that is not three finite numbers."""
    mass = float(mass)
    com = np.asarray(com, float).reshape(-1)
    if not (math.isfinite(mass) and mass > 0.0):
        raise Rx90Error(f"the test mass must be a positive mass in kg, got {mass}", field="--test-mass")
    if com.shape != (3,) or not np.all(np.isfinite(com)):
        raise Rx90Error(f"the test mass's centre must be three finite numbers x,y,z [m] in the flange frame, got {com}",
                        field="--test-mass-com")
    side = (mass / EXTRA_MASS_DENSITY) ** (1.0 / 3.0)
    moment = mass * side**2 / 6.0
    return Body.model_validate({"mass": mass, "com": com.tolist(), "inertia": {"xx": moment, "yy": moment, "zz": moment}})


def extra_mass_parameters(body: Body, n_parameters: int) -> np.ndarray:
    """The model's parameter vector change (``n_parameters``, DESIGN.md order) of a test mass ``body``
    clamped to the flange: link 6's ten inertial parameters (which carry the tool, thesis 4.28), zero
    elsewhere. The rigid-body torque is linear in them: Y (p + Δp) = Y p + Y_6 Δp_6."""
    out = np.zeros(int(n_parameters))
    out[10 * (N_JOINTS - 1) : 10 * N_JOINTS] = body_parameters(body)
    return out


def inertial_parameters(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
    """[m, m s, J_origin] in the DESIGN.md order, J_origin = J_com + m (|s|^2 1 - s s^T) (Steiner)."""
    s = np.asarray(com, float)
    J = inertia_com + mass * (s @ s * np.eye(3) - np.outer(s, s))
    return np.array([mass, *(mass * s), J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])


def frame_change_matrix(T_a_b: np.ndarray) -> np.ndarray:
    """10x10 matrix L mapping inertial parameters expressed in frame b to frame a (p_a = L p_b).

    With x_a = R x_b + t: m' = m; h' = R h + m t; J'_a = R J_b R^T + 2 (t.Rh) 1 - (Rh) t^T - t (Rh)^T
    + m (|t|^2 1 - t t^T) (parallel-axis theorem for the first moment). Linear in (m, h, J).
    """
    L = np.zeros((10, 10))
    for k in range(10):
        e = np.zeros(10)
        e[k] = 1.0
        L[:, k] = _apply_frame_change(T_a_b, e)
    return L


def _apply_frame_change(T_a_b: np.ndarray, p: np.ndarray) -> np.ndarray:
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    m, h = p[0], p[1:4]
    J = np.array([[p[4], p[7], p[8]], [p[7], p[5], p[9]], [p[8], p[9], p[6]]])
    Rh = R @ h
    Ja = R @ J @ R.T + 2.0 * (t @ Rh) * np.eye(3) - np.outer(Rh, t) - np.outer(t, Rh) + m * (t @ t * np.eye(3) - np.outer(t, t))
    ha = Rh + m * t
    return np.array([m, *ha, Ja[0, 0], Ja[1, 1], Ja[2, 2], Ja[0, 1], Ja[0, 2], Ja[1, 2]])


@dataclass(frozen=True)
class Linearisation:
    """Linearised dynamics at (q0, qd0, qdd0), thesis (5.3)-(5.5), (5.11).

    ``mass`` M0 = M^N(q0) [kg·m²]; ``damping`` C0 = dT/dqd [N·m·s/rad]; ``stiffness`` = dT/dq
    [N·m/rad] (geometric, gravity and spring: N0 + G0 + K0 of (5.5)); ``tau0`` nominal torque
    without friction; ``T_world_tcp`` nominal tip pose; ``tip_jacobian`` DF (6x6, world axes,
    linear then angular); ``tip_hessian`` D²F (6x6x6): d(DF[:, j])/dq_i = tip_hessian[:, i, j].
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    tau0: np.ndarray
    T_world_tcp: np.ndarray
    tip_jacobian: np.ndarray
    tip_hessian: np.ndarray


class Robot:
    """A robot built from a validated config: Pinocchio arm + drives + spring + friction.

    Vectorised methods take q, qd, qdd of shape (6,) or (N, 6) and return the same leading shape.
    """

    def __init__(self, config: RobotConfig, *, parameters: np.ndarray | None = None, friction: JointFriction | None = None):
        self.chain, links = build_arm(config)
        if config.links is None:  # URDF robot: the link priors are the URDF's inertial elements
            config = config.model_copy(update={"links": links})
        self.config = config
        self.name = config.name
        self.gear_matrix = gear_matrix(config)
        self.max_joint_torque = np.asarray(config.drive.max_joint_torque, float)
        self.friction: JointFriction = joint_friction_from_config(config.friction) if friction is None else friction
        if self.friction.n_joints != N_JOINTS:
            raise Rx90Error(f"friction models act on {self.friction.n_joints} joints, the robot has {N_JOINTS}", field="friction")
        self.has_spring = config.spring is not None
        #: "slider_truss" (thesis 4.14) or "gas" (:mod:`rx90.model.arm.gas_spring`); None without a spring
        self.spring_kind = config.spring.kind if self.has_spring else None
        self._L_link = self._link_frame_changes()
        self.motor_inertia = np.asarray(config.drive.motor_inertia, float)
        self.motor_constant = np.asarray(config.drive.motor_constant, float)
        if self.spring_kind == "gas":
            sp = config.spring
            #: (D, k, q2_shortest, A_p, p0, V0, n) of :func:`rx90.model.arm.gas_spring.gas_spring_terms`
            self.gas_spring_packed = np.array([sp.anchor_distance_link1, sp.anchor_distance_link2, sp.q2_shortest,
                                               sp.piston_area, sp.gas_pressure_shortest, sp.gas_volume,
                                               sp.polytropic_exponent], float)
            self.spring_gas_scale = float(sp.scale)
        elif self.has_spring:
            sp = config.spring
            # given in the link frames of links 1 and 2; the spring geometry works in joint frames
            self.spring_point_link1 = _point_in_joint_frame(self.chain.T_joint_link[0], sp.point_link1)
            self.spring_point_link2 = _point_in_joint_frame(self.chain.T_joint_link[1], sp.point_link2)
            self.spring_sigma0 = float(sp.sigma0)
            self.spring_stiffness = float(sp.stiffness)
            if sp.reference_length is None:
                self.spring_reference_length = 0.0
                self.spring_reference_length = float(self._spring_length(np.zeros(1))[0][0])
            else:
                self.spring_reference_length = float(sp.reference_length)
        self.model = self._build_pinocchio_model(config)
        self.data = self.model.createData()
        self.tcp_frame = self.model.getFrameId("tcp")
        self.parameter_names, self.parameter_groups = self._parameter_names()
        self.p_prior = self._current_parameters()
        #: factor on the config's pre-sliding stiffness c0 (identified from the data, params/1 metadata)
        self.presliding_scale = 1.0
        #: per friction model, on top of ``presliding_scale``: fitted on the tracking error at the
        #: reversals (``rx90 fit-tracking``, :mod:`rx90.model.closed_loop.tracking_fit`); ones by default
        self.presliding_model_factors = np.ones(len(self.friction.model_keys))
        #: controller settings that differ from the config's (``rx90 fit-tracking`` chose them from a
        #: log: computation_delay, setpoint_velocity); the closed loop applies them over the config
        self.controller_overrides: dict = {}
        #: the closed loop's pre-sliding law when ``rx90 fit-tracking`` chose one (lugre or masing,
        #: :attr:`presliding_law`); None: the config's
        self.fitted_presliding_law: str | None = None
        if parameters is not None:
            self._set_parameters(np.asarray(parameters, float))

    # ---------------------------------------------------------------------------- construction
    def _link_frame_changes(self) -> list[np.ndarray | None]:
        """Per link: L mapping parameters in the config's link frame to the Pinocchio joint frame."""
        out: list[np.ndarray | None] = []
        for T_joint_link in self.chain.T_joint_link:
            out.append(None if np.allclose(T_joint_link, np.eye(4)) else frame_change_matrix(T_joint_link))
        return out

    def _build_pinocchio_model(self, config: RobotConfig) -> pin.Model:
        model = pin.Model()
        model.name = config.name
        model.gravity = pin.Motion(np.asarray(config.gravity, float), np.zeros(3))
        parent = 0
        c = self.chain
        # Joint j's placement in joint j-1: Rx(alpha) Tx(a) Rz(offset) Tz(d); Pinocchio's RZ joint
        # then rotates by q_j (Rz and Tz commute).
        placements = kin.modified_dh_transforms(c.alpha, c.a, c.d, c.theta_offset)
        for j in range(N_JOINTS):
            placement = placements[j]
            if j == 0:
                placement = c.T_world_base @ placement
            joint = model.addJoint(
                parent,
                pin.JointModelRZ(),
                _se3(placement),
                f"joint{j + 1}",
                np.array([1e6]),
                np.array([1e6]),
                np.array([config.limits.q_min[j]]),
                np.array([config.limits.q_max[j]]),
            )
            p_link = body_parameters(config.links[j])
            if j == N_JOINTS - 1 and config.tool.payload is not None:
                p_link = p_link + body_parameters(config.tool.payload)
            model.appendBodyToJoint(joint, self._inertia_in_joint_frame(j, p_link), pin.SE3.Identity())
            parent = joint
        model.addFrame(pin.Frame("tcp", parent, 0, _se3(c.T_flange_tool), pin.FrameType.OP_FRAME))
        return model

    def _inertia_in_joint_frame(self, j: int, p_link: np.ndarray) -> pin.Inertia:
        L = self._L_link[j]
        p_joint = p_link if L is None else L @ p_link
        if p_joint[0] <= 0.0:
            # A massless link (e.g. PUMA link 1) still has rotational inertia: Pinocchio needs m > 0
            # to hold a lever arm, so a massless body must also have a zero first moment.
            if np.any(np.abs(p_joint[1:4]) > 1e-12) or p_joint[0] < 0.0:
                raise Rx90Error(
                    f"link {j + 1}: mass {p_joint[0]:.4g} kg with first moment {p_joint[1:4]} is not a physical body",
                    field=f"links[{j}]",
                )
        pin_vector = np.empty(10)
        pin_vector[_PIN_FROM_DESIGN] = p_joint
        if p_joint[0] == 0.0:
            J = np.array([[p_joint[4], p_joint[7], p_joint[8]], [p_joint[7], p_joint[5], p_joint[9]], [p_joint[8], p_joint[9], p_joint[6]]])
            J[np.abs(J) < 1e-12 * max(float(np.abs(J).max()), 1.0)] = 0.0  # round-trip dust of a rotational-only body
            return pin.Inertia(0.0, np.zeros(3), J)
        return pin.Inertia.FromDynamicParameters(pin_vector)

    def _parameter_names(self) -> tuple[list[str], list[str]]:
        names: list[str] = []
        groups: list[str] = []
        for k in range(1, N_JOINTS + 1):
            names += [f"{n}{k}" for n in LINK_PARAMETER_NAMES]
            groups += ["link"] * 10
        names += [f"Jm{k}" for k in range(1, N_JOINTS + 1)]
        groups += ["motor"] * N_JOINTS
        if self.spring_kind == "gas":
            names += ["k_gas_scale"]
            groups += ["spring"]
        elif self.has_spring:
            names += ["sigma0", "k_c"]
            groups += ["spring", "spring"]
        names += list(self.friction.linear_names)
        groups += ["friction"] * len(self.friction.linear_names)
        return names, groups

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    @property
    def zero_prior_scale(self) -> np.ndarray:
        """(n,) the column scale (thesis 4.73) of a parameter whose prior is zero: the thesis's 1e-3
        (SI), but 1 % of T_max for a drive offset ``tau_off`` (a torque: at 1e-3 N·m its direction
        would rank among the weakest whatever the data, and be truncated toward the prior)."""
        scale = np.full(self.n_parameters, ZERO_PRIOR_SCALE)
        index = self.n_parameters - len(self.friction.linear_names)
        C = self.friction.coupling_matrix
        for m, key in enumerate(self.friction.model_keys):
            for name in self.friction.models[key].linear_names:
                if name == "tau_off":
                    scale[index] = 0.01 * float(np.max(self.max_joint_torque[C[m] != 0]))
                index += 1
        return scale

    @property
    def prior_std(self) -> np.ndarray | None:
        """(n,) one standard deviation of each parameter's prior [SI] from the config's
        ``prior_uncertainty`` (:class:`rx90.config.PriorUncertainty`), inf where a parameter has no
        prior of its own (spring, friction, offsets); None without that section."""
        spec = self.config.prior_uncertainty
        if spec is None:
            return None
        prior = np.asarray(self.p_prior, float)
        std = np.full(prior.size, np.inf)
        for j in range(N_JOINTS):
            base = 10 * j
            m, ms, J = abs(prior[base]), prior[base + 1:base + 4], prior[base + 4:base + 10]
            main = j < spec.main_links
            std[base] = (spec.main_link_mass if main else spec.wrist_link_mass) * m
            payload = self.config.tool.payload
            if j == N_JOINTS - 1 and payload is not None and spec.payload_mass is not None:
                # link 6 carries the tool (body_parameters): the flange as a wrist link, the payload as weighed
                std[base] = np.hypot(spec.wrist_link_mass * max(m - payload.mass, 0.0), spec.payload_mass * payload.mass)
            std[base + 1:base + 4] = np.hypot(spec.com_relative * np.abs(ms), m * spec.com)
            share = spec.main_link_inertia if main else spec.wrist_link_inertia
            mean_moment = float(np.mean(np.abs(J[:3])))
            std[base + 4:base + 7] = share * np.abs(J[:3])
            std[base + 7:base + 10] = share * mean_moment
        index = 10 * N_JOINTS
        std[index:index + N_JOINTS] = spec.motor_inertia * np.abs(prior[index:index + N_JOINTS])
        # a prior of exactly zero (a massless link, a product of inertia of a symmetric body) is
        # held no tighter than the smallest column scale (thesis 4.73) says it can be resolved
        return np.where(std > 0.0, std, ZERO_PRIOR_SCALE)

    def _link_parameters_from_model(self, j: int) -> np.ndarray:
        pin_vector = self.model.inertias[j + 1].toDynamicParameters()
        p_joint = pin_vector[_PIN_FROM_DESIGN]
        L = self._L_link[j]
        return p_joint if L is None else np.linalg.solve(L, p_joint)

    def _current_parameters(self) -> np.ndarray:
        parts = [self._link_parameters_from_model(j) for j in range(N_JOINTS)]
        parts.append(self.motor_inertia.copy())
        if self.spring_kind == "gas":
            parts.append(np.array([self.spring_gas_scale]))
        elif self.has_spring:
            parts.append(np.array([self.spring_sigma0, self.spring_stiffness]))
        parts.append(np.asarray(self.friction.linear_values, float))
        return np.concatenate(parts)

    def _set_parameters(self, p: np.ndarray) -> None:
        if p.shape != (self.n_parameters,):
            raise Rx90Error(f"parameter vector has {p.shape} entries, this robot has {self.n_parameters}", field="parameters")
        for j in range(N_JOINTS):
            self.model.inertias[j + 1] = self._inertia_in_joint_frame(j, p[10 * j : 10 * j + 10])
        self.data = self.model.createData()
        offset = 10 * N_JOINTS
        self.motor_inertia = p[offset : offset + N_JOINTS].copy()
        offset += N_JOINTS
        if self.spring_kind == "gas":
            self.spring_gas_scale = float(p[offset])
            offset += 1
        elif self.has_spring:
            self.spring_sigma0, self.spring_stiffness = float(p[offset]), float(p[offset + 1])
            offset += 2
        self.friction = self.friction.with_linear_values(p[offset:])

    def with_parameters(self, p: np.ndarray) -> "Robot":
        """A copy of this robot whose inertias, motor inertias, spring and friction magnitudes are ``p``."""
        robot = Robot(self.config, parameters=p, friction=self.friction)
        robot.p_prior = self.p_prior.copy()
        robot.presliding_scale = self.presliding_scale
        robot.presliding_model_factors = self.presliding_model_factors.copy()
        robot.controller_overrides = dict(self.controller_overrides)
        robot.fitted_presliding_law = self.fitted_presliding_law
        return robot

    def with_friction(self, friction: JointFriction) -> "Robot":
        """A copy with other friction models (e.g. fitted by ``rx90 fit-friction``); same model keys."""
        if tuple(friction.model_keys) != tuple(self.friction.model_keys):
            raise Rx90Error(
                f"friction models {list(friction.model_keys)} do not match the robot's {list(self.friction.model_keys)}",
                field="friction",
            )
        n_rigid = self.n_parameters - len(self.friction.linear_values)
        robot = Robot(self.config, friction=friction)
        robot._set_parameters(np.concatenate([self.parameters[:n_rigid], friction.linear_values]))
        robot.p_prior = np.concatenate([self.p_prior[:n_rigid], friction.linear_values])
        robot.presliding_scale = self.presliding_scale
        robot.presliding_model_factors = self.presliding_model_factors.copy()
        robot.controller_overrides = dict(self.controller_overrides)
        robot.fitted_presliding_law = self.fitted_presliding_law
        return robot

    @property
    def parameters(self) -> np.ndarray:
        """The robot's current parameter vector (DESIGN.md order)."""
        return self._current_parameters()

    # ---------------------------------------------------------------------------- kinematics
    def fk(self, q: np.ndarray) -> np.ndarray:
        """World pose of the tool centre point (laser focal point), (..., 4, 4)."""
        return kin.fk(self.chain, q)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian of the TCP, 6x6: rows (v_x, v_y, v_z, w_x, w_y, w_z) in world axes."""
        q = np.asarray(q, float)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.tcp_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    def ik(self, T_world_tool: np.ndarray, **kwargs):
        """All (up to 8) closed-form inverse-kinematic solutions within the joint limits."""
        return kin.ik(self.chain, T_world_tool, **kwargs)

    def ik_path(self, poses: np.ndarray, q_start: np.ndarray, **kwargs) -> np.ndarray:
        """Joint path following one IK branch continuously along ``poses`` (N, 4, 4)."""
        return kin.ik_path(self.chain, poses, q_start, **kwargs)

    # ---------------------------------------------------------------------------- drives
    def rotor_inertia(self) -> np.ndarray:
        """T^T J^(m) T, joint side [kg·m²] (thesis 2.5, 4.13)."""
        return self.gear_matrix.T @ np.diag(self.motor_inertia) @ self.gear_matrix

    def motor_torque_from_current(self, current: np.ndarray) -> np.ndarray:
        """T^(m) = T^T K^(m) i^(m) [N·m], thesis (2.6); current (..., 6) [A]."""
        return np.asarray(current, float) @ (np.diag(self.motor_constant) @ self.gear_matrix)

    def current_from_motor_torque(self, torque: np.ndarray) -> np.ndarray:
        """Inverse of (2.6): i^(m) = K^-1 T^-T T^(m) [A]."""
        A = self.gear_matrix.T @ np.diag(self.motor_constant)
        return np.linalg.solve(A, np.asarray(torque, float).T).T

    # ---------------------------------------------------------------------------- elastic joints
    def joint_elasticity(self, frequency_hz: float, joints, damping_ratio: float) -> tuple[np.ndarray, np.ndarray]:
        """Stiffness and damping of elastic ``joints`` (0-based) for a lowest locked-rotor frequency.

        Locked rotors (the stiff velocity loop holds the motors): K v = omega² M_link v on the
        elastic joints at the candle pose q = 0, M_link the link-side inertia (no rotor); k_j
        proportional to M_jj, scaled so that the lowest omega = 2 pi ``frequency_hz``. Damping
        d_j = 2 zeta sqrt(k_j M_jj). Returns two 6-vectors [N·m/rad], [N·m·s/rad], 0 on rigid joints.
        """
        elastic = sorted(int(j) for j in joints)
        M = self.mass_matrix(np.zeros(N_JOINTS)) - self.rotor_inertia()
        M_link = M[np.ix_(elastic, elastic)]
        ratio = np.diag(M_link) / M_link[0, 0]
        omega2 = np.min(np.linalg.eigvals(np.linalg.solve(M_link, np.diag(ratio))).real)
        scale = (2.0 * np.pi * float(frequency_hz)) ** 2 / omega2
        stiffness = np.zeros(N_JOINTS)
        damping = np.zeros(N_JOINTS)
        stiffness[elastic] = ratio * scale
        damping[elastic] = 2.0 * float(damping_ratio) * np.sqrt(stiffness[elastic] * np.diag(M_link))
        return stiffness, damping

    def flexibility(self) -> tuple[np.ndarray, np.ndarray]:
        """The config's elastic joints (``flexibility``) as (stiffness, damping) 6-vectors.

        Raises a :class:`Rx90Error` naming the config file when it has no ``flexibility`` section.
        """
        cfg = self.config.flexibility
        if cfg is None:
            raise Rx90Error("the robot config has no 'flexibility' section (elastic joints); add e.g. "
                            "flexibility: {joints: [2, 3], frequency: '10 Hz'}", file=self.config.source,
                            field="flexibility")
        return self.joint_elasticity(cfg.frequency, [j - 1 for j in cfg.joints], cfg.damping_ratio)

    def transmission_coupling(self) -> np.ndarray:
        """A = diag(T)^-1 T (6, 6): the transmission deflections referred to the joint side are
        delta = A (theta - q), theta = T^-1 phi the rotor angles referred to the joint side (thesis 2.3).

        Each row of the gear matrix divided by its diagonal: A = I on uncoupled joints; on the
        RX90B's wrist delta_6 = (phi_6 - n56 q_5) / n6 - q_6. The tensions s = K delta + D delta'
        act on the links as A^T s and on the rotors as -A^T s (joint side).
        """
        T = self.gear_matrix
        return T / np.diag(T)[:, None]

    def coupled_joints(self) -> np.ndarray:
        """(6, 6) booleans: joints i != j coupled in the gear matrix T or sharing a friction model (C).

        Elastic joints must be closed under this coupling (:meth:`elastic_groups`).
        """
        T = self.gear_matrix
        C = np.asarray(self.friction.coupling_matrix, float) != 0.0
        coupled = (T != 0.0) | (T.T != 0.0) | ((C.T.astype(int) @ C.astype(int)) > 0)
        np.fill_diagonal(coupled, False)
        return coupled

    def elastic_groups(self, stiffness) -> list[np.ndarray]:
        """The elastic joints (stiffness > 0) as groups of coupled joints (:meth:`coupled_joints`), 0-based,
        ascending: singletons on uncoupled joints, (4, 5) for an elastic RX90B wrist.

        Raises an :class:`Rx90Error` (field ``joint_stiffness``) when an elastic joint is coupled to a
        rigid one: coupled transmissions are elastic together (5 iff 6 on the RX90B).
        """
        elastic = np.asarray(stiffness, float) > 0.0
        coupled = self.coupled_joints()
        groups, seen = [], set()
        for start in np.flatnonzero(elastic):
            if start in seen:
                continue
            group, frontier = {int(start)}, [int(start)]
            while frontier:
                j = frontier.pop()
                for i in np.flatnonzero(coupled[j]):
                    if not elastic[i]:
                        raise Rx90Error(f"joint {j + 1} is elastic but joint {i + 1}, coupled to it (gear matrix or a "
                                        f"shared friction model), is rigid: coupled joints are elastic together; give "
                                        f"joints {sorted({j + 1, int(i) + 1})} both a stiffness > 0 or both 0",
                                        field="joint_stiffness")
                    if int(i) not in group:
                        group.add(int(i))
                        frontier.append(int(i))
            seen |= group
            groups.append(np.array(sorted(group)))
        return groups

    def transmission_stiffness(self, stiffness) -> np.ndarray:
        """A^T K A (6, 6) [N·m/rad]: the transmissions' stiffness seen by the link (and the rotor)
        deflection theta - q, K = diag(k) (:meth:`transmission_coupling`); diag(k) on uncoupled joints."""
        A = self.transmission_coupling()
        return A.T @ np.diag(np.asarray(stiffness, float)) @ A

    def static_deflection(self, theta: np.ndarray, stiffness: np.ndarray, iterations: int = 4) -> np.ndarray:
        """Link angles q at rest behind elastic joints held at motor angles ``theta`` (N, 6) [rad].

        Static equilibrium A^T K A (theta - q) = g(q) + spring(q) on the elastic joints (g by
        Pinocchio's generalised gravity; A^T K A = diag(k) on uncoupled joints, a 2x2 block on a
        coupled wrist, :meth:`transmission_stiffness`), solved by fixed-point iteration from
        q = theta; it contracts while the gravity stiffness dg/dq is small against k (a relative
        step of about |dg/dq| / k, below 1e-2 for the RX90B). Rigid joints keep q = theta.
        """
        theta = np.atleast_2d(np.asarray(theta, float))
        k = np.asarray(stiffness, float)
        groups = self.elastic_groups(k)
        S = self.transmission_stiffness(k)
        q = theta.copy()
        for _ in range(iterations):
            held = self.holding_torque(q)
            for g in groups:
                if g.size == 1:
                    q[:, g] = theta[:, g] - held[:, g] / k[g]
                else:
                    q[:, g] = theta[:, g] - np.linalg.solve(S[np.ix_(g, g)], held[:, g].T).T
        return q

    # ---------------------------------------------------------------------------- spring
    def _spring_length(self, q2: np.ndarray):
        """Spring length and its first two derivatives in q2: (L, dL, d2L) [m, m/rad, m/rad²]."""
        q2 = np.atleast_1d(np.asarray(q2, float))
        c = self.chain
        A = self.spring_point_link1
        B = self.spring_point_link2
        zero_to_one = kin.modified_dh_transforms(c.alpha[1:2], c.a[1:2], np.zeros(1), np.zeros(1))[0]  # Rx(alpha1) Tx(a1)
        R0, t0 = zero_to_one[:3, :3], zero_to_one[:3, 3]
        theta = q2 + c.theta_offset[1]
        cos, sin = np.cos(theta), np.sin(theta)
        # B in frame 1: R0 Rz(theta) (B + d2 z) + t0, and its q2-derivatives
        Bz = B + np.array([0.0, 0.0, c.d[1]])
        rot = np.stack([cos * Bz[0] - sin * Bz[1], sin * Bz[0] + cos * Bz[1], np.full_like(cos, Bz[2])], axis=-1)
        drot = np.stack([-sin * Bz[0] - cos * Bz[1], cos * Bz[0] - sin * Bz[1], np.zeros_like(cos)], axis=-1)
        ddrot = np.stack([-cos * Bz[0] + sin * Bz[1], -sin * Bz[0] - cos * Bz[1], np.zeros_like(cos)], axis=-1)
        r = rot @ R0.T + t0 - A
        dr = drot @ R0.T
        ddr = ddrot @ R0.T
        length = np.linalg.norm(r, axis=-1)
        u = r / length[..., None]
        dlength = np.einsum("...i,...i->...", u, dr)
        ddlength = (np.einsum("...i,...i->...", dr, dr) - dlength**2) / length + np.einsum("...i,...i->...", u, ddr)
        return length, dlength, ddlength

    def gas_spring_terms(self, q2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per unit scale: the gas spring's joint-2 torque tau_gas [N·m], energy [J] and dtau_gas/dq2
        [N·m/rad] at joint angles q2 [rad] (:func:`rx90.model.arm.gas_spring.gas_spring_terms`; the slider
        truss of thesis 4.4b, 4.12 with a polytropic gas law in place of 4.14)."""
        if self.spring_kind != "gas":
            raise Rx90Error(f"the robot's spring is {self.spring_kind or 'absent'}, not a gas spring", field="spring")
        return gas_spring_arrays(q2, self.gas_spring_packed)

    def spring_elongation(self, q: np.ndarray):
        """Elongation e_c(q2) [m] and de_c/dq2 [m/rad], thesis (4.4b), (4.5b) (slider-truss spring)."""
        if self.spring_kind == "gas":
            raise Rx90Error("spring_elongation is the slider truss's; a gas spring has gas_spring_terms", field="spring")
        q = np.asarray(q, float)
        length, dlength, _ = self._spring_length(q[..., 1])
        shape = q.shape[:-1]
        return (length - self.spring_reference_length).reshape(shape), dlength.reshape(shape)

    def spring_torque(self, q: np.ndarray) -> np.ndarray:
        """Joint torque of the spring (de_c/dq)^T sigma, sigma = sigma0 + k_c e_c [N·m], thesis (4.12), (4.14);
        a gas spring's is k_gas_scale x tau_gas(q2) (:mod:`rx90.model.arm.gas_spring`)."""
        q = np.asarray(q, float)
        out = np.zeros_like(q)
        if not self.has_spring:
            return out
        if self.spring_kind == "gas":
            out[..., 1] = self.spring_gas_scale * self.gas_spring_terms(q[..., 1])[0]
            return out
        e, de = self.spring_elongation(q)
        out[..., 1] = (self.spring_sigma0 + self.spring_stiffness * e) * de
        return out

    def spring_energy(self, q: np.ndarray) -> np.ndarray:
        """Potential energy of the spring, V = sigma0 e + k_c e²/2 [J], a gas spring's k_gas_scale x W(q2)
        (its q-gradient is the spring torque)."""
        if not self.has_spring:
            return np.zeros(np.asarray(q).shape[:-1])
        if self.spring_kind == "gas":
            return self.spring_gas_scale * self.gas_spring_terms(np.asarray(q, float)[..., 1])[1]
        e, _ = self.spring_elongation(q)
        return self.spring_sigma0 * e + 0.5 * self.spring_stiffness * e**2

    def _spring_stiffness_matrix(self, q: np.ndarray) -> np.ndarray:
        K = np.zeros((N_JOINTS, N_JOINTS))
        if self.spring_kind == "gas":
            K[1, 1] = self.spring_gas_scale * float(self.gas_spring_terms(np.array([q[1]]))[2][0])
        elif self.has_spring:
            length, dlength, ddlength = self._spring_length(np.array([q[1]]))
            e = length[0] - self.spring_reference_length
            sigma = self.spring_sigma0 + self.spring_stiffness * e
            K[1, 1] = self.spring_stiffness * dlength[0] ** 2 + sigma * ddlength[0]
        return K

    # ---------------------------------------------------------------------------- dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M^N(q) = M(q) + T^T J^(m) T [kg·m²], thesis (4.13)."""
        M = pin.crba(self.model, self.data, np.asarray(q, float))
        M = np.triu(M) + np.triu(M, 1).T
        return M + self.rotor_inertia()

    def rigid_inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """Arm-only torques by Pinocchio RNEA (payload included, no rotor, spring or friction) [N·m]."""
        q, qd, qdd = _as_samples(q, qd, qdd)
        out = np.empty_like(q)
        for k in range(q.shape[0]):
            out[k] = pin.rnea(self.model, self.data, q[k], qd[k], qdd[k])
        return out

    def inverse_dynamics(self, q, qd, qdd, friction: bool = True, presliding=None) -> np.ndarray:
        """Joint-side motor torque T^(m) [N·m] for (q, qd, qdd), thesis (4.12)/(4.29).

        Rigid arm (RNEA, payload included) + rotor inertia T^T J^(m) T qdd + spring + sliding
        friction when ``friction``: the switching model (3.68), or with ``presliding`` (N, n_models)
        the pre-sliding along the motion (:meth:`presliding_factor`).
        """
        q_s, qd_s, qdd_s = _as_samples(q, qd, qdd)
        tau = self.rigid_inverse_dynamics(q_s, qd_s, qdd_s)
        tau += qdd_s @ self.rotor_inertia().T
        tau += self.spring_torque(q_s)
        if friction:
            tau += self.friction.torque(qd_s, presliding)
        return tau.reshape(np.shape(q))

    # ---------------------------------------------------------------------------- pre-sliding
    def lugre_damping(self, q0, *, stiffness=None, damping_ratio: float | None = None, mass_matrix=None) -> np.ndarray:
        """LuGre micro-damping c1 per friction model [N·m·s/rad], thesis (3.79) at the pose ``q0``.

        c1 = 2 zeta sqrt(c0 J_k) with the effective inertia of model k, J_k = 1 / (c_k M^N(q0)^-1 c_k^T)
        (c_k: row k of the coupling matrix); ``mass_matrix`` replaces M^N(q0). c0 and zeta default
        to the config's ``friction.presliding``.
        """
        cfg = self.config.friction.presliding
        c0 = self.presliding_stiffness(stiffness)
        zeta = cfg.damping_ratio if damping_ratio is None else float(damping_ratio)
        C = np.asarray(self.friction.coupling_matrix, float)
        M = self.mass_matrix(q0) if mass_matrix is None else np.asarray(mass_matrix, float)
        effective_inertia = 1.0 / np.einsum("kj,ji,ki->k", C, np.linalg.inv(M), C)
        return lugre_damping_from_ratio(c0, effective_inertia, zeta)

    def holding_torque(self, q) -> np.ndarray:
        """The torque the motors hold at rest at q: generalised gravity (Pinocchio) plus the spring's
        [N·m], (6,) for one pose or (N, 6) for several."""
        q = np.asarray(q, float)
        poses = np.atleast_2d(q)
        held = np.array([pin.computeGeneralizedGravity(self.model, self.data, x) for x in poses]) + self.spring_torque(poses)
        return held[0] if q.ndim == 1 else held

    def controller_settings(self, overrides=None):
        """The closed loop's :class:`rx90.model.controller.cascade.ControllerSettings`: the config's controller,
        then ``controller_overrides`` (fitted), then ``overrides``."""
        from rx90.model.controller.cascade import ControllerSettings

        return ControllerSettings.from_config(self.config, {**self.controller_overrides, **dict(overrides or {})})

    @property
    def presliding_law(self) -> str:
        """The closed loop's pre-sliding (:data:`rx90.model.closed_loop.PRESLIDING_MODELS`): the one
        ``rx90 fit-tracking`` chose on tracking logs, else the config's ``friction.presliding.model``
        (which the identification's regressor always takes, :meth:`presliding_factor`)."""
        return self.fitted_presliding_law or self.config.friction.presliding.model

    def presliding_stiffness(self, stiffness=None) -> np.ndarray:
        """The LuGre bristle stiffness c0 per friction model [N·m/rad] (config ``friction.presliding``
        times ``presliding_scale``, the factor identification chose from the data, times
        ``presliding_model_factors``, fitted per model on the tracking error)."""
        n_models = len(self.friction.model_keys)
        if stiffness is None:
            stiffness = (np.asarray(self.config.friction.presliding.stiffness, float) * self.presliding_scale
                         * self.presliding_model_factors)
        c0 = np.asarray(stiffness, float).reshape(-1)
        if c0.shape[0] != n_models or np.any(c0 <= 0):
            raise Rx90Error(f"need {n_models} positive pre-sliding stiffnesses c0 [N·m/rad], got {c0}",
                            field="friction.presliding.stiffness")
        return c0

    def presliding_factor(self, q, qd, qdd, sample_rate_hz: float, *, periodic=False, mode: str | None = None,
                          segment=None, stiffness_factor: float = 1.0, level_offset=None) -> np.ndarray:
        """Pre-sliding factor φ (N, n_models) of the friction models along a sampled motion.

        The configured pre-sliding (``friction.presliding.model``, or ``mode``) of the closed loop,
        for the regressor and inverse dynamics (:func:`rx90.model.friction.models.presliding_factor`);
        c1 from (3.79) at each stretch's first pose, as the closed loop takes it at its start.
        ``segment`` (N,) ints splits the samples into contiguous stretches; ``periodic`` (a bool,
        or a mapping segment label -> bool) says which are whole periods. ``stiffness_factor``
        scales the configured c0 (and c1 with it, 3.79); ``level_offset`` (n_models,) [N·m] adds
        a constant level to each model's g (see :func:`rx90.model.friction.models.presliding_factor`).
        """
        q, qd, qdd = _as_samples(q, qd, qdd)
        cfg = self.config.friction.presliding
        mode = cfg.model if mode is None else mode
        C = np.asarray(self.friction.coupling_matrix, float)
        segment = np.zeros(q.shape[0], int) if segment is None else np.asarray(segment).reshape(-1)
        out = np.empty((q.shape[0], C.shape[0]))
        for label in np.unique(segment):
            rows = np.flatnonzero(segment == label)
            stiffness = damping = None
            if mode == "lugre":
                stiffness = self.presliding_stiffness() * float(stiffness_factor)
                damping = self.lugre_damping(q[rows[0]], stiffness=stiffness)
            wraps = bool(periodic.get(label, False)) if isinstance(periodic, Mapping) else bool(periodic)
            out[rows] = presliding_factor(qd[rows] @ C.T, qdd[rows] @ C.T, sample_rate_hz, friction=self.friction,
                                          mode=mode, stiffness=stiffness, damping=damping,
                                          arctan_scale=cfg.arctan_scale, periodic=wraps, level_offset=level_offset)
        return out

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau_net: np.ndarray) -> np.ndarray:
        """Joint acceleration [rad/s²] for the net drive torque tau_net = T^(m) - T^(f) [N·m].

        Solves M^N(q) qdd = tau_net - c(q, qd) - g(q) - spring(q), thesis (4.12)-(4.13).
        """
        q, qd, tau_net = (np.asarray(x, float) for x in (q, qd, tau_net))
        if q.ndim == 2:
            return np.stack([self.forward_dynamics(q[k], qd[k], tau_net[k]) for k in range(q.shape[0])])
        bias = pin.nonLinearEffects(self.model, self.data, q, qd)
        M = self.mass_matrix(q)
        return np.linalg.solve(M, tau_net - bias - self.spring_torque(q))

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """Kinetic energy of arm and rotors, qd^T M^N qd / 2 [J]."""
        qd = np.asarray(qd, float)
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravity plus spring potential energy [J]."""
        q = np.asarray(q, float)
        return float(pin.computePotentialEnergy(self.model, self.data, q)) + float(self.spring_energy(q))

    # ---------------------------------------------------------------------------- regressor
    def regressor(self, q, qd, qdd, presliding=None) -> np.ndarray:
        """Parameter-linear form Phi(q, qd, qdd) p = T^(m), thesis (4.29)-(4.30).

        Returns (6N, n_parameters): rows 6k..6k+5 belong to sample k; columns in the order of
        ``parameter_names``. Links: Pinocchio's joint-torque regressor (moved to the config's link
        frames where they differ from the joint frames); motors (4.25a) T^T diag(T qdd); spring
        (4.22)-(4.23) (de_c/dq)^T [1, e_c]; friction (4.26)-(4.27) with the fixed nonlinear
        friction parameters: the switching model (3.68), or with ``presliding`` (N, n_models,
        from :meth:`presliding_factor`) the pre-sliding friction along the motion.
        """
        q, qd, qdd = _as_samples(q, qd, qdd)
        n = q.shape[0]
        Y = np.empty((n, N_JOINTS, self.n_parameters))
        links = np.empty((min(n, _REGRESSOR_CHUNK), N_JOINTS, 10 * N_JOINTS))  # reused: no fresh pages per chunk
        for start in range(0, n, _REGRESSOR_CHUNK):  # chunks keep the working set in cache
            stop = min(start + _REGRESSOR_CHUNK, n)
            self._regressor_chunk(q[start:stop], qd[start:stop], qdd[start:stop], Y[start:stop], links[: stop - start])
        if presliding is not None:
            Y[:, :, self.n_parameters - len(self.friction.linear_names):] = self.friction.linear_columns(qd, presliding)
        return Y.reshape(n * N_JOINTS, self.n_parameters)

    def _regressor_chunk(self, q, qd, qdd, Y, links) -> None:
        n = q.shape[0]
        model, data, joint_torque_regressor = self.model, self.data, pin.computeJointTorqueRegressor
        for k in range(n):
            links[k] = joint_torque_regressor(model, data, q[k], qd[k], qdd[k])
        Y[:, :, : 10 * N_JOINTS] = links[:, :, _PIN_FROM_DESIGN_ALL]
        for j, L in enumerate(self._L_link):
            if L is not None:
                Y[:, :, 10 * j : 10 * j + 10] = Y[:, :, 10 * j : 10 * j + 10] @ L
        col = 10 * N_JOINTS
        motor_acc = qdd @ self.gear_matrix.T  # (n, 6): T qdd
        Y[:, :, col : col + N_JOINTS] = self.gear_matrix.T[None, :, :] * motor_acc[:, None, :]
        col += N_JOINTS
        if self.spring_kind == "gas":
            Y[:, :, col] = 0.0
            Y[:, 1, col] = self.gas_spring_terms(q[:, 1])[0]
            col += 1
        elif self.has_spring:
            e, de = self.spring_elongation(q)
            Y[:, :, col : col + 2] = 0.0
            Y[:, 1, col] = de
            Y[:, 1, col + 1] = e * de
            col += 2
        Y[:, :, col:] = self.friction.linear_columns(qd)

    # ---------------------------------------------------------------------------- linearisation
    def linearise(self, q0: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray) -> Linearisation:
        """Mass, damping and stiffness sensitivities and tip derivatives, thesis (5.3)-(5.5), (5.11).

        Uses Pinocchio's analytical RNEA derivatives; adds rotor inertia and the spring; friction
        excluded (the simulation keeps it as a nonlinear block).
        """
        q0, qd0, qdd0 = (np.asarray(x, float) for x in (q0, qd0, qdd0))
        dtau_dq, dtau_dv, _ = pin.computeRNEADerivatives(self.model, self.data, q0, qd0, qdd0)
        dtau_dq, dtau_dv = np.array(dtau_dq), np.array(dtau_dv)
        tau0 = pin.rnea(self.model, self.data, q0, qd0, qdd0) + self.rotor_inertia() @ qdd0 + self.spring_torque(q0)
        stiffness = dtau_dq + self._spring_stiffness_matrix(q0)
        J, H = self.tip_derivatives(q0)
        return Linearisation(
            mass=self.mass_matrix(q0),
            damping=dtau_dv,
            stiffness=stiffness,
            tau0=np.array(tau0),
            T_world_tcp=self.fk(q0),
            tip_jacobian=J,
            tip_hessian=H,
        )

    def tip_derivatives(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First and second geometric transfer functions of the TCP, thesis (4.5a), (4.6).

        DF (6x6): linear and angular velocity of the TCP per joint rate, world axes. D²F (6x6x6):
        for revolute joints with world axes z_i, d(J_v,j)/dq_i = z_min(i,j) x J_v,max(i,j) and
        d(z_j)/dq_i = z_i x z_j for i < j, else 0.
        """
        J = self.jacobian(q)
        axes = np.array([self.data.oMi[j + 1].rotation[:, 2] for j in range(N_JOINTS)])
        H = np.zeros((6, N_JOINTS, N_JOINTS))
        for i in range(N_JOINTS):
            for j in range(N_JOINTS):
                lo, hi = min(i, j), max(i, j)
                H[:3, i, j] = np.cross(axes[lo], J[:3, hi])
                if i < j:
                    H[3:, i, j] = np.cross(axes[i], axes[j])
        return J, H


def gear_matrix(config: RobotConfig) -> np.ndarray:
    """The gear matrix T of thesis (2.3): diag(n_j) with the 5-6 coupling n56 at T[5, 4]."""
    T = np.diag(np.asarray(config.drive.gear_ratio, float))
    T[5, 4] = config.drive.n56
    return T


def joint_friction_from_config(friction: Friction) -> JointFriction:
    """The robot's sliding friction from its config (thesis 3.48, 3.50 or 3.5 per model)."""
    models = {}
    for key, cfg in friction.models.items():
        row = cfg.model_dump()
        if isinstance(cfg, ClassicModel):
            # config: magnitude for negative velocity; friction model: signed level
            row["coulomb_neg"] = None if cfg.coulomb_neg is None else -cfg.coulomb_neg
            if cfg.stribeck == 0.0:
                row["qd_s"] = None
        models[key] = model_from_dict(row)
    return JointFriction(models)


def friction_warnings(config: RobotConfig) -> list[str]:
    """Where the friction models and the drive disagree (text): a coupled wrist (n56 != 0) with
    per-joint friction models, whose motor 6 turns with q5 + q6 so that its friction acts on
    qd5 + qd6 (thesis 3.49-3.50); models a, b, c without the coupling. ``rx90 config check`` and
    ``rx90 identify`` report them."""
    warnings = []
    n56 = float(config.drive.n56)
    if n56 != 0.0 and not config.friction.coupled_wrist:
        warnings.append(f"coupled wrist (drive.n56 = {n56:g}) with per-joint friction models 1..6: motor 6 turns with q5 + q6, "
                        "so its friction acts on qd5 + qd6 (thesis 3.49-3.50), which models 5 and 6 (on qd5, qd6) cannot "
                        "represent; key the friction models 1, 2, 3, 4, a, b, c")
    if n56 == 0.0 and config.friction.coupled_wrist:
        warnings.append("friction models a, b, c (thesis 3.50) describe a coupled wrist, but drive.n56 = 0 (no 5-6 coupling)")
    return warnings


def config_report(config: RobotConfig) -> dict:
    """What ``rx90 config check`` adds for a robot: it builds the model as identify does.

    Returns ``parameter_count`` and ``parameter_names`` (thesis 4.30, the order of params/1),
    ``friction_models`` (keys, in order) and their ``presliding_stiffness`` c0 [N·m/rad], the
    modified-DH table actually used (``dh``: alpha, a, d, theta_offset, derived from a URDF where
    the config gives one), ``closed_form_ik`` (bool) and ``warnings`` (text): a coupled wrist
    (n56 != 0) with per-joint friction models, whose motor 6 turns with q5 + q6 so that its
    friction acts on qd5 + qd6 (thesis 3.49-3.50); models a, b, c without the coupling; no
    closed-form IK (seams unavailable). Raises what the construction raises (:class:`Rx90Error`).
    """
    robot = Robot(config)
    warnings = friction_warnings(config)
    reason = robot.chain._ik_unsupported_reason
    if reason is not None and robot.chain._ik_start is None:
        warnings.append(f"no closed-form inverse kinematics, so no seams (simulate --seam, measure seam): {reason}")
    chain = robot.chain
    return {
        "parameter_count": robot.n_parameters,
        "parameter_names": list(robot.parameter_names),
        "friction_models": list(robot.friction.model_keys),
        "presliding_stiffness": robot.presliding_stiffness().tolist(),
        "dh": {"alpha": chain.alpha.tolist(), "a": chain.a.tolist(), "d": chain.d.tolist(),
               "theta_offset": chain.theta_offset.tolist()},
        "closed_form_ik": reason is None,
        "warnings": warnings,
    }


def _point_in_joint_frame(T_joint_link: np.ndarray, point) -> np.ndarray:
    return T_joint_link[:3, :3] @ np.asarray(point, float) + T_joint_link[:3, 3]


def build_arm(config: RobotConfig) -> tuple[kin.DHChain, list[Body]]:
    """The one construction of the arm: its chain and the six link bodies (in the link frames).

    DH configs: the table (modified, or standard regrouped) and the config's ``links``. URDF
    configs (``kinematics.convention: urdf``): the exact modified-DH description of the URDF's
    joints and its inertial elements, in the URDF link frames (:mod:`rx90.model.arm.urdf`); links given
    in the config (a copy made by a Robot) take precedence. Closed-form IK is checked lazily: a
    chain that is not of the PUMA type serves everything but seams (:func:`kin.ik` says why).
    """
    k = config.kinematics
    if k.convention == "urdf":
        if config.urdf_xml is None:
            raise Rx90Error("the URDF has not been read; load the robot config with rx90.config.load_robot_config",
                            file=config.source, field="kinematics.urdf")
        chain, bodies = arm_from_urdf(
            config.urdf_xml,
            T_world_root=transform_matrix(k.base),
            T_flange_tool=transform_matrix(config.tool.T_flange_tool),
            q_min=np.asarray(config.limits.q_min, float),
            q_max=np.asarray(config.limits.q_max, float),
            source=str(config.urdf_path),
        )
        return chain, list(config.links) if config.links is not None else bodies
    return dh_chain(config), list(config.links)


def _as_samples(*arrays):
    out = []
    for x in arrays:
        x = np.asarray(x, float)
        if x.shape[-1] != N_JOINTS:
            raise Rx90Error(f"expected arrays with {N_JOINTS} joint columns, got shape {x.shape}")
        out.append(x.reshape(-1, N_JOINTS))
    return out


def load_robot(path: str | Path, *, parameters: np.ndarray | None = None) -> Robot:
    """Load a robot config (validated) and build the model; optionally set a parameter vector."""
    return Robot(load_robot_config(path), parameters=parameters)
