"""A compensated seam program: the joint reference pre-distorted so that the model's focal point lies on the seam.

The controller runs a 250 Hz joint reference; on a robot with elastic joints (thesis 5.4.1) its
links rest behind the transmissions, deflected by gravity and the spring, and lag behind it in
motion. Two corrections of the programmed set-points, each a pure function of the model:

1. **static** (:func:`static_program`): the exact inverse of the static deflection
   (:meth:`rx90.model.arm.robot.Robot.static_deflection`): for the link angles q the seam wants,
   the motor-side angles theta at which the links rest at q, A^T K A (theta - q) = g(q) + spring(q),
   so theta = q + (A^T K A)^-1 (g(q) + spring(q)) on each elastic group — closed form, no iteration,
   since q is given.
2. **dynamic** (:func:`compensate_program`): iterative learning control on the simulated closed
   loop (the model's :func:`rx90.model.closed_loop.simulate`, the same run as ``rx90 simulate``):
   theta_{k+1}(t_i) = theta_k(t_i) - Q[e_k](t_i + lead), e_k = q_k - q_seam the link-side joint
   error of iteration k against the seam's micro-interpolated joint path, ``lead`` the closed
   loop's delay from set-point to link motion (fitted on the first run, :func:`loop_lead`), Q a
   zero-phase low-pass (forward-backward Butterworth, ``cutoff_hz``) that keeps the learning away
   from the arm's modes. On a loop whose response from set-point to link is close to a pure
   delay of unit gain below ``cutoff_hz`` (a cascade with feed-forward) the update contracts the
   error by |1 - G(jw) e^{jw lead}| per iteration.

Every program is checked before it is run and every run after (:func:`check_program`): joint
positions and speeds within the limits, no current at the amplifier's i_max, no emergency stop;
a violation is refused with the iteration, the seam point and the joint. No file I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import butter, filtfilt

from rx90.config import SeamConfig
from rx90.errors import Rx90Error
from rx90.model.arm.robot import Robot
from rx90.model.seam.geometry import SeamPath, seam_path
from rx90.model.seam.run import SimulationRun, joint_path, run_one, seam_reference_at

#: learning filter cut-off [Hz]: below the lowest arm mode (about 10 Hz, DESIGN "RX90B data") the
#: closed loop follows its set-points with unit gain and a delay, which the lead takes out.
CUTOFF_HZ = 8.0
#: with elastic joints the cut-off is at most this fraction of the model's lowest locked-rotor mode along
#: the seam (:func:`lowest_elastic_mode`): the demo model's 11.6 Hz keeps 8 Hz; at 8 Hz the learning on a
#: model with its lowest mode at 6.0 Hz grew the error from the second iteration (line: 0.26 -> 2.4 mm)
MODE_FRACTION = 0.7
#: leads tried when fitting the loop's delay [s] (0 to 20 ms, on the 4 kHz grid)
LEAD_RANGE_S = 0.020
ITERATIONS = 3


@dataclass
class CompensatedProgram:
    """A seam's corrected joint reference and how it was reached.

    ``t`` (n,) [s] set-point instants (the seam's, 250 Hz); ``q``, ``qd`` (n, 6) [rad, rad/s] the
    program; ``q_seam``, ``qd_seam`` the seam's own joint path; ``steps``: one summary per program
    evaluated ("uncompensated", "static", "ilc 1", ...; :func:`step_summary`); ``lead_s`` the
    learning lead; ``runs``: the simulated runs in that order (the last is the program's);
    ``programs``: the (q, qd) set-points of each step in that order; ``best``: the index of the
    returned program (the lowest predicted peak); ``lowest_mode_hz``: the model's lowest
    locked-rotor mode along the seam (:func:`lowest_elastic_mode`).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    q_seam: np.ndarray
    qd_seam: np.ndarray
    steps: list[dict]
    lead_s: float
    cutoff_hz: float
    runs: list[SimulationRun] = field(default_factory=list, repr=False)
    programs: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list, repr=False)
    best: int = -1  # the index of the returned program in steps/runs/programs
    lowest_mode_hz: float = math.inf

    @property
    def correction(self) -> np.ndarray:
        """Program minus the seam's joint path (n, 6) [rad]."""
        return self.q - self.q_seam


def static_program(robot: Robot, q_link: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """Motor-side angles theta (N, 6) [rad] at which elastic joints rest with their links at ``q_link``.

    The exact inverse of :meth:`Robot.static_deflection` (A^T K A (theta - q) = g(q) + spring(q),
    thesis 4.14 for the spring): theta = q + (A^T K A)_gg^-1 h_g(q) on each elastic group g
    (:meth:`Robot.elastic_groups`; a 2x2 block on a coupled elastic wrist), theta = q on rigid joints.
    """
    q = np.atleast_2d(np.asarray(q_link, float))
    k = np.asarray(stiffness, float)
    theta = q.copy()
    if not np.any(k > 0):
        return theta
    held = robot.holding_torque(q)
    S = robot.transmission_stiffness(k)
    for g in robot.elastic_groups(k):
        theta[:, g] = q[:, g] + np.linalg.solve(S[np.ix_(g, g)], held[:, g].T).T
    return theta


def program_velocities(t: np.ndarray, q_program: np.ndarray, q_seam: np.ndarray, qd_seam: np.ndarray) -> np.ndarray:
    """Set-point velocities of a program [rad/s]: the seam's plus the time derivative of the correction
    (second-order differences on the 250 Hz grid; the correction is smooth by construction)."""
    return qd_seam + np.gradient(q_program - q_seam, t, axis=0, edge_order=2)


def check_program(robot: Robot, seam: SeamConfig, sp: SeamPath, q: np.ndarray, qd: np.ndarray, what: str) -> None:
    """Refuse a program outside the joint position or speed limits, naming the step, seam point and joint."""
    lim = robot.config.limits
    q_min, q_max, qd_max = (np.asarray(x, float) for x in (lim.q_min, lim.q_max, lim.qd_max))
    for name, bad, value, limit in (
            ("position", (q < q_min) | (q > q_max), q, np.where(q < q_min, q_min, q_max)),
            ("speed", np.abs(qd) > qd_max, np.abs(qd), qd_max)):
        hits = np.argwhere(bad)
        if hits.size:
            k, j = (int(v) for v in hits[0])
            unit = "deg/s" if name == "speed" else "deg"
            lim_j = limit[k, j] if np.ndim(limit) == 2 else limit[j]
            raise Rx90Error(f"{what}: at {sp.path.distance[k] * 1e3:.1f} mm (t = {sp.path.t[k]:.3f} s) joint {j + 1} "
                            f"{name} {math.degrees(value[k, j]):.2f} {unit} leaves its limit {math.degrees(lim_j):.2f} "
                            f"{unit}", file=seam.source, field="limits")


def saturated_joints(robot: Robot, run: SimulationRun) -> list[int]:
    """Joints (1-based) whose current reached the amplifier's i_max in the run (the clip is active;
    the run's ``current_limit``, :func:`rx90.model.seam.run.current_limit_intervals`)."""
    return [c["joint"] for c in run.summary["current_limit"]]


def check_run(robot: Robot, seam: SeamConfig, run: SimulationRun, what: str, baseline: list[int] = ()) -> None:
    """Refuse a run that stops (following-error limit) or drives a current to the amplifier's i_max.

    ``baseline``: the joints the uncompensated program saturates, named in the refusal (the seam
    itself then asks more than the drive gives at this speed: no program can follow it).
    """
    stop = run.summary["emergency_stop"]
    if stop is not None:
        raise Rx90Error(f"{what}: joint {stop['joint']} trips its following-error limit at {stop['distance_mm']:.1f} mm",
                        file=seam.source, field="limits")
    over = saturated_joints(robot, run)
    if over:
        j = over[0]
        i_max = float(robot.config.drive.max_current[j - 1])
        also = (f"; the uncompensated program saturates joint{'s' if len(baseline) > 1 else ''} "
                f"{', '.join(map(str, baseline))} too, the seam asks more than the drives give at this speed"
                if baseline else "")
        raise Rx90Error(f"{what}: joint {j} current reaches its {i_max:g} A limit (the amplifier saturates){also}",
                        file=seam.source, field="limits")


def step_summary(label: str, run: SimulationRun) -> dict:
    """What one program predicts: the verdict's peaks and their static and dynamic parts [mm]."""
    s = run.summary
    keys = ("max_abs_error_y_mm", "max_abs_error_z_mm", "max_abs_error_x_mm", "static_max_abs_y_mm",
            "static_max_abs_z_mm", "dynamic_max_abs_y_mm", "dynamic_max_abs_z_mm", "within_tolerance")
    return {"step": label, **{k: s[k] for k in keys}, "max_abs_current_A": s["max_abs_current_A"],
            "emergency_stop": s["emergency_stop"]}


def loop_lead(run_t: np.ndarray, q_link: np.ndarray, q_static: np.ndarray, max_lead: float = LEAD_RANGE_S) -> float:
    """The closed loop's delay [s] from program to link motion: the shift that best aligns the link
    angles ``q_link(t + lead)`` with the program's rest angles ``q_static(t)`` (least squares over the
    run, all joints, on the simulation's grid)."""
    h = float(run_t[1] - run_t[0])
    n_max = int(round(max_lead / h))
    best, best_cost = 0, math.inf
    for n in range(n_max + 1):
        cost = float(np.sum((q_link[n:] - q_static[: q_static.shape[0] - n]) ** 2))
        if cost < best_cost:
            best, best_cost = n, cost
    return best * h


def lowest_elastic_mode(robot: Robot, q: np.ndarray, stiffness: np.ndarray, every: int = 50) -> float:
    """The lowest locked-rotor natural frequency [Hz] of the elastic joints along the joint path ``q``
    (every ``every``-th pose): min over poses of sqrt(lambda_min(A^T K A, M(q))) / 2 pi on the
    elastic joints (M the link-side mass matrix, the motors held; thesis 5.4.1's lowest arm mode)."""
    k = np.asarray(stiffness, float)
    elastic = np.flatnonzero(k > 0)
    if elastic.size == 0:
        return math.inf
    S = robot.transmission_stiffness(k)[np.ix_(elastic, elastic)]
    lowest = math.inf
    for x in np.asarray(q, float)[::max(int(every), 1)]:
        M = robot.mass_matrix(x)[np.ix_(elastic, elastic)]
        w2 = float(np.min(np.real(np.linalg.eigvals(np.linalg.solve(M, S)))))
        lowest = min(lowest, math.sqrt(max(w2, 0.0)) / (2.0 * math.pi))
    return lowest


def _learning_filter(cutoff_hz: float, rate_hz: float):
    return butter(2, cutoff_hz / (0.5 * rate_hz))


def compensate_program(robot: Robot, seam: SeamConfig, sp: SeamPath, q_seam: np.ndarray, qd_seam: np.ndarray, *,
                       flexibility: tuple[np.ndarray, np.ndarray] | None, iterations: int = ITERATIONS,
                       cutoff_hz: float | None = None, lead_s: float | None = None, seed: int = 0, effects=(),
                       progress=None, check_limits: bool = True) -> CompensatedProgram:
    """Compensate a seam's joint path (``q_seam``, ``qd_seam`` on ``sp``'s 250 Hz instants) for the model.

    Evaluates (:func:`rx90.model.seam.run.run_one`, the nonlinear closed loop with ``flexibility``
    and ``effects`` as ``rx90 simulate`` runs them) the uncompensated program, the static
    correction (:func:`static_program`), then ``iterations`` learning updates (module docstring),
    each checked (:func:`check_program`, :func:`check_run`). ``cutoff_hz``: the learning filter's
    cut-off; default :data:`CUTOFF_HZ`, at most :data:`MODE_FRACTION` of the model's lowest
    locked-rotor mode along the seam (:func:`lowest_elastic_mode`). An update that raises the
    predicted peak (y, z) is not kept: the learning goes on from the best program with half the
    cut-off. Returns the best program with the predicted peaks after each step.
    """
    if int(iterations) != iterations or iterations < 0:
        raise Rx90Error(f"iterations must be a whole number >= 0, got {iterations!r}", field="--iterations")
    if cutoff_hz is not None and not cutoff_hz > 0:
        raise Rx90Error(f"the learning filter's cut-off must be positive, got {cutoff_hz!r} Hz", field="--cutoff")
    t = sp.path.t
    stiffness = None if flexibility is None else np.asarray(flexibility[0], float)
    mode_hz = math.inf if stiffness is None else lowest_elastic_mode(robot, q_seam, stiffness)
    if cutoff_hz is None:
        cutoff_hz = min(CUTOFF_HZ, MODE_FRACTION * mode_hz)
    reference = (sp, q_seam, qd_seam)

    baseline: list[int] = []  # the joints the uncompensated program saturates

    def evaluate(q, qd, label):
        if check_limits:
            check_program(robot, seam, sp, q, qd, label)
        if progress:
            progress(f"{seam.name}: {label}")
        run = run_one(robot, seam, seed=seed, effects=effects, flexibility=flexibility, reference=reference,
                      program=None if q is q_seam else (q, qd), keep_result=True)
        if check_limits and (q is not q_seam or run.summary["emergency_stop"] is not None):
            check_run(robot, seam, run, label, baseline)  # the baseline may saturate (recorded), not stop
        return run

    programs = [(q_seam, qd_seam)]
    runs = [evaluate(q_seam, qd_seam, "uncompensated")]
    baseline.extend(saturated_joints(robot, runs[0]))
    steps = [step_summary("uncompensated", runs[0]) | {"saturated_joints": list(baseline)}]
    q = static_program(robot, q_seam, stiffness) if stiffness is not None else q_seam.copy()
    qd = program_velocities(t, q, q_seam, qd_seam)
    programs.append((q, qd))
    runs.append(evaluate(q, qd, "static"))
    steps.append(step_summary("static", runs[-1]))
    rate = 1.0 / float(t[1] - t[0])
    cutoff = float(cutoff_hz)
    best = 1  # the step whose program the learning goes on from (and which is returned)
    peak = lambda step: max(step["max_abs_error_y_mm"], step["max_abs_error_z_mm"])  # noqa: E731
    for k in range(1, int(iterations) + 1):
        result = runs[best].result
        q_best = programs[best][0]
        q_seam_fine = seam_reference_fine(runs[best], q_seam, qd_seam)
        if lead_s is None:
            q_rest = result["q_ref"] if stiffness is None else robot.static_deflection(result["q_ref"], stiffness)
            lead_s = loop_lead(result.t, result.q, q_rest)
        error = result.q - q_seam_fine  # link-side joint error against the seam [rad], 4 kHz
        at = np.clip(np.rint((t + lead_s - result.t[0]) / (result.t[1] - result.t[0])).astype(int), 0, result.t.size - 1)
        b, a = _learning_filter(min(cutoff, 0.45 * rate), rate)
        q = q_best - filtfilt(b, a, error[at], axis=0, padtype="constant")
        qd = program_velocities(t, q, q_seam, qd_seam)
        label = f"ilc {k}"
        programs.append((q, qd))
        runs.append(evaluate(q, qd, label))
        steps.append(step_summary(label, runs[-1]) | {"cutoff_hz": cutoff})
        if peak(steps[-1]) <= peak(steps[best]):
            runs[best].result = None  # the 4 kHz signals are not kept
            best = len(runs) - 1
        else:  # not kept: go on from the best program with a slower learning
            runs[-1].result = None
            steps[-1]["kept"] = False
            cutoff *= 0.5
    runs[best].result = None
    q, qd = programs[best]
    return CompensatedProgram(t=t.copy(), q=q, qd=qd, q_seam=q_seam, qd_seam=qd_seam, steps=steps,
                              lead_s=float(lead_s or 0.0), cutoff_hz=float(cutoff_hz), runs=runs,
                              programs=programs, best=best, lowest_mode_hz=mode_hz)


def compensate_seam(robot: Robot, seam: SeamConfig, *, speed: float | None = None, radius: float | None = None,
                    flexibility: tuple[np.ndarray, np.ndarray] | None, effects=(), iterations: int = ITERATIONS,
                    cutoff_hz: float | None = None, seed: int = 0, check_limits: bool = True,
                    progress=None) -> CompensatedProgram:
    """A seam compensated for a model at ``speed`` [m/s] and ``radius`` [m] (default: the seam's): the seam's
    path and checked joint reference (:func:`rx90.model.seam.run.joint_path`), then :func:`compensate_program`.

    The one call for a stage that wants the compensated verdict beside the plain one (``rx90
    max-speed`` / ``rx90 sweep --compensated``): ``result.steps[0]`` is the uncompensated run's
    summary, ``result.steps[result.best]`` the compensated program's, ``result.runs[result.best].summary`` its full
    :func:`~rx90.model.seam.run.run_one` summary (``within_tolerance``); with ``check_limits``
    a program outside the limits raises :class:`~rx90.errors.Rx90Error` (field ``limits``).
    """
    sp = seam_path(seam, speed=speed, radius=radius)
    q_seam, qd_seam = joint_path(robot, seam, sp)
    return compensate_program(robot, seam, sp, q_seam, qd_seam, flexibility=flexibility, effects=effects,
                              iterations=iterations, cutoff_hz=cutoff_hz, seed=seed, check_limits=check_limits,
                              progress=progress)


def seam_reference_fine(run: SimulationRun, q_seam: np.ndarray, qd_seam: np.ndarray) -> np.ndarray:
    """The seam's joint path on the whole simulation grid of a kept run (:func:`rx90.model.seam.run.seam_reference_at`)."""
    return seam_reference_at(run.result, q_seam, qd_seam, np.arange(run.result.t.size))
