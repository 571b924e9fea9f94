"""The perturbation method: a linear time-varying (LTV) arm along the nominal trajectory (thesis 5.3).

The motion is split into the nominal motion and a first-order perturbation, thesis (5.1)::

    q = q0 + dq,   qd = qd0 + dqd,   qdd = qdd0 + dqdd.

Preprocessing (:func:`linearise_trajectory`) computes, at n instants t_i along the nominal
trajectory, the nominal net joint torque T0^(N) by inverse dynamics (5.4) and the matrices of the
linearised equations of motion (5.5)::

    M0 dqdd + C0 dqd + (K0 + N0 + G0) dq = dT^(N) = T^(N) - T0^(N)          (5.5, 5.6)

with M0 = M^N(q0) [kg·m²] (arm and rotors, 4.13), C0 = dT/dqd [N·m·s/rad] and the stiffness
K0 + N0 + G0 = dT/dq [N·m/rad] (gravity, dynamic stiffening and the compensation spring), from
:meth:`rx90.model.arm.robot.Robot.linearise` (Pinocchio's analytical RNEA derivatives). Friction is not
linearised: it stays a nonlinear block acting on the actual velocity, so the net torque is
T^(N) = T^(m) + T^(x) - T^(f). With x_ss = (dq, dqd) and u_ss = dT^(N) the state space (5.7)-(5.10)::

    A_ss = [[0, I], [-M0^-1 (K0 + N0 + G0), -M0^-1 C0]],   B_ss = [[0], [M0^-1]],

and the tip output with its second-order term (5.11)-(5.13)::

    dx^(E) = DF dq + 1/2 (D²F dq) dq,   C_ss = [DF 0],   G_ss = [[D²F, 0], [0, 0]],

DF the TCP's geometric Jacobian (linear then angular, world axes) and D²F its derivative,
D²F[:, i, j] = d(DF[:, j])/dq_i. The angular part of dx^(E) is the rotation vector of
R R0^T (to second order, Baker-Campbell-Hausdorff for world-axis joint rotations).

Nominal motion. q0(t) is the C² cubic spline through the 250 Hz joint set-points, clamped to the
set-point velocities at both ends (:class:`NominalTrajectory`) - the reference motion of the
closed loop, as the thesis prescribes below (5.4) - with qd0, qdd0, qddd0 its derivatives.

Where to linearise (:func:`linearisation_times`): at set-point instants (the spline's knots).
Half the points are nearest to equidistant in a measure that mixes time and the joint-space arc
length of q0(t) (the configuration, hence the matrices, changes with the arc length); the other
half refine, by splitting at the middle knot, the intervals where the cubic interpolants of
T0^(N) and of the nominal tip position x0^(E) deviate most from the exact inverse dynamics and
forward kinematics of q0(t) (checked at the knots and half-way between them). Ramps, corner
blends and velocity kinks of the reference thus get dense points - down to every set-point
where the reference turns within a few set-points (the corner blend's entry).

Interpolation in the simulation (thesis 5.3, below (5.13)): the matrices M0, C0, K0 (and DF,
D²F) linearly; T0^(N) and x0^(E) cubically - Hermite cubics on their exact time derivatives,
dT0/dt = K qd0 + C qdd0 + M qddd0 and dx0/dt = DF qd0. The spline is C² only, so qddd0 and
dT0/dt jump at the knots: each point keeps both one-sided rates, and the cubic between two
points uses the rates facing the interval. Interpolating M0 (rather than its inverse inside
A_ss, B_ss) keeps it symmetric positive definite, as the implicit friction step of the engine
needs; the two differ by O(dt²) x perturbation.

The LTV arm block (:class:`LTVArm`) replaces the Pinocchio arm of
:mod:`rx90.model.closed_loop` inside the same engine: same controller, drive, friction blocks and
ROS2 integrator, fed with the LTV inverse dynamics::

    T_ltv(t, q, qd, qdd) = T0^(N)(t) + M0(t) (qdd - qdd0(t)) + C0(t) (qd - qd0(t)) + K0(t) (q - q0(t)),

which is (5.5) written in the absolute coordinates the engine integrates; its mass matrix for
the stage solves is M0(t). The spring is part of T0^(N) and K0 here, so the engine's own spring
block is switched off for an LTV run. The rotor inertia T^T J^(m) T is taken out of M0 and T_ltv
and the engine adds back its arm block's rotor rows, so elastic transmissions of the engine work
unchanged. The whole time loop runs in one numba function: no Pinocchio call and no Python per
step. Per step it costs the engine's shared controller, friction and ROS2-stage kernels plus
one interpolation and two evaluations of T_ltv (``benchmarks/bench_ltv.py`` measures both).

Validity (:func:`validity`): the linearisation holds while dq is small against the joint-angle
scale over which the matrices change (estimated from the change of M0 along the trajectory per
radian of configuration change) and while the second-order tip term stays a small correction to
the first; :class:`LinearisationWarning` is issued beyond :data:`MAX_PERTURBATION_RATIO` or
:data:`MAX_SECOND_ORDER_RATIO`.

Public API
----------
``NominalTrajectory``, ``nominal_hash(t_ref, q_ref, qd_ref)``, ``model_hash(robot)``,
``linearisation_times(robot, nominal, n_points)``, ``linearise_trajectory(robot, *, t_ref, q_ref,
qd_ref, n_points=300) -> LTVModel``, ``LTVModel`` (``interpolate``, ``tip_output``, ``arm``,
``A_ss``, ``B_ss``, ``C_ss``, ``G_ss``, ``to_arrays``, ``from_arrays``), ``LTVArm``,
``simulate_perturbation(*, robot, ltv, q_ref, t_ref, qd_ref, ...) -> LTVSimulationResult``,
``validity(result)``, ``LinearisationWarning``, ``DEFAULT_POINTS``; ``LTVSensitivityArm`` (perturbation
columns along one run, for :mod:`rx90.model.seam.bands`), ``SharedStart`` (a state several runs share,
for the speed sweeps of :mod:`rx90.model.seam.speed`); per-parameter tensors:
``parameter_tensors(robot, q0, qd0, qdd0)``, ``LTVModel.with_parameters(robot)``,
``kinematics_hash(robot)``, ``tip_terms(robot, q)``, ``dynamics_terms(model, data, q, qd, qdd)``.

Per-parameter tensors (issue 18). Along a fixed nominal motion the matrices and the nominal
torque are linear in the rigid-body, motor and spring parameters p (the first
``n_rigid`` entries of the parameter vector, thesis 4.20-4.30; friction is not linearised)::

    M0 = sum_k p_k dM0/dp_k,  C0 = sum_k p_k dC0/dp_k,  K0 = sum_k p_k dK0/dp_k,  T0 = sum_k p_k dT0/dp_k,

the same linearity that makes the regressor (4.29) exact. :func:`parameter_tensors` computes the
derivatives at the linearisation points once (Pinocchio's RNEA derivatives with one link
parameter moved by one unit at a time - exact, the map is linear -, the rotor T^T e_k e_k^T T
and the spring's (4.14) terms in closed form); :meth:`LTVModel.with_parameters` contracts them
with another parameter set (an identified or perturbed model) instead of a new preprocessing.
The tip output DF, D²F depends on the kinematics only.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import warnings
import weakref
from typing import Any

import numba
import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from rx90.errors import Rx90Error
from rx90.model.closed_loop.blocks import FR_CT, KIND_SPRING, SP_SCALARS, FRICTION_STATE_ROWS
from rx90.model.closed_loop.kernels import (
    S_MASS, S_VECTORS, S_W_FACTOR, Y_FRICTION, Y_K1, Y_Q, Y_QD, asperity_level, cholesky_solve,
    joint_torques, model_friction, presliding_relax, model_velocities, plant_blocks, controller_tick,
    new_scratch, step_begin, step_end)
from rx90.model.closed_loop import FrictionChange, SimulationResult, TimeSeriesTorque, simulate, time_series_value
from rx90.model.controller.cascade import BUS_WIDTH, KIND_MICRO_INTERPOLATOR, N_JOINTS
from rx90.model.numerics.interpolation import hermite_weights
from rx90.model.arm.robot import Robot
from rx90.model.ltv.discrete import (
    SLOT_FRICTION, WORK_ROWS, block_slots, constant_record_rows, discrete_loop, discretise, fast_path_reason,
    sliding_table)
from rx90.model.ltv.discrete import _hermite_basis, _locate, _nominal_motion, borrowed
from rx90.model.ltv.discrete import kernel_sources_digest as _kernel_sources_digest

#: Default number of linearisation points (thesis 5.4.2).
DEFAULT_POINTS = 300
#: Fraction of the points placed equidistant in the time/arc-length measure; the rest refine.
BASE_FRACTION = 0.5
#: Scales of the refinement indicator: torque error relative to T_max, tip position error [m].
TORQUE_ERROR_SCALE = 1e-3
POSITION_ERROR_SCALE = 1e-6
#: Warn when |dq| exceeds this fraction of the configuration scale of the matrices.
MAX_PERTURBATION_RATIO = 0.02
#: Warn when the second-order tip term exceeds this fraction of the first-order term.
MAX_SECOND_ORDER_RATIO = 0.05
#: Configuration scale [rad] used when the nominal motion does not move (M0 constant).
DEFAULT_CONFIGURATION_SCALE = 1.0
#: Rate [Hz] at which :func:`validity` samples a run (the 1 kHz of the path-error checks).
VALIDITY_RATE_HZ = 1000.0
#: Per LTV model, the driver's set-point tables of its last reference (:attr:`LTVArm.reference_cache`).
_REFERENCE_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
#: Friction parameter sets whose sliding tables an LTV model keeps (:meth:`LTVModel.sliding_friction`).
_SLIDING_KEPT = 8
#: First-order tip displacements below this [m] are not used for the second-order ratio.
_RATIO_FLOOR = 1e-6

#: Tensor fields: name in :attr:`LTVModel.tensors` -> the model field it contracts to.
TENSOR_FIELDS = {"mass": "mass", "damping": "damping", "stiffness": "stiffness", "T0": "T0",
                 "rotor_inertia": "rotor_inertia"}

_ARRAY_FIELDS = ("t", "q0", "qd0", "qdd0", "qddd0", "mass", "damping", "stiffness", "T0", "T0_rate",
                 "T_world_tcp", "tip_twist", "tip_jacobian", "tip_hessian")


class LinearisationWarning(UserWarning):
    """The perturbation grew beyond the range where the linearisation (5.5), (5.11) holds."""


# --------------------------------------------------------------------------------------------
# nominal trajectory


def nominal_hash(t_ref: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray) -> str:
    """SHA-256 (hex) of the nominal trajectory: t_ref (N,) [s], q_ref, qd_ref (N, 6), as float64.

    Ties an LTV file to the reference it was linearised along (a changed seam, speed, radius,
    IK branch or robot geometry changes it).
    """
    digest = hashlib.sha256()
    for name, array in (("t_ref", t_ref), ("q_ref", q_ref), ("qd_ref", qd_ref)):
        a = np.ascontiguousarray(np.asarray(array, dtype="<f8"))
        digest.update(f"{name}{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def n_rigid_parameters(robot: Robot) -> int:
    """Number of leading parameters the LTV matrices depend on (links, motors, spring; no friction)."""
    return robot.n_parameters - len(robot.friction.linear_values)


def _kinematic_parts(robot: Robot) -> list:
    chain = robot.chain
    return [chain.alpha, chain.a, chain.d, chain.theta_offset, chain.T_world_base, chain.T_flange_tool,
            robot.gear_matrix, np.asarray(robot.config.gravity, float)]


def model_hash(robot: Robot) -> str:
    """SHA-256 (hex) of what the LTV matrices depend on: kinematics, gravity, inertias, rotors, spring.

    Friction is left out: it is not linearised (it stays a nonlinear block in the simulation).
    """
    digest = hashlib.sha256(robot.name.encode())
    for part in _kinematic_parts(robot) + [robot.parameters[: n_rigid_parameters(robot)]]:
        digest.update(np.ascontiguousarray(np.asarray(part, dtype="<f8")).tobytes())
    return digest.hexdigest()


def kinematics_hash(robot: Robot) -> str:
    """SHA-256 (hex) of what the per-parameter tensors depend on: kinematics, gear matrix, gravity
    and the names of the rigid parameters (not their values)."""
    digest = hashlib.sha256(robot.name.encode())
    for part in _kinematic_parts(robot):
        digest.update(np.ascontiguousarray(np.asarray(part, dtype="<f8")).tobytes())
    digest.update(",".join(robot.parameter_names[: n_rigid_parameters(robot)]).encode())
    return digest.hexdigest()


class NominalTrajectory:
    """q0(t): the C² cubic spline through the joint set-points, clamped to qd_ref at both ends.

    ``t_ref`` (N,) uniform [s], ``q_ref``, ``qd_ref`` (N, 6) [rad, rad/s]. Before t_ref[0] and
    after t_ref[-1] the set-point is held at rest. ``coefficients`` (4, N-1, 6): per interval
    the cubic c0 x³ + c1 x² + c2 x + c3 in x = t - t_k (scipy's PPoly layout), for the kernels.
    """

    def __init__(self, t_ref: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray):
        t_ref = np.asarray(t_ref, float)
        q_ref = np.asarray(q_ref, float)
        qd_ref = np.asarray(qd_ref, float)
        if q_ref.ndim != 2 or q_ref.shape[1] != N_JOINTS or q_ref.shape[0] < 4:
            raise Rx90Error(f"the nominal trajectory needs q_ref of shape (N >= 4, 6), got {q_ref.shape}",
                            field="q_ref")
        if t_ref.shape != (q_ref.shape[0],) or qd_ref.shape != q_ref.shape:
            raise Rx90Error(f"t_ref {t_ref.shape}, q_ref {q_ref.shape} and qd_ref {qd_ref.shape} do not match",
                            field="t_ref")
        if not (np.all(np.isfinite(t_ref)) and np.all(np.isfinite(q_ref)) and np.all(np.isfinite(qd_ref))):
            raise Rx90Error("the nominal trajectory has non-finite values", field="q_ref")
        steps = np.diff(t_ref)
        period = float(steps.mean())
        if period <= 0 or np.max(np.abs(steps - period)) > 1e-9:
            raise Rx90Error("t_ref must be uniform and increasing", field="t_ref")
        self.t_ref, self.q_ref, self.qd_ref = t_ref, q_ref, qd_ref
        self.period = period
        self.spline = CubicSpline(t_ref, q_ref, axis=0, bc_type=((1, qd_ref[0]), (1, qd_ref[-1])))
        self.coefficients = np.ascontiguousarray(self.spline.c)
        self.sha256 = nominal_hash(t_ref, q_ref, qd_ref)

    @property
    def start(self) -> float:
        return float(self.t_ref[0])

    @property
    def end(self) -> float:
        return float(self.t_ref[-1])

    def knot_jerks(self, index: np.ndarray) -> np.ndarray:
        """q⃛0 at set-point knots ``index`` (n,) from the left and from the right, (n, 2, 6) [rad/s³].

        The spline is C² (q⃛0 jumps at the knots); at the first and last knot both sides are the
        inner one's.
        """
        index = np.asarray(index, int)
        jerk = 6.0 * self.coefficients[0]  # (N - 1, 6): q⃛0 on each interval
        left = jerk[np.clip(index - 1, 0, jerk.shape[0] - 1)]
        right = jerk[np.clip(index, 0, jerk.shape[0] - 1)]
        return np.stack([left, right], axis=1)

    def motion(self, t: np.ndarray, derivatives: int = 3) -> list[np.ndarray]:
        """[q0, qd0, qdd0, qddd0][: derivatives + 1] at times t (n,), each (n, 6); held outside."""
        t = np.atleast_1d(np.asarray(t, float))
        inside = np.clip(t, self.start, self.end)
        out = [self.spline(inside, nu) for nu in range(derivatives + 1)]
        outside = (t < self.start) | (t > self.end)
        if np.any(outside):
            out[0][t < self.start] = self.q_ref[0]
            out[0][t > self.end] = self.q_ref[-1]
            for d in out[1:]:
                d[outside] = 0.0
        return out


# --------------------------------------------------------------------------------------------
# linearisation along the trajectory


def _hermite(grid: np.ndarray, values: np.ndarray, rates: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of ``values`` (n, ...) at t; held outside.

    ``rates``: time derivatives, (n, ...) or one-sided (n, 2, ...) ([:, 0] from the left, [:, 1]
    from the right): interval i uses the right rate at node i and the left rate at node i + 1.
    """
    t = np.clip(np.asarray(t, float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, grid.size - 2)
    if rates.ndim == values.ndim + 1:
        rate_start, rate_end = rates[i, 1], rates[i + 1, 0]
    else:
        rate_start, rate_end = rates[i], rates[i + 1]
    dt = grid[i + 1] - grid[i]
    s = (t - grid[i]) / dt
    h00, h10, h01, h11 = (w.reshape(w.shape + (1,) * (values.ndim - 1)) for w in hermite_weights(s))
    dts = dt.reshape(dt.shape + (1,) * (values.ndim - 1))
    return h00 * values[i] + h10 * dts * rate_start + h01 * values[i + 1] + h11 * dts * rate_end


def _linear(grid: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (n, ...) at t; held outside."""
    t = np.clip(np.asarray(t, float), grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, grid.size - 2)
    w = ((t - grid[i]) / (grid[i + 1] - grid[i])).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - w) * values[i] + w * values[i + 1]


def _linearise_points(robot: Robot, nominal: NominalTrajectory, index: np.ndarray) -> dict[str, np.ndarray]:
    """Nominal motion, (5.4) torque and (5.5), (5.11) matrices at the set-point knots ``index`` (n,)."""
    index = np.asarray(index, int)
    times = nominal.t_ref[index]
    q0, qd0, qdd0 = nominal.motion(times, 2)
    qddd0 = nominal.knot_jerks(index)
    n = times.size
    out = {"t": times, "q0": q0, "qd0": qd0, "qdd0": qdd0, "qddd0": qddd0,
           "mass": np.empty((n, 6, 6)), "damping": np.empty((n, 6, 6)), "stiffness": np.empty((n, 6, 6)),
           "T0": np.empty((n, 6)), "T0_rate": np.empty((n, 2, 6)), "T_world_tcp": np.empty((n, 4, 4)),
           "tip_twist": np.empty((n, 6)), "tip_jacobian": np.empty((n, 6, 6)), "tip_hessian": np.empty((n, 6, 6, 6))}
    for k in range(n):
        lin = robot.linearise(q0[k], qd0[k], qdd0[k])
        out["mass"][k] = lin.mass
        out["damping"][k] = lin.damping
        out["stiffness"][k] = lin.stiffness
        out["T0"][k] = lin.tau0
        # d/dt T(q0, qd0, qdd0) = (dT/dq) qd0 + (dT/dqd) qdd0 + (dT/dqdd) qddd0, from either side
        smooth = lin.stiffness @ qd0[k] + lin.damping @ qdd0[k]
        out["T0_rate"][k] = smooth + qddd0[k] @ lin.mass.T
        out["T_world_tcp"][k] = lin.T_world_tcp
        out["tip_twist"][k] = lin.tip_jacobian @ qd0[k]
        out["tip_jacobian"][k] = lin.tip_jacobian
        out["tip_hessian"][k] = lin.tip_hessian
    return out


def dynamics_terms(model, data, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
    """(dT/dq, dT/dqd, M, T) of the rigid arm (no rotor, spring, friction) at one state, by
    Pinocchio's analytical RNEA derivatives (thesis 5.3-5.5): [N·m/rad], [N·m·s/rad], [kg·m²], [N·m]."""
    dtau_dq, dtau_dv, mass = pin.computeRNEADerivatives(model, data, q, qd, qdd)
    return np.array(dtau_dq), np.array(dtau_dv), np.array(mass), np.array(data.tau)


def tip_terms(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tip pose, DF and D²F at each of q (n, 6): (n, 4, 4) [m], (n, 6, 6) [m/rad], (n, 6, 6, 6) [m/rad²].

    The first and second geometric transfer functions of thesis (4.5a), (4.6), as
    :meth:`Robot.tip_derivatives` computes them (D²F[:3, i, j] = z_min(i,j) x DF_v[:, max(i,j)],
    D²F[3:, i, j] = z_i x z_j for i < j), vectorised over the joint pairs.
    """
    q = np.atleast_2d(np.asarray(q, float))
    n = q.shape[0]
    lo = np.minimum.outer(np.arange(N_JOINTS), np.arange(N_JOINTS))
    hi = np.maximum.outer(np.arange(N_JOINTS), np.arange(N_JOINTS))
    upper = np.triu(np.ones((N_JOINTS, N_JOINTS), bool), 1)
    J = np.empty((n, 6, N_JOINTS))
    axes = np.empty((n, N_JOINTS, 3))
    model, data, frame = robot.model, robot.data, robot.tcp_frame
    for k in range(n):
        pin.computeJointJacobians(model, data, q[k])
        pin.updateFramePlacements(model, data)
        J[k] = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        for j in range(N_JOINTS):
            axes[k, j] = data.oMi[j + 1].rotation[:, 2]
    H = np.zeros((n, 6, N_JOINTS, N_JOINTS))
    linear = np.swapaxes(J[:, :3, :], 1, 2)  # (n, joint, 3)
    H[:, :3] = np.moveaxis(np.cross(axes[:, lo], linear[:, hi]), -1, 1)
    H[:, 3:] = np.moveaxis(np.cross(axes[:, :, None, :], axes[:, None, :, :]) * upper[None, ..., None], -1, 1)
    return robot.fk(q), J, H


def parameter_tensors(robot: Robot, q0: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray) -> dict[str, np.ndarray]:
    """Derivatives of M0, C0, K0, T0^(N) (5.4), (5.5) and of T^T J^(m) T with respect to the parameters.

    At n states (q0, qd0, qdd0) (n, 6): ``mass``, ``damping``, ``stiffness`` (n, 6, 6, P), ``T0``
    (n, 6, P), ``rotor_inertia`` (6, 6, P), P = :func:`n_rigid_parameters` (the link, motor and
    spring parameters in the DESIGN.md order; friction is not linearised). Units: those of the
    matrices per unit of the parameter. Contracting with p (``tensor @ p``) gives the matrices of
    a robot with parameters p exactly (they are linear in p, thesis 4.29):

    * links: Pinocchio's RNEA derivatives with the link's ten parameters moved by one unit each,
      minus those without (linear, so the difference is exact; a massless link gets a unit mass
      at its origin in both, which cancels);
    * motors Jm_k: T^T e_k e_k^T T (rotor inertia, 2.5) in M0 and its torque in T0;
    * spring (4.14): sigma0 -> (de_c/dq2, d²e_c/dq2²), k_c -> (e_c de_c/dq2, (de_c/dq2)² + e_c d²e_c/dq2²)
      in T0 and K0 of joint 2; a gas spring's k_gas_scale -> (tau_gas, dtau_gas/dq2).
    """
    q0, qd0, qdd0 = (np.atleast_2d(np.asarray(x, float)) for x in (q0, qd0, qdd0))
    n = q0.shape[0]
    P = n_rigid_parameters(robot)
    out = {"mass": np.zeros((n, 6, 6, P)), "damping": np.zeros((n, 6, 6, P)), "stiffness": np.zeros((n, 6, 6, P)),
           "T0": np.zeros((n, 6, P)), "rotor_inertia": np.zeros((6, 6, P))}
    model = robot.model.copy()
    data = model.createData()
    p = robot.parameters

    def terms() -> list[np.ndarray]:
        rows = [dynamics_terms(model, data, q0[k], qd0[k], qdd0[k]) for k in range(n)]
        return [np.stack(part) for part in zip(*rows)]

    for j in range(N_JOINTS):
        original = model.inertias[j + 1]
        base = p[10 * j: 10 * j + 10].copy()
        if base[0] <= 0.0:
            base[0] = 1.0
        model.inertias[j + 1] = robot._inertia_in_joint_frame(j, base)
        reference = terms()
        for i in range(10):
            unit = base.copy()
            unit[i] += 1.0
            model.inertias[j + 1] = robot._inertia_in_joint_frame(j, unit)
            moved = terms()
            col = 10 * j + i
            out["stiffness"][..., col], out["damping"][..., col], out["mass"][..., col], out["T0"][..., col] = (
                a - b for a, b in zip(moved, reference))
        model.inertias[j + 1] = original
    gear = robot.gear_matrix
    col = 10 * N_JOINTS
    for k in range(N_JOINTS):
        rotor = np.outer(gear[k], gear[k])
        out["rotor_inertia"][..., col + k] = rotor
        out["mass"][..., col + k] = rotor
        out["T0"][..., col + k] = qdd0 @ rotor.T
    if robot.spring_kind == "gas":
        col += N_JOINTS
        gas_torque, _, gas_stiffness = robot.gas_spring_terms(q0[:, 1])
        out["T0"][:, 1, col] = gas_torque
        out["stiffness"][:, 1, 1, col] = gas_stiffness
    elif robot.has_spring:
        col += N_JOINTS
        length, dlength, ddlength = robot._spring_length(q0[:, 1])
        length, dlength, ddlength = (np.asarray(x, float).reshape(n) for x in (length, dlength, ddlength))
        elongation = length - robot.spring_reference_length
        out["T0"][:, 1, col] = dlength
        out["T0"][:, 1, col + 1] = elongation * dlength
        out["stiffness"][:, 1, 1, col] = ddlength
        out["stiffness"][:, 1, 1, col + 1] = dlength**2 + elongation * ddlength
    return out


def contract(tensors: dict[str, np.ndarray], p_rigid: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray,
             qddd0: np.ndarray) -> dict[str, np.ndarray]:
    """M0, C0, K0, T0, rotor inertia and the one-sided dT0/dt for parameters ``p_rigid`` (P,)."""
    p_rigid = np.asarray(p_rigid, float)
    out = {name: tensors[name] @ p_rigid for name in TENSOR_FIELDS}
    smooth = np.einsum("nij,nj->ni", out["stiffness"], qd0) + np.einsum("nij,nj->ni", out["damping"], qdd0)
    out["T0_rate"] = smooth[:, None, :] + np.einsum("nij,nsj->nsi", out["mass"], qddd0)
    return out


def _base_knots(nominal: NominalTrajectory, n_base: int) -> np.ndarray:
    """Knots nearest to n_base instants equidistant in m(t) = (t/T + s(t)/S) / 2 (s: arc length of q0)."""
    t = nominal.t_ref
    speed = np.linalg.norm(nominal.motion(t, 1)[1], axis=1)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    measure = (t - t[0]) / (t[-1] - t[0])
    if arc[-1] > 1e-12:
        measure = 0.5 * measure + 0.5 * arc / arc[-1]
    times = np.interp(np.linspace(0.0, 1.0, n_base), measure, t)
    return np.unique(np.round((times - t[0]) / nominal.period).astype(int).clip(0, t.size - 1))


class _ExactNominal:
    """Exact T0^(N) = inverse dynamics of q0(t) (no friction) and tip position fk(q0(t)).

    At the check instants: the set-point knots and half-way between them (fine sample 2k is
    knot k).
    """

    def __init__(self, robot: Robot, nominal: NominalTrajectory):
        t = nominal.t_ref
        self.t = np.empty(2 * t.size - 1)
        self.t[0::2] = t
        self.t[1::2] = 0.5 * (t[1:] + t[:-1])
        q, qd, qdd = nominal.motion(self.t, 2)
        self.torque = robot.inverse_dynamics(q, qd, qdd, friction=False)
        self.position = robot.fk(q)[:, :3, 3]
        self.torque_scale = TORQUE_ERROR_SCALE * np.maximum(np.asarray(robot.max_joint_torque, float), 1e-9)

    def interval_error(self, a: dict, b: dict) -> float:
        """Largest normalised cubic-interpolation error of T0 and x0 strictly between two knots a, b.

        -1 for adjacent knots (an interval that cannot be split).
        """
        if b["index"] - a["index"] < 2:
            return -1.0
        inside = slice(2 * a["index"] + 1, 2 * b["index"])
        t = self.t[inside]
        grid = np.array([a["t"], b["t"]])
        torque = _hermite(grid, np.stack([a["T0"], b["T0"]]), np.stack([a["T0_rate"], b["T0_rate"]]), t)
        position = _hermite(grid, np.stack([a["x"], b["x"]]), np.stack([a["v"], b["v"]]), t)
        e_torque = np.max(np.abs(torque - self.torque[inside]) / self.torque_scale)
        e_position = np.max(np.linalg.norm(position - self.position[inside], axis=1)) / POSITION_ERROR_SCALE
        return float(max(e_torque, e_position))


def linearisation_times(robot: Robot, nominal: NominalTrajectory, n_points: int = DEFAULT_POINTS) -> np.ndarray:
    """The n instants t_i [s] at which to linearise: set-point knots, the first and the last included.

    ``BASE_FRACTION`` of them nearest to equidistant in the time/arc-length measure of
    :func:`_base_knots`; the rest by repeatedly splitting (at the middle knot) the interval whose
    cubic interpolants of T0^(N) (relative to ``TORQUE_ERROR_SCALE`` T_max) and x0^(E) (relative
    to ``POSITION_ERROR_SCALE``) deviate most from the exact values. Points sit on knots because
    the nominal spline is C² only: dT0/dt jumps there, and each point keeps both one-sided rates.
    """
    return _refined_points(robot, nominal, n_points)["t"]


def _refined_points(robot: Robot, nominal: NominalTrajectory, n_points: int) -> dict[str, np.ndarray]:
    n_points = int(n_points)
    n_knots = nominal.t_ref.size
    if not 4 <= n_points <= n_knots:
        raise Rx90Error(f"need between 4 and {n_knots} linearisation points (one per set-point at most), "
                        f"got {n_points}", field="points")
    base = _base_knots(nominal, max(2, int(round(BASE_FRACTION * n_points))))
    base = np.unique(np.concatenate([[0, n_knots - 1], base]))

    def linearised(index: np.ndarray) -> list[dict]:
        data = _linearise_points(robot, nominal, index)
        points = [{k: v[i] for k, v in data.items()} for i in range(index.size)]
        for p, i in zip(points, index):
            p["index"] = int(i)
            p["x"], p["v"] = p["T_world_tcp"][:3, 3], p["tip_twist"][:3]
        return points

    points = linearised(base)
    exact = _ExactNominal(robot, nominal)
    errors = [exact.interval_error(points[i], points[i + 1]) for i in range(len(points) - 1)]
    while len(points) < n_points:
        worst = int(np.argmax(errors))
        if errors[worst] <= 0.0:  # nothing left to resolve: split the longest splittable interval
            gaps = np.diff([p["index"] for p in points])
            worst = int(np.argmax(gaps))
        a, b = points[worst], points[worst + 1]
        new = linearised(np.array([(a["index"] + b["index"]) // 2]))[0]
        points.insert(worst + 1, new)
        errors[worst : worst + 1] = [exact.interval_error(a, new), exact.interval_error(new, b)]
    return {k: np.stack([p[k] for p in points]) for k in _ARRAY_FIELDS}


# --------------------------------------------------------------------------------------------
# the LTV model


@dataclasses.dataclass(eq=False)
class LTVModel:
    """Linearisations along a nominal trajectory, thesis (5.4)-(5.13); arrays over the n points.

    ``t`` (n,) [s] (set-point knots); nominal motion ``q0, qd0, qdd0`` (n, 6) [rad, rad/s, rad/s²]
    and ``qddd0`` (n, 2, 6) [rad/s³] from the left and from the right of each knot;
    ``mass`` M0, ``damping`` C0, ``stiffness`` K0 + N0 + G0 (n, 6, 6) [kg·m², N·m·s/rad, N·m/rad];
    ``T0`` nominal net joint torque T0^(N) (5.4) (n, 6) [N·m] and ``T0_rate`` its time derivative
    (n, 2, 6) [N·m/s] from the left and from the right; ``T_world_tcp`` x0^(E) (n, 4, 4) [m] and
    ``tip_twist`` its rate DF qd0 (n, 6)
    [m/s, rad/s]; ``tip_jacobian`` DF (n, 6, 6), ``tip_hessian`` D²F (n, 6, 6, 6) [m/rad, m/rad²].
    ``rotor_inertia`` T^T J^(m) T (6, 6) [kg·m²], the part of M0 the engine's arm block carries;
    ``nominal`` the trajectory they belong to; ``model_sha256`` the robot model's hash.
    ``shared_start`` (optional): a :class:`SharedStart` its runs may start from.
    ``tensors`` (optional, :func:`parameter_tensors`): the derivatives of mass, damping,
    stiffness, T0 and rotor_inertia with respect to the ``parameter_names`` (last axis), valid for
    robots of ``kinematics_sha256`` (:func:`kinematics_hash`); see :meth:`with_parameters`.
    """

    t: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    qdd0: np.ndarray
    qddd0: np.ndarray
    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    T0: np.ndarray
    T0_rate: np.ndarray
    T_world_tcp: np.ndarray
    tip_twist: np.ndarray
    tip_jacobian: np.ndarray
    tip_hessian: np.ndarray
    rotor_inertia: np.ndarray
    nominal: NominalTrajectory
    model_sha256: str
    robot_name: str = ""
    tensors: dict | None = dataclasses.field(default=None, repr=False)
    kinematics_sha256: str = ""
    parameter_names: tuple = ()
    shared_start: "SharedStart | None" = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def n_points(self) -> int:
        return int(self.t.size)

    @property
    def nominal_sha256(self) -> str:
        return self.nominal.sha256

    # ------------------------------------------------------------------ state space (5.7)-(5.13)
    @functools.cached_property
    def A_ss(self) -> np.ndarray:
        """(n, 12, 12) [[0, I], [-M0^-1 K, -M0^-1 C0]], thesis (5.9)."""
        n = self.n_points
        A = np.zeros((n, 12, 12))
        A[:, :6, 6:] = np.eye(6)
        A[:, 6:, :6] = -np.linalg.solve(self.mass, self.stiffness)
        A[:, 6:, 6:] = -np.linalg.solve(self.mass, self.damping)
        return A

    @functools.cached_property
    def B_ss(self) -> np.ndarray:
        """(n, 12, 6) [[0], [M0^-1]] [1/(kg·m²)], thesis (5.10)."""
        B = np.zeros((self.n_points, 12, 6))
        B[:, 6:, :] = np.linalg.inv(self.mass)
        return B

    @functools.cached_property
    def C_ss(self) -> np.ndarray:
        """(n, 6, 12) [DF 0], thesis (5.12)."""
        C = np.zeros((self.n_points, 6, 12))
        C[:, :, :6] = self.tip_jacobian
        return C

    @functools.cached_property
    def G_ss(self) -> np.ndarray:
        """(n, 6, 12, 12) [[D²F, 0], [0, 0]], thesis (5.13): y = C x + 1/2 (G x) x."""
        G = np.zeros((self.n_points, 6, 12, 12))
        G[:, :, :6, :6] = self.tip_hessian
        return G

    # ------------------------------------------------------------------ interpolation
    def interpolate(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """M0, C0, K0 (linear) and T0^(N), x0^(E) position (cubic Hermite) at times t (thesis 5.3)."""
        t = np.atleast_1d(np.asarray(t, float))
        return {
            "mass": _linear(self.t, self.mass, t),
            "damping": _linear(self.t, self.damping, t),
            "stiffness": _linear(self.t, self.stiffness, t),
            "T0": _hermite(self.t, self.T0, self.T0_rate, t),
            "tcp_position": _hermite(self.t, self.T_world_tcp[:, :3, 3], self.tip_twist[:, :3], t),
        }

    def tip_output(self, t: np.ndarray, q: np.ndarray) -> dict[str, np.ndarray]:
        """TCP pose from the LTV output equation (5.11)-(5.13) for arm positions q (n, 6) at t (n,).

        x^(E) = x0^(E)(t) + DF dq + 1/2 (D²F dq) dq with dq = q - q0(t); position cubic, rotation
        R = exp(theta) R0(t), theta the angular part. Returns ``T_world_tcp`` (n, 4, 4) and, per
        sample, ``dq`` (n, 6) and the norms of the first- and second-order position terms [m].
        """
        t = np.ascontiguousarray(np.asarray(t, float))
        order = np.argsort(t, kind="stable")
        dq = np.asarray(q, float) - self.nominal.motion(t, 0)[0]
        pose = np.empty((t.size, 4, 4))
        norms = np.empty((t.size, 2))
        _tip_output_kernel(self.t, np.ascontiguousarray(self.T_world_tcp), np.ascontiguousarray(self.tip_twist),
                           np.ascontiguousarray(self.tip_jacobian), np.ascontiguousarray(self.tip_hessian),
                           t, np.ascontiguousarray(dq), order.astype(np.int64), pose, norms, np.zeros((5, 6)))
        return {"T_world_tcp": pose, "dq": dq, "first_order": norms[:, 0], "second_order": norms[:, 1]}

    @functools.cached_property
    def configuration_scale(self) -> float:
        """Joint-angle scale [rad] over which M0 changes by 100 %: min |dq0|_inf ||M|| / ||dM|| along the path."""
        dq0 = np.abs(np.diff(self.q0, axis=0)).max(axis=1)
        dM = np.linalg.norm(np.diff(self.mass, axis=0), axis=(1, 2))
        M = np.linalg.norm(self.mass[:-1], axis=(1, 2))
        moving = (dq0 > 1e-4) & (dM > 0)
        if not np.any(moving):
            return DEFAULT_CONFIGURATION_SCALE
        return float(np.min(dq0[moving] * M[moving] / dM[moving]))

    def with_parameters(self, robot: Robot) -> "LTVModel":
        """This linearisation for ``robot``'s parameters by contracting the per-parameter tensors.

        Same nominal trajectory, points and tip output; M0, C0, K0, T0^(N), dT0/dt and the rotor
        inertia of ``robot`` (exact: they are linear in the parameters). Refused (Rx90Error) when
        the model has no tensors or ``robot`` has other kinematics, gravity or parameter names.
        """
        if self.tensors is None:
            raise Rx90Error("this LTV model has no per-parameter tensors: preprocess again to use other parameters",
                            field="tensors")
        if kinematics_hash(robot) != self.kinematics_sha256:
            raise Rx90Error("the per-parameter tensors belong to another robot (kinematics, gear matrix, gravity or "
                            "parameter names differ): preprocess again", field="kinematics_sha256")
        if model_hash(robot) == self.model_sha256:
            return self
        values = contract(self.tensors, robot.parameters[: n_rigid_parameters(robot)], self.qd0, self.qdd0, self.qddd0)
        return dataclasses.replace(self, **{TENSOR_FIELDS[k]: v for k, v in values.items() if k in TENSOR_FIELDS},
                                   T0_rate=values["T0_rate"], model_sha256=model_hash(robot))

    def arm(self, extra_torque: TimeSeriesTorque | FrictionChange | None = None,
            scheme: str = "discrete") -> "LTVArm":
        """The LTV arm block for :func:`rx90.model.closed_loop.simulate` (``arm=``), optionally
        with a time-indexed extra torque T^(x) (:class:`~rx90.model.closed_loop.TimeSeriesTorque`) and/or a
        change of the friction block (:class:`~rx90.model.closed_loop.FrictionChange`); ``scheme``
        see :class:`LTVArm`."""
        return LTVArm(self, extra_torque, scheme=scheme)

    def discretisation(self, h: float) -> dict[str, np.ndarray]:
        """The zero-order-hold discretisation over h [s] per segment (:func:`rx90.model.ltv.discrete.discretise`),
        computed once per model and period."""
        kept = self.__dict__.setdefault("_discretisation", {})
        if float(h) not in kept:
            kept[float(h)] = discretise(self.t, self.mass, self.damping, self.stiffness, float(h))
        return kept[float(h)]

    def sliding_friction(self, friction_params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The friction block's models linearised along this nominal motion (the discrete loop's
        ``sliding`` and ``usable`` tables, :func:`rx90.model.ltv.discrete.sliding_table`) for the block's
        parameter rows ``friction_params``; kept per parameter set (the last few), read-only."""
        kept = self.__dict__.setdefault("_sliding_friction", {})
        pf = np.ascontiguousarray(friction_params, float)
        key = (pf.shape, pf.tobytes())
        if key not in kept:
            n_knots = self.nominal.coefficients.shape[1] + 1
            sliding = np.zeros((n_knots, 4, BUS_WIDTH))
            usable = np.zeros((n_knots - 1, BUS_WIDTH), np.int8)
            sliding_table(pf, np.ascontiguousarray(self.nominal.coefficients), float(self.nominal.start),
                          float(self.nominal.period), n_knots, sliding, usable)
            sliding.flags.writeable = usable.flags.writeable = False
            while len(kept) >= _SLIDING_KEPT:
                kept.pop(next(iter(kept)))
            kept[key] = (sliding, usable)
        return kept[key]

    # ------------------------------------------------------------------ arrays (for the ltv/2 file)
    def to_arrays(self) -> dict[str, Any]:
        """Nested arrays of the ltv/2 layout (see :mod:`rx90.pipeline.preprocess`)."""
        return {
            "grid": {"t": self.t},
            "nominal": {"q0": self.q0, "qd0": self.qd0, "qdd0": self.qdd0, "qddd0": self.qddd0, "T0": self.T0,
                        "T0_rate": self.T0_rate, "T_world_tcp": self.T_world_tcp, "tip_twist": self.tip_twist},
            "matrices": {"M0": self.mass, "C0": self.damping, "K0": self.stiffness,
                         "rotor_inertia": self.rotor_inertia},
            "output": {"DF": self.tip_jacobian, "D2F": self.tip_hessian},
            "state_space": {"A": self.A_ss, "B": self.B_ss, "C": self.C_ss, "G": self.G_ss},
            "reference": {"t_ref": self.nominal.t_ref, "q_ref": self.nominal.q_ref, "qd_ref": self.nominal.qd_ref},
        } | ({} if self.tensors is None else {"tensors": {
            "M0": self.tensors["mass"], "C0": self.tensors["damping"], "K0": self.tensors["stiffness"],
            "T0": self.tensors["T0"], "rotor_inertia": self.tensors["rotor_inertia"],
            "parameter_names": np.array(self.parameter_names)}})

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any], *, model_sha256: str, robot_name: str = "",
                    kinematics_sha256: str = "") -> "LTVModel":
        """Rebuild from :meth:`to_arrays`' layout, checking shapes, finiteness and the grid."""
        try:
            ref = arrays["reference"]
            nominal = NominalTrajectory(ref["t_ref"], ref["q_ref"], ref["qd_ref"])
            nom, mat, out = arrays["nominal"], arrays["matrices"], arrays["output"]
            fields = {"t": arrays["grid"]["t"], "q0": nom["q0"], "qd0": nom["qd0"], "qdd0": nom["qdd0"],
                      "qddd0": nom["qddd0"], "mass": mat["M0"], "damping": mat["C0"], "stiffness": mat["K0"],
                      "T0": nom["T0"], "T0_rate": nom["T0_rate"], "T_world_tcp": nom["T_world_tcp"],
                      "tip_twist": nom["tip_twist"], "tip_jacobian": out["DF"], "tip_hessian": out["D2F"],
                      "rotor_inertia": mat["rotor_inertia"]}
        except (KeyError, TypeError) as exc:
            raise Rx90Error(f"the LTV data lack {exc}", field="ltv") from None
        fields = {k: np.ascontiguousarray(np.asarray(v, float)) for k, v in fields.items()}
        n = fields["t"].shape[0] if fields["t"].ndim == 1 else -1
        shapes = {"t": (n,), "q0": (n, 6), "qd0": (n, 6), "qdd0": (n, 6), "qddd0": (n, 2, 6), "mass": (n, 6, 6),
                  "damping": (n, 6, 6), "stiffness": (n, 6, 6), "T0": (n, 6), "T0_rate": (n, 2, 6),
                  "T_world_tcp": (n, 4, 4), "tip_twist": (n, 6), "tip_jacobian": (n, 6, 6), "tip_hessian": (n, 6, 6, 6),
                  "rotor_inertia": (6, 6)}
        for k, shape in shapes.items():
            if n < 2 or fields[k].shape != shape:
                raise Rx90Error(f"{k} has shape {fields[k].shape}, expected {shape}", field=k)
            if not np.all(np.isfinite(fields[k])):
                raise Rx90Error(f"{k} has non-finite values", field=k)
        if np.any(np.diff(fields["t"]) <= 0):
            raise Rx90Error("the linearisation instants are not increasing", field="grid/t")
        tensors, names = None, ()
        if "tensors" in arrays:
            raw = arrays["tensors"]
            try:
                names = tuple(str(x.decode() if isinstance(x, bytes) else x) for x in np.asarray(raw["parameter_names"]).ravel())
                tensors = {"mass": raw["M0"], "damping": raw["C0"], "stiffness": raw["K0"], "T0": raw["T0"],
                           "rotor_inertia": raw["rotor_inertia"]}
            except (KeyError, TypeError) as exc:
                raise Rx90Error(f"the per-parameter tensors lack {exc}", field="tensors") from None
            P = len(names)
            tensor_shapes = {"mass": (n, 6, 6, P), "damping": (n, 6, 6, P), "stiffness": (n, 6, 6, P), "T0": (n, 6, P),
                             "rotor_inertia": (6, 6, P)}
            for k, shape in tensor_shapes.items():
                tensors[k] = np.ascontiguousarray(np.asarray(tensors[k], float))
                if P == 0 or tensors[k].shape != shape:
                    raise Rx90Error(f"tensors/{k} has shape {tensors[k].shape}, expected {shape}", field=f"tensors/{k}")
                if not np.all(np.isfinite(tensors[k])):
                    raise Rx90Error(f"tensors/{k} has non-finite values", field=f"tensors/{k}")
        return cls(**fields, nominal=nominal, model_sha256=model_sha256, robot_name=robot_name, tensors=tensors,
                   kinematics_sha256=kinematics_sha256, parameter_names=names)


def linearise_trajectory(robot: Robot, *, t_ref: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray,
                         n_points: int = DEFAULT_POINTS, tensors: bool = False,
                         times: np.ndarray | None = None) -> LTVModel:
    """Preprocessing stage of the perturbation method (thesis 5.3): linearise at ``n_points`` instants.

    The nominal trajectory is the reference (t_ref (N,) [s], q_ref, qd_ref (N, 6) [rad, rad/s]);
    see :func:`linearisation_times` for where, or give the set-point instants ``times`` [s]
    (e.g. another model's grid). Cost: n x (RNEA derivatives + crba + tip derivatives).
    ``tensors``: also the per-parameter tensors (:func:`parameter_tensors`, about 66 RNEA
    derivative calls per point), so that :meth:`LTVModel.with_parameters` works.
    """
    nominal = NominalTrajectory(t_ref, q_ref, qd_ref)
    if times is None:
        points = _refined_points(robot, nominal, n_points)
    else:
        index = np.round((np.asarray(times, float) - nominal.start) / nominal.period).astype(int)
        if index.size < 2 or np.any(np.diff(index) <= 0) or index[0] < 0 or index[-1] >= nominal.t_ref.size \
                or np.max(np.abs(nominal.t_ref[index] - times)) > 1e-9:
            raise Rx90Error("linearisation instants must be increasing set-point times of this reference", field="times")
        points = {k: v for k, v in _linearise_points(robot, nominal, index).items() if k in _ARRAY_FIELDS}
    model = LTVModel(**points, rotor_inertia=robot.rotor_inertia(), nominal=nominal, model_sha256=model_hash(robot),
                     robot_name=robot.name, kinematics_sha256=kinematics_hash(robot))
    if tensors:
        model.tensors = parameter_tensors(robot, model.q0, model.qd0, model.qdd0)
        model.parameter_names = tuple(robot.parameter_names[: n_rigid_parameters(robot)])
    return model


# --------------------------------------------------------------------------------------------
# numba kernels: interpolation, LTV inverse dynamics, the time loop, the tip output


@numba.njit(cache=True)
def ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period, q_start,
                    q_end, i, t, matrices, vectors):
    """The LTV terms at time t [s] in grid interval i (thesis 5.3, clamped outside the grid).

    ``matrices`` (3, 6, 6) <- M0, C0, K0 (linear); ``vectors`` (4, 6) <- q0, qd0, qdd0 (the
    nominal spline) and T0^(N) (cubic Hermite on T0 and the one-sided dT0/dt, ``torque_rate``
    (n, 2, 6): the right rate at grid[i], the left rate at grid[i + 1]).
    """
    _nominal_motion(coef, knot_start, knot_period, q_start, q_end, t, vectors)
    s, h00, h10, h01, h11 = _hermite_basis(grid, i, t)
    r = 1.0 - s
    for a in range(N_JOINTS):
        vectors[3, a] = (h00 * torque[i, a] + h10 * torque_rate[i, 1, a] + h01 * torque[i + 1, a]
                         + h11 * torque_rate[i + 1, 0, a])
        for b in range(N_JOINTS):
            matrices[0, a, b] = r * mass[i, a, b] + s * mass[i + 1, a, b]
            matrices[1, a, b] = r * damping[i, a, b] + s * damping[i + 1, a, b]
            matrices[2, a, b] = r * stiffness[i, a, b] + s * stiffness[i + 1, a, b]


@numba.njit(cache=True)
def ltv_inverse_dynamics(matrices, vectors, q, qd, qdd, rotor, tau):
    """LTV inverse dynamics (5.5) in absolute coordinates, minus the rotor term the engine adds [N·m].

    tau = T0 + M0 (qdd - qdd0) + C0 (qd - qd0) + K0 (q - q0) - rotor qdd with the terms of
    :func:`ltv_interpolate`: the stand-in for Pinocchio's rnea in the ROS2 stages
    (:func:`rx90.model.closed_loop.step_begin`, :func:`~rx90.model.closed_loop.step_end`).
    """
    for a in range(N_JOINTS):
        total = vectors[3, a]
        for b in range(N_JOINTS):
            total += (matrices[0, a, b] * (qdd[b] - vectors[2, b]) + matrices[1, a, b] * (qd[b] - vectors[1, b])
                      + matrices[2, a, b] * (q[b] - vectors[0, b]) - rotor[a, b] * qdd[b])
        tau[a] = total


def _make_ltv_loop(engine_digest: int):
    @numba.njit(cache=True)
    def ltv_loop(n_ticks, h, t_start, substeps, ticking, bus, ports, params, states, schedule, table, noise_table,
                 scratch, record, record_rows, grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start,
                 knot_period, q_start, q_end, rotor, extra_row, extra_t0, extra_dt, extra_values, k_first, k_stop):
        """The fixed-step loop with the LTV arm; returns (last sample, tripped joint or -1).

        Ticks ``k_first`` .. the end, the state (bus, states) being that at tick ``k_first``; with
        0 <= ``k_stop`` < n_ticks - 1 it pauses before tick ``k_stop`` and returns (k_stop, -2) (the
        state then is that at tick k_stop: :class:`SharedStart`).

        ``extra_row`` >= 0: the bus row of the extra torque T^(x), set at each stage from the
        uniform table ``extra_values`` (n, 6) at ``extra_t0 + i extra_dt`` (:func:`time_series_value`,
        the same as :class:`~rx90.model.closed_loop.TimeSeriesTorque` on the nonlinear arm).

        Per step: the engine's controller tick and ROS2 stages with M0(t) - rotor for crba and
        :func:`ltv_inverse_dynamics` for rnea; the stage-2 interpolation (at t + h) is the next
        step's stage-1 one. ``rotor`` = T^T J^(m) T, the full rotor inertia inside M0 and T0: it
        is taken out, and the engine adds back the arm block's own rotor rows.
        """
        if engine_digest < 0:  # never: keeps the engine digest in the closure (cache key)
            return -1, -1
        arm = plant_blocks(schedule)[0]
        q = states[arm, 0]
        v = states[arm, 1]
        Y = scratch[S_VECTORS]
        matrices = np.zeros((3, N_JOINTS, N_JOINTS))
        vectors = np.zeros((4, N_JOINTS))
        mass_pin = np.zeros((N_JOINTS, N_JOINTS))
        bias = np.zeros(N_JOINTS)
        tau_stage = np.zeros(N_JOINTS)
        zero = np.zeros(N_JOINTS)
        hs = h / substeps
        last = n_ticks - 1
        t_first = t_start + k_first * h  # the same number as the stage-2 time of the tick before
        cursor = _locate(grid, t_first, 0)
        ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period, q_start,
                        q_end, cursor, t_first, matrices, vectors)
        for k in range(k_first, last + 1):
            if k == k_stop:
                return k, -2
            for s in range(substeps):
                # stage 1 at t = t(k, s): the interpolation is already in matrices, vectors
                for a in range(N_JOINTS):
                    for b in range(N_JOINTS):
                        mass_pin[a, b] = matrices[0, a, b] - rotor[a, b]
                ltv_inverse_dynamics(matrices, vectors, q, v, zero, rotor, bias)
                if extra_row >= 0:
                    bus[extra_row, :N_JOINTS] = time_series_value(extra_t0, extra_dt, extra_values,
                                                                  t_start + k * h + s * hs)
                if k == last:  # the final sample: outputs recorded, no step beyond the end
                    joint = step_begin(last if ticking else -1, hs, bus, ports, params, states, schedule, table,
                                       noise_table, mass_pin, bias, scratch, record, record_rows, last)
                    return last, joint
                joint = step_begin(k if (ticking and s == 0) else -1, hs, bus, ports, params, states, schedule,
                                   table, noise_table, mass_pin, bias, scratch, record, record_rows,
                                   k if s == 0 else -1)
                if joint >= 0:
                    return k, joint
                # stage 2 at t(k, s + 1), the same number as the next stage 1's t
                t_next = t_start + (k + 1) * h if s + 1 == substeps else t_start + k * h + (s + 1) * hs
                cursor = _locate(grid, t_next, cursor)
                ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period,
                                q_start, q_end, cursor, t_next, matrices, vectors)
                ltv_inverse_dynamics(matrices, vectors, Y[Y_Q], Y[Y_QD], Y[Y_K1], rotor, tau_stage)
                if extra_row >= 0:
                    bus[extra_row, :N_JOINTS] = time_series_value(extra_t0, extra_dt, extra_values, t_next)
                step_end(hs, bus, ports, params, states, schedule, tau_stage, scratch)
        return last, -1

    return ltv_loop


