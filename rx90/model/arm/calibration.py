"""Kinematic calibration of the modified-DH chain and the focal point from laser-tracker positions.

Pure numpy, no I/O. The model is the robot's own chain (:mod:`rx90.model.arm.kinematics`, Khalil &
Dombre 2002 eq. 3.2, Craig 2005 eq. 3.6; thesis 2.1)::

    p_world(q) = T_world_base  prod_j [Rx(alpha_{j-1}) Tx(a_{j-1}) Rz(q_j + theta_offset_j) Tz(d_j)]  p_tool
    m = R_tracker p_world + t_tracker      (the tracker's reading, in its own frame)

with the 24 DH values and the tool's focal point ``p_tool`` (flange frame) as the robot's geometry
and the tracker's placement (R_tracker, t_tracker) a nuisance of the experiment. Optional
reference nests (cell targets at known world positions, read by the same tracker) tie the tracker
to the world frame the seams are given in; without them the world frame is only known through the
robot, so the parameters of axis 1 that move the whole arm (alpha_0, a_0, theta_offset_1, d_1)
are absorbed by the tracker's placement and stay at the data sheet's values.

Estimation (Mooring, Roth & Driels, Fundamentals of manipulator calibration, 1991, ch. 6-7):
Gauss-Newton on the weighted position residuals (weights 1 / the tracker's noise std), each step
the truncated-SVD solution of the column-scaled Jacobian: lengths in mm, angles in mrad (1 mrad is
1 mm at 1 m, the arm's reach), directions with singular value below ``rcond`` x the largest are
dropped (:data:`RCOND` = 1e-6: on the RX90B the structural redundancies lie at 1e-9 (d2 - d3, the
axes 2, 3 parallel up to the drawn twist) and 1e-16 (d6 - tool_z; theta_offset6 with tool_x), the
smallest real direction of 40 poses in the seams' box at 6.5e-3); the estimate is the minimum-norm one in the scaled space, so a dropped
combination keeps its data-sheet value. A step that raises the cost is halved (at most 20 times).
Covariance sigma^2 V_k S_k^-2 V_k^T (scaled, then unscaled), sigma^2 = weighted residual sum / (m - rank).

Public API: ``Geometry`` (``from_chain``, ``with_deltas``), ``PARAMETER_NAMES``, ``focal_points``,
``tracker_readings``, ``predicted_readings``, ``measurement_jacobian``, ``update_tracker``,
``best_fit_transform``, ``calibrate`` -> ``Calibration``, ``focal_point_std``, ``position_errors``, ``tracker_noise_std``,
``geometry_document``, ``config_with_geometry``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from rx90.model.arm import kinematics as kin

N_JOINTS = 6
#: parameter order of the calibration vector: 24 DH deltas, the tool's focal point, the tracker's placement
PARAMETER_NAMES: tuple[str, ...] = (
    *(f"alpha{j}" for j in range(1, 7)),         # twist before joint j (about x_{j-1}) [rad]
    *(f"a{j}" for j in range(1, 7)),             # length before joint j (along x_{j-1}) [m]
    *(f"theta_offset{j}" for j in range(1, 7)),  # joint zero [rad]
    *(f"d{j}" for j in range(1, 7)),             # offset along z_j [m]
    "tool_x", "tool_y", "tool_z",                # focal point in the flange frame [m]
    "tracker_rx", "tracker_ry", "tracker_rz",    # small rotation of the tracker frame [rad]
    "tracker_x", "tracker_y", "tracker_z",       # translation of the tracker frame [m]
)
N_PARAMETERS = len(PARAMETER_NAMES)
N_GEOMETRY = 27  # the robot's part (DH + tool); the rest is the tracker's
ANGLE = np.array([name.startswith(("alpha", "theta", "tracker_r")) for name in PARAMETER_NAMES])
#: column scales: 1 mm for lengths, 1 mrad for angles (1 mrad moves the focal point ~1 mm at 1 m reach)
SCALE = np.full(len(PARAMETER_NAMES), 1e-3)  # lengths in mm, angles in mrad
#: singular values below RCOND x the largest are dropped (module docstring)
RCOND = 1e-6


@dataclass(frozen=True)
class Geometry:
    """The robot's geometry: modified-DH table (6,) each, base pose (4x4, fixed) and focal point (3,) in the flange."""

    alpha: np.ndarray
    a: np.ndarray
    d: np.ndarray
    theta_offset: np.ndarray
    T_world_base: np.ndarray
    p_tool: np.ndarray

    @classmethod
    def from_chain(cls, chain: kin.DHChain) -> "Geometry":
        return cls(np.array(chain.alpha, float), np.array(chain.a, float), np.array(chain.d, float),
                   np.array(chain.theta_offset, float), np.array(chain.T_world_base, float),
                   np.array(chain.T_flange_tool[:3, 3], float))

    def with_deltas(self, delta: np.ndarray) -> "Geometry":
        """This geometry plus the first 27 entries of a calibration vector (DH and tool deltas)."""
        x = np.asarray(delta, float)
        return replace(self, alpha=self.alpha + x[0:6], a=self.a + x[6:12], theta_offset=self.theta_offset + x[12:18],
                       d=self.d + x[18:24], p_tool=self.p_tool + x[24:27])

    def deltas_from(self, nominal: "Geometry") -> np.ndarray:
        """(27,) this geometry minus ``nominal`` in the calibration order."""
        return np.concatenate([self.alpha - nominal.alpha, self.a - nominal.a, self.theta_offset - nominal.theta_offset,
                               self.d - nominal.d, self.p_tool - nominal.p_tool])


