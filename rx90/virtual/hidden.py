"""Hidden effects of the virtual robot as mechanisms of the plant, magnitudes drawn (seeded).

A name alone draws its magnitude around the default, ``default x U(0.6, 1.5)`` with the
robot seed (never a round value, never on a diagnosis grid; the same robot in every experiment);
``NAME=VALUE`` sets it exactly.
Each effect changes this robot (:mod:`rx90.virtual.robot`) before its plant is built
(:func:`apply_effects` -> :class:`PlantSetup`):

=========================  ========  =========================================================================
name                       default   mechanism (VALUE)
=========================  ========  =========================================================================
``thermal``                20 K      per-joint thermal node heated by the friction power of its sites,
                                     time constant U(200, 450) s, from 20 °C; viscous friction follows the
                                     Vogel law of :mod:`rx90.virtual.gms`, slip limits -0.1 %/K. VALUE: steady
                                     rise of a joint sliding alone at 1 rad/s [K]
``load_friction``          3.0       worm-gear wrist sites a, c: slip limits x (1 + VALUE (|tau_t|/T_max)^1.5)
``coulomb``                0.01      an extra plain Coulomb slip block per joint's own site, VALUE x T_max_j
``presliding_stiffness``   0.25      every site's pre-sliding (element) stiffness x VALUE
``elasticity``             10 Hz     joints 1, 2, 3 soft (their own ratios and 2-6 % damping): joint 1 at
                                     U(1.2, 1.6) x VALUE locked-link with the arm stretched, joints 2, 3 scaled
                                     so that the lowest locked-rotor frequency at the candle is VALUE [Hz];
                                     the cabinet is commissioned on these transmissions (the robot as
                                     built: kv from the drawn bandwidths, ``PlantSetup.cabinet``)
``payload_error``          0.10      laser head (1 + VALUE) x as heavy (mass, first moment, inertia)
``motor_constant``         -0.05     motor 2's torque constant x (1 + VALUE)
``ripple``                 0.2       gear-mesh ripple on every motor, 3 and 6 periods per motor revolution
                                     (second at 20-40 %), drawn phases; VALUE x site level / n_j [N·m]
``backlash``               3e-4 rad  outside the diagnosis catalogue: a dead zone of VALUE [rad, joint side]
                                     in joint 1's transmission
``cogging``                0.3       outside the catalogue: motor cogging at 36 periods per motor revolution on
                                     motors 1-3, VALUE x site level / n_j [N·m] (the ripple candidates'
                                     grid ends at 12 per motor revolution)
``gear_friction``          0.3       outside the catalogue: the slip limits of joints 1-3's own sites vary with
                                     the output position, x (1 + VALUE sin(k_j q_j + phase_j)), k_j drawn
                                     U(15, 25) periods per output revolution, phases drawn
=========================  ========  =========================================================================

``gear_friction`` is friction that depends on where the gear stands: the mesh friction of a gear
stage changes through each tooth's engagement (sliding speed, teeth in contact) and with the runout
of a stage's eccentric shaft; per output revolution that is the stage's tooth count or shaft turns,
15-25 here (Niemann & Winter, Maschinenelemente II, mesh-friction variation over the path of
contact). It has no candidate form in the diagnosis catalogue: it averages out over the excitation's
joint ranges (0.8-1.7 rad, 2-7 periods), so it is not a Coulomb or asymmetric level; at k_j/n_j <
0.25 periods per motor revolution it is off the ripple's grid (1-12 per motor revolution); it is odd
in the velocity, which the position-dependent torque (Legendre in q) is not. A once-per-revolution
runout would not do: over these ranges it is a level change and a trend, and a Coulomb candidate
describes its level.


Public API: ``EFFECTS`` (name -> (default, unit, what VALUE is, mechanism)), ``OUTSIDE_CATALOGUE``, ``draw_effects(spec,
seed) -> dict``, ``apply_effects(robot, effects) -> PlantSetup``, ``effect_details(setup)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from rx90.errors import Rx90Error
from rx90.virtual.arm import ArmSpec
from rx90.virtual.gms import GmsSite
from rx90.virtual.robot import STRETCHED_POSE, CabinetSettings, ThisRobot, commission_velocity_loop, link_mass_matrix

N_JOINTS = 6
DRAW_RANGE = (0.6, 1.5)
RIPPLE_ORDER = 3
COGGING_ORDER = 36
COGGING_MOTORS = (0, 1, 2)
BACKLASH_JOINT = 0
ELASTIC_JOINTS = (0, 1, 2)
MOTOR_CONSTANT_JOINT = 1

EFFECTS: dict[str, tuple[float, str, str, str]] = {
    "thermal": (20.0, "K", "steady temperature rise of a joint sliding alone at 1 rad/s",
                "thermal node per joint heated by friction power; Vogel viscosity law"),
    "load_friction": (3.0, "-", "kappa of the worm-gear slip limits (1 + kappa (|tau|/T_max)^1.5)",
                      "wrist worm gears (a, c): friction grows with the transmitted torque"),
    "coulomb": (0.01, "x T_max", "extra Coulomb level per joint as a fraction of its maximum torque",
                "a plain Coulomb slip block on each joint's own friction site"),
    "presliding_stiffness": (0.25, "x", "factor on every site's pre-sliding stiffness",
                             "softer (or stiffer) Maxwell-slip elements"),
    "elasticity": (10.0, "Hz", "lowest locked-rotor natural frequency at the candle pose",
                   "joints 1-3 elastic transmissions with their own stiffness ratios and damping"),
    "payload_error": (0.10, "-", "relative error of the laser-head mass", "laser head heavier than modelled"),
    "motor_constant": (-0.05, "-", "relative error of motor 2's torque constant",
                       "actual K_2 = (1 + VALUE) K_2; the cabinet converts with the nominal one"),
    "ripple": (0.2, "x level", "ripple amplitude as a fraction of the joint's static friction level",
               "gear-mesh ripple at 3 and 6 periods per motor revolution"),
    "backlash": (3e-4, "rad", "dead zone of joint 1's transmission (joint side)",
                 "gear backlash on joint 1 (no diagnosis candidate describes it)"),
    "cogging": (0.3, "x level", "cogging amplitude as a fraction of the joint's static friction level",
                "motor cogging at 36 periods per revolution on motors 1-3 (outside the ripple catalogue)"),
    "gear_friction": (0.3, "-", "relative amplitude of the mesh-position modulation of joints 1-3's slip limits",
                      "gear friction varying 15-25 times per output revolution on joints 1-3 (no diagnosis "
                      "candidate describes it)"),
}
#: hidden effects no diagnosis candidate describes (outside the catalogue by construction)
OUTSIDE_CATALOGUE = ("backlash", "cogging", "gear_friction")
MESH_JOINTS = (0, 1, 2)
MESH_ORDERS = (15.0, 25.0)


def draw_effects(spec, seed: int) -> dict[str, float]:
    """Magnitudes for the requested effects: given values as they are, names alone drawn around
    their defaults (x U(0.6, 1.5), seeded by ``seed`` and the effect's name)."""
    out = {}
    for name, value in dict(spec or {}).items():
        if name not in EFFECTS:  # parse_effects checks first; kept for direct callers
            raise Rx90Error(f"unknown hidden effect {name!r}; known: {', '.join(EFFECTS)}", field="effects")
        if value is None:
            key = int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), key]))
            value = EFFECTS[name][0] * float(rng.uniform(*DRAW_RANGE))
        out[name] = float(value)
    return out


