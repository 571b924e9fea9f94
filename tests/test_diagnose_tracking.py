"""rx90 diagnose on tracking-error residuals of seam measurements (closed loop on the measured references).

A short line seam welded on the virtual robot without and with a hidden extra Coulomb friction
(5 % of T_max per joint, inside the LuGre friction of the truth plant: rx90.virtual.effects); the
model is the config's priors. The tracking section must locate the larger residual and not name
an effect where none was switched on.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rx90.artefacts import load_json

from conftest import ROOT, RX90B


@pytest.fixture(scope="module")
def seams(tmp_path_factory):
    from rx90.pipeline.measure import run_measure_seam

    tmp = tmp_path_factory.mktemp("tracking")
    data = yaml.safe_load((ROOT / "configs" / "seams" / "line.yaml").read_text())
    data["points"][1] = ["0 mm", "300 mm", "0 mm"]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    seam = tmp / "line.yaml"
    seam.write_text(yaml.safe_dump(data))
    return {name: run_measure_seam(robot=RX90B, seam=seam, out=tmp / name, effects=effects, seed=5).measurement_path
            for name, effects in (("none", None), ("coulomb", "coulomb=0.05"))} | {"tmp": tmp}


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tracking_residual_is_measured_minus_simulated(seams, rx90b):
    from rx90.pipeline.diagnose import tracking_residual

    tr = tracking_residual(rx90b, seams["none"])
    assert tr.residual.shape == (tr.t.size, 6) and tr.path_error_difference.shape == (tr.t.size, 3)
    # the priors model is not the plant (issue 17: the plant is drawn around the data sheet, its friction
    # GMS), yet its closed loop follows the same references within tens of micro-radians on the main
    # axes; the wrist's friction differs most from the priors (measured 0.22 mrad on joint 6)
    assert np.abs(tr.residual[:, :3]).max() < 1e-4
    assert np.abs(tr.residual).max() < 5e-4
    assert np.abs(tr.path_error_difference).max() < 0.05e-3  # measured 0.023 mm, mostly the wrist's


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tracking_section_locates_the_hidden_friction(seams, rx90b):
    from rx90.pipeline.diagnose import diagnose_tracking, run_diagnose

    none_tracking, _ = diagnose_tracking(rx90b, seams["none"])
    assert none_tracking["named"] == []  # nothing switched on: nothing named from the tracking error
    result = run_diagnose(robot_path=RX90B, params=None, data=[seams["coulomb"]], out=seams["tmp"] / "diag", max_effects=1)
    summary = load_json(result.diagnosis_path, "diagnosis/1")
    section = summary["tracking"]["seams"][0]
    assert section["file"] == str(seams["coulomb"]) and section["unit"] == "rad"
    # the extra friction of joints 1-3 shows as a larger tracking residual there ...
    ratio = np.array(section["rms_rad"][:3]) / np.array(none_tracking["rms_rad"][:3])
    assert np.all(ratio > 2.0), ratio
    # ... located in windows while the joints move (not at rest), and in the path error (mm, seam frame)
    windows = section["worst_windows"]
    assert windows and {"joint", "t_start", "t_end", "rms", "regime", "file"} <= set(windows[0])
    assert all(w["regime"] != "standstill" for w in windows[:5]), windows[:5]
    # (the no-effect run's own difference is the priors' error against the plant, 0.016 mm; the friction adds 0.03 mm)
    assert max(section["path_error_difference"]["max_abs_mm"][1:]) > 2 * max(none_tracking["path_error_difference"]["max_abs_mm"][1:])
    assert section["path_error_difference"]["worst_windows"][0]["axis"] in ("y", "z")
    assert section["sensitivity_runs"] > 20 and "named" in section and section["conclusion"]
    assert (seams["tmp"] / "diag" / "tracking.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def reversing_seams(tmp_path_factory):
    """The line seam across its point nearest to axis 1 (joints 2, 3, 5 reverse mid-way), with and
    without the hidden Coulomb friction at its default magnitude (1 % of T_max per joint)."""
    from rx90.pipeline.measure import run_measure_seam

    tmp = tmp_path_factory.mktemp("tracking_reversal")
    data = yaml.safe_load((ROOT / "configs" / "seams" / "line.yaml").read_text())
    data["points"] = [["0 mm", "250 mm", "0 mm"], ["0 mm", "575 mm", "0 mm"]]
    data["profile"] = {"acceleration_time": "0.25 s", "rest_before": "0.2 s", "rest_after": "0.3 s"}
    seam = tmp / "line.yaml"
    seam.write_text(yaml.safe_dump(data))
    return {name: run_measure_seam(robot=RX90B, seam=seam, out=tmp / name, effects=effects, seed=5)
            for name, effects in (("none", None), ("coulomb", "coulomb"))}


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tracking_names_nothing_without_a_hidden_effect(reversing_seams, rx90b):
    from rx90.pipeline.diagnose import diagnose_tracking

    none, _ = diagnose_tracking(rx90b, reversing_seams["none"].measurement_path)
    assert none["named"] == [], none["conclusion"]


@pytest.mark.xfail(strict=True, reason="issue 17: against the independent plant the priors' wrist friction error "
                   "(0.036 mrad rms on joint 6) hides a 1 % Coulomb level in the tracking residual")
@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tracking_names_the_hidden_coulomb_friction(reversing_seams, rx90b):
    """Native sensitivities (the level raised in the model's friction block) name Coulomb first, on the
    joints where it shows, at the true magnitude within a factor of 2; nothing without a hidden effect."""
    from rx90.pipeline.diagnose import diagnose_tracking

    measured = reversing_seams["coulomb"]
    truth = load_json(measured.measurement_path.with_name(measured.measurement_path.stem + ".truth.json"))
    true_level = truth["effects"]["coulomb"] * np.asarray(rx90b.max_joint_torque)  # N·m per joint
    section, _ = diagnose_tracking(rx90b, measured.measurement_path)
    assert section["native_runs"] >= 20
    named = section["named"]
    assert named and named[0]["name"] == "coulomb", section["conclusion"]
    terms = named[0]["terms"]
    assert {2, 3} <= {t["spec"]["joint"] for t in terms}
    for t in terms:
        ratio = t["magnitude"] / true_level[t["spec"]["joint"] - 1]
        assert 0.5 < ratio < 2.0, (t["term"], t["magnitude"], ratio)
    # where it dominates, the residual shrinks (joint 3: about 4.8 -> 1.7 µrad)
    before, after = np.array(section["rms_rad"]), np.array(section["rms_after_rad"])
    assert set(named[0]["joints"]) >= {3} and all(after[j - 1] < before[j - 1] for j in named[0]["joints"])
    assert after[2] < 0.5 * before[2]
    none, _ = diagnose_tracking(rx90b, reversing_seams["none"].measurement_path)
    assert none["named"] == [], none["conclusion"]
