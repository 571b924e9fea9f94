"""Candidate effects for ``rx90 diagnose``: identifiable augmentations of the robot model.

The library of candidate terms, separate from the selector (:mod:`rx90.model.diagnosis.selector`), in the
shape of pysindy's feature libraries: every term builds its column names and its columns from one
list of :class:`EffectColumn` (name + column function), so names and columns cannot drift apart.
Each term is an *engineer's approximation* that can be fitted to torque residuals, linear in its
magnitudes; the physical mechanism it stands for (thesis 3.7, 3.8, 4.4, 5.6) is in its
description. Nonlinear settings (a ripple order k, a resonance frequency, a pre-sliding length)
are fixed per term instance; the diagnosis searches them on a grid.

A term adds a joint-side torque to the model's inverse dynamics (sign: measured = model + term)::

    tau_effect(context, values) = columns(context) @ values        (N, 6) [N·m]

Every term is a pure function of an :class:`EffectContext` and its values, so an appended effect
can be evaluated anywhere the context can be built (``effect_context(robot, ...)``): inverse
dynamics along measured or simulated motion (validate), or along a reference trajectory as a
feed-forward-free extra torque (simulate). ``term_from_spec(term.spec())`` rebuilds a term from
its JSON description (stored in the params/1 metadata of an augmented model).

Catalogue (``CATALOGUE``; ``list_candidates()`` for ``rx90 diagnose --list``), joints 1-based::

    coulomb              T_c sgn_ε(q̇_j)                                            per joint
    asymmetric_friction  T_+ H(q̇_j) + T_- H(-q̇_j)                                  per joint
    viscous_drift        (b s + a) f_j(q̇),  s = (t - t0)/60 s or (T_j - T_ref)/10 K  per joint
    load_friction        (ΔT_a ĝ_k(w_k) + ΔT_c) s_k |τ_out,m|/T_max,m               worm motors 5, 6
    presliding           LuGre base model: A (φ_k - φ) g_j, c0 x k on a grid          per joint
                         switching base model: -A sgn(q̇_j) exp(-d_j/q_p), q_p on a grid
    elasticity           -(μ/ω²) d²/dt² H_ω[τ_link,j], f_n on a grid                 per joint
    payload              Φ_link6 Δp (m, msx, msy, msz, Jxx..Jyz of link 6)           all joints
    motor_constant       ε_m T^T e_m (T^-T τ_model)_m                                joints of motor m
    ripple               (a + a1 w + a2 w²) sin kφ_m + (b + ...) cos kφ_m, on        joints of motor m
                         T^T e_m / T_mm; φ = T q, w = k φ̇_m · 1 ms, k on a grid
    position_torque      Σ_i a_i P_i(x(q_j)), Legendre, degree on a grid, q_j's range per joint
                         (any spring or counterbalance)

with sgn_ε(q̇) the sign a friction level acts with: the base model's LuGre bristle factor φ of
joint j's own friction model (thesis 3.70; tanh(q̇/1e-3 rad/s) for a switching base model),
H(±q̇) = max(±sgn_ε q̇, 0), φ_k that factor with the bristle stiffness c0 x k, f_j the model's viscous
friction of joint j, ĝ_k the Stribeck shape of friction model k (its T_aBL column, thesis 4.26),
w_k = C_k q̇ its velocity (3.49), τ_out,m the worm's output torque T_mm (T^-T τ_model)_m, d_j the
travel since joint j's last velocity reversal, H_ω = ω²/(s² + 2ζωs + ω²), τ_link the torque the
transmission carries (RNEA arm + spring), Φ_link6 the link-6 columns of the regressor (4.29),
T the gear matrix (2.3), φ the motor angles. Each term also states the smallest magnitude worth
reporting (``minimum_magnitude``, ``RELEVANCE``).

Using an appended effect elsewhere (validate, simulate)::

    ctx = effect_context(robot, t=t, q=q, qd=qd, qdd=qdd)        # the base robot, no effects
    tau = robot.inverse_dynamics(q, qd, qdd) + appended_effect_torque(ctx, effects)

with ``effects`` = [(term, values)] from :func:`rx90.pipeline.diagnose.load_appended_effects`
(or ``term_from_spec`` on the params/1 metadata ``effects`` and the rows named ``term.names``).
Terms depend on the motion (and temperature/time for the drift), never on the measured torque,
so they can be evaluated along a simulated motion too (as an extra torque T^(x)); the elasticity
and pre-sliding terms need a time series (filters, reversals), the others are per sample.

Native form in the closed loop (``EffectTerm.native_friction``, ``native_friction_split``)::

    term (values)              friction block row change, model k = own_friction_model(C, j)   exact?
    coulomb T_c >= 0           level_pos[k] += T_c, level_neg[k] += T_c  (3.1 in 3.72a)        sliding: yes
    asymmetric T_+ >= 0        level_pos[k] += T_+                                             sliding: yes
    asymmetric T_- <= 0        level_neg[k] += -T_-                                            sliding: yes
    viscous_drift offset a     viscous magnitude of k times (1 + a)  (c_v, T_vl; 3.72b/c)      yes, if k alone acts on j
    anything else              none: the reference-timed disturbance (rx90.pipeline.simulate)

k is the friction model turning with joint j alone (C_k = e_j, thesis 3.49: RX90B models 1-4,
a, b); the simulation's pre-sliding (LuGre 3.70, arctan 3.69) then shapes the added level at
reversals, where the fitted column has sgn_ε(q̇) = tanh(q̇/1e-3 rad/s) — the two agree in
sliding and differ only within the pre-sliding range, which is the point: the level acts on the
simulated velocity, breaks away and sticks where the lagging joint does (the LuGre bristle
deflection c0 z = g grows with the level; c0 unchanged). The sign limits keep every level >= 0
(the block floors g at 1e-9 N·m, so a level pushed negative would not act as fitted): a negative
Coulomb level stays a disturbance. The viscous offset multiplies f_k exactly, but a f_j is that
change only when f_j = f_k (RX90B joints 1-4; joints 5, 6 also carry model c's viscous torque,
so there it stays a disturbance); the drift b needs time or temperature inside the loop and
stays a disturbance. Load friction (needs the transmitted torque), pre-sliding, elasticity,
payload, motor constant and ripple have no friction-block form.

Public API
----------
``EffectContext`` (fields documented on the class), ``effect_context(robot, *, t, q, qd, qdd, ...)``,
``EffectColumn``, ``EffectTerm`` (``kind``, ``description``, ``joints``, ``names``, ``columns``,
``torque``, ``spec``, ``summary``, ``minimum_magnitude``, ``group``, ``label``), the term classes
``CoulombFriction``, ``AsymmetricFriction``, ``ViscousDrift``, ``LoadFriction``,
``PreslidingStiffness``, ``JointElasticity``, ``PayloadChange``, ``MotorConstantError``,
``TransmissionRipple``, ``PositionTorque``; ``CATALOGUE`` (kind -> class), ``RELEVANCE``,
``term_from_spec(spec, gear_matrix)``, ``list_candidates()``, ``candidate_terms(context, ...)``
(the default search grid), ``appended_effect_torque(context, effects)``,
``effect_torque_along_motion(robot, effects, *, t, q, qd, qdd)`` (a planned motion: simulate),
``native_friction_split(effects, coupling)``, ``own_friction_model(coupling, joint)``,
``travel_since_reversal``, ``resonance_column``.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import math
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.closed_loop import FrictionChange

N_JOINTS = 6
#: Velocity scale of the smooth direction indicator sgn_ε(q̇) = tanh(q̇/ε) [rad/s].
DIRECTION_VELOCITY = 1e-3
#: Time scale of the viscous drift column [s] (magnitude: relative change of c_v per minute).
DRIFT_TIME_SCALE_S = 60.0
#: Temperature scale of the viscous drift column [K] (magnitude: relative change per 10 K).
DRIFT_TEMPERATURE_SCALE_K = 10.0
#: Logged temperatures must span at least this much to drive the drift column [K] (else: time).
MIN_TEMPERATURE_SPAN_K = 0.3
#: Default search grids of the nonlinear settings.
RIPPLE_ORDERS = tuple(range(1, 13))  # periods per motor revolution
RIPPLE_FILTER_TIME_S = 1e-3  # time scale of the ripple's filter columns [s]
PRESLIDING_LENGTHS = (1e-4, 3e-4, 1e-3, 3e-3)  # q_p [rad], joint side (switching base model)
PRESLIDING_FACTORS = (0.25, 0.5, 2.0, 4.0)  # c0 / c0_model (base model with LuGre pre-sliding)
ELASTICITY_FREQUENCIES_HZ = (5.0, 7.0, 10.0, 14.0, 20.0)
ELASTICITY_DAMPING = 0.1
#: Degree of the position-dependent torque's Legendre series, and the least travel [rad] of a joint
#: for the term to be a candidate (a joint that hardly moves cannot tell a function of q from a constant).
POSITION_DEGREE = 4
POSITION_DEGREES = (1, 2, 4)  # the search grid
POSITION_MIN_TRAVEL = 0.1
#: Relevance margins per kind (``minimum_magnitude``): fractions of T_max,j for torque levels,
#: else in the headline's own unit (see each term).
RELEVANCE: Mapping[str, float] = {
    "coulomb": 0.002, "asymmetric_friction": 0.01, "viscous_drift": 0.01, "load_friction": 0.005, "presliding": 0.005,
    "elasticity": 0.05, "payload": 0.1, "motor_constant": 0.02, "ripple": 0.001,
    "presliding_scale": 0.3, "position_torque": 0.02,
}
#: Wrist joints with worm gears (load-dependent friction, thesis 4.4.4, 5.6).
WORM_GEAR_JOINTS = (5, 6)


# --------------------------------------------------------------------------------------------
# context


@dataclasses.dataclass(frozen=True, eq=False)
class EffectContext:
    """Everything a candidate term may depend on, per sample; N samples, 6 joints, SI units.

    All model quantities are those of the *base* model (the robot without appended effects).

    Fields
    ------
    t : (N,) [s]
        Time of each sample (the measurement's own time base; repeats keep their times).
    segment : (N,) int
        Contiguous piece each sample belongs to (a measurement file or a repeat); filters and
        reversal detection restart at a new segment.
    q, qd, qdd : (N, 6) [rad, rad/s, rad/s²]
        Joint positions (smoothed, consistent with the derivatives), velocities, accelerations.
    q_measured : (N, 6) [rad]
        The measured joint angles (unsmoothed; motor angles for ripple come from them).
    qdd_wide : (N, 6) [rad/s²]
        Acceleration with a wider bandwidth than ``qdd`` (elastic ringing); equals ``qdd`` when
        nothing better is available.
    tau_model : (N, 6) [N·m]
        Base model joint-side motor torque T^(m) (inverse dynamics with sliding friction).
    tau_link : (N, 6) [N·m]
        Torque carried by the transmissions: rigid arm (RNEA, payload included) + spring.
    friction_asperity, friction_viscous : (N, 6) [N·m]
        The model's sliding friction split per joint into its signed asperity (Stribeck) part
        sgn(w) g(w) and its viscous part f(w) (thesis 3.72), mapped to the joints (Cᵀ).
    link6_columns : (N, 6, 10) [regressor units]
        Regressor columns of link 6's parameters m6, msx6, msy6, msz6, Jxx6 .. Jyz6 (thesis 4.29).
    mass_diagonal : (N, 6) [kg·m²]
        Diagonal of M^N(q) (arm + rotors).
    gear_matrix : (6, 6)
        T of thesis (2.3); motor angles φ = T q.
    max_joint_torque : (6,) [N·m]
    sample_rate_hz : float
    temperature : (N, 6) [°C] or None
        Logged drive temperatures, when the measurement has them.
    friction_coupling : (n_models, 6)
        C of the friction models (model velocities w = C q̇, thesis 3.49); identity if uncoupled.
    friction_columns : (N, 6, n_f) or None, friction_names : (n_f,)
        The regressor's friction columns (thesis 4.26-4.27) and their parameter names: the model's
        own friction magnitudes (the selector re-fits the asperity levels as nuisance parameters).
    presliding_own : (N, 6) or None
        The sign a missing friction level of each joint acts with: for a LuGre base model the
        derivative d(φ g)/dF of its own friction model's asperity torque with respect to a constant
        level F added to g (through the same bristles, thesis 3.70; :meth:`Robot.presliding_factor`);
        φ = T_asperity/g itself for the kinematic arctan model; None for a switching base model.
    presliding_delta : (N, 6, len(PRESLIDING_FACTORS)) or None [N·m]
        Change of that model's asperity torque (φ_k - φ) g when its bristle stiffness is c0 x k.
    presliding_stiffness : (6,) or None [N·m/rad]
        c0 of each joint's own friction model.
    level_response : (N, n_models) or None
        ``presliding_own`` for every friction model (coupled ones too): the response of model k's
        asperity torque to a level added to its g, d(φ_k g_k)/dF (LuGre), φ_k (arctan); None for a
        switching base model.
    asperity_shape : (N, n_models) or None
        ĝ_k(w_k) >= 0: model k's asperity level per unit of its T_aBL parameter (the Stribeck shape
        of its regressor column, thesis 4.26); None where the model has no such parameter set.
    """

    t: np.ndarray
    segment: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    q_measured: np.ndarray
    qdd_wide: np.ndarray
    tau_model: np.ndarray
    tau_link: np.ndarray
    friction_asperity: np.ndarray
    friction_viscous: np.ndarray
    link6_columns: np.ndarray
    mass_diagonal: np.ndarray
    gear_matrix: np.ndarray
    max_joint_torque: np.ndarray
    sample_rate_hz: float
    temperature: np.ndarray | None = None
    friction_coupling: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(N_JOINTS))
    friction_columns: np.ndarray | None = None
    friction_names: tuple[str, ...] = ()
    presliding_own: np.ndarray | None = None
    presliding_delta: np.ndarray | None = None
    presliding_stiffness: np.ndarray | None = None
    level_response: np.ndarray | None = None
    asperity_shape: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @functools.cached_property
    def motor_angle(self) -> np.ndarray:
        """φ = T q_measured [rad] per motor (thesis 2.3; motor 6 turns with n56 q5 + n6 q6)."""
        return self.q_measured @ self.gear_matrix.T

    @functools.cached_property
    def motor_velocity(self) -> np.ndarray:
        """φ̇ = T q̇ [rad/s] per motor."""
        return self.qd @ self.gear_matrix.T

    def subset(self, index: np.ndarray) -> "EffectContext":
        """The context restricted to samples ``index`` (a boolean mask or integer indices).

        Used by the selector for column evaluation on whole data only; terms whose columns need
        time filtering (elasticity) must be evaluated on the full context and then subset.
        """
        fields = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == self.n_samples \
                    and f.name not in ("gear_matrix", "max_joint_torque", "friction_coupling", "presliding_stiffness"):
                value = value[index]
            fields[f.name] = value
        return EffectContext(**fields)


def _as_2d(x, n: int | None = None, name: str = "array", width: int = N_JOINTS) -> np.ndarray:
    x = np.asarray(x, float)
    if x.ndim != 2 or x.shape[1] != width or (n is not None and x.shape[0] != n):
        raise Rx90Error(f"{name} must have shape (N, {width}), got {x.shape}", field=name)
    return x


def effect_context(robot, *, t, q, qd, qdd, segment=None, q_measured=None, qdd_wide=None, temperature=None,
                   sample_rate_hz: float | None = None, presliding=None,
                   presliding_at: Callable[..., np.ndarray] | None = None,
                   added_link6: np.ndarray | None = None) -> EffectContext:
    """Build the context of the base model ``robot`` (a :class:`~rx90.model.arm.robot.Robot`) along a motion.

    ``t`` (N,) [s]; ``q``, ``qd``, ``qdd`` (N, 6); ``segment`` (N,) ints (default one segment);
    ``q_measured`` defaults to ``q``, ``qdd_wide`` to ``qdd``; ``temperature`` (N, 6) [°C] or None;
    ``sample_rate_hz`` defaults to 1 / median(dt); ``presliding`` (N, n_models) is the pre-sliding
    factor of the model's friction along the motion (:meth:`Robot.presliding_factor`), None for
    the switching model; ``presliding_at(k, level_offset=None)`` gives it for the bristle
    stiffness c0 x k and levels g + offset (LuGre: for the friction-level and pre-sliding
    candidates; default: the kinematic φ itself). ``added_link6`` (N, 10): a known mass clamped to
    the flange in some samples (:func:`rx90.model.arm.robot.extra_mass_parameters`, the loaded log of
    thesis 4.4.4), link 6's parameter change per sample: the model of those samples is the arm with
    it (torque Y p + Y_6 Δp_6, transmitted torque and mass matrix likewise).
    """
    t = np.asarray(t, float).reshape(-1)
    n = t.shape[0]
    q, qd, qdd = (_as_2d(x, n, name) for x, name in ((q, "q"), (qd, "qd"), (qdd, "qdd")))
    segment = np.zeros(n, int) if segment is None else np.asarray(segment).astype(int).reshape(-1)
    q_measured = q if q_measured is None else _as_2d(q_measured, n, "q_measured")
    qdd_wide = qdd if qdd_wide is None else _as_2d(qdd_wide, n, "qdd_wide")
    if temperature is not None:
        temperature = _as_2d(temperature, n, "temperature")
    if sample_rate_hz is None:
        sample_rate_hz = _sample_rate(t)
    Y = robot.regressor(q, qd, qdd, presliding=presliding).reshape(n, N_JOINTS, robot.n_parameters)
    p = robot.parameters
    tau_model = Y @ p
    names = robot.parameter_names
    i6 = names.index("m6")
    link6 = Y[:, :, i6 : i6 + 10].copy()
    tau_link = Y[:, :, : 10 * N_JOINTS] @ p[: 10 * N_JOINTS] + robot.spring_torque(q)
    loaded = np.zeros(n, bool)
    if added_link6 is not None:
        added_link6 = _as_2d(added_link6, n, "added_link6", width=10)
        loaded = np.any(added_link6 != 0.0, axis=1)
        extra = np.einsum("njk,nk->nj", link6, added_link6)
        tau_model = tau_model + extra
        tau_link = tau_link + extra
    level = _asperity_levels(robot.friction, qd)
    asperity, viscous = _friction_parts(robot.friction, qd, level, presliding)
    rotor = np.diag(robot.rotor_inertia())
    mass_diagonal = np.empty((n, N_JOINTS))
    for k in np.flatnonzero(~loaded):
        mass_diagonal[k] = np.diag(_crba(robot, q[k]))
    if loaded.any():  # the arm with its test mass, one model per distinct mass
        for row in np.unique(added_link6[loaded], axis=0):
            change = np.zeros(robot.n_parameters)
            change[i6 : i6 + 10] = row
            carrying = robot.with_parameters(p + change)
            for k in np.flatnonzero(loaded & np.all(added_link6 == row, axis=1)):
                mass_diagonal[k] = np.diag(_crba(carrying, q[k]))
    mass_diagonal += rotor[None, :]
    own_phi = own_delta = own_c0 = response = None
    if presliding is not None:
        presliding = np.asarray(presliding, float)
        coupling = robot.friction.coupling_matrix
        own = [own_friction_model(coupling, j + 1) for j in range(N_JOINTS)]
        if None in own:
            raise Rx90Error("pre-sliding candidates need a friction model of each joint's own", field="friction")
        own_phi = presliding[:, own]
        if presliding_at is not None:
            own_delta = np.stack([(np.asarray(presliding_at(k), float)[:, own] - own_phi) * level[:, own]
                                  for k in PRESLIDING_FACTORS], axis=-1)
            own_c0 = robot.presliding_stiffness()[own]
            # d(φ g)/dF by a forward difference with a level step of 1e-3 of each model's level at rest
            rest = _asperity_levels(robot.friction, np.zeros((1, N_JOINTS)))[0]
            step = 1e-3 * np.maximum(rest, 1e-6)
            raised = np.asarray(presliding_at(1.0, level_offset=step), float) * (level + step)
            response = (raised - presliding * level) / step
            own_phi = response[:, own]
        else:
            response = presliding
    return EffectContext(t=t, segment=segment, q=q, qd=qd, qdd=qdd, q_measured=q_measured, qdd_wide=qdd_wide,
                         tau_model=tau_model, tau_link=tau_link, friction_asperity=asperity, friction_viscous=viscous,
                         link6_columns=link6, mass_diagonal=mass_diagonal, gear_matrix=np.asarray(robot.gear_matrix, float),
                         max_joint_torque=np.asarray(robot.max_joint_torque, float), sample_rate_hz=float(sample_rate_hz),
                         temperature=temperature, friction_coupling=np.asarray(robot.friction.coupling_matrix, float),
                         friction_columns=Y[:, :, robot.n_parameters - len(robot.friction.linear_names):].copy(),
                         friction_names=tuple(robot.friction.linear_names), presliding_own=own_phi,
                         level_response=response, asperity_shape=_asperity_shape(robot.friction, level),
                         presliding_delta=own_delta, presliding_stiffness=own_c0)


def model_context(robot, *, t, q, qd, qdd, presliding: str = "switching", periodic=False, segment=None,
                  **kwargs) -> EffectContext:
    """:func:`effect_context` of the model ``robot`` with its friction at reversals ``presliding``.

    "switching" (3.68) or the closed loop's "lugre"/"arctan" along the motion
    (:meth:`Robot.presliding_factor`; ``periodic``: bool or segment label -> bool); for LuGre
    also the stiffness variants the pre-sliding candidates search. ``kwargs`` go to
    :func:`effect_context` (``q_measured``, ``qdd_wide``, ``temperature``, ``sample_rate_hz``).
    """
    if presliding == "switching":
        return effect_context(robot, t=t, q=q, qd=qd, qdd=qdd, segment=segment, **kwargs)
    t = np.asarray(t, float).reshape(-1)
    rate = kwargs.get("sample_rate_hz")
    if rate is None:
        rate = _sample_rate(t)

    def factor(k: float = 1.0, level_offset=None):
        return robot.presliding_factor(q, qd, qdd, rate, periodic=periodic, mode=presliding, segment=segment,
                                       stiffness_factor=k, level_offset=level_offset)

    return effect_context(robot, t=t, q=q, qd=qd, qdd=qdd, segment=segment, presliding=factor(),
                          presliding_at=factor if presliding == "lugre" else None, **kwargs)


def _sample_rate(t: np.ndarray) -> float:
    """1 / median positive time step [Hz] (1 Hz for fewer than two distinct times)."""
    dt = np.diff(t)
    dt = dt[dt > 0]
    return float(1.0 / np.median(dt)) if dt.size else 1.0


def _asperity_levels(friction, qd) -> np.ndarray:
    """g(w) >= 0 of each friction model at its velocity w = C q̇ (thesis 3.72a), (N, n_models)."""
    velocity = friction.model_velocities(qd)
    return np.stack([friction.models[key].asperity_torque(velocity[:, i]) for i, key in enumerate(friction.model_keys)],
                    axis=-1)


def _asperity_shape(friction, level) -> np.ndarray | None:
    """ĝ_k = g_k(w) / T_aBL_k of each friction model (N, n_models), its asperity level per unit of its
    T_aBL parameter; None unless every model has one (the parameters in model order) that is not zero."""
    names = list(friction.linear_names)
    values = np.asarray(friction.linear_values, float)
    asperity = [values[i] for i, name in enumerate(names) if name.startswith("T_aBL")]
    if len(asperity) != level.shape[1] or not all(abs(v) > 0.0 for v in asperity):
        return None
    return level / np.asarray(asperity)[None, :]


def _crba(robot, q):
    import pinocchio as pin

    return pin.crba(robot.model, robot.data, q)


def _friction_parts(friction, qd, level, presliding=None) -> tuple[np.ndarray, np.ndarray]:
    """Signed asperity part φ g(w) (φ = sgn(w) when switching; ``level`` g from :func:`_asperity_levels`)
    and viscous part f(w) per joint, thesis (3.72), Cᵀ-mapped."""
    velocity = friction.model_velocities(qd)
    factor = np.sign(velocity) if presliding is None else np.asarray(presliding, float)
    models = [friction.models[key] for key in friction.model_keys]
    g = factor * level
    f = np.stack([m.viscous_torque(velocity[:, i]) for i, m in enumerate(models)], axis=-1)
    C = np.asarray(friction.coupling_matrix, float)
    return g @ C, f @ C


# --------------------------------------------------------------------------------------------
# helpers shared by the terms


def direction(qd: np.ndarray) -> np.ndarray:
    """Smooth sgn(q̇) = tanh(q̇/ε), ε = DIRECTION_VELOCITY [rad/s]."""
    return np.tanh(np.asarray(qd, float) / DIRECTION_VELOCITY)


def sliding_direction(context: EffectContext, joint: int) -> np.ndarray:
    """The sign a friction level of joint ``joint`` acts with: the model's bristle factor φ of the
    joint's own friction model (LuGre, thesis 3.70: a missing level goes through the same bristles),
    or the smooth sgn(q̇) of :func:`direction` for a switching base model."""
    if context.presliding_own is not None:
        return context.presliding_own[:, joint - 1]
    return direction(context.qd[:, joint - 1])


def travel_since_reversal(context: EffectContext, joint: int) -> np.ndarray:
    """|q_j(t) - q_j(t_r)| [rad], t_r the last velocity reversal of joint ``joint`` (1-based) before t.

    Samples before the first reversal of a segment get a large travel (no pre-sliding there).
    """
    j = joint - 1
    qd = context.qd[:, j]
    q = context.q[:, j]
    n = qd.shape[0]
    sign = np.sign(qd)
    new_segment = np.r_[True, context.segment[1:] != context.segment[:-1]]
    flip = np.r_[False, (sign[1:] * sign[:-1] < 0) | ((sign[1:] != 0) & (sign[:-1] == 0))]
    flip &= ~new_segment
    idx = np.where(flip, np.arange(n), -1)
    seg_start = np.where(new_segment, np.arange(n), -1)
    last = np.maximum.accumulate(idx)
    start = np.maximum.accumulate(seg_start)
    travel = np.abs(q - q[np.maximum(last, 0)])
    return np.where(last >= start, travel, np.inf)


def segment_slices(segment: np.ndarray) -> list[slice]:
    edges = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1], True])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def resonance_column(signal: np.ndarray, segment: np.ndarray, sample_rate_hz: float, frequency_hz: float,
                     damping: float) -> np.ndarray:
    """-(1/ω²) d²y/dt² with y = H_ω[u], H = ω²/(s² + 2ζωs + ω²), per segment (causal, bilinear).

    With ÿ = ω²(u - y) - 2ζωẏ this is -(u - y) + (2ζ/ω) ẏ. For a slow u it tends to -(1/ω²) ü:
    the torque -M δ̈ of a two-mass transmission whose deflection is δ = H[u]/k. The filters
    (H and s·H, prewarped at ω) start at rest at the segment's first value.
    """
    omega = 2.0 * math.pi * frequency_hz
    fs = float(sample_rate_hz)
    warped = 2.0 * fs * math.tan(min(omega / (2.0 * fs), 0.49 * math.pi))
    den = [1.0, 2.0 * damping * warped, warped * warped]
    from scipy.signal import bilinear, lfilter, lfilter_zi  # here, not at import (start-up)

    b_y, a = bilinear([warped * warped], den, fs=fs)
    b_yd, _ = bilinear([warped * warped, 0.0], den, fs=fs)
    zi_y, zi_yd = lfilter_zi(b_y, a), lfilter_zi(b_yd, a)
    out = np.zeros(np.shape(signal), dtype=float)
    for sl in segment_slices(segment):
        u = np.asarray(signal[sl], float)
        if u.size == 0:
            continue
        y = lfilter(b_y, a, u, zi=zi_y * u[0])[0]
        yd = lfilter(b_yd, a, u, zi=zi_yd * u[0])[0]
        out[sl] = -(u - y) + (2.0 * damping / omega) * yd
    return out


# --------------------------------------------------------------------------------------------
# the term base class


@dataclasses.dataclass(frozen=True)
class EffectColumn:
    """One magnitude of a term: its parameter name and its column function context -> (N, 6)."""

    name: str
    column: Callable[[EffectContext], np.ndarray]


def _on_joints(values: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """(N,) values placed on the given 1-based joints of an (N, 6) array (same value on each)."""
    out = np.zeros((values.shape[0], N_JOINTS))
    for j in joints:
        out[:, j - 1] = values
    return out


def _on_joint(values: np.ndarray, joint: int) -> np.ndarray:
    out = np.zeros((values.shape[0], N_JOINTS))
    out[:, joint - 1] = values
    return out


class EffectTerm(abc.ABC):
    """A candidate effect: named, physically described, linear in its magnitudes.

    Subclasses set ``kind``, ``description``, ``magnitude_unit`` and implement ``_columns()``
    (the one generator of names and columns) and ``_settings()`` (the fixed nonlinear settings,
    JSON-able, the constructor's keyword arguments).
    """

    kind: ClassVar[str] = ""
    description: ClassVar[str] = ""
    magnitude_unit: ClassVar[str] = ""
    #: Joints (1-based) the kind can act on; None: all joints.
    possible_joints: ClassVar[tuple[int, ...] | None] = None

    # -- the one generator ------------------------------------------------------------------
    @abc.abstractmethod
    def _columns(self) -> tuple[EffectColumn, ...]:
        """The term's magnitudes: names and column functions, in one list for all uses."""

    @abc.abstractmethod
    def _settings(self) -> dict[str, Any]:
        """Fixed settings (constructor keyword arguments)."""

    @property
    @abc.abstractmethod
    def joints(self) -> tuple[int, ...]:
        """Joints (1-based) whose torque this term changes."""

    # -- derived ----------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names of the magnitudes (the params/1 row names), order of ``values``."""
        return tuple(c.name for c in self._columns())

    @property
    def n_values(self) -> int:
        return len(self._columns())

    def columns(self, context: EffectContext) -> np.ndarray:
        """(N, 6, k) [N·m per unit magnitude]: torque == columns @ values."""
        return np.stack([np.asarray(c.column(context), float) for c in self._columns()], axis=-1)

    def torque(self, context: EffectContext, values) -> np.ndarray:
        """Joint-side torque [N·m] (N, 6) this term adds to the model for magnitudes ``values``."""
        values = np.asarray(values, float).reshape(-1)
        if values.shape[0] != self.n_values:
            raise Rx90Error(f"{self.label}: expected {self.n_values} values {list(self.names)}, got {values.shape[0]}",
                            field="values")
        return self.columns(context) @ values

    @property
    def label(self) -> str:
        """Short human label, e.g. ``coulomb joint 5`` or ``ripple motor 6 k=3``."""
        settings = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self._settings().items())
        return f"{self.kind}({settings})"

    #: Several settings of one joint or motor may act together (a gear mesh's harmonics): the
    #: selector then adds the kind's further significant settings to a named effect.
    harmonics: ClassVar[bool] = False
    #: Kinds whose terms on the same joints are part of this effect's own form when it is named (a
    #: friction level that is added comes with its own pre-sliding: its elements' stiffness is not
    #: the model's, so the transition at a reversal is part of the level's column, unknown): the
    #: selector adds their significant terms on the effect's joints to it, as a ripple's harmonics.
    companions: ClassVar[tuple[str, ...]] = ()

    @property
    def group(self) -> str:
        """Effects of one group are reported together (one effect, several joints)."""
        return self.kind

    def spec(self) -> dict[str, Any]:
        """JSON-able description; ``term_from_spec(spec)`` rebuilds the term."""
        return {"kind": self.kind, **self._settings(), "names": list(self.names)}

    def native_friction(self, values, coupling) -> tuple[FrictionChange | None, np.ndarray]:
        """The part of this term the model's own friction block carries in the closed loop.

        ``values`` the term's magnitudes, ``coupling`` the friction models' C (n_models, 6,
        thesis 3.49). Returns (change, rest): a :class:`~rx90.model.closed_loop.FrictionChange`
        that realises ``values - rest`` (None: nothing), and the magnitudes left for the
        reference-timed disturbance (see "Native form in the closed loop" above). Default: no
        native form, everything is left.
        """
        return None, np.asarray(values, float).reshape(-1).copy()

    def minimum_magnitude(self, context: EffectContext) -> float:
        """Smallest headline magnitude worth reporting (engineering relevance margin), term units.

        The selector names a term only when its headline magnitude exceeds this margin
        significantly: model parameters are never exact (thesis 4.4.2: about 10 % per essential
        parameter, 4.4.4: 3 % on the payload mass), and a sub-percent misfit is not a missing effect.
        """
        return 0.0

    def summary(self, values, covariance) -> dict[str, Any]:
        """Headline magnitude and its standard deviation (default: the first value)."""
        values = np.asarray(values, float)
        cov = np.asarray(covariance, float)
        return {"magnitude": float(values[0]), "std": float(math.sqrt(max(cov[0, 0], 0.0))), "unit": self.magnitude_unit}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self._settings().items())})"

    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self._settings() == other._settings()

    def __hash__(self) -> int:
        return hash((type(self).__name__, tuple(sorted((k, str(v)) for k, v in self._settings().items()))))


