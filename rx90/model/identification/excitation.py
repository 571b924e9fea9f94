"""Excitation trajectories for identification: finite Fourier series, constraints, optimisation.

Thesis section 4.4.1. Free of I/O: the ``excite`` stage writes the artefacts.

Trajectory, thesis (4.75) in the velocity-amplitude form of Swevers et al. (1997): per joint j,

    q_j(t)   = q0_j + sum_{l=1..h} [ a_jl/(w0 l) sin(w0 l t) - b_jl/(w0 l) cos(w0 l t) ]
    qd_j(t)  =        sum_{l=1..h} [ a_jl cos(w0 l t) + b_jl sin(w0 l t) ]
    qdd_j(t) =        sum_{l=1..h} [ -a_jl w0 l sin(w0 l t) + b_jl w0 l cos(w0 l t) ]

with q0 [rad], a, b [rad/s] (velocity amplitudes), w0 [rad/s] the basic pulsation (thesis: pi/4,
an 8 s period) and h harmonics (thesis: 10), 6 (2h + 1) = 126 trajectory parameters (4.76). This is
(4.75a) with its sine/cosine amplitudes rescaled by 1/(w0 l); the set of trajectories is the same.

Measured trajectory: ``n_periods`` = 4 periods; the deviation d(t) = q(t) - q0 is multiplied by a
window w(t) that rises from 0 to 1 over the first period and falls back over the last one,
q(t) = q0 + w(t) d(t), with the septic smoothstep w(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7 (x = t/T):
its first three derivatives vanish at both ends, so the robot starts and stops at rest at q0 with
zero velocity, acceleration and jerk, the joins at T and 3T are C^3, and periods 2 and 3 are
exactly the periodic trajectory (the ones the identification uses, thesis 4.4.2).

Criterion, thesis (4.74): maximise the smallest singular value inside the structural rank r,
sigma_r, of the scaled regressor A = L Phi H: rows scaled by 1/T_max per joint (4.67)-(4.68),
columns by the prior parameter values with zeros replaced by 1e-3 (4.69)-(4.73). r is a property
of the robot's structure (55 for the RX90B, thesis 4.3.2), found once from generic random samples
(:func:`structural_rank`). The condition number sigma_1/sigma_r (4.64) and the log-determinant
sum_{i<=r} log sigma_i are reported beside it.

Constraints (checked densely; every returned trajectory is verified at 1 kHz): joint position,
velocity and acceleration limits, and Cartesian ones, the tool centre point and the wrist centre
above a floor plane and outside axis-aligned keep-out boxes in the world frame.

Optimiser: feasible random trajectories (velocity amplitudes ~ N(0, 1)/l, each joint scaled to
98 % of its most binding joint limit, q0 drawn so the positions fit, shrunk until the Cartesian
constraints hold) are both the baseline (thesis fig. 4.4) and the pool of starts: SLSQP runs on
the 126 parameters from the best few of them (multi-start). The thesis's fmincon took up to 12 h
per run; here a run of 80 iterations takes about 25 s because of three choices:

* the objective is the smooth lower bound sigma_p = (sum_{i<=r} sigma_i^-p)^(-1/p) <= sigma_r
  (soft minimum, p = 20; sigma_r itself is not differentiable where the smallest singular values
  cross, which they do at the optimum), evaluated on 200 samples of a period as in the thesis;
  the reported criterion is sigma_r itself on 2000 samples (250 Hz);
* its gradient is analytical in the SVD, d ln sigma_p = sum_i (w_i / sigma_i) u_i^T dA v_i, with
  the regressor's sensitivity to each sample's (q, qd, qdd) from batched forward differences
  (perturbing joint j of every sample at once: 18 extra regressor evaluations per gradient, not
  126), chained with the analytic Fourier basis;
* joint constraints are linear in the parameters, enforced on a grid of 160 samples per period
  with the limits shrunk by the largest possible overshoot between grid points of a trigonometric
  polynomial of degree h (1 - cos(pi h / N), about 2 %); the Cartesian ones (1 cm margin) are
  chained through the points' geometric Jacobians. The result is verified at 1 kHz; where it
  falls short, the violated instants join the grid and the optimiser resumes (cutting planes).

Public API: :class:`FourierTrajectory`, :class:`FadedTrajectory`, :func:`fade_window`,
:func:`fourier_basis`, :class:`KeepOutBox`, :class:`ExcitationConstraints`,
:func:`default_keep_out_boxes`, :class:`ConstraintCheck`, :func:`check_constraints`,
:func:`column_scaling`, :func:`scaled_regressor`, :func:`structural_rank`,
:class:`TrajectoryQuality`, :func:`trajectory_quality`, :func:`random_feasible_trajectories`,
:class:`ExcitationProgress`, :class:`StartResult`, :class:`ExcitationDesign`,
:func:`design_excitation`.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from rx90.errors import Rx90Error
from rx90.model.arm import kinematics as kin
from rx90.model.arm.robot import ZERO_PRIOR_SCALE, Robot

N_JOINTS = 6
#: Basic pulsation of the thesis's excitation trajectories [rad/s] (8 s period), thesis 4.4.1.
OMEGA0_DEFAULT = math.pi / 4.0
#: Number of harmonics of the thesis's excitation trajectories, thesis 4.4.1.
HARMONICS_DEFAULT = 10
#: Periods in one measurement: fade-in, two periodic ones, fade-out (thesis 4.4.2).
N_PERIODS_MEASURED = 4
#: Zero priors are replaced by this value in the column scaling H, thesis (4.73).
#: Samples per period of the regressor the optimiser sees (thesis: 200, 25 Hz over 8 s, for 10
#: harmonics), per harmonic.
OPTIMISER_SAMPLES_PER_HARMONIC = 20
OPTIMISER_SAMPLES_PER_PERIOD = OPTIMISER_SAMPLES_PER_HARMONIC * HARMONICS_DEFAULT
#: Samples per period of the regressor in the final report (250 Hz set-point rate over 8 s).
REPORT_SAMPLES_PER_PERIOD = 2000
#: Rate [Hz] at which every returned trajectory is checked against every constraint.
VERIFICATION_RATE_HZ = 1000.0
#: Motor torque limit of excitation trajectories, as a fraction of T_max (prior model, friction included).
TORQUE_FRACTION_DEFAULT = 0.7
#: Sharpness of the log-sum-exp maximum of the torque ratios in the optimiser's constraint.
TORQUE_SOFT_MAX_SHARPNESS = 200.0
#: Exponent p of the soft minimum sigma_p = (sum sigma_i^-p)^(-1/p) the optimiser maximises.
SOFT_MIN_EXPONENT = 20.0
#: Forward-difference step of the regressor's sensitivity to q [rad] and qd [rad/s].
FINITE_DIFFERENCE_STEP = 1e-6
#: Condition number above which the optimiser's singular values come from the SVD of A rather
#: than from its Gram matrix (relative error about eps kappa^2 there).
GRAM_CONDITION_LIMIT = 1e5
#: Samples per period of the constraint grid the optimiser sees, per harmonic (at 16 the worst
#: overshoot between grid points, 1 - cos(pi/16), is 2 % of a limit).
CONSTRAINT_SAMPLES_PER_HARMONIC = 16
#: Factor on -ln sigma_p handed to SLSQP. SLSQP starts from an identity Hessian, so its first
#: steps are -gradient; at this scale they stay where the linearisation holds (measured: steady
#: progress, where the unscaled objective overshoots and oscillates between local optima).
OBJECTIVE_SCALE = 0.1

#: Labels of the two points the Cartesian constraints apply to.
CARTESIAN_POINTS = ("TCP", "wrist centre")


# --------------------------------------------------------------------------------------------
# Trajectory parametrisation, thesis (4.75)-(4.76)


@dataclass(frozen=True, eq=False)
class FourierTrajectory:
    """A finite Fourier series per joint, thesis (4.75) in velocity-amplitude form.

    Attributes
    ----------
    offset:
        (6,) q0 [rad], the joint angles about which the trajectory oscillates (its mean).
    sine:
        (6, h) a_jl [rad/s]: amplitude of the cos(w0 l t) term of joint j's *velocity*.
    cosine:
        (6, h) b_jl [rad/s]: amplitude of the sin(w0 l t) term of joint j's velocity.
    omega0:
        Basic pulsation w0 [rad/s]; the period is 2 pi / w0 [s].

    ``parameters`` flattens them as thesis (4.76): q0_1..q0_6, then a (joint-major: a_11..a_1h,
    a_21, ...), then b in the same order.
    """

    offset: np.ndarray
    sine: np.ndarray
    cosine: np.ndarray
    omega0: float = OMEGA0_DEFAULT

    def __post_init__(self) -> None:
        offset = np.array(self.offset, dtype=float).reshape(N_JOINTS)
        sine = np.array(self.sine, dtype=float)
        cosine = np.array(self.cosine, dtype=float)
        if sine.ndim != 2 or sine.shape[0] != N_JOINTS or sine.shape[1] < 1 or sine.shape != cosine.shape:
            raise Rx90Error(
                f"Fourier amplitudes must both have shape (6, h) with h >= 1, got {sine.shape} and {cosine.shape}"
            )
        if not (np.isfinite(self.omega0) and self.omega0 > 0.0):
            raise Rx90Error(f"basic pulsation omega0 must be positive, got {self.omega0}", field="omega0")
        for array in (offset, sine, cosine):
            array.setflags(write=False)
        object.__setattr__(self, "offset", offset)
        object.__setattr__(self, "sine", sine)
        object.__setattr__(self, "cosine", cosine)
        object.__setattr__(self, "omega0", float(self.omega0))

    @property
    def harmonics(self) -> int:
        """Number of harmonics h."""
        return self.sine.shape[1]

    @property
    def period(self) -> float:
        """Period 2 pi / w0 [s]."""
        return 2.0 * math.pi / self.omega0

    @property
    def parameters(self) -> np.ndarray:
        """The trajectory parameter vector p^(t) of thesis (4.76), 6 (2h + 1) entries."""
        return np.concatenate([self.offset, self.sine.ravel(), self.cosine.ravel()])

    @classmethod
    def from_parameters(cls, parameters: np.ndarray, harmonics: int, omega0: float = OMEGA0_DEFAULT) -> "FourierTrajectory":
        """Inverse of :attr:`parameters`."""
        parameters = np.asarray(parameters, dtype=float)
        if parameters.shape != (N_JOINTS * (2 * harmonics + 1),):
            expected = N_JOINTS * (2 * harmonics + 1)
            raise Rx90Error(f"{harmonics} harmonics need {expected} parameters, got {parameters.shape}")
        n = N_JOINTS * harmonics
        return cls(
            offset=parameters[:N_JOINTS],
            sine=parameters[N_JOINTS : N_JOINTS + n].reshape(N_JOINTS, harmonics),
            cosine=parameters[N_JOINTS + n :].reshape(N_JOINTS, harmonics),
            omega0=omega0,
        )

    def joint_coefficients(self) -> np.ndarray:
        """(6, 2h + 1): per joint [q0, a_1..a_h, b_1..b_h], the columns of :func:`fourier_basis`."""
        return np.column_stack([self.offset, self.sine, self.cosine])

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], qd [rad/s], qdd [rad/s²] at times t [s], each (len(t), 6), thesis (4.75)."""
        basis_q, basis_qd, basis_qdd = fourier_basis(t, self.harmonics, self.omega0)
        coefficients = self.joint_coefficients().T
        return basis_q @ coefficients, basis_qd @ coefficients, basis_qdd @ coefficients


