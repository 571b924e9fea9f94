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

Public API: ``run_diagnose``, ``DiagnoseResult``, ``prepare_samples``, ``DiagnosisSamples``,
``model_torque``, ``load_appended_effects``, ``append_effects``, ``list_candidates``, ``DEFAULT_MAX_EFFECTS``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json, save_table
from rx90.errors import Rx90Error
from rx90.model.effects import terms as et
from rx90.model.diagnosis.selector import REGIMES, EffectSelector
from rx90.model.arm.robot import Robot
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import FILTER_CUTOFF_HZ, filtered_derivatives, fourier_derivatives, load_measurement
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
    parts = {k: [] for k in ("t", "q", "q_measured", "qd", "qdd", "qdd_wide", "tau", "segment", "temperature")}
    sources, rates = [], []
    segment = 0
    have_temperature = True
    for path in paths:
        m = load_measurement(path, robot)
        rates.append(m.sample_rate_hz)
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
            if temperature is None:
                have_temperature = False
            else:
                parts["temperature"].append(temperature[idx])
            sources.append({"file": str(path), "segment": segment, "samples": int(idx.size), "derivatives": how,
                            "periodic": method == "fourier",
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
                            sample_rate_hz=float(rates[0]), sources=sources, presliding=presliding)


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
                            presliding=samples.presliding,
                            periodic={source["segment"]: source["periodic"] for source in samples.sources},
                            q_measured=samples.q_measured, qdd_wide=samples.qdd_wide, temperature=samples.temperature,
                            sample_rate_hz=samples.sample_rate_hz)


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
# tracking-error residuals of seam measurements (closed loop against the measured path)

QR = [f"qr{j}" for j in range(1, 7)]
#: Candidate kinds pushed through the closed loop for the tracking residual by default: the
#: per-sample terms with few columns (one closed-loop run per column). Ripple (6 columns x 12
#: orders x 6 motors), pre-sliding and elasticity grids are left to the torque residual.
TRACKING_KINDS = ("coulomb", "asymmetric_friction", "viscous_drift", "load_friction", "payload", "motor_constant")
#: Probe size of a sensitivity run: the column scaled to this share of T_max on its strongest joint.
PROBE_FRACTION = 0.01
#: A column's response counts on a joint when its rms there reaches this share of its largest.
RESPONSE_SHARE = 0.05


def is_seam_measurement(m) -> bool:
    """A seam run with its joint references (``rx90 measure seam`` or a robot's seam log)."""
    return m.meta.get("experiment") == "seam" and m.has(QR)


@dataclass
class TrackingResidual:
    """Measured minus simulated joint angles along one seam measurement (its samples, 250 Hz)."""

    file: Path
    t: np.ndarray
    residual: np.ndarray  # (N, 6) [rad] q_measured - q_simulated
    q_simulated: np.ndarray  # (N, 6) [rad]
    path_error_difference: np.ndarray | None  # (N, 3) [m] measured - simulated focal point, seam frame
    reference: tuple[np.ndarray, np.ndarray, np.ndarray]  # t_ref, q_ref, qd_ref
    seam: str | None = None


def _seam_frames_from_reference(robot: Robot, q_ref: np.ndarray) -> np.ndarray:
    """Seam frames (N, 3, 3) estimated from the reference: x along the reference focal point's travel,
    z along the tool's beam axis made perpendicular (the frame of :func:`rx90.model.seam.cartesian.path_frame`).

    The measurement does not carry the seam frame; at rest the nearest travelling sample's tangent is held.
    """
    from rx90.model.seam.cartesian import path_frame

    T = robot.fk(q_ref)
    position, beam = T[:, :3, 3], T[:, :3, 2]
    velocity = np.gradient(position, axis=0)
    speed = np.linalg.norm(velocity, axis=1)
    moving = np.flatnonzero(speed > 1e-3 * max(float(speed.max()), 1e-300))
    if moving.size == 0:
        return np.tile(np.eye(3), (q_ref.shape[0], 1, 1))
    nearest = moving[np.clip(np.searchsorted(moving, np.arange(q_ref.shape[0])), 0, moving.size - 1)]
    return np.stack([path_frame(velocity[k], beam[i]) for i, k in enumerate(nearest)])


