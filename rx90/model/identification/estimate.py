"""The identification solve of an accumulated problem, as one call (thesis 4.3), and what it says about
the payload and the counterbalance.

:func:`identify_records`: records -> the filtered problem of every candidate friction mode
(:func:`~rx90.model.identification.problem.build_problem`), the measured friction magnitudes as
weighted rows, the solve (:func:`identify_parameters`) and its residuals, payload, spring and
realisability: what ``rx90 identify`` reports, in one call.
:func:`identify_parameters`: the friction law at reversals and the number of singular values by
time-block cross-validation (:func:`select_model`), the scaled truncated SVD with null-space shaping
toward the priors (4.56-4.60, :class:`~rx90.model.identification.solvers.TruncatedSVDIdentifier`),
then by default the physically consistent estimate
(:class:`~rx90.model.identification.consistent.ConsistentIdentifier`), pulled toward the priors in
the directions the SVD did not keep. :func:`payload_estimate` reads the payload's mass [kg] and
centre of mass [m, link-6 frame] off link 6's identified parameters, with standard deviations from
the covariance (4.66) by first-order propagation; :func:`parameter_estimate` one named parameter
(e.g. the counterbalance's ``k_gas_scale``). :func:`estimate_candidates`: the estimators made for
closed-loop data ("wls" Gautier & Poignet's weighted least squares, "iv" IDIM-IV, "didim" the torque
output error, :mod:`~rx90.model.identification.instrumental`) and "auto", the least held-out residual of
the time blocks among them and "svd"/"consistent". No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.arm.robot import body_parameters
from rx90.model.identification.consistent import ConsistentIdentifier, constraint_layout
from rx90.model.identification.problem import build_problem, mode_label, raw_residuals
from rx90.model.identification.solvers import (ZERO_PRIOR_SCALE, RunningLeastSquares, TruncatedSVDIdentifier,
                                               choose_rank, column_scale, cross_validated_rank, link_realisability)

#: Friction at velocity reversals compared by default (thesis 3.68-3.70): (model, factor on the
#: config's LuGre bristle stiffness c0); the held-out residual of the reversal blocks decides.
PRESLIDING_CANDIDATES = (("switching", 1.0), ("arctan", 1.0), ("lugre", 0.3), ("lugre", 1.0), ("lugre", 3.0))
#: Time blocks of the cross-validation (leave one out).
CV_BLOCKS = 8
#: "svd" and "consistent" (default) as thesis 4.3; "wls" weighted by each joint's noise (Gautier &
#: Poignet 2001); "iv" IDIM-IV on the closed loop's instruments (:mod:`.instrumental`); "auto" the
#: one of these of least held-out residual of the time blocks (:func:`estimate_candidates`); "didim"
#: the closed loop's torque output error (Gautier, Janot, Vandanjon 2013)
IDENTIFY_METHODS = ("svd", "consistent", "wls", "iv", "didim", "auto")
CANDIDATE_METHODS = ("svd", "consistent", "wls", "iv", "didim")

#: What one experiment cannot tell about the payload, worded once (CLI and report print it).
PAYLOAD_NOT_IDENTIFIABLE = (
    "not identifiable from this data (m6 is grouped with link 5): set by the prior and the consistency "
    "constraints - identify a payload by a differential experiment, rx90 diagnose on a measurement with it")


def given_rank(n_singular: int, rank: int) -> int:
    """The number of singular values asked for, checked against the numerical rank (never silently capped)."""
    if not 1 <= int(n_singular) <= rank:
        raise Rx90Error(f"{n_singular} singular values asked for, but the data's numerical rank is {rank}: give 1..{rank}, "
                        "or leave it to the time blocks' cross-validation", field="--singular-values")
    return int(n_singular)


def select_model(problem, *, prior: np.ndarray, shape_toward: np.ndarray | None, n_singular: int | None,
                 zero_scale=ZERO_PRIOR_SCALE) -> tuple[tuple, int, list[dict]]:
    """The friction mode at reversals and the number of singular values, from the held-out residual.

    Per mode: the time-block cross-validation (:func:`~rx90.model.identification.solvers.cross_validated_rank`)
    gives the held-out residual against r; r is the smallest within 1 % of the best
    (:func:`~rx90.model.identification.solvers.choose_rank`) unless ``n_singular`` is given. The modes are
    compared by the held-out residual of the blocks that contain reversals (all blocks if none do).
    Returns (mode, r, the comparison rows).
    """
    rows = []
    reversal = np.asarray(problem.reversal_blocks, bool)
    if not reversal.any():
        reversal[:] = True
    for mode in problem.modes:
        errors, rank = cross_validated_rank(problem.blocks[mode], prior=prior, shape_toward=shape_toward, zero_scale=zero_scale,
                                            always=problem.measured.get(mode))
        r = choose_rank(errors) if n_singular is None else given_rank(n_singular, errors.shape[1])
        total = problem.combined(mode, measured=False).total_sum_of_squares
        rows.append({"presliding": mode_label(mode), "model": mode[0], "stiffness_factor": mode[1], "n_singular": int(r),
                     "rank": int(rank), "held_out_relative": float(np.sqrt(errors[:, r - 1].sum() / total)),
                     "held_out_reversal_blocks": float(errors[reversal, r - 1].sum()),
                     "cv_errors": errors.sum(axis=0).tolist()})
    best = int(np.argmin([row["held_out_reversal_blocks"] for row in rows]))
    return problem.modes[best], rows[best]["n_singular"], rows


def consistent_estimate(robot, combined, ident: TruncatedSVDIdentifier, target) -> tuple[np.ndarray, dict]:
    """The consistent estimate on the accumulated problem, pulled toward the prior in the directions
    the truncated SVD did not keep (its V2, scaled): the consistent form of (4.56)-(4.60); with the
    robot's ``prior_uncertainty`` also a Gaussian prior on every link and rotor parameter
    (:attr:`rx90.model.arm.robot.Robot.prior_std`), weighed against the SVD's residual (4.65)."""
    layout = constraint_layout(robot.parameter_names, robot.parameter_groups)
    prior = robot.p_prior if target is None else target
    fit = ConsistentIdentifier().fit(combined.R, combined.z, prior=prior, column_scale=ident.column_scale_,
                                     null_basis=ident.V_[:, ident.n_singular_:], residual_offset=combined.residual_offset,
                                     n_rows=combined.n_rows, names=robot.parameter_names, prior_std=robot.prior_std,
                                     noise_std=ident.residual_std_, **layout.fit_kwargs())
    return fit.parameters_, {"status": fit.status_, "solve_time_s": fit.solve_time_s_,
                             "gaussian_prior": robot.config.prior_uncertainty is not None,
                             "active_constraints": list(fit.active_constraints_), "prior_decided": list(fit.prior_decided_),
                             "link_min_eigenvalues": [float(v) for v in fit.link_min_eigenvalues_]}


