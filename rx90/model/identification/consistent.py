"""Physically consistent identification: least squares under pseudo-inertia LMIs, pulled toward priors.

The companion of the scaled truncated SVD (:mod:`rx90.model.identification.solvers`, thesis 4.3). The same
row-scaled least-squares problem ||A p - b||² (4.35, 4.67-4.68) is solved, but over the set of
physically consistent parameter vectors only:

- each link's pseudo-inertia (Wensing, Kim & Slotine 2017)
  ``P = [[Σ, h], [hᵀ, m]] ⪰ margin·D²``, ``Σ = ½ tr(I)·1 - I`` the second moment of the mass
  about the link origin, I the 3x3 inertia about the origin [kg·m²], h = (msx, msy, msz) [kg·m],
  m [kg]; D a per-link scale (see :func:`pseudo_inertia_scale`). P ≻ 0 is equivalent to a
  positive mass and an inertia about the centre of mass that is positive definite and obeys the
  strict triangle inequality, i.e. what :func:`rx90.model.identification.solvers.link_realisability` and
  Pinocchio require. A link whose prior mass is zero (PUMA 560 link 1) stays massless: m = 0 and
  h = 0 are imposed and only Σ ⪰ margin·D² is kept.
- motor inertias, the viscous and Coulomb/asperity friction magnitudes and the spring stiffness are
  non-negative (``nonnegative``); a Coulomb level written signed for q̇ < 0 (``T_c_neg``) is
  non-positive (``nonpositive``).

Priors (the consistent form of the thesis's null-space shaping, 4.56-4.60): in the column-scaled
variables p̄ = p / H^(P) (4.69-4.73) the objective is

    ||R_s p̄ - z||² + w ||Nᵀ(p̄ - p̄_prior)||² + ε ||p̄ - p̄_prior||² + Σ_i (s (p_i - p_prior,i) / σ_i)²,   R_s = R H^(P),

p̄_prior the prior made consistent (:func:`consistent_prior`; unchanged when it already is), N the orthonormal directions the data cannot see (the right singular vectors the truncated SVD did
not keep), w = ``prior_weight`` · σ_r², σ_r the smallest singular value of R_s that the data
determine, and ε = ``ridge`` · σ_r² a tiny ridge that makes the problem strictly convex. With the
default ``prior_weight`` = 1 a pulled direction is, in a Bayesian reading, given a prior as precise
as the least precise direction the data fix: the data decide a direction exactly when their
curvature σ_i² exceeds the prior's, the smooth form of the thesis's cut (4.65-4.66). In the
directions the data see, only ε acts, so a well-excited problem whose least-squares solution is
already consistent returns that solution (to ``ridge``·(σ_r/σ_i)² relative).

The last term (``prior_std`` σ_i per parameter, the robot's :class:`rx90.config.PriorUncertainty`;
absent by default) is a Gaussian prior in every direction: with s the residual standard deviation of
the row-scaled torques (4.65), the objective is s² times the negative log posterior of
p ~ N(p_prior, diag σ²), the maximum a posteriori estimate (Ting, Mistry, Peters, Schaal & Nakanishi,
A Bayesian approach to nonlinear parameter identification for rigid body dynamics, RSS 2006). Beyond
the thesis: the null-space pull acts only where the data are blind, but a direction they see weakly
is kept and can carry a bias. On the RX90B a rotor and its link share one grouped inertia about a
vertical or otherwise uncoupled axis (ZZ1 + n1² Jm1): the data fix the sum, and with the rotor's
column far larger in the scaled space, a weak kept direction set the split: on two of 24 virtual
robots the rotors of joints 1 and 2 came out at 0.45-0.76 of the truth and the links about those
axes 1.2-1.3x heavy, which makes the tap test's stiffness as much too high. A prior as loose as a CAD
model's and a motor data sheet's errors puts the split where they say, at the same validation residual.

The data enter through a square factor (R, z) with ||A p - b||² = ||R p - z||² + residual_offset
(e.g. accumulated in blocks by :class:`RunningLeastSquares`): the cost never depends on the
record length. The problem is solved by cvxpy with Clarabel, written around the regularised
unconstrained minimiser p̄_c (closed form): the objective is ||G(p̄ - p̄_c)||²/σ_r² + const exactly
(G the n x n triangular factor of the Hessian), zero at p̄_c and of unit curvature or more in every
direction, so that the solver's absolute tolerance resolves even the weakest direction.

Fitted in scikit-learn's shape: ``ConsistentIdentifier(...).fit(R, z, ...)`` sets attributes
ending in ``_``.

Public API: ``ConsistentIdentifier``, ``RunningLeastSquares``, ``ConstraintLayout``,
``constraint_layout``, ``consistent_prior``, ``pseudo_inertia``, ``pseudo_inertia_scale``.
"""

