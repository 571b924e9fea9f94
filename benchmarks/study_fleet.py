"""Fleet study (issue 29): does the demo's claim hold on robots nobody tuned on?

Per robot seed (``--seeds A,B,...``, chosen on the command line after the code is frozen) the demo's
whole flow, as ``make demo`` runs it, on that virtual robot (a copy of ``configs/robots/rx90b.yaml``
with ``virtual.robot_seed: N``; the stages read nothing else of it): ``measure stribeck`` ->
``fit-friction``; ``measure excitation`` (the committed excitation trajectory) -> ``identify`` ->
``validate`` on another excitation; ``measure tap`` and ``measure static-load`` -> ``fit-flexibility``;
two calibration seams and the validation record -> ``fit-tracking`` twice, once on the identified
model and once on the config's priors with their prior elastic joints (the same closed-loop fit on
the same logs: the fair yardstick, so the comparison measures what identifying the dynamics buys);
``CALIBRATION_POSES`` (160) tracker poses (``measure poses``; measured again in a rescore, seconds of
CPU, so a rescore's tracker view uses the current pose count) -> ``fit-kinematics`` twice, each model
calibrating the arm's geometry less its own static sag; then the four seams measured on the robot and predicted by both
fitted models. The hidden effect is the demo's (``elasticity``). The truth sidecars are read only to
score.

Per robot and seam: peak |predicted - measured| of the path error (the larger of lateral and
vertical, :func:`rx90.pipeline.simulate.compare_with_measured`) for the identified model and for the
priors, in two views (issue 29 item 3): the resolver's (the log's motor angles through the data
sheet's geometry, against the prediction's resolver side) and the laser tracker's (the plant's true
focal point, start point located, against the link-side prediction with that model's calibrated
geometry: ``*_true_peak_um``); per robot the validation residual (relative rms per joint, raw), and the identified rotor
inertias and spring (sigma0, k_c) against the robot's truth. Per seam run whether a drive reached its
current limit, in the measured log and in the identified model's verdict (``rx90 simulate``'s
``current_limit``); where the verdict names one, :func:`saturation_scan`: the same verdict at
:data:`SATURATION_SPEEDS_MM_S`, the speed the program would need for the drives to follow it.

One Dask task per robot (a local cluster of ``--workers`` processes, or ``--scheduler ADDR``); each
robot's numbers depend on its seed alone, so 1 and 2 workers give the same table. Writes
``OUT/fleet.parquet`` (one row per robot and seam), ``OUT/study.json``, ``OUT/study.md``,
``OUT/fleet.png`` (the distributions) and, with ``--readme``, the table between
``<!-- fleet-study:begin -->`` and ``<!-- fleet-study:end -->``. ``--records full|short|lean|quick``
(:data:`PROFILES`; ``--quick``: the test's) sets how long each experiment records.

Run: ``python benchmarks/study_fleet.py --seeds 11,12,13 --workers 2 --out artefacts/fleet_study
[--readme docs/fleet.md]`` or ``make fleet-study SEEDS=...``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from rx90.pipeline.measure import CALIBRATION_POSES

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # this checkout's rx90 (the workers inherit the path), not an installed one
    sys.path.insert(0, str(ROOT))
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
TRAJECTORY = ROOT / "configs" / "trajectories" / "rx90b_excitation.parquet"
SEAMS = ("line", "corner_follow", "corner_follow_g2", "corner_fixed")
CALIBRATION = ("calibration", "calibration_gentle")
EFFECTS = "elasticity"  # the demo's plant (Makefile PLANT)
README_BEGIN = "<!-- fleet-study:begin -->"
README_END = "<!-- fleet-study:end -->"
#: How long each experiment records. ``full``: the demo's (Makefile); ``short``: the same flow with shorter
#: records for a machine that cannot give each robot ten CPU-minutes (12 Stribeck velocities in two
#: series, 4 excitation repeats, 2 validation repeats, the tap and static tests' quick forms, 20 s of each
#: log for fit-tracking, all four seams); ``lean``: ``short`` with fit-tracking of one pre-sliding law (LuGre; the
#: demo also tries Masing and keeps the better), for a machine shared with other work; ``quick``: shorter still, one Stribeck series, fit-tracking with one
#: pre-sliding law (LuGre), without the gains' fit (its 30 closed-loop runs per model, two thirds of the stage's
#: time) and the joint gain refinement (its 16 runs per model; tests/test_tracking_fit.py tests both), the line
#: seam only (the test).
PROFILES = {
    "full": {"stribeck": {}, "excitation": 8, "validation": 4, "quick_tests": False, "tracking_s": 40.0,
             "seams": SEAMS},
    "short": {"stribeck": {"quick": True, "repeats": 2}, "excitation": 4, "validation": 2, "quick_tests": True,
              "tracking_s": 20.0, "seams": SEAMS},
    "lean": {"stribeck": {"quick": True, "repeats": 2}, "excitation": 4, "validation": 2, "quick_tests": True,
             "tracking_s": 20.0, "seams": SEAMS, "laws": ("lugre",)},
    "quick": {"stribeck": {"quick": True, "repeats": 1}, "excitation": 2, "validation": 1, "quick_tests": True,
              "tracking_s": 5.0, "seams": SEAMS[:1], "laws": ("lugre",), "gain_fields": (), "refine_fields": (),
              "refit_flexibility": False},
}
#: the issue's targets
TARGET_RATIO = 2.0
TARGET_UM = 25.0
TARGET_SHARE = 0.8


def robot_config(folder: Path, robot_seed: int) -> Path:
    """The demo's robot config with ``virtual.robot_seed`` set: robot ``robot_seed`` stands in front of the model."""
    import yaml

    data = yaml.safe_load(ROBOT.read_text())
    data["virtual"] = {"robot_seed": int(robot_seed)}
    # relative paths of the config (a URDF) resolve against its folder: keep the config beside the original's
    path = folder / "rx90b.yaml"
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def run_robot(robot_seed: int, out: str, records: str, rescore: str | None = None, reidentify: bool = False) -> dict:
    """One robot through the demo's flow (module docstring); its rows, per-stage wall times and truth scores.

    ``rescore``: a folder of an earlier study (its ``study.json`` and ``robot<seed>/``): the robot's
    measurements, friction fit and identification are copied from there and not made again;
    everything after them (fit-flexibility, fit-tracking and fit-kinematics of both models, the seams'
    predictions) runs anew with this code against the same measurements (:func:`_reused`). For a
    change to those stages, scored on robots measured before it. ``reidentify``: only the measurements
    and the friction fit are copied; the robot config is today's demo config with the seed, and the
    identification, its validation and the truth scores are made again (a change to the identification)."""

    from rx90.artefacts import load_json
    from rx90.pipeline.fit_flexibility import run_fit_flexibility
    from rx90.pipeline.fit_friction import run_fit_friction
    from rx90.pipeline.fit_tracking import run_fit_tracking
    from rx90.pipeline.identify import run_identify, run_validate
    from rx90.pipeline.fit_kinematics import run_fit_kinematics
    from rx90.pipeline.measure import (run_measure_excitation, run_measure_poses, run_measure_seam,
                                       run_measure_static_load, run_measure_stribeck, run_measure_tap)
    from rx90.pipeline.models import load_params
    from rx90.pipeline.simulate import run_simulate

    logging.getLogger("distributed").setLevel(logging.ERROR)
    folder = Path(out) / f"robot{robot_seed}"
    seams = ROOT / "configs" / "seams"
    meas = folder / "measure"
    walls: dict[str, float] = {}

    def timed(name, call, **kwargs):
        start = time.perf_counter()
        result = call(**kwargs)
        walls[name] = round(time.perf_counter() - start, 1)
        return result

    profile = PROFILES[records]
    quick = profile["quick_tests"]
    record: dict = {"robot_seed": int(robot_seed), "records": records}
    try:
        if rescore is not None:
            reused = _reused(Path(rescore), folder, robot_seed, reidentify=reidentify)
            robot, record = reused["robot"], {**record, **reused["record"]}
            identified_params, logs, measured_seams = reused["params"], reused["logs"], reused["seams"]
            tap_path, static_path = reused["tap"], reused["static"]
        else:
            robot = robot_config(folder, robot_seed)
            stribeck = timed("measure stribeck", run_measure_stribeck, robot=robot, out=meas / "stribeck", effects=EFFECTS,
                             seed=1, **profile["stribeck"])
            friction = timed("fit-friction", run_fit_friction, data=stribeck.measurement_path, robot=robot,
                             out=folder / "friction", figures=False)
            excitation = timed("measure excitation", run_measure_excitation, robot=robot, out=meas / "excitation",
                               trajectory=TRAJECTORY, effects=EFFECTS, seed=2, repeats=profile["excitation"])
            validation = timed("measure validation", run_measure_excitation, robot=robot, out=meas / "validation",
                               effects=EFFECTS, seed=3, repeats=profile["validation"])
            tap = timed("measure tap", run_measure_tap, robot=robot, out=meas / "tap", effects=EFFECTS, seed=6, quick=quick)
            static = timed("measure static-load", run_measure_static_load, robot=robot, out=meas / "static",
                           effects=EFFECTS, seed=7, quick=quick)
            tap_path, static_path = tap.measurement_path, static.measurement_path
            logs = [validation.measurement_path]
            for k, name in enumerate(CALIBRATION):
                logs.append(timed(f"measure {name}", run_measure_seam, robot=robot, seam=seams / f"{name}.yaml",
                                  out=meas / "calibration", effects=EFFECTS, seed=8 + k).measurement_path)
        if rescore is None or reidentify:  # the measurements' own paths (a rescore's copies keep them)
            identified = timed("identify", run_identify, robot_path=robot, data=[meas / "excitation" / "excitation.parquet"],
                               friction=folder / "friction" / "friction.parquet", out=folder / "identify", figures=False)
            validated = timed("validate", run_validate, robot_path=robot, params=identified.params_path,
                              data=meas / "validation" / "excitation.parquet", out=None)
            identified_params = identified.params_path
        # the tap fitted twice, as make demo does: through the config's cabinet for fit-tracking, then
        # again through the closed loop fit-tracking found (the Makefile's FLEX_FIRST and FLEX)
        first_flexibility = timed("fit-flexibility first", run_fit_flexibility, data=tap_path, robot_path=robot,
                                  params=identified_params, static=static_path, out=folder / "flexibility_first").path
        fitting = {"duration_s": profile["tracking_s"],
                   **{k: profile[k] for k in ("laws", "gain_fields", "refine_fields") if k in profile}}
        tracked = timed("fit-tracking identified", run_fit_tracking, robot_path=robot, params=identified_params,
                        data=logs, out=folder / "tracking", flexibility=first_flexibility, **fitting)
        flexibility_path = first_flexibility
        if profile.get("refit_flexibility", True):
            flexibility_path = timed("fit-flexibility", run_fit_flexibility, data=tap_path, robot_path=robot,
                                     params=tracked.params_path, static=static_path, out=folder / "flexibility").path
        record["stiffness"] = _stiffness_against_truth(folder, first_flexibility, flexibility_path)
        priors = timed("fit-tracking priors", run_fit_tracking, robot_path=robot, params=None, data=logs,
                       out=folder / "tracking_priors", flexible=True, **fitting)
        # the tracker's view needs the arm's geometry: calibrated on CALIBRATION_POSES held poses (rx90
        # measure poses, rx90 fit-kinematics, as make demo does), once per model with that model's static
        # sag; measured in a rescore too (seconds), so that it uses the current pose count
        poses = timed("measure poses", run_measure_poses, robot=robot, out=meas / "poses", effects=EFFECTS,
                      seed=12).measurement_path
        kinematics = {
            "identified": timed("fit-kinematics identified", run_fit_kinematics, data=poses, robot_path=robot,
                                params=identified_params, flexibility=flexibility_path,
                                out=folder / "kinematics").path,
            "priors": timed("fit-kinematics priors", run_fit_kinematics, data=poses, robot_path=robot, flexible=True,
                            out=folder / "kinematics_priors").path}
        rows = []
        for name in profile["seams"]:
            seam = seams / f"{name}.yaml"
            if rescore is None:
                measured = timed(f"measure seam {name}", run_measure_seam, robot=robot, seam=seam, out=meas / "seams",
                                 effects=EFFECTS, seed=4)
                measured_path, measured_row = measured.measurement_path, {
                    "measured_peak_um": 1e3 * max(measured.summary["max_abs_path_error_mm"].values()),
                    "emergency_stop": measured.summary["emergency_stop"] is not None}
            else:
                if name not in measured_seams:
                    continue
                measured_path, measured_row = measured_seams[name]
            # the program the robot ran (the controller's data-sheet inverse kinematics): a model with the
            # calibrated geometry predicts that program, not the one its own inverse kinematics would write
            program = nominal_program(robot, seam, folder / "programs")
            row = {"robot_seed": int(robot_seed), "seam": name, **measured_row,
                   "drives_at_current_limit": drives_at_current_limit(robot, measured_path)}
            for label, params, extra in (("identified", tracked.params_path, {"flexibility": flexibility_path}),
                                         ("priors", priors.params_path, {"flexible": True})):
                sim = timed(f"simulate {name} {label}", run_simulate, seam_path_file=seam, robot_path=robot,
                            params=params, compare=measured_path, out=folder / "simulate" / label, **extra)
                comparison = sim.runs[0].summary["comparison"]
                if label == "identified":  # the verdict's own answer: which amplifiers saturate (none recorded: None)
                    verdict = sim.runs[0].summary
                    row["predicted_at_current_limit"] = ([c["joint"] for c in verdict["current_limit"]]
                                                         if "current_limit" in verdict else None)
                row[f"{label}_peak_um"] = 1e3 * max(comparison["max_abs_difference_mm"])
                row[f"{label}_rms_um"] = 1e3 * max(comparison["rms_difference_mm"])
                # the laser tracker's view: the link-side focal point of the calibrated geometry against the
                # plant's true focal point (start point located), issue 29 item 3
                true = timed(f"simulate {name} {label} calibrated", run_simulate, seam_path_file=seam, robot_path=robot,
                             params=params, compare=measured_path, kinematics=kinematics[label],
                             program=program, out=folder / "simulate" / f"{label}_calibrated",
                             **extra).runs[0].summary["comparison"]
                row[f"{label}_true_peak_um"] = 1e3 * max(true["true_max_abs_difference_mm"])
            row["measured_true_peak_um"] = 1e3 * max(true["true_max_abs_measured_mm"])
            if row.get("predicted_at_current_limit"):  # how slow the program would have to be for the drives
                row["saturation_scan"] = timed(f"saturation scan {name}", saturation_scan, seam=seam, robot=robot,
                                               params=tracked.params_path, flexibility=flexibility_path,
                                               out=folder / "simulate" / "saturation")
            rows.append(row)
        record["rows"] = rows
        if rescore is None or reidentify:
            truth = load_json(meas / "excitation" / "excitation.truth.json")["parameters_without_effects"]
            frame, _ = load_params(identified_params)
            value = dict(zip(frame["name"], frame["value"]))
            record["truth"] = {name: {"identified": float(value[name]), "truth": float(truth[name])}
                               for name in [f"Jm{j}" for j in range(1, 7)] + ["sigma0", "k_c"] if name in value}
            record["validation_relative_rms"] = _validation_rms(validated.summary)
        if rescore is None:
            record["choices"] = {"stribeck": (stribeck.summary.get("adapted") or {}).get("text"),
                                 "static_load": (static.summary.get("adapted") or {}).get("text"),
                                 "excitation_margins": excitation.summary.get("margins"),
                                 "friction_excluded_plateaus": friction.summary.get("excluded_plateaus")}
    except Exception as exc:  # a robot the flow cannot handle is a finding of the study, not a crash of it
        record["error"] = f"{type(exc).__name__}: {exc}"
        record.setdefault("rows", [])
    record["wall_s"] = walls
    return record


