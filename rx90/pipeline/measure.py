"""Stage ``rx90 measure stribeck|excitation|ptp|seam|tap|static-load|poses``: "measured" data from the virtual robot.

The only stage that imports :mod:`rx90.virtual` (DESIGN.md): it builds the virtual robot from the
robot config (this robot drawn around its data sheet, its own MuJoCo plant, the requested hidden
effects with drawn magnitudes), runs the experiment in closed loop and writes what a real robot's
log would hold. Identification, simulation and diagnosis then work on the files alone.

What an engineer plans with the data sheet's model before measuring is done here, with
:mod:`rx90.model` (the virtual robot never imports it): the gravity-neutral base pose and the
plateau budgets of the Stribeck runs, the seam's joint set-points by inverse kinematics (what the
cabinet's interpolator receives) and the controller's forward kinematics of the measured angles.

Outputs in ``out``
------------------
``stribeck.parquet`` (stribeck/1)
    One row per plateau: ``joint``, ``qd`` [rad/s], ``tau`` [N·m], ``qd5``, ``qd6``, ``repeat``,
    ``tau_std`` [N·m], ``temperature`` [°C] (procedure: :mod:`rx90.virtual.experiments`).
``excitation.parquet`` (measurement/1)
    ``t``, ``q1..6`` (resolver), ``tau1..6`` (T^T K_nominal i_measured), ``qr1..6``,
    ``period`` (0..3), ``repeat``, ``temperature1..6``; metadata ``robot``, ``experiment``,
    ``sample_rate_hz`` (250), ``period_s``, ``fourier`` {omega0, harmonics, coefficients}.
``seam_<name>.parquet`` (measurement/1)
    As above without ``period``, plus ``distance``, ``tcp_x/y/z`` (data-sheet fk of the measured q),
    ``path_error_x/y/z`` (seam frame, against the commanded set-points) [m], ``tracker_x/y/z`` and
    ``tracker_error_x/y/z`` (the real arm's focal point, as an external tracker sees it, against the
    seam); metadata ``emergency_stop`` (and ``program`` when a program file ran).
``ptp.parquet`` (measurement/1)
    Point-to-point moves with standstills (:func:`rx90.virtual.experiments.run_point_to_point`):
    ``t``, ``q1..6``, ``tau1..6``, ``qr1..6``, ``temperature1..6``, no ``period`` or ``repeat`` (a
    non-periodic log); metadata ``moves``, ``poses_rad``, ``hold_s``.
``tap.parquet`` (measurement/1)
    An impact test (:func:`rx90.virtual.experiments.run_tap`) at 2 kHz: ``t``, ``q1..6``,
    ``tau1..6``, ``qr1..6`` (the held pose), ``force`` [N] (hammer load cell), ``acc_x..z``
    [m/s²] (head accelerometer, tool axes, referred to the focal point), ``repeat`` (one per
    tap); metadata ``taps`` [{repeat, pose, direction, direction_world, q_pose_rad, peak_force_N (lowered where a
    drive reached its current limit), drives_at_current_limit}], ``hammer``.
``static_load.parquet`` (measurement/1)
    A static load test (:func:`rx90.virtual.experiments.run_static_load`): one row per held state
    (uniform ``t``, ``sample_rate_hz`` one per state), ``q1..6`` (resolvers), ``tau1..6``, ``qr1..6``,
    ``fx..mz`` (load cell, world axes at the focal point [N, N·m]), ``r1_x..r3_z`` (laser tracker,
    three reflectors on the head, world [m]), ``pose``, ``axis``, ``sign``, ``reference_row`` (the
    unloaded state a load is measured against); metadata ``poses_rad``, ``axes``, ``wrenches``,
    ``cycle``, ``timing_s``, ``noise``.
``poses.parquet`` (measurement/1)
    Laser-tracker poses for a kinematic calibration (:func:`rx90.virtual.experiments.run_tracker_poses`):
    one row per held pose, ``t``, ``q1..6`` (resolvers), ``tau1..6``, ``qr1..6``, ``tracker_x/y/z``
    (the focal point in the tracker's frame [m]), ``pose``; metadata ``poses_rad``, ``nests``
    (world positions of the cell's reference nests and their readings), ``noise``, ``timing_s``.
``<measurement>.truth.json``
    The hidden truth for scoring tests only: truth parameters by name, friction, effects and their
    settings, seed. The measurement file itself never records it, nor which effects were on
    (its provenance arguments hold the experiment settings and the seed only).

Same robot config, experiment settings, effects and seed give the same numbers (and, with
``SOURCE_DATE_EPOCH`` set, byte-identical files).

Public API
----------
``run_measure_stribeck(*, robot, out, effects=None, seed=0, quick=False, repeats=None,
velocities=None, warmup_cycles=None, force=False, command=..., progress=None) -> MeasureResult``;
``run_measure_excitation(*, robot, out, trajectory=None, effects=None, seed=0, repeats=8,
force=False, command=..., progress=None) -> MeasureResult``;
``run_measure_seam(*, robot, seam, out, effects=None, seed=0, speed=None, radius=None,
force=False, command=..., progress=None) -> MeasureResult``; ``list_effects() -> list[dict]``;
``run_measure_ptp(*, robot, out, moves=16, effects=None, seed=0, force=False, command=..., progress=None)``,
``run_measure_tap(*, robot, out, effects=None, seed=0, quick=False, force=False, command=...,
progress=None) -> MeasureResult``; ``run_measure_static_load`` (the same arguments), ``static_load_plan``; ``MeasureResult`` (``measurement_path``, ``truth_path``,
``summary``, ``skipped``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, load_table, save_json, save_table
from rx90.config import Body, load_robot_config, load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam.cartesian import joint_reference
from rx90.model.arm.robot import Robot, extra_mass_body, load_robot
from rx90.model.seam.geometry import seam_path, seam_start
from rx90.pipeline.models import load_program
from rx90.virtual.effects import CATALOGUE, VirtualRobot, parse_effects
from rx90.virtual.robot import ROBOT_SEED
from rx90.virtual.experiments import (
    DEFAULT_OFFSET,
    ExcitationReference,
    PlateauGroup,
    PointToPointSettings,
    STATIC_AXES,
    SeamPlan,
    StaticLoadPlan,
    StaticLoadSettings,
    StribeckSettings,
    TapSettings,
    TrackerPoseSettings,
    run_excitation,
    run_point_to_point,
    run_seam,
    run_static_load,
    run_stribeck,
    run_tap,
    run_tracker_poses,
)
from rx90.schemas import MEASUREMENT, STRIBECK, TRAJECTORY, TRUTH

N_JOINTS = 6


Progress = Callable[[str], None] | None


@dataclass
class MeasureResult:
    """What a measure stage wrote: the measurement, its truth sidecar and a short summary."""

    measurement_path: Path
    truth_path: Path
    summary: dict
    skipped: bool = False
    table: object = field(default=None, repr=False)


def list_effects() -> list[dict]:
    """The hidden-effect catalogue: name, default magnitude, unit, what VALUE sets, mechanism."""
    return [spec.as_dict() for spec in CATALOGUE.values()]


def truth_path_for(measurement: Path) -> Path:
    """``<dir>/<stem>.truth.json`` next to ``<dir>/<stem>.parquet``."""
    measurement = Path(measurement)
    return measurement.with_name(measurement.stem + ".truth.json")


def robot_seed_of(robot_path: Path, robot_seed: int | None = None) -> int:
    """Which virtual robot a measurement draws: ``robot_seed`` (``--robot-seed``), else the config's
    ``virtual.robot_seed``, else the demo's robot (:data:`rx90.virtual.robot.ROBOT_SEED`)."""
    if robot_seed is not None:
        if int(robot_seed) < 0:
            raise Rx90Error(f"the robot seed must be >= 0, got {robot_seed}", field="robot_seed")
        return int(robot_seed)
    config = load_robot_config(Path(robot_path))
    if config.virtual is not None and config.virtual.robot_seed is not None:
        return int(config.virtual.robot_seed)
    return ROBOT_SEED


