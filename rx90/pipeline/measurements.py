"""Reading measurement/1 files and turning them into (q, qd, qdd, tau) samples.

One place for what identify, validate and diagnose all need: the schema and column checks (NaN,
a non-uniform time base, missing torque columns, a robot mismatch), motor currents converted to
joint-side torque with the robot config (thesis 2.6), repeats averaged, the first and last period
of periodic excitation data dropped (thesis 4.4.2), and joint velocities and accelerations from
the file, else by Fourier-domain differentiation for periodic data, else by a zero-phase filter
(of the logged q̇ when the file has one, q̈ its central differences; of q otherwise).

Column layout (DESIGN.md, measurement/1): ``t`` [s], ``q1..q6`` [rad], ``tau1..tau6`` [N·m]
(or ``i1..i6`` [A]), optional ``qd1..6``, ``qdd1..6``, ``qr1..6``, ``q_link1..6`` (link-side
angles [rad], on the joints of the metadata ``link_joints`` only), ``e1..6`` (the controller's
position error [rad]), ``period``, ``repeat``, ``temperature1..6``. Metadata (provenance extra): ``robot``, ``experiment``, ``sample_rate_hz``,
and for periodic excitation ``period_s`` and ``fourier`` (``omega0``, ``harmonics``).

The readers of controller logs that are not tables (``rx90 import``'s MATLAB ``.mat`` fields and ROS 2
``JointState`` bags) are here too, at the end: they return raw arrays, the import converts.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from rx90.artefacts import Provenance, read_columns, table_columns
from rx90.errors import Rx90Error
from rx90.schemas import MEASUREMENT

JOINTS = range(1, 7)
Q = [f"q{j}" for j in JOINTS]
TAU = [f"tau{j}" for j in JOINTS]
CURRENT = [f"i{j}" for j in JOINTS]
QD = [f"qd{j}" for j in JOINTS]
QDD = [f"qdd{j}" for j in JOINTS]
QR = [f"qr{j}" for j in JOINTS]  # the controller's reference angles [rad]
Q_LINK = [f"q_link{j}" for j in JOINTS]  # link-side (secondary encoder) angles [rad], on some joints only
POSITION_ERROR = [f"e{j}" for j in JOINTS]  # the controller's position error [rad], as it logs it
FILTER_CUTOFF_HZ = 10.0  # zero-phase low-pass for non-periodic data: below the ~10 Hz arm mode
SPECTRUM_SAMPLES = 2**19  # samples of a log's torque spectrum for its noise estimate (105 s at 5 kHz)


@dataclass
class Measurement:
    """A validated measurement: uniform samples, joint-side torques, its metadata.

    ``columns``: the file's column names; other columns (temperatures, references, ...) are read
    on demand with :meth:`read`, so a long log's table is never held whole.
    """

    path: Path
    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    qd: np.ndarray | None
    qdd: np.ndarray | None
    period_index: np.ndarray | None
    repeat: np.ndarray | None
    sample_rate_hz: float
    provenance: Provenance
    columns: list[str] = field(default_factory=list, repr=False)

    @property
    def meta(self) -> dict:
        return self.provenance.extra

    @property
    def period_s(self) -> float | None:
        value = self.meta.get("period_s")
        return None if value is None else float(value)

    def has(self, names) -> bool:
        """Whether the file has every column of ``names``."""
        return all(c in self.columns for c in names)

    def read(self, names) -> np.ndarray:
        """(samples, len(names)) float64 of those columns of the file (non-numeric values read as NaN)."""
        return read_columns(self.path, list(names))


@dataclass
class Samples:
    """Samples ready for the regressor: q, qd, qdd, measured tau, their times, and how they were made."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    method: str
    n_averaged: int
    sample_rate_hz: float = 250.0
    periodic: bool = False  # one whole period (the motion wraps around)
    noise_std: np.ndarray | None = None  # (6,) [N·m] torque noise per sample after averaging (from repeats)
    motion_band_hz: float | None = None  # highest frequency of the motion (periodic: the excitation's band)
    label: str = ""
    q_ref: np.ndarray | None = None  # (samples, 6) [rad] the logged reference qr1..6, averaged like q; None without

    def __len__(self) -> int:
        return self.t.shape[0]


def load_measurement(path: str | Path, robot=None) -> Measurement:
    """Read and check a measurement/1 file; ``robot`` (a Robot) converts currents and checks the name.

    Only the columns used here are read, one at a time, straight into float64 arrays (no DataFrame
    of the whole log: a 3-million-sample log would hold it twice over).
    """
    path = Path(path)
    columns, prov = table_columns(path, MEASUREMENT.id, required_columns=["t", *Q])
    have_tau = all(c in columns for c in TAU)
    have_current = all(c in columns for c in CURRENT)
    if not have_tau and not have_current:
        missing = [c for c in TAU if c not in columns]
        raise Rx90Error(f"missing torque columns {missing} (or motor currents i1..i6)", file=path, field=missing[0])

    def numeric(names) -> np.ndarray | None:
        if not all(c in columns for c in names):
            return None
        values = read_columns(path, names)
        for k, column in enumerate(names):
            bad = np.flatnonzero(~np.isfinite(values[:, k]))
            if bad.size:
                raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0])} ({bad.size} bad rows)", file=path, field=column)
        return values

    t = numeric(["t"])[:, 0]
    q = numeric(Q)
    torque = numeric(TAU if have_tau else CURRENT)
    qd, qdd = numeric(QD), numeric(QDD)
    period_index, repeat = (None if v is None else v[:, 0].astype(int) for v in (numeric(["period"]), numeric(["repeat"])))
    if t.size < 10:
        raise Rx90Error(f"only {t.size} samples", file=path, field="t")
    name = prov.extra.get("robot")
    if robot is not None and name is not None and name != robot.name:
        raise Rx90Error(f"measured on robot {name!r}, but the robot config is {robot.name!r}", file=path, field="robot")
    rate = prov.extra.get("sample_rate_hz")
    _check_uniform(path, t, repeat, rate)
    rate = float(rate) if rate is not None else float(1.0 / np.median(np.diff(t[: _first_repeat_length(repeat, t.size)])))
    if have_tau:
        tau = torque
    else:
        if robot is None:
            raise Rx90Error("the file has motor currents i1..i6; give the robot config to convert them (thesis 2.6)", file=path, field="i1")
        tau = robot.motor_torque_from_current(torque)
    if robot is not None:
        check_in_limits(path, robot, q, tau, TAU if have_tau else CURRENT)
    return Measurement(path, t, q, tau, qd, qdd, period_index, repeat, rate, prov, columns)