@dataclass
class PlantSetup:
    """What the plant is built from: this robot with the effects applied, in the kernel's terms."""

    arm: ArmSpec
    sites: list[GmsSite]
    motor_constant: np.ndarray
    thermal_resistance: np.ndarray  # [K/W], 0: no thermal state
    thermal_capacity: np.ndarray  # [J/K]
    ripple: np.ndarray  # (4, 6): amplitude, phase, 2nd amplitude, 2nd phase (motor side)
    ripple_order: int
    cogging: np.ndarray  # (2, 6): amplitude, phase
    cogging_order: int
    backlash_gap: np.ndarray  # (6,) [rad]
    backlash_stiffness: np.ndarray  # (6,)
    backlash_joint: int
    coulomb_level: np.ndarray  # (sites,)
    details: dict = field(default_factory=dict)
    mesh_friction: np.ndarray | None = None  # (3, sites): amplitude, order per output revolution, phase
    cabinet: CabinetSettings | None = None  # the cabinet as commissioned on this arm (None: the robot's)


def _own_sites(robot: ThisRobot) -> list[int]:
    """Site index that is joint j's own (1-4, a, b on the coupled wrist), j = 0..5."""
    keys = [w.key for w in robot.site_maps]
    if set(keys) == {"1", "2", "3", "4", "a", "b", "c"}:
        return [keys.index(k) for k in ("1", "2", "3", "4", "a", "b")]
    return [keys.index(str(j + 1)) for j in range(N_JOINTS)]


