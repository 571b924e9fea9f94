"""The closed loop on a logged joint reference, against the log's following error and torque (a real
cabinet's log: the KUKA KR 300's), the KUKA-like cabinet fitted on it, and the two kinematic
baselines of its following error.

Following error e = q_r - q [rad, joint side] (the KR 300's logs: ``error_pos_deg`` is exactly
``ref_pos_deg`` minus the link-side angle on axes 1-3 and minus the motor-side angle on 4-6).
The closed loop (:func:`rx90.model.closed_loop.simulate`, thesis 2.3 with the model-based torque
feed-forward of ``controller.torque_feedforward``) follows the log's 250 Hz set-points; its e and
motor torque T^(m) (thesis 2.6) are read at the log's instants.

Public API: ``TrajectoryPrediction``, ``predict_trajectory(robot, t, q_ref, *, controller=None)``,
``compare(prediction, e_measured, tau_measured)``, ``kinematic_lag(t, q_ref, e, *, fit=None)``,
``position_gain_lag(t, q_ref, kp)``, ``fit_cabinet(robot, t, q_ref, e, *, delays, gains)``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from rx90.errors import Rx90Error
from rx90.model.arm.robot import Robot
from rx90.model.closed_loop.driver import model_feedforward_current, simulate

#: the following-error limit the prediction runs with [rad]: a log's robot did not trip, so the
#: prediction must not stop where the model is off
NO_TRIP_RAD = 10.0
#: set-point delays tried by the cabinet fit [set-point periods]
CABINET_DELAYS = (0, 1, 2)
#: torque feed-forward gains tried per joint by the cabinet fit [-]: from none (0, the P-P loop carries
#: all torque) to 1.5 (the KR 300's wrist took the former grid's edge 1.3), finer around the model's 1
CABINET_GAINS = (0.0, 0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5)


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=0))


@dataclasses.dataclass(frozen=True)
class TrajectoryPrediction:
    """Predicted following error ``e`` = q_r - q [rad] and motor torque ``tau`` [N·m, joint side], (N, 6),
    at the log's instants ``t`` [s]; ``controller`` the overrides it ran with."""

    t: np.ndarray
    e: np.ndarray
    tau: np.ndarray
    controller: dict


def predict_trajectory(robot: Robot, t: np.ndarray, q_ref: np.ndarray, *, controller: Mapping | None = None,
                       qd_ref: np.ndarray | None = None) -> TrajectoryPrediction:
    """The closed loop (thesis 2.3-2.6, 4.12) on the set-points ``q_ref`` (N, 6) [rad] at ``t`` (N,) [s],
    from rest under control at q_ref[0], with quantisation off (a log's torque is not the DAC's)."""
    overrides = {"following_error_limit": NO_TRIP_RAD, **dict(controller or {})}
    q0 = resting_pose(robot, np.asarray(q_ref, float)[0], overrides)
    result = simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, controller=overrides, quantisation=False, q0=q0)
    q = result.at("q", t)
    return TrajectoryPrediction(t=np.asarray(t, float), e=np.asarray(q_ref, float) - q, tau=result.at("motor_torque", t),
                                controller=overrides)


def resting_pose(robot: Robot, q_ref0: np.ndarray, controller: Mapping | None = None) -> np.ndarray:
    """Where the arm rests under control at the set-point q_ref0 [rad]: q_ref0 itself with a position
    integrator; without one (``ki`` = 0, the KR 300's P-P cascade) the P loops carry what the torque
    feed-forward does not, i_loop = i_hold - k_tff i_ff,rest [A] (thesis 2.6), at the motor position
    error i_loop / (kv kp) [rad], so the arm rests at q0 = q_ref0 - T^-1 i_loop(q0) / (kv kp) (i_hold at q0).
    Starting there, the simulated loop starts in its equilibrium."""
    settings = robot.controller_settings(controller)
    q_ref0 = np.asarray(q_ref0, float)
    if np.any(settings.ki > 0) or np.any(settings.kv * settings.kp <= 0):
        return q_ref0.copy()
    held = np.zeros(6)
    if settings.torque_feedforward == "model":
        rest = model_feedforward_current(robot, (q_ref0 @ robot.gear_matrix.T)[None], np.zeros((1, 6)), np.zeros((1, 6)))[0]
        held = settings.k_tff * rest
    q0 = q_ref0.copy()
    for _ in range(4):  # gravity at the sagged pose: a fixed point, contracting by the sag's gravity gradient
        current = robot.current_from_motor_torque(robot.holding_torque(q0)) - held
        q0 = q_ref0 - np.linalg.solve(robot.gear_matrix, current / (settings.kv * settings.kp))
    return q0


def compare(e_predicted: np.ndarray, e_measured: np.ndarray, tau_predicted: np.ndarray | None = None,
            tau_measured: np.ndarray | None = None) -> dict:
    """Per joint: ``following_error_ratio`` rms(e_pred - e_meas) / rms(e_meas); ``torque_ratio``
    rms(tau_pred - tau_meas) / rms(tau_meas); the rms values [rad, N·m]."""
    out = {
        "following_error_ratio": (_rms(e_predicted - e_measured) / _rms(e_measured)).tolist(),
        "rms_following_error_measured_deg": np.degrees(_rms(e_measured)).tolist(),
        "rms_following_error_predicted_deg": np.degrees(_rms(e_predicted)).tolist(),
    }
    if tau_predicted is not None and tau_measured is not None:
        out["torque_ratio"] = (_rms(tau_predicted - tau_measured) / _rms(tau_measured)).tolist()
    return out


