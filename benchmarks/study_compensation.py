"""Compensation study (issue 33): does a compensated program put the virtual robot's true focal point on the seam?

For each seam at its speed (the demo seams at 100 mm/s), with one model (``--params``, the demo's
identified model with its closed loop fitted by ``rx90 fit-tracking``, and ``--flexibility``, its
identified elastic joints):

1. :func:`rx90.model.seam.compensate.compensate_seam` predicts the path error of the uncompensated
   program, of the static correction and after each learning iteration (the verdict: link-side
   focal point against the seam, start point located; static and dynamic parts);
2. every one of those programs is welded on the virtual robot (``rx90.virtual``, the demo's hidden
   ``elasticity`` effect; the robot drawn by ``--robot-seeds``, the demo's is
   :data:`rx90.virtual.robot.ROBOT_SEED`), and the true focal point is scored as a laser tracker
   sees it (:func:`rx90.pipeline.measure.true_seam_errors`: this robot's own kinematics at its
   true link angles, start point located), and beside it with the data sheet's kinematics (the
   drawn kinematic errors taken out: what a dynamic model can compensate at all);
3. prediction against measurement for the compensated program.

The rigid-body, friction and closed-loop model is fitted on the demo robot only (the full
identification flow per robot is the demo's 8 minutes). On other robot seeds either the same
model is applied (those rows say how a model of one robot compensates another), or, with
``--identified`` (the demo's ``identify/params.parquet``), the elastic joints are refitted on each
robot by the demo's flexibility flow (impact test and static load test on that robot,
``rx90 fit-flexibility --static``; :func:`refit_flexibility`) and the rest kept. With ``--fleet DIR`` (the
output of benchmarks/study_fleet.py) every robot that finished the fleet's flow is compensated with
its own model: identified on it, its closed loop fitted on its calibration logs, its elastic joints
fitted on its tap and static tests (:func:`fleet_models`): the planner's situation on a robot nobody
tuned on. With ``--calibrate`` each robot's kinematics are calibrated first (40 laser-tracker poses,
``rx90 measure poses``; ``rx90 fit-kinematics`` with its own model and elastic joints;
:func:`calibrate_kinematics`) and the model is built with the calibrated geometry (issue 33: the drawn
kinematic errors no dynamic model sees). No physics here:
the stage functions and the virtual robot's API.

With ``--speeds`` (issue 33, "the highest feasible speed with and without compensation") instead: per robot
and seam ``rx90 max-speed --compensated`` with that robot's model, elastic joints and (``--calibrate``)
kinematics (:func:`study_speeds`; from ``--min-speed``, 50 mm/s, corner_follow from
:data:`SEAM_FLOORS_MM_S`), then each seam's program compensated at its compensated highest speed
(``rx90 compensate --speed``) welded on that virtual robot (``rx90 measure seam --program``) and its true
focal point scored: ``OUT/speeds.json``, ``OUT/speeds.md`` (rewritten after every row).

With ``--margin-study`` (the model-error margin of ``rx90 max-speed --model-error-from``, held out): per
robot the model's relative error ρ is measured on ONE seam (``--calibration-seam``, the line, compensated
at ``--calibration-speed``, 100 mm/s, and welded; :func:`rx90.pipeline.max_speed.load_model_error`), then
every other seam's compensated highest speed is searched with that ρ (and ``--margin``) and without it,
and the program at each answer welded and scored (:func:`study_margin`): ``OUT/margin.json``,
``OUT/margin.md``.

Writes ``OUT/study.json`` and ``OUT/study.md``. Run (after ``make demo``):
``PYTHONPATH=. .venv/bin/python benchmarks/study_compensation.py --params artefacts/tracking/params.parquet
--flexibility artefacts/flexibility/flexibility.json --out artefacts/compensation [--robot-seeds 9017,11,12]``
or ``... --fleet artefacts/fleet_study --out artefacts/compensation_fleet [--calibrate] [--fleet-robots 18624,8992]
[--speeds]``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

SEAMS = ("line", "corner_follow", "corner_follow_g2", "corner_fixed")
MEASURE_SEED = 4  #: the demo's seam measurements' experiment seed (Makefile)
TARGET_RATIO = 3.0
TARGET_MM = 0.1


def study_seam(seam_file: Path, robot_file: Path, models: dict, iterations: int, kinematics: dict | None = None) -> dict:
    """One seam: per robot seed, compensated for that robot's entry of ``models`` (``(params, flexibility)``)
    and every step's program welded on that robot; ``kinematics`` {seed: kinematics/1 file}: the model's
    geometry calibrated on that robot (:func:`calibrate_kinematics`)."""
    from rx90.config import load_seam_config
    from rx90.errors import Rx90Error
    from rx90.model.seam.compensate import compensate_seam
    from rx90.pipeline.measure import seam_plan, true_seam_errors
    from rx90.pipeline.models import load_appended_effects, load_flexibility, robot_from_params
    from rx90.model.arm.robot import load_robot
    from rx90.virtual.effects import VirtualRobot, parse_effects
    from rx90.virtual.experiments import run_seam

    seam = load_seam_config(seam_file)
    nominal = load_robot(robot_file)
    plan = seam_plan(nominal, seam)
    row = {"seam": seam.name, "speed_mm_s": seam.speed * 1e3, "refused": {}, "predicted": {}, "measured": {},
           "best": {}, "lowest_mode_hz": {}, "cutoff_hz": {}}
    for robot_seed, (params, flexibility) in models.items():
        model = robot_from_params(robot_file, params, kinematics=(kinematics or {}).get(robot_seed))
        effects = load_appended_effects(params, model)
        k, d, _ = load_flexibility(flexibility)
        try:
            compensated = compensate_seam(model, seam, flexibility=(k, d), effects=effects, iterations=iterations)
            row["refused"][robot_seed] = None
        except Rx90Error as exc:  # a refusal is a result: say why, and show what the unchecked learning reaches
            row["refused"][robot_seed] = exc.message
            compensated = compensate_seam(model, seam, flexibility=(k, d), effects=effects, iterations=iterations,
                                          check_limits=False)
        row["predicted"][robot_seed] = compensated.steps
        row["best"][robot_seed] = compensated.best
        row["lowest_mode_hz"][robot_seed] = compensated.lowest_mode_hz
        row["cutoff_hz"][robot_seed] = compensated.cutoff_hz
        virtual = VirtualRobot(nominal.config, parse_effects("elasticity"), seed=MEASURE_SEED, robot_seed=int(robot_seed))
        measured = []
        for step, (q, qd) in zip(compensated.steps, compensated.programs):
            result = run_seam(virtual, replace(plan, q_ref=q, qd_ref=qd), seed=MEASURE_SEED)
            measured.append({"step": step["step"], "emergency_stop": result.emergency_stop,
                             **true_seam_errors(plan, result)})
        row["measured"][robot_seed] = measured
    return row


def refit_flexibility(robot_seed: int, robot_file: Path, identified: Path, out: Path) -> Path:
    """The demo's flexibility flow on robot ``robot_seed``: impact test and static load test (the Makefile's
    seeds 6, 7 and effects), fitted with the demo robot's identified rigid-body model (``identified``)."""
    from rx90.pipeline.fit_flexibility import run_fit_flexibility
    from rx90.pipeline.measure import run_measure_static_load, run_measure_tap

    folder = out / f"robot_{robot_seed}"
    tap = run_measure_tap(robot=robot_file, out=folder / "tap", effects="elasticity", seed=6,
                          robot_seed=int(robot_seed)).measurement_path
    static = run_measure_static_load(robot=robot_file, out=folder / "static", effects="elasticity", seed=7,
                                     robot_seed=int(robot_seed)).measurement_path
    fit = run_fit_flexibility(data=tap, robot_path=robot_file, out=folder / "flexibility", params=identified,
                              static=static)
    return fit.path


