"""Identification on synthetic inverse-dynamics data: truncated SVD, shaping, validation, bad input.

(End-to-end tests on the closed-loop virtual robot's measurements live with the virtual robot.)
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from rx90.artefacts import Provenance, load_hdf5, load_table, save_table
from rx90.cli import app
from rx90.model.identification.solvers import TruncatedSVDIdentifier, link_realisability
from rx90.model.arm.robot import load_robot
from rx90.pipeline.identify import run_identify, run_validate

from conftest import PUMA560, RX90B, cad_head_prior
from synthetic import excitation_measurement

runner = CliRunner()


@pytest.fixture(scope="module")
def cad_prior(tmp_path_factory):
    """The RX90B config with the laser head's CAD mass 10 % off (4.532 kg instead of 4.12 kg)."""
    data = cad_head_prior(yaml.safe_load(RX90B.read_text()))
    path = tmp_path_factory.mktemp("cfg") / "rx90b_cad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def identified(tmp_path_factory, cad_prior, rx90b):
    tmp = tmp_path_factory.mktemp("ident")
    m1 = excitation_measurement(tmp / "m1.parquet", rx90b, seed=1)
    m2 = excitation_measurement(tmp / "m2.parquet", rx90b, seed=2)
    result = run_identify(robot_path=cad_prior, data=[m1], out=tmp / "out")
    return tmp, m1, m2, result


def test_identify_writes_params_and_svd(identified, rx90b):
    tmp, _, _, result = identified
    df, prov = load_table(result.params_path, "params/1")
    assert list(df["name"]) == rx90b.parameter_names and len(df) == 82
    assert set(df["group"]) == {"link", "motor", "spring", "friction"}
    assert prov.extra["rank"] == 55 == result.summary["rank"]
    arrays, _ = load_hdf5(result.svd_path, "svd/1")
    assert arrays["singular_values"].shape == (82,)
    assert {p.name for p in result.figures} >= {"residual_vs_r.png", "singular_values.png", "parameters.png", "v_map.png", "torques.png"}
    assert df.loc[~df["identifiable"], "std"].isna().all()


def test_payload_mass_within_3_percent(identified):
    _, _, _, result = identified
    assert result.summary["payload_mass_kg"] == pytest.approx(4.12, rel=0.03)


def test_residual_at_noise_floor_and_validation(identified, cad_prior):
    tmp, _, m2, result = identified
    noise = 0.002 * np.array([318.0, 166.0, 76.0, 34.0, 29.0, 11.0]) / np.sqrt(2)  # two repeats averaged
    for row in result.summary["joints"]:
        assert row["rms_residual"] <= 1.5 * noise[row["joint"] - 1]
    validation = run_validate(robot_path=cad_prior, params=result.params_path, data=m2, out=tmp / "val")
    for row in validation.summary["joints"]:
        assert row["rms_residual"] <= 2.0 * noise[row["joint"] - 1], row


def test_two_trajectories_agree_in_the_identifiable_subspace(identified, cad_prior, tmp_path):
    """Same r on both (the thesis's 10 s rule with the repeats' noise gives 38 here): the property is
    about the identifiable subspace, not the rank selection (tested below)."""
    tmp, m1, m2, _ = identified
    first = run_identify(robot_path=cad_prior, data=[m1], out=tmp_path / "first", n_singular=38, figures=False)
    second = run_identify(robot_path=cad_prior, data=[m2], out=tmp_path / "second", n_singular=38, figures=False)
    a, _ = load_table(first.params_path, "params/1")
    b, _ = load_table(second.params_path, "params/1")
    both = (a["identifiable"] & b["identifiable"]).to_numpy()
    assert both.sum() >= 15
    diff = np.abs(a["value"] - b["value"]).to_numpy()[both]
    scale = np.maximum(np.abs(a["prior"]).to_numpy()[both], 1e-3)
    assert np.all(diff <= 0.05 * scale + 3 * np.nan_to_num(a["std"].to_numpy()[both]) + 3 * np.nan_to_num(b["std"].to_numpy()[both]))


def test_make_style_skip(identified, cad_prior):
    tmp, m1, _, _ = identified
    again = run_identify(robot_path=cad_prior, data=[m1], out=tmp / "out")
    assert again.skipped