def _lowest_locked_rotor_hz(arm: ArmSpec, stiffness: np.ndarray) -> float:
    M = link_mass_matrix(arm)
    omega2 = np.linalg.eigvals(np.linalg.solve(M, np.diag(stiffness))).real
    return float(np.sqrt(np.min(omega2)) / (2 * math.pi))


def apply_effects(robot: ThisRobot, effects: dict[str, float], seed: int = 0, *,
                  thermal_time_constant: float | None = None, test_mass: tuple | None = None) -> PlantSetup:
    """This robot with ``effects`` (name -> magnitude, :func:`draw_effects`) as a :class:`PlantSetup`.

    ``seed`` draws the effects' own ratios and phases; ``thermal_time_constant`` [s] replaces the
    drawn thermal time constants (tests); ``test_mass`` (mass [kg], com (3,) [m], inertia about it (3, 3)
    [kg m²], flange frame) is clamped to the head for this experiment (:meth:`ArmSpec.with_test_mass`)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 99]))
    arm = robot.arm
    sites = list(robot.sites)
    motor_constant = robot.motor_constant.copy()
    details: dict = {}
    zeros = np.zeros(N_JOINTS)
    setup = PlantSetup(arm=arm, sites=sites, motor_constant=motor_constant, thermal_resistance=zeros.copy(),
                       thermal_capacity=np.ones(N_JOINTS), ripple=np.zeros((4, N_JOINTS)), ripple_order=RIPPLE_ORDER,
                       cogging=np.zeros((2, N_JOINTS)), cogging_order=COGGING_ORDER, backlash_gap=zeros.copy(),
                       backlash_stiffness=zeros.copy(), backlash_joint=-1,
                       coulomb_level=np.zeros(len(sites)), details=details, mesh_friction=np.zeros((3, len(sites))))
    own = _own_sites(robot)
    n = arm.gear_ratio
    level = np.array([sites[s].static_torque for s in own])
    T_max = np.asarray(robot.config.drive.max_joint_torque, float)
    if "payload_error" in effects and arm.head is not None:
        m, c, J = arm.head
        f = 1.0 + effects["payload_error"]
        arm = arm.with_(head=(m * f, c, J * f))
        details["payload_error"] = {"head_mass_kg": m * f, "factor": f}
    if "motor_constant" in effects:
        motor_constant[MOTOR_CONSTANT_JOINT] *= 1.0 + effects["motor_constant"]
        details["motor_constant"] = {"joint": MOTOR_CONSTANT_JOINT + 1, "factor": 1.0 + effects["motor_constant"],
                                     "actual_Nm_per_A": float(motor_constant[MOTOR_CONSTANT_JOINT])}
    if "presliding_stiffness" in effects:
        f = effects["presliding_stiffness"]
        sites = [replace(s, stiffness=s.stiffness * f) for s in sites]
        details["presliding_stiffness"] = {"factor": f}
    if "load_friction" in effects:
        for s, where in enumerate(robot.site_maps):
            if where.key in ("a", "c"):
                sites[s] = replace(sites[s], load_gain=effects["load_friction"])
        details["load_friction"] = {"gain": effects["load_friction"], "sites": ["a", "c"], "law": "(|tau|/T_max)^1.5"}
    if "coulomb" in effects:
        for j, s in enumerate(own):
            setup.coulomb_level[s] = effects["coulomb"] * T_max[j]
        details["coulomb"] = {"level_Nm": (effects["coulomb"] * T_max).tolist()}
    if "elasticity" in effects:
        target = effects["elasticity"]
        M = np.diag(link_mass_matrix(arm))
        M_stretched = np.diag(link_mass_matrix(arm, STRETCHED_POSE))
        k = arm.transmission_stiffness.copy()
        k[0] = (2 * math.pi * target * rng.uniform(1.2, 1.6)) ** 2 * M_stretched[0]
        ratio3 = rng.uniform(1.05, 1.5)
        base = (2 * math.pi * target) ** 2
        for _ in range(40):
            k[1] = base * M[1]
            k[2] = base * ratio3**2 * M[2]
            lowest = _lowest_locked_rotor_hz(arm, k)
            if abs(lowest - target) < 1e-7 * target:
                break
            base *= (target / lowest) ** 2
        zeta = rng.uniform(0.02, 0.06, len(ELASTIC_JOINTS))
        d = arm.transmission_damping.copy()
        for i, j in enumerate(ELASTIC_JOINTS):
            d[j] = 2 * zeta[i] * math.sqrt(k[j] * M[j])
        arm = arm.with_(transmission_stiffness=k, transmission_damping=d)
        # the soft transmissions are this robot's as built: its cabinet was commissioned on them
        # (the auto-tune's stability check from the drawn bandwidths, robot.commission_velocity_loop)
        drawn = replace(robot.cabinet, kv=np.asarray(robot.draws.get("cabinet_kv_drawn", robot.cabinet.kv), float))
        setup.cabinet, commissioning = commission_velocity_loop(drawn, arm, robot.motor_constant)
        details["elasticity_commissioning"] = {"kv": setup.cabinet.kv.tolist(),
                                               "kv_factor": commissioning["kv_factor"]}
        details["elasticity"] = {"joints": [j + 1 for j in ELASTIC_JOINTS], "stiffness_Nm_per_rad": k.tolist(),
                                 "damping_Nms_per_rad": d.tolist(), "damping_ratios": zeta.tolist(),
                                 "lowest_locked_rotor_hz": _lowest_locked_rotor_hz(arm, k)}
    if "thermal" in effects:
        rise = effects["thermal"]
        power = np.zeros(N_JOINTS)
        for s, where in zip(sites, robot.site_maps):
            if where.coordinate == "joint" or where.key != "c":
                power[where.index] += float(s.steady_torque(1.0))
        tau = rng.uniform(200.0, 450.0, N_JOINTS)
        if thermal_time_constant is not None:
            tau = np.full(N_JOINTS, float(thermal_time_constant))
        R = np.where(power > 0, rise / np.maximum(power, 1e-12), 0.0)
        setup.thermal_resistance = R
        setup.thermal_capacity = np.where(R > 0, tau / np.maximum(R, 1e-12), 1.0)
        details["thermal"] = {"resistance_K_per_W": R.tolist(), "capacity_J_per_K": setup.thermal_capacity.tolist(),
                              "time_constant_s": tau.tolist(), "ambient_degC": 20.0}
    if "ripple" in effects:
        amplitude = effects["ripple"] * level / n
        second = rng.uniform(0.2, 0.4, N_JOINTS)
        setup.ripple = np.array([amplitude, rng.uniform(0, 2 * math.pi, N_JOINTS), amplitude * second,
                                 rng.uniform(0, 2 * math.pi, N_JOINTS)])
        details["ripple"] = {"orders_per_motor_rev": [RIPPLE_ORDER, 2 * RIPPLE_ORDER],
                             "motor_amplitude_Nm": setup.ripple[0].tolist(), "phase_rad": setup.ripple[1].tolist(),
                             "second_amplitude_Nm": setup.ripple[2].tolist(), "second_phase_rad": setup.ripple[3].tolist()}
    if "cogging" in effects:
        amplitude = np.zeros(N_JOINTS)
        for j in COGGING_MOTORS:
            amplitude[j] = effects["cogging"] * level[j] / n[j]
        setup.cogging = np.array([amplitude, rng.uniform(0, 2 * math.pi, N_JOINTS)])
        details["cogging"] = {"order_per_motor_rev": COGGING_ORDER, "motor_amplitude_Nm": amplitude.tolist(),
                              "phase_rad": setup.cogging[1].tolist(), "in_catalogue": False}
    if "gear_friction" in effects:
        orders = rng.uniform(*MESH_ORDERS, len(MESH_JOINTS))
        phases = rng.uniform(0.0, 2 * math.pi, len(MESH_JOINTS))
        for i, j in enumerate(MESH_JOINTS):
            setup.mesh_friction[:, own[j]] = (effects["gear_friction"], orders[i], phases[i])
        details["gear_friction"] = {"joints": [j + 1 for j in MESH_JOINTS], "amplitude": effects["gear_friction"],
                                    "orders_per_output_rev": orders.tolist(), "phase_rad": phases.tolist(),
                                    "in_catalogue": False}
    if "backlash" in effects:
        j = BACKLASH_JOINT
        setup.backlash_joint = j
        setup.backlash_gap[j] = effects["backlash"]
        setup.backlash_stiffness[j] = arm.transmission_stiffness[j]
        arm = arm.with_(backlash_joint=j)
        details["backlash"] = {"joint": j + 1, "gap_rad": effects["backlash"], "in_catalogue": False}
    if test_mass is not None:
        # a known mass clamped on for one experiment (thesis 4.4.4): not an effect (the engineer weighed
        # it) and added last, so the arm's stiffness draws and its commissioned cabinet stay the same
        arm = arm.with_test_mass(*test_mass)
    setup.arm = arm
    setup.sites = sites
    setup.motor_constant = motor_constant
    return setup
