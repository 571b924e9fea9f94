"""Stage rx90 fit-friction: stribeck/1 -> friction/1 + figures, make-style, bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from rx90.artefacts import Provenance, load_table, save_table
from rx90.cli import app
from rx90.pipeline.fit_friction import run_fit_friction

from conftest import RX90B
from synthetic import stribeck_frame, write_stribeck

runner = CliRunner()


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fit")
    df, truth = stribeck_frame(seed=1)
    data = write_stribeck(tmp / "stribeck.parquet", df)
    return tmp, data, truth, run_fit_friction(data=data, out=tmp / "out", robot=RX90B)


def test_recovers_table_3_1(fitted):
    _, _, truth, result = fitted
    table, prov = load_table(result.friction_path, "friction/1")
    assert prov.schema == "friction/1"
    assert list(table["model"]) == ["1", "2", "3", "4", "a", "b", "c"]
    for key, model in truth.models.items():
        row = table[table["model"] == key].iloc[0]
        assert row["kind"] == model.kind
        assert row["T_aBL"] == pytest.approx(model.T_aBL, rel=0.10)
        assert row["qd_s"] == pytest.approx(model.qd_s, rel=0.30)
        if model.kind == "gear":
            assert row["c_v"] == pytest.approx(model.c_v, rel=0.05)
            assert row["delta_v"] == pytest.approx(model.delta_v, rel=0.10)
        if key in "1234":
            # thesis conclusion: the classic model fits far worse (noise level 0.02)
            assert row["rms_log_error"] <= 1.5 * 0.02
            assert row["classic_rms_log_error"] >= 2.5 * row["rms_log_error"]
    names = {p.name for p in result.figures}
    assert {"stribeck.png", "stribeck_loglog.png", "classic_fits.png", "relative_error.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in result.figures)


def test_second_run_is_skipped_and_force_recomputes(fitted):
    tmp, data, _, first = fitted
    again = run_fit_friction(data=data, out=tmp / "out", robot=RX90B)
    assert again.skipped and again.summary["models"] == first.summary["models"]
    forced = run_fit_friction(data=data, out=tmp / "out", robot=RX90B, force=True, figures=False)
    assert not forced.skipped
    assert forced.figures == [] and forced.summary["figures"] == []  # figures=False: none drawn, none reported


def test_cli_json(fitted):
    tmp, data, _, _ = fitted
    result = runner.invoke(app, ["fit-friction", "--data", str(data), "--robot", str(RX90B), "--out", str(tmp / "out"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    m1 = summary["models"]["1"]
    assert set(m1) >= {"T_aBL", "qd_s", "delta_a", "c_v", "delta_v", "rms_log_error", "classic_rms_log_error"}
    assert summary["models"]["b"]["kind"] == "bearing" and "T_vl" in summary["models"]["b"]


def test_temperature_law_recovered(tmp_path):
    df, _ = stribeck_frame(seed=2, temperatures=[25.0, 35.0, 45.0, 55.0], beta_K=2200.0)
    df = df[df["joint"] <= 4]
    data = write_stribeck(tmp_path / "warm.parquet", df)
    result = run_fit_friction(data=data, out=tmp_path / "out")
    for key in "1234":
        assert result.summary["models"][key]["beta_K"] == pytest.approx(2200.0, rel=0.10)
    assert (tmp_path / "out" / "temperature.png").exists()


def _bad(tmp_path, df, name="bad.parquet"):
    path = tmp_path / name
    save_table(path, df, Provenance.new("stribeck/1", "test", {}))
    return path


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda df: df.drop(columns=["tau"]), "tau"),
        (lambda df: df.assign(tau=df["tau"].where(df.index != 3, np.nan)), "tau"),
        (lambda df: df.assign(tau=df["tau"].astype(str)), "tau"),
        (lambda df: df[(df["joint"] == 1)].iloc[:4], "plateaus"),
        (lambda df: df[(df["joint"] == 1) & (df["qd"].abs() < 0.3)], "0.5"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, mutate, words):
    df, _ = stribeck_frame(seed=3, repeats=1)
    path = _bad(tmp_path, mutate(df[df["joint"] <= 4].reset_index(drop=True)))
    result = runner.invoke(app, ["fit-friction", "--data", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "bad.parquet" in lines[0] and words in lines[0], result.stderr
    assert not (tmp_path / "o" / "friction.parquet").exists()


def test_wrong_schema_refused(tmp_path):
    path = tmp_path / "not_stribeck.parquet"
    save_table(path, pd.DataFrame({"joint": [1], "qd": [1.0], "tau": [1.0]}), Provenance.new("friction/1", "test", {}))
    result = runner.invoke(app, ["fit-friction", "--data", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "stribeck" in result.stderr
