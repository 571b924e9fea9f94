"""Forward and closed-form inverse kinematics of PUMA-type 6R arms (RX90B, PUMA 560).

One canonical convention: modified Denavit-Hartenberg (Khalil-Kleinfinger; Craig), the link
transform of joint j being (Khalil & Dombre 2002, eq. 3.2; Craig 2005, eq. 3.6)

    T_{j-1,j} = Rx(alpha_{j-1}) Tx(a_{j-1}) Rz(theta_j) Tz(d_j),   theta_j = q_j + theta_offset_j.

Arrays are indexed by joint: ``alpha[j-1]``, ``a[j-1]`` are the twist and length *before* joint j
(from axis j-1 to axis j), ``d[j-1]`` and ``theta_offset[j-1]`` belong to joint j. Standard (distal)
DH data are regrouped into this form by :meth:`DHChain.from_standard_dh`.

Frames: world -> base (``T_world_base``) -> joint frames 1..6 -> flange (= joint frame 6) ->
tool centre point, TCP (``T_flange_tool``). Units: rad, m.

The inverse kinematics is the classic geometric/Paul decomposition for arms whose axis 1 is
perpendicular to axis 2, axes 2 and 3 are parallel and axes 4, 5, 6 meet in one point (spherical
wrist): the wrist centre fixes q1, q2, q3 (two shoulder x two elbow solutions), the wrist
orientation then fixes q4, q5, q6 (two wrist solutions), eight in all (thesis 2.2; Khalil & Dombre
2002, chapter 4, Paul's method and its Staubli RX-90 example; Craig 2005, chapter 4, Pieper's
decoupling and the PUMA 560 example; Paul & Zhang 1986 for the PUMA 560).
At q5 = 0 (sin theta_5 = 0) axes 4 and 6 align and only q4 + q6 (or q6 - q4) is determined: the
wrist singularity of thesis 2.2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np

from rx90.errors import Rx90Error

TWO_PI = 2.0 * math.pi

#: Tolerance of the structural checks (|cos alpha|, |sin alpha|, lengths) [rad or m].
STRUCTURE_TOL = 1e-9
#: |sin theta_5| below which the wrist counts as singular in :func:`ik` and :func:`ik_path` [-].
#: Below it q4 is not computable from the pose; any q4 then reproduces the pose to about this
#: many radians, so it is kept far below the 1e-9 rad accuracy the solver is tested to.
WRIST_SINGULAR_TOL = 1e-10
#: Slack on cos(elbow angle) and on the shoulder-cylinder test for poses on the workspace boundary.
_ELBOW_COS_SLACK = 1e-12
_SHOULDER_SLACK_M2 = 1e-14
#: Slack on joint-limit tests [rad], so a q generated exactly at a limit still counts as inside.
LIMIT_TOL = 1e-10

ShoulderLabel = Literal["right", "left"]
ElbowLabel = Literal["up", "down"]
WristLabel = Literal["noflip", "flip"]

#: (shoulder, elbow, wrist) of each configuration index: index = 4 * shoulder + 2 * elbow + wrist
#: with bit 0 = right / up / noflip and bit 1 = left / down / flip.
CONFIGURATIONS: tuple[tuple[ShoulderLabel, ElbowLabel, WristLabel], ...] = tuple(
    (shoulder, elbow, wrist)
    for shoulder in ("right", "left")
    for elbow in ("up", "down")
    for wrist in ("noflip", "flip")
)
_SHOULDER_SIGN = {"right": 1.0, "left": -1.0}
_ELBOW_SIGN = {"up": 1.0, "down": -1.0}
_WRIST_SIGN = {"noflip": 1.0, "flip": -1.0}


# --------------------------------------------------------------------------------------------
# elementary transforms


def _rot_x(angle: float) -> np.ndarray:
    """4x4 rotation about x by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _trans_x(length: float) -> np.ndarray:
    """4x4 translation along x by ``length`` [m]."""
    T = np.eye(4)
    T[0, 3] = length
    return T


def _rot_z_3(angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about z by ``angle`` (...) [rad]."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


def _rot_x_3(angle: float) -> np.ndarray:
    """3x3 rotation about x by ``angle`` [rad]."""
    return _rot_x(angle)[:3, :3]


def _inverse_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) (..., 4, 4): [R^T, -R^T p]."""
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    T_inv = np.zeros_like(T)
    R_t = np.swapaxes(R, -1, -2)
    T_inv[..., :3, :3] = R_t
    T_inv[..., :3, 3] = -np.einsum("...ij,...j->...i", R_t, p)
    T_inv[..., 3, 3] = 1.0
    return T_inv


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi) [rad]."""
    return np.remainder(np.asarray(angle, dtype=float) + math.pi, TWO_PI) - math.pi


def modified_dh_transforms(alpha, a, d, theta) -> np.ndarray:
    """Link transforms T_{j-1,j} of a modified-DH chain, Craig (2005) eq. (3.6).

    ``alpha`` [rad], ``a`` [m], ``d`` [m] have shape (n,); ``theta`` [rad] has shape (..., n)
    (joint angles including their offsets). Returns (..., n, 4, 4)::

        [[ cos th,         -sin th,          0,        a        ],
         [ sin th cos al,   cos th cos al,  -sin al,  -sin al d ],
         [ sin th sin al,   cos th sin al,   cos al,   cos al d ],
         [ 0,               0,               0,        1        ]]
    """
    theta = np.asarray(theta, dtype=float)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    T = np.zeros(theta.shape + (4, 4))
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st
    T[..., 0, 3] = a
    T[..., 1, 0] = st * ca
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -sa
    T[..., 1, 3] = -sa * d
    T[..., 2, 0] = st * sa
    T[..., 2, 1] = ct * sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = ca * d
    T[..., 3, 3] = 1.0
    return T


# --------------------------------------------------------------------------------------------
# the chain


def _vector6(value, name: str) -> np.ndarray:
    array = np.array(value, dtype=float).reshape(-1)
    if array.shape != (6,):
        raise Rx90Error(f"{name} must have 6 entries, one per joint, got {array.size}", field=name)
    if not np.all(np.isfinite(array)) and name not in ("q_min", "q_max"):
        raise Rx90Error(f"{name} must be finite, got {array.tolist()}", field=name)
    array.setflags(write=False)
    return array


def _transform(value, name: str) -> np.ndarray:
    T = np.eye(4) if value is None else np.array(value, dtype=float)
    if T.shape != (4, 4):
        raise Rx90Error(f"{name} must be a 4x4 homogeneous transform, got shape {T.shape}", field=name)
    R = T[:3, :3]
    if (
        not np.all(np.isfinite(T))
        or np.abs(R.T @ R - np.eye(3)).max() > 1e-9
        or np.linalg.det(R) < 0.0
        or np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 0.0
    ):
        raise Rx90Error(f"{name} must be a rigid transform (rotation block orthonormal, det +1, last row 0 0 0 1)", field=name)
    T.setflags(write=False)
    return T


