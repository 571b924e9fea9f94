"""The RX90B motion controller as blocks with named signals, thesis 2.3 (figs 2.4, 2.5).

Six independent SISO servo controllers (Kollmorgen ServoStar) on the motor side, per motor j:

- micro-interpolator (2 kHz): the 250 Hz set-points phi^(r), phid^(r) [rad, rad/s] are joined by
  cubic (Hermite) polynomials, giving phi^(i), phid^(i), phidd^(i) [rad, rad/s, rad/s²];
- resolver: motor angle quantised to ``resolver_counts_per_rev`` counts per revolution; its
  velocity is the resolver-to-digital converter's tracking-loop velocity, taken as exact (the
  "high quality velocity signal" of thesis 2.3) and smoothed by G_fb in the velocity loop;
- PI position loop (2 kHz), thesis fig 2.5(a) with k_d = 0: eps = phi^(i) - phi_meas,
  velocity command = phid^(i) + kp eps + ki int(eps) dt [rad/s] (kp [1/s], ki [1/s²]); the
  interpolated velocity is fed forward into the velocity loop (assumption: the ServoStar's
  velocity feed-forward, which is why the set-point velocity is sent over SERCOS at all);
- feed-forward (2 kHz), thesis fig 2.5(b): current k_vf phid^(i) [A] (viscous-friction
  compensation) and k_af phidd^(i) [A] either through the low-pass G_ff to the current ("afc")
  or, divided by kv, into the velocity-loop input ("afv", the thesis's k_afv; same DC current);
- velocity loop (4 kHz): input filter G_in, feedback filter G_fb, proportional gain kv [A·s/rad],
  output filter G_out; every G is the first-order low-pass 1/(tau s + 1) discretised with its
  exact pole and unit DC gain and no extra sample delay, y_k = a y_(k-1) + (1 - a) u_k,
  a = exp(-dt/tau) (tau = 0: pass-through);
- current loop = ideal unity-gain amplifier (thesis 2.3): sum of the velocity-loop current and
  the feed-forward currents, clipped at +-i_max [A], quantised by the DAC (``current_lsb`` [A]),
  plus optional current noise;
- following-error monitor (2 kHz): joint-side error T^-1 eps against ``following_error_limit``
  [rad]; the first violation is an emergency stop (joint, time).

Each block is declared by a :class:`Block` (name, inputs, outputs, states, parameters, rate) and
computed by a numba kernel ``kernel(bus, ports, params, state)`` that reads its inputs from and
writes its outputs to rows of a shared signal bus. Which row is which signal is decided in one
place, :func:`rx90.model.closed_loop.build_closed_loop`.

Public API
----------
``ControllerSettings`` (``.from_config(config, overrides)``), ``Block``, the block factories
``micro_interpolator_block``, ``resolver_block``, ``position_loop_block``, ``feedforward_block``,
``velocity_loop_block``, ``amplifier_block``, ``following_error_block``, ``noise_block``;
``micro_interpolate(phi_r, phid_r, setpoint_period, n_sub)`` (vectorised cubic interpolator);
``setpoint_tangents(phi_r, phid_r, settings)`` (its tangents: sent or from the positions);
``first_order_filter_coefficient(tau, dt)``; the block kind codes
``KIND_*`` and the kernels ``*_kernel`` used by the closed-loop dispatcher.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping

import numba
import numpy as np
import pydantic

from rx90.config import Controller, RobotConfig
from rx90.errors import Rx90Error

#: Signal-bus width: 6 joints/motors, 7 friction models (RX90B 1-4, a, b, c).
BUS_WIDTH = 7
N_JOINTS = 6

# Block kind codes (the closed-loop dispatcher switches on them).
KIND_MICRO_INTERPOLATOR = 1
KIND_RESOLVER = 2
KIND_POSITION_LOOP = 3
KIND_FEEDFORWARD = 4
KIND_VELOCITY_LOOP = 5
KIND_AMPLIFIER = 6
KIND_FOLLOWING_ERROR = 7
KIND_NOISE = 8
KIND_DRIVE_SENSE = 9
KIND_DRIVE_TORQUE = 10
KIND_TORQUE_FEEDFORWARD = 11

FEEDFORWARD_MODES = ("afc", "afv", "off")
TORQUE_FEEDFORWARD_MODES = ("off", "model")
#: rows of the interpolator table (n, rows, width): phi_i, phid_i, phidd_i, the model torque's current
TABLE_ROWS = 4
TABLE_TORQUE_CURRENT = 3


# --------------------------------------------------------------------------------------------
# settings


#: the config's controller fields, read off :class:`rx90.config.Controller` (the one list of them): per
#: joint (six values), the three loop rates, and the whole-controller choices (one value for all joints)
_RATE_FIELDS = ("setpoint_rate_hz", "position_rate_hz", "velocity_rate_hz")
_PER_JOINT_FIELDS = tuple(name for name, f in Controller.model_fields.items() if typing.get_origin(f.annotation) is list)
_CHOICE_FIELDS = tuple(name for name in Controller.model_fields if name not in _PER_JOINT_FIELDS + _RATE_FIELDS)
_SENSOR_FIELDS = ("resolver_counts_per_rev", "current_lsb", "max_current")


@dataclasses.dataclass(frozen=True)
class ControllerSettings:
    """Numeric controller settings, motor side (thesis 2.3), validated and broadcast to 6 joints.

    Gains: ``kp`` [1/s], ``ki`` [1/s²], ``kv`` [A·s/rad]; filter time constants ``tau_in``,
    ``tau_fb``, ``tau_out``, ``tau_ff`` [s]; feed-forward ``k_vf`` [A·s/rad], ``k_af`` [A·s²/rad]
    routed by ``acceleration_feedforward`` ("afc" | "afv" | "off"); ``following_error_limit``
    [rad, joint side]; rates [Hz]; resolver counts per motor revolution; DAC ``current_lsb`` [A];
    ``max_current`` i_max [A]; ``computation_delay`` (velocity-loop ticks, 0 or 1) between computing
    a current command and applying it; ``setpoint_velocity`` ("sent" | "positions"): the
    micro-interpolator's tangents, the set-point velocities or centred differences of the positions;
    ``torque_feedforward`` ("off" | "model") with per-joint gains ``k_tff`` [-]: the current of the
    model's inverse dynamics along the reference added to the command (a KUKA-like cabinet's
    tau_ff); ``setpoint_delay`` [set-point periods]: the loop uses each set-point that much later.
    """

    kp: np.ndarray
    ki: np.ndarray
    kv: np.ndarray
    tau_in: np.ndarray
    tau_fb: np.ndarray
    tau_out: np.ndarray
    tau_ff: np.ndarray
    k_vf: np.ndarray
    k_af: np.ndarray
    acceleration_feedforward: str
    following_error_limit: np.ndarray
    setpoint_rate_hz: float
    position_rate_hz: float
    velocity_rate_hz: float
    resolver_counts_per_rev: int
    current_lsb: np.ndarray
    max_current: np.ndarray
    k_tff: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(N_JOINTS))
    computation_delay: int = 0
    setpoint_velocity: str = "sent"
    torque_feedforward: str = "off"
    setpoint_delay: int = 0

    @property
    def velocity_period(self) -> float:
        """Velocity-loop sample time [s] (4 kHz: 250 µs); the integrator's step is locked to it."""
        return 1.0 / self.velocity_rate_hz

    @property
    def position_divider(self) -> int:
        """Velocity-loop ticks per position-loop tick (2)."""
        return _integer_ratio(self.velocity_rate_hz, self.position_rate_hz, "position_rate_hz")

    @property
    def setpoint_divider(self) -> int:
        """Position-loop ticks per set-point (8)."""
        return _integer_ratio(self.position_rate_hz, self.setpoint_rate_hz, "setpoint_rate_hz")

    @property
    def resolver_lsb(self) -> float:
        """Resolver resolution [rad, motor side]: 2 pi / counts (0: ideal, unquantised)."""
        return 2.0 * math.pi / self.resolver_counts_per_rev if self.resolver_counts_per_rev > 0 else 0.0

    @classmethod
    def from_config(cls, config: RobotConfig, overrides: Mapping | None = None) -> "ControllerSettings":
        """Settings from ``config.controller``, ``config.sensors`` and ``config.drive.max_current``.

        ``overrides`` replaces any field by name (scalars broadcast to the six joints), e.g.
        ``{"kp": 40.0, "acceleration_feedforward": "afv", "current_lsb": 0.0}``; the merged
        controller block is validated like a config file. Unknown names raise :class:`Rx90Error`.
        """
        overrides = dict(overrides or {})
        known = set(_PER_JOINT_FIELDS) | set(_RATE_FIELDS) | set(_SENSOR_FIELDS) | set(_CHOICE_FIELDS)
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise Rx90Error(f"unknown controller setting(s) {unknown}; known: {sorted(known)}", field="controller")
        merged = config.controller.model_dump()
        for name in _PER_JOINT_FIELDS:
            if name in overrides:
                merged[name] = _six(overrides[name], name)
        for name in (*_RATE_FIELDS, *_CHOICE_FIELDS):
            if name in overrides:
                merged[name] = overrides[name]
        try:
            controller = Controller(**merged)
        except pydantic.ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(part) for part in first["loc"])
            raise Rx90Error(f"{first['msg']}", field=f"controller.{where}") from None
        counts = int(overrides.get("resolver_counts_per_rev", config.sensors.resolver_counts_per_rev))
        if counts < 0:
            raise Rx90Error("must be >= 0 (0: no resolver quantisation)", field="resolver_counts_per_rev")
        current_lsb = _six(overrides.get("current_lsb", config.sensors.current_lsb), "current_lsb")
        max_current = _six(overrides.get("max_current", config.drive.max_current), "max_current")
        if np.any(current_lsb < 0) or np.any(max_current <= 0):
            raise Rx90Error("current_lsb must be >= 0 and max_current > 0 [A]", field="controller")
        values = {name: np.asarray(getattr(controller, name), float) for name in _PER_JOINT_FIELDS}
        for name in ("tau_in", "tau_fb", "tau_out", "tau_ff"):
            if np.any(values[name] < 0):
                raise Rx90Error("filter time constants must be >= 0 [s]", field=f"controller.{name}")
        settings = cls(
            **values,
            acceleration_feedforward=controller.acceleration_feedforward,
            setpoint_rate_hz=float(controller.setpoint_rate_hz),
            position_rate_hz=float(controller.position_rate_hz),
            velocity_rate_hz=float(controller.velocity_rate_hz),
            resolver_counts_per_rev=counts,
            current_lsb=current_lsb,
            max_current=max_current,
            computation_delay=int(controller.computation_delay),
            setpoint_velocity=controller.setpoint_velocity,
            torque_feedforward=controller.torque_feedforward,
            setpoint_delay=int(controller.setpoint_delay),
        )
        _ = (settings.position_divider, settings.setpoint_divider)  # validates the rate ratios
        return settings

    def without_quantisation(self) -> "ControllerSettings":
        """The same controller with ideal (unquantised) resolver and DAC."""
        return dataclasses.replace(self, resolver_counts_per_rev=0, current_lsb=np.zeros(N_JOINTS))