_ltv_loop = _make_ltv_loop(_kernel_sources_digest())


def _make_sensitivity_loop(engine_digest: int):
    @numba.njit(cache=True)
    def sensitivity_loop(n_ticks, h, t_start, substeps, ticking, bus, ports, params, states, schedule, table,
                         noise_table, scratch, record, record_rows, grid, mass, damping, stiffness, torque, torque_rate,
                         coef, knot_start, knot_period, q_start, q_end, rotor, forcing_t0, forcing_dt, forcing,
                         col_pf, col_bus, col_states, col_fz, col_dq):
        """:func:`_ltv_loop` (no extra torque) plus C perturbation columns propagated along it in one pass.

        Column c is the same closed loop with the plant torque ``forcing[c]`` (a uniform (n, 6)
        table from ``forcing_t0`` every ``forcing_dt``, as :func:`time_series_value`) and the
        friction block's rows ``col_pf[c]``: its deviation (dq, dqd, controller states) from the base
        run is integrated by the base run's ROS2 stages. Shared with the base (computed once per
        step): the LTV interpolation, the W factor, M^N. Linear in the deviation: the LTV arm
        (5.5), the controller (quantisation off: ``col_bus``, ``col_states`` are the deviations of
        the bus and the controller states, run through the same kernels with zero reference and
        noise tables). Friction stays the nonlinear block on the column's own velocity and bristle
        state ``col_fz[c]`` (full values: z and Masing's reversal memory, rows ``FZ_*``), minus the base's. ``col_dq`` (C, n_ticks, 6) <- dq per tick.
        """
        if engine_digest < 0:  # never: keeps the engine digest in the closure (cache key)
            return -1, -1
        arm, fr, sp, tr = plant_blocks(schedule)
        io_arm = ports[arm]
        pa, pf = params[arm], params[fr]
        q = states[arm, 0]
        v = states[arm, 1]
        Y = scratch[S_VECTORS]
        n_cols = col_bus.shape[0]
        matrices = np.zeros((3, N_JOINTS, N_JOINTS))
        vectors = np.zeros((4, N_JOINTS))
        zero_vectors = np.zeros((4, N_JOINTS))
        mass_pin = np.zeros((N_JOINTS, N_JOINTS))
        bias = np.zeros(N_JOINTS)
        tau_stage = np.zeros(N_JOINTS)
        zero = np.zeros(N_JOINTS)
        zero_table = np.zeros((1, table.shape[1], table.shape[2]))
        zero_noise = np.zeros((1, noise_table.shape[1]))
        v_base = np.zeros(N_JOINTS)
        friction_base = np.zeros(N_JOINTS)
        dq = np.zeros((n_cols, N_JOINTS))
        dv = np.zeros((n_cols, N_JOINTS))
        dk1 = np.zeros((n_cols, N_JOINTS))
        dq_stage = np.zeros((n_cols, N_JOINTS))
        dv_stage = np.zeros((n_cols, N_JOINTS))
        g_start = np.zeros((n_cols, BUS_WIDTH))
        w_start = np.zeros((n_cols, BUS_WIDTH))
        w = np.zeros(BUS_WIDTH)
        stage_state = np.zeros(FRICTION_STATE_ROWS)
        model_torque = np.zeros(BUS_WIDTH)
        joint_friction = np.zeros(N_JOINTS)
        velocity = np.zeros(N_JOINTS)
        delta = np.zeros(N_JOINTS)
        rhs = np.zeros(N_JOINTS)
        hs = h / substeps
        last = n_ticks - 1
        cursor = _locate(grid, t_start, 0)
        ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period, q_start,
                        q_end, cursor, t_start, matrices, vectors)
        for k in range(last + 1):
            for s in range(substeps):
                t_now = t_start + k * h + s * hs
                for a in range(N_JOINTS):
                    for b in range(N_JOINTS):
                        mass_pin[a, b] = matrices[0, a, b] - rotor[a, b]
                ltv_inverse_dynamics(matrices, vectors, q, v, zero, rotor, bias)
                tick = k if (ticking and s == 0) else -1
                if k == last:
                    joint = step_begin(last if ticking else -1, hs, bus, ports, params, states, schedule, table,
                                       noise_table, mass_pin, bias, scratch, record, record_rows, last)
                    for c in range(n_cols):
                        for j in range(N_JOINTS):
                            col_dq[c, last, j] = dq[c, j]
                    return last, joint
                for j in range(N_JOINTS):
                    v_base[j] = v[j]
                joint = step_begin(tick, hs, bus, ports, params, states, schedule, table, noise_table, mass_pin, bias,
                                   scratch, record, record_rows, k if s == 0 else -1)
                if joint >= 0:
                    return k, joint
                for j in range(N_JOINTS):
                    friction_base[j] = Y[Y_FRICTION, j]
                # columns, stage 1 at t: controller deviation, friction at the column's state, dk1 = W^-1 du
                for c in range(n_cols):
                    cb = col_bus[c]
                    pc = col_pf[c]
                    if s == 0:
                        for j in range(N_JOINTS):
                            col_dq[c, k, j] = dq[c, j]
                    if tick >= 0:
                        controller_tick(tick, schedule, cb, ports, params, col_states[c], zero_table, zero_noise)
                    force = time_series_value(forcing_t0, forcing_dt, forcing[c], t_now)
                    for j in range(N_JOINTS):
                        velocity[j] = v_base[j] + dv[c, j]
                    model_velocities(pc, velocity, w)
                    for m in range(BUS_WIDTH):
                        g, stribeck_term = asperity_level(pc, m, w[m])
                        g_start[c, m] = g
                        w_start[c, m] = w[m]
                        model_torque[m], _ = model_friction(pc, m, w[m], col_fz[c, :, m], g, stribeck_term)
                    joint_torques(pc, model_torque, joint_friction)
                    ltv_inverse_dynamics(matrices, zero_vectors, dq[c], dv[c], zero, rotor, delta)  # C0 dqd + K0 dq
                    for j in range(N_JOINTS):
                        rhs[j] = cb[io_arm[0], j] + force[j] - delta[j] - (joint_friction[j] - friction_base[j])
                    cholesky_solve(scratch[S_W_FACTOR], rhs, dk1[c])
                    for j in range(N_JOINTS):
                        dq_stage[c, j] = dq[c, j] + hs * dv[c, j]
                        dv_stage[c, j] = dv[c, j] + hs * dk1[c, j]
                # base stage 2 at t(k, s + 1)
                t_next = t_start + (k + 1) * h if s + 1 == substeps else t_start + k * h + (s + 1) * hs
                cursor = _locate(grid, t_next, cursor)
                ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period,
                                q_start, q_end, cursor, t_next, matrices, vectors)
                ltv_inverse_dynamics(matrices, vectors, Y[Y_Q], Y[Y_QD], Y[Y_K1], rotor, tau_stage)
                step_end(hs, bus, ports, params, states, schedule, tau_stage, scratch)
                MN = scratch[S_MASS]
                # columns, stage 2 at t_next and the update (the base's stage-2 friction is in Y_FRICTION)
                for c in range(n_cols):
                    cb = col_bus[c]
                    pc = col_pf[c]
                    force = time_series_value(forcing_t0, forcing_dt, forcing[c], t_next)
                    for j in range(N_JOINTS):
                        velocity[j] = Y[Y_QD, j] + dv_stage[c, j]
                    model_velocities(pc, velocity, w)
                    for m in range(BUS_WIDTH):
                        g, stribeck_term = asperity_level(pc, m, w[m])
                        for r in range(FRICTION_STATE_ROWS):
                            stage_state[r] = col_fz[c, r, m]
                        presliding_relax(pc, m, stage_state, hs * w_start[c, m], g_start[c, m], g)
                        model_torque[m], _ = model_friction(pc, m, w[m], stage_state, g, stribeck_term)
                        # the update's bristle state: relaxation over the column's own displacement
                        displacement = 0.0
                        for j in range(N_JOINTS):
                            displacement += pc[FR_CT + j, m] * (hs * (v_base[j] + dv[c, j])
                                                               + 0.5 * hs * hs * (Y[Y_K1, j] + dk1[c, j]))
                        presliding_relax(pc, m, col_fz[c, :, m], displacement, g_start[c, m], g)
                    joint_torques(pc, model_torque, joint_friction)
                    ltv_inverse_dynamics(matrices, zero_vectors, dq_stage[c], dv_stage[c], dk1[c], rotor, delta)
                    for i in range(N_JOINTS):
                        residual = cb[io_arm[0], i] + force[i] - (joint_friction[i] - Y[Y_FRICTION, i]) - delta[i]
                        for j in range(N_JOINTS):
                            residual -= (pa[i, j] + MN[i, j]) * dk1[c, j]
                        rhs[i] = residual
                    cholesky_solve(scratch[S_W_FACTOR], rhs, delta)  # dk2
                    for j in range(N_JOINTS):
                        dq[c, j] += hs * dv[c, j] + 0.5 * hs * hs * dk1[c, j]
                        dv[c, j] += 1.5 * hs * dk1[c, j] + 0.5 * hs * delta[j]
                        cb[io_arm[4], j] = dq[c, j]
                        cb[io_arm[5], j] = dv[c, j]
        return last, -1

    return sensitivity_loop