def tracking_residual(robot: Robot, path: Path, effects=()) -> TrackingResidual:
    """Simulate the model's closed loop on a seam measurement's references and subtract it.

    The model ``robot`` with its appended ``effects`` (as ``rx90 simulate`` runs them,
    :func:`rx90.model.seam.run.effects_in_loop`) follows the measured references ``qr1..6``
    (the 250 Hz set-points; velocities from their cubic spline); e = q_measured - q_simulated at
    the logged instants. With ``tcp_x..z`` (fk of the measured angles), the focal-point
    difference fk(q_measured) - fk(q_simulated) in the seam frame estimated from the reference
    (:func:`_seam_frames_from_reference`) = measured minus simulated path error.
    """
    from scipy.interpolate import CubicSpline

    from rx90.model.closed_loop import simulate
    from rx90.model.seam.run import effects_in_loop

    m = load_measurement(path, robot)
    if not is_seam_measurement(m):
        raise Rx90Error("not a seam measurement with references qr1..qr6", file=path, field="qr1")
    q_ref = m.read(QR)
    if not np.all(np.isfinite(q_ref)):
        raise Rx90Error("references qr1..qr6 contain NaN or non-numeric values", file=path, field="qr1")
    t_ref = m.t
    qd_ref = CubicSpline(t_ref, q_ref, axis=0)(t_ref, 1)
    try:
        disturbance = effects_in_loop(robot, effects, t_ref, q_ref, qd_ref)
        result = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, seed=0, extra_torque=disturbance)
    except Rx90Error as exc:
        raise Rx90Error(f"closed-loop simulation on the seam references: {exc.message}", file=path, field=exc.field) from None
    q_sim = _at(result, t_ref)
    difference = None
    if m.has([f"tcp_{a}" for a in "xyz"]):
        frames = _seam_frames_from_reference(robot, q_ref)
        delta = robot.fk(m.q)[:, :3, 3] - robot.fk(q_sim)[:, :3, 3]
        difference = np.einsum("nji,nj->ni", frames, delta)
    return TrackingResidual(file=Path(path), t=t_ref, residual=m.q - q_sim, q_simulated=q_sim,
                            path_error_difference=difference, reference=(t_ref, q_ref, qd_ref), seam=m.meta.get("seam"))


def _at(result, t: np.ndarray) -> np.ndarray:
    """Simulated joint angles at the logged instants (the 4 kHz samples that coincide with them)."""
    return result.at("q", t)


class _TrackingResponse:
    """Mixin: a candidate term whose columns are its closed-loop joint-angle responses [rad per unit magnitude]."""

    def columns(self, context):
        return self._response


_RESPONSE_CLASSES: dict[type, type] = {}


def response_term(term: et.EffectTerm, response: np.ndarray) -> et.EffectTerm:
    """``term`` with ``columns`` replaced by ``response`` (N, 6, k): names, spec, summary and margins unchanged."""
    cls = type(term)
    sub = _RESPONSE_CLASSES.setdefault(cls, type(f"{cls.__name__}Response", (_TrackingResponse, cls), {}))
    out = sub.__new__(sub)
    out.__dict__.update(term.__dict__)
    out._response = np.asarray(response, float)
    return out


@dataclass(frozen=True)
class ResponseProbe:
    """One magnitude pushed through the closed loop for :func:`closed_loop_responses`.

    ``value``: the probe magnitude v (term units); realised either natively, ``change`` (a
    :class:`~rx90.model.closed_loop.FrictionChange` at magnitude v, bound to the friction block),
    or as the disturbance T^(x) = -v ``column`` ((n, 6) [N·m per unit] on the 4 kHz grid of the
    reference, the sign of an appended effect). Exactly one of the two is set.
    """

    value: float
    change: object = None
    column: np.ndarray | None = None

    @property
    def native(self) -> bool:
        return self.change is not None


