"""Plant blocks of the closed loop (thesis 2.2, 2.6, 3.48-3.52, 3.68-3.70, 4.12-4.14): parameter
layouts (the ``FR_*``, ``SP_*``, ``DR_*``, ``TR_*`` rows) and the builders of the drive, friction,
spring, arm, elastic-transmission and extra-torque blocks. See :mod:`rx90.model.closed_loop`.
"""

from __future__ import annotations

import math

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.controller import cascade as ctl
from rx90.model.controller.cascade import BUS_WIDTH, N_JOINTS, Block, ControllerSettings
from rx90.model.friction.models import BearingFriction, ClassicFriction, GearFriction
from rx90.model.friction.laws import VISCOUS_LIMITING, VISCOUS_LINEAR, VISCOUS_POWER, W_FLOOR  # noqa: F401  (API)
from rx90.model.arm.robot import Robot
from rx90.config import CLOSED_LOOP_LAWS


#: the closed loop's pre-sliding settings: its laws (:data:`rx90.config.CLOSED_LOOP_LAWS`) and "off"
#: (sliding friction only); the kernels switch on their codes
PRESLIDING_MODELS = CLOSED_LOOP_LAWS + ("off",)
_PRESLIDING_CODE = {"off": 0.0, "lugre": 1.0, "arctan": 2.0, "switching": 3.0, "masing": 5.0}
#: ROS2's gamma, 1 + 1/sqrt(2) (L-stable).
ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)

KIND_FRICTION = 20
KIND_SPRING = 21
KIND_ARM = 22
KIND_EXTRA_TORQUE = 23
KIND_TRANSMISSION = 24

# friction block parameter rows (columns: friction models)
FR_LEVEL_POS, FR_LEVEL_NEG, FR_STRIBECK, FR_QD_S, FR_DELTA = 0, 1, 2, 3, 4
FR_VISC_KIND, FR_VISC_MAG, FR_VISC_SHAPE = 5, 6, 7
FR_C0, FR_C1, FR_ARCTAN_C, FR_ACTIVE, FR_MODE = 8, 9, 10, 11, 12
FR_CT = 13  # rows 13..18: C^T (joint j, model m) = C[m, j]
FR_OFFSET = 19  # a classic model's constant torque (the drive's current offset), at every velocity
_FR_ROWS = (
    "level_pos", "level_neg", "stribeck", "qd_s", "delta", "viscous_kind", "viscous_magnitude", "viscous_shape",
    "c0", "c1", "arctan_c", "active", "mode", *(f"coupling_joint{j + 1}" for j in range(N_JOINTS)), "offset",
)
# friction block state rows (columns: friction models): the bristle state z [rad]; for Masing
# pre-sliding also the last direction of motion (+-1, 0 before the first), the number of remembered
# reversals and their bristle states, innermost last (:func:`kernels._masing_relax`)
FZ_Z, FZ_DIRECTION, FZ_COUNT, FZ_MEMORY = 0, 1, 2, 3
#: Reversals Masing pre-sliding remembers; when full, the innermost open loop is forgotten.
MASING_DEPTH = 8
FRICTION_STATE_ROWS = FZ_MEMORY + MASING_DEPTH
_FZ_ROWS = ("z", "direction", "reversals", *(f"reversal_{i + 1}" for i in range(MASING_DEPTH)))
#: Floor of the asperity level [N·m] (keeps c0|w|/g finite); the viscous laws' codes and their
#: velocity floor ``W_FLOOR`` [rad/s] are :mod:`rx90.model.friction.laws`'s.
G_FLOOR = 1e-9

# spring block parameter rows
SP_A, SP_BZ, SP_R0, SP_T0, SP_SCALARS = 0, 1, 2, 5, 6  # R0 rows 2..4; scalars: offset, L_ref, sigma0, k_c, on
# gas spring: SP_SCALARS column 5 the kind (SP_KIND_*), column 6 the identified scale; row SP_GAS the
# packed (D, k, q2_shortest, A_p, p0, V0, n) of :func:`rx90.model.arm.gas_spring.gas_spring_terms`
SP_GAS = 7
SP_KIND_SLIDER_TRUSS, SP_KIND_GAS = 0.0, 1.0
# drive block parameter rows: 0..5 gear matrix T, 6 motor constants
DR_K = 6
# transmission block parameter rows (elastic joints, two-mass): stiffness, damping, on, rotor inertia
# J_R (rows 3..8, the elastic block of T^T J^(m) T), deflection map A = diag(T)^-1 T (rows 9..14,
# A[k, j] in row TR_A + k, elastic block only)
TR_K, TR_D, TR_ON, TR_JR, TR_A = 0, 1, 2, 3, 9


