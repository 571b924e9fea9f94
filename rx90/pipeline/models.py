"""Model artefacts: friction/1 -> friction models, params/1 read/write, a robot built from them.

The one place where an identified model becomes a :class:`~rx90.model.arm.robot.Robot` again, so
``validate``, ``simulate`` and ``diagnose`` use it unchanged; also the readers several stages share:
the effects a diagnosis appended to a params/1 model, flexibility/1 and ltv/2 (read and write).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from typing import Any

from rx90.artefacts import Provenance, load_hdf5, load_json, load_table, save_hdf5, save_table
from rx90.config import CLOSED_LOOP_LAWS, REGRESSOR_PRESLIDING, load_robot_config
from rx90.errors import ArtefactError, Rx90Error
from rx90.model.effects import terms as et
from rx90.model.friction.models import JointFriction, model_from_dict
from rx90.model.identification.solvers import link_realisability
from rx90.model.ltv.perturbation import LTVModel, kinematics_hash, model_hash
from rx90.model.arm.calibration import config_with_geometry
from rx90.model.arm.robot import Robot, load_robot
from rx90.schemas import FLEXIBILITY, FRICTION, KINEMATICS, LTV, PARAMS, PARAMS_COLUMNS, PROGRAM, SVD



@dataclass(frozen=True)
class FrictionFile:
    """A friction/1 file read once: its friction models and, per model, the Stribeck fit's row (for the
    ``<field>_std`` standard errors of the magnitudes)."""

    path: Path
    friction: JointFriction
    rows: dict[str, dict]

    def standard_errors(self, friction: JointFriction | None = None) -> np.ndarray:
        """Standard errors of ``friction``'s magnitudes (``linear_names`` order; default the file's own
        models) from the ``<field>_std`` columns; NaN where the file has none."""
        out = []
        for key, model in (friction or self.friction).models.items():
            for name in model.linear_names:
                value = self.rows.get(key, {}).get(f"{name}_std")
                out.append(float(value) if value is not None and np.isfinite(value) and value > 0 else np.nan)
        return np.array(out, float)


def read_friction(path: str | Path) -> FrictionFile:
    """The friction/1 file (the tribological fits), read and checked once."""
    path = Path(path)
    df, _ = load_table(path, FRICTION.id, required_columns=FRICTION.required)
    rows = {str(row["model"]): row for row in df.to_dict("records")}
    models = {}
    for key, row in rows.items():
        try:
            models[key] = model_from_dict(row)
        except Rx90Error as exc:
            raise Rx90Error(f"model {key}: {exc.message}", file=path, field=exc.field) from None
    try:
        return FrictionFile(path, JointFriction(models), rows)
    except Rx90Error as exc:
        raise Rx90Error(exc.message, file=path, field="model") from None


def load_friction(path: str | Path) -> JointFriction:
    """Friction models from a friction/1 file (the tribological fits)."""
    return read_friction(path).friction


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
    if PARAMS.meta(provenance.extra, "friction_models") is None:
        provenance.extra.update(PARAMS.extra(friction_models=friction_to_records(robot.friction)))
    return save_table(path, params_frame(robot, values, std, identifiable), provenance)


def load_params(path: str | Path) -> tuple[pd.DataFrame, Provenance]:
    path = Path(path)
    df, prov = load_table(path, PARAMS.id, required_columns=PARAMS_COLUMNS, numeric_columns=("index", "value", "prior"))
    return df, prov


def robot_from_params(robot_path: str | Path, params_path: str | Path | None, *, realisable: bool = True,
                      kinematics: str | Path | None = None) -> Robot:
    """The robot of a config with, if given, an identified params/1 model's values and friction models.

    ``kinematics``: a calibrated geometry (kinematics/1 from ``rx90 fit-kinematics``) replaces the
    config's modified-DH table and focal point before the model is built
    (:func:`rx90.model.arm.calibration.config_with_geometry`); everything else is the config's.

    The pre-sliding stiffness factor identification chose (metadata ``presliding_stiffness_factor``)
    scales the config's c0, and ``rx90 fit-tracking``'s factor per friction model (metadata
    ``presliding_model_factors``) that; its cabinet options (``controller_overrides``) override the
    config's controller. A model with a link that is not physically realisable cannot be
    simulated: refused with the link and what is wrong; with ``realisable=False`` the robot keeps
    the config's inertias instead and the caller evaluates the identified vector through the
    regressor (:func:`params_vector`), which needs no inertia.
    """
    if kinematics is None:
        robot = load_robot(robot_path)
    else:
        try:
            config = config_with_geometry(load_robot_config(robot_path), load_kinematics(kinematics))
        except Rx90Error as exc:
            if exc.file is not None:
                raise
            raise Rx90Error(exc.message, file=Path(kinematics), field=exc.field) from None
        robot = Robot(config)
    if params_path is None:
        return robot
    params_path = Path(params_path)
    df, prov = load_params(params_path)
    records = PARAMS.meta(prov.extra, "friction_models")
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
    model_robot = PARAMS.meta(prov.extra, "robot")
    if model_robot is not None and model_robot != robot.name:
        raise Rx90Error(f"identified for robot {model_robot!r}, the config is {robot.name!r}", file=params_path, field="robot")
    robot.presliding_scale = float(PARAMS.meta(prov.extra, "presliding_stiffness_factor") or 1.0)
    factors = PARAMS.meta(prov.extra, "presliding_model_factors")
    if factors is not None:
        try:
            factors = np.asarray(factors, float).reshape(-1) if isinstance(factors, list) else np.array([np.nan])
        except (TypeError, ValueError):
            factors = np.array([np.nan])
        if factors.shape != robot.presliding_model_factors.shape or not np.all(np.isfinite(factors) & (factors > 0)):
            raise Rx90Error(f"expected {robot.presliding_model_factors.size} positive factors, one per friction model "
                            f"{list(robot.friction.model_keys)}", file=params_path, field="presliding_model_factors")
        robot.presliding_model_factors = factors
    law = PARAMS.meta(prov.extra, "presliding_law")
    if law is not None:

        if law not in CLOSED_LOOP_LAWS:
            raise Rx90Error(f"expected one of {list(CLOSED_LOOP_LAWS)}, got {law!r}",
                            file=params_path, field="presliding_law")
        robot.fitted_presliding_law = law
    overrides = PARAMS.meta(prov.extra, "controller_overrides")
    if overrides is not None:
        if not isinstance(overrides, dict):
            raise Rx90Error("expected a mapping of controller settings", file=params_path, field="controller_overrides")
        robot.controller_overrides = dict(overrides)
        try:
            robot.controller_settings()
        except Rx90Error as exc:
            raise Rx90Error(exc.message, file=params_path, field=f"controller_overrides: {exc.field}") from None
    values = df["value"].to_numpy(float)[: len(base_names)]
    if not np.all(np.isfinite(values)):
        bad = [n for n, v in zip(base_names, values) if not np.isfinite(v)]
        raise Rx90Error(f"non-finite parameter values: {bad[:5]}", file=params_path, field="value")
    problems = [r for r in (link_realisability(values[10 * k : 10 * k + 10], k + 1) for k in range(len(robot.config.links)))
                if not r.realisable]
    if problems and not realisable:
        return robot
    try:
        if problems:
            raise Rx90Error("")
        return robot.with_parameters(values)
    except (Rx90Error, RuntimeError) as exc:
        if problems:
            what = "; ".join(f"link {r.link}: {r.reason}" for r in problems)
            raise Rx90Error(f"not physically realisable ({what}): a simulation needs a realisable model; identify it with "
                            "`rx90 identify --method consistent`", file=params_path, field="value") from None
        raise Rx90Error(getattr(exc, "message", str(exc)), file=params_path, field=getattr(exc, "field", "value")) from None


def load_cabinet(path: str | Path) -> dict:
    """The controller overrides of a fitted cabinet (``cabinet.json`` of ``rx90 simulate --trajectory LOG
    --fit-cabinet-on LOG_A``, schema tracking/1: set-point delay, torque feed-forward, k_tff)."""
    from rx90.schemas import TRACKING

    path = Path(path)
    doc = load_json(path, TRACKING.id)  # ArtefactError (an Rx90Error): missing, not JSON, another schema
    controller = doc.get("controller") if isinstance(doc, dict) else None
    if not isinstance(controller, dict):
        raise Rx90Error("expected a mapping of controller settings", file=path, field="controller")
    return dict(controller)


def params_vector(params_path: str | Path, robot: Robot) -> np.ndarray:
    """The identified parameter vector of a params/1 file, in the robot's order (no realisability needed)."""
    df, _ = load_params(params_path)
    names = list(df["name"])
    if names[: robot.n_parameters] != robot.parameter_names:
        raise Rx90Error("its parameters do not match this robot's parameter vector", file=params_path, field="name")
    return df["value"].to_numpy(float)[: robot.n_parameters]