def _check_joint(joint: int, allowed: Iterable[int] | None = None) -> int:
    joint = int(joint)
    allowed = tuple(range(1, N_JOINTS + 1)) if allowed is None else tuple(allowed)
    if joint not in allowed:
        raise Rx90Error(f"joint must be one of {list(allowed)}, got {joint}", field="joint")
    return joint


def own_friction_model(coupling, joint: int, *, alone: bool = False) -> int | None:
    """The friction model (index) turning with joint ``joint`` (1-based) alone: C_k = e_j (thesis 3.49).

    Its velocity is w_k = q̇_j and its torque C_kᵀ T_k acts on joint j only (RX90B: models 1-4 for
    joints 1-4, a for joint 5, b for joint 6). With ``alone``, it must also be the only model
    acting on joint j (column j of C is e_k: not joints 5, 6 of the RX90B, which model c couples).
    None when there is no such model.
    """
    C = np.asarray(coupling, float)
    unit = np.zeros(C.shape[1])
    unit[joint - 1] = 1.0
    for k in range(C.shape[0]):
        if np.array_equal(C[k], unit) and (not alone or np.count_nonzero(C[:, joint - 1]) == 1):
            return k
    return None


def _model_row(coupling, model: int, value: float) -> np.ndarray:
    out = np.zeros(np.asarray(coupling).shape[0])
    out[model] = value
    return out