@dataclass
class Identification:
    """One solve: the chosen friction mode and rank, the SVD identifier (its covariance, V, g), the
    parameters (consistent or SVD), the cross-validation rows and the consistent solve's report."""

    mode: tuple[str, float]
    n_singular: int
    comparison: list[dict]
    svd: TruncatedSVDIdentifier
    parameters: np.ndarray
    method: str
    consistency: dict | None = None
    combined: object = field(default=None, repr=False)
    #: "wls", "iv", "auto": every estimator computed, its held-out residual and how it was made
    candidates: list[dict] | None = None


def identify_parameters(robot, problem, *, target: np.ndarray | None = None, n_singular: int | None = None,
                        threshold: float = 10.0, method: str = "consistent", progress=None) -> Identification:
    """Solve an accumulated :class:`~rx90.model.identification.problem.Problem` for ``robot``'s parameters.

    Mode and r by :func:`select_model` (``n_singular`` overrides r); the scaled truncated SVD with the
    null space shaped toward ``target`` (default the priors ``robot.p_prior``; thesis 4.56-4.60);
    ``method`` "consistent" then solves the same problem with every link physically consistent
    (:func:`consistent_estimate`), "svd" keeps the SVD's estimate. ``threshold``: the thesis's 10 s
    rule, kept on the SVD identifier for the report.
    """
    if progress:
        progress("choosing the friction at reversals and the rank by cross-validation")
    mode, r, comparison = select_model(problem, prior=robot.p_prior, shape_toward=target, n_singular=n_singular,
                                       zero_scale=robot.zero_prior_scale)
    if progress:
        progress(f"solving (scaled truncated SVD, r = {r}, {mode_label(mode)})")
    combined = problem.combined(mode)
    ident = TruncatedSVDIdentifier(n_singular=r, threshold=threshold).fit_problem(
        combined, prior=robot.p_prior, shape_toward=target, zero_scale=robot.zero_prior_scale)
    p, consistency = ident.parameters_, None
    if method == "consistent":
        if progress:
            progress("solving with physical consistency (cvxpy + Clarabel)")
        p, consistency = consistent_estimate(robot, combined, ident, target)
    return Identification(mode, int(ident.n_singular_), comparison, ident, np.asarray(p, float), method, consistency, combined)


