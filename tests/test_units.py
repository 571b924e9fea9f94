"""Unit kinds in config files: every quantity field declares its kind; a unit of another kind is refused.

The mechanism is one type per kind in :mod:`rx90.config` (``Length``, ``Speed``, ...); these tests
check it on the shipped robot and seam files, through the CLI, and by a property over every
(field kind, unit) pair.
"""

from __future__ import annotations

import copy
import math
import typing

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel
from typer.testing import CliRunner

from rx90 import config as cfgmod
from rx90.cli import app
from rx90.config import KINDS, QuantityKind, SeamConfig, load_seam_config, parse_robot_config
from rx90.errors import ConfigError

from conftest import ROOT, RX90B

LINE = ROOT / "configs" / "seams" / "line.yaml"
runner = CliRunner()


@pytest.fixture(scope="module")
def robot_data():
    return yaml.safe_load(RX90B.read_text())


@pytest.fixture(scope="module")
def seam_data():
    return yaml.safe_load(LINE.read_text())


def _set(data, path, value):
    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def _get(data, path):
    """The value at ``path``, or None where the file leaves the field at its default."""
    for key in path:
        try:
            data = data[key]
        except (KeyError, IndexError):
            return None
    return data


# the three examples (issue 20, item 1), through the files and the CLI
@pytest.mark.parametrize("kind, path, value, field, given, expected", [
    ("seam", ("speed",), "100 deg", "speed", "deg", "speed"),
    ("seam", ("tolerance", "lateral"), "0.1 kg", "tolerance.lateral", "kg", "length"),
    ("robot", ("tool", "payload", "mass"), "4.12 m/s", "tool.payload.mass", "m/s", "mass"),
])
def test_wrong_kind_exits_2_naming_file_field_unit_and_kind(tmp_path, robot_data, seam_data, kind, path, value, field, given,
                                                            expected):
    data = _set(seam_data if kind == "seam" else robot_data, path, value)
    bad = tmp_path / f"bad_{kind}.yaml"
    bad.write_text(yaml.safe_dump(data, sort_keys=False))
    result = runner.invoke(app, ["config", "check", str(bad)])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert str(bad) in line and field in line and f"'{given}'" in line, line
    assert f"this field is a {expected}" in line or f"this field is an {expected}" in line, line
    assert "Traceback" not in result.output


def test_right_kind_converts_to_si(tmp_path, seam_data):
    data = _set(_set(seam_data, ("speed",), "0.25 m/s"), ("tolerance", "lateral"), "50 mm")
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    seam = load_seam_config(path)
    assert seam.speed == pytest.approx(0.25) and seam.tolerance.lateral == pytest.approx(0.05)


# every float-valued field of every config model declares a kind, except the dimensionless ones
DIMENSIONLESS = {("Drive", "gear_ratio"), ("Drive", "n56"), ("GearModel", "delta_a"), ("GearModel", "delta_v"),
                 ("BearingModel", "delta_a"), ("ClassicModel", "delta"), ("PreSliding", "damping_ratio"),
                 ("Flexibility", "damping_ratio"), ("Spring", "compressibility"), ("Spring", "polytropic_exponent"),
                 ("Spring", "scale"), ("Controller", "k_tff"),
                 # the prior's standard deviations as shares of the prior's values
                 *{("PriorUncertainty", name) for name in ("main_link_mass", "wrist_link_mass", "com_relative",
                                                          "main_link_inertia", "wrist_link_inertia", "motor_inertia",
                                                          "payload_mass")}}


def _floats_without_kind(annotation) -> bool:
    """True when the annotation holds a float that carries no QuantityKind."""
    if annotation is float:
        return True
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is typing.Annotated:
        base, *meta = args
        if base is float:
            return not any(isinstance(m, QuantityKind) for m in meta)
        return _floats_without_kind(base)
    return any(_floats_without_kind(a) for a in args)


def test_every_quantity_field_declares_its_kind():
    models = [obj for obj in vars(cfgmod).values()
              if isinstance(obj, type) and issubclass(obj, BaseModel) and obj.__module__ == cfgmod.__name__]
    assert len(models) > 15
    undeclared = []
    for model in models:
        for name, info in model.model_fields.items():
            annotation = info.annotation
            if info.metadata:
                annotation = typing.Annotated[annotation, *info.metadata]
            if _floats_without_kind(annotation) and (model.__name__, name) not in DIMENSIONLESS:
                undeclared.append(f"{model.__name__}.{name}")
    assert not undeclared, undeclared