def response_probes(robot: Robot, term: et.EffectTerm, columns: np.ndarray) -> list[ResponseProbe]:
    """The probes of the magnitudes of ``term`` (its ``columns`` (n, 6, k) along the reference).

    Magnitude i gets v_i = ±``PROBE_FRACTION`` T_max,j / max|c_i,j| (j the column's strongest
    joint relative to T_max: 1 % of T_max there) and is realised natively when the term's
    :meth:`~rx90.model.effects.terms.EffectTerm.native_friction` carries v_i e_i wholly (the sign
    the native form allows: a Coulomb level is probed upwards, a negative T_- downwards), else as
    its torque column.
    """
    coupling = robot.friction.coupling_matrix
    t_max = np.asarray(robot.max_joint_torque, float)
    probes = []
    for i in range(columns.shape[2]):
        c = columns[:, :, i]
        peak = np.abs(c).max(axis=0)
        if not np.any(peak > 0):
            probes.append(ResponseProbe(0.0, column=c))
            continue
        j = int(np.argmax(peak / t_max))
        eps = PROBE_FRACTION * t_max[j] / peak[j]
        probe = ResponseProbe(eps, column=c)
        for value in (eps, -eps):
            values = np.zeros(columns.shape[2])
            values[i] = value
            change, rest = term.native_friction(values, coupling)
            if change is not None and not np.any(rest != 0.0):
                probe = ResponseProbe(value, change=change)
                break
        probes.append(probe)
    return probes


def asperity_probes(robot: Robot, context: et.EffectContext) -> tuple[list[int], list[ResponseProbe]]:
    """The model's own asperity magnitudes T_aBL (the selector's nuisance) as native probes.

    Returns (indices into ``context.friction_names``, probes): model k's T_aBL column is C_kᵀ
    sgn(w_k) ĝ_k(w_k) (thesis 4.26), realised as its Stribeck magnitude (row FR_STRIBECK) raised
    by v = ``PROBE_FRACTION`` T_max,j / max|column| (exact in sliding, with the model's own
    pre-sliding at reversals).
    """
    from rx90.model.closed_loop import FrictionChange

    friction = robot.friction
    n_models = len(friction.model_keys)
    t_max = np.asarray(robot.max_joint_torque, float)
    indices, probes = [], []
    for k, key in enumerate(friction.model_keys):
        model_names = friction.models[key].linear_names
        if "T_aBL" not in model_names:
            continue
        index = _model_parameter_index(friction, k, "T_aBL")
        c = context.friction_columns[:, :, index]
        peak = np.abs(c).max(axis=0)
        if not np.any(peak > 0):
            continue
        j = int(np.argmax(peak / t_max))
        eps = PROBE_FRACTION * t_max[j] / peak[j]
        row = np.zeros(n_models)
        row[k] = eps
        indices.append(index)
        probes.append(ResponseProbe(eps, change=FrictionChange(n_models, stribeck=row)))
    return indices, probes


def _model_parameter_index(friction, model: int, name: str) -> int:
    """Index in ``friction.linear_names`` of friction model ``model``'s magnitude ``name``."""
    start = sum(len(friction.models[key].linear_names) for key in friction.model_keys[:model])
    return start + list(friction.models[friction.model_keys[model]].linear_names).index(name)


