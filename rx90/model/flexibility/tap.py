"""Joint flexibility from an impact (tap) test: sensor model, FRFs, modal frequencies, the fit.

The thesis's model is rigid. It names the arm's lowest natural frequency, about 10 Hz (5.4.1),
and joint flexibility as the cause of its deviations at 300-500 mm/s (C.1, fig 6.1), and leaves
the extension to future work (6). A motor-side log cannot show it: the stiff velocity loop
holds the rotors, and the link rings behind the transmission (in the virtual robot a 10 Hz
two-mass joint moves the resolvers by 2-3 µrad on a 500 mm/s line, at their resolution). So the
stiffness is measured as a structural engineer would: an impact test.

Experiment (:func:`rx90.virtual.experiments.run_tap` on the virtual robot; the same log from a
real one): the controller holds a pose; an instrumented hammer strikes the welding head along
a world axis; the hammer's load cell gives the force F(t) [N], an accelerometer on the head the
specific force in tool axes (:func:`accelerometer_reading`, referred to the focal point), both at
2 kHz, with the resolvers and currents as in every measurement/1.

Estimation (:func:`fit_flexibility`), output error through the closed loop:

1. Accelerance FRF per tap, H1 = conj(F) A / |F|² along the struck axis
   (:func:`accelerance_frf`), and its highest resonance peak in the band 2-40 Hz
   (:func:`frf_peaks`, :data:`MAX_MODE_HZ`).
2. Candidates: every joint whose mode the band can show (:data:`CANDIDATE_JOINTS`, the uncoupled
   1-4; the coupled wrist's lie above it, the static load test measures them), not the config's prior (``flexibility.joints``): a real arm's soft joints are not
   known beforehand. Start (:func:`locked_rotor_start`): the rigid closed loop's accelerance (the
   servo's compliance) plus a locked-rotor modal model of the identified arm's transmissions
   (:func:`locked_rotor_accelerance`) fitted to the measured FRFs in log magnitude, on a grid of
   each candidate's own mode (4-160 Hz, so it may come out stiff), the best grid points of
   several in-band patterns refined by least squares with a damping ratio per candidate (joints
   2 and 3, rung by the same blows, get a mode each); a candidate no tap excites is left rigid.
3. Bounded trust-region least squares on (log k_j, log zeta_j per observed candidate; zeta_j within
   0.5-20 %, a log-normal prior at 3 % that the data overrule, :data:`DAMPING_PRIOR`): each residual
   evaluation simulates every tap on the model's closed loop (same controller, friction,
   drives; the measured force as input, :func:`simulate_tap`) and compares the predicted
   accelerometer signals with the measured ones over ``window_s`` after the impact, both
   low-passed at the band's top (zero-phase 4th-order Butterworth): the rotors' pre-sliding
   rings and the coupled wrist's transmissions (5, 6: 60-110 Hz on the virtual RX90B, measured by
   the static load test instead, :mod:`rx90.model.flexibility.static_load`) lie above it. The closed loop, not a locked-rotor
   idealisation, so the velocity loop's damping of the rotor and the pose's gravity are in the
   model. Std of the estimates from the Gauss-Newton covariance with the residual's variance.
   With a second start (``extra_start``; ``rx90 fit-flexibility --static`` gives the static load
   test's stiffness) that disagrees with the first fit by more than :data:`START_DISAGREEMENT`,
   the fit runs from it as well and the lower cost is kept: joints 2 and 3 ring in the same blows,
   and from the modal start alone they can trade modes (beyond the thesis, 6).
4. The verdict: a candidate whose fitted mode sqrt(k_j / M_jj) at its most compliant tap pose
   lies in the band is elastic (``joints``); one above it is stiff at every frequency the test
   resolves and stays rigid (its fit is kept as ``fitted_stiffness``). Which stiff transmissions
   matter is a question of the path error, not of the band: the seam's path error is taken
   against the static pose (the sag is taught in), so what counts is the bending by the changing
   inertial load. Joint 4's transmission carries the head; whether the band shows it depends on the
   robot: a 60 Hz one (stretched) rings at about 35 Hz with the wrist bent at the tap pose, in the
   band, and on the RX90B's arc corner at 500 mm/s moves the focal point by about 17 µm (fitted
   with the rest, the model's corner within 4 µm of the truth's, without it 21 µm off); robot
   9017's, 95 Hz stretched, 46 Hz at the tap pose, lies above the band and is left rigid (its
   fitted stiffness, kept apart, within 4 % of the truth's): the truth without it is 8.6 µm off at
   that corner, the fitted joints 1-3 alone 7.6 µm. Joints 1-3 at
   60-110 Hz (a robot without soft joints) bend by 1-2 µm on a line and up to about 25 µm at a
   corner by a quasi-static bound (peak inertial torque over stiffness; the same bound gives
   84 µm for joint 4 where the closed loop shows 17 µm); the wrist's 5 and 6 (60-110 Hz) by up
   to 60-90 µm at corners by that bound: the static load test measures them
   (:mod:`rx90.model.flexibility.static_load`) and the closed loop makes them elastic as a pair
   (:func:`rx90.model.closed_loop.check_elasticity`). Their stiffness (and, as a
   cross-check, every joint's) comes from a static load test instead (:mod:`rx90.model.flexibility.static_load`,
   ``rx90 fit-flexibility --static``), outside any band.

Pure functions and small classes; no I/O (the stage is :mod:`rx90.pipeline.fit_flexibility`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from rx90.errors import Rx90Error
from rx90.model.closed_loop import SumTorque, TimeSeriesTorque, simulate, transmission_substeps
from rx90.model.arm.robot import N_JOINTS, Robot

GRAVITY_WORLD = np.array([0.0, 0.0, -9.81])
MIN_PEAK_HZ = 2.0  # below: the servo's own position-loop dynamics, not a structural mode
#: Upper end of the band searched and fitted [Hz]: the arm's joint modes (thesis 5.4.1: about
#: 10 Hz) sit below it; above it the stuck rotors' pre-sliding springs c0 ring (about 90 Hz on
#: the wrist), a friction effect rather than the transmission's, and the coupled wrist's stiff
#: transmissions (joints 5, 6), which the static load test measures (rx90.model.flexibility.static_load).
MAX_MODE_HZ = 40.0
DEFAULT_WINDOW_S = 1.5
PRE_IMPACT_S = 0.01  # the fit window starts this long before the hammer's peak
STIFFNESS_BOUNDS = (1e3, 1e8)  # N·m/rad
#: A joint whose own mode (its link inertia at its most compliant tap pose on the spring) lies this
#: far above the band is rigid to the 40 Hz low-passed accelerometer: the fit's stiffness stops
#: there, so stiff candidates cost no substep-hungry simulations.
MAX_FITTED_MODE_HZ = 2.5 * MAX_MODE_HZ
#: The transmissions' damping ratios: a gear train's few percent (harmonic drives, cycloids: 2-10 %).
#: The upper bound keeps one heavily damped joint from standing in for two coupled modes.
DAMPING_RATIO_BOUNDS = (5e-3, 0.2)
#: A log-normal prior on each fitted ratio: DAMPING_PRIOR, a factor e either side per standard
#: deviation, weighed against the output error's rms at the start (the model's error, which the
#: sensor noise is far below); it decides where the taps do not pin a ratio down.
DAMPING_PRIOR = 0.03
DAMPING_PRIOR_LOG_STD = 1.0
#: A tap whose in-band response after the blow is below this multiple of the sensor noise before
#: it excites no joint mode (at the candle a blow along y or z loads the links along their length
#: or about an axis no joint turns about): its FRF "peak" would be a noise peak, so none is reported.
MIN_RESPONSE_SNR = 5.0
RESPONSE_S = 1.0  # after the blow, the stretch whose in-band rms is compared with the noise before it


def accelerometer_reading(robot: Robot, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Specific force at the focal point in tool axes [m/s²], (n, 3): R^T (a - g).

    a = J q̈ + J̇ q̇ of the TCP frame (Pinocchio's classical acceleration, world axes) for link
    angles q; an accelerometer on the (rigid) welding head referred to the focal point. At rest
    it reads R^T (0, 0, 9.81).
    """
    q, qd, qdd = (np.atleast_2d(np.asarray(x, float)) for x in (q, qd, qdd))
    out = np.empty((q.shape[0], 3))
    model, data, frame = robot.model, robot.data, robot.tcp_frame
    for k in range(q.shape[0]):
        pin.forwardKinematics(model, data, q[k], qd[k], qdd[k])
        pin.updateFramePlacements(model, data)
        a = pin.getFrameClassicalAcceleration(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
        R = data.oMf[frame].rotation
        out[k] = R.T @ (a - GRAVITY_WORLD)
    return out


def impact_torque(robot: Robot, q_pose: np.ndarray, direction: np.ndarray, t: np.ndarray, force: np.ndarray) -> TimeSeriesTorque:
    """The hammer force F(t) d at the focal point as joint torques J_v(q_pose)^T d F(t) [N·m].

    ``t`` uniform [s], ``force`` (n,) [N]; the pose barely moves during a tap, so the Jacobian is
    taken at the held pose.
    """
    J = robot.jacobian(np.asarray(q_pose, float))[:3]
    values = np.outer(np.asarray(force, float), J.T @ np.asarray(direction, float))
    return TimeSeriesTorque(float(t[0]), float(t[1] - t[0]), values)


@dataclass
class TapRecord:
    """One tap as the fit needs it: times [s], hammer force [N], accelerometer (n, 3) [m/s²].

    ``direction``: the struck world axis (unit vector); ``q_pose``: the held pose (the
    controller's constant reference) [rad]; ``label`` for reports.
    """

    t: np.ndarray
    force: np.ndarray
    acceleration: np.ndarray
    direction: np.ndarray
    q_pose: np.ndarray
    label: str = ""

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / float(self.t[1] - self.t[0])

    @property
    def impact_time(self) -> float:
        return float(self.t[int(np.argmax(self.force))])

    @property
    def before_impact(self) -> np.ndarray:
        """Mask of the samples of the held arm at rest, up to 20 ms before the hammer's peak."""
        return self.t < self.impact_time - 0.02

    def along_struck_axis(self, axes: np.ndarray | None = None) -> np.ndarray:
        """The accelerometer's tool-axis signal rotated to world axes with ``axes`` (3x3, tool axes in
        world, the held pose's; identity if None) and projected on the struck direction [m/s²]."""
        a = self.acceleration if axes is None else self.acceleration @ np.asarray(axes, float).T
        return a @ np.asarray(self.direction, float)


def simulate_tap(robot: Robot, tap: TapRecord, stiffness: np.ndarray, damping: np.ndarray, *,
                 extra_torque=None, seed: int | None = None, noise: bool = False):
    """The closed loop holding ``tap.q_pose`` and struck by ``tap.force``: (result, accelerometer).

    The accelerometer (:func:`accelerometer_reading`) at the tap's sample instants (the engine's
    4 kHz samples averaged over each sample period, centred). Stiff candidate transmissions get
    the integrator substeps they need (:func:`rx90.model.closed_loop.transmission_substeps`). ``extra_torque``: another extra
    torque block acting as well (the virtual robot's hidden effects).
    """
    rate = 250.0
    duration = float(tap.t[-1] - tap.t[0])
    t_ref = np.arange(int(math.ceil(duration * rate)) + 2) / rate
    q_ref = np.broadcast_to(np.asarray(tap.q_pose, float), (t_ref.size, N_JOINTS)).copy()
    hammer = impact_torque(robot, tap.q_pose, tap.direction, tap.t - tap.t[0], tap.force)
    elastic = {} if stiffness is None else {"joint_stiffness": stiffness, "joint_damping": damping,
                                            "substeps": transmission_substeps(robot, stiffness, tap.q_pose)}
    # the hammer alone as it is (the fit's every run): a SumTorque of one part adds a Python sum per 4 kHz step
    extra = hammer if extra_torque is None else SumTorque(hammer, extra_torque)
    result = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=np.zeros_like(q_ref), duration=duration,
                      extra_torque=extra, seed=seed, noise=noise, **elastic)
    acc = accelerometer_reading(robot, result.q, result["qd"], result["qdd"])
    return result, resample_mean(result.t, acc, tap.t - tap.t[0])


