"""The physically consistent estimator (pseudo-inertia LMIs, signs, prior pull) and the running QR.

PUMA 560 torques come from Robotics Toolbox for Python (independent Newton-Euler and friction);
the other problems are inverse dynamics through the model's own regressor (identity checks: the
question there is what the estimator does with a given least-squares problem).
"""

from __future__ import annotations

import numpy as np
import pytest

from rx90.errors import Rx90Error
from rx90.model.identification.consistent import (ConsistentIdentifier, RunningLeastSquares, consistent_prior, constraint_layout,
                                   pseudo_inertia, pseudo_inertia_scale)
from rx90.model.identification.solvers import TruncatedSVDIdentifier, column_scale, link_realisability

from synthetic import random_fourier


def row_scaled_problem(robot, *, seed, n_samples=400, duration=8.0, fraction=0.5, noise=0.01, hold=(), truth=None,
                       reference=None):
    """A and b of thesis (4.67)-(4.68): rows scaled by 1/T_max; noise ``noise``·T_max per joint.

    Joints in ``hold`` stay at their first position (no velocity, no acceleration). Torques from
    ``reference.rne`` (an independent library's robot) if given, else from the model's regressor.
    """
    trajectory, _ = random_fourier(robot, seed=seed, fraction=fraction)
    t = np.linspace(0.0, duration, n_samples, endpoint=False)
    q, qd, qdd = trajectory(t)
    for j in hold:
        q[:, j], qd[:, j], qdd[:, j] = q[0, j], 0.0, 0.0
    A = robot.regressor(q, qd, qdd)
    if reference is not None:
        tau = np.concatenate([reference.rne(q[k], qd[k], qdd[k]) for k in range(n_samples)])
    else:
        tau = A @ (robot.p_prior if truth is None else truth)
    t_max = np.asarray(robot.max_joint_torque, float)
    tau = tau + noise * np.tile(t_max, n_samples) * np.random.default_rng(seed + 100).standard_normal(tau.size)
    row_scale = np.tile(1.0 / t_max, n_samples)
    return A * row_scale[:, None], tau * row_scale


def consistent_fit(robot, A, b, *, null_basis=None, prior=None, prior_std=None, noise_std=None, **settings):
    prior = robot.p_prior if prior is None else prior
    acc = RunningLeastSquares(A.shape[1])
    for start in range(0, A.shape[0], 600):
        acc.add(A[start:start + 600], b[start:start + 600])
    layout = constraint_layout(robot.parameter_names, robot.parameter_groups)
    return ConsistentIdentifier(**settings).fit(acc.R, acc.z, prior=prior, column_scale=column_scale(prior),
                                                null_basis=null_basis, residual_offset=acc.residual_offset,
                                                n_rows=acc.n_rows, names=robot.parameter_names, prior_std=prior_std,
                                                noise_std=noise_std, **layout.fit_kwargs())


def assert_consistent(robot, p):
    """Every link realisable (massless links: zero mass and first moment, Σ ⪰ 0) and Pinocchio accepts p."""
    for k in range(6):
        link = p[10 * k:10 * k + 10]
        if robot.p_prior[10 * k] > 0:
            assert link_realisability(link, k + 1).realisable, (k + 1, link_realisability(link, k + 1).reason)
        else:
            assert np.all(link[:4] == 0.0)
            assert np.linalg.eigvalsh(pseudo_inertia(link)[:3, :3])[0] > 0.0
    robot.with_parameters(p)  # builds the Pinocchio model: raises on an impossible inertia


def rms_per_joint(A, b, p):
    r = (A @ p - b).reshape(-1, 6)
    return np.sqrt(np.mean(r**2, axis=0))