def closed_loop_responses(robot: Robot, probes: Sequence[ResponseProbe], reference, effects=(), t_out=None) -> np.ndarray:
    """Joint-angle responses (N_out, 6, k) [rad per unit magnitude] of the closed loop to ``probes``.

    A finite-difference sensitivity to each probe's magnitude v: response = (q(v) - q(0))/v at
    ``t_out``, q(0) one base run of the model with its appended ``effects`` (as
    :func:`rx90.model.seam.run.effects_in_loop` makes them), q(v) the same with the probe
    added — natively (its friction change on top of the base's) or as the disturbance -v c on top
    of the base's table, along ``reference`` (t_ref, q_ref, qd_ref). The runs have no
    quantisation (rounding is not continuous in the state). A native probe acts on the simulated
    motion (break-away and sticking of the lagging joint), a disturbance along the reference.
    """
    from rx90.model.closed_loop import TimeSeriesTorque, simulate
    from rx90.model.seam.run import effects_in_loop

    t_ref, q_ref, qd_ref = reference
    t_out = t_ref if t_out is None else t_out
    base = effects_in_loop(robot, effects, t_ref, q_ref, qd_ref)
    base_values = base.values if isinstance(base, TimeSeriesTorque) else None
    base_change = base.friction if isinstance(base, TimeSeriesTorque) else base
    dt = robot_velocity_period(robot)

    def hook(change, values):
        if values is None:
            return change
        return TimeSeriesTorque(float(t_ref[0]), dt, values, friction=change)

    kwargs = {"robot": robot, "q_ref": q_ref, "t_ref": t_ref, "qd_ref": qd_ref, "quantisation": False}
    q0 = _at(simulate(**kwargs, extra_torque=base), t_out)
    out = np.zeros((t_out.shape[0], N, len(probes)))
    for i, probe in enumerate(probes):
        if probe.value == 0.0:
            continue
        if probe.native:
            extra = hook(probe.change if base_change is None else base_change + probe.change, base_values)
        else:
            offset = 0.0 if base_values is None else base_values
            extra = hook(base_change, offset - probe.value * probe.column)
        out[:, :, i] = (_at(simulate(**kwargs, extra_torque=extra), t_out) - q0) / probe.value
    return out


def robot_velocity_period(robot: Robot) -> float:
    from rx90.model.controller.cascade import ControllerSettings

    return ControllerSettings.from_config(robot.config).velocity_period


def _localise(response: np.ndarray) -> np.ndarray:
    """Zero the joints a response hardly reaches (below ``RESPONSE_SHARE`` of its largest rms)."""
    out = response.copy()
    rms = np.sqrt(np.mean(response**2, axis=0))  # (6, k)
    for i in range(response.shape[2]):
        out[:, rms[:, i] < RESPONSE_SHARE * max(float(rms[:, i].max()), 1e-300), i] = 0.0
    return out


