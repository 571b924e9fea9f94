"""Parallel filtering and decimation of the identification problem (Gautier 1997; Gautier & Poignet 2001).

The measured torque and every column of the regressor (thesis 4.29) pass through the *same*
zero-phase low-pass and are then decimated by the same factor, so that the least-squares problem
(4.35) compares like with like: what the filter removes from the torque (noise, the closed loop's
fast micro-motion at reversals that the band-limited q cannot reproduce, quantisation) it removes
from the model as well. The thesis filters only the motion; the torque was boxcar-averaged but
never low-passed, which left 0.1-2 % residual even with the true parameters.

Two filters, one for each kind of record:

* **periodic** (one averaged period of a Fourier excitation, thesis 4.4.1): the exact projection on
  the harmonics up to the cut-off (FFT, no transient, no phase), then every K-th sample;
* **non-periodic** (point-to-point logs with standstills, at kHz rates): a 4th-order Butterworth run
  forward and backward (``sosfiltfilt``), then every K-th sample. Long records are filtered in
  overlapping blocks (:func:`filter_blocks`) with a margin long enough for the filter's response to
  have died out, so the result equals filtering the whole record (to rounding, tested) while the
  memory stays bounded.

The cut-off comes from the motion's bandwidth (:func:`motion_bandwidth`): the torque of a rigid
arm is a smooth function of (q, q̇, q̈), whose spectrum reaches a few times the motion's highest
frequency; ``CUTOFF_FACTOR`` of it keeps that content. The decimation factor keeps the new Nyquist
frequency ``NYQUIST_MARGIN`` above the cut-off.

Public API: ``ParallelFilter`` (``cutoff_hz``, ``decimation``, ``apply``, ``keep_rows``),
``motion_bandwidth``, ``default_filter``, ``filter_blocks``, ``CUTOFF_FACTOR``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rx90.errors import Rx90Error

#: Cut-off of the parallel filter as a multiple of the motion's bandwidth (the torque of the
#: rigid arm is a smooth function of q, q̇, q̈: products of a few harmonics of the motion).
CUTOFF_FACTOR = 5.0
#: The decimated Nyquist frequency is at least this factor above the cut-off.
NYQUIST_MARGIN = 1.25
#: Share of the joint-velocity power below the motion's bandwidth (non-periodic records).
POWER_SHARE = 0.999
BUTTERWORTH_ORDER = 4
#: Columns low-passed at once by :meth:`ParallelFilter.lowpass_rows` (a 40 000-sample block: 20 MB each).
COLUMN_CHUNK = 64


def motion_bandwidth(qd: np.ndarray, sample_rate_hz: float, share: float = POWER_SHARE) -> float:
    """Frequency [Hz] below which ``share`` of the joint-velocity power lies (all joints pooled).

    For a point-to-point record with standstills; the velocity (rather than the angle) weights the
    frequencies as the dynamics do. At least two frequency bins.
    """
    qd = np.asarray(qd, float)
    spectrum = np.abs(np.fft.rfft(qd - qd.mean(axis=0), axis=0)) ** 2
    power = spectrum.sum(axis=1)
    freq = np.fft.rfftfreq(qd.shape[0], d=1.0 / sample_rate_hz)
    total = power.sum()
    if not np.isfinite(total) or total <= 0.0:
        raise Rx90Error("the record does not move: no motion bandwidth to filter with", field="q")
    k = int(np.searchsorted(np.cumsum(power) / total, share))
    return float(max(freq[min(k, freq.size - 1)], 2.0 * freq[1]))


def check_cutoff(cutoff_hz: float, sample_rate_hz: float) -> None:
    """Refuse a cut-off [Hz] that is not strictly between 0 and the record's Nyquist frequency."""
    nyquist = 0.5 * float(sample_rate_hz)
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist):
        raise Rx90Error(f"the parallel-filter cut-off must lie strictly between 0 and the record's Nyquist frequency "
                        f"{nyquist:g} Hz (sampled at {float(sample_rate_hz):g} Hz), got {cutoff_hz:g} Hz", field="--cutoff")


