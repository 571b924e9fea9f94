"""``rx90 max-speed`` (issue 18): the highest speed within tolerance and without a following-error trip.

Checked against the nonlinear model it stands for: just below the answer the seam passes, 5 %
above it the path error leaves the tolerance or a joint trips. Plus the kinematic limit that bounds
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
    return tmp, seam, run_max_speed(seam_path_file=seam, robot_path=RX90B, out=tmp / "out")


def test_just_below_the_answer_the_seam_passes_and_5_percent_above_it_fails(found, rx90b):
    _, seam_file, result = found
    s = result.summary
    assert s["limiting"] == "tolerance" and s["cause"]["axis"] in ("y", "z")
    assert s["max_speed_mm_s"] < 0.9 * s["upper_bound_mm_s"]  # the tolerance, not the kinematics, limits it
    assert s["confirmation"]["within_tolerance"] and s["runs"]["nonlinear"] >= 1
    assert s["failing_speed_mm_s"] / s["max_speed_mm_s"] - 1 <= s["speed_tolerance"] + 1e-9
    seam = load_seam_config(seam_file)
    v = s["max_speed_mm_s"] * 1e-3
    below = run_one(rx90b, seam, speed=0.99 * v)  # the standard reference (IK per set-point), nonlinear arm
    above = run_one(rx90b, seam, speed=1.05 * v)
    assert below.summary["within_tolerance"]
    assert not above.summary["within_tolerance"]
    assert s["band"] is None and "config priors" in s["band_note"]


def test_the_summary_file_figure_and_up_to_date_skip(found):
    tmp, seam_file, result = found
    stored = json.loads(result.summary_path.read_text())
    assert stored["max_speed_mm_s"] == result.summary["max_speed_mm_s"] and stored["evaluations"]
    assert all(p.endswith("tight_line_max_speed.png") for p in stored["figures"])
    again = run_max_speed(seam_path_file=seam_file, robot_path=RX90B, out=tmp / "out")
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
