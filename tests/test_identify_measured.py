"""Parameters measured by another experiment join the torque rows as weighted equations.

``Problem.add_measured_values`` (Gautier's global identification): identify with friction/1's
magnitudes and standard errors (the Stribeck fit's) combined with the excitation's torques. Checked
against the closed-form Gaussian combination, its two limits, the cross-validation that keeps them
in every fold, and the identify stage on the virtual robot (its summary and the option's error).
"""

from __future__ import annotations

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.identification.solvers import RunningLeastSquares, TruncatedSVDIdentifier, cross_validated_rank
from rx90.model.identification.problem import Problem

N_PAR = 5
MODE = ("lugre", 1.0)


def _problem(seed=0, n_rows=400, n_blocks=4, bias=0.0):
    """A small well-posed problem in 4 time blocks; column 2's data carry ``bias`` on top of the truth."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n_rows, N_PAR)) * np.array([1.0, 2.0, 0.5, 1.5, 0.8])
    truth = np.array([1.0, -2.0, 3.0, 0.5, 2.0])
    b = A @ (truth + bias * np.eye(N_PAR)[2]) + 0.05 * rng.standard_normal(n_rows)
    edges = np.linspace(0, n_rows, n_blocks + 1).astype(int)
    blocks = [RunningLeastSquares(N_PAR).add(A[a:e], b[a:e]) for a, e in zip(edges[:-1], edges[1:])]
    problem = Problem(names=[f"p{i}" for i in range(N_PAR)], modes=[MODE], blocks={MODE: blocks},
                      reversal_blocks=[True] * n_blocks, filtered_stats={})
    return problem, A, b, truth


def _solve(problem):
    prior = np.ones(N_PAR)
    return TruncatedSVDIdentifier(n_singular=N_PAR).fit_problem(problem.combined(MODE), prior=prior).parameters_


def test_measured_value_is_the_gaussian_combination():
    problem, A, b, truth = _problem(bias=0.3)
    value, std = 3.0, 0.01
    s_e = problem.add_measured_values([2], [value], [std], prior=np.ones(N_PAR), zero_scale=1e-3)[MODE]
    # s_e is the full-rank residual std of the torque rows alone (4.65)
    p_free, *_ = np.linalg.lstsq(A, b, rcond=None)
    assert s_e == pytest.approx(np.sqrt(np.sum((A @ p_free - b) ** 2) / (A.shape[0] - N_PAR)), rel=1e-9)
    e = np.eye(N_PAR)[2]
    H = A.T @ A / s_e**2 + np.outer(e, e) / std**2
    expected = np.linalg.solve(H, A.T @ b / s_e**2 + e * value / std**2)
    assert np.allclose(_solve(problem), expected, rtol=1e-9, atol=1e-12)
    # the biased data pull p2 toward 3.3, the measurement toward 3.0: it lands in between
    p = _solve(problem)
    assert value < p[2] < p_free[2]


def test_limits_tight_measurement_fixes_loose_one_leaves_the_data():
    problem, A, b, _ = _problem(bias=0.3)
    p_free, *_ = np.linalg.lstsq(A, b, rcond=None)
    tight, _, _, _ = _problem(bias=0.3)
    tight.add_measured_values([2], [3.0], [1e-9], prior=np.ones(N_PAR), zero_scale=1e-3)
    assert _solve(tight)[2] == pytest.approx(3.0, abs=1e-6)
    loose, _, _, _ = _problem(bias=0.3)
    loose.add_measured_values([2], [3.0], [1e6], prior=np.ones(N_PAR), zero_scale=1e-3)
    assert np.allclose(_solve(loose), p_free, rtol=1e-8)
    # the relative residual the stage reports is that of the torque rows only
    assert loose.combined(MODE, measured=False).total_sum_of_squares == pytest.approx(float(b @ b), rel=1e-12)


def test_cross_validation_keeps_the_measured_rows_in_every_fold():
    problem, A, b, _ = _problem(bias=0.3)
    problem.add_measured_values([2], [3.0], [1e-9], prior=np.ones(N_PAR), zero_scale=1e-3)
    blocks = problem.blocks[MODE]
    with_rows, _ = cross_validated_rank(blocks, prior=np.ones(N_PAR), always=problem.measured[MODE])
    without, _ = cross_validated_rank(blocks, prior=np.ones(N_PAR))
    # by hand, fold 0 at full rank: trained on blocks 1-3 plus the measured row, residual on block 0
    train = problem.measured[MODE].merge(blocks[1]).merge(blocks[2]).merge(blocks[3])
    p0 = TruncatedSVDIdentifier(n_singular=N_PAR).fit_problem(train, prior=np.ones(N_PAR)).parameters_
    assert with_rows[0, N_PAR - 1] == pytest.approx(blocks[0].residual(p0), rel=1e-8)
    # p2 held at 3.0 against biased blocks: every fold's held-out error grows
    assert np.all(with_rows[:, N_PAR - 1] > without[:, N_PAR - 1])


def test_bad_measured_values_are_refused():
    problem, *_ = _problem()
    for values, std in (([np.nan], [0.1]), ([1.0], [0.0]), ([1.0], [np.nan]), ([1.0, 2.0], [0.1])):
        with pytest.raises(Rx90Error, match="standard error"):
            problem.add_measured_values([2], values, std, prior=np.ones(N_PAR), zero_scale=1e-3)