def fade_window(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Septic smoothstep w(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7 on [0, 1] and its 3 x-derivatives.

    w(0) = 0, w(1) = 1; w', w'', w''' vanish at both ends (so a faded trajectory starts at rest
    with zero jerk and joins the periodic part C^3). Clipped to 0 below 0 and 1 above 1.
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    x3 = x**3
    w = x3 * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))
    dw = 140.0 * x3 * (1.0 - x) ** 3
    ddw = 420.0 * x**2 * (1.0 - x) ** 2 * (1.0 - 2.0 * x)
    dddw = 840.0 * x * (1.0 - x) * (1.0 - 5.0 * x + 5.0 * x**2)
    return w, dw, ddw, dddw


@dataclass(frozen=True, eq=False)
class FadedTrajectory:
    """The measured trajectory: ``n_periods`` periods of a Fourier trajectory, faded in and out.

    q(t) = q0 + w(t) d(t) for 0 <= t <= n_periods T, d(t) the periodic deviation from q0 and w the
    window of :func:`fade_window` rising over the first period, 1 over the middle ones and falling
    over the last (thesis 4.4.2: "the start and end of the trajectory have been filtered").
    """

    fourier: FourierTrajectory
    n_periods: int = N_PERIODS_MEASURED

    def __post_init__(self) -> None:
        if int(self.n_periods) < 2:
            raise Rx90Error(
                f"a faded trajectory needs at least 2 periods (fade-in, fade-out), got {self.n_periods}", field="n_periods"
            )

    @property
    def period(self) -> float:
        """Period T [s] of the underlying Fourier trajectory."""
        return self.fourier.period

    @property
    def duration(self) -> float:
        """Total duration n_periods T [s]."""
        return self.n_periods * self.period

    def window(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """w(t) [-], dw/dt [1/s], d²w/dt² [1/s²]."""
        return _window(np.asarray(t, dtype=float), self.period, self.n_periods)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q [rad], qd [rad/s], qdd [rad/s²] at times t [s] (0 <= t <= duration), each (len(t), 6)."""
        basis_q, basis_qd, basis_qdd = fourier_basis(
            t, self.fourier.harmonics, self.fourier.omega0, window=self.window(t)
        )
        coefficients = self.fourier.joint_coefficients().T
        return basis_q @ coefficients, basis_qd @ coefficients, basis_qdd @ coefficients


def _window(t: np.ndarray, period: float, n_periods: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rise = fade_window(t / period)
    fall = fade_window((n_periods * period - t) / period)
    w = np.minimum(rise[0], fall[0])
    in_fall = t > 0.5 * n_periods * period
    dw = np.where(in_fall, -fall[1], rise[1]) / period
    ddw = np.where(in_fall, fall[2], rise[2]) / period**2
    return w, dw, ddw


def fourier_basis(
    t: np.ndarray,
    harmonics: int,
    omega0: float,
    window: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Basis matrices (len(t), 2h + 1) mapping one joint's [q0, a_1..a_h, b_1..b_h] to q, qd, qdd.

    Without ``window``: the periodic series of thesis (4.75). With ``window`` = (w, dw/dt,
    d²w/dt²) at the same times: q = q0 + w d, qd = w' d + w d', qdd = w'' d + 2 w' d' + w d'',
    d being the periodic deviation. Units: rad, rad/s, rad/s² per rad/s of amplitude.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    order = np.arange(1, harmonics + 1, dtype=float)
    pulsation = omega0 * order  # (h,) [rad/s]
    phase = np.outer(t, pulsation)
    sin, cos = np.sin(phase), np.cos(phase)
    deviation = np.hstack([sin / pulsation, -cos / pulsation])
    deviation_rate = np.hstack([cos, sin])
    deviation_acceleration = np.hstack([-sin * pulsation, cos * pulsation])
    if window is not None:
        w, dw, ddw = (np.asarray(x, dtype=float).reshape(-1, 1) for x in window)
        deviation, deviation_rate, deviation_acceleration = (
            w * deviation,
            dw * deviation + w * deviation_rate,
            ddw * deviation + 2.0 * dw * deviation_rate + w * deviation_acceleration,
        )
    ones, zeros = np.ones((t.size, 1)), np.zeros((t.size, 1))
    return (
        np.hstack([ones, deviation]),
        np.hstack([zeros, deviation_rate]),
        np.hstack([zeros, deviation_acceleration]),
    )


def _parameter_index(harmonics: int) -> np.ndarray:
    """(6, 2h + 1): index into the (4.76) parameter vector of each per-joint coefficient."""
    index = np.empty((N_JOINTS, 2 * harmonics + 1), dtype=int)
    for j in range(N_JOINTS):
        index[j, 0] = j
        index[j, 1 : 1 + harmonics] = N_JOINTS + j * harmonics + np.arange(harmonics)
        index[j, 1 + harmonics :] = N_JOINTS + N_JOINTS * harmonics + j * harmonics + np.arange(harmonics)
    return index


# --------------------------------------------------------------------------------------------
# Constraints


@dataclass(frozen=True)
class KeepOutBox:
    """An axis-aligned box in the world frame that the TCP and the wrist centre must stay out of.

    ``lower``, ``upper``: (3,) corners [m] (entries may be -inf / +inf); ``name`` for messages.
    """

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    name: str = "keep-out box"

    def __post_init__(self) -> None:
        lower = tuple(float(v) for v in np.asarray(self.lower, dtype=float).reshape(-1))
        upper = tuple(float(v) for v in np.asarray(self.upper, dtype=float).reshape(-1))
        if len(lower) != 3 or len(upper) != 3:
            raise Rx90Error(
                f"keep-out box {self.name!r}: corners need 3 coordinates (x, y, z), got {len(lower)} and {len(upper)}",
                field="keep_out_boxes",
            )
        if any(math.isnan(v) for v in lower + upper) or not all(lo < hi for lo, hi in zip(lower, upper)):
            raise Rx90Error(
                f"keep-out box {self.name!r}: needs lower < upper on every axis, got {lower} and {upper}",
                field="keep_out_boxes",
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def clearance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [m] of points (N, 3) to the box (positive outside) and its gradient (N, 3)."""
        lower, upper = np.asarray(self.lower), np.asarray(self.upper)
        below, above = lower - points, points - upper  # per axis: > 0 outside on that side
        excess = np.maximum(below, above)  # (N, 3); the box's half-width inside is the negative part
        side = np.where(below >= above, -1.0, 1.0)  # d(excess)/d(point) per axis
        outside = np.maximum(excess, 0.0)
        distance_out = np.sqrt(np.sum(outside**2, axis=1))
        is_outside = distance_out > 0.0
        deepest_axis = np.argmax(excess, axis=1)
        distance = np.where(is_outside, distance_out, excess[np.arange(len(points)), deepest_axis])
        gradient = np.zeros_like(points)
        safe = np.where(is_outside, distance_out, 1.0)[:, None]
        gradient[is_outside] = (side * outside / safe)[is_outside]
        inside = ~is_outside
        gradient[inside, deepest_axis[inside]] = side[inside, deepest_axis[inside]]
        return distance, gradient


def default_keep_out_boxes(robot: Robot) -> tuple[KeepOutBox, ...]:
    """The robot's own base column: |x|, |y| <= 0.25 m about the first axis, up to 0.15 m above the shoulder.

    The column is a box around joint 1's axis from 1 m below the base to 0.15 m above joint 2's
    axis (the shoulder housing), in the world frame.
    """
    frames = kin.joint_frames(robot.chain, np.zeros(N_JOINTS))
    axis_origin = frames[0, :3, 3]
    shoulder_height = frames[1, 2, 3]
    half_width = 0.25
    return (
        KeepOutBox(
            lower=(axis_origin[0] - half_width, axis_origin[1] - half_width, axis_origin[2] - shoulder_height - 1.0),
            upper=(axis_origin[0] + half_width, axis_origin[1] + half_width, shoulder_height + 0.15),
            name="base column",
        ),
    )


@dataclass(frozen=True, eq=False)
class ExcitationConstraints:
    """Everything an excitation trajectory must respect.

    Attributes
    ----------
    q_min, q_max:
        (6,) joint position limits [rad].
    qd_max, qdd_max:
        (6,) joint speed [rad/s] and acceleration [rad/s²] limits (symmetric).
    floor_z:
        Height [m] in the world frame that the TCP and the wrist centre must stay above.
    keep_out_boxes:
        Boxes the TCP and the wrist centre must stay out of.
    tau_max:
        (6,) joint-side motor torque limits [N·m] for the prior model's inverse dynamics along
        the trajectory (friction included), or None for no torque limit. The default from the
        robot is ``torque_fraction`` (0.7) of T_max: the rest is headroom for the controller and
        for what the prior model gets wrong (a trajectory the drives cannot follow trips the
        following-error limit and measures nothing).
    """

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray
    floor_z: float = 0.05
    keep_out_boxes: tuple[KeepOutBox, ...] = ()
    tau_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "qd_max", "qdd_max"):
            value = np.array(getattr(self, name), dtype=float).reshape(-1)
            if value.shape != (N_JOINTS,) or not np.all(np.isfinite(value)):
                raise Rx90Error(f"{name} needs 6 finite entries, got {value.tolist()}", field=name)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not np.all(self.q_min < self.q_max):
            j = int(np.argmin(self.q_max - self.q_min))
            raise Rx90Error(f"joint {j + 1}: q_min must be below q_max", field="q_min")
        for name in ("qd_max", "qdd_max"):
            if not np.all(getattr(self, name) > 0.0):
                raise Rx90Error(f"{name} must be positive on every joint", field=name)
        if not math.isfinite(float(self.floor_z)):
            raise Rx90Error(f"floor height must be finite, got {self.floor_z}", field="floor_z")
        object.__setattr__(self, "floor_z", float(self.floor_z))
        object.__setattr__(self, "keep_out_boxes", tuple(self.keep_out_boxes))
        if self.tau_max is not None:
            value = np.array(self.tau_max, dtype=float).reshape(-1)
            if value.shape != (N_JOINTS,) or not np.all(value > 0.0):
                raise Rx90Error(f"tau_max needs 6 positive entries, got {value.tolist()}", field="tau_max")
            value.setflags(write=False)
            object.__setattr__(self, "tau_max", value)

    @classmethod
    def from_robot(
        cls,
        robot: Robot,
        *,
        floor_z: float = 0.05,
        keep_out_boxes: Sequence[KeepOutBox] | None = None,
        torque_fraction: float | None = TORQUE_FRACTION_DEFAULT,
    ) -> "ExcitationConstraints":
        """The robot's joint limits, a floor ``floor_z`` [m], keep-out boxes (default: the base
        column) and motor torques up to ``torque_fraction`` of T_max (None: no torque limit)."""
        limits = robot.config.limits
        return cls(
            q_min=np.asarray(limits.q_min, float),
            q_max=np.asarray(limits.q_max, float),
            qd_max=np.asarray(limits.qd_max, float),
            qdd_max=np.asarray(limits.qdd_max, float),
            floor_z=floor_z,
            keep_out_boxes=default_keep_out_boxes(robot) if keep_out_boxes is None else tuple(keep_out_boxes),
            tau_max=None if torque_fraction is None else float(torque_fraction) * np.asarray(robot.max_joint_torque, float),
        )

    def cartesian_names(self) -> list[str]:
        """Names of the Cartesian constraints, in the order of :func:`_cartesian_clearances`."""
        names = []
        for point in CARTESIAN_POINTS:
            names.append(f"floor z >= {self.floor_z:g} m ({point})")
            for box in self.keep_out_boxes:
                names.append(f"keep-out box '{box.name}' ({point})")
        return names

    def to_dict(self) -> dict:
        """JSON-able description (SI units)."""
        return {
            "q_min": self.q_min.tolist(),
            "q_max": self.q_max.tolist(),
            "qd_max": self.qd_max.tolist(),
            "qdd_max": self.qdd_max.tolist(),
            "floor_z": self.floor_z,
            "keep_out_boxes": [
                {"name": box.name, "lower": list(box.lower), "upper": list(box.upper)} for box in self.keep_out_boxes
            ],
            "tau_max": None if self.tau_max is None else self.tau_max.tolist(),
        }