# ---------------------------------------------------------------------------------- layout
def test_constraint_layout_of_both_robots(puma560, rx90b):
    puma = constraint_layout(puma560.parameter_names, puma560.parameter_groups)
    assert puma.link_slices == tuple(slice(10 * k, 10 * k + 10) for k in range(6))
    signed = {puma560.parameter_names[i]: "+" for i in puma.nonnegative} | {puma560.parameter_names[i]: "-" for i in puma.nonpositive}
    assert signed["Jm4"] == signed["c_v_6"] == signed["T_c_pos_2"] == "+" and signed["T_c_neg_3"] == "-"
    assert len(signed) == 6 + 18  # all motors and all 18 friction magnitudes
    rx = constraint_layout(rx90b.parameter_names, rx90b.parameter_groups)
    names = {rx90b.parameter_names[i] for i in rx.nonnegative}
    assert "k_c" in names and "sigma0" not in names and {"T_aBL_5(a)", "T_vl_6(b)", "c_v_7(c)", "Jm6"} <= names
    assert rx.nonpositive == () and len(names) == 6 + 1 + 14
    # the pseudo-inertia is linear in the ten parameters and its scale needs no consistent prior
    p1, p2 = rx90b.p_prior[:10], rx90b.p_prior[10:20]
    assert np.allclose(pseudo_inertia(2 * p1 - p2), 2 * pseudo_inertia(p1) - pseudo_inertia(p2))
    assert np.all(np.isfinite(pseudo_inertia_scale(puma560.p_prior[20:30])))


def test_consistent_prior_repairs_only_impossible_links(puma560, rx90b):
    layout = constraint_layout(puma560.parameter_names, puma560.parameter_groups)
    repaired, changed = consistent_prior(puma560.p_prior, layout.link_slices, margin=1e-3)
    assert changed == [1, 3]
    # link 1 (massless, only Jyy = 0.35 given): the thin disc about y, Jxx = Jzz = Jyy / 2
    assert np.allclose(repaired[:4], 0.0) and np.allclose(repaired[7:10], 0.0, atol=1e-12)
    assert repaired[5] == pytest.approx(0.35, rel=2e-3) and repaired[4] == pytest.approx(0.175, rel=2e-3) == repaired[6]
    assert link_realisability(repaired[20:30], 3).realisable
    assert np.allclose(np.delete(repaired, np.r_[0:10, 20:30]), np.delete(puma560.p_prior, np.r_[0:10, 20:30]))
    same, none = consistent_prior(rx90b.p_prior, constraint_layout(rx90b.parameter_names, rx90b.parameter_groups).link_slices)
    assert none == [] and np.array_equal(same, rx90b.p_prior)


def test_pseudo_inertia_is_positive_definite_exactly_for_realisable_bodies():
    """Wensing, Kim & Slotine (2017): P = [[Σ_c + m c cᵀ, m c], [m cᵀ, m]] ≻ 0 iff m > 0 and Σ_c ≻ 0.

    Bodies built from mass, centre of mass and the second moments Σ_c about it (any rotation),
    through Steiner's theorem (robot.inertial_parameters), checked against the principal-inertia
    test of identification.link_realisability.
    """
    from rx90.model.arm.robot import inertial_parameters

    rng = np.random.default_rng(7)
    for trial in range(300):
        mass = rng.uniform(0.01, 50.0)
        com = rng.uniform(-0.5, 0.5, 3)
        rotation = np.linalg.qr(rng.standard_normal((3, 3)))[0]
        second = rng.uniform(1e-4, 0.5, 3) * mass
        if trial % 2:
            second[rng.integers(3)] *= -0.1  # a body no mass distribution has
        sigma_com = (rotation * second) @ rotation.T
        inertia_com = np.trace(sigma_com) * np.eye(3) - sigma_com
        p = inertial_parameters(mass, com, inertia_com)
        P = pseudo_inertia(p)
        expected = np.block([[sigma_com + mass * np.outer(com, com), mass * com[:, None]], [mass * com[None, :], np.array([[mass]])]])
        assert np.allclose(P, expected, rtol=1e-12, atol=1e-12)
        assert (np.linalg.eigvalsh(P)[0] > 0.0) == link_realisability(p, 1).realisable == (trial % 2 == 0)


