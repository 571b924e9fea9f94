"""The drive's velocity loop on one two-mass joint, as the cabinet kernel runs it: margins and stability.

The loop per velocity tick (h = 1 / velocity rate), exactly the order of :func:`rx90.virtual.plant.cabinet_tick`:

::

    phi_k (motor angle at the tick's start) -> v_k = (phi_k - phi_(k-1)) / h -> G_fb (Tustin, tau_fb)
    -> e_k = -w_fb -> G_out (Tustin, tau_out) of kv e_k -> one tick computation delay
    -> current loop a i_(k-1) + (1 - a) u_k, a = exp(-2 pi f_c h) -> torque k_t i_k held over the tick (ZOH)
    -> two-mass joint (motor side): J_R phi'' = tau - k_s (phi - phi_L) - d_s (phi' - phi_L'),
                                    M_L phi_L'' = k_s (phi - phi_L) + d_s (phi' - phi_L')

with the transmission's joint-side stiffness k and damping d and the link inertia M_jj referred to the
motor by the gear ratio n (k_s = k / n², d_s = d / n², M_L = M_jj / n²; J_R the rotor's axial inertia).
Friction, the position loop (a few Hz) and the current limit are left out (small-signal loop).

Open loop L(z) = kv k_t G_out(z) z^-1 G_cur(z) P(z) D(z) G_fb(z), P the ZOH-discretised plant (torque to
motor angle), D = (1 - z^-1) / h; margins from its frequency response on the unit circle up to the
Nyquist frequency; stability from the closed loop's eigenvalues (its transition matrix built tick by
tick from the same update as the kernel), the rigid-body translation (eigenvalue 1, the position the
velocity loop does not hold) removed.

Public API: ``LoopJoint``, ``open_loop``, ``closed_loop_poles``, ``closed_loop_radius``, ``closed_loop_damping``,
``margins``, ``acceptable``, ``MARGIN_GM_DB``,
``MARGIN_PM_DEG``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

#: The commissioning margins: gain margin >= 6 dB (a factor 2) and phase margin >= 30 deg, the usual
#: minimum for a servo loop (S. Skogestad & I. Postlethwaite, Multivariable Feedback Control, 2nd ed.,
#: 2005, sec. 2.4.3: "typically we require GM > 2 and PM > 30 deg"; G. Ellis, Control System Design
#: Guide, 4th ed., 2012, ch. 3 gives PM 30-60 deg and GM of 6 dB or more as the practical range).
MARGIN_GM_DB = 6.0
MARGIN_PM_DEG = 30.0


@dataclass(frozen=True)
class LoopJoint:
    """One joint's velocity loop (motor side, SI): rotor J_R [kg m²], link M_L [kg m²] (M_jj / n²),
    transmission k_s [N m/rad] and d_s [N m s/rad] (k / n², d / n²; k_s = inf: rigid), kv [A s/rad],
    k_t [N m/A], filters tau_fb, tau_out [s] (0: none), current-loop bandwidth [Hz], tick h [s]."""

    J_R: float
    M_L: float
    k_s: float
    d_s: float
    kv: float
    k_t: float
    tau_fb: float
    tau_out: float
    current_bandwidth_hz: float
    h: float


def _plant(p: LoopJoint):
    """ZOH discretisation (Ad, Bd) of torque -> [phi, phi', phi_L, phi_L'] (rigid, k_s = inf: [phi, phi'])."""
    if not np.isfinite(p.k_s):
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        B = np.array([0.0, 1.0 / (p.J_R + p.M_L)])
    else:
        A = np.array([[0.0, 1.0, 0.0, 0.0],
                      [-p.k_s / p.J_R, -p.d_s / p.J_R, p.k_s / p.J_R, p.d_s / p.J_R],
                      [0.0, 0.0, 0.0, 1.0],
                      [p.k_s / p.M_L, p.d_s / p.M_L, -p.k_s / p.M_L, -p.d_s / p.M_L]])
        B = np.array([0.0, 1.0 / p.J_R, 0.0, 0.0])
    nx = len(B)
    E = expm(np.block([[A, B[:, None]], [np.zeros((1, nx + 1))]]) * p.h)
    return E[:nx, :nx], E[:nx, nx]


def _tustin(tau: float, h: float) -> tuple[float, float]:
    """As the plant's: y_k = a y_(k-1) + b (u_k + u_(k-1)); tau = 0 passes through (a = 0, b = 0.5)."""
    return ((2 * tau - h) / (2 * tau + h), h / (2 * tau + h)) if tau > 0 else (0.0, 0.5)


def open_loop(p: LoopJoint, f_hz) -> np.ndarray:
    """The open loop L(e^(j 2 pi f h)) at ``f_hz`` (0 < f <= Nyquist), broken at the velocity error."""
    Ad, Bd = _plant(p)
    f = np.atleast_1d(np.asarray(f_hz, float))
    z = np.exp(1j * 2 * math.pi * f * p.h)
    zi = 1.0 / z
    a_f, b_f = _tustin(p.tau_fb, p.h)
    a_o, b_o = _tustin(p.tau_out, p.h)
    a_c = math.exp(-2 * math.pi * p.current_bandwidth_hz * p.h)
    G_fb = np.ones_like(z) if p.tau_fb <= 0 else b_f * (1 + zi) / (1 - a_f * zi)
    G_out = np.ones_like(z) if p.tau_out <= 0 else b_o * (1 + zi) / (1 - a_o * zi)
    G_cur = (1 - a_c) / (1 - a_c * zi)
    nx = len(Bd)
    P = np.linalg.solve(z[:, None, None] * np.eye(nx) - Ad, np.broadcast_to(Bd[:, None], (z.size, nx, 1)))[:, 0, 0]
    D = (1 - zi) / p.h
    return p.kv * p.k_t * G_out * zi * G_cur * P * D * G_fb


def _tick_matrix(p: LoopJoint) -> np.ndarray:
    """The closed loop's one-tick transition matrix, state [x (4, rigid 2), phi_(k-1), w_fb, v_(k-1), i_v,
    kv e_(k-1), pending command, actual current], each column one tick of the kernel's update."""
    Ad, Bd = _plant(p)
    a_f, b_f = _tustin(p.tau_fb, p.h)
    a_o, b_o = _tustin(p.tau_out, p.h)
    a_c = math.exp(-2 * math.pi * p.current_bandwidth_hz * p.h)

    nx = len(Bd)

    def tick(s):
        x, (prev, yf, uf, yo, uo, pend, act) = s[:nx], s[nx:]
        phi = x[0]
        v = (phi - prev) / p.h
        yf = v if p.tau_fb <= 0 else a_f * yf + b_f * (v + uf)
        u = p.kv * (0.0 - yf)
        yo = u if p.tau_out <= 0 else a_o * yo + b_o * (u + uo)
        applied, pend = pend, yo
        act = a_c * act + (1 - a_c) * applied
        x = Ad @ x + Bd * (p.k_t * act)
        return np.concatenate([x, [phi, yf, v, yo, u, pend, act]])

    n = nx + 7
    return np.column_stack([tick(np.eye(n)[i]) for i in range(n)])


def closed_loop_poles(p: LoopJoint) -> np.ndarray:
    """The closed loop's eigenvalues (z plane), the rigid translation (eigenvalue 1) removed."""
    A = _tick_matrix(p)
    nx = A.shape[0] - 7
    shift = np.zeros(A.shape[0])
    shift[[0, nx] if nx == 2 else [0, 2, nx]] = 1.0  # phi, phi_L and phi_(k-1) moved together: nothing changes
    Q, _ = np.linalg.qr(np.column_stack([shift, np.eye(A.shape[0])]))
    return np.linalg.eigvals((Q.T @ A @ Q)[1:, 1:])


def closed_loop_radius(p: LoopJoint) -> float:
    """The largest closed-loop eigenvalue modulus (< 1: stable)."""
    return float(np.max(np.abs(closed_loop_poles(p))))


def closed_loop_damping(p: LoopJoint) -> float:
    """The smallest damping ratio of the closed loop's oscillatory poles (s = ln z / h; < 0: unstable)."""
    z = closed_loop_poles(p)
    z = z[(np.abs(z.imag) > 1e-9) & (np.abs(z) > 1e-9)]
    if z.size == 0:
        return 1.0
    s = np.log(z) / p.h
    return float(np.min(-s.real / np.abs(s)))


def margins(p: LoopJoint, n_points: int = 6000) -> dict:
    """Gain margin [dB] (smallest over the phase crossings of -180 deg), phase margin [deg] (smallest
    over the gain crossings of the angular distance of L from -1: a resonance's extra crossings count;
    whether the loop is stable at all is the eigenvalue radius'), the lowest crossover [Hz], and the
    closed loop's eigenvalue radius."""
    nyquist = 0.5 / p.h
    f = np.geomspace(0.1, nyquist, n_points)
    L = open_loop(p, f)
    mag = np.abs(L)
    phase = np.unwrap(np.angle(L))
    gm = math.inf
    # phase crossings of -180 (mod 360): where (phase + 180) / 360 passes an integer
    turns = (phase + math.pi) / (2 * math.pi)
    for i in np.nonzero(np.floor(turns[:-1]) != np.floor(turns[1:]))[0]:
        w = (np.round(turns[i + 1]) if np.floor(turns[i + 1]) > np.floor(turns[i]) else np.round(turns[i])) - turns[i]
        t = w / (turns[i + 1] - turns[i])
        m = math.exp((1 - t) * math.log(mag[i]) + t * math.log(mag[i + 1]))
        gm = min(gm, -20 * math.log10(m))
    if abs(L[-1].imag) < 1e-9 * max(mag[-1], 1e-300) and L[-1].real < 0:  # at Nyquist L is real
        gm = min(gm, -20 * math.log10(mag[-1]))
    pm, crossover = math.inf, math.nan
    above = mag >= 1.0
    for i in np.nonzero(above[:-1] != above[1:])[0]:
        t = -math.log(mag[i]) / (math.log(mag[i + 1]) - math.log(mag[i]))
        ph = (1 - t) * phase[i] + t * phase[i + 1]
        margin = 180.0 - abs((math.degrees(ph) + 180.0) % 360.0 - 180.0)  # angular distance from -1
        pm = min(pm, margin)
        if math.isnan(crossover):
            crossover = math.exp((1 - t) * math.log(f[i]) + t * math.log(f[i + 1]))
    return {"gain_margin_dB": gm, "phase_margin_deg": pm, "crossover_hz": crossover,
            "radius": closed_loop_radius(p), "damping": closed_loop_damping(p)}


def acceptable(m: dict) -> bool:
    """The commissioning criterion: a stable closed loop with both margins (:data:`MARGIN_GM_DB`,
    :data:`MARGIN_PM_DEG`)."""
    return m["radius"] < 1.0 and m["gain_margin_dB"] >= MARGIN_GM_DB and m["phase_margin_deg"] >= MARGIN_PM_DEG