@dataclass(frozen=True)
class PayloadEstimate:
    """The payload read off link 6's parameters: mass [kg], centre of mass [m, link-6 frame], their
    standard deviations (NaN where the covariance does not say), and the prior's values."""

    mass: float
    mass_std: float
    com: tuple[float, float, float]
    com_std: tuple[float, float, float]
    mass_prior: float
    com_prior: tuple[float, float, float]
    identifiable: bool

    def as_dict(self) -> dict:
        def f(v):
            return None if not np.isfinite(v) else float(v)
        return {"mass_kg": f(self.mass), "mass_std_kg": f(self.mass_std), "com_m": [f(v) for v in self.com],
                "com_std_m": [f(v) for v in self.com_std], "mass_prior_kg": float(self.mass_prior),
                "com_prior_m": [float(v) for v in self.com_prior], "identifiable": bool(self.identifiable)}


def payload_estimate(robot, p: np.ndarray, covariance: np.ndarray, identifiable: np.ndarray) -> PayloadEstimate | None:
    """The payload of ``robot.config.tool.payload`` as identified in ``p`` (None without a payload).

    Link 6's parameters are the link's own (the config's CAD body, held fixed) plus the payload's
    (:class:`~rx90.model.arm.robot.Robot` adds them): m_P = m6 - m_L6, h_P = ms6 - m_L6 c_L6,
    c_P = h_P / m_P. Standard deviations by first-order propagation of the covariance (4.66) of
    (m6, msx6, msy6, msz6): dc_P/dm6 = -h_P / m_P², dc_P/dms6 = 1 / m_P. ``identifiable``: m6 lies
    in the kept singular directions (it does not for a revolute joint 6 in one experiment: m6
    is grouped with link 5, thesis 4.29).
    """
    payload = robot.config.tool.payload
    if payload is None:
        return None
    names = list(robot.parameter_names)
    index = [names.index(n) for n in ("m6", "msx6", "msy6", "msz6")]
    own = body_parameters(robot.config.links[5])
    p = np.asarray(p, float)
    mass = float(p[index[0]] - own[0])
    h = p[index[1:]] - own[1:4]
    cov = np.asarray(covariance, float)[np.ix_(index, index)]
    mass_std = float(np.sqrt(max(cov[0, 0], 0.0)))
    if mass > 0:
        com = h / mass
        jac = np.zeros((3, 4))
        jac[:, 0] = -h / mass**2
        jac[:, 1:] = np.eye(3) / mass
        com_std = np.sqrt(np.maximum(np.diag(jac @ cov @ jac.T), 0.0))
    else:
        com, com_std = np.full(3, np.nan), np.full(3, np.nan)
    return PayloadEstimate(mass, mass_std, tuple(float(v) for v in com), tuple(float(v) for v in com_std),
                           float(payload.mass), tuple(float(v) for v in payload.com), bool(np.asarray(identifiable)[index[0]]))