# ---------------------------------------------------------------------------------- (a) PUMA 560
def test_puma_noisy_estimate_is_consistent_and_predicts_as_well_as_the_svd(puma560):
    """Torques from Robotics Toolbox for Python's Puma560 (its own Newton-Euler, friction, armature), 1 % noise."""
    rtb = pytest.importorskip("roboticstoolbox", reason="Robotics Toolbox is the independent reference (test extra)")
    reference = rtb.models.DH.Puma560()
    A, b = row_scaled_problem(puma560, seed=1, reference=reference)
    A_held, b_held = row_scaled_problem(puma560, seed=2, reference=reference)
    svd = TruncatedSVDIdentifier().fit(A, b, row_scale=np.ones(b.size), prior=puma560.p_prior)
    svd_links = [link_realisability(svd.parameters_[10 * k:10 * k + 10], k + 1).realisable for k in range(1, 6)]
    assert not all(svd_links)  # like the published prior (link 3), the SVD estimate has an impossible link
    for null_basis in (svd.V_[:, svd.n_singular_:], None):  # the SVD's unused directions, or derived from R
        est = consistent_fit(puma560, A, b, null_basis=null_basis)
        assert est.status_ in ("optimal", "optimal_inaccurate")
        assert_consistent(puma560, est.parameters_)
        assert np.all(est.link_min_eigenvalues_ >= est.margin * (1 - 1e-3))
        assert np.all(rms_per_joint(A_held, b_held, est.parameters_) <= 1.05 * rms_per_joint(A_held, b_held, svd.parameters_))
        assert "link 1: massless like its prior (m = 0, first moment = 0)" in est.active_constraints_
        assert est.prior_repaired_links_ == [1, 3]  # the published set's impossible links
        # link 1's axial inertia stays itself (the pull's target is the consistent thin disc), not moved to the rotor
        jyy1, jm1 = (puma560.parameter_names.index(n) for n in ("Jyy1", "Jm1"))
        assert est.parameters_[jyy1] == pytest.approx(0.35, rel=0.01)
        assert est.parameters_[jm1] == pytest.approx(puma560.p_prior[jm1], rel=0.1)
        assert est.solve_time_s_ < 5.0
        expected = np.sum((A @ est.parameters_ - b) ** 2)
        assert est.data_residual_ == pytest.approx(expected, rel=1e-9)
        assert est.objective_ >= est.data_residual_
        assert np.allclose(est.predict(A), A @ est.parameters_)


# ---------------------------------------------------------------------------------- (b) well posed
def test_consistent_well_posed_problem_returns_the_least_squares_solution(rx90b):
    """RX90B (consistent prior), low noise: least squares over the identifiable subspace is consistent."""
    A, b = row_scaled_problem(rx90b, seed=1, noise=1e-4)
    ones = np.ones(b.size)
    rank = TruncatedSVDIdentifier().fit(A, b, row_scale=ones, prior=rx90b.p_prior).rank_
    ls = TruncatedSVDIdentifier(n_singular=rank).fit(A, b, row_scale=ones, prior=rx90b.p_prior)
    assert all(link_realisability(ls.parameters_[10 * k:10 * k + 10], k + 1).realisable for k in range(6))
    est = consistent_fit(rx90b, A, b, null_basis=ls.V_[:, rank:])
    h = column_scale(rx90b.p_prior)
    assert est.n_pulled_ == 82 - rank
    assert np.max(np.abs(est.parameters_ - ls.parameters_) / h) < 1e-4
    assert est.active_constraints_ == []
    assert est.data_residual_ == pytest.approx(np.sum((A @ ls.parameters_ - b) ** 2), rel=1e-8)
    # without a null basis the thesis's rule (sigma_i >= 10 s) picks the directions: the same solution
    # in the well-determined directions, the essential ones of the truncated SVD's rule
    rule = TruncatedSVDIdentifier().fit(A, b, row_scale=ones, prior=rx90b.p_prior)
    derived = consistent_fit(rx90b, A, b)
    assert derived.n_pulled_ == 82 - rule.n_singular_
    acc = RunningLeastSquares(82).add(A, b)
    structural = ConsistentIdentifier().fit(acc.R, acc.z, prior=rx90b.p_prior, column_scale=h,
                                            **constraint_layout(rx90b.parameter_names, rx90b.parameter_groups).fit_kwargs())
    assert structural.n_pulled_ == 82 - rank  # without n_rows only the numerical rank counts
    V1 = rule.V_[:, :rule.n_singular_]
    assert np.allclose(V1.T @ (derived.parameters_ / h), V1.T @ (rule.parameters_ / h), atol=1e-3)