def _stiffness_against_truth(folder: Path, first: Path, final: Path) -> dict | None:
    """Per transmission the fitted stiffness over the robot's true one (truth sidecar, effect
    ``elasticity``; scoring only), for the tap's first pass and the final fit; None without that truth."""
    from rx90.artefacts import load_json

    truth_file = folder / "measure" / "tap" / "tap.truth.json"
    if not truth_file.exists():
        return None
    elastic = (load_json(truth_file).get("effect_details") or {}).get("elasticity")
    if not elastic:
        return None
    true_k = np.asarray(elastic["stiffness_Nm_per_rad"], float)
    return {name: (np.asarray(load_json(path)["stiffness_Nm_per_rad"], float) / true_k).round(4).tolist()
            for name, path in (("first", first), ("final", final))}


#: what a rescore copies from the earlier study's robot folder: the measurements and the rigid-body model
#: (``--reidentify``: the measurements and the friction fit only)
REIDENTIFY_FOLDERS = ("measure", "friction")
REUSED_FOLDERS = REIDENTIFY_FOLDERS + ("identify",)


def _reused(source: Path, folder: Path, robot_seed: int, reidentify: bool = False) -> dict:
    """An earlier study's robot (``source/robot<seed>``, its record in ``source/study.json``) copied into
    ``folder`` for :func:`run_robot`'s ``rescore``: the robot config, :data:`REUSED_FOLDERS`, the paths
    the flow needs after the identification (the tap, static-load, pose and calibration measurements),
    and the record's measured and identified parts (truth, validation, choices, the measured seams'
    peaks). ``reidentify``: the identification is not copied (nor its record's parts), and the robot
    config is today's demo config with the seed (:func:`robot_config`)."""
    import shutil

    origin = source / f"robot{robot_seed}"
    records = {r["robot_seed"]: r for r in json.loads((source / "study.json").read_text(encoding="utf-8"))["robots"]}
    earlier = records.get(robot_seed)
    if earlier is None or "error" in earlier or not origin.is_dir():
        raise FileNotFoundError(f"{source}: robot {robot_seed} did not finish there (or is not in its study.json)")
    folder.mkdir(parents=True, exist_ok=True)
    if reidentify:
        robot_config(folder, robot_seed)
    else:
        shutil.copy2(origin / "rx90b.yaml", folder / "rx90b.yaml")
    for name in REIDENTIFY_FOLDERS if reidentify else REUSED_FOLDERS:
        target = folder / name
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(origin / name, target)
    meas = folder / "measure"
    seams = {row["seam"]: (meas / "seams" / f"seam_{row['seam']}.parquet",
                           {"measured_peak_um": row["measured_peak_um"], "emergency_stop": row["emergency_stop"]})
             for row in earlier["rows"]}
    return {"robot": folder / "rx90b.yaml", "params": folder / "identify" / "params.parquet",
            "tap": meas / "tap" / "tap.parquet", "static": meas / "static" / "static_load.parquet",
            "poses": meas / "poses" / "poses.parquet",
            "logs": [meas / "validation" / "excitation.parquet"]
                    + [meas / "calibration" / f"seam_{name}.parquet" for name in CALIBRATION],
            "seams": seams,
            "record": {key: earlier[key] for key in (("choices",) if reidentify else ("truth", "validation_relative_rms", "choices"))
                       if key in earlier} | {"rescored_from": str(source), "reidentified": bool(reidentify)}}


