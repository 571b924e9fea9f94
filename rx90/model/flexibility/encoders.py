"""Transmission stiffness from link-side (secondary) encoders: the deflection against the torque carried.

Beyond the thesis, whose joints are rigid (5.4.1 names flexible joints as the cause of its path
deviations). A joint with a motor encoder (``q``, joint side, already divided by the gear ratio) and
a link-side encoder (``q_link``) measures its transmission's deflection δ = q − q_link [rad]. The
elastic transmission carries τ_t = k δ (+ a lost motion). τ_t is not the drive torque: the rotor's
own inertia torque is spent before the gear,

    τ_t = τ_m − J_m u² q̈_m − α f(q̇)                       (motor side; J_m u²: thesis 2.5, 4.13)

and the arm at the link-side angles needs

    τ_t = RNEA(q_l, q̇_l, q̈_l) + τ_spring(q_l) + (1 − α) f(q̇)   (link side; thesis 4.12 without the rotor)

with f the joint friction (thesis 3.48) and α its share acting before the elastic element. The
difference of the two estimates is τ_m − J_m u² q̈ − RNEA − spring − f, the rigid model's residual,
independent of α: it tests the model, not the split. We take α = 0 (the gear's mesh and bearing
friction, which the tribological model describes, act at the gear's output, so the transmission
carries them; the motor's own bearing friction is small) and say so in the summary.

The fitted per-joint model (linear least squares) is

    δ(t) = τ_t(t) / k + λ q̇_m(t) + b · tanh(τ_t / τ_s) + δ₀

λ [s] is a time lag between the two encoders (δ of a lag λ is λ q̇), b [rad] half a lost-motion
band (backlash 2b shows as a jump of δ at the torque's reversals; τ_s = 2 % of the joint's torque
range smooths the jump), δ₀ [rad] the encoders' zero difference. The standard errors are
Newey-West (the residuals are coloured: a plain least-squares std would be too small). A residual
periodic in the motor angle (encoder eccentricity, one and two cycles per motor revolution) is
reported separately (:func:`encoder_harmonics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LinkEncoderFit", "DeflectionPrediction", "transmitted_torque_motor_side", "transmitted_torque_link_side",
           "fit_link_encoder_stiffness", "predict_deflection", "encoder_harmonics", "reverses", "SMOOTHING_FRACTION", "REVERSAL_SHARE"]

#: τ_s of the lost-motion term as a fraction of the joint's transmitted-torque range [-]
SMOOTHING_FRACTION = 0.02
#: Newey-West bandwidth [s]: the residuals' correlation time at the logs' excitation
HAC_WINDOW_S = 0.2


@dataclass
class LinkEncoderFit:
    """One joint's fit of δ = τ_t/k + λ q̇ + b tanh(τ_t/τ_s) + δ₀ (SI units, see the module)."""

    joint: int  # 1-based
    stiffness: float  # k [N·m/rad]; inf if the compliance is not positive
    stiffness_std: float
    compliance: float  # 1/k [rad/(N·m)]
    compliance_std: float
    lag_s: float  # λ [s]
    lag_std_s: float
    backlash_rad: float  # b [rad] (half the lost-motion band 2b)
    backlash_std_rad: float
    offset_rad: float  # δ₀ [rad]
    torque_smoothing: float  # τ_s [N·m]
    rms_deflection: float  # rms of δ about its mean [rad]
    rms_residual: float  # [rad]
    rms_residual_stiffness_only: float  # the straight line δ = τ_t/k + δ₀ alone [rad]
    stiffness_only: float  # its k [N·m/rad]
    residual: np.ndarray  # [rad]
    predicted: np.ndarray  # [rad]

    def coefficients(self) -> np.ndarray:
        """(1/k, λ, b, δ₀), b = 0 where it was not fitted."""
        return np.nan_to_num(np.array([self.compliance, self.lag_s, self.backlash_rad, self.offset_rad]), nan=0.0)

    @property
    def stiffness_lower_bound(self) -> float:
        """k at the compliance's +2 std [N·m/rad]: what the log can claim where 1/k is not significant."""
        return float(1.0 / (self.compliance + 2.0 * self.compliance_std)) if self.compliance + 2 * self.compliance_std > 0 else np.inf

    @property
    def significant(self) -> bool:
        """1/k more than 2 std above zero."""
        return bool(self.compliance > 2.0 * self.compliance_std)


