"""Synthetic Stribeck plateaus for stage tests (not the virtual robot: no dynamics, just the curve)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, save_table
from rx90.model.friction.models import table31_joint_friction, viscosity_temperature_factor

T_MAX = [318.0, 166.0, 76.0, 34.0, 29.0, 11.0]  # TX90 values (DESIGN.md)


def stribeck_frame(*, seed=0, noise=0.02, repeats=3, n_speeds=20, temperatures=None, beta_K=2200.0, wrist_tc0=(0.13, -0.23)):
    """Plateaus for joints 1-4 and the wrist combinations of thesis (3.53) from Table 3.1 x T_max."""
    rng = np.random.default_rng(seed)
    friction = table31_joint_friction(T_MAX)
    speeds = np.geomspace(1e-3, 4.5, n_speeds)
    rows = []
    for temperature in temperatures or [None]:
        factor = 1.0 if temperature is None else float(viscosity_temperature_factor(temperature + 273.15, 308.15, beta_K))
        models = {}
        for key, model in friction.models.items():
            names = model.linear_names
            values = model.linear_values.copy()
            for i, name in enumerate(names):
                if name in ("c_v", "T_vl"):
                    values[i] *= factor
            models[key] = model.with_linear_values(values)
        for repeat in range(repeats):
            for sign in (1.0, -1.0):
                for v in speeds:
                    qd = sign * v
                    for j in range(1, 5):
                        tau = models[str(j)].torque(qd) * (1 + noise * rng.standard_normal())
                        rows.append(dict(joint=j, qd=qd, tau=float(tau), repeat=repeat, temperature=temperature))
                    tc0 = wrist_tc0[0] if sign > 0 else wrist_tc0[1]
                    # (3.53a) qd6 = -qd5: T5 = Ta + Tc0, T6 = Tb(qd6) + Tc0
                    t5 = models["a"].torque(qd) + tc0
                    t6 = models["b"].torque(-qd) + tc0
                    # (3.53b) qd6 = qd5: T5 = Ta + Tc(2 qd), T6 = Tb + Tc(2 qd)
                    t5b = models["a"].torque(qd) + models["c"].torque(2 * qd)
                    t6b = models["b"].torque(qd) + models["c"].torque(2 * qd)
                    for joint, q5, q6, tau in ((5, qd, -qd, t5), (6, qd, -qd, t6), (5, qd, qd, t5b), (6, qd, qd, t6b)):
                        rows.append(dict(joint=joint, qd=q5 if joint == 5 else q6, qd5=q5, qd6=q6,
                                         tau=float(tau * (1 + noise * rng.standard_normal())), repeat=repeat, temperature=temperature))
    df = pd.DataFrame(rows)
    if temperatures is None:
        df = df.drop(columns=["temperature"])
    return df, friction


def write_stribeck(path, df):
    save_table(path, df, Provenance.new("stribeck/1", "tests.synthetic", {}))
    return path


def random_fourier(robot, seed=0, harmonics=5, omega0=np.pi / 4, fraction=0.5):
    """A random periodic Fourier trajectory (thesis 4.75) scaled inside a fraction of the limits."""
    rng = np.random.default_rng(seed)
    lim = robot.config.limits
    lo, hi = np.asarray(lim.q_min), np.asarray(lim.q_max)
    centre = np.clip(0.0, lo + 0.1, hi - 0.1) + 0.5 * (np.clip(0.0, lo, hi) - np.clip(0.0, lo, hi))
    a = rng.standard_normal((6, harmonics)) / np.arange(1, harmonics + 1)
    b = rng.standard_normal((6, harmonics)) / np.arange(1, harmonics + 1)
    t = np.linspace(0, 2 * np.pi / omega0, 2001)

    def evaluate(tt, scale):
        l = np.arange(1, harmonics + 1)
        w = omega0 * l
        s, c = np.sin(np.outer(tt, w)), np.cos(np.outer(tt, w))
        q = centre + scale * (s @ (a / w).T - c @ (b / w).T)
        qd = scale * (c @ a.T + s @ b.T)
        qdd = scale * (-s @ (a * w).T + c @ (b * w).T)
        return q, qd, qdd

    q, qd, qdd = evaluate(t, np.ones(6))
    half_range = np.minimum(hi - centre, centre - lo)
    scale = fraction * np.min(np.stack([
        half_range / np.abs(q - centre).max(axis=0),
        np.asarray(lim.qd_max) / np.abs(qd).max(axis=0),
        np.asarray(lim.qdd_max) / np.abs(qdd).max(axis=0),
    ]), axis=0)
    return lambda tt: evaluate(tt, scale), {"omega0": omega0, "harmonics": harmonics}


def excitation_measurement(path, truth, *, seed=0, repeats=2, periods=4, rate=250.0, noise_std=None, robot_name=None, harmonics=5,
                           test_mass=None):
    """measurement/1 from inverse dynamics of ``truth`` along a random Fourier trajectory, with noise.

    The friction has the config's pre-sliding along the (periodic) motion, as the model has.
    ``test_mass``: a Body clamped to the flange (link 6 carries it; the log's metadata says so).
    """
    rng = np.random.default_rng(seed + 1000)
    extra_meta = {}
    if test_mass is not None:
        from rx90.model.arm.robot import extra_mass_parameters

        truth = truth.with_parameters(truth.parameters + extra_mass_parameters(test_mass, truth.n_parameters))
        extra_meta["test_mass"] = test_mass.model_dump()
    trajectory, fourier = random_fourier(truth, seed=seed, harmonics=harmonics)
    period_s = 2 * np.pi / fourier["omega0"]
    n = int(round(period_s * rate))
    t = np.arange(n * periods) / rate
    q, qd, qdd = trajectory(t)
    tau = truth.inverse_dynamics(q, qd, qdd, presliding=truth.presliding_factor(q, qd, qdd, rate, periodic=True))
    noise = 0.002 * truth.max_joint_torque if noise_std is None else np.asarray(noise_std)
    frames = []
    for r in range(repeats):
        frame = {"t": t + r * t[-1] * 2, "period": np.repeat(np.arange(periods), n), "repeat": np.full(t.size, r)}
        for j in range(6):
            frame[f"q{j + 1}"] = q[:, j]
            frame[f"tau{j + 1}"] = tau[:, j] + noise[j] * rng.standard_normal(t.size)
        frames.append(pd.DataFrame(frame))
    df = pd.concat(frames, ignore_index=True)
    extra = {"robot": robot_name or truth.name, "experiment": "excitation", "sample_rate_hz": rate, "period_s": period_s, "fourier": fourier,
             **extra_meta}
    save_table(path, df, Provenance.new("measurement/1", "tests.synthetic", {}, extra=extra))
    return path


def point_to_point_motion(robot, *, rate_hz=1000.0, moves=12, seed=0, fraction=0.4, dwell_s=0.4):
    """A point-to-point record with standstills: quintic moves between random poses (all joints
    together, each move 0.8-1.6 s), each followed by a rest of ``dwell_s``, from and back to the
    centre pose (so the record can be repeated seamlessly); (t, q, qd, qdd)."""
    rng = np.random.default_rng(seed)
    lim = robot.config.limits
    lo, hi = np.asarray(lim.q_min), np.asarray(lim.q_max)
    centre = np.clip(0.0, lo + 0.2, hi - 0.2)
    half = fraction * np.minimum(hi - centre, centre - lo)
    poses = [centre] + [centre + half * rng.uniform(-1, 1, 6) for _ in range(moves - 1)] + [centre]  # back home: repeatable
    pieces_q, pieces_qd, pieces_qdd = [], [], []
    for a, b in zip(poses[:-1], poses[1:]):
        T = float(rng.uniform(0.8, 1.6))
        s = np.arange(int(round(T * rate_hz))) / rate_hz / T
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        d_shape = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        dd_shape = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        pieces_q.append(a + np.outer(shape, b - a))
        pieces_qd.append(np.outer(d_shape, b - a))
        pieces_qdd.append(np.outer(dd_shape, b - a))
        rest = int(round(dwell_s * rate_hz))
        pieces_q.append(np.tile(b, (rest, 1)))
        pieces_qd.append(np.zeros((rest, 6)))
        pieces_qdd.append(np.zeros((rest, 6)))
    q, qd, qdd = (np.concatenate(p) for p in (pieces_q, pieces_qd, pieces_qdd))
    return np.arange(q.shape[0]) / rate_hz, q, qd, qdd


def point_to_point_measurement(path, truth, *, rate_hz=1000.0, moves=12, seed=0, noise=0.005, robot_name=None):
    """measurement/1 of a point-to-point record (no period, no velocities in the file): inverse
    dynamics of ``truth`` with switching friction, plus white noise ``noise`` x T_max."""
    t, q, qd, qdd = point_to_point_motion(truth, rate_hz=rate_hz, moves=moves, seed=seed)
    tau = truth.inverse_dynamics(q, qd, qdd)
    tau = tau + noise * np.asarray(truth.max_joint_torque) * np.random.default_rng(seed + 5).standard_normal(tau.shape)
    frame = {"t": t}
    for j in range(6):
        frame[f"q{j + 1}"], frame[f"tau{j + 1}"] = q[:, j], tau[:, j]
    extra = {"robot": robot_name or truth.name, "experiment": "point_to_point", "sample_rate_hz": rate_hz}
    save_table(path, pd.DataFrame(frame), Provenance.new("measurement/1", "tests.synthetic", {}, extra=extra))
    return path
