"""Instrumental-variable identification on closed-loop data: IDIM-IV (Janot, Vandanjon, Gautier,
IEEE TCST 22(1), 2014), in the scaled, truncated form of thesis 4.3.

In closed loop the measured motion q, q̇, q̈ responds to the torque noise through the controller, so
the regressor Φ (4.29) is correlated with the noise of τ and least squares is biased. IDIM-IV takes
as instruments the regressor Z built from the *simulated* closed loop: the controller of the robot
config driving the model of the previous estimate θ_k along the measured reference q_r
(:func:`simulated_motion`, :func:`rx90.model.closed_loop.simulate`). Z is free of the measurement
noise and correlated with Φ; both pass through the same parallel filter, decimation and row scale L
(4.67) as the least-squares problem. With the scaled columns Φ̄ = L Φ H, Z̄ = L Z H (H the prior's
column scale, 4.69-4.71) and the r right singular vectors V1 of Φ̄ that least squares keeps (the
same rank, chosen by cross-validation), the estimate is

    p̄ = V1 α + V2 V2ᵀ t̄,   (V1ᵀ Z̄ᵀ Φ̄ V1) α = V1ᵀ Z̄ᵀ (L τ - Φ̄ V2 V2ᵀ t̄),   θ = H p̄

(t̄ the null-space target, the prior in scaled units, as 4.56-4.60): θ = (Zᵀ Φ)⁻¹ Zᵀ τ restricted
to the identifiable directions. With Z = Φ it is the truncated SVD's estimate exactly. Iterated
θ_{k+1} = IV(Z(θ_k)) from θ_0 = least squares until the relative change of the essential
coordinates V1ᵀ θ̄ falls below a tolerance (a fixed point; TCST 2014 reports 2-4 iterations).

The instruments' model clips friction magnitudes, motor inertias and spring parameters at 0
(:func:`instrument_model`: least squares can return a negative Coulomb level on a weakly excited
joint, and its simulated loop then runs away). A step that is not less than half the one before
switches to a damped step (β = 0.5): the KR 300's run A alternates between two estimates undamped.
DIDIM (``output_error=True``) runs the same loop on the torque output error.

Measured parameter values (friction magnitudes, :meth:`Problem.add_measured_values`) are their own
instruments. The held-out figure: per time block, the IV solve without that block (its rows'
instruments from the final iterate), scored on the block's least-squares rows.
Physics only; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.closed_loop import simulate
from rx90.model.closed_loop.trajectory import NO_TRIP_RAD, resting_pose
from rx90.model.identification.parallel_filter import filter_blocks
from rx90.model.identification.problem import BLOCK_SAMPLES, N, _presliding, time_block_edges
from rx90.model.identification.solvers import RunningLeastSquares, column_scale, structural_rank

#: periods of a periodic reference simulated; the last one is the instrument (the first absorbs the start)
SIMULATED_PERIODS = 2
#: fixed point: stop when ||Δ V1ᵀ θ̄|| / ||V1ᵀ θ̄|| falls below this
IV_TOLERANCE = 1e-3
IV_MAX_ITERATIONS = 8
#: the damped step once the plain iteration stops contracting (``relaxation=None``)
IV_DAMPED_RELAXATION = 0.5


def simulated_motion(robot, rec, controller=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈) [rad, rad/s, rad/s²] at ``rec``'s instants of the closed loop (thesis 2.3, the config's
    controller, no noise, no quantisation) of ``robot`` on the record's reference ``rec.q_ref``.

    A periodic record (one averaged period) is run over :data:`SIMULATED_PERIODS` periods from rest at
    the reference's start; the last period is returned. q̇ is the simulation's; q̈ the periodic (or
    one-sided at the ends) central difference of q̇ at the record's rate, noise-free, low-passed
    afterwards by the record's parallel filter like every regressor column. ``controller``: overrides
    of the config's controller (e.g. a cabinet fitted by ``rx90 simulate --trajectory``'s fit).
    """
    if rec.q_ref is None:
        raise Rx90Error(f"record {rec.label or '?'}: the instrumental-variable estimate needs the controller's "
                        "reference qr1..qr6 in the measurement", field="qr1")
    n = len(rec)
    dt = 1.0 / float(rec.sample_rate_hz)
    periods = SIMULATED_PERIODS if rec.periodic else 1
    q_ref = np.tile(np.asarray(rec.q_ref, float), (periods, 1))
    t_ref = np.arange(q_ref.shape[0]) * dt
    overrides = {"following_error_limit": NO_TRIP_RAD, **dict(controller or {})}
    result = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, controller=overrides, quantisation=False,
                      q0=resting_pose(robot, q_ref[0], overrides))
    if result.emergency_stop is not None:
        raise Rx90Error(f"record {rec.label or '?'}: the closed loop of the estimate stopped ({result.emergency_stop}); "
                        "its parameters cannot drive the instruments", field="qr1")
    t_out = t_ref[(periods - 1) * n:]
    q, qd = result.at("q", t_out), result.at("qd", t_out)
    if rec.periodic:
        qdd = (np.roll(qd, -1, axis=0) - np.roll(qd, 1, axis=0)) / (2.0 * dt)
    else:
        qdd = np.gradient(qd, dt, axis=0)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise Rx90Error(f"record {rec.label or '?'}: the simulated closed loop diverged", field="qr1")
    return q, qd, qdd


