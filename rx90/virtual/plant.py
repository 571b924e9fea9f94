"""The virtual robot's closed loop: this robot's MuJoCo arm driven by the cabinet as it runs (one kernel).

Signal flow per velocity-loop tick k (4 kHz, h_v = 250 µs), all in :func:`cabinet_tick` (numba):

::

    250 Hz set-points q_r --T--> phi_r --Catmull-Rom (2 kHz)--> phi_i, phi_i', phi_i''
                                                                  |
    resolver phi_meas = lsb floor(phi / lsb) ----(-)--> PI position loop (2 kHz) --> w_cmd
    R/D velocity (phi_k - phi_(k-1)) / h_v ---> G_fb (Tustin) --(-)--> G_in (Tustin) -> kv -> G_out
    feed-forward k_af phi_i'' -> G_ff (Tustin, "afc") + k_vf phi_i'           |
                                                   clip, DAC --> one-tick computation delay
                                                   --> current loop (first order, 1-1.6 kHz)
                                                   --> K_true i on the rotor (+ ripple, cogging)
    friction: generalised Maxwell-slip per site (rotor or joint coordinate, gms.gms_step)
    backlash: dead-zone transmission of one joint (effect), thermal state per joint (effect)
    --> MuJoCo mj_step x 4 (62.5 µs, implicitfast) with the torques held over the tick

The interpolator does not use the set-point velocities: it builds its own tangents from the
250 Hz positions (centred differences, Catmull-Rom), as a cabinet that receives positions over
the field bus. Filters are discretised by the bilinear (Tustin) rule, not the model's exact pole.
Gains are this robot's (a few % off the config, :mod:`rx90.virtual.robot`).

Sensors: resolver truncation to counts; the measured current is the actual current plus
coloured noise (white + three first-order low-passed components at 0.6, 6 and 60 Hz, a 1/f-like
spectrum) quantised by the ADC (``current_lsb``); drive temperatures (0.1 K).

Public API: ``Plant(robot, effects, *, timestep, accelerometer)`` (``run(...) -> PlantRun``,
``temperature_degC``, ``tcp_positions(q)``, ``tcp_poses(q)``), ``PlantRun``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numba
import numpy as np
from scipy.signal import lfilter

import ctypes
import glob
import os

from rx90.errors import Rx90Error
from rx90.virtual.arm import DEFAULT_TIMESTEP_S, ArmModel
from rx90.virtual.gms import N_ELEMENTS, P_COULOMB, P_LEVEL, P_LOAD, P_MESH_AMP, P_MESH_ORDER, P_MESH_PHASE, pack_sites
from rx90.virtual.gms import gms_step as _gms
from rx90.virtual.robot import ThisRobot

N_JOINTS = 6
AMBIENT_DEGC = 20.0
TEMPERATURE_RESOLUTION_K = 0.1

# controller parameter rows (cp[row, joint])
(C_KP, C_KI, C_KV, C_IN_A, C_IN_B, C_FB_A, C_FB_B, C_OUT_A, C_OUT_B, C_FF_A, C_FF_B, C_KVF, C_KAF, C_IMAX, C_DAC,
 C_FE, C_KT, C_CUR_A, C_RES, C_AFV, C_ADC, C_R_TH, C_C_TH, C_RIP_A, C_RIP_P, C_RIP2_A, C_RIP2_P, C_COG_A, C_COG_P,
 C_BL_GAP, C_BL_K, C_KTRANS) = range(32)
N_CP = 32
# state rows (st[row, joint])
(S_INT, S_IN, S_IN_U, S_FB, S_FB_U, S_OUT, S_OUT_U, S_FF, S_FF_U, S_PEND, S_ACT, S_PHI_PREV, S_WCMD, S_IAF, S_IVF,
 S_TEMP, S_POWER) = range(17)
N_ST = 17
# log columns
L_PHI, L_CUR, L_Q, L_QD, L_TEMP, L_CMD = 0, 6, 12, 18, 24, 30
N_LOG = 36


def _load_mj_step():
    """MuJoCo's C ``mj_step(const mjModel*, mjData*)`` as a ctypes function numba can call in its loop."""
    folder = os.path.dirname(mujoco.__file__)
    names = sorted(glob.glob(os.path.join(folder, "libmujoco.so*")) + glob.glob(os.path.join(folder, "libmujoco*.dylib")))
    if not names:
        raise Rx90Error(f"MuJoCo's shared library was not found in {folder}")
    function = ctypes.CDLL(names[0]).mj_step
    function.argtypes = [ctypes.c_uint64, ctypes.c_uint64]
    function.restype = None
    return function


