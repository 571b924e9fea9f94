"""Stage ``rx90 fit-kinematics --data poses.parquet``: the robot's calibrated geometry from laser-tracker poses.

Reads a tracker-pose measurement (measurement/1, experiment ``poses``: ``rx90 measure poses`` or a
real cell's log with ``q1..6`` resolver angles and ``tracker_x/y/z``, metadata ``nests`` optional),
builds the model (the config's priors or an identified params/1, its elastic joints from
``--flexibility`` or the config's ``--flexible``), takes the link angles the model believes at
each held pose (the resolvers' motor angles through the gear, less the static deflection of the
elastic joints under gravity, the spring and the payload: :meth:`rx90.model.arm.robot.Robot.static_deflection`),
so the fitted geometry does not absorb the sag, and calibrates the modified-DH table, the focal point
and the tracker's placement (:func:`rx90.model.arm.calibration.calibrate`). The last ``holdout``
poses (drawn in random order by the measure stage) are not used in the fit; they measure the
prediction error on poses the fit has not seen, through the fitted tracker placement.

Writes ``kinematics.json`` (kinematics/1: ``geometry`` the calibrated table and focal point;
``parameters`` per parameter nominal, estimate, delta, std, identifiable; ``dropped`` the SVD's
unidentifiable combinations with their relative singular values; ``summary`` rms and max position
residual before (data-sheet geometry, tracker placed at its best) and after, on the fit and held-out
poses) and ``kinematics_residuals.png`` (residual per pose before/after). ``rx90 compensate
--kinematics``, ``rx90 simulate --kinematics`` build the model with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, load_table, save_json
from rx90.errors import Rx90Error
from rx90.model.arm import calibration as cal
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.models import load_flexibility, robot_from_params
from rx90.schemas import KINEMATICS, MEASUREMENT

Q_COLUMNS = tuple(f"q{j}" for j in range(1, 7))
TRACKER_COLUMNS = ("tracker_x", "tracker_y", "tracker_z")


@dataclass
class FitKinematicsResult:
    summary: dict
    path: Path
    figures: list[Path] = field(default_factory=list)
    skipped: bool = False


def _stats(residual: np.ndarray) -> dict:
    norm = np.linalg.norm(residual, axis=1) if residual.size else np.zeros(0)
    if norm.size == 0:
        return {"rms_mm": None, "max_mm": None, "n": 0}
    return {"rms_mm": float(np.sqrt(np.mean(norm**2)) * 1e3), "max_mm": float(norm.max() * 1e3), "n": int(norm.size)}


def run_fit_kinematics(*, data: Path, robot_path: Path, out: Path, params: Path | None = None,
                       flexibility: Path | None = None, flexible: bool = False, holdout: int = 8,
                       use_nests: bool = True, force: bool = False, command: str = "rx90 fit-kinematics",
                       progress: Callable[[str], None] | None = None) -> FitKinematicsResult:
    """Calibrate the robot's kinematics on a tracker-pose measurement and write kinematics/1 to ``out``."""
    data, robot_path, out = Path(data), Path(robot_path), Path(out)
    inputs = [data] + [p for p in (params, flexibility) if p is not None]
    arguments = {"holdout": int(holdout), "flexible": bool(flexible or flexibility is not None), "nests": bool(use_nests)}
    path = out / "kinematics.json"
    if not force and path.exists() and is_up_to_date(path, inputs, [robot_path], arguments):
        stored = load_json(path, KINEMATICS.id)
        return FitKinematicsResult(stored["summary"], path, [Path(p) for p in stored["summary"].get("figures", [])], skipped=True)
    df, prov = load_table(data, MEASUREMENT.id, required_columns=(*Q_COLUMNS, *TRACKER_COLUMNS),
                          numeric_columns=(*Q_COLUMNS, *TRACKER_COLUMNS))
    resolver = df[list(Q_COLUMNS)].to_numpy(float)
    measured = df[list(TRACKER_COLUMNS)].to_numpy(float)
    n = resolver.shape[0]
    if holdout < 0 or n - holdout < 12:
        raise Rx90Error(f"{n} poses with {holdout} held out leave {n - holdout} for the fit; the geometry needs at least 12 "
                        "(30 parameters, three coordinates a pose)", file=data, field="--holdout")
    robot = robot_from_params(robot_path, params)
    stiffness, model = None, "config priors" if params is None else f"identified model {params}"
    if flexibility is not None:
        stiffness, _, _ = load_flexibility(flexibility)
        model += f", elastic joints {[int(j) + 1 for j in np.flatnonzero(stiffness > 0)]} ({flexibility})"
    elif flexible:
        stiffness, _ = robot.flexibility()
        model += f", elastic joints {[int(j) + 1 for j in np.flatnonzero(stiffness > 0)]} (config)"
    if stiffness is not None and np.any(stiffness > 0):
        q = robot.static_deflection(resolver, stiffness)
        link_angles = "resolver angles less the static deflection of the elastic joints under gravity, spring and payload"
    else:
        q = resolver.copy()
        link_angles = "resolver angles (rigid joints)"
    sag = np.abs(q - resolver).max(axis=0)
    nests = (prov.extra or {}).get("nests") if use_nests else None
    nests_world = nests_measured = None
    if nests:
        nests_world = np.asarray(nests["world_m"], float).reshape(-1, 3)
        nests_measured = np.asarray(nests["tracker_m"], float).reshape(-1, 3)
    nominal = cal.Geometry.from_chain(robot.chain)
    sigma = cal.tracker_noise_std(np.linalg.norm(measured, axis=1))
    fit, held = slice(0, n - holdout), slice(n - holdout, n)
    result = cal.calibrate(q[fit], measured[fit], nominal, sigma=sigma[fit], nests_world=nests_world,
                           nests_measured=nests_measured,
                           nest_sigma=None if nests_world is None else
                           cal.tracker_noise_std(np.linalg.norm(nests_measured, axis=1)))
    held_before = measured[held] - cal.tracker_readings(cal.focal_points(nominal, q[held]), result.T_tracker_world_before)
    held_after = measured[held] - cal.tracker_readings(cal.focal_points(result.geometry, q[held]), result.T_tracker_world)
    parameters = []
    nominal_vector = np.concatenate([nominal.alpha, nominal.a, nominal.theta_offset, nominal.d, nominal.p_tool])
    for i, name in enumerate(cal.PARAMETER_NAMES[: cal.N_GEOMETRY]):
        parameters.append({"name": name, "unit": "rad" if cal.ANGLE[i] else "m", "nominal": float(nominal_vector[i]),
                           "estimate": float(nominal_vector[i] + result.delta[i]), "delta": float(result.delta[i]),
                           "std": float(result.std[i]), "identifiable": bool(result.identifiable[i])})
    summary = {
        "robot": robot.name, "data": str(data), "model": model, "link_angles": link_angles,
        "max_static_deflection_mrad": (sag * 1e3).tolist(),
        "poses_fit": int(n - holdout), "poses_held_out": int(holdout),
        "nests": 0 if nests_world is None else int(nests_world.shape[0]),
        "rank": result.rank, "parameters": cal.N_PARAMETERS, "rcond": cal.RCOND,
        "unidentifiable": [p["name"] for p in parameters if not p["identifiable"]],
        "fit_before": _stats(result.residual_before), "fit_after": _stats(result.residual_after),
        "held_out_before": _stats(held_before), "held_out_after": _stats(held_after),
        "nest_residual_after_mm": _stats(result.nest_residual_after) if nests_world is not None else None,
        # the calibration's own error (its covariance, first order), apart from the tracker's noise that
        # dominates the held-out residual: absolute, and located at the fit poses' mean (as a seam's start)
        "focal_point_std_mm": None if not holdout else {
            "held_out_rms": float(np.sqrt(np.mean(cal.focal_point_std(result, q[held]) ** 2))) * 1e3,
            "held_out_located_rms": float(np.sqrt(np.mean(cal.focal_point_std(result, q[held], q[fit].mean(axis=0)) ** 2))) * 1e3,
            "meaning": "1-std 3-D error of the calibrated focal point from the geometry's covariance at the held-out poses; "
                       "located: of its displacement from the fit poses' mean pose (a seam's start located); "
                       "falls as 1/sqrt(poses) (more poses: rx90 measure poses --poses)"},
        "sigma_unit_weight": result.sigma, "iterations": result.iterations,
        "tracker_noise": "std = (15 um + 6 um/m x distance) / 2 per coordinate (AT960-class MPE as 2 sigma)",
    }
    out.mkdir(parents=True, exist_ok=True)
    figure = _figure(out / "kinematics_residuals.png", result, held_before, held_after, summary)
    summary["figures"] = [str(figure)]
    document = {
        "geometry": cal.geometry_document(result.geometry),
        "parameters": parameters,
        "dropped": result.dropped,
        "singular_values": result.singular_values.tolist(),
        "tracker": {"T_tracker_world": result.T_tracker_world.tolist(),
                    "std_rotation_rad": result.std[27:30].tolist(), "std_translation_m": result.std[30:33].tolist()},
        "link_angles": link_angles,
        "summary": summary,
    }
    save_json(path, document, Provenance.new(KINEMATICS.id, command, arguments, inputs=inputs, configs=[robot_path],
                                             extra={"robot": robot.name}))
    return FitKinematicsResult(summary, path, [figure])


