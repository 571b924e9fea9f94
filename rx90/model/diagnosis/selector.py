"""Where does the model disagree with the measurement, and which missing effect explains it?

The selector of ``rx90 diagnose`` (no I/O). It takes joint torque residuals r = τ_measured -
τ_model (N, 6) [N·m], the :class:`~rx90.model.effects.terms.EffectContext` of the same samples and
a library of candidate terms (:func:`~rx90.model.effects.terms.candidate_terms`), and

* **locates**: residual rms per joint and regime (velocity reversal, standstill, constant
  velocity, acceleration, high load; early/late for slow drift, with a trend test over time and,
  when logged, temperature), per frequency band (Welch PSD), and a ranked table of the worst
  windows;
* **names**: every candidate (kind x joint or motor x grid setting) is fitted by least squares to
  the residual on its joints (one shared fit for all terms, :func:`fit_candidate`), together with
  a re-fit of the model's own asperity-friction levels (nuisance: friction levels differ between
  runs and are the first thing an identification gets wrong, thesis 4.4.2), on the samples the
  log resolves (:func:`reversal_guard`: not the first samples after a friction reversal), and
  judged against the nuisance-only fit by

  - held-out residual reduction: ``n_folds`` contiguous blocks of the time series, each fitted on
    the others and scored on itself (several splits; drifts must extrapolate, a feature of one
    stretch cannot explain the others);
  - a HAC Wald test of its magnitudes, the score covariance from ``n_blocks`` contiguous batch
    means (robust to autocorrelation up to a block length), F(k, n_blocks - k) reference
    (Hotelling), and a one-sided test that the headline magnitude exceeds the term's relevance
    margin (``minimum_magnitude``: a sub-percent parameter misfit is not a missing effect); the
    larger of the two p-values (intersection-union) enters
  - the Holm-Bonferroni correction over every candidate of the pass, family-wise level ``alpha``;
  - an information criterion that accounts for the autocorrelated residuals: the robust
    (sandwich) likelihood ratio, ΔIC = -W + k ln N_eff, W the HAC Wald statistic, N_eff = N/τ_int
    the effective sample size of the residual after the fit (integrated autocorrelation time,
    Geyer's initial positive sequence); the Gaussian form Σ_j N_eff,j ln(SS1_j/SS0_j) + k ln N_eff
    is reported beside;
  - stability over the splits: the fitted torque of (almost) every fold points the same way as
    the full fit's, and the held-out reduction is positive in (almost) every fold;
  - a practical threshold: a held-out reduction of at least ``min_cv_reduction``.

  Among the kinds with significant terms, the largest (explained torque normalised by T_max) is
  named, preferring among kinds within 10 % of it the best Gaussian ΔIC of their terms refitted
  together, on common ground (one effective sample size per joint for all: so a nested, larger
  candidate does not beat a smaller one that explains the same, and one mechanism acting on
  several joints is not split into a term per joint); per joint the best grid setting (of
  settings with as many magnitudes the one that leaves the least residual, :func:`_better_setting`) (a kind
  with harmonics, the ripple, adds its further significant orders by forward selection, a friction
  level the significant pre-sliding terms of its joints, its own elements' transition); terms of
  joints another kind explains better are left for a later pass. Its terms are refitted together
  and it must *dominate where it acts*: in its located windows (where its torque is largest
  against what stays unexplained on the joint) its fitted torque is at least √3 times what is
  left (the residual would halve there if nothing else were; the torque is compared, since a
  base-model error of opposite sign in the same windows, as the real plant's friction gives,
  makes the residual before smaller than the effect), and it
  removes at least ``min_effect_reduction`` of the held-out residual on its joints; a kind that
  is significant but nowhere dominant is recorded as such and the next kind is tried. The named
  effect is subtracted (the augmented model) and the next pass runs on what is left (greedy, at
  most ``max_effects`` effects);
* **checks**: a Ljung-Box whiteness test per joint before and after, and the share of the
  residual variance above the sensor-noise floor (first differences). Structured residual left
  after the last effect (and the friction re-fit) that stands out in windows, or a
  high-frequency residual beyond the data sheet's torque-sensing noise (``sensor_noise``: backlash
  impacts, cogging, a loose part), is reported as *unexplained*, with its windows, rather than
  forced onto a wrong name.

Fitted in scikit-learn's shape: ``EffectSelector(...).fit(residual, context, terms)`` sets
``effects_``, ``passes_``, ``residual_after_``, ``unexplained_``, ... and returns ``self``.

Public API: ``EffectSelector``, ``SelectedEffect``, ``CandidateFit``, ``fit_candidate``,
``holm_adjust``, ``noise_floor``, ``effective_sample_size``, ``reversal_guard``, ``regime_masks``,
``regime_rms``, ``band_rms``, ``worst_windows``, ``window_rms``, ``whiteness``, ``drift_trend``,
``high_frequency_excess``,
``REGIMES``, ``FREQUENCY_BANDS_HZ``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from rx90.errors import Rx90Error
from rx90.model.effects.terms import EffectContext, EffectTerm, N_JOINTS, segment_slices, travel_since_reversal

REGIMES = ("velocity_reversal", "standstill", "constant_velocity", "acceleration", "high_load", "early", "late")
FREQUENCY_BANDS_HZ = ((0.0, 1.0), (1.0, 3.0), (3.0, 8.0), (8.0, 15.0), (15.0, 40.0), (40.0, math.inf))
REVERSAL_HALF_WIDTH_S = 0.06
SIZE_TIE = 0.1  # kinds explaining within 10 % of the largest compete on ΔIC
LOCAL_EXCESS = 4.0  # an unexplained window stands out at this many times the joint's median window rms
HF_EXCESS = 2.0  # a joint's first-difference scatter this many times the sensor's (quietest joint's ratio)
ACF_LAGS = 50
LJUNG_BOX_LAGS = 20


# --------------------------------------------------------------------------------------------
# noise, autocorrelation


def noise_floor(residual: np.ndarray, segment: np.ndarray | None = None) -> np.ndarray:
    """Sensor-noise standard deviation per joint [N·m] from first differences (robust).

    σ = 1.4826 MAD(Δr)/√2: exact for white noise, blind to smooth structure (a slowly varying
    model error hardly changes from one sample to the next).
    """
    r = np.asarray(residual, float)
    d = np.diff(r, axis=0)
    if segment is not None:
        same = np.asarray(segment)[1:] == np.asarray(segment)[:-1]
        d = d[same]
    med = np.median(d, axis=0)
    mad = np.median(np.abs(d - med), axis=0)
    sigma = 1.4826 * mad / math.sqrt(2.0)
    fallback = np.std(r, axis=0) + 1e-12
    return np.where(sigma > 0, sigma, fallback)


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation ρ_0..ρ_max_lag of a 1-D series (FFT, biased estimator)."""
    x = np.asarray(x, float) - np.mean(x)
    n = x.shape[0]
    max_lag = int(min(max_lag, n - 1))
    size = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(x, size)
    acov = np.fft.irfft(f * np.conj(f), size)[: max_lag + 1] / n
    return acov / acov[0] if acov[0] > 0 else np.r_[1.0, np.zeros(max_lag)]