def parameter_estimate(names, p: np.ndarray, covariance: np.ndarray, prior: np.ndarray, name: str) -> dict | None:
    """{value, std, prior} of the parameter ``name`` (None when the model has none), std from the
    covariance's diagonal (4.66)."""
    names = list(names)
    if name not in names:
        return None
    k = names.index(name)
    var = float(np.asarray(covariance, float)[k, k])
    return {"value": float(p[k]), "std": float(np.sqrt(var)) if np.isfinite(var) and var >= 0 else None,
            "prior": float(prior[k])}


@dataclass
class IdentificationReport:
    """:func:`identify_records`'s result: the solve, the problem, the residuals per joint (filtered
    rows and raw rate), the noise estimate and the 10 s rule's r, each link's realisability, the
    payload (:func:`payload_estimate`), the spring parameters and the measured friction magnitudes."""

    solution: Identification
    problem: object
    joints: list[dict]
    joints_raw: list[dict]
    noise_std_scaled: float | None
    n_singular_noise_rule: int | None
    realisability: list
    payload: PayloadEstimate | None
    spring: dict
    measured_friction: dict | None


def identify_records(robot, records, modes, *, friction_std: np.ndarray | None = None, target: np.ndarray | None = None,
                     n_singular: int | None = None, threshold: float = 10.0, method: str = "consistent",
                     row_scaling: str = "max_joint_torque", n_time_blocks: int = CV_BLOCKS, iv_controller: dict | None = None,
                     progress=None) -> IdentificationReport:
    """Identify ``robot``'s parameters from ``records`` (:class:`~rx90.model.identification.problem.Record`).

    ``modes``: the candidate friction laws at reversals; ``friction_std`` (per linear friction
    parameter, NaN where unknown): the Stribeck fit's standard errors, whose magnitudes
    (``robot.friction.linear_values``) join the torque rows as measured values
    (:meth:`~rx90.model.identification.problem.Problem.add_measured_values`); ``row_scaling``
    (:func:`~rx90.model.identification.problem.row_scaling_of`); ``method`` "wls", "iv", "auto":
    :func:`estimate_candidates` (``iv_controller``: the controller overrides IV's closed loop runs with,
    e.g. a fitted cabinet); the rest as :func:`identify_parameters`.
    """
    if progress:
        progress(f"building the filtered regressor ({', '.join(mode_label(m) for m in modes)} friction at reversals)")
    problem = build_problem(robot, records, modes, n_time_blocks=n_time_blocks, progress=progress, row_scaling=row_scaling)
    measured = None
    if friction_std is not None and np.any(np.isfinite(friction_std)):
        n_rigid = robot.n_parameters - friction_std.size
        known = np.flatnonzero(np.isfinite(friction_std))
        values = robot.friction.linear_values
        problem.add_measured_values(n_rigid + known, values[known], friction_std[known], prior=robot.p_prior,
                                    zero_scale=robot.zero_prior_scale)
        measured = {robot.parameter_names[n_rigid + i]: {"value": float(values[i]), "std": float(friction_std[i])}
                    for i in known}
    if method not in IDENTIFY_METHODS:
        raise Rx90Error(f"method must be one of {list(IDENTIFY_METHODS)}, got {method!r}", field="--method")
    if method in ("svd", "consistent"):
        solution = identify_parameters(robot, problem, target=target, n_singular=n_singular, threshold=threshold,
                                       method=method, progress=progress)
    else:
        solution = estimate_candidates(robot, records, problem, method, friction_std=friction_std, target=target,
                                       n_singular=n_singular, threshold=threshold, n_time_blocks=n_time_blocks,
                                       iv_controller=iv_controller, progress=progress)
    mode, ident, p = solution.mode, solution.svd, solution.parameters
    noise = None if problem.noise_variance_scaled is None else float(np.sqrt(problem.noise_variance_scaled / solution.combined.n_rows))
    rule_r = None if noise is None else int(np.sum(ident.singular_values_[: ident.rank_] >= threshold * noise))
    n_links = len(robot.config.links)
    names = list(robot.parameter_names)
    return IdentificationReport(
        solution, problem, problem.joint_residuals(mode, p), raw_residuals(robot, records, mode, p), noise, rule_r,
        [link_realisability(p[10 * k : 10 * k + 10], k + 1) for k in range(n_links)],
        payload_estimate(robot, p, ident.covariance_, ident.identifiable_),
        {name: parameter_estimate(names, p, ident.covariance_, robot.p_prior, name)
         for name, group in zip(names, robot.parameter_groups) if group == "spring"},
        measured)