def _virtual(robot_path: Path, effects, seed: int, robot_seed: int,
             accelerometer: bool = False, test_mass: Body | None = None) -> tuple[VirtualRobot, Robot]:
    """The virtual robot ``robot_seed`` and the data sheet's model (for planning) from one robot config;
    ``test_mass`` clamped to its head (:func:`rx90.model.arm.robot.extra_mass_body`)."""
    nominal = load_robot(Path(robot_path))
    clamped = None
    if test_mass is not None:
        clamped = (float(test_mass.mass), np.asarray(test_mass.com, float), test_mass.inertia.matrix())
    return VirtualRobot(nominal.config, effects, seed=int(seed), robot_seed=int(robot_seed),
                        accelerometer=accelerometer, test_mass=clamped), nominal


def clamped_test_mass(robot_path: Path, mass: float | None, com=None) -> Body | None:
    """The test mass an excitation is run with (``--test-mass KG [--test-mass-com X,Y,Z]``): None
    without a mass; its centre defaults to the payload's (the block strapped to the laser head),
    the flange's origin without a payload. Checked before anything runs."""
    if mass is None:
        return None
    if com is None:
        payload = load_robot_config(Path(robot_path)).tool.payload
        com = [0.0, 0.0, 0.0] if payload is None else list(payload.com)
    return extra_mass_body(mass, com)


# --------------------------------------------------------------------------------------------
# planning with the data sheet's model (what the engineer computes before measuring)


def neutral_pose(robot: Robot, joints=(1, 2, 4), q_start=None, iterations: int = 20) -> np.ndarray:
    """Pose near ``q_start`` (default the candle q = 0) where g + spring vanish on ``joints`` (0-based).

    Newton iterations with a finite-difference Jacobian on the given robot (the nominal model:
    the engineer plans with what is known).
    """
    q = np.zeros(N_JOINTS) if q_start is None else np.array(q_start, float)
    joints = list(joints)

    def holding(x):
        return robot.holding_torque(x)[joints]

    for _ in range(iterations):
        residual = holding(q)
        if np.max(np.abs(residual)) < 1e-9:
            break
        J = np.empty((len(joints), len(joints)))
        for k, j in enumerate(joints):
            step = np.zeros(N_JOINTS)
            step[j] = 1e-6
            J[:, k] = (holding(q + step) - residual) / 1e-6
        try:
            delta = np.linalg.solve(J, -residual)
        except np.linalg.LinAlgError:
            break
        q[joints] += np.clip(delta, -0.2, 0.2)
    return q


#: Preferred half travel of a sweep about the base pose [rad] (within the limits minus a margin,
#: and shortened where the nominal gravity + spring torque would load a joint too much).
_HALF_TRAVEL = (2.6, 1.2, 1.2, 4.0, 1.6, 1.6)
_LIMIT_MARGIN = 0.15  # rad
_TORQUE_SHARE = 0.35  # of T_max for the plateau acceleration
_GRAVITY_SHARE_MOVING = 0.6  # of T_max for gravity and spring over the sweep, moving joints
_GRAVITY_SHARE_HELD = 0.7  # the same for the joints held still
_TOTAL_SHARE = 0.9  # gravity + inertial torque of any joint


def _gravity_limited_travel(robot: Robot, centre: np.ndarray, direction: np.ndarray, half: float) -> float:
    """Largest half travel <= ``half`` over which the nominal gravity + spring torque stays within
    60 % of T_max on the moving joints and 70 % on the held ones (joint 3 about the upright
    forearm: ~0.9 rad; joint 2 is limited by joint 3's holding torque: ~1.1 rad)."""
    limit = np.where(direction != 0, _GRAVITY_SHARE_MOVING, _GRAVITY_SHARE_HELD) * robot.max_joint_torque
    for s in np.linspace(0.0, half, 61)[1:]:
        for sign in (1.0, -1.0):
            if np.any(np.abs(robot.holding_torque(centre + sign * s * direction)) > limit):
                return float(s - half / 60.0)
    return float(half)


def _sweep_gravity(robot: Robot, centre: np.ndarray, direction: np.ndarray, half: float) -> np.ndarray:
    """Largest |gravity + spring| per joint over the sweep [N·m] (nominal model)."""
    return np.max([np.abs(robot.holding_torque(centre + s * direction)) for s in np.linspace(-half, half, 41)], axis=0)


