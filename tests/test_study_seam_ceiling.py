"""benchmarks/study_seam_ceiling.py without running the study: verdict, tables, README quotation, the
frictionless plant and model, the inputs it refuses. The study itself (4 seams, ~2 min) is `make seam-ceiling`."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rx90.errors import Rx90Error

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
_spec = importlib.util.spec_from_file_location("study_seam_ceiling", ROOT / "benchmarks" / "study_seam_ceiling.py")
study = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = study  # its dataclass looks its module up
_spec.loader.exec_module(study)


def _scores(peak_y, peak_z):
    return {"peak_um": [peak_y, peak_z], "rms_um": [peak_y / 5, peak_z / 5], "measured_peak_um": [40.0, 30.0]}


def _runs():
    demo = {"priors": _scores(19.0, 9.7), "identified": _scores(10.6, 8.4), "true_params": _scores(10.3, 14.2),
            "true_params_k": _scores(9.7, 14.4)}
    free = {"frictionless_priors": _scores(2.7, 10.0), "frictionless_identified": _scores(2.3, 3.1)}
    fixed = {"priors": _scores(46.1, 8.7), "identified": _scores(17.6, 7.4), "true_params": _scores(1, 1),
             "true_params_k": _scores(1, 1)}
    return [{"seam": "line", "job": "frictionless", "scores": free},
            {"seam": "corner_fixed", "job": "frictionless", "scores": {"frictionless_priors": _scores(11, 2),
                                                                       "frictionless_identified": _scores(30, 1)}},
            {"seam": "line", "job": "demo", "scores": demo}, {"seam": "corner_fixed", "job": "demo", "scores": fixed}]


def test_verdict_is_issue_17s_test_on_the_peak_over_y_and_z():
    v = study.verdict(_scores(19.0, 9.7), _scores(10.6, 8.4))
    assert v["ratio"] == pytest.approx(19.0 / 10.6) and v["within_target"] and not v["met"]
    v = study.verdict(_scores(46.1, 8.7), _scores(17.6, 7.4))
    assert v["ratio"] == pytest.approx(46.1 / 17.6) and v["met"]
    v = study.verdict(_scores(100.0, 80.0), _scores(20.0, 30.0))  # 3.3x better but z over 25 µm
    assert v["identified_peak_um"] == 30.0 and not v["within_target"] and not v["met"]


def test_table_and_markdown_join_a_seams_jobs_and_quote_in_the_readme(tmp_path):
    rows = study.table(_runs())
    assert [r["seam"] for r in rows] == ["line", "corner_fixed"]
    assert set(rows[0]["scores"]) == {k for k, _ in study.MODELS + study.FRICTIONLESS}
    assert rows[0]["verdict_frictionless"]["met"] and not rows[1]["verdict_frictionless"]["within_target"]
    text = study.markdown(rows, {"wall_s": 150.0, "workers": 2, "effects": "elasticity", "seed": "4"})
    line = next(s for s in text.splitlines() if s.startswith("| line |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells == ["line", "19.0 / 9.7", "10.6 / 8.4", "10.3 / 14.2", "9.7 / 14.4", "2.7 / 10.0", "2.3 / 3.1",
                     "1.79", "yes", "3.23", "yes"]
    rms = [s for s in text.splitlines() if s.startswith("| line |")][1]
    assert rms.count("|") == 8 and rms.startswith("| line | 3.8 / 1.9 | 2.1 / 1.7 |")  # six models, no verdict columns
    header, rule = (s for s in text.splitlines() if s.startswith("| seam, peak") or s.startswith("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"))
    assert header.count("|") == rule.count("|") == len(cells) + 1
    assert "Target met on the demo seams: corner_fixed; without friction: line (of 2)." in text
    readme = tmp_path / "README.md"
    (tmp_path / "out").mkdir()
    readme.write_text(f"# x\n\n{study.README_BEGIN}\nold\n{study.README_END}\n\nafter\n")
    from rx90.pipeline.report import write_study

    write_study(tmp_path / "out", {"table": rows}, text, readme=readme, begin=study.README_BEGIN, end=study.README_END)
    assert json.loads((tmp_path / "out" / "study.json").read_text()) == {"table": rows}
    assert (tmp_path / "out" / "study.md").read_text() == text
    quoted = readme.read_text()
    assert "old" not in quoted and line in quoted and quoted.endswith(f"{study.README_END}\n\nafter\n")


def test_frictionless_model_scales_only_the_friction_parameters():
    from rx90.pipeline.models import robot_from_params

    robot = robot_from_params(ROBOT, None)
    free = study.without_friction(robot)
    friction = np.asarray(robot.parameter_groups) == "friction"
    assert friction.sum() == len(robot.friction.linear_names) > 0
    np.testing.assert_allclose(free.parameters[friction], robot.parameters[friction] * study.FRICTION_SCALE)
    np.testing.assert_allclose(free.parameters[~friction], robot.parameters[~friction], rtol=1e-9, atol=1e-12)


def test_frictionless_plant_scales_every_site_and_restores_the_robot():
    import rx90.virtual.effects as effects
    from rx90.config import load_robot_config

    config = load_robot_config(ROBOT)
    original = effects.draw_robot
    before = original(config, 9017)
    with study.frictionless_plant():
        assert effects.draw_robot is not original
        after = effects.draw_robot(config, 9017)
    assert effects.draw_robot is original
    v = np.geomspace(1e-3, 3.0, 20)
    for a, b in zip(before.sites, after.sites):
        assert np.all(np.abs(b.steady_torque(v)) <= study.FRICTION_SCALE * np.abs(a.steady_torque(v)) * (1 + 1e-9))
        for f in dataclasses.fields(a):  # nothing else changed
            if f.name not in ("limit", "viscous"):
                np.testing.assert_array_equal(getattr(b, f.name), getattr(a, f.name))


def test_true_friction_is_the_least_squares_fit_of_the_plants_curves_in_the_models_shapes(tmp_path):
    """A drawn robot's GMS sites through their truth record: each model's magnitudes are the relative
    least-squares fit of the site's steady curve with the model's own shapes (the weighted residual
    is orthogonal to its columns), the rigid parameters stay the truth's, and a missing site is refused."""
    from rx90.config import load_robot_config
    from rx90.pipeline.models import robot_from_params
    from rx90.virtual.robot import draw_robot

    robot = robot_from_params(ROBOT, None)
    this = draw_robot(load_robot_config(ROBOT), 3)
    sites = {w.key: s.as_dict() for s, w in zip(this.sites, this.site_maps)}
    truth = {"this_robot": {"friction_sites": sites}, "parameters": dict(zip(robot.parameter_names, robot.parameters * 1.1))}
    true = study.true_model(robot, truth, tmp_path / "t.truth.json")
    n = len(robot.friction.linear_names)
    np.testing.assert_allclose(true.parameters[:-n], robot.parameters[:-n] * 1.1, rtol=1e-12)
    v = np.geomspace(2e-3, 4.0, 60)
    for (key, model), site in zip(true.friction.models.items(), this.sites):
        target = site.steady_torque(v)
        columns = model.linear_columns(v) / np.abs(target)[:, None]
        residual = (model.torque(v) - target) / np.abs(target)
        assert np.max(np.abs(columns.T @ residual)) < 1e-9 * np.max(np.abs(columns)), key
        assert np.sqrt(np.mean(residual**2)) < 0.3, key  # the config's shapes on a drawn GMS curve
    with pytest.raises(Rx90Error, match="friction site"):
        study.true_friction_magnitudes(robot, {"this_robot": {"friction_sites": {}}}, tmp_path / "t.truth.json")