_sensitivity_loop = _make_sensitivity_loop(_kernel_sources_digest())


@numba.njit(cache=True)
def _tip_output_kernel(grid, pose, twist, jac, hess, t, dq, order, out_pose, out_norms, work):
    """Output equation (5.11)-(5.13) per sample (visited in time ``order``); see LTVModel.tip_output.

    ``work`` (5, 6): scratch; the arrays are used through borrowed views (no reference counting per
    sample, :func:`rx90.model.ltv.discrete.borrowed`).
    """
    grid, pose, twist, jac, hess = borrowed(grid), borrowed(pose), borrowed(twist), borrowed(jac), borrowed(hess)
    t, dq, order, out_pose, out_norms = borrowed(t), borrowed(dq), borrowed(order), borrowed(out_pose), borrowed(out_norms)
    work = borrowed(work)
    x0 = work[0, :3]
    R0 = work[1:4, :3]
    first = work[4, :6]
    second = np.zeros(6)
    cursor = 0
    for idx in range(order.shape[0]):
        m = order[idx]
        tm = t[m]
        cursor = _locate(grid, tm, cursor)
        i = cursor
        s, h00, h10, h01, h11 = _hermite_basis(grid, i, tm)
        for a in range(3):
            x0[a] = h00 * pose[i, a, 3] + h10 * twist[i, a] + h01 * pose[i + 1, a, 3] + h11 * twist[i + 1, a]
        # rotation: Hermite on the entries with dR/dt = [w]x R (column b: w x R[:, b]), re-orthonormalised
        wi0, wi1, wi2 = twist[i, 3], twist[i, 4], twist[i, 5]
        wj0, wj1, wj2 = twist[i + 1, 3], twist[i + 1, 4], twist[i + 1, 5]
        for b in range(3):
            ri0, ri1, ri2 = pose[i, 0, b], pose[i, 1, b], pose[i, 2, b]
            rj0, rj1, rj2 = pose[i + 1, 0, b], pose[i + 1, 1, b], pose[i + 1, 2, b]
            R0[0, b] = h00 * ri0 + h10 * (wi1 * ri2 - wi2 * ri1) + h01 * rj0 + h11 * (wj1 * rj2 - wj2 * rj1)
            R0[1, b] = h00 * ri1 + h10 * (wi2 * ri0 - wi0 * ri2) + h01 * rj1 + h11 * (wj2 * rj0 - wj0 * rj2)
            R0[2, b] = h00 * ri2 + h10 * (wi0 * ri1 - wi1 * ri0) + h01 * rj2 + h11 * (wj0 * rj1 - wj1 * rj0)
        _orthonormalise(R0)
        r = 1.0 - s
        for a in range(6):
            f = 0.0
            g = 0.0
            for p in range(N_JOINTS):
                dqp = dq[m, p]
                f += (r * jac[i, a, p] + s * jac[i + 1, a, p]) * dqp
                inner = 0.0
                for u in range(N_JOINTS):
                    inner += (r * hess[i, a, p, u] + s * hess[i + 1, a, p, u]) * dq[m, u]
                g += inner * dqp
            first[a] = f
            second[a] = 0.5 * g
        n1 = 0.0
        n2 = 0.0
        for a in range(3):
            out_pose[m, a, 3] = x0[a] + first[a] + second[a]
            n1 += first[a] * first[a]
            n2 += second[a] * second[a]
        out_norms[m, 0] = math.sqrt(n1)
        out_norms[m, 1] = math.sqrt(n2)
        _rotate(first[3] + second[3], first[4] + second[4], first[5] + second[5], R0, out_pose[m])
        out_pose[m, 3, 0] = 0.0
        out_pose[m, 3, 1] = 0.0
        out_pose[m, 3, 2] = 0.0
        out_pose[m, 3, 3] = 1.0


