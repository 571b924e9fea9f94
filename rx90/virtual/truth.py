"""The virtual robot's truth plant: its own parameter set, deliberately not the config's priors.

A real RX90B differs from its factory/CAD data, and identification must find out by how much
(thesis 4.4.2: "the factory values for the motor and transmission inertia were underestimated";
4.4.4: the laser head's CAD inertia is only a first estimate). The truth plant is built from the
robot config (kinematics, drives, controller and sensors as configured; nothing here is read from
a file) with fixed, documented deviations, so that every run is reproducible and every deviation
is known to the scoring tests (through ``*.truth.json``, never through a measurement):

=====================  ===========================================================================
what                   truth versus the config's prior
=====================  ===========================================================================
link masses            x (1.04, 0.96, 1.05, 0.97, 1.06, 0.95) for links 1..6
link centres of mass   the config's com scaled x (1.05, 1.06, 1.08, 0.95, 1.15, 1.07) plus an
                       offset of (4, 3, 2, 2, 1, 1) mm along the link frame's x and y
link inertias (com)    per principal axis x 0.85 .. 1.20 (table ``_INERTIA_FACTORS``) and small
                       products of inertia (``_PRODUCTS``), all physically consistent
                       (positive definite, triangle inequalities; checked on construction)
laser head             mass 4.12 kg as documented (weighed, thesis 4.4.4); com (6, 36, 122) mm
                       instead of the CAD (0, 30, 110) mm; inertia about the com
                       (0.049, 0.037, 0.014) kg·m² with I_xy = 0.002, instead of (0.045, 0.040, 0.012)
motor inertias         x 1.30 (thesis 4.4.2: factory values underestimated)
spring                 sigma0 x 1.05, k_c x 0.96
friction (Table 3.1)   per model: magnitudes T_aBL, c_v, T_vl x 0.88 .. 1.15, Stribeck velocity
                       q̇_s x 0.80 .. 1.20, powers δa, δv shifted by up to +-0.05 (``_FRICTION``)
pre-sliding c0         as configured (the ``presliding_stiffness`` effect changes it)
motor constants        as configured (the ``motor_constant`` effect changes them)
kinematics, controller as configured (the controller is the robot's own, so it is known exactly)
=====================  ===========================================================================

Public API: ``TruthPlant`` (``robot``, ``nominal``, ``presliding_stiffness``, ``parameters_by_name``,
``friction_table``, ``deviations``), ``truth_plant(nominal) -> TruthPlant``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.friction import BearingFriction, ClassicFriction, GearFriction, JointFriction, model_from_dict
from rx90.model.robot import Robot, inertial_parameters

N_JOINTS = 6

_MASS_FACTORS = (1.04, 0.96, 1.05, 0.97, 1.06, 0.95)
_COM_FACTORS = (1.05, 1.06, 1.08, 0.95, 1.15, 1.07)
_COM_OFFSETS = ((0.004, -0.004, 0.0), (0.003, 0.003, 0.0), (0.002, -0.002, 0.0), (0.002, 0.002, 0.0),
                (0.001, -0.001, 0.0), (0.001, 0.001, 0.0))  # [m]
#: Factors on the principal moments (xx, yy, zz) about the centre of mass, links 1..6.
_INERTIA_FACTORS = ((1.15, 0.88, 1.10), (0.85, 1.18, 1.12), (1.12, 0.86, 0.90), (0.88, 1.15, 1.20),
                    (1.20, 0.85, 1.10), (0.85, 1.15, 0.90))
#: Products of inertia (xy, xz, yz) as fractions of the smallest truth principal moment.
_PRODUCTS = ((-0.03, 0.02, 0.0), (0.0, 0.04, -0.02), (0.02, 0.0, 0.03), (0.0, -0.02, 0.0),
             (0.03, 0.0, 0.0), (0.0, 0.0, 0.02))
#: The laser head as it really is (mass weighed; com and inertia not as in the CAD prior).
PAYLOAD_COM = (0.006, 0.036, 0.122)  # [m], flange frame
PAYLOAD_INERTIA = ((0.049, 0.002, 0.0), (0.002, 0.037, 0.0), (0.0, 0.0, 0.014))  # [kg m²], about its com
MOTOR_INERTIA_FACTOR = 1.30
SPRING_FACTORS = (1.05, 0.96)  # sigma0, k_c
#: Friction per model key: (magnitude factors, q̇_s factor, δa shift, δv shift, q̇_l factor).
_FRICTION = {
    "1": ((1.12, 0.90), 1.20, +0.05, +0.026, 1.0),
    "2": ((0.88, 1.10), 0.86, -0.05, -0.021, 1.0),
    "3": ((1.15, 0.92), 1.20, +0.05, -0.018, 1.0),
    "4": ((0.90, 1.12), 0.84, 0.0, +0.018, 1.0),
    "5": ((1.10, 0.90), 1.20, +0.05, +0.03, 1.0),
    "6": ((0.90, 1.15), 0.86, 0.0, 0.0, 1.0),
    "a": ((1.10, 0.90), 1.20, +0.05, +0.029, 1.0),
    "b": ((0.90, 1.15), 0.86, 0.0, 0.0, 1.17),
    "c": ((1.12, 0.90), 0.84, -0.05, +0.024, 1.0),
}


def _consistent_inertia(J: np.ndarray, what: str) -> None:
    """Positive definite with principal moments obeying the triangle inequalities (a real body)."""
    moments = np.linalg.eigvalsh(J)
    if moments[0] <= 0 or moments[0] + moments[1] < moments[2] * (1 - 1e-9):
        raise Rx90Error(f"{what}: truth inertia {moments} is not that of a physical body")


def _truth_link(config, j: int) -> tuple[float, np.ndarray, np.ndarray]:
    body = config.links[j]
    mass = body.mass * _MASS_FACTORS[j]
    com = np.asarray(body.com, float) * _COM_FACTORS[j] + np.asarray(_COM_OFFSETS[j])
    i = body.inertia
    diagonal = np.array([i.xx, i.yy, i.zz]) * np.asarray(_INERTIA_FACTORS[j])
    J = np.diag(diagonal)
    xy, xz, yz = (f * diagonal.min() for f in _PRODUCTS[j])
    J += np.array([[0.0, xy, xz], [xy, 0.0, yz], [xz, yz, 0.0]])
    J += np.array([[0.0, i.xy, i.xz], [i.xy, 0.0, i.yz], [i.xz, i.yz, 0.0]])
    _consistent_inertia(J, f"link {j + 1}")
    return mass, com, J


def truth_payload(config) -> tuple[float, np.ndarray, np.ndarray] | None:
    """The real laser head: (mass [kg], com [m], inertia about the com [kg m²]), or None."""
    payload = config.tool.payload
    if payload is None:
        return None
    J = np.asarray(PAYLOAD_INERTIA, float)
    _consistent_inertia(J, "payload")
    return float(payload.mass), np.asarray(PAYLOAD_COM, float), J


def _truth_model(key: str, model, index: int):
    magnitudes, qd_s_factor, delta_a_shift, delta_v_shift, qd_l_factor = _FRICTION.get(
        key, _FRICTION[str(1 + index % 4)])
    row = model.as_dict()
    if isinstance(model, GearFriction):
        row.update(T_aBL=model.T_aBL * magnitudes[0], c_v=model.c_v * magnitudes[1], qd_s=model.qd_s * qd_s_factor,
                   delta_a=model.delta_a + delta_a_shift, delta_v=min(model.delta_v + delta_v_shift, 0.9))
    elif isinstance(model, BearingFriction):
        row.update(T_aBL=model.T_aBL * magnitudes[0], T_vl=model.T_vl * magnitudes[1], qd_s=model.qd_s * qd_s_factor,
                   delta_a=model.delta_a + delta_a_shift, qd_l=model.qd_l * qd_l_factor)
    elif isinstance(model, ClassicFriction):
        row.update(coulomb=model.coulomb * magnitudes[0], viscous=model.viscous * magnitudes[1],
                   stribeck=model.stribeck * magnitudes[0])
        if model.coulomb_neg is not None:
            row["coulomb_neg"] = model.coulomb_neg * magnitudes[0]
        if model.qd_s is not None:
            row["qd_s"] = model.qd_s * qd_s_factor
    return model_from_dict(row)


def truth_friction(nominal: JointFriction) -> JointFriction:
    """The truth's sliding friction: Table-3.1-like, magnitudes and nonlinear parameters deviated."""
    return JointFriction({key: _truth_model(key, nominal.models[key], i) for i, key in enumerate(nominal.model_keys)})