def _cartesian_points(robot: Robot, q: np.ndarray, with_jacobian: bool = False):
    """World positions of the TCP and the wrist centre (2, N, 3) [m], optionally their Jacobians (2, N, 3, 6)."""
    frames = kin.joint_frames(robot.chain, q)  # (N, 6, 4, 4)
    tcp = (frames[:, 5] @ robot.chain.T_flange_tool)[:, :3, 3]
    wrist = frames[:, 4, :3, 3]  # origin of joint frame 5: the wrist centre (kinematics.wrist_centre)
    points = np.stack([tcp, wrist])
    if not with_jacobian:
        return points
    axes, origins = frames[:, :, :3, 2], frames[:, :, :3, 3]  # (N, 6, 3)
    jacobian = np.zeros((2, len(q), 3, N_JOINTS))
    for index, (point, last_joint) in enumerate(((tcp, N_JOINTS), (wrist, 5))):
        # revolute joint i moves a point attached after it with z_i x (p - o_i)
        columns = np.cross(axes[:, :last_joint], point[:, None, :] - origins[:, :last_joint])  # (N, k, 3)
        jacobian[index, :, :, :last_joint] = np.swapaxes(columns, 1, 2)
    return points, jacobian


def _cartesian_clearances(robot: Robot, constraints: ExcitationConstraints, q: np.ndarray, with_gradient: bool = False):
    """Clearances [m] (n_cartesian, N) of each Cartesian constraint (positive = satisfied).

    With ``with_gradient`` also their gradients with respect to q, (n_cartesian, N, 6) [m/rad].
    """
    if with_gradient:
        points, jacobian = _cartesian_points(robot, q, with_jacobian=True)
    else:
        points = _cartesian_points(robot, q)
    values, gradients = [], []
    for index in range(len(CARTESIAN_POINTS)):
        values.append(points[index, :, 2] - constraints.floor_z)
        if with_gradient:
            gradients.append(jacobian[index, :, 2, :])
        for box in constraints.keep_out_boxes:
            distance, d_distance_d_point = box.clearance(points[index])
            values.append(distance)
            if with_gradient:
                gradients.append(np.einsum("nk,nkj->nj", d_distance_d_point, jacobian[index]))
    values_array = np.array(values)
    if with_gradient:
        return values_array, np.array(gradients)
    return values_array