def _six(value, name: str) -> np.ndarray:
    array = np.asarray(value, float)
    if array.ndim == 0:
        array = np.full(N_JOINTS, float(array))
    if array.shape != (N_JOINTS,) or not np.all(np.isfinite(array)):
        raise Rx90Error(f"expected a number or six finite numbers, got {value!r}", field=f"controller.{name}")
    return array


def _integer_ratio(fast: float, slow: float, name: str) -> int:
    ratio = fast / slow
    if slow <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise Rx90Error(f"rates must be integer multiples of each other, got {fast:g} Hz / {slow:g} Hz", field=name)
    return int(round(ratio))


def first_order_filter_coefficient(tau, dt: float) -> np.ndarray:
    """Pole a = exp(-dt/tau) of the sampled low-pass 1/(tau s + 1) (a = 0 for tau = 0) [-]."""
    tau = np.asarray(tau, float)
    with np.errstate(divide="ignore"):
        return np.where(tau > 0.0, np.exp(-dt / np.where(tau > 0.0, tau, 1.0)), 0.0)


# --------------------------------------------------------------------------------------------
# micro-interpolator (vectorised: it depends on the set-points only)


def setpoint_tangents(phi_r: np.ndarray, phid_r: np.ndarray, settings: "ControllerSettings") -> np.ndarray:
    """The micro-interpolator's tangents at the set-points: the velocities sent with them (thesis 2.3,
    ``setpoint_velocity`` "sent") or its own, centred differences of the positions, one-sided at
    the ends (Catmull-Rom, "positions": a cabinet that receives positions only)."""
    if settings.setpoint_velocity == "sent":
        return np.asarray(phid_r, float)
    phi_r = np.asarray(phi_r, float)
    if phi_r.shape[0] < 2:
        raise Rx90Error("the reference needs at least two set-points", field="q_ref")
    return np.gradient(phi_r, 1.0 / settings.setpoint_rate_hz, axis=0)