@numba.njit(cache=True, inline="always")
def _orthonormalise(R):
    """Gram-Schmidt on the columns x, y of R; z = x x y (in place)."""
    norm = math.sqrt(R[0, 0] ** 2 + R[1, 0] ** 2 + R[2, 0] ** 2)
    for a in range(3):
        R[a, 0] /= norm
    dot = R[0, 0] * R[0, 1] + R[1, 0] * R[1, 1] + R[2, 0] * R[2, 1]
    for a in range(3):
        R[a, 1] -= dot * R[a, 0]
    norm = math.sqrt(R[0, 1] ** 2 + R[1, 1] ** 2 + R[2, 1] ** 2)
    for a in range(3):
        R[a, 1] /= norm
    R[0, 2] = R[1, 0] * R[2, 1] - R[2, 0] * R[1, 1]
    R[1, 2] = R[2, 0] * R[0, 1] - R[0, 0] * R[2, 1]
    R[2, 2] = R[0, 0] * R[1, 1] - R[1, 0] * R[0, 1]


@numba.njit(cache=True, inline="always")
def _rotate(tx, ty, tz, R0, out):
    """out[:3, :3] = exp([theta]x) R0 (Rodrigues: I + a [theta]x + b [theta]x²)."""
    angle2 = tx * tx + ty * ty + tz * tz
    if angle2 < 1e-24:
        a_coef, b_coef = 1.0, 0.5
    else:
        angle = math.sqrt(angle2)
        a_coef = math.sin(angle) / angle
        b_coef = (1.0 - math.cos(angle)) / angle2
    e00 = 1.0 - b_coef * (ty * ty + tz * tz)
    e11 = 1.0 - b_coef * (tx * tx + tz * tz)
    e22 = 1.0 - b_coef * (tx * tx + ty * ty)
    e01 = -a_coef * tz + b_coef * tx * ty
    e10 = a_coef * tz + b_coef * tx * ty
    e02 = a_coef * ty + b_coef * tx * tz
    e20 = -a_coef * ty + b_coef * tx * tz
    e12 = -a_coef * tx + b_coef * ty * tz
    e21 = a_coef * tx + b_coef * ty * tz
    for b in range(3):
        r0, r1, r2 = R0[0, b], R0[1, b], R0[2, b]
        out[0, b] = e00 * r0 + e01 * r1 + e02 * r2
        out[1, b] = e10 * r0 + e11 * r1 + e12 * r2
        out[2, b] = e20 * r0 + e21 * r1 + e22 * r2