def test_puma560_identifies_without_code_change(puma560, tmp_path):
    m = excitation_measurement(tmp_path / "puma.parquet", puma560, seed=3)
    result = run_identify(robot_path=PUMA560, data=[m], out=tmp_path / "out", figures=False)
    assert result.summary["n_parameters"] == 90  # 84 of the published set + a drive offset per classic friction model
    assert result.figures == [] and result.summary["figures"] == [] and not list((tmp_path / "out").glob("*.png"))  # figures=False
    for row in result.summary["joints"]:
        assert row["relative_rms"] < 0.05


def test_truncated_svd_recovers_a_full_rank_problem():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((600, 8))
    p = rng.uniform(1, 2, 8)
    b = A @ p + 1e-4 * rng.standard_normal(600)
    ident = TruncatedSVDIdentifier().fit(A, b, row_scale=np.ones(600), prior=np.ones(8))
    np.testing.assert_allclose(ident.parameters_, p, rtol=1e-3)
    assert ident.n_singular_ == 8 and ident.identifiable_.all()


def test_null_space_shaped_toward_the_target():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((300, 3))
    A = np.column_stack([A, A[:, 0] + A[:, 1]])  # column 4 = column 1 + column 2
    p = np.array([1.0, 2.0, 3.0, 0.5])
    b = A @ p
    prior = np.array([1.2, 2.2, 3.0, 0.4])
    ident = TruncatedSVDIdentifier().fit(A, b, row_scale=np.ones(300), prior=prior)
    np.testing.assert_allclose(A @ ident.parameters_, b, atol=1e-8)
    assert ident.rank_ == 3 and not ident.identifiable_[0] and ident.identifiable_[2]


def test_realisability():
    assert link_realisability(np.array([2.0, 0, 0, 0, 0.1, 0.1, 0.1, 0, 0, 0]), 1).realisable
    assert not link_realisability(np.array([-1.0, 0, 0, 0, 0.1, 0.1, 0.1, 0, 0, 0]), 1).realisable
    assert not link_realisability(np.array([1.0, 0, 0, 0, 0.01, 0.01, 0.1, 0, 0, 0]), 1).realisable  # triangle


