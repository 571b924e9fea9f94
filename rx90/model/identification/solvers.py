"""Parameter identification by scaled, truncated SVD with null-space shaping (thesis 4.3).

The linear least-squares problem A p = b (4.35) with A the regressor of the robot (4.29), b the
measured joint-side motor torques, is scaled by rows with the maximum joint torques (4.67, 4.68)
and by columns with the prior values (4.69-4.73, zeros replaced by a small value), decomposed
A = U S V^T (4.40), and solved with the r largest singular values (4.54, truncated SVD), r chosen
by the thesis's rule: sigma_i at least ``threshold`` (10) times the residual standard deviation
s (4.65, 4.66; a 10 % relative error on each essential parameter). The null space (the columns of
V beyond r) is shaped toward the priors, or toward another identified model (4.58-4.60).

Fitted in scikit-learn's shape: ``TruncatedSVDIdentifier(...).fit(A, b, ...)`` sets attributes
ending in ``_``.

Public API: ``TruncatedSVDIdentifier``, ``FittedParameters``, ``scaled_problem``, ``structural_rank``,
``link_realisability``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rx90.errors import Rx90Error

from rx90.model.arm.robot import ZERO_PRIOR_SCALE  # thesis 4.73: zero priors are replaced by 1e-3


def column_scale(prior: np.ndarray, zero_replacement: float = ZERO_PRIOR_SCALE) -> np.ndarray:
    """Diagonal of H^(P) (4.73): |prior|, zeros (and tiny values) replaced by ``zero_replacement``
    (a number, or one per parameter: :attr:`rx90.model.arm.robot.Robot.zero_prior_scale`)."""
    h = np.abs(np.asarray(prior, float))
    return np.where(h > zero_replacement, h, zero_replacement)


def scaled_problem(A: np.ndarray, b: np.ndarray, row_scale: np.ndarray, col_scale: np.ndarray):
    """L A H and L b of (4.67)-(4.71); ``row_scale`` per row (1/T_max of its joint)."""
    row_scale = np.asarray(row_scale, float)
    return A * row_scale[:, None] * col_scale[None, :], b * row_scale


def structural_rank(singular_values: np.ndarray, rtol: float = 1e-9) -> int:
    """Numerical rank: singular values above ``rtol`` times the largest (thesis fig 4.3 uses 1e-8 absolute)."""
    s = np.asarray(singular_values)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


@dataclass(frozen=True)
class LinkRealisability:
    """Physical realisability of one link's ten inertial parameters."""

    link: int
    mass: float
    principal_inertias: np.ndarray
    realisable: bool
    reason: str


def link_realisability(p_link: np.ndarray, link: int) -> LinkRealisability:
    """Positive mass, positive-definite inertia about the centre of mass obeying the triangle inequality.

    ``p_link`` = [m, msx, msy, msz, Jxx, Jyy, Jzz, Jxy, Jxz, Jyz] (inertia about the link origin).
    """
    m = float(p_link[0])
    J = np.array([[p_link[4], p_link[7], p_link[8]], [p_link[7], p_link[5], p_link[9]], [p_link[8], p_link[9], p_link[6]]])
    if m == 0.0 and np.allclose(p_link[1:4], 0.0):  # a massless body (PUMA link 1): rotational inertia only
        eig = np.sort(np.linalg.eigvalsh(J))
        ok = eig[0] >= 0.0 and eig[0] + eig[1] >= eig[2] * (1 - 1e-9)
        return LinkRealisability(link, m, eig, bool(ok), "" if ok else "massless body with an impossible rotational inertia")
    if m <= 0.0:
        return LinkRealisability(link, m, np.full(3, np.nan), False, f"mass {m:.4g} kg is not positive")
    c = np.asarray(p_link[1:4], float) / m
    J_com = J - m * (c @ c * np.eye(3) - np.outer(c, c))
    eig = np.sort(np.linalg.eigvalsh(J_com))
    if eig[0] <= 0.0:
        return LinkRealisability(link, m, eig, False, f"inertia about the centre of mass is not positive definite (smallest {eig[0]:.3g} kg·m²)")
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        return LinkRealisability(link, m, eig, False, "principal inertias violate the triangle inequality")
    return LinkRealisability(link, m, eig, True, "")


