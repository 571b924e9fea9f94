"""Closed-loop simulation of the robot: controller, drives, friction, spring and arm (thesis 2.2, 5.2).

The closed-loop model of thesis figs 2.3 and 5.1 is a set of blocks with named signals (the
controller's in :mod:`rx90.model.controller`, the plant's here) wired in one place,
:func:`build_closed_loop`, and run by :func:`simulate` with a fixed-step integrator locked to the
4 kHz velocity loop.

Plant (thesis 2.4, 3.8, 4.12-4.13), joint side, SI units::

    M^N(q) qdd + c(q, qd) + g(q) + (de_c/dq)^T sigma(q) + T^(f) = T^(m) + T^(x),
    M^N = M(q) + T^T J^(m) T,     T^(m) = T^T K^(m) i^(m)      (2.5, 2.6)

with the friction T^(f) = C^T T_model(w, z) of the friction models (RX90B: 1-4, a, b, c on the
model velocities w = C qd, q̇7 = q̇5 + q̇6, thesis 3.49-3.52), each with pre-sliding: LuGre
(3.70, bristle state z per model, c1 from the damping ratio (3.79) and the model's effective
inertia 1 / (c_k M^N(q0)^-1 c_k^T)), arctan (3.69), switching (3.68) or off. T^(x) is the hook
for extra torques (the virtual robot's hidden effects); a hook may also ``bind`` to the wired
loop to read signals (e.g. the motor currents) and to change slowly varying plant parameters
between steps (e.g. a viscosity that follows a thermal state), see :class:`ExtraTorque`.

Optional elastic transmissions (``joint_stiffness``, ``joint_damping``; uncoupled joints, the
virtual robot's joints 2 and 3): a two-mass model per joint, the rotor n_j² J^(m)_j carrying the
motor torque and the joint friction, a spring-damper to the link (:func:`transmission_block`);
the resolver and the friction see the rotor. Integrated by the same ROS2 stages, the rotor's W
including the friction slope and the transmission's own d + h k.

Integration scheme (one step h = 250 µs per velocity-loop tick, optionally ``substeps``):

* the current is held over the step (the DSP's zero-order hold), so T^(m) is constant in it;
* arm velocities: ROS2, the two-stage L-stable Rosenbrock-W method (Verwer et al. 1999,
  gamma = 1 + 1/sqrt(2)) with W = M^N(q0) + gamma h C^T diag(dT_model/dw) C. Second order for
  any W; putting the friction's velocity derivative in W makes the stiff parts (the arctan
  transition's 1e6-scale slope, the infinite slope of c_v |w|^(1-delta_v) at w = 0, the LuGre
  damping c1) linearly implicit, so they neither chatter nor limit the step. With that
  derivative zero, ROS2 is Heun's method.
* arm positions: q1 = q0 + h qd0 + h²/2 k1 (the W-method's position stage, second order);
* LuGre states: (3.70a) is, along the model coordinate, a linear relaxation towards the moving
  target z_ss = sign g(w) / c0 with rate c0 / g per radian. It is solved by exponential time
  differencing over the step's own displacement Delta = C (q1 - q0) (the stage point uses
  h C qd0), with the target linear between its values at the two stage velocities
  (:func:`_lugre_relax`): exact for constant g, stable for any stiffness c0 |w| h / g (about
  10 at 0.2 rad/s on joint 1, 1e6 at 4 rad/s, where the Stribeck level g has decayed), and — unlike an exponential step towards a frozen target — it keeps
  the bristle rate dz/dt = w - c0 |w| z / g, which the damping c1 multiplies, at its true small
  value in sliding; a frozen target leaves an O(h) error there that made the scheme first order.
  The pre-sliding deflection follows the arm's own displacement, so c0 z is a consistent spring.
* Pinocchio calls per step: crba (M at q0) and rnea(q0, qd0, 0) (= c + g, cheaper than
  nonLinearEffects) for stage 1, one rnea at the stage point for stage 2: u = T - rnea(q*, qd*, k1) - T^T J^(m) T k1 is the
  exact residual M^N(q*) (f* - k1), and W k2 = u - M^N(q0) k1 replaces M^N(q*) by M^N(q0) in
  that O(h) residual only, which keeps second order. The 6x6 Cholesky factorisations (M^N for
  the recorded acceleration, W for the stages) and all controller, friction and spring
  arithmetic run in numba kernels (``cache=True``).
* ``scheme="rk4"``: classical Runge-Kutta for the smooth (frictionless) arm, four crba + rnea
  per step; a reference for the energy check.

Why not pin.aba with ``model.armature``: the armature is diagonal, but T^T J^(m) T has the
off-diagonal 5-6 term n56 n6 J_m6 (0.031 kg·m², the size of joint 6's own inertia), so ABA
would need a Woodbury correction with two more columns of the inverse mass matrix per solve;
crba plus a 6x6 Cholesky (0.1 µs in numba) is exact and cheaper.

Public API
----------
``build_closed_loop(robot, *, settings, presliding, controlled, ...) -> ClosedLoop``;
``simulate(*, robot, q_ref, t_ref, ..., joint_stiffness=None, joint_damping=None) ->
SimulationResult``; ``SimulationResult``; ``ExtraTorque`` (protocol of the extra-torque hook);
``TimeSeriesTorque`` (a time-indexed extra torque, e.g. appended model effects along the reference);
``FrictionChange`` (a bind-only change of the friction block's magnitudes, e.g. appended friction effects);
``transmission_block``, ``check_elasticity``; ``PRESLIDING_MODELS``; the friction block's
parameter rows ``FR_*`` (what a binding hook may change).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numba
import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from rx90.errors import Rx90Error
from rx90.model import controller as ctl
from rx90.model.controller import BUS_WIDTH, N_JOINTS, Block, ControllerSettings
from rx90.model.friction import BearingFriction, ClassicFriction, GearFriction
from rx90.model.robot import Robot

PRESLIDING_MODELS = ("lugre", "arctan", "switching", "off")
_PRESLIDING_CODE = {"off": 0.0, "lugre": 1.0, "arctan": 2.0, "switching": 3.0}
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
_FR_ROWS = (
    "level_pos", "level_neg", "stribeck", "qd_s", "delta", "viscous_kind", "viscous_magnitude", "viscous_shape",
    "c0", "c1", "arctan_c", "active", "mode", *(f"coupling_joint{j + 1}" for j in range(N_JOINTS)),
)
VISCOUS_POWER, VISCOUS_LIMITING, VISCOUS_LINEAR = 0.0, 1.0, 2.0
#: Floors: asperity level [N·m] (keeps c0|w|/g finite), velocity for the viscous slope [rad/s].
G_FLOOR = 1e-9
W_FLOOR = 1e-9

# spring block parameter rows
SP_A, SP_BZ, SP_R0, SP_T0, SP_SCALARS = 0, 1, 2, 5, 6  # R0 rows 2..4; scalars: offset, L_ref, sigma0, k_c, on
# drive block parameter rows: 0..5 gear matrix T, 6 motor constants
DR_K = 6
# transmission block parameter rows (elastic joints, two-mass): stiffness, damping, on, rotor inertia
TR_K, TR_D, TR_ON, TR_JR = 0, 1, 2, 3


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
        else:  # pragma: no cover - JointFriction validates its models
            raise Rx90Error(f"unsupported friction model {model!r}")
        p[FR_C0, m], p[FR_C1, m] = stiffness[m], c1[m]
        p[FR_ARCTAN_C, m] = cfg.arctan_scale if arctan_scale is None else float(arctan_scale)
        p[FR_ACTIVE, m] = 1.0
    p[FR_MODE, :] = _PRESLIDING_CODE[presliding]
    p[FR_CT : FR_CT + N_JOINTS, :n_models] = C.T
    return Block("friction", KIND_FRICTION, inputs=("qd",), outputs=("friction_torque", "presliding_state"),
                 states=("z",), param_rows=_FR_ROWS, params=p, initial_state=np.zeros((1, BUS_WIDTH)), divider=0,
                 description=f"friction models {','.join(friction.model_keys)} with {presliding} pre-sliding")


def spring_block(robot: Robot) -> Block:
    """Gravity-compensation spring torque (de_c/dq2) (sigma0 + k_c e_c) on joint 2 (thesis 4.12, 4.14)."""
    p = np.zeros((7, BUS_WIDTH))
    if robot.has_spring:
        c = robot.chain
        dh = _dh_constant_part(c.alpha[1], c.a[1])
        p[SP_A, :3] = robot.spring_point_link1
        p[SP_BZ, :3] = robot.spring_point_link2 + np.array([0.0, 0.0, c.d[1]])
        p[SP_R0 : SP_R0 + 3, :3] = dh[:3, :3]
        p[SP_T0, :3] = dh[:3, 3]
        p[SP_SCALARS, :5] = [c.theta_offset[1], robot.spring_reference_length, robot.spring_sigma0,
                             robot.spring_stiffness, 1.0]
    return Block("spring", KIND_SPRING, inputs=("q",), outputs=("spring_torque",),
                 param_rows=("A", "B_plus_d2", "R0_row1", "R0_row2", "R0_row3", "t0", "offset_Lref_sigma0_kc_on"),
                 params=p, divider=0, description="slider-truss spring torque on joint 2")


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


def transmission_block(robot: Robot, stiffness: np.ndarray, damping: np.ndarray, q_motor0: np.ndarray,
                       qd0: np.ndarray) -> Block:
    """Elastic transmissions, two-mass model per joint j with stiffness k_j > 0 (joint side).

    States theta_j, omega_j: the motor angle and velocity referred to the joint side, phi_j / n_j
    [rad, rad/s]. The rotor J_r,j = n_j² J^(m)_j [kg·m²] carries the motor torque and the joint's
    friction; the link sees the transmission torque::

        J_r omega' = T^(m)_j - T^(f)_j(omega) - tau_t,     tau_t = k (theta - q_j) + d (omega - qd_j),
        link j:  ... = tau_t + T^(x)_j   (instead of T^(m)_j - T^(f)_j)

    Outputs: q_motor, qd_motor (theta, omega on elastic joints, q, qd on rigid ones) for the
    resolver and the friction; transmission_torque [N·m] (zero on rigid joints). Elastic joints
    must be uncoupled in the gear matrix and in the friction models (RX90B: joints 2, 3).
    """
    stiffness = np.asarray(stiffness, float)
    damping = np.asarray(damping, float)
    elastic = stiffness > 0.0
    T = robot.gear_matrix
    p = np.zeros((4, BUS_WIDTH))
    p[TR_K, :6] = stiffness
    p[TR_D, :6] = np.where(elastic, damping, 0.0)
    p[TR_ON, :6] = elastic.astype(float)
    p[TR_JR, :6] = np.where(elastic, np.diag(T) ** 2 * robot.motor_inertia, 0.0)
    state = np.zeros((2, BUS_WIDTH))
    state[0, :6], state[1, :6] = q_motor0, qd0
    return Block("transmission", KIND_TRANSMISSION, inputs=("motor_torque", "q", "qd"),
                 outputs=("q_motor", "qd_motor", "transmission_torque"), states=("theta", "omega"),
                 param_rows=("stiffness", "damping", "elastic", "rotor_inertia"), params=p, initial_state=state,
                 divider=0, description="two-mass elastic transmissions: rotor (motor torque, friction) - spring - link")


def check_elasticity(robot: Robot, stiffness, damping) -> tuple[np.ndarray, np.ndarray]:
    """Validate per-joint transmission stiffness [N·m/rad] (0: rigid) and damping [N·m·s/rad]."""
    stiffness = np.broadcast_to(np.asarray(stiffness, float), (N_JOINTS,)).copy()
    damping = np.zeros(N_JOINTS) if damping is None else np.broadcast_to(np.asarray(damping, float), (N_JOINTS,)).copy()
    if not (np.all(np.isfinite(stiffness)) and np.all(stiffness >= 0) and np.all(np.isfinite(damping))
            and np.all(damping >= 0)):
        raise Rx90Error(f"joint stiffness and damping must be finite and >= 0, got {stiffness}, {damping}",
                        field="joint_stiffness")
    T = robot.gear_matrix
    C = np.asarray(robot.friction.coupling_matrix, float)
    for j in np.flatnonzero(stiffness > 0):
        off_diagonal = np.abs(np.delete(T[j], j)).max() + np.abs(np.delete(T[:, j], j)).max()
        models = np.flatnonzero(C[:, j] != 0.0)
        shared = any(np.count_nonzero(C[m]) > 1 for m in models)
        if off_diagonal > 0 or shared:
            raise Rx90Error(f"joint {j + 1} is coupled to other joints (gear matrix or friction models); "
                            "only uncoupled joints may be elastic", field="joint_stiffness")
    return stiffness, damping


#: Largest omega h of a transmission's rotor-spring-link mode for the integrator: the ROS2 step
#: with the transmissions' explicit position update stays stable to about 0.65 (the 500 mm/s
#: line trips at 0.74 on the RX90B); 0.5 keeps a margin.
MAX_TRANSMISSION_OMEGA_H = 0.5


def _transmission_omega(robot: Robot, stiffness: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotor-spring-link mode of each elastic joint, omega = sqrt(k (1/J_rotor + 1/M_jj(q))) [rad/s] (0: rigid)."""
    stiffness = np.asarray(stiffness, float)
    rotor = np.diag(robot.gear_matrix) ** 2 * np.asarray(robot.motor_inertia, float)
    M = np.diag(robot.mass_matrix(np.asarray(q, float)) - robot.rotor_inertia())
    return np.sqrt(np.maximum(stiffness, 0.0) * (1.0 / rotor + 1.0 / M))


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


