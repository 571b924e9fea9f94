"""The command line: summaries, --json, one-line errors with exit status 2."""

from __future__ import annotations

import json

import pandas as pd
from typer.testing import CliRunner

from rx90 import __version__
from rx90.cli import app

from conftest import PUMA560, RX90B

runner = CliRunner()


def test_version_and_help():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.stdout
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "config" in result.stdout


def test_config_check_summaries(tmp_path):
    for path, name, count in [(RX90B, "rx90b", 82), (PUMA560, "puma560", 84)]:
        result = runner.invoke(app, ["config", "check", str(path)])
        assert result.exit_code == 0, result.output
        assert name in result.stdout and f"{count} parameters" in result.stdout
        result = runner.invoke(app, ["config", "check", str(path), "--json", "--out", str(tmp_path)])
        summary = json.loads(result.stdout)
        assert summary["parameter_count"] == count and summary["joints"] == 6
        assert (tmp_path / f"{name}.config-check.json").exists()


def test_config_check_bad_input_is_one_line_exit_2(tmp_path):
    text = RX90B.read_text().replace("mass: 28.0", "mass: -28.0")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    result = runner.invoke(app, ["config", "check", str(bad)])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "bad.yaml" in lines[0] and "links[1].mass" in lines[0]
    assert "Traceback" not in result.output
    result = runner.invoke(app, ["config", "check", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 2 and "file not found" in result.stderr


def test_artefacts_show(tmp_path):
    from rx90.artefacts import Provenance, save_table

    path = tmp_path / "stribeck.parquet"
    df = pd.DataFrame({"joint": [1, 1], "qd": [0.1, 1.0], "tau": [5.0, 20.0]})
    save_table(path, df, Provenance.new("stribeck/1", "test", {}))
    result = runner.invoke(app, ["artefacts", "show", str(path)])
    assert result.exit_code == 0, result.output
    assert "stribeck/1" in result.stdout
    result = runner.invoke(app, ["artefacts", "show", str(path), "--json"])
    info = json.loads(result.stdout)
    assert info["schema"] == "stribeck/1"
    broken = tmp_path / "broken.parquet"
    broken.write_bytes(path.read_bytes()[:40])
    result = runner.invoke(app, ["artefacts", "show", str(broken)])
    assert result.exit_code == 2 and "broken.parquet" in result.stderr


def test_excite_infeasible_exits_2(tmp_path):
    result = runner.invoke(app, ["excite", "--robot", str(RX90B), "--out", str(tmp_path / "e"), "--random-count", "3",
                                 "--starts", "1", "--keep-out", "-5,-5,-5,5,5,5"])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "keep-out" in lines[0], result.stderr