# --------------------------------------------------------------------------------------------
# the LTV arm block and the simulation


class LTVArm:
    """The LTV arm (thesis fig 5.2) as the ``arm=`` of :func:`rx90.model.closed_loop.simulate`.

    Holds the interpolation tables as contiguous arrays; :meth:`run` integrates the closed loop.
    ``scheme="discrete"`` (default): the lean loop of :mod:`rx90.model.ltv.discrete` (the arm
    discretised exactly over the control period, the cascade's kernels in their fixed order,
    friction once per tick) wherever :func:`~rx90.model.ltv.discrete.fast_path_reason` allows,
    else ``"ros2"``: the engine's controller, drive and friction blocks and the ROS2 stages
    (``step_begin``/``step_end``) fed by :func:`ltv_inverse_dynamics` instead of Pinocchio.
    After a run, ``path`` says which one ran and ``saturated_ticks`` how many ticks the
    amplifier clipped (discrete path; -1 on the other).
    """

    def __init__(self, model: LTVModel, extra_torque: TimeSeriesTorque | FrictionChange | None = None,
                 scheme: str = "discrete"):
        if scheme not in ("discrete", "ros2"):
            raise Rx90Error(f"the LTV scheme must be 'discrete' or 'ros2', got {scheme!r}", field="scheme")
        self.scheme = scheme
        self.path = ""
        self.saturated_ticks = -1
        self.model = model
        if extra_torque is not None and not isinstance(extra_torque, (TimeSeriesTorque, FrictionChange)):
            raise Rx90Error("the LTV arm takes a time-indexed extra torque (TimeSeriesTorque) or a friction change "
                            "(FrictionChange) only, not a state-dependent hook", field="extra_torque")
        self.extra_torque = extra_torque
        c = np.ascontiguousarray
        self._tables = (c(model.t), c(model.mass), c(model.damping), c(model.stiffness), c(model.T0),
                        c(model.T0_rate), c(model.nominal.coefficients), float(model.nominal.start),
                        float(model.nominal.period), c(model.nominal.q_ref[0]), c(model.nominal.q_ref[-1]),
                        c(model.rotor_inertia))

    @property
    def reference_cache(self) -> dict:
        """Where :func:`~rx90.model.closed_loop.simulate` keeps the micro-interpolated set-points of this
        model's runs (one per model, not pickled with it: the runs of a model share its reference)."""
        return _REFERENCE_CACHE.setdefault(self.model, {})

    def run(self, loop, bus, record, record_rows, n_ticks, h, t0, substeps, table, noise_table):
        """Integrate ``n_ticks`` velocity-loop ticks; returns (last sample, e-stop dict or None).

        The loop's spring block is switched off: the LTV arm's T0^(N) and K0 contain the spring.
        A friction change (a :class:`FrictionChange`, alone or with a time series) is bound to the
        loop's friction block here, as :func:`~rx90.model.closed_loop.simulate` binds a hook: the
        LTV arm keeps friction as that nonlinear block, so it acts on the actual motion.
        """
        spring = int(np.flatnonzero(loop.schedule[0] == KIND_SPRING)[0])
        loop.params[spring, SP_SCALARS, 4] = 0.0
        scratch = new_scratch()
        extra = self.extra_torque
        if extra is not None:
            extra.bind(loop, bus)
        if not isinstance(extra, TimeSeriesTorque):
            extra_args = (-1, 0.0, 1.0, np.zeros((1, N_JOINTS)))
        else:
            extra_args = (int(loop.row("extra_torque.extra_torque")), extra.t0, extra.dt, extra.values)
        args = (int(n_ticks), float(h), float(t0), int(substeps), bool(loop.controlled), bus, loop.ports, loop.params,
                loop.states, loop.schedule, table, noise_table, scratch, record, record_rows, *self._tables, *extra_args)
        reason = fast_path_reason(loop, substeps) if self.scheme == "discrete" else "the ros2 scheme was asked for"
        self.path = "discrete" if reason is None else "ros2"
        if reason is None:
            d = self.model.discretisation(h)
            counters = np.zeros(2, np.int64)
            work = np.zeros((WORK_ROWS, N_JOINTS))
            tables = self._tables
            slots = block_slots(loop)
            sliding, usable = self.model.sliding_friction(loop.params[slots[SLOT_FRICTION]])
            fast = (int(n_ticks), float(h), float(t0), bus, loop.ports, loop.params, loop.states, loop.schedule, table,
                    noise_table, record, constant_record_rows(loop, bus, record_rows, extra_args[0]), slots, tables[0],
                    tables[4], tables[5], *tables[6:11], d["step_T"],
                    d["accel_T"], sliding, usable, *extra_args)

            def integrate(k_first, k_stop):
                return discrete_loop(*fast, k_first, k_stop, counters, work)
        else:
            def integrate(k_first, k_stop):
                return _ltv_loop(*args, k_first, k_stop)
        shared = self.model.shared_start
        k_first = 0
        if shared is not None and extra is None and 0 < shared.ticks < int(n_ticks) - 1:
            key = shared.key(self, loop, bus, args, table, noise_table)
            k_first = shared.restore(key, loop, bus, scratch, record)
            if k_first == 0:  # the first run of the group: run to the shared tick and keep the state there
                last, joint = integrate(0, shared.ticks)
                if joint >= 0:
                    return int(last), {"joint": int(joint) + 1, "t": float(t0 + last * h)}
                shared.keep(key, loop, bus, scratch, record)
                k_first = shared.ticks
        last, joint = integrate(k_first, -1)
        if reason is None:
            self.saturated_ticks = int(counters[0])
            self.full_friction_fraction = float(counters[1]) / max(BUS_WIDTH * (int(last) + 1 - k_first), 1)
        if joint >= 0:
            return int(last), {"joint": int(joint) + 1, "t": float(t0 + last * h)}
        return int(last), None