#: a drive "at its current limit" in a 250 Hz log: its torque's peak at this share of T_max or above (the
#: log's torque is the 4 ms anti-alias mean of the current: a limit held for a few ms reads just under it)
AT_LIMIT_SHARE = 0.99


def drives_at_current_limit(robot: Path, measured: Path) -> list[int]:
    """The joints (1-based) whose drive reached its current limit in the measured log (peak |tau| /
    T_max >= :data:`AT_LIMIT_SHARE`, the data sheet's T_max, as ``rx90 measure``'s margins): a seam the
    drives cannot follow, whose deviation is the saturated servo's, not the program's."""
    import pandas as pd

    from rx90.model.arm.robot import load_robot

    tau = pd.read_parquet(measured, columns=[f"tau{j}" for j in range(1, 7)]).to_numpy()
    share = np.abs(tau).max(axis=0) / load_robot(robot).max_joint_torque
    return [j + 1 for j in range(6) if share[j] >= AT_LIMIT_SHARE]


#: the speeds [mm/s] at which :func:`saturation_scan` asks the identified model's verdict whether a drive saturates
SATURATION_SPEEDS_MM_S = (100.0, 50.0, 32.0, 20.0, 16.0, 12.0, 10.0, 8.0)


def saturation_scan(*, seam: Path, robot: Path, params: Path, flexibility: Path, out: Path) -> dict:
    """The identified model's verdict on a seam at :data:`SATURATION_SPEEDS_MM_S` (``rx90 simulate --speed``):
    per speed the joints whose amplifier reaches its current limit, and ``followable_mm_s``, the highest
    speed of the grid below which no drive saturates (None: every speed saturates one). For a seam whose
    drives saturate at its own speed: the speed the program would need for the servo to follow it."""
    from rx90.pipeline.simulate import run_simulate

    runs = run_simulate(seam_path_file=seam, robot_path=robot, params=params, flexibility=flexibility,
                        speeds_mm_s=list(SATURATION_SPEEDS_MM_S), out=out).runs
    joints = {float(r.summary["speed_mm_s"]): [c["joint"] for c in r.summary["current_limit"]] for r in runs}
    return {"joints_by_speed_mm_s": {f"{v:g}": j for v, j in sorted(joints.items(), reverse=True)},
            "followable_mm_s": followable_speed(joints)}