def plateau_groups(robot: Robot, centre: np.ndarray, settings: StribeckSettings) -> list[PlateauGroup]:
    """Joints 1-4 alone, then the wrist combinations of thesis (3.53) (or joints 5, 6 alone)."""
    lim = robot.config.limits
    q_min, q_max = np.asarray(lim.q_min), np.asarray(lim.q_max)
    qd_max, qdd_max = np.asarray(lim.qd_max), np.asarray(lim.qdd_max)
    directions = []
    for j in range(4):
        d = np.zeros(N_JOINTS)
        d[j] = 1.0
        directions.append((f"joint{j + 1}", d))
    if robot.friction.coupled:
        directions.append(("wrist q6=-q5", np.array([0, 0, 0, 0, 1.0, -1.0])))
        directions.append(("wrist q6=+q5", np.array([0, 0, 0, 0, 1.0, 1.0])))
    else:
        for j in (4, 5):
            d = np.zeros(N_JOINTS)
            d[j] = 1.0
            directions.append((f"joint{j + 1}", d))
    groups = []
    wrist_cap = math.inf
    for name, d in directions:
        moving = np.flatnonzero(d)
        room = min(min(q_max[j] - centre[j], centre[j] - q_min[j]) - _LIMIT_MARGIN for j in moving)
        half = _gravity_limited_travel(robot, centre, d, min(min(_HALF_TRAVEL[j] for j in moving), room))
        if half <= 0.05:
            raise Rx90Error(f"{name}: no room to sweep about the base pose", field="limits")
        # acceleration: the joint limit, and an inertial torque M^N(centre) d a of the nominal
        # model within 35 % of every joint's T_max and within 90 % together with the sweep's
        # gravity (joint 2 at the candle: ~3 rad/s²)
        inertial = np.abs(robot.mass_matrix(centre) @ d)
        T_max = robot.max_joint_torque
        room_torque = np.minimum(_TORQUE_SHARE * T_max, _TOTAL_SHARE * T_max - _sweep_gravity(robot, centre, d, half))
        budget = np.maximum(room_torque, 0.05 * T_max) / np.maximum(inertial, 1e-12)
        a = float(min(min(qdd_max[j] for j in moving), budget.min()))
        t_min = 2.0 * settings.settle_s + settings.min_window_s
        # 2 v²/a + v t_min <= 2 half (ramped-sine acceleration at peak a)
        travel_cap = (-t_min + math.sqrt(t_min**2 + 16.0 * half / a)) * a / 4.0
        cap = min(settings.v_max, 0.9 * float(min(qd_max[j] for j in moving)), travel_cap)
        groups.append(PlateauGroup(name, d, centre.copy(), half, a, cap))
        if name.startswith("wrist"):
            wrist_cap = min(wrist_cap, cap)
    # both wrist combinations at the same velocities (thesis 3.53 pairs them per velocity)
    return [replace(g, velocity_cap=wrist_cap) if g.name.startswith("wrist") else g for g in groups]


def seam_plan(nominal: Robot, seam, *, speed: float | None = None, radius: float | None = None) -> SeamPlan:
    """The seam's 250 Hz joint set-points by the data sheet's inverse kinematics, and its path."""
    from rx90.virtual.experiments import SETPOINT_RATE_HZ

    if abs(float(seam.rate_hz) - SETPOINT_RATE_HZ) > 1e-9:
        raise Rx90Error(f"the seam must be sampled at the controller's {SETPOINT_RATE_HZ:g} Hz, "
                        f"got {seam.rate_hz:g} Hz", file=seam.source, field="rate_hz")
    sp = seam_path(seam, speed=speed, radius=radius)
    path = sp.path
    q_ref, qd_ref = joint_reference(nominal, path, q_start=seam_start(nominal, seam, path))
    meta = {"seam": seam.name, "speed_m_per_s": sp.speed, "radius_m": sp.radius, "orientation": seam.orientation,
            "tolerance_m": {"lateral": seam.tolerance.lateral, "vertical": seam.tolerance.vertical}}
    return SeamPlan(t=path.t, q_ref=q_ref, qd_ref=qd_ref, reference_point=path.T_world_tcp[:, :3, 3],
                    R_world_seam=sp.R_world_seam, distance=path.distance, meta=meta,
                    controller_fk=lambda q: nominal.fk(q)[:, :3, 3])


def _up_to_date(measurement: Path, inputs, configs, arguments, effects: dict, seed: int) -> dict | None:
    """The stored summary when the measurement and its truth match these inputs, else None."""
    truth = truth_path_for(measurement)
    if not (measurement.exists() and truth.exists()):
        return None
    if not is_up_to_date(measurement, inputs, configs, arguments):
        return None
    try:
        document = load_json(truth, TRUTH.id)
    except Rx90Error:
        return None
    if document.get("requested_effects") != effects or document.get("seed") != seed:
        return None
    return document.get("summary")


def _stored(measurement: Path, robot: Path, arguments: dict, effects: dict, seed: int) -> MeasureResult | None:
    """The stored result of an experiment that reads only the robot config, when it is up to date."""
    summary = _up_to_date(measurement, [], [robot], arguments, effects, seed)
    return None if summary is None else MeasureResult(measurement, truth_path_for(measurement), summary, skipped=True)


def _write(measurement: Path, table, schema: str, command: str, arguments: dict, inputs, configs, extra: dict,
           virtual: VirtualRobot, seed: int, summary: dict, truth_extra: dict | None = None) -> Path:
    # which robot it was measured on (a seed, as a robot's serial number), never its truth
    extra = {**extra, "robot_seed": int(virtual.robot.seed)}
    provenance = Provenance.new(schema, command, arguments, inputs=inputs, configs=configs, extra=extra)
    truth = truth_path_for(measurement)
    record = virtual.truth_record()
    stored = {k: v for k, v in summary.items() if k != "wall_s"}  # the wall time is not reproducible
    record.update(seed=seed, measurement=measurement.name, experiment=extra.get("experiment"), summary=stored)
    record.update(truth_extra or {})
    truth_provenance = Provenance.new(TRUTH.id, command, arguments, inputs=inputs, configs=configs,
                                      extra={"robot": virtual.name, "measurement": measurement.name})
    measurement.parent.mkdir(parents=True, exist_ok=True)
    save_json(truth, record, truth_provenance)  # the truth first, the measurement last (marks completion)
    save_table(measurement, table, provenance)
    return truth


def _effects_summary(virtual: VirtualRobot) -> dict:
    """The drawn (or given) magnitudes of the effects that are on."""
    return dict(virtual.effects)


