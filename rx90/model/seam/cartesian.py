"""Cartesian references: the straight-line motion experiment of thesis 5.4 (figs 5.3, 5.4).

The laser focal point (TCP) moves along a straight line from A to B at constant speed with a
ramped-sine acceleration and deceleration (thesis 5.4: rest until 1.0 s, accelerate to 100 mm/s
between 1.0 s and 1.25 s, decelerate likewise before coming to rest; 12 s in all). The laser
head stays aligned with the trajectory frame (x^(t), y^(t), z^(t)) (DESIGN.md "seam frame"):
x along the path tangent (direction of travel), z along the laser beam (pointing at the
workpiece), y = z x x. Samples at the set-point rate (250 Hz); the joint set-points come from the
closed-form inverse kinematics (``Robot.ik_path``) and the joint velocities from the Jacobian.

Public API
----------
``ramped_sine_profile(t, *, length, speed, acceleration_time, start_time) -> (s, sd, sdd)``,
``path_frame(tangent, beam) -> R_world_path``, ``path_frames(tangents, beams)``, ``straight_line(*, start, direction, ...) ->
CartesianPath``, ``thesis_straight_line(**overrides) -> CartesianPath``,
``joint_reference(robot, path, *, q_start=None) -> (q_ref, qd_ref)``,
``joint_velocities(robot, q_ref, twist) -> qd_ref``, ``CartesianPath``,
``THESIS_LINE_START``, ``THESIS_LINE_DIRECTION``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rx90.errors import Rx90Error

#: Start point A of the thesis straight line, world frame [m]: 0.60 m in front of the robot,
#: 0.30 m above the floor plate (0.12 m below the J2 axis), so that the line y = -0.4125 ..
#: +0.5625 m passes closest to axis 1 after 0.4125 m, i.e. at t = 5.25 s at 100 mm/s: the
#: velocity reversal of joints 2, 3 and 5 that thesis 5.4 reports at about 5.25 s / 400 mm.
THESIS_LINE_START = (0.60, -0.4125, 0.30)
#: Direction of travel: across the workspace, world +y (horizontal plane).
THESIS_LINE_DIRECTION = (0.0, 1.0, 0.0)
#: Laser beam direction: straight down onto the workpiece.
THESIS_BEAM = (0.0, 0.0, -1.0)


@dataclasses.dataclass(frozen=True)
class CartesianPath:
    """A sampled TCP reference.

    ``t`` (N,) [s]; ``T_world_tcp`` (N, 4, 4) reference poses (tool frame = path frame);
    ``distance`` (N,) travelled path length [m]; ``speed`` (N,) [m/s]; ``acceleration`` (N,)
    [m/s²] along the path; ``twist`` (N, 6) TCP velocity (linear, angular) in world axes
    [m/s, rad/s].
    """

    t: np.ndarray
    T_world_tcp: np.ndarray
    distance: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray
    twist: np.ndarray

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(self.t[1] - self.t[0])


def ramped_sine_profile(t, *, length: float, speed: float, acceleration_time: float, start_time: float):
    """Path coordinate s(t) [m], its rate [m/s] and acceleration [m/s²]: ramped-sine start and stop.

    Acceleration phase, tau = t - start_time in [0, T_a] (thesis fig 5.4b/c)::

        sdd = (V / T_a) (1 - cos(2 pi tau / T_a)),   sd = V (tau/T_a - sin(2 pi tau/T_a) / (2 pi)),

    so acceleration and jerk are zero at both ends; then constant speed V; the deceleration
    mirrors the acceleration and ends after ``length`` [m] at ``start_time + length/V + T_a``.
    """
    t = np.asarray(t, float)
    V, Ta, L = float(speed), float(acceleration_time), float(length)
    if V <= 0 or Ta <= 0 or L <= 0:
        raise Rx90Error("speed, acceleration time and length must be positive", field="profile")
    if L < V * Ta:
        raise Rx90Error(f"line too short ({L:.4g} m) to reach {V:.4g} m/s in {Ta:.4g} s; needs >= {V * Ta:.4g} m",
                        field="length")
    motion_time = L / V + Ta

    def accelerating(tau):
        phase = 2.0 * math.pi * tau / Ta
        s = V * (tau**2 / (2.0 * Ta) + Ta * (np.cos(phase) - 1.0) / (4.0 * math.pi**2))
        sd = V * (tau / Ta - np.sin(phase) / (2.0 * math.pi))
        sdd = V / Ta * (1.0 - np.cos(phase))
        return s, sd, sdd

    tau = np.clip(t - start_time, 0.0, motion_time)
    s = np.empty_like(tau)
    sd = np.empty_like(tau)
    sdd = np.empty_like(tau)
    first = tau < Ta
    last = tau > motion_time - Ta
    middle = ~first & ~last
    s[first], sd[first], sdd[first] = accelerating(tau[first])
    s[middle] = V * Ta / 2.0 + V * (tau[middle] - Ta)
    sd[middle] = V
    sdd[middle] = 0.0
    s_mirror, sd_mirror, sdd_mirror = accelerating(motion_time - tau[last])
    s[last], sd[last], sdd[last] = L - s_mirror, sd_mirror, -sdd_mirror
    outside = (t < start_time) | (t > start_time + motion_time)
    sd[outside] = 0.0
    sdd[outside] = 0.0
    return s, sd, sdd


def path_frame(tangent, beam) -> np.ndarray:
    """Rotation R_world_path: x along ``tangent``, z along ``beam`` made perpendicular, y = z x x."""
    x = np.asarray(tangent, float)
    x = x / np.linalg.norm(x)
    beam = np.asarray(beam, float)
    z = beam - (beam @ x) * x
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise Rx90Error("the laser beam must not be parallel to the path", field="beam")
    z = z / norm
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def path_frames(tangent: np.ndarray, beam: np.ndarray) -> np.ndarray:
    """:func:`path_frame` for many samples: (n, 3) tangents and beams -> (n, 3, 3)."""
    x = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)
    z = beam - np.einsum("ni,ni->n", beam, x)[:, None] * x
    norm = np.linalg.norm(z, axis=1, keepdims=True)
    if np.any(norm < 1e-9):
        raise Rx90Error("the laser beam must not be parallel to the path", field="beam")
    z = z / norm
    return np.stack([x, np.cross(z, x), z], axis=-1)


def reference_path_frames(robot, q_ref: np.ndarray) -> np.ndarray:
    """Seam frames (N, 3, 3) estimated from the reference: x along the reference focal point's travel,
    z along the tool's beam axis made perpendicular (the frame of :func:`rx90.model.seam.cartesian.path_frame`).

    The measurement does not carry the seam frame; at rest the nearest travelling sample's tangent is held.
    """
    T = robot.fk(q_ref)
    position, beam = T[:, :3, 3], T[:, :3, 2]
    velocity = np.gradient(position, axis=0)
    speed = np.linalg.norm(velocity, axis=1)
    moving = np.flatnonzero(speed > 1e-3 * max(float(speed.max()), 1e-300))
    if moving.size == 0:
        return np.tile(np.eye(3), (q_ref.shape[0], 1, 1))
    nearest = moving[np.clip(np.searchsorted(moving, np.arange(q_ref.shape[0])), 0, moving.size - 1)]
    return np.stack([path_frame(velocity[k], beam[i]) for i, k in enumerate(nearest)])



def straight_line(
    *,
    start,
    direction,
    speed: float = 0.1,
    acceleration_time: float = 0.25,
    rest_before: float = 1.0,
    rest_after: float = 1.0,
    duration: float | None = 12.0,
    length: float | None = None,
    beam=THESIS_BEAM,
    rate_hz: float = 250.0,
) -> CartesianPath:
    """A straight line from ``start`` [m] along ``direction`` with the ramped-sine profile.

    Give ``duration`` [s] (total, including ``rest_before`` and ``rest_after``; the length is
    then speed x (duration - rests - acceleration_time)) or ``length`` [m] (then the duration
    follows). Orientation: the path frame of :func:`path_frame` (constant along a line).
    Sampled at ``rate_hz`` from t = 0.
    """
    if length is None:
        if duration is None:
            raise Rx90Error("give the line's duration or length", field="duration")
        length = speed * (duration - rest_before - rest_after - acceleration_time)
    else:
        duration = rest_before + length / speed + acceleration_time + rest_after
    direction = np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    start = np.asarray(start, float)
    n_samples = int(round(duration * rate_hz)) + 1
    t = np.arange(n_samples) / rate_hz
    s, sd, sdd = ramped_sine_profile(t, length=length, speed=speed, acceleration_time=acceleration_time,
                                     start_time=rest_before)
    R = path_frame(direction, beam)
    poses = np.tile(np.eye(4), (n_samples, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = start + s[:, None] * direction
    twist = np.zeros((n_samples, 6))
    twist[:, :3] = sd[:, None] * direction
    return CartesianPath(t=t, T_world_tcp=poses, distance=s, speed=sd, acceleration=sdd, twist=twist)


def thesis_straight_line(**overrides) -> CartesianPath:
    """The straight-line experiment of thesis 5.4: 100 mm/s, 0.25 s ramped-sine phases, 12 s.

    From :data:`THESIS_LINE_START` along :data:`THESIS_LINE_DIRECTION`, beam down; 0.975 m.
    Keyword ``overrides`` go to :func:`straight_line` (e.g. ``duration=4.0`` for a shorter run).
    """
    settings = dict(start=THESIS_LINE_START, direction=THESIS_LINE_DIRECTION, speed=0.1, acceleration_time=0.25,
                    rest_before=1.0, rest_after=1.0, duration=12.0, beam=THESIS_BEAM, rate_hz=250.0)
    settings.update(overrides)
    return straight_line(**settings)


def joint_reference(robot, path: CartesianPath, *, q_start=None) -> tuple[np.ndarray, np.ndarray]:
    """Joint set-points (N, 6) [rad] and velocities (N, 6) [rad/s] for a Cartesian path.

    Positions by ``robot.ik_path`` (one continuous IK branch from ``q_start``; default: the
    solution at the first pose with shoulder right, elbow up, wrist no-flip, or else the first
    within the limits); velocities qd = J(q)^-1 twist with the TCP Jacobian.
    """
    if q_start is None:
        solutions = [s for s in robot.ik(path.T_world_tcp[0]) if s.within_limits]
        if not solutions:
            raise Rx90Error("the path's first pose is not reachable within the joint limits", field="path")
        preferred = [s for s in solutions if (s.shoulder, s.elbow, s.wrist) == ("right", "up", "noflip")]
        q_start = (preferred or solutions)[0].q
    q_ref = robot.ik_path(path.T_world_tcp, np.asarray(q_start, float))
    if q_ref.shape[0] != path.t.shape[0]:
        raise Rx90Error(f"the path leaves the workspace at sample {q_ref.shape[0]} (t = {path.t[q_ref.shape[0]]:.3f} s)",
                        field="path")
    return q_ref, joint_velocities(robot, q_ref, path.twist)


def joint_velocities(robot, q_ref: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Joint velocities [rad/s] of a joint path for the TCP twist (N, 6): qd = J(q)^-1 twist.

    The exact derivative of the IK path (what the robot's motion generator sends with the
    set-points), not a finite difference of the sampled angles.
    """
    jacobians = np.stack([robot.jacobian(q) for q in q_ref]) if len(q_ref) else np.empty((0, 6, 6))
    return np.linalg.solve(jacobians, np.asarray(twist, float)[..., None])[..., 0]  # one LAPACK solve per sample
