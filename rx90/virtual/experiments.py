"""Experiments on the virtual robot: Stribeck plateaus, excitation runs, seams (no file I/O).

Every experiment drives the virtual robot's own closed loop (:class:`rx90.virtual.plant.Plant`:
this robot's MuJoCo arm, its Maxwell-slip friction, its cabinet, its hidden effects) and reads
it only through its sensors, as on the real robot:

* joint angles q = T^-1 phi_meas from the resolvers (motor side, truncated to counts), with the
  data sheet's gear matrix;
* joint-side torque tau = T^T K^(m)_nominal i^(m) from the measured (coloured-noise, ADC
  quantised) motor current with the *nominal* motor constants of the robot config (thesis 2.6);
* drive temperatures [°C], quantised to 0.1 K (constant at 20 °C unless the thermal effect
  warms the joints).

Logging at 250 Hz (the set-point rate, thesis 4.4.1) from the 4 kHz signals: positions are
sampled at the set-point instants (what the controller reports); currents are the cabinet's
anti-alias average, the mean of the 16 velocity-loop samples of the 4 ms window [t - 2 ms,
t + 2 ms) around each instant, which also lowers the white part of the noise by 4.

What needs the data sheet's *model* (the gravity-neutral base pose, the plateau travel and
acceleration budgets, the seam's joint set-points by inverse kinematics, the controller's view
of the TCP) is planned by the ``measure`` stage and handed in: this package never imports
:mod:`rx90.model`.

Stribeck procedure (thesis 3.2.2, 3.5.2, 3.6)
---------------------------------------------
1. Warm-up (thesis 3.7: "the joint is moved from -0.5 pi to 0.5 pi and back"): ``warmup_cycles``
   cosine cycles of 5 s of all joints together, from the base pose out and back (joints 1, 4, 6
   by 0.5 pi, 5 by 1.2 rad, 2 by +0.8 rad and 3 by -0.8 rad so that the forearm stays upright).
2. Base pose: the gravity-neutral pose of the *nominal* model near the candle (g + spring = 0 on
   joints 2, 3, 5; joints 1, 4, 6 at 0), found by Newton iterations by the measure stage: what
   the engineer can compute before measuring. Every sweep is centred on it, so the gravity and spring torques of
   joints 2, 3, 5 are odd about the centre of each constant-velocity stretch and average out;
   pooling both directions (sign(qd) tau) removes the rest of any constant offset.
3. Per group (joints 1..4 alone; the wrist combinations of thesis 3.53, q̇6 = -q̇5 and
   q̇6 = +q̇5) and velocity v (``velocities`` log-spaced from 1e-3 rad/s to 4.5 rad/s, capped by
   0.9 q̇_max and by the travel): one run from rest at centre - L/2: a trapezoidal velocity
   profile with ramped-sine acceleration (peak: q̈_max, or less so that the nominal inertial
   torque stays below 35 % of every joint's T_max and, with the sweep's gravity, below 90 %;
   at least 0.1 s) to +v, a constant part of
   ``settle_s`` + window, down to rest at centre + L/2, 0.2 s rest, and the same back at -v.
   The window is ``window_s`` long, shorter (down to ``min_window_s``) where the travel does not
   allow more, centred on the sweep centre between two ``settle_s`` stretches; L = v (T_acc +
   2 settle + window). A 1e-3 rad/s plateau run (both directions, rests) takes about 4 s.
4. Each plateau row: the 250 Hz torque of its window at the sweep centre (the window mean where its
   samples sit symmetrically about the centre: a straight line in the measured position along the
   sweep, its value at the centre) minus the mean of the two directions' values. Acceleration time,
   settle, window and rest are whole set-point periods, so the windows of the +v and -v runs sample
   the same positions (centred on the sweep centre, after ``settle_s`` at speed); the line takes out
   what the position loop's lead or lag leaves of the gravity slope. The position-dependent torques
   (gravity and spring of the real robot, which is not exactly neutral where the model says, ripple)
   are the same in both directions and the difference removes them; what stays is the odd part, the friction (and, for the
   wrist combination q̇6 = -q̇5, half the difference of model c's held torque per direction,
   which the wrist fit estimates). ``tau_std``: the sample std of the window's samples about that
   line (n - 2): the torque's noise, not the gravity's sweep across the window (which on joint 3
   reached 6.5 N·m at 1.2 rad/s against 0.06 N·m of noise, and so weighted the fast plateaus
   ~100x below the slow ones in the friction fit); ``qd`` the commanded velocity of the row's joint
   (the position loop's integrator makes the measured mean velocity equal to it), ``qd5``,
   ``qd6`` the wrist velocities (0 outside the wrist groups), the joint's mean temperature.
   Both wrist combinations use the same velocities, so the fit can separate model c's held
   torque at each velocity (it varies with the velocity in the closed loop; the rows are raw).
5. ``repeats`` series of all groups (thesis 3.6: three series).

Public API: ``StribeckSettings`` (``quick()``), ``PlateauGroup``, ``run_stribeck``,
``ExcitationReference`` (``from_table``, ``default``, ``slowed``), ``run_excitation``, ``SeamPlan``,
``run_seam``, ``PointToPointSettings``, ``run_point_to_point``, ``TapSettings``, ``run_tap``, ``StaticLoadSettings``,
``StaticLoadPlan``, ``run_static_load``, ``run_reference``, ``MeasuredRun``, ``log_samples``,
``ramped_sine_profile``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from collections.abc import Callable

import numpy as np
import pandas as pd

from rx90.config import RobotConfig
from rx90.errors import Rx90Error
from rx90.schemas import TRAJECTORY
from rx90.virtual.effects import TEMPERATURE_RESOLUTION_K, VirtualRobot
from rx90.virtual.plant import PlantRun

N_JOINTS = 6
SETPOINT_RATE_HZ = 250.0
SETPOINT_PERIOD = 1.0 / SETPOINT_RATE_HZ
Q = [f"q{j}" for j in range(1, 7)]
TAU = [f"tau{j}" for j in range(1, 7)]
QR = [f"qr{j}" for j in range(1, 7)]
TEMPERATURE = [f"temperature{j}" for j in range(1, 7)]


# --------------------------------------------------------------------------------------------
# running the closed loop and reading the sensors


@dataclass
class MeasuredRun:
    """One closed-loop run read through the sensors, at the 4 kHz velocity-loop rate.

    ``t`` (n,) [s] run time (from the reference's first set-point); ``q`` (n, 6) resolver joint
    angles [rad]; ``tau`` (n, 6) joint-side torque from the measured currents with the nominal
    motor constants [N·m]; ``temperature`` (n, 6) drive temperatures [°C]; ``clock0`` the
    experiment time [s] at the run's start; ``emergency_stop`` None or {"joint", "t"};
    ``plant`` the plant's full record (truth side: true link angles, accelerometer; tests only).
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    temperature: np.ndarray
    clock0: float
    emergency_stop: dict | None
    plant: PlantRun = field(repr=False)


def _seed(seed: int, index: int) -> int:
    """A per-run seed derived from the experiment seed (independent streams, reproducible)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_reference(virtual: VirtualRobot, *, t_ref: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray | None = None,
                  seed: int = 0, noise: bool = True, duration: float | None = None, blow=None) -> MeasuredRun:
    """Run a 250 Hz joint reference on the virtual robot from rest and read its sensors.

    ``qd_ref`` is accepted for the interface but not sent: the cabinet's interpolator builds its
    own tangents from the positions (:func:`rx90.virtual.plant.catmull_rom`).
    """
    clock0 = virtual.plant.clock
    run = virtual.plant.run(t_ref=t_ref, q_ref=q_ref, seed=seed, noise=noise, duration=duration, blow=blow)
    q = virtual.joint_angles(run.phi)
    tau = virtual.nominal_torque(run.current)
    temperature = TEMPERATURE_RESOLUTION_K * np.round(run.temperature / TEMPERATURE_RESOLUTION_K)
    return MeasuredRun(t=run.t, q=q, tau=tau, temperature=temperature, clock0=clock0,
                       emergency_stop=run.emergency_stop, plant=run)


def _window_mean(x: np.ndarray, index: np.ndarray, ticks: int) -> np.ndarray:
    """Mean of x over [i - ticks/2, i + ticks/2) around each index (ends held): the cabinet's anti-alias average."""
    half = ticks // 2
    padded = np.concatenate([np.repeat(x[:1], half, axis=0), x, np.repeat(x[-1:], half, axis=0)])
    cumulative = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(padded, axis=0)])
    return (cumulative[index + ticks] - cumulative[index]) / ticks


def log_samples(run: MeasuredRun, rate_hz: float = SETPOINT_RATE_HZ) -> dict[str, np.ndarray]:
    """The log of a run at ``rate_hz``: t, q (sampled), tau (window mean), temperature (sampled)."""
    h = float(run.t[1] - run.t[0])
    ticks = int(round(1.0 / (rate_hz * h)))
    if abs(ticks * h * rate_hz - 1.0) > 1e-9:
        raise Rx90Error(f"the log rate {rate_hz:g} Hz must divide the velocity-loop rate {1 / h:g} Hz", field="rate")
    n = (run.t.size - 1) // ticks + 1
    index = np.arange(n) * ticks
    tau = _window_mean(run.tau, index, ticks)
    return {"t": run.t[index], "q": run.q[index], "tau": tau, "temperature": run.temperature[index]}