def followable_speed(joints: dict[float, list[int]]) -> float | None:
    """Up from the slowest speed of ``joints`` (speed -> saturated joints): the last speed before the first
    one at which a drive saturates (None: the slowest already saturates one)."""
    followable = None
    for speed in sorted(joints):
        if joints[speed]:
            break
        followable = speed
    return followable


def nominal_program(robot: Path, seam: Path, out: Path) -> Path:
    """The seam's program as the robot's controller runs it (program/1: its 250 Hz set-points by the data
    sheet's inverse kinematics, :func:`rx90.pipeline.measure.seam_plan`, what ``rx90 measure seam`` runs)."""
    from rx90.artefacts import Provenance
    from rx90.config import load_seam_config
    from rx90.model.arm.robot import load_robot
    from rx90.pipeline.measure import seam_plan
    from rx90.pipeline.models import save_program
    from rx90.schemas import PROGRAM

    nominal, config = load_robot(robot), load_seam_config(seam)
    plan = seam_plan(nominal, config)
    provenance = Provenance.new(PROGRAM.id, "study_fleet nominal program", {}, inputs=[seam], configs=[robot],
                                extra=PROGRAM.extra(robot=nominal.name, seam=config.name,
                                                    speed_m_per_s=plan.meta["speed_m_per_s"],
                                                    radius_m=plan.meta["radius_m"]))
    return save_program(out / f"{config.name}.program.parquet", plan.t, plan.q_ref, plan.qd_ref, None, provenance)