@dataclass(frozen=True, eq=False)
class TruthPlant:
    """The truth plant and what the model assumes.

    ``robot``: a :class:`Robot` with the truth parameters (links incl. the real laser head, motor
    inertias, spring, friction with its own nonlinear parameters), ``nominal``: the robot built
    from the config (the priors the model starts from), ``presliding_stiffness``: the truth's
    LuGre c0 per friction model [N·m/rad], ``payload``: (mass, com, inertia about the com).
    """

    robot: Robot
    nominal: Robot
    presliding_stiffness: np.ndarray
    payload: tuple | None = field(default=None, repr=False)

    @property
    def parameters_by_name(self) -> dict[str, float]:
        """The truth parameter vector (DESIGN.md order), name -> value (SI)."""
        return dict(zip(self.robot.parameter_names, (float(v) for v in self.robot.parameters)))

    def friction_table(self) -> dict[str, dict]:
        """Model key -> the truth sliding model as a friction/1-like row (kind, magnitudes, nonlinear)."""
        return {key: model.as_dict() for key, model in self.robot.friction.models.items()}

    @staticmethod
    def deviations() -> dict:
        """The documented deviations from the config (module docstring), machine-readable."""
        return {
            "link_mass_factors": list(_MASS_FACTORS),
            "link_com_factors": list(_COM_FACTORS),
            "link_com_offsets_m": [list(o) for o in _COM_OFFSETS],
            "link_inertia_factors": [list(f) for f in _INERTIA_FACTORS],
            "link_product_fractions": [list(p) for p in _PRODUCTS],
            "payload_com_m": list(PAYLOAD_COM),
            "payload_inertia_kgm2": [list(r) for r in PAYLOAD_INERTIA],
            "motor_inertia_factor": MOTOR_INERTIA_FACTOR,
            "spring_factors_sigma0_kc": list(SPRING_FACTORS),
            "friction": {k: {"magnitude_factors": list(v[0]), "qd_s_factor": v[1], "delta_a_shift": v[2],
                             "delta_v_shift": v[3], "qd_l_factor": v[4]} for k, v in _FRICTION.items()},
        }


