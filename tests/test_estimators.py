"""Estimators for closed-loop data (issue 30): IDIM-IV, weighted least squares, the automatic choice.

Identities first (IV with the regressor as its own instruments is the truncated SVD; a full-rank IV
removes the bias of least squares where the regressor's error correlates with the torque's), then
the whole chain on one virtual-robot excitation (its closed loop, its noise, its reference qr1..6).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.identification.instrumental import identify_iv, iv_solve
from rx90.model.identification.solvers import RunningLeastSquares, TruncatedSVDIdentifier, column_scale

from conftest import RX90B


def _random_problem(rng, rows=400, n=8, rank=6):
    A = rng.standard_normal((rows, rank)) @ rng.standard_normal((rank, n))  # rank-deficient, like base parameters
    theta = rng.standard_normal(n)
    b = A @ theta + 0.01 * rng.standard_normal(rows)
    return A, b, theta


def test_iv_with_the_regressor_as_instruments_is_the_truncated_svd():
    """Z = Φ: (V1ᵀ H ΦᵀΦ H V1) α = V1ᵀ H Φᵀ(b - Φ H V2 V2ᵀ t̄) is the truncated SVD's (4.54-4.60), for every r."""
    rng = np.random.default_rng(0)
    A, b, _ = _random_problem(rng)
    prior = rng.uniform(0.5, 2.0, A.shape[1]) * np.sign(rng.standard_normal(A.shape[1]))
    ls = RunningLeastSquares(A.shape[1]).add(A, b)
    h = column_scale(prior)
    for r in (3, 5, 6):
        svd = TruncatedSVDIdentifier(n_singular=r).fit_problem(ls, prior=prior)
        iv = iv_solve(A.T @ A, A.T @ b, svd.V_, r, h, prior)
        np.testing.assert_allclose(iv, svd.parameters_, rtol=1e-8, atol=1e-10)


def test_iv_removes_the_bias_least_squares_has_when_the_regressor_error_correlates_with_the_noise():
    """Errors in variables (closed loop: the noise moves the arm): Φ = Φ* + e·g, τ = Φ* θ + e. Least
    squares is biased; IV with instruments independent of e (here Φ* plus its own noise) is not."""
    rng = np.random.default_rng(1)
    rows, n = 20000, 4
    true_phi = rng.standard_normal((rows, n))
    theta = np.array([1.0, -2.0, 0.5, 3.0])
    e = 0.5 * rng.standard_normal(rows)
    phi = true_phi + np.outer(e, [1.0, 0.5, -0.5, 0.2])
    tau = true_phi @ theta + e
    Z = true_phi + 0.3 * rng.standard_normal((rows, n))
    ls = np.linalg.lstsq(phi, tau, rcond=None)[0]
    V = np.eye(n)
    iv = iv_solve(Z.T @ phi, Z.T @ tau, V, n, np.ones(n), np.zeros(n))
    assert np.linalg.norm(ls - theta) > 0.05
    assert np.linalg.norm(iv - theta) < 0.2 * np.linalg.norm(ls - theta)


def test_iv_rejects_instruments_that_do_not_correlate():
    """Instruments orthogonal to the kept directions: a one-line error, not a singular solve."""
    n = 3
    with pytest.raises(Rx90Error, match="instruments do not correlate"):
        iv_solve(np.zeros((n, n)), np.zeros(n), np.eye(n), n, np.ones(n), np.zeros(n))


@pytest.fixture(scope="module")
def virtual_excitation(tmp_path_factory):
    """One repeat of the default 4 x 8 s excitation on the virtual RX90B (its own plant and cabinet,
    closed-loop current noise, quantisation), and its records (with the logged reference)."""
    from rx90.model.arm.robot import load_robot
    from rx90.pipeline.measure import run_measure_excitation
    from rx90.pipeline.measurements import records_of

    tmp = tmp_path_factory.mktemp("estimators")
    measurement = run_measure_excitation(robot=RX90B, out=tmp / "m", repeats=1, seed=11).measurement_path
    robot = load_robot(RX90B)
    records, _ = records_of(robot, [measurement])
    return robot, records, measurement


def test_records_carry_the_reference_averaged_like_the_positions(virtual_excitation):
    """qr1..6 are averaged over the kept periods like q: the reference leads q by the following error
    only (the loop's lag, well under a degree on this excitation)."""
    robot, records, _ = virtual_excitation
    rec = records[0]
    assert rec.q_ref is not None and rec.q_ref.shape == rec.q.shape
    lag = np.abs(rec.q_ref - rec.q).max(axis=0)
    assert np.all(lag < np.radians(1.0)) and np.all(lag > 0)