# --------------------------------------------------------------------------------------------
# the catalogue


class _SingleJointTerm(EffectTerm):
    """A term acting on one joint j (1..6): ``joint``, ``joints`` = (j,), settings {"joint": j}."""

    def __init__(self, joint: int):
        self.joint = _check_joint(joint)

    def _settings(self):
        return {"joint": self.joint}

    @property
    def joints(self):
        return (self.joint,)


class _MotorTerm(EffectTerm):
    """A term of one motor m (1..6): ``motor``, ``joints`` = the joints it turns (row m of T,
    thesis 2.3; (m,) without the gear matrix), settings {"motor": m}."""

    possible_motors: tuple[int, ...] | None = None

    def __init__(self, motor: int, gear_matrix=None):
        self.motor = _check_joint(motor, self.possible_motors)
        self._gear = None if gear_matrix is None else np.asarray(gear_matrix, float)

    def _settings(self):
        return {"motor": self.motor}

    @property
    def joints(self):
        if self._gear is None:
            return (self.motor,)
        return tuple(int(j) + 1 for j in np.flatnonzero(self._gear[self.motor - 1] != 0.0))


class CoulombFriction(_SingleJointTerm):
    """Coulomb friction missing from joint j: T_c sgn(q̇_j), thesis (3.1).

    Stands for a constant sliding-friction level the model lacks (seal or brake drag, a friction
    level that is not the decaying asperity term of (3.48)). Magnitude T_c [N·m]. With a LuGre
    base model the level goes through the joint's bristles: T_c φ (:func:`sliding_direction`).
    """

    kind = "coulomb"
    description = "Coulomb friction T_c sgn(qd_j) missing from joint j (constant sliding level, thesis 3.1)"
    magnitude_unit = "N·m"
    companions = ("presliding",)  # the added level's own elements reach it within their own pre-sliding length

    def _columns(self):
        j = self.joint
        return (EffectColumn(f"coulomb_{j}", lambda c: _on_joint(sliding_direction(c, j), j)),)

    def native_friction(self, values, coupling):
        """T_c >= 0 on the level of joint j's own model, both directions; T_c < 0 stays a disturbance."""
        values = np.asarray(values, float).reshape(-1)
        k = own_friction_model(coupling, self.joint)
        if k is None or not values[0] >= 0.0:
            return super().native_friction(values, coupling)
        level = _model_row(coupling, k, values[0])
        return FrictionChange(level.size, level_pos=level, level_neg=level), np.zeros(1)

    def minimum_magnitude(self, context):
        """0.2 % of T_max,j (Table 3.1 friction levels are 1-4.5 % of T_max)."""
        return RELEVANCE["coulomb"] * float(context.max_joint_torque[self.joint - 1])


