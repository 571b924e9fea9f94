"""Thesis 5.5 behaviours of the shipped seams, simulated with the config's priors (no identification).

Straight line (thesis 5.5.1, figs 5.10, C.2, C.3): at 300 mm/s and above the largest excursion of
the focal point sits at the velocity reversal of joints 2, 3 and 5 (where the line passes closest
to axis 1), not at the acceleration or deceleration phases. Reproduced at 300 mm/s; at 500 mm/s
(and 400) the mid-deceleration peak (lateral, joints 1, 3 and 4) is larger with the tilted laser
head, so that case is an expected failure, kept to show when it changes.

Corner with orientation following (thesis 5.5.2): at 100 mm/s a radius of 50 mm trips the
following-error limit of joint 4; at 50 mm/s a radius of 40 mm passes.
"""

from __future__ import annotations

import numpy as np
import pytest

from rx90.config import load_seam_config
from rx90.model.seam.geometry import seam_path
from rx90.pipeline.simulate import joint_path, run_one

from conftest import ROOT

SEAMS = ROOT / "configs" / "seams"


def _reversal_time(qd_ref: np.ndarray, t: np.ndarray, joint: int) -> float:
    qd = qd_ref[:, joint - 1]
    flips = np.flatnonzero(np.sign(qd[:-1]) * np.sign(qd[1:]) < 0)
    assert flips.size == 1, f"joint {joint} reverses {flips.size} times"
    return float(t[flips[0]])


@pytest.mark.parametrize("speed", [0.3, pytest.param(0.5, marks=pytest.mark.xfail(
    strict=True, reason="thesis behaviour not reproduced (issue #8): in this rigid model the reversal error does "
                        "not grow with speed, and at 500 mm/s the deceleration peak (0.039 mm) exceeds the reversal "
                        "peak (0.033 mm); with the elastic joints (--flexibility) the reversal error grows but the "
                        "stop's 10 Hz ringing is larger below 500 mm/s; strict, so a model change that reproduces it shows"))])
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


@pytest.mark.parametrize("speed, radius, tripping_joint", [(0.1, 0.05, 4), (0.1, 0.1, None), (0.05, 0.04, None)])
def test_corner_follow_joint_4_trips_at_50_mm_and_100_mm_s(rx90b, speed, radius, tripping_joint):
    seam = load_seam_config(SEAMS / "corner_follow.yaml")
    run = run_one(rx90b, seam, speed=speed, radius=radius)
    stop = run.summary["emergency_stop"]
    if tripping_joint is None:
        assert stop is None, stop
        limit = np.asarray(rx90b.config.controller.following_error_limit)
        assert np.argmax(np.asarray(run.summary["max_abs_joint_error_rad"]) / limit) == 3  # joint 4 the closest
    else:
        assert stop is not None and stop["joint"] == tripping_joint
        blend = next(p for p in seam_path(seam, speed=speed, radius=radius).geometry.pieces if p.kind == "blend")
        assert blend.s0 <= stop["distance_mm"] * 1e-3 <= blend.s0 + blend.length  # in the corner


def test_curvature_continuous_blend_lifts_the_corner_limit(rx90b):
    """The corner limit comes from the curvature step where the arc blend meets the lines.

    With the thesis's blend (a cubic close to the arc) the following head's yaw rate jumps from 0
    to v/r at the corner's entry, and joint 4 trips there at r = 50 mm (the test above). A blend
    whose curvature rises from 0 (``blend: g2``, peak curvature still 1/r) welds r = 50 mm at
    100 mm/s inside the tolerance, with the peak error a fraction of the arc's at r = 100 mm.
    """
    seam = load_seam_config(SEAMS / "corner_follow.yaml")
    smooth = seam.model_copy(update={"blend": "g2"})
    run = run_one(rx90b, smooth, speed=0.1, radius=0.05)
    assert run.summary["emergency_stop"] is None
    assert run.summary["out_of_tolerance"] == []
    arc_100 = run_one(rx90b, seam, speed=0.1, radius=0.1)
    g2_100 = run_one(rx90b, smooth, speed=0.1, radius=0.1)
    peak = lambda r: max(r.summary["max_abs_error_y_mm"], r.summary["max_abs_error_z_mm"])  # noqa: E731
    assert peak(g2_100) < 0.5 * peak(arc_100)


def test_corner_fixed_vertical_error_in_the_corner_grows_as_the_radius_shrinks(rx90b):
    """Thesis 5.5.3: fixed head orientation, 100 mm/s, r from 50 mm down to 2.5 mm."""
    seam = load_seam_config(SEAMS / "corner_fixed.yaml")
    peaks = []
    for radius in (0.05, 0.01, 0.0025):
        run = run_one(rx90b, seam, speed=0.1, radius=radius)
        blend = next(p for p in seam_path(seam, radius=radius).geometry.pieces if p.kind == "blend")
        distance = run.table["distance"].to_numpy()
        corner = (distance >= blend.s0 - 0.02) & (distance <= blend.s0 + blend.length + 0.04)
        peaks.append(np.abs(run.table["error_z"].to_numpy()[corner]).max())
    assert peaks[0] < peaks[1] < peaks[2], peaks
