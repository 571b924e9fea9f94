"""Friction parameter estimation from Stribeck plateaus (thesis 3.2.2, 3.5.2, 3.6, 3.7), no I/O.

Input is plateau data (``stribeck/1``): the mean joint torque ``tau`` [N·m] over each
constant-velocity plateau ``qd`` [rad/s], both directions, possibly repeated. Fitters follow the
scikit-learn shape: ``__init__`` stores settings only, ``fit`` validates, computes, sets attributes
ending in ``_`` and returns ``self``; later methods check that ``fit`` ran.

Public API
----------
::

    StribeckFit(kind="gear"|"bearing", *, fast_velocity=0.5, n_starts=3)
           .fit(qd, tau, tau_std=None)
        -> model_, params_, std_, rms_log_error_, viscous_start_, asymmetry_, n_plateaus_;
           .predict(qd), .rms_log_error(qd, tau)
    ClassicFit(*, stribeck=True, asymmetric=False, max_velocity=None, n_starts=3)
           .fit(qd, tau, tau_std=None)
        -> model_, params_, std_, rms_log_error_, n_plateaus_;
           .predict(qd), .rms_log_error(qd, tau)
    WristStribeckFit(*, fast_velocity=0.5, kinds={"a": "gear", "b": "bearing", "c": "gear"},
                     n_starts=3).fit(joint, qd5, qd6, tau, tau_std=None)
        -> models_, fits_, params_, std_, rms_log_error_, presliding_offsets_,
           presliding_offsets_std_
    fit_temperature(qd, tau, temperature_degC, base_model, *, reference_temperature_degC=None,
                    temperature_tolerance_degC=1.0) -> TemperatureFitResult
    rms_log_error(predicted, measured)

Fitting procedure (thesis 3.6 with its hand-tuned steps 2 and 4 automated)
--------------------------------------------------------------------------
The models are odd in q̇, so both directions are pooled: the residual of a plateau at -q̇ is the
residual at +q̇ of the data sign(q̇)·tau (fitting on |q̇| and sign(q̇)·tau); the per-direction
difference is reported in ``asymmetry_`` rather than modelled.

1. Viscous start (3.54-3.59), gear models: log-log linear least squares of the plateaus with
   |q̇| >= ``fast_velocity`` gives 1-δv and ln c_v. (A bearing's T_vl saturates instead, so its
   grid spans ln q̇_l too; the fast plateaus are required for both.)
2. Coarse grid over the nonlinear parameters (gear: ln q̇_s x δa at that δv; bearing: ln q̇_s x δa
   x ln q̇_l); at each point the magnitudes (T_aBL, c_v) or (T_aBL, T_vl) follow in closed form
   from weighted linear least squares (3.60-3.64).
3. Bounded local refinement (scipy ``least_squares``, trust-region reflective) of the nonlinear
   parameters, δv included, from the best ``n_starts`` grid points, the magnitudes again in
   closed form at every evaluation (variable projection).
4. The objective is the relative error: weights 1/|tau| (or 1/tau_std when given), so the
   residual (T_model - tau)/tau stays linear in the magnitudes and the low-velocity plateaus
   count as much as the fast ones (thesis fig. 3.13). Uncertainty: the Jacobian of the weighted
   residual with respect to all parameters at the optimum, covariance s²(JᵀJ)⁻¹ with
   s² = SSR/(n - n_parameters).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping

import numpy as np
from scipy.optimize import least_squares

from rx90.errors import Rx90Error
from rx90.model.friction.models import (
    BearingFriction,
    ClassicFriction,
    GearFriction,
    SlidingModel,
    celsius_to_kelvin,
    viscosity_temperature_factor,
)

__all__ = [
    "StribeckFit",
    "ClassicFit",
    "WristStribeckFit",
    "TemperatureFitResult",
    "fit_temperature",
    "rms_log_error",
]

_MODEL_CLASS = {"gear": GearFriction, "bearing": BearingFriction}
_STRIBECK_POWER_GRID = (0.2, 0.3, 0.4, 0.5, 0.7, 1.0, 1.4, 2.0)
_STRIBECK_POWER_BOUNDS = (0.1, 4.0)
_VISCOUS_POWER_BOUNDS = (-1.0, 0.95)  # 1 - δv between 0.05 and 2
_CLASSIC_POWER_GRID = (0.25, 0.33, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
_CLASSIC_POWER_BOUNDS = (0.1, 5.0)


# --------------------------------------------------------------------------------------------
# validation


def _as_vector(name: str, values, n: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise Rx90Error(f"expected a 1-D array of plateau values, got shape {array.shape}",
                        field=name)
    if n is not None and array.shape[0] != n:
        raise Rx90Error(f"expected {n} values (one per plateau), got {array.shape[0]}",
                        field=name)
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise Rx90Error(f"contains NaN or inf at plateau {int(bad[0])} "
                        f"({bad.size} of {array.shape[0]} values); expected finite numbers",
                        field=name)
    return array


def _validate_plateaus(qd, tau, tau_std=None):
    qd = _as_vector("qd", qd)
    tau = _as_vector("tau", tau, qd.shape[0])
    zero = np.flatnonzero(qd == 0.0)
    if zero.size:
        raise Rx90Error(f"plateau {int(zero[0])} has qd = 0; Stribeck plateaus need a nonzero "
                        "constant velocity [rad/s]", field="qd")
    if tau_std is not None:
        tau_std = _as_vector("tau_std", tau_std, qd.shape[0])
        if np.any(tau_std <= 0.0):
            raise Rx90Error("must be > 0 where given (it weights the fit); "
                            f"smallest is {tau_std.min():g} N·m", field="tau_std")
    return qd, tau, tau_std


def _check_opposes_motion(qd, tau, what: str = "tau") -> None:
    folded = np.sign(qd) * tau
    bad = np.flatnonzero(folded <= 0.0)
    if bad.size:
        i = int(bad[0])
        raise Rx90Error(
            f"friction must oppose the motion, sign(qd)·{what} > 0, for the odd sliding model; "
            f"{bad.size} plateau(s) are not, e.g. plateau {i}: qd = {qd[i]:g} rad/s, "
            f"{what} = {tau[i]:g} N·m", field=what)


def _count_distinct(values: np.ndarray) -> int:
    ordered = np.sort(values)
    if ordered.size == 0:
        return 0
    tolerance = 1e-9 * max(float(np.max(np.abs(ordered))), 1e-300)
    return 1 + int(np.count_nonzero(np.diff(ordered) > tolerance))


def _check_enough_plateaus(speeds: np.ndarray, n_parameters: int, model: str) -> int:
    n_distinct = _count_distinct(speeds)
    if n_distinct <= n_parameters:
        raise Rx90Error(
            f"too few plateaus for the {model} model: {n_distinct} distinct velocities, need "
            f"more than its {n_parameters} parameters", field="qd")
    return n_distinct


#: Distinct plateaus with |q̇| >= fast_velocity each model needs to fix its viscous part. The gear
#: model's step 1 (3.54-3.59) fits the slope 1 - δv of ln T against ln q̇ on them: two at least. The
#: bearing model (3.46) has no such step: its saturating viscous term T_vl (1 - exp(-q̇/q̇_l)) is
#: fitted with the rest, and one fast plateau fixes its level T_vl against the slower ones that
#: fix the Stribeck part (a wrist bearing whose friction at 0.6-1.3 rad/s lies within the noise
#: leaves only one fast plateau with a sign: fleet robots 1982, 5947, 6211).
_FAST_PLATEAUS_NEEDED = {"gear": 2, "bearing": 1}


def _check_fast_plateaus(speeds: np.ndarray, fast_velocity: float, kind: str = "gear") -> np.ndarray:
    fast = speeds >= fast_velocity
    needed = _FAST_PLATEAUS_NEEDED[kind]
    if _count_distinct(speeds[fast]) < needed:
        raise Rx90Error(
            f"no plateau fast enough to fix the viscous part of the {kind} model: need at least "
            f"{needed} distinct |qd| >= {fast_velocity:g} rad/s, found {_count_distinct(speeds[fast])} "
            f"(fastest {speeds.max():g} rad/s)", field="qd")
    return fast


def rms_log_error(predicted, measured) -> float:
    """sqrt(mean(ln(|predicted|/|measured|)²)): the relative misfit of thesis fig. 3.13 [-]."""
    predicted = np.abs(np.asarray(predicted, dtype=float))
    measured = np.abs(np.asarray(measured, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.log(predicted / measured)
    return float(np.sqrt(np.mean(log_ratio**2)))


# --------------------------------------------------------------------------------------------
# separable least squares engine (variable projection)


@dataclasses.dataclass
class _SeparableProblem:
    """min over θ of ||w ⊙ (A(θ) p̂(θ) - τ)||² with p̂(θ) the closed-form linear solution."""

    build: Callable[[np.ndarray], SlidingModel]  # θ -> model (its linear values are ignored)
    qd: np.ndarray
    tau: np.ndarray
    weights: np.ndarray

    def columns(self, theta) -> np.ndarray:
        return self.build(np.asarray(theta, dtype=float)).linear_columns(self.qd)

    def solve(self, theta):
        weighted = self.columns(theta) * self.weights[:, None]
        target = self.tau * self.weights
        values, *_ = np.linalg.lstsq(weighted, target, rcond=None)
        return values, weighted @ values - target

    def residual(self, theta) -> np.ndarray:
        try:
            return self.solve(theta)[1]
        except Rx90Error:  # θ outside the model's domain
            return np.full(self.tau.shape, 1e6)

    def cost(self, theta) -> float:
        try:
            residual = self.solve(theta)[1]
        except (Rx90Error, np.linalg.LinAlgError):
            return math.inf
        value = float(residual @ residual)
        return value if math.isfinite(value) else math.inf


def _minimise(problem: _SeparableProblem, grid: np.ndarray, lower, upper, n_starts: int):
    """Coarse grid, then bounded local least squares from the best grid points."""
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    costs = np.array([problem.cost(theta) for theta in grid])
    order = np.argsort(costs)
    best_theta, best_cost = None, math.inf
    margin = 1e-6 * (upper - lower)
    for index in order[:max(1, n_starts)]:
        if not math.isfinite(costs[index]):
            break
        start = np.clip(grid[index], lower + margin, upper - margin)
        result = least_squares(problem.residual, start, bounds=(lower, upper), method="trf",
                               x_scale="jac", max_nfev=300)
        cost = float(result.fun @ result.fun)
        if cost < best_cost:
            best_theta, best_cost = result.x, cost
    if best_theta is None:
        raise Rx90Error("no admissible starting point for the friction fit; check the plateau "
                        "data", field="tau")
    return best_theta, best_cost


def _parameter_std(predict: Callable[[dict], np.ndarray], params: dict, tau: np.ndarray,
                   weights: np.ndarray) -> dict:
    """std of every parameter from the weighted-residual Jacobian, scaled by s² = SSR/dof."""
    names = list(params)
    values = np.array([params[name] for name in names], dtype=float)

    def weighted_residual(vector):
        return (predict(dict(zip(names, vector))) - tau) * weights

    residual = weighted_residual(values)
    jacobian = np.empty((tau.shape[0], len(names)))
    for k in range(len(names)):
        step = 1e-6 * max(abs(values[k]), 1e-6)
        up, down = values.copy(), values.copy()
        up[k] += step
        down[k] -= step
        jacobian[:, k] = (weighted_residual(up) - weighted_residual(down)) / (2.0 * step)
    dof = tau.shape[0] - len(names)
    if dof <= 0:
        return {name: math.nan for name in names}
    variance = float(residual @ residual) / dof
    covariance = variance * np.linalg.pinv(jacobian.T @ jacobian)
    return {name: float(np.sqrt(max(covariance[k, k], 0.0))) for k, name in enumerate(names)}


def _check_fitted(estimator, attribute: str) -> None:
    if not hasattr(estimator, attribute):
        raise Rx90Error(f"{type(estimator).__name__} is not fitted yet; call fit() first",
                        field=attribute)


# --------------------------------------------------------------------------------------------
# new model (thesis 3.48 / 3.46)


class StribeckFit:
    """Fit a gear (3.40/3.48) or bearing (3.46) friction model to Stribeck plateaus (thesis 3.6).

    Parameters (keyword settings, stored only)
    ----------
    kind:
        ``"gear"`` (T_aBL, q̇_s, δa, c_v, δv) or ``"bearing"`` (T_aBL, q̇_s, δa, T_vl, q̇_l).
    fast_velocity:
        Plateaus with |q̇| >= this [rad/s] fix the viscous part in step 1 (thesis: 0.5 to 4.5).
    n_starts:
        Local refinements started from the best grid points.

    Attributes after ``fit``
    ------------------------
    ``model_`` (GearFriction | BearingFriction), ``params_`` and ``std_`` (dicts by field name),
    ``rms_log_error_`` on the fit data, ``viscous_start_`` (step-1 ``{"c_v", "delta_v"}``, gear
    only), ``asymmetry_`` (magnitude name -> (value from the q̇ > 0 plateaus - value from the
    q̇ < 0 ones) / pooled value, nonlinear parameters fixed; NaN when a direction has too few
    plateaus), ``n_plateaus_`` (distinct |q̇|).
    """

    def __init__(self, kind: str = "gear", *, fast_velocity: float = 0.5, n_starts: int = 3):
        self.kind = kind
        self.fast_velocity = fast_velocity
        self.n_starts = n_starts

    # -- fit ---------------------------------------------------------------------------------
    def fit(self, qd, tau, tau_std=None) -> StribeckFit:
        """Fit on plateau velocities ``qd`` [rad/s] and mean torques ``tau`` [N·m]."""
        if self.kind not in _MODEL_CLASS:
            raise Rx90Error(f"expected 'gear' or 'bearing', got {self.kind!r}", field="kind")
        qd, tau, tau_std = _validate_plateaus(qd, tau, tau_std)
        speeds = np.abs(qd)
        self.n_plateaus_ = _check_enough_plateaus(speeds, 5, self.kind)
        fast = _check_fast_plateaus(speeds, self.fast_velocity, self.kind)
        _check_opposes_motion(qd, tau)
        weights = 1.0 / tau_std if tau_std is not None else 1.0 / np.abs(tau)

        lower, upper, grid, build = self._search_space(speeds, np.abs(tau), fast)
        problem = _SeparableProblem(build, qd, tau, weights)
        theta, _ = _minimise(problem, grid, lower, upper, self.n_starts)
        values, _ = problem.solve(theta)
        self.model_ = build(theta).with_linear_values(values)
        self.params_ = {k: v for k, v in self.model_.as_dict().items() if k != "kind"}
        cls = _MODEL_CLASS[self.kind]

        def predict(params):
            return cls(**params).torque(qd)

        self.std_ = _parameter_std(predict, self.params_, tau, weights)
        self.rms_log_error_ = rms_log_error(self.model_.torque(qd), tau)
        self.asymmetry_ = self._asymmetry(qd, tau, weights)
        return self

    def _search_space(self, speeds, torque_magnitude, fast):
        slowest, fastest = float(speeds.min()), float(speeds.max())
        log_qd_s_bounds = (math.log(slowest / 10.0), math.log(fastest))
        log_qd_s_grid = np.linspace(math.log(slowest / 3.0), math.log(fastest), 25)
        if self.kind == "gear":
            # Step 1 (3.54-3.59): ln tau = (1 - δv) ln q̇ + ln c_v on the fast plateaus.
            design = np.stack([np.log(speeds[fast]), np.ones(int(fast.sum()))], axis=-1)
            log_tau = np.log(torque_magnitude[fast])
            (slope, intercept), *_ = np.linalg.lstsq(design, log_tau, rcond=None)
            delta_v = float(np.clip(1.0 - slope, _VISCOUS_POWER_BOUNDS[0] + 1e-3,
                                    _VISCOUS_POWER_BOUNDS[1] - 1e-3))
            self.viscous_start_ = {"c_v": float(math.exp(intercept)), "delta_v": delta_v}
            lower = [log_qd_s_bounds[0], _STRIBECK_POWER_BOUNDS[0], _VISCOUS_POWER_BOUNDS[0]]
            upper = [log_qd_s_bounds[1], _STRIBECK_POWER_BOUNDS[1], _VISCOUS_POWER_BOUNDS[1]]
            grid = np.array([(s, a, delta_v) for s in log_qd_s_grid
                             for a in _STRIBECK_POWER_GRID])

            def build(theta):
                return GearFriction(T_aBL=1.0, qd_s=math.exp(theta[0]), delta_a=float(theta[1]),
                                    c_v=1.0, delta_v=float(theta[2]))
        else:
            self.viscous_start_ = {}
            log_qd_l_bounds = (math.log(slowest), math.log(2.0 * fastest))
            log_qd_l_grid = np.linspace(math.log(3.0 * slowest), math.log(fastest), 10)
            lower = [log_qd_s_bounds[0], _STRIBECK_POWER_BOUNDS[0], log_qd_l_bounds[0]]
            upper = [log_qd_s_bounds[1], _STRIBECK_POWER_BOUNDS[1], log_qd_l_bounds[1]]
            grid = np.array([(s, a, q) for s in log_qd_s_grid
                             for a in _STRIBECK_POWER_GRID for q in log_qd_l_grid])

            def build(theta):
                return BearingFriction(T_aBL=1.0, qd_s=math.exp(theta[0]),
                                       delta_a=float(theta[1]), T_vl=1.0,
                                       qd_l=math.exp(theta[2]))
        return lower, upper, grid, build

    def _asymmetry(self, qd, tau, weights) -> dict:
        names = self.model_.linear_names
        pooled = self.model_.linear_values
        per_direction = []
        for mask in (qd > 0.0, qd < 0.0):
            if _count_distinct(np.abs(qd[mask])) <= len(names):
                return {name: math.nan for name in names}
            columns = self.model_.linear_columns(qd[mask]) * weights[mask, None]
            values, *_ = np.linalg.lstsq(columns, tau[mask] * weights[mask], rcond=None)
            per_direction.append(values)
        return {name: float((per_direction[0][k] - per_direction[1][k]) / pooled[k])
                for k, name in enumerate(names)}

    # -- use ---------------------------------------------------------------------------------
    def predict(self, qd) -> np.ndarray:
        """Friction torque [N·m] of the fitted model at ``qd`` [rad/s]."""
        _check_fitted(self, "model_")
        return self.model_.torque(qd)

    def rms_log_error(self, qd, tau) -> float:
        """rms of ln(|T_model(qd)|/|tau|) on other plateau data (e.g. the full range)."""
        _check_fitted(self, "model_")
        qd, tau, _ = _validate_plateaus(qd, tau)
        return rms_log_error(self.model_.torque(qd), tau)


# --------------------------------------------------------------------------------------------
# classic model (thesis 3.5)


class ClassicFit:
    """Fit the classic Coulomb + viscous (+ Stribeck) model, thesis (3.5), for comparison.

    Parameters (keyword settings, stored only)
    ----------
    stribeck:
        Include the Stribeck term T_stribeck·exp(-(|q̇|/q̇_s)^δ) (3.5); otherwise model (3.2).
    asymmetric:
        A separate Coulomb level for q̇ < 0 (signed, see :class:`ClassicFriction`); the data are
        then fitted per sign, not pooled.
    max_velocity:
        Fit only plateaus with |q̇| <= this [rad/s]: the low-range model 2 of thesis fig. 3.3
        (0.5 rad/s there). ``None``: the full range (model 1).
    n_starts:
        Local refinements started from the best grid points (Stribeck case).

    The objective is the same relative error as :class:`StribeckFit` (weights 1/|tau| or
    1/tau_std), so the two are compared on equal terms. Attributes after ``fit``: ``model_``
    (ClassicFriction), ``params_``, ``std_`` (by ClassicFriction field name),
    ``rms_log_error_`` (on the plateaus used), ``n_plateaus_``.
    """

    def __init__(self, *, stribeck: bool = True, asymmetric: bool = False,
                 max_velocity: float | None = None, n_starts: int = 3):
        self.stribeck = stribeck
        self.asymmetric = asymmetric
        self.max_velocity = max_velocity
        self.n_starts = n_starts

    def _build(self, theta=None) -> ClassicFriction:
        coulomb_neg = -1.0 if self.asymmetric else None
        if self.stribeck:
            return ClassicFriction(coulomb=1.0, viscous=1.0, stribeck=1.0,
                                   qd_s=math.exp(theta[0]), delta=float(theta[1]),
                                   coulomb_neg=coulomb_neg)
        return ClassicFriction(coulomb=1.0, viscous=1.0, coulomb_neg=coulomb_neg)

    def fit(self, qd, tau, tau_std=None) -> ClassicFit:
        """Fit on plateau velocities ``qd`` [rad/s] and mean torques ``tau`` [N·m]."""
        qd, tau, tau_std = _validate_plateaus(qd, tau, tau_std)
        if self.max_velocity is not None:
            keep = np.abs(qd) <= self.max_velocity
            if not np.any(keep):
                raise Rx90Error(f"no plateau with |qd| <= max_velocity = {self.max_velocity:g} "
                                "rad/s", field="qd")
            qd, tau = qd[keep], tau[keep]
            tau_std = None if tau_std is None else tau_std[keep]
        _check_opposes_motion(qd, tau)
        n_parameters = (2 + (3 if self.stribeck else 0) + (1 if self.asymmetric else 0))
        speeds = qd if self.asymmetric else np.abs(qd)
        if self.asymmetric and (np.all(qd > 0) or np.all(qd < 0)):
            raise Rx90Error("an asymmetric classic fit needs plateaus in both directions",
                            field="qd")
        self.n_plateaus_ = _check_enough_plateaus(speeds, n_parameters, "classic")
        weights = 1.0 / tau_std if tau_std is not None else 1.0 / np.abs(tau)
        problem = _SeparableProblem(self._build, qd, tau, weights)
        if self.stribeck:
            slowest, fastest = float(np.abs(qd).min()), float(np.abs(qd).max())
            lower = [math.log(slowest / 10.0), _CLASSIC_POWER_BOUNDS[0]]
            upper = [math.log(fastest), _CLASSIC_POWER_BOUNDS[1]]
            grid = np.array([(s, d) for s in np.linspace(math.log(slowest / 3.0),
                                                          math.log(fastest), 25)
                             for d in _CLASSIC_POWER_GRID])
            theta, _ = _minimise(problem, grid, lower, upper, self.n_starts)
        else:
            theta = np.zeros(0)
        values, _ = problem.solve(theta)
        self.model_ = self._build(theta).with_linear_values(values)
        free = ["coulomb", "viscous"]
        if self.asymmetric:
            free.append("coulomb_neg")
        if self.stribeck:
            free += ["stribeck", "qd_s", "delta"]
        self.params_ = {name: float(getattr(self.model_, name)) for name in free}

        def predict(params):
            return dataclasses.replace(self.model_, **params).torque(qd)

        self.std_ = _parameter_std(predict, self.params_, tau, weights)
        self.rms_log_error_ = rms_log_error(self.model_.torque(qd), tau)
        return self

    def predict(self, qd) -> np.ndarray:
        """Friction torque [N·m] of the fitted classic model at ``qd`` [rad/s]."""
        _check_fitted(self, "model_")
        return self.model_.torque(qd)

    def rms_log_error(self, qd, tau) -> float:
        """rms of ln(|T_model(qd)|/|tau|) on other plateau data (e.g. the full range)."""
        _check_fitted(self, "model_")
        qd, tau, _ = _validate_plateaus(qd, tau)
        return rms_log_error(self.model_.torque(qd), tau)


# --------------------------------------------------------------------------------------------
# wrist (thesis 3.49-3.53)


def _plateau_means(keys: np.ndarray, tau: np.ndarray, tau_var: np.ndarray):
    """Per distinct key row (repeats of one plateau averaged): the mean torque, its variance from
    ``tau_var``, and its variance from the scatter of the repeats, s² / n (nan for a plateau measured once)."""
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse)
    means = np.bincount(inverse, weights=tau) / counts
    variances = np.bincount(inverse, weights=tau_var) / counts**2
    squares = np.bincount(inverse, weights=(tau - means[inverse]) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        repeat_variances = np.where(counts > 1, squares / np.maximum(counts - 1, 1) / counts, np.nan)
    return unique, means, variances, repeat_variances


#: a wrist velocity whose own held torque Tc0 departs from its direction's mean by more than this many
#: combined standard deviations uses its own (:meth:`WristStribeckFit.fit`)
OFFSET_DEPARTURE = 4.0


class WristStribeckFit:
    """Fit the RX90B wrist models a, b, c from the velocity combinations of thesis (3.53).

    Rows are plateaus with the measured ``joint`` (5 or 6), both wrist velocities ``qd5``,
    ``qd6`` [rad/s] and that joint's mean torque ``tau`` [N·m]; each row follows one of

        (3.53a) q̇6 = -q̇5 = -v: q̇7 = 0,  T5a = Ta(v) + Tc0,     T6a = -Tb(v) + Tc0,
        (3.53b) q̇6 = +q̇5 = +v: q̇7 = 2v, T5b = Ta(v) + Tc(2v),  T6b = +Tb(v) + Tc(2v).

    Tc0 is model c held in pre-sliding (q̇7 = 0): some value in [-T_aBL_7, T_aBL_7] that no
    sliding model predicts. It is one torque acting on both joints (3.51, 3.52), so at each
    velocity v measured in both combinations and on both joints the four plateau means give it
    without any model:

        Tc0(v) = (T5a + T6a - T5b + T6b) / 2.

    Procedure:

    1. Tc0 at each matched velocity from the four plateaus (in closed loop model c's held torque
       depends on the velocity: the servo-6 error under the varying wrist load moves q7), and
       per run direction (sign of q̇5) the inverse-variance weighted mean of Tc0(v) over the
       matched velocities, used for rows without all four plateaus (variance from ``tau_std``, else 2 % of each |tau|: only the ratios
       matter). It is assumed constant per direction (the c bristles rest where the previous
       motion left them); ``presliding_offsets_std_`` gives its spread-based std. A velocity whose
       own Tc0 departs from that mean by more than :data:`OFFSET_DEPARTURE` std (its repeats'
       scatter where repeated) keeps its own (``presliding_offset_departs_``), as do all of a
       direction whose estimates trend with the speed (``presliding_offset_varies_``).
    2. a: :class:`StribeckFit` (``kinds["a"]``) on the joint-5 (3.53a) rows minus Tc0, at q̇5.
    3. b: :class:`StribeckFit` (``kinds["b"]``) on the joint-6 (3.53a) rows minus Tc0, at q̇6.
    4. c: the (3.53b) rows minus the fitted Ta(q̇5) (joint 5) or Tb(q̇6) (joint 6) are samples of
       Tc(q̇7); :class:`StribeckFit` (``kinds["c"]``) on them at q̇7 = q̇5 + q̇6, weighted by the
       measured |tau| (the noise scale of the plateau they come from) or ``tau_std``.

    Attributes after ``fit``: ``models_`` ({"a","b","c"} -> model), ``fits_`` (the three
    StribeckFit objects), ``params_``/``std_``/``rms_log_error_`` by model key,
    ``presliding_offsets_`` and ``presliding_offsets_std_`` ({"qd5>0", "qd5<0"} -> Tc0 [N·m]),
    ``excluded_plateaus_`` (by model key: derived plateaus left out of its fit because their torque
    does not oppose the motion yet lies within 2 sigma of zero, sigma from ``tau_std`` and, for a and
    b, the std of the Tc0 subtracted; only with ``tau_std``).
    """

    def __init__(self, *, fast_velocity: float = 0.5,
                 kinds: Mapping[str, str] | None = None, n_starts: int = 3):
        self.fast_velocity = fast_velocity
        self.kinds = kinds
        self.n_starts = n_starts

    def fit(self, joint, qd5, qd6, tau, tau_std=None) -> WristStribeckFit:
        """Fit on wrist plateau rows: ``joint`` (5|6), ``qd5``, ``qd6`` [rad/s], ``tau`` [N·m]."""
        joint = _as_vector("joint", joint)
        n = joint.shape[0]
        qd5 = _as_vector("qd5", qd5, n)
        qd6 = _as_vector("qd6", qd6, n)
        tau = _as_vector("tau", tau, n)
        if tau_std is not None:
            tau_std = _as_vector("tau_std", tau_std, n)
            if np.any(tau_std <= 0.0):
                raise Rx90Error("must be > 0 where given (it weights the fit)", field="tau_std")
        kinds = {"a": "gear", "b": "bearing", "c": "gear"}
        kinds.update(self.kinds or {})
        bad_joint = np.flatnonzero((joint != 5) & (joint != 6))
        if bad_joint.size:
            raise Rx90Error(f"wrist plateaus must be of joint 5 or 6, row {int(bad_joint[0])} "
                            f"has joint {joint[bad_joint[0]]:g}", field="joint")
        scale = np.maximum(np.abs(qd5), np.abs(qd6))
        opposite = np.abs(qd5 + qd6) <= 1e-3 * scale  # (3.53a)
        equal = np.abs(qd5 - qd6) <= 1e-3 * scale  # (3.53b)
        neither = np.flatnonzero(~(opposite | equal) | (scale == 0.0))
        if neither.size:
            i = int(neither[0])
            raise Rx90Error(f"wrist plateaus must follow thesis (3.53), qd6 = -qd5 or qd6 = qd5, "
                            f"nonzero; row {i} has qd5 = {qd5[i]:g}, qd6 = {qd6[i]:g} rad/s",
                            field="qd6")
        for mask, what in ((opposite & (joint == 5), "joint-5 qd6 = -qd5"),
                           (opposite & (joint == 6), "joint-6 qd6 = -qd5"),
                           (equal & (joint == 5), "joint-5 qd6 = qd5"),
                           (equal & (joint == 6), "joint-6 qd6 = qd5")):
            if not np.any(mask):
                raise Rx90Error(f"no {what} plateaus; thesis (3.53) needs joint 5 and 6 torques "
                                "for both qd6 = -qd5 and qd6 = qd5", field="joint")

        presliding = self._presliding_offsets(joint, qd5, opposite, tau, tau_std)
        per_velocity = presliding.pop("per_velocity")
        self.presliding_offsets_ = {key: value for key, (value, _) in presliding.items()}
        self.presliding_offsets_std_ = {key: std for key, (_, std) in presliding.items()}
        # In closed loop model c's held torque can vary with the velocity (the servo-6 error under
        # the varying wrist load moves q7). Per direction, the von Neumann ratio of the estimates
        # ordered by speed (sum of squared successive differences over the sum of squared
        # deviations; about 2 for scatter about a constant, small for a trend) decides: below 0.5,
        # each plateau uses its own velocity's Tc0, else the (less noisy) mean. No noise model
        # is needed, so it holds whatever a file's tau_std means.
        self.presliding_offset_varies_ = {}
        for direction, sign in (("qd5>0", 1.0), ("qd5<0", -1.0)):
            items = sorted((abs(v), e) for v, (e, _, _) in per_velocity.items() if np.sign(v) == sign)
            if len(items) < 4 or direction not in self.presliding_offsets_:
                self.presliding_offset_varies_[direction] = False
                continue
            est = np.array([e for _, e in items])
            spread = float(np.sum((est - est.mean()) ** 2))
            ratio = float(np.sum(np.diff(est) ** 2)) / spread if spread > 0 else 2.0
            self.presliding_offset_varies_[direction] = ratio < 0.5  # H0 (constant): mean 2, std ~ 2/sqrt(n)
        self.presliding_offset_per_velocity_ = {v: e for v, (e, _, _) in per_velocity.items()}
        # A velocity whose own Tc0 departs from the direction's mean by more than OFFSET_DEPARTURE combined
        # std uses its own even where the ratio calls the rest constant: the held torque can move at the
        # fastest plateaus alone (fleet robot 5185, joint 6: Tc0 0.15-0.17 N·m up to 0.31 rad/s, 0.22 at
        # 0.63, 0.39 at 1.28, mean 0.165 +- 0.013; with the mean, joint 6's derived torque at 1.28 rad/s
        # came out +0.064 N·m, not opposing the motion, and stopped the fit). The own estimate's std is
        # the scatter of its repeats where the plateaus were repeated: tau_std is the torque's spread
        # within a plateau, which a position ripple the repeats share inflates without moving the mean
        # (robot 54704, joint 5: tau_std 0.25-0.31 N·m at 0.6-1.3 rad/s, repeats' means within 0.006;
        # Tc0 0.245 at 0.63 rad/s against the mean 0.133 +- 0.003). A needless switch costs only
        # noise: the own estimate is unbiased.
        self.presliding_offset_departs_ = {}
        tc0, tc0_var = np.empty(qd5.shape), np.empty(qd5.shape)  # the offset each row uses, and its variance
        for k, v in enumerate(np.round(qd5, 9)):
            direction = "qd5>0" if v > 0.0 else "qd5<0"
            own = per_velocity.get(float(v))
            mean = self.presliding_offsets_.get(direction, math.nan)
            mean_var = self.presliding_offsets_std_.get(direction, 0.0) ** 2
            departs = False
            if own is not None:
                own_var = own[2] if np.isfinite(own[2]) else own[1]
                departs = abs(own[0] - mean) > OFFSET_DEPARTURE * math.sqrt(own_var + mean_var)
            if departs:
                self.presliding_offset_departs_[float(v)] = float(own[0])
            if own is not None and (departs or self.presliding_offset_varies_.get(direction)):
                tc0[k], tc0_var[k] = own[:2]
            else:
                tc0[k], tc0_var[k] = mean, mean_var

        self.excluded_plateaus_ = {}

        def signed(key, rows, velocity, torque, subtracted_var=0.0):
            """``rows`` without the plateaus whose derived torque does not oppose the motion but lies within
            2 sigma of zero (a difference of plateau means: a site whose friction is below the noise at
            that speed carries no sign there); counted in ``excluded_plateaus_``. sigma is the derived
            torque's: the plateau's tau_std and the variance of what was subtracted from it (the Tc0
            estimate for a and b: on fleet robot 63839 joint 6 at qd6 = 2.62 rad/s reads 0.016 N·m,
            tau_std 0.015, less Tc0 = 0.046 +- 0.025 gives -0.030, beyond 2 tau_std but within 2 sigma =
            0.057). One beyond 2 sigma still fails the fit."""
            if tau_std is None:
                return rows
            sigma = np.sqrt(tau_std**2 + subtracted_var)
            keep = (np.sign(velocity) * torque > 0.0) | (np.abs(torque) > 2.0 * sigma)
            self.excluded_plateaus_[key] = int(np.count_nonzero(rows & ~keep))
            return rows & keep

        def sub_fit(key, velocity, torque, std, what):
            try:
                return StribeckFit(kinds[key], fast_velocity=self.fast_velocity,
                                   n_starts=self.n_starts).fit(velocity, torque, std)
            except Rx90Error as exc:
                raise Rx90Error(f"model {key} ({what}): {exc.message}", field=exc.field) from exc

        std = (lambda mask: None) if tau_std is None else (lambda mask: tau_std[mask])
        rows_a = signed("a", opposite & (joint == 5), qd5, tau - tc0, tc0_var)
        fit_a = sub_fit("a", qd5[rows_a], tau[rows_a] - tc0[rows_a], std(rows_a),
                        "joint 5, qd6 = -qd5, minus Tc0")
        rows_b = signed("b", opposite & (joint == 6), qd6, tau - tc0, tc0_var)
        fit_b = sub_fit("b", qd6[rows_b], tau[rows_b] - tc0[rows_b], std(rows_b),
                        "joint 6, qd6 = -qd5, minus Tc0")
        own_all = np.where(joint == 5, fit_a.model_.torque(qd5), fit_b.model_.torque(qd6))
        rows_c = signed("c", equal, qd5 + qd6, tau - own_all)
        own_torque = own_all[rows_c]
        weights_c = np.abs(tau[rows_c]) if tau_std is None else tau_std[rows_c]
        fit_c = sub_fit("c", qd5[rows_c] + qd6[rows_c], tau[rows_c] - own_torque,
                        weights_c, "qd6 = qd5 plateaus minus Ta(qd5) or Tb(qd6), at qd7 = 2 qd5")

        self.curves_ = {  # the derived Stribeck curves each model was fitted on: (velocity, torque, rows)
            "a": (qd5[rows_a], tau[rows_a] - tc0[rows_a], rows_a),
            "b": (qd6[rows_b], tau[rows_b] - tc0[rows_b], rows_b),
            "c": (qd5[rows_c] + qd6[rows_c], tau[rows_c] - own_torque, rows_c),
        }
        self.fits_ = {"a": fit_a, "b": fit_b, "c": fit_c}
        self.models_ = {key: fit.model_ for key, fit in self.fits_.items()}
        self.params_ = {key: fit.params_ for key, fit in self.fits_.items()}
        self.std_ = {key: fit.std_ for key, fit in self.fits_.items()}
        self.rms_log_error_ = {key: fit.rms_log_error_ for key, fit in self.fits_.items()}
        return self

    @staticmethod
    def _presliding_offsets(joint, qd5, opposite, tau, tau_std) -> dict:
        """Tc0 per run direction from the four plateau means at each matched velocity."""
        variance = (0.02 * tau) ** 2 if tau_std is None else tau_std**2
        variance = np.maximum(variance, 1e-12 * float(np.max(variance)) + 1e-300)
        speed_key = np.round(qd5, 9)  # plateaus share the commanded velocity
        keys = np.stack([opposite.astype(float), joint, speed_key], axis=-1)
        unique, means, variances, repeat_var = _plateau_means(keys, tau, variance)
        table = {(bool(row[0]), int(row[1]), float(row[2])): (mean, var, rvar)
                 for row, mean, var, rvar in zip(unique, means, variances, repeat_var)}
        estimates = {"qd5>0": [], "qd5<0": []}
        per_velocity: dict[float, tuple[float, float, float]] = {}  # Tc0, its variance, the repeats' (or nan)
        for (is_opposite, joint_number, velocity) in table:
            if not (is_opposite and joint_number == 5):
                continue
            parts = [table.get((True, 5, velocity)), table.get((True, 6, velocity)),
                     table.get((False, 5, velocity)), table.get((False, 6, velocity))]
            if any(part is None for part in parts):
                continue
            (t5a, v5a, r5a), (t6a, v6a, r6a), (t5b, v5b, r5b), (t6b, v6b, r6b) = parts
            direction = "qd5>0" if velocity > 0.0 else "qd5<0"
            estimates[direction].append(((t5a + t6a - t5b + t6b) / 2.0,
                                         (v5a + v6a + v5b + v6b) / 4.0))
            per_velocity[velocity] = ((t5a + t6a - t5b + t6b) / 2.0, (v5a + v6a + v5b + v6b) / 4.0,
                                      (r5a + r6a + r5b + r6b) / 4.0)
        result = {"per_velocity": per_velocity}
        for direction, values in estimates.items():
            has_rows = np.any(opposite & (joint == 5) & ((qd5 > 0) == (direction == "qd5>0")))
            if not values:
                if has_rows:
                    raise Rx90Error(
                        f"cannot separate Tc(qd7 = 0) for {direction}: thesis (3.53) needs the "
                        "same qd5 in both combinations (qd6 = -qd5 and qd6 = qd5) on both "
                        "joints 5 and 6", field="qd5")
                continue
            estimate, var = np.array(values).T
            weights = 1.0 / var
            mean = float(np.sum(weights * estimate) / np.sum(weights))
            if estimate.size > 1:  # std of the weighted mean from the scatter
                scatter = float(np.sum(weights * (estimate - mean) ** 2) / (estimate.size - 1))
                std = math.sqrt(scatter / float(np.sum(weights)))
            else:
                std = math.sqrt(float(var[0]))
            result[direction] = (mean, std)
        return result


# --------------------------------------------------------------------------------------------
# temperature (thesis 3.7)


@dataclasses.dataclass(frozen=True)
class TemperatureFitResult:
    """Per-temperature magnitudes and the viscosity law c_v ∝ exp(β/T), thesis (3.66)/(3.67).

    Temperatures in kelvin. ``linear_values``/``linear_std`` have one row per temperature and
    one column per ``linear_names`` entry; ``viscous_name`` is the magnitude the law fits
    (``c_v``; ``T_vl`` for a bearing model).
    """

    beta_K: float
    beta_std_K: float
    reference_temperature_K: float
    viscous_ref: float
    viscous_ref_std: float
    viscous_name: str
    linear_names: tuple[str, ...]
    temperatures_K: np.ndarray
    linear_values: np.ndarray
    linear_std: np.ndarray
    n_plateaus: np.ndarray
    base_model: SlidingModel

    def models(self) -> list[SlidingModel]:
        """The base model with each temperature's fitted magnitudes."""
        return [self.base_model.with_linear_values(row) for row in self.linear_values]

    def model_at(self, temperature_degC: float) -> SlidingModel:
        """Model at a temperature [°C]: viscous magnitude from the law (3.67), the other
        magnitudes at their mean over the measured temperatures (thesis: nearly invariant)."""
        values = self.linear_values.mean(axis=0)
        k = self.linear_names.index(self.viscous_name)
        values[k] = self.viscous_ref * float(viscosity_temperature_factor(
            celsius_to_kelvin(temperature_degC), self.reference_temperature_K, self.beta_K))
        return self.base_model.with_linear_values(values)