class AsymmetricFriction(_SingleJointTerm):
    """Direction-dependent friction level on joint j: T_+ H(q̇_j) + T_- H(-q̇_j).

    H(±q̇) = max(±sgn_ε q̇, 0), through the model's bristles (:func:`sliding_direction`). Symmetric Coulomb friction is T_+ = -T_-; the headline magnitude is
    the direction-independent offset (T_+ + T_-)/2 [N·m] (e.g. a preload or gravity-like drag that
    only acts while the joint slides).
    """

    kind = "asymmetric_friction"
    description = "direction-dependent friction level T+ (qd_j > 0), T- (qd_j < 0) on joint j; magnitude (T+ + T-)/2"
    magnitude_unit = "N·m"
    companions = ("presliding",)

    def _columns(self):
        j = self.joint
        return (
            EffectColumn(f"asym_pos_{j}", lambda c: _on_joint(np.maximum(sliding_direction(c, j), 0.0), j)),
            EffectColumn(f"asym_neg_{j}", lambda c: _on_joint(np.maximum(-sliding_direction(c, j), 0.0), j)),
        )

    def native_friction(self, values, coupling):
        """T_+ >= 0 on the level of joint j's own model for w >= 0, -T_- >= 0 for w < 0; each other
        sign stays a disturbance (its own column)."""
        values = np.asarray(values, float).reshape(-1)
        k = own_friction_model(coupling, self.joint)
        native = np.array([values[0] >= 0.0, values[1] <= 0.0]) & (k is not None)
        if not np.any(native):
            return super().native_friction(values, coupling)
        n = np.asarray(coupling).shape[0]
        pos = _model_row(coupling, k, values[0] if native[0] else 0.0)
        neg = _model_row(coupling, k, -values[1] if native[1] else 0.0)
        return FrictionChange(n, level_pos=pos, level_neg=neg), np.where(native, 0.0, values)

    def minimum_magnitude(self, context):
        """1 % of T_max,j: an offset that only acts while moving, of the size of a friction level."""
        return RELEVANCE["asymmetric_friction"] * float(context.max_joint_torque[self.joint - 1])

    def summary(self, values, covariance):
        g = np.array([0.5, 0.5])
        values = np.asarray(values, float)
        return {"magnitude": float(g @ values), "std": float(math.sqrt(max(g @ np.asarray(covariance) @ g, 0.0))),
                "unit": self.magnitude_unit, "T_pos": float(values[0]), "T_neg": float(values[1])}


