"""Closed-loop simulation speed on the 12 s straight line of thesis 5.4 (48 000 steps at 4 kHz).

Prints (JSON) the real-time factor of :func:`rx90.model.closed_loop.simulate` and its ratio to a
floor loop of bare ``pin.aba`` calls at the same step count, measured in the same run (best of
``repeats`` for both, interleaved so that machine load hits both alike). Numba kernels are compiled
(or loaded from the cache) by a warm-up run first, which is not timed. Targets (issue 5): real-time
factor >= 10 on the 2-core machine, ratio to the floor <= 5. The thesis needed 60 minutes for
this run (5.4.1). Also the same run with Masing pre-sliding (its reversal memory) over LuGre's, interleaved. Run: ``.venv/bin/python benchmarks/bench_simulate.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from rx90.model.seam.cartesian import joint_reference, thesis_straight_line
from rx90.model.closed_loop import simulate
from rx90.model.arm.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]


def floor_loop(robot, q: np.ndarray, qd: np.ndarray, n_steps: int) -> float:
    """Seconds for ``n_steps`` bare pin.aba calls (the cheapest forward dynamics per step)."""
    model, data = robot.model, robot.model.createData()
    tau = np.zeros(6)
    n_ref = q.shape[0]
    start = time.perf_counter()
    for k in range(n_steps):
        i = k % n_ref
        pin.aba(model, data, q[i], qd[i], tau)
    return time.perf_counter() - start


def main(repeats: int = 5) -> dict:
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    path = thesis_straight_line()
    q_ref, qd_ref = joint_reference(robot, path)
    start = time.perf_counter()
    simulate(robot=robot, q_ref=q_ref[:50], t_ref=path.t[:50], qd_ref=qd_ref[:50])
    simulate(robot=robot, q_ref=q_ref[:50], t_ref=path.t[:50], qd_ref=qd_ref[:50], presliding="masing")
    warm_up = time.perf_counter() - start
    simulated_time = float(path.t[-1] - path.t[0])
    sim_times, floor_times, masing_times = [], [], []
    n_steps = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = simulate(robot=robot, q_ref=q_ref, t_ref=path.t, qd_ref=qd_ref)
        sim_times.append(time.perf_counter() - start)
        n_steps = result.t.shape[0] - 1
        floor_times.append(floor_loop(robot, q_ref, qd_ref, n_steps))
        start = time.perf_counter()
        simulate(robot=robot, q_ref=q_ref, t_ref=path.t, qd_ref=qd_ref, presliding="masing")
        masing_times.append(time.perf_counter() - start)
    t_sim, t_floor = min(sim_times), min(floor_times)
    summary = {
        "experiment": "thesis 5.4 straight line, 100 mm/s, LuGre, quantisation on",
        "simulated_time_s": simulated_time,
        "steps": n_steps,
        "step_s": float(result.t[1] - result.t[0]),
        "simulate_s": t_sim,
        "real_time_factor": simulated_time / t_sim,
        "us_per_step": 1e6 * t_sim / n_steps,
        "floor_aba_s": t_floor,
        "floor_us_per_call": 1e6 * t_floor / n_steps,
        "ratio_to_floor": t_sim / t_floor,
        "masing_over_lugre": min(masing_times) / t_sim,
        "warm_up_s (compile or cache load, not timed above)": warm_up,
        "max_abs_joint_error_rad": np.abs(result.joint_error).max(axis=0).tolist(),
    }
    print(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