def _validation_rms(summary: dict) -> list[float] | None:
    """Relative rms residual per joint (raw rate) of the identified model on the validation record."""
    entry = (summary.get("validation") or {}).get("identified") or {}
    return [float(x) for x in entry["raw"]] if "raw" in entry else None


def _table(records: list[dict]):
    import pandas as pd

    rows = [row for r in records for row in r["rows"]]
    columns = ["robot_seed", "seam", "measured_peak_um", "emergency_stop", "identified_peak_um", "identified_rms_um",
               "priors_peak_um", "priors_rms_um", "measured_true_peak_um", "identified_true_peak_um",
               "priors_true_peak_um", "drives_at_current_limit", "predicted_at_current_limit"]
    frame = pd.DataFrame(rows, columns=columns)
    for source, target in (("drives_at_current_limit", "at_current_limit"),  # joints -> any (None: not recorded)
                           ("predicted_at_current_limit", "predicted_at_current_limit")):
        frame[target] = pd.array([bool(j) if isinstance(j, list) else None for j in frame[source]], dtype="boolean")
    frame = frame.drop(columns="drives_at_current_limit")
    frame["ratio"] = frame["priors_peak_um"] / frame["identified_peak_um"]
    frame["true_ratio"] = frame["priors_true_peak_um"] / frame["identified_true_peak_um"]
    return frame.sort_values(["robot_seed", "seam"], kind="stable").reset_index(drop=True)


#: the two views of the path error (issue 29 item 3): the resolver's (the robot's own log, data-sheet
#: geometry, motor side) and the laser tracker's (the plant's true focal point, link side, against the
#: prediction with the geometry calibrated on tracker poses); column prefix in the table
VIEWS = {"resolver": "", "tracker": "true_"}


def _count(frame, column: str) -> int | None:
    """How many rows of ``frame`` have ``column`` true; None where the column is absent or never recorded."""
    if column not in frame or not frame[column].notna().any():
        return None
    return int(frame[column].fillna(False).astype(bool).sum())


def seam_summary(frame, view: str = "resolver") -> list[dict]:
    """Per seam, in ``view`` (:data:`VIEWS`): median and worst peak |predicted - measured| of both models,
    the median ratio, the share of robots with the identified model within :data:`TARGET_UM`, and whether
    the targets hold."""
    prefix = VIEWS[view]
    identified, priors, ratio_column = f"identified_{prefix}peak_um", f"priors_{prefix}peak_um", f"{prefix}ratio"
    out = []
    for seam in [s for s in SEAMS if s in set(frame["seam"])]:
        f = frame[(frame["seam"] == seam) & frame[identified].notna()]
        if f.empty:
            continue
        share = float(np.mean(f[identified] <= TARGET_UM))
        ratio = float(np.median(f[ratio_column]))
        out.append({"seam": seam, "view": view, "robots": int(len(f)),
                    "identified_median_um": float(np.median(f[identified])),
                    "identified_worst_um": float(f[identified].max()),
                    "identified_worst_robot": int(f.loc[f[identified].idxmax(), "robot_seed"]),
                    "priors_median_um": float(np.median(f[priors])),
                    "priors_worst_um": float(f[priors].max()),
                    "median_ratio": ratio, "share_within_target": share,
                    # robots whose measured run had a drive at its current limit (None: not recorded)
                    "at_current_limit": _count(f, "at_current_limit"),
                    # robots whose identified model's verdict named a saturated amplifier (None: not recorded)
                    "predicted_at_current_limit": _count(f, "predicted_at_current_limit"),
                    "targets_met": bool(ratio >= TARGET_RATIO and share >= TARGET_SHARE)})
    return out


#: the parts of a seam run: ``moving`` from the start to the end of the cruise (the seam's speed within 5 %),
#: ``stop`` from there on (the deceleration at the seam's end and the arm coming to rest)
PHASES = ("moving", "stop")


def phase_peaks(measured: Path, predicted: Path, view: str) -> dict:
    """Peak |predicted - measured| [µm] (the larger of y and z) per :data:`PHASES` of one seam run, in
    ``view``: the resolver's (``resolver_error_*`` of an elastic prediction, else ``error_*``, against the
    log's ``path_error_*``) or the tracker's (``error_*`` against ``tracker_error_*`` located at the first
    sample), as :func:`rx90.pipeline.simulate.compare_with_measured` compares them."""
    import pandas as pd

    m, s = pd.read_parquet(measured), pd.read_parquet(predicted)
    t = m["t"].to_numpy()
    speed = np.gradient(m["distance"].to_numpy(), t)
    cruise = np.flatnonzero(speed >= 0.95 * speed.max())
    stop = t > t[cruise[-1]]
    if view == "tracker":
        target = m[["tracker_error_y", "tracker_error_z"]].to_numpy()
        target, columns = target - target[0], ["error_y", "error_z"]
    else:
        target = m[["path_error_y", "path_error_z"]].to_numpy()
        columns = [f"resolver_error_{a}" if f"resolver_error_{a}" in s else f"error_{a}" for a in "yz"]
    difference = np.max([np.abs(np.interp(t, s["t"], s[c]) - target[:, k]) for k, c in enumerate(columns)], axis=0)
    return {"moving": 1e6 * float(difference[~stop].max()), "stop": 1e6 * float(difference[stop].max())}