def ramped_sine_profile(t, *, length: float, speed: float, acceleration_time: float, start_time: float):
    """The cabinet's point-to-point profile: s(t), its rate and acceleration with ramped-sine start and stop.

    Acceleration phase tau in [0, T_a]: s'' = (V / T_a)(1 - cos(2 pi tau / T_a)) (zero acceleration
    and jerk at both ends; thesis fig 5.4b/c), then constant V, then the mirror image, ending after
    ``length`` at ``start_time + length / V + T_a``.
    """
    t = np.asarray(t, float)
    V, Ta, L = float(speed), float(acceleration_time), float(length)
    if V <= 0 or Ta <= 0 or L < V * Ta:
        raise Rx90Error(f"profile needs V, T_a > 0 and length >= V T_a, got {V:g}, {Ta:g}, {L:g}", field="profile")
    motion = L / V + Ta
    tau = np.clip(t - start_time, 0.0, motion)

    def rising(x):
        phase = 2.0 * math.pi * x / Ta
        return (V * (x**2 / (2.0 * Ta) + Ta * (np.cos(phase) - 1.0) / (4.0 * math.pi**2)),
                V * (x / Ta - np.sin(phase) / (2.0 * math.pi)), V / Ta * (1.0 - np.cos(phase)))

    s, sd, sdd = np.empty_like(tau), np.empty_like(tau), np.empty_like(tau)
    first, last = tau < Ta, tau > motion - Ta
    middle = ~(first | last)
    s[first], sd[first], sdd[first] = rising(tau[first])
    s[middle], sd[middle], sdd[middle] = V * (tau[middle] - 0.5 * Ta), V, 0.0
    back = motion - tau[last]
    rs, rsd, rsdd = rising(back)
    s[last], sd[last], sdd[last] = L - rs, rsd, -rsdd
    return s, sd, sdd


def _check_stop(run: MeasuredRun, what: str) -> None:
    if run.emergency_stop is not None:
        stop = run.emergency_stop
        raise Rx90Error(f"emergency stop during {what}: following error of joint {stop['joint']} over its limit "
                        f"at t = {stop['t']:.3f} s", field="following_error_limit")


# --------------------------------------------------------------------------------------------
# Stribeck plateaus (thesis 3.2.2, 3.53)


@dataclass(frozen=True)
class StribeckSettings:
    """Stribeck experiment settings (see the module docstring)."""

    velocities: int = 20
    v_min: float = 1e-3
    v_max: float = 4.5
    repeats: int = 3
    warmup_cycles: int = 5
    settle_s: float = 0.3
    window_s: float = 1.0
    min_window_s: float = 0.3
    min_acceleration_time_s: float = 0.1
    rest_s: float = 0.2
    groups: tuple[str, ...] | None = None  # e.g. ("joint1", "wrist"): only these (prefix match); None: all

    @classmethod
    def quick(cls, **overrides) -> "StribeckSettings":
        """For tests: 12 velocities, one series, one warm-up cycle, 0.6 s windows."""
        settings = cls(velocities=12, repeats=1, warmup_cycles=1, window_s=0.6)
        return replace(settings, **overrides)

    def check(self) -> "StribeckSettings":
        if self.velocities < 2 or self.repeats < 1 or self.warmup_cycles < 0:
            raise Rx90Error("need >= 2 velocities, >= 1 repeat and >= 0 warm-up cycles", field="velocities")
        if not (0 < self.v_min < self.v_max):
            raise Rx90Error(f"need 0 < v_min < v_max, got {self.v_min:g}, {self.v_max:g} rad/s", field="v_min")
        if self.window_s < self.min_window_s or self.min_window_s <= 0 or self.settle_s < 0:
            raise Rx90Error("need window_s >= min_window_s > 0 and settle_s >= 0", field="window_s")
        return self


@dataclass(frozen=True)
class PlateauGroup:
    """Joints moved together in a Stribeck run: direction d (q̇ = v d), centre pose, travel, limits."""

    name: str
    direction: np.ndarray
    centre: np.ndarray
    half_travel: float
    acceleration: float
    velocity_cap: float

    @property
    def joints(self) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.direction)]


@dataclass(frozen=True)
class Plateau:
    """Timing of one plateau run: velocity, acceleration time, window, length, reference."""

    velocity: float
    acceleration_time: float
    window: float
    length: float


def _on_grid(x: float, rounding=math.ceil) -> float:
    """``x`` [s] as a whole number of set-point periods (``rounding``: math.ceil, math.floor or round)."""
    n = x / SETPOINT_PERIOD
    return float(round(n) if abs(n - round(n)) < 1e-6 else rounding(n)) * SETPOINT_PERIOD


def _plateau(group: PlateauGroup, v: float, settings: StribeckSettings) -> Plateau:
    """Constant part: settle, window centred on the sweep centre, settle; L = v (T_acc + 2 settle + window).

    T_acc and the window are whole set-point periods (as settle and rest, see :func:`_plateau_reference`),
    so both windows start and end on a 250 Hz sample and the +v and -v windows' samples sit at the same
    positions (mirrored in time). Off the grid, the two windows' samples were shifted against each other
    by up to a period: on joint 3 (gravity slope ~60 N·m/rad about the base pose) that moved the windows'
    mean torques by +-0.06-0.08 N·m of odd, gravity-made "friction" at 0.6-1.2 rad/s (7-10 % of it).
    """
    t_acc = _on_grid(max(2.0 * v / group.acceleration, settings.min_acceleration_time_s))
    settle = _on_grid(settings.settle_s, round)
    available = (2.0 * group.half_travel - v * t_acc) / v - 2.0 * settle
    window = _on_grid(float(np.clip(available, settings.min_window_s, settings.window_s)), math.floor)
    window = max(window, _on_grid(settings.min_window_s))
    return Plateau(v, t_acc, window, v * (t_acc + 2.0 * settle + window))


def _plateau_reference(group: PlateauGroup, plateau: Plateau, settings: StribeckSettings):
    """250 Hz reference: rest, +v plateau, rest, -v plateau, rest; and the two windows [s]."""
    v, L, t_acc = plateau.velocity, plateau.length, plateau.acceleration_time
    move = L / v + t_acc
    rest, settle = _on_grid(settings.rest_s, round), _on_grid(settings.settle_s, round)
    start_forward = rest
    start_backward = rest + move + rest
    end = start_backward + move + 0.5 * rest
    n = int(math.ceil(end / SETPOINT_PERIOD)) + 1
    t = np.arange(n) * SETPOINT_PERIOD
    s_f, sd_f, _ = ramped_sine_profile(t, length=L, speed=v, acceleration_time=t_acc, start_time=start_forward)
    s_b, sd_b, _ = ramped_sine_profile(t, length=L, speed=v, acceleration_time=t_acc, start_time=start_backward)
    s = s_f - s_b - 0.5 * L
    sd = sd_f - sd_b
    q = group.centre + np.outer(s, group.direction)
    qd = np.outer(sd, group.direction)
    windows = []
    for start in (start_forward, start_backward):  # both windows cover the same positions
        w_start = start + t_acc + settle
        windows.append((w_start, w_start + plateau.window))
    return t, q, qd, windows


#: Warm-up cycles (thesis 3.7): amplitudes about the base pose [rad] and period [s].
_WARMUP_AMPLITUDE = (0.5 * math.pi, 0.8, -0.8, 0.5 * math.pi, 1.2, 0.5 * math.pi)
_WARMUP_PERIOD_S = 5.0


def _warmup(virtual: VirtualRobot, centre: np.ndarray, settings: StribeckSettings, seed: int, counter: list) -> float:
    """The warm-up cycles; returns the simulated time [s]."""
    simulated = 0.0
    amplitude = np.asarray(_WARMUP_AMPLITUDE)
    for _ in range(settings.warmup_cycles):
        t = np.arange(int(round(_WARMUP_PERIOD_S / SETPOINT_PERIOD)) + 1) * SETPOINT_PERIOD
        phase = 2.0 * math.pi * t / _WARMUP_PERIOD_S
        q = centre + np.outer(0.5 * (1.0 - np.cos(phase)), amplitude)
        qd = np.outer(0.5 * np.sin(phase) * 2.0 * math.pi / _WARMUP_PERIOD_S, amplitude)
        run = run_reference(virtual, t_ref=t, q_ref=q, qd_ref=qd, seed=_seed(seed, counter[0]))
        counter[0] += 1
        simulated += float(t[-1])
        _check_stop(run, "the warm-up")
    return simulated


def _window_torque(tau: np.ndarray, path: np.ndarray) -> tuple[float, float]:
    """A window's torque at the sweep centre and its samples' spread about the window's trend.

    ``tau`` (n,) the window's 250 Hz torques [N·m], ``path`` (n,) the measured positions along the
    sweep from the centre [rad]. Straight-line least squares tau = a + b path: ``a`` (the torque at the
    centre; the window mean where the samples sit symmetrically about it) and the residuals' sample std
    (n - 2). The line takes out the gravity and spring slope across the window (joint 3 about the base
    pose: ~60 N·m/rad, 6 N·m of spread over a 0.2 rad window) where the +v and -v windows' measured
    positions are not mirror images (the position loop leads or lags the reference by ~0.1 mrad at
    1 rad/s: 0.007 N·m of odd gravity on joint 3).
    """
    A = np.column_stack([np.ones_like(path), path])
    coef, *_ = np.linalg.lstsq(A, tau, rcond=None)
    residual = tau - A @ coef
    return float(coef[0]), float(np.sqrt(residual @ residual / max(tau.size - 2, 1)))


