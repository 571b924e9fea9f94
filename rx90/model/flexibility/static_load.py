"""Joint stiffness from a static load test: compliances by linear least squares (no I/O).

The impact test (:mod:`rx90.model.flexibility.tap`) sees the arm's modes below 40 Hz, joints 1-4; the
coupled wrist's transmissions (joints 5, 6) ring far above that band, yet at a seam's corner their
elasticity moves the focal point by tens of µm. The standard method for an industrial robot's
joint stiffness (Abele, Weigold & Rothenbücher 2007; Dumas, Caro, Garnier & Furet 2011, "Joint
stiffness identification of six-revolute industrial serial robots", Robotics and
Computer-Integrated Manufacturing 27) measures it statically: the drives hold their motor angles,
known wrenches load the tool in several poses, a laser tracker measures the tool's displacement,
and the compliances follow by linear least squares. Beyond the thesis (its model is rigid, 6).

Parametrisation (the virtual robot's and the model's transmissions): per transmission j a
stiffness k_j on its deflection referred to the joint side, delta = A (theta - q), theta = T^-1 phi
the rotor angles referred to the joint side (phi the resolvers' motor angles, T the gear matrix,
thesis 2.3), q the link angles, A = diag(T)^-1 T (the identity but for the 5-6 coupling row:
delta_6 = (phi_6 - n56 q_5) / n6 - q_6). The transmissions carry the joint torque A^T K delta, so
at rest

    A^T K A (theta - q) = h(q) - J(q)^T w,

h the holding torque (gravity and balancing spring, :meth:`rx90.model.arm.robot.Robot.holding_torque`),
w the wrench at the focal point (world axes: force [N], moment [N·m] about the focal point), J the
focal point's geometric Jacobian (world axes). Loaded minus unloaded, to first order, with
C = A^-1 diag(c) A^-T and c_j = 1 / k_j the compliances [rad/(N·m)]:

    dq = dtheta + C u,    u = J^T w - H dq,    H = dh/dq (the gravity stiffness),

and the tool's displacement dx = J dq (6-D: the focal point's shift [m], the head's small rotation
[rad], world axes). What the resolvers explain, J dtheta (the motors do not stay exactly at their
set-points: friction, the integrator's settling), is taken off the tracker's displacement, leaving

    dx - J dtheta = J A^-1 diag(A^-T u) c,

linear in c. With c known u = (I + H C)^-1 (J^T w - H dtheta); the fit alternates the two (the
gravity stiffness is below 1 % of the joints' on the RX90B: two passes converge).

Estimation (:func:`fit_static_stiffness`): bounded linear least squares (c >= 0, scipy's
``lsq_linear``) over every load of every pose, each difference whitened by the tracker's geometry
(:func:`tool_displacement`: the information matrix of the three reflectors' fit, so rotations
measured over a 0.1 m triangle weigh as much as they are worth against positions); the noise
scale and the standard deviations come from the residual (sigma² = r^T r / (m - n), covariance
sigma² (X^T X)^-1). A joint whose compliance is not above ``SIGNIFICANCE`` standard deviations is
rigid at this resolution: its stiffness is reported as a lower bound 1 / (c + SIGNIFICANCE std).

Why differences: the arm's kinematic errors (link lengths, offsets: about 1 mm at the tool) are
the same in the loaded and the unloaded state, so they cancel; the model's kinematics enters only
through the Jacobian and the lever arms, whose errors (about 1e-3 relative) change the
displacements by that fraction: the estimate is first-order free of them. The tracker's frame
must be registered to the robot's world frame (a registration error rotates the displacements
and the wrenches together). A link-side friction (the joint-6 bearing) holds part of the load;
the load cycle of :func:`rx90.virtual.experiments.run_static_load` pairs each load with an
unloaded reference reached by a step of the same sign, so the friction the last motion left is
the same in both and cancels.

Public API: ``tool_displacement``, ``StaticLoad``,
``StaticStiffnessFit``, ``fit_static_stiffness``, ``SIGNIFICANCE``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from rx90.errors import Rx90Error
from rx90.model.arm.robot import N_JOINTS, Robot

#: A compliance below this many standard deviations is not distinguished from a rigid joint.
SIGNIFICANCE = 3.0
GRAVITY_STEP_RAD = 1e-6  # central differences of the holding torque for the gravity stiffness
PASSES = 3  # alternations of the linear fit and the gravity stiffness's load correction


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def tool_displacement(unloaded: np.ndarray, loaded: np.ndarray, focal_point: np.ndarray):
    """The head's small displacement from three (or more) reflectors: (dx (6,), information (6, 6)).

    ``unloaded``, ``loaded`` (r, 3) measured reflector positions [m] (world frame), ``focal_point``
    (3,) [m] where the displacement is referred to (the model's forward kinematics: its
    millimetre error changes the result by that times the rotation, well below a micrometre). Each
    reflector moves by dp + dphi x (r_i - p): least squares over the 3r coordinates for
    dx = (dp [m], dphi [rad]); ``information`` = G^T G of that fit (its covariance is sigma² G^T G^-1
    for a per-coordinate noise sigma).
    """
    unloaded = np.asarray(unloaded, float)
    loaded = np.asarray(loaded, float)
    if unloaded.shape != loaded.shape or unloaded.ndim != 2 or unloaded.shape[1] != 3 or unloaded.shape[0] < 3:
        raise Rx90Error(f"need three or more reflectors (r, 3) loaded and unloaded, got {unloaded.shape} and {loaded.shape}",
                        field="reflectors")
    G = np.vstack([np.hstack([np.eye(3), -_skew(r - focal_point)]) for r in unloaded])
    information = G.T @ G
    if np.linalg.cond(information) > 1e12:
        raise Rx90Error("the reflectors are collinear: the head's rotation is not determined", field="reflectors")
    dx = np.linalg.solve(information, G.T @ (loaded - unloaded).ravel())
    return dx, information


@dataclass
class StaticLoad:
    """One loaded-minus-unloaded difference.

    ``q`` (6,) the unloaded state's resolver angles theta [rad] (the pose the Jacobian is taken at);
    ``dtheta`` (6,) the resolvers' change [rad]; ``wrench`` (6,) the load cell's change, world axes,
    at the focal point [N, N·m]; ``displacement`` (6,) the tracker's dx [m, rad] (world axes) and
    ``information`` (6, 6) its whitening (:func:`tool_displacement`); ``label``.
    """

    q: np.ndarray
    dtheta: np.ndarray
    wrench: np.ndarray
    displacement: np.ndarray
    information: np.ndarray = field(default_factory=lambda: np.eye(6))
    label: str = ""


@dataclass
class StaticStiffnessFit:
    """Result of :func:`fit_static_stiffness` (joint order 1..6).

    ``compliance``, ``compliance_std`` [rad/(N·m)]; ``significant`` (6,) bool (compliance above
    SIGNIFICANCE std); ``stiffness`` [N·m/rad] 1/c where significant, else NaN; ``stiffness_std``
    (first order, c_std / c²; NaN where not significant); ``stiffness_lower_bound`` 1/(c + SIGNIFICANCE
    std) for every joint; ``measured``, ``predicted`` (n_loads, 6) dx - J dtheta and its fit [m, rad];
    ``residual_rms_m`` over the position components, ``residual_rms_rad`` over the rotations;
    ``sigma`` the whitened residual's scale (the tracker's noise per coordinate if the model is
    right) [m]; ``loads`` the count, ``labels``.
    """

    compliance: np.ndarray
    compliance_std: np.ndarray
    significant: np.ndarray
    stiffness: np.ndarray
    stiffness_std: np.ndarray
    stiffness_lower_bound: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    residual_rms_m: float
    residual_rms_rad: float
    sigma: float
    loads: int
    labels: list[str]


def gravity_stiffness(robot: Robot, q: np.ndarray) -> np.ndarray:
    """H = d(holding torque)/dq at q [N·m/rad] (6, 6): gravity and spring, central differences."""
    q = np.asarray(q, float)
    steps = np.eye(N_JOINTS) * GRAVITY_STEP_RAD
    plus = robot.holding_torque(q[None, :] + steps)
    minus = robot.holding_torque(q[None, :] - steps)
    return ((plus - minus) / (2.0 * GRAVITY_STEP_RAD)).T


def fit_static_stiffness(robot: Robot, loads: list[StaticLoad]) -> StaticStiffnessFit:
    """Compliances of the six transmissions from static loads (module docstring), with the model's
    Jacobian and gravity stiffness (``robot``: the identified model)."""
    if len(loads) < 2:
        raise Rx90Error(f"need at least two loads for six compliances, got {len(loads)}", field="loads")
    A = robot.transmission_coupling()
    A_inv = np.linalg.inv(A)
    prepared = []
    for load in loads:
        J = robot.jacobian(load.q)
        W = np.linalg.cholesky(np.asarray(load.information, float)).T  # W^T W = information
        y = np.asarray(load.displacement, float) - J @ np.asarray(load.dtheta, float)
        prepared.append((J, gravity_stiffness(robot, load.q), W, y))
    c = np.zeros(N_JOINTS)
    for _ in range(PASSES):
        rows, rhs, design = [], [], []
        C = A_inv @ np.diag(c) @ A_inv.T
        for load, (J, H, W, y) in zip(loads, prepared):
            u = np.linalg.solve(np.eye(N_JOINTS) + H @ C, J.T @ load.wrench - H @ load.dtheta)
            X = J @ A_inv * (A_inv.T @ u)[None, :]  # column j: J A^-1 e_j (A^-T u)_j
            design.append(X)
            rows.append(W @ X)
            rhs.append(W @ y)
        Xw, yw = np.vstack(rows), np.concatenate(rhs)
        scale = np.linalg.norm(Xw, axis=0)
        if np.any(scale == 0):
            blind = [j + 1 for j in np.flatnonzero(scale == 0)]
            raise Rx90Error(f"no load puts a torque on joint(s) {blind}: their compliance is not determined",
                            field="loads")
        c = lsq_linear(Xw / scale, yw, bounds=(0.0, np.inf), method="bvls").x / scale
    residual = yw - Xw @ c
    dof = max(yw.size - N_JOINTS, 1)
    sigma2 = float(residual @ residual) / dof
    cov = sigma2 * np.linalg.inv(Xw.T @ Xw)
    c_std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    significant = c > SIGNIFICANCE * c_std
    with np.errstate(divide="ignore", invalid="ignore"):
        stiffness = np.where(significant, 1.0 / c, np.nan)
        stiffness_std = np.where(significant, c_std / c**2, np.nan)
        lower = 1.0 / (c + SIGNIFICANCE * c_std)
    measured = np.array([p[3] for p in prepared])
    predicted = np.array([X @ c for X in design])
    error = measured - predicted
    return StaticStiffnessFit(
        compliance=c, compliance_std=c_std, significant=significant, stiffness=stiffness,
        stiffness_std=stiffness_std, stiffness_lower_bound=lower, measured=measured, predicted=predicted,
        residual_rms_m=float(np.sqrt(np.mean(error[:, :3] ** 2))),
        residual_rms_rad=float(np.sqrt(np.mean(error[:, 3:] ** 2))), sigma=float(np.sqrt(sigma2)),
        loads=len(loads), labels=[load.label for load in loads])


#: The transmissions whose stiffness the static test supplies to the model's 6-vectors: the coupled
#: wrist, which the impact test's band does not see. Joints 1-4 keep the tap fit's values (the
#: static estimates are reported beside them as a cross-check).
STATIC_JOINTS = (5, 6)
#: Joints the impact test can leave rigid although they are not: a candidate whose fitted mode lies
#: above the tap's band (rx90.model.flexibility.tap.MAX_MODE_HZ) is rigid *at the tap's resolution*,
#: while the static test measures its compliance directly. Where the static test finds such a joint
#: significantly compliant it takes the static stiffness (fleet robot 23665: joint 2's tap mode at
#: 42 Hz, k 6.2e5 N·m/rad, left rigid; static 1.43e5; the arm's 1.51e5. Rigid in the model, its
#: link-side swing at a seam's stop is missing: the tracker view's stop peak 77 µm, 42 µm elastic).
FILLED_JOINTS = (1, 2, 3, 4)


def prior_damping(robot: Robot, stiffness: np.ndarray, joints, damping_ratio: float) -> np.ndarray:
    """Damping [N·m·s/rad] of the transmissions ``joints`` (1-based) from a damping *ratio prior*
    (not a measurement: a static test has no dynamics), d_j = 2 zeta sqrt(k_j m_j), m_j the inertia
    the transmission's deflection moves with the rotors locked, (A^-T M_link A^-1)_jj at the candle
    (M_link the link-side mass matrix, no rotor; for the uncoupled joints this is M_jj, the tap fit's
    rule; for 5-6 it is the coupled pair's own inertia in deflection coordinates). 0 elsewhere."""
    A_inv = np.linalg.inv(robot.transmission_coupling())
    M = robot.mass_matrix(np.zeros(N_JOINTS)) - robot.rotor_inertia()
    m = np.diag(A_inv.T @ M @ A_inv)
    k = np.asarray(stiffness, float)
    out = np.zeros(N_JOINTS)
    for j in joints:
        out[j - 1] = 2.0 * float(damping_ratio) * np.sqrt(max(k[j - 1], 0.0) * m[j - 1])
    return out


def _with_static(robot: Robot, stiffness, damping, fit: StaticStiffnessFit, joints, damping_ratio: float):
    """Copies of the ``stiffness``/``damping`` 6-vectors with ``joints`` (1-based) taken from the static
    ``fit``, each damped by :func:`prior_damping` with ``damping_ratio``."""
    k, d = np.asarray(stiffness, float).copy(), np.asarray(damping, float).copy()
    index = [j - 1 for j in joints]
    k[index] = fit.stiffness[index]
    d[index] = prior_damping(robot, k, joints, damping_ratio)[index]
    return k, d


@dataclass
class CombinedElasticity:
    """The model's transmission 6-vectors with the static test's wrist (:func:`combine_with_static`).

    ``stiffness``, ``damping`` what the model uses; ``static_stiffness``, ``static_damping`` the
    6-vectors with the static joints filled in (what the model would use if it accepts an elastic
    coupled wrist); ``wrist_in_model`` whether it does; ``reason`` why not; ``joints`` (1-based) the
    elastic joints of ``stiffness``."""

    stiffness: np.ndarray
    damping: np.ndarray
    static_stiffness: np.ndarray
    static_damping: np.ndarray
    wrist_in_model: bool
    reason: str
    joints: list[int]
    filled_joints: list = field(default_factory=list)  # 1-based, of FILLED_JOINTS, stiffness from the static test
    filled_reason: str = ""  # why none were filled where some could have been (the model refused the set)


def combine_with_static(robot: Robot, stiffness, damping, fit: StaticStiffnessFit, *, damping_ratio: float,
                        accept=None) -> CombinedElasticity:
    """The tap fit's ``stiffness``/``damping`` 6-vectors with :data:`STATIC_JOINTS` from the static
    ``fit`` (significant joints only; a joint rigid at the static test's resolution stays rigid),
    damped by :func:`prior_damping` with ``damping_ratio``, checked by the model's own
    ``accept`` (default :func:`rx90.model.closed_loop.check_elasticity`, which takes the coupled
    wrist 5-6 as an elastic pair): a set it refuses (e.g. only one of 5 and 6 significant, or a
    robot whose model cannot make them elastic) leaves the tap fit's vectors, with the reason.
    First, :data:`FILLED_JOINTS` the tap fit left rigid (0) that the static test finds significant
    take its stiffness, damped the same way (``filled_joints``; a set the model refuses leaves them
    rigid, ``filled_reason``)."""
    if accept is None:
        from rx90.model.closed_loop import check_elasticity as accept
    k = np.asarray(stiffness, float).copy()
    d = np.asarray(damping, float).copy()
    # joints 1-4 the tap left rigid but the static test finds compliant (FILLED_JOINTS), each damped by the prior
    filled = [j for j in FILLED_JOINTS if not k[j - 1] > 0 and fit.significant[j - 1] and np.isfinite(fit.stiffness[j - 1])]
    filled_reason = ""
    if filled:
        k_fill, d_fill = _with_static(robot, k, d, fit, filled, damping_ratio)
        try:
            accept(robot, k_fill, d_fill)
            k, d = k_fill, d_fill
        except Rx90Error as exc:
            filled, filled_reason = [], str(exc)
    joints = [j for j in STATIC_JOINTS if fit.significant[j - 1]]
    k_static, d_static = _with_static(robot, k, d, fit, joints, damping_ratio)
    try:
        accept(robot, k_static, d_static)
        accepted, reason = bool(joints), "" if joints else "the static test found the wrist rigid at its resolution"
    except Rx90Error as exc:
        accepted, reason = False, str(exc)
    if accepted:
        k, d = k_static, d_static
    return CombinedElasticity(stiffness=k, damping=d, static_stiffness=k_static, static_damping=d_static,
                              wrist_in_model=accepted, reason=reason,
                              joints=[j + 1 for j in np.flatnonzero(k > 0)], filled_joints=filled,
                              filled_reason=filled_reason)
