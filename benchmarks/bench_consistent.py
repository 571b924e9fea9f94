"""Solve time of the consistent estimator against the SVD of the full regressor, 64 000 raw samples.

Problem: the RX90B along a random Fourier excitation (tests' generator, thesis 4.75) at 250 Hz,
64 000 samples, torques from the model's own regressor with 0.2 % x T_max noise, rows scaled by
1/T_max (4.67); the prior is the truth with link 6 (tool and payload) 10 % heavier, like a CAD
estimate. Timed (one BLAS thread, rx90's default): ``np.linalg.svd`` of the 6·64000 x 82 row- and
column-scaled regressor (the truncated-SVD identifier's decomposition, 4.40); the accumulation of
(R, z) by :class:`RunningLeastSquares` in blocks of 1000 samples; ``ConsistentIdentifier.fit`` on
(R, z) with the truncated SVD's unused directions as ``null_basis`` (its whole fit, and the
cvxpy + Clarabel solve inside it). Target (issue 15): the fit at most 20x the SVD. Prints JSON.
Run: ``.venv/bin/python benchmarks/bench_consistent.py [--samples 64000] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rx90  # noqa: F401  one BLAS thread before numpy loads

import numpy as np

from rx90.model.consistent import ConsistentIdentifier, RunningLeastSquares, constraint_layout
from rx90.model.identification import TruncatedSVDIdentifier, column_scale, link_realisability
from rx90.model.robot import load_robot

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from synthetic import random_fourier  # noqa: E402


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=64000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    robot = load_robot(ROOT / "configs" / "robots" / "rx90b.yaml")
    truth = robot.p_prior.copy()
    prior = truth.copy()
    prior[50:60] *= 1.10
    trajectory, _ = random_fourier(robot, seed=5)
    t = np.arange(args.samples) / 250.0
    q, qd, qdd = trajectory(t)
    A = robot.regressor(q, qd, qdd)
    t_max = np.asarray(robot.max_joint_torque, float)
    row_scale = np.tile(1.0 / t_max, args.samples)
    b = (A @ truth + 0.002 * np.tile(t_max, args.samples) * np.random.default_rng(5).standard_normal(A.shape[0])) * row_scale
    A *= row_scale[:, None]
    h = column_scale(prior)

    svd_times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        np.linalg.svd(A * h[None, :], full_matrices=False)
        svd_times.append(time.perf_counter() - start)
    svd = TruncatedSVDIdentifier().fit(A, b, row_scale=np.ones(b.size), prior=prior)

    start = time.perf_counter()
    acc = RunningLeastSquares(A.shape[1])
    for first in range(0, A.shape[0], 6000):
        acc.add(A[first:first + 6000], b[first:first + 6000])
    accumulate_s = time.perf_counter() - start

    layout = constraint_layout(robot.parameter_names, robot.parameter_groups)
    fit_times, solve_times = [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        est = ConsistentIdentifier().fit(acc.R, acc.z, prior=prior, column_scale=h, null_basis=svd.V_[:, svd.n_singular_:],
                                         residual_offset=acc.residual_offset, n_rows=acc.n_rows,
                                         names=robot.parameter_names, **layout.fit_kwargs())
        fit_times.append(time.perf_counter() - start)
        solve_times.append(est.solve_time_s_)

    svd_s, fit_s, solve_s = min(svd_times), min(fit_times), min(solve_times)
    result = {
        "samples": args.samples, "rows": int(A.shape[0]), "parameters": int(A.shape[1]),
        "svd_s": svd_s, "accumulate_qr_s": accumulate_s, "consistent_fit_s": fit_s, "consistent_solve_s": solve_s,
        "ratio_fit_to_svd": fit_s / svd_s, "ratio_solve_to_svd": solve_s / svd_s,
        "ratio_accumulate_plus_fit_to_svd": (accumulate_s + fit_s) / svd_s,
        "n_singular": int(svd.n_singular_), "status": est.status_, "active_constraints": est.active_constraints_,
        "svd_links_realisable": [link_realisability(svd.parameters_[10 * k:10 * k + 10], k + 1).realisable for k in range(6)],
        "payload_link6_mass_kg": {"truth": float(truth[50]), "prior": float(prior[50]), "svd": float(svd.parameters_[50]),
                                  "consistent": float(est.parameters_[50])},
    }
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