def test_each_unit_belongs_to_one_kind():
    owners: dict[str, list[str]] = {}
    for kind in KINDS.values():
        for unit in kind.units:
            owners.setdefault(unit, []).append(kind.name)
    assert all(len(k) == 1 for k in owners.values()), owners


# representative fields of each kind in the shipped files: (file, path, kind)
FIELDS = [
    ("robot", ("kinematics", "d", 3), "length"),
    ("robot", ("kinematics", "alpha", 1), "angle"),
    ("robot", ("links", 1, "mass"), "mass"),
    ("robot", ("limits", "qd_max", 0), "angular speed"),
    ("robot", ("limits", "qdd_max", 2), "angular acceleration"),
    ("robot", ("limits", "q_max", 4), "angle"),
    ("robot", ("drive", "max_joint_torque", 2), "torque"),
    ("robot", ("drive", "max_current", 0), "current"),
    ("robot", ("controller", "tau_fb", 1), "time"),
    ("robot", ("controller", "velocity_rate_hz"), "frequency"),
    ("robot", ("gravity", 2), "acceleration"),
    ("robot", ("tool", "payload", "mass"), "mass"),
    ("robot", ("tool", "T_flange_tool", "xyz", 2), "length"),
    ("seam", ("speed",), "speed"),
    ("seam", ("tolerance", "vertical"), "length"),
    ("seam", ("points", 1, 1), "length"),
    ("seam", ("rate_hz",), "frequency"),
    ("seam", ("profile", "max_acceleration"), "acceleration"),
]
ALL_UNITS = sorted({u for k in KINDS.values() for u in k.units})


def _parse(which: str, data: dict):
    if which == "robot":
        return parse_robot_config(data, "robot.yaml")
    try:
        return SeamConfig.model_validate(data)
    except Exception as exc:  # the same conversion load_seam_config applies to a file
        raise cfgmod._validation_error(exc, "seam.yaml") from None


@settings(max_examples=120, deadline=None)
@given(field=st.sampled_from(FIELDS), unit=st.sampled_from(ALL_UNITS + ["furlong", "K"]),
       number=st.floats(0.5, 500.0, allow_nan=False), spelling=st.sampled_from(["lower", "as_written"]))
def test_property_unit_accepted_iff_it_is_of_the_fields_kind(robot_data, seam_data, field, unit, number, spelling):
    """Any unit in any field: converted by its factor when of the field's kind, else one line naming it."""
    which, path, kind_name = field
    kind = KINDS[kind_name]
    written = unit if spelling == "lower" else cfgmod._UNIT_SPELLING.get(unit, unit)
    original = _get(robot_data if which == "robot" else seam_data, path)
    sign = -1.0 if isinstance(original, (int, float)) and original < 0 else 1.0  # keep e.g. gravity's sign
    base = robot_data if which == "robot" else seam_data
    data = _set(base, path, f"{sign * number!r} {written}")
    if which == "robot" and path[:2] == ("limits", "q_max"):
        data = _set(data, ("limits", "q_min", path[2]), -1e9)  # keep q_min < q_max for any number
    if which == "seam" and path[0] == "points":
        data = _set(data, ("points", 0), [0.0, 0.0, 0.0])
    try:
        parsed = _parse(which, data)
    except ConfigError as exc:
        line = exc.one_line()
        if unit in kind.units:
            # of the right kind: only a range check of the field itself may refuse it, never the unit
            assert "unit" not in line, line
            return
        assert "\n" not in line and f"'{written}'" in line and kind.name in line, line
        field_name = "".join(f"[{p}]" if isinstance(p, int) else ("." if i else "") + p for i, p in enumerate(path))
        assert f": {field_name}: " in line, line
        return
    assert unit in kind.units, f"{unit!r} accepted in a {kind.name} field"
    node = parsed
    for key in path:
        node = node[key] if isinstance(key, int) else getattr(node, key)
    assert math.isclose(node, sign * number * kind.units[unit], rel_tol=1e-12)
