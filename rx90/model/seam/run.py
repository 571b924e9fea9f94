"""One seam run, evaluated: the checked joint reference, the closed loop, the path error (thesis 5.4-5.5).

Pure evaluation shared by the stages (``rx90 simulate``, ``rx90 preprocess``, ``rx90 diagnose``,
``rx90 sweep``): :func:`joint_path` (the seam's joint reference, checked before any simulation),
:func:`run_one` (one seam at one speed/radius through the nonlinear closed loop or the LTV arm of
thesis 5.3, :func:`simulate_ltv`; the path error of the focal point in the seam frame against the
tolerance band), :func:`seam_path_error`, :func:`effects_in_loop` (a diagnosed model's appended
effects in the loop) and :func:`compare_with_nonlinear` (LTV against nonlinear). No file I/O: an
LTV model read from a file comes in through ``ltv_loader``.

Effects appended to the model by ``rx90 diagnose`` (params/1 rows of group ``effect``) are
simulated with both methods (:func:`effects_in_loop`): friction-type effects natively, as changed
rows of the model's friction block acting on the simulated motion (Coulomb and direction-dependent
levels, a viscous offset where exact); the others as the extra torque T^(x) = -τ_effect along the
reference (the motors must supply it: measured = model + τ_effect), unknown to the controller.
"""

from __future__ import annotations

import math
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from rx90.config import SeamConfig
from rx90.errors import Rx90Error
from rx90.model.effects import terms as et
from rx90.model.seam.cartesian import joint_velocities, path_frames
from rx90.model.closed_loop import FrictionChange, SimulationResult, TimeSeriesTorque, simulate
from rx90.model.controller import cascade as ctl
from rx90.model.controller.cascade import ControllerSettings
from rx90.model.ltv.perturbation import (
    DEFAULT_POINTS,
    LinearisationWarning,
    LTVModel,
    LTVSimulationResult,
    NominalTrajectory,
    linearise_trajectory,
    model_hash,
    nominal_hash,
    simulate_perturbation,
)
from rx90.model.arm.robot import Robot
from rx90.model.seam.geometry import SeamPath, seam_path, seam_start

RECORD_RATE_HZ = 1000.0  # the simulation/1 table's rate [Hz]
#: Sample rate of the LTV-versus-nonlinear comparison (as ``rx90 simulate``'s table) [Hz].
CHECK_RATE_HZ = RECORD_RATE_HZ
SINGULARITY_MARGIN = math.radians(2.0)  # |q5| closer to 0 than this counts as crossing the wrist singularity
N = 6
_MEMO: dict[tuple[str, str, int], LTVModel] = {}  # in-process reuse of linearisations (sweeps, --check)
_MEMO_SIZE = 8


@dataclass
class SimulationRun:
    """One seam simulated at one speed and radius: the table written and its summary."""

    speed: float
    radius: float | None
    table: pd.DataFrame
    summary: dict
    path: Path | None = None
    result: object = None  # the closed loop's 4 kHz signals, when run_one was asked to keep them



def _where(path, k: int) -> str:
    return f"seam point at {path.distance[k] * 1e3:.1f} mm (t = {path.t[k]:.3f} s)"


def joint_path(robot: Robot, seam: SeamConfig, sp: SeamPath) -> tuple[np.ndarray, np.ndarray]:
    """Joint reference along the seam, checked before any simulation; errors name the seam point and joint."""
    q_ref = joint_positions(robot, seam, sp)
    qd_ref = joint_velocities(robot, q_ref, sp.path.twist)
    check_joint_speeds(robot, seam, sp, qd_ref)
    return q_ref, qd_ref