def micro_interpolate(phi_r: np.ndarray, phid_r: np.ndarray, setpoint_period: float, n_sub: int):
    """Cubic (Hermite) interpolation of set-points, thesis 2.3 "micro-interpolator".

    ``phi_r``, ``phid_r`` (N, n) set-point positions [rad] and velocities [rad/s] every
    ``setpoint_period`` [s]; each interval is cut into ``n_sub`` samples (8 for 250 Hz -> 2 kHz).
    Returns ``(phi_i, phid_i, phidd_i)``, each ((N - 1) n_sub + 1, n): the cubic through
    (phi_k, phid_k) and (phi_(k+1), phid_(k+1)) and its first two time derivatives.
    """
    phi_r = np.asarray(phi_r, float)
    phid_r = np.asarray(phid_r, float)
    n_points = phi_r.shape[0]
    if n_points < 2:
        raise Rx90Error("the reference needs at least two set-points", field="q_ref")
    knots = np.stack([phi_r[:-1], phid_r[:-1] * setpoint_period, phi_r[1:], phid_r[1:] * setpoint_period])
    inner = _hermite_basis(np.arange(n_sub) / n_sub, setpoint_period)
    end = _hermite_basis(np.ones(1), setpoint_period)
    out = []
    out = [np.empty(((n_points - 1) * n_sub + 1, phi_r.shape[1])) for _ in range(3)]
    for B_inner, B_end, samples in zip(inner, end, out):
        _hermite_samples(np.ascontiguousarray(B_inner), np.ascontiguousarray(B_end[:, 0]), np.ascontiguousarray(knots),
                         samples)
    return out[0], out[1], out[2]