from __future__ import annotations

import re
import time
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.identification.solvers import RunningLeastSquares, FittedParameters, link_realisability, structural_rank

LINK_SIZE = 10  # m, msx, msy, msz, Jxx, Jyy, Jzz, Jxy, Jxz, Jyz (thesis 4.20)

# Parameter-name stems (before the joint/model suffix) whose sign physics fixes, thesis (4.25)-(4.28):
# motor inertias, spring stiffness, Coulomb/asperity levels and viscous magnitudes.
_NONNEGATIVE_STEMS = ("Jm", "k_c", "T_aBL", "T_c", "T_c_pos", "c_v", "T_vl")
_NONPOSITIVE_STEMS = ("T_c_neg",)  # the Coulomb level for q̇ < 0, written signed (ClassicFriction)


def _stem(name: str) -> str:
    """``T_aBL_5(a)`` -> ``T_aBL``, ``Jm3`` -> ``Jm``, ``c_v_1`` -> ``c_v``, ``k_c`` -> ``k_c``."""
    name = re.sub(r"\(.*\)$", "", name)
    name = re.sub(r"_\d+$", "", name)
    return re.sub(r"(?<=[A-Za-z])\d+$", "", name)


@dataclass(frozen=True)
class ConstraintLayout:
    """Where the constraints act: one slice of ten per link, signed indices (DESIGN.md order)."""

    link_slices: tuple[slice, ...]
    nonnegative: tuple[int, ...]
    nonpositive: tuple[int, ...] = ()

    def fit_kwargs(self) -> dict:
        """The keyword arguments of :meth:`ConsistentIdentifier.fit` this layout fixes."""
        return {"link_slices": list(self.link_slices), "nonnegative": list(self.nonnegative),
                "nonpositive": list(self.nonpositive)}


def constraint_layout(names: Sequence[str], groups: Sequence[str]) -> ConstraintLayout:
    """The default constraints from ``robot.parameter_names`` and ``robot.parameter_groups``.

    Links: each run of ten consecutive ``link`` entries. Non-negative: every ``motor`` entry
    (rotor inertias Jm, 4.25a), the spring stiffness ``k_c`` (4.22) and the friction magnitudes
    whose stem is a Coulomb/asperity level or a viscous magnitude (``T_c``, ``T_c_pos``,
    ``T_aBL``, ``c_v``, ``T_vl``; 3.5, 3.48, 3.50). Non-positive: ``T_c_neg`` (the signed level for
    q̇ < 0). Free: the spring pre-tension ``sigma0``, Stribeck magnitudes and any other entry
    (e.g. an appended effect or a friction offset), whose sign physics does not fix.
    """
    names, groups = list(names), list(groups)
    if len(names) != len(groups):
        raise Rx90Error(f"{len(names)} parameter names but {len(groups)} groups", field="parameter_groups")
    link_index = [i for i, g in enumerate(groups) if g == "link"]
    if len(link_index) % LINK_SIZE:
        raise Rx90Error(f"{len(link_index)} link parameters is not a multiple of {LINK_SIZE}", field="parameter_groups")
    slices = []
    for start in link_index[::LINK_SIZE]:
        if link_index[link_index.index(start):link_index.index(start) + LINK_SIZE] != list(range(start, start + LINK_SIZE)):
            raise Rx90Error(f"link parameters from index {start} are not ten consecutive entries", field="parameter_groups")
        slices.append(slice(start, start + LINK_SIZE))
    nonnegative, nonpositive = [], []
    for i, (name, group) in enumerate(zip(names, groups)):
        stem = _stem(name)
        if group == "motor" or (group == "spring" and stem in ("k_c", "k_gas_scale")) or (group == "friction" and stem in _NONNEGATIVE_STEMS):
            nonnegative.append(i)
        elif group == "friction" and stem in _NONPOSITIVE_STEMS:
            nonpositive.append(i)
    return ConstraintLayout(tuple(slices), tuple(nonnegative), tuple(nonpositive))


