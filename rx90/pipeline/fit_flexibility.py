"""Stage ``rx90 fit-flexibility``: an impact test (measurement/1, experiment ``tap``) -> flexibility/1.

Beyond the thesis, whose model is rigid (it names the ~10 Hz lowest natural frequency, 5.4.1, and
flexible joints as the cause of its 300-500 mm/s deviations, C.1, 6). The method is in
:mod:`rx90.model.flexibility.tap`: every uncoupled joint (1-4) is a candidate unless ``--joints`` names
some; a modal fit of the FRFs (the rigid closed loop's compliance plus locked-rotor transmissions,
a damping ratio per candidate) gives the start, the output error through the model's closed loop
the stiffness and a damping ratio per elastic joint (0.5-20 %, a prior at 3 %), with the identified model's inertia
(``--params``); the joints whose fitted mode lies in the band are the elastic ones.

Writes ``flexibility.json`` (flexibility/1: ``joints`` 1-based, ``stiffness_Nm_per_rad`` and
``damping_Nm_s_per_rad`` as 6-vectors, 0 on rigid joints, ``candidates``, ``candidate_mode_hz``,
``fitted_stiffness_Nm_per_rad`` (every observed candidate's, in band or not), ``unobserved_joints``,
``damping_ratio``, standard deviations,
measured and fitted FRF peaks per tap, fit residuals, the lowest locked-rotor frequency at the
candle pose) and two figures: accelerance FRFs measured against the fitted model
(``flexibility_frf.png``) and the low-passed accelerometer signals after each blow
(``flexibility_taps.png``). ``rx90 simulate --flexibility flexibility.json`` uses it.

``--static PATH`` (a static load test, measurement/1 experiment ``static_load``, by
``rx90 measure static-load``): every transmission's stiffness by :mod:`rx90.model.flexibility.static_load`
(tracker displacements loaded minus unloaded, less what the resolvers explain, against the
compliances through the identified model's Jacobian and gravity stiffness). flexibility/1 gains a
``static`` section (per joint stiffness, std, lower bound where rigid at the test's resolution,
compliances, residuals, static over tap ratios) and ``flexibility_static.png`` (measured vs fitted
displacements per load, stiffness bars static vs tap). Joints 1-4 keep the tap fit's values (the
static ones are the cross-check) but where the tap left one rigid (its mode above the band) and the
static test finds it compliant (``static.filled_joints``); joints 5 and 6, outside the tap's band, take the static test's
stiffness and a damping-ratio prior (:data:`rx90.model.flexibility.tap.DAMPING_PRIOR`, 3 %, not a
measurement) in ``stiffness_Nm_per_rad``/``damping_Nm_s_per_rad``: the closed loop makes the coupled
wrist elastic as a pair (:func:`rx90.model.flexibility.static_load.combine_with_static`, checked by the model's
``check_elasticity``; a set it refuses, e.g. only one of 5 and 6 significant, leaves
``static.wrist_in_model`` false with the reason, and ``static.with_wrist_*`` hold the vectors).

Link-side encoders (``--link-encoders``, the default for a log that is not an impact test and has
``q_link<j>`` columns, e.g. the KR 300's secondary encoders on axes 1-3): each such transmission's
stiffness from its deflection q − q_link against the transmitted torque (drive torque less the rotor's
inertia torque; the link-side inverse dynamics as the check), with the encoders' time lag, a lost
motion and an offset (:mod:`rx90.model.flexibility.encoders`); ``--predict`` another log with the
fitted coefficients, ``--published`` values to compare. flexibility/1 gains ``link_encoders``;
``stiffness_Nm_per_rad`` holds the significant k and 0 (no estimate, rigid) elsewhere, damping 0
(not measured); figure ``flexibility_encoders.png``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from rx90.artefacts import Provenance, is_up_to_date, load_json, save_json
from rx90.errors import Rx90Error
from rx90.model.flexibility.tap import CANDIDATE_JOINTS, DAMPING_PRIOR, MAX_MODE_HZ, TapRecord, accelerance_frf, fit_flexibility
from rx90.model.flexibility.static_load import (SIGNIFICANCE, STATIC_JOINTS, StaticLoad, combine_with_static, fit_static_stiffness,
                                  tool_displacement)
from rx90.pipeline.figures import finish_figure, pyplot
from rx90.pipeline.measurements import load_measurement, load_taps
from rx90.pipeline.models import load_flexibility, robot_from_params  # noqa: F401  (API)
from rx90.schemas import FLEXIBILITY

WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
REFLECTORS = tuple(f"r{i}_{axis}" for i in (1, 2, 3) for axis in "xyz")


@dataclass
class FitFlexibilityResult:
    path: Path
    figures: list[Path]
    summary: dict
    skipped: bool = False


def load_static_loads(path: Path, robot) -> list[StaticLoad]:
    """The loaded-minus-unloaded differences of a static load test (measurement/1, experiment
    ``static_load``; clear errors for anything else): per loaded row and its ``reference_row``, the
    resolver change, the load cell's change (world axes at the focal point) and the head's 6-D
    displacement from the tracker's three reflectors (:func:`rx90.model.flexibility.static_load.tool_displacement`,
    referred to the model's focal point at the unloaded resolver angles)."""
    path = Path(path)
    m = load_measurement(path, robot)
    if m.provenance.extra.get("experiment") != "static_load":
        raise Rx90Error(f"not a static load test (experiment {m.provenance.extra.get('experiment')!r}); "
                        "measure one with rx90 measure static-load", file=path, field="experiment")
    needed = (*WRENCH, *REFLECTORS, "reference_row")
    missing = [c for c in needed if c not in m.columns]
    if missing:
        raise Rx90Error(f"a static load test needs the columns fx..mz, r1_x..r3_z and reference_row; missing {missing}",
                        file=path, field=missing[0])
    values = m.read(needed)
    for k, column in enumerate(needed):
        bad = np.flatnonzero(~np.isfinite(values[:, k]))
        if bad.size:
            raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0])}", file=path, field=column)
    wrench, reflectors, reference = values[:, :6], values[:, 6:15].reshape(-1, 3, 3), values[:, 15].astype(int)
    loaded = np.flatnonzero(reference >= 0)
    if loaded.size == 0:
        raise Rx90Error("no loaded row names an unloaded reference (reference_row >= 0)", file=path, field="reference_row")
    axes = m.provenance.extra.get("axes") or []
    described = all(c in m.columns for c in ("pose", "axis", "sign"))
    state = m.read(["pose", "axis", "sign"]).astype(int) if described else None
    loads = []
    for row in loaded:
        ref = int(reference[row])
        if ref >= m.t.size or reference[ref] >= 0:
            raise Rx90Error(f"row {int(row)}: reference_row {ref} is not an unloaded row of the table", file=path,
                            field="reference_row")
        focal_point = robot.fk(m.q[ref])[:3, 3]
        dx, information = tool_displacement(reflectors[ref], reflectors[row], focal_point)
        label = f"row {int(row)}"
        if state is not None:
            pose, axis, sign = state[row]
            name = axes[axis] if 0 <= axis < len(axes) else f"axis {axis}"
            label = f"pose {pose} {'+' if sign > 0 else '-'}{name}"
        loads.append(StaticLoad(q=m.q[ref], dtheta=m.q[row] - m.q[ref], wrench=wrench[row] - wrench[ref],
                                displacement=dx, information=information, label=label))
    return loads