MJ_STEP = _load_mj_step()


def _tustin(tau: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """First-order low-pass 1/(tau s + 1) by the bilinear (Tustin) rule, y_k = a y_(k-1) + b (u_k + u_(k-1)),
    a = (2 tau - h) / (2 tau + h), b = h / (2 tau + h); tau = 0 is marked by b = 0.5 and passes u through."""
    tau = np.asarray(tau, float)
    a = np.where(tau > 0, (2 * tau - h) / (2 * tau + h), 0.0)
    b = np.where(tau > 0, h / (2 * tau + h), 0.5)
    return a, b


@numba.njit(cache=True)
def _filter(st, row, urow, j, a, b, u, passthrough):
    if passthrough:
        st[row, j] = u
    else:
        st[row, j] = a * st[row, j] + b * (u + st[urow, j])
    st[urow, j] = u
    return st[row, j]


@numba.njit(cache=True)
def cabinet_tick(k, qpos, qvel, ten_len, ten_vel, ctrl, qfrc, sensordata, cp, T, Tinv, ip, st, ref, noise,
                 gp, gk, gW, gforce, gslip, gx, tick, log, sensor_log):
    """One velocity-loop tick: sensors, controller, friction and effects; returns the tripped joint or -1.

    ``ip`` rows: 0 q_adr, 1 qd_adr, 2 phi_adr, 3 phid_adr, 4 gear tendon, 5 site qpos, 6 site dof,
    7 site tendon, 8 site joint (thermal node), 9 flags (ip[9, 0] afv, [9, 1] backlash joint or -1,
    [9, 2] position divider, [9, 3] ripple order, [9, 4] cogging order, [9, 5] ripple 2nd order).
    ``tick`` (0 h_v, 1 h_p, 2 ratio unused, 3.. site ratios).
    """
    h = tick[0]
    hp = tick[1]
    m_sites = gforce.shape[0]
    divider = ip[9, 2]
    tripped = -1
    # ---- sensors
    for j in range(N_JOINTS):
        phi = qpos[ip[2, j]]
        lsb = cp[C_RES, j]
        log[k, L_PHI + j] = lsb * math.floor(phi / lsb)
        log[k, L_Q + j] = qpos[ip[0, j]]
        log[k, L_QD + j] = qvel[ip[1, j]]
    for i in range(sensordata.shape[0]):
        sensor_log[k, i] = sensordata[i]
    # ---- position loop and feed-forward (2 kHz)
    if k % divider == 0:
        mi = k // divider
        if mi >= ref.shape[0]:
            mi = ref.shape[0] - 1
        for j in range(N_JOINTS):
            eps = ref[mi, 0, j] - log[k, L_PHI + j]
            st[S_INT, j] += eps * hp
            st[S_WCMD, j] = ref[mi, 1, j] + cp[C_KP, j] * eps + cp[C_KI, j] * st[S_INT, j]
            st[S_IVF, j] = cp[C_KVF, j] * ref[mi, 1, j]
            accel = cp[C_KAF, j] * ref[mi, 2, j]
            st[S_IAF, j] = _filter(st, S_FF, S_FF_U, j, cp[C_FF_A, j], cp[C_FF_B, j], accel, cp[C_FF_B, j] == 0.5)
            if ip[9, 0] == 1:
                st[S_IAF, j] = 0.0
                st[S_WCMD, j] += accel / cp[C_KV, j]
        for i in range(N_JOINTS):
            error = 0.0
            for j in range(N_JOINTS):
                error += Tinv[i, j] * (ref[mi, 0, j] - log[k, L_PHI + j])
            if tripped < 0 and abs(error) > cp[C_FE, i]:
                tripped = i
    # ---- velocity loop (4 kHz), DAC, one-tick computation delay, current loop
    for j in range(N_JOINTS):
        phi = qpos[ip[2, j]]
        velocity = (phi - st[S_PHI_PREV, j]) / h if k > 0 else qvel[ip[3, j]]
        st[S_PHI_PREV, j] = phi
        w_in = _filter(st, S_IN, S_IN_U, j, cp[C_IN_A, j], cp[C_IN_B, j], st[S_WCMD, j], cp[C_IN_B, j] == 0.5)
        w_fb = _filter(st, S_FB, S_FB_U, j, cp[C_FB_A, j], cp[C_FB_B, j], velocity, cp[C_FB_B, j] == 0.5)
        i_v = _filter(st, S_OUT, S_OUT_U, j, cp[C_OUT_A, j], cp[C_OUT_B, j], cp[C_KV, j] * (w_in - w_fb),
                      cp[C_OUT_B, j] == 0.5)
        command = i_v + st[S_IAF, j] + st[S_IVF, j]
        i_max = cp[C_IMAX, j]
        if command > i_max:
            command = i_max
        elif command < -i_max:
            command = -i_max
        lsb = cp[C_DAC, j]
        if lsb > 0.0:
            command = lsb * math.floor(command / lsb + 0.5)
        applied = st[S_PEND, j]  # computed last tick
        st[S_PEND, j] = command
        a = cp[C_CUR_A, j]
        st[S_ACT, j] = a * st[S_ACT, j] + (1.0 - a) * applied
        measured = st[S_ACT, j] + noise[min(k, noise.shape[0] - 1), j]
        adc = cp[C_ADC, j]
        if adc > 0.0:
            measured = adc * math.floor(measured / adc + 0.5)
        log[k, L_CUR + j] = measured
        log[k, L_CMD + j] = applied
        torque = cp[C_KT, j] * st[S_ACT, j]
        phi_m = qpos[ip[2, j]]
        if cp[C_RIP_A, j] != 0.0:
            torque += cp[C_RIP_A, j] * math.sin(ip[9, 3] * phi_m + cp[C_RIP_P, j])
            torque += cp[C_RIP2_A, j] * math.sin(ip[9, 5] * phi_m + cp[C_RIP2_P, j])
        if cp[C_COG_A, j] != 0.0:
            torque += cp[C_COG_A, j] * math.sin(ip[9, 4] * phi_m + cp[C_COG_P, j])
        ctrl[j] = torque
    # ---- friction (GMS) and backlash as applied generalised forces
    for i in range(qfrc.shape[0]):
        qfrc[i] = 0.0
    dx = np.empty(m_sites)
    load = np.empty(m_sites)
    temperature = np.empty(m_sites)
    out = np.empty(m_sites)
    for s in range(m_sites):
        x = qpos[ip[5, s]] / tick[3 + s]
        dx[s] = x - gx[s] if k > 0 else 0.0
        gx[s] = x
        if gp[P_MESH_AMP, s] != 0.0:  # gear_friction: slip limits modulated by the mesh position
            gp[P_LEVEL, s] = 1.0 + gp[P_MESH_AMP, s] * math.sin(gp[P_MESH_ORDER, s] * x + gp[P_MESH_PHASE, s])
        t_id = ip[7, s]
        j = ip[8, s]
        if j == ip[9, 1]:
            gap = 0.5 * cp[C_BL_GAP, j]
            delta = ten_len[t_id]
            dz = delta - gap if delta > gap else (delta + gap if delta < -gap else 0.0)
            load[s] = cp[C_BL_K, j] * dz
        else:
            load[s] = cp[C_KTRANS, j] * ten_len[t_id]  # the torque the transmission carries
        temperature[s] = st[S_TEMP, j]
    from_gms = out
    _gms(gforce, gslip, dx, h, load, temperature, gp, gk, gW, from_gms)
    for j in range(N_JOINTS):
        st[S_POWER, j] = 0.0
    for s in range(m_sites):
        qfrc[ip[6, s]] -= from_gms[s] / tick[3 + s]
        st[S_POWER, ip[8, s]] += from_gms[s] * dx[s] / h
    bj = ip[9, 1]
    if bj >= 0:
        t_id = ip[4, bj]
        gap = 0.5 * cp[C_BL_GAP, bj]
        delta = ten_len[t_id]
        dz = delta - gap if delta > gap else (delta + gap if delta < -gap else 0.0)
        force = cp[C_BL_K, bj] * dz
        qfrc[ip[3, bj]] -= force / T[bj, bj]
        qfrc[ip[1, bj]] += force
    # ---- thermal state (per joint; R = 0: off)
    for j in range(N_JOINTS):
        R = cp[C_R_TH, j]
        if R > 0.0:
            C = cp[C_C_TH, j]
            st[S_TEMP, j] += h / C * (st[S_POWER, j] - (st[S_TEMP, j] - AMBIENT_DEGC) / R)
        log[k, L_TEMP + j] = st[S_TEMP, j]
    return tripped


@numba.njit(cache=True)
def run_loop(step, model_address, data_address, substeps, n, qpos, qvel, ten_len, ten_vel, ctrl, qfrc, sensordata,
             xfrc, site_xpos, xipos, head_body, tcp_site, blow, cp, T, Tinv, ip, st, ref, noise, gp, gk, gW, gforce,
             gslip, gx, tick, log, sensor_log):
    """The closed loop for n ticks: cabinet_tick, then ``substeps`` MuJoCo steps (C mj_step). Returns
    (ticks done, tripped joint | -1 | -2 diverged). ``blow`` (n_b, 3) world force [N] at the focal
    point on the head's body (xfrc_applied, its moment about the body's com), or (n_b, 6) a wrench:
    that force and a world moment [N·m] (about the focal point; a pure couple, so about any point)."""
    for k in range(n):
        tripped = cabinet_tick(k, qpos, qvel, ten_len, ten_vel, ctrl, qfrc, sensordata, cp, T, Tinv, ip, st, ref,
                               noise, gp, gk, gW, gforce, gslip, gx, tick, log, sensor_log)
        if tripped >= 0:
            return k + 1, tripped
        if blow.shape[0] > 0:
            b = min(k, blow.shape[0] - 1)
            fx, fy, fz = blow[b, 0], blow[b, 1], blow[b, 2]
            mx = my = mz = 0.0
            if blow.shape[1] >= 6:
                mx, my, mz = blow[b, 3], blow[b, 4], blow[b, 5]
            if k >= blow.shape[0]:
                fx = fy = fz = mx = my = mz = 0.0
            rx = site_xpos[tcp_site, 0] - xipos[head_body, 0]
            ry = site_xpos[tcp_site, 1] - xipos[head_body, 1]
            rz = site_xpos[tcp_site, 2] - xipos[head_body, 2]
            xfrc[head_body, 0], xfrc[head_body, 1], xfrc[head_body, 2] = fx, fy, fz
            xfrc[head_body, 3] = ry * fz - rz * fy + mx
            xfrc[head_body, 4] = rz * fx - rx * fz + my
            xfrc[head_body, 5] = rx * fy - ry * fx + mz
        for _ in range(substeps):
            step(model_address, data_address)
        if not math.isfinite(qpos[0]):
            return k + 1, -2
    return n, -1


def catmull_rom(phi_r: np.ndarray, period: float, n_sub: int, phid_ends=None):
    """The cabinet's interpolator: (M, 3, 6) phi, phi', phi'' at n_sub sub-samples per set-point.

    Tangents from the positions only (centred differences; the first and last from ``phid_ends``
    or one-sided), cubic Hermite between set-points (Catmull-Rom spline).
    """
    n = phi_r.shape[0]
    tangent = np.empty_like(phi_r)
    if n >= 3:
        tangent[1:-1] = (phi_r[2:] - phi_r[:-2]) / (2 * period)
    if n >= 2:
        tangent[0] = (phi_r[1] - phi_r[0]) / period
        tangent[-1] = (phi_r[-1] - phi_r[-2]) / period
    else:
        tangent[:] = 0.0
    if phid_ends is not None:
        tangent[0], tangent[-1] = phid_ends
    s = np.arange(n_sub) / n_sub
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    e00, e10, e01, e11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
    p0, p1, m0, m1 = phi_r[:-1, None], phi_r[1:, None], tangent[:-1, None] * period, tangent[1:, None] * period
    pos = h00[:, None] * p0 + h10[:, None] * m0 + h01[:, None] * p1 + h11[:, None] * m1
    vel = (d00[:, None] * p0 + d10[:, None] * m0 + d01[:, None] * p1 + d11[:, None] * m1) / period
    acc = (e00[:, None] * p0 + e10[:, None] * m0 + e01[:, None] * p1 + e11[:, None] * m1) / period**2
    out = np.stack([pos.reshape(-1, N_JOINTS), vel.reshape(-1, N_JOINTS), acc.reshape(-1, N_JOINTS)], axis=1)
    last = np.stack([phi_r[-1], np.zeros(N_JOINTS), np.zeros(N_JOINTS)])[None]
    return np.concatenate([out, last])


def coloured_noise(rng, n: int, std: np.ndarray, rate_hz: float) -> np.ndarray:
    """(n, 6) current noise: 40 % of the variance white, the rest in first-order low-passed components at
    0.6, 6 and 60 Hz (equal variance each): a falling, 1/f-like spectrum below ~100 Hz."""
    std = np.asarray(std, float)
    out = np.sqrt(0.4) * rng.standard_normal((n, N_JOINTS))
    for corner in (0.6, 6.0, 60.0):
        a = math.exp(-2 * math.pi * corner / rate_hz)
        white = rng.standard_normal((n, N_JOINTS)) * math.sqrt(1 - a * a)
        state = rng.standard_normal(N_JOINTS)  # stationary start
        component = lfilter([1.0], [1.0, -a], white, axis=0,
                            zi=(a * state)[None, :])[0]
        out += np.sqrt(0.2) * component
    return out * std


@dataclass
class PlantRun:
    """One run at the 4 kHz tick: ``t`` [s], ``phi`` resolver [rad, motor], ``current`` measured [A],
    ``command`` applied current command [A], ``q``/``qd`` true link angles/rates, ``temperature``
    [°C], ``accelerometer`` (n, 3) tool-frame specific force or None, ``emergency_stop``."""

    t: np.ndarray
    phi: np.ndarray
    current: np.ndarray
    command: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    temperature: np.ndarray
    accelerometer: np.ndarray | None
    emergency_stop: dict | None


class Plant:
    """This robot with its hidden effects, as a closed loop (see the module docstring).

    ``effects``: name -> settings from :func:`rx90.virtual.effects.effect_settings` (already drawn);
    the thermal state persists across runs (one experiment).
    """

    def __init__(self, robot: ThisRobot, effects=None, *, seed: int = 0, timestep: float = DEFAULT_TIMESTEP_S,
                 accelerometer: bool = False, thermal_time_constant: float | None = None,
                 test_mass: tuple | None = None):
        from rx90.virtual.hidden import apply_effects

        self.robot = robot
        self.effects = dict(effects or {})
        cab = robot.cabinet
        self.h = 1.0 / cab.velocity_rate_hz
        self.substeps = int(round(self.h / timestep))
        if abs(self.substeps * timestep - self.h) > 1e-12:
            raise Rx90Error(f"the plant step {timestep:g} s must divide the velocity-loop period {self.h:g} s")
        self.divider = int(round(cab.velocity_rate_hz / cab.position_rate_hz))
        self.setpoint_sub = int(round(cab.position_rate_hz / cab.setpoint_rate_hz))
        setup = apply_effects(robot, self.effects, seed, thermal_time_constant=thermal_time_constant,
                              test_mass=test_mass)
        self.setup = setup
        self.arm = ArmModel.build(setup.arm, timestep=timestep, accelerometer=accelerometer)
        self._pack(setup)
        self.temperature_degC = np.full(N_JOINTS, AMBIENT_DEGC)
        self.clock = 0.0

    # -------------------------------------------------------------------------------- packing
    def _pack(self, setup) -> None:
        robot, arm = self.robot, self.arm
        cab = setup.cabinet if setup.cabinet is not None else robot.cabinet  # as commissioned on this arm
        h, hp = self.h, self.h * self.divider
        cp = np.zeros((N_CP, N_JOINTS))
        cp[C_KP], cp[C_KI], cp[C_KV] = cab.kp, cab.ki, cab.kv
        cp[C_IN_A], cp[C_IN_B] = _tustin(cab.tau_in, h)
        cp[C_FB_A], cp[C_FB_B] = _tustin(cab.tau_fb, h)
        cp[C_OUT_A], cp[C_OUT_B] = _tustin(cab.tau_out, h)
        cp[C_FF_A], cp[C_FF_B] = _tustin(cab.tau_ff, hp)
        cp[C_KVF], cp[C_KAF] = cab.k_vf, (cab.k_af if cab.feedforward != "off" else 0.0)
        cp[C_IMAX], cp[C_DAC], cp[C_FE] = cab.max_current, cab.current_lsb, cab.following_error_limit
        cp[C_KT] = setup.motor_constant
        cp[C_CUR_A] = np.exp(-2 * math.pi * cab.current_bandwidth_hz * h)
        cp[C_RES] = 2 * math.pi / cab.resolver_counts_per_rev
        cp[C_ADC] = cab.current_lsb
        cp[C_R_TH], cp[C_C_TH] = setup.thermal_resistance, setup.thermal_capacity
        cp[C_RIP_A], cp[C_RIP_P], cp[C_RIP2_A], cp[C_RIP2_P] = setup.ripple
        cp[C_COG_A], cp[C_COG_P] = setup.cogging
        cp[C_BL_GAP], cp[C_BL_K] = setup.backlash_gap, setup.backlash_stiffness
        cp[C_KTRANS] = arm.spec.transmission_stiffness
        self.cp = cp
        self.T = robot.gear_matrix
        self.Tinv = np.linalg.inv(self.T)
        m = len(robot.site_maps)
        width = max(N_JOINTS, m)
        ip = np.full((10, width), -1, np.int64)
        ip[0, :6], ip[1, :6], ip[2, :6], ip[3, :6], ip[4, :6] = arm.q_adr, arm.qd_adr, arm.phi_adr, arm.phid_adr, arm.gear_tendon
        ratios = np.zeros(m)
        for s, where in enumerate(robot.site_maps):
            joint = arm.model.joint(f"{'rotor' if where.coordinate == 'rotor' else 'joint'}{where.index + 1}")
            ip[5, s], ip[6, s] = joint.qposadr[0], joint.dofadr[0]
            ip[7, s] = arm.gear_tendon[where.transmission]
            ip[8, s] = where.index
            ratios[s] = where.ratio
        ip[9, 0] = 1 if cab.feedforward == "afv" else 0
        ip[9, 1] = setup.backlash_joint
        ip[9, 2] = self.divider
        ip[9, 3], ip[9, 4], ip[9, 5] = setup.ripple_order, setup.cogging_order, 2 * setup.ripple_order
        self.ip = ip
        self.tick = np.concatenate([[h, hp, 0.0], ratios])
        gp, gk, gW = pack_sites(setup.sites)
        gp[P_COULOMB] = setup.coulomb_level
        gp[P_LOAD] = [site.load_gain for site in setup.sites]
        gp[P_LEVEL] = 1.0
        gp[P_MESH_AMP], gp[P_MESH_ORDER], gp[P_MESH_PHASE] = setup.mesh_friction
        self.gp, self.gk, self.gW = gp, gk, gW

    # -------------------------------------------------------------------------------- running
    def _initial_state(self, q0: np.ndarray):
        """Rest with the motors at the first set-point phi = T q0 and the links where the deflected
        transmissions carry gravity + spring (q = q0 - deflection, two fixed-point passes), the
        position-loop integrators holding that current; friction elements relaxed."""
        arm, setup, T = self.arm, self.setup, self.T
        k = arm.spec.transmission_stiffness.copy()
        bj = setup.backlash_joint
        if bj >= 0:
            k[bj] = setup.backlash_stiffness[bj]
        q = np.array(q0, float)
        for _ in range(3):
            arm.set_state(q)
            mujoco.mj_rne(arm.model, arm.data, 0, arm.data.qfrc_bias)
            hold = arm.data.qfrc_bias[arm.qd_adr] - arm.data.qfrc_passive[arm.qd_adr]  # gravity - spring, joint side
            transmitted = hold.copy()  # joint-side torque each transmission carries (tendon 6 also loads joint 5)
            transmitted[4] = hold[4] - T[5, 4] / T[5, 5] * hold[5]
            deflection = transmitted / k
            if bj >= 0:
                deflection[bj] += math.copysign(0.5 * setup.backlash_gap[bj], transmitted[bj])
            # delta_j = phi_j / n_j - q_j (- n56/n6 q5 for 6) with phi = T q0: q = q0 - deflection
            q = np.array(q0, float) - deflection
        phi = T @ np.asarray(q0, float)
        arm.set_state(q, phi=phi)
        current = transmitted / np.diag(T) / self.cp[C_KT]
        st = np.zeros((N_ST, N_JOINTS))
        st[S_INT] = current / (self.cp[C_KV] * self.cp[C_KI])
        st[S_WCMD] = self.cp[C_KI] * st[S_INT]
        st[S_IN] = st[S_IN_U] = st[S_WCMD]
        st[S_OUT] = st[S_OUT_U] = current
        st[S_PEND] = st[S_ACT] = current
        st[S_PHI_PREV] = phi
        st[S_TEMP] = self.temperature_degC
        return st

    def run(self, *, t_ref: np.ndarray, q_ref: np.ndarray, seed: int = 0, noise: bool = True,
            duration: float | None = None, blow=None) -> PlantRun:
        """Run a joint reference (250 Hz set-points from rest at q_ref[0]) and read the sensors at 4 kHz.

        ``blow``: optional force_world (n_ticks, 3) [N] applied at the focal point (impact test), or
        (n_ticks, 6) a world wrench: force [N] at the focal point and moment [N·m] (static load test);
        zero after its last tick.
        """
        t_ref = np.asarray(t_ref, float)
        q_ref = np.asarray(q_ref, float)
        cab = self.robot.cabinet
        period = 1.0 / cab.setpoint_rate_hz
        if t_ref.size >= 2 and abs((t_ref[1] - t_ref[0]) - period) > 1e-9:
            raise Rx90Error(f"set-points must come at the controller's {cab.setpoint_rate_hz:g} Hz", field="t_ref")
        duration = float(t_ref[-1] - t_ref[0]) if duration is None else float(duration)
        n = int(round(duration / self.h)) + 1
        phi_r = q_ref @ self.T.T
        ref = catmull_rom(phi_r, period, self.setpoint_sub)
        rng = np.random.default_rng(seed)
        current_noise = coloured_noise(rng, n, cab.current_noise_std, cab.velocity_rate_hz) if noise else np.zeros((1, N_JOINTS))
        st = self._initial_state(q_ref[0])
        arm = self.arm
        m, d = arm.model, arm.data
        m_sites = len(self.robot.site_maps)
        gforce = np.zeros((m_sites, N_ELEMENTS + 1))
        gslip = np.zeros((m_sites, N_ELEMENTS + 1))
        gx = np.zeros(m_sites)
        log = np.zeros((n, N_LOG))
        sensor_log = np.zeros((n, m.nsensordata))
        stop = None
        body = int(m.site_bodyid[arm.tcp_site])
        blow = np.zeros((0, 3)) if blow is None else np.ascontiguousarray(blow, float)
        if blow.ndim != 2 or blow.shape[1] not in (3, 6):
            raise Rx90Error(f"the applied load must be (ticks, 3) forces or (ticks, 6) wrenches, got {blow.shape}",
                            field="blow")
        done, tripped = run_loop(MJ_STEP, m._address, d._address, self.substeps, n, d.qpos, d.qvel, d.ten_length,
                                 d.ten_velocity, d.ctrl, d.qfrc_applied, d.sensordata, d.xfrc_applied, d.site_xpos,
                                 d.xipos, body, arm.tcp_site, blow, self.cp, self.T, self.Tinv, self.ip, st, ref,
                                 current_noise, self.gp, self.gk, self.gW, gforce, gslip, gx, self.tick, log, sensor_log)
        d.xfrc_applied[:] = 0.0
        if tripped == -2:
            raise Rx90Error(f"the virtual robot's simulation diverged at t = {done * self.h:.4f} s")
        if tripped >= 0:
            stop = {"joint": int(tripped) + 1, "t": float((done - 1) * self.h)}
        n = done
        log = log[:n]
        self.temperature_degC = st[S_TEMP].copy()
        self.clock += n * self.h
        return PlantRun(t=np.arange(n) * self.h, phi=log[:, L_PHI:L_PHI + 6], current=log[:, L_CUR:L_CUR + 6],
                        command=log[:, L_CMD:L_CMD + 6], q=log[:, L_Q:L_Q + 6], qd=log[:, L_QD:L_QD + 6],
                        temperature=log[:, L_TEMP:L_TEMP + 6],
                        accelerometer=sensor_log[:n] if m.nsensordata else None, emergency_stop=stop)

    def tcp_poses(self, q: np.ndarray) -> np.ndarray:
        """World pose of the focal point (N, 4, 4) at link angles q (N, 6): this robot's own kinematics."""
        arm = self.arm
        data = mujoco.MjData(arm.model)
        out = np.tile(np.eye(4), (np.shape(q)[0], 1, 1))
        for i, x in enumerate(np.asarray(q, float)):
            data.qpos[arm.q_adr] = x
            mujoco.mj_kinematics(arm.model, data)
            out[i, :3, :3] = data.site_xmat[arm.tcp_site].reshape(3, 3)
            out[i, :3, 3] = data.site_xpos[arm.tcp_site]
        return out

    def tcp_positions(self, q: np.ndarray) -> np.ndarray:
        """World position of the focal point [m] at link angles q (N, 6): this robot's own kinematics."""
        return self.tcp_poses(q)[:, :3, 3]
