"""rx90 sweep: cell files, placements as rigid moves of the part, sweep/1 rows, serial = Dask, bad input."""

from __future__ import annotations

import logging
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rx90.artefacts import load_table, read_provenance
from rx90.cli import app
from rx90.config import load_seam_config
from rx90.errors import ConfigError, Rx90Error
from rx90.model.seam import placement as pl
from rx90.model.seam.geometry import SeamGeometry, seam_path
from rx90.model.seam.run import joint_path
from rx90.pipeline.sweep import run_sweep

from conftest import RX90B, ROOT

runner = CliRunner()
SHORT = "profile: {kind: ramped_sine, acceleration_time: 0.1 s, rest_before: 0.1 s, rest_after: 0.1 s}\n"


def _seam_files(folder):
    """Two short seams (a line and a corner) where the demo seams lie, so a run takes a fraction of a second."""
    line = folder / "short_line.yaml"
    line.write_text("kind: seam\nname: short_line\ntype: line\nworkpiece: {xyz: [0.60, -0.05, 0.30], rpy: [0, 0, 0]}\n"
                    'points: [["0 mm", "0 mm", "0 mm"], ["0 mm", "120 mm", "0 mm"]]\nspeed: "100 mm/s"\n' + SHORT)
    corner = folder / "short_corner.yaml"
    corner.write_text("kind: seam\nname: short_corner\ntype: corner\nworkpiece: {xyz: [0.50, -0.05, 0.30], rpy: [0, 0, 0]}\n"
                      'points: [["0 mm", "0 mm", "0 mm"], ["0 mm", "80 mm", "0 mm"], ["60 mm", "80 mm", "0 mm"]]\n'
                      'radius: "20 mm"\nspeed: "100 mm/s"\norientation: follow\n' + SHORT)
    return [line, corner]


def _cell_file(folder, text=None):
    path = folder / "cell.yaml"
    path.write_text(text or "kind: cell\nname: two\npivot: [0.6, 0.0, 0.3]\n"
                    "placements:\n  - {name: nominal}\n  - {name: shifted, xyz: ['50 mm', '0 mm', '0 mm']}\n")
    return path


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    """2 seams x 2 speeds x 2 placements, serial: the reference for the Dask runs."""
    folder = tmp_path_factory.mktemp("sweep")
    seams = _seam_files(folder)
    result = run_sweep(seam_files=seams, speeds="60,200", cell_file=_cell_file(folder), robot_path=RX90B,
                       out=folder / "serial", serial=True)
    return folder, seams, result


# --------------------------------------------------------------------------------------------
# Cell files and placements (pure)
# --------------------------------------------------------------------------------------------


def test_cell_grid_expands_in_a_fixed_order_with_named_points():
    cell = pl.parse_cell({"kind": "cell", "name": "g", "grid": {"x": ["-100 mm", "100 mm"],
                                                              "yaw": {"from": "0 deg", "to": "20 deg", "count": 3}}})
    assert cell.is_grid and cell.grid_axes == ["x", "yaw"] and len(cell.placements) == 6
    assert [p.grid_index for p in cell.placements] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert cell.placements[1].name == "x=-100mm, yaw=+10deg"
    assert cell.placements[5].xyz == (0.1, 0.0, 0.0) and cell.placements[5].rpy[2] == pytest.approx(math.radians(20))
    shipped = [pl.parse_cell(__import__("yaml").safe_load(p.read_text()), str(p)) for p in sorted((ROOT / "configs" / "cells").glob("*.yaml"))]
    assert {c.name: len(c.placements) for c in shipped} == {"demo_cell": 5, "table_grid": 9}


@pytest.mark.parametrize("data, field, words", [
    ({"grid": {}}, "grid", "no axis"),
    ({"grid": {"x": []}}, "grid", "'x' is empty"),
    ({"grid": {"x": {"from": 0, "to": 1, "count": 0}}}, "grid.x", "count"),
    ({"grid": {"w": [1]}}, "grid.w", "unknown field"),
    ({"grid": {"x": ["1 mm", "1 mm"]}}, "grid", "repeats"),
    ({"placements": []}, "placements", "empty"),
    ({"placements": [{"name": "a"}, {"name": "a"}]}, "placements", "unique"),
    ({"placements": [{"name": "a", "xyz": [0, 0]}]}, "placements[0].xyz", "at least 3"),
    ({"placements": [{"name": "a", "rpy": ["ten deg", 0, 0]}]}, "placements[0].rpy[0]", "number"),
    ({"grid": {"x": ["10 deg"]}}, "grid.x[0]", "but this field is a length"),
    ({"grid": {"yaw": {"from": "0 mm", "to": "1 deg", "count": 2}}}, "grid.yaw", "this field is an angle"),
    ({"placements": [{"name": "a", "rpy": ["10 mm", 0, 0]}]}, "placements[0].rpy[0]", "this field is an angle"),
    ({}, "(top level)", "exactly one"),
    ({"grid": {"x": [0]}, "placements": [{"name": "a"}]}, "(top level)", "exactly one"),
])
def test_bad_cell_files_name_the_field(data, field, words):
    with pytest.raises(ConfigError) as info:
        pl.parse_cell({"kind": "cell", "name": "c", **data}, "cell.yaml")
    assert info.value.file == "cell.yaml" and info.value.field == field and words in info.value.message