#: Plausibility against the robot config (``rx90 import`` and every measurement identify, validate and diagnose
#: read): joint angles within ``limits.q_min``/``q_max`` widened by this share of each joint's range, joint
#: torques within this many ``drive.max_joint_torque`` (the virtual robot's calibration seam reaches 1.38 on
#: joint 5 at its current limit; the KR 300's logs 0.39)
POSITION_MARGIN = 0.10
TORQUE_MARGIN = 2.0


def first_outside(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int] | None:
    """(row, joint index) of the first sample outside [lo, hi] per joint (the earliest row of any joint), or None."""
    outside = (values < lo) | (values > hi)
    if not outside.any():
        return None
    rows = np.where(outside.any(axis=0), outside.argmax(axis=0), values.shape[0])
    j = int(np.argmin(rows))
    return int(rows[j]), j


def check_in_limits(path: Path, robot, q: np.ndarray, tau: np.ndarray, torque_column: Sequence[str] = TAU) -> None:
    """Refuse a measurement whose joint angles leave the robot config's limits or whose torques exceed its drives
    (with :data:`POSITION_MARGIN`, :data:`TORQUE_MARGIN`): a log in degrees written as radians would otherwise be
    identified, with residuals over 100 %."""
    limits, drive = robot.config.limits, robot.config.drive
    lo, hi = np.asarray(limits.q_min), np.asarray(limits.q_max)
    margin = POSITION_MARGIN * (hi - lo)
    where = first_outside(q, lo - margin, hi + margin)
    if where is not None:
        row, j = where
        deg = np.pi / 180.0
        hint = "; the angles look like degrees (rx90 import --position-unit deg)" if first_outside(q * deg, lo - margin, hi + margin) is None else ""
        raise Rx90Error(f"row {row}: joint {j + 1} at {q[row, j] / deg:.6g} deg, outside the robot config's limits "
                        f"{lo[j] / deg:g} .. {hi[j] / deg:g} deg (+{100 * POSITION_MARGIN:g} % of the range){hint}",
                        file=path, field=Q[j])
    t_max = TORQUE_MARGIN * np.asarray(drive.max_joint_torque)
    where = first_outside(tau, -t_max, t_max)
    if where is not None:
        row, j = where
        raise Rx90Error(f"row {row}: joint {j + 1} torque {tau[row, j]:.6g} N·m, more than {TORQUE_MARGIN:g} x the robot "
                        f"config's max_joint_torque {drive.max_joint_torque[j]:g} N·m", file=path, field=torque_column[j])


def check_finite(path: str | Path, signals: dict[str, np.ndarray]) -> None:
    """Refuse the first NaN or non-numeric value of the per-joint ``signals`` (name -> (n, 6)), naming
    its row and column (``name`` + joint number)."""
    for name, values in signals.items():
        bad = np.argwhere(~np.isfinite(values))
        if bad.size:
            raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0, 0])}", file=path, field=f"{name}{int(bad[0, 1]) + 1}")


def _first_repeat_length(repeat: np.ndarray | None, n: int) -> int:
    if repeat is None:
        return n
    return int(np.sum(repeat == repeat[0]))


#: Relative step tolerance of a time base computed in floating point (k / rate, no rounding of its own).
UNIFORM_RELATIVE_TOL = 1e-6


@dataclass
class TimeBase:
    """How uniform a column of time stamps is, judged against the stamps' own resolution.

    ``step`` [the stamps' unit]: the least-squares step of t_k = t_0 + k h; ``resolution``: the decimal
    quantum the stamps are rounded to (the coarsest power of ten they are all multiples of, not
    coarser than the step) or the floating-point precision at their stored magnitude (float32
    stamps: float32's), whichever is larger; ``first_bad``: the first step (index into ``diff(t)``)
    that differs from the typical step by more than the resolution (a uniform clock rounded to a
    quantum q never moves a step by q or more), else the step before the first stamp that lies more
    than half the resolution off the fitted grid; None when uniform. The typical step is the median
    of the steps over a quarter of the log, which a gap or a few jittered stamps do not move (the
    mean step does: a gap at row 1000 used to be reported at row 1). ``precision_limited``: the
    stamps' floating-point precision is coarser than a quarter of the step (float32 stamps of a
    long fast log cannot tell the samples apart).
    """

    step: float
    resolution: float
    first_bad: int | None
    precision_limited: bool = False

    @property
    def uniform(self) -> bool:
        return self.first_bad is None