def resample_mean(t_fine: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``x`` sampled at ``t_fine`` averaged over one period of ``t`` centred on each instant."""
    h = float(t_fine[1] - t_fine[0])
    ticks = max(int(round(float(t[1] - t[0]) / h)), 1)
    kernel = np.ones(ticks + 1)
    kernel[0] = kernel[-1] = 0.5
    kernel /= ticks
    padded = np.concatenate([np.repeat(x[:1], ticks, 0), x, np.repeat(x[-1:], ticks, 0)])
    smooth = np.column_stack([np.convolve(padded[:, k], kernel, mode="same")[ticks:-ticks] for k in range(x.shape[1])])
    index = np.clip(np.rint(t / h).astype(int), 0, x.shape[0] - 1)
    return smooth[index]


def accelerance_frf(tap: TapRecord, axes: np.ndarray | None = None):
    """H1 accelerance FRF of one tap, acceleration along the struck axis over force: (f [Hz], H).

    The acceleration along the struck axis (:meth:`TapRecord.along_struck_axis`) less its
    pre-impact mean (gravity); no window (the records decay to a few % by their end).
    """
    along = tap.along_struck_axis(axes)
    before = tap.before_impact
    along = along - along[before].mean() if np.any(before) else along - along[0]
    F = np.fft.rfft(tap.force - np.median(tap.force[before]) if np.any(before) else tap.force)
    A = np.fft.rfft(along)
    f = np.fft.rfftfreq(tap.t.size, 1.0 / tap.sample_rate_hz)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = np.conj(F) * A / np.abs(F) ** 2
    return f, H


def frf_peaks(f: np.ndarray, H: np.ndarray, *, fmin: float = MIN_PEAK_HZ, fmax: float = MAX_MODE_HZ, count: int = 3) -> list[float]:
    """The ``count`` highest local maxima of |H| between fmin and fmax [Hz], lowest frequency first."""
    mag = np.abs(H)
    inside = np.where((f >= fmin) & (f <= fmax))[0]
    if inside.size < 3:
        return []
    m = mag[inside]
    local = np.where((m[1:-1] > m[:-2]) & (m[1:-1] >= m[2:]))[0] + 1
    best = local[np.argsort(m[local])[::-1][:count]]
    return sorted(float(f[inside[i]]) for i in best)


def locked_rotor_frequencies(robot: Robot, q: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Natural frequencies [Hz] of the elastic joints with locked rotors at pose ``q``.

    K v = omega² M_link v on the joints with stiffness > 0 (M_link: the link-side mass matrix,
    no rotor; rigid joints locked). Ascending.
    """
    k = np.asarray(stiffness, float)
    elastic = np.where(k > 0)[0]
    M = robot.mass_matrix(np.asarray(q, float)) - robot.rotor_inertia()
    w2 = np.linalg.eigvals(np.linalg.solve(M[np.ix_(elastic, elastic)], np.diag(k[elastic]))).real
    return np.sort(np.sqrt(np.maximum(w2, 0.0)) / (2.0 * math.pi))


@dataclass
class FlexibilityFit:
    """Result of :func:`fit_flexibility`.

    ``joints`` 1-based elastic joints; ``stiffness``, ``damping`` 6-vectors [N·m/rad],
    [N·m·s/rad] (0 on rigid joints); ``damping_ratio`` (6,) per elastic joint (d_j = 2 zeta_j sqrt(k_j M_jj(candle)));
    ``stiffness_std`` (6,), ``damping_ratio_std`` (6,);
    ``response_snr``: per tap, the in-band response over the sensor noise (:func:`response_snr`);
    ``measured_peaks_hz``: the highest FRF peak in the band per tap, NaN for a tap whose response
    is below ``MIN_RESPONSE_SNR`` x the noise; ``model_peaks_hz``: the
    fitted model's simulated FRF peak nearest to it; ``rms_residual``, ``rms_start_residual`` [m/s²]: fit residual
    after and before (start values); ``start_stiffness``; ``frequency_hz``: the fitted model's
    lowest locked-rotor frequency at the candle pose (the config's ``flexibility.frequency``
    convention) with the in-band joints; where none is in the band, with every fitted candidate's
    stiffness, an extrapolation from stiffness the band does not resolve (it may come out below the
    band: the candle loads joint 2 more than the struck poses do); ``predicted`` the fitted model's accelerometer signal per tap; ``evaluations``.
    """

    joints: list[int]
    stiffness: np.ndarray
    damping: np.ndarray
    damping_ratio: np.ndarray
    stiffness_std: np.ndarray
    damping_ratio_std: np.ndarray
    measured_peaks_hz: list[float]
    model_peaks_hz: list[float]
    response_snr: list[float]
    rms_residual: float
    rms_start_residual: float
    rms_measured: float
    start_stiffness: np.ndarray
    frequency_hz: float
    evaluations: int
    candidates: list[int] = field(default_factory=list)
    fitted_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    mode_hz: list = field(default_factory=list)
    unobserved: list[int] = field(default_factory=list)
    predicted: list[np.ndarray] = field(repr=False, default_factory=list)
    start_used: str = "modal"  # which start the output-error fit kept: "modal", or "extra" (fit_flexibility)


def response_snr(tap: TapRecord, axes: np.ndarray | None = None) -> float:
    """In-band (MIN_PEAK_HZ-MAX_MODE_HZ) rms acceleration along the struck axis in the
    ``RESPONSE_S`` after the blow over the sensor noise's share of that band (the white noise the
    held arm shows before the blow, scaled by the band's fraction of the Nyquist range); about 1
    for no response.

    ``axes`` as in :meth:`TapRecord.along_struck_axis`.
    """
    along = tap.along_struck_axis(axes)
    t0 = tap.impact_time
    before = tap.before_impact
    after = (tap.t >= t0) & (tap.t < t0 + RESPONSE_S)
    if before.sum() < 20 or after.sum() < 20:
        raise Rx90Error(f"tap {tap.label!r}: the record needs at least 20 samples before and after the blow",
                        field="measurement")
    rest = along[before].mean()
    from scipy.signal import butter, sosfiltfilt  # here, not at import (start-up)

    sos = butter(4, [MIN_PEAK_HZ, MAX_MODE_HZ], btype="bandpass", fs=tap.sample_rate_hz, output="sos")
    response = float(np.sqrt(np.mean(sosfiltfilt(sos, along - rest)[after] ** 2)))
    # the held arm before the blow shows the sensor's white noise: its share in the band
    noise = float(np.std(along[before])) * math.sqrt((MAX_MODE_HZ - MIN_PEAK_HZ) / (0.5 * tap.sample_rate_hz))
    return response / noise if noise > 0 else float("inf")


def _peak(robot: Robot, tap: TapRecord, acceleration: np.ndarray, near: float | None = None) -> float:
    """The highest FRF peak in the mode band of one tap's (measured or predicted) signal [Hz], NaN if none.

    With ``near``: of the five highest peaks, the one closest to that frequency (the model's
    counterpart of a measured peak).
    """
    if near is not None and not np.isfinite(near):
        return float("nan")
    record = TapRecord(tap.t, tap.force, acceleration, tap.direction, tap.q_pose)
    peaks = frf_peaks(*accelerance_frf(record, robot.fk(tap.q_pose)[:3, :3]), count=1 if near is None else 5)
    if not peaks:
        return float("nan")
    return peaks[0] if near is None else min(peaks, key=lambda f: abs(f - near))


FIT_MARGIN_S = 0.1  # record kept after the fit window (the zero-phase low-pass's edge stays outside it)


def _cut(tap: TapRecord, window_s: float) -> TapRecord:
    """The tap up to FIT_MARGIN_S after its fit window."""
    keep = tap.t <= tap.impact_time - PRE_IMPACT_S + window_s + FIT_MARGIN_S
    return TapRecord(tap.t[keep], tap.force[keep], tap.acceleration[keep], tap.direction, tap.q_pose, tap.label)


def _window(tap: TapRecord, window_s: float) -> np.ndarray:
    t0 = tap.impact_time - PRE_IMPACT_S
    return (tap.t >= t0) & (tap.t <= t0 + window_s)



#: The joints the tap's band can show (uncoupled gear and friction; the coupled wrist 5-6, elastic
#: as a pair in the model, rings at 60-110 Hz, above the band: the static load test measures it).
CANDIDATE_JOINTS = (1, 2, 3, 4)
#: Grid of single-joint locked-rotor frequencies [Hz] (at each joint's most compliant tap pose)
#: searched for the start; its top lies above the band: a joint may come out rigid.
START_GRID_HZ = np.geomspace(4.0, 160.0, 11)
START_GRID_DAMPING = 0.1  # the grid's apparent damping ratio, every candidate
#: The start's apparent damping ratios: the transmission's and the velocity loop's on the rotor.
START_DAMPING_BOUNDS = (1e-2, 1.0)
#: Grid points refined by least squares for the start (the best of each in-band pattern).
START_COUNT = 4
START_DAMPING_RATIO = 0.03  # the output-error fit's start: a transmission's few percent
#: fit_flexibility's second start runs where its stiffness and the first fit's differ by more than this
#: factor on a joint (the static test's bias is 2-7 %, the identified inertia's error a few percent more)
START_DISAGREEMENT = 1.2
#: A candidate whose start moves the FRF misfit by less than this share of the most sensitive
#: joint's is not excited by any tap (e.g. joint 1 by vertical blows): it is left rigid.
MIN_OBSERVABILITY = 0.02


@dataclass
class ModalStart:
    """Start of the output-error fit (:func:`locked_rotor_start`): per candidate (0-based
    ``candidates``) the stiffness [N·m/rad], its single-joint mode at its most compliant tap pose
    [Hz], whether the taps observe it, and its apparent damping ratio; ``cost`` the log-FRF misfit."""

    candidates: list[int]
    stiffness: np.ndarray
    mode_hz: np.ndarray
    observed: np.ndarray
    damping_ratio: np.ndarray
    cost: float


def locked_rotor_accelerance(M: np.ndarray, J: np.ndarray, stiffness: np.ndarray, damping: np.ndarray,
                             f: np.ndarray) -> np.ndarray:
    """Accelerance along the struck axis of the locked-rotor arm: (..., nf) [1/kg].

    The elastic joints' links on springs to held rotors (the other joints locked): M (n, n) their
    link-side inertia at the pose, J (n,) = d^T J_v for the struck direction d, ``stiffness``,
    ``damping`` (..., n); H = -w² J^T (K - w² M + i w D)^-1 J at the frequencies ``f`` [Hz].
    """
    w = 2.0 * math.pi * np.asarray(f, float)
    K = np.asarray(stiffness, float)[..., None, :, None] * np.eye(M.shape[0])
    D = np.asarray(damping, float)[..., None, :, None] * np.eye(M.shape[0])
    A = K - (w**2)[:, None, None] * M + 1j * w[:, None, None] * D
    x = np.linalg.solve(A, np.broadcast_to(J.astype(complex), A.shape[:-1])[..., None])[..., 0]
    return -(w**2) * (x @ J)


def locked_rotor_start(robot: Robot, taps: list[TapRecord], candidates, usable: list[bool]) -> ModalStart:
    """Stiffness of every candidate joint from the measured FRFs with a locked-rotor modal model.

    The accelerance FRFs (:func:`accelerance_frf`) of the taps that ring (``usable``) in the
    band are compared in log magnitude with the model's: the rigid closed loop's accelerance
    (the servo's compliance, the rotors held by the velocity loop; one :func:`simulate_tap` per
    tap without elastic joints) plus the transmissions' in series,
    :func:`locked_rotor_accelerance` of the identified arm's links on springs to held rotors.
    Without the servo's share the low-frequency accelerance is several times too low and the
    fit pulls every stiffness down by half (measured on the demo's impact test). First a grid of
    single-joint modes (:data:`START_GRID_HZ` per candidate, one damping ratio
    :data:`START_GRID_DAMPING`), then the best grid point of each of the :data:`START_COUNT`
    best patterns of candidates in / above the band refined by least squares in (log k_j,
    log zeta_j), a damping ratio per candidate (one shared ratio let one heavily damped joint stand
    in for two coupled modes, joints 2 and 3 rung by the same blows, the other pushed out of the
    band). The ratios are apparent ones (:data:`START_DAMPING_BOUNDS`); the result a start, not
    the answer. The refinement of lowest misfit is returned; a candidate it is blind to
    (:data:`MIN_OBSERVABILITY`) is marked unobserved. Which joints are elastic follows from the
    data: a joint whose mode lands above the band is stiff at the frequencies the test resolves.
    """
    idx = sorted(int(j) for j in candidates)
    n = len(idx)
    measured, models = [], []
    for tap, ok in zip(taps, usable):
        if not ok:
            continue
        axes = robot.fk(tap.q_pose)[:3, :3]
        f, H = accelerance_frf(tap, axes)
        _, servo = accelerance_frf(TapRecord(tap.t, tap.force, simulate_tap(robot, tap, None, None)[1], tap.direction,
                                             tap.q_pose), axes)
        band = (f >= MIN_PEAK_HZ) & (f <= MAX_MODE_HZ)
        M = (robot.mass_matrix(tap.q_pose) - robot.rotor_inertia())[np.ix_(idx, idx)]
        J = np.asarray(tap.direction, float) @ robot.jacobian(tap.q_pose)[:3][:, idx]
        measured.append(np.log(np.abs(H[band])))
        models.append((M, J, f[band], servo[band]))
    # each candidate's most compliant tap pose (largest M_jj) defines its "mode"
    M_max = np.max([np.diag(model[0]) for model in models], axis=0)
    M_candle = np.diag(robot.mass_matrix(np.zeros(N_JOINTS)) - robot.rotor_inertia())[idx]

    def stiffness_of(mode_hz):
        return (2.0 * math.pi * np.asarray(mode_hz, float)) ** 2 * M_max

    def residual(k, zeta):
        d = 2.0 * zeta * np.sqrt(k * M_candle)
        return np.concatenate([np.log(np.abs(servo + locked_rotor_accelerance(M, J, k, d, f)) + 1e-300) - m
                               for (M, J, f, servo), m in zip(models, measured)], axis=-1)

    grid = np.stack(np.meshgrid(*[START_GRID_HZ] * n, indexing="ij"), axis=-1).reshape(-1, n)
    costs = np.concatenate([np.sum(residual(stiffness_of(chunk), np.full((len(chunk), 1), START_GRID_DAMPING)) ** 2, axis=-1)
                            for chunk in np.array_split(grid, max(1, len(grid) // 512))])
    seeds, patterns = [], set()  # the best grid point of each pattern of candidates in / above the band
    for g in np.argsort(costs):
        pattern = tuple(grid[g] <= MAX_MODE_HZ)
        if pattern not in patterns:
            patterns.add(pattern)
            seeds.append(grid[g])
            if len(seeds) == START_COUNT:
                break
    lower = np.concatenate([np.log(stiffness_of(np.full(n, 0.5 * START_GRID_HZ[0]))), np.full(n, math.log(START_DAMPING_BOUNDS[0]))])
    upper = np.concatenate([np.log(stiffness_of(np.full(n, 2.0 * START_GRID_HZ[-1]))), np.full(n, math.log(START_DAMPING_BOUNDS[1]))])
    best = None
    for mode in seeds:
        x0 = np.clip(np.concatenate([np.log(stiffness_of(mode)), np.full(n, math.log(START_GRID_DAMPING))]), lower + 1e-9, upper - 1e-9)
        solution = least_squares(lambda x: residual(np.exp(x[:n]), np.exp(x[n:])), x0,
                                 bounds=(lower, upper), x_scale=1.0, method="trf")
        if best is None or solution.cost < best.cost:
            best = solution
    k = np.exp(best.x[:n])
    sensitivity = np.linalg.norm(best.jac[:, :n], axis=0)
    observed = sensitivity >= MIN_OBSERVABILITY * sensitivity.max()
    return ModalStart(candidates=idx, stiffness=k, mode_hz=np.sqrt(k / M_max) / (2.0 * math.pi), observed=observed,
                      damping_ratio=np.exp(best.x[n:]), cost=float(2.0 * best.cost))


def fit_flexibility(robot: Robot, taps: list[TapRecord], joints=None, *,
                    window_s: float = DEFAULT_WINDOW_S, max_evaluations: int = 60,
                    extra_start: np.ndarray | None = None, progress=None) -> FlexibilityFit:
    """Which joints are elastic, their stiffness and a damping ratio per elastic joint, from taps.

    ``joints``: the candidate joints (1-based, uncoupled; default :data:`CANDIDATE_JOINTS`, all
    the model can make elastic): the data choose among them. ``robot``: the identified model (its
    inertia turns frequencies into stiffness). See the module docstring for the method.
    ``extra_start``: a second start (6-vector of stiffness [N·m/rad], 0 where it has none: those
    joints start at the modal start's), e.g. the static load test's; where the first fit's stiffness
    differs from it by more than :data:`START_DISAGREEMENT` on a joint, the output-error fit runs from
    it too and the lower cost is kept (``start_used``). Joints 2 and 3, rung by the same blows, can
    trade their modes from the modal start alone: on fresh fleet robots 38730 and 44289 it left
    joint 2 rigid (50-65 Hz) and joint 3 at 0.65 and 0.62 of its stiffness, where the static test
    reads 0.98 / 1.01 and 0.94 / 1.02.
    """
    candidates = sorted(int(j) for j in (CANDIDATE_JOINTS if joints is None else joints))
    if not candidates or any(j not in CANDIDATE_JOINTS for j in candidates):
        raise Rx90Error(f"elastic joints must be among the uncoupled joints 1..4, got {candidates}", field="--joints")
    if not taps:
        raise Rx90Error("no taps to fit", field="measurement")
    snr = [response_snr(tap, robot.fk(tap.q_pose)[:3, :3]) for tap in taps]
    usable = [ratio >= MIN_RESPONSE_SNR for ratio in snr]
    measured_peaks = [_peak(robot, tap, tap.acceleration) if ok else float("nan") for tap, ok in zip(taps, usable)]
    if not any(usable):
        raise Rx90Error(f"no tap shows a resonance between {MIN_PEAK_HZ:g} and {MAX_MODE_HZ:g} Hz above "
                        f"{MIN_RESPONSE_SNR:g}x the sensor noise (best {max(snr):.3g}x): too weak a hammer blow or "
                        "too much noise", field="measurement")
    modal = locked_rotor_start(robot, taps, [j - 1 for j in candidates], usable)
    if progress is not None:
        progress("locked-rotor start: " + ", ".join(f"joint {j} {f:.1f} Hz" + ("" if o else " (not excited)")
                                                   for j, f, o in zip(candidates, modal.mode_hz, modal.observed)))
    idx = [j for j, o in zip(modal.candidates, modal.observed) if o]
    n = len(idx)
    start = np.zeros(N_JOINTS)
    start[idx] = modal.stiffness[modal.observed]
    # each joint's most compliant tap pose (the largest link inertia it carries there)
    M_max = np.max([np.diag(robot.mass_matrix(tap.q_pose) - robot.rotor_inertia()) for tap in taps], axis=0)
    # the taps that ring, each cut FIT_MARGIN_S after its fit window (a quiet tap, no joint mode
    # excited, adds only the sensor's noise; the closed loop is simulated no longer than compared)
    ringing = [_cut(tap, window_s) for tap, ok in zip(taps, usable) if ok]
    windows = [_window(tap, window_s) for tap in ringing]
    offsets = [tap.acceleration[tap.before_impact].mean(axis=0) for tap in ringing]
    from scipy.signal import butter, sosfiltfilt  # here, not at import (start-up)

    sos = butter(4, MAX_MODE_HZ, fs=taps[0].sample_rate_hz, output="sos")
    low = lambda a: sosfiltfilt(sos, a, axis=0)  # noqa: E731
    measured = np.concatenate([low(tap.acceleration - off)[w].ravel() for tap, w, off in zip(ringing, windows, offsets)])
    candle = np.zeros(N_JOINTS)
    M_candle = np.diag(robot.mass_matrix(candle) - robot.rotor_inertia())
    evaluations = 0

    def elastic(x):
        k = np.zeros(N_JOINTS)
        k[idx] = np.exp(x[:n])
        zeta = np.zeros(N_JOINTS)
        zeta[idx] = np.exp(x[n:])
        d = 2.0 * zeta * np.sqrt(k * M_candle)
        return k, d, zeta

    def predict(x, which):
        nonlocal evaluations
        evaluations += 1
        k, d, _ = elastic(x)
        out = [simulate_tap(robot, tap, k, d)[1] for tap in which]
        if progress is not None:
            progress(f"fit evaluation {evaluations}")
        return out

    last = {}  # the latest evaluation (least squares re-evaluates the start)

    def output_error(x):
        if last.get("x") is None or not np.array_equal(last["x"], x):
            predicted = predict(x, ringing)
            # the accelerometer's static reading (gravity through the model's pose) is matched per tap
            last.update(x=np.array(x), error=np.concatenate([low(p - p[tap.before_impact].mean(axis=0))[w].ravel()
                                                             for p, tap, w in zip(predicted, ringing, windows)]) - measured)
        return last["error"]

    def residual(x):
        # the transmissions' damping prior, log-normal about DAMPING_PRIOR, weighed with the output
        # error's rms at the start (model error, not the sensor noise, dominates it): a MAP estimate
        return np.concatenate([output_error(x), prior_weight * (x[n:] - math.log(DAMPING_PRIOR)) / DAMPING_PRIOR_LOG_STD])

    lower = np.concatenate([np.full(n, math.log(STIFFNESS_BOUNDS[0])), np.full(n, math.log(DAMPING_RATIO_BOUNDS[0]))])
    k_upper = np.minimum(STIFFNESS_BOUNDS[1], M_max[idx] * (2.0 * math.pi * MAX_FITTED_MODE_HZ) ** 2)
    upper = np.concatenate([np.log(k_upper), np.full(n, math.log(DAMPING_RATIO_BOUNDS[1]))])
    # the transmissions' start: their own few percent, not the start's apparent (servo-damped) ratios
    x0 = np.clip(np.concatenate([np.log(start[idx]), np.full(n, math.log(START_DAMPING_RATIO))]), lower + 1e-9, upper - 1e-9)
    prior_weight = float(np.sqrt(np.mean(output_error(x0) ** 2)))
    r0 = residual(x0)
    solution = least_squares(residual, x0, bounds=(lower, upper), x_scale=1.0, diff_step=1e-3,
                             max_nfev=max_evaluations, method="trf")
    start_used = "modal"
    if extra_start is not None:
        other = np.asarray(extra_start, float).reshape(-1)[idx]
        x1 = x0.copy()
        given = np.isfinite(other) & (other > 0)
        x1[:n][given] = np.log(other[given])
        x1 = np.clip(x1, lower + 1e-9, upper - 1e-9)
        # only where the two disagree (the same basin otherwise: the second run would cost a fit for nothing)
        apart = np.abs(solution.x[:n][given] - x1[:n][given]) > math.log(START_DISAGREEMENT)
        if given.any() and apart.any():
            if progress is not None:
                progress("output-error fit from the second start")
            second = least_squares(residual, x1, bounds=(lower, upper), x_scale=1.0, diff_step=1e-3,
                                   max_nfev=max_evaluations, method="trf")
            if second.cost < solution.cost:
                solution, start_used = second, "extra"
    x = solution.x
    fitted, _, zeta = elastic(x)
    dof = max(solution.fun.size - x.size, 1)
    sigma2 = float(solution.fun @ solution.fun) / dof
    try:
        cov = np.linalg.inv(solution.jac.T @ solution.jac) * sigma2
        std_x = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        std_x = np.full(x.size, np.inf)
    # the data's verdict: a joint whose mode (at its most compliant tap pose) lies in the band is
    # elastic; one above it is stiff at every frequency the test resolves and a seam excites
    mode_hz = np.sqrt(fitted / M_max) / (2.0 * math.pi)
    in_band = [j for j in idx if mode_hz[j] <= MAX_MODE_HZ]
    k = np.zeros(N_JOINTS)
    k[in_band] = fitted[in_band]
    zeta_out = np.zeros(N_JOINTS)
    zeta_out[in_band] = zeta[in_band]
    d = 2.0 * zeta_out * np.sqrt(k * M_candle)
    k_std = np.zeros(N_JOINTS)
    k_std[in_band] = fitted[in_band] * std_x[:n][[idx.index(j) for j in in_band]]  # d(exp x) = exp(x) dx
    zeta_std = np.zeros(N_JOINTS)
    zeta_std[in_band] = zeta[in_band] * std_x[n:][[idx.index(j) for j in in_band]]
    predicted = predict(x, taps)
    model_peaks = [_peak(robot, tap, p, near=m) for tap, p, m in zip(taps, predicted, measured_peaks)]
    return FlexibilityFit(
        joints=[j + 1 for j in in_band], stiffness=k, damping=d, damping_ratio=zeta_out, stiffness_std=k_std,
        damping_ratio_std=zeta_std, measured_peaks_hz=measured_peaks, model_peaks_hz=model_peaks,
        response_snr=snr,
        rms_residual=float(np.sqrt(np.mean(solution.fun[:measured.size] ** 2))),
        rms_start_residual=float(np.sqrt(np.mean(r0[:measured.size] ** 2))),
        rms_measured=float(np.sqrt(np.mean(measured**2))),
        start_stiffness=start, frequency_hz=float(locked_rotor_frequencies(robot, candle, k if in_band else fitted)[0]),
        evaluations=evaluations, candidates=candidates, fitted_stiffness=fitted,
        mode_hz=[float(mode_hz[j - 1]) if j - 1 in idx else None for j in candidates],
        unobserved=[j + 1 for j, o in zip(modal.candidates, modal.observed) if not o], predicted=predicted,
        start_used=start_used)
