"""Kinematic calibration (issue 33): rx90.model.arm.calibration, rx90 measure poses, rx90 fit-kinematics, and the
model built with the calibrated geometry (robot_from_params(kinematics=))."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rx90.model.arm import calibration as cal
from rx90.model.arm.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
NESTS = np.array([[1.2, -0.9, 0.0], [1.2, 0.9, 0.0], [0.3, -1.1, 0.2], [0.3, 1.1, 0.2], [0.9, 0.0, -0.3]])


@pytest.fixture(scope="module")
def robot():
    return load_robot(ROBOT)


def _poses(rng, n):
    centre = np.array([0.0, -0.5, 1.6, 0.0, 0.8, 0.0])
    half = np.array([0.8, 0.4, 0.5, 1.5, 0.6, 2.0])
    return centre + rng.uniform(-1.0, 1.0, (n, 6)) * half


def _tracker(rng):
    T = np.eye(4)
    T[:3, :3] = cal.rotation_vector_matrix(rng.normal(0.0, 1.0, 3))
    T[:3, 3] = rng.uniform(-2.0, 2.0, 3)
    return T


def _truth(rng):
    """Deltas of a drawn virtual robot's size: a, d 0.2 mm, twists 0.02 deg, zeros 0.03 deg, tool 0.1 mm."""
    x = np.zeros(cal.N_PARAMETERS)
    x[0:6] = rng.normal(0.0, np.radians(0.02), 6)
    x[6:12] = rng.normal(0.0, 2e-4, 6)
    x[12:18] = rng.normal(0.0, np.radians(0.03), 6)
    x[18:24] = rng.normal(0.0, 2e-4, 6)
    x[24:27] = rng.normal(0.0, 1e-4, 3)
    return x


def test_zero_deltas_reproduce_the_config_fk(robot):
    geometry = cal.Geometry.from_chain(robot.chain)
    q = _poses(np.random.default_rng(0), 50)
    assert np.abs(cal.focal_points(geometry.with_deltas(np.zeros(27)), q) - robot.fk(q)[:, :3, 3]).max() < 1e-12


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(1)
    geometry = cal.Geometry.from_chain(robot.chain).with_deltas(_truth(rng)[:27])
    T = _tracker(rng)
    q = _poses(rng, 6)
    J = cal.measurement_jacobian(geometry, T, q, NESTS)
    h = 1e-6
    for i in range(cal.N_PARAMETERS):
        step = np.zeros(cal.N_PARAMETERS)
        step[i] = h
        plus = cal.predicted_readings(geometry.with_deltas(step[:27]), cal.update_tracker(T, step[27:]), q, NESTS)
        minus = cal.predicted_readings(geometry.with_deltas(-step[:27]), cal.update_tracker(T, -step[27:]), q, NESTS)
        fd = ((plus - minus) / (2 * h)).reshape(-1)
        # central differences: error ~ h^2 |p'''| ~ 1e-12 against columns of order 0.1-1
        assert np.abs(fd - J[:, i]).max() < 1e-7 * max(1.0, np.abs(J[:, i]).max()), cal.PARAMETER_NAMES[i]


def test_noise_free_synthetic_chain_is_recovered(robot):
    rng = np.random.default_rng(2)
    nominal = cal.Geometry.from_chain(robot.chain)
    truth = _truth(rng)
    true_geometry = nominal.with_deltas(truth[:27])
    T = _tracker(rng)
    q = _poses(rng, 40)
    measured = cal.tracker_readings(cal.focal_points(true_geometry, q), T)
    result = cal.calibrate(q, measured, nominal, nests_world=NESTS, nests_measured=cal.tracker_readings(NESTS, T))
    # with the nests the tracker is tied to the world: 30 of 33 directions; the three dropped are the
    # structural redundancies of this arm (parallel axes 2, 3: d2 + d3; joint 6 zero with the tool's x;
    # d6 with the tool's z along axis 6)
    assert result.rank == 30
    assert set(cal.PARAMETER_NAMES[i] for i in np.flatnonzero(~result.identifiable)) == \
        {"d2", "d3", "theta_offset6", "tool_x", "d6", "tool_z"}
    error = result.delta[:27] - truth[:27]
    assert np.abs(result.kept_projection(np.concatenate([error, np.zeros(6)]))[:27]).max() < 1e-9
    assert np.abs(result.T_tracker_world - T).max() < 1e-9
    q_held = _poses(rng, 30)
    predicted = cal.tracker_readings(cal.focal_points(result.geometry, q_held), result.T_tracker_world)
    assert np.abs(predicted - cal.tracker_readings(cal.focal_points(true_geometry, q_held), T)).max() < 1e-9
    # without nests the tracker's placement absorbs the four parameters of axis 1 as well (rank 26)
    free = cal.calibrate(q, measured, nominal)
    assert free.rank == 26
    assert {"alpha1", "a1", "theta_offset1", "d1"} <= set(cal.PARAMETER_NAMES[i] for i in np.flatnonzero(~free.identifiable))


def test_noisy_synthetic_chain_is_recovered_within_three_std(robot):
    rng = np.random.default_rng(3)
    nominal = cal.Geometry.from_chain(robot.chain)
    truth = _truth(rng)
    true_geometry = nominal.with_deltas(truth[:27])
    T = _tracker(rng)
    q = _poses(rng, 60)
    points = cal.tracker_readings(cal.focal_points(true_geometry, q), T)
    sigma = cal.tracker_noise_std(np.linalg.norm(points, axis=1))
    measured = points + rng.standard_normal(points.shape) * sigma[:, None]
    nests = cal.tracker_readings(NESTS, T)
    nest_sigma = cal.tracker_noise_std(np.linalg.norm(nests, axis=1))
    nests = nests + rng.standard_normal(nests.shape) * nest_sigma[:, None]
    result = cal.calibrate(q, measured, nominal, sigma=sigma, nests_world=NESTS, nests_measured=nests, nest_sigma=nest_sigma)
    assert 0.7 < result.sigma < 1.3  # the residual is the noise the weights assume
    error = result.delta[:27] - truth[:27]
    ok = result.identifiable[:27]
    assert np.all(np.abs(error[ok]) < 3.0 * result.std[:27][ok]), \
        [(cal.PARAMETER_NAMES[i], error[i], result.std[i]) for i in np.flatnonzero(ok) if abs(error[i]) >= 3 * result.std[i]]
    # and the std are a calibration's, not a blow-up: lengths below 0.1 mm, angles below 0.1 mrad
    assert np.all(result.std[:27][ok] < 1e-4)