def nan_to_none(value: float):
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else value


PRESLIDING_CHOICES = ("config",) + REGRESSOR_PRESLIDING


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
        recorded = PARAMS.meta(provenance.extra, "presliding")
        if recorded in PRESLIDING_CHOICES[1:]:
            return recorded
    return robot.config.friction.presliding.model


def load_appended_effects(params_path: str | Path, robot: Robot | None = None) -> list[tuple[et.EffectTerm, np.ndarray]]:
    """The effects a diagnosis appended to a params/1 model: [(term, values)], empty for a plain model.

    Evaluate them with ``term.torque(effect_context(robot, ...), values)`` or
    :func:`~rx90.model.effects.terms.appended_effect_torque`.
    """
    df, prov = load_params(params_path)
    records = PARAMS.meta(prov.extra, "effects", [])
    gear = None if robot is None else robot.gear_matrix
    values_by_name = dict(zip(df["name"], df["value"].to_numpy(float)))
    out = []
    for record in records:
        term = et.term_from_spec(record["spec"], gear)
        try:
            values = np.array([values_by_name[n] for n in term.names], float)
        except KeyError as exc:
            raise Rx90Error(f"effect {term.label}: row {exc.args[0]!r} missing", file=params_path, field="name") from None
        out.append((term, values))
    return out