def test_iv_with_the_measured_motion_as_instruments_is_least_squares(virtual_excitation):
    """On the real chain (filter, decimation, row scale, friction at reversals, time blocks): the
    measured motion as the instruments' motion gives least squares' estimate, in one iteration."""
    from rx90.model.identification.estimate import identify_parameters
    from rx90.model.identification.problem import build_problem

    robot, records, _ = virtual_excitation
    mode = ("lugre", 1.0)
    problem = build_problem(robot, records, [mode], row_scaling=robot.config.drive.identification_row_scaling)
    ls = identify_parameters(robot, problem, method="svd")
    iv = identify_iv(robot, records, problem, mode, robot.p_prior, n_singular=ls.n_singular,
                     motion=lambda model, rec: (rec.q, rec.qd, rec.qdd), max_iterations=2)
    h = column_scale(robot.p_prior, robot.zero_prior_scale)
    np.testing.assert_allclose(iv.parameters / h, ls.parameters / h, rtol=0, atol=1e-6 * np.abs(ls.parameters / h).max())
    assert iv.converged and len(iv.iterations) == 3  # start, the LS step, the unchanged fixed point
    held = np.sqrt(iv.held_out.sum() / problem.combined(mode, measured=False).total_sum_of_squares)
    row = next(r for r in ls.comparison if r["presliding"] == "lugre x1")
    assert held == pytest.approx(row["held_out_relative"], rel=1e-6)  # the same cross-validation as the rank's
    # DIDIM's Gauss-Newton step on the measured motion's own regressor is least squares too
    didim = identify_iv(robot, records, problem, mode, robot.p_prior, n_singular=ls.n_singular,
                        motion=lambda model, rec: (rec.q, rec.qd, rec.qdd), max_iterations=2, output_error=True)
    np.testing.assert_allclose(didim.parameters / h, ls.parameters / h, rtol=0, atol=1e-6 * np.abs(ls.parameters / h).max())


def test_auto_lists_every_estimator_and_picks_the_least_held_out_residual(virtual_excitation):
    """--method auto: svd, consistent, wls, iv and didim each with the held-out residual of the same time
    blocks; the chosen one has the least; IDIM-IV and DIDIM reach their fixed points; WLS's weights are the LS
    residuals per joint."""
    from rx90.model.identification.estimate import identify_records

    robot, records, _ = virtual_excitation
    report = identify_records(robot, records, [("lugre", 1.0)], method="auto",
                              row_scaling=robot.config.drive.identification_row_scaling)
    candidates = {c["method"]: c for c in report.solution.candidates}
    assert set(candidates) == {"svd", "consistent", "wls", "iv", "didim"}
    figures = {m: c["held_out_relative"] for m, c in candidates.items()}
    chosen = min(figures, key=figures.get)
    assert report.solution.method == chosen and candidates[chosen]["chosen"]
    assert all(0 < v < 0.1 for v in figures.values()), figures
    iv = candidates["iv"]
    assert iv["converged"] and 2 <= len(iv["iterations"]) <= 5
    assert iv["iterations"][-1]["relative_change"] < 1e-3
    assert candidates["didim"]["converged"]
    assert len(candidates["wls"]["sigma_joint_nm"]) == 6 and min(candidates["wls"]["sigma_joint_nm"]) > 0


def test_iv_without_a_reference_is_a_one_line_error(virtual_excitation):
    from rx90.model.identification.estimate import identify_records

    robot, records, _ = virtual_excitation
    bare = [type(r)(r.t, r.q, r.qd, r.qdd, r.tau, r.sample_rate_hz, r.periodic, r.filter, r.noise_std, r.label) for r in records]
    with pytest.raises(Rx90Error, match="qr1"):
        identify_records(robot, bare, [("lugre", 1.0)], method="iv")
    with pytest.raises(Rx90Error, match="--method"):
        identify_records(robot, bare, [("lugre", 1.0)], method="ivx")


def test_identify_stage_lists_the_estimators_and_draws_them(virtual_excitation, tmp_path):
    """rx90 identify --method auto: the summary's ``estimators`` (each held-out figure), the chosen
    method, the estimators figure; an unknown method is a one-line error naming --method."""
    from rx90.pipeline.identify import run_identify

    _, _, measurement = virtual_excitation
    result = run_identify(robot_path=RX90B, data=[measurement], out=tmp_path / "auto", method="auto", presliding="lugre")
    methods = [c["method"] for c in result.summary["estimators"]]
    assert methods == ["svd", "consistent", "wls", "iv", "didim"]
    assert result.summary["method_requested"] == "auto" and result.summary["method"] in methods
    assert any(Path(f).name == "estimators.png" and Path(f).stat().st_size > 0 for f in result.summary["figures"])
    with pytest.raises(Rx90Error, match="--method"):
        run_identify(robot_path=RX90B, data=[measurement], out=tmp_path / "bad", method="bogus")
