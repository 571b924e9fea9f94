"""Stage ``rx90 simulate --trajectory LOG``: the closed loop on a logged joint reference, its following
error q_r - q and motor torques beside the log's (``rx90.model.closed_loop.trajectory``), and the two
kinematic baselines of the following error; ``--fit-cabinet-on LOG_A`` fits the KUKA-like cabinet
(set-point delay, torque feed-forward gains) on one log and predicts the others from their references.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, save_json, save_table
from rx90.errors import Rx90Error
from rx90.model.closed_loop import trajectory as tr
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import check_finite, load_measurement
from rx90.pipeline.models import load_cabinet, robot_from_params
from rx90.schemas import SIMULATION, TRACKING

QR = [f"qr{j}" for j in range(1, 7)]
E = [f"e{j}" for j in range(1, 7)]
TAU = [f"tau{j}" for j in range(1, 7)]


@dataclass
class TrajectoryResult:
    path: Path
    summary_path: Path
    figures: list[Path]
    summary: dict = field(default_factory=dict)


def _log(path: Path, robot, duration_s: float | None):
    """t, q_ref, e (the log's e1..6, else qr - q), tau (or None) of a measurement/1 with qr1..6."""
    m = load_measurement(path, robot)
    missing = [c for c in QR if not m.has([c])]
    if missing:
        raise Rx90Error(f"a logged joint reference needs qr1..qr6; missing {missing}", file=path, field=missing[0])
    keep = np.ones(m.t.size, bool) if duration_s is None else m.t <= m.t[0] + duration_s
    t, q_ref = m.t[keep], m.read(QR)[keep]
    e = m.read(E)[keep] if m.has(E) else q_ref - m.q[keep]
    tau = m.read(TAU)[keep] if m.has(TAU) else None
    check_finite(path, {"qr": q_ref, "e": e})
    if t.size < 10:
        raise Rx90Error(f"{t.size} samples; need at least 10", file=path, field="t")
    period = 1.0 / robot.controller_settings().setpoint_rate_hz
    if not np.allclose(np.diff(t), period, rtol=1e-3, atol=1e-9):
        raise Rx90Error(f"the reference must be logged at the set-point rate, every {period * 1e3:g} ms; this log's samples "
                        f"are {np.median(np.diff(t)) * 1e3:g} ms apart", file=path, field="t")
    return t, q_ref, e, tau


def _baselines(t, q_ref, e, robot, lag_fit=None) -> tuple[dict, dict]:
    e_lag, fit = tr.kinematic_lag(t, q_ref, e, fit=lag_fit)
    e_kp = tr.position_gain_lag(t, q_ref, robot.controller_settings().kp)
    return ({"kinematic_lag": tr.compare(e_lag, e)["following_error_ratio"],
             "position_gain_lag": tr.compare(e_kp, e)["following_error_ratio"]}, fit)


def run_simulate_trajectory(*, trajectory: Path, robot_path: Path, out: Path, params: Path | None = None,
                            controller: dict | None = None, duration_s: float | None = None,
                            lag_fit: dict | None = None, cabinet: Path | None = None) -> TrajectoryResult:
    """Predict a log's following error and motor torques from its reference alone; write them beside
    the measured (``<log>_closed_loop.parquet``), a summary JSON (``following_error_ratio`` per joint)
    and a figure. ``cabinet``: a fitted cabinet's ``cabinet.json`` (its controller settings, under
    ``controller``'s)."""
    robot = robot_from_params(robot_path, params)
    t, q_ref, e, tau = _log(Path(trajectory), robot, duration_s)
    if cabinet is not None:
        controller = {**load_cabinet(cabinet), **dict(controller or {})}
    prediction = tr.predict_trajectory(robot, t, q_ref, controller=controller)
    summary = {"log": str(trajectory), "params": None if params is None else str(params),
               "controller": prediction.controller,
               **tr.compare(prediction.e, e, prediction.tau, tau)}
    baselines, fit = _baselines(t, q_ref, e, robot, lag_fit)
    summary["baselines"] = {**baselines, "kinematic_lag_fit": fit, "kinematic_lag_fitted_on": "this log" if lag_fit is None
                            else "another log"}
    columns = {"t": t}
    for j in range(6):
        columns[f"e_measured{j + 1}"] = e[:, j]
        columns[f"e_predicted{j + 1}"] = prediction.e[:, j]
    for j in range(6):
        if tau is not None:
            columns[f"tau_measured{j + 1}"] = tau[:, j]
        columns[f"tau_predicted{j + 1}"] = prediction.tau[:, j]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(trajectory).stem
    inputs = [Path(trajectory)] + [Path(p) for p in (params, cabinet) if p is not None]
    arguments = {"trajectory": str(trajectory), "params": None if params is None else str(params),
                 "controller": controller or {}, "duration_s": duration_s}
    prov = Provenance.new(SIMULATION.id, "simulate", arguments, inputs=inputs, configs=[robot_path],
                          extra={"seam": "", "robot": robot.name, "speed": "", "model": "params" if params else "priors"})
    path = save_table(out / f"{stem}_closed_loop.parquet", pd.DataFrame(columns), prov)
    figure = _figure(out / f"{stem}_closed_loop.png", t, e, prediction.e, tau, prediction.tau, summary)
    summary_path = save_json(out / f"{stem}_closed_loop.json", summary)
    return TrajectoryResult(path=path, summary_path=summary_path, figures=[figure], summary=summary)


def run_fit_cabinet(*, fit_on: Path, predict: Sequence[Path], robot_path: Path, out: Path, params: Path | None = None,
                    duration_s: float | None = None, progress=None) -> dict:
    """Fit the KUKA-like cabinet (``rx90.model.closed_loop.trajectory.fit_cabinet``) on ``fit_on``'s following
    error, then predict each of ``predict`` from its reference alone (``run_simulate_trajectory`` with the
    fitted controller and the kinematic lag fitted on ``fit_on``); writes ``cabinet.json``."""
    robot = robot_from_params(robot_path, params)
    t, q_ref, e, _ = _log(Path(fit_on), robot, duration_s)
    fit = tr.fit_cabinet(robot, t, q_ref, e, progress=progress)
    _, lag_fit = tr.kinematic_lag(t, q_ref, e)
    out = Path(out)
    fitted = run_simulate_trajectory(trajectory=fit_on, robot_path=robot_path, out=out / "fitted", params=params,
                                     controller=fit["controller"], duration_s=duration_s)
    predicted = [run_simulate_trajectory(trajectory=p, robot_path=robot_path, out=out / "predicted", params=params,
                                         controller=fit["controller"], duration_s=duration_s, lag_fit=lag_fit).summary
                 for p in predict]
    summary = {"fitted_on": str(fit_on), "controller": fit["controller"], "fit": fit, "fitted": fitted.summary,
               "predicted": predicted, "kinematic_lag_fit": lag_fit}
    prov = Provenance.new(TRACKING.id, "fit-tracking", {"fit_on": str(fit_on), "predict": [str(p) for p in predict]},
                          inputs=[Path(fit_on), *map(Path, predict)], configs=[robot_path], extra={"robot": robot.name})
    summary["following_error_ratio"] = {Path(p).stem: s["following_error_ratio"] for p, s in zip(predict, predicted)}
    summary["cabinet"] = str(save_json(out / "cabinet.json", {**summary, "models": [], "factors": {},
                                                          "stiffness_Nm_per_rad": [], "controller": fit["controller"]},
                                   prov))
    return summary


def _figure(path: Path, t, e, e_pred, tau, tau_pred, summary) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(6, 2, figsize=(12, 14), sharex=True)
    for j in range(6):
        ax = axes[j, 0]
        ax.plot(t, np.degrees(e[:, j]), "k", lw=0.8, label="measured")
        ax.plot(t, np.degrees(e_pred[:, j]), "C1", lw=0.8, label="predicted")
        ax.set_ylabel(f"e{j + 1} [deg]")
        ax.set_title(f"joint {j + 1}: following-error ratio {summary['following_error_ratio'][j]:.2f}", fontsize=8)
        ax = axes[j, 1]
        if tau is not None:
            ax.plot(t, tau[:, j], "k", lw=0.8, label="measured")
        ax.plot(t, tau_pred[:, j], "C1", lw=0.8, label="predicted")
        ax.set_ylabel(f"tau{j + 1} [N m]")
        if "torque_ratio" in summary:
            ax.set_title(f"torque ratio {summary['torque_ratio'][j]:.2f}", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle("closed loop on the logged reference: following error q_r - q and motor torque (joint side)")
    return finish_figure(path, fig)