@dataclass(frozen=True, eq=False)
class DHChain:
    """A 6R serial chain in modified DH (Khalil-Kleinfinger / Craig), with base and tool.

    T_{j-1,j} = Rx(alpha[j-1]) Tx(a[j-1]) Rz(q[j-1] + theta_offset[j-1]) Tz(d[j-1]),
    Khalil & Dombre (2002) eq. (3.2), Craig (2005) eq. (3.6).

    Attributes
    ----------
    alpha:
        (6,) [rad] twist from axis j-1 to axis j (about x_{j-1}), for j = 1..6.
    a:
        (6,) [m] distance from axis j-1 to axis j (along x_{j-1}).
    d:
        (6,) [m] offset along axis j (along z_j).
    theta_offset:
        (6,) [rad] theta_j = q_j + theta_offset_j.
    T_world_base:
        4x4 pose of the base frame (frame 0) in the world.
    T_flange_tool:
        4x4 pose of the tool centre point (TCP) in the flange frame, the flange being joint frame 6.
    q_min, q_max:
        (6,) [rad] joint limits; default -inf / +inf (no limits).
    convention:
        ``"modified"`` when built directly, ``"standard"`` when regrouped from standard DH by
        :meth:`from_standard_dh`, ``"urdf"`` when derived from link frames by
        :meth:`from_joint_frames`.
    T_joint_link:
        (6, 4, 4) constant transforms from joint frame j to the frame in which link j's inertia
        data are given: identities for a modified chain, the standard-DH link frames
        Tx(a_j) Rx(alpha_j) for a chain converted from standard DH, the URDF link frames for a
        chain derived from a URDF.
    require_closed_form_ik:
        If True (default) the constructor raises :class:`Rx90Error` naming the violated condition
        when the chain is not of the PUMA type that :func:`ik` solves. Pass False for chains used
        for forward kinematics only.
    """

    alpha: np.ndarray
    a: np.ndarray
    d: np.ndarray
    theta_offset: np.ndarray
    T_world_base: np.ndarray | None = None
    T_flange_tool: np.ndarray | None = None
    q_min: np.ndarray | None = None
    q_max: np.ndarray | None = None
    convention: Literal["modified", "standard", "urdf"] = "modified"
    T_joint_link: np.ndarray | None = None
    require_closed_form_ik: bool = True
    _ik_geometry: "PumaGeometry | None" = field(init=False, repr=False, default=None)
    _ik_unsupported_reason: str | None = field(init=False, repr=False, default=None)
    #: a calibrated chain (a PUMA-type table moved by tenths of a millimetre and hundredths of a
    #: degree, :mod:`rx90.model.arm.calibration`) has no closed form; its nearest PUMA-type table
    #: (:func:`_closed_form_neighbour`) gives the start and branch that Newton refines on this chain
    _ik_start: "DHChain | None" = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        set_field = object.__setattr__
        for name in ("alpha", "a", "d", "theta_offset"):
            set_field(self, name, _vector6(getattr(self, name), name))
        set_field(self, "T_world_base", _transform(self.T_world_base, "T_world_base"))
        set_field(self, "T_flange_tool", _transform(self.T_flange_tool, "T_flange_tool"))
        q_min = np.full(6, -np.inf) if self.q_min is None else self.q_min
        q_max = np.full(6, np.inf) if self.q_max is None else self.q_max
        set_field(self, "q_min", _vector6(q_min, "q_min"))
        set_field(self, "q_max", _vector6(q_max, "q_max"))
        if np.any(np.isnan(self.q_min)) or np.any(np.isnan(self.q_max)) or np.any(self.q_min > self.q_max):
            raise Rx90Error(
                f"joint limits need q_min <= q_max, got q_min={self.q_min.tolist()}, q_max={self.q_max.tolist()}",
                field="q_min",
            )
        if self.convention not in ("modified", "standard", "urdf"):
            raise Rx90Error(f"convention must be 'modified', 'standard' or 'urdf', got {self.convention!r}", field="convention")
        if self.T_joint_link is None:
            T_joint_link = np.broadcast_to(np.eye(4), (6, 4, 4)).copy()
        else:
            T_joint_link = np.array(self.T_joint_link, dtype=float)
            if T_joint_link.shape != (6, 4, 4):
                raise Rx90Error(f"T_joint_link must have shape (6, 4, 4), got {T_joint_link.shape}", field="T_joint_link")
            for j in range(6):
                _transform(T_joint_link[j], f"T_joint_link[{j}]")
        T_joint_link.setflags(write=False)
        set_field(self, "T_joint_link", T_joint_link)
        try:
            set_field(self, "_ik_geometry", PumaGeometry.from_chain(self))
        except Rx90Error as error:
            if self.require_closed_form_ik:
                raise
            set_field(self, "_ik_unsupported_reason", error.message)
            set_field(self, "_ik_start", _closed_form_neighbour(self))

    @classmethod
    def from_standard_dh(
        cls,
        alpha,
        a,
        d,
        theta_offset,
        T_world_base=None,
        T_flange_tool=None,
        q_min=None,
        q_max=None,
        *,
        require_closed_form_ik: bool = True,
    ) -> "DHChain":
        """Build the chain from standard (distal) DH parameters.

        Standard DH: T_{j-1,j} = Rz(theta_j) Tz(d_j) Tx(a_j) Rx(alpha_j) (Spong, Hutchinson &
        Vidyasagar 2006, section 3.2). The product Rz Tz [Tx Rx]_1 Rz Tz [Tx Rx]_2 ... is regrouped at the
        brackets: joint j of the modified chain takes alpha_prev_j = alpha_std_{j-1},
        a_prev_j = a_std_{j-1} (alpha_prev_1 = a_prev_1 = 0), same d and offset; the last
        Tx(a_6) Rx(alpha_6) moves into the flange->tool transform, so every TCP pose is unchanged.

        ``T_flange_tool`` here is given in the *standard* flange frame (standard link frame 6).
        The result stores ``T_joint_link[j] = Tx(a_std_j) Rx(alpha_std_j)``, the constant
        transform from modified joint frame j to standard link frame j, so link data given in
        standard-DH link frames can be moved into joint frames.
        """
        alpha_std = _vector6(alpha, "alpha")
        a_std = _vector6(a, "a")
        T_joint_link = np.stack([_trans_x(a_std[j]) @ _rot_x(alpha_std[j]) for j in range(6)])
        T_stdflange_tool = _transform(T_flange_tool, "T_flange_tool")
        return cls(
            alpha=np.concatenate([[0.0], alpha_std[:5]]),
            a=np.concatenate([[0.0], a_std[:5]]),
            d=d,
            theta_offset=theta_offset,
            T_world_base=T_world_base,
            T_flange_tool=T_joint_link[5] @ T_stdflange_tool,
            q_min=q_min,
            q_max=q_max,
            convention="standard",
            T_joint_link=T_joint_link,
            require_closed_form_ik=require_closed_form_ik,
        )

    @classmethod
    def from_joint_frames(
        cls,
        T_root_link,
        joint_axes,
        T_world_root=None,
        T_flange_tool=None,
        q_min=None,
        q_max=None,
    ) -> "DHChain":
        """Derive the modified-DH chain of any serial 6R arm given by its link frames at q = 0.

        ``T_root_link`` (6, 4, 4): pose of link frame j in the root frame at q = 0 (e.g. the URDF
        link frames); ``joint_axes`` (6, 3): direction of joint axis j in link frame j, the axis
        passing through the link frame's origin (a URDF revolute joint). ``T_world_root`` places
        the root; ``T_flange_tool`` is given in link frame 6. Joint angles keep their zero and sign.

        Construction (Khalil & Dombre 2002, section 3.2; Craig 2005, section 3.4): z_j along axis
        j; x_j along the common normal from axis j to axis j+1 (where the axes
        intersect, +-z_j x z_(j+1) with the sign that keeps |theta_offset_j| < 90 deg, or
        gives -90 deg, so that the IK branch labels agree with a DH table written the usual way,
        e.g. the RX90's and the PUMA 560's), frame j's origin at its foot on axis j; for parallel axes the origin is where
        x_(j-1) meets axis j (d_j = 0). Frame 0 has z_0 = z_1, its origin at the root origin's
        projection on axis 1 and x_0 along the root's x (so that a vertical axis 1 through the root
        gives alpha_0 = a_0 = 0 and d_1 = the height of frame 1); frame 6 has its origin at the
        projection of link frame 6's origin on axis 6 and x_6 along that frame's x. Then
        alpha_(j-1), a_(j-1), d_j, theta_offset_j follow from the frames, T_world_base is
        T_world_root T_root_0, and ``T_joint_link[j]`` = (DH frame j)^-1 (link frame j), constant.

        Every 6R chain has such a table; closed-form IK needs the PUMA-type geometry, checked as
        usual (the chain is built with ``require_closed_form_ik=False``: :func:`ik` then raises
        the first violated condition).
        """
        T_root_link = np.array(T_root_link, dtype=float)
        joint_axes = np.array(joint_axes, dtype=float)
        if T_root_link.shape != (6, 4, 4) or joint_axes.shape != (6, 3):
            raise Rx90Error(f"need six link frames (6, 4, 4) and six joint axes (6, 3), got {T_root_link.shape}, "
                            f"{joint_axes.shape}", field="kinematics")
        tol = 1e-9
        z = np.einsum("jab,jb->ja", T_root_link[:, :3, :3], joint_axes)
        norms = np.linalg.norm(z, axis=1)
        if np.any(norms < tol):
            raise Rx90Error(f"joint {int(np.argmin(norms)) + 1} has a zero axis", field="kinematics")
        z = z / norms[:, None]
        p = T_root_link[:, :3, 3]  # a point on each axis

        def perpendicular(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
            return v - (v @ axis) * axis

        def unit_perpendicular(candidates, axis: np.ndarray) -> np.ndarray:
            for v in candidates:
                w = perpendicular(np.asarray(v, float), axis)
                if np.linalg.norm(w) > 1e-6:
                    return w / np.linalg.norm(w)
            raise Rx90Error("cannot place a DH x axis", field="kinematics")  # unreachable: three orthogonal candidates

        origins = np.empty((7, 3))  # frames 0..6
        x_axes = np.empty((7, 3))
        z_axes = np.vstack([z[:1], z])
        origins[0] = p[0] + ((np.zeros(3) - p[0]) @ z[0]) * z[0]
        x_axes[0] = unit_perpendicular((np.eye(3)[0], np.eye(3)[1], np.eye(3)[2]), z[0])
        hit = origins[0]  # where x_(j-1) meets axis j
        hits = np.empty((6, 3))
        for j in range(6):
            hits[j] = hit
            if j == 5:
                origins[6] = p[5] + ((T_root_link[5, :3, 3] - p[5]) @ z[5]) * z[5]
                x_axes[6] = unit_perpendicular((T_root_link[5, :3, 0], T_root_link[5, :3, 1], x_axes[5]), z[5])
                break
            normal = np.cross(z[j], z[j + 1])
            if np.linalg.norm(normal) > tol:  # skew or intersecting: the unique common normal
                w0 = p[j] - p[j + 1]
                b = z[j] @ z[j + 1]
                denominator = 1.0 - b * b
                s = (b * (z[j + 1] @ w0) - (z[j] @ w0)) / denominator
                t = ((z[j + 1] @ w0) - b * (z[j] @ w0)) / denominator
                foot_j, foot_next = p[j] + s * z[j], p[j + 1] + t * z[j + 1]
                gap = foot_next - foot_j
                if np.linalg.norm(gap) > tol:
                    x = gap / np.linalg.norm(gap)
                else:  # intersecting: x = +-(z_j x z_j+1), the sign nearer x_(j-1) (|theta_offset| <= 90 deg)
                    x = normal / np.linalg.norm(normal)
                    along = x @ x_axes[j]
                    if along < -tol or (abs(along) <= tol and np.cross(x_axes[j], x) @ z[j] > 0.0):
                        x = -x  # nearer x_(j-1); at 90 deg, theta_offset = -90 deg
                origins[j + 1], hit = foot_j, foot_next
            else:  # parallel axes: origin where x_(j-1) meets axis j, so d_j = 0
                offset = perpendicular(p[j + 1] - hit, z[j])
                if np.linalg.norm(offset) > tol:
                    x = offset / np.linalg.norm(offset)
                else:  # coincident axes: keep the previous x
                    x = unit_perpendicular((x_axes[j], np.eye(3)[0], np.eye(3)[1]), z[j])
                origins[j + 1], hit = hits[j], hits[j] + offset
            x_axes[j + 1] = x
        frames = np.empty((7, 4, 4))
        for k in range(7):
            frames[k] = np.eye(4)
            frames[k, :3, 0] = x_axes[k]
            frames[k, :3, 1] = np.cross(z_axes[k], x_axes[k])
            frames[k, :3, 2] = z_axes[k]
            frames[k, :3, 3] = origins[k]
        alpha, a, d, theta_offset = (np.empty(6) for _ in range(4))
        for j in range(6):
            x_prev, z_prev, z_j = x_axes[j], z_axes[j], z_axes[j + 1]
            alpha[j] = math.atan2(np.cross(z_prev, z_j) @ x_prev, z_prev @ z_j)
            a[j] = (hits[j] - origins[j]) @ x_prev
            d[j] = (origins[j + 1] - hits[j]) @ z_j
            theta_offset[j] = math.atan2(np.cross(x_prev, x_axes[j + 1]) @ z_j, x_prev @ x_axes[j + 1])
        T = frames[0].copy()
        for j, link in enumerate(modified_dh_transforms(alpha, a, d, theta_offset)):
            T = T @ link
            if np.abs(T - frames[j + 1]).max() > 1e-8:
                raise Rx90Error(f"the joint axes give no consistent DH frame {j + 1} (degenerate geometry)", field="kinematics")
        T_joint_link = np.stack([_inverse_transform(frames[j + 1]) @ T_root_link[j] for j in range(6)])
        T_world_root = np.eye(4) if T_world_root is None else np.asarray(T_world_root, float)
        T_flange_tool = np.eye(4) if T_flange_tool is None else np.asarray(T_flange_tool, float)
        return cls(
            alpha=alpha,
            a=a,
            d=d,
            theta_offset=theta_offset,
            T_world_base=T_world_root @ frames[0],
            T_flange_tool=T_joint_link[5] @ T_flange_tool,
            q_min=q_min,
            q_max=q_max,
            convention="urdf",
            T_joint_link=T_joint_link,
            require_closed_form_ik=False,
        )

    def within_limits(self, q) -> np.ndarray:
        """True where every joint of q (..., 6) [rad] lies in [q_min, q_max] (slack LIMIT_TOL)."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.q_min - LIMIT_TOL) & (q <= self.q_max + LIMIT_TOL), axis=-1)


# --------------------------------------------------------------------------------------------
# forward kinematics


def _as_joint_array(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise Rx90Error(f"joint positions must have shape (..., 6), got {q.shape}", field="q")
    return q


def joint_frames(chain: DHChain, q) -> np.ndarray:
    """World poses of the (modified-DH) joint frames 1..6, T_world_j = T_world_base T_01 ... T_{j-1,j}.

    ``q`` (..., 6) [rad] -> (..., 6, 4, 4) [m]. Frame j has its z axis on joint axis j
    (Khalil & Dombre 2002, section 3.2).
    """
    q = _as_joint_array(q)
    frames = np.empty(q.shape[:-1] + (6, 4, 4))
    f = np.asarray
    _joint_frames_kernel(np.ascontiguousarray(chain.T_world_base, dtype=float), f(chain.alpha, float), f(chain.a, float),
                         f(chain.d, float), np.ascontiguousarray((q + chain.theta_offset).reshape(-1, 6)),
                         frames.reshape(-1, 6, 4, 4))
    return frames


@numba.njit(cache=True)
def _joint_frames_kernel(base, alpha, a, d, theta, out):
    """:func:`joint_frames` per pose: the link transforms of :func:`modified_dh_transforms` chained from ``base``."""
    link = np.zeros((4, 4))
    link[3, 3] = 1.0
    for n in range(theta.shape[0]):
        for j in range(6):
            ct, st = math.cos(theta[n, j]), math.sin(theta[n, j])
            ca, sa = math.cos(alpha[j]), math.sin(alpha[j])
            link[0, 0], link[0, 1], link[0, 2], link[0, 3] = ct, -st, 0.0, a[j]
            link[1, 0], link[1, 1], link[1, 2], link[1, 3] = st * ca, ct * ca, -sa, -sa * d[j]
            link[2, 0], link[2, 1], link[2, 2], link[2, 3] = st * sa, ct * sa, ca, ca * d[j]
            for i in range(4):
                for p in range(4):
                    if j == 0:
                        acc = base[i, 0] * link[0, p]
                        for k in range(1, 4):
                            acc += base[i, k] * link[k, p]
                    else:
                        acc = out[n, j - 1, i, 0] * link[0, p]
                        for k in range(1, 4):
                            acc += out[n, j - 1, i, k] * link[k, p]
                    out[n, j, i, p] = acc


@numba.njit(cache=True)
def _times_constant(poses, right, out):
    """out[n] = poses[n] @ right (4x4, per pose in a loop)."""
    for n in range(poses.shape[0]):
        for i in range(4):
            for p in range(4):
                acc = poses[n, i, 0] * right[0, p]
                for k in range(1, 4):
                    acc += poses[n, i, k] * right[k, p]
                out[n, i, p] = acc


def link_frames(chain: DHChain, q) -> np.ndarray:
    """World poses (..., 6, 4, 4) of the frames the link data refer to: joint frames times T_joint_link.

    Equal to :func:`joint_frames` for a modified chain, the standard-DH link frames for a chain
    built with :meth:`DHChain.from_standard_dh`.
    """
    return joint_frames(chain, q) @ chain.T_joint_link


def fk(chain: DHChain, q) -> np.ndarray:
    """World pose of the tool centre point, T_world_tool = T_world_base T_06(q) T_flange_tool.

    ``q`` (..., 6) [rad] -> (..., 4, 4), translation in m. Vectorised over leading axes.
    """
    frames = joint_frames(chain, q)
    out = np.empty(frames.shape[:-3] + (4, 4))
    _times_constant(np.ascontiguousarray(frames[..., 5, :, :]).reshape(-1, 4, 4),
                    np.ascontiguousarray(chain.T_flange_tool, dtype=float), out.reshape(-1, 4, 4))
    return out


def wrist_centre(chain: DHChain, q) -> np.ndarray:
    """World position (..., 3) [m] of the wrist centre: the origin of joint frame 5.

    For the spherical-wrist chains solved by :func:`ik` this is the common point of axes 4, 5, 6
    (frames 4 and 5 share it); it depends on q1, q2, q3 only.
    """
    return joint_frames(chain, q)[..., 4, :3, 3]


def pose_error(T_a, T_b) -> tuple[np.ndarray, np.ndarray]:
    """Distance between poses (..., 4, 4): (position error [m], rotation angle error [rad]).

    The angle is that of R_a^T R_b, computed as atan2(|vee(R - R^T)| / 2, (trace R - 1) / 2)
    so that it stays accurate for tiny angles (where arccos of the trace loses half the digits).
    Returns floats for single poses, arrays otherwise.
    """
    T_a = np.asarray(T_a, dtype=float)
    T_b = np.asarray(T_b, dtype=float)
    position_error = np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
    R = np.swapaxes(T_a[..., :3, :3], -1, -2) @ T_b[..., :3, :3]
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin_angle = 0.5 * np.linalg.norm(skew, axis=-1)
    cos_angle = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    angle_error = np.arctan2(sin_angle, cos_angle)
    if position_error.ndim == 0:
        return float(position_error), float(angle_error)
    return position_error, angle_error


# --------------------------------------------------------------------------------------------
# geometry of the PUMA-type class


def _sign_of_unit(value: float) -> float:
    return 1.0 if value >= 0.0 else -1.0


@dataclass(frozen=True, eq=False)
class PumaGeometry:
    """The geometry :func:`ik` needs, derived from the DH parameters of a PUMA-type chain.

    Names follow the joint-indexed arrays of :class:`DHChain` (0-based ``[k]`` = joint k+1).
    In the "arm frame" (base frame moved by Rx(alpha[0]) Tx(a[0]), so that joint 1 is
    Rz(theta_1) Tz(d_1)) the wrist centre P satisfies

        P_xy = Rz(theta_1) (r, shoulder_offset),   P_z = d_1 + s_1 w_y,
        (w_x, w_y) = (r - a_1, s_1 (P_z - d_1)),
        w = upper_arm (cos theta_2, sin theta_2) + forearm (cos(theta_2 + phi), sin(theta_2 + phi)),
        phi = c_2 theta_3 + forearm_angle,

    with s_1 = sign(sin alpha[1]) (axis 1 perpendicular to axis 2) and c_2 = cos alpha[2] = +-1
    (axes 2 and 3 parallel). Lengths in m, angles in rad.
    """

    T_world_arm: np.ndarray  # 4x4: T_world_base Rx(alpha[0]) Tx(a[0])
    T_arm_world: np.ndarray
    T_tool_flange: np.ndarray
    base_height: float  # d[0]: frame 1 above the arm frame along axis 1 [m]
    shoulder_sign: float  # s_1 = sign(sin alpha[1])
    shoulder_forward: float  # a[1]: distance from axis 1 to axis 2 [m]
    shoulder_offset: float  # lateral offset of the wrist centre from axis 1, along axis 2 [m]
    parallel_sign: float  # c_2 = cos alpha[2] = +-1
    upper_arm: float  # a[2]: axis 2 to axis 3 [m]
    forearm: float  # axis 3 to the wrist centre, in the plane normal to axes 2, 3 [m]
    forearm_angle: float  # angle of the forearm vector in frame 3's x-y plane, beta [rad]
    alpha3: float  # alpha[3] [rad]
    wrist_sign4: float  # sign(sin alpha[4]) (alpha[4] = +-pi/2)
    wrist_sign5: float  # sign(sin alpha[5]) (alpha[5] = +-pi/2)
    flange_distance: float  # d[5]: wrist centre to flange origin along z6 [m]
    reduced_alpha: np.ndarray  # (3,) twists of joints 1..3 in the arm frame
    reduced_a: np.ndarray
    reduced_d: np.ndarray

    @classmethod
    def from_chain(cls, chain: DHChain) -> "PumaGeometry":
        """Derive the geometry, or raise :class:`Rx90Error` naming the first violated condition."""
        alpha, a, d = chain.alpha, chain.a, chain.d
        deg = np.rad2deg

        def require(condition: bool, text: str) -> None:
            if not condition:
                raise Rx90Error(f"closed-form IK needs a PUMA-type arm: {text}", field="kinematics")

        require(
            abs(math.cos(alpha[1])) <= STRUCTURE_TOL,
            f"axis 1 perpendicular to axis 2 (alpha of joint 2 = +-90 deg), got {deg(alpha[1]):.6g} deg",
        )
        require(
            abs(math.sin(alpha[2])) <= STRUCTURE_TOL,
            f"axes 2 and 3 parallel (alpha of joint 3 = 0 or 180 deg), got {deg(alpha[2]):.6g} deg",
        )
        require(abs(a[4]) <= STRUCTURE_TOL, f"spherical wrist: axes 4 and 5 intersect (a of joint 5 = 0), got {a[4]:.6g} m")
        require(abs(a[5]) <= STRUCTURE_TOL, f"spherical wrist: axes 5 and 6 intersect (a of joint 6 = 0), got {a[5]:.6g} m")
        require(
            abs(d[4]) <= STRUCTURE_TOL,
            f"spherical wrist: axes 4, 5, 6 meet in one point (d of joint 5 = 0), got {d[4]:.6g} m",
        )
        require(
            abs(math.cos(alpha[4])) <= STRUCTURE_TOL,
            f"wrist axes 4 and 5 perpendicular (alpha of joint 5 = +-90 deg), got {deg(alpha[4]):.6g} deg",
        )
        require(
            abs(math.cos(alpha[5])) <= STRUCTURE_TOL,
            f"wrist axes 5 and 6 perpendicular (alpha of joint 6 = +-90 deg), got {deg(alpha[5]):.6g} deg",
        )
        shoulder_sign = _sign_of_unit(math.sin(alpha[1]))
        parallel_sign = _sign_of_unit(math.cos(alpha[2]))
        # wrist centre (origin of frame 4) in frame 3: Rx(alpha3) (a3, 0, d4)
        forearm_x = a[3]
        forearm_y = -math.sin(alpha[3]) * d[3]
        forearm_z = math.cos(alpha[3]) * d[3]
        upper_arm = float(a[2])
        forearm = math.hypot(forearm_x, forearm_y)
        require(upper_arm > STRUCTURE_TOL, f"a non-zero upper arm (a of joint 3 > 0), got {upper_arm:.6g} m")
        require(forearm > STRUCTURE_TOL, f"a non-zero forearm (wrist centre off axis 3), got {forearm:.6g} m")
        T_world_arm = chain.T_world_base @ _rot_x(alpha[0]) @ _trans_x(a[0])
        return cls(
            T_world_arm=T_world_arm,
            T_arm_world=_inverse_transform(T_world_arm),
            T_tool_flange=_inverse_transform(chain.T_flange_tool),
            base_height=float(d[0]),
            shoulder_sign=shoulder_sign,
            shoulder_forward=float(a[1]),
            shoulder_offset=-shoulder_sign * (d[1] + parallel_sign * (d[2] + forearm_z)),
            parallel_sign=parallel_sign,
            upper_arm=upper_arm,
            forearm=forearm,
            forearm_angle=math.atan2(parallel_sign * forearm_y, forearm_x),
            alpha3=float(alpha[3]),
            wrist_sign4=_sign_of_unit(math.sin(alpha[4])),
            wrist_sign5=_sign_of_unit(math.sin(alpha[5])),
            flange_distance=float(d[5]),
            reduced_alpha=np.array([0.0, alpha[1], alpha[2]]),
            reduced_a=np.array([0.0, a[1], a[2]]),
            reduced_d=np.array(d[:3]),
        )

    @property
    def reach(self) -> tuple[float, float]:
        """(min, max) distance [m] from axis 2 to the wrist centre in the arm plane."""
        return abs(self.upper_arm - self.forearm), self.upper_arm + self.forearm


#: a chain counts as a calibrated PUMA-type one when rounding its twists to multiples of 90 deg
#: (each within ``_NEIGHBOUR_ANGLE``) and its lengths below ``_NEIGHBOUR_LENGTH`` to zero makes it
#: PUMA-type; Newton on the pose from the neighbour's closed form then stops at ``_NEWTON_TOL``
_NEIGHBOUR_ANGLE = math.radians(1.0)
_NEIGHBOUR_LENGTH = 5e-3
_NEWTON_TOL = 1e-13
_NEWTON_ITERATIONS = 12


def _closed_form_neighbour(chain: DHChain) -> "DHChain | None":
    """The nearest PUMA-type chain (twists rounded to multiples of 90 deg, lengths under 5 mm zeroed; same
    offsets, base, tool, limits), or None when there is none this close."""
    quarter = 0.5 * math.pi
    alpha = np.round(np.asarray(chain.alpha) / quarter) * quarter
    if np.max(np.abs(alpha - chain.alpha)) > _NEIGHBOUR_ANGLE:
        return None
    a = np.where(np.abs(chain.a) < _NEIGHBOUR_LENGTH, 0.0, chain.a)
    d = np.where(np.abs(chain.d) < _NEIGHBOUR_LENGTH, 0.0, chain.d)
    try:
        return DHChain(alpha=alpha, a=a, d=d, theta_offset=chain.theta_offset, T_world_base=chain.T_world_base,
                       T_flange_tool=chain.T_flange_tool, q_min=chain.q_min, q_max=chain.q_max,
                       convention=chain.convention, T_joint_link=chain.T_joint_link, require_closed_form_ik=True)
    except Rx90Error:
        return None


def _closed_form(chain: DHChain) -> DHChain:
    """The chain whose closed form starts the IK: the chain itself, or its PUMA-type neighbour."""
    if chain._ik_geometry is None and chain._ik_start is not None:
        return chain._ik_start
    return chain


def tcp_jacobian(chain: DHChain, q) -> np.ndarray:
    """Geometric Jacobian (..., 6, 6) of the TCP at q (..., 6): rows v (world axes), then omega;
    column j = [z_j x (p - o_j); z_j] (Khalil & Dombre 2002, section 5.5)."""
    frames = joint_frames(chain, q)
    p = fk(chain, q)[..., :3, 3]
    z = frames[..., :3, 2]
    o = frames[..., :3, 3]
    J = np.empty(np.shape(q)[:-1] + (6, 6))
    J[..., :3, :] = np.swapaxes(np.cross(z, p[..., None, :] - o), -1, -2)
    J[..., 3:, :] = np.swapaxes(z, -1, -2)
    return J


def _rotation_error(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) [rad] turning R into R_target (world axes), from the log of R_target R^T."""
    E = R_target @ np.swapaxes(R, -1, -2)
    skew = 0.5 * np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(skew, axis=-1)
    cos = 0.5 * (np.trace(E, axis1=-2, axis2=-1) - 1.0)
    angle = np.arctan2(sin, cos)
    factor = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-300), 1.0)
    return skew * factor[..., None]


