"""Stage ``rx90 simulate --seam S.yaml``: will the focal point stay within tolerance? (thesis 5.4-5.5)

Seam file -> 250 Hz Cartesian reference (:mod:`rx90.model.seam`) -> checks before any simulation
(reachable, within joint position and velocity limits, away from the wrist singularity) ->
``ik_path`` -> closed-loop simulation (:func:`rx90.model.closed_loop.simulate`) with the identified
model (params/1) or the config's priors -> path error of the focal point in the seam frame (x along
the travel, y lateral, z along the beam) against the tolerance band; stretches out of tolerance
with their peak and the joints that reverse velocity or reach a limit there; sweeps over speed and
corner radius.

Writes simulation/1 (``<name>.parquet``, one row per 1 kHz sample) with the events in its
metadata, a summary JSON and figures (path error against travelled distance with the tolerance
band, thesis figs 5.6, 5.10, 5.12, 5.14; joint errors; torques); a sweep adds ``sweep.parquet``
and an overlay figure. ``--method ltv`` replaces the arm by the linear time-varying model of
thesis 5.3 (:mod:`rx90.pipeline.preprocess`); ``--check`` runs the nonlinear model beside it.

Effects appended to the model by ``rx90 diagnose`` (params/1 rows of group ``effect``,
:func:`rx90.pipeline.diagnose.load_appended_effects`) are simulated with both methods
(:func:`effects_in_loop`): friction-type effects natively, as changed rows of the model's friction
block acting on the simulated motion (Coulomb and direction-dependent levels, a viscous offset
where exact); the others as the extra torque T^(x) = -τ_effect along the reference (the motors
must supply it: measured = model + τ_effect), unknown to the controller.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json, save_table
from rx90.config import SeamConfig, load_seam_config
from rx90.errors import Rx90Error
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.model.cartesian import joint_velocities, path_frame
from rx90.model import effect_terms as et
from rx90.model.closed_loop import FrictionChange, TimeSeriesTorque, simulate
from rx90.model.controller import ControllerSettings
from rx90.model.ltv import NominalTrajectory
from rx90.model.robot import Robot
from rx90.model.seam import SeamPath, seam_path, seam_start
from rx90.pipeline.models import robot_from_params

SIMULATION_SCHEMA = "simulation/1"
RECORD_RATE_HZ = 1000.0
SINGULARITY_MARGIN = math.radians(2.0)  # |q5| closer to 0 than this counts as crossing the wrist singularity
N = 6


@dataclass
class SimulationRun:
    """One seam simulated at one speed and radius: the table written and its summary."""

    speed: float
    radius: float | None
    table: pd.DataFrame
    summary: dict
    path: Path | None = None


@dataclass
class SimulateResult:
    runs: list[SimulationRun]
    figures: list[Path] = field(default_factory=list)
    summary_path: Path | None = None
    skipped: bool = False

    @property
    def summary(self):
        summaries = [run.summary for run in self.runs]
        return summaries[0] if len(summaries) == 1 else summaries


def joint_path(robot: Robot, seam: SeamConfig, sp: SeamPath) -> tuple[np.ndarray, np.ndarray]:
    """Joint reference along the seam, checked before any simulation; errors name the seam point and joint."""
    path = sp.path
    q_start = seam_start(robot, seam, path)

    def where(k: int) -> str:
        return f"seam point at {path.distance[k] * 1e3:.1f} mm (t = {path.t[k]:.3f} s)"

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
    qd_ref = joint_velocities(robot, q_ref, path.twist)
    qd_max = np.asarray(robot.config.limits.qd_max)
    over = np.argwhere(np.abs(qd_ref) > qd_max)
    if over.size:
        k, j = (int(v) for v in over[0])
        raise Rx90Error(f"{where(k)}: joint {j + 1} at {math.degrees(abs(qd_ref[k, j])):.0f} deg/s exceeds its "
                        f"{math.degrees(qd_max[j]):.0f} deg/s limit", file=seam.source, field="speed")
    return q_ref, qd_ref


def _seam_frames(sp: SeamPath, t: np.ndarray) -> np.ndarray:
    """Seam frame at times t, from the tangent interpolated between set-points."""
    tangent = np.stack([np.interp(t, sp.path.t, sp.R_world_seam[:, i, 0]) for i in range(3)], axis=-1)
    beam = np.stack([np.interp(t, sp.path.t, sp.R_world_seam[:, i, 2]) for i in range(3)], axis=-1)
    return np.stack([path_frame(x, z) for x, z in zip(tangent, beam)])


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, stop] (inclusive) where mask is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), stops.tolist()))


def seam_path_error(robot: Robot, sp: SeamPath, result, rows: np.ndarray, stiffness: np.ndarray | None = None) -> np.ndarray:
    """Path error [m] (rows, 3) in the seam frame (x along the travel, y lateral, z along the beam).

    The simulated focal point ``result.tcp_position`` (forward kinematics of the nonlinear arm, or
    the LTV output equation (5.11)-(5.13)) minus the reference point, expressed in the seam frame
    at that instant; see :func:`_focal_points` for the reference with elastic joints (``stiffness``).
    """
    tcp, tcp_ref = _focal_points(robot, result, rows, stiffness)
    return _in_seam_frame(sp, result.t[rows], tcp - tcp_ref)


def _focal_points(robot: Robot, result, rows: np.ndarray, stiffness: np.ndarray | None = None):
    """Simulated and reference focal point [m], (rows, 3) each, world frame.

    Rigid joints: the reference is fk(q_ref) of the micro-interpolated joint reference. Elastic
    joints (``stiffness``): the focal point is that of the link angles, and the reference is the
    focal point of the same robot at rest at each reference pose, fk(q_static(q_ref))
    (:meth:`Robot.static_deflection`): the static sag under gravity, which teach-in and
    calibration absorb and which :func:`static_sag` reports apart, is not part of the path error;
    what the motion adds to it is.
    """
    q_ref = result["q_ref"][rows]
    if stiffness is not None and np.any(np.asarray(stiffness) > 0):
        q_ref = robot.static_deflection(q_ref, stiffness)
    return result.tcp_position[rows], robot.fk(q_ref)[:, :3, 3]


def static_sag(robot: Robot, sp: SeamPath, t: np.ndarray, q_ref: np.ndarray, stiffness: np.ndarray) -> dict:
    """The static deflection of the focal point along the seam [mm], elastic joints at rest.

    fk(q_static(q_ref)) - fk(q_ref) in the seam frame: its largest size in y and z, and its
    spread along the seam (max - min), which is what a seam taught at its ends still sees.
    """
    sag = _in_seam_frame(sp, t, robot.fk(robot.static_deflection(q_ref, stiffness))[:, :3, 3] - robot.fk(q_ref)[:, :3, 3])
    return {"max_abs_y_mm": float(np.abs(sag[:, 1]).max() * 1e3), "max_abs_z_mm": float(np.abs(sag[:, 2]).max() * 1e3),
            "spread_y_mm": float(np.ptp(sag[:, 1]) * 1e3), "spread_z_mm": float(np.ptp(sag[:, 2]) * 1e3)}


def _in_seam_frame(sp: SeamPath, t: np.ndarray, delta: np.ndarray) -> np.ndarray:
    return np.einsum("nji,nj->ni", _seam_frames(sp, t), delta)


def effects_in_loop(robot: Robot, effects, t_ref: np.ndarray, q_ref: np.ndarray,
                    qd_ref: np.ndarray) -> FrictionChange | TimeSeriesTorque | None:
    """Appended model effects in the closed loop: native friction where they have it, else a disturbance.

    ``effects`` [(term, values)] (:func:`rx90.pipeline.diagnose.load_appended_effects`); None when
    empty (the simulation then runs exactly as for a plain model). Two parts
    (:func:`rx90.model.effect_terms.native_friction_split`, the mapping table in
    :mod:`rx90.model.effect_terms`):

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
      spline q0(t) through the 250 Hz set-points (:class:`rx90.model.ltv.NominalTrajectory`, the
      reference of the perturbation method) with its q̇0, q̈0, at the 4 kHz velocity-loop instants
      (:func:`rx90.model.effect_terms.effect_torque_along_motion`, the base model's context),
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
    # the base model's friction at reversals as the closed loop has it (its configured pre-sliding)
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
            seed: int = 0, method: str = "nonlinear", ltv_file: Path | None = None, check: bool = False,
            effects=(), flexibility: tuple[np.ndarray, np.ndarray] | None = None) -> SimulationRun:
    """Simulate one seam at one speed/radius and evaluate the path error against the tolerance.

    ``method``: "nonlinear" (Pinocchio arm) or "ltv" (the perturbation method of thesis 5.3,
    linearised along this run's nominal trajectory or read from ``ltv_file``; ``check`` runs the
    nonlinear model beside it and adds the differences to the summary). ``effects``: appended
    model effects [(term, values)], simulated with either method as :func:`effects_in_loop`
    makes them (native friction and/or a disturbance); with a disturbance the table has the
    plant torque ``extra_tau1..6`` [N·m]. ``flexibility``: (stiffness, damping) of elastic joints
    (the config's, :meth:`Robot.flexibility`, or identified, :mod:`rx90.pipeline.fit_flexibility`;
    two-mass transmissions in the closed loop, either method); the
    path error is then that of the link-side focal point against the robot's static pose
    (:func:`_focal_points`), the table adds the resolver-side view ``resolver_error_x..z`` (the
    focal point of the motor angles, what a robot log shows) and ``q_motor1..6``, and the
    summary the static sag (:func:`static_sag`).
    """
    sp = seam_path(seam, speed=speed, radius=radius)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    disturbance = effects_in_loop(robot, effects, sp.path.t, q_ref, qd_ref)
    flexible = flexibility is not None
    stiffness, elastic = None, {}
    if flexible:
        stiffness, damping = (np.asarray(x, float) for x in flexibility)
        elastic = {"joint_stiffness": stiffness, "joint_damping": damping}
    check_summary = None
    if method == "ltv":
        import warnings

        from rx90.model.ltv import LinearisationWarning
        from rx90.pipeline.preprocess import simulate_ltv

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LinearisationWarning)
            result = simulate_ltv(robot, seam, sp, q_ref, qd_ref, ltv_file=ltv_file, check=check, seed=seed,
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
    error = _in_seam_frame(sp, t, tcp - tcp_ref)
    distance = np.interp(t, sp.path.t, sp.path.distance)
    table = pd.DataFrame({"t": t, "distance": distance})
    for axis, k in zip("xyz", range(3)):
        table[f"ref_{axis}"] = tcp_ref[:, k]
        table[f"tcp_{axis}"] = tcp[:, k]
    for axis, k in zip("xyz", range(3)):
        table[f"error_{axis}"] = error[:, k]
    for j in range(N):
        table[f"joint_error{j + 1}"] = result.joint_error[rows, j]
        table[f"tau{j + 1}"] = result.motor_torque[rows, j]
        table[f"q{j + 1}"] = q[:, j]
    if isinstance(disturbance, TimeSeriesTorque):
        for j in range(N):
            table[f"extra_tau{j + 1}"] = result["extra_torque"][rows, j]
    if flexible:
        q_motor = result["q_motor"][rows]
        resolver = _in_seam_frame(sp, t, robot.fk(q_motor)[:, :3, 3] - robot.fk(result["q_ref"][rows])[:, :3, 3])
        for axis, k in zip("xyz", range(3)):
            table[f"resolver_error_{axis}"] = resolver[:, k]
        for j in range(N):
            table[f"q_motor{j + 1}"] = q_motor[:, j]
    tol_y, tol_z = seam.tolerance.lateral, seam.tolerance.vertical
    outside = (np.abs(error[:, 1]) > tol_y) | (np.abs(error[:, 2]) > tol_z)
    qd_fine = np.interp(t, sp.path.t, np.arange(sp.path.t.size))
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
        stretches.append({"from_mm": float(distance[start] * 1e3), "to_mm": float(distance[stop] * 1e3),
                          "peak_y_mm": peak_y * 1e3, "peak_z_mm": peak_z * 1e3,
                          "reversing_joints": reversing, "joints_at_limit": at_limit})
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
        "method": method,
        "flexible": bool(flexible),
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
    return SimulationRun(sp.speed, sp.radius, table, summary)


def _values(values: Sequence[float] | None, default) -> list:
    return [default] if not values else list(values)


def run_simulate(
    *,
    seam_path_file: Path,
    robot_path: Path,
    out: Path,
    params: Path | None = None,
    method: str = "nonlinear",
    speeds_mm_s: Sequence[float] | None = None,
    radii_mm: Sequence[float] | None = None,
    seed: int = 0,
    ltv_file: Path | None = None,
    check: bool = False,
    compare: Path | None = None,
    flexible: bool = False,
    flexibility: Path | None = None,
    force: bool = False,
    command: str = "rx90 simulate",
    progress: Callable[[str], None] | None = None,
) -> SimulateResult:
    """Simulate a seam (and a sweep over speed and radius) and write simulation/1 artefacts.

    ``flexible``: elastic joints from the robot config's ``flexibility``; ``flexibility``: from an
    identified flexibility/1 file (implies ``flexible``).
    """
    if method not in ("nonlinear", "ltv"):
        raise Rx90Error(f"unknown method {method!r}; expected 'nonlinear' or 'ltv'", field="--method")
    if (check or ltv_file is not None) and method != "ltv":
        raise Rx90Error("--check and --ltv compare or use the perturbation method; add --method ltv", field="--method")
    seam_path_file, robot_path, out = Path(seam_path_file), Path(robot_path), Path(out)
    seam = load_seam_config(seam_path_file)
    if radii_mm and seam.type == "line":
        raise Rx90Error("a line seam has no corner radius to sweep", file=seam_path_file, field="--radius")
    inputs = [seam_path_file] + [p for p in (params, ltv_file, compare, flexibility) if p is not None]
    if compare is not None and (speeds_mm_s or radii_mm):
        raise Rx90Error("a measured seam run is compared with one simulation; drop the sweep", field="--compare")
    arguments = {"method": method, "speeds_mm_s": list(speeds_mm_s or []), "radii_mm": list(radii_mm or []), "seed": seed,
                 "check": check, "flexible": flexible or flexibility is not None}
    if ltv_file is not None and (speeds_mm_s or radii_mm):
        raise Rx90Error("an LTV file holds one nominal trajectory; sweep without --ltv (it linearises each run)", field="--ltv")
    summary_path = out / f"{seam.name}.summary.json"
    if not force and summary_path.exists() and is_up_to_date(summary_path, inputs, [robot_path], arguments):
        stored = load_json(summary_path)
        runs = [SimulationRun(r["speed_mm_s"] * 1e-3, r["radius_mm"], pd.DataFrame(), r) for r in stored["runs"]]
        return SimulateResult(runs, [Path(p) for p in stored.get("figures", [])], summary_path, skipped=True)
    robot = robot_from_params(robot_path, params)
    elastic = None
    if flexibility is not None:
        from rx90.pipeline.fit_flexibility import load_flexibility

        k, d, _ = load_flexibility(flexibility)
        elastic, source = (k, d), f"identified, {flexibility}"
    elif flexible:
        elastic = robot.flexibility()  # a config without elastic joints fails here, before any simulation
        cfg = robot.config.flexibility
        source = f"config, {cfg.frequency:g} Hz"
    effects = []
    if params is not None:
        from rx90.pipeline.diagnose import load_appended_effects

        effects = load_appended_effects(params, robot)  # appended by rx90 diagnose (empty for a plain model)
    speeds = [None] if not speeds_mm_s else [v * 1e-3 for v in speeds_mm_s]
    radii = [None] if not radii_mm else [r * 1e-3 for r in radii_mm]
    combos = list(itertools.product(speeds, radii))
    # check every combination before simulating any (an unreachable sweep point fails fast)
    for speed, radius in combos:
        joint_path(robot, seam, seam_path(seam, speed=speed, radius=radius))
    runs = []
    out.mkdir(parents=True, exist_ok=True)
    model = "identified model " + str(params) if params is not None else "config priors"
    if elastic is not None:
        model += f" with elastic joints {[int(j) + 1 for j in np.flatnonzero(elastic[0] > 0)]} ({source})"
    if effects:
        model += " with appended effects " + ", ".join(term.label for term, _ in effects)
    for speed, radius in combos:
        if progress:
            progress(f"{seam.name}: {(speed or seam.speed) * 1e3:.0f} mm/s" + (f", r = {radius * 1e3:g} mm" if radius else ""))
        run = run_one(robot, seam, speed=speed, radius=radius, seed=seed, method=method, ltv_file=ltv_file, check=check,
                      effects=effects, flexibility=elastic)
        run.summary["model"] = model
        tag = seam.name if len(combos) == 1 else f"{seam.name}_v{run.speed * 1e3:.0f}" + (f"_r{run.radius * 1e3:g}" if radius else "")
        prov = Provenance.new(SIMULATION_SCHEMA, command, arguments, inputs=inputs, configs=[robot_path],
                              extra={"robot": robot.name, "seam": seam.name, "summary": run.summary})
        run.path = save_table(out / f"{tag}.parquet", run.table, prov)
        runs.append(run)
    figures = [_path_error_figure(out / f"{seam.name}_path_error.png", runs, seam)]
    if compare is not None:
        runs[0].summary["comparison"] = compare_with_measured(runs[0], Path(compare), seam)
        figures.append(_comparison_figure(out / f"{seam.name}_predicted_vs_measured.png", runs[0], Path(compare), seam))
    figures.append(_joint_figure(out / f"{seam.name}_joints.png", runs[0], "joint_error", "joint error [rad]"))
    figures.append(_joint_figure(out / f"{seam.name}_torques.png", runs[0], "tau", "motor torque [N·m]"))
    if len(runs) > 1:
        sweep = pd.DataFrame([{k: v for k, v in r.summary.items() if not isinstance(v, (list, dict))} | {"emergency_stop": r.summary["emergency_stop"] is not None} for r in runs])
        save_table(out / f"{seam.name}_sweep.parquet", sweep, Provenance.new(SIMULATION_SCHEMA, command, arguments, inputs=inputs, configs=[robot_path], extra={"seam": seam.name}))
    prov = Provenance.new(SIMULATION_SCHEMA, command, arguments, inputs=inputs, configs=[robot_path], extra={"seam": seam.name})
    save_json(summary_path, {"runs": [r.summary for r in runs], "figures": [str(f) for f in figures]}, prov)
    return SimulateResult(runs, figures, summary_path)


def _label(run: SimulationRun) -> str:
    text = f"{run.speed * 1e3:.0f} mm/s"
    return text + (f", r = {run.radius * 1e3:g} mm" if run.radius is not None else "")


def _measured_path_error(path: Path, seam: SeamConfig):
    """A measured seam run (measurement/1 with t and path_error_y/z [m], e.g. rx90 measure seam)."""
    from rx90.artefacts import load_table

    df, prov = load_table(path, "measurement/1", required_columns=("t", "path_error_y", "path_error_z"),
                          numeric_columns=("t", "path_error_y", "path_error_z"))
    measured_seam = prov.extra.get("seam")
    if measured_seam is not None and measured_seam != seam.name:
        raise Rx90Error(f"measured on seam {measured_seam!r}, not {seam.name!r}", file=path, field="seam")
    return df["t"].to_numpy(float), df[["path_error_y", "path_error_z"]].to_numpy(float)


def _as_logged(run: SimulationRun) -> str:
    """Column prefix of the path error a robot log shows: the resolver-side focal point.

    Rigid joints: the path error itself; elastic joints: ``resolver_error_`` (the motor angles'
    focal point, as ``rx90 measure seam`` and a real robot's log compute it).
    """
    return "resolver_error_" if "resolver_error_y" in run.table else "error_"


def compare_with_measured(run: SimulationRun, measured: Path, seam: SeamConfig) -> dict:
    """Predicted minus measured path error (lateral y, vertical z) at the measured instants [mm].

    The measurement is the focal point of the resolver angles, so with elastic joints the
    prediction's resolver-side view is compared (:func:`_as_logged`).
    """
    t_meas, e_meas = _measured_path_error(measured, seam)
    t_sim = run.table["t"].to_numpy()
    inside = (t_meas >= t_sim[0]) & (t_meas <= t_sim[-1])
    prefix = _as_logged(run)
    predicted = np.column_stack([np.interp(t_meas[inside], t_sim, run.table[f"{prefix}{a}"]) for a in "yz"])
    difference = predicted - e_meas[inside]
    return {
        "measured": str(measured),
        "max_abs_difference_mm": (np.abs(difference).max(axis=0) * 1e3).tolist(),
        "rms_difference_mm": (np.sqrt(np.mean(difference**2, axis=0)) * 1e3).tolist(),
        "max_abs_measured_mm": (np.abs(e_meas).max(axis=0) * 1e3).tolist(),
    }


def _comparison_figure(path: Path, run: SimulationRun, measured: Path, seam: SeamConfig) -> Path:
    plt = pyplot()
    t_meas, e_meas = _measured_path_error(measured, seam)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for k, (ax, axis, tol) in enumerate(zip(axes, "yz", (seam.tolerance.lateral, seam.tolerance.vertical))):
        ax.plot(t_meas, e_meas[:, k] * 1e3, lw=0.9, label="measured (virtual robot)")
        ax.plot(run.table["t"], run.table[f"{_as_logged(run)}{axis}"] * 1e3, lw=0.9, label="predicted (model)")
        for sign in (1, -1):
            ax.axhline(sign * tol * 1e3, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{axis} error [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("t [s]")
    c = run.summary["comparison"]
    fig.suptitle(f"Seam {seam.name}: predicted vs measured path error (max difference y {c['max_abs_difference_mm'][0] * 1e3:.0f} µm, "
                 f"z {c['max_abs_difference_mm'][1] * 1e3:.0f} µm; thesis fig 5.6)")
    return finish_figure(path, fig)


def _path_error_figure(path: Path, runs: list[SimulationRun], seam: SeamConfig) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for ax, axis, tol, name in ((axes[0], "y", seam.tolerance.lateral, "lateral y"), (axes[1], "z", seam.tolerance.vertical, "vertical z")):
        for run in runs:
            line, = ax.plot(run.table["distance"] * 1e3, run.table[f"error_{axis}"] * 1e3, lw=0.9, label=_label(run))
            if len(runs) == 1 and _as_logged(run) != "error_":
                ax.plot(run.table["distance"] * 1e3, run.table[f"resolver_error_{axis}"] * 1e3, lw=0.7, ls="--",
                        color=line.get_color(), alpha=0.7, label="resolver side (what the log shows)")
            for from_mm, to_mm in run.summary["out_of_tolerance"]:
                ax.axvspan(from_mm, to_mm, color="red", alpha=0.08)
        ax.axhline(tol * 1e3, color="k", ls="--", lw=0.8)
        ax.axhline(-tol * 1e3, color="k", ls="--", lw=0.8, label=f"tolerance ±{tol * 1e3:g} mm")
        ax.set_ylabel(f"{name} error [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].set_xlabel("travelled distance along the seam [mm]")
    verdict = "within tolerance" if all(r.summary["within_tolerance"] for r in runs) else "OUT OF TOLERANCE"
    elastic = " with elastic joints, link side, static sag excluded" if runs[0].summary.get("flexible") else ""
    fig.suptitle(f"Seam {seam.name}: focal-point path error{elastic} ({verdict})")
    return finish_figure(path, fig)


def _joint_figure(path: Path, run: SimulationRun, prefix: str, ylabel: str) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for j, ax in enumerate(axes.T.flat):
        ax.plot(run.table["t"], run.table[f"{prefix}{j + 1}"], lw=0.8)
        ax.set_ylabel(f"joint {j + 1}")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{ylabel}, {_label(run)}")
    return finish_figure(path, fig)
