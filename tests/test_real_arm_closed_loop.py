"""The closed loop against the KUKA KR 300's logs: fit the cabinet on run A, predict run B (a short window)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.closed_loop import simulate
from rx90.model.closed_loop import trajectory as tr
from rx90.pipeline.models import robot_from_params

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs/robots/kr300.yaml"
DATA = ROOT / "data/kuka_kr300"
WINDOW_S = 2.0


def _import(tmp: Path, run: str, references: bool = True) -> Path:
    from rx90.pipeline.import_log import run_import  # noqa: F401  (the stage the CLI calls)
    from typer.testing import CliRunner
    from rx90.cli import app

    mat = DATA / f"run_{run}.mat"
    args = ["import", "--robot", str(ROBOT), "--time", f"{mat}:rec.time_cont", "--positions", f"{mat}:rec.act_pos_mot_deg",
            "--position-unit", "deg", "--joint-offset", "0,-90,90,0,0,0", "--torques", f"{mat}:rec.act_torque_abs_nm",
            "--torque-side", "motor", "--out", str(tmp / run)]
    if references:
        args += ["--references", f"{mat}:rec.ref_pos_deg", "--position-errors", f"{mat}:rec.error_pos_deg"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return tmp / run / f"run_{run}.parquet"


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kr300")
    return {run: _import(tmp, run) for run in "AB"}


def test_torque_feedforward_of_the_model_itself_leaves_no_following_error():
    """Identity: a plant equal to the model under its own torque feed-forward follows the reference to
    within the residual of the discrete loop; without it the error is the loop's (far larger)."""
    robot = robot_from_params(ROBOT, None)
    t = np.arange(0, 1.0, 0.004)
    q_ref = np.radians([0, -90, 90, 0, 0, 0]) + 0.2 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(6)
    with_ff = tr.predict_trajectory(robot, t, q_ref, controller={"torque_feedforward": "model",
                                                                 "acceleration_feedforward": "off"})
    without = tr.predict_trajectory(robot, t, q_ref, controller={"acceleration_feedforward": "off"})
    assert np.all(np.sqrt(np.mean(with_ff.e**2, 0)) < 0.1 * np.sqrt(np.mean(without.e**2, 0)))
    # the feed-forward current is in the motor current: the torque is the model's along the reference
    tau_model = robot.inverse_dynamics(q_ref, np.gradient(q_ref, t, axis=0), np.gradient(np.gradient(q_ref, t, axis=0), t, axis=0))
    inner = slice(25, -25)
    rel = np.sqrt(np.mean((with_ff.tau[inner] - tau_model[inner]) ** 2, 0)) / np.sqrt(np.mean(tau_model[inner] ** 2, 0))
    assert np.all(rel < 0.05)


def test_setpoint_delay_lags_the_motion_by_its_periods():
    """A delay of d set-point periods shifts the whole closed-loop response by exactly d periods when
    the reference starts at rest (zero velocity and acceleration): the held first set-point is then
    the undelayed run's own steady start. (A reference that starts moving does not shift exactly: the
    arm starts at qd_ref[0] while the delayed reference is still held, a start transient that the
    position integrator carries for seconds.)"""
    robot = robot_from_params(ROBOT, None)
    t = np.arange(0, 1.0, 0.004)
    w = 2 * np.pi * 1.0
    bump = 0.025 * (1 - np.cos(w * t)) ** 2  # q, qd, qdd = 0 at t = 0 [rad]
    q_ref = np.radians([0, -90, 90, 0, 0, 0]) + bump[:, None] * np.ones(6)
    qd_ref = (0.05 * (1 - np.cos(w * t)) * w * np.sin(w * t))[:, None] * np.ones(6)
    base = {"torque_feedforward": "model", "acceleration_feedforward": "off", "following_error_limit": 10.0}
    r0 = simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, controller=base, quantisation=False)
    r2 = simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, controller={**base, "setpoint_delay": 2},
                  quantisation=False)
    q0, q2 = r0.at("q", t), r2.at("q", t)
    i0, i2 = r0.at("current", t), r2.at("current", t)
    moved = np.max(np.abs(q2[2:] - q0[2:]))
    assert moved > 1e-3  # the delay matters: 8 ms at up to 0.3 rad/s
    # exactly two set-point periods later (to the integration's 1e-7 rad: measured 7e-8)
    assert np.max(np.abs(q2[2:] - q0[:-2])) < 1e-6
    assert np.max(np.abs(i2[2:] - i0[:-2])) < 1e-5 * np.max(np.abs(i0))
    assert np.max(np.abs(q2[:2] - q_ref[0])) < 1e-12  # at rest at the first set-point before (rest feed-forward)