def joint_positions(robot: Robot, seam: SeamConfig, sp: SeamPath) -> np.ndarray:
    """Joint angles along the seam by the seam's IK branch, checked for reach and the wrist singularity."""
    path = sp.path
    q_start = seam_start(robot, seam, path)

    def where(k: int) -> str:
        return _where(path, k)

    try:
        q_ref = robot.ik_path(path.T_world_tcp, q_start)
    except Rx90Error as exc:
        match = re.search(r"pose (\d+)", exc.message)
        prefix = where(int(match.group(1))) + ": " if match else ""
        raise Rx90Error(prefix + exc.message, file=seam.source, field="points") from None
    if q_ref.shape[0] != path.t.shape[0]:
        raise Rx90Error(f"{where(q_ref.shape[0])}: leaves the workspace", file=seam.source, field="points")
    near = np.flatnonzero(np.abs(np.sin(q_ref[:, 4])) < math.sin(SINGULARITY_MARGIN))
    if near.size:
        k = int(near[0])
        raise Rx90Error(f"{where(k)}: crosses the wrist singularity (joint 5 at {math.degrees(q_ref[k, 4]):.2f} deg)",
                        file=seam.source, field="points")
    return q_ref


def check_joint_speeds(robot: Robot, seam: SeamConfig, sp: SeamPath, qd_ref: np.ndarray) -> None:
    """Refuse a joint reference faster than the joint speed limits, naming the seam point and the joint."""
    qd_max = np.asarray(robot.config.limits.qd_max)
    over = np.argwhere(np.abs(qd_ref) > qd_max)
    if over.size:
        k, j = (int(v) for v in over[0])
        raise Rx90Error(f"{_where(sp.path, k)}: joint {j + 1} at {math.degrees(abs(qd_ref[k, j])):.0f} deg/s exceeds its "
                        f"{math.degrees(qd_max[j]):.0f} deg/s limit", file=seam.source, field="speed")


def _seam_frames(sp: SeamPath, t: np.ndarray) -> np.ndarray:
    """Seam frame at times t, from the tangent interpolated between set-points."""
    tangent = np.stack([np.interp(t, sp.path.t, sp.R_world_seam[:, i, 0]) for i in range(3)], axis=-1)
    beam = np.stack([np.interp(t, sp.path.t, sp.R_world_seam[:, i, 2]) for i in range(3)], axis=-1)
    return path_frames(tangent, beam)


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, stop] (inclusive) where mask is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), stops.tolist()))


def current_limit_intervals(t: np.ndarray, current: np.ndarray, max_current, distance: np.ndarray) -> list[dict]:
    """Where a drive's amplifier saturates in a run: per joint whose current reaches its i_max (the
    clip of the cascade, thesis fig. 5.1, is active), ``joint`` (1-based), ``i_max_A``, ``from_mm`` /
    ``to_mm`` (distance along the seam of the first and last sample at the limit), ``duration_ms``
    (time at the limit, summed), ``intervals`` (how many separate stretches) and ``spans_s`` (each
    stretch's first and last time [s]). ``t`` (N,) [s],
    ``current`` (N, 6) [A], ``distance`` (N,) [m] at the same samples. There the deviation is the
    saturated servo's, the least predictable part of a run: the program asks more than the drive
    gives (a curvature step, a corner taken too fast), whatever the tolerance says."""
    i_max = np.asarray(max_current, float)
    at_limit = np.abs(np.asarray(current, float)) >= i_max * (1.0 - 1e-9)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out = []
    for j in np.flatnonzero(at_limit.any(axis=0)):
        k = np.flatnonzero(at_limit[:, j])
        spans = _intervals(at_limit[:, j])
        out.append({"joint": int(j + 1), "i_max_A": float(i_max[j]), "from_mm": float(distance[k[0]] * 1e3),
                    "to_mm": float(distance[k[-1]] * 1e3), "duration_ms": round(float(k.size * dt * 1e3), 3),
                    "intervals": len(spans), "spans_s": [[float(t[a]), float(t[b])] for a, b in spans]})
    return out


#: a stretch out of tolerance names a joint at its current limit from this long before it [s] (the
#: deviation follows the saturation: the servo recovers after the clip)
CURRENT_LIMIT_LEAD_S = 0.1