#: the tracker-pose measurement's experiment seed (--calibrate); its pose count is the stage's default,
#: CALIBRATION_POSES (160; the docs' tables measured before that change say 40)
POSES_SEED = 11


def calibrate_kinematics(robot_seed: str, robot_file: Path, params: Path, flexibility: Path, out: Path) -> tuple[Path, dict]:
    """``rx90 measure poses`` (CALIBRATION_POSES, the demo's ``elasticity`` plant) and ``rx90 fit-kinematics`` (8 held
    out) on robot ``robot_seed`` with its own model: the calibrated kinematics/1 file and its summary."""
    from rx90.pipeline.fit_kinematics import run_fit_kinematics
    from rx90.pipeline.measure import run_measure_poses

    folder = out / f"robot_{robot_seed}"
    poses = run_measure_poses(robot=robot_file, out=folder / "poses", effects="elasticity", seed=POSES_SEED,
                              robot_seed=int(robot_seed)).measurement_path
    fit = run_fit_kinematics(data=poses, robot_path=robot_file, out=folder / "kinematics", params=params,
                             flexibility=flexibility)
    return fit.path, fit.summary


#: --speeds: the search's floor [mm/s] and bracket width (rx90 max-speed --min-speed, --speed-tolerance)
SPEEDS_FLOOR_MM_S = 50.0
SPEEDS_TOLERANCE = 0.01
#: --speeds: seams searched from a lower floor [mm/s]: corner_follow's curvature step saturates a wrist drive
#: from about 20 mm/s on (robot 18624, identified model with its elastic joints: no joint at i_max at 10 mm/s,
#: joint 4 at 20 mm/s, joints 4 and 6 at 35 mm/s), so above 50 mm/s no program is feasible at all
SEAM_FLOORS_MM_S = {"corner_follow": 10.0}
#: --speeds: the seams whose compensated program is welded at its compensated highest speed
WELDED_SEAMS = SEAMS