def add_phases(frame, out: Path):
    """The table with ``{label}_{prefix}{phase}_peak_um`` for both models, views and :data:`PHASES`, read
    from each robot's files under ``out`` (NaN where they are missing)."""
    frame = frame.copy()
    for index, row in frame.iterrows():
        folder = Path(out) / f"robot{int(row['robot_seed'])}"
        measured = folder / "measure" / "seams" / f"seam_{row['seam']}.parquet"
        for label in ("identified", "priors"):
            for view, prefix in VIEWS.items():
                predicted = folder / "simulate" / (label if view == "resolver" else f"{label}_calibrated") / f"{row['seam']}.parquet"
                if measured.is_file() and predicted.is_file():
                    for phase, value in phase_peaks(measured, predicted, view).items():
                        frame.loc[index, f"{label}_{prefix}{phase}_peak_um"] = value
    return frame


def phase_summary(frame) -> list[dict]:
    """Per seam and view: the median of both models' peaks while moving and at the stop, the median ratio
    while moving, and the share of robots with the identified model within :data:`TARGET_UM` while moving."""
    out = []
    for seam in [s for s in SEAMS if s in set(frame["seam"])]:
        for view, prefix in VIEWS.items():
            columns = {(label, phase): f"{label}_{prefix}{phase}_peak_um" for label in ("identified", "priors")
                       for phase in PHASES}
            if not all(c in frame for c in columns.values()):
                continue
            f = frame[(frame["seam"] == seam)].dropna(subset=list(columns.values()))
            if f.empty:
                continue
            entry = {"seam": seam, "view": view, "robots": int(len(f))}
            entry.update({f"{label}_{phase}_median_um": float(np.median(f[c])) for (label, phase), c in columns.items()})
            moving = f[columns["identified", "moving"]]
            entry["moving_ratio"] = float(np.median(f[columns["priors", "moving"]] / moving))
            entry["moving_within_target"] = float(np.mean(moving <= TARGET_UM))
            out.append(entry)
    return out


def truth_summary(records: list[dict]) -> dict:
    """Identified / true per parameter over the robots: median and range of the ratio."""
    out = {}
    names = sorted({n for r in records for n in r.get("truth", {})}, key=lambda n: (n[:2] != "Jm", n))
    for name in names:
        ratios = [r["truth"][name]["identified"] / r["truth"][name]["truth"] for r in records if name in r.get("truth", {})]
        out[name] = {"median": float(np.median(ratios)), "min": float(np.min(ratios)), "max": float(np.max(ratios)),
                     "robots": len(ratios)}
    # the transmissions' stiffness (joints 1-4, the tap's candidates), the tap's first pass and the final fit
    for j in range(4):
        for stage, label in (("first", "first pass, config cabinet"), ("final", "final")):
            ratios = [r["stiffness"][stage][j] for r in records if r.get("stiffness") and r["stiffness"][stage][j] > 0]
            if ratios:
                out[f"k{j + 1} ({label})"] = {"median": float(np.median(ratios)), "min": float(np.min(ratios)),
                                              "max": float(np.max(ratios)), "robots": len(ratios)}
    return out