def _shift(x: np.ndarray, samples: int) -> np.ndarray:
    """x delayed by ``samples`` (the first value held)."""
    if samples <= 0:
        return x.copy()
    return np.concatenate([np.repeat(x[:1], samples, axis=0), x[: x.shape[0] - samples]])


def kinematic_lag(t: np.ndarray, q_ref: np.ndarray, e: np.ndarray, *, fit: Mapping | None = None,
                  max_delay: int = 25) -> tuple[np.ndarray, dict]:
    """Baseline: e_j ≈ g_j qd_ref_j(t - d_j), per joint the delay d_j [samples, 0..max_delay] and gain g_j [s]
    of least squares; with ``fit`` (the dict it returned) the same law on another log. Returns (e_pred, fit)."""
    qd = CubicSpline(t, q_ref, axis=0)(t, 1)
    if fit is None:
        gains, delays = [], []
        for j in range(q_ref.shape[1]):
            best = None
            for d in range(max_delay + 1):
                x = _shift(qd[:, j], d)
                g = float(x @ e[:, j] / max(x @ x, 1e-300))
                cost = float(np.sum((e[:, j] - g * x) ** 2))
                if best is None or cost < best[0]:
                    best = (cost, g, d)
            gains.append(best[1])
            delays.append(best[2])
        fit = {"gain_s": gains, "delay_samples": delays}
    e_pred = np.stack([fit["gain_s"][j] * _shift(qd[:, j], int(fit["delay_samples"][j])) for j in range(q_ref.shape[1])], 1)
    return e_pred, dict(fit)


def position_gain_lag(t: np.ndarray, q_ref: np.ndarray, kp: Sequence[float]) -> np.ndarray:
    """Baseline: the plain P position loop's lag e = qd_ref / K_pos [rad] (no feed-forward, a stiff velocity loop)."""
    qd = CubicSpline(t, q_ref, axis=0)(t, 1)
    return qd / np.asarray(kp, float)


def fit_cabinet(robot: Robot, t: np.ndarray, q_ref: np.ndarray, e: np.ndarray, *, delays: Sequence[int] = CABINET_DELAYS,
                gains: Sequence[float] = CABINET_GAINS, base: Mapping | None = None, progress=None) -> dict:
    """Fit a KUKA-like cabinet on one log's following error e (N, 6) [rad]: the model-based torque
    feed-forward on (``torque_feedforward`` "model"), the set-point delay (common, from ``delays``),
    then per joint the feed-forward gain k_tff (grid ``gains``, refined by a parabola; the joints'
    loops barely couple, so each joint takes the gain of least rms(e_pred - e) of the runs with a
    common gain), checked by one run. Returns the controller overrides and the costs."""
    base = {"torque_feedforward": "model", "acceleration_feedforward": "off", **dict(base or {})}
    if len(gains) < 3 or len(delays) < 1:
        raise Rx90Error("the cabinet fit needs at least one delay and three gains", field="gains")
    cost_delay = []
    for d in delays:
        p = predict_trajectory(robot, t, q_ref, controller={**base, "setpoint_delay": int(d)})
        cost_delay.append(float(np.sum((_rms(p.e - e) / _rms(e)) ** 2)))
        if progress:
            progress(f"delay {d}: cost {cost_delay[-1]:.3f}")
    delay = int(delays[int(np.argmin(cost_delay))])
    grid = np.asarray(gains, float)
    ratios = np.empty((grid.size, q_ref.shape[1]))
    for i, g in enumerate(grid):
        p = predict_trajectory(robot, t, q_ref, controller={**base, "setpoint_delay": delay, "k_tff": float(g)})
        ratios[i] = _rms(p.e - e) / _rms(e)
    k_tff = []
    for j in range(q_ref.shape[1]):
        i = int(np.argmin(ratios[:, j]))
        if 0 < i < grid.size - 1:
            x, c = grid[i - 1 : i + 2], ratios[i - 1 : i + 2, j]
            a = np.polyfit(x, c, 2)
            k_tff.append(float(np.clip(-a[1] / (2 * a[0]), x[0], x[2])) if a[0] > 0 else float(grid[i]))
        else:
            k_tff.append(float(grid[i]))
    fitted = {**base, "setpoint_delay": delay, "k_tff": k_tff}
    check = predict_trajectory(robot, t, q_ref, controller=fitted)
    ratio = _rms(check.e - e) / _rms(e)
    best_common = ratios[int(np.argmin(np.sum(ratios**2, axis=1)))]
    if np.sum(ratio**2) > np.sum(best_common**2):
        fitted["k_tff"] = [float(grid[int(np.argmin(np.sum(ratios**2, axis=1)))])] * q_ref.shape[1]
        ratio = best_common
    return {"controller": fitted, "delay_costs": dict(zip([str(int(d)) for d in delays], cost_delay)),
            "gain_grid": grid.tolist(), "gain_ratios": ratios.tolist(), "following_error_ratio": ratio.tolist()}
