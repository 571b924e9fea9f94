"""Transmission stiffness from the KR 300's link-side encoders (``rx90 fit-flexibility`` on a log with
q_link columns; :mod:`rx90.model.flexibility.encoders`). Fitted on run A; run B is predicted with run A's
coefficients, never fitted for the assertions on A.

Synthetic identities: a deflection made from a known k, encoder lag, lost motion and offset with white
noise is recovered within its stated standard errors; one-sided torque leaves the lost motion
unidentified (NaN), not a guess. Bad input: a log without q_link columns in that mode is a one-line error.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rx90.cli import app
from rx90.model.flexibility.encoders import fit_link_encoder_stiffness, predict_deflection, reverses
from rx90.pipeline.models import load_flexibility

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "kuka_kr300"
KR300 = ROOT / "configs" / "robots" / "kr300.yaml"
PUBLISHED = (4.58e6, 7.52e6, 4.10e6)  # para.c_rad, axes 1-3 [N·m/rad]


def _synthetic(k=5e6, lag=2.8e-3, b=40e-6, offset=1e-3, noise=20e-6, bias=0.0, seed=3, n=5000, fs=250.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    freqs = rng.uniform(0.1, 2.0, 6)
    phases = rng.uniform(0, 2 * np.pi, 6)
    q = sum(0.2 * np.sin(2 * np.pi * f * t + p) / (1 + f) for f, p in zip(freqs, phases))
    qd = np.gradient(q, 1 / fs)
    tau = bias + 1500.0 * np.sin(2 * np.pi * 0.37 * t + 0.4) + 600.0 * np.sin(2 * np.pi * 1.3 * t) + 300.0 * qd
    smoothing = 0.02 * np.ptp(tau)
    delta = tau / k + lag * qd + b * np.tanh(tau / smoothing) + offset + noise * rng.standard_normal(n)
    return delta, tau, qd, fs


def test_known_stiffness_lag_and_lost_motion_are_recovered_within_their_standard_errors():
    delta, tau, qd, fs = _synthetic()
    fit = fit_link_encoder_stiffness(2, delta, tau, qd, fs)
    assert fit.significant
    assert abs(fit.stiffness - 5e6) <= 3 * fit.stiffness_std, (fit.stiffness, fit.stiffness_std)
    assert fit.stiffness_std < 0.1 * 5e6  # the test has power: 20 µrad noise against 400 µrad of elastic deflection
    assert abs(fit.lag_s - 2.8e-3) <= 3 * fit.lag_std_s
    assert abs(fit.backlash_rad - 40e-6) <= 3 * fit.backlash_std_rad and fit.backlash_std_rad < 10e-6
    assert fit.rms_residual == pytest.approx(20e-6, rel=0.1)
    # noise-free: exact
    exact = fit_link_encoder_stiffness(2, *_synthetic(noise=0.0)[:3], fs)
    assert exact.stiffness == pytest.approx(5e6, rel=1e-8) and exact.backlash_rad == pytest.approx(40e-6, rel=1e-6)
    # another log from the same transmission is predicted to its noise
    other = _synthetic(seed=11)
    prediction = predict_deflection(fit, *other[:3])
    assert prediction.rms_residual < 1.3 * 20e-6
    # holding a wrong k worsens the residual
    held = fit_link_encoder_stiffness(2, delta, tau, qd, fs, fixed_stiffness=2.5e6)
    assert held.rms_residual > 3 * fit.rms_residual


def test_a_one_sided_torque_leaves_the_lost_motion_unidentified():
    delta, tau, qd, fs = _synthetic(bias=5000.0, b=0.0)
    assert not reverses(tau)
    fit = fit_link_encoder_stiffness(3, delta, tau, qd, fs)
    assert np.isnan(fit.backlash_rad)
    assert abs(fit.stiffness - 5e6) <= 3 * fit.stiffness_std


def _import(run: str, out: Path, link: bool = True) -> Path:
    mat = DATA / f"run_{run}.mat"
    args = ["import", "--robot", str(KR300), "--time", f"{mat}:rec.time_cont", "--positions", f"{mat}:rec.act_pos_mot_deg",
            "--position-unit", "deg", "--joint-offset", "0,-90,90,0,0,0", "--torques", f"{mat}:rec.act_torque_abs_nm",
            "--torque-side", "motor", "--velocities", f"{mat}:rec.act_vel_mot_deg_per_s", "--velocity-unit", "deg/s",
            "--out", str(out)]
    if link:
        args += ["--link-positions", f"{mat}:rec.act_pos_se_deg", "--link-joints", "1,2,3"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return out / f"run_{run}.parquet"


def test_kr300_run_a_stiffness_through_the_cli_and_run_b_predicted(tmp_path):
    run_a, run_b = _import("A", tmp_path / "a"), _import("B", tmp_path / "b")
    out = tmp_path / "flex"
    result = CliRunner().invoke(app, ["fit-flexibility", "--robot", str(KR300), "--data", str(run_a), "--predict", str(run_b),
                                      "--published", ",".join(map(str, PUBLISHED)), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    k, d, doc = load_flexibility(out / "flexibility.json")
    assert doc["mode"] == "link_encoders" and doc["link_joints"] == [1, 2, 3]
    assert np.all(k[3:] == 0) and np.all(d == 0)  # no link encoder on 4-6: no estimate, rigid in the model
    rows = {r["joint"]: r for r in doc["link_encoders"]["per_joint"]}
    for j, r in rows.items():
        # the encoders are ~2.8 ms apart (the link side's reading older): that lag, not elasticity, is most of δ
        assert 2.2 < r["lag_ms"] < 3.6 and r["lag_std_ms"] < 0.2, (j, r["lag_ms"])
        assert r["rms_residual_urad"] < 0.15 * r["rms_deflection_urad"]
        assert r["straight_line_rms_residual_urad"] > 0.5 * r["rms_deflection_urad"]  # the colleague's fit leaves most of it
        # run A's coefficients predict run B's deflection to < 20 % of its spread
        assert r["prediction"]["rms_residual_urad"] < 0.2 * r["prediction"]["rms_deflection_urad"]
        assert r["encoder_harmonics_urad"]["1_per_motor_rev"] < 40.0  # no large motor-periodic encoder error
    # joint 1 (run A): the compliance is not significantly positive; 2 and 3 are stiffer than published
    assert not rows[1]["significant"] and k[0] == 0
    assert 0.8e7 < k[1] < 1.6e7 and 5.5e6 < k[2] < 1.0e7
    for j in (2, 3):
        assert rows[j]["published_off_by_std"] > 3.0
        assert rows[j]["rms_residual_at_published_urad"] > 1.1 * rows[j]["rms_residual_urad"]
        refit = rows[j]["prediction"]["refit_stiffness_Nm_per_rad"]
        assert refit is not None and abs(refit - k[j - 1]) < 3 * np.hypot(rows[j]["stiffness_std_Nm_per_rad"],
                                                                             rows[j]["prediction"]["refit_stiffness_std_Nm_per_rad"])
    assert (out / "flexibility_encoders.png").exists()
    json.loads(result.output)


def test_a_log_without_link_encoders_in_that_mode_is_a_one_line_error(tmp_path):
    run_a = _import("A", tmp_path / "a", link=False)
    result = CliRunner().invoke(app, ["fit-flexibility", "--robot", str(KR300), "--data", str(run_a), "--link-encoders",
                                      "--out", str(tmp_path / "flex")])
    assert result.exit_code != 0
    text = result.output.strip()
    assert "q_link1" in text and "Traceback" not in text and len(text.splitlines()) == 1, text