def diagnose_tracking(robot: Robot, path: Path, effects=(), *, kinds: Sequence[str] | None = None, alpha: float = 0.01,
                      max_effects: int = DEFAULT_MAX_EFFECTS, name: bool = True, progress=None,
                      presliding: str = "switching") -> tuple[dict, dict]:
    """The tracking section of one seam measurement: locate (and name) what the model's closed loop misses.

    Locates: the residual e = q_measured - q_simulated (:func:`tracking_residual`) per joint,
    per regime and in its worst windows (the torque diagnosis's machinery,
    :func:`~rx90.model.diagnosis.selector.worst_windows`, along the measured motion); the focal-point
    difference in the seam frame [mm] with its worst windows. Names (``name``): every magnitude
    of every candidate (kinds ``kinds``, default :data:`TRACKING_KINDS`) gets its closed-loop
    response, the finite-difference sensitivity of the simulated joint angles to it
    (:func:`closed_loop_responses`, one run per magnitude plus one shared base run): natively
    in the friction block where the term has a native form (Coulomb, direction-dependent level,
    viscous offset: :func:`response_probes`, the mapping of :mod:`rx90.model.effects.terms`), so
    that break-away and sticking happen on the simulated motion as in the real joint; else as its
    torque column along the reference. The same :class:`EffectSelector` fits magnitudes to e with
    these responses as columns (the model's asperity levels T_aBL re-fitted through their native
    responses as well, :func:`asperity_probes`). Returns (JSON section, arrays for the figure).
    """
    from rx90.model.diagnosis.selector import regime_masks, regime_rms, worst_windows, noise_floor
    from rx90.model.ltv.perturbation import NominalTrajectory

    if progress:
        progress(f"tracking: closed loop on the references of {Path(path).name}")
    tr = tracking_residual(robot, path, effects)
    samples = prepare_samples(robot, [path], presliding=presliding)
    if len(samples) != tr.t.size or not np.allclose(samples.t, tr.t):
        raise Rx90Error("a seam measurement must be one contiguous run (one repeat)", file=path, field="repeat")
    context = context_of(robot, samples)
    residual = tr.residual
    # the floor: first-difference noise, at least the resolver's quantisation (a joint at rest reads one count)
    quantum = 2.0 * math.pi / (robot.config.sensors.resolver_counts_per_rev * np.abs(np.diag(robot.gear_matrix)))
    noise = np.maximum(noise_floor(residual, context.segment), quantum / math.sqrt(12.0))
    masks = regime_masks(context)
    section: dict = {
        "file": str(path), "seam": tr.seam, "samples": int(tr.t.size), "unit": "rad",
        "what": "q_measured - q_simulated: the model's closed loop (with its appended effects) on the measured references",
        "rms_rad": _rms(residual), "max_abs_rad": [float(v) for v in np.abs(residual).max(axis=0)],
        "noise_floor_rad": [float(v) for v in noise],
        "regimes": {k: {"rms_rad": v["rms"], "samples": v["samples"]} for k, v in regime_rms(residual, masks).items()},
        "worst_windows": [w | {"file": str(path)} for w in worst_windows(residual, context, noise, window_s=0.15, masks=masks)],
    }
    arrays = {"t": tr.t, "residual": residual, "path_error_difference": tr.path_error_difference, "windows": section["worst_windows"]}
    if tr.path_error_difference is not None:
        d = tr.path_error_difference
        section["path_error_difference"] = {
            "what": "measured minus simulated focal point in the seam frame (x travel, y lateral, z beam), "
                    "frame estimated from the reference",
            "max_abs_mm": (np.abs(d).max(axis=0) * 1e3).tolist(), "rms_mm": (np.sqrt(np.mean(d**2, axis=0)) * 1e3).tolist(),
            "worst_windows": _path_windows(d, tr.t, context.sample_rate_hz)}
    if not name:
        section["named"] = None
        section["conclusion"] = "located only (naming off)"
        return section, arrays
    kinds = list(TRACKING_KINDS) if kinds is None else [k for k in kinds]
    t_ref, q_ref, qd_ref = tr.reference
    dt = robot_velocity_period(robot)
    n_fine = int(round((t_ref[-1] - t_ref[0]) / dt)) + 1
    t_fine = t_ref[0] + dt * np.arange(n_fine)
    q, qd, qdd = NominalTrajectory(t_ref, q_ref, qd_ref).motion(t_fine, derivatives=2)
    fine = et.model_context(robot, t=t_fine, q=q, qd=qd, qdd=qdd, presliding=presliding)
    # along the reference (no temperature state): a viscous drift is a drift in time
    terms = et.candidate_terms(fine, kinds=kinds, presliding_lengths=(1e-3,), elasticity_frequencies=(), ripple_orders=(3,))
    existing = [t.spec() for t, _ in effects]
    terms = [t for t in terms if t.spec() not in existing]
    term_probes = [response_probes(robot, t, t.columns(fine)) for t in terms]
    asperity, nuisance_probes = asperity_probes(robot, fine)
    probes = [p for group in term_probes for p in group] + nuisance_probes
    n_native = sum(p.native for p in probes)
    if progress:
        progress(f"tracking: {len(probes)} closed-loop sensitivity runs ({len(terms)} candidates, {n_native} native)")
    responses = closed_loop_responses(robot, probes, tr.reference, effects, t_out=tr.t)
    parts = np.split(responses, np.cumsum([len(g) for g in term_probes]), axis=2)
    tracking_terms = [response_term(t, _localise(r)) for t, r in zip(terms, parts[:-1])]
    tracking_context = dataclasses.replace(context, friction_columns=_localise(parts[-1]),
                                           friction_names=tuple(context.friction_names[i] for i in asperity))
    selector = EffectSelector(alpha=alpha, max_effects=max_effects).fit(residual, tracking_context, tracking_terms)
    effects_found = selector.effects_summary()
    for e in effects_found:
        for w in e["evidence"]["windows"]:
            w["file"] = str(path)
    section.update({
        "named": effects_found,
        "conclusion": ("named: " + ", ".join(f"{e['name']} (joints {e['joints']})" for e in effects_found)) if effects_found
        else "no significant missing effect found in the tracking residual",
        "candidates": [t.label for t in terms], "sensitivity_runs": len(probes) + 1, "native_runs": n_native,
        "rms_after_rad": _rms(selector.residual_after_),
        "unexplained": selector.unexplained_,
        "passes": [{k: v for k, v in p.items() if k != "ranking"} | {"ranking": p["ranking"][:5]} for p in selector.passes_],
    })
    arrays["after"] = selector.residual_after_
    arrays["named"] = sum((e.torque for e in selector.effects_), np.zeros_like(residual))
    return section, arrays


