"""Property-based tests (hypothesis) of the import's unit and time checks (issue 34): plausible logs in
any unit the options allow are accepted, implausible ones refused with the likely cause.

Time: :func:`rx90.pipeline.measurements.time_base` on a uniform clock at any rate controllers log
(10 Hz-20 kHz), any origin (0 to epoch seconds), any time unit (s, ms, us, ns), rounded to any
decimal quantum up to half the step, stored as float64 (or float32 where float32 resolves the step),
is uniform with the clock's rate; one missing sample (a gap) is named at its row; one stamp moved by
more than the resolution is named at its row. Units: :func:`rx90.pipeline.import_log.check_plausible`
accepts joint angles inside the RX90B's limits in rad or deg, velocities in rad/s or deg/s, torques
within its drives; the same angles in degrees declared as radians are refused naming
``--position-unit deg``; a time column in ms or us declared as seconds is refused naming
``--time-unit``. End to end: a few logs through ``rx90 import`` in every unit combination.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rx90.cli import app
from rx90.errors import Rx90Error
from rx90.pipeline.import_log import SAMPLE_RATE_HZ, TIME_UNITS, check_plausible, check_sample_rate
from rx90.pipeline.measurements import QD, TAU, Q, time_base

from conftest import RX90B

runner = CliRunner()
DEG = math.pi / 180.0
RATES = st.floats(min_value=SAMPLE_RATE_HZ[0], max_value=SAMPLE_RATE_HZ[1])
UNITS = st.sampled_from(sorted(TIME_UNITS))
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def clocks(draw):
    """(stamps in the log's unit, rate [Hz], unit, quantum in the unit or 0, float32): a uniform clock as logged."""
    rate = draw(RATES)
    unit = draw(UNITS)
    n = draw(st.integers(min_value=50, max_value=3000))
    per_unit = TIME_UNITS[unit]
    step = 1.0 / rate / per_unit  # [unit]
    origin = draw(st.one_of(st.just(0.0), st.floats(min_value=0.0, max_value=100.0),
                            st.floats(min_value=1.6e9, max_value=1.8e9))) / per_unit
    t = origin + step * np.arange(n)
    exponents = [e for e in range(9, -13, -1) if 10.0 ** e <= 0.5 * step]
    quantum = draw(st.one_of(st.just(0.0), st.sampled_from(exponents[:6]))) if exponents else 0.0
    quantum = 10.0 ** quantum if quantum else 0.0
    if quantum:
        assume(4 * np.finfo(float).eps * abs(t[-1]) < 0.1 * quantum)  # the quantum is representable at this magnitude
        t = np.round(t / quantum) * quantum
    single = bool(draw(st.booleans()) and 4 * np.finfo(np.float32).eps * abs(t[-1]) < 0.05 * step)
    if single:
        t = t.astype(np.float32).astype(float)
    assume(np.all(np.diff(t) > 0))
    return t, rate, unit, quantum, single


@FAST
@given(clocks())
def test_a_uniform_clock_as_logged_is_uniform_with_its_rate(clock):
    t, rate, unit, quantum, single = clock
    base = time_base(t, single_precision=single)
    assert base.uniform and not base.precision_limited, (base, quantum, unit)
    measured = 1.0 / (base.step * TIME_UNITS[unit])
    assert measured == pytest.approx(rate, rel=1e-6 + 4 * base.resolution / (base.step * t.size))


@FAST
@given(clocks(), st.data())
def test_a_missing_sample_is_named_at_its_row(clock, data):
    t, rate, unit, quantum, single = clock
    row = data.draw(st.integers(min_value=1, max_value=t.size - 2))
    missing = data.draw(st.integers(min_value=1, max_value=5))
    step = 1.0 / rate / TIME_UNITS[unit]
    gapped = t.copy()
    gapped[row:] += missing * step
    if quantum:
        gapped = np.round(gapped / quantum) * quantum
    base = time_base(gapped, single_precision=single)
    assert base.first_bad == row - 1  # the step into row ``row``


@FAST
@given(clocks(), st.data())
def test_a_stamp_moved_beyond_the_resolution_is_named(clock, data):
    t, rate, unit, quantum, single = clock
    step = 1.0 / rate / TIME_UNITS[unit]
    resolution = time_base(t, single_precision=single).resolution
    assume(resolution < 0.05 * step)
    row = data.draw(st.integers(min_value=1, max_value=t.size - 2))
    shift = data.draw(st.floats(min_value=4 * resolution + 1e-5 * step, max_value=0.4 * step)) * data.draw(st.sampled_from([-1, 1]))
    moved = t.copy()
    moved[row] += shift
    base = time_base(moved, single_precision=single)
    assert base.first_bad == row - 1


# --------------------------------------------------------------------------------------------
# units against the robot config
# --------------------------------------------------------------------------------------------


class _Table:
    path = "log.csv"


SOURCES = {"positions": _Table, "torques": _Table, "velocities": _Table}
CHOSEN = {"positions": Q, "torques": TAU, "velocities": QD}


@st.composite
def motions(draw, robot):
    """Joint angles [rad] inside the config's limits, their velocities [rad/s] and torques [N·m] within its drives."""
    lo, hi = np.asarray(robot.config.limits.q_min), np.asarray(robot.config.limits.q_max)
    rate = draw(st.floats(min_value=50.0, max_value=5000.0))
    n = draw(st.integers(min_value=100, max_value=1500))
    t = np.arange(n) / rate
    share = draw(st.floats(min_value=0.05, max_value=0.9))
    speed = draw(st.floats(min_value=0.05, max_value=0.5)) * np.asarray(robot.config.limits.qd_max)
    centre = 0.5 * (lo + hi)
    amplitude = share * 0.5 * (hi - lo)
    omega = np.minimum(speed / amplitude, 2 * np.pi * 0.2 * rate)
    phase = draw(st.floats(min_value=0.0, max_value=2 * np.pi))
    q = centre + amplitude * np.sin(omega * t[:, None] + phase)
    qd = amplitude * omega * np.cos(omega * t[:, None] + phase)
    tau = draw(st.floats(min_value=0.0, max_value=1.5)) * np.asarray(robot.config.drive.max_joint_torque) * np.cos(t[:, None])
    return q, qd, tau, rate, float(np.max(np.abs(q)))


def _columns(q, qd, tau):
    return {**{c: q[:, j] for j, c in enumerate(Q)}, **{c: qd[:, j] for j, c in enumerate(QD)},
            **{c: tau[:, j] for j, c in enumerate(TAU)}}


def _plausible(robot, columns, rate, **kwargs):
    settings_ = dict(sources=SOURCES, chosen=CHOSEN, position_unit="rad", velocity_unit="rad/s", side="joint",
                     torque_side="joint", offsets=np.zeros(6), offsets_given=False)
    settings_.update(kwargs)
    check_plausible(robot, columns, rate, **settings_)


@FAST
@given(st.data())
def test_motions_inside_the_limits_are_accepted(rx90b, data):
    q, qd, tau, rate, _ = data.draw(motions(rx90b))
    _plausible(rx90b, _columns(q, qd, tau), rate)


@FAST
@given(st.data())
def test_degrees_declared_as_radians_are_refused_when_they_leave_the_limits(rx90b, data):
    q, qd, tau, rate, reach = data.draw(motions(rx90b))
    lo, hi = np.asarray(rx90b.config.limits.q_min), np.asarray(rx90b.config.limits.q_max)
    band = 0.1 * (hi - lo)
    q_deg = q / DEG  # the log in degrees, read as radians
    assume(np.any(q_deg < lo - band) | np.any(q_deg > hi + band))
    with pytest.raises(Rx90Error, match="--position-unit deg") as info:
        _plausible(rx90b, _columns(q_deg, qd, tau), rate)
    assert info.value.field.startswith("column q")


@FAST
@given(st.data())
def test_velocities_in_deg_per_s_declared_as_rad_per_s_are_refused_past_qd_max(rx90b, data):
    q, qd, tau, rate, _ = data.draw(motions(rx90b))
    qd_deg = qd / DEG
    assume(np.any(np.abs(qd_deg) > 1.5 * np.asarray(rx90b.config.limits.qd_max)))
    with pytest.raises(Rx90Error, match="deg/s"):
        _plausible(rx90b, _columns(q, qd_deg, tau), rate)


@FAST
@given(RATES, UNITS, UNITS)
def test_a_time_column_in_the_wrong_unit_is_refused_naming_the_unit(rate, true_unit, declared):
    """A log at ``rate`` whose stamps are in ``true_unit`` but declared ``declared``: accepted when the rate
    it then reads is one controllers log, else refused naming a unit that makes it one."""
    read = rate * TIME_UNITS[true_unit] / TIME_UNITS[declared]  # stamps t/u_true read as t/u_declared
    if SAMPLE_RATE_HZ[0] <= read <= SAMPLE_RATE_HZ[1]:
        check_sample_rate(read, declared, file="log.csv", field="column t")
        return
    with pytest.raises(Rx90Error, match="--time-unit") as info:
        check_sample_rate(read, declared, file="log.csv", field="column t")
    suggested = info.value.message.split("pass --time-unit ")[-1] if "pass --time-unit" in info.value.message else None
    if suggested is not None:
        assert SAMPLE_RATE_HZ[0] <= read * TIME_UNITS[declared] / TIME_UNITS[suggested] <= SAMPLE_RATE_HZ[1]


# --------------------------------------------------------------------------------------------
# end to end through rx90 import
# --------------------------------------------------------------------------------------------


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(position_unit=st.sampled_from(["rad", "deg"]), velocity_unit=st.sampled_from(["rad/s", "deg/s"]), time_unit=UNITS,
       rate=st.sampled_from([100.0, 250.0, 1000.0, 4000.0]))
def test_plausible_logs_in_any_unit_import_and_round_trip(tmp_path_factory, position_unit, velocity_unit, time_unit, rate):
    folder = tmp_path_factory.mktemp("log")
    n = 400
    t = np.arange(n) / rate
    joints = np.arange(1, 7)
    q = 0.3 * np.sin(2.0 * t[:, None] + joints)  # [rad]
    qd = 0.6 * np.cos(2.0 * t[:, None] + joints)  # [rad/s]
    tau = 2.0 * np.cos(t[:, None] + joints)
    pf = 1.0 / DEG if position_unit == "deg" else 1.0
    vf = 1.0 / DEG if velocity_unit == "deg/s" else 1.0
    frame = pd.DataFrame({"t": t / TIME_UNITS[time_unit], **{f"q{j}": q[:, j - 1] * pf for j in joints},
                          **{f"qd{j}": qd[:, j - 1] * vf for j in joints}, **{f"tau{j}": tau[:, j - 1] for j in joints}})
    log = folder / "log.csv"
    frame.to_csv(log, index=False, float_format="%.17g")
    result = runner.invoke(app, ["import", "--robot", str(RX90B), "--positions", str(log), "--position-unit", position_unit,
                                 "--velocity-unit", velocity_unit, "--time-unit", time_unit, "--out", str(folder / "o"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["sample_rate_hz"] == pytest.approx(rate, rel=1e-9)
    written = pd.read_parquet(folder / "o" / "log.parquet")
    assert np.abs(written[list(Q)].to_numpy() - q).max() < 1e-9
    assert np.abs(written[list(QD)].to_numpy() - qd).max() < 1e-9