class SharedStart:
    """The closed loop's state at tick ``ticks`` shared by LTV runs that agree up to it.

    The runs of one seam at several speeds (:mod:`rx90.model.seam.speed`) stand still under control
    during the seam's rest before the motion: same robot and controller, same set-points, the
    same LTV matrices at s = 0 - the same closed loop up to the motion's start, to rounding (the
    nominal spline's response to the motion decays by 2 - sqrt(3) per set-point, below 1e-28
    after the 50 set-points :func:`rx90.model.seam.speed.shared_start` keeps clear of the motion). The
    first run integrates ticks 0 .. ``ticks`` - 1 and keeps the state (bus, block states, the
    recorded samples); later runs whose inputs up to that tick agree (:meth:`key`: loop tables,
    bus and block states, set-point and noise tables exactly, the LTV tables to ``rtol`` of their
    largest entry) start from it.
    Runs that do not agree integrate from tick 0 as usual.
    """

    def __init__(self, ticks: int, rtol: float = 1e-12):
        self.ticks = int(ticks)
        self.rtol = float(rtol)
        self._key = None
        self._state = None
        self.reused = 0

    def key(self, arm: "LTVArm", loop, bus, args, table, noise_table) -> tuple:
        """What the closed loop up to tick ``ticks`` depends on: (exact parts, parts equal to rounding)."""
        h, t0, substeps, ticking = args[1], args[2], args[3], args[4]
        t_end = t0 + (self.ticks + 1) * h
        model = arm.model
        grid = int(np.searchsorted(model.t, t_end, side="right")) + 1  # points the interpolation reaches
        knots = int(np.ceil((t_end - model.nominal.start) / model.nominal.period)) + 1
        micro = np.flatnonzero(loop.schedule[0] == KIND_MICRO_INTERPOLATOR)
        divider = int(loop.schedule[1, micro[0]]) if micro.size else 1
        rows = self.ticks // max(divider, 1) + 2
        exact = (np.array([h, t0, substeps, ticking, arm.path == "discrete"], float), loop.ports, loop.params, loop.states, loop.schedule, bus,
                 table[:rows], noise_table[: self.ticks + 1], model.nominal.q_ref[0], model.rotor_inertia)
        tables = (model.t, model.mass, model.damping, model.stiffness, model.T0, model.T0_rate)
        rounding = tuple((np.array(x[:grid]), float(np.abs(x).max())) for x in tables)
        rounding += ((np.array(model.nominal.coefficients[:, :knots]), float(np.abs(model.nominal.coefficients).max())),)
        return tuple(np.array(x) for x in exact), rounding

    def _agrees(self, key) -> bool:
        if self._key is None:
            return False
        (exact, rounding), (kept_exact, kept_rounding) = key, self._key
        return (all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(exact, kept_exact))
                and all(a.shape == b.shape and np.all(np.abs(a - b) <= self.rtol * max(sa, sb))
                        for (a, sa), (b, sb) in zip(rounding, kept_rounding)))

    def restore(self, key, loop, bus, scratch, record) -> int:
        """Put the kept state into this run's arrays when its key agrees: the tick to go on from, else 0."""
        if self._state is None or not self._agrees(key):
            return 0
        kept_bus, kept_states, kept_scratch, kept_record = self._state
        bus[...] = kept_bus
        loop.states[...] = kept_states
        scratch[...] = kept_scratch
        record[:, : self.ticks] = kept_record
        self.reused += 1
        return self.ticks

    def keep(self, key, loop, bus, scratch, record) -> None:
        self._key = key
        self._state = (bus.copy(), loop.states.copy(), scratch.copy(), record[:, : self.ticks].copy())


