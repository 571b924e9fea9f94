"""Stage ``rx90 fit-friction``: Stribeck plateaus (stribeck/1) -> friction parameters (friction/1).

Thesis 3.6 with its hand-picked and hand-tuned steps 2 and 4 automated (see
:mod:`rx90.model.friction.fit`): per joint 1-4 (and 5, 6 without a coupled wrist) a tribological
model (3.48; a bearing model 3.46 where the robot config says so), the wrist models a, b, c from
the velocity combinations of (3.53) when the rows carry ``qd5``/``qd6``, the classic model (3.5)
fitted beside each for comparison (full range and low range, fig 3.3), and with a
``temperature`` column the per-temperature magnitudes and the viscosity law c_v ∝ exp(β/T)
(3.66/3.67, fig 3.14).

Reads and writes files; the physics is in :mod:`rx90.model.friction.fit`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_json, load_table, save_json, save_table
from rx90.config import BearingModel, load_robot_config
from rx90.errors import Rx90Error
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.model.friction.fit import ClassicFit, StribeckFit, WristStribeckFit, fit_temperature
from rx90.schemas import FRICTION, STRIBECK

LOW_RANGE = 0.5  # rad/s: the classic low-range fit of thesis fig 3.3
_PER_ROW_NUMERIC = ("repeat", "temperature", "tau_std")
_WRIST_COLUMNS = ("qd5", "qd6")
_FRICTION_FIELDS = ("T_aBL", "qd_s", "delta_a", "c_v", "delta_v", "T_vl", "qd_l")


@dataclass
class ModelData:
    """The plateaus one sliding model is fitted on: velocity it acts on, friction torque, temperature."""

    key: str
    kind: str
    qd: np.ndarray
    tau: np.ndarray
    tau_std: np.ndarray | None
    temperature: np.ndarray | None


@dataclass
class FitFrictionResult:
    friction_path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False
    fits: dict = field(default_factory=dict)


def _load_plateaus(path: Path) -> pd.DataFrame:
    df, _ = load_table(path, STRIBECK.id, required_columns=STRIBECK.required, numeric_columns=STRIBECK.required + _PER_ROW_NUMERIC)
    joints = df["joint"].to_numpy()
    for name in _WRIST_COLUMNS:  # wrist velocities are only defined on the wrist rows
        if name in df.columns:
            series = df[name]
            if not pd.api.types.is_numeric_dtype(series.dtype) or pd.api.types.is_bool_dtype(series.dtype):
                raise Rx90Error(f"column must be numeric, got dtype {series.dtype}", file=path, field=name)
            values = series.to_numpy(float)
            bad = np.flatnonzero(np.isin(joints, [5, 6]) & ~np.isfinite(values))
            if bad.size:
                raise Rx90Error(f"row {int(bad[0])} (joint {int(joints[bad[0]])}): wrist velocity must be finite", file=path, field=name)
    bad = np.flatnonzero((joints != np.round(joints)) | (joints < 1) | (joints > 6))
    if bad.size:
        raise Rx90Error(f"row {int(bad[0])}: joint must be an integer 1..6, got {joints[bad[0]]!r}", file=path, field="joint")
    if len(df) == 0:
        raise Rx90Error("no plateaus in the file", file=path)
    return df


def _model_kinds(robot_path: Path | None, wrist: bool) -> dict[str, str]:
    """Which tribological model each friction model key gets (from the robot config where given)."""
    keys = ["1", "2", "3", "4", "a", "b", "c"] if wrist else ["1", "2", "3", "4", "5", "6"]
    kinds = {k: "gear" for k in keys}
    if wrist:
        kinds["b"] = "bearing"  # thesis (3.50b)
    if robot_path is not None:
        cfg = load_robot_config(robot_path)
        if cfg.friction.coupled_wrist != wrist:
            raise Rx90Error(
                "the robot config has a coupled wrist (models a, b, c) but the plateaus carry no qd5/qd6 wrist combinations"
                if cfg.friction.coupled_wrist
                else "the plateaus carry wrist combinations (qd5, qd6) but the robot config has no coupled wrist",
                file=robot_path,
                field="friction.models",
            )
        for key, model in cfg.friction.models.items():
            if key in kinds:
                kinds[key] = "bearing" if isinstance(model, BearingModel) else "gear"
    return kinds


def _column(df: pd.DataFrame, name: str, rows) -> np.ndarray | None:
    return df.loc[rows, name].to_numpy(float) if name in df.columns else None


def _split_models(df: pd.DataFrame, kinds: dict[str, str], wrist_fit: WristStribeckFit | None) -> list[ModelData]:
    """Plateaus per sliding model; for the wrist the derived curves of thesis (3.53)."""
    out = []
    for key, kind in kinds.items():
        if key.isdigit():
            rows = df["joint"].to_numpy() == int(key)
            if wrist_fit is not None:
                rows &= ~df["joint"].isin([5, 6]).to_numpy()
            if not rows.any():
                continue
            out.append(ModelData(key, kind, df.loc[rows, "qd"].to_numpy(float), df.loc[rows, "tau"].to_numpy(float),
                                 _column(df, "tau_std", rows), _column(df, "temperature", rows)))
    if wrist_fit is not None:
        wrist_rows = np.flatnonzero(df["joint"].isin([5, 6]).to_numpy())
        for key, (velocity, torque, rows) in wrist_fit.curves_.items():
            index = wrist_rows[rows]
            out.append(ModelData(key, kinds[key], velocity, torque, _column(df, "tau_std", df.index[index]),
                                 _column(df, "temperature", df.index[index])))
    return out


MIN_PLATEAUS_PER_TEMPERATURE = 8  # a temperature series needs more plateaus than the 2 magnitudes, with margin


def _temperature_series(temperature: np.ndarray | None, tolerance: float = 1.0) -> np.ndarray | None:
    """Each plateau's temperature series, as the series' mean temperature [°C]; None for one series.

    Sorted temperatures split where they jump by more than ``tolerance``; a series with fewer
    than MIN_PLATEAUS_PER_TEMPERATURE plateaus (a joint warming by a kelvin during its fastest
    plateaus) is merged into the neighbouring series nearest in temperature.
    """
    if temperature is None:
        return None
    order = np.argsort(temperature)
    labels = np.empty(temperature.size, int)
    labels[order] = np.concatenate([[0], np.cumsum(np.diff(temperature[order]) > tolerance)])
    while True:
        groups = np.unique(labels)
        if groups.size < 2:
            return None
        counts = np.array([np.sum(labels == g) for g in groups])
        if counts.min() >= MIN_PLATEAUS_PER_TEMPERATURE:
            break
        small = groups[int(np.argmin(counts))]
        means = {g: temperature[labels == g].mean() for g in groups}
        nearest = min((g for g in groups if g != small), key=lambda g: abs(means[g] - means[small]))
        labels[labels == small] = nearest
    return np.array([temperature[labels == g].mean() for g in labels])


def _base_rows(series: np.ndarray | None) -> np.ndarray | None:
    """Rows of the temperature series with the most plateaus (ties: the coldest)."""
    if series is None:
        return None
    values, counts = np.unique(series, return_counts=True)
    return series == values[int(np.argmax(counts))]


def _fit_one(data: ModelData, fast_velocity: float) -> dict:
    """Tribological fit, classic fits (full and low range), temperature law for one model."""
    series = _temperature_series(data.temperature)
    base = _base_rows(series)
    rows = slice(None) if base is None else base
    std = None if data.tau_std is None else data.tau_std[rows]
    try:
        fit = StribeckFit(data.kind, fast_velocity=fast_velocity).fit(data.qd[rows], data.tau[rows], std)
        classic = ClassicFit(stribeck=True).fit(data.qd[rows], data.tau[rows], std)
    except Rx90Error as exc:
        raise Rx90Error(f"model {data.key}: {exc.message}", field=exc.field or "tau") from None
    try:
        low = ClassicFit(stribeck=True, max_velocity=LOW_RANGE).fit(data.qd[rows], data.tau[rows], std)
    except Rx90Error:
        low = None  # too few low-velocity plateaus for the low-range variant: reported as NaN
    result = {"data": data, "fit": fit, "classic": classic, "classic_low": low, "temperature": None, "base_rows": base,
              "series": series}
    if base is not None:
        result["temperature"] = fit_temperature(data.qd, data.tau, series, fit.model_)
    return result


def _row(key: str, result: dict) -> dict:
    fit, classic, low, temp = result["fit"], result["classic"], result["classic_low"], result["temperature"]
    row = {"model": key, "kind": fit.model_.kind}
    for name in _FRICTION_FIELDS:
        row[name] = float(fit.params_.get(name, math.nan))
        row[f"{name}_std"] = float(fit.std_.get(name, math.nan))
    row["rms_log_error"] = float(fit.rms_log_error_)
    row["n_plateaus"] = int(fit.n_plateaus_)
    cm = classic.model_
    row.update(
        classic_T_c=float(cm.coulomb),
        classic_T_stribeck=float(cm.stribeck),
        classic_qd_s=float(cm.qd_s) if cm.qd_s is not None else math.nan,
        classic_delta=float(cm.delta),
        classic_c_v=float(cm.viscous),
        classic_rms_log_error=float(classic.rms_log_error_),
        classic_low_rms_log_error=float(low.rms_log_error(result["data"].qd, result["data"].tau)) if low is not None else math.nan,
    )
    data = result["data"]
    base = result["base_rows"]
    row["temperature_degC"] = float(np.mean(data.temperature if base is None else data.temperature[base])) if data.temperature is not None else math.nan
    row["beta_K"] = float(temp.beta_K) if temp is not None else math.nan
    row["beta_std_K"] = float(temp.beta_std_K) if temp is not None else math.nan
    return row


def _summary(rows: list[dict], extra: dict) -> dict:
    models = {}
    for row in rows:
        entry = {k: row[k] for k in ("kind", "T_aBL", "qd_s", "delta_a")}
        if row["kind"] == "bearing":
            entry.update(T_vl=row["T_vl"], qd_l=row["qd_l"])
        else:
            entry.update(c_v=row["c_v"], delta_v=row["delta_v"])
        entry.update(rms_log_error=row["rms_log_error"], classic_rms_log_error=row["classic_rms_log_error"])
        if not math.isnan(row["beta_K"]):
            entry.update(beta_K=row["beta_K"], beta_std_K=row["beta_std_K"])
        models[row["model"]] = entry
    return {"models": models, **extra}


def run_fit_friction(
    *,
    data: Path,
    out: Path,
    robot: Path | None = None,
    fast_velocity: float = 0.5,
    force: bool = False,
    figures: bool = True,
    command: str = "rx90 fit-friction",
    progress: Callable[[str], None] | None = None,
) -> FitFrictionResult:
    """Fit the friction models on a stribeck/1 file and write friction/1 plus figures to ``out``.

    ``figures``: False writes no figures (the summary lists none); figures are not part of the
    up-to-date check.
    """
    data, out = Path(data), Path(out)
    friction_path = out / "friction.parquet"
    summary_path = out / "friction.summary.json"
    arguments = {"fast_velocity": fast_velocity}
    configs = [robot] if robot is not None else []
    if not force and is_up_to_date(friction_path, [data], configs, arguments) and summary_path.exists():
        summary = load_json(summary_path)
        return FitFrictionResult(friction_path, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    df = _load_plateaus(data)
    wrist_rows = df["joint"].isin([5, 6]).to_numpy()
    wrist = {"qd5", "qd6"} <= set(df.columns) and bool(wrist_rows.any())
    kinds = _model_kinds(Path(robot) if robot is not None else None, wrist)
    wrist_fit = None
    if wrist:
        w = df[wrist_rows]
        try:
            wrist_fit = WristStribeckFit(fast_velocity=fast_velocity, kinds={k: kinds[k] for k in "abc"}).fit(
                w["joint"].to_numpy(float), w["qd5"].to_numpy(float), w["qd6"].to_numpy(float), w["tau"].to_numpy(float),
                w["tau_std"].to_numpy(float) if "tau_std" in w.columns else None,
            )
        except Rx90Error as exc:
            raise Rx90Error(exc.message, file=data, field=exc.field) from None
    fits = {}
    for model_data in _split_models(df, kinds, wrist_fit):
        if progress is not None:
            progress(model_data.key)
        try:
            fits[model_data.key] = _fit_one(model_data, fast_velocity)
        except Rx90Error as exc:
            raise Rx90Error(exc.message, file=data, field=exc.field) from None
    if not fits:
        raise Rx90Error("no plateaus for any friction model", file=data, field="joint")
    rows = [_row(key, result) for key, result in fits.items()]
    table = pd.DataFrame(rows)
    extra = {"wrist_presliding_offsets": wrist_fit.presliding_offsets_,
             # derived wrist plateaus without a sign (within 2 sigma of zero: tau_std and the subtracted Tc0 estimate), left out per model
             "excluded_plateaus": wrist_fit.excluded_plateaus_,
             # wrist velocities [rad/s] whose own Tc0 departed from their direction's mean and was used instead
             "wrist_presliding_offset_departs": {f"{v:g}": tc0 for v, tc0 in
                                                 sorted(wrist_fit.presliding_offset_departs_.items())}} \
        if wrist_fit is not None else {}
    provenance = Provenance.new(FRICTION.id, command, arguments, inputs=[data], configs=configs, extra={"source": str(data), **extra})
    out.mkdir(parents=True, exist_ok=True)
    figure_paths = write_figures(fits, out) if figures else []
    save_table(friction_path, table, provenance)
    summary = _summary(rows, {**extra, "figures": [str(p) for p in figure_paths], "friction": str(friction_path)})
    save_json(summary_path, summary, provenance)
    return FitFrictionResult(friction_path, figure_paths, summary, fits=fits)


# --------------------------------------------------------------------------------------------
# figures (thesis figs 3.3, 3.12, 3.13, 3.14)


def _plateau_statistics(qd: np.ndarray, tau: np.ndarray):
    """Mean and sample std of the friction torque per plateau speed, directions pooled (odd model)."""
    speed = np.abs(qd)
    torque = np.sign(qd) * tau
    keys = np.round(np.log(speed), 6)
    unique = np.unique(keys)
    mean = np.array([torque[keys == k].mean() for k in unique])
    std = np.array([torque[keys == k].std(ddof=1) if np.sum(keys == k) > 1 else 0.0 for k in unique])
    return np.exp(unique), mean, std


def _grid(n: int):
    plt = pyplot()
    cols = min(n, 4)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def write_figures(fits: dict, out: Path) -> list[Path]:
    """Stribeck curves linear and log-log, classic fits full/low range, relative error, temperature."""
    plt = pyplot()

    paths = []
    keys = list(fits)
    for name, log in (("stribeck.png", False), ("stribeck_loglog.png", True)):
        fig, axes = _grid(len(keys))
        for ax, key in zip(axes, keys):
            r = fits[key]
            d = r["data"]
            speed, mean, std = _plateau_statistics(d.qd, d.tau)
            grid = np.geomspace(max(speed.min() * 0.8, 1e-5), speed.max() * 1.1, 300)
            ax.errorbar(speed, mean, yerr=std, fmt="o", ms=3, capsize=2, label="measured mean ± s")
            ax.plot(grid, r["fit"].model_.sliding(grid), "-", label=f"{r['fit'].model_.kind} model (3.48)")
            ax.plot(grid, r["classic"].model_.sliding(grid), "--", label="classic (3.5)")
            if log:
                ax.set_xscale("log")
                ax.set_yscale("log")
            ax.set_title(f"model {key}")
            ax.set_xlabel("|qd| [rad/s]")
            ax.set_ylabel("friction torque [N·m]")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.suptitle("Stribeck curves" + (" (log-log, thesis fig 3.13)" if log else " (thesis fig 3.12)"))
        paths.append(finish_figure(out / name, fig))

    fig, axes = _grid(len(keys))
    for ax, key in zip(axes, keys):
        r = fits[key]
        speed, mean, std = _plateau_statistics(r["data"].qd, r["data"].tau)
        grid = np.linspace(0.0, speed.max() * 1.05, 400)[1:]
        ax.plot(speed, mean, "o", ms=3, label="measured")
        ax.plot(grid, r["classic"].model_.sliding(grid), "--", label="classic, full range")
        if r["classic_low"] is not None:
            ax.plot(grid, r["classic_low"].model_.sliding(grid), "-.", label=f"classic, 0-{LOW_RANGE} rad/s")
        ax.plot(grid, r["fit"].model_.sliding(grid), "-", lw=0.8, label="tribological")
        ax.set_title(f"model {key}")
        ax.set_xlabel("|qd| [rad/s]")
        ax.set_ylabel("[N·m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Classic model fits, full and low range (thesis fig 3.3)")
    paths.append(finish_figure(out / "classic_fits.png", fig))

    fig, axes = _grid(len(keys))
    for ax, key in zip(axes, keys):
        r = fits[key]
        speed, mean, _ = _plateau_statistics(r["data"].qd, r["data"].tau)
        ax.semilogx(speed, 100 * (r["fit"].model_.sliding(speed) - mean) / mean, "o-", ms=3, label="tribological")
        ax.semilogx(speed, 100 * (r["classic"].model_.sliding(speed) - mean) / mean, "s--", ms=3, label="classic")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_title(f"model {key}")
        ax.set_xlabel("|qd| [rad/s]")
        ax.set_ylabel("relative error [%]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Relative model error across velocity")
    paths.append(finish_figure(out / "relative_error.png", fig))

    with_temperature = [k for k in keys if fits[k]["temperature"] is not None]
    if with_temperature:
        fig, axes = plt.subplots(len(with_temperature), 2, figsize=(9, 3.2 * len(with_temperature)), squeeze=False)
        for (ax_curve, ax_law), key in zip(axes, with_temperature):
            r = fits[key]
            t = r["temperature"]
            d = r["data"]
            for model, temperature_K in zip(t.models(), t.temperatures_K):
                rows = np.abs(r["series"] + 273.15 - temperature_K) <= 1e-6
                speed, mean, _ = _plateau_statistics(d.qd[rows], d.tau[rows])
                line = ax_curve.loglog(speed, mean, "o", ms=3)[0]
                grid = np.geomspace(speed.min(), speed.max(), 200)
                ax_curve.loglog(grid, model.sliding(grid), "-", color=line.get_color(), label=f"{temperature_K - 273.15:.1f} °C")
            ax_curve.set_title(f"model {key}: Stribeck curve per temperature (fig 3.14)")
            ax_curve.set_xlabel("|qd| [rad/s]")
            ax_curve.set_ylabel("[N·m]")
            ax_curve.legend(fontsize=7)
            k = t.linear_names.index(t.viscous_name)
            inv_T = 1.0 / t.temperatures_K
            ax_law.errorbar(inv_T * 1e3, t.linear_values[:, k], yerr=t.linear_std[:, k], fmt="o")
            grid = np.linspace(inv_T.min(), inv_T.max(), 50)
            ax_law.plot(grid * 1e3, t.viscous_ref * np.exp(t.beta_K * (grid - 1.0 / t.reference_temperature_K)), "-",
                        label=f"β = {t.beta_K:.0f} ± {t.beta_std_K:.0f} K")
            ax_law.set_xlabel("1000 / T [1/K]")
            ax_law.set_ylabel(t.viscous_name)
            ax_law.set_yscale("log")
            ax_law.legend(fontsize=7)
        paths.append(finish_figure(out / "temperature.png", fig))
    return paths
