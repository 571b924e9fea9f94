"""Identification end to end on the virtual robot (truth plant, sensors, no hidden effect).

The truth plant differs from the priors (masses, inertias, +30 % motor inertias, friction); the
laser head weighs 4.12 kg and the config's CAD prior here is 10 % off. Its measurements come
from the closed loop with resolver and current quantisation and current noise.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from rx90.pipeline.identify import run_identify, run_validate
from rx90.pipeline.measure import run_measure_excitation
from rx90.pipeline.measurements import load_measurement

from conftest import RX90B


@pytest.fixture(scope="module")
def virtual_identification(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("virtual_ident")
    data = yaml.safe_load(RX90B.read_text())
    data["tool"]["payload"]["mass"] = 4.12 * 1.10  # CAD prior 10 % off
    cad = tmp / "rx90b_cad.yaml"
    cad.write_text(yaml.safe_dump(data))
    first = run_measure_excitation(robot=RX90B, out=tmp / "m1", repeats=4, seed=11).measurement_path
    result = run_identify(robot_path=cad, data=[first], out=tmp / "ident")
    return tmp, cad, first, result


def test_identified_model_beats_the_priors(virtual_identification):
    """The identified model explains the virtual robot's torques far better than the priors."""
    tmp, cad, first, result = virtual_identification
    from rx90.pipeline.identify import _samples, _stack, per_joint_rms
    from rx90.model.robot import load_robot

    robot = load_robot(cad)
    A, b = _stack(robot, _samples(robot, [first]))
    measured = b.reshape(-1, 6)
    prior_rms = per_joint_rms(measured - (A @ robot.p_prior).reshape(-1, 6), measured)
    for before, after in zip(prior_rms, result.summary["joints"]):
        factor = 0.5
        assert after["relative_rms"] < factor * before["relative_rms"], (before, after)


def _noise_floor(path):
    """Per joint: rms over the kept periods of the repeats' deviation from their mean (the part
    averaging cannot remove is what the model cannot predict either), divided by rms torque."""
    m = load_measurement(path)
    keep = (m.period_index > 0) & (m.period_index < m.period_index.max())
    repeats = np.unique(m.repeat)
    stacks = np.stack([m.tau[keep & (m.repeat == r)] for r in repeats])
    deviation = stacks - stacks.mean(axis=0)
    noise = np.sqrt(np.mean(deviation**2, axis=(0, 1)) * len(repeats) / (len(repeats) - 1))
    averaged = noise / np.sqrt(len(repeats))  # what is left after averaging the repeats
    return averaged / np.sqrt(np.mean(stacks.mean(axis=0) ** 2, axis=0))


@pytest.fixture(scope="module")
def second_trajectory(virtual_identification):
    """A different excitation: the best of a few random Fourier trajectories of rx90 excite (seed 5)."""
    from rx90.pipeline.excite import run_excite

    tmp = virtual_identification[0]
    design = run_excite(robot_path=RX90B, out_dir=tmp / "trajectory_b", seed=5, starts=0, random_count=6)
    return run_measure_excitation(robot=RX90B, out=tmp / "m2", trajectory=design.trajectory_path, repeats=4,
                                  seed=13).measurement_path


def test_validation_on_another_trajectory(virtual_identification, second_trajectory):
    """Validated on a different trajectory, with the LuGre friction columns and with the thesis's switching ones.

    The noise floor (what averaging the repeats leaves) is 0.02-0.14 % of the rms torque; the
    residual is 10-30x that (recorded in the issue notes): the band-limited measured motion
    cannot follow the bristle dynamics at the reversals, and the truncated SVD leaves a bias.
    """
    tmp, cad, first, result = virtual_identification
    validation = run_validate(robot_path=cad, params=result.params_path, data=second_trajectory)
    assert validation.summary["presliding"] == "lugre"
    floor = _noise_floor(second_trajectory)
    summary = {row["joint"]: row["relative_rms"] for row in validation.summary["joints"]}
    switching = run_identify(robot_path=cad, data=[first], out=tmp / "ident_switching", presliding="switching")
    assert switching.summary["presliding"] == "switching"
    plain = run_validate(robot_path=cad, params=switching.params_path, data=second_trajectory)
    assert plain.summary["presliding"] == "switching"  # what the params were identified with
    before = {row["joint"]: row["relative_rms"] for row in plain.summary["joints"]}
    print(json.dumps({"relative_rms": summary, "switching": before, "noise_floor": floor.tolist()}))
    limits = {1: 0.03, 2: 0.05, 3: 0.01, 4: 0.03, 5: 0.015, 6: 0.05}
    for j, limit in limits.items():
        assert summary[j] < limit, (j, summary[j])
        assert summary[j] < before[j], (j, summary[j], before[j])
    for j in (1, 6):  # the reversals of joint 1 and of the wrist's model c dominate the switching residual
        assert summary[j] < 0.35 * before[j], (j, summary[j], before[j])


def test_payload_mass_within_three_percent(virtual_identification):
    """Thesis 4.4.4: the laser head's mass (4.12 kg, CAD prior 10 % off) identified within 3 %."""
    result = virtual_identification[3]
    assert abs(result.summary["payload_mass_kg"] - 4.12) < 0.03 * 4.12, result.summary["payload_mass_kg"]