@numba.njit(cache=True)
def _hermite_samples(basis, basis_end, knots, out):
    """out[n n_sub + s] = sum_c basis[c, s] knots[c, n] (interval n, sub-sample s); the last row at the end point."""
    n_intervals = knots.shape[1]
    n_sub = basis.shape[1]
    for n in range(n_intervals):
        for s in range(n_sub):
            row = n * n_sub + s
            for j in range(knots.shape[2]):
                total = basis[0, s] * knots[0, n, j]
                for c in range(1, 4):
                    total += basis[c, s] * knots[c, n, j]
                out[row, j] = total
    for j in range(knots.shape[2]):
        total = basis_end[0] * knots[0, n_intervals - 1, j]
        for c in range(1, 4):
            total += basis_end[c] * knots[c, n_intervals - 1, j]
        out[n_intervals * n_sub, j] = total


def _hermite_basis(s: np.ndarray, period: float):
    """Cubic Hermite basis (rows: p0, m0, p1, m1) at normalised times s and its time derivatives."""
    s2, s3 = s * s, s * s * s
    value = np.array([2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2])
    rate = np.array([6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s]) / period
    second = np.array([12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2]) / period**2
    return value, rate, second


# --------------------------------------------------------------------------------------------
# blocks


@dataclasses.dataclass(frozen=True, eq=False)
class Block:
    """A block with named signals (python-control ``nlsys`` style).

    ``inputs`` and ``outputs`` are signal names local to the block; ``states`` names the rows of
    its state array, ``param_rows`` the rows of its parameter array (both (rows, BUS_WIDTH), one
    column per joint or friction model). ``divider``: the block runs every ``divider``
    velocity-loop ticks (1: 4 kHz, 2: 2 kHz); 0 marks a continuous-time block evaluated by the
    integrator. ``kind`` selects its kernel in the dispatcher.
    """

    name: str
    kind: int
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    states: tuple[str, ...] = ()
    param_rows: tuple[str, ...] = ()
    params: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, BUS_WIDTH)))
    initial_state: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, BUS_WIDTH)))
    divider: int = 1
    description: str = ""

    def __post_init__(self):
        if self.params.shape != (len(self.param_rows), BUS_WIDTH):
            raise ValueError(f"block {self.name}: params {self.params.shape} do not match rows {self.param_rows}")
        if self.initial_state.shape != (len(self.states), BUS_WIDTH):
            raise ValueError(f"block {self.name}: state {self.initial_state.shape} does not match {self.states}")

    def port(self, name: str) -> int:
        """Index of a port (inputs first, then outputs) in this block's row of the port table."""
        ports = self.inputs + self.outputs
        if name not in ports:
            raise Rx90Error(f"block {self.name!r} has no signal {name!r}; it has {list(ports)}")
        return ports.index(name)


