"""Stage ``rx90 diagnose``: where do model and measurement disagree, which missing effect is it?

measurement/1 file(s) + robot config + an identified params/1 model (and any effects a previous
diagnosis appended to it) -> torque residuals τ_measured - τ_model along the measured motion
(inverse dynamics with the model's sliding friction, as ``validate``, thesis 4.29) -> regimes,
bands, worst windows -> the greedy, cross-validated selection of
:class:`~rx90.model.diagnosis.selector.EffectSelector` over the catalogue :mod:`rx90.model.effects.terms`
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

With ``baseline`` runs (``--baseline``: a reference run of the same arm before the change, the
same experiment, one per measurement) the residual diagnosed is the run's minus the baseline's on
the same samples (:func:`baseline_residual`): the model's own error along the motion cancels, and
the selector's tests are against the noise of the two runs (its high-frequency check is then the
paired :func:`~rx90.model.diagnosis.selector.high_frequency_excess`); ``diagnosis.json`` has a
``baseline`` section with both runs' residual rms. A seam's tracking section is then paired too
(:func:`~rx90.model.diagnosis.tracking.paired_tracking_residual`: the same references, so the
model's closed loop is one simulation and its error cancels; the section's ``baseline`` has both
runs' rms).

Samples (what the model is evaluated on): periodic excitation data (metadata ``period_s``, a
``period`` column) keep every repeat's whole periods except the first and the last (fade-in and
transients, thesis 4.4.2), *without* averaging repeats or periods, so that slow drifts stay
visible; velocities and accelerations by Fourier differentiation of each contiguous stretch up to
the excitation's highest harmonic. Other data (Stribeck-like runs, seams) use a zero-phase
10 Hz Butterworth filter and central differences, per repeat. Temperatures ``temperature1..6``
are used when logged.

Seam measurements (``experiment: seam`` with references ``qr1..6``) are diagnosed twice: their
torque columns like any measurement's (non-periodic path), and their *tracking error* (section
``tracking`` of ``diagnosis.json``, figure ``tracking.png``; :func:`diagnose_tracking`): the
model's closed loop (with its appended effects, as ``rx90 simulate`` runs them) follows the
measured references, e = q_measured - q_simulated is located per joint, regime and worst window,
with the focal-point difference in the seam frame [mm]; then each candidate magnitude is pushed
through the closed loop (one finite-difference sensitivity run per magnitude, friction-type
candidates natively in the friction block) and the same selector fits magnitudes to e. Effects
named from the tracking error are reported there, not appended to the model.

Impact tests (``rx90 measure tap``) are not torque logs: they are diagnosed on their transmissions
(section ``flexibility``, :func:`diagnose_taps`): the tap fit of each (with the model's inertia),
against the baseline's tap when given, and joint elasticity named where a transmission lost half
its stiffness (:func:`rx90.model.diagnosis.flexibility.stiffness_change`; a soft joint's torque in
an excitation log is below that log's noise in its band, measured there). Reported in ``effects``
(``experiment: tap``), not appended to the model.

Public API: ``run_diagnose``, ``DiagnoseResult``, ``prepare_samples``, ``DiagnosisSamples``,
``model_torque``, ``baseline_residual``, ``load_appended_effects``, ``append_effects``, ``list_candidates``, ``DEFAULT_MAX_EFFECTS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd
from pydantic import ValidationError

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json, save_table
from rx90.config import Body
from rx90.errors import Rx90Error
from rx90.model.effects import terms as et
from rx90.model.diagnosis.selector import REGIMES, EffectSelector
from rx90.model.diagnosis.flexibility import STIFFNESS_LOSS, stiffness_change
from rx90.model.flexibility.tap import fit_flexibility
from rx90.model.diagnosis.tracking import (TrackingResidual, diagnose_tracking_residual, paired_tracking_residual,
                                           tracking_residual_of)
from rx90.model.arm.robot import Robot, body_parameters
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import (FILTER_CUTOFF_HZ, filtered_derivatives, fourier_derivatives, is_tap_measurement,
                                       load_measurement, load_taps)
from rx90.pipeline.models import (friction_to_records, load_appended_effects, load_params, model_presliding,  # noqa: F401
                                  params_frame, robot_from_params)
from rx90.schemas import DIAGNOSIS, PARAMS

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
    presliding: str = "switching"  # the model's friction at reversals (its pre-sliding along each segment)
    added_link6: np.ndarray | None = None  # (N, 10) link 6's change by a test mass in a log's metadata, or None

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


def prepare_samples(robot: Robot, paths: Sequence[Path], bandwidth_hz: float | None = None,
                    presliding: str = "switching", windows: Sequence[tuple[float, float]] | None = None) -> DiagnosisSamples:
    """Read measurements and build the samples the residuals are computed on (module docstring).

    ``presliding``: the friction at reversals of the model (:func:`rx90.pipeline.models.model_presliding`),
    kept for :func:`context_of` (whole periods wrap around). ``windows`` [(start, end) s]: only those
    stretches of each file's time axis, each a segment of its own (no derivative crosses a gap; a
    window of periodic data is differentiated as a log).
    """
    parts = {k: [] for k in ("t", "q", "q_measured", "qd", "qdd", "qdd_wide", "tau", "segment", "temperature",
                             "added_link6")}
    sources, rates = [], []
    segment = 0
    have_temperature = True
    for path in paths:
        m = load_measurement(path, robot)
        rates.append(m.sample_rate_hz)
        added = _test_mass_parameters(m.meta, path)
        temperature = None
        if m.has(TEMPERATURE):
            temperature = m.read(TEMPERATURE)
            if not np.all(np.isfinite(temperature)):
                raise Rx90Error("temperatures contain NaN or non-numeric values", file=path, field="temperature1")
        fourier = m.meta.get("fourier") or {}
        if bandwidth_hz is not None:
            f_max = float(bandwidth_hz)
        elif "omega0" in fourier and fourier.get("harmonics"):
            f_max = float(fourier["omega0"]) * float(fourier["harmonics"]) / (2 * math.pi) * 1.0001
        else:
            f_max = FILTER_CUTOFF_HZ
        for idx, method in _windowed(_stretches(m), m.t, windows, path):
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
            parts["added_link6"].append(np.broadcast_to(added, (idx.size, 10)))
            if temperature is None:
                have_temperature = False
            else:
                parts["temperature"].append(temperature[idx])
            sources.append({"file": str(path), "segment": segment, "samples": int(idx.size), "derivatives": how,
                            "periodic": method == "fourier",
                            "experiment": m.meta.get("experiment"), "t_start": float(m.t[idx[0]]), "t_end": float(m.t[idx[-1]]),
                            **({"test_mass_kg": float(added[0])} if added.any() else {})})
            segment += 1
    if not parts["t"]:
        raise Rx90Error("no usable samples in the measurements (too short?)", field="--data")
    if max(rates) - min(rates) > 1e-6 * max(rates):
        raise Rx90Error(f"measurements have different sample rates {sorted(set(rates))} Hz", field="sample_rate_hz")
    cat = {k: np.concatenate(v) for k, v in parts.items() if k != "temperature" and v}
    temperature = np.concatenate(parts["temperature"]) if have_temperature and parts["temperature"] else None
    added = cat["added_link6"] if np.any(cat["added_link6"] != 0.0) else None
    return DiagnosisSamples(t=cat["t"], q=cat["q"], q_measured=cat["q_measured"], qd=cat["qd"], qdd=cat["qdd"],
                            qdd_wide=cat["qdd_wide"], tau=cat["tau"], segment=cat["segment"], temperature=temperature,
                            sample_rate_hz=float(rates[0]), sources=sources, presliding=presliding, added_link6=added)


def _test_mass_parameters(meta: dict, path: Path) -> np.ndarray:
    """Link 6's ten inertial parameters of the test mass a log was measured with (its metadata's
    ``test_mass``, ``rx90 measure excitation --test-mass``; thesis 4.4.4), zeros without one."""
    body = meta.get("test_mass")
    if body is None:
        return np.zeros(10)
    try:
        body = Body.model_validate(body)
    except ValidationError as exc:
        raise Rx90Error(f"the log's test_mass is not a body (mass, com, inertia): {exc.errors()[0]['msg']}",
                        file=Path(path), field="test_mass") from None
    return body_parameters(body)


def _windowed(stretches, t: np.ndarray, windows, path):
    """The stretches cut to the time windows (each window of each stretch a stretch of its own)."""
    if not windows:
        yield from stretches
        return
    stretches = list(stretches)
    for start, end in windows:
        found = False
        for idx, method in stretches:
            inside = idx[(t[idx] >= start - 1e-9) & (t[idx] <= end + 1e-9)]
            if inside.size:
                found = True
                yield inside, ("filter" if inside.size < idx.size else method)
        if not found:
            raise Rx90Error(f"window {start:g}:{end:g} s holds no samples; the log covers {t[0]:g} to {t[-1]:g} s",
                            file=path, field="--window")


def context_of(robot: Robot, samples: DiagnosisSamples) -> et.EffectContext:
    """The effect context of the model ``robot`` along the samples (its friction with the samples' pre-sliding)."""
    return et.model_context(robot, t=samples.t, q=samples.q, qd=samples.qd, qdd=samples.qdd, segment=samples.segment,
                            presliding=samples.presliding, added_link6=samples.added_link6,
                            periodic={source["segment"]: source["periodic"] for source in samples.sources},
                            q_measured=samples.q_measured, qdd_wide=samples.qdd_wide, temperature=samples.temperature,
                            sample_rate_hz=samples.sample_rate_hz)


# --------------------------------------------------------------------------------------------
# a reference run of the same arm


def baseline_residual(robot: Robot, samples: DiagnosisSamples, baseline: Sequence[Path], effects=(),
                      bandwidth_hz: float | None = None, windows=None) -> np.ndarray:
    """The model's torque residual (N, 6) [N·m] of the ``baseline`` runs on the samples of ``samples``.

    A baseline is a reference run of the same arm before the change (an engineer's acceptance or
    last good run): the same experiment on the same trajectory, so that its samples pair with the
    diagnosed run's one to one. The model's own error along that motion (its friction law, its
    inertias, the cabinet it does not know) is in both residuals; the paired difference keeps what
    changed and the noise of two runs, which every test of the selector is then made against.
    Raises :class:`Rx90Error` naming the baseline file when its samples do not pair (other
    experiment, trajectory, repeats or sample times).
    """
    reference = prepare_samples(robot, baseline, bandwidth_hz, presliding=samples.presliding, windows=windows)
    if len(reference) != len(samples) or not np.allclose(reference.t, samples.t, rtol=0.0, atol=0.25 / samples.sample_rate_hz):
        raise Rx90Error(f"the baseline's samples do not pair with the data's ({len(reference)} against {len(samples)} "
                        "samples or other sample times): expected the same experiment, trajectory and repeats",
                        file=Path(baseline[0]), field="--baseline")
    run_mass = np.zeros((len(samples), 10)) if samples.added_link6 is None else samples.added_link6
    reference_mass = np.zeros((len(reference), 10)) if reference.added_link6 is None else reference.added_link6
    if not np.allclose(run_mass, reference_mass, rtol=1e-9, atol=1e-12):
        raise Rx90Error("the baseline's test masses do not pair with the data's: give each loaded log (measure "
                        "excitation --test-mass) a baseline measured with the same test mass, in the same order",
                        file=Path(baseline[0]), field="--baseline")
    return reference.tau - model_torque(robot, context_of(robot, reference), effects)


# --------------------------------------------------------------------------------------------
# the model's torque along the measured motion


def torque_sensor_noise(robot: Robot) -> np.ndarray | None:
    """The data sheet's torque-sensing noise per joint [N·m]: the current noise σ_i,m of each motor
    through its torque constant K_m and the gear matrix, σ_τ,j = sqrt(Σ_m (T_mj K_m σ_i,m)²)
    (thesis 2.6: τ = Tᵀ K i); None when the config gives no current noise."""
    sensors, drive = robot.config.sensors, robot.config.drive
    sigma = getattr(sensors, "current_noise_std", None)
    if sigma is None:
        return None
    motor = np.asarray(drive.motor_constant, float) * np.asarray(sigma, float)
    return np.sqrt(((np.asarray(robot.gear_matrix, float) * motor[:, None]) ** 2).sum(axis=0))


def model_torque(robot: Robot, context: et.EffectContext, effects=()) -> np.ndarray:
    """The model's joint torque [N·m] (N, 6) along the context's motion: inverse dynamics (with the
    context's pre-sliding friction) + appended effects."""
    return context.tau_model + et.appended_effect_torque(context, effects)


# --------------------------------------------------------------------------------------------
# impact tests: the transmissions' stiffness against the baseline's (rx90.model.diagnosis.flexibility)


def tap_model(robot: Robot) -> tuple[Robot, list[int]]:
    """The model the taps are fitted with: ``robot`` with the data sheet's rotor inertia (the priors'
    Jm, ``robot.p_prior``) on the joints where the identification left it on its bound 0 (an excitation does not always
    separate a rotor from its link; a two-mass transmission needs the rotor). Returns the model and
    those joints (1-based)."""
    names = list(robot.parameter_names)
    p = np.array(robot.parameters, float)
    replaced = []
    for j in range(6):
        i = names.index(f"Jm{j + 1}")
        if not p[i] > 0:
            p[i] = float(robot.p_prior[i])
            replaced.append(j + 1)
    return (robot.with_parameters(p) if replaced else robot), replaced


def diagnose_taps(robot: Robot, data: Sequence[Path], baseline: Sequence[Path] = (), *, progress=None) -> dict:
    """The tap section: per impact test the tap fit of the model ``robot``
    (:func:`rx90.model.flexibility.tap.fit_flexibility`, about a minute each) and the joints whose
    transmission lost half its stiffness against the baseline's tap, or against the band's top
    without one (:func:`rx90.model.diagnosis.flexibility.stiffness_change`). A baseline that is not
    an impact test is refused naming its file. Effects named here are reported, not appended."""
    sections = []
    replaced = []
    if data:
        robot, replaced = tap_model(robot)
    for k, path in enumerate(data):
        if progress:
            progress(f"tap fit of {Path(path).name}")
        run = fit_flexibility(robot, load_taps(Path(path), robot))
        reference = None
        if baseline:
            if not is_tap_measurement(load_measurement(baseline[k], robot)):
                raise Rx90Error("the baseline of an impact test must be an impact test of the same arm",
                                file=Path(baseline[k]), field="--baseline")
            if progress:
                progress(f"tap fit of the baseline {Path(baseline[k]).name}")
            reference = fit_flexibility(robot, load_taps(Path(baseline[k]), robot))
        section = stiffness_change(run, reference)
        sections.append(section | {"file": str(path), "baseline": str(baseline[k]) if baseline else None})
    return {"taps": sections, "rotor_inertia_from_data_sheet": replaced,
            "note": ("impact tests: a transmission named elastic when its tap stiffness is at most "
                     f"{STIFFNESS_LOSS:g} of the baseline's (or of the band's top); reported, not appended")
            if sections else "no impact test among the data"}


# --------------------------------------------------------------------------------------------
# tracking-error residuals of seam measurements (closed loop against the measured path)

QR = [f"qr{j}" for j in range(1, 7)]


def is_seam_measurement(m) -> bool:
    """A seam run with its joint references (``rx90 measure seam`` or a robot's seam log)."""
    return m.meta.get("experiment") == "seam" and m.has(QR)


def tracking_residual(robot: Robot, path: Path, effects=()) -> TrackingResidual:
    """Read a seam measurement and subtract the model's closed loop on its references from it.

    The model ``robot`` with its appended ``effects`` (as ``rx90 simulate`` runs them,
    :func:`rx90.model.seam.run.effects_in_loop`) follows the measured references ``qr1..6``;
    the physics is :func:`rx90.model.diagnosis.tracking.tracking_residual_of` (with the seam
    frames estimated from the reference when the log has ``tcp_x..z``).
    """
    from scipy.interpolate import CubicSpline

    from rx90.model.seam.cartesian import reference_path_frames
    from rx90.model.seam.run import effects_in_loop

    m = load_measurement(path, robot)
    if not is_seam_measurement(m):
        raise Rx90Error("not a seam measurement with references qr1..qr6", file=path, field="qr1")
    q_ref = m.read(QR)
    if not np.all(np.isfinite(q_ref)):
        raise Rx90Error("references qr1..qr6 contain NaN or non-numeric values", file=path, field="qr1")
    t_ref = m.t
    qd_ref = CubicSpline(t_ref, q_ref, axis=0)(t_ref, 1)
    frames = reference_path_frames(robot, q_ref) if m.has([f"tcp_{a}" for a in "xyz"]) else None
    try:
        disturbance = effects_in_loop(robot, effects, t_ref, q_ref, qd_ref)
        return tracking_residual_of(robot, t_ref, q_ref, m.q, disturbance=disturbance, frames=frames, file=path,
                                    seam=m.meta.get("seam"))
    except Rx90Error as exc:
        raise Rx90Error(f"closed-loop simulation on the seam references: {exc.message}", file=path, field=exc.field) from None


def diagnose_tracking(robot: Robot, path: Path, effects=(), *, kinds: Sequence[str] | None = None, alpha: float = 0.01,
                      max_effects: int = DEFAULT_MAX_EFFECTS, name: bool = True, progress=None,
                      presliding: str = "switching", baseline: Path | None = None) -> tuple[dict, dict]:
    """The tracking section of one seam measurement: :func:`rx90.model.diagnosis.tracking.diagnose_tracking_residual`
    on the residual of :func:`tracking_residual` with the model's context along the measured samples.
    ``baseline``: the same seam welded by the same arm before the change: the residual diagnosed is
    then the run's minus the baseline's (:func:`~rx90.model.diagnosis.tracking.paired_tracking_residual`),
    and the section has ``baseline`` (its file and both runs' rms)."""
    if progress:
        progress(f"tracking: closed loop on the references of {Path(path).name}")
    tr = tracking_residual(robot, path, effects)
    samples = prepare_samples(robot, [path], presliding=presliding)
    if len(samples) != tr.t.size or not np.allclose(samples.t, tr.t):
        raise Rx90Error("a seam measurement must be one contiguous run (one repeat)", file=path, field="repeat")
    paired = None
    if baseline is not None:
        reference = tracking_residual(robot, Path(baseline), effects)
        paired = {"file": str(baseline), "rms_rad_run": _rms(tr.residual), "rms_rad_baseline": _rms(reference.residual),
                  "note": "the residual is the run's minus the baseline's on the same references (the model's own error cancels)"}
        tr = paired_tracking_residual(tr, reference)
    section, arrays = diagnose_tracking_residual(robot, tr, context_of(robot, samples), [t.spec() for t, _ in effects],
                                                 kinds=kinds, alpha=alpha, max_effects=max_effects, name=name,
                                                 progress=progress, presliding=presliding)
    section["baseline"] = paired
    return section, arrays


def _params_with_effects(robot: Robot, params, effects) -> tuple[pd.DataFrame, dict]:
    """params/1 rows and metadata: ``params`` (None: the config's priors) with ``effects`` appended.

    ``effects`` [(term, values, std, record)]: one row per magnitude (group ``effect``, the term's
    names) and ``record`` (the spec and values, plus whatever the caller records) appended to the
    metadata ``effects``; existing effects of ``params`` are kept.
    """
    if params is not None:
        df, prov = load_params(params)
        base = df.reset_index(drop=True)
        extra = dict(prov.extra)
    else:
        base = params_frame(robot, robot.parameters, np.full(robot.n_parameters, np.nan), np.zeros(robot.n_parameters, bool))
        extra = PARAMS.extra(presliding=model_presliding(robot, None))
    extra.setdefault("friction_models", friction_to_records(robot.friction))
    records = list(PARAMS.meta(extra, "effects", []))
    rows = []
    start = int(base["index"].max()) + 1 if len(base) else 0
    for term, values, std, record in effects:
        values = np.asarray(values, float).reshape(-1)
        if values.shape[0] != term.n_values:
            raise Rx90Error(f"{term.label}: expected {term.n_values} values {list(term.names)}, got {values.shape[0]}",
                            field="values")
        std = np.full(values.shape, math.nan) if std is None else np.asarray(std, float).reshape(-1)
        for name, value, sd in zip(term.names, values, std):
            rows.append({"index": start + len(rows), "name": name, "group": "effect", "value": float(value), "prior": 0.0,
                         "std": float(sd), "identifiable": True})
        records.append({"spec": term.spec(), "kind": term.kind, "values": values.tolist(), **record})
    frame = pd.concat([base, pd.DataFrame(rows, columns=base.columns)], ignore_index=True) if rows else base
    frame = frame.astype({"index": int, "identifiable": bool})
    extra.update(PARAMS.extra(effects=records, robot=robot.name))
    return frame, extra


def append_effects(path: str | Path, robot: Robot, effects, *, params: str | Path | None = None,
                   command: str = COMMAND) -> Path:
    """Write a params/1 model ``path``: ``params`` (None: the config's priors) with effects appended.

    ``effects`` [(term, values)], written as :func:`run_diagnose` writes them;
    :func:`load_appended_effects` reads them back. For a model an engineer augments by hand, and
    for tests.
    """
    effects = list(effects)
    frame, extra = _params_with_effects(robot, params, [(term, values, None, {}) for term, values in effects])
    inputs = [Path(params)] if params is not None else []
    provenance = Provenance.new(PARAMS.id, command, {"effects": [t.label for t, _ in effects]}, inputs=inputs, extra=extra)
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
    windows: Sequence[tuple[float, float]] | None = None,
    figures: bool = True,
    tracking: bool = True,
    tracking_names: bool = True,
    baseline: Sequence[Path] | None = None,
    command: str = COMMAND,
    progress: Callable[[str], None] | None = None,
) -> DiagnoseResult:
    """Diagnose the model ``params`` (params/1; None: the config's priors) on measurements ``data``.

    Returns the summary (``effects`` empty when no significant missing effect is found) and writes
    ``diagnosis.json``, ``params_augmented.parquet`` and figures to ``out`` (module docstring).
    ``tracking``: seam measurements among ``data`` also get the tracking-error section
    (:func:`diagnose_tracking`; ``tracking_names`` fits the candidates' closed-loop responses).
    ``baseline``: reference runs of the same arm before the change, one per ``data`` file, the same
    experiment (:func:`baseline_residual`): the diagnosis is then of the paired difference.
    """
    robot_path, out = Path(robot_path), Path(out)
    data = [Path(p) for p in data]
    if not data:
        raise Rx90Error("give at least one measurement (--data)", field="--data")
    if max_effects < 0:
        raise Rx90Error(f"max_effects must be >= 0, got {max_effects}", field="--max-effects")
    diagnosis_path, params_out = out / DIAGNOSIS_FILE, out / PARAMS_FILE
    baseline = [Path(p) for p in baseline or []]
    if baseline and len(baseline) != len(data):
        raise Rx90Error(f"give one baseline per measurement: {len(data)} --data, {len(baseline)} --baseline",
                        field="--baseline")
    inputs = data + baseline + ([Path(params)] if params is not None else [])
    arguments = {"params": str(params) if params else None, "data": [str(p) for p in data],
                 "baseline": [str(p) for p in baseline], "max_effects": max_effects,
                 "alpha": alpha, "kinds": list(kinds) if kinds else None, "tracking": tracking, "tracking_names": tracking_names,
                 "windows": [list(w) for w in windows or []]}
    if not force and diagnosis_path.exists() and params_out.exists() and is_up_to_date(diagnosis_path, inputs, [robot_path], arguments):
        summary = load_json(diagnosis_path)
        return DiagnoseResult(diagnosis_path, params_out, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = robot_from_params(robot_path, params)
    existing = load_appended_effects(params, robot) if params is not None else []
    if progress:
        progress("reading measurements")
    # impact tests are diagnosed on their transmissions (diagnose_taps), the rest on the torque residual
    is_tap = [is_tap_measurement(load_measurement(p, robot)) for p in data]
    tap_data = [p for p, tap in zip(data, is_tap) if tap]
    tap_baseline = [b for b, tap in zip(baseline, is_tap) if tap] if baseline else []
    data = [p for p, tap in zip(data, is_tap) if not tap]
    baseline = [b for b, tap in zip(baseline, is_tap) if not tap] if baseline else []
    if not data:
        raise Rx90Error("give at least one torque log (an excitation, a seam) beside the impact tests", field="--data")
    mode = model_presliding(robot, params)
    samples = prepare_samples(robot, data, bandwidth_hz, presliding=mode, windows=windows)
    if progress:
        progress(f"model torques along {len(samples)} samples ({mode} friction at reversals)")
    context = context_of(robot, samples)
    predicted = model_torque(robot, context, existing)
    residual = samples.tau - predicted
    reference = None
    if baseline:
        if progress:
            progress("the baseline's residual along the same samples")
        reference = baseline_residual(robot, samples, baseline, existing, bandwidth_hz, windows)
    terms = et.candidate_terms(context, kinds=kinds)
    existing_specs = [t.spec() for t, _ in existing]
    terms = [t for t in terms if t.spec() not in existing_specs]
    if progress:
        progress(f"fitting {len(terms)} candidates")
    selector = EffectSelector(alpha=alpha, max_effects=max_effects).fit(
        residual if reference is None else residual - reference, context, terms, progress=progress,
        sensor_noise=torque_sensor_noise(robot), baseline=reference)
    summary = _summary(selector, samples, selector.residual_before_, robot)
    summary["baseline"] = None if reference is None else {
        "files": [str(p) for p in baseline], "residual_rms_run": _rms(residual), "residual_rms_baseline": _rms(reference),
        "note": "residuals are the run's minus the baseline's on the same samples (the model's own error cancels)"}
    summary["model"] = {"params": str(params) if params else None, "appended_before": [t.label for t, _ in existing]}
    tracked = []
    if tracking:
        for k, path in enumerate(data):
            if is_seam_measurement(load_measurement(path, robot)):
                tracked.append(diagnose_tracking(robot, path, existing, kinds=kinds, alpha=alpha, max_effects=max_effects,
                                                 name=tracking_names, progress=progress, presliding=mode,
                                                 baseline=baseline[k] if baseline else None))
    summary["flexibility"] = diagnose_taps(robot, tap_data, tap_baseline, progress=progress)
    for section in summary["flexibility"]["taps"]:
        if section["effect"] is not None:
            summary["effects"].append(section["effect"] | {"file": section["file"]})
    if summary["effects"]:
        summary["found"] = True
        summary["conclusion"] = "named: " + ", ".join(
            f"{e['name']} (joints {e['joints']}{', tap' if e.get('experiment') == 'tap' else ''})" for e in summary["effects"])
    summary["tracking"] = {"seams": [section for section, _ in tracked],
                           "note": ("tracking-error residuals of the seam measurements; effects named there are "
                                    "reported, not appended to the model") if tracked else "no seam measurement among the data"}

    out.mkdir(parents=True, exist_ok=True)
    provenance = Provenance.new(DIAGNOSIS.id, command, arguments, inputs=inputs, configs=[robot_path],
                                extra={"robot": robot.name})
    version = _model_version(params, selector)
    summary["model_version"] = version
    _write_params(params_out, robot, params, existing, selector, command, arguments, inputs, robot_path, diagnosis_path, version)
    summary["params_augmented"] = str(params_out)
    figure_paths = _figures(out, samples, context, selector) if figures else []
    if figures:
        for k, (section, arrays) in enumerate(tracked):
            figure_paths.append(_tracking_figure(out / f"tracking{'' if len(tracked) == 1 else k + 1}.png", section, arrays))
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
    found = []
    for effect in selector.effects_:
        for summary, term in zip(effect.term_summaries(), effect.terms):
            found.append((term, summary["values"], summary["values_std"],
                          {"std": summary["values_std"], "diagnosis": str(diagnosis_path), "pass": effect.pass_index + 1}))
    frame, extra = _params_with_effects(robot, params, found)
    extra.update(PARAMS.extra(model_version=version, diagnosis=str(diagnosis_path)))
    provenance = Provenance.new(PARAMS.id, command, arguments, inputs=inputs, configs=[robot_path], extra=extra)
    save_table(path, frame, provenance)


# --------------------------------------------------------------------------------------------
# figures


def _tracking_figure(path: Path, section: dict, arrays: dict) -> Path:
    """Tracking residual per joint [µrad] with its worst windows (and named effects), focal-point difference [mm]."""
    plt = pyplot()
    t, residual = arrays["t"], arrays["residual"]
    d = arrays.get("path_error_difference")
    fig, axes = plt.subplots(4 if d is not None else 3, 2, figsize=(13, 9.5), sharex=True)
    for j, ax in enumerate(axes[:3].T.flat):
        ax.plot(t, residual[:, j] * 1e6, lw=0.7, color="0.4", label="q measured - q simulated")
        if "named" in arrays and np.any(arrays["named"]):
            ax.plot(t, arrays["named"][:, j] * 1e6, lw=0.8, color="C1", label="named effects (closed-loop response)")
        for w in arrays["windows"]:
            if w["joint"] == j + 1:
                ax.axvspan(w["t_start"], w["t_end"], color="r", alpha=0.15)
        ax.set_ylabel(f"joint {j + 1} [µrad]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    if d is not None:
        for ax, k, axis in ((axes[3, 0], 1, "lateral y"), (axes[3, 1], 2, "vertical z")):
            ax.plot(t, d[:, k] * 1e3, lw=0.8)
            ax.set_ylabel(f"{axis} [mm]")
            ax.set_title("measured - simulated path error", fontsize=8)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"Tracking residual of {Path(section['file']).name}, worst windows shaded; {section['conclusion']}")
    return finish_figure(path, fig)


def _figures(out: Path, samples: DiagnosisSamples, context: et.EffectContext, selector: EffectSelector) -> list[Path]:
    plt = pyplot()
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
    paths.append(finish_figure(out / "residuals.png", fig))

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
    paths.append(finish_figure(out / "rms_before_after.png", fig))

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
    paths.append(finish_figure(out / "whiteness.png", fig))
    return paths