def _path_windows(d: np.ndarray, t: np.ndarray, rate_hz: float, window_s: float = 0.15, n: int = 5) -> list[dict]:
    """Worst windows of the lateral (y) and vertical (z) focal-point difference [mm], non-overlapping per axis."""
    from rx90.model.diagnosis.selector import window_rms

    length = max(4, int(round(window_s * rate_hz)))
    starts, rms = window_rms(d[:, 1:3], np.zeros(t.size, int), length, max(1, length // 2))
    rows = []
    for k, axis in enumerate("yz"):
        chosen = []
        for w in np.argsort(-rms[:, k]):
            a = int(starts[w])
            if any(abs(a - c) < length for c in chosen):
                continue
            chosen.append(a)
            b = min(a + length, t.size)
            rows.append({"axis": axis, "t_start": float(t[a]), "t_end": float(t[b - 1]), "rms_mm": float(rms[w, k] * 1e3),
                         "max_abs_mm": float(np.abs(d[a:b, k + 1]).max() * 1e3)})
            if len(chosen) >= n:
                break
    return sorted(rows, key=lambda r: -r["rms_mm"])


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
    command: str = COMMAND,
    progress: Callable[[str], None] | None = None,
) -> DiagnoseResult:
    """Diagnose the model ``params`` (params/1; None: the config's priors) on measurements ``data``.

    Returns the summary (``effects`` empty when no significant missing effect is found) and writes
    ``diagnosis.json``, ``params_augmented.parquet`` and figures to ``out`` (module docstring).
    ``tracking``: seam measurements among ``data`` also get the tracking-error section
    (:func:`diagnose_tracking`; ``tracking_names`` fits the candidates' closed-loop responses).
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
                 "alpha": alpha, "kinds": list(kinds) if kinds else None, "tracking": tracking, "tracking_names": tracking_names,
                 "windows": [list(w) for w in windows or []]}
    if not force and diagnosis_path.exists() and params_out.exists() and is_up_to_date(diagnosis_path, inputs, [robot_path], arguments):
        summary = load_json(diagnosis_path)
        return DiagnoseResult(diagnosis_path, params_out, [Path(p) for p in summary.get("figures", [])], summary, skipped=True)

    robot = robot_from_params(robot_path, params)
    existing = load_appended_effects(params, robot) if params is not None else []
    if progress:
        progress("reading measurements")
    mode = model_presliding(robot, params)
    samples = prepare_samples(robot, data, bandwidth_hz, presliding=mode, windows=windows)
    if progress:
        progress(f"model torques along {len(samples)} samples ({mode} friction at reversals)")
    context = context_of(robot, samples)
    predicted = model_torque(robot, context, existing)
    residual = samples.tau - predicted
    terms = et.candidate_terms(context, kinds=kinds)
    existing_specs = [t.spec() for t, _ in existing]
    terms = [t for t in terms if t.spec() not in existing_specs]
    if progress:
        progress(f"fitting {len(terms)} candidates")
    selector = EffectSelector(alpha=alpha, max_effects=max_effects).fit(residual, context, terms, progress=progress,
                                                                        sensor_noise=torque_sensor_noise(robot))
    summary = _summary(selector, samples, residual, robot)
    summary["model"] = {"params": str(params) if params else None, "appended_before": [t.label for t, _ in existing]}
    tracked = []
    if tracking:
        for path in data:
            if is_seam_measurement(load_measurement(path, robot)):
                tracked.append(diagnose_tracking(robot, path, existing, kinds=kinds, alpha=alpha, max_effects=max_effects,
                                                 name=tracking_names, progress=progress, presliding=mode))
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
