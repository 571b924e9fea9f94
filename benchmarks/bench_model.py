"""Regressor throughput against a bare Pinocchio computeJointTorqueRegressor loop (same run).

Prints samples/s of ``Robot.regressor`` (links + motors + spring + friction columns, 82 for the
RX90B) and its ratio to the floor: the same number of bare ``pin.computeJointTorqueRegressor``
calls (results discarded), and to the same loop storing its 6x60 outputs in an array (the
regressor must store its output; on this machine writing fresh memory is slow, page faults).
Target ratio <= 2. Run: ``.venv/bin/python benchmarks/bench_model.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from rx90.model.arm.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main(n: int = 8000) -> dict:
    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.config.limits.q_min, robot.config.limits.q_max, size=(n, 6))
    qd = rng.uniform(-2, 2, size=(n, 6))
    qdd = rng.uniform(-10, 10, size=(n, 6))
    model, data = robot.model, robot.model.createData()

    def floor():
        for k in range(n):
            pin.computeJointTorqueRegressor(model, data, q[k], qd[k], qdd[k])

    def floor_stored():
        out = np.empty((n, 6, 60))
        for k in range(n):
            out[k] = pin.computeJointTorqueRegressor(model, data, q[k], qd[k], qdd[k])

    def ours():
        robot.regressor(q, qd, qdd)

    t_floor = best_of(floor)
    t_floor_stored = best_of(floor_stored)
    t_ours = best_of(ours)
    t_rnea = best_of(lambda: robot.inverse_dynamics(q, qd, qdd))
    result = {
        "samples": n,
        "regressor_samples_per_s": n / t_ours,
        "floor_samples_per_s": n / t_floor,
        "ratio_to_floor": t_ours / t_floor,
        "ratio_to_floor_that_stores_its_output": t_ours / t_floor_stored,
        "inverse_dynamics_samples_per_s": n / t_rnea,
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
