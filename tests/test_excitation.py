"""Excitation trajectories (thesis 4.4.1): Fourier series, fades, constraints, criterion, optimiser, stage.

Small, seeded budgets keep the file within about a minute on 2 cores; the default run's timing
and gains are measured in benchmarks/bench_excite.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rx90.artefacts import load_table, read_provenance
from rx90.errors import Rx90Error
from rx90.model.identification import excitation as ex
from rx90.pipeline.excite import COLUMNS, load_excitation_trajectory, parse_keep_out_boxes, run_excite

from conftest import RX90B

HARMONICS = ex.HARMONICS_DEFAULT
#: Samples per period of the regressor judged in these tests (the stage uses 2000).
REPORT_SAMPLES = 400
OMEGA0 = ex.OMEGA0_DEFAULT


def random_fourier(seed: int, harmonics: int = HARMONICS, omega0: float = OMEGA0) -> ex.FourierTrajectory:
    rng = np.random.default_rng(seed)
    return ex.FourierTrajectory(
        offset=rng.uniform(-1, 1, 6),
        sine=rng.standard_normal((6, harmonics)) * 0.3,
        cosine=rng.standard_normal((6, harmonics)) * 0.3,
        omega0=omega0,
    )


# ------------------------------------------------------------------------------ parametrisation


def test_default_parametrisation_has_126_parameters_and_round_trips():
    trajectory = random_fourier(0)
    assert trajectory.parameters.shape == (126,)
    assert trajectory.period == pytest.approx(8.0)
    again = ex.FourierTrajectory.from_parameters(trajectory.parameters, HARMONICS, OMEGA0)
    np.testing.assert_array_equal(again.joint_coefficients(), trajectory.joint_coefficients())


@pytest.mark.parametrize("faded", [False, True])
def test_derivatives_match_finite_differences(faded):
    fourier = random_fourier(1)
    trajectory = ex.FadedTrajectory(fourier) if faded else fourier
    t = np.linspace(0.3, 31.7 if faded else 7.7, 97)
    h = 1e-5
    q, qd, qdd = trajectory.evaluate(t)
    q_plus, qd_plus, _ = trajectory.evaluate(t + h)
    q_minus, qd_minus, _ = trajectory.evaluate(t - h)
    np.testing.assert_allclose((q_plus - q_minus) / (2 * h), qd, atol=1e-7)
    np.testing.assert_allclose((qd_plus - qd_minus) / (2 * h), qdd, atol=1e-6)


def test_periodic_series_is_periodic_with_mean_q0():
    fourier = random_fourier(2)
    t = np.linspace(0, fourier.period, 400, endpoint=False)
    q, qd, qdd = fourier.evaluate(t)
    for a, b in zip((q, qd, qdd), fourier.evaluate(t + fourier.period)):
        np.testing.assert_allclose(a, b, atol=1e-10)
    np.testing.assert_allclose(q.mean(axis=0), fourier.offset, atol=1e-12)


def test_fade_window_is_smooth_step():
    x = np.array([0.0, 1.0])
    w, dw, ddw, dddw = ex.fade_window(x)
    np.testing.assert_array_equal(w, [0.0, 1.0])
    np.testing.assert_allclose(np.stack([dw, ddw, dddw]), 0.0, atol=1e-12)
    xs = np.linspace(0.01, 0.99, 50)
    w, dw, ddw, dddw = ex.fade_window(xs)
    h = 1e-6
    np.testing.assert_allclose((ex.fade_window(xs + h)[0] - ex.fade_window(xs - h)[0]) / (2 * h), dw, atol=1e-6)
    np.testing.assert_allclose((ex.fade_window(xs + h)[1] - ex.fade_window(xs - h)[1]) / (2 * h), ddw, atol=1e-5)
    np.testing.assert_allclose((ex.fade_window(xs + h)[2] - ex.fade_window(xs - h)[2]) / (2 * h), dddw, atol=1e-4)
    assert np.all(np.diff(w) > 0)


def test_faded_trajectory_starts_and_ends_at_rest_and_is_periodic_in_periods_2_and_3():
    fourier = random_fourier(3)
    faded = ex.FadedTrajectory(fourier, n_periods=4)
    assert faded.duration == pytest.approx(32.0)
    q, qd, qdd = faded.evaluate(np.array([0.0, faded.duration]))
    np.testing.assert_allclose(q, np.stack([fourier.offset, fourier.offset]), atol=1e-12)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)
    t = np.linspace(faded.period, 3 * faded.period, 801)
    for a, b in zip(faded.evaluate(t), fourier.evaluate(t)):
        np.testing.assert_allclose(a, b, atol=1e-12)
    # the joins at T and 3T are C^2: no jump in acceleration
    for join in (faded.period, 3 * faded.period):
        before = faded.evaluate(np.array([join - 1e-9]))
        after = faded.evaluate(np.array([join + 1e-9]))
        for a, b in zip(before, after):
            np.testing.assert_allclose(a, b, atol=1e-6)


def test_bad_trajectory_settings_are_refused():
    with pytest.raises(Rx90Error, match="omega0"):
        ex.FourierTrajectory(np.zeros(6), np.zeros((6, 2)), np.zeros((6, 2)), omega0=0.0)
    with pytest.raises(Rx90Error, match=r"\(6, h\)"):
        ex.FourierTrajectory(np.zeros(6), np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(Rx90Error, match="at least 2 periods"):
        ex.FadedTrajectory(random_fourier(0), n_periods=1)


# ------------------------------------------------------------------------------ constraints


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
    st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3),
)
def test_box_clearance_is_signed_distance_with_its_gradient(point, direction):
    box = ex.KeepOutBox((-0.5, -0.3, 0.0), (0.5, 0.3, 0.6), "test")
    p = np.array([point])
    distance, gradient = box.clearance(p)
    inside = np.all((p > box.lower) & (p < box.upper))
    assert (distance[0] < 0) == bool(inside) or abs(distance[0]) < 1e-12
    if not inside:  # the distance to the nearest point of the box
        nearest = np.clip(p, box.lower, box.upper)
        assert distance[0] == pytest.approx(np.linalg.norm(p - nearest), abs=1e-12)
    d = np.array(direction)
    h = 1e-7
    numeric = (box.clearance(p + h * d)[0] - box.clearance(p - h * d)[0]) / (2 * h)
    if abs(distance[0]) > 1e-5:  # away from the surface the distance is differentiable almost everywhere
        assert abs(numeric[0] - gradient[0] @ d) < 1e-4 or _near_kink(box, p)


def _near_kink(box, p) -> bool:
    lower, upper = np.asarray(box.lower), np.asarray(box.upper)
    excess = np.maximum(lower - p[0], p[0] - upper)
    top = np.sort(excess)[-2:]
    return top[1] - top[0] < 1e-5 or np.any(np.abs(excess) < 1e-5)


def test_bad_boxes_are_refused():
    with pytest.raises(Rx90Error, match="lower < upper"):
        ex.KeepOutBox((0, 0, 1), (1, 1, 0))
    with pytest.raises(Rx90Error, match="3 coordinates"):
        ex.KeepOutBox((0, 0), (1, 1))


def test_cartesian_jacobians_match_finite_differences(rx90b):
    q = np.random.default_rng(4).uniform(-1.5, 1.5, size=(5, 6))
    points, jacobian = ex._cartesian_points(rx90b, q, with_jacobian=True)
    np.testing.assert_allclose(points[0], rx90b.fk(q)[:, :3, 3], atol=1e-12)
    h = 1e-6
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        numeric = (ex._cartesian_points(rx90b, q + dq) - ex._cartesian_points(rx90b, q - dq)) / (2 * h)
        np.testing.assert_allclose(numeric, jacobian[..., j], atol=1e-8)


def test_infeasible_keep_out_box_names_it(rx90b):
    whole_cell = ex.KeepOutBox((-5, -5, -5), (5, 5, 5), "whole cell")
    constraints = ex.ExcitationConstraints.from_robot(rx90b, keep_out_boxes=[whole_cell])
    with pytest.raises(Rx90Error, match="keep-out box 'whole cell'") as info:
        ex.random_feasible_trajectories(rx90b, constraints, 3, np.random.default_rng(0))
    assert info.value.field == "keep_out_boxes"
    assert "\n" not in info.value.one_line()


def test_infeasible_floor_names_it(rx90b):
    constraints = ex.ExcitationConstraints.from_robot(rx90b, floor_z=3.0)
    with pytest.raises(Rx90Error, match=r"floor z >= 3 m") as info:
        ex.design_excitation(rx90b, constraints=constraints, starts=1, random_count=3)
    assert info.value.field == "floor_z"


def test_joint_limits_that_put_the_arm_through_the_floor_name_the_floor(rx90b):
    limits = rx90b.config.limits
    q_min, q_max = np.array(limits.q_min), np.array(limits.q_max)
    q_min[1], q_max[1] = math.radians(125), math.radians(137.5)  # upper arm pointing down
    q_min[2], q_max[2] = math.radians(-5), math.radians(5)  # forearm straight
    constraints = ex.ExcitationConstraints(q_min, q_max, limits.qd_max, limits.qdd_max, floor_z=0.05)
    with pytest.raises(Rx90Error, match="floor z >= 0.05 m"):
        ex.random_feasible_trajectories(rx90b, constraints, 3, np.random.default_rng(0))


def test_random_trajectories_are_feasible_at_1khz(rx90b):
    constraints = ex.ExcitationConstraints.from_robot(rx90b)
    for trajectory in ex.random_feasible_trajectories(rx90b, constraints, 4, np.random.default_rng(5)):
        check = ex.check_constraints(rx90b, constraints, ex.FadedTrajectory(trajectory), rate_hz=1000.0)
        assert check.feasible, check.violated


# ------------------------------------------------------------------------------ criterion


def test_structural_rank_of_the_rx90b_is_55(rx90b):
    assert ex.structural_rank(rx90b) == 55


def test_column_scaling_replaces_zero_priors_by_1e_3():
    np.testing.assert_array_equal(ex.column_scaling(np.array([2.0, 0.0, -0.5])), [2.0, 1e-3, 0.5])


def test_quality_figures_are_consistent(rx90b):
    quality = ex.trajectory_quality(rx90b, random_fourier(6), 55, samples_per_period=100)
    s = quality.singular_values
    assert quality.sigma_min == s[54]
    assert quality.condition_number == pytest.approx(s[0] / s[54])
    assert quality.log_det == pytest.approx(np.sum(np.log(s[:55])))
    assert s[55] < 1e-9 * s[0]  # the structural rank: 55 of 82


def test_objective_gradient_matches_finite_differences(rx90b):
    constraints = ex.ExcitationConstraints.from_robot(rx90b)
    problem = ex._Problem(rx90b, constraints, 55, HARMONICS, OMEGA0, 4, objective_samples=60)
    theta = random_fourier(7).parameters
    value, gradient = problem.objective_and_gradient(theta)
    rng = np.random.default_rng(8)
    for _ in range(3):
        direction = rng.standard_normal(theta.size)
        direction /= np.linalg.norm(direction)
        h = 1e-4  # the objective's rounding noise is about 1e-7 (Gram matrix, eps kappa^2)
        plus = problem.objective_and_gradient(theta + h * direction)[0]
        minus = problem.objective_and_gradient(theta - h * direction)[0]
        numeric = (plus - minus) / (2 * h)
        assert numeric == pytest.approx(gradient @ direction, rel=1e-3, abs=1e-6)
    # the Cartesian constraint Jacobian too
    c0 = problem.cartesian_constraint(theta)
    jacobian = problem.cartesian_jacobian(theta)
    h = 1e-6
    numeric = (problem.cartesian_constraint(theta + h * direction) - problem.cartesian_constraint(theta - h * direction)) / (2 * h)
    smooth = np.abs(c0) > 1e-3
    np.testing.assert_allclose(numeric[smooth], (jacobian @ direction)[smooth], rtol=1e-4, atol=1e-6)


# ------------------------------------------------------------------------------ optimiser


@pytest.fixture(scope="module")
def design(rx90b):
    # SLSQP gains its factor in its first few iterations: measured sigma_min 12.3x the random median,
    # 3.0x its best and 2.3x the best of the independent set after 4, 8 and 25 iterations alike
    return ex.design_excitation(
        rx90b, seed=11, starts=1, random_count=20, max_iterations=8, report_samples_per_period=REPORT_SAMPLES
    )


@pytest.mark.slow  # end to end: a virtual-robot measurement or a full excitation design (DESIGN, Tests)
def test_optimised_trajectory_satisfies_every_constraint_at_1khz(rx90b, design):
    check = ex.check_constraints(rx90b, design.constraints, design.trajectory, rate_hz=1000.0)
    assert check.feasible, check.violated
    assert set(check.margins) >= {
        "joint 1 position limits",
        "joint 6 velocity limit",
        "joint 6 acceleration limit",
        "floor z >= 0.05 m (TCP)",
        "keep-out box 'base column' (wrist centre)",
    }
    for trajectory in design.random_trajectories:
        assert ex.check_constraints(rx90b, design.constraints, ex.FadedTrajectory(trajectory)).feasible


@pytest.mark.slow  # end to end: a virtual-robot measurement or a full excitation design (DESIGN, Tests)
def test_optimised_beats_random_trajectories(rx90b, design):
    summary = design.summary()
    assert summary["rank"] == 55
    # its own pool (the starts come from it, so >= best holds by construction)
    assert summary["sigma_min"] >= 1.5 * summary["random_sigma_min_median"]
    assert summary["sigma_min"] >= summary["random_sigma_min_best"]
    # an independent set of feasible random trajectories with the same harmonics and limits
    others = ex.random_feasible_trajectories(rx90b, design.constraints, 20, np.random.default_rng(12345))
    qualities = [ex.trajectory_quality(rx90b, t, 55, samples_per_period=REPORT_SAMPLES) for t in others]
    sigma = np.array([q.sigma_min for q in qualities])
    assert design.quality.sigma_min >= 1.5 * np.median(sigma)
    assert design.quality.sigma_min >= sigma.max()
    assert design.quality.condition_number < np.median([q.condition_number for q in qualities])
    assert design.quality.log_det > np.median([q.log_det for q in qualities])


@pytest.mark.slow  # end to end: a virtual-robot measurement or a full excitation design (DESIGN, Tests)
def test_same_seed_gives_the_same_trajectory_and_progress_reports_every_phase(rx90b):
    """Two runs with one seed agree bit for bit (one of them reporting progress); another seed differs."""
    budget = dict(starts=1, random_count=3, max_iterations=4, rank=55, report_samples_per_period=200)
    events = []
    # seed 2: the optimiser's result fails the 1 kHz check once, passes after one cutting-plane round
    # and is kept (14 iterations; seed 3 took three rounds, 24): the runs compare an optimised,
    # refined trajectory, not the random start
    runs = [ex.design_excitation(rx90b, seed=2, progress=events.append, **budget),
            ex.design_excitation(rx90b, seed=2, **budget)]
    assert runs[0].starts[0].iterations > 0
    assert runs[0].starts[0].rounds == 2 and runs[0].starts[0].feasible
    assert runs[0].starts[0].final_sigma_min > runs[0].starts[0].initial_sigma_min
    np.testing.assert_array_equal(runs[0].trajectory.fourier.parameters, runs[1].trajectory.fourier.parameters)
    other = ex.design_excitation(rx90b, seed=4, **{**budget, "starts": 0})
    assert not np.array_equal(other.trajectory.fourier.parameters, runs[0].trajectory.fourier.parameters)
    assert {e.phase for e in events} == {"random", "score", "optimise", "report"}
    assert all(0 <= e.completed <= e.total for e in events)


# ------------------------------------------------------------------------------ stage


def test_run_excite_writes_trajectory_artefact_and_skips_when_up_to_date(tmp_path):
    out = tmp_path / "excite"
    # seed 13: the optimised trajectory passes the 1 kHz check in the first round (3 iterations; seed 2
    # took 23 in three rounds): the stage's files and its up-to-date check are under test here
    kwargs = dict(robot_path=RX90B, out_dir=out, seed=13, starts=1, random_count=3, max_iterations=3)
    result = run_excite(**kwargs)
    assert not result.skipped
    for key in ("sigma_min", "random_sigma_min_median", "random_sigma_min_best", "condition_number", "log_det", "rank"):
        assert math.isfinite(result.summary[key])
    table, provenance = load_table(result.trajectory_path, "trajectory/1", required_columns=COLUMNS, numeric_columns=COLUMNS)
    assert list(table.columns) == COLUMNS
    assert len(table) == 32 * 250 + 1
    np.testing.assert_allclose(np.diff(table["t"]), 1 / 250)
    extra = provenance.extra
    assert extra["harmonics"] == 10 and extra["n_periods"] == 4 and extra["period"] == pytest.approx(8.0)
    assert extra["omega0"] == pytest.approx(math.pi / 4)
    np.testing.assert_array_equal(np.array(extra["fourier"]["sine"]).shape, (6, 10))
    # the table samples the trajectory the metadata describes, at rest at both ends
    _, trajectory = load_excitation_trajectory(result.trajectory_path)
    q, qd, qdd = trajectory.evaluate(table["t"].to_numpy())
    np.testing.assert_allclose(table[[f"q{j}" for j in range(1, 7)]].to_numpy(), q, atol=1e-12)
    np.testing.assert_allclose(table.iloc[[0, -1]][[f"qd{j}" for j in range(1, 7)]].to_numpy(), 0.0, atol=1e-12)
    for figure in result.figure_paths:
        assert figure.is_file() and figure.stat().st_size > 0
    created = read_provenance(result.trajectory_path).created

    again = run_excite(**kwargs)
    assert again.skipped
    assert again.summary == result.summary
    assert read_provenance(result.trajectory_path).created == created
    assert not run_excite(**{**kwargs, "starts": 0}).skipped  # other arguments: recomputed


def test_keep_out_boxes_parse_from_plain_data():
    boxes = parse_keep_out_boxes(["-1,-1,0,1,1,0.5", {"lower": [0, 0, 0], "upper": [1, 1, 1], "name": "fixture"}])
    assert boxes[0].lower == (-1.0, -1.0, 0.0) and boxes[0].upper == (1.0, 1.0, 0.5)
    assert boxes[1].name == "fixture"
    assert parse_keep_out_boxes(None) is None
    assert parse_keep_out_boxes([]) == ()


def test_run_excite_infeasible_constraints_raise_a_one_line_error(tmp_path):
    with pytest.raises(Rx90Error, match="keep-out box 'box 1'"):
        run_excite(robot_path=RX90B, out_dir=tmp_path, keep_out_boxes=[[-9, -9, -9, 9, 9, 9]], starts=1, random_count=2)
    for bad in ([0, 0, 0], "0,0,0,1,1,x"):
        with pytest.raises(Rx90Error, match="6 numbers"):
            run_excite(robot_path=RX90B, out_dir=tmp_path, keep_out_boxes=[bad])
    with pytest.raises(Rx90Error, match="lower < upper"):
        run_excite(robot_path=RX90B, out_dir=tmp_path, keep_out_boxes=["1,0,0,0,1,1"])
    assert not (tmp_path / "trajectory.parquet").exists()