def _top(answer: dict) -> float | None:
    """The highest feasible speed of a max-speed answer (or of its ``compensated`` block) [mm/s]."""
    return answer["max_speed_mm_s"] if answer["max_speed_mm_s"] is not None else answer["highest_feasible_mm_s"]


def study_speeds(seam_file: Path, robot_file: Path, robot_seed: str, params: Path, flexibility: Path,
                 kinematics: Path | None, out: Path, min_speed_mm_s: float = SPEEDS_FLOOR_MM_S,
                 tolerance: float = SPEEDS_TOLERANCE, weld: bool = False) -> dict:
    """The highest feasible speed of one seam on one robot, uncompensated and compensated (``rx90 max-speed
    --compensated`` with the robot's identified model, fitted elastic joints and calibrated kinematics);
    with ``weld``, the compensated program at the compensated highest speed (``rx90 compensate --speed``)
    welded on that virtual robot (``rx90 measure seam --program``, the demo's ``elasticity`` plant) and its
    true focal point's peak (the tracker's view, start point located)."""
    from rx90.errors import Rx90Error
    from rx90.pipeline.compensate import run_compensate
    from rx90.pipeline.max_speed import run_max_speed
    from rx90.pipeline.measure import run_measure_seam

    folder = out / f"robot_{robot_seed}" / "max_speed"
    start = time.perf_counter()
    found = run_max_speed(seam_path_file=seam_file, robot_path=robot_file, out=folder, params=params,
                          flexibility=flexibility, kinematics=kinematics, compensated=True,
                          min_speed_mm_s=min_speed_mm_s, tolerance=tolerance,
                          command="benchmarks/study_compensation.py --speeds").summary
    c = found["compensated"]
    row = {"seam": found["seam"], "robot": robot_seed, "model": found["model"], "min_speed_mm_s": min_speed_mm_s,
           "uncompensated_mm_s": _top(found), "uncompensated_intervals_mm_s": found["feasible_intervals_mm_s"],
           "uncompensated_verdict": found["verdict"], "uncompensated_limiting": found["limiting"],
           "compensated_mm_s": _top(c), "compensated_intervals_mm_s": c["feasible_intervals_mm_s"],
           "compensated_verdict": c["verdict"], "compensated_limiting": c["limiting"], "compensated_cause": c["cause"],
           "runs": {**found["runs"], **c["runs"]}, "search_s": time.perf_counter() - start, "welded": None}
    v = row["compensated_mm_s"]
    if weld and v is not None:
        weld_folder = out / f"robot_{robot_seed}" / f"weld_{found['seam']}"
        try:
            comp = run_compensate(seam_path_file=seam_file, robot_path=robot_file, out=weld_folder / "program",
                                  params=params, flexibility=flexibility, kinematics=kinematics, speed_mm_s=v,
                                  command="benchmarks/study_compensation.py --speeds").summary
        except Rx90Error as exc:  # the search's program passed at this speed: a refusal here is a finding
            row["welded"] = {"speed_mm_s": v, "refused": exc.message}
            return row
        measured = run_measure_seam(robot=robot_file, seam=seam_file, out=weld_folder / "measure", effects="elasticity",
                                    seed=MEASURE_SEED, robot_seed=int(robot_seed), speed=v * 1e-3,
                                    program=Path(comp["program"]), command="benchmarks/study_compensation.py --speeds").summary
        row["welded"] = {"speed_mm_s": v, "predicted_peak_mm": comp["compensated_peak_mm"], "compensated_step": comp["compensated_step"],
                         "emergency_stop": measured["emergency_stop"],
                         "true_max_abs_error_y_mm": measured["true_max_abs_error_y_mm"],
                         "true_max_abs_error_z_mm": measured["true_max_abs_error_z_mm"],
                         "within": bool(measured["emergency_stop"] is None and max(
                             measured["true_max_abs_error_y_mm"], measured["true_max_abs_error_z_mm"]) <= TARGET_MM),
                         "program": comp["program"], "measurement": measured["measurement"]}
    return row


