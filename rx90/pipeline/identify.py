"""Stages ``rx90 identify`` and ``rx90 validate`` (thesis 4.3-4.4).

identify: measurement/1 file(s) + robot config (+ friction/1 for the fixed nonlinear friction
parameters) -> regressor (4.29) -> scaled truncated SVD with null-space shaping
(:class:`~rx90.model.identification.TruncatedSVDIdentifier`) -> params/1, svd/1 (HDF5) and figures
(figs 4.6, 4.7, 4.9, 4.10, 4.13). validate: a params/1 model on another measurement -> residual per
joint (validation/1) and a figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_hdf5, save_json
from rx90.errors import Rx90Error
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.model.identification import TruncatedSVDIdentifier, link_realisability
from rx90.model.robot import Robot
from rx90.pipeline.measurements import Samples, load_measurement, to_samples
from rx90.pipeline.models import (load_appended_effects, load_friction, load_params, model_presliding, presliding_mode,
                                  robot_from_params, save_params)

N = 6


@dataclass
class IdentifyResult:
    params_path: Path
    svd_path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False


def _samples(robot: Robot, paths: Sequence[Path], bandwidth_hz: float | None = None) -> list[Samples]:
    out = []
    for path in paths:
        m = load_measurement(path, robot)
        out.append(to_samples(m, bandwidth_hz=bandwidth_hz))
    return out


def _presliding_factors(robot: Robot, samples: list[Samples], presliding: str) -> list:
    """Each sample set's pre-sliding factor (None for the switching model), see :func:`_stack`."""
    if presliding == "switching":
        return [None] * len(samples)
    return [robot.presliding_factor(s.q, s.qd, s.qdd, s.sample_rate_hz, periodic=s.periodic, mode=presliding)
            for s in samples]


def _stack(robot: Robot, samples: list[Samples], presliding: str = "switching", factors=None):
    """Regressor and measured torques of the samples, the friction with ``presliding`` (thesis 4.29-4.30).

    "switching" is the thesis's static model (3.68, 4.26); "lugre" or "arctan" put the closed
    loop's pre-sliding (3.69, 3.70) into the friction columns along each measured motion
    (:meth:`Robot.presliding_factor`), which removes most of the residual at velocity reversals.
    ``factors``: precomputed :func:`_presliding_factors`.
    """
    factors = _presliding_factors(robot, samples, presliding) if factors is None else factors
    A = np.concatenate([robot.regressor(s.q, s.qd, s.qdd, presliding=phi) for s, phi in zip(samples, factors)])
    b = np.concatenate([s.tau.reshape(-1) for s in samples])
    return A, b


