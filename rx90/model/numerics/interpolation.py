"""Interpolation weights shared by the model modules (pure numpy, no I/O)."""

from __future__ import annotations

import numpy as np


def hermite_weights(s):
    """Cubic Hermite basis (h00, h10, h01, h11) at s in [0, 1] (any shape).

    y(s) = h00 y0 + h10 dt y0' + h01 y1 + h11 dt y1' on an interval of length dt.
    """
    s = np.asarray(s, float)
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