def time_base(t: np.ndarray, *, single_precision: bool = False, magnitude: float = 0.0) -> TimeBase:
    """Judge the uniformity of increasing stamps ``t`` (any unit) at their resolution (see :class:`TimeBase`);
    ``magnitude``: the size of the stamps as stored, when ``t`` is taken relative to the first (a clock's
    epoch stamps keep the precision of their stored magnitude)."""
    t = np.asarray(t, float)
    n = t.size
    k = np.arange(n, dtype=float)
    rel = t - t[0]
    if n > 2:
        kc = k - k.mean()
        h = float(np.dot(kc, rel - rel.mean()) / np.dot(kc, kc))
    else:
        h = float(rel[-1])
    lag = max(1, (n - 1) // 4)
    typical = float(np.median((t[lag:] - t[:-lag]) / lag))
    eps = float(np.finfo(np.float32 if single_precision else np.float64).eps)
    ulp = 4.0 * eps * max(float(np.max(np.abs(t))), float(magnitude))
    quantum, off_grid = 0.0, np.zeros(0, int)
    slack = 2.0 * ulp + UNIFORM_RELATIVE_TOL * typical
    allowed = max(1, n // 100)  # a stamp or 1 % off the quantum: those stamps are the bad ones, not the resolution
    for exponent in range(9, -13, -1):
        q = 10.0 ** exponent
        if q > typical + slack:
            continue
        if q < 3.0 * ulp:  # finer than the floating point resolves: no rounding to tell
            break
        r = t / q
        off = np.flatnonzero(np.abs(r - np.round(r)) * q > ulp + 1e-9 * q)
        if off.size <= allowed and off.size < n - 1:
            quantum, off_grid = q, off
            break
    resolution = max(quantum, ulp)
    dt = np.diff(t)
    if quantum > ulp and quantum >= typical - slack:  # stamps resolving whole steps only: each step counts samples
        bad = np.flatnonzero(np.abs(dt - typical) > 0.5 * quantum + slack)
    elif quantum > ulp:
        deviation = np.abs(dt - typical)
        bad = np.flatnonzero(deviation > quantum + quantum / lag + slack)  # more than rounding can move a step
        if not bad.size:
            dithered = np.flatnonzero(deviation > 0.5 * quantum + slack)
            # a step of whole quanta that (nearly) every step keeps exactly: its clock's stamps keep strictly inside
            # half a quantum of their line (one stamp moved by a quantum touches the bound, a slow drift does not)
            whole = (abs(typical / quantum - round(typical / quantum)) < 1e-6
                     and np.count_nonzero(deviation <= slack) >= dt.size - allowed)
            bound = 0.5 * quantum * (1 - 1e-6) if whole else 0.5 * quantum + slack
            if dithered.size and not _on_some_grid(rel, bound):  # no rounded clock gives these stamps
                bad = dithered
    else:
        bad = np.flatnonzero(np.abs(dt - typical) > resolution + slack)
    if quantum > ulp and off_grid.size:  # a stamp off the grid all the others are rounded to
        bad = np.union1d(bad, [max(int(off_grid[0]) - 1, 0)]).astype(int)
    if not bad.size and n > 2:
        offset = rel - k * h
        drift = np.abs(offset - np.mean(offset))
        bound = 0.5 * resolution + slack
        far = np.flatnonzero(drift > bound + 3.0 * resolution / math.sqrt(n))
        if far.size and not _on_some_grid(rel, bound):
            bad = np.array([max(int(far[0]) - 1, 0)])
    return TimeBase(h, resolution, int(bad[0]) if bad.size else None, ulp > 0.25 * typical)


def _on_some_grid(rel: np.ndarray, bound: float) -> bool:
    """Whether some line a + b k passes within ``bound`` of every stamp (a uniform clock rounded to a quantum:
    least squares may prefer the line through most stamps, a rounded clock is within half a quantum of its own).

    For a slope b the best intercept leaves a band of width w(b) = max_k(t_k - b k) - min_k(t_k - b k), a
    convex function of b: minimised by ternary search around the least-squares slope, on the residuals from
    it (small numbers, no cancellation)."""
    n = rel.size
    k = np.arange(n, dtype=float)
    kc = k - k.mean()
    h = float(np.dot(kc, rel - rel.mean()) / np.dot(kc, kc))
    r = rel - h * k

    def width(b: float) -> float:
        d = r - b * k
        return float(d.max() - d.min())

    span = (float(np.ptp(r)) + 2.0 * bound) / max(n - 1, 1) * 4.0
    lo, hi = -span, span
    for _ in range(100):
        m1, m2 = lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0
        if width(m1) <= width(m2):
            hi = m2
        else:
            lo = m1
    return width(0.5 * (lo + hi)) <= 2.0 * bound * (1 + 1e-9)


def _check_uniform(path: Path, t: np.ndarray, repeat: np.ndarray | None, rate) -> None:
    groups = [np.arange(t.size)] if repeat is None else [np.flatnonzero(repeat == r) for r in np.unique(repeat)]
    for rows in groups:
        times = t[rows]
        if times.size < 2:
            continue
        dt = np.diff(times)
        back = np.flatnonzero(dt <= 0)
        if back.size:
            k = int(rows[back[0] + 1])
            raise Rx90Error(f"time does not increase at row {k} ({t[k]:.9g} s after {t[k - 1]:.9g} s)", file=path, field="t")
        base = time_base(times)
        expected = 1.0 / float(rate) if rate is not None else base.step
        if base.first_bad is not None or abs(base.step - expected) > UNIFORM_RELATIVE_TOL * expected + base.resolution / times.size:
            i = base.first_bad if base.first_bad is not None else int(np.argmax(np.abs(dt - expected)))
            raise Rx90Error(f"time base is not uniform: step {dt[i]:.6g} s at row {int(rows[i + 1])}, expected {expected:.6g} s "
                            "(measurement/1 holds one sample rate; rx90 import --resample puts a log on one)", file=path, field="t")


def fourier_derivatives(q: np.ndarray, sample_rate_hz: float, max_frequency_hz: float | None = None):
    """qd, qdd of one period of periodic samples by Fourier-domain differentiation.

    q (n, 6) sampled uniformly over exactly one period; harmonics above ``max_frequency_hz``
    are removed (band limit of the excitation), which also rejects quantisation noise.
    """
    n = q.shape[0]
    spectrum = np.fft.rfft(q, axis=0)
    freq = np.fft.rfftfreq(n, d=1.0 / sample_rate_hz)
    if max_frequency_hz is not None:
        spectrum[freq > max_frequency_hz] = 0.0
    if n % 2 == 0:
        spectrum[-1] = 0.0  # the Nyquist bin has no defined derivative
    omega = 2j * np.pi * freq[:, None]
    q_smooth = np.fft.irfft(spectrum, n=n, axis=0)
    qd = np.fft.irfft(spectrum * omega, n=n, axis=0)
    qdd = np.fft.irfft(spectrum * omega**2, n=n, axis=0)
    return q_smooth, qd, qdd


def filtered_derivatives(q: np.ndarray, sample_rate_hz: float, cutoff_hz: float = FILTER_CUTOFF_HZ):
    """qd, qdd of non-periodic samples: zero-phase 4th-order Butterworth (filtfilt) then central differences."""
    from scipy.signal import butter, sosfiltfilt  # here: scipy.signal costs 1-4 s to import, periodic data never need it

    dt = 1.0 / sample_rate_hz
    sos = butter(4, cutoff_hz, fs=sample_rate_hz, output="sos") if q.shape[0] > 30 and cutoff_hz < 0.5 * sample_rate_hz else None
    q_f, qd, qdd = np.empty(q.shape), np.empty(q.shape), np.empty(q.shape)
    for j in range(q.shape[1]):  # a joint at a time: the filter's and gradient's temporaries stay one column long
        q_f[:, j] = q[:, j] if sos is None else sosfiltfilt(sos, q[:, j])
        qd[:, j] = np.gradient(q_f[:, j], dt)
        qdd[:, j] = np.gradient(qd[:, j], dt)
    return q_f, qd, qdd


def filtered_velocity_derivative(qd: np.ndarray, sample_rate_hz: float, cutoff_hz: float = FILTER_CUTOFF_HZ):
    """(q̇, q̈) of non-periodic samples whose velocity [rad/s] was logged: the logged q̇ through the same
    zero-phase 4th-order Butterworth (filtfilt) as :func:`filtered_derivatives`, q̈ [rad/s²] its central
    differences. One differentiation fewer than from q: a drive's velocity comes from its encoder at
    the servo rate, finer than the logged angles' finite differences."""
    from scipy.signal import butter, sosfiltfilt

    dt = 1.0 / sample_rate_hz
    sos = butter(4, cutoff_hz, fs=sample_rate_hz, output="sos") if qd.shape[0] > 30 and cutoff_hz < 0.5 * sample_rate_hz else None
    qd_f, qdd = np.empty(qd.shape), np.empty(qd.shape)
    for j in range(qd.shape[1]):
        qd_f[:, j] = qd[:, j] if sos is None else sosfiltfilt(sos, qd[:, j])
        qdd[:, j] = np.gradient(qd_f[:, j], dt)
    return qd_f, qdd


def to_samples(m: Measurement, *, drop_edge_periods: bool = True, bandwidth_hz: float | None = None,
               window: tuple[float, float] | None = None) -> Samples:
    """Average repeats, drop the first and last period of periodic data, derive qd and qdd.

    Periodic data (metadata ``period_s`` and a ``period`` column): the kept periods of all repeats
    are averaged into one period, then differentiated in the Fourier domain up to ``bandwidth_hz``
    (default: the excitation's highest harmonic, metadata ``fourier.harmonics`` and ``omega0``,
    else 10 Hz). A band above the excitation's keeps the closed loop's own motion (its response to
    friction reversals), which the measured torque contains too.
    Otherwise repeats of equal length are averaged and a zero-phase filter gives the derivatives
    (cut-off ``bandwidth_hz``, default ``FILTER_CUTOFF_HZ``).
    Velocities and accelerations in the file take precedence over derived ones.
    ``window`` (start, end) [s, the file's time axis]: only that stretch, as a record of its own
    (non-periodic; no derivative or filter reaches outside it).
    """
    if window is not None:
        return _window_samples(m, window, bandwidth_hz)
    if bandwidth_hz is not None and not 0.0 < float(bandwidth_hz) < 0.5 * m.sample_rate_hz:
        raise Rx90Error(f"the derivative band limit must lie between 0 and the Nyquist frequency "
                        f"{0.5 * m.sample_rate_hz:g} Hz, got {bandwidth_hz}", file=m.path, field="--bandwidth")
    period_s = m.period_s
    if period_s is not None and m.period_index is not None:
        periods = np.unique(m.period_index)
        keep = periods[1:-1] if drop_edge_periods and periods.size > 2 else periods
        n_per = int(round(period_s * m.sample_rate_hz))
        repeats = np.unique(m.repeat) if m.repeat is not None else np.array([0])
        stacks_q, stacks_tau, stacks_qd, stacks_qdd, stacks_ref = [], [], [], [], []
        q_ref_all = _reference_of(m)
        for r in repeats:
            for k in keep:
                rows = (m.period_index == k) & ((m.repeat == r) if m.repeat is not None else True)
                idx = np.flatnonzero(rows)
                if idx.size < n_per:
                    raise Rx90Error(f"period {k} of repeat {r} has {idx.size} samples, expected {n_per}", file=m.path, field="period")
                idx = idx[:n_per]
                stacks_q.append(m.q[idx])
                stacks_tau.append(m.tau[idx])
                if q_ref_all is not None:
                    stacks_ref.append(q_ref_all[idx])
                if m.qd is not None and m.qdd is not None:
                    stacks_qd.append(m.qd[idx])
                    stacks_qdd.append(m.qdd[idx])
        q = np.mean(stacks_q, axis=0)
        tau = np.mean(stacks_tau, axis=0)
        noise = _repeat_noise(np.stack(stacks_tau))
        t = np.arange(n_per) / m.sample_rate_hz
        if stacks_qd:
            qd, qdd = np.mean(stacks_qd, axis=0), np.mean(stacks_qdd, axis=0)
            method = "file"
            f_max = None
        else:
            fourier = m.meta.get("fourier") or {}
            if bandwidth_hz is not None:
                f_max = float(bandwidth_hz)
            elif "omega0" in fourier and "harmonics" in fourier:
                f_max = float(fourier["omega0"]) * float(fourier["harmonics"]) / (2 * np.pi) * 1.0001
            else:
                f_max = FILTER_CUTOFF_HZ
            q, qd, qdd = fourier_derivatives(q, m.sample_rate_hz, f_max)
            method = f"fourier (<= {f_max:.3g} Hz)"
        return Samples(t, q, qd, qdd, tau, method, len(stacks_q), m.sample_rate_hz, periodic=True, noise_std=noise,
                       motion_band_hz=f_max, label=m.path.name,
                       q_ref=np.mean(stacks_ref, axis=0) if stacks_ref else None)
    # non-periodic
    if m.repeat is not None and np.unique(m.repeat).size > 1:
        groups = [np.flatnonzero(m.repeat == r) for r in np.unique(m.repeat)]
        n = min(g.size for g in groups)
        q = np.mean([m.q[g[:n]] for g in groups], axis=0)
        tau = np.mean([m.tau[g[:n]] for g in groups], axis=0)
        t = m.t[groups[0][:n]] - m.t[groups[0][0]]
        qd_file = None if m.qd is None else np.mean([m.qd[g[:n]] for g in groups], axis=0)
        qdd_file = None if m.qdd is None else np.mean([m.qdd[g[:n]] for g in groups], axis=0)
        count = len(groups)
    else:
        q, tau, t, qd_file, qdd_file, count = m.q, m.tau, m.t - m.t[0], m.qd, m.qdd, 1
    samples = _non_periodic(m, t, q, tau, qd_file, qdd_file, count, bandwidth_hz, m.path.name)
    q_ref = _reference_of(m)
    if q_ref is not None:
        if m.repeat is not None and np.unique(m.repeat).size > 1:
            q_ref = np.mean([q_ref[g[:n]] for g in groups], axis=0)
        samples.q_ref = q_ref
    return samples


def _reference_of(m: Measurement) -> np.ndarray | None:
    """The logged reference qr1..6 [rad] (samples, 6), or None when the file has none or it is not finite."""
    if not m.has(QR):
        return None
    q_ref = m.read(QR)
    return q_ref if np.all(np.isfinite(q_ref)) else None


def _non_periodic(m: Measurement, t, q, tau, qd_file, qdd_file, count: int, bandwidth_hz, label: str) -> Samples:
    if qd_file is not None and qdd_file is not None:
        return Samples(t, q, qd_file, qdd_file, tau, "file", count, m.sample_rate_hz, label=label)
    cutoff = FILTER_CUTOFF_HZ if bandwidth_hz is None else float(bandwidth_hz)
    cutoff = min(cutoff, 0.45 * m.sample_rate_hz)
    if qd_file is not None:  # the drive's own velocity: filtered, and differentiated once for q̈
        qd, qdd = filtered_velocity_derivative(qd_file, m.sample_rate_hz, cutoff)
        return Samples(t, q, qd, qdd, tau, f"q̇ from the file, zero-phase Butterworth {cutoff:g} Hz; q̈ by central "
                       "differences of it", count, m.sample_rate_hz, label=label)
    q_f, qd, qdd = filtered_derivatives(q, m.sample_rate_hz, cutoff)
    return Samples(t, q_f, qd, qdd, tau, f"zero-phase Butterworth {cutoff:g} Hz + central differences", count,
                   m.sample_rate_hz, label=label)


def window_rows(m: Measurement, window: tuple[float, float]) -> np.ndarray:
    """The rows of ``m`` in ``window`` (start, end) [s]; a window that holds under 10 samples, or reaches more
    than one sample step beyond either end of the log (it would be cut to the log without a word), is refused."""
    start, end = window
    rows = np.flatnonzero((m.t >= start - 1e-9) & (m.t <= end + 1e-9))
    if rows.size < 10:
        raise Rx90Error(f"window {start:g}:{end:g} s holds {rows.size} samples; the log covers "
                        f"{m.t[0]:g} to {m.t[-1]:g} s", file=m.path, field="--window")
    step = 1.0 / m.sample_rate_hz
    if start < m.t[0] - step - 1e-9 or end > m.t[-1] + step + 1e-9:
        raise Rx90Error(f"window {start:g}:{end:g} s reaches beyond the log, which covers {m.t[0]:g} to {m.t[-1]:g} s; "
                        f"give a window inside it (e.g. {max(start, m.t[0]):g}:{min(end, m.t[-1]):g})", file=m.path,
                        field="--window")
    return rows


def _window_samples(m: Measurement, window: tuple[float, float], bandwidth_hz) -> Samples:
    start, end = window
    if m.repeat is not None and np.unique(m.repeat).size > 1:
        raise Rx90Error("time windows select stretches of one continuous log; this file has repeats (their times "
                        "restart), split it first", file=m.path, field="--window")
    rows = window_rows(m, window)
    sel = slice(rows[0], rows[-1] + 1)
    qd = None if m.qd is None else m.qd[sel]
    qdd = None if m.qdd is None else m.qdd[sel]
    return _non_periodic(m, m.t[sel] - m.t[rows[0]], m.q[sel], m.tau[sel], qd, qdd, 1, bandwidth_hz,
                         f"{m.path.name} [{start:g}, {end:g}] s")


#: Torque rows (decimated samples x 6 joints) a window must give per model parameter: the rule of thumb of
#: ten observations per unknown for a least-squares fit that says something
ROWS_PER_PARAMETER = 10


def _check_window_length(window, s: Samples, filt, n_parameters: int, path) -> None:
    """Refuse a window too short to identify from: under 8 periods of the parallel filter's cut-off, or under
    :data:`ROWS_PER_PARAMETER` decimated torque rows per parameter (named here, not later by the solver)."""
    needed = max(filt.margin_samples, int(math.ceil(ROWS_PER_PARAMETER * n_parameters / 6.0)) * filt.decimation)
    if s.t.size < needed:
        raise Rx90Error(f"window {window[0]:g}:{window[1]:g} s holds {s.t.size} samples ({s.t.size / s.sample_rate_hz:.3g} s); "
                        f"identification needs at least {needed} ({needed / s.sample_rate_hz:.3g} s: 8 periods of the "
                        f"{filt.cutoff_hz:.3g} Hz cut-off and {ROWS_PER_PARAMETER} torque rows per parameter of the "
                        f"{n_parameters}): give a longer window", file=path, field="--window")


def _repeat_noise(stacks_tau: np.ndarray) -> np.ndarray | None:
    """(6,) noise std per sample of the average of K stacked periods (K, n, 6), or None for K < 2."""
    K = stacks_tau.shape[0]
    if K < 2:
        return None
    deviation = stacks_tau - stacks_tau.mean(axis=0)
    single = np.sqrt(np.sum(deviation**2, axis=(0, 1)) / ((K - 1) * stacks_tau.shape[1]))
    return single / np.sqrt(K)


def spectral_noise(tau: np.ndarray, sample_rate_hz: float, above_hz: float) -> np.ndarray | None:
    """(6,) torque noise std per sample from the spectrum above ``above_hz`` (taken as white noise).

    The median power density of the band [above_hz, 0.45 f_s] (the median ignores a few lines of
    motion content), scaled to the whole band 0..f_s/2, from the first ``SPECTRUM_SAMPLES`` samples
    at most (plenty for a median; a 10-minute 5 kHz log would otherwise need 1 GB of spectrum).
    None when that band is too narrow.
    """
    tau = tau[:SPECTRUM_SAMPLES]
    n = tau.shape[0]
    freq = np.fft.rfftfreq(n, d=1.0 / sample_rate_hz)
    band = (freq >= above_hz) & (freq <= 0.45 * sample_rate_hz)
    if np.count_nonzero(band) < 16:
        return None
    spectrum = np.abs(np.fft.rfft(tau - tau.mean(axis=0), axis=0)) ** 2
    density = np.median(spectrum[band], axis=0)  # per bin; white noise: E|X_k|^2 = n sigma^2
    return np.sqrt(density / n)


def _rough_motion_band(m: Measurement, window, bandwidth_hz) -> float:
    """The motion's band [Hz] of a non-periodic record, from its joint velocity at a rate of about
    200 Hz (every k-th sample, low-passed at 10 Hz or ``bandwidth_hz``): the band is a few hertz, so
    the decimated copy sees it whole and costs a k-th of the memory of a kHz log."""
    from rx90.model.identification.parallel_filter import motion_bandwidth

    if window is not None:
        rows = window_rows(m, window)
    elif m.repeat is not None:
        rows = np.flatnonzero(m.repeat == m.repeat[0])  # one repeat: their times restart
    else:
        rows = np.arange(m.t.size)
    k = max(int(m.sample_rate_hz // 200.0), 1)
    rate = m.sample_rate_hz / k
    cutoff = min(FILTER_CUTOFF_HZ if bandwidth_hz is None else float(bandwidth_hz), 0.45 * rate)
    if m.qd is not None:
        qd = m.qd[rows[::k]]
    else:
        _, qd, _ = filtered_derivatives(m.q[rows[::k]], rate, cutoff)
    return motion_bandwidth(qd, rate)


def derivative_band_hz(motion_band_hz: float, sample_rate_hz: float) -> float:
    """Cut-off [Hz] of the zero-phase filter of q̇, q̈ for a non-periodic record: twice the parallel
    filter's default cut-off (``CUTOFF_FACTOR`` x the motion's band), below 0.45 x the sample rate."""
    from rx90.model.identification.parallel_filter import CUTOFF_FACTOR

    return min(2.0 * CUTOFF_FACTOR * float(motion_band_hz), 0.45 * float(sample_rate_hz))


def records_of(robot, paths, *, windows=None, bandwidth_hz: float | None = None, cutoff_hz: float | None = None,
               decimation: int | None = None) -> tuple[list, list[Samples]]:
    """The records of measurements for identification: (records with their parallel filter, samples).

    Every file gives one record (periodic: its averaged period), or with ``windows`` [(start, end)]
    one record per window and file. The parallel filter (:func:`rx90.model.identification.parallel_filter.default_filter`)
    of a record: ``cutoff_hz`` or ``CUTOFF_FACTOR`` x the motion's band (periodic: the excitation's
    highest harmonic; otherwise :func:`~rx90.model.identification.parallel_filter.motion_bandwidth` of q̇),
    decimated as far as the cut-off allows (or by ``decimation``). For non-periodic records the
    derivatives are filtered at :func:`derivative_band_hz` of the motion's band (twice the default
    cut-off; ``bandwidth_hz`` overrides), so the parallel filter, not the differentiation, sets the
    band; a given ``cutoff_hz`` or ``decimation`` changes the comparison only, never q̇ and q̈. The torque noise: from the repeats where there
    are any, else from the spectrum above the filter's band.
    """
    from rx90.model.identification.parallel_filter import default_filter, motion_bandwidth
    from rx90.model.identification.problem import Record

    records, all_samples = [], []
    for path in paths:
        m = load_measurement(path, robot)
        clamped = m.meta.get("test_mass")
        if clamped is not None:
            mass = clamped.get("mass") if isinstance(clamped, dict) else None
            raise Rx90Error(f"this log was measured with a {mass if mass is not None else '(unstated)'} kg test mass "
                            "on the head (measure excitation --test-mass), which the robot config does not carry; "
                            "it is for rx90 diagnose (which adds the mass to link 6 for it), not for identification",
                            file=path, field="test_mass")
        periodic_file = m.period_s is not None and m.period_index is not None and not windows
        targets = [None] if not windows else list(windows)
        for window in targets:
            if periodic_file:
                s = to_samples(m, bandwidth_hz=bandwidth_hz)
                band = s.motion_band_hz or motion_bandwidth(s.qd, s.sample_rate_hz)
            else:
                band = _rough_motion_band(m, window, bandwidth_hz)
                # from the motion's band alone: ``cutoff_hz``/``decimation`` choose how the residual is
                # compared, never how q̇ and q̈ are estimated
                derivative_band = derivative_band_hz(band, m.sample_rate_hz) if bandwidth_hz is None else bandwidth_hz
                s = to_samples(m, window=window, bandwidth_hz=derivative_band)
            filt = default_filter(s.sample_rate_hz, periodic=s.periodic, motion_band_hz=band, cutoff_hz=cutoff_hz,
                                  decimation=decimation)
            if window is not None:
                _check_window_length(window, s, filt, robot.n_parameters, path)
            noise = s.noise_std
            if noise is None:
                noise = spectral_noise(s.tau, s.sample_rate_hz, 2.0 * filt.cutoff_hz)
            records.append(Record(s.t, s.q, s.qd, s.qdd, s.tau, s.sample_rate_hz, s.periodic, filt, noise, s.label,
                                  q_ref=s.q_ref))
            all_samples.append(s)
    return records, all_samples


# --------------------------------------------------------------------------------------------
# impact tests (rx90 measure tap)

#: an impact test's accelerometer columns (``rx90 measure tap``; the hammer force is ``force``)
ACC = ("acc_x", "acc_y", "acc_z")


def is_tap_measurement(m) -> bool:
    """An impact test (``rx90 measure tap``)."""
    return m.provenance.extra.get("experiment") == "tap"


def load_taps(path: Path, robot) -> list:
    """The taps of an impact-test measurement/1 file (clear errors for anything else), as
    :class:`rx90.model.flexibility.tap.TapRecord` (what fit-flexibility and diagnose's tap section fit)."""
    from rx90.model.flexibility.tap import TapRecord

    m = load_measurement(path, robot)
    if not is_tap_measurement(m):
        raise Rx90Error(f"not an impact test (experiment {m.provenance.extra.get('experiment')!r}); "
                        "measure one with rx90 measure tap", file=path, field="experiment")
    missing = [c for c in ("force", *ACC) if c not in m.columns]
    if missing:
        raise Rx90Error(f"an impact test needs the columns force and acc_x..z; missing {missing}", file=path, field=missing[0])
    signals = m.read(["force", *ACC])
    for k, column in enumerate(("force", *ACC)):
        values = signals[:, k]
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0])}", file=path, field=column)
    taps_meta = m.provenance.extra.get("taps")
    if not isinstance(taps_meta, list) or not taps_meta:
        raise Rx90Error("the metadata lists no taps (repeat, direction_world, q_pose_rad)", file=path, field="taps")
    repeat = m.repeat if m.repeat is not None else np.zeros(m.t.size, int)
    taps = []
    for k, tap in enumerate(taps_meta):
        try:
            rows = repeat == int(tap["repeat"])
            direction = np.asarray(tap["direction_world"], float)
            q_pose = np.asarray(tap["q_pose_rad"], float)
        except (KeyError, TypeError, ValueError) as exc:
            raise Rx90Error(f"tap {k}: expected repeat, direction_world and q_pose_rad ({exc})", file=path, field="taps") from None
        if direction.shape != (3,) or q_pose.shape != (6,) or not np.isclose(np.linalg.norm(direction), 1.0, atol=1e-6):
            raise Rx90Error(f"tap {k}: direction_world must be a unit 3-vector and q_pose_rad 6 angles", file=path, field="taps")
        if np.count_nonzero(rows) < 100:
            raise Rx90Error(f"tap {k} (repeat {tap['repeat']}) has {np.count_nonzero(rows)} samples", file=path, field="repeat")
        t = m.t[rows] - m.t[rows][0]
        taps.append(TapRecord(t, signals[rows, 0], signals[rows, 1:], direction, q_pose,
                              label=f"q = [{', '.join(f'{x:.0f}' for x in np.degrees(q_pose))}] deg, struck along "
                                    f"{tap.get('direction', np.round(direction, 2).tolist())}"))
    return taps


# ============================================================================================
# Readers of controller logs that are not tables
#
# Readers for controller logs that are not tables: MATLAB ``.mat`` fields and ROS 2 ``JointState`` bags.
#
# Used by :mod:`rx90.pipeline.import_log` (the ``rx90 import`` stage), which turns what they return
# into its log tables and does every unit, side and time-base conversion itself; nothing here
# converts units.
#
# MATLAB: a signal is one numeric field of a struct, addressed by its dotted path
# (``rec.act_pos_mot_deg``), in a v5 file (``scipy.io.loadmat(squeeze_me=True, struct_as_record=False)``)
# or a v7.3 file (HDF5, read with h5py; MATLAB stores arrays transposed there, which the
# orientation rule below absorbs). A joint signal is a matrix with the samples along one axis and
# the joints along the other: the samples axis is the one as long as the time vector (when there
# is one), else the joints axis is the one with as many entries as joints are expected (6, or the
# number of link-side joints); a shape that fits both ways, or neither, is refused.
#
# ROS 2: the ``sensor_msgs/msg/JointState`` messages of one topic of a bag (rosbag2, SQLite or
# MCAP), read with the ``rosbags`` library: time from each message's ``header.stamp`` (the bag's
# receive time when every stamp is zero), relative to the first message [s]; ``position`` [rad],
# ``velocity`` [rad/s], ``effort`` [N·m], as ROS defines them, mapped to joints 1..6 by name
# (``--joint-names``, else the names ending in 1..6 in that order), each message by its own names.
#
# Bad input is one :class:`~rx90.errors.Rx90Error` naming the file and the field (or the topic and
# the message).
# ============================================================================================

JOINT_STATE = "sensor_msgs/msg/JointState"
_TRAILING_NUMBER = re.compile(r"(\d+)$")


# --------------------------------------------------------------------------------------------
# MATLAB .mat
# --------------------------------------------------------------------------------------------


def _shape_text(shape: Sequence[int]) -> str:
    return " × ".join(str(s) for s in shape) if len(shape) else "a scalar"


def _v5_fields(node: Any) -> list[str] | None:
    """The field names of a v5 struct (or the variables of the file), else None."""
    from scipy.io.matlab import mat_struct

    if isinstance(node, dict):
        return [k for k in node if not k.startswith("__")]
    if isinstance(node, mat_struct):
        return list(node._fieldnames)
    return None


def _describe_v5(node: Any) -> str:
    from scipy.io.matlab import mat_struct

    if isinstance(node, np.ndarray) and node.dtype == object and node.size and isinstance(node.flat[0], mat_struct):
        return f"a struct array of {node.size} elements"
    if isinstance(node, np.ndarray):
        return f"an array of shape {_shape_text(node.shape)}"
    if isinstance(node, str):
        return "text"
    return f"a {type(node).__name__}"


def _numeric(values: Any, path: Path, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.dtype.kind not in "iuf":
        what = "text" if array.dtype.kind in "US" else "logical" if array.dtype.kind == "b" else \
            "complex" if array.dtype.kind == "c" else "a cell array or struct"
        raise Rx90Error(f"holds {what}, expected numbers", file=path, field=name)
    return array.astype(float)


def _load_v5(path: Path, cache: dict) -> dict:
    key = ("v5", path.resolve())
    if key not in cache:
        from scipy.io import loadmat

        try:
            cache[key] = loadmat(path, squeeze_me=True, struct_as_record=False)
        except (ValueError, TypeError, OSError, NotImplementedError, EOFError) as exc:
            raise Rx90Error(f"not a readable MATLAB file ({' '.join(str(exc).split()) or type(exc).__name__})", file=path) from None
    return cache[key]


def mat_variables(path: Path, cache: dict) -> list[str]:
    """The top-level variable names of a .mat file (v5 or v7.3)."""
    import h5py

    if h5py.is_hdf5(path):
        with h5py.File(path, "r") as handle:
            return [k for k in handle.keys() if not k.startswith("#")]
    return _v5_fields(_load_v5(path, cache)) or []


def read_mat_values(path: str | Path, name: str, cache: dict) -> np.ndarray:
    """The numeric array at the dotted struct path ``name`` of a .mat file (v5 or v7.3), as floats.

    ``cache`` (a dict, one per import) keeps a v5 file's contents between fields. A missing field
    is an error listing the fields that exist at that level; a struct, text or cell is refused.
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise Rx90Error("file not found" if not path.exists() else "is not a file", file=path)
    parts = name.split(".")
    if not all(parts):
        raise Rx90Error("empty name in the struct path (expected e.g. rec.act_pos_mot_deg)", file=path, field=name)
    if h5py.is_hdf5(path):  # MATLAB v7.3
        try:
            with h5py.File(path, "r") as handle:
                node: Any = handle
                for depth, part in enumerate(parts):
                    where = ".".join(parts[:depth])
                    if not isinstance(node, h5py.Group):
                        raise Rx90Error(f"{where} is an array of shape {_shape_text(node.shape)}, not a struct: it has no field "
                                        f"{part!r}", file=path, field=name)
                    names = [k for k in node.keys() if not k.startswith("#")]
                    if part not in names:
                        raise Rx90Error(f"no field {part!r} in {where or 'the file'}; {'it' if where else 'the file'} has "
                                        f"{', '.join(names) or 'none'}", file=path, field=name)
                    node = node[part]
                if isinstance(node, h5py.Group):
                    raise Rx90Error(f"is a struct (fields {', '.join(k for k in node.keys() if not k.startswith('#'))}), not an "
                                    "array of numbers: name one of its fields", file=path, field=name)
                matlab_class = node.attrs.get("MATLAB_class", b"")
                matlab_class = matlab_class.decode() if isinstance(matlab_class, bytes) else str(matlab_class)
                if matlab_class in ("char", "cell", "struct", "logical", "function_handle"):
                    raise Rx90Error(f"holds a MATLAB {matlab_class}, expected numbers", file=path, field=name)
                values = node[()]
        except OSError as exc:
            raise Rx90Error(f"not a readable MATLAB v7.3 (HDF5) file ({exc})", file=path) from None
        return _numeric(values, path, name)
    node = _load_v5(path, cache)
    for depth, part in enumerate(parts):
        where = ".".join(parts[:depth])
        names = _v5_fields(node)
        if names is None:
            raise Rx90Error(f"{where} is {_describe_v5(node)}, not a struct: it has no field {part!r}", file=path, field=name)
        if part not in names:
            raise Rx90Error(f"no field {part!r} in {where or 'the file'}; {'it' if where else 'the file'} has "
                            f"{', '.join(names) or 'none'}", file=path, field=name)
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    fields = _v5_fields(node)
    if fields is not None:
        raise Rx90Error(f"is a struct (fields {', '.join(fields)}), not an array of numbers: name one of its fields",
                        file=path, field=name)
    if isinstance(node, np.ndarray) and node.dtype == object:
        raise Rx90Error(f"is {_describe_v5(node)}, expected an array of numbers", file=path, field=name)
    return _numeric(node, path, name)


def time_vector(values: np.ndarray, path: Path, name: str) -> np.ndarray:
    """A time field as a vector (a 1 × n or n × 1 matrix is one)."""
    vector = np.squeeze(values)
    if vector.ndim != 1 or vector.size < 2:
        raise Rx90Error(f"has shape {_shape_text(values.shape)}, expected a vector of sample times [s]", file=path, field=name)
    return vector


def samples_by_joints(values: np.ndarray, path: Path, name: str, *, n_samples: int | None,
                      joint_counts: Sequence[int], time_name: str | None = None) -> np.ndarray:
    """A joint signal (samples, joints), whichever way the file holds it (see the module docstring).

    ``n_samples``: the length of the time vector (None without one); ``joint_counts``: the
    numbers of joints the signal may have (6, or 6 and the number of link-side joints).
    """
    shape = values.shape
    expected = " or ".join(str(k) for k in sorted(set(joint_counts)))
    if values.ndim != 2:
        raise Rx90Error(f"has shape {_shape_text(shape)}, expected a matrix of {expected} joints × samples (either way round)",
                        file=path, field=name)
    if n_samples is not None:
        sample_axes = [axis for axis in (0, 1) if shape[axis] == n_samples]
        if len(sample_axes) == 2:
            raise Rx90Error(f"has shape {_shape_text(shape)}: both axes are as long as the time vector {time_name} "
                            f"({n_samples} samples), so joints and samples cannot be told apart", file=path, field=name)
        if not sample_axes:
            raise Rx90Error(f"has shape {_shape_text(shape)}, but the time vector {time_name} has {n_samples} samples: no axis "
                            "matches it (the signals must hold the same samples)", file=path, field=name)
        joint_axis = 1 - sample_axes[0]
    else:
        joint_axes = [axis for axis in (0, 1) if shape[axis] in joint_counts]
        if len(joint_axes) == 2:
            raise Rx90Error(f"has shape {_shape_text(shape)}: either axis could be the joints; give the time vector (--time "
                            "FILE.mat:FIELD) so the samples axis is known", file=path, field=name)
        if not joint_axes:
            raise Rx90Error(f"has shape {_shape_text(shape)}: neither axis has {expected} joints", file=path, field=name)
        joint_axis = joint_axes[0]
    if shape[joint_axis] not in joint_counts:
        samples = f" (the time vector {time_name} has {n_samples} samples)" if n_samples is not None else ""
        raise Rx90Error(f"has shape {_shape_text(shape)}: {shape[joint_axis]} joints{samples}, expected {expected}", file=path,
                        field=name)
    return values if joint_axis == 1 else values.T


# --------------------------------------------------------------------------------------------
# ROS 2 bags
# --------------------------------------------------------------------------------------------


@dataclass
class JointStateLog:
    """The JointState messages of one topic, joints in the order 1..6.

    ``t`` [s] from the first message; ``position`` [rad], ``velocity`` [rad/s] and ``effort``
    [N·m] (messages, 6) as ROS defines them, ``velocity``/``effort`` None when the messages carry
    none; ``notes``: where the times came from, the names mapped to each joint.
    """

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray | None
    effort: np.ndarray | None
    notes: dict = field(default_factory=dict)


def joint_order(names: Sequence[str], joint_names: Sequence[str] | None, *, where: str) -> list[int]:
    """Indices into ``names`` of joints 1..6: ``joint_names`` (joint 1 first), else the names ending in 1..6."""
    names = list(names)
    if len(set(names)) != len(names):
        raise Rx90Error(f"{where}: repeated joint names {names}", field="--joint-names")
    if joint_names is not None:
        missing = [n for n in joint_names if n not in names]
        if missing:
            raise Rx90Error(f"{where}: no joint {missing[0]!r}; the messages name {', '.join(names)}", field="--joint-names")
        return [names.index(n) for n in joint_names]
    by_number: dict[int, str] = {}
    for name in names:
        match = _TRAILING_NUMBER.search(name)
        if match is None or not 1 <= int(match.group(1)) <= 6 or int(match.group(1)) in by_number:
            by_number = {}
            break
        by_number[int(match.group(1))] = name
    if sorted(by_number) != list(range(1, 7)):
        raise Rx90Error(f"{where}: cannot tell joints 1..6 from the names {', '.join(names)} (expected six names ending in 1..6); "
                        "give --joint-names with six names, joint 1 first", field="--joint-names")
    return [names.index(by_number[j]) for j in range(1, 7)]


def read_joint_states(path: str | Path, topic: str, joint_names: Sequence[str] | None = None) -> JointStateLog:
    """The ``sensor_msgs/msg/JointState`` messages of ``topic`` in the ROS 2 bag folder ``path``."""
    from rosbags.rosbag2 import Reader, ReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise Rx90Error("not found (expected a ROS 2 bag folder with metadata.yaml)", file=path, field="--rosbag")
    label = f"topic {topic}"
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        raise Rx90Error(f"not a readable ROS 2 bag ({' '.join(str(exc).split()) or type(exc).__name__})", file=path,
                        field="--rosbag") from None
    try:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            raise Rx90Error(f"no topic {topic!r}; the bag has {', '.join(topics) or 'no topics'}", file=path, field="--topic")
        wrong = [c.msgtype for c in connections if c.msgtype != JOINT_STATE]
        if wrong:
            raise Rx90Error(f"{label} carries {wrong[0]}, expected {JOINT_STATE}", file=path, field="--topic")
        typestore = get_typestore(Stores.ROS2_HUMBLE)  # JointState is the same message in every ROS 2 release
        stamps, received, rows_q, rows_qd, rows_tau = [], [], [], [], []
        orders: dict[tuple[str, ...], list[int]] = {}
        first_names: tuple[str, ...] | None = None
        has_velocity = has_effort = None
        try:
            for k, (connection, timestamp, raw) in enumerate(reader.messages(connections=connections)):
                msg = typestore.deserialize_cdr(raw, connection.msgtype)
                where = f"{label}, message {k}"
                names = tuple(msg.name)
                if names not in orders:
                    orders[names] = joint_order(names, joint_names, where=where)
                order = orders[names]
                first_names = names if first_names is None else first_names
                n = len(names)
                if len(msg.position) != n:
                    raise Rx90Error(f"{where}: {len(msg.position)} positions for {n} joint names", file=path, field="--topic")
                if has_velocity is None:
                    has_velocity, has_effort = len(msg.velocity) > 0, len(msg.effort) > 0
                for values, has, what in ((msg.velocity, has_velocity, "velocities"), (msg.effort, has_effort, "efforts")):
                    if len(values) != (n if has else 0):
                        raise Rx90Error(f"{where}: {len(values)} {what} for {n} joint names (message 0 has "
                                        f"{n if has else 0})", file=path, field="--topic")
                stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
                received.append(int(timestamp))
                rows_q.append(np.asarray(msg.position, float)[order])
                if has_velocity:
                    rows_qd.append(np.asarray(msg.velocity, float)[order])
                if has_effort:
                    rows_tau.append(np.asarray(msg.effort, float)[order])
        except (ReaderError, ValueError, KeyError, AssertionError) as exc:  # a truncated or corrupt message
            raise Rx90Error(f"cannot read the messages of {label} ({' '.join(str(exc).split()) or type(exc).__name__})",
                            file=path, field="--topic") from None
    finally:
        reader.close()
    if len(stamps) < 2:
        raise Rx90Error(f"{label} has {len(stamps)} message(s), expected a log", file=path, field="--topic")
    use_stamps = any(stamps)
    ns = np.asarray(stamps if use_stamps else received, dtype=np.int64)
    t = (ns - ns[0]).astype(float) * 1e-9
    order = orders[first_names]
    notes = {
        "topic": topic,
        "time": "header.stamp" if use_stamps else "the bag's receive time (every header.stamp is zero)",
        "time_origin_ns": int(ns[0]),
        "joint_names": [first_names[i] for i in order],
        "messages": len(stamps),
    }
    return JointStateLog(t, np.vstack(rows_q), np.vstack(rows_qd) if has_velocity else None,
                         np.vstack(rows_tau) if has_effort else None, notes)