def effective_sample_size(x: np.ndarray, max_lag: int | None = None) -> float:
    """N / τ_int, τ_int = 1 + 2 Σ ρ_l summed over Geyer's initial positive sequence (pairs ρ_2m + ρ_2m+1 > 0)."""
    x = np.asarray(x, float)
    n = x.shape[0]
    if n < 4:
        return float(n)
    max_lag = min(n - 2, 2000 if max_lag is None else max_lag)
    rho = autocorrelation(x, max_lag)
    total = -1.0  # -ρ_0 + 2 Σ_{m} (ρ_2m + ρ_2m+1) = τ_int
    for m in range(0, (rho.shape[0] - 1) // 2):
        pair = rho[2 * m] + rho[2 * m + 1]
        if pair <= 0:
            break
        total += 2.0 * pair
    tau = max(total, 1.0)
    return float(max(n / tau, 2.0))


def contiguous_blocks(n: int, n_blocks: int) -> np.ndarray:
    """Block index 0..n_blocks-1 of each of n samples, blocks contiguous and of (nearly) equal size."""
    n_blocks = int(max(1, min(n_blocks, n)))
    return (np.arange(n) * n_blocks) // n


def holm_adjust(p_values: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values (step-down, monotone), for a family-wise error rate."""
    p = np.asarray(p_values, float)
    m = p.shape[0]
    if m == 0:
        return p
    order = np.argsort(p)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted


def reversal_guard(context: EffectContext, before: int = 1, after: int = 3) -> np.ndarray:
    """(N, 6) bool: samples too close to a friction reversal to be resolved by the log.

    At a reversal of a friction model's velocity w_m = C_m q̇ (thesis 3.49) the friction changes
    sign within the pre-sliding length q_p = F/c0 (thesis 3.78, a few ms on the RX90B), while the
    log samples at 250 Hz and averages the current over 4 ms: the first samples after a reversal
    mix both directions and measure timing, not physics. Guarded: ``before`` samples before and
    ``after`` samples after each reversal, on every joint the model acts on.
    """
    n = context.n_samples
    guard = np.zeros((n, N_JOINTS), bool)
    C = np.asarray(context.friction_coupling, float)
    w = context.qd @ C.T
    same = np.r_[False, context.segment[1:] == context.segment[:-1]]
    for m in range(C.shape[0]):
        joints = np.flatnonzero(C[m] != 0)
        flips = np.flatnonzero((np.sign(w[1:, m]) * np.sign(w[:-1, m]) < 0) & same[1:]) + 1
        for i in flips:
            guard[max(0, i - before) : min(n, i + after), joints] = True
    return guard


# --------------------------------------------------------------------------------------------
# the shared fit


@dataclasses.dataclass
class CandidateFit:
    """One candidate term fitted to the residual on its joints (weighted by 1/rms per joint).

    ``values`` are in the term's units (unweighted torque = columns @ values); ``covariance`` is
    the HAC (batch-means) covariance of ``values``.
    """

    term: EffectTerm
    joints: tuple[int, ...]
    values: np.ndarray
    covariance: np.ndarray
    F: float
    p_value: float
    cv_reduction: float
    fold_reductions: np.ndarray
    sign_agreement: float
    fold_projection: np.ndarray
    delta_ic: float
    delta_ic_gaussian: float
    wald: float
    ss_before: dict[int, float]
    ss_after: dict[int, float]
    n_eff: dict[int, float]
    p_adjusted: float = math.nan
    p_relevance: float = math.nan
    relevance_margin: float = 0.0
    significant: bool = False
    reason: str = ""

    @property
    def n_values(self) -> int:
        return int(self.values.shape[0])

    def summary(self) -> dict[str, Any]:
        return self.term.summary(self.values, self.covariance)

    def as_dict(self) -> dict[str, Any]:
        head = self.summary()
        return {
            "term": self.term.label, "kind": self.term.kind, "joints": list(self.joints),
            "settings": {k: v for k, v in self.term.spec().items() if k not in ("kind", "names")},
            "names": list(self.term.names), "values": [float(v) for v in self.values],
            "std": [float(math.sqrt(max(c, 0.0))) for c in np.diag(self.covariance)],
            "magnitude": head["magnitude"], "magnitude_std": head["std"], "unit": head["unit"],
            "F": _finite(self.F), "p_value": _finite(self.p_value), "p_relevance": _finite(self.p_relevance),
            "relevance_margin": self.relevance_margin, "p_adjusted": _finite(self.p_adjusted),
            "delta_ic": _finite(self.delta_ic), "delta_ic_gaussian": _finite(self.delta_ic_gaussian), "wald": _finite(self.wald),
            "cv_reduction": _finite(self.cv_reduction),
            "fold_reductions": [_finite(v) for v in self.fold_reductions], "sign_agreement": _finite(self.sign_agreement),
            "significant": bool(self.significant), "reason": self.reason,
        }


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _better_setting(f: CandidateFit, incumbent: CandidateFit) -> bool:
    """Whether ``f`` is a better grid setting of its kind on its joints than ``incumbent``.

    With as many magnitudes (a stiffness factor, a ripple order, a frequency, a pre-sliding length:
    one nonlinear setting of the same linear form) the one that leaves the least residual on the
    joints, Σ_j SS1_j (the fits of a pass share their weights and nuisance, so their SS0 are one):
    the least-squares estimate of the setting on its grid (profile). Not the robust ΔIC -W + k ln N,
    which ranks how surely a magnitude is nonzero, not how much it explains: a setting that fits
    a small part of the residual alike in every block has the larger Wald W (issue 29: on a
    pre-sliding change x0.31 of diag66 run003 joint 2's stiffness factor 4, negative magnitude,
    held-out reduction 0.15, beat the factor 0.25, 0.61; window dominance 1.45 < √3, not named;
    2.58 and named with 0.25). Settings with more magnitudes (the position torque's degrees)
    by the robust ΔIC, as every nested comparison of the significance tests.
    """
    if f.values.size == incumbent.values.size and set(f.ss_after) == set(incumbent.ss_after):
        return sum(f.ss_after.values()) < sum(incumbent.ss_after.values())
    return f.delta_ic < incumbent.delta_ic


def _common_ic(fits: Sequence["CandidateFit"]) -> list[float]:
    """Gaussian ΔIC of non-nested fits of one residual on common ground: Σ_j N_eff,j ln(SS1_j/SS0_j)
    + k ln N̄_eff over the union of their joints, with one effective sample size per joint for all
    (the mean of the fits'), so that a fit is not favoured for leaving a whiter residual elsewhere;
    a joint a fit does not act on keeps SS1 = SS0."""
    joints = sorted({j for f in fits for j in f.joints})
    n_eff = {j: float(np.mean([f.n_eff[j] for f in fits if j in f.n_eff])) for j in joints}
    penalty = math.log(max(float(np.mean(list(n_eff.values()))), 2.0))
    out = []
    for f in fits:
        ic = f.n_values * penalty
        for j in f.joints:
            if f.ss_before[j] > 0 and f.ss_after[j] > 0:
                ic += n_eff[j] * math.log(f.ss_after[j] / f.ss_before[j])
        out.append(ic)
    return out


def _solve(G: np.ndarray, c: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(G, c, rcond=1e-10)[0]


def fit_candidate(term: EffectTerm, columns: np.ndarray, residual: np.ndarray, weights: np.ndarray, blocks: np.ndarray,
                  n_blocks: int, n_folds: int, sample_weights: np.ndarray | None = None,
                  nuisance: np.ndarray | None = None) -> CandidateFit | None:
    """Fit ``term`` (its ``columns`` (N, 6, k)) to ``residual`` (N, 6); None when it has no signal.

    One fit for every candidate: weighted least squares on the joints the columns reach
    (``weights`` per joint, ``sample_weights`` (N, 6) in [0, 1], e.g. 0 at unresolved samples),
    together with ``nuisance`` columns (N, 6, m) restricted to those joints (the model's own
    friction magnitudes, re-fitted). Everything is judged against the nuisance-only fit: the HAC
    covariance and Wald F of the candidate's magnitudes from ``n_blocks`` contiguous batch means
    (``blocks``: block of each sample), the held-out reductions over ``n_folds`` contiguous folds
    (unions of blocks), ΔIC with per-joint effective sample sizes.
    """
    X = np.asarray(columns, float)
    active = np.flatnonzero(np.any(np.abs(X) > 0, axis=(0, 2)))
    if active.size == 0:
        return None
    W = weights[active][None, :] if sample_weights is None else sample_weights[:, active] * weights[active][None, :]
    A = X[:, active, :] * W[:, :, None]
    k = A.shape[2]
    if nuisance is not None and nuisance.shape[2]:
        Z = nuisance[:, active, :] * W[:, :, None]
        Z = Z[:, :, np.any(np.abs(Z) > 0, axis=(0, 1))]
    else:
        Z = np.zeros((A.shape[0], A.shape[1], 0))
    m = Z.shape[2]
    D = np.concatenate([A, Z], axis=2)  # (N, J, k + m)
    b = residual[:, active] * W
    edges = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1], True])
    K = D.shape[2]
    Gs = np.empty((edges.size - 1, K, K))
    cs = np.empty((edges.size - 1, K))
    ss = np.empty(edges.size - 1)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):  # per block: BLAS on (n_b·J, K)
        Db = D[lo:hi].reshape(-1, K)
        bb = b[lo:hi].reshape(-1)
        Gs[i] = Db.T @ Db
        cs[i] = Db.T @ bb
        ss[i] = bb @ bb
    G, c = Gs.sum(axis=0), cs.sum(axis=0)
    scale = np.sqrt(np.maximum(np.diag(G)[:k], 0.0))
    if not np.all(scale > 1e-12 * max(float(np.sqrt(np.max(np.diag(G)))), 1e-300)):
        return None
    z = slice(k, k + m)
    theta = _solve(G, c)
    gamma0 = _solve(G[z, z], c[z]) if m else np.zeros(0)
    beta = theta[:k]
    # HAC covariance from batch means of the scores (they sum to zero at the fit)
    scores = cs - np.einsum("bkl,l->bk", Gs, theta)
    S = scores.T @ scores
    Ginv = np.linalg.pinv(G, rcond=1e-12)
    V = (Ginv @ S @ Ginv)[:k, :k]
    nb = Gs.shape[0]
    wald = float(beta @ np.linalg.pinv(V, rcond=1e-12) @ beta)
    df2 = max(nb - k, 1)
    F = wald * df2 / (k * max(nb - 1, 1))
    p = float(stats.f.sf(F, k, df2))
    # held-out folds (contiguous unions of blocks): full fit versus the nuisance-only fit
    fold_of_block = (np.arange(nb) * n_folds) // nb
    fold_red, fold_proj = [], []
    ss0_total = ss1_total = 0.0
    Gaa = G[:k, :k]
    norm = float(beta @ Gaa @ beta)
    for f in range(n_folds):
        sel = fold_of_block == f
        if not np.any(sel):
            continue
        G_f, c_f, ss_f = Gs[sel].sum(axis=0), cs[sel].sum(axis=0), float(ss[sel].sum())
        theta_f = _solve(G - G_f, c - c_f)
        ss1_f = ss_f - 2.0 * theta_f @ c_f + theta_f @ G_f @ theta_f
        if m:
            gamma_f = _solve((G - G_f)[z, z], (c - c_f)[z])
            ss0_f = ss_f - 2.0 * gamma_f @ c_f[z] + gamma_f @ G_f[z, z] @ gamma_f
        else:
            ss0_f = ss_f
        ss0_total += ss0_f
        ss1_total += ss1_f
        fold_red.append(1.0 - ss1_f / ss0_f if ss0_f > 0 else 0.0)
        fold_proj.append(float(theta_f[:k] @ Gaa @ beta / norm) if norm > 0 else 0.0)
    fold_red, fold_proj = np.array(fold_red), np.array(fold_proj)
    cv = 1.0 - ss1_total / ss0_total if ss0_total > 0 else 0.0
    agreement = float(np.mean(fold_proj > 0)) if fold_proj.size else 0.0
    # per joint: SS of the nuisance-only and the full fit, effective sample size after the fit
    e1 = b - np.einsum("njk,k->nj", D, theta)
    e0 = b - np.einsum("njk,k->nj", Z, gamma0) if m else b
    ss_before, ss_after, n_eff = {}, {}, {}
    dic = 0.0
    for col, j in enumerate(active):
        s0 = float(e0[:, col] @ e0[:, col])
        s1 = float(e1[:, col] @ e1[:, col])
        ne = effective_sample_size(e1[:, col])
        ss_before[int(j) + 1], ss_after[int(j) + 1], n_eff[int(j) + 1] = s0, s1, ne
        if s0 > 0 and s1 > 0:
            dic += ne * math.log(s1 / s0)
    penalty = k * math.log(max(np.mean(list(n_eff.values())), 2.0))
    dic += penalty
    return CandidateFit(term=term, joints=tuple(int(j) + 1 for j in active), values=beta, covariance=V, F=F, p_value=p,
                        cv_reduction=float(cv), fold_reductions=fold_red, sign_agreement=agreement, fold_projection=fold_proj,
                        delta_ic=float(-wald + penalty), delta_ic_gaussian=float(dic), wald=wald, ss_before=ss_before,
                        ss_after=ss_after, n_eff=n_eff)


def _refit_nuisance(residual: np.ndarray, nuisance: np.ndarray | None, sample_weights: np.ndarray) -> np.ndarray:
    """The residual after a per-joint least-squares re-fit of the nuisance columns (unguarded samples)."""
    if nuisance is None:
        return residual
    out = residual.copy()
    for j in range(residual.shape[1]):
        Z = nuisance[:, j, :]
        Z = Z[:, np.any(np.abs(Z) > 0, axis=0)]
        if Z.shape[1] == 0:
            continue
        w = sample_weights[:, j]
        gamma = np.linalg.lstsq(Z * w[:, None], residual[:, j] * w, rcond=1e-10)[0]
        out[:, j] = residual[:, j] - Z @ gamma
    return out


# --------------------------------------------------------------------------------------------
# composite term: several terms of one kind fitted together


class _CompositeTerm(EffectTerm):
    """Terms of one kind stacked (their columns side by side) for the joint refit of an effect."""

    kind = "composite"

    def __init__(self, terms: Sequence[EffectTerm]):
        self.terms = tuple(terms)

    def _settings(self):
        return {"terms": [t.label for t in self.terms]}

    @property
    def joints(self):
        return tuple(sorted({j for t in self.terms for j in t.joints}))

    def _columns(self):
        return tuple(c for t in self.terms for c in t._columns())

    def split(self, values) -> list[np.ndarray]:
        out, start = [], 0
        for t in self.terms:
            out.append(np.asarray(values[start : start + t.n_values]))
            start += t.n_values
        return out


# --------------------------------------------------------------------------------------------
# where: regimes, bands, windows, whiteness


def regime_masks(context: EffectContext) -> dict[str, np.ndarray]:
    """Per-sample, per-joint regime masks (N, 6) bool; a sample may be in several regimes.

    velocity_reversal: within ±60 ms of a sign change of q̇_j; standstill: |q̇_j| below 1 % of
    its 99th percentile (and 0.01 rad/s), not at a reversal; acceleration: moving with |q̈_j| above
    half its 95th percentile; constant_velocity: moving with |q̈_j| below 20 % of it; high_load:
    |τ_model,j| above 60 % of its 99th percentile; early / late: the first / last fifth of each
    segment's time (slow drift).
    """
    n = context.n_samples
    out = {name: np.zeros((n, N_JOINTS), bool) for name in REGIMES}
    fs = context.sample_rate_hz
    half = max(1, int(round(REVERSAL_HALF_WIDTH_S * fs)))
    for j in range(N_JOINTS):
        qd, qdd, tau = context.qd[:, j], context.qdd[:, j], context.tau_model[:, j]
        v_ref = np.percentile(np.abs(qd), 99) if n else 0.0
        a_ref = np.percentile(np.abs(qdd), 95) if n else 0.0
        still = np.abs(qd) < max(0.01 * v_ref, 1e-3) if v_ref > 0 else np.ones(n, bool)
        reversal = np.zeros(n, bool)
        travel = travel_since_reversal(context, j + 1)
        flips = np.flatnonzero(np.r_[False, (np.sign(qd[1:]) * np.sign(qd[:-1]) < 0)] & np.isfinite(travel))
        for i in flips:
            reversal[max(0, i - half) : i + half + 1] = True
        moving = ~still & ~reversal
        out["velocity_reversal"][:, j] = reversal
        out["standstill"][:, j] = still & ~reversal
        out["acceleration"][:, j] = moving & (np.abs(qdd) > 0.5 * a_ref)
        out["constant_velocity"][:, j] = moving & (np.abs(qdd) < 0.2 * a_ref)
        t_ref = np.percentile(np.abs(tau), 99) if n else 0.0
        out["high_load"][:, j] = np.abs(tau) > 0.6 * t_ref
    for sl in segment_slices(context.segment):
        t = context.t[sl]
        if t.size < 5:
            continue
        span = t[-1] - t[0]
        out["early"][sl] = (t - t[0] <= 0.2 * span)[:, None]
        out["late"][sl] = (t - t[0] >= 0.8 * span)[:, None]
    return out


def regime_rms(residual: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """rms residual [N·m] per regime and joint, with the sample counts (None where empty)."""
    out = {}
    for name, mask in masks.items():
        rms, count = [], []
        for j in range(N_JOINTS):
            m = mask[:, j]
            count.append(int(m.sum()))
            rms.append(float(np.sqrt(np.mean(residual[m, j] ** 2))) if m.any() else None)
        out[name] = {"rms": rms, "samples": count}
    return out


def band_rms(residual: np.ndarray, context: EffectContext, bands=FREQUENCY_BANDS_HZ) -> dict[str, Any]:
    """rms residual [N·m] per frequency band and joint from Welch PSDs (segments averaged by length)."""
    fs = context.sample_rate_hz
    psd_sum, weight, freqs = None, 0, None
    for sl in segment_slices(context.segment):
        x = residual[sl]
        if x.shape[0] < 32:
            continue
        nper = int(min(x.shape[0], max(64, 2 ** int(math.log2(max(fs * 4.0, 64))))))
        from scipy.signal import welch  # here, not at import: scipy.signal costs a second at start-up

        f, p = welch(x, fs=fs, nperseg=nper, axis=0, detrend="constant")
        if freqs is None:
            freqs, psd_sum = f, p * x.shape[0]
        elif f.shape == freqs.shape:
            psd_sum = psd_sum + p * x.shape[0]
        else:
            continue
        weight += x.shape[0]
    if freqs is None:
        return {"bands_hz": [list(b) for b in bands], "rms": [[None] * N_JOINTS for _ in bands]}
    psd = psd_sum / weight
    df = freqs[1] - freqs[0]
    rows = []
    for lo, hi in bands:
        sel = (freqs >= lo) & (freqs < hi)
        rows.append([float(np.sqrt(np.sum(psd[sel, j]) * df)) for j in range(N_JOINTS)])
    return {"bands_hz": [[lo, (hi if math.isfinite(hi) else fs / 2)] for lo, hi in bands], "rms": rows,
            "frequency_hz": freqs, "psd": psd}


def window_rms(x: np.ndarray, segment: np.ndarray, length: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Windows within segments: (starts (W,), rms (W, 6)) of x (N, 6) over ``length`` samples."""
    starts = []
    for sl in segment_slices(segment):
        a, b = sl.start, sl.stop
        if b - a < length:
            if b - a >= max(4, length // 4):
                starts.append(a)
            continue
        starts.extend(range(a, b - length + 1, step))
    starts = np.array(starts, int)
    if starts.size == 0:
        return starts, np.zeros((0, x.shape[1]))
    csum = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x**2, axis=0)])
    stops = np.minimum(starts + length, x.shape[0])
    # windows must not cross a segment end
    seg_end = np.empty(x.shape[0], int)
    for sl in segment_slices(segment):
        seg_end[sl] = sl.stop
    stops = np.minimum(stops, seg_end[starts])
    ms = (csum[stops] - csum[starts]) / np.maximum(stops - starts, 1)[:, None]
    return starts, np.sqrt(ms)


def _window_regime(masks: dict[str, np.ndarray] | None, a: int, b: int, j: int) -> str:
    if masks is None:
        return ""
    best, share = "", 0.0
    for name in ("velocity_reversal", "standstill", "acceleration", "constant_velocity", "high_load"):
        s = float(np.mean(masks[name][a:b, j])) if b > a else 0.0
        if s > share:
            best, share = name, s
    return best if share > 0 else "transition"


def worst_windows(residual: np.ndarray, context: EffectContext, noise: np.ndarray, *, window_s: float = 0.25,
                  n: int = 10, joints: Sequence[int] | None = None, score: np.ndarray | None = None,
                  masks: dict[str, np.ndarray] | None = None, after: np.ndarray | None = None,
                  scale: np.ndarray | None = None) -> list[dict[str, Any]]:
    """Ranked non-overlapping windows (per joint) with the largest residual relative to the noise floor.

    ``score`` (N, 6) replaces the residual as what is ranked (e.g. a fitted effect's torque, to
    locate where it acts); ``after`` gives the residual after a correction, reported beside;
    ``scale`` (6,) replaces the noise floor as what windows are ranked relative to.
    Each row: joint, t_start, t_end [s], segment, rms [N·m], rms/noise, regime, rms_after.
    """
    fs = context.sample_rate_hz
    length = max(4, int(round(window_s * fs)))
    step = max(1, length // 2)
    ranked = residual if score is None else score
    starts, rms = window_rms(ranked, context.segment, length, step)
    if starts.size == 0:
        return []
    joints = range(1, N_JOINTS + 1) if joints is None else joints
    candidates = []
    scale = noise if scale is None else np.asarray(scale, float)
    for j in joints:
        ratio = rms[:, j - 1] / max(scale[j - 1], 1e-300)
        for w in np.argsort(-ratio)[: 8 * n]:
            candidates.append((float(ratio[w]), int(j), int(starts[w])))
    candidates.sort(key=lambda c: -c[0])
    chosen: list[tuple[float, int, int]] = []
    for ratio, j, a in candidates:
        if any(cj == j and abs(ca - a) < length for _, cj, ca in chosen):
            continue
        chosen.append((ratio, j, a))
        if len(chosen) >= n:
            break
    rows = []
    for ratio, j, a in chosen:
        b = min(a + length, residual.shape[0])
        seg = context.segment[a]
        b = a + int(np.sum(context.segment[a:b] == seg))
        r = residual[a:b, j - 1]
        row = {"joint": j, "t_start": float(context.t[a]), "t_end": float(context.t[b - 1]), "segment": int(seg),
               "rms": float(np.sqrt(np.mean(r**2))), "rms_over_noise": float(np.sqrt(np.mean(r**2)) / noise[j - 1]),
               "regime": _window_regime(masks, a, b, j - 1), "start_index": int(a), "stop_index": int(b)}
        if score is not None:
            row["score_rms"] = float(np.sqrt(np.mean(score[a:b, j - 1] ** 2)))
        if after is not None:
            row["rms_after"] = float(np.sqrt(np.mean(after[a:b, j - 1] ** 2)))
        rows.append(row)
    return rows


def whiteness(residual: np.ndarray, segment: np.ndarray, noise: np.ndarray, *, lags: int = LJUNG_BOX_LAGS,
              acf_lags: int = ACF_LAGS) -> dict[str, Any]:
    """Ljung-Box test per joint (``lags`` lags) and the structured share of the residual variance.

    ``structured_fraction`` = max(0, 1 - σ_noise²/var(r)): the part of the residual the sensor
    noise does not account for. ``acf``: the autocorrelation (lags 0..acf_lags) for the figure.
    """
    rows = []
    for j in range(N_JOINTS):
        x = residual[:, j]
        n = x.shape[0]
        rho = autocorrelation(x, max(lags, acf_lags))
        L = min(lags, n - 2)
        q = float(n * (n + 2) * np.sum(rho[1 : L + 1] ** 2 / (n - np.arange(1, L + 1))))
        p = float(stats.chi2.sf(q, L))
        var = float(np.var(x))
        structured = max(0.0, 1.0 - noise[j] ** 2 / var) if var > 0 else 0.0
        rows.append({"joint": j + 1, "ljung_box_Q": q, "p_value": p, "lags": L, "structured_fraction": structured,
                     "rms": float(np.sqrt(np.mean(x**2))), "noise": float(noise[j]), "acf": rho[: acf_lags + 1].tolist()})
    return {"joints": rows}


def high_frequency_excess(run: np.ndarray, baseline: np.ndarray, segment: np.ndarray, resolved: np.ndarray,
                          blocks: np.ndarray) -> list[dict[str, Any]]:
    """Does the run's residual change faster than the baseline's? Per joint, paired over time blocks.

    ``run`` and ``baseline`` (N, 6): residuals of two runs of the same experiment on the same
    samples; ``resolved`` (N, 6) bool: the samples the fits use; ``blocks``: contiguous block of
    each sample. Per block b the mean square of the first differences (within a segment, both
    samples resolved) of each run, v_run,b and v_base,b: the scatter of the sensor noise and of any
    torque that changes from one sample to the next. Under the null (the same arm, the same motion,
    another noise draw) l_b = ln(v_run,b / v_base,b) has mean zero in every block whatever the
    noise's level along the trajectory, so a one-sided t-test of the mean of l_b over the blocks
    (n_blocks - 1 degrees of freedom) tests for a fast torque the baseline does not have, robust to
    the autocorrelation within a block. Rows: joint, ratio exp(mean l_b), t, p_value, blocks.
    """
    ok = resolved[1:] & resolved[:-1] & (segment[1:] == segment[:-1])[:, None]
    d_run, d_base = np.diff(run, axis=0) ** 2, np.diff(baseline, axis=0) ** 2
    block = blocks[1:]
    rows = []
    for j in range(N_JOINTS):
        logs = []
        for b in np.unique(block):
            sel = (block == b) & ok[:, j]
            if sel.sum() < 8:
                continue
            v_run, v_base = float(np.mean(d_run[sel, j])), float(np.mean(d_base[sel, j]))
            if v_run > 0 and v_base > 0:
                logs.append(math.log(v_run / v_base))
        logs = np.asarray(logs)
        if logs.size < 3 or np.std(logs, ddof=1) == 0:
            rows.append({"joint": j + 1, "ratio": 1.0, "t": 0.0, "p_value": 1.0, "blocks": int(logs.size)})
            continue
        t = float(np.mean(logs) / (np.std(logs, ddof=1) / math.sqrt(logs.size)))
        rows.append({"joint": j + 1, "ratio": float(math.exp(np.mean(logs))), "t": t,
                     "p_value": float(stats.t.sf(t, logs.size - 1)), "blocks": int(logs.size)})
    return rows


def drift_trend(residual: np.ndarray, context: EffectContext, n_blocks: int = 20) -> list[dict[str, Any]]:
    """Slow drift per joint: the trend of the block-mean residual over time [N·m/min] and its p-value.

    Also the correlation of the residual with the model's viscous friction times elapsed time
    (a drifting viscous friction leaves that signature) and, if temperatures are logged, the
    block-mean trend against temperature.
    """
    blocks = contiguous_blocks(context.n_samples, n_blocks)
    out = []
    for j in range(N_JOINTS):
        t_mean = np.array([context.t[blocks == b].mean() for b in range(n_blocks) if np.any(blocks == b)])
        # mean residual weighted by the direction of the viscous friction (a viscous drift is odd in q̇)
        f = context.friction_viscous[:, j]
        sgn = np.sign(f)
        r_abs = np.array([np.mean(residual[blocks == b, j] * sgn[blocks == b]) for b in range(n_blocks) if np.any(blocks == b)])
        row = {"joint": j + 1}
        if t_mean.size >= 4 and np.ptp(t_mean) > 0:
            res = stats.linregress(t_mean / 60.0, r_abs)
            row.update(trend_per_min=float(res.slope), p_value=float(res.pvalue))
        if context.temperature is not None:
            T = np.array([context.temperature[blocks == b, j].mean() for b in range(n_blocks) if np.any(blocks == b)])
            if np.ptp(T) > 0:
                res = stats.linregress(T, r_abs)
                row.update(trend_per_K=float(res.slope), p_value_temperature=float(res.pvalue))
        out.append(row)
    return out


# --------------------------------------------------------------------------------------------
# the selector


@dataclasses.dataclass
class SelectedEffect:
    """One named effect: its kind, its terms fitted together, joints, magnitudes and evidence."""

    kind: str
    description: str
    terms: list[EffectTerm]
    values: list[np.ndarray]
    covariance: np.ndarray
    joints: list[int]
    torque: np.ndarray  # (N, 6) [N·m] fitted torque on the diagnosed samples
    evidence: dict[str, Any]
    pass_index: int
    fit: CandidateFit | None = None  # the joint fit of its terms (not serialised)

    @property
    def names(self) -> list[str]:
        return [n for t in self.terms for n in t.names]

    def term_summaries(self) -> list[dict[str, Any]]:
        out, start = [], 0
        for term, values in zip(self.terms, self.values):
            k = term.n_values
            cov = self.covariance[start : start + k, start : start + k]
            head = term.summary(values, cov)
            out.append({"term": term.label, "spec": term.spec(), "joints": list(term.joints), "names": list(term.names),
                        "values": [float(v) for v in values],
                        "values_std": [float(math.sqrt(max(c, 0.0))) for c in np.diag(cov)], **head})
            start += k
        return out


class EffectSelector:
    """Greedy, cross-validated selection of missing effects from a library of candidate terms.

    Parameters (keyword only, stored as given; see the module docstring for the procedure)
    ----------
    alpha:
        Family-wise significance level of each pass (Holm over every candidate x joint x setting).
    n_folds:
        Contiguous held-out folds (several splits).
    n_blocks:
        Contiguous batch-means blocks of the HAC covariance (rounded to a multiple of ``n_folds``).
    min_cv_reduction:
        Held-out share of the residual sum of squares a candidate term must remove.
    min_fold_agreement:
        Share of folds whose fit must point the same way as the full fit (stability), and whose
        held-out reduction must be positive.
    max_effects:
        At most this many greedy passes that name an effect.
    window_s:
        Window length of the window tables [s].
    unexplained_fraction:
        Structured share of the variance above which a joint's left-over residual may be
        reported unexplained (with windows that stand out).
    reversal_guard:
        (before, after) samples around each friction reversal left out of the fits, or None.
    refit_friction:
        Re-fit the model's asperity-friction levels as nuisance parameters with every candidate.
    min_window_reduction, min_effect_reduction:
        Dominance of a named effect: in its located windows its fitted torque must exceed what is
        left by the ratio at which an effect uncorrelated with the rest would cut the windows' rms
        by ``min_window_reduction`` (0.5: √3 x; judged on the torque, not on the rms before, which
        a base-model error of opposite sign in the same windows lowers), and held-out reduction
        on its joints.
    """

    def __init__(self, *, alpha: float = 0.01, n_folds: int = 5, n_blocks: int = 20, min_cv_reduction: float = 0.05,
                 min_fold_agreement: float = 0.8, max_effects: int = 3, window_s: float = 0.15,
                 unexplained_fraction: float = 0.3, reversal_guard: tuple[int, int] | None = (1, 3),
                 refit_friction: bool = True, min_window_reduction: float = 0.5, min_effect_reduction: float = 0.2):
        self.alpha = alpha
        self.n_folds = n_folds
        self.n_blocks = n_blocks
        self.min_cv_reduction = min_cv_reduction
        self.min_fold_agreement = min_fold_agreement
        self.max_effects = max_effects
        self.window_s = window_s
        self.unexplained_fraction = unexplained_fraction
        self.reversal_guard = reversal_guard
        self.refit_friction = refit_friction
        self.min_window_reduction = min_window_reduction
        self.min_effect_reduction = min_effect_reduction

    # ------------------------------------------------------------------------------ fit
    def fit(self, residual: np.ndarray, context: EffectContext, terms: Sequence[EffectTerm], *,
            sensor_noise: np.ndarray | None = None, baseline: np.ndarray | None = None,
            progress=None) -> "EffectSelector":
        """Locate, name (greedy passes) and check; sets the attributes ending in ``_``.

        ``sensor_noise`` (6,) [N·m]: the torque-sensing noise per joint from the data sheet (e.g.
        n K σ_i); only its ratios between joints are used (:meth:`_unexplained`).
        ``baseline`` (N, 6) [N·m]: the residual of a reference run of the same arm on the same
        samples, when ``residual`` is the run's minus it (a paired diagnosis): the high-frequency
        check then compares the run with the baseline block by block (:func:`high_frequency_excess`)
        instead of the joints with each other.
        """
        residual = np.asarray(residual, float)
        n = context.n_samples
        if residual.shape != (n, N_JOINTS):
            raise Rx90Error(f"residual has shape {residual.shape}, the context {n} samples x 6 joints", field="residual")
        if not np.all(np.isfinite(residual)):
            raise Rx90Error("the residual contains NaN or inf", field="residual")
        n_blocks = max(self.n_folds, (max(self.n_blocks, self.n_folds) // self.n_folds) * self.n_folds)
        if n < 4 * n_blocks:
            raise Rx90Error(f"only {n} samples: a diagnosis needs at least {4 * n_blocks}", field="t")
        blocks = contiguous_blocks(n, n_blocks)
        if self.reversal_guard is None:
            self.guard_ = np.zeros((n, N_JOINTS), bool)
        else:
            self.guard_ = reversal_guard(context, *self.reversal_guard)
        fit_weights = (~self.guard_).astype(float)
        nuisance = None
        if self.refit_friction and context.friction_columns is not None:
            asperity = [i for i, name in enumerate(context.friction_names) if name.startswith("T_aBL")]
            nuisance = context.friction_columns[:, :, asperity] if asperity else None
        self.nuisance_names_ = [context.friction_names[i] for i in asperity] if nuisance is not None else []
        self.noise_ = noise_floor(np.where(self.guard_, 0.0, residual), context.segment)
        self.masks_ = regime_masks(context)
        self.residual_before_ = residual
        def columns_of(term):  # recomputed when needed (each term once a pass): (N, 6, k) per term adds up on long data
            return term.columns(context)

        remaining = list(terms)
        current = residual.copy()
        self.effects_: list[SelectedEffect] = []
        self.passes_: list[dict[str, Any]] = []
        for pass_index in range(self.max_effects + 1):
            if progress:
                progress(f"pass {pass_index + 1}: {len(remaining)} candidates")
            weights = 1.0 / np.maximum(np.sqrt(np.mean((current * fit_weights) ** 2, axis=0)), 1e-12)
            fits = []
            for term in remaining:
                X = columns_of(term)
                energy = np.einsum("njk,njk->", X, X)
                if energy <= 0 or np.einsum("njk,njk->", X * fit_weights[:, :, None], X) < 0.5 * energy:
                    continue  # mostly where the log cannot resolve it (at reversals)
                fit = fit_candidate(term, X, current, weights, blocks, n_blocks, self.n_folds, fit_weights,
                                    nuisance)
                if fit is not None:
                    fits.append(fit)
            self._judge(fits, context, n_blocks)
            record = {"pass": pass_index + 1, "n_candidates": len(fits), "n_significant": sum(f.significant for f in fits),
                      "ranking": [f.as_dict() for f in sorted(fits, key=lambda f: f.delta_ic)[:12]], "not_dominant": []}
            self.passes_.append(record)
            effect = None
            excluded: set[str] = set()
            while pass_index < self.max_effects:
                contenders = self._choose([f for f in fits if f.term.group not in excluded], weights, context)
                if not contenders:
                    break
                # kinds about as large compete on their terms refitted together (one fit per kind, the
                # Gaussian ΔIC: every joint's relative shrink weighs, not a sum over separate terms)
                refits = [self._refit(kind, chosen, current, context, columns_of, blocks, n_blocks, weights, fits,
                                      pass_index, fit_weights, nuisance, pool=remaining)
                          for kind, chosen in contenders]
                common = _common_ic([e.fit for e in refits])
                candidate = refits[int(np.argmin(common))]
                kind = candidate.kind
                if len(refits) > 1:
                    candidate.evidence["contenders"] = [{"kind": e.kind, "delta_ic_common": _finite(ic),
                                                         "delta_ic": e.evidence["delta_ic"]} for e, ic in zip(refits, common)]
                ev = candidate.evidence
                if ev["window_dominance"] >= self._min_dominance() and ev["cv_reduction"] >= self.min_effect_reduction:
                    effect = candidate
                    break
                # significant, but it does not dominate anywhere: structure it only partly explains
                record["not_dominant"].append({"kind": kind, "joints": candidate.joints,
                                               "window_reduction": ev["window_reduction"],
                                               "window_dominance": ev["window_dominance"],
                                               "cv_reduction": ev["cv_reduction"]})
                excluded.add(kind)
            if effect is None:
                record["named"] = None
                break
            record["named"] = effect.kind
            self.effects_.append(effect)
            current = current - effect.torque
            remaining = [t for t in remaining if not any(t == c for c in effect.terms)]
        self.residual_after_ = current
        resolved_before, resolved_after = residual * fit_weights, current * fit_weights
        self.whiteness_before_ = whiteness(resolved_before, context.segment, self.noise_)
        self.whiteness_after_ = whiteness(resolved_after, context.segment, self.noise_)
        self.regime_rms_before_ = regime_rms(residual, self.masks_)
        self.regime_rms_after_ = regime_rms(current, self.masks_)
        self.bands_before_ = band_rms(residual, context)
        self.bands_after_ = band_rms(current, context)
        self.worst_windows_ = worst_windows(resolved_before, context, self.noise_, window_s=self.window_s, masks=self.masks_,
                                            after=resolved_after)
        self.drift_before_ = drift_trend(resolved_before, context)
        self.residual_refit_ = _refit_nuisance(current, nuisance, fit_weights) * fit_weights
        paired = None
        if baseline is not None:
            baseline = np.asarray(baseline, float)
            if baseline.shape != residual.shape:
                raise Rx90Error(f"baseline residual has shape {baseline.shape}, expected {residual.shape}", field="baseline")
            paired = high_frequency_excess(current + baseline, baseline, context.segment, fit_weights > 0, blocks)
        self.high_frequency_ = paired
        self.unexplained_ = self._unexplained(self.residual_refit_, context, sensor_noise, paired)
        return self

    def _min_dominance(self) -> float:
        """Smallest window dominance (fitted torque rms / what is left, in the located windows):
        the ratio at which an effect uncorrelated with the rest reduces the windows' rms by
        ``min_window_reduction`` (0.5: √3)."""
        keep = 1.0 - min(max(self.min_window_reduction, 0.0), 0.999999)
        return math.sqrt(max(1.0 / keep**2 - 1.0, 0.0))

    def _judge(self, fits: list[CandidateFit], context: EffectContext, n_blocks: int) -> None:
        """Significance (Holm over the pass), relevance, held-out reduction, stability, ΔIC."""
        p_combined = []
        for f in fits:
            head = f.summary()
            margin = f.term.minimum_magnitude(context)
            f.relevance_margin = margin
            sd = head["std"]
            if margin > 0:
                excess = abs(head["magnitude"]) - margin
                t_rel = excess / sd if sd > 0 else (math.inf if excess > 0 else -math.inf)
                f.p_relevance = float(stats.t.sf(t_rel, max(n_blocks - 1, 1)))
            else:
                f.p_relevance = 0.0
            p_combined.append(max(f.p_value, f.p_relevance))  # intersection-union: nonzero AND beyond the margin
        adjusted = holm_adjust(p_combined)
        for f, p in zip(fits, adjusted):
            f.p_adjusted = float(p)
            reasons = []
            if not p < self.alpha:
                reasons.append(f"Holm-adjusted p {p:.3g} >= {self.alpha:g} (Wald p {f.p_value:.2g}, "
                               f"beyond the {f.relevance_margin:.3g} margin p {f.p_relevance:.2g})")
            if not f.cv_reduction >= self.min_cv_reduction:
                reasons.append(f"held-out reduction {f.cv_reduction:.3f} < {self.min_cv_reduction:g}")
            if f.fold_reductions.size and np.mean(f.fold_reductions > 0) < self.min_fold_agreement:
                reasons.append(f"held-out reduction positive in only {np.mean(f.fold_reductions > 0):.0%} of folds")
            if f.sign_agreement < self.min_fold_agreement:
                reasons.append(f"fold fits agree in only {f.sign_agreement:.0%}")
            if not f.delta_ic < 0:
                reasons.append(f"ΔIC {f.delta_ic:.1f} >= 0")
            f.significant = not reasons
            f.reason = "; ".join(reasons) if reasons else "significant"

    def _choose(self, fits: list[CandidateFit], weights: np.ndarray, context: EffectContext):
        """The contenders for the largest significant effect kind, [(kind, its chosen fits)].

        Per kind and joint (or motor) the best grid setting (:func:`_better_setting`: of settings
        with as many magnitudes the one that leaves the least residual, else the robust ΔIC); the
        kind's size is the torque its terms explain, Σ_j ΔSS_j / T_max,j² (normalised torque, so joints compare); the kinds
        within ``SIZE_TIE`` of the largest contend, best summed ΔIC first. The caller refits each
        contender's terms together and keeps the most parsimonious by the Gaussian ΔIC of that
        joint fit (a nested, larger candidate does not beat a smaller one that explains the same,
        and a kind split into one term per joint does not beat one mechanism that explains all
        those joints at once: a heavier head is not four motor-constant errors). Empty when
        nothing is significant.
        """
        best_per: dict[tuple[str, tuple[int, ...], Any], CandidateFit] = {}
        for f in fits:
            if not f.significant:
                continue
            settings = f.term.spec()
            unit = settings.get("joint", settings.get("motor", None))
            key = (f.term.group, f.joints, unit)
            if key not in best_per or _better_setting(f, best_per[key]):
                best_per[key] = f
        if not best_per:
            return []
        size: dict[str, float] = {}
        ic: dict[str, float] = {}
        members: dict[str, list[CandidateFit]] = {}
        t_max = context.max_joint_torque
        for (group, _, _), f in best_per.items():
            explained = sum(max(f.ss_before[j] - f.ss_after[j], 0.0) / (weights[j - 1] * t_max[j - 1]) ** 2 for j in f.joints)
            size[group] = size.get(group, 0.0) + explained
            ic[group] = ic.get(group, 0.0) + f.delta_ic
            members.setdefault(group, []).append(f)
        largest = max(size.values())
        contenders = sorted((g for g in size if size[g] >= (1.0 - SIZE_TIE) * largest), key=lambda g: ic[g])
        out = []
        for kind in contenders:
            # keep the kind's terms only where no other kind explains the same joints better: those
            # joints are left to a later pass
            chosen = []
            for f in members[kind]:
                rivals = [g for g in best_per.values() if g.term.group != kind and g.joints == f.joints]
                if not any(g.delta_ic < f.delta_ic for g in rivals):
                    chosen.append(f)
            chosen = chosen or members[kind][:1]
            out.append((kind, sorted(chosen, key=lambda f: f.delta_ic)))
        return out

    def _harmonics(self, kind, terms, current, context, columns_of, blocks, n_blocks, weights, fit_weights, nuisance,
                   pool) -> list[EffectTerm]:
        """``terms`` of a kind whose settings may act together (``harmonics``: a ripple's orders) with
        the kind's further terms from ``pool`` that are significant on what the terms leave (forward
        selection within the kind, Holm over the kind's candidates of each round, best per motor);
        likewise the terms of its ``companions`` kinds on the effect's joints (a friction level's own
        pre-sliding)."""
        terms = list(terms)
        first = type(terms[0])
        groups = ({kind} if first.harmonics else set()) | set(first.companions)
        joints = {j for t in terms for j in t.joints}
        for _ in range(3):
            columns = np.concatenate([columns_of(t) for t in terms], axis=2)
            fit = fit_candidate(_CompositeTerm(terms), columns, current, weights, blocks, n_blocks, self.n_folds,
                                fit_weights, nuisance)
            if fit is None:
                break
            left = current - np.einsum("njk,k->nj", columns, fit.values)
            extra = [fit_candidate(t, columns_of(t), left, weights, blocks, n_blocks, self.n_folds, fit_weights, nuisance)
                     for t in pool if t.group in groups and (t.group == kind or set(t.joints) <= joints)
                     and not any(t == u for u in terms)]
            extra = [f for f in extra if f is not None]
            self._judge(extra, context, n_blocks)
            best: dict[Any, CandidateFit] = {}
            for f in extra:
                unit = f.term.spec().get("motor", f.term.spec().get("joint"))
                if f.significant and (unit not in best or f.delta_ic < best[unit].delta_ic):
                    best[unit] = f
            if not best:
                break
            terms += [f.term for f in best.values()]
        return terms

    def _refit(self, kind, chosen, current, context, columns_of, blocks, n_blocks, weights, fits, pass_index,
               fit_weights, nuisance, pool=()) -> SelectedEffect:
        terms = [f.term for f in chosen]
        if type(terms[0]).harmonics or type(terms[0]).companions:
            terms = self._harmonics(kind, terms, current, context, columns_of, blocks, n_blocks, weights, fit_weights,
                                    nuisance, pool)
        composite = _CompositeTerm(terms)
        columns = np.concatenate([columns_of(t) for t in terms], axis=2)
        joint_fit = fit_candidate(composite, columns, current, weights, blocks, n_blocks, self.n_folds, fit_weights,
                                  nuisance)
        values = composite.split(joint_fit.values)
        torque = np.einsum("njk,k->nj", columns, joint_fit.values)
        after = current - torque
        # joints on which the effect matters: a significant, held-out-positive reduction there
        joints = []
        per_joint = {}
        n_tests = len(joint_fit.joints)
        for j in joint_fit.joints:
            single = np.zeros((context.n_samples, N_JOINTS, 1))
            single[:, j - 1, 0] = torque[:, j - 1]
            jf = fit_candidate(composite, single, current, weights, blocks, n_blocks, self.n_folds, fit_weights, nuisance)
            keep = fit_weights[:, j - 1] > 0
            s0 = float(np.sum(current[keep, j - 1] ** 2))
            s1 = float(np.sum(after[keep, j - 1] ** 2))
            explained = 1.0 - s1 / s0 if s0 > 0 else 0.0
            ok = jf is not None and jf.p_value * n_tests < self.alpha and jf.cv_reduction > 0 and explained >= 0.02
            per_joint[j] = {"rms_before": math.sqrt(s0 / max(keep.sum(), 1)), "rms_after": math.sqrt(s1 / max(keep.sum(), 1)),
                            "explained_fraction": explained, "p_value": None if jf is None else _finite(jf.p_value),
                            "cv_reduction": None if jf is None else _finite(jf.cv_reduction), "significant": bool(ok)}
            if ok:
                joints.append(j)
        if not joints:  # the combined fit is significant as a whole: report its strongest joint
            joints = [max(per_joint, key=lambda j: per_joint[j]["explained_fraction"])]
        # the located windows: where the effect's torque is largest against what stays unexplained on its
        # joint; before and after with the model's asperity levels re-fitted (as every candidate is judged)
        before_adj = _refit_nuisance(current, nuisance, fit_weights) * fit_weights
        after_adj = _refit_nuisance(after, nuisance, fit_weights) * fit_weights
        remaining_rms = np.sqrt(np.mean(after_adj**2, axis=0))
        windows = worst_windows(before_adj, context, self.noise_, window_s=self.window_s, n=5, joints=joints,
                                score=before_adj - after_adj, masks=self.masks_, after=after_adj, scale=remaining_rms)
        ss_b = sum(w["rms"] ** 2 for w in windows)
        ss_a = sum(w.get("rms_after", 0.0) ** 2 for w in windows)
        ss_e = sum(w.get("score_rms", 0.0) ** 2 for w in windows)
        ranking = sorted(fits, key=lambda f: f.delta_ic)
        competitors = []
        seen = set()
        for f in ranking:
            if f.term.kind == kind or f.term.kind in seen or not math.isfinite(f.delta_ic):
                continue
            seen.add(f.term.kind)
            competitors.append({"term": f.term.label, "delta_ic": f.delta_ic, "cv_reduction": f.cv_reduction,
                                "significant": f.significant})
            if len(competitors) >= 4:
                break
        evidence = {
            "pass": pass_index + 1,
            "p_value": _finite(joint_fit.p_value),
            "p_adjusted_best_term": _finite(chosen[0].p_adjusted),
            "F": _finite(joint_fit.F),
            "delta_ic": _finite(joint_fit.delta_ic),
            "delta_ic_gaussian": _finite(joint_fit.delta_ic_gaussian),
            "cv_reduction": _finite(joint_fit.cv_reduction),
            "fold_reductions": [_finite(v) for v in joint_fit.fold_reductions],
            "sign_agreement": _finite(joint_fit.sign_agreement),
            "fold_magnitude_ratio": [_finite(v) for v in joint_fit.fold_projection],
            "n_eff": {str(j): v for j, v in joint_fit.n_eff.items()},
            "n_candidates": len(fits),
            "alpha": self.alpha,
            "terms": [f.as_dict() for f in chosen],
            "harmonics_added": [t.label for t in terms[len(chosen):]],
            "per_joint": {str(j): v for j, v in per_joint.items()},
            "windows": windows,
            "window_rms_before": math.sqrt(ss_b / max(len(windows), 1)),
            "window_rms_after": math.sqrt(ss_a / max(len(windows), 1)),
            "window_reduction": 1.0 - math.sqrt(ss_a / ss_b) if ss_b > 0 else 0.0,
            "window_dominance": math.sqrt(ss_e / ss_a) if ss_a > 0 else (math.inf if ss_e > 0 else 0.0),
            "next_best_other_kinds": competitors,
        }
        return SelectedEffect(kind=kind, description=type(terms[0]).description, terms=terms, values=values,
                              covariance=joint_fit.covariance, joints=sorted(joints), torque=torque, evidence=evidence,
                              pass_index=pass_index, fit=joint_fit)

    def _unexplained(self, current: np.ndarray, context: EffectContext, sensor_noise: np.ndarray | None = None,
                     paired: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
        """Joints whose residual is still structured after the last pass, with the windows where it sits.

        ``current``: the residual after the named effects and a re-fit of the model's asperity
        levels, zero at unresolved samples. Two ways a joint is reported:

        * **windows that stand out**: its residual fails the Ljung-Box test (at alpha/6), its
          variance exceeds the noise floor by the structured share ``unexplained_fraction``, and
          some windows have an rms above ``LOCAL_EXCESS`` times the joint's median window rms and
          beyond chance against the noise floor (chi², Bonferroni over windows and joints);
        * **high-frequency residual beyond the sensor** (with ``sensor_noise``): the sample-to-sample
          scatter of the residual (the first-difference noise floor, :func:`noise_floor`) is more
          than ``HF_EXCESS`` times what the quietest joint shows relative to its data-sheet torque
          noise. The log's filtering is the same on every joint, so that ratio is the sensor's;
          a joint far above it carries torque that changes faster than any model term: impacts in
          a backlash, cogging, a loose part. Its windows: where the first differences are largest.
          With a baseline run (``paired``, :func:`high_frequency_excess`) the run's scatter is
          compared with the baseline's on the same blocks instead: a one-sided paired t-test of
          the blocks' log variance ratios at alpha/6 (Bonferroni over the joints).

        The windows listed are the joint's worst, ranked, down to half the threshold, each marked
        ``stands_out`` when above it (a burst just under the line sits beside one just over it);
        a structured but diffuse residual (the model's general accuracy) is left to the whiteness
        report.
        """
        out = []
        white = whiteness(current, context.segment, self.noise_)["joints"]
        fs = context.sample_rate_hz
        length = max(4, int(round(self.window_s * fs)))
        starts, rms = window_rms(current, context.segment, length, max(1, length // 2))
        n_windows = max(int(starts.size), 1)
        limit = stats.chi2.isf(self.alpha / (n_windows * N_JOINTS), length) / length
        hf_ratio = np.zeros(N_JOINTS)
        hf_flag = np.zeros(N_JOINTS, bool)
        if paired is not None:
            hf_ratio = np.array([row["ratio"] for row in paired])
            hf_flag = np.array([row["p_value"] < self.alpha / N_JOINTS for row in paired])
        elif sensor_noise is not None:
            spec = np.asarray(sensor_noise, float)
            scatter = noise_floor(current, context.segment)
            ratio = np.where(spec > 0, scatter / np.where(spec > 0, spec, 1.0), np.nan)
            if np.any(np.isfinite(ratio)) and np.nanmin(ratio) > 0:
                hf_ratio = np.nan_to_num(ratio / np.nanmin(ratio))
                hf_flag = hf_ratio >= HF_EXCESS
        for row in white:
            j = row["joint"]
            structured = row["p_value"] < self.alpha / N_JOINTS and row["structured_fraction"] >= self.unexplained_fraction
            base = float(np.median(rms[:, j - 1])) if rms.shape[0] else 0.0
            threshold = max(LOCAL_EXCESS * base, math.sqrt(limit) * self.noise_[j - 1])
            flagged = rms[:, j - 1] > threshold
            high_frequency = bool(hf_flag[j - 1])
            if not ((structured and np.any(flagged)) or high_frequency):
                continue
            if structured and np.any(flagged):
                windows = worst_windows(current, context, self.noise_, window_s=self.window_s, n=8, joints=[j],
                                        masks=self.masks_)
                windows = [w | {"stands_out": w["rms"] > threshold} for w in windows if w["rms"] > 0.5 * threshold]
                kind = "windows"
            else:
                step = np.zeros_like(current)
                step[1:] = np.diff(current, axis=0) / math.sqrt(2.0)
                step[1:][context.segment[1:] != context.segment[:-1]] = 0.0
                windows = worst_windows(step, context, self.noise_, window_s=self.window_s, n=8, joints=[j],
                                        masks=self.masks_)
                for w in windows:
                    w["what"] = "rms of the first differences / sqrt(2) (high-frequency part)"
                kind = "high_frequency"
            share = float(np.sum(rms[flagged, j - 1] ** 2) / max(np.sum(rms[:, j - 1] ** 2), 1e-300))
            out.append({"joint": j, "structured_fraction": row["structured_fraction"], "ljung_box_p": row["p_value"],
                        "rms": row["rms"], "noise": row["noise"], "window_threshold": threshold,
                        "flagged_window_share": float(np.mean(flagged)), "flagged_energy_share": share,
                        "high_frequency_excess": float(hf_ratio[j - 1]), "found_by": kind,
                        "windows": windows,
                        "note": ("structured residual that no catalogue effect explains significantly" if kind == "windows"
                                 else (f"high-frequency residual {hf_ratio[j - 1]:.2f} x the baseline's variance (paired "
                                       f"blocks, p = {paired[j - 1]['p_value']:.2g})" if paired is not None else
                                       f"high-frequency residual {hf_ratio[j - 1]:.1f} x the sensor noise the quietest joint "
                                       "shows") + " (backlash impacts, cogging, a loose part?); no catalogue effect explains it")})
        return out

    # ------------------------------------------------------------------------------ results
    def _check(self):
        if not hasattr(self, "effects_"):
            raise Rx90Error("the selector is not fitted yet; call fit first")

    def effects_summary(self) -> list[dict[str, Any]]:
        """The named effects as JSON-able rows, in the order they were named.

        Each row: ``name`` (the kind), ``description``, ``joints``, ``magnitude`` and ``std`` (one
        per term, the term's headline), ``unit``, ``terms`` (each term's spec, joints, values and
        their std), ``passes`` and ``evidence`` (of the pass that named it; a kind named again in a
        later pass, on other joints, is merged into its first row with that pass's evidence under
        ``evidence["later_passes"]``).
        """
        self._check()
        rows: list[dict[str, Any]] = []
        by_kind: dict[str, dict[str, Any]] = {}
        for e in self.effects_:
            terms = e.term_summaries()
            if e.kind in by_kind:
                row = by_kind[e.kind]
                row["terms"] += terms
                row["joints"] = sorted(set(row["joints"]) | set(e.joints))
                row["passes"].append(e.pass_index + 1)
                row["evidence"].setdefault("later_passes", []).append(e.evidence)
                continue
            row = {"name": e.kind, "description": e.description, "joints": sorted(e.joints),
                   "unit": terms[0]["unit"], "terms": terms, "passes": [e.pass_index + 1], "evidence": e.evidence}
            by_kind[e.kind] = row
            rows.append(row)
        for row in rows:  # terms in joint order; magnitude[i] and std[i] belong to terms[i]
            row["terms"].sort(key=lambda t: (t["joints"], t["term"]))
            row["magnitude"] = [t["magnitude"] for t in row["terms"]]
            row["std"] = [t["std"] for t in row["terms"]]
        return rows
