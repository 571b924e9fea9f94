"""Stage ``rx90 simulate --seam S.yaml``: will the focal point stay within tolerance? (thesis 5.4-5.5)

Seam file -> 250 Hz Cartesian reference (:mod:`rx90.model.seam.geometry`) -> checks before any simulation
(reachable, within joint position and velocity limits, away from the wrist singularity) ->
``ik_path`` -> closed-loop simulation (:func:`rx90.model.closed_loop.simulate`) with the identified
model (params/1) or the config's priors -> path error of the focal point in the seam frame (x along
the travel, y lateral, z along the beam) against the tolerance band — what lands on the seam: the
link-side focal point against the seam, the elastic joints' static sag included, less only the
start-point offset that locating the workpiece removes (``--taught``: a taught program's view, the
sag left out; :func:`rx90.model.seam.run.run_one`), its static and dynamic parts beside it in the
table, summary and figure; ``--program`` runs a compensated program (``rx90 compensate``) instead
of the seam's joint path; stretches out of tolerance
with their peak and the joints that reverse velocity or reach a limit there; sweeps over speed and
corner radius.

Writes simulation/1 (``<name>.parquet``, one row per 1 kHz sample) with the events in its
metadata, a summary JSON and figures (path error against travelled distance with the tolerance
band, thesis figs 5.6, 5.10, 5.12, 5.14; joint errors; torques); a sweep adds ``sweep.parquet``
and an overlay figure. ``--method ltv`` replaces the arm by the linear time-varying model of
thesis 5.3 (:mod:`rx90.pipeline.preprocess`); ``--check`` runs the nonlinear model beside it.
``--bands`` adds the ±2σ path-error band from the identification covariance (issue 18). A speed
or radius sweep with ``--method ltv`` linearises the path once per radius and time-scales it for
each speed (:mod:`rx90.model.seam.speed`) instead of preprocessing every run.

Effects appended to the model by ``rx90 diagnose`` (params/1 rows of group ``effect``,
:func:`rx90.pipeline.models.load_appended_effects`) are simulated with both methods
(:func:`rx90.model.seam.run.effects_in_loop`): friction-type effects natively, as changed rows of the model's friction
block acting on the simulated motion (Coulomb and direction-dependent levels, a viscous offset
where exact); the others as the extra torque T^(x) = -τ_effect along the reference (the motors
must supply it: measured = model + τ_effect), unknown to the controller.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json, save_table
from rx90.config import SeamConfig, load_seam_config
from rx90.errors import Rx90Error
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.model.seam.geometry import seam_path
from rx90.model.seam.run import SimulationRun, joint_path, run_one, seam_path_error  # noqa: F401  (API)
from rx90.model.seam.bands import path_error_band
from rx90.model.seam.speed import linearise_path, speed_ltv_model
from rx90.pipeline.models import (SVD_FILE_NAME, load_appended_effects, elastic_joints, load_covariance, load_ltv,
                                  load_program, model_text, robot_from_params)
from rx90.schemas import MEASUREMENT, SIMULATION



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
    bands: bool = False,
    program: Path | None = None,
    taught: bool = False,
    kinematics: Path | None = None,
    command: str = "rx90 simulate",
    progress: Callable[[str], None] | None = None,
) -> SimulateResult:
    """Simulate a seam (and a sweep over speed and radius) and write simulation/1 artefacts.

    ``flexible``: elastic joints from the robot config's ``flexibility``; ``flexibility``: from an
    identified flexibility/1 file (implies ``flexible``). ``bands``: the ±2σ path-error band of
    each run from the identification covariance (``svd.h5`` beside ``params``,
    :func:`rx90.pipeline.models.load_covariance`; refused without one) by the forward
    sensitivities of :func:`rx90.model.seam.bands.path_error_band` on the speed-scaled LTV model of the
    run's reference (:mod:`rx90.model.seam.speed`): table columns ``band_sigma_y``, ``band_sigma_z``
    [m], summary ``band`` (σ, band peak, probability of leaving the tolerance), drawn on the
    path-error figure. ``kinematics``: the model's geometry calibrated by ``rx90 fit-kinematics``
    (kinematics/1; :func:`rx90.pipeline.models.robot_from_params`).
    """
    if method not in ("nonlinear", "ltv"):
        raise Rx90Error(f"unknown method {method!r}; expected 'nonlinear' or 'ltv'", field="--method")
    if (check or ltv_file is not None) and method != "ltv":
        raise Rx90Error("--check and --ltv compare or use the perturbation method; add --method ltv", field="--method")
    seam_path_file, robot_path, out = Path(seam_path_file), Path(robot_path), Path(out)
    seam = load_seam_config(seam_path_file)
    if radii_mm and seam.type == "line":
        raise Rx90Error("a line seam has no corner radius to sweep", file=seam_path_file, field="--radius")
    if program is not None and (speeds_mm_s or radii_mm or method != "nonlinear" or bands):
        raise Rx90Error("a program holds the set-points of one speed and radius, run by the nonlinear model; "
                        "drop the sweep, --method ltv and --bands", field="--program")
    inputs = [seam_path_file] + [p for p in (params, ltv_file, compare, flexibility, program, kinematics) if p is not None]
    if bands and params is not None and (Path(params).parent / SVD_FILE_NAME).is_file():
        inputs.append(Path(params).parent / SVD_FILE_NAME)
    if compare is not None and (speeds_mm_s or radii_mm):
        raise Rx90Error("a measured seam run is compared with one simulation; drop the sweep", field="--compare")
    arguments = {"method": method, "speeds_mm_s": list(speeds_mm_s or []), "radii_mm": list(radii_mm or []), "seed": seed,
                 "check": check, "flexible": flexible or flexibility is not None, "bands": bands, "taught": taught}
    if ltv_file is not None and (speeds_mm_s or radii_mm):
        raise Rx90Error("an LTV file holds one nominal trajectory; sweep without --ltv (it linearises the path once and scales it per speed)", field="--ltv")
    summary_path = out / f"{seam.name}.summary.json"
    if not force and summary_path.exists() and is_up_to_date(summary_path, inputs, [robot_path], arguments):
        stored = load_json(summary_path)
        runs = [SimulationRun(r["speed_mm_s"] * 1e-3, r["radius_mm"], pd.DataFrame(), r) for r in stored["runs"]]
        return SimulateResult(runs, [Path(p) for p in stored.get("figures", [])], summary_path, skipped=True)
    robot = robot_from_params(robot_path, params, kinematics=kinematics)
    covariance = load_covariance(params, robot) if bands else None  # refused here, before any simulation
    elastic, source = elastic_joints(robot, flexibility, flexible)  # a bad file or config fails here, before any run
    effects = []
    if params is not None:
        effects = load_appended_effects(params, robot)  # appended by rx90 diagnose (empty for a plain model)
    speeds = [None] if not speeds_mm_s else [v * 1e-3 for v in speeds_mm_s]
    radii = [None] if not radii_mm else [r * 1e-3 for r in radii_mm]
    combos = list(itertools.product(speeds, radii))
    # check every combination before simulating any (an unreachable sweep point fails fast)
    references = {}
    for speed, radius in combos:
        sp = seam_path(seam, speed=speed, radius=radius)
        references[speed, radius] = (sp, *joint_path(robot, seam, sp))
    programmed = None
    if program is not None:
        sp = references[speeds[0], radii[0]][0]
        q_program, qd_program, _ = load_program(program, seam.name, sp.path.t)
        programmed = (q_program, qd_program)
    path_models = {}
    runs = []
    out.mkdir(parents=True, exist_ok=True)
    ltv_loader = None if ltv_file is None else (lambda nominal: load_ltv(ltv_file, nominal, robot=robot))
    model = model_text(params, kinematics=kinematics, elastic=elastic, source=source)
    if effects:
        model += " with appended effects " + ", ".join(term.label for term, _ in effects)
    for speed, radius in combos:
        if progress:
            progress(f"{seam.name}: {(speed or seam.speed) * 1e3:.0f} mm/s" + (f", r = {radius * 1e3:g} mm" if radius else ""))
        loader = ltv_loader
        if method == "ltv" and ltv_loader is None and len(combos) > 1:  # a sweep: one path linearisation per radius
            sp, q_ref, qd_ref = references[speed, radius]
            if radius not in path_models:
                path_models[radius] = linearise_path(robot, seam, radius=radius, reference=(sp, q_ref))
            scaled = speed_ltv_model(path_models[radius], robot, sp, q_ref, qd_ref)
            loader = lambda expected_nominal_hash, scaled=scaled: scaled  # noqa: E731  (hash checked downstream)
        run = run_one(robot, seam, speed=speed, radius=radius, seed=seed, method=method, ltv_loader=loader, check=check,
                      effects=effects, flexibility=elastic, reference=references[speed, radius], program=programmed,
                      taught=taught)
        run.summary["model"] = model
        if program is not None:
            run.summary["program"] = str(program)
        if covariance is not None:
            if progress:
                progress(f"{seam.name}: path-error band")
            sp, q_ref, qd_ref = references[speed, radius]
            if radius not in path_models:
                path_models[radius] = linearise_path(robot, seam, radius=radius, reference=(sp, q_ref))
            elastic_kwargs = {} if elastic is None else {"joint_stiffness": elastic[0], "joint_damping": elastic[1]}
            band = path_error_band(robot, sp, q_ref, qd_ref, covariance=covariance, seed=seed,
                                   ltv_model=speed_ltv_model(path_models[radius], robot, sp, q_ref, qd_ref),
                                   nominal_error=run.table[["error_x", "error_y", "error_z"]].to_numpy(), **elastic_kwargs)
            for k, axis in enumerate("yz"):
                column = np.full(len(run.table), np.nan)
                column[: band.sigma.shape[0]] = band.sigma[:, k]
                run.table[f"band_sigma_{axis}"] = column
            run.summary["band"] = band.summary()
        tag = seam.name if len(combos) == 1 else f"{seam.name}_v{run.speed * 1e3:.0f}" + (f"_r{run.radius * 1e3:g}" if radius else "")
        prov = Provenance.new(SIMULATION.id, command, arguments, inputs=inputs, configs=[robot_path],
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
        save_table(out / f"{seam.name}_sweep.parquet", sweep, Provenance.new(SIMULATION.id, command, arguments, inputs=inputs, configs=[robot_path], extra={"seam": seam.name}))
    prov = Provenance.new(SIMULATION.id, command, arguments, inputs=inputs, configs=[robot_path], extra={"seam": seam.name})
    save_json(summary_path, {"runs": [r.summary for r in runs], "figures": [str(f) for f in figures]}, prov)
    return SimulateResult(runs, figures, summary_path)


def _label(run: SimulationRun) -> str:
    text = f"{run.speed * 1e3:.0f} mm/s"
    return text + (f", r = {run.radius * 1e3:g} mm" if run.radius is not None else "")


def _measured_path_error(path: Path, seam: SeamConfig, columns=("path_error_y", "path_error_z")):
    """A measured seam run (measurement/1 with t and ``columns`` [m], e.g. rx90 measure seam); None when the
    file lacks optional ``columns`` other than the resolver-side path error."""
    from rx90.artefacts import load_table

    df, prov = load_table(path, MEASUREMENT.id, required_columns=("t", "path_error_y", "path_error_z"),
                          numeric_columns=("t", "path_error_y", "path_error_z"))
    measured_seam = prov.extra.get("seam")
    if measured_seam is not None and measured_seam != seam.name:
        raise Rx90Error(f"measured on seam {measured_seam!r}, not {seam.name!r}", file=path, field="seam")
    if not all(c in df for c in columns):
        return None
    return df["t"].to_numpy(float), df[list(columns)].to_numpy(float)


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
    out = {
        "measured": str(measured),
        "max_abs_difference_mm": (np.abs(difference).max(axis=0) * 1e3).tolist(),
        "rms_difference_mm": (np.sqrt(np.mean(difference**2, axis=0)) * 1e3).tolist(),
        "max_abs_measured_mm": (np.abs(e_meas).max(axis=0) * 1e3).tolist(),
    }
    tracker = _measured_path_error(measured, seam, ("tracker_error_y", "tracker_error_z"))
    if tracker is not None and not run.summary.get("view", "").startswith("taught"):
        out.update(_true_comparison(run, *tracker))
    return out


def _true_comparison(run: SimulationRun, t_meas: np.ndarray, e_true: np.ndarray) -> dict:
    """The verdict's path error (link side, start point located) against the measured true focal point's
    (the tracker's, located the same way: less its value at the first sample, the robot at rest on
    the start point) [mm]."""
    located = e_true - e_true[0]
    t_sim = run.table["t"].to_numpy()
    inside = (t_meas >= t_sim[0]) & (t_meas <= t_sim[-1])
    predicted = np.column_stack([np.interp(t_meas[inside], t_sim, run.table[f"error_{a}"]) for a in "yz"])
    difference = predicted - located[inside]
    return {"true_max_abs_difference_mm": (np.abs(difference).max(axis=0) * 1e3).tolist(),
            "true_rms_difference_mm": (np.sqrt(np.mean(difference**2, axis=0)) * 1e3).tolist(),
            "true_max_abs_measured_mm": (np.abs(located).max(axis=0) * 1e3).tolist(),
            "true_max_abs_predicted_mm": (np.abs(predicted).max(axis=0) * 1e3).tolist()}


def _comparison_figure(path: Path, run: SimulationRun, measured: Path, seam: SeamConfig) -> Path:
    plt = pyplot()
    t_meas, e_meas = _measured_path_error(measured, seam)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    tracker = _measured_path_error(measured, seam, ("tracker_error_y", "tracker_error_z"))
    true_view = tracker is not None and "true_max_abs_difference_mm" in run.summary["comparison"]
    for k, (ax, axis, tol) in enumerate(zip(axes, "yz", (seam.tolerance.lateral, seam.tolerance.vertical))):
        ax.plot(t_meas, e_meas[:, k] * 1e3, lw=0.9, label="measured, resolver side (virtual robot's log)")
        ax.plot(run.table["t"], run.table[f"{_as_logged(run)}{axis}"] * 1e3, lw=0.9, label="predicted, resolver side")
        if true_view:
            ax.plot(tracker[0], (tracker[1][:, k] - tracker[1][0, k]) * 1e3, lw=0.9,
                    label="measured true focal point (tracker, start point located)")
            ax.plot(run.table["t"], run.table[f"error_{axis}"] * 1e3, lw=0.9, ls="--", label="predicted, link side (the verdict)")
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
    banded = [run for run in runs if "band_sigma_y" in run.table]
    fig, axes = plt.subplots(3 if banded else 2, 1, figsize=(10, 8 if banded else 6), sharex=True)
    if banded:  # the band is µm wide on a ±0.1 mm scale: its half-width gets a panel of its own
        for run in banded:
            sigmas = run.summary["band"]["sigmas"]
            for axis, style in (("y", "-"), ("z", "--")):
                axes[2].plot(run.table["distance"] * 1e3, sigmas * run.table[f"band_sigma_{axis}"] * 1e6, ls=style, lw=0.9,
                             label=f"{_label(run)}, {axis}")
        axes[2].set_ylabel(f"band half-width {sigmas:g}σ [µm]")
        axes[2].grid(True, alpha=0.3)
        axes[2].legend(fontsize=7, ncol=2)
    for ax, axis, tol, name in ((axes[0], "y", seam.tolerance.lateral, "lateral y"), (axes[1], "z", seam.tolerance.vertical, "vertical z")):
        for run in runs:
            line, = ax.plot(run.table["distance"] * 1e3, run.table[f"error_{axis}"] * 1e3, lw=0.9, label=_label(run))
            if f"band_sigma_{axis}" in run.table:
                sigmas = run.summary["band"]["sigmas"]
                centre, half = run.table[f"error_{axis}"] * 1e3, sigmas * run.table[f"band_sigma_{axis}"] * 1e3
                ax.fill_between(run.table["distance"] * 1e3, centre - half, centre + half, color=line.get_color(),
                                alpha=0.3, lw=0, label=f"±{sigmas:g}σ (identification covariance)")
            if len(runs) == 1 and _as_logged(run) != "error_":
                ax.plot(run.table["distance"] * 1e3, run.table[f"resolver_error_{axis}"] * 1e3, lw=0.7, ls="--",
                        color=line.get_color(), alpha=0.7, label="resolver side (what the log shows)")
            if len(runs) == 1 and not run.summary.get("view", "").startswith("taught"):
                offset = run.summary["located_offset_mm"][1 if axis == "y" else 2]
                ax.plot(run.table["distance"] * 1e3, run.table[f"static_error_{axis}"] * 1e3 - offset, lw=0.8, ls=":",
                        color="tab:green", label="static part (at rest on the program, located)")
                ax.plot(run.table["distance"] * 1e3, run.table[f"dynamic_error_{axis}"] * 1e3, lw=0.8, ls="-.",
                        color="tab:purple", label="dynamic part (what the motion adds)")
            for from_mm, to_mm in run.summary["out_of_tolerance"]:
                ax.axvspan(from_mm, to_mm, color="red", alpha=0.08)
            saturated = run.summary.get("current_limit", []) if len(runs) == 1 else []
            for k, at in enumerate(sorted({round(c[end], 1) for c in saturated for end in ("from_mm", "to_mm")})):
                joints = ", ".join(str(c["joint"]) for c in saturated)
                ax.axvline(at, color="tab:orange", lw=0.8, ls=(0, (1, 1)),
                           label=None if k else f"a current limit reached, first and last (joints {joints})")
        ax.axhline(tol * 1e3, color="k", ls="--", lw=0.8)
        ax.axhline(-tol * 1e3, color="k", ls="--", lw=0.8, label=f"tolerance ±{tol * 1e3:g} mm")
        ax.set_ylabel(f"{name} error [mm]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    axes[-1].set_xlabel("travelled distance along the seam [mm]")
    verdict = "within tolerance" if all(r.summary["within_tolerance"] for r in runs) else "OUT OF TOLERANCE"
    view = runs[0].summary.get("view", "")
    elastic = (" with elastic joints, link side" if runs[0].summary.get("flexible") else "") + \
        (", taught (static sag excluded)" if view.startswith("taught") else ", start point located")
    compensated = ", compensated program" if runs[0].summary.get("compensated") else ""
    fig.suptitle(f"Seam {seam.name}: focal-point path error{elastic}{compensated} ({verdict})")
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
