"""Path-error confidence bands from the identification covariance (issue 18, thesis 4.66 and 5.3).

An identified parameter set p̂ has the covariance Σ of thesis (4.66) (``svd.h5`` dataset
``covariance``, SI units, rank r: it lives in the essential subspace). A parameter error δp
changes the plant's torque along the motion by the regressor, Φ(q, q̇, q̈) δp (thesis 4.29); in
the linearised closed loop (5.5)-(5.6) it is an input torque like T^(x), the changes of M0, C0, K0
times the tracking error being of second order. So the path error moves by

    δe(t) = G[Φ0 δp](t),   Φ0 = Φ(q0, q̇0, q̈0) - Φ(q0(t_0), 0, 0)   along the nominal,

G the closed loop's (linear) response from plant torque to seam-frame path error (friction
magnitudes excepted: their change is made in the loop's friction block, which acts on the
simulated velocity with the pre-sliding model, as it does in a nonlinear run); the constant
Φ(q0(t_0)) δp is what the integrator already holds at the start (the loop starts at rest under
control, holding the model's gravity). With Σ = L L^T (L n x r), the band is
σ²(t) = Σ_j (G[Φ0 L_j](t))², per axis.

One pass over the parameters, few closed-loop runs: the r input torques Φ0 L_j along one
trajectory are nearly dependent (one motion excites few torque patterns), so their singular
value decomposition D = U S W^T (rows: time and joint, weighted per joint by the tip lever
|DF_v,j| / T_max_j) gives the same σ² with the k leading combinations, δp_i = L W_i:
σ²(t) = Σ_i (G[Φ0 δp_i](t))², k chosen by the captured energy (:data:`ENERGY_TOLERANCE`). Each
response is the LTV closed loop (thesis 5.3) with T^(x) = -Φ0 δp_i minus the loop without it,
quantisation off (the sensitivity of the continuous dynamics; rounding is not differentiable).

All k responses in one pass (:class:`rx90.model.ltv.perturbation.LTVSensitivityArm`): along the base run the
LTV arm (5.5) and the controller are linear in the deviation, so the state transition is the
base run's - each direction only forces it differently. Its deviation (δq, δq̇ and the controller
states) is integrated by the base run's ROS2 stages, sharing per step the interpolation of M0,
C0, K0, the factor of W and M^N; friction stays the nonlinear block, evaluated at the
direction's own velocity and bristle state with its moved magnitudes. The path-error response
is the output equation (5.11)-(5.13) at q + δq minus that at q. A step costs the base run plus,
per direction, the controller, the friction models and a few 6x6 products - not k more runs;
it equals k separate runs minus the base to about 1e-4 of the response (the difference: the
base run's W in the W-method, which keeps it second order). Elastic joints: k separate runs.

The probability of leaving the tolerance: the nominal path error plus the Gaussian
ε(t) = Σ_i R_i(t) z_i, z ~ N(0, I_k): per sample in closed form, and for the whole seam
(at least one sample outside ±tol in y or z) by sampling z (seeded).

Public API: ``covariance_factor(covariance)``, ``PathErrorBand``,
``path_error_band(robot, sp, q_ref, qd_ref, *, ltv_model, covariance, nominal_error, ...)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings

import numpy as np
from scipy.special import ndtr

from rx90.errors import Rx90Error
from rx90.model.closed_loop import TimeSeriesTorque
from rx90.model.closed_loop.blocks import friction_block
from rx90.model.ltv.perturbation import LinearisationWarning, LTVModel, LTVSensitivityArm, simulate_perturbation
from rx90.model.arm.robot import Robot
from rx90.model.seam.geometry import SeamPath
from rx90.model.seam.run import in_seam_frame, check_rows, seam_path_error

#: Residual (relative, root of the energy) of the weighted input torques left out by the k directions.
ENERGY_TOLERANCE = 0.1
#: Most response runs a band may use.
MAX_DIRECTIONS = 6
#: Band in multiples of sigma.
BAND_SIGMAS = 2.0
#: Samples of z for the probability of leaving the tolerance anywhere along the seam.
PROBABILITY_SAMPLES = 4000


def covariance_factor(covariance: np.ndarray, rtol: float = 1e-12) -> np.ndarray:
    """L (n, r) with L L^T = Σ, from the eigenvectors of the symmetric part of Σ (eigenvalues > rtol max)."""
    covariance = np.asarray(covariance, float)
    if covariance.ndim != 2 or covariance.shape[0] != covariance.shape[1]:
        raise Rx90Error(f"the covariance must be a square matrix, got shape {covariance.shape}", field="covariance")
    if not np.all(np.isfinite(covariance)):
        raise Rx90Error("the covariance has non-finite values", field="covariance")
    symmetric = 0.5 * (covariance + covariance.T)
    values, vectors = np.linalg.eigh(symmetric)
    if values.size == 0 or values[-1] <= 0:
        raise Rx90Error("the covariance is zero: nothing to propagate", field="covariance")
    if values[0] < -1e-6 * values[-1]:
        raise Rx90Error(f"the covariance is not positive semi-definite (eigenvalue {values[0]:.3g})", field="covariance")
    keep = values > rtol * values[-1]
    return vectors[:, keep] * np.sqrt(values[keep])


@dataclasses.dataclass(eq=False)
class PathErrorBand:
    """±k σ band of the seam-frame path error (y lateral, z vertical).

    ``t`` (n,) [s], ``distance`` (n,) [m]; ``nominal`` (n, 2) the path error of the run the band
    is drawn around [m]; ``sigma`` (n, 2) [m]; ``responses`` (k, n, 2) [m] the path-error
    responses to the k parameter directions (1 σ each); ``directions`` (k, n_p) those δp;
    ``captured_energy`` the share of the input torques' energy they carry; ``tolerance`` (2,) [m];
    ``probability_outside`` P(at least one sample outside ±tol in y or z);
    ``max_sample_probability`` the largest per-sample probability; ``seconds`` the cost.
    """

    t: np.ndarray
    distance: np.ndarray
    nominal: np.ndarray
    sigma: np.ndarray
    responses: np.ndarray
    directions: np.ndarray
    captured_energy: float
    tolerance: np.ndarray
    probability_outside: float
    max_sample_probability: float
    rank: int
    seconds: float

    @property
    def lower(self) -> np.ndarray:
        return self.nominal - BAND_SIGMAS * self.sigma

    @property
    def upper(self) -> np.ndarray:
        return self.nominal + BAND_SIGMAS * self.sigma

    def summary(self) -> dict:
        """JSON-able numbers [mm]: peak of the band, sigma at the nominal's peak, probabilities."""
        out = {"sigmas": BAND_SIGMAS, "directions": int(self.responses.shape[0]), "covariance_rank": self.rank,
               "captured_energy": self.captured_energy, "probability_outside_tolerance": self.probability_outside,
               "max_sample_probability_outside": self.max_sample_probability, "band_s": self.seconds}
        for k, axis in enumerate("yz"):
            peak = int(np.argmax(np.abs(self.nominal[:, k])))
            out[f"max_sigma_{axis}_mm"] = float(self.sigma[:, k].max() * 1e3)
            out[f"sigma_at_peak_{axis}_mm"] = float(self.sigma[peak, k] * 1e3)
            out[f"peak_{axis}_mm"] = float(self.nominal[peak, k] * 1e3)
            out[f"peak_{axis}_at_mm"] = float(self.distance[peak] * 1e3)
            out[f"max_abs_band_{axis}_mm"] = float(np.maximum(np.abs(self.lower[:, k]), np.abs(self.upper[:, k])).max() * 1e3)
        return out


