"""benchmarks/study_fleet.py (issue 29): the fleet study's scoring, and its whole flow on one robot (--quick)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pandas as pd
import pytest

from rx90.config import load_robot_config

from conftest import ROOT

spec = importlib.util.spec_from_file_location("study_fleet", ROOT / "benchmarks" / "study_fleet.py")
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)


def test_seeds_are_a_command_line_choice():
    assert study.parse_seeds("11,12,20:23") == [11, 12, 20, 21, 22]
    for bad in ("", "3,3", "-1"):
        with pytest.raises(SystemExit):
            study.parse_seeds(bad)


def test_each_robot_gets_the_demo_config_with_its_seed(tmp_path):
    path = study.robot_config(tmp_path / "r", 4711)
    config = load_robot_config(path)
    assert config.virtual.robot_seed == 4711
    demo = load_robot_config(study.ROBOT)
    assert config.model_dump(exclude={"virtual"}) == demo.model_dump(exclude={"virtual"})


def test_the_seam_summary_scores_medians_worst_robots_and_targets():
    """Medians, the worst robot, the share within 25 µm and the verdict per seam, from a table whose
    answer is known: on 'line' 4 of 5 robots within 25 µm and a median ratio 3 (met), on 'corner_fixed'
    the median ratio 1.5 (not met)."""
    rows = []
    for k, (ident, ratio) in enumerate(zip([10, 20, 24, 30, 12], [3, 3, 2, 4, 5])):
        rows.append({"robot_seed": k, "seam": "line", "identified_peak_um": ident, "priors_peak_um": ident * ratio})
        rows.append({"robot_seed": k, "seam": "corner_fixed", "identified_peak_um": 5.0, "priors_peak_um": 5.0 * (1 + k % 2)})
    frame = pd.DataFrame(rows)
    frame["ratio"] = frame["priors_peak_um"] / frame["identified_peak_um"]
    # the tracker view: the same numbers doubled (the medians and the verdicts follow), one robot without it
    for label in ("identified", "priors"):
        frame[f"{label}_true_peak_um"] = 2.0 * frame[f"{label}_peak_um"]
    frame.loc[frame["robot_seed"] == 4, "identified_true_peak_um"] = np.nan
    frame["true_ratio"] = frame["priors_true_peak_um"] / frame["identified_true_peak_um"]
    line, corner = study.seam_summary(frame)
    assert line["at_current_limit"] is None  # not recorded
    frame["at_current_limit"] = [k == 1 and seam == "line" for k, seam in zip(frame["robot_seed"], frame["seam"])]
    line, corner = study.seam_summary(frame)
    assert line["at_current_limit"] == 1 and corner["at_current_limit"] == 0
    assert line["predicted_at_current_limit"] is None  # the verdict's saturation not recorded
    frame["predicted_at_current_limit"] = [k in (1, 2) and seam == "line" for k, seam in zip(frame["robot_seed"], frame["seam"])]
    line, corner = study.seam_summary(frame)
    assert line["predicted_at_current_limit"] == 2 and corner["predicted_at_current_limit"] == 0
    assert "| 1 / 2 of 5 |" in study.markdown([line, corner], {}, [], {"robots": 5, "seeds_text": "0:5", "wall_s": 60,
                                                                     "workers": 1, "records": "full"})
    assert line["seam"] == "line" and corner["seam"] == "corner_fixed"
    assert line["identified_median_um"] == 20 and line["identified_worst_um"] == 30 and line["identified_worst_robot"] == 3
    assert line["share_within_target"] == pytest.approx(0.8) and line["median_ratio"] == 3 and line["targets_met"]
    assert corner["median_ratio"] == 1.0 and not corner["targets_met"]
    line, corner = study.seam_summary(frame, "tracker")
    assert line["view"] == "tracker" and line["robots"] == 4  # robot 4 has no tracker view
    assert line["identified_median_um"] == 44 and line["identified_worst_um"] == 60
    assert line["share_within_target"] == pytest.approx(0.25) and not line["targets_met"]  # 20 of 20, 40, 48, 60


def test_the_saturation_scan_gives_the_speed_below_which_no_drive_saturates():
    """The highest speed before the first saturated one counting up from the slowest (a faster speed that
    happens to pass above a saturated one does not count), and the block's line over the robots."""
    assert study.followable_speed({100.0: [4, 6], 32.0: [4], 20.0: [], 16.0: [4], 12.0: [], 8.0: []}) == 12.0
    assert study.followable_speed({100.0: [4], 8.0: [4]}) is None
    assert study.followable_speed({100.0: [], 50.0: []}) == 100.0
    scans = [{"joints_by_speed_mm_s": {"100": [4, 6], "20": [], "8": []}, "followable_mm_s": 20.0},
             {"joints_by_speed_mm_s": {"100": [4], "20": [4], "8": []}, "followable_mm_s": 8.0},
             {"joints_by_speed_mm_s": {"100": [4], "20": [4], "8": [4]}, "followable_mm_s": None}]
    records = [{"rows": [{"seam": "corner_follow", "saturation_scan": scan}, {"seam": "line"}]} for scan in scans]
    text = " ".join(study.saturation_lines(records))
    assert "names a drive at its current limit on 3 robots" in text
    assert "100 mm/s 3, 20 mm/s 2, 8 mm/s 1" in text
    assert "8-20 mm/s (median 14)" in text and "on 1 robot even the slowest" in text
    assert study.saturation_lines([{"rows": [{"seam": "line"}]}]) == []