def seam_path_error(robot: Robot, sp: SeamPath, result, rows: np.ndarray, stiffness: np.ndarray | None = None) -> np.ndarray:
    """Path error [m] (rows, 3) in the seam frame (x along the travel, y lateral, z along the beam).

    The simulated focal point ``result.tcp_position_at(rows)`` (forward kinematics of the nonlinear arm, or
    the LTV output equation (5.11)-(5.13)) minus the reference point, expressed in the seam frame
    at that instant; see :func:`_focal_points` for the reference with elastic joints (``stiffness``).
    """
    tcp, tcp_ref = _focal_points(robot, result, rows, stiffness)
    return in_seam_frame(sp, result.t[rows], tcp - tcp_ref)


def _focal_points(robot: Robot, result, rows: np.ndarray, stiffness: np.ndarray | None = None):
    """Simulated and reference focal point [m], (rows, 3) each, world frame: the *taught* view.

    Rigid joints: the reference is fk(q_ref) of the micro-interpolated joint reference. Elastic
    joints (``stiffness``): the focal point is that of the link angles, and the reference is the
    focal point of the same robot at rest at each reference pose, fk(q_static(q_ref))
    (:meth:`Robot.static_deflection`): the static sag under gravity, which teach-in absorbs, is
    left out; what the motion adds to it is (the dynamic part of :func:`seam_error_parts`).
    """
    q_ref = result["q_ref"][rows]
    if stiffness is not None and np.any(np.asarray(stiffness) > 0):
        q_ref = robot.static_deflection(q_ref, stiffness)
    return result.tcp_position_at(rows), robot.fk(q_ref)[:, :3, 3]


def seam_reference_at(result, q_seam: np.ndarray, qd_seam: np.ndarray,
                      rows: np.ndarray) -> np.ndarray:
    """The seam's own joint path (N, 6) [rad] at the simulation's sample ``rows``, micro-interpolated as
    the cabinet interpolates a program (:func:`rx90.model.controller.cascade.micro_interpolate`, the
    tangents of :func:`~rx90.model.controller.cascade.setpoint_tangents`): where the links should be.
    Equal to ``result["q_ref"]`` when the program run is the seam's joint path itself."""
    settings = result.settings
    fine, _, _ = ctl.micro_interpolate(q_seam, ctl.setpoint_tangents(q_seam, qd_seam, settings),
                                       1.0 / settings.setpoint_rate_hz,
                                       settings.setpoint_divider * settings.position_divider)
    return fine[np.clip(np.asarray(rows), 0, fine.shape[0] - 1)]  # row 0 is t_ref[0], held after the last


