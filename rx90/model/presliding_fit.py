"""Pre-sliding stiffness of each friction model from the tracking error at reversals (beyond thesis 3.8.3).

The thesis chooses the LuGre bristle stiffness c0 (3.70) by hand: "so that the rise in the simulated
joint torque corresponds well with the measured joint torque", 1e4-1e5 N·m/rad depending on the
joint (3.8.3), and finds in its seam experiments that "the height of the peaks in the joint position
error is mainly determined by the interaction between the LuGre pre-sliding behaviour of the joint
friction model and the controller performance" (5.5). ``rx90 identify`` picks one factor on the
config's c0 for all models from the torque residual (``presliding_stiffness_factor``); the torque
barely feels c0, the tracking error at a start or a reversal does. So here, per friction model, c0
is chosen where it shows:

1. **Windows.** For every joint, the samples from ``LEAD_S`` before to ``window_s`` after each start
   from standstill, each stop and each sign change of its reference velocity
   (:func:`reversal_windows`): where pre-sliding and breakaway set the error.
2. **Common factors.** The model's closed loop follows the measured references (velocities from
   their cubic spline) with c0 of every model times each factor of :data:`GRID` (relative to the
   model's own c0); e_j(g) is the rms of q_measured - q_simulated (motor side, the resolver's, when
   joints are elastic) in joint j's windows.
3. **Per model.** Model k acts on the joints of row k of the friction coupling matrix C (the
   RX90B's wrist models a, b, c on joints 5, 6 and both, thesis 3.49-3.52):
   cost_k(g) = sum_j |C_kj| (e_j(g) / min_g e_j(g))²; its grid minimum refined by a parabola in
   log g (the grid is geometric).
4. **Check.** One run with the per-model factors: kept if its total cost sum_j (e_j / min_g e_j)²
   is not above the best common factor's; else the best common factor for every model.

The damping ratio of (3.79) stays the config's (the seams measured here showed no systematic
dependence on it within 0.1-0.3). A model none of whose joints has a window keeps its factor
(``excited`` False).

Public API: ``GRID``, ``WINDOW_S``, ``LEAD_S``, ``reversal_windows(t, qd_ref, window_s, lead_s)``,
``PreslidingFit``, ``fit_presliding(robot, t, q_ref, qd_ref, q_measured, *, flexibility=None,
window_s=WINDOW_S, grid=GRID, progress=None)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rx90.errors import Rx90Error
from rx90.model.robot import Robot

#: common factors tried on the model's own c0 (geometric: a parabola in log g refines the minimum)
GRID = tuple(float(2.0 ** (k / 2.0)) for k in range(-4, 5))
#: length of a window after a start, stop or reversal [s]
WINDOW_S = 0.25
#: a window starts this much before its event (the set-points' interpolation reaches ahead) [s]
LEAD_S = 0.02
#: how often the grid may grow by a step where a model's minimum sits at its end
MAX_EXTENSIONS = 3
#: fewer samples than this in a joint's windows: the joint does not take part
MIN_WINDOW_SAMPLES = 25
#: a reference velocity below this share of the joint's largest is standstill
STANDSTILL_SHARE = 1e-3


def reversal_windows(t: np.ndarray, qd_ref: np.ndarray, window_s: float = WINDOW_S, lead_s: float = LEAD_S) -> np.ndarray:
    """(N, n) mask: samples within [event - lead_s, event + window_s] of a start, stop or sign change
    of each joint's reference velocity ``qd_ref`` (N, n) at the instants ``t`` (N,)."""
    t = np.asarray(t, float)
    qd_ref = np.asarray(qd_ref, float)
    mask = np.zeros(qd_ref.shape, bool)
    for j in range(qd_ref.shape[1]):
        v = qd_ref[:, j]
        moving = np.abs(v) > max(STANDSTILL_SHARE * float(np.max(np.abs(v), initial=0.0)), 1e-9)
        starts = np.flatnonzero(moving[1:] != moving[:-1]) + 1  # starts and stops
        idx = np.flatnonzero(moving)
        sign = np.sign(v[idx])
        reversals = idx[1:][sign[1:] != sign[:-1]]
        events = t[np.union1d(starts, reversals)]
        if events.size == 0:
            continue
        lo = np.searchsorted(t, events - lead_s, side="left")
        hi = np.searchsorted(t, events + window_s, side="right")
        cover = np.zeros(t.size + 1, int)
        np.add.at(cover, lo, 1)
        np.add.at(cover, hi, -1)
        mask[:, j] = np.cumsum(cover[:-1]) > 0
    return mask