@given(start=st.integers(1, 400), step=st.integers(1, 100), count=st.integers(1, 30))
@settings(max_examples=60, deadline=None)
def test_speed_range_includes_its_stop(start, step, count):
    stop = start + step * (count - 1)
    speeds = pl.speed_grid(f"{start}:{stop}:{step}")
    assert len(speeds) == count and speeds[0] == pytest.approx(start * 1e-3) and speeds[-1] == pytest.approx(stop * 1e-3)
    assert pl.speed_grid(",".join(str(start + step * k) for k in reversed(range(count)))) == pytest.approx(speeds)


@pytest.mark.parametrize("text, words", [("", "no speeds"), ("500:100:50", "below the start"), ("100:500:0", "positive"),
                                         ("100:500", "START:STOP:STEP"), ("a,b", "numbers"), ("0,100", "positive"),
                                         ("1:100000:1", "more than")])
def test_bad_speed_grids(text, words):
    with pytest.raises(Rx90Error) as info:
        pl.speed_grid(text)
    assert info.value.field == "--speeds" and words in info.value.message


@given(st.tuples(*[st.floats(-3.0, 3.0)] * 2), st.floats(-1.5, 1.5))
@settings(max_examples=60, deadline=None)
def test_rpy_round_trip(roll_yaw, pitch):
    rpy = (roll_yaw[0], pitch, roll_yaw[1])
    assert np.allclose(pl.rpy_matrix(pl.matrix_rpy(pl.rpy_matrix(rpy))), pl.rpy_matrix(rpy), atol=1e-12)


def test_placement_moves_every_seam_point_and_the_beam_rigidly():
    seam = load_seam_config(ROOT / "configs" / "seams" / "corner_fixed.yaml")
    move = pl.Placement("t", (0.01, -0.02, 0.03), (0.1, -0.2, 0.3), (0.6, 0.0, 0.3))
    moved = pl.place_seam(seam, move)
    R = pl.rpy_matrix(move.rpy)
    before, after = SeamGeometry.from_config(seam).points, SeamGeometry.from_config(moved).points
    expected = np.asarray(move.pivot) + np.asarray(move.xyz) + (before - np.asarray(move.pivot)) @ R.T
    assert np.abs(after - expected).max() < 1e-12
    beam_before = seam_path(seam).R_world_seam[0][:, 2]
    assert np.allclose(seam_path(moved).R_world_seam[0][:, 2], R @ beam_before, atol=1e-12)
    same = pl.place_seam(seam, pl.Placement("zero", (0, 0, 0), (0, 0, 0), (0.6, 0.0, 0.3)))
    assert np.abs(SeamGeometry.from_config(same).points - before).max() < 1e-15


def test_turning_the_part_about_axis_1_turns_only_joint_1(rx90b):
    """Independent of the placement code: the RX90's base axis is vertical, so a yaw of the part about it
    by psi keeps the arm's posture and adds psi to q1 along the whole seam (joint velocities unchanged)."""
    seam = load_seam_config(ROOT / "configs" / "seams" / "corner_fixed.yaml")
    psi = math.radians(15.0)
    turned = pl.place_seam(seam, pl.Placement("turned", (0, 0, 0), (0, 0, psi), (0, 0, 0)))
    q0, qd0 = joint_path(rx90b, seam, seam_path(seam))
    q1, qd1 = joint_path(rx90b, turned, seam_path(turned))
    assert np.abs(q1[:, 0] - q0[:, 0] - psi).max() < 1e-9
    assert np.abs(q1[:, 1:] - q0[:, 1:]).max() < 1e-9 and np.abs(qd1 - qd0).max() < 1e-7


def test_unreachable_placement_is_a_row_with_its_reason(rx90b, tmp_path):
    seam = load_seam_config(_seam_files(tmp_path)[0])
    far = pl.Placement("far", (2.0, 0.0, 0.0), (0, 0, 0))
    row = pl.evaluate_row(rx90b, seam, far, 0.1)
    assert row["status"] == "unreachable" and "not reachable" in row["reason"] and not row["feasible"]
    assert math.isnan(row["peak_y_mm"])
    fast = pl.evaluate_row(rx90b, seam, pl.Placement("nominal", (0, 0, 0), (0, 0, 0)), 3.0)
    assert fast["status"] == "unreachable" and ("too short" in fast["reason"] or "limit" in fast["reason"])


