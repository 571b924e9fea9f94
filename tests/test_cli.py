"""The command line: summaries, --json, one-line errors with exit status 2."""

from __future__ import annotations

import json

import pandas as pd
from typer.testing import CliRunner

from rx90 import __version__
from rx90.cli import app

import pytest

from conftest import PUMA560, ROOT, RX90B

runner = CliRunner()


def test_version_and_help():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and __version__ in result.stdout
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0 and "config" in result.stdout


def test_config_check_summaries(tmp_path):
    for path, name, count in [(RX90B, "rx90b", 82), (PUMA560, "puma560", 90)]:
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


# --------------------------------------------------------------------------------------------
# --out that cannot be created, Ctrl-C, progress notes (issue 20, items 2, 3, 8, 9)
# --------------------------------------------------------------------------------------------


def _leaf_commands():
    """(argv prefix, click command) of every command, e.g. (["measure", "seam"], <Command>)."""
    import typer

    def walk(group, prefix):
        for name, command in group.commands.items():
            if hasattr(command, "commands"):  # a group (typer vendors its own click)
                yield from walk(command, prefix + [name])
            else:
                yield prefix + [name], command

    return list(walk(typer.main.get_command(app), []))


def _required_arguments(command, tmp_path):
    """Dummy values for a command's required options and arguments (never read: --out fails first)."""
    argv = []
    for param in command.params:
        if param.required:
            value = str(tmp_path / "never-read.yaml")
            argv += [value] if param.param_type_name == "argument" else [param.opts[0], value]
    return argv


def test_every_command_checks_out_before_any_work(tmp_path):
    """A file in the way of --out: exit 2, one line naming the folder and the option, for every command."""
    blocker = tmp_path / "a_file"
    blocker.write_text("in the way")
    commands = [(p, c) for p, c in _leaf_commands() if any("--out" in q.opts for q in c.params)]
    assert len(commands) >= 14
    for prefix, command in commands:
        out = blocker / "sub"
        result = runner.invoke(app, prefix + _required_arguments(command, tmp_path) + ["--out", str(out)])
        assert result.exit_code == 2, (prefix, result.output)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, (prefix, result.stderr)
        assert str(out) in lines[0] and "--out" in lines[0] and "is a file" in lines[0], (prefix, lines[0])
        assert "never-read" not in lines[0] and "Traceback" not in result.output
    # the folder itself a file
    result = runner.invoke(app, ["config", "check", str(RX90B), "--out", str(blocker)])
    assert result.exit_code == 2 and "is a file, not a folder" in result.stderr


def test_out_without_permission_exits_2(tmp_path, monkeypatch):
    import os

    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: False if os.fspath(path) == str(locked) else real_access(path, mode))
    result = runner.invoke(app, ["config", "check", str(RX90B), "--out", str(locked / "new" / "deeper")])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "not writable" in lines[0] and str(locked) in lines[0], result.stderr
    assert not (locked / "new").exists()  # checked, nothing created


def test_ctrl_c_prints_interrupted_and_exits_130(monkeypatch, tmp_path):
    import rx90.config

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(rx90.config, "load_config", interrupted)
    result = runner.invoke(app, ["config", "check", str(RX90B), "--out", str(tmp_path / "o")])
    assert result.exit_code == 130, result.output
    assert result.stderr.strip() == "interrupted" and "Traceback" not in result.output


def test_os_error_from_a_stage_is_one_line(monkeypatch, tmp_path):
    import rx90.config

    def disk_full(path):
        raise OSError(28, "No space left on device", str(tmp_path / "x.parquet"))

    monkeypatch.setattr(rx90.config, "load_config", disk_full)
    result = runner.invoke(app, ["config", "check", str(RX90B)])
    assert result.exit_code == 2
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "No space left" in lines[0] and "x.parquet" in lines[0], result.stderr


def test_progress_lines_when_not_a_terminal(monkeypatch, capsys):
    from rx90.cli import stage_progress

    monkeypatch.setenv("RX90_PROGRESS", "lines")
    with stage_progress("measure stribeck") as note:
        for text in ["repeat 1/3 joint1 0.01 rad/s", "repeat 1/3 joint1 0.02 rad/s", "repeat 2/3 joint1 1e-3 rad/s",
                     "repeat 1/3 joint2 0.01 rad/s", "repeat 1/3 wrist q6=-q5 0.01 rad/s", "solving"]:
            note(text)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["measure stribeck ...", "measure stribeck: repeat 1/3 joint1 0.01 rad/s",
                     "measure stribeck: repeat 1/3 joint2 0.01 rad/s", "measure stribeck: repeat 1/3 wrist q6=-q5 0.01 rad/s",
                     "measure stribeck: solving"]
    with stage_progress("identify", quiet=True) as note:  # --json: nothing on stderr
        note("reading")
    monkeypatch.setenv("RX90_PROGRESS", "off")
    with stage_progress("identify") as note:
        note("reading")
    assert capsys.readouterr().err == ""


