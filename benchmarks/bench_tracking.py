"""What ``rx90 fit-tracking`` costs against one closed-loop run of the same log.

The fit runs the model's closed loop once per cabinet option, once per common factor on each
fitted gain and on c0 (and per grid extension), once with the per-joint gains and once with the
per-model c0 factors: its cost is a count of closed-loop runs,
plus what is not a run (windows, normalisation, parabolas). This prints (JSON) the fit's wall time
on a model-made log (the priors' closed loop, 10 s with starts, stops and reversals on every joint,
a velocity step on joints 4 and 6), one closed-loop run's wall time on the same log (best of
``repeats``, interleaved with the fits), their ratio and the number of runs the fit made: the
ratio over the run count is the fit's overhead per run (target: below 1.1, the runs are the cost).
Run: ``.venv/bin/python benchmarks/bench_tracking.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from rx90.model.closed_loop import simulate
from rx90.model.closed_loop.tracking_fit import TrackingRecord, fit_tracking
from rx90.pipeline.models import robot_from_params

ROOT = Path(__file__).resolve().parents[1]


def model_made_log(robot, seconds: float = 10.0, rate: float = 250.0) -> TrackingRecord:
    t = np.arange(0.0, seconds, 1.0 / rate)
    q0 = np.array([0.0, -0.3, 0.5, 0.0, 0.6, 0.0])
    s = np.clip(t - 0.5, 0.0, None)[:, None]
    amplitude, frequency = np.array([0.08, 0.05, 0.06, 0.1, 0.08, 0.1]), np.array([0.4, 0.35, 0.45, 0.5, 0.4, 0.55])
    q_ref = q0 + amplitude * (1.0 - np.cos(2 * np.pi * frequency * s))
    qd_ref = amplitude * 2 * np.pi * frequency * np.sin(2 * np.pi * frequency * s) * (t[:, None] > 0.5)
    truth = robot.with_parameters(robot.parameters)
    truth.presliding_model_factors = np.array([2.0, 0.5, 1.6, 0.6, 1.0, 1.0, 1.0])
    truth.controller_overrides = {"computation_delay": 1}
    q = simulate(robot=truth, q_ref=q_ref, t_ref=t, qd_ref=qd_ref, seed=0).at("q", t)
    return TrackingRecord(t, q_ref, qd_ref, q, name="model-made")


def main(repeats: int = 3) -> dict:
    robot = robot_from_params(ROOT / "configs" / "robots" / "rx90b.yaml", None)
    record = model_made_log(robot)
    fit_tracking(robot, record)  # warm-up: numba kernels compiled or loaded
    runs, fits, evaluations = [], [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        simulate(robot=robot, q_ref=record.q_ref, t_ref=record.t, qd_ref=record.qd_ref, seed=0).at("q", record.t)
        runs.append(time.perf_counter() - start)
        start = time.perf_counter()
        fit = fit_tracking(robot, record)
        fits.append(time.perf_counter() - start)
        evaluations = fit.closed_loop_runs
    run, whole = min(runs), min(fits)
    result = {"log_s": float(record.t[-1]), "closed_loop_run_s": round(run, 3), "fit_s": round(whole, 3),
              "fit_over_run": round(whole / run, 2), "closed_loop_runs_in_fit": evaluations,
              "overhead_per_run": round(whole / run / evaluations, 3), "controller": fit.controller,
              "factors": np.round(fit.presliding.factors, 3).tolist(),
              "gain_factors": {f: np.round(x, 3).tolist() for f, x in fit.gains.factors.items()}}
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