# --------------------------------------------------------------------------------------------
# plant blocks


def drive_sense_block(robot: Robot) -> Block:
    """Drive kinematics, thesis (2.2a-b): phi = T q, phid = T qd (motor side) [rad, rad/s]."""
    params = np.zeros((7, BUS_WIDTH))
    params[:6, :6] = robot.gear_matrix
    params[DR_K, :6] = robot.motor_constant
    return Block("drive_sense", ctl.KIND_DRIVE_SENSE, inputs=("q", "qd"), outputs=("phi", "phid"),
                 param_rows=(*(f"T_row{j + 1}" for j in range(6)), "k_m"), params=params, divider=1,
                 description="phi = T q, phid = T qd")


def drive_torque_block(robot: Robot) -> Block:
    """Motor torque at the joints, thesis (2.6): T^(m) = T^T K^(m) i^(m) [N·m]."""
    params = drive_sense_block(robot).params
    return Block("drive_torque", ctl.KIND_DRIVE_TORQUE, inputs=("current",), outputs=("motor_torque",),
                 param_rows=(*(f"T_row{j + 1}" for j in range(6)), "k_m"), params=params, divider=1,
                 description="T^(m) = T^T K^(m) i^(m), held over the step")


def friction_block(robot: Robot, *, presliding: str, q0: np.ndarray, stiffness=None, damping_ratio=None,
                   arctan_scale=None, mass_matrix=None) -> Block:
    """Joint friction with pre-sliding (thesis 3.48-3.52, 3.68-3.70, 3.79); one column per model.

    The LuGre damping c1 = 2 zeta sqrt(c0 J_k) (3.79) uses the effective inertia of model k at q0,
    J_k = 1 / (c_k M^N(q0)^-1 c_k^T) [kg·m²] (c_k: row k of the coupling matrix); ``mass_matrix``
    replaces M^N(q0) (elastic joints: the friction sits on the rotor, so their rows are the rotor's).
    """
    friction = robot.friction
    cfg = robot.config.friction.presliding
    n_models = len(friction.model_keys)
    if n_models > BUS_WIDTH:
        raise Rx90Error(f"at most {BUS_WIDTH} friction models are supported, got {n_models}", field="friction")
    stiffness = robot.presliding_stiffness(stiffness)
    C = np.asarray(friction.coupling_matrix, float)
    c1 = robot.lugre_damping(q0, stiffness=stiffness, damping_ratio=damping_ratio, mass_matrix=mass_matrix)
    p = np.zeros((len(_FR_ROWS), BUS_WIDTH))
    p[FR_QD_S, :] = 1.0
    for m, key in enumerate(friction.model_keys):
        model = friction.models[key]
        if isinstance(model, GearFriction):
            p[FR_STRIBECK, m], p[FR_QD_S, m], p[FR_DELTA, m] = model.T_aBL, model.qd_s, model.delta_a
            p[FR_VISC_KIND, m], p[FR_VISC_MAG, m], p[FR_VISC_SHAPE, m] = VISCOUS_POWER, model.c_v, 1.0 - model.delta_v
        elif isinstance(model, BearingFriction):
            p[FR_STRIBECK, m], p[FR_QD_S, m], p[FR_DELTA, m] = model.T_aBL, model.qd_s, model.delta_a
            p[FR_VISC_KIND, m], p[FR_VISC_MAG, m], p[FR_VISC_SHAPE, m] = VISCOUS_LIMITING, model.T_vl, model.qd_l
        elif isinstance(model, ClassicFriction):
            p[FR_LEVEL_POS, m] = model.coulomb
            p[FR_LEVEL_NEG, m] = model.coulomb if model.coulomb_neg is None else -model.coulomb_neg
            if model.has_stribeck:
                p[FR_STRIBECK, m], p[FR_QD_S, m], p[FR_DELTA, m] = model.stribeck, model.qd_s, model.delta
            p[FR_VISC_KIND, m], p[FR_VISC_MAG, m] = VISCOUS_LINEAR, model.viscous
            if model.offset is not None and presliding != "off":  # "off": the frictionless arm
                p[FR_OFFSET, m] = model.offset
        else:  # pragma: no cover - JointFriction validates its models
            raise Rx90Error(f"unsupported friction model {model!r}")
        p[FR_C0, m], p[FR_C1, m] = stiffness[m], c1[m]
        p[FR_ARCTAN_C, m] = cfg.arctan_scale if arctan_scale is None else float(arctan_scale)
        p[FR_ACTIVE, m] = 1.0
    p[FR_MODE, :] = _PRESLIDING_CODE[presliding]
    p[FR_CT : FR_CT + N_JOINTS, :n_models] = C.T
    return Block("friction", KIND_FRICTION, inputs=("qd",), outputs=("friction_torque", "presliding_state"),
                 states=_FZ_ROWS, param_rows=_FR_ROWS, params=p,
                 initial_state=np.zeros((FRICTION_STATE_ROWS, BUS_WIDTH)), divider=0,
                 description=f"friction models {','.join(friction.model_keys)} with {presliding} pre-sliding")