def pseudo_inertia(p_link: np.ndarray) -> np.ndarray:
    """The 4x4 pseudo-inertia [[½tr(I)·1 - I, h], [hᵀ, m]] of ten link parameters (about the link origin).

    Units: the 3x3 block kg·m², h kg·m, m kg (Wensing, Kim & Slotine 2017, eq. 7).
    """
    m, hx, hy, hz, Jxx, Jyy, Jzz, Jxy, Jxz, Jyz = np.asarray(p_link, float)
    inertia = np.array([[Jxx, Jxy, Jxz], [Jxy, Jyy, Jyz], [Jxz, Jyz, Jzz]])
    P = np.empty((4, 4))
    P[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    P[:3, 3] = P[3, :3] = (hx, hy, hz)
    P[3, 3] = m
    return P


# pseudo_inertia is linear in the ten parameters: vec(P) = _PSEUDO_BASIS @ p_link (column-major vec)
_PSEUDO_BASIS = np.stack([pseudo_inertia(e).reshape(-1, order="F") for e in np.eye(LINK_SIZE)], axis=1)


def pseudo_inertia_scale(prior_link: np.ndarray) -> np.ndarray:
    """Per-link scale D (4,) of the pseudo-inertia constraint: P ⪰ margin·D² is checked as D⁻¹PD⁻¹ ⪰ margin.

    D² = diag(s, s, s, m_prior) with s = tr(I_prior)/6 = tr(Σ_prior)/3 [kg·m²], the mean second
    moment of the prior, and m_prior its mass [kg] (1 where the prior is massless). It does not
    need the prior to be consistent itself (the published PUMA 560 link 3 is not).
    """
    prior_link = np.asarray(prior_link, float)
    second_moment = max((prior_link[4] + prior_link[5] + prior_link[6]) / 6.0, 1e-9)
    mass = prior_link[0] if prior_link[0] > 0.0 else 1.0
    return np.sqrt(np.array([second_moment, second_moment, second_moment, mass]))


def _link_from_pseudo_inertia(P: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pseudo_inertia`: I = tr(Σ)·1 - Σ."""
    sigma = P[:3, :3]
    inertia = np.trace(sigma) * np.eye(3) - sigma
    return np.array([P[3, 3], P[0, 3], P[1, 3], P[2, 3], inertia[0, 0], inertia[1, 1], inertia[2, 2],
                     inertia[0, 1], inertia[0, 2], inertia[1, 2]])


def consistent_prior(prior: np.ndarray, link_slices: Sequence, margin: float = 1e-3) -> tuple[np.ndarray, list[int]]:
    """The prior with every link made physically consistent: (repaired prior, 1-based links changed).

    A link whose scaled pseudo-inertia D⁻¹PD⁻¹ (:func:`pseudo_inertia_scale`) has an eigenvalue
    below ``margin`` gets those eigenvalues raised to ``margin``: the nearest consistent body in
    the Frobenius norm of D⁻¹PD⁻¹ (closed form). A massless link (prior mass <= 0) keeps m = 0 and
    h = 0 and has its 3x3 Σ repaired alone. E.g. the published PUMA 560 link 1 (only Jyy = 0.35
    kg·m² given, a body no mass distribution has) becomes the thin disc Jxx = Jzz = 0.175 kg·m²
    about the same axis; consistent links are returned unchanged.
    """
    repaired = np.array(prior, float)
    changed = []
    for k, item in enumerate(link_slices):
        idx = np.arange(repaired.size)[item] if isinstance(item, slice) else np.asarray(item, int)
        link = repaired[idx]
        massless = link[0] <= 0.0
        D = pseudo_inertia_scale(link)
        size = 3 if massless else 4
        P = pseudo_inertia(link)
        if massless:
            P[3, :], P[:, 3] = 0.0, 0.0
        M = (P / np.outer(D, D))[:size, :size]
        eigenvalues, vectors = np.linalg.eigh(M)
        if eigenvalues[0] >= margin:
            continue
        M = (vectors * np.maximum(eigenvalues, margin)) @ vectors.T
        P_new = np.zeros((4, 4))
        P_new[:size, :size] = M * np.outer(D, D)[:size, :size]
        repaired[idx] = _link_from_pseudo_inertia(P_new)
        changed.append(k + 1)
    return repaired, changed


@dataclass(frozen=True)
class _Problem:
    """Validated inputs of one fit, in the column-scaled variables."""

    R_scaled: np.ndarray
    z: np.ndarray
    scale: np.ndarray
    prior_scaled: np.ndarray
    links: list = field(default_factory=list)
    nonnegative: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    nonpositive: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


class ConsistentIdentifier(FittedParameters):
    """Least squares over physically consistent parameters, pulled toward the priors where the data are blind.

    Parameters
    ----------
    prior_weight:
        w / σ_r²: weight of the pull toward the prior in the unseen directions, relative to the
        squared smallest singular value σ_r the data determine (module docstring). 1 (default):
        the prior is as precise as the weakest direction the data fix.
    ridge:
        ε / σ_r² of the pull toward the prior on every direction (strict convexity); 1e-6 biases an
        identified direction i by at most 1e-6·(σ_r/σ_i)² of its distance to the prior.
    margin:
        Smallest eigenvalue of each link's scaled pseudo-inertia D⁻¹PD⁻¹ (:func:`pseudo_inertia_scale`);
        1e-3 makes every solved link strictly realisable (inertia about the centre of mass at least
        2e-3 of the prior's mean second moment in every direction) without limiting any real body.
    threshold, rank_rtol:
        Without ``null_basis``: the thesis's rule (4.65-4.66) for the directions the data see,
        σ_i ≥ ``threshold``·s with s the residual standard deviation of the full-rank fit (needs
        ``n_rows``; otherwise only the numerical rank, σ_i > ``rank_rtol``·σ_1, counts).
    active_tol:
        A link's constraint counts as active when its scaled smallest eigenvalue is within this of
        ``margin``; a signed parameter when it is within ``active_tol`` of 0 in scaled units.
    prior_decided_share:
        A parameter is listed in ``prior_decided_`` when the prior decides at least this share of
        it: the diagonal of H⁻¹W (the prior's resolution, H = R_sᵀR_s + W, W the prior weights).
    solver:
        The cvxpy solver (Clarabel by default, as DESIGN.md fixes).

    Attributes (after ``fit``)
    --------------------------
    parameters_ (n,) SI; status_ the solver's status ('optimal' or 'optimal_inaccurate', checked:
    every link realisable); solve_time_s_ cvxpy's compile + solve [s]; objective_ data residual plus
    the prior terms (row-scaled torque units squared); data_residual_ ||R p - z||² + residual_offset
    (= ||A p - b||²); active_constraints_ readable items: links on their pseudo-inertia boundary
    (scaled smallest eigenvalue within ``active_tol`` of ``margin``), massless links, signed
    parameters at 0, by name when ``names`` are given; link_min_eigenvalues_ (links,) scaled
    smallest eigenvalues (>= margin); link_realisable_; prior_share_ (n,) the diagonal of H⁻¹W
    (0: the data decide, 1: the prior); prior_decided_ names (or indices) with prior_share_ >=
    ``prior_decided_share`` that no active constraint pins; prior_target_ the prior the pull aims
    at (:func:`consistent_prior`: the given prior with impossible links repaired) and
    prior_repaired_links_ (1-based); unconstrained_parameters_ the regularised least-squares
    minimiser without constraints; null_basis_, n_pulled_ the pulled directions (scaled space);
    sigma_kept_min_ σ_r; prior_weight_, ridge_weight_ w and ε; map_weights_ (n,) the Gaussian
    prior's (scaled space, 0 without one); singular_values_ of R H^(P); column_scale_.
    """

    def __init__(self, *, prior_weight: float = 1.0, ridge: float = 1e-6, margin: float = 1e-3,
                 threshold: float = 10.0, rank_rtol: float = 1e-9, active_tol: float = 1e-6,
                 prior_decided_share: float = 0.5, solver: str = "CLARABEL"):
        self.prior_weight = prior_weight
        self.ridge = ridge
        self.margin = margin
        self.threshold = threshold
        self.rank_rtol = rank_rtol
        self.active_tol = active_tol
        self.prior_decided_share = prior_decided_share
        self.solver = solver

    # ------------------------------------------------------------------------------ validation
    def _validate(self, R, z, prior, column_scale, link_slices, nonnegative, nonpositive, residual_offset, n_rows, names):
        for label, value, lowest in (("prior_weight", self.prior_weight, 0.0), ("ridge", self.ridge, None),
                                     ("margin", self.margin, None), ("threshold", self.threshold, None)):
            if not np.isfinite(value) or value < 0.0 or (lowest is None and value == 0.0):
                raise Rx90Error(f"{label} must be a finite {'non-negative' if lowest == 0.0 else 'positive'} number, got {value}", field=label)
        prior = np.asarray(prior, float)
        if prior.ndim != 1 or prior.size == 0:
            raise Rx90Error(f"prior must be a vector of parameters, got shape {prior.shape}", field="prior")
        n = prior.size
        R = np.asarray(R, float)
        z = np.asarray(z, float)
        column_scale = np.asarray(column_scale, float)
        if R.shape != (n, n):
            raise Rx90Error(f"R has shape {R.shape}, expected ({n}, {n}) for {n} parameters", field="R")
        if z.shape != (n,):
            raise Rx90Error(f"z has shape {z.shape}, expected ({n},)", field="z")
        if column_scale.shape != (n,):
            raise Rx90Error(f"column_scale has shape {column_scale.shape}, expected ({n},)", field="column_scale")
        for label, value in (("R", R), ("z", z), ("prior", prior), ("column_scale", column_scale)):
            if not np.all(np.isfinite(value)):
                raise Rx90Error(f"{label} contains NaN or inf", field=label)
        if np.any(column_scale <= 0.0):
            raise Rx90Error("column_scale must be positive (the diagonal of H^(P), thesis 4.73)", field="column_scale")
        if not np.isfinite(residual_offset) or residual_offset < 0.0:
            raise Rx90Error(f"residual_offset must be a finite non-negative squared norm, got {residual_offset}", field="residual_offset")
        if n_rows is not None and (int(n_rows) != n_rows or n_rows <= 0):
            raise Rx90Error(f"n_rows must be a positive number of regressor rows, got {n_rows}", field="n_rows")
        if names is not None and len(names) != n:
            raise Rx90Error(f"{len(names)} names for {n} parameters", field="names")
        links, used = [], np.zeros(n, bool)
        for item in link_slices:
            idx = np.arange(n)[item] if isinstance(item, slice) else np.asarray(item, int).reshape(-1)
            if idx.size != LINK_SIZE or np.any(idx < 0) or np.any(idx >= n):
                raise Rx90Error(f"a link slice must select {LINK_SIZE} of the {n} parameters, got {item}", field="link_slices")
            if np.any(used[idx]):
                raise Rx90Error(f"link slices overlap at {item}", field="link_slices")
            used[idx] = True
            links.append(idx)
        signed = []
        for label, indices in (("nonnegative", nonnegative), ("nonpositive", nonpositive)):
            indices = np.asarray(list(indices), int).reshape(-1)
            if np.any(indices < 0) or np.any(indices >= n):
                raise Rx90Error(f"{label} indices must lie in 0..{n - 1}, got {indices.tolist()}", field=label)
            if np.any(used[indices]):
                raise Rx90Error(f"{label} indices {indices[used[indices]].tolist()} are link parameters (the LMI constrains those)", field=label)
            signed.append(indices)
        if np.intersect1d(*signed).size:
            raise Rx90Error(f"indices {np.intersect1d(*signed).tolist()} are both non-negative and non-positive", field="nonpositive")
        return _Problem(R * column_scale[None, :], z, column_scale, prior / column_scale, links, signed[0], signed[1]), float(residual_offset)

    def _pulled_directions(self, R_scaled, z, null_basis, residual_offset, n_rows):
        """(N, σ_r): the directions the prior decides and the smallest singular value the data fix."""
        n = R_scaled.shape[1]
        U, s, Vt = np.linalg.svd(R_scaled)
        if null_basis is not None:
            N = np.asarray(null_basis, float)
            if N.ndim != 2 or N.shape[0] != n or N.shape[1] >= n:
                raise Rx90Error(f"null_basis has shape {N.shape}, expected ({n}, k) with k < {n}", field="null_basis")
            if not np.all(np.isfinite(N)):
                raise Rx90Error("null_basis contains NaN or inf", field="null_basis")
            if not np.allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-8):
                raise Rx90Error("null_basis columns are not orthonormal (expected right singular vectors, scaled space)", field="null_basis")
            complement = np.linalg.svd(N, full_matrices=True)[0][:, N.shape[1]:] if N.shape[1] else np.eye(n)
            sigma_kept = np.linalg.svd(R_scaled @ complement, compute_uv=False)
            return N, float(sigma_kept[-1]), s
        rank = structural_rank(s, self.rank_rtol)
        if rank == 0:
            raise Rx90Error("the regressor is zero: no parameter combination is excited", field="R")
        kept = np.arange(n) < rank
        if n_rows is not None:
            if n_rows <= rank:
                raise Rx90Error(f"only {n_rows} torque samples for {rank} identifiable combinations; measure longer", field="n_rows")
            g = U.T @ z
            noise_std = np.sqrt((residual_offset + float(g[rank:] @ g[rank:])) / (n_rows - rank))  # (4.65)
            kept &= s >= self.threshold * noise_std
            if not kept.any():
                raise Rx90Error(f"no singular value reaches {self.threshold} times the noise ({noise_std:.3g}): the data determine nothing", field="R")
        return Vt[~kept].T, float(s[kept][-1]), s

    @staticmethod
    def _map_weights(prior_std, noise_std, h) -> np.ndarray:
        """(n,) the Gaussian prior's weights in the scaled space: (s h_i / σ_i)², 0 without a prior."""
        n = h.size
        if prior_std is None:
            return np.zeros(n)
        std = np.asarray(prior_std, float)
        if std.shape != (n,):
            raise Rx90Error(f"prior_std has shape {std.shape}, expected ({n},)", field="prior_std")
        if np.any(np.isnan(std)) or np.any(std <= 0.0):
            raise Rx90Error("prior_std must be positive (inf: no prior of its own)", field="prior_std")
        if noise_std is None or not np.isfinite(noise_std) or noise_std <= 0.0:
            raise Rx90Error(f"a prior_std needs the residual's standard deviation, got noise_std = {noise_std}",
                            field="noise_std")
        return np.where(np.isfinite(std), (noise_std * h / std) ** 2, 0.0)

    # ------------------------------------------------------------------------------ fit
    def fit(self, R: np.ndarray, z: np.ndarray, *, prior: np.ndarray, column_scale: np.ndarray,
            link_slices: Sequence, nonnegative: Sequence[int], nonpositive: Sequence[int] = (),
            null_basis: np.ndarray | None = None, residual_offset: float = 0.0, n_rows: int | None = None,
            names: Sequence[str] | None = None, prior_std: np.ndarray | None = None,
            noise_std: float | None = None) -> "ConsistentIdentifier":
        """Minimise ||R p - z||² (+ the prior terms) over consistent p; R, z, p in SI (module docstring).

        ``R`` (n, n) any square factor with RᵀR = AᵀA of the row-scaled regressor A (not column
        scaled), ``z`` = Qᵀb; ``prior`` (n,) SI; ``column_scale`` (n,) the diagonal of H^(P) (4.73,
        :func:`rx90.model.identification.solvers.column_scale`); ``link_slices`` ten entries per link;
        ``nonnegative`` / ``nonpositive`` indices; ``null_basis`` (n, k) orthonormal directions of the
        scaled space the prior decides (default: derived from R, see ``threshold``);
        ``residual_offset`` ||b||² outside the range of Q, ``n_rows`` the number of rows of A.
        ``prior_std`` (n,) SI, inf where a parameter has no prior of its own, with ``noise_std`` s the
        residual standard deviation of the row-scaled torques: the Gaussian prior of the module
        docstring's last term.
        """
        import cvxpy as cp

        problem, residual_offset = self._validate(R, z, prior, column_scale, link_slices, nonnegative, nonpositive,
                                                  residual_offset, n_rows, names)
        Rs, z, h = problem.R_scaled, problem.z, problem.scale
        # the pull's target: the prior with its impossible links replaced by the nearest consistent bodies
        target, repaired_links = consistent_prior(problem.prior_scaled * h, problem.links, self.margin)
        x0 = target / h
        n = Rs.shape[1]
        N, sigma_kept, singular_values = self._pulled_directions(Rs, z, null_basis, residual_offset, n_rows)
        w_prior = self.prior_weight * sigma_kept**2
        w_ridge = self.ridge * sigma_kept**2
        w_map = self._map_weights(prior_std, noise_std, h)
        # the prior term as rows: ||sqrt(W)(x - x0)||², W = w N Nᵀ + ε 1 + diag(w_map)
        prior_rows = np.vstack([np.sqrt(w_prior) * N.T, np.sqrt(w_ridge) * np.eye(n), np.diag(np.sqrt(w_map))[w_map > 0]])
        G_full = np.vstack([Rs, prior_rows])
        rhs = np.concatenate([z, prior_rows @ x0])
        x_center = np.linalg.lstsq(G_full, rhs, rcond=None)[0]  # the unconstrained minimiser
        G = np.linalg.qr(G_full, mode="r")  # ||G_full (x - x_c)||² = ||G (x - x_c)||², G upper triangular
        # ||G (x - x_c)||² / sigma_r²: zero at the unconstrained minimiser, curvature >= 1 in every
        # direction (the data's weakest direction and the prior's alike), so that the solver's
        # absolute tolerance resolves all of them
        G_scaled = G / sigma_kept
        x = cp.Variable(n)
        constraints = []
        link_info = []
        for k, idx in enumerate(problem.links):
            D = pseudo_inertia_scale(x0[idx] * h[idx])
            massless = x0[idx][0] <= 0.0
            T = _PSEUDO_BASIS * h[idx][None, :]  # vec P (SI) from the scaled link slice
            T = T / np.outer(D, D).reshape(-1, order="F")[:, None]  # vec(D⁻¹ P D⁻¹)
            if massless:
                constraints.append(x[idx[:4]] == 0.0)  # m = 0 and h = 0: a massless link has no first moment
                M = cp.reshape(T @ x[idx], (4, 4), order="F")[:3, :3]
                size = 3
            else:
                M = cp.reshape(T @ x[idx], (4, 4), order="F")
                size = 4
            constraints.append(0.5 * (M + M.T) >> self.margin * np.eye(size))
            link_info.append((k, idx, T, massless, size))
        if problem.nonnegative.size:
            constraints.append(x[problem.nonnegative] >= 0.0)
        if problem.nonpositive.size:
            constraints.append(x[problem.nonpositive] <= 0.0)
        cvx_problem = cp.Problem(cp.Minimize(cp.sum_squares(G_scaled @ x - G_scaled @ x_center)), constraints)
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():  # an inaccurate solution is reported in status_ and checked below
                warnings.simplefilter("ignore", UserWarning)
                cvx_problem.solve(solver=self.solver)
        except (cp.error.SolverError, ValueError, ArithmeticError) as exc:
            raise Rx90Error(f"the consistent estimator's solver ({self.solver}) failed: {exc}", field="method") from None
        solve_time = time.perf_counter() - start
        status = str(cvx_problem.status)
        if status not in ("optimal", "optimal_inaccurate") or x.value is None:
            raise Rx90Error(f"the consistent estimator's solver ({self.solver}) ended '{status}' instead of optimal; the kept "
                            f"directions span a condition number of {singular_values[0] / sigma_kept:.3g}: keep fewer singular values",
                            field="method")

        x_value = np.asarray(x.value, float)
        for _, idx, _, massless, _ in link_info:
            if massless:
                x_value[idx[:4]] = 0.0  # exactly massless (Pinocchio's massless body), not solver round-off
        signed = np.concatenate([problem.nonnegative, problem.nonpositive])
        at_zero = signed[np.abs(x_value[signed]) <= self.active_tol]
        x_value[problem.nonnegative] = np.maximum(x_value[problem.nonnegative], 0.0)
        x_value[problem.nonpositive] = np.minimum(x_value[problem.nonpositive], 0.0)
        x_value[at_zero] = 0.0  # on its bound: exactly 0, not the solver's round-off
        p = h * x_value

        label = (lambda i: names[i]) if names is not None else (lambda i: str(i))
        active, min_eig, realisability = [], [], []
        for k, idx, T, massless, size in link_info:
            M = (T @ x_value[idx]).reshape(4, 4, order="F")[:size, :size]
            eig = float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])
            min_eig.append(eig)
            if massless:
                active.append(f"link {k + 1}: massless like its prior (m = 0, first moment = 0)")
            if eig - self.margin <= self.active_tol:
                active.append(f"link {k + 1}: pseudo-inertia on its boundary (smallest scaled eigenvalue {eig:.3g})")
            if massless:
                ok = bool(eig >= self.margin * (1 - 1e-3))
                realisability.append(ok)
            else:
                realisability.append(link_realisability(p[idx], k + 1).realisable)
            if not realisability[-1]:
                raise Rx90Error(f"the solver's link {k + 1} is not physically realisable (smallest scaled eigenvalue {eig:.3g}); "
                                f"the problem is too badly conditioned", field="method")
        pinned = np.zeros(n, bool)
        for label_kind, indices in (("non-negative", problem.nonnegative), ("non-positive", problem.nonpositive)):
            for i in indices:
                if i in at_zero:
                    active.append(f"{label(i)}: at 0 ({label_kind})")
                    pinned[i] = True
        for _, idx, _, massless, _ in link_info:
            if massless:
                pinned[idx[:4]] = True

        W = w_prior * (N @ N.T) + w_ridge * np.eye(n) + np.diag(w_map)
        H = Rs.T @ Rs + W
        prior_share = np.clip(np.diag(np.linalg.solve(H, W)), 0.0, 1.0)
        decided = np.flatnonzero((prior_share >= self.prior_decided_share) & ~pinned)

        data_residual = float(np.sum((np.asarray(R, float) @ p - z) ** 2)) + residual_offset  # SI, ||R p - z||² + offset
        deviation = x_value - x0
        self.parameters_ = p
        self.unconstrained_parameters_ = h * x_center
        self.prior_target_ = target
        self.prior_repaired_links_ = repaired_links
        self.status_ = status
        self.solve_time_s_ = solve_time
        self.data_residual_ = data_residual
        self.objective_ = data_residual + float(deviation @ W @ deviation)
        self.active_constraints_ = active
        self.link_min_eigenvalues_ = np.array(min_eig)
        self.link_realisable_ = np.array(realisability, bool)
        self.prior_share_ = prior_share
        self.prior_decided_ = [label(i) for i in decided] if names is not None else [int(i) for i in decided]
        self.null_basis_ = N
        self.n_pulled_ = int(N.shape[1])
        self.sigma_kept_min_ = sigma_kept
        self.singular_values_ = singular_values
        self.prior_weight_ = w_prior
        self.ridge_weight_ = w_ridge
        self.map_weights_ = w_map
        self.column_scale_ = h
        return self
