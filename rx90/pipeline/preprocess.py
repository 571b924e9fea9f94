"""Stage ``rx90 preprocess --seam S.yaml``: linearise along the nominal trajectory (thesis 5.3, 5.4.2).

Seam file -> 250 Hz Cartesian reference -> the same checked joint reference as ``rx90 simulate``
(:func:`rx90.model.seam.run.joint_path`) -> nominal inverse dynamics (5.4) and linearisations
(5.5)-(5.13) at ``--points`` instants (:func:`rx90.model.ltv.perturbation.linearise_trajectory`) and the per-parameter tensors -> one ``ltv/2``
HDF5 file. ``rx90 simulate --method ltv`` then runs the closed loop with the LTV arm
(:func:`simulate_ltv`); ``--check`` runs the nonlinear model on the same reference beside it and
reports the differences.

``ltv/2`` layout (HDF5; n linearisation points, N set-points; SI units)
----------------------------------------------------------------------

====================================  ===============  ====================================================
dataset                               shape            content
====================================  ===============  ====================================================
``grid/t``                            (n,)             linearisation instants t_i [s], set-point knots
``nominal/q0``, ``qd0``, ``qdd0``     (n, 6)           nominal motion at t_i [rad, rad/s, rad/s²]
``nominal/qddd0``                     (n, 2, 6)        nominal jerk [rad/s³]: [:, 0] from the left of t_i,
                                                       [:, 1] from the right (the spline is C²)
``nominal/T0``                        (n, 6)           nominal net joint torque T0^(N) (5.4) [N·m]
``nominal/T0_rate``                   (n, 2, 6)        dT0/dt = K q̇0 + C q̈0 + M q⃛0 [N·m/s], left, right
``nominal/T_world_tcp``               (n, 4, 4)        nominal tip pose x0^(E) [m]
``nominal/tip_twist``                 (n, 6)           dx0/dt = DF q̇0 [m/s, rad/s]
``matrices/M0``                       (n, 6, 6)        reduced mass matrix M^N(q0) [kg·m²] (5.5)
``matrices/C0``                       (n, 6, 6)        velocity sensitivity dT/dq̇ [N·m·s/rad]
``matrices/K0``                       (n, 6, 6)        stiffness K0 + N0 + G0 = dT/dq [N·m/rad]
``matrices/rotor_inertia``            (6, 6)           T^T J^(m) T, the rotor part of M0 [kg·m²]
``output/DF``                         (n, 6, 6)        tip Jacobian (linear, angular; world axes) [m/rad]
``output/D2F``                        (n, 6, 6, 6)     D2F[:, i, j] = d DF[:, j] / dq_i [m/rad²]
``state_space/A``                     (n, 12, 12)      A_ss (5.9) [1/s², 1/s]
``state_space/B``                     (n, 12, 6)       B_ss (5.10) [1/(kg·m²)]
``state_space/C``                     (n, 6, 12)       C_ss = [DF 0] (5.12)
``state_space/G``                     (n, 6, 12, 12)   G_ss = [[D2F, 0], [0, 0]] (5.13)
``reference/t_ref``                   (N,)             the nominal trajectory's set-point times [s]
``reference/q_ref``, ``qd_ref``       (N, 6)           its joint set-points [rad] and velocities [rad/s]
``tensors/M0``, ``C0``, ``K0``        (n, 6, 6, P)     d(M0, C0, K0)/dp_k: per-parameter tensors (P = the
                                                       link, motor and spring parameters, DESIGN order)
``tensors/T0``                        (n, 6, P)        dT0^(N)/dp_k [N·m per parameter unit]
``tensors/rotor_inertia``             (6, 6, P)        d(T^T J^(m) T)/dp_k
``tensors/parameter_names``           (P,)             the parameters of the last axis
====================================  ===============  ====================================================

The matrices are linear in p along the fixed nominal (as the regressor, thesis 4.29): another
parameter set (an identified or perturbed model) is a contraction ``tensors @ p``, not a new
preprocessing (:meth:`rx90.model.ltv.perturbation.LTVModel.with_parameters`); :func:`load_ltv` contracts
automatically when the robot's parameters differ but its kinematics (``kinematics_sha256``) match.
ltv/1 files (without tensors) are refused: preprocess again.

State x_ss = (dq, dq̇), input u_ss = dT^(N) = T^(N) - T0^(N), output y_ss = dx^(E) = C_ss x_ss +
1/2 (G_ss x_ss) x_ss. The simulation interpolates M0, C0, K0 (and DF, D²F) linearly and T0,
x0^(E) by cubic Hermite polynomials on their one-sided rates (thesis 5.3).

Root attributes: the provenance (``rx90.schema`` = ``ltv/2``, command, arguments, SHA-256 of the
seam and params files and of the robot config, time) and in ``rx90.extra``: ``nominal_sha256``
(SHA-256 of t_ref, q_ref, qd_ref as float64, :func:`rx90.model.ltv.perturbation.nominal_hash`),
``model_sha256`` (kinematics, inertias, rotors, spring: :func:`rx90.model.ltv.perturbation.model_hash`),
``kinematics_sha256`` (:func:`rx90.model.ltv.perturbation.kinematics_hash`, what the tensors depend on),
``robot``, ``seam``, ``speed_mm_s``, ``radius_mm``, ``points``. A file whose nominal or model hash
differs from the run's, or whose stored reference does not hash to its recorded
``nominal_sha256``, is refused (:func:`load_ltv`).

Public API: ``run_preprocess(*, seam_path_file, robot_path, out, params=None, points=300,
speed_mm_s=None, radius_mm=None, force=False, command=...) -> PreprocessResult``;
``load_ltv(path, expected_nominal_hash, *, robot=None) -> LTVModel``; ``save_ltv``;
``simulate_ltv(robot, seam, sp, q_ref, qd_ref, ltv_file=None, check=False, seed=0, points=300)
-> LTVSimulationResult``; ``compare_with_nonlinear``; ``ltv_file_name``. The path error is
:func:`rx90.model.seam.run.seam_path_error`, the same for both arm models.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, read_provenance
from rx90.config import SeamConfig, load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam import run as seam_run
from rx90.model.ltv.perturbation import DEFAULT_POINTS, LTVModel, LTVSimulationResult, linearise_trajectory
from rx90.model.arm.robot import Robot
from rx90.model.seam.geometry import SeamPath, seam_path
from rx90.model.seam.run import check_rows, compare_with_nonlinear, joint_path, seam_path_error  # noqa: F401  (API)
from rx90.pipeline.models import load_ltv, robot_from_params, save_ltv
from rx90.schemas import LTV



@dataclass
class PreprocessResult:
    """The ltv/2 file written (or found up to date), its summary and, when computed, the model."""

    path: Path
    summary: dict
    model: LTVModel | None = None
    skipped: bool = False


def ltv_file_name(seam_name: str, speed: float | None = None, radius: float | None = None) -> str:
    """``<seam>.ltv.h5``, or with ``_v<mm/s>`` / ``_r<mm>`` for a non-default speed [m/s] / radius [m]."""
    tag = seam_name
    if speed is not None:
        tag += f"_v{speed * 1e3:g}"
    if radius is not None:
        tag += f"_r{radius * 1e3:g}"
    return f"{tag}.ltv.h5"


def _nominal(robot: Robot, seam: SeamConfig, speed: float | None, radius: float | None):

    sp = seam_path(seam, speed=speed, radius=radius)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    return sp, q_ref, qd_ref


def run_preprocess(
    *,
    seam_path_file: Path,
    robot_path: Path,
    out: Path,
    params: Path | None = None,
    points: int = DEFAULT_POINTS,
    speed_mm_s: float | None = None,
    radius_mm: float | None = None,
    force: bool = False,
    command: str = "rx90 preprocess",
) -> PreprocessResult:
    """Linearise the closed-loop reference of a seam at ``points`` instants and write ltv/2 (thesis 5.3).

    Make-style: skipped when ``out/<seam>.ltv.h5`` is recorded against the same seam, params and
    robot files (SHA-256) and arguments, unless ``force``.
    """
    seam_path_file, robot_path, out = Path(seam_path_file), Path(robot_path), Path(out)
    seam = load_seam_config(seam_path_file)
    if int(points) != points or points < 4:
        raise Rx90Error(f"--points must be an integer >= 4, got {points!r}", field="--points")
    if radius_mm is not None and seam.type == "line":
        raise Rx90Error("a line seam has no corner radius", file=seam_path_file, field="--radius")
    speed = None if speed_mm_s is None else float(speed_mm_s) * 1e-3
    radius = None if radius_mm is None else float(radius_mm) * 1e-3
    inputs = [seam_path_file] + ([Path(params)] if params is not None else [])
    arguments = {"points": int(points), "speed_mm_s": speed_mm_s, "radius_mm": radius_mm}
    path = out / ltv_file_name(seam.name, speed, radius)
    if not force and path.exists() and is_up_to_date(path, inputs, [robot_path], arguments):
        return PreprocessResult(path, dict(read_provenance(path).extra.get("summary", {})), skipped=True)
    robot = robot_from_params(robot_path, params)
    sp, q_ref, qd_ref = _nominal(robot, seam, speed, radius)
    start = time.perf_counter()
    model = linearise_trajectory(robot, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, n_points=int(points), tensors=True)
    elapsed = time.perf_counter() - start
    spacing = np.diff(model.t)
    summary = {
        "seam": seam.name,
        "robot": robot.name,
        "speed_mm_s": sp.speed * 1e3,
        "radius_mm": None if sp.radius is None else float(sp.radius) * 1e3,
        "points": model.n_points,
        "duration_s": float(sp.path.t[-1] - sp.path.t[0]),
        "spacing_min_s": float(spacing.min()),
        "spacing_max_s": float(spacing.max()),
        "preprocess_s": elapsed,
        "file": str(path),
    }
    extra = {"robot": robot.name, "seam": seam.name, "nominal_sha256": model.nominal_sha256,
             "model_sha256": model.model_sha256, "speed_mm_s": summary["speed_mm_s"],
             "radius_mm": summary["radius_mm"], "points": model.n_points, "summary": summary}
    provenance = Provenance.new(LTV.id, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    out.mkdir(parents=True, exist_ok=True)
    save_ltv(path, model, provenance)
    seam_run.remember_ltv_model(model)
    return PreprocessResult(path, summary, model)


def simulate_ltv(robot: Robot, seam: SeamConfig, sp: SeamPath, q_ref: np.ndarray, qd_ref: np.ndarray,
                 ltv_file: str | Path | None = None, **options) -> LTVSimulationResult:
    """:func:`rx90.model.seam.run.simulate_ltv` with the linearisation read from an ltv/2 file
    (:func:`rx90.pipeline.models.load_ltv`: refused when missing, stale or corrupt), or computed."""
    return seam_run.simulate_ltv(robot, seam, sp, q_ref, qd_ref, ltv_loader=ltv_file_loader(ltv_file, robot), **options)


def ltv_file_loader(ltv_file: str | Path | None, robot: Robot):
    """The ``ltv_loader`` of :func:`rx90.model.seam.run.run_one` for an ltv/2 file (None: linearise)."""
    if ltv_file is None:
        return None
    return lambda expected_nominal_hash: load_ltv(ltv_file, expected_nominal_hash, robot=robot)