def load_kinematics(path: str | Path) -> dict:
    """The calibrated geometry of a kinematics/1 file (``rx90 fit-kinematics``): its ``geometry`` mapping, checked."""
    path = Path(path)
    doc = load_json(path, KINEMATICS.id)
    geometry = doc.get("geometry") if isinstance(doc, dict) else None
    if not isinstance(geometry, dict):
        raise Rx90Error("expected a 'geometry' mapping (alpha, a, d, theta_offset, tool_xyz)", file=path, field="geometry")
    return geometry


def load_flexibility(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(stiffness, damping, document) of a flexibility/1 file, checked."""
    path = Path(path)
    doc = load_json(path, FLEXIBILITY.id)
    try:
        k = np.asarray(doc["stiffness_Nm_per_rad"], float)
        d = np.asarray(doc["damping_Nm_s_per_rad"], float)
    except (KeyError, TypeError, ValueError):
        raise Rx90Error("expected stiffness_Nm_per_rad and damping_Nm_s_per_rad (6 numbers each)", file=path,
                        field="stiffness_Nm_per_rad") from None
    if k.shape != (6,) or d.shape != (6,) or not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))) or np.any(k < 0) or np.any(d < 0):
        raise Rx90Error("stiffness and damping must be 6 finite numbers >= 0", file=path, field="stiffness_Nm_per_rad")
    return k, d, doc


def elastic_joints(robot: Robot, flexibility: str | Path | None = None, flexible: bool = False
                   ) -> tuple[tuple[np.ndarray, np.ndarray] | None, str | None]:
    """The model's elastic joints as the stages take them (``--flexibility F`` / ``--flexible``):
    ``((stiffness, damping), source)``, or ``(None, None)`` for a rigid model.

    ``flexibility``: an identified flexibility/1 file (:func:`load_flexibility`; a bad file is
    refused naming it); else ``flexible``: the robot config's ``flexibility`` section
    (:meth:`Robot.flexibility`; a config without one is refused). ``source`` names which, for the
    summaries' ``model`` text (:func:`model_text`)."""
    if flexibility is not None:
        k, d, _ = load_flexibility(flexibility)
        return (k, d), f"identified, {flexibility}"
    if flexible:
        elastic = robot.flexibility()
        return elastic, f"config, {robot.config.flexibility.frequency:g} Hz"
    return None, None


def model_text(params: str | Path | None, *, kinematics: str | Path | None = None,
               elastic: tuple[np.ndarray, np.ndarray] | None = None, source: str | None = None) -> str:
    """The summaries' ``model``: which parameters, calibrated kinematics and elastic joints were used."""
    model = "identified model " + str(params) if params is not None else "config priors"
    if kinematics is not None:
        model += f", calibrated kinematics {kinematics}"
    if elastic is not None:
        model += f" with elastic joints {[int(j) + 1 for j in np.flatnonzero(np.asarray(elastic[0]) > 0)]} ({source})"
    return model


def save_program(path: Path, t: np.ndarray, q: np.ndarray, qd: np.ndarray, q_seam: np.ndarray | None,
                 provenance: Provenance) -> Path:
    """Write a seam's joint program (program/1: ``t``, ``q1..6`` [rad], ``qd1..6`` [rad/s], optional
    ``q_seam1..6``), atomically."""
    columns = {"t": np.asarray(t, float)}
    columns.update({f"q{j + 1}": q[:, j] for j in range(6)})
    columns.update({f"qd{j + 1}": qd[:, j] for j in range(6)})
    if q_seam is not None:
        columns.update({f"q_seam{j + 1}": q_seam[:, j] for j in range(6)})
    return save_table(path, pd.DataFrame(columns), provenance)


def load_program(path: str | Path, seam_name: str, t_seam: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """(q, qd, provenance extra) of a program/1 file made for this seam on its set-point instants ``t_seam``.

    Refused with a one-line reason when it is another seam's, has another number of set-points or
    other instants (another speed or radius); non-finite values are refused by :func:`load_table`.
    """
    path = Path(path)
    names = ("t", *(f"q{j}" for j in range(1, 7)), *(f"qd{j}" for j in range(1, 7)))
    df, prov = load_table(path, PROGRAM.id, required_columns=names, numeric_columns=names)
    seam = PROGRAM.meta(prov.extra, "seam")
    if seam is not None and seam != seam_name:
        raise Rx90Error(f"a program for seam {seam!r}, not {seam_name!r}", file=path, field="seam")
    t = df["t"].to_numpy(float)
    if t.shape != np.shape(t_seam) or not np.allclose(t, t_seam, rtol=0.0, atol=1e-9):
        raise Rx90Error(f"{t.size} set-points over {t[-1] - t[0]:.3f} s; the seam at this speed and radius has "
                        f"{np.size(t_seam)} over {t_seam[-1] - t_seam[0]:.3f} s (made for another speed or radius?)",
                        file=path, field="t")
    q = df[[f"q{j}" for j in range(1, 7)]].to_numpy(float)
    qd = df[[f"qd{j}" for j in range(1, 7)]].to_numpy(float)
    return q, qd, prov.extra  # finite: load_table checked the numeric columns


#: Datasets every ltv/2 file must have (declared in :mod:`rx90.schemas`).
REQUIRED_DATASETS = LTV.required
_UNITS = {"grid/t": "s", "nominal/q0": "rad", "nominal/qd0": "rad/s", "nominal/qdd0": "rad/s^2",
          "nominal/qddd0": "rad/s^3", "nominal/T0": "N m", "nominal/T0_rate": "N m/s", "nominal/T_world_tcp": "m",
          "nominal/tip_twist": "m/s, rad/s", "matrices/M0": "kg m^2", "matrices/C0": "N m s/rad",
          "matrices/K0": "N m/rad", "matrices/rotor_inertia": "kg m^2", "output/DF": "m/rad",
          "output/D2F": "m/rad^2", "reference/t_ref": "s", "reference/q_ref": "rad", "reference/qd_ref": "rad/s",
          "tensors/M0": "kg m^2 per parameter unit", "tensors/C0": "N m s/rad per parameter unit",
          "tensors/K0": "N m/rad per parameter unit", "tensors/T0": "N m per parameter unit",
          "tensors/rotor_inertia": "kg m^2 per parameter unit"}

def save_ltv(path: Path, model: LTVModel, provenance: Provenance) -> Path:
    """Write an LTV model with its per-parameter tensors as ltv/2 (layout in :mod:`rx90.pipeline.preprocess`), atomically."""
    if model.tensors is None:
        raise Rx90Error("an ltv/2 file carries the per-parameter tensors: linearise with tensors=True", field="tensors")
    if provenance.extra.get("nominal_sha256") != model.nominal_sha256:
        provenance.extra["nominal_sha256"] = model.nominal_sha256
    provenance.extra.setdefault("model_sha256", model.model_sha256)
    provenance.extra.setdefault("kinematics_sha256", model.kinematics_sha256)
    attrs: dict[str, Any] = {name: {"units": unit} for name, unit in _UNITS.items()}
    attrs["state_space"] = {"x": "(dq [rad], dqd [rad/s])", "u": "dT^(N) [N m]", "y": "dx^(E) [m, rad]"}
    return save_hdf5(path, model.to_arrays(), provenance, attrs=attrs)


def load_ltv(path: str | Path, expected_nominal_hash: str, *, robot: Robot | None = None) -> LTVModel:
    """Read an ltv/2 file for a run whose nominal trajectory hashes to ``expected_nominal_hash``.

    Refused with :class:`Rx90Error` when the file is missing, unreadable or corrupt (truncated,
    another schema, missing or malformed datasets, a stored reference that does not hash to the
    recorded value), stale (linearised along another nominal trajectory: the seam, speed,
    radius, IK branch or robot geometry changed) or, given ``robot``, made for another model.
    """
    path = Path(path)
    if not path.is_file():
        raise Rx90Error("no LTV file here: run `rx90 preprocess` for this seam first", file=path)
    try:
        arrays, provenance = load_hdf5(path, LTV.id, required=REQUIRED_DATASETS)
    except ArtefactError as exc:
        if f"{LTV.name}/{LTV.major - 1}" in exc.message:
            raise ArtefactError("an ltv/1 file (no per-parameter tensors); this rx90 reads ltv/2: run `rx90 preprocess` "
                                "again", file=path, field="rx90.schema") from None
        raise
    recorded = provenance.extra.get("nominal_sha256")
    if not isinstance(recorded, str):
        raise ArtefactError("has no nominal_sha256 in its metadata: not an rx90 LTV file, or corrupt", file=path,
                            field="rx90.extra")
    if recorded != expected_nominal_hash:
        raise Rx90Error(f"stale: linearised along another nominal trajectory (recorded {recorded[:12]}, this run "
                        f"{expected_nominal_hash[:12]}); the seam, speed, radius or robot changed: run "
                        "`rx90 preprocess` again", file=path, field="nominal_sha256")
    model_sha = provenance.extra.get("model_sha256", "")
    try:
        model = LTVModel.from_arrays(arrays, model_sha256=str(model_sha),
                                     robot_name=str(provenance.extra.get("robot", "")),
                                     kinematics_sha256=str(provenance.extra.get("kinematics_sha256", "")))
    except Rx90Error as exc:
        raise ArtefactError(f"corrupt LTV data: {exc.message}", file=path, field=exc.field) from None
    if model.nominal_sha256 != recorded:
        raise ArtefactError("corrupt: the stored reference does not hash to the recorded nominal_sha256", file=path,
                            field="reference")
    if robot is not None and model.model_sha256 != model_hash(robot):
        if model.kinematics_sha256 != kinematics_hash(robot):
            raise Rx90Error("stale: linearised for another robot (kinematics, gear matrix, gravity or parameter "
                            "names differ): run `rx90 preprocess` again", file=path, field="kinematics_sha256")
        model = model.with_parameters(robot)  # other inertias, rotors or spring: a contraction of the tensors
    return model


SVD_FILE_NAME = "svd.h5"


def load_covariance(params_path: str | Path | None, robot: Robot) -> np.ndarray:
    """The identification covariance (thesis 4.66) of a params/1 model: (n, n) SI, n = robot's parameters.

    Read from the svd/1 file ``svd.h5`` that ``rx90 identify`` writes beside params.parquet
    (dataset ``covariance``). Refused with a message naming what is missing: no params file (the
    config priors have no covariance), no svd.h5 beside it, no ``covariance`` dataset, or one of
    the wrong shape or with non-finite values.
    """
    if params_path is None:
        raise Rx90Error("a confidence band needs an identified model with its covariance: give --params "
                        "P.parquet (from rx90 identify, with svd.h5 beside it); the config priors have none",
                        field="--params")
    params_path = Path(params_path)
    svd_path = params_path.parent / SVD_FILE_NAME
    if not svd_path.is_file():
        raise Rx90Error(f"no covariance for this model: {SVD_FILE_NAME} (svd/1, written by rx90 identify) is missing "
                        f"beside it", file=params_path, field="covariance")
    arrays, _ = load_hdf5(svd_path, SVD.id)
    if "covariance" not in arrays:
        raise Rx90Error("has no dataset 'covariance' (an older rx90 identify?): identify again for a band",
                        file=svd_path, field="covariance")
    covariance = np.asarray(arrays["covariance"], float)
    n = robot.n_parameters
    if covariance.ndim != 2 or covariance.shape[0] != covariance.shape[1] or covariance.shape[0] < n:
        raise Rx90Error(f"covariance has shape {covariance.shape}, expected ({n}, {n}) for {robot.name}",
                        file=svd_path, field="covariance")
    if not np.all(np.isfinite(covariance[:n, :n])):
        raise Rx90Error("covariance has non-finite values", file=svd_path, field="covariance")
    names = arrays.get("parameter_names")
    if names is not None:
        names = [x.decode() if isinstance(x, bytes) else str(x) for x in np.asarray(names).ravel()]
        if names[:n] != robot.parameter_names:
            raise Rx90Error("its parameter names do not match the robot's parameter vector", file=svd_path,
                            field="parameter_names")
    return covariance[:n, :n]