class ViscousDrift(_SingleJointTerm):
    """Viscous friction of joint j changing with time or temperature, thesis (3.66), (3.67), 5.6.

    c_v(T) = c_v(T_ref)·exp(β(1/T - 1/T_ref)): warmer oil, less viscous friction. Without a
    thermal model the engineer fits the model's viscous torque f_j(q̇) times a constant and a
    drift: ``(b·s + a)·f_j``, s = (t - t0)/60 s (``signal="time"``) or (T_j - T_ref)/10 K
    (``signal="temperature"``, when temperatures are logged). Headline: b, the relative change of
    c_v per minute (or per 10 K); a is the relative offset of c_v at s = 0.
    """

    kind = "viscous_drift"
    description = ("viscous friction of joint j drifting with time or temperature: (b·s + a)·f_j(qd), "
                   "s = elapsed minutes or (T - T_ref)/10 K (thesis 3.66-3.67, 5.6)")
    magnitude_unit = "1/min"

    def __init__(self, joint: int, signal: str = "time", reference: float = 0.0):
        self.joint = _check_joint(joint)
        if signal not in ("time", "temperature"):
            raise Rx90Error(f"signal must be 'time' or 'temperature', got {signal!r}", field="signal")
        self.signal = signal
        self.reference = float(reference)

    def _settings(self):
        return {"joint": self.joint, "signal": self.signal, "reference": self.reference}

    def drift_signal(self, context: EffectContext) -> np.ndarray:
        """s(t): elapsed minutes since ``reference`` [s], or (T_j - reference)/10 K."""
        if self.signal == "temperature":
            if context.temperature is None:
                raise Rx90Error("this viscous drift term needs logged temperatures", field="temperature")
            return (context.temperature[:, self.joint - 1] - self.reference) / DRIFT_TEMPERATURE_SCALE_K
        return (context.t - self.reference) / DRIFT_TIME_SCALE_S

    def _columns(self):
        j = self.joint
        return (
            EffectColumn(f"viscous_drift_{j}", lambda c: _on_joint(c.friction_viscous[:, j - 1] * self.drift_signal(c), j)),
            EffectColumn(f"viscous_offset_{j}", lambda c: _on_joint(c.friction_viscous[:, j - 1], j)),
        )

    def native_friction(self, values, coupling):
        """The offset a > -1 as the viscous magnitude of joint j's model times (1 + a), when that
        model alone acts on joint j (then a f_j is exactly that change); the drift b stays a
        disturbance (a time- or temperature-driven c_v would need a state the simulation lacks)."""
        values = np.asarray(values, float).reshape(-1)
        k = own_friction_model(coupling, self.joint, alone=True)
        if k is None or not values[1] > -1.0:
            return super().native_friction(values, coupling)
        n = np.asarray(coupling).shape[0]
        return FrictionChange(n, viscous_relative=_model_row(coupling, k, values[1])), np.array([values[0], 0.0])

    def minimum_magnitude(self, context):
        """1 % of c_v per minute (or per 10 K)."""
        return RELEVANCE["viscous_drift"]

    def summary(self, values, covariance):
        out = super().summary(values, covariance)
        out["unit"] = "1/min" if self.signal == "time" else "1/(10 K)"
        return out