def weld_at(seam_file: Path, robot_file: Path, robot_seed: str, params: Path, flexibility: Path,
            kinematics: Path | None, folder: Path, speed_mm_s: float, rho: float = 0.0, margin_mm: float = 0.0,
            model_error_of: str = "deviation") -> dict:
    """The seam's program compensated at ``speed_mm_s`` (``rx90 compensate --speed``) welded on the virtual
    robot (``rx90 measure seam --program``): the predicted peaks per axis, the bound peak + ρ D + m, the
    true peaks, within ±0.1 mm."""
    from rx90.errors import Rx90Error
    from rx90.pipeline.compensate import run_compensate
    from rx90.pipeline.measure import run_measure_seam

    try:
        comp = run_compensate(seam_path_file=seam_file, robot_path=robot_file, out=folder / "program", params=params,
                              flexibility=flexibility, kinematics=kinematics, speed_mm_s=speed_mm_s,
                              command="benchmarks/study_compensation.py").summary
    except Rx90Error as exc:
        return {"speed_mm_s": speed_mm_s, "refused": exc.message}
    steps = comp["steps"]
    best = next(st for st in steps if st["step"] == comp["compensated_step"])
    measured = run_measure_seam(robot=robot_file, seam=seam_file, out=folder / "measure", effects="elasticity",
                                seed=MEASURE_SEED, robot_seed=int(robot_seed), speed=speed_mm_s * 1e-3,
                                program=Path(comp["program"]), command="benchmarks/study_compensation.py").summary
    true = [measured["true_max_abs_error_y_mm"], measured["true_max_abs_error_z_mm"]]
    predicted = [best["max_abs_error_y_mm"], best["max_abs_error_z_mm"]]
    prefix = "dynamic_max_abs_" if model_error_of == "dynamic" else "max_abs_error_"
    uncompensated = [steps[0][f"{prefix}y_mm"], steps[0][f"{prefix}z_mm"]]
    return {"speed_mm_s": speed_mm_s, "compensated_step": comp["compensated_step"], "predicted_mm": predicted,
            "uncompensated_predicted_mm": uncompensated,
            "bound_mm": [p + rho * u + margin_mm for p, u in zip(predicted, uncompensated)],
            "true_mm": true, "emergency_stop": measured["emergency_stop"],
            "within": bool(measured["emergency_stop"] is None and max(true) <= TARGET_MM),
            "program": comp["program"], "truth": measured.get("truth"), "measurement": measured["measurement"]}


