"""Validated configuration files: robot, seam and experiment configs (YAML).

Every user-facing file is parsed here with pydantic and turned into a :class:`ConfigError` that
names the file, the field and what was expected; nothing downstream sees an unvalidated value.

Units: SI inside (rad, s, m, kg, N·m). A scalar may be written with an explicit unit as a string,
``"137.5 deg"``, ``"90 mm"``, ``"356 deg/s"``; a bare number is SI. Lists accept the same per
element. Every field holding a quantity declares its kind (:data:`KINDS`: length, angle, mass,
speed, angular speed, torque, time, frequency, ...) through its type (``Length``, ``Angle``,
``Speed``, ... made by :func:`quantity`); a unit of another kind (``speed: "100 deg"``) is refused
with the unit given and the units the field takes.

Public API
----------
``load_config(path) -> RobotConfig | SeamConfig | ExperimentConfig`` (kind from the top-level
``kind`` key), ``load_robot_config(path)``, ``parse_robot_config(data, source)``,
``RobotConfig``, ``summarise_config(cfg) -> dict``.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rx90.errors import ConfigError

# --------------------------------------------------------------------------------------------
# Quantities with explicit units, each field declaring its kind
# --------------------------------------------------------------------------------------------


class QuantityKind:
    """A physical kind (length, angle, speed, ...): its SI unit and the units a config may use.

    ``units`` maps each accepted unit (lower case, as matched) to its factor to SI. A kind with no
    named units takes bare SI numbers only (e.g. the c_v of thesis (3.48), whose unit depends on
    delta_v).
    """

    def __init__(self, name: str, si: str, units: dict[str, float]):
        self.name, self.si, self.units = name, si, dict(units)

    def __repr__(self) -> str:
        return f"QuantityKind({self.name!r})"

    def describe(self) -> str:
        """``'a speed (m/s, mm/s; a bare number is m/s)'``: for error messages."""
        article = "an" if self.name[0] in "aeiou" else "a"
        if not self.units:
            return f"{article} {self.name} (a bare number in {self.si}; no unit names)"
        return f"{article} {self.name} ({', '.join(_UNIT_SPELLING[u] for u in self.units)}; a bare number is {self.si})"


_DEG = math.pi / 180.0
#: Every kind a config field can declare (SI inside: rad, s, m, kg, N·m).
KINDS: dict[str, QuantityKind] = {k.name: k for k in (
    QuantityKind("length", "m", {"m": 1.0, "mm": 1e-3}),
    QuantityKind("angle", "rad", {"rad": 1.0, "deg": _DEG}),
    QuantityKind("mass", "kg", {"kg": 1.0, "g": 1e-3}),
    QuantityKind("speed", "m/s", {"m/s": 1.0, "mm/s": 1e-3}),
    QuantityKind("acceleration", "m/s^2", {"m/s^2": 1.0, "mm/s^2": 1e-3}),
    QuantityKind("angular speed", "rad/s", {"rad/s": 1.0, "deg/s": _DEG}),
    QuantityKind("angular acceleration", "rad/s^2", {"rad/s^2": 1.0, "deg/s^2": _DEG}),
    QuantityKind("time", "s", {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}),
    QuantityKind("frequency", "Hz", {"hz": 1.0, "khz": 1e3}),
    QuantityKind("force", "N", {"n": 1.0}),
    QuantityKind("torque", "N·m", {"n.m": 1.0, "nm": 1.0}),
    QuantityKind("linear stiffness", "N/m", {"n/m": 1.0}),
    QuantityKind("rotational stiffness", "N·m/rad", {"n.m/rad": 1.0}),
    QuantityKind("rotational damping", "N·m·s/rad", {"n.m.s/rad": 1.0}),
    QuantityKind("inertia", "kg·m^2", {"kg.m^2": 1.0}),
    QuantityKind("current", "A", {"a": 1.0, "ma": 1e-3}),
    QuantityKind("torque constant", "N·m/A", {"n.m/a": 1.0}),
    QuantityKind("viscous friction coefficient", "N·m·(s/rad)^(1-delta_v)", {}),
    QuantityKind("inverse angular speed", "s/rad", {}),
    QuantityKind("direction", "a unit-free vector", {}),
    QuantityKind("position-loop gain", "1/s", {}),
    QuantityKind("integral gain", "1/s^2", {}),
    QuantityKind("velocity-loop gain", "A·s/rad", {}),
    QuantityKind("acceleration feed-forward gain", "A·s^2/rad", {}),
    QuantityKind("volume", "m^3", {"m^3": 1.0, "l": 1e-3}),
    QuantityKind("temperature", "K", {"k": 1.0}),
    QuantityKind("specific gas constant", "J/(kg·K)", {}),
)}
#: How each unit is written in messages.
_UNIT_SPELLING = {"hz": "Hz", "khz": "kHz", "n": "N", "n.m": "N.m", "nm": "Nm", "n/m": "N/m", "n.m/rad": "N.m/rad",
                  "n.m.s/rad": "N.m.s/rad", "a": "A", "ma": "mA", "n.m/a": "N.m/A"}
_UNIT_SPELLING = {u: _UNIT_SPELLING.get(u, u) for k in KINDS.values() for u in k.units}
#: unit (lower case) -> the kind it measures; each unit belongs to exactly one kind.
_UNIT_KIND = {u: k for k in KINDS.values() for u in k.units}
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z/^.0-9·]*)\s*$")


def to_si(value: Any, kind: QuantityKind) -> Any:
    """A config value of ``kind`` in SI: ``"137.5 deg"`` -> 2.3998 (angle), ``"100 mm/s"`` -> 0.1 (speed).

    A bare number (or a numeric string without unit) is taken as SI. A unit of another kind
    (``"100 deg"`` for a speed) is refused, naming the unit given, its kind and the units expected.
    Non-strings other than booleans pass through for pydantic to check.
    """
    if isinstance(value, bool):
        raise ValueError("expected a number, got a boolean")
    if not isinstance(value, str):
        return value
    match = _QUANTITY.match(value)
    if not match:
        raise ValueError(f"expected a number with an optional unit (e.g. '90 deg'), got {value!r}; this field is {kind.describe()}")
    number, unit = match.groups()
    key = unit.lower().replace("·", ".")
    if not key:
        return float(number)
    if key in kind.units:
        return float(number) * kind.units[key]
    other = _UNIT_KIND.get(key)
    if other is None:
        raise ValueError(f"unknown unit {unit!r} in {value!r}; this field is {kind.describe()}")
    raise ValueError(f"unit {unit!r} in {value!r} is {other.describe().split(' (')[0]}, but this field is {kind.describe()}")


def quantity(kind: str):
    """The pydantic type of a field holding a quantity of ``kind`` (a key of :data:`KINDS`)."""
    declared = KINDS[kind]
    return Annotated[float, BeforeValidator(functools.partial(to_si, kind=declared)), declared]


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("expected a finite number")
    return value


Length = quantity("length")
Angle = quantity("angle")
Mass = quantity("mass")
Speed = quantity("speed")
Acceleration = quantity("acceleration")
AngularSpeed = quantity("angular speed")
AngularAcceleration = quantity("angular acceleration")
Time = quantity("time")
Frequency = quantity("frequency")
Force = quantity("force")
Torque = quantity("torque")
LinearStiffness = quantity("linear stiffness")
RotationalStiffness = quantity("rotational stiffness")
RotationalDamping = quantity("rotational damping")
InertiaValue = quantity("inertia")
Current = quantity("current")
TorqueConstant = quantity("torque constant")
ViscousCoefficient = quantity("viscous friction coefficient")
InverseAngularSpeed = quantity("inverse angular speed")
PositionGain = quantity("position-loop gain")
IntegralGain = quantity("integral gain")
VelocityGain = quantity("velocity-loop gain")
AccelerationGain = quantity("acceleration feed-forward gain")
Volume = quantity("volume")
Temperature = quantity("temperature")
SpecificGasConstant = quantity("specific gas constant")


def vec3(kind: str):
    """Three quantities of ``kind`` (a position [m], roll-pitch-yaw angles [rad], a direction)."""
    return Annotated[list[quantity(kind)], Field(min_length=3, max_length=3)]


Position = vec3("length")
Angles = vec3("angle")
Direction = vec3("direction")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    @field_validator("*", mode="after")
    @classmethod
    def _no_nan(cls, value: Any) -> Any:
        if isinstance(value, float):
            return _finite(value)
        if isinstance(value, list):
            for item in value:
                if isinstance(item, float):
                    _finite(item)
        return value


def _six(name: str):
    return Field(min_length=6, max_length=6, description=name)


# --------------------------------------------------------------------------------------------
# Robot config
# --------------------------------------------------------------------------------------------


class Transform(_Strict):
    """A rigid transform: translation [m] and roll-pitch-yaw angles [rad] (R = Rz(y) Ry(p) Rx(r))."""

    xyz: Position = [0.0, 0.0, 0.0]
    rpy: Angles = [0.0, 0.0, 0.0]


class Kinematics(_Strict):
    """Denavit-Hartenberg table (modified: Khalil-Kleinfinger/Craig, or standard) or a URDF file.

    Modified rows: T_{j-1,j} = Rx(alpha_{j-1}) Tx(a_{j-1}) Rz(q_j + theta_offset_j) Tz(d_j).
    Standard rows: T_{j-1,j} = Rz(q_j + theta_offset_j) Tz(d_j) Tx(a_j) Rx(alpha_j).
    ``convention: urdf`` with ``urdf: FILE`` (relative to the YAML file): the arm (six revolute
    joints, link frames and inertial elements) comes from the URDF; ``base`` places the URDF's
    root link in the world. The link priors are then the URDF's ``<inertial>`` elements, in the
    URDF link frames (the YAML has no ``links`` section), see :mod:`rx90.model.arm.urdf`.
    """

    convention: Literal["modified", "standard", "urdf"]
    alpha: list[Angle] | None = None
    a: list[Length] | None = None
    d: list[Length] | None = None
    theta_offset: list[Angle] = [0.0] * 6
    urdf: str | None = None
    base: Transform = Transform()

    @model_validator(mode="after")
    def _complete(self) -> "Kinematics":
        if self.convention == "urdf":
            if not self.urdf:
                raise ValueError("convention 'urdf' needs the field 'urdf' (path to the URDF file)")
        else:
            for name in ("alpha", "a", "d", "theta_offset"):
                values = getattr(self, name)
                if values is None or len(values) != 6:
                    raise ValueError(f"field '{name}' needs 6 values (one per joint) for a DH table")
        return self


class Inertia(_Strict):
    """Rotational inertia about the centre of mass, axes of the link frame [kg·m²].

    Products are inertia-matrix elements (J_xy = -∫xy dm), the convention of thesis (4.17).
    Priors need only be positive semi-definite: published sets such as the PUMA 560's give just
    the inertia about the joint axis for link 1, which violates the triangle inequality; physical
    realisability is checked on identified values (``rx90 identify``).
    """

    xx: InertiaValue
    yy: InertiaValue
    zz: InertiaValue
    xy: InertiaValue = 0.0
    xz: InertiaValue = 0.0
    yz: InertiaValue = 0.0

    def matrix(self) -> np.ndarray:
        """The symmetric 3x3 inertia matrix [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]] [kg·m²]."""
        import numpy as np

        return np.array([[self.xx, self.xy, self.xz], [self.xy, self.yy, self.yz], [self.xz, self.yz, self.zz]], float)

    @model_validator(mode="after")
    def _physical(self) -> "Inertia":
        import numpy as np

        matrix = np.array([[self.xx, self.xy, self.xz], [self.xy, self.yy, self.yz], [self.xz, self.yz, self.zz]])
        eig = np.linalg.eigvalsh(matrix)
        if eig.min() < -1e-12:
            raise ValueError("inertia about the centre of mass must be positive semi-definite")
        return self


class Body(_Strict):
    """Mass [kg], centre of mass [m] and inertia about the centre of mass, in the link frame."""

    mass: Mass = Field(ge=0.0)
    com: Position = [0.0, 0.0, 0.0]
    inertia: Inertia


class Payload(Body):
    """A rigid payload (laser head) fixed to the flange; com and inertia in the flange frame."""


class Tool(_Strict):
    """Flange -> tool centre point (the laser focal point; z along the beam) and the payload."""

    T_flange_tool: Transform = Transform()
    payload: Payload | None = None


class Drive(_Strict):
    """Drives (thesis 2.1-2.6): phi = T q with T = diag(n) plus the 5-6 coupling n56 (2.3)."""

    gear_ratio: list[float] = _six("n_j")
    n56: float = 0.0
    motor_inertia: list[InertiaValue] = _six("J_m [kg·m²], motor side")
    motor_constant: list[TorqueConstant] = _six("k_m [N·m/A], motor side")
    max_current: list[Current] = _six("i_max [A]")
    max_joint_torque: list[Torque] = _six("T_max [N·m], joint side")
    #: How identification balances the six joints' rows (thesis 4.67): "max_joint_torque" (4.68, by
    #: T_max, where the drive limits give each axis's torque range) or "measured" (by the rms of each
    #: joint's measured torque, where T_max is one estimate shared by axes whose torques differ).
    identification_row_scaling: Literal["max_joint_torque", "measured"] = "max_joint_torque"

    @field_validator("gear_ratio")
    @classmethod
    def _nonzero(cls, values: list[float]) -> list[float]:
        if any(v == 0 for v in values):
            raise ValueError("gear ratios must be non-zero")
        return values

    @field_validator("motor_inertia", "motor_constant", "max_current", "max_joint_torque")
    @classmethod
    def _positive(cls, values: list[float]) -> list[float]:
        if any(v < 0 for v in values):
            raise ValueError("must be non-negative")
        return values


_SLIDER_TRUSS_FIELDS = ("point_link1", "point_link2", "reference_length", "sigma0", "stiffness")
_SLIDER_TRUSS_REQUIRED = ("point_link1", "point_link2", "sigma0", "stiffness")
_GAS_SPRING_FIELDS = ("anchor_distance_link1", "anchor_distance_link2", "q2_shortest", "piston_diameter", "rod_diameter",
                      "gas_mass", "gas_volume", "temperature", "specific_gas_constant", "compressibility",
                      "polytropic_exponent", "scale")
_GAS_SPRING_REQUIRED = ("anchor_distance_link1", "anchor_distance_link2", "q2_shortest", "piston_diameter",
                        "gas_mass", "gas_volume", "temperature")


class Spring(_Strict):
    """Gravity-compensation spring on joint 2: a truss from link 1 to link 2 with a constitutive law.

    ``kind: slider_truss`` (default, the RX90B's): points on links 1 and 2 (link frames),
    elongation e_c = |B - A| - reference_length (thesis 4.4b); internal force
    sigma = sigma0 + k_c e_c [N], tension positive (4.14); joint torque (de_c/dq2) sigma (4.12).

    ``kind: gas`` (a hydropneumatic counterbalance, the KUKA KR 300's): anchors at distances
    ``anchor_distance_link1`` D and ``anchor_distance_link2`` k [m] from axis 2, in the plane of
    joint 2, the truss shortest at ``q2_shortest`` (model angle); a piston annulus
    pi (d_piston² - d_rod²) / 4 compresses ``gas_mass`` [kg] of gas from ``gas_volume`` [m³] at the
    shortest length, real-gas state p0 = Z m R_s T / V0 (``compressibility`` Z,
    ``specific_gas_constant`` R_s, ``temperature`` T), polytropic p V^n = const
    (``polytropic_exponent`` n, 1: isothermal). The model's torque is ``scale`` x tau_gas(q2), the
    scale identified with the other parameters (:mod:`rx90.model.arm.gas_spring`).
    """

    kind: Literal["slider_truss", "gas"] = "slider_truss"
    # slider truss (thesis 4.14)
    point_link1: Position | None = None
    point_link2: Position | None = None
    reference_length: Length | None = None  # default: |B - A| at q = 0
    sigma0: Force | None = None
    stiffness: LinearStiffness | None = Field(default=None, ge=0.0)
    # gas spring
    anchor_distance_link1: Length | None = Field(default=None, gt=0.0)
    anchor_distance_link2: Length | None = Field(default=None, gt=0.0)
    q2_shortest: Angle | None = None
    piston_diameter: Length | None = Field(default=None, gt=0.0)
    rod_diameter: Length = Field(default=0.0, ge=0.0)
    gas_mass: Mass | None = Field(default=None, gt=0.0)
    gas_volume: Volume | None = Field(default=None, gt=0.0)
    temperature: Temperature | None = Field(default=None, gt=0.0)
    specific_gas_constant: SpecificGasConstant = Field(default=296.8, gt=0.0)  # nitrogen, J/(kg K)
    compressibility: float = Field(default=1.0, gt=0.0)
    polytropic_exponent: float = Field(default=1.0, ge=1.0, le=1.7)
    scale: float = Field(default=1.0, ge=0.0)

    @model_validator(mode="after")
    def _fields_of_kind(self) -> "Spring":
        if self.kind == "slider_truss":
            own, other = _SLIDER_TRUSS_REQUIRED, _GAS_SPRING_FIELDS
        else:
            own, other = _GAS_SPRING_REQUIRED, _SLIDER_TRUSS_FIELDS
        missing = [name for name in own if getattr(self, name) is None]
        if missing:
            raise ValueError(f"a {self.kind} spring needs {', '.join(missing)}")
        foreign = sorted(name for name in other if name in self.model_fields_set)
        if foreign:
            raise ValueError(f"{', '.join(foreign)} belong to the other spring kind, not to kind {self.kind}")
        if self.kind == "gas":
            if self.rod_diameter >= self.piston_diameter:
                raise ValueError(f"rod_diameter {self.rod_diameter:g} m must be below piston_diameter {self.piston_diameter:g} m")
            D, k = self.anchor_distance_link1, self.anchor_distance_link2
            if abs(D - k) < 1e-6:
                raise ValueError("anchor_distance_link1 and anchor_distance_link2 must differ (the anchors would meet)")
            stroke = 2.0 * min(D, k)  # longest minus shortest truss length
            if self.piston_area * stroke >= self.gas_volume:
                raise ValueError(f"gas_volume {self.gas_volume:g} m^3 must exceed the volume the piston sweeps over the "
                                 f"full stroke, {self.piston_area * stroke:.4g} m^3 (area x 2 min(D, k))")
        return self

    @property
    def piston_area(self) -> float:
        """Piston annulus pi (d_piston² - d_rod²) / 4 [m²] (gas spring)."""
        return math.pi * (self.piston_diameter**2 - self.rod_diameter**2) / 4.0

    @property
    def gas_pressure_shortest(self) -> float:
        """Gas pressure at the shortest truss, p0 = Z m R_s T / V0 [Pa] (gas spring)."""
        return self.compressibility * self.gas_mass * self.specific_gas_constant * self.temperature / self.gas_volume


class GearModel(_Strict):
    """Tribological gear model, thesis (3.48): magnitudes in N·m (joint side)."""

    kind: Literal["gear"]
    T_aBL: Torque = Field(ge=0.0)
    qd_s: AngularSpeed = Field(gt=0.0)
    delta_a: float = Field(gt=0.0)
    c_v: ViscousCoefficient = Field(ge=0.0)
    delta_v: float = Field(lt=1.0)


class BearingModel(_Strict):
    """Tribological prestressed-bearing model, thesis (3.46)/(3.50b)."""

    kind: Literal["bearing"]
    T_aBL: Torque = Field(ge=0.0)
    qd_s: AngularSpeed = Field(gt=0.0)
    delta_a: float = Field(gt=0.0)
    T_vl: Torque = Field(ge=0.0)
    qd_l: AngularSpeed = Field(gt=0.0)


class ClassicModel(_Strict):
    """Classic Coulomb + viscous (+ Stribeck) model, thesis (3.1)-(3.5); optional asymmetry.

    ``coulomb`` is the level for positive velocity, ``coulomb_neg`` the magnitude for negative
    velocity (default: the same). ``offset``: the drive's constant torque, signed, the prior of the
    identified ``tau_off`` (default 0; ``null``: no offset term; issue #15).
    """

    kind: Literal["classic"]
    coulomb: Torque = Field(ge=0.0)
    coulomb_neg: Torque | None = Field(default=None, ge=0.0)
    viscous: RotationalDamping = Field(ge=0.0)
    stribeck: Torque = Field(default=0.0, ge=0.0)
    qd_s: AngularSpeed = Field(default=0.1, gt=0.0)
    delta: float = Field(default=2.0, gt=0.0)
    offset: Torque | None = 0.0


FrictionModel = Annotated[Union[GearModel, BearingModel, ClassicModel], Field(discriminator="kind")]


#: Bristle stiffness c0 [N·m/rad] of every friction model when the config gives none (thesis 3.8.3: 1e4-1e5).
DEFAULT_PRESLIDING_STIFFNESS = 5e4


#: The pre-sliding laws by name, the one list that the config, the regressor, the closed loop and
#: fit-tracking read: switching (thesis 3.68), arctan (3.69) and LuGre (3.70) are parameter-linear
#: around their sliding curve, so the regressor (and a config's ``friction.presliding.model``) has them;
#: Masing's hysteresis with memory on LuGre's outer curve is a closed-loop law (fit-tracking's choice).
REGRESSOR_PRESLIDING = ("lugre", "arctan", "switching")
CLOSED_LOOP_LAWS = REGRESSOR_PRESLIDING + ("masing",)


class PreSliding(_Strict):
    """Pre-sliding model for simulation: LuGre (3.70) with c1 from a damping ratio (3.79), or arctan (3.69).

    ``stiffness``: c0 [N·m/rad], one per friction model in the order of ``friction.models``
    (1..6, or 1..4, a, b, c); default :data:`DEFAULT_PRESLIDING_STIFFNESS` for each model.
    ``model`` is what the identification's regressor and, unless ``rx90 fit-tracking`` chose
    another law on tracking logs (params/1 ``presliding_law``, e.g. Masing hysteresis on LuGre's
    outer curve), the closed loop take.
    """

    model: Literal[REGRESSOR_PRESLIDING] = "lugre"
    stiffness: list[RotationalStiffness] | None = Field(default=None, description="c0 [N·m/rad] per friction model")
    damping_ratio: float = Field(default=0.1, gt=0.0)
    arctan_scale: InverseAngularSpeed = Field(default=1e6, gt=0.0)


class Friction(_Strict):
    """Friction model per joint ("1".."6") or per wrist model ("1".."4", "a", "b", "c")."""

    models: dict[str, FrictionModel]
    presliding: PreSliding = PreSliding()

    @model_validator(mode="before")
    @classmethod
    def _default_presliding_stiffness(cls, data: Any) -> Any:
        """No ``presliding.stiffness``: one default c0 per friction model (6 or 7, from ``models``)."""
        if isinstance(data, dict) and isinstance(data.get("models"), dict):
            presliding = data.get("presliding")
            if presliding is None:
                presliding = {}
            if isinstance(presliding, dict) and presliding.get("stiffness") is None:
                data = {**data, "presliding": {**presliding, "stiffness": [DEFAULT_PRESLIDING_STIFFNESS] * len(data["models"])}}
        return data

    @model_validator(mode="after")
    def _keys(self) -> "Friction":
        keys = set(self.models)
        per_joint = {"1", "2", "3", "4", "5", "6"}
        coupled = {"1", "2", "3", "4", "a", "b", "c"}
        if keys != per_joint and keys != coupled:
            raise ValueError(
                f"friction models must be keyed 1..6 (per joint) or 1..4,a,b,c (coupled wrist, thesis 3.50); got {sorted(keys)}"
            )
        stiffness = self.presliding.stiffness
        if stiffness is None:  # built in code from a PreSliding without stiffness
            object.__setattr__(self.presliding, "stiffness", [DEFAULT_PRESLIDING_STIFFNESS] * len(keys))
        else:
            if len(stiffness) != len(keys):
                raise ValueError(
                    f"presliding.stiffness needs {len(keys)} values (one c0 per friction model "
                    f"{', '.join(self.model_keys)}), got {len(stiffness)}"
                )
            if any(c0 <= 0 for c0 in stiffness):
                raise ValueError("presliding.stiffness: every c0 must be positive [N·m/rad]")
        return self

    @property
    def model_keys(self) -> list[str]:
        """The friction model keys in their canonical order: 1..6, or 1..4, a, b, c."""
        order = ["1", "2", "3", "4", "5", "6", "a", "b", "c"]
        return [k for k in order if k in self.models]


    @property
    def coupled_wrist(self) -> bool:
        return "a" in self.models


class Flexibility(_Strict):
    """Elastic joints for simulation (two-mass: rotor - spring - link; thesis 5.4.1, 6).

    The thesis's model is rigid; it names the arm's lowest natural frequency, about 10 Hz (5.4.1),
    and joint flexibility as the cause of its high-speed deviations (C.1, fig 6.1). ``joints``
    (1-based, uncoupled drives only: 1..4) are elastic; their stiffnesses follow
    :meth:`rx90.model.arm.robot.Robot.joint_elasticity`: k_j proportional to the link-side inertia
    M_jj at the candle pose, scaled so that the lowest locked-rotor natural frequency is
    ``frequency``; ``damping_ratio`` per joint.
    """

    joints: list[int] = Field(min_length=1, max_length=4)
    frequency: Frequency = Field(gt=0.5, le=200.0, description="lowest locked-rotor natural frequency [Hz]")
    damping_ratio: float = Field(default=0.02, gt=0.0, lt=1.0)

    @field_validator("joints")
    @classmethod
    def _uncoupled(cls, joints: list[int]) -> list[int]:
        if any(j not in (1, 2, 3, 4) for j in joints) or len(set(joints)) != len(joints):
            raise ValueError(f"elastic joints must be distinct uncoupled joints among 1..4, got {joints}")
        return sorted(joints)


class PriorUncertainty(_Strict):
    """How far this robot may be from its link and rotor priors: one standard deviation each.

    Read by the consistent estimator as a Gaussian prior on every link and rotor parameter
    (:mod:`rx90.model.identification.consistent`, a maximum a posteriori estimate); without this
    section only the directions the data cannot see are pulled toward the priors (thesis
    4.56-4.60). Relative to the prior's value unless a unit is given. Links 1..``main_links`` are
    the arm's large cast links, the rest the wrist, flange and tool. For parameters the regressor
    writes about the link frame (first moments m c, inertias about the origin):

    * mass m: ``main_link_mass`` / ``wrist_link_mass`` of the prior's;
    * first moment m c, per axis: hypot(``com_relative`` |m c|, m ``com`` [m]);
    * inertias about the origin: ``main_link_inertia`` / ``wrist_link_inertia`` of the prior's moment,
      its products the same share of the link's mean moment;
    * rotor inertia Jm: ``motor_inertia`` of the data sheet's;
    * the tool's payload (in link 6's mass): ``payload_mass`` of the config's ``tool.payload.mass``
      where it was weighed (default: as the wrist links'), the flange beside it as a wrist link.
    """

    main_links: int = Field(default=3, ge=0, le=6)
    main_link_mass: float = Field(default=0.05, gt=0.0)
    wrist_link_mass: float = Field(default=0.10, gt=0.0)
    com: Length = Field(default=0.010, gt=0.0)
    com_relative: float = Field(default=0.10, gt=0.0)
    main_link_inertia: float = Field(default=0.25, gt=0.0)
    wrist_link_inertia: float = Field(default=0.7, gt=0.0)
    motor_inertia: float = Field(default=0.3, gt=0.0)
    payload_mass: float | None = Field(default=None, gt=0.0)


class Limits(_Strict):
    """Joint limits: position [rad], velocity [rad/s], acceleration [rad/s²]."""

    q_min: list[Angle] = _six("q_min")
    q_max: list[Angle] = _six("q_max")
    qd_max: list[AngularSpeed] = _six("qd_max")
    qdd_max: list[AngularAcceleration] = _six("qdd_max")

    @model_validator(mode="after")
    def _ordered(self) -> "Limits":
        for j, (lo, hi) in enumerate(zip(self.q_min, self.q_max), start=1):
            if not lo < hi:
                raise ValueError(f"joint {j}: q_min must be below q_max")
        if any(v <= 0 for v in self.qd_max + self.qdd_max):
            raise ValueError("velocity and acceleration limits must be positive")
        return self


#: The rates motion controllers run their loops at [Hz] (interpolation 10 Hz-4 kHz; the RX90's cabinet:
#: 250 Hz set-points, a 2 kHz position loop, a 4 kHz velocity loop, thesis 2.3)
CONTROLLER_RATES_HZ = {"setpoint_rate_hz": (10.0, 4000.0), "position_rate_hz": (100.0, 40000.0),
                       "velocity_rate_hz": (100.0, 40000.0)}


class Controller(_Strict):
    """Cascaded motion controller (thesis 2.3, figs 2.4/2.5), per joint on the motor side.

    Position loop: PI, gains kp [1/s] and ki [1/s²] (velocity command per position error);
    velocity loop: proportional gain kv [A·s/rad] with first-order input/feedback/output filters
    [s]; feed-forwards: velocity k_vf [A·s/rad], acceleration k_af [A·s²/rad] routed to the
    current through G_ff (``afc``) or to the velocity loop input (``afv``); ``computation_delay``
    and ``setpoint_velocity``: the cabinet's timing and interpolation, which ``rx90 fit-tracking``
    chooses from a log.
    """

    setpoint_rate_hz: Frequency = 250.0
    position_rate_hz: Frequency = 2000.0
    velocity_rate_hz: Frequency = 4000.0

    @model_validator(mode="after")
    def _rates(self) -> "Controller":
        for name in ("setpoint_rate_hz", "position_rate_hz", "velocity_rate_hz"):
            lo, hi = CONTROLLER_RATES_HZ[name]
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"{name} {value:g} Hz is outside what motion controllers run ({lo:g} Hz to {hi / 1e3:g} kHz; "
                                 "the RX90's: 250 Hz set-points, 2 kHz position, 4 kHz velocity loop)")
        if not self.setpoint_rate_hz <= self.position_rate_hz <= self.velocity_rate_hz:
            raise ValueError(f"the loops must run at least as fast as the loop around them: set-points "
                             f"{self.setpoint_rate_hz:g} Hz <= position loop {self.position_rate_hz:g} Hz <= velocity loop "
                             f"{self.velocity_rate_hz:g} Hz")
        return self
    kp: list[PositionGain] = _six("kp [1/s]")
    ki: list[IntegralGain] = _six("ki [1/s^2]")
    kv: list[VelocityGain] = _six("kv [A·s/rad]")
    tau_in: list[Time] = _six("input filter time constant [s]")
    tau_fb: list[Time] = _six("feedback filter time constant [s]")
    tau_out: list[Time] = _six("output filter time constant [s]")
    tau_ff: list[Time] = _six("feed-forward filter time constant [s]")
    k_vf: list[VelocityGain] = _six("velocity feed-forward [A·s/rad]")
    k_af: list[AccelerationGain] = _six("acceleration feed-forward [A·s^2/rad]")
    acceleration_feedforward: Literal["afc", "afv", "off"] = "afc"
    following_error_limit: list[Angle] = _six("following-error limit [rad], joint side")
    #: velocity-loop ticks between computing a current command and applying it: 0 (the thesis's
    #: block diagram) or 1 (a digital drive that applies in the next tick what it computed in this one)
    computation_delay: int = Field(default=0, ge=0, le=1)
    #: the micro-interpolator's tangents: the set-point velocities sent with the positions (thesis
    #: 2.3, "sent"), or its own from the positions, centred differences (Catmull-Rom, "positions")
    setpoint_velocity: Literal["sent", "positions"] = "sent"
    #: model-based torque feed-forward (a KUKA-like cabinet): "model" adds to the current command
    #: k_tff x the inverse dynamics of the (delayed, interpolated) reference through the model,
    #: gravity + spring + inertia + Coriolis + sliding friction, thesis (4.12), over T^T K^(m) (2.6)
    torque_feedforward: Literal["off", "model"] = "off"
    #: per-joint gain of the torque feed-forward [-]
    k_tff: list[float] = Field(default=[1.0] * 6, min_length=6, max_length=6, description="torque feed-forward gain [-]")
    #: set-point periods between a logged set-point and the loop's use of it (the cabinet's
    #: reference timing; 0: at once)
    setpoint_delay: int = Field(default=0, ge=0, le=25)


class Sensors(_Strict):
    """Sensor resolution: resolver counts per motor revolution, current LSB [A] and noise [A]."""

    resolver_counts_per_rev: int = Field(default=65536, gt=0)
    current_lsb: list[Current] = [0.001] * 6
    current_noise_std: list[Current] = [0.002] * 6


class Virtual(_Strict):
    """Which robot ``rx90 measure`` draws when this config stands for the virtual robot: ``robot_seed``
    picks one physical arm around the data sheet (:func:`rx90.virtual.robot.draw_robot`; unset: the
    demo's robot). ``rx90 measure --robot-seed N`` overrides it. Read by the measure stage only."""

    robot_seed: int | None = Field(default=None, ge=0, description="seed of the drawn virtual robot")


class RobotConfig(_Strict):
    """A robot: kinematics, tool, link priors, drives, spring, friction, limits, controller, sensors."""

    kind: Literal["robot"] = "robot"
    name: str
    description: str = ""
    kinematics: Kinematics
    tool: Tool = Tool()
    links: list[Body] | None = Field(default=None, min_length=6, max_length=6,
                                     description="link inertia priors, link frames (from the URDF with convention urdf)")
    drive: Drive
    spring: Spring | None = None
    friction: Friction
    limits: Limits
    controller: Controller
    sensors: Sensors = Sensors()
    flexibility: Flexibility | None = None
    prior_uncertainty: PriorUncertainty | None = None
    virtual: Virtual | None = None
    gravity: vec3("acceleration") = [0.0, 0.0, -9.81]

    source: str | None = Field(default=None, exclude=True)  # path it was read from
    urdf_xml: str | None = Field(default=None, exclude=True)  # the URDF's text (convention urdf), read by the loader

    @model_validator(mode="after")
    def _links_source(self) -> "RobotConfig":
        if self.kinematics.convention == "urdf":
            if self.links is not None:
                raise ValueError("with kinematics convention 'urdf' the link priors are the URDF's <inertial> elements; "
                                 "remove the 'links' section")
        elif self.links is None:
            raise ValueError("'links' (six link inertia priors) is required with a DH table")
        return self

    @property
    def urdf_path(self) -> Path | None:
        """The URDF file (convention urdf), resolved against the folder of the YAML file."""
        if self.kinematics.convention != "urdf":
            return None
        urdf = Path(self.kinematics.urdf)
        if not urdf.is_absolute() and self.source:
            urdf = Path(self.source).parent / urdf
        return urdf


# --------------------------------------------------------------------------------------------
# Seam and experiment configs: minimal shared envelope here; their stages extend them.
# --------------------------------------------------------------------------------------------


class SeamProfile(_Strict):
    """Speed profile along the seam: rest, ramped-sine acceleration (thesis 5.4), constant speed.

    The ramp is given either by its duration ``acceleration_time`` [s] (the same at every speed;
    default 0.25 s, thesis 5.4 at 100 mm/s) or by the peak path acceleration ``max_acceleration``
    [m/s²], as a robot program specifies it: the ramped sine peaks at 2 V / T_a, so the ramp
    lasts T_a = 2 V / max_acceleration and grows with the speed V (0.8 m/s² gives the thesis's
    0.25 s at 100 mm/s). Not both.
    """

    kind: Literal["ramped_sine"] = "ramped_sine"
    acceleration_time: Time | None = Field(default=None, gt=0.0)
    max_acceleration: Acceleration | None = Field(default=None, gt=0.0)
    rest_before: Time = Field(default=1.0, ge=0.0)
    rest_after: Time = Field(default=1.0, ge=0.0)

    @model_validator(mode="after")
    def _one_ramp(self) -> "SeamProfile":
        if self.acceleration_time is not None and self.max_acceleration is not None:
            raise ValueError("give the ramp as acceleration_time or as max_acceleration, not both")
        return self

    def ramp_time(self, speed: float) -> float:
        """Duration [s] of the acceleration (and of the deceleration) phase at path speed ``speed`` [m/s]."""
        if self.max_acceleration is not None:
            return 2.0 * float(speed) / self.max_acceleration
        return 0.25 if self.acceleration_time is None else self.acceleration_time


class Tolerance(_Strict):
    """Allowed path error of the focal point in the seam frame (thesis 1.1): lateral y, vertical z [m]."""

    lateral: Length = Field(default=1e-4, gt=0.0)
    vertical: Length = Field(default=1e-4, gt=0.0)


class IKBranch(_Strict):
    """Which of the 8 inverse-kinematic solutions the seam is welded in."""

    shoulder: Literal["left", "right"] = "right"
    elbow: Literal["up", "down"] = "up"
    wrist: Literal["flip", "noflip"] = "noflip"


class SeamConfig(_Strict):
    """A weld seam (thesis 5.5): points in a workpiece frame, its placement, speed and orientation.

    ``type``: ``line`` (two points), ``corner`` (three points, one blend of ``radius``: a cubic
    close to a circular arc, thesis 5.5.2) or ``polyline`` (points with ``radii`` per interior
    corner). ``blend``: ``arc`` (the cubic within 0.03 % of the circular arc; its curvature jumps
    to 1/r where it meets the lines) or ``g2`` (curvature continuous, peak curvature 1/r, see
    :mod:`rx90.model.seam.geometry`). ``orientation``: ``follow`` (tool x along the seam tangent) or
    ``fixed`` (tool x kept along the first tangent). ``beam``: laser direction in the workpiece
    frame (default -z, onto the workpiece).
    """

    kind: Literal["seam"]
    name: str
    description: str = ""
    type: Literal["line", "corner", "polyline"]
    workpiece: Transform = Transform()
    points: list[Position] = Field(min_length=2)
    radius: Length | None = Field(default=None, ge=0.0)
    radii: list[Length] | None = None
    blend: Literal["arc", "g2"] = "arc"
    speed: Speed = Field(gt=0.0)
    profile: SeamProfile = SeamProfile()
    orientation: Literal["follow", "fixed"] = "follow"
    beam: Direction = [0.0, 0.0, -1.0]
    tool: Tool | None = None
    tolerance: Tolerance = Tolerance()
    ik: IKBranch = IKBranch()
    rate_hz: Frequency = Field(default=250.0, gt=0.0)

    @model_validator(mode="after")
    def _shape(self) -> "SeamConfig":
        n = len(self.points)
        if self.type == "line" and n != 2:
            raise ValueError(f"a line seam needs exactly 2 points, got {n}")
        if self.type == "corner":
            if n != 3:
                raise ValueError(f"a corner seam needs exactly 3 points, got {n}")
            if self.radius is None:
                raise ValueError("a corner seam needs 'radius'")
        if self.type == "polyline":
            if n < 3:
                raise ValueError(f"a polyline seam needs at least 3 points, got {n}")
            if self.radii is None or len(self.radii) != n - 2:
                raise ValueError(f"a polyline with {n} points needs 'radii' with {n - 2} values (one per interior corner)")
            if any(r < 0 for r in self.radii):
                raise ValueError("radii must be non-negative")
        import numpy as np

        pts = np.asarray(self.points, float)
        segments = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(segments < 1e-6):
            k = int(np.argmin(segments))
            raise ValueError(f"points {k} and {k + 1} coincide")
        if np.linalg.norm(self.beam) < 1e-9:
            raise ValueError("beam direction must be non-zero")
        return self

    source: str | None = Field(default=None, exclude=True)


class ExperimentConfig(BaseModel):
    """Experiment files are validated in full by their stage; here only the envelope."""

    model_config = ConfigDict(extra="allow", frozen=True)
    kind: Literal["experiment"]
    name: str


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------


def _location(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        elif item in {"gear", "bearing", "classic"} and parts and parts[-1].startswith("models"):
            continue  # discriminator tag: not a field the user wrote
        else:
            parts.append(("." if parts else "") + str(item))
    return "".join(parts).replace(".[", "[")


def _validation_error(exc: ValidationError, source: str) -> ConfigError:
    err = exc.errors()[0]
    field = _location(tuple(p for p in err["loc"] if p not in ("gear", "bearing", "classic"))) or "(top level)"
    message = err["msg"]
    if message.startswith("Value error, "):
        message = message[len("Value error, "):]
    if err["type"] == "missing":
        message = "required field is missing"
    elif err["type"] == "extra_forbidden":
        message = "unknown field (typo?)"
    elif err["type"] == "union_tag_invalid" or err["type"] == "union_tag_not_found":
        message = "unknown friction model kind; expected one of gear, bearing, classic"
    others = exc.errors()[1:]
    if others:
        listed = "; ".join(f"{_location(tuple(p for p in e['loc'] if p not in ('gear', 'bearing', 'classic'))) or '(top level)'}: "
                           f"{_short_message(e)}" for e in others[:MORE_ERRORS_LISTED])
        more = len(others) - MORE_ERRORS_LISTED
        message += f" (and {len(others)} more: {listed}" + (f"; {more} further" if more > 0 else "") + ")"
    return ConfigError(message, file=source, field=field)


#: How many further validation errors a config error lists after the first (all on its one line).
MORE_ERRORS_LISTED = 5


def _short_message(err: dict) -> str:
    if err["type"] == "missing":
        return "required field is missing"
    if err["type"] == "extra_forbidden":
        return "unknown field (typo?)"
    message = err["msg"]
    return message[len("Value error, "):] if message.startswith("Value error, ") else message


def read_yaml(path: str | Path) -> dict:
    """Read a YAML mapping, with a ConfigError for a missing, unreadable or non-mapping file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("file not found", file=path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"not valid YAML{where}", file=path) from None
    except UnicodeDecodeError:
        raise ConfigError("not a UTF-8 text file", file=path) from None
    if not isinstance(data, dict):
        raise ConfigError("expected a YAML mapping at the top level", file=path)
    return data


def parse_robot_config(data: dict, source: str = "<robot config>") -> RobotConfig:
    """Validate a robot-config mapping; raise ConfigError naming the field on failure."""
    try:
        cfg = RobotConfig.model_validate(data)
    except ValidationError as exc:
        raise _validation_error(exc, source) from None
    except (TypeError, ValueError) as exc:  # defensive: validators raising outside pydantic
        raise ConfigError(str(exc), file=source) from None
    cfg = cfg.model_copy(update={"source": source})
    urdf = cfg.urdf_path
    if urdf is not None:
        if not urdf.is_file():
            raise ConfigError(f"URDF file {urdf} not found (a relative path is taken from the YAML file's folder)",
                              file=source, field="kinematics.urdf")
        try:
            text = urdf.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read the URDF file {urdf} ({exc})", file=source, field="kinematics.urdf") from None
        cfg = cfg.model_copy(update={"urdf_xml": text})
    return cfg


def load_robot_config(path: str | Path) -> RobotConfig:
    """Load and validate a robot config file."""
    data = read_yaml(path)
    kind = data.get("kind", "robot")
    if kind != "robot":
        raise ConfigError(f"expected a robot config (kind: robot), got kind: {kind}", file=path, field="kind")
    return parse_robot_config(data, str(path))


def load_config(path: str | Path) -> RobotConfig | SeamConfig | ExperimentConfig:
    """Load any config; the top-level ``kind`` key (robot, seam, experiment) selects the schema."""
    data = read_yaml(path)
    kind = data.get("kind", "robot")
    if kind == "robot":
        return load_robot_config(path)
    models = {"seam": SeamConfig, "experiment": ExperimentConfig}
    if kind == "seam":
        return load_seam_config(path)
    if kind not in models:
        raise ConfigError(f"unknown config kind {kind!r}; expected robot, seam or experiment", file=path, field="kind")
    try:
        return models[kind].model_validate(data)
    except ValidationError as exc:
        raise _validation_error(exc, str(path)) from None


def load_seam_config(path: str | Path) -> SeamConfig:
    """Load and validate a seam file."""
    data = read_yaml(path)
    if data.get("kind") != "seam":
        raise ConfigError(f"expected a seam file (kind: seam), got kind: {data.get('kind')}", file=path, field="kind")
    try:
        cfg = SeamConfig.model_validate(data)
    except ValidationError as exc:
        raise _validation_error(exc, str(path)) from None
    return cfg.model_copy(update={"source": str(path)})


def parameter_count(cfg: RobotConfig) -> int:
    """Length of the parameter vector (thesis 4.30): 10 per link, motors, spring, friction magnitudes."""
    n_friction = 0
    for model in cfg.friction.models.values():
        if isinstance(model, (GearModel, BearingModel)):
            n_friction += 2
        else:
            n_friction += (3 if model.coulomb_neg is not None else 2) + (1 if model.stribeck > 0 else 0)
    n_spring = 0 if cfg.spring is None else (1 if cfg.spring.kind == "gas" else 2)
    return 60 + 6 + n_spring + n_friction


def inertia_warnings(cfg: RobotConfig) -> list[str]:
    """Link priors whose inertia about the centre of mass breaks the triangle inequality (each principal
    moment at most the sum of the other two): no rigid body has such an inertia. Warned, not refused:
    published sets give just the inertia about the joint axis (the PUMA 560's link 1, thesis-era tables),
    or lump parts (its link 3: 0.086 > 0.066 + 0.0125 kg·m²)."""
    import numpy as np

    out = []
    for k, body in enumerate(cfg.links or [], start=1):
        i = body.inertia
        moments = np.linalg.eigvalsh(i.matrix())
        big = float(moments[-1])
        rest = float(moments[0] + moments[1])
        if big > rest * (1 + 1e-9) + 1e-12:
            out.append(f"links[{k - 1}].inertia (link {k}): principal moments {', '.join(f'{m:.4g}' for m in moments)} kg·m² "
                       f"break the triangle inequality ({big:.4g} > {rest:.4g}): no rigid body has this inertia about its "
                       "centre of mass (a published set giving only the joint-axis inertia may; a CAD estimate should not)")
    return out


def summarise_config(cfg: RobotConfig | SeamConfig | ExperimentConfig) -> dict:
    """A JSON-able summary for ``rx90 config check``."""
    if isinstance(cfg, RobotConfig):
        deg = 180.0 / math.pi
        return {
            "kind": "robot",
            "name": cfg.name,
            "joints": 6,
            "kinematics": cfg.kinematics.convention,
            "limits_deg": [[round(lo * deg, 3), round(hi * deg, 3)] for lo, hi in zip(cfg.limits.q_min, cfg.limits.q_max)],
            "qd_max_deg_s": [round(v * deg, 3) for v in cfg.limits.qd_max],
            "payload_kg": cfg.tool.payload.mass if cfg.tool.payload else 0.0,
            "friction": "coupled wrist (1-4, a, b, c)" if cfg.friction.coupled_wrist else "per joint",
            "spring": cfg.spring is not None,
            "spring_kind": cfg.spring.kind if cfg.spring is not None else None,
            "parameter_count": parameter_count(cfg),
        }
    if isinstance(cfg, SeamConfig):
        return {
            "kind": "seam",
            "name": cfg.name,
            "type": cfg.type,
            "points": len(cfg.points),
            "speed_mm_s": cfg.speed * 1e3,
            "orientation": cfg.orientation,
            "tolerance_mm": [cfg.tolerance.lateral * 1e3, cfg.tolerance.vertical * 1e3],
        }
    return {"kind": cfg.kind, "name": cfg.name}


def parse_quantity(value: str | float, kind: str) -> float:
    """One number of ``kind`` (a key of :data:`KINDS`) with an optional unit (``"-90 deg"``, ``"5 kHz"``,
    ``0.2``) in SI, as configs write them; a unit of another kind is refused.

    Raises ``ValueError`` naming what was expected (callers wrap it in their own error).
    """
    number = to_si(value.strip() if isinstance(value, str) else value, KINDS[kind])
    if isinstance(number, bool) or not isinstance(number, (int, float)):
        raise ValueError(f"expected a number with an optional unit (e.g. '90 deg'), got {value!r}")
    return _finite(float(number))