def _frames(geometry: Geometry, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses of frames 0..6 before and after each joint: (N, 6, 4, 4) 'previous' (frame j-1) and
    (N, 6, 4, 4) frame j."""
    q = np.atleast_2d(np.asarray(q, float))
    links = kin.modified_dh_transforms(geometry.alpha, geometry.a, geometry.d, q + geometry.theta_offset)
    n = q.shape[0]
    previous = np.empty((n, N_JOINTS, 4, 4))
    frames = np.empty((n, N_JOINTS, 4, 4))
    T = np.broadcast_to(geometry.T_world_base, (n, 4, 4)).copy()
    for j in range(N_JOINTS):
        previous[:, j] = T
        T = T @ links[:, j]
        frames[:, j] = T
    return previous, frames


def focal_points(geometry: Geometry, q: np.ndarray) -> np.ndarray:
    """World positions of the focal point (N, 3) at link angles q (N, 6) [m]."""
    _, frames = _frames(geometry, q)
    T6 = frames[:, -1]
    return np.einsum("nij,j->ni", T6[:, :3, :3], geometry.p_tool) + T6[:, :3, 3]


def tracker_readings(points_world: np.ndarray, T_tracker_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) as the tracker reads them: R p + t."""
    return np.asarray(points_world, float) @ T_tracker_world[:3, :3].T + T_tracker_world[:3, 3]


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) cross-product matrices of (N, 3) vectors."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def rotation_vector_matrix(rho: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([rho]x) (3x3)."""
    rho = np.asarray(rho, float)
    angle = float(np.linalg.norm(rho))
    K = _skew(rho[None])[0]
    if angle < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(angle) / angle * K + (1.0 - math.cos(angle)) / angle**2 * K @ K


def update_tracker(T_tracker_world: np.ndarray, step: np.ndarray) -> np.ndarray:
    """The tracker placement after a step (rotation vector, translation): m = exp(rho) (R p + t) + dt."""
    R = rotation_vector_matrix(step[:3])
    out = np.eye(4)
    out[:3, :3] = R @ T_tracker_world[:3, :3]
    out[:3, 3] = R @ T_tracker_world[:3, 3] + step[3:]
    return out


def measurement_jacobian(geometry: Geometry, T_tracker_world: np.ndarray, q: np.ndarray,
                         nests_world: np.ndarray | None = None) -> np.ndarray:
    """d(tracker reading)/d(calibration vector) at zero tracker step: ((N + K) * 3, 33) [m per unit].

    Rows: the focal point at each pose (x, y, z), then each nest. Columns (:data:`PARAMETER_NAMES`):
    a twist alpha_{j-1} turns everything beyond frame j-1 about x_{j-1} through its origin (x × (p - o)),
    a_{j-1} translates along x_{j-1}, theta_offset_j turns about z_j through o_j, d_j translates along
    z_j, the tool moves with R_06; the tracker's rotation step rho gives -[m]x, its translation I.
    """
    previous, frames = _frames(geometry, q)
    n = previous.shape[0]
    T6 = frames[:, -1]
    p = np.einsum("nij,j->ni", T6[:, :3, :3], geometry.p_tool) + T6[:, :3, 3]
    R_t = T_tracker_world[:3, :3]
    J = np.zeros((n, 3, N_PARAMETERS))
    for j in range(N_JOINTS):
        x_prev, o_prev = previous[:, j, :3, 0], previous[:, j, :3, 3]
        z_j, o_j = frames[:, j, :3, 2], frames[:, j, :3, 3]
        J[:, :, j] = np.cross(x_prev, p - o_prev)
        J[:, :, 6 + j] = x_prev
        J[:, :, 12 + j] = np.cross(z_j, p - o_j)
        J[:, :, 18 + j] = z_j
    J[:, :, 24:27] = T6[:, :3, :3]
    J[:, :, :27] = np.einsum("ij,njk->nik", R_t, J[:, :, :27])
    m = tracker_readings(p, T_tracker_world)
    J[:, :, 27:30] = -_skew(m)
    J[:, :, 30:33] = np.eye(3)
    J = J.reshape(3 * n, N_PARAMETERS)
    if nests_world is not None and len(nests_world):
        w = tracker_readings(np.asarray(nests_world, float), T_tracker_world)
        K = np.zeros((w.shape[0], 3, N_PARAMETERS))
        K[:, :, 27:30] = -_skew(w)
        K[:, :, 30:33] = np.eye(3)
        J = np.vstack([J, K.reshape(-1, N_PARAMETERS)])
    return J