def study_margin(seam_files: list[Path], robot_file: Path, robot_seed: str, params: Path, flexibility: Path,
                 kinematics: Path | None, out: Path, calibration_seam: Path, calibration_speed_mm_s: float,
                 margin_mm: float | str = 0.0, min_speed_mm_s: float = SPEEDS_FLOOR_MM_S,
                 tolerance: float = SPEEDS_TOLERANCE, model_error_of: str = "deviation", kinematics_summary: dict | None = None,
                 done=None) -> list[dict]:
    """The held-out protocol of the model-error margin on one robot: ρ measured on ``calibration_seam``
    compensated at ``calibration_speed_mm_s`` and welded (:func:`weld_at`, then ``load_model_error`` of its
    truth sidecar), then per seam of ``seam_files`` ``rx90 max-speed --compensated`` without and with
    ``--model-error-from`` (and ``--margin``), each answer's program welded. One row per seam; ``done``
    is called with each row as it finishes. ``margin_mm`` "calibration": the held-out maximum focal-point
    residual of the robot's kinematic calibration (``kinematics_summary``, ``rx90 fit-kinematics``: what
    the tracker sees that no dynamic model predicts); ``model_error_of``: ``rx90 max-speed
    --model-error-of``."""
    from rx90.errors import Rx90Error
    from rx90.pipeline.max_speed import load_model_error, run_max_speed

    if margin_mm == "calibration":
        if not kinematics_summary:
            raise SystemExit("--margin calibration needs --calibrate")
        margin_mm = float(kinematics_summary["held_out_after"]["max_mm"])
    margin_mm = float(margin_mm)

    base = out / f"robot_{robot_seed}"
    calibration = weld_at(calibration_seam, robot_file, robot_seed, params, flexibility, kinematics,
                          base / f"calibration_{calibration_seam.stem}", calibration_speed_mm_s)
    if calibration.get("refused"):
        raise SystemExit(f"robot {robot_seed}: the calibration seam is refused: {calibration['refused']}")
    try:
        measured = load_model_error(Path(calibration["truth"]), margin_mm=margin_mm, part=model_error_of)
        rho = measured["model_error"]
    except Rx90Error as exc:  # rho >= 1: the model explains nothing of the calibration seam on this robot
        measured, rho = {"refused": exc.message}, None
    rows = []
    for seam_file in seam_files:
        row = {"robot": robot_seed, "seam": seam_file.stem, "rho": rho, "margin_mm": margin_mm,
               "model_error_of": model_error_of,
               "calibration": {**calibration, "model_error": measured}}
        row["margin"] = {"compensated_mm_s": None, "refused": measured["refused"], "welded": None} if rho is None else None
        for label, kw, r, m in (("plain", {}, 0.0, 0.0),
                                ("margin", {"model_error_from": Path(calibration["truth"]), "margin_mm": margin_mm,
                                            "model_error_of": model_error_of}, rho, margin_mm)):
            variant = label if label == "plain" else (f"margin_{model_error_of}_{margin_mm:.4f}" + (
                "" if calibration_seam.stem == "line" else f"_from_{calibration_seam.stem}"))
            if rho is None and label == "margin":
                continue
            start = time.perf_counter()
            found = run_max_speed(seam_path_file=seam_file, robot_path=robot_file,
                                  out=base / f"max_speed_{variant}", params=params, flexibility=flexibility,
                                  kinematics=kinematics, compensated=True, min_speed_mm_s=min_speed_mm_s,
                                  tolerance=tolerance, command="benchmarks/study_compensation.py --margin-study", **kw).summary
            c = found["compensated"]
            v = _top(c)
            row[label] = {"compensated_mm_s": v, "intervals_mm_s": c["feasible_intervals_mm_s"], "verdict": c["verdict"],
                          "cause": c["cause"], "runs": c["runs"]["compensated"], "search_s": time.perf_counter() - start,
                          "welded": None if v is None else weld_at(seam_file, robot_file, robot_seed, params, flexibility,
                                                                     kinematics, base / f"weld_{variant}_{seam_file.stem}",
                                                                     v, r, m, model_error_of)}
        rows.append(row)
        if done:
            done(row)
    return rows


def margin_table(rows: list[dict]) -> str:
    lines = ["| robot | rho (calibration seam, axis: measured / predicted compensated / D [mm]) | margin [mm] | seam | "
             "compensated highest speed, no margin -> with margin [mm/s] | welded at the no-margin answer: predicted / "
             "true peak [mm] | within | welded at the margin answer: predicted / bound / true peak [mm] | within |",
             "|---|---|---|---|---|---|---|---|---|"]

    def weld(w, bound=False):
        if w is None:
            return "-", "-"
        if w.get("refused"):
            return f"refused: {w['refused']}", "no"
        text = f"{max(w['predicted_mm']):.4f}" + (f" / {max(w['bound_mm']):.4f}" if bound else "") + f" / {max(w['true_mm']):.4f}"
        return text + (" (emergency stop)" if w["emergency_stop"] else ""), "yes" if w["within"] else "no"

    for r in rows:
        cal = r["calibration"]
        if r["rho"] is None:
            true, pred = max(cal["true_mm"]), max(cal["predicted_mm"])
            rho = f"refused (measured {true:.4f} against predicted {pred:.4f} mm): {cal['model_error']['refused']}"
            lines.append(f"| {r['robot']} | {rho} | {r['margin_mm']:.4f} | {r['seam']} | "
                         f"{'none' if r['plain']['compensated_mm_s'] is None else format(r['plain']['compensated_mm_s'], '.1f')}"
                         f" -> none | {weld(r['plain']['welded'])[0]} | {weld(r['plain']['welded'])[1]} | - | - |")
            continue
        pa = cal["model_error"]["per_axis"]
        axis = max(pa, key=lambda a: pa[a]["rho"])
        rho = (f"{r['rho']:.4f}{' of the dynamic part' if r.get('model_error_of') == 'dynamic' else ''} ({axis}: "
               f"{pa[axis]['measured_mm']:.4f} / {pa[axis]['predicted_mm']:.4f} / {pa[axis]['uncompensated_mm']:.4f})")
        fmt = lambda v: "none" if v is None else f"{v:.1f}"  # noqa: E731
        a, b = r["plain"], r["margin"]
        wa, ia = weld(a["welded"])
        wb, ib = weld(b["welded"], bound=True)
        lines.append(f"| {r['robot']} | {rho} | {r['margin_mm']:.4f} | {r['seam']} | {fmt(a['compensated_mm_s'])} -> "
                     f"{fmt(b['compensated_mm_s'])} | {wa} | {ia} | {wb} | {ib} |")
    return "\n".join(lines) + "\n"