def _rows(*rows_per_joint: np.ndarray) -> np.ndarray:
    out = np.zeros((len(rows_per_joint), BUS_WIDTH))
    for i, row in enumerate(rows_per_joint):
        row = np.asarray(row, float).reshape(-1)
        out[i, : row.shape[0]] = row
    return out


# Parameter-row indices of the controller blocks (numba reads them as compile-time constants).
RES_LSB = 0
PL_KP, PL_KI, PL_DT = 0, 1, 2
FF_KVF, FF_KAF, FF_A, FF_KV = 0, 1, 2, 3
VL_KV, VL_A_IN, VL_A_FB, VL_A_OUT = 0, 1, 2, 3
AMP_IMAX, AMP_LSB, AMP_DELAY = 0, 1, 2
FE_LIMIT = 6  # rows 0..5: T^-1


def micro_interpolator_block(settings: ControllerSettings) -> Block:
    """Cubic micro-interpolator, 250 Hz set-points -> 2 kHz (thesis 2.3). Reads its table, each sample
    ``setpoint_delay`` set-point periods late (the first set-point held before)."""
    delay = settings.setpoint_delay * settings.setpoint_divider
    return Block(
        "micro_interpolator", KIND_MICRO_INTERPOLATOR, inputs=(), outputs=("phi_i", "phid_i", "phidd_i"),
        param_rows=("delay",), params=_rows(np.full(N_JOINTS, float(delay))),
        divider=settings.position_divider,
        description="cubic interpolation of phi^(r), phid^(r) (250 Hz) to phi^(i), phid^(i), phidd^(i) (2 kHz)",
    )