def run_measure_stribeck(
    *,
    robot: Path,
    out: Path,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    quick: bool = False,
    repeats: int | None = None,
    velocities: int | None = None,
    warmup_cycles: int | None = None,
    force: bool = False,
    command: str = "rx90 measure stribeck",
    progress: Progress = None,
) -> MeasureResult:
    """Stribeck plateaus on the virtual robot (thesis 3.2.2, 3.53) -> ``out/stribeck.parquet``.

    ``quick``: 12 velocities, one series, one warm-up cycle (tests); ``repeats``, ``velocities``,
    ``warmup_cycles`` override (defaults 3, 20, 5).
    """
    robot, out = Path(robot), Path(out)
    effects = parse_effects(effects)
    settings = StribeckSettings.quick() if quick else StribeckSettings()
    overrides = {k: v for k, v in (("repeats", repeats), ("velocities", velocities), ("warmup_cycles", warmup_cycles))
                 if v is not None}
    if overrides:
        settings = replace(settings, **{k: int(v) for k, v in overrides.items()})
    settings.check()
    measurement = out / "stribeck.parquet"
    arguments = {"experiment": "stribeck", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "velocities": settings.velocities,
                 "repeats": settings.repeats, "warmup_cycles": settings.warmup_cycles, "window_s": settings.window_s}
    if not force:
        summary = _up_to_date(measurement, [], [robot], arguments, effects, int(seed))
        if summary is not None:
            return MeasureResult(measurement, truth_path_for(measurement), summary, skipped=True)
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"])
    centre = neutral_pose(nominal, joints=(1, 2, 4))
    groups = plateau_groups(nominal, centre, settings)
    start = time.perf_counter()
    result = run_stribeck(virtual, centre=centre, groups=groups, settings=settings, seed=int(seed), progress=progress)
    elapsed = time.perf_counter() - start
    table = result.table
    extra = {
        "robot": nominal.name,
        "experiment": "stribeck",
        "base_pose_rad": result.base_pose.tolist(),
        "groups": [{"name": g.name, "direction": g.direction.tolist(), "half_travel_rad": g.half_travel,
                    "acceleration_rad_s2": g.acceleration, "max_velocity_rad_s": g.velocity_cap}
                   for g in result.groups],
        "ended_early": result.ended,
        "procedure": "warm-up, then per joint (1-4) and wrist combination (thesis 3.53) constant-velocity plateaus "
                     "of a trapezoidal profile in both directions, centred on the gravity-neutral pose; tau = mean "
                     "torque over the window minus the mean of both directions (position-dependent torques "
                     "removed); wrist q6 = -q5 rows: model c's held torque made equal at all velocities",
        "settings": {"velocities": settings.velocities, "v_min": settings.v_min, "v_max": settings.v_max,
                     "repeats": settings.repeats, "warmup_cycles": settings.warmup_cycles,
                     "settle_s": settings.settle_s, "window_s": settings.window_s},
    }
    summary = {
        "experiment": "stribeck",
        "measurement": str(measurement),
        "truth": str(truth_path_for(measurement)),
        "plateaus": int(len(table)),
        "repeats": settings.repeats,
        "velocities": settings.velocities,
        "simulated_s": round(result.simulated_s, 3),
        "wall_s": round(elapsed, 2),
        "effects": _effects_summary(virtual),
        "seed": int(seed),
        "temperature_range_degC": [float(table["temperature"].min()), float(table["temperature"].max())],
        "adapted": _stribeck_choices(result),
    }
    _write(measurement, table, STRIBECK.id, command, arguments, [], [robot], extra, virtual, int(seed), summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


def _margins(nominal: Robot, table, speeds: bool = True) -> dict:
    """How close the run came to the robot's limits (the data sheet's): per joint the peak |tau| of the log
    over T_max and (``speeds``: a moving reference) the peak set-point speed over qd_max, and the joints
    above 90 % of either."""
    torque = np.abs(table[[f"tau{j}" for j in range(1, 7)]].to_numpy()).max(axis=0) / nominal.max_joint_torque
    out = {"peak_torque_share": [round(float(x), 3) for x in torque]}
    share = torque
    if speeds:
        t = table["t"].to_numpy()
        q_ref = table[[f"qr{j}" for j in range(1, 7)]].to_numpy()
        speed = np.abs(np.gradient(q_ref, t, axis=0)).max(axis=0) / np.asarray(nominal.config.limits.qd_max, float)
        out["peak_speed_share"] = [round(float(x), 3) for x in speed]
        share = np.maximum(torque, speed)
    out["joints_above_90_percent"] = [j + 1 for j in range(N_JOINTS) if share[j] > 0.9]
    return out


def _check_plan_speeds(nominal: Robot, t: np.ndarray, q_ref: np.ndarray, what: str, field: str, speed=None) -> None:
    """Refuse a plan whose set-points exceed a joint's qd_max (the data sheet's), naming the speed that fits."""
    peak = np.abs(np.gradient(q_ref, t, axis=0)).max(axis=0) / np.asarray(nominal.config.limits.qd_max, float)
    j = int(np.argmax(peak))
    if peak[j] > 1.0:
        hint = f"; at most {speed / peak[j] * 1e3:.0f} mm/s fits" if speed else ""
        raise Rx90Error(f"{what}: joint {j + 1} would need {peak[j]:.0%} of its maximum speed{hint}", field=field)


def _stribeck_choices(result) -> dict:
    """What the Stribeck plan chose per group (planned on the data sheet's limits: travel within the joint
    limits, acceleration within the torque shares, fastest plateau within 90 % of qd_max and the travel)
    and where a series ended early on this arm (a drive at its current limit, a following-error stop)."""
    groups = {g.name: {"max_velocity_rad_s": round(g.velocity_cap, 4), "acceleration_rad_s2": round(g.acceleration, 3),
                       "half_travel_rad": round(g.half_travel, 3)} for g in result.groups}
    for name, end in result.ended.items():
        groups[name].update(ended_at_rad_s=round(end["fastest_rad_s"], 4), because=end["why"])
    text = "; ".join(f"{name} up to {g.get('ended_at_rad_s', g['max_velocity_rad_s']):.3g} rad/s"
                     + (f" ({g['because']})" if "because" in g else "") for name, g in groups.items())
    return {"groups": groups, "text": text}


def _trajectory(path: Path | None, nominal) -> ExcitationReference:
    if path is None:
        return ExcitationReference.default(nominal.config)
    columns = ["t", *(f"q{j}" for j in range(1, 7))]
    df, provenance = load_table(path, TRAJECTORY.id, required_columns=columns,
                                numeric_columns=columns + [f"qd{j}" for j in range(1, 7)])
    robot_name = provenance.extra.get("robot")
    if robot_name is not None and robot_name != nominal.name:
        raise Rx90Error(f"trajectory designed for robot {robot_name!r}, not {nominal.name!r}", file=path, field="robot")
    reference = ExcitationReference.from_table(df, provenance.extra, source=str(path))
    lim = nominal.config.limits
    lo, hi = np.asarray(lim.q_min), np.asarray(lim.q_max)
    bad = np.argwhere((reference.q < lo) | (reference.q > hi))
    if bad.size:
        k, j = (int(v) for v in bad[0])
        raise Rx90Error(f"set-point {k} (t = {reference.t[k]:.3f} s): joint {j + 1} outside its limits", file=path,
                        field=f"q{j + 1}")
    return reference


LOG_DECIMATION = ("q sampled at the 250 Hz set-point instants; tau = the cabinet's anti-alias mean of the 16 current "
                  "samples of the 4 ms window around each instant x T^T K_nominal")


def _log_extra(nominal: Robot, meta: dict) -> dict:
    """The metadata of a 250 Hz log (excitation, point-to-point): the robot, the experiment's, the decimation."""
    return {"robot": nominal.name, **meta, "decimation": LOG_DECIMATION}


def _log_summary(experiment: str, measurement: Path, table, virtual: VirtualRobot, seed: int, simulated_s: float,
                 elapsed: float, **fields) -> dict:
    """The summary every measurement shares, with the experiment's own ``fields`` after its sample count."""
    return {"experiment": experiment, "measurement": str(measurement), "truth": str(truth_path_for(measurement)),
            "samples": int(len(table)), **fields, "simulated_s": round(simulated_s, 3), "wall_s": round(elapsed, 2),
            "effects": _effects_summary(virtual), "seed": int(seed)}


def run_measure_excitation(
    *,
    robot: Path,
    out: Path,
    trajectory: Path | None = None,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    repeats: int = 8,
    slowed: float | None = None,
    test_mass: float | None = None,
    test_mass_com=None,
    force: bool = False,
    command: str = "rx90 measure excitation",
    progress: Progress = None,
) -> MeasureResult:
    """An excitation trajectory (trajectory/1, or the default) run ``repeats`` times -> ``out/excitation.parquet``.

    ``slowed``: run it that many times slower (:meth:`ExcitationReference.slowed`; a diagnosis run on the
    baseline's factor). Without it the experiment fits the trajectory to the robot in front of it (issue
    29 item 4, :func:`rx90.virtual.experiments.run_excitation`): a robot that cannot follow it (an
    emergency stop) runs it slower, and the summary's ``slowed`` and ``adapted`` say what it chose and why.
    ``test_mass`` [kg] (centre ``test_mass_com`` [m], flange frame, default the payload's): a known mass
    clamped to the head for this run (thesis 4.4.4); the log's metadata carries it (``test_mass``), and
    ``rx90 diagnose`` adds it to the model's link 6 for this log."""
    robot, out = Path(robot), Path(out)
    effects = parse_effects(effects)
    clamped = clamped_test_mass(robot, test_mass, test_mass_com)
    if int(repeats) < 1:
        raise Rx90Error(f"need at least one repeat, got {repeats}", field="repeats")
    if slowed is not None and not (np.isfinite(float(slowed)) and float(slowed) >= 1.0):
        raise Rx90Error(f"--slowed must be a factor >= 1, got {slowed}", field="--slowed")
    measurement = out / "excitation.parquet"
    inputs = [Path(trajectory)] if trajectory is not None else []
    arguments = {"experiment": "excitation", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "repeats": int(repeats),
                 "trajectory": None if trajectory is None else str(trajectory)}
    if slowed is not None:
        arguments["slowed"] = float(slowed)
    if clamped is not None:
        arguments["test_mass"] = clamped.model_dump()
    if not force:
        summary = _up_to_date(measurement, inputs, [robot], arguments, effects, int(seed))
        if summary is not None:
            return MeasureResult(measurement, truth_path_for(measurement), summary, skipped=True)
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"], test_mass=clamped)
    reference = _trajectory(None if trajectory is None else Path(trajectory), nominal)
    start = time.perf_counter()
    result = run_excitation(virtual, reference, repeats=int(repeats), seed=int(seed), progress=progress,
                            slowed=None if slowed is None else float(slowed))
    elapsed = time.perf_counter() - start
    factor, stops = result.meta["slowed"], result.meta["stops"]
    extra = _log_extra(nominal, result.meta)
    if clamped is not None:
        extra["test_mass"] = clamped.model_dump()
    table = result.table
    summary = {
        **_log_summary("excitation", measurement, table, virtual, seed, result.simulated_s, elapsed,
                       repeats=int(repeats), periods=reference.n_periods, period_s=reference.period * factor,
                       trajectory=reference.source),
        "slowed": factor,
        **({"test_mass": clamped.model_dump()} if clamped is not None else {}),
        **({"adapted": {"slowed": factor, "text": f"excitation run x{factor:.3g} slower (speeds / {factor:.3g}, "
                                                  f"accelerations / {factor**2:.3g}): " + "; ".join(stops)}}
           if stops else {}),
        "margins": _margins(nominal, table),
        "rms_tracking_error_rad": np.sqrt(np.mean((table[[f"qr{j}" for j in range(1, 7)]].to_numpy()
                                                   - table[[f"q{j}" for j in range(1, 7)]].to_numpy()) ** 2,
                                                  axis=0)).tolist(),
    }
    _write(measurement, table, MEASUREMENT.id, command, arguments, inputs, [robot], extra, virtual, int(seed),
           summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


def _ptp_poses(nominal: Robot, settings: PointToPointSettings, seed: int) -> np.ndarray:
    """The start (the excitation's offset pose) and ``settings.moves`` poses drawn (seeded) within
    ``span`` of each joint's range about it, kept off the limits by the sweeps' margin and redrawn
    where the data sheet's gravity + spring torque would load a held joint beyond its share of T_max."""
    lim = nominal.config.limits
    lo, hi = np.asarray(lim.q_min, float) + _LIMIT_MARGIN, np.asarray(lim.q_max, float) - _LIMIT_MARGIN
    centre = np.clip(np.asarray(DEFAULT_OFFSET, float), lo, hi)
    half = 0.5 * settings.span * (hi - lo)
    limit = _GRAVITY_SHARE_HELD * nominal.max_joint_torque
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 23]))
    poses = [centre]
    while len(poses) <= settings.moves:
        for _ in range(200):
            pose = np.clip(centre + rng.uniform(-1.0, 1.0, N_JOINTS) * half, lo, hi)
            if np.all(np.abs(nominal.holding_torque(pose)) <= limit):
                break
        else:
            raise Rx90Error(f"no pose within {settings.span:g} of the joint ranges keeps gravity and the spring below "
                            f"{_GRAVITY_SHARE_HELD:g} T_max in 200 draws", field="moves")
        poses.append(pose)
    return np.array(poses)