# ---------------------------------------------------------------------------------- (c) poorly excited
def test_poorly_excited_problem_gives_a_realisable_model_and_names_the_active_constraints(rx90b):
    """Few samples of small motion around one pose, 2 % noise: least squares on 40 directions is impossible."""
    A, b = row_scaled_problem(rx90b, seed=3, n_samples=40, fraction=0.05, noise=0.02)
    ls = TruncatedSVDIdentifier(n_singular=40).fit(A, b, row_scale=np.ones(b.size), prior=rx90b.p_prior)
    impossible = [k + 1 for k in range(6) if not link_realisability(ls.parameters_[10 * k:10 * k + 10], k + 1).realisable]
    assert impossible
    est = consistent_fit(rx90b, A, b, null_basis=ls.V_[:, 40:])
    assert_consistent(rx90b, est.parameters_)
    on_boundary = [int(item.split()[1].rstrip(":")) for item in est.active_constraints_ if "pseudo-inertia on its boundary" in item]
    assert on_boundary and set(on_boundary) & set(impossible)
    for k in on_boundary:
        assert est.link_min_eigenvalues_[k - 1] == pytest.approx(est.margin, abs=1e-5)
    assert est.data_residual_ >= np.sum((A @ ls.parameters_ - b) ** 2) * (1 - 1e-9)  # constraints cost data fit
    again = consistent_fit(rx90b, A, b, null_basis=ls.V_[:, 40:])
    assert np.array_equal(again.parameters_, est.parameters_)  # deterministic
    signs = [item for item in est.active_constraints_ if item.endswith("(non-negative)")]
    for item in signs:
        assert est.parameters_[rx90b.parameter_names.index(item.split(":")[0])] == 0.0


# ---------------------------------------------------------------------------------- (d) prior pull
def test_directions_the_data_do_not_see_stay_at_the_prior(puma560):
    """Wrist held still: its motor inertias and friction are invisible and keep their (offset) prior values."""
    truth = puma560.p_prior
    prior = truth.copy()
    names = puma560.parameter_names
    blind = [names.index(n) for n in ("Jm4", "Jm5", "Jm6", "c_v_4", "c_v_5", "c_v_6", "T_c_pos_5", "T_c_neg_6")]
    prior[blind] *= 1.5  # a prior that is not the truth: the result must be the prior, not the truth
    A, b = row_scaled_problem(puma560, seed=4, hold=(3, 4, 5), truth=truth)
    est = consistent_fit(puma560, A, b, prior=prior)
    assert np.allclose(est.parameters_[blind], prior[blind], rtol=1e-4)
    assert {names[i] for i in blind} <= set(est.prior_decided_)
    assert np.all(est.prior_share_[blind] > 0.99)
    # the pull acts in the unseen directions only: the excited arm's motor inertia combination is data-decided
    assert "Jm2" not in est.prior_decided_
    assert est.n_pulled_ == est.null_basis_.shape[1] and np.allclose(est.null_basis_.T @ est.null_basis_, np.eye(est.n_pulled_))