def test_an_exception_in_the_model_is_a_failed_row(rx90b, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise FloatingPointError("solver diverged")

    monkeypatch.setattr(pl, "run_one", broken)
    row = pl.evaluate_row(rx90b, load_seam_config(_seam_files(tmp_path)[0]), pl.Placement("n", (0, 0, 0), (0, 0, 0)), 0.1)
    assert row["status"] == "failed" and row["reason"] == "FloatingPointError: solver diverged"


def test_highest_feasible_speed_and_best_placement():
    def row(s, p, v, ok, verdict="x", peak=0.05):
        return {"seam_index": s, "placement_index": p, "speed_mm_s": v, "feasible": ok, "reason": "", "verdict": verdict,
                "status": "ok", "peak_y_mm": peak, "peak_z_mm": 0.01, "tolerance_y_mm": 0.1, "tolerance_z_mm": 0.1}

    rows = [row(0, 0, 100, True), row(0, 0, 200, True), row(0, 0, 300, False, "out of tolerance"),
            row(0, 1, 100, True), row(0, 1, 200, False), row(0, 1, 300, True),
            row(1, 0, 100, True), row(1, 0, 200, False), row(1, 0, 300, False),
            row(1, 1, 100, True), row(1, 1, 200, True), row(1, 1, 300, True)]
    highest = pl.highest_feasible_speeds(rows)
    assert highest[(0, 0)] == {"speed_mm_s": 200, "next_mm_s": 300, "limited_by": "out of tolerance", "non_monotone": False}
    assert highest[(0, 1)]["speed_mm_s"] == 300 and highest[(0, 1)]["non_monotone"]
    assert highest[(1, 1)]["next_mm_s"] is None
    best = pl.best_placement(highest, rows, 2, 2)
    assert best["per_placement"] == [100, 300] and best["placement_index"] == 1 and best["speed_mm_s"] == 300
    # equal part speeds: the placement whose worst seam keeps more margin to the band wins
    tie = [row(0, 0, 100, True, peak=0.09), row(0, 1, 100, True, peak=0.06), row(0, 2, 100, True, peak=0.08)]
    best = pl.best_placement(pl.highest_feasible_speeds(tie), tie, 1, 3)
    assert best["placement_index"] == 1 and best["worst_error_ratio"] == pytest.approx([0.9, 0.6, 0.8])
    # a seam feasible nowhere: the placement where the most seams are feasible
    nowhere = [row(0, 0, 100, False), row(1, 0, 100, False), row(0, 1, 100, True), row(1, 1, 100, False)]
    best = pl.best_placement(pl.highest_feasible_speeds(nowhere), nowhere, 2, 2)
    assert best["speed_mm_s"] == 0 and best["placement_index"] == 1 and best["feasible_seams"] == [0, 1]


# --------------------------------------------------------------------------------------------
# The stage
# --------------------------------------------------------------------------------------------


def test_refined_rows_follow_the_grid(tmp_path):
    seams = _seam_files(tmp_path)
    cell = _cell_file(tmp_path, "kind: cell\nname: one\nplacements:\n  - {name: nominal}\n")
    result = run_sweep(seam_files=seams[:1], speeds="60,2000", cell_file=cell, robot_path=RX90B, out=tmp_path / "o",
                       serial=True, refine=2)
    t = result.table
    assert list(t.refined) == [False, False, True, True] and list(t.feasible[:2]) == [True, False]
    assert t.status[1] == "unreachable" and "too short to reach 2000 mm/s" in t.reason[1]
    low, high = 60.0, 2000.0
    for k in (2, 3):  # each refined speed halves the bracket [highest feasible, lowest infeasible above it]
        assert t.speed_mm_s[k] == pytest.approx((low + high) / 2)
        low, high = (t.speed_mm_s[k], high) if t.feasible[k] else (low, t.speed_mm_s[k])
    (h,) = result.summary["highest_feasible"]
    assert h["highest_feasible_mm_s"] == pytest.approx(low) and h["next_infeasible_mm_s"] == pytest.approx(high)


def test_refinement_bisects_between_the_highest_feasible_and_the_next_speed(tmp_path):
    from rx90.pipeline.sweep import _refinement_tasks

    seams = [load_seam_config(p) for p in _seam_files(tmp_path)]
    cell = pl.parse_cell({"kind": "cell", "name": "c", "placements": [{"name": "a"}, {"name": "b"}]})
    rows = [{"seam_index": 0, "placement_index": 0, "speed_mm_s": 100.0, "feasible": True, "reason": "", "verdict": ""},
            {"seam_index": 0, "placement_index": 0, "speed_mm_s": 200.0, "feasible": False, "reason": "", "verdict": "out"},
            {"seam_index": 1, "placement_index": 1, "speed_mm_s": 100.0, "feasible": False, "reason": "", "verdict": "out"},
            {"seam_index": 0, "placement_index": 1, "speed_mm_s": 100.0, "feasible": True, "reason": "", "verdict": ""}]
    tasks = _refinement_tasks(rows, seams, cell)
    assert [(t.seam_index, t.placement_index, t.speed, t.refined) for t in tasks] == [(0, 0, pytest.approx(0.15), True)]


def test_small_sweep_rows_verdicts_and_figures(small_sweep, rx90b):
    folder, seams, result = small_sweep
    table, prov = load_table(result.table_path, "sweep/1")
    # the zero placement is the seam file's own pose: its row is what rx90 simulate's evaluation gives
    from rx90.model.seam.run import run_one

    direct = run_one(rx90b, load_seam_config(seams[0]), speed=0.06).summary
    row = table.iloc[0]
    assert row.peak_y_mm == pytest.approx(direct["max_abs_error_y_mm"], rel=1e-6)
    assert row.peak_z_mm == pytest.approx(direct["max_abs_error_z_mm"], rel=1e-6)
    assert row.feasible == direct["within_tolerance"]
    assert prov.schema == "sweep/1" and len(table) == 8
    assert list(zip(table.seam, table.placement, table.speed_mm_s))[:4] == [
        ("short_line", "nominal", 60.0), ("short_line", "nominal", 200.0), ("short_line", "shifted", 60.0),
        ("short_line", "shifted", 200.0)]
    ok = table[table.status == "ok"]
    assert len(ok) == 6, table[["seam", "placement", "speed_mm_s", "reason"]]
    # the corner of 20 mm turned by a following head at 200 mm/s asks joint 4 for more than its speed limit
    unreachable = table[table.status == "unreachable"]
    assert list(zip(unreachable.seam, unreachable.speed_mm_s)) == [("short_corner", 200.0)] * 2
    assert unreachable.reason.str.contains("joint 4 at .* deg/s exceeds its 409 deg/s limit").all()
    stops = ok[ok.emergency_stop_joint > 0]  # at 60 mm/s the head's turn trips joint 4's following-error monitor
    assert len(stops) == 2 and (stops.following_error_margin < 0).all() and (stops.margin_joint == stops.emergency_stop_joint).all()
    # the verdict is the tolerance band applied to the peaks (and no emergency stop), and the peak lies on the seam
    assert (ok.feasible == ((ok.peak_y_mm <= 0.1) & (ok.peak_z_mm <= 0.1) & (ok.emergency_stop_joint == 0))).all()
    assert ((ok.peak_y_at_mm >= 0) & (ok.peak_y_at_mm <= ok.seam_length_mm + 1e-9)).all()
    assert ((ok.following_error_margin > -1) & (ok.following_error_margin < 1)).all() and ok.margin_joint.between(1, 6).all()
    s = result.summary
    assert s["counts"] == {"ok": 6, "unreachable": 2, "failed": 0} and len(s["highest_feasible"]) == 4
    assert [(u["seam"], u["speeds_mm_s"]) for u in s["unreachable"]] == [("short_corner", [200.0])] * 2
    for h in s["highest_feasible"]:
        sub = ok[(ok.seam == h["seam"]) & (ok.placement == h["placement"]) & ok.feasible]
        assert h["highest_feasible_mm_s"] == (sub.speed_mm_s.max() if len(sub) else None)
    part = s["best_placement"]["part_speed_per_placement_mm_s"]
    assert part[s["best_placement"]["placement"]] == max(part.values())
    assert all(p.exists() and p.stat().st_size > 10_000 for p in result.figures)
    assert read_provenance(result.summary_path).schema == "sweep/1"
    again = run_sweep(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B,
                      out=folder / "serial", serial=True)
    assert again.skipped and again.table.equals(table)


@pytest.mark.slow  # two worker processes import rx90 and load its numba kernels: about 20 s
def test_dask_local_cluster_gives_the_serial_numbers(small_sweep):
    folder, seams, serial = small_sweep
    result = run_sweep(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B,
                       out=folder / "dask", workers=2)
    assert "2 worker processes" in result.summary["executor"]
    pd.testing.assert_frame_equal(result.table, serial.table, check_exact=True)


def test_existing_scheduler_and_a_failed_task_keeps_the_others(small_sweep, monkeypatch):
    from distributed import LocalCluster

    folder, seams, serial = small_sweep
    evaluate = pl.evaluate_row

    def corner_crashes(robot, seam, *args, **kwargs):
        if seam.name == "short_corner" and kwargs.get("placement_index") == 1:
            raise RuntimeError("worker lost its model")
        return evaluate(robot, seam, *args, **kwargs)

    monkeypatch.setattr(pl, "evaluate_row", corner_crashes)  # workers are threads of this process here
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster:
        result = run_sweep(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B,
                           out=folder / "scheduler", scheduler=cluster.scheduler_address, force=True)
    failed = result.table[result.table.status == "failed"]
    assert list(zip(failed.seam, failed.placement)) == [("short_corner", "shifted")] * 2
    assert failed.reason.str.contains("RuntimeError: worker lost its model").all()
    assert [f["task"] for f in result.summary["failed_tasks"]] == [
        "seam short_corner at 60 mm/s, placement shifted", "seam short_corner at 200 mm/s, placement shifted"]
    kept = result.table.status != "failed"
    pd.testing.assert_frame_equal(result.table[kept], serial.table[kept], check_exact=True)


# --------------------------------------------------------------------------------------------
# Bad input through the command line: one line, exit 2, before any computation
# --------------------------------------------------------------------------------------------


def test_cli_sweep_summary_and_json(tmp_path):
    seams = _seam_files(tmp_path)
    cell = _cell_file(tmp_path, "kind: cell\nname: one\nplacements:\n  - {name: nominal}\n")
    args = ["sweep", "--seams", str(seams[0]), "--speeds", "100", "--placements", str(cell), "--serial", "--out", str(tmp_path / "o")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "1 runs (1 simulated, 0 unreachable, 0 failed) on serial" in result.stdout
    assert "best placement: nominal (every seam up to 100 mm/s" in result.stdout
    again = runner.invoke(app, args + ["--json"])
    summary = __import__("json").loads(again.stdout)
    assert summary["best_placement"]["placement"] == "nominal" and summary["rows"] == 1


def _one_line_error(args):
    result = runner.invoke(app, ["sweep", *args])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1, (result.exit_code, result.stderr, result.stdout)
    return lines[0]


def test_cli_empty_grid(tmp_path):
    seams = _seam_files(tmp_path)
    cell = _cell_file(tmp_path, "kind: cell\nname: empty\ngrid:\n  x: []\n")
    line = _one_line_error(["--seams", str(seams[0]), "--speeds", "100", "--placements", str(cell), "--out", str(tmp_path / "o")])
    assert "cell.yaml: grid: grid axis 'x' is empty" in line
    line = _one_line_error(["--seams", str(seams[0]), "--speeds", "300:100:50", "--placements", str(_cell_file(tmp_path)),
                            "--out", str(tmp_path / "o")])
    assert "--speeds" in line and "empty" in line
    assert not (tmp_path / "o" / "sweep.parquet").exists()


def test_cli_seam_that_does_not_parse(tmp_path):
    seams = _seam_files(tmp_path)
    broken = tmp_path / "broken.yaml"
    broken.write_text("kind: seam\nname: [unclosed\n")
    line = _one_line_error(["--seams", f"{seams[0]},{broken}", "--speeds", "100", "--placements", str(_cell_file(tmp_path)),
                            "--out", str(tmp_path / "o")])
    assert "broken.yaml: not valid YAML" in line
    typo = tmp_path / "typo.yaml"
    typo.write_text(seams[0].read_text().replace("speed:", "sped:"))
    line = _one_line_error(["--seams", str(typo), "--speeds", "100", "--placements", str(_cell_file(tmp_path)),
                            "--out", str(tmp_path / "o")])
    assert "typo.yaml" in line and "speed" in line


def test_cli_two_seams_of_one_name(tmp_path):
    seams = _seam_files(tmp_path)
    twin = tmp_path / "twin.yaml"
    twin.write_text(seams[1].read_text().replace("name: short_corner", "name: short_line"))
    line = _one_line_error(["--seams", f"{seams[0]},{twin}", "--speeds", "100", "--placements", str(_cell_file(tmp_path)),
                            "--out", str(tmp_path / "o")])
    assert "twin.yaml: name: seam name 'short_line' is also the name of" in line


def test_cli_unreachable_scheduler_after_a_short_timeout(tmp_path):
    import socket
    import time

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.perf_counter()
    line = _one_line_error(["--seams", str(_seam_files(tmp_path)[0]), "--speeds", "100", "--placements", str(_cell_file(tmp_path)),
                            "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "1", "--out", str(tmp_path / "o")])
    assert f"cannot reach the Dask scheduler at 'tcp://127.0.0.1:{port}' within 1 s" in line
    assert time.perf_counter() - start < 15
    line = _one_line_error(["--seams", str(_seam_files(tmp_path)[0]), "--speeds", "100", "--placements", str(_cell_file(tmp_path)),
                            "--scheduler", "127.0.0.1", "--out", str(tmp_path / "o")])
    assert "not a Dask scheduler address" in line and "missing port" in line


# --------------------------------------------------------------------------------------------
# Resume: rows checkpointed as they finish, only the missing ones computed again
# --------------------------------------------------------------------------------------------


def _interrupt_after(rows):
    """A progress callback that presses Ctrl-C once ``rows`` rows are done."""
    def progress(done, total, what):
        if done >= rows:
            raise KeyboardInterrupt

    return progress


def _counting_run_task(monkeypatch):
    from rx90.pipeline import sweep

    computed = []
    run_task = sweep.run_task

    def counted(files, task, *args, **kwargs):
        computed.append(task.key)
        return run_task(files, task, *args, **kwargs)

    monkeypatch.setattr(sweep, "run_task", counted)
    return computed


def test_resume_after_an_interrupt_computes_only_the_missing_rows(small_sweep, tmp_path, monkeypatch):
    from rx90.pipeline.sweep import CHECKPOINT_FOLDER, SweepInterrupted

    folder, seams, serial = small_sweep
    out = tmp_path / "o"
    args = dict(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B, out=out, serial=True)
    with pytest.raises(SweepInterrupted) as info:
        run_sweep(**args, progress=_interrupt_after(4))
    assert info.value.rows == 4 and info.value.folder == out / CHECKPOINT_FOLDER
    rows = sorted(p.name for p in (out / CHECKPOINT_FOLDER).iterdir())
    assert len(rows) == 5 and "manifest.json" in rows  # four rows and the manifest; no temporary file
    assert not (out / "sweep.parquet").exists()
    computed = _counting_run_task(monkeypatch)
    result = run_sweep(**args, resume=True)
    assert len(computed) == 4 and result.summary["reused_rows"] == 4 and result.summary["rows"] == 8
    pd.testing.assert_frame_equal(result.table, serial.table, check_exact=True)
    assert not (out / CHECKPOINT_FOLDER).exists()  # the table is written: the checkpoint has served


def test_an_interrupt_inside_a_row_leaves_no_half_row(small_sweep, tmp_path, monkeypatch):
    from rx90.pipeline import sweep

    folder, seams, serial = small_sweep
    out = tmp_path / "o"
    run_task, calls = sweep.run_task, []

    def stopped_in_the_third(files, task, *args, **kwargs):
        calls.append(task.key)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C while the third row computes
        return run_task(files, task, *args, **kwargs)

    monkeypatch.setattr(sweep, "run_task", stopped_in_the_third)
    args = dict(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B, out=out, serial=True)
    with pytest.raises(sweep.SweepInterrupted):
        run_sweep(**args)
    kept = sorted(p.stem for p in (out / sweep.CHECKPOINT_FOLDER).iterdir() if p.name != "manifest.json")
    assert kept == sorted(calls[:2])
    monkeypatch.setattr(sweep, "run_task", run_task)
    result = run_sweep(**args, resume=True)
    assert result.summary["reused_rows"] == 2
    pd.testing.assert_frame_equal(result.table, serial.table, check_exact=True)


def test_resume_refuses_other_inputs(small_sweep, tmp_path, monkeypatch):
    from rx90.pipeline import sweep

    folder, seams, _ = small_sweep
    out = tmp_path / "o"
    args = dict(speeds="60,200", cell_file=folder / "cell.yaml", out=out, serial=True)
    with pytest.raises(sweep.SweepInterrupted):
        run_sweep(seam_files=seams, robot_path=RX90B, **args, progress=_interrupt_after(2))
    robot = tmp_path / "rx90b.yaml"
    robot.write_text(RX90B.read_text() + "\n# an edited copy\n")
    moved = tmp_path / "short_line.yaml"
    moved.write_text(seams[0].read_text().replace("0.60, -0.05", "0.61, -0.05"))
    for change, words in ((dict(seam_files=seams, robot_path=robot), "model files"),
                          (dict(seam_files=[moved, seams[1]], robot_path=RX90B), "seam files"),
                          (dict(seam_files=seams, robot_path=RX90B, seed=3), "seed")):
        with pytest.raises(Rx90Error) as info:
            run_sweep(**change, **args, resume=True)
        assert info.value.field == "--resume" and f"computed with other {words}" in info.value.message
    line = _one_line_error(["--seams", ",".join(map(str, seams)), "--speeds", "60,200", "--placements",
                            str(folder / "cell.yaml"), "--serial", "--seed", "3", "--resume", "--out", str(out)])
    assert "sweep.rows: --resume: cannot resume: the checkpointed rows were computed with other seed" in line
    monkeypatch.setattr(sweep, "code_digest", lambda: "0" * 64)
    with pytest.raises(Rx90Error, match="other rx90 code"):
        run_sweep(seam_files=seams, robot_path=RX90B, **args, resume=True)


# --------------------------------------------------------------------------------------------
# A real scheduler: `dask scheduler` and `dask worker` started as programs of their own
# --------------------------------------------------------------------------------------------


class _ExternalCluster:
    """``dask scheduler`` on a free port (port 0, address from its scheduler file) and ``dask worker`` processes.

    Each worker is one process without a nanny (1 thread), named ``w0``, ``w1``, ...; ``pythonpath``
    per worker: its PYTHONPATH (this checkout: the workers run the code under test), or
    ("-S", path) for a Python without its site (no installed rx90). Every process is ended on exit,
    whatever happened.
    """

    def __init__(self, folder, pythonpath):
        self.folder, self.pythonpath = folder, pythonpath
        self.scheduler_file = folder / "scheduler.json"
        self.processes, self.workers = [], {}

    def _start(self, name, module, *args, path=None):
        import os
        import subprocess
        import sys

        flags, path = (path[:-1], path[-1]) if isinstance(path, tuple) else ((), path)
        env = dict(os.environ, PYTHONPATH=str(path or ROOT), OPENBLAS_NUM_THREADS="1")
        log = open(self.folder / f"{name}.log", "wb")
        process = subprocess.Popen([sys.executable, *flags, "-m", module, *args], cwd=self.folder, env=env, stdout=log,
                                   stderr=subprocess.STDOUT, start_new_session=True)
        self.processes.append(process)
        return process

    def __enter__(self):
        import json
        import time

        try:
            self._start("scheduler", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--no-dashboard", "--scheduler-file", str(self.scheduler_file))
            deadline = time.monotonic() + 60
            while not self.scheduler_file.exists():
                assert time.monotonic() < deadline and self.processes[0].poll() is None, (
                    (self.folder / "scheduler.log").read_text())
                time.sleep(0.1)
            time.sleep(0.2)  # the file is written whole before the scheduler listens; read it once complete
            self.address = json.loads(self.scheduler_file.read_text())["address"]
            for k, path in enumerate(self.pythonpath):
                self.workers[f"w{k}"] = self._start(f"w{k}", "distributed.cli.dask_worker", self.address, "--nthreads", "1",
                                                    "--no-nanny", "--no-dashboard", "--name", f"w{k}",
                                                    "--local-directory", str(self.folder / f"w{k}"), path=path)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        for process in reversed(self.processes):
            if process.poll() is None:
                process.terminate()
        for process in self.processes:
            try:
                process.wait(timeout=10)
            except Exception:  # noqa: BLE001 - still alive: end it
                process.kill()
                process.wait()


@pytest.mark.slow  # a scheduler and two worker processes import rx90 and its numba kernels: about 30 s
def test_real_scheduler_a_worker_killed_mid_sweep(small_sweep, tmp_path):
    """Two `dask worker` programs; one is killed (SIGKILL) while it computes, at the first finished row where a
    worker holds a task: its task runs again on the other worker, every row is there once and the table is
    the serial one. (From half the rows on, CI twice found no worker holding a task when a row came in:
    on a loaded machine the rows arrive in bursts, the last ones after every task has ended.)"""
    import signal

    from distributed import Client

    folder, seams, serial = small_sweep
    killed = {}
    with _ExternalCluster(tmp_path, [ROOT, ROOT]) as cluster, Client(cluster.address, timeout=30) as watcher:
        watcher.wait_for_workers(2, timeout=60)
        names = {address: w["name"] for address, w in watcher.scheduler_info(n_workers=-1)["workers"].items()}

        def kill_while_busy(done, total, what):
            if not killed:
                busy = {names[a]: keys for a, keys in watcher.processing().items() if keys}
                if not busy:  # between two tasks: the next row
                    return
                victim = sorted(busy)[0]
                cluster.workers[victim].send_signal(signal.SIGKILL)
                cluster.workers[victim].wait(timeout=10)
                killed.update(worker=victim, at_row=done, keys=list(busy[victim]))

        result = run_sweep(seam_files=seams, speeds="60,200", cell_file=folder / "cell.yaml", robot_path=RX90B,
                           out=tmp_path / "o", scheduler=cluster.address, progress=kill_while_busy)
        survivors = watcher.scheduler_info(n_workers=-1)["workers"]
    assert killed and 1 <= killed["at_row"] < 8 and killed["keys"], killed  # it died with a task in hand, mid-sweep
    assert [w["name"] for w in survivors.values()] == [n for n in ("w0", "w1") if n != killed["worker"]]
    assert result.summary["counts"]["failed"] == 0 and len(result.table) == 8, result.summary["failed_tasks"]
    assert not result.table.duplicated(["seam", "placement", "speed_mm_s"]).any()
    pd.testing.assert_frame_equal(result.table, serial.table, check_exact=True)


@pytest.mark.slow  # a scheduler and two workers that import (or fail to import) rx90: about 10 s
def test_real_scheduler_refuses_workers_of_another_rx90(small_sweep, tmp_path):
    import shutil

    import sysconfig

    folder, seams, _ = small_sweep
    bare = ("-S", sysconfig.get_paths()["purelib"])  # Dask installed, rx90 not (its editable install is a site hook)
    other = tmp_path / "other"
    shutil.copytree(ROOT / "rx90", other / "rx90", ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    with open(other / "rx90" / "errors.py", "a") as edited:
        edited.write("\n# another version of rx90\n")
    with _ExternalCluster(tmp_path, [bare, other]) as cluster:
        from distributed import Client

        with Client(cluster.address, timeout=30) as watcher:
            watcher.wait_for_workers(2, timeout=60)
        line = _one_line_error(["--seams", str(seams[0]), "--speeds", "60", "--placements", str(folder / "cell.yaml"),
                                "--scheduler", cluster.address, "--out", str(tmp_path / "o")])
    assert f"--scheduler: worker tcp://127.0.0.1:" in line
    assert "cannot import rx90 (ModuleNotFoundError: No module named 'rx90')" in line
    assert f"runs another rx90 (version " in line and f"in {other / 'rx90'}; this one" in line
    assert line.endswith("install this rx90 on every worker") and not (tmp_path / "o" / "sweep.parquet").exists()


@pytest.mark.slow  # the command with a local cluster of two worker processes: about 30 s
def test_ctrl_c_on_a_dask_sweep_exits_130_quietly_and_resume_finishes_it(small_sweep, tmp_path):
    """Ctrl-C as a terminal sends it (SIGINT to the whole process group) once 2 of the 8 rows are checkpointed:
    exit 130, one line and no worker traceback; ``--resume`` then computes only the rest, and the table is the
    uninterrupted one. At 60 and 200 mm/s a row takes about 0.1 s and all 8 arrive within 0.25 s once the
    workers are up; at 6 and 20 mm/s a row runs about 0.5 s, which leaves the signal time to arrive."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    from rx90.pipeline.sweep import CHECKPOINT_FOLDER

    folder, seams, _ = small_sweep
    out = tmp_path / "o"
    slow = "6,20"
    serial = run_sweep(seam_files=seams, speeds=slow, cell_file=folder / "cell.yaml", robot_path=RX90B,
                       out=tmp_path / "serial", serial=True)
    args = ["sweep", "--seams", ",".join(map(str, seams)), "--speeds", slow, "--placements", str(folder / "cell.yaml"),
            "--robot", str(RX90B), "--out", str(out)]
    # a terminal's foreground command has SIGINT at its default; one started from a background job inherits it
    # ignored (and Python then keeps it so): CI's runs failed with exit 0 so, reproduced with an ignoring parent
    command = subprocess.Popen([sys.executable, "-m", "rx90", *args, "--workers", "2"], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        while len(list((out / CHECKPOINT_FOLDER).glob("rx90-sweep-*.json"))) < 2:
            assert command.poll() is None and time.monotonic() < deadline, command.communicate()
            time.sleep(0.05)
        os.killpg(command.pid, signal.SIGINT)
        stdout, stderr = command.communicate(timeout=60)
    finally:
        if command.poll() is None:
            os.killpg(command.pid, signal.SIGKILL)
            command.wait()
    stderr = stderr.decode()
    assert command.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    kept = len(list((out / CHECKPOINT_FOLDER).glob("rx90-sweep-*.json")))
    assert 2 <= kept < 8, kept
    assert f"interrupted: {kept} rows checkpointed in {out / CHECKPOINT_FOLDER}; the same command with --resume" in stderr
    assert not (out / "sweep.parquet").exists()
    resumed = runner.invoke(app, [*args, "--serial", "--resume", "--json"])
    assert resumed.exit_code == 0, resumed.output
    assert json.loads(resumed.stdout)["reused_rows"] == kept
    table, _ = load_table(out / "sweep.parquet", "sweep/1")
    pd.testing.assert_frame_equal(table, serial.table, check_exact=True)


@pytest.mark.slow
def test_a_compensated_sweep_gives_the_speeds_with_compensation_beside_those_without(tmp_path):
    """sweep --compensated (issue 33): every row also carries its program compensated for the model; on a
    tight line limited by the dynamic path error the compensated programs stay feasible where the plain
    ones fail, and the plain columns are those of an uncompensated sweep."""
    from test_bands import short_line

    seam = short_line(tmp_path, name="tight_line", tolerance={"lateral": "0.05 mm", "vertical": "0.05 mm"})
    cell = _cell_file(tmp_path, "kind: cell\nname: one\nplacements:\n  - {name: nominal}\n")
    plain = run_sweep(seam_files=[seam], speeds="150,300,600", cell_file=cell, robot_path=RX90B, out=tmp_path / "plain",
                      serial=True)
    both = run_sweep(seam_files=[seam], speeds="150,300,600", cell_file=cell, robot_path=RX90B, out=tmp_path / "both",
                     serial=True, compensated=True)
    pd.testing.assert_frame_equal(both.table[plain.table.columns], plain.table)
    t = both.table
    assert list(t.feasible) == [True, True, False]  # the plain program leaves the ±0.05 mm band at 600 mm/s
    assert t.compensated_feasible.all() and (t.compensated_peak_y_mm < 0.05).all() and (t.compensated_peak_z_mm < 0.05).all()
    assert (t.compensated_peak_y_mm < t.peak_y_mm).all()
    (h,) = both.summary["highest_feasible"]
    (hc,) = both.summary["compensated"]["highest_feasible"]
    assert (h["highest_feasible_mm_s"], hc["highest_feasible_mm_s"]) == (300.0, 600.0)
    assert any(str(f).endswith("sweep_map_compensated.png") for f in both.summary["figures"])


def test_an_elastic_sweep_counts_the_static_sag_as_run_one_does(tmp_path, rx90b):
    """sweep --flexible (issue 33): every row is run_one of the moved seam with the config's elastic joints,
    so its verdict counts the static sag the rigid rows leave out; the summary names the joints; a bad
    flexibility file is refused naming it before any row runs."""
    seam_file = _seam_files(tmp_path)[0]
    cell = _cell_file(tmp_path, "kind: cell\nname: one\nplacements:\n  - {name: nominal}\n")
    elastic = run_sweep(seam_files=[seam_file], speeds="100", cell_file=cell, robot_path=RX90B, out=tmp_path / "elastic",
                        serial=True, flexible=True)
    rigid = run_sweep(seam_files=[seam_file], speeds="100", cell_file=cell, robot_path=RX90B, out=tmp_path / "rigid",
                      serial=True)
    from rx90.model.seam.run import run_one
    from rx90.pipeline.sweep import load_cell

    seam = pl.place_seam(load_seam_config(seam_file), load_cell(cell).placements[0])

    s = run_one(rx90b, seam, speed=0.1, flexibility=rx90b.flexibility()).summary
    row = elastic.table.iloc[0]
    assert row.peak_y_mm == pytest.approx(s["max_abs_error_y_mm"], rel=1e-12)
    assert row.peak_z_mm == pytest.approx(s["max_abs_error_z_mm"], rel=1e-12)
    assert s["static_max_abs_y_mm"] > 0 and row.peak_y_mm != rigid.table.iloc[0].peak_y_mm
    assert "elastic joints" in elastic.summary["model"] and "elastic" not in rigid.summary["model"]
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(Rx90Error) as info:
        run_sweep(seam_files=[seam_file], speeds="100", cell_file=cell, robot_path=RX90B, out=tmp_path / "bad",
                  serial=True, flexibility=bad)
    assert "bad.json" in str(info.value) and not (tmp_path / "bad").exists()
