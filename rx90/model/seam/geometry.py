"""Weld seams as Cartesian references: lines, corners with a blend, polylines (thesis 5.5).

A seam is a sequence of straight segments in a workpiece frame; each interior corner is rounded
by a cubic Bézier blend of radius r that is tangent to both segments and stays within 0.03 % of
r from the circular arc (thesis 5.5.2: "a cubic spline close to a circular arc"). The focal point
travels along it with the ramped-sine speed profile of thesis 5.4 (rest, accelerate, constant
speed, decelerate, rest), its ramp given by a duration or by a peak acceleration
(``SeamProfile``). Orientation ``follow``: tool x along the seam tangent, z along the beam;
``fixed``: tool x kept along the first tangent (thesis 5.5.3). The seam frame used for the path
error is always the tangent frame (DESIGN.md: x along the travel, z along the beam, y = z x x).

Public API: ``SeamGeometry`` (``from_config``, ``position``, ``tangent``, ``length``),
``seam_path(seam, *, speed=None, radius=None) -> SeamPath``, ``SeamPath``,
``seam_start(robot, seam, path) -> q`` (the IK solution of the seam's branch at its first pose).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rx90.config import SeamConfig
from rx90.errors import Rx90Error
from rx90.model.seam.cartesian import CartesianPath, path_frame, path_frames, ramped_sine_profile

_SAMPLES_PER_BLEND = 2000  # arc-length table of a blend (speed error ~1e-5)


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class _Piece:
    kind: str  # "line" | "blend"
    s0: float
    length: float
    start: np.ndarray
    direction: np.ndarray | None = None  # line
    control: np.ndarray | None = None  # blend: 4 Bézier control points
    u_table: np.ndarray | None = None  # blend: Bézier parameter per arc-length sample
    s_table: np.ndarray | None = None


def _bezier(control: np.ndarray, u: np.ndarray):
    """Point and derivative d/du of the Bézier curve with ``control`` points (any degree) at u (N,)."""
    n = control.shape[0] - 1
    u = np.asarray(u, float)[:, None]

    def bernstein(points, degree):
        return sum(math.comb(degree, i) * u**i * (1 - u) ** (degree - i) * points[i] for i in range(degree + 1))

    point = bernstein(control, n)
    derivative = bernstein(n * np.diff(control, axis=0), n - 1)
    return point, derivative


def _curvature(control: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Curvature [1/m] of a Bézier curve at u (second derivative by differencing the first)."""
    _, d1 = _bezier(control, u)
    _, d2 = _bezier((control.shape[0] - 1) * np.diff(control, axis=0), u)
    return np.linalg.norm(np.cross(d1, d2), axis=1) / np.linalg.norm(d1, axis=1) ** 3


def _g2_spacing(turn: float) -> tuple[float, float]:
    """(spacing a, peak curvature) of the unit quintic blend of a corner turning by ``turn`` [rad].

    The quintic has its first three control points on the incoming line (at distances 1, 1 - a,
    1 - 2a before the vertex) and its last three on the outgoing one: curvature 0 at both ends,
    so the tangent (and a following head's yaw rate) changes without a step. The spacing a is the
    one of smallest peak curvature; the blend for radius r is this one scaled by r x peak.
    """
    u = np.linspace(0.0, 1.0, 2001)
    d1, d2 = np.array([1.0, 0.0, 0.0]), np.array([math.cos(turn), math.sin(turn), 0.0])
    best = (math.inf, 0.3)
    for a in np.linspace(0.1, 0.5, 81):
        control = np.stack([-d1, -d1 * (1 - a), -d1 * (1 - 2 * a), d2 * (1 - 2 * a), d2 * (1 - a), d2])
        peak = float(_curvature(control, u).max())
        best = min(best, (peak, float(a)))
    return best[1], best[0]


#: Corner blends: ``arc`` the cubic Bézier within 0.03 % of the circular arc of radius r (curvature
#: jumps from 0 to 1/r where it meets the lines); ``g2`` the quintic with zero curvature at both
#: ends and peak curvature 1/r (curvature continuous: no step in a following head's yaw rate).
BLENDS = ("arc", "g2")


