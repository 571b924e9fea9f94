"""Synthetic Stribeck plateaus for stage tests (not the virtual robot: no dynamics, just the curve)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from rx90.artefacts import Provenance, save_table
from rx90.model.friction import table31_joint_friction, viscosity_temperature_factor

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
