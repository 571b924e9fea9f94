"""Stage ``rx90 preprocess --seam S.yaml``: linearise along the nominal trajectory (thesis 5.3, 5.4.2).

Seam file -> 250 Hz Cartesian reference -> the same checked joint reference as ``rx90 simulate``
(:func:`rx90.pipeline.simulate.joint_path`) -> nominal inverse dynamics (5.4) and linearisations
(5.5)-(5.13) at ``--points`` instants (:func:`rx90.model.ltv.linearise_trajectory`) -> one ``ltv/1``
HDF5 file. ``rx90 simulate --method ltv`` then runs the closed loop with the LTV arm
(:func:`simulate_ltv`); ``--check`` runs the nonlinear model on the same reference beside it and
reports the differences.

``ltv/1`` layout (HDF5; n linearisation points, N set-points; SI units)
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
====================================  ===============  ====================================================

State x_ss = (dq, dq̇), input u_ss = dT^(N) = T^(N) - T0^(N), output y_ss = dx^(E) = C_ss x_ss +
1/2 (G_ss x_ss) x_ss. The simulation interpolates M0, C0, K0 (and DF, D²F) linearly and T0,
x0^(E) by cubic Hermite polynomials on their one-sided rates (thesis 5.3).

Root attributes: the provenance (``rx90.schema`` = ``ltv/1``, command, arguments, SHA-256 of the
seam and params files and of the robot config, time) and in ``rx90.extra``: ``nominal_sha256``
(SHA-256 of t_ref, q_ref, qd_ref as float64, :func:`rx90.model.ltv.nominal_hash`),
``model_sha256`` (kinematics, inertias, rotors, spring: :func:`rx90.model.ltv.model_hash`),
``robot``, ``seam``, ``speed_mm_s``, ``radius_mm``, ``points``. A file whose nominal or model hash
differs from the run's, or whose stored reference does not hash to its recorded
``nominal_sha256``, is refused (:func:`load_ltv`).

Public API: ``run_preprocess(*, seam_path_file, robot_path, out, params=None, points=300,
speed_mm_s=None, radius_mm=None, force=False, command=...) -> PreprocessResult``;
``load_ltv(path, expected_nominal_hash, *, robot=None) -> LTVModel``; ``save_ltv``;
``simulate_ltv(robot, seam, sp, q_ref, qd_ref, ltv_file=None, check=False, seed=0, points=300)
-> LTVSimulationResult``; ``compare_with_nonlinear``; ``ltv_file_name``. The path error is
:func:`rx90.pipeline.simulate.seam_path_error`, the same for both arm models.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_hdf5, read_provenance, save_hdf5
from rx90.config import SeamConfig, load_seam_config
from rx90.errors import ArtefactError, Rx90Error
from rx90.model.closed_loop import SimulationResult, simulate
from rx90.model.ltv import (
    DEFAULT_POINTS,
    LTVModel,
    LTVSimulationResult,
    linearise_trajectory,
    model_hash,
    nominal_hash,
    simulate_perturbation,
)
from rx90.model.robot import Robot
from rx90.model.seam import SeamPath, seam_path
from rx90.pipeline.models import robot_from_params
from rx90.pipeline.simulate import joint_path, seam_path_error

LTV_SCHEMA = "ltv/1"
#: Datasets every ltv/1 file must have.
REQUIRED_DATASETS = ("grid/t", "nominal/q0", "nominal/qd0", "nominal/qdd0", "nominal/qddd0", "nominal/T0",
                     "nominal/T0_rate", "nominal/T_world_tcp", "nominal/tip_twist", "matrices/M0", "matrices/C0",
                     "matrices/K0", "matrices/rotor_inertia", "output/DF", "output/D2F", "reference/t_ref",
                     "reference/q_ref", "reference/qd_ref")
#: Sample rate of the comparison (as ``rx90 simulate``'s table) [Hz].
CHECK_RATE_HZ = 1000.0
_UNITS = {"grid/t": "s", "nominal/q0": "rad", "nominal/qd0": "rad/s", "nominal/qdd0": "rad/s^2",
          "nominal/qddd0": "rad/s^3", "nominal/T0": "N m", "nominal/T0_rate": "N m/s", "nominal/T_world_tcp": "m",
          "nominal/tip_twist": "m/s, rad/s", "matrices/M0": "kg m^2", "matrices/C0": "N m s/rad",
          "matrices/K0": "N m/rad", "matrices/rotor_inertia": "kg m^2", "output/DF": "m/rad",
          "output/D2F": "m/rad^2", "reference/t_ref": "s", "reference/q_ref": "rad", "reference/qd_ref": "rad/s"}
_MEMO: dict[tuple[str, str, int], LTVModel] = {}  # in-process reuse (sweeps, --check)
_MEMO_SIZE = 8


@dataclass
class PreprocessResult:
    """The ltv/1 file written (or found up to date), its summary and, when computed, the model."""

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
    """Linearise the closed-loop reference of a seam at ``points`` instants and write ltv/1 (thesis 5.3).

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
    model = linearise_trajectory(robot, t_ref=sp.path.t, q_ref=q_ref, qd_ref=qd_ref, n_points=int(points))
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
    provenance = Provenance.new(LTV_SCHEMA, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    out.mkdir(parents=True, exist_ok=True)
    save_ltv(path, model, provenance)
    _remember(model)
    return PreprocessResult(path, summary, model)


def save_ltv(path: Path, model: LTVModel, provenance: Provenance) -> Path:
    """Write an LTV model as ltv/1 (layout in the module docstring), atomically."""
    if provenance.extra.get("nominal_sha256") != model.nominal_sha256:
        provenance.extra["nominal_sha256"] = model.nominal_sha256
    provenance.extra.setdefault("model_sha256", model.model_sha256)
    attrs: dict[str, Any] = {name: {"units": unit} for name, unit in _UNITS.items()}
    attrs["state_space"] = {"x": "(dq [rad], dqd [rad/s])", "u": "dT^(N) [N m]", "y": "dx^(E) [m, rad]"}
    return save_hdf5(path, model.to_arrays(), provenance, attrs=attrs)


def load_ltv(path: str | Path, expected_nominal_hash: str, *, robot: Robot | None = None) -> LTVModel:
    """Read an ltv/1 file for a run whose nominal trajectory hashes to ``expected_nominal_hash``.

    Refused with :class:`Rx90Error` when the file is missing, unreadable or corrupt (truncated,
    another schema, missing or malformed datasets, a stored reference that does not hash to the
    recorded value), stale (linearised along another nominal trajectory: the seam, speed,
    radius, IK branch or robot geometry changed) or, given ``robot``, made for another model.
    """
    path = Path(path)
    if not path.is_file():
        raise Rx90Error("no LTV file here: run `rx90 preprocess` for this seam first", file=path)
    arrays, provenance = load_hdf5(path, LTV_SCHEMA, required=REQUIRED_DATASETS)
    recorded = provenance.extra.get("nominal_sha256")
    if not isinstance(recorded, str):
        raise ArtefactError("has no nominal_sha256 in its metadata: not an rx90 LTV file, or corrupt", file=path,
                            field="rx90.extra")
    if recorded != expected_nominal_hash:
        raise Rx90Error(f"stale: linearised along another nominal trajectory (recorded {recorded[:12]}, this run "
                        f"{expected_nominal_hash[:12]}); the seam, speed, radius or robot changed: run "
                        "`rx90 preprocess` again", file=path, field="nominal_sha256")
    model_sha = provenance.extra.get("model_sha256", "")
    try:
        model = LTVModel.from_arrays(arrays, model_sha256=str(model_sha),
                                     robot_name=str(provenance.extra.get("robot", "")))
    except Rx90Error as exc:
        raise ArtefactError(f"corrupt LTV data: {exc.message}", file=path, field=exc.field) from None
    if model.nominal_sha256 != recorded:
        raise ArtefactError("corrupt: the stored reference does not hash to the recorded nominal_sha256", file=path,
                            field="reference")
    if robot is not None and model.model_sha256 != model_hash(robot):
        raise Rx90Error("stale: linearised for another robot model (inertias, rotors, spring or kinematics "
                        "differ, e.g. other identified parameters): run `rx90 preprocess` again", file=path,
                        field="model_sha256")
    return model


def _remember(model: LTVModel) -> None:
    key = (model.nominal_sha256, model.model_sha256, model.n_points)
    _MEMO.pop(key, None)
    _MEMO[key] = model
    while len(_MEMO) > _MEMO_SIZE:
        _MEMO.pop(next(iter(_MEMO)))


def _ltv_model(robot: Robot, t_ref, q_ref, qd_ref, points: int) -> LTVModel:
    """The LTV model of this reference and robot: reused from this process if computed before."""
    key = (nominal_hash(t_ref, q_ref, qd_ref), model_hash(robot), int(points))
    model = _MEMO.get(key)
    if model is None:
        model = linearise_trajectory(robot, t_ref=t_ref, q_ref=q_ref, qd_ref=qd_ref, n_points=int(points))
        _remember(model)
    return model


def check_rows(result: SimulationResult, rate_hz: float = CHECK_RATE_HZ) -> np.ndarray:
    """Sample rows at ``rate_hz`` (the 1 kHz of ``rx90 simulate``'s table)."""
    step = max(int(round(1.0 / (rate_hz * (result.t[1] - result.t[0])))), 1)
    return np.arange(0, result.t.size, step)


def compare_with_nonlinear(robot: Robot, sp: SeamPath, ltv_result: LTVSimulationResult,
                           nonlinear: SimulationResult) -> dict:
    """Differences LTV minus nonlinear on the same run (thesis 5.4.2, figs 5.8, 5.9).

    Path error in the seam frame at 1 kHz: max and median of |difference| per axis and of its
    norm [µm]; motor torque: |difference| / T_max per joint, 95th percentile and max [%]; joint
    angles: max |difference| [rad].
    """
    n = min(ltv_result.t.size, nonlinear.t.size)
    rows = check_rows(ltv_result)
    rows = rows[rows < n]
    difference = seam_path_error(robot, sp, ltv_result, rows) - seam_path_error(robot, sp, nonlinear, rows)
    norm = np.linalg.norm(difference, axis=1)
    torque = np.abs(ltv_result.motor_torque[:n] - nonlinear.motor_torque[:n]) / np.asarray(robot.max_joint_torque)
    return {
        "path_error_difference_max_um": float(norm.max() * 1e6),
        "path_error_difference_median_um": float(np.median(norm) * 1e6),
        "path_error_difference_max_xyz_um": (np.abs(difference).max(axis=0) * 1e6).tolist(),
        "path_error_difference_median_xyz_um": (np.median(np.abs(difference), axis=0) * 1e6).tolist(),
        "torque_difference_p95_percent_of_max": (np.percentile(torque, 95, axis=0) * 100).tolist(),
        "torque_difference_max_percent_of_max": (torque.max(axis=0) * 100).tolist(),
        "joint_difference_max_rad": np.abs(ltv_result.q[:n] - nonlinear.q[:n]).max(axis=0).tolist(),
        "emergency_stop": {"ltv": ltv_result.emergency_stop, "nonlinear": nonlinear.emergency_stop},
    }


def simulate_ltv(robot: Robot, seam: SeamConfig, sp: SeamPath, q_ref: np.ndarray, qd_ref: np.ndarray,
                 ltv_file: str | Path | None = None, check: bool = False, seed: int = 0,
                 points: int = DEFAULT_POINTS, extra_torque=None, joint_stiffness=None,
                 joint_damping=None) -> LTVSimulationResult:
    """``rx90 simulate --method ltv``: the closed loop with the LTV arm on a checked seam reference.

    ``q_ref``, ``qd_ref`` from :func:`rx90.pipeline.simulate.joint_path` for ``sp``. With
    ``ltv_file`` the linearisation is read from that ltv/1 file (:func:`load_ltv`: refused when
    missing, stale or corrupt); without, it is computed here (``points``) and kept for reuse in
    this process. The result has the signals of :func:`rx90.model.closed_loop.simulate` (t, q,
    q_ref, joint_error, motor_torque, ..., emergency_stop); its ``tcp_position`` comes from the
    LTV output equation. With ``check`` the nonlinear model runs on the same reference and seed:
    ``result.check`` holds :func:`compare_with_nonlinear`'s numbers plus both run times [s].
    A :class:`~rx90.model.ltv.LinearisationWarning` is issued when the perturbation leaves the
    linearisation's range. ``extra_torque``: the effects a diagnosis appended to the model
    (:func:`rx90.pipeline.simulate.effects_in_loop`): a time-indexed disturbance T^(x)(t)
    (:class:`~rx90.model.closed_loop.TimeSeriesTorque`, evaluated along the reference) and/or a
    change of the friction block (:class:`~rx90.model.closed_loop.FrictionChange`, acting on the
    actual motion), for the LTV arm and the ``check`` run alike. ``joint_stiffness``,
    ``joint_damping``: elastic transmissions (:func:`rx90.model.closed_loop.simulate`), likewise.
    """
    elastic = {"joint_stiffness": joint_stiffness, "joint_damping": joint_damping}
    t_ref = sp.path.t
    if ltv_file is not None:
        model = load_ltv(ltv_file, nominal_hash(t_ref, q_ref, qd_ref), robot=robot)
    else:
        model = _ltv_model(robot, t_ref, q_ref, qd_ref, points)
    if check:  # load (or compile) both engines' kernels first, so the times compare the runs
        short = slice(0, 8)
        simulate(robot=robot, q_ref=q_ref[short], t_ref=t_ref[short], qd_ref=qd_ref[short], arm=model.arm())
        simulate(robot=robot, q_ref=q_ref[short], t_ref=t_ref[short], qd_ref=qd_ref[short])
        model.tip_output(t_ref[short], q_ref[short])
    start = time.perf_counter()
    result = simulate_perturbation(robot=robot, ltv=model, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, seed=seed,
                                   extra_torque=extra_torque, **elastic)
    ltv_time = time.perf_counter() - start
    if check:
        start = time.perf_counter()
        nonlinear = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, seed=seed, extra_torque=extra_torque,
                             **elastic)
        nonlinear_time = time.perf_counter() - start
        result.check = compare_with_nonlinear(robot, sp, result, nonlinear) | {
            "ltv_simulate_s": ltv_time, "nonlinear_simulate_s": nonlinear_time,
            "speed_up": nonlinear_time / ltv_time if ltv_time > 0 else math.inf,
            "validity": result.validity, "seam": seam.name}
    return result