def predicted_readings(geometry: Geometry, T_tracker_world: np.ndarray, q: np.ndarray,
                       nests_world: np.ndarray | None = None) -> np.ndarray:
    """((N + K), 3) what the tracker should read: the focal points, then the nests."""
    out = tracker_readings(focal_points(geometry, q), T_tracker_world)
    if nests_world is not None and len(nests_world):
        out = np.vstack([out, tracker_readings(np.asarray(nests_world, float), T_tracker_world)])
    return out


def best_fit_transform(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rigid transform T (4x4) minimising sum w |T source - target|^2 (Kabsch, with reflection guard)."""
    source, target = np.asarray(source, float), np.asarray(target, float)
    w = np.ones(source.shape[0]) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    cs, ct = w @ source, w @ target
    H = ((source - cs) * w[:, None]).T @ (target - ct)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = ct - R @ cs
    return T


def tracker_noise_std(distance_m, mpe_constant_m: float = 15e-6, mpe_per_m: float = 6e-6) -> np.ndarray:
    """Per-coordinate noise std of a laser tracker's static point: half its maximum permissible error
    MPE = 15 µm + 6 µm/m x distance (a Leica AT960-class data sheet; MPE taken as 2 sigma)."""
    return 0.5 * (mpe_constant_m + mpe_per_m * np.asarray(distance_m, float))


@dataclass
class Calibration:
    """What :func:`calibrate` found. Lengths [m], angles [rad]; residuals (N, 3) in the tracker frame."""

    geometry: Geometry
    nominal: Geometry
    T_tracker_world: np.ndarray
    delta: np.ndarray                      # (33,) geometry deltas (27) and the tracker's step from its start (6, zeros)
    std: np.ndarray                        # (33,) one std from the kept directions
    identifiable: np.ndarray               # (33,) bool: the parameter lies (to 1e-3) in the kept subspace
    covariance: np.ndarray                 # (33, 33)
    singular_values: np.ndarray            # scaled, weighted Jacobian at the solution
    rank: int
    dropped: list[dict]                    # per dropped direction: singular value (relative) and its largest parameters
    residual_before: np.ndarray            # (N, 3) data sheet geometry, best-fit tracker placement
    residual_after: np.ndarray             # (N, 3)
    nest_residual_before: np.ndarray
    nest_residual_after: np.ndarray
    sigma: float                           # a-posteriori std of unit weight
    iterations: int
    cost_history: list[float] = field(default_factory=list)
    T_tracker_world_before: np.ndarray | None = None
    kept_basis: np.ndarray | None = None   # (33, rank) orthonormal basis of the kept directions, scaled parameters

    def kept_projection(self, vector: np.ndarray) -> np.ndarray:
        """The part of a (33,) SI parameter vector the data determine (projected on the kept directions in
        the scaled space, returned in SI units): what a calibration can be checked on."""
        u = np.asarray(vector, float) / SCALE
        return (self.kept_basis @ (self.kept_basis.T @ u)) * SCALE

    @property
    def names(self) -> tuple[str, ...]:
        return PARAMETER_NAMES


def _weights(sigma, n: int) -> np.ndarray:
    if sigma is None:
        return np.ones(n)
    s = np.broadcast_to(np.asarray(sigma, float), (n,))
    return 1.0 / s


def calibrate(q: np.ndarray, measured: np.ndarray, nominal: Geometry, *, sigma=None,
              nests_world: np.ndarray | None = None, nests_measured: np.ndarray | None = None,
              nest_sigma=None, rcond: float = RCOND, max_iterations: int = 30, tolerance: float = 1e-12,
              T_tracker_start: np.ndarray | None = None) -> Calibration:
    """Calibrate ``nominal`` on tracker readings ``measured`` (N, 3) at link angles ``q`` (N, 6).

    ``sigma``: the readings' noise std per point (N,) or scalar [m] (weights); nests: world positions
    (K, 3) and their readings (K, 3), ``nest_sigma`` their std. The tracker's start placement is the
    best fit of the data sheet's focal points (and the nests) onto the readings (Kabsch); the
    residual "before" is the data sheet's geometry with that placement refined alone (Gauss-Newton
    on the six tracker columns), so before/after differ only by the robot's geometry.
    """
    q = np.atleast_2d(np.asarray(q, float))
    measured = np.asarray(measured, float)
    n = q.shape[0]
    has_nests = nests_world is not None and len(nests_world) > 0
    nests_world = np.asarray(nests_world, float) if has_nests else None
    nests_measured = np.asarray(nests_measured, float) if has_nests else None
    target = np.vstack([measured, nests_measured]) if has_nests else measured
    w_points = _weights(sigma, n)
    w = np.concatenate([w_points, _weights(nest_sigma, nests_world.shape[0])]) if has_nests else w_points
    w_rows = np.repeat(w, 3)
    if T_tracker_start is None:
        source = focal_points(nominal, q)
        if has_nests:
            source = np.vstack([source, nests_world])
        T_tracker_start = best_fit_transform(source, target, w**2)

    def residual(geometry, T):
        return (target - predicted_readings(geometry, T, q, nests_world)).reshape(-1) * w_rows

    def solve(geometry, T, columns, iterations):
        history = []
        x = np.zeros(N_PARAMETERS)
        r = residual(geometry, T)
        cost = float(r @ r)
        history.append(cost)
        it = 0
        for it in range(1, iterations + 1):
            J = measurement_jacobian(geometry, T, q, nests_world) * w_rows[:, None]
            Js = J[:, columns] * SCALE[columns]
            U, s, Vt = np.linalg.svd(Js, full_matrices=False)
            keep = s > rcond * s[0]
            step_scaled = Vt[keep].T @ ((U[:, keep].T @ r) / s[keep])
            step = np.zeros(N_PARAMETERS)
            step[columns] = step_scaled * SCALE[columns]
            factor = 1.0
            for _ in range(20):
                trial_x = x + factor * step
                trial_g = nominal.with_deltas(trial_x[:27])
                trial_T = update_tracker(T, factor * step[27:])
                r_trial = residual(trial_g, trial_T)
                c_trial = float(r_trial @ r_trial)
                if c_trial <= cost * (1.0 + 1e-12):
                    break
                factor *= 0.5
            else:
                break
            x[:27] = trial_x[:27]
            geometry, T, r = trial_g, trial_T, r_trial
            converged = cost - c_trial <= tolerance * max(cost, 1e-300) or np.max(np.abs(factor * step_scaled)) < 1e-10
            cost = c_trial
            history.append(cost)
            if converged:
                break
        J = measurement_jacobian(geometry, T, q, nests_world) * w_rows[:, None]
        Js = J[:, columns] * SCALE[columns]
        U, s, Vt = np.linalg.svd(Js, full_matrices=False)
        keep = s > rcond * s[0]
        info = (s, keep, Vt)
        return geometry, T, x, cost, history, info, it

    all_columns = np.arange(N_PARAMETERS)
    tracker_columns = np.arange(27, 33)
    # before: the data sheet's geometry, the tracker placed at its best
    _, T_before, _, _, _, _, _ = solve(nominal, T_tracker_start, tracker_columns, 10)
    r_before = (target - predicted_readings(nominal, T_before, q, nests_world))
    geometry, T, x, cost, history, (s, keep, Vt), iterations = solve(nominal, T_before, all_columns, max_iterations)
    rank = int(keep.sum())
    m = w_rows.size
    sigma0 = math.sqrt(cost / max(m - rank, 1))
    Vk = Vt[keep].T
    cov_scaled = sigma0**2 * (Vk / s[keep] ** 2) @ Vk.T
    covariance = cov_scaled * np.outer(SCALE, SCALE)
    std = np.sqrt(np.diag(covariance))
    in_kept = np.linalg.norm(Vk, axis=1)  # length of each unit parameter direction inside the kept subspace
    identifiable = in_kept > 1.0 - 1e-3
    dropped = []
    for i in np.flatnonzero(~keep):
        v = Vt[i]
        order = np.argsort(-np.abs(v))[:4]
        dropped.append({"singular_value_relative": float(s[i] / s[0]),
                        "combination": {PARAMETER_NAMES[k]: float(v[k]) for k in order if abs(v[k]) > 0.05}})
    r_after = target - predicted_readings(geometry, T, q, nests_world)
    delta = np.concatenate([geometry.deltas_from(nominal), np.zeros(6)])
    return Calibration(
        geometry=geometry, nominal=nominal, T_tracker_world=T, delta=delta, std=std, identifiable=identifiable,
        covariance=covariance, singular_values=s / s[0], rank=rank, dropped=dropped,
        residual_before=r_before[:n], residual_after=r_after[:n],
        nest_residual_before=r_before[n:], nest_residual_after=r_after[n:], sigma=sigma0,
        iterations=iterations, cost_history=history, T_tracker_world_before=T_before, kept_basis=Vk)


def focal_point_std(calibration: Calibration, q: np.ndarray, located_at: np.ndarray | None = None) -> np.ndarray:
    """The calibrated focal point's own error at link angles ``q`` (N, 6): 3-D std [m] (N,) from the
    geometry's covariance (first order, world frame): sqrt(trace(J_g C_g J_g^T)) per pose, J_g the
    focal point's derivative by the 27 geometry deltas (:func:`measurement_jacobian` with the tracker
    at the world frame), C_g their covariance. It falls as 1/sqrt(poses) while the tracker's noise
    sets the residual; a held-out pose's residual is sqrt(noise² + this²), so the held-out rms alone
    cannot tell an adequate calibration from a noisy tracker (Mooring, Roth & Driels 1991, ch. 8).
    ``located_at`` (6,): the std of the focal point's displacement from that pose instead (a seam
    whose start point is located: what is common to both, the base's registration, drops out)."""
    q = np.atleast_2d(np.asarray(q, float))

    def jacobian(x):
        return measurement_jacobian(calibration.geometry, np.eye(4), x).reshape(x.shape[0], 3, N_PARAMETERS)[:, :, :N_GEOMETRY]

    J = jacobian(q)
    if located_at is not None:
        J = J - jacobian(np.atleast_2d(np.asarray(located_at, float)))
    C = calibration.covariance[:N_GEOMETRY, :N_GEOMETRY]
    return np.sqrt(np.maximum(np.einsum("nik,kl,nil->n", J, C, J), 0.0))