def run_fit_flexibility(
    *,
    data: Path,
    robot_path: Path,
    out: Path,
    params: Path | None = None,
    joints: Sequence[int] | None = None,
    static: Path | None = None,
    force: bool = False,
    command: str = "rx90 fit-flexibility",
    progress: Callable[[str], None] | None = None,
    link_encoders: bool | None = None,
    predict: Path | None = None,
    published: Sequence[float] | None = None,
) -> FitFlexibilityResult:
    """Fit the elastic joints' stiffness on an impact test (and, with ``static``, every transmission's
    on a static load test) and write flexibility/1 and figures.

    ``link_encoders`` True (or None and ``data`` not an impact test with ``q_link`` columns, no
    ``static``): the link-side encoder mode, :func:`run_fit_link_encoders` (``predict``, ``published``)."""
    data, robot_path, out = Path(data), Path(robot_path), Path(out)
    if link_encoders is None:
        link_encoders = static is None and has_link_encoders(data)
    if link_encoders:
        if static is not None or joints is not None:
            raise Rx90Error("the link-side encoder mode takes no --static or --joints (the q_link columns name the joints)",
                            file=data, field="q_link1")
        return run_fit_link_encoders(data=data, robot_path=robot_path, out=out, params=params, predict=predict,
                                     published=published, force=force, command=command)
    if predict is not None or published is not None:
        raise Rx90Error("--predict and --published belong to the link-side encoder mode (a log with q_link columns)",
                        file=data, field="q_link1")
    robot = robot_from_params(robot_path, params)
    # candidates: every joint the model can make elastic unless named; the data choose among them
    joints = sorted(int(j) for j in (CANDIDATE_JOINTS if joints is None else joints))
    path = out / "flexibility.json"
    inputs = [data] + ([Path(params)] if params is not None else []) + ([Path(static)] if static is not None else [])
    arguments = {"candidates": joints, **({"static": True} if static is not None else {})}
    if not force and path.exists() and is_up_to_date(path, inputs, [robot_path], arguments):
        doc = load_json(path, FLEXIBILITY.id)
        return FitFlexibilityResult(path, [Path(p) for p in doc.get("figures", [])], doc, skipped=True)
    taps = load_taps(data, robot)
    loads = load_static_loads(Path(static), robot) if static is not None else None  # bad input before the long fit
    # the static test's stiffness (seconds) is the tap fit's second start: the output error from both,
    # the lower kept (fit_flexibility's extra_start: joints 2 and 3 can trade their modes otherwise)
    static_fit = fit_static_stiffness(robot, loads) if loads is not None else None
    extra_start = None
    if static_fit is not None:
        extra_start = np.where(static_fit.significant & np.isfinite(static_fit.stiffness), static_fit.stiffness, 0.0)
    fit = fit_flexibility(robot, taps, joints, extra_start=extra_start, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    figures = [_frf_figure(out / "flexibility_frf.png", robot, taps, fit), _taps_figure(out / "flexibility_taps.png", taps, fit)]
    stiffness, damping, elastic, static_doc = fit.stiffness, fit.damping, fit.joints, None
    zeta, zeta_std, prior_joints = fit.damping_ratio.tolist(), fit.damping_ratio_std.tolist(), []
    if loads is not None:
        combined = combine_with_static(robot, fit.stiffness, fit.damping, static_fit, damping_ratio=DAMPING_PRIOR)
        stiffness, damping, elastic = combined.stiffness, combined.damping, combined.joints
        if combined.wrist_in_model:  # the wrist's damping is the prior's ratio, not a measurement
            prior_joints = [j for j in STATIC_JOINTS if combined.stiffness[j - 1] > 0]
        # joints 1-4 the tap left rigid and the static test found compliant: the prior's ratio too
        prior_joints = sorted(set(prior_joints) | set(combined.filled_joints))
        for j in prior_joints:
            zeta[j - 1], zeta_std[j - 1] = DAMPING_PRIOR, None
        figures.append(_static_figure(out / "flexibility_static.png", static_fit, fit))
        static_doc = _static_summary(static, static_fit, fit, combined)
    summary = {
        "joints": elastic,
        "candidates": fit.candidates,
        # per candidate: its fitted single-joint mode at its most compliant tap pose (null: not excited)
        "candidate_mode_hz": fit.mode_hz,
        "fitted_stiffness_Nm_per_rad": fit.fitted_stiffness.tolist(),
        "unobserved_joints": fit.unobserved,
        "stiffness_Nm_per_rad": stiffness.tolist(),
        "stiffness_std_Nm_per_rad": fit.stiffness_std.tolist(),
        "damping_Nm_s_per_rad": damping.tolist(),
        "damping_ratio": zeta,
        "damping_ratio_std": zeta_std,
        # joints whose damping ratio is the prior DAMPING_PRIOR (the static test's wrist), not fitted
        "damping_ratio_prior_joints": prior_joints,
        "frequency_hz_candle": fit.frequency_hz,
        "start_stiffness_Nm_per_rad": fit.start_stiffness.tolist(),
        # the start whose output-error fit was kept: the modal start, or the static test's stiffness
        "start_used": {"modal": "modal", "extra": "static test"}[fit.start_used],
        # a tap below the noise criterion has no peak: null, not NaN
        "taps": [{"label": tap.label, "response_snr": snr, "measured_peak_hz": m if np.isfinite(m) else None,
                  "model_peak_hz": p if np.isfinite(p) else None}
                 for tap, snr, m, p in zip(taps, fit.response_snr, fit.measured_peaks_hz, fit.model_peaks_hz)],
        "rms_residual_m_s2": fit.rms_residual,
        "rms_start_residual_m_s2": fit.rms_start_residual,
        "rms_signal_m_s2": fit.rms_measured,
        "band_hz": [2.0, MAX_MODE_HZ],
        # no candidate's fitted locked-rotor mode in the band at the struck poses, or the in-band joints'
        # lowest mode above it at the candle: rigid at seam frequencies. Where no
        # joint is in the band the candle frequency is an extrapolation from unresolved stiffness (robot
        # 9017 without soft joints: joint 2 fitted at 47 Hz at the tap pose, x0.31 of its transmission's,
        # 35 Hz at the candle), not a mode the test saw
        "rigid_within_band": bool(not fit.joints or fit.frequency_hz > MAX_MODE_HZ),
        "evaluations": fit.evaluations,
        "model": "identified model " + str(params) if params is not None else "config priors",
        # the closed loop the taps were simulated on: a model's fitted cabinet (rx90 fit-tracking's
        # controller_overrides, make demo's second pass) or the config's (docs/flexibility.md)
        "closed_loop": "fitted cabinet" if robot.controller_overrides else "config cabinet",
        "figures": [str(f) for f in figures],
    }
    if static_doc is not None:
        summary["static"] = static_doc
    save_json(path, summary, Provenance.new(FLEXIBILITY.id, command, arguments, inputs=inputs, configs=[robot_path],
                                            extra={"robot": robot.name}))
    return FitFlexibilityResult(path, figures, summary)


def _quiet(snr: float, peak: float) -> str:
    """A panel title's note for a tap below the noise criterion (no peak)."""
    return "" if np.isfinite(peak) else f": no response above the sensor noise ({snr:.1f}x), the blow excites no joint mode"


def _frf_figure(path: Path, robot, taps: list[TapRecord], fit) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(len(taps), 1, figsize=(9, 2.2 * len(taps) + 0.8), sharex=True, squeeze=False)
    for ax, tap, predicted, snr, peak in zip(axes[:, 0], taps, fit.predicted, fit.response_snr, fit.measured_peaks_hz):
        R = robot.fk(tap.q_pose)[:3, :3]
        f, H = accelerance_frf(tap, R)
        _, Hm = accelerance_frf(TapRecord(tap.t, tap.force, predicted, tap.direction, tap.q_pose), R)
        band = (f > 0.5) & (f < 2.5 * MAX_MODE_HZ)
        ax.semilogy(f[band], np.abs(H[band]), lw=0.9, label="measured")
        ax.semilogy(f[band], np.abs(Hm[band]), lw=0.9, ls="--", label="fitted model")
        ax.axvspan(MAX_MODE_HZ, f[band][-1], color="0.9", zorder=0)
        ax.set_ylabel("|a/F| [1/kg]")
        ax.set_title(tap.label + _quiet(snr, peak), fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("frequency [Hz] (grey: above the fitted band, the rotors' pre-sliding springs)")
    k = ", ".join(f"k{j} = {fit.stiffness[j - 1]:.3g}" for j in fit.joints)
    z = ", ".join(f"{fit.damping_ratio[j - 1]:.3f}" for j in fit.joints)
    fig.suptitle(f"Impact test: accelerance along the struck axis\n{k} N·m/rad, ζ = {z}, "
                 f"lowest locked-rotor mode {fit.frequency_hz:.2f} Hz (candle)", fontsize=10)
    return finish_figure(path, fig)


def _taps_figure(path: Path, taps: list[TapRecord], fit) -> Path:
    from scipy.signal import butter, sosfiltfilt

    plt = pyplot()
    fig, axes = plt.subplots(len(taps), 1, figsize=(9, 2.2 * len(taps) + 0.8), sharex=True, squeeze=False)
    sos = butter(4, MAX_MODE_HZ, fs=taps[0].sample_rate_hz, output="sos")
    for ax, tap, predicted, snr, peak in zip(axes[:, 0], taps, fit.predicted, fit.response_snr, fit.measured_peaks_hz):
        before = tap.before_impact
        for k, axis in enumerate("xyz"):
            measured = sosfiltfilt(sos, tap.acceleration[:, k] - tap.acceleration[before, k].mean())
            model = sosfiltfilt(sos, predicted[:, k] - predicted[before, k].mean())
            line, = ax.plot(tap.t, measured, lw=0.8, label=f"measured {axis}")
            ax.plot(tap.t, model, lw=0.8, ls="--", color=line.get_color(), label=f"model {axis}")
        ax.set_ylabel("acc [m/s²]")
        ax.set_title(tap.label + _quiet(snr, peak), fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Head accelerometer after each blow, low-passed at {MAX_MODE_HZ:g} Hz: measured and fitted model\n"
                 f"(rms residual {fit.rms_residual:.3g} of {fit.rms_measured:.3g} m/s²)", fontsize=10)
    return finish_figure(path, fig)


def _finite_or_none(values) -> list:
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, float)]


