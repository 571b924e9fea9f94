"""The blind diagnosis study (benchmarks/study_diagnosis.py, issue 29 item 6): its plan, its scoring,
and a two-run study end to end with 1 and 2 workers (the same table)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import study_diagnosis as study  # noqa: E402

from rx90.model.effects.terms import RIPPLE_ORDERS  # noqa: E402
from rx90.virtual.effects import CATALOGUE  # noqa: E402
from rx90.virtual.hidden import COGGING_ORDER, MESH_ORDERS, OUTSIDE_CATALOGUE  # noqa: E402


def test_plan_covers_every_hidden_effect_equally_and_draws_a_robot_per_run():
    assert set(study.EXPECTED_KIND) == set(CATALOGUE)  # the study scores the virtual robot's whole list
    assert {e for e, k in study.EXPECTED_KIND.items() if k is None} == set(OUTSIDE_CATALOGUE)
    effects = study.plan(5, 3 * len(CATALOGUE), 3)
    counts = {e: effects.count(e) for e in CATALOGUE}
    assert set(counts.values()) == {2} and effects.count(study.NONE) == len(CATALOGUE)
    assert effects[2::3] == [study.NONE] * len(CATALOGUE)
    assert study.plan(5, 10, 3) == effects[:10]  # a shorter study is the first runs of the longer one
    assert study.plan(5, 11, 0) != study.plan(6, 11, 0)  # the order follows the study seed
    seeds = [study.robot_seed(5, run) for run in range(len(effects))]
    assert len(set(seeds)) == len(seeds) and study.robot_seed(6, 0) != seeds[0]
    assert study.experiment_seed(5, 0, 0) != study.experiment_seed(5, 0, 1)


def test_cogging_and_gear_friction_lie_off_the_candidates_grids():
    assert COGGING_ORDER > max(RIPPLE_ORDERS)  # no ripple order reaches it, nor a multiple of one in the grid
    # gear friction's periods per motor revolution k/n stay below the ripple grid's first order
    from rx90.config import load_robot_config

    ratios = np.asarray(load_robot_config(study.ROBOT).drive.gear_ratio, float)
    assert MESH_ORDERS[1] / ratios[:3].min() < min(RIPPLE_ORDERS)


def _summary(named=(), unexplained=(), before=1.0, after=0.5):
    return {"effects": [{"name": n, "joints": [1]} for n in named], "unexplained": [{"joint": j} for j in unexplained],
            "residual_rms_before": [before] * 6, "residual_rms_after": [after] * 6}


def test_score_per_kind_of_run():
    right = study.score(0, "coulomb", 0.01, _summary(["coulomb"]))
    assert right["correct"] and not right["false_alarm"] and right["residual_shrink"] == pytest.approx(0.5)
    both = study.score(0, "coulomb", 0.01, _summary(["coulomb", "presliding"]))
    assert both["correct"] and both["false_alarm"] and both["wrong"] == ["presliding"]
    outside = study.score(0, "gear_friction", 0.3, _summary([], [2]))
    assert outside["correct"] and not outside["false_alarm"]
    assert not study.score(0, "gear_friction", 0.3, _summary([], [5]))["correct"]  # not on its joints
    named = study.score(0, "cogging", 0.3, _summary(["ripple"], [1]))
    assert not named["correct"] and named["false_alarm"]
    clean = study.score(0, study.NONE, 0.0, _summary())
    assert clean["correct"] and not clean["false_alarm"]
    flagged = study.score(0, study.NONE, 0.0, _summary([], [4]))
    assert not flagged["correct"] and flagged["false_alarm"] and flagged["wrong"] == ["unexplained 4"]


@pytest.mark.slow  # end to end: four virtual-robot measurements, identify and two diagnoses per run
def test_two_runs_give_the_same_table_with_one_and_two_workers(tmp_path):
    # one period (half the CPU) and no impact test (its tap fits would triple it; the tap's diagnosis
    # has its own tests, test_diagnose_flexibility.py)
    # and no loaded pair (four more excitations; its pieces: test_loaded_wrist.py and the test below)
    args = ["--seed", "3", "--runs", "2", "--clean-every", "2", "--repeats", "1", "--tap", "none", "--test-mass", "0"]
    one = study.main([*args, "--out", str(tmp_path / "one"), "--workers", "1"])
    two = study.main([*args, "--out", str(tmp_path / "two"), "--workers", "2"])
    assert one["table"] == two["table"] and one["meta"]["repeats"] == 1
    assert [r["effect"] for r in one["table"]] == study.plan(3, 2, 2)
    assert (tmp_path / "two" / "study.md").read_text().startswith("Blind diagnosis, a new virtual robot")


def test_a_run_the_flow_cannot_finish_is_reported_not_a_crash(tmp_path, monkeypatch):
    """A run whose flow stops on an rx90 error (a drawn robot's emergency stop) is listed with its error,
    left out of the scores, and not stored as done; the other runs are scored as usual."""
    from rx90.errors import Rx90Error

    def blind_run(args):
        study_seed, run, effect = args[:3]
        if run == 1:
            raise Rx90Error("emergency stop during excitation repeat 0: following error of joint 3 over its limit",
                            field="following_error_limit")
        return study.score(run, effect, 0.0, _summary()) | {"robot_seed": study.robot_seed(study_seed, run),
                                                             "no_baseline": {"named": [], "unexplained_joints": [],
                                                                             "correct": True, "false_alarm": False},
                                                             "measure_s": 1.0, "diagnose_s": 1.0}

    monkeypatch.setattr(study, "_blind_run", blind_run)
    result = study.main(["--seed", "3", "--runs", "2", "--clean-every", "1", "--tap", "none", "--workers", "1",
                         "--out", str(tmp_path)])
    failed = result["meta"]["failed"]
    assert [r["run"] for r in failed] == [1] and "joint 3" in failed[0]["error"]
    assert result["meta"]["runs"] == 1 and result["meta"]["totals"]["clean_runs"] == 1
    text = (tmp_path / "study.md").read_text()
    assert "Runs the flow could not finish" in text and f"robot {study.robot_seed(3, 1)}" in text
    assert not list(tmp_path.glob("run001_*/run.json"))


def test_a_robot_that_cannot_carry_the_test_mass_gets_half_then_none(tmp_path, monkeypatch):
    """The loaded pair: the study's mass where the robot follows it, half and a quarter where its loaded
    excitation stops on the following error even slowed, none below; other errors are not hidden."""
    from rx90.errors import Rx90Error

    tried = []

    def pair(folder, effect, study_seed, run, robot, repeats, mass, name, first):
        tried.append(mass)
        assert name == "_loaded" and first == 2  # its own noise draws, not the unloaded pair's
        if mass > limit:
            raise Rx90Error("emergency stop", field="following_error_limit")
        return "baseline", "run"

    monkeypatch.setattr(study, "_measure_pair", pair)
    for limit, expected, masses in ((2.0, 1.8, [1.8]), (1.0, 0.9, [1.8, 0.9]), (0.1, None, [1.8, 0.9, 0.45])):
        tried.clear()
        out = study._loaded_pair(tmp_path, "none", 1, 0, 7, 1, 1.8)
        assert (out if out is None else out[2]) == expected and tried == masses

    def broken(*args):
        raise Rx90Error("no such file", field="--robot")

    monkeypatch.setattr(study, "_measure_pair", broken)
    with pytest.raises(Rx90Error):
        study._loaded_pair(tmp_path, "none", 1, 0, 7, 1, 1.8)
