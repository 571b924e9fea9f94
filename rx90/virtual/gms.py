"""Generalised Maxwell-slip friction (Al-Bender, Lampaert & Swevers 2005): the virtual robot's joint friction.

A family the model does not have (the model's friction is the thesis's sliding laws 3.48/3.50 with
LuGre or arctan pre-sliding). Per friction site (a gear or bearing), N elementary slip elements in
parallel, each a spring k_i [N·m/rad] in series with a slip block of maximal force W_i s(v)
[N·m], plus a viscous term:

    F = sum_i F_i + f_v(v)

* element i **sticks**: dF_i = k_i dx (pre-sliding, elastic);
* when |F_i| reaches W_i s(v) it **slips**: F_i relaxes toward sign(v) W_i s(v) at the rate C
  [1/s] (frictional memory/lag, Al-Bender et al. eq. 5), dF_i = (sign(v) W_i s(v) - F_i) (1 - e^(-C dt));
* a slipping element sticks again when the motion reverses.

The elements break one after another at their own displacements W_i / k_i, so a reversal inside
pre-sliding retraces a hysteresis loop with non-local memory (inner loops close on the outer
ones: the elements' states are the memory), and in steady sliding the torque is W s(v) + f_v(v),
the Stribeck curve. Its shape is this plant's own (not thesis 3.35): s(v) = r + (1 - r) / (1 +
(|v| / v_s)^delta), r the residual boundary-lubrication fraction at high speed.

Viscous law f_v (own, not thesis 3.40): ``gear``: c_lin v + c_pow sign(v) |v|^eps; ``bearing``:
T_vl tanh(v / v_l). Load law: every slip limit is scaled by 1 + kappa (|tau_t| / T_max)^1.5, tau_t
the torque the transmission carries. Temperature law: f_v scaled by the Vogel factor
exp(B / (T - T_V) - B / (T_ref - T_V)) [°C]; asperity limits by 1 - a_T (T - T_ref).

Public API: ``GmsSite`` (one site's parameters, ``steady_torque``, ``as_dict``/``from_dict``), ``gms_step`` (numba kernel,
all sites of a robot, one step), ``GmsState``, ``simulate_displacement`` (a displacement history
through one site, for tests and figures).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

N_ELEMENTS = 5
VISCOUS_GEAR = 0
VISCOUS_BEARING = 1
#: Vogel temperature law of the lubricant: B [K], T_V [°C] (mineral gear oil, viscosity ~halves per 15 K).
VOGEL_B = 900.0
VOGEL_TV = -110.0
REFERENCE_DEGC = 20.0


@dataclass(frozen=True)
class GmsSite:
    """One friction site: elements (k [N·m/rad], W [N·m]), Stribeck s(v), viscous law, lag rate.

    ``stiffness`` (N,), ``limit`` (N,) static slip forces W_i; ``residual`` r; ``stribeck_velocity``
    v_s [rad/s]; ``stribeck_power`` delta; ``lag_rate`` C [1/s]; ``viscous_kind`` (0 gear, 1
    bearing); ``viscous`` (c_lin, c_pow, eps) or (T_vl, v_l, 0); ``load_gain`` kappa,
    ``max_torque`` T_max [N·m]; ``asperity_temperature`` a_T [1/K].
    """

    stiffness: np.ndarray
    limit: np.ndarray
    residual: float
    stribeck_velocity: float
    stribeck_power: float
    lag_rate: float
    viscous_kind: int
    viscous: tuple
    load_gain: float
    max_torque: float
    asperity_temperature: float = 0.001

    @property
    def static_torque(self) -> float:
        return float(np.sum(self.limit))

    def stribeck(self, v) -> np.ndarray:
        v = np.abs(np.asarray(v, float))
        return self.residual + (1.0 - self.residual) / (1.0 + (v / self.stribeck_velocity) ** self.stribeck_power)

    def viscous_torque(self, v) -> np.ndarray:
        v = np.asarray(v, float)
        a, b, c = self.viscous
        if self.viscous_kind == VISCOUS_BEARING:
            return a * np.tanh(v / b)
        return a * v + b * np.sign(v) * np.abs(v) ** c

    def steady_torque(self, v) -> np.ndarray:
        """Steady sliding torque at velocity v [rad/s] (no load, reference temperature) [N·m]."""
        v = np.asarray(v, float)
        return np.sign(v) * self.static_torque * self.stribeck(v) + self.viscous_torque(v)

    def as_dict(self) -> dict:
        return {"elements_stiffness_Nm_per_rad": self.stiffness.tolist(), "elements_limit_Nm": self.limit.tolist(),
                "residual": self.residual, "stribeck_velocity": self.stribeck_velocity,
                "stribeck_power": self.stribeck_power, "lag_rate_per_s": self.lag_rate,
                "viscous_kind": "bearing" if self.viscous_kind == VISCOUS_BEARING else "gear",
                "viscous": list(self.viscous), "load_gain": self.load_gain, "max_torque_Nm": self.max_torque,
                "asperity_temperature_per_K": self.asperity_temperature,
                "presliding_stiffness_Nm_per_rad": float(np.sum(self.stiffness))}

    @classmethod
    def from_dict(cls, d: dict) -> "GmsSite":
        """The site :meth:`as_dict` wrote (a truth sidecar's ``this_robot.friction_sites`` entry)."""
        return cls(stiffness=np.asarray(d["elements_stiffness_Nm_per_rad"], float),
                   limit=np.asarray(d["elements_limit_Nm"], float), residual=float(d["residual"]),
                   stribeck_velocity=float(d["stribeck_velocity"]), stribeck_power=float(d["stribeck_power"]),
                   lag_rate=float(d["lag_rate_per_s"]),
                   viscous_kind=VISCOUS_BEARING if d["viscous_kind"] == "bearing" else VISCOUS_GEAR,
                   viscous=tuple(float(x) for x in d["viscous"]), load_gain=float(d["load_gain"]),
                   max_torque=float(d["max_torque_Nm"]), asperity_temperature=float(d["asperity_temperature_per_K"]))


# Packed per-site parameter rows (one column per site), read by the kernel.
P_RESIDUAL, P_VS, P_POWER, P_LAG, P_VKIND, P_V0, P_V1, P_V2, P_LOAD, P_TMAX, P_AT, P_LEVEL, P_COULOMB = range(13)
# the mesh-position modulation of the slip limits (the ``gear_friction`` effect; amplitude 0: off): the
# plant sets P_LEVEL = 1 + amplitude sin(order x + phase) from the site's joint-side position x each tick
P_MESH_AMP, P_MESH_ORDER, P_MESH_PHASE = 13, 14, 15
N_SITE_PARAMS = 16


def pack_sites(sites: list[GmsSite]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(params (N_SITE_PARAMS, m), stiffness (m, N + 1), limit (m, N + 1)) for :func:`gms_step`.

    ``P_LEVEL`` multiplies every slip limit (1: as drawn). The extra last element (limit
    ``P_COULOMB``, 0 unless the ``coulomb`` effect sets it) is a plain Coulomb block: its limit does
    not follow the Stribeck curve, its spring is as stiff as the site's stiffest element."""
    m = len(sites)
    params = np.zeros((N_SITE_PARAMS, m))
    k = np.zeros((m, N_ELEMENTS + 1))
    W = np.zeros((m, N_ELEMENTS + 1))
    for s, site in enumerate(sites):
        params[:, s] = (site.residual, site.stribeck_velocity, site.stribeck_power, site.lag_rate, site.viscous_kind,
                        *site.viscous, site.load_gain, site.max_torque, site.asperity_temperature, 1.0, 0.0,
                        0.0, 0.0, 0.0)
        k[s, :N_ELEMENTS], W[s, :N_ELEMENTS] = site.stiffness, site.limit
        k[s, N_ELEMENTS] = float(np.max(site.stiffness))
    return params, k, W


@numba.njit(cache=True)
def vogel_factor(temperature_degc):
    """Viscosity ratio eta(T) / eta(T_ref), Vogel's law (own temperature law)."""
    return math.exp(VOGEL_B / (temperature_degc - VOGEL_TV) - VOGEL_B / (REFERENCE_DEGC - VOGEL_TV))


@numba.njit(cache=True)
def gms_step(force, slipping, dx, dt, load, temperature, params, stiffness, limit, out):
    """Advance every site by a displacement dx[s] over dt; out[s] = its friction torque [N·m].

    ``force`` (m, N) element forces, ``slipping`` (m, N) 0 stick / +-1 slipping direction,
    ``dx`` (m,) joint-side displacement of each site over the step [rad], ``load`` (m,) transmitted
    torque [N·m], ``temperature`` (m,) [°C].
    """
    m = force.shape[0]
    for s in range(m):
        v = dx[s] / dt
        av = abs(v)
        r = params[P_RESIDUAL, s]
        shape = r + (1.0 - r) / (1.0 + (av / params[P_VS, s]) ** params[P_POWER, s])
        scale = params[P_LEVEL, s] * (1.0 + params[P_LOAD, s] * (abs(load[s]) / params[P_TMAX, s]) ** 1.5)
        scale *= 1.0 - params[P_AT, s] * (temperature[s] - REFERENCE_DEGC)
        relax = 1.0 - math.exp(-params[P_LAG, s] * dt)
        direction = 1.0 if dx[s] > 0.0 else (-1.0 if dx[s] < 0.0 else 0.0)
        total = 0.0
        last = force.shape[1] - 1
        for i in range(force.shape[1]):
            cap = limit[s, i] * scale * shape if i < last else params[P_COULOMB, s]
            state = slipping[s, i]
            if state != 0.0 and direction != 0.0 and direction != state:
                state = 0.0  # reversal: the element sticks again
            if state == 0.0:
                f = force[s, i] + stiffness[s, i] * dx[s]
                if f > cap:
                    f = cap
                    state = 1.0
                elif f < -cap:
                    f = -cap
                    state = -1.0
            else:
                f = force[s, i] + (state * cap - force[s, i]) * relax
            force[s, i] = f
            slipping[s, i] = state
            total += f
        visc = vogel_factor(temperature[s])
        if params[P_VKIND, s] == VISCOUS_BEARING:
            total += visc * params[P_V0, s] * math.tanh(v / params[P_V1, s])
        else:
            total += visc * (params[P_V0, s] * v + params[P_V1, s] * direction * av ** params[P_V2, s])
        out[s] = total


def simulate_displacement(site: GmsSite, x: np.ndarray, dt: float, *, load: float = 0.0,
                          temperature: float = REFERENCE_DEGC) -> np.ndarray:
    """The friction torque [N·m] along a displacement history x (n,) [rad] sampled every dt [s]."""
    params, k, W = pack_sites([site])
    force = np.zeros((1, N_ELEMENTS + 1))
    slipping = np.zeros((1, N_ELEMENTS + 1))
    out = np.zeros(1)
    load_a = np.array([load], float)
    temp_a = np.array([temperature], float)
    torque = np.zeros(x.size)
    dx = np.zeros(1)
    for n in range(1, x.size):
        dx[0] = x[n] - x[n - 1]
        gms_step(force, slipping, dx, dt, load_a, temp_a, params, k, W, out)
        torque[n] = out[0]
    return torque