def _torque_basis(robot: Robot, ltv_model: LTVModel, t: np.ndarray, factor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Φ0 L, Φ0_rigid L) along the nominal at times t: (n, 6, r) each [N·m per 1 σ].

    Φ0 with the friction columns of the configured pre-sliding along the nominal (thesis 4.29,
    as ``rx90 identify`` builds them), for choosing the directions; Φ0_rigid without friction
    and with the start's holding torque removed: the input the response runs get (friction
    changes act natively in them, on the simulated velocity).
    """
    q, qd, qdd = ltv_model.nominal.motion(t, 2)
    rate = 1.0 / float(t[1] - t[0])
    mode = robot.config.friction.presliding.model
    presliding = None if mode in ("switching", "off") else robot.presliding_factor(q, qd, qdd, rate, mode=mode)
    regressor = robot.regressor(q, qd, qdd, presliding=presliding).reshape(t.size, 6, robot.n_parameters)
    n_rigid = robot.n_parameters - len(robot.friction.linear_values)
    if mode == "off":
        regressor[:, :, n_rigid:] = 0.0
    basis = regressor @ factor
    start = robot.regressor(q[:1], np.zeros((1, 6)), np.zeros((1, 6))).reshape(6, robot.n_parameters)
    rigid = regressor[:, :, :n_rigid] @ factor[:n_rigid] - (start[:, :n_rigid] @ factor[:n_rigid])[None]
    return basis, rigid


def path_error_band(robot: Robot, sp: SeamPath, q_ref: np.ndarray, qd_ref: np.ndarray, *, ltv_model: LTVModel,
                    covariance: np.ndarray, nominal_error: np.ndarray | None = None, seed: int = 0,
                    energy_tolerance: float = ENERGY_TOLERANCE, max_directions: int = MAX_DIRECTIONS,
                    samples: int = PROBABILITY_SAMPLES, one_pass: bool = True, **simulate_kwargs) -> PathErrorBand:
    """The ±2σ band of the seam-frame path error of one seam reference (module docstring).

    ``ltv_model`` the LTV model of this reference (thesis 5.3; e.g.
    :func:`rx90.model.seam.speed.speed_ltv_model`); ``covariance`` (n_p, n_p) SI, of ``robot``'s
    parameter vector (extra rows of appended effects are ignored); ``nominal_error`` (rows, 3)
    [m] the path error the band is drawn around at the 1 kHz rows of the run (default: the
    LTV run without quantisation). ``simulate_kwargs``: the elastic joints etc. of the run.
    ``one_pass`` False: one LTV run per direction minus the base run, on the same ros2 loop (what the one pass equals;
    elastic joints always run so).
    """
    start_time = time.perf_counter()
    covariance = np.asarray(covariance, float)
    if covariance.shape[0] < robot.n_parameters:
        raise Rx90Error(f"the covariance is {covariance.shape[0]} x {covariance.shape[1]}, the robot has "
                        f"{robot.n_parameters} parameters", field="covariance")
    factor = covariance_factor(covariance[: robot.n_parameters, : robot.n_parameters])
    t_ref = sp.path.t
    t, dt = t_ref, float(t_ref[1] - t_ref[0])  # the set-point instants: the input torques, linear in between
    basis, rigid = _torque_basis(robot, ltv_model, t, factor)  # (n, 6, r)
    lever = np.linalg.norm(_lerp_time(ltv_model.t, ltv_model.tip_jacobian[:, :3, :], t), axis=1)  # (n, 6) m/rad
    weight = lever / np.asarray(robot.max_joint_torque, float)[None, :]
    weighted = (basis * weight[:, :, None]).reshape(-1, factor.shape[1])
    energy, vectors = np.linalg.eigh(weighted.T @ weighted)  # = the right singular vectors of the weighted D
    order = np.argsort(energy)[::-1]
    energy, right = np.clip(energy[order], 0.0, None), vectors[:, order].T
    total = float(energy.sum())
    if total <= 0.0:
        raise Rx90Error("the covariance does not move the torques along this seam", field="covariance")
    left = np.concatenate([np.cumsum(energy[::-1])[::-1][1:], [0.0]]) / total  # energy beyond the first k
    k = int(np.argmax(np.sqrt(left) <= energy_tolerance)) + 1 if np.any(np.sqrt(left) <= energy_tolerance) else energy.size
    k = max(1, min(k, int(max_directions)))
    directions = (factor @ right[:k].T).T  # (k, n_p): 1 σ parameter changes
    n_rigid = robot.n_parameters - len(robot.friction.linear_values)
    options = dict(simulate_kwargs, quantisation=False, seed=seed, warn=False)
    torques = np.stack([-(rigid @ right[i]) for i in range(k)])  # T^(x) = -Φ0_rigid δp_i, (k, n, 6)
    moved = []
    for i in range(k):
        friction_moved = robot.parameters.copy()
        friction_moved[n_rigid:] += directions[i, n_rigid:]  # the friction block's magnitudes, natively
        moved.append(robot.with_parameters(friction_moved) if np.any(directions[i, n_rigid:] != 0) else robot)
    elastic = np.any(np.asarray(simulate_kwargs.get("joint_stiffness") or 0.0, float) > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LinearisationWarning)
        if one_pass and not elastic:  # all directions in one pass along the base run (LTVSensitivityArm)
            presliding = simulate_kwargs.get("presliding") or robot.presliding_law
            rows_of = functools.partial(_friction_rows, presliding=presliding, q0=q_ref[0])
            reference_rows = rows_of(robot)
            arm = LTVSensitivityArm(ltv_model, torques, float(t[0]), dt,
                                    np.stack([rows_of(plant) - reference_rows for plant in moved]))
            base = simulate_perturbation(robot=robot, ltv=ltv_model, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, arm=arm,
                                         **options)
            rows = check_rows(base)
            base_error = seam_path_error(robot, sp, base, rows)
            t_rows, q_rows = base.t[rows], base.q[rows]
            tip = base.tip_at(rows)["T_world_tcp"][:, :3, 3]
            responses = [in_seam_frame(sp, t_rows, ltv_model.tip_output(t_rows, q_rows + arm.deviation[i, rows])
                                        ["T_world_tcp"][:, :3, 3] - tip)[:, 1:] for i in range(k)]
        else:  # one LTV run per direction, minus the base run, on the loop of the one pass (its check)
            base = simulate_perturbation(robot=robot, ltv=ltv_model, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref,
                                         arm=ltv_model.arm(scheme="ros2"), **options)
            rows = check_rows(base)
            base_error = seam_path_error(robot, sp, base, rows)
            responses = []
            for i in range(k):
                run = simulate_perturbation(robot=moved[i], ltv=ltv_model, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref,
                                            arm=ltv_model.arm(TimeSeriesTorque(float(t[0]), dt, torques[i]), "ros2"),
                                            **options)
                n = min(run.t.size, base.t.size)
                common = rows[rows < n]
                response = np.zeros((rows.size, 3))
                response[: common.size] = seam_path_error(robot, sp, run, common) - base_error[: common.size]
                responses.append(response[:, 1:])
    responses = np.stack(responses)  # (k, rows, 2)
    nominal = (base_error if nominal_error is None else np.asarray(nominal_error, float))[:, 1:]
    m = min(nominal.shape[0], responses.shape[1])
    nominal, responses = nominal[:m], responses[:, :m]
    sigma = np.sqrt(np.sum(responses**2, axis=0))
    tolerance = np.array([sp.seam.tolerance.lateral, sp.seam.tolerance.vertical])
    p_sample, p_any = _probabilities(nominal, responses, sigma, tolerance, samples, seed)
    t_rows = base.t[rows][:m]
    return PathErrorBand(t=t_rows, distance=np.interp(t_rows, sp.path.t, sp.path.distance), nominal=nominal,
                         sigma=sigma, responses=responses, directions=directions,
                         captured_energy=float(1.0 - left[k - 1]), tolerance=tolerance, probability_outside=p_any,
                         max_sample_probability=p_sample, rank=int(factor.shape[1]),
                         seconds=time.perf_counter() - start_time)


def _friction_rows(robot: Robot, *, presliding: str, q0: np.ndarray) -> np.ndarray:
    """The friction block's parameter rows of ``robot`` (:func:`rx90.model.closed_loop.friction_block`)."""
    return friction_block(robot, presliding=presliding, q0=q0).params