@dataclass
class StribeckMeasurement:
    """The plateau table (stribeck/1 rows) and what the experiment did."""

    table: pd.DataFrame
    base_pose: np.ndarray
    groups: list[PlateauGroup]
    settings: StribeckSettings
    simulated_s: float
    ended: dict = field(default_factory=dict)  # group -> fastest plateau reached and why the series ended there


#: fit-friction's rule (rx90.model.friction.fit): at least this many plateaus at or above this velocity
FAST_PLATEAUS = 2
FAST_VELOCITY = 0.5  # rad/s
#: where a series ends at a limit, plateaus tried between the last reached and the failed one, as
#: fractions of the way in log v, fastest first
FILL_FRACTIONS = (2.0 / 3.0, 1.0 / 3.0)


def run_stribeck(virtual: VirtualRobot, *, centre: np.ndarray, groups: list[PlateauGroup],
                 settings: StribeckSettings | None = None, seed: int = 0, progress=None) -> StribeckMeasurement:
    """Stribeck plateaus per joint and the wrist combinations of thesis (3.53), after a warm-up.

    ``centre`` (the base pose) and ``groups`` (directions, travel, acceleration, velocity caps) are
    planned with the data sheet's model by the measure stage.
    """
    settings = (settings or StribeckSettings()).check()
    centre = np.asarray(centre, float)
    if settings.groups is not None:
        groups = [g for g in groups if any(g.name.startswith(prefix) for prefix in settings.groups)]
        if not groups:
            raise Rx90Error(f"no plateau group matches {settings.groups}", field="groups")
    counter = [0]
    simulated = _warmup(virtual, centre, settings, seed, counter)
    rows = []
    i_max = np.asarray(virtual.robot.cabinet.max_current, float)
    # the fastest plateau each group reached: a plateau at which a drive reaches its current limit or the
    # cabinet stops on its following error (this arm's friction or inertia above the data sheet's) ends
    # the group's series there, in every repeat, as an engineer would stop before the drive's limit
    reached = {g.name: math.inf for g in groups}
    stopped: dict[str, str] = {}
    # and, as the engineer would, plateaus filled in between the last one reached and the one that failed
    # (FILL_FRACTIONS of the way in log v, the fastest that holds first) so that the series keeps
    # FAST_PLATEAUS plateaus at or above FAST_VELOCITY to fix the viscous part (fit-friction's rule)
    filled: dict[str, list[float]] = {g.name: [] for g in groups}

    def plateau_rows(group, v, repeat) -> tuple | None:
        """Run one plateau and append its rows (None); when a drive's limit or a stop ends it, nothing is
        appended and (why, the run, the saturated drives) comes back."""
        nonlocal simulated
        plateau = _plateau(group, float(v), settings)
        t, q, qd, windows = _plateau_reference(group, plateau, settings)
        run = run_reference(virtual, t_ref=t, q_ref=q, qd_ref=qd, seed=_seed(seed, counter[0]))
        counter[0] += 1
        simulated += float(t[-1])
        saturated = np.flatnonzero(np.abs(run.plant.command).max(axis=0) >= i_max * (1.0 - 1e-9))
        if run.emergency_stop is not None or saturated.size:
            return (f"drive {int(saturated[0]) + 1} at its current limit" if saturated.size
                    else f"following-error stop of joint {run.emergency_stop['joint']}"), run, saturated
        log = log_samples(run)
        inside = [(log["t"] >= w0 - 1e-9) & (log["t"] <= w1 + 1e-9) for w0, w1 in windows]
        path = (log["q"] - group.centre) @ group.direction / float(group.direction @ group.direction)
        for j in group.joints:
            fits = [_window_torque(log["tau"][rows_in, j], path[rows_in]) for rows_in in inside]
            means = [mean for mean, _ in fits]
            offset = 0.5 * (means[0] + means[1])  # gravity, spring, ripple: same in both directions
            for sign, rows_in, (mean, spread) in zip((1.0, -1.0), inside, fits):
                rows.append({
                    "joint": j + 1,
                    "qd": sign * v * group.direction[j],
                    "tau": mean - offset,
                    "qd5": sign * v * group.direction[4],
                    "qd6": sign * v * group.direction[5],
                    "repeat": repeat,
                    "tau_std": spread,
                    "temperature": float(np.mean(log["temperature"][rows_in, j])),
                })
        if progress is not None:
            progress(f"repeat {repeat + 1}/{settings.repeats} {group.name} {v:.4g} rad/s")
        return None

    for repeat in range(settings.repeats):
        for group in groups:
            velocities = np.geomspace(settings.v_min, group.velocity_cap, settings.velocities)
            planned = sorted([float(v) for v in velocities if v <= reached[group.name] * (1.0 + 1e-9)]
                             + filled[group.name])
            for v in planned:
                failed = plateau_rows(group, v, repeat)
                if failed is None:
                    continue
                why, run, saturated = failed
                if v == velocities[0]:
                    _check_stop(run, f"the {group.name} plateau at {v:.4g} rad/s")
                    raise Rx90Error(f"the {group.name} plateau at {v:.4g} rad/s: drive {int(saturated[0]) + 1} "
                                    "reached its current limit at the slowest plateau", field="v_min")
                stopped[group.name] = why
                below = [u for u in planned if u < v]
                reached[group.name] = float(below[-1])
                if repeat == 0:
                    fast = sum(u >= FAST_VELOCITY for u in below)
                    for fraction in FILL_FRACTIONS:
                        if fast >= FAST_PLATEAUS:
                            break
                        u = float(below[-1] * (v / below[-1]) ** fraction)
                        if u < FAST_VELOCITY or plateau_rows(group, u, repeat) is not None:
                            continue
                        filled[group.name].append(u)
                        reached[group.name] = max(reached[group.name], u)
                        fast += 1
                break
    table = pd.DataFrame(rows, columns=["joint", "qd", "tau", "qd5", "qd6", "repeat", "tau_std", "temperature"])
    table["joint"] = table["joint"].astype(np.int64)
    table["repeat"] = table["repeat"].astype(np.int64)
    return StribeckMeasurement(table, centre, groups, settings, simulated,
                               ended={name: {"fastest_rad_s": reached[name], "why": why} for name, why in stopped.items()})


# --------------------------------------------------------------------------------------------
# excitation (thesis 4.4.2)


#: Default excitation: base pulsation pi/4 rad/s (8 s period, thesis 4.4.1), 5 harmonics.
DEFAULT_OMEGA0 = math.pi / 4.0
DEFAULT_HARMONICS = 5
DEFAULT_PERIODS = 4
#: Default offset pose [rad]: upper arm 0.2 rad forward, elbow bent 1 rad, wrist away from q5 = 0.
DEFAULT_OFFSET = (0.0, 0.2, 1.0, 0.0, 0.8, 0.0)
#: Default peak deviation from the offset per joint [rad].
DEFAULT_AMPLITUDE = (0.9, 0.45, 0.5, 1.2, 0.7, 1.5)
DEFAULT_SEED = 4412  # fixed: the default trajectory is part of the documented procedure