def _write(path, df, extra):
    save_table(path, df, Provenance.new("measurement/1", "test", {}, extra=extra))
    return path


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda df, ex: (df.assign(tau3=df["tau3"].where(df.index != 5, np.nan)), ex), "tau3"),
        (lambda df, ex: (df.assign(t=df["t"].where(df.index != 7, df["t"] + 0.001)), ex), "not uniform"),
        (lambda df, ex: (df.drop(columns=["tau2"]), ex), "tau2"),
        (lambda df, ex: (df, {**ex, "robot": "puma560"}), "robot"),
    ],
)
def test_bad_measurements_exit_2(tmp_path, rx90b, mutate, words):
    good = excitation_measurement(tmp_path / "good.parquet", rx90b, seed=4, repeats=1)
    df, prov = load_table(good, "measurement/1")
    df, extra = mutate(df, dict(prov.extra))
    bad = _write(tmp_path / "bad.parquet", df, extra)
    result = runner.invoke(app, ["identify", "--robot", str(RX90B), "--data", str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "bad.parquet" in lines[0] and words in lines[0], result.stderr
    assert not (tmp_path / "o" / "params.parquet").exists()


def test_cli_identify_and_validate_json(identified, cad_prior):
    tmp, m1, m2, _ = identified
    result = runner.invoke(app, ["identify", "--robot", str(cad_prior), "--data", str(m1), "--out", str(tmp / "out"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["rank"] == 55
    result = runner.invoke(app, ["validate", "--robot", str(cad_prior), "--params", str(tmp / "out" / "params.parquet"), "--data", str(m2), "--json"])
    assert result.exit_code == 0, result.output
    joints = json.loads(result.stdout)["joints"]
    assert [j["joint"] for j in joints] == [1, 2, 3, 4, 5, 6] and all("relative_rms" in j for j in joints)


@pytest.mark.parametrize("option, value, words", [
    ("--bandwidth", "200", "Nyquist"),
    ("--bandwidth", "-1", "Nyquist"),
    ("--presliding", "stick", "lugre"),
])
def test_bad_identify_options_exit_2(identified, cad_prior, option, value, words):
    tmp, m1, _, _ = identified
    result = runner.invoke(app, ["identify", "--robot", str(cad_prior), "--data", str(m1), "--out", str(tmp / "bad_option"),
                                 option, value])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0] and option in lines[0], result.stderr
    assert not (tmp / "bad_option" / "params.parquet").exists()


def test_wider_derivative_band_and_switching_friction_are_options(identified, cad_prior):
    """--bandwidth and --presliding reach the regressor and are recorded with the model."""
    tmp, m1, m2, result = identified
    wide = run_identify(robot_path=cad_prior, data=[m1], out=tmp / "wide", bandwidth_hz=20.0, presliding="switching", figures=False)
    assert wide.summary["presliding"] == "switching" and "20 Hz" in wide.summary["derivatives"][0]
    assert result.summary["presliding"] == "lugre"
    validation = run_validate(robot_path=cad_prior, params=wide.params_path, data=m2, bandwidth_hz=20.0)
    assert validation.summary["presliding"] == "switching"


def test_validate_evaluates_appended_effects(tmp_path, rx90b):
    """A params/1 model with an effect appended (as rx90 diagnose writes it) is used by validate."""
    from rx90.model.effects.terms import CoulombFriction
    from rx90.pipeline.models import load_params

    clean = excitation_measurement(tmp_path / "clean.parquet", rx90b, seed=6, repeats=1)
    model = run_identify(robot_path=RX90B, data=[clean], out=tmp_path / "ident", figures=False).params_path
    # the "measured" robot has 2 N·m of extra Coulomb friction on joint 1
    df, prov = load_table(clean, "measurement/1")
    qd1 = np.gradient(df["q1"].to_numpy(), df["t"].to_numpy())
    df["tau1"] = df["tau1"] + 2.0 * np.sign(qd1)
    dragged = tmp_path / "dragged.parquet"
    save_table(dragged, df, Provenance.new("measurement/1", "test", {}, extra=dict(prov.extra)))
    # append the effect as diagnose does: a row of group "effect" and its spec in the metadata
    table, params_prov = load_params(model)
    term = CoulombFriction(1)
    row = {"index": len(table), "name": term.names[0], "group": "effect", "value": 2.0, "prior": 0.0, "std": 0.1, "identifiable": True}
    augmented = tmp_path / "augmented.parquet"
    extra = dict(params_prov.extra) | {"effects": [{"spec": term.spec(), "kind": term.kind, "values": [2.0]}]}
    save_table(augmented, pd.concat([table, pd.DataFrame([row])], ignore_index=True),
               Provenance.new("params/1", "test", {}, extra=extra))
    plain = run_validate(robot_path=RX90B, params=model, data=dragged).summary
    with_effect = run_validate(robot_path=RX90B, params=augmented, data=dragged).summary
    assert with_effect["effects"] and not plain["effects"]
    assert with_effect["joints"][0]["rms_residual"] < 0.3 * plain["joints"][0]["rms_residual"]
    for j in range(1, 6):
        assert with_effect["joints"][j]["rms_residual"] == pytest.approx(plain["joints"][j]["rms_residual"], rel=1e-9)


@pytest.mark.slow
def test_point_to_point_record_identifies_and_validates_with_the_defaults(cad_prior, rx90b, tmp_path):
    """Issue #15: a non-periodic record (point-to-point moves with standstills at 1 kHz, no velocities
    in the file) identifies and validates with the defaults: the parallel filter's cut-off from the
    motion's band, the noise from the spectrum above it; on another record the filtered residual is
    within 2x that of the true parameters through the same filter, and the payload within 2 %."""
    from synthetic import point_to_point_measurement

    from rx90.model.identification.parallel_filter import ParallelFilter
    from rx90.model.identification.problem import build_problem
    from rx90.pipeline.measurements import records_of

    train = point_to_point_measurement(tmp_path / "a.parquet", rx90b, seed=1, moves=8)
    other = point_to_point_measurement(tmp_path / "b.parquet", rx90b, seed=2, moves=8)
    result = run_identify(robot_path=cad_prior, data=[train], out=tmp_path / "out", figures=False)
    assert not result.summary["filter"][0]["periodic"] and result.summary["noise_std_scaled"] > 0
    assert result.summary["payload_mass_kg"] == pytest.approx(4.12, rel=0.02)
    validation = run_validate(robot_path=cad_prior, params=result.params_path, data=other)
    records, _ = records_of(rx90b, [other])
    f = validation.summary["filter"][0]
    records[0].filter = ParallelFilter(f["cutoff_hz"], f["decimation"], f["sample_rate_hz"], f["periodic"])
    mode = (validation.summary["presliding"], 1.0)
    bound = build_problem(rx90b, records, [mode], n_time_blocks=1).joint_residuals(mode, rx90b.p_prior)
    for row, truth in zip(validation.summary["joints_filtered"], bound):
        assert row["relative_rms"] <= 2.0 * truth["relative_rms"], (row, truth)