@dataclass(frozen=True)
class ParallelFilter:
    """The one low-pass + decimation applied to the torque and to every regressor column.

    ``cutoff_hz`` [Hz], ``decimation`` K (keep every K-th sample), ``sample_rate_hz`` of the
    record, ``periodic``: the record is exactly one period (FFT projection) or not (Butterworth,
    forward-backward).
    """

    cutoff_hz: float
    decimation: int
    sample_rate_hz: float
    periodic: bool

    def __post_init__(self):
        nyquist = 0.5 * self.sample_rate_hz
        check_cutoff(self.cutoff_hz, self.sample_rate_hz)
        if int(self.decimation) != self.decimation or self.decimation < 1:
            raise Rx90Error(f"the decimation must be a whole number >= 1, got {self.decimation}", field="--decimate")
        if self.cutoff_hz * self.decimation > nyquist * (1 + 1e-9):
            raise Rx90Error(f"decimating by {self.decimation} puts the new Nyquist frequency "
                            f"{nyquist / self.decimation:g} Hz below the cut-off {self.cutoff_hz:g} Hz (aliasing)",
                            field="--decimate")

    @property
    def output_rate_hz(self) -> float:
        return self.sample_rate_hz / self.decimation

    @property
    def margin_samples(self) -> int:
        """Samples the Butterworth response needs to die out: 8 periods of the cut-off (its impulse
        response has decayed below 1e-7 of its peak by then)."""
        return int(math.ceil(8.0 * self.sample_rate_hz / self.cutoff_hz))

    def describe(self) -> str:
        kind = "Fourier band" if self.periodic else f"Butterworth {BUTTERWORTH_ORDER}, forward-backward"
        return f"{kind} <= {self.cutoff_hz:.3g} Hz, decimated by {self.decimation} to {self.output_rate_hz:.4g} Hz"

    def as_dict(self) -> dict:
        return {"cutoff_hz": float(self.cutoff_hz), "decimation": int(self.decimation),
                "sample_rate_hz": float(self.sample_rate_hz), "periodic": bool(self.periodic), "description": self.describe()}

    def keep_rows(self, n: int, offset: int = 0) -> np.ndarray:
        """Indices (into a block starting at record sample ``offset``) of the samples decimation keeps."""
        first = (-offset) % self.decimation
        return np.arange(first, n, self.decimation)

    def lowpass(self, x: np.ndarray) -> np.ndarray:
        """The zero-phase low-pass along axis 0 (no decimation)."""
        x = np.asarray(x, float)
        n = x.shape[0]
        if self.periodic:
            spectrum = np.fft.rfft(x, axis=0)
            freq = np.fft.rfftfreq(n, d=1.0 / self.sample_rate_hz)
            spectrum[freq > self.cutoff_hz] = 0.0
            return np.fft.irfft(spectrum, n=n, axis=0)
        from scipy.signal import butter, sosfiltfilt

        sos = butter(BUTTERWORTH_ORDER, self.cutoff_hz, fs=self.sample_rate_hz, output="sos")
        if n <= 3 * (2 * sos.shape[0] + 1):
            raise Rx90Error(f"a record of {n} samples is too short for the parallel filter", field="t")
        return sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=min(n - 1, self.margin_samples))

    def lowpass_rows(self, x: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """:meth:`lowpass` of a 2-D ``x`` (samples, columns) at ``rows`` only, filtering ``COLUMN_CHUNK``
        columns at a time: the filter's temporaries stay a few columns wide, the result is the same."""
        x = np.asarray(x, float)
        out = np.empty((len(rows),) + x.shape[1:])
        for start in range(0, x.shape[1], COLUMN_CHUNK):
            out[:, start : start + COLUMN_CHUNK] = self.lowpass(x[:, start : start + COLUMN_CHUNK])[rows]
        return out

    def apply(self, x: np.ndarray, offset: int = 0) -> np.ndarray:
        """Low-pass, then keep every K-th sample (record samples offset, offset + K, ...)."""
        y = self.lowpass(x)
        return y[self.keep_rows(y.shape[0], offset)]


def default_filter(sample_rate_hz: float, *, periodic: bool, motion_band_hz: float,
                   cutoff_hz: float | None = None, decimation: int | None = None) -> ParallelFilter:
    """The parallel filter for a record: cut-off ``CUTOFF_FACTOR`` x its motion band (or ``cutoff_hz``),
    capped below the Nyquist frequency, and the largest decimation that keeps ``NYQUIST_MARGIN``."""
    nyquist = 0.5 * sample_rate_hz
    cutoff = float(cutoff_hz) if cutoff_hz is not None else min(CUTOFF_FACTOR * float(motion_band_hz), 0.8 * nyquist)
    check_cutoff(cutoff, sample_rate_hz)
    if decimation is not None and (int(decimation) != decimation or decimation < 1):
        raise Rx90Error(f"the decimation must be a whole number >= 1, got {decimation}", field="--decimate")
    if decimation is None:
        decimation = max(int(math.floor(nyquist / (NYQUIST_MARGIN * cutoff))), 1)
    return ParallelFilter(cutoff, int(decimation), float(sample_rate_hz), bool(periodic))


def filter_blocks(n: int, filt: ParallelFilter, block: int):
    """Overlapping blocks for filtering a long non-periodic record piecewise.

    Yields (load_start, load_stop, keep_start, keep_stop): filter samples [load_start, load_stop),
    use the filtered samples [keep_start, keep_stop) (record indices); the kept stretches tile
    [0, n) and each lies at least ``filt.margin_samples`` inside its loaded block (or at the record's
    end), where the forward-backward filter equals that of the whole record. A periodic record is
    one block (its filter is a projection over the whole period).
    """
    if filt.periodic or n <= block + 2 * filt.margin_samples:
        yield 0, n, 0, n
        return
    margin = filt.margin_samples
    block = max(int(block), filt.decimation)
    block -= block % filt.decimation  # kept stretches start on decimated samples
    for start in range(0, n, block):
        stop = min(start + block, n)
        yield max(start - margin, 0), min(stop + margin, n), start, stop
