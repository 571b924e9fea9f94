"""rx90 sweep on Dask: 2 worker processes against 1 on the same task list, with identical rows.

The tasks: the four demo seams x 3 speeds x 3 placements of ``configs/cells/cell.yaml`` (36 nonlinear
closed-loop runs with the config priors, some of them unreachable at the higher speeds). For each worker count a local cluster is started (timed
apart: process start, imports), every worker is warmed up (the model built, the numba kernels
loaded from the cache, one short seam run; not timed), and then the task list is timed, best of
``repeats``, the worker counts interleaved so that load from other users of the machine hits both
alike. Also timed: the serial path in this process. Target (issue 19): 2 workers >= 1.7x 1 worker
on the 2-core machine, rows identical to the serial run. The process CPU time of the workers is
reported beside the wall time: on a shared machine a ratio below 2 with CPU/wall well below the
worker count means the cores were busy elsewhere; ``cpu_critical_path_speed_up`` (1 worker's CPU time over the
busier of the 2 workers') is the speed-up of the schedule itself, independent of that load. Run: ``.venv/bin/python benchmarks/bench_sweep.py``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import rx90  # noqa: F401  one BLAS thread, before numpy

from rx90.config import load_seam_config
from rx90.pipeline.sweep import DaskExecutor, ModelFiles, SerialExecutor, Task, load_cell, sweep_table

ROOT = Path(__file__).resolve().parents[1]
SEAMS = ("line", "corner_fixed", "corner_follow", "corner_follow_g2")
SPEEDS = (0.1, 0.15, 0.2)  # [m/s]
PLACEMENTS = (0, 2, 4)  # nominal, farther, turned


def _warm_up(files):
    """On a worker: build the model and run one short seam (numba kernels loaded), untimed."""
    from rx90.config import load_seam_config
    from rx90.model.seam.placement import Placement, evaluate_row
    from rx90.pipeline.sweep import worker_model

    robot, _ = worker_model(files)
    seam = load_seam_config(ROOT / "configs" / "seams" / "corner_fixed.yaml")
    evaluate_row(robot, seam, Placement("warm-up", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.4)
    return os.getpid()


def _cpu_seconds():
    return time.process_time()


def tasks() -> list[Task]:
    cell = load_cell(ROOT / "configs" / "cells" / "cell.yaml")
    seams = [load_seam_config(ROOT / "configs" / "seams" / f"{name}.yaml") for name in SEAMS]
    return [Task(seam, s, cell.placements[p], p, v) for s, seam in enumerate(seams) for p in PLACEMENTS for v in SPEEDS]


def main(repeats: int = 3) -> dict:
    files = ModelFiles.read(ROOT / "configs" / "robots" / "rx90b.yaml", None)
    todo = tasks()
    executors, startup = {}, {}
    for n in (1, 2):
        start = time.perf_counter()
        executors[n] = DaskExecutor(files, 0, workers=n)
        executors[n].client.run(_warm_up, files)
        startup[n] = time.perf_counter() - start
    wall = {1: [], 2: []}
    cpu = {1: [], 2: []}
    tables = {}
    try:
        for _ in range(repeats):
            for n in (1, 2):
                client = executors[n].client
                before = client.run(_cpu_seconds)
                start = time.perf_counter()
                rows = executors[n].run(todo, None, 0, len(todo))
                wall[n].append(time.perf_counter() - start)
                after = client.run(_cpu_seconds)
                cpu[n].append({worker: after[worker] - before[worker] for worker in after})
                tables[n] = sweep_table(rows)
    finally:
        for executor in executors.values():
            executor.close()
    serial = SerialExecutor(files, 0)
    serial.run(todo[:1], None, 0, 1)  # this process's warm-up
    start = time.perf_counter()
    serial_table = sweep_table(serial.run(todo, None, 0, len(todo)))
    serial_wall = time.perf_counter() - start
    identical = all(tables[n].equals(serial_table) for n in (1, 2))
    best = {n: min(range(repeats), key=lambda k: wall[n][k]) for n in (1, 2)}
    load = os.getloadavg()
    summary = {
        "tasks": len(todo),
        "statuses": serial_table.status.value_counts().to_dict(),
        "wall_s": {f"{n}_worker{'s' if n > 1 else ''}": wall[n] for n in (1, 2)},
        "worker_cpu_s": {f"{n}_worker{'s' if n > 1 else ''}": [sorted(c.values()) for c in cpu[n]] for n in (1, 2)},
        "cpu_per_wall_best": {str(n): sum(cpu[n][best[n]].values()) / wall[n][best[n]] for n in (1, 2)},
        # the schedule's speed-up were each worker given a core: 1 worker's CPU over the busier of the 2 workers'
        "cpu_critical_path_speed_up": [sum(c1.values()) / max(c2.values()) for c1, c2 in zip(cpu[1], cpu[2])],
        "serial_in_process_s": serial_wall,
        "cluster_start_and_warm_up_s": {str(n): startup[n] for n in (1, 2)},
        "speed_up_2_vs_1": min(wall[1]) / min(wall[2]),
        "target_speed_up": 1.7,
        "rows_identical_to_serial": identical,
        "load_average_1_5_15_min": list(load),
        "cores": os.cpu_count(),
    }
    return summary


if __name__ == "__main__":
    print(json.dumps(main(), indent=2))
