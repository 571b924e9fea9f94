"""``rx90 max-speed`` (issue 18): the highest speed within tolerance and without a following-error trip.

Checked against the nonlinear model it stands for: 2 % below the answer the seam passes, 2 %
above it the path error leaves the tolerance or a joint trips (issue 32). The search itself on runs
with a known verdict: the nonlinear model decides the last bracket, a verdict not monotonic in the
speed is answered by its intervals, the guards find a gap the fast model does not see. Plus the kinematic limit that bounds
the search, a seam that fails at every speed (a verdict, exit 0), and bad input (exit 2).
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from rx90.cli import app
from rx90.config import load_seam_config
from rx90.errors import Rx90Error
from rx90.model.seam import speed
from rx90.model.seam.run import run_one
from rx90.pipeline.max_speed import run_max_speed

from conftest import RX90B
from test_bands import short_line

runner = CliRunner()
TIGHT = {"tolerance": {"lateral": "0.05 mm", "vertical": "0.05 mm"}}


@pytest.fixture(scope="module")
def found(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("max_speed")
    seam = short_line(tmp, name="tight_line", **TIGHT)
    return tmp, seam, run_max_speed(seam_path_file=seam, robot_path=RX90B, out=tmp / "out", min_speed_mm_s=100.0)


def test_2_percent_below_the_answer_the_seam_passes_and_2_percent_above_it_fails(found, rx90b):
    _, seam_file, result = found
    s = result.summary
    assert s["limiting"] == "tolerance" and s["cause"]["axis"] in ("y", "z")
    assert s["max_speed_mm_s"] < 0.9 * s["upper_bound_mm_s"]  # the tolerance, not the kinematics, limits it
    assert s["confirmation"]["within_tolerance"] and s["runs"]["nonlinear"] >= 1
    assert s["failing_speed_mm_s"] / s["max_speed_mm_s"] - 1 <= s["speed_tolerance"] + 1e-9
    seam = load_seam_config(seam_file)
    v = s["max_speed_mm_s"] * 1e-3
    below = run_one(rx90b, seam, speed=0.98 * v)  # the seam as rx90 simulate runs it (IK per set-point, nonlinear arm)
    above = run_one(rx90b, seam, speed=1.02 * v)
    assert below.summary["within_tolerance"]
    assert not above.summary["within_tolerance"]
    assert s["band"] is None and "config priors" in s["band_note"]


def test_the_summary_file_figure_and_up_to_date_skip(found):
    tmp, seam_file, result = found
    stored = json.loads(result.summary_path.read_text())
    assert stored["max_speed_mm_s"] == result.summary["max_speed_mm_s"] and stored["evaluations"]
    assert all(p.endswith("tight_line_max_speed.png") for p in stored["figures"])
    again = run_max_speed(seam_path_file=seam_file, robot_path=RX90B, out=tmp / "out", min_speed_mm_s=100.0)
    assert again.skipped and again.summary["max_speed_mm_s"] == result.summary["max_speed_mm_s"]


def test_the_kinematic_limit_bounds_the_speed(tmp_path, rx90b):
    seam = load_seam_config(short_line(tmp_path))
    path = speed.linearise_path(rx90b, seam, n_points=40)
    limit, cause = speed.kinematic_speed_limit(path, rx90b)
    assert cause["kind"] in ("seam_length", "joint_speed_limit")
    if cause["kind"] == "seam_length":  # 300 mm with a 0.25 s ramp: 1.2 m/s
        assert limit == pytest.approx(0.3 / 0.25, rel=1e-6)
    speed.speed_reference(path, rx90b, 0.999 * limit)
    with pytest.raises(Rx90Error, match="too short|exceeds"):
        speed.speed_reference(path, rx90b, 1.01 * limit)


def test_a_seam_that_fails_at_every_speed_says_so_and_why(tmp_path):
    seam = short_line(tmp_path, name="impossible", tolerance={"lateral": "0.002 mm", "vertical": "0.002 mm"})
    result = runner.invoke(app, ["max-speed", "--seam", str(seam), "--robot", str(RX90B), "--min-speed", "100",
                                 "--out", str(tmp_path / "out"), "--json"])
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    assert s["max_speed_mm_s"] is None and s["limiting"] == "tolerance"
    assert "fails at every speed down to 100 mm/s" in s["verdict"] and "tolerance" in s["verdict"]


def test_limiting_cause_names_the_tripping_joint_or_the_axis():
    tripped = {"emergency_stop": {"joint": 6, "t": 1.0, "distance_mm": 12.0}, "tolerance_mm": [0.1, 0.1]}
    assert speed.limiting_cause(tripped) == {"kind": "following_error", "joint": 6, "distance_mm": 12.0}
    wide = {"emergency_stop": None, "tolerance_mm": [0.1, 0.05], "max_abs_error_y_mm": 0.12, "max_abs_error_z_mm": 0.07,
            "stretches": [{"from_mm": 10.0, "to_mm": 20.0, "peak_y_mm": 0.12, "peak_z_mm": 0.07}]}
    assert speed.limiting_cause(wide) == {"kind": "tolerance", "axis": "z", "peak_mm": 0.07, "at_mm": 15.0}


@pytest.mark.parametrize("options, message", [
    (["--min-speed", "0"], "--min-speed"),
    (["--min-speed", "200", "--max-speed", "100"], "--max-speed"),
    (["--speed-tolerance", "0.5"], "--speed-tolerance"),
    (["--radius", "10"], "no corner radius"),
    (["--bands"], "--params"),
    (["--min-speed", "5000"], "upper bound"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, options, message):
    seam = short_line(tmp_path)
    result = runner.invoke(app, ["max-speed", "--seam", str(seam), "--robot", str(RX90B), "--out", str(tmp_path / "o"),
                                 *options])
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output


def test_a_missing_seam_file_exits_2(tmp_path):
    result = runner.invoke(app, ["max-speed", "--seam", str(tmp_path / "nope.yaml"), "--robot", str(RX90B)])
    assert result.exit_code == 2 and "nope.yaml" in result.output


class _Run:
    """A seam run's summary as the search reads it: a peak error of ``ratio`` times the ±0.1 mm tolerance."""

    def __init__(self, ratio):
        self.summary = {"within_tolerance": ratio <= 1.0, "max_abs_error_y_mm": 0.1 * ratio, "max_abs_error_z_mm": 0.01,
                        "emergency_stop": None, "tolerance_mm": [0.1, 0.1], "stretches": []}