@dataclass(frozen=True)
class ConstraintCheck:
    """Result of checking a trajectory against every constraint on a dense time grid.

    ``margins`` maps each constraint's name to its worst normalised margin (>= 0: satisfied;
    joint limits as a fraction of the limit or range, Cartesian ones in m); ``worst_time`` maps it
    to the time [s] of that worst value.
    """

    margins: dict[str, float]
    worst_time: dict[str, float]
    rate_hz: float

    @property
    def feasible(self) -> bool:
        return all(value >= 0.0 for value in self.margins.values())

    @property
    def violated(self) -> list[str]:
        """Names of the violated constraints, worst first."""
        bad = [(value, name) for name, value in self.margins.items() if value < 0.0]
        return [name for _, name in sorted(bad)]

    @property
    def binding(self) -> str:
        """The constraint with the smallest margin (the most binding one)."""
        return min(self.margins, key=self.margins.get)


def _joint_margins(constraints: ExcitationConstraints, q, qd, qdd) -> dict[str, np.ndarray]:
    """Normalised per-sample margins of the joint limits, name -> (N,) (>= 0 satisfied)."""
    half_range = 0.5 * (constraints.q_max - constraints.q_min)
    centre = 0.5 * (constraints.q_max + constraints.q_min)
    out = {}
    for j in range(N_JOINTS):
        out[f"joint {j + 1} position limits"] = 1.0 - np.abs(q[:, j] - centre[j]) / half_range[j]
        out[f"joint {j + 1} velocity limit"] = 1.0 - np.abs(qd[:, j]) / constraints.qd_max[j]
        out[f"joint {j + 1} acceleration limit"] = 1.0 - np.abs(qdd[:, j]) / constraints.qdd_max[j]
    return out


def _torque_margins(robot: Robot, constraints: ExcitationConstraints, q, qd, qdd) -> dict[str, np.ndarray]:
    """Normalised per-sample margins of the motor torque limits (prior model), name -> (N,)."""
    if constraints.tau_max is None:
        return {}
    tau = robot.inverse_dynamics(q, qd, qdd)
    return {f"joint {j + 1} torque limit": 1.0 - np.abs(tau[:, j]) / constraints.tau_max[j] for j in range(N_JOINTS)}


def check_constraints(
    robot: Robot,
    constraints: ExcitationConstraints,
    trajectory: FadedTrajectory,
    *,
    rate_hz: float = VERIFICATION_RATE_HZ,
) -> ConstraintCheck:
    """Check the whole measured trajectory (all periods, fades included) at ``rate_hz`` [Hz]."""
    n = int(round(trajectory.duration * rate_hz)) + 1
    t = np.linspace(0.0, trajectory.duration, n)
    q, qd, qdd = trajectory.evaluate(t)
    per_sample = _joint_margins(constraints, q, qd, qdd) | _torque_margins(robot, constraints, q, qd, qdd)
    clearances = _cartesian_clearances(robot, constraints, q)
    for name, values in zip(constraints.cartesian_names(), clearances):
        per_sample[name] = values
    margins = {name: float(values.min()) for name, values in per_sample.items()}
    worst_time = {name: float(t[int(np.argmin(values))]) for name, values in per_sample.items()}
    return ConstraintCheck(margins=margins, worst_time=worst_time, rate_hz=float(rate_hz))


# --------------------------------------------------------------------------------------------
# The criterion: scaled regressor and its singular values, thesis (4.64), (4.67)-(4.74)


def column_scaling(p_prior: np.ndarray, zero_replacement: float = ZERO_PRIOR_SCALE) -> np.ndarray:
    """Diagonal of H^(P), thesis (4.73): the prior parameter values, zeros replaced by 1e-3.

    Magnitudes are used (a column's sign does not change the singular values).
    """
    magnitude = np.abs(np.asarray(p_prior, dtype=float))
    return np.where(magnitude > 0.0, magnitude, zero_replacement)


