"""The virtual robot's plant cost per simulated second (issue 17).

Runs the default excitation trajectory (one 8 s period after the fade-in, i.e. the first 16 s)
on the virtual robot (this robot, no effects) and prints (JSON) its cost per simulated second,
its real-time factor (wall and CPU time: the CPU time is what the plant costs when the shared
machine lets it run), and its ratio to a bare MuJoCo loop of the same number of ``mj_step`` calls
on the same model (C steps from a numba loop, no controller, no friction), measured in the same
run, interleaved, best of ``repeats``. The plant: 12 DOF (6 links, 6 rotors), 7 tendons, 16 kHz
MuJoCo steps, the 4 kHz cabinet + Maxwell-slip kernel. Numba kernels are compiled (or loaded from
the cache) by a warm-up run first, which is not timed. Target: real-time factor >= 5 on the
2-core machine (``make demo`` under 15 minutes). Run: ``.venv/bin/python benchmarks/bench_virtual.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numba
import numpy as np

from rx90.config import load_robot_config
from rx90.virtual.effects import VirtualRobot
from rx90.virtual.experiments import ExcitationReference
from rx90.virtual.plant import MJ_STEP

ROOT = Path(__file__).resolve().parents[1]


@numba.njit
def _bare_steps(step, model_address, data_address, n):
    for _ in range(n):
        step(model_address, data_address)


def bare_loop(virtual: VirtualRobot, n_steps: int) -> float:
    """Seconds for ``n_steps`` bare mj_step calls of the plant's own model from a numba loop."""
    arm = virtual.plant.arm
    arm.set_state(np.array([0.0, 0.2, 1.0, 0.0, 0.8, 0.0]))
    start = time.perf_counter()
    _bare_steps(MJ_STEP, arm.model._address, arm.data._address, n_steps)
    return time.perf_counter() - start


def main(repeats: int = 3, seconds: float = 16.0) -> dict:
    config = load_robot_config(ROOT / "configs" / "robots" / "rx90b.yaml")
    reference = ExcitationReference.default(config)
    n = int(round(seconds * 250)) + 1
    t, q = reference.t[:n], reference.q[:n]
    virtual = VirtualRobot(config, {})
    virtual.plant.run(t_ref=t[:251], q_ref=q[:251], seed=0)  # warm-up: compile / load the kernels
    _bare_steps(MJ_STEP, virtual.plant.arm.model._address, virtual.plant.arm.data._address, 10)
    steps = int(round(seconds / virtual.plant.arm.model.opt.timestep))
    plant_s, bare_s, plant_cpu = [], [], []
    for r in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        run = virtual.plant.run(t_ref=t, q_ref=q, seed=r)
        plant_s.append(time.perf_counter() - start)
        plant_cpu.append(time.process_time() - cpu)
        bare_s.append(bare_loop(virtual, steps))
    simulated = float(run.t[-1])
    best_plant, best_bare = min(plant_s), min(bare_s)
    return {
        "simulated_s": simulated,
        "mujoco_timestep_s": float(virtual.plant.arm.model.opt.timestep),
        "mj_steps": steps,
        "plant_wall_s_per_simulated_s": best_plant / simulated,
        "plant_cpu_s_per_simulated_s": min(plant_cpu) / simulated,
        "real_time_factor_cpu": simulated / min(plant_cpu),
        "real_time_factor": simulated / best_plant,
        "bare_mj_step_wall_s_per_simulated_s": best_bare / simulated,
        "ratio_to_bare_mj_step": best_plant / best_bare,
        "emergency_stop": run.emergency_stop,
    }


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