def per_joint_rms(residual: np.ndarray, measured: np.ndarray) -> list[dict]:
    """rms residual and relative rms = rms(residual) / rms(measured), per joint."""
    rows = []
    for j in range(N):
        rms = float(np.sqrt(np.mean(residual[:, j] ** 2)))
        ref = float(np.sqrt(np.mean(measured[:, j] ** 2)))
        rows.append({"joint": j + 1, "rms_residual": rms, "relative_rms": rms / ref if ref > 0 else math.nan})
    return rows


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
    force: bool = False,
    command: str = "rx90 identify",
    progress: Callable[[str], None] | None = None,
) -> IdentifyResult:
    """Identify the robot's parameters from measurements; write params/1, svd/1 and figures to ``out``."""
    robot_path, out = Path(robot_path), Path(out)
    data = [Path(p) for p in data]
    if not data:
        raise Rx90Error("give at least one measurement (--data)", field="--data")
    params_path, svd_path, summary_path = out / "params.parquet", out / "svd.h5", out / "identify.summary.json"
    inputs = data + [p for p in (friction, shape_toward) if p is not None]
    arguments = {"n_singular": n_singular, "threshold": threshold, "presliding": presliding, "bandwidth_hz": bandwidth_hz,
                 "data": [str(p) for p in data],
                 "friction": str(friction) if friction else None, "shape_toward": str(shape_toward) if shape_toward else None}
    if not force and summary_path.exists() and is_up_to_date(params_path, inputs, [robot_path], arguments):
        summary = load_json(summary_path)
        return IdentifyResult(params_path, svd_path, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = robot_from_params(robot_path, None)
    if friction is not None:
        robot = robot.with_friction(load_friction(friction))
    if progress:
        progress("reading measurements")
    samples = _samples(robot, data, bandwidth_hz)
    mode = presliding_mode(robot, presliding)
    if progress:
        progress(f"building the regressor ({mode} friction)")
    A, b = _stack(robot, samples, mode)
    row_scale = np.tile(1.0 / robot.max_joint_torque, A.shape[0] // N)
    target = None
    if shape_toward is not None:
        df, _ = load_params(shape_toward)
        if list(df["name"]) != robot.parameter_names:
            raise Rx90Error("its parameters do not match this robot's parameter vector", file=shape_toward, field="name")
        target = df["value"].to_numpy(float)
    if progress:
        progress("solving (scaled truncated SVD)")
    ident = TruncatedSVDIdentifier(n_singular=n_singular, threshold=threshold).fit(A, b, row_scale=row_scale, prior=robot.p_prior, shape_toward=target)
    p = ident.parameters_
    predicted = (A @ p).reshape(-1, N)
    measured = b.reshape(-1, N)
    residual = measured - predicted
    rms = per_joint_rms(residual, measured)
    realisability = [link_realisability(p[10 * k : 10 * k + 10], k + 1) for k in range(N)]
    payload = robot.config.tool.payload
    link6_mass = robot.config.links[5].mass
    payload_estimate = float(p[50] - link6_mass) if payload is not None else None
    summary = {
        "robot": robot.name,
        "rank": ident.rank_,
        "n_singular": ident.n_singular_,
        "n_parameters": robot.n_parameters,
        "residual_std_scaled": ident.residual_std_,
        "condition_number": ident.condition_number_,
        "presliding": mode,
        "joints": rms,
        "payload_mass_kg": payload_estimate,
        "payload_mass_prior_kg": float(payload.mass) if payload is not None else None,
        "samples": int(measured.shape[0]),
        "derivatives": sorted({s.method for s in samples}),
        "averaged": [s.n_averaged for s in samples],
        "realisable_links": [r.link for r in realisability if r.realisable],
        "not_realisable": {str(r.link): r.reason for r in realisability if not r.realisable},
        "identifiable": [n for n, ok in zip(robot.parameter_names, ident.identifiable_) if ok],
        "not_identifiable": [n for n, ok in zip(robot.parameter_names, ident.identifiable_) if not ok],
    }
    provenance = Provenance.new(
        "params/1", command, arguments, inputs=inputs, configs=[robot_path],
        extra={"robot": robot.name, "rank": ident.rank_, "n_singular": ident.n_singular_, "residual_std_scaled": ident.residual_std_,
               "joints": rms, "payload_mass_kg": payload_estimate, "presliding": mode},
    )
    out.mkdir(parents=True, exist_ok=True)
    save_params(params_path, robot, p, ident.std_, ident.identifiable_, provenance)
    svd_prov = Provenance.new("svd/1", command, arguments, inputs=inputs, configs=[robot_path], extra={"robot": robot.name})
    save_hdf5(svd_path, {
        "singular_values": ident.singular_values_, "g": ident.g_, "residual_norm_sq": ident.residual_norm_sq_,
        "V": ident.V_, "column_scale": ident.column_scale_, "parameters": p, "parameters_essential": ident.parameters_essential_,
        "prior": robot.p_prior, "parameter_names": np.array(robot.parameter_names),
        "covariance": ident.covariance_,
    }, svd_prov, attrs={"rank": ident.rank_, "n_singular": ident.n_singular_, "residual_std": ident.residual_std_,
                        "residual_std_full_rank": ident.residual_std_full_rank_})
    figures = _identify_figures(out, robot, ident, samples, predicted, measured)
    summary["figures"] = [str(f) for f in figures]
    summary["params"] = str(params_path)
    save_json(summary_path, summary, provenance)
    return IdentifyResult(params_path, svd_path, figures, summary)


def _identify_figures(out: Path, robot: Robot, ident: TruncatedSVDIdentifier, samples, predicted, measured) -> list[Path]:
    plt = pyplot()
    paths = []
    r_all = np.arange(ident.residual_norm_sq_.size)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(r_all, ident.residual_norm_sq_, ".-")
    ax.axvline(ident.n_singular_, ls=":", color="k", label=f"r = {ident.n_singular_}")
    ax.set_xlabel("number of singular values r")
    ax.set_ylabel("||rho_r||² (scaled)")
    ax.set_title("Residual versus r (thesis fig 4.6)")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    paths.append(finish_figure(out / "residual_vs_r.png", fig, tight=False))

    fig, ax = plt.subplots(figsize=(7, 4))
    k = np.arange(1, ident.rank_ + 1)
    ax.semilogy(k, ident.singular_values_[: ident.rank_], ".", label="sigma_i")
    ax.semilogy(k, np.abs(ident.g_[: ident.rank_]), "-", label="|g_i|")
    ax.axhline(10 * ident.residual_std_full_rank_, ls="--", color="r", label="10 s")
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

    paths.append(torque_figure(out / "torques.png", samples, predicted, measured, "identification trajectory (thesis fig 4.10)"))
    return paths


def torque_figure(path: Path, samples, predicted, measured, title: str) -> Path:
    plt = pyplot()
    times, offset = [], 0.0
    for s in samples:  # several measurements are shown one after the other
        times.append(s.t + offset)
        offset = times[-1][-1] + (s.t[1] - s.t[0])
    t = np.concatenate(times)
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


@dataclass
class ValidateResult:
    summary: dict
    report_path: Path | None


def run_validate(*, robot_path: Path, params: Path, data: Path, out: Path | None = None, bandwidth_hz: float | None = None,
                 command: str = "rx90 validate") -> ValidateResult:
    """Predicted versus measured torques of a params/1 model on another measurement."""
    from rx90.model.effect_terms import appended_effect_torque, model_context

    robot = robot_from_params(robot_path, params)
    mode = model_presliding(robot, params)
    samples = _samples(robot, [Path(data)], bandwidth_hz)
    factors = _presliding_factors(robot, samples, mode)
    A, b = _stack(robot, samples, mode, factors)
    measured = b.reshape(-1, N)
    predicted = (A @ robot.parameters).reshape(-1, N)
    effects = load_appended_effects(params, robot)  # appended by rx90 diagnose (empty for a plain model)
    if effects:
        predicted += np.concatenate([
            appended_effect_torque(model_context(robot, t=s.t, q=s.q, qd=s.qd, qdd=s.qdd, presliding=mode, periodic=s.periodic,
                                                 sample_rate_hz=s.sample_rate_hz), effects)
            for s in samples])
    rows = per_joint_rms(measured - predicted, measured)
    summary = {"joints": rows, "params": str(params), "data": str(data), "samples": int(measured.shape[0]),
               "presliding": mode, "effects": [term.label for term, _ in effects]}
    report = None
    if out is not None:
        out = Path(out)
        prov = Provenance.new("validation/1", command, {}, inputs=[params, data], configs=[robot_path], extra={"robot": robot.name})
        report = save_json(out / "validation.json", summary, prov)
        summary["figure"] = str(torque_figure(out / "validation_torques.png", samples, predicted, measured, f"validation on {Path(data).name}"))
    return ValidateResult(summary, report)
