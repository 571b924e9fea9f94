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
    # the parameters outside the three redundancies come back to 1e-9 [m, rad]; inside them what the
    # positions determine: d2 + d3 and theta_offset2 + theta_offset3 (two nearly parallel axes, the twist
    # between them drawn), d6 + tool_z (both along axis 6), and the focal point's radius and angle about
    # axis 6 (theta_offset6 turns tool_x, tool_y on a circle)
    error = result.delta[:27] - truth[:27]
    names = list(cal.PARAMETER_NAMES[:27])
    coupled = {"d2", "d3", "theta_offset2", "theta_offset3", "d6", "tool_z", "theta_offset6", "tool_x", "tool_y"}
    assert max(abs(error[i]) for i, name in enumerate(names) if name not in coupled) < 1e-9
    g, t = result.geometry, true_geometry
    invariants = [
        (g.d[1] + g.d[2]) - (t.d[1] + t.d[2]),
        (g.theta_offset[1] + g.theta_offset[2]) - (t.theta_offset[1] + t.theta_offset[2]),
        (g.d[5] + g.p_tool[2]) - (t.d[5] + t.p_tool[2]),
        np.hypot(*g.p_tool[:2]) - np.hypot(*t.p_tool[:2]),
        (np.arctan2(g.p_tool[1], g.p_tool[0]) + g.theta_offset[5]) - (np.arctan2(t.p_tool[1], t.p_tool[0]) + t.theta_offset[5]),
    ]
    assert np.abs(invariants).max() < 1e-9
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


def _calibrated_errors(robot, n, draws=20):
    """Per draw of a virtual-robot-sized chain, tracker and noise: the calibrated focal point's true error
    and its predicted std (:func:`cal.focal_point_std`) on 50 test poses, absolute and located at the fit
    poses' mean: (true mean square, predicted mean variance) (2,) each, over the draws [m²]."""
    nominal = cal.Geometry.from_chain(robot.chain)
    true, predicted = np.zeros(2), np.zeros(2)
    for draw in range(draws):
        rng = np.random.default_rng([draw, n])
        geometry = nominal.with_deltas(_truth(rng)[:27])
        T = _tracker(rng)
        q = _poses(rng, n)
        points = cal.tracker_readings(cal.focal_points(geometry, q), T)
        sigma = cal.tracker_noise_std(np.linalg.norm(points, axis=1))
        nests = cal.tracker_readings(NESTS, T)
        nest_sigma = cal.tracker_noise_std(np.linalg.norm(nests, axis=1))
        result = cal.calibrate(q, points + rng.standard_normal(points.shape) * sigma[:, None], nominal, sigma=sigma,
                               nests_world=NESTS, nests_measured=nests + rng.standard_normal(nests.shape) * nest_sigma[:, None],
                               nest_sigma=nest_sigma)
        test, centre = _poses(rng, 50), q.mean(axis=0)
        error = cal.focal_points(result.geometry, test) - cal.focal_points(geometry, test)
        error_centre = (cal.focal_points(result.geometry, centre[None]) - cal.focal_points(geometry, centre[None]))[0]
        true += [np.mean(np.sum(error**2, axis=1)), np.mean(np.sum((error - error_centre) ** 2, axis=1))]
        predicted += [np.mean(cal.focal_point_std(result, test) ** 2), np.mean(cal.focal_point_std(result, test, centre) ** 2)]
    return true / draws, predicted / draws


def test_focal_point_std_predicts_the_calibrations_own_error(robot):
    """The covariance's focal-point std is the calibrated focal point's true error (absolute and located at
    the fit poses' mean), and it falls with the pose count as 1/sqrt(poses).
    Measured (20 draws): 40 poses, true/predicted rms 25.5/25.0 µm absolute (ratio 1.02), 13.7/13.7
    located (1.00); 160 poses located 7.2/7.1 (1.01). Bounds: the ratio within 0.8-1.25 (20 draws: its
    spread about 5 %), and 160 poses' located error below 0.65 of 40's (sqrt(40/160) = 0.5; measured 0.52)."""
    true40, predicted40 = _calibrated_errors(robot, 40)
    ratio = np.sqrt(true40 / predicted40)
    assert np.all((0.8 < ratio) & (ratio < 1.25)), ratio
    true160, predicted160 = _calibrated_errors(robot, 160, draws=8)
    assert 0.8 < np.sqrt(true160[1] / predicted160[1]) < 1.25
    assert np.sqrt(predicted160[1] / predicted40[1]) < 0.65


