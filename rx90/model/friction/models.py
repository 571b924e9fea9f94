"""Joint friction models of the Staubli RX90B (thesis chapter 3): sliding, pre-sliding, temperature.

Pure numpy plus numba (the sliding laws are :mod:`rx90.model.friction.laws`'s, shared with the
closed loop's kernels), no I/O. Units are SI on the joint side: velocities in rad/s, torques in N·m,
temperatures in kelvin inside (degrees Celsius only at the edges, via :func:`celsius_to_kelvin`).

The sliding models are written for q̇ > 0 and extended by odd symmetry, zero at q̇ = 0 (the
switching model, thesis 3.68). Every model is linear in its magnitudes: ``torque(qd) ==
linear_columns(qd) @ linear_values`` holds exactly (``torque`` is computed that way), which is what
the inverse-dynamics regressor uses. Names and columns come from one list of terms per model, so
they cannot drift apart.

Public API
----------
Sliding models (small frozen dataclasses; field names are the ``friction/1`` column names)::

    GearFriction(T_aBL, qd_s, delta_a, c_v, delta_v)              thesis (3.40), (3.48), (3.50a/c)
    BearingFriction(T_aBL, qd_s, delta_a, T_vl, qd_l)             thesis (3.46), (3.50b)
    ClassicFriction(coulomb, viscous, stribeck=0.0, qd_s=None, delta=2.0, coulomb_neg=None)
                                                                   thesis (3.1)-(3.5)
      .kind                       "gear" | "bearing" | "classic"
      .sliding(qd_abs)            friction torque for sliding at speed |qd| > 0 (positive direction)
      .torque(qd)                 odd-extended friction torque (3.68)
      .asperity_torque(qd)        g(q̇) >= 0, the part that pre-sliding saturates to (3.72a)
      .viscous_torque(qd)         f(q̇), signed, the viscous part (3.72b/c)
      .linear_names               names of the magnitudes the model is linear in
      .linear_columns(qd)         (..., n_linear) with torque == linear_columns @ linear_values
      .linear_values              (n_linear,) array
      .with_linear_values(v)      copy with new magnitudes
      .nonlinear                  dict of the fixed nonlinear parameters
      .as_dict()                  {"kind": ..., field: value, ...}
    model_from_dict(row)          build a model from such a dict (extra keys and NaNs ignored)

Per-robot composition::

    JointFriction(models)         models keyed "1".."n" (one model per joint) or
                                  "1".."4","a","b","c" (RX90B coupled wrist, thesis 3.49-3.52)
      .model_keys, .models, .n_joints, .coupled, .coupling_matrix
      .model_velocities(qd)       (..., n_joints) -> (..., n_models)
      .torque(qd)                 (..., n_joints) -> (..., n_joints)
      .linear_names, .linear_columns(qd) -> (..., n_joints, n_linear), .linear_values,
      .with_linear_values(v), .nonlinear
    table31_joint_friction(max_torque)   the thesis Table 3.1 set scaled by T_max
    THESIS_TABLE_3_1                     Table 3.1, normalised by T_max, as printed

Pre-sliding (simulation)::

    arctan_presliding(qd, friction, c=1e6)                         thesis (3.69)
    lugre_state_derivative(z, qd, *, friction, stiffness)          thesis (3.70a)
    lugre_torque(z, qd, *, friction, stiffness, damping)           thesis (3.70b)
    lugre_steady_state(qd, *, friction, stiffness)                 dz/dt = 0, gives (3.71)
    lugre_step(z, qd, h, *, friction, stiffness)                   exact for constant q̇ over h
    lugre_presliding_torque(displacement, asperity_torque, stiffness, initial_torque=0.0)  (3.78)
    lugre_damping_from_ratio(stiffness, inertia, zeta=0.1)         thesis (3.79)

Pre-sliding in the regressor (identification, validation, diagnosis)::

    presliding_factor(model_velocity, model_acceleration, rate, *, friction, mode, ...)
                                  φ = T_asperity/g along a sampled motion; linear_columns(qd, φ)

Temperature (thesis 3.66, 3.67)::

    celsius_to_kelvin(temperature_degC)
    viscosity_temperature_factor(temperature_K, reference_temperature_K, beta_K)
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Union

import numba
import numpy as np

from rx90.errors import Rx90Error
from rx90.model.friction import laws
from rx90.model.numerics.interpolation import hermite_weights

__all__ = [
    "GearFriction",
    "BearingFriction",
    "ClassicFriction",
    "SlidingModel",
    "model_from_dict",
    "JointFriction",
    "THESIS_TABLE_3_1",
    "table31_joint_friction",
    "arctan_presliding",
    "lugre_state_derivative",
    "lugre_torque",
    "lugre_steady_state",
    "lugre_step",
    "lugre_presliding_torque",
    "lugre_damping_from_ratio",
    "presliding_factor",
    "celsius_to_kelvin",
    "viscosity_temperature_factor",
]

#: 0 °C in kelvin.
ZERO_CELSIUS_K = 273.15


# --------------------------------------------------------------------------------------------
# helpers


def _velocity_array(qd) -> np.ndarray:
    return np.asarray(qd, dtype=float)


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise Rx90Error(f"must be a finite number, got {value!r}", field=name)


def _check_positive(name: str, value: float) -> None:
    _check_finite(name, value)
    if value <= 0.0:
        raise Rx90Error(f"must be > 0, got {value!r}", field=name)


def _stribeck_shape(qd_abs: np.ndarray, stribeck_velocity: float, power: float) -> np.ndarray:
    """exp(-(|q̇|/q̇_s)^δ), the asperity (Stribeck) decay of thesis (3.35), (3.40), (3.46).

    The law of :func:`rx90.model.friction.laws.stribeck_decay` (the closed loop's kernel).
    """
    return np.asarray(laws.stribeck_shape(qd_abs, float(stribeck_velocity), float(power)), dtype=float)


def _viscous_shape(kind: float, qd_abs: np.ndarray, shape: float) -> np.ndarray:
    """f(|q̇|) per unit magnitude for a viscous law of :mod:`rx90.model.friction.laws` (thesis 3.2, 3.72b/c).

    0 at q̇ = 0; the closed loop's kernel evaluates the same law (:func:`~rx90.model.friction.laws.viscous_law`).
    """
    return np.asarray(laws.viscous_shape(kind, float(shape), qd_abs), dtype=float)


def _power_shape(qd_abs: np.ndarray, exponent: float) -> np.ndarray:
    """|q̇|^exponent with the value 0 at q̇ = 0 (exponent > 0), thesis (3.40) viscous part."""
    return _viscous_shape(laws.VISCOUS_POWER, qd_abs, exponent)


@dataclasses.dataclass(frozen=True)
class _LinearTerm:
    """One magnitude a model is linear in: its name, the dataclass field holding it, its column."""

    name: str
    field: str
    column: Callable[[np.ndarray], np.ndarray]  # signed q̇ [rad/s] -> torque per unit magnitude
    asperity: bool = False  # part of g(q̇), the level pre-sliding saturates to (3.72a)


class _LinearInMagnitudes(abc.ABC):
    """Mixin: linear_names / linear_columns / linear_values / torque from one list of terms."""

    kind: str = ""

    @abc.abstractmethod
    def _terms(self) -> tuple[_LinearTerm, ...]:
        """The model's linear terms (name, field, column function), one list for all uses."""

    @property
    def linear_names(self) -> tuple[str, ...]:
        """Names of the magnitudes the model is linear in (order of ``linear_values``)."""
        return tuple(term.name for term in self._terms())

    @property
    def linear_values(self) -> np.ndarray:
        """The magnitudes [N·m or N·m·(s/rad)^(1-δv)], in the order of ``linear_names``."""
        return np.array([getattr(self, term.field) for term in self._terms()], dtype=float)

    def linear_columns(self, qd, presliding=None) -> np.ndarray:
        """Regressor columns, shape ``qd.shape + (n_linear,)``: torque == columns @ linear_values.

        ``qd`` is the signed velocity [rad/s]; the columns already carry the odd extension (3.68).
        ``presliding`` (shape of ``qd``, optional) is the pre-sliding factor φ = T_asperity / g(q̇)
        along a motion (:func:`presliding_factor`; LuGre: φ = (c0 z + c1 ż)/g, thesis 3.70b): the
        asperity columns become |φ|·column(sgn(φ)·|q̇|), which is φ·s(|q̇|) for the odd models and
        picks the direction of the bristle force for an asymmetric one. φ = sgn(q̇) gives the
        switching model back; the viscous columns f(q̇) are the same in both (3.70b).
        """
        velocity = _velocity_array(qd)
        if presliding is None:
            return np.stack([term.column(velocity) for term in self._terms()], axis=-1)
        factor = np.broadcast_to(np.asarray(presliding, dtype=float), velocity.shape)
        direction = np.where(factor < 0.0, -1.0, 1.0)
        # the bristles' direction at the magnitude of q̇ (a tiny one at rest: the level at q̇ -> 0)
        bristle_velocity = direction * np.maximum(np.abs(velocity), np.finfo(float).tiny)
        columns = []
        for term in self._terms():
            if term.asperity:
                columns.append(np.abs(factor) * term.column(bristle_velocity))
            else:
                columns.append(term.column(velocity))
        return np.stack(columns, axis=-1)

    def with_linear_values(self, values):
        """A copy with the magnitudes replaced by ``values`` (order of ``linear_names``)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        terms = self._terms()
        if values.shape[0] != len(terms):
            raise Rx90Error(
                f"expected {len(terms)} values {list(self.linear_names)}, got {values.shape[0]}",
                field="linear_values",
            )
        return dataclasses.replace(
            self, **{term.field: float(value) for term, value in zip(terms, values)}
        )

    def torque(self, qd, presliding=None) -> np.ndarray:
        """Friction torque [N·m] at signed velocity ``qd`` [rad/s], odd, 0 at q̇ = 0 (3.68).

        With ``presliding`` (see :meth:`linear_columns`) the asperity part is φ·g(q̇) (3.70b).
        """
        return self.linear_columns(qd, presliding) @ self.linear_values

    def sliding(self, qd_abs) -> np.ndarray:
        """Sliding friction torque [N·m] at speed |qd_abs| [rad/s], the curve written for q̇ > 0."""
        return self.torque(np.abs(_velocity_array(qd_abs)))

    def as_dict(self) -> dict:
        """``{"kind": ..., field: value, ...}`` (the ``friction/1`` columns of this model)."""
        out: dict = {"kind": self.kind}
        out.update(dataclasses.asdict(self))  # type: ignore[call-overload]
        return out


# --------------------------------------------------------------------------------------------
# sliding models


class _StribeckAsperity:
    """Mixin of the gear and bearing models: the asperity term T_aBL·exp(-(|q̇|/q̇_s)^δa) (3.35)."""

    T_aBL: float
    qd_s: float
    delta_a: float

    def _asperity_term(self) -> _LinearTerm:
        return _LinearTerm("T_aBL", "T_aBL",
                           lambda v: np.sign(v) * _stribeck_shape(np.abs(v), self.qd_s, self.delta_a), asperity=True)

    def asperity_torque(self, qd) -> np.ndarray:
        """g(q̇) = T_aBL·exp(-(|q̇|/q̇_s)^δa) [N·m], even in q̇ (thesis 3.72a)."""
        return self.T_aBL * _stribeck_shape(np.abs(_velocity_array(qd)), self.qd_s, self.delta_a)


@dataclasses.dataclass(frozen=True)
class GearFriction(_StribeckAsperity, _LinearInMagnitudes):
    """Gear / joint friction, thesis (3.40), (3.48) and wrist models a, c (3.50a, 3.50c).

    For q̇ > 0::

        T(q̇) = T_aBL·exp(-(q̇/q̇_s)^δa) + c_v·q̇^(1-δv)
                 asperities (3.35)       viscosity, Newtonian film h ∝ u^δ (3.30)

    extended by odd symmetry, T(-q̇) = -T(q̇), T(0) = 0 (3.68).

    Parameters
    ----------
    T_aBL:
        Asperity friction torque in boundary lubrication [N·m] (3.41a). Linear.
    qd_s:
        Stribeck velocity [rad/s] (3.41b). Nonlinear.
    delta_a:
        Stribeck (asperity) power δ^(a) [-]. Nonlinear.
    c_v:
        Viscous magnitude [N·m·(s/rad)^(1-δv)] (3.41c); temperature dependent (3.67). Linear.
    delta_v:
        Viscous film power δ^(v) [-], 0.3-0.55 for the RX90B (Table 3.1); must be < 1. Nonlinear.
    """

    T_aBL: float
    qd_s: float
    delta_a: float
    c_v: float
    delta_v: float

    kind = "gear"

    def __post_init__(self):
        _check_finite("T_aBL", self.T_aBL)
        _check_positive("qd_s", self.qd_s)
        _check_positive("delta_a", self.delta_a)
        _check_finite("c_v", self.c_v)
        _check_finite("delta_v", self.delta_v)
        if self.delta_v >= 1.0:
            raise Rx90Error(f"must be < 1 (viscous power 1-δv > 0), got {self.delta_v!r}",
                            field="delta_v")

    def _terms(self):
        return (
            self._asperity_term(),
            _LinearTerm("c_v", "c_v",
                        lambda v: np.sign(v) * _power_shape(np.abs(v), 1.0 - self.delta_v)),
        )

    def viscous_torque(self, qd) -> np.ndarray:
        """f(q̇) = sign(q̇)·c_v·|q̇|^(1-δv) [N·m], odd in q̇ (thesis 3.72b)."""
        velocity = _velocity_array(qd)
        return np.sign(velocity) * self.c_v * _power_shape(np.abs(velocity), 1.0 - self.delta_v)

    @property
    def nonlinear(self) -> dict:
        """The fixed nonlinear parameters: q̇_s [rad/s], δa, δv."""
        return {"qd_s": self.qd_s, "delta_a": self.delta_a, "delta_v": self.delta_v}


@dataclasses.dataclass(frozen=True)
class BearingFriction(_StribeckAsperity, _LinearInMagnitudes):
    """Prestressed roller-bearing friction, thesis (3.46) and wrist model b (3.50b).

    For q̇ > 0::

        T(q̇) = T_aBL·exp(-(q̇/q̇_s)^δa) + T_vl·(1 - exp(-q̇/q̇_l))
                 asperities (3.35)       non-Newtonian limiting shear stress (3.20)

    extended by odd symmetry, 0 at q̇ = 0 (3.68).

    Parameters
    ----------
    T_aBL:
        Asperity friction torque [N·m] (3.47a). Linear.
    qd_s:
        Stribeck velocity [rad/s] (3.47b). Nonlinear.
    delta_a:
        Stribeck power δ^(a) [-]. Nonlinear.
    T_vl:
        Limiting viscous torque [N·m] (3.47c). Linear.
    qd_l:
        Velocity scale of the limiting shear [rad/s] (3.47d). Nonlinear.
    """

    T_aBL: float
    qd_s: float
    delta_a: float
    T_vl: float
    qd_l: float

    kind = "bearing"

    def __post_init__(self):
        _check_finite("T_aBL", self.T_aBL)
        _check_positive("qd_s", self.qd_s)
        _check_positive("delta_a", self.delta_a)
        _check_finite("T_vl", self.T_vl)
        _check_positive("qd_l", self.qd_l)

    def _terms(self):
        return (
            self._asperity_term(),
            _LinearTerm("T_vl", "T_vl",
                        lambda v: np.sign(v) * _viscous_shape(laws.VISCOUS_LIMITING, np.abs(v), self.qd_l)),
        )

    def viscous_torque(self, qd) -> np.ndarray:
        """f(q̇) = sign(q̇)·T_vl·(1 - exp(-|q̇|/q̇_l)) [N·m], odd in q̇ (thesis 3.72c)."""
        velocity = _velocity_array(qd)
        return np.sign(velocity) * self.T_vl * _viscous_shape(laws.VISCOUS_LIMITING, np.abs(velocity), self.qd_l)

    @property
    def nonlinear(self) -> dict:
        """The fixed nonlinear parameters: q̇_s [rad/s], δa, q̇_l [rad/s]."""
        return {"qd_s": self.qd_s, "delta_a": self.delta_a, "qd_l": self.qd_l}


@dataclasses.dataclass(frozen=True)
class ClassicFriction(_LinearInMagnitudes):
    """Classic Coulomb + viscous (+ Stribeck) friction, thesis (3.1)-(3.5).

    For q̇ > 0 (Armstrong-Hélouvry, thesis 3.5, with T_s - T_C written as one magnitude)::

        T(q̇) = T_c + T_stribeck·exp(-(q̇/q̇_s)^δ) + c_v·q̇

    and for q̇ < 0 ``-T_c`` (or the signed ``coulomb_neg``) ``- T_stribeck·exp(-(|q̇|/q̇_s)^δ) +
    c_v·q̇``; 0 at q̇ = 0 (3.68). With ``offset`` given, a constant torque is added at every
    velocity, standstill included: the drive's current offset (issue #15), identified linearly.

    Parameters
    ----------
    coulomb:
        Coulomb torque T^(f,C) [N·m] (3.1); with ``coulomb_neg`` given, the level for q̇ > 0.
    viscous:
        Linear viscous coefficient c^(v) [N·m·s/rad] (3.2).
    stribeck:
        Stribeck magnitude T^(f,s) - T^(f,C) [N·m] (3.4, 3.5); needs ``qd_s``.
    qd_s:
        Stribeck velocity [rad/s]; ``None`` (default) means no Stribeck term (models 3.1/3.2).
    delta:
        Stribeck power δ^(s) [-] (3.4); default 2 (Armstrong-Hélouvry's Gaussian shape; Bo and
        Pavelescu report 0.5-1, the thesis fits 0.33).
    coulomb_neg:
        Direction asymmetry: the **signed** Coulomb level for q̇ < 0 [N·m], normally negative, as
        published tables list it (PUMA 560: T_c+ = 0.395, T_c- = -0.435 gives
        ``coulomb=0.395, coulomb_neg=-0.435``). ``None`` (default): symmetric, level ``-coulomb``.
    offset:
        Constant torque [N·m], signed, at every velocity (the drive's current offset); ``None``
        (default): no offset term. A robot's classic models carry one (prior 0, config ``offset``).
        While sliding it is indistinguishable from an asymmetric Coulomb pair (T_c_pos + T_c_neg
        columns sum to one); standstill and pre-sliding samples separate them.

    ``linear_names``: ``("T_c", "c_v")`` or ``("T_c_pos", "T_c_neg", "c_v")``, followed by
    ``"T_stribeck"`` when the Stribeck term is present and ``"tau_off"`` with an offset.
    """

    coulomb: float
    viscous: float
    stribeck: float = 0.0
    qd_s: float | None = None
    delta: float = 2.0
    coulomb_neg: float | None = None
    offset: float | None = None

    kind = "classic"

    def __post_init__(self):
        _check_finite("coulomb", self.coulomb)
        _check_finite("viscous", self.viscous)
        _check_finite("stribeck", self.stribeck)
        if self.qd_s is None:
            if self.stribeck != 0.0:
                raise Rx90Error("a Stribeck magnitude needs a Stribeck velocity qd_s [rad/s]",
                                field="qd_s")
        else:
            _check_positive("qd_s", self.qd_s)
        _check_positive("delta", self.delta)
        if self.coulomb_neg is not None:
            _check_finite("coulomb_neg", self.coulomb_neg)
        if self.offset is not None:
            _check_finite("offset", self.offset)

    @property
    def has_stribeck(self) -> bool:
        """True when the Stribeck term of (3.4)/(3.5) is part of the model."""
        return self.qd_s is not None

    @property
    def asymmetric(self) -> bool:
        """True when the Coulomb level differs per direction (``coulomb_neg`` given)."""
        return self.coulomb_neg is not None

    def _stribeck_column(self, velocity):
        return np.sign(velocity) * _stribeck_shape(np.abs(velocity), self.qd_s, self.delta)

    def _terms(self):
        if self.asymmetric:
            terms = [
                _LinearTerm("T_c_pos", "coulomb", lambda v: (v > 0.0).astype(float), asperity=True),
                _LinearTerm("T_c_neg", "coulomb_neg", lambda v: (v < 0.0).astype(float), asperity=True),
            ]
        else:
            terms = [_LinearTerm("T_c", "coulomb", lambda v: np.sign(v), asperity=True)]
        terms.append(_LinearTerm("c_v", "viscous", lambda v: v * 1.0))
        if self.has_stribeck:
            terms.append(_LinearTerm("T_stribeck", "stribeck", self._stribeck_column, asperity=True))
        if self.offset is not None:  # neither asperity nor viscous: pre-sliding leaves it alone
            terms.append(_LinearTerm("tau_off", "offset", np.ones_like))
        return tuple(terms)

    def asperity_torque(self, qd) -> np.ndarray:
        """g(q̇) [N·m] >= 0 for a physical set: Coulomb level of q̇'s direction + Stribeck part.

        Plays the role of the asperity torque (3.72a) in the LuGre model; at q̇ = 0 the
        positive-direction level is returned.
        """
        velocity = _velocity_array(qd)
        level_pos = self.coulomb
        level_neg = self.coulomb if self.coulomb_neg is None else -self.coulomb_neg
        level = np.where(velocity < 0.0, level_neg, level_pos)
        if self.has_stribeck:
            level = level + self.stribeck * _stribeck_shape(np.abs(velocity), self.qd_s, self.delta)
        return level

    def viscous_torque(self, qd) -> np.ndarray:
        """f(q̇) = c_v·q̇ [N·m] (thesis 3.2)."""
        return self.viscous * _velocity_array(qd)

    @property
    def nonlinear(self) -> dict:
        """The fixed nonlinear parameters: q̇_s [rad/s] and δ when the Stribeck term is present."""
        return {"qd_s": self.qd_s, "delta": self.delta} if self.has_stribeck else {}


SlidingModel = Union[GearFriction, BearingFriction, ClassicFriction]

_MODEL_CLASSES = {"gear": GearFriction, "bearing": BearingFriction, "classic": ClassicFriction}


def model_from_dict(row: Mapping) -> SlidingModel:
    """Build a sliding model from ``{"kind": "gear"|"bearing"|"classic", field: value, ...}``.

    Keys that the kind does not use (other ``friction/1`` columns) are ignored, as are NaN or
    None values of optional fields.
    """
    kind = row.get("kind")
    if kind not in _MODEL_CLASSES:
        raise Rx90Error(f"expected one of {sorted(_MODEL_CLASSES)}, got {kind!r}", field="kind")
    cls = _MODEL_CLASSES[kind]
    kwargs = {}
    for field in dataclasses.fields(cls):
        if field.name not in row:
            continue
        value = row[field.name]
        if value is None or (isinstance(value, float) and math.isnan(value)):
            continue
        kwargs[field.name] = float(value)
    try:
        return cls(**kwargs)
    except TypeError as exc:  # a required field missing
        missing = [f.name for f in dataclasses.fields(cls)
                   if f.default is dataclasses.MISSING and f.name not in kwargs]
        raise Rx90Error(f"a {kind} model needs {missing}", field="kind") from exc


# --------------------------------------------------------------------------------------------
# per-robot composition


_WRIST_KEYS = ("1", "2", "3", "4", "a", "b", "c")
#: Model key -> suffix of its parameter names (thesis 4.28: the wrist models carry joint 5, 6, 7).
_WRIST_SUFFIX = {"1": "1", "2": "2", "3": "3", "4": "4", "a": "5(a)", "b": "6(b)", "c": "7(c)"}


class JointFriction:
    """The friction of a whole robot: one sliding model per joint, or the RX90B coupled wrist.

    ``models`` is keyed either ``"1".."n"`` (one model acting on each joint velocity, e.g. the PUMA
    560 classic set) or ``"1","2","3","4","a","b","c"`` (RX90B, thesis 3.49-3.52): models a, b, c
    act on the model velocities q̇5, q̇6 and q̇7 = q̇5 + q̇6, and

        T5 = Ta(q̇5) + Tc(q̇7),    T6 = Tb(q̇6) + Tc(q̇7).

    In matrix form with the coupling matrix C (n_models x n_joints): model velocities v = C q̇,
    joint torques T = Cᵀ T_model (the power-consistent transpose).

    Parameter names are the model's ``linear_names`` suffixed with the joint (``T_aBL_1``) or, for
    the wrist, joint and model (``T_aBL_5(a)``, ``T_vl_6(b)``, ``c_v_7(c)``), the order of
    DESIGN.md's parameter vector (thesis 4.28).
    """

    def __init__(self, models: Mapping[str, SlidingModel]):
        keys = {str(key) for key in models}
        if keys == set(_WRIST_KEYS):
            order = _WRIST_KEYS
            suffix = _WRIST_SUFFIX
            coupled = True
            n_joints = 6
        else:
            n = len(keys)
            expected = {str(j) for j in range(1, n + 1)}
            if n == 0 or keys != expected:
                raise Rx90Error(
                    "expected friction models keyed '1'..'n' (one per joint) or "
                    f"'1','2','3','4','a','b','c' (RX90B wrist), got {sorted(keys)}",
                    field="models",
                )
            order = tuple(str(j) for j in range(1, n + 1))
            suffix = {key: key for key in order}
            coupled = False
            n_joints = n
        by_key = {str(key): model for key, model in models.items()}
        for key in order:
            if not isinstance(by_key[key], (GearFriction, BearingFriction, ClassicFriction)):
                raise Rx90Error(f"model {key!r} is not a friction model: {by_key[key]!r}",
                                field="models")
        self._models = MappingProxyType({key: by_key[key] for key in order})
        self._order = order
        self._suffix = suffix
        self._coupled = coupled
        self._n_joints = n_joints
        coupling = np.zeros((len(order), n_joints))
        if coupled:
            for row, key in enumerate(order[:4]):
                coupling[row, int(key) - 1] = 1.0
            coupling[4, 4] = 1.0  # a: q̇5
            coupling[5, 5] = 1.0  # b: q̇6
            coupling[6, 4:6] = 1.0  # c: q̇7 = q̇5 + q̇6 (3.49)
        else:
            coupling[:, :] = np.eye(n_joints)
        coupling.setflags(write=False)
        self._coupling = coupling
        # One library of terms: (key, names, slice into the parameter vector). Both the names
        # and the columns are generated from it.
        library = []
        start = 0
        for key in order:
            names = tuple(f"{name}_{suffix[key]}" for name in self._models[key].linear_names)
            library.append((key, names, slice(start, start + len(names))))
            start += len(names)
        self._library = tuple(library)
        self._n_linear = start

    def __repr__(self) -> str:
        inner = ", ".join(f"{key!r}: {model!r}" for key, model in self._models.items())
        return f"JointFriction({{{inner}}})"

    # structure -----------------------------------------------------------------------------
    @property
    def models(self) -> Mapping[str, SlidingModel]:
        """Read-only mapping model key -> sliding model, in ``model_keys`` order."""
        return self._models

    @property
    def model_keys(self) -> tuple[str, ...]:
        """``("1",..,"n")`` or ``("1","2","3","4","a","b","c")``."""
        return self._order

    @property
    def n_joints(self) -> int:
        return self._n_joints

    @property
    def coupled(self) -> bool:
        """True for the RX90B coupled wrist (models a, b, c)."""
        return self._coupled

    @property
    def coupling_matrix(self) -> np.ndarray:
        """C, shape (n_models, n_joints): model velocities = C @ joint velocities (3.49)."""
        return self._coupling

    def model_velocities(self, qd) -> np.ndarray:
        """Velocities [rad/s] the models act on, (..., n_joints) -> (..., n_models) (3.49)."""
        velocity = self._joint_velocities(qd)
        return velocity @ self._coupling.T

    def _joint_velocities(self, qd) -> np.ndarray:
        velocity = _velocity_array(qd)
        if velocity.ndim == 0 or velocity.shape[-1] != self._n_joints:
            raise Rx90Error(f"expected joint velocities of shape (..., {self._n_joints}), "
                            f"got {velocity.shape}", field="qd")
        return velocity

    # torque --------------------------------------------------------------------------------
    def model_torques(self, model_velocity) -> np.ndarray:
        """Torque of each model [N·m] at its own velocity, (..., n_models) -> (..., n_models)."""
        velocity = _velocity_array(model_velocity)
        return np.stack([self._models[key].torque(velocity[..., i])
                         for i, key in enumerate(self._order)], axis=-1)

    def torque(self, qd, presliding=None) -> np.ndarray:
        """Joint friction torques [N·m], (..., n_joints) -> (..., n_joints) (3.48, 3.51, 3.52).

        ``presliding`` (..., n_models): the pre-sliding factor φ of each model (:func:`presliding_factor`).
        """
        if presliding is None:
            return self.model_torques(self.model_velocities(qd)) @ self._coupling
        return np.einsum("...jk,k->...j", self.linear_columns(qd, presliding), self.linear_values)

    # linear parametrisation ----------------------------------------------------------------
    @property
    def linear_names(self) -> list[str]:
        """Parameter names, e.g. ``T_aBL_1, c_v_1, …, T_aBL_5(a), …, c_v_7(c)`` (thesis 4.28)."""
        return [name for _, names, _ in self._library for name in names]

    @property
    def linear_values(self) -> np.ndarray:
        return np.concatenate([self._models[key].linear_values for key, _, _ in self._library])

    def linear_columns(self, qd, presliding=None) -> np.ndarray:
        """Regressor, shape (..., n_joints, n_linear): torque == einsum('...jk,k', cols, values).

        ``presliding`` (..., n_models), optional: each model's pre-sliding factor φ along the
        motion (:func:`presliding_factor`), see :meth:`GearFriction.linear_columns`.
        """
        model_velocity = self.model_velocities(qd)
        if presliding is not None:
            presliding = np.asarray(presliding, dtype=float)
            if presliding.shape != model_velocity.shape:
                raise Rx90Error(f"expected pre-sliding factors of shape {model_velocity.shape}, got {presliding.shape}",
                                field="presliding")
        out = np.zeros(model_velocity.shape[:-1] + (self._n_joints, self._n_linear))
        for i, (key, _, block) in enumerate(self._library):
            phi = None if presliding is None else presliding[..., i]
            columns = self._models[key].linear_columns(model_velocity[..., i], phi)  # (..., n_i)
            out[..., :, block] = self._coupling[i][:, None] * columns[..., None, :]
        return out

    def with_linear_values(self, values) -> JointFriction:
        """A copy with all magnitudes replaced (order of ``linear_names``)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.shape[0] != self._n_linear:
            raise Rx90Error(f"expected {self._n_linear} values {self.linear_names}, "
                            f"got {values.shape[0]}", field="linear_values")
        return JointFriction({key: self._models[key].with_linear_values(values[block])
                              for key, _, block in self._library})

    @property
    def nonlinear(self) -> dict:
        """Model key -> that model's fixed nonlinear parameters."""
        return {key: model.nonlinear for key, model in self._models.items()}


#: Thesis Table 3.1 as printed: magnitudes T_aBL, c_v, T_vl normalised by T_max; q̇_s, q̇_l in
#: rad/s. Models 1-4, a, c are gear models (3.48, 3.50a/c); b is a bearing model (3.50b).
THESIS_TABLE_3_1: Mapping[str, Mapping[str, float | str]] = MappingProxyType({
    "1": MappingProxyType({"kind": "gear", "T_aBL": 0.0255, "qd_s": 0.0249, "delta_a": 0.5,
                           "c_v": 0.0911, "delta_v": 0.3338}),
    "2": MappingProxyType({"kind": "gear", "T_aBL": 0.0448, "qd_s": 0.0280, "delta_a": 0.5,
                           "c_v": 0.0853, "delta_v": 0.5214}),
    "3": MappingProxyType({"kind": "gear", "T_aBL": 0.0093, "qd_s": 0.0300, "delta_a": 0.5,
                           "c_v": 0.0241, "delta_v": 0.4383}),
    "4": MappingProxyType({"kind": "gear", "T_aBL": 0.0332, "qd_s": 0.0250, "delta_a": 0.5,
                           "c_v": 0.0646, "delta_v": 0.4520}),
    "a": MappingProxyType({"kind": "gear", "T_aBL": 0.0115, "qd_s": 0.0750, "delta_a": 0.5,
                           "c_v": 0.0280, "delta_v": 0.2214}),
    "b": MappingProxyType({"kind": "bearing", "T_aBL": 0.0194, "qd_s": 0.3500, "delta_a": 0.5,
                           "T_vl": 0.0098, "qd_l": 0.900}),
    "c": MappingProxyType({"kind": "gear", "T_aBL": 0.0300, "qd_s": 0.2250, "delta_a": 0.5,
                           "c_v": 0.0499, "delta_v": 0.3156}),
})

_TABLE31_JOINT_OF_MODEL = {"1": 1, "2": 2, "3": 3, "4": 4, "a": 5, "b": 6, "c": 6}


def table31_joint_friction(max_torque) -> JointFriction:
    """The thesis Table 3.1 friction set in N·m, magnitudes scaled by the maximum joint torques.

    ``max_torque`` [N·m], six values (joint 1..6); model a uses joint 5's, b and c joint 6's
    (the joint whose torque each is normalised with). The RX90B values are not public; the TX90
    successor lists 318, 166, 76, 34, 29, 11 N·m.
    """
    max_torque = np.asarray(max_torque, dtype=float).reshape(-1)
    if max_torque.shape[0] != 6 or not np.all(np.isfinite(max_torque)) or np.any(max_torque <= 0):
        raise Rx90Error(f"expected six positive maximum joint torques [N·m], got {max_torque}",
                        field="max_torque")
    models = {}
    for key, row in THESIS_TABLE_3_1.items():
        scale = max_torque[_TABLE31_JOINT_OF_MODEL[key] - 1]
        scaled = dict(row)
        for name in ("T_aBL", "c_v", "T_vl"):
            if name in scaled:
                scaled[name] = float(scaled[name]) * scale
        models[key] = model_from_dict(scaled)
    return JointFriction(models)


# --------------------------------------------------------------------------------------------
# pre-sliding


Friction = Union[GearFriction, BearingFriction, ClassicFriction, JointFriction]


def _per_model(friction: Friction, qd):
    """(model velocity, g, f, to_output) for a single model or a JointFriction.

    For a JointFriction the velocity, g and f have a last axis over the models and ``to_output``
    maps model torques to joint torques (Cᵀ); for a single model it is the identity.
    """
    if isinstance(friction, JointFriction):
        velocity = friction.model_velocities(qd)
        models = [friction.models[key] for key in friction.model_keys]
        g = np.stack([m.asperity_torque(velocity[..., i]) for i, m in enumerate(models)], axis=-1)
        f = np.stack([m.viscous_torque(velocity[..., i]) for i, m in enumerate(models)], axis=-1)
        coupling = friction.coupling_matrix
        return velocity, g, f, (lambda model_torque: model_torque @ coupling)
    velocity = _velocity_array(qd)
    return velocity, friction.asperity_torque(velocity), friction.viscous_torque(velocity), (
        lambda model_torque: model_torque)


def arctan_presliding(qd, friction: Friction, c: float = 1e6) -> np.ndarray:
    """Kinematic pre-sliding friction (thesis 3.69): (2/π)·arctan(c·q̇)·T(|q̇|) [N·m].

    ``c`` [s/rad] sets the transition width (about ±1e-4 rad/s for c = 1e6). Written as
    (2/π)·arctan(c q̇)·sign(q̇)·T(q̇), which equals (3.69) for the odd models and keeps the
    per-direction levels of an asymmetric classic model. For a :class:`JointFriction` the
    smoothing acts on each model's own velocity (so model c sees q̇7) and is then mapped to the
    joints. Returns torques shaped like ``qd``.
    """
    if isinstance(friction, JointFriction):
        velocity = friction.model_velocities(qd)
        sliding = friction.model_torques(velocity)
        model_torque = (2.0 / np.pi) * np.arctan(c * velocity) * np.sign(velocity) * sliding
        return model_torque @ friction.coupling_matrix
    velocity = _velocity_array(qd)
    return (2.0 / np.pi) * np.arctan(c * velocity) * np.sign(velocity) * friction.torque(velocity)


def lugre_state_derivative(z, qd, *, friction: Friction, stiffness) -> np.ndarray:
    """LuGre bristle state derivative dz/dt = q̇ - c0·|q̇|/g(q̇)·z [rad/s], thesis (3.70a).

    ``z`` [rad] is the bristle deflection, one per friction model (shape of ``qd`` for a single
    model, (..., n_models) for a :class:`JointFriction`, where the wrist states live on models
    a, b, c with velocities q̇5, q̇6, q̇7). ``stiffness`` c0 [N·m/rad] (scalar or one per model)
    makes c0·z a torque; g(q̇) [N·m] is the asperity part of the sliding model (3.72a).
    """
    velocity, g, _, _ = _per_model(friction, qd)
    z = np.asarray(z, dtype=float)
    return velocity - np.asarray(stiffness, dtype=float) * np.abs(velocity) / g * z


def lugre_torque(z, qd, *, friction: Friction, stiffness, damping) -> np.ndarray:
    """LuGre friction torque T = c0·z + c1·dz/dt + f(q̇) [N·m], thesis (3.70b).

    ``damping`` c1 [N·m·s/rad] (scalar or one per model), see :func:`lugre_damping_from_ratio`;
    f(q̇) is the viscous part of the sliding model (3.72b/c). For a :class:`JointFriction` the
    model torques are mapped to the joints (3.51, 3.52), giving shape (..., n_joints).
    """
    velocity, g, f, to_output = _per_model(friction, qd)
    z = np.asarray(z, dtype=float)
    stiffness = np.asarray(stiffness, dtype=float)
    dz_dt = velocity - stiffness * np.abs(velocity) / g * z
    return to_output(stiffness * z + np.asarray(damping, dtype=float) * dz_dt + f)


def lugre_steady_state(qd, *, friction: Friction, stiffness) -> np.ndarray:
    """Steady bristle deflection z_ss = sign(q̇)·g(q̇)/c0 [rad] at constant q̇.

    With it, (3.70b) gives the sliding model, T = g(q̇) + f(q̇) (thesis 3.71).
    """
    velocity, g, _, _ = _per_model(friction, qd)
    return np.sign(velocity) * g / np.asarray(stiffness, dtype=float)


def lugre_step(z, qd, h: float, *, friction: Friction, stiffness) -> np.ndarray:
    """Advance the LuGre state over ``h`` [s] at constant q̇, exactly (thesis 3.70a).

    For fixed q̇, (3.70a) is linear in z: dz/dt = -λ (z - z_ss) with decay rate
    λ = c0·|q̇|/g(q̇) [1/s] and z_ss = sign(q̇)·g/c0, so

        z(t + h) = z_ss + (z - z_ss)·exp(-λ h),

    stable and exact for any step, however stiff the bristles (λ reaches 1e6 1/s at speed).
    At q̇ = 0 the state stays put.
    """
    velocity, g, _, _ = _per_model(friction, qd)
    stiffness = np.asarray(stiffness, dtype=float)
    z = np.asarray(z, dtype=float)
    # the closed loop's relaxation kernel at a constant level: one formula for both
    return laws.lugre_relax_array(stiffness, z, velocity * h, g, g)


@numba.njit(cache=True)
def _relax_recurrence(decay, forcing, z0):
    """z[i+1] = decay[i]·z[i] + forcing[i] along the first axis, z[0] = z0 (one column per model)."""
    n, m = decay.shape
    z = np.empty((n + 1, m))
    z[0] = z0
    for i in range(n):
        for k in range(m):
            z[i + 1, k] = decay[i, k] * z[i, k] + forcing[i, k]
    return z


def presliding_factor(model_velocity, model_acceleration, sample_rate_hz: float, *, friction: JointFriction, mode: str,
                      stiffness=None, damping=None, arctan_scale: float = 1e6, periodic: bool = False,
                      substeps: int = 16, level_offset=None) -> np.ndarray:
    """Pre-sliding factor φ = T_asperity/g(v) of each friction model along a sampled motion.

    The regressor's friction columns take it (:meth:`JointFriction.linear_columns`), so that the
    identification model carries the same pre-sliding as the closed loop, not the switching model
    (3.68) the thesis identifies with (4.26): at a reversal the friction does not jump from -g to
    +g between two samples, it follows the bristles over c0-stiff pre-sliding travel (3.78).

    ``model_velocity``, ``model_acceleration`` (n, n_models) [rad/s, rad/s²] at a uniform rate
    ``sample_rate_hz``; ``mode`` "lugre" (3.70), "arctan" (3.69) or "switching" (3.68, φ = sgn v).

    LuGre: the velocity between samples is the cubic Hermite interpolant of (v, a) on ``substeps``
    sub-steps; the bristle state z (3.70a) follows by exponential time differencing along the
    travel (exact for a constant level g, second order otherwise, stable for any c0: the scheme
    of the closed loop's friction block); at the samples φ = (c0 z + c1 ż)/g(v), ż = v - c0|v|z/g.
    ``stiffness`` c0 and ``damping`` c1 (one per model, see :func:`lugre_damping_from_ratio`).
    ``periodic``: the samples are one or more whole periods (the motion wraps around), and z
    starts on its periodic orbit (solved in closed form); otherwise z starts at its steady state
    for the first velocity (0 at rest). In steady sliding φ -> sgn(v): the columns are then the
    switching model's. The parameters are linear at the fixed levels g of ``friction``, as the
    nonlinear ones (4.26, 4.27) are. ``level_offset`` (one per model) [N·m] adds a constant to g
    (a Coulomb level through the same bristles); φ is then relative to g + offset.
    """
    v = np.asarray(model_velocity, dtype=float)
    a = np.asarray(model_acceleration, dtype=float)
    if v.ndim != 2 or v.shape != a.shape or v.shape[1] != len(friction.model_keys):
        raise Rx90Error(f"expected model velocities and accelerations of shape (n, {len(friction.model_keys)}), "
                        f"got {v.shape} and {a.shape}", field="presliding")
    if mode == "switching":
        return np.sign(v)
    if mode == "arctan":
        return (2.0 / np.pi) * np.arctan(arctan_scale * v)
    if mode != "lugre":
        raise Rx90Error(f"pre-sliding mode must be lugre, arctan or switching, got {mode!r}", field="presliding")
    n, n_models = v.shape
    c0 = np.broadcast_to(np.asarray(stiffness, dtype=float), (n_models,))
    c1 = np.broadcast_to(np.asarray(damping, dtype=float), (n_models,))
    h = 1.0 / float(sample_rate_hz)
    models = [friction.models[key] for key in friction.model_keys]

    offset = np.zeros(n_models) if level_offset is None else np.broadcast_to(np.asarray(level_offset, float), (n_models,))

    def level(w):
        return np.maximum(np.stack([m.asperity_torque(w[..., i]) for i, m in enumerate(models)], axis=-1) + offset, 1e-12)

    if n < 2:
        return np.sign(v)
    if periodic:  # the last interval runs back to the first sample
        v_next, a_next = np.roll(v, -1, axis=0), np.roll(a, -1, axis=0)
        intervals = n
    else:
        v_next, a_next = v[1:], a[1:]
        intervals = n - 1
    h00, h10, h01, h11 = hermite_weights(np.arange(substeps + 1) / substeps)
    v0, a0 = v[:intervals], a[:intervals]
    fine = (h00[None, :, None] * v0[:, None] + h10[None, :, None] * h * a0[:, None]
            + h01[None, :, None] * v_next[:, None] + h11[None, :, None] * h * a_next[:, None])  # (intervals, S+1, m)
    start, end = fine[:, :-1].reshape(-1, n_models), fine[:, 1:].reshape(-1, n_models)
    displacement = 0.5 * (start + end) * (h / substeps)
    g_start, g_end = level(start), level(end)
    direction = np.sign(displacement)
    x = c0 * np.abs(displacement) / (0.5 * (g_start + g_end))
    decay = np.exp(-x)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi1 = np.where(x > 1e-8, -np.expm1(-x) / x, 1.0 - 0.5 * x)
    target_start, target_end = direction * g_start / c0, direction * g_end / c0
    forcing = target_end - target_start * decay - (target_end - target_start) * phi1
    if periodic:
        orbit = _relax_recurrence(decay, forcing, np.zeros(n_models))[-1]
        transfer = np.exp(-x.sum(axis=0))
        z0 = np.where(transfer < 1.0 - 1e-12, orbit / np.maximum(1.0 - transfer, 1e-300), 0.0)
    else:
        z0 = np.sign(v[0]) * level(v[0]) / c0
    z = _relax_recurrence(decay, forcing, z0)[:: substeps][:n]
    g = level(v)
    z_rate = v - c0 * np.abs(v) / g * z
    return (c0 * z + c1 * z_rate) / g


def lugre_presliding_torque(displacement, asperity_torque, stiffness, initial_torque=0.0):
    """Steady pre-sliding torque versus displacement, thesis (3.78) [N·m].

        T = T_aBL + (T_0 - T_aBL)·exp(-q·c0/T_aBL)

    for a slow forward motion q >= 0 [rad] from the torque T_0 [N·m]; c0 in N·m/rad. The
    torque rises exponentially to the breakaway torque T_aBL.
    """
    displacement = np.asarray(displacement, dtype=float)
    return asperity_torque + (initial_torque - asperity_torque) * np.exp(
        -displacement * stiffness / asperity_torque)


def lugre_damping_from_ratio(stiffness, inertia, zeta: float = 0.1):
    """Micro-viscous damping c1 = 2·ζ·sqrt(c0·J) [N·m·s/rad], thesis (3.79).

    From ζ = c1/(2 J ω_n) and ω_n = sqrt(c0/J); c0 in N·m/rad, J in kg·m².
    """
    return 2.0 * zeta * np.sqrt(np.asarray(stiffness, dtype=float) * np.asarray(inertia, float))


# --------------------------------------------------------------------------------------------
# temperature


def celsius_to_kelvin(temperature_degC):
    """Degrees Celsius (the edges: configs, measurement columns) to kelvin."""
    return np.asarray(temperature_degC, dtype=float) + ZERO_CELSIUS_K


def viscosity_temperature_factor(temperature_K, reference_temperature_K, beta_K):
    """η(T)/η(T_ref) = exp(β·(1/T - 1/T_ref)), thesis (3.66); temperatures and β in kelvin.

    The viscous magnitude follows it, c_v(T) = c_v(T_ref)·factor (3.67): hotter oil, less
    viscous friction.
    """
    temperature_K = np.asarray(temperature_K, dtype=float)
    if np.any(temperature_K <= 0.0) or reference_temperature_K <= 0.0:
        raise Rx90Error("temperatures must be in kelvin (> 0); convert °C with "
                        "celsius_to_kelvin", field="temperature")
    return np.exp(beta_K * (1.0 / temperature_K - 1.0 / reference_temperature_K))