def speeds_table(rows: list[dict]) -> str:
    def fmt(v, row):
        return f"none (fails down to {row['min_speed_mm_s']:g})" if v is None else f"{v:.1f}"

    lines = ["| robot | seam | highest feasible, uncompensated [mm/s] | compensated [mm/s] | compensated: limited by | "
             "welded at that speed: predicted / true y / z [mm] | within ±0.1 mm |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        cause = r["compensated_cause"]
        limit = cause["kind"] + (f" {cause['axis']}" if cause.get("axis") else "") + \
            (f" joint {cause['joint']}" if cause.get("joint") else "") + (f": {cause['reason']}" if cause.get("reason") else "")
        w = r["welded"]
        welded = within = ""
        if w is not None and w.get("refused"):
            welded, within = f"refused: {w['refused']}", "no"
        elif w is not None:
            welded = (f"{w['predicted_peak_mm']:.4f} / {w['true_max_abs_error_y_mm']:.4f} / {w['true_max_abs_error_z_mm']:.4f}"
                      + (" (emergency stop)" if w["emergency_stop"] else ""))
            within = "yes" if w["within"] else "no"
        lines.append(f"| {r['robot']} | {r['seam']} | {fmt(r['uncompensated_mm_s'], r)} | {fmt(r['compensated_mm_s'], r)} | "
                     f"{limit} | {welded} | {within} |")
    return "\n".join(lines) + "\n"


def _peak(entry: dict, prefix: str) -> float:
    return max(entry[f"{prefix}y_mm"], entry[f"{prefix}z_mm"])


def tables(rows: list[dict]) -> str:
    lines = ["| seam | robot | step | predicted y / z [mm] | measured true y / z [mm] | measured, data-sheet kinematics y / z [mm] |",
             "|---|---|---|---|---|---|"]
    for row in rows:
        for seed, measured in row["measured"].items():
            for p, m in zip(row["predicted"][seed], measured):
                step = p["step"] + ("" if p.get("kept", True) else " (not kept)")
                lines.append(f"| {row['seam']} | {seed} | {step} | {p['max_abs_error_y_mm']:.4f} / {p['max_abs_error_z_mm']:.4f} "
                             f"| {m['true_max_abs_error_y_mm']:.4f} / {m['true_max_abs_error_z_mm']:.4f} "
                             f"| {m['true_data_sheet_kinematics_max_abs_error_y_mm']:.4f} / "
                             f"{m['true_data_sheet_kinematics_max_abs_error_z_mm']:.4f} |")
    lines += ["", "| seam | robot | true peak uncompensated -> compensated [mm] | ratio | within ±0.1 mm | "
              "data-sheet kinematics: uncompensated -> compensated [mm] | ratio | within | refused |", "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for seed, measured in row["measured"].items():
            best = row["best"][seed]
            a, b = measured[0], measured[best]
            t0, t1 = _peak(a, "true_max_abs_error_"), _peak(b, "true_max_abs_error_")
            k0, k1 = _peak(a, "true_data_sheet_kinematics_max_abs_error_"), _peak(b, "true_data_sheet_kinematics_max_abs_error_")
            lines.append(f"| {row['seam']} | {seed} | {t0:.4f} -> {t1:.4f} | {t0 / t1:.1f} | {'yes' if t1 <= TARGET_MM else 'no'} "
                         f"| {k0:.4f} -> {k1:.4f} | {k0 / k1:.1f} | {'yes' if k1 <= TARGET_MM else 'no'} "
                         f"| {row['refused'][seed] or ''} |")
    return "\n".join(lines) + "\n"


def fleet_models(folder: Path) -> dict:
    """``{seed: (params, flexibility)}`` of a fleet study's output (benchmarks/study_fleet.py): every robot that
    finished its identification, closed-loop fit and flexibility fit, with its OWN model
    (``robotN/tracking/params.parquet``, ``robotN/flexibility/flexibility.json``)."""
    models = {}
    for robot in sorted(folder.glob("robot*")):
        params, flexibility = robot / "tracking" / "params.parquet", robot / "flexibility" / "flexibility.json"
        if robot.name[5:].isdigit() and params.is_file() and flexibility.is_file():
            models[robot.name[5:]] = (params, flexibility)
    if not models:
        raise SystemExit(f"{folder}: no robotN folder with tracking/params.parquet and flexibility/flexibility.json")
    return models


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=Path, default=None)
    parser.add_argument("--flexibility", type=Path, default=None)
    parser.add_argument("--fleet", type=Path, default=None,
                        help="a fleet study's output folder: every finished robot compensated with its own identified, "
                             "fitted model (instead of --params/--flexibility/--robot-seeds)")
    parser.add_argument("--robot", type=Path, default=Path("configs/robots/rx90b.yaml"))
    parser.add_argument("--seams", default=",".join(SEAMS))
    parser.add_argument("--robot-seeds", default="9017", help="virtual robots to weld on (9017: the demo's)")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--identified", type=Path, default=None,
                        help="the demo's identify/params.parquet: refit the flexibility (tap + static load) on every "
                             "robot seed but the demo's with it; without, every robot gets --flexibility")
    parser.add_argument("--fleet-robots", default=None, help="with --fleet: only these robot seeds (comma list)")
    parser.add_argument("--calibrate", action="store_true",
                        help="per robot: measure tracker poses (160) and fit its kinematics (rx90 measure poses, "
                             "rx90 fit-kinematics) before compensating; the model then has the calibrated geometry")
    parser.add_argument("--speeds", action="store_true",
                        help="instead of the 100 mm/s study: per robot and seam the highest feasible speed uncompensated "
                             "and compensated (rx90 max-speed --compensated with the robot's model, elastic joints and, "
                             "with --calibrate, kinematics), and corner_follow's compensated program welded at its "
                             "compensated highest speed -> OUT/speeds.json, OUT/speeds.md")
    parser.add_argument("--min-speed", type=float, default=SPEEDS_FLOOR_MM_S, help="with --speeds: the search's floor [mm/s]")
    parser.add_argument("--margin-study", action="store_true",
                        help="the model-error margin, held out: per robot rho measured on --calibration-seam (compensated "
                             "at --calibration-speed, welded), then each of --seams searched with rx90 max-speed "
                             "--compensated without and with --model-error-from (and --margin), each answer welded -> "
                             "OUT/margin.json, OUT/margin.md")
    parser.add_argument("--calibration-seam", default="line", help="with --margin-study: the seam rho is measured on")
    parser.add_argument("--calibration-speed", type=float, default=100.0, help="with --margin-study: its speed [mm/s]")
    parser.add_argument("--margin", default="0", help="with --margin-study: rx90 max-speed --margin [mm], or "
                        "'calibration': the held-out max residual of the robot's kinematic calibration (--calibrate)")
    parser.add_argument("--model-error-of", default="deviation", choices=("deviation", "dynamic"),
                        help="with --margin-study: rx90 max-speed --model-error-of")
    parser.add_argument("--out", type=Path, default=Path("artefacts/compensation"))
    args = parser.parse_args(argv)
    from rx90.virtual.robot import ROBOT_SEED

    if args.fleet is not None:
        models = fleet_models(args.fleet)
        if args.fleet_robots:
            wanted = args.fleet_robots.split(",")
            models = {k: v for k, v in models.items() if k in wanted}
        seeds = [int(s) for s in models]
    else:
        if args.params is None or args.flexibility is None:
            parser.error("give --fleet DIR, or --params and --flexibility")
        seeds = [int(s) for s in args.robot_seeds.split(",")]
        models = {}
        for seed in seeds:
            if args.identified is not None and seed != ROBOT_SEED:
                start = time.perf_counter()
                models[str(seed)] = (args.params, refit_flexibility(seed, args.robot, args.identified, args.out))
                print(f"robot {seed}: flexibility refitted in {time.perf_counter() - start:.0f} s", flush=True)
            else:
                models[str(seed)] = (args.params, args.flexibility)
    kinematics, calibration = None, {}
    if args.calibrate:
        kinematics = {}
        for seed, (params, flexibility) in models.items():
            start = time.perf_counter()
            kinematics[seed], calibration[seed] = calibrate_kinematics(seed, args.robot, params, flexibility, args.out)
            c = calibration[seed]
            print(f"robot {seed}: kinematics calibrated in {time.perf_counter() - start:.0f} s, held-out focal point "
                  f"rms {c['held_out_before']['rms_mm']:.4f} -> {c['held_out_after']['rms_mm']:.4f} mm, max "
                  f"{c['held_out_before']['max_mm']:.4f} -> {c['held_out_after']['max_mm']:.4f} mm", flush=True)
    if args.margin_study:
        return _margin(args, models, kinematics, calibration)
    if args.speeds:
        return _speeds(args, models, kinematics, calibration)
    rows = []
    for name in args.seams.split(","):
        start = time.perf_counter()
        rows.append(study_seam(Path("configs/seams") / f"{name}.yaml", args.robot, models, args.iterations, kinematics))
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    study = {"models": {k: [str(p), str(f)] for k, (p, f) in models.items()}, "robot_seeds": seeds, "rows": rows,
             "kinematics": {k: str(v) for k, v in (kinematics or {}).items()}, "calibration": calibration}
    (args.out / "study.json").write_text(json.dumps(study, indent=1))
    (args.out / "study.md").write_text(tables(rows))
    print(tables(rows))
    return study