def _add_measured(robot, problem, friction_std) -> None:
    """friction/1's magnitudes as weighted rows (as :func:`identify_records`), on a rebuilt problem."""
    if friction_std is not None and np.any(np.isfinite(friction_std)):
        n_rigid = robot.n_parameters - friction_std.size
        known = np.flatnonzero(np.isfinite(friction_std))
        problem.add_measured_values(n_rigid + known, robot.friction.linear_values[known], friction_std[known],
                                    prior=robot.p_prior, zero_scale=robot.zero_prior_scale)


def _train(problem, mode, leave_out: int) -> RunningLeastSquares:
    """The time blocks of ``mode`` but ``leave_out`` (and the measured values, never held out)."""
    out = problem.measured[mode].merge(RunningLeastSquares(len(problem.names))) if mode in problem.measured \
        else RunningLeastSquares(len(problem.names))
    for j, block in enumerate(problem.blocks[mode]):
        if j != leave_out:
            out = out.merge(block)
    return out


def held_out_of(problem, mode, solve) -> float:
    """sqrt(sum_k ||rows of block k - their prediction by solve(training problem without k)||² / ||b||²):
    the time-block cross-validation's figure of an estimator (row-scaled units of ``problem``)."""
    total = problem.combined(mode, measured=False).total_sum_of_squares
    return float(np.sqrt(sum(block.residual(solve(_train(problem, mode, k), k)) for k, block in enumerate(problem.blocks[mode]))
                         / total))


def weighted_problem(robot, records, problem, mode, p: np.ndarray, *, friction_std=None, n_time_blocks: int = CV_BLOCKS):
    """The problem of ``mode`` with the rows of joint j weighted by 1/σ_j [1/N·m], σ_j the rms residual
    of ``p`` (least squares) on joint j's filtered rows: each joint's noise (model error included)
    enters with unit variance (Gautier & Poignet 2001, weighted least squares). Returns (problem, σ)."""
    sigma = np.array([row["rms_residual"] for row in problem.joint_residuals(mode, p)])
    limits = np.asarray(robot.max_joint_torque, float)
    sigma = np.where(sigma > 1e-9 * limits, sigma, 1e-9 * limits)
    weighted = build_problem(robot, records, [mode], n_time_blocks=n_time_blocks, row_scaling=1.0 / sigma)
    _add_measured(robot, weighted, friction_std)
    return weighted, sigma