def torque_feedforward_block(settings: ControllerSettings) -> Block:
    """Model-based torque feed-forward (a KUKA-like cabinet): i_tff = k_tff (T^T K^(m))^-1 tau_ff, tau_ff the
    model's inverse dynamics (thesis 4.12: rigid arm, rotor, spring, sliding friction) along the
    interpolated reference [A], read from row ``TABLE_TORQUE_CURRENT`` of the interpolator table with
    the micro-interpolator's delay; ``k_tff`` [-] per joint; ``rest`` [A]: the model's current at rest
    at the first set-point (gravity + spring), used while the delayed reference is held there
    (the driver sets it; zero here)."""
    delay = settings.setpoint_delay * settings.setpoint_divider
    return Block(
        "torque_feedforward", KIND_TORQUE_FEEDFORWARD, inputs=(), outputs=("current_tff",),
        param_rows=("k_tff", "delay", "rest"),
        params=_rows(settings.k_tff, np.full(N_JOINTS, float(delay)), np.zeros(N_JOINTS)),
        divider=settings.position_divider,
        description="i_tff = k_tff (T^T K)^-1 (M q_r'' + c + g + spring + friction)(q_r, q_r')",
    )


def resolver_block(settings: ControllerSettings) -> Block:
    """Resolver: motor angle quantised to 2 pi/counts [rad]; velocity from the R/D converter."""
    lsb = settings.resolver_lsb
    return Block(
        "resolver", KIND_RESOLVER, inputs=("phi", "phid"), outputs=("phi_meas", "phid_meas"),
        param_rows=("lsb",), params=_rows(np.full(N_JOINTS, lsb)), divider=1,
        description="resolver quantisation of the motor angle",
    )


def position_loop_block(settings: ControllerSettings) -> Block:
    """PI position loop at 2 kHz, thesis fig 2.5(a) with k_d = 0, plus velocity feed-forward."""
    dt = settings.position_divider / settings.velocity_rate_hz
    return Block(
        "position_loop", KIND_POSITION_LOOP, inputs=("phi_ref", "phid_ref", "phi_meas"),
        outputs=("velocity_command", "position_error"), states=("integral",),
        param_rows=("kp", "ki", "dt"), params=_rows(settings.kp, settings.ki, np.full(N_JOINTS, dt)),
        initial_state=np.zeros((1, BUS_WIDTH)), divider=settings.position_divider,
        description="eps = phi^(i) - phi_meas; velocity command = phid^(i) + kp eps + ki int eps",
    )


def feedforward_block(settings: ControllerSettings) -> Block:
    """Velocity and acceleration feed-forward, thesis fig 2.5(b); G_ff at the position rate."""
    dt = settings.position_divider / settings.velocity_rate_hz
    return Block(
        "feedforward", KIND_FEEDFORWARD, inputs=("phid_ref", "phidd_ref"),
        outputs=("current_vff", "current_aff", "velocity_aff"), states=("g_ff",),
        param_rows=("k_vf", "k_af", "a_ff", "kv"),
        params=_rows(settings.k_vf, settings.k_af, first_order_filter_coefficient(settings.tau_ff, dt), settings.kv),
        initial_state=np.zeros((1, BUS_WIDTH)), divider=settings.position_divider,
        description="i_vf = k_vf phid^(i); afc: i_af = G_ff k_af phidd^(i); afv: w_af = k_af/kv phidd^(i)",
    )


def velocity_loop_block(settings: ControllerSettings) -> Block:
    """Velocity loop at 4 kHz: G_in, G_fb, kv, G_out (thesis fig 2.4)."""
    dt = settings.velocity_period
    return Block(
        "velocity_loop", KIND_VELOCITY_LOOP, inputs=("velocity_command", "velocity_aff", "phid_meas"),
        outputs=("current_velocity_loop",), states=("g_in", "g_fb", "g_out"),
        param_rows=("kv", "a_in", "a_fb", "a_out"),
        params=_rows(settings.kv, first_order_filter_coefficient(settings.tau_in, dt),
                     first_order_filter_coefficient(settings.tau_fb, dt),
                     first_order_filter_coefficient(settings.tau_out, dt)),
        initial_state=np.zeros((3, BUS_WIDTH)), divider=1,
        description="i_v = G_out kv (G_in (w_cmd + w_af) - G_fb phid_meas)",
    )