def _margin(args, models: dict, kinematics: dict | None, calibration: dict) -> dict:
    """--margin-study: robot by robot, each row written as it finishes."""
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []

    def done(row):
        rows.append(row)
        a, b = row["plain"], row["margin"]
        print(f"robot {row['robot']} {row['seam']}: rho {row['rho']}; compensated {a['compensated_mm_s']} -> "
              f"{b['compensated_mm_s']} mm/s with the margin; welded there {b['welded']}", flush=True)
        study = {"commit": commit, "calibration_seam": args.calibration_seam, "calibration_speed_mm_s": args.calibration_speed,
                 "margin_mm": args.margin, "model_error_of": args.model_error_of, "min_speed_mm_s": args.min_speed, "speed_tolerance": SPEEDS_TOLERANCE,
                 "models": {k: [str(p), str(f)] for k, (p, f) in models.items()},
                 "kinematics": {k: str(v) for k, v in (kinematics or {}).items()}, "calibration": calibration, "rows": rows}
        (args.out / "margin.json").write_text(json.dumps(study, indent=1))
        (args.out / "margin.md").write_text(margin_table(rows))

    seams = [Path("configs/seams") / f"{name}.yaml" for name in args.seams.split(",")]
    for seed, (params, flexibility) in models.items():
        study_margin(seams, args.robot, seed, params, flexibility, (kinematics or {}).get(seed), args.out,
                     Path("configs/seams") / f"{args.calibration_seam}.yaml", args.calibration_speed,
                     margin_mm=args.margin if args.margin == "calibration" else float(args.margin),
                     min_speed_mm_s=args.min_speed, model_error_of=args.model_error_of,
                     kinematics_summary=calibration.get(seed), done=done)
    print(margin_table(rows))
    return {"rows": rows}