def _runs_passing_in(windows, ltv_shift=1.03):
    """Runs that pass inside ``windows`` [(from, to)] m/s (nonlinear) and inside the same windows moved by
    ``ltv_shift`` (LTV: the fast model's error at a boundary, a few per cent of speed); calls are counted."""
    calls = []

    def run(speed, method):
        calls.append((speed, method))
        shift = ltv_shift if method == "ltv" else 1.0
        inside = any(a * shift <= speed <= b * shift for a, b in windows)
        return _Run(0.9 if inside else 1.1)

    return run, calls


@pytest.fixture(scope="module")
def line_path(tmp_path_factory, rx90b):
    seam = load_seam_config(short_line(tmp_path_factory.mktemp("line")))
    return seam, speed.linearise_path(rx90b, seam, n_points=40)


def test_the_nonlinear_model_decides_the_last_bracket(line_path, rx90b):
    seam, path = line_path
    runs, calls = _runs_passing_in([(0.0, 0.2)])  # the LTV model says 0.206 m/s, the nonlinear one 0.2
    found = speed.find_max_speed(rx90b, seam, path=path, min_speed=0.02, max_speed=0.5, runs=runs)
    assert 0.2 / 1.005 <= found.max_speed <= 0.2 and found.failing_speed / found.max_speed - 1 <= 0.005 + 1e-12
    assert found.intervals == [(0.02, found.max_speed)] and found.highest_speed == found.max_speed
    nonlinear = {v: runs(v, "nonlinear").summary["within_tolerance"] for v, m in list(calls) if m == "nonlinear"}
    assert nonlinear[found.max_speed] and not nonlinear[found.failing_speed]
    guards = [v for v in nonlinear if abs(v / found.max_speed - 0.98) < 1e-9 or abs(v / found.max_speed - 1.02) < 1e-9]
    assert len(guards) == 2 and found.verdict.startswith("highest speed 199.") or found.verdict.startswith("highest speed 200.0")