def _static_summary(static: Path, static_fit, fit, combined) -> dict:
    """flexibility/1's ``static`` section: the static test's estimates, the tap fit beside them, the wrist switch."""
    tap = np.asarray(fit.stiffness, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where((tap > 0) & static_fit.significant, static_fit.stiffness / tap, np.nan)
    return {
        "data": str(static),
        "method": "static load test: loaded-minus-unloaded tool displacements (tracker) less the resolvers' share, "
                  "compliances by bounded linear least squares (rx90.model.flexibility.static_load)",
        "loads": static_fit.loads,
        # per joint 1..6; null where the compliance is not SIGNIFICANCE std above zero (rigid at this resolution)
        "stiffness_Nm_per_rad": _finite_or_none(static_fit.stiffness),
        "stiffness_std_Nm_per_rad": _finite_or_none(static_fit.stiffness_std),
        "stiffness_lower_bound_Nm_per_rad": _finite_or_none(static_fit.stiffness_lower_bound),
        "compliance_rad_per_Nm": static_fit.compliance.tolist(),
        "compliance_std_rad_per_Nm": static_fit.compliance_std.tolist(),
        "significant": [bool(x) for x in static_fit.significant],
        "significance_std": SIGNIFICANCE,
        "residual_rms_m": static_fit.residual_rms_m,
        "residual_rms_rad": static_fit.residual_rms_rad,
        "noise_scale_m": static_fit.sigma,
        # joints 1-4: the tap fit's values stay in the model (the static ones are the cross-check), but
        # for those the tap left rigid (mode above its band) and the static test finds compliant
        "static_over_tap": _finite_or_none(ratio),
        "joints_from_static": sorted(set(STATIC_JOINTS) | set(combined.filled_joints)),
        "filled_joints": list(combined.filled_joints),
        "filled_reason": combined.filled_reason,
        "damping_note": f"joints {', '.join(map(str, sorted(set(STATIC_JOINTS) | set(combined.filled_joints))))}: "
                        f"a damping-ratio prior of {DAMPING_PRIOR:g} "
                        "(not a measurement: a static test has no dynamics) with the transmission's own inertia",
        "wrist_in_model": combined.wrist_in_model,
        "wrist_reason": combined.reason,
        # what the 6-vectors hold once the model accepts the elastic coupled wrist
        "with_wrist_stiffness_Nm_per_rad": combined.static_stiffness.tolist(),
        "with_wrist_damping_Nm_s_per_rad": combined.static_damping.tolist(),
    }


def _static_figure(path: Path, static_fit, fit) -> Path:
    """Measured against fitted tool displacements per load (positions, rotations) and the stiffness bars."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6), gridspec_kw={"width_ratios": [1, 1, 1.3]})
    for ax, part, scale, unit in ((axes[0], slice(0, 3), 1e6, "µm"), (axes[1], slice(3, 6), 1e6, "µrad")):
        measured = static_fit.measured[:, part] * scale
        predicted = static_fit.predicted[:, part] * scale
        for k, axis in enumerate("xyz"):
            ax.plot(measured[:, k], predicted[:, k], "o", ms=3.5, alpha=0.8, label=axis)
        low, high = float(min(measured.min(), predicted.min())), float(max(measured.max(), predicted.max()))
        ax.plot([low, high], [low, high], color="0.5", lw=0.8)
        ax.set_xlabel(f"measured (tracker less resolvers) [{unit}]")
        ax.set_ylabel(f"fitted [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, title="world axis", title_fontsize=8)
    axes[0].set_title(f"focal point shift per load (rms residual {static_fit.residual_rms_m * 1e6:.1f} µm)", fontsize=9)
    axes[1].set_title(f"head rotation per load (rms residual {static_fit.residual_rms_rad * 1e6:.0f} µrad)", fontsize=9)
    ax = axes[2]
    joints = np.arange(1, 7)
    static_k = np.where(static_fit.significant, static_fit.stiffness, static_fit.stiffness_lower_bound)
    static_err = np.where(static_fit.significant, static_fit.stiffness_std, 0.0)
    ax.bar(joints - 0.2, static_k, 0.4, yerr=static_err, capsize=3, label="static test (±1 std)")
    for j in np.flatnonzero(~static_fit.significant):
        ax.annotate("rigid ≥", (joints[j] - 0.2, static_k[j]), ha="center", va="bottom", fontsize=7)
    tap = np.asarray(fit.stiffness, float)
    shown = tap > 0
    ax.bar(joints[shown] + 0.2, tap[shown], 0.4, yerr=np.asarray(fit.stiffness_std)[shown], capsize=3,
           label="impact test (±1 std)")
    ax.set_yscale("log")
    ax.set_xticks(joints)
    ax.set_xlabel("transmission (joint)")
    ax.set_ylabel("stiffness [N·m/rad]")
    ax.set_title("joint stiffness: static vs impact test (5, 6 outside the tap's band)", fontsize=9)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"Static load test: {static_fit.loads} loads, tool displacement measured vs fitted and the compliances",
                 fontsize=10)
    return finish_figure(path, fig)


# --------------------------------------------------------------------------------------------- link-side encoders
def has_link_encoders(path: Path) -> bool:
    """Whether a measurement/1 file has link-side angles (``q_link<j>`` columns) and is not an impact test."""
    from rx90.artefacts import table_columns
    from rx90.schemas import MEASUREMENT

    columns, provenance = table_columns(Path(path), MEASUREMENT.id)
    return provenance.extra.get("experiment") != "tap" and any(c.startswith("q_link") for c in columns)


@dataclass
class _EncoderLog:
    path: Path
    joints: list[int]  # 1-based joints with a link-side encoder
    t: np.ndarray
    q: np.ndarray  # motor encoders, joint side (N, 6) [rad]
    qd: np.ndarray
    q_link: np.ndarray  # (N, len(joints)) [rad]
    tau_motor_side: np.ndarray  # (N, 6) τ_m − J_m u² q̈_m [N·m]
    tau_link_side: np.ndarray  # (N, 6) RNEA at the link angles + spring + friction [N·m]
    sample_rate_hz: float

    @property
    def delta(self) -> np.ndarray:
        return self.q[:, [j - 1 for j in self.joints]] - self.q_link


def load_encoder_log(path: Path, robot) -> _EncoderLog:
    """A log with link-side encoders: its deflections and both estimates of the transmitted torque
    (:mod:`rx90.model.flexibility.encoders`; derivatives by the zero-phase filter of
    :func:`rx90.pipeline.measurements.filtered_derivatives`)."""
    from rx90.model.flexibility.encoders import transmitted_torque_link_side, transmitted_torque_motor_side
    from rx90.pipeline.measurements import filtered_derivatives  # noqa: E402

    path = Path(path)
    m = load_measurement(path, robot)
    joints = [j for j in range(1, 7) if f"q_link{j}" in m.columns]
    if not joints:
        raise Rx90Error("no link-side angles (columns q_link1..6): a transmission's deflection needs a secondary "
                        "encoder (rx90 import --link-positions)", file=path, field="q_link1")
    listed = m.provenance.extra.get("link_joints")
    if listed is not None:
        joints = [j for j in joints if j in [int(x) for x in listed]]
        if not joints:
            raise Rx90Error(f"the metadata link_joints {listed} name none of the q_link columns", file=path, field="link_joints")
    q_link = m.read([f"q_link{j}" for j in joints])
    bad = np.argwhere(~np.isfinite(q_link))
    if bad.size:
        raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0, 0])}", file=path, field=f"q_link{joints[bad[0, 1]]}")
    fs = m.sample_rate_hz
    _, qd, qdd = filtered_derivatives(m.q, fs)
    _, qd_l, qdd_l = filtered_derivatives(q_link, fs)
    idx = [j - 1 for j in joints]
    Q, QD, QDD = m.q.copy(), qd.copy(), qdd.copy()
    Q[:, idx], QD[:, idx], QDD[:, idx] = q_link, qd_l, qdd_l
    rotor = np.diag(robot.rotor_inertia())
    tau_motor = transmitted_torque_motor_side(m.tau, qdd, rotor)
    tau_link = transmitted_torque_link_side(robot, Q, QD, QDD, robot.friction.torque(qd))
    return _EncoderLog(path, joints, m.t, m.q, qd, q_link, tau_motor, tau_link, fs)


def run_fit_link_encoders(*, data: Path, robot_path: Path, out: Path, params: Path | None = None,
                          predict: Path | None = None, published: Sequence[float] | None = None, force: bool = False,
                          command: str = "rx90 fit-flexibility") -> FitFlexibilityResult:
    """Transmission stiffness from a log with link-side encoders (:mod:`rx90.model.flexibility.encoders`):
    per joint with a secondary encoder k ± std, the encoder lag λ, the lost motion b and the offset,
    fitted on ``data`` with the motor-side transmitted torque (the primary estimate) and, as the check
    of the rigid model, the link-side one; ``predict`` (another log) is predicted with these
    coefficients unchanged. Writes flexibility/1 (``stiffness_Nm_per_rad``: the fitted k where
    significant, 0 = rigid elsewhere, as the tap fit's rigid joints; ``link_encoders``: everything,
    null where a joint has no link-side encoder) and ``flexibility_encoders.png``."""
    from rx90.model.flexibility.encoders import encoder_harmonics, fit_link_encoder_stiffness, predict_deflection

    data, robot_path, out = Path(data), Path(robot_path), Path(out)
    robot = robot_from_params(robot_path, params)
    path = out / "flexibility.json"
    inputs = [data] + ([Path(params)] if params is not None else []) + ([Path(predict)] if predict is not None else [])
    arguments = {"mode": "link_encoders", **({"published": list(map(float, published))} if published else {})}
    if not force and path.exists() and is_up_to_date(path, inputs, [robot_path], arguments):
        doc = load_json(path, FLEXIBILITY.id)
        return FitFlexibilityResult(path, [Path(p) for p in doc.get("figures", [])], doc, skipped=True)
    log = load_encoder_log(data, robot)
    other = load_encoder_log(Path(predict), robot) if predict is not None else None
    if published is not None and len(published) not in (len(log.joints), 6):
        raise Rx90Error(f"--published needs {len(log.joints)} (joints {log.joints}) or 6 values, got {len(published)}",
                        field="published")
    pub = {}
    if published is not None:
        pub = dict(zip(log.joints if len(published) == len(log.joints) else range(1, 7), map(float, published)))
    stiffness, k_std = np.zeros(6), [None] * 6
    rows, fits, checks, predictions = [], [], [], []
    for col, j in enumerate(log.joints):
        delta = log.delta[:, col]
        fit = fit_link_encoder_stiffness(j, delta, log.tau_motor_side[:, j - 1], log.qd[:, j - 1], log.sample_rate_hz)
        check = fit_link_encoder_stiffness(j, delta, log.tau_link_side[:, j - 1], log.qd[:, j - 1], log.sample_rate_hz)
        gap = log.tau_motor_side[:, j - 1] - log.tau_link_side[:, j - 1]
        harm = encoder_harmonics(fit.residual, log.q[:, j - 1], robot.gear_matrix[j - 1, j - 1])
        row = {
            "joint": j,
            "stiffness_Nm_per_rad": fit.stiffness if fit.significant else None,
            "stiffness_std_Nm_per_rad": fit.stiffness_std if fit.significant else None,
            "stiffness_lower_bound_Nm_per_rad": _finite(fit.stiffness_lower_bound),
            "compliance_rad_per_Nm": fit.compliance, "compliance_std_rad_per_Nm": fit.compliance_std,
            "significant": fit.significant,
            "lag_ms": fit.lag_s * 1e3, "lag_std_ms": fit.lag_std_s * 1e3,
            "backlash_b_urad": _finite(fit.backlash_rad * 1e6), "backlash_b_std_urad": _finite(fit.backlash_std_rad * 1e6),
            "offset_mrad": fit.offset_rad * 1e3,
            "rms_deflection_urad": fit.rms_deflection * 1e6, "rms_residual_urad": fit.rms_residual * 1e6,
            "straight_line_stiffness_Nm_per_rad": _finite(fit.stiffness_only),
            "straight_line_rms_residual_urad": fit.rms_residual_stiffness_only * 1e6,
            "encoder_harmonics_urad": {f"{h}_per_motor_rev": a * 1e6 for h, a in harm.items()},
            "link_side_estimate": {"stiffness_Nm_per_rad": _finite(check.stiffness) if check.significant else None,
                                   "stiffness_std_Nm_per_rad": _finite(check.stiffness_std) if check.significant else None,
                                   "lag_ms": check.lag_s * 1e3, "rms_residual_urad": check.rms_residual * 1e6},
            "motor_minus_link_torque_mean_Nm": float(np.mean(gap)), "motor_minus_link_torque_rms_Nm": float(np.sqrt(np.mean(gap**2))),
            "transmitted_torque_rms_Nm": float(np.std(log.tau_motor_side[:, j - 1])),
        }
        if j in pub:
            held = fit_link_encoder_stiffness(j, delta, log.tau_motor_side[:, j - 1], log.qd[:, j - 1], log.sample_rate_hz,
                                              fixed_stiffness=pub[j])
            row["published_Nm_per_rad"] = pub[j]
            row["rms_residual_at_published_urad"] = held.rms_residual * 1e6
            row["published_off_by_std"] = float((1.0 / pub[j] - fit.compliance) / fit.compliance_std)
        if other is not None and j in other.joints:
            c2 = other.joints.index(j)
            pred = predict_deflection(fit, other.delta[:, c2], other.tau_motor_side[:, j - 1], other.qd[:, j - 1])
            refit = fit_link_encoder_stiffness(j, other.delta[:, c2], other.tau_motor_side[:, j - 1], other.qd[:, j - 1],
                                               other.sample_rate_hz)
            row["prediction"] = {"data": str(predict), "rms_residual_urad": pred.rms_residual * 1e6,
                                 "rms_deflection_urad": pred.rms_deflection * 1e6,
                                 "refit_stiffness_Nm_per_rad": refit.stiffness if refit.significant else None,
                                 "refit_stiffness_std_Nm_per_rad": refit.stiffness_std if refit.significant else None,
                                 "refit_lag_ms": refit.lag_s * 1e3, "refit_backlash_b_urad": _finite(refit.backlash_rad * 1e6)}
            predictions.append((j, other.t, other.delta[:, c2], pred))
        if fit.significant:
            stiffness[j - 1], k_std[j - 1] = fit.stiffness, fit.stiffness_std
        rows.append(row)
        fits.append(fit)
        checks.append(check)
    out.mkdir(parents=True, exist_ok=True)
    figures = [_encoder_figure(out / "flexibility_encoders.png", log, fits, predictions)]
    elastic = [j for j in log.joints if stiffness[j - 1] > 0]
    summary = {
        "mode": "link_encoders",
        "data": str(data),
        "joints": elastic,
        "link_joints": log.joints,
        "stiffness_Nm_per_rad": stiffness.tolist(),
        "stiffness_std_Nm_per_rad": k_std,
        # no damping is measured here: the transmissions' damping stays 0 (rigid damping) in the 6-vector
        "damping_Nm_s_per_rad": [0.0] * 6,
        "link_encoders": {
            "method": "δ = q − q_link against τ_t = τ_m − J_m u² q̈_m (motor side, friction assumed after the elastic "
                      "element, i.e. carried by it): δ = τ_t/k + λ q̇ + b tanh(τ_t/τ_s) + δ₀ by least squares, "
                      "Newey-West std (rx90.model.flexibility.encoders); the link-side estimate (RNEA at q_link + "
                      "spring + friction, config priors or --params) is the check",
            "friction_assumption": "all joint friction acts after the elastic element (α = 0); the motor-minus-link "
                                   "torque difference does not depend on α",
            "joints_without_link_encoder": [j for j in range(1, 7) if j not in log.joints],
            "note": "stiffness_Nm_per_rad holds 0 (rigid, no estimate) on joints without a link-side encoder or "
                    "without a significant compliance; their rows are absent or carry the lower bound",
            "per_joint": rows,
        },
        "model": "identified model " + str(params) if params is not None else "config priors",
        "figures": [str(f) for f in figures],
    }
    save_json(path, summary, Provenance.new(FLEXIBILITY.id, command, arguments, inputs=inputs, configs=[robot_path],
                                            extra={"robot": robot.name}))
    return FitFlexibilityResult(path, figures, summary)


def _finite(x):
    return float(x) if np.isfinite(x) else None


def _encoder_figure(path: Path, log: _EncoderLog, fits, predictions) -> Path:
    """Per joint: δ less the fitted lag and offset against τ_t with the fitted line (and lost motion);
    the residual over time; the prediction of the other log."""
    plt = pyplot()
    n = len(fits)
    cols = 3 if predictions else 2
    fig, axes = plt.subplots(n, cols, figsize=(5 * cols, 3.2 * n), squeeze=False)
    for row, fit in enumerate(fits):
        j = fit.joint
        col = log.joints.index(j)
        tau = log.tau_motor_side[:, j - 1]
        elastic = log.delta[:, col] - fit.lag_s * log.qd[:, j - 1] - fit.offset_rad
        ax = axes[row, 0]
        ax.plot(tau, elastic * 1e6, ".", ms=1.5, alpha=0.4, label="δ − λq̇ − δ₀ (measured)")
        grid = np.linspace(tau.min(), tau.max(), 400)
        b = 0.0 if not np.isfinite(fit.backlash_rad) else fit.backlash_rad
        ax.plot(grid, (grid * fit.compliance + b * np.tanh(grid / fit.torque_smoothing)) * 1e6, "r", lw=1.2,
                label=f"fit k = {fit.stiffness:.3g} N·m/rad" + (f", b = {b * 1e6:.0f} µrad" if b else ""))
        ax.set_xlabel(f"joint {j} transmitted torque τ_m − J_m u² q̈ [N·m]")
        ax.set_ylabel("deflection [µrad]")
        ax.set_title(f"joint {j}: lag λ = {fit.lag_s * 1e3:.2f} ms removed", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
        ax = axes[row, 1]
        ax.plot(log.t, (log.delta[:, col] - log.delta[:, col].mean()) * 1e6, lw=0.6, label="δ (about its mean)")
        ax.plot(log.t, fit.residual * 1e6, lw=0.6, label=f"residual (rms {fit.rms_residual * 1e6:.0f} µrad)")
        ax.set_xlabel("t [s] (fitted log)")
        ax.set_ylabel("[µrad]")
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
        if predictions:
            ax = axes[row, 2]
            for jj, t, delta, pred in predictions:
                if jj == j:
                    ax.plot(t, delta * 1e6, lw=0.6, label="measured δ")
                    ax.plot(t, pred.predicted * 1e6, lw=0.6, ls="--", label="predicted with the fitted log's k, λ, b, δ₀")
                    ax.set_title(f"other log: rms error {pred.rms_residual * 1e6:.0f} of {pred.rms_deflection * 1e6:.0f} µrad",
                                 fontsize=9)
            ax.set_xlabel("t [s] (predicted log)")
            ax.legend(fontsize=7)
            ax.grid(True, alpha=0.3)
    fig.suptitle(f"Transmission deflection from link-side encoders ({log.path.name})", fontsize=10)
    return finish_figure(path, fig)