def instrument_model(robot, theta: np.ndarray):
    """The robot the instruments are simulated with: ``theta`` with its friction magnitudes, motor
    inertias and spring parameters clipped at 0 (a negative Coulomb or viscous level feeds energy into
    the loop and least squares can return one on a weakly excited joint: the simulated loop then
    runs away; the regressor of the estimate is unchanged, only its simulation)."""
    theta = np.asarray(theta, float).copy()
    clipped = np.array([g in ("friction", "motor", "spring") for g in robot.parameter_groups])
    theta[clipped] = np.maximum(theta[clipped], 0.0)
    return robot.with_parameters(theta)


@dataclass
class InstrumentBlocks:
    """Per time block the IV cross-products C_k = (L Z)ᵀ (L Φ) and d_k = (L Z)ᵀ L τ (unscaled columns),
    and the instruments' Gram matrix G_k = (L Z)ᵀ (L Z) (DIDIM's normal equations)."""

    cross: list[np.ndarray]
    rhs: list[np.ndarray]
    gram: list[np.ndarray]

    def total(self, leave_out: int | None = None, *, output_error: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(Σ C_k, Σ d_k) over the blocks but ``leave_out``; ``output_error``: Σ G_k for Σ C_k."""
        keep = [k for k in range(len(self.cross)) if k != leave_out]
        left = self.gram if output_error else self.cross
        return sum(left[k] for k in keep), sum(self.rhs[k] for k in keep)


def instrument_blocks(robot, records, motions, mode, row_scale: np.ndarray, n_time_blocks: int,
                      block_samples: int = BLOCK_SAMPLES) -> InstrumentBlocks:
    """The cross-products of the instruments (the regressor of ``motions``, one (q, q̇, q̈) per record)
    with the measured regressor and torques, per time block of
    :func:`~rx90.model.identification.problem.time_block_edges`, both through the record's parallel
    filter and decimation and the row scale L (4.67); friction ``mode`` at reversals for both (the
    instruments' pre-sliding state integrated along their own motion)."""
    n = robot.n_parameters
    n_rigid = n - len(robot.friction.linear_names)
    cross, rhs, gram = [], [], []
    for rec, edges, (qs, qds, qdds) in zip(records, time_block_edges(records, n_time_blocks), motions):
        sim = type(rec)(rec.t, qs, qds, qdds, rec.tau, rec.sample_rate_hz, rec.periodic, rec.filter)
        phi_m, phi_s = _presliding(robot, rec, mode), _presliding(robot, sim, mode)
        first = len(cross)
        cross += [np.zeros((n, n)) for _ in range(edges.size - 1)]
        rhs += [np.zeros(n) for _ in range(edges.size - 1)]
        gram += [np.zeros((n, n)) for _ in range(edges.size - 1)]
        kept_so_far = 0
        block = max(int(block_samples), 3 * rec.filter.margin_samples)
        for load_start, load_stop, keep_start, keep_stop in filter_blocks(len(rec), rec.filter, block):
            sl = slice(load_start, load_stop)
            local_keep = rec.filter.keep_rows(keep_stop - keep_start, keep_start)
            kept_rows = keep_start - load_start + local_keep
            rows = np.arange(kept_so_far, kept_so_far + local_keep.size)
            kept_so_far += local_keep.size
            filtered = []
            for motion, phi in (((rec.q, rec.qd, rec.qdd), phi_m), ((qs, qds, qdds), phi_s)):
                A = robot.regressor(motion[0][sl], motion[1][sl], motion[2][sl]).reshape(-1, N, n)
                A[:, :, n_rigid:] = robot.friction.linear_columns(motion[1][sl], None if phi is None else phi[sl])
                A_f = rec.filter.lowpass_rows(A.reshape(A.shape[0], -1), kept_rows).reshape(-1, N, n)
                filtered.append(A_f * row_scale[None, :, None])
            b = rec.filter.lowpass_rows(rec.tau[sl], kept_rows) * row_scale[None, :]
            A_f, Z_f = filtered
            for k in range(edges.size - 1):
                sel = (rows >= edges[k]) & (rows < edges[k + 1])
                if np.any(sel):
                    Zk = Z_f[sel].reshape(-1, n)
                    cross[first + k] += Zk.T @ A_f[sel].reshape(-1, n)
                    rhs[first + k] += Zk.T @ b[sel].reshape(-1)
                    gram[first + k] += Zk.T @ Zk
    return InstrumentBlocks(cross, rhs, gram)


def iv_solve(C: np.ndarray, d: np.ndarray, V: np.ndarray, r: int, h: np.ndarray, target: np.ndarray) -> np.ndarray:
    """θ of the scaled, truncated IV (module docstring): C = (LZ)ᵀ(LΦ), d = (LZ)ᵀ Lτ (unscaled columns),
    V the right singular vectors of L Φ H (r kept), h the column scale, ``target`` the null-space target [SI]."""
    V1, V2 = V[:, :r], V[:, r:]
    C_bar = h[:, None] * C * h[None, :]
    t_null = V2 @ (V2.T @ (target / h))
    M = V1.T @ C_bar @ V1
    if not np.all(np.isfinite(M)) or np.linalg.cond(M) > 1e12:
        raise Rx90Error("the instruments do not correlate with the kept directions of the regressor "
                        f"(condition {np.linalg.cond(M):.3g}); the closed loop of the estimate is far from the measurement",
                        field="qr1")
    alpha = np.linalg.solve(M, V1.T @ (h * d - C_bar @ t_null))
    return h * (V1 @ alpha + t_null)


@dataclass
class IVResult:
    """IDIM-IV's estimate, its iterations (relative change, scaled residual of the LS rows), the
    held-out residual per time block (row-scaled units) and whether the fixed point was reached."""

    parameters: np.ndarray
    iterations: list[dict]
    converged: bool
    held_out: np.ndarray
    blocks: InstrumentBlocks = field(repr=False)


def identify_iv(robot, records, problem, mode, p_start: np.ndarray, *, n_singular: int, target: np.ndarray | None = None,
                n_time_blocks: int = 8, tolerance: float = IV_TOLERANCE, max_iterations: int = IV_MAX_ITERATIONS,
                motion=simulated_motion, controller=None, relaxation: float | None = None, output_error: bool = False,
                progress=None) -> IVResult:
    """IDIM-IV on ``problem`` (its friction ``mode``, row scale and time blocks) from the estimate ``p_start``
    (least squares), with the rank ``n_singular`` of least squares; ``motion(robot, record)`` gives the
    instruments' motion (default :func:`simulated_motion`, the closed loop on the reference, with the
    ``controller`` overrides). ``relaxation`` β: θ_{k+1} = θ_k + β (IV(Z(θ_k)) - θ_k), 1 the plain
    iteration of TCST 2014; below 1 it damps a map that alternates (a 2-cycle: its slope near -1).
    ``None`` (default): 1 while each step is less than half the one before, then
    :data:`IV_DAMPED_RELAXATION` (the KR 300's run A alternates between two estimates undamped).

    ``output_error``: DIDIM (Gautier, Janot, Vandanjon, IEEE TCST 21(2), 2013) instead: the torque
    output error ||L τ - L τ_s(θ)||² with τ_s = Φ(q_s) θ, the simulated closed loop's inverse model,
    minimised by Gauss-Newton with the Jacobian Φ(q_s) (the closed loop's stiff position loop makes
    q_s insensitive to θ, TCST 2013 sec. III): each step the truncated least squares of τ on the
    simulated regressor, (V1ᵀ Z̄ᵀ Z̄ V1) α = V1ᵀ Z̄ᵀ (L τ - Z̄ V2 V2ᵀ t̄)."""
    adaptive = relaxation is None
    relaxation = 1.0 if adaptive else relaxation
    if not 0.0 < float(relaxation) <= 1.0:
        raise Rx90Error(f"the IV relaxation must lie in (0, 1], got {relaxation}", field="relaxation")
    prior = robot.p_prior
    target = prior if target is None else np.asarray(target, float)
    h = column_scale(prior, robot.zero_prior_scale)
    combined = problem.combined(mode)
    _, s, Vt = np.linalg.svd(combined.R * h[None, :], full_matrices=False)
    V, r = Vt.T, int(n_singular)
    if not 0 < r <= structural_rank(s):
        raise Rx90Error(f"the IV rank must be in 1..{structural_rank(s)}, got {r}", field="--singular-values")
    measured = problem.measured.get(mode)
    always = (np.zeros((robot.n_parameters,) * 2), np.zeros(robot.n_parameters)) if measured is None else \
        (measured.R.T @ measured.R, measured.R.T @ measured.z)
    total = combined.total_sum_of_squares
    theta = np.asarray(p_start, float)
    iterations = [{"iteration": 0, "relative_change": None, "relative_residual": float(np.sqrt(combined.residual(theta) / total))}]
    converged, blocks = False, None
    for k in range(1, int(max_iterations) + 1):
        if progress:
            progress(f"{'DIDIM' if output_error else 'IDIM-IV'} iteration {k}: simulating the closed loop of the estimate on the reference")
        estimate = instrument_model(robot, theta)
        motions = [motion(estimate, rec) if controller is None else motion(estimate, rec, controller) for rec in records]
        blocks = instrument_blocks(robot, records, motions, mode, problem.row_scale, n_time_blocks)
        C, d = blocks.total(output_error=output_error)
        new = theta + float(relaxation) * (iv_solve(C + always[0], d + always[1], V, r, h, target) - theta)
        essential = V[:, :r].T @ (new / h)
        change = float(np.linalg.norm(essential - V[:, :r].T @ (theta / h)) / max(np.linalg.norm(essential), 1e-300))
        theta = new
        previous = iterations[-1]["relative_change"]
        iterations.append({"iteration": k, "relative_change": change, "relaxation": float(relaxation),
                           "relative_residual": float(np.sqrt(combined.residual(theta) / total))})
        if change < tolerance:
            converged = True
            break
        if adaptive and previous is not None and change > 0.5 * previous:
            relaxation = min(relaxation, IV_DAMPED_RELAXATION)
    held_out = np.zeros(len(problem.blocks[mode]))
    for k, block in enumerate(problem.blocks[mode]):
        train = RunningLeastSquares(robot.n_parameters) if measured is None else measured.merge(RunningLeastSquares(robot.n_parameters))
        for j, other in enumerate(problem.blocks[mode]):
            if j != k:
                train = train.merge(other)
        _, s_k, Vt_k = np.linalg.svd(train.R * h[None, :], full_matrices=False)
        C, d = blocks.total(leave_out=k, output_error=output_error)
        held_out[k] = block.residual(iv_solve(C + always[0], d + always[1], Vt_k.T, min(r, structural_rank(s_k)), h, target))
    return IVResult(theta, iterations, converged, held_out, blocks)