def amplifier_block(settings: ControllerSettings) -> Block:
    """Current loop as an ideal amplifier: saturation at +-i_max, DAC quantisation, noise; with
    ``computation_delay`` 1 the command computed in a tick is applied in the next (its state)."""
    return Block(
        "amplifier", KIND_AMPLIFIER,
        inputs=("current_velocity_loop", "current_vff", "current_aff", "current_tff", "current_noise"),
        outputs=("current_command", "current"), states=("pending_command",), param_rows=("i_max", "lsb", "delay"),
        params=_rows(settings.max_current, settings.current_lsb, np.full(N_JOINTS, float(settings.computation_delay))),
        initial_state=np.zeros((1, BUS_WIDTH)), divider=1,
        description="i = DAC(clip(i_v + i_vf + i_af + i_tff, +-i_max)) (one tick late with computation_delay 1) + noise",
    )


def following_error_block(settings: ControllerSettings, gear_matrix: np.ndarray) -> Block:
    """Following-error monitor at 2 kHz: |T^-1 eps| against the joint-side limits [rad]."""
    T_inv = np.linalg.inv(gear_matrix)
    params = np.zeros((7, BUS_WIDTH))
    params[:6, :6] = T_inv
    params[FE_LIMIT, :6] = settings.following_error_limit
    return Block(
        "following_error", KIND_FOLLOWING_ERROR, inputs=("position_error",), outputs=("joint_following_error",),
        param_rows=("T_inv_1", "T_inv_2", "T_inv_3", "T_inv_4", "T_inv_5", "T_inv_6", "limit"), params=params,
        divider=settings.position_divider,
        description="emergency stop when |T^-1 eps| exceeds following_error_limit",
    )


def noise_block() -> Block:
    """Current noise source: reads the pre-drawn (seeded) noise table, one row per 4 kHz tick."""
    return Block("current_noise", KIND_NOISE, inputs=(), outputs=("current_noise",), divider=1,
                 description="seeded white current noise [A]")


# --------------------------------------------------------------------------------------------
# kernels: kernel(bus, io, p, x); io = this block's row of the port table (inputs, then outputs)


@numba.njit(cache=True)
def torque_feedforward_kernel(bus, io, p, table, m):
    """current_tff = k_tff x row TABLE_TORQUE_CURRENT of the interpolator table at sample m - delay
    (before the first sample the rest current p[2], as the micro-interpolator holds the first
    set-point at rest; the last sample after) [A]."""
    last = table.shape[0] - 1
    row = m - int(p[1, 0])
    if row < 0:
        for j in range(N_JOINTS):
            bus[io[0], j] = p[0, j] * p[2, j]
        return
    row = last if row > last else row
    for j in range(N_JOINTS):
        bus[io[0], j] = p[0, j] * table[row, TABLE_TORQUE_CURRENT, j]


@numba.njit(cache=True)
def micro_interpolator_kernel(bus, io, table, m):
    """Copy the 2 kHz sample m of the interpolator table (m, rows, width) to phi_i, phid_i, phidd_i
    (m < 0: the first set-point, at rest)."""
    if m < 0:
        for j in range(N_JOINTS):
            bus[io[0], j] = table[0, 0, j]
            bus[io[1], j] = 0.0
            bus[io[2], j] = 0.0
        return
    last = table.shape[0] - 1
    if m > last:
        for j in range(N_JOINTS):
            bus[io[0], j] = table[last, 0, j]
            bus[io[1], j] = 0.0
            bus[io[2], j] = 0.0
    else:
        for j in range(N_JOINTS):
            bus[io[0], j] = table[m, 0, j]
            bus[io[1], j] = table[m, 1, j]
            bus[io[2], j] = table[m, 2, j]


@numba.njit(cache=True)
def resolver_kernel(bus, io, p):
    """phi_meas = lsb round(phi / lsb); phid_meas = phid."""
    for j in range(N_JOINTS):
        lsb = p[RES_LSB, j]
        phi = bus[io[0], j]
        bus[io[2], j] = lsb * math.floor(phi / lsb + 0.5) if lsb > 0.0 else phi
        bus[io[3], j] = bus[io[1], j]