@dataclass
class PreslidingFit:
    """Result of :func:`fit_presliding`; factors relative to the model's c0 (``robot.presliding_stiffness()``)."""

    model_keys: list[str]
    factors: np.ndarray  # (n_models,) chosen, relative to the model's c0
    stiffness: np.ndarray  # (n_models,) the new c0 [N·m/rad]
    grid: np.ndarray  # (G,) common factors tried
    mismatch: np.ndarray  # (G, n_joints) rms of q_measured - q_simulated in the windows [rad]
    before: np.ndarray  # (n_joints,) the model's own c0 [rad]
    after: np.ndarray  # (n_joints,) with ``factors`` [rad]
    best_common: float  # the best common factor
    choice: str  # "per model" or "common"
    excited: np.ndarray  # (n_models,) bool: a joint of the model had windows
    window_samples: np.ndarray  # (n_joints,) samples in each joint's windows
    evaluations: int

    def summary(self) -> dict:
        def rad(x):
            return [None if not np.isfinite(v) else float(v) for v in x]

        return {
            "models": self.model_keys,
            "factors": self.factors.tolist(),
            "stiffness_Nm_per_rad": self.stiffness.tolist(),
            "choice": self.choice,
            "best_common_factor": self.best_common,
            "excited": self.excited.tolist(),
            "grid": self.grid.tolist(),
            "window_samples": self.window_samples.tolist(),
            "rms_mismatch_before_urad": rad(self.before * 1e6),
            "rms_mismatch_after_urad": rad(self.after * 1e6),
            "rms_mismatch_grid_urad": [rad(row * 1e6) for row in self.mismatch],
            "evaluations": self.evaluations,
        }


def _closed_loop_mismatch(robot: Robot, t, q_ref, qd_ref, q_measured, mask, flexibility) -> np.ndarray:
    from rx90.model.closed_loop import simulate

    elastic = {} if flexibility is None else {"joint_stiffness": flexibility[0], "joint_damping": flexibility[1]}
    result = simulate(robot=robot, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, seed=0, **elastic)
    if result.emergency_stop is not None:
        stop = result.emergency_stop
        raise Rx90Error(f"the model's closed loop stops on the following-error limit of joint {stop['joint']} at "
                        f"t = {stop['t']:.3f} s on these references: c0 x{robot.presliding_model_factors.round(3).tolist()}",
                        field="presliding")
    q_sim = result.at("q_motor" if flexibility is not None else "q", t)
    d2 = (q_measured - q_sim) ** 2 * mask
    counts = mask.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, np.sqrt(d2.sum(axis=0) / np.maximum(counts, 1)), np.nan)


def _normalised(mismatch: np.ndarray, taking_part: np.ndarray) -> np.ndarray:
    """Each joint's mismatch over its best on the grid (0 for joints without windows)."""
    best = np.maximum(np.nanmin(mismatch, axis=0), 1e-12)  # a model-made record can match to the bit
    return np.where(taking_part, mismatch / np.where(taking_part, best, 1.0), 0.0)


def _parabola_vertex(x: np.ndarray, c: np.ndarray, i: int) -> float:
    """Vertex of the parabola through (x[i-1..i+1], c[i-1..i+1]) (x evenly spaced), within one step of x[i]."""
    if i == 0 or i == len(x) - 1:
        return float(x[i])
    a, b, d = c[i - 1], c[i], c[i + 1]
    curvature = a - 2.0 * b + d
    if not curvature > 0:
        return float(x[i])
    step = x[i + 1] - x[i]
    return float(x[i] + np.clip(0.5 * (a - d) / curvature, -1.0, 1.0) * step)


