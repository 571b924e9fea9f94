"""``rx90 max-speed --flexibility F --kinematics K`` (issue 33): the search with the model's elastic joints and
calibrated geometry, taken and recorded as ``rx90 compensate`` and ``rx90 simulate`` take them.

With elastic joints the verdict is the link-side focal point (static sag included) and every boundary is
decided by nonlinear runs of the elastic model: checked against ``run_one`` with the same joints 2 % on
either side of the answer, and against the rigid model, which passes where the elastic one fails.
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from rx90.artefacts import Provenance, read_provenance, save_json
from rx90.cli import app
from rx90.config import load_seam_config
from rx90.model.arm.calibration import Geometry, geometry_document
from rx90.model.seam import speed
from rx90.model.seam.run import run_one

from conftest import RX90B
from test_bands import short_line

runner = CliRunner()
#: lateral ±0.5 mm takes the config's static sag (0.34-0.38 mm in y on this line, 100-400 mm/s), vertical
#: ±0.1 mm the dynamic z error the elastic joints add: measured on the 300 mm line, elastic (config's
#: joints) z 0.048 / 0.067 / 0.088 / 0.110 mm at 100 / 200 / 300 / 400 mm/s, rigid 0.019 / 0.023 / 0.028 /
#: 0.034 mm and y below 0.04 mm. Measured answers (200-600 mm/s, bracket 2 %): elastic 349.3 mm/s (z), rigid
#: the 600 mm/s search limit
WIDE_Y = {"tolerance": {"lateral": "0.5 mm", "vertical": "0.1 mm"}}


def _flexibility_file(path, robot):
    k, d = robot.flexibility()
    save_json(path, {"stiffness_Nm_per_rad": k.tolist(), "damping_Nm_s_per_rad": d.tolist()},
              Provenance.new("flexibility/1", "test", {}))
    return path


def _kinematics_file(path, robot):
    """The data sheet's geometry as a kinematics/1 file (the calibration's form, nothing changed)."""
    save_json(path, {"geometry": geometry_document(Geometry.from_chain(robot.chain))}, Provenance.new("kinematics/1", "test", {}))
    return path


@pytest.fixture(scope="module")
def elastic(tmp_path_factory, rx90b):
    tmp = tmp_path_factory.mktemp("max_speed_elastic")
    seam = short_line(tmp, name="wide_line", **WIDE_Y)
    flex, kin = _flexibility_file(tmp / "flexibility.json", rx90b), _kinematics_file(tmp / "kinematics.json", rx90b)
    args = ["max-speed", "--seam", str(seam), "--robot", str(RX90B), "--min-speed", "200", "--max-speed", "600",
            "--speed-tolerance", "0.02", "--out", str(tmp / "out"), "--json"]
    result = runner.invoke(app, [*args, "--flexibility", str(flex), "--kinematics", str(kin)])
    assert result.exit_code == 0, result.output
    return tmp, seam, flex, kin, args, json.loads(result.output)


def test_the_elastic_answer_is_that_of_the_elastic_model_and_below_the_rigid_one(elastic, rx90b):
    tmp, seam_file, flex, kin, args, s = elastic
    k, d = rx90b.flexibility()
    seam = load_seam_config(seam_file)
    v = s["max_speed_mm_s"] * 1e-3
    assert s["limiting"] == "tolerance" and s["cause"]["axis"] == "z"
    assert s["confirmation"]["within_tolerance"] and s["runs"]["nonlinear"] >= 2
    below = run_one(rx90b, seam, speed=0.98 * v, flexibility=(k, d))  # the seam as rx90 simulate --flexibility runs it
    above = run_one(rx90b, seam, speed=1.02 * v, flexibility=(k, d))
    assert below.summary["within_tolerance"] and not above.summary["within_tolerance"]
    assert below.summary["static_max_abs_y_mm"] > 0.3  # the sag is in the verdict (1.3 mm of it, 0.34 mm varying in y)
    rigid = run_one(rx90b, seam, speed=1.02 * v)  # the rigid model passes where the elastic one fails: the answer differs
    assert rigid.summary["within_tolerance"], rigid.summary["max_abs_error_z_mm"]
    plain = runner.invoke(app, [*args[:-3], "--out", str(tmp / "rigid"), "--json"])
    assert plain.exit_code == 0, plain.output
    assert json.loads(plain.output)["highest_feasible_mm_s"] > 1.02 * s["max_speed_mm_s"]


def test_the_options_are_recorded_and_are_inputs_of_the_up_to_date_check(elastic):
    tmp, seam_file, flex, kin, args, s = elastic
    assert s["flexibility"] == f"identified, {flex}" and s["kinematics"] == str(kin)
    assert f"calibrated kinematics {kin}" in s["model"] and "with elastic joints [2, 3] (identified," in s["model"]
    prov = read_provenance(tmp / "out" / "wide_line.max_speed.json")
    assert {str(flex), str(kin)} <= set(prov.inputs)
    again = runner.invoke(app, [*args[:-1], "--flexibility", str(flex), "--kinematics", str(kin)])
    assert again.exit_code == 0 and "up to date" in again.output, again.output
    flex.write_text(flex.read_text().replace("[", "[ ", 1))  # the same numbers, another file: recomputed
    changed = runner.invoke(app, [*args[:-1], "--flexibility", str(flex), "--kinematics", str(kin)])
    assert changed.exit_code == 0 and "up to date" not in changed.output, changed.output


@pytest.mark.parametrize("option, content, words", [
    ("--flexibility", None, "no_such.json"),
    ("--flexibility", '{"stiffness_Nm_per_rad": [1, 2]}', "bad.json"),
    ("--kinematics", None, "no_such.json"),
    ("--kinematics", '{"geometry": 3}', "bad.json"),
])
def test_a_bad_flexibility_or_kinematics_file_exits_2_naming_it(tmp_path, option, content, words):
    path = tmp_path / ("no_such.json" if content is None else "bad.json")
    if content is not None:
        path.write_text(content)
    result = runner.invoke(app, ["max-speed", "--seam", str(short_line(tmp_path)), "--robot", str(RX90B), option, str(path),
                                 "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert words in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1, result.output


class _Run:
    def __init__(self, ok):
        self.summary = {"within_tolerance": ok, "max_abs_error_y_mm": 0.05 if ok else 0.2, "max_abs_error_z_mm": 0.01,
                        "emergency_stop": None, "tolerance_mm": [0.1, 0.1], "stretches": []}


def test_a_seam_the_fast_model_fails_everywhere_is_decided_by_the_nonlinear_model_at_the_floor(rx90b, tmp_path):
    """The LTV model fails every speed; the nonlinear model passes below 0.2 m/s: the floor's nonlinear run finds
    the pass, and the boundary is followed with nonlinear runs (not "fails at every speed" from the fast model)."""
    seam = load_seam_config(short_line(tmp_path))
    path = speed.linearise_path(rx90b, seam, n_points=40)
    calls = []

    def runs(v, method):
        calls.append((v, method))
        return _Run(method == "nonlinear" and v <= 0.2)

    found = speed.find_max_speed(rx90b, seam, path=path, min_speed=0.05, max_speed=0.5, runs=runs)
    assert (0.05, "nonlinear") in calls
    assert found.intervals and 0.2 / 1.005 <= found.highest_speed <= 0.2, found.verdict


def test_a_speed_the_seam_itself_refuses_is_a_failing_run_not_the_end_of_the_search(rx90b, tmp_path):
    """The search's kinematic bound comes from the path linearisation's points; the IK of every set-point can
    exceed a joint's speed limit just below it (robot 51740's corner_follow_g2 at 786.8 mm/s: joint 4 at its
    409 deg/s ended the compensated search). A speed the seam's joint path refuses (field "speed": here 3 m/s,
    which the 300 mm line cannot reach with its ramp) fails with cause "limits", plain and compensated."""
    seam = load_seam_config(short_line(tmp_path))
    path = speed.linearise_path(rx90b, seam, n_points=40)
    for runs in (speed.seam_runs(rx90b, seam, path), speed.compensated_runs(rx90b, seam)):
        refused = runs(3.0, "nonlinear").summary
        assert not refused["within_tolerance"] and speed.limiting_cause(refused)["kind"] == "limits"
        assert "too short to reach 3000 mm/s" in refused["refused"], refused["refused"]
