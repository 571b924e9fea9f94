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
        # joint 6 (T_max 11 N·m) keeps a residual of ~13 % that the rigid model with switching
        # friction does not explain (pre-sliding at its many reversals and model c on q5 + q6):
        # recorded in the issue notes as the open item on the wrist
        factor = 0.5 if after["joint"] != 6 else 0.8
        assert after["relative_rms"] < factor * before["relative_rms"], (before, after)
    # the laser head's mass is not a base parameter (m6 is grouped with m3..m5 through the link
    # lengths): its estimate comes through the null-space shaping, so the truth's +-5 % link-mass
    # deviations leak into it; the summary still reports it
    assert 3.0 < result.summary["payload_mass_kg"] < 5.5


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


def test_validation_on_another_trajectory(virtual_identification):
    tmp, cad, _, result = virtual_identification
    # another seed's run of the default excitation (its noise and quantisation differ)
    second = run_measure_excitation(robot=RX90B, out=tmp / "m2", repeats=4, seed=12).measurement_path
    validation = run_validate(robot_path=cad, params=result.params_path, data=second)
    floor = _noise_floor(second)
    summary = {row["joint"]: row["relative_rms"] for row in validation.summary["joints"]}
    print(json.dumps({"relative_rms": summary, "noise_floor": floor.tolist()}))
    for j in (1, 2, 3, 5):
        assert summary[j] < 0.05, (j, summary[j])
    for j in (4, 6):  # the light wrist joints: LuGre reversals and model c's coupling dominate their residual
        assert summary[j] < 0.2, (j, summary[j])
