"""Config validation: shipped configs load; broken ones give one line naming the field."""

from __future__ import annotations

import copy
import math

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rx90.config import load_config, load_robot_config, parse_robot_config, parameter_count
from rx90.errors import ConfigError

from conftest import PUMA560, RX90B


@pytest.fixture(scope="module")
def rx90b_data():
    return yaml.safe_load(RX90B.read_text())


def test_shipped_configs_load():
    rx = load_robot_config(RX90B)
    pu = load_robot_config(PUMA560)
    assert rx.name == "rx90b" and pu.name == "puma560"
    assert parameter_count(rx) == 82  # thesis (4.30)
    assert math.isclose(rx.limits.q_max[1], math.radians(137.5))
    assert rx.tool.payload.mass == pytest.approx(4.12)
    assert rx.friction.coupled_wrist and not pu.friction.coupled_wrist


def test_units_are_converted_to_si(rx90b_data):
    data = copy.deepcopy(rx90b_data)
    data["kinematics"]["a"][2] = "450 mm"
    data["limits"]["qd_max"][0] = "2 rad/s"
    cfg = parse_robot_config(data)
    assert cfg.kinematics.a[2] == pytest.approx(0.45)
    assert cfg.limits.qd_max[0] == pytest.approx(2.0)


def _broken(data, path, value, delete=False):
    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize(
    "path, value, delete, field, words",
    [
        (("links", 1, "mass"), "heavy", False, "links[1].mass", "number"),
        (("links", 2, "mass"), -3.0, False, "links[2].mass", "greater than or equal"),
        (("drive",), None, True, "drive", "required field is missing"),
        (("friction", "models", "2", "kind"), "magic", False, "friction.models.2", "unknown friction model kind"),
        (("kinematics", "a"), [0.0, 0.45], False, "kinematics", "6 values"),
        (("limits", "q_max", 0), "10 furlongs", False, "limits.q_max[0]", "unknown unit"),
        (("drive", "gear_ratio", 3), 0.0, False, "drive.gear_ratio", "non-zero"),
        (("name",), None, True, "name", "required"),
        (("links", 0, "colour"), "red", False, "links[0].colour", "unknown field"),
        (("limits", "q_min", 0), "200 deg", False, "limits", "q_min must be below q_max"),
    ],
)
def test_broken_config_names_the_field(rx90b_data, path, value, delete, field, words):
    data = _broken(rx90b_data, path, value, delete)
    with pytest.raises(ConfigError) as info:
        parse_robot_config(data, "robot.yaml")
    line = info.value.one_line()
    assert "\n" not in line
    assert line.startswith("robot.yaml: ")
    assert field in line, line
    assert words in line, line


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: robot\nname: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("42\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(scalar)
    other = tmp_path / "other.yaml"
    other.write_text("kind: spaceship\nname: x\n")
    with pytest.raises(ConfigError, match="unknown config kind"):
        load_config(other)


def _paths(data, prefix=()):
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _paths(value, prefix + (i,))
    else:
        yield prefix


junk = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_hypothesis_broken_configs_never_traceback(rx90b_data, data):
    """Any leaf replaced by junk, or deleted, validates or fails with a one-line ConfigError."""
    leaves = list(_paths(rx90b_data))
    path = data.draw(st.sampled_from(leaves))
    delete = data.draw(st.booleans())
    value = data.draw(junk)
    broken = _broken(rx90b_data, path, value, delete=delete and not isinstance(path[-1], int))
    try:
        parse_robot_config(broken, "fuzz.yaml")
    except ConfigError as exc:
        assert "\n" not in exc.one_line()
        assert exc.one_line().startswith("fuzz.yaml")


# --------------------------------------------------------------------------------------------
# what rx90 config check reports (everything identify would refuse)
# --------------------------------------------------------------------------------------------


def _per_joint_friction(data):
    data = copy.deepcopy(data)
    data["friction"]["models"] = {str(j): {"kind": "classic", "coulomb": 1.0, "viscous": 0.5} for j in range(1, 7)}
    del data["friction"]["presliding"]
    return data


def test_presliding_stiffness_defaults_to_one_per_friction_model(rx90b_data):
    """Issue 16: a config without friction.presliding passed check, then identify refused 7 values for 6 models."""
    import numpy as np

    from rx90.config import DEFAULT_PRESLIDING_STIFFNESS
    from rx90.model.arm.robot import Robot

    per_joint = parse_robot_config(_per_joint_friction(rx90b_data), "per_joint.yaml")
    coupled = copy.deepcopy(rx90b_data)
    del coupled["friction"]["presliding"]
    for cfg, n_models in ((per_joint, 6), (parse_robot_config(coupled, "coupled.yaml"), 7)):
        assert cfg.friction.presliding.stiffness == [DEFAULT_PRESLIDING_STIFFNESS] * n_models
        robot = Robot(cfg)
        assert robot.presliding_stiffness().shape == (n_models,)
        q = np.zeros((40, 6))
        qd = np.outer(np.sin(np.linspace(0, 2 * np.pi, 40)), np.ones(6))
        assert np.all(np.isfinite(robot.presliding_factor(q, qd, np.zeros((40, 6)), 250.0)))
    wrong = copy.deepcopy(rx90b_data)
    wrong["friction"]["presliding"]["stiffness"] = [1e4] * 6
    with pytest.raises(ConfigError) as info:
        parse_robot_config(wrong, "robot.yaml")
    assert "presliding.stiffness needs 7 values" in info.value.one_line() and "1, 2, 3, 4, a, b, c" in info.value.one_line()


def test_config_check_reports_parameters_and_warnings(tmp_path, rx90b_data):
    import json

    from typer.testing import CliRunner

    from rx90.cli import app

    runner = CliRunner()
    summary = json.loads(runner.invoke(app, ["config", "check", str(RX90B), "--json"]).stdout)
    assert summary["parameter_count"] == 82 == len(summary["parameter_names"]) and summary["warnings"] == []
    assert summary["parameter_names"][-2:] == ["T_aBL_7(c)", "c_v_7(c)"] and summary["closed_form_ik"] is True
    path = tmp_path / "per_joint.yaml"
    path.write_text(yaml.safe_dump(_per_joint_friction(rx90b_data)))
    result = runner.invoke(app, ["config", "check", str(path), "--json"])
    summary = json.loads(result.stdout)
    assert summary["parameter_count"] == 86 and summary["presliding_stiffness"] == [5e4] * 6  # 68 + per joint T_c, c_v, tau_off
    assert len(summary["warnings"]) == 1 and "qd5 + qd6" in summary["warnings"][0] and "3.50" in summary["warnings"][0]
    text = runner.invoke(app, ["config", "check", str(path)]).stdout
    assert "86 parameters: m1 msx1" in text and "warning" in text
    wrong = copy.deepcopy(rx90b_data)
    wrong["friction"]["presliding"]["stiffness"] = [1e4] * 6
    path.write_text(yaml.safe_dump(wrong))
    result = runner.invoke(app, ["config", "check", str(path)])
    assert result.exit_code == 2 and "presliding.stiffness needs 7 values" in result.stderr
    assert "82 parameters" not in runner.invoke(app, ["identify", "--help"]).stdout  # the count depends on the robot