def test_a_verdict_not_monotonic_in_speed_is_answered_by_its_intervals(line_path, rx90b):
    seam, path = line_path
    runs, calls = _runs_passing_in([(0.05, 0.10), (0.2, 0.3)])
    found = speed.find_max_speed(rx90b, seam, path=path, min_speed=0.02, max_speed=0.5, runs=runs)
    assert found.max_speed is None and len(found.intervals) == 2, found.intervals
    for (a, b), (lo, hi) in zip(found.intervals, [(0.05, 0.10), (0.2, 0.3)]):
        assert lo <= a <= lo * 1.005 and hi / 1.005 <= b <= hi  # each end a passing nonlinear run at the boundary
    assert found.highest_speed == found.intervals[-1][1] and found.cause["kind"] == "tolerance"
    assert found.verdict.startswith("feasible only in 50.1-99.9 mm/s, 200.0-299.1 mm/s") and "not monotonic" in found.verdict
    assert len(calls) < 120


def test_max_speed_at_the_kinematic_limit_and_a_narrow_window_found_by_the_guards(line_path, rx90b):
    seam, path = line_path
    upper, _ = speed.kinematic_speed_limit(path, rx90b)
    runs, calls = _runs_passing_in([(0.0, 2.0)])
    found = speed.find_max_speed(rx90b, seam, path=path, min_speed=0.05, runs=runs)
    assert found.max_speed == pytest.approx(upper) and found.failing_speed is None and found.cause["kind"] == "seam_length"
    assert (pytest.approx(0.98 * upper), "nonlinear") in calls and (upper, "nonlinear") in calls
    # a passing window 0.5 % wide, 2 % above the boundary, that no bisection step lands in: the guard finds it
    runs, calls = _runs_passing_in([(0.0, 0.2), (0.2035, 0.2045)], ltv_shift=1.0)
    found = speed.find_max_speed(rx90b, seam, path=path, min_speed=0.05, max_speed=0.5, runs=runs)
    assert found.max_speed is None and len(found.intervals) == 2, found.intervals
    assert 0.2 / 1.005 <= found.intervals[0][1] <= 0.2 and 0.2035 <= found.intervals[1][0] <= found.intervals[1][1] <= 0.2045


def test_erratic_bands_group_fragments_closer_than_the_gap():
    fragments = [(0.01, 0.080), (0.0811, 0.0811), (0.0827, 0.083), (0.087, 0.088), (0.2, 0.3)]
    assert speed.erratic_bands(fragments, 0.04) == [(0.080, 0.083, 2)]  # 0.083 -> 0.087 is a gap of 4.8 %
    assert speed.erratic_bands(fragments, 0.05) == [(0.080, 0.088, 3)]
    assert speed.erratic_bands([(0.05, 0.1), (0.2, 0.3)], 0.04) == []


@pytest.mark.slow
def test_the_compensated_program_is_feasible_above_the_plain_answer(found, rx90b):
    """max-speed --compensated (issue 33): the tight line's plain answer is limited by the dynamic path
    error, which the compensated program (iterative learning on the model's loop) takes out, so the
    compensated search passes above it; a compensated program checked independently at 1.3x the plain
    answer is within tolerance, and the plain uncompensated run there is not."""
    from rx90.model.seam.compensate import compensate_seam

    tmp, seam_file, plain = found
    v_plain = plain.summary["max_speed_mm_s"]
    result = run_max_speed(seam_path_file=seam_file, robot_path=RX90B, out=tmp / "compensated", min_speed_mm_s=100.0,
                           max_speed_mm_s=1.5 * v_plain, compensated=True)
    c = result.summary["compensated"]
    assert result.summary["max_speed_mm_s"] == pytest.approx(v_plain, rel=1e-9)  # the plain answer unchanged beside it
    assert c["highest_feasible_mm_s"] > 1.3 * v_plain
    assert c["runs"]["compensated"] == len(c["evaluations"]) >= 2
    seam = load_seam_config(seam_file)
    check = compensate_seam(rx90b, seam, speed=1.3 * v_plain * 1e-3, flexibility=None)
    assert check.runs[check.best].summary["within_tolerance"]
    assert not run_one(rx90b, seam, speed=1.3 * v_plain * 1e-3).summary["within_tolerance"]


def test_a_compensated_program_refused_by_the_limits_is_a_failing_speed():
    refused = {"emergency_stop": None, "refused": "ilc 1: joint 3 current reaches its 9 A limit", "tolerance_mm": [0.1, 0.1],
               "max_abs_error_y_mm": 0.01, "max_abs_error_z_mm": 0.01}
    assert speed.limiting_cause(refused) == {"kind": "limits", "reason": refused["refused"]}