def markdown(seams: list[dict], truth: dict, records: list[dict], meta: dict, phases: list[dict] = ()) -> str:
    failed = [r for r in records if "error" in r]
    partial = "" if meta.get("complete", True) else f" ({meta['finished']} of them finished so far)"
    flow = (f"the demo's whole flow on each (`make fleet-study`, {meta['wall_s'] / 60:.1f} min on {meta['workers']} workers"
            if not meta.get("rescored_from") else
            f"rescored (`--rescore`): each robot's measurements, friction fit and identification those of an earlier "
            f"run of the flow, every stage after them (fit-flexibility, fit-tracking, fit-kinematics, the "
            f"predictions) run again, {meta['wall_s'] / 60:.1f} min on {meta['workers']} workers"
            if not meta.get("reidentified") else
            f"rescored (`--rescore --reidentify`): each robot's measurements and friction fit those of an earlier run "
            f"of the flow, the identification and every stage after it run again, {meta['wall_s'] / 60:.1f} min on "
            f"{meta['workers']} workers")
    lines = [f"Fleet of {meta['robots']} virtual robots{partial} (seeds {meta['seeds_text']}, chosen after the code was frozen; "
             f"each drawn around the data sheet as far as real arms are from their CAD model), {flow}"
             + ("" if meta["records"] == "full" else f", --records {meta['records']}: shorter records than the demo's")
             + "). Peak |predicted - "
             "measured| path error per seam, both models with their closed loop fitted on the same logs, in two "
             "views: the resolver's (the robot's own log: motor angles, data-sheet geometry) and the laser "
             "tracker's (the plant's true focal point, start point located, against the link-side prediction "
             f"with the geometry each model calibrated on {meta.get('calibration_poses', 40)} tracker poses):"]
    titles = {"resolver": "Resolver view", "tracker": "Tracker view (true focal point)"}
    for view in VIEWS:
        rows = [s for s in seams if s.get("view", "resolver") == view]
        if not rows:
            continue
        lines += ["", f"{titles[view]}:", "",
                  "| seam | robots | identified median | identified worst (robot) | priors median | priors worst "
                  "| median ratio priors/identified | identified within 25 µm | targets | runs with a drive at its current "
                  "limit, measured / predicted |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |"]
        for s in rows:
            limit = " / ".join("-" if s.get(k) is None else f"{s[k]}" for k in ("at_current_limit", "predicted_at_current_limit"))
            limit = "-" if limit == "- / -" else f"{limit} of {s['robots']}"
            lines.append(f"| {s['seam']} | {s['robots']} | {s['identified_median_um']:.0f} µm | {s['identified_worst_um']:.0f} µm "
                         f"({s['identified_worst_robot']}) | {s['priors_median_um']:.0f} µm | {s['priors_worst_um']:.0f} µm "
                         f"| {s['median_ratio']:.1f}x | {s['share_within_target']:.0%} | "
                         f"{'met' if s['targets_met'] else 'NOT met'} | {limit} |")
    lines += ["", f"Targets (issue 29): median ratio >= {TARGET_RATIO:g}x and the identified model within "
              f"{TARGET_UM:g} µm on >= {TARGET_SHARE:.0%} of the robots, on every seam.", ""]
    lines += saturation_lines(records)
    if phases:
        lines += ["Where the peak is: while moving (start and cruise at the seam's speed) and at the stop (the "
                  "deceleration at the seam's end and the arm coming to rest), medians over the robots:", "",
                  "| seam | view | identified moving | identified stop | priors moving | priors stop "
                  "| median ratio moving | identified within 25 µm moving |",
                  "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for p in phases:
            lines.append(f"| {p['seam']} | {p['view']} | {p['identified_moving_median_um']:.0f} µm "
                         f"| {p['identified_stop_median_um']:.0f} µm | {p['priors_moving_median_um']:.0f} µm "
                         f"| {p['priors_stop_median_um']:.0f} µm | {p['moving_ratio']:.1f}x "
                         f"| {p['moving_within_target']:.0%} |")
        lines.append("")
    if truth:
        lines += ["Identified against each robot's truth (identified / true over the fleet):", "",
                  "| parameter | median | min | max |", "| --- | ---: | ---: | ---: |"]
        lines += [f"| {n} | {v['median']:.3f} | {v['min']:.3f} | {v['max']:.3f} |" for n, v in truth.items()]
        residual = [max(r["validation_relative_rms"]) for r in records if r.get("validation_relative_rms")]
        if residual:
            lines += ["", f"Validation residual (largest relative rms over the joints, raw rate): median "
                      f"{np.median(residual):.1%}, worst {np.max(residual):.1%}.", ""]
    if failed:
        lines += ["Robots the flow stopped on:", ""] + [f"- {r['robot_seed']}: {r['error']}" for r in failed] + [""]
    return "\n".join(lines)


def saturation_lines(records: list[dict]) -> list[str]:
    """Per seam with a :func:`saturation_scan`: on how many robots the identified model saturates a drive at
    each speed of the grid, and the range of the highest speed at which it saturates none."""
    lines = []
    for seam in SEAMS:
        scans = [row["saturation_scan"] for r in records for row in r.get("rows", [])
                 if row["seam"] == seam and row.get("saturation_scan")]
        if not scans:
            continue
        speeds = list(scans[0]["joints_by_speed_mm_s"])
        counts = ", ".join(f"{v} mm/s {sum(bool(s['joints_by_speed_mm_s'].get(v)) for s in scans)}" for v in speeds)
        followable = [s["followable_mm_s"] for s in scans if s["followable_mm_s"] is not None]
        slowest = (f"the highest speed at which it saturates none: {min(followable):g}-{max(followable):g} mm/s "
                   f"(median {np.median(followable):g})" if followable else "it saturates one at every speed of the grid")
        slowest += "" if len(followable) == len(scans) else f" (on {len(scans) - len(followable)} robot{'s' if len(scans) - len(followable) > 1 else ''} even the slowest saturates one)"
        lines += [f"{seam}: the identified model's verdict names a drive at its current limit on {len(scans)} robots; "
                  f"robots with one, per speed: {counts}; {slowest}.", ""]
    return lines


def figure(path: Path, frame, meta: dict) -> Path:
    from rx90.pipeline.figures import finish_figure, pyplot

    plt = pyplot()
    seams = [s for s in SEAMS if s in set(frame["seam"])]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for k, seam in enumerate(seams):
        f = frame[frame["seam"] == seam]
        for ax, prefix in zip(axes[:2], VIEWS.values()):
            for offset, (label, colour) in ((-0.15, ("identified", "C0")), (0.15, ("priors", "C3"))):
                y = f[f"{label}_{prefix}peak_um"].dropna().to_numpy()
                if y.size:
                    ax.scatter(np.full(y.size, k + offset), y, s=14, color=colour, label=label if k == 0 else None)
                    ax.plot([k + offset - 0.1, k + offset + 0.1], [np.median(y)] * 2, color=colour, lw=2)
        for offset, (column, colour, label) in ((-0.15, ("ratio", "C2", "resolver")), (0.15, ("true_ratio", "C4", "tracker"))):
            y = f[column].dropna().to_numpy()
            if y.size:
                axes[2].scatter(np.full(y.size, k + offset), y, s=14, color=colour, label=label if k == 0 else None)
                axes[2].plot([k + offset - 0.1, k + offset + 0.1], [np.median(y)] * 2, color=colour, lw=2)
    for ax, title in zip(axes[:2], ("resolver view", "tracker view (true focal point)")):
        ax.axhline(TARGET_UM, color="k", ls="--", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylabel("peak |predicted - measured| [µm]")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=8)
    axes[2].axhline(TARGET_RATIO, color="k", ls="--", lw=0.8)
    axes[2].set_yscale("log")
    axes[2].set_ylabel("priors / identified")
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.set_xticks(range(len(seams)), seams, fontsize=8)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Fleet of {meta['robots']} robots: path-error prediction per seam (bars: medians; dashed: targets)")
    return finish_figure(path, fig)


def parse_seeds(text: str) -> list[int]:
    """``"11,12,20:23"`` -> [11, 12, 20, 21, 22] (A:B is B exclusive)."""
    seeds: list[int] = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        if ":" in item:
            a, b = (int(x) for x in item.split(":", 1))
            seeds += list(range(a, b))
        else:
            seeds.append(int(item))
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise SystemExit(f"--seeds: expected distinct seeds >= 0, got {text!r}")
    return seeds


def run_fleet(seeds: list[int], out: Path, *, workers: int = 2, scheduler: str | None = None, records: str = "full",
              on_record=None, rescore: Path | None = None, reidentify: bool = False) -> list[dict]:
    """One Dask task per robot; the records in seed order. ``on_record(records so far)`` after each robot
    (the study's files are rewritten with what has finished: a run stopped early leaves its robots' table)."""
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout=30, set_as_default=False)
    else:
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster, set_as_default=False)
    done: list[dict] = []
    try:
        futures = [client.submit(run_robot, s, str(out), records, None if rescore is None else str(rescore), reidentify,
                                 key=f"robot-{s}", pure=False, retries=0) for s in seeds]
        for future in as_completed(futures, loop=client.loop):
            seed = int(str(future.key).split("-", 1)[1])
            if future.status != "finished":  # "lost" while the scheduler runs it again (rx90.pipeline.sweep)
                future.exception()
            if future.status == "finished":
                done.append(future.result())
            else:  # the task raised outside run_robot's own handling, or its worker died (KilledWorker)
                exc = future.exception()
                done.append({"robot_seed": seed, "rows": [], "wall_s": {},
                         "error": f"task failed: {type(exc).__name__}: {exc}".splitlines()[0]})
            future.release()
            done.sort(key=lambda r: r["robot_seed"])
            if on_record is not None:
                on_record(done)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return done