@pytest.mark.slow
def test_the_whole_flow_on_one_robot_quick(tmp_path):
    """--quick on one robot: every stage of the demo's flow runs, the table, figure, study.json and the
    page's block are written, and the scores are the simulate stage's comparisons."""
    page = tmp_path / "page.md"
    page.write_text(f"# x\n\n{study.README_BEGIN}\nold\n{study.README_END}\n")
    result = study.main(["--seeds", "101", "--workers", "1", "--quick", "--out", str(tmp_path / "out"),
                         "--readme", str(page)])
    record = result["records"][0]
    assert "error" not in record, record.get("error")
    frame = pd.read_parquet(tmp_path / "out" / "fleet.parquet")
    assert list(frame["seam"]) == ["line"] and list(frame["robot_seed"]) == [101]
    # the line saturates no drive: neither in the measured log nor in the identified model's verdict
    assert frame["at_current_limit"].iloc[0] == False and frame["predicted_at_current_limit"].iloc[0] == False  # noqa: E712
    assert np.all(frame[["identified_peak_um", "priors_peak_um", "identified_true_peak_um", "priors_true_peak_um",
                         "measured_true_peak_um"]].to_numpy() > 0)
    for label in ("identified", "priors"):
        summary = json.loads((tmp_path / "out" / "robot101" / "simulate" / label / "line.summary.json").read_text())
        peak = 1e3 * max(summary["runs"][0]["comparison"]["max_abs_difference_mm"])
        assert frame[f"{label}_peak_um"].iloc[0] == pytest.approx(peak)
        # the tracker view's prediction has the geometry that model calibrated on the tracker poses
        summary = json.loads((tmp_path / "out" / "robot101" / "simulate" / f"{label}_calibrated" / "line.summary.json").read_text())
        assert summary["runs"][0]["comparison"]["true_max_abs_difference_mm"]
        assert (tmp_path / "out" / "robot101" / ("kinematics" if label == "identified" else "kinematics_priors")
                / "kinematics.json").is_file()
    # the peak split at the end of the cruise: the larger part is the whole run's peak, in both views
    for label in ("identified", "priors"):
        for prefix in ("", "true_"):
            parts = frame[[f"{label}_{prefix}moving_peak_um", f"{label}_{prefix}stop_peak_um"]].to_numpy()
            assert parts.max() == pytest.approx(frame[f"{label}_{prefix}peak_um"].iloc[0], rel=1e-9)
    assert {p["view"] for p in result["phases"]} == {"resolver", "tracker"}
    assert (tmp_path / "out" / "fleet.png").stat().st_size > 10_000
    assert "old" not in page.read_text() and "| line | 1 |" in page.read_text()
    truth = record["truth"]
    assert {"Jm1", "Jm6", "sigma0", "k_c"} <= set(truth)
    assert record["validation_relative_rms"] is not None and len(record["validation_relative_rms"]) == 6
    # the transmissions' stiffness scored against the robot's truth (--quick fits the tap once: both equal)
    stiffness = record["stiffness"]
    assert stiffness["first"] == stiffness["final"] and len(stiffness["final"]) == 6
    assert all(0.5 < k < 2.0 for k in stiffness["final"][:3])  # joints 1-3, the plant's soft ones
    assert {"k1 (final)", "k3 (first pass, config cabinet)"} <= set(result["truth"])


