"""Stage ``rx90 diagnose``: where do model and measurement disagree, which missing effect is it?

measurement/1 file(s) + robot config + an identified params/1 model (and any effects a previous
diagnosis appended to it) -> torque residuals τ_measured - τ_model along the measured motion
(inverse dynamics with the model's sliding friction, as ``validate``, thesis 4.29) -> regimes,
bands, worst windows -> the greedy, cross-validated selection of
:class:`~rx90.model.diagnosis.EffectSelector` over the catalogue :mod:`rx90.model.effect_terms`
-> writes into ``out``:

``diagnosis.json`` (``diagnosis/1``)
    The summary (``effects``, ``residual_rms_before``/``after``, ``regimes``, ``bands``,
    ``worst_windows``, ``whiteness_before``/``after``, ``unexplained``, ``passes``).
``params_augmented.parquet`` (``params/1``)
    The identified rows, then one row per appended effect magnitude (group ``effect``, names such
    as ``coulomb_5``, ``ripple_6_sin_k3``); metadata ``effects`` (each term's spec and values,
    for :func:`load_appended_effects`), ``model_version`` and ``diagnosis`` naming this run.
    :func:`~rx90.pipeline.models.robot_from_params` still reads the robot part unchanged.
``residuals.png``, ``rms_before_after.png``, ``whiteness.png``
    Residuals per joint over time with the worst windows marked (and the named effects' fitted
    torque); rms per joint and regime before/after; residual autocorrelation before/after.

Samples (what the model is evaluated on): periodic excitation data (metadata ``period_s``, a
``period`` column) keep every repeat's whole periods except the first and the last (fade-in and
transients, thesis 4.4.2), *without* averaging repeats or periods, so that slow drifts stay
visible; velocities and accelerations by Fourier differentiation of each contiguous stretch up to
the excitation's highest harmonic. Other data (Stribeck-like runs, seams) use a zero-phase
10 Hz Butterworth filter and central differences, per repeat. Temperatures ``temperature1..6``
are used when logged.

Tracking-error residuals of seam measurements (closed-loop simulation against the measured
path) are not diagnosed by this version; a seam measurement's torque columns are, like any
measurement's (non-periodic path).

Public API: ``run_diagnose``, ``DiagnoseResult``, ``prepare_samples``, ``DiagnosisSamples``,
``model_torque``, ``load_appended_effects``, ``append_effects``, ``list_candidates``, ``DEFAULT_MAX_EFFECTS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_figure, save_json, save_table
from rx90.errors import Rx90Error
from rx90.model import effect_terms as et
from rx90.model.diagnosis import REGIMES, EffectSelector
from rx90.model.friction import JointFriction
from rx90.model.robot import Robot
from rx90.pipeline.measurements import FILTER_CUTOFF_HZ, filtered_derivatives, fourier_derivatives, load_measurement
from rx90.pipeline.models import friction_to_records, load_params, params_frame, robot_from_params

N = 6
DEFAULT_MAX_EFFECTS = 3
COMMAND = "rx90 diagnose"
DIAGNOSIS_FILE = "diagnosis.json"
PARAMS_FILE = "params_augmented.parquet"
TEMPERATURE = [f"temperature{j}" for j in range(1, 7)]
WIDE_CUTOFF_HZ = 40.0  # bandwidth of the wide acceleration (elastic ringing)


def list_candidates() -> list[dict]:
    """The candidate catalogue for ``rx90 diagnose --list`` (name, description, joints, ...)."""
    return et.list_candidates()


# --------------------------------------------------------------------------------------------
# samples


@dataclass
class DiagnosisSamples:
    """Concatenated samples of all measurements, one segment per contiguous stretch."""

    t: np.ndarray
    q: np.ndarray
    q_measured: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qdd_wide: np.ndarray
    tau: np.ndarray
    segment: np.ndarray
    temperature: np.ndarray | None
    sample_rate_hz: float
    sources: list[dict] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _stretches(m) -> list[tuple[np.ndarray, str]]:
    """(row indices, method) of each contiguous stretch to diagnose in one measurement."""
    repeats = np.unique(m.repeat) if m.repeat is not None else np.array([0])
    out = []
    periodic = m.period_s is not None and m.period_index is not None
    n_per = int(round(m.period_s * m.sample_rate_hz)) if periodic else 0
    for r in repeats:
        rows = np.flatnonzero(m.repeat == r) if m.repeat is not None else np.arange(m.t.size)
        if periodic:
            periods = np.unique(m.period_index[rows])
            keep = periods[1:-1] if periods.size > 2 else periods
            idx = []
            for k in keep:
                pk = rows[m.period_index[rows] == k]
                if pk.size < n_per:
                    continue
                idx.append(pk[:n_per])
            if idx:
                out.append((np.concatenate(idx), "fourier"))
        else:
            out.append((rows, "filter"))
    return out


def prepare_samples(robot: Robot, paths: Sequence[Path], bandwidth_hz: float | None = None) -> DiagnosisSamples:
    """Read measurements and build the samples the residuals are computed on (module docstring)."""
    parts = {k: [] for k in ("t", "q", "q_measured", "qd", "qdd", "qdd_wide", "tau", "segment", "temperature")}
    sources, rates = [], []
    segment = 0
    have_temperature = True
    for path in paths:
        m = load_measurement(path, robot)
        rates.append(m.sample_rate_hz)
        temperature = None
        if all(c in m.frame.columns for c in TEMPERATURE):
            temperature = m.frame[TEMPERATURE].to_numpy(float)
            if not np.all(np.isfinite(temperature)):
                raise Rx90Error("temperatures contain NaN or non-numeric values", file=path, field="temperature1")
        fourier = m.meta.get("fourier") or {}
        if bandwidth_hz is not None:
            f_max = float(bandwidth_hz)
        elif "omega0" in fourier and fourier.get("harmonics"):
            f_max = float(fourier["omega0"]) * float(fourier["harmonics"]) / (2 * math.pi) * 1.0001
        else:
            f_max = FILTER_CUTOFF_HZ
        for idx, method in _stretches(m):
            if idx.size < 16:
                continue
            q_raw = m.q[idx]
            if m.qd is not None and m.qdd is not None:
                q, qd, qdd = q_raw, m.qd[idx], m.qdd[idx]
                how = "file"
            elif method == "fourier":
                q, qd, qdd = fourier_derivatives(q_raw, m.sample_rate_hz, f_max)
                how = f"fourier (<= {f_max:.3g} Hz)"
            else:
                cutoff = FILTER_CUTOFF_HZ if bandwidth_hz is None else min(float(bandwidth_hz), 0.45 * m.sample_rate_hz)
                q, qd, qdd = filtered_derivatives(q_raw, m.sample_rate_hz, cutoff)
                how = f"zero-phase Butterworth {cutoff:g} Hz"
            _, _, qdd_wide = filtered_derivatives(q_raw, m.sample_rate_hz, min(WIDE_CUTOFF_HZ, 0.4 * m.sample_rate_hz))
            parts["t"].append(m.t[idx])
            parts["q"].append(q)
            parts["q_measured"].append(q_raw)
            parts["qd"].append(qd)
            parts["qdd"].append(qdd)
            parts["qdd_wide"].append(qdd_wide)
            parts["tau"].append(m.tau[idx])
            parts["segment"].append(np.full(idx.size, segment))
            if temperature is None:
                have_temperature = False
            else:
                parts["temperature"].append(temperature[idx])
            sources.append({"file": str(path), "segment": segment, "samples": int(idx.size), "derivatives": how,
                            "experiment": m.meta.get("experiment"), "t_start": float(m.t[idx[0]]), "t_end": float(m.t[idx[-1]])})
            segment += 1
    if not parts["t"]:
        raise Rx90Error("no usable samples in the measurements (too short?)", field="--data")
    if max(rates) - min(rates) > 1e-6 * max(rates):
        raise Rx90Error(f"measurements have different sample rates {sorted(set(rates))} Hz", field="sample_rate_hz")
    cat = {k: np.concatenate(v) for k, v in parts.items() if k != "temperature" and v}
    temperature = np.concatenate(parts["temperature"]) if have_temperature and parts["temperature"] else None
    return DiagnosisSamples(t=cat["t"], q=cat["q"], q_measured=cat["q_measured"], qd=cat["qd"], qdd=cat["qdd"],
                            qdd_wide=cat["qdd_wide"], tau=cat["tau"], segment=cat["segment"], temperature=temperature,
                            sample_rate_hz=float(rates[0]), sources=sources)


# --------------------------------------------------------------------------------------------
# the model's torque along the measured motion


def presliding_correction(robot: Robot, context: et.EffectContext) -> np.ndarray:
    """The model's configured pre-sliding at reversals, kinematic form of thesis (3.78) [N·m] (N, 6).

    After a reversal of joint j the model's LuGre friction (config ``friction.presliding``,
    stiffness c0 of the joint's own model) rises from -F to +F over the travel d with
    T = F (1 - 2 exp(-d c0/F)); relative to the switching friction that is
    -2 F sgn(q̇_j) exp(-d c0/F), F the joint's friction level at rest (its asperity levels).
    Zero when the config has no LuGre pre-sliding.
    """
    cfg = robot.config.friction.presliding
    if getattr(cfg, "model", None) != "lugre":
        return np.zeros((context.n_samples, N))
    stiffness = np.asarray(cfg.stiffness, float).reshape(-1)
    friction: JointFriction = robot.friction
    keys = list(friction.model_keys)
    own = [keys.index(k) for k in ("1", "2", "3", "4", "a", "b")] if friction.coupled else list(range(N))
    C = np.asarray(friction.coupling_matrix, float)
    level = np.zeros(N)
    for i, key in enumerate(keys):
        g0 = float(np.abs(friction.models[key].asperity_torque(np.array([0.0])))[0])
        level += C[i] * g0
    out = np.zeros((context.n_samples, N))
    for j in range(N):
        c0 = stiffness[own[j]] if own[j] < stiffness.size else stiffness[-1]
        F = level[j]
        if F <= 0 or c0 <= 0:
            continue
        d = et.travel_since_reversal(context, j + 1)
        out[:, j] = -2.0 * F * np.sign(context.qd[:, j]) * np.exp(-d * c0 / F)
    return out


def model_torque(robot: Robot, context: et.EffectContext, effects=(), presliding: bool = False) -> np.ndarray:
    """The model's joint torque [N·m] (N, 6) along the context's motion: inverse dynamics + appended effects.

    ``presliding`` adds :func:`presliding_correction` (off by default: at 250 Hz the configured
    transition lasts a sample or two, which the selector leaves out of the fits anyway).
    """
    tau = context.tau_model.copy()
    if presliding:
        tau += presliding_correction(robot, context)
    return tau + et.appended_effect_torque(context, effects)


def load_appended_effects(params_path: str | Path, robot: Robot | None = None) -> list[tuple[et.EffectTerm, np.ndarray]]:
    """The effects a diagnosis appended to a params/1 model: [(term, values)], empty for a plain model.

    Evaluate them with ``term.torque(effect_context(robot, ...), values)`` or
    :func:`~rx90.model.effect_terms.appended_effect_torque`.
    """
    df, prov = load_params(params_path)
    records = prov.extra.get("effects") or []
    gear = None if robot is None else robot.gear_matrix
    values_by_name = dict(zip(df["name"], df["value"].to_numpy(float)))
    out = []
    for record in records:
        term = et.term_from_spec(record["spec"], gear)
        try:
            values = np.array([values_by_name[n] for n in term.names], float)
        except KeyError as exc:
            raise Rx90Error(f"effect {term.label}: row {exc.args[0]!r} missing", file=params_path, field="name") from None
        out.append((term, values))
    return out


def append_effects(path: str | Path, robot: Robot, effects, *, params: str | Path | None = None,
                   command: str = COMMAND) -> Path:
    """Write a params/1 model ``path``: ``params`` (None: the config's priors) with effects appended.

    ``effects`` [(term, values)]: one row per magnitude (group ``effect``, the term's names) and
    the spec in the metadata ``effects``, as :func:`run_diagnose` writes them (existing effects of
    ``params`` are kept); :func:`load_appended_effects` reads them back. For a model an engineer
    augments by hand, and for tests.
    """
    if params is not None:
        df, prov = load_params(params)
        base = df.reset_index(drop=True)
        extra = dict(prov.extra)
    else:
        base = params_frame(robot, robot.parameters, np.full(robot.n_parameters, np.nan), np.zeros(robot.n_parameters, bool))
        extra = {"friction_models": friction_to_records(robot.friction)}
    records = list(extra.get("effects") or [])
    rows = []
    start = int(base["index"].max()) + 1 if len(base) else 0
    for term, values in effects:
        values = np.asarray(values, float).reshape(-1)
        if values.shape[0] != term.n_values:
            raise Rx90Error(f"{term.label}: expected {term.n_values} values {list(term.names)}, got {values.shape[0]}",
                            field="values")
        for name, value in zip(term.names, values):
            rows.append({"index": start + len(rows), "name": name, "group": "effect", "value": float(value), "prior": 0.0,
                         "std": math.nan, "identifiable": True})
        records.append({"spec": term.spec(), "kind": term.kind, "values": values.tolist()})
    frame = pd.concat([base, pd.DataFrame(rows, columns=base.columns)], ignore_index=True) if rows else base
    frame = frame.astype({"index": int, "identifiable": bool})
    extra.update({"effects": records, "robot": robot.name})
    inputs = [Path(params)] if params is not None else []
    provenance = Provenance.new("params/1", command, {"effects": [t.label for t, _ in effects]}, inputs=inputs, extra=extra)
    return save_table(Path(path), frame, provenance)


# --------------------------------------------------------------------------------------------
# the stage


@dataclass
class DiagnoseResult:
    diagnosis_path: Path
    params_path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False
    selector: EffectSelector | None = field(default=None, repr=False)


def _rms(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(np.asarray(x) ** 2, axis=0))]


def run_diagnose(
    *,
    robot_path: Path,
    params: Path | None,
    data: Sequence[Path],
    out: Path,
    force: bool = False,
    max_effects: int = DEFAULT_MAX_EFFECTS,
    alpha: float = 0.01,
    kinds: Sequence[str] | None = None,
    bandwidth_hz: float | None = None,
    figures: bool = True,
    command: str = COMMAND,
    progress: Callable[[str], None] | None = None,
) -> DiagnoseResult:
    """Diagnose the model ``params`` (params/1; None: the config's priors) on measurements ``data``.

    Returns the summary (``effects`` empty when no significant missing effect is found) and writes
    ``diagnosis.json``, ``params_augmented.parquet`` and figures to ``out`` (module docstring).
    """
    robot_path, out = Path(robot_path), Path(out)
    data = [Path(p) for p in data]
    if not data:
        raise Rx90Error("give at least one measurement (--data)", field="--data")
    if max_effects < 0:
        raise Rx90Error(f"max_effects must be >= 0, got {max_effects}", field="--max-effects")
    diagnosis_path, params_out = out / DIAGNOSIS_FILE, out / PARAMS_FILE
    inputs = data + ([Path(params)] if params is not None else [])
    arguments = {"params": str(params) if params else None, "data": [str(p) for p in data], "max_effects": max_effects,
                 "alpha": alpha, "kinds": list(kinds) if kinds else None}
    if not force and diagnosis_path.exists() and params_out.exists() and is_up_to_date(diagnosis_path, inputs, [robot_path], arguments):
        summary = load_json(diagnosis_path)
        return DiagnoseResult(diagnosis_path, params_out, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = robot_from_params(robot_path, params)
    existing = load_appended_effects(params, robot) if params is not None else []
    if progress:
        progress("reading measurements")
    samples = prepare_samples(robot, data, bandwidth_hz)
    if progress:
        progress(f"model torques along {len(samples)} samples")
    context = et.effect_context(robot, t=samples.t, q=samples.q, qd=samples.qd, qdd=samples.qdd, segment=samples.segment,
                                q_measured=samples.q_measured, qdd_wide=samples.qdd_wide, temperature=samples.temperature,
                                sample_rate_hz=samples.sample_rate_hz)
    predicted = model_torque(robot, context, existing)
    residual = samples.tau - predicted
    terms = et.candidate_terms(context, kinds=kinds)
    existing_specs = [t.spec() for t, _ in existing]
    terms = [t for t in terms if t.spec() not in existing_specs]
    if progress:
        progress(f"fitting {len(terms)} candidates")
    selector = EffectSelector(alpha=alpha, max_effects=max_effects).fit(residual, context, terms, progress=progress)
    summary = _summary(selector, samples, residual, robot)
    summary["model"] = {"params": str(params) if params else None, "appended_before": [t.label for t, _ in existing]}

    out.mkdir(parents=True, exist_ok=True)
    provenance = Provenance.new("diagnosis/1", command, arguments, inputs=inputs, configs=[robot_path],
                                extra={"robot": robot.name})
    version = _model_version(params, selector)
    summary["model_version"] = version
    _write_params(params_out, robot, params, existing, selector, command, arguments, inputs, robot_path, diagnosis_path, version)
    summary["params_augmented"] = str(params_out)
    figure_paths = _figures(out, samples, context, selector) if figures else []
    summary["figures"] = [str(p) for p in figure_paths]
    save_json(diagnosis_path, summary, provenance)
    return DiagnoseResult(diagnosis_path, params_out, figure_paths, summary, selector=selector)


def _model_version(params, selector: EffectSelector) -> str:
    base = Path(params).stem if params is not None else "prior"
    named = "+".join(e.kind for e in selector.effects_) or "none"
    return f"{base}+diagnose[{named}]"


def _summary(selector: EffectSelector, samples: DiagnosisSamples, residual: np.ndarray, robot: Robot) -> dict:
    effects = selector.effects_summary()
    regimes = {name: {"rms_before": selector.regime_rms_before_[name]["rms"],
                      "rms_after": selector.regime_rms_after_[name]["rms"],
                      "samples": selector.regime_rms_before_[name]["samples"]} for name in REGIMES}
    bands = {"bands_hz": selector.bands_before_["bands_hz"], "rms_before": selector.bands_before_["rms"],
             "rms_after": selector.bands_after_["rms"]}

    def strip(w):
        return {"joints": [{k: v for k, v in row.items() if k != "acf"} for row in w["joints"]]}

    def locate(rows):
        for row in rows:
            src = next((s for s in samples.sources if s["segment"] == row["segment"]), None)
            if src:
                row["file"] = src["file"]
        return rows

    for e in effects:
        locate(e["evidence"]["windows"])
    unexplained = selector.unexplained_
    for u in unexplained:
        locate(u["windows"])
    return {
        "effects": effects,
        "found": bool(effects),
        "conclusion": ("named: " + ", ".join(f"{e['name']} (joints {e['joints']})" for e in effects)) if effects
        else "no significant missing effect found",
        "residual_rms_before": _rms(residual),
        "residual_rms_after": _rms(selector.residual_after_),
        "noise_floor": [float(v) for v in selector.noise_],
        "relative_rms_before": [float(r / m) if m > 0 else None for r, m in zip(_rms(residual), _rms(samples.tau))],
        "regimes": regimes,
        "drift": selector.drift_before_,
        "bands": bands,
        "worst_windows": locate(selector.worst_windows_),
        "whiteness_before": strip(selector.whiteness_before_),
        "whiteness_after": strip(selector.whiteness_after_),
        "unexplained": unexplained,
        "passes": selector.passes_,
        "samples": int(len(samples)),
        "sources": samples.sources,
        "sample_rate_hz": samples.sample_rate_hz,
        "temperatures_logged": samples.temperature is not None,
        "settings": {"alpha": selector.alpha, "n_folds": selector.n_folds, "n_blocks": selector.n_blocks,
                     "min_cv_reduction": selector.min_cv_reduction, "min_fold_agreement": selector.min_fold_agreement,
                     "max_effects": selector.max_effects, "window_s": selector.window_s},
    }


def _write_params(path: Path, robot: Robot, params, existing, selector: EffectSelector, command, arguments, inputs,
                  robot_path, diagnosis_path, version) -> None:
    if params is not None:
        df, prov = load_params(params)
        base = df.reset_index(drop=True)
        extra = dict(prov.extra)
    else:
        base = params_frame(robot, robot.parameters, np.full(robot.n_parameters, np.nan), np.zeros(robot.n_parameters, bool))
        extra = {}
    rows = []
    records = list(extra.get("effects") or [])
    start = int(base["index"].max()) + 1 if len(base) else 0
    for effect in selector.effects_:
        for summary, term in zip(effect.term_summaries(), effect.terms):
            for name, value, std in zip(term.names, summary["values"], summary["values_std"]):
                rows.append({"index": start + len(rows), "name": name, "group": "effect", "value": value, "prior": 0.0,
                             "std": std, "identifiable": True})
            records.append({"spec": term.spec(), "kind": effect.kind, "values": summary["values"], "std": summary["values_std"],
                            "diagnosis": str(diagnosis_path), "pass": effect.pass_index + 1})
    frame = pd.concat([base, pd.DataFrame(rows, columns=base.columns)], ignore_index=True) if rows else base
    frame = frame.astype({"index": int, "identifiable": bool})
    extra.update({"effects": records, "model_version": version, "diagnosis": str(diagnosis_path), "robot": robot.name})
    provenance = Provenance.new("params/1", command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    if "friction_models" not in extra:
        provenance.extra["friction_models"] = friction_to_records(robot.friction)
    save_table(path, frame, provenance)


# --------------------------------------------------------------------------------------------
# figures


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _figures(out: Path, samples: DiagnosisSamples, context: et.EffectContext, selector: EffectSelector) -> list[Path]:
    plt = _plt()
    paths = []
    # a continuous plotting time: segments one after the other
    t_plot = np.empty(len(samples))
    offset = 0.0
    for seg in np.unique(samples.segment):
        sel = samples.segment == seg
        t = samples.t[sel]
        t_plot[sel] = t - t[0] + offset
        offset = t_plot[sel][-1] + 1.0 / samples.sample_rate_hz
    before, after = selector.residual_before_, selector.residual_after_
    fig, axes = plt.subplots(3, 2, figsize=(13, 8.5), sharex=True)
    fitted = sum((e.torque for e in selector.effects_), np.zeros_like(before))
    for j, ax in enumerate(axes.T.flat):
        ax.plot(t_plot, before[:, j], lw=0.6, color="0.45", label="residual before")
        if selector.effects_:
            ax.plot(t_plot, fitted[:, j], lw=0.8, color="C1", label="named effects (fitted)")
            ax.plot(t_plot, after[:, j], lw=0.6, color="C0", alpha=0.8, label="residual after")
        for w in selector.worst_windows_:
            if w["joint"] == j + 1:
                ax.axvspan(t_plot[w["start_index"]], t_plot[w["stop_index"] - 1], color="r", alpha=0.15)
        ax.set_ylabel(f"joint {j + 1} [N·m]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t [s] (segments one after the other)")
    title = ", ".join(f"{e.kind} {e.joints}" for e in selector.effects_) or "no significant missing effect"
    fig.suptitle(f"Torque residuals, worst windows shaded; named: {title}")
    fig.tight_layout()
    paths.append(save_figure(out / "residuals.png", fig))
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1, 2.2]})
    x = np.arange(N)
    rb, ra = np.sqrt(np.mean(before**2, axis=0)), np.sqrt(np.mean(after**2, axis=0))
    axes[0].bar(x - 0.2, rb, 0.4, label="before")
    axes[0].bar(x + 0.2, ra, 0.4, label="after")
    axes[0].plot(x, selector.noise_, "k_", ms=14, label="noise floor")
    axes[0].set_xticks(x, [f"J{j + 1}" for j in range(N)])
    axes[0].set_yscale("log")
    axes[0].set_ylabel("rms residual [N·m]")
    axes[0].set_title("per joint")
    axes[0].legend(fontsize=7)
    names = [r for r in REGIMES]
    width = 0.8 / N
    for j in range(N):
        vb = [selector.regime_rms_before_[r]["rms"][j] or 0.0 for r in names]
        va = [selector.regime_rms_after_[r]["rms"][j] or 0.0 for r in names]
        pos = np.arange(len(names)) + (j - N / 2 + 0.5) * width
        ratio = np.where(np.asarray(vb) > 0, np.asarray(va) / np.maximum(vb, 1e-300), np.nan)
        axes[1].bar(pos, ratio, width, label=f"J{j + 1}")
    axes[1].axhline(1.0, color="k", lw=0.8)
    axes[1].set_xticks(np.arange(len(names)), [n.replace("_", "\n") for n in names], fontsize=8)
    axes[1].set_ylabel("rms after / rms before")
    axes[1].set_title("per regime")
    axes[1].legend(fontsize=7, ncol=6)
    fig.tight_layout()
    paths.append(save_figure(out / "rms_before_after.png", fig))
    plt.close(fig)

    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, sharey=True)
    lags = np.arange(len(selector.whiteness_before_["joints"][0]["acf"])) / samples.sample_rate_hz
    for j, ax in enumerate(axes.flat):
        wb, wa = selector.whiteness_before_["joints"][j], selector.whiteness_after_["joints"][j]
        ax.plot(lags, wb["acf"], ".-", ms=3, label=f"before (LB p={wb['p_value']:.2g})")
        ax.plot(lags, wa["acf"], ".-", ms=3, label=f"after (LB p={wa['p_value']:.2g})")
        band = 2.0 / math.sqrt(len(samples))
        ax.axhspan(-band, band, color="0.8", alpha=0.5)
        ax.set_title(f"joint {j + 1}", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("lag [s]")
    fig.suptitle("Residual autocorrelation before/after (white noise stays in the grey band)")
    fig.tight_layout()
    paths.append(save_figure(out / "whiteness.png", fig))
    plt.close(fig)
    return paths