def refine_ik(chain: DHChain, q, T_world_tool) -> np.ndarray:
    """Newton on the TCP pose from ``q`` (..., 6) to ``T_world_tool`` (..., 4, 4) on ``chain``: dq = J^+ e with
    e the position and rotation-vector error (pseudo-inverse, so the wrist singularity keeps q4 and
    moves q6); rows with NaN stay NaN. Quadratic from a start a few tenths of a mm away."""
    q = np.array(q, dtype=float)
    T = np.broadcast_to(np.asarray(T_world_tool, float), q.shape[:-1] + (4, 4))
    ok = np.all(np.isfinite(q), axis=-1)
    if not np.any(ok):
        return q
    x, target = q[ok], T[ok]
    for _ in range(_NEWTON_ITERATIONS):
        current = fk(chain, x)
        error = np.concatenate([target[:, :3, 3] - current[:, :3, 3], _rotation_error(target[:, :3, :3], current[:, :3, :3])],
                               axis=-1)
        if np.max(np.abs(error)) < _NEWTON_TOL:
            break
        dq = np.einsum("nij,nj->ni", np.linalg.pinv(tcp_jacobian(chain, x), rcond=1e-10), error)
        x = x + dq
    q[ok] = x
    return q


def _geometry(chain: DHChain) -> PumaGeometry:
    if chain._ik_geometry is None:
        raise Rx90Error(f"this chain has no closed-form IK: {chain._ik_unsupported_reason}", field="kinematics")
    return chain._ik_geometry