def test_a_rescore_takes_the_earlier_robots_measurements_and_models(tmp_path):
    """--rescore: the earlier study's robot config, measurements, friction fit and identification are
    copied, the flow's paths point into the copies, the measured and identified parts of its record come
    along; a robot that stopped there is refused."""
    source = tmp_path / "earlier"
    origin = source / "robot7"
    for name in study.REUSED_FOLDERS:
        (origin / name).mkdir(parents=True)
        (origin / name / "marker.txt").write_text(name)
    (origin / "rx90b.yaml").write_text("robot")
    rows = [{"robot_seed": 7, "seam": "line", "measured_peak_um": 12.5, "emergency_stop": False}]
    robots = [{"robot_seed": 7, "rows": rows, "truth": {"Jm1": {"identified": 1.0, "truth": 1.1}},
               "validation_relative_rms": [0.05] * 6, "choices": {"stribeck": "x"}},
              {"robot_seed": 8, "rows": [], "error": "Rx90Error: stopped"}]
    (source / "study.json").write_text(json.dumps({"meta": {"records": "lean"}, "robots": robots}))
    folder = tmp_path / "new" / "robot7"
    reused = study._reused(source, folder, 7)
    assert reused["robot"].read_text() == "robot" and reused["robot"].parent == folder
    for name in study.REUSED_FOLDERS:
        assert (folder / name / "marker.txt").read_text() == name
    assert reused["params"] == folder / "identify" / "params.parquet"
    assert reused["tap"] == folder / "measure" / "tap" / "tap.parquet" and reused["poses"].parent.name == "poses"
    assert reused["logs"][0] == folder / "measure" / "validation" / "excitation.parquet" and len(reused["logs"]) == 3
    path, measured = reused["seams"]["line"]
    assert path == folder / "measure" / "seams" / "seam_line.parquet" and measured["measured_peak_um"] == 12.5
    assert reused["record"]["validation_relative_rms"] == [0.05] * 6 and reused["record"]["rescored_from"] == str(source)
    with pytest.raises(FileNotFoundError, match="robot 8 did not finish"):
        study._reused(source, tmp_path / "new" / "robot8", 8)
    # --reidentify: the measurements and the friction fit only, today's demo config with the seed, and
    # nothing of the earlier identification's record
    again = study._reused(source, tmp_path / "again" / "robot7", 7, reidentify=True)
    folder = tmp_path / "again" / "robot7"
    assert (folder / "measure" / "marker.txt").is_file() and (folder / "friction" / "marker.txt").is_file()
    assert not (folder / "identify").exists()
    config = load_robot_config(again["robot"])
    assert config.virtual.robot_seed == 7 and config.prior_uncertainty == load_robot_config(study.ROBOT).prior_uncertainty
    assert "truth" not in again["record"] and "validation_relative_rms" not in again["record"]
    assert again["record"]["choices"] == {"stribeck": "x"} and again["record"]["reidentified"] is True
    with pytest.raises(SystemExit, match="--reidentify: give --rescore"):
        study.main(["--seeds", "7", "--reidentify", "--out", str(tmp_path / "x")])