def estimate_candidates(robot, records, problem, method: str, *, friction_std=None, target=None, n_singular=None,
                        threshold: float = 10.0, n_time_blocks: int = CV_BLOCKS, iv_controller: dict | None = None,
                        progress=None) -> Identification:
    """"wls", "iv", "didim" or "auto" (then all of :data:`CANDIDATE_METHODS`) on ``problem``: the friction mode and the
    least-squares rank by :func:`select_model`; each estimator's held-out residual (:func:`held_out_of`,
    on the least-squares problem's rows, the same figure for all) is listed in ``candidates``; "auto"
    returns the estimator of least held-out residual.

    "wls": :func:`weighted_problem`, its rank by its own cross-validation, the scaled truncated SVD.
    "iv": IDIM-IV (:func:`rx90.model.identification.instrumental.identify_iv`) from the least-squares
    estimate with its rank; its covariance and identifiability are least squares' (the ``svd`` field).
    "didim": the same iteration on the torque output error (``output_error=True``).
    "consistent": its held-out figure solves the consistent estimate once per time block.
    """
    from rx90.model.identification.instrumental import identify_iv

    ls = identify_parameters(robot, problem, target=target, n_singular=n_singular, threshold=threshold, method="svd",
                             progress=progress)
    mode, r = ls.mode, ls.n_singular
    prior = robot.p_prior
    wanted = CANDIDATE_METHODS if method == "auto" else (method,)
    row = next(row for row in ls.comparison if row["presliding"] == mode_label(mode))
    candidates = [{"method": "svd", "held_out_relative": row["held_out_relative"], "n_singular": r}]
    results = {"svd": (ls.parameters, ls.svd, None)}

    def svd_solver(rank):
        return lambda train, k: TruncatedSVDIdentifier(n_singular=min(rank, train.n_parameters)).fit_problem(
            train, prior=prior, shape_toward=target, zero_scale=robot.zero_prior_scale).parameters_

    if "consistent" in wanted:
        if progress:
            progress("consistent estimate and its held-out residual (one solve per time block)")
        p_c, consistency = consistent_estimate(robot, ls.combined, ls.svd, target)

        def consistent_solver(train, k):
            ident = TruncatedSVDIdentifier(n_singular=r).fit_problem(train, prior=prior, shape_toward=target,
                                                                     zero_scale=robot.zero_prior_scale)
            return consistent_estimate(robot, train, ident, target)[0]
        candidates.append({"method": "consistent", "held_out_relative": held_out_of(problem, mode, consistent_solver),
                           "n_singular": r})
        results["consistent"] = (p_c, ls.svd, consistency)
    if "wls" in wanted:
        if progress:
            progress("weighted least squares: each joint's rows by 1/sigma_j of the least-squares residual")
        weighted, sigma = weighted_problem(robot, records, problem, mode, ls.parameters, friction_std=friction_std,
                                           n_time_blocks=n_time_blocks)
        errors, _ = cross_validated_rank(weighted.blocks[mode], prior=prior, shape_toward=target,
                                         zero_scale=robot.zero_prior_scale, always=weighted.measured.get(mode))
        r_w = choose_rank(errors) if n_singular is None else given_rank(n_singular, errors.shape[1])
        ident_w = TruncatedSVDIdentifier(n_singular=r_w, threshold=threshold).fit_problem(
            weighted.combined(mode), prior=prior, shape_toward=target, zero_scale=robot.zero_prior_scale)
        solve_w = svd_solver(r_w)
        figure = float(np.sqrt(sum(block.residual(solve_w(_train(weighted, mode, k), k))
                                   for k, block in enumerate(problem.blocks[mode]))
                               / problem.combined(mode, measured=False).total_sum_of_squares))
        candidates.append({"method": "wls", "held_out_relative": figure, "n_singular": int(r_w),
                           "sigma_joint_nm": sigma.tolist()})
        results["wls"] = (ident_w.parameters_, ident_w, None)
    for name in ("iv", "didim"):
        if name not in wanted:
            continue
        if any(rec.q_ref is None for rec in records):
            if method == name:
                raise Rx90Error(f"--method {name} needs the controller's reference qr1..qr6 in every measurement "
                                "(and no --window)", field="qr1")
            candidates.append({"method": name, "held_out_relative": None, "skipped": "no reference qr1..6"})
            continue
        iv = identify_iv(robot, records, problem, mode, ls.parameters, n_singular=r, target=target,
                         n_time_blocks=n_time_blocks, controller=iv_controller, output_error=name == "didim",
                         progress=progress)
        total = problem.combined(mode, measured=False).total_sum_of_squares
        candidates.append({"method": name, "held_out_relative": float(np.sqrt(iv.held_out.sum() / total)),
                           "n_singular": r, "iterations": iv.iterations, "converged": iv.converged})
        results[name] = (iv.parameters, ls.svd, None)
    scored = [c for c in candidates if c.get("held_out_relative") is not None and c["method"] in wanted]
    chosen = min(scored, key=lambda c: c["held_out_relative"])["method"] if method == "auto" else method
    for c in candidates:
        c["chosen"] = c["method"] == chosen
    p, ident, consistency = results[chosen]
    return Identification(mode, int(ident.n_singular_), ls.comparison, ident, np.asarray(p, float), chosen, consistency,
                          ls.combined, candidates)