def _lerp_time(grid: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, grid.size - 2)
    w = ((t - grid[i]) / (grid[i + 1] - grid[i])).clip(0.0, 1.0).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - w) * values[i] + w * values[i + 1]


def _probabilities(nominal, responses, sigma, tolerance, samples: int, seed: int) -> tuple[float, float]:
    """(largest per-sample, whole-seam) probability that |nominal + Σ R_i z_i| > tol in y or z."""
    with np.errstate(divide="ignore", invalid="ignore"):
        safe = np.where(sigma > 0, sigma, np.inf)
        outside = ndtr((nominal - tolerance) / safe) + ndtr((-tolerance - nominal) / safe)
    outside = np.where(sigma > 0, outside, (np.abs(nominal) > tolerance).astype(float))
    per_sample = 1.0 - np.prod(1.0 - outside, axis=1)  # y or z (independent bound per sample)
    max_sample = float(per_sample.max(initial=0.0))
    if np.any(np.abs(nominal) > tolerance):
        return 1.0, 1.0
    critical = np.flatnonzero(per_sample > 1e-9)
    if critical.size == 0:
        return max_sample, max_sample
    z = np.random.default_rng(seed).standard_normal((int(samples), responses.shape[0]))
    hits = np.zeros(int(samples), bool)
    for chunk in np.array_split(critical, max(1, critical.size // 2000 + 1)):
        value = nominal[chunk][None] + np.einsum("sk,kna->sna", z, responses[:, chunk])
        hits |= np.any(np.abs(value) > tolerance, axis=(1, 2))
    return max_sample, float(max(hits.mean(), max_sample))
