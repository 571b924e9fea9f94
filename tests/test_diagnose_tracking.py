"""rx90 diagnose on tracking-error residuals of seam measurements (closed loop on the measured references).

A short line seam welded on the virtual robot without and with a hidden extra Coulomb friction
(5 % of T_max per joint, inside the LuGre friction of the truth plant: rx90.virtual.effects); the
model is the config's priors. The tracking section must locate the larger residual and not name
an effect where none was switched on.

On the realistic robot 9017 (issue 29: friction x0.6-1.8, a cabinet tuned independently of the
config) the priors' own closed-loop error is as large as the hidden friction's footprint on joints
1-2, and alone it is named: on the reversing seam without an effect, coulomb on joint 2, -3.5 ± 0.35
N·m, where this robot's equivalent level is 0.95 N·m *above* the prior (T_aBL_2 8.39 against 7.44;
its viscous c_v_2 is 24 % below, its cabinet another): a false alarm, also after fit-tracking the
priors' cabinet on a calibration seam. So each seam is diagnosed against the robot's own run of the
same seam without the effect (``--baseline``, as issue 29 scores diagnoses): the model's closed loop
is then the same simulation for both and its error cancels.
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
    return {name: run_measure_seam(robot=RX90B, seam=seam, out=tmp / name, effects=effects, seed=seed).measurement_path
            for name, effects, seed in (("none", None, 5), ("coulomb", "coulomb=0.05", 5), ("none_b", None, 6))} | {"tmp": tmp}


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

    none_tracking, _ = diagnose_tracking(rx90b, seams["none"], baseline=seams["none_b"])
    assert none_tracking["named"] == []  # nothing switched on: nothing named from the tracking error
    result = run_diagnose(robot_path=RX90B, params=None, data=[seams["coulomb"]], baseline=[seams["none_b"]],
                          out=seams["tmp"] / "diag", max_effects=1)
    summary = load_json(result.diagnosis_path, "diagnosis/1")
    section = summary["tracking"]["seams"][0]
    assert section["file"] == str(seams["coulomb"]) and section["unit"] == "rad"
    assert section["baseline"]["file"] == str(seams["none_b"])
    # the extra friction of joints 1-3 shows as a tracking residual there, and its closed-loop response
    # named as Coulomb explains most of it. Measured on robot 9017: named on joints 1-4; against the
    # baseline rms 11.6, 4.4, 6.5 µrad on joints 1-3 -> 3.3, 1.3, 0.6 after (0.29, 0.31, 0.10 x); the
    # priors' own error alone is 9.1, 4.4, 2.9 µrad: not 2 x below the friction's on joints 1-2 as on
    # the old robot (the run alone against the no-effect run alone: 1.35, 0.69, 2.60 x), hence the baseline
    assert section["named"] and section["named"][0]["name"] == "coulomb", section["conclusion"]
    assert {1, 2, 3} <= set(section["named"][0]["joints"]), section["named"][0]["joints"]
    before, after = np.array(section["rms_rad"][:3]), np.array(section["rms_after_rad"][:3])
    assert np.all(after < 0.5 * before), (before, after)
    # ... located in windows while the joints move (not at rest), and in the path error (mm, seam frame)
    windows = section["worst_windows"]
    assert windows and {"joint", "t_start", "t_end", "rms", "regime", "file"} <= set(windows[0])
    assert all(w["regime"] != "standstill" for w in windows[:5]), windows[:5]
    # the friction's footprint in the path error, measured 0.030 mm lateral (the run's own path-error
    # difference against the priors is 0.045, 0.012, 0.019 mm on x, y, z: the priors' error is in it)
    assert max(section["path_error_difference"]["max_abs_mm"][1:]) > 0.02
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
    return {name: run_measure_seam(robot=RX90B, seam=seam, out=tmp / name, effects=effects, seed=seed)
            for name, effects, seed in (("none", None, 5), ("coulomb", "coulomb", 5), ("none_b", None, 6))} | {"tmp": tmp}


@pytest.mark.slow  # end to end: a virtual-robot measurement and whole stages (DESIGN, Tests)
def test_tracking_names_nothing_without_a_hidden_effect(reversing_seams, seams, rx90b):
    """Against the robot's own earlier run of the seam, the torque and the tracking sections name nothing;
    alone, the priors' error on joint 2 is named as Coulomb (the module docstring): not asserted here."""
    from rx90.pipeline.diagnose import run_diagnose

    run, reference = reversing_seams["none"].measurement_path, reversing_seams["none_b"].measurement_path
    summary = run_diagnose(robot_path=RX90B, params=None, data=[run], baseline=[reference],
                           out=reversing_seams["tmp"] / "none", figures=False).summary
    assert summary["effects"] == [], summary["conclusion"]
    section = summary["tracking"]["seams"][0]
    assert section["baseline"]["file"] == str(reference)
    assert section["named"] == [], section["conclusion"]
    # a baseline of another seam does not pair: refused, naming its file
    from rx90.errors import Rx90Error
    from rx90.pipeline.diagnose import diagnose_tracking

    with pytest.raises(Rx90Error, match="does not pair") as info:
        diagnose_tracking(rx90b, run, baseline=seams["none_b"], name=False)
    assert info.value.file == str(seams["none_b"])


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