def position_errors(geometry: Geometry, T_tracker_world: np.ndarray, q: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """|reading - prediction| per pose (N,) [m]."""
    return np.linalg.norm(np.asarray(measured, float) - tracker_readings(focal_points(geometry, q), T_tracker_world), axis=1)


def geometry_document(geometry: Geometry) -> dict:
    """The calibrated geometry as kinematics/1 holds it: the modified-DH table and the focal point [m, rad]."""
    return {"convention": "modified", "alpha": geometry.alpha.tolist(), "a": geometry.a.tolist(), "d": geometry.d.tolist(),
            "theta_offset": geometry.theta_offset.tolist(), "tool_xyz": geometry.p_tool.tolist()}


def config_with_geometry(config, document: dict):
    """A robot config (:class:`rx90.config.RobotConfig`) with a calibrated modified-DH table and focal point.

    ``document``: :func:`geometry_document`'s keys. The base placement and the tool's orientation stay
    the config's (a position-only calibration does not see the tool's orientation; the base is the
    world frame's definition). Only modified-DH configs are calibrated (the fit works on their table).
    """
    from rx90.errors import Rx90Error

    k = config.kinematics
    if k.convention != "modified":
        raise Rx90Error(f"calibrated kinematics apply to a modified-DH config, this one is {k.convention!r}",
                        file=config.source, field="kinematics.convention")
    values = {}
    for name in ("alpha", "a", "d", "theta_offset"):
        v = np.asarray(document.get(name), float).reshape(-1)
        if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v)):
            raise Rx90Error(f"calibrated kinematics: {name} must be 6 finite numbers", field=name)
        values[name] = v.tolist()
    tool = np.asarray(document.get("tool_xyz"), float).reshape(-1)
    if tool.shape != (3,) or not np.all(np.isfinite(tool)):
        raise Rx90Error("calibrated kinematics: tool_xyz must be 3 finite numbers", field="tool_xyz")
    kinematics = k.model_copy(update=values)
    T = config.tool.T_flange_tool.model_copy(update={"xyz": tool.tolist()})
    return config.model_copy(update={"kinematics": kinematics, "tool": config.tool.model_copy(update={"T_flange_tool": T})})
