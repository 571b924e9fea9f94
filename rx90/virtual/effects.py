"""Hidden effects of the virtual robot: physical mechanisms the identified model does not have.

Each effect is switched on by name with a documented default magnitude; ``NAME=VALUE`` sets the
magnitude (``--effects thermal,ripple=0.3``). They are written here as the *mechanism* (states,
nonlinearities, where the torque acts), independently of ``diagnose``'s candidate terms: a test
that passes only because both sides share one formula would prove nothing (DESIGN.md "Tests").

=====================  ========  ==========================================================================
name                   default   mechanism (magnitude = VALUE)
=====================  ========  ==========================================================================
``thermal``            20 K      per-joint thermal state T_j warmed by the dissipated friction power
                                 P_j = T^(f)_j q̇_j, C_j dT_j/dt = P_j - (T_j - T_amb)/R_j, time constant
                                 R_j C_j = 300 s, starting cold at T_amb = 20 °C; the viscous magnitude of
                                 every gear model follows the lubricant viscosity, c_v(T) = c_v(T_ref)
                                 exp(beta (1/T - 1/T_ref)), beta = 3000 K, T_ref = 20 °C (thesis 3.66,
                                 3.67; the bearing's limiting shear T_vl is left constant, "its
                                 temperature dependency is small"). VALUE: steady temperature rise [K] of
                                 a joint sliding alone at 1 rad/s (sets R_j from that joint's friction
                                 power; C_j = 300 s / R_j). Model c warms with joint 6.
``load_friction``      3.0       worm-gear wrist (models a and c, thesis 4.4.4): the asperity torque grows
                                 with the torque the worm transmits, T_aBL (1 + k |tau_w| / T_max), tau_w =
                                 n_i K_i i_i the output torque of motor 5 (a) or 6 (c) from the actual
                                 current. VALUE: k [-] (3: doubled at a third of the maximum torque).
``coulomb``            0.01      an extra Coulomb level per joint, T_c = VALUE x T_max_j [N·m], added to the
                                 asperity level of the joint's own model (1-4, a, b) so that the LuGre
                                 bristles smooth its sign (thesis 3.70): a constant offset at every speed.
``presliding_stiffness`` 0.25    the bristle stiffness c0 of every model is VALUE x the config's (3.70,
                                 3.78): the torque rises over a longer displacement after a reversal.
``elasticity``         10 Hz     joints 2 and 3 elastic, two-mass: the rotor n² J^(m) with the motor
                                 torque and the joint friction, a spring k_j and light damping (2 %) to the
                                 link. VALUE: the lowest locked-rotor natural frequency of the arm in the
                                 candle pose [Hz] (k2/k3 in the ratio of the link inertias); the resolver
                                 measures the motor side.
``payload_error``      0.10      the laser head is (1 + VALUE) times as heavy as modelled (same shape:
                                 mass, first moment and inertia scaled): gravity torques change in
                                 proportion.
``motor_constant``     -0.05     motor 2's actual torque constant is (1 + VALUE) K_2: the torque computed
                                 from the measured current with the nominal K_2 is off by 1/(1 + VALUE).
``ripple``             0.2       transmission ripple: each motor i adds A_i sin(3 phi_i + psi_i) [N·m]
                                 (3 periods per motor revolution, fixed phases psi_i = 0.7 i), A_i =
                                 VALUE x T_aBL of joint i's own model / n_i, acting through T^T on the
                                 joints (thesis 2.3 drive chain).
=====================  ========  ==========================================================================

Where they act in the engine: ``thermal``, ``load_friction`` and ``coulomb`` change the friction
block's magnitudes between steps (the hook binds to the loop: exact for the LuGre/arctan
friction, no stiff explicit torque); ``ripple`` is an extra joint torque of the link angles
(with ``elasticity`` on, joints 2 and 3's ripple phase then lags the motor by the transmission's
~1e-3 rad deflection, and the thermal state uses the friction torque times the link velocity);
``presliding_stiffness`` and ``elasticity`` are simulation settings (c0; the engine's elastic
transmissions); ``payload_error`` and ``motor_constant`` change the plant robot.

The sensors (resolver and DAC quantisation, current noise) are the engine's
(:func:`rx90.model.closed_loop.simulate`, config ``sensors``), seeded.

Public API: ``EffectSpec``, ``CATALOGUE``, ``parse_effects(spec) -> dict``,
``VirtualRobot(truth, effects, *, thermal_time_constant=None)`` (``robot``, ``nominal``,
``simulate_kwargs``, ``hook``, ``temperatures_degC``, ``truth_record``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba
import numpy as np

from rx90.errors import Rx90Error
from rx90.model import closed_loop as cl
from rx90.model.robot import Robot
from rx90.virtual.truth import TruthPlant, build_truth_robot

N_JOINTS = 6
#: Ambient and reference temperature of the thermal effect [°C] (thermal off: the joints stay here).
AMBIENT_DEGC = 20.0
REFERENCE_DEGC = 20.0
#: Temperature-viscosity coefficient beta [K] (thesis 3.66): mineral gear oil, viscosity halves in ~15 K.
BETA_K = 3000.0
#: Thermal time constant R C [s] of a joint ("minutes").
THERMAL_TIME_CONSTANT_S = 300.0
#: The thermal state is integrated (exactly, with the mean power) every this many seconds.
THERMAL_UPDATE_S = 0.05
#: Resolution of the drives' temperature sensors [K].
TEMPERATURE_RESOLUTION_K = 0.1
RIPPLE_PERIODS_PER_REV = 3
RIPPLE_PHASE_STEP = 0.7
ELASTIC_JOINTS = (1, 2)  # 0-based: joints 2 and 3
ELASTIC_DAMPING_RATIO = 0.02
MOTOR_CONSTANT_JOINT = 1  # 0-based: motor 2


@dataclass(frozen=True)
class EffectSpec:
    """One hidden effect: name, default magnitude, its unit and what VALUE sets, the mechanism."""

    name: str
    default: float
    unit: str
    magnitude: str
    mechanism: str
    thesis: str

    def as_dict(self) -> dict:
        return {"name": self.name, "default": self.default, "unit": self.unit, "magnitude": self.magnitude,
                "mechanism": self.mechanism, "thesis": self.thesis}


CATALOGUE: dict[str, EffectSpec] = {spec.name: spec for spec in (
    EffectSpec("thermal", 20.0, "K", "steady temperature rise of a joint sliding alone at 1 rad/s",
               "per-joint thermal state warmed by the friction power (300 s time constant, starts cold at 20 °C); "
               "viscous friction c_v(T) = c_v(20 °C) exp(3000 K (1/T - 1/293.15 K))", "3.66, 3.67, 3.7"),
    EffectSpec("load_friction", 3.0, "-", "k in T_aBL (1 + k |tau_worm| / T_max)",
               "asperity friction of the wrist worm gears (models a, c) grows with the transmitted torque",
               "4.4.4"),
    EffectSpec("coulomb", 0.01, "x T_max", "extra Coulomb level per joint as a fraction of its maximum torque",
               "a constant extra Coulomb friction level per joint, sign smoothed by the LuGre bristles", "3.1, 3.70"),
    EffectSpec("presliding_stiffness", 0.25, "x c0", "factor on the configured LuGre bristle stiffness c0",
               "pre-sliding stiffness different from the model's", "3.70, 3.78, 3.8.3"),
    EffectSpec("elasticity", 10.0, "Hz", "lowest locked-rotor natural frequency of the arm (candle pose)",
               "joints 2 and 3 two-mass elastic (rotor - spring - link), 2 % damping; resolver on the motor side",
               "2.5, 5.3 (about 10 Hz)"),
    EffectSpec("payload_error", 0.10, "-", "relative error of the laser-head mass",
               "laser head heavier than modelled (same shape)", "4.4.4"),
    EffectSpec("motor_constant", -0.05, "-", "relative error of motor 2's torque constant",
               "actual K_2 = (1 + VALUE) K_2,nominal; torques from currents use the nominal value", "2.6, 4.4.4"),
    EffectSpec("ripple", 0.2, "x T_aBL", "ripple amplitude as a fraction of the joint's asperity torque",
               "transmission torque ripple, 3 periods per motor revolution", "2.3"),
)}


def parse_effects(spec) -> dict[str, float]:
    """Effects and magnitudes from ``"thermal,ripple=0.3"``, a list of such items, or a mapping.

    A name without a value gets its default; unknown names, repeated names and non-numeric or
    non-finite values raise :class:`Rx90Error` naming the item.
    """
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
    out: dict[str, float] = {}
    for name, value in items:
        if name not in CATALOGUE:
            raise Rx90Error(f"unknown effect {name!r}; known: {', '.join(CATALOGUE)}", field="effects")
        if name in out:
            raise Rx90Error(f"effect {name!r} given twice", field="effects")
        if value is None or value == "":
            magnitude = CATALOGUE[name].default
        else:
            try:
                magnitude = float(value)
            except (TypeError, ValueError):
                raise Rx90Error(f"effect {name}: magnitude must be a number, got {value!r}", field="effects") from None
        if not math.isfinite(magnitude):
            raise Rx90Error(f"effect {name}: magnitude must be finite, got {value!r}", field="effects")
        _check_magnitude(name, magnitude)
        out[name] = magnitude
    return out


def _check_magnitude(name: str, value: float) -> None:
    bad = {
        "thermal": value < 0,
        "load_friction": value < 0,
        "coulomb": value < 0 or value > 0.2,
        "presliding_stiffness": value <= 0,
        "elasticity": value <= 0.5 or value > 200.0,
        "payload_error": value <= -1.0,
        "motor_constant": value <= -0.5 or value >= 1.0,
        "ripple": value < 0 or value > 5.0,
    }[name]
    if bad:
        limits = {"thermal": ">= 0 K", "load_friction": ">= 0", "coulomb": "in [0, 0.2] x T_max",
                  "presliding_stiffness": "> 0", "elasticity": "in (0.5, 200] Hz", "payload_error": "> -1",
                  "motor_constant": "in (-0.5, 1)", "ripple": "in [0, 5] x T_aBL"}[name]
        raise Rx90Error(f"effect {name}: magnitude {value:g} out of range, expected {limits}", field="effects")


# --------------------------------------------------------------------------------------------
# numba kernels of the per-step work (called from the engine's hook; a few µs per step)


@numba.njit(cache=True)
def _ripple_torque(q, gear, amplitude, phase, periods, out):
    """Joint torque T^T tau_m of the motor-side ripple tau_m,i = A_i sin(p phi_i + psi_i), phi = T q."""
    n = q.shape[0]
    motor = np.empty(n)
    for i in range(n):
        phi = 0.0
        for j in range(n):
            phi += gear[i, j] * q[j]
        motor[i] = amplitude[i] * math.sin(periods * phi + phase[i])
    for j in range(n):
        total = 0.0
        for i in range(n):
            total += gear[i, j] * motor[i]
        out[j] = total
    return out


@numba.njit(cache=True)
def _accumulate_power(energy, friction_torque, qd, h):
    """Dissipated friction energy per joint [J]: += h T^(f)_j q̇_j."""
    for j in range(energy.shape[0]):
        energy[j] += h * friction_torque[j] * qd[j]


@numba.njit(cache=True)
def _load_levels(stribeck_row, models, nominal, current, gain, transmission, max_torque):
    """T_aBL of the worm models = nominal (1 + k |n_i K_i i_i| / T_max,i) (load-dependent asperities)."""
    for n in range(models.shape[0]):
        m = models[n]
        motor = transmission[n, 0]
        worm_torque = abs(transmission[n, 1] * current[int(motor)])
        stribeck_row[m] = nominal[n] * (1.0 + gain * worm_torque / max_torque[n])


# --------------------------------------------------------------------------------------------
# the virtual robot


def _model_joints(robot: Robot) -> np.ndarray:
    """Joint (0-based) each friction model's housing belongs to: its highest coupled joint."""
    C = np.asarray(robot.friction.coupling_matrix)
    return np.array([int(np.flatnonzero(C[m])[-1]) for m in range(C.shape[0])])