def run_measure_ptp(
    *,
    robot: Path,
    out: Path,
    moves: int = 16,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    force: bool = False,
    command: str = "rx90 measure ptp",
    progress: Progress = None,
) -> MeasureResult:
    """Point-to-point moves between drawn poses with standstills (a non-periodic log, issue #15) ->
    ``out/ptp.parquet``: what a production program's log gives, identified like any imported log."""
    robot, out = Path(robot), Path(out)
    effects = parse_effects(effects)
    settings = PointToPointSettings(moves=int(moves))
    settings.check()
    measurement = out / "ptp.parquet"
    arguments = {"experiment": "point_to_point", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "moves": int(moves)}
    if not force:
        summary = _up_to_date(measurement, [], [robot], arguments, effects, int(seed))
        if summary is not None:
            return MeasureResult(measurement, truth_path_for(measurement), summary, skipped=True)
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"])
    if progress is not None:
        progress(f"{moves} point-to-point moves")
    start = time.perf_counter()
    result = run_point_to_point(virtual, settings, _ptp_poses(nominal, settings, int(seed)), seed=int(seed))
    elapsed = time.perf_counter() - start
    extra = _log_extra(nominal, result.meta)
    table = result.table
    summary = _log_summary("point_to_point", measurement, table, virtual, seed, result.simulated_s, elapsed,
                           moves=int(moves))
    _write(measurement, table, MEASUREMENT.id, command, arguments, [], [robot], extra, virtual, int(seed), summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


def run_measure_seam(
    *,
    robot: Path,
    seam: Path,
    out: Path,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    speed: float | None = None,
    radius: float | None = None,
    program: Path | None = None,
    force: bool = False,
    command: str = "rx90 measure seam",
    progress: Progress = None,
) -> MeasureResult:
    """Weld a seam file on the virtual robot -> ``out/seam_<name>.parquet`` with the measured TCP path.

    ``speed`` [m/s] and ``radius`` [m] override the seam's. ``program``: a program/1 file for this
    seam at this speed (e.g. ``rx90 compensate``'s) that the cabinet runs instead of the seam's
    joint path. An emergency stop is not an error: the file ends at the stop and its metadata and
    the summary report it. The summary (and the truth sidecar) give the true focal point's peak
    error, as a laser tracker sees it (:func:`true_path_error`): ``true_max_abs_error_y_mm``,
    ``true_max_abs_error_z_mm``; and ``true_data_sheet_kinematics_max_abs_error_y_mm`` / ``_z_mm``: the
    true link angles through the data sheet's kinematics instead of this robot's (located the same
    way), what is left when the drawn kinematic errors are taken out — the part a dynamic model
    with the data sheet's geometry can predict and compensate.
    """
    robot, seam, out = Path(robot), Path(seam), Path(out)
    effects = parse_effects(effects)
    seam_config = load_seam_config(seam)
    measurement = out / f"seam_{seam_config.name}.parquet"
    arguments = {"experiment": "seam", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "speed": speed, "radius": radius}
    inputs = [seam] + ([Path(program)] if program is not None else [])
    if program is not None:
        arguments["program"] = True
    if not force:
        summary = _up_to_date(measurement, inputs, [robot], arguments, effects, int(seed))
        if summary is not None:
            return MeasureResult(measurement, truth_path_for(measurement), summary, skipped=True)
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"])
    plan = seam_plan(nominal, seam_config, speed=speed, radius=radius)
    _check_plan_speeds(nominal, plan.t, plan.q_ref, f"seam {seam_config.name}", "speed", plan.meta["speed_m_per_s"])
    if program is not None:
        q_program, qd_program, _ = load_program(program, seam_config.name, plan.t)
        plan = replace(plan, q_ref=q_program, qd_ref=qd_program, meta={**plan.meta, "program": Path(program).name})
    start = time.perf_counter()
    result = run_seam(virtual, plan, seed=int(seed))
    elapsed = time.perf_counter() - start
    if progress is not None:
        progress(f"seam {seam_config.name}")
    table = result.table
    extra = {"robot": nominal.name, **result.meta}
    error = table[["path_error_y", "path_error_z"]].to_numpy()
    summary = {
        "experiment": "seam",
        "seam": seam_config.name,
        "measurement": str(measurement),
        "truth": str(truth_path_for(measurement)),
        "samples": int(len(table)),
        "simulated_s": round(result.simulated_s, 3),
        "wall_s": round(elapsed, 2),
        "emergency_stop": result.emergency_stop,
        "margins": _margins(nominal, table),
        "max_abs_path_error_mm": {"lateral": float(np.max(np.abs(error[:, 0])) * 1e3),
                                  "vertical": float(np.max(np.abs(error[:, 1])) * 1e3)},
        **true_seam_errors(plan, result),
        "program": None if program is None else str(program),
        "effects": _effects_summary(virtual),
        "seed": int(seed),
    }
    _write(measurement, table, MEASUREMENT.id, command, arguments, inputs, [robot], extra, virtual, int(seed),
           summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


def true_path_error(table) -> tuple[np.ndarray, np.ndarray]:
    """The true focal point's path error (n, 3) [m] in the seam frame, as the verdict counts it, and the
    start-point offset (3,) [m] taken out.

    The tracker's view (``tracker_error_x..z``: this robot's own kinematics at its true link angles
    against the seam, :func:`rx90.virtual.experiments.run_seam`) less what locating the workpiece
    removes: its value at the first sample, where the robot rests on the start point (touch-sensing
    the workpiece there measures exactly this offset; DESIGN "Seam frame").
    """
    tracker = table[[f"tracker_error_{axis}" for axis in "xyz"]].to_numpy(float)
    return tracker - tracker[0], tracker[0].copy()


def true_seam_errors(plan: SeamPlan, result) -> dict:
    """The true focal point's peaks [mm] of a seam run (summary and truth sidecar keys).

    ``true_max_abs_error_y_mm``, ``_z_mm``: the tracker's view located at the start point
    (:func:`true_path_error`), with ``true_start_offset_mm`` (x, y, z) taken out;
    ``true_data_sheet_kinematics_max_abs_error_y_mm``, ``_z_mm``: the same true link angles through
    the data sheet's kinematics (``plan.controller_fk``) instead of this robot's, located the same
    way: what is left when the drawn kinematic errors are taken out, the part a dynamic model with
    the data sheet's geometry can predict and compensate (truth only: it needs the true link angles).
    """
    table = result.table
    n = len(table)
    true_error, start_offset = true_path_error(table)
    data_sheet = np.einsum("nji,nj->ni", plan.R_world_seam[:n], plan.controller_fk(result.link_angles) - plan.reference_point[:n])
    data_sheet -= data_sheet[0]
    peak = lambda e, k: float(np.max(np.abs(e[:, k])) * 1e3)  # noqa: E731
    return {"true_max_abs_error_y_mm": peak(true_error, 1), "true_max_abs_error_z_mm": peak(true_error, 2),
            "true_start_offset_mm": (start_offset * 1e3).tolist(),
            "true_data_sheet_kinematics_max_abs_error_y_mm": peak(data_sheet, 1),
            "true_data_sheet_kinematics_max_abs_error_z_mm": peak(data_sheet, 2)}


def run_measure_tap(
    *,
    robot: Path,
    out: Path,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    quick: bool = False,
    force: bool = False,
    command: str = "rx90 measure tap",
    progress: Progress = None,
) -> MeasureResult:
    """Impact test of the held welding head (joint flexibility) -> ``out/tap.parquet``.

    Two poses (the candle and a welding pose) struck along world x, y and z; ``quick``: the welding
    pose along y (rings joints 1 and 4) and z (joints 2 and 3) with shorter records (tests).
    """
    robot, out = Path(robot), Path(out)
    effects = parse_effects(effects)
    measurement = out / "tap.parquet"
    arguments = {"experiment": "tap", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "quick": bool(quick)}
    stored = None if force else _stored(measurement, robot, arguments, effects, int(seed))
    if stored is not None:
        return stored
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"], accelerometer=True)
    settings = TapSettings().quick() if quick else TapSettings()
    start = time.perf_counter()
    result = run_tap(virtual, settings, seed=int(seed), progress=progress)
    elapsed = time.perf_counter() - start
    table = result.table
    summary = _log_summary("tap", measurement, table, virtual, int(seed), result.simulated_s, elapsed,
                           taps=len(result.meta["taps"]), margins=_margins(nominal, table, speeds=False))
    extra = {"robot": nominal.name, **result.meta}
    _write(measurement, table, MEASUREMENT.id, command, arguments, [], [robot], extra, virtual, int(seed), summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


def static_load_plan(nominal: Robot, settings: StaticLoadSettings) -> StaticLoadPlan:
    """The loads of the static test, planned with the data sheet's model: per pose and axis the unit
    wrench (a world force at the focal point, or a moment about the nominal tool axis), scaled to
    ``force_N``/``moment_Nm`` or lower so that holding the pose under +- the load keeps every drive's
    current within ``current_fraction`` of its limit (i = K^-1 T^-T (h(q) - J^T w), thesis 2.6)."""
    settings = settings.check()
    i_max = settings.current_fraction * np.asarray(nominal.config.drive.max_current, float)
    poses = np.array([np.asarray(p, float) for p in settings.poses])
    wrenches = np.zeros((poses.shape[0], len(settings.axes), 6))
    for p, pose in enumerate(poses):
        R = nominal.fk(pose)[:3, :3]
        J = nominal.jacobian(pose)
        held = np.abs(nominal.current_from_motor_torque(nominal.holding_torque(pose)))
        if np.any(held >= i_max):
            raise Rx90Error(f"static-load pose {p} needs {np.max(held / i_max):.0%} of the allowed current to hold "
                            "without a load", field="poses")
        for a, name in enumerate(settings.axes):
            k = STATIC_AXES.index(name)
            unit = np.zeros(6)
            if k < 3:
                unit[k] = 1.0
                cap = settings.force_N
            else:
                unit[3:] = R[:, k - 3]
                cap = settings.moment_Nm
            per_unit = np.abs(nominal.current_from_motor_torque(J.T @ unit))
            with np.errstate(divide="ignore"):
                room = np.where(per_unit > 0, (i_max - held) / per_unit, np.inf)
            wrenches[p, a] = unit * min(cap, float(room.min()))
    return StaticLoadPlan(poses=poses, wrenches=wrenches, axes=tuple(settings.axes))


def _static_choices(plan: StaticLoadPlan, settings: StaticLoadSettings, load_scale) -> dict:
    """What the static test chose for this robot: per pose the largest force and moment applied, the caps,
    and the factor the loads were lowered by where a drive reached its current limit on the arm."""
    w = np.asarray(plan.wrenches, float) * np.asarray(load_scale, float)[:, None, None]
    force = np.linalg.norm(w[:, :, :3], axis=2).max(axis=1)
    moment = np.linalg.norm(w[:, :, 3:], axis=2).max(axis=1)
    text = [f"pose {p}: up to {force[p]:.0f} N, {moment[p]:.1f} N m" + (f" (lowered to {s:.0%} on the arm)" if s < 1 else "")
            for p, s in enumerate(load_scale)]
    return {"force_cap_N": settings.force_N, "moment_cap_Nm": settings.moment_Nm,
            "current_fraction_planned": settings.current_fraction, "max_force_N": force.tolist(),
            "max_moment_Nm": moment.tolist(), "load_scale": [float(x) for x in load_scale], "text": "; ".join(text)}


def run_measure_static_load(
    *,
    robot: Path,
    out: Path,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    quick: bool = False,
    force: bool = False,
    command: str = "rx90 measure static-load",
    progress: Progress = None,
) -> MeasureResult:
    """Static load test of the held welding head (joint stiffness) -> ``out/static_load.parquet``.

    Three poses (``quick``: the first two, shorter holds), six load axes each (forces along
    the world axes at the focal point, moments about the tool axes), planned with the data sheet's
    model (:func:`static_load_plan`), run by :func:`rx90.virtual.experiments.run_static_load`.
    """
    robot, out = Path(robot), Path(out)
    effects = parse_effects(effects)
    measurement = out / "static_load.parquet"
    arguments = {"experiment": "static_load", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "quick": bool(quick)}
    stored = None if force else _stored(measurement, robot, arguments, effects, int(seed))
    if stored is not None:
        return stored
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"])
    settings = StaticLoadSettings().quick() if quick else StaticLoadSettings()
    plan = static_load_plan(nominal, settings)
    start = time.perf_counter()
    result = run_static_load(virtual, plan, settings, seed=int(seed), progress=progress)
    elapsed = time.perf_counter() - start
    table = result.table
    summary = _log_summary("static_load", measurement, table, virtual, int(seed), result.simulated_s, elapsed,
                           poses=len(plan.poses), loads=int((table["reference_row"] >= 0).sum()),
                           adapted=_static_choices(plan, settings, result.meta["load_scale"]))
    extra = {"robot": nominal.name, **result.meta}
    _write(measurement, table, MEASUREMENT.id, command, arguments, [], [robot], extra, virtual, int(seed), summary)
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)


# --------------------------------------------------------------------------------------------
# laser-tracker poses (kinematic calibration)

#: [est] where the seams lie (configs/seams: workpieces at x 0.35-0.95 m, y -0.41-0.56 m, z 0.30-0.35 m
#: in the base frame): the focal points of the calibration poses are drawn in this box around them
#: [m], with the beam within ``POSE_CONE_RAD`` of straight down and turned about itself by up to
#: ``POSE_TWIST_RAD`` (a wrist spread that separates the tool's offset from the links').
POSE_BOX = ((0.30, 1.00), (-0.60, 0.70), (0.10, 0.60))
POSE_CONE_RAD = math.radians(40.0)
POSE_TWIST_RAD = math.radians(90.0)
#: held poses use at most this share of each drive's current limit on the data sheet's model
POSE_CURRENT_SHARE = 0.8
#: [est] poses of a calibration (``--poses``). With the tracker's noise (13-20 µm per coordinate) the
#: calibrated focal point's own error (its covariance, :func:`rx90.model.arm.calibration.focal_point_std`),
#: located at a seam's start, is about 14 µm from 40 poses and 7 µm from 160 (1/sqrt(poses)); on fleet
#: robots 63293, 64664, 63839 and 2396 (issue 29) 40 -> 160 poses took the tracker view's line error
#: from 52/48/59/60 to 25/28/38/48 µm, 400 poses gave no more. An automated tracker reads a held
#: pose in seconds: 160 poses are a few minutes of cell time.
CALIBRATION_POSES = 160


def tracker_poses_plan(nominal: Robot, n: int, seed: int, box=POSE_BOX) -> np.ndarray:
    """``n`` poses (n, 6) [rad] whose focal points are drawn uniformly in ``box`` with the beam drawn in a
    cone about straight down, solved by the data sheet's inverse kinematics on the seams' branch
    (right shoulder, elbow up, no flip) and kept when within the joint limits (by the sweeps' margin)
    and held by every drive below :data:`POSE_CURRENT_SHARE` of its current limit (g + spring,
    thesis 2.6); redrawn otherwise."""
    lim = nominal.config.limits
    lo, hi = np.asarray(lim.q_min, float) + _LIMIT_MARGIN, np.asarray(lim.q_max, float) - _LIMIT_MARGIN
    i_max = POSE_CURRENT_SHARE * np.asarray(nominal.config.drive.max_current, float)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 29]))
    box = np.asarray(box, float)
    poses = []
    for _ in range(200 * max(n, 1)):
        if len(poses) == n:
            break
        p = box[:, 0] + rng.uniform(0.0, 1.0, 3) * (box[:, 1] - box[:, 0])
        # beam (tool z) within the cone about -z_world, then a turn about the beam
        tilt = POSE_CONE_RAD * math.sqrt(rng.uniform())
        azimuth = rng.uniform(-math.pi, math.pi)
        z = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), -math.cos(tilt)])
        x0 = np.cross([0.0, 1.0, 0.0], z)
        x0 /= np.linalg.norm(x0)
        y0 = np.cross(z, x0)
        twist = rng.uniform(-POSE_TWIST_RAD, POSE_TWIST_RAD)
        x = math.cos(twist) * x0 + math.sin(twist) * y0
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, p
        try:
            solutions = nominal.ik(T)
        except Rx90Error:
            continue
        branch = [s for s in solutions if (s.shoulder, s.elbow, s.wrist) == ("right", "up", "noflip")]
        if not branch:
            continue
        q = np.asarray(branch[0].q, float)
        if np.any(q < lo) or np.any(q > hi):
            continue
        if np.any(np.abs(nominal.current_from_motor_torque(nominal.holding_torque(q))) > i_max):
            continue
        poses.append(q)
    if len(poses) < n:
        raise Rx90Error(f"only {len(poses)} of {n} tracker poses in the seams' box are reachable and held within "
                        f"{POSE_CURRENT_SHARE:.0%} of the current limits", field="poses")
    return np.array(poses)