def _figure(path: Path, result: cal.Calibration, held_before: np.ndarray, held_after: np.ndarray, summary: dict) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(1, 1, figsize=(10, 4.5))
    nf = result.residual_before.shape[0]
    index_fit = np.arange(nf)
    index_held = nf + np.arange(held_before.shape[0])
    ax.semilogy(index_fit, np.linalg.norm(result.residual_before, axis=1) * 1e3, "o", color="tab:red", ms=4,
                label=f"data sheet, fit poses (rms {summary['fit_before']['rms_mm']:.3f} mm)")
    ax.semilogy(index_fit, np.linalg.norm(result.residual_after, axis=1) * 1e3, "o", color="tab:blue", ms=4,
                label=f"calibrated, fit poses (rms {summary['fit_after']['rms_mm']:.4f} mm)")
    if held_before.size:
        ax.semilogy(index_held, np.linalg.norm(held_before, axis=1) * 1e3, "s", mfc="none", color="tab:red", ms=5,
                    label=f"data sheet, held out (rms {summary['held_out_before']['rms_mm']:.3f} mm)")
        ax.semilogy(index_held, np.linalg.norm(held_after, axis=1) * 1e3, "s", mfc="none", color="tab:blue", ms=5,
                    label=f"calibrated, held out (rms {summary['held_out_after']['rms_mm']:.4f} mm)")
        ax.axvline(nf - 0.5, color="k", lw=0.8, ls=":")
        own = summary["focal_point_std_mm"]
        ax.axhline(own["held_out_rms"], color="tab:green", lw=1.0, ls="--",
                   label=f"calibration's own error, 1 std (covariance; located {own['held_out_located_rms']:.4f} mm)")
    ax.set_xlabel("pose")
    ax.set_ylabel("|tracker - model| [mm]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"Kinematic calibration: focal-point position residual per pose (rank {result.rank} of {cal.N_PARAMETERS})")
    return finish_figure(path, fig)
