"""Thesis 5.5 behaviours of the shipped seams, simulated with the config's priors (no identification).

Straight line (thesis 5.5.1, figs 5.10, C.2, C.3): at 300 mm/s and above the largest excursion of
the focal point sits at the velocity reversal of joints 2, 3 and 5 (where the line passes closest
to axis 1), not at the acceleration or deceleration phases.
"""

from __future__ import annotations

import numpy as np
import pytest

from rx90.config import load_seam_config
from rx90.model.seam import seam_path
from rx90.pipeline.simulate import joint_path, run_one

from conftest import ROOT

SEAMS = ROOT / "configs" / "seams"


def _reversal_time(qd_ref: np.ndarray, t: np.ndarray, joint: int) -> float:
    qd = qd_ref[:, joint - 1]
    flips = np.flatnonzero(np.sign(qd[:-1]) * np.sign(qd[1:]) < 0)
    assert flips.size == 1, f"joint {joint} reverses {flips.size} times"
    return float(t[flips[0]])


@pytest.mark.parametrize("speed", [0.3, 0.5])
def test_line_largest_error_at_the_reversal_of_joints_2_3_5(rx90b, speed):
    seam = load_seam_config(SEAMS / "line.yaml")
    sp = seam_path(seam, speed=speed)
    _, qd_ref = joint_path(rx90b, seam, sp)
    t_rev = [_reversal_time(qd_ref, sp.path.t, j) for j in (2, 3, 5)]
    assert max(t_rev) - min(t_rev) < 0.02  # one event, where the line passes closest to axis 1
    run = run_one(rx90b, seam, speed=speed)
    table = run.table
    error = np.hypot(table["error_y"], table["error_z"]).to_numpy()
    t = table["t"].to_numpy()
    window = (t >= min(t_rev)) & (t <= max(t_rev) + 0.25)  # the servo's response to the friction reversal
    assert error[window].max() > error[~window].max()
    assert run.summary["emergency_stop"] is None
