"""Time of the default ``rx90 excite`` run and what its optimiser gains over random trajectories.

Runs the stage with its defaults (100 feasible random trajectories, 4 SLSQP starts of 80
iterations from the best of them, RX90B, seed 0) into a temporary folder, then, as an
independent check, scores 100 more feasible random trajectories drawn with another seed. Prints
JSON: wall time of the default run (target <= 300 s on 2 cores), sigma_r of the optimised
trajectory and its ratios to the median and the best random sigma_r (the stage's own pool, which
the starts come from, and the independent set), condition numbers and log-dets, per-start values.
Run: ``.venv/bin/python benchmarks/bench_excite.py [--skip-independent]``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rx90.model.identification import excitation as ex
from rx90.model.arm.robot import load_robot
from rx90.pipeline.excite import run_excite

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
TARGET_SECONDS = 300.0


def independent_baseline(design: ex.ExcitationDesign, count: int = 100, seed: int = 1_000_003) -> dict:
    """sigma_r of ``count`` feasible random trajectories from another seed, same limits and harmonics."""
    robot = load_robot(ROBOT)
    settings = design.settings
    start = time.perf_counter()
    trajectories = ex.random_feasible_trajectories(
        robot,
        design.constraints,
        count,
        np.random.default_rng(seed),
        harmonics=settings["harmonics"],
        omega0=settings["omega0"],
        n_periods=settings["n_periods"],
    )
    qualities = [
        ex.trajectory_quality(robot, t, design.rank, samples_per_period=settings["report_samples_per_period"])
        for t in trajectories
    ]
    sigma = np.array([q.sigma_min for q in qualities])
    return {
        "count": len(qualities),
        "seconds": time.perf_counter() - start,
        "sigma_min_median": float(np.median(sigma)),
        "sigma_min_best": float(sigma.max()),
        "ratio_to_median": design.quality.sigma_min / float(np.median(sigma)),
        "ratio_to_best": design.quality.sigma_min / float(sigma.max()),
        "condition_number_median": float(np.median([q.condition_number for q in qualities])),
        "log_det_median": float(np.median([q.log_det for q in qualities])),
    }


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        result = run_excite(robot_path=ROBOT, out_dir=folder, force=True)
        wall = time.perf_counter() - start
    summary = result.summary
    report = {
        "robot": ROBOT.name,
        "default_run_seconds": wall,
        "design_seconds": summary["seconds"],
        "target_seconds": TARGET_SECONDS,
        "within_target": wall <= TARGET_SECONDS,
        "cpu_count": os.cpu_count(),
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "sigma_min": summary["sigma_min"],
        "random_count": summary["random_count"],
        "random_sigma_min_median": summary["random_sigma_min_median"],
        "random_sigma_min_best": summary["random_sigma_min_best"],
        "ratio_to_random_median": summary["ratio_to_random_median"],
        "ratio_to_random_best": summary["ratio_to_random_best"],
        "condition_number": summary["condition_number"],
        "random_condition_number_median": summary["random_condition_number_median"],
        "log_det": summary["log_det"],
        "random_log_det_median": summary["random_log_det_median"],
        "start_sigma_min": summary["start_sigma_min"],
        "optimised_sigma_min": summary["optimised_sigma_min"],
        "iterations": summary["iterations"],
        "evaluation_samples_per_period": summary["evaluation_samples_per_period"],
        "binding_constraint": summary["binding_constraint"],
    }
    if "--skip-independent" not in argv:
        report["independent_random"] = independent_baseline(result.design)
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