def test_a_gaussian_prior_splits_a_grouped_inertia_by_the_prior_variances(rx90b):
    """Link 1's ZZ1 and its rotor's n1² Jm1 act only as their sum (one column up to n1²): the data fix
    the sum, and with ``prior_std`` (no null-space pull) the split is the Gaussian posterior's: each part
    takes its share of the prior variance, ΔZZ1 : n1² ΔJm1 = σ_ZZ1² : (n1² σ_Jm1)². Without it the
    pull in the column-scaled space gives nearly all of it to the rotor (its column is 5x the link's)."""
    names = rx90b.parameter_names
    iz, im = names.index("Jzz1"), names.index("Jm1")
    n1 = rx90b.config.drive.gear_ratio[0]
    truth = rx90b.p_prior.copy()
    truth[iz] += 0.15
    truth[im] *= 1.2
    A, b = row_scaled_problem(rx90b, seed=1, noise=1e-4, truth=truth)
    assert np.allclose(A[:, im], n1**2 * A[:, iz], atol=1e-9 * np.abs(A[:, im]).max())  # one base parameter
    # every other parameter known (a prior far tighter than the data), so that only these two can take the sum
    std = 1e-6 * column_scale(rx90b.p_prior)
    std[iz], std[im] = 0.6, 0.3 * rx90b.p_prior[im]
    est = consistent_fit(rx90b, A, b, prior_weight=0.0, prior_std=std, noise_std=1e-4)
    moved = est.parameters_ - rx90b.p_prior
    total = (truth - rx90b.p_prior)[iz] + n1**2 * (truth - rx90b.p_prior)[im]
    share = std[iz] ** 2 / (std[iz] ** 2 + (n1**2 * std[im]) ** 2)  # 0.30
    assert moved[iz] + n1**2 * moved[im] == pytest.approx(total, rel=5e-3)  # the data fix the sum
    assert moved[iz] == pytest.approx(share * total, rel=0.02)
    assert est.map_weights_[iz] > 0
    # a parameter without a prior of its own (inf) is left to the data
    free = std.copy()
    free[names.index("c_v_1")] = np.inf
    assert consistent_fit(rx90b, A, b, prior_std=free, noise_std=1e-4).map_weights_[names.index("c_v_1")] == 0.0
    with pytest.raises(Rx90Error, match="noise_std"):
        consistent_fit(rx90b, A, b, prior_std=std)
    with pytest.raises(Rx90Error, match="prior_std has shape"):
        consistent_fit(rx90b, A, b, prior_std=std[:-1], noise_std=1e-4)
    with pytest.raises(Rx90Error, match="prior_std must be positive"):
        consistent_fit(rx90b, A, b, prior_std=np.where(np.isfinite(std), np.nan, np.inf), noise_std=1e-4)


def test_prior_std_comes_from_the_configs_prior_uncertainty(rx90b, puma560):
    """rx90b.yaml states its CAD and data-sheet errors; the PUMA 560 config does not (no prior of its own)."""
    std = dict(zip(rx90b.parameter_names, rx90b.prior_std))
    prior = dict(zip(rx90b.parameter_names, rx90b.p_prior))
    spec = rx90b.config.prior_uncertainty
    assert std["m1"] == pytest.approx(spec.main_link_mass * prior["m1"])
    assert std["m4"] == pytest.approx(spec.wrist_link_mass * prior["m4"])
    assert std["msx1"] == pytest.approx(spec.com * prior["m1"])  # a zero first moment: the centre of mass's spread
    assert std["Jzz2"] == pytest.approx(spec.main_link_inertia * prior["Jzz2"])
    assert std["Jxx5"] == pytest.approx(spec.wrist_link_inertia * prior["Jxx5"])
    assert std["Jm3"] == pytest.approx(spec.motor_inertia * prior["Jm3"])
    # link 6 carries the weighed head: the flange as a wrist link, the head at payload_mass
    head = rx90b.config.tool.payload.mass
    assert std["m6"] == pytest.approx(np.hypot(spec.wrist_link_mass * (prior["m6"] - head), spec.payload_mass * head))
    assert np.isinf(std["k_c"]) and np.isinf(std["c_v_1"])
    assert np.all(rx90b.prior_std > 0)
    assert puma560.prior_std is None


# ---------------------------------------------------------------------------------- (e) running QR
@pytest.mark.parametrize("blocks", [[500], [3, 9, 40, 148, 300], [12] * 41 + [8]])
def test_running_least_squares_equals_the_whole_stack(blocks):
    rng = np.random.default_rng(len(blocks))
    n = 12
    A = rng.standard_normal((sum(blocks), n)) * np.geomspace(1e-2, 1e2, n)
    b = A @ rng.standard_normal(n) + 0.1 * rng.standard_normal(A.shape[0])
    acc = RunningLeastSquares(n)
    start = 0
    for size in blocks:
        acc.add(A[start:start + size], b[start:start + size])
        start += size
    assert acc.n_rows == A.shape[0]
    R, z = acc.R, acc.z
    assert np.allclose(np.triu(R), R)
    assert np.allclose(R.T @ R, A.T @ A, rtol=1e-10, atol=1e-10 * np.abs(A.T @ A).max())
    p_full, residual, *_ = np.linalg.lstsq(A, b, rcond=None)
    assert np.allclose(np.linalg.solve(R, z), p_full, rtol=1e-10, atol=1e-12)
    assert acc.residual_offset == pytest.approx(float(residual[0]), rel=1e-10)
    p = rng.standard_normal(n)
    assert acc.residual(p) == pytest.approx(float(np.sum((A @ p - b) ** 2)), rel=1e-10)