@dataclass(frozen=True)
class ExcitationReference:
    """A periodic excitation reference at 250 Hz over ``n_periods`` periods (with fade-in/out).

    ``t`` (N,) [s] from 0; ``q``, ``qd`` (N, 6) [rad, rad/s]; ``period`` [s]; ``fourier``:
    {"omega0", "harmonics", "coefficients"} for the measurement's metadata; ``source``.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    period: float
    n_periods: int
    fourier: dict
    source: str

    @classmethod
    def from_table(cls, df: pd.DataFrame, extra: dict, source: str = TRAJECTORY.id) -> "ExcitationReference":
        """From a trajectory/1 table (t, q1..6, qd1..6 at 250 Hz) and its provenance extra metadata."""
        t = df["t"].to_numpy(float)
        if t.size < 3:
            raise Rx90Error(f"only {t.size} set-points", file=source, field="t")
        if np.max(np.abs(np.diff(t) - SETPOINT_PERIOD)) > 1e-6:
            raise Rx90Error(f"set-points must be uniform at {SETPOINT_RATE_HZ:g} Hz (the controller's rate)",
                            file=source, field="t")
        omega0 = extra.get("omega0", (extra.get("fourier") or {}).get("omega0"))
        period = extra.get("period", None if omega0 is None else 2 * math.pi / float(omega0))
        if period is None:
            raise Rx90Error("not a periodic excitation trajectory: no period or omega0 in the metadata",
                            file=source, field="rx90.extra")
        period = float(period)
        duration = float(t[-1] - t[0])
        n_periods = int(extra.get("n_periods", round(duration / period)))
        if n_periods < 1 or duration < n_periods * period - 1e-6:
            raise Rx90Error(f"trajectory of {duration:.3f} s is shorter than {n_periods} periods of {period:.3f} s",
                            file=source, field="t")
        harmonics = extra.get("harmonics", (extra.get("fourier") or {}).get("harmonics"))
        coefficients = {k: v for k, v in (extra.get("fourier") or {}).items() if k not in ("omega0", "harmonics")}
        fourier = {"omega0": float(omega0) if omega0 is not None else 2 * math.pi / period,
                   "harmonics": None if harmonics is None else int(harmonics), "coefficients": coefficients}
        qd_columns = [f"qd{j}" for j in range(1, 7)]
        qd = df[qd_columns].to_numpy(float) if all(c in df.columns for c in qd_columns) else None
        q = df[Q].to_numpy(float)
        if qd is None:
            qd = np.gradient(q, t, axis=0)
        return cls(t - t[0], q, qd, period, n_periods, fourier, source)

    def slowed(self, factor: float) -> "ExcitationReference":
        """This reference run ``factor`` (>= 1) times slower: q'(t) = q(t / factor) on the 250 Hz grid
        (cubic Hermite on the set-points and their rates), qd' = qd / factor, the period x factor and
        omega0 / factor (the Fourier coefficients, functions of the phase, unchanged). Speeds fall by
        the factor, accelerations by its square: the inertial torque with them, gravity not."""
        factor = float(factor)
        if not (np.isfinite(factor) and factor >= 1.0):
            raise Rx90Error(f"an excitation can be slowed by a factor >= 1, got {factor}", field="slowed")
        if factor == 1.0:
            return self
        from scipy.interpolate import CubicHermiteSpline

        n = int(round(self.n_periods * self.period * factor / SETPOINT_PERIOD)) + 1
        t = np.arange(n) * SETPOINT_PERIOD
        spline = CubicHermiteSpline(self.t, self.q, self.qd, axis=0)
        phase = np.minimum(t / factor, self.t[-1])
        fourier = dict(self.fourier)
        if fourier.get("omega0") is not None:
            fourier["omega0"] = float(fourier["omega0"]) / factor
        fourier["slowed"] = factor
        return ExcitationReference(t, spline(phase), spline(phase, 1) / factor, self.period * factor, self.n_periods,
                                   fourier, f"{self.source}, slowed x{factor:.4g}")

    @classmethod
    def default(cls, config: RobotConfig) -> "ExcitationReference":
        """The documented default: a faded Fourier trajectory (thesis 4.75), 5 harmonics, 8 s period.

        q_j = q0_j + w(t) sum_l (a_jl sin(l w0 t) + b_jl cos(l w0 t) - b_jl), coefficients drawn
        once with a fixed seed (``DEFAULT_SEED``), ~1/l, scaled per joint to the peak deviation
        ``DEFAULT_AMPLITUDE`` and to at most half the velocity and acceleration limits; the
        window w rises over the first period and falls over the last (septic smoothstep), so the
        run starts and ends at rest at q0.
        """
        rng = np.random.default_rng(DEFAULT_SEED)
        h = DEFAULT_HARMONICS
        harmonic = np.arange(1, h + 1)
        a = rng.standard_normal((N_JOINTS, h)) / harmonic
        b = rng.standard_normal((N_JOINTS, h)) / harmonic
        omega0 = DEFAULT_OMEGA0
        period = 2 * math.pi / omega0
        lim = config.limits
        t_one = np.arange(int(round(period / SETPOINT_PERIOD))) * SETPOINT_PERIOD
        d, dd, ddd = _fourier(t_one, a, b, omega0)
        scale = np.asarray(DEFAULT_AMPLITUDE) / np.abs(d).max(axis=0)
        scale = np.minimum(scale, 0.5 * np.asarray(lim.qd_max) / np.abs(dd).max(axis=0))
        scale = np.minimum(scale, 0.5 * np.asarray(lim.qdd_max) / np.abs(ddd).max(axis=0))
        a, b = a * scale[:, None], b * scale[:, None]
        n = int(round(DEFAULT_PERIODS * period / SETPOINT_PERIOD)) + 1
        t = np.arange(n) * SETPOINT_PERIOD
        d, dd, _ = _fourier(t, a, b, omega0)
        w, dw = _fade(t, period, DEFAULT_PERIODS)
        q0 = np.asarray(DEFAULT_OFFSET, float)
        q = q0 + w[:, None] * d
        qd = w[:, None] * dd + dw[:, None] * d
        fourier = {"omega0": omega0, "harmonics": h, "coefficients": {
            "offset": q0.tolist(), "sine": a.tolist(), "cosine": b.tolist(),
            "form": "q = q0 + w(t) sum_l (sine sin(l omega0 t) + cosine (cos(l omega0 t) - 1)), "
                    "w: septic smoothstep over the first and last period"}}
        return cls(t, q, qd, period, DEFAULT_PERIODS, fourier, "default")


def _fourier(t, a, b, omega0):
    """Deviation d = sum a sin + b (cos - 1), its first two time derivatives."""
    harmonic = np.arange(1, a.shape[1] + 1)
    angle = np.outer(t, harmonic * omega0)
    s, c = np.sin(angle), np.cos(angle)
    w = harmonic * omega0
    d = s @ a.T + (c - 1.0) @ b.T
    dd = c @ (a * w).T - s @ (b * w).T
    ddd = -s @ (a * w**2).T - c @ (b * w**2).T
    return d, dd, ddd


def _fade(t, period, n_periods):
    """Window rising over the first period and falling over the last, septic smoothstep, and its rate."""

    def smooth(x):
        x = np.clip(x, 0.0, 1.0)
        return x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3), 140 * x**3 * (1 - x) ** 3

    rise, drise = smooth(t / period)
    fall, dfall = smooth((n_periods * period - t) / period)
    w = np.minimum(rise, fall)
    dw = np.where(t > 0.5 * n_periods * period, -dfall, drise) / period
    return w, dw


@dataclass
class ExcitationMeasurement:
    """measurement/1 rows of an excitation experiment and its metadata."""

    table: pd.DataFrame
    meta: dict
    simulated_s: float


#: [est] An excitation the robot cannot follow (the cabinet's emergency stop) is run this much slower, at
#: most EXCITATION_SLOW_TRIES times (x1.25 .. x1.95: speeds to 51 %, accelerations to 26 %): a drawn
#: robot (diagnosis study seed 64187256, run 4: robot 247623626) held joint 3 at its current limit for
#: 0.3 s of the default trajectory and stopped on its following error at t = 13.263 s; at x1.25 its
#: peak is 98.5 % of T_max.
EXCITATION_SLOW_STEP = 1.25
EXCITATION_SLOW_TRIES = 3


def run_excitation(virtual: VirtualRobot, reference: ExcitationReference, *, repeats: int = 8, seed: int = 0,
                   progress=None, slowed: float | None = None) -> ExcitationMeasurement:
    """Run the excitation reference ``repeats`` times (thesis 4.4.2: 4 periods, 8 repeats), fitted to the
    robot: ``slowed`` None runs it as designed and, where the robot cannot follow it (an emergency
    stop), again :data:`EXCITATION_SLOW_STEP` times slower, up to :data:`EXCITATION_SLOW_TRIES` times
    (on the same robot, its clock and thermal state going on, as a real arm's would); a factor runs it
    that much slower, once (:meth:`ExcitationReference.slowed`). meta ``slowed`` the factor run,
    ``stops`` the attempts that stopped.

    Each repeat starts from rest at the reference's first set-point; repeats follow each other
    on one clock (``t`` continues), the thermal state carries over. Rows: the 250 Hz log from
    t = 0 up to (not including) n_periods x period, ``period`` = floor(t / period).
    """
    if repeats < 1:
        raise Rx90Error(f"need at least one repeat, got {repeats}", field="repeats")
    factors = [float(slowed)] if slowed is not None else [EXCITATION_SLOW_STEP**k for k in range(EXCITATION_SLOW_TRIES + 1)]
    stops = []
    for k, factor in enumerate(factors):
        try:
            result = _run_excitation(virtual, reference.slowed(factor), repeats, seed, progress)
            break
        except Rx90Error as exc:
            if exc.field != "following_error_limit" or k + 1 == len(factors):
                if stops:
                    raise Rx90Error(f"{exc.message} (slowed x{factor:.3g}, after {'; '.join(stops)})",
                                    field=exc.field) from None
                raise
            stops.append(f"x{factor:.3g}: {exc.message}")
            if progress is not None:
                progress(f"the robot cannot follow the excitation at x{factor:.3g} ({exc.message}); "
                         f"slowing it x{EXCITATION_SLOW_STEP:g}")
    result.meta.update(slowed=factor, stops=stops)
    return result


def _run_excitation(virtual: VirtualRobot, reference: ExcitationReference, repeats: int, seed: int,
                    progress) -> ExcitationMeasurement:
    """:func:`run_excitation` of ``reference`` as given."""
    n_keep = int(round(reference.n_periods * reference.period / SETPOINT_PERIOD))
    frames = []
    clock = 0.0
    for r in range(repeats):
        run = run_reference(virtual, t_ref=reference.t, q_ref=reference.q, qd_ref=reference.qd, seed=_seed(seed, r))
        _check_stop(run, f"excitation repeat {r}")
        log = log_samples(run)
        keep = slice(0, min(n_keep, log["t"].size))
        t = log["t"][keep]
        frame = {"t": clock + t}
        frame.update({name: log["q"][keep, j] for j, name in enumerate(Q)})
        frame.update({name: log["tau"][keep, j] for j, name in enumerate(TAU)})
        qr = reference.q[: t.size]
        frame.update({name: qr[:, j] for j, name in enumerate(QR)})
        frame["period"] = np.minimum(np.floor(t / reference.period + 1e-9), reference.n_periods - 1).astype(np.int64)
        frame["repeat"] = np.full(t.size, r, np.int64)
        frame.update({name: log["temperature"][keep, j] for j, name in enumerate(TEMPERATURE)})
        frames.append(pd.DataFrame(frame))
        clock += n_keep * SETPOINT_PERIOD
        if progress is not None:
            progress(f"repeat {r + 1}/{repeats}")
    table = pd.concat(frames, ignore_index=True)
    meta = {
        "experiment": "excitation",
        "sample_rate_hz": SETPOINT_RATE_HZ,
        "period_s": reference.period,
        "n_periods": reference.n_periods,
        "n_repeats": repeats,
        "fourier": reference.fourier,
        "trajectory": reference.source,
    }
    return ExcitationMeasurement(table, meta, float(repeats * reference.t[-1]))


# --------------------------------------------------------------------------------------------
# point-to-point moves (a production-like, non-periodic log)


@dataclass(frozen=True)
class PointToPointSettings:
    """Synchronous joint moves between drawn poses with standstills between them, as a robot program of
    PTP moves logs: a non-periodic record (no period, no repeat) for identification from ordinary
    motion. ``moves`` moves between poses drawn (seeded, by the ``measure`` stage with the data
    sheet's model) within ``span`` of each joint's range about the excitation's offset pose; every joint reaches at most ``speed_fraction`` of its q̇_max and
    ``acceleration_fraction`` of its q̈_max (the data sheet's limits: the slowest joint sets the
    move's duration, all joints start and stop together); ``hold_s`` at rest after each move."""

    moves: int = 16
    span: float = 0.45
    speed_fraction: float = 0.5
    acceleration_fraction: float = 0.35
    hold_s: float = 0.6

    def check(self) -> None:
        if self.moves < 1:
            raise Rx90Error(f"need at least one move, got {self.moves}", field="moves")
        for name in ("span", "speed_fraction", "acceleration_fraction"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise Rx90Error(f"{name} must be in (0, 1], got {value:g}", field=name)
        if self.hold_s < 0:
            raise Rx90Error(f"hold_s must be >= 0, got {self.hold_s:g}", field="hold_s")


def point_to_point_reference(virtual: VirtualRobot, settings: PointToPointSettings, poses: np.ndarray):
    """The 250 Hz set-points (t, q, qd) of the moves through ``poses`` ((moves + 1, 6) [rad], the first
    the start at rest; planned by the ``measure`` stage with the data sheet's model)."""
    settings.check()
    limits = virtual.config.limits
    qd_max = settings.speed_fraction * np.asarray(limits.qd_max, float)
    qdd_max = settings.acceleration_fraction * np.asarray(limits.qdd_max, float)
    poses = np.asarray(poses, float)
    centre = poses[0]
    pieces_q, pieces_qd = [], []
    for a, b in zip(poses[:-1], poses[1:]):
        d = b - a
        # ramped sine (peak acceleration 2 V / T_a): per joint the shortest V, T_a within its limits
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.min(np.where(np.abs(d) > 0, qd_max / np.abs(d), np.inf))  # unit-length speed [1/s]
            ta = np.max(np.where(np.abs(d) > 0, 2.0 * v * np.abs(d) / qdd_max, 0.0))
        ta = max(ta, 0.1)
        v = min(v, 1.0 / ta)  # the profile needs length >= V T_a
        duration = 1.0 / v + ta + settings.hold_s
        t = np.arange(int(round(duration / SETPOINT_PERIOD))) * SETPOINT_PERIOD
        s, sd, _ = ramped_sine_profile(t, length=1.0, speed=v, acceleration_time=ta, start_time=0.0)
        pieces_q.append(a + np.outer(s, d))
        pieces_qd.append(np.outer(sd, d))
    q = np.vstack([np.tile(centre, (int(round(settings.hold_s / SETPOINT_PERIOD)), 1)), *pieces_q])
    qd = np.vstack([np.zeros((int(round(settings.hold_s / SETPOINT_PERIOD)), N_JOINTS)), *pieces_qd])
    t = np.arange(q.shape[0]) * SETPOINT_PERIOD
    return t, q, qd, np.array(poses)


@dataclass
class PointToPointMeasurement:
    table: pd.DataFrame
    meta: dict
    simulated_s: float


def run_point_to_point(virtual: VirtualRobot, settings: PointToPointSettings, poses: np.ndarray, *,
                       seed: int = 0) -> PointToPointMeasurement:
    """The moves through ``poses`` from rest, logged at 250 Hz: t, q1..6, tau1..6, qr1..6 (set-points),
    temperature1..6; no period or repeat column (the record is not periodic)."""
    t_ref, q_ref, qd_ref, poses = point_to_point_reference(virtual, settings, poses)
    run = run_reference(virtual, t_ref=t_ref, q_ref=q_ref, qd_ref=qd_ref, seed=_seed(seed, 0))
    _check_stop(run, "point-to-point moves")
    log = log_samples(run)
    n = min(log["t"].size, t_ref.size)
    frame = {"t": log["t"][:n]}
    frame.update({name: log["q"][:n, j] for j, name in enumerate(Q)})
    frame.update({name: log["tau"][:n, j] for j, name in enumerate(TAU)})
    frame.update({name: q_ref[:n, j] for j, name in enumerate(QR)})
    frame.update({name: log["temperature"][:n, j] for j, name in enumerate(TEMPERATURE)})
    meta = {"experiment": "point_to_point", "sample_rate_hz": SETPOINT_RATE_HZ, "moves": settings.moves,
            "poses_rad": poses.tolist(), "hold_s": settings.hold_s}
    return PointToPointMeasurement(pd.DataFrame(frame), meta, float(t_ref[-1]))


# --------------------------------------------------------------------------------------------
# seam (thesis 5.4, 5.5)


@dataclass
class SeamMeasurement:
    table: pd.DataFrame
    meta: dict
    emergency_stop: dict | None
    simulated_s: float
    link_angles: np.ndarray | None = None  # the true link angles at the log's instants (truth, not in the table)


@dataclass(frozen=True)
class SeamPlan:
    """A seam as the cabinet receives it: 250 Hz joint set-points and the path they were made from.

    ``t`` (n,) [s], ``q_ref``/``qd_ref`` (n, 6) [rad, rad/s] (the data sheet's inverse kinematics,
    computed by the measure stage), ``reference_point`` (n, 3) world focal point [m],
    ``R_world_seam`` (n, 3, 3) seam frames, ``distance`` (n,) [m], ``meta`` (seam name, speed,
    radius, orientation, tolerance), ``controller_fk``: the cabinet's forward kinematics (link
    angles (N, 6) -> focal points (N, 3) [m], the data sheet's), used for the measured TCP.
    """

    t: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    reference_point: np.ndarray
    R_world_seam: np.ndarray
    distance: np.ndarray
    meta: dict
    controller_fk: Callable[[np.ndarray], np.ndarray] = field(repr=False)


def run_seam(virtual: VirtualRobot, plan: SeamPlan, *, seed: int = 0) -> SeamMeasurement:
    """Weld a seam on the virtual robot: measurement/1 rows plus the measured TCP path.

    ``tcp_x..z``/``path_error_x..z``: what the robot's own sensors say, the data sheet's forward
    kinematics of the resolver angles against that of the commanded set-points (seam frame: x along
    the travel, y lateral, z along the beam; for the seam's own joint path that is the seam's
    reference point, for a compensated program the point it commands); ``tracker_x..z``/
    ``tracker_error_x..z``: the focal point an external tracker would see against the seam's
    reference point: this robot's own kinematics (:meth:`Plant.tcp_positions`, the MuJoCo arm built
    from the drawn robot's description, kinematic errors included) at its true link angles
    (transmission deflection included). An emergency stop ends the table at the stop and is
    reported in the metadata.
    """
    run = run_reference(virtual, t_ref=plan.t, q_ref=plan.q_ref, qd_ref=plan.qd_ref, seed=_seed(seed, 0))
    log = log_samples(run)
    n = log["t"].size
    ticks = int(round(1.0 / (SETPOINT_RATE_HZ * (run.t[1] - run.t[0]))))
    q_true = run.plant.q[np.arange(n) * ticks]
    frame = {"t": log["t"]}
    frame.update({name: log["q"][:, j] for j, name in enumerate(Q)})
    frame.update({name: log["tau"][:, j] for j, name in enumerate(TAU)})
    frame.update({name: plan.q_ref[:n, j] for j, name in enumerate(QR)})
    frame.update({name: log["temperature"][:, j] for j, name in enumerate(TEMPERATURE)})
    reference_point = plan.reference_point[:n]
    R = plan.R_world_seam[:n]
    tcp = np.asarray(plan.controller_fk(log["q"]), float)
    commanded = np.asarray(plan.controller_fk(plan.q_ref[:n]), float)
    tracker = virtual.plant.tcp_positions(q_true)
    error = np.einsum("nji,nj->ni", R, tcp - commanded)
    tracker_error = np.einsum("nji,nj->ni", R, tracker - reference_point)
    frame["distance"] = plan.distance[:n]
    for i, axis in enumerate("xyz"):
        frame[f"tcp_{axis}"] = tcp[:, i]
    for i, axis in enumerate("xyz"):
        frame[f"path_error_{axis}"] = error[:, i]
    for i, axis in enumerate("xyz"):
        frame[f"tracker_{axis}"] = tracker[:, i]
    for i, axis in enumerate("xyz"):
        frame[f"tracker_error_{axis}"] = tracker_error[:, i]
    frame["repeat"] = np.zeros(n, np.int64)
    table = pd.DataFrame(frame)
    meta = {
        "experiment": "seam",
        "sample_rate_hz": SETPOINT_RATE_HZ,
        **plan.meta,
        "emergency_stop": run.emergency_stop,
        "columns": {"tcp_x..z": "data-sheet fk(q) of the measured (resolver) joint angles, world frame [m]",
                    "path_error_x..z": "measured minus commanded focal point (data-sheet fk of the set-points) "
                                       "in the seam frame [m]",
                    "tracker_x..z": "focal point seen by an external tracker (the real arm), world frame [m]",
                    "tracker_error_x..z": "tracker minus reference focal point in the seam frame [m]",
                    "distance": "travelled reference path length [m]"},
    }
    return SeamMeasurement(table, meta, run.emergency_stop, float(run.t[-1]), link_angles=q_true)


# --------------------------------------------------------------------------------------------
# impact (tap) test: joint flexibility (fitted by rx90 fit-flexibility)

TAP_RATE_HZ = 2000.0
#: [est] held poses [rad]: the candle and a welding pose in front of the robot (forearm forward).
TAP_POSES = (np.zeros(N_JOINTS), np.radians([0.0, 30.0, 100.0, 0.0, 50.0, 0.0]))
TAP_DIRECTIONS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
ACC = [f"acc_{axis}" for axis in "xyz"]


@dataclass(frozen=True)
class TapSettings:
    """The impact test: poses, struck world axes, the blow and the record.

    ``peak_force`` [N] and ``pulse_s`` of a half-sine blow (a rubber-tipped 1 kg hammer: about
    4 ms, content to about 250 Hz); ``pre_s`` before and ``record_s`` after the blow; sensor noise
    [est]: accelerometer 0.01 m/s² rms per sample (a 100 mV/g ICP sensor), load cell 0.3 N rms. A
    blow under which a drive reaches its current limit is struck again with the force x ``lower_by``,
    up to ``attempts`` blows (the last one is kept; its taps entry lists the drives still at the limit).
    """

    poses: tuple = TAP_POSES
    directions: tuple = ("x", "y", "z")
    peak_force: float = 150.0
    pulse_s: float = 0.004
    pre_s: float = 0.2
    record_s: float = 2.3
    accelerometer_noise: float = 0.01
    force_noise: float = 0.3
    attempts: int = 4
    lower_by: float = 0.6

    def quick(self) -> "TapSettings":
        """One pose, two axes, shorter records (tests): the lateral blow (y) rings joints 1 and 4,
        the vertical one (z) joints 2 and 3."""
        return replace(self, poses=self.poses[1:], directions=("y", "z"), record_s=1.6)


@dataclass
class TapMeasurement:
    table: pd.DataFrame
    meta: dict
    simulated_s: float


def hammer_blow(settings: TapSettings, t: np.ndarray, peak_force: float | None = None) -> np.ndarray:
    """The half-sine force of the blow at times ``t`` [s] from the record's start [N] (peak
    ``peak_force``, default the settings')."""
    peak = settings.peak_force if peak_force is None else float(peak_force)
    u = (t - settings.pre_s) / settings.pulse_s
    return np.where((u >= 0) & (u <= 1), peak * np.sin(np.pi * np.clip(u, 0.0, 1.0)), 0.0)


def _centred_mean(x: np.ndarray, rate_in: float, rate_out: float, n: int) -> np.ndarray:
    """x at rate_in averaged over each 1/rate_out window centred on the output instants, n outputs."""
    ticks = int(round(rate_in / rate_out))
    index = np.clip(np.arange(n) * ticks, 0, x.shape[0] - 1)
    if ticks <= 1:
        return x[index]
    return _window_mean(x, index, ticks)


def run_tap(virtual: VirtualRobot, settings: TapSettings = TapSettings(), *, seed: int = 0, progress=None) -> TapMeasurement:
    """Strike the held welding head along world axes and log hammer, accelerometer, resolvers, currents.

    Per pose and axis one record (``repeat``): the controller holds the pose (a constant
    reference), the blow F(t) d acts at the focal point of the MuJoCo arm (an applied force on the
    head's body) together with the hidden effects; logged at 2 kHz: ``force`` [N] (the hammer's
    load cell), ``acc_x..z`` [m/s²] (MuJoCo's accelerometer at the focal point, tool axes,
    specific force), q1..q6 (resolvers), tau1..tau6 (currents, 0.5 ms centred average), qr1..qr6.
    The virtual robot must be built with ``accelerometer=True``.
    """
    for name in settings.directions:
        if name not in TAP_DIRECTIONS:
            raise Rx90Error(f"unknown tap direction {name!r}; expected x, y or z", field="directions")
    if virtual.plant.arm.model.nsensordata < 3:
        raise Rx90Error("the tap test needs the head accelerometer: VirtualRobot(..., accelerometer=True)")
    rate = TAP_RATE_HZ
    n = int(round((settings.pre_s + settings.record_s) * rate)) + 1
    t_log = np.arange(n) / rate
    duration = float(t_log[-1])
    t_ref = np.arange(int(math.ceil(duration * SETPOINT_RATE_HZ)) + 2) / SETPOINT_RATE_HZ
    tick_rate = virtual.robot.cabinet.velocity_rate_hz
    i_max = np.asarray(virtual.robot.cabinet.max_current, float)
    frames, taps, index = [], [], 0
    clock = 0.0
    for p, pose in enumerate(settings.poses):
        pose = np.asarray(pose, float)
        q_ref = np.broadcast_to(pose, (t_ref.size, N_JOINTS)).copy()
        for name in settings.directions:
            direction = np.asarray(TAP_DIRECTIONS[name])
            t_fine = np.arange(int(round(duration * tick_rate)) + 1) / tick_rate
            # a blow under which a drive reaches its current limit rings a clipped, nonlinear loop: the
            # engineer strikes again softer (x lower_by, up to ``attempts`` blows) and logs the force used
            peak = settings.peak_force
            for attempt in range(settings.attempts):
                blow = np.outer(hammer_blow(settings, t_fine, peak), direction)
                run = run_reference(virtual, t_ref=t_ref, q_ref=q_ref, duration=duration, seed=_seed(seed, index),
                                    blow=blow)
                _check_stop(run, f"tap {index}")
                saturated = np.abs(run.plant.command).max(axis=0) >= i_max * (1.0 - 1e-9)
                if not saturated.any() or attempt == settings.attempts - 1:
                    break
                peak *= settings.lower_by
            rng = np.random.default_rng(_seed(seed, 1000 + index))
            acc = _centred_mean(run.plant.accelerometer[:, :3], tick_rate, rate, n)
            acc = acc + rng.standard_normal(acc.shape) * settings.accelerometer_noise
            force = hammer_blow(settings, t_log, peak) + rng.standard_normal(n) * settings.force_noise
            q = run.q[np.clip(np.arange(n) * int(round(tick_rate / rate)), 0, run.q.shape[0] - 1)]
            tau = _centred_mean(run.tau, tick_rate, rate, n)
            frame = {"t": clock + t_log}
            frame.update({c: q[:, j] for j, c in enumerate(Q)})
            frame.update({c: tau[:, j] for j, c in enumerate(TAU)})
            frame.update({c: np.full(n, pose[j]) for j, c in enumerate(QR)})
            frame["force"] = force
            frame.update({c: acc[:, k] for k, c in enumerate(ACC)})
            frame["repeat"] = np.full(n, index, np.int64)
            frames.append(pd.DataFrame(frame))
            taps.append({"repeat": index, "pose": p, "direction": name, "direction_world": direction.tolist(),
                         "q_pose_rad": pose.tolist(), "peak_force_N": float(peak),
                         "drives_at_current_limit": [int(j) + 1 for j in np.flatnonzero(saturated)]})
            clock += duration + 1.0 / rate
            index += 1
            if progress is not None:
                progress(f"tap {index}/{len(settings.poses) * len(settings.directions)}")
    meta = {
        "experiment": "tap",
        "sample_rate_hz": rate,
        "taps": taps,
        "hammer": {"peak_force_N": settings.peak_force, "pulse_s": settings.pulse_s, "pre_s": settings.pre_s},
        "columns": {"force": "hammer load cell, along the struck world axis [N]",
                    "acc_x..z": "head accelerometer referred to the focal point, tool axes, specific force [m/s^2]"},
    }
    return TapMeasurement(pd.concat(frames, ignore_index=True), meta, float(index * duration))


# --------------------------------------------------------------------------------------------
# static load test: joint stiffness (fitted by rx90 fit-flexibility --static)

#: [est] held poses [rad], spread over the workspace with the wrist bent (q5 away from 0, so that
#: joints 5 and 6 both carry a moment about the tool axes) and the forearm inclined downwards (a
#: horizontal forearm holds 65-75 % of joint 3's current, leaving little room for the loads): the
#: tap test's welding pose, one to the right with the wrist turned, one to the left, low.
STATIC_POSES = (np.radians([0.0, 30.0, 100.0, 0.0, 50.0, 0.0]),
                np.radians([50.0, 20.0, 125.0, 90.0, -45.0, 45.0]),
                np.radians([-50.0, 45.0, 120.0, -45.0, 70.0, -90.0]))
#: Load axes: forces along the world axes at the focal point, moments about the tool axes.
STATIC_AXES = ("fx", "fy", "fz", "mx", "my", "mz")
WRENCH = ["fx", "fy", "fz", "mx", "my", "mz"]
#: [est] three tracker reflectors (SMRs in nests on the head's fixture), tool frame [m]: a triangle
#: of 0.1 m radius 0.12 m behind the focal point (on the head body, towards the flange).
REFLECTORS_TOOL = ((0.10, 0.0, -0.12), (-0.05, 0.0866, -0.12), (-0.05, -0.0866, -0.12))
REFLECTOR = [f"r{i}_{axis}" for i in (1, 2, 3) for axis in "xyz"]
#: The cycle per load axis: sign of the load in each held state (0 unloaded). The first -1
#: conditions the joints (it is logged but no reference pairs with it): every unloaded reference
#: is then reached by a load step of the same sign as the load it is paired with, so the friction
#: the last motion left on the link side (the joint-6 bearing) is the same in both and cancels.
STATIC_CYCLE = (-1, 0, 1, 0, -1)


@dataclass(frozen=True)
class StaticLoadSettings:
    """The static load test: held poses, load axes and caps, timing, sensor noise.

    ``poses`` [rad]; ``axes`` from :data:`STATIC_AXES`; ``force_N``/``moment_Nm`` the load caps (a
    jack through a 6-axis load cell: forces at the focal point, moments through a lever on the head;
    the measure stage lowers each so that no drive exceeds ``current_fraction`` of its current limit
    on the data sheet's model); per held state a raised-cosine ``ramp_s`` to the new load,
    ``settle_s``, then ``average_s`` over which resolvers, currents, load cell and tracker are
    averaged. Sensor noise of the averaged readings [est]: tracker ``tracker_noise_m`` rms per
    coordinate and reflector (a laser tracker's static point at 2-3 m), load cell
    ``force_noise_N``/``moment_noise_Nm`` rms. A pose at which a drive still reaches its current limit
    (this arm heavier or its motors weaker than the data sheet's) is run again with its loads x
    ``lower_by``, up to ``attempts`` runs (also one the cabinet stopped on its following error).
    """

    poses: tuple = STATIC_POSES
    axes: tuple = STATIC_AXES
    force_N: float = 150.0
    moment_Nm: float = 30.0
    current_fraction: float = 0.8
    attempts: int = 4
    lower_by: float = 0.7
    ramp_s: float = 0.1
    settle_s: float = 0.3
    average_s: float = 0.1
    tracker_noise_m: float = 10e-6
    force_noise_N: float = 0.3
    moment_noise_Nm: float = 0.03
    reflectors: tuple = REFLECTORS_TOOL

    def quick(self) -> "StaticLoadSettings":
        """The first two poses, shorter holds (tests)."""
        return replace(self, poses=self.poses[:2], settle_s=0.2, average_s=0.05)

    @property
    def state_s(self) -> float:
        return self.ramp_s + self.settle_s + self.average_s

    def check(self) -> "StaticLoadSettings":
        unknown = [a for a in self.axes if a not in STATIC_AXES]
        if unknown or not self.axes:
            raise Rx90Error(f"unknown load axes {unknown}; expected some of {', '.join(STATIC_AXES)}", field="axes")
        if min(self.ramp_s, self.average_s) <= 0 or self.settle_s < 0:
            raise Rx90Error("need ramp_s, average_s > 0 and settle_s >= 0", field="ramp_s")
        if not 0 < self.current_fraction < 1:
            raise Rx90Error(f"current_fraction must be in (0, 1), got {self.current_fraction:g}", field="current_fraction")
        if self.attempts < 1 or not 0 < self.lower_by < 1:
            raise Rx90Error(f"need attempts >= 1 and lower_by in (0, 1), got {self.attempts}, {self.lower_by:g}",
                            field="attempts")
        for pose in self.poses:
            if np.shape(pose) != (N_JOINTS,):
                raise Rx90Error("each static-load pose needs 6 joint angles", field="poses")
        return self


@dataclass(frozen=True)
class StaticLoadPlan:
    """The loads as the measure stage planned them: ``poses`` (P, 6) [rad] and ``wrenches``
    (P, n_axes, 6) world wrench per axis at the focal point [N, N·m] (positive sign; the cycle
    applies it with both signs), ``axes`` their names."""

    poses: np.ndarray
    wrenches: np.ndarray
    axes: tuple


@dataclass
class StaticLoadMeasurement:
    table: pd.DataFrame
    meta: dict
    simulated_s: float


def _raised_cosine(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * u))


def run_static_load(virtual: VirtualRobot, plan: StaticLoadPlan, settings: StaticLoadSettings = StaticLoadSettings(), *,
                    seed: int = 0, progress=None) -> StaticLoadMeasurement:
    """Load the held welding head with known wrenches and log resolvers, currents, load cell, tracker.

    Per pose one closed-loop run holding it (a constant reference, from rest); per load axis the
    cycle :data:`STATIC_CYCLE` (-w, 0, +w, 0, -w) of held states, each a raised-cosine ramp to its
    wrench (applied on the head's body at the focal point: the force and, for a moment axis, a
    couple), a settling time, and an averaging window. One row per held state: ``t`` (the window's
    centre; uniform, ``sample_rate_hz`` = 1 / state duration), ``q1..q6`` (resolver angles T^-1 phi,
    window mean), ``tau1..tau6`` (current torque, window mean), ``qr1..qr6`` (the pose), ``fx..mz``
    (the load cell: world axes, moment about the focal point, window mean plus noise), ``r1_x..r3_z``
    (the laser tracker: three reflectors on the head, world frame, this robot's kinematics at its
    true link angles averaged over the window plus noise), ``pose``, ``axis`` (index into
    ``meta['axes']``, -1 unloaded), ``sign`` (+1, -1, 0), ``reference_row`` (the row of the unloaded
    state a loaded one is measured against: the one before it; -1 for unloaded and conditioning
    rows). A drive at its current limit or a following-error stop lowers that pose's loads
    (``settings.lower_by``) and runs it again (meta ``load_scale`` per pose); still so after
    ``settings.attempts`` runs raises :class:`Rx90Error`.
    """
    settings = settings.check()
    poses = np.asarray(plan.poses, float)
    wrenches = np.asarray(plan.wrenches, float)
    if wrenches.shape != (poses.shape[0], len(plan.axes), 6):
        raise Rx90Error(f"the plan's wrenches must be (poses, axes, 6), got {wrenches.shape}", field="wrenches")
    tick_rate = virtual.robot.cabinet.velocity_rate_hz
    state_ticks = int(round(settings.state_s * tick_rate))
    ramp_ticks = int(round(settings.ramp_s * tick_rate))
    average_ticks = int(round(settings.average_s * tick_rate))
    state_s = state_ticks / tick_rate
    reflectors = np.asarray(settings.reflectors, float)
    i_max = np.asarray(virtual.robot.cabinet.max_current, float)
    rows, clock = [], 0.0
    wrenches = wrenches.copy()
    load_scale = np.ones(poses.shape[0])
    for p, pose in enumerate(poses):
        states = [(a, s) for a in range(len(plan.axes)) for s in STATIC_CYCLE]
        # as at the real arm: a drive that reaches its current limit under the planned loads (this robot
        # is heavier or its motors weaker than the data sheet's) -> lower this pose's loads and run it again
        for attempt in range(settings.attempts):
            targets = np.array([s * wrenches[p, a] for a, s in states])
            n_ticks = len(states) * state_ticks
            duration = n_ticks / tick_rate
            load = np.empty((n_ticks, 6))
            previous = np.zeros(6)
            ramp = _raised_cosine(np.arange(state_ticks) / ramp_ticks)
            for k, target in enumerate(targets):
                load[k * state_ticks:(k + 1) * state_ticks] = previous + np.outer(ramp, target - previous)
                previous = target
            t_ref = np.arange(int(math.ceil(duration * SETPOINT_RATE_HZ)) + 2) / SETPOINT_RATE_HZ
            q_ref = np.broadcast_to(pose, (t_ref.size, N_JOINTS)).copy()
            run = run_reference(virtual, t_ref=t_ref, q_ref=q_ref, duration=duration, seed=_seed(seed, p), blow=load)
            saturated = np.flatnonzero(np.abs(run.plant.command).max(axis=0) >= i_max * (1.0 - 1e-9))
            if run.emergency_stop is None and not saturated.size:
                break
            why = (f"drive {int(saturated[0]) + 1} reached its current limit" if saturated.size else
                   f"the following error of joint {run.emergency_stop['joint']} stopped the cabinet")
            if attempt == settings.attempts - 1:
                raise Rx90Error(f"static load, pose {p}: {why} with the loads lowered to {load_scale[p]:.0%} of the "
                                "plan; lower the loads", field="force_N")
            wrenches[p] *= settings.lower_by
            load_scale[p] *= settings.lower_by
            if progress is not None:
                progress(f"static load, pose {p + 1}: {why}, loads lowered to {load_scale[p]:.0%} of the plan")
        rng = np.random.default_rng(_seed(seed, 1000 + p))
        first = len(rows)
        for k, (a, s) in enumerate(states):
            window = slice((k + 1) * state_ticks - average_ticks, (k + 1) * state_ticks)
            ticks = np.arange(window.start, window.stop, max(average_ticks // 20, 1))
            T_world_tool = virtual.plant.tcp_poses(run.plant.q[ticks])
            points = np.einsum("nij,rj->nri", T_world_tool[:, :3, :3], reflectors) + T_world_tool[:, None, :3, 3]
            tracker = points.mean(axis=0) + rng.standard_normal(reflectors.shape) * settings.tracker_noise_m
            wrench = load[window].mean(axis=0)
            wrench[:3] += rng.standard_normal(3) * settings.force_noise_N
            wrench[3:] += rng.standard_normal(3) * settings.moment_noise_Nm
            reference = -1
            if s != 0 and k > 0 and states[k - 1][1] == 0:
                reference = first + k - 1
            row = {"t": clock + (k + 1) * state_s - 0.5 * settings.average_s}
            row.update({c: float(x) for c, x in zip(Q, run.q[window].mean(axis=0))})
            row.update({c: float(x) for c, x in zip(TAU, run.tau[window].mean(axis=0))})
            row.update({c: float(x) for c, x in zip(QR, pose)})
            row.update({c: float(x) for c, x in zip(WRENCH, wrench)})
            row.update({c: float(x) for c, x in zip(REFLECTOR, tracker.ravel())})
            row.update(pose=p, axis=a if s != 0 else -1, sign=int(s), reference_row=reference)
            rows.append(row)
        clock += duration
        if progress is not None:
            progress(f"static load: pose {p + 1}/{poses.shape[0]}")
    table = pd.DataFrame(rows)
    for c in ("pose", "axis", "sign", "reference_row"):
        table[c] = table[c].astype(np.int64)
    meta = {
        "experiment": "static_load",
        "sample_rate_hz": 1.0 / state_s,
        "poses_rad": poses.tolist(),
        "axes": list(plan.axes),
        "wrenches": wrenches.tolist(),
        "load_scale": load_scale.tolist(),
        "cycle": list(STATIC_CYCLE),
        "timing_s": {"ramp": settings.ramp_s, "settle": settings.settle_s, "average": settings.average_s},
        "reflectors_tool_m": reflectors.tolist(),
        "noise": {"tracker_m": settings.tracker_noise_m, "force_N": settings.force_noise_N,
                  "moment_Nm": settings.moment_noise_Nm},
        "columns": {"q1..q6": "resolver joint angles T^-1 phi, mean over the averaging window [rad]",
                    "fx..mz": "load cell: force [N] at the focal point and moment [N m], world axes",
                    "r1_x..r3_z": "laser tracker: three reflectors on the head, world frame [m]",
                    "pose": "held pose (index into poses_rad)", "axis": "load axis (index into axes), -1 unloaded",
                    "sign": "load sign +1/-1, 0 unloaded",
                    "reference_row": "row of the unloaded state a loaded one is measured against, -1 none"},
    }
    return StaticLoadMeasurement(table, meta, clock)


# --------------------------------------------------------------------------------------------
# laser-tracker poses: kinematic calibration (fitted by rx90 fit-kinematics)

#: [est] reference nests of the cell (tracker targets on the floor and the fixture table around the
#: seams' workpieces), world frame [m]: the cell's surveyed frame, the one the seams are given in.
#: Their world coordinates are taken as exact (they define the world frame).
CELL_NESTS = ((1.20, -0.90, 0.0), (1.20, 0.90, 0.0), (0.30, -1.10, 0.20), (0.30, 1.10, 0.20), (0.90, 0.0, -0.30))
TRACKER_COLUMNS = ["tracker_x", "tracker_y", "tracker_z"]


@dataclass(frozen=True)
class TrackerPoseSettings:
    """Held poses read by a laser tracker (an SMR in a nest at the focal point), at rest.

    Per pose one closed-loop run from rest holding it (:func:`run_reference`, the plant starts in its
    static equilibrium): ``hold_s`` in all, the last ``average_s`` averaged (resolvers, currents and
    the tracker's point). The tracker stands ``tracker_distance_m`` from the robot base at a drawn
    azimuth, levelled to ``tracker_tilt_std_rad`` with a drawn heading (its frame is unknown to the
    fit). Noise per coordinate: half the data sheet's MPE, 15 µm + 6 µm/m x the distance to the
    point (a Leica AT960-class tracker; MPE taken as 2 sigma), independent per point. ``nests``:
    reference nests of the cell read once each (:data:`CELL_NESTS`).
    """

    hold_s: float = 0.3
    average_s: float = 0.1
    tracker_distance_m: float = 2.5
    tracker_height_m: float = 0.8
    tracker_tilt_std_rad: float = 1e-3
    mpe_constant_m: float = 15e-6
    mpe_per_m: float = 6e-6
    nests: tuple = CELL_NESTS

    def noise_std(self, distance_m) -> np.ndarray:
        return 0.5 * (self.mpe_constant_m + self.mpe_per_m * np.asarray(distance_m, float))


@dataclass
class TrackerPoseMeasurement:
    table: pd.DataFrame
    meta: dict
    simulated_s: float
    T_tracker_world: np.ndarray  # truth: where the tracker stood (never in the measurement file)


def _tracker_placement(settings: TrackerPoseSettings, rng) -> np.ndarray:
    """World -> tracker frame (4x4): the tracker at a drawn azimuth around the robot, its heading drawn."""
    azimuth = rng.uniform(-0.75 * math.pi, 0.75 * math.pi)
    position = np.array([settings.tracker_distance_m * math.cos(azimuth), settings.tracker_distance_m * math.sin(azimuth),
                         settings.tracker_height_m])
    heading = rng.uniform(-math.pi, math.pi)
    tilt = rng.standard_normal(2) * settings.tracker_tilt_std_rad
    c, s = math.cos(heading), math.sin(heading)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(tilt[0]), -math.sin(tilt[0])], [0.0, math.sin(tilt[0]), math.cos(tilt[0])]])
    Ry = np.array([[math.cos(tilt[1]), 0.0, math.sin(tilt[1])], [0.0, 1.0, 0.0], [-math.sin(tilt[1]), 0.0, math.cos(tilt[1])]])
    R_world_tracker = Rz @ Ry @ Rx
    T = np.eye(4)
    T[:3, :3] = R_world_tracker.T
    T[:3, 3] = -R_world_tracker.T @ position
    return T


def run_tracker_poses(virtual: VirtualRobot, poses: np.ndarray, settings: TrackerPoseSettings = TrackerPoseSettings(), *,
                      seed: int = 0, progress=None) -> TrackerPoseMeasurement:
    """Hold each pose at rest and read the resolvers, currents and the tracker's point at the focal point.

    One row per pose: ``t`` (the window's centre on a uniform clock), ``q1..q6`` (resolver angles T^-1 phi,
    window mean), ``tau1..tau6`` (current torque, window mean), ``qr1..qr6`` (the pose),
    ``tracker_x/y/z`` (the focal point in the tracker's frame: this robot's own kinematics at its true
    link angles, averaged over the window, plus noise) [m], ``pose``. A pose at which the cabinet stops
    (following error) or a drive reaches its current limit raises :class:`Rx90Error` (the measure
    stage plans poses the data sheet's drives hold with margin).
    """
    poses = np.atleast_2d(np.asarray(poses, float))
    rng = np.random.default_rng(_seed(seed, 7001))
    T_tracker_world = _tracker_placement(settings, rng)
    tick_rate = virtual.robot.cabinet.velocity_rate_hz
    hold_ticks = int(round(settings.hold_s * tick_rate))
    average_ticks = int(round(settings.average_s * tick_rate))
    if not 0 < average_ticks <= hold_ticks:
        raise Rx90Error("need 0 < average_s <= hold_s", field="average_s")
    duration = hold_ticks / tick_rate
    i_max = np.asarray(virtual.robot.cabinet.max_current, float)
    rows = []
    for p, pose in enumerate(poses):
        t_ref = np.arange(int(math.ceil(duration * SETPOINT_RATE_HZ)) + 2) / SETPOINT_RATE_HZ
        q_ref = np.broadcast_to(pose, (t_ref.size, N_JOINTS)).copy()
        run = run_reference(virtual, t_ref=t_ref, q_ref=q_ref, duration=duration, seed=_seed(seed, p))
        if run.emergency_stop is not None:
            raise Rx90Error(f"tracker pose {p}: the following error of joint {run.emergency_stop['joint']} stopped the "
                            "cabinet", field="poses")
        saturated = np.flatnonzero(np.abs(run.plant.command).max(axis=0) >= i_max * (1.0 - 1e-9))
        if saturated.size:
            raise Rx90Error(f"tracker pose {p}: drive {int(saturated[0]) + 1} reached its current limit", field="poses")
        window = slice(hold_ticks - average_ticks, hold_ticks)
        ticks = np.arange(window.start, window.stop, max(average_ticks // 20, 1))
        point_world = virtual.plant.tcp_positions(run.plant.q[ticks]).mean(axis=0)
        point = T_tracker_world[:3, :3] @ point_world + T_tracker_world[:3, 3]
        point = point + rng.standard_normal(3) * settings.noise_std(np.linalg.norm(point))
        row = {"t": (p + 1) * duration - 0.5 * settings.average_s}
        row.update({c: float(x) for c, x in zip(Q, run.q[window].mean(axis=0))})
        row.update({c: float(x) for c, x in zip(TAU, run.tau[window].mean(axis=0))})
        row.update({c: float(x) for c, x in zip(QR, pose)})
        row.update({c: float(x) for c, x in zip(TRACKER_COLUMNS, point)})
        row["pose"] = p
        rows.append(row)
        if progress is not None and (p + 1) % 10 == 0:
            progress(f"tracker poses: {p + 1}/{poses.shape[0]}")
    nests_world = np.asarray(settings.nests, float).reshape(-1, 3)
    nests = nests_world @ T_tracker_world[:3, :3].T + T_tracker_world[:3, 3]
    nests = nests + rng.standard_normal(nests.shape) * settings.noise_std(np.linalg.norm(nests, axis=1))[:, None]
    table = pd.DataFrame(rows)
    table["pose"] = table["pose"].astype(np.int64)
    meta = {
        "experiment": "poses",
        "sample_rate_hz": 1.0 / duration,
        "poses_rad": poses.tolist(),
        "timing_s": {"hold": settings.hold_s, "average": settings.average_s},
        "nests": {"world_m": nests_world.tolist(), "tracker_m": nests.tolist()},
        "noise": {"tracker_mpe_constant_m": settings.mpe_constant_m, "tracker_mpe_per_m": settings.mpe_per_m,
                  "std": "MPE / 2 per coordinate"},
        "columns": {"q1..q6": "resolver joint angles T^-1 phi, mean over the averaging window [rad]",
                    "tracker_x..z": "laser tracker: the focal point (SMR in a nest at it), tracker frame [m]",
                    "pose": "held pose (index into poses_rad)"},
    }
    return TrackerPoseMeasurement(table, meta, float(poses.shape[0] * duration), T_tracker_world)
