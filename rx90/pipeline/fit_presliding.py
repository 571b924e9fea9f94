"""Stage ``rx90 fit-presliding``: a measured tracking error (measurement/1 with set-points) -> the model's c0 per friction model.

The thesis tunes the LuGre bristle stiffness c0 by hand (3.8.3); ``rx90 identify`` picks one factor
for all friction models from the torque residual. This stage chooses c0 per friction model where it
shows, in the joint position error after starts, stops and reversals (thesis 5.5), by running the
model's closed loop on the measurement's set-points: the method is
:func:`rx90.model.presliding_fit.fit_presliding`. Any measurement with the set-points ``qr1..6``
and the resolver angles works (an excitation, a point-to-point or a seam log, an imported robot
log); the first ``duration`` seconds are used. A slow record (speeds near the application's) suits
best: c0 of a LuGre model is not the same at every speed when the real friction is not LuGre.

Writes, in ``out``:

``params.parquet`` (params/1)
    The input model unchanged but for the metadata ``presliding_model_factors`` (one factor per
    friction model on its c0) and ``presliding_fit`` (this run's ``presliding.json``): every stage
    that reads the model (simulate, max-speed, sweep, report) then uses the fitted c0. The
    identification's ``svd.h5`` beside the input model is copied beside it (its covariance holds:
    c0 is not one of the parameters), so the path-error bands work on it.
``presliding.json`` (presliding/1)
    ``models``, ``factors``, ``stiffness_Nm_per_rad`` (the new c0), ``choice`` (per model or a
    common factor), the rms tracking mismatch in the windows before and after and for every
    common factor tried [µrad], the windows' sample counts, ``figures``.
``presliding.png``
    The mismatch of each joint against the common factor, the chosen factors, and the tracking
    error of the joints with the largest change: measured, before and after.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rx90.artefacts import Provenance, atomic_write, is_up_to_date, load_json, save_json, save_table
from rx90.errors import Rx90Error
from rx90.model.presliding_fit import WINDOW_S, PreslidingFit, fit_presliding, reversal_windows
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import load_measurement
from rx90.pipeline.models import SVD_FILE_NAME, load_flexibility, load_params, robot_from_params
from rx90.schemas import PARAMS, PRESLIDING

QR = [f"qr{j}" for j in range(1, 7)]
DEFAULT_DURATION_S = 40.0


@dataclass
class FitPreslidingResult:
    params_path: Path
    path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False


def _tracking_record(path: Path, robot, duration_s: float):
    """t, set-points, their velocities (cubic spline) and the resolver angles of the first ``duration_s``."""
    from scipy.interpolate import CubicSpline

    m = load_measurement(path, robot)
    missing = [c for c in QR if not m.has([c])]
    if missing:
        raise Rx90Error(f"the tracking error needs the set-points qr1..qr6 beside the resolver angles; missing {missing}",
                        file=path, field=missing[0])
    keep = m.t <= m.t[0] + duration_s
    t, q_ref, q = m.t[keep], m.read(QR)[keep], m.q[keep]
    for name, values in (("qr", q_ref), ("q", q)):
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0, 0])}", file=path, field=f"{name}{int(bad[0, 1]) + 1}")
    if t.size < 100:
        raise Rx90Error(f"{t.size} samples in the first {duration_s:g} s; need at least 100", file=path, field="t")
    if np.any(np.diff(t) <= 0):
        raise Rx90Error("time must increase strictly", file=path, field="t")
    return t, q_ref, CubicSpline(t, q_ref, axis=0)(t, 1), q


def run_fit_presliding(
    *,
    robot_path: Path,
    params: Path | None,
    data: Path,
    out: Path,
    flexibility: Path | None = None,
    duration_s: float = DEFAULT_DURATION_S,
    window_s: float = WINDOW_S,
    force: bool = False,
    command: str = "rx90 fit-presliding",
    progress: Callable[[str], None] | None = None,
) -> FitPreslidingResult:
    """Fit c0 per friction model on ``data``'s tracking error; write the model with it, the summary and a figure."""
    robot_path, data, out = Path(robot_path), Path(data), Path(out)
    if not duration_s > 0:
        raise Rx90Error(f"must be > 0 s, got {duration_s}", field="--duration")
    if not window_s > 0:
        raise Rx90Error(f"must be > 0 s, got {window_s}", field="--window")
    if out.exists() and not out.is_dir():
        raise Rx90Error("is a file, not a folder", file=out, field="--out")
    path, params_out = out / "presliding.json", out / "params.parquet"
    inputs = [data] + [Path(p) for p in (params, flexibility) if p is not None]
    arguments = {"duration_s": float(duration_s), "window_s": float(window_s)}
    if (not force and path.exists() and params_out.exists() and is_up_to_date(path, inputs, [robot_path], arguments)
            and is_up_to_date(params_out, inputs, [robot_path], arguments)):
        doc = load_json(path, PRESLIDING.id)
        return FitPreslidingResult(params_out, path, [Path(p) for p in doc.get("figures", [])], doc, skipped=True)
    robot = robot_from_params(robot_path, params)
    elastic = None
    if flexibility is not None:
        k, d, _ = load_flexibility(flexibility)
        elastic = (k, d)
    t, q_ref, qd_ref, q = _tracking_record(data, robot, duration_s)
    fit = fit_presliding(robot, t, q_ref, qd_ref, q, flexibility=elastic, window_s=window_s, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    factors = robot.presliding_model_factors * fit.factors
    figures = [_figure(out / "presliding.png", robot, fit, t, q_ref, qd_ref, q, elastic, window_s)]
    summary = {**fit.summary(), "model_factors": factors.tolist(), "data": str(data), "duration_s": float(t[-1] - t[0]),
               "window_s": float(window_s), "flexibility": None if flexibility is None else str(flexibility),
               "model": "identified model " + str(params) if params is not None else "config priors",
               "figures": [str(f) for f in figures]}
    provenance = Provenance.new(PRESLIDING.id, command, arguments, inputs=inputs, configs=[robot_path],
                                extra={"robot": robot.name})
    save_json(path, summary, provenance)
    _write_params(params_out, robot, params, factors, path, command, arguments, inputs, robot_path)
    return FitPreslidingResult(params_out, path, figures, summary)


def _write_params(path: Path, robot, params, factors, fit_path: Path, command, arguments, inputs, robot_path) -> Path:
    """The input model (params/1, or the priors) with ``presliding_model_factors`` in its metadata."""
    from rx90.pipeline.models import friction_to_records, model_presliding, params_frame

    if params is not None:
        frame, prov = load_params(params)
        extra = dict(prov.extra)
    else:
        frame = params_frame(robot, robot.parameters, np.full(robot.n_parameters, np.nan), np.zeros(robot.n_parameters, bool))
        extra = PARAMS.extra(presliding=model_presliding(robot, None), friction_models=friction_to_records(robot.friction),
                             robot=robot.name)
    extra.update(PARAMS.extra(presliding_model_factors=[float(f) for f in factors], presliding_fit=str(fit_path)))
    provenance = Provenance.new(PARAMS.id, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    if params is not None and (Path(params).parent / SVD_FILE_NAME).is_file():
        # the identification's covariance holds for this model too (c0 is not a parameter of it): beside it
        # for the path-error bands (rx90 simulate --bands, rx90 max-speed)
        with atomic_write(path.parent / SVD_FILE_NAME) as tmp:
            shutil.copyfile(Path(params).parent / SVD_FILE_NAME, tmp)
    return save_table(path, frame, provenance)


def _figure(path: Path, robot, fit: PreslidingFit, t, q_ref, qd_ref, q, elastic, window_s) -> Path:
    from rx90.model.closed_loop import simulate

    plt = pyplot()
    changed = np.argsort(-(fit.before - fit.after))[:2]
    fig, axes = plt.subplots(3, 1, figsize=(10, 10))
    for j in range(fit.mismatch.shape[1]):
        line, = axes[0].semilogx(fit.grid, fit.mismatch[:, j] * 1e6, "o-", ms=3, lw=0.9, label=f"joint {j + 1}")
    axes[0].xaxis.set_major_formatter(plt.matplotlib.ticker.FormatStrFormatter("%g"))
    axes[0].xaxis.set_minor_formatter(plt.matplotlib.ticker.NullFormatter())
    axes[0].set_xticks(fit.grid)
    axes[0].set_xlabel("common factor on the model's c0")
    axes[0].set_ylabel("rms q_measured - q_model [µrad]\nafter starts, stops, reversals")
    axes[0].grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    chosen = ", ".join(f"{k} x{f:.2f}" for k, f in zip(fit.model_keys, fit.factors))
    axes[0].set_title(f"c0 per friction model ({fit.choice}): {chosen}", fontsize=9)
    mask = reversal_windows(t, qd_ref, window_s)
    runs = {}
    trial = robot.with_parameters(robot.parameters)
    extra = {} if elastic is None else {"joint_stiffness": elastic[0], "joint_damping": elastic[1]}
    for label, factors in (("before", robot.presliding_model_factors), ("after", robot.presliding_model_factors * fit.factors)):
        trial.presliding_model_factors = factors
        result = simulate(robot=trial, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, seed=0, **extra)
        runs[label] = result.at("q_motor" if elastic is not None else "q", t)
    for ax, j in zip(axes[1:], changed):
        ax.plot(t, (q_ref[:, j] - q[:, j]) * 1e6, lw=0.8, label="measured")
        for label, style in (("before", "--"), ("after", "-")):
            ax.plot(t, (q_ref[:, j] - runs[label][:, j]) * 1e6, lw=0.8, ls=style, label=f"model, c0 {label}")
        ax.fill_between(t, 0, 1, where=mask[:, j], color="grey", alpha=0.12, transform=ax.get_xaxis_transform(),
                        label="windows")
        ax.set_ylabel(f"joint {j + 1} error q_ref - q [µrad]")
        ax.set_title(f"joint {j + 1}: rms in the windows {fit.before[j] * 1e6:.1f} -> {fit.after[j] * 1e6:.1f} µrad", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Pre-sliding stiffness from the tracking error (beyond thesis 3.8.3's hand tuning)", fontsize=10)
    fig.tight_layout()
    return finish_figure(path, fig)