def fit_presliding(robot: Robot, t: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray, q_measured: np.ndarray, *,
                   flexibility: tuple[np.ndarray, np.ndarray] | None = None, window_s: float = WINDOW_S,
                   grid=GRID, progress: Callable[[str], None] | None = None) -> PreslidingFit:
    """The pre-sliding stiffness c0 of each friction model from a measured tracking error (module docstring).

    ``t`` (N,) [s], ``q_ref`` (N, 6) the logged set-points, ``qd_ref`` their velocities,
    ``q_measured`` (N, 6) the resolver angles (joint units); ``flexibility`` (stiffness,
    damping) of elastic joints as ``rx90 simulate`` takes them. ``robot`` is not changed.
    """
    t, q_ref, qd_ref, q_measured = (np.asarray(x, float) for x in (t, q_ref, qd_ref, q_measured))
    n = robot.friction.n_joints
    if q_ref.shape != q_measured.shape or q_ref.shape != qd_ref.shape or q_ref.shape[0] != t.size or q_ref.shape[1] != n:
        raise Rx90Error(f"expected t (N,) and references, velocities and measured angles (N, {n}); got {t.shape}, "
                        f"{q_ref.shape}, {qd_ref.shape}, {q_measured.shape}", field="q")
    grid = np.asarray(sorted(float(g) for g in grid))
    if grid.size < 3 or np.any(grid <= 0):
        raise Rx90Error(f"need at least three positive factors, got {grid.tolist()}", field="grid")
    mask = reversal_windows(t, qd_ref, window_s)
    samples = mask.sum(axis=0)
    mask[:, samples < MIN_WINDOW_SAMPLES] = False
    taking_part = samples >= MIN_WINDOW_SAMPLES
    if not np.any(taking_part):
        raise Rx90Error("no joint starts, stops or reverses in this record: nothing shows the pre-sliding friction",
                        field="qr")
    C = np.abs(np.asarray(robot.friction.coupling_matrix, float))
    excited = (C[:, taking_part] > 0).any(axis=1)
    trial = robot.with_parameters(robot.parameters)
    own = robot.presliding_model_factors.copy()
    evaluations = [0]

    def run(g):
        evaluations[0] += 1
        trial.presliding_model_factors = own * g
        return _closed_loop_mismatch(trial, t, q_ref, qd_ref, q_measured, mask, flexibility)

    mismatch = []
    for i, g in enumerate(grid):
        if progress:
            progress(f"closed loop with c0 x{g:.3g} ({i + 1}/{grid.size})")
        mismatch.append(run(g))
    mismatch = np.array(mismatch)
    # a model whose minimum sits at an end of the grid: the grid grows by a step there (MAX_EXTENSIONS)
    for _ in range(MAX_EXTENSIONS):
        normalised = _normalised(mismatch, taking_part)
        ends = {int(np.argmin((normalised**2) @ C[k])) for k in np.flatnonzero(excited)} & {0, grid.size - 1}
        if not ends:
            break
        for end in sorted(ends, reverse=True):
            g = grid[end] * (grid[end] / grid[end - 1] if end else grid[0] / grid[1])
            if progress:
                progress(f"closed loop with c0 x{g:.3g} (beyond the grid)")
            row = run(g)
            grid, mismatch = (np.append(grid, g), np.vstack([mismatch, row])) if end else \
                (np.insert(grid, 0, g), np.vstack([row, mismatch]))
    normalised = _normalised(mismatch, taking_part)
    log_grid = np.log(grid)
    factors = np.ones(C.shape[0])
    for k in np.flatnonzero(excited):
        cost = (normalised**2) @ C[k]
        factors[k] = math.exp(_parabola_vertex(log_grid, cost, int(np.argmin(cost))))
    total = (normalised**2).sum(axis=1)
    best_common = float(grid[int(np.argmin(total))])
    if progress:
        progress("closed loop with the per-model factors")
    after = run(factors)
    # both totals on the same scale: each joint over its best of the grid and this run
    both = (_normalised(np.vstack([mismatch, after]), taking_part) ** 2).sum(axis=1)
    total_after = float(both[-1])
    choice = "per model"
    if total_after > float(both[:-1].min()):
        factors = np.where(excited, best_common, 1.0)
        after = mismatch[int(np.argmin(total))] if np.all(excited) else after
        choice = "common"
        if not np.all(excited):  # the unexcited models keep their c0: run it
            after = run(factors)
    before_index = int(np.argmin(np.abs(log_grid)))
    before = mismatch[before_index] if abs(grid[before_index] - 1.0) < 1e-12 else run(1.0)
    return PreslidingFit(model_keys=list(robot.friction.model_keys), factors=factors,
                         stiffness=robot.presliding_stiffness() * factors, grid=grid, mismatch=mismatch,
                         before=before, after=after, best_common=best_common, choice=choice, excited=excited,
                         window_samples=samples, evaluations=evaluations[0])
