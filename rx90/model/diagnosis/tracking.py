"""Tracking-error diagnosis of seam measurements: the model's closed loop against the measured path.

The physics of ``rx90 diagnose``'s tracking section (the stage :mod:`rx90.pipeline.diagnose`
reads the seam log, builds the appended effects' closed-loop disturbance and the effect context,
calls :func:`tracking_residual_of` and :func:`diagnose_tracking_residual`, and writes what they return):

* the residual e = q_measured - q_simulated of the model's closed loop (thesis ch. 3, the
  cascade of :mod:`rx90.model.closed_loop`) following the measured references, with the
  focal-point difference in the seam frame [mm];
* its location per joint, regime and worst window (:mod:`rx90.model.diagnosis.selector`);
* the candidates' closed-loop responses (finite-difference sensitivities of the simulated angles,
  native friction changes where a term has one) and the same selector fitting them to e.

No I/O: every input is an array, a robot or an effect term.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from rx90.model.arm.robot import Robot
from rx90.model.diagnosis.selector import EffectSelector, noise_floor, regime_masks, regime_rms, window_rms, worst_windows
from rx90.model.effects import terms as et

N = 6

#: Candidate kinds pushed through the closed loop for the tracking residual by default: the
#: per-sample terms with few columns (one closed-loop run per column). Ripple (6 columns x 12
#: orders x 6 motors), pre-sliding and elasticity grids are left to the torque residual.
TRACKING_KINDS = ("coulomb", "asymmetric_friction", "viscous_drift", "load_friction", "payload", "motor_constant")
#: Probe size of a sensitivity run: the column scaled to this share of T_max on its strongest joint.
PROBE_FRACTION = 0.01
#: A column's response counts on a joint when its rms there reaches this share of its largest.
RESPONSE_SHARE = 0.05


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
    disturbance: object = None  # the appended effects in the closed loop (FrictionChange | TimeSeriesTorque | None)


def tracking_residual_of(robot: Robot, t_ref: np.ndarray, q_ref: np.ndarray, q_measured: np.ndarray, *,
                         disturbance=None, frames: np.ndarray | None = None, file: Path | str = "",
                         seam: str | None = None) -> TrackingResidual:
    """Simulate the model's closed loop on a seam's references and subtract it from the measured angles.

    The model ``robot`` with its appended effects in the loop (``disturbance``, as
    :func:`rx90.model.seam.run.effects_in_loop` makes them for ``rx90 simulate``) follows the
    references ``q_ref`` [rad] at ``t_ref`` [s] (the 250 Hz set-points; velocities from their cubic
    spline); e = q_measured - q_simulated at the logged instants. With ``frames`` (N, 3, 3) (the
    seam frames estimated from the reference, :func:`rx90.model.seam.cartesian.reference_path_frames`),
    the focal-point difference fk(q_measured) - fk(q_simulated) in the seam frame = measured minus
    simulated path error [m].
    """
    from scipy.interpolate import CubicSpline

    from rx90.model.closed_loop import simulate

    qd_ref = CubicSpline(t_ref, q_ref, axis=0)(t_ref, 1)
    result = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, seed=0, extra_torque=disturbance)
    q_sim = _at(result, t_ref)
    difference = None
    if frames is not None:
        delta = robot.fk(q_measured)[:, :3, 3] - robot.fk(q_sim)[:, :3, 3]
        difference = np.einsum("nji,nj->ni", frames, delta)
    return TrackingResidual(file=Path(file), t=t_ref, residual=q_measured - q_sim, q_simulated=q_sim,
                            path_error_difference=difference, reference=(t_ref, q_ref, qd_ref), seam=seam,
                            disturbance=disturbance)


def paired_tracking_residual(tr: TrackingResidual, reference: TrackingResidual) -> TrackingResidual:
    """The run's tracking residual minus a reference run's on the same references (a paired diagnosis).

    ``reference``: the same seam welded by the same arm before the change (its baseline run), its
    residual from the same model. Both runs follow the same set-points, so the model's closed loop
    is the same simulation and e_run - e_reference = q_measured,run - q_measured,reference: the model's
    own error along the seam (its friction law, its cabinet, the spring and gravity it does not know)
    cancels, what changed and the two runs' noise stay. Raises :class:`Rx90Error` naming the
    reference's file when the runs do not pair (other sample times or references).
    """
    from rx90.errors import Rx90Error

    t_ref, q_ref, _ = tr.reference
    t_b, q_b, _ = reference.reference
    if t_ref.shape != t_b.shape or not np.allclose(t_ref, t_b, rtol=0.0, atol=1e-6) or not np.allclose(q_ref, q_b, rtol=0.0, atol=1e-9):
        raise Rx90Error(f"the baseline's seam does not pair with the data's ({t_b.size} against {t_ref.size} samples, or "
                        "other references): expected the same seam welded again", file=reference.file, field="--baseline")
    difference = None
    if tr.path_error_difference is not None and reference.path_error_difference is not None:
        difference = tr.path_error_difference - reference.path_error_difference
    return dataclasses.replace(tr, residual=tr.residual - reference.residual, path_error_difference=difference)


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


def closed_loop_responses(robot: Robot, probes: Sequence[ResponseProbe], reference, base=None, t_out=None) -> np.ndarray:
    """Joint-angle responses (N_out, 6, k) [rad per unit magnitude] of the closed loop to ``probes``.

    A finite-difference sensitivity to each probe's magnitude v: response = (q(v) - q(0))/v at
    ``t_out``, q(0) one base run of the model with its appended effects in the loop, ``base``
    (as :func:`rx90.model.seam.run.effects_in_loop` makes them; None: none), q(v) the same with the probe
    added — natively (its friction change on top of the base's) or as the disturbance -v c on top
    of the base's table, along ``reference`` (t_ref, q_ref, qd_ref). The runs have no
    quantisation (rounding is not continuous in the state). A native probe acts on the simulated
    motion (break-away and sticking of the lagging joint), a disturbance along the reference.
    """
    from rx90.model.closed_loop import TimeSeriesTorque, simulate

    t_ref, q_ref, qd_ref = reference
    t_out = t_ref if t_out is None else t_out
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


def localise(response: np.ndarray) -> np.ndarray:
    """Zero the joints a response hardly reaches (below ``RESPONSE_SHARE`` of its largest rms)."""
    out = response.copy()
    rms = np.sqrt(np.mean(response**2, axis=0))  # (6, k)
    for i in range(response.shape[2]):
        out[:, rms[:, i] < RESPONSE_SHARE * max(float(rms[:, i].max()), 1e-300), i] = 0.0
    return out


def diagnose_tracking_residual(robot: Robot, tr: TrackingResidual, context: et.EffectContext, existing_specs=(), *,
                               kinds: Sequence[str] | None = None, alpha: float = 0.01, max_effects: int = 3,
                               name: bool = True, progress=None, presliding: str = "switching") -> tuple[dict, dict]:
    """The tracking section of one seam measurement: locate (and name) what the model's closed loop misses.

    ``tr``: the residual (:func:`tracking_residual_of`, with the base run's appended effects in
    the loop); ``context``: the model's effect context along the measured motion (same samples);
    ``existing_specs``: specs of the effects already appended (not candidates again).

    Locates: the residual e = q_measured - q_simulated per joint,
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
    from rx90.model.ltv.perturbation import NominalTrajectory

    path = tr.file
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
            "worst_windows": path_windows(d, tr.t, context.sample_rate_hz)}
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
    existing = list(existing_specs)
    terms = [t for t in terms if t.spec() not in existing]
    term_probes = [response_probes(robot, t, t.columns(fine)) for t in terms]
    asperity, nuisance_probes = asperity_probes(robot, fine)
    probes = [p for group in term_probes for p in group] + nuisance_probes
    n_native = sum(p.native for p in probes)
    if progress:
        progress(f"tracking: {len(probes)} closed-loop sensitivity runs ({len(terms)} candidates, {n_native} native)")
    responses = closed_loop_responses(robot, probes, tr.reference, tr.disturbance, t_out=tr.t)
    parts = np.split(responses, np.cumsum([len(g) for g in term_probes]), axis=2)
    tracking_terms = [response_term(t, localise(r)) for t, r in zip(terms, parts[:-1])]
    tracking_context = dataclasses.replace(context, friction_columns=localise(parts[-1]),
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


def path_windows(d: np.ndarray, t: np.ndarray, rate_hz: float, window_s: float = 0.15, n: int = 5) -> list[dict]:
    """Worst windows of the lateral (y) and vertical (z) focal-point difference [mm], non-overlapping per axis."""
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



def _rms(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(np.asarray(x) ** 2, axis=0))]