def seam_error_parts(robot: Robot, sp: SeamPath, result, rows: np.ndarray, q_seam_rows: np.ndarray,
                     stiffness: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(static, dynamic) parts [m], (rows, 3) each in the seam frame, of what lands on the seam.

    static = fk(q_static(q_prog)) - fk(q_seam): where the robot would rest on the program
    ``result["q_ref"]`` (link angles behind the elastic joints under gravity and spring,
    :meth:`Robot.static_deflection`; the program itself on rigid joints) against the seam's joint
    path ``q_seam_rows`` (:func:`seam_reference_at`) — for the uncompensated program the static
    sag, for a compensated one what is left of it. dynamic = fk(q) - fk(q_static(q_prog)): what
    the motion adds (the taught view of :func:`_focal_points`). Their sum is the link-side focal
    point relative to the seam (DESIGN "Seam frame": the path error of an off-line program before
    locating the workpiece).
    """
    tcp, tcp_static = _focal_points(robot, result, rows, stiffness)
    t = result.t[rows]
    static = in_seam_frame(sp, t, tcp_static - robot.fk(q_seam_rows)[:, :3, 3])
    return static, in_seam_frame(sp, t, tcp - tcp_static)


def static_sag(robot: Robot, sp: SeamPath, t: np.ndarray, q_ref: np.ndarray, stiffness: np.ndarray) -> dict:
    """The static deflection of the focal point along the seam [mm], elastic joints at rest.

    fk(q_static(q_ref)) - fk(q_ref) in the seam frame: its largest size in y and z, and its
    spread along the seam (max - min), which is what a seam taught at its ends still sees.
    """
    sag = in_seam_frame(sp, t, robot.fk(robot.static_deflection(q_ref, stiffness))[:, :3, 3] - robot.fk(q_ref)[:, :3, 3])
    return {"max_abs_y_mm": float(np.abs(sag[:, 1]).max() * 1e3), "max_abs_z_mm": float(np.abs(sag[:, 2]).max() * 1e3),
            "spread_y_mm": float(np.ptp(sag[:, 1]) * 1e3), "spread_z_mm": float(np.ptp(sag[:, 2]) * 1e3)}


def in_seam_frame(sp: SeamPath, t: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """World-frame displacements ``delta`` (n, 3) [m] at times t expressed in the seam frame (x along the
    tangent, z along the beam, y = z x x; DESIGN "Seam frame"): the one place a path error is projected."""
    return np.einsum("nji,nj->ni", _seam_frames(sp, t), delta)


def effects_in_loop(robot: Robot, effects, t_ref: np.ndarray, q_ref: np.ndarray,
                    qd_ref: np.ndarray) -> FrictionChange | TimeSeriesTorque | None:
    """Appended model effects in the closed loop: native friction where they have it, else a disturbance.

    ``effects`` [(term, values)] (:func:`rx90.pipeline.models.load_appended_effects`); None when
    empty (the simulation then runs exactly as for a plain model). Two parts
    (:func:`rx90.model.effects.terms.native_friction_split`, the mapping table in
    :mod:`rx90.model.effects.terms`):

    * **native**: Coulomb and direction-dependent levels, and a viscous offset where the term's
      shape is exactly a viscous magnitude, change the friction block's rows once when the loop
      is wired (:class:`~rx90.model.closed_loop.FrictionChange`, the ``bind`` mechanism the
      virtual robot's hidden friction effects use as well). They act on the *simulated* velocity
      inside the implicit friction step with the model's pre-sliding: a raised level switches
      when the lagging joint reverses and sticks with it. Returned alone when nothing else is
      left: the loop keeps its fast path.
    * **disturbance**: the rest as a time-indexed plant torque T^(x)(t) = -τ_effect(t) [N·m]
      (:class:`~rx90.model.closed_loop.TimeSeriesTorque`, carrying the native change with it),
      τ_effect evaluated once, before the simulation, along the *reference motion*: the nominal
      spline q0(t) through the 250 Hz set-points (:class:`rx90.model.ltv.perturbation.NominalTrajectory`, the
      reference of the perturbation method) with its q̇0, q̈0, at the 4 kHz velocity-loop instants
      (:func:`rx90.model.effects.terms.effect_torque_along_motion`, the base model's context),
      linear in t in between. Sign: the terms are fitted as measured = model + τ_effect, so the
      motors must supply τ_effect on top of the model: the plant gets -τ_effect.

    Why the rest goes along the reference and not from the simulated state inside a hook: those
    terms are functions of a whole motion, not of a running state (q, q̇) — the motor-constant,
    load-friction and payload terms need q̈ and the model torque (a one-step-delayed q̈ in the
    hook would be an explicit algebraic loop on an inertia term), the elasticity and pre-sliding
    terms are filters and reversal detectors over the time series, the drift needs time or a
    temperature the simulation has no state for. Along the reference every such term is
    evaluated exactly as ``diagnose`` fitted it, and the same table drives the LTV arm as an input
    of the linearised system (thesis 5.3, (5.6)); the LTV arm keeps friction as the engine's
    nonlinear block, so the native part acts there the same way. The price is second order in
    the tracking error (|q - q_ref| ≲ 1e-3 rad on a seam): such a torque is taken where the robot
    should be, not where it is.
    """
    effects = list(effects or [])
    if not effects:
        return None
    change, rest = et.native_friction_split(effects, robot.friction.coupling_matrix)
    if not rest:
        return change
    dt = ControllerSettings.from_config(robot.config).velocity_period
    t_ref = np.asarray(t_ref, float)
    n = int(round((t_ref[-1] - t_ref[0]) / dt)) + 1
    t = t_ref[0] + dt * np.arange(n)
    q, qd, qdd = NominalTrajectory(t_ref, q_ref, qd_ref).motion(t, derivatives=2)
    # the base model's friction at reversals with its configured pre-sliding (the regressor's, as identified)
    tau_effect = et.effect_torque_along_motion(robot, rest, t=t, q=q, qd=qd, qdd=qdd,
                                               presliding=robot.config.friction.presliding.model)
    return TimeSeriesTorque(float(t[0]), dt, -tau_effect, friction=change)


def _effects_summary(robot: Robot, effects, hook) -> dict:
    """How the appended effects entered the simulation (summary keys)."""
    coupling = robot.friction.coupling_matrix
    change, _ = et.native_friction_split(effects, coupling)
    evaluation = {}
    for term, values in effects:
        native, left = term.native_friction(values, coupling)
        parts = (["native: friction block rows"] if native is not None else []) + \
            (["reference-timed plant torque -tau_effect"] if np.any(left != 0.0) else [])
        evaluation[term.label] = " + ".join(parts)
    out = {"effects": [term.label for term, _ in effects], "effect_evaluation": evaluation}
    if change is not None:
        keys = list(robot.friction.model_keys)
        out["native_friction_change"] = {
            name: {keys[m]: float(v) for m, v in enumerate(getattr(change, name)) if v != 0.0}
            for name in ("level_pos", "level_neg", "stribeck", "viscous_relative")}
    if isinstance(hook, TimeSeriesTorque):
        out["effect_torque_max_abs_Nm"] = np.abs(hook.values).max(axis=0).tolist()
    return out


def run_one(robot: Robot, seam: SeamConfig, *, speed: float | None = None, radius: float | None = None,
            seed: int = 0, method: str = "nonlinear", ltv_loader: Callable[[str], LTVModel] | None = None,
            check: bool = False,
            effects=(), flexibility: tuple[np.ndarray, np.ndarray] | None = None,
            reference: tuple[SeamPath, np.ndarray, np.ndarray] | None = None,
            program: tuple[np.ndarray, np.ndarray] | None = None, taught: bool = False,
            keep_result: bool = False) -> SimulationRun:
    """Simulate one seam at one speed/radius and evaluate the path error against the tolerance.

    ``method``: "nonlinear" (Pinocchio arm) or "ltv" (the perturbation method of thesis 5.3,
    linearised along this run's nominal trajectory or taken from ``ltv_loader`` (see
    :func:`simulate_ltv`); ``check`` runs the
    nonlinear model beside it and adds the differences to the summary). ``effects``: appended
    model effects [(term, values)], simulated with either method as :func:`effects_in_loop`
    makes them (native friction and/or a disturbance); with a disturbance the table has the
    plant torque ``extra_tau1..6`` [N·m]. ``flexibility``: (stiffness, damping) of elastic joints
    (the config's, :meth:`Robot.flexibility`, or identified, :func:`rx90.pipeline.models.load_flexibility`;
    two-mass transmissions in the closed loop, either method); the
    path error is then that of the link-side focal point against the robot's static pose
    (:func:`_focal_points`), the table adds the resolver-side view ``resolver_error_x..z`` (the
    focal point of the motor angles, what a robot log shows) and ``q_motor1..6``, and the
    summary the static sag (:func:`static_sag`). ``reference``: (seam path, q_ref, qd_ref) made
    elsewhere (e.g. the speed-scaled reference of :func:`rx90.model.seam.speed.speed_reference`) instead
    of :func:`joint_path` at ``speed``, ``radius``.

    The verdict (``error_x..z``, ``max_abs_error_*``, ``within_tolerance``) is what lands on the seam
    (DESIGN "Seam frame"): the link-side focal point relative to the seam's own joint path, static
    and dynamic parts together (:func:`seam_error_parts`; table ``static_error_*``,
    ``dynamic_error_*``, summary ``static_max_abs_*``, ``dynamic_max_abs_*``), less only what locating
    the workpiece removes: the start-point correction, the error at the first sample where the
    robot rests on the start point (summary ``located_offset_mm``), as touch-sensing or seam finding
    at the start point measures it. ``taught``: a taught program's view instead, the dynamic part
    alone (teach-in absorbs the static sag along the whole seam). ``program``: (q, qd) set-points
    (n, 6) [rad, rad/s] the controller runs instead of the seam's joint path, e.g. a compensated
    program (:func:`rx90.model.seam.compensate.compensate_program`) on the same 250 Hz instants;
    the path error stays against the seam.
    """
    if reference is None:
        sp = seam_path(seam, speed=speed, radius=radius)
        q_ref, qd_ref = joint_path(robot, seam, sp)
    else:
        sp, q_ref, qd_ref = reference
    q_seam, qd_seam = q_ref, qd_ref
    if program is not None:
        q_ref, qd_ref = (np.asarray(x, float) for x in program)
        if q_ref.shape != q_seam.shape or qd_ref.shape != q_seam.shape:
            raise Rx90Error(f"the program has {q_ref.shape[0]} set-points, the seam {q_seam.shape[0]} at "
                            f"{sp.speed * 1e3:g} mm/s; expected a program made for this seam and speed", field="program")
    disturbance = effects_in_loop(robot, effects, sp.path.t, q_ref, qd_ref)
    flexible = flexibility is not None
    stiffness, elastic = None, {}
    if flexible:
        stiffness, damping = (np.asarray(x, float) for x in flexibility)
        elastic = {"joint_stiffness": stiffness, "joint_damping": damping}
    check_summary = None
    if method == "ltv":
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LinearisationWarning)
            result = simulate_ltv(robot, seam, sp, q_ref, qd_ref, ltv_loader=ltv_loader, check=check, seed=seed,
                                  extra_torque=disturbance, **elastic)
        check_summary = getattr(result, "check", None)
        linearisation_warnings = [str(w.message) for w in caught if issubclass(w.category, LinearisationWarning)]
    else:
        result = simulate(robot=robot, q_ref=q_ref, t_ref=sp.path.t, qd_ref=qd_ref, seed=seed, extra_torque=disturbance,
                          **elastic)
        linearisation_warnings = []
    step = max(int(round(1.0 / (RECORD_RATE_HZ * (result.t[1] - result.t[0])))), 1)
    rows = np.arange(0, result.t.size, step)
    t = result.t[rows]
    q = result.q[rows]
    tcp, tcp_ref = _focal_points(robot, result, rows, stiffness)
    q_seam_rows = result["q_ref"][rows] if program is None else seam_reference_at(result, q_seam, qd_seam, rows)
    static, dynamic = seam_error_parts(robot, sp, result, rows, q_seam_rows, stiffness)
    located_offset = np.zeros(3) if taught else static[0] + dynamic[0]
    error = dynamic if taught else static + dynamic - located_offset
    if not taught:
        tcp_ref = robot.fk(q_seam_rows)[:, :3, 3] + np.einsum("nij,j->ni", _seam_frames(sp, t), located_offset)
    distance = np.interp(t, sp.path.t, sp.path.distance)
    columns = {"t": t, "distance": distance}  # one DataFrame at the end: no column-by-column inserts
    for axis, k in zip("xyz", range(3)):
        columns[f"ref_{axis}"] = tcp_ref[:, k]
        columns[f"tcp_{axis}"] = tcp[:, k]
    for axis, k in zip("xyz", range(3)):
        columns[f"error_{axis}"] = error[:, k]
    for axis, k in zip("xyz", range(3)):
        columns[f"static_error_{axis}"] = static[:, k]
        columns[f"dynamic_error_{axis}"] = dynamic[:, k]
    for j in range(N):
        columns[f"joint_error{j + 1}"] = result.joint_error[rows, j]
        columns[f"tau{j + 1}"] = result.motor_torque[rows, j]
        columns[f"q{j + 1}"] = q[:, j]
    if isinstance(disturbance, TimeSeriesTorque):
        for j in range(N):
            columns[f"extra_tau{j + 1}"] = result["extra_torque"][rows, j]
    if flexible:
        q_motor = result["q_motor"][rows]
        resolver = in_seam_frame(sp, t, robot.fk(q_motor)[:, :3, 3] - robot.fk(result["q_ref"][rows])[:, :3, 3])
        for axis, k in zip("xyz", range(3)):
            columns[f"resolver_error_{axis}"] = resolver[:, k]
        for j in range(N):
            columns[f"q_motor{j + 1}"] = q_motor[:, j]
    table = pd.DataFrame(columns)
    tol_y, tol_z = seam.tolerance.lateral, seam.tolerance.vertical
    outside = (np.abs(error[:, 1]) > tol_y) | (np.abs(error[:, 2]) > tol_z)
    qd_fine = np.interp(t, sp.path.t, np.arange(sp.path.t.size))
    current_limit = current_limit_intervals(result.t, result.current, robot.config.drive.max_current,
                                            np.interp(result.t, sp.path.t, sp.path.distance))
    stretches = []
    for start, stop in _intervals(outside):
        span = slice(start, stop + 1)
        k0, k1 = int(math.floor(qd_fine[start])), int(math.ceil(qd_fine[stop]))
        window = qd_ref[max(k0 - 25, 0) : min(k1 + 25, qd_ref.shape[0])]  # +-0.1 s around the stretch
        reversing = [j + 1 for j in range(N) if window.size and np.any(np.diff(np.sign(window[:, j][np.abs(window[:, j]) > 1e-6])) != 0)]
        lim = robot.config.limits
        q_window = q[span]
        at_limit = [j + 1 for j in range(N) if np.any(q_window[:, j] < lim.q_min[j] + 1e-3) or np.any(q_window[:, j] > lim.q_max[j] - 1e-3)]
        peak_y, peak_z = float(np.abs(error[span, 1]).max()), float(np.abs(error[span, 2]).max())
        from_mm, to_mm = float(distance[start] * 1e3), float(distance[stop] * 1e3)
        t0, t1 = float(t[start]) - CURRENT_LIMIT_LEAD_S, float(t[stop])
        saturated = [c["joint"] for c in current_limit if any(b >= t0 and a <= t1 for a, b in c["spans_s"])]
        stretches.append({"from_mm": from_mm, "to_mm": to_mm, "peak_y_mm": peak_y * 1e3, "peak_z_mm": peak_z * 1e3,
                          "reversing_joints": reversing, "joints_at_limit": at_limit,
                          "joints_at_current_limit": saturated})
    estop = result.emergency_stop
    if estop is not None:
        estop = {"joint": int(estop["joint"]), "t": float(estop["t"]),
                 "distance_mm": float(np.interp(estop["t"], sp.path.t, sp.path.distance) * 1e3)}
    length_out = float(sum(s["to_mm"] - s["from_mm"] for s in stretches))
    summary = {
        "seam": seam.name,
        "speed_mm_s": sp.speed * 1e3,
        "radius_mm": None if sp.radius is None else float(sp.radius) * 1e3,
        "max_abs_error_y_mm": float(np.abs(error[:, 1]).max() * 1e3),
        "max_abs_error_z_mm": float(np.abs(error[:, 2]).max() * 1e3),
        "max_abs_error_x_mm": float(np.abs(error[:, 0]).max() * 1e3),
        "tolerance_mm": [tol_y * 1e3, tol_z * 1e3],
        "within_tolerance": not stretches and estop is None,
        "length_out_of_tolerance_mm": length_out,
        "out_of_tolerance": [[s["from_mm"], s["to_mm"]] for s in stretches],
        "stretches": stretches,
        "emergency_stop": estop,
        "seam_length_mm": sp.geometry.length * 1e3,
        "max_abs_joint_error_rad": np.abs(result.joint_error).max(axis=0).tolist(),
        "max_abs_current_A": np.abs(result.current).max(axis=0).tolist(),
        "current_limit": current_limit,
        "curvature_step": seam.type != "line" and seam.blend == "arc",  # the arc blend's curvature jumps to 1/r
        "view": "taught" if taught else "off-line program, start point located",
        "located_offset_mm": (located_offset * 1e3).tolist(),
        "static_max_abs_y_mm": float(np.abs(static[:, 1]).max() * 1e3),
        "static_max_abs_z_mm": float(np.abs(static[:, 2]).max() * 1e3),
        "dynamic_max_abs_y_mm": float(np.abs(dynamic[:, 1]).max() * 1e3),
        "dynamic_max_abs_z_mm": float(np.abs(dynamic[:, 2]).max() * 1e3),
        "compensated": program is not None,
        "method": method,
        "flexible": bool(flexible),
        "presliding": result.presliding,  # the closed loop's pre-sliding law (the model's, or fit-tracking's choice)
    }
    if flexible:
        summary["joint_stiffness_Nm_per_rad"] = stiffness.tolist()
        summary["max_abs_resolver_error_y_mm"] = float(np.abs(resolver[:, 1]).max() * 1e3)
        summary["max_abs_resolver_error_z_mm"] = float(np.abs(resolver[:, 2]).max() * 1e3)
        summary["static_sag"] = static_sag(robot, sp, t, result["q_ref"][rows], stiffness)
    if disturbance is not None:
        summary.update(_effects_summary(robot, effects, disturbance))
    if linearisation_warnings:
        summary["linearisation_warnings"] = linearisation_warnings
    if check_summary is not None:
        summary["check"] = check_summary
    return SimulationRun(sp.speed, sp.radius, table, summary, result=result if keep_result else None)



def remember_ltv_model(model: LTVModel) -> None:
    """Keep a linearisation for reuse in this process (a few, most recent last)."""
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
        remember_ltv_model(model)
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
                 ltv_loader: Callable[[str], LTVModel] | None = None, check: bool = False, seed: int = 0,
                 points: int = DEFAULT_POINTS, extra_torque=None, joint_stiffness=None,
                 joint_damping=None) -> LTVSimulationResult:
    """``rx90 simulate --method ltv``: the closed loop with the LTV arm on a checked seam reference.

    ``q_ref``, ``qd_ref`` from :func:`joint_path` for ``sp``. With ``ltv_loader`` the
    linearisation comes from it, called with this reference's nominal hash (the stages pass
    :func:`rx90.pipeline.models.load_ltv` of an ltv/2 file: refused when missing, stale or
    corrupt); without, it is computed here (``points``) and kept for reuse in this process. The result has the signals of :func:`rx90.model.closed_loop.simulate` (t, q,
    q_ref, joint_error, motor_torque, ..., emergency_stop); its ``tcp_position`` comes from the
    LTV output equation. With ``check`` the nonlinear model runs on the same reference and seed:
    ``result.check`` holds :func:`compare_with_nonlinear`'s numbers plus both run times [s].
    A :class:`~rx90.model.ltv.perturbation.LinearisationWarning` is issued when the perturbation leaves the
    linearisation's range. ``extra_torque``: the effects a diagnosis appended to the model
    (:func:`effects_in_loop`): a time-indexed disturbance T^(x)(t)
    (:class:`~rx90.model.closed_loop.TimeSeriesTorque`, evaluated along the reference) and/or a
    change of the friction block (:class:`~rx90.model.closed_loop.FrictionChange`, acting on the
    actual motion), for the LTV arm and the ``check`` run alike. ``joint_stiffness``,
    ``joint_damping``: elastic transmissions (:func:`rx90.model.closed_loop.simulate`), likewise.
    """
    elastic = {"joint_stiffness": joint_stiffness, "joint_damping": joint_damping}
    t_ref = sp.path.t
    if ltv_loader is not None:
        model = ltv_loader(nominal_hash(t_ref, q_ref, qd_ref))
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
