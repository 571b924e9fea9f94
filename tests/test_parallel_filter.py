"""The parallel filter (issue #15): block filtering equals filtering the whole record, the periodic
projection is exact, decimation keeps the same samples however the record is cut, bad settings refused."""

from __future__ import annotations

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.identification.parallel_filter import ParallelFilter, default_filter, filter_blocks, motion_bandwidth


def test_blocks_equal_the_whole_record():
    rng = np.random.default_rng(0)
    rate = 5000.0
    t = np.arange(60_000) / rate
    x = np.column_stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.4 * t) ** 3]) + 0.01 * rng.standard_normal((t.size, 2))
    filt = ParallelFilter(12.0, 50, rate, periodic=False)
    whole = filt.apply(x)
    pieces = []
    for load_start, load_stop, keep_start, keep_stop in filter_blocks(t.size, filt, 3 * filt.margin_samples):
        y = filt.lowpass(x[load_start:load_stop])[keep_start - load_start : keep_stop - load_start]
        pieces.append(y[filt.keep_rows(keep_stop - keep_start, keep_start)])
    blocked = np.concatenate(pieces)
    assert len(pieces) > 3 and blocked.shape == whole.shape
    assert np.max(np.abs(blocked - whole)) < 1e-6 * np.max(np.abs(whole))


def test_periodic_projection_keeps_the_band_exactly():
    rate, n = 250.0, 2000
    t = np.arange(n) / rate
    inside = np.sin(2 * np.pi * 1.0 * t) + 0.5 * np.cos(2 * np.pi * 3.0 * t)
    outside = 0.2 * np.sin(2 * np.pi * 20.0 * t)
    filt = ParallelFilter(5.0, 1, rate, periodic=True)
    np.testing.assert_allclose(filt.lowpass((inside + outside)[:, None])[:, 0], inside, atol=1e-12)


def test_decimation_keeps_record_samples_wherever_a_block_starts():
    filt = ParallelFilter(10.0, 7, 1000.0, periodic=False)
    whole = filt.keep_rows(1000)
    assert np.array_equal(whole, np.arange(0, 1000, 7))
    assert np.array_equal(300 + filt.keep_rows(700, 300), whole[whole >= 300])


def test_default_filter_and_bad_settings():
    f = default_filter(5000.0, periodic=False, motion_band_hz=2.0)
    assert f.cutoff_hz == pytest.approx(10.0) and f.decimation == 200  # 2500 / (1.25 x 10)
    with pytest.raises(Rx90Error, match="Nyquist"):
        ParallelFilter(300.0, 1, 500.0, periodic=False)
    with pytest.raises(Rx90Error, match="aliasing"):
        ParallelFilter(10.0, 100, 1000.0, periodic=False)
    with pytest.raises(Rx90Error, match="does not move"):
        motion_bandwidth(np.zeros((100, 6)), 1000.0)