def _own_model(robot: Robot) -> np.ndarray:
    """Friction model (index) that is joint j's own: 1-4 -> 1-4, 5 -> a, 6 -> b (or model j)."""
    keys = list(robot.friction.model_keys)
    if robot.friction.coupled:
        return np.array([keys.index(k) for k in ("1", "2", "3", "4", "a", "b")])
    return np.arange(N_JOINTS)


def _asperity_magnitude(model) -> float:
    for name in ("T_aBL", "stribeck", "coulomb"):
        value = getattr(model, name, None)
        if value:
            return abs(float(value))
    return 0.0


def elastic_stiffness(robot: Robot, frequency_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and damping of joints 2 and 3 for a lowest locked-rotor frequency ``frequency_hz``.

    The rule of :meth:`rx90.model.robot.Robot.joint_elasticity` (k_j proportional to the link-side
    M_jj at the candle pose) on the truth robot, with 2 % damping.
    """
    return robot.joint_elasticity(frequency_hz, ELASTIC_JOINTS, ELASTIC_DAMPING_RATIO)


class EffectsHook:
    """The hidden effects that act inside the closed loop, as the engine's extra-torque block.

    ``bind`` (per simulation) sets the Coulomb levels and the present thermal viscosity factors in
    the friction block; ``torque`` is the ripple (None when off); ``advance`` (None when neither
    thermal nor load friction is on) integrates the friction power into the thermal state and
    updates the viscous magnitudes every ``THERMAL_UPDATE_S``, and sets the worm-gear asperity
    levels from the actual currents every step (one step of 250 µs behind, as the current is
    held over the step). The thermal state persists across simulations (one experiment).
    """

    def __init__(self, virtual: "VirtualRobot"):
        self.virtual = virtual
        robot = virtual.robot
        effects = virtual.effects
        self._n_models = len(robot.friction.model_keys)
        self.elapsed = 0.0  # experiment time [s] seen by the thermal state
        self.temperature_degC = np.full(N_JOINTS, AMBIENT_DEGC)
        self.log_t: list[float] = []
        self.log_temperature: list[np.ndarray] = []
        self.thermal = effects.get("thermal")
        self.load_gain = effects.get("load_friction")
        self.coulomb = effects.get("coulomb")
        self.ripple = effects.get("ripple")
        self._model_joint = _model_joints(robot)
        max_torque = robot.max_joint_torque
        if self.thermal is not None:
            self.time_constant = virtual.thermal_time_constant
            unit = np.zeros(N_JOINTS)
            power = np.empty(N_JOINTS)
            for j in range(N_JOINTS):
                unit[:] = 0.0
                unit[j] = 1.0
                power[j] = float(robot.friction.torque(unit)[j])  # friction power at 1 rad/s [W]
            self.resistance = np.where(power > 0, self.thermal / np.maximum(power, 1e-12), 0.0)  # [K/W]
            self.capacity = self.time_constant / np.maximum(self.resistance, 1e-12)  # [J/K]
            self._energy = np.zeros(N_JOINTS)
            self._since_update = 0.0
        if self.load_gain is not None:
            keys = list(robot.friction.model_keys)
            worms = [("a", 4), ("c", 5)] if robot.friction.coupled else [("5", 4), ("6", 5)]
            self._load_models = np.array([keys.index(k) for k, _ in worms], np.int64)
            self._load_transmission = np.array([[i, robot.gear_matrix[i, i] * robot.motor_constant[i]]
                                                for _, i in worms])
            self._load_max = np.array([max_torque[i] for _, i in worms], float)
        if self.ripple is not None:
            own = _own_model(robot)
            models = [robot.friction.models[robot.friction.model_keys[m]] for m in own]
            joint_amplitude = self.ripple * np.array([_asperity_magnitude(m) for m in models])
            self._ripple_amplitude = joint_amplitude / np.diag(robot.gear_matrix)
            self._ripple_phase = RIPPLE_PHASE_STEP * np.arange(N_JOINTS)
            self._gear = np.ascontiguousarray(robot.gear_matrix)
            self._out = np.zeros(N_JOINTS)
            self.torque = self._ripple
        else:
            self.torque = None
        self.advance = self._advance if (self.thermal is not None or self.load_gain is not None) else None

    # engine interface --------------------------------------------------------------------
    def bind(self, loop, bus) -> None:
        fr = loop.block_index("friction")
        self._params = loop.params[fr]
        self._nominal_viscous = self._params[cl.FR_VISC_MAG].copy()
        self._nominal_stribeck = self._params[cl.FR_STRIBECK].copy()
        self._friction_row = bus[loop.row("friction.friction_torque")]
        if self.coulomb is not None:
            robot = self.virtual.robot
            for j, m in enumerate(_own_model(robot)):
                level = self.coulomb * robot.max_joint_torque[j]
                self._params[cl.FR_LEVEL_POS, m] += level
                self._params[cl.FR_LEVEL_NEG, m] += level
        if self.load_gain is not None:
            self._current_row = bus[loop.row("amplifier.current")]
            self._load_nominal = self._nominal_stribeck[self._load_models].copy()
        if self.thermal is not None:
            self._viscous_kind = self._params[cl.FR_VISC_KIND].copy()
            self._apply_viscosity()
            self._record()

    def _ripple(self, t, q, qd):
        return _ripple_torque(q, self._gear, self._ripple_amplitude, self._ripple_phase,
                              float(RIPPLE_PERIODS_PER_REV), self._out)

    def _advance(self, t, h, q, qd):
        if self.load_gain is not None:
            _load_levels(self._params[cl.FR_STRIBECK], self._load_models, self._load_nominal, self._current_row,
                         self.load_gain, self._load_transmission, self._load_max)
        if self.thermal is not None:
            _accumulate_power(self._energy, self._friction_row, qd, h)
            self._since_update += h
            if self._since_update >= THERMAL_UPDATE_S - 1e-12:
                self._update_thermal()

    # thermal state -----------------------------------------------------------------------
    def _update_thermal(self) -> None:
        """Exact step of C dT/dt = P - (T - T_amb)/R over the interval with its mean power P."""
        dt = self._since_update
        power = self._energy / dt
        decay = math.exp(-dt / self.time_constant)
        steady = AMBIENT_DEGC + power * self.resistance
        self.temperature_degC = steady + (self.temperature_degC - steady) * decay
        self.elapsed += dt
        self._energy[:] = 0.0
        self._since_update = 0.0
        self._apply_viscosity()
        self._record()

    def _apply_viscosity(self) -> None:
        factor = self.viscosity_factors()
        for m in range(self._n_models):
            if self._viscous_kind[m] in (cl.VISCOUS_POWER, cl.VISCOUS_LINEAR):
                self._params[cl.FR_VISC_MAG, m] = self._nominal_viscous[m] * factor[self._model_joint[m]]

    def viscosity_factors(self) -> np.ndarray:
        """eta(T)/eta(T_ref) per joint, thesis (3.66)."""
        kelvin = self.temperature_degC + 273.15
        return np.exp(BETA_K * (1.0 / kelvin - 1.0 / (REFERENCE_DEGC + 273.15)))

    def _record(self) -> None:
        self.log_t.append(self.elapsed)
        self.log_temperature.append(self.temperature_degC.copy())

    def finish_run(self) -> None:
        """After a simulation: fold the unfinished interval into the thermal state."""
        if self.thermal is not None and self._since_update > 0:
            self._update_thermal()

    def temperature_history(self) -> tuple[np.ndarray, np.ndarray]:
        """(experiment time [s], temperatures (n, 6) [°C]) of the thermal state so far."""
        return np.asarray(self.log_t), np.asarray(self.log_temperature)


class VirtualRobot:
    """The truth plant with a set of hidden effects switched on: the robot the measurements come from.

    Parameters
    ----------
    truth:
        The truth plant (:func:`rx90.virtual.truth.truth_plant`).
    effects:
        Effect name -> magnitude (:func:`parse_effects`); empty: the truth plant alone.
    thermal_time_constant:
        Override the thermal time constant [s] (tests use short ones).

    Attributes: ``robot`` (the plant :func:`simulate` runs: truth parameters, plus a heavier head
    and other motor constants when those effects are on), ``nominal`` (the config's robot, whose
    motor constants convert measured currents), ``simulate_kwargs`` (pre-sliding stiffness,
    elastic joints), ``hook`` (:class:`EffectsHook` or None; one per experiment, stateful).
    """

    def __init__(self, truth: TruthPlant, effects: Mapping[str, float] | None = None, *,
                 thermal_time_constant: float | None = None):
        self.truth = truth
        self.nominal = truth.nominal
        self.effects = dict(parse_effects(effects or {}))
        self.thermal_time_constant = float(thermal_time_constant or THERMAL_TIME_CONSTANT_S)
        payload_factor = 1.0 + self.effects.get("payload_error", 0.0)
        constant_factors = np.ones(N_JOINTS)
        if "motor_constant" in self.effects:
            constant_factors[MOTOR_CONSTANT_JOINT] += self.effects["motor_constant"]
        if "payload_error" in self.effects or "motor_constant" in self.effects:
            self.robot = build_truth_robot(truth.nominal, payload_mass_factor=payload_factor,
                                           motor_constant_factors=constant_factors)
        else:
            self.robot = truth.robot
        self.simulate_kwargs: dict = {"lugre_stiffness": truth.presliding_stiffness
                                      * self.effects.get("presliding_stiffness", 1.0)}
        self.joint_stiffness = self.joint_damping = None
        if "elasticity" in self.effects:
            self.joint_stiffness, self.joint_damping = elastic_stiffness(self.robot, self.effects["elasticity"])
            self.simulate_kwargs.update(joint_stiffness=self.joint_stiffness, joint_damping=self.joint_damping)
        needs_hook = any(name in self.effects for name in ("thermal", "load_friction", "coulomb", "ripple"))
        self.hook = EffectsHook(self) if needs_hook else None

    @property
    def thermal(self) -> bool:
        return "thermal" in self.effects

    def temperatures_degC(self) -> np.ndarray:
        """Present joint temperatures [°C] (constant at the reference without the thermal effect)."""
        if self.hook is not None and self.hook.thermal is not None:
            return self.hook.temperature_degC.copy()
        return np.full(N_JOINTS, REFERENCE_DEGC)

    def truth_record(self) -> dict:
        """What the scoring tests may know: truth parameters, friction, effects and their settings."""
        robot = self.robot
        record = {
            "robot": robot.name,
            "effects": dict(self.effects),
            "parameters": dict(zip(robot.parameter_names, (float(v) for v in robot.parameters))),
            "parameters_without_effects": self.truth.parameters_by_name,
            "prior": dict(zip(self.nominal.parameter_names, (float(v) for v in self.nominal.p_prior))),
            "friction": {key: model.as_dict() for key, model in robot.friction.models.items()},
            "presliding_stiffness": [float(v) for v in self.simulate_kwargs["lugre_stiffness"]],
            "motor_constant": [float(v) for v in robot.motor_constant],
            "nominal_motor_constant": [float(v) for v in self.nominal.motor_constant],
            "payload": None if self.truth.payload is None else {
                "mass": self.truth.payload[0] * (1.0 + self.effects.get("payload_error", 0.0)),
                "com": list(self.truth.payload[1]), "inertia_com": [list(r) for r in self.truth.payload[2]]},
            "deviations": self.truth.deviations(),
            "temperature": {"ambient_degC": AMBIENT_DEGC, "reference_degC": REFERENCE_DEGC, "beta_K": BETA_K},
        }
        details = {}
        if self.hook is not None and self.hook.thermal is not None:
            details["thermal"] = {"time_constant_s": self.thermal_time_constant,
                                  "resistance_K_per_W": self.hook.resistance.tolist(),
                                  "capacity_J_per_K": self.hook.capacity.tolist(), "beta_K": BETA_K,
                                  "reference_degC": REFERENCE_DEGC, "ambient_degC": AMBIENT_DEGC,
                                  "final_temperature_degC": self.hook.temperature_degC.tolist()}
        if "load_friction" in self.effects:
            details["load_friction"] = {"gain": self.effects["load_friction"],
                                        "models": ["a", "c"] if robot.friction.coupled else ["5", "6"]}
        if "coulomb" in self.effects:
            details["coulomb"] = {"level_Nm": (self.effects["coulomb"] * robot.max_joint_torque).tolist()}
        if "elasticity" in self.effects:
            details["elasticity"] = {"stiffness_Nm_per_rad": self.joint_stiffness.tolist(),
                                     "damping_Nms_per_rad": self.joint_damping.tolist(),
                                     "damping_ratio": ELASTIC_DAMPING_RATIO}
        if "ripple" in self.effects:
            details["ripple"] = {"periods_per_motor_rev": RIPPLE_PERIODS_PER_REV,
                                 "motor_amplitude_Nm": self.hook._ripple_amplitude.tolist(),
                                 "phase_rad": self.hook._ripple_phase.tolist()}
        if "motor_constant" in self.effects:
            details["motor_constant"] = {"joint": MOTOR_CONSTANT_JOINT + 1,
                                         "factor": 1.0 + self.effects["motor_constant"]}
        record["effect_details"] = details
        return record


def effect_names() -> Sequence[str]:
    return tuple(CATALOGUE)