class LoadFriction(_MotorTerm):
    """Load-dependent friction of a worm-gear drive of the wrist (motors 5, 6; thesis 4.4.4, 5.6).

    The asperity contacts of a worm-wheel pair carry the torque the worm transmits, so their
    friction rises with it (the thesis's joint-5 dissimilarity at t = 2.7 s). For worm motor m,
    the friction models that turn with motor m (model velocity w_k parallel to row m of the gear
    matrix: the RX90B's model a with motor 5, model c with motor 6, thesis 3.49) get

        ΔT = (ΔT_a ĝ_k(w_k) + ΔT_c) s_k ·|τ_out,m|/T_max,m,     τ_out,m = T_mm (T^-T τ_link)_m,

    mapped to the joints by C_kᵀ, ĝ_k the model's Stribeck shape (its T_aBL column, 4.26) and
    τ_out the torque the worm transmits to its wheel: the link-side torque the transmission carries
    (``tau_link``: the rigid arm and the spring, not the motor's own friction; linear in it, the
    number of asperities in contact proportional to the load, Greenwood and Williamson, thesis 3.3).
    s_k is the sign a level change of model k acts with: through the model's own bristles
    (``level_response``, d(φ_k g_k)/dF for a LuGre model, thesis 3.70, as the friction-level
    candidates), smooth sgn w_k for a switching one. Headline: ΔT_a [N·m], the asperity friction
    added at full load (κ T_aBL in a T_aBL (1 + κ |τ|/T_max) law). Its change with the load is
    what tells it from a friction level: a log with a known test mass on the head (``rx90 measure
    excitation --test-mass``) changes |τ_out| and nothing else.
    """

    kind = "load_friction"
    description = ("load-dependent friction of the wrist worm gears (motors 5, 6): (dT_a g(w) + dT_c sgn w)"
                   "·|tau_out,m|/T_max,m on the friction models turning with motor m (thesis 4.4.4, 5.6)")
    magnitude_unit = "N·m at T_max"
    possible_joints = WORM_GEAR_JOINTS
    possible_motors = WORM_GEAR_JOINTS

    def _worm_models(self, c: EffectContext) -> list[int]:
        """Indices (into the T_aBL columns) of the friction models turning with motor m."""
        row = c.gear_matrix[self.motor - 1]
        out = []
        for k, Ck in enumerate(np.asarray(c.friction_coupling, float)):
            cross = np.linalg.norm(np.outer(Ck, row) - np.outer(row, Ck))
            if np.linalg.norm(Ck) > 0 and cross < 1e-9 * np.linalg.norm(Ck) * np.linalg.norm(row):
                out.append(k)
        return out

    def _load(self, c: EffectContext) -> np.ndarray:
        m = self.motor - 1
        T = c.gear_matrix
        motor_torque = np.linalg.solve(T.T, c.tau_link.T).T
        return np.abs(T[m, m] * motor_torque[:, m]) / c.max_joint_torque[m]

    def _asperity(self, c: EffectContext) -> np.ndarray:
        """Σ_k ĝ_k s_k C_k (N, 6): the Stribeck shape on model k's joints, with the sign s_k a level
        change of model k acts with (:meth:`_direction`); for a switching base model the T_aBL columns
        themselves (ĝ_k sgn w_k C_k)."""
        if c.level_response is not None and c.asperity_shape is not None:
            out = np.zeros((c.n_samples, N_JOINTS))
            for k in self._worm_models(c):
                out += (c.asperity_shape[:, k] * c.level_response[:, k])[:, None] * np.asarray(c.friction_coupling, float)[k][None, :]
            return out
        if c.friction_columns is None:
            raise Rx90Error("the load-friction term needs the regressor's friction columns in the context",
                            field="friction_columns")
        asperity = [i for i, name in enumerate(c.friction_names) if name.startswith("T_aBL")]
        cols = [asperity[k] for k in self._worm_models(c) if k < len(asperity)]
        return c.friction_columns[:, :, cols].sum(axis=2) if cols else np.zeros((c.n_samples, N_JOINTS))

    def _direction(self, c: EffectContext) -> np.ndarray:
        """Σ_k s_k C_k: the sign a level change of model k acts with, through the model's own bristles
        (``level_response``, thesis 3.70, as the friction-level candidates: a load-dependent level is a
        level that moves) or the smooth sgn w_k of a switching base model."""
        C = np.asarray(c.friction_coupling, float)
        out = np.zeros((c.n_samples, N_JOINTS))
        for k in self._worm_models(c):
            sign = c.level_response[:, k] if c.level_response is not None else direction(c.qd @ C[k])
            out += sign[:, None] * C[k][None, :]
        return out

    def _columns(self):
        m = self.motor
        return (
            EffectColumn(f"load_asperity_m{m}", lambda c: self._asperity(c) * self._load(c)[:, None]),
            EffectColumn(f"load_coulomb_m{m}", lambda c: self._direction(c) * self._load(c)[:, None]),
        )

    def minimum_magnitude(self, context):
        """0.5 % of T_max,m (a tenth of the Table 3.1 wrist asperity levels doubled at full load)."""
        return RELEVANCE["load_friction"] * float(context.max_joint_torque[self.motor - 1])

    def summary(self, values, covariance):
        out = super().summary(values, covariance)
        out["load_coulomb_Nm"] = float(np.asarray(values)[1])
        return out


class PreslidingStiffness(_SingleJointTerm):
    """Pre-sliding at velocity reversals of joint j other than the model's (thesis 3.70, 3.78).

    With a LuGre base model (``factor``): the bristles of joint j's own friction model are stiffer
    or softer, c0 x k; column (φ_k - φ) g_j, the change of the model's asperity torque along the
    motion, magnitude A [-] (A = 1: exactly c0 x k; the searched k nearest A = 1 is the estimate).
    With a switching base model (``length``): the kinematic (Dahl-like) form of (3.78): after a
    reversal the friction follows the travel d since it, T = F (1 - 2 exp(-d/q_p)), q_p = F/c0,
    which adds -A sgn(q̇_j) exp(-d_j/q_p), A ≈ 2F [N·m], relative to the switching friction (3.68);
    c0 = (A/2)/q_p.
    """

    kind = "presliding"
    description = ("pre-sliding at velocity reversals of joint j: bristle stiffness c0 x k of the model's LuGre friction, "
                   "A (phi_k - phi) g_j (switching model: -A sgn(qd_j) exp(-d_j/q_p), c0 = (A/2)/q_p; thesis 3.70, 3.78)")
    magnitude_unit = "- (N·m for a switching model)"

    def __init__(self, joint: int, length: float | None = None, factor: float | None = None):
        self.joint = _check_joint(joint)
        if (length is None) == (factor is None):
            raise Rx90Error("give the pre-sliding length q_p [rad] or the stiffness factor k, not both", field="presliding")
        self.length = None if length is None else float(length)
        self.factor = None if factor is None else float(factor)
        if self.length is not None and not self.length > 0:
            raise Rx90Error(f"pre-sliding length must be > 0 rad, got {length}", field="length")
        if self.factor is not None and self.factor not in PRESLIDING_FACTORS:
            raise Rx90Error(f"pre-sliding stiffness factor must be one of {list(PRESLIDING_FACTORS)}, got {factor}",
                            field="factor")

    def _settings(self):
        if self.factor is not None:
            return {"joint": self.joint, "factor": self.factor}
        return {"joint": self.joint, "length": self.length}

    def _columns(self):
        j = self.joint
        if self.factor is not None:
            k = PRESLIDING_FACTORS.index(self.factor)

            def column(c):
                if c.presliding_delta is None:
                    raise Rx90Error(f"{self.label}: needs a base model with LuGre pre-sliding", field="presliding")
                return _on_joint(c.presliding_delta[:, j - 1, k], j)

            return (EffectColumn(f"presliding_{j}", column),)

        def column(c):
            d = travel_since_reversal(c, j)
            return _on_joint(-np.sign(c.qd[:, j - 1]) * np.exp(-d / self.length), j)

        return (EffectColumn(f"presliding_{j}", column),)

    def minimum_magnitude(self, context):
        """A >= 0.3 of the searched stiffness change (LuGre), else 0.5 % of T_max,j (amplitude)."""
        if self.factor is not None:
            return RELEVANCE["presliding_scale"]
        return RELEVANCE["presliding"] * float(context.max_joint_torque[self.joint - 1])

    def summary(self, values, covariance):
        out = super().summary(values, covariance)
        amplitude = float(np.asarray(values)[0])
        if self.factor is not None:
            out["stiffness_factor"] = self.factor
            return out
        out["length_rad"] = self.length
        out["stiffness_Nm_per_rad"] = 0.5 * amplitude / self.length
        return out


class JointElasticity(_SingleJointTerm):
    """Elastic transmission of joint j (two-mass, thesis 4.5, 5.6: joint flexibility at speed).

    The resolver measures the motor; the link lags by δ = H_ω[τ_link]/k with the second-order
    H = ω²/(s² + 2ζωs + ω²), ω² = k/J_link. The measured torque then contains -J_link δ̈ =
    -(μ/ω²) d²/dt² H_ω[τ_link,j] more than the rigid model: quasi-static for slow motion
    (-τ̈/ω²), ringing near ω. Searched over ω on a grid (ζ fixed); magnitude μ ≈ 1 when the whole
    link torque goes through the compliance (dimensionless), with k = J_link ω² / μ. (Driving it
    with the model's full torque, friction steps included, would also catch the ringing that
    friction reversals excite, but the rigid model's own reversal transients then look alike.)
    """

    kind = "elasticity"
    description = ("elastic joint j (two-mass, natural frequency f_n): -(mu/omega²) d²/dt² H(tau_link,j), "
                   "H second-order low-pass at f_n (thesis 5.6)")
    magnitude_unit = "-"

    def __init__(self, joint: int, frequency_hz: float, damping: float = ELASTICITY_DAMPING):
        self.joint = _check_joint(joint)
        self.frequency_hz = float(frequency_hz)
        self.damping = float(damping)
        if not (self.frequency_hz > 0 and self.damping > 0):
            raise Rx90Error("resonance frequency and damping must be > 0", field="frequency_hz")

    def _settings(self):
        return {"joint": self.joint, "frequency_hz": self.frequency_hz, "damping": self.damping}

    def _columns(self):
        j = self.joint

        def column(c):
            col = resonance_column(c.tau_link[:, j - 1], c.segment, c.sample_rate_hz, self.frequency_hz, self.damping)
            return _on_joint(col, j)

        return (EffectColumn(f"elasticity_{j}_f{self.frequency_hz:g}", column),)

    def minimum_magnitude(self, context):
        """μ = 0.05: 5 % of the link torque through the compliance."""
        return RELEVANCE["elasticity"]

    def summary(self, values, covariance):
        out = super().summary(values, covariance)
        out["frequency_hz"] = self.frequency_hz
        return out