@runtime_checkable
class ExtraTorque(Protocol):
    """An extra-torque block: joint torques [N·m] added to the arm, T^(x)(t, q, qd).

    ``torque(t, q, qd)`` is evaluated at both integrator stages (it must not change state);
    blocks with their own state (e.g. a thermal state) may define ``advance(t, h, q, qd)``,
    called once after each step with the new state. A plain callable ``f(t, q, qd)`` works too.

    Optional ``bind(loop, bus)`` is called once before the first step with the wired
    :class:`ClosedLoop` and the signal bus (rows: ``loop.row("block.output")``): a block may read
    signals there in ``advance`` (e.g. ``amplifier.current`` for a load-dependent friction) and
    change slowly varying plant parameters in ``loop.params`` between steps (e.g. the friction
    block's rows ``FR_VISC_MAG``, ``FR_STRIBECK``, ``FR_LEVEL_POS``/``FR_LEVEL_NEG``). A block
    without ``torque`` (``torque = None``) only binds and advances; one with neither
    ``torque`` nor ``advance`` keeps the fast loop.
    """

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray: ...


class TimeSeriesTorque:
    """A time-indexed extra torque T^(x)(t) [N·m] (N, 6): the hook for a known disturbance.

    ``values`` (n, 6) [N·m] at the uniform times ``t0 + dt * arange(n)`` [s]; linear in between,
    held at the first/last value outside. ``friction``: a :class:`FrictionChange` applied with it
    when the loop is wired (``bind``), for effects split between the friction block and a table.
    It ignores the arm state (``torque(t, q, qd)`` depends on t only), so the nonlinear arm and the LTV arm (:class:`rx90.model.ltv.LTVArm`, which
    reads ``t0``, ``dt``, ``values`` in its numba loop) see exactly the same disturbance.
    """

    def __init__(self, t0: float, dt: float, values, friction: "FrictionChange | None" = None):
        values = np.ascontiguousarray(np.asarray(values, float))
        if values.ndim != 2 or values.shape[1] != N_JOINTS or values.shape[0] < 1 or not np.all(np.isfinite(values)):
            raise Rx90Error(f"a time-series torque needs finite values of shape (n, 6), got {values.shape}",
                            field="extra_torque")
        if not (dt > 0 and math.isfinite(t0)):
            raise Rx90Error(f"a time-series torque needs a finite start and a step > 0 s, got {t0}, {dt}",
                            field="extra_torque")
        self.t0, self.dt, self.values = float(t0), float(dt), values
        self.friction = friction

    def bind(self, loop: "ClosedLoop", bus: np.ndarray) -> None:
        """Apply the accompanying :class:`FrictionChange` (if any) to the wired loop."""
        if self.friction is not None:
            self.friction.bind(loop, bus)

    @property
    def t(self) -> np.ndarray:
        return self.t0 + self.dt * np.arange(self.values.shape[0])

    def sample(self, t) -> np.ndarray:
        """The torque at times t (m,) -> (m, 6) [N·m]."""
        return np.stack([np.interp(np.asarray(t, float), self.t, self.values[:, j]) for j in range(N_JOINTS)], axis=-1)

    def torque(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return time_series_value(self.t0, self.dt, self.values, t)


class SumTorque:
    """Several extra-torque blocks acting together: torques add; each binds and advances.

    E.g. a known test force (:class:`TimeSeriesTorque`) on a plant whose hidden effects are
    another extra-torque block. Parts may be None (left out).
    """

    def __init__(self, *parts):
        self.parts = [p for p in parts if p is not None]
        with_torque = [p for p in self.parts if getattr(p, "torque", None) is not None]
        self.torque = None if not with_torque else (lambda t, q, qd: sum(p.torque(t, q, qd) for p in with_torque))
        advancing = [p.advance for p in self.parts if getattr(p, "advance", None) is not None]
        if advancing:
            self.advance = lambda t, h, q, qd: [a(t, h, q, qd) for a in advancing] and None

    def bind(self, loop: "ClosedLoop", bus: np.ndarray) -> None:
        for p in self.parts:
            if getattr(p, "bind", None) is not None:
                p.bind(loop, bus)


class FrictionChange:
    """A change of the friction block's magnitudes, made once when the loop is wired (bind-only hook).

    Per friction model m (the friction block's columns, the robot's model order), on top of the
    model's own rows, thesis (3.72) with the pre-sliding of (3.68)-(3.70) unchanged::

        level_pos[m], level_neg[m]  [N·m]  added to the asperity level g of model m for w >= 0 / w < 0
                                           (rows FR_LEVEL_POS / FR_LEVEL_NEG): a Coulomb level (3.1)
        stribeck[m]                 [N·m]  added to the Stribeck magnitude (FR_STRIBECK: T_aBL, 3.48)
        viscous_relative[m]         [-]    viscous magnitude (FR_VISC_MAG: c_v, T_vl or the linear
                                           coefficient) times 1 + viscous_relative[m]

    The changed friction acts on the *simulated* motion, inside the integrator's implicit friction
    step, with the bristle state of the LuGre model: a raised level breaks away and sticks where
    the lagging joint does (the way the virtual robot's hidden friction effects act). It has no
    ``torque`` and no ``advance``, so the loop keeps its fast path, and the LTV arm (thesis 5.3,
    which keeps friction as this nonlinear block) takes it as it is. Levels must stay >= 0 and the
    viscous factor > 0 (checked at bind: the block floors g at ``G_FLOOR``, a negative level would
    silently not act). ``a + b`` adds two changes.
    """

    torque = None
    advance = None

    def __init__(self, n_models: int, *, level_pos=None, level_neg=None, stribeck=None, viscous_relative=None):
        self.n_models = int(n_models)
        if not 0 < self.n_models <= BUS_WIDTH:
            raise Rx90Error(f"a friction change needs 1..{BUS_WIDTH} friction models, got {n_models}", field="friction")

        def row(x, name):
            out = np.zeros(self.n_models) if x is None else np.array(x, float).reshape(-1)
            if out.shape != (self.n_models,) or not np.all(np.isfinite(out)):
                raise Rx90Error(f"{name}: expected {self.n_models} finite values, got {x!r}", field=name)
            return out

        self.level_pos = row(level_pos, "level_pos")
        self.level_neg = row(level_neg, "level_neg")
        self.stribeck = row(stribeck, "stribeck")
        self.viscous_relative = row(viscous_relative, "viscous_relative")

    def __add__(self, other: "FrictionChange | None") -> "FrictionChange":
        if other is None:
            return self
        if other.n_models != self.n_models:
            raise Rx90Error("friction changes of different friction models cannot be added", field="friction")
        return FrictionChange(self.n_models, level_pos=self.level_pos + other.level_pos,
                              level_neg=self.level_neg + other.level_neg, stribeck=self.stribeck + other.stribeck,
                              viscous_relative=self.viscous_relative + other.viscous_relative)

    __radd__ = __add__

    def bind(self, loop: "ClosedLoop", bus: np.ndarray) -> None:
        """Change the friction block's rows of ``loop`` (called once before the first step)."""
        p = loop.params[loop.block_index("friction")]
        n = self.n_models
        if n != int(np.count_nonzero(p[FR_ACTIVE])):
            raise Rx90Error(f"the friction change is for {n} friction models, the loop has "
                            f"{int(np.count_nonzero(p[FR_ACTIVE]))}", field="friction")
        level_pos = p[FR_LEVEL_POS, :n] + self.level_pos
        level_neg = p[FR_LEVEL_NEG, :n] + self.level_neg
        stribeck = p[FR_STRIBECK, :n] + self.stribeck
        factor = 1.0 + self.viscous_relative
        if np.any(np.minimum(level_pos, level_neg) + np.minimum(stribeck, 0.0) < 0.0) or np.any(factor <= 0.0):
            raise Rx90Error("the friction change makes an asperity level negative or a viscous magnitude <= 0",
                            field="friction")
        p[FR_LEVEL_POS, :n], p[FR_LEVEL_NEG, :n], p[FR_STRIBECK, :n] = level_pos, level_neg, stribeck
        p[FR_VISC_MAG, :n] *= factor


@numba.njit(cache=True)
def time_series_value(t0, dt, values, t):
    """Linear interpolation of a uniform (n, 6) table at time t, held outside (:class:`TimeSeriesTorque`)."""
    out = np.empty(N_JOINTS)
    n = values.shape[0]
    x = (t - t0) / dt
    if n == 1 or x <= 0.0:
        for j in range(N_JOINTS):
            out[j] = values[0, j]
        return out
    if x >= n - 1:
        for j in range(N_JOINTS):
            out[j] = values[n - 1, j]
        return out
    i = int(math.floor(x))
    w = x - i
    for j in range(N_JOINTS):
        out[j] = (1.0 - w) * values[i, j] + w * values[i + 1, j]
    return out


# --------------------------------------------------------------------------------------------
# the wired model


@dataclasses.dataclass(eq=False)
class ClosedLoop:
    """Blocks, their connections and the numeric tables the kernels run on.

    ``signals`` maps "block.output" to its row of the signal bus (row 0 is the constant "zero");
    ``ports[b]`` lists the bus rows of block b's inputs then outputs; ``params``/``states`` are
    (n_blocks, rows, BUS_WIDTH); ``tick_order`` the discrete blocks in causal order;
    ``schedule`` (3, n_blocks) packs block kinds, dividers and the tick order for the kernels.
    """

    robot: Robot
    blocks: list[Block]
    connections: list[tuple[str, str]]
    signals: dict[str, int]
    ports: np.ndarray
    params: np.ndarray
    states: np.ndarray
    schedule: np.ndarray
    tick_order: np.ndarray
    settings: ControllerSettings | None
    presliding: str
    controlled: bool

    def block_index(self, name: str) -> int:
        for b, block in enumerate(self.blocks):
            if block.name == name:
                return b
        raise Rx90Error(f"no block {name!r}; blocks: {[blk.name for blk in self.blocks]}")

    def row(self, signal: str) -> int:
        """Bus row of ``"block.output"``."""
        if signal not in self.signals:
            raise Rx90Error(f"no signal {signal!r}; signals: {sorted(self.signals)}")
        return self.signals[signal]

    def state(self, block: str) -> np.ndarray:
        """The state array of a block (view, rows = its declared states)."""
        b = self.block_index(block)
        return self.states[b, : len(self.blocks[b].states)]


def build_closed_loop(
    robot: Robot,
    *,
    settings: ControllerSettings | None = None,
    presliding: str = "lugre",
    controlled: bool = True,
    q0: np.ndarray | None = None,
    qd0: np.ndarray | None = None,
    lugre_stiffness=None,
    lugre_damping_ratio: float | None = None,
    arctan_scale: float | None = None,
    joint_stiffness=None,
    joint_damping=None,
    q_motor0: np.ndarray | None = None,
) -> ClosedLoop:
    """Wire the closed-loop robot model of thesis figs 2.3, 2.4, 2.5 and 5.1 (one place).

    ::

        controller, per motor (thesis figs 2.4, 2.5)

        phi^(r), phid^(r) ─► micro_interpolator ─┬─ phi_i ───────►(+)── eps ──► position_loop ───┐
        250 Hz set-points    cubic, 2 kHz        │               - ▲          PI kp + ki/s       │
                                                 │                phi_meas     + phid_i          │
                                                 ├─ phid_i ──────────────────────────────────────┤
                                                 │                                               ▼ velocity_command
                                                 └─ phid_i, phidd_i ─► feedforward ─── (afv) ──►(+)─► G_in ─►(+)─► kv ─► G_out ─┐
                                                                       k_vf, k_af, G_ff                     - ▲                 │
                                                                            │                 phid_meas ─► G_fb                 │
                                                                            │ (afc) current_aff, current_vff                    │
                                                                            ▼                                                   │
        current_noise (seeded) ───────────────────────────────────────► amplifier ◄──── current_velocity_loop ──────────────────┘
                                                   sum, clip +-i_max, DAC   │ current i^(m)
        plant (thesis 2.4-2.6, 3.8, 4.12)                                   ▼
        drive_torque: T^(m) = T^T K^(m) i^(m) ──┬─► arm: M^N(q) qdd = T^(m) + T^(x) - c - g - spring - T^(f) ──► q, qd ─┐
        extra_torque: T^(x) (hook) ─────────────┘   spring(q) and friction(qd, z): LuGre | arctan | switching | off     │
        resolver (quantise phi) ◄── phi, phid ◄── drive_sense: phi = T q, phid = T qd ◄─────────────────────────────────┘
          phi_meas ─► position_loop,   phid_meas ─► G_fb,   position_error ─► following_error (e-stop: joint, t)

    Every block declares its inputs and outputs (:class:`rx90.model.controller.Block`); the
    connection table below is the whole wiring: the acceleration feed-forward reaches either
    the amplifier (afc) or the velocity-loop input (afv), or nothing (off); without the
    controller (``controlled=False``) the arm's motor torque is the constant zero signal.
    ``q0``, ``qd0``: initial arm state [rad, rad/s] (default zeros).

    ``joint_stiffness`` (6 values, 0 = rigid) [N·m/rad] and ``joint_damping`` [N·m·s/rad] make
    joints elastic (two-mass, :func:`transmission_block`, initial motor angles ``q_motor0``)::

        drive_torque ─► transmission: rotor J_r (T^(m), friction) ─ k, d ─► arm link (tau_t)
        transmission.q_motor, qd_motor ─► drive_sense (resolver) and friction
    """
    if presliding not in PRESLIDING_MODELS:
        raise Rx90Error(f"presliding must be one of {PRESLIDING_MODELS}, got {presliding!r}", field="presliding")
    if controlled and settings is None:
        settings = ControllerSettings.from_config(robot.config)
    q0 = np.zeros(N_JOINTS) if q0 is None else np.asarray(q0, float)
    qd0 = np.zeros(N_JOINTS) if qd0 is None else np.asarray(qd0, float)
    elastic = None
    friction_inertia = None
    if joint_stiffness is not None:
        joint_stiffness, joint_damping = check_elasticity(robot, joint_stiffness, joint_damping)
        if np.any(joint_stiffness > 0):
            elastic = joint_stiffness > 0
            if not controlled:
                raise Rx90Error("elastic joints need the controlled robot", field="joint_stiffness")
            friction_inertia = robot.mass_matrix(q0)
            rotor = np.diag(robot.gear_matrix) ** 2 * robot.motor_inertia
            friction_inertia[elastic, :] = 0.0
            friction_inertia[:, elastic] = 0.0
            friction_inertia[elastic, elastic] = rotor[elastic]
    blocks = [
        arm_block(robot, q0, qd0, elastic),
        friction_block(robot, presliding=presliding, q0=q0, stiffness=lugre_stiffness,
                       damping_ratio=lugre_damping_ratio, arctan_scale=arctan_scale, mass_matrix=friction_inertia),
        spring_block(robot),
        extra_torque_block(),
    ]
    side = "arm"  # where the resolver and the friction see the joint motion
    if elastic is not None:
        q_motor0 = q0 if q_motor0 is None else np.asarray(q_motor0, float)
        blocks.append(transmission_block(robot, joint_stiffness, joint_damping, q_motor0, qd0))
        side = "transmission"
    connections = [
        (f"{side}.{'qd_motor' if elastic is not None else 'qd'}", "friction.qd"),
        ("arm.q", "spring.q"),
        ("friction.friction_torque", "arm.friction_torque"),
        ("spring.spring_torque", "arm.spring_torque"),
        ("extra_torque.extra_torque", "arm.extra_torque"),
    ]
    if elastic is not None:
        connections += [("drive_torque.motor_torque", "transmission.motor_torque"), ("arm.q", "transmission.q"),
                        ("arm.qd", "transmission.qd")]
    if controlled:
        mode = settings.acceleration_feedforward
        blocks += [
            drive_sense_block(robot),
            ctl.resolver_block(settings),
            ctl.micro_interpolator_block(settings),
            ctl.position_loop_block(settings),
            ctl.following_error_block(settings, robot.gear_matrix),
            ctl.feedforward_block(settings),
            ctl.velocity_loop_block(settings),
            ctl.noise_block(),
            ctl.amplifier_block(settings),
            drive_torque_block(robot),
        ]
        connections += [
            ("transmission.q_motor" if elastic is not None else "arm.q", "drive_sense.q"),
            ("transmission.qd_motor" if elastic is not None else "arm.qd", "drive_sense.qd"),
            ("drive_sense.phi", "resolver.phi"),
            ("drive_sense.phid", "resolver.phid"),
            ("micro_interpolator.phi_i", "position_loop.phi_ref"),
            ("micro_interpolator.phid_i", "position_loop.phid_ref"),
            ("resolver.phi_meas", "position_loop.phi_meas"),
            ("position_loop.position_error", "following_error.position_error"),
            ("micro_interpolator.phid_i", "feedforward.phid_ref"),
            ("micro_interpolator.phidd_i", "feedforward.phidd_ref"),
            ("position_loop.velocity_command", "velocity_loop.velocity_command"),
            ("feedforward.velocity_aff" if mode == "afv" else "zero", "velocity_loop.velocity_aff"),
            ("resolver.phid_meas", "velocity_loop.phid_meas"),
            ("velocity_loop.current_velocity_loop", "amplifier.current_velocity_loop"),
            ("feedforward.current_vff", "amplifier.current_vff"),
            ("feedforward.current_aff" if mode == "afc" else "zero", "amplifier.current_aff"),
            ("current_noise.current_noise", "amplifier.current_noise"),
            ("amplifier.current", "drive_torque.current"),
            ("drive_torque.motor_torque", "arm.motor_torque"),
        ]
    else:
        connections.append(("zero", "arm.motor_torque"))
    return _wire(robot, blocks, connections, settings if controlled else None, presliding, controlled)


def _wire(robot, blocks, connections, settings, presliding, controlled) -> ClosedLoop:
    """Assign bus rows to outputs, resolve every input to exactly one source, order the ticks."""
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise Rx90Error(f"duplicate block names in {names}")
    signals = {"zero": 0}
    for block in blocks:
        for output in block.outputs:
            signals[f"{block.name}.{output}"] = len(signals)
    by_name = {b.name: b for b in blocks}
    source_of: dict[str, str] = {}
    for source, destination in connections:
        if source not in signals:
            raise Rx90Error(f"connection from unknown signal {source!r}")
        block_name, _, port = destination.partition(".")
        if block_name not in by_name or port not in by_name[block_name].inputs:
            raise Rx90Error(f"connection to unknown input {destination!r}")
        if destination in source_of:
            raise Rx90Error(f"input {destination!r} connected twice")
        source_of[destination] = source
    max_ports = max(len(b.inputs) + len(b.outputs) for b in blocks)
    ports = np.zeros((len(blocks), max_ports), np.int64)
    for i, block in enumerate(blocks):
        for k, port in enumerate(block.inputs):
            key = f"{block.name}.{port}"
            if key not in source_of:
                raise Rx90Error(f"input {key!r} is not connected")
            ports[i, k] = signals[source_of[key]]
        for k, port in enumerate(block.outputs):
            ports[i, len(block.inputs) + k] = signals[f"{block.name}.{port}"]
    max_prow = max(1, max(b.params.shape[0] for b in blocks))
    max_xrow = max(1, max(b.initial_state.shape[0] for b in blocks))
    params = np.zeros((len(blocks), max_prow, BUS_WIDTH))
    states = np.zeros((len(blocks), max_xrow, BUS_WIDTH))
    for i, block in enumerate(blocks):
        params[i, : block.params.shape[0]] = block.params
        states[i, : block.initial_state.shape[0]] = block.initial_state
    # causal order of the discrete blocks: a block runs after the discrete blocks feeding it
    discrete = [i for i, b in enumerate(blocks) if b.divider > 0]
    producer = {f"{blocks[i].name}.{o}": i for i in discrete for o in blocks[i].outputs}
    depends = {i: {producer[source_of[f"{blocks[i].name}.{p}"]] for p in blocks[i].inputs
                   if source_of[f"{blocks[i].name}.{p}"] in producer} for i in discrete}
    order: list[int] = []
    while len(order) < len(discrete):
        ready = [i for i in discrete if i not in order and depends[i] <= set(order)]
        if not ready:
            raise Rx90Error("algebraic loop among the discrete blocks: " + ", ".join(blocks[i].name for i in discrete if i not in order))
        order.append(ready[0])
    schedule = np.full((3, len(blocks)), -1, np.int64)
    schedule[SCHED_KIND] = [b.kind for b in blocks]
    schedule[SCHED_DIVIDER] = [b.divider for b in blocks]
    schedule[SCHED_ORDER, : len(order)] = order
    return ClosedLoop(robot=robot, blocks=blocks, connections=list(connections), signals=signals, ports=ports,
                      params=params, states=states, schedule=schedule, tick_order=np.array(order, np.int64),
                      settings=settings, presliding=presliding, controlled=controlled)


# --------------------------------------------------------------------------------------------
# numba kernels: drive, friction, spring, arm stages, controller tick


@numba.njit(cache=True)
def _drive_sense_kernel(bus, io, p):
    for i in range(N_JOINTS):
        phi = 0.0
        phid = 0.0
        for j in range(N_JOINTS):
            phi += p[i, j] * bus[io[0], j]
            phid += p[i, j] * bus[io[1], j]
        bus[io[2], i] = phi
        bus[io[3], i] = phid


@numba.njit(cache=True)
def _drive_torque_kernel(bus, io, p):
    for j in range(N_JOINTS):
        torque = 0.0
        for i in range(N_JOINTS):
            torque += p[i, j] * p[DR_K, i] * bus[io[0], i]
        bus[io[1], j] = torque


@numba.njit(cache=True)
def controller_tick(k, schedule, bus, ports, params, states, interpolator_table, noise_table):
    """Run the discrete blocks due at velocity-loop tick k in causal order; return a tripped joint or -1.

    ``schedule`` rows: 0 block kinds, 1 dividers (velocity-loop ticks per run), 2 the causal
    order of the discrete blocks (padded with -1).
    """
    tripped = -1
    for n in range(schedule.shape[1]):
        b = schedule[SCHED_ORDER, n]
        if b < 0:
            break
        divider = schedule[SCHED_DIVIDER, b]
        if k % divider != 0:
            continue
        kind = schedule[SCHED_KIND, b]
        io = ports[b]
        p = params[b]
        x = states[b]
        if kind == ctl.KIND_DRIVE_SENSE:
            _drive_sense_kernel(bus, io, p)
        elif kind == ctl.KIND_RESOLVER:
            ctl.resolver_kernel(bus, io, p)
        elif kind == ctl.KIND_MICRO_INTERPOLATOR:
            ctl.micro_interpolator_kernel(bus, io, interpolator_table, k // divider)
        elif kind == ctl.KIND_POSITION_LOOP:
            ctl.position_loop_kernel(bus, io, p, x)
        elif kind == ctl.KIND_FOLLOWING_ERROR:
            joint = ctl.following_error_kernel(bus, io, p)
            if joint >= 0 and tripped < 0:
                tripped = joint
        elif kind == ctl.KIND_FEEDFORWARD:
            ctl.feedforward_kernel(bus, io, p, x)
        elif kind == ctl.KIND_VELOCITY_LOOP:
            ctl.velocity_loop_kernel(bus, io, p, x)
        elif kind == ctl.KIND_NOISE:
            ctl.noise_kernel(bus, io, noise_table, k)
        elif kind == ctl.KIND_AMPLIFIER:
            ctl.amplifier_kernel(bus, io, p)
        elif kind == ctl.KIND_DRIVE_TORQUE:
            _drive_torque_kernel(bus, io, p)
    return tripped


@numba.njit(cache=True)
def _power(x, exponent):
    """x**exponent for x > 0, with the common exponents 0.5 and 1 without pow()."""
    if exponent == 0.5:
        return math.sqrt(x)
    if exponent == 1.0:
        return x
    return x**exponent


@numba.njit(cache=True)
def _asperity_level(pf, m, w):
    """g(w) = level + S exp(-(|w|/qd_s)^delta) [N·m] (thesis 3.72a) and S delta x^delta e^(-x^delta).

    The second value is -|w| dg/d|w|, used for the slopes.
    """
    level = pf[FR_LEVEL_POS, m] if w >= 0.0 else pf[FR_LEVEL_NEG, m]
    stribeck = pf[FR_STRIBECK, m]
    speed = abs(w)
    if speed > 0.0 and stribeck != 0.0:
        xd = _power(speed / pf[FR_QD_S, m], pf[FR_DELTA, m])
        decay = math.exp(-xd)
    else:
        xd = 0.0
        decay = 1.0
    g = level + stribeck * decay
    if g < G_FLOOR:
        g = G_FLOOR
    return g, stribeck * pf[FR_DELTA, m] * xd * decay


@numba.njit(cache=True)
def _model_friction(pf, m, w, z, g, stribeck_term):
    """Friction model m at velocity w [rad/s], bristle state z [rad], asperity level g = g(w).

    Returns (torque [N·m], slope dT/dw at fixed z [N·m·s/rad], clipped at >= 0); viscous part
    f of thesis (3.72b/c) or (3.2); pre-sliding per the model's mode (LuGre 3.70, arctan 3.69,
    switching 3.68, off).
    """
    mode = pf[FR_MODE, m]
    if mode == 0.0 or pf[FR_ACTIVE, m] == 0.0:
        return 0.0, 0.0
    speed = abs(w)
    sign = 1.0 if w > 0.0 else (-1.0 if w < 0.0 else 0.0)
    kind = pf[FR_VISC_KIND, m]
    magnitude = pf[FR_VISC_MAG, m]
    shape = pf[FR_VISC_SHAPE, m]
    if kind == VISCOUS_POWER:
        if speed > W_FLOOR:
            f_abs = magnitude * _power(speed, shape)
            f_slope = shape * f_abs / speed
        else:
            f_abs = magnitude * _power(speed, shape) if speed > 0.0 else 0.0
            f_slope = magnitude * shape * _power(W_FLOOR, shape - 1.0)
    elif kind == VISCOUS_LIMITING:
        e = math.exp(-speed / shape)
        f_abs = magnitude * (1.0 - e)
        f_slope = magnitude / shape * e
    else:
        f_abs = magnitude * speed
        f_slope = magnitude
    if mode == 1.0:  # LuGre (3.70): T = c0 z + c1 dz/dt + f, dz/dt = w - c0 |w| z / g
        c0 = pf[FR_C0, m]
        c1 = pf[FR_C1, m]
        z_rate = w - c0 * speed / g * z
        torque = c0 * z + c1 * z_rate + sign * f_abs
        slope = c1 * (1.0 - z * c0 * sign * (g + stribeck_term) / (g * g)) + f_slope
    elif mode == 2.0:  # arctan (3.69): (2/pi) atan(c w) (g + |f|)
        c = pf[FR_ARCTAN_C, m]
        magnitude_total = g + f_abs
        torque = 2.0 / math.pi * math.atan(c * w) * magnitude_total
        slope = 2.0 / math.pi * c / (1.0 + (c * w) ** 2) * magnitude_total
        if speed > 0.0:
            slope += 2.0 / math.pi * math.atan(c * speed) * (f_slope - stribeck_term / speed)
    else:  # switching (3.68)
        torque = sign * (g + f_abs)
        slope = f_slope
    if slope < 0.0:
        slope = 0.0
    return torque, slope


@numba.njit(cache=True)
def _lugre_relax(pf, m, z, displacement, g_start, g_end):
    """LuGre state (3.70a) after a displacement [rad] of the model's coordinate.

    Along the path s, (3.70a) reads dz/ds = -(c0/g) (z - z_ss(s)), z_ss = sign(ds) g / c0: a
    relaxation towards a moving target. With the rate c0/g frozen at the mean level and z_ss
    linear between its values at the start and end levels (exponential time differencing)::

        z1 = z_ss1 + (z0 - z_ss0) e^(-x) - (z_ss1 - z_ss0) (1 - e^(-x)) / x,   x = c0 |Delta| / g_mean,

    exact for constant g (then it is :func:`rx90.model.friction.lugre_step`), second order
    otherwise and stable for any x: in sliding (x >> 1) it ends on the target minus its lag,
    so c1 dz/dt stays the true, small bristle rate instead of an O(h) artefact.
    """
    if displacement == 0.0 or pf[FR_MODE, m] != 1.0 or pf[FR_ACTIVE, m] == 0.0:
        return z
    c0 = pf[FR_C0, m]
    direction = 1.0 if displacement > 0.0 else -1.0
    target_start = direction * g_start / c0
    target_end = direction * g_end / c0
    x = c0 * abs(displacement) / (0.5 * (g_start + g_end))
    decay = math.exp(-x)
    phi1 = (1.0 - decay) / x if x > 1e-8 else 1.0 - 0.5 * x
    return target_end + (z - target_start) * decay - (target_end - target_start) * phi1


@numba.njit(cache=True)
def _model_velocities(pf, v, w):
    """Model velocities w = C v [rad/s] (thesis 3.49: q̇7 = q̇5 + q̇6)."""
    for m in range(BUS_WIDTH):
        total = 0.0
        for j in range(N_JOINTS):
            total += pf[FR_CT + j, m] * v[j]
        w[m] = total


@numba.njit(cache=True)
def _joint_torques(pf, model_torque, joint_torque):
    """Joint torques C^T T_model [N·m] (thesis 3.51, 3.52)."""
    for j in range(N_JOINTS):
        total = 0.0
        for m in range(BUS_WIDTH):
            total += pf[FR_CT + j, m] * model_torque[m]
        joint_torque[j] = total


@numba.njit(cache=True)
def _spring_torque_joint2(ps, q2):
    """(de_c/dq2) (sigma0 + k_c e_c) [N·m], thesis (4.12), (4.14); 0 without a spring."""
    if ps[SP_SCALARS, 4] == 0.0:
        return 0.0
    theta = q2 + ps[SP_SCALARS, 0]
    c = math.cos(theta)
    s = math.sin(theta)
    bx, by, bz = ps[SP_BZ, 0], ps[SP_BZ, 1], ps[SP_BZ, 2]
    rot0, rot1, rot2 = c * bx - s * by, s * bx + c * by, bz
    drot0, drot1 = -s * bx - c * by, c * bx - s * by
    length2 = 0.0
    dot = 0.0
    for i in range(3):
        r = ps[SP_R0 + i, 0] * rot0 + ps[SP_R0 + i, 1] * rot1 + ps[SP_R0 + i, 2] * rot2 + ps[SP_T0, i] - ps[SP_A, i]
        dr = ps[SP_R0 + i, 0] * drot0 + ps[SP_R0 + i, 1] * drot1
        length2 += r * r
        dot += r * dr
    length = math.sqrt(length2)
    elongation = length - ps[SP_SCALARS, 1]
    return (ps[SP_SCALARS, 2] + ps[SP_SCALARS, 3] * elongation) * dot / length


@numba.njit(cache=True)
def _cholesky(A, L):
    """Lower Cholesky factor L of the symmetric positive-definite 6x6 A."""
    for i in range(N_JOINTS):
        for j in range(i + 1):
            total = A[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(total)
            else:
                L[i, j] = total / L[j, j]
        for j in range(i + 1, N_JOINTS):
            L[i, j] = 0.0


@numba.njit(cache=True)
def _cholesky_solve(L, b, x):
    """Solve L L^T x = b (6)."""
    for i in range(N_JOINTS):
        total = b[i]
        for k in range(i):
            total -= L[i, k] * x[k]
        x[i] = total / L[i, i]
    for i in range(N_JOINTS - 1, -1, -1):
        total = x[i]
        for k in range(i + 1, N_JOINTS):
            total -= L[k, i] * x[k]
        x[i] = total / L[i, i]


# schedule rows (int64, (3, n_blocks))
SCHED_KIND, SCHED_DIVIDER, SCHED_ORDER = 0, 1, 2
# scratch (float64, (5, N_SCRATCH, BUS_WIDTH)): [0] stage vectors, [1] M^N, [2] chol(W), [3] chol(M^N), [4] W
S_VECTORS, S_MASS, S_W_FACTOR, S_MASS_FACTOR, S_W = 0, 1, 2, 3, 4
# rows of scratch[S_VECTORS]: stage point q*, qd*, k1, z*, rhs, joint friction, model torques, slopes,
# asperity levels at stage 1 and stage 2, model velocities at stage 1; elastic transmissions: the
# velocities the friction sees (motor side), stage point theta*, omega*, rotor k1, rotor rhs, rotor W
Y_Q, Y_QD, Y_K1, Y_Z, Y_RHS, Y_FRICTION, Y_MODEL, Y_SLOPE, Y_G0, Y_G1, Y_W0 = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10
Y_VM, Y_TH, Y_OM, Y_K1M, Y_RM, Y_WM = 11, 12, 13, 14, 15, 16
N_SCRATCH = 17


@numba.njit(cache=True)
def _plant_blocks(schedule):
    """Indices of the arm, friction, spring and transmission blocks (-1: absent)."""
    arm = friction = spring = transmission = -1
    for b in range(schedule.shape[1]):
        kind = schedule[SCHED_KIND, b]
        if kind == KIND_ARM:
            arm = b
        elif kind == KIND_FRICTION:
            friction = b
        elif kind == KIND_SPRING:
            spring = b
        elif kind == KIND_TRANSMISSION:
            transmission = b
    return arm, friction, spring, transmission


@numba.njit(cache=True)
def step_begin(k_tick, h, bus, ports, params, states, schedule, interpolator_table, noise_table, M_pin, bias,
               scratch, record, record_rows, k_record):
    """Controller tick (``k_tick`` >= 0) and ROS2 stage 1 at (q0, qd0, z0); returns a tripped joint or -1.

    ``M_pin`` = crba(q0) (upper triangle used), ``bias`` = rnea(q0, qd0, 0) = c + g [N·m]. Computes
    friction, spring and qdd = M^N^-1 (T^(m) + T^(x) - c - g - spring - T^(f)) at the sample
    instant (written to the bus), W = M^N + gamma h C^T diag(dT_model/dw) C, k1 = W^-1 (...),
    the stage point q* = q0 + h qd0, qd* = qd0 + h k1; records
    the bus rows ``record_rows`` in ``record[:, k_record]`` (k_record >= 0).

    Elastic joints (transmission block): the motor torque and the friction (at the rotor
    velocity omega) act on the rotor J_r, the link gets tau_t = k (theta - q) + d (omega - qd); the
    rotor's W = J_r + gamma h (friction slope + d + h k) and the link's W gains gamma h (d + h k)
    on the diagonal (the transmission's own slopes, positions moving by ~h v within the step:
    any W keeps ROS2 second order, these keep stiff transmissions stable).
    """
    tripped = -1
    if k_tick >= 0:
        tripped = controller_tick(k_tick, schedule, bus, ports, params, states, interpolator_table, noise_table)
    arm, fr, sp, tr = _plant_blocks(schedule)
    io_arm, io_fr, io_sp = ports[arm], ports[fr], ports[sp]
    pa, pf, ps = params[arm], params[fr], params[sp]
    q = states[arm, 0]
    v = states[arm, 1]
    z = states[fr, 0]
    b_tr = tr if tr >= 0 else arm  # (unused unless there is a transmission block)
    pt, io_tr, theta, omega = params[b_tr], ports[b_tr], states[b_tr, 0], states[b_tr, 1]
    Y = scratch[S_VECTORS]
    MN = scratch[S_MASS]
    W = scratch[S_W]
    for i in range(N_JOINTS):
        for j in range(N_JOINTS):
            MN[i, j] = (M_pin[i, j] if j >= i else M_pin[j, i]) + pa[i, j]
    spring2 = _spring_torque_joint2(ps, q[1])
    friction = Y[Y_FRICTION]
    w0 = Y[Y_W0]
    vm = Y[Y_VM]
    for j in range(N_JOINTS):
        vm[j] = v[j]
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                vm[j] = omega[j]
    _model_velocities(pf, vm, w0)
    for m in range(BUS_WIDTH):
        g, stribeck_term = _asperity_level(pf, m, w0[m])
        Y[Y_G0, m] = g
        Y[Y_MODEL, m], Y[Y_SLOPE, m] = _model_friction(pf, m, w0[m], z[m], g, stribeck_term)
    _joint_torques(pf, Y[Y_MODEL], friction)
    rhs = Y[Y_RHS]
    for j in range(N_JOINTS):
        bus[io_sp[1], j] = 0.0
        bus[io_fr[1], j] = friction[j]
        rhs[j] = bus[io_arm[0], j] + bus[io_arm[3], j] - bias[j] - friction[j]
    bus[io_sp[1], 1] = spring2
    rhs[1] -= spring2
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                tau_t = pt[TR_K, j] * (theta[j] - q[j]) + pt[TR_D, j] * (omega[j] - v[j])
                bus[io_tr[5], j] = tau_t
                Y[Y_RM, j] = bus[io_tr[0], j] - friction[j] - tau_t
                rhs[j] += tau_t - bus[io_arm[0], j] + friction[j]
    for m in range(BUS_WIDTH):
        bus[io_fr[2], m] = z[m]
    _cholesky(MN, scratch[S_MASS_FACTOR])
    _cholesky_solve(scratch[S_MASS_FACTOR], rhs, bus[io_arm[6]])
    slope = Y[Y_SLOPE]
    for i in range(N_JOINTS):
        for j in range(i + 1):
            extra = 0.0
            for m in range(BUS_WIDTH):
                extra += pf[FR_CT + i, m] * slope[m] * pf[FR_CT + j, m]
            W[i, j] = MN[i, j] + ROS2_GAMMA * h * extra
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:  # the friction slope belongs to the rotor (uncoupled joint)
                rotor_slope = W[j, j] - MN[j, j]
                spring = ROS2_GAMMA * h * (pt[TR_D, j] + h * pt[TR_K, j])  # d tau_t / d(velocity), q ~ q0 + h v
                W[j, j] = MN[j, j] + spring
                Y[Y_WM, j] = pt[TR_JR, j] + rotor_slope + spring
    _cholesky(W, scratch[S_W_FACTOR])
    k1 = Y[Y_K1]
    _cholesky_solve(scratch[S_W_FACTOR], rhs, k1)
    for j in range(N_JOINTS):
        Y[Y_Q, j] = q[j] + h * v[j]
        Y[Y_QD, j] = v[j] + h * k1[j]
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                Y[Y_K1M, j] = Y[Y_RM, j] / Y[Y_WM, j]
                Y[Y_TH, j] = theta[j] + h * omega[j]
                Y[Y_OM, j] = omega[j] + h * Y[Y_K1M, j]
            else:
                Y[Y_K1M, j] = k1[j]
                Y[Y_TH, j] = Y[Y_Q, j]
                Y[Y_OM, j] = Y[Y_QD, j]
    if k_record >= 0:
        for r in range(record_rows.shape[0]):
            for j in range(BUS_WIDTH):
                record[r, k_record, j] = bus[record_rows[r], j]
    return tripped


@numba.njit(cache=True)
def step_end(h, bus, ports, params, states, schedule, tau_rnea, scratch):
    """ROS2 stage 2 and update: W k2 = u - M^N(q0) k1, u = T* - rnea(q*, qd*, k1) - T^T J T k1.

    Stage point: z* = LuGre relaxation over h C qd0 towards the levels g(w0), g(w*); friction and
    spring at (q*, qd*, z*). Update: qd1 = qd0 + 3/2 h k1 + 1/2 h k2, q1 = q0 + h qd0 + h²/2 k1,
    z1 = LuGre relaxation over C (q1 - q0). Writes the new state and the bus rows q, qd (and the
    transmission's q_motor, qd_motor). Elastic joints: the same stages for the rotor states.
    """
    arm, fr, sp, tr = _plant_blocks(schedule)
    io_arm = ports[arm]
    pa, pf, ps = params[arm], params[fr], params[sp]
    q = states[arm, 0]
    v = states[arm, 1]
    z = states[fr, 0]
    b_tr = tr if tr >= 0 else arm  # (unused unless there is a transmission block)
    pt, io_tr, theta, omega = params[b_tr], ports[b_tr], states[b_tr, 0], states[b_tr, 1]
    Y = scratch[S_VECTORS]
    MN = scratch[S_MASS]
    k1 = Y[Y_K1]
    friction = Y[Y_FRICTION]
    w0 = Y[Y_W0]
    w_stage = Y[Y_SLOPE]  # scratch: model velocities at the stage point
    _model_velocities(pf, Y[Y_OM] if tr >= 0 else Y[Y_QD], w_stage)
    for m in range(BUS_WIDTH):
        g, stribeck_term = _asperity_level(pf, m, w_stage[m])
        Y[Y_G1, m] = g
        Y[Y_Z, m] = _lugre_relax(pf, m, z[m], h * w0[m], Y[Y_G0, m], g)
        Y[Y_MODEL, m], _ = _model_friction(pf, m, w_stage[m], Y[Y_Z, m], g, stribeck_term)
    _joint_torques(pf, Y[Y_MODEL], friction)
    spring2 = _spring_torque_joint2(ps, Y[Y_Q, 1])
    rhs = Y[Y_RHS]
    for i in range(N_JOINTS):
        residual = bus[io_arm[0], i] + bus[io_arm[3], i] - friction[i] - tau_rnea[i]
        for j in range(N_JOINTS):
            residual -= (pa[i, j] + MN[i, j]) * k1[j]
        rhs[i] = residual
    rhs[1] -= spring2
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                tau_t = pt[TR_K, j] * (Y[Y_TH, j] - Y[Y_Q, j]) + pt[TR_D, j] * (Y[Y_OM, j] - Y[Y_QD, j])
                rhs[j] += tau_t - bus[io_arm[0], j] + friction[j]
                rotor_rhs = bus[io_tr[0], j] - friction[j] - tau_t - 2.0 * pt[TR_JR, j] * Y[Y_K1M, j]
                Y[Y_RM, j] = rotor_rhs / Y[Y_WM, j]  # k2 of the rotor
    k2 = Y[Y_MODEL]  # scratch (6 of 7 entries)
    _cholesky_solve(scratch[S_W_FACTOR], rhs, k2)
    for m in range(BUS_WIDTH):
        displacement = 0.0
        for j in range(N_JOINTS):
            if tr >= 0 and pt[TR_ON, j] != 0.0:
                rate, acceleration = omega[j], Y[Y_K1M, j]
            else:
                rate, acceleration = v[j], k1[j]
            displacement += pf[FR_CT + j, m] * (h * rate + 0.5 * h * h * acceleration)
        z[m] = _lugre_relax(pf, m, z[m], displacement, Y[Y_G0, m], Y[Y_G1, m])
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                theta[j] += h * omega[j] + 0.5 * h * h * Y[Y_K1M, j]
                omega[j] += 1.5 * h * Y[Y_K1M, j] + 0.5 * h * Y[Y_RM, j]
    for j in range(N_JOINTS):
        q[j] += h * v[j] + 0.5 * h * h * k1[j]
        v[j] += 1.5 * h * k1[j] + 0.5 * h * k2[j]
        bus[io_arm[4], j] = q[j]
        bus[io_arm[5], j] = v[j]
    if tr >= 0:
        for j in range(N_JOINTS):
            if pt[TR_ON, j] != 0.0:
                bus[io_tr[3], j] = theta[j]
                bus[io_tr[4], j] = omega[j]
            else:
                theta[j] = q[j]
                omega[j] = v[j]
                bus[io_tr[3], j] = q[j]
                bus[io_tr[4], j] = v[j]


@numba.njit(cache=True)
def arm_acceleration(bus, ports, params, schedule, M_pin, bias, q, scratch, qdd):
    """Smooth-arm acceleration M^N^-1 (T^(m) + T^(x) - c - g - spring) (frictionless; for RK4)."""
    arm, fr, sp, tr = _plant_blocks(schedule)
    io_arm, io_sp = ports[arm], ports[sp]
    pa, ps = params[arm], params[sp]
    MN = scratch[S_MASS]
    for i in range(N_JOINTS):
        for j in range(N_JOINTS):
            MN[i, j] = (M_pin[i, j] if j >= i else M_pin[j, i]) + pa[i, j]
    rhs = scratch[S_VECTORS, Y_RHS]
    for j in range(N_JOINTS):
        rhs[j] = bus[io_arm[0], j] + bus[io_arm[3], j] - bias[j]
    spring2 = _spring_torque_joint2(ps, q[1])
    bus[io_sp[1], 1] = spring2
    rhs[1] -= spring2
    _cholesky(MN, scratch[S_MASS_FACTOR])
    _cholesky_solve(scratch[S_MASS_FACTOR], rhs, qdd)


@numba.njit(cache=True)
def record_bus(bus, record, record_rows, k_record):
    """Copy the bus rows ``record_rows`` into ``record[:, k_record]``."""
    for r in range(record_rows.shape[0]):
        for j in range(BUS_WIDTH):
            record[r, k_record, j] = bus[record_rows[r], j]


# --------------------------------------------------------------------------------------------
# result


#: Result signal name -> bus signal.
RECORDED_SIGNALS = {
    "q": "arm.q",
    "qd": "arm.qd",
    "qdd": "arm.qdd",
    "friction_torque": "friction.friction_torque",
    "presliding_state": "friction.presliding_state",
    "spring_torque": "spring.spring_torque",
    "extra_torque": "extra_torque.extra_torque",
}
RECORDED_CONTROLLER_SIGNALS = {
    "motor_position_error": "position_loop.position_error",
    "joint_following_error": "following_error.joint_following_error",
    "velocity_command": "position_loop.velocity_command",
    "motor_position_measured": "resolver.phi_meas",
    "current_velocity_loop": "velocity_loop.current_velocity_loop",
    "current_command": "amplifier.current_command",
    "current": "amplifier.current",
    "motor_torque": "drive_torque.motor_torque",
}
RECORDED_TRANSMISSION_SIGNALS = {
    "q_motor": "transmission.q_motor",
    "qd_motor": "transmission.qd_motor",
    "transmission_torque": "transmission.transmission_torque",
}
_MODEL_WIDE = {"presliding_state"}


@dataclasses.dataclass(eq=False)
class SimulationResult:
    """Named signals of a closed-loop run, sampled at the velocity-loop rate (4 kHz).

    ``t`` (n,) [s]; ``signals``: name -> (n, 6) joint/motor columns ((n, n_models) for
    ``presliding_state`` [rad]). Names: q, qd, qdd [rad, rad/s, rad/s²]; q_ref, qd_ref (the
    micro-interpolated joint reference); joint_error = q_ref - q [rad]; motor_position_error
    (the controller's eps, measured, motor side [rad]); joint_following_error (T^-1 eps);
    velocity_command [rad/s]; current, current_command, current_velocity_loop [A]; motor_torque
    T^(m), friction_torque, spring_torque, extra_torque [N·m, joint side]. ``emergency_stop`` is
    None or {"joint": j (1-based), "t": s}; the run ends at that sample.
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    emergency_stop: dict | None
    robot: Robot = dataclasses.field(repr=False)
    presliding: str = "lugre"
    settings: ControllerSettings | None = dataclasses.field(default=None, repr=False)

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self.signals:
            raise Rx90Error(f"no signal {name!r}; signals: {sorted(self.signals)}")
        return self.signals[name]

    @property
    def q(self) -> np.ndarray:
        return self.signals["q"]

    @property
    def qd(self) -> np.ndarray:
        return self.signals["qd"]

    @property
    def qdd(self) -> np.ndarray:
        return self.signals["qdd"]

    @property
    def joint_error(self) -> np.ndarray:
        return self["joint_error"]

    @property
    def current(self) -> np.ndarray:
        return self["current"]

    @property
    def motor_torque(self) -> np.ndarray:
        return self["motor_torque"]

    @property
    def friction_torque(self) -> np.ndarray:
        return self.signals["friction_torque"]

    @functools.cached_property
    def T_world_tcp(self) -> np.ndarray:
        """Simulated TCP (laser focal point) poses, (n, 4, 4), by forward kinematics."""
        return self.robot.fk(self.q)

    @functools.cached_property
    def T_world_tcp_ref(self) -> np.ndarray:
        """Reference TCP poses fk(q_ref), (n, 4, 4)."""
        return self.robot.fk(self["q_ref"])

    @property
    def tcp_position(self) -> np.ndarray:
        """Simulated TCP position [m], (n, 3), world frame."""
        return self.T_world_tcp[:, :3, 3]

    def path_error(self) -> np.ndarray:
        """TCP position error [m] in the reference TCP frame (x along the path, y lateral, z beam), (n, 3).

        For references whose tool frame follows the path (thesis 5.4) this is the seam-frame
        path error of DESIGN.md: simulated minus reference focal point.
        """
        ref = self.T_world_tcp_ref
        delta = self.tcp_position - ref[:, :3, 3]
        return np.einsum("nji,nj->ni", ref[:, :3, :3], delta)


# --------------------------------------------------------------------------------------------
# simulate


def simulate(
    *,
    robot: Robot,
    q_ref: np.ndarray | None = None,
    t_ref: np.ndarray | None = None,
    qd_ref: np.ndarray | None = None,
    presliding: str | None = None,
    seed: int | None = None,
    noise: bool = False,
    quantisation: bool = True,
    extra_torque: ExtraTorque | Callable | None = None,
    controller: Mapping[str, Any] | None = None,
    controlled: bool = True,
    q0: np.ndarray | None = None,
    qd0: np.ndarray | None = None,
    duration: float | None = None,
    initial_state: str = "steady",
    substeps: int = 1,
    scheme: str = "ros2",
    lugre_stiffness: Sequence[float] | None = None,
    lugre_damping_ratio: float | None = None,
    arctan_scale: float | None = None,
    joint_stiffness: Sequence[float] | None = None,
    joint_damping: Sequence[float] | None = None,
    arm: Any = None,
) -> SimulationResult:
    """Simulate the closed-loop robot (thesis 5.2) on a joint reference; keyword-only.

    Parameters
    ----------
    robot:
        The plant (its parameters, friction, spring) and, through ``robot.config``, the
        controller, drives and sensors. A virtual robot passes its truth parameter set here.
    q_ref, t_ref:
        Joint set-points (N, 6) [rad] at the set-point rate (250 Hz), times (N,) [s], uniform.
    qd_ref:
        Set-point velocities (N, 6) [rad/s]; default: derivative of a cubic spline through q_ref.
    presliding:
        "lugre" | "arctan" | "switching" | "off" (frictionless); default the config's.
    seed, noise:
        ``noise=True`` adds seeded white current noise (``config.sensors.current_noise_std`` [A])
        at every velocity-loop tick; the same seed gives identical results.
    quantisation:
        Resolver and DAC quantisation (default on). Off gives the continuous-valued controller
        that the step-convergence check needs (rounding is not continuous in the state).
    extra_torque:
        Extra joint torques T^(x) [N·m]: an :class:`ExtraTorque` or a callable f(t, q, qd).
    controller:
        Overrides of controller settings (see :meth:`ControllerSettings.from_config`).
    controlled:
        False: the uncontrolled arm (no controller, zero motor torque), from ``q0``, ``qd0``
        over ``duration`` — with ``presliding="off"`` the frictionless conservative arm.
    q0, qd0:
        Initial arm state [rad, rad/s]; default q_ref[0] and qd_ref[0].
    duration:
        Simulated time [s] from t_ref[0] (default: to t_ref[-1]); beyond the last set-point the
        reference is held.
    initial_state:
        "steady": controller states preset so that the motors hold gravity and spring at q0
        (the robot was at rest under control); "zero": integrator and filters start empty.
    substeps:
        Integrator steps per 4 kHz tick (1: h = 250 µs).
    scheme:
        "ros2" (default, see module docstring) or "rk4" (frictionless arm only).
    lugre_stiffness, lugre_damping_ratio, arctan_scale:
        Override the config's c0 per friction model [N·m/rad], zeta (3.79) and the arctan
        scale c [s/rad] (3.69).
    joint_stiffness, joint_damping:
        Elastic transmissions (two-mass, :func:`transmission_block`): per joint k [N·m/rad]
        (0: rigid) and d [N·m·s/rad], joint side; uncoupled joints only (RX90B: 2, 3). ``q0`` is
        then the motor side (what the resolver measures); with ``initial_state="steady"`` the
        links start deflected by the held gravity, k (theta - q) = g(q) + spring(q). Adds the
        signals q_motor, qd_motor and transmission_torque; "q" stays the link angles.
    arm:
        None: the nonlinear Pinocchio arm (4.12). Otherwise an arm model that integrates the plant
        in its place with the same blocks, ``arm.run(loop, bus, record, record_rows, n_ticks, h, t0,
        substeps, table, noise_table) -> (last sample, e-stop or None)``, e.g. the LTV arm of the
        perturbation method (:class:`rx90.model.ltv.LTVArm`, thesis 5.3); scheme "ros2", no
        per-step extra-torque hook.

    The extra-torque hook is not known to the controller: with ``initial_state="steady"`` the
    integrator takes it over after a transient, as on the real robot.
    """
    presliding = robot.config.friction.presliding.model if presliding is None else presliding
    if scheme not in ("ros2", "rk4"):
        raise Rx90Error(f"scheme must be 'ros2' or 'rk4', got {scheme!r}", field="scheme")
    if scheme == "rk4" and presliding != "off":
        raise Rx90Error("scheme 'rk4' is for the smooth, frictionless arm (presliding='off')", field="scheme")
    elastic = joint_stiffness is not None and np.any(np.asarray(joint_stiffness, float) > 0)
    if elastic and scheme == "rk4":
        raise Rx90Error("scheme 'rk4' has no elastic joints", field="scheme")
    if int(substeps) != substeps or substeps < 1:
        raise Rx90Error(f"substeps must be a positive integer, got {substeps!r}", field="substeps")
    if initial_state not in ("steady", "zero"):
        raise Rx90Error(f"initial_state must be 'steady' or 'zero', got {initial_state!r}", field="initial_state")
    settings = ControllerSettings.from_config(robot.config, controller)
    if not quantisation:
        settings = settings.without_quantisation()
    h = settings.velocity_period
    if controlled:
        q_ref, t_ref, qd_ref = _check_reference(q_ref, t_ref, qd_ref, settings)
        t0 = float(t_ref[0])
        q0 = q_ref[0] if q0 is None else np.asarray(q0, float)
        qd0 = qd_ref[0] if qd0 is None else np.asarray(qd0, float)
        end = float(t_ref[-1]) if duration is None else t0 + float(duration)
    else:
        if q0 is None or duration is None:
            raise Rx90Error("the uncontrolled arm needs q0 and duration", field="q0")
        t0 = 0.0
        q0 = np.asarray(q0, float)
        qd0 = np.zeros(N_JOINTS) if qd0 is None else np.asarray(qd0, float)
        end = float(duration)
    for name, value in (("q0", q0), ("qd0", qd0)):
        if value.shape != (N_JOINTS,) or not np.all(np.isfinite(value)):
            raise Rx90Error(f"expected six finite values, got {value!r}", field=name)
    n_ticks = int(round((end - t0) / h)) + 1
    if n_ticks < 2:
        raise Rx90Error("nothing to simulate: duration shorter than one velocity-loop tick", field="duration")
    q_motor0 = None
    if elastic:
        stiffness, _ = check_elasticity(robot, joint_stiffness, joint_damping)
        _check_transmission_step(robot, stiffness, q0, h / substeps, substeps)
        q_motor0 = q0
        if initial_state == "steady":
            q0 = robot.static_deflection(q_motor0, stiffness, iterations=8)[0]
    loop = build_closed_loop(robot, settings=settings, presliding=presliding, controlled=controlled, q0=q0,
                             qd0=qd0, lugre_stiffness=lugre_stiffness, lugre_damping_ratio=lugre_damping_ratio,
                             arctan_scale=arctan_scale, joint_stiffness=joint_stiffness if elastic else None,
                             joint_damping=joint_damping, q_motor0=q_motor0)
    bus = np.zeros((len(loop.signals), BUS_WIDTH))
    bus[loop.row("arm.q"), :6] = q0
    bus[loop.row("arm.qd"), :6] = qd0

    recorded = dict(RECORDED_SIGNALS)
    if elastic:
        bus[loop.row("transmission.q_motor"), :6] = q_motor0
        bus[loop.row("transmission.qd_motor"), :6] = qd0
        recorded.update(RECORDED_TRANSMISSION_SIGNALS)
    if controlled:
        recorded.update(RECORDED_CONTROLLER_SIGNALS)
        phi_r = q_ref @ robot.gear_matrix.T
        phid_r = qd_ref @ robot.gear_matrix.T
        interpolated = ctl.micro_interpolate(phi_r, phid_r, 1.0 / settings.setpoint_rate_hz, settings.setpoint_divider)
        table = np.zeros((interpolated[0].shape[0], 3, BUS_WIDTH))
        for i, part in enumerate(interpolated):
            table[:, i, :6] = part
        noise_table = np.zeros((n_ticks if noise else 1, BUS_WIDTH))
        if noise:
            rng = np.random.default_rng(seed)
            noise_table[:, :6] = rng.standard_normal((n_ticks, N_JOINTS)) * np.asarray(robot.config.sensors.current_noise_std, float)
        if initial_state == "steady":
            _preset_holding(loop, robot, q0, qd0, phid_r[0])
            if elastic:  # the motors hold the link through the deflected transmissions
                tr = loop.block_index("transmission")
                gravity = pin.computeGeneralizedGravity(robot.model, robot.data, q0) + robot.spring_torque(q0)
                on = loop.params[tr, TR_ON, :6] > 0
                bus[loop.row("transmission.transmission_torque"), :6] = np.where(on, gravity, 0.0)
    else:
        table = np.zeros((1, 3, BUS_WIDTH))
        noise_table = np.zeros((1, BUS_WIDTH))
    record_rows = np.array([loop.row(bus_name) for bus_name in recorded.values()], np.int64)
    record = np.zeros((len(record_rows), n_ticks, BUS_WIDTH))  # (signal, sample, column)

    hook = _as_hook(extra_torque)
    if hook is not None and hook.bind is not None:
        hook.bind(loop, bus)
    if arm is not None:
        if scheme != "ros2" or (hook is not None and hook.per_step):
            raise Rx90Error("an arm model (e.g. the LTV arm) runs with scheme 'ros2' and no per-step extra-torque hook",
                            field="arm")
        last, stop = arm.run(loop, bus, record, record_rows, n_ticks, h, t0, substeps, table, noise_table)
    elif scheme == "rk4":
        last, stop = _run_rk4(loop, bus, record, record_rows, n_ticks, h, t0, substeps, hook)
    else:
        last, stop = _run_ros2(loop, bus, record, record_rows, n_ticks, h, t0, substeps, hook, table, noise_table)
    n = last + 1
    t = t0 + h * np.arange(n)
    n_models = len(robot.friction.model_keys)
    signals = {name: record[i, :n, : (n_models if name in _MODEL_WIDE else N_JOINTS)]
               for i, name in enumerate(recorded)}
    if controlled:
        q_fine, qd_fine, _ = ctl.micro_interpolate(q_ref, qd_ref, 1.0 / settings.setpoint_rate_hz,
                                                   settings.setpoint_divider * settings.position_divider)
        signals["q_ref"] = _hold(q_fine, n)
        signals["qd_ref"] = _hold(qd_fine, n, hold_value=0.0)
        signals["joint_error"] = signals["q_ref"] - signals["q"]
    return SimulationResult(t=t, signals=signals, emergency_stop=stop, robot=robot, presliding=presliding,
                            settings=settings if controlled else None)


def _hold(samples: np.ndarray, n: int, hold_value: float | None = None) -> np.ndarray:
    if samples.shape[0] >= n:
        return samples[:n].copy()
    tail = np.repeat(samples[-1:], n - samples.shape[0], axis=0)
    if hold_value is not None:
        tail[:] = hold_value
    return np.concatenate([samples, tail])


def _check_reference(q_ref, t_ref, qd_ref, settings: ControllerSettings):
    if q_ref is None or t_ref is None:
        raise Rx90Error("the controlled robot needs q_ref (N, 6) and t_ref (N,)", field="q_ref")
    q_ref = np.asarray(q_ref, float)
    t_ref = np.asarray(t_ref, float)
    if q_ref.ndim != 2 or q_ref.shape[1] != N_JOINTS or q_ref.shape[0] < 2 or not np.all(np.isfinite(q_ref)):
        raise Rx90Error(f"q_ref must be finite with shape (N >= 2, 6), got {q_ref.shape}", field="q_ref")
    if t_ref.shape != (q_ref.shape[0],):
        raise Rx90Error(f"t_ref must have shape ({q_ref.shape[0]},), got {t_ref.shape}", field="t_ref")
    period = 1.0 / settings.setpoint_rate_hz
    if np.max(np.abs(np.diff(t_ref) - period)) > 1e-9:
        raise Rx90Error(f"t_ref must be uniform at the set-point rate {settings.setpoint_rate_hz:g} Hz", field="t_ref")
    if qd_ref is None:
        qd_ref = CubicSpline(t_ref, q_ref, axis=0)(t_ref, 1)
    qd_ref = np.asarray(qd_ref, float)
    if qd_ref.shape != q_ref.shape or not np.all(np.isfinite(qd_ref)):
        raise Rx90Error(f"qd_ref must be finite with shape {q_ref.shape}, got {qd_ref.shape}", field="qd_ref")
    return q_ref, t_ref, qd_ref


def _preset_holding(loop: ClosedLoop, robot: Robot, q0, qd0, phid_ref0) -> None:
    """Controller states of a robot at rest under control: the motors carry gravity and spring.

    Holding current i = (T^T K)^-1 (g(q0) + spring(q0)); the velocity-loop output filter holds
    it, the input filter holds the velocity command i / kv, and the position integrator holds
    (i / kv) / ki. Friction states start relaxed (z = 0).
    """
    settings = loop.settings
    gravity = pin.computeGeneralizedGravity(robot.model, robot.data, q0) + robot.spring_torque(q0)
    current = robot.current_from_motor_torque(gravity)
    velocity_command = np.where(settings.kv > 0, current / np.where(settings.kv > 0, settings.kv, 1.0), 0.0)
    integral = np.where(settings.ki > 0, velocity_command / np.where(settings.ki > 0, settings.ki, 1.0), 0.0)
    phid = robot.gear_matrix @ qd0
    loop.state("position_loop")[0, :6] = integral
    loop.state("velocity_loop")[0, :6] = velocity_command + phid_ref0
    loop.state("velocity_loop")[1, :6] = phid
    loop.state("velocity_loop")[2, :6] = settings.kv * (velocity_command + phid_ref0 - phid)


class _Hook:
    def __init__(self, torque, advance, bind=None):
        self.torque = torque
        self.advance = advance
        self.bind = bind

    @property
    def per_step(self) -> bool:
        """Does the hook need Python work at every step?"""
        return self.torque is not None or self.advance is not None


def _as_hook(extra_torque) -> _Hook | None:
    if extra_torque is None:
        return None
    if hasattr(extra_torque, "torque") or hasattr(extra_torque, "bind") or hasattr(extra_torque, "advance"):
        return _Hook(getattr(extra_torque, "torque", None), getattr(extra_torque, "advance", None),
                     getattr(extra_torque, "bind", None))
    if callable(extra_torque):
        return _Hook(extra_torque, None)
    raise Rx90Error("extra_torque must be a callable f(t, q, qd) or have a torque(t, q, qd) method", field="extra_torque")


def _run_ros2(loop, bus, record, record_rows, n_ticks, h, t0, substeps, hook, table, noise_table):
    """The fixed-step loop: per tick the controller, then ``substeps`` ROS2 plant steps.

    Per plant step: crba(q0) and rnea(q0, qd0, 0) for stage 1, rnea(q*, qd*, k1) for stage 2,
    and two numba kernels (:func:`step_begin`, :func:`step_end`). Returns (last sample, e-stop).
    """
    model, data = loop.robot.model, loop.robot.model.createData()
    schedule, states, params, ports = loop.schedule, loop.states, loop.params, loop.ports
    arm = loop.block_index("arm")
    q, v = states[arm, 0, :6], states[arm, 1, :6]
    scratch = np.zeros((5, N_SCRATCH, BUS_WIDTH))
    Y = scratch[S_VECTORS]
    q_stage, v_stage, k1 = Y[Y_Q, :6], Y[Y_QD, :6], Y[Y_K1, :6]
    zero = np.zeros(N_JOINTS)
    crba, rnea = pin.crba, pin.rnea
    ticking = loop.controlled
    last = n_ticks - 1

    def stop(k, joint):
        return k, {"joint": int(joint) + 1, "t": float(t0 + k * h)}

    if (hook is None or not hook.per_step) and substeps == 1:  # the fast path: no Python work besides the five calls
        for k in range(last):
            joint = step_begin(k if ticking else -1, h, bus, ports, params, states, schedule, table, noise_table,
                               crba(model, data, q), rnea(model, data, q, v, zero), scratch, record, record_rows, k)
            if joint >= 0:
                return stop(k, joint)
            step_end(h, bus, ports, params, states, schedule, rnea(model, data, q_stage, v_stage, k1), scratch)
    else:
        extra_row = bus[loop.row("extra_torque.extra_torque"), :6]
        hs = h / substeps
        torque = None if hook is None else hook.torque
        advance = None if hook is None else hook.advance
        for k in range(last):
            for s in range(substeps):
                t = t0 + k * h + s * hs
                if torque is not None:
                    extra_row[:] = torque(t, q, v)
                joint = step_begin(k if (ticking and s == 0) else -1, hs, bus, ports, params, states, schedule, table,
                                   noise_table, crba(model, data, q), rnea(model, data, q, v, zero), scratch, record,
                                   record_rows, k if s == 0 else -1)
                if joint >= 0:
                    return stop(k, joint)
                if torque is not None:
                    extra_row[:] = torque(t + hs, q_stage, v_stage)
                step_end(hs, bus, ports, params, states, schedule, rnea(model, data, q_stage, v_stage, k1), scratch)
                if advance is not None:
                    advance(t, hs, q, v)
        if torque is not None:
            extra_row[:] = torque(t0 + last * h, q, v)
    # the final sample: controller and plant outputs recorded, no step beyond the end
    joint = step_begin(last if ticking else -1, h / substeps, bus, ports, params, states, schedule, table, noise_table,
                       crba(model, data, q), rnea(model, data, q, v, zero), scratch, record, record_rows, last)
    if joint >= 0:
        return stop(last, joint)
    return last, None


def _run_rk4(loop, bus, record, record_rows, n_ticks, h, t0, substeps, hook):
    """Classical RK4 for the smooth frictionless arm (energy check)."""
    model, data = loop.robot.model, loop.robot.model.createData()
    schedule, states, params, ports = loop.schedule, loop.states, loop.params, loop.ports
    arm = loop.block_index("arm")
    q, v = states[arm, 0, :6], states[arm, 1, :6]
    scratch = np.zeros((5, N_SCRATCH, BUS_WIDTH))
    zero = np.zeros(N_JOINTS)
    row_q, row_qd, row_qdd = loop.row("arm.q"), loop.row("arm.qd"), loop.row("arm.qdd")
    extra_row = bus[loop.row("extra_torque.extra_torque"), :6]
    hs = h / substeps

    def acceleration(t, q_s, v_s):
        if hook is not None and hook.torque is not None:
            extra_row[:] = hook.torque(t, q_s, v_s)
        out = np.empty(N_JOINTS)
        arm_acceleration(bus, ports, params, schedule, pin.crba(model, data, q_s), pin.rnea(model, data, q_s, v_s, zero),
                         q_s, scratch, out)
        return out

    for k in range(n_ticks):
        bus[row_q, :6], bus[row_qd, :6] = q, v
        bus[row_qdd, :6] = acceleration(t0 + k * h, q, v)
        record_bus(bus, record, record_rows, k)
        if k == n_ticks - 1:
            break
        for s in range(substeps):
            t = t0 + k * h + s * hs
            a1 = acceleration(t, q, v)
            q2, v2 = q + 0.5 * hs * v, v + 0.5 * hs * a1
            a2 = acceleration(t + 0.5 * hs, q2, v2)
            q3, v3 = q + 0.5 * hs * v2, v + 0.5 * hs * a2
            a3 = acceleration(t + 0.5 * hs, q3, v3)
            q4, v4 = q + hs * v3, v + hs * a3
            a4 = acceleration(t + hs, q4, v4)
            q += hs / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += hs / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            if hook is not None and hook.advance is not None:
                hook.advance(t, hs, q, v)
    return n_ticks - 1, None