def scaled_regressor(robot: Robot, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """A = L Phi H (6N, n_p), thesis (4.67)-(4.73): rows over T_max, columns times the priors."""
    regressor = robot.regressor(q, qd, qdd)
    return _scale(regressor, 1.0 / robot.max_joint_torque, column_scaling(robot.p_prior))


def _scale(regressor: np.ndarray, row_scale: np.ndarray, column_scale: np.ndarray) -> np.ndarray:
    n = regressor.shape[0] // N_JOINTS
    scaled = regressor.reshape(n, N_JOINTS, -1) * row_scale[None, :, None] * column_scale[None, None, :]
    return scaled.reshape(regressor.shape)


def structural_rank(robot: Robot, *, samples: int = 400, seed: int = 0, tolerance: float = 1e-9) -> int:
    """Rank of the scaled regressor on generic random samples: the structural rank r (thesis 4.39).

    Samples q uniformly within the joint limits and qd, qdd uniformly within their limits,
    independently (generic, so the rank is the structural one: 55 for the RX90B, thesis 4.3.2);
    singular values below ``tolerance`` sigma_1 count as zero (the spectrum has a gap of about
    ten decades there). Deterministic for a given ``seed``.
    """
    rng = np.random.default_rng(seed)
    limits = robot.config.limits
    q = rng.uniform(limits.q_min, limits.q_max, size=(samples, N_JOINTS))
    qd = rng.uniform(-1.0, 1.0, size=(samples, N_JOINTS)) * np.asarray(limits.qd_max)
    qdd = rng.uniform(-1.0, 1.0, size=(samples, N_JOINTS)) * np.asarray(limits.qdd_max)
    singular_values = np.linalg.svd(scaled_regressor(robot, q, qd, qdd), compute_uv=False)
    return int(np.sum(singular_values > tolerance * singular_values[0]))


@dataclass(frozen=True)
class TrajectoryQuality:
    """Singular-value figures of merit of a trajectory's scaled regressor (one period).

    ``sigma_min`` sigma_r [-] (criterion 4.74), ``condition_number`` sigma_1/sigma_r (4.64),
    ``log_det`` sum_{i<=r} ln sigma_i, ``rank`` r used, ``samples`` along the period,
    ``singular_values`` all of them, descending.
    """

    sigma_min: float
    condition_number: float
    log_det: float
    rank: int
    samples: int
    singular_values: np.ndarray

    def to_dict(self) -> dict:
        return {
            "sigma_min": self.sigma_min,
            "condition_number": self.condition_number,
            "log_det": self.log_det,
            "rank": self.rank,
            "samples": self.samples,
        }


def _quality_from_singular_values(singular_values: np.ndarray, rank: int, samples: int) -> TrajectoryQuality:
    inside = singular_values[:rank]
    sigma_min = float(inside[-1])
    return TrajectoryQuality(
        sigma_min=sigma_min,
        condition_number=float(inside[0] / sigma_min) if sigma_min > 0.0 else math.inf,
        log_det=float(np.sum(np.log(np.maximum(inside, np.finfo(float).tiny)))),
        rank=int(rank),
        samples=int(samples),
        singular_values=singular_values,
    )


def trajectory_quality(
    robot: Robot,
    trajectory: FourierTrajectory | FadedTrajectory,
    rank: int,
    *,
    samples_per_period: int = REPORT_SAMPLES_PER_PERIOD,
) -> TrajectoryQuality:
    """sigma_r, condition number and log-det of one period's scaled regressor (thesis 4.74, 4.64).

    A faded trajectory is judged by its periodic part (periods 2-3, the ones identified from).
    """
    fourier = trajectory.fourier if isinstance(trajectory, FadedTrajectory) else trajectory
    t = np.arange(samples_per_period) * (fourier.period / samples_per_period)
    q, qd, qdd = fourier.evaluate(t)
    singular_values = np.linalg.svd(scaled_regressor(robot, q, qd, qdd), compute_uv=False)
    return _quality_from_singular_values(singular_values, rank, samples_per_period)


# --------------------------------------------------------------------------------------------
# Feasible random trajectories


@dataclass
class _DenseGrid:
    """Basis matrices of the whole faded schedule at the verification rate, for scaling and checks."""

    t: np.ndarray
    basis_q: np.ndarray
    basis_qd: np.ndarray
    basis_qdd: np.ndarray
    periodic: np.ndarray  # bool mask of the samples in the periodic periods

    @classmethod
    def build(cls, harmonics: int, omega0: float, n_periods: int, rate_hz: float) -> "_DenseGrid":
        period = 2.0 * math.pi / omega0
        n = int(round(n_periods * period * rate_hz)) + 1
        t = np.linspace(0.0, n_periods * period, n)
        bq, bqd, bqdd = fourier_basis(t, harmonics, omega0, window=_window(t, period, n_periods))
        periodic = (t >= period) & (t <= (n_periods - 1) * period)
        return cls(t, bq, bqd, bqdd, periodic)


def _random_amplitudes(rng: np.random.Generator, harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """Velocity amplitudes a, b ~ N(0, 1)/l: position amplitudes fall as 1/l², accelerations are flat."""
    order = np.arange(1, harmonics + 1, dtype=float)
    return rng.standard_normal((N_JOINTS, harmonics)) / order, rng.standard_normal((N_JOINTS, harmonics)) / order


def _fit_into_joint_limits(
    rng: np.random.Generator,
    constraints: ExcitationConstraints,
    grid: _DenseGrid,
    sine: np.ndarray,
    cosine: np.ndarray,
    fill: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Scale each joint's amplitudes to ``fill`` of its most binding joint limit; draw q0 so it fits.

    Returns (scale (6,), offset (6,)). Positions of the faded periods lie between q0 and the
    periodic ones (0 <= w <= 1), so the periodic range bounds them; speeds and accelerations of
    all periods scale linearly with the amplitudes.
    """
    coefficients = np.column_stack([np.zeros(N_JOINTS), sine, cosine]).T  # (2h+1, 6), q0 = 0
    rows = slice(None, None, 4)  # 250 Hz: ~200 samples per period of the highest harmonic, well inside `fill`
    deviation = grid.basis_q[rows] @ coefficients
    speed = np.abs(grid.basis_qd[rows] @ coefficients).max(axis=0)
    acceleration = np.abs(grid.basis_qdd[rows] @ coefficients).max(axis=0)
    low, high = deviation.min(axis=0), deviation.max(axis=0)
    span = constraints.q_max - constraints.q_min
    scale = fill * np.minimum.reduce([span / (high - low), constraints.qd_max / speed, constraints.qdd_max / acceleration])
    offset_low = constraints.q_min - scale * low
    offset_high = constraints.q_max - scale * high
    offset = rng.uniform(offset_low, offset_high)
    return scale, offset


def random_feasible_trajectories(
    robot: Robot,
    constraints: ExcitationConstraints,
    count: int,
    rng: np.random.Generator,
    *,
    harmonics: int = HARMONICS_DEFAULT,
    omega0: float = OMEGA0_DEFAULT,
    n_periods: int = N_PERIODS_MEASURED,
    fill: float = 0.98,
    shrink_steps: Sequence[float] = (1.0, 0.7, 0.5, 0.35, 0.25, 0.18),
    max_attempts: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[FourierTrajectory]:
    """``count`` random trajectories that satisfy every constraint at 1 kHz (fades included).

    Each attempt draws velocity amplitudes ~ N(0, 1)/l, scales every joint to ``fill`` of its
    most binding joint limit and draws q0 so the positions fit (:func:`_fit_into_joint_limits`);
    if a Cartesian constraint is violated it shrinks all amplitudes by ``shrink_steps`` (new q0
    each time) before giving up on that draw. ``progress(n_found)`` is called after each success.

    Raises
    ------
    Rx90Error
        When no attempt at all satisfies the constraints, naming the one that rejected most of
        them (e.g. a keep-out box covering the workspace, or a floor above every reachable pose).
    """
    _raise_if_statically_infeasible(robot, constraints, rng)
    grid = _DenseGrid.build(harmonics, omega0, n_periods, VERIFICATION_RATE_HZ)
    names = constraints.cartesian_names()
    found: list[FourierTrajectory] = []
    rejected_by: Counter[str] = Counter()
    attempts = 0
    max_attempts = 30 * count + 100 if max_attempts is None else max_attempts
    while len(found) < count and attempts < max_attempts:
        attempts += 1
        sine, cosine = _random_amplitudes(rng, harmonics)
        for shrink in shrink_steps:
            scale, offset = _fit_into_joint_limits(rng, constraints, grid, sine, cosine, fill * shrink)
            coefficients = np.column_stack([offset, scale[:, None] * sine, scale[:, None] * cosine])
            q = grid.basis_q @ coefficients.T
            # screen at 1/20 of the rate first (cheap rejections), then check at the full rate
            worst = _cartesian_clearances(robot, constraints, q[::20]).min(axis=1)
            if np.all(worst >= 0.0) and constraints.tau_max is not None:
                # motor torques of the prior model, screened at 1/16 of the rate (final check: 1 kHz)
                rows = slice(None, None, 16)
                margins = _torque_margins(robot, constraints, q[rows], grid.basis_qd[rows] @ coefficients.T,
                                          grid.basis_qdd[rows] @ coefficients.T)
                torque_worst = {name: float(v.min()) for name, v in margins.items()}
                binding = min(torque_worst, key=torque_worst.get)
                if torque_worst[binding] < 0.0:
                    rejected_by[binding] += 1
                    continue
            if np.all(worst >= 0.0):
                worst = _cartesian_clearances(robot, constraints, q).min(axis=1)
            if np.all(worst >= 0.0):
                sine_scaled, cosine_scaled = coefficients[:, 1 : 1 + harmonics], coefficients[:, 1 + harmonics :]
                found.append(FourierTrajectory(offset, sine_scaled, cosine_scaled, omega0))
                if progress is not None:
                    progress(len(found))
                break
            rejected_by[names[int(np.argmin(worst))]] += 1
    if not found:
        _raise_infeasible(constraints, rejected_by, attempts)
    return found


def _raise_if_statically_infeasible(
    robot: Robot, constraints: ExcitationConstraints, rng: np.random.Generator, poses: int = 4000
) -> None:
    """Fail fast when no rest pose within the joint limits satisfies the Cartesian constraints.

    Any trajectory of small enough amplitude about a feasible rest pose is feasible, so this is
    the case in which no trajectory at all can be found.
    """
    q = rng.uniform(constraints.q_min, constraints.q_max, size=(poses, N_JOINTS))
    clearances = _cartesian_clearances(robot, constraints, q)
    if np.any(np.all(clearances >= 0.0, axis=0)):
        return
    names = constraints.cartesian_names()
    binding, _ = Counter(names[int(k)] for k in np.argmin(clearances, axis=0)).most_common(1)[0]
    raise Rx90Error(
        f"no feasible excitation trajectory: {binding} is violated at every one of {poses} random rest poses "
        "within the joint limits; relax it or the joint limits",
        field=_constraint_field(binding),
    )


def _raise_infeasible(constraints, rejected_by: Counter, attempts: int) -> None:
    binding, count = rejected_by.most_common(1)[0] if rejected_by else ("joint limits", attempts)
    raise Rx90Error(
        f"no feasible excitation trajectory in {attempts} random attempts: {binding} rejected the most "
        f"({count}); relax it or the joint limits",
        field=_constraint_field(binding),
    )


def _constraint_field(name: str) -> str:
    if "torque" in name:
        return "max_joint_torque"
    if name.startswith("floor"):
        return "floor_z"
    if name.startswith("keep-out"):
        return "keep_out_boxes"
    return "limits"


# --------------------------------------------------------------------------------------------
# Optimisation


@dataclass(frozen=True)
class ExcitationProgress:
    """A progress report for a progress bar.

    ``phase``: ``random`` (finding feasible random trajectories), ``score`` (their sigma_r),
    ``optimise`` (SLSQP iterations over all starts), ``report``; ``completed`` of ``total``
    steps; the best sigma_r so far (NaN before the first); a short ``message``.
    """

    phase: str
    completed: int
    total: int
    best_sigma_min: float
    message: str = ""


@dataclass(frozen=True)
class StartResult:
    """One start of the multi-start optimisation: sigma_r (report grid) before and after, SLSQP
    iterations, cutting-plane rounds, whether the result passed the 1 kHz check, wall time [s]."""

    initial_sigma_min: float
    final_sigma_min: float
    iterations: int
    rounds: int
    feasible: bool
    seconds: float
    message: str


def _grid_sizes(harmonics: int) -> tuple[int, int]:
    """Samples per period of the optimiser's objective and of its constraint grid for h harmonics."""
    return (
        max(OPTIMISER_SAMPLES_PER_PERIOD, OPTIMISER_SAMPLES_PER_HARMONIC * harmonics),
        max(64, CONSTRAINT_SAMPLES_PER_HARMONIC * harmonics),
    )


class _Problem:
    """The optimisation problem on a fixed set of grids (internal).

    Objective: -ln sigma_p on 20 h (at least 200) samples of one period. Constraints:
    joint limits (linear in the parameters) and Cartesian clearances on the constraint grid, each
    normalised and shrunk by a margin.
    """

    def __init__(
        self,
        robot: Robot,
        constraints: ExcitationConstraints,
        rank: int,
        harmonics: int,
        omega0: float,
        n_periods: int,
        *,
        objective_samples: int | None = None,
        constraint_samples: int | None = None,
        joint_margin: float | None = None,
        cartesian_margin: float = 0.01,
        soft_min_exponent: float = SOFT_MIN_EXPONENT,
    ):
        self.robot = robot
        self.constraints = constraints
        self.rank = rank
        self.harmonics = harmonics
        self.omega0 = omega0
        self.period = 2.0 * math.pi / omega0
        self.n_periods = n_periods
        default_objective_samples, default_constraint_samples = _grid_sizes(harmonics)
        objective_samples = default_objective_samples if objective_samples is None else objective_samples
        constraint_samples = default_constraint_samples if constraint_samples is None else constraint_samples
        if joint_margin is None:
            # A trigonometric polynomial of degree h sampled at N equispaced points per period
            # peaks at most 1/cos(pi h/N) above its largest sample; shrink the limits by that
            # (plus a little for the slowly varying fade window) so the grid implies the limits.
            joint_margin = 1.0 - math.cos(math.pi * harmonics / constraint_samples) + 0.002
        self.joint_margin = joint_margin
        self.torque_margin = joint_margin
        self.cartesian_margin = cartesian_margin
        self.soft_min_exponent = soft_min_exponent
        self.index = _parameter_index(harmonics)
        self.row_scale = 1.0 / robot.max_joint_torque
        self.column_scale = column_scaling(robot.p_prior)
        t = np.arange(objective_samples) * (self.period / objective_samples)
        self.objective_basis = fourier_basis(t, harmonics, omega0)
        self.objective_samples = objective_samples
        # constraint grid: fade-in period, one periodic period, fade-out period
        base = np.arange(constraint_samples) * (self.period / constraint_samples)
        # (the periodic part repeats, so [T, 2T) stands for [T, 3T]; the fade-out includes its end)
        fade_out = (n_periods - 1) * self.period + np.append(base[1:], self.period)
        self.constraint_times = np.concatenate([base, self.period + base, fade_out])
        self._build_constraint_rows(self.constraint_times)
        self.evaluations = 0

    # ---- constraint rows
    def _build_constraint_rows(self, times: np.ndarray) -> None:
        times = np.unique(times)
        self.constraint_times = times
        window = _window(times, self.period, self.n_periods)
        bq, bqd, bqdd = fourier_basis(times, self.harmonics, self.omega0, window=window)
        c = self.constraints
        half_range = 0.5 * (c.q_max - c.q_min)
        centre = 0.5 * (c.q_max + c.q_min)
        n_coefficients = N_JOINTS * (2 * self.harmonics + 1)
        in_periodic = (times >= self.period) & (times <= (self.n_periods - 1) * self.period)
        rows, bounds = [], []
        for j in range(N_JOINTS):
            # positions: the periodic part bounds the faded ones (w in [0, 1]); q0 by the bounds
            for basis, limit, centre_j, mask in (
                (bq, half_range[j], centre[j], in_periodic),
                (bqd, c.qd_max[j], 0.0, slice(None)),
                (bqdd, c.qdd_max[j], 0.0, slice(None)),
            ):
                block = np.zeros((basis[mask].shape[0], n_coefficients))
                block[:, self.index[j]] = basis[mask] / limit
                allowed = (1.0 - self.joint_margin) * np.ones(block.shape[0])
                # |x - centre|/limit <= 1 - margin  <=>  allowed -/+ (x - centre)/limit >= 0
                rows += [-block, block]
                bounds += [allowed + centre_j / limit, allowed - centre_j / limit]
        self.linear_matrix = np.vstack(rows)
        self.linear_bound = np.concatenate(bounds)
        self.cartesian_basis_q = bq
        self.constraint_basis = (bq, bqd, bqdd)

    def add_constraint_times(self, times: np.ndarray) -> None:
        self._build_constraint_rows(np.concatenate([self.constraint_times, times]))

    def linear_constraint(self, theta: np.ndarray) -> np.ndarray:
        return self.linear_bound + self.linear_matrix @ theta

    def linear_jacobian(self, theta: np.ndarray) -> np.ndarray:
        return self.linear_matrix

    def _joint_coefficients(self, theta: np.ndarray) -> np.ndarray:
        return theta[self.index]  # (6, 2h + 1)

    def cartesian_constraint(self, theta: np.ndarray) -> np.ndarray:
        q = self.cartesian_basis_q @ self._joint_coefficients(theta).T
        return ((_cartesian_clearances(self.robot, self.constraints, q) - self.cartesian_margin) / 0.1).ravel()

    def cartesian_jacobian(self, theta: np.ndarray) -> np.ndarray:
        q = self.cartesian_basis_q @ self._joint_coefficients(theta).T
        _, gradient = _cartesian_clearances(self.robot, self.constraints, q, with_gradient=True)  # (m, N, 6)
        m, n = gradient.shape[:2]
        jacobian = np.zeros((m, n, self.index.size))
        for j in range(N_JOINTS):
            jacobian[:, :, self.index[j]] = gradient[:, :, j, None] * self.cartesian_basis_q[None, :, :]
        return jacobian.reshape(m * n, -1) / 0.1

    def _constraint_states(self, theta: np.ndarray):
        coefficients = self._joint_coefficients(theta).T
        return tuple(basis @ coefficients for basis in self.constraint_basis)

    def _torque_ratios(self, theta: np.ndarray):
        """|tau| / tau_max on the constraint grid (prior model), its Jacobian per sample and the sign."""
        states = self._constraint_states(theta)
        tau = self.robot.inverse_dynamics(*states)
        n = tau.shape[0]
        jacobian = np.zeros((n, N_JOINTS, self.index.size))
        for which, (basis, step) in enumerate(zip(self.constraint_basis, (FINITE_DIFFERENCE_STEP, FINITE_DIFFERENCE_STEP, 1e-3))):
            for j in range(N_JOINTS):
                perturbed = [x.copy() if k == which else x for k, x in enumerate(states)]
                perturbed[which][:, j] += step  # sample k's torque depends on sample k only
                dtau = (self.robot.inverse_dynamics(*perturbed) - tau) / step  # (n, 6)
                jacobian[:, :, self.index[j]] += dtau[:, :, None] * basis[:, None, :]
        ratio = np.abs(tau) / self.constraints.tau_max
        jacobian *= np.sign(tau)[:, :, None] / self.constraints.tau_max[None, :, None]
        return ratio, jacobian

    def _torque_soft_max(self, theta: np.ndarray):
        """Per joint a smooth maximum over the grid of |tau|/tau_max (log-sum-exp, sharpness
        TORQUE_SOFT_MAX_SHARPNESS: at most ln(n)/sharpness above the true maximum, so the
        constraint is conservative) and its gradient: 6 constraint rows instead of 6 per sample."""
        ratio, jacobian = self._torque_ratios(theta)
        beta = TORQUE_SOFT_MAX_SHARPNESS
        peak = ratio.max(axis=0)
        weights = np.exp(beta * (ratio - peak))
        total = weights.sum(axis=0)
        soft_max = peak + np.log(total) / beta
        weights /= total
        return soft_max, np.einsum("nj,njk->jk", weights, jacobian)

    def torque_constraint(self, theta: np.ndarray) -> np.ndarray:
        """(1 - margin) - softmax_k |tau_kj| / tau_max_j >= 0 per joint (prior model's inverse dynamics)."""
        return (1.0 - self.torque_margin) - self._torque_soft_max(theta)[0]

    def torque_jacobian(self, theta: np.ndarray) -> np.ndarray:
        return -self._torque_soft_max(theta)[1]

    # ---- objective
    def _states(self, theta: np.ndarray):
        coefficients = self._joint_coefficients(theta).T
        bq, bqd, bqdd = self.objective_basis
        return bq @ coefficients, bqd @ coefficients, bqdd @ coefficients

    def objective_and_gradient(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """-ln sigma_p and its gradient over the trajectory parameters."""
        self.evaluations += 1
        q, qd, qdd = self._states(theta)
        robot, n = self.robot, q.shape[0]
        regressor = robot.regressor(q, qd, qdd)
        A = _scale(regressor, self.row_scale, self.column_scale)
        inside, right_vectors = _leading_singular_pairs(A, self.rank)
        p = self.soft_min_exponent
        ratio = (inside[-1] / inside) ** p
        weights = ratio / ratio.sum()
        log_soft_min = math.log(inside[-1]) - math.log(ratio.sum()) / p
        # d(-ln sigma_p) = -sum_i (w_i / sigma_i) u_i^T dA v_i = <W, dA>, dA = L dPhi H, and with
        # u_i = A v_i / sigma_i: W = -A V diag(w / sigma^2) V^T
        W = -A @ ((right_vectors * (weights / inside**2)) @ right_vectors.T)
        W_regressor = _scale(W, self.row_scale, self.column_scale).reshape(n, -1)
        # per-sample sensitivities by batched forward differences: perturbing joint j of every
        # sample at once is exact bookkeeping, as sample k's rows depend on sample k only
        gradient_states = []
        for name, state, step in (("q", q, FINITE_DIFFERENCE_STEP), ("qd", qd, FINITE_DIFFERENCE_STEP), ("qdd", qdd, 1.0)):
            g = np.empty((n, N_JOINTS))
            for j in range(N_JOINTS):
                perturbed = state.copy()
                perturbed[:, j] += step  # the regressor is affine in qdd: that difference is exact
                args = {"q": (perturbed, qd, qdd), "qd": (q, perturbed, qdd), "qdd": (q, qd, perturbed)}[name]
                d_regressor = robot.regressor(*args) - regressor
                g[:, j] = np.sum(d_regressor.reshape(n, -1) * W_regressor, axis=1) / step
            gradient_states.append(g)
        bq, bqd, bqdd = self.objective_basis
        joint_gradient = gradient_states[0].T @ bq + gradient_states[1].T @ bqd + gradient_states[2].T @ bqdd
        gradient = np.zeros(self.index.size)
        gradient[self.index] = joint_gradient
        return -log_soft_min, gradient

    def bounds(self) -> list[tuple[float | None, float | None]]:
        c = self.constraints
        margin = self.joint_margin * (c.q_max - c.q_min) / 2.0
        offsets = [(c.q_min[j] + margin[j], c.q_max[j] - margin[j]) for j in range(N_JOINTS)]
        return offsets + [(None, None)] * (self.index.size - N_JOINTS)


def _leading_singular_pairs(A: np.ndarray, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``rank`` largest singular values of A (descending) and their right singular vectors.

    From the symmetric eigenproblem of the Gram matrix A^T A (n_p x n_p): sigma_i^2 and v_i.
    For the optimiser's objective only: its cost does not grow with the rows beyond one matrix
    product, and, unlike LAPACK's bidiagonalisation of the tall A, it does not slow down by orders
    of magnitude when a threaded BLAS competes with other processes for the cores. Its relative
    error on sigma_r is about eps kappa^2 (1e-6 at the kappa ~ 1e5 of random trajectories), so
    above kappa = ``GRAM_CONDITION_LIMIT`` it falls back to the SVD of A; reported values always
    use the SVD of A.
    """
    eigenvalues, eigenvectors = np.linalg.eigh(A.T @ A)
    order = np.argsort(eigenvalues)[::-1][:rank]
    singular_values = np.sqrt(np.maximum(eigenvalues[order], 0.0))
    if not singular_values[-1] > GRAM_CONDITION_LIMIT**-1 * singular_values[0]:
        _, singular_values, right_transposed = np.linalg.svd(A, full_matrices=False)
        return singular_values[:rank], right_transposed[:rank].T
    return singular_values, eigenvectors[:, order]


def _slsqp(problem: _Problem, theta0: np.ndarray, maxiter: int, on_iteration: Callable[[], None]):
    constraints = [
        {"type": "ineq", "fun": problem.linear_constraint, "jac": problem.linear_jacobian},
        {"type": "ineq", "fun": problem.cartesian_constraint, "jac": problem.cartesian_jacobian},
    ]
    if problem.constraints.tau_max is not None:
        constraints.append({"type": "ineq", "fun": problem.torque_constraint, "jac": problem.torque_jacobian})
    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        value, gradient = problem.objective_and_gradient(theta)
        return OBJECTIVE_SCALE * value, OBJECTIVE_SCALE * gradient

    return minimize(
        objective,
        theta0,
        jac=True,
        method="SLSQP",
        bounds=problem.bounds(),
        constraints=constraints,
        callback=lambda _: on_iteration(),
        options={"maxiter": maxiter, "ftol": 1e-7},
    )


def _violated_times(
    robot: Robot, constraints: ExcitationConstraints, trajectory: FadedTrajectory, rate_hz: float
) -> np.ndarray:
    """Times [s] of the local worsts of every violated constraint on the dense grid."""
    n = int(round(trajectory.duration * rate_hz)) + 1
    t = np.linspace(0.0, trajectory.duration, n)
    q, qd, qdd = trajectory.evaluate(t)
    per_sample = (list(_joint_margins(constraints, q, qd, qdd).values())
                  + list(_torque_margins(robot, constraints, q, qd, qdd).values())
                  + list(_cartesian_clearances(robot, constraints, q)))
    times = []
    for values in per_sample:
        bad = values < 0.0
        if not bad.any():
            continue
        # local minima among the violating samples
        left = np.concatenate([[np.inf], values[:-1]])
        right = np.concatenate([values[1:], [np.inf]])
        minima = bad & (values <= left) & (values <= right)
        times.append(t[minima])
    if not times:
        return np.zeros(0)
    # the worst instants drift a little when the optimiser reacts: take their neighbours too
    worst = np.concatenate(times)
    offsets = np.array([-10.0, -5.0, -2.0, 0.0, 2.0, 5.0, 10.0]) / rate_hz
    return np.clip((worst[:, None] + offsets[None, :]).ravel(), 0.0, trajectory.duration)


@dataclass(frozen=True)
class ExcitationDesign:
    """Result of :func:`design_excitation`.

    ``trajectory`` the optimised measured trajectory (faded, ``n_periods`` periods); ``quality``
    its figures of merit on the report grid; ``random_qualities`` those of the feasible random
    trajectories (the baseline, thesis fig. 4.4, and the pool the starts come from); ``starts``
    one entry per optimiser start; ``rank`` the structural rank r; ``check`` the 1 kHz
    constraint check of ``trajectory``; ``seconds`` wall time.
    """

    trajectory: FadedTrajectory
    quality: TrajectoryQuality
    random_qualities: tuple[TrajectoryQuality, ...]
    random_trajectories: tuple[FourierTrajectory, ...]
    starts: tuple[StartResult, ...]
    rank: int
    constraints: ExcitationConstraints
    check: ConstraintCheck
    seconds: float
    settings: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-able figures: sigma_min, the random baseline's median and best, ratios, etc."""
        random_sigma = np.array([rq.sigma_min for rq in self.random_qualities])
        median, best = float(np.median(random_sigma)), float(random_sigma.max())
        return {
            "sigma_min": self.quality.sigma_min,
            "random_sigma_min_median": median,
            "random_sigma_min_best": best,
            "ratio_to_random_median": self.quality.sigma_min / median,
            "ratio_to_random_best": self.quality.sigma_min / best,
            "condition_number": self.quality.condition_number,
            "log_det": self.quality.log_det,
            "random_condition_number_median": float(np.median([rq.condition_number for rq in self.random_qualities])),
            "random_log_det_median": float(np.median([rq.log_det for rq in self.random_qualities])),
            "rank": self.rank,
            "evaluation_samples_per_period": self.quality.samples,
            "random_count": len(self.random_qualities),
            "starts": len(self.starts),
            "start_sigma_min": [s.initial_sigma_min for s in self.starts],
            "optimised_sigma_min": [s.final_sigma_min for s in self.starts],
            "iterations": [s.iterations for s in self.starts],
            "binding_constraint": self.check.binding,
            "feasible_at_hz": self.check.rate_hz,
            "seconds": self.seconds,
        }


def design_excitation(
    robot: Robot,
    *,
    constraints: ExcitationConstraints | None = None,
    seed: int = 0,
    starts: int = 4,
    random_count: int = 100,
    harmonics: int = HARMONICS_DEFAULT,
    omega0: float = OMEGA0_DEFAULT,
    n_periods: int = N_PERIODS_MEASURED,
    max_iterations: int = 80,
    max_rounds: int = 3,
    rank: int | None = None,
    report_samples_per_period: int = REPORT_SAMPLES_PER_PERIOD,
    progress: Callable[[ExcitationProgress], None] | None = None,
) -> ExcitationDesign:
    """Design an excitation trajectory maximising sigma_r, thesis (4.74), under the constraints.

    1. ``random_count`` feasible random trajectories (the baseline of thesis fig. 4.4), each
       judged by sigma_r on ``report_samples_per_period`` samples of a period.
    2. From the ``starts`` best of them, SLSQP on the 6 (2h + 1) parameters maximising the soft
       minimum sigma_p (module docstring) for at most ``max_iterations`` iterations, the result
       checked at 1 kHz; violated instants join the constraint grid for up to ``max_rounds``
       rounds (the later ones of max(10, max_iterations / 4) iterations). A start whose result
       stays infeasible, or is worse than where it began, keeps its starting trajectory.
    3. The best feasible result by sigma_r on the report grid.

    Seeded: the same ``seed`` gives the same trajectory. ``progress`` receives
    :class:`ExcitationProgress` reports.

    Raises
    ------
    Rx90Error
        When no trajectory satisfies the constraints (naming the binding one), or on bad settings.
    """
    started = time.perf_counter()
    if harmonics < 1:
        raise Rx90Error(f"harmonics must be at least 1, got {harmonics}", field="harmonics")
    if starts < 0 or random_count < 1:
        raise Rx90Error(
            f"need starts >= 0 and at least one random trajectory, got starts={starts}, random_count={random_count}",
            field="starts",
        )
    constraints = ExcitationConstraints.from_robot(robot) if constraints is None else constraints
    rng = np.random.default_rng(seed)
    rank = structural_rank(robot) if rank is None else int(rank)
    report = _progress_reporter(progress)

    report("random", 0, random_count, math.nan, "feasible random trajectories")
    randoms = random_feasible_trajectories(
        robot,
        constraints,
        random_count,
        rng,
        harmonics=harmonics,
        omega0=omega0,
        n_periods=n_periods,
        progress=lambda k: report("random", k, random_count, math.nan, "feasible random trajectories"),
    )
    random_qualities = []
    for k, trajectory in enumerate(randoms):
        random_qualities.append(trajectory_quality(robot, trajectory, rank, samples_per_period=report_samples_per_period))
        best_random = max(q.sigma_min for q in random_qualities)
        report("score", k + 1, len(randoms), best_random, "sigma_r of the random trajectories")

    order = np.argsort([-q.sigma_min for q in random_qualities], kind="stable")
    best_trajectory = randoms[int(order[0])]
    best_quality = random_qualities[int(order[0])]
    start_results: list[StartResult] = []
    total = max(starts, 1) * max_iterations
    for start_number, pool_index in enumerate(order[:starts]):
        start_time = time.perf_counter()
        initial = randoms[int(pool_index)]
        initial_quality = random_qualities[int(pool_index)]
        problem = _Problem(robot, constraints, rank, harmonics, omega0, n_periods)
        theta = initial.parameters
        iterations, rounds, message = 0, 0, ""
        feasible = False
        counter = {"iterations": 0}

        def on_iteration(start_number=start_number, counter=counter):
            counter["iterations"] += 1
            report(
                "optimise",
                min(start_number * max_iterations + counter["iterations"], total),
                total,
                best_quality.sigma_min,
                f"start {start_number + 1}/{starts}",
            )

        for rounds in range(1, max_rounds + 1):
            # later rounds start next to the constraints and only need to restore feasibility
            budget = max_iterations if rounds == 1 else max(10, max_iterations // 4)
            result = _slsqp(problem, theta, budget, on_iteration)
            theta = result.x
            message = str(result.message)
            candidate = FadedTrajectory(FourierTrajectory.from_parameters(theta, harmonics, omega0), n_periods)
            violated = _violated_times(robot, constraints, candidate, VERIFICATION_RATE_HZ)
            if violated.size == 0:
                feasible = True
                break
            problem.add_constraint_times(violated)
        iterations = counter["iterations"]
        done = (start_number + 1) * max_iterations
        report("optimise", done, total, best_quality.sigma_min, f"start {start_number + 1}/{starts} done")
        final_quality = initial_quality
        if feasible:
            candidate_quality = trajectory_quality(
                robot, candidate.fourier, rank, samples_per_period=report_samples_per_period
            )
            if candidate_quality.sigma_min > initial_quality.sigma_min:
                final_quality = candidate_quality
                if candidate_quality.sigma_min > best_quality.sigma_min:
                    best_quality, best_trajectory = candidate_quality, candidate.fourier
        start_results.append(
            StartResult(
                initial_sigma_min=initial_quality.sigma_min,
                final_sigma_min=final_quality.sigma_min,
                iterations=iterations,
                rounds=rounds,
                feasible=feasible,
                seconds=time.perf_counter() - start_time,
                message=message,
            )
        )

    measured = FadedTrajectory(best_trajectory, n_periods)
    check = check_constraints(robot, constraints, measured)
    if not check.feasible:  # cannot happen: every accepted trajectory passed the same check
        raise Rx90Error(f"internal: the chosen trajectory violates {check.violated[0]!r}")
    report("report", 1, 1, best_quality.sigma_min, "done")
    return ExcitationDesign(
        trajectory=measured,
        quality=best_quality,
        random_qualities=tuple(random_qualities),
        random_trajectories=tuple(randoms),
        starts=tuple(start_results),
        rank=rank,
        constraints=constraints,
        check=check,
        seconds=time.perf_counter() - started,
        settings={
            "seed": seed,
            "starts": starts,
            "random_count": random_count,
            "harmonics": harmonics,
            "omega0": omega0,
            "n_periods": n_periods,
            "max_iterations": max_iterations,
            "max_rounds": max_rounds,
            "objective_samples_per_period": _grid_sizes(harmonics)[0],
            "constraint_samples_per_period": _grid_sizes(harmonics)[1],
            "report_samples_per_period": report_samples_per_period,
            "soft_min_exponent": SOFT_MIN_EXPONENT,
        },
    )


def _progress_reporter(progress: Callable[[ExcitationProgress], None] | None):
    def report(phase: str, completed: int, total: int, best: float, message: str) -> None:
        if progress is not None:
            progress(ExcitationProgress(phase, int(completed), int(total), float(best), message))

    return report