class LTVSensitivityArm(LTVArm):
    """The LTV arm with C perturbation columns propagated along the run in the same pass.

    Column c: the plant torque ``forcing[c]`` ((C, n, 6) [N·m], uniform from ``t0`` every ``dt``,
    linear in between) and the change ``friction_rows[c]`` of the friction block's parameter rows
    (same layout as the block's params; zeros: none). After :meth:`run`, ``deviation`` (C, n_ticks, 6)
    [rad] holds each column's q minus the base run's q per tick (see :func:`_sensitivity_loop`).
    Rigid joints only (no transmission block), no extra torque on the base run.
    """

    def __init__(self, model: LTVModel, forcing: np.ndarray, t0: float, dt: float, friction_rows: np.ndarray):
        super().__init__(model)
        self.forcing = np.ascontiguousarray(np.asarray(forcing, float))
        if self.forcing.ndim != 3 or self.forcing.shape[2] != N_JOINTS:
            raise Rx90Error(f"the column forcing must be (C, n, 6), got {self.forcing.shape}", field="forcing")
        self.t0, self.dt = float(t0), float(dt)
        self.friction_rows = np.asarray(friction_rows, float)
        if self.friction_rows.shape[0] != self.forcing.shape[0]:
            raise Rx90Error("one friction change per column is needed", field="friction_rows")
        self.deviation: np.ndarray | None = None

    def run(self, loop, bus, record, record_rows, n_ticks, h, t0, substeps, table, noise_table):
        if any(block.name == "transmission" for block in loop.blocks):
            raise Rx90Error("the sensitivity columns take rigid joints only", field="joint_stiffness")
        spring = int(np.flatnonzero(loop.schedule[0] == KIND_SPRING)[0])
        loop.params[spring, SP_SCALARS, 4] = 0.0
        scratch = new_scratch()
        n_cols = self.forcing.shape[0]
        friction = loop.block_index("friction")
        col_pf = np.ascontiguousarray(loop.params[friction][None] + self.friction_rows)
        col_bus = np.zeros((n_cols,) + bus.shape)
        col_states = np.zeros((n_cols,) + loop.states.shape)
        col_fz = np.ascontiguousarray(np.repeat(loop.states[friction, :FRICTION_STATE_ROWS][None], n_cols, axis=0))
        self.deviation = np.zeros((n_cols, int(n_ticks), N_JOINTS))
        last, joint = _sensitivity_loop(int(n_ticks), float(h), float(t0), int(substeps), bool(loop.controlled), bus,
                                        loop.ports, loop.params, loop.states, loop.schedule, table, noise_table,
                                        scratch, record, record_rows, *self._tables, self.t0, self.dt, self.forcing,
                                        col_pf, col_bus, col_states, col_fz, self.deviation)
        self.deviation = self.deviation[:, : int(last) + 1]
        if joint >= 0:
            return int(last), {"joint": int(joint) + 1, "t": float(t0 + last * h)}
        return int(last), None