def test_running_least_squares_with_fewer_rows_than_parameters_pads_with_zeros():
    rng = np.random.default_rng(0)
    A, b = rng.standard_normal((3, 5)), rng.standard_normal(3)
    acc = RunningLeastSquares(5).add(A, b)
    assert acc.R.shape == (5, 5) and np.allclose(acc.R.T @ acc.R, A.T @ A) and acc.residual_offset == pytest.approx(0.0, abs=1e-24)
    p = rng.standard_normal(5)
    assert acc.residual(p) == pytest.approx(np.sum((A @ p - b) ** 2))


# ---------------------------------------------------------------------------------- (f) bad input
def test_bad_input_raises_a_clear_error(puma560):
    acc = RunningLeastSquares(3)
    with pytest.raises(Rx90Error, match="expected \\(rows, 3\\)"):
        acc.add(np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(Rx90Error, match="expected \\(4,\\)"):
        acc.add(np.zeros((4, 3)), np.zeros(5))
    with pytest.raises(Rx90Error, match="NaN"):
        acc.add(np.full((4, 3), np.nan), np.zeros(4))
    with pytest.raises(Rx90Error, match="positive"):
        RunningLeastSquares(0)

    n = puma560.n_parameters
    prior = puma560.p_prior
    layout = constraint_layout(puma560.parameter_names, puma560.parameter_groups).fit_kwargs()
    R, z = np.eye(n), prior.copy()
    good = dict(prior=prior, column_scale=column_scale(prior), **layout)
    est = ConsistentIdentifier()
    with pytest.raises(Rx90Error, match="not fitted"):
        est.predict(np.eye(n))
    with pytest.raises(Rx90Error, match=f"R has shape \\(3, 3\\), expected \\({n}, {n}\\)"):
        est.fit(np.eye(3), z, **good)
    with pytest.raises(Rx90Error, match="z has shape"):
        est.fit(R, z[:-1], **good)
    bad_z = z.copy()
    bad_z[5] = np.nan
    with pytest.raises(Rx90Error, match="z contains NaN"):
        est.fit(R, bad_z, **good)
    with pytest.raises(Rx90Error, match="column_scale must be positive"):
        est.fit(R, z, **(good | {"column_scale": np.zeros(n)}))
    with pytest.raises(Rx90Error, match="link slice must select 10"):
        est.fit(R, z, **(good | {"link_slices": [slice(0, 9)]}))
    with pytest.raises(Rx90Error, match="overlap"):
        est.fit(R, z, **(good | {"link_slices": [slice(0, 10), slice(5, 15)]}))
    with pytest.raises(Rx90Error, match="nonnegative indices must lie"):
        est.fit(R, z, **(good | {"nonnegative": [n]}))
    with pytest.raises(Rx90Error, match="not orthonormal"):
        est.fit(R, z, null_basis=np.ones((n, 2)), **good)
    with pytest.raises(Rx90Error, match="null_basis has shape"):
        est.fit(R, z, null_basis=np.ones((3, 2)), **good)
    with pytest.raises(Rx90Error, match="residual_offset"):
        est.fit(R, z, residual_offset=np.nan, **good)
    with pytest.raises(Rx90Error, match="names"):
        est.fit(R, z, names=["a"], **good)
    with pytest.raises(Rx90Error, match="regressor is zero"):
        est.fit(np.zeros((n, n)), z, **good)
    with pytest.raises(Rx90Error, match="solver"):
        ConsistentIdentifier(solver="NO_SUCH_SOLVER").fit(R, z, **good)
    with pytest.raises(Rx90Error, match="margin must be a finite positive"):
        ConsistentIdentifier(margin=0.0).fit(R, z, **good)
    with pytest.raises(Rx90Error, match="groups"):
        constraint_layout(["m1"], [])
