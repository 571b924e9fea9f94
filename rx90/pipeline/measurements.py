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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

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
    return Measurement(path, t, q, tau, qd, qdd, period_index, repeat, rate, prov, columns)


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


def parse_window(text: str) -> tuple[float, float]:
    """``START:END`` in seconds (e.g. ``12.5:40``) -> (start, end), end > start >= 0."""
    parts = str(text).split(":")
    try:
        start, end = (float(v) for v in parts)
    except ValueError:
        raise Rx90Error(f"expected START:END in seconds, e.g. 12.5:40, got {text!r}", field="--window") from None
    if not (np.isfinite(start) and np.isfinite(end)) or start < 0 or end <= start:
        raise Rx90Error(f"a window needs 0 <= START < END, got {text!r}", field="--window")
    return start, end


def _window_samples(m: Measurement, window: tuple[float, float], bandwidth_hz) -> Samples:
    start, end = window
    if m.repeat is not None and np.unique(m.repeat).size > 1:
        raise Rx90Error("time windows select stretches of one continuous log; this file has repeats (their times "
                        "restart), split it first", file=m.path, field="--window")
    rows = np.flatnonzero((m.t >= start - 1e-9) & (m.t <= end + 1e-9))
    if rows.size < 10:
        raise Rx90Error(f"window {start:g}:{end:g} s holds {rows.size} samples; the log covers "
                        f"{m.t[0]:g} to {m.t[-1]:g} s", file=m.path, field="--window")
    sel = slice(rows[0], rows[-1] + 1)
    qd = None if m.qd is None else m.qd[sel]
    qdd = None if m.qdd is None else m.qdd[sel]
    return _non_periodic(m, m.t[sel] - m.t[rows[0]], m.q[sel], m.tau[sel], qd, qdd, 1, bandwidth_hz,
                         f"{m.path.name} [{start:g}, {end:g}] s")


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
        rows = np.flatnonzero((m.t >= window[0] - 1e-9) & (m.t <= window[1] + 1e-9))
    elif m.repeat is not None:
        rows = np.flatnonzero(m.repeat == m.repeat[0])  # one repeat: their times restart
    else:
        rows = np.arange(m.t.size)
    if rows.size < 10:
        raise Rx90Error(f"window {window[0]:g}:{window[1]:g} s holds {rows.size} samples; the log covers "
                        f"{m.t[0]:g} to {m.t[-1]:g} s", file=m.path, field="--window")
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
            noise = s.noise_std
            if noise is None:
                noise = spectral_noise(s.tau, s.sample_rate_hz, 2.0 * filt.cutoff_hz)
            records.append(Record(s.t, s.q, s.qd, s.qdd, s.tau, s.sample_rate_hz, s.periodic, filt, noise, s.label,
                                  q_ref=s.q_ref))
            all_samples.append(s)
    return records, all_samples

