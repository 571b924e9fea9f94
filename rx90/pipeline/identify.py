"""Stages ``rx90 identify`` and ``rx90 validate`` (thesis 4.3-4.4).

identify: measurement/1 file(s) (or time windows of them) + robot config (+ friction/1 for the fixed
nonlinear friction parameters) -> records with their parallel filter
(:func:`rx90.pipeline.measurements.records_of`) -> the filtered, decimated regressor (4.29) of every
candidate friction law at reversals, accumulated in time blocks (:func:`rx90.model.identification.problem.build_problem`)
-> friction law and rank by time-block cross-validation (:func:`rx90.model.identification.estimate.select_model`) -> scaled truncated
SVD with null-space shaping (:class:`~rx90.model.identification.solvers.TruncatedSVDIdentifier`), then by
default the physically consistent estimate (:class:`~rx90.model.identification.consistent.ConsistentIdentifier`)
-> params/1, svd/1 (HDF5, with the covariance) and figures (figs 4.6, 4.7, 4.9, 4.10, 4.13).
validate: a params/1 model on another measurement -> residual per joint at the raw rate and through
the parallel filter (validation/1) and a figure.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_hdf5, save_json
from rx90.errors import Rx90Error
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.model.identification.estimate import CV_BLOCKS, IDENTIFY_METHODS, PRESLIDING_CANDIDATES, identify_records
from rx90.model.identification.solvers import TruncatedSVDIdentifier
from rx90.model.identification.problem import build_problem, mode_label, raw_residuals
from rx90.model.arm.robot import Robot, friction_warnings, load_robot
from rx90.model.identification.parallel_filter import ParallelFilter
from rx90.model.identification.verdict import joint_verdict, parameter_joints, parameter_uncertainty
from rx90.pipeline.measurements import records_of
from rx90.pipeline.models import (SVD_FILE_NAME, load_appended_effects, load_cabinet, load_covariance, load_params, read_friction,
                                  model_presliding, params_vector, presliding_mode, robot_from_params, save_params)
from rx90.schemas import PARAMS, SVD, VALIDATION

N = 6


@dataclass
class IdentifyResult:
    params_path: Path
    svd_path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False


def _candidates(robot: Robot, presliding: str | None) -> list[tuple[str, float]]:
    if presliding in (None, "auto"):
        return list(PRESLIDING_CANDIDATES)
    return [(presliding_mode(robot, presliding), 1.0)]


FRICTION_MAGNITUDES = ("combined", "free")


def check_numbers(*, n_singular: int | None = None, threshold: float | None = None, decimation: int | None = None) -> None:
    """Refuse numeric options that no data can make sense of, before anything is read."""
    import math

    if n_singular is not None and n_singular < 1:
        raise Rx90Error(f"must be at least 1 (or left out: chosen by cross-validation), got {n_singular}", field="--singular-values")
    if threshold is not None and not (math.isfinite(threshold) and threshold > 0):
        raise Rx90Error(f"must be a positive multiple of the noise std, got {threshold:g}", field="--threshold")
    if decimation is not None and decimation < 1:
        raise Rx90Error(f"must be a whole number >= 1, got {decimation}", field="--decimate")


def run_identify(
    *,
    robot_path: Path,
    data: Sequence[Path],
    out: Path,
    friction: Path | None = None,
    shape_toward: Path | None = None,
    n_singular: int | None = None,
    threshold: float = 10.0,
    presliding: str | None = None,
    bandwidth_hz: float | None = None,
    cutoff_hz: float | None = None,
    decimation: int | None = None,
    windows: Sequence[tuple[float, float]] | None = None,
    method: str = "consistent",
    friction_magnitudes: str = "combined",
    row_scaling: str | None = None,
    cabinet: Path | None = None,
    force: bool = False,
    figures: bool = True,
    command: str = "rx90 identify",
    progress: Callable[[str], None] | None = None,
) -> IdentifyResult:
    """Identify the robot's parameters from measurements; write params/1, svd/1 and figures to ``out``.

    The torques and every regressor column pass through one zero-phase low-pass and decimation
    (``cutoff_hz``/``decimation``, default from the motion's band: :func:`records_of`); the friction
    at reversals (``presliding``: a mode, or None/"auto" to compare :data:`PRESLIDING_CANDIDATES`)
    and the number of singular values (``n_singular``, default by cross-validation) are chosen
    from the held-out residual of time blocks; ``threshold`` is the thesis's 10 s rule, reported
    beside it with the noise estimated from the repeats or the spectrum. ``method``: "svd" (the
    thesis's scaled truncated SVD with null-space shaping) or "consistent" (default; the same problem with
    every link's pseudo-inertia positive semidefinite, signs of motor inertias, friction and spring
    stiffness, and the directions the SVD did not keep pulled toward the prior:
    :class:`~rx90.model.identification.consistent.ConsistentIdentifier`). ``figures``: False writes no figures
    (the summary lists none); figures are not part of the up-to-date check.

    ``friction_magnitudes`` (with ``friction``): "combined" (default) adds friction/1's magnitudes
    (T_aBL, c_v, T_vl per model) with their standard errors as measured values to the torque rows
    (:meth:`~rx90.model.identification.problem.Problem.add_measured_values`, Gautier's global identification):
    the steady-state Stribeck curve measures the level of friction at low speed directly, which the
    excitation sees only at its reversals, through the pre-sliding law. "free": the torques alone
    decide them, the thesis's 82-parameter solve (4.28). The thesis identifies them free; on the
    virtual robot that moved the low-speed levels of joints 1 and 4 32-34 % above the Stribeck
    fit's (which is within 7 % of the plant's), and every start and creeping reversal of the
    closed loop with them (issue #17).

    ``row_scaling``: how the six joints' rows are balanced (4.67-4.68,
    :func:`~rx90.model.identification.problem.row_scaling_of`): "max_joint_torque" (the config's drive
    limits, as the thesis) or "measured" (1/rms of each joint's measured torque); default the robot
    config's ``drive.identification_row_scaling``.

    ``method`` "wls", "iv" or "auto" (:func:`~rx90.model.identification.estimate.estimate_candidates`):
    the summary's ``estimators`` lists each one's held-out residual (IV: its iterations); ``cabinet``
    (a fitted cabinet.json, :func:`~rx90.pipeline.models.load_cabinet`): the controller IV's
    instruments are simulated with (default the config's).
    """
    if method not in IDENTIFY_METHODS:
        raise Rx90Error(f"method must be one of {list(IDENTIFY_METHODS)}, got {method!r}", field="--method")
    if friction_magnitudes not in FRICTION_MAGNITUDES:
        raise Rx90Error(f"friction magnitudes must be one of {list(FRICTION_MAGNITUDES)}, got {friction_magnitudes!r}",
                        field="--friction-magnitudes")
    robot_path, out = Path(robot_path), Path(out)
    data = [Path(p) for p in data]
    if not data:
        raise Rx90Error("give at least one measurement (--data)", field="--data")
    check_numbers(n_singular=n_singular, threshold=threshold, decimation=decimation)
    params_path, svd_path, summary_path = out / "params.parquet", out / "svd.h5", out / "identify.summary.json"
    inputs = data + [p for p in (friction, shape_toward, cabinet) if p is not None]
    combine = friction is not None and friction_magnitudes == "combined"
    arguments = {"method": method, "friction_magnitudes": friction_magnitudes if friction is not None else None,
                 "n_singular": n_singular, "threshold": threshold, "presliding": presliding, "bandwidth_hz": bandwidth_hz,
                 "cutoff_hz": cutoff_hz, "decimation": decimation, "windows": [list(w) for w in windows or []],
                 "row_scaling": row_scaling, "cabinet": str(cabinet) if cabinet else None,
                 "data": [str(p) for p in data],
                 "friction": str(friction) if friction else None, "shape_toward": str(shape_toward) if shape_toward else None}
    if not force and params_path.exists() and is_up_to_date(summary_path, inputs, [robot_path], arguments):
        summary = load_json(summary_path)
        return IdentifyResult(params_path, svd_path, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = robot_from_params(robot_path, None)
    row_scaling = robot.config.drive.identification_row_scaling if row_scaling is None else row_scaling
    friction_std = None
    if friction is not None:
        friction_file = read_friction(friction)  # one read: the models and their standard errors
        robot = robot.with_friction(friction_file.friction)
        if combine:
            friction_std = friction_file.standard_errors(robot.friction)
    target = None
    if shape_toward is not None:
        df, _ = load_params(shape_toward)
        if list(df["name"])[: robot.n_parameters] != robot.parameter_names:
            raise Rx90Error("its parameters do not match this robot's parameter vector", file=shape_toward, field="name")
        target = df["value"].to_numpy(float)[: robot.n_parameters]
    if progress:
        progress("reading measurements")
    records, samples = records_of(robot, data, windows=windows, bandwidth_hz=bandwidth_hz, cutoff_hz=cutoff_hz,
                                  decimation=decimation)
    report = identify_records(robot, records, _candidates(robot, presliding), friction_std=friction_std, target=target,
                              n_singular=n_singular, threshold=threshold, method=method, row_scaling=row_scaling,
                              n_time_blocks=CV_BLOCKS, iv_controller=None if cabinet is None else load_cabinet(cabinet),
                              progress=progress)
    solution, problem = report.solution, report.problem
    mode, comparison, ident, p, consistency = (solution.mode, solution.comparison, solution.svd, solution.parameters,
                                               solution.consistency)
    robot.presliding_scale = float(mode[1])
    rms, rms_raw, noise_std_scaled, rule_r = report.joints, report.joints_raw, report.noise_std_scaled, report.n_singular_noise_rule
    realisability, payload, spring, measured_friction = report.realisability, report.payload, report.spring, report.measured_friction
    payload_estimate_kg = None if payload is None else payload.mass
    filters = [{"record": rec.label, **rec.filter.as_dict()} for rec in records]
    summary = {
        "robot": robot.name,
        "rank": ident.rank_,
        "n_singular": ident.n_singular_,
        "rank_selection": "given (--singular-values)" if n_singular is not None else "time-block cross-validation",
        "n_singular_noise_rule": rule_r,
        "noise_std_scaled": noise_std_scaled,
        "n_parameters": robot.n_parameters,
        "residual_std_scaled": ident.residual_std_,
        "condition_number": ident.condition_number_,
        "presliding": mode[0],
        "presliding_stiffness_factor": float(mode[1]),
        "presliding_comparison": [{k: v for k, v in row.items() if k != "cv_errors"} for row in comparison],
        "filter": filters,
        "row_scaling": row_scaling,
        "row_scale_torque": [float(1.0 / v) for v in problem.row_scale],
        "joints": rms,
        "joints_raw": rms_raw,
        "payload_mass_kg": payload_estimate_kg,
        "payload_mass_prior_kg": None if payload is None else payload.mass_prior,
        # m6 (link 6 with the tool) is grouped with link 5's parameters for a revolute joint 6 (thesis 4.29,
        # base parameters): one experiment cannot see it, only the prior and the consistency constraints set it
        "payload_mass_identifiable": bool(ident.identifiable_[robot.parameter_names.index("m6")]),
        "payload": None if payload is None else payload.as_dict(),
        "spring": spring,
        "samples": int(problem.n_samples),
        "rows_after_decimation": int(solution.combined.n_rows // N),
        "derivatives": sorted({s.method for s in samples}),
        "averaged": [s.n_averaged for s in samples],
        "realisable_links": [r.link for r in realisability if r.realisable],
        "not_realisable": {str(r.link): r.reason for r in realisability if not r.realisable},
        "identifiable": [n for n, ok in zip(robot.parameter_names, ident.identifiable_) if ok],
        "not_identifiable": [n for n, ok in zip(robot.parameter_names, ident.identifiable_) if not ok],
        "method": solution.method,
        "method_requested": method,
        "warnings": friction_warnings(robot.config),
    }
    if solution.candidates is not None:  # wls, iv, auto: each estimator's held-out residual (and IV's iterations)
        summary["estimators"] = solution.candidates
    if measured_friction is not None:  # each magnitude: measured on the Stribeck curve, and identified
        names = robot.parameter_names
        summary["friction_magnitudes"] = "combined"
        summary["friction_measured"] = {name: {**m, "identified": float(p[names.index(name)]),
                                               "shift_std": float((p[names.index(name)] - m["value"]) / m["std"])}
                                        for name, m in measured_friction.items()}
        far = max(summary["friction_measured"], key=lambda n: abs(summary["friction_measured"][n]["shift_std"]))
        summary["friction_farthest"] = {"name": far, "shift_std": summary["friction_measured"][far]["shift_std"]}
    elif friction is not None:  # free, or combined with a friction/1 that gives no standard errors
        summary["friction_magnitudes"] = "free"
    if consistency is not None:
        summary["consistency"] = consistency
    # %σ of every identifiable parameter and the essential ones (on the training rows: rx90.model.identification.verdict)
    summary["uncertainty"] = parameter_uncertainty(robot.parameter_names, p, ident.std_, ident.identifiable_,
                                                   robot.p_prior if target is None else target, ident.covariance_,
                                                   problem.filtered_stats[mode])
    provenance = Provenance.new(
        PARAMS.id, command, arguments, inputs=inputs, configs=[robot_path],
        extra=PARAMS.extra(robot=robot.name, rank=ident.rank_, n_singular=ident.n_singular_,
                           residual_std_scaled=ident.residual_std_, joints=rms, payload_mass_kg=payload_estimate_kg,
                           presliding=mode[0], presliding_stiffness_factor=float(mode[1]), filter=filters,
                           method=solution.method),
    )
    out.mkdir(parents=True, exist_ok=True)
    # the figures first (seconds), then the three artefacts in quick succession as one set: an older summary
    # never vouches for newer parameters, and an interruption (Ctrl-C, a full disk) leaves the whole set or none
    figure_paths = _identify_figures(out, robot, ident, problem, mode, comparison, noise_std_scaled, threshold) if figures else []
    if figures and solution.candidates is not None:
        figure_paths.append(estimators_figure(out / "estimators.png", solution.candidates))
    summary["figures"] = [str(f) for f in figure_paths]
    summary["params"] = str(params_path)
    svd_prov = Provenance.new(SVD.id, command, arguments, inputs=inputs, configs=[robot_path], extra={"robot": robot.name})
    svd_arrays = {
        "singular_values": ident.singular_values_, "g": ident.g_, "residual_norm_sq": ident.residual_norm_sq_,
        "V": ident.V_, "column_scale": ident.column_scale_, "parameters": p, "parameters_essential": ident.parameters_essential_,
        "prior": robot.p_prior, "parameter_names": np.array(robot.parameter_names),
        "covariance": ident.covariance_,
        "cv_errors": np.asarray(next(row["cv_errors"] for row in comparison if row["presliding"] == mode_label(mode))),
    }
    svd_attrs = {"rank": ident.rank_, "n_singular": ident.n_singular_, "residual_std": ident.residual_std_,
                 "residual_std_full_rank": ident.residual_std_full_rank_}
    summary_path.unlink(missing_ok=True)
    written: list[Path] = []
    try:
        save_params(params_path, robot, p, ident.std_, ident.identifiable_, provenance)
        written.append(params_path)
        save_hdf5(svd_path, svd_arrays, svd_prov, attrs=svd_attrs)
        written.append(svd_path)
        save_json(summary_path, summary, provenance)
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return IdentifyResult(params_path, svd_path, figure_paths, summary)


def _identify_figures(out: Path, robot: Robot, ident: TruncatedSVDIdentifier, problem, mode, comparison,
                      noise_std_scaled, threshold) -> list[Path]:
    plt = pyplot()
    paths = []
    r_all = np.arange(ident.residual_norm_sq_.size)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogy(r_all, ident.residual_norm_sq_, ".-", label="training residual")
    for row in comparison:
        cv = np.asarray(row["cv_errors"])
        style = "-" if row["presliding"] == mode_label(mode) else ":"
        ax.semilogy(np.arange(1, cv.size + 1), cv, style, lw=1, label=f"held out, {row['presliding']}")
    if noise_std_scaled is not None:
        ax.axhline(noise_std_scaled**2 * problem.combined(mode).n_rows, color="r", ls="--", lw=1, label="noise floor")
    ax.axvline(ident.n_singular_, ls=":", color="k", label=f"r = {ident.n_singular_}")
    ax.set_xlabel("number of singular values r")
    ax.set_ylabel("||rho_r||² (scaled)")
    ax.set_title("Residual versus r: training and time-block cross-validation (thesis fig 4.6)")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    paths.append(finish_figure(out / "residual_vs_r.png", fig, tight=False))

    fig, ax = plt.subplots(figsize=(7, 4))
    k = np.arange(1, ident.rank_ + 1)
    ax.semilogy(k, ident.singular_values_[: ident.rank_], ".", label="sigma_i")
    ax.semilogy(k, np.abs(ident.g_[: ident.rank_]), "-", label="|g_i|")
    if noise_std_scaled is not None:
        ax.axhline(threshold * noise_std_scaled, ls="--", color="r", label=f"{threshold:g} x noise")
    else:
        ax.axhline(threshold * ident.residual_std_full_rank_, ls="--", color="r", label=f"{threshold:g} s")
    ax.axvline(ident.n_singular_, ls=":", color="k")
    ax.set_xlabel("i")
    ax.set_title("Singular values, |g| and the 10 s threshold (thesis fig 4.7)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    paths.append(finish_figure(out / "singular_values.png", fig, tight=False))

    fig, ax = plt.subplots(figsize=(12, 4))
    scaled = ident.parameters_ / ident.column_scale_
    prior_scaled = robot.p_prior / ident.column_scale_
    idx = np.arange(robot.n_parameters)
    ax.plot(idx + 1, prior_scaled, "-", color="0.5", label="prior")
    ax.plot(idx[ident.identifiable_] + 1, scaled[ident.identifiable_], "o", ms=4, label="identified (identifiable)")
    ax.plot(idx[~ident.identifiable_] + 1, scaled[~ident.identifiable_], "x", ms=4, label="shaped toward the prior")
    ax.set_xlabel("parameter index")
    ax.set_ylabel("value / prior scale")
    ax.set_title("Parameters scaled by the priors (thesis fig 4.9)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    paths.append(finish_figure(out / "parameters.png", fig, tight=False))

    fig, ax = plt.subplots(figsize=(12, 5))
    image = ax.imshow(np.abs(ident.V_[:, : ident.rank_]).T, aspect="auto", cmap="Greys", interpolation="nearest")
    ax.axhline(ident.n_singular_ - 0.5, color="r", lw=1)
    ax.set_xlabel("parameter index")
    ax.set_ylabel("singular vector")
    ax.set_title("|V^T|: which parameters each singular value estimates (thesis fig 4.13)")
    fig.colorbar(image, ax=ax)
    paths.append(finish_figure(out / "v_map.png", fig, tight=False))

    paths.append(torque_figure(out / "torques.png", problem, mode, ident.parameters_,
                               "identification trajectory, filtered and decimated (thesis fig 4.10)"))
    return paths


def estimators_figure(path: Path, candidates: list[dict]) -> Path:
    """Left: each estimator's held-out residual of the time blocks (the chosen one filled); right: the
    iterations of IDIM-IV and DIDIM, their relative step ||Δ V1ᵀ θ̄|| / ||V1ᵀ θ̄|| against the tolerance."""
    from rx90.model.identification.instrumental import IV_TOLERANCE

    plt = pyplot()
    fig, (ax, ax_it) = plt.subplots(1, 2, figsize=(11, 4))
    scored = [c for c in candidates if c.get("held_out_relative") is not None]
    x = np.arange(len(scored))
    ax.bar(x, [c["held_out_relative"] for c in scored], color=["C0" if c.get("chosen") else "0.75" for c in scored])
    ax.set_xticks(x, [c["method"] for c in scored])
    ax.set_ylabel("held-out relative residual")
    ax.set_title("Estimators by time-block cross-validation (chosen in blue)")
    lo = min(c["held_out_relative"] for c in scored) if scored else 0.0
    ax.set_ylim(0.9 * lo, None)
    ax.grid(True, axis="y", alpha=0.3)
    for c in candidates:
        steps = [it["relative_change"] for it in c.get("iterations") or [] if it["relative_change"] is not None]
        if steps:
            ax_it.semilogy(np.arange(1, len(steps) + 1), steps, "o-", label=c["method"])
    ax_it.axhline(IV_TOLERANCE, ls="--", color="k", lw=1, label="tolerance")
    ax_it.set_xlabel("iteration")
    ax_it.set_ylabel("relative step of the essential parameters")
    ax_it.set_title("Closed-loop iterations to the fixed point")
    ax_it.legend(fontsize=8)
    ax_it.grid(True, which="both", alpha=0.3)
    return finish_figure(path, fig, tight=False)


def torque_figure(path: Path, problem, mode, p: np.ndarray, title: str) -> Path:
    """Measured, model and residual torques of the filtered, decimated rows (records one after another)."""
    plt = pyplot()
    t = problem.figure["t"]
    measured = problem.figure["b"]
    predicted = problem.figure["A"][mode] @ p
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
    for j, ax in enumerate(axes.T.flat):
        ax.plot(t, measured[:, j], lw=0.8, label="measured")
        ax.plot(t, predicted[:, j], lw=0.8, label="model")
        ax.plot(t, measured[:, j] - predicted[:, j], lw=0.8, label="residual")
        ax.set_ylabel(f"joint {j + 1} [N·m]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Measured, simulated and residual torques: {title}")
    return finish_figure(path, fig)


def _relative_rms_figure(path: Path, validation: dict, data_name: str) -> Path:
    """Bars of the relative rms residual per joint, raw and 10x decimated, per model evaluated."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    models = [m for m in ("priors", "identified") if m in validation]
    joints = np.arange(1, len(validation[models[0]]["raw"]) + 1)
    width = 0.8 / len(models)
    for ax, kind in zip(axes, ("raw", "decimated")):
        for i, m in enumerate(models):
            ax.bar(joints + (i - (len(models) - 1) / 2) * width, validation[m][kind], width, label=m)
        ax.set_xlabel("joint")
        ax.set_title(f"{kind} ({'every sample' if kind == 'raw' else f'{SUMMARY_DECIMATION}x decimated'})")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel("relative rms residual")
    axes[0].legend()
    fig.suptitle(f"Validation on {data_name}: residual / measured torque, rms per joint")
    return finish_figure(path, fig)


def _verdict(robot: Robot, records, problem, key, p: np.ndarray, filtered: list[dict], params: Path | None) -> dict:
    """The verdict's inputs: the noise through each record's filter (pooled over the records by their
    kept samples, thesis 4.4's noise estimate), the filtered residual in time order, and the consistent
    estimator's active constraints from identify.summary.json beside ``params``."""
    noise, known, weight = np.zeros(N), True, 0.0
    for rec in records:
        if rec.noise_std is None:
            known = False
            break
        share = min(2.0 * rec.filter.cutoff_hz / rec.sample_rate_hz, 1.0)
        noise += len(rec) * np.asarray(rec.noise_std, float) ** 2 * share
        weight += len(rec)
    noise_std = np.sqrt(noise / weight) if known and weight > 0 else None
    t, b = problem.figure["t"], problem.figure["b"]
    residual = b - problem.figure["A"][key] @ p
    active = None
    source = None
    if params is not None and (Path(params).parent / "identify.summary.json").exists():
        source = Path(params).parent / "identify.summary.json"
        doc = load_json(source)
        consistency = doc.get("consistency") if isinstance(doc, dict) else None
        if isinstance(consistency, dict):
            active = list(consistency.get("active_constraints") or [])
    duration = float(sum(len(rec) for rec in records) / records[0].sample_rate_hz)
    cutoff = float(min(rec.filter.cutoff_hz for rec in records))
    out = joint_verdict(filtered, noise_std, t, residual, active, parameter_joints(robot), cutoff_hz=cutoff, duration_s=duration)
    out["noise_std_filtered"] = None if noise_std is None else [float(v) for v in noise_std]
    out["constraints_from"] = None if source is None else str(source)
    # the essential parameters on this held-out measurement: each held at its prior, the others re-adjusted
    # through identify's covariance (svd.h5 beside params), the residual of these filtered rows
    out["essential_held_out"] = None
    if params is not None and (Path(params).parent / SVD_FILE_NAME).is_file():
        df, _ = load_params(params)
        n = robot.n_parameters
        u = parameter_uncertainty(robot.parameter_names, p, df["std"].to_numpy(float)[:n],
                                  df["identifiable"].to_numpy(bool)[:n], df["prior"].to_numpy(float)[:n],
                                  load_covariance(params, robot), problem.filtered_stats[key])
        out["essential_held_out"] = u
    return out


@dataclass
class ValidateResult:
    summary: dict
    report_path: Path | None


#: The fixed comparison every validation reports beside the filtered one: low-passed at 0.8 x the
#: decimated Nyquist frequency and decimated by this factor (250 Hz -> 25 Hz, cut-off 10 Hz).
SUMMARY_DECIMATION = 10


def _summary_filter(rec) -> ParallelFilter:
    rate = rec.sample_rate_hz
    return ParallelFilter(0.8 * 0.5 * rate / SUMMARY_DECIMATION, SUMMARY_DECIMATION, rate, rec.periodic)


def _relative(rows: list[dict]) -> list[float]:
    return [float(r["relative_rms"]) for r in rows]


def _evaluate(robot: Robot, records, mode, p: np.ndarray) -> dict:
    """Residuals of one model on the records: raw rate, through the records' parallel filter, and
    through the fixed :data:`SUMMARY_DECIMATION` comparison. Returns the rows and the filtered problem."""
    from dataclasses import replace

    problem = build_problem(robot, records, [mode], n_time_blocks=1)
    decimated = build_problem(robot, [replace(rec, filter=_summary_filter(rec)) for rec in records], [mode], n_time_blocks=1)
    return {"raw": raw_residuals(robot, records, mode, p), "filtered": problem.joint_residuals(mode, p),
            "decimated": decimated.joint_residuals(mode, p), "problem": problem}


def run_validate(*, robot_path: Path, params: Path | None, data: Path, out: Path | None = None,
                 bandwidth_hz: float | None = None, lowpass_hz: float | None = None, decimation: int | None = None,
                 windows: Sequence[tuple[float, float]] | None = None, verdict: bool = False,
                 command: str = "rx90 validate") -> ValidateResult:
    """Predicted versus measured torques of a params/1 model (or, without ``params``, the robot
    config's priors: how good is the CAD model?) on another measurement.

    Residuals per joint (rms [N·m] and relative rms): at the raw rate (every sample, derivatives
    from the measured motion), through the parallel filter of the torques and regressor columns
    (``lowpass_hz``/``decimation``, default the rule identify uses: :func:`records_of`), the
    figure identification toolkits publish, and through the fixed 10x decimation
    (:data:`SUMMARY_DECIMATION`). The filter options change only how the residual is compared:
    q̇ and q̈ are estimated the same whatever they are. With ``params`` the priors are evaluated
    beside the model (``validation.priors``). Any params/1 is accepted: the model is evaluated
    through the regressor, which needs no realisable inertia.

    ``verdict``: pass/fail per joint with the reasons (``verdict`` in the summary and validation.json,
    :func:`~rx90.model.identification.verdict.joint_verdict`: the filtered residual against the noise
    floor estimated from this measurement, bias and trend over time blocks, parameters at the
    consistent estimator's bounds, read from identify.summary.json beside ``params`` when present).
    """
    from rx90.model.effects.terms import appended_effect_torque, model_context

    config_robot = load_robot(robot_path)
    check_numbers(decimation=decimation)
    records, samples = records_of(config_robot, [Path(data)], windows=windows, bandwidth_hz=bandwidth_hz, cutoff_hz=lowpass_hz,
                            decimation=decimation)
    prior_key = (model_presliding(config_robot, None), 1.0)
    priors = _evaluate(config_robot, records, prior_key, config_robot.p_prior)
    evaluated, effects = priors, []
    key = prior_key
    if params is not None:
        from dataclasses import replace

        robot = robot_from_params(robot_path, params, realisable=False)
        p = params_vector(params, robot)
        mode = (model_presliding(robot, params), robot.presliding_scale)
        effects = load_appended_effects(params, robot)  # appended by rx90 diagnose (empty for a plain model)
        if effects:  # measured = model + effects: the effects leave the measured torque first
            records = [replace(rec, tau=rec.tau - appended_effect_torque(
                model_context(robot, t=rec.t, q=rec.q, qd=rec.qd, qdd=rec.qdd, presliding=mode[0], periodic=rec.periodic,
                              sample_rate_hz=rec.sample_rate_hz), effects)) for rec in records]
        # the candidate's factor is relative to the config's c0, which the robot already scales
        key = (mode[0], 1.0)
        evaluated = _evaluate(robot, records, key, p)
    else:
        robot, p, mode = config_robot, config_robot.p_prior, prior_key
    name = "identified" if params is not None else "priors"
    validation = {name: {"raw": _relative(evaluated["raw"]), "decimated": _relative(evaluated["decimated"]),
                         "filtered": _relative(evaluated["filtered"])}}
    if params is not None:
        validation["priors"] = {"raw": _relative(priors["raw"]), "decimated": _relative(priors["decimated"]),
                                "filtered": _relative(priors["filtered"])}
        validation["improvement"] = {k: [float(a / b) if b > 0 else None for a, b in
                                         zip(validation["priors"][k], validation["identified"][k])] for k in ("raw", "decimated")}
    problem = evaluated["problem"]
    summary = {"model": name, "joints": evaluated["raw"], "joints_filtered": evaluated["filtered"],
               "joints_decimated": evaluated["decimated"], "validation": validation,
               "filter": [{"record": rec.label, **rec.filter.as_dict()} for rec in records],
               "decimated_filter": _summary_filter(records[0]).as_dict(),
               "derivatives": sorted({smp.method for smp in samples}),
               "params": None if params is None else str(params), "data": str(data), "samples": int(problem.n_samples),
               "presliding": mode[0], "presliding_stiffness_factor": float(mode[1]),
               "effects": [term.label for term, _ in effects]}
    if verdict:
        summary["verdict"] = _verdict(robot, records, problem, key, p, evaluated["filtered"], params)
    report = None
    if out is not None:
        out = Path(out)
        prov = Provenance.new(VALIDATION.id, command, {"lowpass_hz": lowpass_hz, "decimation": decimation, "bandwidth_hz": bandwidth_hz,
                                                        "windows": [list(w) for w in windows or []]},
                              inputs=[Path(x) for x in (params, data) if x is not None], configs=[robot_path],
                              extra={"robot": robot.name})
        report = save_json(out / "validation.json", summary, prov)
        summary["figure"] = str(torque_figure(out / "validation_torques.png", problem, key, p,
                                              f"{name} model: validation on {Path(data).name}, filtered and decimated"))
        summary["figure_relative_rms"] = str(_relative_rms_figure(out / "validation_relative_rms.png", validation,
                                                                   Path(data).name))
    return ValidateResult(summary, report)
