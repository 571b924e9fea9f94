"""Samples near drive current saturation are left out of the tracking fit (rx90.model.closed_loop.tracking_fit.saturation_mask,
TrackingRecord.usable, rx90.pipeline.fit_tracking's records from a log's tau columns).

Where a drive runs at its current limit the tracking error is the limit's, not the friction's or the
cabinet's: those samples, a lead before and the loop's recovery after, must weigh nothing in any cost.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rx90.artefacts import Provenance, save_table
from rx90.errors import Rx90Error
from rx90.model.closed_loop.tracking_fit import (LEAD_S, RECOVERY_S, SATURATION_SHARE, TrackingRecord, choose_controller,
                                     fit_presliding, saturation_mask, windowed_mismatch)
from rx90.pipeline.fit_tracking import _tracking_record
from rx90.pipeline.models import robot_from_params
from rx90.schemas import MEASUREMENT

from test_tracking_fit import RX90B, _measure, _reference

#: an exactly representable grid: 1/8 s per sample, lead 2 samples, recovery 4 samples
STEP, LEAD, RECOVERY = 0.125, 0.25, 0.5
LIMITS = np.array([5.0, 2.0, 1.5, 1.0, 1.0, 2.0])  # A


def _mask(current):
    return saturation_mask(np.arange(current.shape[0]) * STEP, current, LIMITS, share=0.9, lead_s=LEAD, recovery_s=RECOVERY)


def _expected(n, *spans):
    """True except samples first - 2 .. last + 4 of each (first, last) saturated span (clipped at the ends)."""
    usable = np.ones(n, bool)
    for first, last in spans:
        usable[max(first - 2, 0): last + 5] = False
    return usable


def test_a_saturated_stretch_is_left_out_from_the_lead_before_to_the_recovery_after():
    current = np.zeros((60, 6))
    current[10:13, 2] = 0.9 * LIMITS[2]  # at the share exactly: saturated
    np.testing.assert_array_equal(_mask(current), _expected(60, (10, 12)))
    assert _mask(current)[[7, 17]].all() and not _mask(current)[[8, 16]].any()  # both ends inclusive


def test_several_stretches_on_several_joints_either_sign_each_get_their_own_interval():
    current = np.zeros((80, 6))
    current[0:2, 0] = -4.6  # at the start (the lead clipped), negative: |i| counts
    current[20, 3] = 0.95  # one sample, joint 4's limit 1 A
    current[22:24, 5] = 1.9  # overlapping the last one's recovery: one merged interval
    current[50:53, 1] = -2.5  # beyond the limit
    current[78:, 4] = 1.0  # at the end (the recovery clipped)
    np.testing.assert_array_equal(_mask(current), _expected(80, (0, 1), (20, 20), (22, 23), (50, 52), (78, 79)))


def test_nothing_saturated_leaves_every_sample_and_the_limits_are_per_joint():
    current = np.zeros((40, 6))
    current[:, 0] = 0.99 * 0.9 * LIMITS[0]  # just below the share, all along
    current[5:9, 3] = 0.899  # 0.899 A: below joint 4's 0.9 A ...
    assert _mask(current).all()
    current[5:9, 3] = 0.0
    current[5:9, 0] = 0.95  # ... while 0.95 A is saturation on joint 4 but nothing on joint 1 (5 A)
    assert _mask(current).all()
    current[5:9, 3] = 0.95
    np.testing.assert_array_equal(_mask(current), _expected(40, (5, 8)))


def test_the_defaults_lead_twenty_ms_and_recover_a_tenth_of_a_second():
    t = np.arange(0.0, 2.0, 0.004)
    current = np.zeros((t.size, 6))
    hot = (t > 1.0 - 1e-9) & (t < 1.2 + 1e-9)
    current[hot, 1] = SATURATION_SHARE * 2.0
    usable = saturation_mask(t, current, LIMITS)
    left_out = t[~usable]
    assert left_out[0] == pytest.approx(1.0 - LEAD_S, abs=0.0041) and left_out[-1] == pytest.approx(1.2 + RECOVERY_S, abs=0.0041)
    assert np.all(np.diff(np.flatnonzero(~usable)) == 1)  # one stretch


def _coupled_wrist_torques(robot, n=50):
    """Joint torques (n, 6) whose motor 5 current is 1.1 i_max on samples 20..24 through the n56 coupling
    (thesis 2.6: T^(m) = T^T K i, motor 6 drives joints 5 and 6): joint 5's torque alone is within its
    motor's limit (0.8 i_max), joint 6's within motor 6's."""
    i_max = np.asarray(robot.config.drive.max_current, float)
    current = np.zeros((n, 6))
    current[:, 4] = 0.8 * i_max[4]
    current[20:25, 4] = 1.1 * i_max[4]
    current[20:25, 5] = -0.6 * i_max[5]
    torque = current @ (robot.gear_matrix.T @ np.diag(robot.motor_constant)).T
    return torque, current, i_max


def test_the_coupled_wrist_saturates_on_the_motor_currents_not_the_joint_torques(rx90b):
    torque, current, i_max = _coupled_wrist_torques(rx90b)
    np.testing.assert_allclose(rx90b.current_from_motor_torque(torque), current, atol=1e-12)
    # each joint's torque over its own gear and motor constant stays below the limit: the coupling does it
    per_joint = torque / (np.diag(rx90b.gear_matrix) * rx90b.motor_constant)
    assert np.all(np.abs(per_joint) < SATURATION_SHARE * i_max)
    t = np.arange(torque.shape[0]) * 0.004
    usable = saturation_mask(t, rx90b.current_from_motor_torque(torque), i_max)
    assert not usable[20:25].any() and usable[:15].all() and usable[50:].all()
    assert not usable[19] and usable[14]  # 20 ms lead: five samples