def truth_link_parameters(config, payload_mass_factor: float = 1.0) -> np.ndarray:
    """The 60 link parameters of the truth (config link frames), the laser head on link 6.

    ``payload_mass_factor`` scales the whole laser head (mass, first moment, inertia): the
    ``payload_error`` effect (a heavier head of the same shape).
    """
    parts = []
    for j in range(N_JOINTS):
        mass, com, J = _truth_link(config, j)
        p = inertial_parameters(mass, com, J)
        if j == N_JOINTS - 1:
            payload = truth_payload(config)
            if payload is not None:
                p = p + payload_mass_factor * inertial_parameters(*payload)
        parts.append(p)
    return np.concatenate(parts)


def truth_parameters(nominal: Robot, friction: JointFriction, payload_mass_factor: float = 1.0) -> np.ndarray:
    """The full truth parameter vector (links, motor inertias, spring, friction magnitudes)."""
    parts = [truth_link_parameters(nominal.config, payload_mass_factor),
             np.asarray(nominal.config.drive.motor_inertia, float) * MOTOR_INERTIA_FACTOR]
    if nominal.has_spring:
        spring = nominal.config.spring
        parts.append(np.array([spring.sigma0 * SPRING_FACTORS[0], spring.stiffness * SPRING_FACTORS[1]]))
    parts.append(friction.linear_values)
    return np.concatenate(parts)


def build_truth_robot(nominal: Robot, *, payload_mass_factor: float = 1.0,
                      motor_constant_factors=None) -> Robot:
    """A Robot with the truth parameters; optionally a heavier laser head and other motor constants."""
    friction = truth_friction(joint_friction_of(nominal))
    robot = Robot(nominal.config, parameters=truth_parameters(nominal, friction, payload_mass_factor),
                  friction=friction)
    if motor_constant_factors is not None:
        robot.motor_constant = robot.motor_constant * np.asarray(motor_constant_factors, float)
    return robot


def joint_friction_of(nominal: Robot) -> JointFriction:
    """The config's friction (the nominal robot's, before any with_parameters)."""
    from rx90.model.robot import joint_friction_from_config

    return joint_friction_from_config(nominal.config.friction)


def truth_plant(nominal: Robot) -> TruthPlant:
    """Build the truth plant for a robot config (deterministic; see the module docstring)."""
    if len(nominal.config.links) != N_JOINTS:
        raise Rx90Error(f"the virtual robot needs {N_JOINTS} links", field="links")
    robot = build_truth_robot(nominal)
    stiffness = np.asarray(nominal.config.friction.presliding.stiffness, float).reshape(-1)
    return TruthPlant(robot=robot, nominal=nominal, presliding_stiffness=stiffness,
                      payload=truth_payload(nominal.config))