# --------------------------------------------------------------------------------------------
# inverse kinematics core (vectorised)


@dataclass(frozen=True, eq=False)
class _Candidates:
    theta: np.ndarray  # (..., K, 6) DH angles theta = q + offset [rad], NaN where unreachable
    reachable: np.ndarray  # (..., K)
    singular: np.ndarray  # (..., K) |sin theta5| < WRIST_SINGULAR_TOL
    wrist_rotation: np.ndarray  # (..., K, 3, 3) M = Rz(th4) Rx(al4) Rz(th5) Rx(al5) Rz(th6)
    wrist_centre_arm: np.ndarray  # (..., 3) wrist centre in the arm frame [m]


def _wrist_from_theta4(geometry: PumaGeometry, M: np.ndarray, theta4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """theta5, theta6 [rad] that realise wrist rotation M (..., 3, 3) best, given theta4 (...).

    M'' = Rx(alpha4)^T Rz(theta4)^T M = Rz(theta5) Rx(alpha5) Rz(theta6), whose third column is
    (s5 sin theta5, -s5 cos theta5, 0); theta6 then from Rz(theta6) = Rx(alpha5)^T Rz(theta5)^T M''.
    Exact when theta4 is consistent with M (or the wrist is singular).
    """
    s4, s5 = geometry.wrist_sign4, geometry.wrist_sign5
    R_x4_t = _rot_x_3(s4 * math.pi / 2).T
    R_x5_t = _rot_x_3(s5 * math.pi / 2).T
    M_after4 = R_x4_t @ np.swapaxes(_rot_z_3(theta4), -1, -2) @ M
    theta5 = np.arctan2(s5 * M_after4[..., 0, 2], -s5 * M_after4[..., 1, 2])
    M_after5 = R_x5_t @ np.swapaxes(_rot_z_3(theta5), -1, -2) @ M_after4
    theta6 = np.arctan2(M_after5[..., 1, 0], M_after5[..., 0, 0])
    return theta5, theta6


def _solve(
    geometry: PumaGeometry,
    T_world_tool: np.ndarray,
    shoulder_signs: np.ndarray,
    elbow_signs: np.ndarray,
    wrist_signs: np.ndarray,
    theta4_singular: np.ndarray | float,
) -> _Candidates:
    """All requested branches (K,) of the closed-form IK for poses (..., 4, 4); DH angles.

    Position: the wrist centre P = p_flange - d6 z6 gives r = +-sqrt(|P_xy|^2 - offset^2)
    (shoulder), theta1 = atan2(Py, Px) - atan2(offset, r), the law of cosines for the elbow
    angle phi (elbow), theta2 from the planar two-link arm (Craig 2005 chapter 4; Khalil &
    Dombre 2002 chapter 4). Orientation: M = Rx(alpha3)^T R_03^T R_06 = Rz(th4) Rx(al4) Rz(th5)
    Rx(al5) Rz(th6), cos th5 = -s4 s5 M22, sin th5 = sigma |(M02, M12)| (wrist sigma = +-1),
    th4 = atan2(sigma s5 M12, sigma s5 M02), th5 and th6 from :func:`_wrist_from_theta4`.
    """
    g = geometry
    T_arm_flange = g.T_arm_world @ T_world_tool @ g.T_tool_flange
    R_arm_flange = T_arm_flange[..., :3, :3]
    P = T_arm_flange[..., :3, 3] - g.flange_distance * T_arm_flange[..., :3, 2]
    px, py, pz = (P[..., i, None] for i in range(3))  # (..., 1) against branches (K,)

    radial_squared = px**2 + py**2 - g.shoulder_offset**2
    shoulder_ok = radial_squared >= -_SHOULDER_SLACK_M2
    r = shoulder_signs * np.sqrt(np.maximum(radial_squared, 0.0))
    theta1 = np.arctan2(py, px) - np.arctan2(g.shoulder_offset, r)
    w_x = r - g.shoulder_forward
    w_y = np.broadcast_to(g.shoulder_sign * (pz - g.base_height), w_x.shape)
    cos_phi = (w_x**2 + w_y**2 - g.upper_arm**2 - g.forearm**2) / (2.0 * g.upper_arm * g.forearm)
    elbow_ok = np.abs(cos_phi) <= 1.0 + _ELBOW_COS_SLACK
    cos_phi = np.clip(cos_phi, -1.0, 1.0)
    # elbow "up": elbow above the shoulder-wrist line, i.e. s1 * sign(r) * sin(phi) < 0
    sin_phi = -g.shoulder_sign * shoulder_signs * elbow_signs * np.sqrt(1.0 - cos_phi**2)
    phi = np.arctan2(sin_phi, cos_phi)
    theta2 = np.arctan2(w_y, w_x) - np.arctan2(g.forearm * sin_phi, g.upper_arm + g.forearm * cos_phi)
    theta3 = g.parallel_sign * (phi - g.forearm_angle)
    reachable = shoulder_ok & elbow_ok

    theta_arm = np.stack([theta1, theta2, theta3], axis=-1)  # (..., K, 3)
    A = modified_dh_transforms(g.reduced_alpha, g.reduced_a, g.reduced_d, theta_arm)
    R_arm_3 = A[..., 0, :3, :3] @ A[..., 1, :3, :3] @ A[..., 2, :3, :3]
    M = _rot_x_3(g.alpha3).T @ np.swapaxes(R_arm_3, -1, -2) @ R_arm_flange[..., None, :, :]

    sin5_abs = np.hypot(M[..., 0, 2], M[..., 1, 2])
    singular = sin5_abs < WRIST_SINGULAR_TOL
    s5 = g.wrist_sign5
    # sign of sin(theta5): -s4 for "noflip" (Robotics Toolbox's Euler-angle convention, q5 <= 0 on
    # the PUMA 560 and RX90 whose alpha of joint 5 is +90 deg), +s4 for "flip"
    sin5_sign = -g.wrist_sign4 * wrist_signs
    theta4_regular = np.arctan2(sin5_sign * s5 * M[..., 1, 2], sin5_sign * s5 * M[..., 0, 2])
    # at the singularity: the supplied theta4 for "noflip", its mirror theta4 + pi for "flip"
    theta4_at_singularity = theta4_singular + np.where(wrist_signs < 0, math.pi, 0.0)
    theta4 = np.where(singular, theta4_at_singularity, theta4_regular)
    theta5, theta6 = _wrist_from_theta4(g, M, theta4)

    theta = np.concatenate([theta_arm, np.stack([theta4, theta5, theta6], axis=-1)], axis=-1)
    theta = np.where(reachable[..., None], theta, np.nan)
    return _Candidates(theta=theta, reachable=reachable, singular=singular & reachable, wrist_rotation=M, wrist_centre_arm=P)


def _representative_in_limits(chain: DHChain, q: np.ndarray) -> np.ndarray:
    """Per joint, the q + 2 pi k inside [q_min, q_max] closest to 0; else q wrapped into [-pi, pi)."""
    wrapped = _wrap_angle(q)
    shifts = TWO_PI * np.arange(-2, 3)
    candidates = wrapped[..., None] + shifts  # (..., 6, 5)
    inside = (candidates >= chain.q_min[:, None] - LIMIT_TOL) & (candidates <= chain.q_max[:, None] + LIMIT_TOL)
    cost = np.where(inside, np.abs(candidates), np.inf)
    best = np.argmin(cost, axis=-1)
    chosen = np.take_along_axis(candidates, best[..., None], axis=-1)[..., 0]
    return np.where(np.any(inside, axis=-1), chosen, wrapped)


@dataclass(frozen=True, eq=False)
class IKSolution:
    """One closed-form IK solution.

    Attributes
    ----------
    q:
        (6,) joint positions [rad]; each angle is the 2 pi representative inside the joint range
        closest to 0 (or, if none fits, the one in [-pi, pi)).
    shoulder, elbow, wrist:
        The branch: ``"right"|"left"``, ``"up"|"down"``, ``"noflip"|"flip"`` (see :func:`ik`).
    config_index:
        0..7, = 4 * (shoulder == "left") + 2 * (elbow == "down") + (wrist == "flip");
        :data:`CONFIGURATIONS` lists the labels per index.
    singular:
        True at the wrist singularity (|sin theta5| < WRIST_SINGULAR_TOL): q4 was set to the
        supplied value (its mirror + pi for "flip") and q6 takes the rest of the rotation.
    within_limits:
        True when every joint lies in [q_min, q_max].
    """

    q: np.ndarray
    shoulder: ShoulderLabel
    elbow: ElbowLabel
    wrist: WristLabel
    config_index: int
    singular: bool
    within_limits: bool


@dataclass(frozen=True, eq=False)
class IKArrays:
    """Vectorised IK result for poses of shape (...): all 8 configurations per pose.

    ``q`` (..., 8, 6) [rad] (NaN where unreachable, angles as in :class:`IKSolution`),
    ``reachable``, ``within_limits``, ``singular`` (..., 8) booleans; index k along the
    configuration axis has the labels ``CONFIGURATIONS[k]``.
    """

    q: np.ndarray
    reachable: np.ndarray
    within_limits: np.ndarray
    singular: np.ndarray


_ALL_SHOULDER = np.array([_SHOULDER_SIGN[s] for s, _, _ in CONFIGURATIONS])
_ALL_ELBOW = np.array([_ELBOW_SIGN[e] for _, e, _ in CONFIGURATIONS])
_ALL_WRIST = np.array([_WRIST_SIGN[w] for _, _, w in CONFIGURATIONS])


def _as_poses(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise Rx90Error(f"{name} must be 4x4 homogeneous transform(s), got shape {T.shape}", field=name)
    if not np.all(np.isfinite(T)):
        raise Rx90Error(f"{name} must be finite", field=name)
    return T


def ik_array(chain: DHChain, T_world_tool, *, q4_singular: float = 0.0) -> IKArrays:
    """All eight closed-form IK configurations of TCP poses (..., 4, 4), vectorised; never raises
    for unreachable poses (see ``reachable``). Same solution rules as :func:`ik`."""
    if _closed_form(chain) is not chain:
        start = ik_array(chain._ik_start, T_world_tool, q4_singular=q4_singular)
        T_world_tool = _as_poses(T_world_tool, "T_world_tool")
        q = refine_ik(chain, start.q, np.broadcast_to(T_world_tool[..., None, :, :], start.q.shape[:-1] + (4, 4)))
        return IKArrays(q=q, reachable=start.reachable, within_limits=chain.within_limits(q) & start.reachable,
                        singular=start.singular)
    geometry = _geometry(chain)
    T_world_tool = _as_poses(T_world_tool, "T_world_tool")
    candidates = _solve(
        geometry, T_world_tool, _ALL_SHOULDER, _ALL_ELBOW, _ALL_WRIST, q4_singular + chain.theta_offset[3]
    )
    q = _representative_in_limits(chain, candidates.theta - chain.theta_offset)
    within = chain.within_limits(q) & candidates.reachable
    return IKArrays(q=q, reachable=candidates.reachable, within_limits=within, singular=candidates.singular)


def _unreachable_reason(geometry: PumaGeometry, P_arm: np.ndarray, shoulder_sign: float | None = None) -> str:
    """Why the wrist centre P_arm (3,) [m] (arm frame) cannot be reached, in words."""
    g = geometry
    lateral = math.hypot(P_arm[0], P_arm[1])
    if lateral**2 - g.shoulder_offset**2 < -_SHOULDER_SLACK_M2:
        return (
            f"wrist centre {lateral:.4f} m from axis 1, closer than the shoulder offset "
            f"{abs(g.shoulder_offset):.4f} m"
        )
    reach_min, reach_max = g.reach
    radial = math.sqrt(max(lateral**2 - g.shoulder_offset**2, 0.0))
    signs = (1.0, -1.0) if shoulder_sign is None else (shoulder_sign,)
    distances = [math.hypot(s * radial - g.shoulder_forward, P_arm[2] - g.base_height) for s in signs]
    distance = min(distances, key=lambda value: abs(value - 0.5 * (reach_min + reach_max)))
    if distance > reach_max:
        return f"wrist centre {distance:.6f} m from the shoulder, beyond the arm's reach of {reach_max:.6f} m"
    return f"wrist centre {distance:.6f} m from the shoulder, inside the arm's minimum reach of {reach_min:.4f} m"


def ik(
    chain: DHChain,
    T_world_tool,
    *,
    within_limits: bool = True,
    q4_singular: float = 0.0,
) -> list[IKSolution]:
    """Closed-form inverse kinematics of a PUMA-type arm: up to 8 solutions for one TCP pose.

    Parameters
    ----------
    chain:
        A chain of the PUMA-type class (checked when the chain is built).
    T_world_tool:
        4x4 world pose of the TCP [m].
    within_limits:
        If True (default) return only the solutions inside the joint limits; if False return
        every reachable configuration (normally all 8), limit flags set per solution.
    q4_singular:
        q4 [rad] to use at the wrist singularity (|sin theta5| < WRIST_SINGULAR_TOL), where only
        the sum/difference of q4 and q6 is determined (thesis 2.2); q6 takes the remainder. The
        "flip" solution then uses q4_singular + pi.

    Returns
    -------
    list of :class:`IKSolution`, ordered by configuration index. Branches: shoulder "right"
    when the wrist centre lies on the +x1 side of axis 1 (r >= 0 in :class:`PumaGeometry`),
    "left" otherwise; elbow "up" when the elbow lies above the shoulder-wrist line
    (s1 sign(r) sin(phi) < 0); wrist "noflip" when -s4 sin(theta5) >= 0 with s4 the sign of
    sin(alpha of joint 5) (q5 <= 0 on the RX90 and PUMA 560), "flip" for the mirror solution
    (q4 + pi, -q5, q6 + pi). For the PUMA 560 the labels agree with
    Robotics Toolbox's ``ikine_a`` config letters l/r, u/d, n/f.

    Angles: each joint angle is the representative q + 2 pi k closest to 0 inside its range
    (joints with a range over 360 deg, e.g. RX90 q4, q6 at +-270 deg, admit two; the one
    closest to 0 is returned; :func:`ik_path` picks the continuous one instead).

    Raises
    ------
    Rx90Error
        When the pose is out of reach (saying why), or, with ``within_limits=True``, when every
        solution violates a joint limit.
    """
    T_world_tool = _as_poses(T_world_tool, "T_world_tool")
    if T_world_tool.shape != (4, 4):
        raise Rx90Error(f"ik solves one pose (4x4); use ik_array for {T_world_tool.shape}", field="T_world_tool")
    solutions = ik_array(chain, T_world_tool, q4_singular=q4_singular)
    if not np.any(solutions.reachable):
        g = _geometry(_closed_form(chain))
        P_arm = g.T_arm_world @ T_world_tool @ g.T_tool_flange
        P = P_arm[:3, 3] - g.flange_distance * P_arm[:3, 2]
        raise Rx90Error(f"pose unreachable: {_unreachable_reason(g, P)}", field="T_world_tool")
    result = []
    for index, (shoulder, elbow, wrist) in enumerate(CONFIGURATIONS):
        if not solutions.reachable[index]:
            continue
        inside = bool(solutions.within_limits[index])
        if within_limits and not inside:
            continue
        result.append(
            IKSolution(
                q=solutions.q[index].copy(),
                shoulder=shoulder,
                elbow=elbow,
                wrist=wrist,
                config_index=index,
                singular=bool(solutions.singular[index]),
                within_limits=inside,
            )
        )
    if not result:
        worst = []
        for index in np.flatnonzero(solutions.reachable):
            q = solutions.q[index]
            outside = np.flatnonzero((q < chain.q_min - LIMIT_TOL) | (q > chain.q_max + LIMIT_TOL))
            worst.append(f"{index}: joint {outside[0] + 1} at {np.rad2deg(q[outside[0]]):.1f} deg")
        raise Rx90Error(
            "pose reachable but every solution violates a joint limit (" + "; ".join(worst) + ")",
            field="T_world_tool",
        )
    return result


def arm_configuration(chain: DHChain, q) -> tuple[ShoulderLabel, ElbowLabel, WristLabel]:
    """The (shoulder, elbow, wrist) branch of joint positions q (6,) [rad], as labelled by :func:`ik`."""
    chain = _closed_form(chain)
    g = _geometry(chain)
    q = _as_joint_array(q)
    if q.shape != (6,):
        raise Rx90Error(f"arm_configuration takes one joint vector (6,), got {q.shape}", field="q")
    theta = q + chain.theta_offset
    phi = g.parallel_sign * theta[2] + g.forearm_angle
    elbow_x = g.upper_arm + g.forearm * math.cos(phi)
    elbow_y = g.forearm * math.sin(phi)
    r = g.shoulder_forward + math.cos(theta[1]) * elbow_x - math.sin(theta[1]) * elbow_y
    shoulder_sign = _sign_of_unit(r)
    elbow_sign = -g.shoulder_sign * shoulder_sign * _sign_of_unit(math.sin(phi))
    if math.sin(phi) == 0.0:
        elbow_sign = 1.0
    wrist_sign = _sign_of_unit(-g.wrist_sign4 * math.sin(theta[4]))
    shoulder: ShoulderLabel = "right" if shoulder_sign > 0 else "left"
    elbow: ElbowLabel = "up" if elbow_sign > 0 else "down"
    wrist: WristLabel = "noflip" if wrist_sign > 0 else "flip"
    return shoulder, elbow, wrist


# --------------------------------------------------------------------------------------------
# paths


def ik_path(
    chain: DHChain,
    poses,
    q_start,
    *,
    max_joint_step: float = 0.5,
) -> np.ndarray:
    """Joint path (N, 6) [rad] through TCP poses (N, 4, 4), following the branch of ``q_start``.

    - Shoulder and elbow keep the configuration of ``q_start`` (:func:`arm_configuration`).
    - The wrist takes, pose by pose, whichever of its two solutions is nearer the previous joint
      vector, so q5 may pass through 0 (the only way a continuous wrist motion crosses between
      the "noflip" and "flip" labels).
    - Every angle is the 2 pi representative nearest its previous value (``q_start`` for pose 0):
      the path is unwrapped and may leave [-pi, pi) where the joint range allows.
    - At the wrist singularity (|sin theta5| < WRIST_SINGULAR_TOL) q4 is not determined: over a
      run of singular poses it is interpolated linearly between the q4 before and after the run
      (held at the last value when the run ends the path) and q6 absorbs the rest of the
      rotation, so q4 stays continuous.

    Vectorised: the closed form runs on all poses at once; only the branch bookkeeping loops.

    Raises
    ------
    Rx90Error
        Naming the first pose index that is unreachable, whose solution jumps by more than
        ``max_joint_step`` [rad] in some joint from the previous pose (the path forces a change
        of configuration, e.g. the wrist centre crossing axis 1, or comes too close to a
        singularity for this sampling), or that violates a joint limit (joint and value in deg).

    A calibrated chain (no closed form, a PUMA-type neighbour): the neighbour's path, refined pose by
    pose by Newton on this chain (:func:`refine_ik`), then its limits checked.
    """
    if _closed_form(chain) is not chain:
        q_path = refine_ik(chain, ik_path(chain._ik_start, poses, q_start, max_joint_step=max_joint_step),
                           _as_poses(poses, "poses").reshape(-1, 4, 4))
        outside = (q_path < chain.q_min - LIMIT_TOL) | (q_path > chain.q_max + LIMIT_TOL)
        if np.any(outside):
            row, joint = (int(x[0]) for x in np.nonzero(outside))
            raise Rx90Error(f"pose {row} of {q_path.shape[0]}: joint {joint + 1} at {np.rad2deg(q_path[row, joint]):.2f} deg "
                            f"is outside its range [{np.rad2deg(chain.q_min[joint]):.1f}, "
                            f"{np.rad2deg(chain.q_max[joint]):.1f}] deg", field="poses")
        return q_path
    g = _geometry(chain)
    poses = _as_poses(poses, "poses")
    if poses.ndim == 2:
        poses = poses[None]
    if poses.ndim != 3:
        raise Rx90Error(f"poses must have shape (N, 4, 4), got {poses.shape}", field="poses")
    q_start = _as_joint_array(q_start)
    if q_start.shape != (6,):
        raise Rx90Error(f"q_start must have shape (6,), got {q_start.shape}", field="q_start")
    if not chain.within_limits(q_start):
        outside = np.flatnonzero((q_start < chain.q_min - LIMIT_TOL) | (q_start > chain.q_max + LIMIT_TOL))
        joint = int(outside[0])
        raise Rx90Error(
            f"q_start joint {joint + 1} at {np.rad2deg(q_start[joint]):.2f} deg is outside its range "
            f"[{np.rad2deg(chain.q_min[joint]):.1f}, {np.rad2deg(chain.q_max[joint]):.1f}] deg",
            field="q_start",
        )
    n_poses = poses.shape[0]
    shoulder, elbow, _ = arm_configuration(chain, q_start)
    candidates = _solve(
        g,
        poses,
        np.array([_SHOULDER_SIGN[shoulder]] * 2),
        np.array([_ELBOW_SIGN[elbow]] * 2),
        np.array([1.0, -1.0]),
        0.0,
    )
    reachable = candidates.reachable[:, 0]
    first_unreachable = int(np.argmin(reachable)) if not np.all(reachable) else n_poses
    offset = chain.theta_offset
    q_branches = (candidates.theta - offset).tolist()  # [pose][branch][joint], wrapped loosely
    singular = candidates.singular[:, 0].tolist()

    q_path = np.empty((first_unreachable, 6))
    q_previous = q_start.tolist()

    def nearest(value: float, previous: float) -> float:
        return previous + (value - previous + math.pi) % TWO_PI - math.pi

    for i in range(first_unreachable):
        branches = q_branches[i]
        if singular[i]:
            q4 = q_previous[3]
            theta5, theta6 = _wrist_from_theta4(g, candidates.wrist_rotation[i, 0], np.asarray(q4 + offset[3]))
            chosen = branches[0][:3] + [q4, float(theta5) - offset[4], float(theta6) - offset[5]]
        else:
            distances = [
                sum(((b[k] - q_previous[k] + math.pi) % TWO_PI - math.pi) ** 2 for k in (3, 4, 5)) for b in branches
            ]
            chosen = branches[0] if distances[0] <= distances[1] else branches[1]
        q_previous = [nearest(chosen[k], q_previous[k]) for k in range(6)]
        q_path[i] = q_previous

    # interpolate q4 over runs of singular poses bounded by regular poses on both sides
    singular_mask = np.asarray(singular[:first_unreachable], dtype=bool)
    if np.any(singular_mask):
        run_edges = np.diff(np.concatenate([[0], singular_mask.astype(int), [0]]))
        for run_start, run_stop in zip(np.flatnonzero(run_edges == 1), np.flatnonzero(run_edges == -1)):
            if run_stop >= first_unreachable:
                continue  # run ends the (reachable part of the) path: q4 stays held
            q4_before = q_start[3] if run_start == 0 else q_path[run_start - 1, 3]
            q4_after = q_path[run_stop, 3]
            fraction = (np.arange(run_start, run_stop) - run_start + 1) / (run_stop - run_start + 1)
            q4_run = q4_before + fraction * (q4_after - q4_before)
            theta5, theta6 = _wrist_from_theta4(
                g, candidates.wrist_rotation[run_start:run_stop, 0], q4_run + offset[3]
            )
            q_path[run_start:run_stop, 3] = q4_run
            q_path[run_start:run_stop, 4] = theta5 - offset[4]
            q_path[run_start:run_stop, 5] = theta6 - offset[5]
        # re-unwrap after the rewrite, anchored at q_start
        q_path = np.unwrap(np.vstack([q_start, q_path]), axis=0)[1:]

    # first offending pose: unreachable, jump, limit
    steps = np.abs(np.diff(np.vstack([q_start, q_path]), axis=0))  # (n, 6)
    jump_rows = np.flatnonzero(np.any(steps > max_joint_step, axis=1))
    outside = (q_path < chain.q_min - LIMIT_TOL) | (q_path > chain.q_max + LIMIT_TOL)
    limit_rows = np.flatnonzero(np.any(outside, axis=1))
    first_jump = int(jump_rows[0]) if jump_rows.size else n_poses
    first_limit = int(limit_rows[0]) if limit_rows.size else n_poses
    first_bad = min(first_unreachable, first_jump, first_limit)
    if first_bad == n_poses:
        return q_path
    if first_bad == first_unreachable:
        reason = _unreachable_reason(g, candidates.wrist_centre_arm[first_bad], _SHOULDER_SIGN[shoulder])
        raise Rx90Error(
            f"pose {first_bad} of {n_poses} is unreachable in the {shoulder}/{elbow} configuration of q_start: {reason}",
            field="poses",
        )
    if first_bad == first_jump:
        joint = int(np.argmax(steps[first_bad]))
        raise Rx90Error(
            f"pose {first_bad} of {n_poses}: joint {joint + 1} jumps by {np.rad2deg(steps[first_bad, joint]):.1f} deg "
            f"(more than {np.rad2deg(max_joint_step):.1f} deg) from the previous pose: the path forces a change of arm "
            "configuration or passes too close to a singularity for this sampling",
            field="poses",
        )
    joint = int(np.flatnonzero(outside[first_bad])[0])
    raise Rx90Error(
        f"pose {first_bad} of {n_poses}: joint {joint + 1} at {np.rad2deg(q_path[first_bad, joint]):.2f} deg is outside "
        f"its range [{np.rad2deg(chain.q_min[joint]):.1f}, {np.rad2deg(chain.q_max[joint]):.1f}] deg",
        field="poses",
    )
