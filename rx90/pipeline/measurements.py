"""Reading measurement/1 files and turning them into (q, qd, qdd, tau) samples.

One place for what identify, validate and diagnose all need: the schema and column checks (NaN,
a non-uniform time base, missing torque columns, a robot mismatch), motor currents converted to
joint-side torque with the robot config (thesis 2.6), repeats averaged, the first and last period
of periodic excitation data dropped (thesis 4.4.2), and joint velocities and accelerations from
the file, else by Fourier-domain differentiation for periodic data, else by a zero-phase filter.

Column layout (DESIGN.md "measurement/1"): ``t`` [s], ``q1..q6`` [rad], ``tau1..tau6`` [N·m]
(or ``i1..i6`` [A]), optional ``qd1..6``, ``qdd1..6``, ``qr1..6``, ``period``, ``repeat``,
``temperature1..6``. Metadata (provenance extra): ``robot``, ``experiment``, ``sample_rate_hz``,
and for periodic excitation ``period_s`` and ``fourier`` (``omega0``, ``harmonics``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, load_table
from rx90.errors import Rx90Error

MEASUREMENT_SCHEMA = "measurement/1"
JOINTS = range(1, 7)
Q = [f"q{j}" for j in JOINTS]
TAU = [f"tau{j}" for j in JOINTS]
CURRENT = [f"i{j}" for j in JOINTS]
QD = [f"qd{j}" for j in JOINTS]
QDD = [f"qdd{j}" for j in JOINTS]
FILTER_CUTOFF_HZ = 10.0  # zero-phase low-pass for non-periodic data: below the ~10 Hz arm mode


@dataclass
class Measurement:
    """A validated measurement: uniform samples, joint-side torques, its metadata."""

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
    frame: pd.DataFrame = field(repr=False)

    @property
    def meta(self) -> dict:
        return self.provenance.extra

    @property
    def period_s(self) -> float | None:
        value = self.meta.get("period_s")
        return None if value is None else float(value)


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

    def __len__(self) -> int:
        return self.t.shape[0]


def load_measurement(path: str | Path, robot=None) -> Measurement:
    """Read and check a measurement/1 file; ``robot`` (a Robot) converts currents and checks the name."""
    path = Path(path)
    df, prov = load_table(path, MEASUREMENT_SCHEMA, required_columns=["t", *Q])
    have_tau = all(c in df.columns for c in TAU)
    have_current = all(c in df.columns for c in CURRENT)
    if not have_tau and not have_current:
        missing = [c for c in TAU if c not in df.columns]
        raise Rx90Error(f"missing torque columns {missing} (or motor currents i1..i6)", file=path, field=missing[0])
    numeric = ["t", *Q, *(TAU if have_tau else CURRENT)]
    numeric += [c for c in (*QD, *QDD, "period", "repeat") if c in df.columns]
    for column in numeric:
        values = pd.to_numeric(df[column], errors="coerce").to_numpy(float) if df[column].dtype == object else df[column].to_numpy(float)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise Rx90Error(f"NaN or non-numeric value at row {int(bad[0])} ({bad.size} bad rows)", file=path, field=column)
    t = df["t"].to_numpy(float)
    if t.size < 10:
        raise Rx90Error(f"only {t.size} samples", file=path, field="t")
    name = prov.extra.get("robot")
    if robot is not None and name is not None and name != robot.name:
        raise Rx90Error(f"measured on robot {name!r}, but the robot config is {robot.name!r}", file=path, field="robot")
    repeat = df["repeat"].to_numpy(int) if "repeat" in df.columns else None
    rate = prov.extra.get("sample_rate_hz")
    _check_uniform(path, t, repeat, rate)
    rate = float(rate) if rate is not None else float(1.0 / np.median(np.diff(t[: _first_repeat_length(repeat, t.size)])))
    q = df[Q].to_numpy(float)
    if have_tau:
        tau = df[TAU].to_numpy(float)
    else:
        if robot is None:
            raise Rx90Error("the file has motor currents i1..i6; give the robot config to convert them (thesis 2.6)", file=path, field="i1")
        tau = robot.motor_torque_from_current(df[CURRENT].to_numpy(float))
    qd = df[QD].to_numpy(float) if all(c in df.columns for c in QD) else None
    qdd = df[QDD].to_numpy(float) if all(c in df.columns for c in QDD) else None
    period_index = df["period"].to_numpy(int) if "period" in df.columns else None
    return Measurement(path, t, q, tau, qd, qdd, period_index, repeat, rate, prov, df)


def _first_repeat_length(repeat: np.ndarray | None, n: int) -> int:
    if repeat is None:
        return n
    return int(np.sum(repeat == repeat[0]))


def _check_uniform(path: Path, t: np.ndarray, repeat: np.ndarray | None, rate) -> None:
    groups = [t] if repeat is None else [t[repeat == r] for r in np.unique(repeat)]
    for times in groups:
        dt = np.diff(times)
        if dt.size == 0:
            continue
        expected = 1.0 / float(rate) if rate is not None else float(np.median(dt))
        if expected <= 0 or np.any(np.abs(dt - expected) > 1e-6 * max(expected, 1e-9) + 1e-9):
            k = int(np.argmax(np.abs(dt - expected)))
            raise Rx90Error(
                f"time base is not uniform: step {dt[k]:.6g} s at row {k + 1}, expected {expected:.6g} s", file=path, field="t"
            )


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
    if q.shape[0] > 30 and cutoff_hz < 0.5 * sample_rate_hz:
        sos = butter(4, cutoff_hz, fs=sample_rate_hz, output="sos")
        q = sosfiltfilt(sos, q, axis=0)
    qd = np.gradient(q, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    return q, qd, qdd


def to_samples(m: Measurement, *, drop_edge_periods: bool = True, bandwidth_hz: float | None = None) -> Samples:
    """Average repeats, drop the first and last period of periodic data, derive qd and qdd.

    Periodic data (metadata ``period_s`` and a ``period`` column): the kept periods of all repeats
    are averaged into one period, then differentiated in the Fourier domain up to ``bandwidth_hz``
    (default: the excitation's highest harmonic, metadata ``fourier.harmonics`` and ``omega0``,
    else 10 Hz). A band above the excitation's keeps the closed loop's own motion (its response to
    friction reversals), which the measured torque contains too.
    Otherwise repeats of equal length are averaged and a zero-phase filter gives the derivatives.
    Velocities and accelerations in the file take precedence over derived ones.
    """
    if bandwidth_hz is not None and not 0.0 < float(bandwidth_hz) < 0.5 * m.sample_rate_hz:
        raise Rx90Error(f"the derivative band limit must lie between 0 and the Nyquist frequency "
                        f"{0.5 * m.sample_rate_hz:g} Hz, got {bandwidth_hz}", file=m.path, field="--bandwidth")
    period_s = m.period_s
    if period_s is not None and m.period_index is not None:
        periods = np.unique(m.period_index)
        keep = periods[1:-1] if drop_edge_periods and periods.size > 2 else periods
        n_per = int(round(period_s * m.sample_rate_hz))
        repeats = np.unique(m.repeat) if m.repeat is not None else np.array([0])
        stacks_q, stacks_tau, stacks_qd, stacks_qdd = [], [], [], []
        for r in repeats:
            for k in keep:
                rows = (m.period_index == k) & ((m.repeat == r) if m.repeat is not None else True)
                idx = np.flatnonzero(rows)
                if idx.size < n_per:
                    raise Rx90Error(f"period {k} of repeat {r} has {idx.size} samples, expected {n_per}", file=m.path, field="period")
                idx = idx[:n_per]
                stacks_q.append(m.q[idx])
                stacks_tau.append(m.tau[idx])
                if m.qd is not None and m.qdd is not None:
                    stacks_qd.append(m.qd[idx])
                    stacks_qdd.append(m.qdd[idx])
        q = np.mean(stacks_q, axis=0)
        tau = np.mean(stacks_tau, axis=0)
        t = np.arange(n_per) / m.sample_rate_hz
        if stacks_qd:
            qd, qdd = np.mean(stacks_qd, axis=0), np.mean(stacks_qdd, axis=0)
            method = "file"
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
        return Samples(t, q, qd, qdd, tau, method, len(stacks_q), m.sample_rate_hz, periodic=True)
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
    if qd_file is not None and qdd_file is not None:
        return Samples(t, q, qd_file, qdd_file, tau, "file", count, m.sample_rate_hz)
    q_f, qd, qdd = filtered_derivatives(q, m.sample_rate_hz)
    return Samples(t, q_f, qd, qdd, tau, f"zero-phase Butterworth {FILTER_CUTOFF_HZ:g} Hz + central differences", count,
                   m.sample_rate_hz)