class PayloadChange(EffectTerm):
    """The payload (laser head, link 6) differs from the model: Δm, Δ(m s), ΔJ on link 6 (thesis 4.4.4).

    Columns: the regressor's ten link-6 columns m6, msx6, msy6, msz6, Jxx6 .. Jyz6 (thesis 4.29),
    so the torque is exactly that of the changed body (a heavier head changes its inertia too).
    Headline: Δm [kg].
    """

    kind = "payload"
    description = ("payload (link 6) change: mass, first moment and inertia, the ten link-6 regressor columns "
                   "(thesis 4.4.4)")
    magnitude_unit = "kg"
    _PARTS = ("m", "msx", "msy", "msz", "Jxx", "Jyy", "Jzz", "Jxy", "Jxz", "Jyz")

    def __init__(self):
        pass

    def _settings(self):
        return {}

    @property
    def joints(self):
        return tuple(range(1, N_JOINTS + 1))

    def _columns(self):
        return tuple(EffectColumn(f"payload_d{part}", (lambda c, i=i: c.link6_columns[:, :, i])) for i, part in enumerate(self._PARTS))

    def minimum_magnitude(self, context):
        """0.1 kg (thesis 4.4.4: the identified head mass was within 3 % of the 4.12 kg weighed)."""
        return RELEVANCE["payload"]

    def summary(self, values, covariance):
        out = super().summary(values, covariance)
        values = np.asarray(values, float)
        if abs(values[0]) > 1e-9:
            out["com_shift_m"] = [float(v / values[0]) for v in values[1:4]]
        return out


class MotorConstantError(_MotorTerm):
    """Motor-constant (torque-constant) error of motor m: the measured torque scaled by (1 + ε_m).

    The joint-side torque is T^T K i (thesis 2.6); a relative error ε_m of K_m changes it by
    ε_m T^T e_m (T^-T τ)_m, on every joint motor m drives (motor 6 also drives joint 5 through
    n56). Column: that with the model torque τ_model; headline ε_m [-].
    """

    kind = "motor_constant"
    description = "motor-constant error of motor m: eps_m T^T e_m (T^-T tau_model)_m (thesis 2.6)"
    magnitude_unit = "-"

    def _columns(self):
        m = self.motor - 1

        def column(c):
            T = c.gear_matrix
            motor_torque = np.linalg.solve(T.T, c.tau_model.T).T  # (N, 6) motor side
            return motor_torque[:, m : m + 1] * T[m][None, :]

        return (EffectColumn(f"motor_constant_{self.motor}", column),)

    def minimum_magnitude(self, context):
        """2 % (motor-constant tolerances; thesis 4.4.4 names them for a 3 % mass discrepancy)."""
        return RELEVANCE["motor_constant"]


class TransmissionRipple(_MotorTerm):
    """Torque ripple periodic in the angle of motor m: (a sin kφ_m + b cos kφ_m) T^T e_m / T_mm.

    Cogging or gear-mesh ripple, k periods per motor revolution, φ = T q (thesis 2.3): it acts on
    every joint motor m drives, scaled so that a, b are the amplitudes on joint m [N·m]. What
    the log shows of a fast ripple depends on its frequency k φ̇/2π: the velocity loop answers
    it with a lag, the current is averaged before logging. The measured ripple is G(ω) times the
    ripple with ω = k φ̇; expanding the unknown complex gain G to second order in ω τ
    (τ = 1 ms) gives four more columns, the sine and cosine times ω τ and (ω τ)². Searched over
    k; headline: the amplitude sqrt(a² + b²) at rest.
    """

    kind = "ripple"
    description = "torque ripple periodic in motor angle: (a sin k phi_m + b cos k phi_m) on the joints of motor m, k per rev"
    magnitude_unit = "N·m"
    harmonics = True  # a gear mesh ripples at its tooth order and its multiples

    def __init__(self, motor: int, order: int, gear_matrix=None):
        super().__init__(motor, gear_matrix)
        self.order = int(order)
        if self.order < 1:
            raise Rx90Error(f"ripple order must be >= 1 per revolution, got {order}", field="order")

    def _settings(self):
        return {"motor": self.motor, "order": self.order}

    def _basis(self, c: EffectContext) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """sin kφ_m, cos kφ_m, w = k φ̇_m τ and the joint map T_m/T_mm (kept for the last context)."""
        cached = getattr(self, "_basis_cache", None)
        if cached is not None and cached[0]() is c:
            return cached[1]
        m, k = self.motor - 1, self.order
        T = c.gear_matrix
        phase = k * c.motor_angle[:, m]
        value = (np.sin(phase), np.cos(phase), k * c.motor_velocity[:, m] * RIPPLE_FILTER_TIME_S, T[m] / T[m, m])
        self._basis_cache = (weakref.ref(c), value)
        return value

    def _columns(self):
        k = self.order

        def make(which, power):
            def column(c):
                sin, cos, w, joint_map = self._basis(c)
                base = sin if which == "sin" else cos
                return ((base * w**power) if power else base)[:, None] * joint_map[None, :]

            return column

        name = f"ripple_{self.motor}"
        return (
            EffectColumn(f"{name}_sin_k{k}", make("sin", 0)),
            EffectColumn(f"{name}_cos_k{k}", make("cos", 0)),
            EffectColumn(f"{name}_sin_k{k}_w1", make("sin", 1)),
            EffectColumn(f"{name}_cos_k{k}_w1", make("cos", 1)),
            EffectColumn(f"{name}_sin_k{k}_w2", make("sin", 2)),
            EffectColumn(f"{name}_cos_k{k}_w2", make("cos", 2)),
        )

    def minimum_magnitude(self, context):
        """0.1 % of T_max of the motor's joint."""
        return RELEVANCE["ripple"] * float(context.max_joint_torque[self.motor - 1])

    def summary(self, values, covariance):
        values = np.asarray(values, float)
        cov = np.asarray(covariance, float)[:2, :2]
        amplitude = float(math.hypot(values[0], values[1]))
        g = values[:2] / amplitude if amplitude > 0 else np.array([1.0, 0.0])
        return {"magnitude": amplitude, "std": float(math.sqrt(max(g @ cov @ g, 0.0))), "unit": self.magnitude_unit,
                "order_per_rev": self.order, "phase_rad": float(math.atan2(values[1], values[0]))}


class PositionTorque(_SingleJointTerm):
    """A torque that depends on joint j's angle alone: τ_j = Σ_i a_i P_i(x), x = (2 q_j - q_lo - q_hi)/(q_hi - q_lo).

    Stands for any spring or counterbalance acting on one joint (a coil or gas spring, a
    hydropneumatic cylinder between two links, a cable's elasticity, thesis 2.5's spring torque
    in general): a smooth function of q_j, here a Legendre series of degree ``degree`` on the
    range [q_lo, q_hi] [rad] the joint travelled when the term was made, continued beyond it by its
    tangent (value and slope at the ends: a polynomial's growth outside the data is not a
    prediction; the degree is searched on a grid, ``POSITION_DEGREES``). Not the gas law: the basis spans any smooth torque over the range to the order
    chosen. The Legendre polynomials are orthogonal on the range, so the headline, the rms of
    the torque over a uniformly travelled range, is sqrt(Σ_i a_i²/(2i + 1)) [N·m].

    It competes with gravity: a wrong first moment of a link (a link mass or centre-of-mass error)
    is partly a function of q_j as well. The selector penalises the term's 1 + ``degree``
    magnitudes (ΔIC, Holm), asks its rms to exceed 2 % of T_max,j (``minimum_magnitude``:
    larger than an essential parameter's 10 % misfit of a moderate gravity torque) and, by its
    size rule, prefers the payload change where one heavier body explains all joints at once.
    """

    kind = "position_torque"
    description = ("torque depending on joint j's angle alone (any spring or counterbalance): a Legendre series "
                   "in q_j over its travelled range (degree 1, 2 or 4)")
    magnitude_unit = "N·m"

    def __init__(self, joint: int, q_lo: float, q_hi: float, degree: int = POSITION_DEGREE):
        super().__init__(joint)
        self.q_lo, self.q_hi, self.degree = float(q_lo), float(q_hi), int(degree)
        if not self.q_hi > self.q_lo:
            raise Rx90Error(f"position_torque joint {joint}: need q_hi > q_lo, got {q_lo:g}, {q_hi:g}", field="q_hi")
        if self.degree < 0:
            raise Rx90Error(f"position_torque joint {joint}: degree must be >= 0, got {degree}", field="degree")

    def _settings(self):
        return {"joint": self.joint, "q_lo": self.q_lo, "q_hi": self.q_hi, "degree": self.degree}

    def coordinate(self, q: np.ndarray) -> np.ndarray:
        """x of joint angles q_j [rad]: -1 at q_lo, +1 at q_hi."""
        return (2.0 * np.asarray(q, float) - self.q_lo - self.q_hi) / (self.q_hi - self.q_lo)

    def basis(self, q: np.ndarray) -> np.ndarray:
        """(n, degree + 1) Legendre polynomials P_0 .. P_degree at the angles q_j [rad], continued
        linearly outside [q_lo, q_hi]: P_i(x_c) + P_i'(x_c)(x - x_c), x_c = clip(x, -1, 1)."""
        legendre = np.polynomial.legendre
        x = self.coordinate(q)
        xc = np.clip(x, -1.0, 1.0)
        eye = np.eye(self.degree + 1)
        slope = np.column_stack([legendre.legval(xc, legendre.legder(eye[i])) for i in range(self.degree + 1)])
        return legendre.legvander(xc, self.degree) + slope * (x - xc)[:, None]

    def _columns(self):
        j = self.joint
        return tuple(EffectColumn(f"position_{j}_P{i}", (lambda c, i=i: _on_joint(self.basis(c.q[:, j - 1])[:, i], j)))
                     for i in range(self.degree + 1))

    def minimum_magnitude(self, context):
        """rms over the range of 2 % of T_max,j."""
        return RELEVANCE["position_torque"] * float(context.max_joint_torque[self.joint - 1])

    def summary(self, values, covariance):
        values = np.asarray(values, float)
        cov = np.asarray(covariance, float)
        w = 1.0 / (2.0 * np.arange(values.size) + 1.0)
        rms = float(math.sqrt(np.sum(w * values**2)))
        g = w * values / rms if rms > 0 else np.zeros_like(values)
        return {"magnitude": rms, "std": float(math.sqrt(max(g @ cov @ g, 0.0))), "unit": self.magnitude_unit,
                "q_range_rad": [self.q_lo, self.q_hi], "legendre": values.tolist()}