def write_outputs(records: list[dict], out: Path, meta: dict, readme: Path | None = None) -> dict:
    """The table, figure, study.json, study.md (and the page's block) of the robots in ``records``."""
    from rx90.artefacts import save_table
    from rx90.pipeline.report import write_study

    frame = add_phases(_table(records), out) if records else _table(records)
    seams = [s for view in VIEWS for s in seam_summary(frame, view)] if len(frame) else []
    phases = phase_summary(frame) if len(frame) else []
    truth = truth_summary(records)
    meta = {**meta, "finished": len(records), "failed": [r["robot_seed"] for r in records if "error" in r]}
    save_table(out / "fleet.parquet", frame, _provenance(meta))
    if len(frame):
        meta["figure"] = str(figure(out / "fleet.png", frame, meta))
    text = markdown(seams, truth, records, meta, phases)
    write_study(out, {"meta": meta, "seams": seams, "phases": phases, "truth": truth, "robots": records}, text,
                readme=readme, begin=README_BEGIN, end=README_END)
    return {"meta": meta, "seams": seams, "phases": phases, "truth": truth, "records": records, "frame": frame,
            "text": text}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", required=True, help="robot seeds, e.g. 11,12,13 or 100:112")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scheduler", default=None, help="a running Dask scheduler (tcp://host:8786) instead of a local cluster")
    parser.add_argument("--records", choices=sorted(PROFILES), default="full",
                        help="how long each experiment records (PROFILES: full is the demo's)")
    parser.add_argument("--quick", action="store_true", help="--records quick: the line seam only (tests, previews)")
    parser.add_argument("--readme", type=Path, default=None, help="quote the table in this page's fleet-study block")
    parser.add_argument("--rescore", type=Path, default=None,
                        help="an earlier study's OUT: its robots' measurements, friction fit and identification are "
                             "reused; the stages after them run anew (run_robot)")
    parser.add_argument("--reidentify", action="store_true",
                        help="with --rescore: reuse only the measurements and the friction fit; identify again with "
                             "today's code and demo config")
    parser.add_argument("--collect", action="store_true",
                        help="run nothing: the outputs (and the page's block) from the robots OUT/study.json holds")
    args = parser.parse_args(argv)

    seeds = parse_seeds(args.seeds)
    out = args.out
    if args.collect:  # a run stopped early: its finished robots, said so in the block
        document = json.loads((out / "study.json").read_text(encoding="utf-8"))
        records = [r for r in document["robots"] if r["robot_seed"] in seeds]
        result = write_outputs(records, out, {**document["meta"], "complete": len(records) == len(seeds)},
                               readme=args.readme)
        print(result["text"])
        return result
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    meta = {"robots": len(seeds), "seeds": seeds, "seeds_text": args.seeds, "workers": args.workers,
            "scheduler": args.scheduler, "records": "quick" if args.quick else args.records,
            "calibration_poses": CALIBRATION_POSES}
    if args.reidentify and args.rescore is None:
        raise SystemExit("--reidentify: give --rescore, the earlier study whose measurements are identified again")
    if args.rescore is not None:
        if args.rescore.resolve() == out.resolve():
            raise SystemExit("--rescore: give another folder than --out (the earlier study is read, not written)")
        earlier = json.loads((args.rescore / "study.json").read_text(encoding="utf-8"))["meta"]
        meta |= {"rescored_from": str(args.rescore), "records": earlier["records"], "reidentified": bool(args.reidentify),
                 "measured_with": {k: earlier.get(k) for k in ("seeds_text", "records", "wall_s")}}

    def progress(records):  # what has finished so far (the page's block only at the end)
        write_outputs(records, out, {**meta, "wall_s": round(time.perf_counter() - start, 1), "complete": False})
        print(f"fleet: {len(records)}/{len(seeds)} robots after {(time.perf_counter() - start) / 60:.1f} min", flush=True)

    records = run_fleet(seeds, out, workers=args.workers, scheduler=args.scheduler, records=meta["records"],
                        on_record=progress, rescore=args.rescore, reidentify=args.reidentify)
    result = write_outputs(records, out, {**meta, "wall_s": round(time.perf_counter() - start, 1), "complete": True},
                           readme=args.readme)
    print(result["text"])
    return result


def _provenance(meta: dict):
    from rx90.artefacts import Provenance

    return Provenance.new("fleet/1", "benchmarks/study_fleet.py", {"seeds": meta["seeds"], "records": meta["records"]},
                          inputs=[], configs=[ROBOT], extra={"robot": "rx90b"})


if __name__ == "__main__":
    main()
