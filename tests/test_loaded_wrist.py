"""The loaded-wrist experiment (thesis 4.4.4, issue 29): a known test mass clamped to the head for one
excitation (``rx90 measure excitation --test-mass``), carried by the virtual plant as one rigid body
with the head, and by the model as a change of link 6's parameters for that log's samples
(``rx90 diagnose``); identification refuses such a log, a baseline must carry the same mass."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rx90.config import load_robot_config
from rx90.errors import Rx90Error
from rx90.model.arm.robot import extra_mass_body, extra_mass_parameters
from rx90.model.effects.terms import effect_context
from rx90.options import vector3

from synthetic import excitation_measurement

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"


def _matrix(body):
    return body.inertia.matrix()


def test_a_test_mass_is_a_steel_block_and_bad_ones_are_refused():
    body = extra_mass_body(2.0, [0.0, 0.1, 0.11])
    side = (2.0 / 7850.0) ** (1 / 3)  # a 6.3 cm cube
    assert body.mass == 2.0 and body.com == [0.0, 0.1, 0.11]
    assert np.allclose(_matrix(body), np.eye(3) * 2.0 * side**2 / 6)
    for mass, com, field in ((0.0, [0, 0, 0], "--test-mass"), (-1.0, [0, 0, 0], "--test-mass"),
                             (float("nan"), [0, 0, 0], "--test-mass"), (1.0, [0, 0], "--test-mass-com"),
                             (1.0, [0, float("inf"), 0], "--test-mass-com")):
        with pytest.raises(Rx90Error) as err:
            extra_mass_body(mass, com)
        assert err.value.field == field
    assert vector3("0,-0.03,0.11", "--test-mass-com") == [0.0, -0.03, 0.11]
    for text in ("0,1", "a,b,c", "0,0,0,0"):
        with pytest.raises(Rx90Error):
            vector3(text, "--test-mass-com")


def test_the_measurement_places_the_block_at_the_payloads_centre_by_default():
    from rx90.pipeline.measure import clamped_test_mass

    assert clamped_test_mass(ROBOT, None) is None
    payload = load_robot_config(ROBOT).tool.payload
    assert clamped_test_mass(ROBOT, 1.5).com == list(payload.com)
    assert clamped_test_mass(ROBOT, 1.5, [0.0, 0.1, 0.0]).com == [0.0, 0.1, 0.0]


def test_the_plant_carries_head_and_block_as_one_body_and_nothing_else_changes():
    from rx90.virtual.arm import inertial_vector
    from rx90.virtual.effects import VirtualRobot

    config = load_robot_config(ROBOT)
    body = extra_mass_body(1.8, [0.0, 0.1, 0.11])
    clamped = (body.mass, np.asarray(body.com), _matrix(body))
    for effects in (None, {"elasticity": None}):  # the stiffness drawn for a frequency, the cabinet re-commissioned
        bare = VirtualRobot(config, effects, robot_seed=4242)
        loaded = VirtualRobot(config, effects, robot_seed=4242, test_mass=clamped)
        a, b = bare.plant.setup.arm, loaded.plant.setup.arm
        assert np.allclose(inertial_vector(*b.head), inertial_vector(*a.head) + inertial_vector(*clamped), atol=1e-12)
        assert b.head[0] == pytest.approx(a.head[0] + 1.8)
        assert np.array_equal(a.transmission_stiffness, b.transmission_stiffness)
        assert np.array_equal(a.transmission_damping, b.transmission_damping)
        cabinets = (bare.plant.setup.cabinet, loaded.plant.setup.cabinet)
        if cabinets[0] is not None:  # None: the robot's own, as commissioned
            for name, value in vars(cabinets[0]).items():
                assert np.array_equal(value, getattr(cabinets[1], name)), name
        else:
            assert cabinets[1] is None
        assert np.array_equal(a.link_mass, b.link_mass)
        truth = loaded.truth_record()
        assert truth["test_mass"]["mass"] == 1.8
        assert truth["parameters"] == bare.truth_record()["parameters"]  # the arm's own, without the block


def test_the_context_of_loaded_samples_is_that_of_the_arm_carrying_the_block(rx90b):
    rng = np.random.default_rng(3)
    n = 12
    q = rng.uniform(-1.0, 1.0, (n, 6))
    qd = rng.uniform(-1.0, 1.0, (n, 6))
    qdd = rng.uniform(-3.0, 3.0, (n, 6))
    t = np.arange(n) * 0.004
    body = extra_mass_body(1.8, [0.0, 0.1, 0.11])
    change = extra_mass_parameters(body, rx90b.n_parameters)
    assert np.count_nonzero(change) and not np.any(change[:50]) and not np.any(change[60:])
    added = np.zeros((n, 10))
    added[n // 2:] = change[50:60]
    mixed = effect_context(rx90b, t=t, q=q, qd=qd, qdd=qdd, added_link6=added)
    bare = effect_context(rx90b, t=t, q=q, qd=qd, qdd=qdd)
    carrying = effect_context(rx90b.with_parameters(rx90b.parameters + change), t=t, q=q, qd=qd, qdd=qdd)
    half = slice(n // 2, None)
    for name in ("tau_model", "tau_link", "mass_diagonal"):
        assert np.allclose(getattr(mixed, name)[: n // 2], getattr(bare, name)[: n // 2], rtol=0, atol=1e-10)
        assert np.allclose(getattr(mixed, name)[half], getattr(carrying, name)[half], rtol=1e-10, atol=1e-9)
    # the block is not nothing: about 1.8 kg x g on a lever of the order of the wrist's
    assert np.abs(mixed.tau_model[half] - bare.tau_model[half]).max() > 1.0


def test_diagnose_models_the_block_identify_refuses_it_and_a_baseline_must_carry_it(rx90b, tmp_path):
    import rx90.pipeline.diagnose as dg
    from rx90.pipeline.measurements import records_of

    body = extra_mass_body(1.8, [0.0, 0.1, 0.11])
    noise = 0.002 * np.asarray(rx90b.max_joint_torque)
    loaded = excitation_measurement(tmp_path / "loaded.parquet", rx90b, seed=2, repeats=1, periods=3, test_mass=body)
    bare = excitation_measurement(tmp_path / "bare.parquet", rx90b, seed=2, repeats=1, periods=3)
    samples = dg.prepare_samples(rx90b, [loaded])
    assert samples.added_link6 is not None and samples.sources[0]["test_mass_kg"] == 1.8
    residual = samples.tau - dg.context_of(rx90b, samples).tau_model
    unmodelled = samples.tau - dg.context_of(rx90b, dataclasses.replace(samples, added_link6=None)).tau_model
    plain = dg.prepare_samples(rx90b, [bare])
    assert plain.added_link6 is None
    rms = np.sqrt(np.mean(residual**2, axis=0))
    # the model of that log carries the block: what is left is what is left of the same motion without it
    # (the noise and the switching friction at reversals against the log's pre-sliding)
    assert np.all(rms < 1.1 * np.sqrt(np.mean((plain.tau - dg.context_of(rx90b, plain).tau_model) ** 2, axis=0)) + 0.1 * noise)
    assert np.sqrt(np.mean(unmodelled[:, 4] ** 2)) > 20 * noise[4]  # without it joint 5 misses its weight
    with pytest.raises(Rx90Error) as err:
        dg.baseline_residual(rx90b, samples, [bare])
    assert err.value.field == "--baseline" and "test mass" in str(err.value)
    paired = dg.baseline_residual(rx90b, samples, [loaded])  # the same mass pairs
    assert np.allclose(paired, residual)
    with pytest.raises(Rx90Error) as err:
        records_of(rx90b, [loaded])
    assert err.value.field == "test_mass" and "1.8 kg" in str(err.value)


def test_load_friction_moves_a_level_through_the_models_own_bristles(rx90b):
    """With a LuGre base model the load-dependent level changes sign at a reversal as the model's
    friction does when its level is raised (d(φ g)/dF, thesis 3.70), the same response the
    friction-level candidates use; with a switching model, smooth sgn w."""
    from rx90.model.effects.terms import LoadFriction, direction, model_context, own_friction_model

    from synthetic import random_fourier

    trajectory, _ = random_fourier(rx90b, seed=4)
    t = np.arange(0.0, 8.0, 0.004)
    q, qd, qdd = trajectory(t)
    lugre = model_context(rx90b, t=t, q=q, qd=qd, qdd=qdd, presliding="lugre", periodic=True)
    switching = model_context(rx90b, t=t, q=q, qd=qd, qdd=qdd)
    C = np.asarray(lugre.friction_coupling, float)
    own = [own_friction_model(C, j) for j in range(1, 7)]
    assert np.allclose(lugre.level_response[:, own], lugre.presliding_own)  # one response, every model
    assert switching.level_response is None
    term = LoadFriction(6, lugre.gear_matrix)
    (k,) = term._worm_models(lugre)
    load = term._load(lugre)
    columns = term.columns(lugre)  # (N, 6, 2): asperity, coulomb
    assert np.allclose(columns[:, :, 1], (lugre.level_response[:, k] * load)[:, None] * C[k][None, :])
    assert np.allclose(columns[:, :, 0], (lugre.asperity_shape[:, k] * lugre.level_response[:, k] * load)[:, None]
                       * C[k][None, :])
    w = qd @ C[k]
    assert np.allclose(term.columns(switching)[:, :, 1], (direction(w) * term._load(switching))[:, None] * C[k][None, :])
    # away from reversals the response is the sliding sign, and the shape times the parameter is the level
    sliding = np.abs(w) > 0.2
    assert np.allclose(lugre.level_response[sliding, k], np.sign(w[sliding]), atol=0.05)