def run_measure_poses(
    *,
    robot: Path,
    out: Path,
    poses: int = CALIBRATION_POSES,
    effects=None,
    seed: int = 0,
    robot_seed: int | None = None,
    force: bool = False,
    command: str = "rx90 measure poses",
    progress: Progress = None,
) -> MeasureResult:
    """Laser-tracker poses for a kinematic calibration -> ``out/poses.parquet`` (module docstring).

    ``poses`` held poses planned with the data sheet's model (:func:`tracker_poses_plan`), each held at
    rest on the virtual robot and read by a laser tracker (:class:`rx90.virtual.experiments.TrackerPoseSettings`).
    The truth sidecar holds the tracker's true placement (scoring only).
    """
    robot, out = Path(robot), Path(out)
    if int(poses) < 1:
        raise Rx90Error(f"need at least one pose, got {poses}", field="--poses")
    effects = parse_effects(effects)
    measurement = out / "poses.parquet"
    arguments = {"experiment": "poses", "seed": int(seed), "robot_seed": robot_seed_of(robot, robot_seed),
                 "poses": int(poses)}
    stored = None if force else _stored(measurement, robot, arguments, effects, int(seed))
    if stored is not None:
        return stored
    virtual, nominal = _virtual(robot, effects, int(seed), arguments["robot_seed"])
    plan = tracker_poses_plan(nominal, int(poses), int(seed))
    start = time.perf_counter()
    result = run_tracker_poses(virtual, plan, TrackerPoseSettings(), seed=int(seed), progress=progress)
    elapsed = time.perf_counter() - start
    table = result.table
    summary = _log_summary("poses", measurement, table, virtual, int(seed), result.simulated_s, elapsed,
                           poses=int(len(table)), nests=len(result.meta["nests"]["world_m"]),
                           margins=_margins(nominal, table, speeds=False))
    extra = {"robot": nominal.name, **result.meta}
    _write(measurement, table, MEASUREMENT.id, command, arguments, [], [robot], extra, virtual, int(seed), summary,
           truth_extra={"tracker_T_tracker_world": result.T_tracker_world.tolist()})
    return MeasureResult(measurement, truth_path_for(measurement), summary, table=table)