@dataclasses.dataclass(eq=False)
class LTVSimulationResult(SimulationResult):
    """A closed-loop run with the LTV arm: the TCP comes from the output equation (5.11)-(5.13).

    ``T_world_tcp`` / ``tcp_position`` use x0^(E)(t) + DF dq + 1/2 (D²F dq) dq, not forward
    kinematics; ``validity`` holds :func:`validity`'s numbers; ``ltv`` the model; ``check`` the
    comparison with the nonlinear model when one was run (:func:`rx90.pipeline.preprocess.simulate_ltv`).
    The spring has no signal of its own here: it is inside the LTV arm (T0^(N), K0).
    """

    ltv: LTVModel | None = dataclasses.field(default=None, repr=False)
    validity: dict = dataclasses.field(default_factory=dict)
    check: dict | None = None

    @functools.cached_property
    def tip(self) -> dict[str, np.ndarray]:
        return self.ltv.tip_output(self.t, self.q)

    @functools.cached_property
    def T_world_tcp(self) -> np.ndarray:
        """Simulated TCP poses (n, 4, 4) by the LTV output equation (5.11)-(5.13)."""
        return self.tip["T_world_tcp"]

    def tip_at(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`LTVModel.tip_output` at sample indices ``rows`` only (the last such evaluation is kept)."""
        rows = np.asarray(rows)
        kept = self.__dict__.get("_tip_at")
        if kept is None or not np.array_equal(kept[0], rows):
            kept = (rows.copy(), self.ltv.tip_output(self.t[rows], self.q[rows]))
            self.__dict__["_tip_at"] = kept
        return kept[1]

    def tcp_position_at(self, rows: np.ndarray) -> np.ndarray:
        """TCP position [m] at sample indices ``rows`` by the output equation (5.11)-(5.13) at those only."""
        if "tip" in self.__dict__:
            return self.tip["T_world_tcp"][rows, :3, 3]
        return self.tip_at(rows)["T_world_tcp"][:, :3, 3]


def validity(result: LTVSimulationResult) -> dict[str, float]:
    """How far the run stayed within the linearisation's range (thesis 5.3).

    ``max_abs_dq_rad``: max |q - q0(t)|; ``configuration_scale_rad``: the joint-angle scale over
    which M0 changes by 100 % (:attr:`LTVModel.configuration_scale`); ``perturbation_ratio`` their
    ratio (relative error of the linearised matrices, to first order); ``second_order_ratio``: max
    |1/2 (D²F dq) dq| / |DF dq| of the tip position (where |DF dq| > 1 µm). Evaluated at
    :data:`VALIDITY_RATE_HZ` (every sample of the run when its rate is lower, or when the output
    equation has been evaluated at every sample already).
    """
    if "tip" in result.__dict__ or result.t.size < 2:
        tip = result.tip
    else:
        step = max(int(round(1.0 / (VALIDITY_RATE_HZ * (result.t[1] - result.t[0])))), 1)
        tip = result.tip_at(np.arange(0, result.t.size, step))
    max_dq = float(np.max(np.abs(tip["dq"]))) if tip["dq"].size else 0.0
    scale = result.ltv.configuration_scale
    big = tip["first_order"] > _RATIO_FLOOR
    ratio = float(np.max(tip["second_order"][big] / tip["first_order"][big])) if np.any(big) else 0.0
    return {"max_abs_dq_rad": max_dq, "configuration_scale_rad": scale, "perturbation_ratio": max_dq / scale,
            "second_order_ratio": ratio, "max_second_order_m": float(np.max(tip["second_order"], initial=0.0))}


def simulate_perturbation(*, robot: Robot, ltv: LTVModel, q_ref: np.ndarray, t_ref: np.ndarray,
                          qd_ref: np.ndarray, warn: bool = True,
                          extra_torque: TimeSeriesTorque | FrictionChange | None = None,
                          arm: LTVArm | None = None, **simulate_kwargs) -> LTVSimulationResult:
    """Simulation stage of the perturbation method (thesis 5.3, fig 5.2) on the same closed loop.

    ``ltv`` must belong to this reference (same :func:`nominal_hash`) and robot model (same
    :func:`model_hash`), else :class:`Rx90Error`. ``simulate_kwargs`` go to
    :func:`rx90.model.closed_loop.simulate` (seed, noise, quantisation, presliding, controller,
    duration, substeps, ...; no state-dependent extra-torque hook). ``extra_torque``: a time-indexed
    disturbance T^(x)(t) (:class:`~rx90.model.closed_loop.TimeSeriesTorque`), an input u of the
    linearised system like the motor torque (5.6), and/or a change of the friction block
    (:class:`~rx90.model.closed_loop.FrictionChange`: it acts on the actual velocity, as all
    friction does here). ``arm``: a prepared arm of this model instead of ``ltv.arm(extra_torque)``
    (e.g. :class:`LTVSensitivityArm`). With ``warn``, a :class:`LinearisationWarning` when :func:`validity`
    exceeds :data:`MAX_PERTURBATION_RATIO` or :data:`MAX_SECOND_ORDER_RATIO`.
    """
    expected = nominal_hash(t_ref, q_ref, qd_ref)
    if ltv.nominal_sha256 != expected:
        raise Rx90Error(f"the LTV model was linearised along another nominal trajectory "
                        f"({ltv.nominal_sha256[:12]}, this reference {expected[:12]}): preprocess again", field="ltv")
    if ltv.model_sha256 != model_hash(robot):
        raise Rx90Error("the LTV model was linearised for another robot model (inertias, spring or kinematics "
                        "differ): preprocess again", field="ltv")
    if arm is not None and (arm.model is not ltv or extra_torque is not None):
        raise Rx90Error("a prepared arm must be of this LTV model and carries its own inputs", field="arm")
    arm = ltv.arm(extra_torque) if arm is None else arm
    base = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, arm=arm, **simulate_kwargs)
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(SimulationResult)}
    result = LTVSimulationResult(**fields, ltv=ltv)
    del result.signals["spring_torque"]  # the spring is inside the LTV arm (T0^(N), K0), not a block of its own
    result.validity = validity(result)
    result.validity.update(scheme=arm.path, saturated_ticks=arm.saturated_ticks,
                           full_friction_fraction=getattr(arm, "full_friction_fraction", 1.0))
    if warn and (result.validity["perturbation_ratio"] > MAX_PERTURBATION_RATIO
                 or result.validity["second_order_ratio"] > MAX_SECOND_ORDER_RATIO):
        v = result.validity
        warnings.warn(f"the perturbation left the range of the linearisation: |dq| up to "
                      f"{v['max_abs_dq_rad']:.3g} rad ({100 * v['perturbation_ratio']:.1f} % of the "
                      f"{v['configuration_scale_rad']:.3g} rad over which M0 changes), second-order tip term "
                      f"{100 * v['second_order_ratio']:.1f} % of the first; compare with the nonlinear model "
                      "(--check)", LinearisationWarning, stacklevel=2)
    return result