def _group_temperatures(temperature_K: np.ndarray, tolerance: float) -> np.ndarray:
    """Label plateaus by temperature series: sorted temperatures split at gaps > tolerance."""
    order = np.argsort(temperature_K)
    labels = np.empty(temperature_K.shape[0], dtype=int)
    label = 0
    previous = None
    for index in order:
        if previous is not None and temperature_K[index] - previous > tolerance:
            label += 1
        labels[index] = label
        previous = temperature_K[index]
    return labels


def fit_temperature(qd, tau, temperature_degC, base_model: SlidingModel, *,
                    reference_temperature_degC: float | None = None,
                    temperature_tolerance_degC: float = 1.0) -> TemperatureFitResult:
    """Refit the magnitudes per temperature and fit β of c_v ∝ exp(β/T), thesis 3.7.

    Plateaus are grouped into temperature series (sorted temperatures split where they jump by
    more than ``temperature_tolerance_degC``); each series' temperature is its mean. Per series
    only the magnitudes (T_aBL, c_v) are refitted by weighted linear least squares (weights
    1/|tau|) with the nonlinear parameters of ``base_model`` fixed, as the thesis does (fig.
    3.14). Then ln c_v = ln c_v(T_ref) + β·(1/T - 1/T_ref) (3.66, 3.67; T in kelvin) is fitted by
    linear least squares weighted by each c_v's relative std; β's std is scaled by the reduced χ²
    when there are more than two temperatures. ``reference_temperature_degC`` defaults to the
    temperature with 1/T_ref = mean(1/T), which decorrelates c_v(T_ref) and β.
    """
    qd, tau, _ = _validate_plateaus(qd, tau)
    temperature_degC = _as_vector("temperature", temperature_degC, qd.shape[0])
    _check_opposes_motion(qd, tau)
    temperature_K = celsius_to_kelvin(temperature_degC)
    names = tuple(base_model.linear_names)
    viscous_name = "c_v" if "c_v" in names else ("T_vl" if "T_vl" in names else None)
    if viscous_name is None:
        raise Rx90Error(f"base model has no viscous magnitude (c_v or T_vl): {names}",
                        field="base_model")
    labels = _group_temperatures(temperature_K, temperature_tolerance_degC)
    n_groups = int(labels.max()) + 1
    if n_groups < 2:
        raise Rx90Error(f"need plateaus at two or more temperatures, found one series at "
                        f"{temperature_degC.mean():.1f} °C", field="temperature")
    temperatures, values, stds, counts = [], [], [], []
    for label in range(n_groups):
        rows = labels == label
        count = _check_enough_plateaus(np.abs(qd[rows]), len(names),
                                       f"{base_model.kind} magnitudes at "
                                       f"{temperature_degC[rows].mean():.1f} °C")
        weights = 1.0 / np.abs(tau[rows])
        columns = base_model.linear_columns(qd[rows]) * weights[:, None]
        target = tau[rows] * weights
        solution, *_ = np.linalg.lstsq(columns, target, rcond=None)
        residual = columns @ solution - target
        dof = max(int(rows.sum()) - len(names), 1)
        covariance = float(residual @ residual) / dof * np.linalg.pinv(columns.T @ columns)
        temperatures.append(float(temperature_K[rows].mean()))
        values.append(solution)
        stds.append(np.sqrt(np.maximum(np.diag(covariance), 0.0)))
        counts.append(count)
    temperatures = np.array(temperatures)
    values = np.array(values)
    stds = np.array(stds)
    k = names.index(viscous_name)
    viscous = values[:, k]
    if np.any(viscous <= 0.0):
        raise Rx90Error(f"{viscous_name} must come out > 0 at every temperature to fit "
                        f"exp(beta/T); got {viscous.tolist()}", field="tau")
    log_viscous_std = np.maximum(stds[:, k] / viscous, 1e-12)
    weights = 1.0 / log_viscous_std
    if reference_temperature_degC is None:
        inverse_ref = float(np.sum(weights**2 / temperatures) / np.sum(weights**2))
        reference_K = 1.0 / inverse_ref
    else:
        reference_K = float(celsius_to_kelvin(reference_temperature_degC))
    design = np.stack([np.ones(n_groups), 1.0 / temperatures - 1.0 / reference_K], axis=-1)
    weighted = design * weights[:, None]
    target = np.log(viscous) * weights
    (log_ref, beta), *_ = np.linalg.lstsq(weighted, target, rcond=None)
    covariance = np.linalg.pinv(weighted.T @ weighted)
    dof = n_groups - 2
    if dof > 0:
        residual = weighted @ np.array([log_ref, beta]) - target
        covariance = covariance * max(1.0, float(residual @ residual) / dof)
    viscous_ref = float(math.exp(log_ref))
    return TemperatureFitResult(
        beta_K=float(beta),
        beta_std_K=float(math.sqrt(covariance[1, 1])),
        reference_temperature_K=reference_K,
        viscous_ref=viscous_ref,
        viscous_ref_std=float(viscous_ref * math.sqrt(covariance[0, 0])),
        viscous_name=viscous_name,
        linear_names=names,
        temperatures_K=temperatures,
        linear_values=values,
        linear_std=stds,
        n_plateaus=np.array(counts),
        base_model=base_model,
    )