def test_reference_at_rest_holds_without_chatter():
    """A reference that rests, then moves: the spline tangent rings at 1e-40 rad/s on the rest, which the
    sliding law's sign turned into the full breakaway torque switching every set-point (900 N·m on
    axis 1, measured before the fade). With the feed-forward's friction faded in, the arm holds still:
    the torque at rest is the gravity-and-spring holding torque, constant, and the arm does not move."""
    robot = robot_from_params(ROBOT, None)
    t = np.arange(0, 1.0, 0.004)
    s = np.clip((t - 0.4) / 0.6, 0.0, 1.0)
    q_ref = np.radians([0, -90, 90, 0, 0, 0]) + 0.05 * (s**3 * (10 - 15 * s + 6 * s**2))[:, None] * np.ones(6)
    qd = tr.CubicSpline(t, q_ref, axis=0)(t, 1)
    assert 0 < np.max(np.abs(qd[:50])) < 1e-20  # the ringing is there
    p = tr.predict_trajectory(robot, t, q_ref, controller={"torque_feedforward": "model", "acceleration_feedforward": "off",
                                                           "k_tff": 0.9})
    rest = slice(0, 90)  # t < 0.36 s
    holding = robot.holding_torque(q_ref[0])
    assert np.all(np.ptp(p.tau[rest], axis=0) < 1e-3 * (1.0 + np.abs(holding)))
    # k_tff = 0.9 leaves 10 % of gravity to the P-P loop (no integrator): the arm rests, still, at its sag
    sag = q_ref[0] - tr.resting_pose(robot, q_ref[0], p.controller)
    assert np.max(np.abs(sag[1:3])) > 1e-3  # rad: the sag is there (5 and 7 mrad on axes 2, 3)
    assert np.max(np.abs(p.e[rest] - sag)) < 1e-6


def test_bad_controller_option_is_one_line_error():
    robot = robot_from_params(ROBOT, None)
    with pytest.raises(Rx90Error, match="torque_feedforward"):
        robot.controller_settings({"torque_feedforward": "kuka"})


def test_fit_on_run_a_predict_run_b(logs, tmp_path):
    """Fit the cabinet on run A (2 s), predict run B from its reference alone. With the config's priors the
    following-error target 0.3 is out of reach (the measured error is set by KUKA's unobserved internal
    feed-forward model and loop; the oracle, run A's own torque residual of the identified model injected
    as an extra torque under the fitted cabinet, still leaves 1.27 0.98 1.22 0.74 1.01 0.85 on run A,
    full 10 s: the logged error is not this P-P loop's response to the torque the model misses); what holds: the predicted torque is as good as the priors' inverse dynamics on the
    measured motion (within 1.5x), the following-error ratio is finite and beats the plain K_pos lag on
    the joints where that lag is far off (ratio > 2), the fit is deterministic and read back by the stage."""
    import json

    from rx90.pipeline.measurements import load_measurement
    from rx90.pipeline.simulate_trajectory import run_fit_cabinet, run_simulate_trajectory

    summary = run_fit_cabinet(fit_on=logs["A"], predict=[logs["B"]], robot_path=ROBOT, out=tmp_path, duration_s=WINDOW_S)
    b = summary["predicted"][0]
    ratio, tau_ratio = np.array(b["following_error_ratio"]), np.array(b["torque_ratio"])
    assert ratio.shape == (6,) and tau_ratio.shape == (6,) and np.all(np.isfinite(ratio))
    assert all(0.0 <= k <= max(tr.CABINET_GAINS) for k in summary["controller"]["k_tff"])
    lag = np.array(b["baselines"]["position_gain_lag"])
    assert np.all(ratio[lag > 2.0] < lag[lag > 2.0]) and np.any(lag > 2.0)
    # the inverse-dynamics residual of the priors on run B's measured motion, same window
    robot = robot_from_params(ROBOT, None)
    m = load_measurement(logs["B"], robot)
    keep = m.t <= m.t[0] + WINDOW_S
    t, q = m.t[keep], m.q[keep]
    qd = np.gradient(q, t, axis=0)
    tau_id = robot.inverse_dynamics(q, qd, np.gradient(qd, t, axis=0), friction=True)
    tau = m.read([f"tau{j}" for j in range(1, 7)])[keep]
    inner = slice(10, -10)
    residual = np.sqrt(np.mean((tau_id[inner] - tau[inner]) ** 2, 0)) / np.sqrt(np.mean(tau[inner] ** 2, 0))
    assert np.all(tau_ratio < 1.5 * residual), (tau_ratio, residual)
    # deterministic, and the written cabinet is what the stage reads back
    again = run_fit_cabinet(fit_on=logs["A"], predict=[logs["B"]], robot_path=ROBOT, out=tmp_path / "again",
                            duration_s=WINDOW_S)
    assert again["controller"] == summary["controller"] and again["predicted"][0]["following_error_ratio"] == list(ratio)
    replay = run_simulate_trajectory(trajectory=logs["B"], robot_path=ROBOT, out=tmp_path / "replay",
                                     duration_s=WINDOW_S, cabinet=Path(summary["cabinet"]))
    assert replay.summary["controller"]["k_tff"] == summary["controller"]["k_tff"]
    assert replay.summary["following_error_ratio"] == list(ratio)
    written = json.loads((tmp_path / "predicted" / "run_B_closed_loop.json").read_text())
    assert written["following_error_ratio"] == list(ratio)
    assert summary["following_error_ratio"]["run_B"] == list(ratio)
    assert (tmp_path / "predicted" / "run_B_closed_loop.png").exists()
    assert (tmp_path / "predicted" / "run_B_closed_loop.parquet").exists()


def test_a_log_without_reference_is_refused(tmp_path):
    from rx90.pipeline.simulate_trajectory import run_simulate_trajectory

    log = _import(tmp_path / "no_reference", "A", references=False)  # a real log: q, tau, but no qr1..6
    with pytest.raises(Rx90Error, match="qr1") as error:
        run_simulate_trajectory(trajectory=log, robot_path=ROBOT, out=tmp_path / "out")
    assert "\n" not in str(error.value) and str(log) in str(error.value)
    assert not (tmp_path / "out").exists()  # refused before anything is written