def _speeds(args, models: dict, kinematics: dict | None, calibration: dict) -> dict:
    """--speeds: robot by robot (each row written as it finishes: an interrupted run keeps its rows)."""
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed, (params, flexibility) in models.items():
        for name in args.seams.split(","):
            rows.append(study_speeds(Path("configs/seams") / f"{name}.yaml", args.robot, seed, params, flexibility,
                                     (kinematics or {}).get(seed), args.out,
                                     min_speed_mm_s=min(args.min_speed, SEAM_FLOORS_MM_S.get(name, args.min_speed)),
                                     weld=name in WELDED_SEAMS))
            r = rows[-1]
            print(f"robot {seed} {name}: uncompensated {r['uncompensated_mm_s']}, compensated {r['compensated_mm_s']} mm/s "
                  f"({r['search_s']:.0f} s)" + (f"; welded {r['welded']}" if r["welded"] else ""), flush=True)
            study = {"commit": commit, "min_speed_mm_s": args.min_speed, "seam_floors_mm_s": SEAM_FLOORS_MM_S,
                     "speed_tolerance": SPEEDS_TOLERANCE,
                     "models": {k: [str(p), str(f)] for k, (p, f) in models.items()},
                     "kinematics": {k: str(v) for k, v in (kinematics or {}).items()}, "calibration": calibration,
                     "rows": rows}
            (args.out / "speeds.json").write_text(json.dumps(study, indent=1))
            (args.out / "speeds.md").write_text(speeds_table(rows))
    print(speeds_table(rows))
    return study


if __name__ == "__main__":
    main()