def test_true_flexibility_keeps_all_six_transmissions_and_refuses_a_truth_without_elasticity(tmp_path):
    """The model makes the coupled wrist elastic as a pair, so the truth's six transmissions go in."""
    k6, d6 = [1e5, 2e5, 3e4, 8e3, 5e4, 4e3], [40, 60, 40, 2, 15, 0.5]
    truth = {"effect_details": {"elasticity": {"stiffness_Nm_per_rad": k6, "damping_Nms_per_rad": d6}}}
    k, d = study.true_flexibility(truth, tmp_path / "t.truth.json")
    np.testing.assert_array_equal(k, k6)
    np.testing.assert_array_equal(d, d6)
    with pytest.raises(Rx90Error, match="effects elasticity"):
        study.true_flexibility({"effect_details": {}}, tmp_path / "t.truth.json")


def test_seam_inputs_read_the_experiment_and_refuse_a_changed_seam_config(tmp_path, monkeypatch):
    from rx90.artefacts import Provenance, save_table

    monkeypatch.chdir(tmp_path)
    seam = Path("seams/line.yaml")
    seam.parent.mkdir()
    seam.write_text("name: line\n")
    folder = tmp_path / "art" / "measure" / "seams"
    with pytest.raises(Rx90Error, match="missing"):
        study.seam_inputs(tmp_path / "art", "line", ROBOT)
    prov = Provenance.new("measurement/1", "rx90 measure seam", {"experiment": "seam", "seed": 4, "speed": 0.2,
                                                                 "radius": None}, inputs=[seam], configs=[ROBOT])
    save_table(folder / "seam_line.parquet", pd.DataFrame({"t": [0.0, 1.0]}), prov)
    (folder / "seam_line.truth.json").write_text(json.dumps({"requested_effects": {"elasticity": None}}))
    got = study.seam_inputs(tmp_path / "art", "line", ROBOT)
    assert (got.effects, got.seed, got.speed, got.radius, got.seam_config) == ({"elasticity": None}, 4, 0.2, None, seam)
    seam.write_text("name: line\nspeed: 0.3\n")
    with pytest.raises(Rx90Error, match="changed since the measurement"):
        study.seam_inputs(tmp_path / "art", "line", ROBOT)
    other = tmp_path / "other.yaml"
    other.write_text(ROBOT.read_text() + "\n# edited\n")
    seam.write_text("name: line\n")
    with pytest.raises(Rx90Error, match="another robot config"):
        study.seam_inputs(tmp_path / "art", "line", other)


def test_effects_spec_is_the_measure_commands_spelling():
    assert study.effects_spec({"elasticity": None}) == "elasticity"
    assert study.effects_spec({"coulomb": 0.02, "elasticity": 10.0}) == "coulomb=0.02,elasticity=10"
    assert study.effects_spec({}) == "none"