#: kind -> term class: the catalogue.
CATALOGUE: Mapping[str, type[EffectTerm]] = {
    cls.kind: cls
    for cls in (CoulombFriction, AsymmetricFriction, ViscousDrift, LoadFriction, PreslidingStiffness, JointElasticity,
                PayloadChange, MotorConstantError, TransmissionRipple, PositionTorque)
}


def term_from_spec(spec: Mapping[str, Any], gear_matrix=None) -> EffectTerm:
    """Rebuild a term from ``term.spec()`` (its kind and settings; ``names`` is checked)."""
    spec = dict(spec)
    kind = spec.pop("kind", None)
    if kind not in CATALOGUE:
        raise Rx90Error(f"unknown effect kind {kind!r}; the catalogue has {sorted(CATALOGUE)}", field="kind")
    names = spec.pop("names", None)
    cls = CATALOGUE[kind]
    if cls in (MotorConstantError, TransmissionRipple, LoadFriction):
        spec["gear_matrix"] = gear_matrix
    try:
        term = cls(**spec)
    except TypeError as exc:
        raise Rx90Error(f"effect {kind}: bad settings {spec} ({exc})", field=kind) from None
    if names is not None and list(names) != list(term.names):
        raise Rx90Error(f"effect {kind}: names {names} do not match the term's {list(term.names)}", field="names")
    return term


def list_candidates() -> list[dict[str, Any]]:
    """The catalogue for ``rx90 diagnose --list``: name, description, joints, magnitude unit, searched settings."""
    searched = {"presliding": {"stiffness_factor": list(PRESLIDING_FACTORS),
                               "length_rad (switching base model)": list(PRESLIDING_LENGTHS)},
                "elasticity": {"frequency_hz": list(ELASTICITY_FREQUENCIES_HZ), "damping": ELASTICITY_DAMPING},
                "position_torque": {"degree": list(POSITION_DEGREES)},
                "ripple": {"order_per_rev": list(RIPPLE_ORDERS)}}
    out = []
    for kind, cls in CATALOGUE.items():
        joints = list(cls.possible_joints) if cls.possible_joints is not None else list(range(1, N_JOINTS + 1))
        per = {"payload": "all joints together", "motor_constant": "per motor", "ripple": "per motor",
               "load_friction": "per worm motor"}.get(kind, "per joint")
        out.append({"name": kind, "description": cls.description, "joints": joints, "per": per,
                    "unit": cls.magnitude_unit, "searched": searched.get(kind, {})})
    return out


def candidate_terms(context: EffectContext, *, kinds: Sequence[str] | None = None, joints: Sequence[int] | None = None,
                    ripple_orders: Sequence[int] = RIPPLE_ORDERS, presliding_lengths: Sequence[float] = PRESLIDING_LENGTHS,
                    elasticity_frequencies: Sequence[float] = ELASTICITY_FREQUENCIES_HZ) -> list[EffectTerm]:
    """The default search: every kind on every joint (or motor) it can act on, over its settings grid.

    The viscous drift uses logged temperatures when the context has them and they change by at
    least ``MIN_TEMPERATURE_SPAN_K``, else elapsed time
    (reference: the first sample). Elastic resonances above 0.4 x the sample rate are left out.
    """
    kinds = list(CATALOGUE) if kinds is None else list(kinds)
    unknown = [k for k in kinds if k not in CATALOGUE]
    if unknown:
        raise Rx90Error(f"unknown effect kinds {unknown}; the catalogue has {sorted(CATALOGUE)}", field="kinds")
    joints = list(range(1, N_JOINTS + 1)) if joints is None else [int(j) for j in joints]
    T = context.gear_matrix
    out: list[EffectTerm] = []
    for kind in kinds:
        if kind == "payload":
            out.append(PayloadChange())
            continue
        for j in joints:
            if kind == "coulomb":
                out.append(CoulombFriction(j))
            elif kind == "asymmetric_friction":
                out.append(AsymmetricFriction(j))
            elif kind == "viscous_drift":
                if context.temperature is not None and np.ptp(context.temperature[:, j - 1]) >= MIN_TEMPERATURE_SPAN_K:
                    out.append(ViscousDrift(j, "temperature", float(np.mean(context.temperature[:, j - 1]))))
                else:
                    out.append(ViscousDrift(j, "time", float(context.t[0])))
            elif kind == "load_friction":
                if j in WORM_GEAR_JOINTS:
                    out.append(LoadFriction(j, T))
            elif kind == "presliding":
                if context.presliding_delta is not None:
                    out.extend(PreslidingStiffness(j, factor=k) for k in PRESLIDING_FACTORS)
                elif context.presliding_own is None:
                    out.extend(PreslidingStiffness(j, length=length) for length in presliding_lengths)
            elif kind == "elasticity":
                out.extend(JointElasticity(j, f) for f in elasticity_frequencies if f < 0.4 * context.sample_rate_hz)
            elif kind == "motor_constant":
                out.append(MotorConstantError(j, T))
            elif kind == "ripple":
                out.extend(TransmissionRipple(j, k, T) for k in ripple_orders)
            elif kind == "position_torque":
                lo, hi = float(np.min(context.q[:, j - 1])), float(np.max(context.q[:, j - 1]))
                if hi - lo >= POSITION_MIN_TRAVEL:
                    out.extend(PositionTorque(j, lo, hi, degree) for degree in POSITION_DEGREES)
    return out


def native_friction_split(effects: Iterable[tuple[EffectTerm, Sequence[float]]], coupling
                          ) -> tuple[FrictionChange | None, list[tuple[EffectTerm, np.ndarray]]]:
    """Appended effects split into the friction block's change and the rest [(term, values)].

    ``coupling`` the friction models' C (``robot.friction.coupling_matrix``). The change is the
    sum of every term's :meth:`~EffectTerm.native_friction` (None when no term has one); the rest
    keeps each term with its remaining magnitudes, terms left with all zeros dropped (see
    "Native form in the closed loop" in the module docstring).
    """
    change = None
    rest = []
    for term, values in effects:
        native, left = term.native_friction(values, coupling)
        if native is not None:
            change = native if change is None else change + native
        if np.any(left != 0.0):
            rest.append((term, left))
    return change, rest


def appended_effect_torque(context: EffectContext, effects: Iterable[tuple[EffectTerm, Sequence[float]]]) -> np.ndarray:
    """Sum of the torques [N·m] (N, 6) of appended effects ``(term, values)`` along ``context``."""
    total = np.zeros((context.n_samples, N_JOINTS))
    for term, values in effects:
        total += term.torque(context, values)
    return total


def effect_torque_along_motion(robot, effects: Sequence[tuple[EffectTerm, Sequence[float]]], *, t, q, qd, qdd,
                               temperature=None, presliding: str = "switching") -> np.ndarray:
    """Torque [N·m] (N, 6) of appended effects along a planned motion (no measurement behind it).

    The context is the base model ``robot``'s along ``t, q, qd, qdd`` (one segment; filters and
    reversal detection start at t[0]). Without logged ``temperature``, a temperature-driven
    viscous drift is evaluated at its own reference temperature (s = 0: only its offset a acts);
    a time-driven drift uses ``t`` as its elapsed time (as if the motion started when the
    diagnosed measurement did). Sign as everywhere here: measured = model + this torque.
    """
    effects = list(effects)
    if temperature is None and any(isinstance(term, ViscousDrift) and term.signal == "temperature" for term, _ in effects):
        temperature = np.full((np.shape(t)[0], N_JOINTS), 20.0)
        for term, _ in effects:
            if isinstance(term, ViscousDrift) and term.signal == "temperature":
                temperature[:, term.joint - 1] = term.reference
    context = model_context(robot, t=t, q=q, qd=qd, qdd=qdd, temperature=temperature, presliding=presliding)
    return appended_effect_torque(context, effects)