def spring_block(robot: Robot) -> Block:
    """Gravity-compensation spring torque (de_c/dq2) (sigma0 + k_c e_c) on joint 2 (thesis 4.12, 4.14),
    or a gas spring's k_gas_scale x tau_gas(q2) (:mod:`rx90.model.arm.gas_spring`)."""
    p = np.zeros((8, BUS_WIDTH))
    if robot.spring_kind == "gas":
        p[SP_SCALARS, 4:7] = [1.0, SP_KIND_GAS, robot.spring_gas_scale]
        p[SP_GAS, :] = robot.gas_spring_packed
    elif robot.has_spring:
        c = robot.chain
        dh = _dh_constant_part(c.alpha[1], c.a[1])
        p[SP_A, :3] = robot.spring_point_link1
        p[SP_BZ, :3] = robot.spring_point_link2 + np.array([0.0, 0.0, c.d[1]])
        p[SP_R0 : SP_R0 + 3, :3] = dh[:3, :3]
        p[SP_T0, :3] = dh[:3, 3]
        p[SP_SCALARS, :5] = [c.theta_offset[1], robot.spring_reference_length, robot.spring_sigma0,
                             robot.spring_stiffness, 1.0]
    return Block("spring", KIND_SPRING, inputs=("q",), outputs=("spring_torque",),
                 param_rows=("A", "B_plus_d2", "R0_row1", "R0_row2", "R0_row3", "t0",
                             "offset_Lref_sigma0_kc_on_kind_scale", "gas_D_k_q2shortest_area_p0_V0_n"),
                 params=p, divider=0,
                 description=f"{'gas' if robot.spring_kind == 'gas' else 'slider-truss'} spring torque on joint 2")