class SeamGeometry:
    """The seam's centre line in world coordinates as a function of the arc length s [m]."""

    def __init__(self, points_world: np.ndarray, radii: list[float], blend: str = "arc"):
        if blend not in BLENDS:
            raise Rx90Error(f"blend must be one of {list(BLENDS)}, got {blend!r}", field="blend")
        pts = np.asarray(points_world, float)
        self.points = pts
        directions = np.diff(pts, axis=0)
        lengths = np.linalg.norm(directions, axis=1)
        directions = directions / lengths[:, None]
        # trim each segment by the blend's tangent length d = r tan(theta/2) at both ends
        trims = []
        for k, r in enumerate(radii):
            cos_turn = float(np.clip(directions[k] @ directions[k + 1], -1.0, 1.0))
            turn = math.acos(cos_turn)
            if turn > math.radians(179.0):
                raise Rx90Error(f"corner at point {k + 1} turns back on itself ({math.degrees(turn):.1f} deg)", field="points")
            if blend == "arc":
                trims.append((r * math.tan(turn / 2.0), turn, None))
            else:
                spacing, peak = _g2_spacing(turn)
                trims.append((r * peak, turn, spacing))
        pieces: list[_Piece] = []
        s = 0.0
        for k in range(len(directions)):
            before = trims[k - 1][0] if k > 0 else 0.0
            after = trims[k][0] if k < len(trims) else 0.0
            line_length = lengths[k] - before - after
            if line_length < -1e-12:
                raise Rx90Error(
                    f"segment {k} ({lengths[k] * 1e3:.1f} mm) is too short for the corner radii at its ends", field="radius"
                )
            start = pts[k] + before * directions[k]
            if line_length > 1e-12:
                pieces.append(_Piece("line", s, line_length, start, direction=directions[k]))
                s += line_length
            if k < len(trims) and trims[k][0] > 1e-12:
                d, turn, spacing = trims[k]
                radius = radii[k]
                p0 = pts[k + 1] - d * directions[k]
                p3 = pts[k + 1] + d * directions[k + 1]
                if spacing is None:
                    handle = 4.0 / 3.0 * math.tan(turn / 4.0) * radius  # Bézier arc approximation
                    control = np.stack([p0, p0 + handle * directions[k], p3 - handle * directions[k + 1], p3])
                else:
                    a = spacing * d
                    control = np.stack([p0, p0 + a * directions[k], p0 + 2 * a * directions[k],
                                        p3 - 2 * a * directions[k + 1], p3 - a * directions[k + 1], p3])
                u = np.linspace(0.0, 1.0, _SAMPLES_PER_BLEND + 1)
                point, _ = _bezier(control, u)
                seg = np.linalg.norm(np.diff(point, axis=0), axis=1)
                s_table = np.concatenate([[0.0], np.cumsum(seg)])
                pieces.append(_Piece("blend", s, float(s_table[-1]), p0, control=control, u_table=u, s_table=s_table))
                s += float(s_table[-1])
        self.pieces = pieces
        self.length = s

    @classmethod
    def from_config(cls, seam: SeamConfig, radius: float | None = None) -> "SeamGeometry":
        R = _rpy_matrix(seam.workpiece.rpy)
        pts = np.asarray(seam.points, float) @ R.T + np.asarray(seam.workpiece.xyz, float)
        if seam.type == "line":
            radii = []
        elif seam.type == "corner":
            radii = [float(seam.radius if radius is None else radius)]
        else:
            radii = [float(r) for r in seam.radii] if radius is None else [float(radius)] * (len(seam.points) - 2)
        return cls(pts, radii, seam.blend)

    def evaluate(self, s: np.ndarray):
        """Position (N, 3) [m] and unit tangent (N, 3) at arc lengths s [m] (clipped to the seam)."""
        s = np.clip(np.asarray(s, float), 0.0, self.length)
        position = np.empty((s.size, 3))
        tangent = np.empty((s.size, 3))
        starts = np.array([p.s0 for p in self.pieces])
        index = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(self.pieces) - 1)
        for k, piece in enumerate(self.pieces):
            rows = index == k
            if not rows.any():
                continue
            local = s[rows] - piece.s0
            if piece.kind == "line":
                position[rows] = piece.start + local[:, None] * piece.direction
                tangent[rows] = piece.direction
            else:
                u = np.interp(local, piece.s_table, piece.u_table)
                point, derivative = _bezier(piece.control, u)
                position[rows] = point
                tangent[rows] = derivative / np.linalg.norm(derivative, axis=1, keepdims=True)
        return position, tangent


