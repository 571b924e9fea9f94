"""Identification cost, as ratios within one run (issue #15).

1. **Regressor** on an averaged excitation period: the 82-column regressor against a bare Pinocchio
   ``computeJointTorqueRegressor`` loop over the same samples (the floor).
2. **Consistent against SVD** on 64 000 raw samples (8 repeats x 4 periods x 2000 samples at 250 Hz,
   no averaging): the thesis's solve is the SVD of the 384 000 x 82 scaled regressor; the
   consistent estimator (cvxpy + Clarabel) works on the 82 x 82 running-QR factor. Reported: the
   consistent solve over the SVD solve (target <= 20x), and QR accumulation + consistent solve
   over the SVD solve.
3. **Scale**: ``rx90 identify`` on point-to-point records at 5 kHz of 0.1, 1 and 3 million samples
   (a 20 s motion repeated; non-periodic, parallel-filtered, switching friction), each in a fresh
   process: peak resident memory and wall time, and the time per sample relative to the
   0.1-million run (1.0 = linear).

4. **IDIM-IV against least squares** (:func:`iv_against_ls`): IV's time over the LS solve's.

Run: ``.venv/bin/python benchmarks/bench_identify.py [--quick]`` (``--quick``: 0.1 and 1 million only;
``--iv``: item 4 only).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pinocchio as pin

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from synthetic import excitation_measurement, point_to_point_motion  # noqa: E402  (test data generators, benchmark only)

from rx90.artefacts import Provenance, save_table  # noqa: E402
from rx90.model.identification.consistent import ConsistentIdentifier, constraint_layout  # noqa: E402
from rx90.model.identification.solvers import RunningLeastSquares, TruncatedSVDIdentifier, column_scale  # noqa: E402
from rx90.model.arm.robot import load_robot  # noqa: E402
from rx90.pipeline.measurements import load_measurement, to_samples  # noqa: E402

ROBOT = ROOT / "configs" / "robots" / "rx90b.yaml"
SCALE_RATE_HZ = 5000.0


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def regressor_and_solvers() -> dict:
    robot = load_robot(ROBOT)
    with tempfile.TemporaryDirectory() as tmp:
        path = excitation_measurement(Path(tmp) / "m.parquet", robot, seed=0, repeats=8, periods=4, harmonics=10)
        m = load_measurement(path, robot)
        samples = to_samples(m)
    _, t_regressor = timed(lambda: robot.regressor(samples.q, samples.qd, samples.qdd))
    data = robot.model.createData()

    def bare(q, qd, qdd):
        for k in range(q.shape[0]):
            pin.computeJointTorqueRegressor(robot.model, data, q[k], qd[k], qdd[k])

    _, t_floor = timed(lambda: bare(samples.q, samples.qd, samples.qdd))
    # 64 000 raw samples: every sample of every repeat
    qd = np.gradient(m.q, 1 / m.sample_rate_hz, axis=0)
    qdd = np.gradient(qd, 1 / m.sample_rate_hz, axis=0)
    A = robot.regressor(m.q, qd, qdd)
    row_scale = np.tile(1.0 / robot.max_joint_torque, m.q.shape[0])
    As, bs = A * row_scale[:, None], m.tau.reshape(-1) * row_scale
    h = column_scale(robot.p_prior)
    _, t_svd = timed(lambda: np.linalg.svd(As * h[None, :], full_matrices=False))
    problem, t_qr = timed(lambda: RunningLeastSquares(robot.n_parameters).add(As, bs))
    ident = TruncatedSVDIdentifier().fit_problem(problem, prior=robot.p_prior)
    layout = constraint_layout(robot.parameter_names, robot.parameter_groups)
    fit = ConsistentIdentifier()
    fit.fit(problem.R, problem.z, prior=robot.p_prior, column_scale=ident.column_scale_,  # warm-up (cvxpy compile)
            null_basis=ident.V_[:, ident.n_singular_:], residual_offset=problem.residual_offset, n_rows=problem.n_rows,
            **layout.fit_kwargs())
    _, t_consistent = timed(lambda: fit.fit(problem.R, problem.z, prior=robot.p_prior, column_scale=ident.column_scale_,
                                            null_basis=ident.V_[:, ident.n_singular_:],
                                            residual_offset=problem.residual_offset, n_rows=problem.n_rows,
                                            **layout.fit_kwargs()))
    return {
        "averaged_samples": len(samples),
        "regressor_ratio_to_bare_pinocchio": t_regressor / t_floor,
        "raw_samples": int(m.q.shape[0]),
        "svd_of_raw_regressor_s": t_svd,
        "running_qr_s": t_qr,
        "consistent_solve_s": t_consistent,
        "consistent_over_svd": t_consistent / t_svd,
        "qr_and_consistent_over_svd": (t_qr + t_consistent) / t_svd,
    }


def write_scale_record(path: Path, n_samples: int) -> Path:
    """A non-periodic 5 kHz record of ``n_samples``: a 20 s point-to-point motion repeated, its inverse
    dynamics plus 0.5 % noise (the motion repeats, the file has no period: it is filtered as a log)."""
    robot = load_robot(ROBOT)
    _, q, qd, qdd = point_to_point_motion(robot, rate_hz=SCALE_RATE_HZ, moves=14, seed=3)
    base = min(q.shape[0], n_samples)
    tau = robot.inverse_dynamics(q[:base], qd[:base], qdd[:base])
    reps = int(np.ceil(n_samples / base))
    q_all = np.tile(q[:base], (reps, 1))[:n_samples]
    tau_all = np.tile(tau, (reps, 1))[:n_samples]
    tau_all += 0.005 * robot.max_joint_torque * np.random.default_rng(1).standard_normal(tau_all.shape)
    frame = {"t": np.arange(n_samples) / SCALE_RATE_HZ}
    for j in range(6):
        frame[f"q{j + 1}"], frame[f"tau{j + 1}"] = q_all[:, j], tau_all[:, j]
    extra = {"robot": robot.name, "experiment": "point_to_point", "sample_rate_hz": SCALE_RATE_HZ}
    return save_table(path, pd.DataFrame(frame), Provenance.new("measurement/1", "bench", {}, extra=extra))


def scale_child(path: str, out: str) -> None:
    """In a fresh process: identify one record, print wall time and peak memory."""
    from rx90.pipeline.identify import run_identify

    start = time.perf_counter()
    result = run_identify(robot_path=ROBOT, data=[Path(path)], out=Path(out), presliding="switching", force=True)
    wall = time.perf_counter() - start
    # VmHWM: this process's own peak (ru_maxrss would carry the parent's high-water mark over the exec)
    status = Path("/proc/self/status").read_text() if Path("/proc/self/status").exists() else ""
    hwm = [line.split()[1] for line in status.splitlines() if line.startswith("VmHWM:")]
    peak_mb = int(hwm[0]) / 1024.0 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"wall_s": wall, "peak_memory_mb": peak_mb, "payload_mass_kg": result.summary["payload_mass_kg"],
                      "filter": result.summary["filter"][0]["description"]}))


def scale(sizes) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = write_scale_record(Path(tmp) / f"ptp_{n}.parquet", n)
            child = subprocess.run([sys.executable, __file__, "--child", str(path), str(Path(tmp) / f"out_{n}")],
                                   capture_output=True, text=True, check=True)
            row = json.loads(child.stdout.strip().splitlines()[-1]) | {"samples": n}
            rows.append(row)
            path.unlink()
    base = rows[0]["wall_s"] / rows[0]["samples"]
    for row in rows:
        row["time_per_sample_relative_to_smallest"] = row["wall_s"] / row["samples"] / base
    return rows


def iv_against_ls() -> dict:
    """IDIM-IV's cost as a ratio to the least-squares solve it starts from (issue 30): one repeat of the
    virtual RX90B's 4 x 8 s excitation (closed loop, reference logged), LuGre x1 friction at reversals.
    LS: ``identify_parameters(method="svd")`` (time-block cross-validation of the rank + scaled SVD);
    IV: ``identify_iv`` from it (per iteration one closed-loop simulation of the averaged period twice,
    the instruments' filtered regressor and the cross-products, then the held-out folds)."""
    from rx90.model.identification.estimate import identify_parameters
    from rx90.model.identification.instrumental import identify_iv
    from rx90.model.identification.problem import build_problem
    from rx90.pipeline.measure import run_measure_excitation
    from rx90.pipeline.measurements import records_of

    robot = load_robot(ROBOT)
    with tempfile.TemporaryDirectory() as tmp:
        path = run_measure_excitation(robot=ROBOT, out=Path(tmp) / "m", repeats=1, seed=11).measurement_path
        records, _ = records_of(robot, [path])
    mode = ("lugre", 1.0)
    problem, t_build = timed(lambda: build_problem(robot, records, [mode], row_scaling=robot.config.drive.identification_row_scaling))
    ls, t_ls = timed(lambda: identify_parameters(robot, problem, method="svd"))
    iv, t_iv = timed(lambda: identify_iv(robot, records, problem, mode, ls.parameters, n_singular=ls.n_singular))
    return {"iv_problem_build_s": t_build, "iv_ls_solve_s": t_ls, "iv_solve_s": t_iv, "iv_over_ls_solve": t_iv / t_ls,
            "iv_over_build_plus_ls": t_iv / (t_build + t_ls), "iv_iterations": len(iv.iterations) - 1,
            "iv_converged": iv.converged}


def main() -> dict:
    quick = "--quick" in sys.argv
    if "--iv" in sys.argv:  # only IDIM-IV against least squares
        result = iv_against_ls()
        print(json.dumps(result, indent=2))
        return result
    result = regressor_and_solvers()
    result |= iv_against_ls()
    result["scale"] = scale([100_000, 1_000_000] if quick else [100_000, 1_000_000, 3_000_000])
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--child":
        scale_child(sys.argv[2], sys.argv[3])
    else:
        main()