def _dh_constant_part(alpha: float, a: float) -> np.ndarray:
    """Rx(alpha) Tx(a), the constant part of a modified-DH link transform (4x4)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0, a], [0.0, ca, -sa, 0.0], [0.0, sa, ca, 0.0], [0.0, 0.0, 0.0, 1.0]])


def arm_block(robot: Robot, q0: np.ndarray, qd0: np.ndarray, elastic: np.ndarray | None = None) -> Block:
    """The arm, thesis (4.12)-(4.13): states q, qd; rotor inertia T^T J^(m) T in its parameters.

    ``elastic`` (6 booleans): joints whose rotor sits behind an elastic transmission; their rotor
    inertia moves to the :func:`transmission_block` (rows and columns zero here).
    """
    params = np.zeros((6, BUS_WIDTH))
    rotor = robot.rotor_inertia()
    if elastic is not None:
        rotor[np.asarray(elastic, bool), :] = 0.0
        rotor[:, np.asarray(elastic, bool)] = 0.0
    params[:, :6] = rotor
    state = np.zeros((2, BUS_WIDTH))
    state[0, :6], state[1, :6] = q0, qd0
    return Block("arm", KIND_ARM, inputs=("motor_torque", "friction_torque", "spring_torque", "extra_torque"),
                 outputs=("q", "qd", "qdd"), states=("q", "qd"),
                 param_rows=tuple(f"rotor_inertia_row{j + 1}" for j in range(6)), params=params,
                 initial_state=state, divider=0, description="M^N(q) qdd = T^(m) + T^(x) - c - g - spring - T^(f)")


def elastic_rotor_inertia(robot: Robot, elastic) -> np.ndarray:
    """J_R (6, 6) [kg·m²]: the elastic block of the rotor inertia T^T J^(m) T (thesis 2.5), zero elsewhere.

    n_j² J^(m)_j on an uncoupled elastic joint; on the RX90B's elastic wrist the full 2x2 block
    [[n5² J5 + n56² J6, n56 n6 J6], [n56 n6 J6, n6² J6]]. Closure of the elastic set under the
    gear coupling (:meth:`Robot.elastic_groups`) makes it block-diagonal against the rigid joints.
    """
    e = np.asarray(elastic, bool)
    T = robot.gear_matrix
    rotor = (T[:, :, None] * T[:, None, :] * np.asarray(robot.motor_inertia, float)[:, None, None]).sum(axis=0)
    return np.where(np.outer(e, e), rotor, 0.0)


def transmission_block(robot: Robot, stiffness: np.ndarray, damping: np.ndarray, q_motor0: np.ndarray,
                       qd0: np.ndarray) -> Block:
    """Elastic transmissions, two-mass model with per-transmission stiffness k_j > 0 and damping d_j.

    States theta, omega: the rotor angles and velocities referred to the joint side, theta = T^-1 phi
    [rad, rad/s]. The transmission deflections (joint side) are delta = A (theta - q),
    A = diag(T)^-1 T (:meth:`Robot.transmission_coupling`; the identity on uncoupled joints, on
    the RX90B wrist delta_6 = (phi_6 - n56 q_5) / n6 - q_6, the plant's own tendon), their
    tensions s = K delta + D delta'. On the elastic set E::

        J_R omega' = T^(m)_E - T^(f)_E(omega) - tau_t,     tau_t = A^T s,
        link:  ... = tau_t + T^(x)   (instead of T^(m) - T^(f) on E)

    with J_R the elastic block of T^T J^(m) T (:func:`elastic_rotor_inertia`) and the friction of
    the models on E at the rotor velocities w = C omega. Outputs: q_motor, qd_motor (theta, omega
    on elastic joints, q, qd on rigid ones) for the resolver and the friction;
    transmission_torque tau_t [N·m] (zero on rigid joints). E must be closed under the coupling
    of the gear matrix and the friction models (:func:`check_elasticity`).
    """
    stiffness = np.asarray(stiffness, float)
    damping = np.asarray(damping, float)
    elastic = stiffness > 0.0
    block = np.outer(elastic, elastic)
    p = np.zeros((TR_A + N_JOINTS, BUS_WIDTH))
    p[TR_K, :6] = stiffness
    p[TR_D, :6] = np.where(elastic, damping, 0.0)
    p[TR_ON, :6] = elastic.astype(float)
    p[TR_JR : TR_JR + N_JOINTS, :6] = elastic_rotor_inertia(robot, elastic)
    p[TR_A : TR_A + N_JOINTS, :6] = np.where(block, robot.transmission_coupling(), 0.0)
    state = np.zeros((2, BUS_WIDTH))
    state[0, :6], state[1, :6] = q_motor0, qd0
    return Block("transmission", KIND_TRANSMISSION, inputs=("motor_torque", "q", "qd"),
                 outputs=("q_motor", "qd_motor", "transmission_torque"), states=("theta", "omega"),
                 param_rows=("stiffness", "damping", "elastic", *(f"rotor_inertia_row{j + 1}" for j in range(N_JOINTS)),
                             *(f"deflection_row{j + 1}" for j in range(N_JOINTS))),
                 params=p, initial_state=state, divider=0,
                 description="two-mass elastic transmissions: rotor (motor torque, friction) - spring - link")


def check_elasticity(robot: Robot, stiffness, damping) -> tuple[np.ndarray, np.ndarray]:
    """Validate per-transmission stiffness [N·m/rad] (0: rigid) and damping [N·m·s/rad].

    Coupled joints (gear matrix, shared friction models: the RX90B's 5 and 6) are elastic
    together, so that a friction model never mixes a rotor and a link (:meth:`Robot.elastic_groups`).
    """
    stiffness = np.broadcast_to(np.asarray(stiffness, float), (N_JOINTS,)).copy()
    damping = np.zeros(N_JOINTS) if damping is None else np.broadcast_to(np.asarray(damping, float), (N_JOINTS,)).copy()
    if not (np.all(np.isfinite(stiffness)) and np.all(stiffness >= 0) and np.all(np.isfinite(damping))
            and np.all(damping >= 0)):
        raise Rx90Error(f"joint stiffness and damping must be finite and >= 0, got {stiffness}, {damping}",
                        field="joint_stiffness")
    robot.elastic_groups(stiffness)
    return stiffness, damping


#: Largest omega h of a transmission's rotor-spring-link mode for the integrator: the ROS2 step
#: with the transmissions' explicit position update stays stable to about 0.65 (the 500 mm/s
#: line trips at 0.74 on the RX90B); 0.5 keeps a margin.
MAX_TRANSMISSION_OMEGA_H = 0.5


def _transmission_omega(robot: Robot, stiffness: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Highest rotor-spring-link mode of each elastic joint's group [rad/s] (0: rigid).

    The rotors J_R against the links on the springs S = A^T K A: J_R theta'' = -S (theta - q),
    M q'' = S (theta - q), so the deflection x = theta - q rings at the eigenvalues omega² of
    (J_R^-1 + M^-1) S. An uncoupled joint: omega = sqrt(k (1/J_rotor + 1/M_jj(q))), its link
    alone (the other joints locked). A coupled group (the RX90B wrist: 2x2) takes for each of its
    joints the highest mode with the links of the free arm, M^-1 = (M_arm(q)^-1)_EE (M_arm =
    M^N - J_R): by eigenvalue interlacing an upper bound of the modes with the other joints held
    (4-10 % above the locked links' for the wrist).
    """
    stiffness = np.asarray(stiffness, float)
    rotor = np.diag(robot.gear_matrix) ** 2 * np.asarray(robot.motor_inertia, float)
    massless = np.flatnonzero((stiffness > 0) & ~(rotor > 0))
    if massless.size:  # a two-mass transmission needs a rotor (an identification can put Jm on its bound 0)
        raise Rx90Error(f"joint(s) {(massless + 1).tolist()} cannot be elastic: the model's rotor inertia Jm there is "
                        f"{np.asarray(robot.motor_inertia, float)[massless].tolist()} kg·m² (a spring between the link and "
                        "no rotor); identify put it on its bound 0 if these are identified parameters: check the "
                        "identification (its consistency summary) or treat the joint as rigid", field="motor_inertia")
    M = robot.mass_matrix(np.asarray(q, float))
    elastic = stiffness > 0
    omega = np.zeros(stiffness.shape)
    omega[elastic] = np.sqrt(stiffness[elastic] * (1.0 / rotor[elastic] + 1.0 / np.diag(M - robot.rotor_inertia())[elastic]))
    groups = [g for g in robot.elastic_groups(stiffness) if g.size > 1]
    if groups:
        J_R = elastic_rotor_inertia(robot, stiffness > 0)
        free_links = np.linalg.inv(M - J_R)
        S = robot.transmission_stiffness(stiffness)
        for g in groups:
            ix = np.ix_(g, g)
            w2 = np.linalg.eigvals((np.linalg.inv(J_R[ix]) + free_links[ix]) @ S[ix]).real
            omega[g] = math.sqrt(max(float(w2.max()), 0.0))
    return omega


def transmission_substeps(robot: Robot, stiffness, q) -> int:
    """The fewest integrator substeps per 4 kHz tick that keep omega h <= MAX_TRANSMISSION_OMEGA_H at pose q."""
    h = ControllerSettings.from_config(robot.config).velocity_period
    return max(int(math.ceil(float(_transmission_omega(robot, stiffness, q).max()) * h / MAX_TRANSMISSION_OMEGA_H)), 1)


def _check_transmission_step(robot: Robot, stiffness: np.ndarray, q: np.ndarray, h: float, substeps: int) -> None:
    """Refuse elastic joints too stiff for the step h (see :data:`MAX_TRANSMISSION_OMEGA_H`)."""
    elastic = np.flatnonzero(stiffness > 0)
    omega = _transmission_omega(robot, stiffness, q)[elastic]
    worst = int(np.argmax(omega * h))
    if omega[worst] * h > MAX_TRANSMISSION_OMEGA_H:
        need = int(math.ceil(omega[worst] * h * substeps / MAX_TRANSMISSION_OMEGA_H))
        raise Rx90Error(f"joint {elastic[worst] + 1}'s transmission is too stiff for the integrator step: its rotor-spring "
                        f"mode at {omega[worst] / (2 * math.pi):.0f} Hz gives omega h = {omega[worst] * h:.2f} > "
                        f"{MAX_TRANSMISSION_OMEGA_H}; use substeps >= {need}, or treat the joint as rigid",
                        field="joint_stiffness")


def extra_torque_block() -> Block:
    """Source of the extra joint torques T^(x) [N·m] set by the hook at each integrator stage."""
    return Block("extra_torque", KIND_EXTRA_TORQUE, inputs=(), outputs=("extra_torque",), divider=0,
                 description="hook for hidden effects (virtual robot)")