class FittedParameters:
    """Mixin of the identifiers: a fitted ``parameters_`` vector (SI) and ``predict(A)`` = A p."""

    def _check(self) -> None:
        if not hasattr(self, "parameters_"):
            raise Rx90Error("the identifier is not fitted yet; call fit first")

    def predict(self, A: np.ndarray) -> np.ndarray:
        """Torques A p [N·m, or the row-scaled units of A] for the identified parameters."""
        self._check()
        A = np.asarray(A, float)
        if A.ndim != 2 or A.shape[1] != self.parameters_.size:
            raise Rx90Error(f"regressor has shape {A.shape}, expected (rows, {self.parameters_.size})", field="A")
        return A @ self.parameters_


class TruncatedSVDIdentifier(FittedParameters):
    """Scaled truncated-SVD least squares with null-space shaping, thesis (4.40)-(4.73).

    Parameters
    ----------
    n_singular:
        Number r of singular values to use; ``None`` chooses it by the thesis's rule.
    threshold:
        The rule: keep sigma_i >= ``threshold`` * s, s the residual standard deviation (4.65) of
        the full-rank estimate (10: a 10 % relative error per essential parameter, thesis 4.4.2).
    rank_rtol:
        Relative tolerance for the numerical (structural) rank.
    identifiable_tol:
        A parameter counts as identifiable when the norm of its row of the unused right singular
        vectors V2 (in the scaled space) is below this: the data, not the prior, fix its value.
    """

    def __init__(self, *, n_singular: int | None = None, threshold: float = 10.0, rank_rtol: float = 1e-9,
                 identifiable_tol: float = 0.1):
        self.n_singular = n_singular
        self.threshold = threshold
        self.rank_rtol = rank_rtol
        self.identifiable_tol = identifiable_tol

    def fit(self, A: np.ndarray, b: np.ndarray, *, row_scale: np.ndarray, prior: np.ndarray,
            shape_toward: np.ndarray | None = None) -> "TruncatedSVDIdentifier":
        """Solve for p; ``prior`` scales the columns, ``shape_toward`` (default the prior) shapes the null space."""
        A = np.asarray(A, float)
        b = np.asarray(b, float)
        prior = np.asarray(prior, float)
        if A.ndim != 2 or A.shape[0] != b.shape[0] or A.shape[1] != prior.shape[0]:
            raise Rx90Error(f"inconsistent problem: A {A.shape}, b {b.shape}, prior {prior.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise Rx90Error("the regressor or the torques contain NaN or inf", field="tau")
        problem = RunningLeastSquares(A.shape[1])
        problem.add(A * np.asarray(row_scale, float)[:, None], b * np.asarray(row_scale, float))
        return self.fit_problem(problem, prior=prior, shape_toward=shape_toward)

    def fit_problem(self, problem: "RunningLeastSquares", *, prior: np.ndarray,
                    shape_toward: np.ndarray | None = None, zero_scale=ZERO_PRIOR_SCALE) -> "TruncatedSVDIdentifier":
        """Solve the row-scaled problem held as a running QR (:class:`RunningLeastSquares`).

        The SVD of the n x n factor R H has the singular values and right singular vectors of the
        scaled regressor L A H (4.67-4.71), and g = U_R^T z its projections of the torques (4.54):
        the memory is that of R, whatever the number of samples.
        """
        prior = np.asarray(prior, float)
        if problem.n_parameters != prior.shape[0]:
            raise Rx90Error(f"inconsistent problem: {problem.n_parameters} columns, prior {prior.shape}")
        target = prior if shape_toward is None else np.asarray(shape_toward, float)
        h = column_scale(prior, zero_scale)
        U, s, Vt = np.linalg.svd(problem.R * h[None, :], full_matrices=False)
        g = U.T @ problem.z
        rank = structural_rank(s, self.rank_rtol)
        n_rows = problem.n_rows
        if n_rows <= rank:
            raise Rx90Error(f"only {n_rows} torque samples for {rank} identifiable combinations; measure longer", field="t")
        total = problem.total_sum_of_squares
        residual_sq = np.maximum(total - np.concatenate([[0.0], np.cumsum(g[:rank] ** 2)]), 0.0)  # ||rho_r||^2, r = 0..rank
        s_full = float(np.sqrt(residual_sq[rank] / (n_rows - rank)))  # (4.65)
        if self.n_singular is None:
            r = int(np.sum(s[:rank] >= self.threshold * s_full))
        else:
            r = int(self.n_singular)
            if not 0 < r <= rank:
                raise Rx90Error(f"{r} singular values asked for, but the data's numerical rank is {rank}: give 1..{rank}",
                              field="--singular-values")
        r = max(r, 1)
        V = Vt.T
        V1, V2 = V[:, :r], V[:, r:]
        alpha_E = g[:r] / s[:r]  # (4.54)
        p_bar_E = V1 @ alpha_E  # (4.57), scaled
        target_bar = target / h
        alpha_N = V2.T @ (target_bar - p_bar_E)  # (4.60)
        p_bar = p_bar_E + V2 @ alpha_N  # (4.56)
        s_r = float(np.sqrt(residual_sq[r] / (n_rows - r)))
        cov_bar = (V1 * (s_r**2 / s[:r] ** 2)) @ V1.T  # (4.66) mapped by V1
        null_share = np.linalg.norm(V2, axis=1)
        identifiable = null_share < self.identifiable_tol

        self.singular_values_ = s
        self.g_ = g
        self.rank_ = rank
        self.n_singular_ = r
        self.residual_norm_sq_ = residual_sq  # per r = 0..rank, scaled units
        self.residual_std_ = s_r
        self.residual_std_full_rank_ = s_full
        self.V_ = V
        self.column_scale_ = h
        self.parameters_ = h * p_bar
        self.parameters_essential_ = h * p_bar_E
        self.covariance_ = cov_bar * h[:, None] * h[None, :]  # SI units, (4.66) in the essential subspace
        self.std_ = np.where(identifiable, h * np.sqrt(np.maximum(np.diag(cov_bar), 0.0)), np.nan)
        self.identifiable_ = identifiable
        self.null_share_ = null_share
        self.condition_number_ = float(s[0] / s[rank - 1])
        return self



class RunningLeastSquares:
    """A least-squares problem ||A p - b||² accumulated block by block as a running QR.

    ``add(A_block, b_block)`` re-factors [R; A_block] (and [z; b_block]): R (n x n, upper
    triangular) and z = Q^T b hold everything the solution and the residual need, with
    ||A p - b||² = ||R p - z||² + ``residual_offset``; memory and time per block do not grow with
    the number of samples (issue #15: a 10-minute log at 5 kHz is 18 million torque rows). Blocks
    combine (``merge``), which the time-block cross-validation uses.
    """

    def __init__(self, n_parameters: int):
        if int(n_parameters) <= 0:
            raise Rx90Error(f"the number of parameters must be positive, got {n_parameters}", field="n_parameters")
        self.n_parameters = int(n_parameters)
        self._R = np.zeros((0, self.n_parameters))
        self._z = np.zeros(0)
        self.residual_offset = 0.0
        self.n_rows = 0

    @property
    def R(self) -> np.ndarray:
        """Square (n, n) upper-triangular factor, R^T R = A^T A (zero rows while fewer than n rows)."""
        R = np.zeros((self.n_parameters, self.n_parameters))
        R[: self._R.shape[0]] = self._R
        return R

    @property
    def z(self) -> np.ndarray:
        """Q^T b, (n,), zero-padded like ``R``."""
        z = np.zeros(self.n_parameters)
        z[: self._z.shape[0]] = self._z
        return z

    def add(self, A: np.ndarray, b: np.ndarray) -> "RunningLeastSquares":
        A = np.asarray(A, float)
        b = np.asarray(b, float)
        if A.ndim != 2 or A.shape[1] != self.n_parameters:
            raise Rx90Error(f"regressor block has shape {A.shape}, expected (rows, {self.n_parameters})", field="A")
        if b.shape != (A.shape[0],):
            raise Rx90Error(f"torque block has shape {b.shape}, expected ({A.shape[0]},) like the regressor block", field="b")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise Rx90Error("the regressor or the torques contain NaN or inf", field="tau")
        if A.shape[0] == 0:
            return self
        stacked = np.vstack([self._R, A])
        rhs = np.concatenate([self._z, b])
        Q, R = np.linalg.qr(stacked, mode="reduced")
        z = Q.T @ rhs
        outside = rhs - Q @ z  # the part of the torques no parameter vector reaches
        self.residual_offset += float(outside @ outside)
        self._R, self._z = R, z
        self.n_rows += A.shape[0]
        return self

    def merge(self, other: "RunningLeastSquares") -> "RunningLeastSquares":
        """This problem with ``other``'s rows added (both unchanged)."""
        out = RunningLeastSquares(self.n_parameters)
        out._R, out._z, out.residual_offset, out.n_rows = self._R.copy(), self._z.copy(), self.residual_offset, self.n_rows
        out.add(other._R, other._z)
        out.residual_offset += other.residual_offset
        out.n_rows = self.n_rows + other.n_rows
        return out

    @property
    def total_sum_of_squares(self) -> float:
        """||b||²."""
        return float(self._z @ self._z + self.residual_offset)

    def residual(self, p: np.ndarray) -> float:
        """||A p - b||² for parameters p (n,) or each column of p (n, k)."""
        d = self._R @ p - (self._z if np.ndim(p) == 1 else self._z[:, None])
        return np.sum(d * d, axis=0) + self.residual_offset


def truncated_solutions(s: np.ndarray, Vt: np.ndarray, g: np.ndarray, target_bar: np.ndarray, rank: int) -> np.ndarray:
    """Scaled solutions p̄(r) for r = 1..rank at once (4.54-4.60): p̄(r) = t̄ + sum_{i<r} v_i (g_i/s_i - v_i·t̄).

    Columns r-1 of the (n, rank) result; ``target_bar`` the null-space target in scaled units.
    """
    V = Vt[:rank].T
    steps = V * (g[:rank] / s[:rank] - V.T @ target_bar)[None, :]
    return target_bar[:, None] + np.cumsum(steps, axis=1)


def cross_validated_rank(blocks: list[RunningLeastSquares], *, prior: np.ndarray, shape_toward: np.ndarray | None = None,
                         rank_rtol: float = 1e-9, zero_scale=ZERO_PRIOR_SCALE,
                         always: RunningLeastSquares | None = None) -> tuple[np.ndarray, int]:
    """Held-out residual of time blocks against the number r of singular values kept.

    Leave one block out: solve the truncated SVD with null-space shaping on the others for every r,
    and take the squared residual each solution leaves on the held-out block (row-scaled units).
    ``always``: rows in every fold's training set and never held out (measured parameter values,
    :meth:`rx90.model.identification.problem.Problem.add_measured_values`).
    Returns (errors (n_blocks, r_max) with errors[k, r - 1] the residual on block k with r singular
    values, r_max the smallest fold rank; the numerical rank of the whole problem).
    """
    if len(blocks) < 2:
        raise Rx90Error("the cross-validation needs at least two time blocks; measure longer", field="t")
    prior = np.asarray(prior, float)
    target = prior if shape_toward is None else np.asarray(shape_toward, float)
    h = column_scale(prior, zero_scale)
    folds = []
    for k, held_out in enumerate(blocks):
        train = RunningLeastSquares(prior.shape[0]) if always is None else always.merge(RunningLeastSquares(prior.shape[0]))
        for j, block in enumerate(blocks):
            if j != k:
                train = train.merge(block)
        U, s, Vt = np.linalg.svd(train.R * h[None, :], full_matrices=False)
        rank = structural_rank(s, rank_rtol)
        solutions = truncated_solutions(s, Vt, U.T @ train.z, target / h, rank) * h[:, None]
        folds.append(held_out.residual(solutions))
    r_max = min(f.size for f in folds)
    full = RunningLeastSquares(prior.shape[0]) if always is None else always.merge(RunningLeastSquares(prior.shape[0]))
    for block in blocks:
        full = full.merge(block)
    s_full = np.linalg.svd(full.R * h[None, :], compute_uv=False)
    return np.stack([f[:r_max] for f in folds]), structural_rank(s_full, rank_rtol)


def choose_rank(cv_errors: np.ndarray, tolerance: float = 0.01) -> int:
    """The smallest r whose summed held-out residual is within ``tolerance`` of the best (1-based).

    A flat minimum is common (the last singular values change little): the smallest r there keeps
    the estimate away from directions only the noise decides.
    """
    total = np.asarray(cv_errors, float).sum(axis=0)
    best = float(total.min())
    return int(np.flatnonzero(total <= best * (1.0 + tolerance))[0]) + 1