def test_a_log_s_record_leaves_out_its_saturated_samples(rx90b, tmp_path):
    """rx90 fit-tracking's record: the mask from the log's tau columns through the motor currents."""
    n = 200
    torque, _, i_max = _coupled_wrist_torques(rx90b, n)
    t = np.arange(n) * 0.004
    q = np.tile([0.0, -0.3, 0.5, 0.0, 0.6, 0.0], (n, 1)) + 1e-3 * np.sin(t)[:, None]
    frame = pd.DataFrame({"t": t, **{f"q{j + 1}": q[:, j] for j in range(6)}, **{f"qr{j + 1}": q[:, j] for j in range(6)},
                          **{f"tau{j + 1}": torque[:, j] for j in range(6)}})
    prov = Provenance.new(MEASUREMENT.id, "test", {}, extra={"robot": rx90b.name, "sample_rate_hz": 250.0})
    path = save_table(tmp_path / "log.parquet", frame, prov)
    record = _tracking_record(path, rx90b, duration_s=10.0)
    np.testing.assert_array_equal(record.usable, saturation_mask(t, rx90b.current_from_motor_torque(torque), i_max))
    assert not record.usable[20:25].any() and record.usable[:15].all() and record.usable[55:].all()
    assert record.everywhere.shape == (n, 6) and np.all(record.everywhere == record.usable[:, None])


@pytest.fixture(scope="module")
def corrupted():
    """Model-made tracking data (3 s: every joint starts at 0.5 s) with a stretch saturated at the start,
    where the "measured" angles are 10 mrad off (what a current-limited drive would track)."""
    robot = robot_from_params(RX90B, None)
    t, q_ref, qd_ref = _reference(seconds=3.0)
    measured = _measure(robot, t, q_ref, qd_ref)
    current = np.zeros((t.size, 6))
    current[(t > 0.55) & (t < 0.6), 2] = 2.0  # joint 3 beyond its 1.57 A
    usable = saturation_mask(t, current, robot.config.drive.max_current)
    assert 10 < (~usable).sum() < 50 and not usable[(t > 0.54) & (t < 0.69)].any()
    bad = measured.copy()
    bad[~usable] += 0.01
    return robot, (t, q_ref, qd_ref), measured, bad, usable


def test_a_masked_stretch_weighs_nothing_in_the_windowed_mismatch(corrupted):
    robot, reference, clean, bad, usable = corrupted
    masked_clean = windowed_mismatch(robot, TrackingRecord(*reference, clean, usable=usable))
    masked_bad = windowed_mismatch(robot, TrackingRecord(*reference, bad, usable=usable))
    np.testing.assert_array_equal(masked_bad, masked_clean)
    assert np.all(np.isfinite(masked_clean))
    # the stretch is inside every joint's start window: unmasked, the corruption dominates the cost
    unmasked = windowed_mismatch(robot, TrackingRecord(*reference, bad))
    assert np.all(unmasked > 10 * masked_clean)
    # a sample left out weighs nothing even when it is not a number (a dropout in the log)
    dropout = np.where(usable[:, None], clean, np.nan)
    np.testing.assert_array_equal(windowed_mismatch(robot, TrackingRecord(*reference, dropout, usable=usable)),
                                  masked_clean)


def test_a_masked_stretch_changes_neither_the_cabinet_choice_nor_the_stiffness_fit(corrupted):
    robot, reference, clean, bad, usable = corrupted
    # the whole-log cost of the cabinet options
    chosen_clean, costs_clean = choose_controller(robot, TrackingRecord(*reference, clean, usable=usable))
    chosen_bad, costs_bad = choose_controller(robot, TrackingRecord(*reference, bad, usable=usable))
    assert chosen_bad == chosen_clean
    assert [c["cost"] for c in costs_bad] == [c["cost"] for c in costs_clean]
    _, costs_unmasked = choose_controller(robot, TrackingRecord(*reference, bad))
    assert [c["cost"] for c in costs_unmasked] != [c["cost"] for c in costs_clean]
    # the windowed c0 fit, on a coarse grid
    grid = (0.5, 1.0, 2.0)
    fit_clean = fit_presliding(robot, TrackingRecord(*reference, clean, usable=usable), grid=grid)
    fit_bad = fit_presliding(robot, TrackingRecord(*reference, bad, usable=usable), grid=grid)
    np.testing.assert_array_equal(fit_bad.factors, fit_clean.factors)
    np.testing.assert_array_equal(fit_bad.mismatch, fit_clean.mismatch)
    np.testing.assert_array_equal(fit_bad.window_samples, fit_clean.window_samples)


def test_usable_flags_of_the_wrong_length_are_refused(corrupted):
    robot, reference, clean, _, usable = corrupted
    with pytest.raises(Rx90Error, match=f"expected {usable.size} usable flags, got {usable.size - 1}") as caught:
        TrackingRecord(*reference, clean, name="short.parquet", usable=usable[:-1]).checked(robot)
    assert caught.value.field == "usable" and "short.parquet" in caught.value.message
    with pytest.raises(Rx90Error, match="usable flags"):
        windowed_mismatch(robot, TrackingRecord(*reference, clean, usable=np.ones((usable.size, 2), bool)))