def test_calibrated_chain_inverse_kinematics_is_exact(robot):
    """A calibrated table is not PUMA-type (alpha2 off 90 deg by 0.02 deg): its IK is the data sheet-like
    neighbour's closed form refined by Newton, exact on the calibrated chain, on the same branch."""
    from rx90.model.arm import kinematics as kin

    rng = np.random.default_rng(4)
    geometry = cal.Geometry.from_chain(robot.chain).with_deltas(_truth(rng)[:27])
    c = robot.chain
    chain = kin.DHChain(alpha=geometry.alpha, a=geometry.a, d=geometry.d, theta_offset=geometry.theta_offset,
                        T_world_base=c.T_world_base, T_flange_tool=np.block([[c.T_flange_tool[:3, :3], geometry.p_tool[:, None]],
                                                                             [np.zeros((1, 3)), np.ones((1, 1))]]),
                        q_min=c.q_min, q_max=c.q_max, require_closed_form_ik=False)
    assert chain._ik_geometry is None and chain._ik_start is not None
    q = np.array([0.3, -0.6, 1.7, 0.4, 0.9, -0.5])
    target = kin.fk(chain, q)
    solutions = kin.ik(chain, target)
    assert len(solutions) >= 2  # this pose: the noflip and flip wrists of one arm branch inside the limits
    assert min(np.abs(s.q - q).max() for s in solutions) < 1e-10
    for s in solutions:
        position, angle = kin.pose_error(kin.fk(chain, s.q), target)
        assert position < 1e-12 and angle < 1e-12
    # a path: a straight 0.3 m line, the branch of q kept
    poses = np.repeat(target[None], 50, axis=0)
    poses[:, 1, 3] += np.linspace(0.0, 0.3, 50)
    path = kin.ik_path(chain, poses, q)
    position, angle = kin.pose_error(kin.fk(chain, path), poses)
    assert position.max() < 1e-12 and angle.max() < 1e-12
    assert kin.arm_configuration(chain, path[-1]) == kin.arm_configuration(chain, q)


def test_end_to_end_held_out_poses_on_a_drawn_robot(tmp_path):
    """rx90 measure poses + rx90 fit-kinematics on the demo's drawn robot (seed 9017, no hidden effect; the
    config's priors, rigid link angles: the plant's own stiff transmissions sag by tens of µrad): the
    focal point's error on the 8 held-out poses falls from the data sheet's geometry to the tracker's
    noise (std about 15 µm per coordinate, 26 µm in 3D).
    Measured: held-out rms 0.604 -> 0.0396 mm, max 1.050 -> 0.0526 mm (fit poses rms 0.578 -> 0.0262 mm).
    Bounds: before above 0.3 mm (the drawn errors; half the measured), after rms below 0.06 mm and max
    below 0.08 mm (1.5x the measured each), and the model built with the calibrated file predicts what
    the fit did."""
    from rx90.pipeline.fit_kinematics import run_fit_kinematics
    from rx90.pipeline.measure import run_measure_poses
    from rx90.pipeline.models import robot_from_params

    poses = run_measure_poses(robot=ROBOT, out=tmp_path / "poses", poses=40, seed=1, robot_seed=9017)
    fit = run_fit_kinematics(data=poses.measurement_path, robot_path=ROBOT, out=tmp_path / "kinematics", holdout=8)
    from rx90.artefacts import load_json, read_provenance

    provenance = read_provenance(poses.measurement_path)
    assert provenance.schema == "measurement/1" and len(provenance.extra["nests"]["tracker_m"]) == 5
    truth = load_json(poses.truth_path)
    assert "tracker_T_tracker_world" in truth and "this_robot" in truth  # the placement and the drawn robot, truth only
    assert "tracker_T_tracker_world" not in provenance.extra
    s = fit.summary
    assert s["held_out_before"]["rms_mm"] > 0.3
    assert s["held_out_after"]["rms_mm"] < 0.06
    assert s["held_out_after"]["max_mm"] < 0.08
    assert s["rank"] == 30
    # the calibration's own error lies below the held-out residual, which adds the tracker's noise
    own = s["focal_point_std_mm"]
    assert 0.0 < own["held_out_located_rms"] < own["held_out_rms"] < s["held_out_after"]["rms_mm"]
    calibrated = robot_from_params(ROBOT, None, kinematics=fit.path)
    import pandas as pd

    table = pd.read_parquet(poses.measurement_path)
    q = table[[f"q{j}" for j in range(1, 7)]].to_numpy()
    doc = load_json(fit.path)
    geometry = cal.Geometry.from_chain(calibrated.chain)
    assert np.allclose(geometry.alpha, doc["geometry"]["alpha"], atol=0, rtol=0)
    T = np.asarray(doc["tracker"]["T_tracker_world"])
    predicted = cal.tracker_readings(calibrated.fk(q)[:, :3, 3], T)
    measured = table[["tracker_x", "tracker_y", "tracker_z"]].to_numpy()
    held = np.linalg.norm(measured[-8:] - predicted[-8:], axis=1)
    assert abs(np.sqrt(np.mean(held**2)) * 1e3 - s["held_out_after"]["rms_mm"]) < 1e-9
