"""The virtual robot: this robot (drawn around its data sheet) with hidden effects, as one plant.

The effects are mechanisms of the plant (:mod:`rx90.virtual.hidden`), written independently of
``diagnose``'s candidate terms. ``--effects NAME`` draws the magnitude around the default with the
robot seed (``default x U(0.6, 1.5)``, never a round value or a grid point: the same in every
experiment on this robot);
``NAME=VALUE`` sets it. Three effects (``backlash``, ``cogging``, ``gear_friction``) are outside the
diagnosis catalogue.

Public API: ``EffectSpec``, ``CATALOGUE``, ``parse_effects(spec) -> dict`` (name -> value or None
when drawn), ``VirtualRobot(config, effects, *, seed, robot_seed, thermal_time_constant,
accelerometer)`` (``robot``, ``plant``, ``effects`` (drawn magnitudes), ``requested``,
``nominal_gear_matrix``, ``nominal_motor_constant``, ``joint_angles``, ``nominal_torque``,
``temperatures_degC``, ``truth_record``), ``effect_names``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rx90.config import RobotConfig
from rx90.errors import Rx90Error
from rx90.virtual.hidden import EFFECTS, OUTSIDE_CATALOGUE, draw_effects
from rx90.virtual.plant import AMBIENT_DEGC, TEMPERATURE_RESOLUTION_K, Plant
from rx90.virtual.robot import ROBOT_SEED, draw_robot

__all__ = ["AMBIENT_DEGC", "CATALOGUE", "EffectSpec", "TEMPERATURE_RESOLUTION_K", "VirtualRobot", "effect_names",
           "parse_effects"]

N_JOINTS = 6


@dataclass(frozen=True)
class EffectSpec:
    """One hidden effect: name, default magnitude (drawn around when no value is given), unit,
    what VALUE sets, the mechanism, whether a diagnosis candidate describes it."""

    name: str
    default: float
    unit: str
    magnitude: str
    mechanism: str
    in_catalogue: bool

    def as_dict(self) -> dict:
        return {"name": self.name, "default": self.default, "unit": self.unit, "magnitude": self.magnitude,
                "mechanism": self.mechanism, "drawn": "default x U(0.6, 1.5) when no value is given",
                "describable_by_diagnosis": self.in_catalogue}


CATALOGUE: dict[str, EffectSpec] = {
    name: EffectSpec(name, default, unit, magnitude, mechanism, name not in OUTSIDE_CATALOGUE)
    for name, (default, unit, magnitude, mechanism) in EFFECTS.items()
}

_RANGES = {
    "thermal": (0.0, 200.0, "in [0, 200] K"), "load_friction": (0.0, 50.0, "in [0, 50]"),
    "coulomb": (0.0, 0.2, "in [0, 0.2] x T_max"), "presliding_stiffness": (1e-3, 100.0, "in (0, 100]"),
    "elasticity": (0.5, 200.0, "in (0.5, 200] Hz"), "payload_error": (-0.99, 10.0, "> -1"),
    "motor_constant": (-0.5, 1.0, "in (-0.5, 1)"), "ripple": (0.0, 5.0, "in [0, 5] x level"),
    "backlash": (0.0, 0.01, "in [0, 0.01] rad"), "cogging": (0.0, 5.0, "in [0, 5] x level"),
    "gear_friction": (0.0, 0.9, "in [0, 0.9] (relative modulation of the slip limits)"),
}


def parse_effects(spec) -> dict[str, float | None]:
    """Effects from ``"thermal,ripple=0.3"``, a list of such items, or a mapping: name -> VALUE, or
    None for a name alone (its magnitude is drawn by the virtual robot with its robot seed, the same in every experiment). Unknown or
    repeated names, non-numeric, non-finite or out-of-range values raise :class:`Rx90Error`."""
    if spec is None:
        return {}
    if isinstance(spec, Mapping):
        items = [(str(k), v) for k, v in spec.items()]
    else:
        parts = [spec] if isinstance(spec, str) else list(spec)
        items = []
        for part in parts:
            for item in str(part).split(","):
                item = item.strip()
                if not item:
                    continue
                name, sep, value = item.partition("=")
                items.append((name.strip(), value.strip() if sep else None))
    out: dict[str, float | None] = {}
    for name, value in items:
        if name not in CATALOGUE:
            raise Rx90Error(f"unknown effect {name!r}; known: {', '.join(CATALOGUE)}", field="effects")
        if name in out:
            raise Rx90Error(f"effect {name!r} given twice", field="effects")
        if value is None or value == "":
            out[name] = None
            continue
        try:
            magnitude = float(value)
        except (TypeError, ValueError):
            raise Rx90Error(f"effect {name}: magnitude must be a number, got {value!r}", field="effects") from None
        if not math.isfinite(magnitude):
            raise Rx90Error(f"effect {name}: magnitude must be finite, got {value!r}", field="effects")
        low, high, text = _RANGES[name]
        if not (low <= magnitude <= high) or (name in ("presliding_stiffness", "elasticity") and magnitude <= low):
            raise Rx90Error(f"effect {name}: magnitude {magnitude:g} out of range, expected {text}", field="effects")
        out[name] = magnitude
    return out


def effect_names() -> Sequence[str]:
    return tuple(CATALOGUE)


#: Robots drawn so far, by (config, seed): a draw is deterministic and its cabinet's commissioning check
#: costs about 0.5 s, while every experiment builds its VirtualRobot anew. Each caller gets its own copy.
_DRAWN: dict = {}


def _drawn(config, robot_seed: int):
    """``draw_robot(config, robot_seed)``, computed once per config content and seed (a deep copy each call)."""
    import copy

    key = (config.model_dump_json(), robot_seed)
    if key not in _DRAWN:
        if len(_DRAWN) >= 64:
            _DRAWN.clear()
        _DRAWN[key] = draw_robot(config, robot_seed)
    return copy.deepcopy(_DRAWN[key])


class VirtualRobot:
    """The robot the measurements come from: this robot, its effects, its plant (one experiment).

    ``config``: the robot config (data sheet); ``effects``: :func:`parse_effects` output or spec;
    ``seed``: the experiment seed (noise, runs); ``robot_seed``: which physical robot, with its hidden
    effects' drawn magnitudes, ratios and phases (default :data:`rx90.virtual.robot.ROBOT_SEED`, the same in every
    experiment); ``thermal_time_constant`` overrides the drawn thermal time constants [s] (tests);
    ``test_mass`` (mass [kg], com (3,) [m], inertia about it (3, 3) [kg m²], flange frame): a known
    mass clamped to the head for this experiment (thesis 4.4.4), the arm otherwise the same.
    """

    def __init__(self, config: RobotConfig, effects=None, *, seed: int = 0, robot_seed: int = ROBOT_SEED,
                 thermal_time_constant: float | None = None, accelerometer: bool = False,
                 test_mass: tuple | None = None):
        self.config = config
        self.requested = parse_effects(effects)
        # the hidden effects belong to this robot, not to the experiment: their drawn magnitudes, ratios
        # and phases come from the robot seed, so every experiment on it meets the same robot (its
        # stiffness, its ripple phases); the experiment seed drives the noise and the runs
        self.effects = draw_effects(self.requested, int(robot_seed))
        self.seed = int(seed)
        self.robot = _drawn(config, int(robot_seed))
        self.test_mass = test_mass
        self.plant = Plant(self.robot, self.effects, seed=int(robot_seed), accelerometer=accelerometer,
                           thermal_time_constant=thermal_time_constant, test_mass=test_mass)
        T = np.diag(np.asarray(config.drive.gear_ratio, float))
        T[5, 4] = config.drive.n56
        self.nominal_gear_matrix = T
        self.nominal_motor_constant = np.asarray(config.drive.motor_constant, float)

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def thermal(self) -> bool:
        return "thermal" in self.effects

    def joint_angles(self, phi: np.ndarray) -> np.ndarray:
        """q = T^-1 phi with the data sheet's gear matrix (what the cabinet reports) [rad]."""
        return np.linalg.solve(self.nominal_gear_matrix, np.asarray(phi, float).T).T

    def nominal_torque(self, current: np.ndarray) -> np.ndarray:
        """T^T K_nominal i [N·m], thesis (2.6), with the data sheet's motor constants."""
        return np.asarray(current, float) @ (np.diag(self.nominal_motor_constant) @ self.nominal_gear_matrix)

    def temperatures_degC(self) -> np.ndarray:
        return self.plant.temperature_degC.copy()

    def truth_record(self) -> dict:
        """What the scoring tests may know: this robot, its true parameters (model order), the effects."""
        robot = self.robot
        factor = 1.0 + self.effects.get("payload_error", 0.0)
        parameters = robot.truth_parameters(payload_mass_factor=factor)
        head = robot.arm.head
        return {
            "robot": self.config.name,
            "plant": "rx90.virtual (MuJoCo arm, generalised Maxwell-slip friction, cabinet kernel)",
            "requested_effects": dict(self.requested),
            "effects": dict(self.effects),
            "parameters": parameters,
            "parameters_without_effects": robot.truth_parameters(),
            "parameter_frames": "this robot's own joint frames (its DH differs from the data sheet by the draws)",
            "friction": robot.equivalent_friction(),
            "friction_note": "the model's sliding law fitted to this robot's steady GMS curve (0.002-4 rad/s)",
            "motor_constant": self.plant.setup.motor_constant.tolist(),
            "nominal_motor_constant": self.nominal_motor_constant.tolist(),
            "payload": None if head is None else {"mass": head[0] * factor, "com": list(head[1]),
                                                  "inertia_com": (np.asarray(head[2]) * factor).tolist()},
            "test_mass": None if self.test_mass is None else {
                "mass": float(self.test_mass[0]), "com": [float(x) for x in self.test_mass[1]],
                "inertia_com": np.asarray(self.test_mass[2], float).tolist(),
                "note": "clamped to the head for this experiment; not in parameters (the arm's own)"},
            "this_robot": robot.as_dict(),
            "effect_details": self.plant.setup.details,
            "temperature": {"ambient_degC": AMBIENT_DEGC, "final_degC": self.plant.temperature_degC.tolist()},
        }
