""""This robot": one RX90B drawn around its data sheet (seeded), as a real arm differs from its config.

Everything here is read from the robot config (``rx90.config``) and then deviated with a fixed
robot seed (``ROBOT_SEED``: the same physical robot in every experiment; the experiment seed drives
noise and effect magnitudes). What is drawn (all normal draws truncated at 2.5 sigma):

=======================  =======================================================================
what                     this robot versus the data sheet (sources: :func:`draw_robot`)
=======================  =======================================================================
link lengths a, d        + N(0, 0.2 mm) each (calibration size)
twists alpha             + N(0, 0.02 deg) (axis parallelism)
joint offsets            + N(0, 0.03 deg) (zero-position calibration of the resolvers)
tool (focal point)       + N(0, 0.1 mm) per axis
main links 1-3           mass x (1 + N(0, 5 %)), com x (1 + N(0, 10 %)) + N(0, 10 mm),
                         principal moments x logU(0.8, 1.25), products +- 3 % of the smallest
wrist links 4-6          mass x (1 + N(0, 10 %)), com + N(0, 10 mm), moments x logU(0.5, 2)
laser head               mass as weighed x (1 + N(0, 2 %)); com + N(0, 10 mm); moments x logU(0.5, 2)
rotor inertias           x U(0.9, 1.6) (thesis 4.4.2: the factory values were underestimated)
motor constants          x (1 + N(0, 4 %)) (the cabinet converts with the nominal ones)
spring                   sigma0 x (1 + N(0, 10 %)), k_c x (1 + N(0, 6 %)), attachment points + N(0, 2 mm)
transmissions            every joint elastic: locked-link frequency f_j ~ U(60, 110) Hz, k_j = (2 pi f_j)²
                         M_jj with M at the stretched pose (q2 = 90 deg, the largest M_11), damping
                         ratio U(3 %, 8 %) (not the prior's rule k ~ M_jj at one frequency on joints
                         2, 3; the ``elasticity`` effect softens joints 1-3)
friction                 generalised Maxwell-slip (:mod:`rx90.virtual.gms`) per site 1-4, a, b, c:
                         static level W = T_aBL x logU(0.6, 1.8), residual r ~ U(3 %, 12 %), v_s =
                         qd_s x U(0.7, 1.4), delta ~ U(1.2, 2.2), pre-sliding stiffness = c0 x
                         U(0.6, 1.6) over 5 elements, lag C ~ U(150, 400) /s; viscous at 1 rad/s =
                         c_v x logU(0.6, 1.8) x the Vogel factor at this robot's lubricant temperature
                         U(18, 28) °C (gear: 10-30 % linear, power 1 - delta_v + U(-0.08, 0.08);
                         bearing: T_vl (same factors) tanh(v / (qd_l x U(0.8, 1.25)))); load gain
                         kappa ~ U(0.05, 0.2) (worm wrist a, c: U(0.3, 0.6)); asperity temperature
                         coefficient U(0.5, 3) x 1e-3 /K
cabinet                  drawn by tuning rules on this arm, never from the config's gains
                         (:func:`draw_cabinet`): velocity-loop bandwidth U(40, 90) Hz, position loop
                         U(3.5, 7) Hz, integral x U(4, 10) /s, filters logU over 0.1-2 ms, k_af off
                         the auto-tuned inertia by U(0.85, 1.15), current loop U(0.8, 2) kHz; from the
                         data sheet only rates, resolver counts, current limits and ADC, modes;
                         then the auto-tune's stability check on the two-mass joints lowers f_v
                         (kv x 0.9 steps) until GM >= 6 dB, PM >= 30 deg (:func:`commission_velocity_loop`)
=======================  =======================================================================

Public API: ``ROBOT_SEED``, ``ThisRobot`` (``arm``, ``sites``, ``site_kind``, ``motor_constant``,
``cabinet``, ``truth_parameters``, ``as_dict``), ``draw_robot(config, seed=ROBOT_SEED)``, ``draw_cabinet``,
``commission_velocity_loop``, ``velocity_loop_joints``, ``CHECK_POSES``,
``nominal_robot(config)`` (no deviations: the data sheet itself, for tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from rx90.config import RobotConfig
from rx90.errors import Rx90Error
from rx90.virtual.arm import ArmModel, ArmSpec, carried_link_parameters
from rx90.virtual.gms import N_ELEMENTS, REFERENCE_DEGC, VISCOUS_BEARING, VISCOUS_GEAR, GmsSite, vogel_factor

N_JOINTS = 6
ROBOT_SEED = 9017
LINK_PARAMETER_NAMES = ("m", "msx", "msy", "msz", "Jxx", "Jyy", "Jzz", "Jxy", "Jxz", "Jyz")
#: Worm-gear wrist sites (thesis 4.4.4): their slip limits grow more with the transmitted torque.
WORM_SITES = ("a", "c")


def _normal(rng, sigma, size=None, clip=2.5):
    return np.clip(rng.standard_normal(size), -clip, clip) * sigma


@dataclass(frozen=True)
class SiteMap:
    """Where friction site s acts: ``coordinate`` 'rotor' or 'joint', ``index`` (0-based), ``ratio``
    (joint-side displacement = coordinate / ratio), ``transmission`` (tendon whose torque loads it)."""

    key: str
    coordinate: str
    index: int
    ratio: float
    transmission: int
    kind: str


def site_map(config: RobotConfig) -> list[SiteMap]:
    """The friction sites of the config's models: 1..4 (and 5, 6 uncoupled) on rotors 1..6; the
    coupled wrist: a on rotor 5 (q5'), c on rotor 6 (q5' + q6' for n56 = n6, thesis 3.49), b the
    bearing on joint 6 (link side)."""
    keys = list(config.friction.models)
    n = np.asarray(config.drive.gear_ratio, float)
    out = []
    coupled = set(keys) == {"1", "2", "3", "4", "a", "b", "c"}
    for key in keys:
        kind = config.friction.models[key].kind
        if coupled and key == "a":
            out.append(SiteMap(key, "rotor", 4, n[4], 4, kind))
        elif coupled and key == "b":
            out.append(SiteMap(key, "joint", 5, 1.0, 5, kind))
        elif coupled and key == "c":
            out.append(SiteMap(key, "rotor", 5, n[5], 5, kind))
        elif key.isdigit() and 1 <= int(key) <= N_JOINTS:
            j = int(key) - 1
            out.append(SiteMap(key, "rotor", j, n[j], j, kind))
        else:
            raise Rx90Error(f"friction model {key!r}: the virtual robot knows models 1-6 or 1-4, a, b, c",
                            file=config.source, field="friction.models")
    return out


@dataclass(frozen=True)
class CabinetSettings:
    """The controller as this cabinet runs it (motor side, SI): gains, filter constants, rates, sensors."""

    kp: np.ndarray
    ki: np.ndarray
    kv: np.ndarray
    tau_in: np.ndarray
    tau_fb: np.ndarray
    tau_out: np.ndarray
    tau_ff: np.ndarray
    k_vf: np.ndarray
    k_af: np.ndarray
    feedforward: str
    following_error_limit: np.ndarray
    setpoint_rate_hz: float
    position_rate_hz: float
    velocity_rate_hz: float
    current_bandwidth_hz: np.ndarray
    max_current: np.ndarray
    resolver_counts_per_rev: int
    current_lsb: np.ndarray
    current_noise_std: np.ndarray

    def as_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}


def cabinet_from_config(config: RobotConfig) -> CabinetSettings:
    """The config's controller as it stands (the nominal robot, tests); a drawn robot's cabinet is
    :func:`draw_cabinet`'s, which never reads these gains and filters."""
    c, s = config.controller, config.sensors

    def six(v):
        return np.broadcast_to(np.asarray(v, float), (N_JOINTS,)).copy()

    return CabinetSettings(
        kp=six(c.kp), ki=six(c.ki), kv=six(c.kv), tau_in=six(c.tau_in), tau_fb=six(c.tau_fb), tau_out=six(c.tau_out),
        tau_ff=six(c.tau_ff), k_vf=six(c.k_vf), k_af=six(c.k_af), feedforward=c.acceleration_feedforward,
        following_error_limit=six(c.following_error_limit), setpoint_rate_hz=float(c.setpoint_rate_hz),
        position_rate_hz=float(c.position_rate_hz), velocity_rate_hz=float(c.velocity_rate_hz),
        current_bandwidth_hz=np.full(N_JOINTS, 1300.0),
        max_current=six(config.drive.max_current), resolver_counts_per_rev=int(s.resolver_counts_per_rev),
        current_lsb=six(s.current_lsb), current_noise_std=six(s.current_noise_std))


def _draw_site(cfg_model, rng, presliding_stiffness: float, max_torque: float, worm: bool,
               spread=(0.85, 1.2), operating_degC: float = REFERENCE_DEGC) -> GmsSite:
    """One GMS site around a config friction model (gear, bearing or classic): static level and viscous
    terms each x logU(``spread``), the viscous ones then at ``operating_degC`` (Vogel law)."""
    kind = cfg_model.kind
    if kind == "classic":
        level = float(cfg_model.coulomb + cfg_model.stribeck)
        residual = float(cfg_model.coulomb / level) if level > 0 else 1.0
        v_s = float(cfg_model.qd_s)
        viscous_1 = float(cfg_model.viscous)
    else:
        level = float(cfg_model.T_aBL)
        residual = float(rng.uniform(0.03, 0.12))
        v_s = float(cfg_model.qd_s)
        viscous_1 = float(cfg_model.c_v) if kind == "gear" else float(cfg_model.T_vl)
    W = level * _log_uniform(rng, *spread)
    K = presliding_stiffness * rng.uniform(0.6, 1.6)
    # elements break at displacements spread over a decade around W / K; limits by a Dirichlet draw
    share = rng.dirichlet(np.full(N_ELEMENTS, 3.0))
    reach = np.geomspace(0.25, 3.0, N_ELEMENTS) * rng.uniform(0.85, 1.15, N_ELEMENTS)
    limit = W * share
    stiffness = limit / reach
    stiffness *= K / stiffness.sum()
    visc = viscous_1 * _log_uniform(rng, *spread) * vogel_factor(operating_degC)
    if kind == "bearing":
        v_l = float(cfg_model.qd_l) * rng.uniform(0.8, 1.25)
        viscous = (visc / math.tanh(1.0 / v_l), v_l, 0.0)
        viscous_kind = VISCOUS_BEARING
    else:
        linear = rng.uniform(0.1, 0.3) if kind == "gear" else 1.0
        power = (1.0 - float(cfg_model.delta_v) + rng.uniform(-0.08, 0.08)) if kind == "gear" else 1.0
        viscous = (visc * linear, visc * (1.0 - linear), float(power))
        viscous_kind = VISCOUS_GEAR
    return GmsSite(stiffness=stiffness, limit=limit, residual=residual,
                   stribeck_velocity=v_s * rng.uniform(0.7, 1.4), stribeck_power=float(rng.uniform(1.2, 2.2)),
                   lag_rate=float(rng.uniform(150.0, 400.0)), viscous_kind=viscous_kind, viscous=viscous,
                   load_gain=float(rng.uniform(0.3, 0.6) if worm else rng.uniform(0.05, 0.2)),
                   max_torque=float(max_torque), asperity_temperature=float(rng.uniform(0.5e-3, 3e-3)))


def link_mass_matrix(arm: ArmSpec, q=None) -> np.ndarray:
    """Link-side mass matrix (no rotors) of the rigid arm at q (default the candle) [kg m²]."""
    rigid = ArmModel.build(arm, rotors=False, spring=False)
    rigid.set_state(np.zeros(N_JOINTS) if q is None else q)
    M = np.zeros((rigid.model.nv, rigid.model.nv))
    mujoco.mj_fullM(rigid.model, rigid.data, M)
    return M[np.ix_(rigid.qd_adr, rigid.qd_adr)]


#: Pose at which the transmissions' locked-link frequencies are defined: the arm stretched forward.
STRETCHED_POSE = np.array([0.0, 0.5 * math.pi, 0.0, 0.0, 0.0, 0.0])


def transmission_from_frequencies(arm: ArmSpec, frequency_hz, damping_ratio) -> tuple[np.ndarray, np.ndarray]:
    """k_j = (2 pi f_j)² M_jj and d_j = 2 zeta_j sqrt(k_j M_jj), M the link-side mass matrix at the
    stretched pose (where joint 1 carries the most inertia)."""
    M = np.diag(link_mass_matrix(arm, STRETCHED_POSE))
    k = (2.0 * math.pi * np.asarray(frequency_hz, float)) ** 2 * M
    return k, 2.0 * np.asarray(damping_ratio, float) * np.sqrt(k * M)


@dataclass
class ThisRobot:
    """A drawn robot: its arm (ArmSpec), friction sites, motor constants, cabinet, and the draws."""

    config: RobotConfig
    arm: ArmSpec
    sites: list[GmsSite]
    site_maps: list[SiteMap]
    motor_constant: np.ndarray
    cabinet: CabinetSettings
    seed: int
    draws: dict = field(default_factory=dict)

    @property
    def gear_matrix(self) -> np.ndarray:
        T = np.diag(self.arm.gear_ratio)
        T[5, 4] = self.arm.n56
        return T

    def parameter_names(self) -> list[str]:
        """The model's parameter order (DESIGN.md, thesis 4.20-4.30): links, Jm, spring, friction."""
        names = [f"{n}{k}" for k in range(1, N_JOINTS + 1) for n in LINK_PARAMETER_NAMES]
        names += [f"Jm{k}" for k in range(1, N_JOINTS + 1)]
        if self.arm.spring is not None:
            names += ["sigma0", "k_c"]
        for index, s in enumerate(self.site_maps, start=1):
            suffix = f"_{index}" if s.key.isdigit() else f"_{index}({s.key})"
            if s.kind == "gear":
                names += [f"T_aBL{suffix}", f"c_v{suffix}"]
            elif s.kind == "bearing":
                names += [f"T_aBL{suffix}", f"T_vl{suffix}"]
        return names

    def equivalent_friction(self) -> dict[str, dict]:
        """Per site, the model's sliding law (thesis 3.48/3.50, the config's nonlinear parameters) fitted
        by least squares to this robot's steady GMS curve on 0.002-4 rad/s: the magnitudes a perfect
        identification of the model's form could find. Scoring only; the plant never uses them."""
        v = np.geomspace(2e-3, 4.0, 60)
        out = {}
        for site, where in zip(self.sites, self.site_maps):
            cfg = self.config.friction.models[where.key]
            target = site.steady_torque(v)
            if where.kind == "gear":
                columns = np.column_stack([np.exp(-(v / cfg.qd_s) ** cfg.delta_a), v ** (1.0 - cfg.delta_v)])
                names = ("T_aBL", "c_v")
            elif where.kind == "bearing":
                columns = np.column_stack([np.exp(-(v / cfg.qd_s) ** cfg.delta_a), -np.expm1(-v / cfg.qd_l)])
                names = ("T_aBL", "T_vl")
            else:
                continue
            weights = 1.0 / np.maximum(np.abs(target), 1e-9)  # relative error, as the log fit of thesis 3.6
            values, *_ = np.linalg.lstsq(columns * weights[:, None], target * weights, rcond=None)
            out[where.key] = dict(zip(names, (float(x) for x in values)))
        return out

    def truth_parameters(self, payload_mass_factor: float = 1.0) -> dict[str, float]:
        """The true parameter vector by name (model order): the carried link parameters in this robot's
        joint frames (which differ from the model's by the drawn tenths of mm / hundredths of a
        degree), the rotor inertias, the spring, the model-form friction equivalent."""
        arm = self.arm
        if payload_mass_factor != 1.0 and arm.head is not None:
            m, c, J = arm.head
            arm = arm.with_(head=(m * payload_mass_factor, c, J * payload_mass_factor))
        values = list(carried_link_parameters(arm)) + list(arm.rotor_inertia)
        if arm.spring is not None:
            values += [arm.spring["sigma0"], arm.spring["stiffness"]]
        friction = self.equivalent_friction()
        for where in self.site_maps:
            if where.key in friction:
                values += list(friction[where.key].values())
        names = self.parameter_names()
        return dict(zip(names, (float(x) for x in values)))

    def as_dict(self) -> dict:
        a = self.arm
        return {
            "robot_seed": self.seed,
            "kinematics": {"alpha_rad": a.alpha.tolist(), "a_m": a.a.tolist(), "d_m": a.d.tolist(),
                           "theta_offset_rad": a.theta_offset.tolist()},
            "links": [{"mass": float(a.link_mass[j]), "com": a.link_com[j].tolist(),
                       "inertia_com": a.link_inertia[j].tolist()} for j in range(N_JOINTS)],
            "head": None if a.head is None else {"mass": a.head[0], "com": list(a.head[1]),
                                                 "inertia_com": np.asarray(a.head[2]).tolist()},
            "rotor_inertia": a.rotor_inertia.tolist(),
            "motor_constant": self.motor_constant.tolist(),
            "transmission_stiffness_Nm_per_rad": a.transmission_stiffness.tolist(),
            "transmission_damping_Nms_per_rad": a.transmission_damping.tolist(),
            "spring": None if a.spring is None else {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                                     for k, v in a.spring.items()},
            "friction_sites": {w.key: {"acts_on": f"{w.coordinate}{w.index + 1}", **s.as_dict()}
                               for s, w in zip(self.sites, self.site_maps)},
            "cabinet": self.cabinet.as_dict(),
            "draws": self.draws,
        }


def nominal_robot(config: RobotConfig) -> ThisRobot:
    """The data sheet itself (no deviations; transmissions at 60 Hz, 5 %; GMS at the config's levels)."""
    arm = ArmSpec.from_config(config)
    k, d = transmission_from_frequencies(arm, np.full(N_JOINTS, 60.0), np.full(N_JOINTS, 0.05))
    arm = arm.with_(transmission_stiffness=k, transmission_damping=d)
    rng = np.random.default_rng(0)
    maps = site_map(config)
    stiffness = _presliding(config, maps)
    sites = [_draw_site(config.friction.models[m.key], rng, stiffness[i], _site_tmax(config, m), m.key in WORM_SITES)
             for i, m in enumerate(maps)]
    return ThisRobot(config, arm, sites, maps, np.asarray(config.drive.motor_constant, float),
                     cabinet_from_config(config), seed=-1)


def _presliding(config: RobotConfig, maps) -> np.ndarray:
    c0 = np.asarray(config.friction.presliding.stiffness, float).reshape(-1)
    return np.resize(c0, len(maps))


def _site_tmax(config: RobotConfig, where: SiteMap) -> float:
    return float(config.drive.max_joint_torque[where.index])


def _log_uniform(rng, low: float, high: float, size=None):
    """exp(U(ln low, ln high)): a factor as likely halved as doubled (x0.5-2 is symmetric in log)."""
    return np.exp(rng.uniform(math.log(low), math.log(high), size))


def _drawn_inertia(rng, J: np.ndarray, low: float, high: float, joint: int) -> np.ndarray:
    """J's principal moments x logU(low, high) each, products +- 3 % of the smallest, physical."""
    moments, axes = np.linalg.eigh(J)
    for _ in range(50):
        drawn = moments * _log_uniform(rng, low, high, 3)
        Jn = axes @ np.diag(drawn) @ axes.T
        products = _normal(rng, 0.03 * drawn.min(), 3)
        Jn = Jn + np.array([[0, products[0], products[1]], [products[0], 0, products[2]], [products[1], products[2], 0]])
        ev = np.linalg.eigvalsh(Jn)
        if ev[0] > 0 and ev[0] + ev[1] >= ev[2]:
            return Jn
    raise Rx90Error(f"link {joint + 1}: could not draw a physical inertia around the config's")


#: Pose at which the cabinet's commissioning auto-tune measures each drive's load inertia: between the
#: candle and the stretched arm (q2 = 45 deg), so joint 1's inertia is neither its smallest nor largest.
COMMISSIONING_POSE = np.array([0.0, 0.25 * math.pi, 0.0, 0.0, 0.0, 0.0])


def draw_cabinet(config: RobotConfig, arm: ArmSpec, rng, motor_constant=None, *, commission: bool = True) -> CabinetSettings:
    """The cabinet as the maker tuned it on this arm, drawn WITHOUT reading the config's gains or filters.

    From the data sheet the plant takes only what a data sheet states: the loop rates, the resolver
    counts, the current limits and ADC, the feed-forward mode and the following-error limits (safety
    settings the user sets). The rest follows a servo drive's commissioning (tuning rules, with this
    arm's own inertia as an auto-tune measures it at :data:`COMMISSIONING_POSE`):

    * velocity loop (P, A·s/rad motor side): kv = 2 pi f_v J / k_m with the bandwidth f_v ~ U(40, 90) Hz
      (servo practice: a velocity loop 5-20x faster than the position loop, below the current loop and
      the transmission modes) and J = rotor + M_jj / n² the auto-tuned inertia, k_m the motor's rating;
    * position loop (PI on the motor angle): kp = 2 pi f_p, f_p ~ U(3.5, 7) Hz (below the arm's lowest
      ~10 Hz mode, thesis 5.4.1), integral ki = kp x U(4, 10) /s;
    * velocity and feedback filters: tau_in ~ logU(0.25, 1) ms, tau_fb and tau_out ~ logU(0.1, 0.5) ms
      (one to four velocity-loop periods: resolver-to-digital smoothing), the acceleration
      feed-forward's tau_ff ~ logU(0.5, 2) ms;
    * acceleration feed-forward k_af = J / k_m x U(0.85, 1.15) (the auto-tune's inertia, off by its
      own error), the viscous feed-forward k_vf as configured (a mode: 0 = off);
    * current loop bandwidth U(0.8, 2) kHz (PWM drives of this size);
    * then the auto-tune's stability check on the arm (``commission``, :func:`commission_velocity_loop`):
      a velocity loop tuned on the rigid J drives the rotor alone above the transmission's mode, where
      its crossover is about f_v J / J_R (up to ~400 Hz) and the filters' and sampling's lag leave no
      margin (robots 101-103: limit cycles of joint 2 at 270-360 Hz). Each joint's loop is checked on
      its two-mass joint (:mod:`rx90.virtual.commissioning`, the kernel's own discrete loop, with the
      true motor constant ``motor_constant`` when given) and kv lowered by x0.9 until gain margin
      >= 6 dB and phase margin >= 30 deg hold; a loop that holds them already stays as drawn.
    """
    c, s = config.controller, config.sensors

    def six(v):
        return np.broadcast_to(np.asarray(v, float), (N_JOINTS,)).copy()

    n = np.asarray(arm.gear_ratio, float)
    k_m = np.asarray(config.drive.motor_constant, float)
    M = np.diag(link_mass_matrix(arm, COMMISSIONING_POSE))
    n_load = n.copy()
    J = np.asarray(arm.rotor_inertia, float) + M / n_load**2
    f_v = rng.uniform(40.0, 90.0, N_JOINTS)
    kp = 2.0 * math.pi * rng.uniform(3.5, 7.0, N_JOINTS)
    ki = kp * rng.uniform(4.0, 10.0, N_JOINTS)
    cabinet = CabinetSettings(
        kp=kp, ki=ki, kv=2.0 * math.pi * f_v * J / k_m,
        tau_in=_log_uniform(rng, 2.5e-4, 1e-3, N_JOINTS), tau_fb=_log_uniform(rng, 1e-4, 5e-4, N_JOINTS),
        tau_out=_log_uniform(rng, 1e-4, 5e-4, N_JOINTS), tau_ff=_log_uniform(rng, 5e-4, 2e-3, N_JOINTS),
        k_vf=six(c.k_vf), k_af=J / k_m * rng.uniform(0.85, 1.15, N_JOINTS), feedforward=c.acceleration_feedforward,
        following_error_limit=six(c.following_error_limit), setpoint_rate_hz=float(c.setpoint_rate_hz),
        position_rate_hz=float(c.position_rate_hz), velocity_rate_hz=float(c.velocity_rate_hz),
        current_bandwidth_hz=rng.uniform(800.0, 2000.0, N_JOINTS),
        max_current=six(config.drive.max_current), resolver_counts_per_rev=int(s.resolver_counts_per_rev),
        current_lsb=six(s.current_lsb), current_noise_std=six(s.current_noise_std))
    if not commission:
        return cabinet
    return commission_velocity_loop(cabinet, arm, k_m if motor_constant is None else motor_constant)[0]


#: The poses the auto-tune checks its velocity loop at: where it measures the inertia
#: (:data:`COMMISSIONING_POSE`) and the stretched pose (the largest link inertias of joint 1, the
#: lowest transmission modes: the most compliant pose); the worse margin of the two counts. The check
#: is on the arm as built: with the ``elasticity`` effect (rx90.virtual.hidden.apply_effects) the soft
#: transmissions are this robot's, and the cabinet is commissioned on them from the drawn kv.
CHECK_POSES = (COMMISSIONING_POSE, STRETCHED_POSE)
#: The auto-tune's step when a margin fails: kv (so f_v) x 0.9, at most 40 steps (f_v x 0.015).
COMMISSIONING_STEP, COMMISSIONING_MAX_STEPS = 0.9, 40


def velocity_loop_joints(cabinet: CabinetSettings, arm: ArmSpec, motor_constant, pose) -> list:
    """Each joint's velocity loop as :class:`rx90.virtual.commissioning.LoopJoint` on this arm at ``pose``:
    rotor J_R, link M_jj / n², the transmission's k / n² and d / n² (gear coupling n56 left out)."""
    from rx90.virtual.commissioning import LoopJoint

    n = np.asarray(arm.gear_ratio, float)
    M = np.diag(link_mass_matrix(arm, pose))
    h = 1.0 / cabinet.velocity_rate_hz
    return [LoopJoint(J_R=float(arm.rotor_inertia[j]), M_L=float(M[j] / n[j] ** 2),
                      k_s=float(arm.transmission_stiffness[j] / n[j] ** 2),
                      d_s=float(arm.transmission_damping[j] / n[j] ** 2), kv=float(cabinet.kv[j]),
                      k_t=float(np.asarray(motor_constant, float)[j]), tau_fb=float(cabinet.tau_fb[j]),
                      tau_out=float(cabinet.tau_out[j]), current_bandwidth_hz=float(cabinet.current_bandwidth_hz[j]),
                      h=h) for j in range(N_JOINTS)]


def commission_velocity_loop(cabinet: CabinetSettings, arm: ArmSpec, motor_constant) -> tuple[CabinetSettings, dict]:
    """The auto-tune's stability check on the arm as built: each joint's velocity loop on its two-mass
    joint (:mod:`rx90.virtual.commissioning`: this cabinet's filters, current loop, ZOH and one tick of
    computation delay), at every pose of :data:`CHECK_POSES`; where the margins
    (:data:`~rx90.virtual.commissioning.MARGIN_GM_DB`, :data:`~rx90.virtual.commissioning.MARGIN_PM_DEG`)
    or stability fail, kv (the bandwidth f_v) is lowered by :data:`COMMISSIONING_STEP` until they hold.
    A loop that holds them already is left as drawn. Returns the cabinet and, per joint, the factor on
    kv and the worst margins before and after."""
    from dataclasses import replace as _replace

    from rx90.virtual.commissioning import acceptable, margins

    kv = np.asarray(cabinet.kv, float).copy()
    factor = np.ones(N_JOINTS)
    before, after = [None] * N_JOINTS, [None] * N_JOINTS

    def worst(c, j):
        ms = [margins(velocity_loop_joints(c, arm, motor_constant, pose)[j]) for pose in CHECK_POSES]
        return {"gain_margin_dB": min(m["gain_margin_dB"] for m in ms),
                "phase_margin_deg": min(m["phase_margin_deg"] for m in ms),
                "crossover_hz": max(m["crossover_hz"] for m in ms), "radius": max(m["radius"] for m in ms),
                "damping": min(m["damping"] for m in ms)}

    for j in range(N_JOINTS):
        m = worst(cabinet, j)
        before[j] = m
        steps = 0
        while not acceptable(m) and steps < COMMISSIONING_MAX_STEPS:
            steps += 1
            factor[j] *= COMMISSIONING_STEP
            trial = kv.copy()
            trial[j] = cabinet.kv[j] * factor[j]
            m = worst(_replace(cabinet, kv=trial), j)
        if not acceptable(m):
            raise Rx90Error(f"the velocity loop of joint {j + 1} cannot be commissioned on this arm")
        kv[j] = cabinet.kv[j] * factor[j]
        after[j] = m
    return _replace(cabinet, kv=kv), {"kv_factor": factor.tolist(), "before": before, "after": after}


#: The robot's lubricant temperature in its cell at work [°C] (a robot warm from production, the
#: cell's season): U(18, 28); the plant's Vogel law (rx90.virtual.gms) scales its viscous terms by
#: about x1.1 at 18 °C to x0.67 at 28 °C (mineral gear oil halves its viscosity per ~15 K).
OPERATING_DEGC = (18.0, 28.0)


def draw_robot(config: RobotConfig, seed: int = ROBOT_SEED) -> ThisRobot:
    """This robot (module table), reproducible from ``seed``.

    The spreads and their sources (each a draw around the data sheet; normal draws truncated at 2.5 sigma):

    * kinematics: link lengths a, d + N(0, 0.2 mm), twists + N(0, 0.02 deg), joint zeros + N(0, 0.03
      deg), the tool's focal point + N(0, 0.1 mm) per axis. Calibration size: the deviations a
      kinematic calibration of a 6-axis arm typically finds are tenths of a millimetre and hundredths
      of a degree (Mooring, Roth & Driels, Fundamentals of manipulator calibration, 1991; an RX90's
      absolute accuracy uncalibrated is about 10x its +-0.02 mm repeatability). They live in this
      robot's ArmSpec (``arm``: a, d, alpha, theta_offset, T_flange_tool), the one description the
      plant's MuJoCo arm (its dynamics and ``tcp_poses``, the true focal point) is built from.
    * main links 1-3 (cast structure, CAD-modelled): mass x (1 + N(0, 5 %)), centre of mass x (1 +
      N(0, 10 %)) + N(0, 10 mm), principal moments x logU(0.8, 1.25): CAD omits cables, grease,
      paint and casting tolerances; identified inertias of industrial arms differ from CAD by 10-30 %.
    * wrist links 4-6 and the welding head: mass x (1 + N(0, 10 %)) (head as weighed, + N(0, 2 %)),
      centre of mass + N(0, 10 mm), principal moments x logU(0.5, 2): small bodies where the hose and
      cable package, the head's optics and its mount dominate and CAD misses them by up to 2x.
    * rotor inertias x U(0.9, 1.6): motor + brake + gear input stage; the thesis found the factory
      values underestimated (4.4.2).
    * motor constants x (1 + N(0, 4 %)): servo-motor data sheets give k_t within +-5-10 %.
    * spring: pre-stress sigma0 x (1 + N(0, 10 %)) (set by hand at assembly), rate k_c x (1 + N(0, 6 %)),
      attachment points + N(0, 2 mm).
    * transmissions: locked-link frequency U(60, 110) Hz at the stretched pose, damping U(3 %, 8 %).
    * friction (GMS per site, :func:`_draw_site`): static level and viscous terms each x logU(0.6,
      1.8) between units (as gear friction differs by +-30-50 % between units of one type), the
      viscous terms then at this robot's lubricant temperature (:data:`OPERATING_DEGC`, Vogel law),
      the asperity temperature coefficient U(0.5, 3) x 1e-3 /K (Bittencourt & Gunnarsson, Static
      friction in a robot joint: modeling and identification of load and temperature effects, J.
      Dyn. Syst. Meas. Control 2012: friction of one joint falling by tens of per cent with temperature).
    * the cabinet: :func:`draw_cabinet` (tuning rules on this arm; nothing read from the config's gains).
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 17]))
    base = ArmSpec.from_config(config)
    deg = math.pi / 180.0
    da, dd = _normal(rng, 2e-4, N_JOINTS), _normal(rng, 2e-4, N_JOINTS)
    dalpha, doffset = _normal(rng, 0.02 * deg, N_JOINTS), _normal(rng, 0.03 * deg, N_JOINTS)
    dtool = _normal(rng, 1e-4, 3)
    wrist = np.arange(N_JOINTS) >= 3
    mass = base.link_mass * (1.0 + np.where(wrist, _normal(rng, 0.10, N_JOINTS), _normal(rng, 0.05, N_JOINTS)))
    com = base.link_com * (1.0 + np.where(wrist[:, None], 0.0, _normal(rng, 0.10, (N_JOINTS, 3)))) \
        + _normal(rng, 0.010, (N_JOINTS, 3))
    inertia = np.array([_drawn_inertia(rng, base.link_inertia[j], *((0.5, 2.0) if wrist[j] else (0.8, 1.25)), j)
                        for j in range(N_JOINTS)])
    head = base.head
    if head is not None:
        m_h, c_h, J_h = head
        head = (m_h * (1.0 + _normal(rng, 0.02)), c_h + _normal(rng, 0.010, 3), _drawn_inertia(rng, J_h, 0.5, 2.0, 5))
    spring = None
    if base.spring is not None:
        s = dict(base.spring)
        s["sigma0"] = s["sigma0"] * (1.0 + _normal(rng, 0.10))
        s["stiffness"] = s["stiffness"] * (1.0 + _normal(rng, 0.06))
        s["point_link1"] = s["point_link1"] + _normal(rng, 0.002, 3)
        s["point_link2"] = s["point_link2"] + _normal(rng, 0.002, 3)
        if s["reference_length"] is None:
            s["reference_length"] = base.spring_rest_length()  # e_c = 0 where the data sheet says
        spring = s
    tool = base.T_flange_tool.copy()
    tool[:3, 3] += dtool
    arm = base.with_(a=base.a + da, d=base.d + dd, alpha=base.alpha + dalpha, theta_offset=base.theta_offset + doffset,
                     T_flange_tool=tool, link_mass=mass, link_com=com, link_inertia=inertia, head=head, spring=spring,
                     rotor_inertia=base.rotor_inertia * rng.uniform(0.9, 1.6, N_JOINTS))
    frequency = rng.uniform(60.0, 110.0, N_JOINTS)
    zeta = rng.uniform(0.03, 0.08, N_JOINTS)
    k, d = transmission_from_frequencies(arm, frequency, zeta)
    arm = arm.with_(transmission_stiffness=k, transmission_damping=d)
    maps = site_map(config)
    stiffness = _presliding(config, maps)
    operating = float(rng.uniform(*OPERATING_DEGC))
    sites = [_draw_site(config.friction.models[m.key], rng, stiffness[i], _site_tmax(config, m), m.key in WORM_SITES,
                        spread=(0.6, 1.8), operating_degC=operating)
             for i, m in enumerate(maps)]
    motor_constant = np.asarray(config.drive.motor_constant, float) * (1.0 + _normal(rng, 0.04, N_JOINTS))
    drawn = draw_cabinet(config, arm, rng, motor_constant, commission=False)
    cabinet, _ = commission_velocity_loop(drawn, arm, motor_constant)
    draws = {"transmission_frequency_hz": frequency.tolist(), "transmission_damping_ratio": zeta.tolist(),
             "delta_a_m": da.tolist(), "delta_d_m": dd.tolist(), "delta_alpha_rad": dalpha.tolist(),
             "delta_theta_offset_rad": doffset.tolist(), "delta_tool_m": dtool.tolist(),
             "operating_temperature_degC": operating, "cabinet_kv_drawn": drawn.kv.tolist()}
    return ThisRobot(config, arm, sites, maps, motor_constant, cabinet, int(seed), draws)