@dataclass
class DeflectionPrediction:
    predicted: np.ndarray  # [rad]
    residual: np.ndarray  # [rad]
    rms_residual: float
    rms_deflection: float


def transmitted_torque_motor_side(tau_drive, qdd_motor, rotor_inertia_joint_side, friction=None, alpha: float = 0.0):
    """τ_t = τ_m − J_m u² q̈_m − α f [N·m] (joint side); arrays (N, n), ``rotor_inertia_joint_side`` (n,) [kg·m²]."""
    tau = np.asarray(tau_drive, float) - np.asarray(qdd_motor, float) * np.asarray(rotor_inertia_joint_side, float)
    if friction is not None and alpha:
        tau = tau - alpha * np.asarray(friction, float)
    return tau


def transmitted_torque_link_side(robot, q_link, qd_link, qdd_link, friction=None, alpha: float = 0.0):
    """τ_t = RNEA(q_l, q̇_l, q̈_l) + τ_spring(q_l) + (1 − α) f [N·m] for all six joints (N, 6).

    ``q_link`` etc. are full 6-vectors (the motor-side values where a joint has no link encoder)."""
    tau = robot.rigid_inverse_dynamics(q_link, qd_link, qdd_link) + robot.spring_torque(q_link)
    if friction is not None:
        tau = tau + (1.0 - alpha) * np.asarray(friction, float)
    return tau


#: the lost motion b is fitted only if the transmitted torque spends this share of the log on each side of zero
REVERSAL_SHARE = 0.10


def _design(tau_t, qd, smoothing, with_backlash=True):
    lost_motion = np.tanh(tau_t / smoothing) if with_backlash else np.zeros_like(tau_t)
    return np.column_stack([tau_t, qd, lost_motion, np.ones_like(tau_t)])


def reverses(tau_t) -> bool:
    """Whether the torque changes sign often enough for a lost-motion band to be told from an offset."""
    tau_t = np.asarray(tau_t, float)
    return bool(min(np.mean(tau_t > 0), np.mean(tau_t < 0)) >= REVERSAL_SHARE)


def _newey_west(X: np.ndarray, r: np.ndarray, lags: int) -> np.ndarray:
    """Heteroscedasticity- and autocorrelation-consistent covariance of least-squares coefficients."""
    scale = np.maximum(np.sqrt(np.mean(X**2, axis=0)), 1e-300)
    Xs = X / scale  # columns of unit rms: N·m, rad/s and 1 differ by 1e3-1e4
    XtX_inv = np.linalg.pinv(Xs.T @ Xs)
    u = Xs * r[:, None]
    S = u.T @ u
    for L in range(1, lags + 1):
        w = 1.0 - L / (lags + 1.0)
        G = u[L:].T @ u[:-L]
        S += w * (G + G.T)
    return (XtX_inv @ S @ XtX_inv) / np.outer(scale, scale)


