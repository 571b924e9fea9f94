"""Model artefacts: friction/1 -> friction models, params/1 read/write, a robot built from them.

The one place where an identified model becomes a :class:`~rx90.model.robot.Robot` again, so
``validate``, ``simulate`` and ``diagnose`` use it unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, load_table, save_table
from rx90.errors import Rx90Error
from rx90.model.friction import JointFriction, model_from_dict
from rx90.model.robot import Robot, load_robot

PARAMS_SCHEMA = "params/1"
FRICTION_SCHEMA = "friction/1"
PARAMS_COLUMNS = ("index", "name", "group", "value", "prior", "std", "identifiable")


def load_friction(path: str | Path) -> JointFriction:
    """Friction models from a friction/1 file (the tribological fits)."""
    path = Path(path)
    df, _ = load_table(path, FRICTION_SCHEMA, required_columns=("model", "kind", "T_aBL", "qd_s", "delta_a"))
    models = {}
    for row in df.to_dict("records"):
        try:
            models[str(row["model"])] = model_from_dict(row)
        except Rx90Error as exc:
            raise Rx90Error(f"model {row['model']}: {exc.message}", file=path, field=exc.field) from None
    try:
        return JointFriction(models)
    except Rx90Error as exc:
        raise Rx90Error(exc.message, file=path, field="model") from None


def friction_to_records(friction: JointFriction) -> list[dict]:
    """JSON-able description of friction models (kind and every field) for params/1 metadata."""
    return [{"model": key, **model.as_dict()} for key, model in friction.models.items()]


def friction_from_records(records: list[dict], file=None) -> JointFriction:
    try:
        return JointFriction({str(r["model"]): model_from_dict(r) for r in records})
    except (Rx90Error, KeyError) as exc:
        raise Rx90Error(f"friction models in the metadata are invalid: {exc}", file=file, field="friction") from None


def params_frame(robot: Robot, values: np.ndarray, std: np.ndarray, identifiable: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "index": np.arange(robot.n_parameters),
            "name": robot.parameter_names,
            "group": robot.parameter_groups,
            "value": np.asarray(values, float),
            "prior": robot.p_prior,
            "std": np.asarray(std, float),
            "identifiable": np.asarray(identifiable, bool),
        }
    )


def save_params(path: Path, robot: Robot, values, std, identifiable, provenance: Provenance) -> Path:
    """Write params/1; the friction models (nonlinear parameters) go into the metadata."""
    provenance.extra.setdefault("friction_models", friction_to_records(robot.friction))
    return save_table(path, params_frame(robot, values, std, identifiable), provenance)


def load_params(path: str | Path) -> tuple[pd.DataFrame, Provenance]:
    path = Path(path)
    df, prov = load_table(path, PARAMS_SCHEMA, required_columns=PARAMS_COLUMNS, numeric_columns=("index", "value", "prior"))
    return df, prov


def robot_from_params(robot_path: str | Path, params_path: str | Path | None) -> Robot:
    """The robot of a config with, if given, an identified params/1 model's values and friction models."""
    robot = load_robot(robot_path)
    if params_path is None:
        return robot
    params_path = Path(params_path)
    df, prov = load_params(params_path)
    records = prov.extra.get("friction_models")
    if records:
        robot = robot.with_friction(friction_from_records(records, params_path))
    names = list(df["name"])
    base_names = robot.parameter_names
    if names[: len(base_names)] != base_names:
        first = next((i for i, (a, b) in enumerate(zip(names, base_names)) if a != b), min(len(names), len(base_names)))
        raise Rx90Error(
            f"parameter {first} is {names[first] if first < len(names) else 'missing'!r}, the robot {robot.name} expects "
            f"{base_names[first] if first < len(base_names) else 'no more'!r}: params file of another robot?",
            file=params_path,
            field="name",
        )
    model_robot = prov.extra.get("robot")
    if model_robot is not None and model_robot != robot.name:
        raise Rx90Error(f"identified for robot {model_robot!r}, the config is {robot.name!r}", file=params_path, field="robot")
    values = df["value"].to_numpy(float)[: len(base_names)]
    try:
        return robot.with_parameters(values)
    except Rx90Error as exc:
        raise Rx90Error(exc.message, file=params_path, field=exc.field) from None


def nan_to_none(value: float):
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value


PRESLIDING_CHOICES = ("config", "lugre", "arctan", "switching")


def presliding_mode(robot: Robot, presliding: str | None) -> str:
    """The pre-sliding friction the regressor uses: the config's (``None``/"config") or the one named."""
    if presliding is None or presliding == "config":
        return robot.config.friction.presliding.model
    if presliding not in PRESLIDING_CHOICES:
        raise Rx90Error(f"pre-sliding must be one of {list(PRESLIDING_CHOICES)}, got {presliding!r}", field="--presliding")
    return presliding


def model_presliding(robot: Robot, params: Path | None) -> str:
    """The pre-sliding friction a params/1 model was identified with (its metadata), else the config's."""
    if params is not None:
        _, provenance = load_params(params)
        recorded = provenance.extra.get("presliding")
        if recorded in PRESLIDING_CHOICES[1:]:
            return recorded
    return robot.config.friction.presliding.model