@dataclass(frozen=True)
class SeamPath:
    """A seam sampled in time: the Cartesian reference plus the seam frame for the path error."""

    seam: SeamConfig
    geometry: SeamGeometry
    path: CartesianPath
    R_world_seam: np.ndarray  # (N, 3, 3) seam frame: x tangent, z beam, y = z x x
    speed: float
    radius: float | None


def seam_path(seam: SeamConfig, *, speed: float | None = None, radius: float | None = None) -> SeamPath:
    """Sample a seam at its set-point rate with the ramped-sine profile (thesis 5.4, 5.5)."""
    geometry = SeamGeometry.from_config(seam, radius)
    speed = float(seam.speed if speed is None else speed)
    prof = seam.profile
    ramp = prof.ramp_time(speed)
    if geometry.length < speed * ramp:
        reach = f"in {ramp:g} s" + (f" at {prof.max_acceleration:g} m/s^2" if prof.max_acceleration is not None else "")
        raise Rx90Error(
            f"seam of {geometry.length * 1e3:.1f} mm is too short to reach {speed * 1e3:.0f} mm/s {reach}",
            file=seam.source, field="speed",
        )
    duration = prof.rest_before + geometry.length / speed + ramp + prof.rest_after
    n = int(math.floor(duration * seam.rate_hz)) + 1
    t = np.arange(n) / seam.rate_hz
    s, sd, sdd = ramped_sine_profile(t, length=geometry.length, speed=speed, acceleration_time=ramp,
                                     start_time=prof.rest_before)
    position, tangent = geometry.evaluate(s)
    R_wp = _rpy_matrix(seam.workpiece.rpy)
    beam = R_wp @ np.asarray(seam.beam, float)
    R_seam = path_frames(tangent, np.broadcast_to(beam, tangent.shape))
    if seam.orientation == "follow":
        R_tool = R_seam
    else:
        R_tool = np.broadcast_to(path_frame(tangent[0], beam), R_seam.shape).copy()
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = R_tool
    poses[:, :3, 3] = position
    twist = np.zeros((n, 6))
    twist[:, :3] = sd[:, None] * tangent
    if seam.orientation == "follow":
        # angular velocity of the tool frame: omega = sd * vee(dR/ds R^T), by central differences in s
        ds = 1e-6
        p_plus, t_plus = geometry.evaluate(s + ds)
        p_minus, t_minus = geometry.evaluate(s - ds)
        span = (np.clip(s + ds, 0, geometry.length) - np.clip(s - ds, 0, geometry.length))[:, None]
        dtangent = (t_plus - t_minus) / np.where(span > 0, span, 1.0)
        omega_per_s = np.cross(tangent, dtangent)  # rotation of x about the beam (planar seams)
        twist[:, 3:] = sd[:, None] * omega_per_s
    path = CartesianPath(t=t, T_world_tcp=poses, distance=s, speed=sd, acceleration=sdd, twist=twist)
    return SeamPath(seam, geometry, path, R_seam, speed, None if seam.type == "line" else (radius if radius is not None else seam.radius))


def seam_start(robot, seam: SeamConfig, path: CartesianPath) -> np.ndarray:
    """Joint angles [rad] of the seam's IK branch (shoulder, elbow, wrist) at its first pose.

    Raises Rx90Error naming the seam file when the start is unreachable or has no solution of
    that branch within the joint limits.
    """
    try:
        solutions = robot.ik(path.T_world_tcp[0])
    except Rx90Error as exc:
        raise Rx90Error(f"the seam's start point is not reachable: {exc.message}", file=seam.source, field="points[0]") from None
    wanted = (seam.ik.shoulder, seam.ik.elbow, seam.ik.wrist)
    for sol in solutions:
        if (sol.shoulder, sol.elbow, sol.wrist) == wanted:
            return sol.q
    have = ", ".join(f"{s.shoulder}/{s.elbow}/{s.wrist}" for s in solutions)
    raise Rx90Error(f"the start point has no solution {'/'.join(wanted)} within the joint limits (available: {have})",
                    file=seam.source, field="ik")