def fit_link_encoder_stiffness(joint: int, delta, tau_t, qd_motor, sample_rate_hz: float,
                               smoothing: float | None = None, fixed_stiffness: float | None = None) -> LinkEncoderFit:
    """Fit one joint's compliance, encoder lag, lost motion and offset to its deflection (module docstring).

    ``delta`` [rad], ``tau_t`` [N·m], ``qd_motor`` [rad/s]: (N,) samples at ``sample_rate_hz``. The lost
    motion b is fitted only where the torque reverses (:func:`reverses`; else b = NaN: one-sided torque
    cannot tell it from the offset). ``fixed_stiffness`` [N·m/rad] holds k (e.g. a published value; its
    std is then 0) and fits the rest: how much worse the residual gets is the measurement against it.
    """
    delta, tau_t, qd = (np.asarray(x, float).ravel() for x in (delta, tau_t, qd_motor))
    if not (delta.size == tau_t.size == qd.size) or delta.size < 20:
        raise ValueError("delta, tau_t and qd_motor must be equally long (>= 20 samples)")
    if smoothing is None:
        smoothing = max(SMOOTHING_FRACTION * float(np.ptp(tau_t)), 1e-9)
    with_backlash = reverses(tau_t)
    X = _design(tau_t, qd, smoothing, with_backlash)
    free = [0, 1, 3] + ([2] if with_backlash else [])
    target = delta.copy()
    if fixed_stiffness is not None:
        free.remove(0)
        target = delta - tau_t / float(fixed_stiffness)
    c = np.zeros(4)
    c[free], *_ = np.linalg.lstsq(X[:, free], target, rcond=None)
    if fixed_stiffness is not None:
        c[0] = 1.0 / float(fixed_stiffness)
    predicted = X @ c
    r = delta - predicted
    std = np.zeros(4)
    cov = _newey_west(X[:, free], r, max(1, int(round(HAC_WINDOW_S * sample_rate_hz))))
    std[free] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    if not with_backlash:
        c[2], std[2] = np.nan, np.nan
    X0 = X[:, [0, 3]]
    c0, *_ = np.linalg.lstsq(X0, delta, rcond=None)
    r0 = delta - X0 @ c0
    compliance, compliance_std = float(c[0]), float(std[0])
    k = 1.0 / compliance if compliance > 0 else np.inf
    k_std = compliance_std / compliance**2 if compliance > 0 else np.inf
    return LinkEncoderFit(
        joint=int(joint), stiffness=float(k), stiffness_std=float(k_std), compliance=compliance,
        compliance_std=compliance_std, lag_s=float(c[1]), lag_std_s=float(std[1]), backlash_rad=float(c[2]),
        backlash_std_rad=float(std[2]), offset_rad=float(c[3]), torque_smoothing=float(smoothing),
        rms_deflection=float(np.std(delta)), rms_residual=float(np.sqrt(np.mean(r**2))),
        rms_residual_stiffness_only=float(np.sqrt(np.mean(r0**2))),
        stiffness_only=float(1.0 / c0[0]) if c0[0] > 0 else float("inf"), residual=r, predicted=predicted)


def predict_deflection(fit: LinkEncoderFit, delta, tau_t, qd_motor) -> DeflectionPrediction:
    """Another log's deflection predicted with ``fit``'s coefficients (its k, λ, b, δ₀ and τ_s), unchanged."""
    delta = np.asarray(delta, float).ravel()
    X = _design(np.asarray(tau_t, float).ravel(), np.asarray(qd_motor, float).ravel(), fit.torque_smoothing)
    predicted = X @ fit.coefficients()
    r = delta - predicted
    return DeflectionPrediction(predicted, r, float(np.sqrt(np.mean(r**2))), float(np.std(delta)))


def encoder_harmonics(residual, q_motor_joint_side, gear_ratio: float, harmonics=(1, 2)) -> dict[int, float]:
    """Amplitude [rad] of the residual's components periodic in the motor angle, ``h`` cycles per motor
    revolution (u q per revolution), by least squares on sin/cos with an offset."""
    phase = float(gear_ratio) * np.asarray(q_motor_joint_side, float).ravel()
    r = np.asarray(residual, float).ravel()
    columns = [np.ones_like(phase)]
    for h in harmonics:
        columns += [np.sin(h * phase), np.cos(h * phase)]
    c, *_ = np.linalg.lstsq(np.column_stack(columns), r, rcond=None)
    return {int(h): float(np.hypot(c[1 + 2 * i], c[2 + 2 * i])) for i, h in enumerate(harmonics)}