def test_not_realisable_warning_says_what_to_do(monkeypatch, tmp_path):
    import rx90.pipeline.identify as identify_stage
    from types import SimpleNamespace

    summary = {"n_parameters": 82, "robot": "rx90b", "rank": 50, "n_singular": 40, "condition_number": 12.0,
               "presliding": "lugre", "joints": [{"joint": 1, "rms_residual": 1.0, "relative_rms": 0.1}],
               "payload_mass_kg": None, "not_realisable": {"3": "pseudo-inertia has a negative eigenvalue"}}
    monkeypatch.setattr(identify_stage, "run_identify",
                        lambda **kw: SimpleNamespace(summary=summary, skipped=False, params_path=tmp_path / "p.parquet"))
    result = runner.invoke(app, ["identify", "--robot", str(RX90B), "--data", str(tmp_path / "m.parquet"), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    text = " ".join(result.stdout.split())
    assert "link 3 is not physically realisable" in text
    assert "--method consistent" in text and "excite more" in text and "payload prior" in text


# --------------------------------------------------------------------------------------------
# figures belong to their artefact; make settles (issue 20, items 3 and 4)
# --------------------------------------------------------------------------------------------


def _figure(value):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    fig.add_subplot().plot([0, 1], [0, value])
    return fig


def test_artefact_records_its_figures_and_a_replaced_figure_is_not_up_to_date(tmp_path):
    from rx90.artefacts import Provenance, is_up_to_date, read_provenance, save_figure, save_json, sha256_file

    data = tmp_path / "in.txt"
    data.write_text("input A")
    out = tmp_path / "out"
    first = save_figure(out / "one.png", _figure(1.0))
    second = save_figure(out / "two.png", _figure(2.0))
    summary = save_json(out / "summary.json", {"x": 1}, Provenance.new("validation/1", "test", {}, inputs=[data]))
    recorded = read_provenance(summary).figures
    assert recorded == {"one.png": sha256_file(first), "two.png": sha256_file(second)}
    assert is_up_to_date(summary, [data])
    # an interrupted run of another input replaced one figure, not the artefact
    save_figure(out / "two.png", _figure(-5.0))
    assert not is_up_to_date(summary, [data])
    save_figure(out / "two.png", _figure(2.0))  # the same drawing again: the same bytes
    assert is_up_to_date(summary, [data])
    first.unlink()
    assert not is_up_to_date(summary, [data])


def test_up_to_date_output_is_touched_for_make(tmp_path):
    import os

    from rx90.artefacts import Provenance, is_up_to_date, save_json

    data = tmp_path / "in.txt"
    data.write_text("same content")
    out = save_json(tmp_path / "out.json", {}, Provenance.new("validation/1", "test", {}, inputs=[data]))
    os.utime(out, (1_000_000, 1_000_000))
    os.utime(data, (2_000_000, 2_000_000))  # `touch`: newer, same content
    assert is_up_to_date(out, [data])
    assert out.stat().st_mtime > data.stat().st_mtime
    os.utime(out, (1_000_000, 1_000_000))
    assert is_up_to_date(out, [data], touch=False) and out.stat().st_mtime == 1_000_000
    data.write_text("another content")
    assert not is_up_to_date(out, [data]) and out.stat().st_mtime == 1_000_000  # stale: left alone


def test_make_settles_after_a_touch(tmp_path):
    """A make rule whose recipe skips by content hash: after `touch input`, one make run, then none."""
    import os
    import shutil
    import subprocess
    import sys

    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    recipe = ("from rx90.artefacts import Provenance, is_up_to_date, save_json; "
              "import sys; sys.exit(0) if is_up_to_date('out.json', ['in.txt']) else "
              "save_json('out.json', {}, Provenance.new('validation/1', 'test', {}, inputs=['in.txt'])); print('computed')")
    (tmp_path / "Makefile").write_text(f"out.json: in.txt\n\t@{sys.executable} -c \"{recipe}\"\n")
    (tmp_path / "in.txt").write_text("input")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def make(*flags):
        return subprocess.run(["make", *flags], cwd=tmp_path, env=env, capture_output=True, text=True)

    assert "computed" in make().stdout
    assert make("-q").returncode == 0
    earlier = (tmp_path / "out.json").stat().st_mtime - 10
    os.utime(tmp_path / "out.json", (earlier, earlier))
    os.utime(tmp_path / "in.txt", (earlier + 5, earlier + 5))  # touched after the output, content unchanged
    assert make("-q").returncode == 1  # make sees it stale once
    rerun = make()
    assert rerun.returncode == 0 and "computed" not in rerun.stdout  # skipped by hash
    assert make("-q").returncode == 0  # and settled


@pytest.mark.slow
def test_interrupted_fit_friction_then_rerun_recomputes_its_figures(tmp_path, monkeypatch):
    """Issue 20 item 3: a run of input B interrupted after its figures; a rerun of input A must recompute."""
    import rx90.pipeline.fit_friction as stage
    from rx90.artefacts import sha256_file

    from synthetic import stribeck_frame, write_stribeck

    df, _ = stribeck_frame(seed=1, n_speeds=10, repeats=2)
    one_joint = df[df["joint"] == 1].drop(columns=[c for c in ("qd5", "qd6") if c in df.columns])
    data_a = write_stribeck(tmp_path / "a.parquet", one_joint)
    data_b = write_stribeck(tmp_path / "b.parquet", one_joint.assign(tau=one_joint["tau"] * 1.5))
    out = tmp_path / "out"
    first = stage.run_fit_friction(data=data_a, out=out, robot=PUMA560)  # per-joint friction models
    hashes = {p.name: sha256_file(p) for p in first.figures}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(stage, "save_table", interrupted)
        result = runner.invoke(app, ["fit-friction", "--data", str(data_b), "--robot", str(PUMA560), "--out", str(out)])
    assert result.exit_code == 130 and "interrupted" in result.stderr
    assert {p.name: sha256_file(p) for p in first.figures} != hashes  # B's figures beside A's artefact
    again = stage.run_fit_friction(data=data_a, out=out, robot=PUMA560)
    assert not again.skipped
    assert {p.name: sha256_file(p) for p in again.figures} == hashes
    assert stage.run_fit_friction(data=data_a, out=out, robot=PUMA560).skipped
