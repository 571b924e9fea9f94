"""Identification on data rx90 did not generate (issue #15): the PUMA 560 of Robotics Toolbox for Python.

The torques come from the Toolbox's own recursive Newton-Euler with its own friction (asymmetric
Coulomb and viscous, motor side) and armature, on a Puma560 whose parameters differ from the
published set in the config (:func:`toolbox_robot`), along random periodic Fourier trajectories at
250 Hz, with 1 % noise (of each joint's rms torque); q̇ and q̈ are given in the file, as a
simulation log would have them. ``rx90 identify`` and ``rx90 validate`` run with the CLI defaults
(consistent estimator, parallel filter, rank and friction at reversals by cross-validation).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rx90.artefacts import Provenance, save_table
from rx90.cli import app

from conftest import PUMA560
from synthetic import random_fourier

rtb = pytest.importorskip("roboticstoolbox", reason="Robotics Toolbox for Python is the independent reference (test extra)")
runner = CliRunner()
RATE_HZ = 250.0
PERIODS = 4


def toolbox_robot():
    """The Toolbox's Puma560 made to differ from the published set the config carries (the priors):
    masses +-10 %, centres of mass 1 cm off, inertias x1.15, motor friction x1.2, so that
    identification has something to find."""
    reference = rtb.models.DH.Puma560()
    for j, link in enumerate(reference.links):
        if link.m > 0:
            link.m = link.m * (1.1 if j % 2 else 0.9)
            link.r = np.asarray(link.r) + 0.01
        link.I = np.asarray(link.I) * 1.15
        link.B = link.B * 1.2
        link.Tc = np.asarray(link.Tc) * 1.2
    return reference


def toolbox_measurement(path, robot, seed: int):
    reference = toolbox_robot()
    trajectory, fourier = random_fourier(robot, seed=seed, harmonics=5)
    period_s = 2 * np.pi / fourier["omega0"]
    n = int(round(period_s * RATE_HZ))
    t = np.arange(n * PERIODS) / RATE_HZ
    q, qd, qdd = trajectory(t)
    tau = np.stack([reference.rne(q[k], qd[k], qdd[k]) for k in range(n)])  # one period; the motion repeats
    tau = np.tile(tau, (PERIODS, 1))
    rng = np.random.default_rng(seed + 7)
    tau = tau + 0.01 * np.sqrt(np.mean(tau**2, axis=0)) * rng.standard_normal(tau.shape)
    frame = {"t": t, "period": np.repeat(np.arange(PERIODS), n)}
    for j in range(6):
        frame[f"q{j + 1}"], frame[f"qd{j + 1}"], frame[f"qdd{j + 1}"] = q[:, j], qd[:, j], qdd[:, j]
        frame[f"tau{j + 1}"] = tau[:, j]
    extra = {"robot": robot.name, "experiment": "excitation", "sample_rate_hz": RATE_HZ, "period_s": period_s,
             "fourier": fourier}
    save_table(path, pd.DataFrame(frame), Provenance.new("measurement/1", "tests.toolbox", {}, extra=extra))
    return path


@pytest.mark.slow
def test_puma560_from_the_toolbox_validates_within_three_percent(puma560, tmp_path):
    train = toolbox_measurement(tmp_path / "train.parquet", puma560, seed=21)
    held_out = toolbox_measurement(tmp_path / "held_out.parquet", puma560, seed=22)
    result = runner.invoke(app, ["identify", "--robot", str(PUMA560), "--data", str(train), "--out", str(tmp_path / "id"),
                                 "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["method"] == "consistent" and summary["realisable_links"] == [1, 2, 3, 4, 5, 6]
    result = runner.invoke(app, ["validate", "--robot", str(PUMA560), "--params", str(tmp_path / "id" / "params.parquet"),
                                 "--data", str(held_out), "--out", str(tmp_path / "val"), "--json"])
    assert result.exit_code == 0, result.output  # no Pinocchio traceback on any params/1
    validation = json.loads(result.stdout)
    filtered = [row["relative_rms"] for row in validation["joints_filtered"]]
    raw = [row["relative_rms"] for row in validation["joints"]]
    print(json.dumps({"filtered": filtered, "raw": raw, "presliding": summary["presliding"],
                      "comparison": summary["presliding_comparison"], "n_singular": summary["n_singular"]}))
    assert max(filtered) <= 0.03, filtered
