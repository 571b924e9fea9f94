"""Perturbation method (thesis 5.3, 5.4.2) against the nonlinear closed loop, on the 12 s straight line.

Prints (JSON), from one run: the preprocessing time (nominal inverse dynamics and linearisation
at 300 points, :func:`rx90.model.ltv.linearise_trajectory`) and, best of ``repeats`` interleaved
runs so that machine load hits both alike, the simulation times of the nonlinear model
(:func:`rx90.model.closed_loop.simulate`) and of the LTV model
(:func:`rx90.model.ltv.simulate_perturbation`, output equation and validity check included) with
their ratio (target of issue 9: at least 10). A breakdown per 250 µs step says what dominates:
the Pinocchio calls of the nonlinear arm (crba + 2 rnea, measured bare), the LTV loop (one numba
call for all steps), within it the LTV arm terms (interpolation + LTV inverse dynamics, measured
bare) and the engine's shared controller, friction and ROS2-stage kernels (the rest). Numba
kernels are loaded (or compiled) by a warm-up run first, not timed.
Run: ``.venv/bin/python benchmarks/bench_ltv.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numba
import numpy as np
import pinocchio as pin

from rx90.config import load_seam_config
from rx90.model import ltv
from rx90.model.closed_loop import simulate
from rx90.model.robot import load_robot
from rx90.model.seam import seam_path
from rx90.pipeline.preprocess import compare_with_nonlinear
from rx90.pipeline.simulate import joint_path

ROOT = Path(__file__).resolve().parents[1]


class _TimedArm(ltv.LTVArm):
    """The LTV arm, recording the time of its numba loop."""

    loop_s = 0.0

    def run(self, loop, *args):
        start = time.perf_counter()
        out = super().run(loop, *args)
        self.loop_s = time.perf_counter() - start
        return out


@numba.njit(cache=False)
def _arm_terms(n_steps, h, grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period,
               q_start, q_end, rotor, q):
    """Per step what the LTV loop adds to the engine: one interpolation and two LTV inverse dynamics."""
    matrices = np.zeros((3, 6, 6))
    vectors = np.zeros((4, 6))
    tau = np.zeros(6)
    zero = np.zeros(6)
    total = 0.0
    cursor = 0
    for k in range(n_steps):
        t = knot_start + k * h
        cursor = ltv._locate(grid, t, cursor)
        ltv.ltv_interpolate(grid, mass, damping, stiffness, torque, torque_rate, coef, knot_start, knot_period,
                            q_start, q_end, cursor, t, matrices, vectors)
        ltv.ltv_inverse_dynamics(matrices, vectors, q[k], q[k], zero, rotor, tau)
        total += tau[0]
        ltv.ltv_inverse_dynamics(matrices, vectors, q[k], q[k], q[k], rotor, tau)
        total += tau[1]
    return total


def _pinocchio_per_step(robot, q: np.ndarray, qd: np.ndarray) -> float:
    """Seconds per step of the nonlinear arm's Pinocchio calls (crba + 2 rnea), bare."""
    model, data = robot.model, robot.model.createData()
    zero = np.zeros(6)
    start = time.perf_counter()
    for k in range(q.shape[0]):
        pin.crba(model, data, q[k])
        pin.rnea(model, data, q[k], qd[k], zero)
        pin.rnea(model, data, q[k], qd[k], zero)
    return (time.perf_counter() - start) / q.shape[0]


def main(repeats: int = 5, points: int = ltv.DEFAULT_POINTS) -> dict:
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    seam = load_seam_config(ROOT / "configs" / "seams" / "line.yaml")
    sp = seam_path(seam)
    q_ref, qd_ref = joint_path(robot, seam, sp)
    t_ref = sp.path.t
    start = time.perf_counter()
    model = ltv.linearise_trajectory(robot, t_ref=t_ref, q_ref=q_ref, qd_ref=qd_ref, n_points=points)
    preprocess_s = time.perf_counter() - start

    start = time.perf_counter()  # warm-up: load or compile the kernels of both engines
    simulate(robot=robot, q_ref=q_ref[:50], t_ref=t_ref[:50], qd_ref=qd_ref[:50])
    simulate(robot=robot, q_ref=q_ref[:50], t_ref=t_ref[:50], qd_ref=qd_ref[:50], arm=model.arm())
    model.tip_output(t_ref[:2], q_ref[:2])
    warm_up_s = time.perf_counter() - start

    nonlinear_times, ltv_times, loop_times = [], [], []
    arm = _TimedArm(model)
    for _ in range(repeats):
        start = time.perf_counter()
        nonlinear = simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref)
        nonlinear_times.append(time.perf_counter() - start)
        start = time.perf_counter()
        result = ltv.simulate_perturbation(robot=robot, ltv=model, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref)
        ltv_times.append(time.perf_counter() - start)
        simulate(robot=robot, q_ref=q_ref, t_ref=t_ref, qd_ref=qd_ref, arm=arm)
        loop_times.append(arm.loop_s)
    n_steps = nonlinear.t.size - 1
    fine_q = model.nominal.motion(t_ref[0] + np.arange(n_steps) * 2.5e-4, 0)[0]
    tables = arm._tables
    _arm_terms(10, 2.5e-4, *tables, fine_q)
    start = time.perf_counter()
    _arm_terms(n_steps, 2.5e-4, *tables, fine_q)
    arm_terms_s = time.perf_counter() - start
    pinocchio_s = _pinocchio_per_step(robot, fine_q[::4], fine_q[::4] * 0.0 + qd_ref[0])
    t_nonlinear, t_ltv, t_loop = min(nonlinear_times), min(ltv_times), min(loop_times)
    accuracy = compare_with_nonlinear(robot, sp, result, nonlinear)
    summary = {
        "experiment": "configs/seams/line.yaml (thesis 5.4 straight line, 100 mm/s, 12 s), LuGre, quantisation on",
        "points": model.n_points,
        "steps": n_steps,
        "preprocess_s": preprocess_s,
        "nonlinear_simulate_s": t_nonlinear,
        "ltv_simulate_s": t_ltv,
        "ratio_nonlinear_to_ltv": t_nonlinear / t_ltv,
        "target_ratio": 10.0,
        "per_step_us": {
            "nonlinear_total": 1e6 * t_nonlinear / n_steps,
            "nonlinear_pinocchio_crba_2rnea_bare": 1e6 * pinocchio_s,
            "ltv_total": 1e6 * t_ltv / n_steps,
            "ltv_loop": 1e6 * t_loop / n_steps,
            "ltv_arm_terms_bare": 1e6 * arm_terms_s / n_steps,
            "engine_kernels_controller_friction_ros2 (ltv_loop - arm terms)": 1e6 * (t_loop - arm_terms_s) / n_steps,
        },
        "ltv_outside_loop_s (setup, micro-interpolation, output equation, validity)": t_ltv - t_loop,
        "warm_up_s (kernel load or compile, not timed above)": warm_up_s,
        "path_error_difference_max_um": accuracy["path_error_difference_max_um"],
        "path_error_difference_median_um": accuracy["path_error_difference_median_um"],
        "torque_difference_p95_percent_of_max": accuracy["torque_difference_p95_percent_of_max"],
    }
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