@numba.njit(cache=True)
def position_loop_kernel(bus, io, p, x):
    """eps = phi_ref - phi_meas; I += eps dt; w_cmd = phid_ref + kp eps + ki I (thesis fig 2.5a)."""
    for j in range(N_JOINTS):
        eps = bus[io[0], j] - bus[io[2], j]
        x[0, j] += eps * p[PL_DT, j]
        bus[io[3], j] = bus[io[1], j] + p[PL_KP, j] * eps + p[PL_KI, j] * x[0, j]
        bus[io[4], j] = eps


@numba.njit(cache=True)
def feedforward_kernel(bus, io, p, x):
    """i_vf = k_vf phid; i_af = G_ff(k_af phidd) (afc path); w_af = k_af phidd / kv (afv path).

    Both acceleration paths are computed; the wiring decides which one reaches the loop
    (thesis fig 2.5b: k_afc to the current via G_ff, or k_afv to the velocity-loop input).
    """
    for j in range(N_JOINTS):
        bus[io[2], j] = p[FF_KVF, j] * bus[io[0], j]
        accel_current = p[FF_KAF, j] * bus[io[1], j]
        a = p[FF_A, j]
        x[0, j] = a * x[0, j] + (1.0 - a) * accel_current
        bus[io[3], j] = x[0, j]
        bus[io[4], j] = accel_current / p[FF_KV, j] if p[FF_KV, j] != 0.0 else 0.0


@numba.njit(cache=True)
def velocity_loop_kernel(bus, io, p, x):
    """i_v = G_out(kv (G_in(w_cmd + w_af) - G_fb(phid_meas))), first-order filters (fig 2.4)."""
    for j in range(N_JOINTS):
        a_in, a_fb, a_out = p[VL_A_IN, j], p[VL_A_FB, j], p[VL_A_OUT, j]
        x[0, j] = a_in * x[0, j] + (1.0 - a_in) * (bus[io[0], j] + bus[io[1], j])
        x[1, j] = a_fb * x[1, j] + (1.0 - a_fb) * bus[io[2], j]
        x[2, j] = a_out * x[2, j] + (1.0 - a_out) * p[VL_KV, j] * (x[0, j] - x[1, j])
        bus[io[3], j] = x[2, j]


@numba.njit(cache=True)
def amplifier_kernel(bus, io, p, x):
    """i_cmd = DAC(clip(sum, +-i_max)); i = i_cmd + noise (ideal current loop, thesis 2.3); with the
    computation delay the applied command is the one computed a tick before (held in x[0])."""
    for j in range(N_JOINTS):
        command = bus[io[0], j] + bus[io[1], j] + bus[io[2], j] + bus[io[3], j]
        i_max = p[AMP_IMAX, j]
        if command > i_max:
            command = i_max
        elif command < -i_max:
            command = -i_max
        lsb = p[AMP_LSB, j]
        if lsb > 0.0:
            command = lsb * math.floor(command / lsb + 0.5)
        if p[AMP_DELAY, j] > 0.0:
            command, x[0, j] = x[0, j], command
        bus[io[5], j] = command
        bus[io[6], j] = command + bus[io[4], j]


@numba.njit(cache=True)
def following_error_kernel(bus, io, p):
    """Joint-side error T^-1 eps; returns the first joint (0-based) over its limit, or -1."""
    tripped = -1
    for i in range(N_JOINTS):
        error = 0.0
        for j in range(N_JOINTS):
            error += p[i, j] * bus[io[0], j]
        bus[io[1], i] = error
        if tripped < 0 and abs(error) > p[FE_LIMIT, i]:
            tripped = i
    return tripped


@numba.njit(cache=True)
def noise_kernel(bus, io, table, k):
    """current_noise = table[k] (zeros when noise is off)."""
    row = min(k, table.shape[0] - 1)
    for j in range(N_JOINTS):
        bus[io[0], j] = table[row, j]
